"""The ``kneedae`` command line."""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from . import interrupts
from ._version import __version__
from .api import DEFAULT_METHOD, METHODS, get_model, load_parameters, make_solver
from .errors import (
    DesignError,
    FitError,
    KneedaeError,
    OptionError,
    ParameterError,
    SimulationError,
    SweepAborted,
    TargetError,
    plain,
    show,
)
from .interrupts import Terminated
from .outputs import PLOT_FILES, Staging
from .profiles import report_lines
from .schema import (
    DEFAULT_ATOL,
    MAX_ITERATIONS,
    MAX_SAMPLE_STEPS,
    MAX_STARTS,
    MAX_TIME,
    MAX_WALKERS,
    MAX_WORKERS,
    TOLERANCE_RANGE,
)
from .solution import SOLUTION_FILES, Solution, Status
from .text import count


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error reported in one line."""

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
    """SIGTERM and SIGHUP raise :class:`Terminated`, Ctrl-C ``KeyboardInterrupt``, while the block runs (in the
    main thread only: a handler cannot be set elsewhere), each noted first (:mod:`kneedae.interrupts`); the
    earlier handlers are restored after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        _RECEIVED[:] = [signum]
        # Noted before it is raised: a compiled call that catches it, IPOPT's, returns, and its caller raises it.
        raise interrupts.note(KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum))

    interrupts.clear()
    earlier = {signum: signal.signal(signum, stop) for signum in (signal.SIGINT, *STOP_SIGNALS)}
    try:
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
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise TimeLimit(seconds)

    earlier = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, earlier)


#: The stop signal last received (CasADi turns an exception raised inside its call into a RuntimeError).
_RECEIVED: list[int] = []


def _as_interrupt(err: BaseException) -> KeyboardInterrupt | None:
    """The interruption a CasADi RuntimeError stands for (Ctrl-C or a stop signal that arrived inside a
    compiled call, which CasADi reports as ``... KeyboardInterrupt``), or None for any other error."""
    if isinstance(err, KeyboardInterrupt):
        return err
    if isinstance(err, RuntimeError) and "KeyboardInterrupt" in str(err):
        return Terminated(_RECEIVED[-1]) if _RECEIVED else KeyboardInterrupt()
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


def _unit_interval(text: str) -> float:
    value = _number(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def _hht_alpha(text: str) -> float:
    value = _number(text)
    if not -1 / 3 - 1e-12 <= value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number in [-1/3, 0], got {text!r}")
    return value


def _tolerance(text: str) -> float:
    """A tolerance: a number; its range is the solver settings' one check (TOLERANCE_RANGE)."""
    value = _positive_float(text)
    low, high = TOLERANCE_RANGE
    if not low <= value < high:
        raise argparse.ArgumentTypeError(f"a tolerance must lie in [{low:g}, {high:g}), got {text!r}")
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
        "trajectory.csv, summary.json and three plots (PNG, or --format) into --out; with --animate, the "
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
        "fit.png, starts.png and profiles.png, and fitted.toml (a parameter file for simulate --config); prints "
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


def build_parser() -> argparse.ArgumentParser:
    """The ``kneedae`` parser with its subcommands."""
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
    for add in (_simulate_parser, _compare_parser, _study_parser, _fit_parser, _sweep_parser, _show_parser,
                _animate_parser, _design_parser, _params_parser):
        add(sub)
    return parser


def _format_option(parser: Any) -> None:
    """``--format``: the figures' file format (the names stay, the suffix changes)."""
    from .style import FORMATS

    parser.add_argument("--format", choices=FORMATS, default="png", dest="fmt",
                        help="file format of the figures: png (default), or svg or pdf for vector output; the "
                             "names stay, the suffix changes")


def _out_option(parser: Any, default: str = "results") -> None:
    parser.add_argument("--out", default=default, metavar="DIR", help=f"output folder (default ./{default})")


def _time_options(parser: Any) -> None:
    """``--dt`` and ``--t-end``: shorthands for ``simulation.dt`` and ``simulation.t_end``."""
    for flag, metavar, text in (("--dt", "H", "step size in s; sets simulation.dt (default 1e-4); the output "
                                                "grid for IDAS and for error-controlled steps (--rtol)"),
                                ("--t-end", "T", "end time in s; sets simulation.t_end (default 0.2)")):
        parser.add_argument(flag, type=_positive_float, metavar=metavar, help=text)


def _tolerance_options(parser: Any, rtol_help: str, idas: bool = True) -> None:
    """``--rtol`` and ``--atol``, of simulate and fit: one type, checked again by the solver's settings."""
    parser.add_argument("--rtol", type=_tolerance, metavar="R", help=rtol_help)
    parser.add_argument("--atol", type=_tolerance, metavar="A",
                        help=f"absolute tolerance (m, rad{'; IDAS: and their rates' if idas else ''}), with --rtol "
                             f"(default {DEFAULT_ATOL:g})")


def _simulate_parser(sub: Any) -> None:
    sim = _command(sub, "simulate", cmd_simulate)
    _time_options(sim)
    sim.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                     help=f"{DEFAULT_METHOD} (default); see docs/integrators.md: newmark: "
                          "average acceleration, converged Newton per step; newmark-linearised: one "
                          "linearisation per step, as in the paper; generalized-alpha: damped, second order "
                          "(--rho-inf); hht: HHT-alpha (--alpha); idas: SUNDIALS IDAS on the index-reduced DAE")
    sim.add_argument("--rho-inf", type=_unit_interval, metavar="R",
                     help="generalized-alpha: spectral radius at infinite frequency, in [0, 1] (default 0.7; "
                          "1 is Newmark's undamped step)")
    sim.add_argument("--alpha", type=_hht_alpha, metavar="A",
                     help="hht: alpha in [-1/3, 0] (default -0.2; 0 is Newmark's undamped step)")
    _tolerance_options(sim, "relative tolerance, in [1e-14, 1), for every method: the one-step methods then take "
                            "error-controlled steps (--dt is the output step), IDAS its own (default: fixed steps of "
                            "--dt for the one-step methods, 1e-8 for IDAS); see docs/integrators.md")
    _out_option(sim)
    sim.add_argument("--columns", type=_column_groups, default=(), metavar="GROUP,...",
                     help="further columns of trajectory.csv: velocities (vx0, vy0, valpha), energies (kinetic, "
                          "ligament, contact, gravity energy, the work of the load, friction and damping, and the "
                          "energy balance), or velocities,energies")
    sim.add_argument("--no-plots", action="store_true", help="write the CSV and JSON only")
    _format_option(sim)
    sim.add_argument("--animate", action="store_true",
                     help="also write the animation of the run into --out (as kneedae animate OUT would)")
    sim.add_argument("--max-time", type=_positive_float, metavar="SECONDS",
                     help="stop the run after this many seconds of wall time, with one line and exit status 1, "
                          "leaving --out as it was (default: no limit; a long run shows its progress on a "
                          "terminal and stops on Ctrl-C)")
    sim.add_argument("--no-compile", action="store_true",
                     help="run on CasADi's virtual machine instead of compiled C (same results, slower; "
                          "the environment variable KNEEDAE_COMPILE=0 does the same)")


