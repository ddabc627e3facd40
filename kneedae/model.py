"""The knee model (docs/model.md), written once as CasADi expressions.

Notation (docs/model.md#the-six-unknowns): the tibia's pose is ``q = (x0, y0, alpha)`` (centre of mass in the
fixed femoral frame, rotation of the tibial frame); ``s = (xc, xc')`` are the contact point's
abscissae on the femoral profile (fixed frame) and on the tibial profile (tibial frame); ``N`` is
the contact force magnitude (> 0 in compression). Velocities are ``v = dq/dt`` and ``w = ds/dt``,
accelerations ``a`` and ``b``.

Everything numeric enters as the parameter vector ``p`` (see :attr:`KneeModel.parameter_keys`)
and the ligament reference lengths ``l``, so one built model serves every numeric variant of a
parameter set with the same structure (profile degrees, ligament names, load shape). Solvers,
fitting and studies call the Functions built here; none of them restates the physics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, TypeVar

import casadi as ca
import numpy as np

from . import contact, ligaments
from .bounded import BoundedCache
from .codegen import Libraries, default_libraries
from .errors import ParameterError
from .loads import TABLE_COLUMNS
from .parameters import Parameters
from .schema import ligament_ends, model_keys
from .symbols import ParameterReader as _Symbols

#: The columns of ``trajectory.csv`` before the per-ligament ones, in order.
BASE_COLUMNS = (
    "flexion_deg",
    "alpha",
    "x0",
    "y0",
    "xc",
    "xc_tibia",
    "contact_force",
    "friction_force",
    "slip_velocity",
    "load",
)
#: Further outputs kept in a Solution but not written to the CSV.
ENERGY_COLUMNS = ("kinetic_energy", "strain_energy", "potential_energy", "load_power", "friction_power")
CONSTRAINT_COLUMNS = ("constraint_x", "constraint_y", "constraint_tangent")
#: Outputs after the constraints: the penetration of the profiles and its rate (written to the CSV under a
#: compliant contact law), and the power of the contact's and the ligaments' damping; then ``strain_<name>``
#: per ligament (written to the CSV when a ligament follows the Blankevoort law).
CONTACT_COLUMNS = ("penetration", "penetration_rate")
DAMPING_COLUMNS = ("damping_power",)
#: The elastic energy of the contact law (the cartilage's, zero for rigid contact; part of ``strain_energy``).
CONTACT_ENERGY_COLUMNS = ("contact_energy",)
#: The optional columns of ``trajectory.csv`` (``kneedae simulate --columns``; :meth:`Solution.to_pandas`):
#: the velocities, and the energies and works of docs/model.md#energy-balance, from the model's outputs.
VELOCITY_COLUMNS = ("vx0", "vy0", "valpha")
ENERGY_TABLE_COLUMNS = ("kinetic_energy", "ligament_energy", "contact_energy", "gravity_energy", "load_work",
                        "friction_work", "damping_work", "energy_balance")

#: The patella's columns (docs/model.md#the-patella), after the muscles' under a ``[patella]`` table: its pose and
#: patellar flexion (-beta, deg), the patellofemoral contact (abscissae, force, point), the patellar tendon (force,
#: length, angle to the tibial long axis, > 0 leaning anteriorly going up; moment arm about the tibiofemoral contact
#: point, > 0 extending), the quadriceps force (the muscles on the patella) and the tendon-to-quadriceps force ratio,
#: then the patellofemoral constraints and the tendon's.
PATELLA_COLUMNS = ("xp", "yp", "beta", "patellar_flexion_deg", "trochlea_abscissa", "patella_abscissa",
                   "pf_contact_force", "pf_contact_x", "pf_contact_y", "tendon_force", "tendon_length",
                   "tendon_angle_deg", "moment_arm_mm", "quadriceps_force", "tendon_ratio",
                   "constraint_pf_x", "constraint_pf_y", "constraint_pf_tangent", "constraint_tendon")
#: The patella's columns of ``trajectory.csv`` (its constraint residuals are kept in a Solution only).
PATELLA_TRAJECTORY_COLUMNS = tuple(c for c in PATELLA_COLUMNS if not c.startswith("constraint_"))
PATELLA_CONSTRAINT_COLUMNS = tuple(c for c in PATELLA_COLUMNS if c.startswith("constraint_"))
#: Under a compliant patellofemoral law (``patella.contact_law``), after the patella's columns: the penetration of
#: the trochlea's and the patella's profiles and its rate (written to the CSV).
PF_CONTACT_COLUMNS = ("pf_penetration", "pf_penetration_rate")

#: The ends of the paper's ligaments (:attr:`Structure.ends`).
FEMUR_TIBIA = ("tibia", "femur")

#: Solver-derived objects kept per model (see :meth:`KneeModel.artifact`).
MAX_ARTIFACTS = 32
T = TypeVar("T")

ENGIN_EXPONENT = 4.73  # s(tau) = exp(-4.73 tau^2) sin(pi tau): docs/model.md#pulse-exponent-and-peak


def _engin_peak() -> float:
    """Maximum of exp(-c tau^2) sin(pi tau) on [0, 1], located from s'(tau) = 0 by Newton."""

    def ds(tau: float) -> float:  # s'(tau) exp(c tau^2)
        return math.pi * math.cos(math.pi * tau) - 2 * ENGIN_EXPONENT * tau * math.sin(math.pi * tau)

    tau = 0.3
    for _ in range(50):
        d2 = -(math.pi**2) * math.sin(math.pi * tau) - 2 * ENGIN_EXPONENT * (
            math.sin(math.pi * tau) + math.pi * tau * math.cos(math.pi * tau)
        )
        step = ds(tau) / d2
        tau -= step
        if abs(step) < 1e-15:
            break
    return math.exp(-ENGIN_EXPONENT * tau**2) * math.sin(math.pi * tau)


ENGIN_PEAK = _engin_peak()


@dataclass(frozen=True)
class Sizes:
    """The lengths of a model's unknowns: every solver reads them here, never counts them itself.

    ``q`` the pose coordinates (the tibia's x0, y0, alpha, then those of further moving bodies), ``s`` the contact
    abscissae (two per contact pair), ``N`` the multipliers (one contact force per pair, then the force of each
    length constraint). The constraints and a compliant contact's force law have ``s + N`` rows together.
    """

    q: int = 3
    s: int = 2
    N: int = 1

    @property
    def z(self) -> int:
        """The unknowns of a step: q, s and N."""
        return self.q + self.s + self.N

    @property
    def head(self) -> int:
        """The head of every one-step method's state: q, s, N, v and a."""
        return 3 * self.q + self.s + self.N


@dataclass(frozen=True)
class Structure:
    """What a built model depends on beyond numbers."""

    femur_degree: int
    tibia_degree: int
    ligaments: tuple[str, ...]
    load_shape: str
    contact_law: str = "rigid"
    ligament_laws: tuple[str, ...] = ()
    load_rows: int = 0  # the rows of a tabulated load (their numbers are in p)
    muscles: tuple[str, ...] = ()
    muscle_shapes: tuple[str, ...] = ()
    muscle_bodies: tuple[str, ...] = ()
    muscle_rows: tuple[int, ...] = ()  # the rows of each muscle's table, 0 for a pulse (their numbers are in p)
    #: The patella as a third body: its tendon's law ("" for the two-body knee) and the degrees of the trochlea's
    #: and the patella's profiles (docs/model.md#the-patella).
    patella: str = ""
    trochlea_degree: int = 0
    surface_degree: int = 0
    #: The patellofemoral contact's law (``patella.contact_law``; "rigid" for the two-body knee).
    patella_contact: str = "rigid"
    #: The two bodies each ligament joins (:func:`~kneedae.schema.ligament_ends`), given only when one is not from
    #: the tibia to the femur (empty for the paper's sets: every ligament is).
    ligament_ends: tuple[tuple[str, str], ...] = ()

    @classmethod
    def of(cls, params: Parameters) -> Structure:
        return params.derived("structure", lambda: cls._of(params))

    @classmethod
    def _of(cls, params: Parameters) -> Structure:
        names = tuple(params.ligament_names)
        ends = tuple(ligament_ends(params[f"ligaments.{m}"]) for m in names)
        return cls(
            femur_degree=len(params["femur.profile"]) - 1,
            tibia_degree=len(params["tibia.profile"]) - 1,
            ligaments=names,
            load_shape=params["load.shape"],
            contact_law=params["contact.law"],
            ligament_laws=tuple(params[f"ligaments.{m}.law"] for m in names),
            load_rows=len(params["load.table"]) if params["load.shape"] == "table" else 0,
            muscles=tuple(params.muscle_names),
            muscle_shapes=tuple(params[f"muscles.{m}.shape"] for m in params.muscle_names),
            muscle_bodies=tuple(params[f"muscles.{m}.body"] for m in params.muscle_names),
            muscle_rows=tuple(len(params[f"muscles.{m}.table"]) if params[f"muscles.{m}.shape"] == "table" else 0
                              for m in params.muscle_names),
            **_patella_structure(params),
            ligament_ends=ends if any(pair != FEMUR_TIBIA for pair in ends) else (),
        )

    @property
    def ends(self) -> tuple[tuple[str, str], ...]:
        """The two bodies each ligament joins, the moving one its force pulls first (:func:`~kneedae.schema.
        ligament_ends`): ``("tibia", "femur")``, ``("patella", "femur")`` or ``("tibia", "patella")``."""
        return self.ligament_ends or (FEMUR_TIBIA,) * len(self.ligaments)

    @property
    def compliant(self) -> bool:
        """Whether a contact pair is compliant (its force a law of its penetration: rows of :attr:`KneeModel.force_law`)
        rather than rigid: the tibiofemoral pair or, with the patella, the patellofemoral one."""
        return self.tibiofemoral_compliant or self.patellofemoral_compliant

    @property
    def tibiofemoral_compliant(self) -> bool:
        """Whether the tibiofemoral contact is compliant (``contact.law``)."""
        return self.contact_law != "rigid"

    @property
    def patellofemoral_compliant(self) -> bool:
        """Whether the patellofemoral contact is compliant (``patella.contact_law``)."""
        return bool(self.patella) and self.patella_contact != "rigid"

    @property
    def sizes(self) -> Sizes:
        """The lengths of the unknowns: the tibia's (3, 2, 1); with the patella its pose, the patellofemoral
        contact's abscissae and force, and an inextensible tendon's force."""
        if not self.patella:
            return Sizes()
        return Sizes(q=6, s=4, N=3 if self.patella == "inextensible" else 2)


def _patella_structure(params: Parameters) -> dict[str, Any]:
    if not params.has_patella:
        return {}
    return {"patella": params["patella.tendon_law"], "trochlea_degree": len(params["patella.trochlea"]) - 1,
            "surface_degree": len(params["patella.surface"]) - 1, "patella_contact": params["patella.contact_law"]}


def _vector(params: Parameters, keys: Sequence[str]) -> np.ndarray:
    """The numbers at parameter keys such as ``body.mass`` or ``ligaments.MC.tibia[1]``, each list read once."""
    lists: dict[str, Any] = {}
    out = []
    for key in keys:
        if key.endswith("]"):  # an entry of a vector, or of a tabulated load's column (load.table.fx[3])
            base, index = key[:-1].split("[")
            if base not in lists:
                lists[base] = params[base]
            out.append(float(lists[base][int(index)]))
        else:
            out.append(float(params[key]))
    return np.array(out)


@dataclass(frozen=True)
class Event:
    """A condition under which the model stops holding, as a zero crossing of an indicator.

    The model's ``event_indicators`` Function returns one indicator per event, positive while the
    model holds; the event occurs where it falls to zero (``direction`` -1: only falling crossings
    count). ``quantity`` names the output reported as the event's value.
    """

    name: str
    cause: str
    quantity: str
    detail: str
    direction: int = -1
    terminal: bool = True
    bounds: str | None = None  # the parameter key of the domain, for the detail's {lo} and {hi}

    def describe(self, params: Parameters) -> str:
        """The detail with the domain's bounds filled in."""
        if self.bounds is None:
            return self.detail
        lo, hi = params[self.bounds]
        return self.detail.format(lo=lo, hi=hi)


