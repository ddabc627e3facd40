"""Multi-start: the start points of a Latin hypercube, and the solves they start, here or in worker processes.

Start 1 is the parameter file's values; starts 2 to N are a Latin hypercube of N - 1 points over the
free parameters' bounds (uniform in the scaled variables: in log scale for positive parameters), drawn
from one seeded generator, so the points, and so the results, are the same whatever the number of
workers. Worker processes are spawned (no CasADi state is forked); each builds its own optimiser from
the fit's :class:`~kneedae.fitting.engines.EngineSpec` (the same code and compiled libraries as this
process) and the results come back ordered by start. Threads would not help: CasADi holds the GIL
through a compiled call (measured: a thread counting in Python makes no progress during one).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from typing import Any

import numpy as np

from ..errors import FitError
from ..workers import end_with_parent
from .engines import Engine, EngineSpec, Solve
from .free import FreeParameter


def latin_hypercube(n: int, k: int, seed: int) -> np.ndarray:
    """``n`` points of a Latin hypercube in [0, 1)^k: each of the n equal strata of every coordinate
    holds exactly one point, at a uniform position inside it.

    Parameters
    ----------
    n, k : int
        Points and dimensions.
    seed : int
        Seed of :class:`scipy.stats.qmc.LatinHypercube` (through :func:`numpy.random.default_rng`).

    Returns
    -------
    (n, k) numpy.ndarray
    """
    from scipy.stats import qmc  # imported by a multi-start fit, not by kneedae

    return qmc.LatinHypercube(d=k, seed=np.random.default_rng(seed)).random(n)


def start_points(free: list[FreeParameter], n: int, seed: int) -> np.ndarray:
    """The scaled start points of ``n`` starts: the start values, then a Latin hypercube over the bounds."""
    lower = np.array([f.scaled_bounds[0] for f in free])
    upper = np.array([f.scaled_bounds[1] for f in free])
    points = np.zeros((n, len(free)))
    points[1:] = lower + latin_hypercube(n - 1, len(free), seed) * (upper - lower)
    return points


# --- running solves ------------------------------------------------------------------------------

_ENGINE: Engine | None = None


def init_worker(parent: int, spec: EngineSpec) -> None:
    """Set up a worker process of a fit (its starts, profiles or posterior walkers): Ctrl-C is the parent's
    to handle, end with the parent, build the optimiser (:func:`worker_engine`)."""
    global _ENGINE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent)
    _ENGINE = spec.build()


def worker_engine() -> Engine:
    """The optimiser :func:`init_worker` built in this worker process."""
    assert _ENGINE is not None, "not a fit's worker process"
    return _ENGINE


def _in_worker(task: Callable[..., Any], args: tuple[Any, ...], deadline_epoch: float) -> Any:
    return task(worker_engine(), *args, time.perf_counter() + (deadline_epoch - time.time()))


def solve_task(engine: Engine, w0: np.ndarray, sigmas: list[np.ndarray], fixed: np.ndarray | None,
               deadline: float) -> Solve:
    """One solve (a module-level function, so that worker processes can run it)."""
    return engine.solve(w0, sigmas, deadline, fixed)


class Runner:
    """Runs tasks ``task(engine, *args, deadline)`` in this process (``workers == 1``) or in a pool.

    Parameters
    ----------
    engine : Engine
        This process's optimiser.
    spec : EngineSpec
        What builds the workers' own.
    workers : int
        Processes; 1 runs everything here.
    """

    def __init__(self, engine: Engine, spec: EngineSpec, workers: int):
        self.engine, self.spec, self.workers = engine, spec, workers
        self._pool: ProcessPoolExecutor | None = None

    def map(self, task: Callable[..., Any], jobs: Sequence[tuple[Any, ...]], deadline: float,
            done: Callable[[], None] | None = None) -> list[Any]:
        """``task`` on every job, results in the order of ``jobs``; ``done`` is called after each."""
        if self.workers == 1 or len(jobs) == 1:
            out = []
            for args in jobs:
                out.append(task(self.engine, *args, deadline))
                if done is not None:
                    done()
            return out
        epoch = time.time() + (deadline - time.perf_counter())
        futures = [self._executor().submit(_in_worker, task, args, epoch) for args in jobs]
        results = []
        try:
            for fut in futures:
                results.append(fut.result())
                if done is not None:
                    done()
        except BrokenProcessPool as err:
            raise FitError(f"a worker process of the fit ended unexpectedly ({err or 'no detail'}); a script that "
                           "asks for workers must call the fit under `if __name__ == \"__main__\":`, which the "
                           "spawned workers do not run", "worker failed") from None
        return results

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                             initializer=init_worker, initargs=(os.getpid(), self.spec))
        return self._pool

    def close(self) -> None:
        """Shut the workers down (cancelling what is queued)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
