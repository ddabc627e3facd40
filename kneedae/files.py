"""The one way kneedae writes a file: a new temporary file beside the target, renamed over it when whole.

Every temporary file and folder is created *exclusively* (:func:`tempfile.mkstemp` /
:func:`tempfile.mkdtemp`: ``O_CREAT | O_EXCL``, so a symbolic link or any file planted at its name is
never followed or overwritten; another name is drawn instead), in the target's own folder (so the rename
is atomic: a reader sees the earlier file or the whole new one). Temporary names carry the writing
process's id, ``.NAME.PID.XXXXXXXX.tmp``, so that the next writer into the same folder removes those
of a process that died (kill -9) and leaves those of a running one alone (:func:`remove_stale`). A finished
file has the mode a plain ``open()`` gives it: a new one 0666 less the umask (not mkstemp's 0600), a rewritten one
the mode of the file it replaces (:func:`new_file_mode`).

Inputs are read through :func:`read_bounded` / :func:`read_text`, which start with :func:`check_input`: a
FIFO, socket or device given as a file would block a read forever or never end, so it is refused in one
line before it is opened; and they read at most the input's limit plus one byte, so that a huge file is
refused rather than read.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import secrets
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = ["InputError", "check_input", "make_private_folder", "read_bounded", "read_limited", "read_text",
           "remove_stale", "replacing", "replacing_path", "running", "write_atomic"]

#: A temporary file of :func:`replacing` (group 1: the writer's process id).
TEMPORARY = re.compile(r"\..+\.(\d+)\.[^.]+\.tmp")
#: A staging or build folder of :func:`make_private_folder` (group 1: the process id).
PRIVATE = re.compile(r"\..*\.(\d+)\.[^.]+\.partial")


def temporary_prefix(path: Path) -> str:
    """The start of the temporary names for ``path``: hidden, then its name and this process's id."""
    return f".{path.name}.{os.getpid()}."


@contextlib.contextmanager
def replacing(path: str | Path, sync: bool = True) -> Iterator[BinaryIO]:
    """A new, exclusively created temporary file that replaces ``path`` when the block ends.

    Parameters
    ----------
    path : str or Path
        The file to write; its folder must exist.
    sync : bool, default True
        Flush the file to the disk before the rename (a crash then leaves the old file or the new one).

    Yields
    ------
    binary file
        Open for writing.

    Raises
    ------
    OSError
        Naming ``path`` (not the hidden temporary); ``path`` is left as it was and the temporary removed,
        on this or any other error (Ctrl-C included).
    """
    target = Path(path)
    tmp = ""
    try:
        fd, tmp = tempfile.mkstemp(prefix=temporary_prefix(target), suffix=".tmp", dir=target.parent)
        with os.fdopen(fd, "wb") as handle:
            _give_mode(handle.fileno(), target)
            yield handle
            handle.flush()
            if sync:
                os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException as err:
        if tmp:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(err, OSError) and err.errno is not None:
            raise OSError(err.errno, err.strerror, str(target)) from None
        raise


