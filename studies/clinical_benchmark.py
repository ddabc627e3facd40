"""What a drawer curve costs once the model is built: 50 load steps at a held flexion, each a Newton solve of
the static equations from the last (kneedae.clinical.static), and a whole ``kneedae test drawer`` at 0, 20 and
90 deg in-process.

Usage: ``python studies/clinical_benchmark.py [--repeat N]``.

Printed: the machine's load average (it is shared), the time to build the model and its static rootfinders
(once per model structure), then the median over the repeats of one 50-step curve (target: under 1 s) and
of the three-flexion test (both directions, with the passive path to each flexion).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    start = time.perf_counter()
    import kneedae as kd
    from kneedae.clinical.laxity import drawer_test
    from kneedae.clinical.static import StaticModel

    params = kd.preset("paper")
    static = StaticModel(kd.get_model(params), params)
    base = static.passive_path([20.0]).points[-1]
    print(f"model and static rootfinders built in {time.perf_counter() - start:.3f} s")

    forces = [float(f) for f in np.linspace(0.0, 200.0, 51)[1:]]
    curve_times, test_times = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        curve = static.drawer(20.0, forces, base)
        curve_times.append(time.perf_counter() - t0)
        assert curve.stop is None and len(curve.points) == 50
        t0 = time.perf_counter()
        drawer_test(params, [0.0, 20.0, 90.0], 200.0, 50)
        test_times.append(time.perf_counter() - t0)
    one = statistics.median(curve_times)
    print(f"one drawer curve of 50 load steps at 20 deg: {1000 * one:.1f} ms (median of {args.repeat}; target < 1 s)")
    print(f"drawer test at 0, 20, 90 deg, +-200 N, 50 steps each way: "
          f"{1000 * statistics.median(test_times):.1f} ms")
    return 0 if one < 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
