"""Parameter sweeps and Monte Carlo studies: many cases, in chunks, locally or on a Dask cluster.

Analysis layer: uses the public API (:func:`~kneedae.api.load_parameters`, :func:`~kneedae.api.get_model`,
:func:`~kneedae.api.make_solver`) and never the command line. A sweep is described by a TOML *spec*::

    base = "paper"                  # a preset name, or a parameter file (relative to the spec)
    set = { "simulation.t_end" = 0.2 }   # overrides applied to the base before any case
    method = "newmark"              # newmark | newmark-linearised | idas (default newmark)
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
metrics of :func:`metric_columns`, ``status``, ``cause``, ``detail``), ``chunks/chunk_NNNNN.csv``
(each written atomically when its chunk finishes; ``cases.csv`` is assembled from them),
``trajectories/chunk_NNNNN.npz`` when asked, ``spec.toml`` (a copy) and ``sweep.json`` (the spec's digest,
checked by ``resume``), and for a Monte Carlo ``sensitivity.csv`` and ``sensitivity.png``.

A case that fails is a row, never a crashed sweep: ``status`` is ``complete`` or ``failed``; ``cause`` is
the :class:`~kneedae.SimulationError` cause (``lift-off``, ``domain``, ``newton``, ``idas``, ``non-finite``),
``parameter`` for a case whose values are invalid together (:class:`~kneedae.ParameterError`, e.g. a sampled
pulse shorter than 10 steps; a value invalid on its own, even one draw, is a spec error), or ``exception`` for
anything unexpected (a bug: counted and reported, see :attr:`SweepResult.unexpected`). A failed run's
metrics are those of the part it computed, up to ``t_end`` (the time reached); a case with invalid
parameters has ``nan`` metrics.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor
from concurrent.futures import wait as cf_wait
from dataclasses import dataclass, field
from importlib import resources
from multiprocessing import get_context
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from . import __version__
from .api import METHODS, get_model, load_parameters, make_solver
from .parameters import ParameterError, Parameters, apply_overrides, preset
from .solution import SimulationError, Solution
from .solvers import Solver

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

SPEC_KEYS = ("base", "set", "method", "solver", "chunk", "trajectories", "grid", "sample")
DISTRIBUTIONS = {"normal": ("mean", "sd"), "lognormal": ("mean", "sd"), "uniform": ("lower", "upper")}
BOUNDS = ("lower", "upper")
DEFAULT_CHUNK = 100
#: Bumped when the meaning of a spec or the layout of the output folder changes (part of the digest).
FORMAT = 1
INSTALL_DASK = "pip install 'kneedae[dask]'"


class SweepError(Exception):
    """A sweep cannot start: a bad spec, an output folder in the way, a missing optional dependency.
    ``str(err)`` is one line."""


class SpecError(SweepError):
    """A mistake in the spec file; the message names the key and the value."""

    def __init__(self, source: str, key: str, value: Any, reason: str):
        self.key, self.value, self.reason = key, value, reason
        super().__init__(f"{source}: {key} = {_show(value)}: {reason}")


class SweepAborted(RuntimeError):
    """A sweep stopped before its end for a reason other than the cases' own failures (a lost worker, an
    interrupt); the finished chunks are saved and ``resume`` goes on from them."""


class SweepInterrupted(SweepAborted):
    """Ctrl-C (KeyboardInterrupt) during a sweep."""


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# ------------------------------------------------------------------------------------------------ the spec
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
        """The probability of [lower, upper] under the untruncated distribution."""
        if self.dist == "uniform":
            return 1.0
        return self._cdf(self.upper) - self._cdf(self.lower)

    def transform(self, u: np.ndarray) -> np.ndarray:
        """Values for uniform numbers ``u`` in [0, 1): the inverse distribution function, truncated."""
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
        out: dict[str, Any] = {"dist": self.dist}
        for name in ("mean", "sd", "lower", "upper"):
            value = getattr(self, name)
            if not (math.isnan(value) or math.isinf(value)):
                out[name] = value
        return out


@dataclass
class SweepSpec:
    """A parsed, validated spec. Build it with :func:`load_spec` (a file) or :func:`parse_spec` (a mapping).

    Attributes
    ----------
    base : Parameters
        The base case, ``set`` applied.
    method : str
        Solver name for :func:`~kneedae.make_solver`.
    solver : dict
        Its keyword options.
    chunk : int
        Cases per chunk.
    trajectories : bool
        Whether each case's trajectory is saved.
    grid : dict
        Key -> list of values (normalised as the parameter set stores them).
    samples : list of Distribution
        Sampled keys in spec order.
    n, seed : int
        Draws per grid point and their seed (``n = 0`` without ``[sample]``).
    text : str
        The spec's source, copied into the output folder.
    """

    base: Parameters
    method: str = "newmark"
    solver: dict[str, Any] = field(default_factory=dict)
    chunk: int = DEFAULT_CHUNK
    trajectories: bool = False
    grid: dict[str, list[Any]] = field(default_factory=dict)
    samples: list[Distribution] = field(default_factory=list)
    n: int = 0
    seed: int = 0
    text: str = ""
    _draws: np.ndarray | None = field(default=None, repr=False)

    @property
    def inputs(self) -> list[str]:
        """The keys that vary: grid keys, then sampled keys."""
        return list(self.grid) + [d.key for d in self.samples]

    @property
    def n_grid(self) -> int:
        return math.prod(len(v) for v in self.grid.values())

    @property
    def n_cases(self) -> int:
        return self.n_grid * (self.n if self.samples else 1)

    @property
    def n_chunks(self) -> int:
        return -(-self.n_cases // self.chunk)

    def chunk_range(self, index: int) -> range:
        """The case ids of chunk ``index``."""
        return range(index * self.chunk, min((index + 1) * self.chunk, self.n_cases))

    @property
    def draws(self) -> np.ndarray:
        """The sampled values, (n, number of sampled keys), drawn once from the seed."""
        if self._draws is None:
            rng = np.random.default_rng(self.seed)
            u = rng.random((self.n, len(self.samples))) if self.samples else np.empty((0, 0))
            self._draws = np.column_stack([d.transform(u[:, j]) for j, d in enumerate(self.samples)]) \
                if self.samples else u
        return self._draws

    def case(self, i: int) -> dict[str, Any]:
        """The overrides of case ``i``: its grid point's values and its draw's."""
        per_point = self.n if self.samples else 1
        g, j = divmod(i, per_point)
        out: dict[str, Any] = {}
        for key, values in reversed(self.grid.items()):  # last key varies fastest
            g, k = divmod(g, len(values))
            out[key] = values[k]
        out = dict(reversed(out.items()))
        for col, d in enumerate(self.samples):
            out[d.key] = float(self.draws[j, col])
        return out

    def describe(self) -> dict[str, Any]:
        """Everything that decides the numbers, as plain data (the base resolved to its values)."""
        sample = {"n": self.n, "seed": self.seed, **{d.key: d.describe() for d in self.samples}}
        return {"format": FORMAT, "base": self.base.data, "ligaments": self.base.ligament_names,  # column order
                "method": self.method, "solver": self.solver,
                "chunk": self.chunk, "trajectories": self.trajectories, "grid": self.grid,
                "sample": sample if self.samples else None}

    def digest(self) -> str:
        """SHA-256 of :meth:`describe` and of the drawn values (so a change in the generator shows too)."""
        h = hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode())
        h.update(np.ascontiguousarray(self.draws, dtype="<f8").tobytes())
        return h.hexdigest()


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file; a relative ``base`` file is taken relative to the spec.

    Raises
    ------
    SpecError
        Unreadable file, invalid TOML, an unknown or malformed key, a bad distribution, an unknown
        parameter key or an invalid value: one line naming the key and the value.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise SpecError("sweep spec", "file", str(path), f"cannot read ({err.strerror})") from None
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SpecError("sweep spec", "file", str(path), f"not valid TOML ({err})") from None
    return parse_spec(data, base_dir=path.parent, source=str(path), text=text)


def parse_spec(data: Mapping[str, Any], base_dir: str | Path = ".", source: str = "sweep spec",
               text: str = "") -> SweepSpec:
    """Validate a spec given as a mapping (the parsed TOML); see :func:`load_spec`.

    Parameters
    ----------
    data : mapping
        The spec's tables and keys (module docstring).
    base_dir : path, default "."
        Folder a relative ``base`` file is resolved against.
    source : str, default "sweep spec"
        Name used at the start of error messages (the spec file's path).
    text : str, default ""
        The spec's source text, kept for the output folder.
    """

    def bad(key: str, value: Any, reason: str) -> SpecError:
        return SpecError(source, key, value, reason)

    for key in data:
        if key not in SPEC_KEYS:
            raise bad(key, data[key], f"unknown key; a spec has {', '.join(SPEC_KEYS)}")
    base = _base(data, Path(base_dir), bad, source)

    method = data.get("method", "newmark")
    if method not in METHODS:
        raise bad("method", method, f"unknown method; choose {', '.join(METHODS)}")
    solver = data.get("solver", {})
    if not isinstance(solver, Mapping):
        raise bad("solver", solver, "expected a table of solver options")
    try:  # built once here so that a wrong option is a spec error, not 1e6 failed cases
        make_solver(method, **solver)
    except (TypeError, ValueError) as err:
        raise bad("solver", dict(solver), f"not accepted by method {method!r} ({err})") from None

    chunk = data.get("chunk", DEFAULT_CHUNK)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise bad("chunk", chunk, "expected a whole number >= 1")
    trajectories = data.get("trajectories", False)
    if not isinstance(trajectories, bool):
        raise bad("trajectories", trajectories, "expected true or false")

    grid = _grid(data.get("grid", {}), base, bad)
    samples, n, seed = _sample(data.get("sample"), base, bad)
    both = set(grid) & {d.key for d in samples}
    if both:
        key = sorted(both)[0]
        raise bad(f"sample.{key}", key, "also in [grid]; a key is either gridded or sampled")
    spec = SweepSpec(base=base, method=method, solver=dict(solver), chunk=chunk, trajectories=trajectories,
                     grid=grid, samples=samples, n=n, seed=seed, text=text)
    _check_draws(spec, bad)
    return spec


def _check_draws(spec: SweepSpec, bad) -> None:
    """Each sampled key's smallest and largest draw must be a valid value of that key on its own (the
    checks on a single value are ranges, so the extremes stand for all the draws). A draw that is
    invalid only together with other values (e.g. a pulse shorter than 10 steps) is its case's failure."""
    for col, d in enumerate(spec.samples):
        values = spec.draws[:, col]
        for name, value in (("smallest", float(values.min())), ("largest", float(values.max()))):
            try:
                params = apply_overrides(spec.base, {d.key: value})
                get_model(params).initial_pose(params)
            except ParameterError as err:
                if err.key == d.key:
                    raise bad(f"sample.{d.key}", value, f"{err.reason} (the {name} of the {spec.n} draws); "
                              "bound the distribution to valid values with lower/upper") from None


