"""The geometry of a parameter set, to scale: ``kneedae show`` and :func:`plot_geometry`.

Every point and direction comes from the model's own geometry Functions (:class:`~kneedae.KneeModel`'s
``femur_profile``, ``tibia_profile``, ``to_fixed``, ``contact_geometry``, ``insertions``,
``external_load``, and with the patella ``patella_points``), so the figure shows what the equations use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Arc, Patch

from .. import codegen
from ..api import get_model
from ..errors import OptionError, option, show
from ..loads import load_peak
from ..model import KneeModel
from ..parameters import Parameters, require_parameters
from ..schema import ligament_ends
from ..solution import Solution
from ..solvers.blocks import first
from ..style import PALETTE, POINTS_COLOUR, POINTS_STYLE, describe_differences, figure_axes, finish_figure

#: Colours of the parts, from the Okabe-Ito palette.
COLOURS = {"femur": PALETTE[0], "tibia": PALETTE[2], "ligament": PALETTE[5], "contact": PALETTE[1],
           "normal": PALETTE[3], "load": PALETTE[4], "gravity": PALETTE[6], "frame": "#555555", "muscle": "#882255",
           "trochlea": PALETTE[0], "patella": "#332288", "tendon": "#999933"}
BONE = "0.85"  # the bone side's shading
PATELLA_FILL = to_rgba(COLOURS["patella"], 0.18)  # the patella's, told apart from the femur's bone behind it
LABEL_BOX = {"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8}  # a label over bone or lines
PROFILE_POINTS = 120


#: The marker of a ligament's insertion on each body, and its style.
LIGAMENT_MARKERS: dict[str, tuple[str, dict[str, Any]]] = {
    "tibia": ("o", {"mfc": "white", "ms": 5}), "femur": ("s", {"ms": 4.5}), "patella": ("^", {"mfc": "white", "ms": 5})}


def _column(x) -> np.ndarray:
    return np.array(x, dtype=float).reshape(-1)


def _xy(point) -> tuple[float, float]:
    return float(point[0]), float(point[1])


@dataclass(frozen=True)
class Pose:
    """The model's geometry at one state, in the fixed frame (m); arrays from the model's Functions."""

    label: str
    q: np.ndarray
    s: np.ndarray
    femur: np.ndarray  # (2, n) femoral profile over its domain
    tibia: np.ndarray  # (2, n) tibial profile over its domain
    tibia_bone: np.ndarray  # (2, m) outline of the tibia's bone side, closed
    contact_femur: np.ndarray
    contact_tibia: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    insertions_tibia: np.ndarray  # (2, k) each ligament's first end: on the tibia (on the patella, femur-patella)
    insertions_femur: np.ndarray  # (2, k) and its second: on the femur (on the patella, patella-tibia)
    patella: PatellaPose | None = None  # with a [patella] table


@dataclass(frozen=True)
class PatellaPose:
    """The patella's geometry at one state, in the fixed frame (m), from the model's ``patella_points``."""

    trochlea: np.ndarray  # (2, n) the trochlea's profile over its domain
    surface: np.ndarray  # (2, n) the patella's articular profile over its domain, at its pose
    bone: np.ndarray  # (2, m) the patella's outline, closed: its profile, then its tendon pole and muscle insertions
    contact_trochlea: np.ndarray  # the patellofemoral contact point on each profile
    contact_patella: np.ndarray
    normal: np.ndarray  # the trochlea's unit outward normal there: the contact force's direction on the patella
    pole: np.ndarray  # the tendon's ends
    tuberosity: np.ndarray
    insertions: np.ndarray  # (2, k) each muscle on the patella: its insertion and its femoral point
    origins: np.ndarray


def patella_poses(model: KneeModel, params: Parameters, p: np.ndarray, q: np.ndarray, s: np.ndarray,
                  n: int = PROFILE_POINTS) -> list[PatellaPose]:
    """The patella's geometry at each state (the columns of ``q`` (6, f) and ``s`` (4, f)), evaluated over all of
    them at once; the profiles over their domains are the model's points at abscissae spread over them."""
    q = np.asarray(q, float).reshape(model.sizes.q, -1, order="F")
    s = np.asarray(s, float).reshape(model.sizes.s, -1, order="F")
    f = q.shape[1]
    (lo_t, hi_t), (lo_p, hi_p) = params["patella.trochlea_domain"], params["patella.surface_domain"]
    along = np.repeat(s, n, axis=1)
    along[2], along[3] = np.tile(np.linspace(float(lo_t), float(hi_t), n), f), \
        np.tile(np.linspace(float(lo_p), float(hi_p), n), f)
    trochlea, surface = (np.array(x).reshape(2, f, n) for x in model.patella_points(np.repeat(q, n, axis=1), along,
                                                                                     p)[:2])
    points = [np.array(x) for x in model.patella_points(q, s, p)]
    contact_t, contact_p, normal, pole, tuberosity = (x.reshape(2, f) for x in points[:5])
    k = points[5].shape[1] // f
    insertions, origins = (x.reshape(2, f, k) for x in points[5:])
    poses = []
    for j in range(f):
        bone = np.hstack([surface[:, j], _closing(surface[:, j], np.column_stack([pole[:, j], insertions[:, j]]))])
        poses.append(PatellaPose(trochlea[:, j], surface[:, j], bone, contact_t[:, j], contact_p[:, j], normal[:, j],
                                 pole[:, j], tuberosity[:, j], insertions[:, j], origins[:, j]))
    return poses


