"""A sweep's spec: the parsed, validated TOML (:class:`SweepSpec`), its cases and its digest.

Everything is checked before any case runs: an unknown key, a value invalid on its own (a grid value,
the extremes of a distribution's draws), a bad solver option or a missing file is a
:class:`~kneedae.SpecError` naming the key and the value.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .. import tomlwriter
from ..api import DEFAULT_METHOD, METHODS, get_model, load_parameters, make_solver
from ..errors import OptionError, ParameterError, SpecError, SweepError, show
from ..files import InputError, check_input, read_limited
from ..parameters import Parameters, apply_overrides, preset, tomllib
from ..schema import did_you_mean, field_of, known_keys, step_problem, undefined_part
from ..values import plain, read_float
from .sampling import Bad, Distribution, draw, is_distribution, parse_distribution, sobol_design

SPEC_KEYS = ("base", "set", "method", "solver", "chunk", "trajectories", "grid", "sample", "sobol")
#: How ``[sample]`` draws its cases: independent draws, or Saltelli's design for Sobol indices.
DESIGNS = ("random", "sobol")
DEFAULT_CHUNK = 100
#: Bumped when the meaning of a spec or the layout of the output folder changes (part of the digest).
FORMAT = 1
#: Bounds on the work one spec may ask for, checked before any: a spec file's size (a spec lists values,
#: not data); cases in a sweep (1e7: 10 times the README's cluster study, a cases.csv of some 3 GB);
#: cases in one chunk (a worker holds its rows in memory); chunks (two files each, in one folder: 1e5
#: is 1e7 cases at the default chunk); numbers drawn up front (8 bytes each: 400 MB at most).
MAX_SPEC_BYTES = 1 << 20
MAX_CASES = 10_000_000
MAX_CHUNK = 100_000
MAX_CHUNKS = 100_000
MAX_DRAWS = 50_000_000
#: Tables and lists nested deeper than this are refused (a spec needs 4 or so; Python would recurse out).
MAX_DEPTH = 32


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
        Draws per grid point and their seed (``n = 0`` without ``[sample]``); for a Sobol design, the
        base points of Saltelli's design and the seed of its scrambling.
    design : {"random", "sobol"}
        ``[sample]``'s design (:mod:`~kneedae.sweep.sobol`).
    sobol_outputs : list of str
        ``[sobol] outputs``: trajectory columns whose indices are computed along the motion.
    text : str
        The spec's source, copied into the output folder.
    """

    base: Parameters
    method: str = DEFAULT_METHOD
    solver: dict[str, Any] = field(default_factory=dict)
    chunk: int = DEFAULT_CHUNK
    trajectories: bool = False
    grid: dict[str, list[Any]] = field(default_factory=dict)
    samples: list[Distribution] = field(default_factory=list)
    n: int = 0
    seed: int = 0
    design: str = "random"
    sobol_outputs: list[str] = field(default_factory=list)
    text: str = ""
    _draws: np.ndarray | None = field(default=None, repr=False)
    _digest: str | None = field(default=None, repr=False)

    @property
    def inputs(self) -> list[str]:
        """The keys that vary: grid keys, then sampled keys."""
        return list(self.grid) + [d.key for d in self.samples]

    @property
    def n_grid(self) -> int:
        """Grid points (1 without ``[grid]``)."""
        return math.prod(len(v) for v in self.grid.values())

    @property
    def n_draws(self) -> int:
        """Rows of :attr:`draws`: ``n``, or ``n (d + 2)`` for a Sobol design of ``d`` keys."""
        return self.n * (len(self.samples) + 2) if self.design == "sobol" else self.n

    @property
    def n_cases(self) -> int:
        """Cases in all: every grid point crossed with the draws."""
        return self.n_grid * (self.n_draws if self.samples else 1)

    @property
    def n_chunks(self) -> int:
        """Chunks in all (the last may be short)."""
        return -(-self.n_cases // self.chunk)

    def chunk_range(self, index: int) -> range:
        """The case ids of chunk ``index``.

        Parameters
        ----------
        index : int
            The chunk, from 0.

        Returns
        -------
        range
            ``chunk`` consecutive ids (fewer in the last chunk).
        """
        return range(index * self.chunk, min((index + 1) * self.chunk, self.n_cases))

    @property
    def draws(self) -> np.ndarray:
        """The sampled values, (:attr:`n_draws`, number of sampled keys), drawn once from the seed."""
        if self._draws is None:
            if self.design == "sobol":

                self._draws = sobol_design(self.samples, self.n, self.seed)
            else:
                self._draws = draw(self.samples, self.n, self.seed)
        return self._draws

    def case(self, i: int) -> dict[str, Any]:
        """The overrides of case ``i``: its grid point's values and its draw's.

        Parameters
        ----------
        i : int
            The case id.

        Returns
        -------
        dict
            Dotted key -> value, grid keys first, in spec order.
        """
        per_point = self.n_draws if self.samples else 1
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
        """Everything that decides the numbers, as plain data (the base resolved to its values).

        Returns
        -------
        dict
        """
        sample = {"n": self.n, "seed": self.seed, **{d.key: d.describe() for d in self.samples}}
        described: dict[str, Any] = {}
        if self.design == "sobol":  # only then, so that the digests of other sweeps stay as they were
            sample["design"] = self.design
            described["sobol"] = {"outputs": self.sobol_outputs}
        return {"format": FORMAT, "base": self.base.data, "ligaments": self.base.ligament_names,  # column order
                "method": self.method, "solver": self.solver,
                "chunk": self.chunk, "trajectories": self.trajectories, "grid": self.grid,
                "sample": sample if self.samples else None, **described}

    def digest(self) -> str:
        """SHA-256 of :meth:`describe` and of the drawn values (so a change in the generator shows too).

        Returns
        -------
        str
            Hexadecimal.
        """
        if self._digest is None:  # asked for each chunk checked
            h = hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode())
            h.update(np.ascontiguousarray(self.draws, dtype="<f8").tobytes())
            self._digest = h.hexdigest()
        return self._digest


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file; a relative ``base`` file is taken relative to the spec.

    Parameters
    ----------
    path : str or Path
        The spec's TOML file.

    Returns
    -------
    SweepSpec
        Its ``text`` is the file's, copied into the output folder.

    Raises
    ------
    SpecError
        Unreadable file, invalid TOML, an unknown or malformed key, a bad distribution, an unknown
        parameter key or an invalid value: one line naming the key and the value.
    SweepError
        A base case whose values are invalid together.
    """
    path = Path(path)
    try:
        check_input(path)  # a FIFO or socket would block the open or the read
    except InputError as err:
        raise SpecError("sweep spec", "file", str(path), str(err)) from None
    except ValueError as err:  # a NUL byte in the path
        raise SpecError("sweep spec", "file", str(path), f"cannot read ({err})") from None
    try:  # bounded, so that a huge file or a device (/dev/zero) is refused rather than read
        raw = read_limited(path, MAX_SPEC_BYTES)
    except OSError as err:
        raise SpecError("sweep spec", "file", str(path), f"cannot read ({err.strerror})") from None
    except ValueError:
        raise SpecError("sweep spec", "file", str(path), f"larger than the limit of {MAX_SPEC_BYTES} bytes "
                        "(1 MiB) for a spec") from None
    try:
        text = raw.decode()
    except UnicodeDecodeError as err:
        raise SpecError("sweep spec", "file", str(path), f"not UTF-8 text (byte {err.start}), so not a TOML "
                        "spec") from None
    try:
        data = tomllib.loads(text, parse_float=read_float)  # a float too large is kept to be refused by name
    except tomllib.TOMLDecodeError as err:
        raise SpecError("sweep spec", "file", str(path), f"not valid TOML ({err})") from None
    except ValueError:  # Python's limit on the digits of an integer (4300)
        raise SpecError("sweep spec", "file", str(path), "an integer of thousands of digits, which does not fit "
                        "a floating-point number") from None
    except RecursionError:
        raise SpecError("sweep spec", "file", str(path), f"not a spec (nested more than {MAX_DEPTH} deep)") from None
    return parse_spec(data, base_dir=path.parent, source=str(path), text=text)


def as_spec(spec: Any) -> SweepSpec:
    """A spec given as a :class:`SweepSpec`, the path of its file (:func:`load_spec`) or a mapping of its tables
    and keys as the file's TOML reads (:func:`parse_spec`, its text written in TOML, :func:`toml_text`); anything
    else is a :class:`SpecError`."""
    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        return load_spec(Path(spec))
    if isinstance(spec, Mapping):
        try:
            data = _plain_tree(spec)  # numpy numbers as the numbers they are, in the spec and in its TOML
            base = data.get("base")
            if isinstance(base, str) and base.endswith(".toml"):  # a file relative to here: resumable from anywhere
                data = {**data, "base": str(Path(base).resolve())}
            text = toml_text(data)
        except RecursionError:  # nested without end: said as a file's would be
            parse_spec(dict(spec))
            raise SpecError("sweep spec", "spec", "...", f"nested more than {MAX_DEPTH} deep") from None
        except TypeError as err:
            raise SpecError("sweep spec", "spec", spec, f"not a spec's tables and keys ({err})") from None
        return parse_spec(data, text=text)
    raise SpecError("sweep spec", "spec", spec, "expected a SweepSpec, the path of a spec file, or a mapping of "
                    "its tables and keys")


def _plain_tree(value: Any) -> Any:
    """``value`` with every table copied and every numpy number in it Python's (:func:`kneedae.values.plain`)."""
    if isinstance(value, Mapping):
        return {k: _plain_tree(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_tree(v) for v in value]
    return plain(value)


def toml_text(data: Mapping[str, Any]) -> str:
    """A spec's tables and keys as the TOML that reads back as them (:func:`kneedae.tomlwriter.document`)."""
    return tomlwriter.document(data)


def parse_spec(data: Mapping[str, Any], base_dir: str | Path = ".", source: str = "sweep spec",
               text: str = "") -> SweepSpec:
    """Validate a spec given as a mapping (the parsed TOML); see :func:`load_spec`.

    Parameters
    ----------
    data : mapping
        The spec's tables and keys (see :mod:`kneedae.sweep`).
    base_dir : path, default "."
        Folder a relative ``base`` file is resolved against.
    source : str, default "sweep spec"
        Name used at the start of error messages (the spec file's path).
    text : str, default ""
        The spec's source text, kept for the output folder.

    Returns
    -------
    SweepSpec
        Checked through and through: its grid values, its extreme draws and its solver options.

    Raises
    ------
    SpecError, SweepError
        As :func:`load_spec`.
    """

    def bad(key: str, value: Any, reason: str) -> SpecError:
        return SpecError(source, key, value, reason)

    for key in data:
        if _depth(data[key]) > MAX_DEPTH:  # before anything recurses into it (even repr)
            raise bad(key, type(data[key]).__name__, f"tables and lists nested more than {MAX_DEPTH} deep")
        if key not in SPEC_KEYS:
            raise bad(key, data[key], f"unknown key; a spec has {', '.join(SPEC_KEYS)}")
    base = _base(data, Path(base_dir), bad, source)
    method, solver = _solver(data, bad)
    if solver.get("dt") is not None:  # the step against the base case, as simulate(dt=...) checks it
        problem = step_problem(float(solver["dt"]), base["simulation.t_end"], base["load.duration"],
                               len(base.ligament_names))
        if problem is not None:
            raise bad("solver.dt" if problem[0] == "dt" else "solver", solver["dt"], problem[1])
    chunk = data.get("chunk", DEFAULT_CHUNK)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise bad("chunk", chunk, "expected a whole number >= 1")
    _check_size(data, chunk, bad)
    trajectories = data.get("trajectories", False)
    if not isinstance(trajectories, bool):
        raise bad("trajectories", trajectories, "expected true or false")

    grid = _grid(data.get("grid", {}), base, bad)
    samples, n, seed, design = _sample(data.get("sample"), base, bad)
    outputs = _sobol(data.get("sobol"), design, base, bad)
    if outputs:
        if "trajectories" in data and not trajectories:
            raise bad("trajectories", trajectories, "[sobol] outputs needs every case's trajectory; leave "
                      "trajectories out or set it true")
        trajectories = True
    if design == "sobol" and grid:
        raise bad("grid", dict(grid), "a Sobol design varies its sampled keys only; sample every key or drop [grid]")
    both = set(grid) & {d.key for d in samples}
    if both:
        key = sorted(both)[0]
        raise bad(f"sample.{key}", key, "also in [grid]; a key is either gridded or sampled")
    spec = SweepSpec(base=base, method=method, solver=solver, chunk=chunk, trajectories=trajectories,
                     grid=grid, samples=samples, n=n, seed=seed, design=design, sobol_outputs=outputs, text=text)
    _check_draws(spec, bad)
    return spec


def _depth(value: Any) -> int:
    """How deep tables and lists nest in ``value`` (0 for a plain value), found without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth <= MAX_DEPTH and isinstance(item, (Mapping, list)):
            stack.extend((v, depth + 1) for v in (item.values() if isinstance(item, Mapping) else item))
    return deepest


def _check_size(data: Mapping[str, Any], chunk: int, bad: Bad) -> None:
    """Refuse more work than the limits (MAX_*), counted from the raw tables before any value is checked
    or drawn; a malformed table is left to its own check."""
    grid = data.get("grid", {})
    points = math.prod(len(v) for v in _flatten(grid).values() if isinstance(v, list)) \
        if isinstance(grid, Mapping) else 1
    sample = data.get("sample")
    n, keys = 1, 0
    if isinstance(sample, Mapping) and isinstance(sample.get("n"), int) and not isinstance(sample["n"], bool):
        n = max(sample["n"], 1)
        keys = len(_flatten({k: v for k, v in sample.items() if k not in ("n", "seed", "design")},
                            stop=is_distribution))
        if sample.get("design") == "sobol":  # Saltelli's design: d + 2 cases per base point
            n *= keys + 2
        if n > MAX_CASES:
            raise bad("sample.n", n, f"more than the limit of {MAX_CASES} draws (cases) in one sweep")
        if n * keys > MAX_DRAWS:
            raise bad("sample.n", n, f"{n} draws of {keys} keys are {n * keys} numbers, more than the limit of "
                      f"{MAX_DRAWS} drawn up front")
    cases = points * n
    if cases > MAX_CASES:
        what = f"points x {n} draws = {cases} cases" if keys else "points (cases)"
        raise bad("grid", points, f"{what}, more than the limit of {MAX_CASES} cases in one sweep; split it "
                  "into several sweeps")
    if chunk > MAX_CHUNK:
        raise bad("chunk", chunk, f"more than the limit of {MAX_CHUNK} cases in a chunk (a chunk's rows are "
                  "held in memory)")
    if -(-cases // chunk) > MAX_CHUNKS:
        raise bad("chunk", chunk, f"makes {-(-cases // chunk)} chunks of the {cases} cases, more than the limit "
                  f"of {MAX_CHUNKS}; give chunk >= {-(-cases // MAX_CHUNKS)}")


def _solver(data: Mapping[str, Any], bad: Bad) -> tuple[str, dict[str, Any]]:
    method = data.get("method", DEFAULT_METHOD)
    if method not in METHODS:
        raise bad("method", method, f"unknown method; choose {', '.join(METHODS)}")
    solver = data.get("solver", {})
    if not isinstance(solver, Mapping):
        raise bad("solver", solver, "expected a table of solver options")
    if "method" in solver:
        raise bad("solver.method", solver["method"], "the method is the spec's own key (method = \"...\" above "
                  "[solver]), not a solver option")
    try:  # built once here so that a wrong option is a spec error, not 1e6 failed cases
        make_solver(method, **solver)
    except OptionError as err:
        raise bad("solver", dict(solver), f"not accepted by method {method!r} ({err})") from None
    return method, dict(solver)


def _valid_alone(base: Parameters, key: str, value: Any) -> Parameters:
    """``base`` with ``key = value``, its initial pose checked (raises ParameterError)."""
    params = apply_overrides(base, {key: value})
    get_model(params).initial_pose(params)
    return params


def _check_draws(spec: SweepSpec, bad: Bad) -> None:
    """Each sampled key's smallest and largest draw must be a valid value of that key on its own (the
    checks on a single value are ranges, so the extremes stand for all the draws). A draw that is
    invalid only together with other values (e.g. a pulse shorter than 10 steps) is its case's failure."""
    for col, d in enumerate(spec.samples):
        values = spec.draws[:, col]
        for name, value in (("smallest", float(values.min())), ("largest", float(values.max()))):
            try:
                _valid_alone(spec.base, d.key, value)
            except ParameterError as err:
                if err.key == d.key:
                    raise bad(f"sample.{d.key}", value, f"{err.reason} (the {name} of the {spec.n} draws); "
                              "bound the distribution to valid values with lower/upper") from None


