"""Compiled CasADi Functions: C code generation, a C compiler, and a cache of shared libraries on disk.

A group of Functions is written as one C file by :class:`casadi.CodeGenerator`, compiled into a
shared library by the machine's C compiler, and loaded back with :func:`casadi.external`. The
library is named after a hash of the generated source, the compiler command and flags and the
CasADi version, so anything that changes the code (the model's structure, a solver setting, a new
CasADi) gives a new library, and an unchanged one is found again by every later process instead of
being compiled again. A library is compiled in a private folder beside it (created exclusively) and
moved into place with :func:`os.replace`, so concurrent processes never see half a library. The
compiler runs in a process group of its own, killed as a group at the timeout and when the run ends
(Ctrl-C, SIGTERM, an exit) while it compiles: no ``cc1`` outlives the run.

Environment:

- ``KNEEDAE_CACHE_DIR``: the cache folder; default ``$XDG_CACHE_HOME/kneedae``, else
  ``~/.cache/kneedae``.
- ``CC``: the C compiler command (default: the first of ``gcc``, ``cc``, ``clang`` on the ``PATH``).
- ``KNEEDAE_COMPILE=0``: solvers built while it is set run the CasADi virtual machine (each solver
  reads it once, when it is made; 1 / true / yes / on or 0 / false / no / off, any other value refused then).
- ``KNEEDAE_COMPILE_TIMEOUT``: seconds a compilation may take (default 60) before it is abandoned
  for the uncompiled path, with one logged line.
- ``KNEEDAE_COMPILE_AFTER``: the solvers' default ``compile_after``, the steps a march runs on the virtual
  machine (counted over the processes of the cache folder) before its library is compiled (default
  :data:`COMPILE_AFTER`; 0 compiles before the first step). A library already in the cache is loaded at once.
  Compiling pays only for long or many runs:
  the paper's default run takes 0.06 to 0.1 s on the virtual machine and 0.01 to 0.02 s compiled, and
  compiling its march 0.6 to 1.1 s (:class:`WhenItPays`, ``studies/compile_policy_benchmark.py``).

Each library's size, SHA-256 and key (the hash in its name) are recorded beside it
(``<library>.so.sha256``) when it is compiled and checked before it is loaded: a truncated or altered
library, or one copied over another's name with its record (loading one can crash the process), is
compiled again, with one logged line.

State lives in a :class:`Libraries` object (the process has a default one, :func:`default_libraries`):
the libraries loaded, bounded in number, and the warnings given. When no compiler is found, or
compiling or loading fails, :meth:`Libraries.build` returns None and logs one line on the ``kneedae``
logger (once per object and cause); the callers then run uncompiled. Nothing here ever raises for a
missing compiler.

Compiled code is evaluated through :class:`casadi.FunctionBuffer` on numpy arrays in place
(:class:`Evaluator`): converting a 2000-column matrix between numpy and CasADi costs more than
the compiled arithmetic on it.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import logging
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

try:
    import fcntl
except ImportError:  # not POSIX: no lock, every process that passes the limit compiles
    fcntl = None  # type: ignore[assignment]

from .bounded import BoundedCache
from .files import remove_stale, replacing_path, write_atomic

LOG = logging.getLogger("kneedae")
CACHE_ENV = "KNEEDAE_CACHE_DIR"
COMPILE_ENV = "KNEEDAE_COMPILE"
TIMEOUT_ENV = "KNEEDAE_COMPILE_TIMEOUT"
AFTER_ENV = "KNEEDAE_COMPILE_AFTER"
#: Steps on the virtual machine before a march compiles: about a compilation's time in the virtual machine's
#: extra time per step (0.6 to 1.1 s against 13 to 23 us a step: a break-even of 32,000 to 56,000 steps,
#: studies/compile_policy_benchmark.py), so on a model like the paper's a process spends at most about twice the
#: better of the two choices.
COMPILE_AFTER = 50_000
#: Seconds on the virtual machine after which a march compiles whatever its steps: a structure whose steps cost
#: far more than the paper's (a load table of hundreds of rows is summed at every evaluation) passes the break-even
#: in far fewer steps. Only when compiling happens depends on it, never the numbers.
COMPILE_AFTER_SECONDS = 1.0
#: -ffp-contract=off: no fused multiply-add, so compiled results round exactly like CasADi's
#: virtual machine (gcc contracts by default on targets with FMA, e.g. arm64 or -march=native).
#: -O1, not -O2: gcc 12 compiles the generated code 1.5 to 2 times faster, and the compiled march and the
#: fit run as fast within the machine's noise, to the same bits (studies/benchmark.py, studies/fit_benchmark.py).
CFLAGS = ("-O1", "-fPIC", "-shared", "-ffp-contract=off")
#: Sizes of the compiled map / mapaccum Functions; a run of n columns is cut into these (greedy).
#: Powers of ten: CasADi nests mapaccum by tens, and each further size adds compile time.
SIZES = (1000, 100, 10, 1)



def cache_dir() -> Path:
    """The folder of compiled libraries (``KNEEDAE_CACHE_DIR``, else the XDG cache folder)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "kneedae"