@dataclass(frozen=True)
class Discontinuity:
    """A time where the model's forcing jumps (``jump``) or only kinks, and what it is (``cause``)."""

    time: float
    jump: bool
    cause: str


_FEMUR_EXIT = "femoral contact point xc left the femur's domain [{lo}, {hi}]"
_TIBIA_EXIT = "tibial contact point xc' left the tibia's domain [{lo}, {hi}]"
#: The events of the rigid single-point contact model, in the order of ``event_indicators``.
EVENTS = (
    Event("lift-off", "lift-off", "contact_force",
          "contact force N <= 0: the bones separate, single-point contact no longer holds"),
    Event("femur-domain-lower", "domain", "xc", _FEMUR_EXIT, bounds="femur.domain"),
    Event("femur-domain-upper", "domain", "xc", _FEMUR_EXIT, bounds="femur.domain"),
    Event("tibia-domain-lower", "domain", "xc_tibia", _TIBIA_EXIT, bounds="tibia.domain"),
    Event("tibia-domain-upper", "domain", "xc_tibia", _TIBIA_EXIT, bounds="tibia.domain"),
)
#: The events of compliant contact, in the order of its ``event_indicators`` (delta, delta, the domains):
#: the bones parting and touching again are recorded and the run goes on; a domain exit still ends it.
COMPLIANT_EVENTS = (
    Event("contact-loss", "contact-loss", "penetration_rate",
          "penetration delta fell to 0: the bones part (value: d(delta)/dt, m/s)", terminal=False),
    Event("re-contact", "re-contact", "penetration_rate",
          "penetration delta rose through 0: the bones touch again (value: the approach speed, m/s)",
          direction=1, terminal=False),
    *EVENTS[1:],
)
_TROCHLEA_EXIT = "patellofemoral contact point left the trochlea's domain [{lo}, {hi}]"
_SURFACE_EXIT = "patellofemoral contact point left the patella's domain [{lo}, {hi}]"
#: The patella's events, after the tibiofemoral ones (docs/model.md#the-patella); the tendon's under an
#: inextensible tendon only.
PATELLA_EVENTS = (
    Event("pf-lift-off", "pf-lift-off", "pf_contact_force",
          "patellofemoral contact force <= 0: the patella leaves the trochlea"),
    Event("trochlea-domain-lower", "domain", "trochlea_abscissa", _TROCHLEA_EXIT, bounds="patella.trochlea_domain"),
    Event("trochlea-domain-upper", "domain", "trochlea_abscissa", _TROCHLEA_EXIT, bounds="patella.trochlea_domain"),
    Event("surface-domain-lower", "domain", "patella_abscissa", _SURFACE_EXIT, bounds="patella.surface_domain"),
    Event("surface-domain-upper", "domain", "patella_abscissa", _SURFACE_EXIT, bounds="patella.surface_domain"),
)
#: Under a compliant patellofemoral law, in place of ``pf-lift-off``: the patella parting from the trochlea and
#: touching it again, recorded as the run goes on (as the tibiofemoral contact-loss and re-contact).
PF_COMPLIANT_EVENTS = (
    Event("pf-contact-loss", "pf-contact-loss", "pf_penetration_rate",
          "patellofemoral penetration fell to 0: the patella leaves the trochlea (value: its rate, m/s)",
          terminal=False),
    Event("pf-re-contact", "pf-re-contact", "pf_penetration_rate",
          "patellofemoral penetration rose through 0: the patella touches the trochlea again (value: the approach "
          "speed, m/s)", direction=1, terminal=False),
    *PATELLA_EVENTS[1:],
)
TENDON_EVENT = Event("tendon-slack", "tendon-slack", "tendon_force",
                     "patellar tendon force <= 0: the inextensible tendon goes slack")
#: Last of the patella's events: nothing but its contact acts on it any more (the muscles on it pull 0 N, the tendon
#: is slack, gravity is off), a free body the trochlea carries by its motion alone, whose contact force is of the
#: order of its inertia (6e-5 N for the 100 N pull of the preset once released) and whose lift-off the methods
#: would decide on round-off (docs/model.md#the-patella).
FREE_PATELLA_EVENT = Event("patella-free", "patella-free", "pf_contact_force",
                           "the muscles on the patella pull 0 N and the patellar tendon is slack: the patella is a "
                           "free body, held on the trochlea by nothing but its motion (value: the patellofemoral "
                           "force, N)")


def _normal_law(law: str, key: Callable[[str], Any], delta: Any, rate: Any, closest: Any, q: Any, s: Any,
                curvature: Any) -> tuple[contact.Normal, Any]:
    """A compliant contact pair's normal force under ``law`` (``compliant`` or ``elastic-foundation``), from its
    penetration ``delta`` and rate ``rate``, the law's numbers read by ``key`` (``stiffness`` -> its key's entry of
    p), written once for every pair (docs/model.md#compliant-contact); and the elastic foundation's curvature force
    on the pair's pose ``q`` (None for the compliant law): k follows the contact point's relative ``curvature``, so
    the energy k(s) g(delta) has a part -g dk/ds ds/dq of its gradient besides the normal force, with ds/dq =
    -C_s^-1 C_q from the pair's closest-point conditions ``closest`` in its abscissae ``s``; without it the law would
    not conserve energy (docs/model.md#elastic-foundation)."""
    chi = contact.damping_factor(key("restitution"), key("impact_velocity"))
    if law == "compliant":
        return contact.hunt_crossley(key("stiffness"), key("exponent"), chi, delta, rate), None
    k = contact.foundation_stiffness(key("modulus"), key("poisson"), key("thickness"), key("width"), curvature)
    normal = contact.hunt_crossley(k, 1.5, chi, delta, rate)
    ds_dq = -ca.solve(ca.jacobian(closest, s), ca.jacobian(closest, q))
    return normal, -(normal.energy / k * ca.jacobian(k, s) @ ds_dq).T


def _signed_curvature(point: Any, u: Any) -> Any:
    """The signed curvature cross(r', r'') / |r'|^3 of the curve ``point``(u) (fixed frame): y'' / (1 + y'^2)^(3/2)
    of a profile y(u) in a turned frame, whatever its angle."""
    d1 = ca.jacobian(point, u)
    d2 = ca.jacobian(d1, u)
    return _cross(d1, d2) / ca.norm_2(d1) ** 3


def _polyval(coefficients, x):
    """Horner's rule; coefficients in increasing powers."""
    value = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        value = value * x + c
    return value


def _cross(r, f):
    return r[0] * f[1] - r[1] * f[0]


def _rotation(angle):
    """The rotation by ``angle`` (counter-clockwise), as a 2 x 2 matrix."""
    return ca.vertcat(ca.horzcat(ca.cos(angle), -ca.sin(angle)), ca.horzcat(ca.sin(angle), ca.cos(angle)))


