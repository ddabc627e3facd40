"""The accuracy claim every run carries, against its cost and against the truth.

Three measurements, each printed beside its target:

- cost: the default ``kd.simulate()`` (its error estimate included) against the bare compiled march of the same
  steps (``SteppingSolver.fixed_march``), the median of interleaved repeats, on the paper's case and over a
  2 s horizon (target: within 1.4x);
- estimate against truth: on the compare cases (generalized-alpha, HHT and Newmark at h = 1e-4 and 4e-4 s to
  0.1 s), on random valid cases (tests/cli/fuzzing.py ``physics_case``) and on error-controlled runs of the
  paper's case (each method at rtol 1e-3 to 1e-5), each run's estimate of its largest error in flexion and in
  every force (``accuracy.force_columns``) divided by its true largest error against IDAS at rtol 1e-10 on the
  same output times, the contact force read as the run's output reads it (target: within a factor 3);
- no run ``complete`` whose true error is beyond the claim (0.01 deg in flexion, 1 % of a force's peak);
- the random cases complete with defaults, and the same under a compliant contact 5 to 50 times stiffer than the
  preset's: one run at the default's step against the step chosen where its estimate misses the claim
  (``kd.simulate``'s ``refine``), the steps that costs, and the chosen runs' true error.

Every run judged is one run at its step (``refine=False``): the estimate of that run, not of a second one.

With ``--candidates`` it also prints, from the same runs, the share within a factor 3 and the runs complete beyond
the claim of other lower bounds of the observed order (``accuracy.MIN_ORDER``) and of plain Richardson at order 2
(the estimate ``|y_h - y_2h| / 3``): the differences of the runs are read where :func:`step_doubling` is called.
With ``--cheaper``, also a cheaper estimator of the fixed-step runs, whose runs cost 3/8 of the march against the
3/4 of the runs at 2h and 4h: Richardson's from the runs at h and 4h, its order observed against the run at 8h
(:func:`four_eight`).

Usage::

    python studies/accuracy_contract_benchmark.py [--repeats N] [--random N] [--seed S] [--candidates] [--cheaper]
        [--no-cost] [--no-accuracy]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import kneedae as kd
from kneedae.solvers import accuracy as acc
from kneedae.solvers import estimate
from kneedae.solvers.accuracy import FLEXION_LIMIT, FORCE_LIMIT, MARGIN, force_columns

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "cli"))
from fuzzing import physics_cases  # noqa: E402

TIMED = (("paper case", {}), ("2 s horizon", {"simulation.t_end": 2.0}))
#: Lower bounds of the observed order to compare (None: plain Richardson, order 2).
CANDIDATES = (0.4, 0.7, 1.0, 1.5, None)
DIFFERENCES: list[dict] = []  # the last run's differences of the runs at h, 2h and 4h (--candidates)


def _recorded(names, fine, coarse, pair, peaks, unseen=None):  # type: ignore[no-untyped-def]
    """accuracy.step_doubling, its inputs' largest differences kept for the candidates."""
    near = np.max(np.abs(fine - coarse), axis=0) if len(fine) else np.zeros(len(names))
    far = np.max(np.abs(pair[0] - pair[1]), axis=0) if pair is not None else None
    DIFFERENCES.append({"near": near, "far": far, "unseen": np.zeros(len(names)) if unseen is None else unseen,
                        "peaks": np.asarray(peaks, dtype=float)})
    return acc.step_doubling(names, fine, coarse, pair, peaks, unseen)


def candidate(d: dict, lowest: float | None) -> np.ndarray:
    """The estimate (flexion, then each force) with the observed order bounded below by ``lowest``."""
    if lowest is None or d["far"] is None:
        order = np.full(len(d["near"]), float(acc.ORDER))
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            observed = np.log2(d["far"] / d["near"])
        order = np.clip(np.where(np.isfinite(observed), observed, acc.ORDER), lowest, acc.ORDER)
    return d["near"] / (2**order - 1) + d["unseen"]


def order_from_four_eight(ratio: np.ndarray) -> np.ndarray:
    """The order p with ``4^p / (2^p + 1) = ratio``, the ratio of ``|y_4h - y_8h|`` to ``|y_h - y_4h|`` for an
    error ``C h^p`` (1.33 at p = 1, 3.2 at p = 2), within [MIN_ORDER, ORDER]; ORDER where it is not finite."""
    grid = np.linspace(acc.MIN_ORDER, acc.ORDER, 401)
    values = 4**grid / (2**grid + 1)
    out = np.interp(ratio, values, grid)
    return np.where(np.isfinite(ratio), out, float(acc.ORDER))


