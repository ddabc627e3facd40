"""The accuracy claim every run carries, against its cost and against the truth.

Three measurements, each printed beside its target:

- cost: the default ``kd.simulate()`` (its error estimate included) against the bare compiled march of the same
  steps (``SteppingSolver._fixed_march``), the median of interleaved repeats, on the paper's case and over a
  2 s horizon (target: within 1.4x);
- estimate against truth: on the compare cases (generalized-alpha, HHT and Newmark at h = 1e-4 and 4e-4 s to
  0.1 s), on random valid cases (tests/cli/fuzzing.py ``physics_case``) and on error-controlled runs of the
  paper's case, each run's estimate of its largest error in flexion and in every force
  (``accuracy.force_columns``) divided by its true largest error against IDAS at rtol 1e-10 on the same output
  times (target: within a factor 3);
- no run ``complete`` whose true error is beyond the claim (0.01 deg in flexion, 1 % of a force's peak).

Usage::

    python studies/accuracy_contract_benchmark.py [--repeats N] [--random N] [--seed S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import kneedae as kd
from kneedae.solvers.accuracy import FLEXION_LIMIT, FORCE_LIMIT, force_columns

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "cli"))
from fuzzing import physics_cases  # noqa: E402

TIMED = (("paper case", {}), ("2 s horizon", {"simulation.t_end": 2.0}))


def cost(repeats: int) -> None:
    paper = kd.preset("paper")
    for label, overrides in TIMED:
        params = paper.updated(overrides)
        model = kd.get_model(params)
        solver = kd.make_solver()
        run = solver.prepare(model, params)
        kd.simulate(params)  # compiled and loaded before timing
        bare, full = [], []
        for _ in range(repeats):
            start = time.perf_counter()
            solver._fixed_march(run)
            bare.append(time.perf_counter() - start)
            start = time.perf_counter()
            kd.simulate(params)
            full.append(time.perf_counter() - start)
        ratio = statistics.median(full) / statistics.median(bare)
        print(f"| cost | {label}: kd.simulate() / bare march ({len(run.grid) - 1} steps, median of {repeats}; load "
              f"{os.getloadavg()[0]:.1f}) | {ratio:.2f} | <= 1.4 | {'met' if ratio <= 1.4 else 'missed'} |",
              flush=True)


def truth_factors(label: str, params: kd.Parameters, method: str, options: dict) -> tuple[list[float], bool, str]:
    """The estimate / truth factors of one run (flexion, then each force), whether it is complete beyond the
    claim, and its status."""
    sol = kd.simulate(params, method=method, on_failure="return", **options)
    if sol.error_estimate is None or sol.error_estimate.flexion_deg is None:
        return [], False, sol.status.value
    ref = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12, t_eval=sol.t, on_failure="return")
    rows = min(len(ref.t), len(sol.t))
    est = sol.error_estimate
    factors, beyond = [], False
    for column in ["flexion_deg", *force_columns(sol.error_estimate.forces)]:
        fine = np.asarray(sol[column])[:rows]
        if column == "contact_force":
            fine = kd.make_solver(method).observed_contact_force(fine)
        true = float(np.max(np.abs(fine - np.asarray(ref[column])[:rows])))
        estimate = est.flexion_deg if column == "flexion_deg" else est.forces[column]
        factors.append(estimate / max(true, 1e-300))
        limit = FLEXION_LIMIT if column == "flexion_deg" else FORCE_LIMIT * float(np.max(np.abs(fine)))
        beyond |= sol.complete and true > limit
    return factors, beyond, sol.status.value


def accuracy(random: int, seed: int) -> None:
    paper = kd.preset("paper")
    groups: dict[str, list[tuple[str, kd.Parameters, str, dict]]] = {"compare cases": [], "random cases": [],
                                                                      "error-controlled": []}
    for method in ("generalized-alpha", "hht", "newmark"):
        for dt in (1e-4, 4e-4):
            groups["compare cases"].append((f"{method} h {dt:g}", paper.updated(
                {"simulation.t_end": 0.1, "simulation.dt": dt}), method, {}))
    for i, case in enumerate(physics_cases(seed, random)):
        groups["random cases"].append((f"random {i}", paper.updated(case), "generalized-alpha", {}))
    for method in ("generalized-alpha", "hht"):
        for rtol in (1e-3, 1e-4, 1e-5):
            groups["error-controlled"].append((f"{method} rtol {rtol:g}", paper, method, {"rtol": rtol}))
    wrong = 0
    for group, cases in groups.items():
        every, runs, inside_runs = [], 0, 0
        for label, params, method, options in cases:
            factors, beyond, status = truth_factors(label, params, method, options)
            wrong += beyond
            if not factors:
                print(f"  {group}: {label}: {status}, no estimate", flush=True)
                continue
            runs += 1
            inside = all(1 / 3 <= f <= 3 for f in factors)
            inside_runs += inside
            every += factors
            print(f"  {group}: {label}: {status}; estimate / truth " + " ".join(f"{f:.2f}" for f in factors),
                  flush=True)
        f = np.array(every)
        share = float(np.mean((f >= 1 / 3) & (f <= 3))) if f.size else float("nan")
        print(f"| estimate / truth | {group}: {inside_runs} of {runs} runs within 3 in every output; "
              f"{100 * share:.0f} % of outputs; range {f.min():.2f}-{f.max():.2f} | {share:.2f} | 1.00 | "
              f"{'met' if share == 1 else 'missed'} |", flush=True)
    print(f"| complete beyond the claim | every run above | {wrong} | 0 | {'met' if wrong == 0 else 'missed'} |")


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="interleaved repeats of the timed runs (default 15)")
    parser.add_argument("--random", type=int, default=20, help="random valid cases (default 20)")
    parser.add_argument("--seed", type=int, default=3, help="their seed (default 3)")
    args = parser.parse_args()
    print("| target | case | measured | target | |\n|---|---|---|---|---|")
    cost(args.repeats)
    accuracy(args.random, args.seed)


if __name__ == "__main__":
    main()
