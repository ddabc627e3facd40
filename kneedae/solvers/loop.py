"""The run loop every integrator shares, and the interface a method implements for it.

The shape of SciPy's ``solve_ivp`` and diffrax's ``diffeqsolve``: :func:`run_loop` drives a :class:`Method`
from its start to the end of the run, through the model's discontinuities, and owns what is the same for
every method:

- the stops: each discontinuity the model declares (:meth:`KneeModel.discontinuities`: the end of the
  pulse, a rectangular pulse's jump, a tabulated load's rows), where the method lands (:meth:`Method.stops`)
  and, where it says so, starts again (:meth:`Method.restart`);
- the events: a terminal one already at the start, then after each piece of steps the one search
  (:func:`~kneedae.solvers.events.scan_events`) over the new steps only, each event located on the method's
  own dense output (:meth:`Method.probe`) by Brent's method;
- failure handling: the first failure a method reports ends the run after the events in the steps it did
  make (an event before it is what stopped the run);
- the output rows a stopped run keeps (:func:`output_rows`).

A method is its advance (a piece of accepted steps towards a stop, with the event indicators at each new
node), its dense output inside a step, and what it makes of the nodes in the end (sampled at the output
times, with its own statistics and self-checks). The fixed-step and error-controlled one-step methods
(:mod:`kneedae.solvers.stepping`) and IDAS (:mod:`kneedae.solvers.idas`) are three such methods; a test
drives the loop with a dummy one (``tests/solvers/test_run_loop.py``).
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .. import interrupts
from ..model import Event
from .events import at_start, component, locate_crossing, scan_events
from .records import Failure, Located

#: Calls of a method in a row that add no node before the loop stops it (its own checks stop it long before).
MAX_IDLE = 10_000
#: Nodes before a piece's new ones that the event search keeps besides the step's start (a method's diagnosis
#: of an event, :meth:`Method.located`, may read the two nodes before the step's end).
EVENT_CONTEXT = 2


@dataclass(frozen=True)
class Stop:
    """A time the method steps to exactly (a discontinuity of the model, where the method lands) and whether
    it starts again there."""

    time: float
    restart: bool


@dataclass
class Piece:
    """What one :meth:`Method.advance` made: its new accepted nodes (their times, states and the model's event
    indicators there, one row each; none when it failed at once) and its failure, if it could not go on."""

    t: np.ndarray
    x: np.ndarray
    g: np.ndarray
    failure: Failure | None = None


@dataclass
class Window:
    """The last nodes the loop holds for the event search: the global number of row 0, times, states and
    event indicators (one row a node)."""

    first: int
    t: np.ndarray
    x: np.ndarray
    g: np.ndarray

    def step(self, k: int) -> tuple[float, float, np.ndarray, np.ndarray]:
        """Row-local step ``k``: its start and end times and the states there."""
        return float(self.t[k]), float(self.t[k + 1]), self.x[k], self.x[k + 1]


@dataclass
class Outcome:
    """How the loop ended.

    Attributes
    ----------
    nodes : int
        The nodes reached, node 0 the start; after a terminal event, up to the end of the step holding it.
    event : Located or None
        The terminal event that stopped the run.
    failure : Failure or None
        The method's failure that stopped it (never both).
    met : list of Located
        The non-terminal events on the way, in time order.
    """

    nodes: int
    event: Located | None = None
    failure: Failure | None = None
    met: list[Located] = field(default_factory=list)


class Method(ABC):
    """An integrator as :func:`run_loop` drives it: one object per run, holding the run's state."""

    #: The model's events, in the order of the indicators.
    events: Sequence[Event]

    @abstractmethod
    def start(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The first node: its time, state and event indicators."""

    @abstractmethod
    def stops(self) -> list[Stop]:
        """Where this method lands inside the run (the model's discontinuities, as it steps to them), in order."""

    @abstractmethod
    def reached(self, t_stop: float) -> bool:
        """Whether the method's last node is at ``t_stop`` (nothing left to step before it)."""

    @abstractmethod
    def advance(self, t_stop: float) -> Piece:
        """Accepted steps from the last node towards ``t_stop``, not past it."""

    @abstractmethod
    def restart(self, t: float) -> np.ndarray | None:
        """Start again at the stop ``t`` (the last node): the state the method goes on from, which replaces the
        node's for the event search, or None where the node's state stays."""

    @abstractmethod
    def probe(self, window: Window, k: int) -> Callable[[float], np.ndarray]:
        """The event indicators inside the window's step ``k`` on the method's dense output, as a function of
        the time from the step's start."""

    @abstractmethod
    def located(self, window: Window, k: int, index: int, tau: float) -> Located:
        """Event ``index`` at ``tau`` inside the window's step ``k``: its time, its quantity's value there and
        the method's diagnosis, if any."""

    @abstractmethod
    def at_start(self, index: int) -> Located:
        """Terminal event ``index``, whose indicator is already at or past zero at the start."""


def run_loop(method: Method, t_end: float) -> Outcome:
    """Drive ``method`` from its start to ``t_end`` through its stops, with the events and failures it meets."""
    events = method.events
    t0, x0, g0 = method.start()
    for index, event in enumerate(events):
        if event.terminal and at_start(event, float(g0[index])):
            return Outcome(1, event=method.at_start(index))
    window = Window(0, np.array([t0]), np.asarray(x0)[None, :], np.asarray(g0)[None, :])
    nodes, met, idle = 1, list[Located](), 0
    for stop in [*method.stops(), Stop(t_end, False)]:
        while not method.reached(stop.time):
            piece = method.advance(stop.time)
            interrupts.raise_pending()  # a signal that a compiled call (a rootfinder, IDAS) caught stops the run here
            idle = 0 if len(piece.t) else idle + 1
            if idle > MAX_IDLE and piece.failure is None:  # a method that neither steps nor says why
                t_last = float(window.t[-1])
                piece.failure = Failure(t_last, "no-progress", float(idle),
                                        f"the method made no step in {idle} calls in a row from t = {t_last:.6g} s "
                                        "(the calls in value) without a failure of its own")
            if len(piece.t):
                window = Window(window.first, *(np.concatenate([old, new]) for old, new in
                                                ((window.t, piece.t), (window.x, piece.x), (window.g, piece.g))))
                k0 = nodes - 1 - window.first  # the row-local first new step (from the last old node)
                nodes += len(piece.t)
                found, terminal = scan_events(events, window.g[k0:], k0, functools.partial(_locate, method, window))
                met += found
                if terminal is not None:
                    step, stopped_by = terminal
                    return Outcome(window.first + step + 2, event=stopped_by, met=met)
                keep = min(EVENT_CONTEXT + 1, len(window.t))
                window = Window(nodes - keep, window.t[-keep:], window.x[-keep:], window.g[-keep:])
            if piece.failure is not None:
                return Outcome(nodes, failure=piece.failure, met=met)
        if stop.restart and stop.time < t_end:
            x = method.restart(stop.time)
            if x is not None:
                window.x = window.x.copy()
                window.x[-1] = x
    return Outcome(nodes, met=met)


def _locate(method: Method, window: Window, k: int, indices: list[int]) -> Located:
    """The earliest of the events ``indices`` inside the window's step ``k``, on the method's dense output."""
    t0, t1, _, _ = window.step(k)
    at = method.probe(window, k)
    events = method.events
    tau, index = min((locate_crossing(component(at, i), 0.0, t1 - t0, events[i].direction), i) for i in indices)
    return method.located(window, k, index, tau)


def output_rows(times: np.ndarray, end: float, stopped_by_event: bool) -> int:
    """The output times a run that reached ``end`` keeps: those up to it, or before it where an event stopped the
    run there (its own row is the event's), and at least the start."""
    return max(int(np.searchsorted(times, end, side="left" if stopped_by_event else "right")), 1)
