"""Cost of ``kneedae design``: the two designs the docs show, each timed as the command runs it.

Usage: ``python studies/design_benchmark.py [--which identify,maximise] [--starts N]``.

- ``identify``: ``--identify ligaments.PC.stiffness`` (12 knots over 0.1 s, |F| <= 60 N, D-optimal, the four
  ligament forces at 1 N noise every 1 ms);
- ``maximise``: ``--maximise force_AC`` (the same bounds), with its IDAS confirmation and its random search of
  1000 loads.

Each in this process after the model and the design's compiled functions exist (a first design with an empty
compiled-code cache compiles the sensitivity marches, about a minute once). Printed per design: wall time, the
process's CPU time (the design runs in one thread, so on an idle machine wall ~ CPU), the evaluations (plain
marches) and gradients (marches with the load's sensitivities), and the load average of the machine before and
after: the machine is shared, and a wall time under load is the CPU time stretched by the competing processes.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import kneedae as kd
from kneedae.design import DesignSpec, design

COLUMNS = ["force_MC", "force_LC", "force_AC", "force_PC"]


def spec_of(which: str, starts: int) -> DesignSpec:
    if which == "identify":
        return DesignSpec(knots=12, duration=0.1, peak=60.0, identify=["ligaments.PC.stiffness"], columns=COLUMNS,
                          starts=starts)
    return DesignSpec(knots=12, duration=0.1, peak=60.0, objective="force_AC", starts=starts)


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--which", default="identify,maximise")
    parser.add_argument("--starts", type=int, default=3)
    args = parser.parse_args()
    params = kd.preset("paper")
    print(f"{'design':>10} {'wall_s':>8} {'cpu_s':>8} {'evaluations':>12} {'gradients':>10} {'load before':>12} "
          f"{'load after':>11}  result")
    for which in args.which.split(","):
        spec = spec_of(which, args.starts)
        with tempfile.TemporaryDirectory() as out:
            design(params, spec, out, report=lambda line: None)  # builds and compiles what the design needs
            before = os.getloadavg()[0]
            wall, cpu = time.perf_counter(), time.process_time()
            doc = design(params, spec, out, report=lambda line: None)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            after = os.getloadavg()[0]
        counts = doc["evaluations"]
        if which == "identify":
            se = doc["standard_errors"]
            key = spec.identify[0]
            a, b = se["preset"][key], se["design"][key]
            result = f"SE {a:.4g} -> {b:.4g} N/m^2 ({a / b:.3g}x)"
        else:
            result = (f"peak {doc['objective']['value']:.6g} N against {doc['random_search']['best']:.6g} N, the "
                      "best of 1000 random loads")
        print(f"{which:>10} {wall:8.1f} {cpu:8.1f} {counts['marches']:12d} {counts['gradients']:10d} "
              f"{before:12.2f} {after:11.2f}  {result}; starts agreeing {doc['starts_agreeing']} of "
              f"{len(doc['starts'])}")


if __name__ == "__main__":
    main()