#: The words ``KNEEDAE_COMPILE`` may hold (any case), and what each means.
SWITCH_WORDS = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}


def compile_enabled() -> bool:
    """Whether the solvers compile (``KNEEDAE_COMPILE``: 1 / true / yes / on, the default, or 0 / false / no / off).

    Raises
    ------
    ValueError
        Naming the variable and its value, when it is none of those words.
    """
    raw = os.environ.get(COMPILE_ENV, "1")
    word = raw.strip().lower() or "1"
    if word not in SWITCH_WORDS:
        raise ValueError(f"{COMPILE_ENV} = {raw!r}: expected one of {', '.join(SWITCH_WORDS)}")
    return SWITCH_WORDS[word]


def find_compiler() -> list[str] | None:
    """The C compiler command: ``CC`` if set (None when it is not found), else gcc, cc or clang."""
    if os.environ.get("CC"):
        command = shlex.split(os.environ["CC"])
        found = shutil.which(command[0]) if command else None
        return [found, *command[1:]] if found else None
    for name in ("gcc", "cc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    return None


class Libraries:
    """Compiled libraries: where they are cached on disk, the compiler, and those loaded here.

    Parameters
    ----------
    folder : Path, optional
        The disk cache; default :func:`cache_dir` (read when a library is first needed).
    max_loaded : int, default 64
        Libraries kept loaded in this process (least recently used dropped first).

    Attributes
    ----------
    stats : dict
        ``compiled`` and ``loaded``: libraries this object compiled, and found on disk.
    compile_seconds : float
        Wall time this object spent compiling (a first run's time is mostly this; later runs load the
        libraries from the cache).
    on_compile : callable, optional
        Called with one line (which library, where it goes) before each compilation: the command line prints
        it on stderr, so that a first run's compiling is not mistaken for its run time.
    """

    def __init__(self, folder: Path | None = None, max_loaded: int = 64):
        self.folder = folder
        self.max_loaded = max_loaded
        self.stats = {"compiled": 0, "loaded": 0}
        self.compile_seconds = 0.0
        self.on_compile: Callable[[str], None] | None = None
        self._loaded: BoundedCache[str, dict[str, ca.Function]] = BoundedCache(max_loaded)
        self._warned: set[str] = set()
        self._hung: set[str] = set()  # compilers that did not finish in time: not tried again by this object
        self._lock = threading.Lock()

    def clear(self) -> None:
        """Forget the loaded libraries and the warnings given (the files on disk stay)."""
        with self._lock:
            self._loaded.clear()
            self._warned.clear()

    def _warn_once(self, cause: str, detail: str) -> None:
        if cause not in self._warned:
            self._warned.add(cause)
            LOG.warning("kneedae: %s; running uncompiled (slower; KNEEDAE_COMPILE=0 silences this)", detail)

    def build(self, kind: str, functions: Sequence[ca.Function]) -> dict[str, ca.Function] | None:
        """The compiled versions of ``functions``, by name; None (and one logged line) when impossible.

        Parameters
        ----------
        kind : str
            A short label for the library's file name (``newmark``, ``outputs``, ...).
        functions : sequence of casadi.Function
            Generated together into one C file; their names must be distinct.

        Returns
        -------
        dict of str to casadi.Function, or None
            External Functions loaded from the cached library, or None when no compiler is found,
            or compiling or loading failed.
        """
        return self._build(kind, functions)[0]

    def _build(self, kind: str, functions: Sequence[ca.Function]) -> tuple[dict[str, ca.Function] | None, str]:
        """:meth:`build`, and the digest of the library's source ("" where there is no compiler to key it)."""
        compiler = find_compiler()
        if compiler is None:
            cc = os.environ.get("CC")
            self._warn_once("compiler", f"C compiler {cc!r} (from CC) not found" if cc else "no C compiler found")
            return None, ""
        if shlex.join(compiler) in self._hung:
            return None, ""
        source, digest = _source(kind, functions, compiler)
        with self._lock:
            found = self._loaded.get(digest)
            if found is not None:
                return found, digest
            folder = self.folder if self.folder is not None else cache_dir()
            path = folder / f"kneedae_{kind}_{digest}.so"
            try:
                loaded = self._load_or_compile(compiler, source, folder, path, functions, digest, kind)
            except (OSError, RuntimeError, subprocess.SubprocessError) as err:
                if isinstance(err, CompileTimeout):
                    self._hung.add(shlex.join(compiler))
                self._warn_once("build", f"compiling the {kind} functions failed ({_first_line(err)})")
                return None, digest
            return self._remember(digest, loaded), digest

    def build_from_recipe(self, kind: str, recipe: bytes, signatures: Mapping[str, Signature],
                          make: Callable[[], Sequence[ca.Function]]) -> dict[str, ca.Function] | None:
        """:meth:`build` of ``make()``, without calling ``make`` when the library it gives is cached.

        Building and generating the C source of large mapped Functions costs a tenth of a second in every
        process, so a library is also found by its recipe: ``recipe`` must determine what ``make`` returns
        (the serialised Functions it maps, and the code that maps them), and names the library built from
        it last in a small index file beside it (``kneedae_<kind>_<recipe digest>.recipe``). A missing,
        unreadable or stale index, or a damaged library, falls back to :meth:`build`, which is keyed by
        the C source itself.

        Parameters
        ----------
        kind : str
        recipe : bytes
        signatures : mapping of str to (input shapes, output shapes)
            The Functions ``make`` returns, by name (the library's symbols): a library of the index whose
            Functions have other shapes is not used (a check against a recipe that missed a change).
        make : callable
            Builds the Functions.
        """
        found, index = self._find_indexed(kind, recipe, signatures)
        if found is not None:
            return found
        built, digest = self._build(kind, make())
        if built is not None and index is not None:
            with contextlib.suppress(OSError):  # only a shortcut: the library is found by its source anyway
                write_atomic(index, digest + "\n")
        return built

    def find_from_recipe(self, kind: str, recipe: bytes, signatures: Mapping[str, Signature]
                         ) -> dict[str, ca.Function] | None:
        """The library of a recipe where it is cached (loaded here or on disk), else None: nothing is compiled."""
        return self._find_indexed(kind, recipe, signatures)[0]

    def tally_path(self, kind: str, recipe: bytes) -> Path | None:
        """The file that counts a recipe's work on the virtual machine over this folder's processes
        (``kneedae_<kind>_<recipe digest>.tally``: steps and seconds, :class:`WhenItPays`); None without a
        compiler."""
        return self._recipe_file(kind, recipe, ".tally")

    def _recipe_file(self, kind: str, recipe: bytes, suffix: str) -> Path | None:
        """``kneedae_<kind>_<recipe digest><suffix>`` in the cache folder; None without a compiler."""
        compiler = find_compiler()
        if compiler is None:
            return None
        folder = self.folder if self.folder is not None else cache_dir()
        return folder / f"kneedae_{kind}_{_recipe_digest(kind, recipe, compiler)}{suffix}"

    def _find_indexed(self, kind: str, recipe: bytes, signatures: Mapping[str, Signature]
                      ) -> tuple[dict[str, ca.Function] | None, Path | None]:
        """The library the recipe's index names, if it loads, and the index's path (None without a compiler)."""
        compiler = find_compiler()
        index = self._recipe_file(kind, recipe, ".recipe")
        if index is None or compiler is None or shlex.join(compiler) in self._hung:
            return None, None
        return self._load_indexed(kind, index.parent, index, signatures), index

    def _load_indexed(self, kind: str, folder: Path, index: Path, signatures: Mapping[str, Signature]
                      ) -> dict[str, ca.Function] | None:
        try:
            with open(index, "rb") as handle:
                digest = handle.read(64).decode("ascii").strip()
        except (OSError, UnicodeDecodeError):
            return None
        if not re.fullmatch(r"[0-9a-f]{24}", digest):
            return None
        with self._lock:
            found = self._loaded.get(digest)
            if found is not None:
                return found
            path = folder / f"kneedae_{kind}_{digest}.so"
            if not path.exists() or _damage(path, digest) is not None:
                return None
            try:
                loaded = {name: ca.external(name, str(path)) for name in signatures}
            except RuntimeError:
                return None
            if any(signature(loaded[name]) != tuple(map(tuple, shapes)) for name, shapes in signatures.items()):
                return None
            self.stats["loaded"] += 1
            return self._remember(digest, loaded)

    def _remember(self, digest: str, loaded: dict[str, ca.Function]) -> dict[str, ca.Function]:
        """Keep a loaded library (under the lock), the least recently used dropped beyond :attr:`max_loaded`."""
        return self._loaded.put(digest, loaded)

    def _load_or_compile(self, compiler: list[str], source: str, folder: Path, path: Path,
                         functions: Sequence[ca.Function], key: str, kind: str = "") -> dict[str, ca.Function]:
        if path.exists():
            damage = _damage(path, key)  # checked before the loader maps the file: a truncated library crashes it
            if damage is None:
                try:
                    loaded = _load(path, functions)
                    self.stats["loaded"] += 1
                    return loaded
                except RuntimeError as err:
                    damage = _first_line(err)
            if damage:
                LOG.warning("kneedae: the cached library %s is damaged (%s); compiling it again", path.name, damage)
            path.unlink(missing_ok=True)
        if self.on_compile is not None:
            self.on_compile(f"compiling the model's {kind or 'C'} functions into C code, once: later runs load "
                            f"them from {folder}")
        start = time.perf_counter()
        try:
            _compile(compiler, source, folder, path, key)
        finally:
            self.compile_seconds += time.perf_counter() - start
        loaded = _load(path, functions)
        self.stats["compiled"] += 1
        return loaded


_DEFAULT: Libraries | None = None


def default_libraries() -> Libraries:
    """The process's default :class:`Libraries` (the one :func:`kneedae.default_cache` uses)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Libraries()
    return _DEFAULT


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


class CompileTimeout(RuntimeError):
    """The C compiler did not finish within :func:`compile_timeout`."""


def compile_timeout() -> float:
    """Seconds a compilation may take before it is abandoned (``KNEEDAE_COMPILE_TIMEOUT``, default 60).

    Raises
    ------
    ValueError
        Naming the variable and its value, when it is not a positive number of seconds.
    """
    raw = os.environ.get(TIMEOUT_ENV, "").strip()
    if not raw:
        return 60.0
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{TIMEOUT_ENV} = {raw!r}: expected a positive number of seconds")
    return value


def compile_after() -> int:
    """Steps a march runs uncompiled before it compiles (``KNEEDAE_COMPILE_AFTER``, default :data:`COMPILE_AFTER`).

    Raises
    ------
    ValueError
        Naming the variable and its value, when it is not a whole number >= 0.
    """
    raw = os.environ.get(AFTER_ENV, "").strip()
    if not raw:
        return COMPILE_AFTER
    if not raw.isdigit():
        raise ValueError(f"{AFTER_ENV} = {raw!r}: expected a whole number >= 0 (steps on the virtual machine "
                         "before a march compiles)")
    return int(raw)


class WhenItPays:
    """A library of a recipe (:meth:`Libraries.build_from_recipe`) loaded at once where it is cached, else
    compiled once its march has run ``after`` steps, or :data:`COMPILE_AFTER_SECONDS`, on the virtual machine,
    counted over the processes of one cache folder: each process adds its steps and seconds to the recipe's tally
    file (:meth:`Libraries.tally_path`), so that the command line's short runs, each far below the break-even
    alone, compile their march once they have passed it together, and every later one loads it.

    The virtual machine and the compiled code give the same numbers (``-ffp-contract=off``), so a run may
    switch between two of its pieces. ``functions`` is None until the library is loaded.

    The tally is a hint, written in place in lines of one width (a few microseconds; two processes that write it at
    once lose one's steps, and a damaged tally counts from zero). A process that passes the limit compiles only if
    it holds the tally's lock (``.lock`` beside it, :func:`fcntl.flock`, released by the kernel when the process
    ends, however it ends), so that processes running at once, a sweep's workers, compile once; the others go on
    uncompiled and load the library once it is there. A build that fails marks the tally ``failed`` for
    :data:`TALLY_FAILED_SECONDS`, so that a missing or hanging compiler is not tried by every later process. Steps
    a process could not write are kept and counted by it.

    Parameters
    ----------
    libraries : Libraries
    kind, recipe, signatures, make
        As :meth:`Libraries.build_from_recipe` takes them.
    after : int or None
        Steps before compiling (0: at once); None: never compiled, nor looked for in the cache.
    """

    def __init__(self, libraries: Libraries, kind: str, recipe: bytes, signatures: Mapping[str, Signature],
                 make: Callable[[], Sequence[ca.Function]], after: int | None):
        self._libraries, self._args = libraries, (kind, recipe, signatures, make)
        self._after = -1 if after is None else after  # steps before compiling; -1: never
        self._tried = False  # one try in a process: a failed build logs its line and the caller stays uncompiled
        self._unsaved = (0, 0.0)  # steps and seconds on the virtual machine not yet in the tally
        self._tally: Path | None = None
        self._evaluators: dict[str, Evaluator] = {}
        self.functions: dict[str, ca.Function] | None = None
        if after is not None:
            self.functions = libraries.find_from_recipe(kind, recipe, signatures)
            if self.functions is None and after == 0:
                self._build()
            elif self.functions is None:
                self._tally = libraries.tally_path(kind, recipe)

    def ran(self, steps: int, seconds: float) -> None:
        """Count ``steps`` run uncompiled in ``seconds``; compile when the tally (all processes' work) reaches a
        limit, or load the library another process has compiled meanwhile."""
        if self.functions is not None or self._tried or self._after <= 0:
            return
        tally = _read_tally(self._tally)
        if tally.failed:
            return
        unsaved = self._unsaved[0] + steps, self._unsaved[1] + seconds
        total = tally.steps + unsaved[0], tally.seconds + unsaved[1]
        if total[0] < self._after and total[1] < COMPILE_AFTER_SECONDS:
            self._unsaved = (0, 0.0) if _write_tally(self._tally, *total) else unsaved
            return
        self._unsaved = unsaved
        kind, recipe, signatures, _ = self._args
        self.functions = self._libraries.find_from_recipe(kind, recipe, signatures)  # compiled by another process
        if self.functions is not None:
            return
        with _claimed(self._tally) as mine:
            if mine:
                self._build()
                if self.functions is None:
                    _write_tally(self._tally, 0, 0.0, failed=True)

    def evaluator(self, name: str) -> Evaluator:
        """The loaded library's Function ``name`` as an :class:`Evaluator` (made once; only once ``functions`` is
        set)."""
        found = self._evaluators.get(name)
        if found is None:
            assert self.functions is not None
            found = self._evaluators[name] = Evaluator(self.functions[name])
        return found

    def _build(self) -> None:
        self._tried = True
        self.functions = self._libraries.build_from_recipe(*self._args)


#: The width of a tally's line (its text padded with blanks, then a newline).
TALLY_WIDTH = 63
#: How long a tally marked ``failed`` (its recipe's build failed) keeps processes from trying to compile it (s).
TALLY_FAILED_SECONDS = 86_400.0


@dataclass(frozen=True)
class _Tally:
    steps: int = 0
    seconds: float = 0.0
    failed: bool = False


def _read_tally(path: Path | None) -> _Tally:
    """What a recipe's tally file holds: ``STEPS SECONDS``, or ``failed TIME``; nothing where it is missing,
    unreadable or damaged."""
    if path is None:
        return _Tally()
    try:
        with open(path, "rb") as handle:
            first, second = handle.read(TALLY_WIDTH + 1).decode("ascii").split()
        if first == "failed":
            return _Tally(failed=0 <= time.time() - float(second) < TALLY_FAILED_SECONDS)
        steps, seconds = int(first), float(second)
    except (OSError, ValueError, UnicodeDecodeError):
        return _Tally()
    return _Tally(steps, seconds) if steps >= 0 and 0 <= seconds < math.inf else _Tally()


def _write_tally(path: Path | None, steps: int, seconds: float, failed: bool = False) -> bool:
    """Write a tally in place (a hint: a folder that cannot be written keeps none); whether it was written."""
    if path is None:
        return False
    # One width whatever the numbers, so that a reader between the write and the truncation never reads a longer
    # text's tail after a shorter one.
    text = (f"failed {time.time()!r}" if failed else f"{steps} {seconds!r}").ljust(TALLY_WIDTH) + "\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            os.pwrite(fd, text.encode(), 0)
            os.ftruncate(fd, len(text))
        finally:
            os.close(fd)
    except OSError:
        return False
    return True


@contextlib.contextmanager
def _claimed(tally: Path | None) -> Iterator[bool]:
    """Whether this process may compile the tally's recipe now: it holds the lock beside the tally (``.lock``,
    :func:`fcntl.flock`, which the kernel releases when the block ends or the process dies, so that no lock is
    ever stale), released when the block ends; True where there is no tally, no ``fcntl`` or a folder that cannot
    be written (nobody else can hold it there)."""
    if tally is None or fcntl is None:
        yield True
        return
    lock = tally.with_name(tally.name + ".lock")
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_WRONLY | os.O_CREAT, 0o644)
    except OSError:
        yield True
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held by another process, which compiles it now
            yield False
            return
        yield True
    finally:
        os.close(fd)  # releases the lock


def _record(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _damage(path: Path, key: str) -> str | None:
    """Why a cached library cannot be trusted (its size or hash differ from the record written beside it
    when it was compiled, or the record is of another library: a file copied over this one), "" when there
    is no record (a library of an older kneedae, or a compilation cut short between the two renames:
    compiled again without a word), or None."""
    try:
        fields = _record(path).read_text().split()
        size = path.stat().st_size
    except (OSError, ValueError):
        return ""
    if len(fields) != 3:
        return ""
    size_text, digest, built_for = fields
    if built_for != key:
        return f"it was built for another model's structure (key {built_for[:12]}, this one {key[:12]})"
    if not size_text.isdigit() or size != int(size_text):
        return f"{size} bytes, {size_text} when it was compiled"
    if _digest(path) != digest:
        return "its SHA-256 differs from the one recorded when it was compiled"
    return None


#: Process groups of compilers running now: killed when the process exits, however it exits.
_RUNNING: set[int] = set()


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(OSError):
        os.killpg(pgid, signal.SIGKILL)


@atexit.register
def _kill_running_compilers() -> None:
    for pgid in list(_RUNNING):
        _kill_group(pgid)


def run_compiler(command: Sequence[str], timeout: float) -> subprocess.CompletedProcess:
    """Run ``command`` in a process group of its own, the whole group (``cc1``, ``as``, ``ld`` with the
    driver) killed at ``timeout`` and whenever this call ends by an exception (Ctrl-C, SIGTERM) or the
    process exits while it runs.

    Raises
    ------
    CompileTimeout
        It did not finish within ``timeout`` seconds.
    """
    posix = os.name == "posix"
    process = subprocess.Popen(list(command), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=posix)
    if posix:
        _RUNNING.add(process.pid)  # the new session's group id is the driver's pid
    try:
        try:
            out, err = process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise CompileTimeout(f"{Path(command[0]).name} did not finish within {timeout:g} s") from None
    finally:
        if posix:
            _kill_group(process.pid)  # what is left of the group (nothing, after a normal exit)
            _RUNNING.discard(process.pid)
        else:
            process.kill()
        with contextlib.suppress(Exception):
            process.communicate(timeout=5)
    return subprocess.CompletedProcess(list(command), process.returncode, out, err)


def _compile(compiler: list[str], source: str, folder: Path, path: Path, key: str) -> None:
    """Compile ``source`` into ``path`` in a private folder (created exclusively in ``folder``) and move it
    in with an atomic rename, then record its size, hash and ``key`` beside it (``<library>.sha256``)."""
    folder.mkdir(parents=True, exist_ok=True)
    remove_stale(folder, every_folder=True)  # what compilations killed with -9 left
    timeout = compile_timeout()
    with replacing_path(path) as so_file:
        c_file = so_file.with_suffix(".c")
        c_file.write_text(source)
        done = run_compiler([*compiler, *CFLAGS, str(c_file), "-o", str(so_file), "-lm"], timeout)
        if done.returncode != 0:
            raise RuntimeError(f"{Path(compiler[0]).name} exit status {done.returncode}: "
                               f"{(done.stderr.strip().splitlines() or [''])[0]}")
        record = f"{so_file.stat().st_size} {_digest(so_file)} {key}\n"
    write_atomic(_record(path), record)


def _source(kind: str, functions: Sequence[ca.Function], compiler: list[str]) -> tuple[str, str]:
    """The C source of ``functions`` and the digest that keys its library (with the CasADi version, the
    compiler and its flags)."""
    gen = ca.CodeGenerator(f"kneedae_{kind}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    key = "\n".join([ca.CasadiMeta.version(), shlex.join(compiler), " ".join(CFLAGS), source])
    return source, hashlib.sha256(key.encode()).hexdigest()[:24]


#: Input and output shapes of a Function: ``((rows, columns) of each input), ((rows, columns) of each output)``.
Signature = tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]]
#: This file's digest, in every recipe: a change of how the C source is generated builds the libraries again.
_THIS_MODULE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


def signature(function: ca.Function) -> Signature:
    """The shapes of ``function``'s inputs and outputs."""
    def shape(size: Sequence[int]) -> tuple[int, int]:
        return int(size[0]), int(size[1])

    return (tuple(shape(function.size_in(i)) for i in range(function.n_in())),
            tuple(shape(function.size_out(i)) for i in range(function.n_out())))


