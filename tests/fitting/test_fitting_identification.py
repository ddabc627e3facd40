"""Identification as the standard tools do it: the trust region, multi-start, profile likelihood,
identifiability classes, several experiments, and the inputs of real data."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from test_fitting import _targets as _targets_at
from test_fitting import _write_csv

import kneedae as kd
from kneedae import cli, fitting
from kneedae.fitting import Experiment, FreeParameter, Targets, fit, lsq
from kneedae.fitting.engines import EngineSpec, Solve, bounds
from kneedae.fitting.profile import IDENTIFIABLE, PRACTICAL, STRUCTURAL, Profile, profile_side
from kneedae.fitting.starts import start_points
from kneedae.fitting.statistics import noise_levels

FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]
TIMES = np.arange(1, 201) * 1e-3
TWO = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}


def _targets(sol, columns, noise=0.0, seed=0, std=False, times=TIMES):
    return _targets_at(sol, times, columns, noise, seed, std)


@pytest.fixture(scope="module")
def two_solution():
    return kd.simulate(overrides=TWO)


# --- statistics ---------------------------------------------------------------------------------


def test_chi2_quantile_matches_tabulated_values():
    # Tables of the chi-square distribution (e.g. Abramowitz & Stegun 26.8; scipy.stats.chi2.ppf).
    table = {(0.95, 1): 3.841459, (0.95, 2): 5.991465, (0.95, 3): 7.814728, (0.95, 4): 9.487729,
             (0.95, 10): 18.307038, (0.99, 1): 6.634897, (0.05, 4): 0.710723, (0.5, 1): 0.454936}
    for (prob, dof), value in table.items():
        assert fitting.chi2_quantile(prob, dof) == pytest.approx(value, abs=1e-6)
    # chi-square with one degree of freedom is the square of a standard normal
    assert fitting.chi2_quantile(0.95, 1) == pytest.approx(fitting.t_quantile(0.975, math.inf) ** 2, rel=1e-12)


def test_profile_threshold_matches_the_wald_quantile():
    known, basis = fitting.profile_threshold(0.95, math.inf)
    assert known == pytest.approx(1.920729, abs=1e-6) and "chi-square" in basis
    estimated, basis = fitting.profile_threshold(0.95, 12)
    assert estimated == pytest.approx(0.5 * 2.1788128296672284**2, rel=1e-9) and "F(1, 12)" in basis


def test_weighted_noise_levels():
    rng = np.random.default_rng(3)
    t = np.arange(1, 401) * 1e-3
    weights = rng.uniform(0.5, 4.0, 400)
    residual = 2.0 / np.sqrt(weights) * rng.standard_normal(400)
    targets = Targets.from_columns({"t": t, "force_MC": residual, "weight_force_MC": weights})
    sigma = noise_levels(np.zeros((400, 1)), np.ones((400, 1)), targets, n_free=2)
    level = math.sqrt(np.sum(weights * residual**2) / (400 - 2))
    assert sigma[:, 0] == pytest.approx(level / np.sqrt(weights), rel=1e-12)
    assert level == pytest.approx(2.0, rel=0.1)


# --- starts -------------------------------------------------------------------------------------


def test_latin_hypercube_fills_every_stratum_once():
    points = fitting.latin_hypercube(20, 3, seed=5)
    assert points.shape == (20, 3) and np.all((points >= 0) & (points < 1))
    for j in range(3):
        assert sorted(np.floor(points[:, j] * 20).astype(int)) == list(range(20))
    assert np.array_equal(points, fitting.latin_hypercube(20, 3, seed=5))
    assert not np.allclose(points, fitting.latin_hypercube(20, 3, seed=6))


def test_start_points_begin_at_the_start_and_stay_in_the_bounds():
    free = [FreeParameter("a", 2.0, True, 1.0, 0.5, 8.0), FreeParameter("b", 0.0, False, 0.1, -0.3, 0.2)]
    points = start_points(free, 9, seed=1)
    assert np.all(points[0] == 0)
    lower, upper = bounds(free)
    assert np.all(points >= lower) and np.all(points <= upper)
    assert lower == pytest.approx([math.log(0.25), -3.0]) and upper == pytest.approx([math.log(4.0), 2.0])


# --- the trust region and the profiles on models with known answers ------------------------------


class _Synthetic:
    """An engine of the fit's interface on ``residual(theta) -> (r, dr/dtheta)``."""

    name = "synthetic"

    def __init__(self, residual, free):
        self.residual, self.free = residual, free
        self.lower, self.upper = bounds(free)

    def evaluate(self, w, sigmas):
        theta = np.array([f.value(u) for f, u in zip(self.free, w)])
        r, J = self.residual(theta)
        return r, J * np.array([f.derivative(u) for f, u in zip(self.free, w)])

    def solve(self, w0, sigmas, deadline, fixed=None):
        found = lsq.least_squares(lambda w: self.evaluate(w, sigmas), w0, self.lower, self.upper, fixed=fixed,
                                  deadline=deadline)
        return Solve(found.w, found.objective, found.status, found.iterations, found.converged)


