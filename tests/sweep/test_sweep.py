"""Sweeps: the same numbers as simulate, on any executor, across an interruption; failed cases kept; bad specs."""

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd
from kneedae import sweep as sw
from kneedae.cli import main

SHORT = 'set = { "simulation.t_end" = 0.05 }\n'
# friction.mu x load.peak: 3000 N takes the tibial contact point off its domain at t = 0.0275 s.
GRID = SHORT + 'chunk = 3\n[grid]\n"friction.mu" = [0.0, 0.02]\n"load.peak" = [60.0, 3000.0]\n'
MONTE_CARLO = SHORT + """chunk = 3
[grid]
"friction.mu" = [0.008, 0.02]
[sample]
n = 4
seed = 7
"ligaments.MC.stiffness" = { dist = "lognormal", mean = 1.5e7, sd = 3e6, lower = 5e6 }
ligaments.initial_strain = { dist = "uniform", lower = 0.01, upper = 0.03 }
"""


def write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_a_grid_gives_the_numbers_of_simulate(tmp_path):
    result = sw.run_sweep(write(tmp_path, GRID), tmp_path / "out", workers=1, progress=False)
    table = rows(tmp_path / "out" / "cases.csv")
    assert [r["case"] for r in table] == ["0", "1", "2", "3"]
    assert [(float(r["friction.mu"]), float(r["load.peak"])) for r in table] == [
        (0.0, 60.0), (0.0, 3000.0), (0.02, 60.0), (0.02, 3000.0)]  # the last key varies fastest
    for row in table:
        overrides = {"simulation.t_end": 0.05, "friction.mu": float(row["friction.mu"]),
                     "load.peak": float(row["load.peak"])}
        try:
            sol = kd.simulate(overrides=overrides)
        except kd.SimulationError as err:
            sol = err.solution
            assert (row["status"], row["cause"]) == ("failed", err.cause) and row["detail"] == str(err)
        else:
            assert (row["status"], row["cause"], row["detail"]) == ("complete", "", "")
        summary = sol.summary()
        for name in ["contact_force"] + [f"force_{m}" for m in sol.ligaments]:
            assert float(row[f"peak_{name}"]) == summary["peak"][name]["value"]  # exactly: repr round-trips
            assert float(row[f"t_peak_{name}"]) == summary["peak"][name]["time"]
        assert float(row["min_flexion_deg"]) == summary["min_flexion_deg"]["value"]
        assert float(row["t_min_flexion_deg"]) == summary["min_flexion_deg"]["time"]
        assert float(row["t_end"]) == summary["t_end"]
    assert result.status == {"complete": 2, "failed": 2} and result.causes == {"domain": 2}
    assert "complete 2, failed 2 (domain 2)" in result.report()
    assert result.sensitivity is None  # a grid alone has no Monte Carlo summary


def test_the_cases_do_not_depend_on_chunking(tmp_path):
    one = sw.load_spec(write(tmp_path, MONTE_CARLO))
    other = sw.load_spec(write(tmp_path, MONTE_CARLO.replace("chunk = 3", "chunk = 5"), "b.toml"))
    assert [one.case(i) for i in range(one.n_cases)] == [other.case(i) for i in range(other.n_cases)]
    assert one.n_cases == 8 and one.n_chunks == 3 and other.n_chunks == 2
    assert one.digest() != other.digest()  # chunking is part of an output folder's identity
    # every grid point gets the same draws (common random numbers); draws within their bounds
    assert one.case(0)["ligaments.MC.stiffness"] == one.case(4)["ligaments.MC.stiffness"]
    assert all(one.case(i)["ligaments.MC.stiffness"] >= 5e6 for i in range(8))
    assert all(0.01 <= one.case(i)["ligaments.initial_strain"] <= 0.03 for i in range(8))


def test_the_distributions_draw_what_they_say():
    base = kd.preset()
    spec = sw.parse_spec({"sample": {"n": 20000, "seed": 3,
                                     "friction.mu": {"dist": "normal", "mean": 0.01, "sd": 0.002},
                                     "body.mass": {"dist": "lognormal", "mean": 70.0, "sd": 10.0},
                                     "load.peak": {"dist": "normal", "mean": 60.0, "sd": 20.0, "lower": 50.0,
                                                   "upper": 70.0}}})
    assert spec.base == base
    mu, mass, peak = spec.draws.T
    assert abs(mu.mean() - 0.01) < 5e-5 and abs(mu.std() - 0.002) < 5e-5
    assert abs(mass.mean() - 70.0) < 0.3 and abs(mass.std() - 10.0) < 0.3 and mass.min() > 0
    assert 50.0 <= peak.min() and peak.max() <= 70.0 and abs(peak.mean() - 60.0) < 0.2


