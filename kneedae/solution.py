"""One result type for every solver."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .model import BASE_COLUMNS, CONSTRAINT_COLUMNS, KneeModel
from .parameters import Parameters


class SimulationError(RuntimeError):
    """A run stopped before its end: a solver failure, lift-off or a contact point off its profile.

    Attributes
    ----------
    time : float
        Time (s) at which the run could not go on.
    cause : str
        Short name of the cause (``"lift-off"``, ``"domain"``, ``"newton"``, ``"idas"``).
    value : float
        The offending value (N for lift-off, the abscissa for a domain exit, the step size or
        residual for a solver failure).
    solution : Solution or None
        What was computed up to the last good time, marked incomplete.
    """

    def __init__(self, time: float, cause: str, value: float, detail: str, solution: Solution | None = None):
        self.time, self.cause, self.value, self.detail = time, cause, value, detail
        self.solution = solution
        super().__init__(f"at t = {time:.6g} s: {cause}: {detail} (value {value:.6g})")


@dataclass
class Solution:
    """Time histories of one run.

    Attributes
    ----------
    t : (n,) array
        Output times (s).
    q, v, a : (n, 3) arrays
        Pose (x0, y0, alpha), its velocity and acceleration.
    s : (n, 2) array
        Contact abscissae (xc on the femur, xc' on the tibia).
    N : (n,) array
        Contact force (N).
    outputs : (n, k) array
        Every output of the model, named by ``output_names``.
    """

    t: np.ndarray
    q: np.ndarray
    s: np.ndarray
    N: np.ndarray
    v: np.ndarray
    a: np.ndarray
    outputs: np.ndarray
    output_names: list[str]
    ligaments: list[str]
    params: Parameters
    method: str
    settings: dict[str, Any]
    wall_time: float = 0.0
    stats: dict[str, Any] = field(default_factory=dict)
    complete: bool = True
    error: str | None = None
    #: Work of the load and of friction from t = 0 (J), when the solver integrates it (IDAS does,
    #: as quadratures); None otherwise, and :meth:`energy_balance` then uses the trapezoidal rule.
    load_work: np.ndarray | None = None
    friction_work: np.ndarray | None = None
    #: Further per-time arrays a solver reports, e.g. IDAS's ``velocity_drift`` (max |dC/dt|).
    series: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def from_states(cls, model: KneeModel, params: Parameters, t, q, s, N, v, a, outputs: np.ndarray | None = None,
                    **info) -> Solution:
        """Evaluate every model output on the given states (one mapped call), unless the solver
        passes them already evaluated as ``outputs`` (n, k), in the order of ``model.output_names``."""
        t = np.asarray(t, dtype=float)
        if outputs is None:
            p = model.parameter_vector(params)
            l = model.reference_lengths(params)  # noqa: E741
            y = np.array(model.outputs(q.T, s.T, np.asarray(N)[None, :], v.T, t[None, :], p, l)).T
        else:
            y = outputs
        return cls(t, q, s, np.asarray(N, float), v, a, y, list(model.output_names), list(model.ligaments),
                   params, **info)

    def __getitem__(self, name: str) -> np.ndarray:
        """An output column by name, e.g. ``sol["force_MC"]`` or ``sol["flexion_deg"]``."""
        if name == "t":
            return self.t
        try:
            return self.outputs[:, self.output_names.index(name)]
        except ValueError:
            raise KeyError(name) from None

    def truncated(self, n: int) -> Solution:
        """The first ``n`` rows."""
        names = ("t", "q", "s", "N", "v", "a", "outputs", "load_work", "friction_work")
        arrays = {k: getattr(self, k)[:n] for k in names if getattr(self, k) is not None}
        arrays["series"] = {k: v[:n] for k, v in self.series.items()}
        return Solution(**{**self.__dict__, **arrays})

    @property
    def steps(self) -> int:
        return int(self.stats.get("steps", len(self.t) - 1))

    @property
    def trajectory_columns(self) -> list[str]:
        """Columns of ``trajectory.csv``, in order."""
        return (["t"] + list(BASE_COLUMNS) + [f"length_{m}" for m in self.ligaments]
                + [f"force_{m}" for m in self.ligaments])

    def trajectory(self) -> np.ndarray:
        """The ``trajectory.csv`` table as an array."""
        return np.column_stack([self[c] for c in self.trajectory_columns])

    @property
    def constraint_residual(self) -> np.ndarray:
        """Largest absolute constraint residual at each output time (m, rad)."""
        return np.max(np.abs(np.column_stack([self[c] for c in CONSTRAINT_COLUMNS])), axis=1)

    def energy_balance(self) -> np.ndarray:
        """Kinetic + strain + potential energy minus the work of load and friction, from t = 0 (J).

        The work is the solver's own quadrature when it has one (:attr:`load_work`), else the
        trapezoidal integral of the powers over the output grid, whose error (about 5e-7 J on the
        default grid) is then part of the balance. With mu = 0 it is constant for the exact solution.
        """
        energy = self["kinetic_energy"] + self["strain_energy"] + self["potential_energy"]
        if self.load_work is not None and self.friction_work is not None:
            work = self.load_work + self.friction_work
        else:
            power = self["load_power"] + self["friction_power"]
            work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(self.t))])
        return energy - work - energy[0]

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json``."""
        peak = {}
        for name in ["contact_force"] + [f"force_{m}" for m in self.ligaments]:
            values = self[name]
            i = int(np.argmax(values))
            peak[name] = {"value": float(values[i]), "time": float(self.t[i])}
        flex = self["flexion_deg"]
        i_min = int(np.argmin(flex))
        return {
            "status": "complete" if self.complete else "incomplete",
            "error": self.error,
            "solver": self.method,
            "settings": self.settings,
            "steps": self.steps,
            "t_end": float(self.t[-1]),
            "wall_time_s": self.wall_time,
            "peak": peak,
            "min_flexion_deg": {"value": float(flex[i_min]), "time": float(self.t[i_min])},
            "max_constraint_residual": float(np.max(self.constraint_residual)),
            "stats": self.stats,
            "parameters": self.params.data,
        }

    def to_csv(self, path: str | Path) -> None:
        """Write ``trajectory.csv``: the columns of :attr:`trajectory_columns`, SI units."""
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(self.trajectory_columns)
            for row in self.trajectory():
                writer.writerow([repr(float(x)) for x in row])

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``trajectory.csv`` and ``summary.json`` into ``out_dir``; returns their paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"trajectory": out / "trajectory.csv", "summary": out / "summary.json"}
        self.to_csv(paths["trajectory"])
        paths["summary"].write_text(json.dumps(self.summary(), indent=2) + "\n")
        return paths
