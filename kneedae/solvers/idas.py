"""SUNDIALS IDAS on the knee model reduced by hand to a semi-explicit index-1 DAE (MODEL.md section 9).

Formulation. The contact abscissae ``s = (xc, xc')`` are promoted to differential states with the
pose, and the three position constraints ``C(q, s) = 0`` are replaced by their Baumgarte-stabilised
second time derivative, so that the DAE handed to IDAS is

    differential  x = (q, s, v, w):   q' = v,  s' = w,  v' = a,  w' = b
    algebraic     z = (a, b, N):      0 = M a - Q(q, v, s, N, t)
                                      0 = C'' + 2 omega C' + omega^2 C
    quadratures                       W_load' = load_power,  W_friction' = friction_power

with ``M``, ``Q``, ``C``, ``C'`` and ``C''`` taken from the model's ``mass``, ``generalized_force``,
``constraints`` and ``constraint_rates`` Functions; nothing is restated here. The algebraic part
is linear in ``z`` with the non-singular matrix that ``KneeModel.accelerations`` solves, so the
system is index 1.

Why this form: of the three hand reductions measured on the default run (algebraic residual as
above; ``z = accelerations(x)`` as an explicit algebraic equation; the pure ODE
``x' = (v, w, accelerations(x))``), this one is the cheapest for IDAS, whose Jacobian of the short
residual is sparse and cheap, where the other two differentiate through the symbolic 6 x 6 solve:
6.6 ms / 10 ms of IDAS time at rtol 1e-6 / 1e-8 against 10 / 15 ms (explicit) and 9.5 / 14 ms
(ODE), for the same accuracy. The algebraic variables are left out of IDAS's error test
(``suppress_algebraic``, they follow from the states), which divides the step count by about three and
keeps very tight tolerances attainable (with N in the error test, rtol 1e-12 is out of reach of
the force residual's round-off). ``casadi.dae_reduce_index`` is not used: it fails on this model.

The Baumgarte rate ``omega`` (default 300 1/s) was chosen by measurement on the default run at
rtol 1e-8 (against IDAS at rtol 1e-11): from omega = 0 to 30, 100, 300, 1000, 2000 1/s the position
drift max |C| goes 1.4e-9, 8.4e-10, 4.6e-10, 3.1e-10, 1.0e-10, 4.6e-11 m, the relative error in N
1.6e-8, 6.8e-9, 6.1e-9, 5.8e-9, 3.0e-8, 8.9e-8, and the frictionless energy balance at rtol 1e-10
1.2e-8 J without stabilisation, 1.0e-9 to 1.4e-9 J with it; the cost does not change. 300 1/s
keeps N at its best while the drift is within a factor 3 of its best; 1/omega = 3.3 ms is short
against the 0.1 s pulse and long against IDAS's steps.

Time stepping. The run is integrated on ``[0, t0]`` and restarted on ``[t0, t_end]``, where
``t0 = load.duration`` ends the pulse with a kink (a jump for a rectangular pulse); IDAS
recomputes consistent ``z`` and ``x'`` at the restart (``calc_ic``). Output is on the Newmark grid
``base.time_grid(t_end, dt)``; IDAS steps freely and interpolates there. The states at the output
times go through ``KneeModel.accelerations`` (same ``omega``) for ``a`` and ``N``, so the returned
accelerations and contact force are consistent with the returned states.

Failures. Lift-off (N <= 0) and contact points leaving their domains are found at the output times
with :func:`~kneedae.solvers.base.first_violation` and stop the run exactly as in the Newmark
solver. A RuntimeError from IDAS (too much work, repeated error-test or convergence failures, a
failed initialisation) makes the solver integrate the failed segment again on shorter output grids
(bisection) to recover the run up to the last output time IDAS reaches; IDAS's steps do not depend
on the output times, so this is the failed run itself (but for its last few steps, to the
tolerance). A lift-off or domain exit in it is reported as such (IDAS usually fails only after the
contact model has left its domain); otherwise the solver raises :class:`~kneedae.SimulationError`
with cause ``"idas"`` and that partial solution.
"""

from __future__ import annotations

import re
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .. import codegen
from ..model import KneeModel
from ..parameters import Parameters
from ..solution import SimulationError, Solution
from .base import Solver, casadi_errors_quiet, first_violation, model_outputs, stop, time_grid, use_compiled

