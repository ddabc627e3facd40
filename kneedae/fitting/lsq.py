"""Bounded nonlinear least squares: SciPy's least_squares on the fit's residuals.

The fit's objective is ``1/2 |r(w)|^2`` with r the weighted residuals of every experiment and J their
Jacobian, both from one evaluation of the solver's forward-sensitivity march. It is minimised by
:func:`scipy.optimize.least_squares` (``method="dogbox"`` within the bounds, ``x_scale="jac"``: each
variable scaled by the norm of its column of J), whose tests of convergence are MINPACK's, on the
problem's own scale: the relative decrease of the objective (actual and predicted) below :data:`FTOL`,
the relative step below :data:`XTOL`, or the scaled gradient below :data:`GTOL`. Those tests look at one
step, which a trust region shrunk in a curved valley makes small before the minimum, so a search that
passes them is checked with one Gauss-Newton step and started again from its best point (a fresh trust
region) while that step would move a parameter by more than :data:`SHORT` of its standard error. A trial
point whose evaluation fails (a Newton solve of the march that does not converge) has infinite
residuals, which the method answers by shrinking its trust region. An iteration is an evaluation of J
(one per accepted step); a search stops at ``max_iter`` of them, or at a deadline, with the best point
found.

Measured (studies/fit_coverage.py, docs/fit-your-data.md): the hand-written Levenberg-Marquardt trust
region this replaced ended 106 of 180 fits of the study's cells (3 of 20 of flexion and contact force
with the noise estimated), SciPy's ended all of them; "trf" (the reflective method) crawled towards an
active bound where "dogbox" takes the variable onto it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: SciPy's method: the dogleg in a rectangular trust region, which takes a variable onto its bound and
#: holds it there; the trust-region reflective method ("trf") stays strictly inside and crawled towards
#: an active bound (a fit of flexion alone with two stiffnesses on their bounds: stopped at 100
#: iterations, against 26 to convergence with "dogbox"; docs/fit-your-data.md).
METHOD = "dogbox"
#: MINPACK's tolerances, as :func:`scipy.optimize.least_squares` takes them: converged when the objective
#: falls by less than FTOL of itself in a step and the model predicts no more, when a step moves the
#: scaled variables by less than XTOL of their size, or when the scaled gradient is below GTOL.
FTOL, XTOL, GTOL = 1e-8, 1e-8, 1e-8

#: The statuses :func:`least_squares` returns: converged, stopped at the iteration limit or at the
#: deadline, or the start could not be evaluated.
CONVERGED, MAX_ITERATIONS, MAX_TIME, FAILED = "converged", "max_iter", "max_time", "start_failed"

#: Searches from the best point again at most this often when the convergence tests passed but one
#: Gauss-Newton step would still move a parameter by more than :data:`SHORT` of its standard error.
MAX_RESTARTS = 3
#: ... that fraction.
SHORT = 1e-3

Evaluation = tuple[np.ndarray, np.ndarray]


@dataclass
class LsqResult:
    """What :func:`least_squares` found.

    Attributes
    ----------
    w : (k,) array
        The best point evaluated (the start when the start itself failed).
    objective : float
        ``1/2 |r(w)|^2`` (NaN when the start failed).
    residual, jacobian : arrays or None
        r and J at ``w``.
    status : str
        :data:`CONVERGED`, :data:`MAX_ITERATIONS`, :data:`MAX_TIME` or :data:`FAILED`.
    iterations, evaluations : int
        Evaluations of J (iterations) and of r.
    gradient_norm : float
        The first-order optimality at ``w``: the largest component of the gradient ``J^T r`` in the
        variables scaled as the search scales them (``x_scale="jac"``: over the norm of the column of J),
        leaving out a variable on a bound the gradient presses it against (zero at a constrained minimum).
    step_norm : float
        The length of the last accepted step, in the scaled variables (0 without one).
    criterion : str
        What ended the search: ``ftol``, ``xtol``, ``gtol`` (several joined by ``+``), or the status.
    """

    w: np.ndarray
    objective: float
    residual: np.ndarray | None
    jacobian: np.ndarray | None
    status: str
    iterations: int
    evaluations: int
    gradient_norm: float = math.nan
    step_norm: float = math.nan
    criterion: str = ""

    @property
    def converged(self) -> bool:
        return self.status == CONVERGED


class _Stop(Exception):
    """Raised inside SciPy's search to end it at a limit (SciPy has no deadline)."""

    def __init__(self, status: str):
        super().__init__(status)
        self.status = status


