"""What every command shares: its errors and exit statuses, the signals it stops on, the options and
argument types of several commands, the parameter set it runs, and how it writes its files."""

from __future__ import annotations

import argparse
import csv
import io
import os
import re
import select
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .. import interrupts
from ..api import get_model, load_parameters
from ..errors import (
    KneedaeError,
    OptionError,
    ParameterError,
    TargetError,
    plain,
)
from ..interrupts import Terminated
from ..outputs import Staging
from ..progress import on_a_terminal
from ..schema import (
    DEFAULT_ATOL,
)


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error reported in one line, and no abbreviated options (``--rtol`` is not taken
    for ``--rtols``: an option is spelt out, or it is an error). A word that starts with a minus and a digit is a
    value, not an option (``--dt -1e-4`` is refused for its value, ``--time-offset -0.01,0.01`` is a range), as
    Python 3.12's argparse reads it: no option of kneedae's starts so."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):
        self.exit(2, f"kneedae: error: {message} (see {self.prog} --help)\n")


class UserError(KneedaeError):
    """A mistake in the command's input: reported in one line, exit status 2."""


class RunFailed(KneedaeError):
    """A run that had started could not finish (its files could not be written): one line, exit status 1."""


class Interrupted(KneedaeError):
    """Ctrl-C (or SIGTERM, SIGHUP) during a run that writes files: one line saying what was removed and
    what was kept; exit status 130 (143, 129)."""

    def __init__(self, message: str, status: int = 130):
        super().__init__(message)
        self.status = status


#: The signals a command stops on as on Ctrl-C (the shell's exit status 128 + the signal's number).
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


@contextmanager
def _stopping_on_signals() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`Terminated` while the block runs (in the main thread only: a
    handler cannot be set elsewhere); the earlier handlers are restored after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        # Noted before it is raised: a compiled call that catches it, IPOPT's, returns, and its caller raises it.
        raise interrupts.note(KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum))

    interrupts.clear()
    earlier = {signum: signal.signal(signum, stop) for signum in (signal.SIGINT, *STOP_SIGNALS)}
    try:
        with _signals_through_c():
            yield
    finally:
        for signum, handler in earlier.items():
            signal.signal(signum, handler)
        interrupts.clear()


class TimeLimit(KeyboardInterrupt):
    """``simulate --max-time`` ran out: raised in the main thread by SIGALRM, handled as an interruption."""

    def __init__(self, seconds: float):
        super().__init__(seconds)
        self.seconds = seconds


@contextmanager
def _time_limit(seconds: float | None) -> Iterator[None]:
    """Raise :class:`TimeLimit` after ``seconds`` of wall time (None, or no SIGALRM here: no limit)."""
    if seconds is None or not hasattr(signal, "SIGALRM") or threading.current_thread() is not threading.main_thread():
        with _signals_through_c():
            yield
            interrupts.raise_pending()  # a stop signal that a call swallowed after the last march
        return

    def stop(signum: int, frame: Any) -> None:
        raise interrupts.note(TimeLimit(seconds))  # noted, as the stop signals are: a C call may swallow it

    earlier = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        with _signals_through_c():
            yield
            interrupts.raise_pending()  # the limit passed inside a call that swallowed it (CasADi's conversions)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, earlier)


@contextmanager
def _signals_through_c() -> Iterator[None]:
    """An interruption that a C function let out as a ``SystemError`` (a signal handler that raised while the
    function ran: "returned a result with an exception set") raised as itself."""
    try:
        yield
    except SystemError as err:
        cause = err.__cause__ or err.__context__
        if isinstance(cause, KeyboardInterrupt):
            raise cause from None
        raise


def _as_interrupt(err: BaseException) -> KeyboardInterrupt | None:
    """The interruption a CasADi RuntimeError stands for (Ctrl-C or a stop signal that arrived inside a
    compiled call, which CasADi reports as ``... KeyboardInterrupt``), or None for any other error."""
    if isinstance(err, KeyboardInterrupt):
        return err
    if isinstance(err, RuntimeError) and "KeyboardInterrupt" in str(err):
        return interrupts.last() or KeyboardInterrupt()
    return None


