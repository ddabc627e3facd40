"""Virtual clinical tests (kneedae.clinical): the static equilibrium is the dynamic model's rest state, its
residuals vanish, the holding moment vanishes where the unloaded knee rests, a curve stops where the model
stops holding, and the command line reports the tests."""

import csv
import json
import math

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.clinical.laxity import drawer_test, passive_flexion, published, without
from kneedae.clinical.static import REST_TIME, StaticModel


@pytest.fixture(scope="module")
def static(paper, model):
    return StaticModel(model, paper)


def _applied(model, p, pt, force, compression=0.0):
    """The drawer force (along X') and compression (along Y') at the tibial reference point, as a force and a
    moment about the centre of mass, written here again from the stated convention."""
    a = pt.q[2]
    vector = force * np.array([math.cos(a), math.sin(a)]) + compression * np.array([-math.sin(a), math.cos(a)])
    point = np.array(model.to_fixed(pt.q, np.array([0.0, float(model.tibia_profile(0.0, p))]))).ravel()
    arm = point - pt.q[:2]
    return vector, arm[0] * vector[1] - arm[1] * vector[0]


def _residual(model, p, l, pt, compression=0.0):  # noqa: E741
    """Max |row| of the constraints and of static equilibrium from the model's Functions."""
    vector, moment = _applied(model, p, pt, pt.force, compression)
    Q = np.array(model.generalized_force(pt.q, np.zeros(3), pt.s, pt.N, REST_TIME, p, l)).ravel()
    C = np.array(model.constraints(pt.q, pt.s, p)).ravel()
    balance = Q + np.r_[vector, moment + pt.moment]
    return max(np.max(np.abs(C)), np.max(np.abs(balance)))


def _table_load(params, model, pt, duration):
    """``params`` with a constant tabulated load equal to the static point's drawer force and holding moment."""
    p = model.parameter_vector(params)
    vector, moment = _applied(model, p, pt, pt.force)
    row = [float(vector[0]), float(vector[1]), float(moment + pt.moment)]
    return params.updated({"load.shape": "table", "load.table": [[0.0, *row], [duration + 1.0, *row]],
                           "simulation.t_end": duration})


def test_the_static_point_has_no_acceleration_in_the_dynamic_model(paper, static):
    """Under a constant load equal to the drawer force and the holding moment, the dynamic model's index-1
    accelerations vanish at the static point and its contact force is the static one."""
    base = static.passive_path([20.0]).points[-1]
    pt = static.drawer(20.0, [40.0, 80.0, 120.0], base).points[-1]
    loaded = _table_load(paper, static.model, pt, 1.0)
    dynamic = kd.get_model(loaded)
    _, _, lengths = dynamic.start(loaded)
    np.testing.assert_array_equal(lengths, static.l)  # the same knee: the load does not move its reference lengths
    a, b, n = (np.array(x).ravel() for x in dynamic.accelerations(pt.q, pt.s, np.zeros(3), np.zeros(2), 0.5,
                                                                    dynamic.parameter_vector(loaded), lengths, 0))
    assert np.max(np.abs(a)) < 1e-9 and np.max(np.abs(b)) < 1e-9
    assert n[0] == pytest.approx(pt.N, rel=1e-10)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_damped_dynamic_run_settles_to_the_static_point():
    """The Blankevoort knee with strong ligament damping and friction (both zero at rest, so the static point
    is the same) under the constant drawer force and holding moment of its static point at 30 deg settles there:
    within 1e-6 m and 1e-4 deg after 12 s."""
    knee = kd.preset("blankevoort").updated({"friction.mu": 0.3, **{f"ligaments.{m}.damping": 300.0
                                                                   for m in ("MC", "LC", "AC", "PC")}})
    static = StaticModel(kd.get_model(knee), knee)
    base = static.passive_path([30.0]).points[-1]
    pt = static.drawer(30.0, [25.0, 50.0], base).points[-1]
    loaded = _table_load(knee, static.model, pt, 12.0)
    sol = kd.simulate(loaded, dt=1e-3, on_failure="return")  # its error estimate is of the transient, not the rest
    assert sol.t[-1] == pytest.approx(12.0)
    end = sol.to_pandas().iloc[-1]
    assert abs(end["x0"] - pt.q[0]) < 1e-6 and abs(end["y0"] - pt.q[1]) < 1e-6
    assert abs(end["flexion_deg"] - 30.0) < 1e-4
    assert end["contact_force"] == pytest.approx(pt.N, abs=1e-3)


