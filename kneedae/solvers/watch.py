"""A one-step run watched as it goes: progress on a terminal once it has taken a few seconds, and a
budget of step retries that ends a run that stalls.

A step that does not converge is halved, recursively (``max_halvings``); a run where nearly every step
needs it (stiff friction, mu = 0.3 with v_eps = 1e-5 m/s: 1528 retries in its first 1400 steps) goes
on for minutes without a word. The budget allows :data:`RETRIES_PER_STEP` retries for every step
marched, plus :data:`RETRY_ALLOWANCE`; beyond it the run stops with cause ``stall``, one line naming
the retries and what to try. The count is of steps, never of seconds, so the same run always stops at
the same place.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from ..progress import Progress
from .records import Failure

#: Retries a run may spend per step marched (plus the allowance) before it counts as stalled.
RETRIES_PER_STEP = 4
#: Retries any run may spend, whatever its length (a hard stretch at the start of a short run).
RETRY_ALLOWANCE = 5000
#: Seconds before a run shows its progress (on a terminal only: never in a log or a pipe).
SHOW_AFTER = 3.0


class RunWatch:
    """Progress and the retry budget of one march of ``n_steps`` steps on ``grid``."""

    def __init__(self, grid: object, n_steps: int, stream: TextIO | None = None):
        self.grid, self.n_steps = grid, n_steps
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty and isatty())
        self.start = time.perf_counter()
        self.bar: Progress | None = None

    def tick(self, done: int, retries: int) -> Failure | None:
        """After ``done`` steps and ``retries`` retries: draw the progress; the stall, if the budget is spent."""
        if self.terminal and self.bar is None and time.perf_counter() - self.start > SHOW_AFTER:
            self.bar = Progress(self.n_steps, "simulate", unit="step", stream=self.stream, interactive=True)
        if self.bar is not None and not self.bar.closed:
            self.bar.advance(done - self.bar.done)
        budget = RETRIES_PER_STEP * done + RETRY_ALLOWANCE
        if retries <= budget:
            return None
        self.close()
        t = float(self.grid[done])  # type: ignore[index]
        return Failure(t, "stall", float(retries),
                       f"{retries} step retries (halvings) in {done} steps, beyond the budget of "
                       f"{RETRIES_PER_STEP} a step and {RETRY_ALLOWANCE}: the run stalls on steps it cannot take; "
                       "a smaller step (--dt), a larger friction.slip_velocity, or --method idas")

    def close(self) -> None:
        """End the progress line (if one was drawn)."""
        if self.bar is not None:
            self.bar.close()