def _base(data: Mapping[str, Any], base_dir: Path, bad, source: str) -> Parameters:
    name = data.get("base", "paper")
    if not isinstance(name, str) or not name:
        raise bad("base", name, "expected a preset name or a parameter file path")
    overrides = data.get("set", {})
    if not isinstance(overrides, Mapping):
        raise bad("set", overrides, "expected a table of parameter keys and values")
    overrides = _flatten(overrides)
    try:
        if resources.files("kneedae.presets").joinpath(f"{name}.toml").is_file():
            params = apply_overrides(preset(name), overrides)
            get_model(params).initial_pose(params)
        else:
            path = Path(name) if Path(name).is_absolute() else base_dir / name
            if not path.is_file():
                raise bad("base", name, f"no such preset and no parameter file {str(path)!r}")
            params = load_parameters(path, overrides)
    except ParameterError as err:
        if err.key == "--config":  # the file itself: unreadable or not TOML
            raise bad("base", name, err.reason) from None
        raise SweepError(f"{source}: base case: {err}") from None
    return params


def _flatten(table: Mapping[str, Any], prefix: str = "", stop: Callable[[Any], bool] | None = None) -> dict:
    """Dotted keys from nested tables: ``friction.mu = 1`` (TOML nests it) and ``"friction.mu" = 1`` alike.
    ``stop(value)`` ends the descent at a table that is itself a value (a distribution)."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and not (stop and stop(value)):
            out.update(_flatten(value, dotted + ".", stop))
        else:
            out[dotted] = value
    return out


def _check_key(base: Parameters, key: str, value: Any, where: str, bad) -> None:
    if key not in base or isinstance(base[key], dict):
        raise bad(f"{where}.{key}", value, f"unknown parameter key {key!r}")


def _grid(table: Any, base: Parameters, bad) -> dict[str, list[Any]]:
    if not isinstance(table, Mapping):
        raise bad("grid", table, "expected a table of parameter keys and lists of values")
    grid: dict[str, list[Any]] = {}
    for key, values in _flatten(table).items():
        _check_key(base, key, values, "grid", bad)
        if not isinstance(values, list) or not values:
            raise bad(f"grid.{key}", values, "expected a non-empty list of values")
        if isinstance(base[key], list) and values and not isinstance(values[0], list):
            raise bad(f"grid.{key}", values, "expected a list of lists (the parameter is a list)")
        clean = []
        for value in values:
            try:  # each value on its own; a failure of a joint check (its key is another) is the case's
                params = apply_overrides(base, {key: value})
                get_model(params).initial_pose(params)
                clean.append(params[key])
            except ParameterError as err:
                if err.key == key or err.key.startswith(key + "["):
                    raise bad(f"grid.{key}", value, err.reason) from None
                clean.append(value)
        if len({json.dumps(v) for v in clean}) < len(clean):
            raise bad(f"grid.{key}", values, "a value is repeated")
        grid[key] = clean
    return grid


def _sample(table: Any, base: Parameters, bad) -> tuple[list[Distribution], int, int]:
    if table is None:
        return [], 0, 0
    if not isinstance(table, Mapping):
        raise bad("sample", table, "expected a table with n, seed and distributions")
    table = dict(table)
    counts = {}
    for key, least in (("n", 1), ("seed", 0)):
        if key not in table:
            raise bad(f"sample.{key}", None, "missing")
        value = table.pop(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise bad(f"sample.{key}", value, f"expected a whole number >= {least}")
        counts[key] = value
    samples = []
    for key, value in _flatten(table, stop=lambda v: "dist" in v).items():
        _check_key(base, key, value, "sample", bad)
        if not isinstance(value, Mapping):
            raise bad(f"sample.{key}", value, "expected a distribution table, e.g. {dist = \"normal\", mean = .., "
                                              "sd = ..}")
        if isinstance(base[key], (list, str)):
            raise bad(f"sample.{key}", value, f"only number parameters can be sampled (it is {_show(base[key])})")
        samples.append(_distribution(key, value, bad))
    if not samples:
        raise bad("sample", table, "no key to sample; give at least one, e.g. \"friction.mu\" = {dist = ...}")
    return samples, counts["n"], counts["seed"]


def _distribution(key: str, table: Mapping[str, Any], bad) -> Distribution:
    where = f"sample.{key}"
    dist = table.get("dist")
    if dist not in DISTRIBUTIONS:
        raise bad(f"{where}.dist", dist, f"unknown distribution; choose {', '.join(DISTRIBUTIONS)}")
    allowed = set(DISTRIBUTIONS[dist]) | set(BOUNDS) | {"dist"}
    for name in table:
        if name not in allowed:
            raise bad(f"{where}.{name}", table[name], f"not an option of {dist}; it takes "
                      f"{', '.join(DISTRIBUTIONS[dist])}" + (", lower, upper" if dist != "uniform" else ""))
    values: dict[str, float] = {}
    for name in DISTRIBUTIONS[dist] + BOUNDS:
        if name not in table:
            if name in DISTRIBUTIONS[dist]:
                raise bad(f"{where}.{name}", None, f"missing (a {dist} distribution needs "
                          f"{' and '.join(DISTRIBUTIONS[dist])})")
            continue
        value = table[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad(f"{where}.{name}", value, "expected a finite number")
        values[name] = float(value)
    if "sd" in values and values["sd"] <= 0:
        raise bad(f"{where}.sd", values["sd"], "must be positive")
    if dist == "lognormal" and values["mean"] <= 0:
        raise bad(f"{where}.mean", values["mean"], "must be positive (the mean of a lognormal value)")
    lower, upper = values.get("lower", -math.inf), values.get("upper", math.inf)
    if not lower < upper:
        raise bad(f"{where}.lower", lower, f"must be below upper = {upper}")
    d = Distribution(key, dist, values.get("mean", math.nan), values.get("sd", math.nan), lower, upper)
    if d.mass() < 1e-9:  # the inverse distribution function is meaningless there
        raise bad(f"{where}", dict(table), "the bounds hold almost none of the distribution (< 1e-9)")
    return d


# ------------------------------------------------------------------------------------------------ the cases
def metric_columns(ligaments: Sequence[str]) -> list[str]:
    """Metric columns of ``cases.csv``, named after the ``trajectory.csv`` columns they come from."""
    cols = ["peak_contact_force", "t_peak_contact_force"]
    for m in ligaments:
        cols += [f"peak_force_{m}", f"t_peak_force_{m}"]
    return cols + ["min_flexion_deg", "t_min_flexion_deg", "t_end"]


def columns(spec: SweepSpec) -> list[str]:
    """The header of ``cases.csv``."""
    return ["case", *spec.inputs, *metric_columns(spec.base.ligament_names), "status", "cause", "detail"]


@dataclass
class ChunkJob:
    """What a worker needs for one chunk; plain data, so that it pickles cheaply to any executor."""

    index: int
    base: dict[str, Any]
    method: str
    solver: dict[str, Any]
    trajectories: bool
    cases: list[tuple[int, dict[str, Any]]]


@dataclass
class ChunkResult:
    """One chunk's rows (metrics by column name) and, when asked, its trajectories."""

    index: int
    rows: list[dict[str, Any]]
    trajectories: dict[str, np.ndarray] | None = None


