"""The integrator comparison, and what it shows about the paper's single-linearisation step."""

import csv
import subprocess
import sys

import numpy as np
import pytest

import kneedae as kd
from kneedae.compare import COLUMNS

HEADER = ("method,setting,wall_s,steps,max_flexion_error_deg,max_force_error_N,max_constraint_residual,"
          "energy_drift_J,max_contact_force_error_N,max_ligament_force_error_N,period_2h_amplitude_N,max_velocity_drift")


@pytest.mark.slow
def test_compare_writes_the_table_on_a_reduced_grid(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "kneedae", "compare", "--steps", "2e-4,1e-4", "--rtols", "1e-6,1e-8",
         "--methods", "newmark,generalized-alpha,idas", "--t-end", "0.05", "--out", str(tmp_path)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "compare.csv").read_text()
    assert text.splitlines()[0] == HEADER == ",".join(COLUMNS)
    rows = list(csv.DictReader(text.splitlines()))
    # then the error-controlled rows of each damped family named, at the --rtols as IDAS's (none of Newmark's:
    # its undamped period-2h mode keeps its error estimate from falling with h)
    assert [r["method"] for r in rows] == (["newmark"] * 2 + ["generalized-alpha"] * 10 + ["idas"] * 2
                                           + ["generalized-alpha"] * 2)
    assert [r["setting"] for r in rows[12:]] == ["rtol=1e-06", "rtol=1e-08", "error-controlled rtol=1e-06",
                                                  "error-controlled rtol=1e-08"]
    controlled = [float(r["max_flexion_error_deg"]) for r in rows[14:16]]
    assert controlled[0] > controlled[1]  # the error falls with rtol
    assert [r["setting"] for r in rows[2:4]] == ["rho_inf=1 h=0.0002", "rho_inf=1 h=0.0001"]
    newmark = [float(r["max_flexion_error_deg"]) for r in rows[:2]]
    assert newmark[0] > newmark[1] > 0
    undamped = [float(r["max_flexion_error_deg"]) for r in rows[2:4]]  # rho_inf = 1: Newmark's step
    assert undamped == pytest.approx(newmark, abs=1e-9)  # the same motion to round-off
    for r in rows:
        assert float(r["max_contact_force_error_N"]) <= float(r["max_force_error_N"])
        assert 0 < float(r["max_velocity_drift"]) < 1e-6
        # the period-2h mode of a fixed-step run; none on the output grid of IDAS or error-controlled steps
        assert np.isnan(float(r["period_2h_amplitude_N"])) == ("rtol" in r["setting"])
    drift = [float(r["max_velocity_drift"]) for r in rows]
    for coarse, fine in zip(drift[0:12:2], drift[1:12:2]):  # a fixed step's drift falls as h^2
        assert 3 < coarse / fine < 5
    assert drift[13] < drift[12] / 10 and drift[15] < drift[14] / 10  # and a tolerance's with it
    amplitude = {r["setting"]: float(r["period_2h_amplitude_N"]) for r in rows[:12]}
    assert float(rows[1]["period_2h_amplitude_N"]) > 10 * amplitude["rho_inf=0.7 h=0.0001"] > 0  # damped
    table = [line.split() for line in proc.stdout.splitlines() if line.startswith(("idas ", "generalized-alpha "))]
    assert [words[-4] == "-" for words in table] == [any(w.startswith("rtol=") for w in words) for words in table]
    assert (tmp_path / "work_precision.png").read_bytes()[:4] == b"\x89PNG"
    assert "observed order, newmark: flexion" in proc.stdout and "reference: idas rtol=1e-12" in proc.stdout
    assert "observed order, generalized-alpha rho_inf=0.6: flexion" in proc.stdout
    assert "observed order, generalized-alpha error-controlled: flexion" in proc.stdout


def test_without_rtols_each_family_runs_at_its_own_default_tolerances():
    from kneedae.compare import CONTROLLED_RTOLS, DEFAULT_RTOLS, _plan, variants_of

    def settings(rtols):
        out: dict = {}
        for variant, _, _, options in _plan(variants_of(["generalized-alpha", "idas"]), (2e-4, 1e-4), rtols, 1e-4):
            out.setdefault((variant.method, variant.controlled), []).append(options.get("rtol"))
        return out

    default = settings(None)
    assert default[("idas", False)] == list(DEFAULT_RTOLS)
    assert default[("generalized-alpha", True)] == list(CONTROLLED_RTOLS)
    given = settings((1e-5, 1e-7))
    assert given[("idas", False)] == given[("generalized-alpha", True)] == [1e-5, 1e-7]
    assert given[("generalized-alpha", False)] == default[("generalized-alpha", False)] == [None] * 10


