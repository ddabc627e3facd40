"""A fit on error-controlled steps against one on fixed steps: steps, accuracy, time.

Usage: ``python studies/fit_step_control_benchmark.py [--repeat N] [--rtols R,R,...]``.

The case of ``studies/fit_benchmark.py``: the four ligament stiffnesses from 200 noiseless samples of the four
ligament forces over 0.2 s, the start 20-40 % off. The targets are made by IDAS at rtol 1e-11, atol 1e-13
(a reference far below the fits' errors, another formulation). Rows: the fixed step of ``simulation.dt`` (1e-4 s) and
``kd.fit(rtol=R)`` for each R. Printed per row: the steps of the fit's grid (the frozen grid at the fitted
point for rtol), whether it was frozen again, the largest relative error of the fitted stiffnesses, and the
fit's wall time (median and min over ``--repeat`` fits after one to build and compile), with the load
average beside it (the machine is shared; timings are noisy).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

import kneedae as kd
from kneedae.fitting import fit, sample

FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]
TRUTH = {"ligaments.MC.stiffness": 1.5e7 * 1.3, "ligaments.LC.stiffness": 1.5e7 * 0.75,
         "ligaments.AC.stiffness": 3.0e7 * 1.25, "ligaments.PC.stiffness": 3.5e7 * 0.65}


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--rtols", default="1e-4,1e-6,1e-8")
    args = parser.parse_args()
    times = np.arange(1, 201) * 1e-3
    reference = kd.simulate(overrides=TRUTH, method="idas", rtol=1e-11, atol=1e-13)
    data = {"t": times, **dict(zip(FORCES, sample(reference, times, FORCES).T))}
    print(f"{'steps':<14}{'grid':>7}{'refrozen':>10}{'max rel error':>15}{'median s':>10}{'min s':>8}{'load':>7}")
    for rtol in [None, *(float(r) for r in args.rtols.split(","))]:
        options = {} if rtol is None else {"rtol": rtol}
        fit(data, what_would_help=False, **options)  # build and compile first
        walls, result = [], None
        for _ in range(args.repeat):
            start = time.perf_counter()
            result = fit(data, what_would_help=False, **options)
            walls.append(time.perf_counter() - start)
        assert result is not None
        error = max(abs(v / TRUTH[k] - 1) for k, v in zip(result.keys, result.values))
        control = result.settings.get("step_control")
        label = "dt 1e-4" if rtol is None else f"rtol {rtol:g}"
        refrozen = "-" if control is None else str(control["refrozen"])
        print(f"{label:<14}{result.settings['steps']:>7}{refrozen:>10}{error:>15.2e}{statistics.median(walls):>10.2f}"
              f"{min(walls):>8.2f}{os.getloadavg()[0]:>7.2f}")


if __name__ == "__main__":
    main()
