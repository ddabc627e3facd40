"""The extensor mechanism's quasi-static extension (docs/patellofemoral.md), checked against independent numpy."""

from __future__ import annotations

import json
import math
import runpy
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.patella import LENHART2015, ExtensionModel, extension_curve, parts

POLY = np.polynomial.polynomial


def rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def cross(r, f) -> float:
    return float(r[0] * f[1] - r[1] * f[0])


def profile_point(prof, u):
    """Point, outward unit normal and unit tangent of a profile at abscissa u, in its body's frame (numpy)."""
    c = np.array(prof.coefficients)
    v, dv = POLY.polyval(u, c), POLY.polyval(u, POLY.polyder(c))
    R = rot(prof.angle)
    root = math.hypot(1.0, dv)
    return np.array(prof.origin) + R @ np.array([u, v]), R @ np.array([-dv, 1.0]) / root, R @ np.array([1.0, dv]) / root


def unpack(pt):
    z = pt.z
    alpha = math.pi - math.radians(pt.flexion_deg)
    q = np.array([z[0], z[1], alpha])
    return q, z[2:4], z[4], z[5], z[6:9], z[9:11], z[11], z[12]


def forces_on_patella(q, qp, sp, Np, Ft, fq, geo=LENHART2015):
    """Each force on the patella and its point of action, from the geometry's numbers alone."""
    rp, B = qp[:2], rot(qp[2])
    rt, nt, _ = profile_point(geo.trochlea, sp[0])
    pole = rp + B @ np.array(geo.tendon_patella)
    tub = q[:2] + rot(q[2]) @ np.array(geo.tendon_tibia)
    ins = rp + B @ np.array(geo.quadriceps_insertion)
    line = np.array(geo.quadriceps_origin) - ins
    return [(ins, fq * line / np.linalg.norm(line)), (pole, Ft * (tub - pole) / np.linalg.norm(tub - pole)),
            (rt, Np * nt)], pole, tub


@pytest.fixture(scope="module")
def curve():
    return extension_curve(kd.load_parameters(), quadriceps_force=100.0, lower=5.0, upper=70.0, step=1.0)


def test_range_and_residuals(curve):
    """Every point's thirteen rows below 1e-9; the range is the paper's profiles' (7 to 68 deg), each end stopped by
    the tibial contact point leaving the plateau, not by the patella."""
    assert curve.points[0].flexion_deg == 7.0 and curve.points[-1].flexion_deg == 68.0
    assert [s.cause for s in curve.stops] == ["domain", "domain"]
    assert all("tibial contact point" in s.detail for s in curve.stops)
    ext = ExtensionModel(curve.model, curve.params)
    for pt in curve.points:
        assert pt.residual <= 1e-9
        rows = np.array(ext.f.rows(pt.z, ext.par(pt.flexion_deg, 100.0))).ravel()
        assert np.max(np.abs(rows)) <= 1e-9


def test_inextensible_tendon_length(curve):
    L0 = LENHART2015.tendon_length
    for pt in curve.points:
        q, *_, qp, sp, Np, Ft = unpack(pt)
        _, pole, tub = forces_on_patella(q, qp, sp, Np, Ft, 100.0)
        assert abs(np.linalg.norm(tub - pole) - L0) <= 1e-9 * L0
        assert abs(pt.values["tendon_length"] - L0) <= 1e-9 * L0


def test_patella_in_equilibrium(curve):
    """Quadriceps + tendon + PF contact: forces and moments (about the patella's centre and about the origin) vanish."""
    for pt in curve.points:
        q, *_, qp, sp, Np, Ft = unpack(pt)
        forces, _, _ = forces_on_patella(q, qp, sp, Np, Ft, 100.0)
        total = sum(f for _, f in forces)
        assert np.max(np.abs(total)) <= 1e-8
        for centre in (qp[:2], np.zeros(2)):
            assert abs(sum(cross(r - centre, f) for r, f in forces)) <= 1e-9
        assert Np > 0 and Ft > 0


