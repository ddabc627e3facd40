"""Make the README's figures: the model at two instants, two figures of the default run, the work-precision
figure and the worked fit's figure.

- ``model.png``: the model at t = 0 and at minimum flexion (``kneedae show`` draws t = 0 alone);
- ``default_ligament_forces.png``, ``default_contact_vs_flexion.png``: two figures of ``kneedae simulate``;
- ``compare/work_precision.png``: redrawn from the committed ``studies/figures/compare/compare.csv`` (what
  ``kneedae compare --out studies/figures/compare`` measured), so the figure and the README's table are the
  same measurement;
- ``fit/fit.png``: the worked fit of ``studies/fit_example.py`` run again (its numbers are deterministic).

Usage: ``python studies/make_figures.py [--out DIR | --write-committed]``: into ``DIR`` (default
``./results/figures``), or with ``--write-committed`` into the repository's ``studies/figures/``. The
studies' figures come from ``python studies/run_studies.py``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import kneedae as kd
from kneedae.plots import plot_contact_vs_flexion, plot_fit, plot_geometry, plot_ligament_forces, plot_work_precision

HERE = Path(__file__).parent
COMMITTED = HERE / "figures"
DEFAULT_OUT = Path("results/figures")
NUMBERS = ("wall_s", "max_flexion_error_deg", "max_contact_force_error_N", "max_ligament_force_error_N")


def compare_rows(path: Path) -> list[dict]:
    """The rows of a ``compare.csv`` as :func:`kneedae.compare.compare` returns them (label, value, numbers)."""
    rows = []
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            *options, setting = row["setting"].split()
            rows.append({"method": row["method"], "label": " ".join([row["method"], *options]),
                         "value": float(setting.split("=")[1]), **{k: float(row[k]) for k in NUMBERS}})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/make_figures.py",
                                     description=__doc__.split("\n\n")[0])
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                       help=f"output folder (default ./{DEFAULT_OUT})")
    where.add_argument("--write-committed", action="store_true", help="write into studies/figures/ in the repository")
    args = parser.parse_args(argv)
    out = COMMITTED if args.write_committed else args.out
    for folder in (out, out / "compare", out / "fit"):
        folder.mkdir(parents=True, exist_ok=True)
    params = kd.preset()
    sol = kd.simulate(params)
    i_min = int(sol["flexion_deg"].argmin())
    plot_geometry(params, out / "model.png", sol=sol, times=(float(sol.t[i_min]),))
    plot_ligament_forces(sol, out / "default_ligament_forces.png")
    plot_contact_vs_flexion(sol, out / "default_contact_vs_flexion.png")
    plot_work_precision(compare_rows(COMMITTED / "compare" / "compare.csv"), out / "compare" / "work_precision.png",
                        params)
    plot_fit(kd.fit(str(HERE / "fit_targets.csv")), out / "fit" / "fit.png")
    print(f"wrote {out}/model.png, default_ligament_forces.png, default_contact_vs_flexion.png, "
          "compare/work_precision.png, fit/fit.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
