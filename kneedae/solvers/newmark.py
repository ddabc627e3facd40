"""Newmark's average-acceleration method on the six equations (MODEL.md section 9).

Per step from t_n to t_{n+1} = t_n + h, with q = (x0, y0, alpha):

    v_{n+1} = 2/h (q_{n+1} - q_n) - v_n
    a_{n+1} = 4/h^2 (q_{n+1} - q_n) - 4/h v_n - a_n

and the six unknowns (q, xc, xc', N) at t_{n+1} solve the three equations of motion, scaled by
h^2 / (4 m_i) so that their residual is in metres (radians) like the constraints', together
with the three contact constraints. The default solves them to convergence with CasADi's Newton
rootfinder (``error_on_fail``); ``linearised=True`` takes one Newton step from the previous
state instead, the seed's "Delta^2 and higher orders neglected".

The march is one ``mapaccum`` call per chunk of steps. A chunk whose Newton solve fails is redone
step by step, each failed step retried as two half steps (recursively), before the run gives up.
"""

from __future__ import annotations

import time
import weakref

import casadi as ca
import numpy as np

from ..model import KneeModel
from ..parameters import Parameters
from ..solution import SimulationError, Solution
from .base import Solver, casadi_errors_quiet, first_violation, stop, time_grid

STATE_SIZE = 12  # q (3), s (2), N (1), v (3), a (3)


def _split(x):
    return x[0:3], x[3:5], x[5], x[6:9], x[9:12]


def newmark_update(qn, vn, an, q, h):
    """Velocity and acceleration at t_n + h implied by the new position q (beta = 1/4, gamma = 1/2)."""
    v = 2 / h * (q - qn) - vn
    a = 4 / h**2 * (q - qn) - 4 / h * vn - an
    return v, a


class NewmarkEquations:
    """The discretised equations of one step, as CasADi Functions of a model (built once).

    State ``x = (q, s, N, v, a)`` (12); ``z = (q, s, N)`` are a step's unknowns.

    Attributes
    ----------
    residual(z, x_n, t, h, p, l) -> r (6)
        Equations of motion scaled by h^2 / (4 m_i) (metres, radians) and the contact constraints.
    defect(x, x_n, t, h, p, l) -> d (12)
        Zero exactly when ``x`` is the Newmark step from ``x_n``: the residual, then v and a minus
        their update from q.
    interpolate(x_n, x, tau, h) -> (q, s, N, v)
        The state at t_n + tau, 0 <= tau <= h, as the method sees it: the acceleration is constant,
        (a_n + a)/2, over the step, so q is quadratic and v linear; s and N are interpolated linearly.
    """

    def __init__(self, model: KneeModel):
        xn = ca.SX.sym("x_n", STATE_SIZE)
        x = ca.SX.sym("x", STATE_SIZE)
        t, h, tau = ca.SX.sym("t"), ca.SX.sym("h"), ca.SX.sym("tau")
        p = ca.SX.sym("p", len(model.parameter_keys))
        l = ca.SX.sym("l", len(model.ligaments))  # noqa: E741
        qn, sn, n_n, vn, an = _split(xn)
        z = x[0:6]
        q, s, N = z[0:3], z[3:5], z[5]
        v, a = newmark_update(qn, vn, an, q, h)
        mass = model.mass(p)
        force = model.generalized_force(q, v, s, N, t, p, l)
        residual = ca.vertcat((mass * a - force) * h**2 / (4 * mass), model.constraints(q, s, p))
        self.residual = ca.Function("newmark_residual", [z, xn, t, h, p, l], [residual])
        defect = ca.vertcat(self.residual(z, xn, t, h, p, l), x[6:9] - v, x[9:12] - a)
        self.defect = ca.Function("newmark_defect", [x, xn, t, h, p, l], [defect])
        _, s1, n1, _, a1 = _split(x)
        mean_a = (an + a1) / 2
        theta = tau / h
        self.interpolate = ca.Function(
            "newmark_interpolate", [xn, x, tau, h],
            [qn + vn * tau + mean_a * tau**2 / 2, sn + theta * (s1 - sn), n_n + theta * (n1 - n_n), vn + mean_a * tau],
            ["x_n", "x", "tau", "h"], ["q", "s", "N", "v"],
        )


