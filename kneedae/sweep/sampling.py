"""The sampled keys' distributions and the seeded draws of a Monte Carlo sweep.

The draws are made once, up front, from ``numpy.random.default_rng(seed)``: one uniform number per
case and sampled key (columns in spec order), mapped through the inverse of the (truncated)
distribution function. So a case's values depend on the spec only, never on chunking or executors.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

#: Each distribution's required options; ``lower``/``upper`` (:data:`BOUNDS`) truncate.
DISTRIBUTIONS = {"normal": ("mean", "sd"), "lognormal": ("mean", "sd"), "uniform": ("lower", "upper")}
BOUNDS = ("lower", "upper")

#: The keys a distribution's table may hold.
DISTRIBUTION_KEYS = frozenset({"dist", *BOUNDS, *(k for needs in DISTRIBUTIONS.values() for k in needs)})


def is_distribution(value: Any) -> bool:
    """Whether a ``[sample]`` table is a distribution: it names ``dist``, or it is a table of plain values (no
    table inside) under a distribution's keys only, so that one without ``dist`` is refused for that, not read as
    more parameter keys (a muscle named ``upper`` is a table of tables, and stays a key)."""
    if not isinstance(value, Mapping):
        return False
    plain = bool(value) and not any(isinstance(v, Mapping) for v in value.values())
    return "dist" in value or (plain and set(value) <= DISTRIBUTION_KEYS)


#: Makes the error for a spec key, its value and what is wrong (``bad(key, value, reason)``).
Bad = Callable[[str, Any, str], Exception]


@dataclass(frozen=True)
class Distribution:
    """One sampled key's distribution, truncated to [lower, upper] (either may be infinite)."""

    key: str
    dist: str
    mean: float = math.nan
    sd: float = math.nan
    lower: float = -math.inf
    upper: float = math.inf

    def _normal(self) -> NormalDist:
        if self.dist == "lognormal":  # mean and sd of the value -> those of its log
            s2 = math.log1p((self.sd / self.mean) ** 2)
            return NormalDist(math.log(self.mean) - s2 / 2, math.sqrt(s2))
        return NormalDist(self.mean, self.sd)

    def _cdf(self, x: float) -> float:
        if self.dist == "lognormal":
            return 0.0 if x <= 0 else self._normal().cdf(math.log(x)) if math.isfinite(x) else 1.0
        return self._normal().cdf(x) if math.isfinite(x) else (0.0 if x < 0 else 1.0)

    def mass(self) -> float:
        """The probability of [lower, upper] under the untruncated distribution.

        Returns
        -------
        float
        """
        if self.dist == "uniform":
            return 1.0
        return self._cdf(self.upper) - self._cdf(self.lower)

    def transform(self, u: np.ndarray) -> np.ndarray:
        """Values for uniform numbers ``u`` in [0, 1): the inverse distribution function, truncated.

        Parameters
        ----------
        u : (n,) array
            Uniform numbers in [0, 1).

        Returns
        -------
        (n,) array
        """
        if self.dist == "uniform":
            return self.lower + u * (self.upper - self.lower)
        lo, hi = self._cdf(self.lower), self._cdf(self.upper)
        tiny = np.nextafter(0.0, 1.0)
        p = np.clip(lo + u * (hi - lo), tiny, 1.0 - 2.0**-53)
        nd = self._normal()
        x = np.fromiter((nd.inv_cdf(float(pi)) for pi in p), float, len(p))
        if self.dist == "lognormal":
            x = np.exp(x)
        return np.clip(x, self.lower, self.upper)  # round-off at a bound stays inside it

    def describe(self) -> dict[str, Any]:
        """The distribution as plain data: its name and its finite options.

        Returns
        -------
        dict
        """
        out: dict[str, Any] = {"dist": self.dist}
        for name in ("mean", "sd", "lower", "upper"):
            value = getattr(self, name)
            if not (math.isnan(value) or math.isinf(value)):
                out[name] = value
        return out


def draw(samples: Sequence[Distribution], n: int, seed: int) -> np.ndarray:
    """The ``n`` seeded draws of ``samples``, one column per distribution, in order.

    Parameters
    ----------
    samples : sequence of Distribution
    n : int
        Draws.
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    (n, len(samples)) array
        Empty, (0, 0), without samples.
    """
    if not samples:
        return np.empty((0, 0))
    u = np.random.default_rng(seed).random((n, len(samples)))
    return np.column_stack([d.transform(u[:, j]) for j, d in enumerate(samples)])


