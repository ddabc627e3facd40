"""Designed loads (docs/model.md#designed-loads): the load that best determines parameters, or the worst
(or best) load for an output, within bounds.

The load is piecewise linear on ``knots`` equally spaced times over ``[0, duration]`` (a tabulated load,
:mod:`kneedae.loads`), each knot a force vector with ``|F| <= peak``; the design variables are the knots'
forces over ``peak``. Two problems, each solved by IPOPT from several starts (the preset's load scaled into
the bounds, then random loads of the bounds):

- **identification**: maximise a criterion of the Fisher information ``F = J^T J`` of the named parameters,
  ``J`` the target columns' derivatives in the parameters (scaled as the fit scales them: log for a
  positive key) over their noise, sampled every :data:`SAMPLE_STEP`; D (log det F), A (-log trace F^-1)
  or E (log of F's least eigenvalue). ``J`` comes from the compiled forward-sensitivity march of the fit
  (:class:`~kneedae.fitting.residuals.ExperimentResiduals`);
- **an output's peak**: maximise (or minimise) the largest value of a column over the run.

The gradients in the 2 ``knots`` design variables come from the same march with the load's sensitivities
(the peak's: exactly; the information's: its mixed second derivatives, the difference of the load's
sensitivities across a small step in each key). A load under which the contact lifts off or a contact
point leaves its profile's domain is outside the model: it is refused (an infinite objective, which IPOPT
steps back from) and never returned.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from . import interrupts
from .api import DEFAULT_METHOD, get_model, make_solver, simulate
from .errors import DesignError, OptionError
from .fitting.free import FreeParameter, free_parameters
from .fitting.residuals import ExperimentResiduals
from .fitting.targets import Targets
from .loads import write_table
from .parameters import Parameters
from .schema import MAX_STARTS
from .solvers import SteppingSolver
from .solvers.base import time_grid

#: The files a design writes.
DESIGN_FILES = ("load.csv", "design.png", "design.json")
#: Criteria of the Fisher information.
CRITERIA = ("D", "A", "E")
#: The targets' sample step (s): every 10th step of the paper's run.
SAMPLE_STEP = 1e-3
#: The default noise standard deviation of a target column (in its unit: N for a force).
DEFAULT_STD = 1.0
#: The step in a key (scaled: log for a positive one) of the information's mixed second derivatives.
THETA_STEP = 1e-5
#: The random loads the designed peak is compared with.
RANDOM_LOADS = 1000
#: IPOPT's iterations per start.
MAX_ITER = 15
#: Two starts reached the same design when their criteria agree to this (a log: 5 % of the determinant, about
#: 2.5 % of a standard error), or their peaks to this, relative.
SAME_INFORMATION = 0.05
SAME_PEAK = 1e-3
#: Columns that must stay inside the model: the contact force positive, the contact points in their domains.
GUARDS = ("contact_force", "xc", "xc_tibia")


@dataclass
class DesignSpec:
    """What to design: the bounds and the goal.

    ``identify``: keys to determine (else ``objective``: a column whose peak is maximised, or minimised
    where ``sense`` is -1).
    """

    knots: int
    duration: float
    peak: float
    identify: list[str] = field(default_factory=list)
    criterion: str = "D"
    columns: list[str] = field(default_factory=list)
    std: dict[str, float] = field(default_factory=dict)
    objective: str | None = None
    sense: int = 1
    starts: int = 3
    seed: int = 0


def check_spec(params: Parameters, model: Any, spec: DesignSpec) -> None:
    """Every option of a design checked before any work: :class:`OptionError` in one line (a key that cannot be
    identified: :class:`ParameterError` naming ``free``, as the fit's)."""
    t_end, dt = params["simulation.t_end"], params["simulation.dt"]
    if spec.knots < 2:
        raise OptionError(f"--knots {spec.knots}: at least 2")
    if not (math.isfinite(spec.peak) and spec.peak > 0):
        raise OptionError(f"--peak {spec.peak:g}: a positive force (N)")
    if not (math.isfinite(spec.duration) and 0 < spec.duration <= t_end):
        raise OptionError(f"--duration {spec.duration:g}: the knots must span (0, simulation.t_end = {t_end:g}] s")
    step = spec.duration / (spec.knots - 1)
    if step < 10 * dt:
        raise OptionError(f"--knots {spec.knots} over --duration {spec.duration:g} s are {step:g} s apart, under "
                          f"10 steps of {dt:g} s: fewer knots or a longer duration")
    if spec.criterion not in CRITERIA:
        raise OptionError(f"--criterion {spec.criterion}: one of {', '.join(CRITERIA)}")
    if isinstance(spec.starts, bool) or not isinstance(spec.starts, int) or not 1 <= spec.starts <= MAX_STARTS:
        raise OptionError(f"--starts {spec.starts}: a whole number from 1 to {MAX_STARTS}")
    names = model.output_names
    wanted = spec.columns if spec.identify else [spec.objective or ""]
    option = "--columns" if spec.identify else ("--maximise" if spec.sense > 0 else "--minimise")
    for c in wanted:
        if c not in names:
            raise OptionError(f"{option} {c!r}: not an output; the outputs are {', '.join(names)}")
    for c in spec.std:
        if c not in wanted:
            raise OptionError(f"--std {c}: not a target column ({', '.join(wanted)})")
    if spec.identify:
        free_parameters(params, model, spec.identify)
        for key in spec.identify:
            if key.startswith("load."):
                raise OptionError(f"--identify {key}: the load is what the design chooses, not a parameter to "
                                  "determine")


def knot_times(spec: DesignSpec) -> np.ndarray:
    return np.linspace(0.0, spec.duration, spec.knots)


def table_rows(spec: DesignSpec, u: np.ndarray) -> list[list[float]]:
    """The rows of the load of design variables ``u`` (knots' fx then fy, over the peak)."""
    fx, fy = spec.peak * u[:spec.knots], spec.peak * u[spec.knots:]
    return [[float(t), float(x), float(y), 0.0] for t, x, y in zip(knot_times(spec), fx, fy)]


def preset_variables(params: Parameters, spec: DesignSpec) -> np.ndarray:
    """The preset's own load sampled at the knots, as design variables (within the bounds: over the peak)."""
    model = get_model(params)
    p, q = model.parameter_vector(params), np.zeros(3)
    forces = np.array([np.array(model.external_load(q, t, p)[1]).ravel() for t in knot_times(spec)])
    norms = np.maximum(np.linalg.norm(forces, axis=1) / spec.peak, 1.0)
    forces = forces / norms[:, None]
    return np.concatenate([forces[:, 0], forces[:, 1]]) / spec.peak


class Evaluator:
    """The criterion of a design at design variables ``u``, from the fit's forward-sensitivity march."""

    def __init__(self, params: Parameters, spec: DesignSpec, method: str = DEFAULT_METHOD):
        self.spec = spec
        zero = np.zeros(2 * spec.knots)
        self.params = params.updated({"load.shape": "table", "load.table": table_rows(spec, zero)})
        self.model = get_model(self.params)
        solver = make_solver(method)
        if not isinstance(solver, SteppingSolver):
            raise OptionError(f"the design needs a differentiable march: {method} has none")
        self.solver = solver
        t_end, dt = self.params["simulation.t_end"], self.params["simulation.dt"]
        grid = time_grid(t_end, dt)
        if spec.identify:
            self.t = np.arange(1, int(round(t_end / SAMPLE_STEP)) + 1) * SAMPLE_STEP
            self.t = self.t[self.t <= t_end]
            self.fitted = list(spec.columns)
        else:
            self.t = grid.copy()  # every step, t = 0 too: the peak is the column's largest value over the run
            self.fitted = [spec.objective or ""]
        self.columns = self.fitted + [c for c in GUARDS if c not in self.fitted]
        m = len(self.t)
        targets = Targets(self.t, self.columns, np.zeros((m, len(self.columns))), np.ones((m, len(self.columns))))
        keys = spec.identify or [f"ligaments.{self.model.ligaments[0]}.stiffness"]
        self.free = free_parameters(self.params, self.model, keys)
        # The value: a march with the keys' sensitivities. The gradient: one with the load's too (scaled by
        # the peak: the design variables), and for the information one more per key, a step of THETA_STEP in
        # it, whose difference is the load's mixed second derivative.
        self.residuals = ExperimentResiduals(self.solver, self.model, self.params, targets, grid, self.free)
        self.load_keys = [f"load.table.{c}[{i}]" for c in ("fx", "fy") for i in range(spec.knots)]
        self.load_index = [self.model.parameter_keys.index(k) for k in self.load_keys]
        load_free = [FreeParameter(k, 0.0, False, spec.peak) for k in self.load_keys]
        self.n_keys = len(self.free) if spec.identify else 0
        self.full = ExperimentResiduals(self.solver, self.model, self.params, targets, grid,
                                        (self.free if spec.identify else []) + load_free)
        self.sigma = np.array([spec.std.get(c, DEFAULT_STD) for c in self.fitted])
        self.lo = {c: params[f"{'femur' if c == 'xc' else 'tibia'}.domain"] for c in ("xc", "xc_tibia")}
        self.evaluations = 0
        self.gradients = 0

    def _inside(self, y: np.ndarray) -> bool:
        """Whether the sampled run stays inside the model: contact force positive, contact points in domain."""
        if np.min(y[:, self.columns.index("contact_force")]) <= 0:
            return False
        for g in ("xc", "xc_tibia"):
            lo, hi = self.lo[g]
            column = y[:, self.columns.index(g)]
            if np.min(column) <= lo or np.max(column) >= hi:
                return False
        return True

    def curves(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The sampled columns (m, c) and their derivatives in the scaled keys (m, c, k) under the load ``u``;
        None where the run leaves the model (lift-off, a domain exit) or does not converge."""
        self.residuals.theta0[self.load_index] = self.spec.peak * np.asarray(u, dtype=float)
        self.evaluations += 1
        c = self.residuals.curves(np.zeros(len(self.free)))
        if c is None or not self._inside(c.y):
            return None
        n = len(self.fitted)
        return c.y[:, :n], c.dy[:, :n]

    def information(self, u: np.ndarray) -> np.ndarray | None:
        """The Fisher information of the scaled keys under the load ``u``."""
        out = self.curves(u)
        if out is None:
            return None
        J = (out[1] / self.sigma[None, :, None]).transpose(1, 0, 2).reshape(-1, len(self.free))
        return J.T @ J

    def value(self, u: np.ndarray) -> float:
        """The quantity maximised: the criterion of the information, or ``sense`` times the column's peak (its
        largest value over the run); -inf
        outside the model."""
        if self.spec.identify:
            info = self.information(u)
            return -math.inf if info is None else criterion(info, self.spec.criterion)
        out = self.curves(u)
        return -math.inf if out is None else self.spec.sense * float(np.max(out[0][:, 0]))

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """d value / d u: the peak's from the load's sensitivities at the peak's sample; the information's from
        its mixed second derivatives (a difference of the load's sensitivities along each key)."""
        self.gradients += 1
        n, k = len(self.fitted), self.n_keys
        u = np.asarray(u, dtype=float)
        base = self.full.curves(np.concatenate([np.zeros(k), u]))
        if base is None:
            return np.zeros(len(u))
        if not self.spec.identify:
            y = base.y[:, 0]
            row = int(np.argmax(y))
            return self.spec.sense * base.dy[row, 0, :]
        sigma = self.sigma[None, :, None]
        J = base.dy[:, :n, :k] / sigma  # (m, c, k)
        dJ = np.empty(J.shape + (len(u),))  # d J / d u
        for a in range(k):
            shifted = self.full.curves(np.concatenate([THETA_STEP * np.eye(k)[a], u]))
            if shifted is None:
                return np.zeros(len(u))
            dJ[:, :, a, :] = (shifted.dy[:, :n, k:] - base.dy[:, :n, k:]) / (THETA_STEP * sigma)
        J2, dJ2 = J.reshape(-1, k), dJ.reshape(-1, k, len(u))
        info = J2.T @ J2
        d_info = np.einsum("ra,rbj->abj", J2, dJ2)
        d_info = d_info + d_info.transpose(1, 0, 2)
        return criterion_gradient(info, d_info, self.spec.criterion)

    def standard_errors(self, info: np.ndarray) -> dict[str, float]:
        """Expected standard errors of the keys (in their units, to first order) from the information."""
        cov = np.linalg.inv(info)
        return {f.key: float(math.sqrt(max(cov[i, i], 0.0)) * f.derivative(0.0)) for i, f in enumerate(self.free)}


def criterion_gradient(info: np.ndarray, d_info: np.ndarray, kind: str) -> np.ndarray:
    """The gradient of :func:`criterion` from the information's derivatives ``d_info`` (k, k, n)."""
    eig, vec = np.linalg.eigh(info)
    if kind == "D":
        return np.einsum("ab,baj->j", np.linalg.inv(info), d_info)
    if kind == "A":
        inv = np.linalg.inv(info)
        return np.einsum("ab,baj->j", inv @ inv, d_info) / np.trace(inv)
    v = vec[:, 0]
    return np.einsum("a,abj,b->j", v, d_info, v) / eig[0]


def criterion(info: np.ndarray, kind: str) -> float:
    """log det F (D), -log trace F^-1 (A) or log of F's least eigenvalue (E): larger is better; -inf for a
    singular F."""
    eig = np.linalg.eigvalsh(info)
    if not eig[0] > 0:
        return -math.inf
    if kind == "D":
        return float(np.sum(np.log(eig)))
    if kind == "A":
        return float(-math.log(np.sum(1.0 / eig)))
    return float(math.log(eig[0]))


class _Objective(ca.Callback):
    """IPOPT's objective (to minimise): minus the value, with its forward-difference gradient."""

    def __init__(self, name: str, evaluate: Callable[[np.ndarray], float],
                 gradient: Callable[[np.ndarray], np.ndarray], n: int, opts: dict | None = None):
        ca.Callback.__init__(self)
        self.evaluate, self.gradient, self.n = evaluate, gradient, n
        self._values: dict[bytes, float] = {}
        self._gradient: _Gradient | None = None
        self.construct(name, opts or {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def f(self, u: np.ndarray) -> float:
        key = np.asarray(u, dtype=float).tobytes()
        if key not in self._values:
            value = self.evaluate(np.asarray(u, dtype=float))
            self._values[key] = -value if math.isfinite(value) else math.inf
        return self._values[key]

    def eval(self, arg: Sequence[ca.DM]) -> list:
        return [self.f(np.array(arg[0]).ravel())]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name: str, inames: Sequence[str], onames: Sequence[str], opts: Mapping[str, Any]
                     ) -> ca.Function:
        gradient = _Gradient(name, self, dict(opts))
        self._gradient = gradient  # held: CasADi keeps no Python reference to a callback
        return gradient


class _Gradient(ca.Callback):
    def __init__(self, name: str, objective: _Objective, opts: dict):
        ca.Callback.__init__(self)
        self.objective = objective
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.objective.n, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, self.objective.n)

    def eval(self, arg: Sequence[ca.DM]) -> list:
        u = np.array(arg[0]).ravel()
        return [-self.objective.gradient(u).reshape(1, -1)]


def random_loads(spec: DesignSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` loads of the bounds: each knot uniform in the disc |F| <= peak (design variables)."""
    radius = np.sqrt(rng.uniform(size=(n, spec.knots)))
    angle = rng.uniform(0, 2 * np.pi, size=(n, spec.knots))
    return np.concatenate([radius * np.cos(angle), radius * np.sin(angle)], axis=1)


@dataclass
class StartResult:
    start: list[float]
    value: float
    status: str
    u: np.ndarray
    evaluations: int


def optimise(evaluator: Evaluator, starts: Sequence[np.ndarray], max_iter: int = MAX_ITER) -> list[StartResult]:
    """IPOPT from each start: maximise the value over |F_i| <= peak (a disc per knot, in the variables)."""
    spec = evaluator.spec
    n = 2 * spec.knots
    objective = _Objective("design_objective", evaluator.value, evaluator.gradient, n, {"enable_fd": False})
    u = ca.MX.sym("u", n)
    disc = u[:spec.knots] ** 2 + u[spec.knots:] ** 2
    nlp = {"x": u, "f": objective(u), "g": disc}
    solver = ca.nlpsol("design", "ipopt", nlp, {
        "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": max_iter,
        "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_iter": 3, "error_on_fail": False, "ipopt.mu_strategy": "adaptive"})
    out = []
    for start in starts:
        before = evaluator.evaluations
        result = solver(x0=start, lbg=0.0, ubg=1.0, lbx=-1.0, ubx=1.0)
        interrupts.raise_pending()  # a signal inside IPOPT's callbacks ended its solve as an exception would
        x = project(np.array(result["x"]).ravel(), spec.knots)  # IPOPT may leave the disc by its tolerance
        value = evaluator.value(x)
        out.append(StartResult([float(v) for v in start], value, str(solver.stats()["return_status"]), x,
                               evaluator.evaluations - before))
    return out


def project(u: np.ndarray, knots: int) -> np.ndarray:
    """``u`` with every knot's force scaled back into |F| <= peak (a point IPOPT returns may lie outside it by
    its constraint tolerance, 1e-4 of the peak)."""
    norms = np.maximum(np.hypot(u[:knots], u[knots:]), 1.0)
    return np.concatenate([u[:knots] / norms, u[knots:] / norms])


def feasible_starts(evaluator: Evaluator, first: np.ndarray, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The first start, then random loads of the bounds inside the model (tried until ``count`` are found)."""
    starts = [first] if math.isfinite(evaluator.value(first)) else []
    tries = 0
    while len(starts) < count and tries < 50 * count:
        tries += 1
        u = random_loads(evaluator.spec, 1, rng)[0] * 0.5
        if math.isfinite(evaluator.value(u)):
            starts.append(u)
    return starts


def design(params: Parameters, spec: DesignSpec, out: str | Path, *, method: str = DEFAULT_METHOD,
           plots: bool = True, report: Callable[[str], None] = print) -> dict[str, Any]:
    """Design a load; write ``load.csv``, ``design.json`` and ``design.png`` to ``out``; return design.json's
    content."""
    clock = time.perf_counter()
    check_spec(params, get_model(params), spec)
    evaluator = Evaluator(params, spec, method)
    rng = np.random.default_rng(spec.seed)
    preset_u = preset_variables(params, spec)
    starts = feasible_starts(evaluator, preset_u, spec.starts, rng)
    if not starts:
        raise DesignError("no load of the bounds keeps the model valid (the contact held, the contact points in their "
                          "domains) to start from")
    results = optimise(evaluator, starts)
    best = max(results, key=lambda r: r.value)
    if not math.isfinite(best.value):
        raise DesignError(f"no start of {len(results)} ended on a load inside the model (the contact held, the contact "
                          "points in their domains); nothing written")
    values = np.array([r.value for r in results])
    tolerance = SAME_INFORMATION if spec.identify else SAME_PEAK * abs(best.value)

    def shown(value: float) -> float:
        return value if spec.identify else spec.sense * value

    agree = [bool(abs(v - best.value) <= tolerance) for v in values]
    doc: dict[str, Any] = {
        "goal": "identify" if spec.identify else ("maximise" if spec.sense > 0 else "minimise"),
        "method": method,
        "bounds": {"knots": spec.knots, "duration": spec.duration, "peak": spec.peak,
                   "knot_times": [float(t) for t in knot_times(spec)]},
        # A start's value: the criterion, or the column's peak under the load it ended on.
        "starts": [{"start": r.start, "value": shown(r.value), "status": r.status, "evaluations": r.evaluations,
                    "agrees_with_best": a} for r, a in zip(results, agree)],
        "starts_agreeing": int(sum(agree)),
        "agreement_tolerance": tolerance,
    }
    rows = table_rows(spec, best.u)
    if spec.identify:
        info_preset, preset_curves = _preset_information(params, spec, method)
        info_design = evaluator.information(best.u)
        assert info_design is not None
        doc.update({
            "criterion": spec.criterion, "value": best.value, "identify": list(spec.identify),
            "columns": list(spec.columns), "std": {c: float(s) for c, s in zip(spec.columns, evaluator.sigma)},
            "sample_step": SAMPLE_STEP,
            "value_under_preset": criterion(info_preset, spec.criterion) if info_preset is not None else None,
            "standard_errors": {"preset": evaluator.standard_errors(info_preset) if info_preset is not None else None,
                                "design": evaluator.standard_errors(info_design)},
        })
        se = doc["standard_errors"]
        for key in spec.identify:
            if se["preset"] is None:
                report(f"{key}: expected standard error {se['design'][key]:.4g} under the design (the preset's load "
                       "leaves the model, so it has none)")
                continue
            report(f"{key}: expected standard error {se['preset'][key]:.4g} under the preset's load, "
                   f"{se['design'][key]:.4g} under the design ({se['preset'][key] / se['design'][key]:.3g}x tighter)")
    else:
        column = spec.objective or ""
        confirmed = confirm_peak(params, rows, column, spec.sense)
        sample = random_loads(spec, RANDOM_LOADS, np.random.default_rng(spec.seed + 1))
        found = [evaluator.value(u) for u in sample]
        finite = [v for v in found if math.isfinite(v)]
        preset_peak = float(np.max(simulate(params, method="idas", rtol=1e-10, atol=1e-12)[column]))
        best_random = max(finite) if finite else -math.inf
        doc.update({
            "objective": {"name": column, "value": confirmed["idas"], "march": best.value * spec.sense,
                          "sense": "max" if spec.sense > 0 else "min", "idas_rtol": confirmed["rtol"],
                          "march_relative_difference": confirmed["relative"],
                          "idas_relative_change_from_rtol_1e-9": confirmed["idas_converged"],
                          "under_preset": preset_peak},
            "random_search": {"loads": RANDOM_LOADS, "inside_model": len(finite),
                              "best": spec.sense * best_random if finite else None, "seed": spec.seed + 1,
                              "beaten": bool(best.value > best_random)},
        })
        report(f"{doc['goal']} peak of {column}: {confirmed['idas']:.8g} (IDAS rtol {confirmed['rtol']:g}, "
               f"{confirmed['idas_converged']:.2g} relative from rtol {10 * confirmed['rtol']:g}; the design's march "
               f"{best.value * spec.sense:.8g}, {confirmed['relative']:.2g} relative); best of {RANDOM_LOADS} random "
               f"loads ({len(finite)} inside the model): {spec.sense * best_random:.6g}; under the preset's load "
               f"{preset_peak:.6g}")
    report(f"starts: {sum(agree)} of {len(results)} agree with the best "
           f"({', '.join(f'{shown(v):.6g}' for v in values)})")
    doc["evaluations"] = {"marches": evaluator.evaluations, "gradients": evaluator.gradients}
    doc["seconds"] = time.perf_counter() - clock
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    write_table(str(folder / "load.csv"), rows)
    if plots:
        _figure(evaluator, params, spec, method, best.u, folder / "design.png",
                preset_curves if spec.identify else None)
    (folder / "design.json").write_text(json.dumps(_plain(doc), indent=2) + "\n")
    return doc


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _preset_information(params: Parameters, spec: DesignSpec, method: str
                        ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The information under the preset's own load, with the same samples, columns and noise, and the columns'
    sensitivities (m, c, k) there."""
    model = get_model(params)
    solver = make_solver(method)
    assert isinstance(solver, SteppingSolver)
    t_end, dt = params["simulation.t_end"], params["simulation.dt"]
    t = np.arange(1, int(round(t_end / SAMPLE_STEP)) + 1) * SAMPLE_STEP
    t = t[t <= t_end]
    targets = Targets(t, list(spec.columns), np.zeros((len(t), len(spec.columns))),
                      np.ones((len(t), len(spec.columns))))
    free = free_parameters(params, model, spec.identify)
    curves = ExperimentResiduals(solver, model, params, targets, time_grid(t_end, dt), free).curves(np.zeros(len(free)))
    if curves is None:
        return None, None
    sigma = np.array([spec.std.get(c, DEFAULT_STD) for c in spec.columns])
    J = (curves.dy / sigma[None, :, None]).reshape(-1, len(free))
    return J.T @ J, curves.dy


def confirm_peak(params: Parameters, rows: list[list[float]], column: str, sense: int,
                 rtol: float = 1e-10) -> dict[str, float]:
    """The column's peak under the load ``rows`` by IDAS at ``rtol`` on the run's output grid (the value a user's
    ``kneedae simulate --method idas --rtol`` of ``load.csv`` gives), by IDAS at ten times ``rtol`` (their relative
    difference: how far IDAS's is converged) and by the design's march; the relative differences."""
    table = params.updated({"load.shape": "table", "load.table": rows})
    tight = simulate(table, method="idas", rtol=rtol, atol=rtol * 1e-2)
    loose = simulate(table, method="idas", rtol=10 * rtol, atol=rtol * 1e-1)
    march = simulate(table)
    a, b, c = (float(np.max(s[column])) for s in (tight, loose, march))
    scale = max(abs(a), 1e-300)
    return {"idas": a, "march": c, "rtol": rtol, "relative": abs(a - c) / scale, "idas_converged": abs(a - b) / scale}


def _figure(evaluator: Evaluator, params: Parameters, spec: DesignSpec, method: str, u: np.ndarray,
            path: Path, preset_dy: np.ndarray | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = np.array(table_rows(spec, u))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True)
    ax1.plot(rows[:, 0], rows[:, 1], "o-", label="designed fx")
    ax1.plot(rows[:, 0], rows[:, 2], "s-", label="designed fy")
    ax1.plot(rows[:, 0], np.hypot(rows[:, 1], rows[:, 2]), "k:", label="designed |F|")
    preset_run = simulate(params, method=method)
    ax1.plot(preset_run.t, preset_run["load"], color="0.6", label=f"preset's load |F| ({params['load.shape']})")
    ax1.set_ylabel("force (N)")
    ax1.set_title(f"designed load: {spec.knots} knots, |F| <= {spec.peak:g} N")
    ax1.legend(fontsize=8)
    if spec.identify:
        out = evaluator.curves(u)
        if out is not None:
            for j, c in enumerate(evaluator.fitted):
                for i, f in enumerate(evaluator.free):
                    line = ax2.plot(evaluator.t, out[1][:, j, i],
                                    label=f"d {c} / d {'log ' if f.log else ''}{f.key.split('.', 1)[1]}, design")[0]
                    if preset_dy is not None:
                        ax2.plot(evaluator.t, preset_dy[:, j, i], ls=":", color=line.get_color(),
                                 label="the same, preset's load")
        ax2.set_ylabel("sensitivity (column unit per unit of the scaled key)")
        ax2.set_title("sensitivities of the target columns: design (solid), preset's load (dotted)")
    else:
        run = simulate(params.updated({"load.shape": "table", "load.table": rows.tolist()}), method=method)
        ax2.plot(run.t, run[spec.objective or ""], label=f"{spec.objective} under the design")
        ax2.plot(preset_run.t, preset_run[spec.objective or ""], color="0.6", label=f"{spec.objective}, preset's load")
        ax2.set_ylabel(f"{spec.objective} (N)")
        ax2.set_title(f"{spec.objective} under the designed and the preset's load")
    ax2.set_xlabel("time (s)")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
