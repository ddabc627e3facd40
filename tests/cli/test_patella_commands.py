"""Every command on the patella preset (and its linear tendon): fit, sweep, Sobol, compare, design, study and the
static tests, each working on the three-body set or on its two-body part, as it says."""

from __future__ import annotations

import csv
import json
import math
from importlib import resources

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.fitting import sample
from kneedae.parameters import apply_overrides

PATELLA = 'preset = "patella"\n'
LINEAR = PATELLA + '[patella]\ntendon_law = "linear"\n'
PATELLA_FORCES = ("pf_contact_force", "tendon_force")


def _write(tmp_path, text, name="patella.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.slow
def test_fit_recovers_the_tendons_stiffness_from_the_patellas_forces(tmp_path, monkeypatch, capsys):
    """Targets of the linear tendon at 25000 N per unit strain (0.05 N of noise, known), fitted from 23500: the fit
    gives 25000 back within three standard errors and 0.2 %."""
    truth = apply_overrides(kd.preset("patella"), {"patella.tendon_law": "linear", "simulation.t_end": 0.05,
                                                   "patella.tendon_stiffness": 25000.0})
    times = np.arange(1, 51) * 1e-3
    values = sample(kd.simulate(truth), times, list(PATELLA_FORCES))
    values += 0.05 * np.random.default_rng(3).standard_normal(values.shape)
    lines = ["t," + ",".join(f"{c},std_{c}" for c in PATELLA_FORCES)]
    lines += [f"{t!r}," + ",".join(f"{v!r},0.05" for v in row) for t, row in zip(times.tolist(), values.tolist())]
    (tmp_path / "targets.csv").write_text("\n".join(lines) + "\n")
    monkeypatch.chdir(tmp_path)
    config = _write(tmp_path, LINEAR)
    code = main(["fit", "targets.csv", "--config", str(config), "--set", "simulation.t_end=0.05",
                 "--set", "patella.tendon_stiffness=23500.0", "--free", "patella.tendon_stiffness", "--no-plots",
                 "--out", "fit"])
    assert code == 0, capsys.readouterr().err
    fitted = json.loads((tmp_path / "fit" / "fit.json").read_text())["free"]["patella.tendon_stiffness"]
    assert abs(fitted["value"] - 25000.0) <= 3 * fitted["std_error"]
    assert abs(fitted["value"] / 25000.0 - 1) < 2e-3
    assert "patella.tendon_stiffness" in capsys.readouterr().out


def test_a_sweeps_patella_columns_follow_the_swept_keys(tmp_path, capsys):
    """cases.csv has the patella's peaks: the tendon's force grows with its length (the tibia pulled further), the
    quadriceps' peak is its tone, the patellofemoral force grows with it."""
    spec = _write(tmp_path, 'base = "patella"\nset = { "simulation.t_end" = 0.03 }\n[grid]\n'
                            '"patella.tendon_length" = [0.046, 0.0469, 0.048]\n'
                            '"muscles.quadriceps.tone" = [80.0, 120.0]\n', "spec.toml")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]) == 0
    table = _rows(tmp_path / "out" / "cases.csv")
    assert len(table) == 6 and all(r["status"] == "complete" for r in table)
    for name in ("peak_force_quadriceps", "peak_pf_contact_force", "peak_tendon_force", "t_peak_tendon_force"):
        assert name in table[0]
    for tone in ("80.0", "120.0"):
        mine = [r for r in table if r["muscles.quadriceps.tone"] == tone]
        tendon = [float(r["peak_tendon_force"]) for r in mine]
        assert [float(r["patella.tendon_length"]) for r in mine] == [0.046, 0.0469, 0.048]
        assert tendon[0] < tendon[1] < tendon[2]
        assert all(float(r["peak_force_quadriceps"]) == float(tone) for r in mine)
    low, high = ([float(r["peak_pf_contact_force"]) for r in table if r["muscles.quadriceps.tone"] == t]
                 for t in ("80.0", "120.0"))
    assert all(h > 1.3 * lo for lo, h in zip(low, high))


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_sobol_indices_of_the_patellas_outputs(tmp_path, capsys):
    """Sobol indices over the quadriceps' tone and the tendon's stiffness (linear tendon): every patella metric has
    its rows, the trajectory's tendon force its indices in time, and the quadriceps' peak (its tone) owes nothing to
    the tendon's stiffness."""
    spec = _write(tmp_path, 'base = "patella"\nset = { "simulation.t_end" = 0.02, "patella.tendon_law" = "linear" }\n'
                            '[sample]\ndesign = "sobol"\nn = 8\nseed = 1\n'
                            '"patella.tendon_stiffness" = { dist = "uniform", lower = 15000.0, upper = 25000.0 }\n'
                            '"muscles.quadriceps.tone" = { dist = "uniform", lower = 80.0, upper = 120.0 }\n'
                            '[sobol]\noutputs = ["tendon_force"]\n', "sobol.toml")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet", "--no-plots"]) == 0
    rows = _rows(tmp_path / "out" / "sobol.csv")
    metrics = {r["metric"] for r in rows}
    assert {"peak_pf_contact_force", "peak_tendon_force", "peak_force_quadriceps"} <= metrics
    quadriceps = {r["key"]: r for r in rows if r["metric"] == "peak_force_quadriceps"}
    assert float(quadriceps["patella.tendon_stiffness"]["ST"]) == 0.0
    assert float(quadriceps["muscles.quadriceps.tone"]["ST"]) > 0.5
    assert {r["output"] for r in _rows(tmp_path / "out" / "sobol_time.csv")} == {"tendon_force"}


