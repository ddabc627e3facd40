"""``kneedae sweep``: grid, Monte Carlo and Sobol sweeps."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..schema import (
    MAX_WORKERS,
)
from ..text import count
from .common import UserError, _command, _count, _format_option, _out_dir


def _sweep_parser(sub: Any) -> None:
    sweep = _command(sub, "sweep", cmd_sweep, case=False)
    sweep.add_argument("spec", metavar="SPEC.toml", help="the sweep spec")
    sweep.add_argument("--out", metavar="DIR", help="output folder (default ./results/<SPEC name>)")
    sweep.add_argument("--workers", type=_count(MAX_WORKERS), metavar="N",
                       help="local worker processes (default: the machine's cores; 1 runs in this process)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="send the chunks to a running dask.distributed scheduler, e.g. tcp://host:8786 "
                            "(needs the dask extra: pip install '.[dask]' in a copy of kneedae)")
    sweep.add_argument("--resume", action="store_true",
                       help="finish the sweep in --out: skip its saved chunks (the spec must be the same)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--no-plots", action="store_true", help="write the tables only (no sensitivity figure)")
    _format_option(sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..sweep import SweepAborted, SweepError, SweepInterrupted, SweepTerminated, load_spec, run_sweep

    if args.scheduler is not None and args.workers is not None:
        raise UserError("--workers sets local processes; with --scheduler the cluster's workers run the chunks")
    try:
        spec = load_spec(args.spec)
        out = _out_dir(args.out) if args.out is not None else Path("results") / Path(args.spec).stem
        result = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                           progress=not args.quiet, fmt=args.fmt, plots=not args.no_plots)
    except SweepError as err:
        raise UserError(str(err)) from None
    except SweepInterrupted as err:  # Ctrl-C or SIGTERM: the shell's statuses for them
        print(f"kneedae: {err}", file=sys.stderr)
        return 143 if isinstance(err, SweepTerminated) else 130
    except SweepAborted as err:
        print(f"kneedae: sweep stopped: {err}", file=sys.stderr)
        return 1
    print(result.report())
    status = 0
    if result.invalid:
        print(f"kneedae: {result.invalid} of {result.n_cases} cases have parameter values that are invalid together "
              f"(cause \"parameter\" in {out / 'cases.csv'}; its detail column names the key and value)",
              file=sys.stderr)
        status = 1
    if result.unexpected:
        print(f"kneedae: {count(result.unexpected, 'case')} raised an unexpected error (cause \"exception\" in "
              f"{out / 'cases.csv'}): please report it", file=sys.stderr)
        status = 1
    return status
