"""The user's view: the parameter catalogue, suggestions for wrong keys, the initial flexion's range, the
results in pandas, a written run read back, and short reprs."""

from __future__ import annotations

import math

import numpy as np
import pytest

import kneedae as kd
from kneedae import cli
from kneedae.catalogue import every_key
from kneedae.errors import ParameterError
from kneedae.model import contact_pose, flexion_range
from kneedae.schema import LIGAMENT, SECTIONS, field_of


@pytest.fixture(scope="module")
def sol():
    return kd.simulate(t_end=0.05)


# --- the catalogue ---------------------------------------------------------------------------------


def test_the_catalogue_lists_every_key_of_the_preset_with_unit_range_and_meaning():
    rows = kd.params()
    keys = [r.key for r in rows]
    assert keys == sorted(set(keys), key=keys.index)  # no key twice
    flat = _flat_keys(kd.preset().data)
    assert set(flat) <= set(keys)
    assert set(keys) == set(every_key())
    for r in rows:
        assert r.meaning and r.unit
        assert r.range or field_of(r.key).kind not in ("number", "vector", "choice"), r.key
    mu = next(r for r in rows if r.key == "friction.mu")
    assert (mu.default, mu.range, mu.unit) == (0.008, "[0, 2]", "1")
    stiffness = next(r for r in rows if r.key == "contact.stiffness")
    assert stiffness.law == "contact.law = compliant"


def _flat_keys(data, prefix=""):
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _flat_keys(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}"


def test_params_selects_by_word_dotted_part_and_shell_pattern():
    assert [r.key for r in kd.params("friction")] == ["friction.mu", "friction.slip_velocity"]
    assert [r.key for r in kd.params("mu")] == ["friction.mu"]
    assert [r.key for r in kd.params("MC.stiff")] == ["ligaments.MC.stiffness"]
    assert [r.key for r in kd.params("ligaments.*.femur")] == [f"ligaments.{m}.femur" for m in ("MC", "LC", "AC", "PC")]
    assert kd.params("no-such-thing") == []
    # A section's name gives its every key, beside the keys of that name (a ligament's patellar end).
    patella = [r.key for r in kd.params("patella")]
    assert {r.key for r in kd.params("patella.")} <= set(patella) and "patella.tendon_length" in patella
    assert "ligaments.MC.patella" in patella and "muscles.quadriceps.origin" not in patella
    assert {"tibia.profile", "tibia.domain", "ligaments.MC.tibia"} <= {r.key for r in kd.params("tibia")}
    assert {"ligaments.initial_strain", "initial.flexion_deg"} <= {r.key for r in kd.params("initial")}
    assert {"contact.law", "initial.tibia_contact", "patella.contact_law"} <= {r.key for r in kd.params("contact")}


