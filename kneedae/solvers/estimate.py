"""The accuracy claim of a one-step run, checked after the run: its error estimate by step doubling (the run again at
twice and four times its step, direct compiled marches, :func:`coarse_outputs`; :mod:`kneedae.solvers.accuracy`
turns their differences into the estimate), on a fixed step's grid (:func:`estimated`) or on an error-controlled
run's accepted nodes (:func:`estimated_on_nodes`), and a run ``suspect`` where the estimate is beyond the claim or
where a table's features fall between the nodes (:func:`load_seen`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .. import codegen
from ..errors import either, method_option, step_option
from .accuracy import ErrorEstimate, error_controlled, force_columns, step_doubling, verdict, worst_value
from .blocks import columns
from .grid import step_nodes, unseen_load_failure, unseen_worst
from .marcher import Rows
from .records import Failure, March, Run

if TYPE_CHECKING:
    from .stepping import SteppingSolver


def error_estimate(solver: SteppingSolver, run: Run, march: March) -> March:
    """The march with its error estimate and the verdict of its accuracy claim: :func:`estimated_on_nodes` for
    error-controlled steps, :func:`estimated` for fixed ones (a check of :attr:`SteppingSolver.march_checks`)."""
    return estimated_on_nodes(solver, run, march) if solver.settings.adaptive else estimated(solver, run, march)


def unseen_load_check(solver: SteppingSolver, run: Run, march: March) -> March:
    """:func:`load_seen` on the march's own nodes: the accepted ones of error-controlled steps, the grid of fixed
    ones (a check of :attr:`SteppingSolver.march_checks`)."""
    return load_seen(solver, run, march, march.nodes if solver.settings.adaptive else run.grid)


def load_seen(solver: SteppingSolver, run: Run, march: March, nodes: np.ndarray | None) -> March:
    """A march that got to the end made ``suspect`` where a table (the load's, a muscle's) has more than
    :data:`~kneedae.solvers.grid.UNSEEN_LOAD` of its integral between ``nodes`` (:func:`unseen_load`): a
    fixed step's grid, whose error estimate does not see what the short steps between rows cost, or an
    error-controlled run's accepted nodes; whatever its error estimate says."""
    if nodes is None or march.event is not None or march.failure is not None:
        return march
    fraction, needed, table = unseen_worst(run.params, nodes, fixed=not solver.settings.adaptive)
    unseen = unseen_load_failure(run.params, nodes, fraction, needed, float(nodes[-1]), table)
    if unseen is not None:
        march.suspect = unseen
    return march


def estimated(solver: SteppingSolver, run: Run, march: March) -> March:
    """A fixed-step march with its error estimate (:mod:`kneedae.solvers.accuracy`): the run again at twice
    and four times the step (:func:`coarse_outputs`), and the verdict of a complete run whose estimate
    exceeds the limits (``suspect``)."""
    grid = run.grid
    if not solver.settings.error_estimate or march.rows < 3 or march.outputs is None or len(grid) < 5:
        return march
    every = run.model.output_names
    kept = [every.index("flexion_deg"), *(every.index(c) for c in force_columns(every))]
    fine = np.asarray(march.outputs[:march.rows], dtype=float)
    # Errors step doubling cannot see: Newmark's period-2h oscillation of N (every run carries one), and an
    # inexact step's distance from the converged one at the same h.
    unseen = np.zeros(len(kept))
    column = [every[i] for i in kept].index("contact_force")
    raw = fine[:, kept[column]]
    filtered = solver.observed_contact_force(raw)
    unseen[column] = max(float(np.max(np.abs(raw - filtered))) if filtered is not raw and len(raw) > 2 else 0.0,
                         float(getattr(march.stats, "period_2h_amplitude", 0.0) or 0.0))
    companion = solver.converged_companion()
    if companion is not None:
        exact = companion.fixed_march(run)
        both = int(min(exact.rows, march.rows))
        if exact.outputs is not None and both:
            unseen += np.max(np.abs(fine[:both, kept] - exact.outputs[:both, kept]), axis=0)
    march.error_estimate, peaks, short = doubling_estimate(solver, run, grid, fine, unseen)
    # A damped method's period-2h oscillation falls with the step, as its error does: where both miss, the accuracy's
    # line says so, with the step that meets the claim (the self-check's names none), and the self-check in it.
    oscillating = march.suspect if march.suspect is not None and march.suspect.cause == "self-check" \
        and companion is None and solver.damped else None
    if march.event is not None or march.failure is not None or (march.suspect is not None and oscillating is None):
        return march
    dt = float(grid[1] - grid[0])
    if short is not None:
        march.suspect = Failure(short, "accuracy", dt,
                                f"the run at twice the step (the error estimate) stopped at t = {short:.6g} s, "
                                "so nothing vouches for this one's accuracy (its step in value); rerun with "
                                + either((True, step_option(f"{dt / 2:.2g}")), error_controlled()))
    else:
        advice = None if companion is None else (f"{method_option(companion.name)} (the converged step: this one's "
                                                 "error, its distance from it, does not fall with the step)")
        judge(march, peaks, dt, None, advice, float(grid[march.rows - 1]))
    missed = march.suspect
    if oscillating is not None and missed is not None and missed is not oscillating:
        march.suspect = dataclasses.replace(missed, detail=f"{missed.detail}; its contact force also carries an "
                                            f"oscillation of period 2h of {oscillating.value:.3g} N at t = "
                                            f"{oscillating.time:.6g} s (the self-check)")
    return march


