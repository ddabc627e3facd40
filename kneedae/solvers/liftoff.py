"""A one-step method's lift-off, confirmed before it is reported as the bones separating.

A fixed step can carry the contact force N through zero in one step while the force was far from zero and
not heading there: the step's solution, not the physics, went negative (Newmark's single linearisation on
the Blankevoort preset with mu = 0.3 at dt = 1e-3 s reported a lift-off at 0.115 s from N = 60 N, where
IDAS keeps N >= 59.8 N). A lift-off is therefore checked against the trend of N over the steps before it:
where a straight line through the last two rows before the step still gives N above a quarter of its last
value at the located time, the run is solved again with a step a quarter as long. When that run also
lifts off within two of the original steps, the lift-off is reported (confirmed); when it does not, the
original run ends with the cause ``step-size`` (not a physical one) and the advice to use the smaller
step, and the events keep no lift-off. A lift-off the method has diagnosed already (Newmark's period-2h
oscillation, :func:`~kneedae.solvers.newmark.oscillation_lift_off`) keeps its diagnosis.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..errors import either, method_option, offered, option, other_methods, step_option
from ..model import EVENTS
from ..schema import MIN_DT
from ..solution import Solution, Status, Termination
from .blocks import contact_force, first

if TYPE_CHECKING:
    from .records import Run
    from .stepping import SteppingSolver

#: The lift-off event, whose plain detail a method's own diagnosis replaces.
LIFT_OFF = next(e for e in EVENTS if e.cause == "lift-off")
#: The refined run's step, as a fraction of the original.
REFINEMENT = 4
#: A lift-off disagrees with N's trend where the line through the last two rows gives N above this
#: fraction of the last value at the lift-off's time.
TREND_FRACTION = 0.25


def _against_trend(t: np.ndarray, N: np.ndarray, time: float) -> bool:
    """Whether the line through the last two of ``N`` at ``t`` gives, at ``time``, N above
    :data:`TREND_FRACTION` of its last value (the trend does not lead to zero there)."""
    slope = (N[-1] - N[-2]) / (t[-1] - t[-2])
    return bool(N[-1] > 0 and N[-1] + slope * (time - t[-1]) > TREND_FRACTION * N[-1])


def _not_a_lift_off(run: Run, sol: Solution, detail: str) -> Solution:
    """``sol`` ended as ``step-size`` (stopped) at its lift-off's time, with ``detail``, its lift-off event
    dropped."""
    term = sol.termination
    assert term is not None
    stopped = Termination(Status.STOPPED, term.time, "step-size", run.dt, detail)
    events = tuple(e for e in sol.events if not (e.terminal and e.cause == "lift-off"))
    return dataclasses.replace(sol, termination=stopped, events=events)


def disagrees_with_trend(sol: Solution) -> bool:
    """Whether ``sol``'s lift-off comes in a step that N's trend does not lead to zero in (one the method
    has explained already, Newmark's period-2h oscillation, is left as it is)."""
    term = sol.termination
    if term is None or term.cause != "lift-off" or len(sol.t) < 2 or term.detail != LIFT_OFF.detail:
        return False
    return _against_trend(sol.t, contact_force(sol.N), term.time)


def confirm_lift_off(solver: SteppingSolver, run: Run, sol: Solution) -> Solution:
    """``sol``, its lift-off confirmed by a run at a quarter of the step, or ended as ``step-size``.

    Parameters
    ----------
    solver : SteppingSolver
        The one-step solver that made ``sol``.
    run : Run
        Its run (model, parameters, step, end).
    sol : Solution

    Returns
    -------
    Solution
        ``sol`` itself when its lift-off agrees with N's trend or the refined run confirms it; else ``sol``
        with the termination ``step-size`` (status ``stopped``) naming the refined run's force there.
    """
    # Error-controlled steps locate a lift-off on N of the index-1 system under their own error test: there is
    # no fixed step to refine (and their output step is not their step).
    if getattr(solver.settings, "adaptive", False) or not disagrees_with_trend(sol):
        return sol
    term = sol.termination
    assert term is not None
    fine_dt = run.dt / REFINEMENT
    if fine_dt < MIN_DT:  # no finer step to confirm it with: the consistent N at the pose and velocity decides
        return _judged_by_consistent_force(run, sol)
    refined = type(solver)(**{**dataclasses.asdict(solver.settings), "dt": fine_dt})
    refined.post_run_checks = ()  # no second refinement of the refined run
    try:
        fine = refined.solve(run.model, run.params, run.t_end, on_failure="return")
    except Exception:  # noqa: BLE001  # the refined run cannot be made: the consistent N decides
        return _judged_by_consistent_force(run, sol)
    fine_term = fine.termination
    if fine_term is not None and fine_term.cause == "lift-off" and abs(fine_term.time - term.time) <= 2 * run.dt:
        return sol
    window = fine.t <= term.time + 2 * run.dt
    least = float(np.min(contact_force(fine.N)[window])) if np.any(window) else float("nan")
    detail = (f"N fell through zero in one step of {run.dt:g} s against its trend; a run at dt = {fine_dt:g} s "
              f"keeps N >= {least:.4g} N up to t = {term.time + 2 * run.dt:.6g} s, so this is the step's error, "
              f"not a lift-off: use {step_option(f'{fine_dt:g}')} or smaller"
              + (f" (or {method_option('idas')})" if offered("--method", "idas") else ""))
    return _not_a_lift_off(run, sol, detail)


def consistent_force(run: Run, sol: Solution, rows: np.ndarray) -> np.ndarray:
    """The contact force (the first multiplier) of the index-1 system at the pose and velocity of ``sol``'s output
    ``rows``: free of the Newton tolerance over h^2 that a one-step method's own N carries at small steps."""
    model, p, l = run.model, run.init.p, run.init.l  # noqa: E741
    out = []
    for r in rows:
        q, s, v = sol.q[r], sol.s[r], sol.v[r]
        _, _, N = model.accelerations(q, s, v, model.contact_rates(q, s, v, p), float(sol.t[r]), p, l, 0)
        out.append(first(N))
    return np.array(out)


def _judged_by_consistent_force(run: Run, sol: Solution) -> Solution:
    """``sol``'s lift-off where no finer step can confirm it (a quarter of the step is below the smallest
    step): kept where the consistent N (:func:`consistent_force`) at the last two rows heads to zero at the
    lift-off's time, else the run ends as ``step-size``: the step's own N fell through zero, the bones' did
    not (at dt = 1e-8 s on the paper's case the step's N swings between 0.3 N and 158 N, the Newton tolerance
    1e-14 m over h^2, while the consistent N stays at 83 N)."""
    term = sol.termination
    assert term is not None
    t = sol.t
    N1 = consistent_force(run, sol, np.arange(len(t) - 2, len(t)))
    if not _against_trend(t, N1, term.time):
        return sol
    detail = (f"N fell through zero in one step of {run.dt:g} s against its trend, while the contact force of the "
              f"pose and velocity there (the index-1 system) is {N1[-1]:.4g} N: at this step the method's own N "
              f"carries the Newton tolerance over h^2 (noise), so this is not a lift-off; no step a quarter as long "
              f"is allowed (the smallest is {MIN_DT:g} s) to confirm it: use "
              + either((True, f"a larger {step_option()}"), (offered("--rtol"), option("rtol", f"{1e-6:g}")),
                       *other_methods("idas")))
    return _not_a_lift_off(run, sol, detail)
