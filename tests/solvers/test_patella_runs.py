"""Runs of the knee with the patella (docs/model.md#the-patella) through every method: the methods agree with IDAS
at a tight tolerance in every output, the energy balances, the inextensible tendon keeps its length, and the
patella's events are located as the tibia's are."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.parameters import preset

PATELLA = preset("patella")
FORCES = ("contact_force", "pf_contact_force", "tendon_force", "force_MC", "force_LC", "force_AC", "force_PC")
#: The paper's impulse and a kick: the quadriceps contracting 1000 N over 50 ms from its tone, no impulse.
KICK = {"muscles.quadriceps.peak": 1000.0, "muscles.quadriceps.duration": 0.05, "load.peak": 0.0}


@pytest.fixture(scope="module")
def reference():
    return {name: kd.simulate(PATELLA.updated(case), method="idas", rtol=1e-10, atol=1e-12)
            for name, case in (("impulse", {}), ("kick", KICK))}


@pytest.mark.parametrize("case", ["impulse", "kick"])
# generalized-alpha, the default, in the fast suite; HHT and Newmark (each its own compiled march) in the whole one
@pytest.mark.parametrize("method", ["generalized-alpha", pytest.param("hht", marks=pytest.mark.slow),
                                    pytest.param("newmark", marks=pytest.mark.slow)])
def test_each_method_at_its_default_step_agrees_with_idas_in_every_output(reference, method, case):
    """Measured (impulse): generalized-alpha 2.7e-5 deg and 0.002 % of a peak force off IDAS at rtol 1e-10."""
    ref = reference[case]
    sol = kd.simulate(PATELLA.updated(KICK if case == "kick" else {}), method=method)
    assert sol.complete
    assert np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"])) < 1e-3
    # The patella turns faster than the tibia in the kick: 0.0028 deg off there (generalized-alpha).
    assert np.max(np.abs(sol["patellar_flexion_deg"] - ref["patellar_flexion_deg"])) < 5e-3
    for column in FORCES:
        assert np.max(np.abs(sol[column] - ref[column])) < 0.005 * np.max(np.abs(ref[column])), column


def test_the_inextensible_tendon_keeps_its_length_and_every_constraint_holds(reference):
    length = PATELLA["patella.tendon_length"]
    for method in ("generalized-alpha", "idas"):
        sol = kd.simulate(PATELLA.updated(KICK), method=method)
        assert np.max(np.abs(sol["tendon_length"] / length - 1)) < 1e-9, method
        assert np.max(sol.constraint_residual) < 1e-9, method
        assert np.all(sol["pf_contact_force"] > 0) and np.all(sol["tendon_force"] > 0)


@pytest.mark.slow
def test_the_energy_balances_and_its_drift_falls_as_h_squared():
    """Frictionless; after the impulse (t >= 0.1 s) only the quadriceps' constant tone works, and its work is in
    the balance. Measured: drift 7.2e-6, 1.8e-6, 4.6e-7 J at h = 2e-4, 1e-4, 5e-5 s; IDAS 2.5e-9 J."""
    frictionless = PATELLA.updated({"friction.mu": 0.0, "simulation.t_end": 0.3})
    drifts = []
    for h in (2e-4, 1e-4, 5e-5):
        sol = kd.simulate(frictionless, dt=h)
        balance = sol.energy_balance()[sol.t >= 0.1]
        drifts.append(np.max(np.abs(balance - balance[0])))
    orders = np.log2(np.array(drifts[:-1]) / np.array(drifts[1:]))
    assert np.all((orders > 1.7) & (orders < 2.3)), orders
    exact = kd.simulate(frictionless, method="idas", rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(exact.energy_balance())) < 1e-7 * np.max(exact["kinetic_energy"]) + 1e-8


def _narrowed(column: str, side: str, margin: float) -> dict:
    """The patellofemoral domain narrowed to ``margin`` beyond the start's abscissa on one side."""
    init = dict(zip(kd.get_model(PATELLA).output_names, kd.get_model(PATELLA).initial_state(PATELLA).y))
    start = init[column]
    key = "patella.trochlea_domain" if column == "trochlea_abscissa" else "patella.surface_domain"
    lo, hi = PATELLA[key]
    return {key: [start - margin, hi] if side == "lower" else [lo, start + margin]}