@pytest.mark.slow
def test_dask_local_cluster_and_local_processes_give_identical_tables(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = write(tmp_path, MONTE_CARLO)
    sw.run_sweep(spec, tmp_path / "local", workers=2, progress=False)
    # a worker inside this process, its two threads solving side by side (and beside this one's cache)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                  host="127.0.0.1", protocol="tcp") as cluster:  # loopback TCP, as a real cluster
        result = sw.run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert "Dask scheduler" in result.executor
    local, dask = (tmp_path / "local" / "cases.csv").read_bytes(), (tmp_path / "dask" / "cases.csv").read_bytes()
    assert local == dask and len(rows(tmp_path / "dask" / "cases.csv")) == 8
    assert (tmp_path / "local" / "sensitivity.csv").read_bytes() == (tmp_path / "dask" / "sensitivity.csv").read_bytes()


@pytest.mark.slow
def test_a_threaded_dask_worker_process_gives_the_table_of_one_local_process(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = write(tmp_path, MONTE_CARLO)  # 3 chunks: the worker's two threads run chunks at the same time
    sw.run_sweep(spec, tmp_path / "local", workers=1, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None,
                                  host="127.0.0.1", protocol="tcp") as cluster:  # a real worker process
        assert list(cluster.scheduler_info["workers"].values())[0]["nthreads"] == 2
        result = sw.run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert "(2 worker threads at start)" in result.executor
    local, dask = (tmp_path / "local" / "cases.csv").read_bytes(), (tmp_path / "dask" / "cases.csv").read_bytes()
    assert local == dask and len(rows(tmp_path / "dask" / "cases.csv")) == 8


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_an_interrupted_sweep_resumes_to_the_same_table(tmp_path):
    spec = write(tmp_path, MONTE_CARLO)
    sw.run_sweep(spec, tmp_path / "whole", workers=1, progress=False)

    def stop_after_two(index):
        if index == 1:
            raise KeyboardInterrupt

    with pytest.raises(sw.SweepInterrupted, match="2 of 3 chunks are saved"):
        sw.run_sweep(spec, tmp_path / "cut", workers=1, progress=False, on_chunk=stop_after_two)
    assert not (tmp_path / "cut" / "cases.csv").exists()
    with pytest.raises(sw.SweepError, match="already holds a sweep; pass resume=True"):
        sw.run_sweep(spec, tmp_path / "cut", workers=1, progress=False)
    seen = []
    result = sw.run_sweep(spec, tmp_path / "cut", workers=1, progress=False, resume=True, on_chunk=seen.append)
    assert seen == [2] and result.resumed_chunks == 2
    assert (tmp_path / "cut" / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()
    assert [int(r["case"]) for r in rows(tmp_path / "cut" / "cases.csv")] == list(range(8))


def test_a_spec_given_as_a_mapping_is_the_file_s_spec_and_its_toml_resumes_it(tmp_path):
    import tomllib

    from kneedae.sweep.spec import as_spec

    file = write(tmp_path, MONTE_CARLO)
    sw.run_sweep(file, tmp_path / "file", workers=1, progress=False, plots=False)
    mapping = tomllib.loads(MONTE_CARLO)
    sw.run_sweep(mapping, tmp_path / "mapping", workers=1, progress=False, plots=False)
    assert (tmp_path / "mapping" / "cases.csv").read_bytes() == (tmp_path / "file" / "cases.csv").read_bytes()
    written = tmp_path / "mapping" / "spec.toml"
    assert tomllib.loads(written.read_text()) == mapping
    assert sw.load_spec(written).digest() == as_spec(mapping).digest() == sw.load_spec(file).digest()
    for bad, needle in ((None, "expected a SweepSpec, the path of a spec file, or a mapping"),
                        ({"sample": {"n": object()}}, "is not a TOML value"),
                        ({"sample": {"n": 4, "seed": 1, "body.mas": {"dist": "uniform", "lower": 1, "upper": 2}}},
                         "did you mean body.mass")):
        with pytest.raises(kd.KneedaeError, match=needle) as err:
            sw.run_sweep(bad, tmp_path / "bad", workers=1, progress=False)
        assert "\n" not in str(err.value) and not (tmp_path / "bad").exists()


def test_a_case_s_message_reads_the_same_from_the_command_line_in_any_process(tmp_path, capsys):
    """A case's advice is worded as the spec's keys are (simulation.dt=H), not as the command line's flags, so that
    cases.csv is the same whether its chunks ran in the command's process or in a worker's."""
    spec = write(tmp_path, 'set = { "simulation.t_end" = 0.05 }\n[solver]\ndt = 1e-3\n')  # a step too coarse
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet", "--no-plots"]) == 0
    (row,) = rows(tmp_path / "o" / "cases.csv")
    assert row["status"] == "suspect" and "rerun with simulation.dt=" in row["detail"] and "--" not in row["detail"]
    capsys.readouterr()


def test_a_mapping_spec_s_toml_keeps_numpy_numbers_text_and_a_relative_base(tmp_path, monkeypatch):
    import tomllib

    from kneedae.sweep.spec import as_spec, toml_text

    monkeypatch.chdir(tmp_path)
    kd.preset("paper").save("mine.toml")
    spec = {"base": "mine.toml", "set": {"simulation.t_end": np.float64(0.02)},
            "grid": {"body.mass": np.linspace(60.0, 80.0, 2)}}
    sw.run_sweep(spec, "o", workers=1, progress=False, plots=False)
    written = tomllib.loads((tmp_path / "o" / "spec.toml").read_text())
    assert written["base"] == str(tmp_path / "mine.toml") and written["grid"]["body.mass"] == [60.0, 80.0]
    monkeypatch.chdir(tmp_path / "o")  # resumed from elsewhere, by its own spec.toml
    assert sw.run_sweep("spec.toml", ".", workers=1, progress=False, plots=False, resume=True).resumed_chunks == 1
    text = {"a": "\U0001d11e é", "é": 1, "x²": [True, -0.0, 2**70], "": {"k": 'q"\\'}}
    assert tomllib.loads(toml_text(text)) == text
    deep = inner = {}
    for _ in range(500):
        inner["a"] = {}
        inner = inner["a"]
    with pytest.raises(kd.KneedaeError, match="nested more than 32 deep"):
        as_spec(deep)


def test_resume_refuses_another_spec(tmp_path, capsys):
    spec = write(tmp_path, GRID)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet"]) == 0
    other = write(tmp_path, GRID.replace("3000.0", "2000.0"), "other.toml")
    capsys.readouterr()
    assert main(["sweep", str(other), "--out", str(tmp_path / "o"), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "was started by a different spec" in err and err.count("\n") == 1


def test_failed_cases_are_rows_with_their_cause(tmp_path):
    text = SHORT + """[grid]
"load.direction" = [[-1.0, 0.0], [0.0, 1.0]]
"load.peak" = [60.0, 2000.0]
[sample]
n = 3
seed = 3
"load.duration" = { dist = "uniform", lower = 0.0005, upper = 0.003 }
"""
    result = sw.run_sweep(write(tmp_path, text), tmp_path / "out", workers=1, progress=False)
    table = rows(tmp_path / "out" / "cases.csv")
    assert len(table) == 12
    short = [float(r["load.duration"]) < 10 * 1e-4 for r in table]
    assert any(short) and not all(short)
    for r, bad in zip(table, short):
        if bad:  # valid on its own, not with simulation.dt = 1e-4: a row with nan metrics, never a crash
            assert (r["status"], r["cause"]) == ("failed", "parameter")
            assert "parameter simulation.dt = 0.0001: too coarse for the pulse" in r["detail"]
            assert math.isnan(float(r["peak_contact_force"]))
    pulled = [r for r, bad in zip(table, short) if not bad and r["load.direction"] == "[0.0, 1.0]"
              and r["load.peak"] == "2000.0"]
    assert pulled and all((r["status"], r["cause"]) == ("failed", "lift-off") for r in pulled)
    assert all(float(r["t_end"]) < 0.01 for r in pulled)  # the metrics of the part computed
    assert result.causes["parameter"] == sum(short) and result.causes["lift-off"] == len(pulled)
    assert result.invalid == sum(short) and result.unexpected == 0
    # The others reach the end; a 0.5-3 ms pulse at 10-30 steps may be beyond the accuracy limits: suspect
    others = [r for r, bad in zip(table, short) if not bad and r not in pulled]
    assert all(r["status"] == "complete" or (r["status"], r["cause"]) == ("suspect", "accuracy") for r in others)


def test_a_suspect_case_is_a_row_with_its_metrics(tmp_path):
    """Newmark over 2 s: its N carries the undamped period-2h mode (the self-check fails), so the case is
    suspect, not complete; the damped default method on the same case is complete."""
    text = 'set = { "simulation.t_end" = 2.0 }\nmethod = "{m}"\n[grid]\n"friction.mu" = [0.008]\n'
    for method, status in (("newmark", "suspect"), ("generalized-alpha", "complete")):
        out = tmp_path / method
        result = sw.run_sweep(write(tmp_path, text.replace("{m}", method)), out, workers=1, progress=False)
        (row,) = rows(out / "cases.csv")
        assert row["status"] == status and float(row["t_end"]) == 2.0 and float(row["peak_contact_force"]) > 0
        assert row["cause"] == ("self-check" if status == "suspect" else "")
        assert result.status[status] == 1 and not result.causes
        assert ("suspect 1" in result.report()) == (status == "suspect")


def test_cases_invalid_together_make_the_command_fail_after_the_sweep(tmp_path, capsys):
    text = SHORT + '[sample]\nn = 3\nseed = 3\n"load.duration" = { dist = "uniform", lower = 0.0005, upper = 0.003 }\n'
    assert main(["sweep", str(write(tmp_path, text)), "--out", str(tmp_path / "o"), "--workers", "1",
                 "--quiet"]) == 1
    out = capsys.readouterr()
    assert "complete 2, failed 1 (parameter 1)" in out.out
    assert out.err.count("\n") == 1 and "1 of 3 cases have parameter values that are invalid together" in out.err
    assert len(rows(tmp_path / "o" / "cases.csv")) == 3  # the sweep itself is finished, every case a row


def test_trajectories_one_file_per_chunk(tmp_path):
    text = GRID.replace("chunk = 3", "chunk = 3\ntrajectories = true")
    sw.run_sweep(write(tmp_path, text), tmp_path / "out", workers=1, progress=False)
    files = sorted((tmp_path / "out" / "trajectories").glob("*.npz"))
    assert [f.name for f in files] == ["chunk_00000.npz", "chunk_00001.npz"]
    with np.load(files[0]) as data:
        assert sorted(data.files) == ["case_00000000", "case_00000001", "case_00000002", "columns"]
        sol = kd.simulate(overrides={"simulation.t_end": 0.05, "friction.mu": 0.0, "load.peak": 60.0})
        assert list(data["columns"]) == sol.trajectory_columns
        np.testing.assert_array_equal(data["case_00000000"], sol.trajectory())
        assert data["case_00000001"].shape[0] < sol.trajectory().shape[0]  # the failed case, up to its stop


def test_standardised_regression_coefficients():
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.normal(0, 1, 500), rng.normal(5, 3, 500)])
    src, r2 = sw.standardised_regression(x, 2 * x[:, 0] - x[:, 1])
    sd = np.hypot(2 * x[:, 0].std(), x[:, 1].std())  # about: the inputs are nearly independent
    np.testing.assert_allclose(src, [2 * x[:, 0].std() / sd, -x[:, 1].std() / sd], rtol=0.05)
    assert r2 == pytest.approx(1.0)
    src, r2 = sw.standardised_regression(x, np.full(500, 3.0))
    assert np.isnan(src).all() and np.isnan(r2)


def test_a_monte_carlo_writes_its_sensitivity(tmp_path, capsys):
    spec = write(tmp_path, MONTE_CARLO)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1"]) == 0
    out = capsys.readouterr()
    assert "sweep [" in out.err and "cases/s" in out.err
    assert "complete 8, failed 0" in out.out and "standardised regression coefficients over 8" in out.out
    table = rows(tmp_path / "o" / "sensitivity.csv")
    assert table[0]["output"] == "peak_contact_force"
    assert set(table[0]) == {"output", "n_cases", "r2", "src_friction.mu", "src_ligaments.MC.stiffness",
                             "src_ligaments.initial_strain"}
    assert (tmp_path / "o" / "sensitivity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = (tmp_path / "o" / "cases.csv").read_bytes()

    # --no-plots: the same tables, and the earlier figure gone (nothing left that this run did not make)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1", "--resume", "--quiet",
                 "--no-plots"]) == 0
    assert "sensitivity.png" not in capsys.readouterr().out
    assert (tmp_path / "o" / "cases.csv").read_bytes() == first
    assert rows(tmp_path / "o" / "sensitivity.csv") == table
    assert not (tmp_path / "o" / "sensitivity.png").exists()


BAD_SPECS = [
    ("bogus = 1\n", "bogus = 1: unknown key"),
    ('[sample]\nn = 5\nseed = 1\n"friction.mu" = { dist = "gamma", mean = 1 }\n',
     "sample.friction.mu.dist = 'gamma': unknown distribution"),
    ('[sample]\nn = 5\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.02, upper = 0.01 }\n',
     "sample.friction.mu.lower = 0.02: must be below upper = 0.01"),
    ('[sample]\nn = 5\nseed = 1\n"friction.mu" = { dist = "normal", mean = 0.01 }\n',
     "sample.friction.mu.sd = None: missing"),
    ('[sample]\nn = 5\nseed = 1\n"friction.mu" = { mean = 0.01, sd = 0.001 }\n',
     "sample.friction.mu.dist = None: missing; choose normal, lognormal, uniform"),
    ('[sample]\nn = 5\n"friction.mu" = { dist = "normal", mean = 0.01, sd = 0.001 }\n',
     "sample.seed = None: missing"),
    ('[sample]\nn = 5\nseed = 1\n"friction.mu" = 0.01\n', "sample.friction.mu = 0.01: expected a distribution"),
    ('[grid]\n"friction.nu" = [0.01]\n', "grid.friction.nu = [0.01]: unknown parameter key 'friction.nu'"),
    ('[grid]\n"friction.mu" = 0.01\n', "grid.friction.mu = 0.01: expected a non-empty list"),
    ('[grid]\n"friction.mu" = [0.01, -1.0]\n', "grid.friction.mu = -1.0: must be >= 0"),
    ('base = "nope.toml"\n', "base = 'nope.toml': no such preset and no parameter file"),
    ('method = "euler"\n', "method = 'euler': unknown method"),
    ('[solver]\nmethod = "idas"\n', "solver.method = 'idas': the method is the spec's own key"),
    ('[solver]\nstep = 1e-4\n', "solver = {'step': 0.0001}: not accepted by method 'generalized-alpha'"),
    ('chunk = 0\n', "chunk = 0: expected a whole number >= 1"),
    ('set = { "body.mass" = -1 }\n', "base case: parameter body.mass = -1.0: must be >= 1"),
    ("[grid\n", "not valid TOML"),
    ('[sample]\nn = 0\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n',
     "sample.n = 0: expected a whole number >= 1"),
    ('[sample]\nn = 5\nseed = -1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n',
     "sample.seed = -1: expected a whole number >= 0"),
    ('[sample]\nn = 5\nseed = 1\n"friction.mu" = { dist = "normal", mean = 0.01, sd = -0.1 }\n',
     "sample.friction.mu.sd = -0.1: must be positive"),
    ('[grid]\n"friction.mu" = ["high"]\n', "grid.friction.mu = 'high': expected a number"),
    # one draw of the 20 goes below 0: the spec is wrong before any case runs
    ('[sample]\nn = 20\nseed = 1\n"friction.mu" = { dist = "normal", mean = 0.01, sd = 0.006 }\n',
     "sample.friction.mu = -0.00"),
    ('base = "broken.toml"\n', "base = 'broken.toml': not valid TOML"),
]


@pytest.mark.parametrize("text,needle", BAD_SPECS)
def test_a_bad_spec_is_one_line(tmp_path, capsys, text, needle):
    write(tmp_path, "[femur\n", "broken.toml")
    spec = write(tmp_path, text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    out = capsys.readouterr()
    assert needle in out.err, out.err
    assert out.err.startswith("kneedae: error: ") and out.err.count("\n") == 1 and out.out == ""
    assert not (tmp_path / "o").exists()


def test_a_missing_spec_file_without_traceback(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "missing.toml"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err == "kneedae: error: sweep spec: file = 'missing.toml': cannot read (No such file or directory)\n"
    assert not (tmp_path / "results").exists()


def test_scheduler_without_dask_says_what_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    spec = write(tmp_path, GRID)
    assert main(["sweep", str(spec), "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == "kneedae: error: --scheduler needs dask.distributed, which is not installed: " \
                  "pip install '.[dask]' in a copy of kneedae (or pip install 'dask[distributed]')\n"
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_chunk_lost_before_the_table_is_assembled_is_redone_by_resume(tmp_path):
    spec = write(tmp_path, MONTE_CARLO)
    sw.run_sweep(spec, tmp_path / "whole", workers=1, progress=False)
    out = tmp_path / "cut"

    def lose_the_first(index):
        if index == 2:
            sw.chunk_path(out, 0).unlink()

    with pytest.raises(sw.SweepAborted, match="chunk_00000.csv: cannot read"):
        sw.run_sweep(spec, out, workers=1, progress=False, on_chunk=lose_the_first)
    assert not (out / "cases.csv").exists() and not list(out.glob(".*tmp*"))
    seen = []
    sw.run_sweep(spec, out, workers=1, progress=False, resume=True, on_chunk=seen.append)
    assert seen == [0]
    assert (out / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()


def whole_and_cut(tmp_path, text=GRID):
    """A spec, its sweep run whole in ``whole`` and again in ``cut`` (to be damaged, then resumed)."""
    spec = write(tmp_path, text)
    sw.run_sweep(spec, tmp_path / "whole", workers=1, progress=False)
    shutil.copytree(tmp_path / "whole", tmp_path / "cut")
    return spec, tmp_path / "cut"


def resume_redoes(spec, out, caplog):
    """Resume ``out``; the chunks it ran and the warning lines it logged."""
    seen = []
    caplog.clear()
    with caplog.at_level("WARNING", logger="kneedae"):
        sw.run_sweep(spec, out, workers=1, progress=False, resume=True, on_chunk=seen.append)
    return seen, [r.getMessage() for r in caplog.records]


def test_every_chunk_carries_the_checksum_of_its_bytes(tmp_path):
    import hashlib

    out = whole_and_cut(tmp_path, GRID.replace("chunk = 3", "chunk = 3\ntrajectories = true"))[1]
    record = sw.record_path(out, 1).read_text().splitlines()
    assert record == [f"{hashlib.sha256(sw.chunk_path(out, 1).read_bytes()).hexdigest()}  chunk_00001.csv",
                      f"{hashlib.sha256(sw.store.identity_path(out, 1).read_bytes()).hexdigest()}  chunk_00001.json",
                      f"{hashlib.sha256(sw.trajectory_path(out, 1).read_bytes()).hexdigest()}  "
                      "../trajectories/chunk_00001.npz"]
    identity = json.loads(sw.store.identity_path(out, 1).read_text())
    assert identity["spec"] == sw.load_spec(tmp_path / "spec.toml").digest() and len(identity["inputs"]) == 64


def _foreign_chunk(tmp_path, index=1):
    """Chunk ``index`` of a sweep of another spec (the same keys, columns and case numbers, one other value)."""
    other = tmp_path / "other"
    other.mkdir()
    sw.run_sweep(write(other, GRID.replace("[0.0, 0.02]", "[0.0, 0.03]")), other / "out", workers=1, progress=False)
    return [sw.chunk_path(other / "out", index), sw.store.identity_path(other / "out", index),
            sw.record_path(other / "out", index)]


def test_resume_redoes_a_chunk_copied_from_another_specs_sweep(tmp_path, caplog):
    spec, out = whole_and_cut(tmp_path)
    for path in _foreign_chunk(tmp_path):
        shutil.copy(path, out / "chunks" / path.name)
    seen, lines = resume_redoes(spec, out, caplog)
    assert seen == [1] and len(lines) == 1 and "chunk_00001.csv: was made by another spec" in lines[0]
    assert (out / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()


def test_a_foreign_chunk_with_this_specs_record_is_found_by_its_inputs(tmp_path, caplog):
    import hashlib

    spec, out = whole_and_cut(tmp_path)
    csv_path = _foreign_chunk(tmp_path)[0]
    data = csv_path.read_bytes()  # its rows, this chunk's record of identity, checksums made to match
    sw.chunk_path(out, 1).write_bytes(data)
    identity = sw.store.identity_path(out, 1).read_bytes()
    sw.record_path(out, 1).write_text(f"{hashlib.sha256(data).hexdigest()}  chunk_00001.csv\n"
                                      f"{hashlib.sha256(identity).hexdigest()}  chunk_00001.json\n")
    seen, lines = resume_redoes(spec, out, caplog)
    assert seen == [1] and len(lines) == 1 and "case 3 has friction.mu = 0.03, this spec's is 0.02" in lines[0]
    assert (out / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()


def test_a_foreign_chunk_copied_in_before_assembly_is_never_taken_in(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, GRID)
    foreign = _foreign_chunk(tmp_path)
    out = tmp_path / "o"
    real = sw.store.assemble

    def copy_then_assemble(spec, out, keep=()):
        for path in foreign:
            shutil.copy(path, out / "chunks" / path.name)
        return real(spec, out, keep)

    monkeypatch.setattr(sw.store, "assemble", copy_then_assemble)
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "chunk_00001.csv: was made by another spec" in err
    assert not (out / "cases.csv").exists()


@pytest.mark.parametrize("damage,reason", [
    (lambda p: p.write_bytes(p.read_bytes().replace(b"\n3,0.02,", b"\n3,0.03,")), "do not match its checksum"),
    (lambda p: p.write_bytes(b"\x00\xff\xfe binary \x80" * 50), "do not match its checksum"),
    (lambda p: p.unlink(), "cannot read (No such file or directory)"),
    (lambda p: p.with_suffix(".sha256").unlink(), "no checksum record"),
    (lambda p: p.with_suffix(".sha256").write_bytes(b"\xff" * 9000), "cannot read the checksum record"),
])
def test_resume_reports_and_redoes_a_damaged_chunk(tmp_path, caplog, damage, reason):
    spec, out = whole_and_cut(tmp_path)
    damage(sw.chunk_path(out, 1))
    seen, lines = resume_redoes(spec, out, caplog)
    assert seen == [1] and len(lines) == 1 and reason in lines[0] and "chunk_0000" in lines[0], lines
    assert lines[0].endswith("; redoing the chunk") and "\n" not in lines[0]
    assert (out / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()
    assert resume_redoes(spec, out, caplog) == ([], [])  # verified now


def test_a_chunk_edited_with_its_checksum_but_not_its_cases_is_redone(tmp_path, caplog):
    import hashlib

    spec, out = whole_and_cut(tmp_path)
    path = sw.chunk_path(out, 1)
    data = path.read_bytes().replace(b"\n3,", b"\n2,")
    path.write_bytes(data)
    sw.record_path(out, 1).write_text(f"{hashlib.sha256(data).hexdigest()}  {path.name}\n")
    seen, lines = resume_redoes(spec, out, caplog)
    assert seen == [1] and len(lines) == 1 and "holds cases [2]" in lines[0]
    assert (out / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()


def test_a_damaged_trajectory_file_is_redone(tmp_path, caplog):
    spec, out = whole_and_cut(tmp_path, GRID.replace("chunk = 3", "chunk = 3\ntrajectories = true"))
    sw.trajectory_path(out, 0).write_bytes(b"PK not an npz")
    seen, lines = resume_redoes(spec, out, caplog)
    assert seen == [0] and len(lines) == 1 and "chunk_00000.npz: its bytes do not match" in lines[0]
    assert sw.trajectory_path(out, 0).read_bytes() == sw.trajectory_path(tmp_path / "whole", 0).read_bytes()


def test_many_damaged_chunks_are_reported_in_a_bounded_number_of_lines(tmp_path, caplog):
    spec, out = whole_and_cut(tmp_path, GRID.replace("chunk = 3", "chunk = 1").replace(
        '"load.peak" = [60.0, 3000.0]', '"load.peak" = [60.0, 70.0, 80.0, 90.0, 100.0, 110.0]'))
    for k in range(12):
        sw.chunk_path(out, k).write_text("case\n")
    seen, lines = resume_redoes(spec, out, caplog)
    assert sorted(seen) == list(range(12)) and len(lines) == sw.store.REPORTED + 1
    assert lines[-1].startswith("kneedae: 2 more saved chunks fail their check (the first chunk_00010.csv)")


def test_a_chunk_damaged_before_the_table_is_assembled_is_never_taken_in(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, GRID)
    out = tmp_path / "o"
    real = sw.store.assemble

    def damage_then_assemble(spec, out, keep=()):
        sw.chunk_path(out, 1).write_bytes(b"\x00\xff\xfe")
        return real(spec, out, keep)

    monkeypatch.setattr(sw.store, "assemble", damage_then_assemble)
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "chunk_00001.csv: its bytes do not match its checksum" in err
    assert "cases.csv not written, run again with --resume to redo the chunk" in err
    assert not (out / "cases.csv").exists() and not list(out.glob(".*tmp*"))


@pytest.mark.parametrize("state", [b'{"digest": "abc', b"\x00\xff\xfe\x80", b"[1, 2]", b'{"cases": 4}', b"[" * 100000,
                                   b'{"digest": 7}'])
@pytest.mark.parametrize("resume", [True, False])
def test_a_garbled_sweep_json_is_called_garbled(tmp_path, capsys, state, resume):
    spec = write(tmp_path, GRID)
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    (out / "sweep.json").write_bytes(state)
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"] + ["--resume"] * resume) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"kneedae: error: {out / 'sweep.json'} is unreadable or garbled (") and err.count("\n") == 1
    assert f"remove {out} to start again, or choose another --out" in err and "different spec" not in err


NINE_KEYS = [f"ligaments.{m}.stiffness" for m in ("MC", "LC", "AC", "PC")] + [
    "load.peak", "body.mass", "friction.mu", "load.duration", "simulation.t_end"]
TEN = "[" + ", ".join(str(float(k)) for k in range(10)) + "]"
TOO_MUCH = [
    ("[grid]\n" + "".join(f'"{key}" = {TEN}\n' for key in NINE_KEYS),
     "grid = 1000000000: points (cases), more than the limit of 10000000 cases in one sweep"),
    ('[sample]\nn = 1000000000\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n',
     "sample.n = 1000000000: more than the limit of 10000000 draws"),
    (f'[grid]\n"friction.mu" = {TEN}\n"load.peak" = {TEN}\n[sample]\nn = 200000\nseed = 1\n'
     '"body.mass" = { dist = "uniform", lower = 60.0, upper = 80.0 }\n',
     "grid = 100: points x 200000 draws = 20000000 cases, more than the limit of 10000000"),
    ("[sample]\nn = 9000000\nseed = 1\n" + "".join(f'"ligaments.{m}.stiffness" = {{ dist = "uniform", lower = 1e7, '
                                                   'upper = 2e7 }\n' for m in "MC LC AC PC MC2 LC2".split()),
     "sample.n = 9000000: 9000000 draws of 6 keys are 54000000 numbers, more than the limit of 50000000"),
    ('chunk = 1\n[sample]\nn = 200000\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n',
     "chunk = 1: makes 200000 chunks of the 200000 cases, more than the limit of 100000; give chunk >= 2"),
    ("chunk = 1000000\n", "chunk = 1000000: more than the limit of 100000 cases in a chunk"),
]


@pytest.mark.parametrize("text,needle", TOO_MUCH)
def test_unbounded_work_is_refused_before_any(tmp_path, capsys, monkeypatch, text, needle):
    monkeypatch.setattr(sw.spec, "draw", None)  # never reached: nothing is drawn (or allocated)
    monkeypatch.setattr(sw.spec, "_valid_alone", None)  # nor any value checked
    assert main(["sweep", str(write(tmp_path, text)), "--out", str(tmp_path / "o")]) == 2
    out = capsys.readouterr()
    assert needle in out.err and out.err.count("\n") == 1 and out.out == ""
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("make,needle", [
    (lambda p: p.write_bytes(b"#" * (1 << 20) + b"\n"), "larger than the limit of 1048576 bytes (1 MiB)"),
    (lambda p: p.write_bytes(b'chunk = 3\n\xff\xfe[grid]\n'), "not UTF-8 text (byte 10), so not a TOML spec"),
    (lambda p: p.write_bytes(b"chunk = 3\x00\n"), "not valid TOML"),
    (lambda p: p.mkdir(), "cannot read (Is a directory)"),
    (lambda p: p.symlink_to("/dev/zero"), "is a device, not a regular file; give a file"),
])
def test_a_spec_file_that_is_not_a_spec_is_one_line(tmp_path, capsys, make, needle):
    make(tmp_path / "spec.toml")
    assert main(["sweep", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.startswith("kneedae: error: sweep spec: file = ") and err.count("\n") == 1


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_sweep_dev_zero_is_refused_without_reading_it(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "kneedae", "sweep", "/dev/zero"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=PROCESS_EXIT_TIMEOUT)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == ("kneedae: error: sweep spec: file = '/dev/zero': is a device, not a regular file; "
                           "give a file\n")


def test_an_out_that_is_a_file_is_one_line(tmp_path, capsys):
    spec = write(tmp_path, GRID)
    (tmp_path / "f").write_text("a file")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "f"), "--quiet"]) == 2
    assert capsys.readouterr().err == f"kneedae: error: --out {str(tmp_path / 'f')!r} is a file, not a folder; " \
                                      "choose another --out\n"
    assert main(["sweep", str(spec), "--out", str(tmp_path / "f" / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"kneedae: error: cannot write into --out {str(tmp_path / 'f' / 'o')!r} (") and \
        "Not a directory)" in err and err.count("\n") == 1
    assert (tmp_path / "f").read_text() == "a file"


def read_only(monkeypatch, folder):
    """Writes into ``folder`` fail as in a read-only folder (chmod does not stop root)."""
    real = sw.store.tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        if Path(kwargs["dir"]) == folder:
            raise PermissionError(13, "Permission denied", str(folder / kwargs["prefix"]))
        return real(*args, **kwargs)

    if os.geteuid() == 0:
        monkeypatch.setattr(sw.store.tempfile, "mkstemp", mkstemp)
    else:
        folder.chmod(0o555)


def test_a_read_only_output_folder_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    spec, out = whole_and_cut(tmp_path)
    sw.record_path(out, 1).unlink()  # a chunk to redo
    read_only(monkeypatch, out / "chunks")
    try:
        assert main(["sweep", str(spec), "--out", str(out), "--resume", "--quiet"]) == 2
    finally:
        (out / "chunks").chmod(0o755)
    err = capsys.readouterr().err
    assert err == f"kneedae: error: cannot write into --out {str(out)!r} ({out / 'chunks'}: Permission denied)\n"


_FULL: set = set()


def fill_the_disk(path, monkeypatch=None):
    """Make the writes of ``path`` in this process meet a full disk (their temporary file is /dev/full)."""
    from kneedae import files

    _FULL.add(Path(path))
    if monkeypatch is not None:
        real = files.tempfile.mkstemp

        def mkstemp(prefix="", suffix="", dir=None):
            if any(prefix == files.temporary_prefix(p) and Path(dir) == p.parent for p in _FULL):
                return os.open("/dev/full", os.O_WRONLY), os.path.join(dir, prefix + "full" + suffix)
            return real(prefix=prefix, suffix=suffix, dir=dir)

        _FULL.clear()
        _FULL.add(Path(path))
        monkeypatch.setattr(files.tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize("name", ["chunks/chunk_00001.csv", "chunks/chunk_00001.sha256", "cases.csv"])
def test_a_full_disk_stops_the_sweep_in_one_line_and_resume_finishes_it(tmp_path, capsys, monkeypatch, name):
    spec = write(tmp_path, GRID)
    sw.run_sweep(spec, tmp_path / "whole", workers=1, progress=False)
    out = tmp_path / "o"
    real = sw.store.save_chunk

    fill_the_disk(tmp_path / "nothing", monkeypatch)

    def full_from_the_second(spec, out, result):
        if result.index == 1:
            fill_the_disk(out / name)
        real(spec, out, result)

    monkeypatch.setattr(sw.store, "save_chunk", full_from_the_second)
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    out_err = capsys.readouterr()
    assert out_err.out == "" and out_err.err == (
        f"kneedae: sweep stopped: {out / name}: No space left on device; the sweep stopped, its finished chunks "
        f"are saved in {out}: run the same command with --resume once that is fixed\n")
    assert not list(out.rglob(".*tmp*")) and not (out / "cases.csv").exists()
    monkeypatch.setattr(sw.store, "save_chunk", real)
    _FULL.clear()
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--quiet"]) == 0
    assert (out / "cases.csv").read_bytes() == (tmp_path / "whole" / "cases.csv").read_bytes()


def test_a_full_disk_before_the_sweep_starts_is_an_error(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, GRID)
    (tmp_path / "o").mkdir()
    fill_the_disk(tmp_path / "o" / "spec.toml", monkeypatch)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert capsys.readouterr().err == f"kneedae: error: cannot write into --out {str(tmp_path / 'o')!r} " \
                                      f"({tmp_path / 'o' / 'spec.toml'}: No space left on device)\n"


needs_sigterm = pytest.mark.skipif(not hasattr(signal, "SIGTERM") or signal.getsignal(signal.SIGTERM)
                                   is not signal.SIG_DFL, reason="SIGTERM has a handler of its own here")


@needs_sigterm
def test_sigterm_stops_the_sweep_as_ctrl_c_does(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, MONTE_CARLO)
    real = sw.store.save_chunk

    def terminated_while_saving(spec, out, result):
        if result.index == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # held till the chunk is saved whole
        real(spec, out, result)

    monkeypatch.setattr(sw.store, "save_chunk", terminated_while_saving)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet"]) == 143
    assert capsys.readouterr().err == f"kneedae: terminated (SIGTERM): 2 of 3 chunks are saved in {tmp_path / 'o'}; " \
                                      "run the same command with --resume to finish\n"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # given back
    assert sw.store.prepare(sw.load_spec(spec), tmp_path / "o", resume=True) == {0, 1}  # whole and verified


def children(pid):
    """The live processes whose parent is ``pid``, from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, ppid = stat.read_text().rpartition(")")[2].split()[:2]
        except (OSError, ValueError):
            continue
        if int(ppid) == pid and state != "Z":
            found.append(int(stat.parent.name))
    return found


def running(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


#: How long a test waits for processes that must end before it calls them hung (a timeout, not a measurement).
#: How long a test waits for a process to reach a state (a chunk saved, a process gone, a pipe closed) before it
#: calls the process hung: a guard against a hang, never a measure of speed.
PROCESS_EXIT_TIMEOUT = 600


def gone_within(pids, seconds):
    """Seconds until none of ``pids`` runs (a zombie has ended), or None after ``seconds``."""
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        if not any(running(p) for p in pids):
            return time.monotonic() - start
        time.sleep(0.05)
    return None


LONG = ('set = { "simulation.t_end" = 0.2 }\nchunk = 5\n[sample]\nn = 2000\nseed = 1\n'
        '"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.02 }\n')


def start_long_sweep(tmp_path):
    """A ``kneedae sweep --workers 2`` process busy with LONG, once it has saved a chunk; and its children."""
    proc = subprocess.Popen([sys.executable, "-m", "kneedae", "sweep", str(write(tmp_path, LONG)), "--out",
                             str(tmp_path / "o"), "--workers", "2", "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + PROCESS_EXIT_TIMEOUT
    while not sw.record_path(tmp_path / "o", 0).exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    kids = children(proc.pid)
    assert proc.poll() is None and len(kids) == 3, kids  # two workers and multiprocessing's resource tracker
    return proc, kids


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux's /proc")


@pytest.mark.slow
@needs_proc
def test_the_workers_end_when_the_sweep_process_is_killed(tmp_path):
    proc, kids = start_long_sweep(tmp_path)
    proc.kill()
    proc.wait(PROCESS_EXIT_TIMEOUT)
    assert gone_within(kids, PROCESS_EXIT_TIMEOUT) is not None, [p for p in kids if running(p)]


@pytest.mark.slow
@needs_proc
def test_sigterm_stops_the_workers_and_keeps_the_finished_chunks(tmp_path):
    proc, kids = start_long_sweep(tmp_path)
    proc.terminate()
    out, err = proc.communicate(timeout=PROCESS_EXIT_TIMEOUT)
    assert proc.returncode == 143 and out == "" and err.count("\n") == 1, err
    saved = len(list((tmp_path / "o" / "chunks").glob("*.sha256")))
    assert err == f"kneedae: terminated (SIGTERM): {saved} of 400 chunks are saved in {tmp_path / 'o'}; run the " \
                  "same command with --resume to finish\n"
    assert gone_within(kids, PROCESS_EXIT_TIMEOUT) is not None
    spec = sw.load_spec(tmp_path / "spec.toml")
    assert len(sw.store.prepare(spec, tmp_path / "o", resume=True)) == saved  # each saved whole


@pytest.mark.slow
@needs_proc
def test_a_worker_whose_parent_is_gone_ends_without_the_parent_death_signal(tmp_path):
    # the middle process starts a watcher of itself (no prctl there), reports its pid, and is killed
    # (the parent is read before saying "watching": the kill may come at once after it)
    watcher = "import os, sys; from kneedae import workers; parent = os.getppid(); " \
              "print('watching', flush=True); workers.watch_parent(parent)"
    middle = subprocess.Popen([sys.executable, "-c", "import subprocess, sys, time; "
                               f"w = subprocess.Popen([sys.executable, '-c', {watcher!r}]); print(w.pid, flush=True); "
                               "time.sleep(120)"], stdout=subprocess.PIPE, text=True)
    pid = int(middle.stdout.readline())
    assert middle.stdout.readline() == "watching\n" and running(pid)
    middle.kill()
    middle.wait(PROCESS_EXIT_TIMEOUT)
    assert gone_within([pid], PROCESS_EXIT_TIMEOUT) is not None  # it ends (within a timeout; its speed is not held)


@pytest.mark.slow
def test_the_no_compiler_warning_is_said_once_for_a_sweep(tmp_path):
    spec = write(tmp_path, GRID.replace("chunk = 3", "chunk = 1").replace("[60.0, 3000.0]", "[50.0, 60.0, 70.0]"))
    proc = subprocess.run([sys.executable, "-m", "kneedae", "sweep", str(spec), "--out", str(tmp_path / "o"),
                           "--workers", "2", "--quiet"], capture_output=True, text=True, timeout=PROCESS_EXIT_TIMEOUT,
                          env={**os.environ, "CC": "no-such-cc-anywhere", "KNEEDAE_COMPILE_AFTER": "0"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "kneedae: C compiler 'no-such-cc-anywhere' (from CC) not found; running uncompiled " \
                          "(slower; KNEEDAE_COMPILE=0 silences this)\n"


@pytest.mark.parametrize("text,needle", [
    ("x = " + "[" * 100000 + "]" * 100000 + "\n", "spec.toml': not a spec (nested more than 32 deep)"),
    ("[grid]\n" + "a." * 5000 + "x = [1]\n", "grid = 'dict': tables and lists nested more than 32 deep"),
    ("bogus = " + "[" * 40 + "]" * 40 + "\n", "bogus = 'list': tables and lists nested more than 32 deep"),
])
def test_a_spec_nested_too_deep_is_one_line(tmp_path, capsys, monkeypatch, text, needle):
    monkeypatch.chdir(tmp_path)  # a short path: a long one is shortened in the message
    assert main(["sweep", write(tmp_path, text).name, "--out", "o"]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_solve_many_gives_what_solve_gives(paper, model):
    cases = [paper.updated({"friction.mu": mu, "simulation.t_end": 0.02}) for mu in np.linspace(0, 0.03, 11)]
    cases[4] = cases[4].updated({"load.peak": 3000.0, "simulation.t_end": 0.05})  # an event, another grid
    for method in ("generalized-alpha", "newmark", "idas"):
        solver = kd.make_solver(method)
        many = solver.solve_many(model, cases)
        for params, sol in zip(cases, many):
            alone = solver.solve(model, params, on_failure="return")
            np.testing.assert_array_equal(sol.trajectory(), alone.trajectory())
            # whether a march ran compiled follows the cache folder's tally, which the other workers add to
            same = {k: v for k, v in sol.stats.as_dict().items() if k != "compiled"}
            assert same == {k: v for k, v in alone.stats.as_dict().items() if k != "compiled"}
            assert sol.status is alone.status and sol.events == alone.events


def test_sweep_json_records_the_versions_and_the_base_digest(tmp_path):
    from kneedae.provenance import parameters_digest, versions

    sw.run_sweep(write(tmp_path, GRID), tmp_path / "out", workers=1, progress=False)
    state = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert state["versions"] == versions()
    assert state["parameters_digest"] == parameters_digest(kd.preset().updated({"simulation.t_end": 0.05}).data)


def test_the_store_reads_its_own_files_through_the_one_bounded_reader(tmp_path):
    """A sweep's chunks and records are read as every input is: a FIFO planted in their place is refused before
    the open (which would block), a file over the bound is refused after limit + 1 bytes, a missing one is the
    open's FileNotFoundError."""
    from kneedae import files

    fifo = tmp_path / "chunk_0.sha256"
    os.mkfifo(fifo)
    with pytest.raises(files.InputError, match="FIFO"):
        files.read_limited(fifo, 4096)
    big = tmp_path / "state.json"
    big.write_bytes(b"x" * 4097)
    with pytest.raises(files.InputError, match="larger than its limit"):
        files.read_limited(big, 4096)
    with pytest.raises(FileNotFoundError):
        files.read_limited(tmp_path / "missing", 4096)
    assert not hasattr(sw.store, "read_bounded")


def test_a_sweep_that_meets_a_full_disk_before_it_starts_leaves_no_folder_behind(tmp_path, capsys, monkeypatch):
    """spec.toml cannot be written: the sweep stopped with an empty chunks/ in --out, which the next run into it
    refused ("holds chunks but no sweep.json"). The folders it made are removed; the next run goes through."""
    spec = write(tmp_path, GRID)
    out = tmp_path / "o"
    fill_the_disk(out / "spec.toml", monkeypatch)
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert not out.exists()
    monkeypatch.undo()
    _FULL.clear()
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 0


def test_a_chunk_whose_cases_pay_for_compiling_compiles_before_its_first_case(paper):
    """The default case is 2000 steps and the estimate's 1500: 15 of them pass the 50,000 steps of
    compile_after, so a chunk of that many compiles at once; a smaller one runs on the virtual machine
    until it has run the limit's worth, and a compile_after of the sweep's own is kept."""
    from kneedae import codegen
    from kneedae.sweep.cases import _compiled_when_it_pays

    assert codegen.COMPILE_AFTER == 50_000
    assert _compiled_when_it_pays(paper, {}, 15) == {"compile_after": 0}
    assert _compiled_when_it_pays(paper, {}, 14) == {}
    assert _compiled_when_it_pays(paper, {"dt": 1e-3}, 100) == {"dt": 1e-3}  # 350 steps a case
    assert _compiled_when_it_pays(paper, {"compile_after": 10**6}, 1000) == {"compile_after": 10**6}


def test_a_table_named_as_a_distributions_key_is_still_a_parameter_key(tmp_path):
    """A muscle named ``upper`` nests a table under a distribution's key: its tone is sampled, not refused as a
    distribution without ``dist``; a table of a distribution's keys with no ``dist`` is refused for that."""
    (tmp_path / "base.toml").write_text('[muscles.upper]\nbody = "tibia"\norigin = [0.0, 0.05]\n'
                                        'insertion = [0.0, -0.02]\ntone = 50.0\n')
    spec = sw.load_spec(write(tmp_path, 'base = "base.toml"\n[sample]\nn = 2\nseed = 1\n'
                                        '[sample.muscles.upper.tone]\ndist = "uniform"\nlower = 40\nupper = 60\n'))
    assert [d.key for d in spec.samples] == ["muscles.upper.tone"]
    with pytest.raises(kd.KneedaeError, match="sample.muscles.upper.tone.dist = None: missing"):
        sw.load_spec(write(tmp_path, 'base = "base.toml"\n[sample]\nn = 2\nseed = 1\n'
                                     '[sample.muscles.upper.tone]\nlower = 40\nupper = 60\n'))
