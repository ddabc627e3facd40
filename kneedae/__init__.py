"""kneedae: a two-dimensional dynamic model of the tibiofemoral knee joint.

Layers, each importing only those above it in this list:

- :mod:`kneedae.errors`, :mod:`kneedae.schema`, :mod:`kneedae.parameters`: errors, the parameter
  schema, parameter sets (data, TOML) and their validation; :mod:`kneedae.style`: what every figure
  shares (palette, units, what differs from the preset, atomic saving);
- :mod:`kneedae.codegen`, :mod:`kneedae.messages`: compiled CasADi code, CasADi's own messages;
- :mod:`kneedae.model`: the equations, built once in CasADi, and the model's events;
- :mod:`kneedae.cache`: built models and compiled code, in one bounded object;
- :mod:`kneedae.catalogue`: the parameter catalogue (``kneedae params``, :func:`params`);
- :mod:`kneedae.solution`: the one result type, and :func:`load_run` reading a written run back;
- :mod:`kneedae.solvers`: the shared run loop and its integrators (Newmark, IDAS);
- :mod:`kneedae.api`: ``simulate``, ``make_solver``, ``load_parameters``;
- :mod:`kneedae.fitting`, :mod:`kneedae.compare`, :mod:`kneedae.sweep`, :mod:`kneedae.paper`: analyses;
- :mod:`kneedae.plots`, :mod:`kneedae.cli`: figures, the animation and the command line.
"""

from ._version import __version__
from .api import METHODS, get_model, load_parameters, make_solver, simulate
from .cache import Cache, clear_cache, default_cache
from .errors import (
    FitError,
    KneedaeError,
    OptionError,
    ParameterError,
    SimulationError,
    SpecError,
    SweepAborted,
    SweepError,
    SweepInterrupted,
    TargetError,
)
from .model import KneeModel
from .parameters import Parameters, preset, preset_names
from .solution import EventRecord, Solution, Status, Termination, load_run
from .solvers import IdasSolver, NewmarkSolver, Solver

__all__ = [
    "METHODS",
    "__version__",
    "Cache",
    "EventRecord",
    "FitError",
    "IdasSolver",
    "KneeModel",
    "KneedaeError",
    "NewmarkSolver",
    "OptionError",
    "ParameterError",
    "Parameters",
    "SimulationError",
    "Solution",
    "Solver",
    "SpecError",
    "Status",
    "SweepAborted",
    "SweepError",
    "SweepInterrupted",
    "TargetError",
    "Termination",
    "clear_cache",
    "default_cache",
    "get_model",
    "load_parameters",
    "load_run",
    "make_solver",
    "params",
    "plot_geometry",
    "preset",
    "preset_names",
    "simulate",
]


def __getattr__(name: str):
    # The fit's names, imported on first use (the fitting package is not needed to simulate).
    if name in ("fit", "FitResult", "Targets", "read_targets"):
        from . import fitting

        return getattr(fitting, name)
    if name in ("params", "ParameterInfo"):  # the catalogue reads the preset: on first use
        from . import catalogue

        return getattr(catalogue, name)
    if name == "plot_geometry":  # figures import matplotlib, which a run does not need
        from .plots import plot_geometry

        return plot_geometry
    raise AttributeError(f"module 'kneedae' has no attribute {name!r}")
