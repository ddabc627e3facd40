"""Every one-step run's estimate of its own error, and the rule that no run is ``complete`` without one.

A run is marched again with twice and with four times its step (three quarters of the work again, in marches
that neither search for events nor keep states, :func:`~kneedae.solvers.estimate.coarse_outputs`).
The methods are of second order, where the difference of the first two is three times the error of the run
(Richardson); where stick-slip friction or a jump of the load lowers the order that the three runs show, the
estimate takes the order observed (:func:`step_doubling`). It is the largest error over the run, for the flexion
and for every force (:func:`force_columns`). An error-controlled run is estimated alike, on the steps it
accepted (the march on them against the marches on every second and every fourth of them), every output read
as the run's output reads it (N of the index-1 system).

The rule (the same for every method, fixed step or tolerance): a run whose estimated error exceeds
:data:`MARGIN` of :data:`FLEXION_LIMIT` in flexion or of :data:`FORCE_LIMIT` of a force's peak is ``suspect``,
with a line that names the estimate and the step or the tolerance that would meet the limits (:func:`verdict`).
Measured against IDAS at rtol 1e-10: ``studies/accuracy_contract_benchmark.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import either, offered, option, step_option
from ..solution import Record

#: The largest estimated error in flexion (deg) a complete run may carry.
FLEXION_LIMIT = 0.01
#: The largest estimated error in a force, as a fraction of that force's peak magnitude.
FORCE_LIMIT = 0.01
#: The estimate is held against the limits times this margin: a run is complete only where its estimate is within
#: 0.8 of each limit. Measured: the estimate is within a factor 1.5 of the truth on the compare cases
#: (docs/integrators.md), and read 0.89 of the true flexion error on a short intense pulse whose smooth end a
#: fixed step lands on (tests/cli/test_fuzz.py, seed 11 case 12: 0.0099 deg estimated, 0.0111 deg true).
MARGIN = 0.8
#: The order of the one-step methods (Richardson's 2^p - 1 = 3), and the lowest observed order the estimate
#: takes (an order below it, from runs too coarse to show one, reads as it: the estimate is then the difference
#: of the runs, a first-order method's error). Measured against IDAS at rtol 1e-10 on the same runs
#: (studies/accuracy_contract_benchmark.py --candidates, studies/table_fuzz.py, tests/cli/fuzzing.py's intense
#: pulses): a bound of 1 keeps the estimate within a factor 3 of the truth more often than 0.4 or 0.7 with no run
#: complete beyond the claim; at 1.5, or at order 2 throughout, a table's jump next to a node (table_fuzz seed 1
#: case 14, seed 34 case 20) is complete 0.010-0.013 deg off.
ORDER = 2
MIN_ORDER = 1.0
#: ``method`` of a one-step run's estimate.
METHOD = "step doubling"
#: The rtol suggested beside a --dt: on the paper's case the error-controlled methods' flexion error is
#: about 20 rtol deg and their force errors below 0.5 % of the peak at rtol 1e-3 (docs/integrators.md).
SUGGESTED_RTOL = 1e-5


@dataclass(frozen=True)
class ErrorEstimate(Record):
    """A run's estimate of its own error (``error_estimate`` in summary.json).

    Attributes
    ----------
    method : str
        ``step doubling`` (a one-step method, fixed step or tolerance: Richardson against the run at twice the
        step) or ``tolerance`` (IDAS, or an error-controlled run whose step doubling could not be made: the
        tolerances its local error was held to).
    flexion_deg : float or None
        The largest estimated error in flexion (deg) over the run; None where not estimated.
    forces : dict of str to float
        The largest estimated error of each force (N): ``contact_force`` and ``force_<ligament>``.
    relative_force : float or None
        The largest of the force errors as a fraction of that force's peak magnitude.
    worst_force : str or None
        The force it is.
    rtol, atol : float or None
        The tolerances of an error-controlled run.
    order : float or None
        The order observed in flexion (from the runs at twice and four times the step).
    """

    method: str
    flexion_deg: float | None = None
    forces: dict[str, float] = field(default_factory=dict)
    relative_force: float | None = None
    worst_force: str | None = None
    rtol: float | None = None
    atol: float | None = None
    order: float | None = None


#: How many times at most a run whose step is the default's is marched again at the step its estimate advises
#: (:meth:`~kneedae.solvers.base.Solver.solve` with ``refine``); a run still beyond the claim then stays suspect.
REFINEMENTS = 2


@dataclass(frozen=True)
class StepChoice(Record):
    """How a run whose step was the default's chose it (``step_choice`` in summary.json; null where the run kept
    the step it was given).

    Attributes
    ----------
    first_dt : float
        The default's first step (s): ``simulation.dt`` of the presets.
    dt : float
        The step of the run returned (s), chosen from the estimate of the run before it (:func:`refined_step`).
    runs : int
        The runs made, the first included (at most 1 + :data:`REFINEMENTS`).
    steps : int
        The steps of every run together: the cost of the choice, the first run's included.
    first_excess : float
        The first run's estimate as a multiple of what a complete run may carry (:func:`excess`; beyond 1).
    complete : bool
        Whether the run returned is complete.
    """

    first_dt: float
    dt: float
    runs: int
    steps: int
    first_excess: float
    complete: bool


def error_controlled() -> tuple[bool, str]:
    """Error-controlled steps as a way out for :func:`~kneedae.errors.either`: :data:`SUGGESTED_RTOL`, offered
    where the caller takes a tolerance."""
    return offered("--rtol"), f"{option('rtol', f'{SUGGESTED_RTOL:g}')} (error-controlled steps)"


def force_columns(output_names: tuple[str, ...] | list[str]) -> list[str]:
    """The forces the rule looks at: the contact force, every ligament's and muscle's, and with the patella the
    patellofemoral contact force and the tendon's."""
    return [c for c in output_names if c in ("contact_force", "pf_contact_force", "tendon_force")
            or c.startswith("force_")]


