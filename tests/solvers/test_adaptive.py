"""Error-controlled steps (rtol, atol) for the one-step methods, and every fixed-step run's estimate of its
own error: the error follows the tolerance, the period-2h mode stays out after step changes, events are
located to 1e-9 s, the model's discontinuities are stepped to, and a step is checked one way however given."""

import json

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.solvers import control

ONE_STEP = ("generalized-alpha", "hht", "newmark")
#: The same, the two besides the default in the slow set (the fast suite's minute).
ONE_STEP_FAST = ("generalized-alpha", *(pytest.param(m, marks=pytest.mark.slow) for m in ONE_STEP[1:]))
PULL = {"load.direction": [0.0, 1.0], "load.peak": 2000.0}  # lifts off at 0.746 ms
SHORT = {"simulation.t_end": 0.1}


def _errors(sol: kd.Solution, ref: kd.Solution) -> tuple[float, float]:
    """The largest errors in flexion (deg) and N (N) at the solution's output times (inside the reference's)."""
    t = sol.t[sol.t <= ref.t[-1]]
    n = len(t)
    return (float(np.max(np.abs(sol["flexion_deg"][:n] - np.interp(t, ref.t, ref["flexion_deg"])))),
            float(np.max(np.abs(sol.N[:n] - np.interp(t, ref.t, ref.N)))))


@pytest.fixture(scope="module")
def short(paper):
    return paper.updated(SHORT)


@pytest.fixture(scope="module")
def short_reference(short):
    return kd.simulate(short, method="idas", rtol=1e-11, atol=1e-13)


@pytest.fixture(scope="module")
def reference(paper):
    return kd.simulate(paper, method="idas", rtol=1e-11, atol=1e-13)


def test_the_error_is_proportional_to_rtol(paper, reference):
    """Measured (the default case): flexion errors 1.7e-3 and 1.9e-5 deg at rtol 1e-4 and 1e-6, a slope of
    0.98; IDAS's at the same rtol within a factor 10 (docs/integrators.md)."""
    errors = {r: _errors(kd.simulate(paper, rtol=r), reference) for r in (1e-4, 1e-6)}
    slope = np.log10(errors[1e-4][0] / errors[1e-6][0]) / 2
    assert 0.6 <= slope <= 1.4, errors
    slope_n = np.log10(errors[1e-4][1] / errors[1e-6][1]) / 2
    assert 0.6 <= slope_n <= 1.4, errors
    idas = _errors(kd.simulate(paper, method="idas", rtol=1e-6), reference)
    assert idas[0] / 10 < errors[1e-6][0] < 10 * idas[0] and errors[1e-6][1] < 10 * idas[1]


@pytest.mark.parametrize("method", ONE_STEP)
def test_no_period_2h_mode_after_the_step_changes(short, short_reference, method):
    """Every change of h restarts from the index-1 accelerations and N (generalized-alpha's abar shifted with
    h): the steps change by a factor of 100 and more over the run, N stays smooth, the self-check passes."""
    sol = kd.simulate(short, method=method, rtol=1e-6)
    stats = sol.stats
    assert sol.complete and stats.largest_step / stats.smallest_step > 15 and stats.rejected_steps > 0
    assert stats.period_2h_amplitude < 3e-4 * np.max(np.abs(sol.N))
    # the contact force at the output times: its second differences are the true force's (no alternation)
    wiggle = np.abs(np.diff(sol.N, 2) - np.diff(short_reference.N, 2))
    assert np.max(wiggle) < 5e-3, np.max(wiggle)  # N; fixed-step Newmark's mode alone is ~0.04 N at h = 1e-4 s


