"""The IDAS solver: agreement with Newmark, invariants' drift, energy, failures that stop the run."""

import json

import numpy as np
import pytest

import kneedae as kd
from kneedae.solvers.grid import time_grid
from kneedae.solvers.idas import IdasSolver


@pytest.fixture(scope="module")
def idas_run(paper) -> kd.Solution:
    return kd.simulate(paper, method="idas")


FORCES = ["contact_force", "force_MC", "force_LC", "force_AC", "force_PC"]


@pytest.mark.parametrize("overrides", [{}, {"friction.mu": 0.02}, {"body.mass": 50.0}, {"body.mass": 100.0}],
                         ids=["default", "mu=0.02", "mass=50", "mass=100"])
def test_agrees_with_newmark(paper, overrides):
    """Measured: flexion within 2.3e-5 deg, every force within 2e-5 of its peak (Newmark's own error
    at h = 1e-4 s; IDAS at rtol 1e-8 is within 1.3e-7 deg and 2.2e-7 of IDAS at rtol 1e-11)."""
    params = paper.updated(overrides) if overrides else paper
    newmark = kd.simulate(params, method="newmark", dt=1e-4)
    idas = kd.simulate(params, method="idas", rtol=1e-8)
    assert newmark.complete and idas.complete
    np.testing.assert_array_equal(idas.t, newmark.t)
    assert np.max(np.abs(idas["flexion_deg"] - newmark["flexion_deg"])) < 1e-3
    assert [f"force_{m}" for m in idas.ligaments] == FORCES[1:]
    for name in FORCES:
        scale = np.max(np.abs(newmark[name]))
        assert scale > 1.0, name  # every force carries load in these runs
        assert np.max(np.abs(idas[name] - newmark[name])) / scale < 5e-3, name


def test_output_grid_and_statistics(paper, idas_run):
    np.testing.assert_array_equal(idas_run.t, time_grid(0.2, 1e-4))
    stats = idas_run.stats
    assert idas_run.method == "idas" and idas_run.settings["rtol"] == 1e-8 and idas_run.settings["dt"] == 1e-4
    assert stats["segments"] == 2 and stats["restart_time"] == 0.1
    # IDAS chooses its own steps: fewer than the 2000 outputs, each costing at least one residual.
    assert 100 < stats["steps"] < 2000 and stats["function_evaluations"] >= stats["steps"]
    assert stats["error_test_failures"] > 0 and stats["newton_iterations"] >= stats["steps"]  # 58 measured
    json.dumps(idas_run.summary())  # summary.json can be written


def test_output_grid_off_the_restart_time(paper, idas_run):
    """dt = 3e-4 s puts t = 0.1 s between outputs: the run still restarts there and lands on t_end."""
    coarse = kd.simulate(paper, method="idas", dt=3e-4)
    assert coarse.t[-1] == 0.2 and coarse.stats["restart_time"] == 0.1 and 0.1 not in coarse.t
    common = coarse.t[:-1]
    assert np.max(np.abs(coarse["flexion_deg"][:-1] - idas_run["flexion_deg"][::3][:len(common)])) < 1e-6


def test_invariants_drift(paper, idas_run):
    """Measured at rtol 1e-8: max |C| = 3.1e-10 (m, rad), max |dC/dt| = 4.3e-8 (m/s, rad/s); the
    bounds leave a margin of about 10. Without stabilisation (omega = 0) |C| is larger."""
    stats = idas_run.stats
    assert stats["max_position_drift"] < 3e-9
    assert stats["max_velocity_drift"] < 4e-7
    assert stats["max_position_drift"] == pytest.approx(np.max(idas_run.constraint_residual))
    assert idas_run.series["velocity_drift"].shape == idas_run.t.shape
    assert stats["max_velocity_drift"] == pytest.approx(np.max(idas_run.series["velocity_drift"]))
    unstabilised = kd.simulate(paper, method="idas", omega=0.0)
    assert unstabilised.stats["max_position_drift"] > 2 * stats["max_position_drift"]


