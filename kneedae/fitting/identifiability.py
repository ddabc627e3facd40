"""What the data of a fit determine, in words: the Fisher information at the optimum, and what would help.

The Fisher information of the scaled free parameters is ``F = S^T S``, S the sensitivity of the weighted
residuals (residuals over their noise levels) at the fit: its inverse is the Gauss-Newton covariance of
the Wald intervals. Its eigenvectors are the combinations of the parameters the data determine
independently, each to ``1 / sqrt(eigenvalue)`` (one standard deviation, scaled). For parameters in log
scale (every positive one: a stiffness) a combination ``c . u`` is the product ``prod theta_i^c_i``, told
as ``MC x LC`` (same signs) or ``MC / LC`` (opposite signs), with the exponents scaled so that the largest
is 1 and the ones below :data:`SMALL_WEIGHT` left out; its 95 % interval is told as a relative one
(``exp(q sd) - 1``, q the fit's quantile) or a factor.

Each parameter's class: its profile's (:mod:`.profile`) when there are profiles, else from the Wald
interval: ``structurally non-identifiable`` where the data do not move with it (no standard error, or
an eigenvalue below :data:`NULL_EIGENVALUE` of the largest carries it), ``practically
non-identifiable`` where its 95 % interval reaches past a bound of the search, ``identifiable``
otherwise. The class says where the interval lies, not how narrow it is: an identifiable parameter whose
interval is wider than :data:`WIDE` (+/-25 %) is printed ``identifiable but wide``.

What would help, measured at the fitted values on the fit's own solver (each a Fisher information
computed anew, so what the extra data add is what the model says they add): half the noise; every
further output column that could be measured (flexion, contact force, a ligament force, the tibia's
position), sampled at the same times with the noise level of a target column of the same unit, or 1 %
of the largest range over the window of the columns of its unit where the fit has none; and the window
twice as long (the same sampling, the simulation's end moved with it). Each gives every parameter's
expected 95 % interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ParameterError, SimulationError
from ..parameters import apply_overrides
from ..solvers import SteppingSolver
from .experiments import Prepared, grid_for
from .free import FreeParameter
from .profile import IDENTIFIABLE, PRACTICAL, STRUCTURAL, Profile
from .residuals import ExperimentResiduals
from .targets import Targets

#: Exponents of a combination below this (relative to its largest) are left out of its name.
SMALL_WEIGHT = 0.2
#: An eigenvalue below this fraction of the largest is a direction the data do not determine at all.
NULL_EIGENVALUE = 1e-12
#: A 95 % interval wider than this factor either way counts as not determined (in words).
NOT_DETERMINED = 1e3
#: An identifiable parameter whose 95 % interval reaches further than this fraction either way (upper side,
#: ``exp(q sd) - 1``) is printed ``identifiable but wide``: the class says only that the interval lies inside
#: the bounds of the search (a factor 3 either side of the start by default), not that it is narrow.
WIDE = 0.25
#: Outputs that could be measured, offered as another target column; with a patella also its tendon's force (a
#: buckle transducer's) and the patellofemoral contact force (a pressure film's).
MEASURABLE = ("flexion_deg", "contact_force", "x0", "y0")
PATELLA_MEASURABLE = ("tendon_force", "pf_contact_force")
#: Further columns reported in "what would help", the most helpful first.
MAX_COLUMNS = 3


@dataclass
class Combination:
    """A combination of the parameters the data determine independently of the others.

    Attributes
    ----------
    weights : dict of str to float
        The exponent (log-scaled parameter) or coefficient of each parameter, the largest 1 in size.
    sd : float
        Its standard deviation (scaled: in log scale a relative error).
    name : str
        In words (``MC x LC^0.5``).
    interval : str
        Its 95 % interval in words (``+/-2 %``, ``a factor 3``, ``not determined``).
    """

    weights: dict[str, float]
    sd: float
    name: str
    interval: str


@dataclass
class Scenario:
    """What a change of the data would give: each parameter's expected 95 % interval in words and its
    relative half-width (the upper side, NaN where not determined)."""

    change: str
    intervals: dict[str, str]
    relative: dict[str, float]


@dataclass
class IdentifiabilityReport:
    """What the data determine (see the module docstring)."""

    basis: str
    classes: dict[str, str]
    combinations: list[Combination]
    intervals: dict[str, str]
    trade_offs: list[str]
    help: list[Scenario] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: Each parameter's relative half-width of its 95 % interval (the upper side; NaN where not determined or
    #: not in log scale).
    relative: dict[str, float] = field(default_factory=dict)

    def wide(self, key: str) -> bool:
        """Whether ``key`` is identifiable with an interval beyond :data:`WIDE` either way."""
        return self.classes[key] == IDENTIFIABLE and self.relative.get(key, math.nan) > WIDE

    def lines(self) -> list[str]:
        """The report as printed."""
        out = ["identifiability (" + self.basis + "):"]
        for key, kind in self.classes.items():
            if self.wide(key):
                out.append(f"  {key}: {kind} but wide, 95 % interval {self.intervals[key]} (inside the bounds of the "
                           f"search, wider than +/-{100 * WIDE:g} %)")
            else:
                out.append(f"  {key}: {kind}, 95 % interval {self.intervals[key]}")
        out += [f"  {t}" for t in self.trade_offs]
        out.append("  the data determine, independently of each other:")
        out += [f"    {c.name} to {c.interval}" for c in self.combinations]
        if self.help:
            names = list(self.classes)
            width = max(len(s.change) for s in self.help) + 2
            short = _short(names)
            # Two spaces at least between columns (one column may take a long name: nothing beside it).
            widths = {k: max(14, len(short[k]) + 2) if len(names) > 1 else 14 for k in names}
            out.append("  what would help (expected 95 % intervals at the fitted values):")
            out.append("    " + " " * width + "".join(f"{short[k]:>{widths[k]}}" for k in names))
            for s in self.help:
                out.append(f"    {s.change:<{width}}" + "".join(f"{s.intervals[k]:>{widths[k]}}" for k in names))
        out += [f"  note: {n}" for n in self.notes]
        return out

    def to_dict(self) -> dict[str, Any]:
        """Its entry ``identifiability_report`` of ``fit.json``."""
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"basis": self.basis, "classes": self.classes, "intervals": self.intervals,
                "relative_half_width": {k: num(v) for k, v in self.relative.items()},
                "wide": [k for k in self.classes if self.wide(k)], "trade_offs": self.trade_offs,
                "combinations": [{"weights": c.weights, "sd": num(c.sd), "name": c.name, "interval": c.interval}
                                 for c in self.combinations],
                "what_would_help": [{"change": s.change, "intervals": s.intervals,
                                     "relative_half_width": {k: num(v) for k, v in s.relative.items()}}
                                    for s in self.help],
                "notes": self.notes, "text": self.lines()}


def _short(keys: list[str]) -> dict[str, str]:
    """Names short enough for a sentence: ``ligaments.MC.stiffness`` -> ``MC`` when every key differs only there."""
    parts = [k.split(".") for k in keys]
    if len({len(p) for p in parts}) == 1 and len(parts[0]) > 1:
        varying = [i for i in range(len(parts[0])) if len({p[i] for p in parts}) > 1]
        if len(varying) == 1 and len(keys) > 1:
            return {k: p[varying[0]] for k, p in zip(keys, parts)}
    return {k: k for k in keys}


def _in_words(sd: float, quantile: float, log: bool) -> str:
    """A 95 % interval of standard deviation ``sd`` (scaled) in words."""
    half = quantile * sd
    if not math.isfinite(half) or (log and half > math.log(NOT_DETERMINED)) or (not log and half > NOT_DETERMINED):
        return "not determined"
    if not log:
        return f"+/-{half:.2g} (scaled)"
    if half < math.log(2):
        return f"+/-{100 * math.expm1(half):.2g} %"
    factor = math.exp(half)
    return f"a factor {factor:.0f}" if factor >= 10 else f"a factor {factor:.2g}"


def _relative(sd: float, quantile: float) -> float:
    half = quantile * sd
    return math.expm1(half) if math.isfinite(half) and half <= math.log(NOT_DETERMINED) else math.nan


def _name(weights: dict[str, float], short: dict[str, str], log: bool) -> str:
    def power(key: str, c: float) -> str:
        c = abs(c)
        return short[key] if abs(c - 1) < 0.05 else f"{short[key]}^{c:.2g}"

    shown = {k: c for k, c in weights.items() if abs(c) >= SMALL_WEIGHT}
    if not log:
        return " ".join(f"{'+' if c > 0 else '-'} {abs(c):.2g} {short[k]}" for k, c in shown.items()).lstrip("+ ")
    up = [power(k, c) for k, c in shown.items() if c > 0]
    down = [power(k, c) for k, c in shown.items() if c < 0]
    if not up:
        up, down = down, []
    return " x ".join(up) + ("" if not down else " / " + (down[0] if len(down) == 1 else "(" + " x ".join(down) + ")"))


def combinations(fisher: np.ndarray, keys: list[str], log: list[bool], quantile: float) -> list[Combination]:
    """The eigen-combinations of ``fisher``, best determined first."""
    short = _short(keys)
    eig, vectors = np.linalg.eigh(fisher)
    top = max(float(eig[-1]), 1e-300)
    out = []
    for lam, v in sorted(zip(eig, vectors.T), key=lambda p: -p[0]):
        scale = float(np.max(np.abs(v)))
        c = v / scale
        if c[np.argmax(np.abs(c))] < 0:
            c = -c
        sd = 1 / (math.sqrt(lam) * scale) if lam > NULL_EIGENVALUE * top else math.inf
        weights = {k: float(x) for k, x in zip(keys, c)}
        all_log = all(lg for lg, x in zip(log, c) if abs(x) >= SMALL_WEIGHT)
        out.append(Combination(weights, sd, _name(weights, short, all_log), _in_words(sd, quantile, all_log)))
    return out


def standard_errors(fisher: np.ndarray) -> np.ndarray:
    """Each scaled parameter's standard deviation from ``fisher`` (infinite where it does not determine it)."""
    eig, vectors = np.linalg.eigh(fisher)
    keep = eig > NULL_EIGENVALUE * max(float(eig[-1]), 1e-300)
    var = (vectors[:, keep] ** 2) @ (1 / eig[keep])
    null = (vectors[:, ~keep] ** 2).sum(axis=1) > 1e-6
    return np.where(null, math.inf, np.sqrt(var))


