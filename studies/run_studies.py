"""Run the paper's studies (friction, body weight, sensitivity) and write the claims report.

Usage: ``python studies/run_studies.py [NAME ...] [--out DIR] [--write-committed]``, NAME one of friction,
body-weight, sensitivity, report or all (the default). Figures and CSVs go to ``DIR/figures`` and the
report to ``DIR/REPORT.md`` (default ``DIR`` = ``./results/studies``). ``--write-committed`` writes the
repository's own copies instead: ``studies/figures/`` and ``studies/REPORT.md`` (see kneedae/paper/).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from kneedae.paper import STUDIES, run_study

HERE = Path(__file__).parent
COMMITTED = HERE  # studies/figures and studies/REPORT.md
DEFAULT_OUT = Path("results/studies")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/run_studies.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"studies to run, in order: {', '.join(STUDIES)} or all (default all)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                       help=f"folder for figures/ and REPORT.md (default ./{DEFAULT_OUT})")
    where.add_argument("--write-committed", action="store_true",
                       help="write studies/figures/ and studies/REPORT.md in the repository")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in (*STUDIES, "all")]
    if unknown:
        parser.error(f"unknown study {', '.join(unknown)}; choose from {', '.join(STUDIES)} or all")
    return args


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    names = [n for n in args.names if n != "all"] if args.names and "all" not in args.names else list(STUDIES)
    root = COMMITTED if args.write_committed else args.out
    flag = "--write-committed" if args.write_committed else f"--out {args.out}"
    start = time.perf_counter()
    for name in names:
        kwargs = {"report": root / "REPORT.md", "command": f"python studies/run_studies.py report {flag}"} \
            if name == "report" else {}
        try:
            written = run_study(name, None, root / "figures", **kwargs)
        except FileNotFoundError as err:
            print(f"run_studies: {err.filename}: not found; run the friction, body-weight and sensitivity studies "
                  "first", file=sys.stderr)
            return 2
        for path in written:
            print(f"wrote {path}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