class _Stepper:
    """The CasADi Functions of one Newmark variant for one model, built once."""

    def __init__(self, model: KneeModel, linearised: bool, abstol: float, max_iter: int):
        xn = ca.SX.sym("x_n", STATE_SIZE)
        z = ca.SX.sym("z", 6)
        t = ca.SX.sym("t")
        h = ca.SX.sym("h")
        p = ca.SX.sym("p", len(model.parameter_keys))
        l = ca.SX.sym("l", len(model.ligaments))  # noqa: E741
        qn, sn, n_n, vn, an = _split(xn)
        self.residual = newmark_equations(model).residual
        residual = self.residual(z, xn, t, h, p, l)

        if linearised:
            z0 = ca.vertcat(qn, sn, n_n)  # expand about the previous state
            r0 = ca.substitute(residual, z, z0)
            jac = ca.substitute(ca.jacobian(residual, z), z, z0)
            z_next = z0 - ca.solve(jac, r0)
            inputs = [xn, t, h, p, l]
        else:
            solver = ca.rootfinder(
                "newmark_newton", "newton", self.residual,
                {"abstol": abstol, "abstolStep": 1e-15, "max_iter": max_iter, "error_on_fail": True},
            )
            xn_mx = ca.MX.sym("x_n", STATE_SIZE)
            t, h = ca.MX.sym("t"), ca.MX.sym("h")
            p, l = ca.MX.sym("p", p.shape[0]), ca.MX.sym("l", l.shape[0])  # noqa: E741
            qn, sn, n_n, vn, an = _split(xn_mx)
            guess = ca.vertcat(qn + h * vn + h**2 / 2 * an, sn, n_n)
            z_next = solver(guess, xn_mx, t, h, p, l)
            xn = xn_mx
            inputs = [xn, t, h, p, l]
        v1, a1 = newmark_update(qn, vn, an, z_next[0:3], h)
        x_next = ca.vertcat(z_next, v1, a1)
        self.step = ca.Function("newmark_step", inputs, [x_next], ["x_n", "t", "h", "p", "l"], ["x"])
        self._marches: dict[int, ca.Function] = {}

    def march(self, n: int) -> ca.Function:
        """``n`` steps in one call: (x_0, t (1 x n), h (1 x n), p, l) -> X (12 x n)."""
        if n not in self._marches:
            self._marches[n] = self.step.mapaccum("newmark_march", n)
        return self._marches[n]


_STEPPERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_EQUATIONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def newmark_equations(model: KneeModel) -> NewmarkEquations:
    """The model's :class:`NewmarkEquations`, built on first use."""
    if model not in _EQUATIONS:
        _EQUATIONS[model] = NewmarkEquations(model)
    return _EQUATIONS[model]


def _stepper(model: KneeModel, linearised: bool, abstol: float, max_iter: int) -> _Stepper:
    cache = _STEPPERS.setdefault(model, {})
    key = (linearised, abstol, max_iter)
    if key not in cache:
        cache[key] = _Stepper(model, linearised, abstol, max_iter)
    return cache[key]