def test_pf_contact_is_one_touching_point(curve):
    """The trochlea's and the patella's contact points coincide and their normals are opposite."""
    for pt in curve.points:
        _, *_, qp, sp, _, _ = unpack(pt)
        rt, nt, _ = profile_point(LENHART2015.trochlea, sp[0])
        rpl, npl, _ = profile_point(LENHART2015.patella, sp[1])
        rp = qp[:2] + rot(qp[2]) @ rpl
        assert np.max(np.abs(rt - rp)) <= 1e-10
        assert abs(float(nt @ (rot(qp[2]) @ npl)) + 1) <= 1e-10
        lo, hi = LENHART2015.trochlea.domain
        assert lo < sp[0] < hi
        assert np.allclose([pt.values["pf_contact_x"], pt.values["pf_contact_y"]], rt, atol=1e-12)


def _ligament_moment(model, params, q, s, l):  # noqa: E741
    """The ligaments' moment about the tibiofemoral contact point (quadratic law), from the parameters."""
    p = np.array(params["femur.profile"])
    rc = np.array([s[0], POLY.polyval(s[0], p)])
    total = 0.0
    for name, ref in zip(model.ligaments, l):
        tib = q[:2] + rot(q[2]) @ np.array(params[f"ligaments.{name}.tibia"])
        d = np.array(params[f"ligaments.{name}.femur"]) - tib
        length = np.linalg.norm(d)
        force = params[f"ligaments.{name}.stiffness"] * max(length - ref, 0.0) ** 2
        total += cross(tib - rc, force * d / length)
    return total, rc


def test_holding_moment_is_the_tendon_and_ligament_moments(curve):
    """About the tibiofemoral contact point (the contact force passes through it; no friction at rest, no load, no
    gravity): holding moment + tendon force x its moment arm + the ligaments' moment = 0, each term recomputed."""
    ext = ExtensionModel(curve.model, curve.params)
    for pt in curve.points:
        q, s, N, M, qp, sp, Np, Ft = unpack(pt)
        lig, rc = _ligament_moment(curve.model, curve.params, q, s, ext.l)
        _, pole, tub = forces_on_patella(q, qp, sp, Np, Ft, 100.0)
        u = (pole - tub) / np.linalg.norm(pole - tub)
        arm = cross(tub - rc, u)
        assert abs(1000 * arm - pt.values["moment_arm_mm"]) <= 1e-9
        assert abs(lig - pt.values["ligament_moment"]) <= 1e-8 * max(1.0, abs(lig))
        assert abs(M + Ft * arm + lig) <= 1e-8 * max(1.0, abs(lig))
        angle = math.degrees(math.atan2(u @ rot(q[2])[:, 0], u @ rot(q[2])[:, 1]))
        assert abs(angle - pt.values["tendon_angle_deg"]) <= 1e-9


def test_curves_smooth_and_continuous(curve):
    """Ratio, angle and moment arm change by bounded amounts from degree to degree (no jump to another branch)."""
    flex = curve.column("flexion_deg")
    assert np.all(np.diff(flex) == 1.0)
    for name, per_degree, second in (("ratio", 0.03, 0.005), ("tendon_angle_deg", 1.5, 0.2),
                                     ("patellar_flexion_deg", 1.0, 0.1), ("moment_arm_mm", 5.0, 1.5)):
        y = curve.column(name)
        assert np.max(np.abs(np.diff(y))) < per_degree, name
        assert np.max(np.abs(np.diff(y, 2))) < second, name
    ratio = curve.column("ratio")
    assert ratio[0] > ratio[-1]  # falls with flexion, as Buff et al. 1988's
    patella = curve.column("patellar_flexion_deg")
    assert np.all(np.diff(patella) > 0)  # the patella flexes with the knee


def test_the_curve_does_not_depend_on_where_it_starts(curve):
    """Continued from 55 deg instead of 30, the same equilibria (one branch, not a path-dependent one)."""
    other = extension_curve(kd.load_parameters(), quadriceps_force=100.0, lower=20.0, upper=60.0, step=10.0,
                            start=55.0)
    mine = {pt.flexion_deg: pt.z for pt in curve.points}
    for pt in other.points:
        assert np.allclose(pt.z, mine[pt.flexion_deg], rtol=1e-7, atol=1e-9)


