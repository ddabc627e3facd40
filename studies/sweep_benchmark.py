"""Throughput of ``kneedae sweep``: N default-length cases (paper preset, 0.2 s, 2000 Newmark steps).

Usage: ``python studies/sweep_benchmark.py [--cases N] [--chunk C] [--workers W] [--method M]
[--option KEY=VALUE ...] [--skip-dask] [--skip-serial]``.

The cases are a Monte Carlo over the MC ligament's stiffness (lognormal, mean 1.5e7, sd 3e6), so every
case is a full default-length run. Three executors run the same spec, each into a fresh folder:

- ``in-process``: ``workers = 1``, the per-case cost without any parallel overhead (on ``--cases / 10``);
- ``local``: ``--workers`` spawned processes (default: the cores), what ``kneedae sweep`` does by default;
- ``dask``: a ``distributed.LocalCluster`` of ``--workers`` single-threaded worker processes on loopback TCP.

Wall times include starting the workers (importing CasADi, building the model). The solver is whatever
:func:`kneedae.make_solver` gives for ``--method`` and ``--option``, so a faster default solver shows up here
without a change. The tables of the local and Dask runs are checked to be byte-identical.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from kneedae import sweep as sw
from kneedae.parameters import parse_assignment


def spec(cases: int, chunk: int, method: str, options: dict) -> sw.SweepSpec:
    return sw.parse_spec({
        "method": method, "solver": options, "chunk": chunk,
        "sample": {"n": cases, "seed": 1,
                   "ligaments.MC.stiffness": {"dist": "lognormal", "mean": 1.5e7, "sd": 3e6}},
    }, source="benchmark spec")


def timed(label: str, run) -> tuple[float, sw.SweepResult]:
    start = time.perf_counter()
    result = run()
    wall = time.perf_counter() - start
    print(f"{label:<34} {result.n_cases:6d} cases  {wall:7.1f} s  {result.n_cases / wall:6.1f} cases/s  "
          f"(complete {result.status.get('complete', 0)})", flush=True)
    return wall, result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--workers", type=int, default=sw.default_workers())
    parser.add_argument("--method", default="newmark")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a solver option for make_solver, e.g. dt=5e-5 (repeatable)")
    parser.add_argument("--skip-dask", action="store_true")
    parser.add_argument("--skip-serial", action="store_true")
    args = parser.parse_args()
    options = dict(parse_assignment(o) for o in args.option)
    full = spec(args.cases, args.chunk, args.method, options)
    print(f"{args.cases} cases, chunks of {args.chunk}, {args.workers} workers, method {args.method} {options}; "
          f"cores available: {sw.default_workers()}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        if not args.skip_serial:
            small = spec(max(args.cases // 10, 1), args.chunk, args.method, options)
            wall, result = timed("in-process (workers = 1)", lambda: sw.run_sweep(small, out / "serial", workers=1,
                                                                                   progress=False))
            print(f"{'':<34} {1e3 * wall / result.n_cases:.1f} ms per case, one core")
        timed(f"local, {args.workers} processes", lambda: sw.run_sweep(full, out / "local", workers=args.workers,
                                                                        progress=False))
        if not args.skip_dask:
            try:
                import distributed
            except ImportError:
                print(f"dask: skipped, not installed ({sw.INSTALL_DASK})")
                return 0
            start = time.perf_counter()
            with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                          host="127.0.0.1", protocol="tcp", dashboard_address=None) as cluster:
                print(f"{'dask LocalCluster start':<34} {time.perf_counter() - start:21.1f} s")
                timed(f"dask LocalCluster, {args.workers} workers",
                      lambda: sw.run_sweep(full, out / "dask", scheduler=cluster.scheduler_address, progress=False))
            same = (out / "local" / "cases.csv").read_bytes() == (out / "dask" / "cases.csv").read_bytes()
            print(f"local and dask cases.csv byte-identical: {same}")
            if not same:
                return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
