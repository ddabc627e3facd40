"""Parameter sets: the contract of keys and defaults, validation, overrides, round trips."""

import math

import numpy as np
import pytest

import kneedae as kd
from kneedae.parameters import ParameterError


def test_paper_preset_has_model_md_defaults(paper):
    assert paper["femur.profile"] == [0.04014, -0.247621, -6.889185, -270.4456, -8589.942]
    assert paper["femur.domain"] == [-0.05, 0.045]
    assert paper["tibia.profile"] == [0.213373, -0.0456051, 1.073446]
    assert paper["tibia.domain"] == [-0.03, 0.03]
    assert paper.ligament_names == ["MC", "LC", "AC", "PC"]
    assert paper["ligaments.LC.tibia"] == [0.025, 0.178]
    assert paper["ligaments.PC.stiffness"] == 3.5e7
    assert paper["ligaments.initial_strain"] == 0.02
    assert paper["body.mass"] == 70.0 and paper["body.leg_mass_fraction"] == 0.0465
    assert paper["load.shape"] == "engin" and paper["load.peak"] == 60.0 and paper["load.direction"] == [-1.0, 0.0]
    assert paper["friction.mu"] == 0.008 and paper["friction.slip_velocity"] == 1e-3
    assert paper["gravity.vector"] == [0.0, 0.0]
    assert paper["initial.flexion_deg"] == 30.0 and paper["simulation.dt"] == 1e-4


def test_toml_round_trip(paper, tmp_path):
    changed = paper.updated({"friction.mu": 0.02, "ligaments.MC.reference_length": 0.0675})
    path = tmp_path / "p.toml"
    changed.save(path)
    assert kd.load_parameters(path) == changed


