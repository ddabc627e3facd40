"""Variance-based global sensitivity of a sweep: Sobol first- and total-order indices through SALib.

A spec with ``[sample] design = "sobol"`` draws Saltelli's design instead of independent draws: SALib's
scrambled Sobol' sequence of ``n`` base points in the unit cube of the ``d`` sampled keys, without the
second-order block, so ``n (d + 2)`` cases, in groups of ``d + 2`` per base point (the rows A, AB_1 ...
AB_d, B of Saltelli 2010). Each column goes through its key's (truncated) inverse distribution function,
as the Monte Carlo draws do. The indices of each metric of ``cases.csv`` come from SALib's
``sobol.analyze`` (Saltelli 2010's estimator of the first-order index, Jansen's of the total one) with
its bootstrap (``num_resamples`` resamples of the base points, seeded by the spec's seed) for the 95 %
intervals, ``S +/- z_0.975 sd_bootstrap``. A base point any of whose cases did not complete is left out
whole (the estimators need every row of a group), and the number used is reported.

With ``[sobol] outputs = [...]`` (trajectory columns, e.g. ``contact_force``, ``force_AC``) every case's
trajectory is kept and the indices are computed along the motion: at :data:`TIME_POINTS` times evenly
spread over ``[0, simulation.t_end]`` (each case's output linearly interpolated there), a time where the
output does not vary over the cases has no indices (empty cells).

The estimators run on any model outputs: :func:`sobol_design` and :func:`sobol_indices` are the same
functions the sweep uses, so a test function (Ishigami's) checks this path against analytic values.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..parameters import Parameters
from ..style import FORMATS, figure_path
from .sampling import salib
from .store import format_rows, trajectory_path, write_atomic

if TYPE_CHECKING:
    from .spec import SweepSpec

#: The columns of ``sobol.csv`` (and, after ``output`` and ``t``, of ``sobol_time.csv``).
COLUMNS = ["metric", "key", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"]
#: Times along the trajectory at which the time-resolved indices are computed.
TIME_POINTS = 51
#: Bootstrap resamples of the intervals (SALib's default).
RESAMPLES = 100
#: The intervals' confidence level.
CONFIDENCE = 0.95
def group_size(n_keys: int) -> int:
    """Cases per base point of a Saltelli design without second-order indices: ``d + 2``.

    Parameters
    ----------
    n_keys : int
        Sampled keys ``d``.

    Returns
    -------
    int
    """
    return n_keys + 2


@dataclass
class Indices:
    """First- and total-order indices of one output with their 95 % intervals, one entry per key.

    Attributes
    ----------
    S1, S1_conf, ST, ST_conf : (d,) arrays
        Indices and the half-widths of their intervals (NaN where the output does not vary).
    n : int
        Base points used (those whose cases all completed).
    """

    S1: np.ndarray
    S1_conf: np.ndarray
    ST: np.ndarray
    ST_conf: np.ndarray
    n: int

    def rows(self, keys: Sequence[str], **lead: Any) -> list[dict[str, Any]]:
        """One row per key, the columns of :data:`COLUMNS` after ``lead`` (e.g. ``metric``)."""
        out = []
        for j, key in enumerate(keys):
            s1, c1, st, ct = (float(a[j]) for a in (self.S1, self.S1_conf, self.ST, self.ST_conf))
            out.append({**lead, "key": key, "S1": s1, "S1_low": s1 - c1, "S1_high": s1 + c1,
                        "ST": st, "ST_low": st - ct, "ST_high": st + ct})
        return out


def sobol_indices(y: np.ndarray, keys: Sequence[str], seed: int = 0) -> Indices:
    """The Sobol indices of one output over a Saltelli design (:func:`sobol_design`), through SALib.

    Parameters
    ----------
    y : (n (d + 2),) array
        The output at the design's rows, in order; NaN where a case did not complete (its base point is
        then left out).
    keys : sequence of str
        The ``d`` sampled keys.
    seed : int, default 0
        Seed of the bootstrap.

    Returns
    -------
    Indices
        NaN throughout when fewer than 2 base points are complete or the output does not vary.
    """
    _, analyze = salib()
    d = len(keys)
    groups = np.asarray(y, dtype=float).reshape(-1, group_size(d))
    groups = groups[np.all(np.isfinite(groups), axis=1)]
    nan = np.full(d, np.nan)
    values = groups.ravel()
    if len(groups) < 2 or not values.std() > 1e-12 * max(float(np.abs(values).max(initial=0.0)), 1e-300):
        return Indices(nan, nan.copy(), nan.copy(), nan.copy(), len(groups))
    problem = {"num_vars": d, "names": list(keys), "bounds": [[0.0, 1.0]] * d}
    with np.errstate(all="ignore"), warnings.catch_warnings():  # constant subsets (a peak time): NaN, not noise
        warnings.simplefilter("ignore")
        found = analyze.analyze(problem, values, calc_second_order=False, num_resamples=RESAMPLES,
                                conf_level=CONFIDENCE, seed=seed)
    s1, c1, st, ct = (np.asarray(found[k], dtype=float) for k in ("S1", "S1_conf", "ST", "ST_conf"))
    return Indices(s1, c1, st, ct, len(groups))


@dataclass
class SobolResult:
    """The indices of a Sobol sweep: per metric, and along the trajectory for the chosen outputs.

    Attributes
    ----------
    keys : list of str
        The sampled keys.
    metrics : dict of str to Indices
        Per metric column of ``cases.csv``.
    times : (TIME_POINTS,) array
        The times of the time-resolved indices (empty without ``[sobol] outputs``).
    along : dict of str to list of Indices
        Per chosen output, one :class:`Indices` per time.
    """

    keys: list[str]
    metrics: dict[str, Indices]
    times: np.ndarray
    along: dict[str, list[Indices]]

    @property
    def n(self) -> int:
        """Base points used (the least over the metrics)."""
        return min((i.n for i in self.metrics.values()), default=0)

    def rows(self) -> list[dict[str, Any]]:
        """The rows of ``sobol.csv``."""
        return [row for metric, ind in self.metrics.items() for row in ind.rows(self.keys, metric=metric)]

    def time_rows(self) -> list[dict[str, Any]]:
        """The rows of ``sobol_time.csv``: ``output``, ``t``, then the columns of ``sobol.csv`` but ``metric``."""
        return [row for output, series in self.along.items() for t, ind in zip(self.times, series)
                for row in ind.rows(self.keys, output=output, t=float(t))]

    def table(self) -> str:
        """The printed summary: S1 and ST of the peak values per key."""
        width = max(len(k) for k in self.keys)
        lines = [f"sobol: first-order (S1) and total (ST) indices over {self.n} base points, 95 % intervals in "
                 "sobol.csv"]
        shown = [m for m in self.metrics if not m.startswith("t_")]
        lines.append(f"{'metric':<22} {'key':<{width}} {'S1':>7} {'ST':>7}")
        for m in shown:
            ind = self.metrics[m]
            for j, k in enumerate(self.keys):
                lines.append(f"{m:<22} {k:<{width}} {ind.S1[j]:7.3f} {ind.ST[j]:7.3f}")
        return "\n".join(lines)

    def save(self, out: Path, fmt: str = "png", base: Parameters | None = None, plot: bool = True) -> list[Path]:
        """Write ``sobol.csv`` (and ``sobol_time.csv`` with outputs) and their figures ``sobol.png``,
        ``sobol_time.png`` (format ``fmt``); without ``plot`` an earlier run's figures are removed.

        Returns
        -------
        list of Path
            The files written.
        """
        files = [out / "sobol.csv"]
        write_atomic(files[0], format_rows(COLUMNS, self.rows()))
        if self.along:
            files.append(out / "sobol_time.csv")
            write_atomic(files[-1], format_rows(["output", "t", *COLUMNS[1:]], self.time_rows()))
        if not plot:
            for name in ("sobol", "sobol_time"):
                for suffix in FORMATS:
                    (out / f"{name}.{suffix}").unlink(missing_ok=True)
            return files
        from .sobol_figures import plot_sobol, plot_sobol_time  # a sweep without figures needs no matplotlib

        files.append(figure_path(out / "sobol.png", fmt))
        plot_sobol(self, files[-1], None, base)
        if self.along:
            files.append(figure_path(out / "sobol_time.png", fmt))
            plot_sobol_time(self, files[-1], None, base)
        return files


def sobol_outputs_of(spec: SweepSpec) -> list[str]:
    """The metrics whose indices a Sobol sweep gives: every metric column of ``cases.csv`` but ``t_end``."""
    from .regression import sensitivity_outputs

    return sensitivity_outputs(spec)


def analyse(spec: SweepSpec, out: Path, y: np.ndarray, metrics: Sequence[str]) -> SobolResult:
    """The :class:`SobolResult` of a finished Sobol sweep.

    Parameters
    ----------
    spec : SweepSpec
        With ``design = "sobol"``.
    out : Path
        Its output folder (the trajectories, for ``[sobol] outputs``).
    y : (cases, metrics) array
        The metrics of every case in case order, NaN where a case did not complete.
    metrics : sequence of str
        Their names.

    Returns
    -------
    SobolResult
    """
    keys = [d.key for d in spec.samples]
    found = {m: sobol_indices(y[:, i], keys, spec.seed) for i, m in enumerate(metrics)}
    times = np.empty(0)
    along: dict[str, list[Indices]] = {}
    if spec.sobol_outputs:
        times = np.linspace(0.0, float(spec.base["simulation.t_end"]), TIME_POINTS)
        curves = _trajectories(spec, out, times, np.all(np.isfinite(y), axis=1))
        along = {o: [sobol_indices(curves[o][:, k], keys, spec.seed) for k in range(len(times))]
                 for o in spec.sobol_outputs}
    return SobolResult(keys, found, times, along)


def _trajectories(spec: SweepSpec, out: Path, times: np.ndarray, complete: np.ndarray) -> dict[str, np.ndarray]:
    """Each chosen output of every ``complete`` case at ``times``, (cases, times) arrays (NaN rows for the
    others, whose base points are then left out as for the metrics)."""
    curves = {o: np.full((spec.n_cases, len(times)), np.nan) for o in spec.sobol_outputs}
    for index in range(spec.n_chunks):
        with np.load(trajectory_path(out, index)) as data:
            names = [str(c) for c in data["columns"]] if "columns" in data else []
            for case in spec.chunk_range(index):
                name = f"case_{case:08d}"
                if not complete[case] or name not in data:
                    continue
                traj = data[name]
                t = traj[:, names.index("t")]
                for o in spec.sobol_outputs:
                    curves[o][case] = np.interp(times, t, traj[:, names.index(o)])
    return curves