def test_the_holding_moment_vanishes_where_the_unloaded_knee_rests(paper, static):
    rest = static.rest()
    assert rest.residual < 1e-9  # (its moment is zero by what rest() asks for: the hold below checks it)
    assert 25 < rest.flexion_deg < 35  # near the initial pose, whose reference strains are equal
    z, residual = static.held(rest.flexion_deg, 0.0, np.r_[rest.q[:2], rest.s, rest.N, 1.0])
    assert residual < 1e-9 and abs(z[5]) < 1e-9  # held there, nothing is needed to hold it
    np.testing.assert_allclose(z[:2], rest.q[:2], atol=1e-12)
    below, above = static.passive_path([rest.flexion_deg - 2.0]).points[-1], static.passive_path(
        [rest.flexion_deg + 2.0]).points[-1]
    assert below.moment > 0 > above.moment  # the knee's own moment restores it: M falls as flexion rises


def test_every_point_of_a_curve_is_an_equilibrium(paper, static):
    result = drawer_test(paper, [20.0, 30.0, 60.0], 200.0, 50)
    p, l = static.p, static.l  # noqa: E741
    for curve in result.curves:
        assert curve.complete and len(curve.anterior) == len(curve.posterior) == 50
        assert curve.anterior[-1].force == 200.0 and curve.posterior[-1].force == -200.0
        for pt in curve.points():
            assert pt.residual < 1e-9
            assert _residual(static.model, p, l, pt) < 1e-9  # recomputed from the model's Functions
            assert pt.q[2] == pytest.approx(math.pi - math.radians(curve.flexion_deg), abs=1e-15)
        translations = [curve.translation_mm(pt) for pt in curve.points()]
        assert np.all(np.diff(translations) > 0)  # a stiffer push moves the tibia further, monotonically
        assert curve.anterior_mm > 0 > curve.posterior_mm
    passive = passive_flexion(paper, 10.0, 60.0, 5.0)
    assert passive.complete and all(_residual(static.model, p, l, pt) < 1e-9 for pt in passive.points)


def test_a_curve_stops_where_a_contact_point_leaves_its_profile_naming_the_force():
    knee = kd.preset("blankevoort")
    curve = drawer_test(knee, [20.0], 3000.0, 60).curves[0]
    (stop,) = curve.stops
    assert stop.cause == "domain" and stop.quantity == "force" and 1000 < stop.at < 3000
    assert f"at drawer force {stop.at:.6g} N at 20 deg of flexion: domain: tibial contact point xc'" in str(stop)
    assert len(curve.posterior) == 60 and curve.anterior_mm is None and curve.total_mm is None
    static = StaticModel(kd.get_model(knee), knee)
    last = curve.anterior[-1]
    hi = knee["tibia.domain"][1]
    for force, inside in ((stop.at * (1 - 1e-5), True), (stop.at * (1 + 1e-5), False)):
        z, residual = static.held(20.0, force, np.r_[last.q[:2], last.s, last.N, last.moment])
        assert residual < 1e-9 and (abs(z[3]) < hi) == inside  # located to the bisection's width


def test_a_curve_stops_where_contact_is_lost_naming_the_force():
    """Pulled apart by 46 N along its axis, the Blankevoort knee at 30 deg loses contact under a small anterior
    drawer force."""
    knee = kd.preset("blankevoort")
    curve = drawer_test(knee, [30.0], 100.0, 50, compression=-46.0).curves[0]
    (stop,) = curve.stops
    assert stop.cause == "lift-off" and 0 < stop.at < 100
    assert str(stop).startswith(f"at drawer force {stop.at:.6g} N at 30 deg of flexion: lift-off: contact force N <= 0")
    static = StaticModel(kd.get_model(knee), knee, compression=-46.0)
    last = curve.anterior[-1]
    guess = np.r_[last.q[:2], last.s, last.N, last.moment]
    before, _ = static.held(30.0, stop.at - 1e-4, guess)
    after, _ = static.held(30.0, stop.at + 1e-4, guess)
    assert before[4] > 0 >= after[4]


