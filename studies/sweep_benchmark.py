"""Throughput of ``kneedae sweep``: N default-length cases (paper preset, 0.2 s, 2000 steps of the default method).

Usage: ``python studies/sweep_benchmark.py [--cases N] [--chunk C] [--workers W] [--method M]
[--option KEY=VALUE ...] [--skip-dask] [--skip-serial] [--memory]``.

The rate is printed against the ideal: the cores times the single-case rate, that of the bare compiled march
of the default case in this process (the target is 80 % of it), and against the cores times the rate of a whole run
(``Solver.solve``, its error estimate included: what a sweep's case runs), the parallel efficiency alone.
A row without the figure (``plots=False``, ``kneedae sweep --no-plots``) and where the time goes (the workers'
start, a case in a worker's chunk against the bare march, the figure) follow. ``--memory`` also runs sweeps of 1e3,
1e4 and 1e5 cases as ``kneedae sweep`` processes and prints each one's peak memory (the largest process: the
driver or a worker) and rate.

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
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kneedae import sweep as sw
from kneedae.api import DEFAULT_METHOD
from kneedae.parameters import parse_assignment


def spec(cases: int, chunk: int, method: str, options: dict) -> sw.SweepSpec:
    return sw.parse_spec({
        "method": method, "solver": options, "chunk": chunk,
        "sample": {"n": cases, "seed": 1,
                   "ligaments.MC.stiffness": {"dist": "lognormal", "mean": 1.5e7, "sd": 3e6}},
    }, source="benchmark spec")


def timed(label: str, run, ideal: float | None = None, whole: float | None = None) -> tuple[float, sw.SweepResult]:
    start = time.perf_counter()
    result = run()
    wall = time.perf_counter() - start
    rate = result.n_cases / wall
    against = f", {rate / ideal:.0%} of the ideal {ideal:.0f} cases/s (target >= 80 %)" if ideal else ""
    if whole:
        against += f"; {rate / whole:.0%} of the cores times a whole run's rate ({whole:.0f} cases/s)"
    print(f"{label:<34} {result.n_cases:6d} cases  {wall:7.1f} s  {rate:6.1f} cases/s  "
          f"(complete {result.status.get('complete', 0)}){against}", flush=True)
    return wall, result


def whole_case_rate(method: str, options: dict, repeat: int = 31) -> float:
    """Cases per second of one core running the default case as a sweep's case runs it (``Solver.solve``: the
    march, its error estimate and its Solution; the median)."""
    import numpy as np

    import kneedae as kd

    params = kd.preset()
    model, solver = kd.get_model(params), kd.make_solver(method, **options)
    solver.solve(model, params)
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        solver.solve(model, params, on_failure="return")
        walls.append(time.perf_counter() - start)
    return 1.0 / float(np.median(walls))


def single_case_rate(method: str, options: dict, repeat: int = 31) -> float:
    """Cases per second of one core running the bare compiled march of the default case (its median)."""
    import numpy as np

    import kneedae as kd
    from kneedae.solvers.marcher import Rows

    params = kd.preset()
    model, solver = kd.get_model(params), kd.make_solver(method, **options)
    solver.solve(model, params)
    run, marcher, scheme = solver.prepare(model, params), solver.marcher(model), solver.scheme(model)
    n = len(run.grid) - 1
    rows = Rows.empty(n, scheme.state_size, model.outputs.size1_out(0), len(model.events))
    rows.states[0] = scheme.start(run.init.q, run.init.s, run.init.N, run.init.v, run.init.a)
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        marcher(rows, run.grid[1:], np.diff(run.grid), 0, n, run.init.p, run.init.l)
        walls.append(time.perf_counter() - start)
    return 1.0 / float(np.median(walls))


def breakdown(full: sw.SweepSpec, workers: int, rate: float, local: sw.SweepResult, out: Path) -> None:
    """Where the local sweep's wall time goes, each part measured on its own in this process: starting the
    workers; a case in a worker's chunk, and its parts against the bare march; the sensitivity figure; and the
    wall time they add up to."""

    import kneedae as kd
    from kneedae.parameters import Parameters, apply_overrides
    from kneedae.sweep.cases import case_row, make_job, run_chunk
    from kneedae.sweep.executors import LocalProcesses

    one = spec(workers, 1, full.method, dict(full.solver))
    start = time.perf_counter()
    pool = LocalProcesses(workers)
    try:
        for future in [pool.submit(make_job(one, k)) for k in range(workers)]:
            future.result()
        started = time.perf_counter() - start
    finally:
        pool.close()
    jobs = [make_job(full, k) for k in range(min(full.n_chunks, 5))]
    run_chunk(jobs[0])  # the model built and the code loaded, as in a worker after its first chunk
    start = time.perf_counter()
    cases = sum(len(run_chunk(job).rows) for job in jobs[1:])
    per_case = (time.perf_counter() - start) / max(cases, 1)

    # The parts of a case, on the same cases (fresh parameter sets: nothing memoized from the chunks above).
    base, overrides = Parameters(jobs[0].base), [o for job in jobs[1:] for _, o in job.cases]
    count = len(overrides)
    solver = kd.make_solver(full.method, **dict(full.solver))

    def timed_part(work):
        begin = time.perf_counter()
        result = work()
        return result, (time.perf_counter() - begin) / count

    params, t_params = timed_part(lambda: [apply_overrides(base, o) for o in overrides])
    model = kd.get_model(params[0])
    _, t_init = timed_part(lambda: [model.initial_state(p) for p in params])
    sols, t_solve = timed_part(lambda: solver.solve_many(model, params))
    _, t_row = timed_part(lambda: [case_row(o, base.ligament_names, s) for o, s in zip(overrides, sols)])
    out.mkdir()
    start = time.perf_counter()
    if local.sensitivity is not None:
        local.sensitivity.save(out, base=full.base)
    figure = time.perf_counter() - start
    share = full.n_cases / workers
    ms = 1e3
    print(f"where the time goes: {workers} workers started (each imports kneedae and loads the compiled code, "
          f"side by side) {started:.2f} s; a case in a chunk {per_case * ms:.2f} ms against the bare march's "
          f"{ms / rate:.2f} ms; the sensitivity figure drawn again here {figure:.2f} s (a sweep process imports "
          f"matplotlib for it too: the rows with and without figures differ by both); so {started:.2f} + "
          f"{share:.0f} x {per_case * ms:.2f} ms + {figure:.2f} = {started + share * per_case + figure:.1f} s "
          f"against the {local.wall_time:.1f} s measured")
    print(f"  a case's parts, ms: its parameter set {t_params * ms:.2f}, initial state {t_init * ms:.2f}, "
          f"solved {t_solve * ms:.2f} (the bare march alone {ms / rate:.2f}), its row {t_row * ms:.2f}")


def memory(method: str, workers: int, chunk: int) -> None:
    """Peak memory and rate of sweeps of 1e3, 1e4 and 1e5 cases, each a new ``kneedae sweep`` process."""
    for cases in (1000, 10_000, 100_000):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "spec.toml"
            path.write_text(f'method = "{method}"\nchunk = {chunk}\n[sample]\nn = {cases}\nseed = 1\n'
                            '"ligaments.MC.stiffness" = { dist = "lognormal", mean = 1.5e7, sd = 3e6 }\n')
            start = time.perf_counter()
            proc = subprocess.Popen([sys.executable, "-m", "kneedae", "sweep", str(path), "--workers", str(workers),
                                     "--quiet", "--out", str(Path(tmp) / "out")], stdout=subprocess.DEVNULL)
            _, status, usage = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - start
            children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # the largest process so far
            print(f"{cases:>7d} cases: {wall:7.1f} s, {cases / wall:6.1f} cases/s, peak memory of the driver "
                  f"{usage.ru_maxrss / 1024:.0f} MB, of the largest process so far {children / 1024:.0f} MB "
                  f"(exit {os.waitstatus_to_exitcode(status)})", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--workers", type=int, default=sw.default_workers())
    parser.add_argument("--method", default=DEFAULT_METHOD)
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a solver option for make_solver, e.g. dt=5e-5 (repeatable)")
    parser.add_argument("--skip-dask", action="store_true")
    parser.add_argument("--skip-serial", action="store_true")
    parser.add_argument("--memory", action="store_true", help="also 1e3, 1e4, 1e5 cases: peak memory and rate")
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
        rate = single_case_rate(args.method, options)
        ideal = args.workers * rate
        whole = args.workers * whole_case_rate(args.method, options)
        print(f"{'single-case rate (bare march)':<34} {rate:21.1f} cases/s, one core")
        print(f"{'single-case rate (whole run)':<34} {whole / args.workers:21.1f} cases/s, one core (its error "
              "estimate included)")
        _, local = timed(f"local, {args.workers} processes", lambda: sw.run_sweep(full, out / "local",
                                                                                   workers=args.workers,
                                                                                   progress=False), ideal, whole)
        timed(f"local, {args.workers} processes, --no-plots", lambda: sw.run_sweep(
            full, out / "local-no-plots", workers=args.workers, progress=False, plots=False), ideal, whole)
        same = (out / "local" / "cases.csv").read_bytes() == (out / "local-no-plots" / "cases.csv").read_bytes()
        if not same:
            print("with and without figures: cases.csv differ")
            return 1
        breakdown(full, args.workers, rate, local, out / "figure")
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
    if args.memory:
        memory(args.method, args.workers, args.chunk)
    return 0


if __name__ == "__main__":
    sys.exit(main())
