"""The figures of the uncertainty analyses: a fit's posterior samples (the corner figure and the walkers' traces),
and a Sobol sweep's indices (per metric and along the motion), drawn by the sweep itself
(:mod:`kneedae.sweep.sobol_figures`) and offered here beside them."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from ..parameters import Parameters
from ..style import PALETTE, finish_figure, style_axes
from ..sweep.sobol_figures import plot_sobol, plot_sobol_time

if TYPE_CHECKING:
    from ..fitting.posterior import Posterior

__all__ = ["plot_posterior_corner", "plot_posterior_trace", "plot_sobol", "plot_sobol_time"]


def _key_label(key: str, params: Parameters | None) -> str:
    """A parameter key with its unit (``ligaments.MC.stiffness (N/m^2)``; its ligament's law's, where it has one)."""
    from ..parameters import preset
    from .analysis import _unit_of

    try:
        unit = _unit_of(key, params if params is not None else preset())
    except KeyError:  # a ligament of the fit's own, not in the preset: the schema's unit as it stands
        from ..schema import field_of

        field = field_of(key)
        unit = field.unit if field is not None and field.unit != "1" else ""
    return f"{key} ({unit})" if unit else key


def plot_posterior_corner(posterior: Posterior, path: str | Path | None = None, fmt: str | None = None,
                          params: Parameters | None = None) -> Figure:
    """The corner figure of a posterior: each parameter's histogram on the diagonal (the median and the
    equal-tailed 95 % interval marked), each pair's samples below it; each axis names its key and unit.

    Parameters
    ----------
    posterior : Posterior
    path, fmt
        As :func:`plot_sobol`.
    params : Parameters, optional
        The fit's parameters: a ligament's stiffness has its law's unit (default: the preset's laws).

    Returns
    -------
    Figure
    """
    x = posterior.samples
    k = x.shape[1]
    fig = Figure(figsize=(2.2 * k + 1.0, 2.2 * k + 1.0), layout="constrained")
    axes = fig.subplots(k, k, squeeze=False)
    for i in range(k):
        for j in range(k):
            ax = axes[i, j]
            if j > i:
                ax.set_visible(False)
                continue
            if i == j:
                ax.hist(x[:, i], bins=40, color=PALETTE[2], histtype="stepfilled", alpha=0.7)
                stats = posterior.stats[posterior.keys[i]]
                for v in stats["ci95"]:
                    ax.axvline(v, color="k", ls="--", lw=0.8)
                ax.axvline(stats["median"], color="k", lw=1.0)
                ax.set_yticks([])
            else:
                ax.plot(x[:, j], x[:, i], ",", color=PALETTE[2], alpha=0.3, rasterized=True)
            if i == k - 1:
                ax.set_xlabel(_key_label(posterior.keys[j], params), fontsize=8)
            else:
                ax.set_xticklabels([])
            if j == 0 and i > 0:
                ax.set_ylabel(_key_label(posterior.keys[i], params), fontsize=8)
            elif j > 0:
                ax.set_yticklabels([])
            ax.tick_params(labelsize=7)
    from .analysis import _wrapped

    fig.suptitle(_wrapped(f"Posterior: {x.shape[0]} samples of {posterior.walkers} walkers after {posterior.burn} "
                          "burn-in steps (median solid, 95 % interval dashed)", fig, 9), fontsize=9)
    return finish_figure(fig, path, fmt)


def plot_posterior_trace(posterior: Posterior, path: str | Path | None = None, fmt: str | None = None,
                         params: Parameters | None = None) -> Figure:
    """Every walker's value of each parameter against the step, the burn-in shaded, split R-hat and ESS in
    the panel titles, the unit on each panel's axis.

    Parameters
    ----------
    posterior : Posterior
    path, fmt
        As :func:`plot_sobol`.
    params : Parameters, optional
        As :func:`plot_posterior_corner`.

    Returns
    -------
    Figure
    """
    chain = posterior.chain
    k = chain.shape[2]
    fig = Figure(figsize=(7.0, 1.0 + 1.8 * k), layout="constrained")
    axes = np.atleast_1d(fig.subplots(k, 1, squeeze=False, sharex=True)).ravel()
    steps = np.arange(chain.shape[0])
    for i, ax in enumerate(axes):
        ax.plot(steps, chain[:, :, i], color=PALETTE[2], lw=0.3, alpha=0.4)
        ax.axvspan(0, posterior.burn, color="0.85", lw=0)
        stats = posterior.stats[posterior.keys[i]]
        ax.set_title(f"{posterior.keys[i]}: R-hat {stats['r_hat']:.4f}, ESS {stats['ess']:.0f}", fontsize=9)
        unit = _key_label(posterior.keys[i], params)[len(posterior.keys[i]):].strip(" ()")
        ax.set_ylabel(f"value ({unit})" if unit else "value", fontsize=8)
        style_axes(ax)
    axes[-1].set_xlabel("step (burn-in shaded)")
    return finish_figure(fig, path, fmt)