def test_the_passive_path_stops_at_the_profiles_domain_naming_the_flexion(paper):
    result = passive_flexion(paper, 0.0, 90.0, 1.0)
    assert [s.cause for s in result.stops] == ["domain", "domain"]
    low, high = (s.at for s in result.stops)
    assert 5 < low < 10 and 65 < high < 72  # the paper's tibial profile holds only this far
    assert result.points[0].flexion_deg == math.ceil(low) and result.points[-1].flexion_deg == math.floor(high)
    assert "at flexion" in str(result.stops[0]) and "tibia's domain" in str(result.stops[0])
    assert repr(result) == (f"PassiveResult(incomplete, {len(result.points)} points from {math.ceil(low)} to "
                            f"{math.floor(high)} deg, rest at {result.rest.flexion_deg:.4g} deg, stopped: 2)")
    names = result.model.output_names
    at_rest = result.rest
    # at the rest flexion the ligaments' strains are near their reference strain (2 %)
    strains = [at_rest.y[names.index(f"strain_{m}")] for m in result.model.ligaments]
    assert all(-0.05 < e < 0.05 for e in strains)


def test_removing_the_acl_loosens_the_knee_and_keeps_the_other_reference_lengths(paper, model):
    acl = without(paper, ["AC"])
    assert acl.ligament_names == ["MC", "LC", "PC"]
    _, _, intact = model.start(paper)
    _, _, deficient = kd.get_model(acl).start(acl)
    np.testing.assert_array_equal(deficient, intact[[0, 1, 3]])
    before = drawer_test(paper, [20.0], 200.0, 20).curves[0]
    after = drawer_test(acl, [20.0], 200.0, 20).curves[0]
    assert after.total_mm > before.total_mm + 1.0
    half = without(paper, scale={"AC": 0.5})
    assert half["ligaments.AC.stiffness"] == paper["ligaments.AC.stiffness"] / 2
    assert without(paper, scale={"AC": 0.0}).ligament_names == ["MC", "LC", "PC"]


