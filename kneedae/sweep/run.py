"""The driver of a sweep: prepare the output folder, keep the executor busy, save each chunk as it
finishes, then assemble ``cases.csv`` and the sensitivity summary (:func:`run_sweep`)."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SweepAborted, SweepError, SweepInterrupted, option, run_again_with
from ..progress import Progress
from ..schema import MAX_WORKERS
from ..style import check_format
from ..text import count
from . import store
from .cases import ChunkResult, make_job
from .executors import DaskCluster, Executor, InProcess, LocalProcesses
from .regression import Sensitivity, regressors, sensitivity_of, sensitivity_outputs
from .sobol import SobolResult, analyse, sobol_outputs_of
from .spec import SweepSpec, as_spec

LOG = logging.getLogger("kneedae")


class SweepTerminated(SweepInterrupted):
    """SIGTERM during a sweep, which stops as for Ctrl-C (its finished chunks saved); the command exits
    with 143."""


class _Terminate(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that the sweep stops wherever Ctrl-C would stop it."""


@dataclass
class SweepResult:
    """What a finished sweep did.

    Attributes
    ----------
    out_dir : Path
    n_cases, n_chunks, resumed_chunks : int
        Cases and chunks in all, and chunks a resume found already done.
    status : Counter
        Cases by status (``complete``, ``suspect``, ``failed``).
    causes : Counter
        Failed cases by cause.
    wall_time : float
        Seconds, this run.
    executor : str
        Where the chunks ran.
    files : list of Path
        Files written (cases.csv, sensitivity.csv and .png).
    sensitivity : Sensitivity or None
        For a spec with ``[sample]`` and enough complete cases.
    sobol : SobolResult or None
        For a spec with ``[sample] design = "sobol"``.
    note : str
        Why no sensitivity summary was made, if none was.
    """

    out_dir: Path
    n_cases: int
    n_chunks: int
    resumed_chunks: int
    status: Counter
    causes: Counter
    wall_time: float
    executor: str
    files: list[Path]
    sensitivity: Sensitivity | None = None
    note: str = ""
    sobol: SobolResult | None = None

    @property
    def invalid(self) -> int:
        """Cases whose values are invalid together (cause ``parameter``): a mistake in the spec's ranges."""
        return self.causes.get("parameter", 0)

    @property
    def unexpected(self) -> int:
        """Cases that raised an unexpected exception (cause ``exception``): a bug to report."""
        return self.causes.get("exception", 0)

    def report(self) -> str:
        """The end-of-run summary: counts, failures by cause, wall time, files, the sensitivity table.

        Returns
        -------
        str
            Several lines.
        """
        ran = self.n_chunks - self.resumed_chunks
        where = self.executor if self.executor.startswith("in ") else f"on {self.executor}"  # "in this process"
        lines = [f"sweep: {count(self.n_cases, 'case')} in {count(self.n_chunks, 'chunk')} ({ran} run now, "
                 f"{self.resumed_chunks} resumed) {where}, wall time {self.wall_time:.1f} s"]
        failed = sum(self.causes.values())
        by_cause = ", ".join(f"{c} {k}" for c, k in sorted(self.causes.items(), key=lambda x: (-x[1], x[0])))
        suspect = self.status.get("suspect", 0)
        lines.append(f"complete {self.status.get('complete', 0)}, " + (f"suspect {suspect}, " if suspect else "")
                     + f"failed {failed}" + (f" ({by_cause})" if failed else ""))
        if self.sobol is not None:
            lines.append(self.sobol.table())
        elif self.sensitivity is not None:
            lines.append(self.sensitivity.table())
        elif self.note:
            lines.append(self.note)
        lines.append(f"wrote {', '.join(str(f) for f in self.files)}")
        return "\n".join(lines)


