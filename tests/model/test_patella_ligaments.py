"""Ligaments between any two bodies (docs/model.md#ligaments): a femur-patella and a patella-tibia ligament beside
the patella preset's four, checked against their law at the lengths computed here from the poses in the trajectory,
the energy balance, IDAS, and the refusals of ends that do not make a ligament.

The test ligaments are illustrative, not measured: ``SPF`` a band from the patella's superior pole (patella frame,
beside the quadriceps' insertion) to the femur's anterior surface 18.5 mm proximal of the trochlea's upper end (fixed
frame), at the stiffness of the paper's collaterals; ``PT2`` a second patellotibial line from the patella's distal
border to the tibia 12.5 mm posterior of the tuberosity, under the Blankevoort law with a reference force of 20 N.
"""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.errors import ParameterError
from kneedae.model import KneeModel
from kneedae.parameters import preset

PATELLA = preset("patella")
SPF_FEMUR, SPF_PATELLA, SPF_K = [-0.020, -0.015], [0.0, -0.016], 1.5e7
SPF = {"ligaments.SPF.stiffness": SPF_K, "ligaments.SPF.femur": SPF_FEMUR, "ligaments.SPF.patella": SPF_PATELLA}
PT2_PATELLA, PT2_TIBIA, PT2_K, PT2_FORCE = [-0.002, 0.012], [0.020, 0.190], 2000.0, 20.0
PT2 = {"ligaments.PT2.stiffness": PT2_K, "ligaments.PT2.patella": PT2_PATELLA, "ligaments.PT2.tibia": PT2_TIBIA,
       "ligaments.PT2.law": "blankevoort", "ligaments.PT2.reference_force": PT2_FORCE,
       "ligaments.PT2.damping": 0.0}
WITH_SPF = PATELLA.updated(SPF)