def _profile(engine, i, threshold=1.920729):
    w_hat = engine.solve(np.zeros(len(engine.free)), [], math.inf)
    assert w_hat.converged
    r, J = engine.evaluate(w_hat.w, [])
    se = np.sqrt(np.diag(np.linalg.pinv(J.T @ J)))
    sides = [profile_side(engine, w_hat.w, w_hat.objective, i, d, [], threshold, se[i], math.inf) for d in (-1, 1)]
    return Profile(engine.free[i].key, i, sides[0], sides[1], threshold, engine.free), w_hat, se


def test_profile_of_a_linear_model_is_its_wald_interval():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((60, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + rng.standard_normal(60)
    free = [FreeParameter(k, 0.0, False, 1.0, -10.0, 10.0) for k in "abc"]
    engine = _Synthetic(lambda theta: (X @ theta - y, X), free)
    for i in range(3):
        profile, fit_, se = _profile(engine, i)
        assert profile.identifiability == IDENTIFIABLE
        lo, hi = profile.interval
        z = 1.959963984540054  # the threshold is z^2 / 2: the Wald interval exactly, for a linear model
        assert lo == pytest.approx(fit_.w[i] - z * se[i], abs=2e-3 * se[i])
        assert hi == pytest.approx(fit_.w[i] + z * se[i], abs=2e-3 * se[i])
        assert len(profile.points()) < 2 * 12  # adaptive steps: a handful of points a side


def test_profile_classes():
    t = np.linspace(0.2, 1.0, 40)
    rng = np.random.default_rng(1)
    y = 1 - np.exp(-20.0 * t) + 0.05 * rng.standard_normal(40)

    def saturating(theta):  # y = 1 - exp(-b t), and c that the data do not depend on
        b = theta[0]
        return 1 - np.exp(-b * t) - y, np.column_stack([t * np.exp(-b * t), np.zeros(40)])

    free = [FreeParameter("b", 20.0, True, 1.0, 2.0, 200.0), FreeParameter("c", 1.0, True, 1.0, 0.5, 2.0)]
    engine = _Synthetic(saturating, free)
    b, _, _ = _profile(engine, 0)
    assert b.lower.end == "threshold" and b.upper.end == "bound" and b.identifiability == PRACTICAL
    assert b.interval[0] is not None and b.interval[1] is None
    c, _, _ = _profile(engine, 1)
    assert c.identifiability == STRUCTURAL and c.largest_rise == 0.0


def test_trust_region_on_bounds_fixed_variables_and_failed_evaluations():
    t = np.linspace(0, 2, 30)
    y = 3.0 * np.exp(-1.5 * t)
    failures = [2, 3]  # the 2nd and 3rd evaluations fail (as a march whose Newton solve does not converge)

    def evaluate(w):
        failures[:] = [n - 1 for n in failures]
        if 0 in failures:
            return None
        a, k = w
        e = np.exp(-k * t)
        return a * e - y, np.column_stack([e, -a * t * e])

    inf = np.array([np.inf, np.inf])
    found = lsq.least_squares(evaluate, np.array([1.0, 0.1]), -inf, inf)
    assert found.status == lsq.CONVERGED and found.w == pytest.approx([3.0, 1.5], rel=1e-6)
    assert found.evaluations >= found.iterations + 2  # the two failed trials were refused, and the search went on
    failures[:] = []
    bounded = lsq.least_squares(evaluate, np.array([1.0, 0.1]), np.array([0.0, 0.0]), np.array([10.0, 1.0]))
    # On its bound (the trust-region reflective method stays strictly inside, a fraction of a step short).
    assert bounded.status == lsq.CONVERGED and bounded.w[1] == pytest.approx(1.0, abs=1e-8)
    held = lsq.least_squares(evaluate, np.array([1.0, 0.5]), -inf, inf, fixed=np.array([False, True]))
    assert held.converged and held.w[1] == 0.5
    g, curvature = held.jacobian[:, 0] @ held.residual, held.jacobian[:, 0] @ held.jacobian[:, 0]
    assert abs(g) / np.sqrt(curvature) <= 1e-6 * np.linalg.norm(held.residual)  # the free variable at its minimum
    assert held.gradient_norm <= 1e-6 * np.linalg.norm(held.residual) ** 2
    assert lsq.least_squares(lambda w: None, np.zeros(2), -inf, inf).status == lsq.FAILED


# --- the fit's residuals ---------------------------------------------------------------------------


@pytest.mark.slow
def test_residuals_and_jacobian_are_those_of_the_ipopt_nlp():
    """The compiled forward-sensitivity path and the NLP (reverse through CasADi's graph) agree, with a
    restart of the march (a rectangular pulse), a free reference length, profile coefficient, initial
    flexion and friction coefficient."""
    overrides = {"load.shape": "rectangular", "load.duration": 0.05, "load.peak": 20.0}
    base = kd.load_parameters(overrides=overrides)
    sol = kd.simulate(base)
    data = _targets(sol, ["force_MC", "contact_force", "flexion_deg"], times=TIMES[:90:3])
    free = ["ligaments.MC.stiffness", "ligaments.LC.reference_length", "femur.profile[2]", "initial.flexion_deg",
            "friction.mu"]
    engines = [_engine(data, free, optimizer, overrides) for optimizer in ("trust-region", "ipopt")]
    w = np.array([0.05, -0.001, 0.01, 0.02, 0.3])
    sigmas = [np.full((30, 3), 0.5)]
    (r1, j1), (r2, j2) = (e.evaluate(w, sigmas) for e in engines)
    assert np.max(np.abs(r1 - r2)) <= 1e-9 * np.max(np.abs(r2))
    assert np.max(np.abs(j1 - j2)) <= 1e-8 * np.max(np.abs(j2))


@pytest.mark.slow
def test_residuals_under_compliant_contact_and_slack_keys_are_those_of_the_ipopt_nlp():
    """The same with compliant contact (the initial pose pressed in by its own Newton solve), Blankevoort
    ligaments, a free contact stiffness, a ligament's reference strain and another's reference force."""
    overrides = {"contact.law": "compliant", "simulation.t_end": 0.03, "ligaments.LC.reference_force": 5.0}
    base = kd.preset("blankevoort").updated(overrides)
    data = _targets(kd.simulate(base), ["contact_force", "force_MC", "penetration"], times=TIMES[:30])
    free = ["contact.stiffness", "ligaments.MC.reference_strain", "ligaments.LC.reference_force"]
    engines = []
    for optimizer in ("trust-region", "ipopt"):
        setup = sys.modules["kneedae.fitting.fit"]._setup(data, base, free, None, kd.api.DEFAULT_METHOD, optimizer,
                                                         None, None, None, ())
        engines.append(EngineSpec(kd.api.DEFAULT_METHOD, optimizer, [(e.params, e.targets, e.grid) for e in
                                                                     setup.experiments], setup.free, 10).build())
    w = np.array([0.05, 0.1, -0.2])
    sigmas = [np.full((30, 3), 0.5)]
    (r1, j1), (r2, j2) = (e.evaluate(w, sigmas) for e in engines)
    assert np.max(np.abs(r1 - r2)) <= 1e-9 * np.max(np.abs(r2))
    assert np.max(np.abs(j1 - j2)) <= 1e-8 * np.max(np.abs(j2))
    assert np.all(np.abs(j1).max(axis=0) > 0)  # every free key moves the residuals


def _engine(data, free, optimizer="trust-region", overrides=None, method=kd.api.DEFAULT_METHOD):
    setup = sys.modules["kneedae.fitting.fit"]._setup(data, None, free, overrides, method, optimizer, None, None,
                                                     None, ())
    return EngineSpec(method, optimizer, [(e.params, e.targets, e.grid) for e in setup.experiments], setup.free,
                      10).build()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_columns_on_their_own_times_and_a_time_window(two_solution, tmp_path):
    data = _targets(two_solution, ["force_MC", "force_PC"])
    data["force_PC"][1::3] = np.nan  # PC sampled at two thirds of the times
    data["force_MC"][::2] = np.nan
    path = _write_csv(tmp_path / "targets.csv", data)
    result = fit(path, free=list(TWO))
    assert max(abs(v / TWO[k] - 1) for k, v in zip(result.keys, result.values)) < 1e-6
    assert result.targets.observations == 100 + 133 and result.dof == 233 - 2
    assert len(result.targets.t) == 200 - 33  # the times at which neither column has a sample are dropped
    windowed = fit(path, free=list(TWO), t_range=(0.0, 0.05))
    assert windowed.targets.t[-1] <= 0.05 and windowed.settings["steps"] == 501
    assert windowed.targets.observations == 25 + 33 and windowed.to_dict()["observations"] == 58


# --- input errors: one line, exit 2, no traceback --------------------------------------------------


@pytest.mark.parametrize("extra, message", [
    (["--starts", "0"], "--starts: expected at least 1, got '0'"),
    (["--workers", "x"], "--workers: expected a whole number, got 'x'"),
    (["--seed", "-1"], "--seed: expected at least 0, got '-1'"),
    (["--t-range", "0.1"], "--t-range: expected two times T0,T1 (s), got '0.1'"),
    (["--t-range", "0.2,0.1"], "--t-range: the first time must be below the second, got '0.2,0.1'"),
    (["--t-range", "0.3,0.4"], "--t-range 0.3,0.4: "),
    (["--std", "force_MC=0"], "--std: expected a positive finite number, got '0'"),
    (["--std", "force_XY=1"], "--std force_XY=1.0: not a target column of"),
    (["--bound", "ligaments.MC.stiffness=1e7"], "--bound: expected KEY=LO,HI, got 'ligaments.MC.stiffness=1e7'"),
    (["--bound", "friction.mu=0,1"], "--bound friction.mu=0.0,1.0: not a free parameter"),
    (["--bound", "ligaments.MC.stiffness=2e7,3e7"], "the start value 1.5e+07 lies outside them"),
    (["--bound", "ligaments.MC.stiffness=-1,3e7"], "its bounds must be positive"),
    (["--bound", "ligaments.MC.stiffness=3e7,1e7"], "the lower bound must be below the upper"),
    (["--experiment", "missing.csv"], "missing.csv: cannot read the targets file"),
    (["--experiment", "t.csv:missing.toml"], "--experiment missing.toml: "),
    (["--optimizer", "ipopt", "--experiment", "t.csv"], "optimizer ipopt fits one experiment"),
])
def test_cli_bad_fit_options_one_line(tmp_path, capsys, monkeypatch, extra, message):
    monkeypatch.chdir(tmp_path)
    _write_csv(tmp_path / "t.csv", {"t": TIMES[:20], "force_MC": np.linspace(1.0, 2.0, 20)})
    try:
        status = cli.main(["fit", "t.csv", "--out", "out", *extra])
    except SystemExit as stop:  # refused by the parser
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_bad_key_in_an_experiments_parameter_file_names_the_experiment(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _write_csv(tmp_path / "t.csv", {"t": TIMES[:20], "force_MC": np.linspace(1.0, 2.0, 20)})
    (tmp_path / "e.toml").write_text("[friction]\nmuu = 0.1\n")
    assert cli.main(["fit", "t.csv", "--experiment", "t.csv:e.toml", "--out", "out"]) == 2
    err = capsys.readouterr().err
    assert err == "kneedae: error: --experiment t.csv:e.toml: parameter friction.muu = 0.1: unknown key; did you " \
                  "mean friction.mu?\n"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("content, message", [
    ("t,force_MC,weight_force_MC\n0.01,1,0\n0.02,2,1\n", "column 'weight_force_MC', sample 1: weight 0.0 must be "
                                                         "positive"),
    ("t,force_MC,weight_force_MC\n0.01,1,\n0.02,2,1\n", "weight is missing where its column has a sample"),
    ("t,force_MC,std_force_MC,weight_force_MC\n0.01,1,1,1\n", "has both std_force_MC and weight_force_MC"),
    ("t,force_MC,weight_force_LC\n0.01,1,1\n", "gives the weight of 'force_LC', which is not a target column"),
    ("t,force_MC,force_LC\n0.01,1,\n0.02,2,\n", "column 'force_LC' has no sample"),
    ("t,force_MC\n,1\n", "line 2, column 't': the sample time is missing"),
    ("t,force_MC\n0.01,nan\n", "line 2, column 'force_MC': value nan is not finite (a missing sample is an empty "
                               "cell)"),
])
def test_cli_bad_weights_and_cells_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "targets.csv"
    path.write_text(content)
    assert cli.main(["fit", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_an_unreachable_target_ends_on_the_bounds_and_says_so(tmp_path, capsys):
    """Targets no parameter can reach (a flexion of 1000 degrees): the search ends on the bounds in well
    under a second (the fit before bounds ran for 200 s, then to its time limit), each named."""
    path = _write_csv(tmp_path / "targets.csv", {"t": TIMES, "flexion_deg": np.full(200, 1000.0)})
    assert cli.main(["fit", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    for key, bound in (("MC", "4.5e+07"), ("LC", "4.5e+07"), ("AC", "9e+07")):
        assert f"warning: ligaments.{key}.stiffness ended on its bound {bound}" in out
    record = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert record["free"]["ligaments.MC.stiffness"]["bounds"] == [5e6, 4.5e7]


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_cli_time_limit_is_one_line_naming_the_option(two_solution, tmp_path, capsys):
    path = _write_csv(tmp_path / "targets.csv", _targets(two_solution, FORCES))
    """A limit no search can meet (0.1 ms; the setup is not counted, the first evaluation is): the fit ends
    with the best point found, marked stopped, exit 1 and one line naming the option to raise."""
    assert cli.main(["fit", str(path), "--out", str(tmp_path / "out"), "--max-time", "1e-4", "--no-plots"]) == 1
    err = capsys.readouterr().err.splitlines()[-1]
    assert err == ("kneedae: fit stopped at the time limit (--max-time 0.0001) before it converged; the files hold "
                   "the best point found: raise --max-time to go on")
    record = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert record["status"] == "stopped" and record["stopped_by"] == "max_time" and record["success"] is False
    assert record["cost"] > 0 and all(entry["value"] > 0 for entry in record["free"].values())


# --- what the issue asks to be shown (slow) --------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("cell, seeds", [("drop", 12), ("flexion-2-noisy", 12), ("ligaments-noisy", 8)])
def test_every_fit_of_the_data_users_have_ends_and_its_intervals_cover(cell, seeds):
    """The coverage study (studies/fit_coverage.py) reduced: flexion and contact force with noise estimated
    (the case that failed 17 of 20 seeds with the hand-written trust region), flexion alone with noise given,
    the four ligament forces with 10 N estimated from 25 samples. Every fit ends with a result, and the Wald
    intervals of the parameters classed identifiable hold the truth at a rate consistent with 95 % (two-sided
    exact binomial test, p >= 0.01); the full study's table is in docs/fit-your-data.md."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
    from fit_coverage import CELLS, pooled, run_cell, worst_p_value

    tally = run_cell(CELLS[cell], seeds, profile=False)
    assert tally.ended == tally.fits == seeds, tally.errors
    assert pooled(tally.wald)["n"] > 0 and worst_p_value(tally.wald) >= 0.01, tally


@pytest.mark.slow
def test_a_slack_ligament_is_structurally_non_identifiable(tmp_path, capsys):
    slack = "ligaments.PC.reference_length=0.045"  # longer than PC ever gets
    base = kd.load_parameters(overrides=[slack])
    sol = kd.simulate(base.updated({"ligaments.MC.stiffness": 1.8e7}))
    path = _write_csv(tmp_path / "targets.csv", _targets(sol, ["force_MC", "force_LC"], 1.0, std=True))
    out = tmp_path / "out"
    assert cli.main(["fit", str(path), "--set", slack, "--free", "ligaments.MC.stiffness,ligaments.PC.stiffness",
                     "--profile", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "structurally non-identifiable" in next(line for line in printed.splitlines()
                                                   if line.startswith("ligaments.PC"))
    record = json.loads((out / "fit.json").read_text())
    assert record["identifiability"] == {"ligaments.MC.stiffness": "identifiable",
                                         "ligaments.PC.stiffness": "structurally non-identifiable"}
    pc = record["profiles"]["ligaments.PC.stiffness"]
    assert pc["lower"]["end"] == pc["upper"]["end"] == "bound" and pc["interval"] == [None, None]
    assert max(abs(p["delta"]) for p in pc["points"]) < 1e-6  # flat: MC's minimum does not move with PC
    assert [p["value"] for p in pc["points"]][::len(pc["points"]) - 1] == pytest.approx([3.5e7 / 3, 3.5e7 * 3])
    mc = record["free"]["ligaments.MC.stiffness"]
    assert mc["profile_ci95"][0] < 1.8e7 < mc["profile_ci95"][1]
    assert record["settings"]["profile_threshold"] == pytest.approx(1.920729, abs=1e-6)
    assert (out / "profiles.png").stat().st_size > 10_000


@pytest.mark.slow
def test_stiffness_and_reference_length_trade_off_along_the_profile():
    """MC's stiffness and reference length from the MC force alone: a longer reference length makes up for
    a stiffer ligament, so along the stiffness's profile the re-optimised length rises with it, the two
    are correlated, and the profile interval of the stiffness is over twice as wide as with the length known."""
    base = kd.load_parameters()
    length = kd.get_model(base).reference_lengths(base)[0] * 1.002
    truth = {"ligaments.MC.stiffness": 1.8e7, "ligaments.MC.reference_length": length}
    data = _targets(kd.simulate(base.updated(truth)), ["force_MC"], 1.0, std=True)
    both = fit(data, base, free=list(truth), profile=True)
    alone = fit(data, base.updated({"ligaments.MC.reference_length": length}), free=["ligaments.MC.stiffness"],
                profile=True)
    profile = both.profiles["ligaments.MC.stiffness"]
    path = np.array([profile.values(p) for p in profile.points()])
    assert np.all(np.diff(path[:, 0]) > 0) and np.all(np.diff(path[:, 1]) > 0)
    assert both.correlation[0, 1] > 0.8
    width = np.diff(both.profile_intervals[0])[0] / np.diff(alone.profile_intervals[0])[0]
    assert width > 2
    for i, key in enumerate(both.keys):
        assert both.profile_intervals[i, 0] < truth[key] < both.profile_intervals[i, 1]
    assert set(both.identifiability.values()) == {IDENTIFIABLE}


@pytest.mark.slow
def test_multi_start_from_poor_starts_and_the_same_result_on_two_workers(tmp_path):
    """The benchmark case (four stiffnesses, 200 samples of the four forces, 1 N of noise) from starts a
    factor 2.5 off, bounds a factor 10 around them: at least 80 % of 12 starts reach the best objective
    (observed: all), and 1 and 2 worker processes give bitwise the same starts and fit."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
    from fit_benchmark import TRUTH, targets

    data = targets(1.0, kd.api.DEFAULT_METHOD)
    factors = {"MC": 1 / 2.5, "LC": 2.5, "AC": 1 / 2.5, "PC": 2.5}
    poor = kd.load_parameters().updated({f"ligaments.{m}.stiffness": kd.load_parameters()[
        f"ligaments.{m}.stiffness"] * f for m, f in factors.items()})
    wide = {k: (poor[k] / 10, poor[k] * 10) for k in TRUTH}
    one = fit(data, poor, starts=12, bounds=wide)
    two = fit(data, poor, starts=12, bounds=wide, workers=2)
    assert one.fraction_at_best >= 0.8
    assert [r.objective for r in one.starts] == [r.objective for r in two.starts]
    assert all(np.array_equal(a.end, b.end) for a, b in zip(one.starts, two.starts))
    assert np.array_equal(one.values, two.values) and np.array_equal(one.std_errors, two.std_errors)
    assert max(abs(v / TRUTH[k] - 1) for k, v in zip(one.keys, one.values)) < 0.05
    record = one.to_dict()["starts"]
    assert record["count"] == 12 and len(record["runs"]) == 12 and record["fraction_at_best"] >= 0.8
    assert record["runs"][0]["start"] == {k: poor[k] for k in TRUTH}


@pytest.mark.slow
def test_two_experiments_fitted_together_give_tighter_intervals(tmp_path, capsys):
    base = kd.load_parameters()
    other = {"load.peak": 90.0, "initial.flexion_deg": 45.0}
    b_params = base.updated(other)
    data_a = _targets(kd.simulate(base.updated(TWO)), ["force_MC", "force_PC"], 1.0, seed=1)
    data_b = _targets(kd.simulate(b_params.updated(TWO)), ["force_MC", "force_PC"], 1.0, seed=2)
    a = _write_csv(tmp_path / "a.csv", data_a)
    b = _write_csv(tmp_path / "b.csv", data_b)
    b_toml = tmp_path / "b.toml"
    b_toml.write_text("[load]\npeak = 90.0\n[initial]\nflexion_deg = 45.0\n")
    alone = [fit(a, free=list(TWO), profile=True), fit(b, b_params, free=list(TWO), profile=True)]
    out = tmp_path / "out"
    free = ",".join(TWO)
    assert cli.main(["fit", str(a), "--experiment", f"{b}:{b_toml}", "--free", free, "--profile", "--out",
                     str(out)]) == 0
    record = json.loads((out / "fit.json").read_text())
    for key in TWO:
        joint = record["free"][key]
        for single in alone:
            i = single.keys.index(key)
            assert np.diff(joint["ci95"])[0] < np.diff(single.intervals[i])[0]
            assert np.diff(joint["profile_ci95"])[0] < np.diff(single.profile_intervals[i])[0]
        assert joint["profile_ci95"][0] < TWO[key] < joint["profile_ci95"][1]
    assert [e["name"] for e in record["experiments"]] == ["a", "b"]
    assert record["observations"] == 800 and record["dof"] == 798
    fitted_b = kd.load_parameters(out / "fitted_2.toml")
    assert fitted_b["load.peak"] == 90.0 and fitted_b["initial.flexion_deg"] == 45.0
    assert fitted_b["ligaments.MC.stiffness"] == kd.load_parameters(out / "fitted.toml")["ligaments.MC.stiffness"]
    assert (out / "fit_2.png").stat().st_size > 10_000
    assert "residual RMS (b): " in capsys.readouterr().out


@pytest.mark.slow
def test_several_starts_on_the_command_line(two_solution, tmp_path):
    path = _write_csv(tmp_path / "targets.csv", _targets(two_solution, FORCES, 1.0, seed=4))
    out = tmp_path / "out"
    assert cli.main(["fit", str(path), "--free", ",".join(TWO), "--starts", "5", "--seed", "3", "--out",
                     str(out)]) == 0
    record = json.loads((out / "fit.json").read_text())
    runs = record["starts"]["runs"]
    assert [r["index"] for r in runs] == list(range(5)) and record["starts"]["seed"] == 3
    assert all(r["status"] == "converged" for r in runs)
    best = min(r["objective"] for r in runs)
    assert record["starts"]["best_objective"] == best and record["settings"]["objective"] == pytest.approx(best)
    assert (out / "starts.png").stat().st_size > 10_000
    # an earlier fit's figures of options not asked for this time are removed
    assert cli.main(["fit", str(path), "--free", ",".join(TWO), "--out", str(out), "--no-plots"]) == 0
    assert not (out / "starts.png").exists()


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_experiment_parameters_in_python(two_solution):
    """Experiment objects, and a free key an experiment's file gives otherwise is said to be shared."""
    data = _targets(two_solution, ["force_MC", "force_PC"])
    other = kd.load_parameters(overrides={"ligaments.MC.stiffness": 2.0e7})
    result = fit(data, free=list(TWO), experiments=[Experiment(data, other, name="copy")])
    assert result.warnings == ["experiment copy gives ligaments.MC.stiffness = 2e+07; a free parameter is shared, "
                               "so it starts from experiment 1's 1.5e+07"]
    assert max(abs(v / TWO[k] - 1) for k, v in zip(result.keys, result.values)) < 1e-6


@pytest.mark.slow
def test_the_ipopt_formulation_finds_the_same_fit():
    """The benchmark case with noise: IPOPT on the single-shooting NLP and the trust region agree to IPOPT's
    tolerance, in values, standard errors and noise levels."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
    from fit_benchmark import targets

    data = targets(1.0, kd.api.DEFAULT_METHOD)
    # Bounded by iterations, not time: IPOPT's solves take seconds each here, more on a loaded machine.
    ours, theirs = fit(data), fit(data, optimizer="ipopt", max_time=math.inf)
    assert theirs.status is kd.Status.CONVERGED and ours.status == "converged"
    assert theirs.settings["optimizer_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert ours.values == pytest.approx(theirs.values, rel=1e-5)
    assert ours.std_errors == pytest.approx(theirs.std_errors, rel=1e-4)
    assert ours.solves == theirs.solves  # the same reweighting
    assert theirs.to_dict()["settings"]["optimizer"] == "ipopt" and "IPOPT: converged" in theirs.table()


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_the_figures_of_starts_and_profiles(two_solution, tmp_path):
    """The waterfall and the profiles: what they draw, labels with units, titles that say what the fit is,
    every line in a legend, no small text, and --format's suffixes."""
    from matplotlib.text import Text

    from kneedae.plots import plot_fit, plot_profiles, plot_starts
    from kneedae.style import MIN_FONT_PT

    data = _targets(two_solution, ["force_MC"], noise=1.0, std=True)
    result = fit(data, free=["ligaments.MC.stiffness"], starts=3, profile=True)
    waterfall = plot_starts(result, tmp_path / "starts.png", fmt="svg")
    (ax,) = waterfall.axes
    (best,) = ax.get_lines()
    np.testing.assert_allclose(best.get_ydata(), sorted(r.objective for r in result.starts))
    assert ax.get_title() == f"3 starts: 100% reach the best objective, {min(best.get_ydata()):.6g}"
    assert waterfall.get_suptitle() == "starts of the fit of ligaments.MC.stiffness (generalized-alpha); start: " \
                                       "paper preset"
    figure = plot_profiles(result, tmp_path / "profiles.png")
    (ax,) = [a for a in figure.axes if a.get_visible()]
    assert ax.get_xlabel().startswith("ligaments.MC.stiffness (N/m^2") and ax.get_title() == IDENTIFIABLE
    profile = result.profiles["ligaments.MC.stiffness"]
    # Drawn through the optimum: zero at the fitted value, between the sides' points.
    line = ax.get_lines()[0]
    np.testing.assert_allclose(line.get_ydata(), sorted([p.delta for p in profile.lower.points] + [0.0],
                                                        reverse=True) + [p.delta for p in profile.upper.points])
    assert line.get_xdata()[len(profile.lower.points)] == result.values[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()][:3] == ["profile", "95 % threshold 1.92", "fit"]
    # Every start agrees: the ticks are differences from the best objective, said once in the label.
    assert waterfall.axes[0].get_ylabel() == f"objective - {min(best.get_ydata()):.6g} (1)"
    # A long title is wrapped inside the figure, and the fitted time window is marked.
    long = dataclasses.replace(result, keys=[f"ligaments.{m}.reference_length" for m in "ABCDEFGH"],
                               settings={**result.settings, "t_range": [0.05, 0.15]})
    window = plot_fit(long)
    window.draw_without_rendering()
    title = window.get_suptitle()
    assert "\n" in title and window._suptitle.get_window_extent().x1 <= window.bbox.x1
    assert window._suptitle.get_window_extent().x0 >= 0
    spans = [p for p in window.axes[0].patches if p.get_label() == "fitted window"]
    assert len(spans) == 1 and spans[0].get_x() == 0.05 and spans[0].get_width() == pytest.approx(0.1)
    for fig in (waterfall, figure, window):
        small = [t.get_text() for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()
                 and t.get_fontsize() < MIN_FONT_PT]
        assert not small
    assert (tmp_path / "starts.svg").read_text().lstrip().startswith("<?xml")
    assert (tmp_path / "profiles.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_identifiability_report_names_the_combinations_the_data_determine():
    """A Fisher information that determines log MC + log LC to 1 % and log MC - log LC to 30 % (one standard
    deviation, each in the unit-norm direction): the report names the product and the ratio with their 95 %
    intervals, the trade-off, and the classes from the Wald intervals against the bounds."""
    from kneedae.fitting import identifiability as ident

    keys = ["ligaments.MC.stiffness", "ligaments.LC.stiffness"]
    v_sum, v_diff = np.array([1.0, 1.0]) / np.sqrt(2), np.array([1.0, -1.0]) / np.sqrt(2)
    fisher = np.outer(v_sum, v_sum) / 0.01**2 + np.outer(v_diff, v_diff) / 0.3**2
    best, worst = ident.combinations(fisher, keys, [True, True], 1.96)
    assert best.name == "MC x LC" and worst.name == "MC / LC"
    # Scaled so that the largest exponent is 1: sd 0.01 * sqrt(2) of log(MC x LC).
    assert best.sd == pytest.approx(0.01 * np.sqrt(2)) and best.interval == f"+/-{100 * np.expm1(1.96 * best.sd):.2g} %"
    assert worst.interval == "a factor 2.3"
    se = ident.standard_errors(fisher)
    np.testing.assert_allclose(se, np.sqrt(np.diag(np.linalg.inv(fisher))))
    cov = np.linalg.inv(fisher)
    r = cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])
    assert r == pytest.approx((0.01**2 - 0.3**2) / (0.01**2 + 0.3**2))  # -0.998
    assert ident._trade_offs(fisher, keys, ident._short(keys), se) == [
        f"MC and LC trade off (correlation {r:.2f}: the data take one for the other)"]
    free = [FreeParameter(k, 1.5e7, True, 1.0, 5e6, 4.5e7) for k in keys]
    assert ident.wald_classes(free, np.zeros(2), np.array([0.1, 0.9]), 1.96) == {
        keys[0]: fitting.IDENTIFIABLE, keys[1]: fitting.PRACTICAL}
    assert ident.wald_classes(free, np.zeros(2), np.array([0.1, np.inf]), 1.96)[keys[1]] == fitting.STRUCTURAL
    singular = np.outer(v_sum, v_sum)  # the ratio not determined at all
    assert ident.combinations(singular, keys, [True, True], 1.96)[1].interval == "not determined"
    assert np.all(np.isinf(ident.standard_errors(singular)))


def test_an_identifiable_parameter_with_a_wide_interval_is_printed_so():
    """The class identifiable says only that the 95 % interval lies inside the bounds of the search (a factor
    3 either side by default): one beyond +/-25 % (ident.WIDE) is printed "identifiable but wide", saying so;
    the classes themselves (fit.json's ``classes``) keep their names."""
    from kneedae.fitting import identifiability as ident

    keys = ["ligaments.MC.stiffness", "ligaments.LC.stiffness", "ligaments.AC.stiffness"]
    free = [FreeParameter(k, 1.5e7, True, 1.0, 5e6, 4.5e7) for k in keys]
    se = np.array([0.05, 0.2, 0.9])  # scaled (log): 95 % intervals +/-10 %, +/-48 %, past the bounds
    assert ident.WIDE == 0.25
    fisher = np.diag(1 / se**2)
    report = ident.IdentifiabilityReport(
        "Fisher information at the fit, Wald intervals", ident.wald_classes(free, np.zeros(3), se, 1.96),
        ident.combinations(fisher, keys, [True] * 3, 1.96),
        {k: ident._in_words(s, 1.96, True) for k, s in zip(keys, se)}, [],
        relative={k: ident._relative(s, 1.96) for k, s in zip(keys, se)})
    assert report.classes == {keys[0]: fitting.IDENTIFIABLE, keys[1]: fitting.IDENTIFIABLE, keys[2]: fitting.PRACTICAL}
    assert [report.wide(k) for k in keys] == [False, True, False]
    lines = report.lines()
    assert lines[1] == "  ligaments.MC.stiffness: identifiable, 95 % interval +/-10 %"
    assert lines[2] == ("  ligaments.LC.stiffness: identifiable but wide, 95 % interval +/-48 % "
                        "(inside the bounds of the search, wider than +/-25 %)")
    assert lines[3].startswith("  ligaments.AC.stiffness: practically non-identifiable, 95 % interval a factor")
    told = report.to_dict()
    assert told["wide"] == [keys[1]] and told["classes"] == report.classes
    assert told["relative_half_width"][keys[1]] == pytest.approx(np.expm1(1.96 * 0.2))
