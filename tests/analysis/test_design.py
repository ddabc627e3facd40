"""Designed loads (kneedae design): the information criteria and their gradients, the options' checks, and
the designs themselves: the optimum beats random loads of the same bounds, its peak is IDAS's, and the
information it promises is what a fit to data simulated under it measures."""

import json

import numpy as np
import pytest

import kneedae as kd
from kneedae import cli
from kneedae.design import (
    DesignSpec,
    Evaluator,
    check_spec,
    conform,
    criterion,
    criterion_gradient,
    design,
    limits_met,
    project,
    random_loads,
    table_rows,
)
from kneedae.loads import read_table

COLUMNS = ["force_MC", "force_LC", "force_AC", "force_PC"]
PC = "ligaments.PC.stiffness"


@pytest.mark.parametrize("kind", ["D", "A", "E"])
def test_the_criteria_gradients_are_their_derivatives(kind):
    rng = np.random.default_rng(3)
    J, dJ = rng.normal(size=(30, 3)), rng.normal(size=(30, 3, 4))
    info = J.T @ J
    d_info = np.einsum("ra,rbj->abj", J, dJ)
    d_info = d_info + d_info.transpose(1, 0, 2)
    grad = criterion_gradient(info, d_info, kind)
    h = 1e-6
    for j in range(4):
        Jh = J + h * dJ[:, :, j]
        assert abs((criterion(Jh.T @ Jh, kind) - criterion(info, kind)) / h - grad[j]) < 1e-4 * max(1, abs(grad[j]))
    assert criterion(np.zeros((2, 2)), kind) == -np.inf


def test_random_loads_and_the_projection_keep_the_bounds():
    spec = DesignSpec(knots=5, duration=0.1, peak=60.0)
    u = random_loads(spec, 200, np.random.default_rng(0))
    assert np.max(np.hypot(u[:, :5], u[:, 5:])) <= 1.0
    outside = np.array([1.2, 0.3, 0, 0, 0, 0.9, 0.1, 0, 0, 0])
    inside = project(outside, 5)
    np.testing.assert_allclose(np.hypot(inside[:5], inside[5:])[0], 1.0)
    np.testing.assert_array_equal(inside[1:5], outside[1:5])


RIG = {"max_rate": 2000.0, "zero_ends": True, "direction": (-90.0, 0.0)}


def rig_limits(spec, rows, rel=1e-9):
    """The rig limits measured on a table's rows: each asserted to hold."""
    t, fx, fy = (np.array([r[i] for r in rows]) for i in range(3))
    slack = rel * spec.peak
    assert np.max(np.hypot(fx, fy)) <= spec.peak + slack
    if spec.max_rate is not None:
        assert np.max(np.hypot(np.diff(fx), np.diff(fy)) / np.diff(t)) <= spec.max_rate * (1 + rel)
    if spec.zero_ends:
        assert fx[0] == fy[0] == fx[-1] == fy[-1] == 0.0
    if spec.direction is not None:
        lo, hi = np.radians(spec.direction)
        loaded = np.hypot(fx, fy) > slack
        angle = np.angle((fx + 1j * fy)[loaded] * np.exp(-0.5j * (lo + hi))) + 0.5 * (lo + hi)
        assert np.all(angle >= lo - 1e-9) and np.all(angle <= hi + 1e-9)


@pytest.mark.parametrize("limits", [{"max_rate": 500.0}, {"zero_ends": True}, {"direction": (90.0, 270.0)},
                                    {"direction": (30.0, 30.0)}, RIG])
def test_random_loads_and_the_conforming_keep_the_rig_limits(limits):
    spec = DesignSpec(knots=9, duration=0.1, peak=60.0, **limits)
    rng = np.random.default_rng(4)
    for u in random_loads(spec, 100, rng):
        rig_limits(spec, table_rows(spec, u))
        assert all(limits_met(spec, table_rows(spec, u))["holds"].values())
    for u in rng.uniform(-1.5, 1.5, size=(100, 18)):  # anything, made to keep them
        rig_limits(spec, table_rows(spec, conform(spec, u)))
    sizes = [np.max(np.hypot(u[:9], u[9:])) for u in random_loads(spec, 100, rng)]
    assert max(sizes) > 0.3  # not all near zero


