"""The output folder of a sweep: its files, their formats, and how they are written and read back.

``sweep.json`` (the spec's digest, checked on resume) and ``spec.toml`` when the folder is made;
``chunks/chunk_NNNNN.csv`` and ``trajectories/chunk_NNNNN.npz``, each written atomically as its chunk
finishes, ``chunks/chunk_NNNNN.json`` (the digests of the spec that made it and of its cases' inputs),
then ``chunks/chunk_NNNNN.sha256``, the SHA-256 of their bytes (the chunk's mark of being
done); ``cases.csv``, assembled from the verified chunks at the end.

A chunk is *verified* when its record is there, its files' bytes match it, it was made by this spec
(its spec digest, its inputs' digest and its rows' inputs are this spec's), and its CSV has this
spec's columns and exactly its cases. Resume redoes any other (saying so, one line each), and ``cases.csv``
never takes one in.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import logging
import os
import re
import tempfile
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import files
from .._version import __version__
from ..errors import SweepAborted, SweepError, option
from ..provenance import parameters_digest, versions
from .cases import ChunkResult, metric_columns_of

if TYPE_CHECKING:
    from .spec import SweepSpec

LOG = logging.getLogger("kneedae")
#: Damaged chunks reported one by one on resume; the rest are counted in one line.
REPORTED = 10
_CHUNK_NAME = re.compile(r"chunk_(\d{5,})\.(?:csv|sha256)")
#: Bytes read of a sweep.json at most (it holds a digest and the column names).
STATE_LIMIT = 4 << 20


def columns(spec: SweepSpec) -> list[str]:
    """The header of ``cases.csv`` (and of every chunk file) for ``spec``.

    Parameters
    ----------
    spec : SweepSpec
        Its varied keys and its base case's ligaments, muscles and patella name the columns.

    Returns
    -------
    list of str
        ``case``, the varied keys, the metrics, ``status``, ``cause``, ``detail``.
    """
    return ["case", *spec.inputs, *metric_columns_of(spec.base), "status", "cause", "detail"]


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def format_rows(header: Sequence[str], rows: Sequence[Mapping[str, Any]], with_header: bool = True) -> str:
    """CSV text of ``rows``: floats as ``repr`` (exact, round-trip), ``\\n`` line ends.

    Parameters
    ----------
    header : sequence of str
        The columns, in order; each row must have them all.
    rows : sequence of mapping
    with_header : bool, default True

    Returns
    -------
    str
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if with_header:
        writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(row[c]) for c in header])
    return buf.getvalue()


