"""The studies' figures (PNG, or SVG or PDF with ``fmt``). Built on :class:`matplotlib.figure.Figure` directly,
without pyplot, so that drawing them never selects or changes the user's matplotlib backend."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..parameters import Parameters, preset
from ..style import (
    PALETTE,
    column_label,
    describe_differences,
    direction_arrows,
    direction_handle,
    figure_axes,
    finish_figure,
    style_axes,
)
from .claims import AGREED, CLAIMS, NOT_AGREED, NOT_TESTABLE, verdicts
from .design import BODY_FIGURE_NUMBERS, WINDOW, body_figure, short_name
from .features import windowed
from .tables import BodyTable, Traces

if TYPE_CHECKING:  # matplotlib is imported by the functions that draw, not with kneedae.paper
    from matplotlib.figure import Figure

_VERDICT_CODE = {AGREED: 1.0, NOT_AGREED: 0.0, NOT_TESTABLE: 0.5}
#: Not agreed, not testable, agreed: orange, grey, blue (Okabe-Ito; told apart with any colour vision).
VERDICT_COLOURS = (PALETTE[1], "#BBBBBB", PALETTE[2])
STYLES = ("-", "--", "-.", ":")


def _save(fig: Figure, path: Path | None, fmt: str | None = None) -> Figure:
    return finish_figure(fig, path, fmt)


def _case(params: Parameters | None, varied: str) -> str:
    """What the study's base case changes from the preset (the varied key apart), for a title."""
    if params is None:
        return ""
    return f" ({describe_differences(params.updated({varied: preset()[varied]}))})"


def plot_friction_contact(traces: Traces, path: Path | None, params: Parameters | None = None,
                          fmt: str | None = None, *, ax: Any = None) -> Figure:
    """Fig. 3: contact (top) and friction force (bottom) against flexion, one colour and style per friction
    coefficient, arrows pointing the way time runs and a mark at t = 0.

    Parameters
    ----------
    traces : Traces
        Runs by friction coefficient.
    path : Path
    params : Parameters, optional
        The study's base case, for the title.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    fig, (top, bottom) = figure_axes(ax, (2,), (7, 6), nrows=2, ncols=1, sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1]})
    for k, (mu, tr) in enumerate(traces.items()):
        colour, style = PALETTE[(2 * k + 2) % len(PALETTE)], STYLES[k % len(STYLES)]
        for ax, column in ((top, "contact_force"), (bottom, "friction_force")):
            ax.plot(tr["flexion_deg"], tr[column], color=colour, ls=style, lw=1.4, label=f"mu = {mu:g}")
            ax.plot(tr["flexion_deg"][:1], tr[column][:1], "o", color=colour, ms=5)
            direction_arrows(ax, tr["flexion_deg"], tr[column], 4, colour)
    for ax, column in ((top, "contact_force"), (bottom, "friction_force")):
        ax.set_ylabel(column_label(column))
        ax.grid(alpha=0.3)
    bottom.set_xlabel(column_label("flexion_deg"))
    from matplotlib.lines import Line2D

    handles = top.get_legend_handles_labels()[0] + [
        direction_handle(), Line2D([], [], ls="none", marker="o", color="k", ms=5, label="t = 0")]
    top.legend(handles=handles, loc="best")
    top.set_title(f"Fig. 3: contact and friction force against flexion{_case(params, 'friction.mu')}")
    return _save(fig, path, fmt)


def plot_friction_ligaments(traces: Traces, errors: Mapping[float, str], ligaments: Sequence[str],
                            path: Path | None, params: Parameters | None = None, fmt: str | None = None, *,
                            ax: Any = None) -> Figure:
    """Figs. 4-5: each ligament's force against time, one panel per friction coefficient, shared axes.

    Parameters
    ----------
    traces : Traces
    errors : mapping of float to str
        A run with a message is marked ``[FAILED]``.
    ligaments : sequence of str
    path : Path
    params : Parameters, optional
        The study's base case, for the title.
    fmt : {"png", "svg", "pdf"}, optional

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    fig, axes = figure_axes(ax, (1, len(traces)), (5 * len(traces) + 1, 4.2), nrows=1, ncols=len(traces), sharey=True,
                            squeeze=False)
    for ax, (mu, tr) in zip(axes[0], traces.items()):
        style_axes(ax)
        for k, m in enumerate(ligaments):
            ax.plot(tr["t"], tr[f"force_{m}"], ls=STYLES[k % len(STYLES)], label=m)
        ax.axvline(WINDOW, color="grey", lw=0.5)
        ax.set_title(f"mu = {mu:g}" + ("" if not errors.get(mu) else " [FAILED]"))
    fig.supxlabel(column_label("t"), fontsize=10)
    fig.supylabel("ligament force (N)", fontsize=10)
    fig.suptitle(f"Figs. 4-5: ligament forces by friction coefficient{_case(params, 'friction.mu')}", fontsize=11)
    axes[0][-1].legend(title="ligament", loc="best")
    return _save(fig, path, fmt)