N_X = 10  # q (3), s (2), v (3), w (2)
N_Z = 6  # a (3), b (2), N (1)
_STAT_KEYS = {  # summary name -> IDAS counter in integrator.stats()
    "steps": "nsteps",
    "function_evaluations": "nfevals",
    "error_test_failures": "netfails",
    "newton_iterations": "nniters",
    "newton_convergence_failures": "nncfails",
    "jacobian_setups": "nlinsetups",
}
_CACHE_SIZE = 16  # integrators kept per model (one per distinct output grid and option set)


class _Dae:
    """The CasADi pieces of the index-1 DAE for one model, built once; integrators cached by grid."""

    def __init__(self, model: KneeModel):
        x, z, t = ca.SX.sym("x", N_X), ca.SX.sym("z", N_Z), ca.SX.sym("t")
        p = ca.SX.sym("p", len(model.parameter_keys))
        l = ca.SX.sym("l", len(model.ligaments))  # noqa: E741 - the seed's l_m
        omega = ca.SX.sym("omega")
        P = ca.vertcat(p, l, omega)
        q, s, v, w = x[0:3], x[3:5], x[5:8], x[8:10]
        a, b, N = z[0:3], z[3:5], z[5]

        C = model.constraints(q, s, p)
        C_dot, C_ddot = model.constraint_rates(q, s, v, w, a, b, p)
        alg = ca.vertcat(model.mass(p) * a - model.generalized_force(q, v, s, N, t, p, l),
                         C_ddot + 2 * omega * C_dot + omega**2 * C)
        y = model.outputs(q, s, N, v, t, p, l)
        names = model.output_names
        quad = ca.vertcat(y[names.index("load_power")], y[names.index("friction_power")])
        self.dae = {"x": x, "z": z, "p": P, "t": t, "ode": ca.vertcat(v, w, a, b), "alg": alg, "quad": quad}

        # Post-processing at the output times: consistent (a, N) and the velocity-level invariant.
        a_out, b_out, n_out = model.accelerations(q, s, v, w, t, p, l, omega)
        C_dot_out, _ = model.constraint_rates(q, s, v, w, a_out, b_out, p)
        self.post = ca.Function("idas_post", [x, t, P], [a_out, n_out, C_dot_out], ["x", "t", "P"],
                                ["a", "N", "C_dot"])
        self._stacked_post = ca.Function("idas_post_stacked", [x, t, P], [ca.vertcat(a_out, n_out, C_dot_out)])
        self._compiled_post: codegen.ChunkedMap | None | bool = False  # False: not tried yet
        self._compiled_dae: ca.Function | None | bool = False
        self._integrators: OrderedDict = OrderedDict()

    def post_on_grid(self, X: np.ndarray, t: np.ndarray, P: np.ndarray, compiled: bool):
        """``post`` at every column of ``X`` (10 x n): a (3 x n), N (1 x n), C_dot (3 x n)."""
        if compiled and self._compiled_post is False:
            built = codegen.build("idas_post", codegen.mapped_functions(self._stacked_post, "idas_post", 1))
            self._compiled_post = codegen.chunked_map(built, "idas_post") if built else None
        if compiled and self._compiled_post is not None:
            n = len(t)
            out = self._compiled_post([np.ascontiguousarray(X.T), np.ascontiguousarray(t).reshape(n, 1)],
                                      [np.ascontiguousarray(P, dtype=float)], np.empty((n, 7))).T
            return out[0:3], out[3:4], out[4:7]
        return (np.array(v) for v in self.post(X, t[None, :], P))

    def oracle(self, compiled: bool):
        """The DAE handed to IDAS: the expressions, or with ``compiled`` the same DAE as compiled C.

        The compiled DAE is a Function of CasADi's DAE scheme (t, x, z, p, u) -> (ode, alg, quad,
        zero) generated with its full Jacobian (``jac_knee_dae``), which IDAS then takes for its
        Newton matrix; None for no compiler falls back to the expressions.
        """
        if not compiled:
            return self.dae
        if self._compiled_dae is False:
            d = self.dae
            f = ca.Function("knee_dae", [d["t"], d["x"], d["z"], d["p"], ca.SX.sym("u", 0)],
                            [d["ode"], d["alg"], d["quad"], ca.SX(0, 1)], list(ca.dyn_in()), list(ca.dyn_out()))
            jac = f.jacobian()
            jac = ca.Function("jac_knee_dae", jac.sx_in(), jac.call(jac.sx_in()), jac.name_in(), jac.name_out())
            built = codegen.build("idas_dae", [f, jac])
            self._compiled_dae = built["knee_dae"] if built else None
        return self.dae if self._compiled_dae is None else self._compiled_dae

    def integrator(self, t0: float, tout: np.ndarray, opts: dict, compiled: bool = False) -> ca.Function:
        """IDAS from ``t0`` with output at ``tout``; built on first use for this grid and options."""
        key = (float(t0), np.asarray(tout, float).tobytes(), tuple(sorted(opts.items())), compiled)
        if key in self._integrators:
            self._integrators.move_to_end(key)
        else:
            self._integrators[key] = ca.integrator("knee_idas", "idas", self.oracle(compiled), float(t0),
                                                   list(tout), opts)
            if len(self._integrators) > _CACHE_SIZE:
                self._integrators.popitem(last=False)
        return self._integrators[key]


