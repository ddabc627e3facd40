"""Interruptions (Ctrl-C, SIGTERM, SIGHUP) and the CasADi calls they may arrive in.

A signal raises its exception in the main thread wherever Python runs, which inside a CasADi call is a Python
callback (the design's objective under IPOPT) or CasADi's own check for Ctrl-C. CasADi then catches it: IPOPT
ends with ``NonIpopt_Exception_Thrown`` or ``User_Requested_Stop`` as if it had merely failed, other calls
raise a RuntimeError naming ``KeyboardInterrupt``. :func:`compiled_call` puts the interruption back: what
arrived during the call is raised once it returns, so that a command stops there as anywhere else.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

#: The interruptions seen, in order (a signal's number; SIGINT for a KeyboardInterrupt seen in a callback).
_SEEN: list[int] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread so that a run stops wherever Ctrl-C would stop it."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def status(self) -> int:
        return 128 + self.signum


def seen(signum: int) -> None:
    """Record an interruption (a signal handler, or a callback that a KeyboardInterrupt passes through)."""
    _SEEN.append(int(signum))


def passing(err: BaseException) -> None:
    """Record ``err`` when it is an interruption passing through a callback that CasADi will catch."""
    if isinstance(err, Terminated):
        seen(err.signum)
    elif isinstance(err, KeyboardInterrupt):
        seen(signal.SIGINT)


def last() -> KeyboardInterrupt | None:
    """The exception of the last interruption seen, or None."""
    if not _SEEN:
        return None
    return KeyboardInterrupt() if _SEEN[-1] == signal.SIGINT else Terminated(_SEEN[-1])


@contextmanager
def compiled_call() -> Iterator[None]:
    """Around a CasADi call (IPOPT, a rootfinder, IDAS): an interruption that arrived during it and that CasADi
    caught is raised once the call returns, or in place of the RuntimeError CasADi made of it."""
    before = len(_SEEN)
    try:
        yield
    except RuntimeError as err:
        if len(_SEEN) > before:
            raise last() from None  # type: ignore[misc]
        if "KeyboardInterrupt" in str(err):
            raise KeyboardInterrupt() from None
        raise
    if len(_SEEN) > before:
        raise last()  # type: ignore[misc]
