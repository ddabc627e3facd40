"""What a fit found, put together: the fitted cases and their runs, the checks, intervals and warnings."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..api import simulate
from ..errors import FitError, ParameterError, SimulationError
from ..parameters import Parameters
from ..solution import Solution, Status
from .engines import Engine
from .free import FreeParameter, with_values
from .identifiability import IdentifiabilityReport
from .profile import STRUCTURAL, Profile
from .result import ExperimentFit, FitResult, StartRun
from .sampling import sample
from .stages import Covariance, Estimate, Setup
from .statistics import profile_threshold

#: A final Gauss-Newton step (scaled parameters) this small counts as converged whatever the standard error.
GN_STEP_FLOOR = 1e-5
#: A scaled parameter this close to a bound is on it.
ON_BOUND = 1e-6


def assemble(engine: Engine, setup: Setup, estimate: Estimate, covar: Covariance, profiles: dict[str, Profile],
             told: IdentifiabilityReport, wall: float) -> FitResult:
    """The :class:`FitResult` of a fit.

    Raises
    ------
    FitError
        The best fit is not a valid parameter set, or does not give a complete run.
    """
    free, best = setup.free, estimate.best
    keys = [f.key for f in free]
    values = np.array([f.value(wi) for f, wi in zip(free, best.w)])
    curves = engine.curves(best.w)
    assert curves is not None
    fits = [_experiment(e, keys, values, y, sigma, best, setup.method) for e, y, sigma in
            zip(setup.experiments, curves, estimate.reported)]
    first = fits[0]
    std_errors = np.array([abs(f.value(wi)) * s if f.log else f.scale * s for f, wi, s in zip(free, best.w, covar.se)])
    threshold, basis = profile_threshold(0.95, np.inf if setup.all_given else covar.dof)
    return FitResult(
        keys=keys, start=np.array([f.start for f in free]), values=values, std_errors=std_errors,
        intervals=_intervals(free, best.w, covar.se, covar.quantile), correlation=covar.correlation,
        residual_rms=first.residual_rms, noise_std=first.noise_std,
        status=Status.CONVERGED if best.converged else Status.STOPPED, stopped_by=best.stopped_by,
        cost=best.objective, gradient_norm=best.gradient_norm, step_norm=best.step_norm,
        iterations=estimate.iterations, wall_time=wall, warnings=_warnings(setup, covar, fits, best, profiles),
        params=first.params, start_params=first.start_params, solution=first.solution,
        start_solution=first.start_solution, targets=first.targets, fitted=first.fitted,
        scales=["log" if f.log else "linear" for f in free], solves=estimate.solves, dof=covar.dof,
        quantile=covar.quantile, forward_difference=first.forward_difference,
        settings=_settings(setup, engine, covar, estimate, threshold, basis), experiments=fits,
        starts=_starts(free, estimate), profiles=profiles, identifiability_report=told,
        bounds=np.array([[f.lower, f.upper] for f in free]),
    )


def _settings(setup: Setup, engine: Engine, covar: Covariance, estimate: Estimate, threshold: float,
              basis: str) -> dict[str, Any]:
    first = setup.experiments[0]
    return {"method": setup.method, "dt": first.params["simulation.dt"], "horizon": float(first.grid[-1]),
            "steps": len(first.grid) - 1, "formulation": "single shooting", "hessian": "gauss-newton",
            "optimizer": engine.name, "optimizer_status": estimate.best.criterion or estimate.best.status,
            "evaluations": estimate.best.evaluations,
            "final_gauss_newton_step": float(np.max(np.abs(covar.step), initial=0.0)),
            "objective": covar.objective, "profile_threshold": threshold, "profile_threshold_basis": basis,
            "noise": "given" if setup.all_given else "estimated"}


def _experiment(e: Any, keys: list[str], values: np.ndarray, fitted: np.ndarray, sigma: np.ndarray,
                best: Any, method: str) -> ExperimentFit:
    params, solution = _fitted_case(e.params, e.model, keys, values, best, e.name, method, e.tolerances)
    targets = e.targets
    present = targets.present
    forward = sample(solution, targets.t, targets.columns)  # the forward run must reproduce the fit's curves
    given = targets.given_std
    rms, noise, gap = {}, {}, {}
    for j, c in enumerate(targets.columns):
        rows = present[:, j]
        rms[c] = float(np.sqrt(np.mean((fitted[rows, j] - targets.values[rows, j]) ** 2)))
        noise[c] = {"value": float(np.mean(sigma[rows, j])), "source": "given" if given[j] else "estimated"}
        gap[c] = float(np.max(np.abs(forward[rows, j] - fitted[rows, j])))
    return ExperimentFit(e.name, targets, params, e.params, solution, e.start_solution, fitted, rms, noise, gap)


def _fitted_case(start: Parameters, model: Any, keys: list[str], values: np.ndarray, best: Any,
                 name: str, method: str, tolerances: tuple[float, float] | None = None) -> tuple[Parameters, Solution]:
    try:
        fitted = with_values(start, dict(zip(keys, values)))
    except ParameterError as err:  # a bound outside the valid range would end here
        raise FitError(f"the best fit is not a valid parameter set: {err}", best.status, best.iterations) from None
    try:
        model.initial_pose(fitted)
        # A fit on a frozen step sequence is checked against an error-controlled run at the fitted values.
        options: dict[str, Any] = {} if tolerances is None else {"rtol": tolerances[0], "atol": tolerances[1]}
        return fitted, simulate(fitted, method=method, refine=False, **options)  # on the fit's own step
    except (ParameterError, SimulationError) as err:
        raise FitError(f"the fitted parameters do not give a complete run ({name}): {err}", best.status,
                       best.iterations) from None


def _short_of_optimum(free: list[FreeParameter], w: np.ndarray, se_u: np.ndarray, step: np.ndarray) -> list[str]:
    """A warning where one more Gauss-Newton step would move a parameter by more than 1 % of its standard
    error and 1e-5 of its scale (but for one on a bound that the step would cross)."""
    def held(i: int) -> bool:
        lo, hi = free[i].scaled_bounds
        return (w[i] - lo <= ON_BOUND and step[i] < 0) or (hi - w[i] <= ON_BOUND and step[i] > 0)

    moving = [i for i in range(len(free)) if np.isfinite(se_u[i]) and abs(step[i]) > 0.01 * se_u[i]
              and abs(step[i]) > GN_STEP_FLOOR and not held(i)]
    return [f"one more Gauss-Newton step would move {free[i].key} by {step[i]:.3g} (scaled), "
            f"{abs(step[i]) / se_u[i]:.2g} standard errors: the fit may lie a little further" for i in moving]


def _intervals(free: list[FreeParameter], w: np.ndarray, se_u: np.ndarray, quantile: float) -> np.ndarray:
    out = np.full((len(free), 2), np.nan)
    with np.errstate(over="ignore"):  # a standard error of hundreds in log scale: an interval to infinity
        for i, f in enumerate(free):
            if np.isfinite(se_u[i]):
                out[i] = [f.value(w[i] - quantile * se_u[i]), f.value(w[i] + quantile * se_u[i])]
    return out


#: A fit's residual RMS in a target column beyond this multiple of the column's own RMS (the residual of a model
#: that says zero throughout) is a fit to data the model cannot reach: most likely data in other units.
MISFIT = 2.0


def _unit(column: str) -> str:
    """The unit a target column is read in (a figure's axis label's, :func:`~kneedae.style.column_label`; ``deg``
    for an angle in degrees), or "" for a ratio."""
    from ..style import column_label

    label = column_label(column)
    if label.endswith(")") and "(" in label:
        return label[label.rindex("(") + 1:-1]
    return "deg" if column.endswith("_deg") else ""


def _warnings(setup: Setup, covar: Covariance, fits: list[ExperimentFit], best: Any,
              profiles: dict[str, Profile]) -> list[str]:
    warnings = list(setup.warnings) + list(covar.warnings) + _short_of_optimum(setup.free, best.w, covar.se,
                                                                               covar.step)
    for e in fits:
        for j, c in enumerate(e.targets.columns):
            rows = e.targets.present[:, j]
            where = f" ({e.name})" if len(fits) > 1 else ""
            if np.all(e.targets.values[rows, j] == 0) and np.all(e.fitted[rows, j] == 0):
                warnings.append(f"target {c}{where} is zero throughout and stays zero: it carries no information")
            size = float(np.sqrt(np.mean(e.targets.values[rows, j] ** 2))) if np.any(rows) else 0.0
            misfit = e.residual_rms.get(c, 0.0)
            if size > 0 and misfit > MISFIT * size:
                unit = _unit(c)
                shown, named = (f" {unit}", unit) if unit else ("", "the model's units")
                warnings.append(f"target {c}{where}: the fit is {misfit:.4g}{shown} RMS off data of RMS {size:.4g}"
                                f"{shown}, further than zero is from them: the model does not reach these data (are "
                                f"they in {named}?)")
    for f, wi in zip(setup.free, best.w):
        lo, hi = f.scaled_bounds
        if min(abs(wi - lo), abs(wi - hi)) <= ON_BOUND * max(1.0, abs(wi)):
            bound = f.lower if abs(wi - lo) < abs(wi - hi) else f.upper
            warnings.append(f"{f.key} ended on its bound {bound:.6g}: the best fit may lie beyond it (widen the "
                            "bounds)")
    for key, p in profiles.items():
        if p.lowest < -1e-6 * max(1.0, covar.objective):
            warnings.append(f"the profile of {key} found an objective {-p.lowest:.3g} below the fit's: the fit is not "
                            "the best (try more starts)")
        ends = {p.lower.end, p.upper.end}
        if "failed" in ends or "points" in ends:
            warnings.append(f"the profile of {key} stopped short ({', '.join(sorted(ends))}): its interval is not "
                            "known on that side")
        if p.identifiability == STRUCTURAL:
            warnings.append(f"{key} is structurally non-identifiable: its profile is flat between its bounds")
    return warnings


def _starts(free: list[FreeParameter], estimate: Estimate) -> list[StartRun]:
    out = []
    for i, (w0, run) in enumerate(zip(estimate.points, estimate.runs)):
        out.append(StartRun(i, np.array([f.value(u) for f, u in zip(free, w0)]),
                            np.array([f.value(u) for f, u in zip(free, run.w)]), run.objective, run.status,
                            run.iterations, run.converged))
    return out
