"""The Python entry point: ``kneedae.simulate``."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from . import parameters
from .model import KneeModel, Structure
from .parameters import Parameters, apply_overrides
from .solution import Solution
from .solvers import NewmarkSolver, Solver

_MODELS: dict[Structure, KneeModel] = {}


def get_model(params: Parameters) -> KneeModel:
    """The built model for ``params``' structure; built on first use, then reused."""
    key = Structure.of(params)
    if key not in _MODELS:
        _MODELS[key] = KneeModel(params)
    return _MODELS[key]


def load_parameters(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
) -> Parameters:
    """Load and fully validate a parameter set: the checks of
    :func:`kneedae.parameters.load_parameters`, then the initial pose, which must have a contact
    point inside both profiles' domains (else :class:`ParameterError` naming
    ``initial.flexion_deg`` or ``initial.tibia_contact``)."""
    params = parameters.load_parameters(path, overrides)
    get_model(params).initial_pose(params)
    return params


def make_solver(method: str = "newmark", **options: Any) -> Solver:
    """A solver by name: ``newmark`` (converged Newton per step), ``newmark-linearised`` (one
    linearisation per step, as in the seed) or ``idas`` (SUNDIALS IDAS on the index-reduced DAE).
    ``options`` go to the solver's constructor (``dt``; ``rtol``/``atol`` for IDAS)."""
    if method == "newmark":
        return NewmarkSolver(**options)
    if method == "newmark-linearised":
        return NewmarkSolver(linearised=True, **options)
    if method == "idas":
        from .solvers.idas import IdasSolver

        return IdasSolver(**options)
    raise ValueError(f"unknown method {method!r}; choose newmark, newmark-linearised or idas")


METHODS = ("newmark", "newmark-linearised", "idas")


def simulate(
    params: Parameters | str | None = None,
    *,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
    method: str = "newmark",
    t_end: float | None = None,
    **options: Any,
) -> Solution:
    """Run the impulse simulation.

    Parameters
    ----------
    params : Parameters, path or None
        A parameter set, a TOML file, or None for the ``paper`` preset.
    overrides : mapping or iterable of "KEY=VALUE", optional
        Dotted-key changes applied on top, e.g. ``{"friction.mu": 0.02}``.
    method : {"newmark", "newmark-linearised", "idas"}, default "newmark"
    t_end : float, optional
        End time (s); default ``simulation.t_end``.
    **options
        Solver options, e.g. ``dt=5e-5`` for Newmark or ``rtol=1e-8`` for IDAS.

    Returns
    -------
    Solution

    Raises
    ------
    ParameterError
        Bad parameters, including an initial pose without contact inside the domains.
    SimulationError
        The run stopped early; ``err.solution`` holds what was computed.
    """
    if not isinstance(params, Parameters):
        params = load_parameters(params, overrides)
    elif overrides:
        params = apply_overrides(params, overrides)
        get_model(params).initial_pose(params)
    model = get_model(params)
    return make_solver(method, **options).solve(model, params, t_end)

