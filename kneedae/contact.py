"""The compliant contact laws (docs/model.md#compliant-contact), as expressions the model builds from.

The penetration delta of the two profiles along the femur's normal at their closest points, and its
rate, give the normal force N of a compliant contact:

- ``compliant``: Hunt & Crossley's form N = k delta^n (1 + chi d(delta)/dt), with
  chi = 3 (1 - e^2) / (4 v_ref): Lankarani & Nikravesh's hysteresis factor at a fixed reference approach
  speed v_ref, so that the law has no history (docs/model.md#contact-damping-without-history);
- ``elastic-foundation``: a cartilage layer of modulus E, Poisson's ratio nu and thickness h (both
  layers together) on rigid bone, of width b across the sagittal plane, pressed by a profile of relative
  radius R (Bei & Fregly 2004's lumped linear foundation, integrated over the contact length):
  N = (4 sqrt(2) / 3) (b K / h) sqrt(R) delta^(3/2), K = E (1 - nu) / ((1 + nu)(1 - 2 nu)), with the
  same damping factor.

N = 0 when the profiles are apart, and never negative (a damping force that would pull is cut to 0);
the law is continuous, and for n > 1 continuously differentiable, in the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca

#: The contact laws (``contact.law``); the first is the paper's rigid contact.
CONTACT_LAWS = ("rigid", "compliant", "elastic-foundation")
#: The elastic foundation's force coefficient: N = FOUNDATION * (b K / h) sqrt(R) delta^(3/2).
FOUNDATION = 4 * math.sqrt(2) / 3
#: Below this relative curvature (1/m) of the two profiles the elastic foundation takes it as this:
#: a conforming contact (R -> infinity), which the parabolic gap of the law cannot describe.
MIN_RELATIVE_CURVATURE = 1e-3


@dataclass(frozen=True)
class Normal:
    """A compliant law's normal force (N), its elastic part, the elastic energy (J), and the power of its
    damping on the tibia (W, <= 0)."""

    force: Any
    elastic: Any
    energy: Any
    damping_power: Any


def positive_power(x: Any, n: Any) -> Any:
    """max(x, 0)^n, written so that its derivatives in x and n are finite (0) where x <= 0."""
    return ca.if_else(x > 0, ca.exp(n * ca.log(x)), 0)


def damping_factor(restitution: Any, impact_velocity: Any) -> Any:
    """chi = 3 (1 - e^2) / (4 v_ref) (s/m): Lankarani & Nikravesh's hysteresis factor for an approach speed
    v_ref."""
    return 3 * (1 - restitution**2) / (4 * impact_velocity)


def hunt_crossley(stiffness: Any, exponent: Any, chi: Any, delta: Any, rate: Any) -> Normal:
    """N = max(k delta^n (1 + chi rate), 0) for delta > 0, else 0; rate = d(delta)/dt (> 0: approaching)."""
    elastic = stiffness * positive_power(delta, exponent)
    force = ca.fmax(elastic * (1 + chi * rate), 0)
    energy = stiffness * positive_power(delta, exponent + 1) / (exponent + 1)
    # The normal force's power on the tibia is -N rate; its elastic part is -d(energy)/dt.
    return Normal(force, elastic, energy, -(force - elastic) * rate)


def foundation_stiffness(modulus: Any, poisson: Any, thickness: Any, width: Any, curvature: Any) -> Any:
    """k of the elastic foundation (N/m^1.5) for the relative curvature ``curvature`` (1/m) of the profiles."""
    aggregate = modulus * (1 - poisson) / ((1 + poisson) * (1 - 2 * poisson))
    radius = 1 / ca.fmax(curvature, MIN_RELATIVE_CURVATURE)
    return FOUNDATION * width * aggregate * ca.sqrt(radius) / thickness


def curvature(second: Any, first: Any) -> Any:
    """The curvature y'' / (1 + y'^2)^(3/2) of a profile y(x)."""
    return second / (1 + first**2) ** 1.5