def test_ratio_barely_depends_on_the_quadriceps_force(curve):
    """The patella's equilibrium is homogeneous in the forces; only the tibia's pose moves with the load."""
    other = extension_curve(kd.load_parameters(), quadriceps_force=200.0, lower=20.0, upper=40.0, step=10.0)
    mine = {pt.flexion_deg: pt.values["ratio"] for pt in curve.points}
    for pt in other.points:
        assert abs(pt.values["ratio"] - mine[pt.flexion_deg]) < 1e-3


def test_linear_tendon():
    geo = LENHART2015.with_(tendon_law="linear")
    result = extension_curve(kd.load_parameters(), geo, 100.0, lower=25.0, upper=35.0, step=5.0)
    for pt in result.points:
        q, *_, qp, sp, Np, Ft = unpack(pt)
        forces, pole, tub = forces_on_patella(q, qp, sp, Np, Ft, 100.0, geo)
        L = np.linalg.norm(tub - pole)
        assert pt.residual <= 1e-9
        assert abs(Ft - geo.tendon_stiffness * (L - geo.tendon_length) / geo.tendon_length) <= 1e-8
        assert 0 < (L - geo.tendon_length) / geo.tendon_length < 0.01  # a stiff tendon: under 1 % strain at ~100 N


def test_compliant_tibiofemoral_contact():
    """Under compliant tibiofemoral contact the rows hold the contact law; the PF contact stays rigid."""
    params = kd.load_parameters(overrides=["contact.law=compliant"])
    result = extension_curve(params, lower=20.0, upper=40.0, step=10.0)
    assert result.complete and len(result.points) == 3
    for pt in result.points:
        q, *_, qp, sp, Np, Ft = unpack(pt)
        forces, _, _ = forces_on_patella(q, qp, sp, Np, Ft, 100.0)
        assert pt.residual <= 1e-9 and np.max(np.abs(sum(f for _, f in forces))) <= 1e-8


def test_parts_match_numpy():
    pf, g = parts(LENHART2015), LENHART2015.vector()
    for u in (-0.01, 0.0, 0.012):
        point, normal, tangent = (np.array(x).ravel() for x in pf.trochlea_geometry(u, g))
        ref = profile_point(LENHART2015.trochlea, u)
        assert np.allclose(point, ref[0], atol=1e-15) and np.allclose(normal, ref[1]) and np.allclose(tangent, ref[2])


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_command(tmp_path, capsys):
    out = tmp_path / "ext"
    code = main(["test", "extension", "--range", "20:40", "--step", "10", "--out", str(out)])
    assert code == 0
    rows = (out / "extension.csv").read_text().splitlines()
    assert rows[0].startswith("flexion_deg,quadriceps_force,tendon_force,ratio") and len(rows) == 4
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["max_residual"] <= 1e-9
    assert {c["source"] for c in summary["comparison"]} >= {"Buff et al. 1988", "Krevolin et al. 2004"}
    assert (out / "extension.png").stat().st_size > 0


@pytest.mark.parametrize("argv, text", [
    (["--quadriceps", "0"], "--quadriceps"),
    (["--range", "50:10"], "--range"),
    (["--start", "95"], "--start 95"),
    (["--tendon", "rubber"], "--tendon"),
])
def test_bad_input(tmp_path, capsys, argv, text):
    with pytest.raises(SystemExit) as err:
        code = main(["test", "extension", *argv, "--out", str(tmp_path / "x")])
        raise SystemExit(code)
    assert err.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and text in lines[0] and "Traceback" not in lines[0]


