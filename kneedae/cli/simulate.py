"""``kneedae simulate``: one run, its files and its summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..api import DEFAULT_METHOD, METHODS, make_solver
from ..outputs import PATELLA_PLOT_FILES, PLOT_FILES
from ..profiles import report_lines
from ..schema import (
    TOLERANCE_RANGE,
)
from ..solution import SOLUTION_FILES, Solution, Status
from ..text import count
from .animate import _animate
from .common import (
    UserError,
    _column_groups,
    _command,
    _format_option,
    _in_every_format,
    _load,
    _number,
    _out_dir,
    _out_option,
    _positive_float,
    _setting,
    _staging,
    _time_limit,
    _time_options,
    _tolerance_options,
    _writing,
)


def _simulate_parser(sub: Any) -> None:
    sim = _command(sub, "simulate", cmd_simulate)
    _time_options(sim)
    sim.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                     help=f"{DEFAULT_METHOD} (default); see docs/integrators.md: newmark: "
                          "average acceleration, converged Newton per step; newmark-linearised: one "
                          "linearisation per step, as in the paper; generalized-alpha: damped, second order "
                          "(--rho-inf); hht: HHT-alpha (--alpha); idas: SUNDIALS IDAS on the index-reduced DAE")
    from ..solvers.alpha import (
        HHT_ALPHA_TEXT,
        RHO_INF_TEXT,
        GeneralizedAlphaSettings,
        HHTSettings,
    )
    from ..solvers.idas import IdasSettings

    sim.add_argument("--rho-inf", type=_number, metavar="R",
                     help=f"generalized-alpha: spectral radius at infinite frequency, in {RHO_INF_TEXT} (default "
                          f"{_setting(GeneralizedAlphaSettings, 'rho_inf'):g}; 1 is Newmark's undamped step)")
    sim.add_argument("--alpha", type=_number, metavar="A",
                     help=f"hht: alpha in {HHT_ALPHA_TEXT} (default {_setting(HHTSettings, 'alpha'):g}; 0 is "
                          "Newmark's undamped step)")
    low, high = TOLERANCE_RANGE
    _tolerance_options(sim, f"relative tolerance, in [{low:g}, {high:g}), for every method: the one-step methods "
                            "then take error-controlled steps (--dt is the output step), IDAS its own (default: "
                            f"fixed steps of --dt for the one-step methods, {_setting(IdasSettings, 'rtol'):g} for "
                            "IDAS); see docs/integrators.md")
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


def _report(sol: Solution, out: Path, files: list[Path], note: str = "") -> None:
    summary = sol.summary()
    choice = sol.step_choice
    if choice is not None:
        print(step_choice_line(choice))
    if sol.status is Status.SUSPECT:
        print(f"SUSPECT RUN, {sol.error}")
    elif not sol.complete:
        print(f"INCOMPLETE RUN, stopped {sol.error}")
    print(f"wrote {', '.join(str(f) for f in files)}{note}")
    peak = summary["peak"]
    which = "tibiofemoral contact force" if sol.params.has_patella else "contact force"
    print(f"peak {which} {peak['contact_force']['value']:.2f} N at t = {peak['contact_force']['time']:.4f} s")
    for name in sol.ligaments:
        item = peak[f"force_{name}"]
        print(f"peak {name} force {item['value']:.2f} N at t = {item['time']:.4f} s")
    for name in sol.params.muscle_names:
        item = peak[f"force_{name}"]
        print(f"peak muscle {name} force {item['value']:.2f} N at t = {item['time']:.4f} s")
    for column, what in (("pf_contact_force", "patellofemoral contact force"),
                         ("tendon_force", "patellar tendon force")):
        if column in peak:
            print(f"peak {what} {peak[column]['value']:.2f} N at t = {peak[column]['time']:.4f} s")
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


def step_choice_line(choice: Any) -> str:
    """The line of a run whose step the default chose (:class:`~kneedae.solvers.accuracy.StepChoice`)."""
    runs = f"{choice.runs} runs, {count(choice.steps, 'step')} in all"
    if choice.complete:
        return (f"step refined to {choice.dt:.2g} s to meet the accuracy claim (the estimate at {choice.first_dt:g} s "
                f"was {choice.first_excess:.3g} times what a complete run may carry; {runs}; --dt keeps a fixed grid)")
    return (f"step refined to {choice.dt:.2g} s for the accuracy claim (the estimate at {choice.first_dt:g} s was "
            f"{choice.first_excess:.3g} times what a complete run may carry; {runs}); the run at it is not complete")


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


def _check_animation(t_end: float) -> None:
    """--animate of a run too long for an animation at kneedae animate's default rates: refused before the run,
    with the speed that fits (simulate has no --fps or --speed; kneedae animate has)."""
    import math

    from ..plots.animation import (
        DEFAULT_FPS,
        DEFAULT_SPEED,
        MAX_FRAMES,
        MAX_GIF_FRAMES,
        default_output,
        frames_beyond_limit,
    )

    kind = default_output(Path(".")).suffix.lstrip(".")
    why = frames_beyond_limit(t_end, DEFAULT_FPS, DEFAULT_SPEED, kind)
    if why is not None:
        most = MAX_GIF_FRAMES if kind == "gif" else MAX_FRAMES
        speed = math.ceil(t_end * DEFAULT_FPS / (most - 1) * 100) / 100
        raise UserError(f"--animate: the run's {t_end:g} s at {DEFAULT_FPS:g} fps and speed {DEFAULT_SPEED:g} (the "
                        f"animation's defaults) make {why}; simulate without --animate, then animate the results "
                        f"with kneedae animate OUT --speed {speed:g} or more")


def cmd_simulate(args: argparse.Namespace) -> int:
    params, model = _load(args)
    if args.animate:
        _check_animation(float(params["simulation.t_end"]))
    solver = make_solver(args.method, **_method_options(args))
    out = _out_dir(args.out)
    stage = _staging(out, SOLUTION_FILES + _in_every_format(PLOT_FILES + PATELLA_PLOT_FILES), "summary.json",
                     _complete_summary)  # an earlier patella.png goes when a run without the patella replaces it
    with _writing(stage):
        with _time_limit(args.max_time):
            # No --dt: the default's step, marched again at the step its estimate advises where it misses the claim.
            sol = solver.solve(model, params, on_failure="return", refine=args.dt is None)
        stage.complete = sol.complete  # a run that stopped early does not replace an earlier complete one
        files = list(sol.save(stage.folder, args.columns).values())
        if not args.no_plots:
            from ..plots import save_plots

            files += save_plots(sol, stage.folder, args.fmt)
    status = 0 if sol.complete else 1
    _report(sol, out, [stage.final(f) for f in files], stage.note)
    for warning in run_warnings(sol):  # on stdout with the report, as fit's: stderr keeps its one line of a failure
        print(f"warning: {warning}")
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


def run_warnings(sol: Solution) -> list[str]:
    """What a run's numbers stand on but no knee does: a ligament too weak for a knee's (a stiffness in other units,
    :func:`~kneedae.catalogue.weak_ligaments`), a ligament strained beyond where knee ligaments rupture
    (:func:`~kneedae.clinical.static.overstrained`, as the clinical tests say it)."""
    from ..catalogue import weak_ligaments
    from ..clinical.static import overstrained

    names = [m for m in sol.ligaments if f"strain_{m}" in sol.output_names]  # (a run read back: those it wrote)
    strains = np.column_stack([sol[f"strain_{m}"] for m in names]) if names else np.empty((len(sol.t), 0))
    # each ligament's row of largest strain, a row that is not finite passed over
    worst = {int(np.nanargmax(strains[:, i])) for i in range(len(names)) if np.any(np.isfinite(strains[:, i]))}
    points = [(float(sol["flexion_deg"][k]), f"at t = {sol.t[k]:.4g} s",
               {m: (float(strains[k, i]), float(sol[f"force_{m}"][k])) for i, m in enumerate(names)})
              for k in sorted(worst)]
    return weak_ligaments(sol.params) + overstrained(names, points)


def _complete_summary(path: Path) -> bool:
    """Whether an earlier run's summary.json says it is complete (an unreadable one is not)."""
    import json

    try:
        with open(path, "rb") as handle:
            return json.loads(handle.read(1 << 22)).get("status") == "complete"
    except (OSError, ValueError, AttributeError, RecursionError):
        return False
