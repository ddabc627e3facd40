"""Designed loads (docs/model.md#designed-loads): the load that best determines parameters, or the worst
(or best) load for an output, within bounds.

The load is piecewise linear on ``knots`` equally spaced times over ``[0, duration]`` (a tabulated load,
:mod:`kneedae.loads`), each knot a force vector with ``|F| <= peak`` and, for a rig, a bounded rate of change
between knots, zero at both ends and an angle within a range (:class:`DesignSpec`); the design variables are
the knots' forces over ``peak``. Two problems, each solved by IPOPT from several starts (the preset's load scaled into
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

import dataclasses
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
from .errors import DesignError, OptionError, option
from .fitting.free import FreeParameter, free_parameters
from .fitting.residuals import ExperimentResiduals
from .fitting.targets import Targets
from .loads import write_table
from .parameters import Parameters
from .schema import MAX_FORCE, MAX_STARTS
from .solvers import SteppingSolver
from .solvers.grid import time_grid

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
#: The random loads of the rig limits an identification design is compared with (when it has rig limits).
RANDOM_INFORMATION_LOADS = 50
#: The criteria's names, as printed and written with their values.
CRITERION_NAMES = {"D": "log det of the Fisher information", "A": "minus log of the trace of the inverse Fisher "
                   "information", "E": "log of the Fisher information's least eigenvalue"}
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
    where ``sense`` is -1). ``max_rate``, ``zero_ends`` and ``direction``: a rig's limits on the load,
    constraints beside ``|F_i|`` <= peak (docs/design.md#a-load-a-rig-can-apply).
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
    #: A rig's limits: the most ``|F_{i+1} - F_i|`` / (knot spacing) in N/s, the first and last knot at 0, and the
    #: range (lo, hi) in degrees of the force's angle atan2(fy, fx) in the fixed frame (at most 180 wide).
    max_rate: float | None = None
    zero_ends: bool = False
    direction: tuple[float, float] | None = None

    @property
    def constrained(self) -> bool:
        """Whether any rig limit is set (beyond ``|F|`` <= peak)."""
        return self.max_rate is not None or self.zero_ends or self.direction is not None

    def knot_step(self) -> float:
        """The knots' spacing (s)."""
        return self.duration / (self.knots - 1)

    def rate_step(self) -> float:
        """The most change of the force between two knots, in design variables (over the peak); inf for none."""
        return math.inf if self.max_rate is None else self.max_rate * self.knot_step() / self.peak


