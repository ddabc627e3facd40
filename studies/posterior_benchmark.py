"""Posterior sampling of the README's fit: four stiffnesses from ``studies/fit_targets.csv``.

Usage: ``python studies/posterior_benchmark.py [--workers N] [--steps N] [--walkers N]``.

Runs ``kneedae fit studies/fit_targets.csv --sample`` (the four ligament stiffnesses, noise levels
estimated and integrated out) and prints the wall time of the fit and of the sampling, the steps the
chain needed to mix, each parameter's split R-hat and ESS, the machine's load average before and after
(the machine is shared: a load above its cores slows everything), and whether the target holds: R-hat
< 1.01 and ESS >= 400 for every parameter within 5 minutes on 2 cores. It also prints, per parameter, the
width of the 95 % credible interval against that of the Wald interval (the posterior is near Gaussian in
log stiffness here).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from kneedae.fitting import fit

TARGETS = Path(__file__).parent / "fit_targets.csv"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--walkers", type=int, default=None)
    args = parser.parse_args(argv)
    load = os.getloadavg()
    start = time.perf_counter()
    result = fit(TARGETS, sample=True, workers=args.workers, progress=True,
                 sampling={"steps": args.steps, "walkers": args.walkers})
    wall = time.perf_counter() - start
    post = result.posterior
    assert post is not None
    print(f"load average before {load[0]:.2f}, after {os.getloadavg()[0]:.2f} (on {os.cpu_count()} cores)")
    print(f"fit {result.wall_time:.1f} s, sampling {post.settings['wall_time_s']:.1f} s, total {wall:.1f} s; "
          f"{post.settings['walkers']} walkers x {post.settings['steps']} steps, acceptance "
          f"{post.settings['acceptance']:.2f}")
    for i, key in enumerate(result.keys):
        s = post.stats[key]
        wald = result.intervals[i, 1] - result.intervals[i, 0]
        width = s["ci95"][1] - s["ci95"][0]
        print(f"{key:<26} median {s['median']:.6g}  R-hat {s['r_hat']:.4f}  ESS {s['ess']:.0f}  "
              f"credible/Wald width {width / wald:.3f}")
    met = post.mixed and wall <= 300
    print(f"target (R-hat < 1.01, ESS >= 400, within 300 s): {'met' if met else 'missed'}"
          + ("" if post.mixed else f" ({'; '.join(post.problems)})"))
    rate = np.mean([s["ess"] for s in post.stats.values()]) / post.settings["wall_time_s"]
    print(f"mean ESS per second of sampling: {rate:.2f}")
    return 0 if met else 1


if __name__ == "__main__":
    raise SystemExit(main())
