"""A muscle's force as a table over time (docs/model.md#muscles): muscles.<name>.shape = "table", the force above
the tone the linear interpolant of the rows, zero outside them, with the checks, the discontinuities and the
parameter-vector entries of a tabulated load (tests/model/test_load_table.py)."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae import cli
from kneedae.loads import MUSCLE_TABLE, write_table
from kneedae.solvers.grid import step_nodes, unseen_load, unseen_tables

#: The hamstring-like line of tests/model/test_muscles.py.
HAMSTRINGS = {"muscles.HAM.origin": [0.04, -0.25], "muscles.HAM.insertion": [0.02, 0.16]}


def tabled(rows, base=None, **more):
    base = kd.preset("paper") if base is None else base
    return base.updated({**HAMSTRINGS, "muscles.HAM.shape": "table", "muscles.HAM.table": rows, **more})


def half_sine_rows(n, onset, duration, peak):
    """A half-sine contraction sampled at ``n`` times over its duration, as rows [t, force]."""
    t = np.linspace(onset, onset + duration, n)
    force = np.maximum(peak * np.sin(np.pi * (t - onset) / duration), 0.0)
    force[-1] = 0.0  # sin(pi) is 1e-16, not 0
    return [[float(a), float(b)] for a, b in zip(t, force)]


@pytest.mark.parametrize("rows", [
    [[0.01, 30.0], [0.03, 80.0], [0.05, 40.0]],  # starts and ends away from zero: jumps
    [[0.0, 25.0], [0.02, 5.0], [0.045, 60.0], [0.07, 0.0]],  # from t = 0: its first row there
])
def test_the_force_is_the_tone_and_the_tables_interpolant(rows):
    sol = kd.simulate(tabled(rows, **{"muscles.HAM.tone": 20.0, "simulation.t_end": 0.08}))
    table = np.array(rows)
    t0, t1 = table[0, 0], table[-1, 0]
    # Linear between the rows, zero outside; at a jump the output row is the force before it: zero at a start
    # after t = 0, the last row's value at the end.
    inside = ((sol.t > t0) | (t0 == 0)) & (sol.t <= t1)
    expected = 20.0 + np.where(inside, np.interp(sol.t, table[:, 0], table[:, 1]), 0.0)
    assert sol.complete
    np.testing.assert_allclose(sol["force_HAM"], expected, rtol=0, atol=1e-9)
    at = np.searchsorted(sol.t, t1 - 1e-12)
    assert sol.t[at] == pytest.approx(t1, abs=1e-12) and sol["force_HAM"][at] == pytest.approx(20.0 + table[-1, 1])
    assert sol["force_HAM"][at + 1] == pytest.approx(20.0)


def test_every_row_is_a_step_boundary_and_the_ends_jumps():
    """Rows off the grid of 1e-4 s: each a node of the one-step methods' steps (a kink), the table's end a jump
    they restart at, and IDAS restarts at each."""
    rows = [[0.0, 0.0], [0.01025, 60.0], [0.02061, 80.0], [0.0405, 0.0]]
    params = tabled(rows, **{"simulation.t_end": 0.06})
    model = kd.get_model(params)
    found = model.discontinuities(params, 0.06)
    assert [(d.time, d.jump) for d in found] == [(0.01025, False), (0.02061, False), (0.0405, True)]
    assert found[0].cause == "row 1 of muscle HAM's table" and found[-1].cause == "end of muscle HAM's table"
    grid = np.arange(601) * 1e-4
    nodes, keep, restarts = step_nodes(model, params, grid)
    for t, _ in rows[1:]:
        assert np.min(np.abs(nodes - t)) == 0.0
    assert [nodes[r] for r in restarts] == [0.0405]
    run = kd.simulate(params)
    assert run.complete and run.stats.steps == 600 + 2  # the grid's steps, and one more at each row off it
    idas = kd.simulate(params, method="idas")
    assert idas.complete and idas.stats.segments == 4  # restarted at each row inside the run
    assert np.max(np.abs(idas["flexion_deg"] - run["flexion_deg"])) < 0.01
    # A table that starts away from zero jumps there too.
    later = tabled([[0.01, 10.0], [0.02, 0.0]])
    found = [(d.time, d.jump) for d in kd.get_model(later).discontinuities(later, 0.2) if "muscle" in d.cause]
    assert found == [(0.01, True), (0.02, True)]


@pytest.mark.slow
def test_a_finely_sampled_half_sine_table_gives_the_half_sine_run():
    """81 rows 1 ms apart, 150 N over 80 ms: the interpolant within 0.03 N of the pulse (measured 0.029 N) and the
    flexion within 4e-4 deg of the half-sine run's (measured 2.9e-4 deg; 1.2e-3 deg with 41 rows, 7.3e-5 deg with
    161: the interpolation's error, of order h^2)."""
    pulse = kd.simulate(overrides={**HAMSTRINGS, "muscles.HAM.peak": 150.0, "muscles.HAM.onset": 0.01,
                                   "muscles.HAM.duration": 0.08})
    sol = kd.simulate(tabled(half_sine_rows(81, 0.01, 0.08, 150.0)))
    assert sol.complete and np.allclose(sol.t, pulse.t, rtol=0, atol=1e-15)  # (a row's time where a node is one)
    assert np.max(np.abs(sol["force_HAM"] - pulse["force_HAM"])) < 0.03
    assert np.max(np.abs(sol["flexion_deg"] - pulse["flexion_deg"])) < 4e-4