def test_the_reported_flexions_count_from_the_range_and_an_empty_range_is_one_line(tmp_path, capsys):
    """Rows every --step from LOWER and at UPPER (a range without a multiple of the step has its ends); a range
    the model cannot hold is one line, exit 1, and no files; the default start moves inside a range without it."""
    import csv

    from kneedae.cli import main

    out = tmp_path / "o"
    assert main(["test", "extension", "--range", "21:29", "--step", "10", "--start", "25", "--no-plots",
                 "--out", str(out)]) == 0
    flexions = [float(r["flexion_deg"]) for r in csv.DictReader((out / "extension.csv").open())]
    assert flexions == [21.0, 29.0]
    assert main(["test", "extension", "--range", "31:32", "--no-plots", "--out", str(tmp_path / "p")]) == 0
    capsys.readouterr()
    assert main(["test", "extension", "--range", "0:5", "--no-plots", "--out", str(tmp_path / "q")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "extension" in err and not (tmp_path / "q").exists()


def _ramp_study():
    return runpy.run_path(str(Path(__file__).resolve().parents[2] / "studies" / "patella_ramp.py"))


@pytest.mark.slow
def test_a_slow_quadriceps_ramp_follows_the_quasi_static_curve_and_a_fast_one_does_not():
    """studies/patella_ramp.py (docs/patellofemoral.md#a-slow-ramp): the quadriceps rising 300 N over 16 s extends
    the knee along the static curve, its ratio within 2e-4, tendon angle within 0.01 deg and moment arm within
    0.005 mm at 25 and 19 deg (measured 2e-5, 0.002 deg, 0.002 mm), the static point needing no holding moment there
    (its M, what the knee's inertia supplies, below 0.05 N m); over 0.25 s the knee lags its static path by 10 times
    more, M above 2 N m."""
    study = _ramp_study()
    measured = {}
    for duration in (0.25, 16.0):
        params = study["ramp"](300.0, duration)
        sol = kd.simulate(params, method="idas", rtol=1e-8)
        for flexion in (25.0, 19.0):
            d = study["at_flexion"](sol, flexion)
            if d is None:  # the fast ramp ends before the knee reaches 19 deg
                continue
            static = extension_curve(params, quadriceps_force=d["quadriceps_force"], lower=flexion,
                                     upper=flexion + 1e-9).points[0].values
            measured[duration, flexion] = (abs(d["tendon_ratio"] - static["ratio"]),
                                           abs(d["tendon_angle_deg"] - static["tendon_angle_deg"]),
                                           abs(d["moment_arm_mm"] - static["moment_arm_mm"]),
                                           abs(static["holding_moment"]))
    print(measured)
    for flexion in (25.0, 19.0):
        ratio, angle, arm, moment = measured[16.0, flexion]
        assert ratio < 2e-4 and angle < 0.01 and arm < 0.005 and moment < 0.05
    ratio, angle, arm, moment = measured[0.25, 25.0]
    assert ratio > 10 * measured[16.0, 25.0][0] and angle > 0.1 and arm > 0.05 and moment > 2.0


def test_a_short_range_prints_every_row_a_long_one_every_tenth_degree(tmp_path, capsys):
    assert main(["test", "extension", "--range", "21:27", "--step", "3", "--no-plots", "--out", str(tmp_path / "a")]) \
        == 0
    table = capsys.readouterr().out.splitlines()[2:-1]
    assert [float(line.split()[0]) for line in table] == [21.0, 24.0, 27.0]  # as the CSV's rows
    assert main(["test", "extension", "--range", "10:40", "--step", "1", "--no-plots", "--out", str(tmp_path / "b")]) \
        == 0
    table = capsys.readouterr().out.splitlines()[2:-1]
    assert [float(line.split()[0]) for line in table] == [10.0, 20.0, 30.0, 40.0]


def test_the_reprs_say_the_patella_and_the_curve_in_one_line():
    from kneedae.patella.extension import extension_curve

    assert repr(kd.preset("patella")) == ("Parameters(ligaments=['MC', 'LC', 'AC', 'PC'], muscles=['quadriceps'], "
                                          "patella, body.mass=70.0)")
    result = extension_curve(kd.preset("patella"), lower=20.0, upper=30.0, step=5.0)
    assert repr(result) == ("ExtensionResult(complete, quadriceps 100 N, tendon inextensible, 3 points from 20 to "
                            "30 deg)")


def test_the_extension_says_what_of_the_set_it_leaves_out_and_records_the_set(tmp_path, capsys):
    config = tmp_path / "k.toml"
    config.write_text('preset = "patella"\n[patella]\ncontact_law = "compliant"\ncontact_stiffness = 1e9\n'
                      '[muscles.quadriceps]\ntone = 200.0\n')
    out = tmp_path / "e"
    assert main(["test", "extension", "--config", str(config), "--range", "20:30", "--step", "10", "--no-plots",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["kneedae: note: the quasi-static extension leaves out the set's patella.contact_law = 'compliant' "
                   "(the extension's patellofemoral contact is rigid)",
                   "kneedae: note: the quasi-static extension leaves out the set's muscles.quadriceps.tone = 200 N "
                   "(the quadriceps pulls with 100 N)"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parameters"]["patella"]["contact_law"] == "compliant" and len(summary["not_in_the_extension"]) == 2
    from kneedae.provenance import parameters_digest

    assert summary["parameters_digest"] == parameters_digest(kd.load_parameters(config).data)
    assert "casadi" in summary["versions"]
    assert main(["test", "extension", "--range", "20:30", "--step", "10", "--no-plots", "--out", str(out)]) == 0
    assert capsys.readouterr().err == "" and json.loads((out / "summary.json").read_text())["not_in_the_extension"] \
        == []
    from kneedae.patella.extension import left_out_of_extension

    quadriceps = kd.preset("patella").data["muscles"]["quadriceps"]
    two = kd.preset("patella").updated({"muscles.vastus": dict(quadriceps), "muscles.quadriceps.peak": 50.0})
    assert left_out_of_extension(two, 100.0) == [
        "muscles.vastus (a second muscle on the patella: the extension's quadriceps is muscles.quadriceps)",
        "muscles.quadriceps.peak (a contraction, a function of time)"]


def test_the_extension_reports_each_ligament_and_warns_of_a_strain_no_knee_holds(tmp_path, capsys):
    """Its ligament columns are the static tests' (the same tibia at the same flexion: the passive path's PC strain
    at 68 deg), and a strain beyond 15 % is a warning, as theirs."""
    result = extension_curve(kd.preset("paper"), lower=60.0, upper=68.0, step=8.0)
    passive = kd.passive_flexion(kd.preset("paper"), 60.0, 68.0, 8.0)
    names = passive.model.output_names
    at68 = next(pt for pt in passive.points if pt.flexion_deg == 68.0)
    ours = next(pt for pt in result.points if pt.flexion_deg == 68.0)
    assert ours.values["strain_PC"] == pytest.approx(at68.y[names.index("strain_PC")], rel=1e-3)
    assert [w.split(" % strain")[0] for w in result.warnings] == ["ligament AC at 27.4", "ligament PC at 58.7"]
    out = tmp_path / "e"
    assert main(["test", "extension", "--range", "60:68", "--step", "8", "--no-plots", "--out", str(out)]) == 0
    assert capsys.readouterr().err.splitlines() == [f"kneedae: warning: {w}" for w in result.warnings]
    header = (out / "extension.csv").read_text().splitlines()[0].split(",")
    assert header[-8:] == [f"{q}_{m}" for q in ("force", "strain") for m in ("MC", "LC", "AC", "PC")]
    assert json.loads((out / "summary.json").read_text())["warnings"] == result.warnings


def test_a_patella_run_s_repr_gives_its_patellar_peaks():
    sol = kd.simulate(kd.preset("patella"), t_end=0.02)
    peak, _ = sol.extremes()
    line = repr(sol).splitlines()[3]
    assert line == (f"  peak patellofemoral force {peak['pf_contact_force']['value']:.2f} N, tendon "
                    f"{peak['tendon_force']['value']:.2f} N")
    assert "patellofemoral" not in repr(kd.simulate(t_end=0.02))
