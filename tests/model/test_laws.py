"""The laws beyond the paper's: compliant contact (its rigid limit, energy, contact loss and re-contact through
every run), Blankevoort ligaments against their closed form, and profiles fitted to digitised points."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

import kneedae as kd
from kneedae import ligaments
from kneedae.cli import main
from kneedae.fitting import fit, sample

COMPLIANT = {"contact.law": "compliant"}
#: A pulse away from the femur: the rigid contact stops on lift-off at 7.8 ms; the compliant one parts at
#: 9.2 ms and touches again at 45.1 ms.
PULL_AWAY = {"load.direction": [0.0, 1.0], "load.peak": 200.0}
POLY = np.polynomial.polynomial


# --- compliant contact ---------------------------------------------------------------------------


def test_the_compliant_solution_tends_to_the_rigid_one_as_the_contact_stiffens(default_run):
    """Measured (generalised-alpha, h = 1e-4 s): 0.130, 0.0283, 0.00612 deg at k = 1e9, 1e10, 1e11 N/m^1.5,
    a factor k^(-2/3) like the penetration (0.796 deg at the default 5.83e7)."""
    gaps = []
    for k in (1e9, 1e10, 1e11):
        # The stiffer contact's fast mode puts N's error near the 1 % a complete run may carry at h = 1e-4 s (at
        # k = 1e9 its estimate 3.5 N is 0.8 % of the peak, the truth 1.6 N); the flexion, compared here, is
        # within 1e-4 deg.
        sol = kd.simulate(overrides={**COMPLIANT, "contact.stiffness": k}, on_failure="return")
        assert sol.status in (kd.Status.COMPLETE, kd.Status.SUSPECT) and not sol.events
        assert sol.error_estimate.flexion_deg < 1e-3
        gaps.append(float(np.max(np.abs(sol["flexion_deg"] - default_run["flexion_deg"]))))
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.01
    assert all(3.5 < a / b < 6.0 for a, b in zip(gaps, gaps[1:]))  # 10^(2/3) = 4.6 a decade


@pytest.mark.parametrize("law", ["compliant", "elastic-foundation"])
def test_undamped_frictionless_contact_conserves_energy_to_the_integrators_order(law):
    """Measured: 9.8e-7 J at h = 1e-4 s and 2.4e-7 J at 5e-5 s (generalised-alpha), for a peak kinetic
    energy of 0.48 J: second order. The elastic foundation keeps it only with its curvature force."""
    case = {"contact.law": law, "contact.restitution": 1.0, "friction.mu": 0.0}
    coarse, fine = (kd.simulate(overrides=case, dt=h) for h in (1e-4, 5e-5))
    drift = [float(np.max(np.abs(sol.energy_balance()))) for sol in (coarse, fine)]
    assert drift[0] < 1.5e-6 and 3.5 < drift[0] / drift[1] < 4.5
    assert np.max(coarse["kinetic_energy"]) > 1e5 * drift[0]


def test_contact_damping_takes_energy_out_of_an_impact():
    case = {**COMPLIANT, **PULL_AWAY, "friction.mu": 0.0}
    elastic = kd.simulate(overrides={**case, "contact.restitution": 1.0})
    damped = kd.simulate(overrides={**case, "contact.restitution": 0.5, "contact.impact_velocity": 0.05})
    assert np.all(damped["damping_power"] <= 0) and np.min(damped["damping_power"]) < -0.1
    assert np.max(np.abs(damped.energy_balance())) < 2e-5  # the damping's work is in the balance
    assert damped["contact_force"].max() < elastic["contact_force"].max()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_pulse_away_from_the_femur_runs_on_through_contact_loss_and_re_contact(paper):
    with pytest.raises(kd.SimulationError, match="lift-off"):
        kd.simulate(paper.updated(PULL_AWAY))
    reference = kd.simulate(paper.updated({**COMPLIANT, **PULL_AWAY}), method="idas", rtol=1e-12, atol=1e-14)
    assert reference.complete and [e.name for e in reference.events] == ["contact-loss", "re-contact"]
    assert not any(e.terminal for e in reference.events)
    exact = np.array([e.time for e in reference.events])
    assert exact == pytest.approx([0.0091952, 0.0450563], abs=1e-7)
    assert reference.events[0].value < 0 < reference.events[1].value  # parting, then approaching
    assert np.min(reference["penetration"]) < 0 and abs(np.min(reference["contact_force"])) < 1e-9
    # Located on the method's interpolant, with no restart at the change of contact, the times converge at
    # second order as h is refined (measured: 5.2e-6, 1.3e-6, 3.4e-7 s at h = 4e-4, 2e-4, 1e-4 s).
    errors = []
    for h in (4e-4, 2e-4, 1e-4):
        # (h = 4e-4 s is suspect: N's error estimate is beyond 1 % of its peak after the re-contact)
        sol = kd.simulate(paper.updated({**COMPLIANT, **PULL_AWAY}), dt=h, on_failure="return")
        assert sol.status in (kd.Status.COMPLETE, kd.Status.SUSPECT) and sol.t[-1] == pytest.approx(0.2)
        assert [e.name for e in sol.events] == ["contact-loss", "re-contact"]
        errors.append(np.abs(np.array([e.time for e in sol.events]) - exact))
    for coarse, fine in zip(errors, errors[1:]):
        assert np.all(coarse / fine > 3.0)
    assert np.all(errors[-1] < 5e-7)


def test_contact_events_are_in_the_summary_and_printed(tmp_path, capsys):
    out = tmp_path / "pull"
    code = main(["simulate", "--set", "contact.law=compliant", "--set", "load.direction=[0,1]", "--set",
                 "load.peak=200", "--t-end", "0.06", "--no-plots", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "2 contact events (the run went on through them):" in printed
    assert "contact-loss at t = 0.00919" in printed and "re-contact at t = 0.04505" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"
    assert [(e["name"], e["terminal"]) for e in summary["events"]] == [("contact-loss", False), ("re-contact", False)]
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header.endswith("force_PC,penetration,penetration_rate")


def test_idas_locates_contact_events_as_the_one_step_methods_do(paper):
    params = paper.updated({**COMPLIANT, **PULL_AWAY, "simulation.t_end": 0.06})
    by_method = {m: kd.simulate(params, method=m) for m in ("idas", "generalized-alpha")}
    times = {m: [e.time for e in sol.events] for m, sol in by_method.items()}
    assert len(times["idas"]) == len(times["generalized-alpha"]) == 2
    assert np.allclose(times["idas"], times["generalized-alpha"], atol=1e-6)
    assert by_method["idas"].stats.max_velocity_drift < 1e-6


def test_the_compliant_start_holds_still_with_the_ligaments_at_their_strain(paper):
    """The touching pose pressed in by delta_0 = 0.117 mm until the contact holds it at rest: N(0) = 73.43 N
    against the rigid 73.78 N, every ligament at its 2 % strain there."""
    params = paper.updated(COMPLIANT)
    model = kd.get_model(params)
    init = model.initial_state(params)
    y = dict(zip(model.output_names, np.array(model.outputs(init.q, init.s, init.N, init.v, 0.0, init.p,
                                                            init.l)).ravel()))
    assert y["penetration"] == pytest.approx(1.1662e-4, rel=1e-4) and init.N == pytest.approx(73.426, abs=1e-3)
    assert all(y[f"strain_{m}"] == pytest.approx(0.02, abs=1e-12) for m in model.ligaments)
    gap_acceleration = float(model.rest_gap_acceleration(init.q, init.s, init.p, init.l))
    assert abs(gap_acceleration) < 1e-9 * init.N


def test_contact_parameters_are_checked(paper):
    for key, value, reason in (("contact.poisson", 0.5, "below 0.5"), ("contact.exponent", 0.5, ">= 1"),
                               ("contact.law", "hertz", "choose one of rigid, compliant, elastic-foundation"),
                               ("contact.restitution", 1.5, "<= 1")):
        with pytest.raises(kd.ParameterError, match=reason) as info:
            paper.updated({key: value})
        assert info.value.key == key
    with pytest.raises(kd.ParameterError, match="too soft"):
        kd.simulate(paper.updated({**COMPLIANT, "contact.stiffness": 1.0}))


# --- Blankevoort ligaments -----------------------------------------------------------------------


def _blankevoort(strain, rate=0.0, k=3000.0, transition=0.06, damping=0.003, slack=0.05):
    """The law at a strain and strain rate, through kneedae.ligaments, as floats."""
    tension = ligaments.blankevoort(k, transition, damping, slack * (1 + strain), slack * rate, slack)
    return float(tension.force), float(tension.energy)


def test_blankevoort_forces_against_their_closed_form():
    k, et, c = 3000.0, 0.06, 0.003
    for strain, spring in ((0.03, k * 0.03**2 / (2 * et)), (0.06, k * et / 2), (0.10, k * (0.10 - et / 2))):
        assert _blankevoort(strain)[0] == pytest.approx(spring, rel=1e-14)
        assert _blankevoort(strain, rate=-2.0)[0] == pytest.approx(spring, rel=1e-14)  # shortening: no damping
        assert _blankevoort(strain, rate=2.0)[0] == pytest.approx(spring + c * 2.0, rel=1e-14)
    # Inside the first 1 % the damping fades in by 10 x^3 - 15 x^4 + 6 x^5, x = strain / 0.01.
    x = 0.5
    assert _blankevoort(0.005, rate=2.0)[0] - _blankevoort(0.005)[0] == pytest.approx(
        c * 2.0 * (10 * x**3 - 15 * x**4 + 6 * x**5), rel=1e-12)
    assert _blankevoort(-0.01, rate=2.0)[0] == 0.0
    # Force and slope continuous at 0 and at the transition; the energy is the force's integral.
    for at in (0.0, et):
        e = 1e-7
        below, here, above = (_blankevoort(at + d)[0] for d in (-e, 0.0, e))
        assert abs(above - below) < 3 * e * k and abs((above - here) / e - (here - below) / e) < 1e-3 * k
    energy, grid = _blankevoort(0.1)[1], np.linspace(0, 0.1, 20001)
    forces = np.array(ligaments.blankevoort(k, et, c, ca.DM(0.05 * (1 + grid)), 0.0, 0.05).force).ravel()
    assert forces[-1] == _blankevoort(0.1)[0]  # the same law, evaluated on the whole grid at once
    assert energy == pytest.approx(0.05 * np.trapezoid(forces, grid), rel=1e-7)


def test_blankevoort_forces_in_the_model_with_damping():
    """The model's force on its ligament MC at given strains and lengthening rates, against the closed form."""
    params = kd.preset("blankevoort")
    model = kd.get_model(params)
    q0, s0 = model.initial_pose(params)
    p = model.parameter_vector(params)
    length = float(np.array(model.ligament_lengths(q0, p)).ravel()[0])
    v = np.array([0.0, 0.05, -0.4])  # a velocity that lengthens MC
    h = 1e-7
    rate = (float(np.array(model.ligament_lengths(q0 + h * v, p)).ravel()[0])
            - float(np.array(model.ligament_lengths(q0 - h * v, p)).ravel()[0])) / (2 * h)
    assert rate > 0
    column = model.output_names.index("force_MC")
    for strain in (0.03, 0.06, 0.10):
        slack = length / (1 + strain)
        l = model.reference_lengths(params, q0, p)  # noqa: E741
        l[0] = slack
        for velocity, damped in ((v, True), (-v, False), (0 * v, False)):
            y = np.array(model.outputs(q0, s0, 0.0, velocity, 0.0, p, l)).ravel()
            spring = 3000 * (strain**2 / (2 * 0.06) if strain < 0.06 else strain - 0.03)
            expected = spring + (0.003 * rate / slack if damped else 0.0)
            assert y[column] == pytest.approx(expected, rel=1e-7), (strain, damped)


