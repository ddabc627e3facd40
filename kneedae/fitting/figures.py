"""The figures of a multi-start fit and of its profiles, on :class:`matplotlib.figure.Figure` directly (no
pyplot, so drawing them never selects or changes the user's matplotlib backend). The format follows the
file name's suffix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .result import FitResult


def plot_starts(result: FitResult, path: str | Path) -> None:
    """The waterfall of a multi-start fit: every start's final objective, sorted, those at the best marked.

    Parameters
    ----------
    result : FitResult
        A fit with several starts.
    path : str or Path
        The image file to write.
    """
    from .fit import SAME_OPTIMUM

    runs = sorted(result.starts, key=lambda r: (not r.converged, r.objective if np.isfinite(r.objective) else np.inf))
    done = [r for r in runs if r.converged]
    best = min((r.objective for r in done), default=np.nan)
    at_best = [abs(r.objective - best) <= SAME_OPTIMUM * max(abs(best), 1.0) for r in done]
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    rank = np.arange(1, len(done) + 1)
    values = np.array([r.objective for r in done])
    ax.plot(rank, values, "-", color="0.6", lw=0.8)
    ax.plot(rank[at_best], values[at_best], "o", color="tab:green", ms=5, label="at the best (1e-6)")
    others = ~np.array(at_best, dtype=bool)
    if others.any():
        ax.plot(rank[others], values[others], "o", color="tab:blue", ms=5, label="another optimum")
    if len(done) < len(runs):
        top = float(np.max(values)) if len(values) else 1.0
        failed = np.arange(len(done) + 1, len(runs) + 1)
        ax.plot(failed, np.full(len(failed), top), "x", color="tab:red", label="not converged (drawn at the top)")
    if len(values) and np.min(values) > 0 and np.max(values) > 100 * np.min(values):
        ax.set_yscale("log")
    elif len(values):  # at least twenty tolerances tall: differences within it are round-off, not optima
        span = max(float(np.max(values)) - best, 20 * SAME_OPTIMUM * max(abs(best), 1.0))
        ax.set_ylim(best - 0.1 * span, best + 1.1 * span)
        ax.ticklabel_format(axis="y", useOffset=False)
    ax.set_xlabel("start, sorted by final objective")
    ax.set_ylabel("objective (half the weighted sum of squares)")
    ax.set_title(f"{len(runs)} starts: {result.fraction_at_best:.0%} at the best objective {best:.6g}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_profiles(result: FitResult, path: str | Path) -> None:
    """The profile of every free parameter: the rise of the objective against the parameter, the
    threshold of the 95 % interval, the fit, the profile and Wald intervals and the bounds.

    Parameters
    ----------
    result : FitResult
        A fit with profiles.
    path : str or Path
        The image file to write.
    """
    keys = [k for k in result.keys if k in result.profiles]
    columns = min(len(keys), 3)
    rows = -(-len(keys) // columns)
    fig = Figure(figsize=(4.3 * columns, 3.5 * rows))
    axes = fig.subplots(rows, columns, squeeze=False)
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    for ax, key in zip(axes.ravel(), keys):
        i, profile = result.keys.index(key), result.profiles[key]
        points = [p for p in profile.points() if p.converged]
        x = np.array([profile.free.value(p.u) for p in points])
        ax.plot(x, [p.delta for p in points], ".-", color="tab:blue", ms=4, lw=1, label="profile")
        ax.axhline(profile.threshold, color="tab:red", lw=0.9, ls="--", label=f"threshold {profile.threshold:.3g}")
        ax.axvline(result.values[i], color="k", lw=0.7)
        if np.all(np.isfinite(result.intervals[i])):
            ax.axvspan(*result.intervals[i], color="0.85", zorder=0, label="Wald 95 %")
        for bound in result.bounds[i] if result.bounds is not None else ():
            if x.size and min(x) <= bound <= max(x):
                ax.axvline(bound, color="0.5", lw=0.8, ls=":")
        ax.set_xlabel(key)
        ax.set_ylabel("objective - fit")
        ax.set_title(profile.identifiability, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
