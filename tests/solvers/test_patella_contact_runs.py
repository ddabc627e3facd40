"""Runs of the knee with the patella under compliant contact laws (docs/model.md#the-patella): a compliant or
elastic-foundation tibiofemoral contact, a compliant or elastic-foundation patellofemoral one. Every method agrees
with IDAS, the constraints hold, the undamped frictionless energy balances with a drift falling as h^2, and events are
located as IDAS locates them."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.parameters import preset

PATELLA = preset("patella")
PF_COMPLIANT = {"patella.contact_law": "compliant", "patella.contact_stiffness": 5.83e7}
PF_FOUNDATION = {"patella.contact_law": "elastic-foundation", "patella.contact_modulus": 5e6,
                 "patella.contact_poisson": 0.45, "patella.contact_thickness": 0.006, "patella.contact_width": 0.04}
CASES = {
    "tf-compliant": {"contact.law": "compliant"},
    "tf-elastic-foundation": {"contact.law": "elastic-foundation"},
    "pf-compliant": PF_COMPLIANT,
    "both-elastic-foundation": {"contact.law": "elastic-foundation", **PF_FOUNDATION},
}
FORCES = ("contact_force", "pf_contact_force", "tendon_force", "force_MC", "force_LC", "force_AC", "force_PC")


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_generalized_alpha_at_its_default_step_agrees_with_idas_and_the_constraints_hold(case):
    """Measured: flexion within 2.5e-5 to 3.7e-5 deg and each force within 0.025 to 0.044 % of its peak of IDAS at
    rtol 1e-10 (0.14 % with both pairs under the elastic foundation, the patellofemoral force the farthest),
    constraints to 1e-14 (generalized-alpha) and 3e-13 (IDAS)."""
    params = PATELLA.updated(CASES[case])
    ref = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    sol = kd.simulate(params)
    assert sol.complete and ref.complete
    flexion = np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"]))
    errors = {c: np.max(np.abs(sol[c] - ref[c])) / np.max(np.abs(ref[c])) for c in FORCES}
    print(f"{case}: flexion {flexion:.2g} deg, forces {max(errors.values()):.2g} of a peak")
    assert flexion < 1e-3
    assert np.max(np.abs(sol["patellar_flexion_deg"] - ref["patellar_flexion_deg"])) < 5e-3
    for column, error in errors.items():
        assert error < 0.005, column
    for run in (sol, ref):
        assert np.max(run.constraint_residual) < 1e-9
        assert np.max(np.abs(run["tendon_length"] / params["patella.tendon_length"] - 1)) < 1e-9
    pair = "pf_penetration" if case.startswith(("pf", "both")) else "penetration"
    assert np.all(sol[pair] > 0) and pair in sol.trajectory_columns


@pytest.mark.slow
@pytest.mark.parametrize("method", ["hht", "newmark"])
def test_the_other_one_step_methods_run_both_compliant_pairs(method):
    params = PATELLA.updated({"contact.law": "compliant", **PF_COMPLIANT})
    ref = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    sol = kd.simulate(params, method=method)
    assert sol.complete
    assert np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"])) < 1e-3
    for column in FORCES:
        assert np.max(np.abs(sol[column] - ref[column])) < 0.005 * np.max(np.abs(ref[column])), column


@pytest.mark.slow
@pytest.mark.parametrize("case", ["tf-compliant", "pf-compliant"])
def test_the_undamped_frictionless_energy_balances_and_its_drift_falls_as_h_squared(case):
    """No load and no friction, the laws undamped (restitution 1): the tendon's pull sets the knee moving at t = 0,
    and only the quadriceps' constant tone works, its work in the balance."""
    params = PATELLA.updated({**CASES[case], "friction.mu": 0.0, "load.peak": 0.0, "simulation.t_end": 0.2})
    drifts = []
    for h in (2e-4, 1e-4):
        sol = kd.simulate(params, dt=h)
        balance = sol.energy_balance()
        drifts.append(np.max(np.abs(balance - balance[0])))
    order = np.log2(drifts[0] / drifts[1])
    exact = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    print(f"{case}: drift {drifts[0]:.2g}, {drifts[1]:.2g} J (order {order:.2f}); IDAS "
          f"{np.max(np.abs(exact.energy_balance())):.2g} J; peak kinetic {np.max(exact['kinetic_energy']):.2g} J")
    assert 1.7 < order < 2.3, drifts
    assert np.max(np.abs(exact.energy_balance())) < 1e-7 * np.max(exact["kinetic_energy"]) + 1e-8