def _interruption(err: KeyboardInterrupt) -> tuple[str, int]:
    """``interrupted`` or ``terminated by SIGTERM``, and the exit status."""
    if isinstance(err, Terminated):
        return f"terminated by {err.name}", err.status
    if isinstance(err, TimeLimit):
        return f"stopped at the time limit of {err.seconds:g} s (--max-time; raise it, or a larger --dt)", 1
    return "interrupted", 130


#: Errors in a command's input, found before any work: an earlier run's files in --out stay.
INPUT_ERRORS = (ParameterError, OptionError, TargetError, UserError)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return value


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _add_case_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE",
                        help="TOML parameter file, merged onto the paper preset (default: the paper preset)")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
                        help="override one parameter by its dotted key, e.g. --set friction.mu=0.02 "
                             "(repeatable; the value is TOML: numbers, [lists], strings)")


#: Each command's one-line help and its description.
COMMANDS = {
    "simulate": (
        "run the impulse simulation and write trajectory.csv, summary.json and plots",
        "Run the impulse simulation on the paper preset (or --config/--set) and write "
        "trajectory.csv, summary.json and three plots (PNG, or --format; a fourth, patella.png, with a [patella] "
        "table) into --out; with --animate, the "
        "animation of the run too.",
    ),
    "compare": (
        "measure every integrator against a tight reference: accuracy, cost, order, drift",
        "Run Newmark (converged and single-linearisation), the generalised-alpha family (rho_inf 1, 0.9, "
        "0.7, 0.6, 0), HHT-alpha (alpha -0.05, -0.2, -1/3) at several step sizes and IDAS at several tolerances "
        "against a tight reference (IDAS at rtol 1e-12, cross-checked against Richardson-extrapolated "
        "Newmark); write compare.csv and work_precision.png (error against wall time for the flexion, the "
        "contact force and the ligament forces), print the table and each method's observed orders.",
    ),
    "study": (
        "reproduce one of the paper's studies, or write the claims report",
        "friction: mu 0.008 against 0.02 (the paper's Figs. 3-5); body-weight: body mass 50-100 kg "
        "(Figs. 6-10); sensitivity: how each claim's verdict moves with the decisions taken where the "
        "paper is silent; report: REPORT.md in --out from the CSVs the three studies wrote (in their "
        "default folders, or all in --from).",
    ),
    "fit": (
        "fit ligament stiffnesses (or any parameters) to target curves",
        "Fit free parameters so that the solution of a one-step method (default: the damped generalised-alpha "
        "method) reproduces the curves in "
        "TARGETS.csv (a column t, then any of trajectory.csv's columns such as force_MC, "
        "contact_force, flexion_deg, optionally std_<column> or weight_<column>; an empty cell where a column "
        "has no sample), and of further experiments (--experiment), by bounded least squares from one or "
        "several starts, optionally with profile-likelihood intervals. Writes fit.json (values, standard "
        "errors, Wald and profile 95% intervals, identifiability, correlations, residual RMS, every start), "
        "fit.png (starts.png with several --starts, profiles.png with --profile), and fitted.toml (a parameter "
        "file for simulate --config); prints "
        "the table.",
    ),
    "show": (
        "draw the model's geometry at its initial pose (frames, profiles, ligaments, contact, load)",
        "Draw the model of the paper preset (or --config/--set) at its initial pose, to scale: both profiles "
        "with the bone side shaded, the fixed and the tibial frames, each ligament with its insertions, the "
        "contact point with its normal and tangent, the load's direction and point of application, gravity "
        "if set, the flexion angle. Writes geometry.png (or --format) into --out.",
    ),
    "animate": (
        "animate a run written by kneedae simulate --out DIR (GIF, or MP4 with ffmpeg)",
        "Animate the run saved in RESULTS_DIR (its summary.json and trajectory.csv): the tibia moving against "
        "the fixed femur, the ligaments coloured by force, the contact force as an arrow, flexion and contact "
        "force against time with a moving cursor. Frames: ceil(duration / speed * fps) + 1, each the saved "
        "state nearest its time.",
    ),
    "params": (
        "list the parameter keys with their unit, default, range and meaning",
        "List the keys of a parameter set (for --set, a parameter file, a sweep spec, fit --free) with their "
        "unit, the paper preset's value, the physical range that is checked before any work, what they mean, "
        "and the law that reads them. PATTERN selects keys: part of a key (friction, stiffness) or a shell "
        "pattern (ligaments.*.femur).",
    ),
    "design": (
        "design a load: the one that best determines parameters, or the worst (or best) for an output",
        "Design the load, piecewise linear on --knots equally spaced knots over --duration, each knot a force "
        "vector with |F| <= --peak, by IPOPT from --starts starts: with --identify KEYS the one that maximises the "
        "Fisher information of the keys (--criterion D, A or E) from the target --columns and their noise "
        "(--std); with --maximise/--minimise COLUMN the one with the largest (smallest) peak of the column, "
        "confirmed by IDAS and against 1000 random loads of the same bounds. Writes load.csv (for "
        "load.shape = \"table\", load.table = \"load.csv\"), design.json and design.png into --out.",
    ),
    "test": (
        "virtual clinical tests at held flexion: the drawer (laxity) test, the passive flexion path, quasi-static "
        "extension",
        "Static equilibrium of the tibia at a held flexion, solved from the model's own equations with the "
        "holding moment that keeps the flexion as an unknown, each point continued from the last. drawer: "
        "the force-translation curve, anterior and posterior, at each --flexion, beside the published laxities "
        "(Markolf 1978, and 1984 for a knee without its ACL: --remove AC); passive-flexion: the tibia's path "
        "through flexion with no load, with every ligament's length, strain and force; calibrate: ligament "
        "stiffness factors fitted to the published laxities, and the prediction without a ligament; extension: "
        "the patella, the patellar tendon and the quadriceps in equilibrium with the tibia under a quadriceps "
        "force (docs/patellofemoral.md). Writes CSV or JSON files and figures into --out.",
    ),
    "sweep": (
        "run a grid or Monte Carlo study from a spec file, locally or on a Dask cluster",
        "Run every case of SPEC (a TOML file: base case, [grid] of values, [sample] of "
        "distributions; see docs/sweeps.md) in chunks, and write cases.csv (one row per case: its values, "
        "peak forces, minimum flexion, status and cause), and for a Monte Carlo sensitivity.csv and "
        "sensitivity.png. A failed case is a row, not a crash; finished chunks are kept, so an "
        "interrupted sweep goes on with --resume.",
    ),
}


