"""Static equilibrium of the tibia, from the model's own Functions (docs/model.md#static-equilibrium).

At rest (v = 0) the model's generalized force, plus an applied drawer force F along the tibial plateau and a
holding moment M, must vanish, and the contact equations must hold. Two problems are built, once per model
(:meth:`KneeModel.artifact`), each as one CasADi Newton rootfinder:

- *held flexion*: alpha given; unknowns x0, y0, xc, xc', N, M (the holding moment that keeps the flexion);
- *free flexion*: M given; unknowns x0, y0, alpha, xc, xc', N (where the knee rests under a given moment).

Rows: the model's ``constraints`` (3 under rigid contact; 2 closest-point conditions and the ``force_law``
under compliant contact) and the three equations of static equilibrium. Friction is zero at rest under the
model's regularised law (F_f = -mu N tanh(v_s / v_eps) vanishes at v_s = 0), so a static test has none: static
friction is indeterminate, and the regularised law does not model sticking. The model's own pulse load is off
(its Functions are evaluated at :data:`REST_TIME`, before any load starts); gravity, if set, acts.

Conventions (docs/clinical-tests.md#conventions): the drawer force acts at the tibial reference point, the
point x' = 0 of the tibial profile, along the tibia's X' axis, which points anteriorly (+X points posteriorly:
flexion sends the shank towards +X). F > 0 is an anterior drawer. The holding moment is a couple on the tibia,
counter-clockwise positive as every moment of the model.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..errors import KneedaeError, ParameterError
from ..model import KneeModel
from ..parameters import Parameters
from ..schema import FLEXION_LIMIT, ligament_ends
from ..text import count

#: The time at which the model's Functions are evaluated in a static problem: before its load starts.
REST_TIME = -1.0
#: The largest equilibrium residual accepted (m, rad, N, N m): each solved point is checked against it.
RESIDUAL_TOLERANCE = 1e-9
#: Load (flexion) step halvings tried where Newton fails, before the curve stops.
MAX_HALVINGS = 12


class StaticError(KneedaeError, RuntimeError):
    """A static curve that could not go on: lift-off, a contact point off its profile, no equilibrium.

    Attributes
    ----------
    quantity : str
        What the curve was ramping: ``"force"`` (N, a drawer curve) or ``"flexion"`` (deg).
    at : float
        The value of that quantity at which it happened (located by bisection to 1e-6 of the step for an event).
    cause : str
        ``lift-off`` (``contact-loss`` under compliant contact), ``domain`` or ``no-equilibrium``.
    detail : str
        The explanation (the model's event text).
    curve : Curve or None
        The points solved before it.
    """

    def __init__(self, quantity: str, at: float, cause: str, detail: str, flexion_deg: float | None = None,
                 curve: Curve | None = None):
        self.quantity, self.at, self.cause, self.detail, self.flexion_deg = quantity, at, cause, detail, flexion_deg
        self.curve = curve
        where = (f"drawer force {at:.6g} N at {flexion_deg:g} deg of flexion" if quantity == "force"
                 else f"flexion {at:.6g} deg")
        super().__init__(f"at {where}: {cause}: {detail}")


@dataclass(frozen=True)
class StaticPoint:
    """One equilibrium: the pose, the contact, the holding moment and the residual of its equations."""

    flexion_deg: float
    force: float  # drawer force, N, > 0 anterior
    q: np.ndarray
    s: np.ndarray
    N: float
    moment: float  # holding moment, N m
    residual: float  # max |row| of the equilibrium equations at the solution
    y: np.ndarray  # the model's outputs (KneeModel.output_names) there


@dataclass
class Curve:
    """The points of a continuation, in the order solved."""

    points: list[StaticPoint] = field(default_factory=list)
    stop: StaticError | None = None


def tibiofemoral(params: Parameters) -> Parameters:
    """The tibiofemoral part of ``params``, the two-body knee a static test holds: without its ``[patella]`` table,
    the muscles that pull the patella (``body = "patella"``) and the ligaments with an end on it; ``params`` itself
    when it has no patella.

    A static test is of the passive knee, the quadriceps relaxed: with the patella and its tendon left out, what
    remains is the tibia on the femur under its ligaments (and the muscles on the tibia, at their tone). The
    tibia's initial pose, and so the ligaments' reference lengths, are those of the whole set (the patella is
    placed on the tibia's initial pose, docs/model.md#the-patella; under a compliant
    tibiofemoral law the two-body part is pressed in without the tendon's pull: 0.117 mm against the whole
    set's 0.193 mm with the patella preset's numbers)."""
    if not params.has_patella:
        return params
    data = params.data
    del data["patella"]
    muscles = data.get("muscles", {})
    for name in [m for m in muscles if muscles[m].get("body") == "patella"]:
        del muscles[name]
    if "muscles" in data and not muscles:
        del data["muscles"]
    for name in ligaments_on_patella(params):
        del data["ligaments"][name]
    return Parameters(data)


def ligaments_on_patella(params: Parameters) -> list[str]:
    """The ligaments of ``params`` with an end on the patella (docs/model.md#ligaments)."""
    return [m for m in params.ligament_names if "patella" in ligament_ends(params[f"ligaments.{m}"])]


#: A ligament strain beyond which a static test's point is no intact knee's: cadaver knees' ACLs rupture at about 10 to
#: 18 % strain (median and interquartile range before failure, Bates et al. 2019, Am J Sports Med 47:2143).
STRAIN_LIMIT = 0.15


def overstrained(ligaments: Sequence[str], points: Sequence[tuple[float, str, Mapping[str, tuple[float, float]]]]
                 ) -> list[str]:
    """One line for each of ``ligaments`` whose strain exceeds :data:`STRAIN_LIMIT` at some of ``points`` (each the
    flexion, how it is loaded, and every ligament's strain and force there): its largest, with the force, the flexion
    and the load; a test's result stays what it computed, but not a knee's that would hold."""
    out = []
    for m in ligaments:
        worst = max(points, key=lambda pt: pt[2][m][0], default=None)
        if worst is None or not worst[2][m][0] > STRAIN_LIMIT:
            continue
        flexion, load, values = worst
        strain, force = values[m]
        out.append(f"ligament {m} at {100 * strain:.3g} % strain ({force:.4g} N) at {flexion:.4g} deg {load}: beyond "
                   f"{100 * STRAIN_LIMIT:g} %, where knee ligaments rupture (the ACL at about 10 to 18 %, Bates et "
                   "al. 2019), so no real knee holds this point; the model's ligaments are not meant for it")
    return out


def contraction(params: Parameters, muscle: str) -> str | None:
    """The key of a muscle's force that changes with time (a static test holds its tone alone):
    ``muscles.<name>.table`` with a force above 0, ``muscles.<name>.peak`` of a pulse above 0; None for neither."""
    if params[f"muscles.{muscle}.shape"] == "table":
        moving = any(force != 0 for force in params[f"muscles.{muscle}.table.force"])
        return f"muscles.{muscle}.table" if moving else None
    return f"muscles.{muscle}.peak" if params[f"muscles.{muscle}.peak"] != 0 else None


def flexion_span(flexions: Sequence[float]) -> str:
    """``N points from LO to HI deg`` (or ``no point``), as a result's repr gives its points."""
    if not flexions:
        return "no point"
    return f"{count(len(flexions), 'point')} from {min(flexions):g} to {max(flexions):g} deg"


def left_out_of_static(params: Parameters) -> list[str]:
    """What of ``params`` :func:`tibiofemoral` leaves out: ``patella``, ``muscles.<name>`` of each muscle on the
    patella and ``ligaments.<name>`` of each ligament with an end on it (none without a patella)."""
    if not params.has_patella:
        return []
    return (["patella"] + [f"muscles.{m}" for m in params.muscle_names if params[f"muscles.{m}.body"] == "patella"]
            + [f"ligaments.{m}" for m in ligaments_on_patella(params)])


class StaticModel:
    """The static problems of one built model and one parameter set.

    Parameters
    ----------
    model : KneeModel
        A two-body model: for a set with a patella, that of its :func:`tibiofemoral` part.
    params : Parameters
        Its numbers; the ligaments' reference lengths are the model's (:meth:`KneeModel.start`): those of the
        initial pose, whatever flexion is tested.

    Raises
    ------
    ParameterError
        ``patella``: a set with a patella (give :func:`tibiofemoral` of it).
    """

    def __init__(self, model: KneeModel, params: Parameters, compression: float = 0.0):
        if params.has_patella:
            raise ParameterError("patella", "[patella]", "a static test holds the tibia on the femur (two bodies); "
                                 "give the set's tibiofemoral part, kneedae.clinical.static.tibiofemoral(params)")
        model.check(params)
        self.model, self.params, self.compression = model, params, float(compression)
        self.p = model.parameter_vector(params)
        q0, s0, self.l = model.start(params)
        self.q0, self.s0 = np.asarray(q0, float), np.asarray(s0, float)
        self.functions = model.artifact("static-equilibrium", lambda: _build(model))
        self._outputs = model.outputs

    # --- one point ----------------------------------------------------------------------------

    def held(self, flexion_deg: float, force: float, guess: np.ndarray) -> tuple[np.ndarray, float]:
        """The unknowns (x0, y0, xc, xc', N, M) at a held flexion under a drawer force, from ``guess``;
        with the largest |row| of the equations there (Newton's answer is judged by it)."""
        par = np.r_[_alpha(flexion_deg), force, self.compression, self.p, self.l]
        z = np.array(self.functions.held_solve(guess, par)).ravel()
        return z, float(np.max(np.abs(np.array(self.functions.held(z, par)))))

    def free(self, moment: float, force: float, guess: np.ndarray) -> tuple[np.ndarray, float]:
        """The unknowns (x0, y0, alpha, xc, xc', N) under a holding moment and drawer force, from ``guess``."""
        par = np.r_[moment, force, self.compression, self.p, self.l]
        z = np.array(self.functions.free_solve(guess, par)).ravel()
        return z, float(np.max(np.abs(np.array(self.functions.free(z, par)))))

    def point(self, flexion_deg: float, force: float, z: np.ndarray, residual: float) -> StaticPoint:
        """The :class:`StaticPoint` of held-flexion unknowns ``z``."""
        q = np.r_[z[0], z[1], _alpha(flexion_deg)]
        s = z[2:4].copy()
        y = np.array(self._outputs(q, s, z[4], np.zeros(3), REST_TIME, self.p, self.l)).ravel()
        return StaticPoint(flexion_deg, force, q, s, float(z[4]), float(z[5]), residual, y)

    def indicators(self, z: np.ndarray, flexion_deg: float) -> np.ndarray:
        """The model's event indicators (positive while it holds) at held-flexion unknowns ``z``."""
        q = np.r_[z[0], z[1], _alpha(flexion_deg)]
        return np.array(self.model.event_indicators(q, z[2:4], z[4], REST_TIME, self.p)).ravel()

    def event(self, g: np.ndarray) -> tuple[str, str] | None:
        """(cause, detail) of the first event whose indicator is not positive, or None. Under compliant contact
        the bones parting (``contact-loss``) ends a static curve too: a tibia out of contact has no equilibrium
        (re-contact, a rising crossing, is not a state)."""
        for value, ev in zip(g, self.model.events):
            if (ev.terminal or ev.cause == "contact-loss") and not value > 0:
                return ev.cause, ev.describe(self.params)
        return None

    # --- where the knee rests ------------------------------------------------------------------

    def rest(self, moment: float = 0.0) -> StaticPoint:
        """The equilibrium with no drawer force under the holding moment ``moment`` (0: the flexion at which the
        unloaded knee rests). Continued from the initial pose: the held-flexion equilibrium there, then the
        free-flexion one as the moment goes from the one that holds it to ``moment``, each step from the last
        (halved where Newton fails). Raises :class:`StaticError` where no equilibrium or an event is met."""
        flexion0 = math.degrees(math.pi - self.q0[2])
        z, residual = self.held(flexion0, 0.0, np.r_[self.q0[:2], self.s0, self._initial_force(), 0.0])
        if not residual <= RESIDUAL_TOLERANCE:
            raise StaticError("flexion", flexion0, "no-equilibrium",
                              "no equilibrium found at the initial flexion with no drawer force")
        found = self.event(self.indicators(z, flexion0))
        if found is not None:
            raise StaticError("flexion", flexion0, *found)
        m_from = float(z[5])
        free = np.r_[z[0], z[1], self.q0[2], z[2:5]]
        done, step = 0.0, 1.0  # the fraction of the way from m_from to moment
        while done < 1.0:
            target = min(1.0, done + step)
            m_try = m_from + target * (moment - m_from)
            trial, residual = self.free(m_try, 0.0, free)
            if residual <= RESIDUAL_TOLERANCE and np.all(np.isfinite(trial)):
                flexion = math.degrees(math.pi - trial[2])
                found = self.event(self.indicators(np.r_[trial[:2], trial[3:6]], flexion))
                if found is not None:
                    raise StaticError("flexion", flexion, *found)
                free, done, step = trial, target, min(1.0, 2 * step)
                continue
            step /= 2
            if step < 2.0**-MAX_HALVINGS:
                raise StaticError("flexion", math.degrees(math.pi - free[2]), "no-equilibrium",
                                  f"no equilibrium under a holding moment of {m_try:g} N m, continued from the "
                                  "initial pose")
        flexion = math.degrees(math.pi - free[2])
        return self.point(flexion, 0.0, np.r_[free[:2], free[3:6], moment], residual)

    def _initial_force(self) -> float:
        a = self.model.initial_state(self.params)
        return float(a.N) if a.N > 0 else 1.0

    # --- continuations --------------------------------------------------------------------------

    def passive_path(self, flexions: Sequence[float], start: StaticPoint | None = None) -> Curve:
        """Held-flexion equilibria with no load at ``flexions`` (monotonic, from near ``start``, default
        :meth:`rest`), each from the last; stops at an event with the flexion where it happened."""
        start = self.rest() if start is None else start
        return self._march("flexion", list(flexions), start, flexion_deg=None)

    def drawer(self, flexion_deg: float, forces: Sequence[float], start: StaticPoint) -> Curve:
        """Equilibria at a held flexion under the drawer ``forces`` (monotonic, from ``start``'s force)."""
        return self._march("force", list(forces), start, flexion_deg=flexion_deg)

    def _march(self, quantity: str, targets: list[float], start: StaticPoint, flexion_deg: float | None) -> Curve:
        """Each target from the last point solved (a secant predictor from the two before); a step Newton cannot
        take is halved, up to :data:`MAX_HALVINGS` times; an event ends the curve at the value it was located at."""
        curve = Curve()
        last, prev = start, None
        for target in targets:
            pending = [target]
            while pending:
                x_try = pending[-1]
                if x_try == self._value(quantity, last):
                    pending.pop()
                    continue
                guess = _unknowns(last)
                if prev is not None and self._value(quantity, last) != self._value(quantity, prev):
                    slope = (guess - _unknowns(prev)) / (self._value(quantity, last) - self._value(quantity, prev))
                    guess = guess + slope * (x_try - self._value(quantity, last))
                solved = self._solve(quantity, flexion_deg, x_try, guess)
                if solved is None:
                    if len(pending) > MAX_HALVINGS:
                        curve.stop = StaticError(quantity, x_try, "no-equilibrium",
                                                 "Newton found no equilibrium within the residual tolerance "
                                                 f"{RESIDUAL_TOLERANCE:g} (the step halved {MAX_HALVINGS} times)",
                                                 flexion_deg=flexion_deg, curve=curve)
                        return curve
                    pending.append(0.5 * (self._value(quantity, last) + x_try))
                    continue
                z, residual = solved
                flex = flexion_deg if quantity == "force" and flexion_deg is not None else x_try
                found = self.event(self.indicators(z, flex))
                if found is not None:
                    at = self._locate(quantity, flexion_deg, self._value(quantity, last), x_try, _unknowns(last))
                    curve.stop = StaticError(quantity, at, *found, flexion_deg=flexion_deg, curve=curve)
                    return curve
                prev, last = last, self.point(flex, x_try if quantity == "force" else 0.0, z, residual)
                pending.pop()
            curve.points.append(last)
        return curve

    @staticmethod
    def _value(quantity: str, pt: StaticPoint) -> float:
        return pt.force if quantity == "force" else pt.flexion_deg

    def _solve(self, quantity: str, flexion_deg: float | None, x: float,
               guess: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The held-flexion unknowns at the ramped value ``x``, or None where Newton did not reach the residual
        tolerance (the rootfinder does not raise: its answer is judged by its residual, every time)."""
        z, residual = (self.held(flexion_deg, x, guess) if quantity == "force" and flexion_deg is not None
                       else self.held(x, 0.0, guess))
        if not (residual <= RESIDUAL_TOLERANCE and np.all(np.isfinite(z))):
            return None
        return z, residual

    def _locate(self, quantity: str, flexion_deg: float | None, good: float, bad: float,
                z_good: np.ndarray) -> float:
        """The ramped value where an event's indicator reaches zero, by bisection between ``good`` (no event) and
        ``bad`` to 1e-6 of their distance."""
        z, width = z_good, abs(bad - good)
        while abs(bad - good) > 1e-6 * width:
            mid = 0.5 * (good + bad)
            solved = self._solve(quantity, flexion_deg, mid, z)
            flex = flexion_deg if quantity == "force" and flexion_deg is not None else mid
            if solved is not None and self.event(self.indicators(solved[0], flex)) is None:
                good, z = mid, solved[0]
            else:
                bad = mid
        return 0.5 * (good + bad)


def check_flexion(name: str, value: Any) -> float:
    """``value`` as a flexion a test may hold (a finite number of degrees within :data:`FLEXION_LIMIT`), else a
    :class:`ParameterError` naming ``name`` and the value."""
    flexion = float(value) if isinstance(value, numbers.Real) and not isinstance(value, bool) else math.nan
    if not (math.isfinite(flexion) and -FLEXION_LIMIT <= flexion <= FLEXION_LIMIT):
        raise ParameterError(name, value, f"expected a flexion in [-{FLEXION_LIMIT:g}, {FLEXION_LIMIT:g}] deg")
    return flexion


def check_flexions(values: Any) -> list[float]:
    """A sequence of flexions, each as :func:`check_flexion`; a single number or a string is not one."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence | np.ndarray):
        raise ParameterError("flexions", values, "expected a sequence of flexions (deg), e.g. [0, 20, 90]")
    return [check_flexion("flexion", x) for x in values]


def check_range(lower: Any, upper: Any, step: Any) -> tuple[float, float, float]:
    """A test's flexion range and step checked: flexions as :func:`check_flexion`, lower < upper, a positive finite
    step (deg)."""
    lower, upper = check_flexion("lower flexion", lower), check_flexion("upper flexion", upper)
    if not lower < upper:
        raise ParameterError("flexion range", f"{lower:g}:{upper:g}", "expected lower < upper (deg)")
    given = step
    step = float(step) if isinstance(step, numbers.Real) and not isinstance(step, bool) else math.nan
    if not (math.isfinite(step) and step > 0):
        raise ParameterError("step", given, "the flexion step must be a positive finite number (deg)")
    return lower, upper, step


def flexion_grid(lower: float, upper: float, step: float) -> np.ndarray:
    """The flexions a curve reports: every ``step`` deg from ``lower``, and ``upper``."""
    grid = lower + step * np.arange(int(math.floor((upper - lower) / step + 1e-9)) + 1)
    return grid if upper - grid[-1] <= 1e-9 else np.append(grid, upper)


def _unknowns(pt: StaticPoint) -> np.ndarray:
    return np.r_[pt.q[:2], pt.s, pt.N, pt.moment]


def _alpha(flexion_deg: float) -> float:
    return math.pi - math.radians(flexion_deg)


@dataclass(frozen=True)
class _Functions:
    held: ca.Function  # (z, [alpha, F, p, l]) -> residual rows
    held_solve: ca.Function  # (guess, par) -> z
    free: ca.Function
    free_solve: ca.Function


def _rows(model: KneeModel, q, s, N, M, F, C, p, l) -> Any:  # noqa: E741
    """The static equations: the contact rows, then force and moment balance with the drawer force F along X'
    and the compression C along Y' (towards the knee), both at the tibial reference point, and the holding
    moment M."""
    zero3 = ca.DM.zeros(3)
    alpha = q[2]
    Q = model.generalized_force(q, zero3, s, N, REST_TIME, p, l)
    axis = ca.vertcat(ca.cos(alpha), ca.sin(alpha))  # the tibia's X' in the fixed frame: anterior
    rot = ca.vertcat(ca.horzcat(ca.cos(alpha), -ca.sin(alpha)), ca.horzcat(ca.sin(alpha), ca.cos(alpha)))
    arm = rot @ ca.vertcat(0, model.tibia_profile(0, p))  # the tibial reference point, from the centre of mass
    force = F * axis + C * ca.vertcat(-ca.sin(alpha), ca.cos(alpha))
    moment = arm[0] * force[1] - arm[1] * force[0]
    balance = ca.vertcat(Q[0] + force[0], Q[1] + force[1], Q[2] + moment + M)
    return ca.vertcat(model.constraints(q, s, p), model.force_law(q, zero3, s, N, p), balance)


def _build(model: KneeModel) -> _Functions:
    n_p, n_l = len(model.parameter_keys), len(model.ligaments)
    p, l = ca.SX.sym("p", n_p), ca.SX.sym("l", n_l)  # noqa: E741
    z = ca.SX.sym("z", 6)
    F, C, alpha, M = ca.SX.sym("F"), ca.SX.sym("C"), ca.SX.sym("alpha"), ca.SX.sym("M")
    opts = {"error_on_fail": False, "abstol": 1e-11, "abstolStep": 1e-15, "max_iter": 30,
            "show_eval_warnings": False}

    q = ca.vertcat(z[0], z[1], alpha)
    held = ca.Function("static_held", [z, ca.vertcat(alpha, F, C, p, l)],
                       [_rows(model, q, z[2:4], z[4], z[5], F, C, p, l)], ["z", "par"], ["r"])
    qf = z[0:3]
    free = ca.Function("static_free", [z, ca.vertcat(M, F, C, p, l)],
                       [_rows(model, qf, z[3:5], z[5], M, F, C, p, l)], ["z", "par"], ["r"])
    return _Functions(held=held, held_solve=ca.rootfinder("static_held_solve", "newton", held, opts),
                      free=free, free_solve=ca.rootfinder("static_free_solve", "newton", free, opts))
