"""Solvers: each takes a KneeModel and Parameters and returns a Solution (see :mod:`.base`)."""

from .alpha import AlphaParameters, GeneralizedAlphaSettings, GeneralizedAlphaSolver, HHTSettings, HHTSolver
from .base import Settings, Solver
from .grid import time_grid
from .idas import IdasSettings, IdasSolver, IdasStats
from .newmark import NewmarkSettings, NewmarkSolver
from .onestep import SteppingSettings, SteppingStats
from .records import Failure, Located, March, Run
from .scheme import Scheme
from .stepping import SteppingSolver

__all__ = ["AlphaParameters", "GeneralizedAlphaSettings", "GeneralizedAlphaSolver", "HHTSettings", "HHTSolver",
           "Failure", "IdasSettings", "IdasSolver", "IdasStats", "Located", "March", "NewmarkSettings",
           "NewmarkSolver", "Run", "Scheme", "Settings", "Solver", "SteppingSettings", "SteppingSolver",
           "SteppingStats", "time_grid"]
