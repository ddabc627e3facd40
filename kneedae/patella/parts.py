"""The patellofemoral parts as CasADi expressions, written once (docs/patellofemoral.md#the-parts).

The patella is a rigid body with pose ``qp = (xp, yp, beta)`` in the fixed (femoral) frame: its centre of mass at
(xp, yp) and its frame turned by beta (counter-clockwise positive, as every angle of the model). Its articular
profile, a polynomial in its profile frame inside the patella's frame, touches the femoral trochlea's profile, a
polynomial in its profile frame inside the fixed frame, at one point (rigid contact), as the tibia touches the femur
in docs/model.md#contact-constraints: the unknown abscissae ``sp = (ut, up)`` on the trochlea's and the patella's
profile, compatibility (2 rows) and the common tangent (1), written as the tibiofemoral tangent is, in sin/cos form:

    sin(gamma) (1 + h'(ut) g'(up)) - cos(gamma) (h'(ut) - g'(up)) = 0,   gamma = beta + phi_p - phi_t,

with h the trochlea's and g the patella's polynomial and phi_t, phi_p their profile frames' angles. The contact force
``Np`` (> 0 in compression) acts on the patella along the trochlea's outward normal (from the femur into the patella).

The patellar tendon runs from the patella's distal pole (patella frame) to the tibial tuberosity (tibial frame); its
force ``Ft`` (> 0 in tension) pulls the patella towards the tuberosity and the tibia towards the patella. It is either
inextensible (a length constraint, Ft its multiplier) or a linear spring in tension. The quadriceps pulls the patella
at its insertion with the magnitude ``Fq`` along the line towards its femoral point.

The Functions take the geometry's numeric vector ``g`` (:meth:`PatellaGeometry.vector`), so one build serves every
geometry of the same structure (the profiles' degrees, the tendon law). The dynamic model (docs/model.md#the-patella)
calls them with the parameter set's [patella] entries.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from ..bounded import BoundedCache
from ..symbols import ParameterReader
from .geometry import PatellaGeometry


def _polyval(coefficients: list, x: Any) -> Any:
    value = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        value = value * x + c
    return value


def _rotation(angle: Any) -> Any:
    co, si = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(co, -si), ca.horzcat(si, co))


def _cross(r: Any, f: Any) -> Any:
    return r[0] * f[1] - r[1] * f[0]


class _Reader(ParameterReader):
    """The model's reader of a symbolic parameter vector by key, with the 2-vectors the parts read."""

    def pair(self, key: str) -> Any:
        return ca.vertcat(self[f"{key}[0]"], self[f"{key}[1]"])


