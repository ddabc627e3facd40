"""The figures of the analyses: the work-precision figure of ``kneedae compare``, the fit's figures."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from ..parameters import Parameters
from ..style import PALETTE, column_label, describe_differences, figure_axes, finish_figure, method_colour

if TYPE_CHECKING:
    from ..fitting import FitResult

#: The outputs of a work-precision figure: (row column, axis label).
WORK_PRECISION_OUTPUTS = (("max_flexion_error_deg", "max flexion error (deg)"),
                          ("max_contact_force_error_N", "max contact force error (N)"),
                          ("max_ligament_force_error_N", "max ligament force error (N)"))


def _settings_text(rows: list[dict]) -> str:
    """What runs along each line: the step sizes (s) and the tolerances, coarse to fine."""
    def at_tolerances(r: dict) -> bool:  # IDAS, or a one-step method on error-controlled steps
        return r["method"] == "idas" or str(r.get("setting", "")).startswith("rtol")

    steps = sorted({r["value"] for r in rows if not at_tolerances(r)}, reverse=True)
    idas = sorted({r["value"] for r in rows if r["method"] == "idas"}, reverse=True)
    controlled = sorted({r["value"] for r in rows if at_tolerances(r) and r["method"] != "idas"}, reverse=True)
    parts = [f"h = {', '.join(f'{h:g}' for h in steps)} s" if steps else "",
             f"idas rtol = {', '.join(f'{r:g}' for r in idas)}" if idas else "",
             f"error-controlled rtol = {', '.join(f'{r:g}' for r in controlled)}" if controlled else ""]
    return "; ".join(p for p in parts if p)


def plot_work_precision(rows: list[dict], path: str | Path | None = None, params: Parameters | None = None,
                        fmt: str | None = None, *, ax: Any = None) -> Figure:
    """Error against wall time, log-log, one panel per output, one line per method variant.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`kneedae.compare.compare` (``label``, ``method``, ``value``, ``wall_s`` and the errors).
    path : str or Path, optional
        Where to write the figure; default: not written.
    params : Parameters, optional
        The case compared: its horizon and what differs from the preset go into the title.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    ax : three Axes, optional
        Draw into these instead of a new figure; their figure is returned.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    fig, axes = figure_axes(ax, (len(WORK_PRECISION_OUTPUTS),), (13, 5.6), nrows=1, ncols=len(WORK_PRECISION_OUTPUTS),
                            sharex=True)
    labels = list(dict.fromkeys(r["label"] for r in rows))
    family_of = {r["label"]: r["method"] for r in rows}
    styles = ["o-", "s--", "^-.", "v:", "D-", "P--"]
    for ax, (column, ylabel) in zip(axes, WORK_PRECISION_OUTPUTS):
        for label in labels:
            family = family_of[label]
            k = [x for x in labels if family_of[x] == family].index(label)  # the variant within its family
            mine = [r for r in rows if r["label"] == label and np.isfinite(r[column])]
            if mine:
                ax.loglog([r["wall_s"] for r in mine], [max(r[column], 1e-16) for r in mine], styles[k % 6],
                          color=method_colour(family), label=label, ms=4, lw=1.2)
        ax.set_ylabel(ylabel)
        # Ticks at 1, 2 and 5 of each decade, written as plain numbers: a run's times span a decade or two.
        ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(alpha=0.3, which="both")
    axes[len(axes) // 2].set_xlabel("wall time of one run (s)")  # shared by the panels: said once
    case = "the case" if params is None else \
        f"{params['simulation.t_end']:g} s, {describe_differences(params)}"
    fig.suptitle(f"Work-precision over {case}; errors against IDAS at rtol 1e-12", fontsize=11)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=min(len(labels), 4),
               fontsize=8, title=f"along each line, coarse to fine: {_settings_text(rows)}", title_fontsize=8)
    return finish_figure(fig, path, fmt)