def test_the_energy_balance_holds_on_the_work_as_a_quadrature(paper):
    """mu = 0, rtol 1e-10, atol 1e-12 (the balance itself, for every solver, is tests/solvers/test_solvers_common.py's):
    the work is integrated as a quadrature, since the trapezoidal work on the output grid is off by 5e-7 J by itself,
    where the balance holds within 1.3e-9 J."""
    sol = kd.simulate(paper.updated({"friction.mu": 0.0}), method="idas", rtol=1e-10, atol=1e-12)
    balance = sol.energy_balance()
    assert sol.stats["max_energy_balance"] == pytest.approx(np.max(np.abs(balance)))
    assert np.all(sol.friction_work == 0.0)
    # The load's work is the quadrature of load_power: the trapezoidal rule agrees to its own error.
    trapezoid = np.concatenate([[0.0], np.cumsum(0.5 * (sol["load_power"][1:] + sol["load_power"][:-1])
                                                 * np.diff(sol.t))])
    assert np.max(np.abs(trapezoid - sol.load_work)) < 1e-6
    energy = sol["kinetic_energy"] + sol["strain_energy"] + sol["potential_energy"]
    assert np.max(np.abs(energy - energy[0] - trapezoid)) > 10 * np.max(np.abs(balance))  # why quadrature


def test_the_quadrature_of_the_friction_work_only_falls(idas_run):
    assert idas_run.friction_work[-1] < 0 and np.all(np.diff(idas_run.friction_work) <= 1e-15)


def test_an_event_is_found_in_the_one_integration(paper):
    """With a 3000 N pulse the tibial contact point reaches the end of its domain at 27.26 ms; IDAS goes
    on past it until it fails at 94 ms. The event is located from the outputs of that one integration
    (no second run) and takes precedence over the later failure."""
    sol = kd.simulate(paper.updated({"load.peak": 3000.0}), method="idas", on_failure="return")
    assert sol.status is kd.Status.STOPPED and sol.termination.cause == "domain"
    assert sol.stats["segments"] == 2 and sol.stats["steps"] > 2000  # IDAS went on to 94 ms
    assert sol.stats["failed_segments"] == 0  # a failure after the event does not count against the run
    assert sol.t[-1] < sol.termination.time < 0.0273
    assert sol.series["velocity_drift"].shape == sol.load_work.shape == sol.t.shape


def test_idas_failure_is_reported(paper):
    """Twenty steps per output interval are too few for IDAS to start (its first steps are ~1e-12 s)."""
    with pytest.raises(kd.SimulationError) as info:
        kd.simulate(paper, method="idas", max_num_steps=20)
    err = info.value
    assert err.cause == "idas" and err.time == 0.0
    assert "IDA_TOO_MUCH_WORK" in str(err)
    assert not err.solution.complete and len(err.solution.t) == 1


def test_a_tight_restart_without_friction_finishes(paper):
    """mu = 0 at rtol 1e-11: a restart guessing zero derivatives failed here (measured); given the
    consistent ones it finishes and agrees with the run at rtol 1e-8."""
    params = paper.updated({"friction.mu": 0.0})
    tight = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13)
    assert tight.complete and tight.stats["max_position_drift"] < 1e-10
    loose = kd.simulate(params, method="idas")
    scale = np.max(np.abs(loose["contact_force"]))
    assert np.max(np.abs(tight["contact_force"] - loose["contact_force"])) / scale < 1e-5
    assert np.max(np.abs(tight["flexion_deg"] - loose["flexion_deg"])) < 1e-5


# Valid cases on which IDACalcIC's line search failed at the end of the pulse (the first ten such draws of
# tests/cli/fuzzing.py's physics generator, seed 1, out of 210: draws 19, 76, 81, 113, 116, 120, 122, 161, 165, 204).
CALC_IC_FAILURES = (19, 76, 81, 113, 116, 120, 122, 161, 165, 204)


@pytest.mark.slow
def test_the_restarts_idacalcic_failed_on_finish(paper):
    from fuzzing import physics_cases

    cases = physics_cases(seed=1, n=max(CALC_IC_FAILURES) + 1)
    for i in CALC_IC_FAILURES:
        params = paper.updated(cases[i])
        sol = kd.simulate(params, method="idas", on_failure="return")
        assert sol.complete, (i, sol.error)
        damped = kd.simulate(params, on_failure="return")
        if damped.complete:  # the one-step method agrees (1 % of peak N, 0.01 deg)
            assert abs(np.max(damped.N) - np.max(sol.N)) < 0.01 * np.max(sol.N), i
            assert abs(np.min(damped["flexion_deg"]) - np.min(sol["flexion_deg"])) < 0.01, i


def test_bad_options_are_refused():
    for options in ({"rtol": 0.0}, {"atol": -1.0}, {"omega": -1.0}, {"dt": 0.0}, {"max_num_steps": 0}):
        with pytest.raises(ValueError):
            IdasSolver(**options)
