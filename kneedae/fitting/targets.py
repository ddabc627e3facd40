"""Target samples for a fit: reading a CSV, checking the columns and times against a model."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import errors
from ..errors import TargetError, option, show
from ..files import InputError, read_text
from ..model import BASE_COLUMNS, CONTACT_COLUMNS, PATELLA_TRAJECTORY_COLUMNS, KneeModel
from ..schema import did_you_mean
from ..solvers.grid import SAME_TIME
from ..values import Overflowed, read_cell

#: The fewest samples of a column whose noise level a fit estimates from its residuals.
MIN_ESTIMATED_SAMPLES = 3



def noise_level(column: str, level: object) -> str:
    """A column's noise level as Python writes it: ``{'force_AC': 2.0}``."""
    return "{" + repr(column) + ": " + repr(level) + "}"


def _std_option(column: str) -> str:
    """How a column's given noise level is named: ``noise_std={'c': LEVEL}`` from Python, ``--std c=LEVEL``."""
    return option("noise_std", "{" + repr(column) + ": LEVEL}", flag="--std", flag_value=f"{column}=LEVEL")

class TargetOptionError(TargetError):
    """An option applied to target samples (a time window, a noise level) that they cannot take.

    Attributes
    ----------
    option : str
        ``t_range`` or ``noise_std``.
    value : str
        The option's value as the command line writes it (``0.1,0.2``, ``force_AC=2``).
    detail : str
        What is wrong, naming the targets.
    shown : str
        The value as Python writes it (``(0.1, 0.2)``, ``{'force_AC': 2}``), in the message from Python.
    """

    def __init__(self, option: str, value: str, detail: str, shown: str | None = None):
        self.option, self.value, self.detail = option, value, detail
        given = errors.option(option, shown or value, flag="--std" if option == "noise_std" else None,
                              flag_value=value)
        super().__init__(f"{given}: {detail}")


#: Bytes a targets file may have at most: 64 MiB is over a million samples of a few columns.
MAX_FILE_BYTES = 64 * 2**20
#: Samples a fit takes at most: a fit of one column of 100,000 samples takes about 2 s and 0.3 GB here
#: (``studies/fit_benchmark.py --large``), and more samples than steps add little.
MAX_SAMPLES = 100_000


