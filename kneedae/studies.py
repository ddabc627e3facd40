"""The paper's studies (seed, Results and Discussion, Figs. 3-10) and the verdicts on its claims C1-C8.

Analysis layer: imports :mod:`kneedae.api`, :mod:`kneedae.parameters` and :mod:`kneedae.solution`, never the
command line. Three studies write PNG figures and CSV numbers into ``out_dir`` (default ``studies/figures``):

- :func:`friction_study`: mu = 0.008 against 0.02 (Figs. 3-5), ``friction_traces.csv``;
- :func:`body_weight_study`: body mass 50-100 kg (Figs. 6-10), ``body_weight.csv`` and ``body_weight_traces.csv``;
- :func:`sensitivity_study`: one factor at a time over the decisions MODEL.md took where the paper is silent,
  plus the seed's one-linearisation-per-step solver, ``sensitivity.csv`` (the features of every setting).

Verdicts are computed in two pure steps: *features* (numbers taken from the curves: peaks, means, extrema,
inflections, margins) and *rules* (``rule_c1`` ... ``rule_c8``: features -> verdict). :func:`write_report`
recomputes everything from the CSVs only.
"""

from __future__ import annotations

import csv
import math
import os
import re
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .api import simulate
from .parameters import Parameters, preset
from .solution import SimulationError, Solution

FIG_DIR = Path("studies/figures")
REPORT = Path("studies/REPORT.md")
LIGAMENTS = ("MC", "LC", "AC", "PC")
FORCES = ("contact_force",) + tuple(f"force_{m}" for m in LIGAMENTS)
TRACE_COLUMNS = ("t", "flexion_deg", "contact_force", "friction_force") + FORCES[1:]
MUS = (0.008, 0.02)
MASSES = (50, 60, 70, 80, 90, 100)
TIMES = (0.02, 0.04, 0.06, 0.08, 0.10)
#: Time span of the paper's Figs. 4-5 and of its body-weight times (s): shape claims are judged on [0, WINDOW].
WINDOW = 0.10
#: Sensitivity factors: parameter key -> values (one factor at a time, the others at the preset's values).
SENSITIVITY = {
    "ligaments.initial_strain": (0.01, 0.0175, 0.025, 0.0325, 0.04),
    "initial.flexion_deg": (20.0, 25.0, 30.0, 35.0, 40.0),
    "friction.slip_velocity": (1e-4, 3.16e-4, 1e-3, 3.16e-3, 1e-2),
    "load.duration": (0.05, 0.0875, 0.125, 0.1625, 0.2),
    "load.peak": (30.0, 45.0, 60.0, 75.0, 90.0),
}
#: The solver is a factor too: ``newmark-linearised`` is the seed's single linearisation per step.
METHOD_FACTOR = ("method", ("newmark-linearised",))
CLAIMS = {
    "C1": "A larger friction coefficient (0.008 -> 0.02) decreases the contact force (Fig. 3).",
    "C2": "The friction force is negligibly small next to the contact force (Fig. 3).",
    "C3": "The LC force rises by about 50% from mu = 0.008 to 0.02 (Figs. 4-5).",
    "C4": "The MC force peak falls by about 36% from mu = 0.008 to 0.02 (Figs. 4-5).",
    "C5": "Cruciate forces decrease as mu rises and change shape: at low mu rise to 0.02 s, fall to 0.04 s, "
          "then rise sharply; at high mu AC rises without inflection, PC has an inflection after 0.06 s (Figs. 4-5).",
    "C6": "At 0.02 s the contact force is nearly independent of body mass; from 0.04 to 0.08 s it is larger "
          "below 70 kg and above 90 kg than for 70-90 kg (Fig. 6).",
    "C7": "LC and PC follow the contact force's body-mass pattern; MC peaks at 0.06 s; AC at 0.10 s peaks at "
          "80 kg and PC mirrors it with an inflection at 80 kg (Figs. 7-10).",
    "C8": "Body mass changes the magnitudes of the contact and ligament forces, not the trend of their relation "
          "with the flexion angle (Conclusions).",
}
FIGURES = {
    "C1": "friction_fig3_contact_vs_flexion.png", "C2": "friction_fig3_contact_vs_flexion.png",
    "C3": "friction_fig4_5_ligaments.png", "C4": "friction_fig4_5_ligaments.png",
    "C5": "friction_fig4_5_ligaments.png", "C6": "body_weight_fig6_contact.png",
    "C7": "body_weight_fig7_LC.png, body_weight_fig8_MC.png, body_weight_fig9_AC.png, body_weight_fig10_PC.png",
    "C8": "body_weight_vs_flexion.png",
}
AGREED, NOT_AGREED, NOT_TESTABLE = "agreed", "not agreed", "not testable"
Traces = dict[float, dict[str, np.ndarray]]