@pytest.mark.slow
def test_a_reference_force_sets_the_slack_length_that_gives_it_at_the_initial_pose():
    """In the toe (MC, 50 N < k e_t / 2 = 90 N), on the linear part (AC, 400 N > 295 N), for a quadratic
    ligament, and under compliant contact at its pressed initial pose."""
    for contact in ("rigid", "compliant"):
        params = kd.preset("blankevoort").updated({"contact.law": contact, "ligaments.MC.reference_force": 50.0,
                                                   "ligaments.AC.reference_force": 400.0})
        sol = kd.simulate(params, t_end=0.001)
        assert sol["force_MC"][0] == pytest.approx(50.0, rel=1e-10)
        assert sol["force_AC"][0] == pytest.approx(400.0, rel=1e-10)
        assert sol["strain_LC"][0] == pytest.approx(0.02, rel=1e-12)
    quadratic = kd.preset().updated({"ligaments.MC.reference_force": 30.0})
    assert kd.simulate(quadratic, t_end=0.001)["force_MC"][0] == pytest.approx(30.0, rel=1e-10)
    with pytest.raises(kd.ParameterError, match="set once"):
        quadratic.updated({"ligaments.MC.reference_strain": 0.01})


def test_the_blankevoort_preset_runs_the_papers_case():
    """Measured: peak contact force 335.9 N, minimum flexion 14.08 deg (the paper's laws: 446.7 N, 17.90 deg)."""
    sol = kd.simulate(kd.preset("blankevoort"))
    assert sol.complete
    assert sol["contact_force"].max() == pytest.approx(335.88, abs=0.05)
    assert sol["flexion_deg"].min() == pytest.approx(14.081, abs=1e-3)
    assert np.max(np.abs(sol.energy_balance())) < 2e-6
    assert sol.trajectory_columns[-4:] == ["strain_MC", "strain_LC", "strain_AC", "strain_PC"]


