"""The fit, in stages: set up, solve from every start (reweighting unknown noise levels), check, profile, report.

Noise levels: a ``std_<column>`` column (or a level given for a whole column) gives each sample's
standard deviation. A column without one has an unknown noise level of its own (per experiment): the
first solves weight it by a provisional level (1 % of the column's range), its level is then
estimated from the residuals of the best start, and the fit is solved again with the estimates until
they settle (feasible generalised least squares; at most :data:`MAX_SOLVES` solves). The covariance of
the fitted parameters is the Gauss-Newton one, (S^T S)^-1 with S the sensitivity of the weighted
residuals to the free parameters; intervals use Student's t with the residual degrees of freedom
when any noise level is estimated, the normal quantile when all are given; the profile intervals use
the matching threshold (:func:`~.statistics.profile_threshold`) on the objective with the same weights.
"""

from __future__ import annotations

import dataclasses
import io
import math
import numbers
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..api import DEFAULT_METHOD, get_model, make_solver
from ..errors import FitError, OptionError, SimulationError, TargetError
from ..parameters import Parameters
from ..progress import Progress
from ..schema import MAX_ITERATIONS, MAX_STARTS, MAX_TIME, MAX_WORKERS
from ..solvers import SteppingSolver
from ..solvers.base import no_differentiable_march
from ..solvers.onestep import SteppingSettings
from ..text import count
from . import identifiability, lsq
from .engines import OPTIMIZERS, Engine, EngineSpec, Solve, TrustRegion, bounds
from .experiments import MAX_STEPS, Experiment, case_parameters, check_shared, frozen_grid, prepare
from .free import FreeError, free_parameters, with_values
from .lsq import free_variables, gauss_newton_step
from .profile import Profile, Side, profile_side
from .report import assemble
from .result import FitResult
from .sampling import sample
from .stages import SAME_OPTIMUM, Covariance, Estimate, Setup
from .starts import Runner, solve_task, start_points
from .statistics import covariance, noise_levels, profile_threshold, t_quantile
from .targets import TargetOptionError, Targets, as_targets, noise_level

__all__ = ["MAX_ITERATIONS", "MAX_SOLVES", "MAX_STEPS", "MAX_TIME", "Experiment", "fit", "sample"]

