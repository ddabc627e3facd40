"""The weighted residuals of a fit and their Jacobian in the scaled free parameters.

For one experiment (a targets set with its own parameter set and horizon) and values ``w`` of the
scaled free parameters: the numbers of the case ``theta = (p, initial_strain, initial flexion, initial
contact, each ligament's reference strain, force and length)`` and their derivatives along each free
parameter; the initial pose (solved from its equations, so free profiles or angles move it; under
compliant contact pressed in until the contact holds it at rest), the reference lengths (given, or set
by the initial strain, a ligament's own strain or force) and the consistent initial accelerations, with
their Jacobian in ``theta``, as :mod:`~kneedae.fitting.problem` poses them for IPOPT; the solver's march
with the forward sensitivities of its states (:meth:`~kneedae.solvers.SteppingSolver.sensitivity_marcher`); and the
outputs at the sample times on the solver's own interpolant, with their derivatives. Every CasADi
Function here is built once per model (:meth:`~kneedae.model.KneeModel.artifact`) and takes the
numbers as inputs, so a new targets file, a new parameter file or a new start uses the same
(compiled) code; the march and the sampling run compiled through the model's
:class:`~kneedae.codegen.Libraries`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import codegen
from ..model import KneeModel
from ..parameters import Parameters
from ..solvers import SteppingSolver
from ..solvers.blocks import head, parts
from ..solvers.grid import step_nodes
from ..solvers.sensitivity import SensitivityMarcher, SensitivityRun
from .free import EXTRA_KEYS, FreeParameter
from .problem import POSE_TOLERANCE, TIBIA_POSE, initial_velocities, patella_guess, placed_patella, tibia_pose
from .targets import Targets


@dataclass
class Curves:
    """One experiment's outputs at its samples for given free values.

    Attributes
    ----------
    y : (m, c) array
        The target columns at the sample times.
    dy : (m, c, k) array
        Their derivatives in the scaled free parameters.
    """

    y: np.ndarray
    dy: np.ndarray


class ExperimentResiduals:
    """The outputs, residuals and Jacobian of one experiment.

    Parameters
    ----------
    solver : SteppingSolver
        The method whose march is fitted.
    model : KneeModel
        The model of ``params``' structure.
    params : Parameters
        The experiment's case: its fixed values (the free ones are set from ``w``).
    targets : Targets
        Its samples.
    grid : (n + 1,) array
        The step grid of its horizon.
    free : list of FreeParameter
        The free parameters, shared by every experiment.
    tolerances : (rtol, atol), optional
        ``grid`` is the frozen step sequence of an error-controlled run at these tolerances: the march steps
        as that run's accepted steps did (:mod:`~kneedae.solvers.sensitivity`) and measures its steps' errors.
    """

    def __init__(self, solver: SteppingSolver, model: KneeModel, params: Parameters, targets: Targets,
                 grid: np.ndarray, free: list[FreeParameter], tolerances: tuple[float, float] | None = None):
        self.solver, self.model, self.targets, self.free = solver, model, targets, free
        self.tolerances = tolerances
        self.tolerance = solver.settings.abstol
        n_p = len(model.parameter_keys)
        strains, forces, by_force = model.slack_inputs(params)
        self.theta0 = np.concatenate([model.parameter_vector(params), [params[k] for k in EXTRA_KEYS], strains,
                                      forces, model.reference_lengths(params)])
        self.index = [_theta_index(model, f.key) for f in free]
        layout = _layout(model, params, [f.key for f in free])
        self.case = model.artifact(("fit-case", layout), lambda: _case_function(model, layout))
        q_touch, s_touch = model.initial_pose(params)
        # The tibia's pose, the penetration and its scale, then the patella's placement (docs of _case_function).
        patella = patella_guess(model, params) if model.structure.patella else np.zeros(0)
        self.guess = np.concatenate([q_touch, s_touch, [0.0, 1.0], patella])
        if layout.pressed:  # the penetration's start, and the rest condition's scale into metres there
            pressing = TIBIA_POSE  # after the pose's unknowns
            self.guess[pressing] = model.initial_penetration(params, q_touch, s_touch, model.parameter_vector(params))
            self.guess[pressing + 1] = max(abs(float(self.case(self.theta0, self.guess)[4])), 1.0)
        self.nodes, _, self.restarts = step_nodes(model, params, grid)
        self.marcher = solver.sensitivity_marcher(model, len(free), frozen=tolerances is not None)
        consistent = tolerances is not None  # read as the error-controlled run reads its steps
        self.sampler = model.artifact(("fit-sampler", solver.build_key, len(free), consistent),
                                      lambda: Sampler(solver, model, len(free), consistent))
        steps = np.diff(self.nodes)
        row = np.clip(np.searchsorted(self.nodes, targets.t, side="right") - 1, 0, len(steps) - 1)
        self.rows, self.tau, self.h = row, targets.t - self.nodes[row], steps[row]
        self.columns = [model.output_names.index(c) for c in targets.columns]
        self.n_p = n_p
        self.head, self.multipliers = model.sizes.head, head(model.sizes)[2]

    def theta(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The case's numbers at ``w`` and their derivatives, (n_theta,) and (n_theta, k)."""
        theta, seeds = self.theta0.copy(), np.zeros((len(self.theta0), len(self.free)))
        for i, (f, j) in enumerate(zip(self.free, self.index)):
            theta[j], seeds[j, i] = f.value(w[i]), f.derivative(w[i])
        return theta, seeds

    def step_error(self, w: np.ndarray) -> float:
        """On a frozen step sequence, the largest step's error measure at ``w`` (at most 1: every step passes
        the error test of the controller that took them, :func:`~kneedae.solvers.adaptive.weighted_error`);
        NaN on a fixed grid or where the march cannot be run."""
        marched = self._march(w)
        return math.nan if marched is None else marched[0].step_error

    def _march(self, w: np.ndarray, jacobian: bool = True
               ) -> tuple[SensitivityRun, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """The march with sensitivities at ``w``, with ``p``, ``dp``, ``l`` and the case's derivatives (with
        ``jacobian=False``, with no directions carried)."""
        theta, seeds = self.theta(w)
        init, l, pose_residual, jac, _ = self.case(theta, self.guess)  # noqa: E741
        init, l, jac = np.array(init).ravel(), np.array(l).ravel(), np.array(jac)  # noqa: E741
        if not float(pose_residual) <= POSE_TOLERANCE:
            return None
        marcher = self.marcher if jacobian else self._value_functions()[0]
        if not jacobian:
            seeds = seeds[:, :0]
        d_case = jac @ seeds  # (head + n_l, k)
        p, dp, n = theta[:self.n_p], seeds[:self.n_p], self.head
        run = marcher(init, d_case[:n].T, self.nodes, self.restarts, p, dp.T, l, d_case[n:].T, self.tolerances)
        if not run.worst <= self.tolerance:
            return None
        return run, p, dp, l, d_case

    def curves(self, w: np.ndarray, jacobian: bool = True) -> Curves | None:
        """The target columns and their derivatives at ``w``; None where a Newton solve of the initial
        pose or of the march did not converge, or a value is not finite.

        With ``jacobian=False`` the values only (``dy`` has no columns): the same march and sampling
        with no directions carried (:meth:`Residuals.values`), so the same numbers at a fraction of the cost."""
        marched = self._march(w, jacobian)
        if marched is None:
            return None
        run, p, dp, l, d_case = marched  # noqa: E741
        sampler = self.sampler if jacobian else self._value_functions()[1]
        observed = [self._observed(x) for x in (run.leaving, run.arriving, run.d_leaving, run.d_arriving)]
        lo, hi = self.rows, self.rows + 1
        y, dy = sampler([observed[0][lo], observed[1][hi], observed[2][lo], observed[3][hi]],
                        self.tau, self.h, self.targets.t, p, dp.T, l, d_case[self.head:].T)
        y, dy = y[:, self.columns], dy[:, :, self.columns].transpose(0, 2, 1)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(dy))):
            return None
        return Curves(y, dy)

    def _value_functions(self) -> tuple[SensitivityMarcher, Sampler]:
        """The march and the sampling with no directions: built (or loaded compiled) on first use, once per
        model, so a fit that does not ask for values alone does not build them."""
        solver, model, frozen = self.solver, self.model, self.tolerances is not None
        marcher = solver.sensitivity_marcher(model, 0, frozen=frozen)
        sampler = model.artifact(("fit-sampler", solver.build_key, 0, frozen),
                                 lambda: Sampler(solver, model, 0, frozen))
        return marcher, sampler

    def _observed(self, states: np.ndarray) -> np.ndarray:
        """States with the multipliers as the solver reads them (a linear filter, so also for derivatives)."""
        out, N = states.copy(), self.multipliers
        if out.ndim == 2:
            out[:, N] = self.solver.observed_contact_force(states[:, N])
        else:
            for j in range(out.shape[1]):
                out[:, j, N] = self.solver.observed_contact_force(states[:, j, N])
        return out


