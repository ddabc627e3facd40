"""Time the commands whose wall times the documentation quotes, and print the block to paste into
docs/performance.md (Timings).

Usage: ``python studies/timings.py [--only NAME,...] [--repeat N]``. Each command runs as a new process in a
temporary folder (into its ``./results``; the repository's ``studies/`` inputs are linked there), with the
compiled-code cache as it is (a first run after a change of the model also compiles: about 2 s more). The
block starts with the machine: processor, cores this process may use, load average, system and versions.
The benchmark tables themselves come from ``studies/benchmark.py``, ``studies/sweep_benchmark.py`` and
``studies/fit_benchmark.py``; ``--only benchmark`` times the first of them too (about 40 s).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import kneedae as kd
from kneedae.provenance import versions

ROOT = Path(__file__).resolve().parents[1]
#: The timed commands, by name; ``benchmark`` only when asked for.
COMMANDS = {
    "simulate": "kneedae simulate",
    "compare": "kneedae compare --out results/compare",
    "fit": "kneedae fit studies/fit_targets.csv --out results/fit",
    "sweep": "kneedae sweep studies/monte_carlo.toml --workers 2 --quiet --out results/monte_carlo",
    "studies": "python studies/run_studies.py",
    "benchmark": "python studies/benchmark.py",
}
DEFAULT = ("simulate", "compare", "fit", "sweep", "studies")


def machine() -> str:
    """One line: processor, cores available, load average, system, versions."""
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
                 if line.startswith("model name")]
        cpu = names[0] if names else cpu
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = f", load average {os.getloadavg()[0]:.1f} at the start" if hasattr(os, "getloadavg") else ""
    v = versions()
    return (f"{cpu}, {cores} cores available{load}; {platform.system()}; "
            f"Python {v['python']}, CasADi {v['casadi']}, numpy {v['numpy']}, kneedae {v['kneedae']}")


def argv(command: str) -> list[str]:
    """The process that runs a README command with this interpreter."""
    words = command.split()
    if words[0] == "kneedae":
        return [sys.executable, "-m", "kneedae", *words[1:]]
    return [sys.executable, str(ROOT / words[1]), *words[2:]]


def timed(command: str, folder: Path) -> float:
    """Wall time (s) of one run of ``command`` in ``folder``; raises if it fails."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    start = time.perf_counter()
    proc = subprocess.run(argv(command), cwd=folder, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"timings: {command} failed ({proc.returncode}):\n{proc.stderr}")
    return wall


def main(argv_: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/timings.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", metavar="NAME,...", default=",".join(DEFAULT),
                        help=f"commands to time, of {', '.join(COMMANDS)} (default {','.join(DEFAULT)})")
    parser.add_argument("--repeat", type=int, default=1, metavar="N", help="runs per command, median (default 1)")
    args = parser.parse_args(argv_)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in COMMANDS]
    if unknown:
        parser.error(f"unknown command {', '.join(unknown)}; choose from {', '.join(COMMANDS)}")
    kd.preset()  # the package imports before the machine line is taken
    lines = [f"Measured on: {machine()}.", "", "| command | wall time |", "|---|---:|"]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "studies").symlink_to(ROOT / "studies")
        for name in names:
            wall = statistics.median(timed(COMMANDS[name], folder) for _ in range(max(args.repeat, 1)))
            lines.append(f"| `{COMMANDS[name]}` | {wall:.1f} s |")
            print(f"timed {name}: {wall:.1f} s", file=sys.stderr, flush=True)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
