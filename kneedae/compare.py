"""Integrator comparison: every method at several settings against one tight reference.

The methods: average-acceleration Newmark (converged and the paper's single linearisation), the
generalised-alpha family at several spectral radii, HHT-alpha at several alphas, and IDAS at several
tolerances. The reference is IDAS at rtol 1e-12 on the finest step grid, cross-checked against the
Richardson extrapolation of converged Newmark at the two finest steps (the gap is reported, so the
reference's own error is known).

Each row measures a setting's cost (wall time of a warm run, steps), its largest error in the flexion
angle, the contact force and the ligament forces (and a patella's patellofemoral and tendon forces), the
amplitude of a period-2h oscillation in a fixed-step run's N (the part of its error that alternates in sign
every step; NaN for IDAS and error-controlled rows, whose output rows are not their steps), the invariants'
drift (position constraints; the velocity constraints, as the part of C_q v that no sliding of the contact
point explains), and the energy the method dissipates on its own (the same setting with mu = 0, where the
exact balance is constant).
"""

from __future__ import annotations

import csv
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from . import codegen
from .api import get_model, make_solver
from .errors import OptionError, SimulationError, option
from .model import KneeModel
from .parameters import Parameters, require_parameters
from .schema import TOLERANCE_RANGE, step_problem, steps_problem
from .solution import Solution, Status
from .solvers.blocks import contact_force
from .solvers.grid import SAME_TIME
from .solvers.selfcheck import load_breaks, period_2h_amplitude

COLUMNS = ("method", "setting", "wall_s", "steps", "max_flexion_error_deg", "max_force_error_N",
           "max_constraint_residual", "energy_drift_J", "max_contact_force_error_N", "max_ligament_force_error_N",
           "period_2h_amplitude_N", "max_velocity_drift")
#: The columns after :data:`COLUMNS` for a set with a patella: the largest errors in its two forces.
PATELLA_COLUMNS = ("max_pf_contact_force_error_N", "max_tendon_force_error_N")
#: The patella's forces, the trajectory columns measured in :data:`PATELLA_COLUMNS`.
PATELLA_FORCES = ("pf_contact_force", "tendon_force")
DEFAULT_STEPS = (4e-4, 2e-4, 1e-4, 5e-5)
DEFAULT_RTOLS = (1e-4, 1e-6, 1e-8, 1e-10)
REFERENCE_RTOL = 1e-12


@dataclass(frozen=True)
class Variant:
    """A method with its fixed options, run at each step size (or, for IDAS, each tolerance)."""

    method: str
    options: tuple[tuple[str, Any], ...] = ()
    controlled: bool = False  # a one-step method on error-controlled steps, run at each tolerance

    @property
    def label(self) -> str:
        return " ".join([self.method] + [f"{k}={_number(v)}" for k, v in self.options]
                        + (["error-controlled"] if self.controlled else []))

    @property
    def adaptive(self) -> bool:
        """Whether it is run at tolerances (IDAS, or a one-step method on error-controlled steps)."""
        return self.method == "idas" or self.controlled


