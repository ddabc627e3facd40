"""The index-1 reduction of the knee DAE as IDAS takes it (:class:`Dae`: the differential and algebraic unknowns,
the residual, the quadratures, the integrators built once per output grid), and one IDAS call on a segment of the
output times between two of the model's discontinuities (:func:`segments`, :func:`integrate`), with what a failed
call says (:func:`diagnose`). The formulation is in :mod:`kneedae.solvers.idas`.
"""

from __future__ import annotations

import re
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .. import codegen, messages
from ..bounded import BoundedCache
from ..model import KneeModel
from .base import hermite
from .blocks import algebraic, differential
from .grid import SAME_TIME
from .records import Failure

QUADRATURES = ("load_power", "friction_power", "damping_power")
#: With a patella, the least absolute tolerance of the algebraic unknowns (a, b, N; m/s^2, rad/s^2, N). They are
#: out of the error test (``suppress_algebraic``), but IDAS's Newton test weighs them by 1/(rtol |z| + atol): the
#: patella placed at rest under a linear tendon starts with its accelerations 0 but for round-off (up to 3e-9
#: rad/s^2 in the preset, for its small inertia), which an atol of 1e-12 cannot hold, and the corrector fails at
#: t = 0 (measured: it fails with 1e-12 and runs with 1e-10, at rtol 1e-12 and atol 1e-14 for the states). The
#: two-body knee never starts at rest (its ligaments pull at the initial strain): its tolerances stay as given.
PATELLA_ALGEBRAIC_ATOL = 1e-10
_CACHE_SIZE = 16  # integrators kept per model (one per distinct output grid and option set)


