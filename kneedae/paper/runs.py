"""The paper's three studies, each running the model and writing its CSV numbers and PNG figures:

- :func:`friction_study`: mu = 0.008 against 0.02 (Figs. 3-5), ``friction_traces.csv``;
- :func:`body_weight_study`: body mass 50-100 kg (Figs. 6-10), ``body_weight.csv`` and ``body_weight_traces.csv``;
- :func:`sensitivity_study`: one factor at a time over the decisions taken where the paper is silent
  (docs/model.md#decisions), plus the paper's one-linearisation-per-step solver, ``sensitivity.csv`` (the features
  of every setting);

and :func:`run_study` / :func:`run_all` to run them (and the report) by name. The runs' ligaments are the
parameter set's, whatever they are.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..api import simulate
from ..parameters import Parameters, preset
from ..progress import Progress
from ..solution import Solution
from ..solvers.grid import SAME_TIME
from ..style import figure_path
from .design import (
    BODY_TABLE,
    BODY_TRACES,
    BODY_VS_FLEXION,
    FIG3,
    FIG4_5,
    FIG_DIR,
    FRICTION_TRACES,
    MASSES,
    METHOD_FACTOR,
    MUS,
    SENSITIVITY,
    SENSITIVITY_CSV,
    SENSITIVITY_PNG,
    STUDIES,
    TIMES,
    body_figure,
    forces,
    trace_columns,
)
from .features import body_features, friction_features
from .figures import (
    plot_body_figures,
    plot_friction_contact,
    plot_friction_ligaments,
    plot_sensitivity,
    plot_vs_flexion,
)
from .report import write_report
from .tables import (
    BodyTable,
    Traces,
    read_sensitivity,
    trace_of,
    write_body_table,
    write_sensitivity,
    write_traces,
)


def _run(params: Parameters, overrides: Mapping[str, Any], method: str = "newmark") -> tuple[Solution, str]:
    """One simulation and its termination message ("" if it reached its end); a short run is kept, not raised. On
    the set's own step (``refine=False``): every study's run on the paper's grid, a suspect one reported as such."""
    sol = simulate(params, overrides=dict(overrides), method=method, on_failure="return", refine=False)
    return sol, "" if sol.termination is None else sol.termination.message


def _sweep(params: Parameters, key: str, values: Sequence[float], method: str, extra: Mapping[str, Any],
           progress: Progress) -> tuple[Traces, dict[float, str]]:
    """A run per value of ``key`` (on top of ``extra``): the traces and the termination messages by value."""
    columns = trace_columns(params.ligament_names)
    traces: Traces = {}
    errors: dict[float, str] = {}
    for value in values:
        sol, err = _run(params, {**extra, key: value}, method)
        traces[float(value)], errors[float(value)] = trace_of(sol, columns), err
        progress.advance()
    return traces, errors


def _body_table(traces: Traces, times: Sequence[float], columns: Sequence[str]) -> BodyTable:
    """``columns`` of each run at each of ``times``; nan where the run ended before that time."""
    table: BodyTable = {}
    for m, tr in traces.items():
        for t in times:
            ok = len(tr["t"]) and tr["t"][-1] >= t - SAME_TIME
            table[(m, float(t))] = {c: float(np.interp(t, tr["t"], tr[c])) if ok else float("nan") for c in columns}
    return table


def _out(out_dir: str | Path) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _every_ms(traces: Traces) -> int:
    """The sample step that thins the traces to about 1 ms (the body-weight traces' CSV resolution)."""
    first = next(iter(traces.values()), None)
    if first is None or len(first["t"]) < 2:
        return 1
    return max(1, round(1e-3 / float(np.median(np.diff(first["t"])))))


