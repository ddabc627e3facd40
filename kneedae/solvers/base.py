"""The run every solver shares, and the interface an integrator implements.

A :class:`Solver` owns the run: parameters -> consistent initial state -> output grid -> the
integrator's march -> the model's outputs -> an immutable :class:`~kneedae.Solution`, and the
stopping policy (raise, or return the partial solution). An integrator implements only
:meth:`Solver.march`: given a :class:`Run`, it fills the states on the grid and says how far it got
(:class:`March`): to the end, to a model event it located, or to a failure of its own.

Events (lift-off, a contact point leaving its profile's domain) are the model's
(:attr:`KneeModel.events`): each integrator finds them inside its own steps. Settings are frozen
dataclasses (:class:`Settings`), complete by construction, so ``settings`` in summary.json is too.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np

from .. import codegen
from ..cache import default_cache
from ..errors import OptionError
from ..model import Event, InitialState, KneeModel
from ..parameters import Parameters, preset, preset_names
from ..schema import MAX_DT, MAX_STEPS, MIN_DT, TOLERANCE_RANGE, step_problem
from ..solution import EventRecord, Record, Solution, SolverStats, Status, Termination
from .accuracy import METHOD as STEP_DOUBLING
from .accuracy import REFINEMENTS, ErrorEstimate, StepChoice, excess, refined_step
from .blocks import by_rows

OnFailure = Literal["raise", "return"]


@functools.cache
def default_step() -> float:
    """The presets' ``simulation.dt`` (s), the default's first step (every preset has the same; a parameter set
    with another is a choice of grid, :meth:`Solver.chooses_step`)."""
    steps = {float(preset(name)["simulation.dt"]) for name in preset_names()}
    if len(steps) != 1:
        raise RuntimeError(f"the presets' simulation.dt differ: {sorted(steps)}")
    return steps.pop()


@dataclass(frozen=True)
class Settings(Record):
    """Options every solver has.

    Attributes
    ----------
    dt : float or None
        Output step (s); for a fixed-step method, its step. None: the parameter set's
        ``simulation.dt`` (the value used is what a Solution records).
    compiled : bool or None
        Run compiled C where the solver has it. None when the solver is made: compiled unless the
        environment variable ``KNEEDAE_COMPILE`` is 0 (read once, then fixed for the solver).
    """

    dt: float | None = None
    compiled: bool | None = None

    def __post_init__(self) -> None:
        if self.dt is not None and not (isinstance(self.dt, (int, float)) and not isinstance(self.dt, bool)
                                        and self.dt > 0):
            raise OptionError(f"dt must be positive, got {self.dt!r}")
        if self.dt is not None and not MIN_DT <= self.dt <= MAX_DT:
            raise OptionError(f"dt = {self.dt!r}: outside its range [{MIN_DT:g}, {MAX_DT:g}] s")
        if self.compiled is not None and not isinstance(self.compiled, bool):
            raise OptionError(f"compiled = {self.compiled!r}: expected true or false")
        if self.compiled is None:
            object.__setattr__(self, "compiled", codegen.compile_enabled())

    def tolerance(self, name: str) -> None:
        """Check that tolerance ``name`` lies in :data:`TOLERANCE_RANGE` (one rule for every method)."""
        value = getattr(self, name)
        low, high = TOLERANCE_RANGE
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and low <= value < high):
            raise OptionError(f"{name} must lie in [{low:g}, {high:g}), got {value!r}: below {low:g} no method "
                              "resolves it in double precision (the run would only grind)")

    def positive(self, name: str, integer: bool = False, below: float | None = None) -> None:
        """Check that option ``name`` is a positive number (a whole one; below ``below``)."""
        value = getattr(self, name)
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
        if integer:
            ok = ok and float(value).is_integer()
        if below is not None:
            ok = ok and value < below
        if not ok:
            what = "a whole number >= 1" if integer else "positive" + (f" and below {below:g}" if below else "")
            raise OptionError(f"{name} must be {what}, got {value!r}")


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

    def on_rows(self, keep: np.ndarray) -> March:
        """This march on the output rows ``keep`` of its nodes (a march on more nodes than the grid)."""
        def pick(x):
            return None if x is None else x[keep]
        return dataclasses.replace(self, rows=int(np.searchsorted(keep, self.rows)), q=self.q[keep],
                                   s=self.s[keep], N=self.N[keep], v=self.v[keep], a=self.a[keep],
                                   outputs=pick(self.outputs), load_work=pick(self.load_work),
                                   friction_work=pick(self.friction_work), damping_work=pick(self.damping_work),
                                   series={k: v[keep] for k, v in self.series.items()})


#: A last step shorter than this fraction of ``dt`` is merged into the one before (see :func:`time_grid`).
SHORT_STEP = 0.1


def time_grid(t_end: float, dt: float) -> np.ndarray:
    """Uniform steps of ``dt`` from 0 landing on ``t_end`` exactly.

    The last step takes up what is left: shortened when ``t_end`` is not a multiple of ``dt``, or,
    when the remainder is below :data:`SHORT_STEP` of ``dt``, merged into the step before (which is
    then at most 1.1 dt long). A step of 1e-10 s behind steps of 1e-4 s makes the step equations of
    the one-step methods nearly singular (their scaling has h^2 in it).
    """
    n = max(int(np.ceil(t_end / dt - 1e-9)), 1)
    if n > 1 and t_end - (n - 1) * dt < SHORT_STEP * dt:
        n -= 1
    t = np.arange(n + 1) * dt
    t[-1] = t_end
    return t


#: Two times this close (relative, of 1 s at least) are the same time but for round-off (:func:`with_breaks`).
ROUND_OFF = 1e-12
#: A jump of the load (see :func:`load_jumps`) closer than this fraction of a step to a node of the grid
#: is left at that node: a shorter sub-step makes the step equations ill-conditioned, and the pulse is
#: then off by at most this fraction of a step.
BREAK_MERGE = 1e-3


def load_jumps(model: KneeModel, params: Parameters, t_end: float) -> tuple[float, ...]:
    """The times inside ``(0, t_end)`` where the load jumps, from the model's declared discontinuities
    (:meth:`KneeModel.discontinuities`: the end of a rectangular pulse, a table's first and last rows)."""
    return tuple(d.time for d in model.discontinuities(params, t_end) if d.jump)


def step_nodes(model: KneeModel, params: Parameters, grid: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """The nodes of a one-step method's steps on ``grid`` (:func:`with_breaks`), the rows of ``grid`` among them,
    and the rows where the method starts again (from the index-1 accelerations and N there): a step boundary
    on every discontinuity the model declares (each row of a table, a jump or a kink, the end of a pulse), a
    restart at each jump. The one place the solver's march, its error estimate and the fit's and the design's
    marches take their nodes from.

    (Restarting at the kinks too, where the step changes around a row, was measured on the table fuzz cases
    of studies/table_fuzz.py: the error estimate then fell to 1/2.3 of the true error, against 1/1.25 without.)
    """
    found = model.discontinuities(params, float(grid[-1]))
    return with_breaks(grid, tuple(d.time for d in found), tuple(d.time for d in found if d.jump))


def on_jumps(times: np.ndarray, jumps: tuple[float, ...]) -> np.ndarray:
    """``times`` with each one that is a jump of the load but for round-off (:data:`ROUND_OFF`; 875 x 1e-4 is
    0.08750000000000001 against a pulse ending at 0.0875) set to the jump's time, so that its row is the state
    before the jump for every method (docs/model.md): IDAS's segment before the jump ends on it, and the one
    after it does not hold that row."""
    if not jumps:
        return times
    out = np.array(times, dtype=float)
    for b in jumps:
        k = int(np.argmin(np.abs(out - b)))
        if abs(out[k] - b) <= ROUND_OFF * max(1.0, abs(b)):
            out[k] = b
    return out


def with_breaks(grid: np.ndarray, breaks: tuple[float, ...], restart_at: tuple[float, ...] | None = None
                ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """The nodes of a one-step method's steps: ``grid`` with each break that falls inside one of its
    steps (farther than :data:`BREAK_MERGE` of it from both ends) inserted, so that no step straddles a
    jump or a kink of the load; the rows of ``grid`` among the nodes; and the rows of the breaks in
    ``restart_at`` (default: every break), where the method starts again.

    A step across the end of a rectangular pulse sees the load at its end only, which moves the end of
    the pulse to the next node: an error of order h in everything after it. The method restarts at
    the break's node from the accelerations after the jump (:meth:`SteppingSolver.march`). A step across a
    table's row sees the load only at its ends: a spike narrower than the step is not seen at all. A node
    that is the break but for round-off (3 x 1e-4 is 0.00030000000000000003) takes the break's time, so that
    the step ending there sees the load before the jump, as it would on the break itself. A break within
    :data:`BREAK_MERGE` of a step of a node is left at that node (:func:`unseen_load` measures what that
    costs a table).
    """
    grid = np.asarray(grid, dtype=float)
    if not breaks:
        return grid, np.arange(len(grid)), ()
    restart = set(breaks if restart_at is None else restart_at)
    # One insertion at the end (a table's 1000 rows into a grid of 1e7 nodes: not 1000 copies of it); the breaks
    # in time order, each against its step among the grid's nodes and the breaks put in before it.
    nodes, added, before, refs = grid.copy(), list[float](), list[int](), list[tuple[bool, int]]()
    for b in sorted(breaks):
        k = int(np.searchsorted(nodes, b))  # nodes[k - 1] < b <= nodes[k]
        if not 0 < k < len(nodes):
            continue
        left, ref_left = float(nodes[k - 1]), (False, k - 1)
        if added and added[-1] > left:
            left, ref_left = added[-1], (True, len(added) - 1)
        right = float(nodes[k])
        if min(b - left, right - b) > BREAK_MERGE * (right - left):
            added.append(b)
            before.append(k)
            ref = (True, len(added) - 1)
        else:
            ref = ref_left if b - left <= right - b else (False, k)
            if ref[0] and abs(added[ref[1]] - b) <= ROUND_OFF * max(1.0, abs(b)):
                added[ref[1]] = b
            elif not ref[0] and abs(nodes[ref[1]] - b) <= ROUND_OFF * max(1.0, abs(b)):
                nodes[ref[1]] = b
        if b in restart and (not refs or refs[-1] != ref):
            refs.append(ref)
    positions = np.asarray(before, dtype=int)
    out = np.insert(nodes, positions, added) if added else nodes
    keep = np.arange(len(grid)) + np.searchsorted(positions, np.arange(len(grid)), side="right")
    rows = [before[j] + j if new else k + int(np.searchsorted(positions, k, side="right")) for new, (j, k) in
            ((new, (i, i)) for new, i in refs)]
    return out, keep, tuple(dict.fromkeys(rows))


#: A run whose nodes see a table (a tabulated load, a muscle's table) off by more than this fraction of its
#: integral (:func:`unseen_load`) is ``suspect``: a row the grid left at a node of its own (a spike narrower than
#: BREAK_MERGE of a step).
UNSEEN_LOAD = 1e-3


Groups = tuple[tuple[int, ...], ...]


def tables(params: Parameters) -> list[tuple[str, np.ndarray, Groups]]:
    """The set's tables: each one's key (``load.table``, ``muscles.<name>.table``), its rows and its forces, the
    groups of its value columns measured apart (the load's force, fx and fy, and its moment; a muscle's force)."""
    out: list[tuple[str, np.ndarray, Groups]] = []
    if params["load.shape"] == "table":
        out.append(("load.table", np.asarray(params["load.table"], dtype=float), ((0, 1), (2,))))
    for name in params.muscle_names:
        if params[f"muscles.{name}.shape"] == "table":
            key = f"muscles.{name}.table"
            out.append((key, np.asarray(params[key], dtype=float), ((0,),)))
    return out


def _table_sides(rows: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A table's values (its columns after the time: the load's fx, fy, moment) just before and just after each
    of ``t``: linear between its rows, zero outside their span, its value at a row that is an edge on the table's
    side (the model's :meth:`~kneedae.model.KneeModel._tabulated`)."""
    times, values = rows[:, 0], rows[:, 1:]
    inner = np.column_stack([np.interp(t, times, values[:, j]) for j in range(values.shape[1])])
    before = np.where(((t > times[0]) & (t <= times[-1]))[:, None], inner, 0.0)
    after = np.where(((t >= times[0]) & (t < times[-1]))[:, None], inner, 0.0)
    return before, after


def _abs_integral(d0: np.ndarray, d1: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The integral of |d| over segments where d runs linearly from ``d0`` to ``d1`` (columns summed apart)."""
    a, b = np.abs(d0), np.abs(d1)
    same = d0 * d1 >= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = np.where(a + b > 0, (a**2 + b**2) / (2 * (a + b)), 0.0)
    return np.sum(length[:, None] * np.where(same, (a + b) / 2, crossing), axis=0)


def unseen_load(params: Parameters, nodes: np.ndarray, fixed: bool = True) -> tuple[float, float | None]:
    """How much of the set's tables the steps cannot vouch for (:func:`unseen_tables`): the largest fraction, and
    the spacing of the closest unseen rows of the tables beyond :data:`UNSEEN_LOAD` (of every table, when none
    is; None where every row is seen). 0 without a table."""
    fraction, needed, _ = unseen_worst(params, nodes, fixed)
    return fraction, needed


def unseen_worst(params: Parameters, nodes: np.ndarray, fixed: bool = True) -> tuple[float, float | None, str]:
    """:func:`unseen_load`, and the key of the table of the largest fraction (``""`` without a table)."""
    found = unseen_tables(params, nodes, fixed)
    if not found:
        return 0.0, None, ""
    key = max(found, key=lambda k: found[k][0])
    beyond = [n for f, n in found.values() if f > UNSEEN_LOAD and n is not None]
    spacings = beyond or [n for _, n in found.values() if n is not None]
    return found[key][0], min(spacings, default=None), key


def unseen_tables(params: Parameters, nodes: np.ndarray, fixed: bool = True
                  ) -> dict[str, tuple[float, float | None]]:
    """For each table of the set (:func:`tables`), how much of it the steps cannot vouch for: the integral of
    |F - F_h| over the run as a fraction of the integral of |F| (each of its forces apart, the larger), where F_h
    runs linearly between the table's values at ``nodes`` and at the rows that count as seen; and the spacing of
    the closest unseen rows (None where every row is seen).

    On a fixed step's grid (``fixed``) a row is seen unless it lies closer than the grid's step to another row:
    the run steps on every row, but between two rows closer than the step its error estimate's runs at twice
    and four times the step take the same short step, so what that step costs is not in the estimate (a 1500 N
    spike 2e-5 s wide at dt = 1e-4 s: 0.0015 deg off for generalized-alpha, an estimate of 2e-5 deg). On an
    error-controlled run's accepted nodes, the rows it did not stop on are unseen.
    """
    if len(nodes) < 2:
        return {}
    nodes = np.asarray(nodes, dtype=float)
    return {key: _unseen(rows, groups, nodes, fixed) for key, rows, groups in tables(params)}


def _unseen(rows: np.ndarray, groups: Groups, nodes: np.ndarray,
            fixed: bool) -> tuple[float, float | None]:
    """One table's unseen fraction and the spacing of its closest unseen rows (:func:`unseen_tables`)."""
    t_end = float(nodes[-1])
    times = rows[:, 0]
    spacing = np.minimum(np.diff(times, prepend=-np.inf), np.diff(times, append=np.inf))
    within = (times > 0) & (times < t_end)
    inside, spacing = times[within], spacing[within]
    if fixed:
        k = np.clip(np.searchsorted(nodes, inside, side="right") - 1, 0, len(nodes) - 2)
        unseen = spacing < (nodes[k + 1] - nodes[k]) * (1 - 1e-9)
    else:
        k = np.clip(np.searchsorted(nodes, inside), 1, len(nodes) - 1)  # the nearest node: k - 1 or k
        off = np.minimum(np.abs(inside - nodes[k - 1]), np.abs(nodes[k] - inside))
        unseen = off > ROUND_OFF * np.maximum(1.0, inside)
    if not np.any(unseen):  # the steps between the nodes and the rows see the table as it is
        return 0.0, None
    seen = np.union1d(nodes, inside[~unseen])
    u = np.union1d(seen, inside)
    k = np.clip(np.searchsorted(seen, u[:-1], side="right") - 1, 0, len(seen) - 2)
    n0, n1 = seen[k], seen[k + 1]
    f_n0 = _table_sides(rows, n0)[1]
    f_n1 = _table_sides(rows, n1)[0]
    w0, w1 = (u[:-1] - n0) / (n1 - n0), (u[1:] - n0) / (n1 - n0)
    grid0, grid1 = f_n0 + w0[:, None] * (f_n1 - f_n0), f_n0 + w1[:, None] * (f_n1 - f_n0)
    true0, true1 = _table_sides(rows, u[:-1])[1], _table_sides(rows, u[1:])[0]
    length = np.diff(u)
    off = _abs_integral(true0 - grid0, true1 - grid1, length)
    total = _abs_integral(true0, true1, length)
    parts = [(sum(off[j] for j in group), sum(total[j] for j in group)) for group in groups]
    fraction = max((o / t for o, t in parts if t > 0), default=0.0)
    needed = float(np.min(spacing[unseen])) if np.any(unseen) else None
    return float(fraction), needed


def unseen_load_failure(params: Parameters, nodes: np.ndarray, fraction: float, needed: float | None,
                        t: float, table: str = "load.table") -> Failure | None:
    """The verdict on a run whose nodes see a table (``table``, the key of the worst) off by ``fraction``
    (:func:`unseen_load`): None within :data:`UNSEEN_LOAD`, else why the run is ``suspect`` and the step that
    would see it."""
    if not fraction > UNSEEN_LOAD:
        return None
    if needed is not None and needed >= MIN_DT and t / needed <= MAX_STEPS:
        advice = f"--dt {min(needed, MAX_DT):.2g} or smaller (the closest rows' spacing) or --method idas"
    else:
        advice = "--method idas (its steps stop on each row)"
    muscle = table.split(".")[1] if table.startswith("muscles.") else None
    integral = "the tabulated load's integral" if muscle is None else \
        f"the integral of muscle {muscle}'s tabulated force"
    return Failure(t, "accuracy", fraction,
                   f"{100 * fraction:.2g} % of {integral} lies in features narrower than the "
                   f"steps (the fraction in value): neither the steps nor the error estimate's runs resolve "
                   f"them; rerun with {advice}")


class Solver(ABC):
    """A solver takes a model and a parameter set and returns a :class:`~kneedae.Solution`.

    Subclasses set :attr:`name` and :attr:`settings_type`, and implement :meth:`march`.
    Options are the fields of the settings type, given as keywords.
    """

    #: Name written as ``solver`` in summary.json.
    name: str = ""
    #: The frozen dataclass of the solver's options.
    settings_type: ClassVar[type[Settings]] = Settings

    def __init__(self, **options: Any):
        try:
            self.settings = self.settings_type(**options)
        except TypeError as err:  # an unknown keyword
            raise OptionError(f"{self.name or type(self).__name__}: {err}") from None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.settings})"

    # --- the run ---------------------------------------------------------------------------

    def solve(self, model: KneeModel, params: Parameters, t_end: float | None = None, *,
              on_failure: OnFailure = "raise", t_eval: Sequence[float] | np.ndarray | None = None,
              refine: bool = False) -> Solution:
        """Integrate from the consistent initial state to ``t_end`` (default ``simulation.t_end``).

        Parameters
        ----------
        model : KneeModel
            The built model of ``params``' structure.
        params : Parameters
        t_end : float, optional
        on_failure : {"raise", "return"}, default "raise"
            What a run that stops short does: raise :class:`~kneedae.SimulationError` (carrying
            the partial solution as ``err.solution``), or return that solution, whose ``status``
            is ``stopped`` (a model event) or ``failed`` (the solver).
        t_eval : sequence of float, optional
            The output times, apart from the step: increasing from 0 (the initial state) to the end (which
            they set when ``t_end`` is not given); default the grid of ``dt``. A fixed step is sampled
            there on the method's interpolant (a and N from the index-1 system there).
        refine : bool, default False
            Where the step is the default's (:meth:`chooses_step`) and the run's error estimate misses the
            accuracy claim, march it again at the step the estimate advises (:func:`~.accuracy.refined_step`),
            at most :data:`~.accuracy.REFINEMENTS` times; the Solution returned is the last run's, its
            ``step_choice`` says so and its ``wall_time`` counts every run. A run still beyond the claim stays
            ``suspect``. :func:`kneedae.simulate` and ``kneedae simulate`` refine; sweeps, fits and
            :meth:`solve_many` keep the step they are given.

        Returns
        -------
        Solution
        """
        if on_failure not in ("raise", "return"):
            raise OptionError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
        start = time.perf_counter()
        run = self.prepare(model, params, t_end, t_eval)
        sol = self._solution(run, self.march(run), start)
        if refine and self.chooses_step(params):
            sol = self._refined(model, params, t_end, t_eval, sol, start)
        if sol.termination is not None and on_failure == "raise":
            raise sol.termination.error(sol)
        return sol

    def chooses_step(self, params: Parameters) -> bool:
        """Whether the step of a run of ``params`` is the default's, which :meth:`solve` with ``refine`` may
        change: a fixed-step method that estimates its error (a one-step method, ``error_estimate`` on, no
        ``rtol``, not ``newmark-linearised``, whose error does not fall with the step), given no ``dt`` option, on a
        parameter set whose ``simulation.dt`` is the presets' (:func:`default_step`). Any other ``simulation.dt``
        (a parameter file's, ``--set simulation.dt``) is a choice of grid and is kept; ``--dt`` and ``dt=`` are
        kept whatever their value."""
        settings = self.settings
        return (settings.dt is None and getattr(settings, "error_estimate", False) is True
                and getattr(settings, "rtol", 0.0) is None and not getattr(settings, "linearised", False)
                and params["simulation.dt"] == default_step())

    def _refined(self, model: KneeModel, params: Parameters, t_end: float | None,
                 t_eval: Sequence[float] | np.ndarray | None, sol: Solution, start: float) -> Solution:
        """``sol`` marched again at the step its estimate advises while it is suspect by its estimate alone
        (:func:`~.accuracy.refined_step`), at most :data:`~.accuracy.REFINEMENTS` times (:meth:`solve`)."""
        first, runs, steps = sol, 1, int(sol.steps)
        while runs <= REFINEMENTS and sol.termination is not None and sol.status is Status.SUSPECT \
                and sol.termination.cause == "accuracy" and isinstance(sol.error_estimate, ErrorEstimate) \
                and sol.error_estimate.method == STEP_DOUBLING:
            horizon = float(sol.t[-1])
            dt = refined_step(sol.error_estimate, float(sol.settings["dt"]), horizon)
            if dt is None or step_problem(dt, horizon, float(params["load.duration"]),
                                          len(params.ligament_names)) is not None:
                break
            again = copy.copy(self)
            again.settings = dataclasses.replace(self.settings, dt=dt)
            sol = again.solve(model, params, t_end, on_failure="return", t_eval=t_eval)
            runs, steps = runs + 1, steps + int(sol.steps)
        if runs == 1:
            return sol
        assert isinstance(first.error_estimate, ErrorEstimate)
        choice = StepChoice(float(first.settings["dt"]), float(sol.settings["dt"]), runs, steps,
                            excess(first.error_estimate), sol.complete)
        return dataclasses.replace(sol, step_choice=choice, wall_time=time.perf_counter() - start)

    def solve_many(self, model: KneeModel, cases: Sequence[Parameters], t_end: float | None = None
                   ) -> list[Solution]:
        """Each case as ``solve(model, params, t_end, on_failure="return")`` solves it, in order. A solver
        may run them side by side where that is faster (the one-step methods do), with the same numbers.

        Raises
        ------
        ParameterError
            A case whose initial pose does not exist (check cases first where one must not stop the rest).
        """
        return [self.solve(model, params, t_end, on_failure="return") for params in cases]

    def prepare(self, model: KneeModel, params: Parameters, t_end: float | None = None,
                t_eval: Sequence[float] | np.ndarray | None = None) -> Run:
        """The consistent initial state and the output grid of a run."""
        model.check(params)
        times = None if t_eval is None else output_times(t_eval, t_end)
        if times is not None and t_end is None:
            t_end = float(times[-1])
        dt = self.settings.dt if self.settings.dt is not None else params["simulation.dt"]
        if t_end is not None and not (isinstance(t_end, (int, float)) and 0 < t_end < math.inf):
            raise OptionError(f"t_end = {t_end!r}: must be positive and finite")
        t_end = t_end if t_end is not None else params["simulation.t_end"]
        if self.settings.dt is not None or t_end != params["simulation.t_end"]:
            # The parameter set's own step was checked when it was built; the same check for one given here.
            problem = step_problem(dt, t_end, float(params["load.duration"]), len(params.ligament_names))
            if problem is not None:
                key, reason = problem
                raise OptionError(f"{key} = {dt if key == 'dt' else t_end!r}: {reason}")
        jumps = load_jumps(model, params, t_end)
        grid = on_jumps(time_grid(t_end, dt), jumps)
        if times is None:
            return Run(model, params, model.initial_state(params), grid, dt)
        return Run(model, params, model.initial_state(params), on_jumps(times, jumps), dt, steps=grid)

    @abstractmethod
    def march(self, run: Run) -> March:
        """Integrate ``run``: fill the states on its grid up to the end, an event or a failure."""

    def _solution(self, run: Run, march: March, start: float) -> Solution:
        n = march.rows
        states = (march.q[:n], march.s[:n], march.N[:n], march.v[:n], march.a[:n])
        outputs = march.outputs[:n] if march.outputs is not None else self.outputs(run, *states)
        termination, events = self._termination(run, march, states, outputs)
        if termination is not None and termination.status is Status.FAILED and termination.cause == "non-finite":
            n = max(int(np.argmax(~np.all(np.isfinite(outputs), axis=1))), 1)
        extras = {k: (v[:n] if v is not None else None) for k, v in
                  (("load_work", march.load_work), ("friction_work", march.friction_work),
                   ("damping_work", march.damping_work))}
        # The step used, as the settings record it (an error-controlled run has none: dt stays None).
        settings = self.settings if getattr(self.settings, "adaptive", False) else \
            dataclasses.replace(self.settings, dt=run.dt)
        for array in (run.grid, march.q, march.s, march.N, march.v, march.a, outputs, *extras.values(),
                      *march.series.values()):
            _seal(array)
        return Solution(
            t=run.grid[:n], q=states[0][:n], s=states[1][:n], N=states[2][:n], v=states[3][:n], a=states[4][:n],
            outputs=outputs[:n], output_names=tuple(run.model.output_names), ligaments=tuple(run.model.ligaments),
            params=run.params, method=self.name, settings=settings, stats=march.stats,
            wall_time=time.perf_counter() - start, termination=termination, events=events,
            error_estimate=march.error_estimate, evaluator=functools.partial(self._evaluate, run.model),
            series={k: v[:n] for k, v in march.series.items()}, load_work=extras["load_work"],
            friction_work=extras["friction_work"], damping_work=extras["damping_work"],
        )

    def _termination(self, run: Run, march: March, states, outputs) -> tuple[Termination | None, tuple]:
        def record(found: Located) -> EventRecord:
            event = run.model.events[found.index]
            return EventRecord(event.name, event.cause, found.time, found.value, event.terminal)

        events = tuple(record(found) for found in march.events)  # met on the way: the run went on
        if march.event is not None:
            found = march.event
            event = run.model.events[found.index]
            detail = found.detail or event.describe(run.params)
            return Termination(Status.STOPPED, found.time, event.cause, found.value, detail), \
                events + (record(found),)
        bad = ~np.all(np.isfinite(outputs), axis=1) if not np.isfinite(np.sum(outputs)) else None
        if bad is not None and bad.any():  # (a finite sum, the common case, needs no look at each row)
            row = int(np.argmax(bad))
            failed_at = float(run.grid[row])
            return Termination(Status.FAILED, failed_at, "non-finite", float("nan"),
                               "an output is not a finite number"), tuple(e for e in events if e.time <= failed_at)
        if march.failure is not None:
            f = march.failure
            return Termination(Status.FAILED, f.time, f.cause, f.value, f.detail), events
        if march.suspect is not None:
            f = march.suspect
            return Termination(Status.SUSPECT, f.time, f.cause, f.value, f.detail), events
        return None, events

    # --- outputs and sampling, shared by every solver ------------------------------------------

    def outputs(self, run: Run, q, s, N, v, a) -> np.ndarray:
        """Every output of ``model.outputs`` at the given states, as an (n, k) array.

        Compiled (built once per model) where the settings ask for it and a compiler exists; the
        CasADi virtual machine otherwise. The values are the same.
        """
        model, n = run.model, len(q)
        t = run.grid[:n]
        N = np.reshape(N, (n, -1))  # one row per state
        if self.settings.compiled:
            evaluate = model.artifact("outputs-compiled", lambda: _compiled_outputs(model))
            if evaluate is not None:
                mapped = [np.ascontiguousarray(x, dtype=float) for x in (q, s, N, v, np.reshape(t, (n, 1)))]
                shared = [np.ascontiguousarray(run.init.p), np.ascontiguousarray(run.init.l)]
                return evaluate(mapped, shared, np.empty((n, model.outputs.size1_out(0))))
        return np.array(model.outputs(q.T, s.T, N.T, v.T, t[None, :], run.init.p, run.init.l)).T

    def interpolant(self, model: KneeModel) -> ca.Function:
        """The state between two output times as this solver sees it.

        ``(q_n, s_n, N_n, v_n, a_n, q, s, N, v, a, tau, h) -> (q, s, N, v)`` at ``t_n + tau``. This
        default is the cubic Hermite interpolant of q (from q and v) and of v (from v and a), and
        linear in s and N; a one-step method replaces it with its own.
        """
        return model.artifact("hermite-interpolant", lambda: _hermite(model))

    def _evaluate(self, model: KneeModel, solution: Solution, times: np.ndarray) -> np.ndarray:
        """Every output at ``times`` on :meth:`interpolant` between ``solution``'s output times."""
        q, s, N, v = self._sample_on(model, solution, times)
        p, l = model.parameter_vector(solution.params), model.reference_lengths(solution.params)  # noqa: E741
        return np.array(model.outputs(q, s, N, v, times[None, :], p, l)).T

    def observed_contact_force(self, N: Any) -> Any:
        """The contact force as this solver's results should be read (a row of N, numpy or CasADi)."""
        return N

    def sample(self, solution: Solution, times: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(q, s, N, v)`` of ``solution`` at ``times`` inside it (each k x m), by :meth:`interpolant`."""
        if solution.method != self.name:
            raise OptionError(f"a {solution.method} solution cannot be sampled as {self.name} sees it")
        return self._sample_on(solution_model(solution), solution, times)

    def _sample_on(self, model: KneeModel, solution: Solution, times: np.ndarray) -> tuple[np.ndarray, ...]:
        grid = solution.t
        times = np.asarray(times, dtype=float)
        k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, max(len(grid) - 2, 0))
        h = np.diff(grid)[k]
        N = self.observed_contact_force(by_rows(solution.N))
        ends = [(x[k].T, x[k + 1].T) for x in (solution.q, solution.s, N, solution.v, solution.a)]
        args = [e[0] for e in ends] + [e[1] for e in ends] + [(times - grid[k])[None, :], h[None, :]]
        interpolate = self.interpolant(model)
        return tuple(np.array(x) for x in interpolate.map(len(times))(*args))

    def differentiable_samples(self, model: KneeModel, grid: np.ndarray, times: np.ndarray,
                               restarts: tuple[int, ...] = ()) -> ca.Function:
        """The states at ``times`` as a differentiable CasADi Function of the initial state and parameters.

        ``grid`` holds the nodes of the march, ``restarts`` the rows where it starts again after a
        jump of the load (:func:`with_breaks`).

        ``(q0, s0, N0, v0, a0, p, l) -> (q, s, N, v, worst)`` with each state k x m at the m
        ``times`` and ``worst`` the largest scaled step residual (a converged march keeps it within
        the solver's tolerance). Offered by solvers whose march can be differentiated exactly;
        this one cannot.
        """
        raise OptionError(no_differentiable_march(self.name))


def output_times(t_eval: Sequence[float] | np.ndarray, t_end: float | None) -> np.ndarray:
    """``t_eval`` checked as output times: finite, strictly increasing from 0 to ``t_end`` (when given)."""
    try:
        times = np.array(t_eval, dtype=float).ravel()
    except (TypeError, ValueError):
        raise OptionError(f"t_eval must be a sequence of times in s, got {t_eval!r}") from None
    if len(times) < 2 or not np.all(np.isfinite(times)) or times[0] != 0 or np.any(np.diff(times) <= 0):
        raise OptionError("t_eval must hold at least two finite times, increasing strictly from 0 "
                          f"(the initial state), got {np.array2string(times, threshold=6)}")
    if t_end is not None and times[-1] != t_end:
        raise OptionError(f"t_eval ends at {times[-1]:g} s, not at t_end = {t_end:g} s")
    if len(times) > MAX_STEPS:
        raise OptionError(f"t_eval holds {len(times):,} times, more than the limit of {MAX_STEPS:,}")
    return times


def _seal(array: np.ndarray | None) -> None:
    """Make ``array`` and what it is a view of read-only: the march's buffers become the solution's
    arrays without a copy (nothing writes them after the march), and no one can change them."""
    while isinstance(array, np.ndarray):
        array.flags.writeable = False
        array = array.base


def no_differentiable_march(name: str) -> str:
    """The refusal of a solver that cannot be differentiated through (for the fit)."""
    return (f"the {name} solver offers no differentiable march (IDAS sensitivities of outputs that depend on "
            "algebraic states are unreliable, casadi#4063); fit with a Newmark-family method")


def solution_model(solution: Solution) -> KneeModel:
    """The built model of a solution's parameter structure (from the default cache)."""
    return default_cache().model(solution.params)


def _compiled_outputs(model: KneeModel) -> codegen.ChunkedMap | None:
    built = model.libraries.build("outputs", codegen.mapped_functions(model.outputs, "outputs", 2))
    return codegen.chunked_map(built, "outputs") if built else None


def hermite(x0: Any, d0: Any, x1: Any, d1: Any, tau: Any, h: Any) -> Any:
    """The cubic Hermite interpolant at ``tau`` in a step of ``h`` from values ``x0``, ``x1`` and slopes ``d0``,
    ``d1`` at its ends (numpy or CasADi): the one every solver's dense output is built from."""
    u = tau / h
    return ((2 * u**3 - 3 * u**2 + 1) * x0 + (u**3 - 2 * u**2 + u) * h * d0 + (-2 * u**3 + 3 * u**2) * x1
            + (u**3 - u**2) * h * d1)


def _hermite(model: KneeModel) -> ca.Function:
    sizes = model.sizes
    lengths = (sizes.q, sizes.s, sizes.N, sizes.q, sizes.q) * 2
    names = ("q_n", "s_n", "N_n", "v_n", "a_n", "q", "s", "N", "v", "a")
    ends = [ca.SX.sym(name, size) for name, size in zip(names, lengths)]
    qn, sn, n_n, vn, an, q, s, N, v, a = ends
    tau, h = ca.SX.sym("tau"), ca.SX.sym("h")
    x = tau / h
    q_t, v_t = hermite(qn, vn, q, v, tau, h), hermite(vn, an, v, a, tau, h)
    return ca.Function("hermite_interpolate", [*ends, tau, h], [q_t, sn + x * (s - sn), n_n + x * (N - n_n), v_t],
                       ["q_n", "s_n", "N_n", "v_n", "a_n", "q", "s", "N", "v", "a", "tau", "h"],
                       ["q_t", "s_t", "N_t", "v_t"])


#: A contact force this close to zero (N) is contact without load, not lift-off: a run with no ligament
#: preload (``ligaments.initial_strain = 0``) starts at N = 0 (IDAS's initial state at -7e-12 N) and
#: presses in; only a force that falls from positive to zero, or below -ZERO_FORCE, is a lift-off.
ZERO_FORCE = 1e-6


def at_start(event: Event, g0: float) -> bool:
    """Whether a terminal event has happened already at t = 0 (its indicator at or past zero there);
    a lift-off only when N is clearly negative (:data:`ZERO_FORCE`)."""
    if event.cause == "lift-off":
        return g0 < -ZERO_FORCE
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
    """Where ``f`` falls to zero in [a, b], given f(a) > 0 >= f(b): the Illinois variant of regula falsi
    (superlinear, and never leaves the bracket)."""
    fa, fb = f(a), f(b)
    if fb >= 0 or fa <= 0:  # fb > 0: the dense output keeps the sign the nodes lost (the step's end, then)
        return b if fb >= 0 else a
    side = 0
    for _ in range(max_iter):
        c = b - fb * (b - a) / (fb - fa)
        fc = f(c)
        if fc == 0 or abs(b - a) <= tol * max(abs(b), 1e-300):
            return c
        if fc > 0:
            a, fa = c, fc
            if side == -1:
                fb /= 2
            side = -1
        else:
            b, fb = c, fc
            if side == 1:
                fa /= 2
            side = 1
    return b  # the first point known to lie at or past the event
