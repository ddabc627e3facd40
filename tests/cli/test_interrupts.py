"""A signal inside a compiled call (IPOPT evaluating a design's criterion, a march's rootfinder) is the same
interruption as anywhere else: exit 130/143/129, no files that look finished, an earlier result kept."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from kneedae import design, interrupts
from kneedae.cli import main
from kneedae.solvers import marcher

DESIGN = ["design", "--no-plots", "--identify", "ligaments.PC.stiffness"]


@pytest.mark.slow
@pytest.mark.parametrize("signum,status", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129)])
def test_a_signal_inside_ipopt_stops_the_design_and_keeps_the_earlier_one(tmp_path, capsys, monkeypatch, signum,
                                                                          status):
    """Measured: SIGINT, SIGTERM or SIGHUP 12 s into the design ended IPOPT's solve with NonIpopt_Exception_Thrown,
    the command exited 0 and wrote design.json and load.csv over the earlier ones; with 3 starts the next starts
    ran."""
    out = tmp_path / "d"
    out.mkdir()
    (out / "design.json").write_text('{"earlier": true}\n')
    (out / "load.csv").write_text("t,fx,fy\n0,0,0\n0.1,0,0\n")
    real, calls = design.Evaluator.value, []

    def value(self, u):
        calls.append(1)
        if len(calls) == 3:  # inside IPOPT's first solve (its callbacks evaluate the criterion)
            os.kill(os.getpid(), signum)
        return real(self, u)

    monkeypatch.setattr(design.Evaluator, "value", value)
    assert main([*DESIGN, "--starts", "3", "--out", str(out)]) == status
    err = capsys.readouterr().err
    assert "this run's files were not written" in err and err.strip().splitlines()[-1].startswith("kneedae: ")
    assert (out / "design.json").read_text() == '{"earlier": true}\n'
    assert sorted(p.name for p in out.iterdir()) == ["design.json", "load.csv"]
    assert len(calls) < 10  # no further start ran
    assert not interrupts._PENDING


def test_a_signal_a_compiled_march_caught_stops_the_run(tmp_path, capsys, monkeypatch):
    """A compiled call that catches the signal (CasADi's interrupt check in a rootfinder or IDAS) returns as if
    nothing happened; the run loop raises the noted interruption after it."""
    real = marcher.Marcher.__call__

    def caught(self, *args):
        real(self, *args)
        interrupts.note(interrupts.Terminated(signal.SIGTERM))  # what the handler noted before CasADi caught it

    monkeypatch.setattr(marcher.Marcher, "__call__", caught)
    out = tmp_path / "s"
    assert main(["simulate", "--no-plots", "--t-end", "0.01", "--out", str(out)]) == 143
    assert "terminated by SIGTERM" in capsys.readouterr().err and not (out / "summary.json").exists()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_signal_inside_the_fits_ipopt_stops_the_fit(tmp_path, capsys, monkeypatch):
    """The fit's IPOPT runs no Python: CasADi's own interrupt check catches the signal (the handler noted it) and
    IPOPT returns; the fit raises the noted interruption after the solve instead of taking its point."""
    from kneedae.fitting import problem

    real = problem.ca.nlpsol

    def nlpsol(*args, **kwargs):
        solver = real(*args, **kwargs)

        def solve(**inputs):
            out = solver(**inputs)
            interrupts.note(interrupts.Terminated(signal.SIGTERM))
            return out

        solve.stats = solver.stats
        return solve

    monkeypatch.setattr(problem.ca, "nlpsol", nlpsol)
    out = tmp_path / "f"
    monkeypatch.chdir(Path(__file__).resolve().parents[2])
    code = main(["fit", "studies/fit_targets.csv", "--free", "ligaments.PC.stiffness", "--t-range", "0,0.03",
                 "--optimizer", "ipopt", "--no-plots", "--out", str(out)])
    assert code == 143 and "terminated by SIGTERM" in capsys.readouterr().err
    assert not (out / "fit.json").exists()
