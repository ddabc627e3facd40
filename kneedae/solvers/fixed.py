"""Fixed steps: a one-step method on the steps of a run's grid, as :func:`~kneedae.solvers.loop.run_loop` drives
it. Pieces of at most ``chunk`` steps each run as one compiled march (:class:`~kneedae.solvers.marcher.Marcher`);
a step whose scaled residual is not within ``abstol`` (or is not finite) is done again as two half steps,
recursively, up to ``max_halvings`` times, before the run stops with cause ``newton`` (nothing is read from
CasADi's messages); where the load jumps the method starts again (:meth:`FixedSteps.restart`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .blocks import columns, contact_column, parts, public_multipliers
from .control import GiveUp, Halving
from .loop import Outcome, Piece, Stop, Window
from .marcher import Rows
from .onestep import OneStepMethod, SteppingStats
from .records import Failure, March, Run
from .selfcheck import load_breaks, period_2h_peak, self_check

if TYPE_CHECKING:
    from .stepping import SteppingSolver
    from .watch import RunWatch


class FixedSteps(OneStepMethod):
    """A one-step method on the fixed steps of a run's grid, as :func:`~kneedae.solvers.loop.run_loop` drives it.

    Pieces of at most ``chunk`` steps in one compiled march each; a step whose residual is not within ``abstol``
    is redone as two half steps, recursively (at the start of the next piece, after the events before it were
    searched), up to ``max_halvings`` times, before the run fails with cause ``newton``; ``restarts`` are the rows
    of the grid where the load jumps, where the method starts again.
    """

    def __init__(self, solver: SteppingSolver, run: Run, restarts: tuple[int, ...], watch: RunWatch | None = None):
        self.solver, self.run, self.watch = solver, run, watch
        model, grid = run.model, run.grid
        self.events = model.events
        self.scheme, self.marcher = solver.scheme(model), solver.marcher(model)
        self.n_steps = len(grid) - 1
        self.rows = Rows.empty(self.n_steps, self.scheme.state_size, model.outputs.size1_out(0), len(model.events))
        self.restarts = tuple(sorted({r for r in restarts if r < self.n_steps}))
        self.counts = {"chunks": 0, "step_retries": 0, "steps_redone": 0}
        step = solver.step_function(model)
        init = run.init
        self.control = Halving(lambda x, t1, h: step(x, t1, h, init.p, init.l), solver.settings.abstol,
                               solver.settings.max_halvings)
        self.before_restart: dict[int, np.ndarray] = {}  # a restart row's state before the jump, kept for output
        self.done = 0  # steps done
        self.unconverged = False  # the step after the last done one is to be redone in halves
        self.ends, self.steps = grid[1:], np.diff(grid)  # once, not per piece

    def start(self) -> tuple[float, np.ndarray, np.ndarray]:
        init, rows = self.run.init, self.rows
        h0 = float(self.steps[0]) if self.n_steps else 0.0
        rows.states[0] = self.solver.start(self.scheme, self.scheme.start(init.q, init.s, init.N, init.v, init.a), h0,
                                           init.p, init.l)
        rows.y[0] = init.y
        return float(self.run.grid[0]), rows.states[0], init.g

    def stops(self) -> list[Stop]:
        return [Stop(float(self.run.grid[r]), True) for r in self.restarts]

    def reached(self, t_stop: float) -> bool:
        return not self.unconverged and self.run.grid[self.done] >= t_stop

    def advance(self, t_stop: float) -> Piece:
        run, rows, solver = self.run, self.rows, self.solver
        init = run.init
        first = self.done + 1  # the first new node
        if self.unconverged:
            self.unconverged = False
            redo = self.done
            self.counts["steps_redone"] += 1
            try:
                rows.states[redo + 1], rows.worst[redo], rows.g[redo] = self.control.take(
                    rows.states[redo], float(run.grid[redo]), float(run.grid[redo + 1]))
            except GiveUp as give_up:
                failure = Failure(give_up.time, "newton", give_up.h,
                                  f"Newton did not converge from t = {give_up.time:.6g} s even with the step "
                                  f"halved {solver.settings.max_halvings} times (smallest step in value); "
                                  f"{solver.failure_advice()}")
                return self._piece(first, first - 1, failure)
            rows.y[redo + 1] = self._outputs_at(rows.states[redo + 1], float(run.grid[redo + 1]))
            self.done = redo + 1
            if self.reached(t_stop):
                return self._piece(first, self.done)
        stop_row = int(np.searchsorted(run.grid, t_stop))
        n = min(solver.settings.chunk, stop_row - self.done)
        self.marcher(rows, self.ends, self.steps, self.done, n, init.p, init.l)
        self.counts["chunks"] += 1
        bad = None if self.scheme.linearised else self._first_unconverged(self.done, self.done + n)
        end = self.done + n if bad is None else bad
        if self.watch is not None:
            self.watch.tick(end)
        stalled = self.control.stalled(end, float(run.grid[end]))
        self.done, self.unconverged = end, bad is not None
        return self._piece(first, end, stalled)

    def _outputs_at(self, x: np.ndarray, t: float) -> np.ndarray:
        """The model's outputs at one state (where the compiled march did not compute them)."""
        run = self.run
        q, s, N, v, _ = parts(x, run.model.sizes)
        return np.array(run.model.outputs(q, s, N, v, t, run.init.p, run.init.l)).ravel()

    def _first_unconverged(self, first: int, stop: int) -> int | None:
        ok = self.control.converged(self.rows.worst[first:stop])  # False for nan
        return None if ok.all() else first + int(np.argmin(ok))

    def _piece(self, first: int, end: int, failure: Failure | None = None) -> Piece:
        """The nodes ``first`` to ``end`` (their rows, views) as a piece."""
        rows = self.rows
        return Piece(self.run.grid[first:end + 1], rows.states[first:end + 1], rows.g[first - 1:end], failure)

    def restart(self, t: float) -> np.ndarray:
        row, states = self.done, self.rows.states
        self.before_restart[row] = states[row].copy()
        h = float(self.run.grid[row + 1] - self.run.grid[row])
        init = self.run.init
        states[row] = np.array(self.solver.restart_function(self.run.model)(states[row], self.run.grid[row], h, init.p,
                                                                             init.l)).ravel()
        return states[row]

    def probe(self, window: Window, k: int) -> Callable[[float], np.ndarray]:
        t0, h, ends = self._ends(window, k)
        probe, p = self.solver.event_probe(self.run.model), self.run.init.p
        return lambda tau: np.array(probe(*ends, tau, h, t0, p)).ravel()

    def _inside(self, ends: list[np.ndarray], tau: float, h: float, t0: float) -> Sequence[Any]:
        return self.solver.interpolant(self.run.model)(*ends, tau, h)

    def finish(self, outcome: Outcome) -> March:
        """The march on the grid's rows: those before the event's step, or reached."""
        reached = max(outcome.nodes - 1, 1) if outcome.event is not None else outcome.nodes
        run, rows, model = self.run, self.rows, self.run.model
        self.counts["step_retries"] = self.control.retries
        states = rows.states
        for row, x in self.before_restart.items():
            states[row] = x
        bad = ~np.all(np.isfinite(states[:reached]), axis=1)
        if bad.any():  # the steps after a non-finite state only carry it on: the march ends at its row
            reached = int(np.argmax(bad)) + 1
        accepted = rows.worst[:reached - 1]
        residual = math.nan if self.scheme.linearised or reached == 1 else float(np.nanmax(accepted))
        breaks = load_breaks(run.grid[:reached], [d.time for d in model.discontinuities(run.params, run.t_end)])
        contact = states[:reached, contact_column(model.sizes)]
        amplitude, at = period_2h_peak(contact, breaks=breaks)
        stats = SteppingStats(steps=reached - 1, compiled=self.marcher.compiled, max_newton_residual=residual,
                              period_2h_amplitude=amplitude, **self.counts)
        suspect = None
        # The single linearisation is inexact by design (kept to reproduce the paper's procedure): not checked.
        if outcome.event is None and outcome.failure is None and not self.scheme.linearised:
            suspect = self_check(contact, amplitude, float(run.grid[min(at, reached - 1)]), self.solver.name)
        q, s, N, v, a = columns(states, model.sizes)
        return March(reached, q, s, public_multipliers(N, model.sizes), v, a, stats, event=outcome.event,
                     failure=outcome.failure, suspect=suspect, outputs=rows.y,
                     events=sorted(outcome.met or [], key=lambda e: e.time))
