"""Output files that appear whole or not at all, and JSON that is always valid.

A command writes its files into a :class:`Staging` folder beside its output folder and moves them
into place when it is done, the one that says the run is finished (``summary.json``, ``fit.json``)
last. A run that fails or is interrupted never removes an earlier complete result: the earlier files
stay until a new complete set replaces them, and the failed run's partial files are left in its
staging folder (named in the command's line) until the next run into the same folder removes it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from .files import PRIVATE, make_private_folder, remove_stale

__all__ = ["PATELLA_PLOT_FILES", "PLOT_FILES", "Staging", "finite", "json_text"]

#: The figures ``kneedae simulate`` writes (in PNG; ``--format`` changes the suffix only).
PLOT_FILES = ("motion.png", "ligament_forces.png", "contact_vs_flexion.png")
#: The figure it writes too for a set with a ``[patella]`` table (docs/model.md#the-patella).
PATELLA_PLOT_FILES = ("patella.png",)


def finite(data: Any) -> Any:
    """``data`` (mappings, sequences, numbers) with every NaN or infinite float as None."""
    if isinstance(data, dict):
        return {k: finite(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite(v) for v in data]
    if isinstance(data, (float, np.floating)):
        return float(data) if math.isfinite(data) else None
    if isinstance(data, np.integer):
        return int(data)
    return data


def json_text(data: Any) -> str:
    """JSON text of ``data``, non-finite numbers as ``null`` (JSON has no NaN or Infinity), indented."""
    return json.dumps(finite(data), indent=2, allow_nan=False) + "\n"


class Staging:
    """A temporary folder beside ``out`` for a run's files, moved into ``out`` when the run is done.

    Use it as a context manager around the run and its writing: on a normal exit every file of the
    folder is moved into ``out`` (``last`` at the end), and an earlier run's files of ``names`` that this
    run does not write are removed (listed in :attr:`removed`). An earlier run's files stay until a new
    complete set replaces them: on Ctrl-C (or SIGTERM, SIGHUP) the staged files are removed; on any other
    exception they are kept in the staging folder (:attr:`kept`, named in :attr:`note`) and ``out`` is left
    as it was; a run marked ``complete = False`` (one that stopped early) keeps its files there too when
    ``out`` already holds an earlier complete result.

    Parameters
    ----------
    out : str or Path
        The output folder; created, with its parents, when the files move in.
    names : iterable of str
        The files a run of this kind writes.
    last : str, optional
        The file that marks the run as finished; moved in last.
    keep_on : tuple of exception types
        Exceptions (bad input found before any work) after which nothing is said of the staged files.
    earlier_complete : callable, optional
        Whether ``out / last``, an earlier run's, is a complete result (default: it exists).

    Raises
    ------
    OSError
        ``out`` or the folder beside it cannot be written (checked when the object is made, before
        any work).
    """

    def __init__(self, out: str | Path, names: Iterable[str] = (), last: str | None = None,
                 keep_on: tuple[type[BaseException], ...] = (),
                 earlier_complete: Callable[[Path], bool] | None = None):
        self.out, self.names, self.last, self.keep_on = Path(out), tuple(names), last, keep_on
        self.earlier_complete = earlier_complete
        self.complete = True
        self.removed: list[str] = []
        self.kept: Path | None = None
        self.interrupted = False
        self.stopped = False  # by an exception other than bad input
        if self.out.exists() and not self.out.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(self.out))
        if self.out.exists() and not _writable(self.out):
            code = errno.EROFS if _read_only(self.out) else errno.EACCES
            raise PermissionError(code, os.strerror(code), str(self.out))
        # Inside another run's staging folder (Solution.save called by a command): written there directly.
        self.direct = PRIVATE.fullmatch(self.out.name) is not None and self.out.is_dir()
        self.cleaned = [] if self.direct else remove_leftovers(self.out)
        self.folder = self.out if self.direct else _folder_for(self.out)

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        if self.direct:
            return
        if error is None:
            if not self.complete and self._holds_complete_result():
                self.kept = self.folder  # the earlier complete result stays; this one is beside it
            else:
                self._commit()
        else:
            self._abandon(interrupted=isinstance(error, KeyboardInterrupt), quiet=isinstance(error, self.keep_on))

    def final(self, path: str | Path) -> Path:
        """Where a file of the staging folder goes in ``out`` (or stays, when :attr:`kept`)."""
        return (self.kept if self.kept is not None else self.out) / Path(path).name

    def earlier(self) -> list[str]:
        """The files of :attr:`names` an earlier run left in ``out``."""
        return [n for n in self.names if (self.out / n).exists()]

    @property
    def note(self) -> str:
        """What happened to the earlier files and to this run's, for the command's last line ("" if nothing)."""
        parts = []
        if self.removed:
            parts.append(f"removed the earlier {', '.join(self.removed)} in {self.out}")
        if self.kept is not None:
            earlier = self.earlier()
            if earlier:
                parts.append(f"the earlier {', '.join(earlier)} in {self.out} kept")
            parts.append(f"this run's partial files are in {self.kept}")
        elif self.stopped and self.earlier():
            parts.append(f"the earlier {', '.join(self.earlier())} in {self.out} kept")
        return f" ({'; '.join(parts)})" if parts else ""

    def _holds_complete_result(self) -> bool:
        if self.last is None or not (self.out / self.last).is_file():
            return False
        return self.earlier_complete(self.out / self.last) if self.earlier_complete is not None else True

    def _commit(self) -> None:
        moved: list[Path] = []
        self.out.mkdir(parents=True, exist_ok=True)
        files = sorted(p.name for p in self.folder.iterdir())
        if self.last in files:
            files.remove(self.last)
            files.append(self.last)
        # The earlier run's files are moved aside first (renames), and back if a move fails: the earlier
        # set stays whole until the new one is.
        aside = make_private_folder(self.folder.parent, "earlier." + self.out.name)
        earlier = [n for n in dict.fromkeys([*([self.last] if self.last else []), *self.names, *files])
                   if (self.out / n).is_file()]
        put_aside: list[str] = []
        try:
            for name in earlier:
                _move(self.out / name, aside / name)
                put_aside.append(name)
            for name in files:
                _sync(self.folder / name)
                _move(self.folder / name, self.out / name)
                moved.append(self.out / name)
        except BaseException:  # a move failed, or Ctrl-C: no mix of this run's files and an earlier one's
            for path in moved:
                with contextlib.suppress(OSError):
                    _move(path, self.folder / path.name)
            for name in put_aside:
                with contextlib.suppress(OSError):
                    _move(aside / name, self.out / name)
            shutil.rmtree(aside, ignore_errors=True)
            self._abandon(interrupted=isinstance(sys.exc_info()[1], KeyboardInterrupt), quiet=False)
            raise
        self.removed = [n for n in self.names if n in put_aside and n not in files]
        shutil.rmtree(aside, ignore_errors=True)
        self.folder.rmdir()

    def _abandon(self, interrupted: bool, quiet: bool) -> None:
        self.interrupted, self.stopped = interrupted, not quiet
        if interrupted or quiet or not any(self.folder.iterdir()):
            shutil.rmtree(self.folder, ignore_errors=True)
        else:
            self.kept = self.folder


def remove_leftovers(out: Path) -> list[Path]:
    """Remove the staging folders that runs into ``out`` left when they died (kill -9, a power cut):
    beside ``out`` and inside it; those of running processes stay."""
    where = Path(os.path.abspath(out))
    removed = remove_stale(where.parent, name=where.name)
    removed += remove_stale(where.parent, name="earlier." + where.name)
    if where.is_dir():
        removed += remove_stale(where, name=where.name) + remove_stale(where, name="earlier." + where.name)
    return removed


def _folder_for(out: Path) -> Path:
    """A new hidden folder beside ``out``, or inside it where its parent cannot be written (``--out .``
    in a home folder) or is another file system (``out`` a mount point): a move must be a rename."""
    where = Path(os.path.abspath(out))
    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        if where.exists() and _device(where) != _device(where.parent):
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(where))
        return make_private_folder(where.parent, where.name)
    except OSError:
        where.mkdir(parents=True, exist_ok=True)
        return make_private_folder(where, where.name)


def _device(path: Path) -> int:
    return os.stat(path).st_dev


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def _move(source: Path, target: Path) -> None:
    os.replace(source, target)  # readers see the earlier file or the whole new one


def _read_only(folder: Path) -> bool:
    """Whether ``folder`` is on a file system mounted read-only (where it can be told)."""
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (AttributeError, OSError):  # no statvfs on Windows
        return False


def _sync(path: Path) -> None:
    """Flush ``path`` to the disk, so that after the rename a crash leaves it whole."""
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())
