"""What a fixed-step run's error estimate costs: the march alone against the march with its estimate.

A fixed-step run is marched again at twice and four times its step (kneedae.solvers.accuracy); this prints,
for a few cases, the median wall time of the march alone (``SteppingSolver.fixed_march``), of the march
with its estimate (``SteppingSolver.march``), of each of the two further marches (the direct compiled marches
the estimate makes, ``kneedae.solvers.estimate.coarse_outputs``), and the ratios, each line with the load average (the
machine is shared: the ratios, interleaved repeats, are what to read).

Usage::

    python studies/error_estimate_benchmark.py [--repeats N]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import statistics
import time

import numpy as np

import kneedae as kd
from kneedae.solvers.estimate import coarse_outputs

CASES = (
    ("paper case, generalized-alpha", "generalized-alpha", {}),
    ("paper case, newmark", "newmark", {}),
    ("stick-slip (mu 0.043), generalized-alpha", "generalized-alpha", {"friction.mu": 0.043}),
    ("2 s horizon, generalized-alpha", "generalized-alpha", {"simulation.t_end": 2.0}),
)


def halved(nodes: np.ndarray) -> np.ndarray:
    """Every other node, the last kept (the estimate's grid at twice the step)."""
    return nodes[::2].copy() if (len(nodes) - 1) % 2 == 0 else np.append(nodes[::2], nodes[-1])


def coarse(solver, run):  # type: ignore[no-untyped-def]
    """One of the estimate's marches: the direct compiled march on ``run``'s grid."""
    return coarse_outputs(solver, run, run.grid)


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=9, help="interleaved repeats per case (default 9)")
    args = parser.parse_args()
    paper = kd.preset("paper")
    model = kd.get_model(paper)
    for label, method, overrides in CASES:
        params = paper.updated(overrides)
        solver = kd.make_solver(method)
        run = solver.prepare(model, params)
        twice = dataclasses.replace(run, grid=halved(run.grid))
        four = dataclasses.replace(run, grid=halved(twice.grid))
        solver.march(run)  # compiled and loaded before timing
        pieces = {"march": (solver.fixed_march, run), "with estimate": (solver.march, run),
                  "2h": (functools.partial(coarse, solver), twice),
                  "4h": (functools.partial(coarse, solver), four)}
        times: dict[str, list[float]] = {name: [] for name in pieces}
        for _ in range(args.repeats):
            for name, (f, on) in pieces.items():
                start = time.perf_counter()
                f(on)
                times[name].append(time.perf_counter() - start)
        t = {name: statistics.median(v) for name, v in times.items()}
        print(f"{label}: {len(run.grid) - 1} steps; march {1e3 * t['march']:.1f} ms, with its estimate "
              f"{1e3 * t['with estimate']:.1f} ms ({t['with estimate'] / t['march']:.2f}x); the marches at 2h "
              f"{t['2h'] / t['march']:.2f}x and 4h {t['4h'] / t['march']:.2f}x the march (median of "
              f"{args.repeats}; load average {os.getloadavg()[0]:.2f})", flush=True)


if __name__ == "__main__":
    main()
