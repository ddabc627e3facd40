"""The work of one chunk, as a worker does it: run its cases, one row each, whatever happens to them.

A case that stops short is a row with its cause, never an exception out of the chunk: ``status`` is
``complete``, ``suspect`` (it reached its end, but the solver's own check does not trust it: cause
``self-check``) or ``failed``; ``cause`` is the run's termination cause (``lift-off``, ``domain``,
``newton``, ``idas``, ``non-finite``), ``parameter`` for values invalid together
(:class:`~kneedae.ParameterError`), or ``exception`` for anything unexpected (a bug).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import codegen
from ..api import get_model, make_solver
from ..errors import OptionError, ParameterError, on_the_command_line
from ..parameters import Parameters, apply_overrides
from ..solution import Solution, Status
from ..solvers import Solver

if TYPE_CHECKING:
    from .spec import SweepSpec


def metric_columns(ligaments: Sequence[str], muscles: Sequence[str] = (), patella: bool = False) -> list[str]:
    """Metric columns of ``cases.csv``, named after the ``trajectory.csv`` columns they come from: the peaks of
    :meth:`Solution.extremes <kneedae.Solution.extremes>` with their times, then the least flexion.

    Parameters
    ----------
    ligaments : sequence of str
        The parameter set's ligament names, in order.
    muscles : sequence of str, default ()
        Its muscles' names, in order.
    patella : bool, default False
        Whether it has a ``[patella]`` table (the peaks of ``pf_contact_force`` and ``tendon_force``).

    Returns
    -------
    list of str
    """
    cols = ["peak_contact_force", "t_peak_contact_force"]
    for name in [f"force_{m}" for m in (*ligaments, *muscles)] + (list(PATELLA_PEAKS) if patella else []):
        cols += [f"peak_{name}", f"t_peak_{name}"]
    return cols + ["min_flexion_deg", "t_min_flexion_deg", "t_end"]


def metric_columns_of(params: Parameters) -> list[str]:
    """:func:`metric_columns` of a parameter set (its ligaments, muscles and patella)."""
    return metric_columns(params.ligament_names, params.muscle_names, params.has_patella)


#: The patella's columns whose peaks are metrics (those of :meth:`Solution.extremes <kneedae.Solution.extremes>`).
PATELLA_PEAKS = ("pf_contact_force", "tendon_force")


@dataclass
class ChunkJob:
    """What a worker needs for one chunk; plain data, so that it pickles cheaply to any executor."""

    index: int
    base: dict[str, Any]
    method: str
    solver: dict[str, Any]
    trajectories: bool
    cases: list[tuple[int, dict[str, Any]]]


@dataclass
class ChunkResult:
    """One chunk's rows (metrics by column name), when asked its trajectories, and the warnings its worker
    process logged (a local worker's, said once for the sweep by the driver)."""

    index: int
    rows: list[dict[str, Any]]
    trajectories: dict[str, np.ndarray] | None = None
    warnings: list[str] = field(default_factory=list)


def make_job(spec: SweepSpec, index: int) -> ChunkJob:
    """The job of chunk ``index``: the base case as data and the overrides of its cases.

    Parameters
    ----------
    spec : SweepSpec
        The sweep, its draws made here (once) rather than on the workers.
    index : int
        The chunk, from 0.

    Returns
    -------
    ChunkJob
        Plain data: it pickles to a process or a Dask worker without the spec.
    """
    return ChunkJob(index, spec.base.data, spec.method, spec.solver, spec.trajectories,
                    [(i, spec.case(i)) for i in spec.chunk_range(index)])


def run_chunk(job: ChunkJob) -> ChunkResult:
    """Run a chunk's cases in this process (the model is built on first use and reused).

    Each case runs alone (:func:`run_case`; a batched march of several side by side in one compiled call
    measured no faster). Threads of one process may run chunks side by side: each has its own solver, and the models
    and compiled code are shared through the thread-safe default cache.

    Parameters
    ----------
    job : ChunkJob

    Returns
    -------
    ChunkResult
        A row for every case, whatever happens to it; only an error outside any case (a broken
        job) propagates.
    """
    base = Parameters(job.base)
    solver = make_solver(job.method, **_compiled_when_it_pays(base, job.solver, len(job.cases)))
    ligaments = base.ligament_names
    with on_the_command_line(False):  # a case's message as the spec's keys say it, in any process
        done = [run_case(base, overrides, solver, ligaments) for _, overrides in job.cases]
    rows: list[dict[str, Any]] = []
    trajectories: dict[str, np.ndarray] | None = {} if job.trajectories else None
    for (case_id, _), (row, sol) in zip(job.cases, done):
        row["case"] = case_id
        rows.append(row)
        if trajectories is not None and sol is not None:
            trajectories[f"case_{case_id:08d}"] = sol.trajectory()
            trajectories.setdefault("columns", np.array(sol.trajectory_columns))
    return ChunkResult(job.index, rows, trajectories)


def _compiled_when_it_pays(base: Parameters, solver: Mapping[str, Any], cases: int) -> dict[str, Any]:
    """The solver's options, with ``compile_after = 0`` where the chunk's cases alone would pass the limit (their
    steps, the error estimate's three quarters included): their march compiles before the first case, not after
    the limit's worth on the virtual machine. A ``compile_after`` of the sweep's own is kept."""
    options = dict(solver)
    if "compile_after" not in options:
        steps = float(base["simulation.t_end"]) / float(options.get("dt") or base["simulation.dt"]) * 7 / 4
        if cases * steps >= codegen.compile_after():
            options["compile_after"] = 0
    return options


def run_case(base: Parameters, overrides: Mapping[str, Any], solver: Solver, ligaments: Sequence[str]
             ) -> tuple[dict[str, Any], Solution | None]:
    """One case: its row of metrics, status and cause, and its (possibly partial) solution.

    Parameters
    ----------
    base : Parameters
        The base case.
    overrides : mapping
        The case's values by dotted key.
    solver : Solver
    ligaments : sequence of str
        The base's ligament names (the metric columns).

    Returns
    -------
    row : dict
        The overrides, the metrics (``nan`` where nothing was computed), ``status``, ``cause`` and
        ``detail``.
    solution : Solution or None
        None when the case did not run (invalid values, an unexpected error).
    """
    others: dict[str, Any] = {"muscles": base.muscle_names, "patella": base.has_patella}
    try:
        params = apply_overrides(base, overrides)
        # The initial pose is checked (ParameterError) here too; a run that stops short is returned.
        return case_row(overrides, ligaments, solver.solve(get_model(params), params, on_failure="return"), **others)
    except (ParameterError, OptionError) as err:  # OptionError: the solver's step does not fit this case
        return case_row(overrides, ligaments, None, ("parameter", str(err)), **others)
    except Exception as err:  # noqa: BLE001 - a bug must not cost the other cases; it is counted and reported
        return case_row(overrides, ligaments, None, ("exception", f"{type(err).__name__}: {err}"), **others)


def case_row(overrides: Mapping[str, Any], ligaments: Sequence[str], sol: Solution | None,
             error: tuple[str, str] | None = None, muscles: Sequence[str] = (),
             patella: bool = False) -> tuple[dict[str, Any], Solution | None]:
    """A case's row from its solution, or from the ``(cause, message)`` of why it did not run; ``ligaments``,
    ``muscles`` and ``patella`` name its metric columns (:func:`metric_columns`)."""
    row: dict[str, Any] = dict(overrides)
    row.update(dict.fromkeys(metric_columns(ligaments, muscles, patella), math.nan))
    status, cause, detail = Status.COMPLETE, "", ""
    if error is not None:
        status, (cause, detail) = Status.FAILED, error
    if sol is not None and sol.termination is not None:
        status = Status.SUSPECT if sol.status is Status.SUSPECT else Status.FAILED
        cause, detail = sol.termination.cause, sol.termination.message
    if sol is not None and len(sol.t):
        row.update(metrics(sol))
    row.update(status=status, cause=cause, detail=" ".join(detail.split()))
    return row, sol


def metrics(sol: Solution) -> dict[str, float]:
    """The metric columns of a (possibly partial) solution: those of its summary (:meth:`Solution.extremes`).

    Parameters
    ----------
    sol : Solution
        At least one row.

    Returns
    -------
    dict
        Column of :func:`metric_columns` -> value.
    """
    peak, min_flexion = sol.extremes()
    out = {}
    for name, item in peak.items():
        out[f"peak_{name}"], out[f"t_peak_{name}"] = item["value"], item["time"]
    out["min_flexion_deg"] = min_flexion["value"]
    out["t_min_flexion_deg"] = min_flexion["time"]
    out["t_end"] = float(sol.t[-1])
    return out
