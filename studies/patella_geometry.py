"""Derive the patellofemoral geometry of kneedae/patella/geometry.py from OpenSim JAM's lenhart2015 knee.

Reads a checkout of github:clnsmith/opensim-jam (commit fb77705): models/lenhart2015/lenhart2015.osim (the
patellar tendon's six strands, the quadriceps' paths, the patella's mass and inertia), the patella's cartilage
mesh (models/lenhart2015/Geometry/lenhart2015-R-patella-cartilage.stl), the tibia's cartilage mesh and the
femur's subchondral bone (opensim-jam-release/examples/visualize_kinematics/inputs/Geometry/
lenhart2015-R-femur-subchondral-bone.stl; the femoral cartilage mesh is not in the stored snapshot). Slices the
meshes in a sagittal plane, joins lenhart2015's frames to the paper's (docs/patellofemoral.md#joining-the-frames)
and fits the polynomial profiles. Prints the numbers that geometry.py holds.

Usage: ``python studies/patella_geometry.py /path/to/opensim-jam``.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

import kneedae as kd
from kneedae.clinical.static import StaticModel
from kneedae.model import contact_pose

POLY = np.polynomial.polynomial
#: Sagittal planes (z, m, lenhart2015's right-knee frames, +z lateral): the trochlear groove's deepest line, the
#: patella's median ridge, the medial tibial plateau.
Z_GROOVE, Z_RIDGE, Z_PLATEAU = 0.003, -0.001, -0.02
#: The flexion (deg) of the paper's passive path at which its pose is turned to full extension for the join.
JOIN_FLEXION = 7.0


def rotation(angle: float) -> np.ndarray:
    return np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


def stl(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    if raw[:5] == b"solid" and b"facet" in raw[:300]:
        return np.array(re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", raw), float).reshape(-1, 3, 3)
    n = int(np.frombuffer(raw[80:84], np.uint32)[0])
    rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return np.frombuffer(raw[84:84 + 50 * n], dtype=rec)["v"].astype(float)


def section(v: np.ndarray, z: float) -> np.ndarray:
    """The points where the mesh's edges cross the plane z (x, y)."""
    out = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        za, zb = v[:, a, 2], v[:, b, 2]
        m = (za - z) * (zb - z) < 0
        t = (z - za[m]) / (zb[m] - za[m])
        out.append(v[m, a, :2] + t[:, None] * (v[m, b, :2] - v[m, a, :2]))
    return np.vstack(out)


def envelope(p: np.ndarray, centre: np.ndarray, lo: float, hi: float, bins: int = 120) -> np.ndarray:
    """The outermost point from ``centre`` in each angular bin between lo and hi (rad)."""
    d = p - centre
    ang, r = np.arctan2(d[:, 1], d[:, 0]), np.hypot(d[:, 0], d[:, 1])
    out = []
    for a, b in zip(np.linspace(lo, hi, bins)[:-1], np.linspace(lo, hi, bins)[1:]):
        m = (ang >= a) & (ang < b)
        if m.any():
            out.append(p[m][np.argmax(r[m])])
    return np.array(out)


def osim_points(text: str) -> dict:
    strands = []
    for m in re.finditer(r'<Blankevoort1991Ligament name="(PT\d)">(.*?)</Blankevoort1991Ligament>', text, re.S):
        locs = re.findall(r"<location>([^<]+)</location>", m.group(2))
        strands.append({"patella": np.array(locs[0].split(), float)[:2], "tibia": np.array(locs[1].split(), float)[:2],
                        "stiffness": float(re.search(r"<linear_stiffness>([^<]+)", m.group(2)).group(1)),
                        "slack": float(re.search(r"<slack_length>([^<]+)", m.group(2)).group(1))})
    muscles = {}
    pattern = (r'<Millard2012EquilibriumMuscle name="(recfem_r|vasint_r|vaslat_r|vasmed_r)">(.*?)'
               r"</Millard2012EquilibriumMuscle>")
    for m in re.finditer(pattern, text, re.S):
        pts = re.findall(r"<socket_parent_frame>([^<]+)</socket_parent_frame>\s*<!--[^>]*-->\s*<location>([^<]+)<",
                         m.group(2))
        if not pts:
            pts = re.findall(r"<socket_parent_frame>([^<]+)</socket_parent_frame>.*?<location>([^<]+)</location>",
                             m.group(2), re.S)
        muscles[m.group(1)] = {"force": float(re.search(r"<max_isometric_force>([^<]+)", m.group(2)).group(1)),
                               "points": [(f, np.array(loc.split(), float)[:2]) for f, loc in pts]}
    body = re.search(r'<Body name="patella_r">(.*?)</Body>', text, re.S).group(1)
    mass = float(re.search(r"<mass>([^<]+)", body).group(1))
    inertia = np.array(re.search(r"<inertia>([^<]+)", body).group(1).split(), float)
    return {"strands": strands, "muscles": muscles, "mass": mass, "inertia_zz": inertia[2]}


