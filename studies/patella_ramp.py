"""A slow quadriceps ramp against the quasi-static extension curve (docs/patellofemoral.md#a-slow-ramp): the patella
preset's knee extended dynamically by its quadriceps rising linearly (``muscles.quadriceps.shape = "ramp"``) from a
1 N tone by ``--peak`` N over T seconds, for several T; at each of some flexions, its tendon-to-quadriceps
ratio, tendon angle and moment arm beside the static curve's at that flexion and that quadriceps force.

Usage: ``python studies/patella_ramp.py [--peak N] [--durations 0.25,1,4,16,64] [--flexions 28,25,22,19]``.

Each run is IDAS at rtol 1e-8 (output every 1 ms), no external load and no friction (the static curves have none).
Nothing damps the knee then (its ligaments and contacts are elastic), so it rings about its slow path, set going by
its start and by the ramp's kink: each column is taken at a flexion as the line fitted to it over the rows within
0.5 deg of that flexion (:func:`at_flexion`), which averages the ringing out. The static point
(``kneedae.patella.extension_curve`` at the flexion and the force the run has there) holds the knee with the moment
M; the run has no such moment, so M is what the knee's inertia supplies there, and goes to 0 as the ramp slows.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import kneedae as kd
from kneedae.patella import extension_curve

COLUMNS = ("t", "quadriceps_force", "tendon_ratio", "tendon_angle_deg", "moment_arm_mm")
#: Half the flexion window each run's columns are fitted over (deg): wide enough to hold many of the knee's rings,
#: narrow beside the curves' bends (the ratio changes by 0.008 per deg near 25 deg).
HALF_WINDOW = 0.5


def ramp(peak: float, duration: float) -> kd.Parameters:
    """The patella preset, its quadriceps ramped from a 1 N tone by ``peak`` over ``duration``, no load or friction."""
    return kd.preset("patella").updated({
        "load.peak": 0.0, "friction.mu": 0.0, "muscles.quadriceps.tone": 1.0, "muscles.quadriceps.shape": "ramp",
        "muscles.quadriceps.peak": peak, "muscles.quadriceps.onset": 0.0, "muscles.quadriceps.duration": duration,
        "simulation.t_end": duration, "simulation.dt": 1e-3})


def at_flexion(sol: kd.Solution, flexion: float, half: float = HALF_WINDOW) -> dict[str, float] | None:
    """The run's columns at ``flexion``: each fitted by least squares as a line in the flexion over the rows within
    ``half`` deg of it (which average out the knee's ringing), evaluated there; None where fewer than 10 rows are."""
    rows = np.flatnonzero(np.abs(sol["flexion_deg"] - flexion) <= half)
    if rows.size < 10:
        return None
    x = sol["flexion_deg"][rows] - flexion
    return {c: float(np.polyfit(x, sol[c][rows], 1)[1]) for c in COLUMNS}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--peak", type=float, default=300.0, help="the ramp's rise above the 1 N tone (N)")
    parser.add_argument("--durations", default="0.25,1,4,16,64", help="the ramps' durations, s (comma-separated)")
    parser.add_argument("--flexions", default="28,25,22,19", help="the flexions compared, deg (comma-separated)")
    args = parser.parse_args(argv)
    durations = [float(x) for x in args.durations.split(",")]
    flexions = [float(x) for x in args.flexions.split(",")]
    print(f"ramp: quadriceps 1 N tone + {args.peak:g} N over T, IDAS rtol 1e-8; dynamic (fitted over +-{HALF_WINDOW:g} "
          "deg) / static at each flexion")
    print("     T  flexion       Fq  PT/Q dyn   static     diff  angle dyn   static     diff   arm dyn   static     "
          "diff  M static")
    status = 0
    for duration in durations:
        params = ramp(args.peak, duration)
        sol = kd.simulate(params, method="idas", rtol=1e-8, on_failure="return")
        if not sol.complete:
            end = sol.termination
            print(f"{duration:6g}  {end.status.value}: {end.cause} at t = {end.time:.6g} s, value {end.value:.6g}")
            status = 1
        for flexion in flexions:
            d = at_flexion(sol, flexion)
            if d is None:
                print(f"{duration:6g}  {flexion:7g}  not reached by t = T")  # the knee lags a fast ramp
                continue
            static = extension_curve(params, quadriceps_force=d["quadriceps_force"], lower=flexion,
                                     upper=flexion + 1e-9).points[0].values
            pairs = [(d["tendon_ratio"], static["ratio"], 4), (d["tendon_angle_deg"], static["tendon_angle_deg"], 3),
                     (d["moment_arm_mm"], static["moment_arm_mm"], 3)]
            cells = "".join(f"  {a:8.{n}f}  {b:7.{n}f}  {a - b:+7.{n}f}" for a, b, n in pairs)
            print(f"{duration:6g}  {flexion:7g}  {d['quadriceps_force']:7.1f}{cells}  {static['holding_moment']:+8.3f}")
    return status


if __name__ == "__main__":
    sys.exit(main())
