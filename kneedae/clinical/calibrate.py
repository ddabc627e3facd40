"""Ligament stiffnesses from laxities: scipy's least squares over the static drawer test
(docs/clinical-tests.md#calibration).

The unknowns are log stiffness factors: one common factor for every ligament (``free="all"``, the default), or
one per named ligament. The residuals are (model - published) / uncertainty of each intact total laxity of the
data set (``kneedae/clinical/markolf.csv`` by default) at a flexion the model reaches; a point the model cannot
reach (its unloaded knee already off the profiles' domains there) is reported and left out. The calibrated knee
then predicts what removing a ligament does, beside the published increase.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ParameterError, TargetError, option
from ..parameters import Parameters, require_parameters
from ..text import count
from .laxity import checked_laxities, compares_with, drawer_test, published, without
from .static import StaticError

#: A total laxity (mm) given to the optimiser where a trial knee's curve stops short: far from any datum.
STOPPED_LAXITY = 1000.0


@dataclass(frozen=True)
class Calibration:
    """The fit: the factors, the calibrated knee, each datum against the model before and after, the prediction."""

    free: tuple[str, ...]
    factors: dict[str, float]
    #: Each factor's 95 % interval, exp(log factor +- 1.96 standard errors) from the Jacobian of the normalised
    #: residuals at the solution (None where the data do not determine it).
    intervals: dict[str, tuple[float, float] | None]
    params: Parameters
    points: list[dict[str, Any]]
    prediction: list[dict[str, Any]]
    cost: float
    success: bool
    message: str
    evaluations: int
    #: What the calibration stands on but no knee's laxities are (:func:`_unit_warnings`): said, not raised.
    warnings: tuple[str, ...] = ()

    def __repr__(self) -> str:  # not the calibrated set and every datum
        factors = ", ".join(f"{k} x{v:.4g}" for k, v in self.factors.items()) or "no factor"
        return (f"Calibration({'converged' if self.success else 'not converged'}, {factors}; "
                f"{count(len(self.points), 'datum', 'data')}, cost {self.cost:.4g}, "
                f"{count(self.evaluations, 'evaluation')})")


def _total(params: Parameters, flexion: float, force: float, steps: int) -> float | None:
    """The total laxity at ``flexion`` under +-``force``; None where the test stops (:func:`_total_or_stop`)."""
    return _total_or_stop(params, flexion, force, steps)[0]


def _total_or_stop(params: Parameters, flexion: float, force: float, steps: int) -> tuple[float | None, str | None]:
    """The total laxity at ``flexion`` under +-``force``, or None and why the test stopped (a knee with no unloaded
    equilibrium to start from, after a ligament is taken out, included)."""
    try:
        curve = drawer_test(params, [flexion], force, steps).curves[0]
    except StaticError as err:
        return None, str(err)
    return curve.total_mm, (str(curve.stops[0]) if curve.stops else None)


#: Laxities (mm) all under which a data set is no knee's: a knee's total laxity under a drawer force is millimetres
#: (3.7 to 5.8 mm in the published set), and laxities typed in metres are thousandths of that.
SMALL_LAXITY = 0.1


def _unit_warnings(points: list[dict[str, Any]]) -> tuple[str, ...]:
    """A warning where every laxity of ``points`` is under :data:`SMALL_LAXITY`: a calibration to them stands (a
    knee hundreds of times stiffer reaches them), but they are most likely in metres."""
    values = [float(p["published_mm"]) for p in points]
    if not values or max(values) >= SMALL_LAXITY:
        return ()
    return (f"every laxity of the data is under {SMALL_LAXITY:g} mm (the largest {max(values):.3g} mm), where a knee's "
            "under a drawer force is millimetres (3.7 to 5.8 mm in the published ones): value_mm is in millimetres; "
            "are they in metres?",)


def _scaled(params: Parameters, groups: dict[str, tuple[str, ...]], x: np.ndarray) -> Parameters:
    changes = {}
    for (_, names), value in zip(groups.items(), x):
        for m in names:
            changes[f"ligaments.{m}.stiffness"] = params[f"ligaments.{m}.stiffness"] * math.exp(float(value))
    return params.updated(changes)


def calibrate(params: Parameters, free: str | Sequence[str] = "all", data: list[dict[str, Any]] | None = None,
              steps: int = 25, remove: Sequence[str] = ("AC",)) -> Calibration:
    """Fit stiffness factors to the intact total laxities of ``data`` (default: :func:`published`), then predict the
    increase of total laxity when the ligaments ``remove`` are taken out, at the flexions of the data's
    ``total_laxity_increase`` rows.

    Raises :class:`ParameterError` for a ligament the set does not have, and :class:`TargetError` for data that are
    not laxities (:func:`~kneedae.clinical.laxity.checked_laxities`) or of which none is at a flexion the model
    reaches.
    """
    names = require_parameters(params).ligament_names
    if free == "all":
        groups = {"all": tuple(names)}
    else:
        chosen = [free] if isinstance(free, str) else list(free)
        for m in chosen:
            if m not in names:
                raise ParameterError(f"ligaments.{m}", m, f"no such ligament; the set has {', '.join(names)}")
        groups = {m: (m,) for m in chosen}
    try:
        rows = published() if data is None else checked_laxities(data, "data")
    except ValueError as err:  # the laxities are the calibration's targets
        raise TargetError(str(err)) from None
    intact = [r for r in rows if r["quantity"] == "total_laxity" and r.get("knee", "intact") == "intact"]
    points, stops = [], []
    for r in intact:
        before, stop = _total_or_stop(params, r["flexion_deg"], r["force_N"], steps)
        points.append({"flexion_deg": r["flexion_deg"], "force_N": r["force_N"], "published_mm": r["value_mm"],
                       "uncertainty_mm": r["uncertainty_mm"], "source": r["source"], "before_mm": before,
                       "used": before is not None})
        stops.append(stop)
    used = [p for p in points if p["used"]]
    if not used:
        source = option("data") if data is not None else "the published laxities"
        if not points:
            raise TargetError(f"{source}: no total laxity of the intact knee (quantity total_laxity, knee intact): "
                              "nothing to calibrate to")
        why = "; ".join(f"at {p['flexion_deg']:g} deg: {stop}" for p, stop in zip(points, stops))
        laxities = "laxity" if len(points) == 1 else "laxities"
        raise TargetError(f"{source}: none of its {len(points)} total {laxities} of the intact knee is one the "
                          f"model's drawer test reaches ({why})")
    count = 0

    def residuals(x: np.ndarray) -> np.ndarray:
        nonlocal count
        count += 1
        knee = _scaled(params, groups, x)
        out = []
        for p in used:
            total = _total(knee, p["flexion_deg"], p["force_N"], steps)
            out.append(((STOPPED_LAXITY if total is None else total) - p["published_mm"]) / p["uncertainty_mm"])
        return np.array(out)

    from scipy.optimize import least_squares  # imported when a calibration runs, not when kneedae is

    fit = least_squares(residuals, np.zeros(len(groups)), bounds=(math.log(1e-3), math.log(1e3)),
                        x_scale=1.0, diff_step=1e-4, xtol=1e-10, ftol=1e-10)
    calibrated = _scaled(params, groups, fit.x)
    for p in points:
        p["after_mm"] = _total(calibrated, p["flexion_deg"], p["force_N"], steps)
    prediction = []
    increases = [r for r in rows if r["quantity"] == "total_laxity_increase"]
    deficient = without(calibrated, list(remove)) if remove else calibrated
    for r in increases:
        a, stop_a = _total_or_stop(calibrated, r["flexion_deg"], r["force_N"], steps)
        b, stop_b = _total_or_stop(deficient, r["flexion_deg"], r["force_N"], steps)
        stopped = stop_a if a is None else stop_b if b is None else None
        prediction.append({"flexion_deg": r["flexion_deg"], "force_N": r["force_N"], "intact_mm": a,
                           "deficient_mm": b, "increase_mm": None if a is None or b is None else b - a,
                           "stopped": None if stopped is None else
                           f"{'the intact knee' if a is None else 'the knee without ' + ', '.join(remove)}: {stopped}",
                           # a published increase of a knee without other ligaments is no measure of this one
                           "published_mm": r["value_mm"] if compares_with(r, list(remove)) else None,
                           "uncertainty_mm": r["uncertainty_mm"], "source": r["source"], "knee": r["knee"]})
    factors = {g: float(math.exp(v)) for g, v in zip(groups, fit.x)}
    intervals: dict[str, tuple[float, float] | None] = {}
    jac = np.asarray(fit.jac, float)
    rank = np.linalg.matrix_rank(jac) if jac.size else 0
    covariance = np.linalg.pinv(jac.T @ jac) if rank == len(groups) else None
    for i, g in enumerate(groups):
        if covariance is None:
            intervals[g] = None
            continue
        se = math.sqrt(max(float(covariance[i, i]), 0.0))
        if not se < 5.0:  # a factor known only to within e^10: not determined
            intervals[g] = None
            continue
        intervals[g] = (math.exp(fit.x[i] - 1.96 * se), math.exp(fit.x[i] + 1.96 * se))
    return Calibration(tuple(groups), factors, intervals, calibrated, points, prediction, float(fit.cost),
                       bool(fit.success), str(fit.message), count, _unit_warnings(points))


__all__ = ["Calibration", "calibrate"]
