"""Where the chunks run: this process, a pool of local processes, or the workers of a Dask cluster.

Every executor has the one interface :class:`Executor`: the driver keeps ``slots`` chunks submitted,
waits for any to finish, and closes the executor at the end (``abort`` on an interrupt or a failure).
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor
from concurrent.futures import wait as cf_wait
from multiprocessing import get_context
from typing import Any, Protocol

from ..errors import SweepError, option
from ..workers import end_with_parent
from .cases import ChunkJob, ChunkResult, run_chunk

INSTALL_DASK = "pip install '.[dask]' in a copy of kneedae (or pip install 'dask[distributed]')"


class Executor(Protocol):
    """Runs chunk jobs and hands back futures of their :class:`~kneedae.sweep.cases.ChunkResult`.

    Attributes
    ----------
    slots : int
        Jobs worth keeping submitted at once (enough that no worker idles between chunks).
    label : str
        Where the chunks run, for the report.
    """

    slots: int
    label: str

    def submit(self, job: ChunkJob) -> Any:
        """Start ``job``.

        Parameters
        ----------
        job : ChunkJob
            A chunk's cases, as plain data.

        Returns
        -------
        future
            Its ``result()`` is the job's ChunkResult, or raises what the chunk raised outside its cases.
        """

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        """Block until one of ``futures`` at least is done.

        Parameters
        ----------
        futures : iterable of future
            Futures this executor's :meth:`submit` gave.

        Returns
        -------
        set of future
            Those done (at least one).
        """

    def close(self, abort: bool = False) -> None:
        """Release the workers.

        Parameters
        ----------
        abort : bool, default False
            Also drop the jobs not yet finished (an interrupt, a failed chunk): their results are lost.
        """


class InProcess:
    """Runs each job when it is submitted, in this process (``workers = 1``).

    The methods are those of :class:`Executor`.
    """

    slots = 1
    label = "in this process"

    def submit(self, job: ChunkJob) -> Future:
        """Run ``job`` now; a future that is already done."""
        fut: Future = Future()
        fut.set_result(run_chunk(job))
        return fut

    def wait(self, futures: Iterable[Future]) -> set[Future]:
        """Every future: they are all done."""
        return set(futures)

    def close(self, abort: bool = False) -> None:
        """Nothing to release."""


class _Collected(logging.Handler):
    """A worker's kneedae warnings (no C compiler, say), handed back with its next chunk's result, so that
    the sweep says each once rather than once per worker process."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


_COLLECTED = _Collected()


def _init_worker(parent: int) -> None:
    """Set up a worker process of the sweep whose process is ``parent``."""
    # Ctrl-C reaches the whole process group; the parent decides what stops, the workers just get killed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent)
    log = logging.getLogger("kneedae")
    log.addHandler(_COLLECTED)
    log.propagate = False


def _run_in_worker(job: ChunkJob) -> ChunkResult:
    result = run_chunk(job)
    result.warnings, _COLLECTED.lines = _COLLECTED.lines, []
    return result


class LocalProcesses:
    """A pool of ``workers`` processes (spawned: no CasADi state is forked); an :class:`Executor`.

    Each worker ends when this process does, for whatever reason (on Linux by a parent-death signal,
    elsewhere within :data:`WATCH_PERIOD`), and hands its warnings back with its results.

    Parameters
    ----------
    workers : int
    """

    def __init__(self, workers: int):
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                        initializer=_init_worker, initargs=(os.getpid(),))
        self.slots = 2 * workers  # one queued per worker, so none idles between chunks
        self.label = f"{workers} local worker processes"

    def submit(self, job: ChunkJob) -> Future:
        """Queue ``job`` on the pool."""
        return self.pool.submit(_run_in_worker, job)

    def wait(self, futures: Iterable[Future]) -> set[Future]:
        """The futures done once the first is."""
        return cf_wait(futures, return_when=FIRST_COMPLETED).done

    def close(self, abort: bool = False) -> None:
        """Shut the pool down; ``abort`` cancels the queue and stops the chunks in flight (they are lost)."""
        if abort:
            terminate = getattr(self.pool, "terminate_workers", None)  # Python >= 3.14
            if terminate is not None:
                terminate()
            else:
                procs = list((getattr(self.pool, "_processes", None) or {}).values())  # before shutdown clears it
                self.pool.shutdown(wait=False, cancel_futures=True)
                for proc in procs:
                    proc.terminate()
        self.pool.shutdown(wait=True)


class DaskCluster:
    """The workers of a running ``dask.distributed`` scheduler; an :class:`Executor`.

    Parameters
    ----------
    address : str or distributed.Client
        ``tcp://HOST:PORT``, or a connected client (left open by :meth:`close`).

    Raises
    ------
    SweepError
        ``distributed`` is not installed, or the scheduler cannot be reached.
    """

    def __init__(self, address: str | Any):
        try:
            from distributed import Client
        except ImportError:
            raise SweepError(f"{option('scheduler')} needs dask.distributed, which is not installed: "
                             f"{INSTALL_DASK}") from None
        try:
            self.client = address if isinstance(address, Client) else Client(address, timeout="10s")
        except (OSError, TimeoutError, ValueError) as err:
            raise SweepError(f"cannot reach the Dask scheduler at {address!r}: {' '.join(str(err).split())}") \
                from None
        self.owned = not isinstance(address, Client)
        self.futures: set = set()  # in flight only: a finished chunk's result is dropped once written
        threads = sum(self.client.nthreads().values())
        self.slots = max(4, 2 * threads)
        self.label = f"Dask scheduler {self.client.scheduler.address} ({threads} worker threads at start)"

    def submit(self, job: ChunkJob) -> Any:
        """Send ``job`` to the cluster (``pure=False``: a resubmitted chunk runs again)."""
        fut = self.client.submit(run_chunk, job, pure=False)
        self.futures.add(fut)
        return fut

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        """The futures done once the first is."""
        from distributed import wait

        done = set(wait(list(futures), return_when="FIRST_COMPLETED").done)
        self.futures -= done
        return done

    def close(self, abort: bool = False) -> None:
        """Disconnect (a client passed in stays open); ``abort`` cancels the chunks in flight."""
        if abort:
            self.client.cancel([f for f in self.futures if not f.done()])
        if self.owned:
            self.client.close()
