"""Write ``trajectories.npz``: a fixed set of runs whose trajectories ``tests/model/test_baseline.py`` holds every later
version to (the paper's presets and their variants, every method, fixed and error-controlled steps, events).

Run from the repository's root, only when a change of the numbers is intended and explained:
``python tests/baseline/make_trajectories.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import kneedae as kd  # noqa: E402

HERE = Path(__file__).resolve().parent
#: Each run: a name, the preset, its overrides and its solver options. Short horizons keep the file small; the
#: pulse's end (0.1 s) and the peak of the response are inside the 0.2 s ones.
TABLE = [[0.0, 0.0, 0.0], [0.01, -40.0, 10.0], [0.03, -60.0, 0.0], [0.05, 0.0, 0.0]]
RUNS: dict[str, tuple[str, dict, dict]] = {
    "paper-generalized-alpha": ("paper", {}, {"method": "generalized-alpha"}),
    "paper-hht": ("paper", {}, {"method": "hht"}),
    "paper-newmark": ("paper", {}, {"method": "newmark", "t_end": 0.12}),
    "paper-idas": ("paper", {}, {"method": "idas", "rtol": 1e-8}),
    "paper-generalized-alpha-rtol": ("paper", {}, {"method": "generalized-alpha", "rtol": 1e-6}),
    "paper-mu0.3": ("paper", {"friction.mu": 0.3}, {"method": "generalized-alpha"}),
    "paper-rectangular": ("paper", {"load.shape": "rectangular"}, {"method": "generalized-alpha", "t_end": 0.15}),
    "paper-table": ("paper", {"load.shape": "table", "load.table": TABLE}, {"method": "generalized-alpha",
                                                                         "t_end": 0.08}),
    "paper-table-idas": ("paper", {"load.shape": "table", "load.table": TABLE}, {"method": "idas", "rtol": 1e-8,
                                                                              "t_end": 0.08}),
    "paper-compliant": ("paper", {"contact.law": "compliant"}, {"method": "generalized-alpha", "t_end": 0.15}),
    "paper-foundation": ("paper", {"contact.law": "elastic-foundation"}, {"method": "generalized-alpha",
                                                                         "t_end": 0.15}),
    "blankevoort-generalized-alpha": ("blankevoort", {}, {"method": "generalized-alpha"}),
    "blankevoort-idas": ("blankevoort", {}, {"method": "idas", "rtol": 1e-8}),
    "paper-lift-off": ("paper", {"load.direction": [0.0, 1.0], "load.peak": 1000.0},
                       {"method": "generalized-alpha", "t_end": 0.01, "on_failure": "return"}),
    "paper-domain-idas": ("paper", {"load.peak": 3000.0}, {"method": "idas", "rtol": 1e-8, "t_end": 0.05,
                                                           "on_failure": "return"}),
}
#: The columns held: the flexion and every force a user reads.
EVERY = 5  # every 5th output row, and the last


def run(name: str) -> kd.Solution:
    preset, overrides, options = RUNS[name]
    options = dict(options)
    method = options.pop("method")
    return kd.simulate(kd.preset(preset), overrides=overrides, method=method, **options)


def columns(sol: kd.Solution) -> list[str]:
    return ["t", "flexion_deg", "x0", "y0", "contact_force", "friction_force", "load",
            *[f"force_{m}" for m in sol.ligaments]]


def rows(sol: kd.Solution) -> np.ndarray:
    n = len(sol.t)
    keep = sorted(set(range(0, n, EVERY)) | {n - 1})
    return np.array(keep)


def main() -> None:
    data = {}
    for name in RUNS:
        sol = run(name)
        keep = rows(sol)
        for column in columns(sol):
            values = sol.t if column == "t" else sol[column]
            data[f"{name}/{column}"] = np.asarray(values)[keep]
        data[f"{name}/status"] = np.array(sol.status.value)
        data[f"{name}/steps"] = np.array(sol.steps)
        data[f"{name}/events"] = np.array([f"{e.cause}@{e.time!r}" for e in sol.events])
        print(f"{name}: {sol.status.value}, {sol.steps} steps, {len(keep)} rows")
    np.savez_compressed(HERE / "trajectories.npz", **data)


if __name__ == "__main__":
    main()