@pytest.mark.parametrize("change, message", [
    ({"max_rate": 0.0}, "max_rate=0: a positive rate"),
    ({"max_rate": float("inf")}, "max_rate=inf"),
    ({"zero_ends": True, "knots": 2}, "zero_ends=True with knots=2: at least 3"),
    ({"direction": (0.0, 190.0)}, "direction=.0, 190.: LO <= HI <= LO \\+ 180"),
    ({"direction": (10.0, 0.0)}, "direction=.10, 0."),
    ({"knots": 1}, "knots=1"),
    ({"knots": 200}, "under 10 steps"),
    ({"duration": 0.3}, "duration=0.3"),
    ({"peak": 0.0}, "peak=0"),
    ({"peak": 2e5}, "peak=200000: a positive force .N. of at most 100000"),
    ({"columns": ["force_XX"]}, "columns='force_XX'"),
    ({"std": {"flexion_deg": 1.0}}, "std='flexion_deg'"),
    ({"identify": ["ligaments.PC.stifness"]}, "did you mean ligaments.PC.stiffness"),
    ({"identify": ["load.peak"]}, "the load is what the design chooses"),
])
def test_bad_options_are_refused_before_any_work(paper, model, change, message):
    spec = DesignSpec(**{"knots": 12, "duration": 0.1, "peak": 60.0, "identify": [PC], "columns": COLUMNS, **change})
    with pytest.raises((kd.OptionError, kd.ParameterError), match=message.replace("(", r"\(")) as err:
        check_spec(paper, model, spec)
    assert "\n" not in str(err.value)