def test_a_tabled_contraction_keeps_the_energy_balance():
    """Frictionless, IDAS at rtol 1e-10: the balance within 1e-7 J against the muscle's work of 0.43 J (measured
    2e-9 J), as for a pulse (tests/model/test_muscles.py)."""
    rows = [[0.01, 0.0], [0.03, 150.0], [0.06, 100.0], [0.09, 0.0]]
    sol = kd.simulate(tabled(rows, **{"friction.mu": 0.0}), method="idas", rtol=1e-10, atol=1e-12)
    balance = np.max(np.abs(sol.energy_balance()))
    assert balance < 1e-7 and np.max(np.abs(sol.load_work)) > 1e5 * balance


def test_the_tables_numbers_are_the_models_inputs():
    params = tabled([[0.01, 30.0], [0.03, 80.0], [0.05, 40.0]])
    model = kd.get_model(params)
    keys = model.parameter_keys
    assert keys[-6:] == [f"muscles.HAM.table.{c}[{i}]" for c in ("t", "force") for i in range(3)]
    assert not any(k in keys for k in ("muscles.HAM.peak", "muscles.HAM.onset", "muscles.HAM.duration"))
    assert model.structure.muscle_rows == (3,)
    assert params["muscles.HAM.table.force"] == [30.0, 80.0, 40.0]
    assert params["muscles.HAM.table.t"] == [0.01, 0.03, 0.05]
    other = params.updated({"muscles.HAM.table.force": [0.0, 10.0, 0.0], "muscles.HAM.table.t": [0.0, 0.1, 0.2]})
    assert other["muscles.HAM.table"] == [[0.0, 0.0], [0.1, 10.0], [0.2, 0.0]]
    assert kd.get_model(other) is model  # a table of the same number of rows: the same model
    p = model.parameter_vector(other)
    assert list(p[-6:]) == [0.0, 0.1, 0.2, 0.0, 10.0, 0.0]
    with pytest.raises(kd.ParameterError, match="expected a list of 3 numbers"):
        params.updated({"muscles.HAM.table.force": [1.0, 2.0]})
    with pytest.raises(kd.ParameterError, match="there is no muscles.HAM.table"):
        kd.preset("paper").updated({**HAMSTRINGS, "muscles.HAM.table.force": [1.0, 2.0]})


def test_a_csv_table_is_read_beside_its_parameter_file_and_written_back_inline(tmp_path):
    rows = [[0.0, 0.0], [0.02, 50.0], [0.04, 0.0]]
    write_table(str(tmp_path / "ham.csv"), rows, MUSCLE_TABLE)
    assert (tmp_path / "ham.csv").read_text().splitlines()[0] == "t,force"
    (tmp_path / "params.toml").write_text('[muscles.HAM]\norigin = [0.04, -0.25]\ninsertion = [0.02, 0.16]\n'
                                          'shape = "table"\ntable = "ham.csv"\n')
    params = kd.load_parameters(tmp_path / "params.toml")
    assert params["muscles.HAM.table"] == rows
    params.save(tmp_path / "saved.toml")
    assert kd.load_parameters(tmp_path / "saved.toml") == params


def _csv(tmp_path, text):
    path = tmp_path / "ham.csv"
    path.write_text(text)
    return str(path)


BAD = [
    ({"muscles.HAM.shape": "table", "muscles.HAM.table": [[0.0, 0.0], [0.05, 60.0], [0.04, 0.0]]},
     "muscles.HAM.table[2]", "times must increase strictly"),
    ({"muscles.HAM.shape": "table", "muscles.HAM.table": [[0.0, 0.0], [0.02, -5.0], [0.04, 0.0]]},
     "muscles.HAM.table[1]", "force must be >= 0"),
    ({"muscles.HAM.shape": "table", "muscles.HAM.table": [[0.0, 0.0], [0.02, 2e5], [0.04, 0.0]]},
     "muscles.HAM.table[1]", "force = 200000 N: its magnitude must be <= 100000 N"),
    ({"muscles.HAM.table": [[0.0, 0.0], [0.02, 5.0]]}, "muscles.HAM.table",
     'given, but muscles.HAM.shape = "half-sine"'),
    ({"muscles.HAM.shape": "table"}, "muscles.HAM.table", 'missing: muscles.HAM.shape = "table" needs the table'),
    ({"muscles.HAM.shape": "table", "muscles.HAM.table": "<csv>t,fx\n0,0\n0.1,5\n"}, "muscles.HAM.table",
     "line 1: unknown column 'fx'; the columns are t, force"),
    ({"muscles.HAM.shape": "table", "muscles.HAM.table": "<csv>t,force\n0,0\n0.1,-5\n"}, "muscles.HAM.table",
     "line 3: force must be >= 0"),
]