def make_job(spec: SweepSpec, index: int) -> ChunkJob:
    """The job of chunk ``index``: the base case as data and the overrides of its cases."""
    return ChunkJob(index, spec.base.data, spec.method, spec.solver, spec.trajectories,
                    [(i, spec.case(i)) for i in spec.chunk_range(index)])


# One chunk at a time per process: the solvers redirect file descriptor 2 while CasADi runs and keep
# per-process caches, so threads of one process (a threaded Dask worker) must not run cases together.
_LOCK = threading.Lock()


def run_chunk(job: ChunkJob) -> ChunkResult:
    """Run a chunk's cases in this process (the model is built on first use and reused).

    Every case gives a row, whatever happens to it (see the module docstring); only an error outside any
    case (a broken job) propagates.
    """
    with _LOCK:
        base = Parameters(job.base)
        solver = make_solver(job.method, **job.solver)
        rows, trajectories = [], {} if job.trajectories else None
        ligaments = base.ligament_names
        for case_id, overrides in job.cases:
            row, sol = run_case(base, overrides, solver, ligaments)
            row["case"] = case_id
            rows.append(row)
            if trajectories is not None and sol is not None:
                trajectories[f"case_{case_id:08d}"] = sol.trajectory()
                trajectories.setdefault("columns", np.array(sol.trajectory_columns))
        return ChunkResult(job.index, rows, trajectories)