# --------------------------------------------------------------------------------------------- progress, runs
class Progress:
    """A one-line progress bar on stderr: ``label [#####.....] k/n  elapsed``."""

    def __init__(self, total: int, label: str, width: int = 30, stream=None):
        self.total, self.label, self.width, self.done = max(total, 1), label, width, 0
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.perf_counter()
        self._draw()

    def _draw(self) -> None:
        filled = int(self.width * self.done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\r{self.label} [{bar}] {self.done}/{self.total} {elapsed:5.1f} s")
        self.stream.flush()

    def step(self) -> None:
        self.done += 1
        self._draw()
        if self.done >= self.total:
            self.stream.write("\n")
            self.stream.flush()


def _run(params: Parameters, overrides: Mapping[str, Any], method: str = "newmark") -> tuple[Solution, str]:
    """One simulation; a SimulationError is recorded (its partial solution kept), never raised."""
    try:
        return simulate(params, overrides=dict(overrides), method=method), ""
    except SimulationError as err:
        return err.solution, str(err)


def _trace(sol: Solution | None) -> dict[str, np.ndarray]:
    if sol is None or len(sol.t) == 0:
        return {c: np.array([]) for c in TRACE_COLUMNS}
    return {c: np.asarray(sol[c], float) for c in TRACE_COLUMNS}


def _write_long_csv(path: Path, key: str, traces: Traces, errors: Mapping[float, str], step: int = 1) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([key, "status", *TRACE_COLUMNS])
        for k, tr in traces.items():
            status = "complete" if not errors.get(k) else "failed: " + errors[k].replace("\n", " ")
            for i in range(0, len(tr["t"]), step):
                writer.writerow([repr(float(k)), status] + [repr(float(tr[c][i])) for c in TRACE_COLUMNS])
            if not len(tr["t"]):
                writer.writerow([repr(float(k)), status] + ["nan"] * len(TRACE_COLUMNS))


def read_long_csv(path: str | Path) -> tuple[Traces, dict[float, str]]:
    """Read ``friction_traces.csv`` or ``body_weight_traces.csv``: traces by key, and each key's error ("" if ok)."""
    rows: dict[float, list[list[float]]] = {}
    errors: dict[float, str] = {}
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        for row in reader:
            k = float(row[0])
            errors[k] = "" if row[1] == "complete" else row[1]
            values = [float(x) for x in row[2:]]
            if not all(math.isnan(v) for v in values):
                rows.setdefault(k, []).append(values)
            else:
                rows.setdefault(k, [])
    cols = header[2:]
    traces = {}
    for k, vals in rows.items():
        arr = np.array(vals, float).reshape(-1, len(cols))
        traces[k] = {c: arr[:, j] for j, c in enumerate(cols)}
    return traces, errors


# ------------------------------------------------------------------------------------------ curve features
def significant_extrema(y: Sequence[float], threshold: float) -> list[tuple[int, str]]:
    """Turning points of a sampled curve that reverse by more than ``threshold`` (a zig-zag filter).

    Returns ``(index, "max" | "min")`` in order; a wiggle smaller than ``threshold`` is not a turning point.
    """
    y = np.asarray(y, float)
    out: list[tuple[int, str]] = []
    if len(y) < 3:
        return out
    i_hi = i_lo = 0
    direction = 0  # +1 rising, -1 falling, 0 undecided
    for i in range(1, len(y)):
        if y[i] > y[i_hi]:
            i_hi = i
        if y[i] < y[i_lo]:
            i_lo = i
        if direction >= 0 and y[i_hi] - y[i] > threshold and i_hi > 0:
            if direction == 1 or i_hi > i_lo:
                out.append((i_hi, "max"))
            direction, i_lo = -1, i
        elif direction <= 0 and y[i] - y[i_lo] > threshold and i_lo > 0:
            if direction == -1 or i_lo > i_hi:
                out.append((i_lo, "min"))
            direction, i_hi = 1, i
        if direction == -1 and y[i] < y[i_lo]:
            i_lo = i
        if direction == 1 and y[i] > y[i_hi]:
            i_hi = i
    return out


def inflections(t: Sequence[float], y: Sequence[float], rel: float = 0.1) -> list[float]:
    """Times of the inflection points of y(t): significant extrema of dy/dt, i.e. reversals of dy/dt larger than
    ``rel`` times max(range of dy/dt, max |dy/dt|) (so round-off on a straight line is no inflection)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if len(t) < 5:
        return []
    dy = np.gradient(y, t)
    span = max(float(np.ptp(dy)), float(np.max(np.abs(dy))))
    if span == 0.0:
        return []
    return [float(t[i]) for i, _ in significant_extrema(dy, rel * span)]


def _window(tr: Mapping[str, np.ndarray], name: str, t_max: float = WINDOW, dt: float = 1e-3):
    """``name`` resampled on a 1 ms grid over [0, t_max] (or as far as the trace goes)."""
    t = tr["t"]
    end = min(t_max, float(t[-1])) if len(t) else 0.0
    grid = np.arange(0.0, end + 0.5 * dt, dt)
    return grid, np.interp(grid, t, tr[name]) if len(t) else grid * np.nan


def shape_features(t: np.ndarray, y: np.ndarray, prefix: str) -> dict[str, float]:
    """Extrema and inflection features of one curve on [0, WINDOW]: first significant max, the min after it,
    the end value, the number of inflections in all and after 0.06 s. Significance: 2% of the curve's range."""
    nan = float("nan")
    f = {f"{prefix}_tmax": nan, f"{prefix}_tmin": nan, f"{prefix}_ymax": nan, f"{prefix}_ymin": nan,
         f"{prefix}_y0": float(y[0]) if len(y) else nan, f"{prefix}_yend": float(y[-1]) if len(y) else nan,
         f"{prefix}_tend": float(t[-1]) if len(t) else nan}
    if len(y) < 3:
        f.update({f"{prefix}_n_infl": nan, f"{prefix}_n_infl_after_006": nan})
        return f
    ext = significant_extrema(y, 0.02 * max(float(np.ptp(y)), 1e-12))
    for j, (i, kind) in enumerate(ext):
        if kind == "max":
            f[f"{prefix}_tmax"], f[f"{prefix}_ymax"] = float(t[i]), float(y[i])
            after = [k for k, kd in ext[j + 1:] if kd == "min"]
            if after:
                f[f"{prefix}_tmin"], f[f"{prefix}_ymin"] = float(t[after[0]]), float(y[after[0]])
            break
    infl = inflections(t, y)
    f[f"{prefix}_n_infl"] = float(len(infl))
    f[f"{prefix}_n_infl_after_006"] = float(sum(1 for x in infl if x > 0.06))
    return f


def friction_features(traces: Traces, errors: Mapping[float, str] | None = None,
                      low: float = MUS[0], high: float = MUS[1]) -> dict[str, float]:
    """Numbers behind C1-C5 from the traces of the two friction coefficients (whole run for peaks and means,
    [0, WINDOW] for the shapes). ``friction_complete`` is 1.0 iff both runs reached their end."""
    errors = errors or {}
    f: dict[str, float] = {"friction_complete": float(all(not errors.get(m) for m in (low, high))
                                                       and low in traces and high in traces)}
    for tag, mu in (("low", low), ("high", high)):
        tr = traces.get(mu)
        if tr is None or not len(tr["t"]):
            continue
        f[f"mean_contact_{tag}"] = float(np.mean(tr["contact_force"]))
        f[f"peak_contact_{tag}"] = float(np.max(tr["contact_force"]))
        f[f"max_abs_friction_{tag}"] = float(np.max(np.abs(tr["friction_force"])))
        for m in LIGAMENTS:
            f[f"peak_{m}_{tag}"] = float(np.max(tr[f"force_{m}"]))
            f[f"peak_{m}_{tag}_window"] = float(np.max(_window(tr, f"force_{m}")[1]))
        f[f"peak_contact_{tag}_window"] = float(np.max(_window(tr, "contact_force")[1]))
        for m in ("AC", "PC"):
            t, y = _window(tr, f"force_{m}")
            f.update(shape_features(t, y, f"{m}_{tag}"))
    return f


def body_features(table: Mapping[tuple[float, float], Mapping[str, float]], traces: Traces,
                  errors: Mapping[float, str] | None = None) -> dict[str, float]:
    """Numbers behind C6-C8. ``table[(mass, t)]`` holds each force at that time (Figs. 6-10), ``traces`` the
    whole runs by mass (for C8). Pattern margin at time t: min over masses {<70, >90} minus max over {70..90}
    (positive: larger outside the average range). Spread: (max - min) / mean over masses."""
    errors = errors or {}
    masses = sorted({m for m, _ in table})
    times = sorted({t for _, t in table})
    f: dict[str, float] = {"body_complete": float(bool(masses) and all(not errors.get(m) for m in masses))}

    def col(name: str, t: float) -> np.ndarray:
        return np.array([table[(m, t)][name] for m in masses], float)

    outer = [i for i, m in enumerate(masses) if m < 70 or m > 90]
    inner = [i for i, m in enumerate(masses) if 70 <= m <= 90]
    for name, short in (("contact_force", "contact"), ("force_LC", "LC"), ("force_PC", "PC")):
        for t in times:
            y = col(name, t)
            f[f"{short}_spread_{t:.2f}"] = float(np.ptp(y) / abs(np.mean(y))) if np.mean(y) else float("inf")
            if outer and inner:
                f[f"{short}_margin_{t:.2f}"] = float(np.min(y[outer]) - np.max(y[inner]))
    # MC: at which of the times each mass's MC force is largest
    if times:
        mc = np.array([col("force_MC", t) for t in times])  # (times, masses)
        best = [times[int(i)] for i in np.argmax(mc, axis=0)]
        f["MC_fraction_peak_at_0.06"] = float(np.mean([abs(b - 0.06) < 1e-9 for b in best]))
        last = times[-1]
        ac, pc = col("force_AC", last), col("force_PC", last)
        f["AC_argmax_mass_last"] = float(masses[int(np.argmax(ac))])
        f["last_time"] = float(last)
        if len(masses) >= 3:
            f["AC_PC_corr_last"] = float(np.corrcoef(ac, pc)[0, 1]) if np.ptp(ac) and np.ptp(pc) else float("nan")
            d2 = {masses[i]: float(pc[i - 1] - 2 * pc[i] + pc[i + 1]) for i in range(1, len(masses) - 1)}
            f["PC_d2_70_last"] = d2.get(70, float("nan"))
            f["PC_d2_90_last"] = d2.get(90, float("nan"))
    # C8: peak spread over masses and the correlation of each force with the flexion angle on [0, WINDOW]
    for name in FORCES:
        peaks, corrs = [], {}
        for m in masses:
            tr = traces.get(m)
            if tr is None or not len(tr["t"]):
                continue
            t, y = _window(tr, name)
            _, flex = _window(tr, "flexion_deg")
            peaks.append(float(np.max(y)))
            corrs[m] = float(np.corrcoef(y, flex)[0, 1]) if np.ptp(y) and np.ptp(flex) else 0.0
        short = name.replace("force_", "").replace("contact_force", "contact")
        if peaks:
            f[f"{short}_peak_spread"] = float(np.ptp(peaks) / np.mean(peaks)) if np.mean(peaks) else 0.0
        if corrs:
            ref = corrs.get(70, next(iter(corrs.values())))
            f[f"{short}_flex_corr_dev"] = float(max(abs(c - ref) for c in corrs.values()))
            f[f"{short}_flex_corr_70"] = float(ref)
    return f


# ------------------------------------------------------------------------------------------------ the rules
Verdict = tuple[str, str]  # (verdict, the deciding numbers / reason)


def _has(f: Mapping[str, float], *keys: str) -> bool:
    return all(k in f and not math.isnan(f[k]) for k in keys)


def _missing(f: Mapping[str, float], flag: str, *keys: str) -> Verdict | None:
    if not f.get(flag, 0.0):
        return NOT_TESTABLE, "a run of the study failed before its end"
    if not _has(f, *keys):
        return NOT_TESTABLE, "missing numbers: " + ", ".join(k for k in keys if not _has(f, k))
    return None


def rule_c1(f: Mapping[str, float]) -> Verdict:
    """C1 agreed iff both the mean and the peak contact force over the run are lower at mu = 0.02 than at 0.008."""
    keys = ("mean_contact_low", "mean_contact_high", "peak_contact_low", "peak_contact_high")
    if (bad := _missing(f, "friction_complete", *keys)) is not None:
        return bad
    dm = f["mean_contact_high"] / f["mean_contact_low"] - 1
    dp = f["peak_contact_high"] / f["peak_contact_low"] - 1
    ok = f["mean_contact_high"] < f["mean_contact_low"] and f["peak_contact_high"] < f["peak_contact_low"]
    why = (f"mean {f['mean_contact_low']:.2f} -> {f['mean_contact_high']:.2f} N ({100 * dm:+.3f}%), "
           f"peak {f['peak_contact_low']:.2f} -> {f['peak_contact_high']:.2f} N ({100 * dp:+.3f}%)")
    return (AGREED if ok else NOT_AGREED), why


def rule_c2(f: Mapping[str, float]) -> Verdict:
    """C2 agreed iff, at each mu, max |friction force| / max contact force < 0.05."""
    keys = ("max_abs_friction_low", "max_abs_friction_high", "peak_contact_low", "peak_contact_high")
    if (bad := _missing(f, "friction_complete", *keys)) is not None:
        return bad
    r = [f[f"max_abs_friction_{k}"] / f[f"peak_contact_{k}"] for k in ("low", "high")]
    why = f"max|F_f| / max N = {r[0]:.4f} (mu 0.008), {r[1]:.4f} (mu 0.02); threshold 0.05"
    return (AGREED if max(r) < 0.05 else NOT_AGREED), why


def rule_c3(f: Mapping[str, float]) -> Verdict:
    """C3 agreed iff peak LC(mu = 0.02) / peak LC(mu = 0.008) lies in [1.3, 1.7] (about +50%)."""
    if (bad := _missing(f, "friction_complete", "peak_LC_low", "peak_LC_high")) is not None:
        return bad
    r = f["peak_LC_high"] / f["peak_LC_low"]
    why = f"peak LC {f['peak_LC_low']:.2f} -> {f['peak_LC_high']:.2f} N, ratio {r:.4f}; band [1.3, 1.7]"
    return (AGREED if 1.3 <= r <= 1.7 else NOT_AGREED), why


def rule_c4(f: Mapping[str, float]) -> Verdict:
    """C4 agreed iff the MC peak drop 1 - peak MC(0.02) / peak MC(0.008) lies in [26%, 46%] (about 36%)."""
    if (bad := _missing(f, "friction_complete", "peak_MC_low", "peak_MC_high")) is not None:
        return bad
    drop = 1 - f["peak_MC_high"] / f["peak_MC_low"]
    why = f"peak MC {f['peak_MC_low']:.2f} -> {f['peak_MC_high']:.2f} N, drop {100 * drop:.3f}%; band [26%, 46%]"
    return (AGREED if 0.26 <= drop <= 0.46 else NOT_AGREED), why


def _c5_low_shape(f: Mapping[str, float], m: str) -> bool:
    """Rise to a maximum in [0.01, 0.03] s, fall to a minimum in [0.03, 0.05] s, then end (at WINDOW) above
    the first maximum ("rises sharply")."""
    p = f"{m}_low"
    if not _has(f, f"{p}_tmax", f"{p}_tmin", f"{p}_ymax", f"{p}_yend"):
        return False
    return (0.01 <= f[f"{p}_tmax"] <= 0.03 and 0.03 <= f[f"{p}_tmin"] <= 0.05
            and f[f"{p}_yend"] > f[f"{p}_ymax"])


def rule_c5(f: Mapping[str, float]) -> Verdict:
    """C5 agreed iff all of: (a) peak AC and peak PC are lower at mu = 0.02 than at 0.008; (b) at mu = 0.008 both
    AC and PC rise to a significant maximum (reversal > 2% of range) in [0.01, 0.03] s, fall to a minimum in
    [0.03, 0.05] s and end, at 0.10 s, above that maximum; (c) at mu = 0.02 AC ends higher than it starts and has
    no inflection on [0, 0.10] s (inflection: a turning point of dF/dt reversing by > 10% of max(range, max |dF/dt|));
    (d) at mu = 0.02 PC has at least one inflection after 0.06 s."""
    keys = ("peak_AC_low", "peak_AC_high", "peak_PC_low", "peak_PC_high", "AC_high_n_infl",
            "PC_high_n_infl_after_006", "AC_high_y0", "AC_high_yend")
    if (bad := _missing(f, "friction_complete", *keys)) is not None:
        return bad
    a = f["peak_AC_high"] < f["peak_AC_low"] and f["peak_PC_high"] < f["peak_PC_low"]
    b = _c5_low_shape(f, "AC") and _c5_low_shape(f, "PC")
    c = f["AC_high_n_infl"] == 0 and f["AC_high_yend"] > f["AC_high_y0"]
    d = f["PC_high_n_infl_after_006"] >= 1

    def g(key: str, fmt: str = ".3f") -> str:
        return format(f[key], fmt) if _has(f, key) else "none"

    why = (f"(a) peaks AC {g('peak_AC_low', '.1f')} -> {g('peak_AC_high', '.1f')} N, PC {g('peak_PC_low', '.1f')}"
           f" -> {g('peak_PC_high', '.1f')} N: {a}; (b) mu 0.008 first max/min at AC {g('AC_low_tmax')}/"
           f"{g('AC_low_tmin')} s, PC {g('PC_low_tmax')}/{g('PC_low_tmin')} s: {b}; (c) AC at mu 0.02: "
           f"{g('AC_high_n_infl', '.0f')} inflections: {c}; (d) PC at mu 0.02: "
           f"{g('PC_high_n_infl_after_006', '.0f')} inflections after 0.06 s: {d}")
    return (AGREED if a and b and c and d else NOT_AGREED), why


def _pattern(f: Mapping[str, float], short: str) -> tuple[bool, str]:
    """The Fig. 6 pattern for one force: spread over masses at 0.02 s below 5%, and positive margins at 0.04,
    0.06 and 0.08 s (larger below 70 kg and above 90 kg than for 70-90 kg)."""
    keys = [f"{short}_spread_0.02"] + [f"{short}_margin_{t:.2f}" for t in (0.04, 0.06, 0.08)]
    if not _has(f, *keys):
        return False, f"{short}: missing numbers"
    flat = f[keys[0]] < 0.05
    margins = [f[k] for k in keys[1:]]
    ok = flat and all(x > 0 for x in margins)
    return ok, (f"{short}: spread at 0.02 s {100 * f[keys[0]]:.2f}% (< 5%: {flat}), margins at 0.04/0.06/0.08 s "
                + "/".join(f"{x:+.2f}" for x in margins) + " N")


def rule_c6(f: Mapping[str, float]) -> Verdict:
    """C6 agreed iff the contact force's spread (max - min) / mean over the masses at t = 0.02 s is below 5%,
    and at each of 0.04, 0.06 and 0.08 s the smallest force among masses < 70 kg or > 90 kg exceeds the largest
    among 70-90 kg (margin > 0)."""
    if not f.get("body_complete", 0.0):
        return NOT_TESTABLE, "a run of the study failed before its end"
    ok, why = _pattern(f, "contact")
    return (AGREED if ok else NOT_AGREED), why


def rule_c7(f: Mapping[str, float]) -> Verdict:
    """C7 agreed iff all of: (a) LC and PC each satisfy the C6 pattern; (b) every mass has its largest MC force
    (over the times) at 0.06 s; (c) at the last time (0.10 s) AC is largest at 80 kg; (d) at 0.10 s PC mirrors AC
    (correlation over masses < 0) with an inflection at 80 kg (second differences at 70 and 90 kg of opposite
    sign)."""
    if not f.get("body_complete", 0.0):
        return NOT_TESTABLE, "a run of the study failed before its end"
    if not _has(f, "MC_fraction_peak_at_0.06", "AC_argmax_mass_last"):
        return NOT_TESTABLE, "missing numbers (times or masses)"
    a_lc, w_lc = _pattern(f, "LC")
    a_pc, w_pc = _pattern(f, "PC")
    b = f["MC_fraction_peak_at_0.06"] == 1.0
    c = f["AC_argmax_mass_last"] == 80
    corr, d70, d90 = (f.get(k, float("nan")) for k in ("AC_PC_corr_last", "PC_d2_70_last", "PC_d2_90_last"))
    d = corr < 0 and d70 * d90 < 0
    if math.isnan(corr):
        corr_text = "undefined (AC or PC the same at every mass)"
    else:
        corr_text = f"{corr:.3f}"
    why = (f"(a) {w_lc}; {w_pc}; (b) MC largest at 0.06 s for {100 * f['MC_fraction_peak_at_0.06']:.0f}% of "
           f"masses; (c) AC at {f.get('last_time', float('nan')):.2f} s largest at {f['AC_argmax_mass_last']:.0f}"
           f" kg; (d) corr(AC, PC) = {corr_text}, PC second differences at 70/90 kg {d70:+.3g}/{d90:+.3g} N")
    return (AGREED if a_lc and a_pc and b and c and d else NOT_AGREED), why


def rule_c8(f: Mapping[str, float]) -> Verdict:
    """C8 agreed iff, for the contact force and every ligament force, (a) the peak over [0, 0.10] s varies by at
    least 5% over the masses ((max - min) / mean) and (b) the correlation of the force with the flexion angle on
    [0, 0.10] s differs from that at 70 kg by at most 0.2 for every mass (same trend)."""
    if not f.get("body_complete", 0.0):
        return NOT_TESTABLE, "a run of the study failed before its end"
    shorts = ["contact"] + list(LIGAMENTS)
    keys = [f"{s}_peak_spread" for s in shorts] + [f"{s}_flex_corr_dev" for s in shorts]
    if not _has(f, *keys):
        return NOT_TESTABLE, "missing numbers"
    a = all(f[f"{s}_peak_spread"] >= 0.05 for s in shorts)
    b = all(f[f"{s}_flex_corr_dev"] <= 0.2 for s in shorts)
    why = "; ".join(f"{s}: peak spread {100 * f[f'{s}_peak_spread']:.1f}%, corr dev "
                    f"{f[f'{s}_flex_corr_dev']:.3f}" for s in shorts)
    return (AGREED if a and b else NOT_AGREED), f"magnitudes change: {a}, trend kept: {b} ({why})"


RULES: dict[str, Callable[[Mapping[str, float]], Verdict]] = {
    "C1": rule_c1, "C2": rule_c2, "C3": rule_c3, "C4": rule_c4,
    "C5": rule_c5, "C6": rule_c6, "C7": rule_c7, "C8": rule_c8,
}


def verdicts(features: Mapping[str, float]) -> dict[str, Verdict]:
    """Every claim's verdict and deciding numbers from the features (friction and body-weight merged)."""
    return {c: rule(features) for c, rule in RULES.items()}


# ----------------------------------------------------------------------------------------------- the studies
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _friction_runs(params: Parameters, mus: Sequence[float], method: str = "newmark",
                   extra: Mapping[str, Any] | None = None, progress: Progress | None = None):
    traces: Traces = {}
    errors: dict[float, str] = {}
    for mu in mus:
        sol, err = _run(params, {**(extra or {}), "friction.mu": mu}, method)
        traces[float(mu)], errors[float(mu)] = _trace(sol), err
        if progress:
            progress.step()
    return traces, errors


def _body_runs(params: Parameters, masses: Sequence[float], times: Sequence[float], method: str = "newmark",
               extra: Mapping[str, Any] | None = None, progress: Progress | None = None):
    traces: Traces = {}
    errors: dict[float, str] = {}
    table: dict[tuple[float, float], dict[str, float]] = {}
    for m in masses:
        sol, err = _run(params, {**(extra or {}), "body.mass": m}, method)
        tr = _trace(sol)
        traces[float(m)], errors[float(m)] = tr, err
        for t in times:
            ok = len(tr["t"]) and tr["t"][-1] >= t - 1e-12
            table[(float(m), float(t))] = {c: float(np.interp(t, tr["t"], tr[c])) if ok else float("nan")
                                           for c in ("flexion_deg",) + FORCES}
        if progress:
            progress.step()
    return table, traces, errors


def friction_study(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
                   mus: Sequence[float] = MUS, method: str = "newmark") -> list[Path]:
    """mu = 0.008 against 0.02 on ``params`` (Figs. 3-5). Writes ``friction_traces.csv`` (every output step of
    both runs), ``friction_fig3_contact_vs_flexion.png`` and ``friction_fig4_5_ligaments.png``."""
    params = params or preset()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    traces, errors = _friction_runs(params, mus, method, progress=Progress(len(mus), "friction   "))
    paths = [out / "friction_traces.csv", out / FIGURES["C1"], out / FIGURES["C3"]]
    _write_long_csv(paths[0], "mu", traces, errors)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (mu, tr), style in zip(traces.items(), ("-", "--", ":", "-.")):
        ax.plot(tr["flexion_deg"], tr["contact_force"], "k" + style, label=f"contact, mu = {mu:g}")
        ax.plot(tr["flexion_deg"], tr["friction_force"], "r" + style, label=f"friction, mu = {mu:g}")
    ax.set_xlabel("flexion angle (deg)")
    ax.set_ylabel("force (N)")
    ax.set_title("Fig. 3: contact and friction force against flexion")
    ax.legend()
    fig.tight_layout()
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, len(traces), figsize=(5.5 * len(traces), 4.2), sharey=True, squeeze=False)
    for ax, (mu, tr) in zip(axes[0], traces.items()):
        for m in LIGAMENTS:
            ax.plot(tr["t"], tr[f"force_{m}"], label=m)
        ax.axvline(WINDOW, color="grey", lw=0.5)
        ax.set_title(f"ligament forces, mu = {mu:g}" + ("" if not errors[mu] else " [FAILED]"))
        ax.set_xlabel("time (s)")
        ax.legend()
    axes[0][0].set_ylabel("force (N)")
    fig.tight_layout()
    fig.savefig(paths[2], dpi=110)
    plt.close(fig)
    return paths


