"""Figures: of a run, of the model's geometry, of a comparison and of a fit; the animation of a run.

Figures are made with :class:`matplotlib.figure.Figure` and saved directly, without pyplot: no
backend is selected and the user's matplotlib state is left as it is. Each figure function returns
its Figure and, given a path, writes it atomically (``fmt`` png, svg or pdf; see :mod:`kneedae.style`).

- :mod:`kneedae.plots.series`: ``motion``, ``ligament_forces``, ``contact_vs_flexion`` of a run, and ``patella``
  of a run with the patella;
- :mod:`kneedae.plots.geometry`: the model at its initial pose (``kneedae show``);
- :mod:`kneedae.plots.analysis`: the work-precision figure of ``compare``, the fit's figures (the fit, the
  starts' waterfall, the profiles);
- :mod:`kneedae.plots.animation`: the animation of a run (``kneedae animate``).
"""

from importlib import import_module
from typing import Any

#: Each public name and the module that holds it, imported on first use: the figures of a run need neither the
#: fit's nor the geometry's modules (and a :class:`~kneedae.Solution` draws its own through ``series`` alone).
_HOMES = {
    "PALETTE": "..style",
    "PLOT_FILES": ".series", "plot_contact_vs_flexion": ".series", "plot_ligament_forces": ".series",
    "plot_motion": ".series", "plot_patella": ".series", "run_title": ".series", "save_plots": ".series",
    "WORK_PRECISION_OUTPUTS": ".analysis", "plot_fit": ".analysis", "plot_profiles": ".analysis",
    "plot_starts": ".analysis", "plot_work_precision": ".analysis",
    "plot_geometry": ".geometry",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(_HOMES[name], __name__), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOMES))
