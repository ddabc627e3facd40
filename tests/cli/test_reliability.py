"""No silently wrong answer from a solver: the one-step methods' self-check, a grid without a step much
shorter than dt, and IDAS's restart at the end of the pulse without an initial-condition search."""

import json
import subprocess
import sys

import numpy as np
import pytest

import kneedae as kd
from kneedae.solvers.grid import time_grid

STIFF_FRICTION = {"friction.mu": 0.3, "friction.slip_velocity": 1e-5, "simulation.t_end": 0.14}


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_newmark_over_a_long_run_is_suspect_not_complete(paper):
    """Over 2 s at h = 1e-4 s Newmark's N carries a 1.1 N period-2h oscillation (0.22 % of its peak; IDAS
    says N is 1.1 N off): the run ends, but its status is suspect, with the reason and the advice."""
    long = paper.updated({"simulation.t_end": 2.0})
    sol = kd.simulate(long, method="newmark", on_failure="return")
    assert sol.status is kd.Status.SUSPECT and not sol.complete and sol.t[-1] == 2.0
    assert sol.termination.cause == "self-check" and sol.termination.value == pytest.approx(1.11, abs=0.05)
    assert "period 2h" in sol.error and "generalized-alpha" in sol.error
    assert sol.summary()["status"] == "suspect"
    with pytest.raises(kd.SimulationError, match="self-check"):
        kd.simulate(long, method="newmark")
    damped = kd.simulate(long)  # the default, damped: no such oscillation
    assert damped.complete and damped.stats["period_2h_amplitude"] < 1e-5 * np.max(damped.N)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_command_line_exits_1_on_a_suspect_run(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "kneedae", "simulate", "--method", "newmark", "--t-end", "2",
                           "--no-plots", "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "run SUSPECT" in proc.stderr
    assert proc.stdout.startswith("SUSPECT RUN")
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "suspect"


@pytest.mark.slow
def test_stiff_friction_is_never_a_complete_wrong_answer(paper):
    """mu = 0.3 with v_eps = 1e-5 m/s used to 'complete' under Newmark at 666 N of peak contact force
    against IDAS's 414.43 N. Newmark now stops (no step converges at 37 ms even halved six times), and
    the damped default method reaches 414.42 N with 1528 halvings."""
    params = paper.updated(STIFF_FRICTION)
    reference = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    newmark = kd.simulate(params, method="newmark", on_failure="return")
    assert newmark.status is not kd.Status.COMPLETE
    assert "generalized-alpha" in newmark.error
    damped = kd.simulate(params)
    assert damped.complete and damped.N.max() == pytest.approx(reference.N.max(), rel=1e-3)


def test_a_tiny_last_step_is_merged_into_the_one_before(paper):
    """t_end = 0.2000000001 s used to end on a step of 1e-10 s, whose equations are nearly singular, and
    stop with 'the bones separate (value -60824.9)'. The remainder now joins the last step."""
    grid = time_grid(0.2000000001, 1e-4)
    assert len(grid) == 2001 and grid[-1] == 0.2000000001 and np.max(np.diff(grid)) < 1.1e-4
    assert len(time_grid(0.01, 3e-4)) == 35  # a third of a step is not tiny: kept as its own step
    for method in ("newmark", "generalized-alpha", "idas"):
        sol = kd.simulate(paper, t_end=0.2000000001, method=method)
        plain = kd.simulate(paper, method=method)
        assert sol.complete and sol.t[-1] == 0.2000000001
        assert np.max(np.abs(sol.N[:-1] - plain.N[:-1])) < 1e-9 * np.max(plain.N)


@pytest.mark.parametrize("fraction", [0.08303438986453725])
def test_idas_restarts_at_the_end_of_the_pulse_from_the_index_1_system(paper, fraction):
    """IDACalcIC's line search failed at the restart (t = 0.1 s) for valid cases; the restart now starts
    from the algebraic state of the index-1 system and needs no search."""
    params = paper.updated({"body.leg_mass_fraction": fraction})
    idas = kd.simulate(params, method="idas")
    damped = kd.simulate(params)
    assert idas.complete and idas.stats["segments"] == 2
    assert np.max(np.abs(idas["flexion_deg"] - damped["flexion_deg"])) < 1e-3


def test_a_damped_run_beyond_the_claim_and_the_self_check_says_the_step_that_meets_both(paper):
    """At h = 1e-2 s the default method's N carries a period-2h oscillation of 0.47 N (0.11 %, the self-check's
    limit 0.1 %) and its error estimate is 18 times the flexion claim. Both fall with the step, so the line is the
    accuracy's, with the step that meets the claim, and says the self-check's finding too."""
    sol = kd.simulate(paper, dt=1e-2, on_failure="return")
    assert sol.status is kd.Status.SUSPECT and sol.termination.cause == "accuracy"
    assert sol.termination.value == pytest.approx(sol.error_estimate.flexion_deg)  # the further beyond its limit
    assert "rerun with simulation.dt=0.0017 " in sol.error
    assert sol.error.endswith("its contact force also carries an oscillation of period 2h of 0.473 N at t = 0.05 s "
                              f"(the self-check) (value {sol.termination.value:.6g})")
    assert sol.stats["period_2h_amplitude"] > 1e-3 * np.max(np.abs(sol.N))



@pytest.mark.parametrize("undamped", [{"method": "newmark"}, {"rho_inf": 1.0}, {"method": "hht", "alpha": 0.0}])
def test_an_undamped_method_keeps_the_self_checks_line(paper, undamped):
    """Newmark's step (Newmark, generalized-alpha at rho_inf = 1, HHT at alpha = 0) does not damp the period-2h
    mode: a smaller step does not take it away, so the line stays the self-check's, whatever the estimate."""
    sol = kd.simulate(paper, dt=1e-2, on_failure="return", **undamped)
    assert sol.status is kd.Status.SUSPECT and sol.termination.cause == "self-check"
    assert "period 2h" in sol.error and "(the self-check)" not in sol.error


def test_a_damped_run_whose_coarse_run_stops_short_keeps_the_self_checks_finding(paper, monkeypatch):
    from kneedae.solvers import estimate

    real = estimate.doubling_estimate

    def stopping_short(*args, **kwargs):
        value, peaks, _ = real(*args, **kwargs)
        return value, peaks, 0.15

    monkeypatch.setattr(estimate, "doubling_estimate", stopping_short)
    sol = kd.simulate(paper, dt=1e-2, on_failure="return")
    assert sol.termination.cause == "accuracy" and "the run at twice the step (the error estimate) stopped" in sol.error
    assert "(the self-check)" in sol.error
