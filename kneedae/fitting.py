"""Parameter identification: fit model parameters to target curves as one nonlinear program.

Single shooting: the decision variables are the free parameters only. For given values the initial
pose solves the model's pose equations (a rootfinder, so free profiles or angles move it), the
converged Newmark march (:func:`~kneedae.solvers.newmark.converged_march`, the step of
``kneedae simulate``) gives the trajectory, and the objective is the weighted least-squares misfit
to the targets,

    f = 1/2 sum_i ((y_i - target_i) / sigma_i)^2,

with the trajectory interpolated to each sample time as the method itself sees it (constant
acceleration over a step) and the contact force filtered of Newmark's period-2h mode
(:func:`~kneedae.solvers.newmark.filtered_contact_force`). IPOPT solves it through CasADi with a
Gauss-Newton Hessian (J^T J, J differentiated exactly through every Newton solve). Positive
parameters are fitted as log(value / start), the others as (value - start) / scale, so every
variable is of order one. The simultaneous approach (the trajectory as variables, the step
equations as constraints) was measured first and did not converge; see the README.

Noise levels: a ``std_<column>`` column gives each sample's standard deviation. A column without
one has an unknown noise level of its own: the first solve weights it by a provisional level
(1 % of the column's range), its level is then estimated from its residuals, and, if there is more
than one column, a second (warm-started) solve uses the estimates (feasible generalised least
squares). The covariance of the fitted parameters is the Gauss-Newton one, (S^T S)^-1 with S the
sensitivity of the weighted residuals to the free parameters; intervals use Student's t with the
residual degrees of freedom when any noise level is estimated, the normal quantile when all are given.
"""

from __future__ import annotations

import csv
import difflib
import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .api import get_model, load_parameters, simulate
from .model import BASE_COLUMNS, KneeModel
from .parameters import ParameterError, Parameters, apply_overrides
from .solution import SimulationError, Solution
from .solvers.base import casadi_errors_quiet, time_grid
from .solvers.newmark import converged_march, filtered_contact_force, newmark_equations

#: Keys that may be freed besides the model's parameter vector (see :func:`fittable_keys`).
EXTRA_KEYS = ("ligaments.initial_strain", "initial.flexion_deg", "initial.tibia_contact")
#: Newton tolerance of the march inside the fit: the solvers' default.
NEWTON_TOLERANCE = 1e-14
#: IPOPT iterations per solve before the fit counts as failed.
MAX_ITERATIONS = 100
#: A final Gauss-Newton step (scaled parameters) this small counts as converged whatever the standard error.
GN_STEP_FLOOR = 1e-5
#: Correlation above which two parameters are reported as not separately identifiable.
CORRELATION_LIMIT = 0.99
#: Condition number of the scaled Gauss-Newton matrix above which it counts as near-singular.
CONDITION_LIMIT = 1e10
#: A free parameter whose factor-e change moves the weighted residuals by less than this
#: (in noise standard deviations, i.e. a standard error above 1000 in log scale) is not determined.
SENSITIVITY_LIMIT = 1e-3

_TYPICAL = {  # scale of linear-scale parameters whose start value may be zero
    "friction.mu": 0.01,
    "ligaments.initial_strain": 0.01,
    "initial.tibia_contact": 0.01,
    "load.moment": 1.0,
    "initial.flexion_deg": 10.0,
}


class TargetError(ValueError):
    """A targets file (or array) that cannot be fitted; ``str(err)`` is one line."""


class FitError(RuntimeError):
    """The fit did not succeed (IPOPT did not converge, or the fitted case does not run)."""

    def __init__(self, message: str, status: str = "", iterations: int = 0):
        self.status, self.iterations = status, iterations
        super().__init__(message)


# --- targets -----------------------------------------------------------------------------