_DAES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _dae(model: KneeModel) -> _Dae:
    if model not in _DAES:
        _DAES[model] = _Dae(model)
    return _DAES[model]


@dataclass
class _Segment:
    t0: float
    tout: np.ndarray  # integrator output times, > t0
    rows: np.ndarray  # grid row of each output time, -1 for the restart time when off the grid


def _segments(grid: np.ndarray, t_break: float | None) -> list[_Segment]:
    """Split the output grid at ``t_break`` (kept as the segment end even when off the grid)."""
    rows = np.arange(1, len(grid))
    if t_break is None:
        return [_Segment(0.0, grid[1:], rows)]
    tol = 1e-9 * (grid[-1] - grid[0]) / max(len(grid) - 1, 1)
    first = grid[1:] < t_break - tol
    on_grid = np.abs(grid[1:] - t_break) <= tol
    second = grid[1:] > t_break + tol
    tout1 = np.append(grid[1:][first], t_break)
    rows1 = np.append(rows[first], rows[on_grid][0] if on_grid.any() else -1)
    return [_Segment(0.0, tout1, rows1), _Segment(t_break, grid[1:][second], rows[second])]


class _IdasFailure(Exception):
    """IDAS stopped before ``time``; ``xs, zs, ws`` hold the segment's outputs before that."""

    def __init__(self, time: float, flag: str, h: float, message: str, xs, zs, ws):
        super().__init__(message)
        self.time, self.flag, self.h, self.xs, self.zs, self.ws = time, flag, h, xs, zs, ws


def _flag(err: Exception) -> str:
    """``IDASolve returned IDA_TOO_MUCH_WORK`` and the like, from CasADi's message."""
    found = re.findall(r'(IDA\w+) returned "(\w+)"', str(err))
    return f"{found[-1][0]} returned {found[-1][1]}" if found else str(err).strip().splitlines()[-1]