def four_eight(sol: kd.Solution, params: kd.Parameters, method: str, columns: list[str], unseen: np.ndarray
               ) -> np.ndarray | None:
    """The cheaper estimate of a fixed-step run (flexion, then each force): Richardson's from the run at h and
    the run at 4h, its order observed against the run at 8h (the two cost 3/8 of the march, against 3/4 for
    the runs at 2h and 4h), plus what step doubling cannot see (``unseen``); None where a coarse run stops
    short of the end."""
    dt = float(sol.settings["dt"])
    solver = kd.make_solver(method)

    def outputs(run: kd.Solution) -> np.ndarray:
        y = np.array([np.asarray(run[c], dtype=float) for c in columns]).T
        if "contact_force" in columns:
            k = columns.index("contact_force")
            y[:, k] = solver.observed_contact_force(y[:, k])
        return y

    runs = [kd.simulate(params, method=method, dt=k * dt, error_estimate=False, refine=False, on_failure="return")
            for k in (4, 8)]
    if not all(r.complete for r in runs) or not sol.complete:
        return None
    fine, y4, y8 = outputs(sol), outputs(runs[0]), outputs(runs[1])

    def common(t_fine: np.ndarray, t_coarse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # rows at the same times
        k = np.clip(np.searchsorted(t_fine, t_coarse), 0, len(t_fine) - 1)
        same = np.abs(t_fine[k] - t_coarse) <= 1e-12 * max(1.0, float(t_coarse[-1]))
        return k[same], np.flatnonzero(same)

    f4, c4 = common(np.asarray(sol.t), np.asarray(runs[0].t))
    f8, c8 = common(np.asarray(runs[0].t), np.asarray(runs[1].t))
    near = np.max(np.abs(fine[f4] - y4[c4]), axis=0)
    far = np.max(np.abs(y4[f8] - y8[c8]), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        order = order_from_four_eight(far / near)
    return near / (4**order - 1) + unseen


def cost(repeats: int) -> None:
    paper = kd.preset("paper")
    for label, overrides in TIMED:
        params = paper.updated(overrides)
        model = kd.get_model(params)
        solver = kd.make_solver()
        run = solver.prepare(model, params)
        kd.simulate(params)  # compiled and loaded before timing
        bare, full = [], []
        for _ in range(repeats):
            start = time.perf_counter()
            solver.fixed_march(run)
            bare.append(time.perf_counter() - start)
            start = time.perf_counter()
            kd.simulate(params)
            full.append(time.perf_counter() - start)
        ratio = statistics.median(full) / statistics.median(bare)
        print(f"| cost | {label}: kd.simulate() / bare march ({len(run.grid) - 1} steps, median of {repeats}; load "
              f"{os.getloadavg()[0]:.1f}) | {ratio:.2f} | <= 1.4 | {'met' if ratio <= 1.4 else 'missed'} |",
              flush=True)


def truth_factors(label: str, params: kd.Parameters, method: str, options: dict, cheaper: bool = False
                  ) -> tuple[list[float], bool, str, dict[str, tuple[list[float], bool]]]:
    """The estimate / truth factors of one run (flexion, then each force), whether it is complete beyond the
    claim, its status, and the same two for each candidate (:data:`CANDIDATES`)."""
    DIFFERENCES.clear()
    sol = kd.simulate(params, method=method, on_failure="return", refine=False, **options)  # the one run's estimate
    if sol.error_estimate is None or sol.error_estimate.flexion_deg is None:
        return [], False, sol.status.value, {}
    ref = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12, t_eval=sol.t, on_failure="return")
    rows = min(len(ref.t), len(sol.t))
    est = sol.error_estimate
    columns = ["flexion_deg", *force_columns(sol.error_estimate.forces)]
    true, peak = [], []
    for column in columns:
        fine = np.asarray(sol[column])[:rows]
        if column == "contact_force" and "rtol" not in options:
            fine = kd.make_solver(method).observed_contact_force(fine)  # an error-controlled run's N: index-1
        true.append(float(np.max(np.abs(fine - np.asarray(ref[column])[:rows]))))
        peak.append(float(np.max(np.abs(fine))))
    limits = np.array([FLEXION_LIMIT] + [FORCE_LIMIT * p for p in peak[1:]])
    beyond_truth = bool(np.any(np.array(true) > limits))
    estimates = [est.flexion_deg if c == "flexion_deg" else est.forces[c] for c in columns]
    factors = [e / max(t, 1e-300) for e, t in zip(estimates, true)]
    others: dict[str, tuple[list[float], bool]] = {}
    if DIFFERENCES:
        d = DIFFERENCES[-1]
        # Complete under a candidate: nothing but the estimate made the run suspect, and the candidate's is within.
        judged = sol.complete or (sol.termination is not None and sol.termination.cause == "accuracy"
                                  and "(the error estimate) stopped" not in (sol.error or ""))
        for lowest in CANDIDATES:
            e = candidate(d, lowest)
            over = max(e[0] / FLEXION_LIMIT, float(np.max(e[1:] / np.maximum(d["peaks"][1:], 1e-12))) / FORCE_LIMIT)
            complete = judged and over <= MARGIN
            others[f"{lowest}"] = ([x / max(t, 1e-300) for x, t in zip(e, true)], complete and beyond_truth)
        if cheaper and "rtol" not in options:
            e = four_eight(sol, params, method, columns, d["unseen"])
            if e is not None:
                over = max(e[0] / FLEXION_LIMIT,
                           float(np.max(e[1:] / np.maximum(d["peaks"][1:], 1e-12))) / FORCE_LIMIT)
                others["4h and 8h"] = ([x / max(t, 1e-300) for x, t in zip(e, true)],
                                       judged and over <= MARGIN and beyond_truth)
    return factors, sol.complete and beyond_truth, sol.status.value, others


def share(factors: list[float]) -> tuple[float, str]:
    """The share of ``factors`` within a factor 3, and their range."""
    f = np.array(factors)
    if not f.size:
        return float("nan"), "none"
    return float(np.mean((f >= 1 / 3) & (f <= 3))), f"{f.min():.2f}-{f.max():.3g}"


def accuracy(random: int, seed: int, candidates: bool, cheaper: bool = False) -> None:
    paper = kd.preset("paper")
    groups: dict[str, list[tuple[str, kd.Parameters, str, dict]]] = {"compare cases": [], "random cases": [],
                                                                      "error-controlled": []}
    for method in ("generalized-alpha", "hht", "newmark"):
        for dt in (1e-4, 4e-4):
            groups["compare cases"].append((f"{method} h {dt:g}", paper.updated(
                {"simulation.t_end": 0.1, "simulation.dt": dt}), method, {}))
    for i, case in enumerate(physics_cases(seed, random)):
        groups["random cases"].append((f"random {i}", paper.updated(case), "generalized-alpha", {}))
    for method in ("generalized-alpha", "hht", "newmark"):
        for rtol in (1e-3, 1e-4, 1e-5):
            groups["error-controlled"].append((f"{method} rtol {rtol:g}", paper, method, {"rtol": rtol}))
    wrong = 0
    other_factors: dict[str, dict[str, list[float]]] = {}
    other_wrong: dict[str, int] = {}
    for group, cases in groups.items():
        every: list[float] = []
        runs, inside_runs = 0, 0
        for label, params, method, options in cases:
            factors, beyond, status, others = truth_factors(label, params, method, options, cheaper)
            wrong += beyond
            if not factors:
                print(f"  {group}: {label}: {status}, no estimate", flush=True)
                continue
            runs += 1
            inside_runs += all(1 / 3 <= f <= 3 for f in factors)
            every += factors
            for name, (f, bad) in others.items():
                other_factors.setdefault(name, {}).setdefault(group, []).extend(f)
                other_wrong[name] = other_wrong.get(name, 0) + bad
            print(f"  {group}: {label}: {status}; estimate / truth " + " ".join(f"{f:.2f}" for f in factors),
                  flush=True)
        inside, span = share(every)
        print(f"| estimate / truth | {group}: {inside_runs} of {runs} runs within 3 in every output; "
              f"{100 * inside:.0f} % of outputs; range {span} | {inside:.2f} | 1.00 | "
              f"{'met' if inside == 1 else 'missed'} |", flush=True)
    print(f"| complete beyond the claim | every run above | {wrong} | 0 | {'met' if wrong == 0 else 'missed'} |")
    chosen("random cases", groups["random cases"])
    chosen("random cases, stiff compliant contact", stiff_cases(seed, random))
    if candidates or cheaper:
        print("\n| lowest observed order | " + " | ".join(groups) + " | all | complete beyond the claim |\n"
              "|---|---|---|---|---|---|")
        for name, by_group in other_factors.items():
            cells = [f"{100 * share(by_group.get(g, []))[0]:.0f} % ({share(by_group.get(g, []))[1]})" for g in groups]
            total = share([f for fs in by_group.values() for f in fs])
            label = {"None": "none (order 2)", "4h and 8h": "h, 4h and 8h (order from 8h)"}.get(name, name)
            print(f"| {label} | " + " | ".join(cells) + f" | {100 * total[0]:.0f} % | {other_wrong[name]} |",
                  flush=True)


def true_over_claim(sol: kd.Solution) -> float:
    """A run's largest true error (IDAS at rtol 1e-10 on its output times) as a multiple of the claim."""
    ref = kd.simulate(sol.params, method="idas", rtol=1e-10, atol=1e-12, t_eval=sol.t, on_failure="return")
    rows = min(len(ref.t), len(sol.t))
    worst = 0.0
    for column in ["flexion_deg", *force_columns(sol.output_names)]:
        fine = np.asarray(sol[column])[:rows]
        if column == "contact_force":
            fine = kd.make_solver(sol.method).observed_contact_force(fine)
        limit = FLEXION_LIMIT if column == "flexion_deg" else FORCE_LIMIT * float(np.max(np.abs(fine)))
        worst = max(worst, float(np.max(np.abs(fine - np.asarray(ref[column])[:rows]))) / limit)
    return worst


def chosen(label: str, cases: list[tuple[str, kd.Parameters, str, dict]]) -> None:
    """The cases with defaults (the step chosen where the estimate at the default's misses the claim,
    ``kd.simulate``) against the one run at the default's step: how many end complete, what the second runs
    cost in steps, and the largest true error of a run whose step was chosen, as a multiple of the claim."""
    one = every = runs = steps_one = steps_every = 0
    worst = 0.0
    for _, params, method, options in cases:
        first = kd.simulate(params, method=method, on_failure="return", refine=False, **options)
        sol = kd.simulate(params, method=method, on_failure="return", **options)
        one, every = one + first.complete, every + sol.complete
        runs += 1 if sol.step_choice is None else sol.step_choice.runs
        steps_one += first.steps
        steps_every += sol.steps if sol.step_choice is None else sol.step_choice.steps
        if sol.step_choice is not None and sol.complete:
            worst = max(worst, true_over_claim(sol))
    truth = f"the chosen runs' true error {worst:.2f} of the claim at most" if runs > len(cases) else "none chosen"
    print(f"| complete with defaults | {label}: one run at the default's step / the step chosen ({runs} runs for "
          f"{len(cases)} cases, {steps_every / max(steps_one, 1):.2f}x the steps; {truth}) | {one} / {every} | - | |",
          flush=True)


def stiff_cases(seed: int, random: int) -> list[tuple[str, kd.Parameters, str, dict]]:
    """The random cases under a compliant contact 5 to 50 times stiffer than the preset's (k = 10^U(8.5, 9.5)
    N/m^1.5, drawn with ``seed + 2``)."""
    paper, rng = kd.preset("paper"), np.random.default_rng(seed + 2)
    return [(f"stiff {i}", paper.updated({**case, "contact.law": "compliant",
                                          "contact.stiffness": float(10 ** rng.uniform(8.5, 9.5))}),
             "generalized-alpha", {}) for i, case in enumerate(physics_cases(seed, random))]


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="interleaved repeats of the timed runs (default 15)")
    parser.add_argument("--random", type=int, default=20, help="random valid cases (default 20)")
    parser.add_argument("--seed", type=int, default=3, help="their seed (default 3)")
    parser.add_argument("--candidates", action="store_true", help="the other estimators, from the same runs")
    parser.add_argument("--cheaper", action="store_true",
                        help="also Richardson's estimate from the runs at h and 4h, its order from 8h (3/8 of a march)")
    parser.add_argument("--no-cost", action="store_true", help="leave out the timings")
    parser.add_argument("--no-accuracy", action="store_true", help="the timings alone")
    args = parser.parse_args()
    # Its compiled figures are of compiled code from the first step (a march compiles once it pays otherwise:
    # studies/compile_policy_benchmark.py); the processes it starts inherit this.
    os.environ.setdefault("KNEEDAE_COMPILE_AFTER", "0")
    estimate.step_doubling = _recorded  # the differences of the runs, for the candidates
    print("| target | case | measured | target | |\n|---|---|---|---|---|")
    if not args.no_cost:
        cost(args.repeats)
    if not args.no_accuracy:
        accuracy(args.random, args.seed, args.candidates, args.cheaper)


if __name__ == "__main__":
    main()