def plot_against_mass(table: BodyTable, force: str, path: Path | None, params: Parameters | None = None,
                      fmt: str | None = None, *, ax: Any = None) -> Figure:
    """Figs. 6-10: one force against body mass, one curve per time.

    Parameters
    ----------
    table : BodyTable
    force : str
        ``contact_force`` or ``force_<name>``.
    path : Path
    params : Parameters, optional
        The study's base case, for the title.
    fmt : {"png", "svg", "pdf"}, optional

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    label = f"{short_name(force)} force"
    number = BODY_FIGURE_NUMBERS.get(force)
    masses = sorted({m for m, _ in table})
    fig, ax = figure_axes(ax, (), (6.5, 4.4))
    style_axes(ax)
    for k, t in enumerate(sorted({t for _, t in table})):
        ax.plot(masses, [table[(m, t)][force] for m in masses], marker="os^vD"[k % 5], ls=STYLES[k % len(STYLES)],
                ms=4, label=f"t = {t:.2f} s")
    ax.set_xlabel(column_label("body_mass"))
    ax.set_ylabel(f"{label} (N)")
    ax.set_title((f"Fig. {number}: " if number else "") + f"{label} against body mass{_case(params, 'body.mass')}")
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path, fmt)


def plot_body_figures(table: BodyTable, forces: Sequence[str], out: Path, params: Parameters | None = None,
                      fmt: str | None = None) -> list[Figure]:
    """:func:`plot_against_mass` for each of ``forces``, into ``out`` under :func:`~kneedae.paper.design.body_figure`.

    Parameters
    ----------
    table : BodyTable
    forces : sequence of str
    out : Path
    params : Parameters, optional
    fmt : {"png", "svg", "pdf"}, optional

    Returns
    -------
    list of Figure
    """
    return [plot_against_mass(table, force, out / body_figure(force), params, fmt) for force in forces]


def plot_vs_flexion(traces: Traces, forces: Sequence[str], path: Path | None, params: Parameters | None = None,
                    fmt: str | None = None, *, ax: Any = None) -> Figure:
    """Each force against flexion on [0, WINDOW], a grid of panels (one per force) with shared labels, one
    curve per body mass, arrows pointing the way time runs.

    Parameters
    ----------
    traces : Traces
        Runs by body mass.
    forces : sequence of str
    path : Path
    params : Parameters, optional
        The study's base case, for the title.
    fmt : {"png", "svg", "pdf"}, optional

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    ncols = min(3, len(forces))
    nrows = math.ceil(len(forces) / ncols)
    fig, axes = figure_axes(ax, (nrows, ncols), (3.6 * ncols + 1.0, 3.0 * nrows + 1.0), nrows=nrows, ncols=ncols,
                            squeeze=False, sharex=True)
    axes = axes.ravel()
    for ax, name in zip(axes, forces):
        style_axes(ax)
        for k, (m, tr) in enumerate(traces.items()):
            _, y = windowed(tr, name)
            _, flex = windowed(tr, "flexion_deg")
            colour = PALETTE[k % len(PALETTE)]
            ax.plot(flex, y, color=colour, ls=STYLES[k % len(STYLES)], label=f"{m:g} kg")
            direction_arrows(ax, flex, y, 2, colour)
        ax.set_title(f"{short_name(name)} force")
    handles = axes[0].get_legend_handles_labels()[0] + [direction_handle()]
    spare = axes[len(forces):]
    for ax in spare:  # an empty slot: its panel above shows the x ticks, the first holds the legend
        ax.axis("off")
        axes[list(axes).index(ax) - ncols].tick_params(labelbottom=True)
    if len(spare):
        spare[0].legend(handles=handles, loc="center", title="body mass")
    else:
        fig.legend(handles=handles, loc="outside right center", title="body mass")
    fig.supxlabel(column_label("flexion_deg"), fontsize=10)
    fig.supylabel("force (N)", fontsize=10)
    fig.suptitle(f"Forces against flexion for t <= {WINDOW:g} s, by body mass{_case(params, 'body.mass')}",
                 fontsize=11)
    return _save(fig, path, fmt)


def plot_sensitivity(rows: Sequence[Mapping[str, Any]], ligaments: Sequence[str], path: Path | None,
                     fmt: str | None = None, params: Parameters | None = None, *, ax: Any = None) -> Figure:
    """Each claim's verdict at each setting of the sensitivity study, as a coloured grid.

    Parameters
    ----------
    rows : sequence of mappings
        :func:`~kneedae.paper.tables.read_sensitivity`'s rows.
    ligaments : sequence of str
        The ligaments of the parameter set studied.
    path : Path
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    params : Parameters, optional
        The study's base case, for the title.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    labels = [f"{r['factor'].split('.')[-1]}={r['value']}" if r["factor"] != "baseline" else "baseline"
              for r in rows]
    judged = [verdicts(r["features"], ligaments) for r in rows]
    grid = np.array([[_VERDICT_CODE[v[c][0]] for v in judged] for c in CLAIMS])
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    fig, ax = figure_axes(ax, (), (max(6, 0.36 * len(rows) + 2), 3.8))
    ax.imshow(grid, cmap=ListedColormap(VERDICT_COLOURS, name="verdicts"), vmin=0, vmax=1, aspect="auto")
    ax.set_yticks(range(len(CLAIMS)), list(CLAIMS))
    ax.set_xticks(range(len(rows)), labels, rotation=90, fontsize=8)
    base = "" if params is None else f"; base case: {describe_differences(params)}"
    ax.set_title(f"Verdict of each claim at each setting of the sensitivity study{base}", fontsize=10)
    fig.legend(handles=[Patch(color=VERDICT_COLOURS[k], label=name) for k, name in
                        ((2, AGREED), (0, NOT_AGREED), (1, NOT_TESTABLE))], loc="outside right upper")
    return _save(fig, path, fmt)
