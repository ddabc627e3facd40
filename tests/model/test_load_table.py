"""Tabulated loads (load.shape = "table"): the model's linear interpolant of the rows, checked before any
work, every row a break of the one-step methods' march and a restart of IDAS."""

import numpy as np
import pytest

import kneedae as kd
from kneedae import cli
from kneedae.loads import read_table, write_table
from kneedae.model import ENGIN_EXPONENT, ENGIN_PEAK


def engin_rows(params, n):
    """The paper's pulse sampled at ``n`` times over its duration, as rows [t, fx, fy, moment]."""
    t0, peak = params["load.duration"], params["load.peak"]
    direction = np.array(params["load.direction"]) / np.linalg.norm(params["load.direction"])
    t = np.linspace(0.0, t0, n)
    f = peak * np.exp(-ENGIN_EXPONENT * (t / t0) ** 2) * np.sin(np.pi * t / t0) / ENGIN_PEAK
    return [[float(ti), float(fi * direction[0]), float(fi * direction[1]), 0.0] for ti, fi in zip(t, f)]


@pytest.fixture(scope="module")
def sampled(paper):
    return paper.updated({"load.shape": "table", "load.table": engin_rows(paper, 41)})


@pytest.mark.slow  # a new model structure: compiled once
def test_a_table_sampling_the_engin_pulse_reproduces_the_analytic_run(paper, sampled, default_run):
    """41 rows (2.5 ms apart): the interpolant is within 0.3 N of the pulse; flexion within 0.01 deg."""
    run = kd.simulate(sampled)
    assert run.t[-1] == default_run.t[-1]
    assert np.max(np.abs(run["load"] - default_run["load"])) < 0.5
    assert np.max(np.abs(run["flexion_deg"] - default_run["flexion_deg"])) < 0.01
    # The table's rows are the model's discontinuities (inside the run, not at t = 0): kinks, as it ends at 0.
    found = kd.get_model(sampled).discontinuities(sampled, 0.2)
    assert tuple(d.time for d in found) == tuple(row[0] for row in sampled["load.table"][1:])
    assert not any(d.jump for d in found[:-1])


@pytest.mark.slow
def test_idas_agrees_on_a_table(sampled):
    idas = kd.simulate(sampled, method="idas")
    damped = kd.simulate(sampled)
    assert idas.stats.segments == 41  # restarted at each row inside the run
    assert np.max(np.abs(idas["flexion_deg"] - damped["flexion_deg"])) < 0.01


