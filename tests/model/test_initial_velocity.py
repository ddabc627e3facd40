"""A knee already moving at t = 0 (docs/model.md#initial-state): ``initial.flexion_rate`` and
``initial.slip_velocity`` set the velocities, which satisfy the constraints' rates; every method starts from them,
the energy balances from the initial kinetic energy, and a fit builds the same start."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.fitting import fit, sample
from kneedae.parameters import preset

MOVING = {"initial.flexion_rate": -100.0, "initial.slip_velocity": 0.01}


@pytest.mark.parametrize("name", ["paper", "patella"])
def test_the_initial_velocities_hold_the_constraints_and_the_given_rates(name):
    params = preset(name).updated(MOVING)
    model = kd.get_model(params)
    init = model.initial_state(params)
    C_dot, _ = model.constraint_rates(init.q, init.s, init.v, init.w, init.a, init.b, init.p)
    assert np.max(np.abs(np.array(C_dot))) < 1e-14
    assert init.v[2] == pytest.approx(np.radians(100.0), rel=1e-14)  # d(alpha)/dt = -d(theta)/dt
    assert float(model.slip_velocity(init.q, init.s, init.v, init.p)) == pytest.approx(0.01, abs=1e-15)
    y = dict(zip(model.output_names, init.y))
    assert y["kinetic_energy"] > 0 and y["slip_velocity"] == pytest.approx(0.01, abs=1e-15)
    # The initial accelerations are those of the moving state (the index-1 system with these velocities).
    mass = np.array(model.mass(init.p)).ravel()
    Q = np.array(model.generalized_force(init.q, init.v, init.s, init.N, 0.0, init.p, init.l)).ravel()
    assert np.allclose(mass * init.a, Q, rtol=0, atol=1e-9 * np.max(np.abs(Q)))


def test_a_start_at_rest_is_the_preset_bit_for_bit(default_run):
    still = kd.simulate(overrides={"initial.flexion_rate": 0.0, "initial.slip_velocity": 0.0})
    assert np.array_equal(still["flexion_deg"], default_run["flexion_deg"])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "patella"])
def test_a_moving_start_runs_alike_in_every_method_and_keeps_the_energy_balance(name):
    params = preset(name).updated({**MOVING, "friction.mu": 0.0})
    exact = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    sol = kd.simulate(params)
    assert sol.complete and np.max(np.abs(sol["flexion_deg"] - exact["flexion_deg"])) < 1e-3
    # The flexion starts at its given rate: the first step moves it by rate * h to second order.
    h = sol.t[1] - sol.t[0]
    assert (sol["flexion_deg"][1] - sol["flexion_deg"][0]) / h == pytest.approx(-100.0, rel=0.02)
    kinetic0 = exact["kinetic_energy"][0]
    assert kinetic0 > 0.1 * np.max(exact["kinetic_energy"])
    assert np.max(np.abs(exact.energy_balance())) < 1e-8 * np.max(exact["kinetic_energy"]) + 1e-9


@pytest.mark.slow
def test_a_fit_of_a_moving_start_recovers_the_stiffnesses():
    truth = {"ligaments.MC.stiffness": 1.5e7 * 1.3, "ligaments.AC.stiffness": 3.0e7 * 0.8}
    moving = preset("paper").updated(MOVING)
    target = kd.simulate(moving.updated(truth))
    times = np.arange(1, 101) * 1e-3
    columns = ["force_MC", "force_AC"]
    data = {"t": times, **dict(zip(columns, sample(target, times, columns).T))}
    result = fit(data, moving, free=list(truth))
    assert result.status == "converged"
    for key, value in zip(result.keys, result.values):
        assert value == pytest.approx(truth[key], rel=1e-6), key
