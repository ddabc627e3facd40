"""Make the README's figures: ``python studies/make_figures.py`` writes into studies/figures/."""

from pathlib import Path

import kneedae as kd
from kneedae.plots import plot_contact_vs_flexion, plot_geometry, plot_ligament_forces

OUT = Path(__file__).parent / "figures"


def main() -> None:
    OUT.mkdir(exist_ok=True)
    params = kd.preset()
    sol = kd.simulate(params)
    model = kd.get_model(params)
    i_min = int(sol["flexion_deg"].argmin())
    plot_geometry(model, params, OUT / "model.png", sol, times=(float(sol.t[i_min]),))
    plot_ligament_forces(sol, OUT / "default_ligament_forces.png")
    plot_contact_vs_flexion(sol, OUT / "default_contact_vs_flexion.png")
    print(f"wrote {OUT}/model.png, default_ligament_forces.png, default_contact_vs_flexion.png")


if __name__ == "__main__":
    main()