def run_case(base: Parameters, overrides: Mapping[str, Any], solver: Solver, ligaments: Sequence[str]
             ) -> tuple[dict[str, Any], Solution | None]:
    """One case: its row of metrics, status and cause, and its (possibly partial) solution."""
    row: dict[str, Any] = dict(overrides)
    row.update(dict.fromkeys(metric_columns(ligaments), math.nan))
    sol = None
    try:
        params = apply_overrides(base, overrides)
        sol = solver.solve(get_model(params), params)  # the initial pose is checked (ParameterError) here too
        status, cause, detail = "complete", "", ""
    except ParameterError as err:
        status, cause, detail = "failed", "parameter", str(err)
    except SimulationError as err:
        status, cause, detail = "failed", err.cause, str(err)
        sol = err.solution
    except Exception as err:  # noqa: BLE001 - a bug must not cost the other cases; it is counted and reported
        status, cause, detail = "failed", "exception", f"{type(err).__name__}: {err}"
    if sol is not None and len(sol.t):
        summary = sol.summary()
        for name, item in summary["peak"].items():
            row[f"peak_{name}"], row[f"t_peak_{name}"] = item["value"], item["time"]
        row["min_flexion_deg"] = summary["min_flexion_deg"]["value"]
        row["t_min_flexion_deg"] = summary["min_flexion_deg"]["time"]
        row["t_end"] = summary["t_end"]
    row.update(status=status, cause=cause, detail=" ".join(detail.split()))
    return row, sol


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def format_rows(header: Sequence[str], rows: Sequence[Mapping[str, Any]], with_header: bool = True) -> str:
    """CSV text of ``rows``: floats as ``repr`` (exact, round-trip), ``\\n`` line ends."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if with_header:
        writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(row[c]) for c in header])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------ executors
def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; the parent decides what stops, the workers just get killed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _InProcess:
    """Runs each job when it is submitted, in this process (``workers = 1``)."""

    slots = 1
    label = "in this process"

    def submit(self, job: ChunkJob) -> Future:
        fut: Future = Future()
        fut.set_result(run_chunk(job))
        return fut

    def wait(self, futures) -> set:
        return set(futures)

    def close(self, abort: bool = False) -> None:
        pass


class _Local:
    """A pool of ``workers`` processes (spawned: no CasADi state is forked)."""

    def __init__(self, workers: int):
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                        initializer=_ignore_sigint)
        self.slots = 2 * workers  # one queued per worker, so none idles between chunks
        self.label = f"{workers} local worker processes"

    def submit(self, job: ChunkJob) -> Future:
        return self.pool.submit(run_chunk, job)

    def wait(self, futures) -> set:
        return cf_wait(futures, return_when=FIRST_COMPLETED).done

    def close(self, abort: bool = False) -> None:
        if abort:  # cancel the queue and stop the chunks in flight: they are lost, by design
            terminate = getattr(self.pool, "terminate_workers", None)  # Python >= 3.14
            if terminate is not None:
                terminate()
            else:
                procs = list((getattr(self.pool, "_processes", None) or {}).values())  # before shutdown clears it
                self.pool.shutdown(wait=False, cancel_futures=True)
                for proc in procs:
                    proc.terminate()
        self.pool.shutdown(wait=True)


class _Dask:
    """The workers of a running ``dask.distributed`` scheduler."""

    def __init__(self, address: str | Any):
        try:
            from distributed import Client
        except ImportError:
            raise SweepError(f"--scheduler needs dask.distributed, which is not installed: {INSTALL_DASK}") from None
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

    def submit(self, job: ChunkJob):
        fut = self.client.submit(run_chunk, job, pure=False)
        self.futures.add(fut)
        return fut

    def wait(self, futures) -> set:
        from distributed import wait

        done = set(wait(list(futures), return_when="FIRST_COMPLETED").done)
        self.futures -= done
        return done

    def close(self, abort: bool = False) -> None:
        if abort:
            self.client.cancel([f for f in self.futures if not f.done()])
        if self.owned:
            self.client.close()


# ------------------------------------------------------------------------------------------------ progress
class Progress:
    """``sweep [#####.....] 340/1000 cases  41.2 cases/s  12 s left`` on one line of ``stream``.

    The rate counts only the cases run now (not those a resume skipped); redraws are at most every
    ``interval`` seconds, and always at the end.
    """

    def __init__(self, total: int, done: int = 0, stream=None, width: int = 30, interval: float = 0.2):
        self.total, self.done, self.start_done = max(total, 1), done, done
        self.stream = stream if stream is not None else sys.stderr
        self.width, self.interval = width, interval
        self.start = self.last = time.perf_counter()
        self._draw()

    def _draw(self) -> None:
        self.drawn = self.done
        elapsed = time.perf_counter() - self.start
        filled = int(self.width * self.done / self.total)
        rate = (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0
        left = f"{(self.total - self.done) / rate:.0f} s left" if rate > 0 else "-- s left"
        self.stream.write(f"\rsweep [{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} cases  "
                          f"{rate:.1f} cases/s  {left}  ")
        self.stream.flush()

    def advance(self, n: int) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self.last >= self.interval:
            self.last = now
            self._draw()

    def close(self) -> None:
        if self.drawn != self.done:
            self._draw()
        self.stream.write("\n")
        self.stream.flush()


# ------------------------------------------------------------------------------------------------ the run
@dataclass
class SweepResult:
    """What a finished sweep did.

    Attributes
    ----------
    out_dir : Path
    n_cases, n_chunks, resumed_chunks : int
        Cases and chunks in all, and chunks a resume found already done.
    status : Counter
        Cases by status (``complete``, ``failed``).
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

    @property
    def invalid(self) -> int:
        """Cases whose values are invalid together (cause ``parameter``): a mistake in the spec's ranges."""
        return self.causes.get("parameter", 0)

    @property
    def unexpected(self) -> int:
        """Cases that raised an unexpected exception (cause ``exception``): a bug to report."""
        return self.causes.get("exception", 0)

    def report(self) -> str:
        """The end-of-run summary: counts, failures by cause, wall time, files, the sensitivity table."""
        ran = self.n_chunks - self.resumed_chunks
        lines = [f"sweep: {self.n_cases} cases in {self.n_chunks} chunks ({ran} run now, {self.resumed_chunks} "
                 f"resumed) on {self.executor}, wall time {self.wall_time:.1f} s"]
        failed = sum(self.causes.values())
        by_cause = ", ".join(f"{c} {k}" for c, k in sorted(self.causes.items(), key=lambda x: (-x[1], x[0])))
        lines.append(f"complete {self.status.get('complete', 0)}, failed {failed}" + (f" ({by_cause})" if failed
                                                                                      else ""))
        if self.sensitivity is not None:
            lines.append(self.sensitivity.table())
        elif self.note:
            lines.append(self.note)
        lines.append(f"wrote {', '.join(str(f) for f in self.files)}")
        return "\n".join(lines)


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _write_atomic(path: Path, data: bytes | str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as handle:
        handle.write(data.encode() if isinstance(data, str) else data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)  # readers see the old file or the whole new one, never a part


def _write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    _write_atomic(path, buf.getvalue())


def chunk_path(out: Path, index: int) -> Path:
    """The rows of chunk ``index`` in the output folder ``out``."""
    return out / "chunks" / f"chunk_{index:05d}.csv"


def trajectory_path(out: Path, index: int) -> Path:
    """The trajectories of chunk ``index`` in the output folder ``out``."""
    return out / "trajectories" / f"chunk_{index:05d}.npz"


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> set[int]:
    """Create or check the output folder; the finished chunks' indices."""
    state = out / "sweep.json"
    digest = spec.digest()
    if state.exists():
        try:
            old = json.loads(state.read_text()).get("digest")
        except (OSError, ValueError, AttributeError):
            old = None
        if not resume:
            raise SweepError(f"{out} already holds a sweep; pass --resume to finish it, or choose another --out")
        if old != digest:
            raise SweepError(f"{out} was started by a different spec (digest {str(old)[:12]}, this spec "
                             f"{digest[:12]}); resume it with its own spec ({out / 'spec.toml'}) or use another --out")
    elif out.exists() and any(out.iterdir()) and (out / "chunks").exists():
        raise SweepError(f"{out} holds chunks but no sweep.json; choose another --out")
    try:
        (out / "chunks").mkdir(parents=True, exist_ok=True)
        if spec.trajectories:
            (out / "trajectories").mkdir(exist_ok=True)
        if not state.exists():
            _write_atomic(out / "spec.toml", spec.text or json.dumps(spec.describe(), indent=2))
            _write_atomic(state, json.dumps({"digest": digest, "cases": spec.n_cases, "chunks": spec.n_chunks,
                                             "chunk": spec.chunk, "columns": columns(spec),
                                             "kneedae": __version__}, indent=2) + "\n")
    except OSError as err:
        raise SweepError(f"cannot write into --out {str(out)!r}: {err.strerror}") from None
    for stale in (out / "chunks").glob(".*.tmp*"):  # a write cut short by a kill
        stale.unlink()
    done = set()
    for index in range(spec.n_chunks):
        if chunk_path(out, index).exists() and (not spec.trajectories or trajectory_path(out, index).exists()):
            done.add(index)
    return done


def run_sweep(
    spec: SweepSpec | str | Path,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | Any | None = None,
    resume: bool = False,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
) -> SweepResult:
    """Run every case of a spec, in chunks, and write the output folder (module docstring).

    Parameters
    ----------
    spec : SweepSpec or path
        A parsed spec or a spec file.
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
        Draw the progress bar on stderr.
    on_chunk : callable, optional
        Called with each chunk's index once it is saved (a hook for tests and front ends).

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepError
        Bad spec, output folder in the way, dask missing, scheduler unreachable.
    SweepInterrupted
        Ctrl-C: the finished chunks are saved; run again with ``resume=True``.
    SweepAborted
        A chunk failed outside its cases (e.g. a worker died); the finished chunks are saved.
    """
    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    out = Path(out_dir)
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be at least 1, got {workers}")
    executor = _Dask(scheduler) if scheduler is not None else None
    start = time.perf_counter()
    try:
        done = _prepare(spec, out, resume)
    except BaseException:
        if executor is not None:
            executor.close()
        raise
    resumed = len(done)
    todo = [k for k in range(spec.n_chunks) if k not in done]
    if executor is None:
        n = min(workers or default_workers(), max(len(todo), 1))
        executor = _InProcess() if n == 1 else _Local(n)
    label = executor.label
    bar = Progress(spec.n_cases, sum(len(spec.chunk_range(k)) for k in done)) if progress else None
    header = columns(spec)
    try:
        for result in _drive(executor, spec, todo):
            if spec.trajectories and result.trajectories is not None:
                _write_npz(trajectory_path(out, result.index), result.trajectories)
            _write_atomic(chunk_path(out, result.index), format_rows(header, result.rows))  # the chunk's mark
            if bar is not None:
                bar.advance(len(result.rows))
            if on_chunk is not None:
                on_chunk(result.index)
    except KeyboardInterrupt:
        executor.close(abort=True)
        saved = len(_prepare_done(spec, out))
        raise SweepInterrupted(f"interrupted: {saved} of {spec.n_chunks} chunks are saved in {out}; run the same "
                               f"command with --resume to finish") from None
    except BaseException:
        executor.close(abort=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    executor.close()
    return _finish(spec, out, resumed, time.perf_counter() - start, label)


def _prepare_done(spec: SweepSpec, out: Path) -> list[int]:
    return [k for k in range(spec.n_chunks) if chunk_path(out, k).exists()]


def _drive(executor, spec: SweepSpec, todo: Sequence[int]) -> Iterator[ChunkResult]:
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
                                   "with --resume") from None
            yield result
        fill()


def _finish(spec: SweepSpec, out: Path, resumed: int, wall: float, label: str) -> SweepResult:
    """Assemble cases.csv from the chunks, in case order, and the sensitivity summary.

    Streams chunk by chunk (a 1e6-case table is not held in memory): only the complete cases' inputs and
    outputs, as numbers, are kept for the regression."""
    header = columns(spec)
    inputs, outputs = _regressors(spec), _sensitivity_outputs(spec)
    status, causes = Counter(), Counter()
    x_parts, y_parts = [], []
    target = out / "cases.csv"
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "w", newline="") as handle:
            handle.write(format_rows(header, []))
            for index in range(spec.n_chunks):
                path = chunk_path(out, index)
                try:
                    text = path.read_text()
                except OSError as err:  # removed or damaged since it was saved
                    raise SweepAborted(f"{path}: cannot read ({err.strerror}); cases.csv not written, run again with "
                                       "--resume to redo the chunk") from None
                head, _, body = text.partition("\n")
                if next(csv.reader([head])) != header:
                    raise SweepAborted(f"{path} has other columns than this spec's")
                chunk_rows = list(csv.DictReader(io.StringIO(text)))
                ids = [int(r["case"]) for r in chunk_rows]
                if ids != list(spec.chunk_range(index)):  # never a case missing or repeated
                    raise SweepAborted(f"{path} holds cases {ids[:3]}..., expected those of {spec.chunk_range(index)}")
                handle.write(body)
                status.update(r["status"] for r in chunk_rows)
                causes.update(r["cause"] for r in chunk_rows if r["status"] != "complete")
                ok = [r for r in chunk_rows if r["status"] == "complete"]
                if spec.samples and ok:
                    x_parts.append(np.array([[float(r[k]) for k in inputs] for r in ok]))
                    y_parts.append(np.array([[float(r[k]) for k in outputs] for r in ok]))
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, target)
    files = [target]
    sens, note = None, ""
    if spec.samples:
        x = np.concatenate(x_parts) if x_parts else np.empty((0, len(inputs)))
        y = np.concatenate(y_parts) if y_parts else np.empty((0, len(outputs)))
        try:
            sens = sensitivity_of(x, y, inputs, outputs)
        except ValueError as err:
            note = f"sensitivity: not computed ({err})"
        if sens is not None:
            files += sens.save(out)
    return SweepResult(out, spec.n_cases, spec.n_chunks, resumed, status, causes, wall, label, files, sens, note)


