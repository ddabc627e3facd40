"""What a new process pays: the first ``kneedae simulate --no-plots`` on a cold compiled-code cache, the later
ones before and after their march is compiled, each against a bare ``python -c "import numpy, casadi"``.

Usage: ``python studies/startup_benchmark.py [--repeat N] [--until N]``.

Each command runs as a new process in a temporary folder. The cold run gets an empty cache folder
(``KNEEDAE_CACHE_DIR``) of its own. The default run's march stays below the solvers' ``compile_after``, so it
runs on CasADi's virtual machine and compiles nothing (the libraries in the cache: printed). Later runs use the
same folder, whose tally counts the steps and seconds every process ran on the virtual machine
(:class:`kneedae.codegen.WhenItPays`): they run on the virtual machine until together they pass the break-even,
then one compiles the march and every later run loads it. Printed: the runs before that (their median against
the bare import), the run that compiled and how many runs it took (at most ``--until``), then ``--repeat``
runs after it interleaved with bare imports and their medians compared; the machine's load average before and
after (the machine is shared: a load above its cores slows every process), and each ratio beside its target
(cold run within 3 s; a later run within 2.2x the bare import).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIMULATE = [sys.executable, "-m", "kneedae", "simulate", "--no-plots", "--out", "run"]
IMPORT = [sys.executable, "-c", "import numpy, casadi"]


def timed(command: list[str], folder: Path, env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, cwd=folder, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=9, help="runs timed after the march is compiled (default 9)")
    parser.add_argument("--until", type=int, default=40, help="runs at most before that (default 40)")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    folder = Path(tempfile.mkdtemp(prefix="kneedae-startup-"))
    try:
        env = {**os.environ, "KNEEDAE_CACHE_DIR": str(folder / "cache")}
        cold = timed(SIMULATE, folder, env)
        libraries = len(list((folder / "cache").glob("*.so")))
        before, bare_before, compiling = [], [], None
        while len(before) < args.until:
            took = timed(SIMULATE, folder, env)
            if len(list((folder / "cache").glob("*.so"))) > libraries:
                compiling = took
                break
            before.append(took)
            bare_before.append(timed(IMPORT, folder, env))
        warm, bare = [], []
        for _ in range(args.repeat if compiling is not None else 0):
            warm.append(timed(SIMULATE, folder, env))
            bare.append(timed(IMPORT, folder, env))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    print(f"load average before {load:.2f}, after {os.getloadavg()[0]:.2f} (on {os.cpu_count()} cores); Python "
          f"{'does not write' if os.environ.get('PYTHONDONTWRITEBYTECODE') else 'writes'} its bytecode")
    print(f"first simulate --no-plots, cold cache: {cold:.2f} s, {libraries} libraries compiled "
          f"(target 3 s: {'met' if cold <= 3 else 'missed'})")
    if before:
        w, b = statistics.median(before), statistics.median(bare_before)
        print(f"the {len(before)} runs after it, on the virtual machine: simulate --no-plots {w:.3f} s, bare import "
              f"{b:.3f} s (medians): {w / b:.2f}x")
    if compiling is None:
        print(f"no run compiled its march within {args.until} runs")
        return 1
    print(f"run {len(before) + 2} compiled the march: {compiling:.2f} s")
    w, b = statistics.median(warm), statistics.median(bare)
    print(f"later runs, compiled: simulate --no-plots {w:.3f} s, bare import of numpy and casadi {b:.3f} s (medians "
          f"of {args.repeat}): {w / b:.2f}x (target 2.2x: {'met' if w / b <= 2.2 else 'missed'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