def _recipe_digest(kind: str, recipe: bytes, compiler: list[str]) -> str:
    head = "\n".join([ca.CasadiMeta.version(), shlex.join(compiler), " ".join(CFLAGS), _THIS_MODULE_DIGEST, kind,
                      ""]).encode()
    return hashlib.sha256(head + recipe).hexdigest()[:24]


def _load(path: Path, functions: Sequence[ca.Function]) -> dict[str, ca.Function]:
    return {f.name(): ca.external(f.name(), str(path)) for f in functions}


class Evaluator:
    """Evaluate a (compiled) Function on caller-owned numpy arrays, without conversions.

    Each argument and result must be a C-contiguous float64 array holding the Function's input or
    output nonzeros in column-major order: an ``(n, k)`` C array is a ``k x n`` CasADi matrix.
    One evaluation at a time (a lock): the FunctionBuffer holds one set of work vectors.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._buffer, self._evaluate = function.buffer()
        self._lock = threading.Lock()

    def __call__(self, args: Sequence[np.ndarray], results: Sequence[np.ndarray]) -> None:
        with self._lock:
            bind(self._buffer, args, results)
            self._evaluate()
            if self._buffer.ret() != 0:
                raise RuntimeError(f"compiled {self.function.name()} returned {self._buffer.ret()}")


def bind(buffer: ca.FunctionBuffer, args: Sequence[np.ndarray], results: Sequence[np.ndarray]) -> None:
    """Point a FunctionBuffer's inputs and outputs at C-contiguous float64 arrays (no copies)."""
    # CasADi's typemap takes a memoryview and fills in the byte size its stub lists as an argument.
    for i, a in enumerate(args):
        buffer.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
    for i, r in enumerate(results):
        buffer.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]


