"""What the patella costs: the default run of the ``patella`` preset against the paper's default run, and the paper's
default run of this checkout against another checkout's (``--against``), each ratio in the same process run.

Usage: ``python studies/patella_benchmark.py [--repeat N] [--against PATH]``.

Each case runs in its own process (``kd.simulate()`` with the preset, its error estimate included, as a user's
default run is): one run to build and compile, then the median of ``--repeat`` runs. The processes alternate
case by case, so that a change in the machine's load falls on both sides of a ratio. ``--against`` names another
checkout of kneedae (e.g. a worktree of an earlier commit) whose paper run is timed the same way.

Targets: the patella run within 3x the paper's; the paper's run of this checkout no slower than the other's
(ratio <= 1.05, the spread of repeated medians on a shared machine).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_TIMER = """
import statistics, sys, time
import kneedae as kd
params = kd.preset(sys.argv[1])
kd.simulate(params)
times = []
for _ in range(int(sys.argv[2])):
    t0 = time.perf_counter()
    sol = kd.simulate(params)
    times.append(time.perf_counter() - t0)
assert sol.complete, sol.status
print(statistics.median(times), len(sol.t))
"""


def timed(checkout: Path, name: str, repeat: int) -> tuple[float, int]:
    """The median wall time (s) of the default run of preset ``name`` with ``checkout``'s kneedae, and its rows."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    out = subprocess.run([sys.executable, "-c", _TIMER, name, str(repeat)], env=env, cwd=checkout,
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), int(out[1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--rounds", type=int, default=3, help="alternations of the processes (default 3)")
    parser.add_argument("--against", type=Path, help="another checkout whose paper run is timed alike")
    args = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {args.rounds} rounds of "
          f"{args.repeat} runs each")
    cases = [("paper", ROOT, "paper"), ("patella", ROOT, "patella")]
    if args.against is not None:
        cases.append(("paper, other checkout", args.against.resolve(), "paper"))
    medians: dict[str, list[float]] = {label: [] for label, _, _ in cases}
    rows: dict[str, int] = {}
    for _ in range(args.rounds):
        for label, checkout, name in cases:
            median, n = timed(checkout, name, args.repeat)
            medians[label].append(median)
            rows[label] = n
    best = {label: min(values) for label, values in medians.items()}
    for label, value in best.items():
        print(f"{label:<24} {1000 * value:8.2f} ms  ({rows[label]} rows; best of {args.rounds} medians)")
    ratio = best["patella"] / best["paper"]
    ok = ratio <= 3.0
    print(f"patella / paper: {ratio:.2f} (target <= 3)")
    if args.against is not None:
        against = best["paper"] / best["paper, other checkout"]
        print(f"paper, this checkout / other checkout: {against:.3f} (target <= 1.05)")
        ok = ok and against <= 1.05
    print("spread of the medians: " + ", ".join(
        f"{label} {1000 * (max(v) - min(v)):.2f} ms" for label, v in medians.items()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