@dataclass
class Targets:
    """Target samples: times, one column per fitted output, and optional standard deviations.

    Attributes
    ----------
    t : (m,) array
        Sample times (s), strictly increasing.
    columns : list of str
        Output names, as in ``trajectory.csv`` (e.g. ``force_MC``, ``contact_force``, ``flexion_deg``).
    values : (m, c) array
    std : (m, c) array
        Given standard deviations; NaN where a column has none.
    source : str
        Where the samples came from, for messages.
    """

    t: np.ndarray
    columns: list[str]
    values: np.ndarray
    std: np.ndarray
    source: str = "targets"

    @property
    def given_std(self) -> list[bool]:
        """Per column: whether its standard deviations are given (else they are estimated)."""
        return [bool(np.all(np.isfinite(self.std[:, j]))) for j in range(len(self.columns))]

    @classmethod
    def from_columns(cls, data: Mapping[str, Sequence[float]], source: str = "targets") -> Targets:
        """Targets from arrays.

        Parameters
        ----------
        data : mapping of str to sequences of float
            ``t``, output columns and optional ``std_<column>`` entries, all of the same length.
        source : str, default "targets"
            Named at the start of every error message.

        Returns
        -------
        Targets

        Raises
        ------
        TargetError
            No ``t`` or no output column, a ``std_`` entry without its column, ragged, non-numeric
            or non-finite values, times that do not increase strictly, a non-positive standard
            deviation.
        """
        if "t" not in data:
            raise TargetError(f"{source}: no column 't' (the sample times)")
        names = [k for k in data if k != "t"]
        std_names = [k for k in names if k.startswith("std_")]
        columns = [k for k in names if not k.startswith("std_")]
        for k in std_names:
            if k[4:] not in columns:
                raise TargetError(f"{source}: column {k!r} gives the standard deviation of {k[4:]!r}, "
                                  f"which is not a target column")
        if not columns:
            raise TargetError(f"{source}: no target column besides 't'")
        arrays = {}
        for k in ["t"] + names:
            try:
                arrays[k] = np.asarray(data[k], dtype=float).ravel()
            except (TypeError, ValueError):
                raise TargetError(f"{source}: column {k!r} is not numeric") from None
        m = len(arrays["t"])
        if m == 0:
            raise TargetError(f"{source}: no samples")
        for k, a in arrays.items():
            if len(a) != m:
                raise TargetError(f"{source}: column {k!r} has {len(a)} values, 't' has {m}")
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise TargetError(f"{source}: column {k!r}, sample {bad[0] + 1}: value {float(a[bad[0]])!r} "
                                  f"is not finite")
        t = arrays["t"]
        dec = np.flatnonzero(np.diff(t) <= 0)
        if dec.size:
            i = dec[0] + 1
            raise TargetError(f"{source}: times must increase strictly: sample {i + 1} has t = {float(t[i])!r} "
                              f"after t = {float(t[i - 1])!r}")
        values = np.column_stack([arrays[c] for c in columns])
        std = np.full_like(values, np.nan)
        for j, c in enumerate(columns):
            if f"std_{c}" in arrays:
                s = arrays[f"std_{c}"]
                bad = np.flatnonzero(s <= 0)
                if bad.size:
                    raise TargetError(f"{source}: column 'std_{c}', sample {bad[0] + 1}: "
                                      f"standard deviation {float(s[bad[0]])!r} must be positive")
                std[:, j] = s
        return cls(t, columns, values, std, source)


