"""Profile likelihood: intervals where the model is nonlinear in its parameters, and identifiability classes.

The profile of a free parameter holds it at a sequence of values away from the fit, on each side,
and minimises the objective ``1/2 sum r^2`` (weighted residuals, the noise levels of the fit) over the
others at each; ``delta`` is the rise of that minimum above the fit's. A value is inside the 95 %
profile interval while ``delta`` stays below the threshold of :func:`~.statistics.profile_threshold`
(pointwise: one parameter at a time). Steps adapt so that ``delta`` rises by about a sixth of the
threshold per point, within a factor 2 of the step before; each point starts from the one before,
the others extrapolated along the profile. The crossing is refined by the secant rule on
sqrt(delta) until within 1e-3 of the threshold. A side ends at the threshold, at the bound of the
search, after :data:`MAX_POINTS` points, or at a point whose minimisation did not converge (recorded
with its status). The classes (Raue et al., Bioinformatics 25, 2009):

- identifiable: the threshold is crossed on both sides (a finite interval);
- practically non-identifiable: the profile stays below the threshold on a side, up to the bound, and
  is not flat;
- structurally non-identifiable: it stays below on both sides and is flat (``delta`` below
  :data:`FLAT` everywhere): the data do not change with the parameter, or others make up for it;
- unresolved: a side ended before either (a failed point, too many points).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .engines import Engine
from .free import FreeParameter

#: Points on each side of a profile at most.
MAX_POINTS = 40
#: A profile whose rise stays below this fraction of the threshold on both sides is flat.
FLAT = 1e-3
#: The crossing of the threshold is refined until ``delta`` is within this fraction of it.
CROSSING_TOLERANCE = 1e-3
#: The identifiability classes.
IDENTIFIABLE, PRACTICAL, STRUCTURAL, UNRESOLVED = ("identifiable", "practically non-identifiable",
                                                   "structurally non-identifiable", "unresolved")


@dataclass
class Point:
    """One point of a profile: the scaled value ``u``, the rise ``delta``, all scaled values ``w`` there."""

    u: float
    delta: float
    w: np.ndarray
    status: str
    converged: bool


@dataclass
class Side:
    """One side of a profile: its points outward, where it crossed the threshold (scaled; None if it did
    not) and why it ended (``threshold``, ``bound``, ``points``, ``failed``)."""

    points: list[Point]
    crossing: float | None
    end: str


@dataclass
class Profile:
    """A free parameter's profile: both sides and the class they give.

    Attributes
    ----------
    key : str
    index : int
        Its place among the free parameters ``frees``.
    lower, upper : Side
        The sides below and above the fit, their points outward.
    threshold : float
        The rise of the objective that bounds the interval (:func:`~.statistics.profile_threshold`).
    frees : list of FreeParameter
        Every free parameter of the fit (their scaling), for the values at each point.
    interval : (float or None, float or None)
        The 95 % profile interval in the parameter's own values (None on a side not crossed).
    identifiability : str
        One of the classes of the module docstring.
    """

    key: str
    index: int
    lower: Side
    upper: Side
    threshold: float
    frees: list[FreeParameter]

    @property
    def free(self) -> FreeParameter:
        """The profiled parameter."""
        return self.frees[self.index]

    @property
    def keys(self) -> list[str]:
        """Every free key, in order."""
        return [f.key for f in self.frees]

    def values(self, point: Point) -> np.ndarray:
        """Every free parameter's value at ``point`` (the others re-optimised)."""
        return np.array([f.value(u) for f, u in zip(self.frees, point.w)])

    @property
    def lowest(self) -> float:
        """The lowest rise on the profile (below zero: a better optimum than the fit's)."""
        return min((p.delta for s in (self.lower, self.upper) for p in s.points if p.converged), default=0.0)

    @property
    def interval(self) -> tuple[float | None, float | None]:
        def value(side: Side) -> float | None:
            return None if side.crossing is None else self.free.value(side.crossing)
        return value(self.lower), value(self.upper)

    @property
    def identifiability(self) -> str:
        sides = (self.lower, self.upper)
        if all(s.end == "threshold" for s in sides):
            return IDENTIFIABLE
        if any(s.end in ("failed", "points") for s in sides):
            return UNRESOLVED
        if all(s.end == "bound" for s in sides) and self.largest_rise < FLAT * self.threshold:
            return STRUCTURAL
        return PRACTICAL

    @property
    def largest_rise(self) -> float:
        deltas = [p.delta for s in (self.lower, self.upper) for p in s.points if p.converged]
        return max(deltas, default=0.0)

    def points(self) -> list[Point]:
        """Every point, in increasing order of the parameter (the fit's own in the middle)."""
        return sorted(self.lower.points + self.upper.points, key=lambda p: p.u)


