"""The figures of a Sobol study: the first- and total-order indices of each metric's peak (``sobol.png``) and
along the motion (``sobol_time.png``), written beside ``sobol.csv`` by :meth:`~kneedae.sweep.sobol.SobolResult.save`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from ..parameters import Parameters
from ..style import PALETTE, column_label, describe_differences, finish_figure, style_axes

if TYPE_CHECKING:
    from .sobol import SobolResult


def _title(text: str, base: Parameters | None) -> str:
    return text if base is None else f"{text}\nbase case: {describe_differences(base)}"


def _metric_label(metric: str) -> str:
    """A sweep metric with its unit: ``peak_force_MC`` -> ``peak MC force (N)``."""
    if metric.startswith("peak_"):
        return f"peak {column_label(metric[5:])}"
    if metric == "min_flexion_deg":
        return "minimum flexion angle (deg)"
    return column_label(metric)



def plot_sobol(result: SobolResult, path: str | Path | None = None, fmt: str | None = None,
               base: Parameters | None = None) -> Figure:
    """First- (S1) and total-order (ST) indices of the peak values, bars with their 95 % intervals, one
    panel per metric (the peaks' times are in ``sobol.csv`` only).

    Parameters
    ----------
    result : SobolResult
    path : str or Path, optional
        Where to write the figure.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    base : Parameters, optional
        The sweep's base case, for the title.

    Returns
    -------
    Figure
    """
    metrics = [m for m in result.metrics if not m.startswith("t_")]
    cols = min(3, len(metrics))
    rows = -(-len(metrics) // cols)
    d = len(result.keys)
    fig = Figure(figsize=(4.2 * cols, 1.2 + 2.6 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    x = np.arange(d)
    for ax, metric in zip(axes, metrics):
        ind = result.metrics[metric]
        for shift, value, conf, label, colour in ((-0.2, ind.S1, ind.S1_conf, "S1 (first order)", PALETTE[2]),
                                                  (0.2, ind.ST, ind.ST_conf, "ST (total)", PALETTE[1])):
            ax.bar(x + shift, value, 0.4, yerr=conf, capsize=3, color=colour, label=label)
        ax.set_xticks(x, result.keys, rotation=25, ha="right", fontsize=8)
        ax.set_ylim(min(-0.05, float(np.nanmin(ind.S1 - ind.S1_conf, initial=0.0))), 1.05)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(_metric_label(metric), fontsize=9)
        ax.set_ylabel("Sobol index (share of the variance)", fontsize=8)
        style_axes(ax)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=8)
    fig.suptitle(_title(f"Sobol indices over {result.n} base points (95 % bootstrap intervals)", base), fontsize=10)
    return finish_figure(fig, path, fmt)


def plot_sobol_time(result: SobolResult, path: str | Path | None = None, fmt: str | None = None,
                    base: Parameters | None = None) -> Figure:
    """The indices along the motion: per chosen output, S1 (solid) and ST (dashed) of each key against
    time, the 95 % interval of S1 shaded.

    Parameters
    ----------
    result : SobolResult
        With ``along`` (``[sobol] outputs``).
    path, fmt, base
        As :func:`plot_sobol`.

    Returns
    -------
    Figure
    """
    outputs = list(result.along)
    fig = Figure(figsize=(6.5, 1.0 + 2.6 * len(outputs)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(outputs), 1, squeeze=False)).ravel()
    t_ms = 1e3 * result.times
    for ax, output in zip(axes, outputs):
        series = result.along[output]
        for j, key in enumerate(result.keys):
            colour = PALETTE[(j + 1) % len(PALETTE)]
            s1 = np.array([i.S1[j] for i in series])
            c1 = np.array([i.S1_conf[j] for i in series])
            st = np.array([i.ST[j] for i in series])
            ax.plot(t_ms, s1, color=colour, label=f"{key} S1")
            ax.fill_between(t_ms, s1 - c1, s1 + c1, color=colour, alpha=0.15, lw=0)
            ax.plot(t_ms, st, color=colour, ls="--", label=f"{key} ST")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(f"index of {column_label(output)}", fontsize=9)
        style_axes(ax)
    axes[-1].set_xlabel("time (ms)")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(_title("Sobol indices along the motion (S1 solid, ST dashed)", base), fontsize=10)
    return finish_figure(fig, path, fmt)
