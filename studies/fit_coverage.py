"""Coverage of the fit on the data users have: does every fit end, and do its 95 % intervals hold the truth?

Usage::

    python studies/fit_coverage.py [--seeds N] [--cells NAME,NAME,...] [--profile] [--max-solves K]
                                   [--json FILE]

The truth: the paper preset with ``ligaments.LC.stiffness = 2e7`` and ``ligaments.AC.stiffness = 2.5e7``
(MC 1.5e7 and PC 3.5e7 as in the preset). The targets: ``n`` samples evenly spaced over (0, 0.2] s of the
signals of a cell, made with :func:`kneedae.simulate` and :func:`kneedae.fitting.sample`, plus Gaussian
noise of the cell's levels, one noise draw per seed 0, 1, ... Each cell is one of

- signals: ``flexion+contact`` (``flexion_deg`` and ``contact_force``, what a drop rig measures),
  ``flexion`` (``flexion_deg`` alone) or ``ligaments`` (the four ``force_<ligament>`` columns);
- noise: an angle level (deg) and a force level (N);
- samples: 25 to 200;
- noise ``known`` (``std_`` columns) or ``estimated`` (none: the fit estimates each column's level);
- free: 2 (LC and AC, the others held at the truth) or 4 (every stiffness, the fit's default).

Printed per cell: the fits that ended with a result (a status, ``converged`` or ``stopped``), those
converged, and, over the free parameters the fit classes ``identifiable`` (from the profiles with
``--profile``, else from the Wald intervals: see :mod:`kneedae.fitting.identifiability`), how many of the
Wald and of the profile intervals hold the truth, the rate, and the smallest over the parameters of the
two-sided p-value of an exact binomial test of 95 % (below 0.01: the rate is not 95 %; per parameter,
because the estimates of one seed are correlated); and how many parameters are classed otherwise.
``--max-solves 1`` turns off the re-weighting of estimated noise levels (one solve with the provisional
weights, the levels estimated after it), to measure what the re-weighting costs or gains.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np

import kneedae as kd
from kneedae.errors import FitError
from kneedae.fitting import IDENTIFIABLE, fit, sample

#: The module of :func:`kneedae.fitting.fit` (its name is shadowed by the function in the package).
fit_module = importlib.import_module("kneedae.fitting.fit")

TRUTH = {"ligaments.MC.stiffness": 1.5e7, "ligaments.LC.stiffness": 2e7, "ligaments.AC.stiffness": 2.5e7,
         "ligaments.PC.stiffness": 3.5e7}
#: The preset's values the truth differs from (the start of every fit).
CHANGED = {"ligaments.LC.stiffness": 2e7, "ligaments.AC.stiffness": 2.5e7}
SIGNALS = {"flexion+contact": ["flexion_deg", "contact_force"], "flexion": ["flexion_deg"],
           "ligaments": ["force_MC", "force_LC", "force_AC", "force_PC"]}
WINDOW = 0.2


@dataclass(frozen=True)
class Cell:
    """One kind of data set: its signals, noise levels (deg, N), samples, noise known, free stiffnesses."""

    signals: str
    angle_noise: float
    force_noise: float
    samples: int
    known: bool
    free: int

    @property
    def name(self) -> str:
        noise = "+".join(([f"{self.angle_noise:g}deg"] if "flexion" in self.signals else []) +
                         ([f"{self.force_noise:g}N"] if self.signals != "flexion" else []))
        return f"{self.signals}/{noise}/n{self.samples}/{'known' if self.known else 'estimated'}/free{self.free}"

    @property
    def keys(self) -> list[str]:
        return list(TRUTH) if self.free == 4 else ["ligaments.LC.stiffness", "ligaments.AC.stiffness"]

    def level(self, column: str) -> float:
        return self.angle_noise if column.endswith("_deg") else self.force_noise


#: The cells run by default: the issue's case first, then one change at a time from it.
CELLS = {
    "drop": Cell("flexion+contact", 0.05, 3.0, 50, False, 4),
    "drop-known": Cell("flexion+contact", 0.05, 3.0, 50, True, 4),
    "drop-2": Cell("flexion+contact", 0.05, 3.0, 50, False, 2),
    "drop-noisy": Cell("flexion+contact", 0.5, 10.0, 50, False, 4),
    "drop-200": Cell("flexion+contact", 0.05, 1.0, 200, True, 4),
    "flexion-2": Cell("flexion", 0.05, 0.0, 50, False, 2),
    "flexion-2-noisy": Cell("flexion", 0.5, 0.0, 25, True, 2),
    "ligaments": Cell("ligaments", 0.0, 1.0, 100, True, 4),
    "ligaments-noisy": Cell("ligaments", 0.0, 10.0, 25, False, 4),
}


@dataclass
class Tally:
    """What the fits of one cell gave."""

    fits: int = 0
    ended: int = 0
    converged: int = 0
    seconds: float = 0.0
    evaluations: int = 0
    wald: dict[str, dict[str, int]] = field(default_factory=dict)
    profile: dict[str, dict[str, int]] = field(default_factory=dict)
    classes: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)


def targets(cell: Cell, clean: np.ndarray, times: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """The cell's noisy targets of ``seed``."""
    rng = np.random.default_rng(seed)
    columns = SIGNALS[cell.signals]
    data = {"t": times}
    for j, c in enumerate(columns):
        data[c] = clean[:, j] + cell.level(c) * rng.standard_normal(len(times))
        if cell.known:
            data[f"std_{c}"] = np.full(len(times), cell.level(c))
    return data