def _rotate(angle, rho):
    """``rho`` (2,) turned by each of ``angle`` (n,): (n, 2)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * rho[0] - s * rho[1], s * rho[0] + c * rho[1]])


def _spf_length(sol):
    patella = np.column_stack([sol["xp"], sol["yp"]]) + _rotate(sol["beta"], SPF_PATELLA)
    return np.linalg.norm(np.asarray(SPF_FEMUR) - patella, axis=1)


def _pt2_length(sol):
    patella = np.column_stack([sol["xp"], sol["yp"]]) + _rotate(sol["beta"], PT2_PATELLA)
    tibia = np.column_stack([sol["x0"], sol["y0"]]) + _rotate(sol["alpha"], PT2_TIBIA)
    return np.linalg.norm(patella - tibia, axis=1)


def _blankevoort(k, transition, strain):
    toe, linear = k * np.clip(strain, 0, None) ** 2 / (2 * transition), k * (strain - transition / 2)
    return np.where(strain >= transition, linear, np.where(strain > 0, toe, 0.0))


# --- refusals -------------------------------------------------------------------------------------------------


def test_an_end_on_the_patella_needs_the_patella():
    with pytest.raises(ParameterError, match=r"^parameter ligaments\.SPF\.patella = \[0\.0, -0\.016\]: an end on "
                                             r"the patella needs a \[patella\] table"):
        preset("paper").updated(SPF)


def test_a_ligament_with_three_ends_is_refused_naming_the_third():
    with pytest.raises(ParameterError, match=r"^parameter ligaments\.MC\.patella = .*: a ligament joins two "
                                             r"bodies: ligaments\.MC\.tibia and ligaments\.MC\.femur are given too$"):
        PATELLA.updated({"ligaments.MC.patella": SPF_PATELLA})


def test_a_ligament_with_one_end_is_refused_naming_it():
    with pytest.raises(ParameterError, match=r"^parameter ligaments\.SPF\.femur = .*: the ligament's only end: a "
                                             r"ligament joins two bodies, give ligaments\.SPF\.tibia or "
                                             r"ligaments\.SPF\.patella too$"):
        PATELLA.updated({"ligaments.SPF.stiffness": SPF_K, "ligaments.SPF.femur": SPF_FEMUR})


def test_the_paper_sets_keep_their_structure_and_vector():
    for name in ("paper", "blankevoort", "patella"):
        model = kd.get_model(preset(name))
        assert model.structure.ligament_ends == ()  # every ligament from the tibia to the femur
        assert not any(k.endswith((".patella[0]", ".patella[1]")) for k in model.parameter_keys)
    model = KneeModel(WITH_SPF)
    assert model.structure.ends[-1] == ("patella", "femur")
    own = ["ligaments.SPF.stiffness", "ligaments.SPF.femur[0]", "ligaments.SPF.femur[1]", "ligaments.SPF.patella[0]",
           "ligaments.SPF.patella[1]"]
    assert [k for k in model.parameter_keys if k.startswith("ligaments.SPF.")] == own
    assert [k for k in model.parameter_keys if k not in own] == kd.get_model(PATELLA).parameter_keys


# --- the initial state ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def both():
    params = PATELLA.updated({**SPF, **PT2})
    model = KneeModel(params)
    return params, model, model.initial_state(params)


def test_the_start_places_the_patella_at_rest_with_its_ligaments_at_their_reference(both):
    """The patella's placement reads the ligaments on it at their reference lengths at the pose it solves for: SPF
    at the initial strain 2 %, PT2 at its reference force 20 N; its rows hold there, and every constraint."""
    params, model, state = both
    y = dict(zip(model.output_names, state.y))
    assert y["strain_SPF"] == pytest.approx(params["ligaments.initial_strain"], abs=1e-14)
    assert y["force_SPF"] == pytest.approx(SPF_K * (y["length_SPF"] * 0.02 / 1.02) ** 2, rel=1e-12)
    assert y["force_PT2"] == pytest.approx(PT2_FORCE, rel=1e-12)
    assert np.max(np.abs(np.array(model.constraints(state.q, state.s, state.p)))) < 1e-12
    solve, rows = model.patella_placement()
    par = np.r_[state.q[:3], state.s[:2], state.p, model.rule_inputs(params)]
    w = np.array(solve(np.r_[state.q[3:6], state.s[2:4], state.N[1:]], par)).ravel()
    assert np.max(np.abs(w[0:5] - np.r_[state.q[3:6], state.s[2:4]])) < 1e-12
    assert np.max(np.abs(np.array(rows(w, par)))) < 1e-9
    # The tibia where the two-body model puts it.
    two_body = kd.get_model(preset("paper")).initial_state(preset("paper"))
    assert np.array_equal(state.q[:3], two_body.q)


def test_each_ligament_acts_on_the_bodies_it_joins_as_the_gradient_of_its_energy(both):
    """Q's change when a ligament's stiffness doubles is the force of that ligament alone: on the patella only for
    SPF, on the tibia and the patella for PT2, opposite and equal, each moment the insertion's arm across it; and it
    is minus the gradient of the ligament's strain energy in the pose (a conservative force, its energy balanced)."""
    params, model, state = both
    q, s, N, p, l = state.q, state.s, state.N, state.p, state.l  # noqa: E741
    v = np.zeros(model.sizes.q)
    y = dict(zip(model.output_names, state.y))
    for name, ends in (("SPF", ("patella", "femur")), ("PT2", ("tibia", "patella"))):
        doubled = p.copy()
        doubled[model.parameter_keys.index(f"ligaments.{name}.stiffness")] *= 2
        dQ = np.array(model.generalized_force(q, v, s, N, 0.0, doubled, l)).ravel() - \
            np.array(model.generalized_force(q, v, s, N, 0.0, p, l)).ravel()
        first, second = (np.array(x)[:, model.ligaments.index(name)] for x in model.insertions(q, p))
        unit = (second - first) / np.linalg.norm(second - first)
        force = y[f"force_{name}"] * unit  # on the first end's body
        expected = np.zeros(6)
        for body, f, point in ((ends[0], force, first), (ends[1], -force, second)):
            if body == "femur":
                continue
            j = 0 if body == "tibia" else 3
            arm = point - q[j:j + 2]
            expected[j:j + 3] += [f[0], f[1], arm[0] * f[1] - arm[1] * f[0]]
        assert np.allclose(dQ, expected, rtol=0, atol=1e-12 * np.max(np.abs(expected))), name
    # The potential: every ligament's part of Q (Q less Q at zero stiffnesses) is minus the gradient in q of the
    # strain energy (the ligaments' alone: rigid contacts, an inextensible tendon), by central differences.
    energy = model.output_names.index("strain_energy")
    h = 1e-7
    gradient = np.array([(float(model.outputs(q + h * e, s, N, v, 0.0, p, l)[energy])
                          - float(model.outputs(q - h * e, s, N, v, 0.0, p, l)[energy])) / (2 * h)
                         for e in np.eye(6)])
    zero = p.copy()
    for name in model.ligaments:
        zero[model.parameter_keys.index(f"ligaments.{name}.stiffness")] = 0.0
    ligaments_Q = np.array(model.generalized_force(q, v, s, N, 0.0, p, l)).ravel() - \
        np.array(model.generalized_force(q, v, s, N, 0.0, zero, l)).ravel()
    assert np.allclose(ligaments_Q, -gradient, rtol=0, atol=1e-6 * np.max(np.abs(ligaments_Q)))


