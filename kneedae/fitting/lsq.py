"""Bounded nonlinear least squares: a Levenberg-Marquardt trust region on the Gauss-Newton model.

The fit's objective is ``1/2 |r(w)|^2`` with r the weighted residuals of every experiment and J their
Jacobian, both from one evaluation of the solver's forward-sensitivity march. Each iteration solves
``(J^T J + mu D) step = -J^T r`` (D the diagonal of J^T J, floored) on the variables that are free and
not held at a bound by the gradient, clips the trial point to the bounds, and accepts it when the
objective falls by at least a small fraction of the decrease the model predicts; mu is updated by
Nielsen's rule. A trial point whose evaluation fails (a Newton solve of the march that does not
converge) counts as a rejected step. Converged when the Gauss-Newton step (mu = 0), cut at the bounds,
would lower the objective by at most :data:`OBJECTIVE_TOLERANCE` and :data:`RELATIVE_TOLERANCE` of it,
moves no free variable by more than
:data:`STEP_FLOOR`, or promises less than the objective's round-off. A variable the residuals are
insensitive to (the norm of its column of J below ``insensitive``, or 1e-8 of the largest) is held where
it is: any value is as good, and the damped step would otherwise throw it to a bound.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Converged when the Gauss-Newton step would lower the objective (half the weighted sum of squares,
#: half a chi-square) by at most this: a ten-thousandth of a standard error from the minimum, far below
#: what moves an interval (a profile's threshold is 1.92).
OBJECTIVE_TOLERANCE = 1e-8
#: ... and by at most this fraction of the objective (targets fitted exactly are followed to round-off).
RELATIVE_TOLERANCE = 1e-4
#: ... or when it moves no variable by more than this (relative 1e-10 for a log-scaled parameter).
STEP_FLOOR = 1e-10
#: Accept a step when the objective falls by this fraction of the predicted decrease.
ACCEPT = 1e-4
#: The first damping, relative to each variable's curvature (D = diag(J^T J) scales it).
MU_START = 1e-3
#: Give up when the damping exceeds this (no step decreases the objective).
MU_LIMIT = 1e16

#: The statuses :func:`least_squares` returns.
CONVERGED, MAX_ITERATIONS, MAX_TIME, STALLED, FAILED = "converged", "max_iterations", "max_time", "stalled", \
    "start_failed"

Evaluation = tuple[np.ndarray, np.ndarray]


@dataclass
class LsqResult:
    """What :func:`least_squares` found.

    Attributes
    ----------
    w : (k,) array
        The last accepted point (the start when the start itself failed).
    objective : float
        ``1/2 |r(w)|^2`` (NaN when the start failed).
    residual, jacobian : arrays or None
        r and J at ``w``.
    status : str
        :data:`CONVERGED`, :data:`MAX_ITERATIONS`, :data:`MAX_TIME`, :data:`STALLED` (no step decreases
        the objective, short of the convergence test) or :data:`FAILED` (the start cannot be evaluated).
    iterations, evaluations : int
        Iterations done and evaluations of r and J.
    """

    w: np.ndarray
    objective: float
    residual: np.ndarray | None
    jacobian: np.ndarray | None
    status: str
    iterations: int
    evaluations: int

    @property
    def converged(self) -> bool:
        return self.status == CONVERGED


def least_squares(evaluate: Callable[[np.ndarray], Evaluation | None], w0: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, *, fixed: np.ndarray | None = None, max_iter: int = 100,
                  deadline: float = math.inf, insensitive: float = 0.0) -> LsqResult:
    """Minimise ``1/2 |r(w)|^2`` over ``lower <= w <= upper``.

    Parameters
    ----------
    evaluate : callable
        ``w -> (r, J)``, or None where the residuals cannot be evaluated.
    w0 : (k,) array
        The start, inside the bounds (it is clipped to them).
    lower, upper : (k,) arrays
        Bounds (may be infinite).
    fixed : (k,) boolean array, optional
        Variables held at their start value (a profile's parameter). Default: none.
    max_iter : int, default 100
        Iterations before :data:`MAX_ITERATIONS`.
    deadline : float, default inf
        ``time.perf_counter()`` value after which :data:`MAX_TIME`.
    insensitive : float, default 0
        Hold a variable whose column of J has a norm below this (and below 1e-8 of the largest always).

    Returns
    -------
    LsqResult
    """
    w = np.clip(np.asarray(w0, dtype=float), lower, upper)
    hold = np.zeros(len(w), dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    first = evaluate(w)
    if first is None:
        return LsqResult(w, math.nan, None, None, FAILED, 0, 1)
    state = _State(w, *first, evaluations=1)
    for iteration in range(max_iter):
        g, A = state.J.T @ state.r, state.J.T @ state.J
        free = free_variables(state.w, g, lower, upper, hold | _insensitive(A, insensitive))
        if _converged(A, g, free, state.f, (state.w, lower, upper)):
            return state.result(CONVERGED, iteration)
        if time.perf_counter() > deadline:
            return state.result(MAX_TIME, iteration)
        status = _damped_step(evaluate, state, g, A, free, lower, upper, deadline)
        if status is not None:
            return state.result(status, iteration + 1)
    g, A = state.J.T @ state.r, state.J.T @ state.J
    free = free_variables(state.w, g, lower, upper, hold | _insensitive(A, insensitive))
    return state.result(CONVERGED if _converged(A, g, free, state.f, (state.w, lower, upper)) else MAX_ITERATIONS,
                        max_iter)


def _insensitive(A: np.ndarray, limit: float) -> np.ndarray:
    norms = np.sqrt(np.maximum(np.diag(A), 0.0))
    return (norms < limit) | (norms < 1e-8 * max(float(np.max(norms, initial=0.0)), 1e-300))


@dataclass
class _State:
    """The accepted point of :func:`least_squares` and its damping."""

    w: np.ndarray
    r: np.ndarray
    J: np.ndarray
    evaluations: int
    mu: float = -1.0
    nu: float = 2.0

    @property
    def f(self) -> float:
        return 0.5 * float(self.r @ self.r)

    def result(self, status: str, iterations: int) -> LsqResult:
        return LsqResult(self.w, self.f, self.r, self.J, status, iterations, self.evaluations)


def _damped_step(evaluate: Callable[[np.ndarray], Evaluation | None], state: _State, g: np.ndarray, A: np.ndarray,
                 free: np.ndarray, lower: np.ndarray, upper: np.ndarray, deadline: float) -> str | None:
    """Raise the damping until a step is accepted (None, ``state`` moved there), or a stopping status."""
    diag = np.diag(A)[free]
    diag = np.maximum(diag, 1e-12 * max(float(np.max(diag)), 1e-300))
    if state.mu < 0:
        state.mu = MU_START
    while state.mu <= MU_LIMIT:
        step = np.zeros(len(state.w))
        step[free] = np.linalg.solve(A[np.ix_(free, free)] + state.mu * np.diag(diag), -g[free])
        trial = np.clip(state.w + step, lower, upper)
        taken = trial - state.w
        predicted = -(g @ taken + 0.5 * taken @ A @ taken)
        result = None
        if predicted > 0:
            result = evaluate(trial)
            state.evaluations += 1
        if result is not None and (state.f - 0.5 * float(result[0] @ result[0])) > ACCEPT * predicted:
            rho = (state.f - 0.5 * float(result[0] @ result[0])) / predicted
            state.w, (state.r, state.J) = trial, result
            state.mu *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            state.nu = 2.0
            return None
        state.mu, state.nu = state.mu * state.nu, state.nu * 2
        if time.perf_counter() > deadline:
            return MAX_TIME
    # No step lowers the objective: converged when what the model still promises is negligible (exactly
    # fitted targets reach the round-off of their residuals before the relative tolerance), else stalled.
    promised = _promised(A, g, free, (state.w, lower, upper))[0]
    return CONVERGED if promised <= OBJECTIVE_TOLERANCE or _at_round_off(A, g, free, state.f,
                                                                         (state.w, lower, upper)) else STALLED


def free_variables(w: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                   hold: np.ndarray | None = None) -> np.ndarray:
    """The variables an iteration moves: not held, and not at a bound the descent direction points out of."""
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


def _promised(A: np.ndarray, g: np.ndarray, free: np.ndarray, box: tuple[np.ndarray, ...]) -> tuple[float, np.ndarray]:
    """The decrease the Gauss-Newton step promises, the step cut at the bounds ``box = (w, lower, upper)``
    (a variable of almost no curvature would otherwise promise a decrease far outside them), and the step."""
    step, _ = gauss_newton_step(A, g, free)
    w, lower, upper = box
    step = np.clip(w + step, lower, upper) - w
    return float(-(g @ step + 0.5 * step @ A @ step)), step


def _converged(A: np.ndarray, g: np.ndarray, free: np.ndarray, f: float, box: tuple[np.ndarray, ...]) -> bool:
    promised, step = _promised(A, g, free, box)
    # Also small against the objective itself: targets fitted exactly (noiseless) are followed to round-off.
    small = promised <= OBJECTIVE_TOLERANCE and promised <= RELATIVE_TOLERANCE * f
    return bool(small or promised <= 1e-14 * f or np.all(np.abs(step[free]) <= STEP_FLOOR))


def _at_round_off(A: np.ndarray, g: np.ndarray, free: np.ndarray, f: float, box: tuple[np.ndarray, ...]) -> bool:
    """The decrease the Gauss-Newton model promises is below the round-off of the objective."""
    return bool(_promised(A, g, free, box)[0] <= 1e-14 * f + 1e-300)
