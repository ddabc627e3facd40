"""Random tabulated loads against IDAS at tight tolerance: how many one-step runs end complete, suspect or
failed, and whether any complete run is off the truth by more than a complete run may be.

Each case is a table drawn from its seed (:func:`table_case`): a narrow spike (some narrower than the step,
some narrower than a thousandth of it), a sawtooth of many rows (some closer than the step), a table that
starts or ends away from zero close to a node of the grid, or a few random rows; at a step of 5e-5 to
1e-3 s. Each of generalized-alpha, HHT and Newmark runs it at that step (with its error estimate), and a
complete run is held to the accuracy limits (kneedae.solvers.accuracy: 0.01 deg in flexion, 1 % of each
force's peak) against IDAS at rtol 1e-10. A complete run beyond them is a wrong answer marked right: the
count the suite holds at 0 (tests/solvers/test_table_steps.py).

Usage::

    python studies/table_fuzz.py [--seed S] [--cases N]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

import numpy as np

import kneedae as kd
from kneedae.solvers.accuracy import FLEXION_LIMIT, FORCE_LIMIT, force_columns

METHODS = ("generalized-alpha", "hht", "newmark")
STEPS = (5e-5, 1e-4, 2e-4, 5e-4, 1e-3)
KINDS = ("spike", "sawtooth", "edge", "random")


def _direction(rng: np.random.Generator) -> tuple[float, float]:
    angle = rng.uniform(np.pi * 0.8, np.pi * 1.2)  # pressing the tibia into the femur, as the paper's load
    return float(np.cos(angle)), float(np.sin(angle))


def table_case(rng: np.random.Generator) -> tuple[str, dict]:
    """One case: its kind and the parameter overrides (a table, the horizon and the step)."""
    kind = str(rng.choice(KINDS))
    dt = float(rng.choice(STEPS))
    t_end = float(rng.uniform(0.03, 0.08))
    cx, cy = _direction(rng)
    if kind == "spike":
        width = dt * float(10 ** rng.uniform(-4, 0.5))
        at = float(rng.uniform(0.2, 0.6)) * t_end
        peak = float(rng.uniform(200, 3000))
        rows = [[0.0, 0.0, 0.0], [at, 0.0, 0.0], [at + width / 2, peak * cx, peak * cy], [at + width, 0.0, 0.0],
                [t_end, 0.0, 0.0]]
    elif kind == "sawtooth":
        n = int(rng.integers(20, 300))
        end = float(rng.uniform(0.3, 0.9)) * t_end
        times = np.linspace(0.0, end, n)
        teeth = int(rng.integers(2, 8))
        amplitude = float(rng.uniform(10, 80))
        values = amplitude * (np.arange(n) % teeth) / (teeth - 1)
        rows = [[float(t), float(v * cx), float(v * cy)] for t, v in zip(times, values)] + [[end + 0.1 * dt, 0.0, 0.0]]
        rows[-1][0] = min(rows[-1][0], t_end)
    elif kind == "edge":
        # Starts or ends away from zero, a jump a small fraction of a step from a node of the grid.
        node = int(rng.integers(1, max(2, int(0.5 * t_end / dt))))
        offset = float(rng.choice([-1, 1]) * 10 ** rng.uniform(-7, -1.5)) * dt
        jump = node * dt + offset
        level = float(rng.uniform(20, 150))
        if rng.random() < 0.5:
            rows = [[0.0, level * cx, level * cy], [jump, 1.2 * level * cx, 1.2 * level * cy]]
        else:
            rows = [[jump, level * cx, level * cy], [0.9 * t_end, 0.5 * level * cx, 0.5 * level * cy]]
    else:
        n = int(rng.integers(3, 12))
        times = np.sort(rng.uniform(0.0, t_end, n))
        times[0] = 0.0
        values = rng.uniform(0, 150, n)
        values[-1] = 0.0
        rows = [[float(t), float(v * cx), float(v * cy)] for t, v in zip(times, values)]
    return kind, {"load.shape": "table", "load.table": rows, "simulation.t_end": t_end, "simulation.dt": dt}


def table_cases(seed: int, n: int) -> list[tuple[str, dict]]:
    rng = np.random.default_rng(seed)
    return [table_case(rng) for _ in range(n)]


def judge(paper: kd.Parameters, overrides: dict) -> dict[str, tuple[str, float, float]]:
    """Each method's status on a case, and its largest errors against the truth (flexion in deg, the worst
    force as a fraction of its peak; NaN where the run or the truth did not reach the end)."""
    params = paper.updated(overrides)
    model = kd.get_model(params)
    truth = kd.make_solver("idas", rtol=1e-10, atol=1e-12, compiled=False).solve(model, params, on_failure="return")
    out = {}
    for method in METHODS:
        solver = kd.make_solver(method, compiled=False)
        sol = solver.solve(model, params, on_failure="return")
        flexion = force = float("nan")
        if truth.complete and len(sol.t) == len(truth.t):
            flexion = float(np.max(np.abs(sol["flexion_deg"] - truth["flexion_deg"])))
            force = 0.0
            for column in force_columns(sol.output_names):
                mine = solver.observed_contact_force(np.asarray(sol.N)) if column == "contact_force" else sol[column]
                peak = max(float(np.max(np.abs(truth[column]))), 1e-12)
                force = max(force, float(np.max(np.abs(mine - truth[column]))) / peak)
        out[method] = (sol.status.value, flexion, force)
    return out


def wrong(result: tuple[str, float, float]) -> bool:
    """A complete run beyond the limits of the truth (or one the truth cannot vouch for)."""
    status, flexion, force = result
    return status == "complete" and not (flexion <= FLEXION_LIMIT and force <= FORCE_LIMIT)


def tally(seed: int, n: int, out=None) -> tuple[Counter, list[str]]:
    """The statuses over ``n`` cases of ``seed`` and the complete runs beyond the limits (one line each)."""
    paper = kd.preset("paper")
    counts: Counter = Counter()
    bad = []
    for i, (kind, overrides) in enumerate(table_cases(seed, n)):
        for method, result in judge(paper, overrides).items():
            status, flexion, force = result
            counts[status] += 1
            if wrong(result):
                bad.append(f"seed {seed} case {i} ({kind}, dt {overrides['simulation.dt']:g}) {method}: complete, "
                           f"{flexion:.3g} deg, {100 * force:.3g} % off the truth")
        if out is not None:
            print(f"case {i} ({kind}) done", file=out, flush=True)
    return counts, bad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=34, help="the cases' seed (default 34)")
    parser.add_argument("--cases", type=int, default=200, help="cases (default 200, each run by 3 methods)")
    args = parser.parse_args()
    counts, bad = tally(args.seed, args.cases, sys.stderr)
    runs = sum(counts.values())
    print(f"{args.cases} tables (seed {args.seed}), {runs} one-step runs: " +
          ", ".join(f"{counts.get(s, 0)} {s}" for s in ("complete", "suspect", "stopped", "failed")) +
          f"; {len(bad)} complete beyond the limits of IDAS at rtol 1e-10")
    for line in bad:
        print(line)


if __name__ == "__main__":
    main()
