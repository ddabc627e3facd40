"""The Python entry points: :func:`simulate`, :func:`make_solver`, :func:`load_parameters`."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from . import parameters
from .cache import default_cache
from .errors import OptionError
from .model import KneeModel
from .parameters import Parameters, apply_overrides
from .solution import Solution
from .solvers import GeneralizedAlphaSolver, HHTSolver, IdasSolver, NewmarkSolver, Solver
from .solvers.base import OnFailure
from .values import plain

#: The solvers by method name: a factory taking the solver's options as keywords.
SOLVERS: dict[str, Callable[..., Solver]] = {
    "newmark": NewmarkSolver,
    "newmark-linearised": lambda **options: NewmarkSolver(linearised=True, **options),
    "generalized-alpha": GeneralizedAlphaSolver,
    "hht": HHTSolver,
    "idas": IdasSolver,
}
METHODS = tuple(SOLVERS)
#: The method of ``simulate``, ``fit`` and the command line when none is named (see docs/integrators.md,
#: "Choosing an integrator" for the measurements behind it).
DEFAULT_METHOD = "generalized-alpha"


def get_model(params: Parameters) -> KneeModel:
    """The built model for ``params``' structure, from the default cache (built on first use)."""
    return default_cache().model(params)


def load_parameters(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
) -> Parameters:
    """Load and fully validate a parameter set.

    The checks of :func:`kneedae.parameters.load_parameters`, then the initial pose, which must have
    a contact point inside both profiles' domains.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file merged onto the ``paper`` preset; default: the preset alone.
    overrides : mapping or iterable of "KEY=VALUE", optional
        Dotted keys applied last.

    Raises
    ------
    ParameterError
        Naming the key and the value (``initial.flexion_deg`` or ``initial.tibia_contact`` when
        there is no contact), or ``file`` for a file that cannot be read.
    """
    params = parameters.load_parameters(path, overrides)
    get_model(params).initial_pose(params)
    return params


def make_solver(method: str = DEFAULT_METHOD, **options: Any) -> Solver:
    """A solver by name, with its options as keywords.

    Parameters
    ----------
    method : str, default :data:`DEFAULT_METHOD`
        ``newmark``: average acceleration, converged Newton per step; ``newmark-linearised``: one
        linearisation per step, as in the paper; ``generalized-alpha``: the damped generalised-alpha
        method (option ``rho_inf``); ``hht``: HHT-alpha (option ``alpha``); ``idas``: SUNDIALS IDAS on
        the index-reduced DAE.
    **options
        The fields of the solver's settings (``dt``, ``compiled``; ``abstol``, ``max_iter``, ...
        for Newmark; ``rtol``, ``atol``, ``omega``, ... for IDAS).

    Raises
    ------
    OptionError
        An unknown method, an unknown option or a value out of its range.
    """
    factory = SOLVERS.get(method)
    if factory is None:
        raise OptionError(f"unknown method {method!r}; choose {', '.join(METHODS)}")
    return factory(**{name: plain(value) for name, value in options.items()})  # numpy numbers as Python's


def simulate(
    params: Parameters | str | Path | None = None,
    *,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
    method: str = DEFAULT_METHOD,
    t_end: float | None = None,
    on_failure: OnFailure = "raise",
    t_eval: Sequence[float] | None = None,
    refine: bool = True,
    **options: Any,
) -> Solution:
    """Run the impulse simulation.

    Parameters
    ----------
    params : Parameters, path or None
        A parameter set, a TOML file, or None for the ``paper`` preset.
    overrides : mapping or iterable of "KEY=VALUE", optional
        Dotted-key changes applied on top, e.g. ``{"friction.mu": 0.02}``.
    method : str, default :data:`DEFAULT_METHOD`
        One of :data:`METHODS` (see :func:`make_solver`).
    t_end : float, optional
        End time (s); default ``simulation.t_end``.
    on_failure : {"raise", "return"}, default "raise"
        A run that stops short raises :class:`~kneedae.SimulationError` (with ``err.solution``),
        or returns its partial solution (``sol.status`` is ``stopped`` or ``failed``).
    t_eval : sequence of float, optional
        Output times, apart from the step (increasing from 0); default the grid of ``simulation.dt``. Without
        ``t_end``, the run ends at the last of them (which may lie beyond ``simulation.t_end``); with it, they
        must lie within it.
    refine : bool, default True
        Where the step is the default's (no ``dt`` option, ``simulation.dt`` the presets' 1e-4 s; a fixed-step
        one-step method) and the run's error estimate misses the accuracy claim, march it again at the step the
        estimate advises, at most twice (:meth:`~kneedae.solvers.base.Solver.solve`): ``sol.step_choice`` then
        records the first step, the step used (also ``sol.settings["dt"]``) and the runs made. A given ``dt``,
        or a ``simulation.dt`` of another value, is never changed. False: the one run at the default step.
    **options
        Solver options: ``dt=5e-5`` (a fixed step), ``rtol=1e-6`` (error-controlled steps, for every
        method), ``rho_inf``, ``alpha``, ...

    Returns
    -------
    Solution

    Raises
    ------
    ParameterError
        Bad parameters, including an initial pose without contact inside the domains.
    OptionError
        A bad method or solver option, or a ``t_end`` or ``dt`` that makes more than
        :data:`~kneedae.schema.MAX_STEPS` steps.
    SimulationError
        The run stopped early (with ``on_failure="raise"``).
    """
    if isinstance(params, bool) or not (params is None or isinstance(params, (Parameters, str, os.PathLike))):
        raise OptionError(f"params = {params!r}: expected a Parameters, the path of a TOML file, or None for the "
                          "paper preset")
    if not isinstance(params, Parameters):
        params = load_parameters(params, overrides)
    elif overrides:
        params = apply_overrides(params, overrides)
        get_model(params).initial_pose(params)
    solver = make_solver(method, **options)
    # dt and t_end given here are checked as the parameter set's own are (Solver.prepare, schema.step_problem).
    return solver.solve(get_model(params), params, plain(t_end), on_failure=on_failure, t_eval=t_eval,
                        refine=refine)
