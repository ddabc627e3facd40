"""The optimisers of a fit, behind one interface: a solve from a start with given noise levels.

- :class:`TrustRegion` (the default, ``optimizer="trust-region"``): the bounded trust region of
  :mod:`.lsq` (SciPy's least_squares, dogbox) on the residuals and Jacobian of
  :mod:`.residuals` (the solver's compiled forward-sensitivity march), any number of experiments;
- :class:`Ipopt` (``optimizer="ipopt"``): IPOPT on the single-shooting NLP of :mod:`.problem`, one
  experiment, the formulation kneedae had before the trust region (kept for comparison: the same
  optimum, about ten times the cost).

:class:`EngineSpec` holds what builds either from plain data, so that worker processes build their
own (the same code, the same numbers).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..api import get_model, make_solver
from ..errors import OptionError
from ..parameters import Parameters
from ..solvers import SteppingSolver
from . import lsq
from .free import FreeParameter
from .problem import FitProblem
from .residuals import ExperimentResiduals, Residuals
from .statistics import SENSITIVITY_LIMIT
from .targets import Targets

#: The optimisers a fit can use.
OPTIMIZERS = ("trust-region", "ipopt")
#: IPOPT's statuses of a solve that converged.
IPOPT_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: The limit a stopped solve reached (either optimiser's status) -> the fit's option that raises it.
STOPPED_BY = {"Maximum_Iterations_Exceeded": "max_iter", lsq.MAX_ITERATIONS: "max_iter",
              "Maximum_WallTime_Exceeded": "max_time", lsq.MAX_TIME: "max_time"}


@dataclass
class Solve:
    """One solve: where it ended (the best point found), its objective ``1/2 sum r^2`` there, its status
    (the optimiser's own) and iterations, whether it converged, and the first-order optimality and last
    step there (:class:`~.lsq.LsqResult`'s; NaN where the optimiser does not report them)."""

    w: np.ndarray
    objective: float
    status: str
    iterations: int
    converged: bool
    gradient_norm: float = math.nan
    step_norm: float = math.nan
    evaluations: int = 0
    criterion: str = ""

    @property
    def stopped_by(self) -> str | None:
        """The limit that stopped it (``max_iter`` or ``max_time``), None otherwise."""
        return None if self.converged else STOPPED_BY.get(self.status)

    @property
    def usable(self) -> bool:
        """Converged, or stopped at a limit with a finite objective: a result."""
        return math.isfinite(self.objective) and (self.converged or self.stopped_by is not None)


class Engine(Protocol):
    """What the fit asks of an optimiser."""

    name: str
    free: list[FreeParameter]

    def solve(self, w0: np.ndarray, sigmas: list[np.ndarray], deadline: float,
              fixed: np.ndarray | None = None) -> Solve:
        """Minimise from ``w0`` with the noise levels ``sigmas`` (one (m, c) array per experiment), within
        the free parameters' bounds, ``fixed`` variables held at their value, until ``deadline``
        (``time.perf_counter()``)."""

    def evaluate(self, w: np.ndarray, sigmas: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
        """The weighted residuals and their Jacobian at ``w`` (None where they cannot be evaluated)."""

    def values(self, w: np.ndarray, sigmas: list[np.ndarray]) -> np.ndarray | None:
        """The weighted residuals at ``w`` alone, those of :meth:`evaluate` without the cost of the Jacobian
        (a likelihood's; None where they cannot be evaluated)."""

    def curves(self, w: np.ndarray) -> list[np.ndarray] | None:
        """Each experiment's target columns at ``w``, (m, c) arrays."""


def bounds(free: list[FreeParameter]) -> tuple[np.ndarray, np.ndarray]:
    """The free parameters' bounds in the scaled variables."""
    pairs = np.array([f.scaled_bounds for f in free], dtype=float).reshape(len(free), 2)
    return pairs[:, 0], pairs[:, 1]


class TrustRegion:
    """The trust region on the compiled residuals (see the module docstring)."""

    name = "trust-region"

    def __init__(self, residuals: Residuals, free: list[FreeParameter], max_iter: int):
        self.residuals, self.free, self.max_iter = residuals, free, max_iter
        self.lower, self.upper = bounds(free)

    def evaluate(self, w: np.ndarray, sigmas: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
        return self.residuals(w, sigmas)

    def values(self, w: np.ndarray, sigmas: list[np.ndarray]) -> np.ndarray | None:
        return self.residuals.values(w, sigmas)

    def curves(self, w: np.ndarray) -> list[np.ndarray] | None:
        curves = self.residuals.curves(w)
        return None if curves is None else [c.y for c in curves]

    def solve(self, w0: np.ndarray, sigmas: list[np.ndarray], deadline: float,
              fixed: np.ndarray | None = None) -> Solve:
        found = lsq.least_squares(lambda w: self.residuals(w, sigmas), w0, self.lower, self.upper, fixed=fixed,
                                  max_iter=self.max_iter, deadline=deadline, insensitive=SENSITIVITY_LIMIT)
        return Solve(found.w, found.objective, found.status, found.iterations, found.converged, found.gradient_norm,
                     found.step_norm, found.evaluations, found.criterion)


class Ipopt:
    """IPOPT on the single-shooting NLP (see the module docstring)."""

    name = "ipopt"

    def __init__(self, problem: FitProblem, free: list[FreeParameter]):
        self.problem, self.free = problem, free
        self.lower, self.upper = bounds(free)

    @staticmethod
    def _sigma(sigmas: list[np.ndarray]) -> np.ndarray:
        return np.where(np.isfinite(sigmas[0]), sigmas[0], 1.0)

    def evaluate(self, w: np.ndarray, sigmas: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
        if not float(self.problem.worst(w)) <= self.problem.tolerance:
            return None
        sigma = self._sigma(sigmas)
        return np.array(self.problem.curves(w, sigma)[1]).ravel(), np.array(self.problem.sensitivity(w, sigma))

    def values(self, w: np.ndarray, sigmas: list[np.ndarray]) -> np.ndarray | None:
        if not float(self.problem.worst(w)) <= self.problem.tolerance:
            return None
        return np.array(self.problem.curves(w, self._sigma(sigmas))[1]).ravel()

    def curves(self, w: np.ndarray) -> list[np.ndarray] | None:
        if not float(self.problem.worst(w)) <= self.problem.tolerance:
            return None
        return [np.array(self.problem.curves(w, np.ones(self.problem.curves.size_in(1)))[0])]

    def solve(self, w0: np.ndarray, sigmas: list[np.ndarray], deadline: float,
              fixed: np.ndarray | None = None) -> Solve:
        lower, upper = self.lower.copy(), self.upper.copy()
        if fixed is not None:
            lower[fixed], upper[fixed] = w0[fixed], w0[fixed]
        w, status, iterations, ok = self.problem.solve(np.clip(w0, lower, upper), self._sigma(sigmas),
                                                       deadline - time.perf_counter(), lower, upper)
        found = self.evaluate(w, sigmas)
        objective = 0.5 * float(found[0] @ found[0]) if found is not None else math.nan
        optimality = lsq.optimality(w, found[1].T @ found[0], found[1], lower, upper) if found is not None \
            else math.nan
        return Solve(w, objective, status, iterations, ok and status in IPOPT_CONVERGED, optimality)


@dataclass
class EngineSpec:
    """Everything that builds a fit's optimiser, as plain data (for worker processes).

    Attributes
    ----------
    method : str
        The one-step method.
    optimizer : str
        One of :data:`OPTIMIZERS`.
    experiments : list of (Parameters, Targets, grid)
        Each experiment's case, samples and step grid.
    free : list of FreeParameter
    max_iter : int
    ipopt_options : dict
        IPOPT's extra options (``optimizer="ipopt"``).
    tolerances : list of (rtol, atol) or None
        Per experiment, the tolerances of the error-controlled run whose step sequence its grid is (None: a
        fixed-step grid); empty: every grid fixed-step.
    """

    method: str
    optimizer: str
    experiments: list[tuple[Parameters, Targets, np.ndarray]]
    free: list[FreeParameter]
    max_iter: int
    ipopt_options: Mapping[str, Any] = field(default_factory=dict)
    tolerances: list[tuple[float, float] | None] = field(default_factory=list)

    def build(self) -> Engine:
        """The optimiser (models from the default cache, compiled code from the disk cache)."""
        solver = make_solver(self.method)
        assert isinstance(solver, SteppingSolver)
        if self.optimizer == "ipopt":
            if len(self.experiments) != 1:
                raise OptionError("optimizer ipopt fits one experiment; several experiments need the trust-region "
                                  "optimizer")
            params, targets, grid = self.experiments[0]
            problem = FitProblem(solver, get_model(params), params, self.free, grid, targets, self.max_iter,
                                 self.ipopt_options)
            return Ipopt(problem, self.free)
        tolerances = self.tolerances or [None] * len(self.experiments)
        parts = [ExperimentResiduals(solver, get_model(params), params, targets, grid, self.free, tol)
                 for (params, targets, grid), tol in zip(self.experiments, tolerances)]
        return TrustRegion(Residuals(parts), self.free, self.max_iter)