@pytest.mark.slow
def test_a_tibiofemoral_contact_loss_with_the_patella_is_located_to_1e_9_s():
    """A push that parts the bones: under rigid contact the lift-off ends the run, under the compliant law the
    contact-loss is recorded and the run goes on."""
    pushed = PATELLA.updated({"contact.law": "compliant", "load.peak": 600.0, "load.direction": [1.0, 0.0]})
    ref = kd.simulate(pushed, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    sol = kd.simulate(pushed, method="generalized-alpha", rtol=1e-8, on_failure="return")
    first = [next(e for e in run.events if e.name == "contact-loss") for run in (ref, sol)]
    print(f"contact-loss at {first[0].time!r} s (IDAS), {first[1].time!r} s (generalized-alpha)")
    assert abs(first[0].time - first[1].time) < 1e-9
    assert first[1].value < 0  # the bones part: d(delta)/dt < 0


@pytest.mark.slow
def test_a_patellofemoral_domain_exit_under_a_compliant_law_is_located_to_1e_9_s():
    params = PATELLA.updated(PF_COMPLIANT)
    model = kd.get_model(params)
    start = dict(zip(model.output_names, model.initial_state(params).y))["trochlea_abscissa"]
    narrowed = params.updated({"patella.trochlea_domain": [start - 0.001, params["patella.trochlea_domain"][1]]})
    ref = kd.simulate(narrowed, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    sol = kd.simulate(narrowed, method="generalized-alpha", rtol=1e-8, on_failure="return")
    for run in (ref, sol):
        assert run.termination.cause == "domain" and run.events[-1].name == "trochlea-domain-lower"
    print(f"trochlea-domain-lower at {ref.termination.time!r} s (IDAS), {sol.termination.time!r} s")
    assert abs(sol.termination.time - ref.termination.time) < 1e-9
    assert sol.termination.value == pytest.approx(start - 0.001, abs=1e-9)


#: The quadriceps dropped from 100 N to its 1 N tone over 5 ms, held there, raised again from 30 to 40 ms, under the
#: compliant patellofemoral law with a linear tendon: the patella leaves the trochlea and the tone brings it back.
DROPPED = PATELLA.updated({**PF_COMPLIANT, "patella.tendon_law": "linear", "muscles.quadriceps.tone": 1.0,
                           "muscles.quadriceps.shape": "table",
                           "muscles.quadriceps.table": [[0.0, 99.0], [0.005, 0.0], [0.03, 0.0], [0.04, 99.0]],
                           "simulation.t_end": 0.035})


@pytest.mark.slow
def test_a_dropped_quadriceps_parts_the_patella_from_the_trochlea_and_its_tone_brings_it_back():
    """The patellofemoral contact-loss and re-contact, each located by generalized-alpha within 1e-9 s of IDAS at
    rtol 1e-8 and atol 1e-12 (measured 7.6e-11 and 3.1e-10 s; its run ends suspect, the tibiofemoral force carrying
    a period-2h oscillation of 0.12 % of its peak at 0.6 ms, which the events do not see). At fixed steps the state's
    error sets the tolerance, falling as h^2: 2.4e-6 and 4.7e-5 s at h = 1e-4 s, 6e-7 and 1.2e-5 s at 5e-5 s (the
    default step re-marches at the 3.2e-5 s its estimate advises: 2.5e-7 and 4.6e-6 s). IDAS at rtol 1e-11 and 1e-12
    agree to 3e-11 s."""
    ref = kd.simulate(DROPPED, method="idas", rtol=1e-11, atol=1e-13)
    tighter = kd.simulate(DROPPED, method="idas", rtol=1e-12, atol=1e-14)
    assert ref.complete and [e.name for e in ref.events] == ["pf-contact-loss", "pf-re-contact"]
    loss, back = ref.events
    assert max(abs(a.time - b.time) for a, b in zip(ref.events, tighter.events)) < 1e-10
    # The patella parts once the pull has fallen to the tone, moving away (delta_p falling), and is out of contact
    # until the rising pull has brought it back, approaching.
    assert 0.005 < loss.time < 0.006 and loss.value < 0
    assert 0.03 < back.time < 0.035 and back.value > 0
    out = (ref.t > loss.time) & (ref.t < back.time)
    assert np.all(ref["pf_penetration"][out] < 0) and np.max(np.abs(ref["pf_contact_force"][out])) < 1e-9
    assert np.all(ref["tendon_force"][out] == 0)  # the tendon slack in flight: the tone alone pulls the patella back
    assert np.all(ref["pf_penetration"][~out & (ref.t > 0)] > -1e-12)
    sol = kd.simulate(DROPPED, method="generalized-alpha", rtol=1e-8, atol=1e-12, on_failure="return")
    assert [e.name for e in sol.events] == ["pf-contact-loss", "pf-re-contact"]
    errors = [abs(a.time - b.time) for a, b in zip(sol.events, ref.events)]
    print(f"generalized-alpha rtol 1e-8: pf-contact-loss {errors[0]:.2g} s, pf-re-contact {errors[1]:.2g} s off IDAS")
    assert max(errors) < 1e-9
    fixed = {}
    for h in (1e-4, 5e-5):
        run = kd.simulate(DROPPED, method="generalized-alpha", dt=h, on_failure="return")
        assert [e.name for e in run.events] == ["pf-contact-loss", "pf-re-contact"]
        fixed[h] = np.array([abs(a.time - b.time) for a, b in zip(run.events, ref.events)])
        print(f"generalized-alpha h = {h:g} s: {fixed[h][0]:.2g} s, {fixed[h][1]:.2g} s off IDAS")
    assert np.all(fixed[1e-4] < [1e-5, 1e-4])
    assert np.all((3.5 < fixed[1e-4] / fixed[5e-5]) & (fixed[1e-4] / fixed[5e-5] < 4.5))  # second order
