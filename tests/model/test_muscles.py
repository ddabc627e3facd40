"""Muscles on the tibia (docs/model.md#muscles): a force of given time course along a line from the tibial
insertion to an origin on the femur, built into the same equations as the ligaments."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main

#: A hamstring-like line: from behind the tibia's plateau up the back of the femur (it flexes the knee).
HAMSTRINGS = {"muscles.HAM.origin": [0.04, -0.25], "muscles.HAM.insertion": [0.02, 0.16]}
FRICTIONLESS = {"friction.mu": 0.0}


def test_a_muscle_that_pulls_with_nothing_leaves_the_paper_case_bit_for_bit(default_run):
    silent = kd.simulate(overrides={**HAMSTRINGS, "muscles.HAM.tone": 0.0, "muscles.HAM.peak": 0.0})
    for column in ("flexion_deg", "contact_force", "force_MC", "force_PC"):
        assert np.array_equal(silent[column], default_run[column])
    assert np.all(silent["force_HAM"] == 0) and np.all(silent["length_HAM"] > 0.3)


@pytest.mark.parametrize("shape", ["half-sine", "ramp", "rectangular"])
def test_the_muscle_force_follows_its_time_course(shape):
    case = {**HAMSTRINGS, "muscles.HAM.shape": shape, "muscles.HAM.tone": 20.0, "muscles.HAM.peak": 80.0,
            "muscles.HAM.onset": 0.02, "muscles.HAM.duration": 0.05, "simulation.t_end": 0.1}
    sol = kd.simulate(overrides=case)
    tau = (sol.t - 0.02) / 0.05
    inside = (tau >= 0) & (tau <= 1)
    course = {"half-sine": np.where(inside, np.sin(np.pi * np.clip(tau, 0, 1)), 0.0),
              "ramp": np.clip(tau, 0, 1),
              "rectangular": inside.astype(float)}[shape]
    # At a jump the output row is the state before it (the force before the jump).
    if shape == "rectangular":
        course[np.isclose(sol.t, 0.02, rtol=0, atol=1e-12)] = 0.0
    assert np.allclose(sol["force_HAM"], 20.0 + 80.0 * course, rtol=0, atol=1e-9)
    onset, end = [d for d in kd.get_model(sol.params).discontinuities(sol.params, 0.1) if "muscle" in d.cause]
    assert (onset.time, end.time) == (0.02, pytest.approx(0.07, abs=1e-15))
    assert onset.jump == end.jump == (shape == "rectangular")


def test_a_hamstring_tone_flexes_the_knee_and_its_moment_is_the_lines(default_run):
    """The tone's generalized force is the line's: (F, r x F) at the insertion, in the equations at t = 0."""
    toned = kd.simulate(overrides={**HAMSTRINGS, "muscles.HAM.tone": 100.0})
    assert toned["flexion_deg"].min() > default_run["flexion_deg"].min() + 1.0
    params = kd.preset("paper").updated({**HAMSTRINGS, "muscles.HAM.tone": 100.0})
    model = kd.get_model(params)
    init = model.initial_state(params)
    with_tone = np.array(model.generalized_force(init.q, init.v, init.s, init.N, 0.0, init.p, init.l)).ravel()
    silent = kd.preset("paper").updated({**HAMSTRINGS, "muscles.HAM.tone": 0.0})
    p0 = model.parameter_vector(silent)
    without = np.array(model.generalized_force(init.q, init.v, init.s, init.N, 0.0, p0, init.l)).ravel()
    alpha = init.q[2]
    rot = np.array([[math.cos(alpha), -math.sin(alpha)], [math.sin(alpha), math.cos(alpha)]])
    arm = rot @ np.array([0.02, 0.16])
    line = np.array([0.04, -0.25]) - init.q[:2] - arm
    force = 100.0 * line / np.linalg.norm(line)
    expected = np.array([force[0], force[1], arm[0] * force[1] - arm[1] * force[0]])
    assert np.allclose(with_tone - without, expected, rtol=1e-12, atol=1e-12)


def test_a_contraction_keeps_the_energy_balance_with_its_work_in_the_load():
    """Frictionless: kinetic + strain + potential energy less the work of the load and the muscle stays within
    the integrator's error (IDAS at rtol 1e-10) while the muscle does work of order 0.1 J."""
    case = {**HAMSTRINGS, **FRICTIONLESS, "muscles.HAM.peak": 150.0, "muscles.HAM.onset": 0.01,
            "muscles.HAM.duration": 0.08}
    sol = kd.simulate(overrides=case, method="idas", rtol=1e-10, atol=1e-12)
    balance = np.max(np.abs(sol.energy_balance()))
    assert balance < 1e-7 and np.max(np.abs(sol.load_work)) > 1e5 * balance