@dataclass
class Targets:
    """Target samples: times, one column per fitted output, and optional standard deviations or weights.

    Attributes
    ----------
    t : (m,) array
        Sample times (s), strictly increasing.
    columns : list of str
        Output names, as in ``trajectory.csv`` (e.g. ``force_MC``, ``contact_force``, ``flexion_deg``).
    values : (m, c) array
        NaN where a column has no sample at that time (each column may have its own times).
    std : (m, c) array
        Given standard deviations; NaN where a column has none.
    source : str
        Where the samples came from, for messages.
    weights : (m, c) array or None
        Relative weights of the samples of a column whose noise level is estimated: sample i has the
        standard deviation level / sqrt(weight_i); None: all 1.
    """

    t: np.ndarray
    columns: list[str]
    values: np.ndarray
    std: np.ndarray
    source: str = "targets"
    weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.weights is None:
            self.weights = np.where(np.isfinite(self.values), 1.0, np.nan)

    @property
    def present(self) -> np.ndarray:
        """(m, c) booleans: where a column has a sample."""
        return np.isfinite(self.values)

    @property
    def observations(self) -> int:
        """The number of target values (samples of all columns)."""
        return int(np.count_nonzero(self.present))

    @property
    def given_std(self) -> list[bool]:
        """Per column: whether its standard deviations are given (else they are estimated)."""
        present = self.present
        return [bool(np.all(np.isfinite(self.std[present[:, j], j]))) for j in range(len(self.columns))]

    def check_estimable(self) -> None:
        """Raise :class:`~kneedae.TargetError` for a column whose noise level is to be estimated (no standard
        deviations given) from fewer than :data:`MIN_ESTIMATED_SAMPLES` samples: the fit could all but zero
        so few residuals, and the level, the weights and every interval would follow them to nothing."""
        present = self.present
        for j, (c, given) in enumerate(zip(self.columns, self.given_std)):
            m = int(np.count_nonzero(present[:, j]))
            if not given and m < MIN_ESTIMATED_SAMPLES:
                raise TargetError(f"column {show(c)} of {self.source}: {m} sample{'s' if m != 1 else ''}, and its "
                                  f"noise level is estimated from its residuals, which needs at least "
                                  f"{MIN_ESTIMATED_SAMPLES}; give its standard deviation (a std_{c} column, or "
                                  f"{_std_option(c)}) "
                                  "or more samples")

    def window(self, t_range: Sequence[float]) -> Targets:
        """The samples with ``t_range[0] <= t <= t_range[1]``.

        Raises
        ------
        TargetOptionError
            No sample, or a column without a sample, inside the window.
        """
        lo, hi = (float(x) for x in t_range)
        keep = (self.t >= lo) & (self.t <= hi)
        given, shown = f"{lo:g},{hi:g}", f"({lo:g}, {hi:g})"
        if not keep.any():
            raise TargetOptionError("t_range", given, f"{self.source} has no sample inside (its samples span "
                                                      f"[{float(self.t[0]):g}, {float(self.t[-1]):g}] s)", shown)
        for j, c in enumerate(self.columns):
            if not self.present[keep, j].any():
                raise TargetOptionError("t_range", given, f"column {show(c)} of {self.source} has no sample inside",
                                        shown)
        assert self.weights is not None
        return Targets(self.t[keep], list(self.columns), self.values[keep], self.std[keep], self.source,
                       self.weights[keep])

    def with_noise_levels(self, levels: Mapping[str, float]) -> Targets:
        """These targets with a known noise level (standard deviation) for whole columns.

        A column with weights gets level / sqrt(weight) for each sample.

        Raises
        ------
        TargetOptionError
            A column that is not a target column, one with a ``std_`` column already, or a level that is
            not a positive finite number.
        """
        std = self.std.copy()
        assert self.weights is not None
        for c, level in levels.items():
            given, shown = f"{c}={level!r}", noise_level(c, level)
            if c not in self.columns:
                raise TargetOptionError("noise_std", given, f"not a target column of {self.source} (its columns: "
                                                            f"{', '.join(self.columns)})", shown)
            j = self.columns.index(c)
            if np.any(np.isfinite(self.std[:, j])):
                raise TargetOptionError("noise_std", given, f"{self.source} gives its standard deviations in "
                                                            f"std_{c} already; give one or the other", shown)
            if isinstance(level, bool) or not isinstance(level, (int, float)) or not (0 < level < math.inf):
                raise TargetOptionError("noise_std", given, "a noise level must be a positive finite number", shown)
            std[:, j] = np.where(self.present[:, j], float(level) / np.sqrt(self.weights[:, j]), np.nan)
        return Targets(self.t, list(self.columns), self.values, std, self.source, self.weights)

    @classmethod
    def from_columns(cls, data: Mapping[str, Sequence[float]], source: str = "targets") -> Targets:
        """Targets from arrays.

        Parameters
        ----------
        data : mapping of str to sequences of float
            ``t``, output columns and optional ``std_<column>`` (standard deviations) or
            ``weight_<column>`` (relative weights, for a column whose noise level is estimated) entries,
            all of the same length. NaN in an output column marks a time at which that column has no
            sample (its ``std_``/``weight_`` entry there is then ignored); a time at which no column has
            one is dropped.
        source : str, default "targets"
            Named at the start of every error message.

        Returns
        -------
        Targets

        Raises
        ------
        TargetError
            No ``t`` or no output column, a ``std_`` or ``weight_`` entry without its column or both for
            one column, ragged, non-numeric or infinite values, a column without a sample, more than
            :data:`MAX_SAMPLES` samples, times that are not finite or do not increase strictly, a
            standard deviation or weight that is not a positive number where its column has a sample.
        """
        if "t" not in data:
            raise TargetError(f"{source}: no column 't' (the sample times)")
        names = [k for k in data if k != "t"]
        columns = [k for k in names if not k.startswith(tuple(_PREFIXES))]
        for k in names:
            prefix = next((x for x in _PREFIXES if k.startswith(x)), None)
            if prefix is not None and k[len(prefix):] not in columns:
                raise TargetError(f"{source}: column {show(k)} gives the {_PREFIXES[prefix]} of "
                                  f"{show(k[len(prefix):])}, which is not a target column")
        for c in columns:
            if f"std_{c}" in names and f"weight_{c}" in names:
                raise TargetError(f"{source}: column {show(c)} has both std_{c} and weight_{c}; give standard "
                                  "deviations (a known noise level) or weights (an estimated one)")
        if not columns:
            raise TargetError(f"{source}: no target column besides 't'")
        arrays = {}
        for k in ["t"] + names:
            try:
                arrays[k] = np.asarray(data[k], dtype=float).ravel()
            except (TypeError, ValueError):
                raise TargetError(f"{source}: column {show(k)} is not numeric") from None
        m = len(arrays["t"])
        if m == 0:
            raise TargetError(f"{source}: no samples")
        if m > MAX_SAMPLES:
            raise TargetError(f"{source}: {m:,} samples, more than the limit of a fit ({MAX_SAMPLES:,})")
        for k, a in arrays.items():
            if len(a) != m:
                raise TargetError(f"{source}: column {show(k)} has {len(a)} values, 't' has {m}")
            bad = np.flatnonzero(~np.isfinite(a) if k == "t" else np.isinf(a))
            if bad.size:
                raise TargetError(f"{source}: column {show(k)}, sample {bad[0] + 1}: value {float(a[bad[0]])!r} "
                                  f"is not finite")
        t = arrays["t"]
        dec = np.flatnonzero(np.diff(t) <= 0)
        if dec.size:
            i = dec[0] + 1
            raise TargetError(f"{source}: times must increase strictly: sample {i + 1} has t = {float(t[i])!r} "
                              f"after t = {float(t[i - 1])!r}")
        values = np.column_stack([arrays[c] for c in columns])
        present = np.isfinite(values)
        for j, c in enumerate(columns):
            if not present[:, j].any():
                raise TargetError(f"{source}: column {show(c)} has no sample")
        std, weights = np.full_like(values, np.nan), np.where(present, 1.0, np.nan)
        for j, c in enumerate(columns):
            for prefix, out in (("std_", std), ("weight_", weights)):
                if f"{prefix}{c}" in arrays:
                    out[:, j] = _positive_where(arrays[f"{prefix}{c}"], present[:, j], f"{prefix}{c}", source)
        keep = present.any(axis=1)  # a time at which no column has a sample tells nothing
        return cls(t[keep], columns, values[keep], std[keep], source, weights[keep])


