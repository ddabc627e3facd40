"""``kneedae test extension`` (docs/patellofemoral.md#the-command)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

EXTENSION_FILES = ("extension.csv", "extension.png", "summary.json")


def add_extension(tests: Any, case: Any, out: Any, fmt: Any, positive: Any, span: Any) -> None:
    """Register ``kneedae test extension`` under ``kneedae test``."""
    from ..patella.extension import START_FLEXION, extension_curve
    from .common import _argument, _shown

    force, step = _argument(extension_curve, "quadriceps_force"), _argument(extension_curve, "step")
    lower, upper = _argument(extension_curve, "lower"), _argument(extension_curve, "upper")

    parser = tests.add_parser(
        "extension", help="quasi-static extension: the patella, the patellar tendon and the quadriceps",
        description="At held flexions from --start up and down to both ends of --range (or where the model stops "
                    "holding), the equilibrium of the tibia and of the patella under a quadriceps force: the "
                    "patellar tendon to quadriceps force ratio, the tendon's angle to the tibial axis and its moment "
                    "arm about the tibiofemoral contact, the patellofemoral contact force and point, the patella's "
                    "flexion, beside published values (Buff 1988, van Eijden 1985, Krevolin 2004). The geometry is "
                    "the set's [patella] table and quadriceps line (the patella preset's), or lenhart2015's (OpenSim "
                    "JAM) in the paper's frames for a set without one. Writes extension.csv, summary.json and "
                    "extension.png. Exit 1 if the curve stopped short of the range.")
    parser.add_argument("--quadriceps", type=positive, default=force, metavar="N",
                        help=f"the quadriceps force (default {force:g} N; the ratios barely depend on it)")
    parser.add_argument("--range", type=span, default=(lower, upper), metavar="LOWER:UPPER", dest="span",
                        help=f"flexions in degrees (default {_shown((lower, upper), ':')})")
    parser.add_argument("--step", type=positive, default=step, metavar="DEG",
                        help=f"reported every DEG degrees (default {step:g})")
    parser.add_argument("--start", type=float, default=None, metavar="DEG",
                        help=f"the flexion the continuation starts from, inside --range (default {START_FLEXION:g}, "
                             "or the nearest end of --range when that lies outside it)")
    parser.add_argument("--tendon", choices=("inextensible", "linear"), default=None,
                        help="the patellar tendon: a length constraint, or a linear spring of the set's "
                             "patella.tendon_stiffness (lenhart2015's 6 x 3000 N per unit strain without a [patella] "
                             "table) from its slack length (default: the set's patella.tendon_law, else "
                             "inextensible)")
    case(parser)
    out(parser, "extension")
    fmt(parser)
    parser.add_argument("--no-plots", action="store_true", help="write no figure")
    parser.set_defaults(func=cmd_extension)


def cmd_extension(args: argparse.Namespace) -> int:
    import math

    from ..clinical.static import StaticError
    from ..outputs import json_text
    from ..patella.extension import START_FLEXION, extension_curve, left_out_of_extension
    from ..patella.geometry import LENHART2015, from_parameters
    from ..patella.report import plot_extension, rows, summary
    from ..provenance import parameters_digest, versions
    from .common import (
        RunFailed,
        UserError,
        _in_every_format,
        _load,
        _out_dir,
        _staging,
        _writing,
        csv_text,
        require_points,
        written_names,
    )

    lower, upper = args.span
    if args.start is not None and not (math.isfinite(args.start) and lower <= args.start <= upper):
        raise UserError(f"--start {args.start:g}: expected a flexion inside --range {lower:g}:{upper:g} (deg)")
    start = min(max(START_FLEXION, lower), upper) if args.start is None else args.start
    params, model = _load(args)
    geometry = from_parameters(params) if params.has_patella else LENHART2015
    if args.tendon is not None:
        geometry = geometry.with_(tendon_law=args.tendon)
    left_out = left_out_of_extension(params, args.quadriceps)
    for what in left_out:
        print(f"kneedae: note: the quasi-static extension leaves out the set's {what}", file=sys.stderr)
    out = _out_dir(args.out)
    try:
        result = extension_curve(params, geometry, args.quadriceps, lower, upper, args.step, start, model)
    except StaticError as err:
        raise RunFailed(f"extension: no equilibrium to start from: {err}") from None
    require_points("extension", result, lower, upper)
    stage = _staging(out, _in_every_format(EXTENSION_FILES), "summary.json")
    with _writing(stage):
        header, table = rows(result)
        (stage.folder / "extension.csv").write_text(csv_text(header, table))
        data = {**summary(result), "parameters": params.data, "parameters_digest": parameters_digest(params.data),
                "versions": versions(), "not_in_the_extension": left_out, "warnings": result.warnings}
        if not args.no_plots:
            plot_extension(result, stage.folder / "extension.png", args.fmt)
        (stage.folder / "summary.json").write_text(json_text(data))
        stage.complete = True
    print(f"quasi-static extension, quadriceps {args.quadriceps:g} N, tendon {geometry.tendon_law}: solved from "
          f"{data['reached_deg'][0]:.2f} to {data['reached_deg'][1]:.2f} deg of {lower:g} to {upper:g}")
    print(f"{'flexion_deg':>11} {'PT/Q':>6} {'angle_deg':>9} {'arm_mm':>7} {'PF/Q':>6} {'patella_deg':>11}")
    # Up to 20 rows all; more, every tenth degree (all rows are in the CSV); a range without one: about ten rows,
    # the first and last among them.
    shown = result.points if len(result.points) <= 20 else \
        [pt for pt in result.points if abs(pt.flexion_deg / 10 - round(pt.flexion_deg / 10)) < 1e-9]
    if not shown:
        every = max(1, len(result.points) // 10)
        shown = [pt for k, pt in enumerate(result.points) if k % every == 0 or k == len(result.points) - 1]
    for pt in shown:
        v = pt.values
        print(f"{v['flexion_deg']:>11g} {v['ratio']:>6.3f} {v['tendon_angle_deg']:>9.2f} {v['moment_arm_mm']:>7.2f} "
              f"{v['pf_ratio']:>6.3f} {v['patellar_flexion_deg']:>11.2f}")
    for stop in result.stops:
        print(f"kneedae: extension stopped {stop}", file=sys.stderr)
    for warning in result.warnings:
        print(f"kneedae: warning: {warning}", file=sys.stderr)
    print(f"written: {', '.join(written_names(EXTENSION_FILES, args.fmt, not args.no_plots))} in {out}{stage.note}")
    return 0 if result.complete else 1


__all__ = ["add_extension", "cmd_extension"]