class PatellofemoralParts:
    """The patellofemoral expressions for one geometry structure; its attributes are CasADi Functions.

    Attributes
    ----------
    trochlea_geometry(ut, g) -> (point, normal, tangent)
        The trochlea's point at abscissa ut, its unit outward normal (from the femur into the patella) and unit
        tangent (the profile frame's +u), in the fixed frame.
    patella_geometry(qp, up, g) -> (point, normal, tangent)
        The same on the patella's profile, in the fixed frame (normal out of the patella).
    constraints(qp, sp, g) -> C (3)
        Compatibility (2, trochlea point less patella point) and the common tangent (1).
    tendon(q, qp, g) -> (patella_point, tibia_point, length)
        The tendon's ends in the fixed frame (q the tibia's pose) and its length.
    tendon_row(q, qp, Ft, g) -> r (1)
        Inextensible: length - L0. Linear: Ft - k max(length - L0, 0) / L0.
    quadriceps(qp, Fq, g) -> (point, force)
        The quadriceps' insertion in the fixed frame and its force on the patella.
    patella_balance(q, qp, sp, Np, Ft, Fq, g) -> r (3)
        Sum of the forces on the patella (x, y) and of their moments about its centre of mass.
    tendon_on_tibia(q, qp, Ft, g) -> (point, force, moment)
        The tendon's force on the tibia, where it acts, and its moment about the tibia's centre of mass.
    tendon_measures(q, qp, femoral_point, g) -> (angle_deg, moment_arm)
        The tendon's angle to the tibia's long axis (deg, > 0 leaning anteriorly going up) and its moment arm (m)
        about the tibiofemoral contact point ``femoral_point`` (> 0 extends the knee).
    indicators(qp, sp, Np, Ft, g) -> (5)
        Positive while the parts hold: Np (compression), Ft (tension), the two abscissae inside their domains
        (as the distance to the nearer end, given with :attr:`domains`), and the facing of the normals.
    """

    def __init__(self, geometry: PatellaGeometry):
        self.structure = geometry.structure()
        self.keys = geometry.keys()
        self._build(geometry.tendon_law)

    def _build(self, law: str) -> None:
        e = SimpleNamespace()
        g = ca.SX.sym("g", len(self.keys))
        G = _Reader(self.keys, g)
        q, qp, sp = ca.SX.sym("q", 3), ca.SX.sym("qp", 3), ca.SX.sym("sp", 2)
        Np, Ft, Fq, u = ca.SX.sym("Np"), ca.SX.sym("Ft"), ca.SX.sym("Fq"), ca.SX.sym("u")
        lo_t, hi_t, lo_p, hi_p = (ca.SX.sym(n) for n in ("lo_t", "hi_t", "lo_p", "hi_p"))
        rot_t, rot_p = _rotation(G["trochlea.angle"]), _rotation(G["patella.angle"])
        h, gp = G.vector("trochlea.profile"), G.vector("patella.profile")
        h_u, g_u = _polyval(h, u), _polyval(gp, u)
        dh = ca.Function("dh", [u, g], [ca.jacobian(h_u, u)])
        dg = ca.Function("dg", [u, g], [ca.jacobian(g_u, u)])
        hf, gf = ca.Function("h", [u, g], [h_u]), ca.Function("gp", [u, g], [g_u])
        ut, up = sp[0], sp[1]

        # The trochlea, in the fixed frame.
        e.rt = G.pair("trochlea.origin") + rot_t @ ca.vertcat(ut, hf(ut, g))
        h1 = dh(ut, g)
        e.nt = rot_t @ ca.vertcat(-h1, 1) / ca.sqrt(1 + h1**2)
        e.tt = rot_t @ ca.vertcat(1, h1) / ca.sqrt(1 + h1**2)
        # The patella, in the fixed frame.
        rp, beta = qp[:2], qp[2]
        rot_b = _rotation(beta)
        g1 = dg(up, g)
        arm_c = rot_b @ (G.pair("patella.origin") + rot_p @ ca.vertcat(up, gf(up, g)))
        e.rpc = rp + arm_c
        e.np_ = rot_b @ rot_p @ ca.vertcat(-g1, 1) / ca.sqrt(1 + g1**2)
        e.tp = rot_b @ rot_p @ ca.vertcat(1, g1) / ca.sqrt(1 + g1**2)
        gamma = beta + G["patella.angle"] - G["trochlea.angle"]
        tangent = ca.sin(gamma) * (1 + h1 * g1) - ca.cos(gamma) * (h1 - g1)
        C = ca.vertcat(e.rt - e.rpc, tangent)

        # The tendon and the quadriceps.
        rot_a = _rotation(q[2])
        arm_pole = rot_b @ G.pair("tendon_patella")
        pole = rp + arm_pole
        arm_tub = rot_a @ G.pair("tendon_tibia")
        tuberosity = q[:2] + arm_tub
        d = tuberosity - pole
        length = ca.norm_2(d)
        L0, k = G["tendon_length"], G["tendon_stiffness"]
        row = length - L0 if law == "inextensible" else Ft - k * ca.fmax(length - L0, 0) / L0
        f_tendon = Ft * d / length  # on the patella, towards the tuberosity
        arm_q = rot_b @ G.pair("quadriceps_insertion")
        line = G.pair("quadriceps_origin") - (rp + arm_q)
        f_quad = Fq * line / ca.norm_2(line)
        f_contact = Np * e.nt
        balance = ca.vertcat(
            f_quad + f_tendon + f_contact,
            _cross(arm_q, f_quad) + _cross(arm_pole, f_tendon) + _cross(arm_c, f_contact),
        )

        self.trochlea_geometry = ca.Function("trochlea_geometry", [ut, g], [e.rt, e.nt, e.tt],
                                             ["ut", "g"], ["point", "normal", "tangent"])
        self.patella_geometry = ca.Function("patella_geometry", [qp, up, g], [e.rpc, e.np_, e.tp],
                                            ["qp", "up", "g"], ["point", "normal", "tangent"])
        self.constraints = ca.Function("pf_constraints", [qp, sp, g], [C], ["qp", "sp", "g"], ["C"])
        self.tendon = ca.Function("tendon", [q, qp, g], [pole, tuberosity, length], ["q", "qp", "g"],
                                  ["patella_point", "tibia_point", "length"])
        self.tendon_row = ca.Function("tendon_row", [q, qp, Ft, g], [row], ["q", "qp", "Ft", "g"], ["r"])
        self.quadriceps = ca.Function("quadriceps", [qp, Fq, g], [rp + arm_q, f_quad], ["qp", "Fq", "g"],
                                      ["point", "force"])
        self.patella_balance = ca.Function("patella_balance", [q, qp, sp, Np, Ft, Fq, g], [balance],
                                           ["q", "qp", "sp", "Np", "Ft", "Fq", "g"], ["r"])
        self.tendon_on_tibia = ca.Function("tendon_on_tibia", [q, qp, Ft, g],
                                           [tuberosity, -f_tendon, _cross(arm_tub, -f_tendon)],
                                           ["q", "qp", "Ft", "g"], ["point", "force", "moment"])
        # The tendon's angle to the tibia's long axis and its moment arm about the tibiofemoral contact point.
        femoral_point = ca.SX.sym("femoral_point", 2)
        unit = (pole - tuberosity) / length  # from the tuberosity to the patella's pole
        ex, ey = ca.vertcat(ca.cos(q[2]), ca.sin(q[2])), ca.vertcat(-ca.sin(q[2]), ca.cos(q[2]))
        angle = ca.atan2(ca.dot(unit, ex), ca.dot(unit, ey)) * 180 / ca.pi  # > 0: leaning anteriorly going up
        moment_arm = _cross(tuberosity - femoral_point, unit)  # > 0 extends the knee
        self.tendon_measures = ca.Function("tendon_measures", [q, qp, femoral_point, g], [angle, moment_arm],
                                           ["q", "qp", "femoral_point", "g"], ["angle_deg", "moment_arm"])
        domains = ca.vertcat(lo_t, hi_t, lo_p, hi_p)
        inside = ca.vertcat(ca.fmin(ut - lo_t, hi_t - ut), ca.fmin(up - lo_p, hi_p - up))
        self.indicators = ca.Function("pf_indicators", [qp, sp, Np, Ft, g, domains],
                                      [ca.vertcat(Np, Ft, inside, -ca.dot(e.nt, e.np_))],
                                      ["qp", "sp", "Np", "Ft", "g", "domains"], ["indicators"])

    def tendon_reach(self, q: Any, g: Any, domains: Any, samples: int = 61) -> tuple[float, float]:
        """The least and the greatest distance from the tibial tuberosity (the tibia at pose ``q``) to the patella's
        distal pole, over every patella touching the trochlea: at any abscissae in ``domains`` (lo_t, hi_t, lo_p,
        hi_p) and any turn (the pole then lies on a circle about the trochlea's point). Sampled on a grid, so a
        bound of the tendon's length at a pose of rest, not an exact one."""
        zero = np.zeros(3)
        pole, tuberosity, _ = (np.array(v).ravel() for v in self.tendon(q, zero, g))
        ut = np.linspace(domains[0], domains[1], samples)
        up = np.linspace(domains[2], domains[3], samples)
        trochlea = np.array(self.trochlea_geometry.map(samples)(ut, g)[0]).T  # (samples, 2)
        surface = np.array(self.patella_geometry.map(samples)(np.tile(zero, (samples, 1)).T, up, g)[0]).T
        centre = np.linalg.norm(trochlea - tuberosity, axis=1)[:, None]  # tuberosity to the trochlea's point
        radius = np.linalg.norm(pole - surface, axis=1)[None, :]  # the patella's point to its pole
        return float(np.min(np.abs(centre - radius))), float(np.max(centre + radius))



