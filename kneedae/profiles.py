"""Articular profiles from digitised points (docs/model.md#profiles-from-points).

A profile may be given as points, ``femur.points = [[x, y], ...]`` or the path of a CSV file of them,
instead of coefficients. The points are fitted by least squares with a polynomial of degree
``points_degree`` (default: that of the profile they replace), in a variable scaled to [-1, 1] over the
points so that the normal equations stay well conditioned whatever the degree; the profile's
coefficients (increasing powers of x) and its domain (the points' first and last x) then come from
the fit. A fit is refused, in one line naming the key, where the points are too few, unsorted or
repeat an abscissa, where its RMS residual exceeds ``points_tolerance`` (default
:data:`DEFAULT_TOLERANCE`), or where a profile's curvature has the wrong sign or changes sign inside its
domain where single-point contact needs it not to: the femur must be convex towards the tibia everywhere
(f1'' < 0), and the tibia's curvature must keep one sign (concave or convex throughout).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .errors import ParameterError
from .files import InputError, read_text
from .values import number, read_float

#: RMS residual (m) a fit may leave at most unless ``points_tolerance`` says otherwise: half a
#: millimetre, of the order of the pixel of a clinical MRI slice.
DEFAULT_TOLERANCE = 5e-4
#: Bytes a CSV file of points may have at most: the limit of a parameter file.
MAX_POINTS_FILE_BYTES = 2**20
#: Points per profile the curvature is checked at, besides the roots of the second derivative.
CURVATURE_SAMPLES = 2001
SECTIONS = ("femur", "tibia")


def _shown(points: Any) -> str:
    return f"<{len(points)} points>" if isinstance(points, list) else repr(points)


def clean_points(key: str, value: Any, max_points: int) -> list[list[float]]:
    """The points of ``value`` (a list of [x, y], or a CSV path) as floats, or ParameterError naming ``key``."""

    if isinstance(value, str):
        value = read_points(key, value, max_points)
    if not isinstance(value, list):
        raise ParameterError(key, value, "expected a list of [x, y] points or the path of a CSV file of them")
    if len(value) > max_points:
        raise ParameterError(key, _shown(value), f"more than {max_points} points")
    out = []
    for i, point in enumerate(value):
        if not (isinstance(point, list) and len(point) == 2):
            raise ParameterError(f"{key}[{i}]", point, "a point is a list [x, y] of two numbers")
        out.append([number(f"{key}[{i}]", point[0]), number(f"{key}[{i}]", point[1])])
    return out


def read_points(key: str, path: str, max_points: int) -> list[list[float]]:
    """The points of a CSV file: two numbers a line (x, y in m), an optional header line, blank lines skipped."""

    try:
        text = read_text(path, MAX_POINTS_FILE_BYTES, "points file")
    except InputError as err:
        raise ParameterError(key, path, str(err)) from None
    points: list[list[float]] = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        cells = [c.strip() for c in line.split(",")]
        if not any(cells):
            continue
        try:
            row = [read_float(c) for c in cells]
        except ValueError:
            if not points and line_number == 1:  # a header
                continue
            raise ParameterError(key, path,
                                 f"line {line_number}: expected two numbers x, y, got {line[:60]!r}") from None
        if len(row) != 2:
            raise ParameterError(key, path, f"line {line_number}: expected two numbers x, y, got {len(row)} values")
        points.append(row)
        if len(points) > max_points:
            raise ParameterError(key, path, f"more than {max_points} points")
    return points


def fit_polynomial(x: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """Least-squares coefficients (increasing powers of x) of a polynomial of ``degree`` through (x, y),
    solved in the variable scaled to [-1, 1] over the points and converted back."""
    fitted = np.polynomial.Polynomial.fit(x, y, degree)
    coefficients = fitted.convert().coef
    return np.pad(coefficients, (0, degree + 1 - len(coefficients)))


def fit_profiles(data: dict[str, Any]) -> None:
    """Replace, in validated ``data``, the profile and domain of each section that gives points by their
    fit; a ParameterError in one line where a fit is refused."""
    for section in SECTIONS:
        table = data[section]
        if "points" not in table:
            continue
        degree = int(table.get("points_degree", len(table["profile"]) - 1))
        coefficients, domain = _fit_section(section, table, degree)
        table["profile"], table["domain"] = [float(c) for c in coefficients], domain


def _fit_section(section: str, table: dict[str, Any], degree: int) -> tuple[np.ndarray, list[float]]:
    key = f"{section}.points"
    points = table["points"]
    shown = _shown(points)
    if len(points) < degree + 2:
        raise ParameterError(key, shown, f"too few points: a fit of degree {degree} needs at least {degree + 2} "
                             "(one more than its coefficients, so that it has a residual)")
    xy = np.array(points, dtype=float)
    x, y = xy[:, 0], xy[:, 1]
    steps = np.diff(x)
    if np.any(steps == 0):
        i = int(np.argmax(steps == 0)) + 1
        raise ParameterError(key, shown, f"points {i - 1} and {i} have the same x = {x[i]:g}: a profile y(x) has one "
                             "y per x")
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0)) + 1
        raise ParameterError(key, shown, f"x must increase from point to point: point {i} (x = {x[i]:g}) comes "
                             f"after x = {x[i - 1]:g}")
    coefficients = fit_polynomial(x, y, degree)
    rms = residuals(coefficients, x, y)[0]
    tolerance = table.get("points_tolerance", DEFAULT_TOLERANCE)
    if not rms <= tolerance:
        raise ParameterError(key, shown, f"the polynomial of degree {degree} fitted to them leaves an RMS residual of "
                             f"{rms:.3g} m, above {section}.points_tolerance = {tolerance:g} m")
    domain = [float(x[0]), float(x[-1])]
    _check_curvature(section, shown, coefficients, domain)
    return coefficients, domain


def residuals(coefficients: Any, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The RMS and largest absolute residual (m) of a profile at points (x, y)."""
    r = y - np.polynomial.polynomial.polyval(x, np.asarray(coefficients, dtype=float))
    return float(np.sqrt(np.mean(r**2))), float(np.max(np.abs(r)))