def default_workers() -> int:
    """The cores this process may use.

    Returns
    -------
    int
    """
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def run_sweep(
    spec: SweepSpec | str | Path | Mapping[str, Any],
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | Any | None = None,
    resume: bool = False,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
    fmt: str = "png",
    plots: bool = True,
) -> SweepResult:
    """Run every case of a spec, in chunks, and write the output folder (see :mod:`kneedae.sweep`).

    Parameters
    ----------
    spec : SweepSpec, path or mapping
        A parsed spec, a spec file, or the tables and keys of one as a mapping (``{"sample": {"body.mass":
        {"dist": "normal", "mean": 70.0, "sd": 10.0}, "n": 8, "seed": 1}}``), whose TOML is written as
        ``spec.toml``.
    out_dir : path
        Output folder; created if missing.
    workers : int, optional
        Local worker processes; default: the cores this process may use. 1 runs the chunks in this
        process. Ignored with ``scheduler``.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://HOST:PORT``) or a connected ``Client``: the chunks go to its
        workers, which need kneedae installed. Needs the ``dask`` extra.
    resume : bool, default False
        Continue a sweep in ``out_dir``: skip its finished chunks. The spec must be the one that started
        it (its digest is checked). Without it, a folder that holds a sweep is refused.
    progress : bool, default True
        Show the progress meter on stderr.
    on_chunk : callable, optional
        Called with each chunk's index once it is saved (a hook for tests and front ends).
    fmt : {"png", "svg", "pdf"}, default "png"
        The format of ``sensitivity.png`` (the name stays, the suffix changes).
    plots : bool, default True
        Draw ``sensitivity.png``; without it only the tables are written (and a figure left in ``out`` by an
        earlier run is removed).

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepError
        Bad spec, output folder in the way, dask missing, scheduler unreachable.
    SweepInterrupted
        Ctrl-C, or SIGTERM (a :class:`SweepTerminated`; only when called in the main thread): the workers
        are stopped, the finished chunks are saved; run again with ``resume=True``.
    SweepAborted
        A chunk failed outside its cases (e.g. a worker died), or a file could not be written (a full
        disk; the message names it); the finished chunks are saved.
    """
    spec = as_spec(spec)
    out = Path(out_dir)
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise SweepError(f"{option('workers', workers)}: must be from 1 to {MAX_WORKERS}")
    check_format(fmt)  # before any case runs
    with _stop_signals() as signals:
        try:
            return _run(spec, out, workers, scheduler, resume, progress, on_chunk, signals, fmt, plots)
        except KeyboardInterrupt as err:
            raise _interrupted(spec, out, isinstance(err, _Terminate)) from None


def _run(spec: SweepSpec, out: Path, workers: int | None, scheduler: str | Any | None, resume: bool,
         progress: bool, on_chunk: Callable[[int], None] | None, signals: _Signals, fmt: str,
         plots: bool = True) -> SweepResult:
    # The cluster is reached before the folder is made: an unreachable one leaves nothing behind.
    executor: Executor | None = DaskCluster(scheduler) if scheduler is not None else None
    start = time.perf_counter()
    try:
        done = store.prepare(spec, out, resume)
    except BaseException:
        if executor is not None:
            executor.close()
        raise
    todo = [k for k in range(spec.n_chunks) if k not in done]
    try:  # started: an OSError (a full disk) stops the sweep, its finished chunks kept for --resume
        if executor is None:
            n = min(workers or default_workers(), max(len(todo), 1))
            executor = InProcess() if n == 1 else LocalProcesses(n)
        skipped = sum(len(spec.chunk_range(k)) for k in done)
        bar = Progress(spec.n_cases, "sweep", unit="case", done=skipped) if progress else None
        try:
            _save_all(spec, out, executor, todo, bar, on_chunk, signals)
        finally:
            if bar is not None:
                bar.close()
        return _finish(spec, out, len(done), time.perf_counter() - start, executor.label, fmt, plots)
    except OSError as err:
        raise SweepAborted(f"{store.describe(err)}; the sweep stopped, its finished chunks are saved in {out}: "
                           f"{run_again_with(option('resume', True))} once that is fixed") from None


class _Signals:
    """Ctrl-C and SIGTERM while a sweep runs: raised in the main thread as KeyboardInterrupt (SIGTERM as
    :class:`_Terminate`), but held while a chunk is being saved, so that a stop never leaves a half-saved
    chunk to redo. A second SIGTERM ends the process at once (its workers with it)."""

    def __init__(self) -> None:
        self.holding = False
        self.held: type[KeyboardInterrupt] | None = None

    def stop(self, signum: int, frame: Any) -> None:
        if signum == signal.SIGTERM:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        stop = _Terminate if signum == signal.SIGTERM else KeyboardInterrupt
        if self.holding:
            self.held = stop
            return
        raise stop

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """Hold the signals till the block ends, then raise the one that came."""
        self.holding = True
        try:
            yield
        finally:
            self.holding = False
        if self.held is not None:
            raise self.held


@contextlib.contextmanager
def _stop_signals() -> Iterator[_Signals]:
    """Handle Ctrl-C and SIGTERM as :class:`_Signals` while the block runs, where they have their default
    handlers (a program's own are left alone), and only in the main thread (no other takes signals)."""
    signals = _Signals()
    if threading.current_thread() is not threading.main_thread():
        yield signals
        return
    defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
    previous = {sig: signal.getsignal(sig) for sig in defaults}
    for sig, handler in defaults.items():
        if previous[sig] is handler:
            signal.signal(sig, signals.stop)
    try:
        yield signals
    finally:
        for sig, handler in previous.items():
            if handler is not None:
                signal.signal(sig, handler)