@pytest.mark.parametrize("column,side,margin,event", [
    ("trochlea_abscissa", "lower", 0.001, "trochlea-domain-lower"),
    ("patella_abscissa", "lower", 0.0005, "surface-domain-lower"),
])
@pytest.mark.slow
def test_a_patellofemoral_domain_exit_is_located_to_1e_9_s(column, side, margin, event):
    params = PATELLA.updated(_narrowed(column, side, margin))
    ref = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    sol = kd.simulate(params, method="generalized-alpha", rtol=1e-8, on_failure="return")
    for run in (ref, sol):
        assert run.termination.cause == "domain" and run.events[-1].name == event
        assert "left the" in run.termination.message and run.termination.message.startswith("at t = ")
    assert abs(sol.termination.time - ref.termination.time) < 1e-9
    bound = params["patella.trochlea_domain" if column == "trochlea_abscissa" else "patella.surface_domain"][0]
    assert sol.termination.value == pytest.approx(bound, abs=1e-9)
    with pytest.raises(kd.SimulationError, match=event.rsplit("-", 1)[0].replace("surface", "patella's")
                       .replace("trochlea-domain", "trochlea's domain").replace("patella's-domain",
                                                                               "patella's domain")):
        kd.simulate(params)


@pytest.mark.slow
def test_the_tibiofemoral_lift_off_is_located_with_the_patella_as_without():
    pushed = PATELLA.updated({"load.peak": 600.0, "load.direction": [1.0, 0.0]})
    ref = kd.simulate(pushed, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    sol = kd.simulate(pushed, method="generalized-alpha", rtol=1e-8, on_failure="return")
    assert ref.termination.cause == sol.termination.cause == "lift-off"
    assert abs(sol.termination.time - ref.termination.time) < 1e-9


def test_a_kick_loads_the_patellofemoral_joint_as_tumer_and_engin_found(reference):
    """Tumer & Engin (1993): an impulsive quadriceps gives a large transient patellofemoral force even at small
    flexion. Measured here at 30 deg: 749 N against the quadriceps' 1100 N peak, 11 times the 67 N at rest."""
    kick = reference["kick"]
    pf = kick["pf_contact_force"]
    assert np.max(pf) > 5 * pf[0] and np.max(pf) > 0.5 * np.max(kick["quadriceps_force"])
    assert np.max(kick["tendon_force"]) > 0.8 * np.max(kick["quadriceps_force"])
    # The kick extends the knee: the flexion falls while the quadriceps pulls.
    assert kick["flexion_deg"][np.argmax(pf)] < kick["flexion_deg"][0]


@pytest.mark.slow
def test_a_blankevoort_tendon_keeps_the_energy_balance_and_tends_to_the_linear_one():
    """The ligaments' law on the tendon (docs/model.md#the-patella): its damping's work is in the balance
    (measured 9e-10 J with IDAS at rtol 1e-10), generalized-alpha agrees with IDAS, and with a vanishing toe region
    and no damping the run is the linear tendon's (the force offset k e_t / 2 taken up by the tendon's length)."""
    blankevoort = PATELLA.updated({"patella.tendon_law": "blankevoort", "friction.mu": 0.0})
    exact = kd.simulate(blankevoort, method="idas", rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(exact.energy_balance())) < 1e-8
    sol = kd.simulate(blankevoort)
    assert np.max(np.abs(sol["flexion_deg"] - exact["flexion_deg"])) < 1e-3
    assert np.max(np.abs(sol["tendon_force"] - exact["tendon_force"])) < 0.005 * np.max(exact["tendon_force"])
    linear = kd.simulate(PATELLA.updated({"patella.tendon_law": "linear"}), method="idas", rtol=1e-10, atol=1e-12)
    sharp = kd.simulate(PATELLA.updated({"patella.tendon_law": "blankevoort", "patella.tendon_transition_strain": 1e-7,
                                         "patella.tendon_damping": 0.0}), method="idas", rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(sharp["flexion_deg"] - linear["flexion_deg"])) < 1e-5
    assert np.max(np.abs(sharp["tendon_force"] - linear["tendon_force"])) < 1e-3