def _command(sub: Any, name: str, func: Any, case: bool = True) -> Any:
    """A subcommand's parser: its help and description (:data:`COMMANDS`), the case options."""
    summary, description = COMMANDS[name]
    parser = sub.add_parser(name, help=summary, description=description)
    if case:
        _add_case_options(parser)
    parser.set_defaults(func=func)
    return parser


def _format_option(parser: Any) -> None:
    """``--format``: the figures' file format (the names stay, the suffix changes)."""
    from ..style import FORMATS

    parser.add_argument("--format", choices=FORMATS, default="png", dest="fmt",
                        help="file format of the figures: png (default), or svg or pdf for vector output; the "
                             "names stay, the suffix changes")


def _out_option(parser: Any, default: str = "results") -> None:
    parser.add_argument("--out", default=default, metavar="DIR", help=f"output folder (default ./{default})")


def _default(key: str) -> Any:
    """The ``paper`` preset's value at ``key``: the default a help text states, read where it is owned."""
    from ..parameters import preset

    return preset()[key]


def _argument(function: Any, name: str) -> Any:
    """The default of argument ``name`` of the API ``function`` a command runs: the default its option takes and
    its help states, read where it is owned (import only light modules here: every command line builds the
    parser)."""
    import inspect

    return inspect.signature(function).parameters[name].default