class Dae:
    """The CasADi pieces of the index-1 DAE for one model, built once; integrators cached by grid."""

    def __init__(self, model: KneeModel):
        self.model = model
        sizes = model.sizes
        #: The lengths of the differential state x = (q, s, v, w) and of the algebraic one z = (a, b, N).
        self.n_x, self.n_z = 2 * (sizes.q + sizes.s), sizes.z
        self.x_blocks, self.z_blocks = differential(sizes), algebraic(sizes)
        x, z, t = ca.SX.sym("x", self.n_x), ca.SX.sym("z", self.n_z), ca.SX.sym("t")
        p = ca.SX.sym("p", len(model.parameter_keys))
        l = ca.SX.sym("l", len(model.ligaments))  # noqa: E741 - the paper's l_m
        omega = ca.SX.sym("omega")
        P = ca.vertcat(p, l, omega)
        q, s, v, w = (x[block] for block in self.x_blocks)
        a, b, N = (z[block] for block in self.z_blocks)

        C = model.constraints(q, s, p)
        C_dot, C_ddot = model.constraint_rates(q, s, v, w, a, b, p)
        rows = [model.mass(p) * a - model.generalized_force(q, v, s, N, t, p, l),
                C_ddot + 2 * omega * C_dot + omega**2 * C]
        if model.structure.compliant:  # the contact law's equation N - law = 0, as it is (index 1 already)
            rows.append(model.force_law(q, v, s, N, p))
        alg = ca.vertcat(*rows)
        y = model.outputs(q, s, N, v, t, p, l)
        names = model.output_names
        quad = ca.vertcat(*(y[names.index(c)] for c in QUADRATURES))
        a_out, b_out, n_out = model.accelerations(q, s, v, w, t, p, l, omega)
        self.dae = {"x": x, "z": z, "p": P, "t": t, "ode": ca.vertcat(v, w, a, b), "alg": alg, "quad": quad}

        C_dot_out, _ = model.constraint_rates(q, s, v, w, a_out, b_out, p)
        # The algebraic state consistent with a differential state: where a segment starts (the restart at
        # the end of the pulse), so that IDAS needs no initial-condition search (IDACalcIC).
        self.consistent = ca.Function("idas_consistent_z", [x, t, P], [ca.vertcat(a_out, b_out, n_out)])
        self.post = ca.Function("idas_post", [x, t, P], [a_out, n_out, C_dot_out], ["x", "t", "P"],
                                ["a", "N", "C_dot"])
        indicators = ca.Function("idas_events", [x, t, P], [model.event_indicators(q, s, n_out, t, p)])
        self.hermite, self.probe = event_probe(x, t, P, ca.vertcat(v, w, a_out, b_out), indicators)
        self._stacked_post = ca.Function("idas_post_stacked", [x, t, P], [ca.vertcat(a_out, n_out, C_dot_out)])
        self._post_maps: dict[int | None, codegen.MapWhenItPays] = {}
        self._compiled_dae: ca.Function | None | bool = False
        self._integrators: BoundedCache[Hashable, ca.Function] = BoundedCache(_CACHE_SIZE)

    def post_on_grid(self, X: np.ndarray, t: np.ndarray, P: np.ndarray, after: int | None):
        """``post`` at every column of ``X`` (n_x x n): a (q x n), N (N x n), C_dot (its rows x n); compiled once
        ``after`` columns have been evaluated (:class:`kneedae.codegen.MapWhenItPays`; None: never)."""
        post = self._post_maps.get(after)
        if post is None:
            post = self._post_maps[after] = codegen.MapWhenItPays(self.model.libraries, self._stacked_post,
                                                                  "idas_post", 1, after)
        n = len(t)
        rows = self._stacked_post.size1_out(0)  # a (q), N (N), dC/dt (s + N rigid, s compliant)
        out = post([np.ascontiguousarray(X.T), np.ascontiguousarray(t, dtype=float).reshape(n, 1)],
                   [np.ascontiguousarray(P, dtype=float)], np.empty((n, rows))).T
        n_a, n_N = self.post.size1_out(0), self.post.size1_out(1)
        return out[0:n_a], out[n_a:n_a + n_N], out[n_a + n_N:]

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
            built = self.model.libraries.build("idas_dae", [f, jac])
            self._compiled_dae = built["knee_dae"] if built else None
        return self.dae if self._compiled_dae is None else self._compiled_dae

    def restart(self, t0: float, tout: np.ndarray, opts: dict, compiled: bool, x: np.ndarray,
                z: np.ndarray) -> ca.Function:
        """IDAS for a restart at ``t0`` from ``x`` and its consistent ``z``, given their derivatives
        (``init_xdot``) and no IDACalcIC, whose line search failed at the end of the pulse for some valid
        cases. Built for this start (about 1 ms) and not kept: the derivatives are an option, not an input.
        (Measured: guessing zero derivatives instead failed at rtol 1e-11 and made the run at rtol 1e-8
        three times less accurate, for 1 ms less.)"""
        (_, _, v, w), (a, b, _) = self.x_blocks, self.z_blocks
        xdot = np.concatenate([x[v], x[w], z[a], z[b]])
        with messages.held("idas"):
            return ca.integrator("knee_idas_restart", "idas", self.oracle(compiled), float(t0), list(tout),
                                 {**opts, "calc_ic": False, "init_xdot": [float(v) for v in xdot]})

    def tolerances(self, opts: dict) -> dict:
        """IDAS's options ``opts`` with, for a model with a patella, the algebraic unknowns' absolute tolerance at
        least :data:`PATELLA_ALGEBRAIC_ATOL` (a per-component ``abstolv``); as given otherwise."""
        atol = float(opts["abstol"])
        if not self.model.structure.patella or atol >= PATELLA_ALGEBRAIC_ATOL:
            return opts
        out = {k: v for k, v in opts.items() if k != "abstol"}
        out["abstolv"] = [atol] * self.n_x + [PATELLA_ALGEBRAIC_ATOL] * self.n_z
        return out

    def integrator(self, t0: float, tout: np.ndarray, opts: dict, compiled: bool = False) -> ca.Function:
        """IDAS from ``t0`` with output at ``tout``; built on first use for this grid and options."""
        key = (float(t0), np.asarray(tout, float).tobytes(),
               tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in opts.items())), compiled)
        def make() -> ca.Function:
            with messages.held("idas"):
                return ca.integrator("knee_idas", "idas", self.oracle(compiled), float(t0), list(tout), opts)

        return self._integrators.get_or_build(key, make)


