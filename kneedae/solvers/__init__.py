"""Solvers: each takes a KneeModel and Parameters and returns a Solution."""

from .base import Solver
from .newmark import NewmarkSolver

__all__ = ["Solver", "NewmarkSolver"]
