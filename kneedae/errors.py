"""Every error kneedae raises on purpose, under one base class.

``str(err)`` is always one line that names what is wrong (a key and its value, a time and a cause),
so that the command line can print it as it is. A message names an option through :func:`option`: as the
command line spells it (``--dt 5e-05``) while :func:`on_the_command_line` holds, as a Python keyword
(``dt=5e-05``) otherwise, so that errors from the Python API never name a command-line flag.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

# Whether messages are worded for the command line (held by its main while a command runs; a plain flag
# rather than a context variable, so that the threads a command starts word them alike), and the flags of the
# command that runs (None: any).
_command_line = False
_flags: dict[str, frozenset[str] | None] | None = None


@contextlib.contextmanager
def on_the_command_line(held: bool = True, flags: Iterable[str] | Mapping[str, Iterable[str] | None] | None = None
                        ) -> Iterator[None]:
    """Messages built meanwhile name options as the command line spells them (:func:`option`); with ``held``
    False, as Python does: a unit of work whose messages must read the same wherever it runs (a sweep's chunk,
    in this process or in a worker's). ``flags``: the options of the command that runs (its parser's), each with
    the values it takes where it takes a choice (a mapping; None: any value), so that an option it does not have is
    named as Python takes it, never as a flag it would refuse."""
    global _command_line, _flags
    before = _command_line, _flags
    if flags is None:
        table = None
    elif isinstance(flags, Mapping):
        table = {f: None if c is None else frozenset(map(str, c)) for f, c in flags.items()}
    else:
        table = dict.fromkeys(flags)
    _command_line, _flags = held, table
    try:
        yield
    finally:
        _command_line, _flags = before


def worded_for_command_line() -> bool:
    """Whether messages built now are for the command line (:func:`on_the_command_line`)."""
    return _command_line


def _has(flag: str) -> bool:
    return _command_line and offered(flag)


def option(name: str, value: Any = None, *, flag: str | None = None, flag_value: Any = None) -> str:
    """An option as a message names it: ``--name value`` on the command line (:func:`on_the_command_line`;
    ``flag`` where the flag is not the keyword with hyphens, ``flag_value`` where the command line writes the
    value otherwise; a switch's True not written), ``name=value`` from Python, and from a command that has no
    such flag; the name alone where ``value`` is None."""
    spelled = flag or "--" + name.replace("_", "-")
    if _has(spelled):
        shown = value if flag_value is None else flag_value
        return spelled if shown is None or shown is True else f"{spelled} {shown}"
    return name if value is None else f"{name}={value}"


def step_option(value: Any = None) -> str:
    """A run's step as advice names it: ``--dt H`` on the command line, ``--set simulation.dt=H`` from a command
    that has ``--set`` but no ``--dt`` (``kneedae fit``, ``study``, ...); from Python the parameter key
    ``simulation.dt=H``, which every entry point takes (a set's key, an override, a sweep's ``[set]``)."""
    if not _has("--dt") and _has("--set"):
        return "--set simulation.dt" if value is None else f"--set simulation.dt={value}"
    return option("simulation.dt", value, flag="--dt")


def offered(flag: str, value: str | None = None) -> bool:
    """Whether the caller can take the option of ``flag`` (with ``value``, where given): from Python always (every
    entry point that runs takes its keywords), on the command line where the command that runs has the flag, and
    the value among its choices where it has choices."""
    if not _command_line or _flags is None:
        return True
    if flag not in _flags:
        return False
    choices = _flags[flag]
    return value is None or choices is None or value in choices


def either(*choices: tuple[bool, str]) -> str:
    """Advice of several ways out, ``(offered, words)`` each: those offered, joined by commas and a last "or"
    (the first alone where none is)."""
    kept = [words for ok, words in choices if ok] or [choices[0][1]]
    return kept[0] if len(kept) == 1 else ", ".join(kept[:-1]) + " or " + kept[-1]


def other_methods(*names: str) -> list[tuple[bool, str]]:
    """Methods as ways out for :func:`either`: the damped one-step methods (``generalized-alpha``, ``hht``) as "a
    damped method (...)", ``idas`` as itself, each offered where the command takes it."""
    damped = [n for n in names if n != "idas"]
    ways = []
    if damped:
        ways.append((any(offered("--method", n) for n in damped),
                     f"a damped method ({' or '.join(method_option(n) for n in damped)})"))
    if "idas" in names:
        ways.append((offered("--method", "idas"), method_option("idas")))
    return ways


def method_option(name: str) -> str:
    """A method as advice names it: ``--method idas`` on the command line, ``method='idas'`` from Python, and
    ``method='idas' from Python`` from a command that does not take it (``kneedae fit``'s methods are the one-step
    ones, ``study`` has no --method)."""
    if _command_line and not offered("--method", name):
        return f"method={name!r} from Python"
    return option("method", repr(name), flag_value=name)


def run_again_with(what: str) -> str:
    """``run the same command with WHAT`` on the command line, ``run the same call with WHAT`` from Python."""
    return f"run the same {'command' if _command_line else 'call'} with {what}"


class KneedaeError(Exception):
    """Base class of every error kneedae raises on purpose."""


class ParameterError(KneedaeError, ValueError):
    """A parameter has a bad key or value, or a parameter file cannot be read.

    Attributes
    ----------
    key : str
        The dotted key (``body.mass``), or ``file`` for a file that cannot be read or parsed.
    value : Any
        The offending value (the path, for a file).
    reason : str
        What is wrong with it.
    """

    def __init__(self, key: str, value: Any, reason: str):
        self.key, self.value, self.reason = key, value, reason
        if key == "file":
            super().__init__(f"file {plain(str(value))}: {reason}")
        else:
            super().__init__(f"parameter {plain(key)} = {show(value)}: {reason}")


class UnknownName(KneedaeError, KeyError):
    """A name an object does not have (an output column of a Solution, a key of a parameter set): a KeyError, as
    a mapping's is, said in words with the closest name it has (worked out only when the message is read, so that
    ``key in params`` stays cheap).

    Attributes
    ----------
    name : Any
        The name asked for.
    what : str
        What it was taken for (``output``, ``parameter key``).
    """

    def __init__(self, name: Any, what: str, names: Callable[[], Sequence[str]], note: str = ""):
        super().__init__(name)
        self.name, self.what, self._names, self.note = name, what, names, note

    def __reduce__(self) -> Any:  # to another process (a sweep's worker's): the names, not the function
        names = list(self._names())
        return UnknownName, (self.name, self.what, _FixedNames(names), self.note)

    def __str__(self) -> str:
        from .schema import did_you_mean  # only when the message is read

        if self.note:  # a name that exists elsewhere, with why it is not here
            return f"{self.what} {self.name!r} is not in this set: {self.note}"
        names = list(self._names())
        hint = did_you_mean(self.name, names) if isinstance(self.name, str) else ""
        listed = f" (the {self.what}s: {', '.join(names)})" if not hint and len(names) <= 40 else ""
        return f"unknown {self.what} {self.name!r}{hint}{listed}"


class OptionError(KneedaeError, ValueError):
    """A solver or analysis option out of its range (``rtol = 0``, an unknown method)."""


class SimulationError(KneedaeError, RuntimeError):
    """A run stopped before its end: lift-off, a contact point off its profile, a solver failure.

    Attributes
    ----------
    time : float
        Time (s) at which the run could not go on.
    cause : str
        Short name of the cause (``"lift-off"``, ``"domain"``, ``"newton"``, ``"idas"``, ``"non-finite"``).
    value : float
        The offending value (N for lift-off, the abscissa for a domain exit, the step size or
        residual for a solver failure).
    detail : str
        The explanation.
    solution : Solution or None
        What was computed before ``time``; its ``status`` says whether a model event stopped it or
        the solver failed.
    """

    def __init__(self, time: float, cause: str, value: float, detail: str, solution: Any = None):
        self.time, self.cause, self.value, self.detail = time, cause, value, detail
        self.solution = solution
        super().__init__(f"at t = {time:.6g} s: {cause}: {detail} (value {value:.6g})")


class TargetError(KneedaeError, ValueError):
    """Target samples (a CSV file or arrays) that cannot be fitted."""


class DesignError(KneedaeError, RuntimeError):
    """A load design found no load inside the model (every start, or its result, lifts off or leaves a domain)."""


class FitError(KneedaeError, RuntimeError):
    """A fit did not succeed (its optimizer did not converge, or the fitted case does not run).

    ``status`` is the optimizer's status (``max_iterations``, ``max_time``, ..., or IPOPT's return status)
    or a short label of the failed stage, and ``iterations`` the iterations spent.
    """

    def __init__(self, message: str, status: str = "", iterations: int = 0):
        self.status, self.iterations = status, iterations
        super().__init__(message)


class SweepError(KneedaeError):
    """A sweep cannot start: a bad spec, an output folder in the way, a missing optional dependency."""


class SpecError(SweepError):
    """A mistake in a sweep spec; the message names the key and the value."""

    def __init__(self, source: str, key: str, value: Any, reason: str):
        self.key, self.value, self.reason = key, value, reason
        super().__init__(f"{source}: {key} = {show(value)}: {reason}")


class SweepAborted(KneedaeError, RuntimeError):
    """A sweep stopped before its end for a reason other than the cases' own failures (a lost worker,
    a damaged chunk); the finished chunks are saved and ``resume`` goes on from them."""


class SweepInterrupted(SweepAborted):
    """Ctrl-C (KeyboardInterrupt) during a sweep."""


def show(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters, for messages."""
    return _cut(repr(value), limit)


def plain(text: str, limit: int = 120) -> str:
    """``text`` as it is when it is printable (a key, a path), else its ``repr``; cut to ``limit``
    characters, so that a message stays one readable line."""
    return _cut(text if text.isprintable() else repr(text), limit)


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _FixedNames:
    """A list that answers when called: :class:`UnknownName`'s names, as pickled."""

    def __init__(self, names: Sequence[str]):
        self.names = list(names)

    def __call__(self) -> list[str]:
        return self.names