def _shown(value: Any, sep: str = ",") -> str:
    """A default as its option is typed: numbers in %g (below 1e-3 as ``4e-4``), a sequence joined by ``sep``."""
    if isinstance(value, (tuple, list)):
        return sep.join(_shown(v) for v in value)
    if isinstance(value, float) and 0 < abs(value) < 1e-3:  # 4e-4, as a step is typed, not 0.0004
        mantissa, exponent = f"{value:.6e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _setting(settings: type, name: str) -> Any:
    """A solver setting's default, from the settings class that owns it."""
    import dataclasses

    return next(f.default for f in dataclasses.fields(settings) if f.name == name)


def _keyword_default(function: Callable[..., Any], name: str) -> Any:
    """The default of ``function``'s keyword ``name``: an option's default from the Python function that owns it."""
    import inspect

    return inspect.signature(function).parameters[name].default


def _time_options(parser: Any) -> None:
    """``--dt`` and ``--t-end``: shorthands for ``simulation.dt`` and ``simulation.t_end``."""
    dt = _default("simulation.dt")
    for flag, metavar, text in (("--dt", "H", f"step size in s, kept whatever its error estimate says; sets "
                                                f"simulation.dt (default {dt:g}, which a run without --dt at the "
                                                "preset's step refines where its estimate misses the accuracy claim); "
                                                "the output grid for IDAS and for error-controlled steps (--rtol)"),
                                ("--t-end", "T", "end time in s; sets simulation.t_end (default "
                                                 f"{_default('simulation.t_end'):g})")):
        parser.add_argument(flag, type=_positive_float, metavar=metavar, help=text)


def _tolerance_options(parser: Any, rtol_help: str, idas: bool = True) -> None:
    """``--rtol`` and ``--atol``, of simulate and fit: numbers, whose range the solver's settings check (once,
    however a tolerance is given)."""
    parser.add_argument("--rtol", type=_number, metavar="R", help=rtol_help)
    parser.add_argument("--atol", type=_number, metavar="A",
                        help=f"absolute tolerance (m, rad{'; IDAS: and their rates' if idas else ''}), with --rtol "
                             f"(default {DEFAULT_ATOL:g})")


def _natural(text: str) -> int:
    return _whole_number(text, 0)


def _positive_int(text: str) -> int:
    return _whole_number(text, 1)


def _whole_number(text: str, least: int, most: int | None = None) -> int:
    # ASCII digits only: Python's int also reads 1_000, blanks around and other scripts' digits.
    if not re.fullmatch(r"[+-]?[0-9]{1,30}", text):
        raise argparse.ArgumentTypeError(f"expected a whole number, got {plain(text[:40])!r}")
    value = int(text)
    if value < least:
        raise argparse.ArgumentTypeError(f"expected at least {least}, got {text!r}")
    if most is not None and value > most:
        raise argparse.ArgumentTypeError(f"expected at most {most}, got {text!r}")
    return value


def _count(most: int) -> Any:
    """A whole number from 1 to ``most`` (an argparse type)."""
    def count(text: str) -> int:
        return _whole_number(text, 1, most)
    return count