def step_doubling(names: list[str] | tuple[str, ...], fine: np.ndarray, coarse: np.ndarray,
                  pair: tuple[np.ndarray, np.ndarray] | None, peaks: np.ndarray,
                  unseen: np.ndarray | None = None) -> ErrorEstimate:
    """The estimate from the outputs of a run (``fine``) and of the run at twice its step (``coarse``) at the
    same times, the runs at twice and four times the step at the same times (``pair``, for the observed order),
    each output's peak magnitude over the fine run (``peaks``), and errors of each output that step doubling
    cannot see, added (``unseen``).

    The error of the fine run is ``max |fine - coarse| / (2^p - 1)`` with p the order observed in the
    ratio of the two differences, within [:data:`MIN_ORDER`, :data:`ORDER`]: where friction's stick-slip
    or a jump lowers the order, the estimate grows with it (at order 2 it is Richardson's third).
    """
    columns = list(names)
    near = np.max(np.abs(fine - coarse), axis=0) if len(fine) else np.zeros(len(columns))
    order = np.full(len(columns), float(ORDER))
    if pair is not None:
        far = np.max(np.abs(pair[0] - pair[1]), axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            observed = np.log2(far / near)
        order = np.clip(np.where(np.isfinite(observed), observed, ORDER), MIN_ORDER, ORDER)
    worst = near / (2**order - 1) + (unseen if unseen is not None else 0.0)
    forces = {c: float(worst[columns.index(c)]) for c in force_columns(columns)}
    relative = {c: forces[c] / max(float(peaks[columns.index(c)]), 1e-12) for c in forces}
    worst_force = max(relative, key=lambda c: relative[c]) if relative else None
    flexion = columns.index("flexion_deg")
    return ErrorEstimate(METHOD, float(worst[flexion]), forces,
                         relative[worst_force] if worst_force else None, worst_force, order=float(order[flexion]))


def excess(estimate: ErrorEstimate) -> float:
    """The estimate as a multiple of what a complete run may carry (:data:`MARGIN` of each limit): the larger of
    flexion's and the worst force's; beyond 1 the run is ``suspect`` (:func:`verdict`)."""
    flexion = estimate.flexion_deg or 0.0
    relative = estimate.relative_force or 0.0
    return max(flexion / (MARGIN * FLEXION_LIMIT), relative / (MARGIN * FORCE_LIMIT))


def worst_value(estimate: ErrorEstimate) -> float:
    """The estimate that is furthest beyond its limit, as a suspect run's value: the flexion's (deg), or the worst
    force's (N) where that is the further (:func:`excess`)."""
    flexion = (estimate.flexion_deg or 0.0) / FLEXION_LIMIT
    relative = (estimate.relative_force or 0.0) / FORCE_LIMIT
    if relative > flexion and estimate.worst_force is not None:
        return float(estimate.forces[estimate.worst_force])
    return float(estimate.flexion_deg or 0.0)


def _order(estimate: ErrorEstimate) -> float:
    return min(max(estimate.order or ORDER, MIN_ORDER), ORDER)


def advised_step(estimate: ErrorEstimate, dt: float) -> float:
    """The fixed step where an estimate made at ``dt``, falling as h to the order it observed, would be 0.8 of what
    a complete run may carry: ``0.8 dt / excess^(1/order)`` (the ``--dt`` a suspect run's line advises)."""
    return 0.8 * dt / excess(estimate) ** (1 / _order(estimate))


def refined_step(estimate: ErrorEstimate, dt: float, t_end: float) -> float | None:
    """The step a run whose step is the default's (:meth:`~kneedae.solvers.base.Solver.solve` with ``refine``)
    is marched again at, or None where its estimate made at ``dt`` is within the claim: :func:`advised_step`
    rounded down to two significant digits (as the line prints it, never above it), then down to ``t_end / n``,
    the largest step that divides the horizon into whole steps (so that
    :func:`~kneedae.solvers.grid.time_grid`'s last step is a step like the others)."""
    if not excess(estimate) > 1:
        return None
    needed = advised_step(estimate, dt)
    if not (math.isfinite(needed) and needed > 0):
        return None
    scale = 10.0 ** (math.floor(math.log10(needed)) - 1)
    rounded = math.floor(needed / scale * (1 + 1e-12)) * scale  # 5.49999... of round-off reads as 5.5
    return t_end / max(math.ceil(t_end / rounded - 1e-9), 1)


def verdict(estimate: ErrorEstimate, dt: float | None, peaks: dict[str, float], advice: str | None = None,
            rtol: float | None = None) -> str | None:
    """Why a run with this estimate is not to be trusted, or None (within the limits); ``advice`` replaces the
    step (``dt``, a fixed step) or the tolerance (``rtol``, error-controlled steps) that would meet the limits (a
    method whose error does not fall with h)."""
    flexion = estimate.flexion_deg or 0.0
    relative = estimate.relative_force or 0.0
    over = excess(estimate)
    if not over > 1:
        return None
    parts = []
    if flexion > MARGIN * FLEXION_LIMIT:
        parts.append(f"{flexion:.3g} deg in flexion")
    if relative > MARGIN * FORCE_LIMIT and estimate.worst_force is not None:
        name = estimate.worst_force
        parts.append(f"{estimate.forces[name]:.3g} N in {name} ({100 * relative:.2g} % of its peak "
                     f"{peaks.get(name, float('nan')):.4g} N)")
    order = _order(estimate)
    if advice is None and rtol is not None:
        # The error of error-controlled steps falls about as the tolerance (docs/integrators.md).
        advice = (f"{option('rtol', f'{0.8 * rtol / over:.2g}')} (where this estimate, falling as the tolerance, "
                  "meets them)")
    elif advice is None:
        needed = advised_step(estimate, dt or 0.0)
        advice = either((True, f"{step_option(f'{needed:.2g}')} (where this estimate, falling as h^{order:.2g}, "
                                "meets them)"), error_controlled())
    return (f"the run's error estimate (step doubling: the runs at twice and four times the step) is "
            f"{' and '.join(parts)}, beyond what a complete run may carry (its estimate within {MARGIN:g} of "
            f"{FLEXION_LIMIT:g} deg in flexion and of {100 * FORCE_LIMIT:g} % of a force's peak); rerun with {advice}")