def test_kneedae_params_prints_the_table(capsys):
    assert cli.main(["params", "friction"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["key", "default", "unit", "range", "meaning"]
    assert out[1].split()[:4] == ["friction.mu", "0.008", "1", "[0,"]
    assert out[2].split()[:4] == ["friction.slip_velocity", "0.001", "m/s", "[1e-09,"]
    assert cli.main(["params", "fricton.mu"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean friction.mu?" in err


def test_every_number_key_has_a_physical_range():
    for fields in (*SECTIONS.values(), LIGAMENT):
        for f in fields:
            if f.kind in ("number", "vector"):
                assert f.lower is not None and f.upper is not None, f.name


@pytest.mark.parametrize("change,needle", [
    ({"load.peak": 1e308}, "parameter load.peak = 1e+308: must be <= 100000 (range [0, 100000] N)"),
    ({"ligaments.MC.stiffness": 1e300}, "ligaments.MC.stiffness = 1e+300: must be <= 1e+12 (range (0, 1e+12]"),
    ({"initial.flexion_deg": 720}, "initial.flexion_deg = 720.0: must be <= 180 (range [-180, 180] deg)"),
    ({"ligaments.initial_strain": 1e300}, "ligaments.initial_strain = 1e+300: must be <= 0.5 (range [-0.5, 0.5])"),
    ({"body.mass": 1e-320}, "body.mass = 1e-320: must be >= 1 (range [1, 1000] kg)"),
    ({"gravity.vector": [0, -1e6]}, "gravity.vector[1] = -1000000.0: must be >= -100 (range [-100, 100] m/s^2)"),
])
def test_a_value_outside_its_range_is_one_line_naming_key_value_and_range(change, needle):
    with pytest.raises(ParameterError) as info:
        kd.preset().updated(change)
    assert needle in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("options,needle", [
    ({"dt": 1e-12}, "dt = 1e-12: outside its range [1e-08, 0.1] s"),
    ({"compiled": "yes"}, "compiled = 'yes': expected true or false"),
])
def test_solver_options_have_ranges(options, needle):
    with pytest.raises(kd.OptionError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        kd.make_solver("generalized-alpha", **options)


# --- suggestions -----------------------------------------------------------------------------------


@pytest.mark.parametrize("key,suggested", [
    ("friction.muu", "friction.mu"), ("body.mas", "body.mass"), ("ligaments.MC.stifness", "ligaments.MC.stiffness"),
    ("load.peek", "load.peak"),
])
def test_an_unknown_key_gets_the_closest_one(key, suggested, tmp_path):
    with pytest.raises(ParameterError, match=f"unknown key; did you mean {suggested}\\?"):
        kd.load_parameters(None, {key: 1.0})
    section, _, rest = key.partition(".")
    path = tmp_path / "p.toml"
    path.write_text(f"[{section}]\n{rest} = 1.0\n" if section != "ligaments" else
                    f"[ligaments.MC]\n{rest.split('.')[1]} = 1.0\n")
    with pytest.raises(ParameterError, match=f"did you mean {suggested}\\?"):
        kd.load_parameters(path)


def test_a_misspelt_section_and_a_sweep_key_get_suggestions(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[frictoin]\nmu = 0.01\n")
    with pytest.raises(ParameterError, match="unknown section; did you mean friction\\?"):
        kd.load_parameters(path)
    from kneedae.errors import SpecError
    from kneedae.sweep import parse_spec

    with pytest.raises(SpecError, match="unknown parameter key 'friction.muu'; did you mean friction.mu\\?"):
        parse_spec({"grid": {"friction.muu": [0.01, 0.02]}}, tmp_path, source="spec")


def test_a_ligament_not_in_the_set_names_those_that_are_and_how_to_add_one():
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(None, ["ligaments.MCL.stiffness=2e7"])
    text = str(info.value)
    assert "no ligament MCL in the set: the ligaments are MC, LC, AC, PC (did you mean MC?)" in text
    assert ("a new ligament needs ligaments.MCL.stiffness and two of ligaments.MCL.tibia, ligaments.MCL.patella, "
            "ligaments.MCL.femur") in text


def test_presets_are_listed_and_a_wrong_name_names_them():
    assert kd.preset_names() == ["blankevoort", "paper", "patella"]
    with pytest.raises(ParameterError, match="one of blankevoort, paper, patella .*; did you mean paper\\?"):
        kd.preset("Paper")


# --- the initial flexion ---------------------------------------------------------------------------


def test_the_flexion_range_is_where_both_profiles_touch():
    paper = kd.preset()
    spans = flexion_range(paper)
    assert len(spans) == 1
    low, high = spans[0]
    assert -75 < low < -70 and 75 < high < 80  # measured: -72.34 to 77.34 deg
    for inside in (low + 0.02, 30.0, high - 0.02):
        assert contact_pose(paper, inside) is not None
    for outside in (low - 0.02, high + 0.02, 90.0, 180.0, -180.0):
        assert contact_pose(paper, outside) is None


def test_a_flexion_without_contact_says_the_range_before_any_work():
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(None, {"initial.flexion_deg": 90.0})
    assert "initial.flexion_deg must be within -72.33 to 77.33 deg (degrees, not radians)" in str(info.value)


def test_hyperextension_is_reported_in_the_summary():
    sol = kd.simulate(overrides={"initial.flexion_deg": 0.52}, t_end=0.05)  # radians typed as degrees
    hyper = sol.summary()["hyperextension"]
    flex = sol["flexion_deg"]
    assert hyper["min_flexion_deg"] == flex.min() < 0
    assert flex[sol.t < hyper["from"]].min() >= 0 and sol.t[np.argmax(flex < 0)] == hyper["from"]


def test_a_run_that_stays_flexed_has_no_hyperextension(sol):
    assert sol["flexion_deg"].min() > 0 and sol.summary()["hyperextension"] is None


# --- results in Python -----------------------------------------------------------------------------


def test_to_pandas_holds_every_column_with_velocities_and_energies(sol):
    pd = pytest.importorskip("pandas")
    frame = sol.to_pandas()
    assert isinstance(frame, pd.DataFrame) and frame.index.name == "t"
    np.testing.assert_array_equal(frame.index.to_numpy(), sol.t)
    for column in sol.trajectory_columns[1:]:
        np.testing.assert_array_equal(frame[column].to_numpy(), sol[column])
    np.testing.assert_array_equal(frame[["vx0", "vy0", "valpha"]].to_numpy(), sol.v)
    assert list(sol.to_pandas(extra=()).columns) == sol.trajectory_columns[1:]


def test_the_energy_columns_balance(sol):
    e = sol.energies()
    total = e["kinetic_energy"] + e["ligament_energy"] + e["contact_energy"] + e["gravity_energy"]
    work = e["load_work"] + e["friction_work"] + e["damping_work"]
    balance = total - work - total[0]
    np.testing.assert_allclose(balance, e["energy_balance"], atol=1e-15)
    # the load does work of order 0.1 J; the balance holds to the trapezoidal rule's error on the output grid
    assert np.max(np.abs(work)) > 1e-2 and np.max(np.abs(balance)) < 1e-5 * np.max(np.abs(work))
    assert np.all(e["kinetic_energy"] >= 0) and np.all(e["ligament_energy"] >= 0)
    assert np.all(e["contact_energy"] == 0)  # rigid contact stores nothing
    power = sol["load_power"]
    assert e["load_work"][-1] == pytest.approx(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(sol.t)), rel=1e-12)
    # IDAS integrates the works as quadratures: the same columns balance to its tolerance
    idas = kd.simulate(method="idas", t_end=0.05, rtol=1e-10, atol=1e-12).energies()
    drift = idas["kinetic_energy"] + idas["ligament_energy"] + idas["gravity_energy"] - idas["load_work"] \
        - idas["friction_work"] - idas["damping_work"]
    assert np.max(np.abs(drift - drift[0])) < 1e-9 * np.max(np.abs(idas["load_work"]))


def test_a_written_run_reads_back_equal(sol, tmp_path):
    sol.save(tmp_path / "a")
    back = kd.load_run(tmp_path / "a")
    assert back == sol and back is not sol
    from kneedae.outputs import finite

    assert finite({k: v for k, v in back.summary().items() if k != "versions"}) == \
        finite({k: v for k, v in sol.summary().items() if k != "versions"})  # as JSON holds them: NaN as null
    assert np.all(np.isnan(back.v)) and back.column_groups == []
    with pytest.raises(kd.UnknownName, match="unknown output 'vx0'"):  # a run read back without its velocities
        back["vx0"]
    # Every column to_pandas and the CSV hold, by name, as the outputs are: the velocities, the energies.
    assert all(np.array_equal(sol[name], column) for name, column in sol.columns(None).items())
    assert np.array_equal(sol["valpha"], sol.v[:, 2]) and "valpha" not in sol.output_names
    sol.save(tmp_path / "b", extra=("velocities", "energies"))
    full = kd.load_run(tmp_path / "b")
    assert full == sol and np.array_equal(full.v, sol.v)
    assert full.to_pandas().equals(sol.to_pandas())
    changed = kd.simulate(overrides={"friction.mu": 0.02}, t_end=0.05)
    assert changed != sol


def test_an_incomplete_run_reads_back_with_its_termination(tmp_path):
    sol = kd.simulate(overrides={"load.peak": 3000.0}, t_end=0.05, on_failure="return")
    assert not sol.complete
    sol.save(tmp_path)
    back = kd.load_run(tmp_path)
    assert back == sol and back.termination == sol.termination and back.status is sol.status


def test_load_run_of_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="summary.json: not found"):
        kd.load_run(tmp_path)
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "trajectory.csv").write_text("t\n0\n")
    with pytest.raises(ValueError, match="not a run written by kneedae"):
        kd.load_run(tmp_path)


def test_the_reprs_are_short(sol):
    for text in (repr(sol), repr(kd.simulate(overrides={"load.peak": 3000.0}, t_end=0.05, on_failure="return"))):
        assert len(text.splitlines()) <= 10 and len(text) < 1000
    assert repr(sol).startswith("Solution(generalized-alpha, complete, t = 0 .. 0.05 s, 501 rows")
    assert "<table>" in sol._repr_html_() and "peak contact force" in sol._repr_html_()


def test_the_fit_result_repr_is_short():
    from kneedae.fitting.result import FitResult

    n = 9
    result = FitResult.__new__(FitResult)
    result.keys = [f"ligaments.L{i}.stiffness" for i in range(n)]
    result.values, result.start = np.full(n, 2e7), np.full(n, 1.5e7)
    result.std_errors = np.array([1e5] * (n - 1) + [math.nan])
    result.residual_rms, result.status, result.iterations, result.wall_time = {"force_MC": 0.1}, "converged", 7, 1.5
    result.settings = {}
    text = repr(result)
    assert len(text.splitlines()) <= 10 and "and 3 more" in text and "converged" in text
    assert "<caption>" in result._repr_html_()


def test_simulate_columns_writes_velocities_and_energies_that_read_back(tmp_path):
    out = tmp_path / "o"
    assert cli.main(["simulate", "--t-end", "0.02", "--columns", "velocities,energies", "--no-plots",
                     "--out", str(out)]) == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[-11:] == ["vx0", "vy0", "valpha", "kinetic_energy", "ligament_energy", "contact_energy",
                            "gravity_energy", "load_work", "friction_work", "damping_work", "energy_balance"]
    back = kd.load_run(out)
    assert back.column_groups == ["velocities", "energies"]
    total = sum(back[c] for c in ("kinetic_energy", "ligament_energy", "contact_energy", "gravity_energy"))
    work = back["load_work"] + back["friction_work"] + back["damping_work"]
    np.testing.assert_allclose(total - work - total[0], back["energy_balance"], atol=1e-15)
    # generalised-alpha's numerical damping and the trapezoidal works leave a few parts in 1e5 of the work
    assert np.max(np.abs(back["energy_balance"])) < 1e-4 * np.max(np.abs(work))
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["simulate", "--columns", "speeds"])


def test_a_misspelt_target_column_gets_the_closest_one():
    from kneedae.errors import TargetError
    from kneedae.fitting.targets import checked_targets

    with pytest.raises(TargetError, match="unknown column 'force_MCC'; did you mean force_MC\\?"):
        checked_targets({"t": [0.01, 0.02], "force_MCC": [1.0, 2.0]}, kd.get_model(kd.preset()), 0.2)


# --- the Python entry points of the commands -------------------------------------------------------


#: Each command's Python entry point in ``kneedae``.
ENTRY_POINTS = {"simulate": "simulate", "compare": "compare_methods", "study": "run_study", "fit": "fit",
                "show": "plot_geometry", "animate": "animate", "params": "params", "design": "design_load",
                "sweep": "run_sweep", "test": "drawer_test"}


def test_every_command_has_its_python_entry_point_in_the_api_and_on_its_reference_page():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "docs" / "_ext"))
    import kneedae_reference

    assert set(ENTRY_POINTS) == set(cli.COMMANDS)
    page = kneedae_reference.api_page()
    for name in [*ENTRY_POINTS.values(), "write_report", "save_plots", "load_spec", "passive_flexion",
                 "calibrate_laxity"]:
        assert name in kd.__all__ and callable(getattr(kd, name)), name
        assert f".. autofunction:: {name}\n" in page, name
    for name in ("FitResult", "Experiment", "Comparison", "SweepResult", "SweepSpec", "DesignSpec", "ParameterInfo",
                 "DrawerResult", "PassiveResult", "Calibration"):
        assert name in kd.__all__ and isinstance(getattr(kd, name), type), name
        assert f".. autoclass:: {name}\n" in page, name
    assert set(kd.__all__) <= set(dir(kd))