def check_spec(params: Parameters, model: Any, spec: DesignSpec) -> None:
    """Every option of a design checked before any work: :class:`OptionError` in one line (a key that cannot be
    identified: :class:`ParameterError` naming ``free``, as the fit's)."""
    t_end, dt = params["simulation.t_end"], params["simulation.dt"]
    if spec.knots < 2:
        raise OptionError(f"{option('knots', spec.knots)}: at least 2")
    if not (math.isfinite(spec.peak) and 0 < spec.peak <= MAX_FORCE):
        raise OptionError(f"{option('peak', f'{spec.peak:g}')}: a positive force (N) of at most {MAX_FORCE:g}, "
                          "load.peak's limit (a table's forces keep to it)")
    if not (math.isfinite(spec.duration) and 0 < spec.duration <= t_end):
        raise OptionError(f"{option('duration', f'{spec.duration:g}')}: the knots must span (0, simulation.t_end = "
                          f"{t_end:g}] s")
    step = spec.duration / (spec.knots - 1)
    if step < 10 * dt:
        raise OptionError(f"{option('knots', spec.knots)} over {option('duration', f'{spec.duration:g}')} s are "
                          f"{step:g} s apart, under 10 steps of {dt:g} s: fewer knots or a longer duration")
    if spec.criterion not in CRITERIA:
        given = option("criterion", repr(spec.criterion), flag_value=spec.criterion)
        raise OptionError(f"{given}: one of {', '.join(CRITERIA)}")
    if isinstance(spec.starts, bool) or not isinstance(spec.starts, int) or not 1 <= spec.starts <= MAX_STARTS:
        raise OptionError(f"{option('starts', spec.starts)}: a whole number from 1 to {MAX_STARTS}")
    if spec.max_rate is not None and not (math.isfinite(spec.max_rate) and spec.max_rate > 0):
        raise OptionError(f"{option('max_rate', f'{spec.max_rate:g}')}: a positive rate of change of the force (N/s)")
    if spec.zero_ends and spec.knots < 3:
        raise OptionError(f"{option('zero_ends', True)} with {option('knots', spec.knots)}: at least 3 knots (the "
                          "first and last are held at 0)")
    if spec.direction is not None:
        lo, hi = spec.direction
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi <= lo + 180):
            given = option("direction", f"({lo:g}, {hi:g})", flag="--direction-range", flag_value=f"{lo:g}:{hi:g}")
            raise OptionError(f"{given}: LO <= HI <= LO + 180 degrees (a sector of the "
                              "force's angle from the fixed frame's +x, counterclockwise)")
    names = model.output_names
    wanted = spec.columns if spec.identify else [spec.objective or ""]
    for c in wanted:
        if c not in names:
            given = option("columns", repr(c)) if spec.identify else \
                option("objective", repr(c), flag="--maximise" if spec.sense > 0 else "--minimise")
            raise OptionError(f"{given}: not an output; the outputs are {', '.join(names)}")
    for c in spec.std:
        if c not in wanted:
            raise OptionError(f"{option('std', repr(c), flag_value=c)}: not a target column ({', '.join(wanted)})")
    if spec.identify:
        free_parameters(params, model, spec.identify, given="identify")
        for key in spec.identify:
            if key.startswith("load."):
                raise OptionError(f"{option('identify', repr(key), flag_value=key)}: the load is what the design "
                                  "chooses, not a parameter to determine")


def quantity(spec: DesignSpec) -> str:
    """What a design's value is, with its unit: the criterion's name, or the column's peak."""
    if spec.identify:
        return f"{CRITERION_NAMES[spec.criterion]} ({spec.criterion}, no unit)"
    from .style import column_label

    label = column_label(spec.objective or "")
    unit = label[label.rfind("(") + 1:-1] if label.endswith(")") else "its unit"
    return f"peak of {spec.objective} ({unit})"


def assumptions(spec: DesignSpec, sigma: Sequence[float]) -> str:
    """What the expected standard errors assume, in words."""
    noise = ", ".join(f"{c} {s:g}" for c, s in zip(spec.columns, sigma))
    return (f"every parameter but {', '.join(spec.identify)} known; the target columns sampled every "
            f"{SAMPLE_STEP * 1e3:g} ms over the run with independent Gaussian noise of standard deviation {noise} "
            "(in their units); the model right; to first order (the inverse Fisher information)")


def knot_times(spec: DesignSpec) -> np.ndarray:
    return np.linspace(0.0, spec.duration, spec.knots)


def _rays(spec: DesignSpec) -> np.ndarray:
    """The direction range's unit vectors (3, 2): its low edge, its high edge, its middle."""
    assert spec.direction is not None
    lo, hi = np.radians(spec.direction)
    return np.array([[math.cos(a), math.sin(a)] for a in (lo, hi, (lo + hi) / 2)])


def sector_terms(spec: DesignSpec, fx: Any, fy: Any) -> list[Any]:
    """The three quantities >= 0 exactly when a force (fx, fy) lies in the direction range: its side of the low
    edge, of the high edge, and its component along the middle (which keeps a range of width 0 a ray)."""
    (cl, sl), (ch, sh), (cm, sm) = _rays(spec)
    return [cl * fy - sl * fx, sh * fx - ch * fy, cm * fx + sm * fy]


