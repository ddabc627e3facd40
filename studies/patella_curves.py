"""The quasi-static extension curves of docs/patellofemoral.md: the patellar tendon to quadriceps force ratio, the
tendon's angle and moment arm, the patellofemoral contact force, against flexion, beside the published values.

Usage: ``python studies/patella_curves.py [--out DIR | --write-committed]``: writes ``patella_curves.png`` and
``patella_curves.csv`` into ``DIR`` (default ``./results/figures``), or with ``--write-committed`` the figure into
the repository's ``docs/figures/`` (the figure of docs/patellofemoral.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kneedae.cli.common import csv_text
from kneedae.patella import extension_curve
from kneedae.patella.report import plot_extension, rows

COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "figures"
DEFAULT_OUT = Path("results/figures")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default ./results/figures)")
    parser.add_argument("--write-committed", action="store_true",
                        help="write the figure into docs/figures/ instead of --out (default: ./results/figures)")
    parser.add_argument("--quadriceps", type=float, default=100.0, help="the quadriceps force, N (default 100)")
    args = parser.parse_args()
    result = extension_curve(quadriceps_force=args.quadriceps, lower=0.0, upper=90.0, step=1.0)
    out = COMMITTED if args.write_committed else args.out
    out.mkdir(parents=True, exist_ok=True)
    plot_extension(result, out / "patella_curves.png")
    if not args.write_committed:
        header, table = rows(result)
        (out / "patella_curves.csv").write_text(csv_text(header, table))
    reached = result.column("flexion_deg")
    print(f"solved from {reached[0]:g} to {reached[-1]:g} deg; written patella_curves.png in {out}")
    for stop in result.stops:
        print(f"stopped {stop}")


if __name__ == "__main__":
    main()
