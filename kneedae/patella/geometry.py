"""The extensor mechanism's geometry: the femoral trochlea, the patella, the patellar tendon, the quadriceps' line.

Every number comes from OpenSim JAM's ``lenhart2015`` knee (Lenhart et al. 2015, J Orthop Res 33:1244; github
clnsmith/opensim-jam, commit fb77705), derived by ``studies/patella_geometry.py`` and carried into the paper's
frames (docs/patellofemoral.md#joining-the-frames): the fixed (femoral) frame of docs/model.md, the tibial frame
at the tibia's centre of mass, and the patella's own frame, whose origin is the patella's centre of mass
(lenhart2015's ``patella_r`` origin) and whose axes are lenhart2015's turned by pi, as the fixed frame is
lenhart2015's femur frame turned by pi. At beta = 0 the patella has lenhart2015's orientation at full extension.

A profile is a polynomial v = g(u) (increasing powers) in its own *profile frame*, placed in its body's frame by an
``origin`` and an ``angle`` (rad): a point (u, g(u)) of it is at origin + R(angle) (u, g(u)) in the body's frame.
The bone lies below its profile (v < g(u)), as for the femur and the tibia (docs/model.md#articular-profiles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..schema import STATIC_TENDON_LAWS as TENDON_LAWS


@dataclass(frozen=True)
class Profile:
    """A polynomial articular profile in its profile frame, placed in its body's frame."""

    origin: tuple[float, float]
    angle: float
    coefficients: tuple[float, ...]
    domain: tuple[float, float]


@dataclass(frozen=True)
class PatellaGeometry:
    """The patellofemoral parameters (SI units; frames in the module's docstring)."""

    #: The femoral trochlea's groove, in the fixed frame.
    trochlea: Profile
    #: The patella's articular surface (its median ridge), in the patella's frame.
    patella: Profile
    #: The patellar tendon: from the patella's distal pole (patella frame) to the tibial tuberosity (tibial frame).
    tendon_patella: tuple[float, float]
    tendon_tibia: tuple[float, float]
    #: Its length (inextensible), or its slack length (linear law).
    tendon_length: float
    #: Its stiffness, N per unit strain (the linear law: F = k (L - L0) / L0 for L > L0).
    tendon_stiffness: float
    tendon_law: str = "inextensible"
    #: The quadriceps: its insertion on the patella (patella frame), and the femoral point its line runs to.
    quadriceps_insertion: tuple[float, float] = (0.0, 0.0)
    quadriceps_origin: tuple[float, float] = (0.0, 0.0)
    #: The patella's mass (kg) and moment of inertia about its centre of mass (kg m^2), for the dynamic model.
    mass: float = 0.0
    inertia: float = 0.0
    #: The patella's pose (xp, yp, beta) at lenhart2015's reference (full extension): a starting guess.
    reference_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sources: dict[str, str] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.tendon_law not in TENDON_LAWS:
            raise ParameterError("patella.tendon_law", self.tendon_law, f"the quasi-static extension takes a tendon "
                                 f"{' or '.join(TENDON_LAWS)}")
        if not (self.tendon_length > 0 and math.isfinite(self.tendon_length)):
            raise ParameterError("patella.tendon_length", self.tendon_length, "expected a positive length (m)")
        if not (self.tendon_stiffness > 0 and math.isfinite(self.tendon_stiffness)):
            raise ParameterError("patella.tendon_stiffness", self.tendon_stiffness,
                                 "expected a positive stiffness (N per unit strain)")
        for name in ("trochlea", "patella"):
            prof = getattr(self, name)
            lo, hi = prof.domain
            if not lo < hi or len(prof.coefficients) < 2:
                raise ParameterError(f"patella.{name}", prof.domain, "expected a domain lo < hi and a polynomial")

    def with_(self, **changes: Any) -> PatellaGeometry:
        """A copy with some fields changed (``tendon_law="linear"``, ``tendon_length=0.05``)."""
        return replace(self, **changes)

    # --- the numeric vector g of the CasADi Functions ------------------------------------------

    def keys(self) -> list[str]:
        """The names of the entries of :meth:`vector`, in its order."""
        out = []
        for name in ("trochlea", "patella"):
            prof = getattr(self, name)
            out += [f"{name}.origin[0]", f"{name}.origin[1]", f"{name}.angle"]
            out += [f"{name}.profile[{i}]" for i in range(len(prof.coefficients))]
        for name in ("tendon_patella", "tendon_tibia", "quadriceps_insertion", "quadriceps_origin"):
            out += [f"{name}[0]", f"{name}[1]"]
        return out + ["tendon_length", "tendon_stiffness", "mass", "inertia"]

    def vector(self) -> np.ndarray:
        out: list[float] = []
        for name in ("trochlea", "patella"):
            prof = getattr(self, name)
            out += [*prof.origin, prof.angle, *prof.coefficients]
        for name in ("tendon_patella", "tendon_tibia", "quadriceps_insertion", "quadriceps_origin"):
            out += list(getattr(self, name))
        return np.array(out + [self.tendon_length, self.tendon_stiffness, self.mass, self.inertia], dtype=float)

    def structure(self) -> tuple[int, int, str]:
        """What the built Functions depend on beyond numbers: the profiles' degrees and the tendon law."""
        return (len(self.trochlea.coefficients) - 1, len(self.patella.coefficients) - 1, self.tendon_law)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Profile):
                value = {"origin": list(value.origin), "angle": value.angle,
                         "coefficients": list(value.coefficients), "domain": list(value.domain)}
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out