def friction_study(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
                   mus: Sequence[float] = MUS, method: str = "newmark", fmt: str = "png") -> list[Path]:
    """mu = 0.008 against 0.02 (Figs. 3-5).

    Parameters
    ----------
    params : Parameters, optional
        Default the paper preset; any ligaments.
    out_dir : str or Path, default ``studies/figures``
    mus : sequence of float
        The friction coefficients.
    method : str, default "newmark"
    fmt : {"png", "svg", "pdf"}, default "png"
        The figures' format (their names stay, the suffix changes).

    Returns
    -------
    list of Path
        ``friction_traces.csv`` (every output step of each run), ``friction_fig3_contact_vs_flexion.png``,
        ``friction_fig4_5_ligaments.png``.
    """
    params = params or preset()
    out = _out(out_dir)
    with Progress(len(mus), "friction   ") as progress:
        traces, errors = _sweep(params, "friction.mu", mus, method, {}, progress)
    write_traces(out / FRICTION_TRACES, "mu", traces, errors, params.ligament_names)
    plot_friction_contact(traces, out / FIG3, params, fmt)
    plot_friction_ligaments(traces, errors, params.ligament_names, out / FIG4_5, params, fmt)
    return [out / FRICTION_TRACES, figure_path(out / FIG3, fmt), figure_path(out / FIG4_5, fmt)]


def body_weight_study(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
                      masses: Sequence[float] = MASSES, times: Sequence[float] = TIMES,
                      method: str = "newmark", fmt: str = "png") -> list[Path]:
    """Body mass ``masses`` (kg) at ``times`` (s) (Figs. 6-10).

    Parameters
    ----------
    params : Parameters, optional
        Default the paper preset; any ligaments.
    out_dir : str or Path, default ``studies/figures``
    masses, times : sequences of float
    method : str, default "newmark"
    fmt : {"png", "svg", "pdf"}, default "png"

    Returns
    -------
    list of Path
        ``body_weight.csv`` (each force at each mass and time), ``body_weight_traces.csv`` (each run on a 1 ms
        grid), one figure per force against mass (one curve per time) and ``body_weight_vs_flexion.png``
        (the forces against flexion, one curve per mass).
    """
    params = params or preset()
    out = _out(out_dir)
    names = forces(params.ligament_names)
    with Progress(len(masses), "body weight") as progress:
        traces, errors = _sweep(params, "body.mass", masses, method, {}, progress)
    table = _body_table(traces, times, ("flexion_deg",) + names)
    write_body_table(out / BODY_TABLE, table, errors, ("flexion_deg",) + names)
    write_traces(out / BODY_TRACES, "mass", traces, errors, params.ligament_names, step=_every_ms(traces))
    plot_body_figures(table, names, out, params, fmt)
    plot_vs_flexion(traces, names, out / BODY_VS_FLEXION, params, fmt)
    return ([out / BODY_TABLE, out / BODY_TRACES] + [figure_path(out / body_figure(n), fmt) for n in names]
            + [figure_path(out / BODY_VS_FLEXION, fmt)])


def _settings(factors: Mapping[str, Sequence[Any]], methods: Sequence[str]) -> list[tuple[str, Any, dict, str]]:
    """(factor, value, overrides, method) of each setting: the baseline, each factor's values, each solver."""
    rows: list[tuple[str, Any, dict, str]] = [("baseline", "", {}, "newmark")]
    for key, values in factors.items():
        rows += [(key, v, {key: v}, "newmark") for v in values]
    rows += [("method", m, {}, m) for m in methods]
    return rows


def _setting_row(params: Parameters, setting: tuple[str, Any, dict, str], masses: Sequence[float],
                 times: Sequence[float], progress: Progress) -> dict[str, Any]:
    """The friction pair and the body-mass sweep at one setting: its features and its runs' messages."""
    factor, value, extra, method = setting
    ft, fe = _sweep(params, "friction.mu", MUS, method, extra, progress)
    bt, be = _sweep(params, "body.mass", masses, method, extra, progress)
    table = _body_table(bt, times, ("flexion_deg",) + forces(params.ligament_names))
    feats = {**friction_features(ft, fe), **body_features(table, bt, be)}
    errs = "; ".join(sorted({e for e in list(fe.values()) + list(be.values()) if e}))
    return {"factor": factor, "value": value, "errors": errs, **feats}