def wald_classes(free: list[FreeParameter], w: np.ndarray, se: np.ndarray, quantile: float) -> dict[str, str]:
    """The classes from the Wald intervals (see the module docstring)."""
    out = {}
    for f, wi, s in zip(free, w, se):
        lo, hi = f.scaled_bounds
        if not math.isfinite(s):
            out[f.key] = STRUCTURAL
        elif wi - quantile * s < lo or wi + quantile * s > hi:
            out[f.key] = PRACTICAL
        else:
            out[f.key] = IDENTIFIABLE
    return out


def _fisher(S: np.ndarray) -> np.ndarray:
    return S.T @ S


def _sensitivity(solver: SteppingSolver, e: Prepared, targets: Targets, grid: np.ndarray, free: list[FreeParameter],
                 w: np.ndarray, sigma: np.ndarray, params: Any = None) -> np.ndarray | None:
    """The weighted sensitivity of ``targets``' columns at ``w`` (None where the run cannot be evaluated)."""
    # The experiment's own grid keeps its step control; another (a longer window's) is a fixed-step grid.
    tolerances = e.tolerances if grid is e.grid else None
    residuals = ExperimentResiduals(solver, e.model, params if params is not None else e.params, targets, grid, free,
                                    tolerances)
    curves = residuals.curves(w)
    if curves is None:
        return None
    m, n_c, k = curves.dy.shape
    present = targets.present.ravel(order="F")
    return (curves.dy / sigma[:, :, None]).transpose(1, 0, 2).reshape(n_c * m, k)[present]


