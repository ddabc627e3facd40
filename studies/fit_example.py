"""The worked fitting example of the README: targets, fit, figures.

Usage: ``python studies/fit_example.py [--out DIR | --write-committed]``. Writes ``fit_targets.csv`` (100
samples of the four ligament forces from a forward run with MC stiffened by 30 % and PC softened by 35 %,
plus Gaussian noise of 1 N, seed 3), then runs ``kneedae fit --starts 8 --profile`` on it into ``fit/``
(fit.json, fitted.toml, fit.png, starts.png, profiles.png), both in ``DIR`` (default
``./results/fit_example``). With ``--write-committed`` they are the repository's ``studies/fit_targets.csv``
and ``studies/figures/fit/``, written from the repository's root so that fit.json names them by relative
paths.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

import kneedae as kd
from kneedae import cli
from kneedae.fitting import sample

HERE = Path(__file__).parent
DEFAULT_OUT = Path("results/fit_example")
TRUTH = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}
FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/fit_example.py",
                                     description=__doc__.split("\n\n")[0])
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                       help=f"output folder (default ./{DEFAULT_OUT})")
    where.add_argument("--write-committed", action="store_true",
                       help="write studies/fit_targets.csv and studies/figures/fit/ in the repository")
    args = parser.parse_args(argv)
    sol = kd.simulate(overrides=TRUTH)
    times = np.linspace(0.002, 0.2, 100)
    values = sample(sol, times, FORCES) + np.random.default_rng(3).standard_normal((len(times), len(FORCES)))
    lines = ["t," + ",".join(FORCES)] + [f"{t:.6g}," + ",".join(f"{v:.4f}" for v in row)
                                        for t, row in zip(times, values)]
    if args.write_committed:
        os.chdir(HERE.parent)  # relative paths in fit.json
        targets, fit_out = Path("studies/fit_targets.csv"), Path("studies/figures/fit")
    else:
        targets, fit_out = args.out / "fit_targets.csv", args.out / "fit"
    targets.parent.mkdir(parents=True, exist_ok=True)
    targets.write_text("\n".join(lines) + "\n")
    return cli.main(["fit", str(targets), "--starts", "8", "--profile", "--out", str(fit_out)])


if __name__ == "__main__":
    raise SystemExit(main())
