"""One result type for every solver: an immutable :class:`Solution`, with how the run ended."""

from __future__ import annotations

import csv
import dataclasses
import html
import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, cast

import numpy as np

from .errors import OptionError, SimulationError, UnknownName
from .model import (
    BASE_COLUMNS,
    CONSTRAINT_COLUMNS,
    CONTACT_COLUMNS,
    ENERGY_TABLE_COLUMNS,
    PATELLA_CONSTRAINT_COLUMNS,
    PATELLA_TRAJECTORY_COLUMNS,
    PF_CONTACT_COLUMNS,
    VELOCITY_COLUMNS,
)
from .outputs import Staging, finite, json_text
from .parameters import Parameters
from .profiles import fit_report
from .provenance import parameters_digest, versions

__all__ = ["COLUMN_GROUPS", "SOLUTION_FILES", "EventRecord", "Record", "Solution", "SolverStats", "Status",
           "Termination", "load_run"]

#: The files :meth:`Solution.save` writes.
SOLUTION_FILES = ("trajectory.csv", "summary.json")
#: Optional column groups of ``trajectory.csv`` and :meth:`Solution.to_pandas`, after the usual columns.
COLUMN_GROUPS: dict[str, tuple[str, ...]] = {"velocities": VELOCITY_COLUMNS, "energies": ENERGY_TABLE_COLUMNS}