@pytest.mark.slow
@pytest.mark.parametrize("config", [PATELLA, LINEAR], ids=["inextensible", "linear"])
def test_compare_measures_the_patellas_forces(tmp_path, monkeypatch, capsys, config):
    """compare.csv and the table have the patellofemoral and tendon forces' errors, which fall with the step; the
    linear tendon's reference (IDAS at rtol 1e-12) runs."""
    monkeypatch.chdir(tmp_path)
    code = main(["compare", "--config", str(_write(tmp_path, config)), "--t-end", "0.02", "--methods", "newmark",
                 "--steps", "2e-4,1e-4", "--out", "cmp"])
    out = capsys.readouterr().out
    assert code == 0
    rows = _rows(tmp_path / "cmp" / "compare.csv")
    assert list(rows[0])[-2:] == ["max_pf_contact_force_error_N", "max_tendon_force_error_N"]
    for column in ("max_pf_contact_force_error_N", "max_tendon_force_error_N"):
        coarse, fine = (float(r[column]) for r in rows)
        assert 0 < fine < coarse < 1.0
    assert all(float(r["max_force_error_N"]) >= float(r["max_tendon_force_error_N"]) for r in rows)
    assert "PF N" in out.splitlines()[0] and "tendon N" in out.splitlines()[0]
    assert "patellofemoral force" in out and "tendon force" in out


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_compare_of_the_paper_keeps_its_columns(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["compare", "--t-end", "0.01", "--methods", "newmark", "--steps", "2e-4,1e-4", "--out", "cmp"]) == 0
    header = (tmp_path / "cmp" / "compare.csv").read_text().splitlines()[0]
    assert header == ("method,setting,wall_s,steps,max_flexion_error_deg,max_force_error_N,max_constraint_residual,"
                      "energy_drift_J,max_contact_force_error_N,max_ligament_force_error_N,period_2h_amplitude_N,"
                      "max_velocity_drift")
    assert "PF N" not in capsys.readouterr().out