def test_the_interpolant_is_linear_and_zero_outside(paper, model):
    rows = [[0.01, -20.0, 5.0, 0.5], [0.03, -60.0, -5.0, 1.5], [0.05, 10.0, 0.0, 0.0]]
    params = paper.updated({"load.shape": "table", "load.table": rows})
    m = kd.get_model(params)
    p = m.parameter_vector(params)
    q = np.zeros(3)

    def force(t):
        return np.array(m.external_load(q, t, p)[1]).ravel()

    np.testing.assert_allclose(force(0.02), [-40.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(force(0.03), [-60.0, -5.0], atol=1e-12)
    np.testing.assert_allclose(force(0.045), [-60 + 0.75 * 70, -5 + 0.75 * 5], atol=1e-12)
    np.testing.assert_allclose(force(0.005), [0.0, 0.0])
    np.testing.assert_allclose(force(0.06), [0.0, 0.0])
    # A table of the same size with other numbers is the same model: its numbers are inputs.
    other = paper.updated({"load.shape": "table", "load.table": [[0, 1, 2], [1, 3, 4], [2, 5, 6]]})
    assert kd.get_model(other) is m


def test_a_csv_table_reads_back_and_the_moment_is_optional(tmp_path, paper):
    rows = engin_rows(paper, 5)
    path = tmp_path / "load.csv"
    write_table(str(path), rows)
    assert read_table("load.table", str(path)) == rows
    (tmp_path / "short.csv").write_text("fy,t,fx\n0,0,-1\n1,0.1,-2\n")
    assert read_table("load.table", str(tmp_path / "short.csv")) == [[0.0, -1.0, 0.0, 0.0], [0.1, -2.0, 1.0, 0.0]]
    params = kd.load_parameters(overrides={"load.shape": "table", "load.table": str(path)})
    assert params["load.table"] == rows
    saved = tmp_path / "params.toml"
    params.save(saved)
    assert kd.load_parameters(saved)["load.table"] == rows  # written back inline


BAD = [
    ("t,fx,fy\n0,0,0\n0.05,-60,0\n0.04,0,0\n", "times must increase strictly"),
    ("t,fx,fy\n0,0,0\n0,-60,0\n", "times must increase strictly"),
    ("t,fx,fy\n-0.01,0,0\n0.05,-60,0\n", "the first time must be >= 0"),
    ("t,fx,fz\n0,0,0\n0.1,0,0\n", "unknown column 'fz'"),
    ("t,fx\n0,0\n0.1,0\n", "no column 'fy'"),
    ("t,fx,fy\n0,0,0\n0.1,nan,0\n", "must be finite"),
    ("t,fx,fy\n0,0,0\n0.1,1e999,0\n", "does not fit"),
    ("t,fx,fy\n0,0,0\n", "at least 2 rows"),
    ("t,fx,fy\n0,0,0\n0.02,1e300,0\n", "line 3: fx = 1e+300 N: its magnitude must be <= 100000 N"),
    ("t,fx,fy,moment\n0,0,0,0\n0.02,0,0,-2e4\n", "line 3: moment = -20000 N m: its magnitude must be <= 10000 N m"),
    ("t,fx,fy\n0,0,0\n0.1,0\n", "expected 3 values"),
    ("t,fx,fy\n" + "".join(f"{i * 1e-4},0,0\n" for i in range(1001)), "more than 1000 rows"),
]


@pytest.mark.parametrize("text, reason", BAD)
def test_a_bad_table_is_refused_naming_the_key(tmp_path, text, reason):
    path = tmp_path / "load.csv"
    path.write_text(text)
    with pytest.raises(kd.ParameterError) as err:
        kd.load_parameters(overrides={"load.shape": "table", "load.table": str(path)})
    assert err.value.key == "load.table" and reason in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("text, reason", BAD[:1] + BAD[3:4])
def test_a_bad_table_is_one_line_and_exit_2(tmp_path, capsys, text, reason):
    path = tmp_path / "load.csv"
    path.write_text(text)
    out = tmp_path / "out"
    status = cli.main(["simulate", "--set", "load.shape=table", "--set", f"load.table={path}", "--out", str(out),
                       "--no-plots"])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2 and captured.out == ""
    assert len(lines) == 1 and "load.table" in lines[0] and reason in lines[0], captured.err
    assert not out.exists()


@pytest.mark.parametrize("text, line", [
    ("t,fx,fy\n\n0,0,0\n0.05,-60,0\n0.04,0,0\n", 5),  # a blank line counts: the file's line, not a data row
    ("t,fx,fy\n0,0,0\n0.1,0\n", 3),
    ("t,fx,fy\n-0.01,0,0\n0.05,-60,0\n", 2),
    ("\nt,fx,fz\n0,0,0\n", 2),
])
def test_every_error_of_a_table_file_names_its_line_counted_from_1(tmp_path, text, line):
    path = tmp_path / "load.csv"
    path.write_text(text)
    with pytest.raises(kd.ParameterError) as err:
        kd.load_parameters(overrides={"load.shape": "table", "load.table": str(path)})
    assert f": line {line}: " in str(err.value) and "row" not in str(err.value), str(err.value)


@pytest.mark.parametrize("value, reason", [
    ([[0, 0, 0], [0.1, 0]], "a row is [t, fx, fy]"),
    ([[0, 0, 0], [0.1, "x", 0]], "expected a number"),
    ("not-a-file.csv", "cannot read"),
])
def test_bad_inline_rows_name_the_key(paper, value, reason):
    with pytest.raises(kd.ParameterError, match="load.table") as err:
        paper.updated({"load.shape": "table", "load.table": value})
    assert reason in str(err.value)


def test_a_table_jumps_where_it_starts_or_ends_away_from_zero(paper):
    rows = [[0.01, -20.0, 0.0], [0.03, -60.0, 0.0], [0.05, 0.0, 0.0], [0.07, 10.0, 0.0]]
    params = paper.updated({"load.shape": "table", "load.table": rows})
    found = kd.get_model(params).discontinuities(params, 0.2)
    assert [(d.time, d.jump) for d in found] == [(0.01, True), (0.03, False), (0.05, False), (0.07, True)]
    assert [d.time for d in kd.get_model(params).discontinuities(params, 0.04)] == [0.01, 0.03]


def test_a_table_needs_its_shape_and_the_shape_its_table(paper):
    with pytest.raises(kd.ParameterError, match="missing"):
        paper.updated({"load.shape": "table"})
    with pytest.raises(kd.ParameterError, match="only under"):
        paper.updated({"load.table": [[0, 0, 0], [1, 0, 0]]})


def test_a_table_entrys_field_carries_its_columns_bounds():
    """The bounds a fit of one entry of a table reads are the table's own (a force within 1e5 N, a moment within
    1e4 N m, a muscle's force >= 0, a time >= 0), so that a fitted table is one the table's check accepts."""
    from kneedae.schema import entry_field

    bounds = {k: (entry_field(k).lower, entry_field(k).upper) for k in (
        "load.table.fx[1]", "load.table.fy[0]", "load.table.moment[2]", "muscles.HAM.table.force[1]",
        "load.table.t[1]")}
    assert bounds == {"load.table.fx[1]": (-1e5, 1e5), "load.table.fy[0]": (-1e5, 1e5),
                      "load.table.moment[2]": (-1e4, 1e4), "muscles.HAM.table.force[1]": (0.0, 1e5),
                      "load.table.t[1]": (0.0, None)}
