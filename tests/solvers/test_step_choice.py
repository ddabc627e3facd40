"""The default's step: a run on it whose error estimate misses the accuracy claim is marched again at the step the
estimate advises (kd.simulate, kneedae simulate without --dt); a step given is never changed."""

import json

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.solvers import base
from kneedae.solvers.accuracy import (
    FLEXION_LIMIT,
    FORCE_LIMIT,
    MARGIN,
    REFINEMENTS,
    ErrorEstimate,
    excess,
    force_columns,
    refined_step,
    verdict,
    worst_value,
)

#: An elastic foundation ten times stiffer than the preset's (its k is proportional to the cartilage's modulus):
#: at the default step its contact force's estimate is 0.825 % of its peak, beyond 0.8 of the 1 % claim.
STIFF = {"contact.law": "elastic-foundation", "contact.modulus": 5e7}


def true_over_claim(sol: kd.Solution) -> float:
    """The run's largest true error (against IDAS at rtol 1e-10 on its output times) as a multiple of the claim:
    0.01 deg in flexion, 1 % of each force's peak (the contact force read as the run's output reads it)."""
    ref = kd.simulate(sol.params, method="idas", rtol=1e-10, atol=1e-12, t_eval=sol.t)
    worst = 0.0
    for column in ["flexion_deg", *force_columns(sol.output_names)]:
        fine = np.asarray(sol[column])
        if column == "contact_force":
            fine = kd.make_solver(sol.method).observed_contact_force(fine)
        error = float(np.max(np.abs(fine - ref[column])))
        limit = FLEXION_LIMIT if column == "flexion_deg" else FORCE_LIMIT * float(np.max(np.abs(fine)))
        worst = max(worst, error / limit)
    return worst


def test_the_step_advised_is_the_verdicts_rounded_down_to_divide_the_horizon():
    # 0.016 deg is twice 0.8 of the 0.01 deg claim: at order 2 the step that meets it is 0.8 * 1e-4 / sqrt(2).
    estimate = ErrorEstimate("step doubling", flexion_deg=0.016, relative_force=0.001, worst_force="force_MC",
                             forces={"force_MC": 0.1}, order=2.0)
    assert excess(estimate) == pytest.approx(2.0)
    assert "rerun with simulation.dt=5.7e-05 " in verdict(estimate, 1e-4, {"force_MC": 100.0})
    dt = refined_step(estimate, 1e-4, 0.2)
    # 5.657e-05 rounded down to 5.6e-05, then to 0.2 s / 3572 steps (3571.4 steps of 5.6e-05)
    assert dt == 0.2 / 3572 and dt <= 5.6e-5 < 0.8e-4 / np.sqrt(2)
    assert len(base.time_grid(0.2, dt)) == 3573 and np.allclose(np.diff(base.time_grid(0.2, dt)), dt, rtol=1e-9)
    # at order 1 the step falls as the estimate: 0.8 * 1e-4 / 2
    assert refined_step(ErrorEstimate("step doubling", flexion_deg=0.016, order=1.0), 1e-4, 0.1) == 0.1 / 2500
    within = ErrorEstimate("step doubling", flexion_deg=0.008, relative_force=0.008, order=2.0)
    assert excess(within) == pytest.approx(1.0) and refined_step(within, 1e-4, 0.2) is None


def test_a_suspect_runs_value_is_the_estimate_furthest_beyond_its_limit():
    """The value a suspect run's line and summary.json give: the flexion's estimate (deg) or the worst force's (N),
    whichever is further beyond its limit."""
    forces = {"force_MC": 1.5}
    by_force = ErrorEstimate("step doubling", flexion_deg=0.005, relative_force=0.015, worst_force="force_MC",
                             forces=forces)
    by_flexion = ErrorEstimate("step doubling", flexion_deg=0.02, relative_force=0.015, worst_force="force_MC",
                               forces=forces)
    assert worst_value(by_force) == 1.5 and worst_value(by_flexion) == 0.02
    coarse = kd.simulate(dt=1.3e-3, on_failure="return")  # 0.0049 deg in flexion, 0.97 % of force_AC's peak
    estimate = coarse.error_estimate
    assert coarse.status is kd.Status.SUSPECT and coarse.termination.cause == "accuracy"
    assert estimate.relative_force / FORCE_LIMIT > estimate.flexion_deg / FLEXION_LIMIT
    assert coarse.termination.value == estimate.forces[estimate.worst_force]
    assert coarse.error.endswith(f"(value {estimate.forces[estimate.worst_force]:.6g})")


def test_the_paper_default_is_one_run_at_its_step_bit_for_bit():
    chosen, kept = kd.simulate(), kd.simulate(refine=False)
    assert chosen.step_choice is None and chosen.settings["dt"] == 1e-4 and chosen.steps == 2000
    assert excess(chosen.error_estimate) < 0.01  # far within the claim: nothing to choose
    assert np.array_equal(chosen.trajectory(), kept.trajectory()) and chosen.error_estimate == kept.error_estimate
    assert chosen.summary()["step_choice"] is None
    for name in kd.preset_names():  # the default's first step is every preset's
        assert kd.preset(name)["simulation.dt"] == base.default_step() == 1e-4


