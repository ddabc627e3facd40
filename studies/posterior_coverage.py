"""Coverage of the posterior's 95 % credible intervals over many noise seeds, and their agreement with the
profile intervals.

Usage: ``python studies/posterior_coverage.py [--seeds N] [--noise SIGMA] [--workers N]``.

The case of ``studies/fit_coverage.py``: the MC and PC stiffnesses (truth 1.95e7 and 2.275e7 N/m^2) fitted to
100 samples of the MC and PC forces (every 2 ms over 0.2 s) with Gaussian noise of ``--noise`` N (default
1, given as std_ columns), then ``sample=True`` with the uniform prior in the fit's bounds, one fit per seed
0, 1, ... (default 100 seeds). Printed, per parameter and pooled: how many credible intervals hold the
truth, the rate with its exact (Clopper-Pearson) 95 % interval and the two-sided exact binomial p-value of
95 % (the target: 95 +/- 4 %); how many chains mixed; and, over the seeds with ``--profile-every``
(default every 10th seed), the largest relative difference between the widths of the credible and the
profile intervals (the target: within 10 % where the posterior is Gaussian, which it is at this noise).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import kneedae as kd
from kneedae.fitting import fit, sample

TRUTH = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}
COLUMNS = ["force_MC", "force_PC"]
TIMES = np.arange(1, 101) * 2e-3


def binomial_p_value(k: int, n: int, p: float) -> float:
    """Two-sided exact binomial p-value of ``k`` successes in ``n``."""
    from math import comb

    probs = [comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(n + 1)]
    return min(1.0, sum(q for q in probs if q <= probs[k] * (1 + 1e-9)))


def clopper_pearson(k: int, n: int) -> tuple[float, float]:
    """The exact (Clopper-Pearson) 95 % interval of a binomial rate from ``k`` successes in ``n``."""
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(0.95, method="exact")
    return float(ci.low), float(ci.high)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--noise", type=float, default=1.0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--profile-every", type=int, default=10)
    args = parser.parse_args(argv)
    clean = sample(kd.simulate(overrides=TRUTH), TIMES, COLUMNS)
    hits = dict.fromkeys(TRUTH, 0)
    mixed, widths = 0, []
    start = time.perf_counter()
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        data: dict[str, np.ndarray] = {"t": TIMES}
        for j, c in enumerate(COLUMNS):
            data[c] = clean[:, j] + args.noise * rng.standard_normal(len(TIMES))
            data[f"std_{c}"] = np.full(len(TIMES), args.noise)
        with_profile = seed % args.profile_every == 0
        result = fit(data, free=list(TRUTH), profile=with_profile, sample=True, seed=seed, workers=args.workers)
        post = result.posterior
        assert post is not None
        mixed += post.mixed
        for i, key in enumerate(result.keys):
            lo, hi = post.stats[key]["ci95"]
            hits[key] += int(lo <= TRUTH[key] <= hi)
            if with_profile:
                plo, phi = result.profile_intervals[i]
                widths.append(abs((hi - lo) / (phi - plo) - 1))
    n = args.seeds
    for key, k in hits.items():
        lo, hi = clopper_pearson(k, n)
        print(f"{key:<26} {k}/{n} = {k / n:.1%} hold the truth (exact binomial 95 % interval {lo:.1%} to {hi:.1%}), "
              f"binomial p = {binomial_p_value(k, n, 0.95):.3f}")
    total = sum(hits.values())
    lo, hi = clopper_pearson(total, len(hits) * n)
    print(f"pooled {total}/{len(hits) * n} = {total / (len(hits) * n):.1%} (exact binomial 95 % interval {lo:.1%} "
          f"to {hi:.1%}; the parameters' intervals of one seed are not independent); chains mixed {mixed}/{n}; "
          f"{time.perf_counter() - start:.0f} s")
    if widths:
        print(f"credible against profile interval widths: largest relative difference {max(widths):.3f} "
              f"over {len(widths)} intervals")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
