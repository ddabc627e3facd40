"""The ligament laws (docs/model.md#ligaments), as expressions the model builds its Functions from.

Each law gives, from a ligament's length L, its lengthening rate dL/dt and its slack (reference) length
l, the tension it pulls with, its elastic energy and the power its damping takes out of the motion.
The functions take CasADi expressions (or floats) and return CasADi expressions; nothing here is
numeric code of its own, so the model, the initial state and the fit all use the same law.

- ``quadratic`` (the paper): F = K max(L - l, 0)^2, no damping.
- ``blankevoort`` (Blankevoort & Huiskes 1991, as OpenSim's ``Blankevoort1991Ligament``): with the strain
  e = L / l - 1, a quadratic toe F = k e^2 / (2 e_t) up to the transition strain e_t, linear
  F = k (e - e_t / 2) above it, and a damping force c de/dt while the ligament is stretched and
  lengthening, faded in over the first 1% of strain by a quintic step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

#: The strain over which the damping force fades in (OpenSim: SimTK::Function::Step(0, 1, 0, 0.01)).
DAMPING_FADE_STRAIN = 0.01


@dataclass(frozen=True)
class Tension:
    """What a ligament law gives: the tension (N), its elastic energy (J), its damping power (W, <= 0),
    and the strain (L / l - 1)."""

    force: Any
    energy: Any
    damping_power: Any
    strain: Any


def quadratic(stiffness: Any, length: Any, slack: Any) -> Tension:
    """The paper's law, F = K max(L - l, 0)^2, energy K max(L - l, 0)^3 / 3."""
    stretch = ca.fmax(length - slack, 0)
    return Tension(stiffness * stretch**2, stiffness * stretch**3 / 3, 0, length / slack - 1)


def smooth_step(x: Any) -> Any:
    """0 for x <= 0, 1 for x >= 1, and 10 x^3 - 15 x^4 + 6 x^5 between (SimTK's stepUp: first and second
    derivatives zero at both ends)."""
    inside = x**3 * (10 + x * (6 * x - 15))
    return ca.if_else(x <= 0, 0, ca.if_else(x >= 1, 1, inside))


def blankevoort_spring(stiffness: Any, transition: Any, strain: Any) -> tuple[Any, Any]:
    """The elastic force of the Blankevoort law and its energy per unit slack length, at ``strain``.

    F = 0 (e <= 0), k e^2 / (2 e_t) (0 < e < e_t), k (e - e_t / 2) (e >= e_t): force and slope k e / e_t
    continuous at 0 and at e_t. Energy per slack length: k e^3 / (6 e_t) in the toe,
    k (e^2 / 2 - e_t e / 2 + e_t^2 / 6) above.
    """
    toe = ca.fmax(ca.fmin(strain, transition), 0)  # the strain inside the toe (0 when slack)
    linear = strain >= transition
    force = ca.if_else(linear, stiffness * (strain - transition / 2), stiffness * toe**2 / (2 * transition))
    energy = ca.if_else(linear, stiffness * (strain**2 / 2 - transition * strain / 2 + transition**2 / 6),
                        stiffness * toe**3 / (6 * transition))
    return force, energy


def blankevoort(stiffness: Any, transition: Any, damping: Any, length: Any, rate: Any, slack: Any) -> Tension:
    """The Blankevoort law at length ``length`` lengthening at ``rate`` (m/s), slack length ``slack``.

    The damping force c de/dt (c in N s per unit strain) acts only while e > 0 and de/dt > 0, faded in
    over 0 <= e <= :data:`DAMPING_FADE_STRAIN` by :func:`smooth_step`, so the tension is continuous in
    the state (OpenSim's ``Blankevoort1991Ligament::calcDampingForce``).
    """
    strain = length / slack - 1
    strain_rate = rate / slack
    spring, energy = blankevoort_spring(stiffness, transition, strain)
    damper = damping * ca.fmax(strain_rate, 0) * smooth_step(strain / DAMPING_FADE_STRAIN)
    return Tension(spring + damper, slack * energy, -damper * rate, strain)


def blankevoort_strain_at(stiffness: Any, transition: Any, force: Any) -> Any:
    """The strain at which the Blankevoort spring pulls with ``force`` (>= 0): the inverse of
    :func:`blankevoort_spring` (OpenSim's ``calcInverseForceStrainCurve``)."""
    toe_force = stiffness * transition / 2
    return ca.if_else(force <= toe_force, ca.sqrt(2 * transition * force / stiffness),
                      force / stiffness + transition / 2)


def slack_from_force(law: str, stiffness: Any, transition: Any, length: Any, force: Any) -> Any:
    """The slack length that makes a ligament of length ``length`` pull with ``force`` (its spring alone,
    at rest): l = L - sqrt(F / K) for the quadratic law, L / (1 + e(F)) for Blankevoort's."""
    if law == "quadratic":
        return length - ca.sqrt(force / stiffness)
    return length / (1 + blankevoort_strain_at(stiffness, transition, force))
