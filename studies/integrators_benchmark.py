"""Benchmark: work against precision of the error-controlled one-step methods beside IDAS, each ratio beside its
target (docs/integrators.md).

Usage: ``python studies/integrators_benchmark.py [--repeat N] [--quick]``. On three cases (the default case,
a stick-slip case with friction.mu = 0.043, and the default case over a 2 s horizon) it runs
generalized-alpha, HHT and Newmark at rtol 1e-3 ... 1e-6 and IDAS at the same rtol, and prints for each the
largest errors in flexion (deg) and N (N) against IDAS at rtol 1e-11 on the output grid, the steps and the
wall time (least of ``--repeat``, compiled, after a warm-up). Then the targets:

- the slope of log flexion error against log rtol over 1e-3 ... 1e-6 (target 0.6-1.4);
- the ratio of each method's flexion and N errors to IDAS's at the same rtol (target <= 10);
- the steps error control needs to reach the error of a fixed h = 1e-4 s (log-log interpolation between the
  rtols), as a fraction of the fixed step's (targets: 0.75 stick-slip, 1.0 on the 2 s horizon);
- the wall time to 1e-5 deg on the default case (interpolated) against IDAS's (target <= 1).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import kneedae as kd

RTOLS = (1e-3, 1e-4, 1e-5, 1e-6)
#: Tighter tolerances run only to interpolate the steps and the time needed for a given error.
FINER = (3e-7, 1e-7)
METHODS = ("generalized-alpha", "hht", "newmark")
CASES = {"default": {}, "stick-slip (mu 0.043)": {"friction.mu": 0.043}, "2 s horizon": {"simulation.t_end": 2.0}}


def timed(repeat: int, params: kd.Parameters, **options) -> tuple[kd.Solution, float]:
    """The run and its least wall time of ``repeat`` (after a warm-up)."""
    kd.simulate(params, on_failure="return", **options)
    best, out = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = kd.simulate(params, on_failure="return", **options)
        best = min(best, time.perf_counter() - start)
    assert out is not None
    return out, best


def errors(sol: kd.Solution, ref: kd.Solution) -> tuple[float, float]:
    n = len(sol.t)
    return (float(np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"][:n]))),
            float(np.max(np.abs(sol.N - ref.N[:n]))))


def mark(value: float, ok: bool) -> str:
    return f"{value:.3g} ({'met' if ok else 'MISSED'})"


def main() -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of each, the least kept (default 3)")
    parser.add_argument("--quick", action="store_true", help="the default case only")
    args = parser.parse_args()
    cases = dict(list(CASES.items())[:1]) if args.quick else CASES
    for name, overrides in cases.items():
        params = kd.load_parameters(overrides=overrides)
        ref = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13)
        print(f"\n== {name}: reference idas rtol 1e-11, {params['simulation.t_end']:g} s ==")
        print(f"{'method':<18} {'rtol':>7} {'flex err':>10} {'N err':>10} {'steps':>7} {'wall s':>8}  "
              f"{'flex/idas':>9} {'N/idas':>7}")
        table: dict[str, list[tuple[float, float, int, float]]] = {}
        for method in ("idas", *METHODS):
            rows = []
            for rtol in RTOLS + FINER:
                sol, wall = timed(args.repeat, params, method=method, rtol=rtol)
                flex, force = errors(sol, ref)
                rows.append((flex, force, sol.steps, wall))
            table[method] = rows
        for method, rows in table.items():
            for rtol, (flex, force, steps, wall), idas in zip(RTOLS + FINER, rows, table["idas"]):
                ratio = "" if method == "idas" else f"{flex / idas[0]:9.2g} {force / idas[1]:7.2g}"
                print(f"{method:<18} {rtol:7.0e} {flex:10.2e} {force:10.2e} {steps:7d} {wall:8.4f}  {ratio}")
        print("targets:")
        for method in METHODS:
            rows = table[method]
            flex = np.array([r[0] for r in rows])
            slope = float(np.polyfit(np.log10(RTOLS), np.log10(flex[:len(RTOLS)]), 1)[0])
            ratios = [r[k] / i[k] for r, i in list(zip(rows, table["idas"]))[:len(RTOLS)] for k in (0, 1)]
            worst = max(max(ratios), 1 / min(ratios))
            print(f"  {method}: slope {mark(slope, 0.6 <= slope <= 1.4)} [0.6-1.4]; "
                  f"worst error ratio to idas {mark(worst, worst <= 10)} [<= 10]")
            fixed = kd.simulate(params, method=method, dt=1e-4, on_failure="return")
            fixed_error = errors(fixed, ref)[0]
            # log-log between the rtols (the errors fall with rtol)
            steps = np.exp(np.interp(np.log(fixed_error), np.log(flex[::-1]),
                                     np.log(np.array([r[2] for r in rows], dtype=float)[::-1]),
                                     left=np.nan, right=np.nan))
            target = 0.75 if "stick" in name else 1.0
            if name != "default":
                print(f"    steps to the fixed h = 1e-4 s error ({fixed_error:.2e} deg): {steps:.0f} of "
                      f"{fixed.steps}: {mark(steps / fixed.steps, steps / fixed.steps <= target)} [<= {target:g}]")
            if name == "default":
                walls = np.array([r[3] for r in rows])
                mine = np.exp(np.interp(np.log(1e-5), np.log(flex[::-1]), np.log(walls[::-1]),
                                        left=np.nan, right=np.nan))
                idas_flex = np.array([r[0] for r in table["idas"]])
                theirs = np.exp(np.interp(np.log(1e-5), np.log(idas_flex[::-1]),
                                          np.log(np.array([r[3] for r in table["idas"]])[::-1]),
                                          left=np.nan, right=np.nan))
                print(f"    wall time to 1e-5 deg: {mine:.4f} s, idas {theirs:.4f} s: "
                      f"{mark(mine / theirs, mine / theirs <= 1)} [<= 1]")


if __name__ == "__main__":
    main()