def test_a_bad_design_option_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "d"
    status = cli.main(["design", "--identify", "ligaments.PC.stifness", "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "--identify" in err and not out.exists()


@pytest.mark.parametrize("words, message", [
    (["--max-rate", "-5"], "argument --max-rate: expected a positive finite number"),
    (["--direction-range", "90"], "argument --direction-range: expected LO:HI in degrees"),
    (["--direction-range", "0:200"], "expected LO <= HI <= LO + 180 degrees"),
    (["--direction-range", "a:b"], "expected a number"),
    (["--zero-ends", "--knots", "2"], "--zero-ends with --knots 2"),
])
def test_a_bad_rig_limit_is_one_line_and_exit_2(tmp_path, capsys, words, message):
    out = tmp_path / "d"
    try:
        status = cli.main(["design", "--identify", PC, *words, "--out", str(out)])
    except SystemExit as stop:  # argparse's
        status = stop.code
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert not out.exists()


@pytest.mark.parametrize("words, message", [
    (["--criterion", "A"], "--criterion A: only with --identify"),
    (["--columns", "force_MC"], "--columns force_MC: only with --identify"),
    (["--std", "force_MC=2"], "--std force_MC=2: only with --identify"),
])
def test_an_information_option_on_a_peak_design_is_refused_not_ignored(tmp_path, capsys, words, message):
    out = tmp_path / "d"
    assert cli.main(["design", "--maximise", "force_AC", *words, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert not out.exists()


@pytest.fixture(scope="module")
def rig(tmp_path_factory, paper):
    spec = DesignSpec(knots=12, duration=0.1, peak=60.0, identify=[PC], columns=COLUMNS, starts=2, **RIG)
    out = tmp_path_factory.mktemp("rig")
    lines = []
    doc = design(paper, spec, out, report=lines.append)
    return spec, out, doc, lines


@pytest.mark.slow
def test_a_rig_s_design_keeps_its_limits_and_beats_random_loads_of_them(rig, paper):
    """The designed load.csv keeps the rate, the zero ends and the direction range, and its information beats
    that of random loads of the same limits (the command's 50, and 30 more of another seed)."""
    spec, out, doc, lines = rig
    rows = read_table("load.table", str(out / "load.csv"))
    rig_limits(spec, rows)
    assert all(doc["limits_met"]["holds"].values()) and doc["bounds"]["zero_ends"] is True
    assert doc["bounds"]["max_rate"] == 2000.0 and doc["bounds"]["direction_range_deg"] == [-90.0, 0.0]
    search = doc["random_search"]
    assert search["beaten"] and doc["value"] > search["best"] and search["inside_model"] > 0
    evaluator = Evaluator(paper, spec)
    values = [evaluator.value(u) for u in random_loads(spec, 30, np.random.default_rng(9))]
    assert doc["value"] > max(values)
    assert doc["value"] > doc["value_under_preset"]


@pytest.mark.slow
def test_the_printed_numbers_name_their_quantity_and_what_the_errors_assume(rig):
    _, _, doc, lines = rig
    text = "\n".join(lines)
    starts = next(line for line in lines if line.startswith("starts: "))
    assert "log det of the Fisher information (D, no unit)" in starts
    assert "N/m^2 under the preset's load" in text
    assume = doc["standard_errors_assume"]
    assert "every parameter but ligaments.PC.stiffness known" in assume and "every 1 ms" in assume
    assert f"assuming {assume}" in text
    assert doc["quantity"] == "log det of the Fisher information (D, no unit)"
    assert any(line.startswith("designed load: ") and "(limit 2000)" in line and "ends 0 and 0 N" in line
               for line in lines)


@pytest.fixture(scope="module")
def identified(tmp_path_factory, paper):
    spec = DesignSpec(knots=12, duration=0.1, peak=60.0, identify=[PC], columns=COLUMNS, starts=2)
    out = tmp_path_factory.mktemp("design")
    doc = design(paper, spec, out, report=lambda line: None)
    return spec, out, doc


@pytest.mark.slow
def test_the_identification_design_beats_random_loads(identified, paper):
    spec, out, doc = identified
    assert json.loads((out / "design.json").read_text())["criterion"] == "D"
    rows = read_table("load.table", str(out / "load.csv"))
    assert len(rows) == 12 and max(np.hypot(r[1], r[2]) for r in rows) <= 60.0 * (1 + 1e-12)
    evaluator = Evaluator(paper, spec)
    u = np.array([r[1] for r in rows] + [r[2] for r in rows]) / 60.0
    best = evaluator.value(u)
    assert abs(best - doc["value"]) < 1e-9 * abs(best)
    values = [evaluator.value(v) for v in random_loads(spec, 50, np.random.default_rng(7))]
    assert best > max(values)
    assert doc["value"] > doc["value_under_preset"]


@pytest.mark.slow
def test_the_information_gain_is_measured_by_a_fit(identified, paper):
    """Data simulated under the paper's pulse and under the design, the same noise (1 N) and samples (1 ms),
    fitted for PC's stiffness: the design's 95 % interval is at least 5 times tighter, and each interval's
    half-width is 1.96 of the standard error design.json expected."""
    _, out, doc = identified
    designed = paper.updated({"load.shape": "table", "load.table": str(out / "load.csv")})
    widths = {}
    for name, params in (("preset", paper), ("design", designed)):
        sol = kd.simulate(params)
        rows = np.arange(10, len(sol.t), 10)
        rng = np.random.default_rng(11)
        data = {"t": sol.t[rows], **{c: sol[c][rows] + rng.normal(0.0, 1.0, len(rows)) for c in COLUMNS}}
        result = kd.fit(data, params, free=[PC], noise_std=dict.fromkeys(COLUMNS, 1.0))
        lo, hi = result.intervals[0]
        assert lo < params[PC] < hi  # the truth inside
        widths[name] = hi - lo
        expected = doc["standard_errors"][name][PC]
        assert abs((hi - lo) / (2 * 1.96 * expected) - 1) < 0.1
    assert widths["preset"] / widths["design"] > 5


@pytest.mark.slow
def test_the_worst_load_for_the_acl_is_confirmed_by_idas_and_beats_random_loads(tmp_path, paper):
    spec = DesignSpec(knots=12, duration=0.1, peak=60.0, objective="force_AC", starts=2)
    doc = design(paper, spec, tmp_path, plots=False, report=lambda line: None)
    objective, search = doc["objective"], doc["random_search"]
    assert objective["name"] == "force_AC" and search["loads"] == 1000
    assert objective["value"] > search["best"] and search["beaten"]
    designed = paper.updated({"load.shape": "table", "load.table": str(tmp_path / "load.csv")})
    idas = kd.simulate(designed, method="idas", rtol=1e-10, atol=1e-12)
    assert abs(np.max(idas["force_AC"]) - objective["value"]) <= 1e-6 * objective["value"]
    assert objective["idas_relative_change_from_rtol_1e-9"] < 1e-6
    # The paper's pulse, for scale: the worst load of the same peak pulls the ACL far harder.
    assert objective["value"] > 1.5 * np.max(kd.simulate(paper)["force_AC"])


@pytest.mark.slow
def test_the_designs_march_restarts_at_the_tables_end_jump_as_the_simulation_does(paper):
    """A load that ends away from zero (12 knots of 60 N over 0.1 s, the run 0.2 s): the design's march was built
    on a table of zeros, which declares no jump at its end, so it stepped across the end where the simulation of
    the same load restarts (design.json's march 415.779 N for --maximise force_AC against IDAS's 415.703 N and
    the simulation's 415.695 N). Every table's edge is a restart now: the march agrees with the simulation to
    round-off and with IDAS within 1e-5 at dt = 5e-5 s (measured 415.695 N at dt = 1e-4 s, 1.9e-5 from IDAS)."""
    from kneedae.design import DesignSpec, Evaluator, table_rows

    params = paper.updated({"simulation.dt": 5e-5})
    spec = DesignSpec(knots=12, duration=0.1, peak=float(paper["load.peak"]), objective="force_AC")
    u = np.concatenate([np.full(12, -0.9), np.full(12, 0.4)])
    march = Evaluator(params, spec).value(u)
    load = params.updated({"load.shape": "table", "load.table": table_rows(spec, u)})
    simulated = float(np.max(kd.simulate(load)["force_AC"]))
    truth = float(np.max(kd.simulate(load, method="idas", rtol=1e-10, atol=1e-12)["force_AC"]))
    assert abs(march - simulated) <= 1e-9 * truth
    assert abs(march - truth) <= 1e-5 * truth