def _unit(column: str) -> str:
    if column.endswith("_deg"):
        return "deg"
    if column.startswith("force_") or column.endswith("_force") or column == "load":
        return "N"
    return "m" if column in ("x0", "y0", "xc", "xc_tibia") else column


def _candidates(e: Prepared) -> list[str]:
    names = e.model.output_names
    offered = [c for c in MEASURABLE + PATELLA_MEASURABLE if c in names] + [f"force_{m}" for m in e.model.ligaments]
    return [c for c in offered if c not in e.targets.columns]


def _sample(times: np.ndarray, columns: list[str]) -> Targets:
    values = np.zeros((len(times), len(columns)))
    return Targets(times, columns, values, np.full(values.shape, np.nan), "what would help")


def report(solver: SteppingSolver, experiments: list[Prepared], free: list[FreeParameter], w: np.ndarray,
           sigmas: list[np.ndarray], S: np.ndarray, quantile: float, profiles: dict[str, Profile],
           scenarios: bool = True) -> IdentifiabilityReport:
    """What the data of a fit determine, and what would help.

    Parameters
    ----------
    solver : SteppingSolver
        The fit's method.
    experiments : list of Prepared
        The fit's experiments.
    free : list of FreeParameter
    w : (k,) array
        The fit (scaled).
    sigmas : list of (m, c) arrays
        Each experiment's noise levels (the reported ones).
    S : (n, k) array
        The weighted sensitivity at ``w``.
    quantile : float
        The quantile of the fit's 95 % intervals.
    profiles : dict
        The profiles (their classes win over the Wald ones).
    scenarios : bool, default True
        Measure what would help (a few evaluations of the fit's residuals).

    Returns
    -------
    IdentifiabilityReport
    """
    keys = [f.key for f in free]
    log = [f.log for f in free]
    short = _short(keys)
    fisher = _fisher(S)
    se = standard_errors(fisher)
    classes = wald_classes(free, w, se, quantile)
    basis = "Fisher information at the fit, Wald intervals"
    if profiles:
        classes.update({k: p.identifiability for k, p in profiles.items()})
        basis = "profiles for the classes; Fisher information at the fit for the combinations"
    intervals = {k: _in_words(s, quantile, lg) for k, s, lg in zip(keys, se, log)}
    trade_offs = _trade_offs(fisher, keys, short, se)
    relative = {k: _relative(s, quantile) if lg else math.nan for k, s, lg in zip(keys, se, log)}
    out = IdentifiabilityReport(basis, classes, combinations(fisher, keys, log, quantile), intervals, trade_offs,
                                relative=relative)
    if scenarios:
        _what_would_help(out, solver, experiments, free, w, sigmas, fisher, quantile, log)
    return out


