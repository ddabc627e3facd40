"""Benchmark: kneedae's solvers side by side with what a user would write instead, and how the cost scales.

Usage: ``python studies/benchmark.py [--repeat N] [--quick]``. Prints:

1. One table on the paper's default case (0.2 s): kneedae's Newmark compiled and uncompiled, IDAS
   compiled and uncompiled, and two baselines written the way a user without kneedae would:
   (a) the same Newmark equations solved at every step by ``scipy.optimize.fsolve`` on a numpy
   residual; (b) the model in minimal coordinates (xc, xc') as an ODE for ``scipy.integrate.solve_ivp``
   (DOP853 and Radau) at the loosest tolerance that is as accurate as kneedae's Newmark. Every figure is
   the median of several runs in this process after everything is built; the ratio is to the fastest
   row; the errors are against the tight reference of ``kneedae compare`` (IDAS, rtol 1e-12).
2. The build: model and both solvers in a new process, with an empty compiled-code cache and again
   with the cache filled; and the peak memory of ``kneedae simulate``.
3. Scaling: cost against the number of steps (1e2 to 1e5) and of ligament bundles (4 to 40), and 1000
   cases (a grid of mu and body mass) through one CasADi ``map`` with 2 threads against one by one.

The baselines' equations come from ``studies/minimal_ode.py``, an independent numpy restatement of
docs/model.md (it does not use kneedae.model). The machine's other load makes single timings noisy: read
the medians.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.optimize import fsolve

import kneedae as kd
from kneedae.solvers.marcher import Marcher, Rows
from kneedae.text import count

sys.path.insert(0, str(Path(__file__).resolve().parent))
from minimal_ode import Knee  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def median_time(run, repeat: int) -> tuple[float, object]:
    """Median wall time (s) of ``repeat`` calls of ``run`` and the last result."""
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


# --- baseline (a): Newmark by fsolve on a numpy residual ----------------------------------------------

def fsolve_newmark(knee: Knee, h: float) -> dict[str, np.ndarray]:
    """Average-acceleration Newmark (docs/model.md#newmark), each step's six equations by fsolve."""
    q, s = knee.initial_pose()
    b0, n = knee.accelerations(0.0, s, np.zeros(2))
    _, _, J, c = knee.pose(s, np.zeros(2))
    v, a = np.zeros(3), J @ b0 + c
    steps = int(math.ceil(knee.t_end / h - 1e-9))
    t = np.arange(steps + 1) * h
    t[-1] = knee.t_end
    flexion, contact, forces = [math.degrees(math.pi - q[2])], [n], [knee.ligament_forces(q)]
    for k in range(steps):
        dt, t1 = t[k + 1] - t[k], t[k + 1]
        scale = dt * dt / (4 * knee.M)

        def residual(z, q=q, v=v, a=a, dt=dt, t1=t1, scale=scale):
            dq = z[:3] - q
            v1 = 2 / dt * dq - v
            a1 = 4 / dt**2 * dq - 4 / dt * v - a
            motion = (knee.M * a1 - knee.generalized_force(z[:3], v1, z[3:5], z[5], t1)) * scale
            return np.concatenate([motion, knee.constraints(z[:3], z[3:5])])

        guess = np.concatenate([q + dt * v + dt**2 / 2 * a, s, [n]])
        z, _, ier, message = fsolve(residual, guess, xtol=1e-13, full_output=True)
        if ier != 1:
            raise RuntimeError(f"fsolve failed at t = {t1:.6g}: {message}")
        dq = z[:3] - q
        v, a = 2 / dt * dq - v, 4 / dt**2 * dq - 4 / dt * v - a
        q, s, n = z[:3], z[3:5], z[5]
        flexion.append(math.degrees(math.pi - q[2]))
        contact.append(n)
        forces.append(knee.ligament_forces(q))
    out = {"t": t, "flexion_deg": np.array(flexion), "contact_force": np.array(contact)}
    for m, name in enumerate(knee.ligaments):
        out[f"force_{name}"] = np.array(forces)[:, m]
    return out


# --- the table -------------------------------------------------------------------------------------

def errors(result, ref: kd.Solution) -> tuple[float, float]:
    """Largest flexion error (deg) and force error (N, contact and ligaments) against ``ref``."""
    flexion = float(np.max(np.abs(np.asarray(result["flexion_deg"]) - ref["flexion_deg"])))
    names = ["contact_force"] + [f"force_{m}" for m in ref.ligaments]
    return flexion, max(float(np.max(np.abs(np.asarray(result[c]) - ref[c]))) for c in names)


def table(params: kd.Parameters, repeat: int, quick: bool) -> None:
    model = kd.get_model(params)
    ref = kd.make_solver("idas", rtol=1e-12, atol=1e-14).solve(model, params)
    knee = Knee(params)
    rows = []

    def kneedae_row(label, setting, method, **options):
        solver = kd.make_solver(method, **options)
        solver.solve(model, params)  # build (and compile) first
        wall, sol = median_time(lambda: solver.solve(model, params), repeat)
        assert sol.stats.get("compiled", False) == options.get("compiled"), "compiled path not taken"
        rows.append((label, setting, wall, sol.stats["steps"], *errors(sol, ref)))

    kneedae_row("kneedae newmark, compiled", "h = 1e-4 s", "newmark", compiled=True)
    kneedae_row("kneedae newmark, uncompiled", "h = 1e-4 s", "newmark", compiled=False)
    kneedae_row("kneedae generalized-alpha, compiled", "h = 1e-4 s", "generalized-alpha", compiled=True)
    kneedae_row("kneedae hht, compiled", "h = 1e-4 s", "hht", compiled=True)
    kneedae_row("kneedae idas, compiled", "rtol 1e-6", "idas", rtol=1e-6, atol=1e-8, compiled=True)
    kneedae_row("kneedae idas, uncompiled", "rtol 1e-6", "idas", rtol=1e-6, atol=1e-8, compiled=False)
    kneedae_row("kneedae idas, compiled", "rtol 1e-8", "idas", rtol=1e-8, atol=1e-10, compiled=True)
    newmark_flexion = rows[0][4]  # the baselines are held to Newmark's accuracy

    slow_repeat = 1 if quick else max(1, min(3, repeat))
    wall, out = median_time(lambda: fsolve_newmark(knee, params["simulation.dt"]), slow_repeat)
    rows.append(("(a) numpy + fsolve Newmark", "h = 1e-4 s", wall, len(out["t"]) - 1, *errors(out, ref)))

    for method in ("DOP853", "Radau"):
        # the loosest tolerance at least as accurate as kneedae's Newmark in flexion
        chosen = None
        for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
            try:
                with np.errstate(all="ignore"):  # a loose tolerance can step far off the profiles
                    trial = knee.solve(method, rtol=rtol, atol=rtol * 1e-2)
            except (RuntimeError, np.linalg.LinAlgError):
                continue
            if errors(trial, ref)[0] <= newmark_flexion:
                chosen = rtol
                break
        chosen = chosen or 1e-8
        wall, out = median_time(lambda m=method, r=chosen: knee.solve(m, rtol=r, atol=r * 1e-2), slow_repeat)
        rows.append((f"(b) minimal ODE, solve_ivp {method}", f"rtol {chosen:g}", wall, int(out["nfev"]),
                     *errors(out, ref)))

    fastest = min(r[2] for r in rows)
    print(f"Default case (0.2 s), median of {count(repeat, 'run')} (kneedae) / {slow_repeat} (baselines), "
          f"errors against IDAS rtol 1e-12:")
    print(f"{'row':<36}{'setting':<13}{'median ms':>11}{'ratio':>9}{'steps/nfev':>12}{'flex err deg':>14}"
          f"{'force err N':>13}")
    for label, setting, wall, steps, flex, force in rows:
        print(f"{label:<36}{setting:<13}{wall * 1e3:>11.2f}{wall / fastest:>9.1f}{steps:>12d}{flex:>14.2e}"
              f"{force:>13.2e}")
    print(f"compiled generalized-alpha / compiled Newmark, same case and step, median of {repeat} interleaved "
          f"pairs of runs: {step_ratio(model, params, repeat):.2f} (target <= 1.2)")


def step_ratio(model, params: kd.Parameters, repeat: int) -> float:
    """Median ratio of a generalized-alpha run to a Newmark run, the two run in turn (so that the shared
    machine's drift cancels pair by pair)."""
    damped, newmark = kd.make_solver("generalized-alpha", compiled=True), kd.make_solver("newmark", compiled=True)
    ratios = []
    for _ in range(max(repeat, 11)):
        start = time.perf_counter()
        damped.solve(model, params)
        middle = time.perf_counter()
        newmark.solve(model, params)
        ratios.append((middle - start) / (time.perf_counter() - middle))
    return float(np.median(ratios))


# --- build time and memory, in new processes -------------------------------------------------------

BUILD = """
import time
start = time.perf_counter()
import kneedae as kd
params = kd.preset()
model = kd.get_model(params)
kd.make_solver("newmark").solve(model, params, t_end=0.001)
kd.make_solver("idas", rtol=1e-6, atol=1e-8).solve(model, params, t_end=0.001)
stats = kd.default_cache().libraries.stats
print(time.perf_counter() - start, stats["compiled"], stats["loaded"])
"""


def build_and_memory() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory() as out_dir:  # the first child process: its peak is the maximum
        subprocess.run([sys.executable, "-m", "kneedae", "simulate", "--out", out_dir], env=env,
                       capture_output=True, check=True)
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(f"Peak memory of `kneedae simulate` (default run, CSV, JSON and plots): {peak / 1024:.0f} MB")
    with tempfile.TemporaryDirectory() as cache:
        env["KNEEDAE_CACHE_DIR"] = cache
        print("Build (import, model, Newmark and IDAS built and run for one step), new process:")
        for label in ("empty cache", "cache filled"):
            out = subprocess.run([sys.executable, "-c", BUILD], env=env, capture_output=True, text=True,
                                 check=True).stdout.split()
            print(f"  {label:<13} {float(out[0]):.2f} s ({out[1]} libraries compiled, {out[2]} loaded)")


# --- scaling ---------------------------------------------------------------------------------------

def bundles(params: kd.Parameters, k: int) -> kd.Parameters:
    """Each ligament split into ``k`` identical bundles of stiffness K / k: the same mechanics."""
    if k == 1:
        return params
    data = params.data
    ligs = data["ligaments"]
    split = {"initial_strain": ligs["initial_strain"]}
    for name in params.ligament_names:
        for j in range(k):
            split[f"{name}{j}"] = {**ligs[name], "stiffness": ligs[name]["stiffness"] / k}
    data["ligaments"] = split
    return kd.Parameters(data)


def scaling(params: kd.Parameters, repeat: int, quick: bool) -> None:
    model = kd.get_model(params)
    # h = 2e-5 s, t_end = n h. The 1e5-step run (2 s) stops at 1.84 s on a spurious lift-off: Newmark's
    # period-2h force mode grows over long runs (IDAS keeps N above 69 N to 2 s); its cost is still per step.
    print("\nCost against the number of steps (h = 2e-5 s, t_end = n h), median ms (microseconds per step):")
    print(f"{'steps':>8}{'compiled':>22}{'uncompiled':>22}")
    fast, slow = kd.make_solver("newmark", compiled=True), kd.make_solver("newmark", compiled=False)
    stopped = None

    def steps_run(solver, case):
        try:
            return solver.solve(model, case).steps
        except kd.SimulationError as err:
            return err.solution.steps, err

    for n in (100, 1000, 10000, 100000):
        case = params.updated({"simulation.t_end": n * 2e-5, "simulation.dt": 2e-5})
        cells = []
        for solver in (fast, slow):
            if solver is slow and n == 100000 and quick:
                cells.append("(skipped)")
                continue
            reps = repeat if n <= 10000 else max(1, repeat // 5)
            reps = reps if solver is fast else max(1, reps // 3)
            wall, done = median_time(lambda s=solver, c=case: steps_run(s, c), reps)
            if isinstance(done, tuple):
                done, stopped = done[0], done[1]
            cells.append(f"{wall * 1e3:.2f} ({wall / done * 1e6:.2f})" + ("*" if done < n else ""))
        print(f"{n:>8}" + "".join(f"{c:>22}" for c in cells))
    if stopped is not None:
        print(f"  * stopped after fewer steps, {stopped}")

    print("\nCost against the number of ligament bundles (each of the 4 split in k, stiffness K / k; "
          "same mechanics), median ms:")
    print(f"{'bundles':>8}{'compiled':>12}{'uncompiled':>12}{'build s':>9}{'flexion gap deg':>17}{'N gap N':>10}")
    base = None
    for k in (1, 2, 5, 10):
        case = bundles(params, k)
        start = time.perf_counter()
        case_model = kd.get_model(case)
        sol = fast.solve(case_model, case)
        build = time.perf_counter() - start
        base = sol if base is None else base
        wall_fast, _ = median_time(lambda c=case, m=case_model: fast.solve(m, c), repeat)
        wall_slow, _ = median_time(lambda c=case, m=case_model: slow.solve(m, c), max(1, repeat // 4))
        print(f"{4 * k:>8}{wall_fast * 1e3:>12.2f}{wall_slow * 1e3:>12.2f}{build:>9.2f}"
              f"{float(np.max(np.abs(sol['flexion_deg'] - base['flexion_deg']))):>17.1e}"
              f"{float(np.max(np.abs(sol.N - base.N))):>10.1e}")
    print("  (build: model and compiled code for the new structure; the gaps against 4 ligaments are round-off,\n"
          "   the contact force's amplified by Newmark's period-2h mode)")



# --- the performance targets ---------------------------------------------------------------------

def bare_marches(model, params: kd.Parameters):
    """Two bare compiled marches of the default case (no Python around them but the calls): the solver's own
    (states and outputs, what ``solve`` runs) and one of the states alone (a dummy output)."""
    solver = kd.make_solver(kd.api.DEFAULT_METHOD, compiled=True)
    run = solver.prepare(model, params)
    scheme, n = solver.scheme(model), len(run.grid) - 1
    q, s, v = ca.SX.sym("q", 3), ca.SX.sym("s", 2), ca.SX.sym("v", 3)
    N, t, p, l = ca.SX.sym("N"), ca.SX.sym("t"), ca.SX.sym("p", len(model.parameter_keys)), ca.SX.sym("l", len(model.ligaments))  # noqa: E741,E501
    dummy = ca.Function("states_only", [q, s, N, v, t, p, l], [q[0]])
    own = solver.marcher(model)
    states_only = Marcher(solver.step_function(model), dummy, model.libraries, 0, "benchmark_states_only")

    def bare(marcher, width):
        rows = Rows.empty(n, scheme.state_size, width, len(model.events))
        rows.states[0] = scheme.start(run.init.q, run.init.s, run.init.N, run.init.v, run.init.a)
        t1, h = run.grid[1:], np.diff(run.grid)
        return lambda: marcher(rows, t1, h, 0, n, run.init.p, run.init.l)

    return bare(own, model.outputs.size1_out(0)), bare(states_only, 1)


def interleaved(runs: dict, repeat: int) -> dict[str, float]:
    """Median wall time of each callable of ``runs``, run in turn ``repeat`` times (drift cancels)."""
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeat):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def process_start(repeat: int) -> float:
    """Median wall time of ``kneedae simulate --no-plots`` as a new process, warm compiled-code cache."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    walls = []
    with tempfile.TemporaryDirectory() as out_dir:
        for _ in range(repeat + 1):  # the first warms the file cache
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "kneedae", "simulate", "--no-plots", "--out", out_dir], env=env,
                           capture_output=True, check=True)
            walls.append(time.perf_counter() - start)
    return statistics.median(walls[1:])


def targets(params: kd.Parameters, repeat: int) -> None:
    model = kd.get_model(params)
    kd.simulate(params)
    own, states_only = bare_marches(model, params)
    own(), states_only()
    medians = interleaved({"simulate": lambda: kd.simulate(params), "march": own, "states": states_only},
                          max(repeat, 51))
    print("\nTargets (each measured here, ratio against its target):")
    print(f"  kd.simulate() on a built model {medians['simulate'] * 1e3:.2f} ms; bare compiled march "
          f"{medians['march'] * 1e3:.2f} ms (states and outputs, what simulate runs), "
          f"{medians['states'] * 1e3:.2f} ms (states alone)")
    print(f"    simulate / march {medians['simulate'] / medians['march']:.2f}, simulate / states-alone march "
          f"{medians['simulate'] / medians['states']:.2f} (target <= 1.4 for simulate / march, its error estimate "
          "included: studies/accuracy_contract_benchmark.py)")
    start = process_start(max(repeat // 4, 5))
    print(f"  kneedae simulate --no-plots as a new process, warm cache: {start:.2f} s (target <= 0.4 s, "
          f"ratio {start / 0.4:.2f})")


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=21, help="runs per kneedae figure (default 21)")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, 100 cases, no 1e5 uncompiled")
    args = parser.parse_args()
    # Its compiled figures are of compiled code from the first step (a march compiles once it pays otherwise:
    # studies/compile_policy_benchmark.py); the processes it starts inherit this.
    os.environ.setdefault("KNEEDAE_COMPILE_AFTER", "0")
    repeat = 5 if args.quick else args.repeat
    params = kd.preset()
    table(params, repeat, args.quick)
    targets(params, repeat)
    print()
    build_and_memory()
    scaling(params, repeat, args.quick)


if __name__ == "__main__":
    main()