#: How far outside its sampled reach (:meth:`PatellofemoralParts.tendon_reach`) a tendon's length is before it is
#: named as the reason no patella finds a pose: beyond the grid's sampling error.
REACH_MARGIN = 0.05


def tendon_out_of_reach(length: float, reach: tuple[float, float], inextensible: bool) -> bool:
    """Whether a tendon of slack ``length`` can hold no patella on the trochlea: an inextensible one shorter or
    longer than every pose allows, a spring (which stretches) slack at every pose."""
    lo, hi = reach
    return length > (1 + REACH_MARGIN) * hi or (inextensible and length < (1 - REACH_MARGIN) * lo)


def tendon_reach_reason(reach: tuple[float, float], where: str, inextensible: bool) -> str:
    """Why a tendon out of ``reach`` holds no patella, at ``where`` (the tibia's flexion)."""
    span = f"{reach[0] * 1000:.3g} to {reach[1] * 1000:.3g} mm"
    if inextensible:
        return (f"the tendon cannot hold a patella on the trochlea at {where}: every such pose puts the patella's "
                f"pole {span} from the tibial tuberosity")
    return (f"the tendon is slack at every pose of a patella on the trochlea at {where} (its pole lies {span} from "
            "the tibial tuberosity), so nothing holds the patella against the quadriceps")

#: The indicators of :attr:`PatellofemoralParts.indicators`: what stops holding where each reaches zero.
INDICATORS = (
    ("pf-lift-off", "patellofemoral contact force Np <= 0: the patella leaves the trochlea"),
    ("tendon-slack", "patellar tendon force Ft <= 0: the tendon goes slack"),
    ("trochlea-domain", "the patellofemoral contact point left the trochlea's domain"),
    ("patella-domain", "the patellofemoral contact point left the patella's domain"),
    ("pf-facing", "the profiles' normals do not face each other"),
)

#: Patellofemoral structures whose parts are kept (twice the models a :class:`kneedae.cache.Cache` keeps by
#: default: a model's parts are rebuilt only after many structures).
MAX_PARTS = 32
_CACHE: BoundedCache[tuple, PatellofemoralParts] = BoundedCache(MAX_PARTS)


def parts(geometry: PatellaGeometry) -> PatellofemoralParts:
    """The built parts for ``geometry``'s structure (built once per structure, under the cache's lock)."""
    return _CACHE.get_or_build(geometry.structure(), lambda: PatellofemoralParts(geometry), exclusive=True)
