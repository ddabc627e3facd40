"""When compiling a march pays: its compile time against what the virtual machine costs a step more.

Usage: ``python studies/compile_policy_benchmark.py [--repeat N] [--methods M,...]``.

For each one-step method on the paper's model, in a fresh cache folder of its own: the wall time to compile its
march (generating the C code, the compiler, loading the library), and the time of the paper's default run
(2000 steps and the error estimate's 1500) on CasADi's virtual machine and compiled, medians of ``--repeat``
runs after one warm-up each. The break-even is the compile time over the virtual machine's extra time per
step: a process that runs fewer steps of a structure is better off never compiling it. Printed beside it:
:data:`kneedae.codegen.COMPILE_AFTER`, the steps a march runs uncompiled before it compiles (a limit near the
break-even costs a process on this model at most about twice the better of the two choices, whatever it goes on
to run).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import kneedae as kd
from kneedae import codegen

METHODS = ("generalized-alpha", "newmark", "hht")


def median_run(solver: kd.Solver, model: kd.KneeModel, params: kd.Parameters, repeat: int) -> float:
    solver.solve(model, params)  # warm-up: the Functions built, the library loaded
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        solver.solve(model, params)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--methods", default=",".join(METHODS))
    args = parser.parse_args(argv)
    params = kd.preset("paper")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; COMPILE_AFTER = "
          f"{codegen.COMPILE_AFTER:,} steps")
    print(f"{'method':<18} {'compile s':>9} {'VM ms/run':>10} {'compiled ms/run':>15} {'extra us/step':>13} "
          f"{'break-even steps':>16} {'limit/break-even':>16}")
    for method in args.methods.split(","):
        folder = Path(tempfile.mkdtemp(prefix="kneedae-policy-"))
        try:
            model = kd.KneeModel(params, libraries=codegen.Libraries(folder))
            vm = median_run(kd.make_solver(method, compiled=False), model, params, args.repeat)
            compiling = kd.make_solver(method, compile_after=0)
            compiling.step_function(model)  # the step itself is built on either path: not part of compiling
            start = time.perf_counter()
            assert compiling.marcher(model).compiled
            compile_s = time.perf_counter() - start
            fast = median_run(compiling, model, params, args.repeat)
            steps = kd.make_solver(method, compiled=False).solve(model, params).stats["steps"] * 7 // 4
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        extra = (vm - fast) / steps
        even = compile_s / extra if extra > 0 else float("inf")
        print(f"{method:<18} {compile_s:>9.2f} {1e3 * vm:>10.1f} {1e3 * fast:>15.1f} {1e6 * extra:>13.1f} "
              f"{even:>16,.0f} {codegen.COMPILE_AFTER / even:>16.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
