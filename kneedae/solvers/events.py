"""The one event search every solver runs: which of the model's events occur in each step, from their indicators
at consecutive times (:func:`event_crossings`, :func:`scan_events`), and where inside a step, on the solver's own
dense output (:func:`locate_crossing`: Brent's method, which never leaves the bracket).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..model import Event
from .records import Located

#: A contact force this close to zero (N) is contact without load, not lift-off: a run with no ligament
#: preload (``ligaments.initial_strain = 0``) starts at N = 0 (IDAS's initial state at -7e-12 N) and
#: presses in; only a force that falls from positive to zero, or below -ZERO_FORCE, is a lift-off.
ZERO_FORCE = 1e-6


def lifted_off_at_start(contact_force: float) -> bool:
    """Whether a contact force at t = 0 is a lift-off already: clearly negative (:data:`ZERO_FORCE`), a tension."""
    return contact_force < -ZERO_FORCE


def at_start(event: Event, g0: float) -> bool:
    """Whether a terminal event has happened already at t = 0 (its indicator at or past zero there);
    a lift-off only when N is clearly negative (:func:`lifted_off_at_start`)."""
    if event.cause == "lift-off":
        return lifted_off_at_start(g0)
    return event.direction * g0 >= 0


def event_crossings(events: Sequence[Event], G: np.ndarray) -> np.ndarray:
    """Which events occur in each step, from their indicators ``G`` at consecutive times ((k + 1) x m):
    a (k x m) boolean array, True where the indicator crosses zero in the event's direction in step j
    (from row j to row j + 1). A terminal event occurs where its indicator has reached zero (the run went
    on while it was positive); a non-terminal one where it changes sign (-1: from > 0 to <= 0, +1: from
    < 0 to >= 0), so that an indicator that stays on one side does not occur again."""
    before, after = G[:-1], G[1:]
    out = np.zeros(after.shape, dtype=bool)
    for i, event in enumerate(events):
        sign = event.direction
        if event.cause == "lift-off":  # a crossing from N > 0; from N = 0 (no preload), only N clearly < 0
            out[:, i] = ((before[:, i] > 0) & (after[:, i] <= 0)) | (after[:, i] < -ZERO_FORCE)
        elif event.terminal:
            out[:, i] = sign * after[:, i] >= 0
        else:
            out[:, i] = (sign * before[:, i] < 0) & (sign * after[:, i] >= 0)
    return out


def scan_events(events: Sequence[Event], G: np.ndarray, first: int,
                locate: Callable[[int, list[int]], Located]) -> tuple[list[Located], tuple[int, Located] | None]:
    """The model's events in consecutive steps, the one search every solver runs.

    Parameters
    ----------
    events : sequence of Event
        The model's events, in the order of its indicators.
    G : (k + 1, m) array
        The indicators at the start of step ``first`` and at the end of each of the k steps that follow.
    first : int
        The number of the first step.
    locate : callable
        ``locate(step, indices)``: the earliest of the events ``indices`` inside that step, located on the
        solver's own dense output.

    Returns
    -------
    found : list of Located
        The non-terminal events, each located, up to the first terminal one, in time order.
    terminal : (int, Located) or None
        The first terminal event: its step and where it is.
    """
    crossed = event_crossings(events, G)
    terminal = np.array([e.terminal for e in events], dtype=bool)
    found: list[Located] = []
    for j in np.flatnonzero(np.any(crossed, axis=1)):
        step = first + int(j)
        stop = None
        if np.any(crossed[j] & terminal):
            stop = locate(step, [int(i) for i in np.flatnonzero(crossed[j] & terminal)])
        met = [locate(step, [int(i)]) for i in np.flatnonzero(crossed[j] & ~terminal)]
        found += sorted((e for e in met if stop is None or e.time <= stop.time), key=lambda e: e.time)
        if stop is not None:
            return found, (step, stop)
    return found, None


def locate_crossing(f: Callable[[float], float], a: float, b: float, direction: int) -> float:
    """Where ``f`` crosses zero in [a, b] in ``direction`` (-1: falling, +1: rising), by :func:`crossing`."""
    return crossing(f if direction < 0 else (lambda x: -f(x)), a, b)


def component(f: Callable[[float], np.ndarray], i: int) -> Callable[[float], float]:
    """The ``i``-th entry of a vector function of one variable, as a function."""
    return lambda x: float(f(x)[i])


def crossing(f: Callable[[float], float], a: float, b: float, tol: float = 1e-15, max_iter: int = 100) -> float:
    """Where ``f`` falls to zero in [a, b], given f(a) > 0 >= f(b), by :func:`scipy.optimize.brentq` (to a relative
    ``tol`` of b, at most ``max_iter`` iterations; it never leaves the bracket). Where the ends do not bracket a
    fall (the dense output keeping the sign the nodes lost), the step's end if f(b) >= 0, its start if f(a) <= 0."""
    from scipy.optimize import brentq  # imported when an event is located, not when kneedae is

    fa, fb = f(a), f(b)
    if fb >= 0 or fa <= 0:
        return b if fb >= 0 else a
    if fb == 0:
        return b
    xtol = tol * max(abs(b), 1e-300)
    root = brentq(f, a, b, xtol=xtol, rtol=4 * np.finfo(float).eps, maxiter=max_iter, full_output=True,
                  disp=False)[0]
    return float(root)