# --- profiles from points ------------------------------------------------------------------------


def _points(coefficients, lo, hi, n=40, noise=0.0, seed=0):
    x = np.linspace(lo, hi, n)
    y = POLY.polyval(x, coefficients) + noise * np.random.default_rng(seed).standard_normal(n)
    return [[float(a), float(b)] for a, b in zip(x, y)]


def test_points_sampled_from_the_presets_polynomials_give_back_its_coefficients(paper):
    femur, tibia = paper["femur.profile"], paper["tibia.profile"]
    fitted = paper.updated({"femur.points": _points(femur, -0.05, 0.045), "tibia.points": _points(tibia, -0.03, 0.03)})
    assert np.allclose(fitted["femur.profile"], femur, rtol=1e-11, atol=0)
    assert np.allclose(fitted["tibia.profile"], tibia, rtol=1e-11, atol=0)
    assert fitted["femur.domain"] == [-0.05, 0.045] and fitted["tibia.domain"] == [-0.03, 0.03]
    report = kd.simulate(fitted, t_end=0.001).summary()["profile_fit"]
    assert set(report) == {"femur", "tibia"} and report["femur"]["rms_residual"] < 1e-15


def test_noisy_points_give_a_fit_whose_residual_is_reported(paper, tmp_path, capsys):
    """0.1 mm of noise on 40 points: an RMS residual of 0.0907 mm, reported in summary.json and printed."""
    points = _points(paper["femur.profile"], -0.05, 0.045, noise=1e-4, seed=1)
    (tmp_path / "femur.csv").write_text("x,y\n" + "".join(f"{x!r},{y!r}\n" for x, y in points))
    (tmp_path / "knee.toml").write_text('[femur]\npoints = "femur.csv"\n')  # relative to the parameter file
    out = tmp_path / "out"
    assert main(["simulate", "--config", str(tmp_path / "knee.toml"), "--t-end", "0.01", "--no-plots",
                 "--out", str(out)]) == 0
    assert "femur profile fitted to 40 points (degree 4): RMS residual 0.09072 mm" in capsys.readouterr().out
    report = json.loads((out / "summary.json").read_text())["profile_fit"]["femur"]
    assert report["points"] == 40 and report["rms_residual"] == pytest.approx(9.0715e-5, rel=1e-4)
    assert report["max_residual"] > report["rms_residual"] and report["tolerance"] == 5e-4