def test_user_file_merges_onto_preset(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[friction]\nmu = 0.02\n[ligaments.MC]\nstiffness = 2e7\n")
    params = kd.load_parameters(path)
    assert params["friction.mu"] == 0.02
    assert params["ligaments.MC.stiffness"] == 2e7
    assert params["ligaments.MC.tibia"] == [0.008, 0.163]
    assert params["body.mass"] == 70.0


def test_any_number_of_ligaments(paper, tmp_path):
    path = tmp_path / "three.toml"
    data = paper.data
    del data["ligaments"]["PC"]
    text = kd.Parameters(data).to_toml()
    path.write_text(text)
    three = kd.load_parameters(path)
    assert three.ligament_names == ["MC", "LC", "AC"]
    five = paper.updated({"ligaments.OBL.stiffness": 1e7, "ligaments.OBL.tibia": [0.0, 0.17],
                          "ligaments.OBL.femur": [0.0, 0.015]})
    assert five.ligament_names == ["MC", "LC", "AC", "PC", "OBL"]


def test_overrides_parse_toml_values(paper):
    params = kd.load_parameters(None, ["friction.mu=0.02", "load.shape=half-sine", "gravity.vector=[0, -9.81]"])
    assert params["friction.mu"] == 0.02
    assert params["load.shape"] == "half-sine"
    assert params["gravity.vector"] == [0.0, -9.81]


BAD = [
    ("nope.key", "1", "nope", "unknown"),
    ("friction.coefficient", "0.1", "friction.coefficient", "unknown key"),
    ("ligaments.MC.stifness", "1e7", "ligaments.MC.stifness", "unknown key"),
    ("body.mass", '"heavy"', "body.mass", "expected a number"),
    ("body.mass", "true", "body.mass", "expected a number"),
    ("body.mass", "nan", "body.mass", "must be finite"),
    ("load.peak", "inf", "load.peak", "must be finite"),
    ("body.mass", "0", "body.mass", "must be >= 1 (range [1, 1000] kg)"),
    ("body.tibia_length", "-0.4", "body.tibia_length", "must be >= 0.05 (range [0.05, 1] m)"),
    ("ligaments.AC.stiffness", "-3e7", "ligaments.AC.stiffness", "must be positive"),
    ("ligaments.AC.reference_length", "0", "ligaments.AC.reference_length", "must be positive"),
    ("load.duration", "0", "load.duration", "must be positive"),
    ("simulation.dt", "-1e-4", "simulation.dt", "must be >= 1e-08 (range [1e-08, 0.1] s)"),
    ("friction.mu", "-0.01", "friction.mu", "must be >= 0"),
    ("femur.domain", "[0.05, -0.05]", "femur.domain", "empty domain"),
    ("tibia.domain", "[0.01, 0.01]", "tibia.domain", "empty domain"),
    ("ligaments.MC.tibia", "[0.01]", "ligaments.MC.tibia", "expected 2 numbers"),
    ("load.shape", "square", "load.shape", "unknown load shape"),
    ("ligaments.XY.stiffness", "1e7", "ligaments.XY.tibia", "missing"),
]


@pytest.mark.parametrize("key,value,named,reason", BAD)
def test_bad_override_names_key_and_value(paper, key, value, named, reason):
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(None, [f"{key}={value}"])
    message = str(info.value)
    assert named in message and reason in message
    assert "\n" not in message


@pytest.mark.parametrize("key,value,named,reason", BAD)
def test_bad_file_names_key_and_value(paper, tmp_path, key, value, named, reason):
    section, _, rest = key.rpartition(".")
    path = tmp_path / "bad.toml"
    literal = value if value[0] in '[-0123456789"' or value in ("nan", "inf", "true") else f'"{value}"'
    path.write_text(f"[{section}]\n{rest} = {literal}\n")
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(path)
    assert named in str(info.value) and reason in str(info.value)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ParameterError, match="cannot read"):
        kd.load_parameters(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[friction\nmu = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        kd.load_parameters(broken)


def test_initial_pose_without_contact_fails_at_load(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[initial]\nflexion_deg = 80.0\n")
    with pytest.raises(ParameterError, match=r"initial.flexion_deg = 80.0: no contact point"):
        kd.load_parameters(path)
    with pytest.raises(ParameterError, match=r"initial.tibia_contact = 0.05: outside"):
        kd.load_parameters(None, ["initial.tibia_contact=0.05"])


@pytest.mark.parametrize("change,named", [
    ({"simulation.dt": 0.05, "simulation.t_end": 0.04}, "larger than simulation.t_end"),
    ({"simulation.dt": 0.02}, "too coarse for the pulse"),
    ({"load.direction": [0.0, 0.0]}, "non-zero"),
])
def test_cross_checks(paper, change, named):
    with pytest.raises(ParameterError, match=named):
        paper.updated(change)


def test_initial_pose_without_contact_is_a_parameter_error(paper):
    model = kd.get_model(paper)
    for key, value in [("initial.flexion_deg", 80.0), ("initial.tibia_contact", 0.05)]:
        with pytest.raises(ParameterError) as info:
            model.initial_pose(paper.updated({key: value}))
        assert key in str(info.value) and repr(value) in str(info.value)
    assert math.isfinite(model.initial_pose(paper)[0][0])


def test_the_documented_parameter_block_is_the_preset(paper):
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "parameter-files.md").read_text()
    block = text.split("```toml", 1)[1].split("```", 1)[0]
    from kneedae.parameters import Parameters, tomllib

    assert Parameters(tomllib.loads(block)) == paper


# --- input that must be refused in one line, before any work --------------------------------------

HUGE = [
    ("body.mass=1" + "0" * 400, "'<integer of 401 digits>': does not fit a floating-point number"),
    ("body.mass=1" + "0" * 100_000, "'<integer of 100001 digits>': does not fit a floating-point number"),
    ("body.mass=1" + "0" * 5000 + ".0", "'<number of 5003 characters>': does not fit a floating-point number"),
    ("body.mass=1e400", "'1e400': does not fit a floating-point number"),
    ("load.direction=[-1e999, 0]", "load.direction[0] = '-1e999': does not fit a floating-point number"),
]


@pytest.mark.parametrize("assignment,message", HUGE)
def test_numbers_that_do_not_fit_a_float(assignment, message):
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(None, [assignment])
    assert message in str(info.value) and "\n" not in str(info.value) and len(str(info.value)) < 200


def test_numbers_that_do_not_fit_a_float_in_a_file(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[body]\nmass = 1" + "0" * 5000 + ".0\n")
    with pytest.raises(ParameterError, match=r"body.mass = '<number of 5003 characters>': does not fit"):
        kd.load_parameters(path)
    path.write_text("[body]\nmass = 1" + "0" * 100_000 + "\n")  # over Python's 4300 digits of an int
    with pytest.raises(ParameterError, match=r"p.toml: an integer of thousands of digits, which does not fit"):
        kd.load_parameters(path)
    path.write_text("[body]\nmass = inf\n")  # written as infinity: said as it is
    with pytest.raises(ParameterError, match=r"body.mass = inf: must be finite"):
        kd.load_parameters(path)


def test_a_value_with_a_line_break_is_refused():
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(None, ["body.mass=70\nfriction.mu=5"])
    assert str(info.value) == (r"parameter body.mass = '70\nfriction.mu=5': a value is one line: it contains a line "
                               "break")


def test_a_key_with_a_line_break_or_of_any_length_is_one_short_line():
    for key in ("body.mass\nx", "nope." + "k" * 100_000):
        with pytest.raises(ParameterError) as info:
            kd.load_parameters(None, [f"{key}=1"])
        assert "\n" not in str(info.value) and len(str(info.value)) < 250 and "unknown" in str(info.value)


@pytest.mark.parametrize("name", ["paper.toml/x", "pa\x00per", "../presets/paper", "p" * 65, ""])
def test_preset_names_are_plain_words(tmp_path, name):
    path = tmp_path / "p.toml"
    path.write_text(f"preset = {_toml_string(name)}\n")
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(path)
    assert "parameter preset = " in str(info.value)
    assert "no such preset: a preset is one of blankevoort, paper" in str(info.value)
    with pytest.raises(ParameterError, match="no such preset"):
        kd.preset(name)


def _toml_string(text):
    return '"' + "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in text) + '"'


def test_file_size_limit(tmp_path):
    from kneedae.parameters import MAX_FILE_BYTES

    path = tmp_path / "big.toml"
    path.write_text("# " + "x" * MAX_FILE_BYTES + "\n")
    with pytest.raises(ParameterError) as info:
        kd.load_parameters(path)
    assert str(info.value) == f"file {path}: larger than 1 MiB, the limit of a parameter file"


@pytest.mark.skipif(not __import__("os").path.exists("/dev/zero"), reason="no /dev/zero")
def test_a_device_is_refused_before_it_is_read():
    with pytest.raises(ParameterError, match="file /dev/zero: is a device, not a regular file"):
        kd.load_parameters("/dev/zero")


def test_ligament_names_have_a_length_limit(paper):
    name = "L" * 65
    with pytest.raises(ParameterError, match="a ligament name has at most 64 characters") as info:
        paper.updated({f"ligaments.{name}.stiffness": 1e7, f"ligaments.{name}.tibia": [0.0, 0.17],
                       f"ligaments.{name}.femur": [0.0, 0.015]})
    assert len(str(info.value)) < 300


def test_profile_degree_limit(paper):
    with pytest.raises(ParameterError, match=r"femur.profile = '<14 numbers>': expected at most 13 numbers"):
        paper.updated({"femur.profile": [0.0] * 14})


@pytest.mark.parametrize("change,key,needle", [
    ({"simulation.dt": 1e-8}, "simulation.dt = 1e-08", "is 2e+07 steps, more than the limit of 10,000,000 "
                                                       "(they would need about 11.6 GiB of memory)"),
    ({"simulation.t_end": 2000.0}, "simulation.t_end = 2000.0", "is 2e+07 steps"),
])
def test_step_count_limit(paper, change, key, needle):
    with pytest.raises(ParameterError) as info:
        paper.updated(change)
    assert f"parameter {key}: t_end / dt = " in str(info.value) and needle in str(info.value)


def test_step_count_limit_of_the_api(paper):
    with pytest.raises(kd.OptionError, match="is 2e\\+07 steps, more than the limit"):
        kd.simulate(paper, dt=1e-8)
    with pytest.raises(kd.OptionError, match=r"dt = 1e-10: outside its range \[1e-08, 0.1\] s"):
        kd.simulate(paper, dt=1e-10)
    with pytest.raises(kd.OptionError, match="more steps than a float counts"):
        kd.simulate(paper, t_end=1e308)
    with pytest.raises(kd.OptionError, match="t_end = nan: expected a positive finite number"):
        kd.simulate(paper, t_end=float("nan"))
    for value in (True, "0.1"):  # a count or a word is not a time
        with pytest.raises(kd.OptionError, match="expected a positive"):
            kd.simulate(paper, t_end=value)
        with pytest.raises(kd.OptionError, match="expected a positive"):
            kd.simulate(paper, dt=value)


@pytest.mark.parametrize("change,key,quantity", [
    ({"body.leg_mass_fraction": 1e-320}, "body.leg_mass_fraction = 1e-320",
     "mass body.mass * body.leg_mass_fraction = 7e-319 kg is below"),
    ({"body.leg_mass_fraction": 1e-200}, "body.leg_mass_fraction = 1e-200", "mass"),
    ({"body.gyration_ratio": 1e-100}, "body.gyration_ratio = 1e-100", "moment of inertia"),
])
def test_a_degenerate_leg_is_refused(paper, change, key, quantity):
    with pytest.raises(ParameterError) as info:
        paper.updated(change)
    assert str(info.value).startswith(f"parameter {key}: the leg's {quantity}")
    assert "square" in str(info.value)


def test_the_smallest_accepted_leg_still_has_a_finite_initial_state(paper, model):
    state = model.initial_state(paper.updated({"body.leg_mass_fraction": 1e-150}))
    assert np.all(np.isfinite(state.a)) and np.isfinite(state.N)


@pytest.mark.parametrize("change,key", [
    ({"tibia.profile": [1e308, 1e308, 1e308]}, "tibia.profile[0]"),
    ({"femur.profile": [0.04, 0.0, -1e308, 1e308]}, "femur.profile[2]"),
])
def test_profiles_whose_initial_pose_would_overflow_are_out_of_range(paper, change, key, recwarn):
    with pytest.raises(ParameterError) as info:
        paper.updated(change)
    assert str(info.value).startswith(f"parameter {key} = ") and "(range [-1e+10, 1e+10]" in str(info.value)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]  # no numpy warnings on stderr


def test_every_law_the_catalogue_names_is_chosen_by_a_key_that_takes_it():
    """``kneedae params``: a key's "when K = LAW" names a key K of the presets whose values include LAW."""
    from kneedae.catalogue import params
    from kneedae.schema import field_of

    checked = 0
    for info in params():
        if not info.law or "<name>" in info.law:
            continue
        key, _, laws = info.law.partition(" = ")
        selector = field_of(key)
        assert selector is not None, info
        assert set(laws.split(" | ")) <= set(selector.choices or ()), (info.key, info.law, selector.choices)
        checked += 1
    assert checked > 10 and any(i.key == "load.table" and i.law == "load.shape = table" for i in params())


def test_numpy_numbers_and_arrays_are_values_like_any_other(tmp_path):
    """A loop over np.arange, a pandas cell, an array for a vector: the number it is, kept as Python's, so the set
    saves and digests as one typed in; a container that is not one of overrides is refused in words."""
    import numpy as np

    from kneedae.provenance import parameters_digest

    typed = kd.load_parameters(overrides={"body.mass": 50, "gravity.vector": [0.0, -9.81]})
    for mass, gravity in ((np.int64(50), np.array([0.0, -9.81])), (np.float32(50.0), [np.float64(0.0), -9.81])):
        params = kd.load_parameters(overrides={"body.mass": mass, "gravity.vector": gravity})
        assert type(params["body.mass"]) is float and params["body.mass"] == 50.0
        assert parameters_digest(params.data) == parameters_digest(typed.data)
        params.save(tmp_path / "p.toml")
        assert kd.load_parameters(tmp_path / "p.toml")["gravity.vector"] == [0.0, -9.81]
    assert kd.load_parameters(overrides=[("friction.mu", 0.02)])["friction.mu"] == 0.02  # (KEY, VALUE) pairs
    with pytest.raises(kd.ParameterError, match="overrides = 'friction.mu=0.02': expected a mapping"):
        kd.load_parameters(overrides="friction.mu=0.02")
    with pytest.raises(kd.ParameterError, match="changes = None: expected a mapping"):
        kd.preset().updated(None)
    assert kd.simulate(dt=np.float32(2e-4), t_end=np.float64(0.01)).status is kd.Status.COMPLETE


def test_a_table_given_for_a_table_changes_only_its_keys():
    params = kd.load_parameters(overrides={"friction": {"mu": 0.02}, "ligaments.MC": {"stiffness": 2e7}})
    paper = kd.preset()
    assert params["friction.mu"] == 0.02 and params["friction.slip_velocity"] == paper["friction.slip_velocity"]
    assert params["ligaments.MC.stiffness"] == 2e7 and params["ligaments.MC.femur"] == paper["ligaments.MC.femur"]
    with pytest.raises(kd.ParameterError, match="friction.muu = 0.02: unknown key; did you mean friction.mu"):
        kd.load_parameters(overrides={"friction": {"muu": 0.02}})


def test_a_section_given_a_value_names_its_keys_and_a_name_in_another_case_is_suggested():
    with pytest.raises(kd.ParameterError, match=r"^parameter friction = 0.02: missing or not a table \(its keys: "
                                                r"friction.mu, friction.slip_velocity\)$"):
        kd.preset().updated({"friction": 0.02})
    with pytest.raises(kd.ParameterError, match=r"no ligament mc in the set: the ligaments are MC, LC, AC, PC \(did "
                                                r"you mean MC\?\)"):
        kd.preset().updated({"ligaments.mc.stiffness": 1e7})
    from kneedae.schema import did_you_mean

    assert did_you_mean("friction.MU", ["friction.mu", "friction.slip_velocity"]) == "; did you mean friction.mu?"
    assert did_you_mean("friction.mu", ["friction.mu"]) == ""  # the name itself is no suggestion