def _base(data: Mapping[str, Any], base_dir: Path, bad: Bad, source: str) -> Parameters:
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
        if err.key == "file":  # the file itself: unreadable or not TOML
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


def _check_key(base: Parameters, key: str, value: Any, where: str, bad: Bad) -> None:
    """A key the base case has, or an optional key of a table it has (``ligaments.MC.reference_strain``)."""
    if key in base:
        if isinstance(base[key], dict):
            raise bad(f"{where}.{key}", value, f"unknown parameter key {key!r}{_hint(base, key)}")
        return
    if field_of(key) is None or key.rpartition(".")[0] not in base:
        undefined = undefined_part(key, base.data, "the base's parameter file or the spec's [set]")
        raise bad(f"{where}.{key}", value, undefined if undefined is not None else
                  f"unknown parameter key {key!r}{_hint(base, key)}")


def _hint(base: Parameters, key: str) -> str:
    """``; did you mean friction.mu?`` for the base case's key closest to ``key`` (kneedae params lists them)."""
    return did_you_mean(key, known_keys(base.ligament_names))


def _current(base: Parameters, key: str) -> Any:
    """The base case's value of ``key``, None for an optional key it does not give."""
    return base[key] if key in base else None


def _grid(table: Any, base: Parameters, bad: Bad) -> dict[str, list[Any]]:
    if not isinstance(table, Mapping):
        raise bad("grid", table, "expected a table of parameter keys and lists of values")
    grid: dict[str, list[Any]] = {}
    for key, values in _flatten(table).items():
        _check_key(base, key, values, "grid", bad)
        if not isinstance(values, list) or not values:
            raise bad(f"grid.{key}", values, "expected a non-empty list of values")
        if isinstance(_current(base, key), list) and values and not isinstance(values[0], list):
            raise bad(f"grid.{key}", values, "expected a list of lists (the parameter is a list)")
        clean = []
        for value in values:
            try:  # each value on its own; a failure of a joint check (its key is another) is the case's
                clean.append(_valid_alone(base, key, value)[key])
            except ParameterError as err:
                if err.key == key or err.key.startswith(key + "["):
                    raise bad(f"grid.{key}", value, err.reason) from None
                clean.append(value)
        if len({json.dumps(v) for v in clean}) < len(clean):
            raise bad(f"grid.{key}", values, "a value is repeated")
        grid[key] = clean
    return grid