def test_bad_point_sets_are_refused_in_one_line(paper, tmp_path):
    good = _points(paper["femur.profile"], -0.05, 0.045)
    x = np.linspace(-0.05, 0.045, 40)
    cases = [
        ({"femur.points": good[:5]}, "too few points: a fit of degree 4 needs at least 6"),
        ({"femur.points": good[::-1]}, "x must increase from point to point"),
        ({"femur.points": good[:3] + [good[2]] + good[3:]}, "have the same x"),
        ({"femur.points": [[float(a), float(30 * a**3)] for a in x]}, "not convex at x ="),
        ({"femur.points": _points(paper["femur.profile"], -0.05, 0.045, noise=5e-3)}, "RMS residual of"),
        ({"tibia.points": [[float(a), 0.2 + 10 * float(a) ** 3] for a in np.linspace(-0.03, 0.03, 30)],
          "tibia.points_degree": 3}, "curvature changes sign at x'"),
        ({"femur.points": [[0.0, 1.0, 2.0]] + good}, "a point is a list [x, y] of two numbers"),
        ({"femur.points": str(tmp_path / "missing.csv")}, "cannot read"),
    ]
    (tmp_path / "bad.csv").write_text("x,y\n0.0,0.04\n0.01,oops\n")
    cases.append(({"femur.points": str(tmp_path / "bad.csv")}, "line 3: expected two numbers"))
    for change, reason in cases:
        with pytest.raises(kd.ParameterError, match=reason.replace("[", r"\[").replace("]", r"\]")) as info:
            paper.updated(change)
        assert info.value.key.startswith(next(iter(change))) and "\n" not in str(info.value)
    fitted = paper.updated({"femur.points": good})
    with pytest.raises(kd.ParameterError, match="fitted to femur.points"):
        fitted.updated({"femur.profile[0]": 0.05})


