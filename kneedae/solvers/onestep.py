"""What the one-step methods share: their options (:class:`SteppingSettings`), their statistics
(:class:`SteppingStats`), and the base of their two :class:`~kneedae.solvers.loop.Method` s (fixed steps,
:mod:`kneedae.solvers.fixed`; error-controlled ones, :mod:`kneedae.solvers.controlled`): an event located and
valued on the state inside a step, each method's own dense output.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import codegen
from ..errors import OptionError, offered, option, step_option
from ..schema import DEFAULT_ATOL
from ..solution import SolverStats
from .base import Settings
from .blocks import parts
from .loop import Method, Window
from .records import Located, Run

if TYPE_CHECKING:
    from .stepping import SteppingSolver

@dataclass(frozen=True)
class SteppingSettings(Settings):
    """Options of the one-step methods.

    Attributes
    ----------
    dt : float or None
        Step size (s): the fixed step, or with ``rtol`` the output step; None: ``simulation.dt``.
    compiled : bool or None
        See :class:`~kneedae.solvers.base.Settings`.
    abstol : float, default 1e-14
        Newton tolerance on the scaled residual (m, rad).
    max_iter : int, default 30
        Newton iterations before a step counts as failed.
    max_halvings : int, default 6
        How many times a failed step is split in two before the run gives up.
    chunk : int, default 1000
        Steps marched between two checks for events.
    rtol : float or None, default None
        Error-controlled steps (:mod:`kneedae.solvers.adaptive`): the relative tolerance on the local
        error in the pose, in [1e-14, 1). None: fixed steps of ``dt``. With it, ``dt`` (or ``simulation.dt``)
        is the output step only, as for IDAS and ``kneedae simulate --rtol R --dt H``.
    atol : float or None, default None
        The absolute tolerance with ``rtol`` (m, rad); None: 1e-10, as IDAS's.
    max_step : float or None, default None
        The largest step error control may take (s); None: no bound but the horizon.
    error_estimate : bool, default True
        A fixed-step run estimates its own error (:mod:`kneedae.solvers.accuracy`: the run again at twice and
        four times the step, about 0.9x the run's cost) and is ``suspect`` beyond its limits. False skips it
        (``error_estimate`` null in summary.json): for a sweep of many cases at a step already checked on
        representative ones, where it is most of a case's cost; the self-check of the contact force stays.
    """

    abstol: float = 1e-14
    max_iter: int = 30
    max_halvings: int = 6
    chunk: int = codegen.SIZES[0]
    rtol: float | None = None
    atol: float | None = None
    max_step: float | None = None
    error_estimate: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.error_estimate, bool):
            raise OptionError(f"error_estimate = {self.error_estimate!r}: expected true or false")
        if self.rtol is not None:
            self.tolerance("rtol")
        if self.atol is not None:
            self.tolerance("atol")  # its range first: a value out of it is named as such, with or without rtol
            if self.rtol is None:
                raise OptionError(f"{option('atol', repr(self.atol))} without {option('rtol')}: the tolerances ask "
                                  f"for error-controlled steps; give {option('rtol')} too (or "
                                  f"{option('dt') if offered('--dt') else step_option()} for a fixed step)")
        if self.max_step is not None:
            self.positive("max_step")

        self.positive("abstol", below=1.0)
        self.positive("max_iter", integer=True)
        self.positive("chunk", integer=True)
        if not (isinstance(self.max_halvings, int) and self.max_halvings >= 0):
            self.positive("max_halvings", integer=True)

    @property
    def absolute_tolerance(self) -> float:
        """The absolute tolerance error control runs with: ``atol``, or :data:`~kneedae.schema.DEFAULT_ATOL`."""
        return self.atol if self.atol is not None else DEFAULT_ATOL

    @property
    def adaptive(self) -> bool:
        """Whether the steps are error-controlled (``rtol`` given)."""
        return self.rtol is not None


@dataclass(frozen=True)
class SteppingStats(SolverStats):
    """Statistics of a one-step march.

    Attributes
    ----------
    steps : int
        Grid steps done.
    chunks : int
        Marches between event checks.
    step_retries : int
        Steps split in two after a failed Newton solve (each split counts once).
    steps_redone : int
        Grid steps whose first solve failed.
    max_newton_residual : float
        Largest scaled residual (m, rad) of an accepted step (NaN for a single linearisation).
    period_2h_amplitude : float
        Largest amplitude (N) of an oscillation of the contact force that alternates in sign every step
        (:func:`~kneedae.solvers.selfcheck.period_2h_amplitude`, away from the end of the pulse), the quantity of
        the self-check (:func:`~kneedae.solvers.selfcheck.self_check`).
    rejected_steps : int
        Error-controlled steps: attempts rejected by the error test or by Newton (``steps`` counts the
        accepted ones).
    smallest_step, largest_step : float
        Error-controlled steps: the smallest and largest accepted step (s); NaN for fixed steps.
    """

    chunks: int = 0
    step_retries: int = 0
    steps_redone: int = 0
    max_newton_residual: float = math.nan
    period_2h_amplitude: float = 0.0
    rejected_steps: int = 0
    smallest_step: float = math.nan
    largest_step: float = math.nan



class OneStepMethod(Method):
    """What the one-step methods' :class:`~kneedae.solvers.loop.Method` s share: an event's location and value
    on the state inside a step (:meth:`_inside`, each method's own dense output), and the method's diagnosis of
    a terminal event (:meth:`SteppingSolver.explain`)."""

    solver: SteppingSolver
    run: Run

    def _ends(self, window: Window, k: int) -> tuple[float, float, list[np.ndarray]]:
        """The window's step k: its start, its length and ``(q, s, N, v, a)`` at both ends."""
        t0, t1, x0, x1 = window.step(k)
        sizes = self.run.model.sizes
        return t0, t1 - t0, [np.asarray(x) for x in (*parts(x0, sizes), *parts(x1, sizes))]

    @abstractmethod
    def _inside(self, ends: list[np.ndarray], tau: float, h: float, t0: float) -> Sequence[Any]:
        """``(q, s, N, v)`` at ``t0 + tau`` inside a step of ``h`` between the states ``ends``."""

    def located(self, window: Window, k: int, index: int, tau: float) -> Located:
        t0, h, ends = self._ends(window, k)
        q, s, N, v = (np.array(x).ravel() for x in self._inside(ends, tau, h, t0)[:4])
        value = self.solver.quantity(self.run, index, q, s, N, v, t0 + tau)
        detail = self.solver.explain(self.run, window.x, k + 1, index) if self.events[index].terminal else None
        return Located(index, t0 + tau, value, detail)

    def at_start(self, index: int) -> Located:
        init = self.run.init
        return Located(index, 0.0, self.solver.quantity(self.run, index, init.q, init.s, init.N, init.v, 0.0))