# ------------------------------------------------------------------------------------------------ sensitivity
def _regressors(spec: SweepSpec) -> list[str]:
    """Sampled keys, and gridded number keys with more than one value (they vary across the cases too)."""
    grid = [k for k, v in spec.grid.items() if len(v) > 1 and all(isinstance(x, float) for x in v)]
    return grid + [d.key for d in spec.samples]


def _sensitivity_outputs(spec: SweepSpec) -> list[str]:
    return [c for c in metric_columns(spec.base.ligament_names) if c != "t_end"]


@dataclass
class Sensitivity:
    """Standardised regression coefficients of each output on the varied inputs, over the complete cases.

    ``src[i, j]`` is the change of output ``i``, in its standard deviations, per standard deviation of input
    ``j``, the other inputs held fixed, from the least-squares fit ``y = b0 + sum_j b_j x_j``:
    ``src = b_j sd(x_j) / sd(y)``. ``r2[i]`` is the fit's coefficient of determination: near 1 the
    linear model explains the output, and sum_j src^2 is about r2 for independent inputs; far below 1 the
    coefficients describe only the linear part.
    """

    outputs: list[str]
    inputs: list[str]
    src: np.ndarray
    r2: np.ndarray
    n: int
    #: Inputs left out because they do not vary over the complete cases.
    dropped: list[str] = field(default_factory=list)

    def rows(self) -> list[dict[str, Any]]:
        return [{"output": o, "n_cases": self.n, "r2": float(self.r2[i]),
                 **{f"src_{k}": float(self.src[i, j]) for j, k in enumerate(self.inputs)}}
                for i, o in enumerate(self.outputs)]

    def table(self, times: bool = False) -> str:
        """A fixed-width text table (the printed summary); ``times`` adds the times of the peaks."""
        shown = [i for i, o in enumerate(self.outputs) if times or not o.startswith("t_")]
        width = max(len(self.outputs[i]) for i in shown)
        cols = [max(len(k), 7) for k in self.inputs]
        lines = [f"sensitivity: standardised regression coefficients over {self.n} complete cases"
                 + ("" if times else " (their times too in sensitivity.csv)"),
                 f"{'output':<{width}}  {'R2':>5}  " + "  ".join(f"{k:>{w}}" for k, w in zip(self.inputs, cols))]
        for i in shown:
            o = self.outputs[i]
            lines.append(f"{o:<{width}}  {self.r2[i]:5.2f}  "
                         + "  ".join(f"{self.src[i, j]:>{w}.3f}" for j, w in enumerate(cols)))
        if self.dropped:
            lines.append(f"(left out, constant over the complete cases: {', '.join(self.dropped)})")
        return "\n".join(lines)

    def save(self, out: Path) -> list[Path]:
        """``sensitivity.csv`` and ``sensitivity.png`` in ``out``."""
        rows = self.rows()
        _write_atomic(out / "sensitivity.csv", format_rows(list(rows[0]), rows))
        plot_sensitivity(self, out / "sensitivity.png")
        return [out / "sensitivity.csv", out / "sensitivity.png"]