def conform(spec: DesignSpec, u: np.ndarray) -> np.ndarray:
    """``u`` made to keep every bound and rig limit exactly: the ends set to 0, each knot projected onto the
    direction range and scaled into ``|F|`` <= peak, then the whole load scaled into the rate (each step keeps
    what the earlier ones made; IPOPT's points meet its constraints only to its tolerance)."""
    k = spec.knots
    fx, fy = np.array(u[:k], dtype=float), np.array(u[k:], dtype=float)
    if spec.zero_ends:
        fx[[0, -1]] = fy[[0, -1]] = 0.0
    if spec.direction is not None:
        rays = _rays(spec)
        inside = np.all(np.array(sector_terms(spec, fx, fy)) >= 0, axis=0)
        along = np.maximum(rays[:2] @ np.vstack([fx, fy]), 0.0)  # (2, k): the projections on the two edges
        edge = np.argmax(along, axis=0)
        px = np.where(inside, fx, along[edge, np.arange(k)] * rays[edge, 0])
        py = np.where(inside, fy, along[edge, np.arange(k)] * rays[edge, 1])
        fx, fy = px, py
    norms = np.maximum(np.hypot(fx, fy), 1.0)
    fx, fy = fx / norms, fy / norms
    steps = np.hypot(np.diff(fx), np.diff(fy))
    if steps.size and np.max(steps) > spec.rate_step():
        scale = spec.rate_step() / np.max(steps)
        fx, fy = fx * scale, fy * scale
    return np.concatenate([fx, fy])


def limits_met(spec: DesignSpec, rows: Sequence[Sequence[float]], rel: float = 1e-9) -> dict[str, Any]:
    """The rig limits measured on a table's rows (t, fx, fy, ...): the largest ``|F|``, the largest rate of change,
    the forces at the ends and the angles' range; and whether each limit holds (to ``rel`` of the peak)."""
    t, fx, fy = (np.array([r[i] for r in rows], dtype=float) for i in range(3))
    norm = np.hypot(fx, fy)
    rate = float(np.max(np.hypot(np.diff(fx), np.diff(fy)) / np.diff(t))) if len(t) > 1 else 0.0
    out: dict[str, Any] = {"peak_N": float(np.max(norm)), "max_rate_N_per_s": rate,
                           "ends_N": [float(norm[0]), float(norm[-1])]}
    slack = rel * spec.peak
    ok = {"peak": out["peak_N"] <= spec.peak + slack}
    if spec.max_rate is not None:
        ok["max_rate"] = rate <= spec.max_rate * (1 + rel) + slack
    if spec.zero_ends:
        ok["zero_ends"] = max(out["ends_N"]) <= slack
    if spec.direction is not None:
        ok["direction"] = bool(np.all(np.array(sector_terms(spec, fx, fy)) >= -slack))
        loaded = norm > slack
        if np.any(loaded):
            mid = math.radians(sum(spec.direction) / 2)
            angle = np.degrees(np.angle((fx + 1j * fy)[loaded] * np.exp(-1j * mid))) + math.degrees(mid)
            out["angle_deg"] = [float(np.min(angle)), float(np.max(angle))]
    out["holds"] = ok
    return out


def table_rows(spec: DesignSpec, u: np.ndarray) -> list[list[float]]:
    """The rows of the load of design variables ``u`` (knots' fx then fy, over the peak)."""
    fx, fy = spec.peak * u[:spec.knots], spec.peak * u[spec.knots:]
    return [[float(t), float(x), float(y), 0.0] for t, x, y in zip(knot_times(spec), fx, fy)]