class KneeModel:
    """The symbolic knee model for one parameter structure; its attributes below are CasADi Functions, built once.

    Parameters
    ----------
    params : Parameters
        Fixes the structure (profile degrees, ligaments, load shape); the numbers are inputs of
        every Function, filled by :meth:`parameter_vector` and :meth:`reference_lengths`.

    Attributes
    ----------
    constraints(q, s, p) -> C (3)
        Geometric compatibility (2) and the common tangent (1), docs/model.md#contact-constraints.
    mass(p) -> diag(M, M, I) as a 3-vector.
    generalized_force(q, v, s, N, t, p, l) -> Q (3)
        Sum of forces (x, y) and of moments about the centre of mass, docs/model.md#forces-on-the-tibia
        and docs/model.md#equations-of-motion.
    constraint_rates(q, s, v, w, a, b, p) -> (dC/dt, d2C/dt2)
    contact_rates(q, s, v, p) -> w
        The rates of the contact abscissae that go with the velocity ``v`` (dC/dt = 0).
    accelerations(q, s, v, w, t, p, l, omega) -> (a, b, N)
        The equations of motion with the constraints' second derivative (Baumgarte-stabilised with
        rate ``omega``; 0 gives the plain index-1 system), solved as the linear system they are.
    outputs(q, s, N, v, t, p, l) -> every column of :attr:`output_names`.
    initial_pose_residual(q, s, p, flexion_deg, tibia_contact) -> r (5)
        Zero at the initial pose of docs/model.md#initial-state (constraints, alpha, xc').
    strained_reference_lengths(q, p, initial_strain) -> l
        Ligament lengths at pose ``q`` divided by (1 + initial strain).
    slack_lengths(q, p, strains, forces, by_force) -> l
        Each ligament's slack length at pose ``q`` from its reference strain, or from the force it pulls
        with there where ``by_force`` is 1 (docs/model.md#the-blankevoort-law).
    force_law(q, v, s, N, p) -> r
        For each compliant pair N - law(delta, d(delta)/dt), the tibiofemoral first, then with the patella the
        patellofemoral one (Np; no rows under rigid contact), docs/model.md#compliant-contact. ``constraints`` then
        holds the pair's two closest-point conditions in place of its three.
    patellofemoral_rigid_rows(q, s, p) -> r, patellofemoral_penetration(q, s, p) -> delta_p
        With the patella: its rigid contact's constraints and the tendon's row (the start of a compliant
        patellofemoral placement); under a compliant patellofemoral law, its penetration.
    pressed_pose(q, s, delta, p) -> q, rest_gap_acceleration(q, s, p, l) -> M d2(delta)/dt2
        The compliant initial state's pose and its condition (docs/model.md#compliant-initial-state).
    events : tuple of Event
        The events of :attr:`event_indicators`, in its order (rigid: lift-off and the four domain exits;
        compliant: contact loss, re-contact, not terminal, and the domain exits).

    Geometry, for figures (the same expressions as the equations use):

    femur_profile(x, p), tibia_profile(x', p) -> y
        f1 (fixed frame) and f2 (tibial frame).
    to_fixed(q, rho') -> r
        A point given in the tibial frame, in the fixed frame: r0 + T(alpha) rho'.
    contact_geometry(q, s, p) -> (femoral_point, tibial_point, normal, tangent)
        The contact point on each profile (fixed frame) and the femur's unit normal (into the tibia)
        and tangent there.
    insertions(q, p) -> (first, second)
        The ligaments' insertions in the fixed frame, one column per ligament: each one's first end (on the tibia,
        or on the patella for a femur-patella ligament) and its second (on the femur, or on the patella for a
        patella-tibia ligament), as :attr:`Structure.ends` orders them.
    muscle_points(q, p) -> (insertion, origin)
        Each muscle's insertion (on the tibia, or on the patella) and its origin, in the fixed frame, one column
        per muscle.
    external_load(q, t, p) -> (point, force, gravity)
        Where the external force acts (the centre of mass), its vector at ``t``, and the weight M g.
    """

    def __init__(self, params: Parameters, libraries: Libraries | None = None):
        self.structure = Structure.of(params)
        self.sizes = self.structure.sizes
        self._patellofemoral = _patellofemoral_parts(params)
        self.libraries = libraries if libraries is not None else default_libraries()
        self._artifacts: BoundedCache[Hashable, Any] = BoundedCache(MAX_ARTIFACTS)
        self.parameter_keys = model_keys(params.data)
        self.ligaments = list(self.structure.ligaments)
        self.muscles = list(self.structure.muscles)
        self.output_names = (
            list(BASE_COLUMNS)
            + [f"length_{m}" for m in self.ligaments]
            + [f"force_{m}" for m in self.ligaments]
            + list(ENERGY_COLUMNS)
            + list(CONSTRAINT_COLUMNS)
            + list(CONTACT_COLUMNS)
            + list(DAMPING_COLUMNS)
            + [f"strain_{m}" for m in self.ligaments]
            + list(CONTACT_ENERGY_COLUMNS)
            + [f"force_{m}" for m in self.muscles]
            + [f"length_{m}" for m in self.muscles]
            + (list(PATELLA_COLUMNS) if self.structure.patella else [])
            + (list(PF_CONTACT_COLUMNS) if self.structure.patellofemoral_compliant else [])
        )
        self._build()

    def artifact(self, key: Hashable, build: Callable[[], T]) -> T:
        """What a solver derives from this model (step equations, a march, a DAE), built once per key.

        Kept on the model, so it goes when the model goes; at most :data:`MAX_ARTIFACTS` are kept.
        """
        return self._artifacts.get_or_build(key, build, exclusive=True)

    # --- numbers in ---------------------------------------------------------------------

    def check(self, params: Parameters) -> None:
        """Raise ``ValueError`` if ``params`` has another structure than this model."""
        if Structure.of(params) != self.structure:
            raise ValueError(f"parameter structure {Structure.of(params)} differs from the model's {self.structure}")

    def discontinuities(self, params: Parameters, t_end: float) -> tuple[Discontinuity, ...]:
        """The times inside ``(0, t_end)`` where the model's forcing is not smooth, in time order.

        The one list every solver steps to (PyBaMM's ``EventType.DISCONTINUITY``): the end of the pulse,
        ``load.duration``, a jump of the load for a rectangular pulse and a kink (the load falls to zero
        with a non-zero slope) for the other shapes. A solver ends a step on each and starts again from
        the state there; at a jump, from the accelerations just after it. A forcing with further
        breaks adds them here: a tabulated load's rows and a muscle's table's (kinks; a jump where
        a table starts or ends).
        """
        self.check(params)
        muscles = _muscle_discontinuities(params, t_end)
        if self.structure.load_shape == "table":
            return _merged(_table_discontinuities(params["load.table"], t_end), muscles)
        duration = float(params["load.duration"])
        found = []
        if 0.0 < duration < t_end:
            found.append(Discontinuity(duration, jump=params["load.shape"] == "rectangular", cause="end of the pulse"))
        return _merged(tuple(found), muscles)

    def parameter_vector(self, params: Parameters) -> np.ndarray:
        """The numeric ``p`` for ``params``, in the order of :attr:`parameter_keys`."""
        self.check(params)
        vector = params.derived(("parameter-vector", tuple(self.parameter_keys)), lambda: _vector(params,
                                                                                                  self.parameter_keys))
        return vector.copy()

    def initial_pose(self, params: Parameters) -> tuple[np.ndarray, np.ndarray]:
        """The pose ``q0`` and contact abscissae ``s0`` of docs/model.md#initial-state.

        With alpha = pi - theta0 and xc' = xc'0 fixed, the tangent condition is linear in f1'(xc):
        its roots are found exactly as polynomial roots, and compatibility then gives (x0, y0).
        Raises :class:`ParameterError` when no contact exists inside the profiles' domains; for the flexion,
        the message gives the range of initial flexions that have one (:func:`flexion_range`).
        """
        pose = contact_pose(params, params["initial.flexion_deg"])
        if pose is None:
            lo1, hi1 = params["femur.domain"]
            raise ParameterError("initial.flexion_deg", params["initial.flexion_deg"],
                                 f"no contact point on the femoral profile inside [{lo1}, {hi1}]; "
                                 f"{flexion_range_text(params)}")
        return pose

    def reference_lengths(self, params: Parameters, q0: np.ndarray | None = None,
                          p: np.ndarray | None = None) -> np.ndarray:
        """Ligament reference lengths ``l`` at the pose ``q0``: given (``reference_length``), or the length
        there over 1 + its reference strain (``reference_strain``, else ``ligaments.initial_strain``), or the
        slack length at which it pulls with ``reference_force`` there.

        ``q0`` and ``p``, when the caller has them, are the initial pose (:meth:`start`) and
        :meth:`parameter_vector`, which are then not computed again.
        """
        if q0 is None:
            q0, _, _ = self.start(params)
        p = self.parameter_vector(params) if p is None else p
        eps0 = params["ligaments.initial_strain"]
        lengths = np.array(self.strained_reference_lengths(q0, p, eps0)).ravel()
        table = params["ligaments"]
        own = ["reference_strain" in table[m] or "reference_force" in table[m] for m in self.ligaments]
        slack = lengths
        if any(own):  # (only then: a call less for the usual set)
            strains, forces, by_force = self.slack_inputs(params)
            slack = np.array(self.slack_lengths(q0, p, strains, forces, by_force)).ravel()
        out = []
        for i, (name, length) in enumerate(zip(self.ligaments, lengths)):
            given = table[name].get("reference_length")
            out.append(given if given is not None else slack[i] if own[i] else length)
        return np.array(out)

    def slack_inputs(self, params: Parameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inputs of :attr:`slack_lengths` for ``params``: each ligament's reference strain (its own, else
        ``ligaments.initial_strain``), reference force (0 when none) and whether the force sets it (1) or the
        strain (0)."""
        table, eps0 = params["ligaments"], params["ligaments.initial_strain"]
        strains = [table[m].get("reference_strain", eps0) for m in self.ligaments]
        forces = [table[m].get("reference_force", 0.0) for m in self.ligaments]
        by_force = [1.0 if "reference_force" in table[m] else 0.0 for m in self.ligaments]
        return np.array(strains, dtype=float), np.array(forces, dtype=float), np.array(by_force)

    def rule_inputs(self, params: Parameters) -> np.ndarray:
        """The input ``rule`` of :attr:`reference_rule` for ``params``: :meth:`slack_inputs`, then each ligament's
        given ``reference_length`` (0 when none) and whether it gives one (1)."""
        table = params["ligaments"]
        given = [table[m].get("reference_length", 0.0) for m in self.ligaments]
        by_length = [1.0 if "reference_length" in table[m] else 0.0 for m in self.ligaments]
        return np.concatenate([*self.slack_inputs(params), given, by_length])

    def start(self, params: Parameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The initial pose ``q0``, contact abscissae ``s0`` and ligament reference lengths ``l``.

        Rigid contact: :meth:`initial_pose`, and the reference lengths there. Compliant contact: the touching
        pose pressed into the femur by the penetration delta_0 at which the contact holds it still at rest,
        with the reference lengths at that pressed pose (docs/model.md#compliant-initial-state).
        """
        q0, s0 = self.initial_pose(params)
        p = self.parameter_vector(params)
        if self.structure.patella:
            q0, s0 = self.place_patella(params, q0, s0, p)
        if not self.structure.tibiofemoral_compliant:
            return q0, s0, self.reference_lengths(params, q0, p)
        delta = self.initial_penetration(params, q0, s0, p)
        q = np.array(self.pressed_pose(q0, s0, delta, p)).ravel()
        if self.structure.patella:  # the patella placed again, at the pressed tibia
            q, s0 = self.place_patella(params, q, s0, p, guess=np.r_[q0[3:6], s0[2:4]])
        return q, s0, self.reference_lengths(params, q, p)

    def place_patella(self, params: Parameters, q: np.ndarray, s: np.ndarray, p: np.ndarray,
                      guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tibia's pose ``q`` and contact abscissae ``s`` with the patella's placed: on the trochlea (under a
        compliant patellofemoral law pressed into it by the penetration at which its law carries the contact
        force), the tendon at its length (inextensible) and the patella at rest in equilibrium under the tendon,
        the contact, its weight and the muscles that pull it at t = 0 (docs/model.md#the-patella), by Newton from
        guesses along the trochlea (first from ``guess``, the patella's pose and abscissae, when given). Raises
        :class:`ParameterError` naming ``initial.flexion_deg`` when no such pose exists, with why (the contact
        would pull, the tendon push, or the contact point lie off a profile)."""
        solve, rows = self.patella_placement()
        theta = math.pi - q[2]
        lo_t, hi_t = params["patella.trochlea_domain"]
        lo_p, hi_p = params["patella.surface_domain"]
        pulls = [params[f"muscles.{m}.tone"] for m in self.muscles if params[f"muscles.{m}.body"] == "patella"]
        force = max(sum(pulls), 1.0)
        par = np.concatenate([q[:3], s[:2], p, self.rule_inputs(params)])
        g = np.array(ca.vertcat(*[_patellofemoral_entry(_NumericReader(self.parameter_keys, p), k)
                                  for k in self._patellofemoral.keys])).ravel()
        why = "Newton found no pose of the patella in equilibrium on the trochlea"
        pressed = self.structure.patellofemoral_compliant
        for start in self._placement_guesses(guess, lo_t, hi_t, theta, force, g):
            for w in self._placements(start, par, g):
                if not np.all(np.isfinite(w)) or np.max(np.abs(np.array(rows(w, par)))) > 1e-9:
                    continue
                if pressed and self.patellofemoral_penetration(np.r_[q[:3], w[0:3]], np.r_[s[:2], w[3:5]], p) <= 0:
                    why = ("its equilibrium at rest leaves it apart from the trochlea: the quadriceps and the tendon "
                           "do not press it on at this flexion")
                elif w[5] < -1e-9:
                    why = (f"its equilibrium at rest needs a patellofemoral force of {w[5]:.3g} N (tension): the "
                           "quadriceps and the tendon pull it off the trochlea at this flexion")
                elif w[5] <= 1e-9:  # zero to the rows' tolerance: every pose along the trochlea is such an equilibrium,
                    # so no other start is tried
                    raise ParameterError("initial.flexion_deg", params["initial.flexion_deg"],
                                         "the patella has no pose at rest on the trochlea at this flexion: its "
                                         f"equilibrium at rest needs no patellofemoral force ({w[5]:.2g} N): nothing "
                                         "presses it on the trochlea, and a patella with no force on it has no one "
                                         "pose at rest (a quadriceps force at t = 0 seats it)"
                                         f"{_differs_from_patella_preset(params)}")
                elif self.sizes.N > 2 and w[6] <= 0:
                    why = f"its equilibrium at rest needs the tendon to push ({w[6]:.3g} N)"
                elif not (lo_t < w[3] < hi_t and lo_p < w[4] < hi_p):
                    outside = [f"{name} {x:.4g} m, {1000 * max(lo - x, x - hi):.2g} mm beyond [{lo:.4g}, {hi:.4g}]"
                               for name, x, lo, hi in (("trochlea", w[3], lo_t, hi_t), ("patella", w[4], lo_p, hi_p))
                               if not lo < x < hi]
                    why = f"its contact point lies outside the profiles' domains ({', '.join(outside)})"
                else:
                    return np.r_[q[:3], w[0:3]], np.r_[s[:2], w[3:5]]
        from .patella.parts import tendon_out_of_reach, tendon_reach_reason

        length, inextensible = params["patella.tendon_length"], self.structure.patella == "inextensible"
        reach = self._patellofemoral.tendon_reach(q[:3], g, (lo_t, hi_t, lo_p, hi_p))
        if tendon_out_of_reach(length, reach, inextensible):
            raise ParameterError("patella.tendon_length", length, tendon_reach_reason(
                reach, f"initial.flexion_deg = {params['initial.flexion_deg']:g}", inextensible))
        raise ParameterError("initial.flexion_deg", params["initial.flexion_deg"],
                             f"the patella has no pose at rest on the trochlea at this flexion: {why}"
                             f"{_differs_from_patella_preset(params)}")

    def _placement_guesses(self, guess: np.ndarray | None, lo_t: float, hi_t: float, theta: float, force: float,
                           g: np.ndarray):
        """The starts of :meth:`place_patella`'s Newton: ``guess`` (with the forces at ``force``) when given, then
        the patella on the trochlea at seven abscissae, turned by a fraction of the flexion ``theta``."""
        forces = [force] * (self.sizes.N - 1)
        if guess is not None:
            yield np.r_[guess, forces]
        pf = self._patellofemoral
        for ut in np.linspace(lo_t, hi_t, 9)[1:-1]:
            for factor in (0.7, 0.5, 0.9, 0.3, 1.1):
                beta = -factor * theta
                rt = np.array(pf.trochlea_geometry(ut, g)[0]).ravel()
                rpc = np.array(pf.patella_geometry(np.r_[0.0, 0.0, beta], 0.0, g)[0]).ravel()
                yield np.r_[rt - rpc, beta, ut, 0.0, forces]

    def _placements(self, start: np.ndarray, par: np.ndarray, g: np.ndarray):
        """The placements Newton reaches from ``start``: rigid patellofemoral contact, the one; under a compliant law,
        from ``start`` itself, then from the rigid placement pressed into the trochlea by 0.1 mm, 30 um, 0.3 mm,
        10 um, 1 mm along its normal (the law carries no force at the touching pose, where Newton has no slope)."""
        solve, _ = self.patella_placement()
        yield np.array(solve(start, par)).ravel()
        if not self.structure.patellofemoral_compliant:
            return
        rigid, rigid_rows = self.artifact("patella-placement-rigid", lambda: self._patella_placement(rigid=True))
        touching = np.array(rigid(start, par)).ravel()
        if not np.all(np.isfinite(touching)) or np.max(np.abs(np.array(rigid_rows(touching, par)))) > 1e-9:
            return
        normal = np.array(self._patellofemoral.trochlea_geometry(touching[3], g)[1]).ravel()
        for depth in (1e-4, 3e-5, 3e-4, 1e-5, 1e-3):
            yield np.array(solve(np.r_[touching[0:2] - depth * normal, touching[2:]], par)).ravel()

    def patella_placement(self) -> tuple[ca.Function, ca.Function]:
        """The Newton solve of :meth:`place_patella` and its rows, ``(w, par) -> w`` and ``(w, par) -> r``, built once
        (see :meth:`_patella_placement`); for problems in which the placement moves with the parameters (fitting)."""
        return self.artifact("patella-placement", self._patella_placement)

    def _patella_placement(self, rigid: bool = False) -> tuple[ca.Function, ca.Function]:
        """``(w, par) -> w`` Newton on the patella's rows, and the rows: ``w = (qp, (ut, up), N[1:])``, ``par`` the
        tibia's pose and abscissae, ``p`` and the ligaments' reference rule (:meth:`rule_inputs`); the rows are the
        patella's constraints (under a compliant patellofemoral law its closest-point conditions and its law; with
        ``rigid``, the rigid contact's constraints in their place) and its equations of motion at rest at t = 0 (the
        model's own Functions), a ligament on the patella at its reference length at the pose solved for."""
        n, k = self.sizes, len(self.parameter_keys)
        w = ca.SX.sym("w", 5 + n.N - 1)
        par = ca.SX.sym("par", 5 + k + 5 * len(self.ligaments))
        q, s = ca.vertcat(par[0:3], w[0:3]), ca.vertcat(par[3:5], w[3:5])
        N = ca.vertcat(0, w[5:])
        p = par[5:5 + k]
        l = self.reference_rule(q, p, par[5 + k:])  # noqa: E741  (the patella's rows read only its own ligaments)
        if rigid:
            contact_rows = self.patellofemoral_rigid_rows(q, s, p)
        else:
            tibiofemoral = 2 if self.structure.tibiofemoral_compliant else 3  # the tibia's constraint rows
            contact_rows = self.constraints(q, s, p)[tibiofemoral:]
            if self.structure.patellofemoral_compliant:  # the law's row, the last of force_law's
                contact_rows = ca.vertcat(contact_rows, self.force_law(q, ca.DM.zeros(n.q), s, N, p)[-1])
        rows = ca.vertcat(contact_rows, self.generalized_force(q, ca.DM.zeros(n.q), s, N, 0, p, l)[3:6])
        f = ca.Function("patella_rows", [w, par], [rows], ["w", "par"], ["r"])
        opts = {"error_on_fail": False, "abstol": 1e-12, "abstolStep": 1e-15, "max_iter": 50,
                "show_eval_warnings": False}
        return ca.rootfinder("patella_placement", "newton", f, opts), f

    def initial_penetration(self, params: Parameters, q: np.ndarray, s: np.ndarray, p: np.ndarray) -> float:
        """The penetration delta_0 at which compliant contact holds the touching pose ``(q, s)``, pressed along
        the normal, still at rest: where M d2(delta)/dt2 = 0, the ligaments' reference lengths taken at the
        pressed pose (docs/model.md#compliant-initial-state).

        0 when nothing presses the bones together at rest (the rigid contact force would be <= 0 there). With the
        patella, it is placed again at each pressed pose of the tibia (:meth:`place_patella`, from its last place).
        """
        last = [np.r_[q[3:6], s[2:4]]] if self.structure.patella else []

        def gap(delta: float) -> float:
            pressed, at = self.pressed_pose(q, s, delta, p), s
            if last:  # the patella placed again at the pressed tibia, from its last place
                pressed, at = self.place_patella(params, np.array(pressed).ravel(), s, p, guess=last[0])
                last[0] = np.r_[pressed[3:6], at[2:4]]
            lengths = self.reference_lengths(params, np.array(pressed).ravel(), p)
            return float(self.rest_gap_acceleration(pressed, at, p, lengths))

        if not gap(0.0) > 0:
            return 0.0
        key = "contact.stiffness" if self.structure.contact_law == "compliant" else "contact.modulus"
        return _settle(gap, key, params[key])

    def state_scale(self, params: Parameters) -> dict[str, float]:
        """Mass and inertia, for scaling residuals."""
        m = np.array(self.mass(self.parameter_vector(params))).ravel()
        return {"mass": float(m[0]), "inertia": float(m[2])}

    # --- the physics, written once -----------------------------------------------------

    def _pulse(self, t, duration, shape: str | None = None, onset=None):
        """Normalised pulse shape (the load's, or ``shape``), maximum 1, zero outside [0, duration]; a ``ramp``
        rises linearly over [0, duration] and holds 1 after it. ``t`` counts from the pulse's ``onset`` when
        one is given: after t = 0 it is a jump, at which the pulse is its value before it (0)."""
        tau = t / duration
        started = tau >= 0 if onset is None else ca.if_else(onset > 0, tau > 0, tau >= 0)
        inside = ca.logic_and(started, tau <= 1)
        shape = self.structure.load_shape if shape is None else shape
        if shape == "ramp":
            return ca.if_else(tau >= 0, ca.fmin(tau, 1), 0)
        if shape == "engin":
            s = ca.exp(-ENGIN_EXPONENT * tau**2) * ca.sin(ca.pi * tau) / ENGIN_PEAK
        elif shape == "half-sine":
            s = ca.sin(ca.pi * tau)
        else:  # rectangular
            s = 1
        return ca.if_else(inside, s, 0)

    def _table_load(self, t, P: _Symbols) -> tuple[Any, Any, Any]:
        """The tabulated load's (fx, fy, moment) at ``t`` (docs/model.md#tabulated-loads)."""
        fx, fy, moment = self._tabulated(t, P, "load.table", TABLE_COLUMNS[1:])
        return fx, fy, moment

    def _tabulated(self, t, P: _Symbols, key: str, columns: Sequence[str]) -> list[Any]:
        """The columns ``columns`` of the table at ``key`` (``load.table``, ``muscles.<name>.table``) at ``t``:
        linear between the rows, zero outside their span (docs/model.md#tabulated-loads). Written as a sum of
        hat functions of the rows' times, which are inputs like the values, so one model serves every table of
        its number of rows, and the force is differentiable in every entry (a design's forward sensitivities
        need it)."""
        times = P.vector(f"{key}.t")
        n = len(times)
        # At a jump the force is its value before it, as a rectangular pulse's end is: a step that ends on the jump
        # sees the force before it, and the method starts again just after it. A table from t = 0 holds its first
        # row there (the initial state's force).
        after_start = ca.if_else(times[0] > 0, t > times[0], t >= times[0])
        inside = ca.logic_and(after_start, t <= times[-1])
        hats = []
        for i in range(n):
            sides = []
            if i > 0:
                sides.append((t - times[i - 1]) / (times[i] - times[i - 1]))  # rising from the row before
            if i < n - 1:
                sides.append((times[i + 1] - t) / (times[i + 1] - times[i]))  # falling to the row after
            slope = sides[0] if len(sides) == 1 else ca.fmin(sides[0], sides[1])
            hats.append(ca.fmin(ca.fmax(slope, 0), 1))
        weights = ca.vertcat(*hats)
        values = [ca.dot(weights, ca.vertcat(*P.vector(f"{key}.{c}"))) for c in columns]
        return [ca.if_else(inside, v, 0) for v in values]

    def _build(self) -> None:
        """Build every Function of the model: the symbols, the contact, the forces, then the Functions."""
        e = self._symbols()
        self._contact(e)
        self._contact_law(e)
        self._forces(e)
        self._functions(e)
        self._index1_and_outputs(e)
        self._build_geometry(e.q, e.s, e.t, e.p, e.rot, e.r0, e.rc, e.normal, e.tang, e.f_ext, e.gravity,
                             e.f1_fun, e.f2_fun)
        self._compliant_start(e)

    def _symbols(self) -> SimpleNamespace:
        """The symbolic states, the parameter vector read by key, and the tibia's pose (rotation, origin)."""
        e = SimpleNamespace()
        n = self.sizes
        e.q, e.s, e.v, e.w = ca.SX.sym("q", n.q), ca.SX.sym("s", n.s), ca.SX.sym("v", n.q), ca.SX.sym("w", n.s)
        e.a, e.b, e.N, e.t = ca.SX.sym("a", n.q), ca.SX.sym("b", n.s), ca.SX.sym("N", n.N), ca.SX.sym("t")
        e.p = ca.SX.sym("p", len(self.parameter_keys))
        e.l = ca.SX.sym("l", len(self.ligaments))  # the paper's l_m
        e.omega = ca.SX.sym("omega")
        e.P = _Symbols(self.parameter_keys, e.p)
        e.x0, e.y0, e.alpha = e.q[0], e.q[1], e.q[2]
        e.xc, e.xcp = e.s[0], e.s[1]
        e.co, e.si = ca.cos(e.alpha), ca.sin(e.alpha)
        e.rot = ca.vertcat(ca.horzcat(e.co, -e.si), ca.horzcat(e.si, e.co))
        e.r0 = ca.vertcat(e.x0, e.y0)
        return e

    def _contact(self, e: SimpleNamespace) -> None:
        """The profiles at the contact point and the contact constraints (docs/model.md#contact-constraints).

        Rigid contact: compatibility (2) and the common tangent (1). Compliant contact: the same points are
        the profiles' closest points, where the common tangent holds and the gap has no tangential part;
        the gap's normal part is the penetration (docs/model.md#closest-points-and-penetration).
        """
        P, p = e.P, e.p
        f1c, f2c = P.vector("femur.profile"), P.vector("tibia.profile")
        x = ca.SX.sym("x")
        f1_fun = ca.Function("f1", [x, p], [_polyval(f1c, x)])
        f2_fun = ca.Function("f2", [x, p], [_polyval(f2c, x)])
        f1, f2 = f1_fun(e.xc, p), f2_fun(e.xcp, p)
        e.f1_fun, e.f2_fun = f1_fun, f2_fun
        e.df1 = ca.Function("df1", [x, p], [ca.jacobian(_polyval(f1c, x), x)])(e.xc, p)
        df2 = ca.Function("df2", [x, p], [ca.jacobian(_polyval(f2c, x), x)])(e.xcp, p)
        e.rc = ca.vertcat(e.xc, f1)
        compat = e.rc - e.r0 - e.rot @ ca.vertcat(e.xcp, f2)
        tangent_eq = e.si * (1 + e.df1 * df2) - e.co * (e.df1 - df2)
        e.C_rigid = ca.vertcat(compat, tangent_eq)
        root = ca.sqrt(1 + e.df1**2)
        e.normal = ca.vertcat(-e.df1, 1) / root
        e.tang = ca.vertcat(1, e.df1) / root
        # The tibial point lies below the femur's surface (inside it) by delta along the normal.
        e.delta = ca.dot(compat, e.normal)
        if not self.structure.tibiofemoral_compliant:
            e.C, e.C_out = e.C_rigid, ca.vertsplit(e.C_rigid)
            return
        tangential = ca.dot(compat, e.tang)
        e.C = ca.vertcat(tangential, tangent_eq)
        e.C_out = [tangential * e.tang[0], tangential * e.tang[1], tangent_eq]  # compat less its normal part
        if self.structure.contact_law == "elastic-foundation":
            d2f1 = ca.jacobian(ca.jacobian(_polyval(f1c, x), x), x)
            d2f2 = ca.jacobian(ca.jacobian(_polyval(f2c, x), x), x)
            kappa1 = -contact.curvature(ca.Function("d2f1", [x, p], [d2f1])(e.xc, p), e.df1)  # convex femur: > 0
            kappa2 = contact.curvature(ca.Function("d2f2", [x, p], [d2f2])(e.xcp, p), df2)  # concave tibia: > 0
            e.relative_curvature = kappa1 - kappa2

    def _contact_law(self, e: SimpleNamespace) -> None:
        """The normal force of a compliant law from the penetration and its rate (docs/model.md#compliant-contact).

        d(delta)/dt is taken along the pose's velocity alone: at the closest points delta does not change
        with the abscissae to first order, so that is its rate along the motion.
        """
        e.delta_dot = ca.jtimes(e.delta, e.q, e.v)
        e.curvature_force = None
        e.law_rows = []
        if not self.structure.tibiofemoral_compliant:
            e.law_residual, e.contact_energy, e.contact_damping_power = None, 0, 0
            return
        # The tibiofemoral pair's own coordinates: the tibia's pose and its two abscissae.
        q_tf, s_tf = (e.q, e.s) if self.sizes.q == 3 else (e.q[0:3], e.s[0:2])
        curvature = getattr(e, "relative_curvature", None)
        law, e.curvature_force = _normal_law(self.structure.contact_law, lambda name: e.P[f"contact.{name}"],
                                             e.delta, e.delta_dot, e.C, q_tf, s_tf, curvature)
        e.normal_force = law.force
        e.law_residual = e.N[0] - law.force
        e.law_rows = [e.law_residual]
        e.contact_energy, e.contact_damping_power = law.energy, law.damping_power

    def _ligament(self, e: SimpleNamespace, name: str, law: str, l_ref, ends: tuple[str, str]
                  ) -> tuple[Any, Any, Any, Any, ligaments.Tension]:
        """A ligament between the bodies ``ends`` (docs/model.md#ligaments): its first insertion relative to its
        body's centre of mass, the second's relative to the patella's when it is on the patella (else None), the
        vector from the first insertion to the second, its length, and its law's tension."""
        P = e.P
        first, second = ends
        origin, rot = (e.r0, e.rot) if first == "tibia" else (e.q[3:5], _rotation(e.q[5]))
        arm = rot @ ca.vertcat(*P.vector(f"ligaments.{name}.{first}"))
        far_arm = None
        if second == "femur":
            far = ca.vertcat(*P.vector(f"ligaments.{name}.femur"))
        else:  # the patella (the first end then on the tibia)
            far_arm = _rotation(e.q[5]) @ ca.vertcat(*P.vector(f"ligaments.{name}.patella"))
            far = e.q[3:5] + far_arm
        d = far - origin - arm
        length = ca.norm_2(d)
        stiffness = P[f"ligaments.{name}.stiffness"]
        if law == "quadratic":
            return arm, far_arm, d, length, ligaments.quadratic(stiffness, length, l_ref)
        rate = ca.jtimes(length, e.q, e.v)  # dL/dt along the motion
        return arm, far_arm, d, length, ligaments.blankevoort(stiffness, P[f"ligaments.{name}.transition_strain"],
                                                              P[f"ligaments.{name}.damping"], length, rate, l_ref)

    def _forces(self, e: SimpleNamespace) -> None:
        """Inertia, the forces and moments on the tibia, energies and powers (docs/model.md#forces-on-the-tibia)."""
        P, v, N = e.P, e.v, e.N[0]  # the tibiofemoral contact force
        # Inertia (docs/model.md#inertia-from-body-mass).
        m_leg = P["body.leg_mass_fraction"] * P["body.mass"]
        inertia = m_leg * (P["body.gyration_ratio"] * P["body.tibia_length"]) ** 2
        e.mass = ca.vertcat(m_leg, m_leg, inertia)

        arm_c = e.rc - e.r0
        v0 = v[:2]
        e.slip = ca.dot(e.tang, v0 + v[2] * ca.vertcat(-arm_c[1], arm_c[0]))
        e.friction = -P["friction.mu"] * N * ca.tanh(e.slip / P["friction.slip_velocity"])
        contact_force = N * e.normal + e.friction * e.tang

        if self.structure.load_shape == "table":
            fx, fy, m_ext = self._table_load(e.t, P)
            e.f_ext = f_ext = ca.vertcat(fx, fy)
            e.load_mag = ca.norm_2(f_ext)
        else:
            pulse = self._pulse(e.t, P["load.duration"])
            direction = ca.vertcat(*P.vector("load.direction"))
            direction = direction / ca.norm_2(direction)
            e.load_mag = P["load.peak"] * pulse
            e.f_ext = f_ext = e.load_mag * direction
            m_ext = P["load.moment"] * pulse
        e.gravity = gravity = m_leg * ca.vertcat(*P.vector("gravity.vector"))

        force = contact_force + f_ext + gravity
        moment = m_ext + _cross(arm_c, contact_force)
        e.lengths, e.tensions, e.strains, e.strain_energy = [], [], [], 0
        e.damping_power = e.contact_damping_power
        e.patella_ligaments = 0  # the ligaments' force and moment on the patella: :meth:`_patella`
        for name, law, l_ref, ends in zip(self.ligaments, self.structure.ligament_laws, ca.vertsplit(e.l),
                                          self.structure.ends):
            arm, far_arm, d, length, tension = self._ligament(e, name, law, l_ref, ends)
            f_lig = tension.force * d / length  # on the first end's body, towards the second end
            if ends[0] == "tibia":
                force = force + f_lig
                moment = moment + _cross(arm, f_lig)
            else:
                e.patella_ligaments = e.patella_ligaments + ca.vertcat(f_lig, _cross(arm, f_lig))
            if far_arm is not None:  # and its reaction on the patella
                e.patella_ligaments = e.patella_ligaments - ca.vertcat(f_lig, _cross(far_arm, f_lig))
            e.lengths.append(length)
            e.tensions.append(tension.force)
            e.strains.append(tension.strain)
            e.strain_energy = e.strain_energy + tension.energy
            if law != "quadratic":
                e.damping_power = e.damping_power + tension.damping_power
        # Muscles: a force of given time course along the line from the tibial insertion to the origin
        # (docs/model.md#muscles); their power is part of the load's.
        e.muscle_forces, e.muscle_lengths, e.muscle_power = [], [], 0
        bodies = self.structure.muscle_bodies or ("tibia",) * len(self.muscles)
        for name, shape, body in zip(self.muscles, self.structure.muscle_shapes, bodies):
            pull = self._muscle_pull(e, name, shape)
            e.muscle_forces.append(pull)
            if body != "tibia":  # the patella's (its pose is not built yet): :meth:`_patella`
                e.muscle_lengths.append(None)
                continue
            arm = e.rot @ ca.vertcat(*P.vector(f"muscles.{name}.insertion"))
            d = ca.vertcat(*P.vector(f"muscles.{name}.origin")) - e.r0 - arm
            length = ca.norm_2(d)
            f_muscle = pull * d / length
            force = force + f_muscle
            moment = moment + _cross(arm, f_muscle)
            e.muscle_power = e.muscle_power + ca.dot(f_muscle, v0 + v[2] * ca.vertcat(-arm[1], arm[0]))
            e.muscle_lengths.append(length)
        if self.structure.tibiofemoral_compliant:
            e.strain_energy = e.strain_energy + e.contact_energy  # the cartilage's, with the ligaments'
        e.Q = ca.vertcat(force, moment)
        if e.curvature_force is not None:
            e.Q = e.Q + e.curvature_force

        # Energies and powers, for the energy balance.
        e.kinetic = 0.5 * ca.dot(e.mass, v**2 if self.sizes.q == 3 else v[:3] ** 2)
        e.potential = -ca.dot(gravity, e.r0)
        e.load_power = ca.dot(f_ext, v0) + m_ext * v[2]
        e.friction_power = e.friction * e.slip
        e.extra_events, e.extra_indicators, e.extra_columns = [], [], []
        if self.structure.patella:
            self._patella(e)
        if self.muscles:
            e.load_power = e.load_power + e.muscle_power

    def _muscle_pull(self, e: SimpleNamespace, name: str, shape: str) -> Any:
        """A muscle's force magnitude at ``t``: its tone, and its contraction from its onset, or its table
        (docs/model.md#muscles)."""
        P = e.P
        if shape == "table":
            return P[f"muscles.{name}.tone"] + self._tabulated(e.t, P, f"muscles.{name}.table", ("force",))[0]
        onset = P[f"muscles.{name}.onset"]
        return P[f"muscles.{name}.tone"] + P[f"muscles.{name}.peak"] * self._pulse(
            e.t - onset, P[f"muscles.{name}.duration"], shape, onset)

    def _patella(self, e: SimpleNamespace) -> None:
        """The patella as a third body (docs/model.md#the-patella): its pose q[3:6], the patellofemoral contact's
        abscissae s[2:4] and force N[1], the patellar tendon (a length constraint with its force N[2], or a linear
        spring), the muscles that pull it; from the patellofemoral parts (:mod:`kneedae.patella.parts`)."""
        P, pf = e.P, self._patellofemoral
        g = ca.vertcat(*[_patellofemoral_entry(P, key) for key in pf.keys])
        q, qp, sp, v = e.q[0:3], e.q[3:6], e.s[2:4], e.v
        Np = e.N[1]
        pole, tuberosity, length = pf.tendon(q, qp, g)
        L0, k = P["patella.tendon_length"], P["patella.tendon_stiffness"]
        inextensible = self.structure.patella == "inextensible"
        if inextensible:
            Ft, tendon_row = e.N[2], [length - L0]
        elif self.structure.patella == "linear":
            stretch = ca.fmax(length - L0, 0)
            Ft, tendon_row = k * stretch / L0, []
            e.strain_energy = e.strain_energy + 0.5 * k * stretch**2 / L0
        else:  # the ligaments' Blankevoort law, its slack length L0 (docs/model.md#the-blankevoort-law)
            tension = ligaments.blankevoort(k, P["patella.tendon_transition_strain"], P["patella.tendon_damping"],
                                            length, ca.jtimes(length, e.q, e.v), L0)
            Ft, tendon_row = tension.force, []
            e.strain_energy = e.strain_energy + tension.energy
            e.damping_power = e.damping_power + tension.damping_power
        # The tendon and the contact on the patella (the parts' balance without a quadriceps), the tendon on the tibia.
        Q_patella = pf.patella_balance(q, qp, sp, Np, Ft, 0, g)
        _, f_tibia, m_tibia = pf.tendon_on_tibia(q, qp, Ft, g)
        m_p = P["patella.mass"]
        gravity = m_p * ca.vertcat(*P.vector("gravity.vector"))
        Q_patella = Q_patella + ca.vertcat(gravity, 0)
        if self.structure.ligament_ends:  # a ligament with an end on the patella
            Q_patella = Q_patella + e.patella_ligaments
        C_pf = pf.constraints(qp, sp, g)
        e.pf_rigid_rows = ca.vertcat(C_pf, *tendon_row)  # the patella's rows under rigid contact: its placement
        e.pf_columns = []
        if self.structure.patellofemoral_compliant:
            C_pf, curvature_force = self._patellofemoral_law(e, g, C_pf)
            if curvature_force is not None:
                Q_patella = Q_patella + curvature_force
        rot_b = ca.vertcat(ca.horzcat(ca.cos(qp[2]), -ca.sin(qp[2])), ca.horzcat(ca.sin(qp[2]), ca.cos(qp[2])))
        quadriceps = 0
        for i, (name, body) in enumerate(zip(self.muscles, self.structure.muscle_bodies)):
            if body != "patella":
                continue
            arm = rot_b @ ca.vertcat(*P.vector(f"muscles.{name}.insertion"))
            d = ca.vertcat(*P.vector(f"muscles.{name}.origin")) - qp[:2] - arm
            e.muscle_lengths[i] = ca.norm_2(d)
            f_muscle = e.muscle_forces[i] * d / e.muscle_lengths[i]
            Q_patella = Q_patella + ca.vertcat(f_muscle, _cross(arm, f_muscle))
            e.muscle_power = e.muscle_power + ca.dot(f_muscle, v[3:5] + v[5] * ca.vertcat(-arm[1], arm[0]))
            quadriceps = quadriceps + e.muscle_forces[i]
        e.Q = ca.vertcat(e.Q + ca.vertcat(f_tibia, m_tibia), Q_patella)
        e.mass = ca.vertcat(e.mass, m_p, m_p, P["patella.inertia"])
        e.C = ca.vertcat(e.C, C_pf, *tendon_row)
        self.patellofemoral_rigid_rows = ca.Function("patellofemoral_rigid_rows", [e.q, e.s, e.p],
                                                     [e.pf_rigid_rows], ["q", "s", "p"], ["r"])
        if self.structure.patellofemoral_compliant:
            self.patellofemoral_penetration = ca.Function("patellofemoral_penetration", [e.q, e.s, e.p],
                                                          [e.pf_delta], ["q", "s", "p"], ["delta"])
        e.kinetic = e.kinetic + 0.5 * ca.dot(e.mass[3:6], v[3:6] ** 2)
        e.potential = e.potential - ca.dot(gravity, qp[:2])

        (lo_t, hi_t), (lo_p, hi_p) = P.vector("patella.trochlea_domain"), P.vector("patella.surface_domain")
        compliant = self.structure.patellofemoral_compliant
        e.extra_events = list(PF_COMPLIANT_EVENTS if compliant else PATELLA_EVENTS) + ([TENDON_EVENT] if inextensible
                                                                                       else []) + [FREE_PATELLA_EVENT]
        first = [e.pf_delta, e.pf_delta] if compliant else [Np]
        # The free patella's indicator: what pulls it besides its contact while the muscles on it, its weight or a
        # ligament on it act; once they do not, the tendon's signed tension (a spring's elastic part: k times the
        # signed strain), which falls through 0 where it goes slack.
        held = quadriceps + ca.norm_2(gravity)
        if not isinstance(e.patella_ligaments, (int, float)):
            # A ligament on the patella holds it whenever it is taut, and its tension needs the reference lengths,
            # which the indicators do not take: a patella with a ligament on it counts as held (not free).
            held = held + 1.0
        signed = Ft if inextensible else k * (length - L0) / L0
        free = ca.if_else(held > 0, held + ca.fmax(signed, 0), signed)
        e.extra_indicators = [*first, sp[0] - lo_t, hi_t - sp[0], sp[1] - lo_p, hi_p - sp[1]] + ([Ft] if inextensible
                                                                                                 else []) + [free]
        femoral_point = e.rc  # the tibiofemoral contact point
        angle, arm = pf.tendon_measures(q, qp, femoral_point, g)
        point = pf.trochlea_geometry(sp[0], g)[0]
        ratio = ca.if_else(quadriceps > 0, Ft / ca.fmax(quadriceps, 1e-300), math.nan)
        C_out = e.pf_C_out if compliant else ca.vertsplit(C_pf[0:3])
        e.extra_columns = [qp[0], qp[1], qp[2], -qp[2] * 180 / ca.pi, sp[0], sp[1], Np, point[0], point[1], Ft,
                           length, angle, 1000 * arm, quadriceps, ratio, *C_out,
                           tendon_row[0] if inextensible else 0, *e.pf_columns]

    def _patellofemoral_law(self, e: SimpleNamespace, g: Any, C_pf: Any) -> tuple[Any, Any]:
        """A compliant patellofemoral contact (``patella.contact_law``), as the tibiofemoral one is
        (docs/model.md#compliant-contact): the parts' contact points are the profiles' closest points, where the
        common tangent holds and the gap has no tangential part; the gap's part along the trochlea's normal is the
        penetration, and the force Np = N[1] follows the pair's law of it (:func:`_normal_law`, the tibiofemoral
        law's expressions, its numbers the ``patella.contact_*`` keys). Returns the two closest-point conditions
        and the elastic foundation's curvature force on the patella (None for the compliant law)."""
        pf, qp, sp = self._patellofemoral, e.q[3:6], e.s[2:4]
        trochlea_point, normal, tangent = pf.trochlea_geometry(sp[0], g)
        compat = C_pf[0:2]  # the trochlea's point less the patella's
        tangential = ca.dot(compat, tangent)
        closest = ca.vertcat(tangential, C_pf[2])
        # The patella's point lies inside the femur (below the trochlea's surface) by delta along the normal.
        e.pf_delta = ca.dot(compat, normal)
        rate = ca.jtimes(e.pf_delta, e.q, e.v)
        curvature = None
        if self.structure.patella_contact == "elastic-foundation":  # both profiles convex towards each other: > 0
            patella_point = pf.patella_geometry(qp, sp[1], g)[0]
            curvature = -_signed_curvature(trochlea_point, sp[0]) - _signed_curvature(patella_point, sp[1])
        law, curvature_force = _normal_law(self.structure.patella_contact, lambda name: e.P[f"patella.contact_{name}"],
                                           e.pf_delta, rate, closest, qp, sp, curvature)
        e.law_rows.append(e.N[1] - law.force)
        e.strain_energy = e.strain_energy + law.energy
        e.contact_energy = e.contact_energy + law.energy
        e.damping_power = e.damping_power + law.damping_power
        e.pf_C_out = [tangential * tangent[0], tangential * tangent[1], C_pf[2]]  # compat less its normal part
        e.pf_columns, e.pf_rate = [e.pf_delta, rate], rate
        return closest, curvature_force

    def _functions(self, e: SimpleNamespace) -> None:
        """The constraint rates, the events, and the Functions of the constraints, forces and initial pose."""
        q, s, v, w, a, b, N, t, p, l, C = e.q, e.s, e.v, e.w, e.a, e.b, e.N, e.t, e.p, e.l, e.C  # noqa: E741
        # Constraint rates by differentiation (no hand-derived terms).
        qs = ca.vertcat(q, s)
        qs_dot = ca.vertcat(v, w)
        qs_ddot = ca.vertcat(a, b)
        e.C_dot = ca.jtimes(C, qs, qs_dot)
        e.C_ddot = ca.jtimes(e.C_dot, qs, qs_dot) + ca.jtimes(C, qs, qs_ddot)

        self.constraints = ca.Function("constraints", [q, s, p], [C], ["q", "s", "p"], ["C"])
        (lo1, hi1), (lo2, hi2) = e.P.vector("femur.domain"), e.P.vector("tibia.domain")
        domains = [e.xc - lo1, hi1 - e.xc, e.xcp - lo2, hi2 - e.xcp]
        compliant = self.structure.tibiofemoral_compliant
        first = [e.delta, e.delta] if compliant else [N[0]]
        self.events = (COMPLIANT_EVENTS if compliant else EVENTS) + tuple(e.extra_events)
        self.event_indicators = ca.Function("event_indicators", [q, s, N, t, p],
                                            [ca.vertcat(*first, *domains, *e.extra_indicators)],
                                            ["q", "s", "N", "t", "p"], ["g"])
        # Each compliant pair's equation N - law(delta, d(delta)/dt) = 0 (no rows under rigid contact).
        law = ca.vertcat(*e.law_rows) if e.law_rows else ca.SX(0, 1)
        self.force_law = ca.Function("force_law", [q, v, s, N, p], [law], ["q", "v", "s", "N", "p"], ["r"])
        self.mass = ca.Function("mass", [p], [e.mass], ["p"], ["mass"])
        self.generalized_force = ca.Function(
            "generalized_force", [q, v, s, N, t, p, l], [e.Q], ["q", "v", "s", "N", "t", "p", "l"], ["Q"]
        )
        self.constraint_rates = ca.Function(
            "constraint_rates", [q, s, v, w, a, b, p], [e.C_dot, e.C_ddot],
            ["q", "s", "v", "w", "a", "b", "p"], ["C_dot", "C_ddot"],
        )
        self.ligament_lengths = ca.Function("ligament_lengths", [q, p], [ca.vertcat(*e.lengths)], ["q", "p"], ["L"])
        # dC/dt = C_q v + C_s w = 0 holds three equations in the two contact rates w: least squares, exact for
        # a velocity that satisfies the velocity constraints (two equations, solved, under compliant contact).
        C_s = ca.jacobian(C, s)
        w_of_v = -ca.solve(C_s.T @ C_s, C_s.T @ ca.jtimes(C, q, v))
        self.contact_rates = ca.Function("contact_rates", [q, s, v, p], [w_of_v], ["q", "s", "v", "p"], ["w"])
        self._pose_functions(e)

    def _pose_functions(self, e: SimpleNamespace) -> None:
        """The initial pose and the reference lengths it defines (docs/model.md#initial-state), as equations,
        for problems in which they move with the parameters (fitting)."""
        q, s, p = e.q, e.s, e.p
        flexion0 = ca.SX.sym("flexion_deg")
        tibia_contact0 = ca.SX.sym("tibia_contact")
        eps0 = ca.SX.sym("initial_strain")
        # The pose where the profiles touch (the rigid constraints), for every contact law.
        pose_residual = ca.vertcat(e.C_rigid, e.alpha - (ca.pi - flexion0 * ca.pi / 180), e.xcp - tibia_contact0)
        self.initial_pose_residual = ca.Function(
            "initial_pose_residual", [q, s, p, flexion0, tibia_contact0], [pose_residual],
            ["q", "s", "p", "flexion_deg", "tibia_contact"], ["r"],
        )
        self.initial_velocities = self._initial_velocities(e)
        self.strained_reference_lengths = ca.Function(
            "strained_reference_lengths", [q, p, eps0], [ca.vertcat(*e.lengths) / (1 + eps0)],
            ["q", "p", "initial_strain"], ["l"],
        )
        n = len(self.ligaments)
        strains, forces, by_force = ca.SX.sym("strains", n), ca.SX.sym("forces", n), ca.SX.sym("by_force", n)
        slack = []
        for i, (name, law, length) in enumerate(zip(self.ligaments, self.structure.ligament_laws, e.lengths)):
            transition = e.P[f"ligaments.{name}.transition_strain"] if law == "blankevoort" else 0
            from_force = ligaments.slack_from_force(law, e.P[f"ligaments.{name}.stiffness"], transition, length,
                                                    forces[i])
            slack.append(ca.if_else(by_force[i] > 0, from_force, length / (1 + strains[i])))
        self.slack_lengths = ca.Function(
            "slack_lengths", [q, p, strains, forces, by_force], [ca.vertcat(*slack)],
            ["q", "p", "strains", "forces", "by_force"], ["l"],
        )
        # The same with the given lengths: the reference lengths at a pose that is itself being solved for (the
        # patella's placement, when a ligament pulls it).
        rule = ca.SX.sym("rule", 5 * n)
        given, by_length = rule[3 * n:4 * n], rule[4 * n:]
        at_pose = self.slack_lengths(q, p, rule[:n], rule[n:2 * n], rule[2 * n:3 * n])
        self.reference_rule = ca.Function("reference_rule", [q, p, rule],
                                          [ca.if_else(by_length > 0, given, at_pose)], ["q", "p", "rule"], ["l"])

    def _initial_velocities(self, e: SimpleNamespace) -> ca.Function:
        """``(q, s, p, flexion_rate, slip_velocity) -> (v, w)``: the velocities at t = 0 of a knee already moving
        (docs/model.md#initial-state): the flexion's rate (deg/s) and the sliding velocity at the contact given, the
        constraints' rates zero (and under compliant contact the penetration's), and of the velocities that do so
        the one of least kinetic energy (a free direction is left only with the patella). A linear system (the
        equality-constrained least-squares problem's KKT system), written with the model's own expressions."""
        q, s, v, w = e.q, e.s, e.v, e.w
        rate, slip = ca.SX.sym("flexion_rate"), ca.SX.sym("slip_velocity")
        rows = [ca.jtimes(e.C, ca.vertcat(q, s), ca.vertcat(v, w)), v[2] + rate * ca.pi / 180, e.slip - slip]
        if self.structure.tibiofemoral_compliant:
            rows.append(e.delta_dot)
        if self.structure.patellofemoral_compliant:
            rows.append(e.pf_rate)
        u = ca.vertcat(v, w)
        A = ca.jacobian(ca.vertcat(*rows), u)
        b = -ca.substitute(ca.vertcat(*rows), u, ca.DM.zeros(u.numel()))
        H = ca.diag(ca.vertcat(e.mass, ca.DM.zeros(self.sizes.s)))
        kkt = ca.vertcat(ca.horzcat(H, A.T), ca.horzcat(A, ca.SX.zeros(A.size1(), A.size1())))
        sol = ca.solve(kkt, ca.vertcat(ca.DM.zeros(u.numel()), b))
        n = self.sizes
        return ca.Function("initial_velocities", [q, s, e.p, rate, slip], [sol[:n.q], sol[n.q:n.q + n.s]],
                           ["q", "s", "p", "flexion_rate", "slip_velocity"], ["v", "w"])

    def _index1_and_outputs(self, e: SimpleNamespace) -> None:
        """The index-1 acceleration system and the outputs (the columns of :attr:`output_names`)."""
        q, s, v, w, a, b, N, t, p, l = e.q, e.s, e.v, e.w, e.a, e.b, e.N, e.t, e.p, e.l  # noqa: E741
        # Index-1 system (docs/model.md#the-index-1-acceleration-system): M a = Q(N),
        # d2C/dt2 + 2 omega dC/dt + omega^2 C = 0, and under compliant contact N = law: linear in (a, b, N).
        unknowns = ca.vertcat(a, b, N)
        rows = [e.mass * a - e.Q, e.C_ddot + 2 * e.omega * e.C_dot + e.omega**2 * e.C]
        rows += e.law_rows
        system = ca.vertcat(*rows)
        jac = ca.jacobian(system, unknowns)
        rhs = -ca.substitute(system, unknowns, ca.DM.zeros(unknowns.numel()))
        sol = ca.solve(jac, rhs)
        n = self.sizes
        self.accelerations = ca.Function(
            "accelerations", [q, s, v, w, t, p, l, e.omega], [sol[:n.q], sol[n.q:n.q + n.s], sol[n.q + n.s:]],
            ["q", "s", "v", "w", "t", "p", "l", "omega"], ["a", "b", "N"],
        )

        flexion = (ca.pi - e.alpha) * 180 / ca.pi
        columns = [flexion, e.alpha, e.x0, e.y0, e.xc, e.xcp, N[0], e.friction, e.slip, e.load_mag]
        columns += e.lengths + e.tensions
        columns += [e.kinetic, e.strain_energy, e.potential, e.load_power, e.friction_power]
        columns += e.C_out
        columns += [e.delta, e.delta_dot, e.damping_power]
        columns += e.strains
        columns += [e.contact_energy]
        columns += e.muscle_forces + e.muscle_lengths
        columns += e.extra_columns
        self.outputs = ca.Function(
            "outputs", [q, s, N, v, t, p, l], [ca.vertcat(*columns)], ["q", "s", "N", "v", "t", "p", "l"], ["y"]
        )
        self.slip_velocity = ca.Function("slip_velocity", [q, s, v, p], [e.slip])

    def _build_geometry(self, q, s, t, p, rot, r0, rc, normal, tang, f_ext, gravity, f1_fun, f2_fun) -> None:
        """The points and directions the equations above use, as Functions, for figures and animations
        (which then draw the model's own geometry, never a restatement of it)."""
        P = _Symbols(self.parameter_keys, p)
        rho = ca.SX.sym("rho", 2)
        self.femur_profile, self.tibia_profile = f1_fun, f2_fun  # (x, p) -> y, in the own frame of each
        self.to_fixed = ca.Function("to_fixed", [q, rho], [r0 + rot @ rho], ["q", "rho"], ["r"])
        tibial_point = r0 + rot @ ca.vertcat(s[1], self.tibia_profile(s[1], p))
        self.contact_geometry = ca.Function(
            "contact_geometry", [q, s, p], [rc, tibial_point, normal, tang],
            ["q", "s", "p"], ["femoral_point", "tibial_point", "normal", "tangent"],
        )
        frames = {"tibia": (r0, rot)}
        if self.structure.patella:  # a muscle or a ligament on the patella: its insertion in the patella's frame
            frames["patella"] = (q[3:5], ca.vertcat(ca.horzcat(ca.cos(q[5]), -ca.sin(q[5])),
                                                    ca.horzcat(ca.sin(q[5]), ca.cos(q[5]))))
        ends: list[list[Any]] = [[], []]
        for m, pair in zip(self.ligaments, self.structure.ends):
            for k, body in enumerate(pair):
                rho = ca.vertcat(*P.vector(f"ligaments.{m}.{body}"))
                ends[k].append(rho if body == "femur" else frames[body][0] + frames[body][1] @ rho)
        self.insertions = ca.Function(
            "insertions", [q, p], [ca.horzcat(*ends[0]), ca.horzcat(*ends[1])], ["q", "p"], ["first", "second"]
        )
        self.external_load = ca.Function(
            "external_load", [q, t, p], [r0, f_ext, gravity], ["q", "t", "p"], ["point", "force", "gravity"]
        )
        bodies = self.structure.muscle_bodies or ("tibia",) * len(self.muscles)
        insertion = [frames[b][0] + frames[b][1] @ ca.vertcat(*P.vector(f"muscles.{m}.insertion"))
                     for m, b in zip(self.muscles, bodies)]
        origin = [ca.vertcat(*P.vector(f"muscles.{m}.origin")) for m in self.muscles]
        self.muscle_points = ca.Function(  # (2, 0) matrices for a set without muscles
            "muscle_points", [q, p], [ca.horzcat(ca.SX(2, 0), *insertion), ca.horzcat(ca.SX(2, 0), *origin)],
            ["q", "p"], ["insertion", "origin"])
        if self.structure.patella:
            self._build_patella_geometry(q, s, p, P)

    def _build_patella_geometry(self, q, s, p, P: _Symbols) -> None:
        """With the patella, its points for figures, from the patellofemoral parts the equations use:

        ``patella_points(q, s, p) -> (trochlea_point, patella_point, normal, pole, tuberosity, quadriceps_insertion,
        quadriceps_origin)``: the trochlea's point at abscissa ``s[2]`` and the patella's at ``s[3]`` at the
        patella's pose ``q[3:6]`` (at a state's ``s`` the patellofemoral contact point on each profile; over the
        domains, the profiles), the trochlea's unit outward normal there (the contact force's direction on the
        patella), the tendon's ends (the patella's pole and the tibial tuberosity), and each muscle on the patella's
        insertion and femoral point, one column per muscle; all in the fixed frame."""
        pf = self._patellofemoral
        g = ca.vertcat(*[_patellofemoral_entry(P, key) for key in pf.keys])
        tibia, qp = q[0:3], q[3:6]
        trochlea_point, normal, _ = pf.trochlea_geometry(s[2], g)
        patella_point = pf.patella_geometry(qp, s[3], g)[0]
        pole, tuberosity, _ = pf.tendon(tibia, qp, g)
        insertion, origin = [ca.SX(2, 0)], [ca.SX(2, 0)]
        for name, body in zip(self.muscles, self.structure.muscle_bodies):
            if body != "patella":
                continue
            g_muscle = ca.vertcat(*[P[f"muscles.{name}.{key[len('quadriceps_'):]}"] if key.startswith("quadriceps_")
                                    else _patellofemoral_entry(P, key) for key in pf.keys])  # its points, in g
            insertion.append(pf.quadriceps(qp, 1, g_muscle)[0])
            origin.append(ca.vertcat(*P.vector(f"muscles.{name}.origin")))
        self.patella_points = ca.Function(
            "patella_points", [q, s, p],
            [trochlea_point, patella_point, normal, pole, tuberosity, ca.horzcat(*insertion), ca.horzcat(*origin)],
            ["q", "s", "p"], ["trochlea_point", "patella_point", "normal", "pole", "tuberosity",
                              "quadriceps_insertion", "quadriceps_origin"])

    def _compliant_start(self, e: SimpleNamespace) -> None:
        """The Functions of the compliant initial state (docs/model.md#compliant-initial-state).

        ``pressed_pose(q, s, delta, p) -> q``: the pose ``q`` moved by ``delta`` along the femur's normal
        at ``s``, into the femur (the abscissae and the common normal stay). ``rest_gap_acceleration(q, s,
        p, l) -> M d2(delta)/dt2`` at rest (v = 0, t = 0), with N from the contact law: zero where the
        contact force holds the gap still.
        """
        q, s, p, l = e.q, e.s, e.p, e.l  # noqa: E741
        delta0 = ca.SX.sym("delta")
        self.pressed_pose = ca.Function("pressed_pose", [q, s, delta0, p],
                                        [q - delta0 * ca.vertcat(e.normal, ca.DM.zeros(self.sizes.q - 2))],
                                        ["q", "s", "delta", "p"],
                                        ["q_pressed"])
        if not self.structure.tibiofemoral_compliant:
            return
        if self.structure.patella:  # the whole system's accelerations at rest, the patella's and the tendon's included
            n = self.sizes
            a = self.accelerations(q, s, ca.DM.zeros(n.q), ca.DM.zeros(n.s), 0, p, l, 0)[0]
            gap = e.mass[0] * ca.dot(ca.jacobian(e.delta, q).T, a)
        else:
            rest = ca.vertcat(e.v, e.t)
            n_rest = ca.substitute(e.normal_force, rest, ca.DM.zeros(4))
            q_rest = ca.substitute(ca.substitute(e.Q, rest, ca.DM.zeros(4)), e.N[0], n_rest)
            gap = e.mass[0] * ca.dot(ca.jacobian(e.delta, q).T, q_rest / e.mass)
        self.rest_gap_acceleration = ca.Function("rest_gap_acceleration", [q, s, p, l], [gap],
                                                 ["q", "s", "p", "l"], ["g"])

    def initial_state(self, params: Parameters) -> InitialState:
        """The consistent state at t = 0 (docs/model.md#initial-state).

        The pose comes from :meth:`initial_pose`, velocities are zero, and the accelerations and
        N solve the equations of motion together with the constraints' second time derivative. Under
        compliant contact the pose is then pressed into the femur by :meth:`initial_penetration`
        (docs/model.md#compliant-initial-state), see :meth:`start`. Computed once per parameter set
        (:meth:`Parameters.derived`); its arrays are read-only.
        """
        self.check(params)
        return params.derived("initial-state", lambda: self._initial_state(params))

    def _initial_state(self, params: Parameters) -> InitialState:
        q0, s0, l = self.start(params)  # noqa: E741
        p = self.parameter_vector(params)
        n = self.sizes
        v0, w0 = np.zeros(n.q), np.zeros(n.s)
        rate, slip = params.initial_motion
        if rate != 0 or slip != 0:  # a knee already moving (else at rest: the zeros, bit for bit)
            v0, w0 = (np.array(x).ravel() for x in self.initial_velocities(q0, s0, p, rate, slip))
        at_rest = self.artifact("at-rest", self._at_rest)
        z = np.concatenate([v0, w0, [0.0, 0.0]])
        a0, b0, n0, y0, g0 = (np.array(x).ravel() for x in at_rest(q0, s0, z, p, l))
        for array in (q0, s0, v0, w0, a0, b0, n0, p, l, y0, g0):
            array.setflags(write=False)  # shared by every run of this parameter set
        N0 = float(n0[0]) if n.N == 1 else n0
        return InitialState(q=q0, s=s0, v=v0, w=w0, a=a0, b=b0, N=N0, p=p, l=l, y=y0, g=g0)

    def _at_rest(self) -> ca.Function:
        """``(q, s, z, p, l) -> (a, b, N, y, g)``, for ``z = (v, w, t, omega)`` (zeros at rest at t = 0): the index-1
        system, then the outputs and the event indicators there, one call for what the initial state needs. (The
        zeros are an input, not constants that would be folded into the expressions: the values are those of the
        Functions called one by one, bit for bit.)"""
        n = self.sizes
        q, s, p = ca.SX.sym("q", n.q), ca.SX.sym("s", n.s), ca.SX.sym("p", len(self.parameter_keys))
        l, z = ca.SX.sym("l", len(self.ligaments)), ca.SX.sym("z", n.q + n.s + 2)  # noqa: E741
        v, w, t, omega = z[0:n.q], z[n.q:n.q + n.s], z[n.q + n.s], z[n.q + n.s + 1]
        a, b, N = self.accelerations(q, s, v, w, t, p, l, omega)
        y = self.outputs(q, s, N, v, t, p, l)
        return ca.Function("at_rest", [q, s, z, p, l], [a, b, N, y, self.event_indicators(q, s, N, t, p)])


#: The largest initial penetration (m) searched for: a contact law that lets the tibia sink a centimetre
#: into the femur at rest is no cartilage.
MAX_INITIAL_PENETRATION = 0.01


def _settle(gap: Callable[[float], float], key: str, value: float) -> float:
    """The penetration delta in (0, MAX_INITIAL_PENETRATION] where the rest gap acceleration ``gap`` falls to
    zero, given gap(0) > 0: a bracket by doubling from 1 nm, then :func:`scipy.optimize.brentq` to round-off."""
    from scipy.optimize import brentq  # imported under compliant contact only

    lo, hi = 0.0, 1e-9
    while gap(hi) > 0:
        lo, hi = hi, 2 * hi
        if hi > MAX_INITIAL_PENETRATION:
            raise ParameterError(key, value, f"the contact law lets the tibia sink more than "
                                 f"{MAX_INITIAL_PENETRATION} m into the femur at rest: too soft")
    return float(brentq(gap, lo, hi, xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=200))


class _NumericReader:
    """A numeric parameter vector read by key, as :class:`_Symbols` reads a symbolic one."""

    def __init__(self, keys: list[str], p: np.ndarray):
        self._entries = dict(zip(keys, p))

    def __getitem__(self, key: str) -> float:
        return float(self._entries[key])


#: The patellofemoral parts' geometry keys (:meth:`kneedae.patella.PatellaGeometry.keys`) as parameter keys.
_PATELLOFEMORAL_KEYS = {
    "trochlea.origin": "patella.trochlea_origin", "trochlea.angle": "patella.trochlea_angle",
    "trochlea.profile": "patella.trochlea", "patella.origin": "patella.surface_origin",
    "patella.angle": "patella.surface_angle", "patella.profile": "patella.surface",
    "tendon_patella": "patella.tendon_patella", "tendon_tibia": "patella.tendon_tibia",
    "tendon_length": "patella.tendon_length", "tendon_stiffness": "patella.tendon_stiffness",
    "mass": "patella.mass", "inertia": "patella.inertia",
}


def _patellofemoral_entry(P: Any, key: str) -> Any:
    """The parameter entry behind a geometry key of the patellofemoral parts; 0 for the quadriceps' points, which
    the parts' quadriceps would use (the model's muscles pull the patella instead)."""
    base, bracket, index = key.partition("[")
    name = _PATELLOFEMORAL_KEYS.get(base)
    return 0.0 if name is None else P[name + bracket + index]


def _patellofemoral_parts(params: Parameters) -> Any:
    """The patellofemoral parts for a set with a ``[patella]`` table (built once per structure), else None."""
    if not params.has_patella:
        return None
    from .patella.geometry import from_parameters  # the parts of the third body (kneedae.patella)
    from .patella.parts import parts

    # The dynamic model writes the tendon's law itself: the parts' own tendon row is not used, any of theirs serves.
    return parts(from_parameters(params, tendon_law="inextensible"))


def _muscle_discontinuities(params: Parameters, t_end: float) -> tuple[Discontinuity, ...]:
    """Each contracting muscle's onset and the end of its contraction (of its rise, for a ramp) inside
    ``(0, t_end)``: jumps for a rectangular contraction, kinks for the other shapes; every row of a muscle's
    table, as a tabulated load's (docs/model.md#muscles)."""
    found: list[Discontinuity] = []
    for name in params.muscle_names:
        shape = params[f"muscles.{name}.shape"]
        if shape == "table":
            found += _table_discontinuities(params[f"muscles.{name}.table"], t_end, f"muscle {name}'s table")
            continue
        onset = params[f"muscles.{name}.onset"]
        end = onset + params[f"muscles.{name}.duration"]
        if params[f"muscles.{name}.peak"] == 0:
            continue
        for t, cause in ((onset, "onset"), (end, "end")):
            if 0.0 < t < t_end:
                jump = shape == "rectangular"
                found.append(Discontinuity(float(t), jump=jump, cause=f"{cause} of muscle {name}"))
    return tuple(found)


def _merged(*groups: tuple[Discontinuity, ...]) -> tuple[Discontinuity, ...]:
    """The discontinuities of several sources in time order; at a shared time, one (a jump if any is)."""
    if not any(groups[1:]):
        return groups[0]
    by_time: dict[float, Discontinuity] = {}
    for d in sorted((d for g in groups for d in g), key=lambda d: d.time):
        if d.time in by_time:
            first = by_time[d.time]
            by_time[d.time] = Discontinuity(d.time, jump=first.jump or d.jump,
                                            cause=first.cause if first.jump or not d.jump else d.cause)
        else:
            by_time[d.time] = d
    return tuple(by_time.values())


def _table_discontinuities(rows: list[list[float]], t_end: float, what: str = "the table"
                           ) -> tuple[Discontinuity, ...]:
    """Every row of a table (a tabulated load's, a muscle's: ``what``, for the causes) inside ``(0, t_end)``, in
    time order: a kink of the interpolant, or a jump where the table starts (its first row) or ends (its last),
    of the size of its value there, zero or not (docs/model.md#tabulated-loads): which rows a march restarts on
    does not depend on the table's values, so that a design's march, which varies them, restarts where the
    simulation of each of its loads does."""
    found = []
    for i, (t, *_) in enumerate(rows):
        if not 0.0 < t < t_end:
            continue
        edge = i in (0, len(rows) - 1)
        jump = edge
        cause = ("start" if i == 0 else "end") + f" of {what}" if edge else f"row {i} of {what}"
        found.append(Discontinuity(float(t), jump=jump, cause=cause))
    return tuple(found)


def _finite_pose(key: str, params: Parameters, values: Any) -> None:
    """ParameterError naming the profile ``key`` where a step of the initial pose overflowed."""
    if not np.all(np.isfinite(values)):
        raise ParameterError(key, params[key], "the initial pose on this profile overflows a floating-point number")


@dataclass(frozen=True)
class InitialState:
    """Consistent initial values, with the numeric parameter vector and reference lengths."""

    q: np.ndarray
    s: np.ndarray
    v: np.ndarray
    w: np.ndarray
    a: np.ndarray
    b: np.ndarray
    N: float | np.ndarray  # an array of the multipliers when there are several (the patella's)
    p: np.ndarray
    l: np.ndarray  # noqa: E741
    #: The outputs (:attr:`KneeModel.output_names`) and the event indicators at t = 0.
    y: np.ndarray
    g: np.ndarray


def _differs_from_patella_preset(params: Parameters) -> str:
    """Where a set's patella (its table, and the tone of the muscles on it) differs from the ``patella`` preset's,
    which rests on the trochlea from 5.2 to 72.6 deg: ``; the set's patella differs from the patella preset's in
    KEY = VALUE, ...``, a hint of the cause; empty where it does not."""
    from .parameters import preset

    reference = preset("patella")
    changed = [f"patella.{k} = {v!r}" for k, v in params.data["patella"].items()
               if reference.data["patella"].get(k) != v]
    changed += [f"muscles.{m}.tone = {params[f'muscles.{m}.tone']:g}" for m in params.muscle_names
                if params[f"muscles.{m}.body"] == "patella" and m in reference.muscle_names
                and params[f"muscles.{m}.tone"] != reference[f"muscles.{m}.tone"]]
    if not changed:
        return ""
    shown = ", ".join(changed[:4]) + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
    return f"; the set's patella differs from the patella preset's (which rests from 5.2 to 72.6 deg) in {shown}"


def contact_pose(params: Parameters, theta0: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The initial pose at the flexion ``theta0`` (deg): ``(q0, s0)``, or None when the femoral profile has no
    contact point inside its domain (:meth:`KneeModel.initial_pose`). Raises :class:`ParameterError` for a
    tibial contact abscissa outside its domain or a profile that overflows.
    """
    xcp = params["initial.tibia_contact"]
    lo2, hi2 = params["tibia.domain"]
    if not lo2 <= xcp <= hi2:
        raise ParameterError("initial.tibia_contact", xcp, f"outside the tibial domain [{lo2}, {hi2}]")
    alpha = math.pi - math.radians(theta0)
    poly = np.polynomial.polynomial
    f1 = np.array(params["femur.profile"])
    f2 = np.array(params["tibia.profile"])
    sa, co = math.sin(alpha), math.cos(alpha)
    with np.errstate(all="ignore"):  # an overflow is reported below, naming the profile it came from
        d2 = poly.polyval(xcp, poly.polyder(f2))
        # sin(a)(1 + f1' f2') - cos(a)(f1' - f2') = 0  =>  f1' (sa f2' - co) = -(sa + co f2')
        tangent = poly.polyder(f1) * (sa * d2 - co)
        tangent[0] += sa + co * d2
    _finite_pose("tibia.profile", params, d2)
    _finite_pose("femur.profile", params, tangent)
    lo1, hi1 = params["femur.domain"]
    try:
        roots = poly.polyroots(tangent) if np.any(tangent[1:] != 0) else np.array([])
    except np.linalg.LinAlgError:
        roots = np.array([])
    real = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and lo1 <= r.real <= hi1]
    rot = np.array([[co, -sa], [sa, co]])
    # Contact, not a tangency of the bones on one side: the outward normals (the bone lies below each profile)
    # point against each other. Flexions near +-180 deg (the tibia not turned over) meet only this test.
    outward = rot @ np.array([-d2, 1.0])
    real = [x for x in real if -poly.polyval(x, poly.polyder(f1)) * outward[0] + outward[1] < 0]
    if not real:
        return None
    xc = min(real, key=abs)  # the root nearest the origin of the femoral frame when several exist
    with np.errstate(all="ignore"):
        y1, y2 = poly.polyval(xc, f1), poly.polyval(xcp, f2)
    _finite_pose("femur.profile", params, y1)
    _finite_pose("tibia.profile", params, y2)
    r0 = np.array([xc, y1]) - rot @ np.array([xcp, y2])
    return np.array([r0[0], r0[1], alpha]), np.array([xc, xcp])


#: Flexions (deg) scanned for the initial poses that have a contact point, and the resolution of the edges.
_SCAN_STEP, _EDGE_TOLERANCE = 1.0, 0.01


def flexion_range(params: Parameters) -> list[tuple[float, float]]:
    """The initial flexions (deg) at which both profiles have a contact point (:meth:`KneeModel.initial_pose`
    finds one), as intervals: a scan over [-180, 180] deg by 1 deg, each edge bisected to 0.01 deg. The
    paper's profiles give one interval, -72.34 to 77.34 deg. Computed once per parameter set."""

    def compute() -> list[tuple[float, float]]:
        grid = np.arange(-180.0, 180.0 + _SCAN_STEP / 2, _SCAN_STEP)
        inside = [_has_contact(params, float(t)) for t in grid]
        out: list[tuple[float, float]] = []
        start: float | None = None
        for i, ok in enumerate(inside):
            if ok and start is None:
                start = grid[0] if i == 0 else _edge(params, float(grid[i - 1]), float(grid[i]))
            if start is not None and (not ok or i == len(grid) - 1):
                end = grid[-1] if ok else _edge(params, float(grid[i]), float(grid[i - 1]))
                out.append((float(start), float(end)))
                start = None
        return out

    return params.derived(("flexion-range", params["initial.tibia_contact"]), compute)


def _has_contact(params: Parameters, flexion_deg: float) -> bool:
    try:
        return contact_pose(params, flexion_deg) is not None
    except ParameterError:  # a profile that overflows at this pose
        return False


def _edge(params: Parameters, outside: float, inside: float) -> float:
    """The flexion between ``outside`` (no contact) and ``inside`` (contact) where contact begins, to
    :data:`_EDGE_TOLERANCE` on the inside."""
    while abs(inside - outside) > _EDGE_TOLERANCE:
        middle = 0.5 * (inside + outside)
        if _has_contact(params, middle):
            inside = middle
        else:
            outside = middle
    return inside


def flexion_range_text(params: Parameters) -> str:
    """``with these profiles initial.flexion_deg must be within -72.33 to 77.33 deg (degrees, not radians)`` (the
    paper's profiles)."""
    spans = flexion_range(params)
    if not spans:
        return "no initial flexion in [-180, 180] deg has a contact point with these profiles and initial.tibia_contact"
    shown = " or ".join(f"{math.ceil(a * 100) / 100:.2f} to {math.floor(b * 100) / 100:.2f}" for a, b in spans)
    return f"with these profiles initial.flexion_deg must be within {shown} deg (degrees, not radians)"
