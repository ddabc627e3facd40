"""The nonlinear program of a fit: the free parameters as the only variables (single shooting).

For given values of the scaled free parameters ``u`` the initial pose solves the model's pose
equations (a rootfinder, so free profiles or angles move it), the consistent accelerations and N
follow from the index-1 system, the solver's differentiable march
(:meth:`~kneedae.solvers.Solver.differentiable_samples`) gives the states at the sample times as
the method itself sees them between its steps, and the objective is the weighted least-squares
misfit ``1/2 sum ((y - target) / sigma)^2 / norm``. IPOPT solves it with a Gauss-Newton Hessian
(J^T J, J differentiated exactly through every Newton solve of the march). A trial point whose
march did not converge gives a NaN objective, which IPOPT treats as an evaluation error and
backs away from.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from .. import interrupts, messages
from ..model import KneeModel
from ..parameters import Parameters
from ..solvers import SteppingSolver
from ..solvers.grid import step_nodes
from .free import EXTRA_KEYS, FreeParameter
from .targets import Targets

#: The initial pose's equations (m, rad) must hold to this at every point the march starts from.
POSE_TOLERANCE = 1e-12
#: The unknowns of the tibia's initial pose: its pose (x0, y0, alpha) and the tibiofemoral abscissae (xc, xc');
#: a patella's are solved after them (:func:`placed_patella`).
TIBIA_POSE = 5
#: IPOPT's settings. Converged when the optimality error is small, or (acceptable) when it is
#: moderate and the objective stops changing: near the optimum of a noisy fit the objective is flat
#: to round-off long before its gradient meets a tight tolerance. Convergence is checked again on
#: the parameters afterwards (the size of one more Gauss-Newton step).
IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-8,
    "ipopt.acceptable_tol": 1e-3,
    "ipopt.acceptable_obj_change_tol": 1e-13,
    "ipopt.acceptable_iter": 2,
    "ipopt.constr_viol_tol": 1e-12,
}


class FitProblem:
    """The NLP for one solver, model, free set, grid and sample layout.

    Attributes
    ----------
    curves(u, sigma) -> (y (m x c), weighted residual)
    sensitivity(u, sigma) -> d residual / d u
    worst(u) -> the largest scaled step residual of the march (converged: within the solver's tolerance)
    """

    def __init__(self, solver: SteppingSolver, model: KneeModel, params: Parameters, free: list[FreeParameter],
                 grid: np.ndarray, targets: Targets, max_iter: int, ipopt_options: Mapping[str, Any]):
        self.tolerance = solver.settings.abstol
        columns = [model.output_names.index(c) for c in targets.columns]
        u = ca.MX.sym("u", len(free))
        sigma = ca.MX.sym("sigma", targets.values.shape[0], len(columns))
        norm = ca.MX.sym("norm")  # objective scale, see solve()
        p, l, q0, s0, pose_residual = _case(model, params, free, u)  # noqa: E741
        moving = params.initial_motion
        at_rest, w0 = initial_velocities(model, q0, s0, p, moving)  # the velocities at t = 0 (zeros at rest)
        a0, _, n0 = model.accelerations(q0, s0, at_rest, w0, 0, p, l, 0)
        nodes, _, restarts = step_nodes(model, params, grid)  # as the solver's own march
        samples = solver.differentiable_samples(model, nodes, targets.t, restarts)
        q_i, s_i, n_i, v_i, march_worst = samples(q0, s0, n0, at_rest, a0, p, l)
        # Both Newton solves are checked by their residual: the march's steps, and the initial pose.
        worst = ca.fmax(march_worst, pose_residual * self.tolerance / POSE_TOLERANCE)
        m = len(targets.t)
        y = model.outputs.map(m)(q_i, s_i, n_i, v_i, ca.DM(targets.t).T, p, l)[columns, :].T  # m x c
        # The samples each column has (column by column): a column may have its own times.
        present = np.flatnonzero(targets.present.ravel(order="F")).tolist()
        residual = ca.vec((y - ca.DM(np.nan_to_num(targets.values))) / sigma)[present]
        objective = ca.if_else(worst <= self.tolerance, 0.5 * ca.sumsqr(residual) / norm, np.nan, True)

        nlp_p = ca.vertcat(ca.vec(sigma), norm)
        jac_r = ca.jacobian(residual, u)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        gauss_newton = ca.Function("nlp_hess_l", [u, nlp_p, lam_f, lam_g],
                                   [ca.triu(lam_f / norm * (jac_r.T @ jac_r))],
                                   ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        self._nlp: dict[str, Any] = {"x": u, "p": nlp_p, "f": objective}
        self._options: dict[str, Any] = {"hess_lag": gauss_newton, "print_time": False, "show_eval_warnings": False,
                                         **IPOPT_OPTIONS, "ipopt.max_iter": int(max_iter)}
        # The caller's own options, applied last (over max_iter and the time limit).
        self._extra: dict[str, Any] = {f"ipopt.{k}": v for k, v in ipopt_options.items()}
        self.curves = ca.Function("fit_curves", [u, sigma], [ca.densify(y), residual])
        self.sensitivity = ca.Function("fit_sensitivity", [u, sigma], [ca.densify(jac_r)])
        self.worst = ca.Function("fit_worst", [u], [worst])

    def solve(self, w0: np.ndarray, sigma: np.ndarray, max_time: float = math.inf, lower: np.ndarray | None = None,
              upper: np.ndarray | None = None) -> tuple[np.ndarray, str, int, bool]:
        """IPOPT from ``w0`` with noise levels ``sigma`` (NaN where a column has no sample), within
        ``lower <= w <= upper`` (default unbounded; equal bounds hold a variable), for at most ``max_time``
        seconds: (w, status, iterations, converged)."""
        sigma = np.where(np.isfinite(sigma), sigma, 1.0)
        # Objective scaled by the largest Gauss-Newton curvature at the start: IPOPT's gradient
        # tolerance then bounds the distance to the optimum in the scaled parameters.
        s0 = np.array(self.sensitivity(w0, sigma))
        norm = float(np.max(np.sum(s0**2, axis=0), initial=0.0)) or 1.0
        # IPOPT reads its options when the solver is made: one solver per solve, with the time left (0.1 s).
        limit = {"ipopt.max_wall_time": max(float(max_time), 1e-3)} if math.isfinite(max_time) else {}
        solver = ca.nlpsol("kneedae_fit", "ipopt", self._nlp, {**self._options, **limit, **self._extra})
        bounds = {"lbx": lower if lower is not None else -np.inf, "ubx": upper if upper is not None else np.inf}
        with messages.held("ipopt"), interrupts.compiled_call():
            sol = solver(x0=w0, p=np.concatenate([sigma.ravel(order="F"), [norm]]), **bounds)
        interrupts.raise_pending()  # a signal inside IPOPT (CasADi's interrupt check) ended its solve
        stats = solver.stats()
        status = stats.get("return_status", "unknown")
        w = np.array(sol["x"]).ravel()
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and float(self.worst(w)) <= self.tolerance
        return w, status, int(stats.get("iter_count", 0)), ok


def _case(model: KneeModel, params: Parameters, free: list[FreeParameter], u: ca.MX):
    """The parameter vector, reference lengths and initial pose as functions of the scaled ``u``."""
    p_entries = [ca.MX(v) for v in model.parameter_vector(params)]
    extra = {k: ca.MX(params[k]) for k in EXTRA_KEYS}
    slack_free: dict[tuple[str, str], ca.MX] = {}  # (ligament, key) -> its free value
    for i, f in enumerate(free):
        value = f.symbolic(u[i])
        if f.key in model.parameter_keys:
            p_entries[model.parameter_keys.index(f.key)] = value
        elif f.key in extra:
            extra[f.key] = value
        else:
            _, name, what = f.key.split(".")
            slack_free[(name, what)] = value
    p = ca.vertcat(*p_entries)
    # The initial pose solves its equations for the current parameters, from the start pose: free
    # profile coefficients or initial angles move it.
    pose_sym, pose_p = ca.MX.sym("pose", TIBIA_POSE), ca.MX.sym("pose_p", p.shape[0] + 2)
    pose_eq = ca.Function("pose_eq", [pose_sym, pose_p], [model.initial_pose_residual(
        *tibia_pose(model, pose_sym), pose_p[:-2], pose_p[-2], pose_p[-1])])
    pose_solver = ca.rootfinder("initial_pose", "newton", pose_eq,
                                {"abstol": 1e-15, "abstolStep": 1e-16, "max_iter": 50, "error_on_fail": False})
    q_start, s_start = model.initial_pose(params)
    pose_p_value = ca.vertcat(p, extra["initial.flexion_deg"], extra["initial.tibia_contact"])
    pose = pose_solver(np.concatenate([q_start, s_start]), pose_p_value)
    pose_residual = ca.mmax(ca.fabs(pose_eq(pose, pose_p_value)))
    q0, s0 = pose[0:3], pose[3:TIBIA_POSE]
    lengths, aux = _slack(model, params, extra["ligaments.initial_strain"], slack_free)
    if model.structure.patella:
        rule = _rule(model, params, aux, slack_free)
        q0, s0, placement_residual = placed_patella(model, q0, s0, p, patella_guess(model, params), rule)
        pose_residual = ca.fmax(pose_residual, placement_residual)
    if model.structure.tibiofemoral_compliant:
        q0, pose_residual = _pressed(model, params, q0, s0, p, lengths, aux, pose_residual)
    return p, lengths(q0, p, aux), q0, s0, pose_residual


def tibia_pose(model: KneeModel, pose: ca.MX) -> tuple[ca.MX, ca.MX]:
    """The model's ``q`` and ``s`` from the tibia's pose unknowns ``pose`` (:data:`TIBIA_POSE`), a patella's entries
    zero (:meth:`~kneedae.model.KneeModel.initial_pose_residual` reads the tibia's only)."""
    q, s = pose[0:3], pose[3:TIBIA_POSE]
    if model.structure.patella:
        q, s = ca.vertcat(q, ca.MX.zeros(model.sizes.q - 3)), ca.vertcat(s, ca.MX.zeros(model.sizes.s - 2))
    return q, s


def placed_patella(model: KneeModel, q0: ca.MX, s0: ca.MX, p: ca.MX, guess: Any, rule: Any
                   ) -> tuple[ca.MX, ca.MX, ca.MX]:
    """The tibia's initial pose ``q0`` (3) and abscissae ``s0`` (2) with the patella placed at rest as
    :meth:`~kneedae.model.KneeModel.place_patella` places it (its Newton solve, from ``guess``: the patella's pose,
    abscissae and forces, :func:`patella_guess`; the ligaments' reference ``rule``, :func:`_rule`, for a ligament
    on the patella), and the largest residual of the placement's rows over the
    scale of each (m, and N over the forces' scale: a relative force), so that it moves with the parameters; the
    residual is infinite where a force is not positive (the contact pulling, the tendon pushing), a placement the
    model refuses."""
    solve, rows = model.patella_placement()
    par = ca.vertcat(q0, s0, p, rule)
    w = solve(guess, par)
    r = rows(w, par)
    forces = ca.fmax(ca.mmax(ca.fabs(w[5:])), 1.0)  # the rows end with the patella's balance (N, N, N m)
    residual = ca.fmax(ca.mmax(ca.fabs(r[:-3])), ca.mmax(ca.fabs(r[-3:])) / forces)
    residual = ca.if_else(ca.mmin(w[5:]) > 0, residual, ca.inf)
    return ca.vertcat(q0, w[0:3]), ca.vertcat(s0, w[3:5]), residual


def patella_guess(model: KneeModel, params: Parameters) -> np.ndarray:
    """The unknowns of the patella's placement at the values of ``params``: its pose, abscissae and forces."""
    state = model.initial_state(params)
    solve, _ = model.patella_placement()
    guess = np.concatenate([state.q[3:6], state.s[2:4], np.ones(model.sizes.N - 1)])
    par = np.concatenate([state.q[:3], state.s[:2], state.p, model.rule_inputs(params)])
    return np.array(solve(guess, par)).ravel()


def _rule(model: KneeModel, params: Parameters, aux: ca.MX, slack_free: dict[tuple[str, str], ca.MX]) -> ca.MX:
    """The ligaments' reference rule (:meth:`~kneedae.model.KneeModel.rule_inputs`) with the free reference lengths,
    strains and forces of :func:`_slack`'s ``aux`` in place: what the patella's placement reads."""
    n, table = len(model.ligaments), params["ligaments"]
    _, _, by_force = model.slack_inputs(params)
    by_length = [1.0 if (name, "reference_length") in slack_free or "reference_length" in table[name] else 0.0
                 for name in model.ligaments]
    return ca.vertcat(aux[1:1 + 2 * n], ca.DM(by_force), aux[1 + 2 * n:1 + 3 * n], ca.DM(by_length))


def _slack(model: KneeModel, params: Parameters, eps0: ca.MX,
           slack_free: dict[tuple[str, str], ca.MX]) -> tuple[ca.Function, ca.MX]:
    """The ligaments' reference lengths at a pose as :meth:`KneeModel.reference_lengths` gives them, with the
    free reference lengths, strains and forces in place: ``(q, p, aux) -> l``, and the ``aux`` it takes
    (the initial strain, each ligament's strain, force and length, any of them free)."""
    table, n = params["ligaments"], len(model.ligaments)
    strains, forces, by_force = model.slack_inputs(params)
    aux = [eps0]
    for i, name in enumerate(model.ligaments):
        own = strains[i] if "reference_strain" in table[name] else eps0
        aux.append(slack_free.get((name, "reference_strain"), ca.MX(own) if not isinstance(own, ca.MX) else own))
    aux += [slack_free.get((name, "reference_force"), ca.MX(forces[i])) for i, name in enumerate(model.ligaments)]
    aux += [slack_free.get((name, "reference_length"), ca.MX(table[name].get("reference_length", 0.0)))
            for name in model.ligaments]
    q, p, a = ca.MX.sym("q", model.sizes.q), ca.MX.sym("p", len(model.parameter_keys)), ca.MX.sym("aux", 1 + 3 * n)
    strained = model.strained_reference_lengths(q, p, a[0])
    slack = model.slack_lengths(q, p, a[1:1 + n], a[1 + n:1 + 2 * n], ca.DM(by_force))
    out = []
    for i, name in enumerate(model.ligaments):
        if (name, "reference_length") in slack_free or "reference_length" in table[name]:
            out.append(a[1 + 2 * n + i])
        elif "reference_strain" in table[name] or "reference_force" in table[name] or \
                (name, "reference_strain") in slack_free or (name, "reference_force") in slack_free:
            out.append(slack[i])
        else:
            out.append(strained[i])
    return ca.Function("fit_reference_lengths", [q, p, a], [ca.vertcat(*out)]), ca.vertcat(*aux)


def _pressed(model: KneeModel, params: Parameters, q0: ca.MX, s0: ca.MX, p: ca.MX, lengths: ca.Function,
             aux: ca.MX, pose_residual: ca.MX):
    """Under compliant contact, the touching pose ``q0`` pressed in until the contact holds it at rest
    (docs/model.md#compliant-initial-state), its penetration solved by Newton from the start's; and the
    largest pose residual, with the rest condition's (a force, scaled into metres by the contact's stiffness
    at the start)."""
    q_touch, s_touch = model.initial_pose(params)
    p_start = model.parameter_vector(params)
    delta_start = model.initial_penetration(params, q_touch, s_touch, p_start)
    if delta_start == 0:  # nothing presses the bones together at rest at the start: they just touch
        return q0, pose_residual
    n_q, n_pose, n_p = model.sizes.q, model.sizes.q + model.sizes.s, p.shape[0]
    delta, rest = ca.MX.sym("delta"), ca.MX.sym("rest", n_pose + n_p + aux.shape[0])
    q_r, s_r, p_r, aux_r = rest[0:n_q], rest[n_q:n_pose], rest[n_pose:n_pose + n_p], rest[n_pose + n_p:]
    pressed = model.pressed_pose(q_r, s_r, delta, p_r)
    g = model.rest_gap_acceleration(pressed, s_r, p_r, lengths(pressed, p_r, aux_r))
    gap = ca.Function("rest_gap", [delta, rest], [g])
    solver = ca.rootfinder("initial_penetration", "newton", gap,
                           {"abstol": 1e-12, "abstolStep": 1e-18, "max_iter": 50, "error_on_fail": False})
    args = ca.vertcat(q0, s0, p, aux)
    delta0 = solver(delta_start, args)
    # The rest condition's residual is a force (N): over the contact's stiffness d(gap)/d(delta) at the start
    # it is a distance, comparable with the pose's.
    slope = ca.Function("rest_gap_slope", [delta, rest], [ca.jacobian(g, delta)])
    strains, forces, _ = model.slack_inputs(params)
    start = np.concatenate([q_touch, s_touch, p_start, [params["ligaments.initial_strain"]], strains, forces,
                            model.reference_lengths(params)])  # aux at the start values
    stiffness = abs(float(slope(delta_start, start)))
    residual = ca.fmax(pose_residual, ca.fabs(gap(delta0, args)) / max(stiffness, 1.0))
    return model.pressed_pose(q0, s0, delta0, p), residual


def initial_velocities(model: KneeModel, q0: Any, s0: Any, p: Any, moving: tuple[float, float]) -> tuple[Any, Any]:
    """The velocities ``(v0, w0)`` at t = 0 as expressions of the pose and ``p``: zeros at rest, else the model's
    :attr:`~kneedae.model.KneeModel.initial_velocities` for the flexion rate and slip velocity ``moving``."""
    if moving == (0.0, 0.0):
        return ca.MX.zeros(model.sizes.q), ca.MX.zeros(model.sizes.s)
    v0, w0 = model.initial_velocities(q0, s0, p, moving[0], moving[1])
    return v0, w0