@pytest.mark.parametrize("change, key, reason", BAD)
def test_a_bad_table_is_refused_in_one_line_naming_the_key(tmp_path, capsys, change, key, reason):
    change = {k: _csv(tmp_path, v[5:]) if isinstance(v, str) and v.startswith("<csv>") else v
              for k, v in change.items()}
    with pytest.raises(kd.ParameterError) as err:
        kd.preset("paper").updated({**HAMSTRINGS, **change})
    assert err.value.key == key and reason in str(err.value) and "\n" not in str(err.value), str(err.value)
    out = tmp_path / "out"
    args = [a for k, v in {**HAMSTRINGS, **change}.items() for a in ("--set", f"{k}={_setting(v)}")]
    status = cli.main(["simulate", "--no-plots", "--out", str(out), *args])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2 and captured.out == "" and not out.exists()
    assert len(lines) == 1 and key in lines[0] and reason in lines[0], captured.err


def _setting(value):
    return value if isinstance(value, str) else repr(value)


def test_rows_narrower_than_the_step_make_the_run_suspect_naming_the_muscle():
    """A 1500 N spike 2e-5 s wide between nodes 1e-4 s apart: the rule of a tabulated load (every table of the
    set, each force apart), with the step that resolves it."""
    spike = [[0.0, 0.0], [0.05002, 0.0], [0.05003, 1500.0], [0.05004, 0.0], [0.1, 0.0]]
    params = tabled(spike, **{"simulation.t_end": 0.06})
    grid = np.linspace(0, 0.06, 601)
    fraction, needed = unseen_load(params, grid)
    assert fraction == pytest.approx(1.0) and needed == pytest.approx(1e-5)
    assert unseen_load(params, np.linspace(0, 0.06, 6001)) == (0.0, None)
    both = params.updated({"load.shape": "table", "load.table": [[0.0, 0.0, 0.0], [0.03, -50.0, 0.0],
                                                                 [0.06, 0.0, 0.0]]})
    assert set(unseen_tables(both, grid)) == {"load.table", "muscles.HAM.table"}
    assert unseen_tables(both, grid)["load.table"] == (0.0, None)
    sol = kd.simulate(params, on_failure="return")
    assert sol.status.value == "suspect", sol.status
    assert "muscle HAM's tabulated force" in sol.termination.detail and "simulation.dt=1e-05 or smaller" in \
        sol.termination.detail


@pytest.mark.slow
def test_a_kick_of_the_patellas_quadriceps_as_a_table_agrees_with_idas():
    """The patella preset's quadriceps from its 100 N tone, 1000 N above it over 50 ms sampled at 26 rows (no
    external load): generalized-alpha within 1e-3 deg of IDAS at rtol 1e-10 (measured 8e-5 deg)."""
    params = kd.preset("patella").updated({"muscles.quadriceps.shape": "table", "load.peak": 0.0,
                                           "muscles.quadriceps.table": half_sine_rows(26, 0.0, 0.05, 1000.0),
                                           "simulation.t_end": 0.1})
    ours = kd.simulate(params)
    idas = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    assert ours.complete and idas.complete and idas.stats.segments == 26
    assert np.max(np.abs(ours["flexion_deg"] - idas["flexion_deg"])) < 1e-3
    table = np.array(params["muscles.quadriceps.table"])
    expected = 100.0 + np.where(ours.t <= 0.05, np.interp(ours.t, table[:, 0], table[:, 1]), 0.0)
    np.testing.assert_allclose(ours["quadriceps_force"], expected, rtol=0, atol=1e-9)
    assert np.max(ours["pf_contact_force"]) > 5 * ours["pf_contact_force"][0]  # the kick presses the patella


def test_a_static_test_names_the_table_it_leaves_out_and_a_title_names_the_table():
    from kneedae.cli.test import provenance
    from kneedae.style import describe_differences

    params = tabled([[0.02, 0.0], [0.04, 150.0], [0.07, 0.0]])
    assert provenance(params)["not_in_a_static_test"] == ["muscles.HAM.table"]
    assert provenance(params.updated({"muscles.HAM.table.force": [0.0, 0.0, 0.0]}))["not_in_a_static_test"] == []
    title = describe_differences(params, limit=10)
    assert "muscle HAM's tabulated force of 3 rows" in title and "muscles.HAM.shape" not in title
