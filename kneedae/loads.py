"""Tabulated forces: the external load's (docs/model.md#tabulated-loads), ``load.shape = "table"``, and a
muscle's (docs/model.md#muscles), ``muscles.<name>.shape = "table"``.

A table is the path of a CSV file with a header naming its columns (in any order) or inline rows. The load's
columns are ``t, fx, fy`` and optionally ``moment`` (s, N in the fixed frame, N m): rows ``[[t, fx, fy], ...]``
(or ``[t, fx, fy, moment]``); a muscle's are ``t, force`` (s, N). The force is the linear interpolant of the
rows, zero outside the table's span. Every check runs before any work, each failure one line naming the key:
times strictly increasing from >= 0, finite numbers, at least 2 and at most :data:`MAX_TABLE_ROWS` rows, known
columns, a muscle's force >= 0, every force and moment within a pulse's bounds (1e5 N, 1e4 N m). The cleaned
value has every column a row (an optional one 0 where it is not given: the load's ``[t, fx, fy, moment]``), so
that a parameter set written back to TOML reads the same table.

The interpolation itself is the model's (:mod:`kneedae.model`); this module only reads and checks data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import ParameterError
from .files import InputError, read_text, write_atomic
from .schema import MAX_FORCE, MAX_MOMENT
from .values import number, read_cell


@dataclass(frozen=True)
class Columns:
    """The columns of a kind of table, in the order of a cleaned row (time first).

    Attributes
    ----------
    names : tuple of str
    required : int
        The first ``required`` columns must be given; the others may be absent (0 there).
    nonnegative : tuple of str
        Columns whose entries must be >= 0 (a muscle's force: a muscle pulls).
    limits : tuple of (str, float, str)
        Columns whose entries' magnitude may be at most the bound, with its unit (a force's that of a pulse's
        peak).
    """

    names: tuple[str, ...]
    required: int
    nonnegative: tuple[str, ...] = ()
    limits: tuple[tuple[str, float, str], ...] = ()

    @property
    def listed(self) -> str:
        """``t, fx, fy and optionally moment``; ``t, force``."""
        needed, optional = ", ".join(self.names[:self.required]), ", ".join(self.names[self.required:])
        return f"{needed} and optionally {optional}" if optional else needed

    @property
    def rows_text(self) -> str:
        """``[t, fx, fy] or [t, fx, fy, moment]``; ``[t, force]``."""
        shapes = [self.names[:n] for n in range(self.required, len(self.names) + 1)]
        return " or ".join(f"[{', '.join(names)}]" for names in shapes)


#: The external load's table (``load.table``).
LOAD_TABLE = Columns(("t", "fx", "fy", "moment"), required=3,
                     limits=(("fx", MAX_FORCE, "N"), ("fy", MAX_FORCE, "N"), ("moment", MAX_MOMENT, "N m")))
#: A muscle's table (``muscles.<name>.table``): its force above the tone.
MUSCLE_TABLE = Columns(("t", "force"), required=2, nonnegative=("force",), limits=(("force", MAX_FORCE, "N"),))
#: The columns of the load's table, in the order of a cleaned row; ``moment`` may be absent.
TABLE_COLUMNS = LOAD_TABLE.names
#: Rows a table may have at most: the model evaluates the interpolant as a sum over the rows, so its cost
#: (and the compiled code's size) grows with them; a measured load at 5 kHz over 0.2 s has 1000.
MAX_TABLE_ROWS = 1000
#: Bytes a table's CSV file may have at most.
MAX_TABLE_FILE_BYTES = 2**20


def columns_of(key: str) -> Columns | None:
    """The columns of the table at ``key`` (``load.table``, ``muscles.<name>.table``), or None for another key."""
    parts = key.split(".")
    if parts == ["load", "table"]:
        return LOAD_TABLE
    if len(parts) == 3 and parts[0] == "muscles" and parts[2] == "table":
        return MUSCLE_TABLE
    return None


def _shown(rows: Any) -> str:
    return f"<{len(rows)} rows>" if isinstance(rows, list) and len(rows) > 4 else repr(rows)


def clean_table(key: str, value: Any, columns: Columns = LOAD_TABLE) -> list[list[float]]:
    """The rows of ``value`` (inline rows or a CSV path) as floats, every one of ``columns`` a row (the load's
    ``[t, fx, fy, moment]``), checked; or :class:`ParameterError` naming ``key`` (the row's key,
    ``load.table[3]``, where one row is wrong)."""

    if isinstance(value, str):
        value = read_table(key, value, columns)
    if not isinstance(value, list):
        first = ", ".join(columns.names[:columns.required])
        raise ParameterError(key, value, f"expected rows [[{first}], ...] or the path of a CSV file with columns "
                             f"{columns.listed}")
    if len(value) > MAX_TABLE_ROWS:
        raise ParameterError(key, _shown(value), f"more than {MAX_TABLE_ROWS} rows")
    if len(value) < 2:
        raise ParameterError(key, _shown(value), "a table needs at least 2 rows")
    out: list[list[float]] = []
    lengths = range(columns.required, len(columns.names) + 1)
    signed = [j for j, c in enumerate(columns.names) if c in columns.nonnegative]
    for i, row in enumerate(value):
        if not (isinstance(row, list) and len(row) in lengths):
            raise ParameterError(f"{key}[{i}]", row, f"a row is {columns.rows_text}")
        cleaned = [number(f"{key}[{i}]", x) for x in row] + [0.0] * (len(columns.names) - len(row))
        negative = next((columns.names[j] for j in signed if cleaned[j] < 0), None)
        if negative is not None:
            raise ParameterError(f"{key}[{i}]", row, f"{negative} must be >= 0 (a muscle pulls; it cannot push)")
        for name, bound, unit in columns.limits:
            if abs(cleaned[columns.names.index(name)]) > bound:
                raise ParameterError(f"{key}[{i}]", row, f"{name} = {cleaned[columns.names.index(name)]:g} {unit}: "
                                     f"its magnitude must be <= {bound:g} {unit}")
        out.append(cleaned)
    if out[0][0] < 0:
        raise ParameterError(f"{key}[0]", value[0], "the first time must be >= 0")
    for i in range(1, len(out)):
        if not out[i][0] > out[i - 1][0]:
            raise ParameterError(f"{key}[{i}]", value[i], f"times must increase strictly: t = {out[i][0]:g} s "
                                 f"after t = {out[i - 1][0]:g} s")
    return out


def read_table(key: str, path: str, columns: Columns = LOAD_TABLE) -> list[list[float]]:
    """The rows of a CSV table: a header line naming the columns (the load's t, fx, fy, optionally moment;
    ``columns``), then one row of numbers a line; blank lines skipped. Returned in the order of ``columns``
    (the load's [t, fx, fy(, moment)])."""

    try:
        text = read_text(path, MAX_TABLE_FILE_BYTES, "table")
    except InputError as err:
        raise ParameterError(key, path, str(err)) from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise ParameterError(key, path, f"empty file: expected a header naming {columns.listed}, and rows")
    header = [c.strip().lower() for c in lines[0][1].split(",")]
    unknown = [c for c in header if c not in columns.names]
    if unknown or len(set(header)) != len(header):
        what = f"unknown column {unknown[0]!r}" if unknown else "a column is repeated"
        raise ParameterError(key, path, f"line {lines[0][0]}: {what}; the columns are {columns.listed}")
    missing = [c for c in columns.names[:columns.required] if c not in header]
    if missing:
        raise ParameterError(key, path, f"line {lines[0][0]}: no column {missing[0]!r} (the header names "
                             f"{columns.listed})")
    order = [header.index(c) for c in columns.names if c in header]
    rows: list[list[float]] = []
    numbers: list[int] = []  # each row's line in the file (from 1, as every message counts them)
    for line_number, line in lines[1:]:
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != len(header):
            raise ParameterError(key, path, f"line {line_number}: expected {len(header)} values, got {len(cells)}")
        try:
            values = [read_cell(c) for c in cells]
        except ValueError:
            raise ParameterError(key, path, f"line {line_number}: expected numbers, got {line[:60]!r}") from None
        rows.append([values[j] for j in order])
        numbers.append(line_number)
        if len(rows) > MAX_TABLE_ROWS:
            raise ParameterError(key, path, f"more than {MAX_TABLE_ROWS} rows")
    try:
        return clean_table(key, rows, columns)
    except ParameterError as err:  # the file's line (counted from 1), not an index into its rows
        row = _row_of(err.key)
        where = f"line {numbers[row]}: " if row is not None and row < len(numbers) else ""
        raise ParameterError(key, path, f"{where}{err.reason}") from None


def _row_of(key: str) -> int | None:
    """The row index of a key ``load.table[3]`` (None for the whole table)."""
    index = key.rsplit("[", 1)[1].rstrip("]") if key.endswith("]") else ""
    return int(index) if index.isdigit() else None


def write_table(path: str, rows: list[list[float]], columns: Columns = LOAD_TABLE) -> None:
    """A table as a CSV file :func:`read_table` reads back (every float written to round-trip)."""
    lines = [",".join(columns.names)] + [",".join(repr(float(x)) for x in row) for row in rows]
    write_atomic(path, "\n".join(lines) + "\n")


def load_peak(params: Any) -> tuple[float, list[float], str]:
    """The load's peak |F| (N), its direction there and a few words on its shape, for figures and summaries: a
    table's largest row (its direction that row's), or ``load.peak`` along ``load.direction``."""
    if params["load.shape"] != "table":
        return float(params["load.peak"]), list(params["load.direction"]), f"{params['load.shape']} pulse"
    rows = params["load.table"]
    row = max(rows, key=lambda r: math.hypot(r[1], r[2]))
    peak = math.hypot(row[1], row[2])
    direction = [row[1] / peak, row[2] / peak] if peak > 0 else [-1.0, 0.0]
    return peak, direction, f"table of {len(rows)} rows, largest at t = {row[0]:g} s"


def table_keys(rows: list[list[float]], key: str = "load.table") -> list[str]:
    """The model's parameter keys of the table at ``key``: ``load.table.<column>[i]``
    (``muscles.<name>.table.<column>[i]``), column by column."""
    columns = columns_of(key) or LOAD_TABLE
    return [f"{key}.{c}[{i}]" for c in columns.names for i in range(len(rows))]


__all__ = ["LOAD_TABLE", "MAX_TABLE_ROWS", "MUSCLE_TABLE", "TABLE_COLUMNS", "Columns", "clean_table", "columns_of",
           "load_peak", "read_table", "table_keys", "write_table"]