def _second_derivative(coefficients: np.ndarray, domain: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The profile's second derivative at the samples of its domain and at its roots inside it."""
    poly = np.polynomial.polynomial
    d2 = poly.polyder(coefficients, 2)
    xs = np.linspace(domain[0], domain[1], CURVATURE_SAMPLES)
    if len(d2) > 1 and np.any(d2[1:] != 0):
        roots = poly.polyroots(d2)
        inside = [r.real for r in roots if abs(r.imag) < 1e-12 and domain[0] < r.real < domain[1]]
        xs = np.sort(np.concatenate([xs, inside]))
    return xs, poly.polyval(xs, d2)


def _check_curvature(section: str, shown: str, coefficients: np.ndarray, domain: list[float]) -> None:
    xs, d2 = _second_derivative(coefficients, domain)
    scale = max(float(np.max(np.abs(d2))), 1e-300)
    key = f"{section}.points"
    if section == "femur":
        bad = d2 >= -1e-9 * scale
        if bad.any():
            where = float(xs[int(np.argmax(bad))])
            raise ParameterError(key, shown, f"the fitted femoral profile is not convex at x = {where:.4g} m "
                                 "(f1'' >= 0): single-point contact needs a femur convex towards the tibia across "
                                 "its domain")
        return
    signs = np.sign(d2[np.abs(d2) > 1e-9 * scale])
    if signs.size and np.any(signs != signs[0]):
        change = xs[int(np.argmax(np.sign(d2) == -signs[0]))]
        raise ParameterError(key, shown, f"the fitted tibial profile's curvature changes sign at x' = {change:.4g} m: "
                             "single-point contact needs a tibia that is concave or convex across its domain")


def fit_report(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """For each profile fitted to points: how many, the degree, the RMS and largest residual (m), the
    tolerance (what summary.json's ``profile_fit`` holds)."""
    out = {}
    for section in SECTIONS:
        table = data[section]
        if "points" not in table:
            continue
        xy = np.array(table["points"], dtype=float)
        rms, worst = residuals(table["profile"], xy[:, 0], xy[:, 1])
        out[section] = {"points": len(xy), "degree": len(table["profile"]) - 1, "rms_residual": rms,
                        "max_residual": worst, "tolerance": table.get("points_tolerance", DEFAULT_TOLERANCE)}
    return out


def report_lines(data: dict[str, Any]) -> list[str]:
    """One printed line per fitted profile."""
    return [f"{section} profile fitted to {r['points']} points (degree {r['degree']}): RMS residual "
            f"{r['rms_residual'] * 1e3:.4g} mm, largest {r['max_residual'] * 1e3:.4g} mm"
            for section, r in fit_report(data).items()]


def resolve_paths(raw: dict[str, Any], folder: Path) -> None:
    """Points (and a load's or a muscle's table) given as a CSV path in a parameter file are read relative to that
    file's folder."""
    for section in SECTIONS:
        table = raw.get(section)
        if isinstance(table, dict) and isinstance(table.get("points"), str):
            path = Path(table["points"]).expanduser()
            table["points"] = str(path if path.is_absolute() else folder / path)
    muscles = raw.get("muscles")
    owners = [raw.get("load"), *(muscles.values() if isinstance(muscles, dict) else ())]
    for owner in owners:  # a load's table and a muscle's, likewise
        if isinstance(owner, dict) and isinstance(owner.get("table"), str):
            path = Path(owner["table"]).expanduser()
            owner["table"] = str(path if path.is_absolute() else folder / path)


__all__ = ["DEFAULT_TOLERANCE", "clean_points", "fit_polynomial", "fit_profiles", "fit_report",
           "read_points", "report_lines", "resolve_paths", "residuals"]