def _compare_parser(sub: Any) -> None:
    cmp_ = _command(sub, "compare", cmd_compare)
    cmp_.add_argument("--t-end", type=_positive_float, metavar="T",
                      help="end time in s, for a long horizon; sets simulation.t_end (default 0.2)")
    cmp_.add_argument("--methods", type=_key_list, metavar="NAME,NAME,...",
                      help="method families to measure (default all: newmark, newmark-linearised, "
                           "generalized-alpha, hht, idas)")
    cmp_.add_argument("--steps", type=_float_list, metavar="H,H,...",
                      help="step sizes of the one-step methods, each a whole multiple of the finest "
                           "(default 4e-4,2e-4,1e-4,5e-5)")
    cmp_.add_argument("--rtols", type=_float_list, metavar="R,R,...",
                      help="IDAS relative tolerances, atol = rtol/100 (default 1e-4,1e-6,1e-8,1e-10)")
    _out_option(cmp_)
    _format_option(cmp_)


#: Where ``kneedae study NAME`` writes unless --out says otherwise.
STUDY_OUT = "results/study-{name}"


def _study_parser(sub: Any) -> None:
    study = _command(sub, "study", cmd_study)
    study.add_argument("name", choices=("friction", "body-weight", "sensitivity", "report"))
    study.add_argument("--out", metavar="DIR", help="folder for the figures and CSVs, or for REPORT.md "
                                                    f"(default ./{STUDY_OUT.format(name='NAME')})")
    study.add_argument("--from", dest="sources", metavar="DIR",
                       help="report only: the folder holding the friction, body-weight and sensitivity studies' "
                            f"files (default: each study's own default folder, ./{STUDY_OUT.format(name='<study>')})")
    _format_option(study)


