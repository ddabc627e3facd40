"""Step-size control, apart from the methods it steers (diffrax's step-size controllers, SciPy's ``_step_impl``
around its error norm): what decides the next step and when a run cannot go on.

- :class:`Halving`, for fixed steps: a step whose Newton solve fails (its scaled residual not within ``abstol``,
  or not finite) is done again as two half steps, recursively, up to ``max_halvings`` times (then
  :class:`GiveUp`); and a budget of retries that ends a run that stalls (:data:`RETRIES_PER_STEP` for every step
  marched, plus :data:`RETRY_ALLOWANCE`; counted in steps, never in seconds, so the same run always stops at
  the same place).
- :class:`ErrorControl`, for error-controlled steps: the step and its limits between two compiled pieces of
  attempts (the acceptance test and the next step are inside the compiled attempts,
  :mod:`kneedae.solvers.adaptive`): the smallest step (the round-off of t), a step that would take more than
  :data:`~kneedae.schema.MAX_STEPS` steps to the end for :data:`~kneedae.solvers.adaptive.COLLAPSE_CHUNKS` pieces
  in a row, and the number of accepted steps.
- :func:`error_control_stops`, the landing policy of error-controlled steps on the model's discontinuities.

Each works on plain numbers and callables, so each is tested on a dummy problem (tests/solvers/test_control.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import either, other_methods, step_option
from ..schema import MAX_STEPS
from .adaptive import COLLAPSE_CHUNKS, FIRST_STEP, STOP_GAP, smallest_step
from .grid import SAME_TIME
from .records import Failure

#: Retries a run may spend per step marched (plus the allowance) before it counts as stalled.
RETRIES_PER_STEP = 4
#: Retries any run may spend, whatever its length (a hard stretch at the start of a short run).
RETRY_ALLOWANCE = 5000

#: One step: ``(x, t1, h) -> (x_new, worst, g)``, the state after a step of ``h`` ending at ``t1``, its largest
#: scaled residual and the event indicators there.
StepFunction = Callable[[np.ndarray, float, float], tuple[np.ndarray, np.ndarray, np.ndarray]]


class GiveUp(Exception):
    """A step that no halving made converge: from ``time``, the smallest step tried ``h``."""

    def __init__(self, time: float, h: float):
        super().__init__(time, h)
        self.time, self.h = time, h


class Halving:
    """Fixed steps' control: a failed step split in two, recursively, and the budget of those retries.

    Parameters
    ----------
    step : callable
        One step (:data:`StepFunction`).
    abstol : float
        The largest scaled residual of a converged step.
    max_halvings : int
        How deep a step may be split before the run gives up.
    """

    def __init__(self, step: StepFunction, abstol: float, max_halvings: int):
        self.step, self.abstol, self.max_halvings = step, abstol, max_halvings
        #: Steps split in two so far (each split counts once).
        self.retries = 0

    def converged(self, worst: np.ndarray) -> np.ndarray:
        """Whether each step's largest scaled residual is within ``abstol`` (False for NaN)."""
        return np.asarray(worst) <= self.abstol

    def take(self, x: np.ndarray, t0: float, t1: float, depth: int = 0) -> tuple[np.ndarray, float, np.ndarray]:
        """The step from ``x`` over [t0, t1], split in two while it fails: the state, the largest residual of its
        parts, the indicators at its end.

        Raises
        ------
        GiveUp
            A part of the step failed at depth ``max_halvings``.
        """
        x_new, worst, g = (np.array(r).ravel() for r in self.step(x, t1, t1 - t0))
        if worst[0] <= self.abstol:
            return x_new, float(worst[0]), g
        if depth >= self.max_halvings:
            raise GiveUp(t0, t1 - t0)
        self.retries += 1
        mid = 0.5 * (t0 + t1)
        x_mid, w1, _ = self.take(x, t0, mid, depth + 1)
        x_end, w2, g_end = self.take(x_mid, mid, t1, depth + 1)
        return x_end, max(w1, w2), g_end

    def stalled(self, done: int, time: float) -> Failure | None:
        """The failure of a run that has spent its budget of retries after ``done`` steps (at ``time``), or None."""
        budget = RETRIES_PER_STEP * done + RETRY_ALLOWANCE
        if self.retries <= budget:
            return None
        return Failure(time, "stall", float(self.retries),
                       f"{self.retries} step retries (halvings) in {done} steps, beyond the budget of "
                       f"{RETRIES_PER_STEP} a step and {RETRY_ALLOWANCE}: the run stalls on steps it cannot take; "
                       + either((True, f"a smaller step ({step_option()})"),
                                (True, "a larger friction.slip_velocity"),
                                *other_methods("idas")))


