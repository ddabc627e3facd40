"""What a run carries between the solver and its integrator: the :class:`Run` prepared for a march, the
:class:`March` an integrator hands back, the events it located (:class:`Located`) and why it could not go on
(:class:`Failure`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model import InitialState, KneeModel
from ..parameters import Parameters
from ..solution import SolverStats


@dataclass(frozen=True)
class Run:
    """What the base prepares for an integrator's march.

    Attributes
    ----------
    model, params
        The model and the case.
    init : InitialState
        The consistent state at t = 0 (with ``p`` and ``l``, the numeric parameter vector and
        reference lengths).
    grid : (n + 1,) array
        Output times from 0 to ``t_end``.
    dt : float
        The step used (``simulation.dt`` or the solver's ``dt``): a fixed-step method's step, the output
        step of the others.
    steps : (m + 1,) array or None
        A fixed-step method's step grid where the output times (``t_eval``) are not it; None otherwise.
    """

    model: KneeModel
    params: Parameters
    init: InitialState
    grid: np.ndarray
    dt: float
    steps: np.ndarray | None = None

    @property
    def t_end(self) -> float:
        return float(self.grid[-1])


@dataclass(frozen=True)
class Located:
    """A model event an integrator found inside its steps: which (index in ``model.events``), when, value."""

    index: int
    time: float
    value: float
    detail: str | None = None  # overrides the event's own detail (an integrator's diagnosis)


@dataclass(frozen=True)
class Failure:
    """An integrator that could not go on: the last time it reached, the cause, the value, why."""

    time: float
    cause: str
    value: float
    detail: str


@dataclass
class March:
    """What an integrator hands back.

    ``q, s, N, v, a`` hold the states on the grid, one row per output time (``N`` a vector where the model has
    one multiplier, as :attr:`~kneedae.Solution.N`); the first ``rows`` rows are valid (row 0 is the
    initial state). ``event`` or ``failure`` says why it stopped short of the end (at most one).
    """

    rows: int
    q: np.ndarray
    s: np.ndarray
    N: np.ndarray
    v: np.ndarray
    a: np.ndarray
    stats: SolverStats
    event: Located | None = None
    failure: Failure | None = None
    suspect: Failure | None = None  # reached the end, but the integrator's self-check does not trust it
    outputs: np.ndarray | None = None
    load_work: np.ndarray | None = None
    friction_work: np.ndarray | None = None
    damping_work: np.ndarray | None = None
    series: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[Located] = field(default_factory=list)  # the non-terminal events met on the way, in time order
    error_estimate: Any = None  # the run's estimate of its own error (kneedae.solvers.accuracy.ErrorEstimate)
    nodes: np.ndarray | None = None  # an error-controlled march's accepted step nodes (times), where it has them
    #: ``times -> (q, s, N, v, a)`` inside the run on the method's own steps, where its output rows are not its
    #: steps (error-controlled steps, output times ``t_eval``): what :meth:`~kneedae.Solution.evaluate` reads.
    dense: Callable[[np.ndarray], tuple[np.ndarray, ...]] | None = None

    def on_rows(self, keep: np.ndarray) -> March:
        """This march on the output rows ``keep`` of its nodes (a march on more nodes than the grid)."""
        def pick(x):
            return None if x is None else x[keep]
        return dataclasses.replace(self, rows=int(np.searchsorted(keep, self.rows)), q=self.q[keep],
                                   s=self.s[keep], N=self.N[keep], v=self.v[keep], a=self.a[keep],
                                   outputs=pick(self.outputs), load_work=pick(self.load_work),
                                   friction_work=pick(self.friction_work), damping_work=pick(self.damping_work),
                                   series={k: v[keep] for k, v in self.series.items()})
