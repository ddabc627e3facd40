"""The patella as a third body (docs/model.md#the-patella): its parameters, its unknowns and its initial state,
from the model's own Functions (the runs are in tests/solvers/test_patella_runs.py)."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.errors import ParameterError
from kneedae.model import KneeModel, Sizes
from kneedae.parameters import preset


@pytest.fixture(scope="module")
def patella():
    params = preset("patella")
    return params, KneeModel(params)


def test_the_patella_adds_its_pose_its_contact_and_its_tendon_to_the_unknowns(patella):
    params, model = patella
    assert model.sizes == Sizes(q=6, s=4, N=3)
    linear = params.updated({"patella.tendon_law": "linear"})
    assert KneeModel(linear).sizes == Sizes(q=6, s=4, N=2)
    assert KneeModel(preset("paper")).sizes == Sizes()
    # Rows: the equations of motion (q) and the constraints (s + N), as many as the unknowns of a step.
    assert model.constraints.size1_out(0) == model.sizes.s + model.sizes.N


def test_the_initial_state_holds_every_constraint_and_the_tendon_at_its_length(patella):
    params, model = patella
    init = model.initial_state(params)
    C = np.array(model.constraints(init.q, init.s, init.p)).ravel()
    assert np.max(np.abs(C)) < 1e-12
    y = dict(zip(model.output_names, init.y))
    assert y["tendon_length"] == pytest.approx(params["patella.tendon_length"], rel=1e-12)
    assert y["flexion_deg"] == pytest.approx(params["initial.flexion_deg"], abs=1e-12)
    # The tibia where the two-body model puts it: the patella does not move its initial pose.
    two_body = KneeModel(preset("paper")).initial_state(preset("paper"))
    assert np.array_equal(init.q[:3], two_body.q) and np.array_equal(init.s[:2], two_body.s)
    # Both contacts in compression, the tendon in tension, every event indicator positive.
    assert np.all(init.N > 0) and np.all(init.g > 0)
    assert len(init.g) == len(model.events)


def test_the_initial_accelerations_solve_the_equations_of_motion_with_the_constraints(patella):
    params, model = patella
    init = model.initial_state(params)
    mass = np.array(model.mass(init.p)).ravel()
    Q = np.array(model.generalized_force(init.q, init.v, init.s, init.N, 0.0, init.p, init.l)).ravel()
    assert np.allclose(mass * init.a, Q, rtol=0, atol=1e-9 * np.max(np.abs(Q)))
    _, C_ddot = model.constraint_rates(init.q, init.s, init.v, init.w, init.a, init.b, init.p)
    assert np.max(np.abs(np.array(C_ddot))) < 1e-9


def test_the_patella_sits_where_the_quasi_static_extension_puts_it(patella):
    """At rest the dynamic start places the patella by the same parts as the static curve; the tibia there is the
    paper's start, not the static equilibrium, so the two agree to the tibia's offset (a few tenths of a degree)."""
    params, model = patella
    y = dict(zip(model.output_names, model.initial_state(params).y))
    static = kd.patella.extension_curve(quadriceps_force=params["muscles.quadriceps.tone"], lower=29.0, upper=31.0)
    at30 = next(p.values for p in static.points if p.flexion_deg == 30.0)
    assert y["patellar_flexion_deg"] == pytest.approx(at30["patellar_flexion_deg"], abs=0.5)
    assert y["tendon_ratio"] == pytest.approx(at30["ratio"], abs=0.02)
    assert y["moment_arm_mm"] == pytest.approx(at30["moment_arm_mm"], abs=0.5)


def test_a_muscle_on_the_patella_needs_the_patella():
    with pytest.raises(ParameterError, match=r"muscles\.Q\.body.*needs a \[patella\] table"):
        kd.load_parameters(overrides={"muscles.Q.origin": [0.0, -0.15], "muscles.Q.insertion": [0.0, 0.0],
                                      "muscles.Q.body": "patella"})


def test_a_misspelt_patella_key_names_the_right_one():
    with pytest.raises(ParameterError, match=r"did you mean patella\.tendon_length"):
        preset("patella").updated({"patella.tendon_lenght": 0.05})


def test_the_paper_presets_keep_their_parameter_vectors():
    for name in ("paper", "blankevoort"):
        keys = KneeModel(preset(name)).parameter_keys
        assert not any(k.startswith("patella.") for k in keys)


def test_the_patella_preset_rests_from_5_2_to_72_6_deg_and_a_changed_patella_is_named_where_it_cannot():
    """The range the refusal quotes (and docs/patellofemoral.md): the preset's patella has a pose at rest inside
    it and none just outside; a set whose patella differs from the preset's is told in what."""
    preset = kd.preset("patella")

    def rests(flexion: float, changes: dict | None = None) -> bool:
        params = preset.updated({"initial.flexion_deg": flexion, **(changes or {})})
        try:
            kd.get_model(params).initial_state(params)
        except kd.ParameterError as err:
            assert err.key == "initial.flexion_deg"
            return False
        return True

    assert rests(5.25) and rests(72.55) and not rests(5.15) and not rests(72.65)
    with pytest.raises(kd.ParameterError, match=r"differs from the patella preset's \(which rests from 5.2 to "
                                                r"72.6 deg\) in patella.tendon_length = 0.09$"):
        changed = preset.updated({"patella.tendon_length": 0.09})
        kd.get_model(changed).initial_state(changed)
    with pytest.raises(kd.ParameterError, match=r"in muscles.quadriceps.tone = 0$"):
        changed = preset.updated({"muscles.quadriceps.tone": 0.0})
        kd.get_model(changed).initial_state(changed)


def test_a_partial_patella_table_names_every_key_it_lacks_at_once(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[patella]\nmass = 0.1\n")
    with pytest.raises(kd.ParameterError, match=r"^parameter patella.inertia = None: missing, as are patella.trochlea, "
                                                r"patella.trochlea_origin, patella.trochlea_angle and \d+ more; "
                                                r'preset = "patella" gives the whole table$'):
        kd.load_parameters(path)