def test_bad_step_list_is_one_line(tmp_path, capsys):
    from kneedae.cli import main

    try:
        code = main(["compare", "--steps", "2e-4,0.7e-4", "--out", str(tmp_path / "c")])
    except SystemExit as stop:
        code = int(stop.code or 0)
    out, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "not a multiple" in err and out == ""
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("args, text", [
    (["--steps", "0.02", "--t-end", "0.01"], "--steps 0.02: larger than simulation.t_end = 0.01"),
    (["--methods", "newmark", "--rtols", "1e-4"], "--rtols 0.0001: no method of --methods takes a tolerance"),
    (["--methods", ""], "expected comma-separated method names"),
])
def test_a_setting_compare_cannot_use_is_one_line_naming_its_option(tmp_path, capsys, args, text):
    from kneedae.cli import main

    try:
        code = main(["compare", *args, "--out", str(tmp_path / "c")])
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and text in err, err
    assert not (tmp_path / "c").exists()


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_the_tables_header_keeps_its_columns_apart_for_one_short_method(tmp_path, capsys):
    from kneedae.cli import main

    assert main(["compare", "--methods", "idas", "--rtols", "1e-4", "--t-end", "0.02", "--out", str(tmp_path)]) == 0
    header, row = capsys.readouterr().out.splitlines()[:2]
    assert header.split()[:3] == ["method", "setting", "wall_s"] and row.split()[:2] == ["idas", "rtol=0.0001"]


def _flexion_error(sol, ref):
    k = int(round((sol.t[1] - sol.t[0]) / (ref.t[1] - ref.t[0])))
    return np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"][::k]))


@pytest.mark.slow
def test_single_linearisation_does_not_converge(paper):
    """Found: the paper's step (one linearisation about the previous state, "Delta^2 neglected")
    does not converge with friction: its error stays at 0.24-0.25 degrees in flexion (about 50 N
    in LC, 120 N in the worst ligament) whatever h, observed order 0. Expanding about q_n makes
    the Newmark trial velocity -v_n, so the friction law tanh(v_s / v_eps) is linearised at the
    opposite slip velocity, a distance 2 v_s that does not shrink with h. With mu = 0 the same
    step is second order (errors 1.1e-3, 2.8e-4, 7.0e-5 degrees at h = 2e-4, 1e-4, 5e-5 s)."""
    ref = kd.simulate(paper, method="idas", rtol=1e-11, atol=1e-13, dt=5e-5)
    # suspect runs (the error estimate sees the 0.25 deg): measured all the same
    errors = {h: _flexion_error(kd.simulate(paper, method="newmark-linearised", dt=h, on_failure="return"), ref)
              for h in (2e-4, 1e-4, 5e-5)}
    orders = np.log2([errors[2e-4] / errors[1e-4], errors[1e-4] / errors[5e-5]])
    assert np.all(np.abs(orders) < 0.1)
    assert all(0.2 < e < 0.3 for e in errors.values())
    converged = {h: _flexion_error(kd.simulate(paper, dt=h), ref) for h in (2e-4, 1e-4)}
    assert np.log2(converged[2e-4] / converged[1e-4]) == pytest.approx(2, abs=0.15)
    assert converged[1e-4] < 1e-4 * errors[1e-4]
    frictionless = paper.updated({"friction.mu": 0.0})
    ref0 = kd.simulate(frictionless, method="idas", rtol=1e-11, atol=1e-13, dt=5e-5)
    e0 = [_flexion_error(kd.simulate(frictionless, method="newmark-linearised", dt=h, on_failure="return"), ref0)
          for h in (2e-4, 1e-4)]
    assert np.log2(e0[0] / e0[1]) == pytest.approx(2, abs=0.15)


def test_the_period_2h_column_reads_the_methods_mode_not_the_forces_own_fast_features(paper, model):
    """The exact N has a fast feature of its own: the friction force reverses at t = 0.0249 s within about two
    steps of 1e-4 s, and N follows it. Read on N, a Hann-windowed (-1)^n projection gives 8.3e-4 N there for
    any accurate run on that grid (IDAS at every rtol); read on the error against the reference, it gives
    ~0 for a smooth error and A for an added mode A (-1)^n."""
    from types import SimpleNamespace

    from kneedae.compare import period_2h_error
    from kneedae.solvers.selfcheck import period_2h_peak

    short = paper.updated({"simulation.t_end": 0.04})
    ref = kd.simulate(short, method="idas", rtol=1e-12, atol=1e-14)
    exact, at = period_2h_peak(ref.N)
    assert 5e-4 < exact < 1.2e-3 and ref.t[at] == pytest.approx(0.0249, abs=5e-4)  # the reversal, not a mode
    accurate = kd.simulate(short, method="idas", rtol=1e-10, atol=1e-12)
    assert period_2h_peak(accurate.N)[0] == pytest.approx(exact, rel=0.01)  # the same whatever the tolerance
    assert period_2h_error(model, accurate, ref) < 1e-3 * exact
    n = np.arange(len(ref.t))
    for amplitude in (1e-3, 0.1):
        mode = SimpleNamespace(t=ref.t, N=ref.N + amplitude * (-1.0) ** n, params=ref.params)
        assert period_2h_error(model, mode, ref) == pytest.approx(amplitude, rel=1e-3)
    damped = kd.simulate(short)  # generalized-alpha, h = 1e-4 s: no mode, only its smooth second-order error
    assert period_2h_error(model, damped, ref) < 0.1 * exact


def test_a_reference_that_stops_is_said_to_be_the_reference(tmp_path, capsys):
    from kneedae.cli import main

    assert main(["compare", "--set", "load.peak=3000", "--t-end", "0.05", "--out", str(tmp_path / "c")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the reference run (idas at rtol 1e-12), which every row is measured" in err
    assert not (tmp_path / "c").exists()
