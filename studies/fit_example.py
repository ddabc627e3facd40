"""The worked fitting example of the README: targets, fit, figure.

Usage: ``python studies/fit_example.py``. Writes ``studies/fit_targets.csv`` (100 samples of the four
ligament forces from a forward run with MC stiffened by 30 % and PC softened by 35 %, plus Gaussian
noise of 1 N, seed 3), then runs ``kneedae fit`` on it into ``studies/figures/fit/`` (fit.json,
fitted.toml, fit.png).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import kneedae as kd
from kneedae import cli
from kneedae.fitting import sample

HERE = Path(__file__).parent
TRUTH = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}
FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]


def main() -> int:
    sol = kd.simulate(overrides=TRUTH)
    times = np.linspace(0.002, 0.2, 100)
    values = sample(sol, times, FORCES) + np.random.default_rng(3).standard_normal((len(times), len(FORCES)))
    lines = ["t," + ",".join(FORCES)] + [f"{t:.6g}," + ",".join(f"{v:.4f}" for v in row)
                                        for t, row in zip(times, values)]
    os.chdir(HERE.parent)  # relative paths in fit.json
    Path("studies/fit_targets.csv").write_text("\n".join(lines) + "\n")
    return cli.main(["fit", "studies/fit_targets.csv", "--out", "studies/figures/fit"])


if __name__ == "__main__":
    raise SystemExit(main())
