"""A tabulated load as the one-step methods see it: a step boundary on every row (kink or jump), the error
estimate's runs on the same rows, and a row the grid cannot put a node on makes the run ``suspect``; random
tables against IDAS at tight tolerance (studies/table_fuzz.py), none complete beyond the accuracy limits."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main

FUZZ = runpy.run_path(str(Path(__file__).resolve().parents[2] / "studies" / "table_fuzz.py"))

#: A spike of 1500 N between rows 1e-5 s apart, narrower than the step of 1e-4 s, no row on a node.
SPIKE = [[0, 0, 0], [0.05002, 0, 0], [0.05003, -1500, 0], [0.05004, 0, 0], [0.1, 0, 0]]


def table(paper, rows, **more):
    return paper.updated({"load.shape": "table", "load.table": rows, **more})


def test_every_row_is_a_node_and_only_jumps_restart(paper):
    from kneedae.solvers.grid import step_nodes

    params = table(paper, [[0.0, 0, 0], [0.00025, -50, 0], [0.00061, -80, 0], [0.0009, -10, 0]], **{
        "simulation.t_end": 0.002})
    grid = np.arange(21) * 1e-4
    nodes, keep, restarts = step_nodes(kd.get_model(params), params, grid)
    for t in (0.00025, 0.00061, 0.0009):
        assert np.min(np.abs(nodes - t)) == 0.0
    np.testing.assert_allclose(nodes[keep], grid, rtol=1e-12)  # a node at a row takes the row's time
    assert [nodes[r] for r in restarts] == [0.0009]  # the table's end away from zero jumps; its rows kink


def test_unseen_load_is_zero_on_the_rows_and_the_spike_between_nodes(paper):
    from kneedae.solvers.grid import step_nodes, unseen_load

    params = table(paper, SPIKE)
    grid = np.linspace(0, 0.2, 2001)
    nodes = step_nodes(kd.get_model(params), params, grid)[0]
    assert unseen_load(params, nodes, fixed=False) == (0.0, None)  # nodes on every row (error-controlled)
    assert unseen_load(params, grid, fixed=False)[0] == pytest.approx(1.0)  # no node on the spike's rows
    # A fixed grid of 1e-4 s: the rows, 1e-5 s apart, are closer than its step; of 1e-5 s, they are not.
    fraction, needed = unseen_load(params, grid)
    assert fraction == pytest.approx(1.0) and needed == pytest.approx(1e-5)
    assert unseen_load(params, np.linspace(0, 0.2, 20001)) == (0.0, None)


@pytest.fixture(scope="module")
def spike_truth(paper):
    params = table(paper, SPIKE)
    return params, kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["generalized-alpha", "hht", "newmark"])
def test_a_spike_narrower_than_the_step_is_never_complete_and_wrong(spike_truth, method):
    """Measured at dt = 1e-4 s: stepping over the rows, every method was complete 0.055 deg and 5.6 % of the
    contact force's peak off IDAS, its estimate 2.6e-5 deg. On the rows, 0.0055, 0.017 and 1.2e-5 deg off
    (0.07, 0.2 and 0.85 % in N), but the estimate's runs share the short steps between the rows: suspect, the
    spike narrower than the step."""
    params, truth = spike_truth
    sol = kd.simulate(params, method=method, on_failure="return")
    flexion = np.max(np.abs(sol["flexion_deg"] - truth["flexion_deg"]))
    contact = np.max(np.abs(sol.N - truth.N)) / np.max(truth.N)
    assert flexion < 0.02 and contact < 0.01  # on the rows: nearly the truth
    assert sol.status.value == "suspect" and "narrower than the steps" in sol.termination.detail
    assert "simulation.dt=1e-05 or smaller" in sol.termination.detail


@pytest.mark.slow
def test_a_spike_whose_top_is_inside_a_step_at_a_small_step(paper):
    """3000 N over 1e-5 s, its top between the nodes of dt = 1e-5 s: generalized-alpha 5e-5 deg off IDAS at
    the end whatever the step down to 4e-5 s (its estimate 1.4e-7 deg): suspect at 1e-5 s; at the step it
    names, 5e-6 s (every row a node of the grid), complete, 4e-8 deg off."""
    rows = [[0, 0, 0], [0.050025, 0, 0], [0.05003, -3000, 0], [0.050035, 0, 0], [0.1, 0, 0]]
    params = table(paper, rows, **{"simulation.t_end": 0.06, "simulation.dt": 1e-5})
    truth = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    for method in ("generalized-alpha", "hht", "newmark"):
        sol = kd.simulate(params, method=method, on_failure="return")
        assert sol.status.value == "suspect" and "simulation.dt=5e-06 or smaller" in sol.termination.detail, method
        assert np.max(np.abs(sol["flexion_deg"] - truth["flexion_deg"])) < 1e-3, method
    sol = kd.simulate(params, method="generalized-alpha", dt=5e-6)
    assert sol.complete and abs(sol["flexion_deg"][-1] - truth["flexion_deg"][-1]) < 1e-6


@pytest.mark.slow
def test_a_sawtooth_of_rows_closer_than_the_step_is_not_complete_and_wrong(paper):
    """700 rows over 0.1 s at dt = 1e-3 s: stepping over them, generalized-alpha and HHT were complete 2.3 deg
    off IDAS at rtol 1e-10 (estimates 2.5e-3 deg); on the rows, suspect, 0.011 and 0.019 deg off. The truth
    here is HHT at dt = 2.5e-5 s, 7e-5 deg from IDAS's (which restarts on each of the 700 rows: 90 s)."""
    rows = [[float(t), float(-60 * ((i % 7) / 6)), 0.0] for i, t in enumerate(np.linspace(0, 0.1, 700))]
    params = table(paper, rows, **{"simulation.dt": 1e-3})
    # On CasADi's virtual machine (the same numbers): compiling a model of 700 rows takes 12 to 16 s a method.
    fine = kd.simulate(params, method="hht", dt=2.5e-5, error_estimate=False, compiled=False)
    truth = {"flexion_deg": fine["flexion_deg"][::40]}
    for method in ("generalized-alpha", "hht"):
        sol = kd.simulate(params, method=method, on_failure="return", compiled=False)
        flexion = np.max(np.abs(sol["flexion_deg"] - truth["flexion_deg"]))
        assert flexion < 0.05, method
        assert not sol.complete or flexion <= 0.01, (method, flexion)


