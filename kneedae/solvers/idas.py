"""SUNDIALS IDAS on the knee model reduced by hand to a semi-explicit index-1 DAE.

Formulation. The contact abscissae ``s`` (for the paper's model ``(xc, xc')``) are promoted to differential
states with the pose, and the position constraints ``C(q, s) = 0`` are replaced by their Baumgarte-stabilised
second time derivative, so that the DAE handed to IDAS is

    differential  x = (q, s, v, w):   q' = v,  s' = w,  v' = a,  w' = b
    algebraic     z = (a, b, N):      0 = M a - Q(q, v, s, N, t)
                                      0 = C'' + 2 omega C' + omega^2 C
    quadratures                       W_load' = load_power,  W_friction' = friction_power,
                                      W_damping' = damping_power

with ``M``, ``Q``, ``C``, ``C'`` and ``C''`` taken from the model's ``mass``, ``generalized_force``,
``constraints`` and ``constraint_rates`` Functions; nothing is restated here. The algebraic part
is linear in ``z`` with the non-singular matrix that ``KneeModel.accelerations`` solves, so the
system is index 1.

Why this form: of the three hand reductions measured on the default run (algebraic residual as
above; ``z = accelerations(x)`` as an explicit algebraic equation; the pure ODE
``x' = (v, w, accelerations(x))``), this one is the cheapest for IDAS, whose Jacobian of the short
residual is sparse and cheap, where the other two differentiate through the symbolic solve (6 x 6 for the
paper's model).
The algebraic variables are left out of IDAS's error test (``suppress_algebraic``, they follow from
the states), which divides the step count by about three and keeps very tight tolerances
attainable. ``casadi.dae_reduce_index`` is not used: it fails on this model.

The Baumgarte rate ``omega`` (default 300 1/s) was chosen by measurement on the default run at
rtol 1e-8 (against IDAS at rtol 1e-11): from omega = 0 to 30, 100, 300, 1000, 2000 1/s the position
drift max |C| goes 1.4e-9, 8.4e-10, 4.6e-10, 3.1e-10, 1.0e-10, 4.6e-11 m, the relative error in N
1.6e-8, 6.8e-9, 6.1e-9, 5.8e-9, 3.0e-8, 8.9e-8; the cost does not change. 300 1/s keeps N at its
best while the drift is within a factor 3 of its best; 1/omega = 3.3 ms is short against the 0.1 s
pulse and long against IDAS's steps.

Events. The model's event indicators (lift-off N <= 0, a contact point leaving its profile's domain)
are evaluated at the output times, from the states and the consistent N; where one falls to zero
between two output times, the event is located inside that interval on the cubic Hermite
interpolant of IDAS's states (its derivatives are the DAE's right-hand side there, so the
interpolation error is O(dt^4)), with N from the index-1 system at each interpolated state. The run
keeps the output times before the event and goes no further (the search and the location are the run
loop's, :func:`~kneedae.solvers.loop.run_loop`, shared with the one-step methods). So an event costs no second
integration, and a run without one takes exactly the steps it took before events existed. (CasADi's
own event location, by IDAS root functions, was measured: it evaluates the whole DAE and its forward
derivative twice more per step, which made the default run 2.8 times slower, 9.6 to 27 ms for the
first segment, and it did not return for an indicator that reads the algebraic N.)

Time stepping. The run is integrated on ``[0, t0]`` and restarted on ``[t0, t_end]``, where
``t0 = load.duration`` ends the pulse with a kink (a jump for a rectangular pulse), and likewise at every
discontinuity the model declares (a tabulated load's rows). The restart
starts from the algebraic state of the index-1 system at the states reached and the derivatives
that go with them (``init_xdot``), with no initial-condition search (IDACalcIC's line search failed
there for some valid cases). Output is on the solvers' shared grid;
IDAS steps freely and interpolates there. The states at the output times go through
``KneeModel.accelerations`` (same ``omega``) for ``a`` and ``N``, so the returned accelerations and
contact force are consistent with the returned states.

Failures. The integrator is evaluated through a :class:`casadi.FunctionBuffer` whose outputs start
as NaN: when IDAS cannot go on (too much work, repeated error-test or convergence failures), the
outputs it reached are already in place, so the run is kept up to the last output time reached
without integrating again. IDAS's return flag is named from the error CasADi raises (its
``stats()`` carries none); the messages SUNDIALS prints are held back (:mod:`kneedae.messages`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import OptionError
from ..model import KneeModel
from ..schema import DEFAULT_ATOL
from ..solution import SolverStats
from .accuracy import ErrorEstimate
from .base import Settings, Solver
from .blocks import public_multipliers
from .grid import reached
from .idas_dae import QUADRATURES, Dae, diagnose, integrate, segments
from .loop import Method, Outcome, Piece, Stop, Window, output_rows, run_loop
from .records import Failure, Located, March, Run

#: The powers integrated as quadratures: the work of the load, of friction and of damping.
_COUNTERS = {  # IdasStats field -> IDAS counter in integrator.stats()
    "steps": "nsteps",
    "function_evaluations": "nfevals",
    "error_test_failures": "netfails",
    "newton_iterations": "nniters",
    "newton_convergence_failures": "nncfails",
    "jacobian_setups": "nlinsetups",
}


@dataclass(frozen=True)
class IdasSettings(Settings):
    """Options of :class:`IdasSolver`.

    Attributes
    ----------
    rtol : float, default 1e-8
        IDAS relative tolerance, in [1e-14, 1) (:data:`~kneedae.schema.TOLERANCE_RANGE`).
    atol : float, default 1e-10
        IDAS absolute tolerance, the same for every differential state (m, rad, m/s, rad/s)
        (:data:`~kneedae.schema.DEFAULT_ATOL`).
    omega : float, default 300.0
        Baumgarte rate (1/s) of the constraint stabilisation; 0 gives the plain index-1 system.
    dt : float or None
        Output step (s); None: ``simulation.dt``. It does not limit IDAS's steps.
    max_num_steps : int, default 10000
        IDAS steps allowed between two output times before it gives up (too much work).
    max_step_size : float or None
        Upper bound on IDAS's step (s); None: none.
    suppress_algebraic : bool, default True
        Leave the algebraic variables (a, b, N) out of IDAS's error test.
    restart : bool, default True
        Stop and restart IDAS at the end of the load pulse when it falls inside the horizon.
    compiled : bool or None
        Hand IDAS the DAE and its Jacobian as compiled C, and evaluate the outputs and the
        post-processing compiled too (the trajectory agrees with the uncompiled one to round-off
        amplified by IDAS's step control, about 1e-12 on the default run).
    """

    rtol: float = 1e-8
    atol: float = DEFAULT_ATOL
    omega: float = 300.0
    max_num_steps: int = 10000
    max_step_size: float | None = None
    suppress_algebraic: bool = True
    restart: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        self.tolerance("rtol")
        self.tolerance("atol")
        self.positive("max_num_steps", integer=True)
        if self.max_step_size is not None:
            self.positive("max_step_size")
        if not (isinstance(self.omega, (int, float)) and self.omega >= 0):
            raise OptionError(f"omega must be >= 0, got {self.omega!r}")

    def options(self) -> dict[str, Any]:
        opts: dict[str, Any] = {"reltol": float(self.rtol), "abstol": float(self.atol),
                                "max_num_steps": int(self.max_num_steps),
                                "suppress_algebraic": bool(self.suppress_algebraic)}
        if self.max_step_size is not None:
            opts["max_step_size"] = float(self.max_step_size)
        return opts


@dataclass(frozen=True)
class IdasStats(SolverStats):
    """IDAS's counters (summed over the segments either side of the pulse's end) and the invariants.

    Attributes
    ----------
    steps, function_evaluations, error_test_failures, newton_iterations,
    newton_convergence_failures, jacobian_setups : int
        IDAS's own counters.
    segments : int
        Integrations (two when the run restarts at the end of the pulse).
    restart_time : float or None
        Where it restarted (the last restart, for a tabulated load that restarts at each of its rows).
    failed_segments : int
        Segments IDAS could not finish.
    max_position_drift : float
        max |C| over the output times (m, rad).
    max_velocity_drift : float
        max |dC/dt| over the output times (m/s, rad/s).
    max_energy_balance : float
        max |energy - energy(0) - work| with the quadrature work (J).
    """

    function_evaluations: int = 0
    error_test_failures: int = 0
    newton_iterations: int = 0
    newton_convergence_failures: int = 0
    jacobian_setups: int = 0
    segments: int = 0
    restart_time: float | None = None
    failed_segments: int = 0
    max_position_drift: float = 0.0
    max_velocity_drift: float = 0.0
    max_energy_balance: float = 0.0


class IdasSolver(Solver):
    """SUNDIALS IDAS (variable-order BDF) on the index-1 reduction of the knee DAE.

    See the module docstring for the formulation, and :class:`IdasSettings` for the options
    (``rtol`` 1e-8, ``atol`` 1e-10, ``omega`` 300, ``dt``, ``max_num_steps`` 10000,
    ``max_step_size``, ``suppress_algebraic``, ``restart``, ``compiled``). Output is on the same grid
    as the Newmark solver; IDAS chooses its own steps, and its statistics go into ``Solution.stats``
    (:class:`IdasStats`) with the invariants' drift.
    """

    name = "idas"
    settings_type = IdasSettings
    settings: IdasSettings

    def dae(self, model: KneeModel) -> Dae:
        return model.artifact("idas-dae", lambda: Dae(model))

    def march(self, run: Run) -> March:
        method = IdasSteps(self, run)
        return method.finish(run_loop(method, run.t_end))


class IdasSteps(Method):
    """IDAS as :func:`~kneedae.solvers.loop.run_loop` drives it: one IDAS call per segment of the output times
    between the model's discontinuities (where it starts again from consistent values, with no
    initial-condition search; none with ``restart`` false), its nodes the output times, its dense output the
    cubic Hermite interpolant of the state (slopes: the DAE's rate)."""

    def __init__(self, solver: IdasSolver, run: Run):
        self.solver, self.run = solver, run
        self.events = run.model.events
        self.dae, init = solver.dae(run.model), run.init
        self.P = np.concatenate([init.p, init.l, [solver.settings.omega]])
        found = run.model.discontinuities(run.params, run.t_end)
        breaks = [d.time for d in found if not reached(d.time, run.t_end)]
        breaks = breaks if solver.settings.restart else []
        self.t_break = breaks[-1] if breaks else None  # the last restart, for the statistics
        self.segments = [seg for seg in segments(run.grid, breaks) if len(seg.tout)]
        self.X, self.W = np.full((self.dae.n_x, len(run.grid)), np.nan), np.zeros((len(QUADRATURES), len(run.grid)))
        self.X[:, 0] = np.concatenate([init.q, init.s, init.v, init.w])
        self.x, self.z = self.X[:, 0], np.concatenate([init.a, init.b, np.atleast_1d(init.N)])
        self.w0 = np.zeros(len(QUADRATURES))
        self.counts: dict[str, Any] = dict.fromkeys(_COUNTERS, 0) | {"segments": len(self.segments),
                                                                    "failed_segments": 0}
        self.index, self.good = 0, 1  # the next segment; grid rows filled so far
        self.compiled, self.opts = bool(solver.settings.compiled), self.dae.tolerances(solver.settings.options())
        # The post-processing's maps compile once they pay; the DAE handed to IDAS compiles at once (its
        # round-off on the virtual machine differs, and so would IDAS's steps).
        self.post_after = solver.settings.compile_after if self.compiled else None

    def _indicators(self, rows: np.ndarray) -> np.ndarray:
        """The event indicators at the grid rows ``rows`` (one row each), from N of the index-1 system there."""
        X = self.X[:, rows]
        _, N, _ = self.dae.post_on_grid(X, self.run.grid[rows], self.P, self.post_after)
        q, s, _, _ = (X[block] for block in self.dae.x_blocks)
        return np.array(self.run.model.event_indicators(q, s, N, self.run.grid[rows][None, :],
                                                        self.run.init.p)).T

    def start(self) -> tuple[float, np.ndarray, np.ndarray]:
        return 0.0, self.X[:, 0], self._indicators(np.array([0]))[0]

    def stops(self) -> list[Stop]:
        return [Stop(seg.t0, True) for seg in self.segments[1:]]

    def reached(self, t_stop: float) -> bool:
        return self.index >= len(self.segments) or self.segments[self.index].t0 >= t_stop

    def advance(self, t_stop: float) -> Piece:
        seg, dae, counts = self.segments[self.index], self.dae, self.counts
        self.index += 1
        integrator = dae.integrator(seg.t0, seg.tout, self.opts, self.compiled) if seg.t0 == 0.0 else \
            dae.restart(seg.t0, seg.tout, self.opts, self.compiled, self.x, self.z)
        out = integrate(dae, integrator, self.x, self.z, self.P)
        for name, key in _COUNTERS.items():
            counts[name] += int(out.stats.get(key, 0))
        n = out.xs.shape[1]
        keep = seg.rows[:n] >= 0
        rows = seg.rows[:n][keep]
        self.X[:, rows], self.W[:, rows] = out.xs[:, keep], out.ws[:, keep] + self.w0[:, None]
        self.good += len(rows)
        piece = Piece(self.run.grid[rows], self.X[:, rows].T, self._indicators(rows) if len(rows) else
                      np.zeros((0, len(self.events))))
        if out.failed or n < len(seg.tout):  # (counted in finish: an event before it is what stopped the run)
            t_last = float(seg.tout[n - 1]) if n else seg.t0
            piece.failure = diagnose(out, t_last, float(seg.tout[n]))
            return piece
        # The next segment starts from here: consistent values, not IDAS's interpolated z.
        self.x, self.w0 = out.xs[:, -1], out.ws[:, -1] + self.w0
        self.z = np.array(dae.consistent(self.x, seg.tout[-1], self.P)).ravel()
        return piece

    def restart(self, t: float) -> None:
        return None  # the next segment's IDAS call starts from the consistent state advance left

    def probe(self, window: Window, k: int) -> Callable[[float], np.ndarray]:
        t0, t1, x0, x1 = window.step(k)
        return lambda tau: np.array(self.dae.probe(x0, x1, t0, tau, t1 - t0, self.P)).ravel()

    def located(self, window: Window, k: int, index: int, tau: float) -> Located:
        t0, t1, x0, x1 = window.step(k)
        return Located(index, t0 + tau, self._event_value(x0, x1, t0, tau, t1 - t0, index))

    def at_start(self, index: int) -> Located:
        x0, h = self.X[:, 0], float(self.run.grid[1] - self.run.grid[0])
        return Located(index, 0.0, self._event_value(x0, x0, 0.0, 0.0, h, index))

    def finish(self, outcome: Outcome) -> March:
        """The output rows reached (before the event's time where one stopped the run), post-processed."""
        good = output_rows(self.run.grid, outcome.event.time, True) if outcome.event is not None else self.good
        self.counts["failed_segments"] += outcome.failure is not None
        march = self._finish(self.X[:, :good], self.W[:, :good], outcome.event, outcome.failure)
        march.events = outcome.met
        settings = self.solver.settings
        march.error_estimate = ErrorEstimate("tolerance", rtol=settings.rtol, atol=settings.atol)
        return march

    def _finish(self, X: np.ndarray, W: np.ndarray, event: Located | None, failure: Failure | None) -> March:
        """Post-process the outputs reached and measure the invariants over them."""
        run, dae, P, solver = self.run, self.dae, self.P, self.solver
        rows = X.shape[1]
        t = run.grid[:rows]
        a, N, C_dot = dae.post_on_grid(X, t, P, self.post_after)
        q, s, v, _ = (X[block].T for block in dae.x_blocks)
        N = public_multipliers(N.T, run.model.sizes)
        outputs = solver.outputs(run, q, s, N, v, a.T)
        stats = self._stats(outputs, W, C_dot)
        return March(rows, q, s, N, v, a.T, stats, event=event, failure=failure, outputs=outputs,
                     load_work=W[0], friction_work=W[1], damping_work=W[2],
                     series={"velocity_drift": np.max(np.abs(C_dot), axis=0)})

    def _event_value(self, x0: np.ndarray, x1: np.ndarray, t0: float, tau: float, h: float, index: int) -> float:
        """The value of event ``index``'s quantity at ``t0 + tau`` on the dense output between ``x0`` and ``x1``."""
        run, dae, P = self.run, self.dae, self.P
        x = np.array(dae.hermite(x0, x1, t0, tau, h, P)).ravel()
        _, N, _ = (np.array(v).ravel() for v in dae.post(x, t0 + tau, P))
        q, s, v, _ = (x[block] for block in dae.x_blocks)
        out = np.array(run.model.outputs(q, s, N, v, t0 + tau, run.init.p, run.init.l)).ravel()
        return float(out[run.model.output_names.index(run.model.events[index].quantity)])

    def _stats(self, outputs: np.ndarray, W: np.ndarray, C_dot: np.ndarray) -> IdasStats:
        run, dae, counts = self.run, self.dae, self.counts
        names = run.model.output_names
        constraint = np.max(np.abs(outputs[:, [names.index(c) for c in ("constraint_x", "constraint_y",
                                                                          "constraint_tangent")]]), axis=1)
        energy = np.sum([outputs[:, names.index(c)] for c in ("kinetic_energy", "strain_energy", "potential_energy")],
                        axis=0)
        balance = energy - W[0] - W[1] - W[2] - energy[0]
        compiled = self.compiled and dae.oracle(True) is not dae.dae
        return IdasStats(compiled=compiled, restart_time=self.t_break, max_position_drift=float(np.max(constraint)),
                         max_velocity_drift=float(np.max(np.abs(C_dot))),
                         max_energy_balance=float(np.max(np.abs(balance))), **counts)
