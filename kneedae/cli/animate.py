"""``kneedae animate``: a written run as an animation."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .common import UserError, _command, _positive_float


def _animate_parser(sub: Any) -> None:
    from ..style import ANIMATION_FPS as DEFAULT_FPS
    from ..style import ANIMATION_SPEED as DEFAULT_SPEED

    anim = _command(sub, "animate", cmd_animate, case=False)
    anim.add_argument("results", metavar="RESULTS_DIR", help="a folder written by kneedae simulate --out")
    anim.add_argument("--fps", type=_positive_float, default=DEFAULT_FPS, metavar="N",
                      help=f"frames per second of the video (default {DEFAULT_FPS:g})")
    anim.add_argument("--speed", type=_positive_float, default=DEFAULT_SPEED, metavar="X",
                      help=f"simulated seconds per second of video (default {DEFAULT_SPEED:g}: "
                           f"{1 / DEFAULT_SPEED:g} times slower than real time)")
    anim.add_argument("--out", metavar="FILE.gif|FILE.mp4",
                      help="the file to write (default RESULTS_DIR/animation.mp4 when ffmpeg is on PATH, "
                           "else RESULTS_DIR/animation.gif)")


def _animate(results: Path, out: str | None, fps: float | None, speed: float | None) -> Path:
    from ..plots.animation import (
        DEFAULT_FPS,
        DEFAULT_SPEED,
        default_output,
        load_recording,
        write_animation,
        writer_note,
    )

    recording = load_recording(results)
    target = Path(out) if out is not None else default_output(results)
    print(writer_note(target), flush=True)
    try:
        path = write_animation(recording, target, fps or DEFAULT_FPS, speed or DEFAULT_SPEED, progress=True)
    except OSError as err:
        raise UserError(f"cannot write --out {str(target)!r}: {err.strerror or err}") from None
    print(f"wrote {path}")
    return path


def cmd_animate(args: argparse.Namespace) -> int:
    _animate(Path(args.results), args.out, args.fps, args.speed)
    return 0