def profile_side(engine: Engine, w_hat: np.ndarray, f_hat: float, i: int, direction: int,
                 sigmas: list[np.ndarray], threshold: float, se: float, deadline: float) -> Side:
    """One side of the profile of free parameter ``i``, from the fit ``w_hat`` (objective ``f_hat``) in
    ``direction`` (+1 or -1), with the noise levels ``sigmas``; ``se`` is its Wald standard error (scaled),
    which sets the first step."""
    bound = engine.free[i].scaled_bounds[0 if direction < 0 else 1]
    room = abs(bound - w_hat[i])
    if room == 0:
        return Side([], None, "bound")
    step = min(0.25 * se if math.isfinite(se) and se > 0 else 0.1, room / 4)
    step = max(step, 1e-6 * room)
    fixed = np.zeros(len(w_hat), dtype=bool)
    fixed[i] = True
    track: list[Point] = [Point(float(w_hat[i]), 0.0, w_hat, "fit", True)]
    while len(track) <= MAX_POINTS:
        u = w_hat[i] + direction * min(abs(track[-1].u - w_hat[i]) + step, room)
        point = _point(engine, track, u, i, fixed, sigmas, f_hat, deadline)
        track.append(point)
        if not point.converged:
            return Side(track[1:], None, "failed")
        if point.delta >= threshold:
            crossing = _crossing(engine, track, i, fixed, sigmas, f_hat, threshold, deadline)
            return Side(sorted(track[1:], key=lambda p: direction * p.u), crossing, "threshold")
        if abs(u - w_hat[i]) >= room:
            return Side(track[1:], None, "bound")
        rise = point.delta - track[-2].delta
        step *= min(2.0, max(0.5, threshold / 6 / rise)) if rise > 0 else 2.0
    return Side(track[1:], None, "points")


def _point(engine: Engine, track: list[Point], u: float, i: int, fixed: np.ndarray, sigmas: list[np.ndarray],
           f_hat: float, deadline: float) -> Point:
    """The profile's point at ``u``, started from the nearest points of ``track`` (extrapolated)."""
    near = sorted(track, key=lambda p: abs(p.u - u))[:2]
    w0 = near[0].w.copy()
    if len(near) == 2 and near[0].u != near[1].u:
        w0 += (near[0].w - near[1].w) / (near[0].u - near[1].u) * (u - near[0].u)
    w0[i] = u
    found = engine.solve(w0, sigmas, deadline, fixed)
    if not found.converged and len(near) == 2:  # the extrapolation may overshoot: again from the point itself
        w0 = near[0].w.copy()
        w0[i] = u
        found = engine.solve(w0, sigmas, deadline, fixed)
    return Point(u, found.objective - f_hat, found.w, found.status, found.converged)


def _crossing(engine: Engine, track: list[Point], i: int, fixed: np.ndarray, sigmas: list[np.ndarray],
              f_hat: float, threshold: float, deadline: float) -> float:
    """Where the rise crosses ``threshold`` between the last two points of ``track``: the secant rule on
    sqrt(delta), nearly linear in the parameter where the profile is nearly quadratic."""
    inside, outside = track[-2], track[-1]
    u = outside.u
    for _ in range(6):
        a, b = math.sqrt(max(inside.delta, 0.0)), math.sqrt(outside.delta)
        u = inside.u + (math.sqrt(threshold) - a) / (b - a) * (outside.u - inside.u)
        point = _point(engine, track, u, i, fixed, sigmas, f_hat, deadline)
        if not point.converged:
            return u
        track.append(point)
        if abs(point.delta - threshold) <= CROSSING_TOLERANCE * threshold:
            return u
        if point.delta < threshold:
            inside = point
        else:
            outside = point
    return u