def parse_distribution(key: str, table: Mapping[str, Any], bad: Bad) -> Distribution:
    """The :class:`Distribution` of a spec's ``[sample]`` entry for ``key``, checked.

    Parameters
    ----------
    key : str
        The sampled parameter key.
    table : mapping
        ``dist`` and its options, e.g. ``{dist = "normal", mean = 0.01, sd = 0.002}``.
    bad : callable
        Makes the error to raise from a spec key, its value and the reason.

    Returns
    -------
    Distribution
    """
    where = f"sample.{key}"
    if "dist" not in table:
        raise bad(f"{where}.dist", None, f"missing; choose {', '.join(DISTRIBUTIONS)}")
    dist = table["dist"]
    if dist not in DISTRIBUTIONS:
        raise bad(f"{where}.dist", dist, f"unknown distribution; choose {', '.join(DISTRIBUTIONS)}")
    needs = DISTRIBUTIONS[dist]
    for name in table:
        if name not in {*needs, *BOUNDS, "dist"}:
            raise bad(f"{where}.{name}", table[name], f"not an option of {dist}; it takes "
                      f"{', '.join(needs)}" + (", lower, upper" if dist != "uniform" else ""))
    values = _numbers(where, dist, table, bad)
    if "sd" in values and values["sd"] <= 0:
        raise bad(f"{where}.sd", values["sd"], "must be positive")
    if dist == "lognormal" and values["mean"] <= 0:
        raise bad(f"{where}.mean", values["mean"], "must be positive (the mean of a lognormal value)")
    lower, upper = values.get("lower", -math.inf), values.get("upper", math.inf)
    if not lower < upper:
        raise bad(f"{where}.lower", lower, f"must be below upper = {upper}")
    d = Distribution(key, dist, values.get("mean", math.nan), values.get("sd", math.nan), lower, upper)
    try:  # the extreme draws must be numbers: sd 1e160 overflows the lognormal's variance
        with np.errstate(all="ignore"):
            extremes = d.transform(np.array([0.0, 1.0 - 2.0**-53])) if d.mass() >= 1e-9 else None
    except (OverflowError, ValueError, ZeroDivisionError):
        extremes = np.array([math.inf])
    if extremes is not None and not np.all(np.isfinite(extremes)):
        name = "sd" if "sd" in values else "upper"
        raise bad(f"{where}.{name}", values.get(name), f"too large for a {dist} distribution: its draws overflow a "
                  "floating-point number")
    if d.mass() < 1e-9:  # the inverse distribution function is meaningless there
        raise bad(f"{where}", dict(table), "the bounds hold almost none of the distribution (< 1e-9)")
    return d


def _numbers(where: str, dist: str, table: Mapping[str, Any], bad: Bad) -> dict[str, float]:
    """The distribution's options as floats; the required ones must be there, all must be finite."""
    needs = DISTRIBUTIONS[dist]
    values: dict[str, float] = {}
    for name in needs + BOUNDS:
        if name not in table:
            if name in needs:
                raise bad(f"{where}.{name}", None, f"missing (a {dist} distribution needs {' and '.join(needs)})")
            continue
        value = table[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad(f"{where}.{name}", value, "expected a finite number")
        values[name] = float(value)
    return values


#: Sobol designs need the SALib extra.
INSTALL_SALIB = "Sobol sweeps need SALib: pip install '.[uq]' in a copy of kneedae (or pip install SALib)"


def salib() -> tuple[Any, Any]:
    """SALib's Sobol sampler and analyser, or SweepError naming the extra that installs them."""
    try:
        from SALib.analyze import sobol as analyze
        from SALib.sample import sobol as sample
    except ImportError:
        from ..errors import SweepError

        raise SweepError(INSTALL_SALIB) from None
    return sample, analyze


def sobol_design(samples: Sequence[Distribution], n: int, seed: int) -> np.ndarray:
    """Saltelli's design for ``samples``: ``n (d + 2)`` rows, one column per key, in spec order.

    Parameters
    ----------
    samples : sequence of Distribution
        The sampled keys' distributions.
    n : int
        Base points (a power of 2 keeps the Sobol' sequence balanced).
    seed : int
        Seed of the sequence's scrambling.

    Returns
    -------
    (n (d + 2), d) array
    """
    sample, _ = salib()
    problem = {"num_vars": len(samples), "names": [d.key for d in samples], "bounds": [[0.0, 1.0]] * len(samples)}
    with warnings.catch_warnings():  # the balance warning for n not a power of 2: documented, not an error
        warnings.simplefilter("ignore")
        u = sample.sample(problem, n, calc_second_order=False, scramble=True, seed=seed)
    return np.column_stack([d.transform(u[:, j]) for j, d in enumerate(samples)])
