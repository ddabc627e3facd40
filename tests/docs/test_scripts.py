"""The scripts under studies/: each has --help, and writes into the repository only when asked to; the
messages count in the right number."""

from __future__ import annotations

import re
import runpy
import sys
from collections import Counter
from pathlib import Path

import pytest

from kneedae.sweep.run import SweepResult
from kneedae.text import count

STUDIES = Path(__file__).resolve().parents[2] / "studies"
SCRIPTS = sorted(p.name for p in STUDIES.glob("*.py"))


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_script_has_help(name, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(STUDIES / name), "--help"])
    monkeypatch.syspath_prepend(str(STUDIES))
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(str(STUDIES / name), run_name="__main__")
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and "--help" in out


@pytest.mark.parametrize("name", [n for n in SCRIPTS if "--write-committed" in (STUDIES / n).read_text()])
def test_scripts_that_write_committed_files_do_so_only_when_asked(name, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(STUDIES / name), "--help"])
    with pytest.raises(SystemExit):
        runpy.run_path(str(STUDIES / name), run_name="__main__")
    out = " ".join(capsys.readouterr().out.split())
    assert "--write-committed" in out and "./results/" in out  # the default is under ./results


@pytest.mark.slow  # it runs the worked fit again
def test_make_figures_writes_under_results_by_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(STUDIES / "make_figures.py")])
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(str(STUDIES / "make_figures.py"), run_name="__main__")
    assert stop.value.code == 0
    out = tmp_path / "results" / "figures"
    assert sorted(p.name for p in out.iterdir()) == [
        "compare", "default_contact_vs_flexion.png", "default_ligament_forces.png", "fit", "model.png"]
    assert (out / "compare" / "work_precision.png").exists() and (out / "fit" / "fit.png").exists()


def test_counts_are_singular_for_one():
    assert (count(1, "chunk"), count(2, "chunk"), count(0, "case")) == ("1 chunk", "2 chunks", "0 cases")
    result = SweepResult(Path("x"), 1, 1, 0, Counter(complete=1), Counter(), 0.25, "in this process", [])
    assert result.report().splitlines()[0] == "sweep: 1 case in 1 chunk (1 run now, 0 resumed) in this process, " \
                                              "wall time 0.2 s"
    other = SweepResult(Path("x"), 4, 2, 1, Counter(complete=4), Counter(), 1.0, "2 local worker processes", [])
    assert "4 cases in 2 chunks (1 run now, 1 resumed) on 2 local worker processes" in other.report()


def test_the_load_range_is_the_largest_complete_peak_and_the_stop_above_it(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(STUDIES / "load_range.py"), "--only", "engin pulse along -x",
                                      "--resolution", "4"])
    runpy.run_path(str(STUDIES / "load_range.py"), run_name="__main__")
    (line,) = [x for x in capsys.readouterr().out.splitlines() if x.startswith("engin pulse along -x")]
    complete, above = (float(x) for x in re.findall(r"([\d.]+) N", line)[:2])
    assert 187 <= complete < 191.5 < above <= complete + 4  # docs/model.md: 191.4 N at 1 N
    assert "stopped, domain (tibia-domain-upper)" in line
    import kneedae as kd

    assert kd.simulate(overrides={"load.peak": complete}, on_failure="return").complete
    assert kd.simulate(overrides={"load.peak": above}, on_failure="return").termination.cause == "domain"