def test_a_submodule_imported_does_not_hide_its_entry_point():
    import kneedae.compare
    import kneedae.design

    assert kd.compare_methods is kneedae.compare.compare and kd.design_load is kneedae.design.design


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_kd_animate_writes_the_animation_of_a_saved_run(sol, tmp_path):
    sol.save(tmp_path / "run")
    path = kd.animate(tmp_path / "run", tmp_path / "run.gif", fps=5, speed=0.05)
    assert path == tmp_path / "run.gif" and path.read_bytes()[:6] == b"GIF89a"


# --- a targets file whose columns are named otherwise ---------------------------------------------


def _renamed_copy(tmp_path):
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv").read_text().splitlines()
    head = text[0].split(",")
    head = ["time", "Fx", *head[2:], "std_Fx"]
    rows = [f"{line},1.0" for line in text[1:]]
    path = tmp_path / "lab.csv"
    path.write_text("\n".join([",".join(head), *rows]) + "\n")
    return path


def test_a_targets_file_is_read_with_its_own_column_names(tmp_path):
    from pathlib import Path

    from kneedae.errors import TargetError

    path = _renamed_copy(tmp_path)
    mine = kd.read_targets(path, {"time": "t", "Fx": "force_MC"})
    theirs = kd.read_targets(Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv")
    assert mine.columns == theirs.columns == ["force_MC", "force_LC", "force_AC", "force_PC"]
    np.testing.assert_array_equal(mine.t, theirs.t)
    np.testing.assert_array_equal(mine.values, theirs.values)
    assert np.all(mine.std[:, 0] == 1.0) and np.all(np.isnan(mine.std[:, 1:]))  # std_Fx followed Fx
    with pytest.raises(TargetError, match="no column 'Fy' to read as 'force_LC'"):
        kd.read_targets(path, {"time": "t", "Fy": "force_LC"})
    with pytest.raises(TargetError, match="no column 't'"):
        kd.read_targets(path)


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_fit_and_the_command_line_take_the_column_names(tmp_path, capsys):
    path = _renamed_copy(tmp_path)
    options = {"free": ["ligaments.MC.stiffness"], "t_range": (0, 0.03), "what_would_help": False}
    named = kd.fit(str(path), column_names={"time": "t", "Fx": "force_MC"}, **options)
    plain = kd.fit(kd.read_targets(path, {"time": "t", "Fx": "force_MC"}), **options)
    assert named.values == plain.values and named.status == "converged"
    code = cli.main(["fit", str(path), "--column", "time=t", "--column", "Fx=force_MC", "--free",
                     "ligaments.MC.stiffness", "--t-range", "0,0.03", "--no-plots", "--out", str(tmp_path / "f")])
    assert code == 0 and "ligaments.MC.stiffness" in capsys.readouterr().out
    assert cli.main(["fit", str(path), "--free", "ligaments.MC.stiffness", "--out", str(tmp_path / "g")]) == 2
    assert "no column 't'" in capsys.readouterr().err


def test_the_stiffness_in_the_literatures_units_is_the_slope_of_each_law():
    from kneedae.catalogue import literature_stiffness

    for row, name in zip(literature_stiffness(), ("MC", "LC", "AC", "PC")):
        k = kd.preset()[f"ligaments.{name}.stiffness"]
        stretch = row.reference_length * row.strain
        assert row.per_mm == pytest.approx(2 * k * stretch / 1000, rel=1e-9)  # F = K (L - l)^2
        assert row.per_strain == pytest.approx(2 * k * stretch * row.reference_length, rel=1e-9)
        assert row.force == pytest.approx(k * stretch**2, rel=1e-9)
    blank = kd.preset("blankevoort")
    for row in literature_stiffness(blank):  # the toe region at 2 %: k e / e_t per unit strain
        k, e_t = blank[f"ligaments.{row.name}.stiffness"], blank[f"ligaments.{row.name}.transition_strain"]
        assert row.per_strain == pytest.approx(k * row.strain / e_t, rel=1e-9)


def test_the_catalogue_of_stiffness_adds_the_literatures_units(capsys):
    from kneedae import cli

    assert cli.main(["params", "stiffness"]) == 0
    out = capsys.readouterr().out
    assert "N/mm" in out and "kN/strain" in out and "\nMC       quadratic" in out
    assert cli.main(["params", "friction"]) == 0
    assert "N/mm" not in capsys.readouterr().out


def test_an_unknown_name_is_a_key_error_said_in_words_with_the_closest_name():
    """sol["force_ACL"], params["friction.muu"]: a KeyError still (a mapping's), and a kneedae error whose one line
    names the closest name; an absent optional key says so; it pickles (a sweep's worker sends it back)."""
    import pickle

    sol = kd.simulate(t_end=0.01)
    params = kd.preset()
    for ask, text in ((lambda: sol["force_ACL"], "unknown output 'force_ACL'; did you mean force_AC?"),
                      (lambda: sol.evaluate(0.005, "flexion"), "unknown output 'flexion'; did you mean flexion_deg?"),
                      (lambda: params["friction.muu"], "parameter key 'friction.muu'; did you mean friction.mu?"),
                      (lambda: params["initial.flexion_rate"], "is not in this set: it is optional and absent")):
        with pytest.raises(KeyError) as info:
            ask()
        assert isinstance(info.value, kd.KneedaeError) and text in str(info.value) and "\n" not in str(info.value)
        assert str(pickle.loads(pickle.dumps(info.value))) == str(info.value)
    assert "friction.mu" in params and "friction.muu" not in params
    with pytest.raises(kd.OptionError, match="times must lie within the run"):
        sol.evaluate(0.5)


def test_a_run_read_back_has_its_energies_only_where_they_were_written(tmp_path):
    sol = kd.simulate(t_end=0.02)
    sol.save(tmp_path / "plain")
    sol.save(tmp_path / "full", ["energies"])
    with pytest.raises(kd.OptionError, match="no energy columns: it was read back from a trajectory.csv"):
        kd.load_run(tmp_path / "plain").energy_balance()
    with pytest.raises(kd.OptionError, match="no energy columns"):
        kd.load_run(tmp_path / "plain").energies()
    np.testing.assert_allclose(kd.load_run(tmp_path / "full").energy_balance(), sol.energy_balance(), atol=1e-12)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_files_written_from_python_make_their_folder_and_refuse_what_is_no_path(tmp_path):
    sol = kd.simulate(t_end=0.01)
    sol.plot("motion", tmp_path / "new" / "motion.png")
    kd.preset().save(tmp_path / "also" / "new" / "p.toml")
    assert (tmp_path / "new" / "motion.png").read_bytes()[:4] == b"\x89PNG"
    assert kd.load_parameters(tmp_path / "also" / "new" / "p.toml") == kd.preset()
    with pytest.raises(kd.OptionError, match="out_dir = '': expected a folder"):
        sol.save("")
    with pytest.raises(kd.ParameterError, match="not a folder"):
        kd.preset().save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["also", "new"]  # nothing written by the refusals


def test_what_is_not_a_key_pattern_or_a_folder_is_refused_in_words():
    with pytest.raises(kd.OptionError, match="pattern = None: expected"):
        kd.params(None)
    with pytest.raises(kd.OptionError, match="folder = None: expected the path of a folder"):
        kd.load_run(None)


@pytest.mark.parametrize("call, error, text", [
    (lambda: kd.drawer_test(None), kd.ParameterError, "params = None: expected a parameter set"),
    (lambda: kd.passive_flexion("paper"), kd.ParameterError, "params = 'paper': expected a parameter set"),
    (lambda: kd.plot_geometry("paper"), kd.ParameterError, "params = 'paper': expected a parameter set"),
    (lambda: kd.compare_methods(None), kd.ParameterError, "params = None: expected a parameter set"),
    (lambda: kd.compare_methods(kd.preset(), steps="1e-4"), kd.OptionError, "expected sequences of numbers"),
    (lambda: kd.fit(None), kd.TargetError, "targets = None: expected the path of a CSV file"),
    (lambda: kd.Cache(max_models="2"), kd.OptionError, "max_models = '2': must be a whole number"),
])
def test_an_entry_point_given_the_wrong_kind_of_thing_says_so(call, error, text):
    with pytest.raises(error, match=text):
        call()


def test_a_message_names_an_option_as_its_caller_spells_it():
    from kneedae.errors import on_the_command_line, option

    assert option("dt", "5e-05") == "dt=5e-05" and option("zero_ends", True) == "zero_ends=True"
    with on_the_command_line():
        assert option("dt", "5e-05") == "--dt 5e-05" and option("max_rate", 3) == "--max-rate 3"
        assert option("zero_ends", True) == "--zero-ends" and option("path", "'a.x'", flag="--out") == "--out 'a.x'"
        with pytest.raises(ZeroDivisionError), on_the_command_line():
            raise ZeroDivisionError
        assert option("dt") == "--dt"  # an inner hold ends without ending the outer one
    assert option("dt") == "dt"


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_message_names_no_flag_the_running_command_lacks(tmp_path):
    """A command names the options it has as flags, and others as Python takes them: a run's step is ``--dt`` in
    ``kneedae simulate`` and ``--set simulation.dt=`` in the commands that have ``--set`` but no ``--dt``; advice
    leaves out a way the command does not offer (error-controlled steps in ``kneedae study``)."""
    from kneedae.errors import either, on_the_command_line, option, step_option

    with on_the_command_line(flags=["--dt", "--rtol", "--set"]):
        assert step_option("5e-05") == "--dt 5e-05" and option("rtol", "1e-05") == "--rtol 1e-05"
    with on_the_command_line(flags=["--set", "--out"]):
        assert step_option("5e-05") == "--set simulation.dt=5e-05" and step_option() == "--set simulation.dt"
        assert option("rtol", "1e-05") == "rtol=1e-05" and option("path", "'a'", flag="--out") == "--out 'a'"
    with on_the_command_line(flags=["--out"]):
        assert step_option("5e-05") == "simulation.dt=5e-05"
        assert either((True, "a"), (False, "b"), (True, "c")) == "a or c" and either((False, "a")) == "a"
    assert either((True, "a"), (True, "b"), (True, "c")) == "a, b or c"
    from kneedae.errors import method_option, other_methods

    fit_flags = {"--method": ["generalized-alpha", "hht", "newmark"], "--set": None, "--rtol": None}
    with on_the_command_line(flags=fit_flags):  # kneedae fit's --method takes the one-step methods only
        assert method_option("idas") == "method='idas' from Python" and method_option("hht") == "--method hht"
        assert either(*other_methods("generalized-alpha", "idas")) == "a damped method (--method generalized-alpha)"
    assert either(*other_methods("generalized-alpha", "idas")) == ("a damped method (method='generalized-alpha') or "
                                                                  "method='idas'")
    # A study's runs at too coarse a step are suspect, and their advice is a flag the study takes.
    code = cli.main(["study", "friction", "--set", "simulation.dt=2e-3", "--out", str(tmp_path / "study")])
    import re

    advice = " ".join(line.split("rerun with ")[1] for line in
                      (tmp_path / "study" / "friction_traces.csv").read_text().splitlines() if "rerun with " in line)
    flags = {o for a in cli._chosen(cli.build_parser(), cli.build_parser().parse_args(["study", "friction"]))._actions
             for o in a.option_strings}
    assert code == 0 and "--set simulation.dt=0.0014 " in advice and "rtol" not in advice, advice
    assert set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", advice)) <= flags, advice
    assert "method='generalized-alpha' from Python" in advice and " or idas" not in advice, advice  # its Newmark run


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_librarys_messages_name_no_flag_but_through_option():
    """A flag (``--dt``) in a string of the library outside the command line is a message Python users would read
    with the command line's words: every one goes through ``errors.option`` (its ``flag=`` spelling) instead.
    Docstrings, comments, a command quoted whole (``kneedae simulate --out DIR``) and the flag ``errors.offered`` asks
    about are not messages of a call;
    ``errors.py``, which spells them for the command that runs (``option``, ``step_option``), is their owner."""
    import ast
    import re
    from pathlib import Path

    flag = re.compile(r"(?<![\w-])--[a-z][a-z-]*")
    found = []
    for path in sorted((Path(kd.__file__).parent).rglob("*.py")):
        if "cli" in path.relative_to(Path(kd.__file__).parent).parts or path.name == "errors.py":
            continue
        tree = ast.parse(path.read_text())
        spelled = {id(c) for node in ast.walk(tree) if isinstance(node, ast.Call) for k in node.keywords
                   if k.arg in ("flag", "flag_value") for c in ast.walk(k.value)}
        spelled |= {id(a) for node in ast.walk(tree) if isinstance(node, ast.Call)  # offered("--rtol"): a question
                    and getattr(node.func, "id", None) == "offered" for a in node.args}
        docs = {id(node.body[0].value) for node in ast.walk(tree)
                if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                and node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
        not_messages = spelled | docs
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in not_messages:
                text = node.value
                if flag.search(text) and "kneedae " not in text and "studies/" not in text:
                    found.append(f"{path.name}:{node.lineno}: {text.strip()[:60]}")
    assert not found, found


def test_a_preset_s_name_given_as_a_file_says_how_to_use_the_preset(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(kd.ParameterError, match=r"'patella' is a preset: a parameter file that says preset = "
                                                r"\"patella\", or kd.preset\('patella'\)$"):
        kd.simulate("patella")
    assert cli.main(["simulate", "--config", "patella", "--out", "o"]) == 2
    assert capsys.readouterr().err.endswith("'patella' is a preset: a parameter file that says preset = "
                                            "\"patella\"\n")
