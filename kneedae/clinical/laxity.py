"""The virtual clinical tests: the drawer (laxity) test and the passive flexion path
(docs/clinical-tests.md), on :class:`~kneedae.clinical.static.StaticModel`.

Translation is that of the tibial reference point (the point x' = 0 of the tibial profile) relative to the
femur (the fixed frame), along the tibial plateau (the tibia's X' axis), anterior positive, in mm, from the
unloaded equilibrium at the same flexion. The flexion is held throughout: alpha does not move, so the
translation is also that of the tibia's centre of mass along X'.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..model import KneeModel
from ..parameters import Parameters, require_parameters
from ..text import count
from .static import (
    Curve,
    StaticError,
    StaticModel,
    StaticPoint,
    check_flexions,
    check_range,
    flexion_grid,
    flexion_span,
    left_out_of_static,
    overstrained,
    tibiofemoral,
)

#: The step (deg) of the passive path's continuation in flexion.
FLEXION_STEP = 0.5
#: The per-point columns of a test's CSV, before the per-ligament ones.
POINT_COLUMNS = ("flexion_deg", "force", "translation_mm", "position_mm", "holding_moment", "x0", "y0", "xc",
                 "xc_tibia", "contact_force", "residual")


#: The columns a laxity file must have, and the rule each number column's value must meet.
LAXITY_COLUMNS = ("test", "flexion_deg", "force_N", "quantity", "value_mm", "uncertainty_mm")
_LAXITY_RULES = {"flexion_deg": (lambda v: True, "a finite number"),
                 "force_N": (lambda v: v > 0, "a drawer force > 0 N"),
                 "value_mm": (lambda v: v >= 0, "a laxity >= 0 mm"),
                 "uncertainty_mm": (lambda v: v > 0, "an uncertainty > 0 mm")}
#: The tests and quantities a laxity row may name, and what the two optional columns default to.
LAXITY_TESTS = ("drawer",)
LAXITY_QUANTITIES = ("total_laxity", "total_laxity_increase")
LAXITY_DEFAULTS = {"knee": "intact", "note": ""}
#: The ligaments a ``knee`` of a laxity row is without (an increase is compared with a model without the same).
DEFICIENT = {"ACL-deficient": ("AC",), "PCL-deficient": ("PC",), "MCL-deficient": ("MC",), "LCL-deficient": ("LC",)}


def strain_warnings(model: KneeModel, points: Sequence[StaticPoint]) -> list[str]:
    """:func:`~kneedae.clinical.static.overstrained` over a drawer test's or a passive path's ``points``."""
    names = model.output_names

    def at(pt: StaticPoint, m: str) -> tuple[float, float]:
        return float(pt.y[names.index(f"strain_{m}")]), float(pt.y[names.index(f"force_{m}")])

    return overstrained(model.ligaments, [
        (pt.flexion_deg, f"under a drawer force of {pt.force:g} N" if pt.force else "with no drawer force",
         {m: at(pt, m) for m in model.ligaments}) for pt in points])


def compares_with(row: Mapping[str, Any], removed: Sequence[str]) -> bool:
    """Whether a ``total_laxity_increase`` row was measured on a knee without exactly the ligaments ``removed``
    (its ``knee``, :data:`DEFICIENT`): a model's increase may be set beside it only then."""
    return bool(removed) and sorted(DEFICIENT.get(str(row.get("knee")), ())) == sorted(removed)