@pytest.mark.slow
def test_a_stiff_foundation_completes_with_defaults_within_the_claim():
    first = kd.simulate(overrides=STIFF, on_failure="return", refine=False)
    assert first.status is kd.Status.SUSPECT and "rerun with simulation.dt=7.9e-05" in first.error
    assert excess(first.error_estimate) == pytest.approx(1.031, abs=1e-3)

    sol = kd.simulate(overrides=STIFF)  # raises were it not complete
    choice = sol.step_choice
    assert sol.complete and choice is not None and choice.complete and choice.runs == 2
    # the advised 7.9e-05 rounded down to 7.8e-05, then to 0.2 s / 2565 steps
    assert choice.first_dt == 1e-4 and choice.dt == sol.settings["dt"] == 0.2 / 2565
    assert choice.first_excess == excess(first.error_estimate)
    assert choice.steps == first.steps + sol.steps == 2000 + 2566  # (a node at the pulse's end)
    assert excess(sol.error_estimate) < 0.8  # 0.70: its own estimate within the claim, not only the advice
    assert true_over_claim(sol) < 1
    # The first run's estimate (0.825 % of the peak) is conservative: its true error is 0.33 of the claim, the
    # estimate within a factor 3 of it (the benchmark's target), so the second run buys margin, not a fix.
    truth = true_over_claim(first)
    assert 1 < MARGIN * excess(first.error_estimate) / truth < 3


def test_a_stiff_compliant_contact_completes_with_defaults_within_the_claim():
    params = kd.load_parameters(overrides={"contact.law": "compliant", "contact.stiffness": 1.2e9})
    sol = kd.simulate(params)
    assert sol.step_choice is not None and sol.step_choice.runs == 2 and sol.step_choice.first_excess > 1.3
    assert sol.settings["dt"] < 7e-5 and true_over_claim(sol) < 1


@pytest.mark.parametrize("how", ["option", "parameter", "solve"])
def test_a_step_given_is_never_changed(how):
    if how == "option":  # dt= is a choice of grid whatever its value, the default's too
        sol = kd.simulate(overrides=STIFF, dt=1e-4, on_failure="return")
        step = 1e-4
    elif how == "parameter":  # a simulation.dt other than the presets' (a parameter file's, --set simulation.dt)
        sol = kd.simulate(overrides={**STIFF, "simulation.dt": 1.25e-4}, on_failure="return")
        step = 1.25e-4
    else:  # Solver.solve keeps its step unless asked (sweeps, Sobol, solve_many)
        params = kd.load_parameters(overrides=STIFF)
        sol = kd.make_solver().solve(kd.get_model(params), params, on_failure="return")
        step = 1e-4
    assert sol.status is kd.Status.SUSPECT and sol.termination.cause == "accuracy"
    assert sol.step_choice is None and sol.settings["dt"] == step and "rerun with simulation.dt=" in sol.error


def test_error_controlled_steps_and_idas_choose_nothing():
    params = kd.load_parameters(overrides=STIFF)
    assert not kd.make_solver(rtol=1e-4).chooses_step(params)
    assert not kd.make_solver("idas").chooses_step(params)
    assert not kd.make_solver("newmark-linearised").chooses_step(params)  # its error does not fall with h
    assert not kd.make_solver(error_estimate=False).chooses_step(params)
    assert kd.make_solver("hht").chooses_step(params) and kd.make_solver("newmark").chooses_step(params)


def test_a_run_still_beyond_the_claim_stays_suspect_after_the_last_refinement(monkeypatch):
    # A step too little smaller to meet the claim: each run is still suspect, and the runs end after REFINEMENTS.
    monkeypatch.setattr(base, "refined_step", lambda estimate, dt, t_end: t_end / (round(t_end / dt) + 10))
    sol = kd.simulate(overrides=STIFF, on_failure="return")
    choice = sol.step_choice
    assert sol.status is kd.Status.SUSPECT and "rerun with simulation.dt=" in sol.error
    assert choice.runs == 1 + REFINEMENTS == 3 and not choice.complete and choice.dt == 0.2 / 2020
    with pytest.raises(kd.SimulationError) as raised:  # on_failure="raise" raises on the last run
        kd.simulate(overrides=STIFF)
    assert raised.value.solution.step_choice == choice


def test_the_command_says_the_step_it_chose(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["simulate", "--set", "contact.law=elastic-foundation", "--set", "contact.modulus=5e7", "--no-plots"]
    assert main([*args, "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == ("step refined to 7.8e-05 s to meet the accuracy claim (the estimate at 0.0001 s was 1.03 "
                          "times what a complete run may carry; 2 runs, 4566 steps in all; --dt keeps a fixed grid)")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["settings"]["dt"] == 0.2 / 2565 == summary["step_choice"]["dt"]
    assert summary["step_choice"]["runs"] == 2 and summary["steps"] == 2566
    again = kd.load_run(out)
    assert again.step_choice.as_dict() == summary["step_choice"]
    # --dt keeps its grid, the default's value too: one run, suspect, with the advice
    assert main([*args, "--dt", "1e-4", "--out", str(tmp_path / "fixed")]) == 1
    captured = capsys.readouterr()
    assert "step refined" not in captured.out and "rerun with --dt 7.9e-05" in captured.err
    fixed = json.loads((tmp_path / "fixed" / "summary.json").read_text())
    assert fixed["status"] == "suspect" and fixed["step_choice"] is None and fixed["settings"]["dt"] == 1e-4