def standardised_regression(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """SRCs of ``y`` (n,) on the columns of ``x`` (n, k), and R^2; NaNs where ``y`` does not vary."""
    sx, sy = x.std(axis=0), y.std()
    if not np.isfinite(sy) or sy <= 1e-12 * abs(y.mean()):  # constant up to round-off (e.g. a peak at t_end)
        return np.full(x.shape[1], np.nan), math.nan
    xs, ys = (x - x.mean(axis=0)) / sx, (y - y.mean()) / sy
    design = np.column_stack([np.ones(len(y)), xs])
    coef, *_ = np.linalg.lstsq(design, ys, rcond=None)
    resid = ys - design @ coef
    return coef[1:], float(1.0 - resid @ resid / (ys @ ys))


def sensitivity(rows: Sequence[Mapping[str, str]], inputs: Sequence[str], outputs: Sequence[str]) -> Sensitivity:
    """The :class:`Sensitivity` of ``outputs`` on ``inputs`` over the complete rows of ``cases.csv``
    (as :func:`read_cases` gives them); see :func:`sensitivity_of`."""
    ok = [r for r in rows if r["status"] == "complete"]
    x = np.array([[float(r[k]) for k in inputs] for r in ok]).reshape(len(ok), len(inputs))
    y = np.array([[float(r[k]) for k in outputs] for r in ok]).reshape(len(ok), len(outputs))
    return sensitivity_of(x, y, inputs, outputs)


def sensitivity_of(x: np.ndarray, y: np.ndarray, inputs: Sequence[str], outputs: Sequence[str]) -> Sensitivity:
    """SRCs of each column of ``y`` (cases, outputs) on the columns of ``x`` (cases, inputs).

    Inputs that do not vary are left out (and listed in :attr:`Sensitivity.dropped`).

    Raises
    ------
    ValueError
        No input varies, or fewer cases than the varied inputs + 2.
    """
    n = len(x)
    varied = [j for j in range(len(inputs)) if n > 1 and x[:, j].std() > 0]
    dropped = [k for j, k in enumerate(inputs) if j not in varied]  # e.g. a grid value whose cases all failed
    if not varied:
        raise ValueError(f"no input varies over the {n} complete cases")
    if n < len(varied) + 2:
        raise ValueError(f"{n} complete cases, need at least {len(varied) + 2} for {len(varied)} inputs")
    x = x[:, varied]
    src, r2 = np.empty((len(outputs), len(varied))), np.empty(len(outputs))
    for i in range(len(outputs)):
        src[i], r2[i] = standardised_regression(x, y[:, i])
    return Sensitivity(list(outputs), [inputs[j] for j in varied], src, r2, n, dropped)


def plot_sensitivity(sens: Sensitivity, path: str | Path) -> None:
    """A heat map of the SRCs of the peak forces and the minimum flexion (times are in the CSV only)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keep = [i for i, o in enumerate(sens.outputs) if not o.startswith("t_")]
    src = sens.src[keep]
    labels = [f"{sens.outputs[i]}  (R² {sens.r2[i]:.2f})" for i in keep]
    fig, ax = plt.subplots(figsize=(2.2 + 1.6 * len(sens.inputs), 1.2 + 0.45 * len(keep)))
    image = ax.imshow(src, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    ax.set_xticks(range(len(sens.inputs)), sens.inputs, rotation=20, ha="right")
    ax.set_yticks(range(len(keep)), labels)
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            if np.isfinite(src[i, j]):
                ax.text(j, i, f"{src[i, j]:.2f}", ha="center", va="center",
                        color="white" if abs(src[i, j]) > 0.6 else "black", fontsize=9)
    fig.colorbar(image, ax=ax, label="standardised regression coefficient")
    ax.set_title(f"Sensitivity over {sens.n} complete cases")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def read_cases(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``cases.csv`` (strings, as written)."""
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


__all__ = ["SpecError", "SweepAborted", "SweepError", "SweepInterrupted", "SweepResult", "SweepSpec",
           "Sensitivity", "load_spec", "parse_spec", "read_cases", "run_sweep", "sensitivity", "sensitivity_of"]