#: Prefixes of the columns that qualify a target column, and what they give.
_PREFIXES = {"std_": "standard deviation", "weight_": "weight"}


def _positive_where(a: np.ndarray, present: np.ndarray, name: str, source: str) -> np.ndarray:
    """``a`` where its target column has a sample (NaN elsewhere): there it must be a positive number."""
    what = _PREFIXES[name[:name.index("_") + 1]]
    bad = np.flatnonzero(present & ~(a > 0))
    if bad.size:
        value = float(a[bad[0]])
        reason = "is missing where its column has a sample" if np.isnan(value) else f"{value!r} must be positive"
        raise TargetError(f"{source}: column {show(name)}, sample {bad[0] + 1}: {what} {reason}")
    return np.where(present, a, np.nan)


def read_targets(path: str | Path, column_names: Mapping[str, str] | None = None) -> Targets:
    """Read a targets CSV: a header with ``t`` and output columns, then one row per sample.

    The file is UTF-8 text (a byte-order mark, as spreadsheet programs write it, is skipped), comma
    separated, with any line endings; spaces around names and numbers and blank lines are ignored.
    It has at most :data:`MAX_FILE_BYTES` and :data:`MAX_SAMPLES` samples. An empty cell in a target
    column means that column has no sample at that time, so columns sampled at different times share
    one file (``std_``/``weight_`` columns as in :meth:`Targets.from_columns`).

    Parameters
    ----------
    path : str or Path
        The CSV file.
    column_names : mapping of str to str, optional
        The file's own column names and what they are (``{"time": "t", "Fx": "force_MC"}``), for a file
        whose header names them otherwise; ``std_<name>`` and ``weight_<name>`` follow their column.

    Returns
    -------
    Targets
        The samples, not yet checked against a model (:func:`fit` checks the column names and the
        horizon).

    Raises
    ------
    TargetError
        One line naming the file, and the line, column and value where there is one: an unreadable,
        non-UTF-8, empty or too large file, a missing, unnamed or repeated column, a row of the wrong
        length, a field of more than 131072 characters, a non-numeric or non-finite value (``nan`` and
        ``inf`` included: a missing sample is an empty cell), an empty time, more than
        :data:`MAX_SAMPLES` samples, times that do not increase, or a non-positive standard deviation or
        weight.
    """
    path = Path(path)
    lines = _lines(path, _read_text(path))
    header_line, first = next(lines, (0, []))
    header = [h.strip() for h in first]
    if not header:
        raise TargetError(f"{path}: empty targets file")
    if "" in header:
        raise TargetError(f"{path}: line {header_line}: column {header.index('') + 1} of the header has no name")
    header = renamed(header, column_names or {}, str(path))
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise TargetError(f"{path}: column {show(dup)} appears twice")
    if "t" not in header:
        raise TargetError(f"{path}: no column 't' (the sample times) in the header {show(','.join(header), 200)}")
    return Targets.from_columns(_samples(path, lines, header), source=str(path))