#: SciPy's termination codes that mean converged, and the test that ended the search.
_CRITERIA = {1: "gtol", 2: "ftol", 3: "xtol", 4: "ftol+xtol"}


class _Search:
    """The evaluations of one search: each point's (r, J) evaluated once, the best kept, the limits."""

    def __init__(self, evaluate: Callable[[np.ndarray], Evaluation | None], w_start: np.ndarray, move: np.ndarray,
                 first: Evaluation, max_iter: int, deadline: float):
        self.evaluate, self.w_start, self.move = evaluate, w_start, move
        self.max_iter, self.deadline = max_iter, deadline
        self.size = len(first[0])
        self.key: bytes = w_start[move].tobytes()  # the point last evaluated, and its value
        self.value: Evaluation | None = first
        self.best: tuple[np.ndarray, float, Evaluation] = (w_start, 0.5 * float(first[0] @ first[0]), first)
        self.last_step = 0.0
        self.evaluations, self.jacobians = 1, 0

    def at(self, x: np.ndarray) -> Evaluation | None:
        key = np.asarray(x, dtype=float).tobytes()
        if key != self.key:
            if time.perf_counter() > self.deadline:
                raise _Stop(MAX_TIME)
            w = self.w_start.copy()
            w[self.move] = x
            self.key, self.value = key, self.evaluate(w)
            self.evaluations += 1
            if self.value is not None and np.all(np.isfinite(self.value[0])):
                f = 0.5 * float(self.value[0] @ self.value[0])
                if f < self.best[1]:
                    self.last_step = float(np.linalg.norm(_scaled(self.best[2][1][:, self.move])
                                                          * (w - self.best[0])[self.move]))
                    self.best = (w, f, self.value)
        return self.value

    def residual(self, x: np.ndarray) -> np.ndarray:
        value = self.at(x)
        return value[0] if value is not None else np.full(self.size, np.inf)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        if self.jacobians >= self.max_iter:
            raise _Stop(MAX_ITERATIONS)
        self.jacobians += 1
        value = self.at(x)
        return value[1][:, self.move] if value is not None else np.zeros((self.size, int(self.move.sum())))


def _scaled(J: np.ndarray) -> np.ndarray:
    """The scale of each variable, ``x_scale="jac"``'s: the norm of its column of J (1 where zero)."""
    norms = np.linalg.norm(J, axis=0)
    return np.where(norms > 0, norms, 1.0)


