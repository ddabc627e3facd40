"""``kneedae design``: a load designed for an experiment."""

from __future__ import annotations

import argparse
from typing import Any

from ..schema import MAX_STARTS
from .common import (
    UserError,
    _command,
    _count,
    _format_option,
    _in_every_format,
    _key_list,
    _load,
    _natural,
    _number,
    _out_dir,
    _out_option,
    _positive_float,
    _setting,
    _staging,
    _whole_number,
    _writing,
    written_names,
)
from .fit import _column_level


def _design_parser(sub: Any) -> None:
    design = _command(sub, "design", cmd_design)
    goal = design.add_mutually_exclusive_group(required=True)
    goal.add_argument("--identify", type=_key_list, metavar="KEY,KEY,...",
                      help="parameters the load should determine, e.g. ligaments.PC.stiffness")
    goal.add_argument("--maximise", metavar="COLUMN", help="the output whose peak the load should make largest")
    goal.add_argument("--minimise", metavar="COLUMN", help="the output whose peak the load should make smallest")
    design.add_argument("--knots", type=lambda t: _whole_number(t, 2), default=12, metavar="K",
                        help="equally spaced knots of the piecewise linear load (default %(default)s)")
    design.add_argument("--duration", type=_positive_float, metavar="T",
                        help="the knots span [0, T] s (default load.duration)")
    design.add_argument("--peak", type=_positive_float, metavar="P",
                        help="|F| <= P N at every knot (default load.peak)")
    design.add_argument("--max-rate", type=_positive_float, metavar="N_PER_S",
                        help="a rig's limit: |F_{i+1} - F_i| / (the knots' spacing) <= N_PER_S N/s between knots")
    design.add_argument("--zero-ends", action="store_true",
                        help="a rig's limit: the first and last knot at 0 N (no jump at either end)")
    design.add_argument("--direction-range", type=_direction_range, metavar="LO:HI",
                        help="a rig's limit: the force's angle atan2(fy, fx) in [LO, HI] degrees from the fixed "
                             "frame's +x, counterclockwise (HI - LO at most 180; LO = HI: one direction), e.g. "
                             "90:270 for fx <= 0, -90:0 for fx >= 0 and fy <= 0)")
    design.add_argument("--criterion", choices=("A", "D", "E"), default=None,
                        help="D: log det of the information (default); A: minus log of the trace of its inverse; "
                             "E: log of its least eigenvalue")
    design.add_argument("--columns", type=_key_list, metavar="COLUMN,COLUMN,...",
                        help="the target columns of the information (default the ligament forces)")
    design.add_argument("--std", action="append", default=[], type=_column_level, metavar="COLUMN=VALUE",
                        help="noise standard deviation of a target column (repeatable; default 1 in its unit)")
    from ..design import DesignSpec  # the defaults below are its fields

    design.add_argument("--starts", type=_count(MAX_STARTS), default=_setting(DesignSpec, "starts"), metavar="N",
                        help="IPOPT's starts: the preset's load within the bounds, then random loads (default "
                             f"%(default)s; at most {MAX_STARTS})")
    design.add_argument("--seed", type=_natural, default=_setting(DesignSpec, "seed"), metavar="S",
                        help="seed of the random starts (default %(default)s)")
    _out_option(design, "design")
    _format_option(design)
    design.add_argument("--no-plots", action="store_true", help="write load.csv and design.json only")


def _direction_range(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected LO:HI in degrees, got {text!r}")
    a, b = _number(lo), _number(hi)
    if not a <= b <= a + 180:
        raise argparse.ArgumentTypeError(f"expected LO <= HI <= LO + 180 degrees (one side of a line), got {text!r}")
    return a, b


def cmd_design(args: argparse.Namespace) -> int:
    from ..design import DESIGN_FILES, DesignSpec, check_spec, design

    if not args.identify:  # a peak design has one output, its --maximise or --minimise column
        for flag, given in (("--criterion", args.criterion), ("--columns", args.columns), ("--std", args.std)):
            if given:
                shown = given if isinstance(given, str) else ",".join(f"{g[0]}={g[1]:g}" if isinstance(g, tuple)
                                                                        else str(g) for g in given)
                raise UserError(f"{flag} {shown}: only with --identify (the information's criterion, columns and "
                                "noise); a peak design reads its one --maximise or --minimise column")
    params, model = _load(args)
    columns = args.columns or [f"force_{m}" for m in model.ligaments]
    spec = DesignSpec(knots=args.knots, duration=args.duration or params["load.duration"],
                      peak=args.peak or params["load.peak"], identify=args.identify or [],
                      criterion=args.criterion or DesignSpec.criterion, columns=columns, std=dict(args.std),
                      objective=args.maximise or args.minimise, sense=-1 if args.minimise else 1,
                      starts=args.starts, seed=args.seed, max_rate=args.max_rate, zero_ends=args.zero_ends,
                      direction=args.direction_range)
    check_spec(params, model, spec)
    out = _out_dir(args.out)
    with _writing(_staging(out, _in_every_format(DESIGN_FILES), "design.json")) as stage:
        design(params, spec, stage.folder, plots=not args.no_plots, fmt=args.fmt)
        files = [stage.final(stage.folder / f) for f in written_names(DESIGN_FILES, args.fmt, not args.no_plots)]
    print(f"wrote {', '.join(str(f) for f in files)}{stage.note}")
    return 0
