"""The parameter schema: every key of a parameter set, declared once.

Each :class:`Field` says what a value must be (a number, a vector of numbers, one of some words), its
bounds, its unit, and whether it enters the model's numeric parameter vector. Validation
(:mod:`kneedae.parameters`), the model's parameter vector (:mod:`kneedae.model`) and the fit's scaling
(:mod:`kneedae.fitting`) all read this table, so they cannot disagree.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

from .errors import ParameterError, option
from .values import number

Kind = Literal["number", "vector", "choice", "points", "table"]
#: The load shapes the model knows (``load.shape``).
LOAD_SHAPES = ("engin", "half-sine", "rectangular", "table")
#: The contact laws (``contact.law``): the paper's rigid single-point contact, and two compliant ones.
CONTACT_LAWS = ("rigid", "compliant", "elastic-foundation")
#: The ligament laws (``ligaments.<name>.law``).
LIGAMENT_LAWS = ("quadratic", "blankevoort")
#: Digitised points a profile may be fitted to at most (``femur.points``): ten thousand points of a
#: 10 cm profile are 10 um apart, finer than any image they come from.
MAX_POINTS = 10_000
#: Coefficients a profile may have at most (degree 12): more is not a smooth articular surface, and
#: the polynomial's evaluation cost and conditioning grow with it.
MAX_PROFILE_COEFFICIENTS = 13
#: Characters a name may have at most (a ligament, a preset): it becomes output columns and file names.
MAX_NAME_LENGTH = 64

#: Flexions a pose may hold, in degrees (initial.flexion_deg, and the flexions a clinical test holds): beyond them
#: the tibia turns over.
FLEXION_LIMIT = 180.0
#: The range of every relative and absolute tolerance, for every method: from the round-off of a state
#: of order one (a tighter atol made IDAS grind for minutes without output) to 1 (exclusive).
TOLERANCE_RANGE = (1e-14, 1.0)
#: The absolute tolerance when only rtol is given, the same for every method (m, rad; IDAS: and their rates).
DEFAULT_ATOL = 1e-10
#: The rows a run may hold at most, one limit for every way a run gets its rows: the steps of a fixed grid
#: (simulation.t_end / simulation.dt), the accepted steps of error-controlled steps, and the output times
#: ``t_eval``. 1e7 rows of the paper's case need about 6 GiB of memory and a minute and a half here; more is a
#: typing slip (dt = 1e-9), not a study.
MAX_STEPS = 10_000_000
#: Iterations per solve before a fit stops with its best point (``kneedae fit --max-iter``'s default).
MAX_ITERATIONS = 100
#: Seconds the optimiser may take over all the solves of a fit (``--max-time``'s default) before it stops
#: with its best point: a user's safety net, not a bound of the work (iterations bound it). The worked
#: example with 8 starts and profiles took 4.4 s on a quiet machine and 34 s on the same machine under a
#: load of 10 (2 cores), where the earlier limit of 30 s cut its profiles short; IPOPT on the example,
#: 34 iterations in 5 solves, takes 23 s of CPU.
MAX_TIME = 600.0
#: Walkers of a fit's posterior ensemble at least (4 per free parameter when there are more than 4): the chain
#: must be long per walker for split R-hat over walkers, so fewer walkers reach it for fewer evaluations.
WALKERS = 16
#: Steps of a posterior chain at most, by default (``kneedae fit --sample-steps``); it stops earlier once mixed.
SAMPLE_STEPS = 4000
#: The standard deviation of the log-normal prior's log, by default (``kneedae fit --prior-sd``): a factor e.
PRIOR_SD = 1.0
#: Starts of a fit at most (``kneedae fit --starts``): each is a full least-squares solve; a thousand take
#: minutes, more is a typing slip.
MAX_STARTS = 1000
#: Walkers of a posterior's ensemble at most (``fit --walkers``), and its steps (``--sample-steps``): each walker
#: step is a march of the fit.
MAX_WALKERS = 1000
MAX_SAMPLE_STEPS = 1_000_000
#: Worker processes at most (``--workers`` of fit and sweep): far more than the cores of any one machine
#: buys nothing but memory (each loads the model and its compiled code).
MAX_WORKERS = 256


@dataclass(frozen=True)
class Field:
    """One parameter key.

    Attributes
    ----------
    name : str
        The key inside its table (``mass`` in ``[body]``).
    kind : {"number", "vector", "choice", "points"}
        ``points``: a list of [x, y] pairs, or the path of a CSV file of them (read by
        :mod:`kneedae.profiles`).
    unit : str
        SI unit, for messages and documentation ("1" for a pure number).
    lower, upper : float or None
        Bounds on a number (or on every entry of a vector).
    lower_open : bool
        ``lower`` itself is excluded (``> lower``); otherwise it is allowed (``>= lower``).
    length, min_length, max_length : int or None
        A vector's exact, least and largest number of entries.
    choices : tuple of str
        The words a ``choice`` accepts.
    in_model : bool
        Whether the value enters the model's numeric parameter vector (``model.parameter_keys``);
        a vector enters entry by entry as ``key[i]``.
    optional : bool
        May be absent.
    default : Any
        The value a missing key takes (None: the key is required, or absent when ``optional``).
    laws : tuple of str
        The laws of its table (``contact.law``, a ligament's ``law``) the value enters the model under;
        empty: every law.
    typical : float
        A scale for the value where it may be zero (fitting in linear scale).
    fit_log : bool or None
        Fit in log scale (when the start is positive); None: exactly when the value must be positive.
    fit_range : float
        A fit's default bounds: a factor ``fit_range`` either side of the start in log scale,
        ``fit_range`` times the scale either side in linear scale (then within ``lower``/``upper``).
    check : callable or None
        A further check of the cleaned value: ``check(value)`` returns what is wrong, or None.
    doc : str
    """

    name: str
    kind: Kind = "number"
    unit: str = "1"
    lower: float | None = None
    upper: float | None = None
    lower_open: bool = False
    length: int | None = None
    min_length: int = 1
    max_length: int | None = None
    choices: tuple[str, ...] = ()
    in_model: bool = True
    optional: bool = False
    default: Any = None
    laws: tuple[str, ...] = ()
    typical: float = 1.0
    fit_log: bool | None = None
    fit_range: float = 3.0
    check: Callable[[Any], str | None] | None = None
    doc: str = ""

    @property
    def positive(self) -> bool:
        """A value that must be > 0."""
        return self.lower == 0 and self.lower_open

    @property
    def log_scale(self) -> bool:
        """Fitted as log(value / start): positive values, and magnitudes that may be zero (``fit_log``)."""
        return self.positive if self.fit_log is None else self.fit_log

    def clean(self, key: str, value: Any) -> Any:
        """The validated, normalised value (floats, lists of floats, a word), or ParameterError."""
        if self.kind == "choice":
            if value not in self.choices:
                choices = ", ".join(self.choices)
                what = (self.doc or "value").removeprefix("the ")  # "unknown patellar tendon's law", no article
                raise ParameterError(key, value, f"unknown {what}; choose one of {choices}")
            return value
        if self.kind == "points":
            from .profiles import clean_points  # the points' own module: reading, sorting, their limits

            return clean_points(key, value, self.max_length or MAX_POINTS)
        if self.kind == "table":
            from .loads import LOAD_TABLE, clean_table, columns_of  # the tables' own module: reading, checking

            return clean_table(key, value, columns_of(key) or LOAD_TABLE)
        if self.kind == "number":
            out: Any = self._bounded(key, number(key, value))
        else:
            out = [self._bounded(f"{key}[{i}]", v) for i, v in enumerate(self._entries(key, value))]
        reason = self.check(out) if self.check is not None else None
        if reason is not None:
            raise ParameterError(key, value, reason)  # the value as written
        return out

    def _entries(self, key: str, value: Any) -> list[float]:
        if not isinstance(value, list):
            raise ParameterError(key, value, "expected a list of numbers")
        if self.length is not None and len(value) != self.length:
            raise ParameterError(key, value, f"expected {self.length} numbers, got {len(value)}")
        if len(value) < self.min_length:
            raise ParameterError(key, value, f"expected at least {self.min_length} numbers")
        if self.max_length is not None and len(value) > self.max_length:
            raise ParameterError(key, f"<{len(value)} numbers>", f"expected at most {self.max_length} numbers")
        return [number(f"{key}[{i}]", v) for i, v in enumerate(value)]

    def _bounded(self, key: str, value: float) -> float:
        if self.lower is not None:
            low = value <= self.lower if self.lower_open else value < self.lower
            if low:
                raise ParameterError(key, value, f"{self._bound_text()} (range {self.range_text})")
        if self.upper is not None and value > self.upper:
            raise ParameterError(key, value, f"must be <= {self.upper:g} (range {self.range_text})")
        return value

    def _bound_text(self) -> str:
        if self.lower == 0:
            return "must be positive" if self.lower_open else "must be >= 0"
        sign = ">" if self.lower_open else ">="
        return f"must be {sign} {self.lower:g}"

    @property
    def range_text(self) -> str:
        """The physical range of a number (of each entry of a vector) with its unit, e.g. ``(0, 1e+05] N``;
        the words of a choice; empty for points."""
        if self.kind == "choice":
            return " | ".join(self.choices)
        if self.kind not in ("number", "vector"):  # points, tables: their own modules check them
            return ""
        low = "(-inf" if self.lower is None else f"{'(' if self.lower_open else '['}{self.lower:g}"
        high = "inf)" if self.upper is None else f"{self.upper:g}]"
        unit = "" if self.unit == "1" else f" {self.unit}"
        return f"{low}, {high}{unit}"

    def entries(self, key: str, value: Any) -> Iterator[str]:
        """The keys this field gives in the model's parameter vector: ``key`` or ``key[i]``."""
        if self.kind == "number":
            yield key
        elif self.kind == "vector":
            yield from (f"{key}[{i}]" for i in range(len(value)))
        elif self.kind == "table":
            from .loads import table_keys

            yield from table_keys(value, key)


def run_memory(steps: float, ligaments: int) -> float:
    """Bytes a run of ``steps`` steps holds: the march's states and outputs, and the Solution's copy
    (measured: 630 bytes a step for the paper's four ligaments)."""
    return steps * 16 * (31 + 2 * ligaments)


def available_memory() -> float | None:
    """Bytes of memory this machine has free for a new run (``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo", "rb") as handle:
            for line in handle.read(1 << 16).decode().splitlines():
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


#: A run is refused before work when twice its estimated memory (:func:`run_memory`; the margin for the
#: files written from it) exceeds what the machine has free. Checked only for runs above 256 MiB.
MEMORY_CHECKED = 256 * 2**20


def step_problem(dt: float, t_end: float, duration: float, ligaments: int) -> tuple[str, str] | None:
    """What is wrong with a run's step ``dt`` (the fixed step, or the output step of error-controlled steps and
    IDAS), as ``(key, reason)`` with key ``dt`` or ``t_end`` (the one to blame), or None.

    The one check of a step however it is given (a parameter file or ``--set simulation.dt``, ``--dt``,
    ``simulate(dt=...)``, a sweep spec's ``[solver] dt``): not beyond the run, at least 10 steps over the
    pulse, at most :data:`MAX_STEPS` steps.
    """
    if dt > t_end:
        return "dt", f"larger than simulation.t_end = {t_end}"
    if dt > duration / 10:
        return "dt", f"too coarse for the pulse: need at least 10 steps over load.duration = {duration}"
    problem = steps_problem(t_end, dt, ligaments)
    if problem is not None:  # blame the factor further from the pulse: steps per pulse, or pulses per run
        return ("dt" if duration / dt >= t_end / duration else "t_end"), problem
    return None


def steps_problem(t_end: float, dt: float, ligaments: int) -> str | None:
    """What is wrong with a run of ``t_end / dt`` steps (more than :data:`MAX_STEPS`, or more memory than
    the machine has free), or None."""
    steps = t_end / dt
    if steps <= MAX_STEPS:
        need = run_memory(steps, ligaments)
        if need < MEMORY_CHECKED:
            return None
        free = available_memory()
        if free is None or 2 * need <= free:
            return None
        return (f"t_end / dt = {t_end:g} s / {dt:g} s is {steps:.3g} steps, which need about {need / 2**30:.3g} GiB "
                f"of memory and twice that to be written; this machine has {free / 2**30:.3g} GiB free: a larger "
                "dt or a shorter t_end")
    if not math.isfinite(steps):
        return f"t_end / dt = {t_end:g} s / {dt:g} s is more steps than a float counts (the limit is {MAX_STEPS:,})"
    gib = run_memory(steps, ligaments) / 2**30
    memory = f"{gib:.3g} GiB" if gib < 1024 else f"{gib / 1024:.3g} TiB"
    return (f"t_end / dt = {t_end:g} s / {dt:g} s is {steps:.3g} steps, more than the limit of {MAX_STEPS:,} "
            f"(they would need about {memory} of memory)")


def _ordered(value: list[float]) -> str | None:
    return None if value[0] < value[1] else "empty domain: need lower < upper"


def _direction(value: list[float]) -> str | None:
    try:  # the model normalises with sqrt(x^2 + y^2): that must not overflow
        square = value[0] ** 2 + value[1] ** 2
    except OverflowError:
        square = math.inf
    if square == 0 or not math.isfinite(square):
        return "direction must be non-zero and of finite length"
    return None


def _profile(name: str) -> Field:
    return Field("profile", "vector", unit="m^(1-i) for coefficient i", lower=-MAX_COEFFICIENT, upper=MAX_COEFFICIENT,
                 min_length=2, max_length=MAX_PROFILE_COEFFICIENTS,
                 doc=f"{name} profile, polynomial coefficients in increasing powers")


def _domain(name: str) -> Field:
    return Field("domain", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2, check=_ordered,
                 doc=f"{name} profile's validity interval [lower, upper] of its abscissa")


def _degree(value: float) -> str | None:
    if value.is_integer() and 1 <= value <= MAX_PROFILE_COEFFICIENTS - 1:
        return None
    return f"a degree is a whole number from 1 to {MAX_PROFILE_COEFFICIENTS - 1}"


def _below_half(value: float) -> str | None:
    return None if value < 0.5 else "a Poisson's ratio must be below 0.5 (0.5 is incompressible: K is infinite)"


def _points(name: str) -> tuple[Field, ...]:
    """The keys of a profile given as digitised points (kneedae/profiles.py)."""
    return (
        Field("points", "points", unit="m", in_model=False, optional=True, max_length=MAX_POINTS,
              doc=f"digitised points of the {name} profile: [[x, y], ...] or a CSV file of x, y"),
        Field("points_degree", unit="1", lower=1.0, upper=MAX_PROFILE_COEFFICIENTS - 1.0, in_model=False, optional=True,
              check=_degree, doc="degree of the polynomial fitted to the points (default: that of the profile)"),
        Field("points_tolerance", unit="m", lower=0.0, lower_open=True, upper=0.01, in_model=False, optional=True,
              doc="largest RMS residual of the fit to the points (default 5e-4 m)"),
    )


#: Physical ranges shared by several keys. A knee's lengths are centimetres: half a metre either way bounds
#: every insertion, domain and contact abscissa; a profile coefficient beyond 1e10 m^(1-i) is a typing slip.
MAX_LENGTH = 0.5
MAX_COEFFICIENT = 1e10
#: Strains of ligaments are a few per cent (they rupture near 15 %); half the length either way is no ligament.
MAX_STRAIN = 0.5
#: Forces: 1e5 N is some 150 body weights, beyond any load a knee meets.
MAX_FORCE = 1e5
#: The largest magnitude of a load's moment (N m), as a pulse's or a table's.
MAX_MOMENT = 1e4
#: Step sizes: below 1e-8 s a run of the paper's length is 2e7 steps (beyond :data:`MAX_STEPS`); above 0.1 s no
#: pulse is resolved.
MIN_DT, MAX_DT = 1e-8, 0.1

#: The compliant contact laws' keys (docs/model.md#compliant-contact), in the model under those laws only.
_COMPLIANT = ("compliant",)
_DAMPED = ("compliant", "elastic-foundation")
_FOUNDATION = ("elastic-foundation",)
CONTACT: tuple[Field, ...] = (
    Field("law", "choice", choices=CONTACT_LAWS, in_model=False, default="rigid", doc="contact law"),
    Field("stiffness", unit="N/m^exponent", lower=0.0, lower_open=True, upper=1e15, default=5.83e7, laws=_COMPLIANT,
          doc="k of N = k delta^n (1 + chi d(delta)/dt)"),
    Field("exponent", lower=1.0, upper=3.0, default=1.5, laws=_COMPLIANT, doc="n of N = k delta^n"),
    Field("restitution", lower=0.0, upper=1.0, default=1.0, laws=_DAMPED, typical=0.5,
          doc="coefficient of restitution e at the approach speed contact.impact_velocity"),
    Field("impact_velocity", unit="m/s", lower=0.0, lower_open=True, upper=100.0, default=1.0, laws=_DAMPED,
          doc="approach speed v_ref of the restitution: chi = 3 (1 - e^2) / (4 v_ref)"),
    Field("modulus", unit="Pa", lower=0.0, lower_open=True, upper=1e12, default=5e6, laws=_FOUNDATION,
          doc="cartilage elastic modulus E"),
    Field("poisson", lower=0.0, upper=0.5, default=0.45, laws=_FOUNDATION, check=_below_half, typical=0.1,
          doc="cartilage Poisson's ratio (below 0.5)"),
    Field("thickness", unit="m", lower=0.0, lower_open=True, upper=0.1, default=0.006, laws=_FOUNDATION,
          doc="cartilage thickness, both layers together"),
    Field("width", unit="m", lower=0.0, lower_open=True, upper=MAX_LENGTH, default=0.0528, laws=_FOUNDATION,
          doc="width of the contact across the sagittal plane (both condyles)"),
)


#: The tables of a parameter set and their fields, in file order (``ligaments`` apart).
SECTIONS: dict[str, tuple[Field, ...]] = {
    "femur": (_profile("femoral"), _domain("femoral"), *_points("femoral")),
    "tibia": (_profile("tibial"), _domain("tibial"), *_points("tibial")),
    "body": (
        Field("mass", unit="kg", lower=1.0, upper=1000.0, doc="body mass"),
        Field("leg_mass_fraction", lower=0.0, lower_open=True, upper=0.5, doc="shank (and foot) mass / body mass"),
        Field("tibia_length", unit="m", lower=0.05, upper=1.0, doc="tibia length (centre of mass at its half)"),
        Field("gyration_ratio", lower=0.0, lower_open=True, upper=1.0,
              doc="radius of gyration about the centre of mass / tibia length"),
    ),
    "load": (
        Field("shape", "choice", choices=LOAD_SHAPES, in_model=False, doc="load shape"),
        Field("peak", unit="N", lower=0.0, upper=MAX_FORCE, typical=10.0, fit_log=True,
              doc="the maximum of the impulse force"),
        Field("duration", unit="s", lower=0.0, lower_open=True, upper=60.0, doc="duration t0 of the pulse"),
        Field("direction", "vector", lower=-1e3, upper=1e3, length=2, check=_direction,
              doc="direction of the force at the centre of mass (normalised)"),
        Field("moment", unit="N m", lower=-MAX_MOMENT, upper=MAX_MOMENT, typical=1.0,
              doc="external moment about the centre of mass, applied with the pulse shape"),
        # Under load.shape = "table" only (its ``laws`` are the shapes it enters the model under).
        Field("table", "table", unit="s, N, N, N m", optional=True, laws=("table",),
              doc="tabulated load: rows [t, fx, fy(, moment)] or a CSV file with columns t, fx, fy(, moment)"),
    ),
    "friction": (
        Field("mu", lower=0.0, upper=2.0, typical=0.01, doc="Coulomb friction coefficient"),
        Field("slip_velocity", unit="m/s", lower=1e-9, upper=10.0,
              doc="slip velocity v_eps of the regularised Coulomb law"),
    ),
    "contact": CONTACT,
    "gravity": (Field("vector", "vector", unit="m/s^2", lower=-100.0, upper=100.0, length=2,
                      doc="gravitational acceleration in the fixed frame"),),
    "initial": (
        Field("flexion_deg", unit="deg", lower=-FLEXION_LIMIT, upper=FLEXION_LIMIT, in_model=False, typical=10.0,
              doc="flexion at t = 0, in degrees; valid where both profiles have a contact point (-72.33 to "
                  "77.33 deg for the paper's profiles; checked before a run)"),
        Field("tibia_contact", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, in_model=False, typical=0.01,
              doc="contact abscissa xc' on the tibia at t = 0, inside tibia.domain"),
        Field("flexion_rate", unit="deg/s", lower=-5000.0, upper=5000.0, in_model=False, optional=True, typical=10.0,
              doc="flexion's rate d(theta)/dt at t = 0 (> 0 flexing): a knee already moving; absent (0): at rest"),
        Field("slip_velocity", unit="m/s", lower=-10.0, upper=10.0, in_model=False, optional=True, typical=0.01,
              doc="the tibia's sliding velocity over the femur at the contact at t = 0; absent (0): rolling"),
    ),
    "simulation": (
        Field("t_end", unit="s", lower=0.0, lower_open=True, upper=3600.0, in_model=False, doc="end time"),
        Field("dt", unit="s", lower=MIN_DT, upper=MAX_DT, in_model=False,
              doc="step size (the output grid for IDAS)"),
    ),
}
#: Keys of the ``[ligaments]`` table itself (the other entries are ligaments).
LIGAMENTS_TABLE: tuple[Field, ...] = (
    Field("initial_strain", lower=-MAX_STRAIN, upper=MAX_STRAIN, in_model=False, typical=0.01,
          doc="strain of every ligament at the initial pose (sets its reference length)"),
)
#: Keys of each ligament.
LIGAMENT: tuple[Field, ...] = (
    Field("stiffness", unit="N/m^2 (quadratic) or N per unit strain (blankevoort)", lower=0.0, lower_open=True,
          upper=1e12, doc="stiffness K of the force K (L - l)^2 under the quadratic law"),
    # Its two ends (:data:`LIGAMENT_BODIES`): exactly two of these three, each in its body's frame.
    Field("tibia", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2, optional=True,
          doc="insertion, tibial frame"),
    Field("femur", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2, optional=True,
          doc="insertion, fixed frame"),
    Field("patella", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2, optional=True,
          doc="insertion, patella frame (needs [patella]); a ligament has two of tibia, femur, patella"),
    # A tenth either way moves a ligament from slack to several times its force (strains are a few per cent).
    Field("reference_length", unit="m", lower=0.0, lower_open=True, upper=1.0, in_model=False, optional=True,
          fit_range=1.1, doc="reference (slack) length l"),
    Field("law", "choice", choices=LIGAMENT_LAWS, in_model=False, default="quadratic", doc="ligament law"),
    Field("transition_strain", lower=0.0, lower_open=True, upper=1.0, optional=True, laws=("blankevoort",),
          typical=0.05, doc="strain e_t where the toe region ends"),
    Field("damping", unit="N s", lower=0.0, upper=1e4, optional=True, laws=("blankevoort",), typical=0.01,
          doc="damping coefficient c of the force c de/dt"),
    Field("reference_strain", lower=-MAX_STRAIN, upper=MAX_STRAIN, in_model=False, optional=True, typical=0.01,
          doc="strain at the initial pose (sets l instead of ligaments.initial_strain)"),
    Field("reference_force", unit="N", lower=0.0, upper=MAX_FORCE, in_model=False, optional=True, typical=10.0,
          doc="force at the initial pose (sets l)"),
)
#: The time courses of a muscle's force (``muscles.<name>.shape``): the load's pulse shapes, a ramp that rises
#: linearly over ``duration`` and then holds (a slow contraction, for quasi-static curves), and a table of the
#: force over time (``muscles.<name>.table``).
MUSCLE_SHAPES = ("engin", "half-sine", "rectangular", "ramp", "table")
#: The muscle shapes that are pulses of ``peak``, ``onset`` and ``duration`` (every one but the table).
MUSCLE_PULSES = MUSCLE_SHAPES[:4]
#: Keys of each muscle (``[muscles.<name>]``): a force of given time course along the line from its tibial
#: insertion to its origin on the femur (docs/model.md#muscles).
MUSCLE: tuple[Field, ...] = (
    Field("origin", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2,
          doc="origin (or the point its line passes over), fixed frame"),
    Field("insertion", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2,
          doc="insertion, in the frame of the body it pulls (muscles.<name>.body)"),
    Field("body", "choice", choices=("tibia", "patella"), in_model=False, default="tibia",
          doc="the body the muscle pulls: the tibia, or the patella (the quadriceps; needs [patella])"),
    Field("shape", "choice", choices=MUSCLE_SHAPES, in_model=False, default="half-sine",
          doc="time course of the force above its tone"),
    # ``laws``: the shapes the key enters the model under (a table's force is its rows').
    Field("peak", unit="N", lower=0.0, upper=MAX_FORCE, default=0.0, laws=MUSCLE_PULSES, typical=10.0,
          doc="force of the contraction above the tone, at its maximum"),
    Field("tone", unit="N", lower=0.0, upper=MAX_FORCE, default=0.0, typical=10.0,
          doc="constant force from t = 0 on (a resting tone, a co-contraction)"),
    Field("onset", unit="s", lower=0.0, upper=3600.0, default=0.0, laws=MUSCLE_PULSES, typical=0.01,
          doc="time at which the contraction starts"),
    Field("duration", unit="s", lower=0.0, lower_open=True, upper=3600.0, default=0.1, laws=MUSCLE_PULSES,
          doc="duration of the contraction (of the rise, for a ramp)"),
    Field("table", "table", unit="s, N", optional=True, laws=("table",),
          doc="tabulated force above the tone: rows [t, force] or a CSV file with columns t, force; linear "
              "between the rows, zero outside them, force >= 0"),
)
#: The patellar tendon's laws: a length constraint (its force the multiplier), a linear spring in tension, or the
#: ligaments' Blankevoort law (a toe region, then linear; damped while stretched and lengthening).
TENDON_LAWS = ("inextensible", "linear", "blankevoort")
#: The laws the quasi-static parts (:mod:`kneedae.patella.parts`) take: a length constraint or a linear spring.
STATIC_TENDON_LAWS = TENDON_LAWS[:2]
#: Keys of the optional ``[patella]`` table: the patella as a third body, its articular profile against the femoral
#: trochlea's, and the patellar tendon to the tibia (docs/model.md#the-patella). A profile is a polynomial in its own
#: profile frame, placed in its body's frame by an origin and an angle.
PATELLA: tuple[Field, ...] = (
    Field("mass", unit="kg", lower=0.0, lower_open=True, upper=10.0, doc="the patella's mass"),
    Field("inertia", unit="kg m^2", lower=0.0, lower_open=True, upper=1.0,
          doc="the patella's moment of inertia about its centre of mass"),
    Field("trochlea", "vector", unit="m^(1-i)", lower=-MAX_COEFFICIENT, upper=MAX_COEFFICIENT, min_length=2,
          max_length=MAX_PROFILE_COEFFICIENTS, doc="the trochlea's profile h(u), increasing powers, its profile frame"),
    Field("trochlea_origin", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2,
          doc="origin of the trochlea's profile frame, fixed frame"),
    Field("trochlea_angle", unit="rad", lower=-10.0, upper=10.0, typical=0.1,
          doc="angle of the trochlea's profile frame to the fixed frame"),
    Field("trochlea_domain", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2, check=_ordered,
          doc="the trochlea's domain [lo, hi] in u"),
    Field("surface", "vector", unit="m^(1-i)", lower=-MAX_COEFFICIENT, upper=MAX_COEFFICIENT, min_length=2,
          max_length=MAX_PROFILE_COEFFICIENTS, doc="the patella's articular profile g(u), increasing powers"),
    Field("surface_origin", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2,
          doc="origin of the patella's profile frame, patella frame"),
    Field("surface_angle", unit="rad", lower=-10.0, upper=10.0, typical=0.1,
          doc="angle of the patella's profile frame to the patella frame"),
    Field("surface_domain", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2, check=_ordered,
          doc="the patella's profile domain [lo, hi] in u"),
    Field("tendon_patella", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2,
          doc="the patellar tendon's attachment on the patella (its distal pole), patella frame"),
    Field("tendon_tibia", "vector", unit="m", lower=-MAX_LENGTH, upper=MAX_LENGTH, length=2,
          doc="the patellar tendon's attachment on the tibia (the tuberosity), tibial frame"),
    Field("tendon_length", unit="m", lower=0.0, lower_open=True, upper=MAX_LENGTH,
          doc="the tendon's length (inextensible) or slack length (linear)"),
    Field("tendon_stiffness", unit="N per unit strain", lower=0.0, lower_open=True, upper=1e9, typical=1e4,
          doc="the tendon's stiffness k of F = k (L - L0) / L0 (linear law; the linear region's under blankevoort)"),
    Field("tendon_transition_strain", lower=0.0, lower_open=True, upper=1.0, default=0.06, laws=("blankevoort",),
          typical=0.05, doc="the tendon's strain e_t where the toe region ends (blankevoort law)"),
    Field("tendon_damping", unit="N s", lower=0.0, upper=1e4, default=0.003, laws=("blankevoort",), typical=0.01,
          doc="the tendon's damping c of the force c de/dt (blankevoort law)"),
    Field("tendon_law", "choice", choices=TENDON_LAWS, in_model=False, default="inextensible",
          doc="the patellar tendon's law"),
    # The patellofemoral contact's law and its numbers, as the tibiofemoral contact's (``contact.*``); a compliant
    # law's keys have no default but its damping's and exponent's (:data:`PF_CONTACT_DEFAULTS`).
    Field("contact_law", "choice", choices=CONTACT_LAWS, in_model=False, default="rigid",
          doc="the patellofemoral contact's law"),
    Field("contact_stiffness", unit="N/m^exponent", lower=0.0, lower_open=True, upper=1e15, optional=True,
          laws=_COMPLIANT, doc="the patellofemoral k of N = k delta^n (1 + chi d(delta)/dt)"),
    Field("contact_exponent", lower=1.0, upper=3.0, optional=True, laws=_COMPLIANT,
          doc="the patellofemoral n of N = k delta^n (default 1.5)"),
    Field("contact_restitution", lower=0.0, upper=1.0, optional=True, laws=_DAMPED, typical=0.5,
          doc="the patellofemoral restitution e at patella.contact_impact_velocity (default 1: undamped)"),
    Field("contact_impact_velocity", unit="m/s", lower=0.0, lower_open=True, upper=100.0, optional=True,
          laws=_DAMPED, doc="the patellofemoral v_ref: chi = 3 (1 - e^2) / (4 v_ref) (default 1 m/s)"),
    Field("contact_modulus", unit="Pa", lower=0.0, lower_open=True, upper=1e12, optional=True, laws=_FOUNDATION,
          doc="the patellofemoral cartilage's elastic modulus E"),
    Field("contact_poisson", lower=0.0, upper=0.5, optional=True, laws=_FOUNDATION, check=_below_half, typical=0.1,
          doc="the patellofemoral cartilage's Poisson's ratio (below 0.5)"),
    Field("contact_thickness", unit="m", lower=0.0, lower_open=True, upper=0.1, optional=True, laws=_FOUNDATION,
          doc="the patellofemoral cartilage's thickness, both layers together"),
    Field("contact_width", unit="m", lower=0.0, lower_open=True, upper=MAX_LENGTH, optional=True, laws=_FOUNDATION,
          doc="the patellofemoral contact's width across the sagittal plane"),
)
#: A compliant patellofemoral law's keys filled in where absent (the tibiofemoral contact's defaults); its others
#: (the stiffness, or the foundation's cartilage and width) must be given.
PF_CONTACT_DEFAULTS = {"contact_exponent": 1.5, "contact_restitution": 1.0, "contact_impact_velocity": 1.0}
#: The Blankevoort law's defaults, filled in for a ligament of that law (OpenSim's Blankevoort1991Ligament).
BLANKEVOORT_DEFAULTS = {"transition_strain": 0.06, "damping": 0.003}
#: The bodies a ligament may join, each an insertion key of its table (``ligaments.<name>.patella``): a ligament
#: gives exactly two. Its ends are taken in this order (:func:`ligament_ends`): the first end is on a moving body,
#: and the force pulls it towards the second (docs/model.md#ligaments).
LIGAMENT_BODIES = ("tibia", "patella", "femur")
#: The keys that set a ligament's reference (slack) length; at most one per ligament.
REFERENCE_KEYS = ("reference_length", "reference_strain", "reference_force")


def field_of(key: str) -> Field | None:
    """The field of a dotted key (``body.mass``, ``ligaments.MC.stiffness``, ``femur.profile[2]``)."""
    parts = key.split("[")[0].split(".")
    if parts[0] == "patella":
        return next((f for f in PATELLA if f.name == parts[1]), None) if len(parts) == 2 else None
    if parts[0] == "muscles":
        return next((f for f in MUSCLE if f.name == parts[-1]), None) if len(parts) == 3 else None
    if parts[0] == "ligaments":
        table = LIGAMENTS_TABLE if len(parts) == 2 else LIGAMENT if len(parts) == 3 else ()
        return next((f for f in table if f.name == parts[-1]), None)
    if len(parts) != 2:
        return None
    return next((f for f in SECTIONS.get(parts[0], ()) if f.name == parts[1]), None)


def entry_field(key: str) -> Field | None:
    """The field of one number of a table (``muscles.<name>.table.force[i]``, ``load.table.fx[i]``), which
    :func:`field_of` does not give (the table's own field is the whole table): a number bounded below by 0 in a
    column whose entries must be >= 0 (a muscle's force: a muscle pulls; the table's columns own the rule,
    :data:`kneedae.loads.MUSCLE_TABLE`) and in its times (they increase from >= 0), and a force or moment within
    its column's magnitude (:attr:`kneedae.loads.Columns.limits`); None for any other key. A fit reads its
    bounds."""
    from .loads import columns_of  # the tables' own module

    head, _, column = key.split("[")[0].rpartition(".")
    columns = columns_of(head)
    if columns is None or column not in columns.names or not key.endswith("]"):
        return None
    unit = "s" if column == "t" else "N m" if column == "moment" else "N"
    if column == "t":  # times increase from >= 0: each is >= 0
        return Field(column, unit=unit, lower=0.0, typical=0.01, doc=f"{head} time entry")
    bound = next((b for name, b, _ in columns.limits if name == column), None)  # the columns' own magnitude
    if column in columns.nonnegative:
        return Field(column, unit=unit, lower=0.0, upper=bound, typical=10.0, doc=f"{head} {column} entry")
    return Field(column, unit=unit, lower=None if bound is None else -bound, upper=bound, typical=10.0,
                 doc=f"{head} {column} entry")


def model_keys(data: dict[str, Any]) -> list[str]:
    """The model's parameter vector keys for a (validated) parameter set, in schema order."""
    keys: list[str] = []
    for section, fields in SECTIONS.items():
        if section == "body":  # ligaments come between the profiles and the body, as in a file
            for name in ligament_names(data["ligaments"]):
                table = data["ligaments"][name]
                for f in LIGAMENT:  # (an end the ligament does not have is not in it)
                    if f.in_model and f.name in table and (not f.laws or table["law"] in f.laws):
                        keys += f.entries(f"ligaments.{name}.{f.name}", table[f.name])
        law = data[section].get("law", data[section].get("shape"))  # the load's fields follow its shape
        for f in fields:
            if f.in_model and (not f.laws or law in f.laws):
                keys += f.entries(f"{section}.{f.name}", data[section][f.name])
    for name, table in data.get("muscles", {}).items():  # last: a set without muscles keeps its vector
        for f in MUSCLE:
            if f.in_model and (not f.laws or table["shape"] in f.laws):
                keys += f.entries(f"muscles.{name}.{f.name}", table[f.name])
    if "patella" in data:  # after the muscles: a two-body set keeps its vector
        # A field's laws are the tendon's or the patellofemoral contact's (their words differ).
        laws = (data["patella"]["tendon_law"], data["patella"].get("contact_law", "rigid"))
        keys += [k for f in PATELLA if f.in_model and (not f.laws or any(law in f.laws for law in laws))
                 for k in f.entries(f"patella.{f.name}", data["patella"][f.name])]
    return keys


def ligament_ends(table: dict[str, Any]) -> tuple[str, str]:
    """The two bodies a (validated) ligament's table joins, in the order of :data:`LIGAMENT_BODIES`: ``("tibia",
    "femur")`` for the paper's ligaments."""
    first, second = (body for body in LIGAMENT_BODIES if body in table)
    return first, second


def ligament_names(table: dict[str, Any]) -> list[str]:
    """The ligaments of a ``[ligaments]`` table, in file order."""
    own = {f.name for f in LIGAMENTS_TABLE}
    return [k for k in table if k not in own]


def known_keys(ligaments: list[str] | tuple[str, ...] = (), muscles: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Every dotted key of a parameter set whose ligaments are ``ligaments`` (and muscles ``muscles``), in file
    order."""
    keys = [f"{section}.{f.name}" for section, fields in SECTIONS.items() for f in fields]
    keys += [f"ligaments.{f.name}" for f in LIGAMENTS_TABLE]
    keys += [f"ligaments.{name}.{f.name}" for name in ligaments for f in LIGAMENT]
    keys += [f"muscles.{name}.{f.name}" for name in muscles for f in MUSCLE]
    keys += [f"patella.{f.name}" for f in PATELLA]
    return keys


def undefined_part(key: str, data: dict[str, Any], where: str | None = None) -> str | None:
    """Why ``key`` names nothing when it is a key of a ligament or muscle the set does not define
    (``muscles.HAM.peak`` without ``[muscles.HAM]``), else None; ``where``: how the caller's set is defined
    (default: a parameter file or the overrides, ``--set`` on the command line)."""
    parts = key.split("[")[0].split(".")
    if len(parts) != 3 or parts[0] not in ("ligaments", "muscles") or field_of(key) is None:
        return None
    kind = parts[0][:-1]
    if parts[1] in data.get(parts[0], {}):
        return None
    needs = "stiffness and two of tibia, femur, patella" if kind == "ligament" else "origin and insertion"
    where = where or f"the parameter file or by {option('overrides', flag='--set')}"
    return (f"the parameter set has no {kind} {parts[1]}: define [{parts[0]}.{parts[1]}] (with its {needs}) in "
            f"{where} first")


def did_you_mean(key: str, candidates: list[str] | tuple[str, ...]) -> str:
    """``"; did you mean friction.mu?"`` for the candidate closest to ``key``, or ``""`` when none is close."""
    import difflib  # only when a key is wrong

    folded = {c.lower(): c for c in candidates}
    close = [folded[key.lower()]] if key.lower() in folded else difflib.get_close_matches(key, list(candidates), n=1,
                                                                                         cutoff=0.6)
    if not close:  # a key whose last part alone is right (``mu`` for ``friction.mu``)
        tail = key.rpartition(".")[2]
        close = [c for c in candidates if c.rpartition(".")[2] == tail][:1]
    return f"; did you mean {close[0]}?" if close and close[0] != key else ""
