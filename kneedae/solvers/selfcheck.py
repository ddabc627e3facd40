"""The self-check of a one-step run: an oscillation of period 2h in its contact force, the artefact a method
leaves where its step does not damp it (undamped Newmark above all), found by :func:`period_2h_peak` and judged
by :func:`self_check`; and the rows of a run where the load jumps (:func:`load_breaks`), which no window spans.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from ..errors import either, offered, option, other_methods, step_option
from .grid import SAME_TIME
from .records import Failure

#: The self-check: a run whose contact force carries a period-2h oscillation larger than this fraction of
#: its largest magnitude is not trusted (status ``suspect``). The damped methods keep it below 2e-6 on
#: the paper's case; Newmark reaches 2.2e-3 over 2 s (its N then 1 N off) and 5e-2 with stiff friction.
SELF_CHECK_RATIO = 1e-3


def self_check(N: np.ndarray, amplitude: float, time: float, method: str) -> Failure | None:
    """The self-check's verdict on a complete run's contact force: None, or why it is suspect."""
    peak = float(np.max(np.abs(N))) if len(N) else 0.0
    if not (amplitude > SELF_CHECK_RATIO * peak):
        return None
    if method in ("newmark", "newmark-linearised"):
        advice = either(*other_methods("generalized-alpha", "idas"))
    else:
        advice = either((True, f"a smaller step ({step_option()})"), (offered("--rho-inf"), f"a smaller "
                        f"{option('rho_inf')}"), *other_methods("idas"))
    return Failure(time, "self-check", amplitude,
                   f"the contact force carries an oscillation of period 2h of {amplitude:.3g} N "
                   f"({100 * amplitude / peak:.2g} % of its peak {peak:.4g} N, the self-check allows "
                   f"{100 * SELF_CHECK_RATIO:g} %): an artefact of the method, so N and what follows from it are not "
                   f"to be trusted; rerun with {advice}")


def period_2h_peak(N: np.ndarray, window: int = 32, breaks: Sequence[int] = ()) -> tuple[float, int]:
    """:func:`period_2h_amplitude` and the row at the middle of the window where it is largest."""
    best, at = 0.0, 0
    pieces = _pieces(np.asarray(N, dtype=float), breaks)
    # A piece shorter than the window is left out (a narrower window does not average out a smooth
    # signal), unless no piece is that long: then the longest, with a narrower window.
    long = [(first, piece) for first, piece in pieces if len(piece) >= window]
    for first, piece in long or [max(pieces, key=lambda fp: len(fp[1]))]:
        profile = _alternating_profile(piece, window)
        if profile.size and float(np.max(profile)) > best:
            i = int(np.argmax(profile))
            best, at = float(profile[i]), first + i + min(window, (len(piece) // 2) * 2) // 2
    return best, at


def period_2h_amplitude(N: np.ndarray, window: int = 32, breaks: Sequence[int] = ()) -> float:
    """The largest amplitude of an oscillation that alternates in sign every step, in a sequence.

    The sequence, multiplied by (-1)^n, is averaged over a sliding Hann window of ``window`` steps:
    a pure period-2h mode A (-1)^n gives A, while a smooth sequence averages out (its part at the
    grid's highest frequency is what is left, of order h^2 times its curvature and far below the
    plain second difference, which does not tell the two apart). A jump J in the sequence would read
    as about J/30: no window spans a row of ``breaks``, where the load jumps (:func:`load_breaks`); a
    piece between breaks shorter than the window is left out unless none is longer.

    Parameters
    ----------
    N : array
        Values at consecutive steps (the contact force).
    window : int, default 32
        Steps per average.
    breaks : sequence of int, default ()
        Rows left out, the sequence split there.

    Returns
    -------
    float
        The largest windowed amplitude (0 for fewer than 4 values in every piece).
    """
    return period_2h_peak(N, window, breaks)[0]


def load_breaks(t: np.ndarray, breaks: Sequence[float]) -> tuple[int, ...]:
    """The rows of the output times ``t`` where the load may jump or kink: for each of the model's declared
    discontinuities ``breaks`` (:meth:`KneeModel.discontinuities`) inside the run, the first row at or
    after it."""
    return tuple(int(np.searchsorted(t, b - SAME_TIME * max(b, 1.0))) for b in breaks if 0.0 < b < t[-1])


def _pieces(values: np.ndarray, breaks: Sequence[int]) -> list[tuple[int, np.ndarray]]:
    """``values`` split at each of ``breaks``, that row left out: (first row, piece) pairs."""
    pieces, first = [], 0
    for b in sorted(b for b in breaks if 0 <= b < len(values)):
        pieces.append((first, values[first:b]))
        first = b + 1
    pieces.append((first, values[first:]))
    return pieces


@functools.lru_cache(maxsize=8)
def _hann(width: int) -> np.ndarray:
    weights = np.hanning(width + 2)[1:-1]
    weights.setflags(write=False)
    return weights


def _alternating_profile(N: np.ndarray, window: int) -> np.ndarray:
    values = np.asarray(N, dtype=float)
    width = min(window, (len(values) // 2) * 2)
    if width < 4:
        return np.zeros(0)
    weights = _hann(width)
    alternating = values * np.where(np.arange(len(values)) % 2 == 0, 1.0, -1.0)
    return np.abs(np.convolve(alternating, weights / weights.sum(), mode="valid"))