def preset_variables(params: Parameters, spec: DesignSpec) -> np.ndarray:
    """The preset's own load sampled at the knots, as design variables (within the bounds: over the peak)."""
    model = get_model(params)
    p, q = model.parameter_vector(params), np.zeros(model.sizes.q)
    forces = np.array([np.array(model.external_load(q, t, p)[1]).ravel() for t in knot_times(spec)])
    return conform(spec, np.concatenate([forces[:, 0], forces[:, 1]]) / spec.peak)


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
        self.free = free_parameters(self.params, self.model, keys, given="identify")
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

    def curves(self, u: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray] | None:
        """The sampled columns (m, c) and their derivatives in the scaled keys (m, c, k) under the load ``u``;
        None where the run leaves the model (lift-off, a domain exit) or does not converge. With
        ``jacobian=False`` the same columns with no derivatives (k = 0): the march carries no directions."""
        self.residuals.theta0[self.load_index] = self.spec.peak * np.asarray(u, dtype=float)
        self.evaluations += 1
        c = self.residuals.curves(np.zeros(len(self.free)), jacobian=jacobian)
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
        out = self.curves(u, jacobian=False)  # a peak needs no derivatives: its gradient is gradient()'s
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
        try:
            return [self.f(np.array(arg[0]).ravel())]
        except KeyboardInterrupt as err:  # IPOPT catches it: recorded, and raised again after the solve
            interrupts.passing(err)
            raise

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
        try:
            return [-self.objective.gradient(u).reshape(1, -1)]
        except KeyboardInterrupt as err:  # as in the objective
            interrupts.passing(err)
            raise