def _fit_parser(sub: Any) -> None:
    fit = _command(sub, "fit", cmd_fit)
    fit.add_argument("targets", metavar="TARGETS.csv", help="the target samples")
    fit.add_argument("--free", type=_key_list, metavar="KEY,KEY,...",
                     help="parameters to fit (default: every ligament's stiffness), e.g. "
                          "ligaments.MC.stiffness,friction.mu")
    fit.add_argument("--method", choices=("generalized-alpha", "hht", "newmark"), default=DEFAULT_METHOD,
                     help=f"the one-step method whose solution is fitted (default {DEFAULT_METHOD})")
    _tolerance_options(fit, "relative tolerance, in [1e-14, 1): error-controlled steps, as kneedae simulate --rtol's, "
                            "taken at the start values and frozen for the fit, checked again at the fitted values "
                            "(fit.json's step_control; see docs/fitting.md); default: fixed steps of simulation.dt",
                       idas=False)
    fit.add_argument("--experiment", action="append", default=[], type=_experiment, metavar="TARGETS.csv[:PARAMS]",
                     help="another experiment fitted together with TARGETS.csv (repeatable): its targets and its own "
                          "parameter file (merged onto the preset, then --set; default --config's); the free "
                          "parameters are shared")
    fit.add_argument("--t-range", type=_time_range, metavar="T0,T1",
                     help="fit only the samples with T0 <= t <= T1 (s), of every experiment")
    fit.add_argument("--std", action="append", default=[], type=_column_level, metavar="COLUMN=VALUE",
                     help="a known noise level (standard deviation) of a whole target column (repeatable; default: "
                          "std_<column>, else estimated from the residuals)")
    fit.add_argument("--bound", action="append", default=[], type=_bound, metavar="KEY=LO,HI",
                     help="bounds of a free parameter's search (repeatable; default a factor 3 either side of the "
                          "start for positive parameters, 3 scales for the others)")
    fit.add_argument("--starts", type=_count(MAX_STARTS), default=1, metavar="N",
                     help="solve from N starts: the start values, then a Latin hypercube over the bounds (default 1; "
                          f"at most {MAX_STARTS})")
    fit.add_argument("--seed", type=_natural, default=0, metavar="S", help="seed of the Latin hypercube (default 0)")
    fit.add_argument("--workers", type=_count(MAX_WORKERS), default=1, metavar="N",
                     help=f"processes for the starts and profiles (default 1: this process; same results; at most "
                          f"{MAX_WORKERS})")
    fit.add_argument("--profile", action="store_true",
                     help="profile likelihood of every free parameter: 95%% profile intervals and identifiability")
    fit.add_argument("--optimizer", choices=("trust-region", "ipopt"), default="trust-region",
                     help="trust-region (default): SciPy's bounded least squares (dogbox) on the "
                          "compiled sensitivities; ipopt: the single-shooting NLP (one experiment, slower)")
    fit.add_argument("--max-iter", type=_positive_int, default=MAX_ITERATIONS, metavar="N",
                     help=f"iterations per solve before the fit stops with the best point found, exit 1 "
                          f"(default {MAX_ITERATIONS})")
    fit.add_argument("--max-time", type=_positive_float, default=MAX_TIME, metavar="SECONDS",
                     help=f"seconds the optimizer may take over all its solves before the fit stops with the "
                          f"best point found, exit 1 (default {MAX_TIME:g}; the setup is not counted)")
    # Posterior sampling (kneedae.fitting.posterior)
    fit.add_argument("--sample", action="store_true",
                     help="also sample the posterior of the free parameters (emcee, walkers in --workers processes): "
                          "fit.json's posterior, posterior.npz, posterior_corner.png, posterior_trace.png; exit 1 if "
                          "the chain did not mix (split R-hat >= 1.01 or ESS < 400)")
    fit.add_argument("--walkers", type=_count(MAX_WALKERS), default=None, metavar="N",
                     help="walkers of the ensemble (default 16, or 4 per free parameter; at least 4 and twice the "
                          f"free parameters, at most {MAX_WALKERS})")
    fit.add_argument("--sample-steps", type=_count(MAX_SAMPLE_STEPS), default=4000, metavar="N",
                     help="steps of the chain at most; it stops earlier once it has mixed (default 4000)")
    fit.add_argument("--prior", choices=("uniform", "lognormal"), default="uniform",
                     help="uniform in the fit's bounds (default), or log-normal about the start values")
    fit.add_argument("--prior-sd", type=_positive_float, default=1.0, metavar="S",
                     help="standard deviation of the log-normal prior's log (default 1)")
    _out_option(fit)
    fit.add_argument("--no-plots", action="store_true", help="write fit.json and fitted.toml only")
    _format_option(fit)


def _show_parser(sub: Any) -> None:
    show = _command(sub, "show", cmd_show)
    _out_option(show)
    _format_option(show)


def _animate_parser(sub: Any) -> None:
    from .style import ANIMATION_FPS as DEFAULT_FPS
    from .style import ANIMATION_SPEED as DEFAULT_SPEED

    anim = _command(sub, "animate", cmd_animate, case=False)
    anim.add_argument("results", metavar="RESULTS_DIR", help="a folder written by kneedae simulate --out")
    anim.add_argument("--fps", type=_positive_float, default=DEFAULT_FPS, metavar="N",
                      help=f"frames per second of the video (default {DEFAULT_FPS:g})")
    anim.add_argument("--speed", type=_positive_float, default=DEFAULT_SPEED, metavar="X",
                      help=f"simulated seconds per second of video (default {DEFAULT_SPEED:g}: "
                           f"{1 / DEFAULT_SPEED:g} times slower than real time)")
    anim.add_argument("--out", metavar="FILE.gif|FILE.mp4",
                      help="the file to write (default RESULTS_DIR/animation.mp4 when ffmpeg is on PATH, "
                           "else RESULTS_DIR/animation.gif)")


