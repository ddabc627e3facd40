"""``kneedae show``: the model's geometry."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .common import (
    _command,
    _figure_name,
    _format_option,
    _in_every_format,
    _load,
    _out_dir,
    _out_option,
    _staging,
    _writing,
)


def _show_parser(sub: Any) -> None:
    show = _command(sub, "show", cmd_show)
    _out_option(show)
    _format_option(show)


def cmd_show(args: argparse.Namespace) -> int:
    from ..plots import plot_geometry
    from ..plots.geometry import pose_summary, rest_warning

    params, _ = _load(args)
    out = _out_dir(args.out)
    figure = _figure_name("geometry.png", args.fmt)
    with _writing(_staging(out, _in_every_format(("geometry.png",)), figure)) as stage:
        plot_geometry(params, stage.folder / figure)
    print("\n".join(pose_summary(params)))
    print(f"wrote {out / figure}{stage.note}")
    warning = rest_warning(params)
    if warning is not None:
        print(f"kneedae: show: {warning}", file=sys.stderr)
    return 0
