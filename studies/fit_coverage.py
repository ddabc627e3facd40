"""Coverage of the fit's 95 % intervals: how often they contain the truth over many noise seeds.

Usage: ``python studies/fit_coverage.py [--seeds N] [--noise SIGMA]``.

The case: the MC and PC stiffnesses (truth 1.95e7 and 2.275e7 N/m^2, the README's example) fitted to
100 samples of the MC and PC forces (every 2 ms over 0.2 s) with Gaussian noise of ``--noise`` N
(default 1, given to the fit as std_ columns, so the profile threshold is half the chi-square quantile,
1.92), one fit with ``profile=True`` per seed 0, 1, ... Printed, per parameter and pooled: how many of
the Wald and of the profile intervals contain the truth, the rate, and the two-sided p-value of an
exact binomial test of 95 % (a p-value below 0.01 says the rate is not 95 %). At 1 N the intervals are
a fraction of a per cent wide, where the model is near linear in log stiffness, so both kinds should cover.
A profile interval open on a side (the profile stays below the threshold to the bound of the search, a
factor 3 from the start) reaches that bound. At 25 N PC's profile is open below on many seeds, where
the Wald interval, symmetric in log, is not what the data say.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import kneedae as kd
from kneedae.fitting import fit, sample

TRUTH = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}
COLUMNS = ["force_MC", "force_PC"]
TIMES = np.arange(1, 101) * 2e-3


def binomial_p_value(k: int, n: int, p: float) -> float:
    """Two-sided exact binomial p-value of ``k`` successes in ``n`` (the outcomes no likelier than ``k``)."""
    probs = [math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(n + 1)]
    return min(1.0, sum(q for q in probs if q <= probs[k] * (1 + 1e-9)))


def coverage(seeds: int, noise: float = 1.0) -> dict[str, dict[str, int]]:
    """Per parameter, how many of ``seeds`` Wald and profile intervals contain the truth (and ``n``)."""
    clean = sample(kd.simulate(overrides=TRUTH), TIMES, COLUMNS)
    hits = {key: {"wald": 0, "profile": 0, "n": 0} for key in TRUTH}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        data = {"t": TIMES}
        for j, c in enumerate(COLUMNS):
            data[c] = clean[:, j] + noise * rng.standard_normal(len(TIMES))
            data[f"std_{c}"] = np.full(len(TIMES), noise)
        result = fit(data, free=list(TRUTH), profile=True)
        assert result.bounds is not None
        for i, key in enumerate(result.keys):
            lo, hi = result.intervals[i]
            # A side the profile did not cross (it stayed below the threshold to the bound of the search)
            # is open: the interval reaches the bound.
            plo, phi = np.where(np.isnan(result.profile_intervals[i]), result.bounds[i], result.profile_intervals[i])
            hits[key]["wald"] += int(lo <= TRUTH[key] <= hi)
            hits[key]["profile"] += int(plo <= TRUTH[key] <= phi)
            hits[key]["n"] += 1
    return hits


def report(hits: dict[str, dict[str, int]]) -> list[str]:
    """The printed lines: per parameter and pooled, counts, rates and p-values."""
    rows = dict(hits)
    rows["pooled"] = {k: sum(h[k] for h in hits.values()) for k in ("wald", "profile", "n")}
    lines = [f"{'parameter':<24} {'intervals':>9} {'Wald':>14} {'p':>6} {'profile':>14} {'p':>6}"]
    for key, h in rows.items():
        cells = []
        for kind in ("wald", "profile"):
            cells.append(f"{h[kind]:>4} ({h[kind] / h['n']:6.1%}) {binomial_p_value(h[kind], h['n'], 0.95):6.3f}")
        lines.append(f"{key:<24} {h['n']:>9} {cells[0]:>21} {cells[1]:>21}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="noise seeds (default 100)")
    parser.add_argument("--noise", type=float, default=1.0, help="noise standard deviation in N (default 1)")
    args = parser.parse_args()
    started = time.perf_counter()
    hits = coverage(args.seeds, args.noise)
    print(f"{args.seeds} seeds, noise {args.noise:g} N (known), 95 % intervals, the truth inside:")
    print("\n".join(report(hits)))
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
