"""What a new process pays: the first ``kneedae simulate --no-plots`` on a cold compiled-code cache, and a
later one against a bare ``python -c "import numpy, casadi"``.

Usage: ``python studies/startup_benchmark.py [--repeat N]``.

Each command runs as a new process in a temporary folder. The cold run gets an empty cache folder
(``KNEEDAE_CACHE_DIR``) of its own. The default run's march stays below the solvers' ``compile_after``, so it
runs on CasADi's virtual machine and compiles nothing (the cache stays empty: printed); the later runs use the
same folder. Warm runs and bare imports are interleaved and their medians compared. Printed: the machine's load
average before and after (the machine is shared: a load above its cores slows every process), each median, and
each ratio beside its target (cold run within 3 s; a warm run within 2.2x the bare import).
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
    parser.add_argument("--repeat", type=int, default=9)
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    folder = Path(tempfile.mkdtemp(prefix="kneedae-startup-"))
    try:
        env = {**os.environ, "KNEEDAE_CACHE_DIR": str(folder / "cache")}
        cold = timed(SIMULATE, folder, env)
        libraries = len(list((folder / "cache").glob("*.so")))
        warm, bare = [], []
        for _ in range(args.repeat):
            warm.append(timed(SIMULATE, folder, env))
            bare.append(timed(IMPORT, folder, env))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    w, b = statistics.median(warm), statistics.median(bare)
    print(f"load average before {load:.2f}, after {os.getloadavg()[0]:.2f} (on {os.cpu_count()} cores)")
    print(f"first simulate --no-plots, cold cache: {cold:.2f} s, {libraries} libraries compiled "
          f"(target 3 s: {'met' if cold <= 3 else 'missed'})")
    print(f"simulate --no-plots {w:.3f} s, bare import of numpy and casadi {b:.3f} s (medians of {args.repeat}): "
          f"{w / b:.2f}x (target 2.2x: {'met' if w / b <= 2.2 else 'missed'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