@pytest.mark.parametrize("method", ONE_STEP_FAST)
def test_events_are_located_to_1e_9_s_under_adaptive_steps(paper, method):
    params = paper.updated(PULL)
    ref = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    sol = kd.simulate(params, method=method, rtol=1e-8, on_failure="return")
    assert ref.termination.cause == sol.termination.cause == "lift-off"
    assert abs(sol.termination.time - ref.termination.time) < 1e-9
    assert abs(sol.termination.value) < 1e-6  # N at the located time (N)
    assert sol.t[-1] < sol.termination.time


@pytest.mark.slow
def test_a_jump_of_the_load_between_output_times_is_a_step_end(paper):
    """A rectangular pulse ending 0.4 of an output step after an output time: the steps end on the jump and
    start again after it, so the error stays with the tolerance (a step across the jump would be off by
    O(h) in everything after it)."""
    params = paper.updated({"load.shape": "rectangular", "load.duration": 0.05004, "load.peak": 150.0,
                            "simulation.t_end": 0.1})
    model = kd.get_model(params)
    jumps = model.discontinuities(params, 0.1)
    assert [(d.time, d.jump) for d in jumps] == [(0.05004, True)]
    ref = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13)
    errors = [_errors(kd.simulate(params, rtol=r), ref)[0] for r in (1e-4, 1e-6)]
    assert 0.6 <= np.log10(errors[0] / errors[1]) / 2 <= 1.4 and errors[1] < 1e-4, errors


def test_error_controlled_runs_report_their_tolerances_and_their_estimate(short):
    sol = kd.simulate(short, method="hht", rtol=1e-5, atol=1e-9)
    assert sol.settings["dt"] is None and sol.settings["rtol"] == 1e-5
    estimate = sol.summary()["error_estimate"]
    assert estimate["method"] == "step doubling" and estimate["rtol"] == 1e-5 and estimate["atol"] == 1e-9
    assert 0 < estimate["flexion_deg"] < 1e-3 and set(estimate["forces"]) >= {"contact_force", "force_LC"}
    assert np.allclose(np.diff(sol.t), short["simulation.dt"])  # the output times: simulation.dt's grid


def test_an_error_controlled_run_beyond_the_claim_is_suspect_and_names_the_tolerance():
    """generalized-alpha at rtol 1e-3 on the paper's case: its forces off by about 2 % of a peak, suspect, with
    the tolerance that meets the claim; that tolerance gives a complete run."""
    paper = kd.preset("paper")
    sol = kd.simulate(paper, rtol=1e-3, on_failure="return")
    assert sol.status is kd.Status.SUSPECT and sol.termination.cause == "accuracy"
    assert "rerun with rtol=" in sol.error  # a Python keyword, as the call takes it
    rtol = float(sol.error.split("rtol=")[1].split()[0])
    assert kd.simulate(paper, rtol=rtol).complete


@pytest.mark.parametrize("method", ONE_STEP_FAST)
def test_a_fixed_step_estimates_its_own_error_within_a_factor_3(short, short_reference, method):
    """The compare case's steps: step doubling (observed order) against the truth."""
    for dt in (1e-4, 4e-4):
        sol = kd.simulate(short, method=method, dt=dt)
        flexion, _ = _errors(sol, short_reference)
        estimate = sol.error_estimate
        assert estimate.method == "step doubling" and 1 / 3 < estimate.flexion_deg / flexion < 3, (dt, estimate)
        observed = kd.make_solver(method).observed_contact_force(np.asarray(sol.N))
        n_error = np.max(np.abs(observed - np.interp(sol.t, short_reference.t, short_reference.N)))
        assert 1 / 3 < estimate.forces["contact_force"] / n_error < 3