class ErrorControl:
    """Error-controlled steps' state between compiled pieces, and the limits that end a run.

    Parameters
    ----------
    t_end : float
        The horizon (s).
    max_step : float or None
        The largest step asked for (None: the horizon).
    """

    def __init__(self, t_end: float, max_step: float | None):
        self.t_end = t_end
        #: The largest step (s).
        self.h_max = min(max_step or t_end, t_end)
        #: The next step to try, and the step the state was made with (s).
        self.h = self.h_x = min(FIRST_STEP, self.h_max)
        #: The smallest step: the round-off of t (a max_step asked below it moves it down).
        self.h_min = min(smallest_step(t_end), 0.1 * self.h_max)
        self.collapsing = 0  # pieces in a row at a step that would take more than MAX_STEPS steps to the end
        self.collapsed_h = 0.0  # the step below the round-off of t that a piece's accepted nodes held

    def collapsed(self, t: float, times: np.ndarray, states: np.ndarray, t_stop: float) -> int | None:
        """The first of a piece's accepted nodes (``times``, ``states``, after ``t``) made by a step below the
        round-off of t (``h_min``) that does not land on the stop, or whose state is not finite: None where there
        is none. The steps of a controller that collapsed carry nothing but round-off (at rtol 1e-14 on the
        paper's case, steps of 1e-17 s with N of 1e19 N), whose event indicators would read as an event; the run
        fails with cause ``step-size`` there."""
        if not len(times):
            return None
        steps = np.diff(np.concatenate([[t], times]))
        landed = np.abs(times - t_stop) <= SAME_TIME * max(1.0, t_stop)
        bad = ((steps < self.h_min) & ~landed) | ~np.all(np.isfinite(states), axis=1)
        if not bad.any():
            return None
        first = int(np.argmax(bad))
        finite = np.isfinite(steps[first]) and np.all(np.isfinite(states[first]))
        self.collapsed_h = float(steps[first]) if finite else 0.0  # (0: the failure's "below h_min" either way)
        return first

    def limit(self, t: float, nodes: int, finite: bool, collapsed: bool, advice: str) -> Failure | None:
        """After a piece, at ``t`` with ``nodes`` accepted nodes and the step :attr:`h`: the failure of a step that
        collapsed (below ``h_min``, ``collapsed`` in the piece, a state not ``finite``, or for
        :data:`~kneedae.solvers.adaptive.COLLAPSE_CHUNKS` pieces in a row a step that would take more than
        :data:`~kneedae.schema.MAX_STEPS` steps to the end: cause ``step-size``) or of too many steps (``steps``);
        None where the run goes on. ``advice`` ends the first message."""
        h = self.h
        self.collapsing = self.collapsing + 1 if nodes + (self.t_end - t) / h > MAX_STEPS else 0
        if h < self.h_min or self.collapsing >= COLLAPSE_CHUNKS or not finite or collapsed:
            limit = f"below {self.h_min:.3g} s, the round-off of t" if h < self.h_min or not np.isfinite(h) else \
                f"to {h:.3g} s, a step that would take more than {MAX_STEPS:,} steps to t = {self.t_end:g} s"
            return Failure(t, "step-size", h, f"the step size fell {limit}, at t = {t:.6g} s: {advice}")
        if nodes > MAX_STEPS:
            return Failure(t, "steps", float(nodes), f"more than {MAX_STEPS:,} accepted steps before t = {t:.6g} s "
                           "(the number in value); a looser rtol, or idas")
        return None


@dataclass(frozen=True)
class Landing:
    """A time a method's steps land on: a discontinuity of the forcing, where the method starts again when the
    forcing ``jump`` s there."""

    time: float
    jump: bool


def error_control_stops(discontinuities: Sequence[Landing], t_end: float) -> list[Landing]:
    """The discontinuities error-controlled steps land on: each of ``discontinuities`` (in time order), but none
    within :data:`~kneedae.solvers.adaptive.STOP_GAP` (of the horizon, of 1 s at least) of the one before, of
    the start or of the end: landing on both would force a step that short, and the damped methods' steps lose
    their accuracy below about 1e-7 s after steps of 1e-5 s (a table's rows 1e-8 s apart cost generalized-alpha
    at rtol 1e-6 a flexion error of 8e-4 deg, 1e-10 s apart 2.5 deg; 1e-7 s apart 4.7e-6 deg, as without the
    second row). A jump takes the place of a kink just before it."""
    gap = STOP_GAP * max(1.0, t_end)
    kept: list[Landing] = []
    for d in discontinuities:
        if t_end - d.time < gap:
            break
        before = kept[-1].time if kept else 0.0
        if d.time - before >= gap:
            kept.append(Landing(d.time, d.jump))
        elif d.jump and kept and not kept[-1].jump and d.time - (kept[-2].time if len(kept) > 1 else 0.0) >= gap:
            kept[-1] = Landing(d.time, True)
    return kept
