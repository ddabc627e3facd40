"""How much tighter a designed load pins a parameter down, measured by fits to simulated data.

Usage: ``python studies/design_identification.py [--load DESIGN/load.csv] [--key KEY] [--std S] [--seeds N]``.

Data are simulated under the paper's pulse and under the designed load (``--load``, a ``load.csv`` written by
``kneedae design``; default: design one here, as ``kneedae design --identify KEY`` does), the four ligament
forces every 1 ms with Gaussian noise of ``--std`` N (the same draws under both loads), and ``KEY`` alone is
fitted with the noise level given. Printed per seed: the fitted value and the 95 % interval under each load,
and the ratio of the intervals' widths; then the widths' medians and the ratio the design predicted (from
design.json's expected standard errors, when the design is made here).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile

import numpy as np

import kneedae as kd
from kneedae.design import DesignSpec, design

COLUMNS = ["force_MC", "force_LC", "force_AC", "force_PC"]


def widths(params: kd.Parameters, key: str, std: float, seed: int) -> tuple[float, float, float]:
    """The fitted value and the 95 % interval of ``key`` from noisy samples of a run of ``params``."""
    sol = kd.simulate(params)
    rows = np.arange(10, len(sol.t), 10)
    rng = np.random.default_rng(seed)
    data = {"t": sol.t[rows], **{c: sol[c][rows] + rng.normal(0.0, std, len(rows)) for c in COLUMNS}}
    result = kd.fit(data, params, free=[key], noise_std=dict.fromkeys(COLUMNS, std))
    lo, hi = result.intervals[0]
    return float(result.values[0]), float(lo), float(hi)


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--load", help="a designed load.csv (default: design one)")
    parser.add_argument("--key", default="ligaments.PC.stiffness")
    parser.add_argument("--std", type=float, default=1.0, help="noise standard deviation, N (default 1)")
    parser.add_argument("--seeds", type=int, default=3, help="noise draws (default 3)")
    args = parser.parse_args()
    paper = kd.preset("paper")
    predicted = None
    with tempfile.TemporaryDirectory() as out:
        path = args.load
        if path is None:
            spec = DesignSpec(knots=12, duration=0.1, peak=60.0, identify=[args.key], columns=COLUMNS,
                              std=dict.fromkeys(COLUMNS, args.std))
            doc = design(paper, spec, out, plots=False, report=lambda line: None)
            se = doc["standard_errors"]
            predicted = se["preset"][args.key] / se["design"][args.key]
            path = f"{out}/load.csv"
        designed = paper.updated({"load.shape": "table", "load.table": path})
        column = f"force_{args.key.split('.')[1]}" if args.key.startswith("ligaments.") else None
        if column is not None:
            for name, params in (("the paper's pulse", paper), ("the design", designed)):
                force = kd.simulate(params)[column]
                print(f"{column} under {name}: above 1 N for {np.mean(force > 1.0):.0%} of the record, peak "
                      f"{np.max(force):.4g} N")
        ratios, paper_widths, design_widths = [], [], []
        print(f"{'seed':>4} {'value (paper pulse)':>20} {'95 % interval':>27} {'value (design)':>16} "
              f"{'95 % interval':>27} {'ratio':>7}")
        for seed in range(args.seeds):
            a, b = widths(paper, args.key, args.std, seed), widths(designed, args.key, args.std, seed)
            wa, wb = a[2] - a[1], b[2] - b[1]
            paper_widths.append(wa)
            design_widths.append(wb)
            ratios.append(wa / wb)
            print(f"{seed:4d} {a[0]:20.6g} [{a[1]:11.6g}, {a[2]:11.6g}] {b[0]:16.6g} [{b[1]:11.6g}, {b[2]:11.6g}] "
                  f"{wa / wb:7.3g}")
    print(f"median 95 % interval width: {statistics.median(paper_widths):.4g} under the paper's pulse, "
          f"{statistics.median(design_widths):.4g} under the design: {statistics.median(ratios):.3g}x tighter"
          + (f" (predicted {predicted:.3g}x)" if predicted is not None else ""))


if __name__ == "__main__":
    main()
