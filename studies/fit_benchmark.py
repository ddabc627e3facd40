"""Cost of ``kneedae.fit``: the four ligament stiffnesses from 200 samples of the four ligament forces.

Usage: ``python studies/fit_benchmark.py [--repeat N] [--methods M,M] [--breakdown] [--cold] [--large]``.

The case: the default run (0.2 s, h = 1e-4 s, 2000 steps), targets made by a forward run with all four
stiffnesses changed by 20-40 % (on the step grid, noiseless, and with Gaussian noise of 1 N), the fit
started from the preset. Each figure is the median over ``--repeat`` fits in this process (the model
and the fit's functions are built before the first; what a fit builds itself is counted). Rows:

- ``trust-region``: the fit as it is (bounded Levenberg-Marquardt on the compiled forward-sensitivity
  march, noise levels reweighted until they settle);
- ``ipopt (before)``: the formulation kneedae had before, IPOPT on the single-shooting NLP without
  bounds and with one reweighted solve (``MAX_SOLVES = 2``), for the comparison;
- ``profiles``: the fit with noise and the profile likelihood of all four stiffnesses (``profile=True``);
- ``12 starts, 1w`` and ``2w``: the fit with noise from 12 starts (``starts=12``) in this process and in
  two worker processes (spawned, each building the fit's functions and loading the compiled code).

Printed: wall time (median, min), iterations and solves, and the largest relative error of the fitted
stiffnesses. ``--breakdown`` adds where the time of one fit with noise goes, for both optimisers;
``--cold`` times building the fit's functions in a new process with an empty compiled-code cache;
``--large`` the largest inputs (100,000 samples; a horizon of 20,000 steps) and the memory they take.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

import kneedae as kd
from kneedae.fitting import fit, sample

TRUTH = {"ligaments.MC.stiffness": 1.5e7 * 1.3, "ligaments.LC.stiffness": 1.5e7 * 0.75,
         "ligaments.AC.stiffness": 3.0e7 * 1.25, "ligaments.PC.stiffness": 3.5e7 * 0.65}
FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]
FIT_MODULE = sys.modules[fit.__module__]
ENGINES = sys.modules["kneedae.fitting.engines"]


def targets(noise: float, method: str) -> dict:
    sol = kd.simulate(overrides=TRUTH, method=method)
    times = np.arange(1, 201) * 1e-3
    values = sample(sol, times, FORCES)
    rng = np.random.default_rng(0)
    return {"t": times, **{c: values[:, j] + noise * rng.standard_normal(len(times)) for j, c in enumerate(FORCES)}}


def before(data: dict, method: str) -> kd.fitting.FitResult:
    """The fit as it was: IPOPT without bounds, one solve and one reweighted solve."""
    saved = FIT_MODULE.MAX_SOLVES, ENGINES.bounds
    FIT_MODULE.MAX_SOLVES = 2
    ENGINES.bounds = lambda free: (np.full(len(free), -np.inf), np.full(len(free), np.inf))
    try:
        return fit(data, method=method, optimizer="ipopt")
    finally:
        FIT_MODULE.MAX_SOLVES, ENGINES.bounds = saved


ROWS: dict[str, Callable[[dict, str], kd.fitting.FitResult]] = {
    "trust-region": lambda data, method: fit(data, method=method),
    "ipopt (before)": before,
}


def _row(method: str, label: str, case: str, runs: list, error: float) -> str:
    times = [r.wall_time for r in runs]
    last = runs[-1]
    return (f"{method:<18} {label:<15} {case:<10} {statistics.median(times):9.2f} {min(times):7.2f} "
            f"{last.iterations:10d} {last.solves:6d} {error:15.2e}")


def table(methods: list[str], repeat: int) -> None:
    print(f"{'method':<18} {'optimizer':<15} {'case':<10} {'median s':>9} {'min s':>7} {'iterations':>10} "
          f"{'solves':>6} {'max rel. error':>15}")
    for method in methods:
        kd.simulate(method=method)  # build the model and the forward solver first
        for label, run in ROWS.items():
            for case, noise in (("noiseless", 0.0), ("noise 1 N", 1.0)):
                data = targets(noise, method)
                run(data, method)  # the fit's own functions built (compiled code from the cache)
                runs = [run(data, method) for _ in range(repeat)]
                error = max(abs(v / TRUTH[k] - 1) for k, v in zip(runs[-1].keys, runs[-1].values))
                print(_row(method, label, case, runs, error))
        data = targets(1.0, method)
        runs = [fit(data, method=method, profile=True) for _ in range(repeat)]
        error = max(abs(v / TRUTH[k] - 1) for k, v in zip(runs[-1].keys, runs[-1].values))
        print(_row(method, "profiles", "noise 1 N", runs, error))
        points = sum(len(p.points()) for p in runs[-1].profiles.values())
        print(f"{'':<18} (profiles: {points} points for 4 parameters; "
              f"{', '.join(sorted(set(runs[-1].identifiability.values())))})")
        for workers in (1, 2):  # the same starts and results; the workers are spawned and build their own
            runs = [fit(data, method=method, starts=12, workers=workers) for _ in range(repeat)]
            error = max(abs(v / TRUTH[k] - 1) for k, v in zip(runs[-1].keys, runs[-1].values))
            print(_row(method, f"12 starts, {workers}w", "noise 1 N", runs, error))


def breakdown(method: str) -> None:
    """Where one fit with noise spends its time, by stage, for both optimisers."""
    from kneedae.fitting.engines import EngineSpec

    data = targets(1.0, method)
    fit(data, method=method)
    started = time.perf_counter()
    setup = FIT_MODULE._setup(data, None, None, None, method, "trust-region", None, None, None, ())
    print(f"setup (targets checked, the start run): {time.perf_counter() - started:.3f} s")
    sigmas = FIT_MODULE._provisional(setup)
    for optimizer in ("trust-region", "ipopt"):
        spec = EngineSpec(method, optimizer, [(e.params, e.targets, e.grid) for e in setup.experiments], setup.free,
                          100)
        started = time.perf_counter()
        engine = spec.build()
        build_s = time.perf_counter() - started
        started = time.perf_counter()
        engine.evaluate(np.zeros(len(setup.free)), sigmas)
        when = "for every fit" if optimizer == "ipopt" else "once per process, here already built"
        print(f"{optimizer}: building its functions {build_s:.3f} s ({when}); one evaluation of the residuals and "
              f"their Jacobian {(time.perf_counter() - started) * 1e3:.1f} ms")
        if optimizer == "ipopt":
            _ipopt_calls(engine, sigmas)
        else:
            started = time.perf_counter()
            solve = engine.solve(np.zeros(len(setup.free)), sigmas, time.perf_counter() + 60)
            print(f"  trust region, the first solve: {time.perf_counter() - started:.3f} s, {solve.iterations} "
                  "iterations (each evaluation gives residuals and Jacobian together)")


def _ipopt_calls(engine, sigmas) -> None:
    """IPOPT's own count and wall time of its function calls in one solve."""
    import casadi as ca

    problem = engine.problem
    sigma = engine._sigma(sigmas)
    k = problem._nlp["x"].shape[0]
    started = time.perf_counter()
    s0 = np.array(problem.sensitivity(np.zeros(k), sigma))
    norm = float(np.max(np.sum(s0**2, axis=0)))
    scale_s = time.perf_counter() - started
    started = time.perf_counter()
    solver = ca.nlpsol("kneedae_fit", "ipopt", problem._nlp, problem._options)
    nlpsol_s = time.perf_counter() - started
    started = time.perf_counter()
    solver(x0=np.zeros(k), p=np.concatenate([sigma.ravel(order="F"), [norm]]))
    call_s = time.perf_counter() - started
    stats = solver.stats()
    calls = [(name, stats.get("n_call_" + name, 0), stats.get("t_wall_" + name, 0.0))
             for name in ("nlp_f", "nlp_grad_f", "nlp_hess_l")]
    print(f"  IPOPT, one solve: the objective's scale (one sensitivity) {scale_s:.3f} s, making the nlpsol "
          f"{nlpsol_s:.3f} s, the solve {call_s:.3f} s, of which "
          + ", ".join(f"{name} {n} calls {t:.3f} s" for name, n, t in calls)
          + f", IPOPT itself and first-call set-up {call_s - sum(t for _, _, t in calls):.3f} s")


