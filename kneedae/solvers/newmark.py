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

Compiled path (``compiled``, the default when a C compiler is found). The same step, with CasADi's
``fast_newton`` in place of ``newton`` (it performs the same iterations and can be generated as C),
is compiled with the model's outputs (:mod:`kneedae.codegen`, cached on disk) and marched by
``mapaccum`` over chunks of 1000 steps (the last one cut into 100, 10 and 1). ``fast_newton`` does
not report a failure, so each compiled step also returns the infinity norm of its scaled residual
at the accepted point: a step whose residual is not within ``abstol`` (or is not finite) is done
again by the uncompiled ``newton`` with ``error_on_fail``, and from there on exactly as on the
uncompiled path (halving, giving up). The results are those of the uncompiled path to round-off:
identical on the default run, where every step meets ``abstol``.
"""

from __future__ import annotations

import time
import weakref

import casadi as ca
import numpy as np

from .. import codegen
from ..model import KneeModel
from ..parameters import Parameters
from ..solution import SimulationError, Solution
from .base import Solver, casadi_errors_quiet, first_violation, model_outputs, stop, time_grid, use_compiled

STATE_SIZE = 12  # q (3), s (2), N (1), v (3), a (3)


def _split(x):
    return x[0:3], x[3:5], x[5], x[6:9], x[9:12]


def newmark_update(qn, vn, an, q, h):
    """Velocity and acceleration at t_n + h implied by the new position q (beta = 1/4, gamma = 1/2)."""
    v = 2 / h * (q - qn) - vn
    a = 4 / h**2 * (q - qn) - 4 / h * vn - an
    return v, a


def oscillation_lift_off(N: np.ndarray) -> str | None:
    """The message of a lift-off that Newmark's period-2h oscillation in N caused, or None.

    The average-acceleration rule leaves an undamped period-2h mode in the contact force (see
    ``abstol`` of :class:`NewmarkSolver`); over long runs it grows until its low swing reaches
    N <= 0 while the force's mean is still well above zero (IDAS, which has no such mode, keeps the
    contact). Over the last three values (N_{k-2}, N_{k-1}, N_k), the mean (N_{k-2} + 2 N_{k-1} + N_k) / 4
    removes that mode exactly and |N_{k-2} - 2 N_{k-1} + N_k| / 4 is its amplitude; a lift-off counts
    as the oscillation's when the mean is positive and the amplitude at least half of it (a real
    separation has a smooth N, whose amplitude is of order h^2 N'').

    Parameters
    ----------
    N : numpy.ndarray
        The contact force up to and including the first row with N <= 0.

    Returns
    -------
    str or None
        The detail for the :class:`~kneedae.SimulationError`; None when the lift-off looks real
        (or fewer than three values are given).
    """
    if len(N) < 3:
        return None
    a, b, c = (float(x) for x in N[-3:])
    mean, swing = (a + 2 * b + c) / 4, abs(a - 2 * b + c) / 4
    if not (mean > 0 and swing >= 0.5 * mean):
        return None
    return (f"contact force N <= 0 at a low swing of Newmark's period-2h oscillation in N (+-{swing:.3g} N "
            f"about a mean of {mean:.3g} N over the last steps): a numerical artefact of the method, not "
            "evidence that the bones separate; check the case with IDAS (method idas)")


def filtered_contact_force(N):
    """N with the period-2h mode of the average-acceleration rule removed: the (1, 2, 1)/4 filter.

    ``(N[j-1] + 2 N[j] + N[j+1]) / 4`` inside, ``N[0]`` (consistent, no oscillation yet) at the start,
    ``(N[-2] + N[-1]) / 2`` at the end. The mode alternates sign every step and is fed by the Newton
    tolerance, so raw N is not a smooth function of the parameters at the ~0.01 N level; the filtered
    N is, and differs from the true force by O(h^2).

    Parameters
    ----------
    N : numpy.ndarray or casadi.MX or casadi.SX
        The contact force at consecutive steps: a numpy vector or a CasADi row.

    Returns
    -------
    numpy.ndarray or casadi.MX or casadi.SX
        The filtered force, same type and length (fewer than three values are returned unchanged).
    """
    if isinstance(N, np.ndarray):
        if N.size < 3:
            return N.copy()
        return np.concatenate([N[:1], (N[:-2] + 2 * N[1:-1] + N[2:]) / 4, (N[-2:-1] + N[-1:]) / 2])
    n = N.numel()
    if n < 3:
        return N
    return ca.horzcat(N[0], (N[:, 0:n - 2] + 2 * N[:, 1:n - 1] + N[:, 2:n]) / 4, (N[n - 2] + N[n - 1]) / 2)


class NewmarkEquations:
    """The discretised equations of one step, as CasADi Functions of a model (built once).

    State ``x = (q, s, N, v, a)`` (12); ``z = (q, s, N)`` are a step's unknowns.

    Attributes
    ----------
    residual(z, x_n, t, h, p, l) -> r (6)
        Equations of motion scaled by h^2 / (4 m_i) (metres, radians) and the contact constraints.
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
        self.step = ca.Function("newmark_step", inputs, [self._next(z_next, xn, h)], ["x_n", "t", "h", "p", "l"],
                                ["x"])
        self._marches: dict[int, ca.Function] = {}
        self._settings = (linearised, abstol, max_iter)
        self._compiled: _CompiledMarch | None | bool = False  # False: not tried yet

    @staticmethod
    def _next(z_next, xn, h):
        """The state after the step: the unknowns, then Newmark's velocity and acceleration."""
        qn, _, _, vn, an = _split(xn)
        v1, a1 = newmark_update(qn, vn, an, z_next[0:3], h)
        return ca.vertcat(z_next, v1, a1)

    def compiled(self) -> _CompiledMarch | None:
        """The compiled march (built, or found in the disk cache, on first use); None without a compiler."""
        if self._compiled is False:
            self._compiled = self._build_compiled()
        return self._compiled

    def _build_compiled(self) -> _CompiledMarch | None:
        linearised, abstol, max_iter = self._settings
        xn, t, h = ca.MX.sym("x_n", STATE_SIZE), ca.MX.sym("t"), ca.MX.sym("h")
        p = ca.MX.sym("p", self.residual.size1_in(4))
        l = ca.MX.sym("l", self.residual.size1_in(5))  # noqa: E741
        if linearised:
            z_next = self.step(xn, t, h, p, l)[0:6]
        else:
            # The uncompiled path's iterations, in a form CasADi generates as C. newton spends its last
            # iteration evaluating the residual it then accepts; fast_newton returns its last update
            # unevaluated (the check below evaluates it): one update fewer accepts the same steps.
            solver = ca.rootfinder("newmark_fast_newton", "fast_newton", self.residual,
                                   {"abstol": abstol, "abstolStep": 1e-15, "max_iter": max(max_iter - 1, 0)})
            qn, sn, n_n, vn, an = _split(xn)
            z_next = solver(ca.vertcat(qn + h * vn + h**2 / 2 * an, sn, n_n), xn, t, h, p, l)
        worst = ca.mmax(ca.fabs(self.residual(z_next, xn, t, h, p, l)))
        step = ca.Function("newmark_checked_step", [xn, t, h, p, l], [self._next(z_next, xn, h), worst])
        marches = []
        for size in codegen.SIZES:
            x0, ts, hs = ca.MX.sym("x0", STATE_SIZE), ca.MX.sym("t", 1, size), ca.MX.sym("h", 1, size)
            X, R = step.mapaccum(f"newmark_accum_{size}", size, [0], [0])(x0, ts, hs, ca.repmat(p, 1, size),
                                                                          ca.repmat(l, 1, size))
            marches.append(ca.Function(f"newmark_march_{size}", [x0, ts, hs, p, l], [X, R]))
        built = codegen.build("newmark", marches)
        if built is None:
            return None
        return _CompiledMarch({size: codegen.Evaluator(built[f"newmark_march_{size}"]) for size in codegen.SIZES})

    def march(self, n: int) -> ca.Function:
        """``n`` steps in one call: (x_0, t (1 x n), h (1 x n), p, l) -> X (12 x n)."""
        if n not in self._marches:
            self._marches[n] = self.step.mapaccum("newmark_march", n)
        return self._marches[n]