class Record:
    """Read access by name to a frozen dataclass's fields (``stats["steps"]``), and ``as_dict()``."""

    def __getitem__(self, name: str) -> Any:
        if name not in self.keys():
            raise KeyError(name)
        return getattr(self, name)

    def get(self, name: str, default: Any = None) -> Any:
        return getattr(self, name) if name in self.keys() else default

    def keys(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self)]  # type: ignore[arg-type]

    def __contains__(self, name: object) -> bool:
        return name in self.keys()

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON types), as written to summary.json."""
        return {k: _plain(getattr(self, k)) for k in self.keys()}


def _plain(value: Any) -> Any:
    if isinstance(value, Record):
        return value.as_dict()
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True)
class SolverStats(Record):
    """What every solver reports about its work; each solver kind extends it.

    Attributes
    ----------
    steps : int
        Steps taken (the solver's own steps: Newmark's grid steps, IDAS's internal steps).
    compiled : bool
        Whether compiled code ran (False without a C compiler, or when compilation is off).
    """

    steps: int = 0
    compiled: bool = False


class Status(str, Enum):
    """How a run, a sweep's case or a fit ended: one vocabulary of plain strings (``Status.COMPLETE ==
    "complete"``, written as its value to JSON and CSV).

    A run (:attr:`Solution.status`, a sweep's ``status`` column): ``complete`` (it reached its end),
    ``stopped`` (a model event stopped it), ``failed`` (the solver failed) or ``suspect`` (it reached its
    end but its own check says the result is not to be trusted). A fit (``FitResult.status``):
    ``converged`` (the optimizer's convergence test passed) or ``stopped`` (at the iteration or time limit,
    with the best point found).
    """

    COMPLETE = "complete"
    STOPPED = "stopped"
    FAILED = "failed"
    SUSPECT = "suspect"
    CONVERGED = "converged"

    # Equal to its value, so hashed as it: a member and its string are the same key of a dict or Counter.
    __hash__ = str.__hash__

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


@dataclass(frozen=True)
class EventRecord(Record):
    """A model event met during a run: its name (``lift-off``, ``tibia-domain-upper``, ``contact-loss``),
    its cause, the time located inside the step, the value of its quantity there, and whether it ended
    the run (``terminal``; a contact loss or re-contact of compliant contact does not)."""

    name: str
    cause: str
    time: float
    value: float
    terminal: bool = True


@dataclass(frozen=True)
class Termination(Record):
    """Why a run is not complete: a terminal model event (``stopped``), a solver failure (``failed``), or a
    run that reached its end but failed its self-check (``suspect``).

    Attributes
    ----------
    status : Status
    time : float
        The event's located time, or the last time the solver reached (s).
    cause : str
        ``lift-off``, ``domain``, ``newton``, ``idas``, ``non-finite``.
    value : float
        The offending value (N, an abscissa, a step size).
    detail : str
        The explanation.
    """

    status: Status
    time: float
    cause: str
    value: float
    detail: str

    @property
    def message(self) -> str:
        """One line: time, cause, detail and value (the text of the :class:`SimulationError`)."""
        return f"at t = {self.time:.6g} s: {self.cause}: {self.detail} (value {self.value:.6g})"

    def error(self, solution: Solution | None = None) -> SimulationError:
        """The :class:`~kneedae.SimulationError` for this termination, carrying ``solution``."""
        return SimulationError(self.time, self.cause, self.value, self.detail, solution)


def _frozen(array: np.ndarray | None) -> np.ndarray | None:
    if array is None:
        return None
    out = np.asarray(array, dtype=float)
    if out.flags.writeable:
        out = out.copy() if out.base is not None else out
        out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Solution:
    """Time histories of one run, and how it ended. Immutable: arrays are read-only.

    Attributes
    ----------
    t : (n,) array
        Output times (s).
    q, v, a : (n, q) arrays
        Pose, its velocity and acceleration: the tibia's (x0, y0, alpha) first, then those of any further
        moving body of the model (its ``sizes``).
    s : (n, s) array
        Contact abscissae (xc on the femur, xc' on the tibia; then those of any further contact pair).
    N : (n,) array
        Contact force (N); for a model with more than one multiplier (n, N), the tibiofemoral contact force
        first.
    outputs : (n, k) array
        Every output of the model, named by ``output_names``.
    params : Parameters
        The parameter set of the run.
    method : str
        The solver's name (``newmark``, ``idas``, ...).
    settings : Record
        The solver's settings, complete (``settings["dt"]``).
    stats : SolverStats
        The solver's statistics (a typed record per solver kind).
    wall_time : float
        Seconds, from the solver's start to the Solution.
    termination : Termination or None
        None for a complete run.
    events : tuple of EventRecord
        Model events met, in time order (a terminal one ends the run; the others, contact loss and
        re-contact of compliant contact, are recorded and the run goes on).
    load_work, friction_work, damping_work : (n,) arrays or None
        Work of the load, of friction and of the contact's and ligaments' damping from t = 0 (J), when
        the solver integrates it (IDAS does, as quadratures); None otherwise, and :meth:`energy_balance`
        then uses the trapezoidal rule.
    series : mapping of str to (n,) arrays
        Further per-time arrays a solver reports, e.g. IDAS's ``velocity_drift`` (``max |dC/dt|``).
    recorded : mapping
        What a run read back from its files (:func:`load_run`) holds beside its columns: the summary's
        ``max_constraint_residual`` (the constraint columns are not written). Empty for a run just made.

    error_estimate : Record or None
        The run's estimate of its own error (:class:`kneedae.solvers.accuracy.ErrorEstimate`: for a one-step
        method, fixed step or tolerance, the largest errors in flexion and in each force by step doubling; for
        IDAS the tolerances); ``error_estimate`` in summary.json.
    step_choice : Record or None
        How a run whose step was the default's chose it (:class:`kneedae.solvers.accuracy.StepChoice`: the first
        step, the step of this run, the runs made), where its first run's estimate missed the claim and it was
        marched again (:func:`kneedae.simulate`); None where the run kept the step it was given.
        ``step_choice`` in summary.json.

    Two Solutions are equal (``==``) when everything their files hold is equal: the trajectory's columns,
    the parameters, method, settings, statistics, error estimate, step choice, wall time, termination and events.
    """

    t: np.ndarray
    q: np.ndarray
    s: np.ndarray
    N: np.ndarray
    v: np.ndarray
    a: np.ndarray
    outputs: np.ndarray
    output_names: tuple[str, ...]
    ligaments: tuple[str, ...]
    params: Parameters
    method: str
    settings: Record
    stats: SolverStats
    wall_time: float = 0.0
    termination: Termination | None = None
    events: tuple[EventRecord, ...] = ()
    load_work: np.ndarray | None = None
    friction_work: np.ndarray | None = None
    series: Mapping[str, np.ndarray] = field(default_factory=dict)
    damping_work: np.ndarray | None = None
    recorded: Mapping[str, Any] = field(default_factory=dict)
    error_estimate: Record | None = None
    step_choice: Record | None = None
    evaluator: Any = field(default=None, repr=False, compare=False)  # (solution, times) -> outputs, the solver's

    _ARRAYS = ("t", "q", "s", "N", "v", "a", "outputs", "load_work", "friction_work", "damping_work")

    def __post_init__(self) -> None:
        for name in self._ARRAYS:
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        object.__setattr__(self, "series", {k: _frozen(v) for k, v in self.series.items()})
        object.__setattr__(self, "output_names", tuple(self.output_names))
        object.__setattr__(self, "ligaments", tuple(self.ligaments))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Solution):
            return NotImplemented
        # compared as written: a NaN (an IDAS step size of a fixed-step run) is JSON's null in a file
        return (self.method == other.method and self.params == other.params
                and finite(self.settings.as_dict()) == finite(other.settings.as_dict())
                and finite(self.stats.as_dict()) == finite(other.stats.as_dict())
                and self.wall_time == other.wall_time and self.termination == other.termination
                and finite(_as_dict(self.error_estimate)) == finite(_as_dict(other.error_estimate))
                and _as_dict(self.step_choice) == _as_dict(other.step_choice)
                and tuple(self.events) == tuple(other.events) and self.trajectory_columns == other.trajectory_columns
                and np.array_equal(self.trajectory(), other.trajectory(), equal_nan=True))

    __hash__ = None  # type: ignore[assignment]  # mutable arrays inside: equal by value, not hashable

    def __repr__(self) -> str:
        peak, flex = self.extremes()
        lines = [f"Solution({self.method}, {self.status.value}, t = 0 .. {self.t[-1]:.6g} s, {len(self.t)} rows, "
                 f"{self.steps} steps, {self.wall_time * 1e3:.1f} ms)",
                 f"  peak contact force {peak['contact_force']['value']:.2f} N at t = "
                 f"{peak['contact_force']['time']:.4f} s",
                 "  peak ligament forces "
                 + ", ".join(f"{m} {peak[f'force_{m}']['value']:.2f} N" for m in self.ligaments),
                 f"  minimum flexion {flex['value']:.3f} deg at t = {flex['time']:.4f} s"]
        if "pf_contact_force" in peak:  # the patella's two forces, as the summary gives them
            lines.insert(3, f"  peak patellofemoral force {peak['pf_contact_force']['value']:.2f} N, tendon "
                            f"{peak['tendon_force']['value']:.2f} N")
        if self.termination is not None:
            lines.append(f"  {self.termination.message}")
        lines.append(f"  columns: {', '.join(self.trajectory_columns[:6])}, ... ({len(self.trajectory_columns)}; "
                     "sol[name], sol.to_pandas())")
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """The :meth:`__repr__` lines as a small HTML table (notebooks)."""
        head, *rest = repr(self).splitlines()
        rows = "".join(f"<tr><td>{html.escape(line.strip())}</td></tr>" for line in rest)
        return f"<table><caption>{html.escape(head)}</caption>{rows}</table>"

    # --- how it ended -------------------------------------------------------------------------

    @property
    def status(self) -> Status:
        """``complete``, ``stopped`` (a model event) or ``failed`` (the solver)."""
        return Status.COMPLETE if self.termination is None else self.termination.status

    @property
    def complete(self) -> bool:
        return self.termination is None

    @property
    def error(self) -> str | None:
        """The termination's one-line message, None for a complete run."""
        return None if self.termination is None else self.termination.message

    # --- reading -----------------------------------------------------------------------------

    def __getitem__(self, name: str) -> np.ndarray:
        """An output column by name, e.g. ``sol["force_MC"]`` or ``sol["flexion_deg"]``, or a column of
        :meth:`columns`' groups the outputs do not hold (the velocities ``sol["vx0"]``, an energy)."""
        if name == "t":
            return self.t
        if name in self.output_names:
            return self.outputs[:, self.output_names.index(name)]
        if name in VELOCITY_COLUMNS and "velocities" in self.column_groups:
            return self.v[:, VELOCITY_COLUMNS.index(name)]
        if name in ENERGY_TABLE_COLUMNS and "energies" in self.column_groups:
            return self.energies()[name]
        raise UnknownName(name, "output", lambda: ["t", *self.output_names, *(
            c for group in self.column_groups for c in COLUMN_GROUPS[group] if c not in self.output_names)])

    def evaluate(self, t: Any, name: str | None = None) -> np.ndarray:
        """The outputs at times ``t`` inside the run, on the solver's own interpolant between its steps (a one-step
        method's: Newmark's quadratic, generalised-alpha's cubic Hermite in q and v; IDAS's cubic Hermite between
        its output times), as the event location reads them. Where the output rows are not the steps
        (error-controlled steps, output times ``t_eval``), between the steps themselves, with a and N of the
        index-1 system there, as those rows were read.

        Parameters
        ----------
        t : float or array of float
            Times (s) within ``[t[0], t[-1]]``.
        name : str, optional
            One output (``"flexion_deg"``, ``"force_MC"``, ...); default every output, columns by
            :attr:`output_names`.

        Returns
        -------
        numpy.ndarray
            ``(m, k)`` outputs, or the ``(m,)`` column of ``name``.
        """
        if self.evaluator is None:
            raise ValueError("this solution carries no interpolant (it was not made by a solver)")
        if name is not None and name not in self.output_names:
            raise UnknownName(name, "output", lambda: list(self.output_names))
        times = np.atleast_1d(np.asarray(t, dtype=float))
        if times.size == 0 or not np.all((times >= self.t[0]) & (times <= self.t[-1])):
            raise OptionError(f"evaluate: times must lie within the run [{self.t[0]:g}, {self.t[-1]:g}] s")
        out = np.asarray(self.evaluator(self, times))
        if name is None:
            return out
        return out[:, self.output_names.index(name)]

    def truncated(self, n: int) -> Solution:
        """The first ``n`` rows, as a new Solution."""
        arrays = {k: getattr(self, k)[:n] for k in self._ARRAYS if getattr(self, k) is not None}
        return dataclasses.replace(self, **arrays, series={k: v[:n] for k, v in self.series.items()})

    @property
    def steps(self) -> int:
        return int(self.stats.steps)

    @property
    def trajectory_columns(self) -> list[str]:
        """Columns of ``trajectory.csv``, in order: the paper's, then ``penetration`` and
        ``penetration_rate`` under a compliant contact law, ``strain_<name>`` for every ligament when
        one follows the Blankevoort law, ``force_<name>``, ``length_<name>`` of every muscle, and the patella's
        columns with a ``[patella]`` table (docs/model.md#the-patella), ``pf_penetration`` and
        ``pf_penetration_rate`` last under a compliant patellofemoral law."""
        extra = list(CONTACT_COLUMNS) if self.params["contact.law"] != "rigid" else []
        if any(self.params[f"ligaments.{m}.law"] != "quadratic" for m in self.ligaments):
            extra += [f"strain_{m}" for m in self.ligaments]
        muscles = self.params.muscle_names
        extra += [f"force_{m}" for m in muscles] + [f"length_{m}" for m in muscles]
        if self.params.has_patella:
            extra += list(PATELLA_TRAJECTORY_COLUMNS)
            extra += list(PF_CONTACT_COLUMNS) if self.params["patella.contact_law"] != "rigid" else []
        return (["t"] + list(BASE_COLUMNS) + [f"length_{m}" for m in self.ligaments]
                + [f"force_{m}" for m in self.ligaments] + extra)

    def trajectory(self) -> np.ndarray:
        """The ``trajectory.csv`` table as an array."""
        return np.column_stack([self[c] for c in self.trajectory_columns])

    @property
    def constraint_residual(self) -> np.ndarray:
        """Largest absolute constraint residual at each output time (m, rad)."""
        names = CONSTRAINT_COLUMNS + (PATELLA_CONSTRAINT_COLUMNS if self.params.has_patella else ())
        return np.max(np.abs(np.column_stack([self[c] for c in names])), axis=1)

    def works(self) -> dict[str, np.ndarray]:
        """The work from t = 0 (J) of the load, of friction and of the contact's and ligaments' damping: the
        solver's own quadratures when it has them (IDAS), else the trapezoidal integral of the model's powers
        over the output grid."""

        def integral(power: np.ndarray) -> np.ndarray:
            return np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(self.t))])

        if self.load_work is not None and self.friction_work is not None:
            damping = self.damping_work if self.damping_work is not None else np.zeros_like(self.t)
            return {"load_work": self.load_work, "friction_work": self.friction_work, "damping_work": damping}
        return {name: integral(self[power]) for name, power in
                (("load_work", "load_power"), ("friction_work", "friction_power"), ("damping_work", "damping_power"))}

    def energies(self) -> dict[str, np.ndarray]:
        """The energy columns (J), each from the model's outputs: ``kinetic_energy``, ``ligament_energy``,
        ``contact_energy`` (the cartilage's under compliant contact), ``gravity_energy``, the works of
        :meth:`works`, and ``energy_balance`` (:meth:`energy_balance`: the sum of the energies minus the works,
        from its value at t = 0; zero for the exact solution without friction and damping)."""
        if all(c in self.output_names for c in ENERGY_TABLE_COLUMNS):  # read back from a file that has them
            return {c: self[c] for c in ENERGY_TABLE_COLUMNS}
        self._needs_energies()
        contact = self["contact_energy"]
        out = {"kinetic_energy": self["kinetic_energy"], "ligament_energy": self["strain_energy"] - contact,
               "contact_energy": contact, "gravity_energy": self["potential_energy"], **self.works()}
        out["energy_balance"] = self.energy_balance()
        return out

    def _needs_energies(self) -> None:
        """OptionError where the model's energy outputs are absent: a run read back from a trajectory.csv written
        without the ``energies`` group."""
        if "strain_energy" not in self.output_names:  # the model's own output, never a file's column
            raise OptionError("this solution has no energy columns: it was read back from a trajectory.csv written "
                              "without them; save the run with the energies group (sol.save(out, ['energies'])) "
                              "to read its energies back")

    @property
    def column_groups(self) -> list[str]:
        """The groups of :data:`COLUMN_GROUPS` this Solution has (a run read back from a file without them
        has not)."""
        have = []
        if np.all(np.isfinite(self.v)):
            have.append("velocities")
        if "kinetic_energy" in self.output_names or all(c in self.output_names for c in ENERGY_TABLE_COLUMNS):
            have.append("energies")
        return have

    def columns(self, extra: tuple[str, ...] | list[str] | None = ()) -> dict[str, np.ndarray]:
        """The trajectory's columns by name, then those of the groups ``extra`` (:data:`COLUMN_GROUPS`:
        ``velocities`` -- ``vx0, vy0`` (m/s), ``valpha`` (rad/s) -- and ``energies`` (J); None: every group
        the Solution has, :attr:`column_groups`)."""
        out = {c: self[c] for c in self.trajectory_columns}
        for group in self.column_groups if extra is None else extra:
            if group not in COLUMN_GROUPS:
                raise KeyError(f"unknown column group {group!r}; choose {', '.join(COLUMN_GROUPS)}")
            if group == "velocities":
                out.update(zip(VELOCITY_COLUMNS, self.v.T))
            else:
                out.update(self.energies())
        return out

    def to_pandas(self, extra: tuple[str, ...] | list[str] | None = None) -> Any:
        """The run as a :class:`pandas.DataFrame` indexed by ``t`` (s): the trajectory's columns, then the
        velocities and energies (``extra``; default: those it has, see :meth:`columns`). Needs pandas (``pip install
        '.[pandas]'`` in a copy of kneedae, or ``pip install pandas``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Solution.to_pandas needs pandas: pip install '.[pandas]' in a copy of kneedae "
                              "(or pip install pandas)") from None
        frame = pd.DataFrame(self.columns(extra)).set_index("t")
        frame.attrs.update({"method": self.method, "status": self.status.value})
        return frame

    def to_xarray(self, extra: tuple[str, ...] | list[str] | None = None) -> Any:
        """The run as an :class:`xarray.Dataset` over the dimension ``t`` (needs xarray)."""
        try:
            import xarray as xr
        except ImportError:
            raise ImportError("Solution.to_xarray needs xarray: pip install xarray") from None
        columns = self.columns(extra)
        t = columns.pop("t")
        return xr.Dataset({k: ("t", v) for k, v in columns.items()}, coords={"t": t},
                          attrs={"method": self.method, "status": self.status.value})

    #: The standard figures :meth:`plot` draws, by name: those ``kneedae simulate`` writes (``patella`` for a set with
    #: a ``[patella]`` table only).
    FIGURES = ("motion", "ligament_forces", "contact_vs_flexion", "patella")

    def plot(self, figure: str = "motion", path: str | Path | None = None, fmt: str | None = None, *,
             ax: Any = None) -> Any:
        """One of the standard figures of the run, as ``kneedae simulate`` writes it (needs matplotlib).

        Parameters
        ----------
        figure : {"motion", "ligament_forces", "contact_vs_flexion", "patella"}, default "motion"
            ``motion``: flexion, contact points and the applied load against time; ``ligament_forces``: each
            ligament's force against time; ``contact_vs_flexion``: contact and friction force against flexion;
            ``patella`` (a run with the patella): the patellofemoral, tendon and quadriceps forces against time, the
            tendon-to-quadriceps ratio, the tendon's angle and its moment arm against flexion.
        path : str or Path, optional
            Where to write the figure; default: not written.
        fmt : {"png", "svg", "pdf"}, optional
            Replaces ``path``'s suffix.
        ax : Axes, optional
            Draw into these (as many as the figure has panels: 3, 1, 2, 4) instead of a new figure.

        Returns
        -------
        matplotlib.figure.Figure
            The figure drawn (written to ``path`` too when it is given).
        """
        # The one call from results up to the figures, a convenience for ``kneedae.plots.series.plot_<figure>``.
        from .errors import OptionError
        from .plots import series

        if figure not in self.FIGURES:
            raise OptionError(f"figure {figure!r}: unknown; choose one of {', '.join(self.FIGURES)}")
        draw = getattr(series, f"plot_{figure}")
        return draw(self, path, fmt, ax=ax)

    def energy_balance(self) -> np.ndarray:
        """Kinetic + strain + potential energy minus the work of load, friction and damping, from t = 0 (J).

        The strain energy is the ligaments' and, under compliant contact, the cartilage's; the damping is
        the contact's and the Blankevoort ligaments' (both zero under the paper's laws). The work is the
        solver's own quadrature when it has one (:attr:`load_work`), else the trapezoidal integral of the
        powers over the output grid, whose error (about 5e-7 J on the default grid) is then part of the
        balance. Without friction and damping it is constant for the exact solution.
        """
        if "energy_balance" in self.output_names:  # read back from a file that has the energies' group
            return self["energy_balance"]
        self._needs_energies()
        energy = self["kinetic_energy"] + self["strain_energy"] + self["potential_energy"]
        if self.load_work is not None and self.friction_work is not None:
            work = self.load_work + self.friction_work
            if self.damping_work is not None:
                work = work + self.damping_work
        else:
            power = self["load_power"] + self["friction_power"] + self["damping_power"]
            work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(self.t))])
        return energy - work - energy[0]

    # --- files -------------------------------------------------------------------------------

    def extremes(self) -> tuple[dict[str, dict[str, float]], dict[str, float]]:
        """The peak of the contact force, of each ligament's force and of each muscle's (and with the patella, of
        the patellofemoral contact force and the tendon's), and the minimum flexion,
        each as ``{"value": ..., "time": ...}`` (the first time it is reached): ``(peaks by column, min flexion)``."""
        peak = {}
        muscles = self.params.muscle_names
        patella = ["pf_contact_force", "tendon_force"] if self.params.has_patella else []
        for name in ["contact_force"] + [f"force_{m}" for m in (*self.ligaments, *muscles)] + patella:
            values = self[name]
            i = int(np.argmax(values))
            peak[name] = {"value": float(values[i]), "time": float(self.t[i])}
        flex = self["flexion_deg"]
        i_min = int(np.argmin(flex))
        return peak, {"value": float(flex[i_min]), "time": float(self.t[i_min])}

    def hyperextension(self) -> dict[str, float] | None:
        """Where the knee is hyperextended (flexion below 0 deg): ``{"from": first time (s), "min_flexion_deg":
        the least flexion, "time": its time}``, or None when the flexion stays >= 0 deg."""
        flex = self["flexion_deg"]
        below = np.flatnonzero(flex < 0)
        if not len(below):
            return None
        i_min = int(np.argmin(flex))
        return {"from": float(self.t[below[0]]), "min_flexion_deg": float(flex[i_min]), "time": float(self.t[i_min])}

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json``.

        With the run's status, settings, peaks and statistics, the hyperextension (:meth:`hyperextension`:
        None, or where the flexion is below 0 deg), the events met (``events``: name, cause,
        time, value, terminal), the residuals of the profiles fitted to points (``profile_fit``, empty
        for profiles given by coefficients; :func:`kneedae.profiles.fit_report`), ``versions`` (kneedae,
        CasADi, numpy, Python) and ``parameters_digest``, the SHA-256 of the canonical JSON of the
        parameters (:func:`kneedae.provenance.parameters_digest`).
        """
        peak, min_flexion = self.extremes()
        return {
            "status": "complete" if self.complete else "suspect" if self.status is Status.SUSPECT else "incomplete",
            "error": self.error,
            "termination": None if self.termination is None else self.termination.as_dict(),
            "events": [e.as_dict() for e in self.events],
            "solver": self.method,
            "settings": self.settings.as_dict(),
            "steps": self.steps,
            "t_end": float(self.t[-1]),
            "wall_time_s": self.wall_time,
            "peak": peak,
            "min_flexion_deg": min_flexion,
            "hyperextension": self.hyperextension(),
            "max_constraint_residual": self._constraint_residual(),
            "profile_fit": fit_report(self.params.data),
            "stats": self.stats.as_dict(),
            "error_estimate": None if self.error_estimate is None else self.error_estimate.as_dict(),
            "step_choice": _as_dict(self.step_choice),
            "versions": versions(),
            "parameters_digest": parameters_digest(self.params.data),
            "parameters": self.params.data,
        }

    def _constraint_residual(self) -> float:
        if "constraint_x" not in self.output_names:  # read back from files: as the summary recorded it
            return float(self.recorded.get("max_constraint_residual", math.nan))
        return float(np.max(self.constraint_residual))

    def to_csv(self, path: str | Path, extra: tuple[str, ...] | list[str] = ()) -> None:
        """Write ``trajectory.csv``: the columns of :attr:`trajectory_columns`, SI units, then those of the
        groups ``extra`` (:meth:`columns`)."""
        columns = self.columns(extra)
        with open(path, "w", newline="") as handle:
            csv.writer(handle).writerow(list(columns))
            # repr: the shortest text that reads back to the same float; on Python floats (tolist), not numpy's
            rows = np.column_stack(list(columns.values())).tolist()
            handle.write("".join(",".join(map(repr, row)) + "\r\n" for row in rows))

    def save(self, out_dir: str | Path, extra: tuple[str, ...] | list[str] = ()) -> dict[str, Path]:
        """Write ``trajectory.csv`` (with the column groups ``extra``, see :meth:`columns`) and
        ``summary.json`` into ``out_dir`` (created if needed); :func:`load_run` reads them back.

        Both appear whole or not at all: they are written beside ``out_dir`` and moved in,
        ``summary.json`` last. Non-finite numbers are written as ``null`` (JSON has no NaN).

        Returns
        -------
        dict
            ``{"trajectory": path, "summary": path}``.

        Raises
        ------
        OSError
            The folder cannot be written; then neither file is in ``out_dir``, and an earlier pair
            there is removed, so that no summary outlives the trajectory it described.
        """
        if not isinstance(out_dir, (str, os.PathLike)) or str(out_dir) == "":
            raise OptionError(f"out_dir = {out_dir!r}: expected a folder's path (\".\" for the current folder)")
        out = Path(out_dir)
        with Staging(out, SOLUTION_FILES, last="summary.json") as stage:
            self.to_csv(stage.folder / "trajectory.csv", extra)
            (stage.folder / "summary.json").write_text(json_text(self.summary()))
        return {"trajectory": out / "trajectory.csv", "summary": out / "summary.json"}


def _as_dict(record: Record | None) -> dict[str, Any] | None:
    return None if record is None else record.as_dict()


def _record(name: str, data: Mapping[str, Any]) -> Record:
    """A read-only record of ``data``'s items (a run's settings or statistics read back from its summary)."""
    kind = dataclasses.make_dataclass(name, list(data), bases=(Record,), frozen=True)
    return kind(**data)


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)  # JSON writes a non-finite number as null


def load_run(folder: str | Path) -> Solution:
    """The run written into ``folder`` (by ``kneedae simulate --out`` or :meth:`Solution.save`), read back.

    The result equals (``==``) the Solution that was written: its columns are those of ``trajectory.csv``
    (``sol["force_MC"]``, :meth:`Solution.to_pandas`), its parameters, method, settings, statistics, status
    and events those of ``summary.json``. The velocities are those of the ``velocities`` columns when the
    file has them (``kneedae simulate --columns velocities``), else NaN, as are the accelerations.

    Raises
    ------
    FileNotFoundError
        ``folder`` has no ``summary.json`` or ``trajectory.csv``.
    ValueError
        A file that is not what a run writes (one line naming it).
    """
    if not isinstance(folder, (str, os.PathLike)):
        raise OptionError(f"folder = {folder!r}: expected the path of a folder a run was written into")
    folder = Path(folder)
    summary_path, table_path = folder / "summary.json", folder / "trajectory.csv"
    for path in (summary_path, table_path):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found; a run's folder holds summary.json and trajectory.csv")
    try:
        summary = json.loads(summary_path.read_text())
        params = Parameters(summary["parameters"])
        with open(table_path, newline="") as handle:
            rows = list(csv.reader(handle))
        header, table = rows[0], np.array([[float(x) for x in row] for row in rows[1:] if row], dtype=float)
    except (KeyError, TypeError, ValueError, IndexError, UnicodeDecodeError) as err:
        raise ValueError(f"{folder}: not a run written by kneedae ({type(err).__name__}: {err})") from None
    if table.ndim != 2 or table.shape[1] != len(header) or header[0] != "t":
        raise ValueError(f"{table_path}: not a trajectory table (a column t first, rows of equal length)")
    col = {name: table[:, k] for k, name in enumerate(header)}
    n = len(table)
    nan = np.full(n, math.nan)
    end = summary.get("termination")
    termination = None if end is None else Termination(Status(end["status"]), _number(end["time"]), end["cause"],
                                                       _number(end["value"]), end["detail"])
    events = tuple(EventRecord(e["name"], e["cause"], _number(e["time"]), _number(e["value"]), e["terminal"])
                   for e in summary.get("events", []))
    names = tuple(h for h in header if h != "t")
    q, s, N = ["x0", "y0", "alpha"], ["xc", "xc_tibia"], ["contact_force"]
    if params.has_patella:  # the patella's pose, abscissae and forces (docs/model.md#the-patella)
        q, s = q + ["xp", "yp", "beta"], s + ["trochlea_abscissa", "patella_abscissa"]
        N += ["pf_contact_force"] + (["tendon_force"] if params["patella.tendon_law"] == "inextensible" else [])
    return Solution(
        t=col["t"], q=np.column_stack([col[c] for c in q]), s=np.column_stack([col[c] for c in s]),
        N=col["contact_force"] if len(N) == 1 else np.column_stack([col[c] for c in N]),
        v=np.column_stack([col.get(c, nan) for c in VELOCITY_COLUMNS] + [nan] * (len(q) - 3)),
        a=np.column_stack([nan] * len(q)),
        outputs=np.column_stack([col[h] for h in names]), output_names=names, ligaments=tuple(params.ligament_names),
        params=params, method=summary["solver"], settings=_record("Settings", summary["settings"]),
        stats=cast(SolverStats, _record("Stats", summary["stats"])), wall_time=float(summary["wall_time_s"]),
        termination=termination, events=events,
        error_estimate=_record("ErrorEstimate", summary["error_estimate"]) if summary.get("error_estimate") else None,
        step_choice=_record("StepChoice", summary["step_choice"]) if summary.get("step_choice") else None,
        recorded={"max_constraint_residual": _number(summary.get("max_constraint_residual"))},
    )
