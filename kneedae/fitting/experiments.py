"""The experiments of a fit: each a targets set with its own parameter file, checked and prepared.

Several experiments fitted together share the free parameters (their values, start values and bounds
come from the first experiment); everything else of an experiment (its load, initial flexion, body,
step) comes from its own parameter file, so a free value its file gives differently is not used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..api import get_model, load_parameters, make_solver, simulate
from ..errors import FitError, OptionError, ParameterError, SimulationError, TargetError
from ..model import KneeModel
from ..parameters import Parameters, apply_overrides
from ..solution import Solution
from ..solvers import SteppingSolver, time_grid
from ..solvers.grid import SAME_TIME
from .free import FreeError, current_value, fittable_keys
from .targets import Targets, checked_targets

#: Steps the horizon of a fit may have at most: the march and its derivatives take about 10 kB a step
#: (a fit of one parameter over 20,000 steps takes about a second here, ``studies/fit_benchmark.py --large``).
MAX_STEPS = 100_000


@dataclass
class Experiment:
    """One experiment of a fit: target samples and the parameter set they were measured with.

    Attributes
    ----------
    targets : Targets, path to a CSV, or mapping of columns
        As the ``targets`` of :func:`~kneedae.fitting.fit`.
    params : Parameters, path or None
        The experiment's parameter set (a TOML file merged onto the preset); None for the first
        experiment's.
    name : str or None
        For messages and output files; default: the targets file's stem, or ``experiment <i>``.
    """

    targets: Targets | str | Path | Mapping[str, Sequence[float]]
    params: Parameters | str | Path | None = None
    name: str | None = None


@dataclass
class Prepared:
    """An experiment ready to fit: its case, model, checked samples, step grid and the run at the start;
    ``tolerances`` (rtol, atol) where the grid is the frozen step sequence of an error-controlled run."""

    name: str
    params: Parameters
    model: KneeModel
    targets: Targets
    grid: np.ndarray
    start_solution: Solution
    tolerances: tuple[float, float] | None = None


def case_parameters(params: Parameters | str | Path | None, overrides: Any) -> Parameters:
    """A parameter set from a set, a file or the preset, with ``overrides`` applied."""
    if not isinstance(params, Parameters):
        return load_parameters(params, overrides)
    return apply_overrides(params, overrides) if overrides else params


def prepare(experiment: Experiment, params: Parameters, index: int, method: str,
            t_range: Sequence[float] | None, noise_std: Mapping[str, float] | None,
            tolerances: tuple[float, float] | None = None, column_names: Mapping[str, str] | None = None) -> Prepared:
    """Check an experiment's samples against its model and run it once at the start values (with
    ``tolerances`` (rtol, atol): error-controlled, its step sequence frozen as the grid, :func:`frozen_grid`).

    Raises
    ------
    TargetError, ParameterError
        Bad samples (outside the horizon, an unknown column, no sample in ``t_range``), a horizon of
        more than :data:`MAX_STEPS` steps.
    FitError
        The start values do not run.
    """
    model = get_model(params)
    if model.structure.patella and model.structure.compliant:  # its start presses the patella in by Newton here
        key = "contact.law" if model.structure.tibiofemoral_compliant else "patella.contact_law"
        raise ParameterError(key, params[key], "a fit with the patella takes rigid contact (the fit's start does "
                             "not place the patella at a compliant contact's pressed pose)")
    model.initial_pose(params)
    targets = checked_targets(experiment.targets, model, params["simulation.t_end"], column_names)
    if t_range is not None:
        targets = targets.window(t_range)
    if noise_std:  # the levels of the columns this experiment has
        targets = targets.with_noise_levels({c: v for c, v in noise_std.items() if c in targets.columns})
    name = experiment.name or (Path(str(experiment.targets)).stem if isinstance(experiment.targets, (str, Path))
                               else f"experiment {index + 1}")
    grid = grid_for(params, targets)
    try:
        if tolerances is not None:
            start, nodes = frozen_grid(params, method, float(grid[-1]), tolerances)
            if len(nodes) - 1 > MAX_STEPS:
                raise OptionError(f"rtol = {tolerances[0]!r}: the fit's horizon to t = {float(targets.t[-1]):g} s "
                                  f"takes {len(nodes) - 1:,} error-controlled steps, more than the limit of a fit "
                                  f"({MAX_STEPS:,}: its derivatives take about 10 kB a step)")
            return Prepared(name, params, model, targets, nodes, start, tolerances)
        # Its output times are the fit's grid: the set's own step, never refined (a fit's grid stays fixed).
        start = simulate(params, t_end=float(grid[-1]), method=method, refine=False)
    except SimulationError as err:
        where = "" if index == 0 else f" of experiment {name}"
        raise FitError(f"the start values{where} do not run: {err}", "start simulation failed") from None
    return Prepared(name, params, model, targets, start.t, start)


def frozen_grid(params: Parameters, method: str, t_end: float, tolerances: tuple[float, float]
                ) -> tuple[Solution, np.ndarray]:
    """The error-controlled run of ``params`` to ``t_end`` at ``tolerances`` (rtol, atol) and its step nodes (the
    model's declared discontinuities among them): the step sequence a fit with ``rtol`` marches on.

    Raises
    ------
    SimulationError
        The run stopped short.
    """
    solver = make_solver(method, rtol=tolerances[0], atol=tolerances[1])
    assert isinstance(solver, SteppingSolver)
    solution, nodes = solver.error_controlled_steps(get_model(params), params, t_end)
    return solution, nodes[np.concatenate([[True], np.diff(nodes) > 0])]


def grid_for(params: Parameters, targets: Targets) -> np.ndarray:
    """The step grid up to the first point at or after the last sample, and one step more, for the
    contact-force filter at the last sample."""
    full = time_grid(params["simulation.t_end"], params["simulation.dt"])
    n = max(int(np.searchsorted(full, targets.t[-1] - SAME_TIME * full[-1], side="left")), 1)
    if n > MAX_STEPS:
        raise ParameterError("simulation.dt", params["simulation.dt"], f"the fit's horizon to t = "
                             f"{float(targets.t[-1]):g} s is {n:,} steps, more than the limit of a fit ({MAX_STEPS:,}: "
                             f"its derivatives take about 10 kB a step)")
    return full[:min(n + 1, len(full) - 1) + 1]


def check_shared(prepared: list[Prepared], keys: list[str], n_free: int) -> list[str]:
    """Checks across experiments: every free key exists in each, enough values; returns warnings for a free
    key another experiment's file gives differently (its first experiment's value is used)."""
    warnings = []
    first = prepared[0]
    for e in prepared[1:]:
        allowed = fittable_keys(e.model)
        for key in keys:
            if key not in allowed:
                raise FreeError(key, f"not a parameter of experiment {e.name}, whose model has other "
                                                  "ligaments or profiles")
            mine, shared = current_value(e.params, e.model, key), current_value(first.params, first.model, key)
            if mine != shared:
                warnings.append(f"experiment {e.name} gives {key} = {mine:.6g}; a free parameter is shared, so "
                                f"it starts from {first.name}'s {shared:.6g}")
    observations = sum(e.targets.observations for e in prepared)
    if observations <= n_free:
        raise TargetError(f"{first.targets.source}: {observations} target values cannot determine {n_free} "
                          "parameters")
    return warnings