def _closing(profile: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` in the order that closes an outline from the profile's last point back to its first: by their
    projection on the profile's chord, from its last end to its first."""
    chord = profile[:, -1] - profile[:, 0]
    return points[:, np.argsort(-(chord @ (points - profile[:, :1])))]


def profiles(model: KneeModel, params: Parameters, p: np.ndarray, n: int = PROFILE_POINTS):
    """The femoral profile (fixed frame) and the tibial profile (tibial frame) over their domains, as (2, n)
    arrays, and the depth of the bone bands drawn beside them (m)."""
    (lo1, hi1), (lo2, hi2) = params["femur.domain"], params["tibia.domain"]
    x1, x2 = np.linspace(float(lo1), float(hi1), n), np.linspace(float(lo2), float(hi2), n)
    femur = np.vstack([x1, _column(model.femur_profile(x1[None, :], p))])
    tibia = np.vstack([x2, _column(model.tibia_profile(x2[None, :], p))])
    depth = 0.3 * (x2[-1] - x2[0])
    return femur, tibia, depth


def pose(model: KneeModel, params: Parameters, p: np.ndarray, q: np.ndarray, s: np.ndarray, label: str) -> Pose:
    """The geometry of the state (q, s)."""
    femur, tibia, depth = profiles(model, params, p)
    band = np.hstack([tibia, (tibia - np.array([[0.0], [depth]]))[:, ::-1]])  # bone on y' < f2
    fixed = lambda rho: np.array(model.to_fixed(q, rho))  # noqa: E731
    cf, ct, nrm, tng = (_column(x) for x in model.contact_geometry(q, s, p))
    tib, fem = (np.array(x) for x in model.insertions(q, p))
    patella = patella_poses(model, params, p, q, s)[0] if model.structure.patella else None
    return Pose(label, np.asarray(q, float), np.asarray(s, float), femur, fixed(tibia), fixed(band),
                cf, ct, nrm, tng, tib.reshape(2, -1), fem.reshape(2, -1), patella)


def spread(values: list[float], gap: float) -> list[float]:
    """Positions as near ``values`` as possible with at least ``gap`` between neighbours (order kept)."""
    order = np.argsort(values)
    placed = [float(values[i]) for i in order]
    for _ in range(200):  # push overlapping neighbours apart about their middle until none overlap
        moved = False
        for i in range(len(placed) - 1):
            overlap = gap - (placed[i + 1] - placed[i])
            if overlap > 1e-12:
                placed[i] -= overlap / 2
                placed[i + 1] += overlap / 2
                moved = True
        if not moved:
            break
    out = [0.0] * len(values)
    for rank, i in enumerate(order):
        out[i] = placed[rank]
    return out


def _arrow(ax: Axes, start, vector, colour: str, label: str = "", lw: float = 1.6, **text):
    end = _xy(np.asarray(start) + np.asarray(vector))
    ax.annotate("", xy=end, xytext=_xy(start),
                arrowprops={"arrowstyle": "-|>", "color": colour, "lw": lw, "shrinkA": 0, "shrinkB": 0,
                            "mutation_scale": 12})
    if label:
        ax.annotate(label, end, xytext=text.pop("offset", (4, 4)), textcoords="offset points", color=colour,
                    **text)


def _bones(ax: Axes, first: Pose, depth: float) -> None:
    f = first.femur
    ax.fill_between(f[0], f[1], f[1] - depth, color=BONE, lw=0, zorder=0)
    ax.fill(*first.tibia_bone, color=BONE, lw=0, zorder=0)
    ax.plot(*f, color=COLOURS["femur"], lw=2)


def _frame(ax: Axes, origin, rot: np.ndarray, size: float, names: tuple[str, str], colour: str) -> None:
    for k, name in enumerate(names):
        _arrow(ax, origin, size * rot[:, k], colour, name, lw=1.2, fontsize=9, offset=(2, 2), bbox=LABEL_BOX)


def _flexion_arc(ax: Axes, q: np.ndarray, radius: float) -> None:
    """The flexion angle theta = pi - alpha at the centre of mass: between the fixed -Y direction (full
    extension) and the tibial axis Y' (towards the knee)."""
    r0, alpha = q[:2], float(q[2])
    theta = math.degrees(math.pi - alpha)
    axis = np.array([-math.sin(alpha), math.cos(alpha)])  # Y' in the fixed frame
    ax.plot([r0[0], r0[0]], [r0[1], r0[1] - 1.4 * radius], color=COLOURS["frame"], ls=":", lw=1)
    ax.plot(*np.column_stack([r0, r0 + 1.4 * radius * axis]), color=COLOURS["tibia"], ls="-.", lw=1)
    a1, a2 = sorted((-90.0, -90.0 - theta))
    ax.add_patch(Arc(tuple(r0), 2 * radius, 2 * radius, theta1=a1, theta2=a2, color=COLOURS["frame"], lw=1))
    mid = math.radians(-90.0 - theta / 2)
    ax.annotate(f"flexion {theta:.3g}°", _xy(r0 + radius * np.array([math.cos(mid), math.sin(mid)])),
                xytext=(-6, -4), textcoords="offset points", ha="right", va="top", fontsize=9, bbox=LABEL_BOX)


def _overview(ax: Axes, model: KneeModel, params: Parameters, p: np.ndarray, first: Pose, depth: float) -> None:
    """The whole leg to scale: bones, both frames, the flexion angle, the load and gravity at the centre of mass."""
    q = first.q
    rot = np.array([[math.cos(q[2]), -math.sin(q[2])], [math.sin(q[2]), math.cos(q[2])]])
    _bones(ax, first, depth)
    ax.plot(*first.tibia, color=COLOURS["tibia"], lw=2)
    plateau = np.array(model.to_fixed(q, [0.0, float(model.tibia_profile(0.0, p))])).ravel()
    ax.plot([q[0], plateau[0]], [q[1], plateau[1]], color=COLOURS["tibia"], ls="-.", lw=1)  # the tibial axis
    size = 0.035
    _frame(ax, (0.0, 0.0), np.eye(2), size, ("X", "Y"), COLOURS["frame"])
    _frame(ax, q[:2], rot, size, ("X'", "Y'"), COLOURS["tibia"])
    ax.plot(*q[:2], "o", color=COLOURS["tibia"], ms=5)
    ax.annotate("centre of mass,\ntibial origin", _xy(q), xytext=(8, -8), textcoords="offset points", fontsize=8,
                ha="left", va="top")
    _flexion_arc(ax, q, 0.05)
    # Forces drawn ending at their point of application (the centre of mass), clear of the frame's arrows.
    point, _, _ = (_column(x) for x in model.external_load(q, 0.0, p))
    peak, along, _ = load_peak(params)
    direction = np.asarray(along, float)
    direction /= np.linalg.norm(direction)
    _arrow(ax, point - 0.06 * direction, 0.06 * direction, COLOURS["load"])
    tails = [point - 0.06 * direction, point + 0.06 * rot[:, 0], point + 0.06 * rot[:, 1]]
    ax.annotate(f"load, peak {peak:g} N", _xy(point - 0.06 * direction), xytext=(0, 6),
                textcoords="offset points", ha="center", va="bottom", fontsize=8, color=COLOURS["load"])
    g = np.asarray(params["gravity.vector"], float)
    if np.any(g != 0):
        unit = g / np.linalg.norm(g)
        _arrow(ax, point - 0.06 * unit, 0.06 * unit, COLOURS["gravity"])
        ax.annotate(f"gravity ({g[0]:g}, {g[1]:g}) m/s²", _xy(point - 0.06 * unit), xytext=(6, -2), va="top",
                    textcoords="offset points", fontsize=8, color=COLOURS["gravity"])
        tails.append(point - 0.06 * unit)
    names, insertion, origin = muscle_lines(model, p, first)
    for k, name in enumerate(names):  # each muscle's line of action, insertion to origin
        ax.plot([insertion[0, k], origin[0, k]], [insertion[1, k], origin[1, k]], color=COLOURS["muscle"], lw=1.4,
                ls="--")
        ax.plot(*insertion[:, k], "o", color=COLOURS["muscle"], mfc="white", ms=4, zorder=4)
        ax.annotate(f"muscle {name}", _xy(0.5 * (insertion[:, k] + origin[:, k])), xytext=(4, 0),
                    textcoords="offset points", fontsize=8, color=COLOURS["muscle"], va="center")
        tails.append(origin[:, k])
    if first.patella is not None:  # the patella and its tendon, to scale (the joint beside shows them closer)
        pat = first.patella
        ax.fill(*pat.bone, fc=PATELLA_FILL, ec=COLOURS["patella"], lw=0.8, zorder=1)
        ax.plot(*np.column_stack([pat.pole, pat.tuberosity]), color=COLOURS["tendon"], lw=1.6)
    ax.update_datalim(np.array(tails))  # arrows are annotations, which autoscaling does not see
    ax.autoscale_view()
    ax.margins(0.12)
    ax.set_title("the leg: frames, load, gravity, muscles and the patella" if first.patella is not None else
                 "the leg: frames, load, gravity and muscles" if model.muscles else "the leg: frames, load and gravity")


def muscle_lines(model: KneeModel, p: np.ndarray, pz: Pose) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Each muscle's name, insertion and origin (fixed frame, one column per muscle) at the pose ``pz``: a muscle
    on the tibia from the model's ``muscle_points``, one on the patella from its ``patella_points``."""
    insertion, origin = (np.array(x).reshape(2, -1) for x in model.muscle_points(pz.q, p))
    bodies = model.structure.muscle_bodies or ("tibia",) * len(model.muscles)
    if pz.patella is not None:
        on_patella = [k for k, body in enumerate(bodies) if body == "patella"]
        insertion[:, on_patella], origin[:, on_patella] = pz.patella.insertions, pz.patella.origins
    return list(model.muscles), insertion, origin


def _ligaments(ax: Axes, model: KneeModel, first: Pose, gap: float) -> None:
    """Each ligament as a line between its insertions, named at one side with a leader line (beside the patella
    when there is one)."""
    tib, fem = first.insertions_tibia, first.insertions_femur
    mid = 0.5 * (tib + fem)
    centre = float(np.mean(mid[0]))
    span = float(np.ptp(np.hstack([tib[0], fem[0], first.femur[0]])))
    beside = np.hstack([tib[0], fem[0]] + ([] if first.patella is None else [first.patella.bone[0]]))
    for side in (-1, 1):
        names = [k for k in range(len(model.ligaments)) if (mid[0, k] >= centre) == (side > 0)]
        if not names:
            continue
        x = (np.max(beside) + 0.1 * span) if side > 0 else (np.min(beside) - 0.1 * span)
        ys = spread([float(mid[1, k]) for k in names], gap)
        for k, y in zip(names, ys):
            ax.annotate(model.ligaments[k], _xy(mid[:, k]), xytext=(x, y), ha="left" if side > 0 else "right",
                        va="center", fontsize=9, color=COLOURS["ligament"], bbox=LABEL_BOX,
                        arrowprops={"arrowstyle": "-", "color": COLOURS["ligament"], "lw": 0.6, "shrinkA": 2,
                                    "shrinkB": 0})
    for k in range(len(model.ligaments)):
        ax.plot([tib[0, k], fem[0, k]], [tib[1, k], fem[1, k]], color=COLOURS["ligament"], lw=1.6)
    for j, points in enumerate((tib, fem)):  # each insertion marked by its body (LIGAMENT_MARKERS)
        for body, (marker, style) in LIGAMENT_MARKERS.items():
            on = [k for k, ends in enumerate(model.structure.ends) if ends[j] == body]
            if on:
                ax.plot(*points[:, on], marker, color=COLOURS["ligament"], zorder=4, **style)


def _joint(ax: Axes, model: KneeModel, poses: list[Pose], depth: float) -> None:
    """The joint to scale: profiles with the bone side shaded, ligaments, insertions, contact, normal, tangent."""
    first = poses[0]
    _bones(ax, first, depth)
    for k, pz in enumerate(poses):
        ax.plot(*pz.tibia, color=COLOURS["tibia"], lw=2 if k == 0 else 1.2, ls="-" if k == 0 else "--",
                label=f"tibial profile, {pz.label}" if k else None)
        if k:
            ax.plot(*pz.contact_femur, "x", color=COLOURS["contact"], ms=6)
    _ligaments(ax, model, first, gap=0.0055)
    ax.plot(*first.contact_femur, "o", color=COLOURS["contact"], ms=6, zorder=5)
    ax.plot(*first.contact_tibia, "o", color=COLOURS["contact"], mfc="none", ms=10, mew=1.4, zorder=5)
    size = 0.014
    for vector, name in ((first.normal, "n"), (first.tangent, "t")):
        _arrow(ax, first.contact_femur, size * vector, COLOURS["normal"], name, fontsize=10,
               offset=tuple(7 * vector), ha="center", va="center", bbox=LABEL_BOX)
    below = first.contact_femur + np.array([0.004, -0.032])  # below the femoral profile, clear of the ligaments
    ax.annotate(f"contact point\nxc = {first.s[0] * 1e3:.2f} mm, xc' = {first.s[1] * 1e3:.2f} mm",
                _xy(first.contact_femur), xytext=_xy(below), ha="left", va="top",
                fontsize=8, bbox=LABEL_BOX, arrowprops={"arrowstyle": "-", "lw": 0.6, "color": COLOURS["contact"]})
    if first.patella is None:
        ax.set_title("the joint: profiles, ligaments, contact")
        return
    _patella(ax, poses)
    ax.set_title("the joint: profiles, ligaments, contacts, the patella and its tendon")


#: Length (m) of the quadriceps' line drawn in the joint, from its insertion towards its femoral point.
QUADRICEPS_SHOWN = 0.03


def _patella(ax: Axes, poses: list[Pose]) -> None:
    """The trochlea, the patella (its articular profile, its outline), the tendon from the pole to the tuberosity,
    the quadriceps' line from its insertion towards its femoral point, and the patellofemoral contact point on both
    profiles with the trochlea's normal, the direction of the contact force on the patella."""
    pat = poses[0].patella
    assert pat is not None
    ax.plot(*pat.trochlea, color=COLOURS["trochlea"], lw=1.4, ls=(0, (6, 1.5)))
    ax.fill(*pat.bone, fc=PATELLA_FILL, ec=COLOURS["patella"], lw=0.8, zorder=1)
    ax.plot(*pat.surface, color=COLOURS["patella"], lw=2)
    for pz in poses[1:]:
        assert pz.patella is not None
        ax.plot(*pz.patella.surface, color=COLOURS["patella"], lw=1.2, ls="--")
        ax.plot(*pz.patella.contact_trochlea, "x", color=COLOURS["contact"], ms=6)
    ax.plot(*np.column_stack([pat.pole, pat.tuberosity]), color=COLOURS["tendon"], lw=2.2, solid_capstyle="round")
    ax.plot(*np.column_stack([pat.pole, pat.tuberosity]), "D", color=COLOURS["tendon"], mfc="white", ms=4.5,
            zorder=4, ls="none")
    mid = 0.5 * (pat.pole + pat.tuberosity)
    ax.annotate("patellar tendon", _xy(mid), xytext=(-8, 0), textcoords="offset points", ha="right", va="center",
                fontsize=8, color=COLOURS["tendon"], bbox=LABEL_BOX)
    for k in range(pat.insertions.shape[1]):
        line = pat.origins[:, k] - pat.insertions[:, k]
        _arrow(ax, pat.insertions[:, k], QUADRICEPS_SHOWN * line / np.linalg.norm(line), COLOURS["muscle"], lw=1.4)
        ax.plot(*pat.insertions[:, k], "o", color=COLOURS["muscle"], mfc="white", ms=4, zorder=4)
    ax.plot(*pat.contact_trochlea, "o", color=COLOURS["contact"], ms=6, zorder=5)
    ax.plot(*pat.contact_patella, "o", color=COLOURS["contact"], mfc="none", ms=10, mew=1.4, zorder=5)
    _arrow(ax, pat.contact_trochlea, 0.014 * pat.normal, COLOURS["normal"], "n", fontsize=10,
           offset=tuple(7 * pat.normal), ha="center", va="center", bbox=LABEL_BOX)
    s = poses[0].s
    ax.annotate(f"patellofemoral contact\nut = {s[2] * 1e3:.2f} mm, up = {s[3] * 1e3:.2f} mm",
                _xy(pat.contact_trochlea), xytext=_xy(pat.contact_trochlea + np.array([-0.012, -0.022])), ha="right",
                va="top", fontsize=8, bbox=LABEL_BOX, arrowprops={"arrowstyle": "-", "lw": 0.6,
                                                                    "color": COLOURS["contact"]})
    tips = [pat.insertions[:, k] + QUADRICEPS_SHOWN * (pat.origins[:, k] - pat.insertions[:, k])
            / np.linalg.norm(pat.origins[:, k] - pat.insertions[:, k]) for k in range(pat.insertions.shape[1])]
    if tips:
        ax.update_datalim(np.array(tips))  # arrows are annotations, which autoscaling does not see


def _digitised(ax: Axes, model: KneeModel, params: Parameters, q0: np.ndarray) -> bool:
    """The digitised points a profile was fitted to (``femur.points``, ``tibia.points``), at the pose ``q0``
    (the tibia's carried into the fixed frame): whether there were any."""
    drawn = False
    for section in ("femur", "tibia"):
        try:
            points = np.asarray(params[f"{section}.points"], dtype=float)
        except KeyError:
            continue
        if section == "tibia":
            points = np.array(codegen.by_columns(model.to_fixed, len(points), q0, points.T)).T
        ax.plot(points[:, 0], points[:, 1], color=POINTS_COLOUR, mec=POINTS_COLOUR, **POINTS_STYLE)
        drawn = True
    return drawn


def _legend_handles(params: Parameters, later: str) -> list:
    line = lambda **kw: Line2D([], [], **kw)  # noqa: E731
    patella = params.has_patella
    handles = [
        line(color=COLOURS["femur"], lw=2, label="femoral profile f1 (fixed)"),
        line(color=COLOURS["tibia"], lw=2, label="tibial profile f2"),
        Patch(color=BONE, label="bone side"),
        line(color=COLOURS["ligament"], lw=1.6, label="ligament"),
        line(color=COLOURS["ligament"], marker="o", mfc="white", ls="none", label="tibial insertion"),
        line(color=COLOURS["ligament"], marker="s", ls="none", label="femoral insertion"),
        *([line(color=COLOURS["ligament"], marker="^", mfc="white", ls="none", label="patellar insertion")]
          if any("patella" in ligament_ends(params[f"ligaments.{m}"]) for m in params.ligament_names) else []),
        line(color=COLOURS["contact"], marker="o", ls="none",
             label="contact point, femur / trochlea" if patella else "contact point, femur"),
        line(color=COLOURS["contact"], marker="o", mfc="none", ms=10, ls="none",
             label="contact point, tibia / patella" if patella else "contact point, tibia"),
        line(color=COLOURS["normal"], marker=r"$\rightarrow$", ms=12, ls="none", label="normal n, tangent t"),
        line(color=COLOURS["tibia"], ls="-.", label="tibial axis Y'"),
        line(color=COLOURS["frame"], ls=":", label="full extension (-Y)"),
        line(color=COLOURS["load"], marker=r"$\rightarrow$", ms=12, ls="none", label="external load"),
    ]
    if any(v != 0 for v in params["gravity.vector"]):
        handles.append(line(color=COLOURS["gravity"], marker=r"$\rightarrow$", ms=12, ls="none", label="gravity"))
    if params.muscle_names:
        handles.append(line(color=COLOURS["muscle"], ls="--", lw=1.4, label="muscle, insertion to origin"))
    if patella:
        handles += [
            line(color=COLOURS["trochlea"], lw=1.4, ls=(0, (6, 1.5)), label="trochlear profile (fixed)"),
            line(color=COLOURS["patella"], lw=2, label="patellar profile"),
            Patch(fc=PATELLA_FILL, ec=COLOURS["patella"], lw=0.8, label="patella: profile, pole, insertion"),
            line(color=COLOURS["tendon"], lw=2.2, marker="D", mfc="white", ms=4.5,
                 label="patellar tendon, pole to tuberosity"),
            line(color=COLOURS["muscle"], marker=r"$\rightarrow$", ms=12, ls="none",
                 label="muscle on the patella, its line"),
        ]
    if later:
        handles.append(line(color=COLOURS["tibia"], ls="--", lw=1.2, label=f"tibial profile, {later}"))
        if patella:
            handles.append(line(color=COLOURS["patella"], ls="--", lw=1.2, label=f"patellar profile, {later}"))
        handles.append(line(color=COLOURS["contact"], marker="x", ls="none", label=f"contact point, {later}"))
    return handles


def pose_summary(params: Parameters) -> list[str]:
    """The numbers the geometry figure draws, as lines of text: the initial pose, the contact point and the
    contact force at t = 0 (from the model's consistent initial state), the load and gravity."""
    model = get_model(params)
    state = model.initial_state(params)
    (x0, y0, alpha), (xc, xct) = state.q[:3], state.s[:2]  # the tibia's pose and its contact with the femur
    peak, along, shape = load_peak(params)
    direction = ", ".join(f"{v:.4g}" for v in along)
    shape = f" ({shape})" if params["load.shape"] == "table" else ""
    gravity = ", ".join(f"{v:g}" for v in params["gravity.vector"])
    lines = [f"initial pose: x0 = {x0:.5f} m, y0 = {y0:.5f} m, alpha = {math.degrees(alpha):.4g} deg "
             f"(flexion {math.degrees(math.pi - alpha):.4g} deg)",
             f"contact point: xc = {xc * 1e3:.3f} mm on the femur, xc' = {xct * 1e3:.3f} mm on the tibia; "
             f"contact force at t = 0: {first(state.N):.2f} N",
             f"load: peak {peak:.4g} N along ({direction}) at the centre of mass{shape}; "
             f"gravity ({gravity}) m/s^2"]
    if model.structure.patella:
        y = dict(zip(model.output_names, np.asarray(state.y, float).ravel()))
        lines[2:2] = [f"patella: xp = {y['xp']:.5f} m, yp = {y['yp']:.5f} m, beta = {math.degrees(y['beta']):.4g} deg; "
                      f"patellofemoral contact: ut = {y['trochlea_abscissa'] * 1e3:.3f} mm on the trochlea, "
                      f"up = {y['patella_abscissa'] * 1e3:.3f} mm on the patella; at t = 0: contact force "
                      f"{y['pf_contact_force']:.2f} N, tendon force {y['tendon_force']:.2f} N"]
    return lines


def rest_warning(params: Parameters) -> str | None:
    """Why the pose at t = 0 cannot start a run, or None: a contact force at t = 0 that a run reads as a lift-off
    already (:func:`~kneedae.solvers.events.lifted_off_at_start`), which stops it at once."""
    from ..solvers.events import lifted_off_at_start  # the runs' own rule

    state = get_model(params).initial_state(params)
    force = first(state.N)
    if not lifted_off_at_start(force):
        return None
    return (f"the contact force at t = 0 is {force:.2f} N, a tension: the bones pull apart at this pose, so a run "
            "stops at once with lift-off (check the ligaments' insertions and the initial pose)")


def _check_times(times: Any, sol: Solution | None) -> tuple[Any, ...]:
    """``times`` as a tuple (a list, an array, a generator), checked: :class:`OptionError` for times with no run to
    draw them from, or a time outside the run's output times by more than half a row's spacing (drawn at its
    nearest row, the run's last, it would not be the time asked)."""
    times = tuple(np.ravel(np.asarray(list(times), dtype=object))) if not isinstance(times, tuple) else times
    if not times:
        return times
    if sol is None:
        raise OptionError(f"{option('times', show(times))}: without sol, a run of the set, there is no pose to draw "
                          "at them")
    t = np.asarray(sol.t, dtype=float)
    slack = 0.5 * float(np.max(np.diff(t))) if len(t) > 1 else 0.0
    for time in times:
        if isinstance(time, bool) or not isinstance(time, (int, float, np.integer, np.floating)) or not \
                t[0] - slack <= float(time) <= t[-1] + slack:
            raise OptionError(f"times: {show(time)} is not a time of the run, which has rows from {t[0]:g} to "
                              f"{t[-1]:g} s")
    return times


def plot_geometry(params: Parameters, path: str | Path | None = None, fmt: str | None = None, *,
                  sol: Solution | None = None, times: tuple[float, ...] = (), ax: Any = None) -> Figure:
    """The model at its initial pose, to scale: the leg (left) and the joint (right).

    Draws both profiles over their domains with the bone side shaded, the fixed frame (X, Y) and the
    tibial frame (X', Y') with labelled axes, the flexion angle, each ligament between its insertions
    with its name, the contact point on both profiles with the normal and the tangent, the load's point
    and direction, and gravity when it is set. Names are placed so that they do not overlap.

    Parameters
    ----------
    params : Parameters
    path : str or Path, optional
        Where to write the figure; default: not written.
    fmt : {"png", "svg", "pdf"}, optional
        Replaces ``path``'s suffix; default: ``path``'s own.
    sol : Solution, optional
        A run of ``params``; with ``times``, the tibia is also drawn (dashed) at those times.
    times : tuple of float, default ()
        Times (s) of ``sol``; each is drawn at the nearest output time. A time outside the run's, or times without
        ``sol``, is an :class:`~kneedae.OptionError`.
    ax : two Axes, optional
        Draw the leg and the joint into these instead of a new figure; their figure is returned.

    Returns
    -------
    Figure
        The figure drawn (written to ``path`` too when it is given).
    """
    model = get_model(require_parameters(params))
    times = _check_times(times, sol)
    if times and sol is not None and (np.shape(sol.q)[1:], np.shape(sol.s)[1:]) != ((model.sizes.q,), (model.sizes.s,)):
        raise OptionError(f"sol: a run of another knee ({np.shape(sol.q)[1]} pose coordinates and "
                          f"{np.shape(sol.s)[1]} contact abscissae, where this set's has {model.sizes.q} and "
                          f"{model.sizes.s}); give a run of this set")
    p = model.parameter_vector(params)
    state = model.initial_state(params)  # under compliant contact, the pose pressed in at rest
    q0, s0 = state.q, state.s
    poses = [pose(model, params, p, q0, s0, "t = 0")]
    if sol is not None:
        for t in times:
            i = int(np.argmin(np.abs(sol.t - t)))
            poses.append(pose(model, params, p, sol.q[i], sol.s[i], f"t = {sol.t[i]:.3f} s"))
    depth = profiles(model, params, p)[2]
    fig, (left, right) = figure_axes(ax, (2,), (11, 6.2), nrows=1, ncols=2, gridspec_kw={"width_ratios": [1, 1.6]})
    _overview(left, model, params, p, poses[0], depth)
    _joint(right, model, poses, depth)
    digitised = _digitised(right, model, params, q0)
    for ax in (left, right):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_xlabel("X (m), fixed frame")
        ax.set_ylabel("Y (m), fixed frame")
    later = ", ".join(pz.label for pz in poses[1:])
    when = f"at t = 0 (solid) and {later} (dashed)" if later else "at its initial pose"
    import textwrap

    title = f"Knee model {when}, to scale ({describe_differences(params)})"
    per_line = max(40, int(fig.get_figwidth() * 72 / (0.6 * 12)))  # a character is about 0.6 em of a 12 pt title
    fig.suptitle("\n".join(textwrap.wrap(title, per_line, break_on_hyphens=False)))  # wrapped, never cut
    handles = _legend_handles(params, later)
    if digitised:
        handles.append(Line2D([], [], color=POINTS_COLOUR, mec=POINTS_COLOUR,
                              label="digitised points (the profiles are fitted to them)", **POINTS_STYLE))
    fig.legend(handles=handles, loc="outside lower center", ncol=4 if params.has_patella else 5, fontsize=8)
    return finish_figure(fig, path, fmt)
