"""Error-controlled steps: a one-step method on steps chosen by its local error estimate
(:mod:`kneedae.solvers.adaptive`), as :func:`~kneedae.solvers.loop.run_loop` drives it, each piece one compiled
call of many attempts; the accepted nodes are then read at the output times
(:func:`~kneedae.solvers.sampling.states_at`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .adaptive import ATTEMPTS
from .blocks import contact_column
from .control import ErrorControl, Landing, error_control_stops
from .grid import SAME_TIME, reached
from .loop import Outcome, Piece, Stop, Window, output_rows
from .onestep import OneStepMethod, SteppingStats
from .records import Failure, Located, March, Run
from .sampling import states_at
from .selfcheck import period_2h_peak, self_check

if TYPE_CHECKING:
    from .stepping import SteppingSolver


class ControlledSteps(OneStepMethod):
    """A one-step method on error-controlled steps (:mod:`kneedae.solvers.adaptive`), as
    :func:`~kneedae.solvers.loop.run_loop` drives it: each piece is one compiled call of :data:`ATTEMPTS`
    attempts (acceptance and the next step inside it); the step and its limits are the run's
    :class:`~kneedae.solvers.control.ErrorControl`."""

    def __init__(self, solver: SteppingSolver, run: Run):
        self.solver, self.run = solver, run
        model, init, settings = run.model, run.init, solver.settings
        self.events = model.events
        self.scheme, self.marcher = solver.scheme(model), solver.adaptive_marcher(model)
        self.n = self.scheme.state_size
        self.control = ErrorControl(run.t_end, settings.max_step)
        self.tol = np.array([settings.rtol, settings.absolute_tolerance, settings.abstol, self.control.h_max],
                            dtype=float)
        self.x = solver.start(self.scheme, self.scheme.start(init.q, init.s, init.N, init.v, init.a), self.control.h,
                              init.p,
                              init.l)
        self.t = 0.0
        self.times, self.states, self.g = [np.zeros(1)], [self.x[None, :]], [init.g[None, :]]
        self.restored: dict[int, np.ndarray] = {}  # the state before a jump at a restart node (the interval's end)
        self.counts: dict[str, Any] = {"chunks": 0, "step_retries": 0, "steps_redone": 0, "rejected_steps": 0}
        self.nodes, self.worst_accepted = 1, 0.0

    def start(self) -> tuple[float, np.ndarray, np.ndarray]:
        return 0.0, self.x, self.run.init.g

    def stops(self) -> list[Stop]:
        """The model's discontinuities as error control lands on them
        (:func:`~kneedae.solvers.control.error_control_stops`)."""
        run = self.run
        found = [Landing(d.time, d.jump) for d in run.model.discontinuities(run.params, run.t_end)]
        return [Stop(d.time, d.jump) for d in error_control_stops(found, run.t_end)]

    def reached(self, t_stop: float) -> bool:
        return reached(self.t, t_stop)

    def advance(self, t_stop: float) -> Piece:
        init, settings, n, control = self.run.init, self.solver.settings, self.n, self.control
        size = ATTEMPTS[0] if (t_stop - self.t) > ATTEMPTS[1] * control.h else ATTEMPTS[1]
        C, accepted, _, _, worst, G = self.marcher(np.concatenate([self.x, [self.t, control.h, control.h_x]]), t_stop,
                                                   init.p, init.l, self.tol, size)
        self.counts["chunks"] += 1
        ok = accepted > 0.5
        self.counts["rejected_steps"] += int(np.count_nonzero(~ok & (C[:, n] < t_stop - SAME_TIME * max(1.0, t_stop))))
        collapsed = control.collapsed(self.t, C[ok, n], C[ok, :n], t_stop)
        if collapsed is not None:  # no node from there on is kept: the failure below ends the run before it
            ok[np.flatnonzero(ok)[collapsed]:] = False
        piece = Piece(C[ok, n], C[ok, :n], G[ok])
        if ok.any():
            self.worst_accepted = max(self.worst_accepted, float(np.max(worst[ok])))
            self.times.append(piece.t)
            self.states.append(piece.x)
            self.g.append(piece.g)
            self.nodes += int(np.count_nonzero(ok))
        if collapsed is None:
            self.x, self.t = C[-1, :n], float(C[-1, n])
            control.h, control.h_x = float(C[-1, n + 1]), float(C[-1, n + 2])
        else:  # from the last node kept, with the step below the round-off that followed it
            if len(piece.t):
                self.x, self.t = piece.x[-1], float(piece.t[-1])
            control.h = control.collapsed_h
        advice = (f"the Newton solve or the error test kept cutting it (the next step in value); rtol "
                  f"{settings.rtol:g} may ask for more than this method resolves within its Newton tolerance "
                  f"{settings.abstol:g}; {self.solver.step_size_advice()}")
        piece.failure = control.limit(self.t, self.nodes, bool(np.all(np.isfinite(self.x))), collapsed is not None,
                                      advice)
        return piece

    def restart(self, t: float) -> np.ndarray:
        """Start again from the accelerations and N just after the jump at ``t``."""
        init = self.run.init
        self.restored[self.nodes - 1] = self.x.copy()
        control = self.control
        self.x = np.array(self.solver.restart_function(self.run.model)(self.x, t, control.h, init.p, init.l)).ravel()
        control.h_x = control.h  # restarted for the next step's h
        self.states[-1] = self.states[-1].copy()
        self.states[-1][-1] = self.x
        return self.x

    def probe(self, window: Window, k: int) -> Callable[[float], np.ndarray]:
        t0, h, ends = self._ends(window, k)
        model, p = self.run.model, self.run.init.p

        def at(tau: float) -> np.ndarray:
            q, s, N, _ = self._inside(ends, tau, h, t0)[:4]
            return np.array(model.event_indicators(q, s, N, t0 + tau, p)).ravel()

        return at

    def _inside(self, ends: list[np.ndarray], tau: float, h: float, t0: float) -> Sequence[Any]:
        """On the consistent state, as the run's output reads it (:meth:`SteppingSolver.consistent_state`)."""
        init = self.run.init
        return self.solver.consistent_state(self.run.model)(*ends, tau, h, t0, init.p, init.l)

    def finish(self, outcome: Outcome) -> March:
        """The accepted nodes (to the end of the event's step) sampled at the output times."""
        nodes = outcome.nodes
        node_t, node_x = np.concatenate(self.times)[:nodes], np.concatenate(self.states)[:nodes]
        node_g = np.concatenate(self.g)[:nodes]
        counts = dict(self.counts)
        counts["max_newton_residual"] = math.nan if self.scheme.linearised or nodes == 1 else self.worst_accepted
        return self._sampled(node_t, node_x, node_g, counts, outcome.event, outcome.failure, outcome.met)

    def _sampled(self, node_t: np.ndarray, node_x: np.ndarray, node_g: np.ndarray, counts: dict,
                 event: Located | None, failure: Failure | None, met: list[Located]) -> March:
        """The run on its nodes, sampled at the output times up to where it got."""
        solver, run, restored = self.solver, self.run, self.restored
        model = run.model
        hi = node_x.copy()  # the states that end each interval (the one before a jump at a restart node)
        for row, x in restored.items():
            if row < len(hi):
                hi[row] = x
        end = event.time if event is not None else float(node_t[-1])
        rows = output_rows(run.grid, end, event is not None)
        q, s, N, v, a = states_at(solver, run, node_t, node_x, hi, restored, run.grid[:rows])
        steps = np.diff(node_t)
        steps = steps[steps > 0]
        breaks = tuple(sorted(restored))
        # A damped method's self-check reads N at the nodes as the output reads it, from the index-1 system at
        # each node's pose and velocity: the step's own N carries the Newton tolerance over h^2, noise that at
        # small steps reads as a period-2h oscillation although no output carries it. Undamped Newmark's mode
        # lives in its own N, and leaks into the outputs with friction: there the step's N is read.
        # (Under rigid contact the first event indicator, computed at each node in the attempt, is that N.)
        node_N = node_g[:, 0] if solver.scheme(model).index1_estimate and not model.structure.compliant else \
            hi[:, contact_column(model.sizes)]
        amplitude, at = period_2h_peak(node_N, breaks=breaks)
        stats = SteppingStats(steps=len(node_t) - 1, compiled=solver.adaptive_marcher(model).compiled,
                              period_2h_amplitude=amplitude,
                              smallest_step=float(np.min(steps)) if steps.size else math.nan,
                              largest_step=float(np.max(steps)) if steps.size else math.nan, **counts)
        suspect = None
        if event is None and failure is None and not solver.scheme(model).linearised:
            suspect = self_check(node_N, amplitude, float(node_t[min(at, len(node_t) - 1)]), solver.name)

        def dense(times: np.ndarray) -> tuple[np.ndarray, ...]:
            return states_at(solver, run, node_t, node_x, hi, restored, times, from_start=False)

        return March(rows, q, s, N, v, a, stats, event=event, failure=failure, suspect=suspect,
                     events=sorted(met, key=lambda e: e.time), nodes=node_t, dense=dense)
