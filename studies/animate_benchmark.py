"""Benchmark: how long ``kneedae animate`` takes to render the default run's animation.

Usage: ``python studies/animate_benchmark.py [--repeat N]``. Simulates the paper's default case (0.2 s) once,
saves it as ``kneedae simulate --out`` does, then renders its animation at the defaults (25 fps, speed 0.05:
101 frames, GIF through Pillow) ``--repeat`` times in this process, and prints the frames, the median, least
and largest wall time of a render (loading the results, building the figure, drawing every frame and writing
the GIF), and the GIF's size. A render in a new process adds Python's and matplotlib's start (about 1 s here).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import kneedae as kd
from kneedae.plots.animation import DEFAULT_FPS, DEFAULT_SPEED, frame_count, load_recording, write_animation


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="renders timed (default 5)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        kd.simulate().save(folder)
        times = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            path = write_animation(load_recording(folder), folder / "animation.gif")
            times.append(time.perf_counter() - start)
        size = path.stat().st_size
    frames = frame_count(0.2, DEFAULT_FPS, DEFAULT_SPEED)
    print(f"default run (0.2 s) at {DEFAULT_FPS:g} fps, speed {DEFAULT_SPEED:g}: {frames} frames, GIF of "
          f"{size / 1e6:.2f} MB")
    print(f"render: median {statistics.median(times):.2f} s, min {min(times):.2f} s, max {max(times):.2f} s "
          f"over {args.repeat} renders ({frames / statistics.median(times):.0f} frames/s)")


if __name__ == "__main__":
    main()
