"""What a fit found: :class:`FitResult`, its table and its files."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import plain
from ..outputs import Staging, json_text
from ..parameters import Parameters
from ..provenance import parameters_digest, versions
from ..solution import Solution, Status
from ..text import count
from .identifiability import IdentifiabilityReport
from .information import information_criteria
from .profile import Profile
from .targets import Targets

if TYPE_CHECKING:
    from .offset import TimeOffset
    from .posterior import Posterior


@dataclass
class ExperimentFit:
    """One experiment of a fit: what it was fitted to and how the fit reproduces it.

    Attributes
    ----------
    name : str
    targets : Targets
    params, start_params : Parameters
        Its parameter set with the fitted values, and at the start.
    solution, start_solution : Solution
        Forward runs at the fitted and the start values.
    fitted : (m, c) array
        The fitted curves at its sample times.
    residual_rms, noise_std, forward_difference : dict
        Per target column, as :class:`FitResult`'s.
    """

    name: str
    targets: Targets
    params: Parameters
    start_params: Parameters
    solution: Solution
    start_solution: Solution
    fitted: np.ndarray
    residual_rms: dict[str, float]
    noise_std: dict[str, dict[str, Any]]
    forward_difference: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        """Its entry of ``fit.json``'s ``experiments``."""
        return {"name": self.name, "targets": self.targets.source, "samples": int(len(self.targets.t)),
                "observations": self.targets.observations, "residual_rms": self.residual_rms,
                "noise_std": self.noise_std, "forward_check_max_difference": self.forward_difference,
                "parameters_digest": parameters_digest(self.params.data),
                "start_parameters_digest": parameters_digest(self.start_params.data)}


@dataclass
class StartRun:
    """One start of a multi-start fit: where it started and ended (parameter values), its objective
    (``1/2 sum r^2`` with the fit's final weights; NaN where it failed), status and iterations."""

    index: int
    start: np.ndarray
    end: np.ndarray
    objective: float
    status: str
    iterations: int
    converged: bool