def test_the_published_points_carry_their_source_and_uncertainty():
    rows = published()
    assert {(r["flexion_deg"], r["value_mm"]) for r in rows if r["quantity"] == "total_laxity" and
            r["force_N"] == 200} == {(0, 3.7), (20, 5.5), (90, 4.8)}
    assert {(r["flexion_deg"], r["value_mm"]) for r in rows if r["quantity"] == "total_laxity_increase"} == \
        {(0, 3.1), (20, 5.5), (90, 2.5)}
    assert all(r["source"] and r["uncertainty_mm"] > 0 for r in rows)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_drawer_command_writes_the_curves_and_the_summary(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    status = main(["test", "drawer", "--flexion", "0,20", "--force", "100", "--steps", "10", "--out", "d"])
    out, err = capsys.readouterr()
    assert status == 1  # 0 deg is beyond the paper's tibial profile
    assert "stopped at flexion 6.9139 deg: domain" in err and len(err.splitlines()) == 1
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert [c["complete"] for c in summary["curves"]] == [False, True]
    with open(tmp_path / "d" / "drawer.csv") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 21 and {float(r["flexion_deg"]) for r in table} == {20.0}
    assert max(float(r["residual"]) for r in table) < 1e-9
    assert (tmp_path / "d" / "drawer.png").read_bytes()[:4] == b"\x89PNG"
    assert summary["curves"][1]["total_mm"] == pytest.approx(
        float(table[-1]["translation_mm"]) - float(table[0]["translation_mm"]))


def test_the_passive_flexion_command_and_set_options(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    status = main(["test", "passive-flexion", "--range", "20:40", "--step", "5", "--set", "ligaments.MC.stiffness=2e7",
                   "--no-plots", "--out", "pf"])
    out, err = capsys.readouterr()
    summary = json.loads((tmp_path / "pf" / "summary.json").read_text())
    # At 40 deg the paper's PC is just beyond the strain a knee holds: one warning, the path complete.
    assert status == 0 and err.splitlines() == [f"kneedae: warning: {w}" for w in summary["warnings"]]
    assert [w.split(" % strain")[0] for w in summary["warnings"]] == ["ligament PC at 15.2"]
    assert summary["reached_deg"] == [20.0, 40.0] and summary["max_residual"] < 1e-9
    header = (tmp_path / "pf" / "passive_flexion.csv").read_text().splitlines()[0].split(",")
    assert {"strain_AC", "length_PC", "force_MC", "holding_moment", "position_mm"} <= set(header)


@pytest.mark.parametrize(("args", "message"), [
    (["--remove", "ACL"], "kneedae: error: --remove ACL: no such ligament; the parameter set has MC, LC, AC, PC"),
    (["--scale", "AC=-1"], "argument --scale: expected NAME=FACTOR with a factor >= 0 (AC=0.5), got 'AC=-1'"),
    (["--flexion", "twenty"], "argument --flexion: expected comma-separated numbers (deg), got 'twenty'"),
    (["--force", "0"], "argument --force: expected a positive finite number, got '0'"),
    (["--set", "body.mass=-3"], "kneedae: error: parameter body.mass = -3"),
    (["--remove", "MC,LC,AC,PC"], "kneedae: error: --remove/--scale: taking out AC, LC, MC, PC leaves no ligament"),
])
def test_bad_input_is_one_line_and_exit_2(args, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        status = main(["test", "drawer", *args])
    except SystemExit as stop:
        status = stop.code
    out, err = capsys.readouterr()
    assert status == 2 and len(err.strip().splitlines()) == 1 and message in err
    assert "Traceback" not in err and not (tmp_path / "drawer").exists()


def test_a_common_stiffness_factor_is_a_drawer_force_divided_by_it(paper):
    """Quadratic ligaments scaled by s pull s times harder at every pose: the unloaded pose at a held flexion
    stays, and the knee under F moves as the intact one under F / s."""
    s = 0.5
    soft = paper.updated({f"ligaments.{m}.stiffness": paper[f"ligaments.{m}.stiffness"] * s
                          for m in paper.ligament_names})
    a = drawer_test(soft, [20.0], 100.0, 20).curves[0]
    b = drawer_test(paper, [20.0], 200.0, 20).curves[0]
    np.testing.assert_allclose(a.base.q, b.base.q, atol=1e-12)
    assert a.base.moment == pytest.approx(s * b.base.moment, rel=1e-9)
    assert a.anterior_mm == pytest.approx(b.anterior_mm, rel=1e-9)
    assert a.posterior_mm == pytest.approx(b.posterior_mm, rel=1e-9)
    shown = repr(drawer_test(paper, [20.0], 200.0, 20))  # the laxities, not the points' arrays
    assert shown.splitlines() == ["DrawerResult(complete, 1 flexion)", f"  DrawerCurve(20 deg, +-200 N, anterior "
                                  f"{b.anterior_mm:.4g} mm, posterior {b.posterior_mm:.4g} mm, 41 points)"]


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_calibration_on_the_intact_knee_then_the_acl_deficient_prediction(paper):
    from kneedae.clinical.calibrate import calibrate

    fit = calibrate(paper)
    assert fit.success and fit.free == ("all",)
    assert repr(fit).startswith(f"Calibration(converged, all x{fit.factors['all']:.4g}; ") and len(repr(fit)) < 200
    used = [p for p in fit.points if p["used"]]
    assert [p["flexion_deg"] for p in used] == [20.0, 30.0]  # 0 and 90 deg are beyond the paper's profiles
    before = sum(((p["before_mm"] - p["published_mm"]) / p["uncertainty_mm"]) ** 2 for p in used)
    after = sum(((p["after_mm"] - p["published_mm"]) / p["uncertainty_mm"]) ** 2 for p in used)
    assert after < before / 10 and after == pytest.approx(2 * fit.cost, rel=1e-6)
    lo, hi = fit.intervals["all"]
    assert lo < fit.factors["all"] < hi < 1  # the paper's ligaments are too stiff for Markolf's laxities
    at20 = next(p for p in fit.prediction if p["flexion_deg"] == 20.0)
    assert at20["increase_mm"] > 0 and at20["published_mm"] == 5.5


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_under_compliant_contact_the_force_law_holds_and_the_laxity_is_near_the_rigid_one(paper):
    knee = paper.updated({"contact.law": "compliant"})
    model = kd.get_model(knee)
    static = StaticModel(model, knee)
    curve = drawer_test(knee, [20.0], 200.0, 20).curves[0]
    rigid = drawer_test(paper, [20.0], 200.0, 20).curves[0]
    for pt in curve.points():
        vector, moment = _applied(model, static.p, pt, pt.force)
        Q = np.array(model.generalized_force(pt.q, np.zeros(3), pt.s, pt.N, REST_TIME, static.p, static.l)).ravel()
        law = np.array(model.force_law(pt.q, np.zeros(3), pt.s, pt.N, static.p)).ravel()
        C = np.array(model.constraints(pt.q, pt.s, static.p)).ravel()
        assert C.size == 2 and law.size == 1
        assert max(np.max(np.abs(C)), abs(law[0]), np.max(np.abs(Q + np.r_[vector, moment + pt.moment]))) < 1e-9
        assert pt.y[model.output_names.index("penetration")] > 0
    assert curve.total_mm == pytest.approx(rigid.total_mm, rel=0.1)  # the cartilage adds a little laxity
    assert curve.total_mm > rigid.total_mm


def test_under_compliant_contact_the_bones_parting_ends_the_static_problem():
    knee = kd.preset("blankevoort").updated({"contact.law": "compliant"})
    with pytest.raises(kd.KneedaeError, match="contact-loss: penetration delta fell to 0"):
        drawer_test(knee, [30.0], 100.0, 10, compression=-60.0)


def test_a_muscles_tone_is_held_in_the_static_equilibrium():
    """A constant muscle force enters the static test as the model's own term: the equilibrium with a tone is
    the point where the generalized force, the tone's included, balances the holding moment alone."""
    paper = kd.preset("paper")
    toned = paper.updated({"muscles.HAM.origin": [0.04, -0.25], "muscles.HAM.insertion": [0.02, 0.16],
                           "muscles.HAM.tone": 100.0})
    intact = kd.drawer_test(paper, flexions=(20.0,), force=200.0, steps=20).curves[0]
    held = kd.drawer_test(toned, flexions=(20.0,), force=200.0, steps=20).curves[0]
    assert held.complete and intact.complete
    assert held.anterior_mm < intact.anterior_mm and held.posterior_mm > intact.posterior_mm  # stiffer both ways
    assert held.base.N > intact.base.N + 10  # the tone presses the tibia onto the femur
    assert held.base.residual < 1e-9
    model = kd.get_model(toned)
    assert held.base.y[model.output_names.index("force_HAM")] == 100.0


@pytest.mark.parametrize("args,message", [
    (["drawer", "--flexion", "20", "--remove", "AC", "--scale", "AC=0.5"], "AC is also removed"),
    (["drawer", "--flexion", "20", "--remove", "AC,AC"], "AC named twice"),
    (["drawer", "--flexion", "20", "--scale", "AC=0.5", "--scale", "AC=0.7"], "AC scaled twice"),
    (["drawer", "--flexion", "200"], "expected flexions in [-180, 180] deg"),
    (["passive-flexion", "--range", "200:300"], "within [-180, 180]"),
])
def test_contradictory_or_impossible_test_options_are_one_line(tmp_path, capsys, args, message):
    try:
        status = main(["test", *args, "--out", str(tmp_path / "o")])
    except SystemExit as stop:  # argparse's refusal of an option's value
        status = stop.code
    err = capsys.readouterr().err
    assert status == 2 and message in err and err.count("\n") == 1 and not (tmp_path / "o").exists()


def test_a_static_test_records_what_it_ran_on_and_says_what_of_a_muscle_it_leaves_out(tmp_path, capsys):
    config = tmp_path / "ham.toml"
    config.write_text('[muscles.HAM]\norigin = [0.04, -0.25]\ninsertion = [0.02, 0.16]\ntone = 100.0\npeak = 150.0\n')
    assert main(["test", "drawer", "--flexion", "20", "--config", str(config), "--no-plots",
                 "--out", str(tmp_path / "o")]) == 0
    out, err = capsys.readouterr()
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["parameters"]["muscles"]["HAM"]["tone"] == 100.0 and len(summary["parameters_digest"]) == 64
    assert summary["versions"]["kneedae"] == kd.__version__
    assert summary["not_in_a_static_test"] == ["muscles.HAM.peak"] and "muscles.HAM.peak" in err
    assert "muscle tones HAM 100 N" in out and "muscle tones HAM 100 N" in summary["knee"]


def test_a_passive_range_below_the_rest_point_keeps_to_its_range(tmp_path):
    result = passive_flexion(kd.preset("paper"), 21.0, 29.0, 10.0)
    assert [round(p.flexion_deg, 9) for p in result.points] == [21.0, 29.0]  # the rest point, 29.96 deg, is not


@pytest.mark.parametrize("row,needle", [
    ("drawer,20,200,total_laxity,-5.5,1,intact,x,y", "line 2, value_mm = '-5.5': expected a laxity >= 0 mm"),
    ("drawer,20,200,total_laxity,5.5,0,intact,x,y", "line 2, uncertainty_mm = '0': expected an uncertainty > 0 mm"),
    ("drawer,20,200,total_laxity,5.5,-1,intact,x,y", "line 2, uncertainty_mm = '-1': expected an uncertainty > 0"),
    ("drawer,20,-200,total_laxity,5.5,1,intact,x,y", "line 2, force_N = '-200': expected a drawer force > 0 N"),
    ("drawer,20,200,total_laxity,abc,1,intact,x,y", "line 2, value_mm = 'abc': expected a laxity >= 0 mm"),
    ("lachman,20,200,total_laxity,5.5,1,intact,x,y", "line 2, test = 'lachman': expected drawer"),
    ("drawer,20,200,total_lax,5.5,1,intact,x,y", "line 2, quantity = 'total_lax': expected total_laxity or "
                                                 "total_laxity_increase"),
    ("drawer,20,200,total_laxity_increase,5.5,1,,x,y", "line 2, knee = '': an increase is of a knee without a "
                                                       "ligament, one of ACL-deficient, PCL-deficient"),
    ("drawer,20,,total_laxity,5.5,1,intact,x,y", "line 2, force_N = '': expected a drawer force > 0 N"),
])
def test_a_laxity_file_with_a_bad_number_is_one_line_before_any_solve(tmp_path, monkeypatch, capsys, row, needle):
    """A negative laxity hung the calibration, a zero uncertainty divided by zero, a negative one gave a result that
    looked right: each is refused in one line naming the line, the column and the value, exit 2, nothing written."""
    monkeypatch.chdir(tmp_path)
    header = "test,flexion_deg,force_N,quantity,value_mm,uncertainty_mm,knee,source,note"
    (tmp_path / "d.csv").write_text(f"{header}\n{row}\n")
    assert main(["test", "calibrate", "--data", "d.csv", "--out", "cal"]) == 2
    err = capsys.readouterr().err
    assert err == f"kneedae: error: --data d.csv: {needle}\n" or (needle in err and err.count("\n") == 1), err
    assert not (tmp_path / "cal").exists()
    (tmp_path / "e.csv").write_text("test,flexion_deg\ndrawer,20\n")
    assert main(["test", "calibrate", "--data", "e.csv", "--out", "cal"]) == 2
    assert "no column force_N, quantity, value_mm, uncertainty_mm" in capsys.readouterr().err


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_a_laxity_file_of_the_six_columns_alone_calibrates_and_python_data_are_checked_alike(tmp_path, monkeypatch,
                                                                                                capsys):
    """The optional columns (knee, source, note) may be left out; data given from Python are checked as a file's."""
    from kneedae.clinical.calibrate import calibrate

    monkeypatch.chdir(tmp_path)
    (tmp_path / "six.csv").write_text("test,flexion_deg,force_N,quantity,value_mm,uncertainty_mm\n"
                                      "drawer,20,200,total_laxity,5.5,1\ndrawer,30,200,total_laxity,5.2,1\n")
    assert main(["test", "calibrate", "--data", "six.csv", "--steps", "5", "--out", "cal"]) == 0
    summary = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    assert [p["source"] for p in summary["points"]] == ["six.csv", "six.csv"] and summary["success"]
    row = {"test": "drawer", "flexion_deg": 20.0, "force_N": 200.0, "quantity": "total_laxity", "value_mm": 5.5}
    for data, needle in (([{**row, "uncertainty_mm": 0.0}], "data: row 0, uncertainty_mm = 0.0: expected an "
                                                             "uncertainty > 0 mm"),
                         ([row], "data: row 0: no uncertainty_mm"), ([], "data: no laxity in it"),
                         ([{**row, "uncertainty_mm": 1.0, "quantity": "laxity"}], "quantity = 'laxity'")):
        with pytest.raises(kd.TargetError, match=needle):
            calibrate(kd.preset("paper"), data=data, steps=5)
    # An increase measured without the ACL is set beside a model without the AC only.
    rows_ = [{**row, "uncertainty_mm": 1.0}, {**row, "uncertainty_mm": 1.0, "quantity": "total_laxity_increase",
                                               "knee": "ACL-deficient"}]
    for remove, beside in ((("AC",), 5.5), (("MC",), None)):
        (prediction,) = calibrate(kd.preset("paper"), data=rows_, steps=5, remove=remove).prediction
        assert prediction["published_mm"] == beside and prediction["increase_mm"] > 0 and prediction["stopped"] is None
    # A knee that cannot stand without the ligaments says why it predicts nothing.
    (prediction,) = calibrate(kd.preset("paper"), data=rows_, steps=5, remove=("MC", "LC")).prediction
    assert prediction["deficient_mm"] is None and prediction["stopped"].startswith("the knee without MC, LC: at "
                                                                                  "flexion")
    with pytest.raises(kd.TargetError, match=r"data: expected a list of rows .* got dict"):
        calibrate(kd.preset("paper"), data={"flexion_deg": [20.0]})
    capsys.readouterr()
    assert main(["test", "drawer", "--flexion", "20", "--scale", "MC=2", "--no-plots", "--out", "scaled"]) == 0
    assert capsys.readouterr().out.splitlines()[2].split()[-2:] == ["-", "complete"]  # no Markolf beside it
    assert main(["test", "drawer", "--flexion", "20", "--scale", "AC=0", "--no-plots", "--out", "zero"]) == 0
    assert capsys.readouterr().out.splitlines()[2].split()[-2:] == ["5.5", "complete"]  # AC=0 takes the AC out


@pytest.mark.parametrize("call", [
    lambda p: kd.drawer_test(p, flexions=[float("nan")]),
    lambda p: kd.drawer_test(p, flexions=[20.0, 181.0]),
    lambda p: kd.drawer_test(p, flexions=["twenty"]),
    lambda p: kd.drawer_test(p, flexions=[True]),
    lambda p: kd.drawer_test(p, flexions=20.0),
    lambda p: kd.passive_flexion(p, step=True),
    lambda p: kd.passive_flexion(p, lower=float("nan")),
    lambda p: kd.passive_flexion(p, upper=200.0),
    lambda p: kd.passive_flexion(p, step=float("inf")),
    lambda p: kd.passive_flexion(p, lower=50.0, upper=10.0),
    lambda p: kd.drawer_test(p, steps=2.5),
    lambda p: kd.drawer_test(p, steps=True),
])
def test_a_flexion_a_test_cannot_hold_is_a_parameter_error(call):
    """Before any solve: a flexion that is not a finite number within +-180 deg, or a range or step that is not."""
    with pytest.raises(kd.ParameterError, match="flexion|step"):
        call(kd.load_parameters())


def test_a_tests_figure_in_another_format_is_named_as_written_and_replaced_by_the_next_run(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["test", "drawer", "--flexion", "20", "--steps", "5", "--format", "svg", "--out", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"written: drawer.csv, drawer.svg, summary.json in {out}"
    assert sorted(p.name for p in out.iterdir()) == ["drawer.csv", "drawer.svg", "summary.json"]
    assert main(["test", "drawer", "--flexion", "20", "--steps", "5", "--no-plots", "--out", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == (f"written: drawer.csv, summary.json in {out} (removed the "
                                                        f"earlier drawer.svg in {out})")  # said, not silent
    assert sorted(p.name for p in out.iterdir()) == ["drawer.csv", "summary.json"]  # the earlier figure gone


def test_a_ligament_strained_beyond_rupture_is_a_warning_of_the_test(tmp_path, capsys):
    """The paper's knee at 60 deg: its PC at 44.6 % strain, no knee's; said on stderr and in summary.json, the
    result kept. At 20 deg every strain is a knee's: no warning."""
    from kneedae.clinical.static import STRAIN_LIMIT

    result = drawer_test(kd.preset("paper"), [60.0], 200.0, 10)
    names = result.model.output_names
    worst = max(pt.y[names.index("strain_PC")] for pt in result.curves[0].points())
    assert worst > STRAIN_LIMIT and result.complete
    assert [w.split(" at ")[0] for w in result.warnings] == ["ligament AC", "ligament PC"]
    assert f"ligament PC at {100 * worst:.3g} % strain" in result.warnings[1]
    assert drawer_test(kd.preset("paper"), [20.0], 200.0, 10).warnings == []
    assert main(["test", "drawer", "--flexion", "60", "--steps", "10", "--no-plots", "--out", str(tmp_path / "d")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"kneedae: warning: {w}" for w in result.warnings]
    assert json.loads((tmp_path / "d" / "summary.json").read_text())["warnings"] == result.warnings


def test_all_among_named_ligaments_is_refused_in_one_line(tmp_path, capsys):
    assert main(["test", "calibrate", "--free", "all,MC", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err == ("kneedae: error: --free all,MC: all stands alone (one factor for every ligament), or name the "
                   "ligaments each with its own (MC, LC, AC, PC)\n") and not (tmp_path / "c").exists()


def test_a_static_test_of_a_set_with_a_patella_says_what_it_left_out():
    result = drawer_test(kd.preset("patella"), [20.0], 200.0, 5)
    assert result.left_out == ["patella", "muscles.quadriceps"] and not result.params.has_patella
    assert repr(result).splitlines()[0] == ("DrawerResult(complete, 1 flexion, without the set's patella, "
                                            "muscles.quadriceps)")
    assert passive_flexion(kd.preset("patella"), 20.0, 30.0, 5.0).left_out == ["patella", "muscles.quadriceps"]
    assert drawer_test(kd.preset("paper"), [20.0], 200.0, 5).left_out == []


def test_a_passive_path_under_compression_says_so(tmp_path, capsys):
    assert main(["test", "passive-flexion", "--range", "25:35", "--step", "5", "--compression", "50", "--no-plots",
                 "--out", str(tmp_path / "p")]) == 0
    assert capsys.readouterr().out.startswith("passive flexion, intact knee: at rest under a compression of 50 N at ")


def test_data_of_which_no_laxity_is_reachable_are_named_with_their_flexions(paper, tmp_path, capsys):
    from kneedae.clinical.calibrate import calibrate

    far = [{"test": "drawer", "flexion_deg": 89.0, "force_N": 100.0, "quantity": "total_laxity", "value_mm": 5.5,
            "uncertainty_mm": 1.0}]
    with pytest.raises(kd.TargetError, match=r"^data: none of its 1 total laxity of the intact knee is one the "
                                             r"model's drawer test reaches \(at 89 deg: at flexion 68.55\d deg: "
                                             r"domain: tibial contact point xc' left the tibia's domain"):
        calibrate(paper, data=far)
    deficient = [{**far[0], "flexion_deg": 30.0, "quantity": "total_laxity_increase", "knee": "ACL-deficient"}]
    with pytest.raises(kd.TargetError, match=r"^data: no total laxity of the intact knee \(quantity total_laxity, "
                                             r"knee intact\): nothing to calibrate to$"):
        calibrate(paper, data=deficient)
    data = tmp_path / "far.csv"
    data.write_text("test,flexion_deg,force_N,quantity,value_mm,uncertainty_mm\ndrawer,89,100,total_laxity,5.5,1\n")
    assert main(["test", "calibrate", "--data", str(data), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kneedae: error: --data: none of its 1 total laxity") and err.count("\n") == 1


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_laxities_typed_in_metres_calibrate_with_a_warning(paper):
    """The published laxities in metres: a knee 580 times stiffer reaches them, so the calibration stands, and says
    they look like metres; the published ones in millimetres give no warning."""
    from kneedae.clinical.calibrate import calibrate
    from kneedae.clinical.laxity import published

    metres = [{**r, "value_mm": r["value_mm"] / 1000, "uncertainty_mm": r["uncertainty_mm"] / 1000}
              for r in published()]
    result = calibrate(paper, data=metres)
    assert result.success and result.factors["all"] > 100
    (warning,) = result.warnings
    assert warning.startswith("every laxity of the data is under 0.1 mm (the largest 0.0058 mm)")
    assert "are they in metres?" in warning
    assert calibrate(paper).warnings == ()
