"""The Newmark solver: constraints, energy, order of accuracy, failures that stop the run."""

import numpy as np
import pytest

import kneedae as kd


@pytest.fixture(scope="module")
def default_run(paper):
    return kd.simulate(paper, method="newmark")


def test_every_step_converged_to_the_newton_tolerance(default_run):
    """(The constraints at every output time: tests/solvers/test_solvers_common.py, for every solver.)"""
    assert default_run.complete and default_run.stats["max_newton_residual"] < 1e-13


def test_energy_balance_without_friction_drifts_at_second_order(paper):
    """Drift found (max |E(t) - E(0) - W(t)|, mu = 0): about 3.4e-6 J at h = 2e-4 s and 8.5e-7 J
    at h = 1e-4 s, against a kinetic energy of order 1e-2 J; halving h divides it by 4.0."""
    frictionless = paper.updated({"friction.mu": 0.0})
    drift = {}
    for h in (2e-4, 1e-4):
        sol = kd.simulate(frictionless, dt=h, method="newmark")
        drift[h] = np.max(np.abs(sol.energy_balance()))
    assert drift[1e-4] < 1.5e-6
    assert 3.5 < drift[2e-4] / drift[1e-4] < 4.5
    assert np.max(sol["kinetic_energy"]) > 1e3 * drift[1e-4]  # the balance is not trivially small


def _error(sol, ref, name):
    step = int(round((sol.t[1] - sol.t[0]) / (ref.t[1] - ref.t[0])))
    return np.max(np.abs(sol[name] - ref[name][::step]))


def test_observed_order_is_two(paper):
    """Errors against h = 2.5e-5 s: flexion 2.6e-4, 6.7e-5, 1.7e-5 deg at h = 4e-4, 2e-4, 1e-4 s."""
    ref = kd.simulate(paper, dt=2.5e-5, method="newmark")
    errors = {h: kd.simulate(paper, dt=h, method="newmark") for h in (4e-4, 2e-4, 1e-4)}
    for name in ("flexion_deg", "x0", "force_MC"):
        e = [_error(errors[h], ref, name) for h in (4e-4, 2e-4, 1e-4)]
        # Richardson against a reference at h/4 inflates the last ratio by (1 - 1/16)/(1 - 1/4)... so
        # the observed order is taken from the two coarser pairs and must be 2 within 0.25.
        orders = np.log2([e[0] / e[1], e[1] / e[2]])
        assert np.all(np.abs(orders - 2) < 0.25), (name, e, orders)


def test_grid_lands_on_t_end(paper):
    sol = kd.simulate(paper, dt=3e-4, t_end=0.01, method="newmark")
    assert sol.t[-1] == 0.01 and np.all(np.diff(sol.t) > 0) and sol.steps == 34


@pytest.mark.slow
def test_a_lift_off_from_the_period_2h_oscillation_says_so(paper):
    """Over 2 s at h = 2e-5 s Newmark's period-2h mode in N grows until its low swing reaches 0
    (N alternates between about 0 and 140 N), while IDAS keeps the contact at about 70 N: the
    message must not claim that the bones separate."""
    long = paper.updated({"simulation.t_end": 2.0, "simulation.dt": 2e-5})
    with pytest.raises(kd.SimulationError) as info:
        kd.simulate(long, method="newmark")
    err = info.value
    assert err.cause == "lift-off" and 1.5 < err.time < 2.0
    assert "period-2h oscillation" in str(err) and "not evidence that the bones separate" in str(err)
    assert "rerun with a damped method (method='generalized-alpha') or method='idas'" in str(err)
    assert kd.simulate(long, method="idas").N.min() > 50.0  # the contact holds


def test_oscillation_lift_off_tells_the_mode_from_a_smooth_decline():
    from kneedae.solvers.newmark import oscillation_lift_off

    assert oscillation_lift_off(np.array([0.03, 140.4, -0.002])) is not None  # about 70 N, +-70 N
    assert oscillation_lift_off(np.array([2.0, 1.0, -0.001])) is None  # a smooth crossing of zero
    assert oscillation_lift_off(np.array([1.0, -0.5])) is None  # too short to tell
    assert oscillation_lift_off(np.array([-5.0, -1.0, -3.0])) is None  # no positive mean


def test_newton_failure_is_retried_then_reported(paper):
    # Three Newton iterations are too few at h = 2e-3 s: halved steps recover for a while, and
    # the run stops with the time and the smallest step tried.
    with pytest.raises(kd.SimulationError) as info:
        kd.simulate(paper, dt=2e-3, max_iter=3, max_halvings=4, method="newmark")
    err = info.value
    assert err.cause == "newton" and err.value == pytest.approx(2e-3 / 16)
    assert err.solution.stats["step_retries"] > 0
    assert err.solution.t[-1] <= err.time < err.solution.t[-1] + 2e-3
    # With enough halvings allowed the same settings go through and agree with a plain run.
    recovered = kd.simulate(paper, dt=1e-3, max_iter=3, max_halvings=6, t_end=0.02, method="newmark")
    assert recovered.stats["step_retries"] > 0
    plain = kd.simulate(paper, dt=1e-3, t_end=0.02, method="newmark")
    assert np.max(np.abs(recovered["flexion_deg"] - plain["flexion_deg"])) < 1e-3


@pytest.mark.parametrize("drop,add", [("PC", None), (None, "OBL")])
def test_any_number_of_ligaments(paper, drop, add):
    data = paper.data
    if drop:
        del data["ligaments"][drop]
    if add:
        data["ligaments"][add] = {"stiffness": 1e7, "tibia": [0.0, 0.17], "femur": [0.0, 0.015]}
    params = kd.Parameters(data)
    sol = kd.simulate(params, t_end=0.05, method="newmark")
    names = params.ligament_names
    assert sol.trajectory_columns[-2 * len(names):] == [f"length_{m}" for m in names] + [f"force_{m}" for m in names]
    assert np.max(sol.constraint_residual) < 1e-9
