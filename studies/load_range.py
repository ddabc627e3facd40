"""The loads the paper's profiles take: for each load (shape and direction), the largest peak under which
the paper preset's run completes, found by bisection with ``kd.simulate``, and what stops the run just above it.

A run stops where the contact point leaves a profile's domain (cause ``domain``: the femur's [-0.05, 0.045] m,
the tibia's [-0.03, 0.03] m in its own frame) or where the contact force reaches 0 (``lift-off``); a run that
reaches its end but fails its self-check (``suspect``) does not count as complete either. The bisection keeps
a complete peak below and a stopped one above and halves the gap to ``--resolution`` N; between the two the
run is taken to stop for every larger peak (checked at the end: the first peak above the largest complete one
is run again, and so is twice it).

Usage: ``python studies/load_range.py [--resolution N] [--only NAME,...]``; prints one line per load.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import kneedae as kd
from kneedae.schema import field_of

#: The loads measured: name -> the overrides of the preset's load (its shape and direction, at the centre of mass
#: in the fixed frame; the peak is the bisection's).
LOADS = {
    "engin pulse along -x (the preset's)": {},
    "engin pulse along +x": {"load.direction": [1.0, 0.0]},
    "engin pulse along +y": {"load.direction": [0.0, 1.0]},
    "engin pulse along -y": {"load.direction": [0.0, -1.0]},
    "half-sine pulse along -x": {"load.shape": "half-sine"},
    "rectangular pulse along -x": {"load.shape": "rectangular"},
    "ramp over 0.2 s along -x": {"load.shape": "table"},
}
#: The largest peak tried (N): the schema's limit of ``load.peak``.
MOST = float(field_of("load.peak").upper)


@dataclass
class Run:
    peak: float
    status: str
    cause: str | None
    time: float | None
    flexion_deg: float


def run(name: str, peak: float) -> Run:
    """The paper preset under the load ``name`` at ``peak`` N."""
    changes = dict(LOADS[name])
    if changes.get("load.shape") == "table":  # a ramp from 0 to the peak over the run, along -x
        changes = {"load.shape": "table", "load.table": [[0.0, 0.0, 0.0], [0.2, -peak, 0.0]]}
    else:
        changes["load.peak"] = peak
    sol = kd.simulate(overrides=changes, on_failure="return")
    term = sol.termination
    cause = None if term is None else term.cause
    ending = [e.name for e in sol.events if e.terminal]
    if ending and ending[-1] != term.cause:  # the event: which profile's domain, which end
        cause = f"{cause} ({ending[-1]})"
    return Run(peak, sol.status.value, cause, None if term is None else float(term.time),
               float(sol["flexion_deg"][-1]))


def largest_complete_peak(name: str, resolution: float) -> tuple[Run, Run | None]:
    """The largest complete run found, and the stopped run just above it (None: complete up to :data:`MOST`)."""
    low, high = run(name, 0.0), None
    peak = 100.0
    while high is None:
        trial = run(name, peak)
        if trial.status == "complete":
            low = trial
            if peak >= MOST:
                return low, None
            peak = min(2 * peak, MOST)
        else:
            high = trial
    while high.peak - low.peak > resolution:
        trial = run(name, (low.peak + high.peak) / 2)
        if trial.status == "complete":
            low = trial
        else:
            high = trial
    return low, high


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/load_range.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", type=float, default=1.0, metavar="N",
                        help="the bisection stops when the complete and the stopped peak are this close (default 1 N)")
    parser.add_argument("--only", metavar="NAME,...",
                        help=f"loads to measure, by the start of their name (default all: {'; '.join(LOADS)})")
    args = parser.parse_args()
    names = [n for n in LOADS if args.only is None or any(n.startswith(o.strip()) for o in args.only.split(","))]
    print(f"the paper preset (flexion 30 deg at t = 0, 0.2 s); the largest peak of a complete run to "
          f"{args.resolution:g} N, and what stops the run above it:")
    print(f"{'load':<38}{'largest complete':>18}  above it")
    for name in names:
        low, high = largest_complete_peak(name, args.resolution)
        if high is None:
            print(f"{name:<38}{'>= ' + format(low.peak, '.1f') + ' N':>18}  complete at the schema's limit")
            continue
        again = [run(name, p) for p in (high.peak, 2 * high.peak)]
        holds = "" if all(r.status != "complete" for r in again) else " (a larger peak completes again)"
        when = "" if high.time is None else f" at t = {high.time:.4f} s"
        print(f"{name:<38}{low.peak:>16.1f} N  {high.peak:.1f} N: {high.status}, {high.cause}{when}, "
              f"flexion {high.flexion_deg:.1f} deg{holds}")


if __name__ == "__main__":
    main()