def test_the_error_estimate_can_be_skipped_and_changes_nothing_else(paper, tmp_path):
    """error_estimate = false (a solver option, as a sweep's [solver] table gives it): the same trajectory, no
    estimate, and the coarse case that the estimate calls suspect is then complete (only the estimate saw it)."""
    case = {"simulation.t_end": 0.02}
    with_it = kd.simulate(paper.updated(case))
    without = kd.simulate(paper.updated(case), error_estimate=False)
    assert with_it.error_estimate is not None and without.error_estimate is None
    np.testing.assert_array_equal(with_it.trajectory(), without.trajectory())
    without.save(tmp_path / "run")
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["error_estimate"] is None
    coarse = paper.updated({"load.peak": 3000.0, "load.duration": 0.003, "load.direction": [-0.3, -1.0],
                            "simulation.t_end": 0.02, "simulation.dt": 2.5e-4})
    assert kd.simulate(coarse, on_failure="return").status is kd.Status.SUSPECT
    assert kd.simulate(coarse, error_estimate=False).status is kd.Status.COMPLETE
    with pytest.raises(kd.OptionError, match=r"^error_estimate = 'no': expected true or false$"):
        kd.make_solver(error_estimate="no")
    with pytest.raises(kd.SpecError, match="error_estimate"):
        from kneedae import sweep as sw
        sw.parse_spec({"solver": {"error_estimate": "no"}, "grid": {"friction.mu": [0.0]}})


def test_a_coarse_fixed_step_beyond_the_limits_is_suspect_and_says_what_meets_them(paper):
    """A 3 ms, 3 kN pulse at 12 steps per pulse: 0.05 deg off; the line names the estimate and a --dt, and
    that --dt gives a complete run whose error is within the limits."""
    case = paper.updated({"load.peak": 3000.0, "load.duration": 0.003, "load.direction": [-0.3, -1.0],
                          "simulation.t_end": 0.02, "simulation.dt": 2.5e-4})
    sol = kd.simulate(case, on_failure="return")
    assert sol.status is kd.Status.SUSPECT and sol.termination.cause == "accuracy"
    assert "error estimate" in sol.error and " simulation.dt=" in sol.error and " rtol=" in sol.error
    dt = float(sol.error.split("simulation.dt=")[1].split()[0])
    ref = kd.simulate(case, method="idas", rtol=1e-10, atol=1e-12, dt=dt)
    finer = kd.simulate(case, dt=dt)
    assert finer.complete and _errors(finer, ref)[0] < 0.01


