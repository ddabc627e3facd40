"""``kneedae fit``: parameters fitted to measured curves."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..api import DEFAULT_METHOD, load_parameters
from ..errors import (
    FitError,
    OptionError,
    ParameterError,
)
from ..schema import (
    MAX_ITERATIONS,
    MAX_SAMPLE_STEPS,
    MAX_STARTS,
    MAX_TIME,
    MAX_WALKERS,
    MAX_WORKERS,
    PRIOR_SD,
    SAMPLE_STEPS,
    WALKERS,
)
from .common import (
    UserError,
    _command,
    _count,
    _figure_name,
    _format_option,
    _in_every_format,
    _key_list,
    _keyword_default,
    _load,
    _natural,
    _number,
    _out_dir,
    _out_option,
    _positive_float,
    _positive_int,
    _staging,
    _tolerance_options,
    _writing,
)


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
    fit.add_argument("--column", action="append", default=[], type=_column_name, metavar="NAME=COLUMN",
                     help="a column of the targets files named otherwise, and what it is (repeatable), e.g. "
                          "--column time=t --column Fx=force_MC; its std_ and weight_ columns follow")
    fit.add_argument("--t-range", type=_time_range, metavar="T0,T1",
                     help="fit only the samples with T0 <= t <= T1 (s), of every experiment")
    fit.add_argument("--time-offset", type=_offset_range, metavar="LO,HI",
                     help="fit the offset (s) of the targets' time over the model's, t_targets = t_model + offset, "
                          "within LO,HI, by its profile likelihood (a rig's record whose clock does not start with "
                          "the load; default: none)")
    fit.add_argument("--std", action="append", default=[], type=_column_level, metavar="COLUMN=VALUE",
                     help="a known noise level (standard deviation) of a whole target column (repeatable; default: "
                          "std_<column>, else estimated from the residuals)")
    fit.add_argument("--bound", action="append", default=[], type=_bound, metavar="KEY=LO,HI",
                     help="bounds of a free parameter's search (repeatable; default a factor 3 either side of the "
                          "start for positive parameters, 3 scales for the others)")
    from ..fitting.fit import fit as fit_function  # the defaults below are its keywords

    fit.add_argument("--starts", type=_count(MAX_STARTS), default=_keyword_default(fit_function, "starts"), metavar="N",
                     help="solve from N starts: the start values, then a Latin hypercube over the bounds (default "
                          f"%(default)s; at most {MAX_STARTS})")
    fit.add_argument("--seed", type=_natural, default=_keyword_default(fit_function, "seed"), metavar="S",
                     help="seed of the Latin hypercube (default %(default)s)")
    fit.add_argument("--workers", type=_count(MAX_WORKERS), default=_keyword_default(fit_function, "workers"),
                     metavar="N",
                     help="processes for the starts and profiles (default %(default)s: this process; same results; "
                          f"at most {MAX_WORKERS})")
    fit.add_argument("--profile", action="store_true",
                     help="profile likelihood of every free parameter: 95%% profile intervals and identifiability")
    fit.add_argument("--optimizer", choices=("trust-region", "ipopt"), default=_keyword_default(fit_function,
                                                                                                "optimizer"),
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
                          "the chain did not mix (rank-normalised split R-hat >= 1.01 or ESS < 400)")
    fit.add_argument("--walkers", type=_count(MAX_WALKERS), default=None, metavar="N",
                     help=f"walkers of the ensemble (default {WALKERS}, or 4 per free parameter; at least 4 and twice "
                          f"the free parameters, at most {MAX_WALKERS})")
    fit.add_argument("--sample-steps", type=_count(MAX_SAMPLE_STEPS), default=None, metavar="N",
                     help=f"steps of the chain at most; it stops earlier once it has mixed (default {SAMPLE_STEPS})")
    fit.add_argument("--prior", choices=("uniform", "lognormal"), default=None,
                     help="uniform in the fit's bounds (default), or log-normal about the start values")
    fit.add_argument("--prior-sd", type=_positive_float, default=None, metavar="S",
                     help=f"standard deviation of the log-normal prior's log (default {PRIOR_SD:g})")
    _out_option(fit)
    fit.add_argument("--no-plots", action="store_true", help="write fit.json and fitted.toml only")
    _format_option(fit)


def _experiment(text: str) -> tuple[str, str | None]:
    """``TARGETS.csv[:PARAMS.toml]``: a parameter file after the last colon when it names a .toml file."""
    head, sep, tail = text.rpartition(":")
    if sep and head and tail.lower().endswith(".toml"):
        return head, tail
    if not text.strip():
        raise argparse.ArgumentTypeError("expected TARGETS.csv or TARGETS.csv:PARAMS.toml")
    return text, None


def _ordered_pair(what: str) -> Callable[[str], tuple[float, float]]:
    """An argparse type of two numbers LO,HI (s) with LO below HI, named ``what`` in its messages."""

    def parse(text: str) -> tuple[float, float]:
        parts = text.split(",")
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(f"expected two {what}s {'T0,T1' if what == 'time' else 'LO,HI'} (s), "
                                             f"got {text!r}")
        lo, hi = (_number(x) for x in parts)
        if not lo < hi:
            raise argparse.ArgumentTypeError(f"the first {what} must be below the second, got {text!r}")
        return lo, hi

    return parse


_time_range = _ordered_pair("time")
_offset_range = _ordered_pair("offset")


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


def _column_name(text: str) -> tuple[str, str]:
    name, sep, column = text.partition("=")
    if not sep or not name.strip() or not column.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=COLUMN (the file's name, then kneedae's), got {text!r}")
    return name.strip(), column.strip()


def _bound(text: str) -> tuple[str, tuple[float, float]]:
    key, sep, value = text.partition("=")
    parts = value.split(",")
    if not sep or not key.strip() or len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected KEY=LO,HI, got {text!r}")
    return key.strip(), (_number(parts[0]), _number(parts[1]))


FIT_FILES = ("fit.json", "fitted.toml", "fit.png", "starts.png", "profiles.png", "posterior.npz",
             "posterior_corner.png", "posterior_trace.png")


#: What to raise when a fit stops at a limit: the limit (``FitResult.stopped_by``) -> the option.
FIT_LIMITS = {"max_iter": "--max-iter", "max_time": "--max-time"}


def _fit_files(n_experiments: int) -> tuple[str, ...]:
    """The files a fit writes: :data:`FIT_FILES`, and a parameter file and figure per further experiment."""
    more = [f"{stem}_{i}.{ext}" for i in range(2, n_experiments + 1) for stem, ext in (("fitted", "toml"),
                                                                                      ("fit", "png"))]
    return FIT_FILES + tuple(more)


#: The options of the posterior's sampling, which mean something only with --sample.
SAMPLING_FLAGS = (("walkers", "--walkers"), ("sample_steps", "--sample-steps"), ("prior", "--prior"),
                  ("prior_sd", "--prior-sd"))


def _check_sampling_options(args: argparse.Namespace) -> None:
    """A sampling option without --sample is refused (it would do nothing); with it, the defaults filled in."""
    if not args.sample:
        for name, flag in SAMPLING_FLAGS:
            if getattr(args, name) is not None:
                raise UserError(f"{flag} {getattr(args, name)}: only with --sample (it sets the posterior's "
                                "sampling, which runs only then)")
    if args.prior_sd is not None and args.prior != "lognormal":
        raise UserError(f"--prior-sd {args.prior_sd:g}: only with --prior lognormal (the uniform prior has no "
                        "spread to set)")
    args.sample_steps = SAMPLE_STEPS if args.sample_steps is None else args.sample_steps
    args.prior = "uniform" if args.prior is None else args.prior
    args.prior_sd = PRIOR_SD if args.prior_sd is None else args.prior_sd


def cmd_fit(args: argparse.Namespace) -> int:
    from ..fitting import Experiment, fit
    from ..fitting.fit import fit_tolerances
    from ..fitting.targets import TargetOptionError

    _check_sampling_options(args)
    fit_tolerances(args.method, args.optimizer, args.rtol, args.atol)  # the settings' one check, before any file
    params, _ = _load(args)
    experiments = [Experiment(t, _experiment_parameters(p, args, t)) for t, p in args.experiment]
    out = _out_dir(args.out)
    stage = _staging(out, _in_every_format(_fit_files(1 + len(experiments))), "fit.json", _converged_fit)
    shown: list[Any] = []

    def fitted(result: Any) -> None:
        """The fit's table and warnings, flushed before the posterior's sampling begins (minutes, often)."""
        if args.sample:
            _fit_report(result)
            shown.append(result)

    try:
        with _writing(stage):  # a fit stopped at a limit does not replace an earlier converged one
            result = fit(args.targets, params, free=args.free, method=args.method, max_iter=args.max_iter,
                         max_time=args.max_time, progress=True, optimizer=args.optimizer, starts=args.starts,
                         workers=args.workers, seed=args.seed, bounds=dict(args.bound), profile=args.profile,
                         t_range=args.t_range, noise_std=dict(args.std), experiments=experiments,
                         sample=args.sample, sampling={"walkers": args.walkers, "steps": args.sample_steps,
                                                       "prior": args.prior, "prior_sd": args.prior_sd}
                         if args.sample else None,
                         rtol=args.rtol, atol=args.atol, column_names=dict(args.column) or None,
                         on_fitted=fitted, time_offset=args.time_offset)
            # neither a fit stopped at a limit nor an unmixed chain replaces an earlier converged fit
            stage.complete = result.stopped_by is None and (result.posterior is None or result.posterior.mixed)
            files = [stage.final(f) for f in result.save(stage.folder)]
            if not args.no_plots:
                files += [stage.final(f) for f in _fit_figures(result, stage.folder, args.fmt)]
    except TargetOptionError as err:
        raise UserError(str(err)) from None  # its option as a flag (errors.option)
    except OptionError as err:  # (its options named as flags: errors.option)
        raise UserError(str(err)) from None
    except FitError as err:
        print(f"kneedae: fit failed: {err}{stage.note}", file=sys.stderr)
        return 1
    if not shown:
        _fit_report(result)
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


def _fit_report(result: Any) -> None:
    """The fit's table and its warnings on stdout, flushed (a pipe's buffer would hold them to the end)."""
    print(result.table())
    for warning in result.warnings:
        print(f"warning: {warning}")
    sys.stdout.flush()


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


def _experiment_parameters(path: str | None, args: argparse.Namespace, targets: str = "") -> Any:
    """An experiment's parameter set: its file merged onto the preset with --set, or None for --config's."""
    if path is None:
        return None
    try:
        return load_parameters(path, args.overrides)
    except ParameterError as err:
        if err.key == "file":
            raise UserError(f"--experiment {err.value}: {err.reason}") from None
        raise UserError(f"--experiment {targets}:{path}: {err}") from None  # which experiment's file it is


def _fit_figures(result: Any, folder: Path, fmt: str | None) -> list[Path]:
    """The fit's figures in ``folder``, in the format ``fmt``: fit.png (and one per further experiment),
    starts.png with several starts, profiles.png with profiles."""
    from ..plots import plot_fit, plot_profiles, plot_starts

    figures: list[tuple[str, Any, Any]] = [("fit.png", plot_fit, result)]
    figures += [(f"fit_{i + 1}.png", plot_fit, result.for_experiment(i)) for i in range(1, len(result.experiments))]
    if len(result.starts) > 1:
        figures.append(("starts.png", plot_starts, result))
    if result.profiles:
        figures.append(("profiles.png", plot_profiles, result))
    if result.posterior is not None:
        from ..plots.uncertainty import plot_posterior_corner, plot_posterior_trace

        def corner(posterior: Any, path: Path) -> Any:
            return plot_posterior_corner(posterior, path, params=result.params)

        def trace(posterior: Any, path: Path) -> Any:
            return plot_posterior_trace(posterior, path, params=result.params)

        figures += [("posterior_corner.png", corner, result.posterior),
                    ("posterior_trace.png", trace, result.posterior)]
    files = []
    for name, plot, what in figures:
        files.append(folder / _figure_name(name, fmt))
        plot(what, files[-1])
    return files
