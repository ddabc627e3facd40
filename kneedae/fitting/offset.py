"""A time offset between a rig's record and the model, fitted with the parameters (docs/fitting.md#a-time-offset).

A rig's clock rarely starts with the model's load: the record's time is the model's plus an unknown offset tau,
``t_record = t_model + tau``. The offset is fitted by its profile likelihood: for a trial tau the record is shifted
onto the model's time and the parameters are fitted (:func:`~kneedae.fitting.fit`); the criterion is -2 log L of
that fit, ``sum_c n_c log(rms_c^2)`` over the target columns when their noise is estimated (each column's level
its residual's RMS), ``sum r^2 / sigma^2`` where every column's noise is given. It is scanned on a grid over the
range, then minimised by SciPy's bounded Brent method about the grid's best point; the 95 % interval is where the
criterion rises by 3.84 (chi-square, one degree of freedom) on either side, each edge by Brent's root finder.

Only the samples whose shifted times lie inside the model's horizon for every offset of the range take part, so
that every trial fits the same samples. The offset applies to the first experiment's targets (a rig's record); the
further experiments keep their times.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import OptionError, option
from .targets import Targets

#: Grid points of the first scan over the range.
GRID = 9
#: The rise of -2 log L that bounds the 95 % profile interval (chi-square with one degree of freedom).
CHI2_95 = 3.841458820694124
#: The offset's resolution (s): Brent's tolerance for the minimum and the interval's edges.
RESOLUTION = 1e-5


@dataclasses.dataclass(frozen=True)
class TimeOffset:
    """The fitted offset (s) of the record's time over the model's, its 95 % profile interval (an edge None where
    the criterion does not rise by 3.84 inside the range), the range searched, the samples that took part and the
    fits the search took."""

    value: float
    interval: tuple[float | None, float | None]
    range: tuple[float, float]
    samples: int
    criterion: str
    evaluations: int

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "ci95": list(self.interval), "range": list(self.range), "samples": self.samples,
                "criterion": self.criterion, "evaluations": self.evaluations}

    def line(self) -> str:
        lo, hi = ("beyond the range" if v is None else f"{1000 * v:.4g}" for v in self.interval)
        return (f"time offset of the record: {1000 * self.value:.4g} ms (95 % profile interval [{lo}, {hi}] ms; "
                f"searched {1000 * self.range[0]:g} to {1000 * self.range[1]:g} ms, {self.samples} target values, "
                f"{self.evaluations} fits)")


def _given(lo: float, hi: float) -> str:
    """The offset's range as a message names it: ``time_offset=(lo, hi)``, ``--time-offset LO,HI``."""
    return option("time_offset", f"({lo:g}, {hi:g})", flag_value=f"{lo:g},{hi:g}")


def check_range(offset: Sequence[float], t_end: float) -> tuple[float, float]:
    """The range ``(lo, hi)`` (s) of the offset, checked: finite, lo < hi, within the horizon."""
    try:
        lo, hi = (float(x) for x in offset)
    except (TypeError, ValueError):
        raise OptionError(f"{option('time_offset', repr(offset))}: must be a range (lo, hi) in seconds") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise OptionError(f"{_given(lo, hi)}: expected finite lo < hi (s)")
    if hi - lo >= t_end:
        raise OptionError(f"{_given(lo, hi)}: wider than the horizon {t_end:g} s, no sample would stay "
                          "inside it at every offset")
    return lo, hi


def windowed(targets: Targets, lo: float, hi: float, t_end: float) -> Targets:
    """The samples whose time minus any offset in ``[lo, hi]`` lies in ``[0, t_end]``."""
    keep = (targets.t - hi >= 0) & (targets.t - lo <= t_end)
    if np.count_nonzero(keep) < 2:
        raise OptionError(f"{_given(lo, hi)}: fewer than 2 samples of {targets.source} lie inside the "
                          f"horizon [0, {t_end:g}] s at every offset of the range")
    weights = None if targets.weights is None else targets.weights[keep]
    return dataclasses.replace(targets, t=targets.t[keep], values=targets.values[keep], std=targets.std[keep],
                               weights=weights)


def shifted(targets: Targets, tau: float) -> Targets:
    """The record on the model's time: every sample time minus ``tau``."""
    return dataclasses.replace(targets, t=targets.t - tau)


def criterion(result: Any) -> tuple[float, str]:
    """-2 log L of a fit (up to a constant): from its residuals' RMS per column when the noise is estimated, from
    its cost when every column's noise is given."""
    targets = result.targets
    known = bool(np.all(np.isfinite(targets.std[targets.present])))
    if known:
        return 2.0 * float(result.cost), "chi-square (given noise)"
    counts = np.count_nonzero(targets.present, axis=0)
    value = sum(int(n) * math.log(max(result.residual_rms[c], 1e-300) ** 2) for c, n in zip(targets.columns, counts))
    return float(value), "profile likelihood (noise estimated per column)"


def search(fit_at: Callable[[float], Any], lo: float, hi: float) -> tuple[float, Any, TimeOffset]:
    """The offset that minimises the criterion of ``fit_at(tau)`` (a FitResult) over ``[lo, hi]``, its fit and
    its :class:`TimeOffset` record (without the sample count, filled by the caller)."""
    from scipy.optimize import brentq, minimize_scalar  # only for a fitted offset

    seen: dict[float, float] = {}
    fits: dict[float, Any] = {}
    kind = [""]

    def J(tau: float) -> float:
        tau = float(tau)
        if tau not in seen:
            result = fit_at(tau)
            seen[tau], kind[0] = criterion(result)
            fits[tau] = result
        return seen[tau]

    grid = np.linspace(lo, hi, GRID)
    values = [J(t) for t in grid]
    k = int(np.argmin(values))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, GRID - 1)]
    best = minimize_scalar(J, bounds=(a, b), method="bounded", options={"xatol": RESOLUTION})
    tau = min(seen, key=seen.__getitem__) if seen[min(seen, key=seen.__getitem__)] < float(best.fun) else float(best.x)
    floor = seen[tau]

    def rise(t: float) -> float:
        return J(t) - floor - CHI2_95

    edges: list[float | None] = []
    for side in (grid[grid < tau][::-1], grid[grid > tau]):
        outer = next((float(t) for t in side if rise(float(t)) > 0), None)
        edges.append(None if outer is None else float(brentq(rise, min(tau, outer), max(tau, outer),
                                                           xtol=RESOLUTION)))
    record = TimeOffset(tau, (edges[0], edges[1]), (lo, hi), 0, kind[0], len(seen))
    return tau, fits[tau], record


def fit_with_offset(fit: Callable[..., Any], targets: Targets, offset: tuple[float, float], t_end: float,
                    options: Mapping[str, Any]) -> Any:
    """:func:`~kneedae.fitting.fit` with the record's time offset fitted (see the module): the search's fits are
    plain (no profiles, no report, no sampling), the final fit at the best offset has ``options`` in full."""
    lo, hi = offset
    window = windowed(targets, lo, hi, t_end)
    plain = {**options, "profile": False, "what_would_help": False, "sample": False, "on_fitted": None,
             "progress": False}

    def fit_at(tau: float) -> Any:
        return fit(shifted(window, tau), **plain)

    tau, _, record = search(fit_at, lo, hi)
    record = dataclasses.replace(record, samples=window.observations)
    user = options.get("on_fitted")

    def attach(result: Any) -> None:  # before the caller sees the result (the command line prints it there)
        result.time_offset = record
        if user is not None:
            user(result)

    result = fit(shifted(window, tau), **{**options, "on_fitted": attach})
    result.time_offset = record
    return result
