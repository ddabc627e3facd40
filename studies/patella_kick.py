"""A kick with the patella preset (docs/patellofemoral.md#a-kick): the quadriceps contracting impulsively from its
tone, no external impulse, from several initial flexions; the peak patellofemoral, tibiofemoral and tendon forces.

Usage: ``python studies/patella_kick.py [--peak N] [--duration S] [--flexions 10,30,50]``.

Each run is the default generalized-alpha run (its error estimate holds it to 0.01 deg and 1 % of each force's
peak; a run that does not meet it is reported as such). Printed per initial flexion: the patellofemoral force at
rest and its peak (with its time and its ratio to the quadriceps' peak), the tibiofemoral contact force's peak, the
tendon's peak, and the least flexion the kick reaches.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import kneedae as kd


def kick(flexion: float, peak: float, duration: float) -> kd.Solution:
    case = {"initial.flexion_deg": flexion, "muscles.quadriceps.peak": peak,
            "muscles.quadriceps.duration": duration, "load.peak": 0.0}
    return kd.simulate(kd.preset("patella").updated(case), on_failure="return")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--peak", type=float, default=1000.0, help="the contraction above the tone (N)")
    parser.add_argument("--duration", type=float, default=0.05, help="its duration (s), a half-sine")
    parser.add_argument("--flexions", default="10,30,50", help="initial flexions (deg)")
    args = parser.parse_args(argv)
    tone = kd.preset("patella")["muscles.quadriceps.tone"]
    print(f"kick: quadriceps {tone:g} N tone + {args.peak:g} N half-sine over {1000 * args.duration:g} ms, "
          "no external impulse")
    print(f"{'flexion':>7} {'PF rest':>8} {'PF peak':>8} {'at ms':>6} {'PF/Q':>5} {'TF peak':>8} {'at ms':>6} "
          f"{'PT peak':>8} {'min flex':>8}  status")
    failed = False
    for flexion in (float(x) for x in args.flexions.split(",")):
        sol = kick(flexion, args.peak, args.duration)
        pf, quadriceps = sol["pf_contact_force"], sol["quadriceps_force"]
        i = int(np.argmax(pf))
        status = "complete" if sol.complete else sol.status.value
        failed = failed or not sol.complete
        j = int(np.argmax(sol["contact_force"]))
        print(f"{flexion:7.0f} {pf[0]:8.1f} {pf[i]:8.1f} {1000 * sol.t[i]:6.1f} {pf[i] / np.max(quadriceps):5.2f} "
              f"{sol['contact_force'][j]:8.1f} {1000 * sol.t[j]:6.1f} {np.max(sol['tendon_force']):8.1f} "
              f"{np.min(sol['flexion_deg']):8.2f}  {status}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