class _CompiledMarch:
    """Compiled marches of 1000, 100, 10 and 1 steps, evaluated in place on the solver's arrays."""

    def __init__(self, evaluators: dict[int, codegen.Evaluator]):
        self.evaluators = evaluators

    def __call__(self, states: np.ndarray, residuals: np.ndarray, t: np.ndarray, h: np.ndarray, first: int,
                 n: int, p: np.ndarray, l: np.ndarray) -> None:  # noqa: E741
        """Steps ``first`` to ``first + n``: fills ``states[first + 1:first + n + 1]`` and
        ``residuals[first:first + n]`` (max |scaled residual| of each step) from ``states[first]``;
        ``t`` and ``h`` are the end time and length of each step."""
        for start, size in codegen.pieces(n):
            k = first + start
            self.evaluators[size]([states[k], t[k:k + size], h[k:k + size], p, l],
                                  [states[k + 1:k + size + 1], residuals[k:k + size]])


_STEPPERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_EQUATIONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def newmark_equations(model: KneeModel) -> NewmarkEquations:
    """The model's :class:`NewmarkEquations`, built on first use."""
    if model not in _EQUATIONS:
        _EQUATIONS[model] = NewmarkEquations(model)
    return _EQUATIONS[model]


def converged_march(model: KneeModel, n: int, abstol: float = 1e-14, max_iter: int = 30) -> ca.Function:
    """``n`` converged Newmark steps as one differentiable CasADi Function (uncompiled).

    ``(x_0, t (1 x n), h (1 x n), p, l) -> X (12 x n)``, with ``x = (q, s, N, v, a)``, ``t`` the end
    time and ``h`` the length of each step. The Newton solve of each step raises on failure
    (``error_on_fail``); derivatives go through it exactly (implicit function theorem), which is
    what parameter fitting needs. The same step as :class:`NewmarkSolver`'s.
    """
    return _stepper(model, False, abstol, max_iter).march(n)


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
    chunk : int, optional
        Steps per ``mapaccum`` call; the checks for lift-off and domain exits run after each.
        Default: 500, or 1000 on the compiled path (whose calls come in sizes 1000, 100, 10, 1).
    compiled : bool, optional
        Run the step and the outputs as compiled C (see the module docstring). Default: compiled
        unless the environment variable ``KNEEDAE_COMPILE`` is 0. Where no C compiler is found the
        solver says so in one logged line and runs uncompiled; it never fails for that.
    """

    def __init__(self, dt: float | None = None, linearised: bool = False, abstol: float = 1e-14,
                 max_iter: int = 30, max_halvings: int = 6, chunk: int | None = None,
                 compiled: bool | None = None):
        if dt is not None and not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.dt, self.linearised, self.abstol = dt, linearised, abstol
        self.max_iter, self.max_halvings, self.chunk = max_iter, max_halvings, chunk
        self.compiled = compiled
        self.name = "newmark-linearised" if linearised else "newmark"

    @property
    def settings(self) -> dict:
        return {"dt": self.dt, "linearised": self.linearised, "abstol": self.abstol,
                "max_iter": self.max_iter, "max_halvings": self.max_halvings, "compiled": self.compiled}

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
        compiled = use_compiled(self.compiled)
        march = stepper.compiled() if compiled else None
        stats["compiled"] = march is not None
        if march is not None:
            residuals = np.zeros(n_steps)
            stats["compiled_steps_redone"] = 0

        chunk = self.chunk or (codegen.SIZES[0] if march is not None else 500)
        done = checked = 0
        while done < n_steps and failure is None:
            n = min(chunk, n_steps - done)
            if march is not None:
                count, failure = self._compiled_chunk(march, stepper, params, states, residuals, grid, done, n,
                                                      init, stats)
                done += count
            else:
                t_row, h_row = grid[done + 1:done + n + 1][None, :], steps[done:done + n][None, :]
                try:
                    with casadi_errors_quiet():
                        block = np.array(stepper.march(n)(states[done], t_row, h_row, init.p, init.l)).T
                except RuntimeError:
                    block, failure = self._step_by_step(stepper, states[done], grid[done:done + n + 1], init,
                                                        stats)
                states[done + 1:done + 1 + len(block)] = block
                done += len(block)
            stats["chunks"] += 1
            rows = slice(checked, done + 1)  # rows before ``checked`` passed already
            bad = first_violation(params, grid[rows], states[rows, 3:5], states[rows, 5])
            checked = done + 1
            if bad is not None:
                failure = ("violation", bad[0] + rows.start) + bad[1:]
                done = failure[1]

        last = done + 1
        stats["steps"] = last - 1
        outputs = model_outputs(model, grid[:last], states[:last, 0:3], states[:last, 3:5], states[:last, 5],
                                states[:last, 6:9], init.p, init.l, compiled=compiled)
        sol = Solution.from_states(
            model, params, grid[:last], states[:last, 0:3], states[:last, 3:5], states[:last, 5],
            states[:last, 6:9], states[:last, 9:12], outputs=outputs, method=self.name, settings=settings,
            stats=stats,
        )
        sol.wall_time = time.perf_counter() - start
        if failure is not None:
            if failure[0] == "violation":
                _, row, cause, value, detail = failure
                if cause == "lift-off":
                    detail = oscillation_lift_off(states[max(row - 2, 0):row + 1, 5]) or detail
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
            if march is not None and stats["compiled_steps_redone"] == 0:
                worst = float(np.max(residuals[:last - 1], initial=0.0))  # computed by the compiled steps
            else:
                worst = self._max_residual(stepper, states[:last], grid[:last], init)
            stats["max_newton_residual"] = worst
            if worst > 1e3 * self.abstol:  # a step accepted without converging: never pass it on
                raise stop(sol, len(sol.t) - 1, "newton", worst,
                           "a Newmark step was accepted with a residual far above the Newton tolerance")
        return sol

    def _compiled_chunk(self, march: _CompiledMarch, stepper: _Stepper, params: Parameters, states: np.ndarray,
                        residuals: np.ndarray, grid: np.ndarray, first: int, n: int, init, stats: dict):
        """Steps ``first`` to ``first + n`` compiled, each step whose residual is not within ``abstol``
        done again uncompiled (``newton`` with ``error_on_fail``, halving on failure).

        Returns ``(steps done, failure or None)`` like :meth:`_step_by_step`.
        """
        end_times, lengths = grid[1:], np.diff(grid)
        k, stop_at = first, first + n
        while k < stop_at:
            march(states, residuals, end_times, lengths, k, stop_at - k, init.p, init.l)
            if self.linearised:  # one linearisation: nothing to converge
                return n, None
            converged = residuals[k:stop_at] <= self.abstol  # False for nan
            if converged.all():
                return n, None
            bad = k + int(np.argmin(converged))
            rows = slice(first, bad + 1)
            if first_violation(params, grid[rows], states[rows, 3:5], states[rows, 5]) is not None:
                return bad - first, None  # the contact model failed first: the caller reports that
            stats["compiled_steps_redone"] += 1
            block, failure = self._step_by_step(stepper, states[bad], grid[bad:bad + 2], init, stats)
            if failure is not None or len(block) == 0:
                return bad - first, failure
            states[bad + 1] = block[0]
            residuals[bad] = np.nan  # checked by newton itself
            k = bad + 1
        return n, None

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