def doubling_estimate(solver: SteppingSolver, run: Run, grid: np.ndarray, fine: np.ndarray, unseen: np.ndarray,
                      index1: bool = False) -> tuple[ErrorEstimate, dict[str, float], float | None]:
    """The error estimate of a run whose outputs at the nodes ``grid`` are ``fine`` (the rows it reached), each
    force's peak, and the time where the run at twice the step stopped short of the fine run's last row (None
    where it did not). The runs at twice and four times the step are :func:`coarse_outputs`; ``index1``: every
    run's contact force read from the index-1 system at its states, as an error-controlled run's output reads
    it (else as :meth:`~kneedae.solvers.base.Solver.observed_contact_force` reads a fixed step's)."""
    every = run.model.output_names
    kept = [every.index("flexion_deg"), *(every.index(c) for c in force_columns(every))]
    names = [every[i] for i in kept]
    column = names.index("contact_force")

    def observed(y: np.ndarray) -> np.ndarray:  # the contact force as the method's results are read
        y = np.array(y[:, kept], dtype=float)
        if not index1:
            y[:, column] = solver.observed_contact_force(y[:, column])
        return y

    def halved(nodes: np.ndarray) -> np.ndarray:  # every other node, the last kept
        picked = nodes[::2]
        return picked.copy() if picked[-1] == nodes[-1] else np.append(picked, nodes[-1])

    grid = grid[:len(fine)]
    grid2 = halved(grid)
    grid4 = halved(grid2)
    y2, reached2 = coarse_outputs(solver, run, grid2, index1=index1)
    y4, reached4 = coarse_outputs(solver, run, grid4, index1=index1)
    rows2, rows4 = np.searchsorted(grid, grid2), np.searchsorted(grid2, grid4)
    common = min(reached2, len(grid2))
    common4 = min(reached4, int(np.count_nonzero(rows4 < common)))
    fine_y = observed(fine[rows2[:common]])
    coarse_y = observed(y2[:common])
    pair = (observed(y2[rows4[:common4]]), observed(y4[:common4])) if common4 >= 3 else None
    peaks = np.max(np.abs(fine[:, kept]), axis=0)
    peak = {c: float(peaks[names.index(c)]) for c in force_columns(names)}
    return (step_doubling(names, fine_y, coarse_y, pair, peaks, unseen), peak,
            None if common == len(grid2) else float(grid2[max(common - 1, 0)]))


def coarse_outputs(solver: SteppingSolver, run: Run, grid: np.ndarray, index1: bool = False) -> tuple[np.ndarray, int]:
    """The model's outputs of this method's march on the nodes ``grid`` (the error estimate's runs), and the
    rows reached: the compiled march in pieces, the load's discontinuities added as steps' ends and restarts as
    for the run (:func:`step_nodes`), no event search and no states kept. A terminal event indicator changing
    sign, or a state that is not finite, ends it; a step whose Newton solve fails sends the whole march to
    :meth:`~kneedae.solvers.stepping.SteppingSolver.fixed_march` (which halves it). ``index1``: the outputs read N
    of the index-1 system at each state (an error-controlled run's output,
    :meth:`~kneedae.solvers.stepping.SteppingSolver.consistent_state`), not the step's own N."""
    model, init = run.model, run.init
    nodes, keep, restarts = step_nodes(model, run.params, grid)
    scheme, marcher = solver.scheme(model), solver.marcher(model)
    n = len(nodes) - 1
    rows = Rows.empty(n, scheme.state_size, model.outputs.size1_out(0), len(model.events))
    ends, steps = nodes[1:], np.diff(nodes)
    rows.states[0] = solver.start(scheme, scheme.start(init.q, init.s, init.N, init.v, init.a), float(steps[0]),
                                init.p, init.l)
    rows.y[0] = init.y
    restart_fn = solver.restart_function(model)
    first = 0
    for stop in sorted({r for r in restarts if 0 < r < n}) + [n]:
        while first < stop:
            size = min(solver.settings.chunk, stop - first)
            marcher(rows, ends, steps, first, size, init.p, init.l)
            first += size
        if stop < n:
            rows.states[stop] = np.array(restart_fn(rows.states[stop], nodes[stop], steps[stop], init.p,
                                                    init.l)).ravel()
    unconverged = np.zeros(n, dtype=bool) if scheme.linearised else ~(rows.worst <= solver.settings.abstol)
    if unconverged.any():
        march = solver.fixed_march(dataclasses.replace(run, grid=grid))
        reached = int(march.rows) if march.event is None else max(int(march.rows) - 1, 1)
        if index1:
            return index1_outputs(solver, run, march.q[:reached], march.s[:reached], march.v[:reached],
                                        np.asarray(grid, dtype=float)[:reached]), reached
        out = march.outputs if march.outputs is not None else np.empty((0, rows.y.shape[1]))
        return out, reached
    bad = ~np.all(np.isfinite(rows.states[1:]), axis=1)
    terminal = [i for i, e in enumerate(model.events) if e.terminal]
    if terminal:
        start = np.sign(np.asarray(init.g, dtype=float)[terminal])
        bad |= np.any(np.sign(rows.g[:, terminal]) != start, axis=1) & np.all(start != 0)
    reached_nodes = n + 1 if not bad.any() else int(np.argmax(bad)) + 1
    reached = int(np.count_nonzero(keep < reached_nodes))
    if index1:
        q, s, _, v, _ = columns(rows.states[keep[:reached]], model.sizes)
        return index1_outputs(solver, run, q, s, v, nodes[keep[:reached]]), reached
    return rows.y[keep], reached