class NewmarkSolver(Solver):
    """Average-acceleration Newmark with a converged (or single) Newton solve per step.

    Parameters
    ----------
    dt : float, optional
        Step size (s). Default: the parameter set's ``simulation.dt``.
    linearised : bool, default False
        One linearisation per step about the previous state (the seed's procedure) instead of a
        converged Newton solve. Not checked for convergence: it is first-order consistent only
        in the constraint error it leaves, which is reported in the solution.
    abstol : float, default 1e-14
        Newton tolerance on the scaled residual (m, rad). Tight on purpose: the average-acceleration
        rule has an undamped period-2h mode in the contact force (it is applied to the index-3
        system), and the Newton tolerance feeds it; 1e-12 lets it reach ~14 N at h = 2.5e-5 s,
        1e-14 keeps it below ~0.5 N there and ~0.04 N at the default h = 1e-4 s.
    max_iter : int, default 30
        Newton iterations before a step counts as failed.
    max_halvings : int, default 6
        How many times a failed step is split in two before the run gives up.
    chunk : int, default 500
        Steps per ``mapaccum`` call; the checks for lift-off and domain exits run after each.
    """

    def __init__(self, dt: float | None = None, linearised: bool = False, abstol: float = 1e-14,
                 max_iter: int = 30, max_halvings: int = 6, chunk: int = 500):
        if dt is not None and not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.dt, self.linearised, self.abstol = dt, linearised, abstol
        self.max_iter, self.max_halvings, self.chunk = max_iter, max_halvings, chunk
        self.name = "newmark-linearised" if linearised else "newmark"

    @property
    def settings(self) -> dict:
        return {"dt": self.dt, "linearised": self.linearised, "abstol": self.abstol,
                "max_iter": self.max_iter, "max_halvings": self.max_halvings}

    def solve(self, model: KneeModel, params: Parameters, t_end: float | None = None) -> Solution:
        start = time.perf_counter()
        dt = self.dt if self.dt is not None else params["simulation.dt"]
        t_end = t_end if t_end is not None else params["simulation.t_end"]
        stepper = _stepper(model, self.linearised, self.abstol, self.max_iter)
        init = model.initial_state(params)
        grid = time_grid(t_end, dt)
        steps = np.diff(grid)
        n_steps = len(steps)
        states = np.empty((n_steps + 1, STATE_SIZE))
        states[0] = np.concatenate([init.q, init.s, [init.N], init.v, init.a])
        stats = {"steps": n_steps, "chunks": 0, "step_retries": 0}
        settings = {**self.settings, "dt": dt}
        failure: tuple | None = None

        done = 0
        while done < n_steps and failure is None:
            n = min(self.chunk, n_steps - done)
            t_row, h_row = grid[done + 1:done + n + 1][None, :], steps[done:done + n][None, :]
            try:
                with casadi_errors_quiet():
                    block = np.array(stepper.march(n)(states[done], t_row, h_row, init.p, init.l)).T
            except RuntimeError:
                block, failure = self._step_by_step(stepper, states[done], grid[done:done + n + 1], init, stats)
            states[done + 1:done + 1 + len(block)] = block
            stats["chunks"] += 1
            rows = slice(0, done + 1 + len(block))
            done += len(block)
            bad = first_violation(params, grid[rows], states[rows, 3:5], states[rows, 5])
            if bad is not None:
                failure = ("violation",) + bad
                done = bad[0]

        last = done + 1
        stats["steps"] = last - 1
        sol = Solution.from_states(
            model, params, grid[:last], states[:last, 0:3], states[:last, 3:5], states[:last, 5],
            states[:last, 6:9], states[:last, 9:12], method=self.name, settings=settings, stats=stats,
        )
        sol.wall_time = time.perf_counter() - start
        if failure is not None:
            if failure[0] == "violation":
                _, row, cause, value, detail = failure
                raise stop(sol, row, cause, value, detail)
            _, t_fail, h_fail = failure
            partial = sol.truncated(len(sol.t))
            err = SimulationError(
                t_fail, "newton", h_fail,
                f"Newton did not converge from t = {t_fail:.6g} s even with the step halved "
                f"{self.max_halvings} times (smallest step in value)",
            )
            partial.complete, partial.error = False, str(err)
            err.solution = partial
            raise err
        if not self.linearised and stats["step_retries"] == 0:
            worst = self._max_residual(stepper, states, grid, init)
            stats["max_newton_residual"] = worst
            if worst > 1e3 * self.abstol:  # a step accepted without converging: never pass it on
                raise stop(sol, len(sol.t) - 1, "newton", worst,
                           "a Newmark step was accepted with a residual far above the Newton tolerance")
        return sol

    def _step_by_step(self, stepper: _Stepper, x0: np.ndarray, grid: np.ndarray, init, stats: dict):
        """Steps one at a time with halving on failure; returns (rows done, failure or None)."""
        rows, x = [], x0
        for k in range(len(grid) - 1):
            try:
                x = self._advance(stepper, x, grid[k], grid[k + 1], init, 0, stats)
            except _GiveUp as give_up:
                return np.array(rows).reshape(-1, STATE_SIZE), ("newton", give_up.time, give_up.h)
            rows.append(x)
            if x[5] <= 0:  # lift-off: stop here, the caller reports it
                break
        return np.array(rows).reshape(-1, STATE_SIZE), None

    def _advance(self, stepper, x, t0, t1, init, depth, stats):
        try:
            with casadi_errors_quiet():
                return np.array(stepper.step(x, t1, t1 - t0, init.p, init.l)).ravel()
        except RuntimeError:
            if depth >= self.max_halvings:
                raise _GiveUp(t0, t1 - t0) from None
            stats["step_retries"] += 1
            mid = 0.5 * (t0 + t1)
            x = self._advance(stepper, x, t0, mid, init, depth + 1, stats)
            return self._advance(stepper, x, mid, t1, init, depth + 1, stats)

    def _max_residual(self, stepper, states, grid, init) -> float:
        """Largest scaled Newmark residual over the accepted steps (a check, not a cost)."""
        n = len(grid) - 1
        if n == 0:
            return 0.0
        z = states[1:, 0:6].T
        r = stepper.residual(z, states[:-1].T, grid[None, 1:], np.diff(grid)[None, :], init.p, init.l)
        return float(np.max(np.abs(np.array(r))))


class _GiveUp(Exception):
    def __init__(self, time: float, h: float):
        self.time, self.h = time, h