@pytest.mark.slow
def test_design_identifies_the_tendons_stiffness(tmp_path, monkeypatch, capsys):
    """A load designed to determine the linear tendon's stiffness from its force: design.json has the patella's key
    and column, and the design narrows the expected standard error."""
    monkeypatch.chdir(tmp_path)
    code = main(["design", "--config", str(_write(tmp_path, LINEAR)), "--set", "simulation.t_end=0.03",
                 "--identify", "patella.tendon_stiffness", "--columns", "tendon_force", "--knots", "3",
                 "--duration", "0.02", "--starts", "1", "--no-plots", "--out", "design"])
    assert code == 0, capsys.readouterr().err
    design = json.loads((tmp_path / "design" / "design.json").read_text())
    text = json.dumps(design)
    assert "patella.tendon_stiffness" in text and "tendon_force" in text
    assert "patella.tendon_stiffness: expected standard error" in capsys.readouterr().out


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_friction_study_runs_on_the_patella_set(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["study", "friction", "--config", str(_write(tmp_path, PATELLA)), "--out", "study"]) == 0
    traces = _rows(tmp_path / "study" / "friction_traces.csv")
    assert traces and "force_MC" in "".join(traces[0])


def test_the_drawer_test_holds_the_sets_two_body_part(tmp_path, monkeypatch, capsys):
    """The drawer test of the patella preset is the paper's (its two-body part is the paper's knee), and says what
    it left out, on stderr and in the summary."""
    monkeypatch.chdir(tmp_path)
    args = ["test", "drawer", "--flexion", "20", "--steps", "10", "--no-plots"]
    assert main([*args, "--config", str(_write(tmp_path, PATELLA)), "--out", "patella"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[patella] table and muscles.quadriceps are left out" in err
    assert main([*args, "--out", "paper"]) == 0
    assert (tmp_path / "patella" / "drawer.csv").read_text() == (tmp_path / "paper" / "drawer.csv").read_text()
    summary = json.loads((tmp_path / "patella" / "summary.json").read_text())
    assert summary["not_in_a_static_test"] == ["patella", "muscles.quadriceps"] and summary["knee"] == "intact"
    assert summary["parameters"]["patella"]["tendon_law"] == "inextensible"  # the set it was given


def test_passive_flexion_and_calibrate_on_the_patella_set(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    config = str(_write(tmp_path, PATELLA))
    assert main(["test", "passive-flexion", "--range", "20:40", "--step", "5", "--config", config, "--no-plots",
                 "--out", "passive"]) == 0
    flexions = [float(r["flexion_deg"]) for r in _rows(tmp_path / "passive" / "passive_flexion.csv")]
    assert {20.0, 25.0, 30.0, 35.0, 40.0} <= set(flexions)
    data = tmp_path / "laxity.csv"
    shipped = _rows(resources.files("kneedae.clinical") / "markolf.csv")
    keep = [r for r in shipped if float(r["flexion_deg"]) == 20.0]
    with open(data, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(shipped[0]))
        writer.writeheader()
        writer.writerows(keep)
    assert main(["test", "calibrate", "--config", config, "--data", str(data), "--steps", "5", "--out", "cal"]) == 0
    calibrated = kd.load_parameters(tmp_path / "cal" / "calibrated.toml")
    assert calibrated.has_patella and calibrated.muscle_names == ["quadriceps"]  # the whole set, calibrated
    assert calibrated["ligaments.MC.stiffness"] != kd.preset("patella")["ligaments.MC.stiffness"]


def test_extension_takes_the_sets_patella(tmp_path, monkeypatch, capsys):
    """A set's [patella] geometry and tendon law are the extension test's: a longer tendon changes the ratio, which
    the lenhart2015 geometry of a set without a patella does not have."""
    monkeypatch.chdir(tmp_path)
    longer = _write(tmp_path, LINEAR + "tendon_length = 0.05\n", "longer.toml")
    args = ["test", "extension", "--range", "30:40", "--step", "10", "--no-plots"]
    assert main([*args, "--config", str(longer), "--out", "longer"]) == 0
    assert "tendon linear" in capsys.readouterr().out
    assert main([*args, "--out", "paper"]) == 0
    mine, theirs = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("longer", "paper"))
    assert mine["geometry"]["tendon_length"] == 0.05 and mine["tendon_law"] == "linear"
    assert theirs["geometry"]["tendon_length"] != 0.05 and theirs["tendon_law"] == "inextensible"
    ratio = [float(r["ratio"]) for d in ("longer", "paper") for r in _rows(tmp_path / d / "extension.csv")][::2]
    assert not math.isclose(ratio[0], ratio[1], rel_tol=1e-3)
    assert main([*args, "--config", str(longer), "--tendon", "inextensible", "--out", "override"]) == 0
    assert json.loads((tmp_path / "override" / "summary.json").read_text())["tendon_law"] == "inextensible"


def test_a_static_model_of_a_three_body_set_is_refused_in_one_line():
    from kneedae.clinical.static import StaticModel, tibiofemoral

    params = kd.preset("patella")
    with pytest.raises(kd.ParameterError, match=r"^parameter patella = '\[patella\]': a static test holds the tibia"):
        StaticModel(kd.get_model(params), params)
    part = tibiofemoral(params)
    assert not part.has_patella and part.muscle_names == [] and part.data == kd.preset("paper").data


@pytest.mark.parametrize("command", [["simulate", "--no-plots"], ["test", "extension", "--no-plots"]])
@pytest.mark.parametrize("length", [0.001, 0.3])
def test_a_tendon_no_patella_pose_fits_is_named_in_one_line(tmp_path, monkeypatch, capfd, command, length):
    """A tendon shorter or longer than any patella on the trochlea allows: the one line names
    patella.tendon_length (not the flexion), exit 2, nothing from CasADi's evaluations on stderr, nothing written."""
    monkeypatch.chdir(tmp_path)
    config = _write(tmp_path, PATELLA)
    code = main([*command, "--config", str(config), "--set", f"patella.tendon_length={length}", "--out", "o"])
    err = capfd.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(f"kneedae: error: parameter patella.tendon_length = {length}: ") and "mm from" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_tendon_reach_bounds_every_patella_on_the_trochlea():
    """The poles of 50,000 patellae touching the trochlea at random abscissae and turns lie within the reach and
    come within 2 % of its span to both its ends; the preset's tendon lies within it."""
    from kneedae.patella.geometry import from_parameters
    from kneedae.patella.parts import parts

    params = kd.preset("patella")
    geo = from_parameters(params)
    pf, g = parts(geo), geo.vector()
    domains = np.r_[geo.trochlea.domain, geo.patella.domain]
    q = kd.get_model(params).initial_pose(params)[0][:3]  # the tibia at rest at the preset's flexion
    lo, hi = pf.tendon_reach(q, g, domains)
    rng, n = np.random.default_rng(3), 50_000
    ut, up = rng.uniform(*geo.trochlea.domain, n), rng.uniform(*geo.patella.domain, n)
    beta = rng.uniform(-math.pi, math.pi, n)
    rt = np.array(pf.trochlea_geometry.map(n)(ut, g)[0])
    rpc = np.array(pf.patella_geometry.map(n)(np.vstack([0 * beta, 0 * beta, beta]), up, g)[0])  # patella at 0
    pole, tub, _ = pf.tendon.map(n)(q, np.vstack([rt - rpc, beta]), g)  # the patella moved to touch at rt
    distances = np.linalg.norm(np.array(pole) - np.array(tub), axis=0)
    assert lo - 1e-12 <= min(distances) and max(distances) <= hi + 1e-12
    assert min(distances) <= lo + 0.02 * (hi - lo) and max(distances) >= hi - 0.02 * (hi - lo)
    assert lo < params["patella.tendon_length"] < hi


def test_a_patella_key_on_a_set_without_one_says_so(tmp_path, capsys):
    assert main(["simulate", "--set", "patella.tendon_length=0.04", "--no-plots", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no [patella] table" in err and 'preset = "patella"' in err
