"""A lift-off is a fall of the contact force the bones make, not the noise of a step: at tolerances tighter
than the Newton solve resolves, and at a step too small to confirm a lift-off at a quarter of it."""

from __future__ import annotations

import json

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main


@pytest.fixture(scope="module")
def truth(paper):
    return kd.simulate(paper, t_end=0.01, method="idas", rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("rtol", [1e-14, 3e-14, 1e-12])
def test_tight_tolerances_are_never_a_lift_off(paper, truth, rtol):
    """Measured: the controller's step collapsed near 4.7 ms (steps of 1e-17 s, N of 1e19 N at the nodes) and
    the event search read the collapsed nodes' N as a lift-off (-1.7e-11 N at 4.66 ms, where IDAS has 83 N).
    The nodes after a step below the round-off of t are not kept: the run fails there with cause step-size."""
    sol = kd.simulate(paper, t_end=0.01, rtol=rtol, on_failure="return")
    assert sol.termination is None or sol.termination.cause == "step-size", sol.termination
    assert not any(e.cause == "lift-off" for e in sol.events)
    n = len(sol.t)
    assert np.max(np.abs(sol.N - truth.N[:n])) < 1e-3 * np.max(truth.N)


def test_a_step_too_small_to_confirm_a_lift_off_is_not_bad_input(tmp_path, capsys):
    """At dt = 1e-8 s the step's own N swings between 0.3 N and 158 N (the Newton tolerance over h^2): a
    lift-off at 0.38 us, whose confirmation at dt / 4 = 2.5e-9 s (below the smallest step) ended the run with
    exit status 2, "dt = 2.5e-09: outside its range". The consistent N there, 74 N, says it is no lift-off."""
    code = main(["simulate", "--no-plots", "--t-end", "0.01", "--dt", "1e-8", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "outside its range" not in err and "not a lift-off" in err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["termination"]["cause"] == "step-size"
