"""The ``kneedae`` command line: one module per command (``simulate``, ``fit``, ...), what they share in
:mod:`kneedae.cli.common`, and :func:`main`, which parses, runs the command and turns its errors into one line
and an exit status."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from .._version import __version__
from ..errors import DesignError, FitError, KneedaeError, SimulationError, SweepAborted, on_the_command_line
from .animate import _animate_parser
from .common import (
    COMMANDS,
    Interrupted,
    RunFailed,
    _as_interrupt,
    _fail,
    _interruption,
    _noting_compiles,
    _os_text,
    _Parser,
    _stopping_on_signals,
    check_out,
    stdout_closed,
)
from .compare import _compare_parser
from .design import _design_parser
from .fit import _fit_parser
from .params import _params_parser
from .show import _show_parser
from .simulate import _simulate_parser
from .study import _study_parser
from .sweep import _sweep_parser
from .test import add_parser as _test_parser

__all__ = ["ADD_COMMAND", "COMMANDS", "build_parser", "check_out", "main"]


#: Each command's parser, added to the subcommands by its module.
ADD_COMMAND = {"simulate": _simulate_parser, "compare": _compare_parser, "study": _study_parser, "fit": _fit_parser,
               "sweep": _sweep_parser, "show": _show_parser, "animate": _animate_parser, "design": _design_parser,
               "params": _params_parser, "test": _test_parser}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``kneedae`` parser with its subcommands; with ``command`` (one of :data:`ADD_COMMAND`), that one alone,
    which parses its arguments as the whole parser does (a run does not build the nine others' options, 0.05 s)."""
    parser = _Parser(
        prog="kneedae",
        description="Two-dimensional dynamic model of the tibiofemoral knee joint under an impulse load: "
                    "fixed femur, tibia in plane motion, rigid single-point contact (or compliant, through which the "
                    "bones part and touch again), nonlinear ligaments, friction. Solved by the damped "
                    "generalised-alpha method (the default), HHT-alpha, Newmark's method or SUNDIALS IDAS. "
                    "'kneedae params' lists the parameter keys.",
    )
    parser.add_argument("--version", action="version", version=f"kneedae {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, add in ADD_COMMAND.items():
        if command is None or name == command:
            add(sub)
    return parser


#: The exit status when the output's reader has gone: a shell's for a process ended by SIGPIPE.
PIPE_CLOSED = 128 + 13


def _quiet_stdout() -> None:
    """Point the process's standard output at the null device, so that the interpreter's last flush of a closed
    pipe raises nothing more (Python's documented handling of SIGPIPE); only where it is the process's own."""
    if sys.stdout is sys.__stdout__ and sys.__stdout__ is not None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.__stdout__.fileno())
        os.close(devnull)


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(words[0] if words and words[0] in ADD_COMMAND else None)
    args, extra = parser.parse_known_args(words)
    where = _chosen(parser, args)
    if extra:  # said by the command's own parser (kneedae test drawer's), so that its help is the one named
        where.error(f"unrecognized arguments: {' '.join(extra)}")
    if args.command is None:
        parser.print_help()
        return 2
    # the library's messages name its options as this command's flags, and others as Python takes them
    with _noting_compiles(), on_the_command_line(flags={o: a.choices for a in where._actions
                                                        for o in a.option_strings}):
        return _run(args)


def _chosen(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the command ``args`` chose, down to its last subcommand (``kneedae test drawer``'s)."""
    where = parser
    while True:
        commands = [a for a in where._actions if isinstance(a, argparse._SubParsersAction)]
        chosen = getattr(args, commands[0].dest, None) if commands else None
        if chosen not in (commands[0].choices if commands else {}):
            return where
        where = commands[0].choices[chosen]


def _run(args: argparse.Namespace) -> int:
    """The command of ``args`` run, its errors turned into one line and an exit status."""
    try:
        if getattr(args, "out", None) is not None:
            check_out(args.out)
        if args.command == "sweep":  # its own handlers hold a signal while a chunk is saved
            return args.func(args)
        with _stopping_on_signals():
            return args.func(args)
    except SimulationError as err:
        return _fail(f"run failed: {err}", 1)
    except (FitError, DesignError, SweepAborted, RunFailed) as err:
        return _fail(str(err), 1)
    except Interrupted as err:
        return _fail(str(err), err.status)
    except KneedaeError as err:  # bad input: parameters, options, targets, specs
        return _fail(f"error: {err}", 2)
    except OSError as err:  # a file or folder none of the above names, or the output's reader gone
        if stdout_closed(err):  # kneedae params | head -1: nothing more to say, as after SIGPIPE
            _quiet_stdout()
            return PIPE_CLOSED
        return _fail(f"error: {_os_text(err)}", 2)
    except KeyboardInterrupt as err:
        return _fail(*_interruption(err))
    except RuntimeError as err:  # Ctrl-C or a signal inside a CasADi call, outside a run's writing
        stop = _as_interrupt(err)
        if stop is None:
            raise
        return _fail(*_interruption(stop))