def _trade_offs(fisher: np.ndarray, keys: list[str], short: dict[str, str], se: np.ndarray) -> list[str]:
    """Sentences for the pairs whose estimates are correlated beyond 0.9."""
    eig, vectors = np.linalg.eigh(fisher)
    keep = eig > NULL_EIGENVALUE * max(float(eig[-1]), 1e-300)
    cov = (vectors[:, keep] / eig[keep]) @ vectors[:, keep].T
    out = []
    for a in range(len(keys)):
        for b in range(a + 1, len(keys)):
            if not (math.isfinite(se[a]) and math.isfinite(se[b])):
                continue
            r = cov[a, b] / math.sqrt(cov[a, a] * cov[b, b])
            if abs(r) > 0.9:
                what = "a larger one with a larger" if r > 0 else "one for the other"
                out.append(f"{short[keys[a]]} and {short[keys[b]]} trade off (correlation {r:.2f}: the data take "
                           f"{what})")
    return out


def _scenario(change: str, fisher: np.ndarray, keys: list[str], quantile: float, log: list[bool]) -> Scenario:
    se = standard_errors(fisher)
    return Scenario(change, {k: _in_words(s, quantile, lg) for k, s, lg in zip(keys, se, log)},
                    {k: _relative(s, quantile) if lg else math.nan for k, s, lg in zip(keys, se, log)})


