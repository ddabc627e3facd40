"""A one-step run watched as it goes: progress on a terminal once it has taken a few seconds.

A run where nearly every step is halved (stiff friction, mu = 0.3 with v_eps = 1e-5 m/s: 1528 retries in its
first 1400 steps) would go on for minutes without a word; the budget that ends such a run is the step
control's (:class:`~kneedae.solvers.control.Halving`).
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from ..progress import Progress, on_a_terminal

#: Seconds before a run shows its progress (on a terminal only: never in a log or a pipe).
SHOW_AFTER = 3.0


class RunWatch:
    """The progress of one march of ``n_steps`` steps on ``grid``."""

    def __init__(self, grid: object, n_steps: int, stream: TextIO | None = None):
        self.grid, self.n_steps = grid, n_steps
        self.stream = stream if stream is not None else sys.stderr
        self.terminal = on_a_terminal(self.stream)
        self.start = time.perf_counter()
        self.bar: Progress | None = None

    def tick(self, done: int) -> None:
        """After ``done`` steps: draw the progress (on a terminal, once the run has taken :data:`SHOW_AFTER`)."""
        if self.terminal and self.bar is None and time.perf_counter() - self.start > SHOW_AFTER:
            self.bar = Progress(self.n_steps, "simulate", unit="step", stream=self.stream, interactive=True)
        if self.bar is not None and not self.bar.closed:
            self.bar.advance(done - self.bar.done)

    def close(self) -> None:
        """End the progress line (if one was drawn)."""
        if self.bar is not None:
            self.bar.close()