COLD = """
import time, numpy as np
started = time.perf_counter()
import kneedae as kd
data = {"t": np.arange(1, 201) * 1e-3, "force_MC": np.ones(200)}
from kneedae.fitting.fit import _setup
from kneedae.fitting.engines import EngineSpec
setup = _setup(data, None, None, None, kd.api.DEFAULT_METHOD, "trust-region", None, None, None, ())
EngineSpec(kd.api.DEFAULT_METHOD, "trust-region", [(e.params, e.targets, e.grid) for e in setup.experiments],
           setup.free, 1).build()
stats = kd.get_model(setup.experiments[0].params).libraries.stats
print(f"{time.perf_counter() - started:.1f} {stats['compiled']}")
"""


def cold() -> None:
    """Import, model and the fit's functions in a new process with an empty compiled-code cache."""
    with tempfile.TemporaryDirectory() as folder:
        env = dict(os.environ, KNEEDAE_CACHE_DIR=folder)
        out = subprocess.run([sys.executable, "-c", COLD], env=env, capture_output=True, text=True, check=True)
        seconds, compiled = out.stdout.split()
        print(f"first fit in a new compiled-code cache: {seconds} s to import, build the model and compile "
              f"{compiled} libraries (the forward run's and the fit's: its sensitivity march and sampling) before "
              "the first solve; every later process loads them from the cache")