def read_targets(path: str | Path) -> Targets:
    """Read a targets CSV: a header with ``t`` and output columns, then one row per sample.

    The file is UTF-8 text (a byte-order mark, as spreadsheet programs write it, is skipped), comma
    separated, with any line endings; spaces around names and numbers and blank lines are ignored.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    Targets
        The samples, not yet checked against a model (:func:`fit` checks the column names and the
        horizon).

    Raises
    ------
    TargetError
        One line naming the file, and the line, column and value where there is one: an unreadable,
        non-UTF-8 or empty file, a missing, unnamed or repeated column, a row of the wrong length, a
        non-numeric or non-finite value, times that do not increase, or a non-positive standard
        deviation.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise TargetError(f"{path}: cannot read the targets file: not UTF-8 text (byte "
                          f"0x{err.object[err.start]:02x} at offset {err.start})") from None
    except OSError as err:
        raise TargetError(f"{path}: cannot read the targets file ({err.strerror or err})") from None
    rows = [(line, r) for line, r in enumerate(csv.reader(text.splitlines()), start=1)
            if r and any(cell.strip() for cell in r)]
    if not rows:
        raise TargetError(f"{path}: empty targets file")
    header_line, header = rows[0][0], [h.strip() for h in rows[0][1]]
    if "" in header:
        raise TargetError(f"{path}: line {header_line}: column {header.index('') + 1} of the header has no name")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise TargetError(f"{path}: column {dup!r} appears twice")
    if "t" not in header:
        raise TargetError(f"{path}: no column 't' (the sample times) in the header {','.join(header)}")
    data: dict[str, list[float]] = {h: [] for h in header}
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise TargetError(f"{path}: line {line} has {len(row)} fields, the header has {len(header)}")
        for h, cell in zip(header, row):
            try:
                data[h].append(float(cell))
            except ValueError:
                raise TargetError(f"{path}: line {line}, column {h!r}: {cell.strip()!r} is not a number") from None
    return Targets.from_columns(data, source=str(path))


# --- free parameters ---------------------------------------------------------------------


def fittable_keys(params: Parameters) -> list[str]:
    """Every key :func:`fit` can free for ``params``' structure.

    Parameters
    ----------
    params : Parameters
        A parameter set; its profiles' degrees and its ligaments decide the keys.

    Returns
    -------
    list of str
        The numbers of the model's parameter vector (stiffnesses, insertions, profile coefficients
        ``femur.profile[i]``, body, load, friction, gravity components),
        ``ligaments.<name>.reference_length``, ``ligaments.initial_strain``, ``initial.flexion_deg``
        and ``initial.tibia_contact``.
    """
    model = get_model(params)
    return list(model.parameter_keys) + [f"ligaments.{m}.reference_length" for m in model.ligaments] + list(EXTRA_KEYS)


def _value(params: Parameters, model: KneeModel, key: str) -> float:
    if key.endswith(".reference_length"):
        name = key.split(".")[1]
        return float(model.reference_lengths(params)[model.ligaments.index(name)])
    if key.endswith("]"):
        base, index = key[:-1].split("[")
        return float(params[base][int(index)])
    return float(params[key])


def _is_positive(key: str) -> bool:
    """Keys that the parameter schema requires to be positive (``load.peak``: non-negative): fitted in log scale."""
    leaf = key.split(".")[-1]
    return leaf in ("stiffness", "reference_length", "mass", "leg_mass_fraction", "tibia_length",
                    "gyration_ratio", "peak", "duration", "slip_velocity")


def _with_values(params: Parameters, values: Mapping[str, float]) -> Parameters:
    """``params`` with the free keys set (indexed keys set element-wise)."""
    changes: dict[str, Any] = {}
    for key, value in values.items():
        if key.endswith("]"):
            base, index = key[:-1].split("[")
            current = changes.get(base, params[base])
            current[int(index)] = float(value)
            changes[base] = current
        else:
            changes[key] = float(value)
    return params.updated(changes)


@dataclass(frozen=True)
class _Free:
    key: str
    start: float
    log: bool
    scale: float

    def value(self, u):
        return self.start * np.exp(u) if self.log else self.start + self.scale * u


def _free_parameters(params: Parameters, model: KneeModel, free: Sequence[str]) -> list[_Free]:
    allowed = fittable_keys(params)
    out = []
    for key in free:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise ParameterError("--free", key, f"not a parameter that can be fitted; {hint}fittable keys are the "
                                 "model's numbers, e.g. ligaments.MC.stiffness, friction.mu, ligaments.initial_strain")
        if key in [f.key for f in out]:
            raise ParameterError("--free", key, "named twice")
        start = _value(params, model, key)
        if _is_positive(key) and start > 0:  # load.peak may be 0
            out.append(_Free(key, start, True, 1.0))
        else:
            out.append(_Free(key, start, False, abs(start) if start != 0 else _TYPICAL.get(key, 1.0)))
    return out


# --- result ------------------------------------------------------------------------------


@dataclass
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
    status : str
        IPOPT's return status; ``iterations`` its iteration count (all solves).
    warnings : list of str
        Identifiability warnings.
    params : Parameters
        The parameter set with the fitted values, ready to simulate or save.
    solution : Solution
        A forward simulation at the fitted values.
    fitted : (m, c) array
        The fitted curves at the sample times.
    """

    keys: list[str]
    start: np.ndarray
    values: np.ndarray
    std_errors: np.ndarray
    intervals: np.ndarray
    correlation: np.ndarray
    residual_rms: dict[str, float]
    noise_std: dict[str, dict[str, Any]]
    status: str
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
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def identifiable(self) -> np.ndarray:
        """Per free key: whether the targets determine it (it has a standard error)."""
        return np.isfinite(self.std_errors)

    def table(self) -> str:
        """The fitted parameters as a fixed-width text table."""
        head = f"{'parameter':<28} {'start':>12} {'fitted':>12} {'std error':>11} {'95% interval':>27}"
        lines = [head, "-" * len(head)]
        for i, key in enumerate(self.keys):
            if np.isfinite(self.std_errors[i]):
                se = f"{self.std_errors[i]:11.4g}"
                ci = f"[{self.intervals[i, 0]:.6g}, {self.intervals[i, 1]:.6g}]"
            else:
                se, ci = f"{'n/a':>11}", "not determined"
            lines.append(f"{key:<28} {self.start[i]:12.6g} {self.values[i]:12.6g} {se} {ci:>27}")
        lines.append("")
        lines.append("residual RMS: " + ", ".join(f"{c} {v:.4g}" for c, v in self.residual_rms.items()))
        lines.append(f"IPOPT: {self.status}, {self.iterations} iterations in {self.solves} solve(s), "
                     f"{self.wall_time:.2f} s")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The contents of ``fit.json`` (JSON types; None where a value is not determined)."""
        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        free = {}
        for i, key in enumerate(self.keys):
            free[key] = {
                "start": float(self.start[i]),
                "value": float(self.values[i]),
                "std_error": num(self.std_errors[i]),
                "ci95": [num(self.intervals[i, 0]), num(self.intervals[i, 1])],
                "scale": self.scales[i],
                "identifiable": bool(np.isfinite(self.std_errors[i])),
            }
        return {
            "success": True,
            "status": self.status,
            "iterations": self.iterations,
            "solves": self.solves,
            "wall_time_s": self.wall_time,
            "free": free,
            "correlation": {"keys": self.keys, "matrix": [[num(x) for x in row] for row in self.correlation]},
            "residual_rms": self.residual_rms,
            "noise_std": self.noise_std,
            "samples": int(len(self.targets.t)),
            "observations": int(self.targets.values.size),
            "dof": self.dof,
            "interval_quantile": self.quantile,
            "warnings": self.warnings,
            "forward_check_max_difference": self.forward_difference,
            "targets": self.targets.source,
            "settings": self.settings,
        }

    def save(self, out_dir: str | Path, parameters_name: str = "fitted.toml") -> list[Path]:
        """Write ``fit.json`` and the fitted parameter file.

        Parameters
        ----------
        out_dir : str or Path
            Folder, created if needed.
        parameters_name : str, default "fitted.toml"
            File name of the parameter file (a complete one, for ``kneedae simulate --config``).

        Returns
        -------
        list of Path
            The two files written.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        json_path, toml_path = out / "fit.json", out / parameters_name
        json_path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        header = (f"# Parameters fitted by kneedae fit to {self.targets.source}\n"
                  f"# free: {', '.join(self.keys)}; IPOPT {self.status}\n")
        toml_path.write_text(header + self.params.to_toml())
        return [json_path, toml_path]