def test_generalized_alpha_and_idas_agree_on_a_contraction():
    case = {**HAMSTRINGS, "muscles.HAM.shape": "engin", "muscles.HAM.peak": 200.0, "muscles.HAM.onset": 0.03,
            "muscles.HAM.duration": 0.06}
    ours = kd.simulate(overrides=case)
    idas = kd.simulate(overrides=case, method="idas", rtol=1e-10, atol=1e-12)
    assert ours.status.value == idas.status.value == "complete"
    assert np.max(np.abs(ours["flexion_deg"] - idas["flexion_deg"])) < 0.01
    for column in ("contact_force", "force_MC", "force_HAM"):
        assert np.max(np.abs(ours[column] - idas[column])) < 0.01 * np.max(np.abs(idas[column]))


def test_the_muscle_is_in_the_trajectory_file_and_the_parameter_file(tmp_path):
    params = kd.preset("paper").updated({**HAMSTRINGS, "muscles.HAM.tone": 30.0})
    sol = kd.simulate(params, t_end=0.01)
    assert sol.trajectory_columns[-2:] == ["force_HAM", "length_HAM"]
    assert sol.summary()["peak"]["force_HAM"] == {"value": 30.0, "time": 0.0}
    path = tmp_path / "with-muscle.toml"
    params.save(path)
    assert kd.load_parameters(path) == params


@pytest.mark.parametrize("setting,message", [
    (["muscles.HAM.peak=10"], "parameter muscles.HAM.origin = None: missing: a muscle needs muscles.HAM.origin, "
                              "muscles.HAM.insertion"),
    ([*(f"{k}={v}" for k, v in HAMSTRINGS.items()), "muscles.HAM.shape=sawtooth"], "unknown time course"),
    ([*(f"{k}={v}" for k, v in HAMSTRINGS.items()), "muscles.HAM.pull=3"], "unknown key"),
    ([*(f"{k}={v}" for k, v in HAMSTRINGS.items()), "muscles.HAM.tone=-5"], "must be >= 0"),
])
def test_a_bad_muscle_is_one_line_and_exit_2(tmp_path, capsys, setting, message):
    args = [a for s in setting for a in ("--set", s)]
    try:
        code = main(["simulate", "--no-plots", "--out", str(tmp_path / "o"), *args])
    except SystemExit as stop:
        code = int(stop.code or 0)
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err and not (tmp_path / "o").exists()


def test_the_figure_of_the_model_draws_each_muscle_on_its_line(tmp_path):
    """kneedae show draws a muscle from the model's own points (KneeModel.muscle_points), insertion to origin."""
    from matplotlib.lines import Line2D

    params = kd.preset("paper").updated({**HAMSTRINGS, "muscles.HAM.tone": 100.0})
    fig = kd.plot_geometry(params)
    model = kd.get_model(params)
    init = model.initial_state(params)
    insertion, origin = (np.array(x).ravel() for x in model.muscle_points(init.q, init.p))
    dashed = [line for ax in fig.axes for line in ax.get_lines() if isinstance(line, Line2D) and line.get_ls() == "--"
              and np.allclose(line.get_xdata(), [insertion[0], origin[0]])]
    assert dashed and np.allclose(dashed[0].get_ydata(), [insertion[1], origin[1]])
    assert np.allclose(origin, [0.04, -0.25])
    assert np.array(model.muscle_points(init.q, init.p)[0]).shape == (2, 1)
    paper = kd.get_model(kd.preset("paper"))
    assert np.array(paper.muscle_points(init.q, paper.parameter_vector(kd.preset("paper")))[0]).shape == (2, 0)


def test_a_key_of_a_muscle_the_set_does_not_define_says_so(tmp_path, capsys, monkeypatch):
    """kneedae params lists muscles.<name>.*: a fit or a sweep of a muscle not in the set names what to define,
    before any run (a start run could compile, and print so, on a cold cache)."""
    from kneedae.sweep import parse_spec

    def no_run(*args, **kwargs):
        raise AssertionError("the fit ran its start before checking its free keys")

    monkeypatch.setattr(importlib.import_module("kneedae.fitting.fit"), "prepare", no_run)  # the module, not fit()
    targets = "t,force_MC\n0.01,10\n0.02,20\n0.03,30\n0.04,40\n0.05,50\n"
    (tmp_path / "targets.csv").write_text(targets)
    assert main(["fit", str(tmp_path / "targets.csv"), "--free", "muscles.HAM.peak", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no muscle HAM: define [muscles.HAM]" in err and err.count("\n") == 1
    with pytest.raises(kd.SpecError, match=r"no muscle HAM: define \[muscles.HAM\]"):
        parse_spec({"grid": {"muscles.HAM.tone": [10.0, 20.0]}}, tmp_path, source="spec")