def _interrupted(spec: SweepSpec, out: Path, terminated: bool) -> SweepInterrupted:
    """What to say when Ctrl-C or SIGTERM stopped the sweep: the chunks saved, how to go on."""
    try:
        saved = len(store.saved_chunks(spec, out))
    except OSError:
        saved = 0
    said = f"{saved} of {spec.n_chunks} chunks are saved in {out}; {run_again_with(option('resume', True))} to finish"
    return SweepTerminated(f"terminated (SIGTERM): {said}") if terminated else SweepInterrupted(f"interrupted: {said}")


def _save_all(spec: SweepSpec, out: Path, executor: Executor, todo: Sequence[int], bar: Progress | None,
              on_chunk: Callable[[int], None] | None, signals: _Signals) -> None:
    """Run the chunks ``todo`` and save each as it finishes; on any error stop the rest and close."""
    said: set[str] = set()
    try:
        for result in _drive(executor, spec, todo):
            with signals.hold():
                store.save_chunk(spec, out, result)
            for line in result.warnings:  # the workers' (each has its own): said once for the sweep
                if line not in said:
                    said.add(line)
                    LOG.warning("%s", line)
            if bar is not None:
                bar.advance(len(result.rows))
            if on_chunk is not None:
                on_chunk(result.index)
    except BaseException:
        executor.close(abort=True)
        raise
    executor.close()


def _drive(executor: Executor, spec: SweepSpec, todo: Sequence[int]) -> Iterator[ChunkResult]:
    """Keep ``executor.slots`` chunks submitted; yield results as they finish (in any order)."""
    pending = iter(todo)
    inflight: dict[Any, int] = {}

    def fill() -> None:
        while len(inflight) < executor.slots:
            index = next(pending, None)
            if index is None:
                return
            inflight[executor.submit(make_job(spec, index))] = index

    fill()
    while inflight:
        for fut in executor.wait(inflight):
            index = inflight.pop(fut)
            try:
                result = fut.result()
            except KeyboardInterrupt:
                raise
            except Exception as err:
                raise SweepAborted(f"chunk {index} failed on its worker ({type(err).__name__}: "
                                   f"{' '.join(str(err).split())}); the finished chunks are saved, run again "
                                   f"with {option('resume', True)}") from None
            yield result
        fill()


def _finish(spec: SweepSpec, out: Path, resumed: int, wall: float, label: str, fmt: str = "png",
            plots: bool = True) -> SweepResult:
    """Assemble cases.csv from the chunks and, for a Monte Carlo, the sensitivity summary (for a Sobol
    design, the Sobol indices)."""
    if spec.design == "sobol":
        return _finish_sobol(spec, out, resumed, wall, label, fmt, plots)
    inputs, outputs = (regressors(spec), sensitivity_outputs(spec)) if spec.samples else ([], [])
    tally = store.assemble(spec, out, keep=inputs + outputs)
    files = [out / "cases.csv"]
    sens, note = None, ""
    if spec.samples:
        x, y = np.hsplit(tally.values, [len(inputs)])
        try:
            sens = sensitivity_of(x, y, inputs, outputs)
        except ValueError as err:
            note = f"sensitivity: not computed ({err})"
        if sens is not None:
            files += sens.save(out, fmt, spec.base, plots)
    return SweepResult(out, spec.n_cases, spec.n_chunks, resumed, tally.status, tally.causes, wall, label, files,
                       sens, note)


def _finish_sobol(spec: SweepSpec, out: Path, resumed: int, wall: float, label: str, fmt: str,
                  plots: bool) -> SweepResult:
    """cases.csv, then the Sobol indices of every metric over the cases in order (NaN where one did not
    complete) and, with ``[sobol] outputs``, along the trajectories."""
    metrics = sobol_outputs_of(spec)
    tally = store.assemble(spec, out, keep=["case", *metrics])
    y = np.full((spec.n_cases, len(metrics)), np.nan)
    y[tally.values[:, 0].astype(int)] = tally.values[:, 1:]
    found = analyse(spec, out, y, metrics)
    files = [out / "cases.csv", *found.save(out, fmt, spec.base, plots)]
    return SweepResult(out, spec.n_cases, spec.n_chunks, resumed, tally.status, tally.causes, wall, label, files,
                       None, "", found)
