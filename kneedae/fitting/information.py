"""Information criteria of a fit (AIC, AICc, BIC), to compare models fitted to the same data.

The maximised Gaussian log-likelihood of the fitted curves, over the ``n`` target values of every
experiment, with residuals ``d_i = y_i - target_i``:

- a column whose noise is given (``std_`` column or a level for the column): its standard deviations
  ``s_i`` are known, ``log L_j = -sum_i [log(sqrt(2 pi) s_i) + d_i^2 / (2 s_i^2)]``, and the column adds no
  parameter;
- a column whose level is estimated (per experiment): the level is a parameter, at its maximum-likelihood
  value ``level^2 = sum_i w_i d_i^2 / m_j`` (``w_i`` the ``weight_`` column, 1 without; not the
  degrees-of-freedom-corrected level of the intervals), so
  ``log L_j = -(m_j / 2) (log(2 pi level^2) + 1) + (1/2) sum_i log w_i``, and the column adds 1 to k.

With ``k`` the free parameters plus the estimated levels:
``AIC = 2k - 2 log L``, ``AICc = AIC + 2k(k + 1) / (n - k - 1)`` (None when ``n <= k + 1``),
``BIC = k log(n) - 2 log L``. Smaller is better; only differences between fits of the same targets mean
anything (AIC differences above about 2, BIC above about 6 are usually taken as clear).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .targets import Targets


def information_criteria(targets: Sequence[Targets], fitted: Sequence[np.ndarray], n_free: int) -> dict[str, Any]:
    """AIC, AICc, BIC and the log-likelihood of fitted curves (see the module docstring).

    Parameters
    ----------
    targets : sequence of Targets
        Each experiment's targets.
    fitted : sequence of (m, c) arrays
        The fitted curves at their sample times.
    n_free : int
        Free parameters.

    Returns
    -------
    dict
        ``log_likelihood``, ``k`` (free parameters and estimated noise levels), ``n`` (target values),
        ``aic``, ``aicc`` (None when n <= k + 1), ``bic``.
    """
    log_l, k, n = 0.0, n_free, 0
    for t, y in zip(targets, fitted):
        weights = t.weights if t.weights is not None else np.ones_like(t.values)
        for j, given in enumerate(t.given_std):
            rows = t.present[:, j]
            d = y[rows, j] - t.values[rows, j]
            m = int(np.count_nonzero(rows))
            n += m
            if given:
                s = t.std[rows, j]
                log_l -= float(np.sum(np.log(math.sqrt(2 * math.pi) * s) + 0.5 * (d / s) ** 2))
            else:
                w = weights[rows, j]
                floor = (1e-13 * max(float(np.max(np.abs(t.values[rows, j]))), 1e-300)) ** 2  # exactly fitted
                level2 = max(float(np.sum(w * d * d)) / m, floor)
                log_l += -0.5 * m * (math.log(2 * math.pi * level2) + 1) + 0.5 * float(np.sum(np.log(w)))
                k += 1
    aic = 2 * k - 2 * log_l
    return {"log_likelihood": log_l, "k": k, "n": n, "aic": aic,
            "aicc": aic + 2 * k * (k + 1) / (n - k - 1) if n > k + 1 else None,
            "bic": k * math.log(n) - 2 * log_l}