class IdasSolver(Solver):
    """SUNDIALS IDAS (variable-order BDF) on the index-1 reduction of the knee DAE.

    See the module docstring for the formulation. Output is on the same grid as the Newmark
    solver; IDAS chooses its own steps, and its statistics (summed over the two segments either
    side of the pulse's end) go into ``Solution.stats`` with the invariants' drift.

    Parameters
    ----------
    rtol : float, default 1e-8
        IDAS relative tolerance.
    atol : float, default 1e-10
        IDAS absolute tolerance, the same for every differential state (m, rad, m/s, rad/s).
    omega : float, default 300.0
        Baumgarte rate (1/s) of the constraint stabilisation C'' + 2 omega C' + omega^2 C = 0; 0
        gives the plain index-1 system, whose position drift is unchecked.
    dt : float, optional
        Output step (s). Default: the parameter set's ``simulation.dt``. It does not limit IDAS's
        steps.
    max_num_steps : int, default 10000
        IDAS steps allowed between two output times before it gives up (``IDA_TOO_MUCH_WORK``).
    max_step_size : float, optional
        Upper bound on IDAS's step (s). Default: none.
    suppress_algebraic : bool, default True
        Leave the algebraic variables (a, b, N) out of IDAS's error test.
    restart : bool, default True
        Stop and restart IDAS at the end of the load pulse (t = ``load.duration``) when it falls
        inside the horizon, rather than step across its kink.
    compiled : bool, optional
        Hand IDAS the DAE and its Jacobian as compiled C, and evaluate the outputs and the
        post-processing at the output times compiled too. The outputs are the same; the
        trajectory agrees with the uncompiled one to round-off amplified by IDAS's step control
        (about 1e-12 on the default run). Default: compiled unless ``KNEEDAE_COMPILE`` is 0;
        without a C compiler, one logged line and the uncompiled path.

    Notes
    -----
    ``stats`` holds ``steps``, ``function_evaluations`` (residual evaluations),
    ``error_test_failures``, ``newton_iterations``, ``newton_convergence_failures`` and
    ``jacobian_setups`` from IDAS, ``segments``, and the invariants at the output times:
    ``max_position_drift`` (max |C|, m or rad), ``max_velocity_drift`` (max |dC/dt|) and
    ``max_energy_balance`` (max |energy - energy(0) - work| with the quadrature work, J). The
    per-time arrays are attributes of the returned :class:`Solution`. A segment that IDAS
    could not finish is counted in ``failed_segments``.

    Raises
    ------
    SimulationError
        ``lift-off`` or ``domain`` as for Newmark; ``idas`` when IDAS gives up, at the last output
        time it reached, with ``value`` its last step size (s; nan when it failed in the first
        output interval of a segment).
    """

    name = "idas"

    def __init__(self, rtol: float = 1e-8, atol: float = 1e-10, omega: float = 300.0, dt: float | None = None,
                 max_num_steps: int = 10000, max_step_size: float | None = None, suppress_algebraic: bool = True,
                 restart: bool = True, compiled: bool | None = None):
        for key, value in (("rtol", rtol), ("atol", atol)):
            if not 0 < value < 1:
                raise ValueError(f"{key} must be in (0, 1), got {value}")
        if not omega >= 0:
            raise ValueError(f"omega must be >= 0, got {omega}")
        if dt is not None and not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        if max_step_size is not None and not max_step_size > 0:
            raise ValueError(f"max_step_size must be positive, got {max_step_size}")
        if int(max_num_steps) < 1:
            raise ValueError(f"max_num_steps must be >= 1, got {max_num_steps}")
        self.rtol, self.atol, self.omega, self.dt = float(rtol), float(atol), float(omega), dt
        self.max_num_steps, self.max_step_size = int(max_num_steps), max_step_size
        self.suppress_algebraic, self.restart = bool(suppress_algebraic), bool(restart)
        self.compiled = compiled

    @property
    def settings(self) -> dict[str, Any]:
        return {"rtol": self.rtol, "atol": self.atol, "omega": self.omega, "dt": self.dt,
                "max_num_steps": self.max_num_steps, "max_step_size": self.max_step_size,
                "suppress_algebraic": self.suppress_algebraic, "restart": self.restart, "compiled": self.compiled}

    def _options(self) -> dict[str, Any]:
        opts: dict[str, Any] = {"reltol": self.rtol, "abstol": self.atol, "max_num_steps": self.max_num_steps,
                                "suppress_algebraic": self.suppress_algebraic}
        if self.max_step_size is not None:
            opts["max_step_size"] = float(self.max_step_size)
        return opts

    def solve(self, model: KneeModel, params: Parameters, t_end: float | None = None) -> Solution:
        start = time.perf_counter()
        dt = self.dt if self.dt is not None else params["simulation.dt"]
        t_end = t_end if t_end is not None else params["simulation.t_end"]
        dae = _dae(model)
        opts = self._options()
        init = model.initial_state(params)
        P = np.concatenate([init.p, init.l, [self.omega]])
        grid = time_grid(t_end, dt)
        duration = params["load.duration"]
        t_break = duration if self.restart and 0 < duration < t_end * (1 - 1e-12) else None
        segments = _segments(grid, t_break)

        X = np.full((N_X, len(grid)), np.nan)
        W = np.zeros((2, len(grid)))
        X[:, 0] = np.concatenate([init.q, init.s, init.v, init.w])
        x, z, w0 = X[:, 0], np.concatenate([init.a, init.b, [init.N]]), np.zeros(2)
        stats: dict[str, Any] = dict.fromkeys(_STAT_KEYS, 0)
        stats["segments"] = len(segments)
        stats["compiled"] = dae.oracle(use_compiled(self.compiled)) is not dae.dae
        stats["restart_time"] = t_break
        failure: _IdasFailure | None = None
        good = 1  # rows of the grid filled so far

        for seg in segments:
            if len(seg.tout) == 0:
                continue
            try:
                xs, zs, ws = self._segment(dae, seg, x, z, P, opts, stats)
            except _IdasFailure as fail:
                xs, zs, ws, failure = fail.xs, fail.zs, fail.ws, fail
            ws = ws + w0[:, None]
            n = xs.shape[1]
            keep = seg.rows[:n] >= 0
            X[:, seg.rows[:n][keep]] = xs[:, keep]
            W[:, seg.rows[:n][keep]] = ws[:, keep]
            good += int(np.count_nonzero(keep))
            if failure is not None:
                break
            x, z, w0 = xs[:, -1], zs[:, -1], ws[:, -1]

        sol = self._solution(model, params, dae, grid[:good], X[:, :good], W[:, :good], P, stats, dt)
        sol.wall_time = time.perf_counter() - start
        bad = first_violation(params, sol.t, sol.s, sol.N)
        self._invariants(sol, len(sol.t) if bad is None else max(bad[0], 1))
        if bad is not None:
            raise stop(sol, *bad)
        if failure is not None:
            err = SimulationError(
                float(sol.t[-1]), "idas", failure.h,
                f"IDAS stopped between the output times {sol.t[-1]:.6g} s and {failure.time:.6g} s "
                f"({failure.flag}); value: its last step size (s), nan if it failed in the first interval",
            )
            partial = sol.truncated(len(sol.t))
            partial.complete, partial.error = False, str(err)
            err.solution = partial
            raise err
        return sol

    def _segment(self, dae: _Dae, seg: _Segment, x0, z0, P, opts, stats):
        """Integrate one segment: states (10 x n), algebraic (6 x n) and work (2 x n) at its outputs.

        When IDAS fails, the segment is integrated again from its start with ever shorter output
        grids (bisection). IDAS's steps do not depend on the output times, only on the last one (it
        stops there exactly), so the longest grid that succeeds reproduces the failed run up to its
        last output time: to round-off, but for IDAS's last few steps, which differ at the level of
        its tolerance. :class:`_IdasFailure` carries what was computed.
        """
        try:
            integrator = dae.integrator(seg.t0, seg.tout, opts, use_compiled(self.compiled))
            return self._run(integrator, x0, z0, P, stats)
        except RuntimeError as exc:
            error = exc
        good, bad = 0, len(seg.tout)  # outputs known to be reached / known to fail
        best = (np.zeros((N_X, 0)), np.zeros((N_Z, 0)), np.zeros((2, 0))), float("nan")
        probe_stats: dict[str, Any] = {}
        while bad - good > 1:
            k = (good + bad) // 2
            probe = ca.integrator("knee_idas_probe", "idas", dae.oracle(use_compiled(self.compiled)), float(seg.t0),
                                  list(seg.tout[:k]), opts)
            trial: dict[str, Any] = dict.fromkeys(_STAT_KEYS, 0)
            try:
                result = self._run(probe, x0, z0, P, trial)
            except RuntimeError as exc:
                bad, error = k, exc
                continue
            good, best, probe_stats = k, (result, float(probe.stats()["hlast"])), trial
        for name in _STAT_KEYS:
            stats[name] += probe_stats.get(name, 0)
        stats["failed_segments"] = stats.get("failed_segments", 0) + 1
        (xs, zs, ws), h_last = best
        raise _IdasFailure(float(seg.tout[good]), _flag(error), h_last, str(error), xs, zs, ws)

    @staticmethod
    def _run(integrator: ca.Function, x0, z0, P, stats):
        with casadi_errors_quiet():
            res = integrator(x0=x0, z0=z0, p=P)
        _add_stats(stats, integrator.stats())
        return np.array(res["xf"]), np.array(res["zf"]), np.array(res["qf"])

    def _solution(self, model, params, dae: _Dae, t, X, W, P, stats, dt) -> Solution:
        compiled = use_compiled(self.compiled)
        a, N, C_dot = dae.post_on_grid(X, t, P, compiled)
        n_p, n_l = len(model.parameter_keys), len(model.ligaments)
        outputs = model_outputs(model, t, X[0:3].T, X[3:5].T, N.ravel(), X[5:8].T, P[:n_p], P[n_p:n_p + n_l],
                                compiled=compiled)
        sol = Solution.from_states(
            model, params, t, X[0:3].T, X[3:5].T, N.ravel(), X[5:8].T, a.T, outputs=outputs,
            method=self.name, settings={**self.settings, "dt": dt}, stats=stats,
        )
        sol.load_work, sol.friction_work = W[0], W[1]
        sol.series["velocity_drift"] = np.max(np.abs(C_dot), axis=0)
        return sol

    @staticmethod
    def _invariants(sol: Solution, n: int) -> None:
        """The invariants' worst values over the first ``n`` output times, into ``sol.stats``."""
        sol.stats["max_position_drift"] = float(np.max(sol.constraint_residual[:n]))
        sol.stats["max_velocity_drift"] = float(np.max(sol.series["velocity_drift"][:n]))
        sol.stats["max_energy_balance"] = float(np.max(np.abs(sol.energy_balance()[:n])))


def _add_stats(stats: dict, idas_stats: dict) -> None:
    for name, key in _STAT_KEYS.items():
        stats[name] += int(idas_stats[key])