def plot_fit(result: FitResult, path: str | Path | None = None, fmt: str | None = None, *, ax: Any = None) -> Figure:
    """Targets against the start and fitted curves, one column each, with the residuals below.

    Parameters
    ----------
    result : FitResult
        What :func:`kneedae.fitting.fit` returned.
    path : str or Path, optional
        Where to write the figure; default: not written.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    ax : 2 x (target columns) Axes, optional
        Draw into these instead of a new figure; their figure is returned.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    targets = result.targets
    n = len(targets.columns)
    window = result.settings.get("t_range")
    fig, axes = figure_axes(ax, (2, n), (max(4.2 * n, 6.0), 5.6), nrows=2, ncols=n, sharex=True, squeeze=False,
                            gridspec_kw={"height_ratios": [3, 1]})
    colour = method_colour(result.solution.method)
    for j, column in enumerate(targets.columns):
        top, bottom = axes[0, j], axes[1, j]
        label = column_label(column)
        unit = label[label.rfind("(") + 1:-1] if label.endswith(")") else ""
        if np.all(np.isfinite(targets.std[:, j])):
            top.errorbar(targets.t, targets.values[:, j], yerr=targets.std[:, j], fmt="o", ms=2.5, color="0.35",
                         elinewidth=0.6, label="targets")
        else:
            top.plot(targets.t, targets.values[:, j], "o", ms=2.5, color="0.35", label="targets")
        top.plot(result.start_solution.t, result.start_solution[column], "--", color="0.45", lw=1,
                 label="start")
        top.plot(result.solution.t, result.solution[column], color=colour, lw=1.4,
                 label=f"fitted ({result.solution.method})")
        if window is not None:  # the samples outside the fit's time window were not fitted
            for ax_ in (top, bottom):
                ax_.axvspan(*window, color=PALETTE[3], alpha=0.08, lw=0, zorder=0,
                            label="fitted window" if ax_ is top else None)
        top.set_ylabel(label)
        top.grid(alpha=0.3)
        top.legend(fontsize=8)
        residual = result.fitted[:, j] - targets.values[:, j]
        bottom.plot(targets.t, residual, ".", ms=3, color=colour)
        bottom.axhline(0, color="k", lw=0.6)
        bottom.set_ylabel(f"fitted - target ({unit})" if unit else "fitted - target")
        bottom.grid(alpha=0.3)
        bottom.set_title(f"residual RMS {result.residual_rms[column]:.3g} {unit}".rstrip(), fontsize=9)
    fig.supxlabel(column_label("t"), fontsize=10)
    start = describe_differences(result.start_params)
    status = f"stopped at {result.stopped_by}" if result.stopped_by else str(result.status)
    fig.suptitle(_wrapped(f"fit of {', '.join(result.keys)} ({status}); start: {start}", fig, 10), fontsize=10)
    return finish_figure(fig, path, fmt)


def _unit_of(key: str, params: Parameters) -> str:
    """A parameter's unit from the schema ("" for a pure number); of a ligament's law where it depends on it
    (``N/m^2 (quadratic) or N per unit strain (blankevoort)``)."""
    from ..schema import field_of

    field = field_of(key)
    unit = field.unit if field is not None and field.unit != "1" else ""
    if " or " in unit and key.startswith("ligaments."):
        name = key.split(".")[1]
        law = "(" + str(params[f"ligaments.{name}.law"]) + ")"
        unit = next((u.replace(law, "").strip() for u in unit.split(" or ") if law in u), unit)
    if unit.endswith("for coefficient i") and key.endswith("]"):  # a profile's coefficient i: m^(1 - i)
        power = 1 - int(key[key.rindex("[") + 1:-1])
        unit = {0: "", 1: "m"}.get(power, f"m^{power}")
    return unit


def _fit_title(result: FitResult, what: str) -> str:
    """``<what> of <keys> (<method>); start: <what differs from the preset>``."""
    method = result.settings.get("method", "")
    return (f"{what} of {', '.join(result.keys)}" + (f" ({method})" if method else "")
            + f"; start: {describe_differences(result.start_params)}")


def _wrapped(text: str, fig: Figure, fontsize: float) -> str:
    """``text`` broken into lines that fit the figure's width at ``fontsize`` (never clipped at its edges;
    a character of the default sans-serif is at most about 0.6 em wide)."""
    import textwrap

    chars = max(int(fig.get_figwidth() * 72 / (0.6 * fontsize)), 20)
    return "\n".join(textwrap.wrap(text, chars, break_long_words=False, break_on_hyphens=False)) or text


def plot_starts(result: FitResult, path: str | Path | None = None, fmt: str | None = None, *,
                ax: Any = None) -> Figure:
    """The waterfall of a multi-start fit: every start's final objective, sorted, those at the best marked.

    Parameters
    ----------
    result : FitResult
        A fit with several starts.
    path : str or Path, optional
        Where to write the figure; default: not written.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    ax : one Axes, optional
        Draw into these instead of a new figure; their figure is returned.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    from ..fitting.stages import SAME_OPTIMUM

    runs = sorted(result.starts, key=lambda r: (not r.converged, r.objective if np.isfinite(r.objective) else np.inf))
    done = [r for r in runs if r.converged]
    best = min((r.objective for r in done), default=np.nan)
    tolerance = SAME_OPTIMUM * max(abs(best), 1.0)
    at_best = np.array([abs(r.objective - best) <= tolerance for r in done], dtype=bool)
    fig, ax = figure_axes(ax, (), (7.0, 4.4))
    rank, values = np.arange(1, len(done) + 1), np.array([r.objective for r in done])
    ax.plot(rank[at_best], values[at_best], "o", color=PALETTE[3], ms=5, label="at the best objective (within 1e-6)")
    if (~at_best).any():
        ax.plot(rank[~at_best], values[~at_best], "s", color=PALETTE[2], ms=5, label="another optimum")
    if len(done) < len(runs):
        failed = np.arange(len(done) + 1, len(runs) + 1)
        top = float(np.max(values)) if len(values) else 1.0
        ax.plot(failed, np.full(len(failed), top), "x", color=PALETTE[5], label="not converged (drawn at the top)")
    if len(values) and np.min(values) > 0 and np.max(values) > 100 * np.min(values):
        ax.set_yscale("log")
    elif len(values):  # at least twenty tolerances tall: differences within one are round-off, not optima
        span = max(float(np.max(values)) - best, 20 * tolerance)
        ax.set_ylim(best - 0.1 * span, best + 1.1 * span)
        # Ticks as differences from the best, said once in the label: the values agree to many digits.
        ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y - best:+.2g}" if y != best else "0"))
        ax.set_ylabel(f"objective - {best:.6g} (1)")
    else:
        ax.set_ylabel("objective, half the weighted sum of squares (1)")
    if ax.get_yscale() == "log":
        ax.set_ylabel("objective, half the weighted sum of squares (1)")
    ax.set_xlabel("start, sorted by its final objective")
    if len(runs) <= 20:
        ax.set_xticks(np.arange(1, len(runs) + 1))
    ax.set_title(f"{len(runs)} starts: {result.fraction_at_best:.0%} reach the best objective, {best:.6g}",
                 fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle(_wrapped(_fit_title(result, "starts of the fit"), fig, 10), fontsize=10)
    return finish_figure(fig, path, fmt)


def plot_profiles(result: FitResult, path: str | Path | None = None, fmt: str | None = None, *,
                  ax: Any = None) -> Figure:
    """The profile of every free parameter: the rise of the objective against the parameter, the threshold
    of the 95 % interval, the fit, the Wald interval and the bounds within the profile's span.

    Parameters
    ----------
    result : FitResult
        A fit with profiles.
    path : str or Path, optional
        Where to write the figure; default: not written.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    ax : rows x columns Axes (three columns at most), optional
        Draw into these instead of a new figure; their figure is returned.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    keys = [k for k in result.keys if k in result.profiles]
    columns = min(len(keys), 3)
    rows = -(-len(keys) // columns)
    fig, axes = figure_axes(ax, (rows, columns), (4.6 * columns, 3.8 * rows), nrows=rows, ncols=columns,
                            squeeze=False)
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    for ax, key in zip(axes.ravel(), keys):
        i, profile = result.keys.index(key), result.profiles[key]
        points = [p for p in profile.points() if p.converged]
        # Through the fit itself: the profile is zero there (its sides' points start a step away).
        x = np.array([profile.free.value(p.u) for p in points] + [float(result.values[i])])
        delta = np.array([p.delta for p in points] + [0.0])
        order = np.argsort(x, kind="stable")
        x, delta = x[order], delta[order]
        ax.plot(x, delta, ".-", color=PALETTE[2], ms=4, lw=1, label="profile")
        ax.axhline(profile.threshold, color=PALETTE[5], lw=0.9, ls="--",
                   label=f"95 % threshold {profile.threshold:.3g}")
        ax.axvline(result.values[i], color=PALETTE[0], lw=0.7, label="fit")
        if np.all(np.isfinite(result.intervals[i])):
            ax.axvspan(*result.intervals[i], color="0.88", zorder=0, label="Wald 95 % interval")
        bounds = result.bounds[i] if result.bounds is not None else ()
        inside = [b for b in bounds if x.size and min(x) <= b <= max(x)]
        for j, bound in enumerate(inside):
            ax.axvline(bound, color="0.45", lw=0.8, ls=":", label="bound of the search" if j == 0 else None)
        unit = _unit_of(key, result.start_params)
        ax.set_xlabel(f"{key} ({unit})" if unit else key)
        ax.set_ylabel("rise of the objective (1)")
        ax.set_title(profile.identifiability, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(_wrapped(_fit_title(result, "profiles of the fit"), fig, 10), fontsize=10)
    return finish_figure(fig, path, fmt)
