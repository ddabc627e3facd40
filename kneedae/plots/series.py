"""The figures of one run against time and flexion: ``motion``, ``ligament_forces``, ``contact_vs_flexion``, and
with the patella ``patella``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..outputs import PATELLA_PLOT_FILES, PLOT_FILES
from ..style import (
    PALETTE,
    column_label,
    describe_differences,
    direction_arrows,
    direction_handle,
    figure_axes,
    figure_path,
    finish_figure,
    set_title,
    style_axes,
)

if TYPE_CHECKING:
    from ..solution import Solution

#: The standard figures of ``kneedae simulate``, by their names (``--format`` changes the suffix only).
#: Colour map of time in the flexion figures: cividis (perceptually uniform, readable with colour-vision
#: deficiency) without its palest part, which vanishes on white.
TIME_CMAP = ListedColormap(colormaps["cividis"](np.linspace(0.0, 0.85, 256)), name="cividis_dark")
#: Direction arrows drawn on a curve against flexion.
ARROWS = 6


def run_title(sol: Solution) -> str:
    """A run's title: the method and what differs from the preset (``generalized-alpha; mu = 0.02``), after the
    status of a run that is not complete (``[STOPPED at t = 0.0273 s: domain] generalized-alpha; ...``)."""
    term = sol.termination
    status = "" if sol.complete else f"[{sol.status.value.upper()}" + (
        "] " if term is None else f" at t = {term.time:.4g} s: {term.cause}] ")
    return f"{status}{sol.method}; {describe_differences(sol.params)}"


def plot_motion(sol: Solution, path: str | Path | None = None, fmt: str | None = None, *, ax: Any = None) -> Figure:
    """Flexion angle, the two contact points and the applied load against time, on three panels sharing the
    time axis.

    Parameters
    ----------
    sol : Solution
    path : str or Path, optional
        Where to write the figure; default: not written.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix; default: ``path``'s own.
    ax : three Axes, optional
        Draw into these (flexion, contact points, load) instead of a new figure; their figure is returned.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    fig, (ax1, ax2, ax3) = figure_axes(ax, (3,), (7, 7), nrows=3, ncols=1, sharex=True,
                                       gridspec_kw={"height_ratios": [2, 2, 1.3]})
    for ax in (ax1, ax2, ax3):
        style_axes(ax)
    ax1.plot(sol.t, sol["flexion_deg"], label="flexion angle")
    ax1.set_ylabel(column_label("flexion_deg"))
    ax2.plot(sol.t, sol["xc"] * 1e3, color=PALETTE[2], label="xc, on the femur (fixed frame)")
    ax2.plot(sol.t, sol["xc_tibia"] * 1e3, color=PALETTE[5], ls="--", label="xc', on the tibia (tibial frame)")
    ax2.set_ylabel("contact point abscissa (mm)")
    ax3.plot(sol.t, sol["load"], color=PALETTE[1], label=_load_label(sol))
    ax3.set_ylabel(column_label("load"))
    ax3.set_xlabel(column_label("t"))
    for ax in (ax1, ax2, ax3):
        ax.legend(loc="best")
    set_title(ax1, run_title(sol))
    return finish_figure(fig, path, fmt)


def _load_label(sol: Solution) -> str:
    """The load panel's legend: the force's magnitude, its shape and direction (a table's rows are its own)."""
    from ..loads import load_peak

    peak, direction, shape = load_peak(sol.params)
    along = "" if sol.params["load.shape"] == "table" else f" along [{direction[0]:g}, {direction[1]:g}]"
    return f"|F| at the centre of mass: {shape}{along}, peak {peak:g} N"


def plot_ligament_forces(sol: Solution, path: str | Path | None = None, fmt: str | None = None, *,
                         ax: Any = None) -> Figure:
    """Each ligament's force against time (the paper's Figs. 4-5 view). Options as :func:`plot_motion`
    (``ax``: one Axes)."""
    fig, ax = figure_axes(ax, (), (7, 4.5))
    style_axes(ax)
    styles = ("-", "--", "-.", ":")
    for k, name in enumerate(sol.ligaments):
        ax.plot(sol.t, sol[f"force_{name}"], ls=styles[k % 4], label=name)
    ax.set_xlabel(column_label("t"))
    ax.set_ylabel("ligament force (N)")
    set_title(ax, run_title(sol))
    ax.legend(title="ligament")
    return finish_figure(fig, path, fmt)


def _time_coloured(ax: Axes, x: np.ndarray, y: np.ndarray, t: np.ndarray, norm: Normalize,
                   label: str) -> LineCollection:
    points = np.column_stack([x, y])
    segments = np.stack([points[:-1], points[1:]], axis=1)
    lines = LineCollection(list(segments), cmap=TIME_CMAP, norm=norm, lw=1.6, label=label)
    lines.set_array(0.5 * (t[:-1] + t[1:]))
    ax.add_collection(lines)
    ax.autoscale_view()
    return lines