def renamed(names: Sequence[str], column_names: Mapping[str, str], source: str) -> list[str]:
    """``names`` (a header, or a mapping's keys) with those of ``column_names`` replaced by what they stand for
    (their ``std_`` and ``weight_`` columns too); a name ``column_names`` gives that is not there is a
    :class:`TargetError`."""
    missing = [old for old in column_names if old not in names]
    if missing:
        raise TargetError(f"{source}: no column {show(missing[0])} to read as {show(column_names[missing[0]])} "
                          f"(its columns: {show(', '.join(names), 200)})")
    full = dict(column_names)
    for old, new in column_names.items():
        for prefix in _PREFIXES:
            if prefix + old in names and prefix + old not in full:
                full[prefix + old] = prefix + new
    return [full.get(name, name) for name in names]


def _lines(path: Path, text: str) -> Iterator[tuple[int, list[str]]]:
    """The rows of CSV text that are not blank, with their line numbers, read one at a time."""
    rows = csv.reader(io.StringIO(text, newline=""))
    try:
        for row in rows:
            if row and any(cell.strip() for cell in row):
                yield rows.line_num, row
    except csv.Error as err:  # a field over csv's limit, a NUL character
        reason = f"a field longer than {csv.field_size_limit():,} characters" if "field limit" in str(err) else err
        raise TargetError(f"{path}: line {rows.line_num}: {reason}") from None


def _read_text(path: Path) -> str:
    """The file's text: a regular file (a FIFO would block the read), at most :data:`MAX_FILE_BYTES`, UTF-8."""
    try:
        return read_text(path, MAX_FILE_BYTES, "targets file")
    except InputError as err:
        reason = str(err)
        if reason.startswith("cannot read "):  # "(No such file or directory)"
            raise TargetError(f"{path}: cannot read the targets file {reason.removeprefix('cannot read ')}") from None
        raise TargetError(f"{path}: cannot read the targets file: {'it ' if reason.startswith('is ') else ''}"
                          f"{reason}") from None