def _params_parser(sub: Any) -> None:
    params = _command(sub, "params", cmd_params, case=False)
    params.add_argument("pattern", nargs="?", default="", metavar="PATTERN",
                        help="part of a key or a shell pattern, e.g. friction or 'ligaments.*.stiffness' "
                             "(default: every key)")


def _experiment(text: str) -> tuple[str, str | None]:
    """``TARGETS.csv[:PARAMS.toml]``: a parameter file after the last colon when it names a .toml file."""
    head, sep, tail = text.rpartition(":")
    if sep and head and tail.lower().endswith(".toml"):
        return head, tail
    if not text.strip():
        raise argparse.ArgumentTypeError("expected TARGETS.csv or TARGETS.csv:PARAMS.toml")
    return text, None


def _time_range(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two times T0,T1 (s), got {text!r}")
    lo, hi = (_number(x) for x in parts)
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"the first time must be below the second, got {text!r}")
    return lo, hi


def _column_level(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected COLUMN=VALUE, got {text!r}")
    level = _positive_float(value)
    if not LEVEL_RANGE[0] <= level <= LEVEL_RANGE[1]:  # 1e-320 is subnormal: 1 / level^2 overflows in the weights
        raise argparse.ArgumentTypeError(f"expected a noise level from {LEVEL_RANGE[0]:g} to {LEVEL_RANGE[1]:g}, "
                                         f"got {text!r}")
    return name.strip(), level


#: A noise level (``--std``) in this range: its inverse square, the weight of a residual, stays a normal float.
LEVEL_RANGE = (1e-100, 1e100)


def _bound(text: str) -> tuple[str, tuple[float, float]]:
    key, sep, value = text.partition("=")
    parts = value.split(",")
    if not sep or not key.strip() or len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected KEY=LO,HI, got {text!r}")
    return key.strip(), (_number(parts[0]), _number(parts[1]))


def _natural(text: str) -> int:
    return _whole_number(text, 0)


def _sweep_parser(sub: Any) -> None:
    sweep = _command(sub, "sweep", cmd_sweep, case=False)
    sweep.add_argument("spec", metavar="SPEC.toml", help="the sweep spec")
    sweep.add_argument("--out", metavar="DIR", help="output folder (default ./results/<SPEC name>)")
    sweep.add_argument("--workers", type=_count(MAX_WORKERS), metavar="N",
                       help="local worker processes (default: the machine's cores; 1 runs in this process)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="send the chunks to a running dask.distributed scheduler, e.g. tcp://host:8786 "
                            "(needs pip install 'kneedae[dask]')")
    sweep.add_argument("--resume", action="store_true",
                       help="finish the sweep in --out: skip its saved chunks (the spec must be the same)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--no-plots", action="store_true", help="write the tables only (no sensitivity figure)")
    _format_option(sweep)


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


def _key_list(text: str) -> list[str]:
    keys = [part.strip() for part in text.split(",") if part.strip()]
    if not keys:
        raise argparse.ArgumentTypeError(f"expected comma-separated parameter keys, got {text!r}")
    return keys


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


def _report(sol: Solution, out: Path, files: list[Path], note: str = "") -> None:
    summary = sol.summary()
    if sol.status is Status.SUSPECT:
        print(f"SUSPECT RUN, {sol.error}")
    elif not sol.complete:
        print(f"INCOMPLETE RUN, stopped {sol.error}")
    print(f"wrote {', '.join(str(f) for f in files)}{note}")
    peak = summary["peak"]
    print(f"peak contact force {peak['contact_force']['value']:.2f} N at t = {peak['contact_force']['time']:.4f} s")
    for name in sol.ligaments:
        item = peak[f"force_{name}"]
        print(f"peak {name} force {item['value']:.2f} N at t = {item['time']:.4f} s")
    flex = summary["min_flexion_deg"]
    print(f"minimum flexion {flex['value']:.3f} deg at t = {flex['time']:.4f} s "
          f"({sol.method}, {count(sol.steps, 'step')}, {sol.wall_time * 1e3:.1f} ms)")
    hyper = summary["hyperextension"]
    if hyper is not None:
        print(f"hyperextension: flexion below 0 deg from t = {hyper['from']:.4f} s, down to "
              f"{hyper['min_flexion_deg']:.3f} deg at t = {hyper['time']:.4f} s (initial.flexion_deg is in degrees)")
    for line in report_lines(sol.params.data):
        print(line)
    _report_events(sol)


#: Events the summary lists at most; summary.json has them all.
SHOWN_EVENTS = 10


def _report_events(sol: Solution) -> None:
    """The events the run went on through (contact loss, re-contact), one line each, at most SHOWN_EVENTS."""
    passed = [e for e in sol.events if not e.terminal]
    if not passed:
        return
    print(f"{count(len(passed), 'contact event')} (the run went on through them):")
    for event in passed[:SHOWN_EVENTS]:
        print(f"  {event.name} at t = {event.time:.6f} s (penetration rate {event.value:+.4g} m/s)")
    if len(passed) > SHOWN_EVENTS:
        print(f"  ... and {len(passed) - SHOWN_EVENTS} more (summary.json lists every event)")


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


def _out_dir(text: str) -> Path:
    """``--out`` as a folder, checked before any work: not empty (which would be the current folder) and not a
    link to nowhere (found only when the files are moved in, after the run)."""
    if not text.strip():
        raise UserError("--out '': an empty folder name; name the folder to write into (default ./results)")
    out = Path(text)
    if out.is_symlink() and not out.exists():
        raise UserError(f"--out {text!r}: a symbolic link to {os.readlink(out)!r}, which does not exist")
    return out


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
    if str(out) == "":
        raise UserError("--out '': an empty folder name; give a folder (--out . for the current one)")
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


#: Method options of ``simulate`` and the methods they belong to.
METHOD_OPTIONS = {"rtol": METHODS, "atol": METHODS, "rho_inf": ("generalized-alpha",), "alpha": ("hht",)}


def _method_options(args: argparse.Namespace) -> dict[str, Any]:
    """The solver options given on the command line; one that the method does not have is a usage error."""
    options: dict[str, Any] = {}
    for name, methods in METHOD_OPTIONS.items():
        value = getattr(args, name)
        if value is None:
            continue
        if args.method not in methods:
            raise UserError(f"--{name.replace('_', '-')} applies to --method {' or '.join(methods)} only")
        options[name] = value
    if args.no_compile:
        options["compiled"] = False
    return options


def cmd_simulate(args: argparse.Namespace) -> int:
    params, model = _load(args)
    solver = make_solver(args.method, **_method_options(args))
    out = _out_dir(args.out)
    stage = _staging(out, SOLUTION_FILES + _in_every_format(PLOT_FILES), "summary.json", _complete_summary)
    with _writing(stage):
        with _time_limit(args.max_time):
            sol = solver.solve(model, params, on_failure="return")
        stage.complete = sol.complete  # a run that stopped early does not replace an earlier complete one
        files = list(sol.save(stage.folder, args.columns).values())
        if not args.no_plots:
            from .plots import save_plots

            files += save_plots(sol, stage.folder, args.fmt)
    status = 0 if sol.complete else 1
    _report(sol, out, [stage.final(f) for f in files], stage.note)
    where = stage.kept if stage.kept is not None else out
    if args.animate:
        _animate(where, None, None, None)
    kept = f"; the earlier complete result in {out} is kept" if stage.kept is not None else ""
    if sol.status is Status.SUSPECT:
        print(f"kneedae: run SUSPECT, {sol.error}; the results are in {where} (summary.json status \"suspect\")"
              f"{kept}", file=sys.stderr)
    elif status:
        print(f"kneedae: run INCOMPLETE, stopped {sol.error}; results up to t = {sol.t[-1]:.6g} s "
              f"are in {where} (summary.json status \"incomplete\"){kept}", file=sys.stderr)
    return status


def cmd_params(args: argparse.Namespace) -> int:
    from .catalogue import every_key, params, table
    from .schema import did_you_mean

    rows = params(args.pattern)
    if not rows:
        raise UserError(f"no parameter key matches {args.pattern!r}{did_you_mean(args.pattern, every_key())} "
                        "(kneedae params with no pattern lists them all)")
    for line in table(rows):
        print(line)
    return 0


def _complete_summary(path: Path) -> bool:
    """Whether an earlier run's summary.json says it is complete (an unreadable one is not)."""
    import json

    try:
        with open(path, "rb") as handle:
            return json.loads(handle.read(1 << 22)).get("status") == "complete"
    except (OSError, ValueError, AttributeError, RecursionError):
        return False


def cmd_compare(args: argparse.Namespace) -> int:
    from .compare import DEFAULT_RTOLS, DEFAULT_STEPS, DEFAULT_VARIANTS, check_settings, compare, variants_of, write_csv
    from .plots import plot_work_precision

    params, _ = _load(args)
    steps, rtols = args.steps or DEFAULT_STEPS, args.rtols or DEFAULT_RTOLS
    check_settings(steps, rtols)
    variants = variants_of(args.methods) if args.methods else DEFAULT_VARIANTS
    out = _out_dir(args.out)
    figure = _figure_name(COMPARE_FILES[1], args.fmt)
    with _writing(_staging(out, _in_every_format(COMPARE_FILES), "compare.csv")) as stage:
        result = compare(params, steps=steps, rtols=rtols, variants=variants)
        write_csv(result, stage.folder / COMPARE_FILES[0])
        plot_work_precision(result.rows, stage.folder / figure, params)
    _report_comparison(result)
    print(f"wrote {out / COMPARE_FILES[0]}, {out / figure}")
    return 0


def _report_comparison(result: Any) -> None:
    print(result.table())
    print(f"reference: {result.reference}")
    check = result.reference_check
    if check:
        print(f"reference check against Richardson-extrapolated Newmark (h = {check['richardson_steps']}): "
              f"flexion {check['max_flexion_gap_deg']:.2e} deg, forces {check['max_force_gap_N']:.2e} N")
    for row in result.rows:
        if "failure" in row:
            print(f"{row['label']} {row['setting']} failed: {row['failure']}", file=sys.stderr)
    for label, orders in result.orders.items():
        unit = "slope of log error against log rtol" if label.startswith("idas") or "error-controlled" in label else \
            "slope of log error against log h"
        text = ", ".join(f"{name} {'n/a' if value is None else f'{value:.2f}'}" for name, value in orders.items())
        print(f"observed order, {label}: {text} ({unit})")


COMPARE_FILES = ("compare.csv", "work_precision.png")
FIT_FILES = ("fit.json", "fitted.toml", "fit.png", "starts.png", "profiles.png", "posterior.npz",
             "posterior_corner.png", "posterior_trace.png")
#: What to raise when a fit stops at a limit: the limit (``FitResult.stopped_by``) -> the option.
FIT_LIMITS = {"max_iter": "--max-iter", "max_time": "--max-time"}


def _fit_files(n_experiments: int) -> tuple[str, ...]:
    """The files a fit writes: :data:`FIT_FILES`, and a parameter file and figure per further experiment."""
    more = [f"{stem}_{i}.{ext}" for i in range(2, n_experiments + 1) for stem, ext in (("fitted", "toml"),
                                                                                      ("fit", "png"))]
    return FIT_FILES + tuple(more)


def cmd_fit(args: argparse.Namespace) -> int:
    from .fitting import BoundError, Experiment, fit
    from .fitting.targets import TargetOptionError

    params, _ = _load(args)
    experiments = [Experiment(t, _experiment_parameters(p, args)) for t, p in args.experiment]
    out = _out_dir(args.out)
    stage = _staging(out, _in_every_format(_fit_files(1 + len(experiments))), "fit.json", _converged_fit)
    try:
        with _writing(stage):  # a fit stopped at a limit does not replace an earlier converged one
            result = fit(args.targets, params, free=args.free, method=args.method, max_iter=args.max_iter,
                         max_time=args.max_time, progress=True, optimizer=args.optimizer, starts=args.starts,
                         workers=args.workers, seed=args.seed, bounds=dict(args.bound), profile=args.profile,
                         t_range=args.t_range, noise_std=dict(args.std), experiments=experiments,
                         sample=args.sample, sampling={"walkers": args.walkers, "steps": args.sample_steps,
                                                       "prior": args.prior, "prior_sd": args.prior_sd},
                         rtol=args.rtol, atol=args.atol)
            # neither a fit stopped at a limit nor an unmixed chain replaces an earlier converged fit
            stage.complete = result.stopped_by is None and (result.posterior is None or result.posterior.mixed)
            files = [stage.final(f) for f in result.save(stage.folder)]
            if not args.no_plots:
                files += [stage.final(f) for f in _fit_figures(result, stage.folder, args.fmt)]
    except ParameterError as err:
        if err.key == "free":
            raise UserError(f"--free = {show(err.value)}: {err.reason}") from None
        raise
    except BoundError as err:
        raise UserError(f"--bound {err.key}={','.join(map(str, err.bounds))}: {err.reason}") from None
    except TargetOptionError as err:
        raise UserError(f"--{'t-range' if err.option == 't_range' else 'std'} {err.value}: {err.detail}") from None
    except FitError as err:
        print(f"kneedae: fit failed: {err}{stage.note}", file=sys.stderr)
        return 1
    print(result.table())
    for warning in result.warnings:
        print(f"warning: {warning}")
    print(f"wrote {', '.join(str(f) for f in files)}{stage.note}")
    if result.stopped_by is not None:
        option = FIT_LIMITS[result.stopped_by]
        value = args.max_iter if result.stopped_by == "max_iter" else args.max_time
        where = "" if stage.kept is None else f" (in {stage.kept}; the earlier converged fit in {out} is kept)"
        print(f"kneedae: fit stopped at the {'iteration' if result.stopped_by == 'max_iter' else 'time'} limit "
              f"({option} {value:g}) before it converged; the files hold the best point found{where}: raise "
              f"{option} to go on", file=sys.stderr)
        return 1
    where = "" if stage.kept is None else f" in {stage.kept}; the earlier converged fit in {out} is kept"
    return _posterior_report(result.posterior, where)


def _posterior_report(posterior: Any, where: str = "") -> int:
    """Print a fit's posterior summary; 1 (and why, on stderr) when its chain did not mix."""
    if posterior is None:
        return 0
    s = posterior.settings
    print(f"posterior: {s['walkers']} walkers x {s['steps']} steps ({posterior.burn} burn-in), acceptance "
          f"{s['acceptance']:.2f}, {s['wall_time_s']:.1f} s")
    for key, v in posterior.stats.items():
        print(f"  {key:<28} median {v['median']:.6g}  95% [{v['ci95'][0]:.6g}, {v['ci95'][1]:.6g}]  "
              f"R-hat {v['r_hat']:.4f}  ESS {v['ess']:.0f}")
    if posterior.mixed:
        return 0
    print(f"kneedae: posterior: the chain did not mix ({'; '.join(posterior.problems)}); its numbers are not to be "
          f"used (the files are kept to look at the traces{where}); run longer with --sample-steps", file=sys.stderr)
    return 1


def _converged_fit(path: Path) -> bool:
    """Whether an earlier fit.json is of a fit that converged (an unreadable one is not)."""
    import json

    try:
        with open(path, "rb") as handle:
            record = json.loads(handle.read(1 << 26))
        return record.get("status") == "converged" or record.get("success") is True
    except (OSError, ValueError, AttributeError, RecursionError):
        return False


def _experiment_parameters(path: str | None, args: argparse.Namespace) -> Any:
    """An experiment's parameter set: its file merged onto the preset with --set, or None for --config's."""
    if path is None:
        return None
    try:
        return load_parameters(path, args.overrides)
    except ParameterError as err:
        if err.key == "file":
            raise UserError(f"--experiment {err.value}: {err.reason}") from None
        raise


def _fit_figures(result: Any, folder: Path, fmt: str | None) -> list[Path]:
    """The fit's figures in ``folder``, in the format ``fmt``: fit.png (and one per further experiment),
    starts.png with several starts, profiles.png with profiles."""
    from .plots import plot_fit, plot_profiles, plot_starts

    figures: list[tuple[str, Any, Any]] = [("fit.png", plot_fit, result)]
    figures += [(f"fit_{i + 1}.png", plot_fit, result.for_experiment(i)) for i in range(1, len(result.experiments))]
    if len(result.starts) > 1:
        figures.append(("starts.png", plot_starts, result))
    if result.profiles:
        figures.append(("profiles.png", plot_profiles, result))
    if result.posterior is not None:
        from .plots.uncertainty import plot_posterior_corner, plot_posterior_trace

        figures += [("posterior_corner.png", plot_posterior_corner, result.posterior),
                    ("posterior_trace.png", plot_posterior_trace, result.posterior)]
    files = []
    for name, plot, what in figures:
        files.append(folder / _figure_name(name, fmt))
        plot(what, files[-1])
    return files


def cmd_show(args: argparse.Namespace) -> int:
    from .plots import plot_geometry
    from .plots.geometry import pose_summary

    params, _ = _load(args)
    out = _out_dir(args.out)
    figure = _figure_name("geometry.png", args.fmt)
    with _writing(_staging(out, _in_every_format(("geometry.png",)), figure)) as stage:
        plot_geometry(params, stage.folder / figure)
    print("\n".join(pose_summary(params)))
    print(f"wrote {out / figure}{stage.note}")
    return 0


def _animate(results: Path, out: str | None, fps: float | None, speed: float | None) -> Path:
    from .plots.animation import (
        DEFAULT_FPS,
        DEFAULT_SPEED,
        default_output,
        load_recording,
        write_animation,
        writer_note,
    )

    recording = load_recording(results)
    target = Path(out) if out is not None else default_output(results)
    print(writer_note(target), flush=True)
    try:
        path = write_animation(recording, target, fps or DEFAULT_FPS, speed or DEFAULT_SPEED, progress=True)
    except OSError as err:
        raise UserError(f"cannot write --out {str(target)!r}: {err.strerror or err}") from None
    print(f"wrote {path}")
    return path


def cmd_animate(args: argparse.Namespace) -> int:
    _animate(Path(args.results), args.out, args.fps, args.speed)
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from .paper import run_study, study_files, write_report
    from .paper.report import SOURCE_STUDIES

    if args.sources is not None and args.name != "report":
        raise UserError("--from applies to kneedae study report only")
    params, _ = _load(args)
    out = _out_dir(args.out if args.out is not None else STUDY_OUT.format(name=args.name))
    if args.name != "report":
        names = study_files(args.name, params.ligament_names)
        with _writing(_staging(out, _in_every_format(names), names[-1])) as stage:
            files = [stage.final(f) for f in run_study(args.name, params, stage.folder, fmt=args.fmt)]
    else:  # REPORT.md in --out, replaced whole (write_report)
        sources: Any = Path(args.sources) if args.sources is not None else \
            {name: Path(STUDY_OUT.format(name=name)) for name in SOURCE_STUDIES}
        given = [f"--{k} {v}" for k, v in (("from", args.sources), ("out", args.out)) if v is not None]
        try:
            files = [write_report(sources, out / "REPORT.md", " ".join(["kneedae study report", *given]))]
        except FileNotFoundError as err:
            raise UserError(f"{err.filename}: not found; run the friction, body-weight and sensitivity studies "
                            "first") from None
        except OSError as err:
            raise UserError(f"cannot write {plain(str(out / 'REPORT.md'))}: {err.strerror or err}") from None
    for path in files:
        print(f"wrote {path}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import SweepAborted, SweepError, SweepInterrupted, SweepTerminated, load_spec, run_sweep

    if args.scheduler is not None and args.workers is not None:
        raise UserError("--workers sets local processes; with --scheduler the cluster's workers run the chunks")
    try:
        spec = load_spec(args.spec)
        out = _out_dir(args.out) if args.out is not None else Path("results") / Path(args.spec).stem
        result = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                           progress=not args.quiet, fmt=args.fmt, plots=not args.no_plots)
    except SweepError as err:
        raise UserError(str(err)) from None
    except SweepInterrupted as err:  # Ctrl-C or SIGTERM: the shell's statuses for them
        print(f"kneedae: {err}", file=sys.stderr)
        return 143 if isinstance(err, SweepTerminated) else 130
    except SweepAborted as err:
        print(f"kneedae: sweep stopped: {err}", file=sys.stderr)
        return 1
    print(result.report())
    status = 0
    if result.invalid:
        print(f"kneedae: {result.invalid} of {result.n_cases} cases have parameter values that are invalid together "
              f"(cause \"parameter\" in {out / 'cases.csv'}; its detail column names the key and value)",
              file=sys.stderr)
        status = 1
    if result.unexpected:
        print(f"kneedae: {count(result.unexpected, 'case')} raised an unexpected error (cause \"exception\" in "
              f"{out / 'cases.csv'}): please report it", file=sys.stderr)
        status = 1
    return status


# --- kneedae design ------------------------------------------------------------------------------------------


def _design_parser(sub: Any) -> None:
    design = _command(sub, "design", cmd_design)
    goal = design.add_mutually_exclusive_group(required=True)
    goal.add_argument("--identify", type=_key_list, metavar="KEY,KEY,...",
                      help="parameters the load should determine, e.g. ligaments.PC.stiffness")
    goal.add_argument("--maximise", metavar="COLUMN", help="the output whose peak the load should make largest")
    goal.add_argument("--minimise", metavar="COLUMN", help="the output whose peak the load should make smallest")
    design.add_argument("--knots", type=lambda t: _whole_number(t, 2), default=12, metavar="K",
                        help="equally spaced knots of the piecewise linear load (default 12)")
    design.add_argument("--duration", type=_positive_float, metavar="T",
                        help="the knots span [0, T] s (default load.duration)")
    design.add_argument("--peak", type=_positive_float, metavar="P",
                        help="|F| <= P N at every knot (default load.peak)")
    design.add_argument("--criterion", choices=("A", "D", "E"), default="D",
                        help="D: log det of the information (default); A: minus log of the trace of its inverse; "
                             "E: log of its least eigenvalue")
    design.add_argument("--columns", type=_key_list, metavar="COLUMN,COLUMN,...",
                        help="the target columns of the information (default the ligament forces)")
    design.add_argument("--std", action="append", default=[], type=_column_level, metavar="COLUMN=VALUE",
                        help="noise standard deviation of a target column (repeatable; default 1 in its unit)")
    design.add_argument("--starts", type=_count(MAX_STARTS), default=3, metavar="N",
                        help="IPOPT's starts: the preset's load within the bounds, then random loads (default 3; at "
                             f"most {MAX_STARTS})")
    design.add_argument("--seed", type=_natural, default=0, metavar="S", help="seed of the random starts (default 0)")
    _out_option(design, "design")
    design.add_argument("--no-plots", action="store_true", help="write load.csv and design.json only")


def cmd_design(args: argparse.Namespace) -> int:
    from .design import DESIGN_FILES, DesignSpec, check_spec, design

    params, model = _load(args)
    columns = args.columns or [f"force_{m}" for m in model.ligaments]
    spec = DesignSpec(knots=args.knots, duration=args.duration or params["load.duration"],
                      peak=args.peak or params["load.peak"], identify=args.identify or [],
                      criterion=args.criterion, columns=columns, std=dict(args.std),
                      objective=args.maximise or args.minimise, sense=-1 if args.minimise else 1,
                      starts=args.starts, seed=args.seed)
    try:
        check_spec(params, model, spec)
    except ParameterError as err:
        if err.key == "free":
            raise UserError(f"--identify = {show(err.value)}: {err.reason}") from None
        raise
    out = _out_dir(args.out)
    with _writing(_staging(out, DESIGN_FILES, "design.json")) as stage:
        design(params, spec, stage.folder, plots=not args.no_plots)
        files = [stage.final(stage.folder / f) for f in DESIGN_FILES if (stage.folder / f).exists()]
    print(f"wrote {', '.join(str(f) for f in files)}{stage.note}")
    return 0


# --- end of kneedae design ---------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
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
    except OSError as err:  # a file or folder none of the above names
        return _fail(f"error: {_os_text(err)}", 2)
    except KeyboardInterrupt as err:
        return _fail(*_interruption(err))
    except RuntimeError as err:  # Ctrl-C or a signal inside a CasADi call, outside a run's writing
        stop = _as_interrupt(err)
        if stop is None:
            raise
        return _fail(*_interruption(stop))


def _fail(message: str, status: int) -> int:
    """Print ``kneedae: message`` on one line (a line break in a path or a value is shown as ``\\n``)."""
    print(f"kneedae: {message}".replace("\r", "\\r").replace("\n", "\\n"), file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
