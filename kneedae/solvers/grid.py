"""The times of a run: its uniform grid (:func:`time_grid`), output times given apart from the step
(:func:`output_times`), the load's discontinuities as the nodes of a one-step method's steps and its restarts
(:func:`step_nodes`, :func:`with_breaks`), and what a table loses between the nodes (:func:`unseen_load`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import OptionError, either, method_option, other_methods, step_option
from ..model import KneeModel
from ..parameters import Parameters
from ..schema import MAX_DT, MAX_STEPS, MIN_DT
from .records import Failure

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


#: Two times this close (relative, of 1 s at least) are the same time but for round-off: the one rule of time
#: equality of every solver (:func:`same_time`; grid nodes and breaks, a step landing on its stop, IDAS's segments).
SAME_TIME = 1e-12


def same_time(a: float, b: float) -> bool:
    """Whether ``a`` and ``b`` are the same time but for round-off (:data:`SAME_TIME`)."""
    return abs(a - b) <= SAME_TIME * max(1.0, abs(b))


def reached(t: float, end: float) -> bool:
    """Whether ``t`` is at ``end`` or past it, but for round-off (:data:`SAME_TIME`)."""
    return end - t <= SAME_TIME * max(1.0, abs(end))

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
    """``times`` with each one that is a jump of the load but for round-off (:data:`SAME_TIME`; 875 x 1e-4 is
    0.08750000000000001 against a pulse ending at 0.0875) set to the jump's time, so that its row is the state
    before the jump for every method (docs/model.md): IDAS's segment before the jump ends on it, and the one
    after it does not hold that row."""
    if not jumps:
        return times
    out = np.array(times, dtype=float)
    for b in jumps:
        k = int(np.argmin(np.abs(out - b)))
        if same_time(out[k], b):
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
            if ref[0] and same_time(added[ref[1]], b):
                added[ref[1]] = b
            elif not ref[0] and same_time(nodes[ref[1]], b):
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
        unseen = off > SAME_TIME * np.maximum(1.0, inside)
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
        advice = either((True, f"{step_option(f'{min(needed, MAX_DT):.2g}')} or smaller (the closest rows' "
                                "spacing)"), *other_methods("idas"))
    else:
        advice = f"{method_option('idas')} (its steps stop on each row)"
    muscle = table.split(".")[1] if table.startswith("muscles.") else None
    integral = "the tabulated load's integral" if muscle is None else \
        f"the integral of muscle {muscle}'s tabulated force"
    return Failure(t, "accuracy", fraction,
                   f"{100 * fraction:.2g} % of {integral} lies in features narrower than the "
                   f"steps (the fraction in value): neither the steps nor the error estimate's runs resolve "
                   f"them; rerun with {advice}")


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