def least_squares(evaluate: Callable[[np.ndarray], Evaluation | None], w0: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, *, fixed: np.ndarray | None = None, max_iter: int = 100,
                  deadline: float = math.inf, insensitive: float = 0.0) -> LsqResult:
    """Minimise ``1/2 |r(w)|^2`` over ``lower <= w <= upper``.

    Parameters
    ----------
    evaluate : callable
        ``w -> (r, J)``, or None where the residuals cannot be evaluated.
    w0 : (k,) array
        The start (clipped to the bounds).
    lower, upper : (k,) arrays
        Bounds (may be infinite), lower below upper.
    fixed : (k,) boolean array, optional
        Variables held at their start value (a profile's parameter). Default: none.
    max_iter : int, default 100
        Iterations (evaluations of J) before :data:`MAX_ITERATIONS`.
    deadline : float, default inf
        ``time.perf_counter()`` value after which :data:`MAX_TIME`.
    insensitive : float, default 0
        Hold a variable whose column of J at the start has a norm below this (and below 1e-8 of the
        largest always): any value is as good, and it stays where it is.

    Returns
    -------
    LsqResult
    """
    from scipy.optimize import least_squares as scipy_least_squares

    w_start = np.clip(np.asarray(w0, dtype=float), lower, upper)
    hold = np.zeros(len(w_start), dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool).copy()
    first = evaluate(w_start)
    if first is None or not np.all(np.isfinite(first[0])):
        return LsqResult(w_start, math.nan, None, None, FAILED, 0, 1, criterion=FAILED)
    norms = np.linalg.norm(first[1], axis=0)
    hold |= (norms < insensitive) | (norms < 1e-8 * max(float(np.max(norms, initial=0.0)), 1e-300))
    move = ~hold
    search = _Search(evaluate, w_start, move, first, max_iter, deadline)
    status, criterion = CONVERGED, "no free variable"
    for _ in range(MAX_RESTARTS + 1) if move.any() else ():
        try:
            found = scipy_least_squares(search.residual, search.best[0][move], jac=search.jacobian,
                                            bounds=(lower[move], upper[move]), method=METHOD, x_scale="jac",
                                            ftol=FTOL, xtol=XTOL, gtol=GTOL, max_nfev=10 * max_iter + 10)
            status = CONVERGED if found.status > 0 else MAX_ITERATIONS
            criterion = _CRITERIA.get(found.status, status)
        except _Stop as stop:
            status = criterion = stop.status
        w, _, (r, J) = search.best
        if status != CONVERGED or not short_of_minimum(w, J.T @ r, J.T @ J, lower, upper, move):
            break
        criterion += ", restarted"  # the tests passed on a step the trust region had shrunk: again from here
    w, f, (r, J) = search.best
    return LsqResult(w, f, r, J, status, search.jacobians, search.evaluations,
                     optimality(w, J.T @ r, J, lower, upper, move), search.last_step, criterion)


def short_of_minimum(w: np.ndarray, g: np.ndarray, A: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                     move: np.ndarray) -> bool:
    """Whether one Gauss-Newton step (cut at the bounds, on the ``move`` variables not held at a bound by
    the gradient) would move a determined variable by more than :data:`SHORT` of its standard error:
    MINPACK's tests look at one step, which a trust region shrunk in a curved valley makes small long
    before the minimum."""
    span = np.where(np.isfinite(upper - lower), upper - lower, 1.0)
    near_lower, near_upper = (w - lower <= 1e-8 * span) & (g > 0), (upper - w <= 1e-8 * span) & (g < 0)
    free = move & ~near_lower & ~near_upper
    step, se = gauss_newton_step(A, g, free)
    step = np.clip(w + step, lower, upper) - w
    determined = free & np.isfinite(se) & (se > 0)
    return bool(np.any(np.abs(step[determined]) > SHORT * se[determined]))


def optimality(w: np.ndarray, g: np.ndarray, J: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               move: np.ndarray | None = None) -> float:
    """The largest component of the gradient ``g`` in the scaled variables (each over the norm of its column
    of ``J``), over the ``move`` variables not on a bound that ``g`` presses them against."""
    span = np.where(np.isfinite(upper - lower), upper - lower, 1.0)
    pressed = ((w - lower <= 1e-10 * span) & (g > 0)) | ((upper - w <= 1e-10 * span) & (g < 0))
    keep = ~pressed if move is None else move & ~pressed
    scaled = np.abs(g) / _scaled(J)
    return float(np.max(scaled[keep], initial=0.0))


def free_variables(w: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                   hold: np.ndarray | None = None) -> np.ndarray:
    """The variables a Gauss-Newton step moves: not held, and not at a bound the descent direction points out of."""
    at_lower = (w <= lower) & (g > 0)
    at_upper = (w >= upper) & (g < 0)
    out = ~at_lower & ~at_upper
    return out if hold is None else out & ~hold


def gauss_newton_step(A: np.ndarray, g: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton step on the ``free`` variables and their standard errors (sqrt of the diagonal of
    the inverse of ``A``, infinite where ``A`` does not determine a variable)."""
    step, se = np.zeros(len(g)), np.full(len(g), math.inf)
    if free.any():
        block = A[np.ix_(free, free)]
        inverse = np.linalg.pinv(block, rcond=1e-15, hermitian=True)
        step[free] = -inverse @ g[free]
        var = np.diag(inverse)
        se[free] = np.where(var > 0, np.sqrt(np.maximum(var, 0.0)), math.inf)
    return step, se