def _sobol(table: Any, design: str, base: Parameters, bad: Bad) -> list[str]:
    """``[sobol] outputs``: trajectory columns, for a Sobol design only."""
    if table is None:
        return []
    if design != "sobol":
        raise bad("sobol", table, "needs [sample] design = \"sobol\"")
    if not isinstance(table, Mapping):
        raise bad("sobol", table, "expected a table with outputs = [trajectory columns]")
    for key in table:
        if key != "outputs":
            raise bad(f"sobol.{key}", table[key], "unknown key; [sobol] has outputs")
    outputs = table.get("outputs", [])
    columns = [c for c in get_model(base).output_names if c != "t"]
    if not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs):
        raise bad("sobol.outputs", outputs, "expected a list of trajectory columns, e.g. [\"contact_force\"]")
    for o in outputs:
        if o not in columns:
            raise bad("sobol.outputs", o, f"not a trajectory column; choose from {', '.join(columns)}")
    if len(set(outputs)) < len(outputs):
        raise bad("sobol.outputs", outputs, "an output is repeated")
    return list(outputs)


def _sample(table: Any, base: Parameters, bad: Bad) -> tuple[list[Distribution], int, int, str]:
    if table is None:
        return [], 0, 0, "random"
    if not isinstance(table, Mapping):
        raise bad("sample", table, "expected a table with n, seed and distributions")
    table = dict(table)
    design = table.pop("design", "random")
    if design not in DESIGNS:
        raise bad("sample.design", design, f"unknown design; choose {' or '.join(DESIGNS)}")
    counts = {}
    for key, least in (("n", 2 if design == "sobol" else 1), ("seed", 0)):
        if key not in table:
            raise bad(f"sample.{key}", None, "missing")
        value = table.pop(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise bad(f"sample.{key}", value, f"expected a whole number >= {least}")
        counts[key] = value
    samples = []
    for key, value in _flatten(table, stop=is_distribution).items():
        _check_key(base, key, value, "sample", bad)
        if not isinstance(value, Mapping):
            raise bad(f"sample.{key}", value, "expected a distribution table, e.g. {dist = \"normal\", mean = .., "
                                              "sd = ..}")
        if isinstance(_current(base, key), (list, str)):
            raise bad(f"sample.{key}", value, f"only number parameters can be sampled (it is {show(base[key])})")
        samples.append(parse_distribution(key, value, bad))
    if not samples:
        raise bad("sample", table, "no key to sample; give at least one, e.g. \"friction.mu\" = {dist = ...}")
    return samples, counts["n"], counts["seed"], design
