"""Draw the frames and sign conventions of the model, from the paper preset at its initial pose.

Usage: ``python studies/frames_figure.py [--out DIR | --write-committed]``: writes ``frames.png`` into
``DIR`` (default ``./results/figures``), or with ``--write-committed`` into the repository's
``docs/figures/`` (the figure of ``docs/model.md``). Left: the whole shank, the fixed frame (X, Y) on the
femur, the tibial frame (X', Y') at the tibia's centre of mass, the angle alpha and the flexion
theta = pi - alpha, the load's direction and where ``gravity.vector = [0, -9.81]`` points. Right: the
joint, the contact point with the normal n (femur into tibia) and the tangent t, and the ligaments.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

import kneedae as kd

COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "figures"
DEFAULT_OUT = Path("results/figures")
poly = np.polynomial.polynomial


def _rotation(alpha: float) -> np.ndarray:
    return np.array([[math.cos(alpha), -math.sin(alpha)], [math.sin(alpha), math.cos(alpha)]])


def _arrow(ax: Axes, start, vector, text: str, color: str, where: str = "end", **kw) -> None:
    """An arrow from ``start`` along ``vector``, labelled at its end (or its middle)."""
    start, vector = np.asarray(start, float), np.asarray(vector, float)
    ax.annotate("", xy=start + vector, xytext=start,
                arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.6, "shrinkA": 0, "shrinkB": 0})
    spot = start + (1.12 if where == "end" else 0.5) * vector
    ax.text(*spot, text, color=color, ha="center", **{"va": "center", "fontsize": 9, **kw})


def _bones(ax: Axes, params: kd.Parameters, q: np.ndarray) -> None:
    """The femur (its bone below its profile) and the tibia as a shaft from its plateau to its far end."""
    f1, f2 = np.array(params["femur.profile"]), np.array(params["tibia.profile"])
    lo, hi = params["femur.domain"]
    x = np.linspace(lo, hi, 200)
    ax.fill_between(x, poly.polyval(x, f1), -0.25, color="0.85", lw=0)
    ax.plot(x, poly.polyval(x, f1), color="k", lw=1.5)
    ax.text(0.0, -0.17, "femur (fixed)\nbone: y < f1(x)", ha="center", fontsize=9)
    rot, r0 = _rotation(q[2]), q[:2]
    lo2, hi2 = params["tibia.domain"]
    xt = np.linspace(lo2, hi2, 100)
    plateau = r0[:, None] + rot @ np.vstack([xt, poly.polyval(xt, f2)])
    far = params["body.tibia_length"] - poly.polyval(0.0, f2)  # the tibia beyond its centre of mass
    outline = np.hstack([plateau, (r0[:, None] + rot @ np.array([[hi2, lo2], [-far, -far]]))])
    ax.fill(*outline, color=(0.75, 0.82, 0.95), lw=0)
    ax.plot(*plateau, color=(0.1, 0.3, 0.8), lw=1.5)
    ax.text(*(r0 + rot @ np.array([0.0, -0.6 * far]) + np.array([0.05, 0.0])), "tibia\nbone: y' < f2(x')",
            fontsize=9, color=(0.1, 0.3, 0.8))


def _frames(ax: Axes, params: kd.Parameters, q: np.ndarray) -> None:
    """Both frames, alpha and the flexion theta, the load and gravity."""
    rot, r0, size = _rotation(q[2]), q[:2], 0.06
    _arrow(ax, (0, 0), (size, 0), "X", "k")
    _arrow(ax, (0, 0), (0, size), "Y", "k")
    ax.plot(0, 0, "ko", ms=3)
    _arrow(ax, r0, rot @ (size, 0), "X'", (0.1, 0.3, 0.8))
    _arrow(ax, r0, rot @ (0, size), "Y'", (0.1, 0.3, 0.8))
    ax.plot(*r0, "o", color=(0.1, 0.3, 0.8), ms=4)
    ax.text(r0[0] + 0.012, r0[1] - 0.012, "(x0, y0)", fontsize=8, color=(0.1, 0.3, 0.8))
    arc = np.linspace(0.0, q[2], 60)
    ax.plot(r0[0] + 0.03 * np.cos(arc), r0[1] + 0.03 * np.sin(arc), color=(0.1, 0.3, 0.8), lw=0.8)
    ax.text(r0[0] + 0.01, r0[1] + 0.037, f"alpha = {math.degrees(q[2]):.0f} deg", fontsize=8, color=(0.1, 0.3, 0.8))
    knee = r0 + rot @ np.array([0.0, poly.polyval(0.0, np.array(params["tibia.profile"]))])
    theta = math.pi - q[2]
    arc = np.linspace(math.pi / 2 - theta, math.pi / 2, 40)
    ax.plot([knee[0], knee[0]], [knee[1], knee[1] + 0.1], color="0.4", ls="--", lw=0.8)
    ax.plot(knee[0] + 0.08 * np.cos(arc), knee[1] + 0.08 * np.sin(arc), color="0.3", lw=0.8)
    ax.text(knee[0] - 0.012, knee[1] + 0.09, f"flexion\ntheta = pi - alpha\n= {math.degrees(theta):.0f} deg",
            fontsize=8, color="0.3", ha="right")
    direction = np.array(params["load.direction"]) / np.linalg.norm(params["load.direction"])
    _arrow(ax, r0 + np.array([-0.03, 0.07]), 0.07 * direction, "load e, at (x0, y0): extends", "darkred", where="mid",
           va="bottom")
    _arrow(ax, r0 + np.array([0.1, 0.0]), (0.0, -0.07), "gravity.vector\n= [0, -9.81]\n(towards the femur)",
           "darkgreen")


def _joint(ax: Axes, params: kd.Parameters, q: np.ndarray, s: np.ndarray) -> None:
    """The joint: both profiles, the contact point with n and t, the ligaments."""
    f1, f2 = np.array(params["femur.profile"]), np.array(params["tibia.profile"])
    rot, r0 = _rotation(q[2]), q[:2]
    x = np.linspace(-0.05, 0.045, 200)
    ax.fill_between(x, poly.polyval(x, f1), -0.02, color="0.85", lw=0)
    ax.plot(x, poly.polyval(x, f1), color="k", lw=1.5, label="femur: y = f1(x)")
    lo2, hi2 = params["tibia.domain"]
    xt = np.linspace(lo2, hi2, 100)
    ax.plot(*(r0[:, None] + rot @ np.vstack([xt, poly.polyval(xt, f2)])), color=(0.1, 0.3, 0.8), lw=1.5,
            label="tibia: y' = f2(x')")
    contact = np.array([s[0], poly.polyval(s[0], f1)])
    slope = poly.polyval(s[0], poly.polyder(f1))
    n, t = np.array([-slope, 1.0]), np.array([1.0, slope])
    n, t = n / np.linalg.norm(n), t / np.linalg.norm(t)
    _arrow(ax, contact, 0.012 * n, "n", "darkred")
    _arrow(ax, contact, 0.012 * t, "t", "darkred")
    ax.plot(*contact, "o", color="darkred", ms=4)
    ax.text(contact[0] - 0.004, contact[1] - 0.012, "C: xc on the femur,\nxc' on the tibia", fontsize=8,
            color="darkred", ha="right")
    for name in params.ligament_names:
        tib = r0 + rot @ np.array(params[f"ligaments.{name}.tibia"])
        fem = np.array(params[f"ligaments.{name}.femur"])
        ax.plot(*np.column_stack([tib, fem]), color="tab:orange", lw=1.2)
        ax.plot(*tib, "s", color="tab:orange", ms=3)
        ax.text(*(0.5 * (tib + fem)), name, fontsize=8, color="tab:orange")
    ax.set_xlim(-0.045, 0.05)
    ax.set_ylim(-0.01, 0.1)
    ax.legend(loc="upper left", fontsize=8)


def draw(params: kd.Parameters, path: Path) -> None:
    """The two panels, at the initial pose of ``params``, saved to ``path``."""
    q, s = kd.get_model(params).initial_pose(params)
    fig = Figure(figsize=(11, 6.2))
    whole, joint = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.15, 1]})
    _bones(whole, params, q)
    _frames(whole, params, q)
    whole.set_xlim(-0.12, 0.32)
    whole.set_ylim(-0.22, 0.44)
    whole.set_title(f"frames at the initial pose (theta0 = {params['initial.flexion_deg']:g} deg)", fontsize=10)
    _joint(joint, params, q, s)
    joint.set_title("the joint: contact point, normal, tangent, ligaments", fontsize=10)
    for ax in (whole, joint):
        ax.set_aspect("equal")
        ax.set_xlabel("X (m), fixed frame")
        ax.grid(alpha=0.3)
    whole.set_ylabel("Y (m), fixed frame")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/frames_figure.py",
                                     description=__doc__.split("\n\n")[0])
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                       help=f"output folder (default ./{DEFAULT_OUT})")
    where.add_argument("--write-committed", action="store_true", help="write docs/figures/frames.png in the repository")
    args = parser.parse_args(argv)
    out = COMMITTED if args.write_committed else args.out
    out.mkdir(parents=True, exist_ok=True)
    draw(kd.preset("paper"), out / "frames.png")
    print(f"wrote {out / 'frames.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