@pytest.mark.slow  # 7 s with its compiling; the command line's narrow spike below is in the fast suite
def test_a_spike_narrower_than_a_thousandth_of_the_step_is_suspect_with_the_step_that_sees_it(paper):
    params = table(paper, [[0, 0, 0], [0.05002, 0, 0], [0.05002 + 1e-8, -1500, 0], [0.05002 + 2e-8, 0, 0],
                           [0.1, 0, 0]], **{"simulation.t_end": 0.06})
    for method in ("generalized-alpha", "hht", "newmark"):
        sol = kd.simulate(params, method=method, on_failure="return")
        assert sol.status.value == "suspect" and "narrower than the steps" in sol.termination.detail, method
        assert "method='idas'" in sol.termination.detail  # no step of 1e-8 s or more resolves it
    # Error-controlled steps do not stop on rows 1e-8 s apart either.
    sol = kd.simulate(params, method="generalized-alpha", rtol=1e-6, on_failure="return")
    assert sol.status.value == "suspect" and "narrower than the steps" in sol.termination.detail


def test_the_command_line_does_not_call_the_narrow_spike_complete(tmp_path, capsys):
    code = main(["simulate", "--no-plots", "--out", str(tmp_path), "--set", "load.shape=table",
                 "--set", f"load.table={json.dumps(SPIKE)}"])
    assert code == 1
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "suspect"
    capsys.readouterr()


@pytest.mark.slow
@pytest.mark.parametrize("part", range(2))
def test_ten_random_tables_are_never_complete_beyond_the_limits(part):
    """Seed 1's first 10 cases, five to a test so that the suite's processes share them, case by case (seed 34's
    60 run in docs/reliability.md): a spike between the nodes is a load a step does not see, so every row is a
    step boundary."""
    cases = FUZZ["table_cases"](1, 10)[5 * part:5 * part + 5]
    paper = kd.preset("paper")
    bad = [f"case {5 * part + i} {method}: {result}" for i, (_kind, overrides) in enumerate(cases)
           for method, result in FUZZ["judge"](paper, overrides).items() if FUZZ["wrong"](result)]
    assert not bad, bad
