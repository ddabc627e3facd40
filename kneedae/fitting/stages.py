"""What the stages of a fit hand on to each other (:func:`kneedae.fitting.fit` sets up, estimates, then
computes the covariance; :mod:`kneedae.fitting.report` assembles the result from them)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .engines import EngineSpec, Solve
from .experiments import Prepared
from .free import FreeParameter

#: Two starts reached the same optimum when their objectives agree to this (relative, and absolute in
#: units of the objective, half the weighted sum of squares).
SAME_OPTIMUM = 1e-6


@dataclass
class Setup:
    """A fit's method, optimizer, experiments, free parameters and warnings, fixed before its solves."""

    method: str
    optimizer: str
    experiments: list[Prepared]
    free: list[FreeParameter]
    warnings: list[str]
    tolerances: tuple[float, float] | None = None

    def spec(self, max_iter: int, ipopt_options: Mapping[str, Any] | None) -> EngineSpec:
        """What builds the fit's optimiser on the experiments' grids."""
        return EngineSpec(self.method, self.optimizer, [(e.params, e.targets, e.grid) for e in self.experiments],
                          self.free, max_iter, dict(ipopt_options or {}), [e.tolerances for e in self.experiments])

    @property
    def observations(self) -> int:
        return sum(e.targets.observations for e in self.experiments)

    @property
    def all_given(self) -> bool:
        return all(all(e.targets.given_std) for e in self.experiments)


@dataclass
class Estimate:
    """What the solves found: the best solve, its noise levels, and every start's result.

    Attributes
    ----------
    best : Solve
    sigmas : list of (m, c) arrays
        Each experiment's noise levels: the weights of the objective the best solve minimised.
    reported : list of (m, c) arrays
        The levels re-estimated after it (the same once they settled).
    solves, iterations : int
        Solves and iterations along the best start's path.
    points : (n, k) array
        The scaled start points.
    runs : list of Solve
        Each start's result, with the final weights.
    """

    best: Solve
    sigmas: list[np.ndarray]
    reported: list[np.ndarray]
    solves: int
    iterations: int
    points: np.ndarray
    runs: list[Solve]


@dataclass
class Covariance:
    """The Gauss-Newton statistics at the best fit (scaled variables)."""

    se: np.ndarray
    correlation: np.ndarray
    warnings: list[str]
    step: np.ndarray
    quantile: float
    dof: int
    objective: float
    sensitivity: np.ndarray