def large() -> None:
    """The limits of a fit's input: 100,000 samples of one column, and a horizon of 20,000 steps."""
    import resource

    sol = kd.simulate(overrides={"ligaments.MC.stiffness": 1.8e7})
    times = np.linspace(1e-4, 0.2, 100_000)
    values = sample(sol, times, ["force_MC"])[:, 0] + np.random.default_rng(0).standard_normal(len(times))
    started = time.perf_counter()
    result = fit({"t": times, "force_MC": values}, free=["ligaments.MC.stiffness"])
    print(f"100,000 samples of force_MC, one stiffness: {time.perf_counter() - started:.1f} s "
          f"({result.solves} solves)")
    fine = kd.load_parameters(overrides={"simulation.dt": 1e-5})
    data = {"t": TIMES_FINE, "force_MC": sample(kd.simulate(fine.updated({"ligaments.MC.stiffness": 1.8e7})),
                                                 TIMES_FINE, ["force_MC"])[:, 0]}
    started = time.perf_counter()
    result = fit(data, fine, free=["ligaments.MC.stiffness"])
    print(f"a horizon of {result.settings['steps']:,} steps (h = 1e-5 s), one stiffness: "
          f"{time.perf_counter() - started:.1f} s; peak memory of this process "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


TIMES_FINE = np.arange(1, 201) * 1e-3


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="fits per case (default 3)")
    parser.add_argument("--methods", default=kd.api.DEFAULT_METHOD,
                        help="comma-separated one-step methods to fit with (default: the default method)")
    parser.add_argument("--breakdown", action="store_true", help="also time the stages of one fit")
    parser.add_argument("--cold", action="store_true", help="also time the first fit in an empty cache")
    parser.add_argument("--large", action="store_true", help="also time the largest inputs a fit takes")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} at the start, {os.cpu_count()} cores")
    table(args.methods.split(","), args.repeat)
    if args.breakdown:
        breakdown(args.methods.split(",")[0])
    if args.cold:
        cold()
    if args.large:
        large()


if __name__ == "__main__":
    main()