def index1_outputs(solver: SteppingSolver, run: Run, q: np.ndarray, s: np.ndarray, v: np.ndarray, t: np.ndarray
                   ) -> np.ndarray:
    """The model's outputs at the poses and velocities ``q, s, v`` (one a row) at ``t``, with N of the index-1
    system there."""
    model = run.model

    def build() -> ca.Function:
        sizes = model.sizes
        qs, ss, vs, ts = ca.SX.sym("q", sizes.q), ca.SX.sym("s", sizes.s), ca.SX.sym("v", sizes.q), ca.SX.sym("t")
        p, l = ca.SX.sym("p", len(model.parameter_keys)), ca.SX.sym("l", len(model.ligaments))  # noqa: E741
        _, _, N = model.accelerations(qs, ss, vs, model.contact_rates(qs, ss, vs, p), ts, p, l, 0)
        return ca.Function("index1_outputs", [qs, ss, vs, ts, p, l], [model.outputs(qs, ss, N, vs, ts, p, l)])

    f = model.artifact(("index1-outputs",), build)
    if not len(t):
        return np.empty((0, model.outputs.size1_out(0)))
    return np.array(codegen.by_columns(f, len(t), np.atleast_2d(q.T), np.atleast_2d(s.T), np.atleast_2d(v.T),
                                       t[None, :], run.init.p, run.init.l)).T


def estimated_on_nodes(solver: SteppingSolver, run: Run, march: March) -> March:
    """An error-controlled march with its error estimate: the method's march on the accepted nodes against
    the marches on every second and every fourth of them, as a fixed step's (:func:`estimated`), each read
    as the run's output reads it (N of the index-1 system at each state), and ``suspect`` where the estimate
    is beyond the limits, with the tolerance that would meet them. Where that cannot be made (a run to an
    event, or marches that stop short of its end), the estimate is its tolerances'."""
    atol = solver.settings.absolute_tolerance
    march.error_estimate = ErrorEstimate("tolerance", rtol=solver.settings.rtol, atol=atol)
    nodes = march.nodes
    if not solver.settings.error_estimate or nodes is None or len(nodes) < 5 or march.event is not None \
            or march.failure is not None:
        return march
    on_nodes = dataclasses.replace(run, grid=np.asarray(nodes, dtype=float), steps=None)
    fine, reached = coarse_outputs(solver, on_nodes, on_nodes.grid, index1=True)
    if reached < len(nodes):
        return march
    # (N of the index-1 system carries no period-2h mode: nothing unseen is added.)
    unseen = np.zeros(1 + len(force_columns(run.model.output_names)))
    estimate, peaks, short = doubling_estimate(solver, on_nodes, on_nodes.grid, fine, unseen, index1=True)
    if short is not None:
        return march
    march.error_estimate = dataclasses.replace(estimate, rtol=solver.settings.rtol, atol=atol)
    if march.suspect is None:
        judge(march, peaks, None, solver.settings.rtol, None, float(nodes[-1]))
    return march


def judge(march: March, peaks: dict[str, float], dt: float | None, rtol: float | None, advice: str | None,
           end: float) -> None:
    """``march`` made ``suspect`` where its error estimate is beyond the limits (:func:`verdict`)."""
    estimate = march.error_estimate
    detail = verdict(estimate, dt, peaks, advice, rtol=rtol)
    if detail is not None:
        march.suspect = Failure(end, "accuracy", worst_value(estimate), detail)