def sample(solution: Solution, times: Sequence[float], columns: Sequence[str]) -> np.ndarray:
    """Output columns of a solution at any times inside it, as :func:`fit` sees its trajectory.

    The motion is interpolated as the Newmark method sees it (constant acceleration over a step: q
    quadratic, v linear; s and N linear), with the contact force filtered
    (:func:`~kneedae.solvers.newmark.filtered_contact_force`), so targets made with it from a
    forward run of the same step are reproduced exactly at the true parameters.

    Parameters
    ----------
    solution : Solution
        A Newmark run.
    times : sequence of float
        Sample times (s) inside the solution's span.
    columns : sequence of str
        Output names, as in ``trajectory.csv``.

    Returns
    -------
    (m, c) numpy.ndarray
        One row per time, one column per name.

    Raises
    ------
    ValueError
        A time outside the solution's span.
    """
    model = get_model(solution.params)
    grid = solution.t
    times = np.asarray(times, dtype=float)
    if times.size and (times.min() < grid[0] or times.max() > grid[-1] * (1 + 1e-12)):
        raise ValueError(f"times must lie in [{grid[0]}, {grid[-1]}] s")
    index = [model.output_names.index(c) for c in columns]
    x = np.column_stack([solution.q, solution.s, filtered_contact_force(solution.N), solution.v, solution.a]).T
    k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, len(grid) - 2)
    h = np.diff(grid)[k]
    q, s, n, v = newmark_equations(model).interpolate(x[:, k], x[:, k + 1], (times - grid[k])[None, :], h[None, :])
    p, l = model.parameter_vector(solution.params), model.reference_lengths(solution.params)  # noqa: E741
    y = np.array(model.outputs(q, s, n, v, times[None, :], p, l))
    return y[index, :].T


# --- the NLP -----------------------------------------------------------------------------


