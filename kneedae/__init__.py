"""kneedae: a two-dimensional dynamic model of the tibiofemoral knee joint.

Layers, each importing only those above it in this list:

- :mod:`kneedae.parameters`: parameter sets (data, TOML), validation;
- :mod:`kneedae.model`: the equations, built once in CasADi;
- :mod:`kneedae.solution`: the one result type;
- :mod:`kneedae.solvers`: Newmark and IDAS, one interface;
- :mod:`kneedae.api`: ``simulate``;
- :mod:`kneedae.fitting`, :mod:`kneedae.compare`, :mod:`kneedae.studies`, :mod:`kneedae.sweep`: analysis;
- :mod:`kneedae.plots`, :mod:`kneedae.cli`: figures and the command line.
"""

from .api import METHODS, get_model, load_parameters, make_solver, simulate
from .fitting import FitError, FitResult, TargetError, Targets, fit, read_targets
from .model import KneeModel
from .parameters import ParameterError, Parameters, preset
from .solution import SimulationError, Solution
from .solvers import IdasSolver, NewmarkSolver, Solver

__version__ = "0.1.0"

__all__ = [
    "METHODS",
    "FitError",
    "FitResult",
    "IdasSolver",
    "KneeModel",
    "NewmarkSolver",
    "ParameterError",
    "Parameters",
    "SimulationError",
    "TargetError",
    "Targets",
    "Solution",
    "Solver",
    "fit",
    "get_model",
    "load_parameters",
    "make_solver",
    "preset",
    "read_targets",
    "simulate",
]