def pieces(n: int, sizes: Sequence[int] = SIZES) -> list[tuple[int, int]]:
    """``(start, size)`` pieces of ``range(n)``, each size one of ``sizes`` (largest first)."""
    out, start = [], 0
    for size in sizes:
        while n - start >= size:
            out.append((start, size))
            start += size
    return out


class ChunkedMap:
    """A Function evaluated over any number of columns with compiled maps of the sizes :data:`SIZES`.

    Parameters
    ----------
    evaluators : dict of int to Evaluator
        One map per size: mapped inputs first (one column per point), then the shared ones.
    """

    def __init__(self, evaluators: dict[int, Evaluator]):
        self.evaluators = evaluators

    def __call__(self, mapped: Sequence[np.ndarray], shared: Sequence[np.ndarray], out: np.ndarray) -> np.ndarray:
        """Fill ``out`` (n, m) from ``mapped`` arrays (n, k_i), all C-contiguous; returns ``out``."""
        n = out.shape[0]
        for start, size in pieces(n):
            stop = start + size
            self.evaluators[size]([a[start:stop] for a in mapped] + list(shared), [out[start:stop]])
        return out


def by_columns(f: ca.Function, n: int, *args: Any) -> Any:
    """``f`` on each of the ``n`` columns of its arguments (an argument of ``f``'s own width is the same for every
    column), on the virtual machine: what ``f.map(n)(*args)`` gives, without building the map, whose
    construction costs time in proportion to ``n`` (60 ms at 20,000 columns, more than the evaluation). With
    ``n == 0``, outputs of no columns (CasADi has no map of none)."""
    if n == 0:
        empty = [ca.DM(f.size1_out(i), 0) for i in range(f.n_out())]
        return empty[0] if f.n_out() == 1 else empty
    return f(*args)