def sensitivity_study(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
                      factors: Mapping[str, Sequence[Any]] | None = None,
                      methods: Sequence[str] = METHOD_FACTOR[1],
                      masses: Sequence[float] = MASSES, times: Sequence[float] = TIMES,
                      fmt: str = "png") -> list[Path]:
    """Every claim's features, one factor at a time; each setting runs the friction pair and the body-mass sweep.

    Parameters
    ----------
    params : Parameters, optional
        Default the paper preset; any ligaments.
    out_dir : str or Path, default ``studies/figures``
    factors : mapping of str to sequence, optional
        Parameter key -> values; default :data:`~kneedae.paper.design.SENSITIVITY`.
    methods : sequence of str, default ``("newmark-linearised",)``
        Further solvers, each run on ``params`` unchanged.
    masses, times : sequences of float
        The body-mass sweep of every setting.
    fmt : {"png", "svg", "pdf"}, default "png"

    Returns
    -------
    list of Path
        ``sensitivity.csv`` (one row per setting: factor, value, the runs' errors, the features) and
        ``sensitivity.png`` (the verdict of each claim at each setting).
    """
    params = params or preset()
    factors = SENSITIVITY if factors is None else factors
    out = _out(out_dir)
    settings = _settings(factors, methods)
    with Progress(len(settings) * (len(MUS) + len(masses)), "sensitivity") as progress:
        rows = [_setting_row(params, s, masses, times, progress) for s in settings]
    write_sensitivity(out / SENSITIVITY_CSV, rows)
    plot_sensitivity(read_sensitivity(out / SENSITIVITY_CSV), params.ligament_names, out / SENSITIVITY_PNG, fmt, params)
    return [out / SENSITIVITY_CSV, figure_path(out / SENSITIVITY_PNG, fmt)]


def run_study(name: str, params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
              report: str | Path | None = None, command: str | None = None, fmt: str = "png") -> list[Path]:
    """Run one study by name.

    Parameters
    ----------
    name : {"friction", "body-weight", "sensitivity", "report"}
        ``report`` writes REPORT.md from the CSVs in ``out_dir``.
    params : Parameters, optional
        Default the paper preset.
    out_dir : str or Path, default ``studies/figures``
    report : str or Path, optional
        The report's path; default ``REPORT.md`` in ``out_dir``'s parent.
    command : str, optional
        The command the report says it was generated by.
    fmt : {"png", "svg", "pdf"}, default "png"
        The figures' format.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ValueError
        An unknown study name.
    """
    if name == "friction":
        return friction_study(params, out_dir, fmt=fmt)
    if name == "body-weight":
        return body_weight_study(params, out_dir, fmt=fmt)
    if name == "sensitivity":
        return sensitivity_study(params, out_dir, fmt=fmt)
    if name == "report":
        target = Path(report) if report is not None else Path(out_dir).parent / "REPORT.md"
        return [write_report(out_dir, target, command or f"kneedae study report (figures in {out_dir})")]
    raise ValueError(f"unknown study {name!r}; choose one of {', '.join(STUDIES)}")


def run_all(params: Parameters | None = None, out_dir: str | Path = FIG_DIR,
            names: Iterable[str] = STUDIES, **kwargs: Any) -> list[Path]:
    """Run several studies in order (:func:`run_study`'s keywords pass through).

    Parameters
    ----------
    params : Parameters, optional
    out_dir : str or Path, default ``studies/figures``
    names : iterable of str, default every study
    **kwargs
        ``report``, ``command``, ``fmt``.

    Returns
    -------
    list of Path
        Every file written.
    """
    return [p for n in names for p in run_study(n, params, out_dir, **kwargs)]
