"""A fit on error-controlled steps (``rtol``): the frozen step sequence, its derivatives, the rule at the fitted
point, and the options' checks (simulate's)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import kneedae as kd
from kneedae import cli
from kneedae.api import make_solver
from kneedae.fitting import fit, sample
from kneedae.fitting.experiments import frozen_grid
from kneedae.fitting.free import free_parameters
from kneedae.fitting.residuals import ExperimentResiduals, Residuals
from kneedae.fitting.targets import checked_targets

FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]
STIFFNESS = [f"ligaments.{m}.stiffness" for m in ("MC", "LC", "AC", "PC")]
TRUTH = {"ligaments.MC.stiffness": 1.5e7 * 1.3, "ligaments.LC.stiffness": 1.5e7 * 0.75,
         "ligaments.AC.stiffness": 3.0e7 * 1.25, "ligaments.PC.stiffness": 3.5e7 * 0.65}
# A short horizon on CasADi's virtual machine: cheap, and no compiler on a fresh machine.
SHORT = {"simulation.t_end": 0.04}
TIMES = np.arange(1, 40) * 1e-3
RTOL = 1e-5


def _data(sol, times, columns):
    return {"t": times, **dict(zip(columns, sample(sol, times, columns).T))}


@pytest.fixture
def virtual_machine(monkeypatch):
    monkeypatch.setenv("KNEEDAE_COMPILE", "0")


@pytest.fixture
def short_case(paper, virtual_machine):
    """The short case at the start values, one free stiffness, its frozen grid and the residuals on it."""
    params = paper.updated(SHORT)
    start, nodes = frozen_grid(params, "generalized-alpha", 0.04, (RTOL, 1e-10))
    free = free_parameters(params, kd.get_model(params), ["ligaments.MC.stiffness", "ligaments.AC.stiffness"], None)
    truth = kd.simulate(params.updated({"ligaments.MC.stiffness": 1.8e7}), rtol=RTOL)
    targets = checked_targets(_data(truth, TIMES, ["force_MC", "contact_force"]), kd.get_model(params), 0.04)
    solver = make_solver("generalized-alpha")
    residuals = ExperimentResiduals(solver, kd.get_model(params), params, targets, nodes, free, (RTOL, 1e-10))
    return params, start, nodes, free, residuals


def test_the_frozen_march_is_the_controlled_run(short_case):
    """At the start values the fit's march on the frozen steps reproduces the error-controlled run that took them
    (the same steps, the same restarts after a change of h), and every step passes its error test."""
    params, start, nodes, free, residuals = short_case
    assert np.ptp(np.diff(nodes)) > 0.5 * np.max(np.diff(nodes))  # the steps do adapt
    for d in kd.get_model(params).discontinuities(params, 0.04):  # landing on them, as the controlled run did
        assert np.min(np.abs(nodes - d.time)) == 0
    w0 = np.array([f.scaled(f.start) for f in free])
    curves = residuals.curves(w0)
    assert curves is not None
    expected = sample(start, TIMES, ["force_MC", "contact_force"])
    assert np.max(np.abs(curves.y - expected)) < 1e-8 * np.max(np.abs(expected))
    assert residuals.step_error(w0) <= 1


def test_the_jacobian_is_the_finite_difference_on_the_frozen_grid(short_case):
    _, _, _, free, residuals = short_case
    sigmas = [np.ones_like(residuals.targets.values)]
    both = Residuals([residuals])
    w = np.array([f.scaled(f.start) for f in free]) + np.array([0.05, -0.03])
    found = both(w, sigmas)
    assert found is not None
    r, J = found
    # Central differences extrapolated to fourth order, at a step where the Newton solves' noise is below 1e-7.
    step = 1e-4

    def difference(e, h):
        return both(w + h * e, sigmas)[0] - both(w - h * e, sigmas)[0]

    fd = np.column_stack([(8 * difference(e, step) - difference(e, 2 * step)) / (12 * step) for e in np.eye(len(w))])
    assert np.max(np.abs(J - fd)) < 1e-6 * np.max(np.abs(J))


def test_the_value_only_residuals_are_those_with_the_jacobian_on_the_frozen_grid(short_case):
    """The posterior's likelihood reads the residuals without their Jacobian: on frozen steps too, the same numbers."""
    _, _, _, free, residuals = short_case
    sigmas = [np.ones_like(residuals.targets.values)]
    both = Residuals([residuals])
    w = np.array([f.scaled(f.start) for f in free]) + np.array([0.05, -0.03])
    r, _ = both(w, sigmas)
    values = both.values(w, sigmas)
    assert values is not None and values.shape == r.shape
    assert np.max(np.abs(values - r)) <= 1e-12 * np.max(np.abs(r)) and np.max(np.abs(r)) > 0