def _comma_list(noun: str) -> Callable[[str], list[str]]:
    """An argparse type: comma-separated ``noun`` (``parameter keys``, ``method names``), at least one."""
    def parse(text: str) -> list[str]:
        items = [part.strip() for part in text.split(",") if part.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected comma-separated {noun}, got {text!r}")
        return items
    return parse


_key_list = _comma_list("parameter keys")


def _column_groups(text: str) -> tuple[str, ...]:
    groups = tuple(part.strip() for part in text.split(",") if part.strip())
    wrong = [g for g in groups if g not in ("velocities", "energies")]
    if not groups or wrong:
        raise argparse.ArgumentTypeError(f"expected velocities, energies or velocities,energies, got {text!r}")
    return groups


def _float_list(text: str) -> tuple[float, ...]:
    values = tuple(_positive_float(part) for part in text.split(",") if part.strip())
    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    return values


def _load(args: argparse.Namespace):
    overrides = list(args.overrides)
    if getattr(args, "dt", None) is not None:
        overrides.append(f"simulation.dt={args.dt!r}")
    if getattr(args, "t_end", None) is not None:
        overrides.append(f"simulation.t_end={args.t_end!r}")
    try:
        params = load_parameters(args.config, overrides)
    except ParameterError as err:
        if err.key == "file":  # the file itself: name the option that gave it
            raise UserError(f"--config {err.value}: {err.reason}") from None
        raise
    return params, get_model(params)


#: The formats a figure can be written in (:data:`kneedae.style.FORMATS`, not imported: it loads numpy).
FIGURE_FORMATS = ("png", "svg", "pdf")


def _figure_name(name: str, fmt: str | None) -> str:
    """``name`` with the suffix of ``fmt`` (the names stay, the formats change)."""
    return name if fmt is None else str(Path(name).with_suffix(f".{fmt}"))


def _in_every_format(names: Sequence[str]) -> tuple[str, ...]:
    """``names``, each figure among them in every format: an earlier run's figure in another format is an
    earlier run's file too."""
    out: list[str] = []
    for name in names:
        out += [_figure_name(name, f) for f in FIGURE_FORMATS] if name.endswith(".png") else [name]
    return tuple(out)


def written_names(names: Sequence[str], fmt: str, plots: bool) -> list[str]:
    """The files a run of ``names`` wrote: each figure in ``fmt`` (``drawer.svg``), or none without plots."""
    return [_figure_name(n, fmt) if n.endswith(".png") else n for n in names if plots or not n.endswith(".png")]


def _out_dir(text: str) -> Path:
    """``--out`` as a folder, checked before any work (:func:`check_out`)."""
    check_out(text)
    return Path(text)


def _staging(out: Path, names: Sequence[str], last: str | None, earlier_complete: Any = None) -> Staging:
    """The staging folder of a run into ``out``, made before any work: an --out that cannot be written
    is a usage error found at once, not after the run."""
    try:
        return Staging(out, names, last, keep_on=INPUT_ERRORS, earlier_complete=earlier_complete)
    except OSError as err:
        raise UserError(_cannot_write(err, out)) from None


def check_out(out: Path | str) -> None:
    """An --out that is empty (it would write into the current folder) or a symbolic link to nothing is a
    usage error, before any work."""
    if not str(out).strip():
        raise UserError(f"--out {str(out)!r}: an empty folder name; give a folder (--out . for the current one)")
    path = Path(out)
    if path.is_symlink() and not path.exists():
        raise UserError(f"--out {plain(str(out))!r} is a symbolic link to {plain(os.readlink(path))!r}, which does "
                        "not exist; create it or choose another --out")
    # The folders made beside it (.NAME.PID.XXXXXXXX.partial, .earlier.NAME...) must fit the file system too.
    name = Path(os.path.abspath(path)).name
    longest = _name_max(path)
    staged = len(os.fsencode(make_staging_name(name)))
    if staged > longest:
        raise UserError(f"--out {plain(str(out)[:60])!r}...: its name has {len(os.fsencode(name))} bytes, and the "
                        f"staging folder beside it ({staged} bytes) would pass the file system's {longest}; give a "
                        f"name of at most {longest - (staged - len(os.fsencode(name)))} bytes")


def make_staging_name(name: str) -> str:
    """The longest name of a folder made beside an --out named ``name`` (:func:`~kneedae.files.make_private_folder`:
    a process id of up to 10 digits, 8 random characters): the one an earlier result is moved aside into while
    the new one moves in (:class:`~kneedae.outputs.Staging`), ``.earlier.NAME.PID.XXXXXXXX.partial``."""
    return f".earlier.{name}.{'9' * 10}.{'x' * 8}.partial"


def _name_max(path: Path) -> int:
    """The longest file name the file system of ``path`` (or of its nearest existing parent) takes."""
    where = Path(os.path.abspath(path))
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        return int(os.pathconf(where, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):
        return 255


def stdout_closed(err: BaseException) -> bool:
    """Whether ``err`` is the standard output's reader gone (``kneedae params | head -1``): a BrokenPipeError,
    with standard output itself unwritable (a pipe to another program, ffmpeg's, is a failure to report)."""
    if not isinstance(err, BrokenPipeError):
        return False
    try:
        fd = sys.__stdout__.fileno() if sys.__stdout__ is not None else -1
        poll = select.poll()  # a pipe whose reader has gone polls as an error on its writing end
        poll.register(fd, select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poll.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


@contextmanager
def _writing(stage: Staging) -> Iterator[Staging]:
    """``stage`` around a run and its writing: its files appear in --out whole when it is done, or not at
    all; a write failure or Ctrl-C is one line that says which earlier files were removed."""
    try:
        with stage:
            try:
                yield stage
            except RuntimeError as err:  # Ctrl-C or a signal inside a CasADi call
                stop = _as_interrupt(err)
                if stop is None:
                    raise
                raise stop from None
    except OSError as err:
        if stdout_closed(err):  # not the folder's fault: the run ends as if SIGPIPE had stopped it
            raise
        raise RunFailed(f"{_cannot_write(err, stage.out)}; this run's files were not written{stage.note}") from None
    except KeyboardInterrupt as err:
        what, status = _interruption(err)
        raise Interrupted(f"{what}; this run's files were not written{stage.note}", status) from None


def _cannot_write(err: OSError, out: Path) -> str:
    """One line naming the file of the run, or the folder, that could not be written, and why."""
    reason = err.strerror or str(err)
    path = Path(os.fspath(err.filename)) if err.filename is not None else None
    where = f"--out {plain(str(out))!r}"
    if path is None or path.name.endswith(".partial") or os.path.abspath(path) == os.path.abspath(out):
        return f"cannot write into {where}: {reason}"
    if path.parent.name.endswith(".partial") or os.path.abspath(path.parent) == os.path.abspath(out):  # a run's file
        return f"cannot write {plain(path.name)} into {where}: {reason}"
    return f"cannot write {plain(str(path))}: {reason}"


def _os_text(err: OSError) -> str:
    reason = err.strerror or str(err)
    return f"{plain(os.fspath(err.filename))}: {reason}" if err.filename is not None else reason


@contextmanager
def _noting_compiles() -> Iterator[None]:
    """One line on stderr when the command first compiles C code (a first run's time is mostly that), once, where
    stderr is a terminal, as the progress bars: in a log or a pipe, stderr keeps to a failure's one line. The
    library's own hook as it was once the command ends (a ``main`` called from Python leaves no note behind)."""
    from ..codegen import compile_enabled, default_libraries

    libraries = default_libraries()
    before = libraries.on_compile
    try:
        enabled = compile_enabled()
    except ValueError:  # refused in one line where the command makes its solver
        enabled = False
    if not enabled:  # KNEEDAE_COMPILE=0: nothing is compiled
        yield
        return
    said: list[str] = []

    def note(line: str) -> None:
        if not said and on_a_terminal(sys.stderr):
            said.append(line)
            print(f"kneedae: {line} (a few seconds, in this run's printed time)", file=sys.stderr, flush=True)

    libraries.on_compile = note
    try:
        yield
    finally:
        libraries.on_compile = before


def _fail(message: str, status: int) -> int:
    """Print ``kneedae: message`` on one line (a line break in a path or a value is shown as ``\\n``)."""
    print(f"kneedae: {message}".replace("\r", "\\r").replace("\n", "\\n"), file=sys.stderr)
    return status


def require_points(what: str, result: Any, lower: float, upper: float) -> None:
    """RunFailed, one line naming why, when a curve holds no point of ``--range`` (then no file is written)."""
    if not result.points:
        stopped = "; ".join(str(stop) for stop in result.stops) or "no flexion of the range was reached"
        raise RunFailed(f"{what}: no equilibrium in --range {lower:g}:{upper:g}: {stopped}; no files written")


def csv_text(header: list[str], table: list[list[float]]) -> str:
    """A CSV table whose every float reads back to itself (repr)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([[repr(v) for v in row] for row in table])
    return buffer.getvalue()