class _Problem:
    """The NLP for one model, free set, grid and sample layout (single shooting, see the module text)."""

    def __init__(self, model: KneeModel, params: Parameters, free: list[_Free], grid: np.ndarray, targets: Targets,
                 ipopt_options: Mapping[str, Any]):
        n, nu = len(grid) - 1, len(free)
        columns = [model.output_names.index(c) for c in targets.columns]
        u = ca.MX.sym("u", nu)
        sigma = ca.MX.sym("sigma", targets.values.shape[0], len(columns))
        norm = ca.MX.sym("norm")  # objective scale, see solve()

        # The parameter set's numbers, the free ones replaced by functions of their scaled variables.
        p_entries = [ca.MX(v) for v in model.parameter_vector(params)]
        extra = {k: ca.MX(params[k]) for k in EXTRA_KEYS}
        ref_free: dict[str, ca.MX] = {}
        for i, f in enumerate(free):
            value = f.start * ca.exp(u[i]) if f.log else f.start + f.scale * u[i]
            if f.key in model.parameter_keys:
                p_entries[model.parameter_keys.index(f.key)] = value
            elif f.key in extra:
                extra[f.key] = value
            else:
                ref_free[f.key.split(".")[1]] = value
        p = ca.vertcat(*p_entries)
        # The initial pose solves its equations (MODEL.md section 7) for the current parameters, from
        # the start pose: free profile coefficients or initial angles move it.
        pose_sym = ca.MX.sym("pose", 5)
        pose_p = ca.MX.sym("pose_p", p.shape[0] + 2)
        pose_eq = ca.Function("pose_eq", [pose_sym, pose_p], [model.initial_pose_residual(
            pose_sym[0:3], pose_sym[3:5], pose_p[:-2], pose_p[-2], pose_p[-1])])
        pose_solver = ca.rootfinder("initial_pose", "newton", pose_eq, {"abstol": 1e-15, "error_on_fail": True})
        q_start, s_start = model.initial_pose(params)
        pose = pose_solver(np.concatenate([q_start, s_start]),
                           ca.vertcat(p, extra["initial.flexion_deg"], extra["initial.tibia_contact"]))
        q0, s0 = pose[0:3], pose[3:5]
        strained = model.strained_reference_lengths(q0, p, extra["ligaments.initial_strain"])
        l_entries = []
        for i, name in enumerate(model.ligaments):
            given = params["ligaments"][name].get("reference_length")
            l_entries.append(ref_free[name] if name in ref_free else ca.MX(given) if given is not None else strained[i])
        l = ca.vertcat(*l_entries)  # noqa: E741

        # The consistent initial state, the converged Newmark march, the states at the sample times.
        zero3, zero2 = ca.MX.zeros(3), ca.MX.zeros(2)
        a0, _, n0 = model.accelerations(q0, s0, zero3, zero2, 0, p, l, 0)
        x0 = ca.vertcat(q0, s0, n0, zero3, a0)
        steps = np.diff(grid)
        x = converged_march(model, n, NEWTON_TOLERANCE)(x0, ca.DM(grid[1:]).T, ca.DM(steps).T, p, l)
        x_all = ca.horzcat(x0, x)
        x_all = ca.vertcat(x_all[0:5, :], filtered_contact_force(x_all[5, :]), x_all[6:, :])
        k = np.clip(np.searchsorted(grid, targets.t, side="right") - 1, 0, n - 1)
        m = len(targets.t)
        q_i, s_i, n_i, v_i = newmark_equations(model).interpolate.map(m)(
            x_all[:, k.tolist()], x_all[:, (k + 1).tolist()], ca.DM(targets.t - grid[k]).T, ca.DM(steps[k]).T)
        y = model.outputs.map(m)(q_i, s_i, n_i, v_i, ca.DM(targets.t).T, p, l)[columns, :].T  # m x c
        residual = ca.vec((y - ca.DM(targets.values)) / sigma)

        nlp_p = ca.vertcat(ca.vec(sigma), norm)
        jac_r = ca.jacobian(residual, u)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        gauss_newton = ca.Function("nlp_hess_l", [u, nlp_p, lam_f, lam_g],
                                   [ca.triu(lam_f / norm * (jac_r.T @ jac_r))],
                                   ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        self.solver = ca.nlpsol("kneedae_fit", "ipopt", {"x": u, "p": nlp_p, "f": 0.5 * ca.sumsqr(residual) / norm}, {
            "hess_lag": gauss_newton,
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            # Converged when the optimality error is small, or (acceptable) when it is moderate and the
            # objective stops changing: near the optimum of a noisy fit the objective is flat to round-off
            # long before its gradient meets a tight tolerance. Convergence is checked again on the
            # parameters afterwards (the size of one more Gauss-Newton step).
            "ipopt.tol": 1e-8,
            "ipopt.acceptable_tol": 1e-3,
            "ipopt.acceptable_obj_change_tol": 1e-13,
            "ipopt.acceptable_iter": 2,
            "ipopt.constr_viol_tol": 1e-12,
            "ipopt.max_iter": MAX_ITERATIONS,
            **{f"ipopt.{k}": v for k, v in ipopt_options.items()},
        })
        self.curves = ca.Function("fit_curves", [u, sigma], [ca.densify(y), residual])
        self.sensitivity = ca.Function("fit_sensitivity", [u, sigma], [ca.densify(jac_r)])
        self.rejected_trials = 0

    def solve(self, w0: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, str, int, bool]:
        """IPOPT from ``w0`` with noise levels ``sigma``: (w, status, iterations, converged)."""
        # Objective scaled by the largest Gauss-Newton curvature at the start: IPOPT's gradient
        # tolerance then bounds the distance to the optimum in the scaled parameters.
        s0 = np.array(self.sensitivity(w0, sigma))
        norm = float(np.max(np.sum(s0**2, axis=0), initial=0.0)) or 1.0
        # Trial points where the march fails (Newton) are IPOPT's to reject; CasADi's report of each is not shown.
        with casadi_errors_quiet(passthrough=False) as held:
            sol = self.solver(x0=w0, p=np.concatenate([sigma.ravel(order="F"), [norm]]))
        stats = self.solver.stats()
        status = stats.get("return_status", "unknown")
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        self.rejected_trials += "".join(held).count("WARNING(")
        return np.array(sol["x"]).ravel(), status, int(stats.get("iter_count", 0)), ok


# --- statistics --------------------------------------------------------------------------


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the regularised incomplete beta function (modified Lentz)."""
    tiny, c, d = 1e-300, 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
        m2 = 2 * m
        even = m * (b - m) * x / ((a + m2 - 1) * (a + m2))
        odd = -(a + m) * (a + b + m) * x / ((a + m2) * (a + m2 + 1))
        for num in (even, odd):
            d = 1 + num * d
            d = 1 / (d if abs(d) > tiny else tiny)
            c = 1 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1) < 1e-15:
            break
    return h


def _student_t_cdf(t: float, dof: float) -> float:
    if t == 0:
        return 0.5
    x = dof / (dof + t * t)
    a, b = dof / 2, 0.5
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    ibeta = front * _betacf(a, b, x) / a if x < (a + 1) / (a + b + 2) else 1 - front * _betacf(b, a, 1 - x) / b
    return 1 - 0.5 * ibeta if t > 0 else 0.5 * ibeta


def t_quantile(prob: float, dof: float) -> float:
    """Quantile of Student's t distribution, by bisection on its CDF.

    Parameters
    ----------
    prob : float
        Probability, in (0, 1).
    dof : float
        Degrees of freedom, positive; ``math.inf`` gives the normal quantile.

    Returns
    -------
    float
        The value below which the distribution has probability ``prob`` (to about 1e-12).
    """
    if not math.isfinite(dof):
        from statistics import NormalDist

        return NormalDist().inv_cdf(prob)
    lo, hi = -1e4, 1e4
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _student_t_cdf(mid, dof) < prob:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# --- the driver --------------------------------------------------------------------------


def _targets_checked(targets: Targets | str | Path | Mapping, model: KneeModel, t_end: float) -> Targets:
    if isinstance(targets, (str, Path)):
        targets = read_targets(targets)
    elif not isinstance(targets, Targets):
        targets = Targets.from_columns(targets)
    allowed = list(BASE_COLUMNS) + [f"length_{m}" for m in model.ligaments] + [f"force_{m}" for m in model.ligaments]
    for c in targets.columns:
        if c not in allowed:
            raise TargetError(f"{targets.source}: unknown column {c!r}; target columns are trajectory.csv's "
                              f"(e.g. {', '.join(['contact_force', 'flexion_deg'] + allowed[-len(model.ligaments):])})")
        if c == "load":
            raise TargetError(f"{targets.source}: column 'load' is an input, not something a parameter can fit")
    if targets.t[0] < 0 or targets.t[-1] > t_end * (1 + 1e-12):
        bad = targets.t[0] if targets.t[0] < 0 else targets.t[-1]
        raise TargetError(f"{targets.source}: sample time t = {float(bad)!r} is outside the horizon [0, {t_end}] s "
                          f"(simulation.t_end)")
    return targets


def fit(
    targets: Targets | str | Path | Mapping[str, Sequence[float]],
    params: Parameters | str | Path | None = None,
    *,
    free: Iterable[str] | None = None,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
    progress: bool = False,
    ipopt_options: Mapping[str, Any] | None = None,
) -> FitResult:
    """Fit free parameters so that the Newmark solution reproduces target curves.

    Parameters
    ----------
    targets : Targets, path to a CSV, or mapping of columns
        ``t`` and any of ``trajectory.csv``'s output columns (``force_<ligament>``,
        ``contact_force``, ``flexion_deg``, ...), optionally ``std_<column>``. Times anywhere in
        [0, simulation.t_end]; the horizon of the fit ends at the first step at or after the last one.
    params : Parameters, path or None
        The start values and everything held fixed; None for the ``paper`` preset.
    free : iterable of str, optional
        Keys to fit (see :func:`fittable_keys`). Default: every ligament's stiffness.
    overrides : mapping or "KEY=VALUE" strings, optional
        Applied to ``params`` first (``simulation.dt`` sets the step of the fit).
    progress : bool, default False
        Print one line per stage to stderr.
    ipopt_options : mapping, optional
        Extra IPOPT options (without the ``ipopt.`` prefix), e.g. ``{"print_level": 5}``.

    Returns
    -------
    FitResult

    Raises
    ------
    TargetError, ParameterError
        Bad targets or a bad parameter or free key (one-line messages).
    FitError
        IPOPT did not converge, or the start or fitted case does not run; nothing is returned.
    """
    started = time.perf_counter()
    if not isinstance(params, Parameters):
        params = load_parameters(params, overrides)
    elif overrides:
        params = apply_overrides(params, overrides)
    model = get_model(params)
    model.initial_pose(params)
    dt, t_end = params["simulation.dt"], params["simulation.t_end"]
    targets = _targets_checked(targets, model, t_end)
    keys = list(free) if free is not None else [f"ligaments.{m}.stiffness" for m in model.ligaments]
    if not keys:
        raise ParameterError("--free", "", "no parameter to fit")
    frees = _free_parameters(params, model, keys)
    n_obs = targets.values.size
    if n_obs <= len(frees):
        raise TargetError(f"{targets.source}: {n_obs} target values cannot determine {len(frees)} parameters")

    # Horizon: the step grid up to the first point at or after the last sample.
    full = time_grid(t_end, dt)
    n = max(int(np.searchsorted(full, targets.t[-1] - 1e-12 * t_end, side="left")), 1)
    n = min(n + 1, len(full) - 1)  # one step more, for the contact-force filter at the last sample
    horizon = float(full[n])
    try:
        start_sol = simulate(params, t_end=horizon)
    except SimulationError as err:
        raise FitError(f"the start values do not run: {err}", "start simulation failed") from None
    grid = start_sol.t
    if progress:
        _say(f"fit: building the NLP ({len(grid) - 1} steps, {len(frees)} free, {n_obs} target values)")
    problem = _Problem(model, params, frees, grid, targets, ipopt_options or {})
    w = np.zeros(len(frees))

    given = targets.given_std
    spread = np.ptp(targets.values, axis=0)
    spread = np.where(spread > 0, spread, np.maximum(np.abs(targets.values).max(axis=0), 1.0))
    sigma = np.where(np.isfinite(targets.std), targets.std, 0.01 * spread[None, :])
    stages = 1 if all(given) or len(given) == 1 else 2
    iterations, solves, statuses = 0, 0, []
    for stage in range(stages):
        if progress:
            _say(f"fit: IPOPT solve {stage + 1} of {stages}")
        solved_sigma = sigma  # the weights of the objective IPOPT minimises in this solve
        w, status, iters, ok = problem.solve(w, sigma)
        iterations, solves = iterations + iters, solves + 1
        statuses.append(status)
        if not ok:
            raise FitError(f"IPOPT did not converge: {status} after {iters} iterations", status, iterations)
        if stage + 1 < stages:
            sigma = _noise_levels(problem, w, sigma, targets, len(frees))
            if np.all(sigma < 1e-7 * spread[None, :]):
                break  # the targets are reproduced to round-off: the weights no longer matter

    sigma = _noise_levels(problem, w, sigma, targets, len(frees))
    y = np.array(problem.curves(w, sigma)[0])
    sens = np.array(problem.sensitivity(w, sigma))
    fitted = y.reshape(len(targets.t), len(targets.columns))
    values = np.array([f.value(wi) for f, wi in zip(frees, w)])
    try:
        fitted_params = _with_values(params, dict(zip(keys, values)))
    except ParameterError as err:  # the NLP is unbounded: a value outside its valid range ends here
        raise FitError(f"the best fit is not a valid parameter set: {err}", statuses[-1], iterations) from None
    try:
        model.initial_pose(fitted_params)
        solution = simulate(fitted_params)
    except (ParameterError, SimulationError) as err:
        raise FitError(f"the fitted parameters do not give a complete run: {err}", statuses[-1], iterations) from None

    # Converged in the parameters: one more Gauss-Newton step on the objective IPOPT minimised (the
    # weights of the last solve, not the levels re-estimated after it, whose optimum lies slightly
    # elsewhere) would move none of them by more than 1 % of its standard error or 1e-5 of its scale
    # (noiseless targets make standard errors tiny).
    residual = np.array(problem.curves(w, solved_sigma)[1]).ravel()
    gn_step = -np.linalg.lstsq(np.array(problem.sensitivity(w, solved_sigma)), residual, rcond=None)[0]
    estimated = not all(given)
    dof = n_obs - len(frees)
    quantile = t_quantile(0.975, dof if estimated else math.inf)
    se_u, corr, warnings = _covariance(sens, keys)
    std_errors = np.where(np.isfinite(se_u), [abs(f.start * math.exp(wi)) * s if f.log else f.scale * s
                                              for f, wi, s in zip(frees, w, np.nan_to_num(se_u, nan=0.0))], np.nan)
    moving = [i for i in range(len(frees)) if np.isfinite(se_u[i]) and abs(gn_step[i]) > 0.01 * se_u[i]
              and abs(gn_step[i]) > GN_STEP_FLOOR]
    if moving:
        i = moving[0]
        raise FitError(f"IPOPT stopped ({statuses[-1]}) short of the optimum: one more Gauss-Newton step would move "
                       f"{keys[i]} by {gn_step[i]:.3g} (scaled), {abs(gn_step[i]) / se_u[i]:.2g} standard errors",
                       statuses[-1], iterations)
    intervals = np.full((len(frees), 2), np.nan)
    for i, f in enumerate(frees):
        if np.isfinite(se_u[i]):
            lo, hi = w[i] - quantile * se_u[i], w[i] + quantile * se_u[i]
            intervals[i] = [f.value(lo), f.value(hi)]

    residual_rms = {c: float(np.sqrt(np.mean((fitted[:, j] - targets.values[:, j]) ** 2)))
                    for j, c in enumerate(targets.columns)}
    noise = {c: {"value": float(np.mean(sigma[:, j])), "source": "given" if given[j] else "estimated"}
             for j, c in enumerate(targets.columns)}
    # The forward run at the fitted values must reproduce the NLP's curves.
    forward_curves = sample(solution, targets.t, targets.columns)
    forward = {c: float(np.max(np.abs(forward_curves[:, j] - fitted[:, j]))) for j, c in enumerate(targets.columns)}
    settings = {"dt": dt, "horizon": horizon, "steps": len(grid) - 1, "formulation": "single shooting",
                "hessian": "gauss-newton", "rejected_trial_points": problem.rejected_trials,
                "final_gauss_newton_step": float(np.max(np.abs(gn_step), initial=0.0))}
    for j, c in enumerate(targets.columns):
        if np.all(np.abs(targets.values[:, j]) == 0) and np.all(np.abs(fitted[:, j]) == 0):
            warnings.append(f"target {c} is zero throughout and stays zero: it carries no information")
    return FitResult(
        keys=keys, start=np.array([f.start for f in frees]), values=values, std_errors=std_errors,
        intervals=intervals, correlation=corr, residual_rms=residual_rms, noise_std=noise,
        status=statuses[-1], iterations=iterations, wall_time=time.perf_counter() - started, warnings=warnings,
        params=fitted_params, start_params=params, solution=solution, start_solution=start_sol, targets=targets,
        fitted=fitted, scales=["log" if f.log else "linear" for f in frees], solves=solves, dof=dof,
        quantile=quantile, forward_difference=forward, settings=settings,
    )


def _noise_levels(problem: _Problem, w: np.ndarray, sigma: np.ndarray, targets: Targets, n_free: int) -> np.ndarray:
    """Given standard deviations where there are, else each column's level from its residuals."""
    y = np.array(problem.curves(w, sigma)[0]).reshape(targets.values.shape)
    out = sigma.copy()
    m, c = targets.values.shape
    for j in range(c):
        if np.all(np.isfinite(targets.std[:, j])):
            continue
        ssr = float(np.sum((y[:, j] - targets.values[:, j]) ** 2))
        dof = m - n_free * m / targets.values.size  # the parameters' share of this column's samples
        level = math.sqrt(ssr / max(dof, 1.0))
        floor = 1e-13 * max(float(np.max(np.abs(targets.values[:, j]))), 1e-300)
        out[:, j] = max(level, floor)
    return out