#: Where each number comes from (docs/patellofemoral.md#geometry-and-sources).
SOURCES = {
    "trochlea": "lenhart2015 femur subchondral bone mesh, sagittal section z = 3 mm (the groove's deepest line), "
                "outer outline from the intercondylar notch to its proximal end; fixed frame by the join; "
                "quartic in its chord frame, rms 0.23 mm",
    "patella": "lenhart2015 patella cartilage mesh, sagittal section z = -1 mm (the median ridge), posterior "
               "outline; parabola in its chord frame, rms 0.42 mm",
    "tendon": "lenhart2015 patellar tendon, strands PT1-PT6: mean of their patellar and tibial points; "
              "length the mean of their slack lengths (40.6-51.9 mm, mean 46.9 mm; the centroid line is 46.8 mm "
              "long at lenhart2015's reference pose); stiffness 6 x 3000 N per unit strain",
    "quadriceps": "lenhart2015 recfem_r, vasint_r, vaslat_r, vasmed_r: the max-isometric-force weighted mean of "
                  "their last patellar points, and of their unit lines at the patella towards the point before "
                  "(hip neutral), the origin 150 mm along that mean line",
    "mass": "lenhart2015 patella_r body: mass 0.398 kg, Izz 6.04e-5 kg m^2",
    "join": "lenhart2015 tibia_proximal_r shifted onto the paper's tibial frame (medial plateau on f2 at x' = 0); "
            "femur_distal_r turned by pi and placed so lenhart2015's full extension (knee coordinates 0) is the "
            "paper's contact pose at 0 deg",
}

#: The geometry derived from lenhart2015 (``python studies/patella_geometry.py``), in the paper's frames.
LENHART2015 = PatellaGeometry(
    trochlea=Profile(
        origin=(-0.00537309, 0.0135687), angle=0.6985492171764286,
        coefficients=(0.009705230465207533, 0.09070905041689269, -3.1417427781562424, -363.6417698015495,
                      -110693.74867835159),
        domain=(-0.01652350258063618, 0.016523502580636184),
    ),
    patella=Profile(
        origin=(0.01010147, -0.00161275), angle=-1.5462746638453728,
        coefficients=(0.003941538586394519, -0.06294897436808419, -17.63507887186661),
        domain=(-0.0143271862477158, 0.0143271862477158),
    ),
    tendon_patella=(-0.00398825, 0.01190503),
    tendon_tibia=(0.03246904, 0.18878622),
    tendon_length=0.046921716666666675,
    tendon_stiffness=18000.0,
    quadriceps_insertion=(-0.00040428, -0.01540622),
    quadriceps_origin=(-0.01576977, -0.15377044),
    mass=0.3981164383561643,
    inertia=6.043203371970493e-05,
    reference_pose=(-0.03627112, 0.01017182, 0.0),
    sources=SOURCES,
)


def from_parameters(params: Any, tendon_law: str | None = None) -> PatellaGeometry:
    """The geometry of a parameter set's ``[patella]`` table (docs/model.md#the-patella); the quadriceps' points are
    those of its first muscle on the patella (zeros without one). ``tendon_law`` replaces the set's (the quasi-static
    parts take an inextensible or a linear tendon: a Blankevoort tendon is refused naming ``patella.tendon_law``)."""
    quadriceps = next((m for m in params.muscle_names if params[f"muscles.{m}.body"] == "patella"), None)
    insertion, origin = (0.0, 0.0), (0.0, 0.0)
    if quadriceps is not None:
        insertion = tuple(params[f"muscles.{quadriceps}.insertion"])
        origin = tuple(params[f"muscles.{quadriceps}.origin"])
    return PatellaGeometry(
        trochlea=Profile(tuple(params["patella.trochlea_origin"]), params["patella.trochlea_angle"],
                         tuple(params["patella.trochlea"]), tuple(params["patella.trochlea_domain"])),
        patella=Profile(tuple(params["patella.surface_origin"]), params["patella.surface_angle"],
                        tuple(params["patella.surface"]), tuple(params["patella.surface_domain"])),
        tendon_patella=tuple(params["patella.tendon_patella"]), tendon_tibia=tuple(params["patella.tendon_tibia"]),
        tendon_length=params["patella.tendon_length"], tendon_stiffness=params["patella.tendon_stiffness"],
        tendon_law=params["patella.tendon_law"] if tendon_law is None else tendon_law, mass=params["patella.mass"],
        inertia=params["patella.inertia"],
        quadriceps_insertion=insertion, quadriceps_origin=origin,
    )
