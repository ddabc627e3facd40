"""A signal that arrives inside a compiled call is the same interruption as anywhere else.

Ctrl-C, SIGTERM and SIGHUP raise ``KeyboardInterrupt`` (:class:`Terminated` for the two others) in the main
thread, wherever Python runs next. Inside a compiled call that runs Python (IPOPT evaluating a design's
criterion through a CasADi ``Callback``), or one that checks for signals itself (CasADi's interrupt check in
IPOPT, a rootfinder, IDAS), the exception is caught there: IPOPT ends the solve with status
``NonIpopt_Exception_Thrown`` and returns as after any other solve (only a CasADi warning says why). The
command's signal handlers therefore note each signal here before raising (:func:`note`), and every caller of
such a call raises a noted one when the call returns (:func:`raise_pending`): the run stops as it would
anywhere else (exit 130, 143 or 129; no files that look finished; an earlier result kept).
"""

from __future__ import annotations

import signal

__all__ = ["Terminated", "clear", "note", "raise_pending"]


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


#: The interruption noted and not yet raised (at most one: the last).
_PENDING: list[KeyboardInterrupt] = []


def note(stop: KeyboardInterrupt) -> KeyboardInterrupt:
    """Keep ``stop`` (what a signal handler is about to raise) until :func:`raise_pending`; returns it."""
    _PENDING[:] = [stop]
    return stop


def clear() -> None:
    """Forget a noted interruption (a command's start and end: one that propagated needs no second raise)."""
    _PENDING.clear()


def raise_pending() -> None:
    """Raise the interruption noted since the last call, if any: after a compiled call that may have caught it."""
    if _PENDING:
        raise _PENDING.pop()