def plot_contact_vs_flexion(sol: Solution, path: str | Path | None = None, fmt: str | None = None, *,
                            ax: Any = None) -> Figure:
    """Contact force (top) and friction force (bottom) against the flexion angle (the paper's Fig. 3 view).

    Each curve is coloured by time (colour bar in s) and carries arrows pointing the way time runs, so
    loading (extension) and unloading (return) are told apart, also on a long run that passes a flexion
    angle many times. Options as :func:`plot_motion` (``ax``: two Axes, contact and friction).
    """
    fig, (top, bottom) = figure_axes(ax, (2,), (7, 6), nrows=2, ncols=1, sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1]})
    flex, t = sol["flexion_deg"], sol.t
    norm = Normalize(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    lines = None
    patella = sol.params.has_patella  # then the contact force is the tibiofemoral one of two
    for ax, column, label in ((top, "contact_force", "contact force N"), (bottom, "friction_force", "friction force")):
        style_axes(ax)
        lines = _time_coloured(ax, flex, sol[column], t, norm, label)
        direction_arrows(ax, flex, sol[column], ARROWS)
        ax.set_ylabel(f"tibiofemoral {column_label(column)}" if patella and column == "contact_force"
                      else column_label(column))
    top.legend(handles=[Line2D([], [], color=TIME_CMAP(0.5), lw=1.6, label="coloured by time (colour bar)"),
                        direction_handle()],
               loc="best")
    assert lines is not None
    bottom.set_xlabel(column_label("flexion_deg"))
    set_title(top, run_title(sol))
    fig.colorbar(lines, ax=[top, bottom], label=column_label("t"), fraction=0.05, pad=0.02)
    return finish_figure(fig, path, fmt)


#: The panels of :func:`plot_patella` against flexion: each column and its legend.
PATELLA_PANELS = (("tendon_ratio", "patellar tendon / quadriceps force"),
                  ("tendon_angle_deg", "tendon angle to the tibia's long axis, > 0 leaning anteriorly going up"),
                  ("moment_arm_mm", "tendon moment arm about the tibiofemoral contact, > 0 extending"))
#: The forces of :func:`plot_patella` against time: each column and its legend.
PATELLA_FORCES = (("pf_contact_force", "patellofemoral contact force Np"), ("tendon_force", "patellar tendon force Ft"),
                  ("quadriceps_force", "quadriceps force (the muscles on the patella)"))


def plot_patella(sol: Solution, path: str | Path | None = None, fmt: str | None = None, *, ax: Any = None) -> Figure:
    """The patella of a run with a ``[patella]`` table (docs/model.md#the-patella): the patellofemoral contact
    force, the patellar tendon's force and the quadriceps force against time (top left), and against flexion
    the tendon-to-quadriceps force ratio, the tendon's angle to the tibia's long axis and its moment arm about the
    tibiofemoral contact point, with arrows the way time runs. Options as :func:`plot_motion` (``ax``: four
    Axes, in the order of a 2 x 2 grid read by rows).

    Raises
    ------
    OptionError
        The run's parameter set has no patella.
    """
    from ..errors import OptionError

    if not sol.params.has_patella:
        raise OptionError("figure 'patella': the run's parameter set has no [patella] table")
    fig, axes = figure_axes(ax, (2, 2), (10, 7.5), nrows=2, ncols=2)
    forces, *against = np.asarray(axes, dtype=object).ravel()
    style_axes(forces)
    for k, (column, label) in enumerate(PATELLA_FORCES):
        forces.plot(sol.t, sol[column], color=PALETTE[k + 1], ls=("-", "--", "-.")[k], label=label)
    forces.set_xlabel(column_label("t"))
    forces.set_ylabel("force (N)")
    forces.legend(loc="best", fontsize=8)
    flex = sol["flexion_deg"]
    for k, (panel, (column, label)) in enumerate(zip(against, PATELLA_PANELS)):
        style_axes(panel)
        values = sol[column]
        panel.plot(flex, values, color=PALETTE[k + 4 if k else 2], label=label)
        finite = np.isfinite(values)  # the ratio is NaN without a quadriceps force
        direction_arrows(panel, flex[finite], values[finite], ARROWS)
        panel.set_xlabel(column_label("flexion_deg"))
        panel.set_ylabel(column_label(column))
        panel.legend(handles=[*panel.get_lines(), direction_handle()], loc="best", fontsize=8)
    import textwrap

    per_line = max(40, int(fig.get_figwidth() * 72 / (0.6 * 12)))  # a character is about 0.6 em of a 12 pt title
    fig.suptitle("\n".join(textwrap.wrap(f"the patella: {run_title(sol)}", per_line, break_on_hyphens=False)))
    return finish_figure(fig, path, fmt)


def save_plots(sol: Solution, out_dir: str | Path, fmt: str = "png") -> list[Path]:
    """The three standard figures (:data:`PLOT_FILES`), and with the patella :data:`PATELLA_PLOT_FILES`, written
    into ``out_dir`` in ``fmt`` (the folder made where it is missing, as :meth:`Solution.save` makes its own)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    draws = [plot_motion, plot_ligament_forces, plot_contact_vs_flexion]
    names = list(PLOT_FILES)
    if sol.params.has_patella:
        draws.append(plot_patella)
        names += PATELLA_PLOT_FILES
    paths = [figure_path(out / name, fmt) for name in names]
    for draw, path in zip(draws, paths):
        draw(sol, path)
    return paths