@dataclass(repr=False)
class FitResult:
    """What :func:`fit` found.

    Attributes
    ----------
    keys : list of str
        The free parameters, in order.
    start, values : (k,) arrays
        Start and fitted values.
    std_errors : (k,) array
        Standard errors (NaN where the data do not determine the parameter).
    intervals : (k, 2) array
        95 % confidence intervals (in log scale for positive parameters, so asymmetric).
    correlation : (k, k) array
    residual_rms : dict
        RMS of (fitted - target) per target column, in the column's units.
    noise_std : dict
        Per column: the noise level used (given, or estimated from the residuals).
    status : Status
        ``converged`` (the optimizer's convergence test passed at ``values``) or ``stopped`` (at the limit
        ``stopped_by``: ``values`` is the best point found); ``iterations`` the iteration count (all solves
        along the best start's path). The optimizer's own status is ``settings["optimizer_status"]``.
    stopped_by : str or None
        ``max_iter`` or ``max_time`` (the argument that raises the limit) when stopped, else None.
    cost : float
        The objective at ``values``, ``1/2 sum r^2`` of the weighted residuals the last solve minimised.
    gradient_norm : float
        The first-order optimality there: the largest component of the gradient of ``cost`` in the scaled
        parameters, each times the distance to the bound it points to (zero at a constrained minimum).
    step_norm : float
        The length of the optimizer's last accepted step in the scaled parameters (NaN for IPOPT).
    warnings : list of str
        Identifiability warnings.
    params : Parameters
        The parameter set with the fitted values, ready to simulate or save (of the first experiment).
    solution : Solution
        A forward simulation at the fitted values (of the first experiment).
    fitted : (m, c) array
        The fitted curves at the sample times (of the first experiment).
    experiments : list of ExperimentFit
        Every experiment, the first included.
    starts : list of StartRun
        Every start, in order (the first from the start values).
    profiles : dict of str to Profile
        The profiles (empty unless asked for).
    identifiability_report : IdentifiabilityReport
        What the data determine and what would help, in words (``report.lines()``).
    bounds : (k, 2) array
        The bounds of the search.
    posterior : Posterior or None
        The posterior samples (``fit(..., sample=True)``).
    time_offset : TimeOffset or None
        The targets' fitted time offset over the model's and its 95 % profile interval
        (``fit(..., time_offset=(lo, hi))``; :mod:`~kneedae.fitting.offset`).
    """

    keys: list[str]
    start: np.ndarray
    values: np.ndarray
    std_errors: np.ndarray
    intervals: np.ndarray
    correlation: np.ndarray
    residual_rms: dict[str, float]
    noise_std: dict[str, dict[str, Any]]
    status: Status
    iterations: int
    wall_time: float
    warnings: list[str]
    params: Parameters
    start_params: Parameters
    solution: Solution
    start_solution: Solution
    targets: Targets
    fitted: np.ndarray
    scales: list[str]
    solves: int
    dof: int
    quantile: float
    forward_difference: dict[str, float] = field(default_factory=dict)
    stopped_by: str | None = None
    cost: float = float("nan")
    gradient_norm: float = float("nan")
    step_norm: float = float("nan")
    settings: dict[str, Any] = field(default_factory=dict)
    experiments: list[ExperimentFit] = field(default_factory=list)
    starts: list[StartRun] = field(default_factory=list)
    profiles: dict[str, Profile] = field(default_factory=dict)
    identifiability_report: IdentifiabilityReport | None = None
    bounds: np.ndarray | None = None
    posterior: Posterior | None = None
    time_offset: TimeOffset | None = None

    @property
    def information(self) -> dict[str, Any]:
        """AIC, AICc, BIC and the log-likelihood (:mod:`~kneedae.fitting.information`)."""
        fits = [(e.targets, e.fitted) for e in self.experiments] or [(self.targets, self.fitted)]
        return information_criteria([t for t, _ in fits], [y for _, y in fits], len(self.keys))

    @property
    def identifiable(self) -> np.ndarray:
        """Per free key: whether the targets determine it (it has a standard error)."""
        return np.isfinite(self.std_errors)

    @property
    def identifiability(self) -> dict[str, str]:
        """Per free key, its class: its profile's, else from its Wald interval
        (:mod:`~kneedae.fitting.identifiability`)."""
        if self.identifiability_report is not None:
            return dict(self.identifiability_report.classes)
        return {k: p.identifiability for k, p in self.profiles.items()}

    @property
    def profile_intervals(self) -> np.ndarray:
        """(k, 2): the 95 % profile intervals (NaN on a side the profile did not cross, or without profiles)."""
        out = np.full((len(self.keys), 2), np.nan)
        for i, key in enumerate(self.keys):
            if key in self.profiles:
                out[i] = [np.nan if v is None else v for v in self.profiles[key].interval]
        return out

    @property
    def fraction_at_best(self) -> float:
        """The fraction of starts that reached the best objective (within 1e-6, relative)."""
        from .stages import SAME_OPTIMUM

        best = min((r.objective for r in self.starts if r.converged), default=np.nan)
        tol = SAME_OPTIMUM * max(abs(best), 1.0)
        return float(np.mean([r.converged and abs(r.objective - best) <= tol for r in self.starts])) \
            if self.starts else float("nan")

    def for_experiment(self, index: int) -> FitResult:
        """This result with experiment ``index``'s targets, curves and runs in place of the first's (for its figure)."""
        e = self.experiments[index]
        return dataclasses.replace(self, targets=e.targets, fitted=e.fitted, solution=e.solution,
                                   start_solution=e.start_solution, residual_rms=e.residual_rms, params=e.params,
                                   start_params=e.start_params)

    def __repr__(self) -> str:
        """At most ten lines: the status, each fitted value (the first seven) and the residuals."""
        name = "ipopt" if self.settings.get("optimizer") == "ipopt" else "trust-region"
        lines = [f"FitResult({name}, {self.status}, {len(self.keys)} free, {count(self.iterations, 'iteration')}, "
                 f"{self.wall_time:.2f} s)"]
        shown = 7 if len(self.keys) <= 8 else 6
        for i, key in enumerate(self.keys[:shown]):
            se = f" +- {self.std_errors[i]:.3g}" if np.isfinite(self.std_errors[i]) else " (not determined)"
            lines.append(f"  {key} = {self.values[i]:.6g}{se} (start {self.start[i]:.6g})")
        if len(self.keys) > shown:
            lines.append(f"  ... and {len(self.keys) - shown} more (result.table())")
        lines.append("  residual RMS: " + ", ".join(f"{c} {v:.4g}" for c, v in list(self.residual_rms.items())[:4]))
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """:meth:`__repr__` as a small HTML table (notebooks)."""
        import html

        head, *rest = repr(self).splitlines()
        rows = "".join(f"<tr><td>{html.escape(line.strip())}</td></tr>" for line in rest)
        return f"<table><caption>{html.escape(head)}</caption>{rows}</table>"

    def table(self) -> str:
        """The fitted parameters as a fixed-width text table (with the profile intervals and classes when
        there are profiles), then the residuals, the starts and the optimiser's count."""
        head = f"{'parameter':<28} {'start':>12} {'fitted':>12} {'std error':>11} {'95% interval':>27}"
        if self.profiles:
            head += f" {'95% profile interval':>27}  identifiability"
        lines = [head, "-" * len(head)]
        for i, key in enumerate(self.keys):
            if np.isfinite(self.std_errors[i]):
                se = f"{self.std_errors[i]:11.4g}"
                ci = f"[{self.intervals[i, 0]:.6g}, {self.intervals[i, 1]:.6g}]"
            else:
                se, ci = f"{'n/a':>11}", "not determined"
            line = f"{key:<28} {self.start[i]:12.6g} {self.values[i]:12.6g} {se} {ci:>27}"
            if key in self.profiles:
                lo, hi = ("open" if v is None else f"{v:.6g}" for v in self.profiles[key].interval)
                line += f" {f'[{lo}, {hi}]':>27}  {self.profiles[key].identifiability}"
            lines.append(line)
        lines.append("")
        for e in self.experiments:
            label = f"residual RMS ({e.name})" if len(self.experiments) > 1 else "residual RMS"
            lines.append(f"{label}: " + ", ".join(f"{c} {v:.4g}" for c, v in e.residual_rms.items()))
        if not self.experiments:
            lines.append("residual RMS: " + ", ".join(f"{c} {v:.4g}" for c, v in self.residual_rms.items()))
        if len(self.starts) > 1:
            lines.append(f"starts: {len(self.starts)}, {self.fraction_at_best:.0%} reached the best objective")
        if self.time_offset is not None:
            lines.append(self.time_offset.line())
        name = "IPOPT" if self.settings.get("optimizer") == "ipopt" else "trust region"
        status = f"stopped at {self.stopped_by}" if self.status is Status.STOPPED else str(self.status)
        if self.identifiability_report is not None:
            lines += [""] + self.identifiability_report.lines() + [""]
        lines.append(f"{name}: {status}, {count(self.iterations, 'iteration')} in "
                     f"{count(self.solves, 'solve')}, {self.wall_time:.2f} s")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The contents of ``fit.json`` (JSON types; None where a value is not determined).

        ``parameters_digest`` is that of the fitted parameter set (``fitted.toml``),
        ``start_parameters_digest`` that of the start; ``versions`` as in ``summary.json``.
        """
        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        free = {}
        profile_ci = self.profile_intervals
        classes = self.identifiability
        for i, key in enumerate(self.keys):
            free[key] = {
                "start": float(self.start[i]),
                "value": float(self.values[i]),
                "std_error": num(self.std_errors[i]),
                "ci95": [num(self.intervals[i, 0]), num(self.intervals[i, 1])],
                "scale": self.scales[i],
                "identifiable": bool(np.isfinite(self.std_errors[i])),
            }
            if self.bounds is not None:
                free[key]["bounds"] = [float(self.bounds[i, 0]), float(self.bounds[i, 1])]
            if key in self.profiles:
                free[key]["profile_ci95"] = [num(profile_ci[i, 0]), num(profile_ci[i, 1])]
            if key in classes:
                free[key]["identifiability"] = classes[key]
        return {
            "success": self.status is Status.CONVERGED,
            "status": self.status,
            "stopped_by": self.stopped_by,
            "cost": num(self.cost),
            "gradient_norm": num(self.gradient_norm),
            "step_norm": num(self.step_norm),
            "iterations": self.iterations,
            "solves": self.solves,
            "wall_time_s": self.wall_time,
            "free": free,
            "correlation": {"keys": self.keys, "matrix": [[num(x) for x in row] for row in self.correlation]},
            "residual_rms": self.residual_rms,
            "noise_std": self.noise_std,
            "samples": sum(int(len(e.targets.t)) for e in self.experiments) if self.experiments else
            int(len(self.targets.t)),
            "observations": sum(e.targets.observations for e in self.experiments) if self.experiments else
            self.targets.observations,
            "dof": self.dof,
            "interval_quantile": self.quantile,
            "warnings": self.warnings,
            "forward_check_max_difference": self.forward_difference,
            "targets": self.targets.source,
            "settings": self.settings,
            # the step control of a fit on error-controlled steps (kneedae.fitting.fit's frozen-grid rule); None:
            # fixed steps of settings.dt
            "step_control": self.settings.get("step_control"),
            "versions": versions(),
            "parameters_digest": parameters_digest(self.params.data),
            "start_parameters_digest": parameters_digest(self.start_params.data),
            "experiments": [e.to_dict() for e in self.experiments],
            "starts": self._starts_dict(),
            "profiles": {k: self._profile_dict(p) for k, p in self.profiles.items()},
            "identifiability": self.identifiability,
            "identifiability_report": None if self.identifiability_report is None else
            self.identifiability_report.to_dict(),
            "time_offset": None if self.time_offset is None else self.time_offset.as_dict(),
            **self._uncertainty_dict(),
        }

    def _uncertainty_dict(self) -> dict[str, Any]:
        """fit.json's model comparison (``aic``, ``aicc``, ``bic``, ``log_likelihood``, ``information``) and,
        when sampled, ``posterior`` and ``posterior_sampling``."""
        info = self.information
        out: dict[str, Any] = {key: info[key] for key in ("aic", "aicc", "bic", "log_likelihood")}
        out["information"] = {"k": info["k"], "n": info["n"],
                              "definition": "AIC = 2k - 2 log L, AICc = AIC + 2k(k+1)/(n-k-1), BIC = k log n - 2 log L;"
                                            " k = free parameters + estimated noise levels, log L Gaussian at the fit "
                                            "(estimated levels at their maximum-likelihood values)"}
        if self.posterior is not None:
            out["posterior"] = self.posterior.to_dict()
            out["posterior_sampling"] = self.posterior.sampling_dict()
        return out

    def _starts_dict(self) -> dict[str, Any]:
        best = min((r.objective for r in self.starts if r.converged), default=None)
        return {
            "count": len(self.starts),
            "seed": self.settings.get("seed"),
            "best_objective": best,
            "fraction_at_best": self.fraction_at_best if self.starts else None,
            "same_objective_tolerance": "1e-6 relative (at least 1e-6 absolute)",
            "runs": [{"index": r.index, "start": dict(zip(self.keys, map(float, r.start))),
                      "end": dict(zip(self.keys, map(float, r.end))), "objective": r.objective, "status": r.status,
                      "converged": r.converged, "iterations": r.iterations} for r in self.starts],
        }

    @staticmethod
    def _profile_dict(profile: Profile) -> dict[str, Any]:
        f = profile.free
        sides = {}
        for name, side in (("lower", profile.lower), ("upper", profile.upper)):
            sides[name] = {"end": side.end, "crossing": None if side.crossing is None else f.value(side.crossing)}
        points = [{"value": f.value(p.u), "delta": p.delta, "status": p.status, "converged": p.converged,
                   "values": dict(zip(profile.keys, map(float, profile.values(p))))} for p in profile.points()]
        return {"threshold": profile.threshold, "interval": list(profile.interval),
                "identifiability": profile.identifiability, **sides, "points": points}

    def save(self, out_dir: str | Path, parameters_name: str = "fitted.toml") -> list[Path]:
        """Write ``fit.json`` and the fitted parameter file (one per experiment).

        Parameters
        ----------
        out_dir : str or Path
            Folder, created if needed.
        parameters_name : str, default "fitted.toml"
            File name of the (first experiment's) parameter file, a complete one for ``kneedae simulate
            --config``; experiment i >= 2 gets ``<stem>_<i>.toml``.

        Returns
        -------
        list of Path
            The files written, ``fit.json`` first.

        Raises
        ------
        OSError
            The folder cannot be written; then none of the files is in ``out_dir`` (an earlier fit's there
            are removed). All appear whole or not at all, ``fit.json`` last.
        """
        out = Path(out_dir)
        stem = Path(parameters_name)
        names = [parameters_name] + [f"{stem.stem}_{i}{stem.suffix}" for i in range(2, len(self.experiments) + 1)]
        cases = [(e.targets.source, e.params) for e in self.experiments] or [(self.targets.source, self.params)]
        extra = ("posterior.npz",) if self.posterior is not None else ()
        with Staging(out, ("fit.json", *names, *extra), last="fit.json") as stage:
            if self.posterior is not None:
                self.posterior.save(stage.folder / "posterior.npz")
            (stage.folder / "fit.json").write_text(json_text(self.to_dict()))
            for name, (source, params) in zip(names, cases):
                header = (f"# Parameters fitted by kneedae fit to {plain(source, 1000)}\n"
                          f"# free: {', '.join(self.keys)}; {self.settings.get('optimizer', 'ipopt')} {self.status}\n")
                (stage.folder / name).write_text(header + params.to_toml())
        return [out / "fit.json"] + [out / name for name in (*names, *extra)]