def read_cases(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``cases.csv`` file, as dicts of the strings written (numbers as ``repr``)."""
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def chunk_path(out: Path, index: int) -> Path:
    """The file of chunk ``index``'s rows, ``chunks/chunk_NNNNN.csv`` (saved before its :func:`record_path`).

    Parameters
    ----------
    out : Path
        The output folder.
    index : int
        The chunk, from 0.

    Returns
    -------
    Path
    """
    return _chunk_file(out, "chunks", index, "csv")


def trajectory_path(out: Path, index: int) -> Path:
    """The file of chunk ``index``'s trajectories in ``out``: ``trajectories/chunk_NNNNN.npz``.

    Parameters
    ----------
    out : Path
        The output folder (as for :func:`chunk_path`).
    index : int
        The chunk.

    Returns
    -------
    Path
        One array per case, ``case_NNNNNNNN``, and their ``columns``.
    """
    return _chunk_file(out, "trajectories", index, "npz")


def record_path(out: Path, index: int) -> Path:
    """The checksum record of chunk ``index``, ``chunks/chunk_NNNNN.sha256``: saved last, it marks the chunk done.

    Lines as ``sha256sum`` writes them (``HEX  NAME``, names relative to ``chunks/``): the chunk's CSV
    and, with trajectories, ``../trajectories/chunk_NNNNN.npz``; ``cd chunks; sha256sum -c`` checks them.

    Parameters
    ----------
    out : Path
        The output folder.
    index : int
        The chunk.

    Returns
    -------
    Path
    """
    # One record per chunk, not a table in sweep.json: each is its own atomic rename, so a kill -9 leaves
    # a chunk recorded or not (an unrecorded one is redone), and concurrent resumes never rewrite one
    # shared file (where one would drop the other's chunks); a chunk costs one small write, not O(chunks).
    return _chunk_file(out, "chunks", index, "sha256")


def _chunk_file(out: Path, folder: str, index: int, suffix: str) -> Path:
    return out / folder / f"chunk_{index:05d}.{suffix}"


def describe(err: OSError) -> str:
    """``PATH: reason`` for an operating-system error (its message when it names no file).

    Parameters
    ----------
    err : OSError

    Returns
    -------
    str
        One line.
    """
    if err.filename is None:
        return " ".join(str(err).split())
    return f"{err.filename}: {err.strerror or type(err).__name__}"


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through an exclusively created temporary file and a rename
    (:func:`kneedae.files.write_atomic`); an OSError names ``path``, which is left as it was."""
    files.write_atomic(path, data)


def save_chunk(spec: SweepSpec, out: Path, result: ChunkResult) -> None:
    """Write a finished chunk: its trajectories when asked, its rows, then their checksums (the mark that it
    is done).

    Parameters
    ----------
    spec : SweepSpec
    out : Path
        The output folder.
    result : ChunkResult
    """
    written = []
    if spec.trajectories and result.trajectories is not None:
        buf = io.BytesIO()
        np.savez_compressed(buf, **result.trajectories)  # type: ignore[arg-type]  # numpy's stub types **kwds as its options
        path = trajectory_path(out, result.index)
        write_atomic(path, buf.getvalue())
        written.append((f"../trajectories/{path.name}", buf.getvalue()))
    rows = format_rows(columns(spec), result.rows).encode()
    write_atomic(chunk_path(out, result.index), rows)
    identity = identity_text(spec, result.index).encode()
    write_atomic(identity_path(out, result.index), identity)
    written = [(chunk_path(out, result.index).name, rows), (identity_path(out, result.index).name, identity), *written]
    write_atomic(record_path(out, result.index),
                 "".join(f"{hashlib.sha256(data).hexdigest()}  {name}\n" for name, data in written))


def identity_path(out: Path, index: int) -> Path:
    """Whose chunk ``index`` is: ``chunks/chunk_NNNNN.json``, the digests of its spec and of its cases' inputs."""
    return _chunk_file(out, "chunks", index, "json")


def inputs_digest(spec: SweepSpec, index: int) -> str:
    """SHA-256 of chunk ``index``'s case ids and their varied values, as its rows write them."""
    return _digest_of(_case_cells(spec, index))


def _case_cells(spec: SweepSpec, index: int) -> list[tuple[int, dict[str, str]]]:
    return [(i, {k: _cell(v) for k, v in spec.case(i).items()}) for i in spec.chunk_range(index)]


def _digest_of(cells: Sequence[tuple[int, dict[str, str]]]) -> str:
    return hashlib.sha256(json.dumps([[i, c] for i, c in cells], sort_keys=True).encode()).hexdigest()


def identity_text(spec: SweepSpec, index: int) -> str:
    """The text of :func:`identity_path`: ``{"spec": digest, "inputs": digest}``."""
    return json.dumps({"spec": spec.digest(), "inputs": inputs_digest(spec, index)}, sort_keys=True) + "\n"


def saved_chunks(spec: SweepSpec, out: Path) -> list[int]:
    """The indices of the chunks saved in ``out`` (their checksum record written; not checked here).

    Parameters
    ----------
    spec : SweepSpec
    out : Path

    Returns
    -------
    list of int
        In order.
    """
    return sorted(k for k, kinds in _listed(out).items() if "sha256" in kinds and k < spec.n_chunks)


def _listed(out: Path) -> dict[int, set[str]]:
    """Chunk index -> the kinds of its files in ``chunks/`` (``csv``, ``sha256``), from one listing."""
    found: dict[int, set[str]] = {}
    if not (out / "chunks").is_dir():
        return found
    with os.scandir(out / "chunks") as entries:
        for entry in entries:
            match = _CHUNK_NAME.fullmatch(entry.name)
            if match:
                found.setdefault(int(match.group(1)), set()).add(entry.name.rpartition(".")[2])
    return found


def prepare(spec: SweepSpec, out: Path, resume: bool) -> set[int]:
    """Create or check the output folder; the finished chunks' indices.

    Parameters
    ----------
    spec : SweepSpec
    out : Path
        The output folder; created if missing.
    resume : bool
        Whether a sweep already in ``out`` may be continued (it must have this spec's digest).

    Returns
    -------
    set of int
        The chunks already done and verified. Each saved chunk that fails its check (its checksum, its
        columns, its cases) is logged, one line, and left out: it is redone.

    Raises
    ------
    SweepError
        A sweep in ``out`` without ``resume``, or of another spec, or whose ``sweep.json`` is garbled;
        chunks without ``sweep.json``; ``out`` a file; a folder that cannot be written.
    """
    made = [f for f in (out, out / "chunks", out / "trajectories") if not f.exists()]
    try:
        return _prepare(spec, out, resume)
    except OSError as err:
        # A fresh sweep that could not start (a full disk) leaves no folder of its own behind: an empty chunks/
        # without sweep.json would refuse the next run into the same --out.
        for folder in reversed(made):
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty
        raise SweepError(f"cannot write into {_out(out)} ({describe(err)})") from None


def _out(out: Path | None = None) -> str:
    """The sweep's output folder as a message names it (the command line's ``--out``), with ``out`` as its value."""
    return option("out_dir", None if out is None else repr(str(out)), flag="--out")


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> set[int]:
    state = out / "sweep.json"
    digest = spec.digest()
    if out.exists() and not out.is_dir():
        raise SweepError(f"{_out(out)} is a file, not a folder; choose another {_out()}")
    if state.exists():
        _check_state(state, out, digest, resume)
    elif (out / "chunks").exists():
        raise SweepError(f"{out} holds chunks but no sweep.json; choose another {_out()}")
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    if spec.trajectories:
        (out / "trajectories").mkdir(exist_ok=True)
    for folder in (out, out / "chunks", *([out / "trajectories"] if spec.trajectories else [])):
        _remove_stale(folder)
        _check_writable(folder)
    if not state.exists():
        write_atomic(out / "spec.toml", spec.text or json.dumps(spec.describe(), indent=2))
        write_atomic(state, json.dumps({"digest": digest, "cases": spec.n_cases, "chunks": spec.n_chunks,
                                        "chunk": spec.chunk, "columns": columns(spec),
                                        "kneedae": __version__, "versions": versions(),
                                        "parameters_digest": parameters_digest(spec.base.data)}, indent=2) + "\n")
        return set()
    return _verified_chunks(spec, out)


def _remove_stale(folder: Path) -> None:
    """Remove the temporaries of writes cut short by a kill; those of a running process (a concurrent
    resume, or this one) are its own."""
    files.remove_stale(folder)


def _check_writable(folder: Path) -> None:
    """A folder this process cannot write (read-only) fails now, before any work, not at the first chunk."""
    try:
        fd, probe = tempfile.mkstemp(prefix=files.temporary_prefix(folder / "probe"), suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise OSError(err.errno, err.strerror, str(folder)) from None


def _verified_chunks(spec: SweepSpec, out: Path) -> set[int]:
    """The saved chunks that pass their check; each other one is logged (one line) and left to be redone."""
    header = columns(spec)
    done, damaged = set(), []
    for index in sorted(k for k in _listed(out) if k < spec.n_chunks):
        try:
            _verified(spec, out, index, header, trajectories=spec.trajectories)
        except _Damaged as err:
            damaged.append(err)
        else:
            done.add(index)
    for bad in damaged[:REPORTED]:
        LOG.warning("kneedae: %s; redoing the chunk", bad)
    if len(damaged) > REPORTED:
        LOG.warning("kneedae: %d more saved chunks fail their check (the first %s); redoing them too",
                    len(damaged) - REPORTED, damaged[REPORTED].path.name)
    return done


def _check_state(state: Path, out: Path, digest: str, resume: bool) -> None:
    try:
        old = json.loads(files.read_limited(state, STATE_LIMIT))["digest"]
        if not isinstance(old, str):
            raise ValueError(f"its digest is {old!r}")
    except OSError as err:
        why = err.strerror or type(err).__name__
    except (ValueError, KeyError, TypeError, RecursionError) as err:
        why = f"{type(err).__name__}: {' '.join(str(err).split())}"[:120]
    else:
        why = ""
    if why:
        raise SweepError(f"{state} is unreadable or garbled ({why}), so the spec its chunks belong to is unknown; "
                         f"remove {out} to start again, or choose another {_out()}")
    if not resume:
        raise SweepError(f"{out} already holds a sweep; pass {option('resume', True)} to finish it, or choose another "
                         f"{_out()}")
    if old != digest:
        raise SweepError(f"{out} was started by a different spec (digest {str(old)[:12]}, this spec "
                         f"{digest[:12]}); resume it with its own spec ({out / 'spec.toml'}) or use another {_out()}")


@dataclass
class Tally:
    """What :func:`assemble` counted while it wrote ``cases.csv``.

    Attributes
    ----------
    status : Counter
        Cases by status.
    causes : Counter
        Failed cases by cause.
    values : (n, k) array
        The ``keep`` columns of the n complete cases, as numbers.
    """

    status: Counter
    causes: Counter
    values: np.ndarray


def assemble(spec: SweepSpec, out: Path, keep: Sequence[str] = ()) -> Tally:
    """Write ``cases.csv`` from the chunks, in case order, atomically.

    Streams chunk by chunk, so a 1e6-case table is not held in memory: only the complete cases'
    ``keep`` columns are kept, as numbers.

    Parameters
    ----------
    spec : SweepSpec
    out : Path
        The output folder, every chunk saved.
    keep : sequence of str, default ()
        Columns of the complete cases to hand back (e.g. for a regression).

    Returns
    -------
    Tally

    Raises
    ------
    SweepAborted
        A chunk that fails its check (cannot be read, does not match its checksum, has other columns or
        does not hold its cases); nothing is written.
    OSError
        ``cases.csv`` cannot be written (naming it); nothing is written.
    """
    header = columns(spec)
    status: Counter[str] = Counter()
    causes: Counter[str] = Counter()
    parts = []
    with files.replacing(out / "cases.csv") as handle:
        handle.write(format_rows(header, []).encode())
        for index in range(spec.n_chunks):
            try:
                body, rows = _verified(spec, out, index, header)
            except _Damaged as err:
                raise SweepAborted(f"{err}; cases.csv not written, run again with {option('resume', True)} to redo the "
                                   "chunk") from None
            handle.write(body.encode())
            status.update(r["status"] for r in rows)
            causes.update(r["cause"] for r in rows if r["status"] == "failed")
            ok = [r for r in rows if r["status"] == "complete"]
            if keep and ok:
                parts.append(np.array([[float(r[k]) for k in keep] for r in ok]))
    values = np.concatenate(parts) if parts else np.empty((0, len(keep)))
    return Tally(status, causes, values)


class _Damaged(Exception):
    """A saved chunk that fails its check: ``path: reason``."""

    def __init__(self, path: Path, reason: str):
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason}")


def _verified(spec: SweepSpec, out: Path, index: int, header: list[str], trajectories: bool = False
              ) -> tuple[str, list[dict[str, str]]]:
    """A saved chunk's CSV body (without its header) and its rows, once its bytes match its checksum
    (and, with ``trajectories``, its .npz's), its columns are ``header`` and its cases its own."""
    path = chunk_path(out, index)
    try:  # a row is far below 64 KiB: a bound, so that a chunk replaced by a device is not read forever
        data = files.read_limited(path, 65536 * (1 + len(spec.chunk_range(index))))
    except (OSError, ValueError) as err:  # removed or damaged since it was saved
        raise _Damaged(path, f"cannot read ({getattr(err, 'strerror', None) or err})") from None
    sums = _record(out, index)
    if sums.get(path.name) != hashlib.sha256(data).hexdigest():
        raise _Damaged(path, "its bytes do not match its checksum (changed since it was saved)")
    if trajectories:
        _check_trajectories(out, index, sums)
    try:
        text = data.decode()
        head, _, body = text.partition("\n")
        if next(csv.reader([head])) != header:
            raise _Damaged(path, "has other columns than this spec's")
        rows = list(csv.DictReader(io.StringIO(text)))
        ids = [int(r["case"]) for r in rows]
    except (ValueError, KeyError, TypeError, csv.Error) as err:  # UnicodeDecodeError is a ValueError
        raise _Damaged(path, f"not a chunk's table ({type(err).__name__})") from None
    if ids != list(spec.chunk_range(index)):  # never a case missing or repeated
        raise _Damaged(path, f"holds cases {ids[:3]}..., expected those of {spec.chunk_range(index)}")
    _check_identity(spec, out, index, sums, rows)
    return body, rows


def _check_identity(spec: SweepSpec, out: Path, index: int, sums: Mapping[str, str],
                    rows: Sequence[Mapping[str, str]]) -> None:
    """A chunk made by another spec (copied in from another sweep) is not this sweep's, even with the same
    columns and case numbers: its record of the spec's digest and of its inputs', and its rows' inputs."""
    path = identity_path(out, index)
    try:
        data = files.read_limited(path, 4096)
    except (OSError, ValueError) as err:
        raise _Damaged(chunk_path(out, index), f"no record of the spec it was made by ({path.name}: "
                       f"{getattr(err, 'strerror', None) or err})") from None
    if sums.get(path.name) != hashlib.sha256(data).hexdigest():
        raise _Damaged(path, "its bytes do not match its checksum (changed since it was saved)")
    try:
        identity = json.loads(data)
        spec_digest, inputs = identity["spec"], identity["inputs"]
    except (ValueError, KeyError, TypeError) as err:
        raise _Damaged(path, f"not a chunk's record ({type(err).__name__})") from None
    if spec_digest != spec.digest():
        raise _Damaged(chunk_path(out, index), f"was made by another spec (digest {str(spec_digest)[:12]}, this "
                       f"spec {spec.digest()[:12]})")
    cells = _case_cells(spec, index)
    if inputs != _digest_of(cells):
        raise _Damaged(chunk_path(out, index), "its record of its cases' inputs is not this spec's")
    for row, (case_id, case) in zip(rows, cells):  # the rows' own inputs (their case ids are checked)
        for key, value in case.items():
            if row.get(key) != value:
                raise _Damaged(chunk_path(out, index), f"case {case_id} has {key} = {row.get(key)}, this "
                               f"spec's is {value}")


def _record(out: Path, index: int) -> dict[str, str]:
    """File name -> SHA-256, from chunk ``index``'s record."""
    path = record_path(out, index)
    try:
        text = files.read_limited(path, 4096).decode("ascii")
    except FileNotFoundError:
        raise _Damaged(chunk_path(out, index), f"no checksum record {path.name} (its save was cut short, or it "
                       "predates checksums)") from None
    except (OSError, ValueError) as err:
        raise _Damaged(path, f"cannot read the checksum record ({getattr(err, 'strerror', None) or err})") from None
    sums = {}
    for line in text.splitlines():
        digest, _, name = line.partition("  ")
        sums[name] = digest
    return sums


def _check_trajectories(out: Path, index: int, sums: Mapping[str, str]) -> None:
    path = trajectory_path(out, index)
    h = hashlib.sha256()
    try:
        if not path.is_file():
            raise FileNotFoundError(2, "No such regular file")
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                h.update(block)
    except OSError as err:
        raise _Damaged(path, f"cannot read ({err.strerror})") from None
    if sums.get(f"../trajectories/{path.name}") != h.hexdigest():
        raise _Damaged(path, "its bytes do not match its checksum (changed since it was saved)")
