"""Time the default run in-process, after the model and solver Functions are built.

Usage: ``python studies/benchmark.py [--repeat N]``. Prints one table: median and best wall time
of each solver on the paper's default case (0.2 s), with its step count.
"""

from __future__ import annotations

import argparse
import statistics
import time

import kneedae as kd


def time_run(params: kd.Parameters, method: str, repeat: int, **options) -> tuple[float, float, int]:
    model = kd.get_model(params)
    solver = kd.make_solver(method, **options)
    solver.solve(model, params)  # builds and caches the Functions
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        sol = solver.solve(model, params)
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times), sol.steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    params = kd.preset()
    start = time.perf_counter()
    kd.get_model(params)
    print(f"model build: {time.perf_counter() - start:.3f} s")
    rows = [("newmark", {}), ("newmark-linearised", {})]
    try:
        import kneedae.solvers.idas  # noqa: F401

        rows += [("idas", {"rtol": 1e-6, "atol": 1e-8}), ("idas", {"rtol": 1e-8})]
    except ImportError:
        pass
    print(f"{'method':<20} {'options':<28} {'median ms':>10} {'best ms':>9} {'steps':>7}")
    for method, options in rows:
        median, best, steps = time_run(params, method, args.repeat, **options)
        text = ", ".join(f"{k}={v:g}" for k, v in options.items()) or "h = 1e-4 s"
        print(f"{method:<20} {text:<28} {median * 1e3:>10.1f} {best * 1e3:>9.1f} {steps:>7}")


if __name__ == "__main__":
    main()
