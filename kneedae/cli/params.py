"""``kneedae params``: the parameter catalogue."""

from __future__ import annotations

import argparse
from typing import Any

from .common import UserError, _command


def _params_parser(sub: Any) -> None:
    params = _command(sub, "params", cmd_params, case=False)
    params.add_argument("pattern", nargs="?", default="", metavar="PATTERN",
                        help="a section (patella: its every key), part of a key or a shell pattern, e.g. "
                             "friction or 'ligaments.*.stiffness' (default: every key)")


def cmd_params(args: argparse.Namespace) -> int:
    from ..catalogue import every_key, params, table
    from ..schema import did_you_mean

    rows = params(args.pattern)
    if not rows:
        raise UserError(f"no parameter key matches {args.pattern!r}{did_you_mean(args.pattern, every_key())} "
                        "(kneedae params with no pattern lists them all)")
    for line in table(rows):
        print(line)
    if any(r.key.startswith("ligaments.") and r.key.endswith(".stiffness") for r in rows):
        from ..catalogue import literature_stiffness, literature_table

        print()
        print("the ligaments' stiffness in the literature's units, the slope of the force at the paper preset's "
              "initial pose (a quadratic ligament stiffens as it stretches):")
        for line in literature_table(literature_stiffness()):
            print(line)
    return 0