def mapped_functions(f: ca.Function, name: str, n_shared: int) -> list[ca.Function]:
    """``f`` mapped (serially) over each size of :data:`SIZES`; its last ``n_shared`` inputs not mapped."""
    n_in = f.n_in()
    shared = list(range(n_in - n_shared, n_in))
    return [f.map(f"{name}_{size}", "serial", size, shared, []) for size in SIZES]


def chunked_map(compiled: dict[str, ca.Function], name: str) -> ChunkedMap:
    """The :class:`ChunkedMap` of the Functions made by :func:`mapped_functions` and compiled."""
    return ChunkedMap({size: Evaluator(compiled[f"{name}_{size}"]) for size in SIZES})


class MapWhenItPays:
    """A one-output Function over any number of columns: on the virtual machine, and by compiled maps
    (:func:`mapped_functions`, :class:`ChunkedMap`) once they pay (:class:`WhenItPays`, each column counted as a
    step). The same numbers either way.

    Parameters
    ----------
    libraries : Libraries
    f : casadi.Function
        One output; its last ``n_shared`` inputs are the same for every column.
    name : str
        The library's kind and the mapped Functions' stem.
    n_shared : int
    after : int or None
        Columns evaluated before compiling (0: at once); None: never compiled.
    """

    def __init__(self, libraries: Libraries, f: ca.Function, name: str, n_shared: int, after: int | None):
        if f.n_out() != 1:
            raise ValueError(f"{f.name()}: one output expected, got {f.n_out()}")
        self._f, self._name = f, name
        n_in = f.n_in()

        def mapped(size: int) -> Signature:
            ins = tuple((int(f.size1_in(i)), int(f.size2_in(i)) * (size if i < n_in - n_shared else 1))
                        for i in range(n_in))
            return ins, ((int(f.size1_out(0)), int(f.size2_out(0)) * size),)

        signatures = {f"{name}_{size}": mapped(size) for size in SIZES}
        recipe = b"\n".join([f.serialize().encode(), repr((n_shared, SIZES)).encode()])
        self._library = WhenItPays(libraries, name, recipe, signatures,
                                   lambda: mapped_functions(f, name, n_shared), after)
        self._compiled: ChunkedMap | None = None

    @property
    def compiled(self) -> bool:
        return self._library.functions is not None

    def __call__(self, mapped: Sequence[np.ndarray], shared: Sequence[np.ndarray], out: np.ndarray) -> np.ndarray:
        """Fill ``out`` (n, m) from ``mapped`` arrays (n, k_i), all C-contiguous; returns ``out``."""
        built = self._library.functions
        if built is not None:
            if self._compiled is None:
                self._compiled = chunked_map(built, self._name)
            return self._compiled(mapped, shared, out)
        start = time.perf_counter()
        out[:] = np.array(self._f(*(a.T for a in mapped), *shared)).T
        self._library.ran(out.shape[0], time.perf_counter() - start)
        return out
