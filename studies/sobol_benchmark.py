"""A Sobol sweep of 8 keys at n = 1024 base points (10 240 cases): its wall time on the local workers.

Usage: ``python studies/sobol_benchmark.py [--workers N] [--n N] [--out DIR] [--no-error-estimate]``.

The spec: the paper's case over its 0.2 s, eight keys
sampled (four stiffnesses, the friction coefficient, the load's peak, the body mass, the initial
strain), Saltelli's design without second-order indices, ``n (8 + 2)`` cases, no trajectories; with
``--no-error-estimate`` its ``[solver]`` table skips each case's own error estimate. Printed:
the machine's load average before and after (the machine is shared; a load above its cores slows every
process), the sweep's wall time, the cases per second, the time of the analysis (SALib's estimators and
bootstrap for every metric), and whether the target of 60 s on 2 cores holds.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from kneedae import sweep as sw
from kneedae.sweep.sobol import analyse, sobol_outputs_of

SPEC = """base = "paper"
chunk = 256
{solver}[sample]
design = "sobol"
n = {n}
seed = 1
"ligaments.MC.stiffness" = {{ dist = "uniform", lower = 1.2e7, upper = 1.8e7 }}
"ligaments.LC.stiffness" = {{ dist = "uniform", lower = 1.2e7, upper = 1.8e7 }}
"ligaments.AC.stiffness" = {{ dist = "uniform", lower = 2.4e7, upper = 3.6e7 }}
"ligaments.PC.stiffness" = {{ dist = "uniform", lower = 2.8e7, upper = 4.2e7 }}
"friction.mu" = {{ dist = "uniform", lower = 0.0, upper = 0.02 }}
"load.peak" = {{ dist = "uniform", lower = 50.0, upper = 70.0 }}
"body.mass" = {{ dist = "uniform", lower = 60.0, upper = 80.0 }}
ligaments.initial_strain = {{ dist = "uniform", lower = 0.01, upper = 0.03 }}
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=None, help="keep the sweep's folder here")
    parser.add_argument("--no-error-estimate", action="store_true",
                        help="[solver] error_estimate = false: each case without its own error estimate")
    args = parser.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="sobol_benchmark_"))
    try:
        spec = folder / "spec.toml"
        solver = "[solver]\nerror_estimate = false\n" if args.no_error_estimate else ""
        spec.write_text(SPEC.format(n=args.n, solver=solver))
        out = args.out or folder / "out"
        load = os.getloadavg()
        start = time.perf_counter()
        result = sw.run_sweep(spec, out, workers=args.workers, progress=False)
        wall = time.perf_counter() - start
        after = os.getloadavg()
        # the analysis (part of the wall time above) timed again on its own
        spec_obj = sw.load_spec(spec)
        metrics = sobol_outputs_of(spec_obj)
        rows = sw.read_cases(out / "cases.csv")
        values = np.array([[float(r[m]) if r["status"] == "complete" else np.nan for m in metrics] for r in rows])
        t0 = time.perf_counter()
        analyse(spec_obj, out, values, metrics)
        analysis = time.perf_counter() - t0
        print(f"load average before {load[0]:.2f}, after {after[0]:.2f} (1 min; {os.cpu_count()} cores)")
        print(f"{result.n_cases} cases ({args.n} base points x 10), {args.workers} workers: wall time {wall:.1f} s, "
              f"{result.n_cases / wall:.0f} cases/s; complete {result.status.get('complete', 0)}; each case's error "
              f"estimate {'skipped' if args.no_error_estimate else 'made'}")
        print(f"analysis (SALib, {len(metrics)} metrics, bootstrap): {analysis:.1f} s")
        assert result.sobol is not None
        print(result.sobol.table().splitlines()[0])
        print(f"target (within 60 s on 2 cores): {'met' if wall <= 60 else 'missed'}")
        return 0
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
