"""What every worker process of the package's process pools (a sweep's chunks, a fit's starts and walkers)
does first: end when the process that started it ends, however it ends."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time

#: prctl(2) option: the signal this process gets when its parent (the thread that spawned it) ends.
_PR_SET_PDEATHSIG = 1
#: Seconds between a worker's checks that its parent is still there (the portable fallback).
WATCH_PERIOD = 1.0


def end_with_parent(parent: int) -> None:
    """End this process when ``parent`` ends, however (kill -9 too): else a worker waits on its job queue
    for ever, and keeps multiprocessing's resource tracker alive with it."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            # Sent when the thread that spawned this process ends (a sweep's or a fit's, which outlives its pool).
            ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # gone before the signal was asked for: none will come
        os._exit(1)
    threading.Thread(target=watch_parent, args=(parent,), name="kneedae-watch-parent", daemon=True).start()


def watch_parent(parent: int) -> None:
    """The fallback where there is no parent-death signal (or it failed): the parent's going, polled."""
    while os.getppid() == parent:
        time.sleep(WATCH_PERIOD)
    os._exit(1)
