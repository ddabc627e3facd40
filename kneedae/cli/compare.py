"""``kneedae compare``: every method against a tight reference."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .common import (
    _comma_list,
    _command,
    _default,
    _figure_name,
    _float_list,
    _format_option,
    _in_every_format,
    _load,
    _out_dir,
    _out_option,
    _positive_float,
    _shown,
    _staging,
    _writing,
)


def _compare_parser(sub: Any) -> None:
    cmp_ = _command(sub, "compare", cmd_compare)
    cmp_.add_argument("--t-end", type=_positive_float, metavar="T",
                      help=f"end time in s, for a long horizon; sets simulation.t_end (default "
                           f"{_default('simulation.t_end'):g})")
    cmp_.add_argument("--methods", type=_comma_list("method names"), metavar="NAME,NAME,...",
                      help="method families to measure (default all: newmark, newmark-linearised, "
                           "generalized-alpha, hht, idas)")
    from ..compare import CONTROLLED_RTOLS, DEFAULT_RTOLS, DEFAULT_STEPS

    cmp_.add_argument("--steps", type=_float_list, metavar="H,H,...",
                      help="step sizes of the one-step methods, each a whole multiple of the finest "
                           f"(default {_shown(DEFAULT_STEPS)})")
    cmp_.add_argument("--rtols", type=_float_list, metavar="R,R,...",
                      help="relative tolerances of every error-controlled row, IDAS's and the one-step "
                           f"methods', atol = rtol/100 (default {_shown(DEFAULT_RTOLS)} for IDAS, "
                           f"{_shown(CONTROLLED_RTOLS)} for the one-step methods)")
    _out_option(cmp_)
    _format_option(cmp_)


def cmd_compare(args: argparse.Namespace) -> int:
    from ..compare import (
        DEFAULT_RTOLS,
        DEFAULT_STEPS,
        DEFAULT_VARIANTS,
        check_settings,
        compare,
        variants_of,
        write_csv,
    )
    from ..plots import plot_work_precision

    params, _ = _load(args)
    steps, rtols = args.steps or DEFAULT_STEPS, args.rtols  # no --rtols: each family's default tolerances
    check_settings(steps, rtols or DEFAULT_RTOLS)
    variants = variants_of(args.methods) if args.methods else DEFAULT_VARIANTS
    out = _out_dir(args.out)
    figure = _figure_name(COMPARE_FILES[1], args.fmt)
    with _writing(_staging(out, _in_every_format(COMPARE_FILES), "compare.csv")) as stage:
        result = compare(params, steps=steps, rtols=rtols, variants=variants)
        write_csv(result, stage.folder / COMPARE_FILES[0])
        plot_work_precision(result.rows, stage.folder / figure, params)
    _report_comparison(result)
    print(f"wrote {out / COMPARE_FILES[0]}, {out / figure}")
    return 0


def _report_comparison(result: Any) -> None:
    print(result.table())
    print(f"reference: {result.reference}")
    check = result.reference_check
    if check:
        print(f"reference check against Richardson-extrapolated Newmark (h = {check['richardson_steps']}): "
              f"flexion {check['max_flexion_gap_deg']:.2e} deg, forces {check['max_force_gap_N']:.2e} N")
    for row in result.rows:
        if "failure" in row:
            print(f"{row['label']} {row['setting']} failed: {row['failure']}", file=sys.stderr)
    for label, orders in result.orders.items():
        unit = "slope of log error against log rtol" if label.startswith("idas") or "error-controlled" in label else \
            "slope of log error against log h"
        text = ", ".join(f"{name} {'n/a' if value is None else f'{value:.2f}'}" for name, value in orders.items())
        print(f"observed order, {label}: {text} ({unit})")


COMPARE_FILES = ("compare.csv", "work_precision.png")
