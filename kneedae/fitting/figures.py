"""The figures of a multi-start fit and of its profiles, on :class:`matplotlib.figure.Figure` directly (no
pyplot, so drawing them never selects or changes the user's matplotlib backend). The format follows the
file name's suffix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .result import FitResult


def plot_starts(result: FitResult, path: str | Path) -> None:
    """The waterfall of a multi-start fit: every start's final objective, sorted, the best marked.

    Parameters
    ----------
    result : FitResult
        A fit with several starts.
    path : str or Path
        The image file to write.
    """
    runs = sorted(result.starts, key=lambda r: (not r.converged, r.objective if np.isfinite(r.objective) else np.inf))
    best = min((r.objective for r in runs if r.converged), default=np.nan)
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    rank = np.arange(1, len(runs) + 1)
    excess = np.array([r.objective - best if r.converged else np.nan for r in runs])
    floor = 1e-6 * max(abs(best), 1.0)  # the tolerance of "the same optimum", drawn as the lowest level
    ax.semilogy(rank, np.maximum(excess, floor), "o-", color="tab:blue", ms=4, lw=0.8, label="converged")
    failed = [i for i, r in enumerate(runs) if not r.converged]
    if failed:
        ax.semilogy(rank[failed], np.full(len(failed), floor), "x", color="tab:red", label="not converged")
    ax.axhline(floor, color="0.4", lw=0.8, ls="--", label="same optimum (1e-6)")
    ax.set_xlabel("start, sorted by final objective")
    ax.set_ylabel("objective - best (at least 1e-6 of it)")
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