def _covariance(sens: np.ndarray, keys: list[str]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Standard errors of the scaled parameters, their correlation, and identifiability warnings."""
    k = len(keys)
    norms = np.linalg.norm(sens, axis=0)
    warnings = []
    weak = (norms < SENSITIVITY_LIMIT) | (norms < 1e-8 * max(norms.max(), 1e-300))
    for i in np.flatnonzero(weak):
        warnings.append(f"{keys[i]}: the targets are insensitive to it (a factor-e change moves the weighted "
                        f"residuals by {norms[i]:.2g} noise standard deviations); it is not determined and stays "
                        f"near its start value (a ligament slack over the targets' time span does this)")
    se = np.full(k, np.nan)
    corr = np.full((k, k), np.nan)
    keep = np.flatnonzero(~weak)
    if keep.size:
        h = sens[:, keep].T @ sens[:, keep]
        d = np.sqrt(np.diag(h))
        scaled = h / np.outer(d, d)
        eig = np.linalg.eigvalsh(scaled)
        cond = eig[-1] / max(eig[0], 1e-300)
        if cond > CONDITION_LIMIT:
            warnings.append(f"the Gauss-Newton matrix is near-singular (condition number {cond:.2g} after "
                            f"scaling): the targets determine a combination of {', '.join(keys[i] for i in keep)} "
                            f"better than each one")
        cov = np.linalg.pinv(h) if cond > 1e15 else np.linalg.inv(h)
        sd = np.sqrt(np.maximum(np.diag(cov), 0))
        se[keep] = sd
        c = cov / np.outer(sd, sd)
        corr[np.ix_(keep, keep)] = c
        for a in range(len(keep)):
            for b in range(a + 1, len(keep)):
                if abs(c[a, b]) > CORRELATION_LIMIT:
                    warnings.append(f"{keys[keep[a]]} and {keys[keep[b]]} are correlated at {c[a, b]:.4f} "
                                    f"(beyond {CORRELATION_LIMIT}): the targets hardly tell them apart")
    return se, corr, warnings


def _say(text: str) -> None:
    import sys

    print(text, file=sys.stderr, flush=True)