def _number(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


#: The methods measured by default.
DEFAULT_VARIANTS = (
    Variant("newmark"),
    Variant("newmark-linearised"),
    *(Variant("generalized-alpha", (("rho_inf", rho),)) for rho in (1.0, 0.9, 0.7, 0.6, 0.0)),
    *(Variant("hht", (("alpha", alpha),)) for alpha in (-0.05, -0.2, -1 / 3)),
    Variant("idas"),
    # Not Newmark: its undamped period-2h mode keeps its local-error estimate from falling with h, so over a
    # long frictionless horizon its error-controlled step collapses (2e-7 s by t = 1 s at rtol 1e-5 over 2 s).
    *(Variant(m, controlled=True) for m in ("generalized-alpha", "hht")),
)
#: The tolerances of the one-step methods' error-controlled rows when none are given (work against precision;
#: atol = rtol / 100): looser than IDAS's, as those methods are second order.
CONTROLLED_RTOLS = (1e-3, 1e-4, 1e-5, 1e-6)
#: Method families a user may pick with ``--methods``.
FAMILIES = tuple(dict.fromkeys(v.method for v in DEFAULT_VARIANTS))


@dataclass
class Comparison:
    """Rows of ``compare.csv`` and what was learnt from them.

    Attributes
    ----------
    rows : list of dict
        One per variant and setting, the columns of :data:`COLUMNS` (and of :data:`PATELLA_COLUMNS` for a set
        with a patella; ``failure`` when it stopped).
    reference : str
        How the reference was made.
    reference_check : dict
        Its gap to Richardson-extrapolated Newmark.
    orders : dict
        Per variant label: observed order in h (or the slope against rtol for IDAS) of the flexion,
        contact-force and ligament-force errors (and, with a patella, of its patellofemoral and tendon forces').
    patella : bool
        Whether the set has a patella (the rows have :data:`PATELLA_COLUMNS`).
    """

    rows: list[dict]
    reference: str
    reference_check: dict
    orders: dict[str, dict[str, float | None]] = field(default_factory=dict)
    patella: bool = False

    @property
    def columns(self) -> tuple[str, ...]:
        """The columns of ``compare.csv``: :data:`COLUMNS`, then :data:`PATELLA_COLUMNS` with a patella."""
        return COLUMNS + (PATELLA_COLUMNS if self.patella else ())

    def table(self) -> str:
        """The rows as a fixed-width text table."""
        width = max(len("method"), *(len(r["label"]) for r in self.rows)) + 2
        head = (f"{'method':<{width}}{'setting':<13}{'wall_s':>8}{'steps':>7}{'flex deg':>10}{'N N':>10}"
                f"{'lig N':>10}{'2h-mode N':>11}{'constr':>9}{'vel drift':>10}{'energy J':>10}")
        head += f"{'PF N':>10}{'tendon N':>10}" if self.patella else ""
        lines = [head]
        for r in self.rows:
            line = (f"{r['label']:<{width}}{r['setting']:<13}{r['wall_s']:>8.4f}{r['steps']:>7d}"
                    f"{r['max_flexion_error_deg']:>10.2e}{r['max_contact_force_error_N']:>10.2e}"
                    f"{r['max_ligament_force_error_N']:>10.2e}{_or_dash(r['period_2h_amplitude_N']):>11}"
                    f"{r['max_constraint_residual']:>9.1e}{r['max_velocity_drift']:>10.1e}"
                    f"{r['energy_drift_J']:>10.2e}")
            if self.patella:
                line += "".join(f"{r[c]:>10.2e}" for c in PATELLA_COLUMNS)
            lines.append(line)
        return "\n".join(lines)


def _or_dash(value: float) -> str:
    """A number as the table prints it; "-" for one that does not apply (NaN)."""
    return "-" if np.isnan(value) else f"{value:.2e}"


def _on_grid(sol: Solution, ref: Solution) -> np.ndarray:
    """Indices of ``sol``'s times in ``ref`` (the reference grid contains every compared grid)."""
    idx = np.searchsorted(ref.t, sol.t - SAME_TIME)
    idx = np.clip(idx, 0, len(ref.t) - 1)
    if np.max(np.abs(ref.t[idx] - sol.t)) > SAME_TIME:
        raise ValueError("the reference grid does not contain the compared grid")
    return idx


def _max_gap(sol: Solution, ref: Solution, columns: Sequence[str]) -> float:
    idx = _on_grid(sol, ref)
    return max(float(np.max(np.abs(sol[c] - ref[c][idx]))) for c in columns)


def velocity_drift(model: KneeModel, sol: Solution) -> float:
    """The largest velocity-level constraint residual: the part of C_q v that no contact sliding w explains,
    ``min_w |C_q v + C_s w|`` (m/s, rad/s), over the output times."""
    drift = model.artifact("velocity-drift", lambda: _velocity_drift_function(model))
    p = model.parameter_vector(sol.params)
    return float(np.max(np.array(codegen.by_columns(drift, len(sol.t), sol.q.T, sol.s.T, sol.v.T, p))))


def _velocity_drift_function(model: KneeModel) -> ca.Function:
    sizes = model.sizes
    q, s, v = ca.SX.sym("q", sizes.q), ca.SX.sym("s", sizes.s), ca.SX.sym("v", sizes.q)
    p = ca.SX.sym("p", len(model.parameter_keys))
    w = model.contact_rates(q, s, v, p)  # the sliding that best satisfies the velocity constraints
    C_dot, _ = model.constraint_rates(q, s, v, w, ca.SX.zeros(sizes.q), ca.SX.zeros(sizes.s), p)
    return ca.Function("velocity_drift", [q, s, v, p], [ca.norm_inf(C_dot)])


def _timed(model: KneeModel, params: Parameters, method: str, options: dict) -> tuple[Solution, float]:
    solver = make_solver(method, **options)
    solver.solve(model, params, t_end=min(params["simulation.t_end"], 2 * options.get("dt", 1e-4)),
                 on_failure="return")  # warm: builds and loads the solver's Functions
    start = time.perf_counter()
    sol = solver.solve(model, params, on_failure="return")
    return sol, time.perf_counter() - start


def _row(model: KneeModel, params: Parameters, frictionless: Parameters, ref: Solution, method: str,
         options: dict) -> dict:
    """One setting's row; a setting that stops short is a result (its failure), not the end of the table."""
    sol, wall = _timed(model, params, method, options)
    energy = make_solver(method, **options).solve(model, frictionless, on_failure="return")
    # A suspect run reached its end: its errors are what this table is for (the 2h-mode column shows why).
    failure = next((x.termination for x in (sol, energy) if x.termination and x.status is not Status.SUSPECT), None)
    patella = PATELLA_COLUMNS if params.has_patella else ()
    if failure is not None:
        return {**dict.fromkeys(COLUMNS[2:] + patella, float("nan")), "steps": 0, "failure": failure.message}
    ligaments = [f"force_{m}" for m in sol.ligaments]
    contact, lig = _max_gap(sol, ref, ["contact_force"]), _max_gap(sol, ref, ligaments)
    others = {column: _max_gap(sol, ref, [force]) for column, force in zip(patella, PATELLA_FORCES)}
    return {"wall_s": wall, "steps": int(sol.steps), "max_flexion_error_deg": _max_gap(sol, ref, ["flexion_deg"]),
            "max_force_error_N": max(contact, lig, *others.values()),
            "max_constraint_residual": float(np.max(sol.constraint_residual)),
            "energy_drift_J": float(np.max(np.abs(energy.energy_balance()))), "max_contact_force_error_N": contact,
            "max_ligament_force_error_N": lig,
            "period_2h_amplitude_N": float("nan") if "rtol" in options else period_2h_error(model, sol, ref),
            "max_velocity_drift": velocity_drift(model, sol), **others}


def period_2h_error(model: KneeModel, sol: Solution, ref: Solution) -> float:
    """The largest amplitude of the period-2h oscillation in a fixed-step run's contact force: the part of its
    error against the reference ``ref`` that alternates in sign every step (:func:`period_2h_amplitude` of
    N - N_ref on the run's rows, which are its steps; no window spans the end of the pulse).

    Read on the error, not on N itself: the exact N has fast features of its own, which a 32-step window does
    not average out. On the default case the friction force reverses at t = 0.0249 s within about two steps
    of 1e-4 s, and N follows it: the exact N (IDAS at rtol 1e-10) reads 8.3e-4 N on the 1e-4 s grid, and read
    on N, IDAS gives 8.26e-4 N at every rtol from 1e-6 to 1e-10. The error of a method without the mode is
    smooth and reads far less (generalized-alpha at h = 1e-4 s: 3.8e-5 N against 7.9e-4 N on its N).
    """
    idx = _on_grid(sol, ref)
    breaks = load_breaks(sol.t, [d.time for d in model.discontinuities(sol.params, float(sol.t[-1]) + 1.0)])
    return period_2h_amplitude(contact_force(sol.N) - contact_force(ref.N)[idx], breaks=breaks)


def order(settings: Sequence[float], errors: Sequence[float]) -> float | None:
    """Least-squares slope of log(error) against log(setting): the observed order in h, or the
    tolerance proportionality of an adaptive solver in rtol."""
    x, e = np.log(np.array(settings)), np.array(errors)
    if len(e) < 2 or np.any(~np.isfinite(e)) or np.any(e <= 0) or np.ptp(x) == 0:
        return None
    return float(np.polyfit(x, np.log(e), 1)[0])


def check_settings(steps: Sequence[float], rtols: Sequence[float]) -> None:
    """Raise OptionError unless every step is a whole multiple of the finest and the tolerances differ."""
    finest = min(steps)
    for h in steps:
        if abs(h / finest - round(h / finest)) > 1e-9:
            raise OptionError(f"{option('steps')}: {h:g} is not a multiple of the finest step {finest:g}")
    if len(set(steps)) != len(steps) or len(set(rtols)) != len(rtols):
        raise OptionError(f"{option('steps')} and {option('rtols')} must not repeat a value")
    low, high = TOLERANCE_RANGE
    for r in rtols:
        if not low <= r < high:  # every solver's own rule, checked before any run
            raise OptionError(f"{option('rtols', f'{r:g}')}: a tolerance must lie in [{low:g}, {high:g})")


def _reference_check(model: KneeModel, params: Parameters, steps: Sequence[float], ref: Solution) -> dict:
    """Richardson-extrapolated converged Newmark at the two finest steps, against the reference."""
    if len(steps) < 2:
        return {}
    coarse, finer = (make_solver("newmark", dt=h).solve(model, params, on_failure="return") for h in steps[-2:])
    if any(x.t[-1] < ref.t[-1] for x in (coarse, finer)):  # stopped short (suspect runs reach the end)
        return {}
    idx = _on_grid(coarse, finer)
    gain = (steps[-2] / steps[-1]) ** 2  # second order
    forces = ["contact_force"] + [f"force_{m}" for m in ref.ligaments] + (list(PATELLA_FORCES) if
                                                                           params.has_patella else [])
    richardson = {c: (gain * finer[c][idx] - coarse[c]) / (gain - 1) for c in ["flexion_deg"] + forces}
    ridx = _on_grid(coarse, ref)
    return {"richardson_steps": list(steps[-2:]),
            "max_flexion_gap_deg": float(np.max(np.abs(richardson["flexion_deg"] - ref["flexion_deg"][ridx]))),
            "max_force_gap_N": max(float(np.max(np.abs(richardson[c] - ref[c][ridx]))) for c in forces)}


def _plan(variants: Sequence[Variant], steps: Sequence[float], rtols: Sequence[float] | None, idas_dt: float):
    for variant in variants:
        if variant.controlled:  # output on simulation.dt's grid, which the reference's contains
            for r in CONTROLLED_RTOLS if rtols is None else rtols:
                yield variant, f"rtol={r:g}", r, {**dict(variant.options), "rtol": r, "atol": r * 1e-2}
        elif variant.adaptive:
            for r in DEFAULT_RTOLS if rtols is None else rtols:
                yield variant, f"rtol={r:g}", r, {**dict(variant.options), "rtol": r, "atol": r * 1e-2, "dt": idas_dt}
        else:
            for h in steps:
                yield variant, f"h={h:g}", h, {**dict(variant.options), "dt": h}


def compare(params: Parameters, steps: Sequence[float] = DEFAULT_STEPS, rtols: Sequence[float] | None = None,
            variants: Sequence[Variant] = DEFAULT_VARIANTS) -> Comparison:
    """Run every variant at every setting on ``params`` and measure it against the reference.

    Parameters
    ----------
    params : Parameters
        The case (its ``simulation.t_end``; ``simulation.dt`` is the IDAS output grid).
    steps : sequence of float, default (4e-4, 2e-4, 1e-4, 5e-5)
        Step sizes of the one-step methods, each a whole multiple of the finest (the reference's grid).
    rtols : sequence of float, optional
        Relative tolerances of every error-controlled row, IDAS's and the one-step methods' alike (atol =
        rtol / 100). Default: (1e-4, 1e-6, 1e-8, 1e-10) for IDAS, :data:`CONTROLLED_RTOLS` (1e-3 to 1e-6)
        for the one-step methods.
    variants : sequence of Variant, default :data:`DEFAULT_VARIANTS`

    Returns
    -------
    Comparison

    Raises
    ------
    OptionError
        Steps that are not whole multiples of the finest, repeated settings, tolerances outside [1e-14, 1)
        (:data:`~kneedae.schema.TOLERANCE_RANGE`), a step the run cannot take, tolerances for methods that take none,
        or a finest step that makes more than :data:`~kneedae.schema.MAX_STEPS` steps.
    """
    require_parameters(params)
    if isinstance(steps, (str, bytes)) or (rtols is not None and isinstance(rtols, (str, bytes))):
        raise OptionError(f"steps = {steps!r}, rtols = {rtols!r}: expected sequences of numbers")
    steps = tuple(sorted(steps, reverse=True))
    rtols = None if rtols is None else tuple(sorted(rtols, reverse=True))
    check_settings(steps, DEFAULT_RTOLS if rtols is None else rtols)
    problem = steps_problem(params["simulation.t_end"], steps[-1], len(params.ligament_names))
    if problem is not None:
        raise OptionError(f"the finest step {steps[-1]:g} s: {problem}")
    for h in steps:  # each step's own rule, named as the option gives it
        wrong = step_problem(h, params["simulation.t_end"], params["load.duration"], len(params.ligament_names))
        if wrong is not None:
            raise OptionError(f"{option('steps', f'{h:g}')}: {wrong[1]}")
    if rtols is not None and not any(v.controlled or v.adaptive for v in variants):
        listed = ", ".join(f"{r:g}" for r in rtols)
        given = option("rtols", f"[{listed}]", flag_value=listed.replace(", ", ","))
        raise OptionError(f"{given}: no method of {option('variants', flag='--methods')} takes a tolerance "
                          "(idas does, and generalized-alpha and hht under error control)")
    model = get_model(params)
    frictionless = params.updated({"friction.mu": 0.0})
    fine = steps[-1]
    try:
        ref = make_solver("idas", rtol=REFERENCE_RTOL, atol=REFERENCE_RTOL * 1e-2, dt=fine).solve(model, params)
    except SimulationError as err:  # said as the reference's, not as one of the rows'
        raise SimulationError(err.time, err.cause, err.value, f"the reference run (idas at rtol {REFERENCE_RTOL:g}), "
                              f"which every row is measured against: {err.detail}", err.solution) from None
    dt = params["simulation.dt"]
    idas_dt = dt if abs(dt / fine - round(dt / fine)) < 1e-9 else fine  # IDAS output on the reference grid
    rows: list[dict] = []
    on_grid = params if idas_dt == dt else params.updated({"simulation.dt": idas_dt})  # output on the reference's
    for variant, setting, value, options in _plan(variants, steps, rtols, idas_dt):
        case, still = (on_grid, on_grid.updated({"friction.mu": 0.0})) if variant.controlled else (params, frictionless)
        row = _row(model, case, still, ref, variant.method, options)
        rows.append({"method": variant.method, "label": variant.label, "setting": setting, "value": value, **row})
    name = f"idas rtol={REFERENCE_RTOL:g} atol={REFERENCE_RTOL * 1e-2:g} on the h={fine:g} grid"
    return Comparison(rows, name, _reference_check(model, params, steps, ref), _orders(rows, params.has_patella),
                      params.has_patella)


def _orders(rows: list[dict], patella: bool = False) -> dict[str, dict[str, float | None]]:
    measured = [("flexion", "max_flexion_error_deg"), ("contact force", "max_contact_force_error_N"),
                ("ligament forces", "max_ligament_force_error_N")]
    if patella:
        measured += [("patellofemoral force", PATELLA_COLUMNS[0]), ("tendon force", PATELLA_COLUMNS[1])]
    out: dict[str, dict[str, float | None]] = {}
    for label in dict.fromkeys(r["label"] for r in rows):
        mine = [r for r in rows if r["label"] == label]
        settings = [r["value"] for r in mine]
        out[label] = {name: order(settings, [r[column] for r in mine]) for name, column in measured}
    return out


def variants_of(families: Sequence[str]) -> tuple[Variant, ...]:
    """The default variants of the named method families (``newmark``, ``generalized-alpha``, ...)."""
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise OptionError(f"{option('methods')}: unknown method {unknown[0]!r}; choose from {', '.join(FAMILIES)}")
    return tuple(v for v in DEFAULT_VARIANTS if v.method in families)


def write_csv(result: Comparison, path: str | Path) -> Path:
    """``compare.csv``: one row per variant and setting, the columns of :attr:`Comparison.columns` (:data:`COLUMNS`,
    then with a patella :data:`PATELLA_COLUMNS`).

    ``setting`` names the variant's fixed options and its step (``rho_inf=0.6 h=0.0001``).
    """
    columns = result.columns
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in result.rows:
            options = row["label"][len(row["method"]):].strip()
            out = {**row, "setting": f"{options} {row['setting']}".strip()}
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in out.items() if k in columns})
    return Path(path)
