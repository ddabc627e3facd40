"""The statistics of a fit: noise levels from residuals, the Gauss-Newton covariance, Student's t, the
chi-square distribution and the likelihood-ratio threshold of the profiles."""

from __future__ import annotations

import math

import numpy as np

from .targets import Targets

#: Correlation above which two parameters are reported as not separately identifiable.
CORRELATION_LIMIT = 0.99
#: Condition number of the scaled Gauss-Newton matrix above which it counts as near-singular.
CONDITION_LIMIT = 1e10
#: A free parameter whose factor-e change moves the weighted residuals by less than this
#: (in noise standard deviations, i.e. a standard error above 1000 in log scale) is not determined.
SENSITIVITY_LIMIT = 1e-3


def t_quantile(prob: float, dof: float) -> float:
    """Quantile of Student's t distribution (:data:`scipy.stats.t`).

    Parameters
    ----------
    prob : float
        Probability, in (0, 1).
    dof : float
        Degrees of freedom, positive; ``math.inf`` gives the normal quantile.

    Returns
    -------
    float
        The value below which the distribution has probability ``prob``.
    """
    from scipy import stats  # imported when a fit reports, not when kneedae is

    return float(stats.norm.ppf(prob) if not math.isfinite(dof) else stats.t.ppf(prob, dof))


def noise_levels(y: np.ndarray, sigma: np.ndarray, targets: Targets, n_free: int,
                 observations: int | None = None) -> np.ndarray:
    """Given standard deviations where there are, else each column's level from its residuals.

    ``y`` (m, c) are the fitted curves at the samples, ``sigma`` the levels used so far,
    ``observations`` the number of target values of the whole fit (default: those of ``targets``).
    A column with weights w_i has the standard deviation level / sqrt(w_i), with
    level^2 = sum w_i r_i^2 / dof; dof is the column's samples less its share of the ``n_free`` parameters.
    """
    out = sigma.copy()
    present, weights = targets.present, targets.weights
    assert weights is not None
    total = observations if observations is not None else targets.observations
    for j, given in enumerate(targets.given_std):
        if given:
            continue
        rows = present[:, j]
        m = int(np.count_nonzero(rows))
        ssr = float(np.sum(weights[rows, j] * (y[rows, j] - targets.values[rows, j]) ** 2))
        dof = m - n_free * m / total  # the parameters' share of this column's samples
        level = math.sqrt(ssr / max(dof, 1.0))
        floor = 1e-13 * max(float(np.max(np.abs(targets.values[rows, j]))), 1e-300)
        out[:, j] = np.where(rows, max(level, floor) / np.sqrt(weights[:, j]), np.nan)
    return out


def chi2_quantile(prob: float, dof: float) -> float:
    """Quantile of the chi-square distribution (:data:`scipy.stats.chi2`).

    Parameters
    ----------
    prob : float
        Probability, in (0, 1).
    dof : float
        Degrees of freedom, positive.

    Returns
    -------
    float
        The value below which the distribution has probability ``prob``.
    """
    from scipy import stats

    return float(stats.chi2.ppf(prob, dof))


def profile_threshold(level: float, dof: float) -> tuple[float, str]:
    """The rise of the objective ``1/2 sum r^2`` (weighted residuals) that bounds a profile interval.

    Parameters
    ----------
    level : float
        The confidence level, e.g. 0.95.
    dof : float
        The residual degrees of freedom when a noise level is estimated; ``math.inf`` when all are given.

    Returns
    -------
    (float, str)
        The threshold and how it was made. Known noise: the likelihood ratio, half the chi-square
        quantile with one degree of freedom (1.92 at 95 %). Estimated noise: half the F(1, dof) quantile,
        which is the square of Student's t quantile, the one of the Wald intervals; for a model linear in
        its parameters both intervals are then the same.
    """
    if not math.isfinite(dof):
        return 0.5 * chi2_quantile(level, 1), "chi-square, 1 degree of freedom (noise levels given)"
    q = t_quantile(0.5 + level / 2, dof)
    return 0.5 * q * q, f"F(1, {dof:g}) = t^2 (noise levels estimated from the residuals)"


def covariance(sens: np.ndarray, keys: list[str]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Standard errors of the scaled parameters, their correlation, and identifiability warnings."""
    k = len(keys)
    norms = np.linalg.norm(sens, axis=0)
    warnings = []
    weak = (norms < SENSITIVITY_LIMIT) | (norms < 1e-8 * max(norms.max(), 1e-300))
    for i in np.flatnonzero(weak):
        warnings.append(f"{keys[i]}: the targets are insensitive to it (a factor-e change moves the weighted "
                        f"residuals by {norms[i]:.2g} noise standard deviations); it is not determined, and its "
                        f"value is where the search left it (a ligament slack over the targets' time span does this)")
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