#: The flags of a probe file: created exclusively, never through a link (as :func:`tempfile.mkstemp` creates).
_EXCLUSIVE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)
@functools.lru_cache(maxsize=64)
def new_file_mode(folder: str) -> int:
    """The mode ``open()`` gives a new file in ``folder``: learnt once a folder from a probe file created with
    0666 for the umask (and the folder's default ACL) to narrow, then removed. The umask is never set, so no other
    thread's file meets a changed one."""
    for _ in range(tempfile.TMP_MAX):
        probe = os.path.join(folder, f".probe.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(probe, _EXCLUSIVE, 0o666)
        except FileExistsError:
            continue
        try:
            return stat.S_IMODE(os.fstat(fd).st_mode)
        finally:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(probe)
    return 0o600


def _give_mode(fd: int, target: Path) -> None:
    """The temporary ``fd`` (mkstemp's 0600) given the mode the finished file should have: that of the file it
    replaces (a rewrite keeps what its owner set), else the mode ``open()`` gives a new file. Only a regular file's,
    and where the file system takes no mode the temporary keeps its own."""
    with contextlib.suppress(OSError):
        if not hasattr(os, "fchmod") or not stat.S_ISREG(os.fstat(fd).st_mode):
            return
        try:
            mode = stat.S_IMODE(os.stat(target).st_mode)
        except FileNotFoundError:
            mode = new_file_mode(os.fspath(target.parent))
        os.fchmod(fd, mode)


def write_atomic(path: str | Path, data: bytes | str, sync: bool = True) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` through :func:`replacing`; returns ``path``."""
    with replacing(path, sync) as handle:
        handle.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


@contextlib.contextmanager
def replacing_path(path: str | Path) -> Iterator[Path]:
    """A path to write (by another program: a compiler, ffmpeg) in a new private folder beside ``path``,
    moved over ``path`` when the block ends; on any error the folder is removed and ``path`` left as it was.

    The folder is created exclusively (:func:`make_private_folder`, mode 0700), so nothing can be planted
    at the path the writer is given.
    """
    target = Path(path)
    folder = make_private_folder(target.parent, target.name)
    try:
        inner = folder / target.name
        yield inner
        os.replace(inner, target)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def make_private_folder(beside: Path, name: str) -> Path:
    """A new folder ``.NAME.PID.XXXXXXXX.partial`` in ``beside``, created exclusively, mode 0700."""
    return Path(tempfile.mkdtemp(prefix=f".{name}.{os.getpid()}.", suffix=".partial", dir=beside))


def running(pid: int) -> bool:
    """Whether process ``pid`` is alive (this one is; on a system without signals, none other is)."""
    if pid == os.getpid():
        return True
    if os.name != "posix":  # os.kill(pid, 0) would end the process on Windows
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # it exists (another user's)
        return True
    return True


def remove_stale(folder: Path, name: str | None = None, every_folder: bool = False) -> list[Path]:
    """Remove the temporary files (and private folders) in ``folder`` of processes no longer running.

    Parameters
    ----------
    folder : Path
    name : str, optional
        Only the private folders made for this name (:func:`make_private_folder`); the temporary files
        of :func:`replacing` are removed whatever their name.
    every_folder : bool, default False
        Remove the private folders of dead processes whatever their name (a cache folder's).

    Returns
    -------
    list of Path
        What was removed.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith("."):
            continue
        file_match = TEMPORARY.fullmatch(entry.name)
        folder_match = PRIVATE.fullmatch(entry.name)
        if folder_match and not every_folder and (name is None or not entry.name.startswith(f".{name}.")):
            folder_match = None
        match = file_match or folder_match
        if match is None or running(int(match.group(1))):
            continue
        path = Path(entry.path)
        with contextlib.suppress(OSError):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(path)
            else:
                path.unlink()
            removed.append(path)
    return removed


class InputError(ValueError):
    """A file given as input that is not a regular file (what it is, in one line)."""


def check_input(path: str | Path) -> Path:
    """``path``, once it is known to be a regular file (a symbolic link to one is followed).

    Raises
    ------
    InputError
        It is a FIFO, socket or device (a read of it would block, or never end). A missing or
        unreadable file is left to the open that follows, which names its reason.
    """
    target = Path(path)
    try:
        mode = os.stat(target).st_mode
    except OSError:  # missing or unreadable: the open that follows says why, as it always did
        return target
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):  # a folder: the open says "Is a directory"
        return target
    kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else
            "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")
    raise InputError(f"is {kind}, not a regular file; give a file")


def read_bounded(path: str | Path, limit: int, what: str) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    Parameters
    ----------
    path : str or Path
    limit : int
        Bytes at most; only ``limit + 1`` are ever read (so ``/dev/zero`` is refused, not read).
    what : str
        The input's name in the message of a file over the limit (``"parameter file"``).

    Raises
    ------
    InputError
        One line without the path: ``cannot read (No such file or directory)``, ``is a FIFO (named pipe),
        not a regular file; give a file``, ``larger than 1 MiB, the limit of a parameter file``.
    """
    try:
        return read_limited(path, limit)
    except InputError as err:
        if err.args and err.args[0] == _OVER_LIMIT:
            size = f"{limit // 2**20} MiB" if limit >= 2**20 else f"{limit:,} bytes"
            raise InputError(f"larger than {size}, the limit of a {what}") from None
        raise
    except OSError as err:
        raise InputError(f"cannot read ({err.strerror or err})") from None
    except ValueError as err:  # a NUL byte in the path
        raise InputError(f"cannot read ({err})") from None


_OVER_LIMIT = "larger than its limit"


def read_limited(path: str | Path, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes, reading at most ``limit + 1`` (so ``/dev/zero`` is
    refused, not read): what :func:`read_bounded` reads, with the open's own errors, for the files kneedae
    writes and reads back (a sweep's chunks and records), whose callers tell a missing file from others.

    Raises
    ------
    OSError
        The open or the read failed (``FileNotFoundError`` for a missing file).
    InputError
        Not a regular file (:func:`check_input`), or more than ``limit`` bytes (``larger than its limit``).
    """
    check_input(path)
    with open(path, "rb") as handle:
        data = handle.read(limit + 1)
    if len(data) > limit:
        raise InputError(_OVER_LIMIT)
    return data


def read_text(path: str | Path, limit: int, what: str) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes (a byte-order mark, as spreadsheet
    programs write "CSV UTF-8", dropped).

    Raises
    ------
    InputError
        As :func:`read_bounded`'s, or ``not UTF-8 text (byte 0xe9 at offset 27)``.
    """
    data = read_bounded(path, limit, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputError(f"not UTF-8 text (byte 0x{err.object[err.start]:02x} at offset {err.start})") from None
