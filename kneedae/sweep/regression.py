"""The sensitivity summary of a Monte Carlo sweep: standardised regression coefficients (SRCs).

Over the complete cases, each output is fitted by least squares as ``y = b0 + sum_j b_j x_j`` on the
varied inputs; ``SRC_j = b_j sd(x_j) / sd(y)`` and the fit's R^2 go to ``sensitivity.csv`` and, as a
heat map, ``sensitivity.png``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..parameters import Parameters
from ..style import FORMATS, describe_differences, figure_axes, figure_path, finish_figure
from .store import format_rows, metric_columns_of, write_atomic

if TYPE_CHECKING:
    from .spec import SweepSpec


def regressors(spec: SweepSpec) -> list[str]:
    """The inputs regressed on: sampled keys, and gridded number keys with more than one value (they
    vary across the cases too).

    Parameters
    ----------
    spec : SweepSpec
        Its grid and its samples.

    Returns
    -------
    list of str
        Grid keys first, in spec order.
    """
    grid = [k for k, v in spec.grid.items() if len(v) > 1 and all(isinstance(x, float) for x in v)]
    return grid + [d.key for d in spec.samples]


def sensitivity_outputs(spec: SweepSpec) -> list[str]:
    """The outputs regressed: every metric column of ``spec``'s base case but ``t_end`` (the time reached,
    the same for every complete case).

    Parameters
    ----------
    spec : SweepSpec
        Its base case's ligaments, muscles and patella name the columns.

    Returns
    -------
    list of str
    """
    return [c for c in metric_columns_of(spec.base) if c != "t_end"]


@dataclass
class Sensitivity:
    """Standardised regression coefficients of each output on the varied inputs, over the complete cases.

    ``src[i, j]`` is the change of output ``i``, in its standard deviations, per standard deviation of input
    ``j``, the other inputs held fixed, from the least-squares fit ``y = b0 + sum_j b_j x_j``:
    ``src = b_j sd(x_j) / sd(y)``. ``r2[i]`` is the fit's coefficient of determination: near 1 the
    linear model explains the output, and sum_j src^2 is about r2 for independent inputs; far below 1 the
    coefficients describe only the linear part.
    """

    outputs: list[str]
    inputs: list[str]
    src: np.ndarray
    r2: np.ndarray
    n: int
    #: Inputs left out because they do not vary over the complete cases.
    dropped: list[str] = field(default_factory=list)

    def rows(self) -> list[dict[str, Any]]:
        """The rows of ``sensitivity.csv``: ``output``, ``n_cases``, ``r2``, one ``src_<input>`` per input.

        Returns
        -------
        list of dict
        """
        return [{"output": o, "n_cases": self.n, "r2": float(self.r2[i]),
                 **{f"src_{k}": float(self.src[i, j]) for j, k in enumerate(self.inputs)}}
                for i, o in enumerate(self.outputs)]

    def table(self, times: bool = False) -> str:
        """A fixed-width text table (the printed summary).

        Parameters
        ----------
        times : bool, default False
            Also the rows of the peaks' times.

        Returns
        -------
        str
        """
        shown = [i for i, o in enumerate(self.outputs) if times or not o.startswith("t_")]
        width = max(len(self.outputs[i]) for i in shown)
        cols = [max(len(k), 7) for k in self.inputs]
        lines = [f"sensitivity: standardised regression coefficients over {self.n} complete cases"
                 + ("" if times else " (their times too in sensitivity.csv)"),
                 f"{'output':<{width}}  {'R2':>5}  " + "  ".join(f"{k:>{w}}" for k, w in zip(self.inputs, cols))]
        for i in shown:
            o = self.outputs[i]
            lines.append(f"{o:<{width}}  {self.r2[i]:5.2f}  "
                         + "  ".join(f"{self.src[i, j]:>{w}.3f}" for j, w in enumerate(cols)))
        if self.dropped:
            lines.append(f"(left out, constant over the complete cases: {', '.join(self.dropped)})")
        return "\n".join(lines)

    def save(self, out: Path, fmt: str = "png", base: Parameters | None = None, plot: bool = True) -> list[Path]:
        """Write ``sensitivity.csv`` and ``sensitivity.png`` (or ``.svg``, ``.pdf``: ``fmt``) in ``out``.

        Parameters
        ----------
        out : Path
        fmt : {"png", "svg", "pdf"}, default "png"
        base : Parameters, optional
            The sweep's base case: what it changes from the preset goes into the figure's title.
        plot : bool, default True
            Draw the figure; without it, a figure of an earlier run in ``out`` (any format) is removed, so
            that none is left that does not come from this table.

        Returns
        -------
        list of Path
            The files written.
        """
        rows = self.rows()
        write_atomic(out / "sensitivity.csv", format_rows(list(rows[0]), rows))
        if not plot:
            for suffix in FORMATS:
                (out / f"sensitivity.{suffix}").unlink(missing_ok=True)
            return [out / "sensitivity.csv"]
        plot_sensitivity(self, out / "sensitivity.png", fmt, base)
        return [out / "sensitivity.csv", figure_path(out / "sensitivity.png", fmt)]


def standardised_regression(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """SRCs of ``y`` on the columns of ``x``, and R^2.

    Parameters
    ----------
    x : (n, k) array
    y : (n,) array

    Returns
    -------
    src : (k,) array
        NaNs where ``y`` does not vary.
    r2 : float
        NaN where ``y`` does not vary.
    """
    sx, sy = x.std(axis=0), y.std()
    if not np.isfinite(sy) or sy <= 1e-12 * abs(y.mean()):  # constant up to round-off (e.g. a peak at t_end)
        return np.full(x.shape[1], np.nan), math.nan
    xs, ys = (x - x.mean(axis=0)) / sx, (y - y.mean()) / sy
    design = np.column_stack([np.ones(len(y)), xs])
    coef, *_ = np.linalg.lstsq(design, ys, rcond=None)
    resid = ys - design @ coef
    return coef[1:], float(1.0 - resid @ resid / (ys @ ys))


def sensitivity(rows: Sequence[Mapping[str, str]], inputs: Sequence[str], outputs: Sequence[str]) -> Sensitivity:
    """The :class:`Sensitivity` of ``outputs`` on ``inputs`` over the complete rows of ``cases.csv``.

    Parameters
    ----------
    rows : sequence of mapping
        As :func:`~kneedae.sweep.read_cases` gives them.
    inputs, outputs : sequence of str
        Column names.

    Returns
    -------
    Sensitivity
        See :func:`sensitivity_of`.
    """
    ok = [r for r in rows if r["status"] == "complete"]
    x = np.array([[float(r[k]) for k in inputs] for r in ok]).reshape(len(ok), len(inputs))
    y = np.array([[float(r[k]) for k in outputs] for r in ok]).reshape(len(ok), len(outputs))
    return sensitivity_of(x, y, inputs, outputs)


def sensitivity_of(x: np.ndarray, y: np.ndarray, inputs: Sequence[str], outputs: Sequence[str]) -> Sensitivity:
    """SRCs of each column of ``y`` on the columns of ``x``.

    Inputs that do not vary are left out (and listed in :attr:`Sensitivity.dropped`).

    Parameters
    ----------
    x : (cases, inputs) array
    y : (cases, outputs) array
    inputs, outputs : sequence of str
        Their names.

    Returns
    -------
    Sensitivity

    Raises
    ------
    ValueError
        No input varies, or fewer cases than the varied inputs + 2.
    """
    n = len(x)
    varied = [j for j in range(len(inputs)) if n > 1 and x[:, j].std() > 0]
    dropped = [k for j, k in enumerate(inputs) if j not in varied]  # e.g. a grid value whose cases all failed
    if not varied:
        raise ValueError(f"no input varies over the {n} complete cases")
    if n < len(varied) + 2:
        raise ValueError(f"{n} complete cases, need at least {len(varied) + 2} for {len(varied)} inputs")
    x = x[:, varied]
    src, r2 = np.empty((len(outputs), len(varied))), np.empty(len(outputs))
    for i in range(len(outputs)):
        src[i], r2[i] = standardised_regression(x, y[:, i])
    return Sensitivity(list(outputs), [inputs[j] for j in varied], src, r2, n, dropped)


def plot_sensitivity(sens: Sensitivity, path: str | Path | None = None, fmt: str | None = None,
                     base: Parameters | None = None, *, ax: Any = None) -> Any:
    """A heat map of the SRCs of the peak forces and the minimum flexion (times are in the CSV only).

    Parameters
    ----------
    sens : Sensitivity
    path : str or Path, optional
        Where to write the figure (atomically, as every figure); default: not written.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix.
    base : Parameters, optional
        The sweep's base case, for the title.
    ax : Axes, optional
        Draw into this instead of a new figure; its figure is returned.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn.
    """
    keep = [i for i, o in enumerate(sens.outputs) if not o.startswith("t_")]
    src = sens.src[keep]
    labels = [f"{sens.outputs[i]}  (R² {sens.r2[i]:.2f})" for i in keep]
    # matplotlib is imported when a figure is drawn (figure_axes): a sweep without one needs none
    fig, ax = figure_axes(ax, (), (max(6.5, 3.2 + 1.6 * len(sens.inputs)), 1.6 + 0.45 * len(keep)))
    image = ax.imshow(src, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    ax.set_xticks(range(len(sens.inputs)), sens.inputs, rotation=20, ha="right")
    ax.set_yticks(range(len(keep)), labels)
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            if np.isfinite(src[i, j]):
                ax.text(j, i, f"{src[i, j]:.2f}", ha="center", va="center",
                        color="white" if abs(src[i, j]) > 0.6 else "black", fontsize=9)
    fig.colorbar(image, ax=ax, label="standardised regression coefficient")
    case = "" if base is None else f"\nbase case: {describe_differences(base)}"
    ax.set_title(f"Sensitivity over {sens.n} complete cases{case}", fontsize=10)
    return finish_figure(fig, path, fmt)