def main(root: Path) -> None:
    text = (root / "models/lenhart2015/lenhart2015.osim").read_text()
    data = osim_points(text)
    geometry = root / "models/lenhart2015/Geometry"
    femur = stl(root / "opensim-jam-release/examples/visualize_kinematics/inputs/Geometry/"
                       "lenhart2015-R-femur-subchondral-bone.stl")
    patella = stl(geometry / "lenhart2015-R-patella-cartilage.stl")
    tibia = stl(geometry / "lenhart2015-R-tibia-cartilage.stl")
    params = kd.load_parameters()
    f1, f2 = np.array(params["femur.profile"]), np.array(params["tibia.profile"])

    # Tibia: lenhart2015's tibia_proximal_r frame has the paper's tibial axes (X' anterior, Y' proximal); translate it
    # so the medial plateau's articular surface (its upper envelope) meets f2 at its AP centre, x' = 0.
    plate = section(tibia, Z_PLATEAU)
    xs = np.linspace(plate[:, 0].min() + 0.002, plate[:, 0].max() - 0.002, 25)
    top = np.array([plate[np.abs(plate[:, 0] - x) < 0.001, 1].max() for x in xs])
    c = -0.5 * (xs[0] + xs[-1])
    d = float(np.mean(POLY.polyval(xs + c, f2) - top))
    tib_shift = np.array([c, d])
    fit_rms = float(np.sqrt(np.mean((top + d - POLY.polyval(xs + c, f2)) ** 2)))

    # Femur: at lenhart2015's full extension (knee coordinates 0) tibia_proximal_r coincides with femur_distal_r;
    # place it where the paper's tibia is at full extension (contact_pose at 0 deg, alpha = pi): the fixed frame is
    # femur_distal_r turned by pi, shifted by r0 - (c, d).
    # The paper's knee cannot be held at 0 deg (its passive path stops at 6.75 deg, the tibial contact point leaving
    # the plateau), and its contact pose at 0 deg with xc' = 0 (contact_pose) is 33 mm anterior of that path: take
    # the passive path's pose at JOIN_FLEXION and turn the tibia to 0 deg about its reference point (0, f2(0)).
    static = StaticModel(kd.get_model(params), params)
    rest = static.rest()
    path = static.passive_path(list(np.linspace(rest.flexion_deg, JOIN_FLEXION, 60)[1:]), rest)
    low = path.points[-1]
    ref = low.q[:2] + rotation(low.q[2]) @ np.array([0.0, POLY.polyval(0.0, f2)])
    q_ext = np.r_[ref - rotation(np.pi) @ np.array([0.0, POLY.polyval(0.0, f2)]), np.pi]
    q_contact, _ = contact_pose(params, 0.0)
    fem_shift = q_ext[:2] - tib_shift

    def to_fixed(pt):  # femur_distal_r -> the paper's fixed frame
        return -np.asarray(pt) + fem_shift

    # The femoral condyles under this join, against f1 (a report, not a fit).
    cond = {}
    for name, z in (("medial", -0.02), ("lateral", 0.02)):
        outline = to_fixed(envelope(section(femur, z), np.array([0.01, 0.0]), -np.pi, np.pi, 181))
        inside = (outline[:, 0] > -0.03) & (outline[:, 0] < 0.03) & (outline[:, 1] > 0)
        gap = outline[inside, 1] - POLY.polyval(outline[inside, 0], f1)
        cond[name] = (float(1000 * gap.min()), float(1000 * gap.max()))

    # Trochlea: the groove's outline from the intercondylar notch round to its proximal end (femur_distal_r,
    # anterior-distal quadrant seen from inside the bone), in the fixed frame.
    groove = envelope(section(femur, Z_GROOVE), np.array([0.012, 0.012]), -np.pi / 2 - 0.2, 0.9, 90)
    groove = groove[groove[:, 0] > 0.004]
    troch = to_fixed(groove)
    # Patella: the ridge's posterior (articular) outline, in the patella's frame: lenhart2015's patella_r turned by
    # pi (so that at beta = 0 it has lenhart2015's orientation at full extension); origin at its centre of mass.
    ridge = section(patella, Z_RIDGE)
    ys = np.linspace(ridge[:, 1].min() + 0.0005, ridge[:, 1].max() - 0.0005, 40)
    back = np.array([[ridge[np.abs(ridge[:, 1] - y) < 0.0006, 0].min(), y] for y in ys])
    pat = -back

    def profile_frame(points: np.ndarray, outward: np.ndarray, degree: int):
        """A chord frame (origin at the chord's middle, u along it) whose v points out of the bone, and the
        polynomial v = g(u), increasing powers."""
        a, b = points[0], points[-1]
        e = (b - a) / np.linalg.norm(b - a)
        n = np.array([-e[1], e[0]])
        if n @ outward < 0:
            e, n = -e, -n
            a, b = b, a
        o = 0.5 * (a + b)
        uv = np.c_[(points - o) @ e, (points - o) @ n]
        coef = POLY.polyfit(uv[:, 0], uv[:, 1], degree)
        rms = float(np.sqrt(np.mean((POLY.polyval(uv[:, 0], coef) - uv[:, 1]) ** 2)))
        return o, float(np.arctan2(e[1], e[0])), coef, (float(uv[:, 0].min()), float(uv[:, 0].max())), rms

    t_out = profile_frame(troch, np.array([-1.0, 1.0]), 4)  # the trochlea faces anterior-distal (-X, +Y)
    p_out = profile_frame(pat, np.array([1.0, 0.0]), 2)  # the patella's back faces posterior: +x in its frame;
    # degree 2: a cubic or quartic fits the ridge to 0.11 mm but turns concave at its flat end (no single contact)

    strands = data["strands"]
    pt_pat = -np.mean([s["patella"] for s in strands], axis=0)
    pt_tib = np.mean([s["tibia"] for s in strands], axis=0) + tib_shift
    # Lenhart's reference pose: the patella at pf_tx = 0.053, pf_ty = 0.005 in femur_distal_r, not turned.
    pat_origin = to_fixed([0.053, 0.005])
    tendon_ref = np.linalg.norm(q_ext[:2] - pt_tib - (pat_origin + pt_pat))
    # The quadriceps: the force-weighted mean of its four muscles' unit lines at the patella, from their insertions
    # (patella_r) towards the point before them (femur_r or the pelvis; the hip neutral), in femur_distal_r.
    femur_r_to_distal = np.array([0.0055513564376633642, 0.37418143637169787])
    hip_in_pelvis = np.array([-0.06729784863619219, -0.083241463212077774])
    total, direction, insertion = 0.0, np.zeros(2), np.zeros(2)
    for _name, m in data["muscles"].items():
        frames = [f for f, _ in m["points"]]
        k = max(i for i, f in enumerate(frames) if "patella" not in f)
        frame, before = m["points"][k]
        ins = m["points"][k + 1][1]
        if "pelvis" in frame:
            before = before - hip_in_pelvis
        before = before + femur_r_to_distal
        line = before - (np.array([0.053, 0.005]) + ins)
        direction += m["force"] * line / np.linalg.norm(line)
        insertion += m["force"] * m["points"][-1][1]
        total += m["force"]
    direction, insertion = direction / np.linalg.norm(direction), insertion / total
    quad_point = to_fixed(np.array([0.053, 0.005]) + insertion + 0.15 * direction)

    np.set_printoptions(precision=8, suppress=False)
    print(f"tibia shift (c, d) = {tib_shift}, plateau fit rms {1000 * fit_rms:.3f} mm")
    print(f"paper pose turned to 0 deg from {low.flexion_deg:.3f} deg: {q_ext}; femur shift (a, b) = {fem_shift}; "
          f"contact_pose at 0 deg {q_contact}")
    print(f"condyles minus f1 under the join (mm, min/max over |x| < 30 mm): {cond}")
    for name, (o, phi, coef, dom, rms) in (("trochlea", t_out), ("patella", p_out)):
        print(f"{name}: origin {o}, angle {phi!r}, coefficients {list(coef)}, domain {dom}, rms {1e3 * rms:.3f} mm")
    print(f"tendon patella point {pt_pat}, tibia point {pt_tib}; length at lenhart2015's pose {tendon_ref!r}")
    print(f"strand slack lengths {[s['slack'] for s in strands]}, mean {np.mean([s['slack'] for s in strands])!r}; "
          f"stiffness {sum(s['stiffness'] for s in strands)} N per unit strain")
    print(f"quadriceps insertion (patella frame) {-insertion}, femoral point {quad_point}; "
          f"patella at lenhart2015's pose {pat_origin}")
    np.savez("/tmp/pt/derived.npz", troch=troch, pat=pat, to=t_out[0], tphi=t_out[1], tc=t_out[2], td=t_out[3],
             po=p_out[0], pphi=p_out[1], pc=p_out[2], pd=p_out[3], fem_shift=fem_shift, pt_tib=pt_tib, pt_pat=pt_pat,
             quad=quad_point, pat_origin=pat_origin, q_ext=q_ext)
    print(f"patella mass {data['mass']!r} kg, inertia zz {data['inertia_zz']!r} kg m^2")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", type=Path, help="a checkout of github:clnsmith/opensim-jam (commit fb77705)")
    main(parser.parse_args().root)
