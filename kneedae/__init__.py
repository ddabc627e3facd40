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
    UnknownName,
)
from .model import KneeModel
from .parameters import Parameters, preset, preset_names
from .solution import EventRecord, Solution, Status, Termination, load_run
from .solvers import IdasSolver, NewmarkSolver, Solver

#: The names imported on first use: what a run does not need (the fit's SciPy, the figures' matplotlib, the
#: analyses), each the Python entry point of a command (``kneedae fit``: :func:`fit`, ``kneedae compare``:
#: :func:`compare_methods`, ``kneedae sweep``: :func:`run_sweep`, ``kneedae design``: :func:`design_load`,
#: ``kneedae study``: :func:`run_study` and :func:`write_report`, ``kneedae show``: :func:`plot_geometry`,
#: ``kneedae animate``: :func:`animate`, ``kneedae params``: :func:`params`, ``kneedae test``: :func:`drawer_test`,
#: :func:`passive_flexion` and :func:`calibrate_laxity`) or what it returns or reads.
LAZY = {
    "fit": ("fitting", "fit"), "FitResult": ("fitting", "FitResult"), "Experiment": ("fitting", "Experiment"),
    "Targets": ("fitting", "Targets"), "read_targets": ("fitting", "read_targets"),
    "params": ("catalogue", "params"), "ParameterInfo": ("catalogue", "ParameterInfo"),
    "compare_methods": ("compare", "compare"), "Comparison": ("compare", "Comparison"),
    "run_sweep": ("sweep", "run_sweep"), "load_spec": ("sweep", "load_spec"), "SweepResult": ("sweep", "SweepResult"),
    "SweepSpec": ("sweep", "SweepSpec"),
    "design_load": ("design", "design"), "DesignSpec": ("design", "DesignSpec"),
    "run_study": ("paper", "run_study"), "write_report": ("paper", "write_report"),
    "plot_geometry": ("plots", "plot_geometry"), "save_plots": ("plots", "save_plots"),
    "animate": ("plots.animation", "animate"),
    "drawer_test": ("clinical", "drawer_test"), "passive_flexion": ("clinical", "passive_flexion"),
    "calibrate_laxity": ("clinical.calibrate", "calibrate"), "DrawerResult": ("clinical", "DrawerResult"),
    "PassiveResult": ("clinical", "PassiveResult"), "Calibration": ("clinical", "Calibration"),
}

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
    "UnknownName",
    "Termination",
    "clear_cache",
    "default_cache",
    "get_model",
    "load_parameters",
    "load_run",
    "make_solver",
    "preset",
    "preset_names",
    "simulate",
    *LAZY,
]


def __getattr__(name: str):
    # The fit (SciPy), the figures (matplotlib), the catalogue (it reads the preset) and the analyses: on first use.
    if name in LAZY:
        from importlib import import_module

        module, attribute = LAZY[name]
        return getattr(import_module(f".{module}", __name__), attribute)
    raise AttributeError(f"module 'kneedae' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(LAZY))