def published(path: str | None = None) -> list[dict[str, Any]]:
    """The published laxities (``kneedae/clinical/markolf.csv``, or ``path``): each row with its source, its
    stated (or assumed, see its note) uncertainty, the flexion and the drawer force.

    Raises
    ------
    ValueError
        Naming the file, the row, the column and the value: a column missing, a number that is not finite or
        breaks its rule (a laxity below 0, an uncertainty or a force not above 0).
    """
    name = "markolf.csv" if path is None else path
    if path is None:
        text = resources.files("kneedae.clinical").joinpath("markolf.csv").read_text()
    else:
        with open(path, encoding="utf-8") as handle:
            text = handle.read()
    reader = csv.DictReader(text.splitlines())
    missing = [c for c in LAXITY_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise ValueError(f"{name}: no column {', '.join(missing)} (the columns: {', '.join(LAXITY_COLUMNS)}, ...)")
    return checked_laxities(list(reader), name, first_line=2)


def checked_laxities(rows: Sequence[Mapping[str, Any]], name: str, first_line: int | None = None
                     ) -> list[dict[str, Any]]:
    """``rows`` (a laxity file's, or given from Python) checked and completed: every column of
    :data:`LAXITY_COLUMNS` there, the numbers by their rules, the test one of :data:`LAXITY_TESTS` and the quantity
    one of :data:`LAXITY_QUANTITIES`; ``source`` defaults to ``name``, ``knee`` and ``note`` to
    :data:`LAXITY_DEFAULTS`. ``ValueError`` naming ``name``, the row (the file's line from ``first_line``), the
    column and the value."""
    if isinstance(rows, (str, bytes)) or not isinstance(rows, Sequence):
        raise ValueError(f"{name}: expected a list of rows (dicts of the columns {', '.join(LAXITY_COLUMNS)}), got "
                         f"{type(rows).__name__} (a DataFrame: df.to_dict('records'))")
    if not rows:
        raise ValueError(f"{name}: no laxity in it")
    out = []
    for i, given in enumerate(rows):
        where = f"{name}: line {first_line + i}" if first_line is not None else f"{name}: row {i}"
        if not isinstance(given, Mapping):
            raise ValueError(f"{where}: {given!r} is not a row of columns ({', '.join(LAXITY_COLUMNS)})")
        missing = [c for c in LAXITY_COLUMNS if c not in given]
        if missing:
            raise ValueError(f"{where}: no {', '.join(missing)} (the columns: {', '.join(LAXITY_COLUMNS)})")
        row = {**LAXITY_DEFAULTS, "source": name, **{k: v for k, v in given.items() if v not in (None, "")}}
        for key, (rule, what) in _LAXITY_RULES.items():
            cell = row.get(key)
            try:
                value = math.nan if isinstance(cell, bool) or cell is None else float(cell)
            except (TypeError, ValueError):
                value = math.nan
            if not (math.isfinite(value) and rule(value)):
                raise ValueError(f"{where}, {key} = {given.get(key)!r}: expected {what}")
            row[key] = value
        for key, allowed in (("test", LAXITY_TESTS), ("quantity", LAXITY_QUANTITIES)):
            if row.get(key) not in allowed:
                raise ValueError(f"{where}, {key} = {given.get(key)!r}: expected {' or '.join(allowed)}")
        if row["quantity"] == "total_laxity_increase" and row["knee"] not in DEFICIENT:
            raise ValueError(f"{where}, knee = {given.get('knee')!r}: an increase is of a knee without a ligament, "
                             f"one of {', '.join(DEFICIENT)}")
        out.append(row)
    return out


def without(params: Parameters, remove: Sequence[str] = (), scale: Mapping[str, float] | None = None) -> Parameters:
    """``params`` with the ligaments in ``remove`` taken out and the stiffnesses in ``scale`` multiplied (a factor
    0 removes the ligament). The reference lengths of the others do not change (they are set at the initial
    pose). Raises :class:`ParameterError` for a name the set does not have or a negative factor."""
    names = params.ligament_names
    scale = dict(scale or {})
    for name in [*remove, *scale]:
        if name not in names:
            raise ParameterError(f"ligaments.{name}", name, f"no such ligament; the set has {', '.join(names)}")
    for name, factor in scale.items():
        if not (factor >= 0 and math.isfinite(factor)):
            raise ParameterError(f"ligaments.{name}.stiffness", factor, "a scale factor must be finite and >= 0")
    gone = set(remove) | {m for m, f in scale.items() if f == 0}
    if gone == set(names):
        raise ParameterError("ligaments", sorted(gone), "removing every ligament leaves nothing to hold the tibia")
    data = params.data
    # the remaining ligaments keep the reference lengths they have in the intact knee
    model_lengths = _reference_lengths(params)
    for name in names:
        entry = data["ligaments"][name]
        if name in gone:
            del data["ligaments"][name]
            continue
        if not any(k in entry for k in ("reference_length", "reference_strain", "reference_force")):
            entry["reference_length"] = float(model_lengths[name])
        if name in scale:
            entry["stiffness"] = entry["stiffness"] * scale[name]
    return Parameters(data)


def _reference_lengths(params: Parameters) -> dict[str, float]:
    from ..api import get_model

    model = get_model(params)
    _, _, lengths = model.start(params)
    return dict(zip(model.ligaments, np.asarray(lengths, float)))


@dataclass
class DrawerCurve:
    """One flexion's drawer test: the unloaded point, the anterior and the posterior ramp."""

    flexion_deg: float
    force: float
    base: StaticPoint | None
    anterior: list[StaticPoint] = field(default_factory=list)
    posterior: list[StaticPoint] = field(default_factory=list)
    stops: list[StaticError] = field(default_factory=list)

    def translation_mm(self, pt: StaticPoint) -> float:
        assert self.base is not None
        return 1000 * float(_axis(self.base) @ (pt.q[:2] - self.base.q[:2]))

    @property
    def complete(self) -> bool:
        return not self.stops

    @property
    def anterior_mm(self) -> float | None:
        """The translation at the full anterior force (None when the ramp stopped short)."""
        return self.translation_mm(self.anterior[-1]) if self.anterior and not self._stopped("anterior") else None

    @property
    def posterior_mm(self) -> float | None:
        return self.translation_mm(self.posterior[-1]) if self.posterior and not self._stopped("posterior") else None

    @property
    def total_mm(self) -> float | None:
        """Total AP laxity: anterior less posterior translation at +- the force."""
        a, p = self.anterior_mm, self.posterior_mm
        return None if a is None or p is None else a - p

    def _stopped(self, side: str) -> bool:
        sign = 1 if side == "anterior" else -1
        return any(s.quantity == "flexion" or s.at * sign > 0 for s in self.stops)

    def __repr__(self) -> str:  # the points are many arrays: their count and the laxities instead
        stops = f", stopped: {len(self.stops)}" if self.stops else ""
        return (f"DrawerCurve({self.flexion_deg:g} deg, +-{self.force:g} N, anterior {_mm(self.anterior_mm)}, "
                f"posterior {_mm(self.posterior_mm)}, {count(len(self.points()), 'point')}{stops})")

    def points(self) -> list[StaticPoint]:
        """Every point in order of force, posterior to anterior."""
        base = [self.base] if self.base is not None else []
        return [*reversed(self.posterior), *base, *self.anterior]


@dataclass
class DrawerResult:
    """A drawer test at several flexions."""

    model: KneeModel
    params: Parameters
    curves: list[DrawerCurve]
    #: What of the set given the test left out (:func:`~kneedae.clinical.static.left_out_of_static`: its patella
    #: and the muscles and ligaments on it): ``params`` is the rest.
    left_out: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return all(c.complete for c in self.curves)

    @property
    def warnings(self) -> list[str]:
        """Ligament strains beyond :data:`~kneedae.clinical.static.STRAIN_LIMIT` (:func:`strain_warnings`), over
        every curve's points."""
        return strain_warnings(self.model, [pt for c in self.curves for pt in c.points()])

    def __repr__(self) -> str:  # not the model and the set: one line a curve
        without = f", without the set's {', '.join(self.left_out)}" if self.left_out else ""
        lines = [f"DrawerResult({'complete' if self.complete else 'incomplete'}, {count(len(self.curves), 'flexion')}"
                 f"{without})"]
        return "\n".join(lines + [f"  {c!r}" for c in self.curves])


def drawer_test(params: Parameters, flexions: Sequence[float] = (0.0, 20.0, 90.0), force: float = 200.0,
                steps: int = 50, model: KneeModel | None = None, compression: float = 0.0) -> DrawerResult:
    """The drawer test: at each held flexion, the force-translation curve under a drawer force ramped from 0 to
    +``force`` (anterior) and to -``force`` (posterior) in ``steps`` steps each, every point from the last.

    The unloaded point at each flexion is reached along the passive path from the flexion where the unloaded
    knee rests. ``compression`` (N) presses the tibia onto the femur along its axis throughout (< 0 pulls it
    away), at the tibial reference point. A curve that cannot go on (lift-off, a contact point leaving its
    profile's domain, no equilibrium) keeps the points before it and records the :class:`StaticError` naming
    the force (or, before any load, the flexion) where it happened. A set with a patella is tested on its
    :func:`~kneedae.clinical.static.tibiofemoral` part (the result's ``params``), the quadriceps relaxed.
    """
    from ..api import get_model

    if not force > 0 or not math.isfinite(force):
        raise ParameterError("force", force, "the drawer force must be a positive finite number (N)")
    if not math.isfinite(compression):
        raise ParameterError("compression", compression, "the compression must be a finite number (N)")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ParameterError("steps", steps, "a whole number of load steps, at least 1")
    flexions = check_flexions(flexions)
    left_out = left_out_of_static(require_parameters(params))
    params, model = _two_body(params, model, get_model)
    static = StaticModel(model, params, compression)
    rest = static.rest()
    curves = []
    for flexion in flexions:
        curve = DrawerCurve(float(flexion), float(force), None)
        path = static.passive_path(_flexion_steps(rest.flexion_deg, float(flexion)), rest)
        if path.stop is not None:
            curve.stops.append(path.stop)
            curves.append(curve)
            continue
        curve.base = base = path.points[-1] if path.points else rest
        loads = np.linspace(0.0, force, steps + 1)[1:]
        for sign, into in ((1, curve.anterior), (-1, curve.posterior)):
            ramp = static.drawer(float(flexion), [float(x) for x in sign * loads], base)
            into.extend(ramp.points)
            if ramp.stop is not None:
                curve.stops.append(ramp.stop)
        curves.append(curve)
    return DrawerResult(model, params, curves, left_out)


def _two_body(params: Parameters, model: KneeModel | None, get_model: Any) -> tuple[Parameters, KneeModel]:
    """The set's :func:`~kneedae.clinical.static.tibiofemoral` part and its model (``model`` when it is that part's)."""
    part = tibiofemoral(require_parameters(params))
    if model is None or part is not params:
        model = get_model(part)
    assert model is not None
    return part, model


def _flexion_steps(start: float, end: float) -> list[float]:
    n = max(1, math.ceil(abs(end - start) / FLEXION_STEP))
    return [float(x) for x in np.linspace(start, end, n + 1)[1:]]


@dataclass
class PassiveResult:
    """The passive flexion path: held-flexion equilibria with no load, in increasing flexion."""

    model: KneeModel
    params: Parameters
    rest: StaticPoint
    points: list[StaticPoint]
    stops: list[StaticError]
    lower: float
    upper: float
    #: As :attr:`DrawerResult.left_out`.
    left_out: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not self.stops

    @property
    def warnings(self) -> list[str]:
        """Ligament strains beyond :data:`~kneedae.clinical.static.STRAIN_LIMIT` (:func:`strain_warnings`) along
        the path."""
        return strain_warnings(self.model, self.points)

    def __repr__(self) -> str:  # not the model, the set and every point's arrays
        span = flexion_span([p.flexion_deg for p in self.points])
        stops = f", stopped: {len(self.stops)}" if self.stops else ""
        state = "complete" if self.complete else "incomplete"
        without = f", without the set's {', '.join(self.left_out)}" if self.left_out else ""
        return f"PassiveResult({state}, {span}, rest at {self.rest.flexion_deg:.4g} deg{stops}{without})"


def _mm(value: float | None) -> str:
    return "stopped" if value is None else f"{value:.4g} mm"


def passive_flexion(params: Parameters, lower: float = 0.0, upper: float = 90.0, step: float = 1.0,
                    model: KneeModel | None = None, compression: float = 0.0) -> PassiveResult:
    """The tibia's path through flexion with no load: from the flexion where the unloaded knee rests, up to
    ``upper`` and down to ``lower`` (deg), reported every ``step`` deg (solved every :data:`FLEXION_STEP`), each
    point from the last; each end stops early where the model stops holding (the error names the flexion). A set
    with a patella is tested on its :func:`~kneedae.clinical.static.tibiofemoral` part."""
    from ..api import get_model

    lower, upper, step = check_range(lower, upper, step)
    left_out = left_out_of_static(require_parameters(params))
    params, model = _two_body(params, model, get_model)
    static = StaticModel(model, params, compression)
    rest = static.rest()
    grid = flexion_grid(lower, upper, step)
    up = [float(x) for x in grid if x > rest.flexion_deg]
    down = [float(x) for x in grid[::-1] if x < rest.flexion_deg]
    stops, points = [], []
    for targets in (down, up):
        if not targets:
            continue
        fine = _refined(rest.flexion_deg, targets)
        path = static.passive_path(fine, rest)
        keep = {round(t, 9) for t in targets}
        points += [pt for pt in path.points if round(pt.flexion_deg, 9) in keep]
        if path.stop is not None:
            stops.append(path.stop)
    if lower <= rest.flexion_deg <= upper:
        points.append(rest)  # the rest point, where the path starts, when it lies in the range
    points.sort(key=lambda pt: pt.flexion_deg)
    return PassiveResult(model, params, rest, points, stops, float(lower), float(upper), left_out)


def _refined(start: float, targets: list[float]) -> list[float]:
    out, last = [], start
    for t in targets:
        out += _flexion_steps(last, t)
        last = t
    return out


def _axis(pt: StaticPoint) -> np.ndarray:
    """The tibia's X' (anterior, along the plateau) in the fixed frame at the point's pose."""
    return np.array([math.cos(pt.q[2]), math.sin(pt.q[2])])


def reference_point(model: KneeModel, p: np.ndarray, pt: StaticPoint) -> np.ndarray:
    """The tibial reference point (x' = 0 on the tibial profile) in the fixed frame."""
    y = float(model.tibia_profile(0.0, p))
    return np.array(model.to_fixed(pt.q, np.array([0.0, y]))).ravel()


def rows(model: KneeModel, params: Parameters, points: Sequence[StaticPoint],
         base: StaticPoint | None = None) -> tuple[list[str], list[list[float]]]:
    """The CSV columns and rows of ``points``: :data:`POINT_COLUMNS`, then length, strain and force per ligament.

    ``translation_mm`` is from ``base`` (each point's own flexion's unloaded point when None: 0); ``position_mm``
    is the reference point's coordinate along the plateau, from the femur's origin.
    """
    p = model.parameter_vector(params)
    names = model.output_names
    lig = model.ligaments
    header = [*POINT_COLUMNS, *[f"{k}_{m}" for k in ("length", "strain", "force") for m in lig]]
    out = []
    for pt in points:
        axis = _axis(pt)
        position = 1000 * float(axis @ reference_point(model, p, pt))
        translation = 0.0 if base is None else 1000 * float(_axis(base) @ (pt.q[:2] - base.q[:2]))
        y = dict(zip(names, pt.y))
        row = [pt.flexion_deg, pt.force, translation, position, pt.moment, pt.q[0], pt.q[1], pt.s[0], pt.s[1], pt.N,
               pt.residual]
        row += [y[f"{k}_{m}"] for k in ("length", "strain", "force") for m in lig]
        out.append([float(v) for v in row])
    return header, out


def drawer_rows(result: DrawerResult) -> tuple[list[str], list[list[float]]]:
    header: list[str] = []
    table: list[list[float]] = []
    for curve in result.curves:
        if curve.base is None:
            continue
        header, part = rows(result.model, result.params, curve.points(), curve.base)
        table += part
    if not header:
        header = rows(result.model, result.params, [])[0]
    return header, table


def curve_summary(curve: DrawerCurve) -> dict[str, Any]:
    return {
        "flexion_deg": curve.flexion_deg,
        "force_N": curve.force,
        "anterior_mm": curve.anterior_mm,
        "posterior_mm": curve.posterior_mm,
        "total_mm": curve.total_mm,
        "holding_moment_unloaded": curve.base.moment if curve.base is not None else None,
        "max_residual": max((pt.residual for pt in curve.points()), default=None),
        "complete": curve.complete,
        "stops": [stop_summary(s) for s in curve.stops],
    }


def stop_summary(stop: StaticError) -> dict[str, Any]:
    return {"quantity": stop.quantity, "at": stop.at, "cause": stop.cause, "detail": stop.detail,
            "message": str(stop)}


__all__ = ["Curve", "DrawerCurve", "DrawerResult", "PassiveResult", "StaticError", "drawer_rows", "drawer_test",
           "passive_flexion", "published", "rows", "without"]