def _samples(path: Path, lines: Iterator[tuple[int, list[str]]], header: list[str]) -> dict[str, list[float]]:
    """The rows after the header as numbers by column; at most :data:`MAX_SAMPLES` of them."""
    data: dict[str, list[float]] = {h: [] for h in header}
    for line, row in lines:
        if len(data["t"]) == MAX_SAMPLES:
            raise TargetError(f"{path}: line {line}: more than {MAX_SAMPLES:,} samples, the limit of a fit")
        if len(row) != len(header):
            raise TargetError(f"{path}: line {line} has {len(row)} fields, the header has {len(header)}")
        for h, cell in zip(header, row):
            data[h].append(_cell(path, line, h, cell))
    return data


def _cell(path: Path, line: int, column: str, cell: str) -> float:
    """A CSV cell as a number; an empty one (no sample of that column at that time) as NaN."""
    where = f"{path}: line {line}, column {show(column)}"
    if not cell.strip():
        if column == "t":
            raise TargetError(f"{where}: the sample time is missing")
        return math.nan
    try:
        value = read_cell(cell)
    except ValueError:
        raise TargetError(f"{where}: {show(cell.strip())} is not a number") from None
    if isinstance(value, Overflowed):
        raise TargetError(f"{where}: {show(cell.strip())} does not fit a floating-point number")
    if not math.isfinite(value):
        raise TargetError(f"{where}: value {cell.strip()} is not finite (a missing sample is an empty cell)")
    return value


def as_targets(targets: Targets | str | Path | Mapping, column_names: Mapping[str, str] | None = None) -> Targets:
    """``targets`` as a :class:`Targets`: read from a CSV path, or made from a mapping of columns, its columns named
    as ``column_names`` says; a Targets as it is."""
    if isinstance(targets, (str, Path)):
        return read_targets(targets, column_names)
    if isinstance(targets, Targets):
        return targets
    keys = renamed(list(targets), column_names or {}, "targets")
    if len(set(keys)) != len(keys):
        raise TargetError(f"targets: column {show(next(k for k in keys if keys.count(k) > 1))} appears twice")
    return Targets.from_columns(dict(zip(keys, targets.values())))


def checked_targets(targets: Targets | str | Path | Mapping, model: KneeModel, t_end: float,
                    column_names: Mapping[str, str] | None = None) -> Targets:
    """``targets`` (a Targets, a CSV path or a mapping of columns, its columns named as ``column_names`` says)
    checked against ``model`` and the horizon."""
    targets = as_targets(targets, column_names)
    allowed = list(BASE_COLUMNS) + [f"length_{m}" for m in model.ligaments] + [f"force_{m}" for m in model.ligaments]
    allowed += [f"strain_{m}" for m in model.ligaments]
    allowed += list(CONTACT_COLUMNS) if model.structure.tibiofemoral_compliant else []
    allowed += [f"force_{m}" for m in model.muscles] + [f"length_{m}" for m in model.muscles]
    allowed += list(PATELLA_TRAJECTORY_COLUMNS) if model.structure.patella else []
    examples = ", ".join(["contact_force", "flexion_deg"] + [f"force_{m}" for m in model.ligaments])
    for c in targets.columns:
        if c not in allowed:
            hint = did_you_mean(c, allowed).lstrip("; ")
            raise TargetError(f"{targets.source}: unknown column {show(c)}; {hint + ' ' if hint else ''}target columns "
                              f"are trajectory.csv's (e.g. {examples})")
        if c == "load":
            raise TargetError(f"{targets.source}: column 'load' is an input, not something a parameter can fit")
    if targets.t[0] < 0 or targets.t[-1] > t_end * (1 + SAME_TIME):
        bad = targets.t[0] if targets.t[0] < 0 else targets.t[-1]
        raise TargetError(f"{targets.source}: sample time t = {float(bad)!r} is outside the horizon [0, {t_end}] s "
                          f"(simulation.t_end)")
    return targets
