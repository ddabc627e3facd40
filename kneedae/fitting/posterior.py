"""Posterior samples of a fit's free parameters: emcee's ensemble sampler on the fit's compiled residuals.

The walkers move in the fit's scaled variables ``w`` (the log of a positive parameter over its start),
so that a factor and not a difference is one step; the densities below are those of the parameter
values, carried to ``w`` by the Jacobian ``d value / d w``.

Prior, per free parameter (``prior``):

- ``uniform`` (the default): uniform in the value over the fit's bounds;
- ``lognormal``: the value's log normal about the log of the start value with standard deviation
  ``prior_sd`` (default 1, a factor e), truncated to the fit's bounds (positive parameters only).

Likelihood, from the weighted residuals ``r = (y - target) / sigma`` of the fit's compiled march, their
values alone (:meth:`~kneedae.fitting.engines.Engine.values`: the same march and sampling with no forward
sensitivities carried, the fit's numbers without the cost of its Jacobian):

- a column whose noise level is given: Gaussian, ``-1/2 sum r_i^2``;
- a column whose level is estimated (per experiment): its level is a parameter with the scale-invariant
  prior ``p(level) ~ 1 / level``, integrated out in closed form, which leaves ``-(m_j / 2) log sum r_i^2``
  over the column's ``m_j`` samples (the weights of ``weight_`` columns kept). The level's posterior is
  then the inverse-gamma one given the parameters; it is not sampled.

Walkers (``walkers``, default :data:`WALKERS` or 4 per parameter) start from the fit's Gauss-Newton
approximation (a normal about the best fit with its covariance, inside the bounds), move by emcee's
differential-evolution moves (80 % DEMove, 20 % DESnookerMove: they mix faster than the stretch move on
the near-Gaussian posteriors of a fit) and run in blocks of :data:`BLOCK` steps until the chain has
mixed or ``steps`` are done. The first third of the steps is burn-in. With ``workers > 1`` the walkers'
densities are evaluated in worker processes (each builds the fit's compiled functions, set up by
:func:`~kneedae.fitting.starts.init_worker` as the fit's starts are); the chain is the same whatever the
number.

Diagnostics, per parameter, over the samples after burn-in:

- ``ess``: the effective sample size ``N / tau``, N the number of samples (walkers x kept steps) and
  tau emcee's integrated autocorrelation time of the ensemble (:func:`emcee.autocorr.integrated_time`:
  the walkers' normalised autocorrelation functions averaged, then summed to Sokal's automatic window;
  the walkers of an ensemble are not independent chains, so N is divided by one tau of the ensemble,
  not a sum of per-walker effective sizes);
- ``ess_bulk`` and ``ess_tail``: the bulk and tail effective sample sizes of Vehtari et al. (2021), as
  ``arviz.ess`` computes them, over the walkers' halves taken for independent chains (reported beside ``ess``,
  whose ensemble tau does not take them so; the mixing rule reads ``ess``);
- ``r_hat``: the rank-normalised split R-hat of Vehtari et al. (2021), the larger of its bulk and tail
  values (as ``arviz.rhat(method="rank")``), over the walkers, each walker's kept steps cut in two halves,
  so 2 x walkers chains; walkers that have not forgotten their start disagree and raise it. The 1.01 limit
  is the one Vehtari et al. give for it.

The chain has mixed when every parameter has ``r_hat < 1.01`` and ``ess >= 400`` (:data:`R_HAT_LIMIT`,
:data:`ESS_MIN`) and the chain is at least :data:`MIN_TAUS` autocorrelation times long (a shorter one
underestimates tau).

Of the three, split R-hat over the walkers binds: on the four stiffnesses of ``studies/fit_targets.csv``
(``studies/posterior_benchmark.py``) the chain that first has every R-hat below 1.01 has ESS above 1200,
three times the 400 asked for, since each walker's half-chain, not the ensemble, must hold enough
independent draws. It stays the diagnostic: it is the one that sees a walker stuck apart from the others.
Fewer walkers, each run longer, meet it with about as many evaluations (10 walkers: 3400 steps, 16: 2300,
the same seed: 34000 against 36800 evaluations), so the default stays at 16, whose halves span the
parameters with room (the differential-evolution moves step along differences of the other half's
walkers). An R-hat over independent ensembles is not used: it is a correct diagnostic too, but each
ensemble must then mix on its own.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OptionError, option
from ..schema import MAX_SAMPLE_STEPS, MAX_WALKERS, PRIOR_SD, SAMPLE_STEPS, WALKERS
from .engines import Engine, EngineSpec
from .free import FreeParameter
from .starts import init_worker, worker_engine
from .targets import Targets

#: The priors a fit can sample with.
PRIORS = ("uniform", "lognormal")
#: The fewest walkers emcee's moves here run with (see :func:`check_sampling`).
MIN_WALKERS = 4
#: Steps between the checks of the stopping rule.
BLOCK = 100
#: Mixed: every split R-hat below this ...
R_HAT_LIMIT = 1.01
#: ... every effective sample size at least this ...
ESS_MIN = 400
#: ... and the kept chain at least this many autocorrelation times long.
MIN_TAUS = 20
#: The ensemble is installed with the ``uq`` extra.
INSTALL_EMCEE = "posterior sampling needs emcee: pip install '.[uq]' in a copy of kneedae (or pip install emcee)"


def split_r_hat(chains: np.ndarray) -> np.ndarray:
    """Rank-normalised split R-hat of each parameter over chains (Vehtari et al. 2021, as ``arviz.rhat``
    computes it with ``method="rank"``): each chain cut in two halves, the draws rank-normalised, and the
    larger of the bulk R-hat and the tail R-hat (of the folded draws, ``|x - median|``).

    Parameters
    ----------
    chains : (steps, chains, k) array

    Returns
    -------
    (k,) array
        1 for chains in agreement; NaN for fewer than 4 steps.
    """
    n = chains.shape[0] // 2
    if n < 2:
        return np.full(chains.shape[2], np.nan)
    halves = np.concatenate([chains[:n], chains[chains.shape[0] - n:]], axis=1)  # (n, 2 chains, k)
    folded = np.abs(halves - np.median(halves.reshape(-1, halves.shape[2]), axis=0))
    return np.maximum(_r_hat(_rank_normalised(halves)), _r_hat(_rank_normalised(folded)))


def _rank_normalised(draws: np.ndarray) -> np.ndarray:
    """Each parameter's draws (all chains pooled) replaced by the normal quantiles of their fractional ranks
    (Blom's offsets, (r - 3/8) / (S + 1/4)), ties given their average rank."""
    from scipy import stats

    size = draws.shape[0] * draws.shape[1]
    ranks = stats.rankdata(draws.reshape(size, -1), method="average", axis=0).reshape(draws.shape)
    return stats.norm.ppf((ranks - 0.375) / (size + 0.25))


def _r_hat(halves: np.ndarray) -> np.ndarray:
    """The potential scale reduction of (n, chains, k) draws (BDA3 11.4)."""
    n = halves.shape[0]
    means = halves.mean(axis=0)
    within = halves.var(axis=0, ddof=1).mean(axis=0)
    between = n * means.var(axis=0, ddof=1)
    var_plus = (n - 1) / n * within + between / n
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(var_plus / within)


def bulk_tail_ess(chains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bulk and tail effective sample sizes of each parameter over chains, as ``arviz.ess`` computes them
    (``method="bulk"`` and ``"tail"``, Vehtari et al. 2021): each chain cut in two halves; the bulk ESS of the
    rank-normalised draws, the tail ESS the lesser of those of the indicators of the 5 % and 95 % quantiles;
    each with Geyer's initial monotone sequence of the chains' mean autocorrelation. It takes the walkers for
    independent chains, which an ensemble's are not (:func:`ensemble_tau` does not).

    Parameters
    ----------
    chains : (steps, chains, k) array

    Returns
    -------
    bulk, tail : (k,) arrays
        NaN for fewer than 4 steps.
    """
    n = chains.shape[0] // 2
    k = chains.shape[2]
    if n < 2:
        return np.full(k, np.nan), np.full(k, np.nan)
    halves = np.concatenate([chains[:n], chains[chains.shape[0] - n:]], axis=1)  # (n, 2 chains, k)
    ranked = _rank_normalised(halves)
    bulk, tail = np.empty(k), np.empty(k)
    for i in range(k):
        if not np.all(np.isfinite(chains[:, :, i])):  # as arviz: a draw that is not a number, no estimate
            bulk[i] = tail[i] = np.nan
            continue
        bulk[i] = _ess(ranked[:, :, i])
        low, high = np.quantile(chains[:, :, i], [0.05, 0.95])
        tail[i] = min(_ess((halves[:, :, i] <= low).astype(float)), _ess((halves[:, :, i] <= high).astype(float)))
    return bulk, tail


def _ess(draws: np.ndarray) -> float:
    """The effective sample size of one parameter's (n, m) draws of m chains (arviz's ``_ess``): the chains'
    autocovariances by FFT, summed in pairs while the pairs are positive (Geyer's initial positive sequence),
    made monotone, and the draws over the integrated time (at least 1 / log10 of their number)."""
    from scipy.fft import next_fast_len

    x = draws.T
    m, n = x.shape
    if np.max(x) - np.min(x) < np.finfo(float).resolution:  # constant: every draw counts
        return float(x.size)
    size = next_fast_len(2 * n)
    f = np.fft.rfft(x - x.mean(axis=1, keepdims=True), n=size, axis=1)
    acov = np.fft.irfft(f * np.conjugate(f), n=size, axis=1)[:, :n] / n
    mean_var = np.mean(acov[:, 0]) * n / (n - 1.0)
    var_plus = mean_var * (n - 1.0) / n + (np.var(x.mean(axis=1), ddof=1) if m > 1 else 0.0)
    rho = np.zeros(n)
    even, odd = 1.0, 1.0 - (mean_var - np.mean(acov[:, 1])) / var_plus
    rho[0], rho[1] = even, odd
    t = 1
    while t < n - 3 and even + odd > 0.0:
        even = 1.0 - (mean_var - np.mean(acov[:, t + 1])) / var_plus
        odd = 1.0 - (mean_var - np.mean(acov[:, t + 2])) / var_plus
        if even + odd >= 0:
            rho[t + 1], rho[t + 2] = even, odd
        t += 2
    last = t - 2
    if even > 0:
        rho[last + 1] = even
    t = 1
    while t <= last - 2:  # the initial monotone sequence
        if rho[t + 1] + rho[t + 2] > rho[t - 1] + rho[t]:
            rho[t + 1] = rho[t + 2] = (rho[t - 1] + rho[t]) / 2.0
        t += 2
    tau = max(-1.0 + 2.0 * np.sum(rho[:last + 1]) + np.sum(rho[last + 1:last + 2]), 1 / np.log10(m * n))
    return float("nan") if np.isnan(rho).any() else float(m * n / tau)


def ensemble_tau(chains: np.ndarray) -> np.ndarray:
    """emcee's integrated autocorrelation time of each parameter of an ensemble (the walkers' autocorrelation
    functions averaged; the length check is :data:`MIN_TAUS`, made by :attr:`Posterior.problems`).

    Parameters
    ----------
    chains : (steps, walkers, k) array

    Returns
    -------
    (k,) array
        In steps.
    """
    from emcee.autocorr import integrated_time

    return np.asarray(integrated_time(chains, tol=0, quiet=True), dtype=float)


@dataclass
class Posterior:
    """A fit's posterior samples and their diagnostics.

    Attributes
    ----------
    keys : list of str
        The free parameters.
    chain : (steps, walkers, k) array
        Every walker's parameter values at every step.
    log_prob : (steps, walkers) array
        The log posterior density there (of the scaled variables, up to a constant).
    burn : int
        Steps discarded as burn-in.
    tau : (k,) array
        Integrated autocorrelation times (steps).
    stats : dict
        Per key: ``mean``, ``median``, ``ci95`` (equal-tailed), ``r_hat``, ``ess``, and ``ess_bulk`` and
        ``ess_tail`` (:func:`bulk_tail_ess`).
    settings : dict
        Walkers, steps, prior, noise treatment, seed, acceptance, wall time.
    """

    keys: list[str]
    chain: np.ndarray
    log_prob: np.ndarray
    burn: int
    tau: np.ndarray
    stats: dict[str, dict[str, Any]]
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def walkers(self) -> int:
        return int(self.chain.shape[1])

    def __repr__(self) -> str:  # not the chain: its shape and each key's median and interval
        steps, walkers, _ = self.chain.shape
        lines = [f"Posterior({walkers} walkers x {steps} steps, burn-in {self.burn}, "
                 f"{'mixed' if not self.problems else 'not mixed'})"]
        for key, s in self.stats.items():
            low, high = s["ci95"]
            lines.append(f"  {key}: median {s['median']:.4g}, 95 % [{low:.4g}, {high:.4g}], R-hat {s['r_hat']:.3g}")
        return "\n".join(lines)

    @property
    def samples(self) -> np.ndarray:
        """(N, k): the kept steps of every walker, flattened."""
        return self.chain[self.burn:].reshape(-1, self.chain.shape[2])

    @property
    def problems(self) -> list[str]:
        """Why the chain did not mix (empty when it did)."""
        out = []
        for key, s in self.stats.items():
            if not s["r_hat"] < R_HAT_LIMIT:
                out.append(f"{key}: split R-hat {s['r_hat']:.4f} >= {R_HAT_LIMIT}")
            if not s["ess"] >= ESS_MIN:
                out.append(f"{key}: ESS {s['ess']:.0f} < {ESS_MIN}")
        kept = self.chain.shape[0] - self.burn
        longest = float(np.max(self.tau, initial=0.0))
        if not kept >= MIN_TAUS * longest:
            out.append(f"the kept chain ({kept} steps) is shorter than {MIN_TAUS} autocorrelation times "
                       f"({MIN_TAUS} x {longest:.1f} steps)")
        return out

    @property
    def mixed(self) -> bool:
        """R-hat < 1.01 and ESS >= 400 for every parameter, on a chain of at least 20 autocorrelation times."""
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """``fit.json``'s ``posterior``: per parameter its ``mean``, ``median``, ``ci95``, ``r_hat``, ``ess``,
        ``ess_bulk`` and ``ess_tail``."""
        return {k: dict(v) for k, v in self.stats.items()}

    def sampling_dict(self) -> dict[str, Any]:
        """``fit.json``'s ``posterior_sampling``: how the chain was made and whether it mixed."""
        return {**self.settings, "burn_in_steps": self.burn, "samples": int(self.samples.shape[0]),
                "tau_steps": dict(zip(self.keys, map(float, self.tau))), "mixed": self.mixed,
                "problems": self.problems, "r_hat_limit": R_HAT_LIMIT, "ess_min": ESS_MIN,
                "chain": "posterior.npz",
                "ess_definition": "walkers x kept steps / emcee's integrated autocorrelation time of the ensemble",
                "ess_bulk_tail_definition": "arviz.ess(method='bulk') and (method='tail') over the walkers (each cut "
                                            "in two halves, taken for independent chains), after burn-in; "
                                            "reported, not in the mixing rule",
                "r_hat_definition": "rank-normalised split R-hat (Vehtari et al. 2021, bulk and tail) over the "
                                    "walkers (each cut in two halves), after burn-in"}

    def save(self, path: str | Path) -> Path:
        """Write the chain to ``path`` (``posterior.npz``): ``chain`` (steps, walkers, k), ``log_prob``,
        ``keys``, ``burn``."""
        with open(path, "wb") as handle:  # into the fit's staging folder, which moves it whole
            np.savez_compressed(handle, chain=self.chain, log_prob=self.log_prob, keys=np.array(self.keys),
                                burn=np.array(self.burn))
        return Path(path)


@dataclass
class LogPosterior:
    """The log posterior density of the scaled variables: the prior (:data:`PRIORS`) and the likelihood of
    the weighted residuals (see the module docstring). Picklable without its engine, which a worker
    process builds for itself."""

    free: list[FreeParameter]
    sigmas: list[np.ndarray]
    groups: np.ndarray  # per residual: the estimated column it belongs to, -1 for a given level
    counts: np.ndarray  # samples per estimated column
    prior: str = "uniform"
    prior_sd: float = PRIOR_SD
    engine: Engine | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "engine": None}

    def log_prior(self, w: np.ndarray) -> float:
        total = 0.0
        for f, wi in zip(self.free, w):
            lo, hi = f.scaled_bounds
            if not lo <= wi <= hi:
                return -math.inf
            if self.prior == "uniform":
                total += math.log(abs(f.derivative(wi)))  # uniform in the value, carried to w
            else:  # log-normal in the value about the start: normal in log(value / start) = w
                total += -0.5 * (wi / self.prior_sd) ** 2
        return total

    def log_likelihood(self, r: np.ndarray) -> float:
        given = self.groups < 0
        out = -0.5 * float(r[given] @ r[given])
        if self.counts.size:
            ssr = np.bincount(self.groups[~given], weights=r[~given] ** 2, minlength=len(self.counts))
            out -= float(0.5 * self.counts @ np.log(np.maximum(ssr, 1e-300)))
        return out

    def __call__(self, w: np.ndarray) -> float:
        prior = self.log_prior(w)
        if not math.isfinite(prior):
            return -math.inf
        engine = self.engine if self.engine is not None else worker_engine()
        r = engine.values(np.asarray(w, dtype=float), self.sigmas)  # the values alone: no Jacobian
        if r is None:  # a Newton solve of the march failed there: outside what the model can run
            return -math.inf
        value = prior + self.log_likelihood(r)
        return value if math.isfinite(value) else -math.inf


