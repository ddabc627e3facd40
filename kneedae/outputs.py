"""Output files that appear whole or not at all, and JSON that is always valid.

A command writes its files into a :class:`Staging` folder beside its output folder and moves them
into place when it is done, the one that says the run is finished (``summary.json``, ``fit.json``)
last. A run that fails or is interrupted leaves none of its files, and removes an earlier run's
files of the same names: they would otherwise pass for the result of this one.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

__all__ = ["PLOT_FILES", "Staging", "finite", "json_text"]

#: The figures ``kneedae simulate`` writes (in PNG; ``--format`` changes the suffix only).
PLOT_FILES = ("motion.png", "ligament_forces.png", "contact_vs_flexion.png")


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
    folder is moved into ``out`` (``last`` at the end); on an exception nothing is moved, and the
    files of ``names`` that an earlier run left in ``out`` are removed (listed in :attr:`removed`),
    except for the exception types of ``keep_on`` (bad input found before any work).

    Parameters
    ----------
    out : str or Path
        The output folder; created, with its parents, when the files move in.
    names : iterable of str
        The files a run of this kind writes. An earlier run's files of these names that this run does
        not write are removed when it is done (an earlier figure must not sit beside a new summary).
    last : str, optional
        The file that marks the run as finished; an earlier one is removed before the others move.
    keep_on : tuple of exception types
        Exceptions after which an earlier run's files are left as they are.

    Raises
    ------
    OSError
        ``out`` or the folder beside it cannot be written (checked when the object is made, before
        any work).
    """

    def __init__(self, out: str | Path, names: Iterable[str] = (), last: str | None = None,
                 keep_on: tuple[type[BaseException], ...] = ()):
        self.out, self.names, self.last, self.keep_on = Path(out), tuple(names), last, keep_on
        self.removed: list[str] = []
        if self.out.exists() and not self.out.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(self.out))
        if self.out.exists() and not _writable(self.out):
            code = errno.EROFS if _read_only(self.out) else errno.EACCES
            raise PermissionError(code, os.strerror(code), str(self.out))
        self.folder = _folder_for(self.out)

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        if error is None:
            self._commit()
        else:
            self._abandon(keep=isinstance(error, self.keep_on))

    def final(self, path: str | Path) -> Path:
        """Where a file of the staging folder goes in ``out``."""
        return self.out / Path(path).name

    @property
    def note(self) -> str:
        """`` (removed the earlier a, b in out)``, or "" when nothing was removed."""
        return f" (removed the earlier {', '.join(self.removed)} in {self.out})" if self.removed else ""

    def _commit(self) -> None:
        moved: list[Path] = []
        cleared: list[str] = []  # the earlier finished mark, gone before the moves
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            files = sorted(p.name for p in self.folder.iterdir())
            if self.last in files:
                files.remove(self.last)
                files.append(self.last)
            stale = [n for n in self.names if n not in files and (self.out / n).exists()]
            if self.last is not None and self.last in files and (self.out / self.last).exists():
                (self.out / self.last).unlink()  # nothing looks finished while files move
                cleared.append(self.last)
            for name in stale:
                (self.out / name).unlink()
                self.removed.append(name)
            for name in files:
                _sync(self.folder / name)
                _move(self.folder / name, self.out / name)
                moved.append(self.out / name)
            self.folder.rmdir()
        except BaseException:  # a move failed, or Ctrl-C: no mix of this run's files and an earlier one's
            for path in moved:
                path.unlink(missing_ok=True)
            self.removed += cleared
            self._abandon(keep=False)
            raise

    def _abandon(self, keep: bool) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        if keep:
            return
        for name in self.names:
            try:
                (self.out / name).unlink()
            except FileNotFoundError:
                continue
            except OSError:  # a read-only folder: the earlier files stay, and are not said to be removed
                continue
            if name not in self.removed:
                self.removed.append(name)


def _folder_for(out: Path) -> Path:
    """A new hidden folder beside ``out``, or inside it where its parent cannot be written (``--out .``
    in a home folder) or is another file system (``out`` a mount point): a move must be a rename."""
    name, where = f".{out.name}.", Path(os.path.abspath(out))
    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        if where.exists() and _device(where) != _device(where.parent):
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(where))
        return Path(tempfile.mkdtemp(prefix=name, suffix=".partial", dir=where.parent))
    except OSError:
        where.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=name, suffix=".partial", dir=where))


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