def _read_body_table(path: str | Path) -> dict[tuple[float, float], dict[str, float]]:
    table = {}
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            table[(float(row["mass"]), float(row["t"]))] = {c: float(row[c]) for c in ("flexion_deg",) + FORCES}
    return table


def body_weight_study(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
                      masses: Sequence[float] = MASSES, times: Sequence[float] = TIMES,
                      method: str = "newmark") -> list[Path]:
    """Body mass ``masses`` (kg) at ``times`` (s) (Figs. 6-10). Writes ``body_weight.csv`` (each force at each
    mass and time), ``body_weight_traces.csv`` (each run on a 1 ms grid), one figure per force against mass
    (one curve per time) and ``body_weight_vs_flexion.png`` (forces against flexion, one curve per mass)."""
    params = params or preset()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table, traces, errors = _body_runs(params, masses, times, method,
                                       progress=Progress(len(masses), "body weight"))
    paths = [out / "body_weight.csv", out / "body_weight_traces.csv"]
    with open(paths[0], "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["mass", "t", "status", "flexion_deg", *FORCES])
        for (m, t), row in table.items():
            status = "complete" if not errors[m] else "failed: " + errors[m]
            writer.writerow([repr(m), repr(t), status] + [repr(row[c]) for c in ("flexion_deg",) + FORCES])
    step = max(1, round(1e-3 / float(np.median(np.diff(next(iter(traces.values()))["t"]))))) \
        if traces and len(next(iter(traces.values()))["t"]) > 1 else 1
    _write_long_csv(paths[1], "mass", traces, errors, step=step)
    plt = _plt()
    names = {"contact_force": ("fig6_contact", "contact force"), "force_LC": ("fig7_LC", "LC force"),
             "force_MC": ("fig8_MC", "MC force"), "force_AC": ("fig9_AC", "AC force"),
             "force_PC": ("fig10_PC", "PC force")}
    ms = sorted({m for m, _ in table})
    for name, (tag, label) in names.items():
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        for t in sorted({t for _, t in table}):
            ax.plot(ms, [table[(m, t)][name] for m in ms], "o-", label=f"t = {t:.2f} s")
        ax.set_xlabel("body mass (kg)")
        ax.set_ylabel(f"{label} (N)")
        ax.set_title(f"Fig. {tag[3:].split('_')[0]}: {label} against body mass")
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / f"body_weight_{tag}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    fig, axes = plt.subplots(1, len(FORCES), figsize=(4 * len(FORCES), 3.8))
    for ax, name in zip(axes, FORCES):
        for m, tr in traces.items():
            t, y = _window(tr, name)
            _, flex = _window(tr, "flexion_deg")
            ax.plot(flex, y, label=f"{m:g} kg")
        ax.set_title(f"{name}, t <= {WINDOW:g} s")
        ax.set_xlabel("flexion angle (deg)")
    axes[0].set_ylabel("force (N)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "body_weight_vs_flexion.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _settings(factors: Mapping[str, Sequence[Any]], methods: Sequence[str]) -> list[tuple[str, Any, dict, str]]:
    rows = [("baseline", "", {}, "newmark")]
    for key, values in factors.items():
        rows += [(key, v, {key: v}, "newmark") for v in values]
    rows += [("method", m, {}, m) for m in methods]
    return rows


def sensitivity_study(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
                      factors: Mapping[str, Sequence[Any]] | None = None,
                      methods: Sequence[str] = METHOD_FACTOR[1],
                      masses: Sequence[float] = MASSES, times: Sequence[float] = TIMES) -> list[Path]:
    """Every claim's features, one factor at a time (``factors``: key -> values, default :data:`SENSITIVITY`;
    ``methods``: further solvers run on the preset). Each setting runs the friction pair and the body-mass
    sweep. Writes ``sensitivity.csv`` (one row per setting: factor, value, the features) and
    ``sensitivity.png`` (verdict of each claim at each setting)."""
    params = params or preset()
    factors = SENSITIVITY if factors is None else factors
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = _settings(factors, methods)
    progress = Progress(len(settings) * (len(MUS) + len(masses)), "sensitivity")
    rows = []
    for factor, value, extra, method in settings:
        ft, fe = _friction_runs(params, MUS, method, extra, progress)
        table, bt, be = _body_runs(params, masses, times, method, extra, progress)
        feats = {**friction_features(ft, fe), **body_features(table, bt, be)}
        errs = "; ".join(sorted({e for e in list(fe.values()) + list(be.values()) if e}))
        rows.append({"factor": factor, "value": value, "errors": errs, **feats})
    keys = sorted({k for r in rows for k in r} - {"factor", "value", "errors"})
    paths = [out / "sensitivity.csv", out / "sensitivity.png"]
    with open(paths[0], "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["factor", "value", "errors", *keys])
        for r in rows:
            writer.writerow([r["factor"], r["value"], r["errors"]] + [repr(float(r.get(k, float("nan"))))
                                                                      for k in keys])
    _plot_sensitivity(read_sensitivity(paths[0]), paths[1])
    return paths


def read_sensitivity(path: str | Path) -> list[dict[str, Any]]:
    """Rows of ``sensitivity.csv``: factor, value (str), errors, and the features as floats."""
    rows = []
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            feats = {k: float(v) for k, v in row.items() if k not in ("factor", "value", "errors")}
            rows.append({"factor": row["factor"], "value": row["value"], "errors": row["errors"], "features": feats})
    return rows


def _plot_sensitivity(rows: list[dict[str, Any]], path: Path) -> None:
    plt = _plt()
    code = {AGREED: 1.0, NOT_AGREED: 0.0, NOT_TESTABLE: 0.5}
    labels = [f"{r['factor'].split('.')[-1]}={r['value']}" if r["factor"] != "baseline" else "baseline"
              for r in rows]
    grid = np.array([[code[verdicts(r["features"])[c][0]] for r in rows] for c in CLAIMS])
    fig, ax = plt.subplots(figsize=(max(6, 0.32 * len(rows) + 2), 3.6))
    ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_yticks(range(len(CLAIMS)), list(CLAIMS))
    ax.set_xticks(range(len(rows)), labels, rotation=90, fontsize=7)
    ax.set_title("verdicts by setting (green agreed, red not agreed, yellow not testable)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------ the report
def report_verdicts(figures_dir: str | Path = FIG_DIR) -> dict[str, Verdict]:
    """The verdicts, recomputed from ``friction_traces.csv``, ``body_weight.csv`` and ``body_weight_traces.csv``."""
    d = Path(figures_dir)
    ft, fe = read_long_csv(d / "friction_traces.csv")
    bt, be = read_long_csv(d / "body_weight_traces.csv")
    return verdicts({**friction_features(ft, fe), **body_features(_read_body_table(d / "body_weight.csv"), bt, be)})


def _flips(figures_dir: Path, baseline: Mapping[str, Verdict]) -> dict[str, list[str] | None]:
    """Per claim, the settings of ``sensitivity.csv`` whose verdict differs from ``baseline`` (None: no file)."""
    path = figures_dir / "sensitivity.csv"
    flips: dict[str, list[str] | None] = {c: [] for c in CLAIMS}
    if not path.exists():
        return {c: None for c in CLAIMS}
    for r in read_sensitivity(path):
        if r["factor"] == "baseline":
            continue
        v = verdicts(r["features"])
        for c in CLAIMS:
            if v[c][0] != baseline[c][0]:
                flips[c].append(f"{r['factor']} = {r['value']} -> {v[c][0]}")
    return flips


def _flip_text(flips: list[str] | None, short: bool = False) -> str:
    if flips is None:
        return "not run"
    if not flips:
        return "no" if short else "no setting flips it"
    return f"yes ({len(flips)} of the settings)" if short else "flipped by " + "; ".join(flips)


def _sensitivity_summary(figures_dir: Path) -> list[str]:
    path = figures_dir / "sensitivity.csv"
    if not path.exists():
        return []
    lines = ["| setting | " + " | ".join(CLAIMS) + " | run errors |", "|---|" + "---|" * (len(CLAIMS) + 1)]
    short = {AGREED: "yes", NOT_AGREED: "no", NOT_TESTABLE: "n/t"}
    for r in read_sensitivity(path):
        v = verdicts(r["features"])
        label = "baseline" if r["factor"] == "baseline" else f"{r['factor']} = {r['value']}"
        err = (r["errors"][:80] + "...") if len(r["errors"]) > 80 else r["errors"]
        lines.append(f"| {label} | " + " | ".join(short[v[c][0]] for c in CLAIMS) + f" | {err} |")
    return lines


def _c3_c4_numbers(figures_dir: Path) -> list[str]:
    """The friction numbers of the baseline and of each solver row, over the whole run and over [0, WINDOW]
    (the paper's time axis), and which verdicts the solver flips: the discussion's numbers."""
    path = figures_dir / "sensitivity.csv"
    if not path.exists():
        return ["   (sensitivity study not run)"]
    out = []
    rows = read_sensitivity(path)
    base = next((verdicts(r["features"]) for r in rows if r["factor"] == "baseline"), None)
    for r in rows:
        f = r["features"]
        if r["factor"] not in ("baseline", "method") or not _has(f, "peak_LC_low", "peak_LC_high", "peak_MC_low"):
            continue
        label = "converged Newmark (baseline)" if r["factor"] == "baseline" else f"`{r['value']}`"
        text = (f"   - {label}: whole run: LC ratio {f['peak_LC_high'] / f['peak_LC_low']:.4f}, MC drop "
                f"{100 * (1 - f['peak_MC_high'] / f['peak_MC_low']):.2f}%, peak contact change "
                f"{100 * (f['peak_contact_high'] / f['peak_contact_low'] - 1):+.3f}%, max|F_f|/max N at mu 0.02 "
                f"{f['max_abs_friction_high'] / f['peak_contact_high']:.4f}")
        if _has(f, "peak_LC_low_window", "peak_MC_low_window", "peak_contact_low_window"):
            text += (f"; on [0, {WINDOW:g}] s: LC ratio {f['peak_LC_high_window'] / f['peak_LC_low_window']:.4f}, "
                     f"MC drop {100 * (1 - f['peak_MC_high_window'] / f['peak_MC_low_window']):.2f}%, peak contact "
                     f"change {100 * (f['peak_contact_high_window'] / f['peak_contact_low_window'] - 1):+.3f}%")
        if r["factor"] == "method" and base is not None:
            v = verdicts(f)
            changed = [f"{c} {base[c][0]} -> {v[c][0]}" for c in CLAIMS if v[c][0] != base[c][0]]
            text += ". Verdicts it changes: " + ("; ".join(changed) if changed else "none")
        out.append(text)
    lin = next((r["features"] for r in rows if r["factor"] == "method" and r["value"] == "newmark-linearised"), None)
    ref = next((r["features"] for r in rows if r["factor"] == "baseline"), None)
    if lin is not None and ref is not None and _has(lin, "peak_LC_low", "peak_LC_high", "peak_MC_low", "peak_MC_high"):
        d_lo, d_hi = lin["peak_LC_low"] - ref["peak_LC_low"], lin["peak_LC_high"] - ref["peak_LC_high"]
        m_lo, m_hi = lin["peak_MC_low"] - ref["peak_MC_low"], lin["peak_MC_high"] - ref["peak_MC_high"]
        step = ref["peak_LC_high"] - ref["peak_LC_low"]
        text = (f"   - linearised minus converged, same mu: peak LC {d_lo:+.1f} N (mu 0.008), {d_hi:+.1f} N (mu 0.02);"
                f" peak MC {m_lo:+.1f} N, {m_hi:+.1f} N; the converged LC change from mu 0.008 to 0.02 is"
                f" {step:+.2f} N")
        if abs(d_hi) > abs(d_lo) and abs(d_hi - d_lo) > 10 * abs(step):
            text += (". The solver's error grows with mu and is more than ten times the friction effect, so the"
                     " change it reports between the two mu is mostly its own error")
        out.append(text)
    return out


def _monotone_counts(table: Mapping[tuple[float, float], Mapping[str, float]]) -> tuple[int, int]:
    """How many (force, time) curves against body mass are monotone, of how many."""
    masses = sorted({m for m, _ in table})
    times = sorted({t for _, t in table})
    n = total = 0
    for name in FORCES:
        for t in times:
            dy = np.diff([table[(m, t)][name] for m in masses])
            total += 1
            n += int(bool(np.all(dy >= -1e-9) or np.all(dy <= 1e-9)))
    return n, total


def _discussion(d: Path) -> list[str]:
    """The discussion, its numbers computed from the CSVs in ``d``."""
    ft, fe = read_long_csv(d / "friction_traces.csv")
    f = friction_features(ft, fe)
    table = _read_body_table(d / "body_weight.csv")
    mono, total = _monotone_counts(table)
    rows = read_sensitivity(d / "sensitivity.csv") if (d / "sensitivity.csv").exists() else []
    base = next((verdicts(r["features"]) for r in rows if r["factor"] == "baseline"), None)

    def flipped(factor: str) -> str:
        if base is None:
            return "(sensitivity study not run)"
        out = []
        for r in rows:
            if r["factor"] == factor:
                v = verdicts(r["features"])
                out += [f"{c} at {r['value']}" for c in CLAIMS if v[c][0] != base[c][0]]
        return "verdicts flipped: " + (", ".join(out) if out else "none")

    lines = []
    if _has(f, "max_abs_friction_high", "peak_contact_high", "peak_LC_low", "peak_LC_high"):
        lines += [
            f"In the converged model friction is small: at most {f['max_abs_friction_high']:.2f} N at mu = 0.02 against"
            f" a contact force peaking at {f['peak_contact_high']:.0f} N (C2). Raising mu from 0.008 to 0.02 moves the",
            f"peak LC force by {f['peak_LC_high'] - f['peak_LC_low']:+.2f} N and the peak MC force by"
            f" {f['peak_MC_high'] - f['peak_MC_low']:+.2f} N, fractions of a percent, not the 36-50% the paper",
            "reports (C3, C4); C1 turns on the sign of a sub-percent change of the contact force. Likely causes:",
            "",
        ]
    lines += [
        "1. **A single linearisation per step.** The seed neglects Delta^2 terms and solves one linear system",
        "   per Newmark step; this package measured that scheme as not convergent (`kneedae compare`: about",
        "   0.25 deg of flexion and ~120 N of ligament force off at every step size, while with mu = 0 it is",
        "   second order: expanding about the previous state makes the Newmark trial velocity -v_n, so the",
        "   friction law is linearised at the opposite slip velocity, a gap that does not shrink with h). Tested: the",
        "   `method = newmark-linearised` row of the sensitivity table reruns every claim with that solver:",
        "",
    ]
    lines += _c3_c4_numbers(d) + [
        "",
        "   A verdict that the linearised solver turns to \"agreed\" is one the paper may owe to its numerics",
        "   rather than to friction.",
        "2. **The friction sign rule.** The seed sets the friction direction by extension/flexion",
        "   (delta = +-gamma); MODEL.md uses the regularised Coulomb law against the slip velocity. A rule fixed",
        "   by the rotation sense applies the full mu N even where the slip is nearly zero and may oppose the",
        "   actual slip. The `friction.slip_velocity` rows (v_eps 1e-4 to 1e-2 m/s, from nearly sign(v_s) to",
        f"   strongly smoothed) bound the effect of the law's shape: {flipped('friction.slip_velocity')}. The",
        "   seed's rule itself is not implemented here, so it is not tested directly.",
        "3. **The garbled equations.** The seed's equations of motion and its friction terms are partly",
        "   illegible and MODEL.md reconstructs them. In this reconstruction body mass enters only through the",
        "   shank's mass and inertia (gravity is off in the paper preset), and "
        f"{mono} of the {total} force-against-mass curves at the",
        "   study's times are monotone; the paper's non-monotone patterns (a minimum for 70-90 kg, an AC",
        "   maximum at 80 kg; C6, C7) are not what this reconstruction produces: they may come from terms the",
        "   seed's garbled text hides, or from its numerics (the linearised row above tests the latter).",
        "4. **Undocumented inputs** (MODEL.md decisions): "
        + "; ".join(f"`{k}`: {flipped(k)}" for k in SENSITIVITY) + ".",
        "",
    ]
    return lines


def write_report(figures_dir: str | Path = FIG_DIR, path: str | Path = REPORT,
                 command: str = "python studies/run_studies.py report") -> Path:
    """Write REPORT.md from the CSVs in ``figures_dir`` only: per claim the claim, deciding numbers, verdict,
    figure and whether a sensitivity setting flips it; then the discussion."""
    d, path = Path(figures_dir), Path(path)
    try:
        shown = Path(os.path.relpath(d))
    except ValueError:
        shown = d
    v = report_verdicts(d)
    flips = _flips(d, v)
    try:
        rel = Path(os.path.relpath(d, path.parent))
    except ValueError:
        rel = d
    lines = [
        "# Paper claims C1-C8 against the model",
        "",
        f"Generated by `{command}` from the CSV files in `{shown}` (do not edit by hand; rerun the studies",
        "with `python studies/run_studies.py all`). Verdicts are computed from the data by the rules stated in",
        "`kneedae/studies.py` (`rule_c1` ... `rule_c8`); the sensitivity column says whether any one-factor change",
        "(MODEL.md decisions: initial strain, initial flexion, slip velocity, pulse duration and peak) or the",
        "seed's single-linearisation solver (`newmark-linearised`) changes the verdict.",
        "",
        "| claim | verdict | flipped by sensitivity? |",
        "|---|---|---|",
    ]
    for c in CLAIMS:
        lines.append(f"| {c} | {v[c][0]} | {_flip_text(flips[c], short=True)} |")
    lines.append("")
    for c, text in CLAIMS.items():
        rule = RULES[c].__doc__.strip().replace("\n   ", "").replace("    ", " ")
        lines += [f"## {c}", "", f"- Claim: {text}", f"- Rule: {' '.join(rule.split())}",
                  f"- Numbers: {v[c][1]}", f"- **Verdict: {v[c][0]}**",
                  "- Figure: " + ", ".join(f"[{x.strip()}]({rel / x.strip()})" for x in FIGURES[c].split(",")),
                  "- Sensitivity: " + _flip_text(flips[c]),
                  ""]
    lines += ["## Sensitivity table", "", f"From `{shown / 'sensitivity.csv'}`; figure "
              f"[sensitivity.png]({rel / 'sensitivity.png'}). yes = agreed, no = not agreed, n/t = not testable.", ""]
    lines += _sensitivity_summary(d) + [""]
    lines += [
        "## Discussion: where the model and the paper disagree",
        "",
    ]
    lines += _discussion(d)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def parse_report(path: str | Path) -> dict[str, str]:
    """The verdict of each claim as written in REPORT.md (its ``**Verdict: ...**`` lines)."""
    found, claim = {}, None
    for line in Path(path).read_text().splitlines():
        if re.fullmatch(r"## C\d+", line.strip()):
            claim = line.strip()[3:]
        elif claim and line.startswith("- **Verdict: "):
            found[claim] = line[len("- **Verdict: "):].rstrip("*")
            claim = None
    return found


STUDIES = ("friction", "body-weight", "sensitivity", "report")


def run_study(name: str, params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
              report: str | Path | None = None, command: str | None = None) -> list[Path]:
    """Run one study by name (``friction``, ``body-weight``, ``sensitivity``, ``report``); returns the files it
    wrote. ``report`` writes REPORT.md (default ``studies/REPORT.md``, or beside ``out_dir``'s parent)."""
    if name == "friction":
        return friction_study(params, out_dir)
    if name == "body-weight":
        return body_weight_study(params, out_dir)
    if name == "sensitivity":
        return sensitivity_study(params, out_dir)
    if name == "report":
        target = Path(report) if report is not None else Path(out_dir).parent / "REPORT.md"
        return [write_report(out_dir, target, command or f"kneedae study report (figures in {out_dir})")]
    raise ValueError(f"unknown study {name!r}; choose one of {', '.join(STUDIES)}")


def run_all(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
            names: Iterable[str] = STUDIES, **kwargs: Any) -> list[Path]:
    """Run several studies in order; returns every file written."""
    return [p for n in names for p in run_study(n, params, out_dir, **kwargs)]