# --- the other commands ----------------------------------------------------------------------------


@pytest.mark.slow
def test_a_fit_recovers_the_contact_stiffness_and_blankevoort_parameters():
    """From noiseless contact force, ligament forces and penetration over 50 ms (measured: to 6e-10)."""
    base = kd.preset("blankevoort").updated({**COMPLIANT, "simulation.t_end": 0.05})
    truth = {"contact.stiffness": 5.83e7 * 1.2, "ligaments.AC.stiffness": 9840 * 0.9,
             "ligaments.MC.reference_strain": 0.022}
    times = np.arange(1, 51) * 1e-3
    columns = ["contact_force", "force_MC", "force_AC", "penetration"]
    values = sample(kd.simulate(base.updated(truth)), times, columns)
    result = fit({"t": times, **{c: values[:, j] for j, c in enumerate(columns)}}, base, free=list(truth))
    for key, value in zip(result.keys, result.values):
        assert value == pytest.approx(truth[key], rel=1e-6), key
    with pytest.raises(kd.ParameterError, match="has no reference_force"):
        fit({"t": times, **{c: values[:, j] for j, c in enumerate(columns)}}, base,
            free=["ligaments.MC.reference_force"])


def test_a_sweep_varies_the_new_keys(tmp_path):
    from kneedae.sweep import load_spec

    spec = tmp_path / "spec.toml"
    spec.write_text('base = "blankevoort"\n[set]\n"contact.law" = "compliant"\n[grid]\n'
                    '"contact.stiffness" = [3e7, 5.83e7]\n"ligaments.MC.reference_strain" = [0.02, 0.03]\n'
                    '"ligaments.AC.transition_strain" = [0.03, 0.06]\n')
    loaded = load_spec(spec)
    assert loaded.inputs == ["contact.stiffness", "ligaments.MC.reference_strain", "ligaments.AC.transition_strain"]
    spec.write_text('[grid]\n"contact.stiffness" = [0.0]\n')
    with pytest.raises(kd.KneedaeError, match="grid.contact.stiffness"):
        load_spec(spec)


@pytest.mark.slow
def test_compare_runs_on_compliant_contact():
    from kneedae.compare import compare, variants_of

    result = compare(kd.preset().updated({**COMPLIANT, "simulation.t_end": 0.05}), steps=(2e-4, 1e-4),
                     rtols=(1e-6, 1e-8), variants=variants_of(["generalized-alpha", "idas"]))
    rows = [r for r in result.rows if "failure" not in r]
    assert rows and len(rows) == len(result.rows)
    assert result.reference_check["max_flexion_gap_deg"] < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("method", ["newmark", "hht", "idas"])
def test_every_method_runs_through_contact_loss_and_re_contact(paper, method):
    """At dt = 5e-5 s: at the default step HHT's estimate of its contact force's error, 0.83 % of the peak, is
    beyond what a complete run may carry (0.8 of 1 %)."""
    sol = kd.simulate(paper.updated({**COMPLIANT, **PULL_AWAY}), method=method, dt=5e-5)
    assert sol.complete and [e.name for e in sol.events] == ["contact-loss", "re-contact"]
    assert [e.time for e in sol.events] == pytest.approx([0.0091952, 0.0450563], abs=2e-6)
