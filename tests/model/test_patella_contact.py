"""Each contact pair with its own law (docs/model.md#the-patella): a compliant tibiofemoral contact with the patella,
whose start places the patella at the pressed tibia, and a compliant patellofemoral contact (``patella.contact_law``),
whose start presses the patella into the trochlea by its own law; the bad keys of a patellofemoral law refused in one
line."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.errors import ParameterError
from kneedae.model import KneeModel
from kneedae.parameters import preset

PATELLA = preset("patella")
PF_COMPLIANT = {"patella.contact_law": "compliant", "patella.contact_stiffness": 5.83e7}
PF_FOUNDATION = {"patella.contact_law": "elastic-foundation", "patella.contact_modulus": 5e6,
                 "patella.contact_poisson": 0.45, "patella.contact_thickness": 0.006, "patella.contact_width": 0.04}


def _start(params):
    model = kd.get_model(params)
    state = model.initial_state(params)
    return model, state, dict(zip(model.output_names, state.y))


@pytest.mark.slow
@pytest.mark.parametrize("law", ["compliant", "elastic-foundation"])
def test_a_compliant_tibiofemoral_start_holds_the_gap_still_with_the_patella_placed_at_the_pressed_tibia(law):
    """Measured (compliant): delta_0 = 0.193 mm, N(0) = 156.66 N against the rigid 156.95 N."""
    params = PATELLA.updated({"contact.law": law})
    model, state, y = _start(params)
    rigid = _start(PATELLA)[1]
    assert model.sizes == rigid_sizes()
    assert 0 < y["penetration"] < 1e-3
    # The pressed pose: the tibia moved along the normal from the touching one, alpha kept.
    assert state.q[2] == rigid.q[2]
    # Every constraint holds, the tendon at its length, and the contact law gives N at the start.
    assert np.max(np.abs(np.array(model.constraints(state.q, state.s, state.p)))) < 1e-12
    assert y["tendon_length"] == pytest.approx(params["patella.tendon_length"], abs=1e-14)
    assert np.max(np.abs(np.array(model.force_law(state.q, state.v, state.s, state.N, state.p)))) < 1e-9
    # The gap does not accelerate at rest: M d2(delta)/dt2 = 0 to round-off against the contact force.
    gap = float(model.rest_gap_acceleration(state.q, state.s, state.p, state.l))
    assert abs(gap) < 1e-9 * state.N[0]
    # The patella placed at rest in equilibrium at the pressed tibia: its placement's Newton, started from the
    # state, stays at the state's pose, its rows holding (their forces are the static ones, not the index-1 N).
    _placed_at(model, params, state)
    # The ligaments' reference lengths are taken at the pressed pose: their strains there are the given 2 %.
    lengths = np.array(model.ligament_lengths(state.q, state.p)).ravel()
    assert np.allclose(lengths / state.l - 1, params["ligaments.initial_strain"], rtol=1e-12)
    # The pressed tibia carries about the rigid start's force (the penetration barely moves the pose).
    assert state.N[0] == pytest.approx(rigid.N[0], rel=0.01)


def _placed_at(model, params, state):
    solve, rows = model.patella_placement()
    par = np.r_[state.q[:3], state.s[:2], state.p, model.rule_inputs(params)]
    w = np.array(solve(np.r_[state.q[3:6], state.s[2:4], state.N[1:]], par)).ravel()
    assert np.max(np.abs(w[0:5] - np.r_[state.q[3:6], state.s[2:4]])) < 1e-12
    assert np.max(np.abs(np.array(rows(w, par)))) < 1e-9


def rigid_sizes():
    return kd.get_model(PATELLA).sizes


@pytest.mark.slow
@pytest.mark.parametrize("case", ["compliant", "elastic-foundation"])
def test_a_compliant_patellofemoral_start_presses_the_patella_in_by_its_own_law(case):
    """Measured (compliant, k = 5.83e7 N/m^1.5): delta_p = 0.110 mm, Np(0) = 67.09 N against the rigid 67.27 N."""
    params = PATELLA.updated(PF_COMPLIANT if case == "compliant" else PF_FOUNDATION)
    model, state, y = _start(params)
    assert model.sizes == rigid_sizes()  # Np stays a multiplier's place: its row is the law, not a constraint
    assert model.structure.patellofemoral_compliant and not model.structure.tibiofemoral_compliant
    delta = y["pf_penetration"]
    assert 0 < delta < 1e-3 and y["pf_penetration_rate"] == 0
    if case == "compliant":  # N = k delta^1.5, the tibiofemoral contact's law with the patella's numbers
        assert y["pf_contact_force"] == pytest.approx(5.83e7 * delta**1.5, rel=1e-12)
    assert np.max(np.abs(np.array(model.constraints(state.q, state.s, state.p)))) < 1e-12
    assert np.max(np.abs(np.array(model.force_law(state.q, state.v, state.s, state.N, state.p)))) < 1e-9
    _placed_at(model, params, state)
    assert y["pf_contact_force"] == pytest.approx(_start(PATELLA)[2]["pf_contact_force"], rel=0.01)
    names = [e.name for e in model.events]
    assert "pf-lift-off" not in names and {"pf-contact-loss", "pf-re-contact"} <= set(names)
    assert not next(e for e in model.events if e.name == "pf-contact-loss").terminal


def test_the_elastic_foundation_sees_both_convex_profiles():
    """The relative curvature of the trochlea's groove and the patella's ridge, from the parts' own points, against
    the profiles' polynomials: -(h'' / (1 + h'^2)^1.5 + g'' / (1 + g'^2)^1.5) at the contact's abscissae."""
    from kneedae import contact

    params = PATELLA.updated(PF_FOUNDATION)
    model, state, y = _start(params)
    ut, up = state.s[2], state.s[3]
    poly = np.polynomial.polynomial
    h, g = params["patella.trochlea"], params["patella.surface"]

    def kappa(c, u):
        return poly.polyval(u, poly.polyder(c, 2)) / (1 + poly.polyval(u, poly.polyder(c)) ** 2) ** 1.5

    curvature = -(kappa(h, ut) + kappa(g, up))
    assert curvature > 0
    k = float(contact.foundation_stiffness(5e6, 0.45, 0.006, 0.04, curvature))
    assert y["pf_contact_force"] == pytest.approx(k * y["pf_penetration"] ** 1.5, rel=1e-10)


@pytest.mark.parametrize("change,key", [
    ({"patella.contact_law": "compliant"}, "patella.contact_stiffness"),
    ({"patella.contact_law": "elastic-foundation", "patella.contact_modulus": 5e6}, "patella.contact_poisson"),
    ({**PF_FOUNDATION, "patella.contact_width": None}, "patella.contact_width"),
    ({**PF_COMPLIANT, "patella.contact_stiffness": -1.0}, "patella.contact_stiffness"),
    ({**PF_COMPLIANT, "patella.contact_exponent": 5.0}, "patella.contact_exponent"),
    ({**PF_FOUNDATION, "patella.contact_poisson": 0.5}, "patella.contact_poisson"),
    ({"patella.contact_law": "hertz"}, "patella.contact_law"),
])
def test_a_patellofemoral_law_with_a_missing_or_bad_key_is_refused_in_one_line_naming_it(change, key):
    data = PATELLA.data
    for k, v in change.items():
        name = k.split(".")[1]
        if v is None:
            data["patella"].pop(name, None)
        else:
            data["patella"][name] = v
    with pytest.raises(ParameterError) as err:
        kd.Parameters(data)
    assert err.value.key == key and "\n" not in str(err.value), str(err.value)


def test_a_compliant_patellofemoral_law_fills_its_damping_and_exponent_as_the_tibiofemoral_contact_does():
    params = PATELLA.updated(PF_COMPLIANT)
    assert params["patella.contact_exponent"] == params["contact.exponent"] == 1.5
    assert params["patella.contact_restitution"] == 1.0 and params["patella.contact_impact_velocity"] == 1.0
    keys = KneeModel(params).parameter_keys
    assert [k for k in keys if k.startswith("patella.contact_")] == [
        "patella.contact_stiffness", "patella.contact_exponent", "patella.contact_restitution",
        "patella.contact_impact_velocity"]


def test_the_rigid_patella_keeps_its_parameter_vector():
    """Under the default ``patella.contact_law = "rigid"`` no patellofemoral law key enters the model."""
    assert PATELLA["patella.contact_law"] == "rigid"
    assert not any(k.startswith("patella.contact_") for k in kd.get_model(PATELLA).parameter_keys)


def test_a_fit_with_the_patella_and_a_compliant_contact_is_refused_in_one_line():
    from kneedae.fitting.experiments import Experiment, prepare

    params = PATELLA.updated(PF_COMPLIANT)
    with pytest.raises(ParameterError, match=r"patella\.contact_law.*rigid contact") as err:
        prepare(Experiment({"t": [0.01], "contact_force": [100.0]}), params, 0, "generalized-alpha", None, None)
    assert "\n" not in str(err.value)