def run_cell(cell: Cell, seeds: int, profile: bool) -> Tally:
    """Fit ``seeds`` noise draws of ``cell``; count what ended, covered and was classed how."""
    times = np.linspace(WINDOW / cell.samples, WINDOW, cell.samples)
    clean = sample(kd.simulate(overrides=CHANGED), times, SIGNALS[cell.signals])
    tally = Tally()
    for seed in range(seeds):
        started = time.perf_counter()
        tally.fits += 1
        try:
            result = fit(targets(cell, clean, times, seed), free=cell.keys, profile=profile, what_would_help=False)
        except FitError as err:
            tally.errors.append(f"seed {seed}: {err}")
            continue
        tally.seconds += time.perf_counter() - started
        tally.ended += 1
        tally.converged += int(result.status == "converged")
        tally.evaluations += int(result.settings.get("evaluations", 0))
        classes = result.identifiability
        assert result.bounds is not None
        for i, key in enumerate(result.keys):
            kind = classes[key]
            tally.classes[kind] = tally.classes.get(kind, 0) + 1
            if kind != IDENTIFIABLE:
                continue
            lo, hi = result.intervals[i]
            _count(tally.wald, key, lo <= TRUTH[key] <= hi)
            if profile:
                plo, phi = np.where(np.isnan(result.profile_intervals[i]), result.bounds[i],
                                    result.profile_intervals[i])
                _count(tally.profile, key, plo <= TRUTH[key] <= phi)
    return tally


def _count(counts: dict[str, dict[str, int]], key: str, hit: bool) -> None:
    entry = counts.setdefault(key, {"hit": 0, "n": 0})
    entry["hit"] += int(hit)
    entry["n"] += 1


def pooled(counts: dict[str, dict[str, int]]) -> dict[str, int]:
    """The hits and intervals over every parameter."""
    return {k: sum(c[k] for c in counts.values()) for k in ("hit", "n")}


def worst_p_value(counts: dict[str, dict[str, int]]) -> float:
    """The smallest, over the parameters, of the binomial p-value of 95 % (each parameter's seeds are
    independent draws; the parameters of one seed are not: their estimates are correlated)."""
    return min((binomial_p_value(c["hit"], c["n"], 0.95) for c in counts.values() if c["n"]), default=math.nan)


def binomial_p_value(k: int, n: int, p: float) -> float:
    """Two-sided exact binomial p-value of ``k`` successes in ``n`` (the outcomes no likelier than ``k``)."""
    if n == 0:
        return math.nan
    probs = [math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(n + 1)]
    return min(1.0, sum(q for q in probs if q <= probs[k] * (1 + 1e-9)))


def _rate(counts: dict[str, dict[str, int]]) -> str:
    total = pooled(counts)
    if not total["n"]:
        return f"{'-':>22}"
    return f"{total['hit']:>4}/{total['n']:<4} {total['hit'] / total['n']:6.1%} p={worst_p_value(counts):.2f}"


def report(tallies: dict[str, tuple[Cell, Tally]]) -> list[str]:
    """The printed table: a row per cell."""
    head = (f"{'cell':<52} {'ended':>9} {'converged':>9} {'s/fit':>6} {'Wald 95 % (identifiable)':>24} "
            f"{'profile 95 %':>22}  classes")
    lines = [head, "-" * len(head)]
    for cell, t in tallies.values():
        classes = ", ".join(f"{v} {k}" for k, v in sorted(t.classes.items()))
        per_fit = t.seconds / t.ended if t.ended else math.nan
        lines.append(f"{cell.name:<52} {t.ended:>4}/{t.fits:<4} {t.converged:>9} {per_fit:6.2f} {_rate(t.wald):>24} "
                     f"{_rate(t.profile):>22}  {classes}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="noise seeds per cell (default 100)")
    parser.add_argument("--cells", default=",".join(CELLS), help=f"cells to run (default all: {', '.join(CELLS)})")
    parser.add_argument("--profile", action="store_true", help="compute profiles (their intervals and classes)")
    parser.add_argument("--max-solves", type=int, default=fit_module.MAX_SOLVES,
                        help=f"solves while estimated noise levels settle (default {fit_module.MAX_SOLVES})")
    parser.add_argument("--json", help="also write the counts to this JSON file")
    args = parser.parse_args()
    fit_module.MAX_SOLVES = args.max_solves
    started = time.perf_counter()
    tallies = {}
    for name in args.cells.split(","):
        cell = CELLS[name]
        tallies[name] = (cell, run_cell(cell, args.seeds, args.profile))
        print(report({name: tallies[name]})[-1], flush=True)
    print(f"\n{args.seeds} seeds a cell, {'profiles' if args.profile else 'no profiles'}, max solves "
          f"{args.max_solves}; the truth inside the 95 % intervals of the parameters classed identifiable:")
    print("\n".join(report(tallies)))
    for _, t in tallies.values():
        for line in t.errors[:3]:
            print(f"  {line}")
    print(f"({time.perf_counter() - started:.0f} s)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({n: {"cell": c.name, **{k: v for k, v in vars(t).items()}} for n, (c, t) in tallies.items()},
                      fh, indent=1)


if __name__ == "__main__":
    main()