#: Solves from the best start while estimated noise levels settle (to 1e-6, relative).
MAX_SOLVES = 8
def fit(
    targets: Targets | str | Path | Mapping[str, Sequence[float]],
    params: Parameters | str | Path | None = None,
    *,
    free: Iterable[str] | None = None,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
    method: str = DEFAULT_METHOD,
    max_iter: int = MAX_ITERATIONS,
    max_time: float = MAX_TIME,
    progress: bool = False,
    ipopt_options: Mapping[str, Any] | None = None,
    optimizer: str = "trust-region",
    starts: int = 1,
    workers: int = 1,
    seed: int = 0,
    bounds: Mapping[str, Sequence[float]] | None = None,
    profile: bool = False,
    t_range: Sequence[float] | None = None,
    noise_std: Mapping[str, float] | None = None,
    experiments: Sequence[Experiment] = (),
    what_would_help: bool = True,
    sample: bool = False,
    sampling: Mapping[str, Any] | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    column_names: Mapping[str, str] | None = None,
    on_fitted: Callable[[FitResult], None] | None = None,
    time_offset: Sequence[float] | None = None,
) -> FitResult:
    """Fit free parameters so that the solution of ``method`` reproduces target curves.

    Parameters
    ----------
    targets : Targets, path to a CSV, or mapping of columns
        ``t`` and any of ``trajectory.csv``'s output columns (``force_<ligament>``,
        ``contact_force``, ``flexion_deg``, ...), optionally ``std_<column>`` (standard deviations) or
        ``weight_<column>`` (relative weights); an empty cell (NaN) where a column has no sample. Times
        anywhere in [0, simulation.t_end]; the horizon of the fit ends at the first step at or after the
        last one.
    params : Parameters, path or None
        The start values and everything held fixed; None for the ``paper`` preset.
    free : str or iterable of str, optional
        Keys to fit (see :func:`~kneedae.fitting.fittable_keys`), or one key alone. Default: every ligament's
        stiffness.
    overrides : mapping or "KEY=VALUE" strings, optional
        Applied to ``params`` (and to every experiment's) first (``simulation.dt`` sets the step of the fit).
    method : str, default :data:`kneedae.api.DEFAULT_METHOD`
        A solver with a differentiable march (the Newmark family: newmark, generalized-alpha, hht).
    max_iter : int, default 100
        Iterations per solve before the fit stops with its best point (``status`` ``stopped``).
    max_time : float, default 600
        Seconds the optimiser may take over all solves together (starts, reweighting, profiles) before
        the fit stops with its best point (a profile stopped by it is recorded as unresolved); a user's
        safety net, ``math.inf`` for none. The setup (building the model and the fit's functions, the
        start runs) is not counted.
    progress : bool, default False
        Show the progress meter on stderr (redrawn on a terminal, one final line otherwise).
    ipopt_options : mapping, optional
        Extra IPOPT options (without the ``ipopt.`` prefix) for ``optimizer="ipopt"``, e.g.
        ``{"print_level": 5}``; they take precedence over ``max_iter`` and ``max_time``.
    optimizer : {"trust-region", "ipopt"}, default "trust-region"
        The bounded Levenberg-Marquardt trust region on the compiled forward-sensitivity march, or IPOPT
        on the single-shooting NLP (one experiment; slower, kept for comparison).
    starts : int, default 1
        Solves from this many starts: the start values, then a Latin hypercube over the bounds
        (:mod:`~kneedae.fitting.starts`); the best is the fit.
    workers : int, default 1
        Processes that run the starts and profiles (1: this process); the results do not depend on it.
    seed : int, default 0
        Seed of the Latin hypercube.
    bounds : mapping of key to (lower, upper), optional
        Bounds of the search per free key; default a factor 3 either side of the start for positive
        parameters, three scales either side for the others (the schema's ``fit_range``), within the
        values the key may take.
    profile : bool, default False
        Compute the profile likelihood of every free parameter, its 95 % profile interval and its
        identifiability class (:mod:`~kneedae.fitting.profile`).
    t_range : (float, float), optional
        Fit only the samples with ``t_range[0] <= t <= t_range[1]`` (s), of every experiment.
    noise_std : mapping of column to float, optional
        Known noise levels (standard deviations) of whole target columns, of every experiment that has
        the column (with ``weight_`` columns: the level of weight 1).
    experiments : sequence of Experiment, default ()
        Further experiments fitted together with this one: their own targets and parameter files, the
        free parameters shared (:mod:`~kneedae.fitting.experiments`).
    what_would_help : bool, default True
        Measure, for the identifiability report, each parameter's expected interval with half the noise,
        another target column and a longer window (:mod:`~kneedae.fitting.identifiability`; a few
        evaluations of the residuals, about as many as a solve).
    sample : bool, default False
        Also sample the posterior of the free parameters (:mod:`~kneedae.fitting.posterior`: emcee's
        ensemble on the fit's residuals, walkers in ``workers`` processes): ``FitResult.posterior``. Its
        time is not counted in ``max_time``.
    sampling : mapping, optional
        The sampler's options: ``walkers``, ``steps`` (at most), ``prior`` (``"uniform"`` in the bounds or
        ``"lognormal"`` about the start), ``prior_sd`` (of the log-normal's log, default 1); only with
        ``sample=True`` (refused without it, as it would change nothing). A chain that does not mix adds a line to
        the result's ``warnings`` (and ``result.posterior.mixed`` is False).
    rtol, atol : float, optional
        Error-controlled steps, as :func:`~kneedae.simulate`'s (the same options, checked by the same
        solver settings): each experiment's step sequence is taken from an error-controlled run at the start
        values and frozen, and the fit marches on it (:func:`frozen_step_control`); after the fit the
        frozen steps are checked at the fitted values and, where one fails the tolerance, frozen again
        there and the fit solved once more (``settings["step_control"]``, fit.json's ``step_control``).
        Trust-region optimizer only. Default: fixed steps of ``simulation.dt``.
    column_names : mapping of str to str, optional
        The targets' own column names and what they are, for files (or mappings) whose columns are named
        otherwise, of every experiment: ``{"time": "t", "Fx": "force_MC"}`` (``std_`` and ``weight_``
        columns follow; :func:`~kneedae.fitting.read_targets`).
    on_fitted : callable, optional
        Called with the result once the fit is done, before the posterior is sampled (``sample``): the
        command line prints the fit's table there, so that it is seen while the chain runs.
    time_offset : (float, float), optional
        Fit the offset (s) of the targets' time over the model's, ``t_targets = t_model + offset``, in this range,
        by its profile likelihood (:mod:`~kneedae.fitting.offset`): a rig's record whose clock does not start
        with the load. ``FitResult.time_offset`` holds it and its 95 % interval; only the samples inside the
        horizon at every offset of the range are fitted. Default: the targets' times are the model's.

    Returns
    -------
    FitResult

    Raises
    ------
    TargetError, ParameterError, OptionError
        Bad targets, a bad parameter, free key or bound (:class:`~kneedae.fitting.free.BoundError`), a
        horizon of more than :data:`MAX_STEPS` steps, a method without a differentiable march, a
        ``max_iter``, ``max_time``, ``starts``, ``workers``, ``seed`` or ``t_range`` out of range.
    FitError
        No start can be evaluated (a Newton solve of the initial pose or the march fails there; IPOPT:
        no solve ended at a point or a limit), or the start or fitted case does not run; nothing is
        returned. A fit stopped at ``max_iter`` or ``max_time`` is returned (``status`` ``stopped``).
    """
    if targets is None or isinstance(targets, (bool, int, float)):
        raise TargetError(f"targets = {targets!r}: expected the path of a CSV file, a Targets, or a mapping of "
                          "columns to arrays")
    if time_offset is not None:
        return _fit_offset(targets, params, time_offset, column_names, dict(
            free=free, overrides=overrides, method=method, max_iter=max_iter, max_time=max_time, progress=progress,
            ipopt_options=ipopt_options, optimizer=optimizer, starts=starts, workers=workers, seed=seed,
            bounds=bounds, profile=profile, t_range=t_range, noise_std=noise_std, experiments=experiments,
            what_would_help=what_would_help, sample=sample, sampling=sampling, rtol=rtol, atol=atol,
            on_fitted=on_fitted))
    started = time.perf_counter()
    _check_options(max_iter, max_time, optimizer, starts, workers, seed, t_range)
    tolerances = fit_tolerances(method, optimizer, rtol, atol)
    setup = _setup(targets, params, free, overrides, method, optimizer, bounds, t_range, noise_std, experiments,
                   tolerances, column_names)
    if sample:  # posterior sampling: its options checked before the fit runs
        from . import posterior

        posterior.check_options(dict(sampling or {}), setup.free)
    elif sampling:
        raise OptionError(f"sampling = {dict(sampling)!r}: options of the posterior's sampling, which runs only with "
                          "sample=True")
    spec = setup.spec(max_iter, ipopt_options)
    engine = spec.build()
    deadline = time.perf_counter() + max_time
    control: dict[str, Any] | None = None
    if tolerances is not None:
        with Runner(engine, spec, workers) as runner:
            estimate = _estimate(runner, setup, starts, seed, deadline, progress, max_time)
        setup, spec, engine, estimate, control = frozen_step_control(setup, spec, engine, estimate, max_iter,
                                                                     ipopt_options, deadline, max_time)
    with Runner(engine, spec, workers) as runner:
        if tolerances is None:
            estimate = _estimate(runner, setup, starts, seed, deadline, progress, max_time)
        se_u, covar = _covariance(engine, setup, estimate)
        profiles = _profiles(runner, setup, estimate, se_u, deadline, progress) if profile else {}
    solver = make_solver(setup.method)
    assert isinstance(solver, SteppingSolver)  # checked by _setup
    told = identifiability.report(solver, setup.experiments, setup.free, estimate.best.w,
                                  estimate.reported, covar.sensitivity, covar.quantile, profiles, what_would_help)
    result = assemble(engine, setup, estimate, covar, profiles, told, time.perf_counter() - started)
    result.settings["seed"] = seed
    if control is not None:
        result.settings["step_control"] = control
    if t_range is not None:
        result.settings["t_range"] = [float(x) for x in t_range]
    if on_fitted is not None:
        on_fitted(result)
    if sample:
        result.posterior = posterior.posterior_of_fit(engine, spec, setup, estimate, covar, seed=seed, workers=workers,
                                                      progress=progress, options=dict(sampling or {}))
        if not result.posterior.mixed:  # said where a script reads the fit's warnings, as the command line says it
            result.warnings.append(f"the posterior's chain did not mix ({'; '.join(result.posterior.problems)}): its "
                                   "numbers are not to be used; sample longer (sampling={'steps': ...})")
    return result