# --- runs -------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_ligaments_forces_follow_their_laws_at_the_lengths_of_the_poses():
    """The force and length columns against this file's own geometry and laws, from xp, yp, beta (and x0, y0, alpha
    for PT2) of every row, the reference lengths from the first row: SPF's L(0) / 1.02, PT2's L(0) / (1 + e0) with
    e0 = sqrt(2 * 0.06 * 20 / 2000) = 0.0346 the strain at which the Blankevoort toe pulls with 20 N (below the top of
    the toe, 0.06 * 2000 / 2 = 60 N)."""
    params = PATELLA.updated({**SPF, **PT2})
    sol = kd.simulate(params)
    assert sol.complete
    spf = _spf_length(sol)
    assert np.max(np.abs(sol["length_SPF"] - spf)) < 1e-15
    slack = spf[0] / 1.02
    expected = SPF_K * np.clip(spf - slack, 0, None) ** 2
    assert np.max(np.abs(sol["force_SPF"] - expected)) < 1e-9 * np.max(expected)
    pt2 = _pt2_length(sol)
    assert np.max(np.abs(sol["length_PT2"] - pt2)) < 1e-15
    strain0 = np.sqrt(2 * 0.06 * PT2_FORCE / PT2_K)  # the toe's inverse: 20 N is below its top, 0.06 * 2000 / 2 N
    strain = pt2 / (pt2[0] / (1 + strain0)) - 1
    assert np.max(np.abs(sol["strain_PT2"] - strain)) < 1e-12
    expected = _blankevoort(PT2_K, 0.06, strain)
    assert np.max(np.abs(sol["force_PT2"] - expected)) < 1e-9 * np.max(expected)
    # Both move: SPF slackens as the knee extends and the patella rides up, PT2 carries load throughout.
    assert np.min(sol["force_SPF"]) == 0 and np.max(sol["force_SPF"]) > 1.0 and np.min(sol["force_PT2"]) > 0
    # Their columns in trajectory.csv: the force of each, the strain of the Blankevoort one.
    assert {"force_SPF", "length_SPF", "force_PT2", "strain_PT2"} <= set(sol.trajectory_columns)
    assert sol["strain_SPF"][0] == pytest.approx(0.02, abs=1e-14)


@pytest.mark.slow
def test_generalized_alpha_at_its_default_step_agrees_with_idas():
    """Measured: flexion within 2.7e-5 deg, patellar flexion 9.6e-4 deg, each force within 1.9e-5 of its peak."""
    ref = kd.simulate(WITH_SPF, method="idas", rtol=1e-10, atol=1e-12)
    sol = kd.simulate(WITH_SPF)
    assert sol.complete and ref.complete
    assert np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"])) < 1e-3
    assert np.max(np.abs(sol["patellar_flexion_deg"] - ref["patellar_flexion_deg"])) < 5e-3
    for column in ("contact_force", "pf_contact_force", "tendon_force", "force_MC", "force_SPF"):
        error = np.max(np.abs(sol[column] - ref[column]))
        assert error < 0.005 * np.max(np.abs(ref[column])), column
    for run in (sol, ref):
        assert np.max(run.constraint_residual) < 1e-9


@pytest.mark.slow
def test_the_frictionless_unloaded_energy_balances_and_its_drift_falls_as_h_squared():
    """No load and no friction: the tendon's pull sets the knee moving at t = 0 and only the quadriceps' tone works.
    Measured: drift 4.6e-6 and 1.1e-6 J at h = 2e-4 and 1e-4 s (order 2.05), IDAS 8e-10 J, against SPF's strain
    energy of up to 6.9e-4 J (a ligament whose energy were left out would unbalance it by that)."""
    params = WITH_SPF.updated({"friction.mu": 0.0, "load.peak": 0.0, "simulation.t_end": 0.2})
    drifts = []
    for h in (2e-4, 1e-4):
        balance = kd.simulate(params, dt=h).energy_balance()
        drifts.append(np.max(np.abs(balance - balance[0])))
    order = np.log2(drifts[0] / drifts[1])
    exact = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    length = _spf_length(exact)
    spf_energy = SPF_K * np.clip(length - length[0] / 1.02, 0, None) ** 3 / 3
    error = np.max(np.abs(exact.energy_balance()))
    print(f"drift {drifts[0]:.2g}, {drifts[1]:.2g} J (order {order:.2f}); IDAS {error:.2g} J; SPF's energy up to "
          f"{np.max(spf_energy):.2g} J")
    assert 1.7 < order < 2.3, drifts
    assert error < 1e-7 * np.max(exact["kinetic_energy"]) + 1e-8
    assert np.max(spf_energy) > 1e4 * error


def test_a_static_test_leaves_the_ligaments_on_the_patella_out_with_the_patella():
    from kneedae.clinical.static import left_out_of_static, tibiofemoral

    params = PATELLA.updated({**SPF, **PT2})
    part = tibiofemoral(params)
    assert part.ligament_names == PATELLA.ligament_names and not part.has_patella
    assert left_out_of_static(params) == ["patella", "muscles.quadriceps", "ligaments.SPF", "ligaments.PT2"]
    assert left_out_of_static(PATELLA) == ["patella", "muscles.quadriceps"]
