"""A signal that arrives inside a compiled call is the same interruption as anywhere else.

Ctrl-C, SIGTERM and SIGHUP raise ``KeyboardInterrupt`` (:class:`Terminated` for the two others) in the main
thread, wherever Python runs next. Inside a compiled call that runs Python (IPOPT evaluating a design's
criterion through a CasADi ``Callback``), or one that checks for signals itself (CasADi's interrupt check in
IPOPT, a rootfinder, IDAS), the exception is caught there: IPOPT ends the solve with status
``NonIpopt_Exception_Thrown`` and returns as after any other solve (only a CasADi warning says why), other
calls raise a RuntimeError naming ``KeyboardInterrupt``. The command's signal handlers therefore note each
signal here before raising (:func:`note`), as do the callbacks an interruption passes through
(:func:`passing`); a caller of such a call raises a noted one when the call returns, either around it
(:func:`compiled_call`) or after it (:func:`raise_pending`): the run stops as it would anywhere else (exit
130, 143 or 129; no files that look finished; an earlier result kept).
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["Terminated", "clear", "compiled_call", "last", "note", "passing", "raise_pending"]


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


#: Every interruption noted, in order (how many were seen tells :func:`compiled_call` whether one came).
_SEEN: list[KeyboardInterrupt] = []
#: The interruption noted and not yet raised (at most one: the last).
_PENDING: list[KeyboardInterrupt] = []


def note(stop: KeyboardInterrupt) -> KeyboardInterrupt:
    """Keep ``stop`` (what a signal handler is about to raise) until it is raised again; returns it."""
    _SEEN.append(stop)
    _PENDING[:] = [stop]
    return stop


def passing(err: BaseException) -> None:
    """Note ``err`` when it is an interruption passing through a callback that CasADi will catch."""
    if isinstance(err, KeyboardInterrupt) and not (_PENDING and _PENDING[-1] is err):
        note(err)


def last() -> KeyboardInterrupt | None:
    """The last interruption noted, or None."""
    return _SEEN[-1] if _SEEN else None


def clear() -> None:
    """Forget a noted interruption (a command's start and end: one that propagated needs no second raise)."""
    _PENDING.clear()


def raise_pending() -> None:
    """Raise the interruption noted since the last call, if any: after a compiled call that may have caught it."""
    if _PENDING:
        raise _PENDING.pop()


@contextmanager
def compiled_call() -> Iterator[None]:
    """Around a CasADi call (IPOPT, a rootfinder, IDAS): an interruption noted during it, which CasADi caught, is
    raised once the call returns, or in place of the RuntimeError CasADi made of it."""
    before = len(_SEEN)
    try:
        yield
    except RuntimeError as err:
        if len(_SEEN) > before:
            clear()
            raise _SEEN[-1] from None
        if "KeyboardInterrupt" in str(err):
            raise KeyboardInterrupt() from None
        raise
    if len(_SEEN) > before:
        clear()
        raise _SEEN[-1]
