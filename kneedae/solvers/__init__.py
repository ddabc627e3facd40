"""Solvers: each takes a KneeModel and Parameters and returns a Solution."""

from .base import Solver
from .idas import IdasSolver
from .newmark import NewmarkSolver

__all__ = ["Solver", "NewmarkSolver", "IdasSolver"]