def test_one_check_of_the_step_however_given(tmp_path, capsys, monkeypatch):
    """simulate(dt=0.05) and --set simulation.dt=0.05 are refused alike (10 steps per pulse at least); a
    tolerance out of range alike for every method; atol without rtol refused."""
    with pytest.raises(kd.OptionError, match="dt = 0.05: too coarse for the pulse"):
        kd.simulate(dt=0.05)
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--set", "simulation.dt=0.05", "--no-plots"]) == 2
    assert "simulation.dt = 0.05: too coarse for the pulse" in capsys.readouterr().err
    for method in (*ONE_STEP, "idas"):
        with pytest.raises(kd.OptionError, match=r"rtol must lie in \[1e-14, 1\)"):
            kd.make_solver(method, rtol=1e-16)
        assert main(["simulate", "--method", method, "--rtol", "1e-16"]) == 2  # the settings' check, the flag named
        assert "--rtol must lie in [1e-14, 1), got 1e-16: below 1e-14" in capsys.readouterr().err
    # the reason given is the side the value is on
    for value, reason in ((1e-16, "below 1e-14"), (5, "asks for no accuracy"), (float("nan"), None), (-1, None)):
        with pytest.raises(kd.OptionError) as info:
            kd.make_solver("generalized-alpha", rtol=value)
        assert f"got {value!r}" in str(info.value)
        assert (reason in str(info.value)) if reason else ("below" not in str(info.value)
                                                          and "no accuracy" not in str(info.value))
    assert kd.make_solver("hht", dt=1e-4, rtol=1e-6).settings.dt == 1e-4  # the output step, as on the command line
    with pytest.raises(kd.OptionError, match=r"atol=1e-08 without rtol: the tolerances ask for error-controlled "
                                             r"steps; give rtol too \(or dt for a fixed step\)"):
        kd.make_solver("newmark", atol=1e-8)
    spec = tmp_path / "spec.toml"
    spec.write_text('method = "newmark"\n[solver]\ndt = 0.05\n[grid]\n"friction.mu" = [0.01, 0.02]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sweep"), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "solver.dt" in err and "too coarse for the pulse" in err and err.count("\n") == 1
    assert not (tmp_path / "sweep" / "cases.csv").exists()


@pytest.mark.parametrize("method", ["newmark", "generalized-alpha", "hht"])
def test_the_command_line_takes_rtol_for_every_method(tmp_path, method):
    """--rtol chooses the steps of each one-step method: a tolerance ten times tighter takes more than twice the
    steps (the error per unit step of an order-2 method falls as h^2), and the run says what it was held to."""
    steps = {}
    for rtol in (1e-5, 1e-6):
        out = tmp_path / f"run{rtol:g}"
        assert main(["simulate", "--method", method, "--rtol", f"{rtol:g}", "--t-end", "0.05", "--no-plots",
                     "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["settings"]["rtol"] == rtol and summary["error_estimate"]["method"] == "step doubling"
        assert summary["status"] == "complete"
        steps[rtol] = summary["steps"]
    assert 2 * steps[1e-5] < steps[1e-6], steps


def test_a_step_that_collapses_stops_the_run(tmp_path, capsys, monkeypatch):
    """Undamped Newmark over a frictionless 2 s: its period-2h mode keeps the error estimate from falling with h,
    so the step falls without end (1.2e-7 s by t = 0.63 s); the run stops once its step would take it past the
    budget of steps before its end, failed, exit status 1. The budget is cut to 100,000 here so that the test is
    quick, and a run without the rule ends on that budget (cause ``steps``) instead."""
    monkeypatch.setattr(control, "MAX_STEPS", 100_000)
    out = tmp_path / "run"
    assert main(["simulate", "--method", "newmark", "--rtol", "1e-5", "--set", "simulation.t_end=2", "--set",
                 "friction.mu=0", "--no-plots", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "step-size: the step size fell to " in err[0]
    assert "a step that would take more than 100,000 steps to t = 2 s" in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["termination"]["status"] == "failed"
    term = summary["termination"]
    assert term["cause"] == "step-size" and term["value"] < 2 / 100_000 and 0 < term["time"] < 2.0
    assert summary["steps"] < 100_000 and summary["t_end"] <= term["time"]


@pytest.mark.slow  # 140,000 steps
def test_a_dip_of_the_step_does_not_stop_a_long_run():
    """The step dips to 5.3e-7 s at the impact and grows again: a longer horizon does not turn that into a
    failure (about the same smallest step over 0.2 s and 0.6 s; a floor of 1e-6 of the horizon, 6e-7 s, stopped the
    second)."""
    runs = [kd.simulate(overrides={"simulation.t_end": t_end}, method="hht", rtol=1e-10) for t_end in (0.2, 0.6)]
    assert all(sol.complete for sol in runs)
    assert 0.9 < runs[1].stats.smallest_step / runs[0].stats.smallest_step <= 1.0 and runs[1].stats.smallest_step < 6e-7


def test_a_newton_solve_that_never_converges_stops_at_the_smallest_step(short):
    """Newton allowed no iteration: every attempt fails, h is quartered each time; the run stops within a few
    chunks of attempts, at the first step it accepted below the round-off of t (6e-13 s; the nodes from there on
    are not kept), before a step that could not reach the end within the budget of steps."""
    sol = kd.simulate(short, method="newmark", rtol=1e-5, max_iter=1, on_failure="return")
    term = sol.termination
    assert sol.status == "failed" and term.cause == "step-size" and term.time < 1e-6
    assert term.value < 1e-7 and "the step size fell below 1e-12 s, the round-off of t" in sol.error
    with pytest.raises(kd.SimulationError, match="step-size: the step size fell below ") as raised:
        kd.simulate(short, method="newmark", rtol=1e-5, max_iter=1)
    assert raised.value.cause == "step-size" and raised.value.value == term.value


@pytest.mark.parametrize("options", [{}, {"rtol": 1e-6}, {"method": "idas"}])
def test_output_times_are_their_own_argument(short, options):
    """t_eval sets the output times apart from the step: the same motion on a coarser set of times."""
    every = kd.simulate(short, on_failure="return", **options)
    times = every.t[::25]
    sol = kd.simulate(short, t_eval=times, **options)
    assert np.array_equal(sol.t, times) and sol.steps == every.steps
    np.testing.assert_allclose(sol["flexion_deg"], every["flexion_deg"][::25], rtol=0, atol=1e-9)
    np.testing.assert_allclose(sol.N, every.N[::25], rtol=0, atol=2e-3)  # a fixed step's N: index-1 there


def test_bad_output_times_are_one_line(short):
    for bad, needle in (([0.0], "at least two"), ([0.01, 0.02], "from 0"), ([0.0, 0.02, 0.01], "increasing"),
                        ([0.0, float("nan")], "finite"), ("abc", "sequence of times")):
        with pytest.raises(kd.OptionError, match=needle if needle != "finite" else "at least two finite"):
            kd.simulate(short, t_eval=bad)
    with pytest.raises(kd.OptionError, match="not at t_end"):
        kd.simulate(short, t_eval=[0.0, 0.05], t_end=0.1)


@pytest.mark.parametrize("method", ["generalized-alpha", "newmark", "idas"])
def test_evaluate_reads_the_solution_on_its_interpolant(paper, method):
    """At its output times evaluate() gives the outputs; between them the motion to the method's own error
    (IDAS at rtol 1e-11 as the truth: generalized-alpha's and Newmark's 2e-5 deg at h = 1e-4 s)."""
    case = paper.updated({"simulation.t_end": 0.05})
    sol = kd.simulate(case, method=method)
    # (Newmark's N as its results are read: without its period-2h mode, the (1, 2, 1)/4 filter)
    same = [i for i, c in enumerate(sol.output_names) if method != "newmark" or not c.startswith(("contact_f", "fric"))]
    np.testing.assert_allclose(sol.evaluate(sol.t)[:, same], sol.outputs[:, same], rtol=1e-12, atol=1e-12)
    middle = sol.t[:-1] + 0.5 * np.diff(sol.t)
    truth = kd.simulate(case, method="idas", rtol=1e-11, atol=1e-13, t_eval=np.append(0.0, middle))
    gap = np.max(np.abs(sol.evaluate(middle, "flexion_deg") - truth["flexion_deg"][1:]))
    assert gap < (2e-5 if method != "idas" else 1e-6), gap
    with pytest.raises(ValueError, match="within the run"):
        sol.evaluate([0.06])


def test_evaluate_reads_a_run_on_its_own_steps_where_its_output_rows_are_not_them(paper):
    """Output times apart from the steps (t_eval every 5 ms, steps of 1e-4 s) and error-controlled steps: evaluate()
    between two output rows reads the method's own steps, not an interpolant over the rows: the fixed-step run with
    t_eval gives what the run without it gives there (the same steps), and the error-controlled run at rtol 1e-6 is
    1.0e-5 deg off IDAS at rtol 1e-11 there (a cubic over the 5 ms between the rows: 3.0e-4 deg)."""
    case = paper.updated({"simulation.t_end": 0.05})
    rows = np.linspace(0.0, 0.05, 11)
    middle = rows[:-1] + 0.5 * np.diff(rows)
    on_steps = kd.simulate(case, error_estimate=False)
    sampled = kd.simulate(case, t_eval=rows, error_estimate=False)
    for column in ("flexion_deg", "x0", "y0"):  # the pose on the same steps' interpolant
        np.testing.assert_allclose(sampled.evaluate(middle, column), on_steps.evaluate(middle, column), rtol=0,
                                   atol=1e-10)
    # The forces: N of the index-1 system at that pose (t_eval's reading) against N linear between the steps.
    for column in ("contact_force", *(f"force_{m}" for m in sampled.ligaments)):
        gap = np.max(np.abs(sampled.evaluate(middle, column) - on_steps.evaluate(middle, column)))
        assert gap < 1e-5 * np.max(np.abs(on_steps[column])), (column, gap)
    truth = kd.simulate(case, method="idas", rtol=1e-11, atol=1e-13, t_eval=np.append(0.0, middle))
    controlled = kd.simulate(case, rtol=1e-6, dt=0.005)
    assert len(controlled.t) == 11
    gap = np.max(np.abs(controlled.evaluate(middle, "flexion_deg") - truth["flexion_deg"][1:]))
    assert gap < 3e-5, gap
    on_rows = np.max(np.abs(controlled.evaluate(controlled.t, "flexion_deg") - controlled["flexion_deg"]))
    assert on_rows < 1e-12, on_rows


@pytest.mark.slow
@pytest.mark.parametrize("case", [{}, {"friction.mu": 0.043}], ids=["default", "stick-slip"])
def test_every_method_means_by_rtol_what_idas_means(paper, case):
    """studies/integrators_benchmark.py's targets on the default and a stick-slip case: the flexion error's
    slope against rtol over 1e-3 to 1e-6 within 0.6-1.4 and, for the damped methods, the flexion and N errors
    within a factor 10 of IDAS's at the same rtol (Newmark: 13 at rtol 1e-6 on the default case)."""
    params = paper.updated(case)
    truth = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13)
    rtols = (1e-3, 1e-4, 1e-5, 1e-6)
    idas = [_errors(kd.simulate(params, method="idas", rtol=r), truth) for r in rtols]
    for method in ONE_STEP:
        mine = [_errors(kd.simulate(params, method=method, rtol=r, on_failure="return"), truth) for r in rtols]
        slope = np.polyfit(np.log10(rtols), np.log10([m[0] for m in mine]), 1)[0]
        assert 0.6 <= slope <= 1.4, (method, slope)
        ratios = [m[k] / i[k] for m, i in zip(mine, idas) for k in (0, 1)]
        assert max(ratios) <= (10 if method != "newmark" else 15) and min(ratios) >= 0.1, (method, ratios)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_many_cases_on_error_controlled_steps_are_each_run_alone(short):
    """solve_many (the sweep's) with rtol: each case its own steps, the numbers of solve."""
    model = kd.get_model(short)
    cases = [short.updated({"friction.mu": mu}) for mu in np.linspace(0.01, 0.03, 9)]
    solver = kd.make_solver("generalized-alpha", rtol=1e-5)
    many = solver.solve_many(model, cases)
    alone = [solver.solve(model, case, on_failure="return") for case in cases]
    assert all(np.array_equal(a.outputs, b.outputs) and a.steps == b.steps for a, b in zip(many, alone))
    assert len({s.steps for s in many}) > 1


@pytest.mark.slow
@pytest.mark.parametrize("method,options", [("generalized-alpha", {"rtol": 1e-5}), ("newmark", {"rtol": 1e-5}),
                                            ("generalized-alpha", {}), ("newmark", {})])
def test_a_lift_off_at_a_jump_of_a_tabulated_load_is_at_the_jump(method, options):
    """A table that starts with a pull of 300 N at 1.05 ms: N jumps from +74 N to -178 N there, and every method
    stops at the jump. The table's load at the jump is its value before it, as a rectangular pulse's end is, so
    the step that ends there sees no pull (it saw it: a fixed step put the lift-off 35 us early, read as
    Newmark's period-2h mode, and error-controlled Newmark's dense output, which had no crossing, put it at
    -1.39 s). An error-controlled run is not refined at a quarter of its output step (it used to fail making
    that solver: dt and rtol at once)."""
    params = kd.preset().updated({"load.shape": "table", "load.table": [[0.00105, 0.0, 300.0], [0.0155, 0.0, 150.0]],
                                  "simulation.t_end": 0.03})
    sol = kd.simulate(params, method=method, on_failure="return", **options)
    reference = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12, on_failure="return")
    assert sol.termination.detail == reference.termination.detail  # a lift-off, not the method's artefact
    assert sol.status is reference.status is kd.Status.STOPPED
    assert sol.termination.cause == reference.termination.cause == "lift-off"
    assert abs(sol.termination.time - reference.termination.time) < 1e-6


@pytest.mark.slow
def test_a_tight_tolerance_is_reached_without_a_collapse_of_the_step(paper):
    """At rtol 1e-9 and 1e-10 the damped methods' error estimate reads the index-1 accelerations: the step's own
    carry the Newton tolerance over beta h^2, which at small steps swamped the estimate (generalized-alpha took
    99,646 steps at 1e-9 and was suspect by a self-check that read the same noise in N, and collapsed at
    1e-10). Below 1e-9 the Newton tolerance's floor, not rtol, sets the error: within 1e-6 deg here."""
    reference = kd.simulate(paper, method="idas", rtol=1e-12, atol=1e-14)
    for rtol, most in ((1e-9, 40_000), (1e-10, 60_000)):
        sol = kd.simulate(paper, method="generalized-alpha", rtol=rtol)
        assert sol.complete and sol.steps < most
        assert np.max(np.abs(sol["flexion_deg"] - reference["flexion_deg"])) < 1e-6
        assert sol.stats["period_2h_amplitude"] < 1e-5 * np.max(np.abs(sol.N))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["generalized-alpha", "hht"])
def test_discontinuities_closer_than_the_stop_gap_are_stepped_over(method):
    """Two rows of a table 1e-10 s apart: landing on both forced a step of 1e-10 s, after which the damped methods
    lost their accuracy (generalized-alpha at rtol 1e-6: 2.5 deg off in flexion, suspect; HHT 0.6 deg off and
    complete). The second is stepped over, and the run is as accurate as without it."""
    rows = [[0.0, 0.0, 0.0], [0.005, 0.0, -40.0], [0.01, 0.0, -60.0], [0.01 + 1e-10, 0.0, -60.0], [0.02, 0.0, -30.0],
            [0.0295, 0.0, 0.0]]
    params = kd.preset().updated({"load.shape": "table", "load.table": rows, "simulation.t_end": 0.03})
    reference = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    sol = kd.simulate(params, method=method, rtol=1e-6)
    assert sol.complete and sol.stats["smallest_step"] > 1e-7
    assert np.max(np.abs(sol["flexion_deg"] - reference["flexion_deg"])) < 3e-5


def test_dt_with_rtol_is_the_output_step_in_python_as_on_the_command_line(tmp_path):
    """``simulate(dt=H, rtol=R)`` and ``kneedae simulate --dt H --rtol R`` are the same run: error-controlled steps,
    output every H."""
    from kneedae import cli

    sol = kd.simulate(dt=1e-3, rtol=1e-5, t_end=0.05)
    assert sol.complete and len(sol.t) == 51 and np.allclose(np.diff(sol.t), 1e-3)
    assert sol.steps != 50  # the steps are error control's, not the output grid's
    assert cli.main(["simulate", "--dt", "1e-3", "--rtol", "1e-5", "--t-end", "0.05", "--no-plots",
                     "--out", str(tmp_path / "o")]) == 0
    loaded = kd.load_run(tmp_path / "o")
    assert np.array_equal(loaded["flexion_deg"], sol["flexion_deg"]) and loaded.steps == sol.steps