def _what_would_help(out: IdentifiabilityReport, solver: SteppingSolver, experiments: list[Prepared],
                     free: list[FreeParameter], w: np.ndarray, sigmas: list[np.ndarray], fisher: np.ndarray,
                     quantile: float, log: list[bool]) -> None:
    keys = [f.key for f in free]
    first, sigma = experiments[0], sigmas[0]
    out.help.append(_scenario("these data", fisher, keys, quantile, log))
    out.help.append(_scenario("half the noise", 4 * fisher, keys, quantile, log))
    level = {c: float(np.nanmean(sigma[:, j])) for j, c in enumerate(first.targets.columns)}
    by_unit = {_unit(c): v for c, v in level.items()}
    times = first.targets.t
    probes = {}
    for column in _candidates(first):
        probe = _sample(times, [column])
        found = _probe(solver, first, probe, free, w)
        if found is not None:
            probes[column] = found
    # A column of a unit no target has: 1 % of the largest range of that unit's columns (a transducer's
    # noise does not depend on which ligament it is on).
    spread: dict[str, float] = {}
    for column, (_, y) in probes.items():
        spread[_unit(column)] = max(spread.get(_unit(column), 0.0), float(np.ptp(y)))
    candidates = []
    for column, (S_probe, _) in probes.items():
        unit = _unit(column)
        noise, assumed = by_unit.get(unit), "as the targets'"
        if noise is None:
            noise, assumed = 0.01 * max(spread[unit], 1e-12), f"1 % of the largest {unit} range"
        candidates.append(_scenario(f"+ {column} ({noise:.2g} {unit}, {assumed})",
                                    fisher + _fisher(S_probe / noise), keys, quantile, log))
    worst = max(range(len(keys)), key=lambda i: np.nan_to_num(out.help[0].relative[keys[i]], nan=np.inf))
    candidates.sort(key=lambda s: np.nan_to_num(s.relative[keys[worst]], nan=np.inf))
    out.help += candidates[:MAX_COLUMNS]
    longer = _longer_window(solver, first, free, w, level)
    if isinstance(longer, str):
        out.notes.append(longer)
    else:
        S_long, t_end = longer
        others = fisher - _fisher(_weighted_own(solver, first, free, w, sigma))
        out.help.append(_scenario(f"window to {t_end:.3g} s", others + _fisher(S_long), keys, quantile, log))


def _probe(solver: SteppingSolver, e: Prepared, targets: Targets, free: list[FreeParameter],
           w: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A candidate column's unweighted sensitivity (m, k) and values (m,) at ``w``, None where it cannot be had."""
    curves = ExperimentResiduals(solver, e.model, e.params, targets, e.grid, free, e.tolerances).curves(w)
    return None if curves is None else (curves.dy[:, 0, :], curves.y[:, 0])


def _weighted_own(solver: SteppingSolver, e: Prepared, free: list[FreeParameter], w: np.ndarray,
                  sigma: np.ndarray) -> np.ndarray:
    S = _sensitivity(solver, e, e.targets, e.grid, free, w, np.where(np.isfinite(sigma), sigma, 1.0))
    assert S is not None  # the fit evaluated it
    return S


def _longer_window(solver: SteppingSolver, e: Prepared, free: list[FreeParameter], w: np.ndarray,
                   level: dict[str, float]) -> tuple[np.ndarray, float] | str:
    """The weighted sensitivity of the first experiment's columns over a window twice as long (its samples
    continued at their mean spacing), or why it cannot be had."""
    t = e.targets.t
    spacing = float(np.mean(np.diff(t))) if len(t) > 1 else float(t[0])
    t_end = 2 * float(t[-1])
    times = np.concatenate([t, np.arange(t[-1] + spacing, t_end + 0.5 * spacing, spacing)])
    t_end = float(times[-1])
    try:
        params = apply_overrides(e.params, {"simulation.t_end": max(t_end, float(e.params["simulation.t_end"]))})
        probe = _sample(times, list(e.targets.columns))
        grid = grid_for(params, probe)
        sigma = np.tile([level[c] for c in e.targets.columns], (len(times), 1))
        S = _sensitivity(solver, e, probe, grid, free, w, sigma, params)
    except (ParameterError, SimulationError) as err:
        return f"a window to {t_end:.3g} s cannot be had: {err}"
    if S is None:
        return f"a window to {t_end:.3g} s cannot be had: the run does not continue that far at the fitted values"
    return S, t_end
