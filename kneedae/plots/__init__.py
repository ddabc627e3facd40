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

from ..style import PALETTE
from .analysis import WORK_PRECISION_OUTPUTS, plot_fit, plot_profiles, plot_starts, plot_work_precision
from .geometry import plot_geometry
from .series import (
    PLOT_FILES,
    plot_contact_vs_flexion,
    plot_ligament_forces,
    plot_motion,
    plot_patella,
    run_title,
    save_plots,
)

__all__ = ["PALETTE", "PLOT_FILES", "WORK_PRECISION_OUTPUTS", "plot_contact_vs_flexion", "plot_fit", "plot_geometry",
           "plot_ligament_forces", "plot_motion", "plot_patella", "plot_profiles", "plot_starts", "plot_work_precision",
           "run_title", "save_plots"]
