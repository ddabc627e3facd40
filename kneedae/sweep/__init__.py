"""Parameter sweeps and Monte Carlo studies: many cases, in chunks, locally or on a Dask cluster.

Analysis layer: uses the public API (:func:`~kneedae.api.load_parameters`, :func:`~kneedae.api.get_model`,
:func:`~kneedae.api.make_solver`) and never the command line. A sweep is described by a TOML *spec*::

    base = "paper"                  # a preset name, or a parameter file (relative to the spec)
    set = { "simulation.t_end" = 0.2 }   # overrides applied to the base before any case
    method = "generalized-alpha"    # any of kneedae.METHODS (default: kneedae.api.DEFAULT_METHOD)
    chunk = 100                     # cases per chunk: the unit of work, of saving and of resuming
    trajectories = false            # true: also save every case's trajectory, one .npz per chunk

    [solver]                        # keyword options of make_solver(method, ...), e.g. dt = 5e-5
    [grid]                          # keys -> lists of values; the Cartesian product, last key fastest
    "friction.mu" = [0.0, 0.01, 0.02]

    [sample]                        # n seeded draws; each key -> a distribution
    n = 1000
    seed = 1
    "ligaments.MC.stiffness" = { dist = "lognormal", mean = 1.5e7, sd = 3e6, lower = 5e6 }

Cases. Without ``[sample]`` the cases are the grid points. With it, they are every grid point crossed with
the same ``n`` draws (common random numbers: grid points are compared on the same population): case
``i`` is grid point ``i // n`` with draw ``i % n``. Without ``[grid]`` they are the ``n`` draws alone.
The draws are made once, up front, from ``numpy.random.default_rng(seed)``: one uniform number per case
and sampled key (columns in spec order), mapped through the inverse of the (truncated) distribution
function. So a case's values depend on the spec only, never on chunking, the executor or the workers.

Distributions (``lower``/``upper`` truncate; the draw is from the distribution conditioned on the bounds):

- ``normal``: ``mean``, ``sd`` (> 0); optional ``lower``, ``upper``;
- ``lognormal``: ``mean`` (> 0) and ``sd`` (> 0) *of the value itself* (not of its log); optional bounds;
- ``uniform``: ``lower`` < ``upper``, both required.

Output folder: ``cases.csv`` (one row per case, in case order: ``case``, the grid and sampled values, the
metrics of :func:`~kneedae.sweep.cases.metric_columns`, ``status``, ``cause``, ``detail``),
``chunks/chunk_NNNNN.csv`` (each written atomically when its chunk finishes, then its SHA-256 in
``chunks/chunk_NNNNN.sha256``; ``cases.csv`` is assembled from the chunks that match theirs, and resume
redoes any other),
``trajectories/chunk_NNNNN.npz`` when asked, ``spec.toml`` (a copy) and ``sweep.json`` (the spec's digest,
checked by ``resume``), and for a Monte Carlo ``sensitivity.csv`` and ``sensitivity.png``.

Bounds (:mod:`~kneedae.sweep.spec`'s ``MAX_*``), checked before any work: a spec file of 1 MiB, 1e7 cases,
1e7 draws and 5e7 drawn numbers, 1e5 cases a chunk, 1e5 chunks. Local workers end with the process that
runs the sweep, however it ends; SIGTERM stops a sweep as Ctrl-C does (:class:`SweepTerminated`).

A case that fails is a row, never a crashed sweep: ``status`` is ``complete``, ``suspect`` (it reached
its end but failed the solver's self-check, cause ``self-check``) or ``failed``; ``cause`` is
the cause of the run's :class:`~kneedae.Termination` (``lift-off``, ``domain``, ``newton``, ``idas``, ``non-finite``),
``parameter`` for a case whose values are invalid together (:class:`~kneedae.ParameterError`, e.g. a sampled
pulse shorter than 10 steps; a value invalid on its own, even one draw, is a spec error), or ``exception`` for
anything unexpected (a bug: counted and reported, see :attr:`SweepResult.unexpected`). A failed run's
metrics are those of the part it computed, up to ``t_end`` (the time reached); a case with invalid
parameters has ``nan`` metrics.

Modules, one concept each: :mod:`~kneedae.sweep.spec` (the spec, its validation, its cases),
:mod:`~kneedae.sweep.sampling` (distributions and the seeded draws), :mod:`~kneedae.sweep.cases` (a
chunk's cases, as a worker runs them), :mod:`~kneedae.sweep.executors` (this process, local processes,
Dask), :mod:`~kneedae.sweep.store` (the output folder), :mod:`~kneedae.sweep.regression` (the
sensitivity summary) and :mod:`~kneedae.sweep.run` (the driver, :func:`run_sweep`).
"""

from ..errors import SpecError, SweepAborted, SweepError, SweepInterrupted
from .cases import ChunkJob, ChunkResult, make_job, metric_columns, metric_columns_of, metrics, run_case, run_chunk
from .executors import INSTALL_DASK, DaskCluster, Executor, InProcess, LocalProcesses
from .regression import (
    Sensitivity,
    plot_sensitivity,
    regressors,
    sensitivity,
    sensitivity_of,
    sensitivity_outputs,
    standardised_regression,
)
from .run import SweepResult, SweepTerminated, default_workers, run_sweep
from .sampling import BOUNDS, DISTRIBUTIONS, Distribution, draw, parse_distribution
from .spec import DEFAULT_CHUNK, FORMAT, SPEC_KEYS, SweepSpec, load_spec, parse_spec
from .store import (
    Tally,
    assemble,
    chunk_path,
    columns,
    format_rows,
    prepare,
    read_cases,
    record_path,
    save_chunk,
    saved_chunks,
    trajectory_path,
    write_atomic,
)

__all__ = [
    "BOUNDS",
    "DEFAULT_CHUNK",
    "DISTRIBUTIONS",
    "FORMAT",
    "INSTALL_DASK",
    "SPEC_KEYS",
    "ChunkJob",
    "ChunkResult",
    "DaskCluster",
    "Distribution",
    "Executor",
    "InProcess",
    "LocalProcesses",
    "Sensitivity",
    "SpecError",
    "SweepAborted",
    "SweepError",
    "SweepInterrupted",
    "SweepResult",
    "SweepTerminated",
    "SweepSpec",
    "Tally",
    "assemble",
    "chunk_path",
    "columns",
    "default_workers",
    "draw",
    "format_rows",
    "load_spec",
    "make_job",
    "metric_columns",
    "metric_columns_of",
    "metrics",
    "parse_distribution",
    "parse_spec",
    "plot_sensitivity",
    "prepare",
    "read_cases",
    "record_path",
    "regressors",
    "run_case",
    "run_chunk",
    "run_sweep",
    "save_chunk",
    "saved_chunks",
    "sensitivity",
    "sensitivity_of",
    "sensitivity_outputs",
    "standardised_regression",
    "trajectory_path",
    "write_atomic",
]
