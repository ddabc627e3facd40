"""``kneedae test drawer``, ``passive-flexion`` and ``calibrate`` (docs/clinical-tests.md); ``extension``
in :mod:`kneedae.cli.extension`."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from ..parameters import Parameters
from ..schema import FLEXION_LIMIT
from .common import COMMANDS, _comma_list, _in_every_format, csv_text, require_points, written_names

DRAWER_FILES = ("drawer.csv", "drawer.png", "summary.json")
PASSIVE_FILES = ("passive_flexion.csv", "passive_flexion.png", "summary.json")


def _numbers(text: str) -> tuple[float, ...]:
    values = []
    for part in text.split(","):
        try:
            value = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers (deg), got {text!r}") from None
        if not (math.isfinite(value) and -FLEXION_LIMIT <= value <= FLEXION_LIMIT):
            raise argparse.ArgumentTypeError(f"expected flexions in [-{FLEXION_LIMIT:g}, {FLEXION_LIMIT:g}] deg, got "
                                             f"{text!r}")
        values.append(value)
    return tuple(values)


def _names(text: str) -> tuple[str, ...]:
    return tuple(_comma_list("ligament names")(text))


def _scale(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        factor = float(value)
    except ValueError:
        factor = float("nan")
    if not sep or not name.strip() or not (math.isfinite(factor) and factor >= 0):
        raise argparse.ArgumentTypeError(f"expected NAME=FACTOR with a factor >= 0 (AC=0.5), got {text!r}")
    return name.strip(), factor


def _range(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        a, b = float(lo), float(hi)
    except ValueError:
        a = b = float("nan")
    if not sep or not (math.isfinite(a) and math.isfinite(b) and -FLEXION_LIMIT <= a < b <= FLEXION_LIMIT):
        raise argparse.ArgumentTypeError(f"expected LOWER:UPPER in deg with LOWER < UPPER, within "
                                         f"[-{FLEXION_LIMIT:g}, {FLEXION_LIMIT:g}] (0:90), got {text!r}")
    return a, b


def add_parser(sub: Any) -> None:
    """Register ``kneedae test`` and its two tests."""
    from ..clinical.laxity import drawer_test, passive_flexion
    from .common import _add_case_options, _argument, _format_option, _out_option, _Parser, _positive_float, _shown

    parser = sub.add_parser("test", help=COMMANDS["test"][0], description=COMMANDS["test"][1])
    tests = parser.add_subparsers(dest="test", metavar="TEST", parser_class=_Parser, required=True,
                                  help="drawer, passive-flexion, calibrate or extension")
    drawer = tests.add_parser("drawer", help="the drawer test: force against anterior-posterior translation",
                              description="At each held --flexion, ramp a drawer force along the tibial plateau from "
                                          "0 to +FORCE (anterior) and to -FORCE (posterior) in --steps steps; "
                                          "print the anterior, posterior and total translation beside the "
                                          "published laxities; write drawer.csv, summary.json and drawer.png. "
                                          "Exit 1 if a curve stopped short (lift-off, a contact point off its "
                                          "profile): its points up to there are written, the stop is in "
                                          "summary.json and on stderr.")
    flexions, force, steps = (_argument(drawer_test, name) for name in ("flexions", "force", "steps"))
    drawer.add_argument("--flexion", type=_numbers, default=flexions, metavar="DEG[,DEG...]",
                        help=f"held flexions in degrees (default {_shown(flexions)})")
    drawer.add_argument("--force", type=_positive_float, default=force, metavar="N",
                        help=f"the largest drawer force, applied anterior and posterior (default {force:g} N)")
    drawer.add_argument("--steps", type=int, default=steps, metavar="K",
                        help=f"load steps per direction (default {steps})")
    _knee_options(drawer, "take ligaments out (e.g. AC, the ACL-deficient knee); the others keep their reference "
                          "lengths, and the intact knee is also run for the increase")
    _case_and_out(drawer, _add_case_options, _out_option, _format_option, "drawer")
    drawer.set_defaults(func=cmd_drawer)
    passive = tests.add_parser("passive-flexion", help="the tibia's path through flexion with no load",
                               description="Held-flexion equilibria with no load from the flexion where the unloaded "
                                           "knee rests out to both ends of --range (or where the model stops "
                                           "holding): the tibia's pose, the holding moment, every ligament's length, "
                                           "strain and force; write passive_flexion.csv, summary.json and "
                                           "passive_flexion.png. Exit 1 if the path stopped short of the range.")
    span = (_argument(passive_flexion, "lower"), _argument(passive_flexion, "upper"))
    step = _argument(passive_flexion, "step")
    passive.add_argument("--range", type=_range, default=span, metavar="LOWER:UPPER", dest="span",
                         help=f"flexions in degrees (default {_shown(span, ':')})")
    passive.add_argument("--step", type=_positive_float, default=step, metavar="DEG",
                         help=f"reported every DEG degrees (default {step:g})")
    _knee_options(passive, "take ligaments out")
    _case_and_out(passive, _add_case_options, _out_option, _format_option, "passive_flexion")
    passive.set_defaults(func=cmd_passive)
    fit = tests.add_parser("calibrate", help="fit ligament stiffness factors to published laxities",
                           description="Fit a common stiffness factor for every ligament (or, with --free NAMES, one "
                                       "per named ligament) so that the intact knee's total AP laxity matches the "
                                       "data set's (default: the published values shipped with kneedae, each with "
                                       "its source and uncertainty), by scipy's least squares over the static "
                                       "drawer test; then predict the increase when --remove takes ligaments out, "
                                       "beside the published increase. Writes calibration.json and calibrated.toml "
                                       "(a parameter file for --config).")
    fit.add_argument("--free", type=_names, default=("all",), metavar="all|NAME[,NAME...]",
                     help="the factors to fit: all (one for every ligament, default) or ligament names")
    fit.add_argument("--data", metavar="CSV", help="laxities to fit, in the columns of the shipped data set "
                                                   "(default: kneedae/clinical/markolf.csv)")
    from ..clinical.calibrate import calibrate

    removed, steps = _argument(calibrate, "remove"), _argument(calibrate, "steps")
    fit.add_argument("--remove", type=_names, default=removed, metavar="NAME[,NAME...]",
                     help=f"the ligaments taken out for the prediction (default {_shown(removed)})")
    fit.add_argument("--steps", type=int, default=steps, metavar="K",
                     help=f"load steps per direction (default {steps})")
    _add_case_options(fit)
    _out_option(fit, "calibration")
    fit.set_defaults(func=cmd_calibrate)
    from .extension import add_extension  # the extensor mechanism (docs/patellofemoral.md)

    add_extension(tests, _add_case_options, _out_option, _format_option, _positive_float, _range)


def _knee_options(parser: Any, remove_help: str) -> None:
    """``--remove``, ``--scale`` and ``--compression``: the knee a static test is run on."""
    parser.add_argument("--remove", type=_names, default=(), metavar="NAME[,NAME...]", help=remove_help)
    parser.add_argument("--scale", type=_scale, action="append", default=[], metavar="NAME=FACTOR",
                        help="multiply a ligament's stiffness (repeatable; 0 removes it)")
    _compression_option(parser)


def _compression_option(parser: Any) -> None:
    from ..clinical.laxity import drawer_test
    from .common import _argument, _number

    compression = _argument(drawer_test, "compression")
    parser.add_argument("--compression", type=_number, default=compression, metavar="N",
                        help="a force pressing the tibia onto the femur along its axis throughout the test, N "
                             f"(default {compression:g}; < 0 pulls the bones apart)")


def _case_and_out(parser: Any, case: Any, out: Any, fmt: Any, default: str) -> None:
    case(parser)
    out(parser, default)
    fmt(parser)
    parser.add_argument("--no-plots", action="store_true", help="write no figure")


def _knee(args: argparse.Namespace) -> tuple[Parameters, Parameters | None]:
    """The parameter set of --config/--set, and the one with --remove/--scale applied (None without them)."""
    from ..clinical.laxity import without
    from .common import UserError, _load

    params, _ = _load(args)
    names = params.ligament_names
    for name in args.remove:
        if name not in names:
            raise UserError(f"--remove {name}: no such ligament; the parameter set has {', '.join(names)}")
    for name, _factor in args.scale:
        if name not in names:
            raise UserError(f"--scale {name}: no such ligament; the parameter set has {', '.join(names)}")
    repeated = sorted({n for n in args.remove if list(args.remove).count(n) > 1})
    if repeated:
        raise UserError(f"--remove {','.join(args.remove)}: {', '.join(repeated)} named twice")
    scaled = [n for n, _factor in args.scale]
    both = sorted(set(args.remove) & set(scaled))
    if both:
        raise UserError(f"--scale {both[0]}=...: {both[0]} is also removed (--remove); give one of them")
    twice = sorted({n for n in scaled if scaled.count(n) > 1})
    if twice:
        raise UserError(f"--scale {twice[0]}=...: {twice[0]} scaled twice; give one factor")
    if not args.remove and not args.scale:
        return params, None
    gone = set(args.remove) | {n for n, f in args.scale if f == 0}
    if gone >= set(names):
        raise UserError(f"--remove/--scale: taking out {', '.join(sorted(gone))} leaves no ligament")
    return params, without(params, args.remove, dict(args.scale))


def _knee_text(args: argparse.Namespace, params: Parameters | None = None) -> str:
    parts = []
    if args.remove:
        parts.append(f"without {', '.join(args.remove)}")
    parts += [f"{n} stiffness x {f:g}" for n, f in args.scale]
    if params is not None and params.muscle_names:
        parts.append("muscle tones " + ", ".join(f"{m} {params[f'muscles.{m}.tone']:g} N" for m in params.muscle_names))
    return "; ".join(parts) if parts else "intact"


def provenance(params: Parameters) -> dict:
    """What a static test ran on, as ``simulate``'s summary.json records it: the parameters, their digest, the
    versions; and what a static test leaves out: a muscle's contraction (a function of time), and the patella with
    the muscles on it (:func:`~kneedae.clinical.static.tibiofemoral`)."""
    from ..clinical.static import contraction, left_out_of_static
    from ..provenance import parameters_digest, versions

    patella = left_out_of_static(params)
    left_out = [key for m in params.muscle_names if f"muscles.{m}" not in patella
                for key in [contraction(params, m)] if key is not None]
    return {"parameters": params.data, "parameters_digest": parameters_digest(params.data), "versions": versions(),
            "not_in_a_static_test": patella + left_out}


def note_left_out(params: Parameters) -> None:
    """One line on stderr for each thing a static test leaves out: the patella (and the muscles on it), a muscle's
    contraction (it holds the tone, not the peak or the table)."""
    from ..clinical.static import left_out_of_static

    patella = left_out_of_static(params)
    if patella:
        named = ["[patella] table" if k == "patella" else k for k in patella]
        listed = named[0] if len(named) == 1 else f"{', '.join(named[:-1])} and {named[-1]}"
        print(f"kneedae: note: a static test holds the tibia on the femur, the quadriceps relaxed: the set's "
              f"{listed} {'is' if len(named) == 1 else 'are'} left out", file=sys.stderr)
    left_out = [k for k in provenance(params)["not_in_a_static_test"] if k.endswith((".peak", ".table"))]
    if left_out:
        print(f"kneedae: note: a static test holds each muscle's tone; its contraction ({', '.join(left_out)}, "
              "a function of time) is not part of it", file=sys.stderr)


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def cmd_drawer(args: argparse.Namespace) -> int:
    from ..clinical.laxity import curve_summary, drawer_rows, drawer_test, published
    from ..clinical.static import StaticError
    from ..outputs import json_text
    from .common import RunFailed, UserError, _out_dir, _staging, _writing

    if args.steps < 1 or args.steps > 100000:
        raise UserError(f"--steps {args.steps}: expected a whole number of load steps in [1, 100000]")
    intact, changed = _knee(args)
    note_left_out(intact)
    out = _out_dir(args.out)
    try:
        base = drawer_test(intact, args.flexion, args.force, args.steps, compression=args.compression)
        result = (drawer_test(changed, args.flexion, args.force, args.steps, compression=args.compression)
                  if changed is not None else base)
    except StaticError as err:
        raise RunFailed(f"drawer test: no unloaded equilibrium to start from: {err}") from None
    stage = _staging(out, _in_every_format(DRAWER_FILES), "summary.json")
    with _writing(stage):
        header, table = drawer_rows(result)
        (stage.folder / "drawer.csv").write_text(csv_text(header, table))
        data = published()
        summary = {
            "test": "drawer", "knee": _knee_text(args, base.params), "force_N": args.force, "steps": args.steps,
            "compression_N": args.compression,
            "ligaments": result.model.ligaments, "complete": result.complete,
            "convention": "translation of the tibial reference point (x' = 0 on the tibial profile) relative to "
                          "the femur along the tibial plateau (the tibia's X' axis), anterior > 0, mm, from the "
                          "unloaded equilibrium at the same flexion; total = anterior - posterior",
            "curves": [curve_summary(c) for c in result.curves],
            "intact": [curve_summary(c) for c in base.curves] if changed is not None else None,
            "published": data,
            "warnings": result.warnings,
            **provenance(changed if changed is not None else intact),
        }
        if not args.no_plots:
            from ..clinical.figures import plot_drawer

            plot_drawer(result, stage.folder / "drawer.png", args.fmt, intact=base if changed is not None else None)
        (stage.folder / "summary.json").write_text(json_text(summary))
        stage.complete = True  # a curve that stopped is a result: its stop is in summary.json
    _print_drawer(args, result, base if changed is not None else None, data)
    for curve in result.curves:
        for stop in curve.stops:
            print(f"kneedae: drawer test at {curve.flexion_deg:g} deg stopped {stop}", file=sys.stderr)
    for warning in result.warnings:
        print(f"kneedae: warning: {warning}", file=sys.stderr)
    print(f"written: {', '.join(written_names(DRAWER_FILES, args.fmt, not args.no_plots))} in {out}{stage.note}")
    return 0 if result.complete else 1


def _print_drawer(args: argparse.Namespace, result: Any, intact: Any, data: list[dict[str, Any]]) -> None:
    force = args.force
    print(f"drawer test, +-{force:g} N, {_knee_text(args, result.params)} knee (ligaments "
          f"{', '.join(result.model.ligaments)})")
    if intact is None:
        ref = {r["flexion_deg"]: r for r in data if r["quantity"] == "total_laxity" and r["force_N"] == force}
        print(f"{'flexion_deg':>11} {'anterior_mm':>11} {'posterior_mm':>12} {'total_mm':>8} {'published_mm':>12}"
              f" {'moment_Nm':>9}  status")
        for c in result.curves:
            r = ref.get(c.flexion_deg)
            pub = f"{r['value_mm']:.1f}" if r else "-"
            status = "complete" if c.complete else f"stopped: {c.stops[0]}"
            moment = c.base.moment if c.base is not None else None
            print(f"{c.flexion_deg:>11g} {_fmt(c.anterior_mm):>11} {_fmt(c.posterior_mm):>12} {_fmt(c.total_mm):>8} "
                  f"{pub:>12} {_fmt(moment):>9}  {status}")
        return
    from ..clinical.laxity import compares_with

    # Markolf's increase is of a knee without its ACL: beside a model without the AC alone (removed, or scaled by
    # 0), no other stiffness scaled.
    removed = [*args.remove, *(n for n, f in args.scale if f == 0)]
    scaled = any(f not in (0, 1) for _, f in args.scale)
    ref = {r["flexion_deg"]: r for r in data if r["quantity"] == "total_laxity_increase" and r["force_N"] == force
           and not scaled and compares_with(r, removed)}
    before = {c.flexion_deg: c for c in intact.curves}
    print(f"{'flexion_deg':>11} {'intact_mm':>9} {'total_mm':>8} {'increase_mm':>11} {'Markolf1984_mm':>14}  status")
    for c in result.curves:
        b = before[c.flexion_deg]
        increase = None if c.total_mm is None or b.total_mm is None else c.total_mm - b.total_mm
        r = ref.get(c.flexion_deg)
        pub = f"{r['value_mm']:.1f}" if r else "-"
        stops = c.stops or b.stops
        status = "complete" if not stops else f"stopped: {stops[0]}"
        print(f"{c.flexion_deg:>11g} {_fmt(b.total_mm):>9} {_fmt(c.total_mm):>8} {_fmt(increase):>11} {pub:>14}  "
              f"{status}")


def cmd_passive(args: argparse.Namespace) -> int:
    from ..clinical.laxity import passive_flexion, rows, stop_summary
    from ..clinical.static import StaticError
    from ..outputs import json_text
    from .common import RunFailed, _out_dir, _staging, _writing

    intact, changed = _knee(args)
    params = changed if changed is not None else intact
    note_left_out(params)
    out = _out_dir(args.out)
    lower, upper = args.span
    try:
        result = passive_flexion(params, lower, upper, args.step, compression=args.compression)
    except StaticError as err:
        raise RunFailed(f"passive flexion: no unloaded equilibrium to start from: {err}") from None
    require_points("passive flexion", result, lower, upper)
    stage = _staging(out, _in_every_format(PASSIVE_FILES), "summary.json")
    with _writing(stage):
        header, table = rows(result.model, result.params, result.points)
        (stage.folder / "passive_flexion.csv").write_text(csv_text(header, table))
        reached = (result.points[0].flexion_deg, result.points[-1].flexion_deg)
        summary = {
            "test": "passive-flexion", "knee": _knee_text(args, result.params), "range_deg": [lower, upper],
            "compression_N": args.compression,
            "reached_deg": list(reached), "rest_flexion_deg": result.rest.flexion_deg,
            "ligaments": result.model.ligaments, "complete": result.complete,
            "max_residual": max(p.residual for p in result.points),
            "convention": "position_mm: the tibial reference point (x' = 0 on the tibial profile) along the tibial "
                          "plateau (the tibia's X' axis, anterior > 0) from the femur's origin; holding_moment: the "
                          "couple on the tibia that keeps the flexion (N m, counter-clockwise > 0)",
            "stops": [stop_summary(s) for s in result.stops],
            "warnings": result.warnings,
            **provenance(params),
        }
        if not args.no_plots:
            from ..clinical.figures import plot_passive

            plot_passive(result, stage.folder / "passive_flexion.png", args.fmt)
        (stage.folder / "summary.json").write_text(json_text(summary))
        stage.complete = True
    rest = "with no load" if not args.compression else f"under a compression of {args.compression:g} N"
    print(f"passive flexion, {_knee_text(args, result.params)} knee: at rest {rest} at "
          f"{result.rest.flexion_deg:.2f} deg; solved from {reached[0]:.2f} to {reached[1]:.2f} deg of {lower:g} to "
          f"{upper:g}")
    for stop in result.stops:
        print(f"kneedae: passive flexion stopped {stop}", file=sys.stderr)
    for warning in result.warnings:
        print(f"kneedae: warning: {warning}", file=sys.stderr)
    print(f"written: {', '.join(written_names(PASSIVE_FILES, args.fmt, not args.no_plots))} in {out}{stage.note}")
    return 0 if result.complete else 1


def cmd_calibrate(args: argparse.Namespace) -> int:
    from ..clinical.calibrate import calibrate
    from ..clinical.laxity import published
    from ..outputs import json_text
    from .common import UserError, _load, _out_dir, _staging, _writing

    if args.steps < 1 or args.steps > 100000:
        raise UserError(f"--steps {args.steps}: expected a whole number of load steps in [1, 100000]")
    params, _ = _load(args)
    names = params.ligament_names
    free = "all" if args.free == ("all",) else list(args.free)
    if free != "all" and "all" in free:
        raise UserError(f"--free {','.join(args.free)}: all stands alone (one factor for every ligament), or name "
                        f"the ligaments each with its own ({', '.join(names)})")
    for option, chosen in (("--free", [] if free == "all" else free), ("--remove", args.remove)):
        for name in chosen:
            if name not in names:
                raise UserError(f"{option} {name}: no such ligament; the parameter set has {', '.join(names)}")
    data = None
    if args.data is not None:
        try:
            data = published(args.data)
        except OSError as err:
            raise UserError(f"--data {args.data}: cannot read the laxities: {err.strerror or err}") from None
        except ValueError as err:
            raise UserError(f"--data {err}") from None
    note_left_out(params)
    out = _out_dir(args.out)
    result = calibrate(params, free, data, args.steps, args.remove)
    stage = _staging(out, ("calibration.json", "calibrated.toml"), "calibration.json")
    with _writing(stage):
        result.params.save(stage.folder / "calibrated.toml")
        (stage.folder / "calibration.json").write_text(json_text({
            "free": list(result.free), "factors": result.factors,
            "ci95": {k: list(v) if v else None for k, v in result.intervals.items()},
            "stiffness": {m: result.params[f"ligaments.{m}.stiffness"] for m in names},
            "cost": result.cost, "success": result.success, "message": result.message,
            "evaluations": result.evaluations, "points": result.points, "removed": list(args.remove),
            "prediction": result.prediction, "warnings": list(result.warnings), **provenance(params)}))
        stage.complete = result.success
    for group, factor in result.factors.items():
        ci = result.intervals[group]
        shown = f", 95% interval {ci[0]:.3f} to {ci[1]:.3f}" if ci else ", not determined by the data"
        print(f"stiffness factor {group}: {factor:.3f}{shown}")
    print(f"{'flexion_deg':>11} {'force_N':>7} {'published_mm':>12} {'before_mm':>9} {'after_mm':>8}  used")
    for p in result.points:
        print(f"{p['flexion_deg']:>11g} {p['force_N']:>7g} {p['published_mm']:>12.1f} {_fmt(p['before_mm']):>9} "
              f"{_fmt(p.get('after_mm')):>8}  {'yes' if p['used'] else 'no: not reached'}")
    print(f"prediction without {', '.join(args.remove)}:")
    print(f"{'flexion_deg':>11} {'intact_mm':>9} {'deficient_mm':>12} {'increase_mm':>11} {'published_mm':>12}")
    for p in result.prediction:
        print(f"{p['flexion_deg']:>11g} {_fmt(p['intact_mm']):>9} {_fmt(p['deficient_mm']):>12} "
              f"{_fmt(p['increase_mm']):>11} {_fmt(p['published_mm'], 1):>12}")
    for p in result.prediction:
        if p["stopped"] is not None:
            print(f"kneedae: note: the prediction at {p['flexion_deg']:g} deg stopped for {p['stopped']}",
                  file=sys.stderr)
    for warning in result.warnings:
        print(f"warning: {warning}")
    print(f"written: calibration.json, calibrated.toml in {out}")
    if not result.success:
        print(f"kneedae: the least squares did not converge: {result.message}", file=sys.stderr)
    return 0 if result.success else 1


__all__ = ["add_parser", "cmd_calibrate", "cmd_drawer", "cmd_passive"]
