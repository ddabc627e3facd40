"""Every count has bounds and plain digits, every table cell a CSV number's grammar, every value given is
checked (a key given twice too), and an --out whose staging folder's name would not fit is refused before any
work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.errors import OptionError

STUDIES = Path(__file__).resolve().parents[2] / "studies"


def run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as stop:
        code = int(stop.code or 0)
    return code, capsys.readouterr().err


def one_line_usage(code, err):
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err


def test_too_few_walkers_for_the_ensembles_moves_are_refused_before_any_work(tmp_path, capsys):
    """--walkers 3 with one free parameter was accepted and ended in emcee's "ValueError: a must be greater
    than 0" (its moves draw two walkers from the other half of the ensemble)."""
    from kneedae.fitting.free import free_parameters
    from kneedae.fitting.posterior import check_sampling

    code, err = run(["fit", str(STUDIES / "fit_targets.csv"), "--free", "ligaments.PC.stiffness", "--t-range",
                     "0,0.03", "--sample", "--walkers", "3", "--out", str(tmp_path / "o"), "--no-plots"], capsys)
    one_line_usage(code, err)
    assert "--walkers 3: must be a whole number from 4 to 1000" in err and not (tmp_path / "o").exists()
    paper = kd.preset("paper")
    free = free_parameters(paper, kd.get_model(paper), ["ligaments.PC.stiffness"])
    check_sampling("uniform", 1.0, 4, 150, free)  # the fewest that run
    with pytest.raises(OptionError, match="from 4 to 1000"):
        check_sampling("uniform", 1.0, 3, 150, free)


@pytest.mark.parametrize("argv,needle", [
    (["design", "--identify", "ligaments.PC.stiffness", "--starts", "100000"], "expected at most 1000"),
    (["fit", "studies/fit_targets.csv", "--free", "ligaments.PC.stiffness", "--sample", "--walkers", "100000"],
     "expected at most 1000"),
    (["fit", "studies/fit_targets.csv", "--free", "ligaments.PC.stiffness", "--sample", "--sample-steps",
      "100000000"], "expected at most 1000000"),
    (["fit", "studies/fit_targets.csv", "--free", "ligaments.PC.stiffness", "--starts", "1_0"], "whole number"),
    (["fit", "studies/fit_targets.csv", "--free", "ligaments.PC.stiffness", "--starts", "\u0663"], "whole number"),
    (["design", "--identify", "ligaments.PC.stiffness", "--std", "force_AC=1e-320"], "noise level from 1e-100"),
    (["simulate", "--set", "simulation.t_end=abc", "--t-end", "0.01"], "simulation.t_end = 'abc'"),
    (["fit", "studies/fit_targets.csv", "--time-offset", "0,0.5"], "--time-offset 0,0.5: wider than the horizon"),
])
def test_counts_levels_and_every_value_given_are_checked(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(STUDIES.parent)
    code, err = run([*argv, "--no-plots", "--out", str(tmp_path / "o")], capsys)
    one_line_usage(code, err)
    assert needle in err and "RuntimeWarning" not in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("cell", ["-6_0", "\u0666\u0660", "1e", "0x10"])
def test_a_table_cell_is_a_csv_number_not_pythons_float_grammar(tmp_path, capsys, cell):
    table = tmp_path / "load.csv"
    table.write_text(f"t,fx,fy\n0,0,0\n0.01,{cell},0\n0.02,0,0\n")
    with pytest.raises(kd.ParameterError, match="line 3: expected numbers"):
        kd.preset("paper").updated({"load.shape": "table", "load.table": str(table)})
    targets = tmp_path / "targets.csv"
    targets.write_text(f"t,force_MC\n0.001,1.0\n0.002,{cell}\n")
    code, err = run(["fit", str(targets), "--free", "ligaments.PC.stiffness", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "is not a number" in err, err
    # What a CSV writes stays a number.
    table.write_text("t,fx,fy\n0,0,0\n0.01, -6.0e1 ,+.5\n0.02,0,0\n")
    rows = kd.preset("paper").updated({"load.shape": "table", "load.table": str(table)})["load.table"]
    assert rows[1] == [0.01, -60.0, 0.5, 0.0]


def test_an_out_whose_staging_name_would_be_too_long_is_refused_before_any_work(tmp_path, capsys):
    """A 230-character --out passed the check, ran, then failed with "File name too long": its staging folder
    .NAME.PID.XXXXXXXX.partial passes 255 bytes."""
    out = tmp_path / ("x" * 230)
    code, err = run(["simulate", "--no-plots", "--t-end", "0.01", "--out", str(out)], capsys)
    one_line_usage(code, err)
    assert "staging folder" in err and "at most 218 bytes" in err and not out.exists()
    out = tmp_path / ("x" * 218)
    code, err = run(["simulate", "--no-plots", "--t-end", "0.01", "--out", str(out)], capsys)
    assert code == 0 and json.loads((out / "summary.json").read_text())["status"] == "complete"