def random_loads(spec: DesignSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` loads of the bounds (design variables): each knot uniform in the disc ``|F|`` <= peak; with a rig limit
    (:attr:`DesignSpec.constrained`), random walks that keep them all (:func:`_random_rig_load`)."""
    if spec.constrained:
        return np.array([_random_rig_load(spec, rng) for _ in range(n)])
    radius = np.sqrt(rng.uniform(size=(n, spec.knots)))
    angle = rng.uniform(0, 2 * np.pi, size=(n, spec.knots))
    return np.concatenate([radius * np.cos(angle), radius * np.sin(angle)], axis=1)


def _random_rig_load(spec: DesignSpec, rng: np.random.Generator) -> np.ndarray:
    """A random load of the rig limits: a random walk, each knot the last plus a step uniform in a disc (of the
    rate's radius, half of it with ``zero_ends``; at most the peak), brought back into ``|F|`` <= peak and the
    direction range (a projection onto a convex set, which lengthens no step); with ``zero_ends`` it is then
    tapered to 0 at both ends over as many knots as the rate needs (a taper of at most half the rate a knot)."""
    k = spec.knots
    rate = spec.rate_step()
    radius = min(rate / 2 if spec.zero_ends else rate, 1.0)

    def disc(size: float) -> np.ndarray:
        r, a = size * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        return np.array([r * math.cos(a), r * math.sin(a)])

    one = dataclasses.replace(spec, knots=1, max_rate=None, zero_ends=False)  # a knot into the disc and range
    walk = np.empty((k, 2))
    walk[0] = conform(one, disc(1.0))
    for i in range(1, k):
        walk[i] = conform(one, walk[i - 1] + disc(radius))
    if spec.zero_ends:
        index = np.arange(k)
        walk *= np.minimum(1.0, np.minimum(index, k - 1 - index) * min(rate / 2, 1.0))[:, None]
    return conform(spec, np.concatenate([walk[:, 0], walk[:, 1]]))


@dataclass
class StartResult:
    start: list[float]
    value: float
    status: str
    u: np.ndarray
    evaluations: int


def optimise(evaluator: Evaluator, starts: Sequence[np.ndarray], max_iter: int = MAX_ITER) -> list[StartResult]:
    """IPOPT from each start: maximise the value over ``|F_i|`` <= peak (a disc per knot, in the variables) and the
    rig limits: ``|F_{i+1} - F_i|`` <= max_rate x the knots' spacing (a disc per step), the ends fixed at 0, each
    knot's force in the direction range (three linear inequalities a knot, :func:`sector_terms`)."""
    spec = evaluator.spec
    k = spec.knots
    n = 2 * k
    objective = _Objective("design_objective", evaluator.value, evaluator.gradient, n, {"enable_fd": False})
    u = ca.MX.sym("u", n)
    fx, fy = u[:k], u[k:]
    g, ubg = [fx ** 2 + fy ** 2], [np.ones(k)]
    if spec.max_rate is not None:
        g.append(((fx[1:] - fx[:-1]) ** 2 + (fy[1:] - fy[:-1]) ** 2) / spec.rate_step() ** 2)
        ubg.append(np.ones(k - 1))
    if spec.direction is not None:
        g += sector_terms(spec, fx, fy)
        ubg += [np.full(k, np.inf)] * 3
    lbg = [np.zeros(len(b)) for b in ubg]
    lbx, ubx = -np.ones(n), np.ones(n)
    if spec.zero_ends:
        for i in (0, k - 1, k, n - 1):
            lbx[i] = ubx[i] = 0.0
    nlp = {"x": u, "f": objective(u), "g": ca.vertcat(*g)}
    solver = ca.nlpsol("design", "ipopt", nlp, {
        "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": max_iter,
        "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_iter": 3, "error_on_fail": False, "ipopt.mu_strategy": "adaptive"})
    out = []
    for start in starts:
        before = evaluator.evaluations
        with interrupts.compiled_call():  # a signal during the solve stops the design, not only this start
            result = solver(x0=start, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg), lbx=lbx, ubx=ubx)
        x = conform(spec, np.array(result["x"]).ravel())  # IPOPT may leave the bounds by its tolerance
        value = evaluator.value(x)
        out.append(StartResult([float(v) for v in start], value, str(solver.stats()["return_status"]), x,
                               evaluator.evaluations - before))
    return out


def project(u: np.ndarray, knots: int) -> np.ndarray:
    """``u`` with every knot's force scaled back into ``|F|`` <= peak (a point IPOPT returns may lie outside it by
    its constraint tolerance, 1e-4 of the peak)."""
    norms = np.maximum(np.hypot(u[:knots], u[knots:]), 1.0)
    return np.concatenate([u[:knots] / norms, u[knots:] / norms])


def feasible_starts(evaluator: Evaluator, first: np.ndarray, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The first start, then random loads of the bounds and rig limits inside the model, at half their size
    (tried until ``count`` are found)."""
    starts = [first] if math.isfinite(evaluator.value(first)) else []
    tries = 0
    while len(starts) < count and tries < 50 * count:
        tries += 1
        u = random_loads(evaluator.spec, 1, rng)[0] * 0.5
        if math.isfinite(evaluator.value(u)):
            starts.append(u)
    return starts


def design(params: Parameters, spec: DesignSpec, out: str | Path, *, method: str = DEFAULT_METHOD,
           plots: bool = True, report: Callable[[str], None] = print, fmt: str = "png") -> dict[str, Any]:
    """Design a load, as ``kneedae design`` does; write ``load.csv``, ``design.json`` and ``design.png`` to ``out``.

    Parameters
    ----------
    params : Parameters
        The case whose load is designed (its ``load`` is replaced by the designed table).
    spec : DesignSpec
        The bounds (knots, duration, peak; a rig's max_rate, zero_ends, direction) and the goal: ``identify``
        (keys whose Fisher information is maximised by ``criterion`` from ``columns`` and their noise
        ``std``), or ``objective`` (a column whose peak is maximised, or minimised with ``sense`` -1).
    out : str or Path
        The folder written into.
    method : str, default "generalized-alpha"
        The one-step method of the design's runs.
    plots : bool, default True
        Draw ``design.png``.
    report : callable, default print
        Where the progress lines go.
    fmt : {"png", "svg", "pdf"}, default "png"
        The figure's file format (``design.svg``).

    Returns
    -------
    dict
        ``design.json``'s content.

    Raises
    ------
    OptionError
        A spec that cannot be designed, or an unknown ``fmt`` (checked before any work).
    DesignError
        No load of the bounds keeps the model valid.
    """
    from .style import check_format

    clock = time.perf_counter()
    check_spec(params, get_model(params), spec)
    check_format(fmt)  # before the work, not at the figure after it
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
    rows = table_rows(spec, best.u)
    doc: dict[str, Any] = {
        "goal": "identify" if spec.identify else ("maximise" if spec.sense > 0 else "minimise"),
        "method": method,
        "quantity": quantity(spec),
        "bounds": {"knots": spec.knots, "duration": spec.duration, "peak": spec.peak,
                   "knot_times": [float(t) for t in knot_times(spec)],
                   "max_rate": spec.max_rate, "zero_ends": spec.zero_ends,
                   "direction_range_deg": None if spec.direction is None else list(spec.direction)},
        "limits_met": limits_met(spec, rows),
        # A start's value: the criterion, or the column's peak under the load it ended on.
        "starts": [{"start": r.start, "value": shown(r.value), "status": r.status, "evaluations": r.evaluations,
                    "agrees_with_best": a} for r, a in zip(results, agree)],
        "starts_agreeing": int(sum(agree)),
        "agreement_tolerance": tolerance,
    }
    preset_curves = None
    if spec.identify:
        preset_curves = _identification(params, spec, method, evaluator, best, doc, report)
    else:
        _objective(params, spec, evaluator, best, rows, doc, report)
    report(f"starts: {sum(agree)} of {len(results)} agree with the best; {doc['quantity']} where each ended: "
           f"{', '.join(f'{shown(v):.6g}' for v in values)}")
    report(_limits_line(spec, doc["limits_met"]))
    doc["evaluations"] = {"marches": evaluator.evaluations, "gradients": evaluator.gradients}
    doc["seconds"] = time.perf_counter() - clock
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    write_table(str(folder / "load.csv"), rows)
    if plots:
        _figure(evaluator, params, spec, method, best.u, folder / "design.png", preset_curves, fmt)
    (folder / "design.json").write_text(json.dumps(_plain(doc), indent=2) + "\n")
    return doc


def _identification(params: Parameters, spec: DesignSpec, method: str, evaluator: Evaluator, best: StartResult,
                    doc: dict[str, Any], report: Callable[[str], None]) -> Any:
    """``doc``'s part of an identification design (the criterion, the standard errors under the preset's load and
    the design's, the random search of a rig's limits), its lines reported; the preset's curves for the figure."""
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
        "standard_errors_assume": assumptions(spec, [float(v) for v in evaluator.sigma]),
    })
    se = doc["standard_errors"]
    for key in spec.identify:
        unit = _key_unit(params, key)
        if se["preset"] is None:
            report(f"{key}: expected standard error {se['design'][key]:.4g}{unit} under the design (the preset's "
                   "load leaves the model, so it has none)")
            continue
        report(f"{key}: expected standard error {se['preset'][key]:.4g}{unit} under the preset's load, "
               f"{se['design'][key]:.4g}{unit} under the design ({se['preset'][key] / se['design'][key]:.3g}x "
               "tighter)")
    report(f"  assuming {doc['standard_errors_assume']}")
    if spec.constrained:
        sample = random_loads(spec, RANDOM_INFORMATION_LOADS, np.random.default_rng(spec.seed + 1))
        finite = [v for v in (evaluator.value(u) for u in sample) if math.isfinite(v)]
        best_random = max(finite) if finite else None
        doc["random_search"] = {"loads": RANDOM_INFORMATION_LOADS, "inside_model": len(finite),
                                "best": best_random, "seed": spec.seed + 1,
                                "beaten": bool(best_random is None or best.value > best_random)}
        report(f"{doc['quantity']}: design {best.value:.6g}, preset's load "
               f"{_shown(doc['value_under_preset'])}, best of {RANDOM_INFORMATION_LOADS} random loads of the same "
               f"limits ({len(finite)} inside the model) {_shown(best_random)}"
               + ("" if doc["random_search"]["beaten"] else ": the design does not beat it"))
    return preset_curves


def _objective(params: Parameters, spec: DesignSpec, evaluator: Evaluator, best: StartResult,
               rows: list[list[float]], doc: dict[str, Any], report: Callable[[str], None]) -> None:
    """``doc``'s part of a design for a column's peak (confirmed by IDAS, against random loads and the preset's), its
    line reported."""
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
    unit = doc["quantity"][doc["quantity"].rfind("(") + 1:-1]
    report(f"{doc['goal']} peak of {column}: {confirmed['idas']:.8g} {unit} (IDAS rtol {confirmed['rtol']:g}, "
           f"{confirmed['idas_converged']:.2g} relative from rtol {10 * confirmed['rtol']:g}; the design's march "
           f"{best.value * spec.sense:.8g}, {confirmed['relative']:.2g} relative); best of {RANDOM_LOADS} random "
           f"loads{' of the same limits' if spec.constrained else ''} ({len(finite)} inside the model): "
           f"{spec.sense * best_random:.6g}; under the preset's load "
           f"{preset_peak:.6g}")


def _shown(value: float | None) -> str:
    return "none (outside the model)" if value is None or not math.isfinite(value) else f"{value:.6g}"


def _key_unit(params: Parameters, key: str) -> str:
    from .style import _unit

    unit = _unit(key, params)
    return f" {unit}" if unit else ""


def _limits_line(spec: DesignSpec, met: dict[str, Any]) -> str:
    """The designed load's measured limits, in one line."""
    parts = [f"|F| at most {met['peak_N']:.4g} N (limit {spec.peak:g})"]
    parts.append(f"rate at most {met['max_rate_N_per_s']:.4g} N/s"
                 + (f" (limit {spec.max_rate:g})" if spec.max_rate is not None else ""))
    parts.append(f"ends {met['ends_N'][0]:.3g} and {met['ends_N'][1]:.3g} N")
    if spec.direction is not None and "angle_deg" in met:
        parts.append(f"angles {met['angle_deg'][0]:.1f} to {met['angle_deg'][1]:.1f} deg "
                     f"(range {spec.direction[0]:g}:{spec.direction[1]:g})")
    return "designed load: " + ", ".join(parts)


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
    free = free_parameters(params, model, spec.identify, given="identify")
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
    march = simulate(table, refine=False)  # the design's march, on its own grid
    a, b, c = (float(np.max(s[column])) for s in (tight, loose, march))
    scale = max(abs(a), 1e-300)
    return {"idas": a, "march": c, "rtol": rtol, "relative": abs(a - c) / scale, "idas_converged": abs(a - b) / scale}


def _figure(evaluator: Evaluator, params: Parameters, spec: DesignSpec, method: str, u: np.ndarray,
            path: Path, preset_dy: np.ndarray | None = None, fmt: str | None = None) -> None:
    from .style import figure_axes, save_figure  # a figure of its own: the user's matplotlib backend stays

    rows = np.array(table_rows(spec, u))
    fig, (ax1, ax2) = figure_axes(None, (2,), (7, 6.5), nrows=2, ncols=1, sharex=True)
    ax1.plot(rows[:, 0], rows[:, 1], "o-", label="designed fx")
    ax1.plot(rows[:, 0], rows[:, 2], "s-", label="designed fy")
    ax1.plot(rows[:, 0], np.hypot(rows[:, 1], rows[:, 2]), "k:", label="designed |F|")
    preset_run = simulate(params, method=method, refine=False)
    ax1.plot(preset_run.t, preset_run["load"], color="0.6", label=f"preset's load |F| ({params['load.shape']})")
    ax1.set_ylabel("force (N)")
    limits = [f"|F| <= {spec.peak:g} N"]
    if spec.max_rate is not None:
        limits.append(f"rate <= {spec.max_rate:g} N/s")
    if spec.zero_ends:
        limits.append("0 at both ends")
    if spec.direction is not None:
        limits.append(f"angle in [{spec.direction[0]:g}, {spec.direction[1]:g}] deg")
    ax1.set_title(f"designed load: {spec.knots} knots, {', '.join(limits)}", fontsize=9)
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
        run = simulate(params.updated({"load.shape": "table", "load.table": rows.tolist()}), method=method,
                       refine=False)
        ax2.plot(run.t, run[spec.objective or ""], label=f"{spec.objective} under the design")
        ax2.plot(preset_run.t, preset_run[spec.objective or ""], color="0.6", label=f"{spec.objective}, preset's load")
        ax2.set_ylabel(f"{spec.objective} (N)")
        ax2.set_title(f"{spec.objective} under the designed and the preset's load")
    ax2.set_xlabel("time (s)")
    ax2.legend(fontsize=7)
    save_figure(fig, path, fmt, dpi=110)