def event_probe(x: ca.SX, t: ca.SX, P: ca.SX, rate: ca.SX, indicators: ca.Function):
    """``(x_0, x_1, t_0, tau, h, P) -> g``: the event indicators at ``t_0 + tau`` on the cubic Hermite
    interpolant of the state ``x`` between two output times (slopes: the DAE's ``rate`` at each end)."""
    x0, x1 = ca.SX.sym("x0", x.size1()), ca.SX.sym("x1", x.size1())
    t0, tau, h = ca.SX.sym("t0"), ca.SX.sym("tau"), ca.SX.sym("h")
    slope = ca.Function("idas_rate", [x, t, P], [rate])
    xt = hermite(x0, slope(x0, t0, P), x1, slope(x1, t0 + h, P), tau, h)
    dense = ca.Function("idas_hermite", [x0, x1, t0, tau, h, P], [xt])
    return dense, ca.Function("idas_event_probe", [x0, x1, t0, tau, h, P], [indicators(xt, t0 + tau, P)])


@dataclass
class Segment:
    t0: float
    tout: np.ndarray  # integrator output times, > t0
    rows: np.ndarray  # grid row of each output time, -1 for the restart time when off the grid


def segments(grid: np.ndarray, breaks: list[float]) -> list[Segment]:
    """Split the output grid at each of ``breaks`` (increasing; each kept as a segment's end even when off the
    grid). IDAS lands on every break, however close to the one before: unlike the one-step methods (which merge a
    break into a node, :func:`~kneedae.solvers.grid.with_breaks`, or drop one too close to another,
    :func:`~kneedae.solvers.control.error_control_stops`), its restart from consistent values loses nothing on a
    short segment, so it resolves a table's spike 1e-8 s wide, the case the one-step methods send to it."""
    rows = np.arange(1, len(grid))
    tol = SAME_TIME * max(1.0, float(grid[-1]))
    segments, t0 = [], 0.0
    for t_break in breaks:
        part = (grid[1:] > t0 + tol) & (grid[1:] < t_break - tol)
        on_grid = np.abs(grid[1:] - t_break) <= tol
        segments.append(Segment(t0, np.append(grid[1:][part], t_break),
                                 np.append(rows[part], rows[on_grid][0] if on_grid.any() else -1)))
        t0 = t_break
    after = grid[1:] > t0 + tol
    segments.append(Segment(t0, grid[1:][after], rows[after]))
    return segments


@dataclass
class IdasOutcome:
    """One segment's outputs reached: states (n_x x n), algebraic (n_z x n), work (3 x n); how it ended."""

    xs: np.ndarray
    zs: np.ndarray
    ws: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)
    failed: bool = False
    flag: str = ""


def integrate(dae: Dae, integrator: ca.Function, x0: np.ndarray, z0: np.ndarray, P: np.ndarray) -> IdasOutcome:
    """One IDAS call through a FunctionBuffer: the outputs it reached, even when it fails."""
    n = integrator.size2_out(0)
    buffer, evaluate = integrator.buffer()
    args = [np.ascontiguousarray(v, dtype=float) for v in (x0, z0, P)]
    outs = [np.full((n, size), np.nan) for size in (dae.n_x, dae.n_z, len(QUADRATURES))]
    codegen.bind(buffer, args, outs)
    failed, flag = False, ""
    with messages.held("idas"):
        try:
            evaluate()
            failed = buffer.ret() != 0
        except RuntimeError as err:
            failed, flag = True, failure_flag(err)
    reached = int(np.count_nonzero(np.all(np.isfinite(outs[0]), axis=1)))
    xs, zs, ws = (o[:reached].T for o in outs)
    return IdasOutcome(xs, zs, ws, dict(buffer.stats()), failed, flag)


def failure_flag(err: RuntimeError) -> str:
    """IDAS's return flag (``IDA_TOO_MUCH_WORK``) from the error CasADi raises: ``stats()`` does not carry it
    (after a failure it holds the counters of the last output time reached)."""
    found = re.findall(r'(IDA\w+) returned "(\w+)"', str(err))
    return f"{found[-1][0]} returned {found[-1][1]}" if found else "IDAS failed"


def diagnose(out: IdasOutcome, t_last: float, t_next: float) -> Failure:
    """The failure record of a segment IDAS could not finish."""
    h = float(out.stats.get("hlast", float("nan")))
    step = f"its last step {h:.3g} s (the value)" if np.isfinite(h) else "before its first step"
    return Failure(t_last, "idas", h,
                   f"IDAS stopped between the output times {t_last:.6g} s and {t_next:.6g} s ({out.flag}), {step}")