def _check_options(max_iter: Any, max_time: Any, optimizer: Any, starts: Any, workers: Any, seed: Any,
                   t_range: Any) -> None:
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or not max_iter >= 1:
        raise OptionError(f"max_iter = {max_iter!r}: must be a whole number, at least 1")
    if isinstance(max_time, bool) or not isinstance(max_time, numbers.Real) or not float(max_time) > 0:
        raise OptionError(f"max_time = {max_time!r}: must be a positive number of seconds (math.inf for no limit)")
    if optimizer not in OPTIMIZERS:
        raise OptionError(f"optimizer = {optimizer!r}: choose {' or '.join(OPTIMIZERS)}")
    for name, value, most in (("starts", starts, MAX_STARTS), ("workers", workers, MAX_WORKERS)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= most:
            raise OptionError(f"{name} = {value!r}: must be a whole number from 1 to {most}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise OptionError(f"seed = {seed!r}: must be a whole number, at least 0")
    if t_range is not None:
        try:
            lo, hi = (float(x) for x in t_range)
        except (TypeError, ValueError):
            raise OptionError(f"t_range = {t_range!r}: expected two numbers, the first and last time (s)") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise OptionError(f"t_range = {t_range!r}: expected two finite times, the first below the second")


def fit_tolerances(method: str, optimizer: str, rtol: Any, atol: Any) -> tuple[float, float] | None:
    """``(rtol, atol)`` of a fit on error-controlled steps, checked by the solver's settings as simulate's are
    (None: fixed steps)."""
    if rtol is None and atol is None:
        return None
    if not isinstance(make_solver(method), SteppingSolver):  # idas: the fit's own message
        raise OptionError(no_differentiable_march(method))
    # The one check of the tolerances, simulate's (an atol not given is the solver's default).
    solver = make_solver(method, **{k: v for k, v in (("rtol", rtol), ("atol", atol)) if v is not None})
    if optimizer == "ipopt":
        raise OptionError(f"rtol = {rtol!r} with optimizer = 'ipopt': error-controlled steps are the trust region's; "
                          "ipopt marches on fixed steps")
    assert isinstance(solver.settings, SteppingSettings) and solver.settings.rtol is not None
    return float(solver.settings.rtol), float(solver.settings.absolute_tolerance)


def _fit_offset(targets: Any, params: Any, time_offset: Sequence[float], column_names: Mapping[str, str] | None,
                options: dict[str, Any]) -> FitResult:
    """:func:`fit` with the targets' time offset fitted (:func:`~kneedae.fitting.offset.fit_with_offset`)."""
    from .offset import check_range, fit_with_offset

    base = case_parameters(params, options["overrides"])
    t_end = float(base["simulation.t_end"])
    data = as_targets(targets, column_names)
    return fit_with_offset(lambda shifted, **kw: fit(shifted, base, **{**kw, "overrides": None}), data,
                           check_range(time_offset, t_end), t_end, options)


def _setup(targets, params, free, overrides, method: str, optimizer: str, bounds, t_range, noise_std,
           experiments: Sequence[Experiment], tolerances: tuple[float, float] | None = None,
           column_names: Mapping[str, str] | None = None) -> Setup:
    solver = make_solver(method)
    if not isinstance(solver, SteppingSolver):
        raise OptionError(no_differentiable_march(solver.name))
    if optimizer == "ipopt" and experiments:
        raise OptionError("optimizer ipopt fits one experiment; several experiments need the trust-region optimizer")
    first = case_parameters(params, overrides)
    cases = [first] + [case_parameters(e.params, overrides) if e.params is not None else first for e in experiments]
    model = get_model(first)
    keys = [free] if isinstance(free, str) else list(free) if free is not None else \
        [f"ligaments.{m}.stiffness" for m in model.ligaments]  # one key may be given alone
    if not keys:
        raise FreeError("", "no parameter to fit")
    frees = free_parameters(first, model, keys, bounds)  # before any run: a key the set lacks costs none
    all_experiments = [Experiment(targets, params)] + list(experiments)
    prepared = [prepare(e, p, i, method, t_range, noise_std, tolerances, column_names)
                for i, (e, p) in enumerate(zip(all_experiments, cases))]
    columns = {c for e in prepared for c in e.targets.columns}
    for e in prepared:  # after the window and the given noise levels
        e.targets.check_estimable()
    for c, level in (noise_std or {}).items():
        if c not in columns:
            others = " or of the other experiments" if experiments else ""
            raise TargetOptionError("noise_std", f"{c}={level!r}",
                                    f"not a target column of {prepared[0].targets.source}{others}",
                                    noise_level(c, level))
    warnings = check_shared(prepared, keys, len(frees))
    return Setup(solver.name, optimizer, prepared, frees, warnings, tolerances)


# --- frozen step sequences --------------------------------------------------------------------------


def frozen_step_control(setup: Setup, spec: EngineSpec, engine: Engine, estimate: Estimate, max_iter: int,
                        ipopt_options: Mapping[str, Any] | None, deadline: float, max_time: float
                        ) -> tuple[Setup, EngineSpec, Engine, Estimate, dict[str, Any]]:
    """The frozen-grid rule of a fit with ``rtol``: check each experiment's frozen steps at the fitted point
    with the controller's own test (every step's error measure at most 1, :func:`~kneedae.solvers.adaptive.
    weighted_error`); where one fails, freeze the step sequence of an error-controlled run at the fitted
    values instead and solve once more from the fitted point (its noise levels settled again). Once: the
    measure after it is reported as it is (``step_error``), with a warning where it still exceeds 1.

    Returns the setup, spec, engine and estimate to go on with, and fit.json's ``step_control``.
    """
    tolerances = setup.tolerances
    assert tolerances is not None and isinstance(engine, TrustRegion)
    before = [e.step_error(estimate.best.w) for e in engine.residuals.experiments]
    refrozen = not all(x <= 1 for x in before)
    if refrozen:
        keys = [f.key for f in setup.free]
        values = {k: f.value(wi) for k, f, wi in zip(keys, setup.free, estimate.best.w)}
        experiments = []
        for e in setup.experiments:
            try:
                _, nodes = frozen_grid(with_values(e.params, values), setup.method, float(e.grid[-1]),
                                       tolerances)
            except SimulationError as err:
                raise FitError(f"the fitted values ({e.name}) do not give an error-controlled run to freeze its steps "
                               f"again: {err}", estimate.best.status, estimate.best.iterations) from None
            if len(nodes) - 1 > MAX_STEPS:
                raise FitError(f"rtol = {tolerances[0]!r}: at the fitted values ({e.name}) the horizon takes "
                               f"{len(nodes) - 1:,} error-controlled steps, more than the limit of a fit "
                               f"({MAX_STEPS:,})", estimate.best.status, estimate.best.iterations)
            experiments.append(dataclasses.replace(e, grid=nodes))
        setup = dataclasses.replace(setup, experiments=experiments)
        spec = setup.spec(max_iter, ipopt_options)
        engine = spec.build()
        again = engine.solve(estimate.best.w, estimate.sigmas, deadline)
        if not again.usable:
            _failed(again, max_time, setup.optimizer)
        best, sigmas, reported, solves, iterations = _settle(engine, setup, again, estimate.sigmas, deadline, max_time)
        estimate = dataclasses.replace(estimate, best=best, sigmas=sigmas, reported=reported,
                                       solves=estimate.solves + solves, iterations=estimate.iterations + iterations)
    assert isinstance(engine, TrustRegion)
    after = [e.step_error(estimate.best.w) for e in engine.residuals.experiments] if refrozen else before
    if not all(x <= 1 for x in after):
        worst = max(after)
        setup.warnings.append(f"the frozen steps' error measure at the fitted point is {worst:.3g} after freezing them "
                              f"again there (above 1: a step fails the error test of rtol {tolerances[0]:g}); the "
                              "forward check against an error-controlled run at the fitted values says how far the "
                              "fitted curves are from it")
    control = {"rtol": tolerances[0], "atol": tolerances[1],
               "steps": [len(e.grid) - 1 for e in setup.experiments],
               "refrozen": refrozen, "step_error_before": [float(x) for x in before],
               "step_error": [float(x) for x in after]}
    return setup, spec, engine, estimate, control


# --- solving ---------------------------------------------------------------------------------------


def _meter(total: int, label: str, unit: str, progress: bool) -> Progress:
    return Progress(total, label, unit=unit, interactive=None if progress else False,
                    stream=None if progress else io.StringIO())


def _provisional(setup: Setup) -> list[np.ndarray]:
    """Given standard deviations, else 1 % of each column's range (the first solves' weights)."""
    out = []
    for e in setup.experiments:
        values = e.targets.values
        spread = np.nanmax(values, axis=0) - np.nanmin(values, axis=0)
        spread = np.where(spread > 0, spread, np.maximum(np.nanmax(np.abs(values), axis=0), 1.0))
        weights = e.targets.weights
        assert weights is not None
        level = 0.01 * spread[None, :] / np.sqrt(weights)
        out.append(np.where(np.isfinite(e.targets.std), e.targets.std, np.where(e.targets.present, level, np.nan)))
    return out


def _estimate(runner: Runner, setup: Setup, n_starts: int, seed: int, deadline: float, progress: bool,
              max_time: float) -> Estimate:
    """Every start with the provisional weights, the noise levels settled from the best, and (several
    starts, estimated levels) every start again with the final weights."""
    again = n_starts > 1 and not setup.all_given
    points = start_points(setup.free, n_starts, seed)
    # A solve a start, twice where the levels are estimated: the meter counts solves, not starts.
    with _meter(n_starts * (2 if again else 1), "fit", "solve", progress) as meter:
        sigmas = _provisional(setup)
        runs = runner.map(solve_task, [(w0, sigmas, None) for w0 in points], deadline, meter.advance)
        best = _best(runs, max_time, setup.optimizer)
        best, sigmas, reported, solves, iterations = _settle(runner.engine, setup, best, sigmas, deadline, max_time)
        if again:
            runs = runner.map(solve_task, [(r.w, sigmas, None) for r in runs], deadline, meter.advance)
            better = _best(runs, max_time, setup.optimizer)
            if better.objective < best.objective - SAME_OPTIMUM * max(abs(best.objective), 1.0):
                best, sigmas, reported, more, extra = _settle(runner.engine, setup, better, sigmas, deadline, max_time)
                solves, iterations = solves + more, iterations + extra
    return Estimate(best, sigmas, reported, solves, iterations, points, runs)


def _best(runs: list[Solve], max_time: float, optimizer: str) -> Solve:
    """The converged run of least objective, else (none converged) the stopped one of least objective;
    FitError (the first start's status) when no run gave a result."""
    done = [r for r in runs if r.usable]
    if done:
        return min(done, key=lambda r: (not r.converged, r.objective))
    _failed(runs[0], max_time, optimizer, len(runs))
    raise AssertionError  # _failed raises


def _failed(run: Solve, max_time: float, optimizer: str, n_starts: int = 1) -> None:
    which = f"; none of the {n_starts} starts did" if n_starts > 1 else ""
    if run.status == lsq.FAILED:
        raise FitError(f"the start cannot be evaluated: a Newton solve of the initial pose or of the march does not "
                       f"converge there{which}", run.status, run.iterations)
    name = "IPOPT" if optimizer == "ipopt" else "the trust region"
    raise FitError(f"{name} ended without a result: {run.status} after {count(run.iterations, 'iteration')}{which}",
                   run.status, run.iterations)


def _settle(engine: Engine, setup: Setup, best: Solve, sigmas: list[np.ndarray], deadline: float,
            max_time: float) -> tuple[Solve, list[np.ndarray], list[np.ndarray], int, int]:
    """Re-estimate unknown noise levels from ``best`` and solve again until they settle (or a solve stops
    at a limit: the levels then are those of its best point)."""
    solves, iterations = 1, best.iterations
    reported = sigmas
    while not setup.all_given:
        reported = _levels(engine, setup, best.w, sigmas)
        settled = all(np.allclose(a, b, rtol=1e-6, atol=0, equal_nan=True) for a, b in zip(reported, sigmas)) \
            or _common_factor(setup, reported, sigmas)
        exact = all(np.all(~np.isfinite(r) | (r < 1e-7 * _spread(e.targets))) for r, e in
                    zip(reported, setup.experiments))
        if settled or exact or solves >= MAX_SOLVES or not best.converged:
            break  # exact: the targets are reproduced to round-off, the weights no longer matter
        sigmas = reported
        again = engine.solve(best.w, sigmas, deadline)
        if not again.usable:
            _failed(again, max_time, setup.optimizer)
        best, solves, iterations = again, solves + 1, iterations + again.iterations
    return best, sigmas, reported, solves, iterations


def _common_factor(setup: Setup, reported: list[np.ndarray], sigmas: list[np.ndarray]) -> bool:
    """Every level estimated and the new ones the old times one common factor: the weights keep their
    ratios, so the minimum does not move (one column of unknown noise: the second solve would repeat the first)."""
    if any(any(e.targets.given_std) for e in setup.experiments):
        return False
    ratios = np.concatenate([(a / b)[np.isfinite(a) & np.isfinite(b)] for a, b in zip(reported, sigmas)])
    return bool(ratios.size) and bool(np.allclose(ratios, ratios[0], rtol=1e-6, atol=0))


def _spread(targets: Targets) -> np.ndarray:
    spread = np.nanmax(targets.values, axis=0) - np.nanmin(targets.values, axis=0)
    return np.where(spread > 0, spread, np.maximum(np.nanmax(np.abs(targets.values), axis=0), 1.0))[None, :]


def _levels(engine: Engine, setup: Setup, w: np.ndarray, sigmas: list[np.ndarray]) -> list[np.ndarray]:
    curves = engine.curves(w)
    assert curves is not None  # w is a point a solve evaluated
    total, k = setup.observations, len(setup.free)
    return [noise_levels(y, s, e.targets, k, total) for y, s, e in zip(curves, sigmas, setup.experiments)]


def _covariance(engine: Engine, setup: Setup, estimate: Estimate) -> tuple[np.ndarray, Covariance]:
    """Standard errors, correlations and the quantile at the best fit, and one more Gauss-Newton step on
    the objective the last solve minimised (the convergence check)."""
    keys = [f.key for f in setup.free]
    at = engine.evaluate(estimate.best.w, estimate.reported)
    solved = engine.evaluate(estimate.best.w, estimate.sigmas)
    assert at is not None and solved is not None
    se_u, corr, warnings = covariance(at[1], keys)
    # The Gauss-Newton step of the free variables not held at a bound (those stay, as in the solves).
    r, J = solved
    lower, upper = bounds(setup.free)
    g = J.T @ r
    step = gauss_newton_step(J.T @ J, g, free_variables(estimate.best.w, g, lower, upper))[0]
    dof = setup.observations - len(keys)
    quantile = t_quantile(0.975, math.inf if setup.all_given else dof)
    objective = 0.5 * float(at[0] @ at[0])
    return se_u, Covariance(se_u, corr, warnings, step, quantile, dof, objective, at[1])


def _profiles(runner: Runner, setup: Setup, estimate: Estimate, se_u: np.ndarray, deadline: float,
              progress: bool) -> dict[str, Profile]:
    """Both sides of every free parameter's profile, with the weights of the Wald intervals."""
    threshold, _ = profile_threshold(0.95, math.inf if setup.all_given else setup.observations - len(setup.free))
    at = runner.engine.evaluate(estimate.best.w, estimate.reported)
    assert at is not None
    f_hat = 0.5 * float(at[0] @ at[0])
    jobs = [(estimate.best.w, f_hat, i, d, estimate.reported, threshold, float(se_u[i]))
            for i in range(len(setup.free)) for d in (-1, 1)]
    with _meter(len(jobs), "profiles", "side", progress) as meter:
        sides: list[Side] = runner.map(profile_side, jobs, deadline, meter.advance)
    return {f.key: Profile(f.key, i, sides[2 * i], sides[2 * i + 1], threshold, setup.free)
            for i, f in enumerate(setup.free)}