@pytest.mark.parametrize("argv, message", [
    (["--rtol", "0"], "--rtol must lie in [1e-14, 1), got 0.0"),
    (["--rtol", "2"], "--rtol must lie in [1e-14, 1), got 2.0: a tolerance of 1 or more asks for no accuracy"),
    (["--rtol", "x"], "argument --rtol: expected a number, got 'x'"),
    (["--rtol", "1e-6", "--atol", "-1"], "--atol must lie in [1e-14, 1), got -1.0"),
    (["--atol", "1e-8"], "--atol 1e-08 without --rtol: the tolerances ask for error-controlled steps"),
])
def test_bad_tolerances_are_one_line_as_simulate_says_them(tmp_path, capsys, argv, message):
    targets = tmp_path / "targets.csv"
    targets.write_text("t,force_MC\n0.01,1\n0.02,2\n")
    said = {}
    for command in (["simulate", "--no-plots"], ["fit", str(targets), "--no-plots"]):
        out = tmp_path / command[0] / "deep"  # refused before any folder of it is made
        assert _exit_code([*command, "--out", str(out), *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err
        assert not out.parent.exists()
        said[command[0]] = err.replace(f"kneedae {command[0]} --help", "")
    # the same words, but for a step: fit has no --dt, and names the parameter (docs/command-line.md)
    assert said["fit"] == said["simulate"].replace("--dt", "--set simulation.dt")


def _exit_code(argv: list[str]) -> int:
    """The exit status of ``kneedae ARGV`` (a usage error exits from argparse)."""
    try:
        return cli.main(argv)
    except SystemExit as stop:
        return int(stop.code or 0)


def test_rtol_is_for_the_trust_region():
    with pytest.raises(kd.OptionError, match=r"^rtol = 1e-06 with optimizer = 'ipopt': error-controlled steps are "):
        fit({"t": [0.01, 0.02], "force_MC": [1.0, 2.0]}, rtol=1e-6, optimizer="ipopt")
    # idas has no differentiable march, with or without a tolerance: the same message (no atol named).
    with pytest.raises(kd.OptionError, match="^the idas solver offers no differentiable march"):
        fit({"t": [0.01, 0.02], "force_MC": [1.0, 2.0]}, method="idas", rtol=1e-6)


@pytest.mark.slow  # a fit and its check at the fitted values, 3 s
def test_cli_fit_records_its_step_control(paper, virtual_machine, tmp_path, capsys):
    truth = kd.simulate(paper.updated({**SHORT, "ligaments.MC.stiffness": 1.8e7}), rtol=RTOL)
    data = _data(truth, TIMES, ["force_MC"])
    targets = tmp_path / "targets.csv"
    rows = "".join(f"{float(t)!r},{float(v)!r}\n" for t, v in zip(data["t"], data["force_MC"]))
    targets.write_text("t,force_MC\n" + rows)
    out = tmp_path / "fit"
    assert cli.main(["fit", str(targets), "--set", "simulation.t_end=0.04", "--free", "ligaments.MC.stiffness",
                     "--rtol", str(RTOL), "--no-plots", "--out", str(out)]) == 0
    record = json.loads((out / "fit.json").read_text())
    control = record["step_control"]
    assert control == record["settings"]["step_control"]
    assert control["rtol"] == RTOL and control["atol"] == 1e-10 and isinstance(control["refrozen"], bool)
    assert control["steps"] == [record["settings"]["steps"]] and control["step_error"][0] <= 1
    assert record["free"]["ligaments.MC.stiffness"]["value"] == pytest.approx(1.8e7, rel=1e-6)
    capsys.readouterr()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_fixed_step_fit_has_no_step_control(paper, virtual_machine):
    truth = kd.simulate(paper.updated({**SHORT, "ligaments.MC.stiffness": 1.8e7}))
    result = fit(_data(truth, TIMES, ["force_MC"]), paper.updated(SHORT), free=["ligaments.MC.stiffness"],
                 what_would_help=False)
    assert "step_control" not in result.settings and result.to_dict()["step_control"] is None


@pytest.mark.slow
def test_a_fit_with_rtol_recovers_the_stiffnesses_of_an_error_controlled_run():
    """Noiseless targets from an error-controlled run; the start 20-40 % off, so the steps frozen there fail the
    error test at the fitted point: frozen again there and solved once more."""
    truth = kd.simulate(overrides=TRUTH, rtol=1e-6)
    times = np.arange(1, 201) * 1e-3
    result = fit(_data(truth, times, FORCES), rtol=1e-6)
    assert result.keys == STIFFNESS and result.status == "converged"
    errors = [abs(v / TRUTH[k] - 1) for k, v in zip(result.keys, result.values)]
    assert max(errors) < 1e-6
    control = result.settings["step_control"]
    assert control["refrozen"] and control["step_error_before"][0] > 1 >= control["step_error"][0]
    assert control["steps"] == [result.settings["steps"]]
    # The fitted curves agree with the independent error-controlled run at the fitted values.
    assert max(result.forward_difference.values()) < 1e-4
    assert result.warnings == []