def residual_groups(targets: Sequence[Targets]) -> tuple[np.ndarray, np.ndarray]:
    """Per residual (in the order of :class:`~kneedae.fitting.residuals.Residuals`: experiment, column,
    sample) the index of its estimated column, -1 where its level is given; and each estimated column's
    number of samples."""
    groups: list[np.ndarray] = []
    counts: list[int] = []
    for t in targets:
        present = t.present
        given = t.given_std
        for j in range(len(t.columns)):
            m = int(np.count_nonzero(present[:, j]))
            if given[j]:
                groups.append(np.full(m, -1))
            else:
                groups.append(np.full(m, len(counts)))
                counts.append(m)
    return np.concatenate(groups).astype(int), np.array(counts, dtype=float)


def check_sampling(prior: Any, prior_sd: Any, walkers: Any, steps: Any, free: Sequence[FreeParameter]) -> None:
    """Refuse a bad sampling option (OptionError naming it and its value)."""
    if prior not in PRIORS:
        raise OptionError(f"{_given('prior', prior, flag='--prior')}: choose {' or '.join(PRIORS)}")
    if not (isinstance(prior_sd, (int, float)) and math.isfinite(prior_sd) and prior_sd > 0):
        raise OptionError(f"{_given('prior_sd', prior_sd, flag='--prior-sd')}: must be a positive number (the "
                          "log-normal's sd of the log)")
    if prior == "lognormal":
        for f in free:
            if not f.log:
                raise OptionError(f"{_given('prior', prior, flag='--prior')}: {f.key} is not a positive parameter "
                                  "(its value may be zero or negative); use the uniform prior")
    # emcee's differential-evolution moves draw from the other half of the ensemble: DESnookerMove needs two
    # there, so 4 walkers at least (3 end in numpy's "a must be greater than 0"), and 2 per parameter.
    if walkers is not None:  # None: the default's
        _whole(walkers, max(MIN_WALKERS, 2 * len(free)), MAX_WALKERS, _given("walkers", walkers, flag="--walkers"))
    _whole(steps, 3 * BLOCK // 2, MAX_SAMPLE_STEPS, _given("steps", steps, flag="--sample-steps"))


def _whole(value: Any, least: int, most: int, given: str) -> None:
    """OptionError naming the option (``given``) unless ``value`` is a whole number from ``least`` to ``most``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not least <= value <= most:
        raise OptionError(f"{given}: must be a whole number from {least} to {most}")


def _given(key: str, value: Any, flag: str) -> str:
    """A sampling option as a message names it: ``sampling={'walkers': 3}`` from Python, ``--walkers 3`` on the
    command line (its ``flag``)."""
    return option("sampling", f"{{{key!r}: {value!r}}}", flag=flag, flag_value=value)


def sample_posterior(engine: Engine, spec: EngineSpec, free: list[FreeParameter], targets: Sequence[Targets],
                     sigmas: list[np.ndarray], w_best: np.ndarray, covariance: np.ndarray, *,
                     walkers: int | None = None, steps: int = SAMPLE_STEPS, prior: str = "uniform",
                     prior_sd: float = PRIOR_SD, seed: int = 0, workers: int = 1,
                     advance: Callable[[int], None] | None = None,
                     on_block: Callable[[int, Posterior], None] | None = None) -> Posterior:
    """Sample the posterior of the free parameters (see the module docstring).

    Parameters
    ----------
    engine : Engine
        The fit's optimiser (its residuals); ``spec`` builds the workers' own.
    free : list of FreeParameter
    targets : sequence of Targets
        Each experiment's (which columns have given levels).
    sigmas : list of (m, c) arrays
        The fit's noise levels: given ones are the likelihood's; estimated ones only scale the residuals.
    w_best : (k,) array
        The best fit (scaled).
    covariance : (k, k) array
        Its Gauss-Newton covariance (scaled): the walkers start from this normal.
    walkers, steps, prior, prior_sd, seed, workers
        See the module docstring; ``steps`` is the most the chain runs.
    advance : callable, optional
        Called with the steps done after each block (a progress meter).
    on_block : callable, optional
        Called after each block with the steps done so far and the chain's diagnosis then (its
        :attr:`Posterior.problems` empty once it has mixed; the stopping rule is applied from
        ``3 * BLOCK / 2`` steps on).

    Returns
    -------
    Posterior
    """
    try:
        import emcee
    except ImportError:
        raise OptionError(INSTALL_EMCEE) from None
    k = len(free)
    n_walkers = walkers or max(WALKERS, 4 * k)
    groups, counts = residual_groups(targets)
    target = LogPosterior(free, sigmas, groups, counts, prior, float(prior_sd), engine)
    rng = np.random.default_rng(seed)
    start = _start(target, w_best, covariance, n_walkers, rng)
    started = time.perf_counter()
    pool = None
    if workers > 1:
        pool = get_context("spawn").Pool(workers, initializer=init_worker, initargs=(os.getpid(), spec))
    try:
        sampler = emcee.EnsembleSampler(n_walkers, k, target, pool=pool,
                                        moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)])
        sampler.random_state = np.random.RandomState(seed).get_state()
        state: Any = start
        done = 0
        while done < steps:
            block = min(BLOCK, steps - done)
            state = sampler.run_mcmc(state, block, progress=False)
            done += block
            if advance is not None:
                advance(block)
            diagnosis = _diagnose(free, sampler.get_chain(), k) if on_block is not None or done >= 3 * BLOCK // 2 \
                else None
            if on_block is not None and diagnosis is not None:
                on_block(done, diagnosis)
            if done >= 3 * BLOCK // 2 and diagnosis is not None and diagnosis.mixed:
                break
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    chain_w = sampler.get_chain()
    posterior = _diagnose(free, chain_w, k, sampler.get_log_prob())
    posterior.settings = {"sampler": f"emcee {emcee.__version__} EnsembleSampler, 0.8 DEMove + 0.2 DESnookerMove",
                          "walkers": n_walkers, "steps": int(chain_w.shape[0]), "max_steps": steps, "prior": prior,
                          **({"prior_sd_log": float(prior_sd)} if prior == "lognormal" else {}),
                          "noise": "given" if not counts.size else
                          "estimated levels integrated out (prior 1/level); given ones as given",
                          "seed": seed, "workers": workers,
                          "acceptance": float(np.mean(sampler.acceptance_fraction)),
                          "wall_time_s": time.perf_counter() - started}
    return posterior


def _start(target: LogPosterior, w: np.ndarray, cov: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """The walkers' start: draws of N(w, cov) of finite density (the covariance shrunk where it is not
    determined or the draws leave the bounds)."""
    k = len(w)
    cov = np.where(np.isfinite(cov), cov, 0.0)
    cov = cov + np.diag(np.where(np.diag(cov) > 0, 0.0, 1e-6))
    out = np.empty((n, k))
    filled = 0
    for _ in range(100):
        draws = rng.multivariate_normal(w, cov, size=n)
        for d in draws:
            if filled < n and math.isfinite(target.log_prior(d)) and math.isfinite(target(d)):
                out[filled] = d
                filled += 1
        if filled == n:
            return out
        cov = cov / 4
    raise OptionError("posterior sampling: no start for the walkers of finite density near the best fit")


def _diagnose(free: list[FreeParameter], chain_w: np.ndarray, k: int, log_prob: np.ndarray | None = None
              ) -> Posterior:
    """The posterior of a chain in the scaled variables: burn-in the first third, values, statistics."""
    burn = chain_w.shape[0] // 3
    values = np.empty_like(chain_w)
    for i, f in enumerate(free):
        values[:, :, i] = f.start * np.exp(chain_w[:, :, i]) if f.log else f.start + f.scale * chain_w[:, :, i]
    kept = chain_w[burn:]
    tau = ensemble_tau(kept)
    r_hat = split_r_hat(kept)
    bulk, tail = bulk_tail_ess(kept)
    flat = values[burn:].reshape(-1, k)
    stats = {}
    for i, f in enumerate(free):
        lo, med, hi = np.quantile(flat[:, i], [0.025, 0.5, 0.975])
        stats[f.key] = {"mean": float(flat[:, i].mean()), "median": float(med), "ci95": [float(lo), float(hi)],
                        "r_hat": float(r_hat[i]), "ess": float(flat.shape[0] / tau[i]),
                        "ess_bulk": float(bulk[i]), "ess_tail": float(tail[i])}
    return Posterior([f.key for f in free], values, log_prob if log_prob is not None else np.empty((0, 0)), burn, tau,
                     stats)


def posterior_of_fit(engine: Engine, spec: EngineSpec, setup: Any, estimate: Any, covar: Any, *, seed: int,
                     workers: int, progress: bool, options: dict[str, Any]) -> Posterior:
    """:func:`sample_posterior` at a finished fit (its setup, estimate and Gauss-Newton statistics)."""
    from ..progress import Progress

    steps = int(options.get("steps", SAMPLE_STEPS))
    se = np.where(np.isfinite(covar.se), covar.se, 1e-3)
    corr = np.where(np.isfinite(covar.correlation), covar.correlation, 0.0)
    np.fill_diagonal(corr, 1.0)
    walkers = options.get("walkers")
    meter = None
    if progress:
        meter = Progress(steps, "posterior", unit="step", at_most=True)
        meter.stream.write(start_line(walkers or max(WALKERS, 4 * len(setup.free)), steps) + "\n")
        meter.stream.flush()

    def block(done: int, diagnosis: Posterior) -> None:
        assert meter is not None
        meter.status = block_status(diagnosis, done)
        meter.advance(done - meter.done)
        meter.note(meter.status)  # a line that stays, after each block

    try:
        return sample_posterior(engine, spec, setup.free, [e.targets for e in setup.experiments], estimate.reported,
                                estimate.best.w, corr * np.outer(se, se), walkers=walkers,
                                steps=steps, prior=options.get("prior", "uniform"),
                                prior_sd=options.get("prior_sd", 1.0), seed=seed, workers=workers,
                                on_block=None if meter is None else block)
    finally:
        if meter is not None:
            meter.close()


def start_line(walkers: int, steps: int) -> str:
    """What the sampling meter says first: how the chain runs and when it stops."""
    return (f"posterior: {walkers} walkers, at most {steps} steps in blocks of {BLOCK}; stops once every split R-hat "
            f"< {R_HAT_LIMIT}, every ESS >= {ESS_MIN} and the kept chain >= {MIN_TAUS} autocorrelation times "
            f"(checked from {3 * BLOCK // 2} steps on); the time left is to the most")


def block_status(diagnosis: Posterior, done: int) -> str:
    """The chain's diagnostics after a block against the stopping rule's targets: the largest R-hat, the least
    ESS and the kept chain's length in autocorrelation times."""
    stats = diagnosis.stats.values()
    r_hat = max((s["r_hat"] for s in stats), default=math.nan)
    ess = min((s["ess"] for s in stats), default=math.nan)
    longest = float(np.max(diagnosis.tau, initial=0.0))
    kept = diagnosis.chain.shape[0] - diagnosis.burn
    taus = kept / longest if longest > 0 else math.inf
    state = "mixed" if diagnosis.mixed and done >= 3 * BLOCK // 2 else "not mixed"
    return (f"R-hat {r_hat:.4f} (< {R_HAT_LIMIT})  ESS {ess:.0f} (>= {ESS_MIN})  {taus:.0f} tau (>= {MIN_TAUS}): "
            f"{state}")


#: The keys of ``fit(..., sampling=...)``.
SAMPLING_OPTIONS = ("walkers", "steps", "prior", "prior_sd")


def check_options(options: dict[str, Any], free: Sequence[FreeParameter]) -> None:
    """Refuse an unknown or bad key of ``fit``'s ``sampling`` (OptionError naming it)."""
    for key in options:
        if key not in SAMPLING_OPTIONS:
            raise OptionError(f"sampling option {key!r}: unknown; choose from {', '.join(SAMPLING_OPTIONS)}")
    check_sampling(options.get("prior", "uniform"), options.get("prior_sd", 1.0), options.get("walkers"),
                   options.get("steps", SAMPLE_STEPS), free)
