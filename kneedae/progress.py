"""One progress meter for every long command (studies, sweeps, fits).

On a terminal it redraws one line: ``label [#####.....] 340/1000 cases  41.2 cases/s  12 s left``,
at most every ``interval`` seconds. When the stream is not a terminal (a log file, a pipe, a CI
job) it draws nothing while running and writes one final line, so logs are not filled with
redraws; :meth:`Progress.note` writes a line there at once (a chain's diagnostics after each block).

A meter whose total is a most (``at_most``: a chain that stops once it has mixed) says so:
``posterior [###.......] 300 of at most 4000 steps  12.1 steps/s  at most 306 s left  R-hat ...``.
"""

from __future__ import annotations

import shutil
import sys
import time
from typing import Any, TextIO


def on_a_terminal(stream: Any) -> bool:
    """Whether ``stream`` is a terminal, where a person watches the work (not a log, a pipe or a CI job)."""
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())

class Progress:
    """A progress meter for ``total`` items of ``unit`` (``case``, ``run``), labelled ``label``.

    Parameters
    ----------
    total : int
        Items in all.
    label : str
        What is running (``sweep``, ``friction``).
    unit : str, default "run"
        The items' name, singular; a rate is shown as ``unit/s``.
    done : int, default 0
        Items already done before this meter started (a resumed sweep): counted, not in the rate.
    stream : text stream, optional
        Default ``sys.stderr``.
    interactive : bool, optional
        Redraw as it goes; default: whether the stream is a terminal.
    interval : float, default 0.2
        Least time between two redraws (s).
    at_most : bool, default False
        ``total`` is the most that may be done (the work may end sooner): shown as ``of at most``, and the
        time left as ``at most``.
    """

    def __init__(self, total: int, label: str, unit: str = "run", done: int = 0, stream: TextIO | None = None,
                 interactive: bool | None = None, interval: float = 0.2, width: int = 30, at_most: bool = False):
        self.total, self.label, self.unit = max(total, 1), label, unit
        self.at_most = at_most
        #: Words shown after the counts and times (what the work knows of itself as it goes).
        self.status = ""
        self.done = self.start_done = done
        self.stream = stream if stream is not None else sys.stderr
        if interactive is None:
            interactive = on_a_terminal(self.stream)
        self.interactive, self.interval, self.width = interactive, interval, width
        self.start = self.last = time.perf_counter()
        self.closed = False
        self._drawn = 0
        if self.interactive:
            self._draw()

    def line(self) -> str:
        """The meter's text as it stands."""
        elapsed = time.perf_counter() - self.start
        filled = int(self.width * min(self.done, self.total) / self.total)
        rate = (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0
        if rate > 0 and self.done < self.total and not self.closed:
            left = f"{'at most ' if self.at_most else ''}{(self.total - self.done) / rate:.0f} s left"
        else:
            left = f"{elapsed:.1f} s"
        count = f"{self.done} of at most {self.total}" if self.at_most else f"{self.done}/{self.total}"
        return (f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {count} "
                f"{self.unit}{'s' if self.total != 1 else ''}  {rate:.1f} {self.unit}s/s  {left}"
                + (f"  {self.status}" if self.status else ""))

    def note(self, status: str) -> None:
        """Set the words after the counts and write the whole line at once (flushed), to stay: on a terminal
        above the redrawn one (which is cut to the terminal's width)."""
        self.status = status
        if self.closed:
            return
        if self.interactive:
            self.stream.write("\r" + " " * self._drawn + "\r" + self.line() + "\n")
            self._drawn = 0
            self.last = time.perf_counter()
            self._draw()
        else:
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def _draw(self) -> None:
        text = self.line()[:shutil.get_terminal_size().columns - 3]  # a wrapped line would not be redrawn
        self.stream.write("\r" + text.ljust(self._drawn) + "  ")  # over a longer line drawn before
        self._drawn = len(text)
        self.stream.flush()

    def advance(self, n: int = 1) -> None:
        """``n`` more items done."""
        self.done += n
        now = time.perf_counter()
        if self.interactive and now - self.last >= self.interval:
            self.last = now
            self._draw()
        if self.done >= self.total:
            self.close()

    def close(self) -> None:
        """End the meter: the final line (on a terminal, the last redraw and a newline)."""
        if self.closed:
            return
        self.closed = True
        if self.interactive:  # the whole line, to stay (the redraws are cut to the terminal's width)
            self.stream.write("\r" + " " * self._drawn + "\r" + self.line() + "\n")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