class Sampler:
    """The model's outputs at sample times on the solver's interpolant, with derivatives along k directions.

    Mapped over the samples and compiled (sizes :data:`~kneedae.codegen.SIZES`), or on CasADi's virtual
    machine. ``consistent``: the states inside a step as an error-controlled run reads them
    (:meth:`~kneedae.solvers.SteppingSolver.consistent_state`: N and a of the index-1 system there).
    """

    def __init__(self, solver: SteppingSolver, model: KneeModel, k: int, consistent: bool = False):
        n_p, n_l, self.k = len(model.parameter_keys), len(model.ligaments), k
        self.n_out = model.outputs.size1_out(0)
        n_head = model.sizes.head
        e_lo, e_hi, de_lo, de_hi = (ca.SX.sym(n, n_head * m) for n, m in (("e_lo", 1), ("e_hi", 1), ("de_lo", k),
                                                                            ("de_hi", k)))
        tau, h, t = ca.SX.sym("tau"), ca.SX.sym("h"), ca.SX.sym("t")
        p, dp, l, dl = ca.SX.sym("p", n_p), ca.SX.sym("dp", n_p * k), ca.SX.sym("l", n_l), ca.SX.sym("dl", n_l * k)  # noqa: E741

        def split(e):
            return parts(e, model.sizes)

        if consistent:
            q, s, N, v, _ = solver.consistent_state(model)(*split(e_lo), *split(e_hi), tau, h, t - tau, p, l)
        else:
            q, s, N, v = solver.interpolant(model)(*split(e_lo), *split(e_hi), tau, h)
        y = model.outputs(q, s, N, v, t, p, l)
        if k:
            seeds = ca.vertcat(*(ca.reshape(x, -1, k) for x in (de_lo, de_hi, dp, dl)))
            dy = ca.jtimes(y, ca.vertcat(e_lo, e_hi, p, l), seeds)
        else:  # the values only (the likelihood of posterior sampling)
            dy = ca.SX(self.n_out, 0)
        self.function = ca.Function("fit_sample", [e_lo, e_hi, de_lo, de_hi, tau, h, t, p, dp, l, dl],
                                    [ca.vertcat(y, ca.vec(dy))])
        label = f"fit_sample{'_consistent' if consistent else ''}_{k}"
        built = model.libraries.build(label, codegen.mapped_functions(self.function, label, 4)) \
            if solver.settings.compiled else None
        self._compiled = codegen.chunked_map(built, label) if built is not None else None

    def __call__(self, ends: list[np.ndarray], tau: np.ndarray, h: np.ndarray, t: np.ndarray, p: np.ndarray,
                 dp: np.ndarray, l: np.ndarray, dl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: E741
        """``(y (m, n_out), dy (m, k, n_out))`` from the states at both ends of each sample's step
        (``ends``: (m, head), (m, head), (m, k, head), (m, k, head)), its offset ``tau`` and step ``h``, its time,
        and the parameters with their derivatives ((k, n_p), (k, n_l))."""
        m = len(t)
        mapped = [np.ascontiguousarray(e.reshape(m, -1)) for e in ends] + \
            [np.ascontiguousarray(x, dtype=float).reshape(m, 1) for x in (tau, h, t)]
        shared = [np.ascontiguousarray(x, dtype=float).ravel() for x in (p, dp, l, dl)]
        if self._compiled is not None:
            out = self._compiled(mapped, shared, np.empty((m, self.n_out * (1 + self.k))))
        else:
            out = np.array(codegen.by_columns(self.function, m, *(a.T for a in mapped), *shared)).T
        return out[:, :self.n_out], out[:, self.n_out:].reshape(m, self.k, self.n_out)


def _theta_index(model: KneeModel, key: str) -> int:
    """Where a free key sits in the case's numbers ``theta``."""
    n_p, n = len(model.parameter_keys), len(model.ligaments)
    if key in model.parameter_keys:
        return model.parameter_keys.index(key)
    if key in EXTRA_KEYS:
        return n_p + EXTRA_KEYS.index(key)
    _, name, what = key.split(".")
    return n_p + len(EXTRA_KEYS) + THETA_SLACK.index(what) * n + model.ligaments.index(name)


#: The order of the ligaments' numbers in ``theta``, after ``p`` and :data:`EXTRA_KEYS`: n of each.
THETA_SLACK = ("reference_strain", "reference_force", "reference_length")


@dataclass(frozen=True)
class CaseLayout:
    """What sets each ligament's reference length in a case (``kind``: 0 the initial strain, 1 its own strain
    or force, 2 its length), whether its own strain is used, whether its force sets it, and whether the
    initial pose is pressed in (compliant contact that holds the bones together at rest), and the knee's motion at
    t = 0 (``initial.flexion_rate``, ``initial.slip_velocity``; zeros: at rest)."""

    kind: tuple[int, ...]
    own_strain: tuple[bool, ...]
    by_force: tuple[float, ...]
    pressed: bool
    moving: tuple[float, float] = (0.0, 0.0)


def _layout(model: KneeModel, params: Parameters, free: list[str]) -> CaseLayout:
    table = params["ligaments"]

    def has(name: str, what: str) -> bool:
        return what in table[name] or f"ligaments.{name}.{what}" in free

    kind = tuple(2 if has(m, "reference_length") else 1 if has(m, "reference_strain") or has(m, "reference_force")
                 else 0 for m in model.ligaments)
    pressed = False
    if model.structure.tibiofemoral_compliant:
        q, s = model.initial_pose(params)
        pressed = model.initial_penetration(params, q, s, model.parameter_vector(params)) != 0
    return CaseLayout(kind, tuple(has(m, "reference_strain") for m in model.ligaments),
                      tuple(float(x) for x in model.slack_inputs(params)[2]), pressed,
                      params.initial_motion)


def _case_function(model: KneeModel, layout: CaseLayout) -> ca.Function:
    """``(theta, guess) -> (init (head), l, pose residual, d (init, l) / d theta, rest slope)``: the consistent
    initial values ``(q0, s0, N0, v0, a0)`` and reference lengths of a case, the largest residual of its initial
    pose (the tibia's solved by Newton from ``guess[:5]``; pressed in from the penetration ``guess[5]`` under
    compliant contact, the rest condition's residual over ``guess[6]``, the contact's stiffness, in metres; a
    patella placed at rest from ``guess[7:]``, :func:`~kneedae.fitting.problem.placed_patella`), their Jacobian, and
    d(rest gap)/d(penetration) at ``guess[5]`` (the scale, for the caller to take once)."""
    n_p, n = len(model.parameter_keys), len(model.ligaments)
    n_pose = TIBIA_POSE  # the tibia's pose unknowns: q, then s
    n_patella = model.sizes.q - 3 + model.sizes.s - 2 + model.sizes.N - 1  # the patella's placement unknowns
    theta, guess = ca.MX.sym("theta", n_p + len(EXTRA_KEYS) + 3 * n), ca.MX.sym("guess", n_pose + 2 + n_patella)
    p, flexion, contact = theta[:n_p], theta[n_p + 1], theta[n_p + 2]
    pose_sym, pose_p = ca.MX.sym("pose", n_pose), ca.MX.sym("pose_p", n_p + 2)
    pose_eq = ca.Function("pose_eq", [pose_sym, pose_p], [model.initial_pose_residual(
        *tibia_pose(model, pose_sym), pose_p[:-2], pose_p[-2], pose_p[-1])])
    pose_solver = ca.rootfinder("initial_pose", "newton", pose_eq,
                                {"abstol": 1e-15, "abstolStep": 1e-16, "max_iter": 50, "error_on_fail": False})
    pose_p_value = ca.vertcat(p, flexion, contact)
    pose = pose_solver(guess[0:n_pose], pose_p_value)
    residual = ca.mmax(ca.fabs(pose_eq(pose, pose_p_value)))
    q0, s0 = pose[0:3], pose[3:n_pose]
    if model.structure.patella:
        q0, s0, placement_residual = placed_patella(model, q0, s0, p, guess[n_pose + 2:], _rule(model, layout, theta))
        residual = ca.fmax(residual, placement_residual)
    lengths = _lengths(model, layout, theta)
    slope = ca.MX(0)
    if layout.pressed:
        q0, residual, slope = _pressed(model, lengths, theta, q0, s0, guess, residual)
    l = lengths(q0, theta)  # noqa: E741
    v0, w0 = initial_velocities(model, q0, s0, p, layout.moving)
    a0, _, n0 = model.accelerations(q0, s0, v0, w0, 0, p, l, 0)
    init = ca.vertcat(q0, s0, n0, v0, a0)
    jac = ca.densify(ca.jacobian(ca.vertcat(init, l), theta))
    return ca.Function("fit_case", [theta, guess], [init, l, residual, jac, slope])


def _rule(model: KneeModel, layout: CaseLayout, theta: ca.MX) -> ca.MX:
    """The ligaments' reference rule (:meth:`~kneedae.model.KneeModel.rule_inputs`) from ``theta`` by each one's
    kind, as :func:`_lengths` reads it: what the patella's placement reads."""
    n_p, n, extra = len(model.parameter_keys), len(model.ligaments), len(EXTRA_KEYS)
    eps0 = theta[n_p]
    strains = ca.vertcat(*(theta[n_p + extra + i] if layout.own_strain[i] else eps0 for i in range(n)))
    return ca.vertcat(strains, theta[n_p + extra + n:n_p + extra + 2 * n], ca.DM(layout.by_force),
                      theta[n_p + extra + 2 * n:], ca.DM([1.0 if kind == 2 else 0.0 for kind in layout.kind]))


def _lengths(model: KneeModel, layout: CaseLayout, theta: ca.MX) -> ca.Function:
    """``(q, theta) -> l``: each ligament's reference length at the pose ``q`` by its kind (see :class:`CaseLayout`)."""
    n_p, n, extra = len(model.parameter_keys), len(model.ligaments), len(EXTRA_KEYS)
    q, th = ca.MX.sym("q", model.sizes.q), ca.MX.sym("theta", theta.shape[0])
    p, eps0 = th[:n_p], th[n_p]
    strains = ca.vertcat(*(th[n_p + extra + i] if layout.own_strain[i] else eps0 for i in range(n)))
    strained = model.strained_reference_lengths(q, p, eps0)
    slack = model.slack_lengths(q, p, strains, th[n_p + extra + n:n_p + extra + 2 * n], ca.DM(layout.by_force))
    given = th[n_p + extra + 2 * n:]
    out = [given[i] if kind == 2 else slack[i] if kind == 1 else strained[i] for i, kind in enumerate(layout.kind)]
    return ca.Function("fit_reference_lengths", [q, th], [ca.vertcat(*out)])


def _pressed(model: KneeModel, lengths: ca.Function, theta: ca.MX, q0: ca.MX, s0: ca.MX, guess: ca.MX,
             residual: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
    """The touching pose pressed in until compliant contact holds it at rest (docs/model.md#compliant-initial-state),
    the largest residual with the rest condition's (a force, over the contact's stiffness ``guess[6]``: metres), and
    d(gap)/d(delta) at the penetration's start ``guess[5]``."""
    n_p = len(model.parameter_keys)
    n_q, n_pose = model.sizes.q, model.sizes.q + model.sizes.s
    delta, rest = ca.MX.sym("delta"), ca.MX.sym("rest", n_pose + theta.shape[0])
    q_r, s_r, th = rest[0:n_q], rest[n_q:n_pose], rest[n_pose:]
    pressed = model.pressed_pose(q_r, s_r, delta, th[:n_p])
    g = model.rest_gap_acceleration(pressed, s_r, th[:n_p], lengths(pressed, th))
    gap = ca.Function("rest_gap", [delta, rest], [g])
    solver = ca.rootfinder("initial_penetration", "newton", gap,
                           {"abstol": 1e-12, "abstolStep": 1e-18, "max_iter": 50, "error_on_fail": False})
    args = ca.vertcat(q0, s0, theta)
    delta0 = solver(guess[TIBIA_POSE], args)  # after the tibia's pose unknowns (a patella takes no compliant contact)
    slope = ca.Function("rest_gap_slope", [delta, rest], [ca.jacobian(g, delta)])(guess[TIBIA_POSE], args)
    residual = ca.fmax(residual, ca.fabs(gap(delta0, args)) / guess[TIBIA_POSE + 1])
    return model.pressed_pose(q0, s0, delta0, theta[:n_p]), residual, slope


class Residuals:
    """The weighted residuals of every experiment as one vector, and their Jacobian.

    The residuals of an experiment are ``(y - target) / sigma`` over the samples its columns have,
    column by column; the experiments follow one another.
    """

    def __init__(self, experiments: list[ExperimentResiduals]):
        self.experiments = experiments
        self._present = [e.targets.present.ravel(order="F") for e in experiments]

    def curves(self, w: np.ndarray) -> list[Curves] | None:
        """Each experiment's :class:`Curves` at ``w``; None where one of them cannot be evaluated."""
        out = []
        for e in self.experiments:
            c = e.curves(w)
            if c is None:
                return None
            out.append(c)
        return out

    def weighted(self, curves: list[Curves], sigmas: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """``(r, J)`` from the curves and each experiment's noise levels ((m, c) arrays)."""
        rs, js = [], []
        for e, c, sigma, present in zip(self.experiments, curves, sigmas, self._present):
            m, n_c, k = c.dy.shape
            rs.append(((c.y - e.targets.values) / sigma).ravel(order="F")[present])
            js.append((c.dy / sigma[:, :, None]).transpose(1, 0, 2).reshape(n_c * m, k)[present])
        return np.concatenate(rs), np.concatenate(js)

    def __call__(self, w: np.ndarray, sigmas: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
        """``(r, J)`` at ``w``; None where an experiment cannot be evaluated."""
        curves = self.curves(w)
        return None if curves is None else self.weighted(curves, sigmas)

    def values(self, w: np.ndarray, sigmas: list[np.ndarray]) -> np.ndarray | None:
        """``r`` at ``w`` without its Jacobian (the values of :meth:`__call__`'s, at a fraction of the cost: no
        forward sensitivities); None where an experiment cannot be evaluated."""
        curves = []
        for e in self.experiments:
            c = e.curves(w, jacobian=False)
            if c is None:
                return None
            curves.append(c)
        return self.weighted(curves, sigmas)[0]
