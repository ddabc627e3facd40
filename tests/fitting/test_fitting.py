"""Parameter identification: recovery, intervals, subsets, sampling, identifiability, bad input."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

import kneedae as kd
from kneedae import cli, fitting
from kneedae.fitting import TargetError, Targets, fit, sample
from kneedae.provenance import parameters_digest

FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]
STIFFNESS = [f"ligaments.{m}.stiffness" for m in ("MC", "LC", "AC", "PC")]
# Every stiffness changed by 20-40 % from the preset.
TRUTH = {"ligaments.MC.stiffness": 1.5e7 * 1.3, "ligaments.LC.stiffness": 1.5e7 * 0.75,
         "ligaments.AC.stiffness": 3.0e7 * 1.25, "ligaments.PC.stiffness": 3.5e7 * 0.65}
GRID_TIMES = np.arange(1, 201) * 1e-3  # 200 samples on the step grid over 0.2 s


@pytest.fixture(scope="module")
def truth_solution():
    return kd.simulate(overrides=TRUTH)


def _targets(sol, times, columns, noise=0.0, seed=0, std=False):
    rng = np.random.default_rng(seed)
    values = sample(sol, times, columns)
    data = {"t": np.asarray(times)}
    for j, c in enumerate(columns):
        data[c] = values[:, j] + noise * rng.standard_normal(len(times))
        if std:
            data[f"std_{c}"] = np.full(len(times), noise)
    return data


def _relative_errors(result, truth):
    return {k: abs(v / truth[k] - 1) for k, v in zip(result.keys, result.values)}


def test_recovers_four_stiffnesses_from_noiseless_forces(truth_solution):
    result = fit(_targets(truth_solution, GRID_TIMES, FORCES))
    assert result.keys == STIFFNESS
    assert np.allclose(result.start, [1.5e7, 1.5e7, 3.0e7, 3.5e7])
    assert max(_relative_errors(result, TRUTH).values()) < 1e-6
    assert result.status == "converged" and result.settings["optimizer"] == "trust-region"
    assert result.warnings == []
    # The fitted parameter set reproduces the targets through an independent forward run.
    assert max(result.forward_difference.values()) < 1e-6
    for key, value in TRUTH.items():
        assert result.params[key] == pytest.approx(value, rel=1e-6)


@pytest.fixture(scope="module")
def noisy(truth_solution):
    """Four forces with 1 N of noise (unknown to the fit), and the fit of the four stiffnesses."""
    data = _targets(truth_solution, GRID_TIMES, FORCES, noise=1.0, seed=0)
    return data, fit(data)


@pytest.mark.slow
def test_noise_intervals_cover_the_truth_and_rms_matches_the_noise(noisy):
    result = noisy[1]
    for i, key in enumerate(result.keys):
        lo, hi = result.intervals[i]
        assert lo < TRUTH[key] < hi, key
        assert lo < result.values[i] < hi
        assert result.std_errors[i] > 0
    for column, rms in result.residual_rms.items():
        assert 0.85 < rms < 1.15, column
        assert result.noise_std[column]["source"] == "estimated"
        assert result.noise_std[column]["value"] == pytest.approx(1.0, abs=0.15)
    assert result.solves >= 2  # four columns of unknown noise: reweighted solves until the levels settle
    assert result.quantile == pytest.approx(1.9630, abs=1e-3)  # Student's t, 796 degrees of freedom
    corr = result.correlation
    assert np.allclose(np.diag(corr), 1) and np.allclose(corr, corr.T)


@pytest.mark.slow
def test_standard_errors_match_an_independent_finite_difference_covariance(noisy):
    # Gauss-Newton covariance from scratch: central differences of forward runs (kneedae.simulate,
    # not the NLP) in log stiffness, each column weighted by its noise level estimated from the
    # residuals with the parameters' share of the degrees of freedom, cov = (S^T S)^-1.
    data, result = noisy
    targets = np.column_stack([data[c] for c in FORCES])
    base = kd.load_parameters()

    def curves(log_values):
        params = base.updated({k: float(v) for k, v in zip(result.keys, np.exp(log_values))})
        return sample(kd.simulate(params), GRID_TIMES, FORCES)

    u = np.log(result.values)
    residual = curves(u) - targets
    m, k = residual.shape[0], len(u)
    sigma = np.sqrt(np.sum(residual**2, axis=0) / (m - k * m / residual.size))
    jac = np.empty(residual.shape + (k,))
    for i in range(k):
        du = np.zeros(k)
        du[i] = 1e-4
        jac[..., i] = (curves(u + du) - curves(u - du)) / 2e-4
    weighted = (jac / sigma[None, :, None]).reshape(-1, k)
    cov = np.linalg.inv(weighted.T @ weighted)
    se_log = np.sqrt(np.diag(cov))
    assert [result.noise_std[c]["value"] for c in FORCES] == pytest.approx(sigma, rel=1e-6)
    assert result.std_errors == pytest.approx(se_log * result.values, rel=1e-4)
    assert result.correlation == pytest.approx(cov / np.outer(se_log, se_log), abs=1e-4)
    # At the optimum: one more Gauss-Newton step on these residuals is a tiny fraction of a standard error.
    step = np.linalg.lstsq(weighted, (residual / sigma).ravel(), rcond=None)[0]
    assert np.all(np.abs(step) < 0.01 * se_log)
    # Intervals: Student's t with the residual degrees of freedom, symmetric in log scale.
    q = fitting.t_quantile(0.975, residual.size - k)
    assert result.intervals == pytest.approx(np.column_stack([result.values * np.exp(-q * se_log),
                                                              result.values * np.exp(q * se_log)]), rel=1e-6)


@pytest.mark.slow
def test_reweighted_noisy_fit_passes_its_own_convergence_check():
    # Two stiffnesses from four noisy forces of unknown noise: each solve's weights are the levels
    # estimated after the one before. The check after the solves must judge the objective the last one
    # minimised; judged with the levels re-estimated after it, this seed failed with IPOPT (two solves)
    # "short of the optimum" (one more step of 0.02 standard errors, Solve_Succeeded).
    truth = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}
    sol = kd.simulate(overrides=truth)
    result = fit(_targets(sol, GRID_TIMES, FORCES, noise=1.0, seed=109), free=list(truth))
    assert result.solves >= 2
    for i, key in enumerate(result.keys):
        assert result.intervals[i, 0] < truth[key] < result.intervals[i, 1], key
    # One more Gauss-Newton step on the last solve's objective moves no parameter by 1 % of its standard error
    # (the fit's own check; MINPACK's ftol of 1e-8 on an objective of about 400 leaves 0.3 %, 2.4e-6 scaled).
    assert result.settings["final_gauss_newton_step"] < 1e-2 * np.min(result.std_errors / result.values)
    assert not [w for w in result.warnings if "Gauss-Newton" in w]


@pytest.mark.slow
def test_given_std_sets_the_weights_and_the_normal_quantile(truth_solution):
    result = fit(_targets(truth_solution, GRID_TIMES, FORCES, noise=1.0, seed=1, std=True))
    assert result.solves == 1
    assert result.quantile == pytest.approx(1.959964, abs=1e-5)
    assert all(v["source"] == "given" and v["value"] == 1.0 for v in result.noise_std.values())
    for i, key in enumerate(result.keys):
        assert result.intervals[i, 0] < TRUTH[key] < result.intervals[i, 1], key


@pytest.mark.slow
def test_subset_fit_leaves_the_others_at_their_file_values():
    truth = {"ligaments.MC.stiffness": 1.5e7 * 1.35, "ligaments.AC.stiffness": 3.0e7 * 0.7}
    sol = kd.simulate(overrides=truth)
    result = fit(_targets(sol, GRID_TIMES, FORCES), free=list(truth))
    assert result.keys == list(truth)
    assert max(_relative_errors(result, truth).values()) < 1e-6
    assert result.params["ligaments.LC.stiffness"] == 1.5e7
    assert result.params["ligaments.PC.stiffness"] == 3.5e7


@pytest.mark.slow
def test_coarse_off_grid_targets(truth_solution):
    times = np.linspace(0.00237, 0.19913, 37)  # 37 samples, none on the 1e-4 s grid
    assert np.all(np.abs(times / 1e-4 - np.round(times / 1e-4)) > 1e-3)
    result = fit(_targets(truth_solution, times, FORCES))
    assert max(_relative_errors(result, TRUTH).values()) < 1e-6


@pytest.mark.slow
def test_flexion_alone_determines_the_stiffnesses(truth_solution):
    result = fit(_targets(truth_solution, GRID_TIMES, ["flexion_deg"]))
    assert max(_relative_errors(result, TRUTH).values()) < 1e-6


@pytest.mark.slow
def test_other_parameters_by_key():
    base = kd.load_parameters()
    l_lc = kd.get_model(base).reference_lengths(base)[1]
    truth = {"ligaments.initial_strain": 0.025, "friction.mu": 0.012, "ligaments.LC.reference_length": 0.99 * l_lc}
    sol = kd.simulate(base.updated(truth))
    columns = ["contact_force", "flexion_deg", "force_LC", "force_MC"]
    result = fit(_targets(sol, GRID_TIMES, columns), base, free=list(truth))
    assert max(_relative_errors(result, truth).values()) < 1e-5
    assert result.scales == ["linear", "linear", "log"]
    assert result.params["ligaments.LC.reference_length"] == pytest.approx(truth["ligaments.LC.reference_length"])


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_profile_coefficient_moves_the_initial_pose():
    base = kd.load_parameters()
    profile = base["femur.profile"]
    profile[2] *= 1.01
    sol = kd.simulate(base.updated({"femur.profile": profile}))
    result = fit(_targets(sol, GRID_TIMES, ["flexion_deg", "contact_force"]), base, free=["femur.profile[2]"])
    assert result.values[0] == pytest.approx(profile[2], rel=1e-6)


@pytest.mark.slow
def test_slack_ligament_is_reported_not_determined(tmp_path, capsys):
    slack = "ligaments.PC.reference_length=0.045"  # longer than PC ever gets: slack throughout
    base = kd.load_parameters(overrides=[slack])
    assert np.all(kd.simulate(base)["force_PC"] == 0)
    sol = kd.simulate(base.updated({"ligaments.MC.stiffness": 1.8e7}))
    targets = _write_csv(tmp_path / "targets.csv", _targets(sol, GRID_TIMES, ["force_MC", "force_LC"]))
    out = tmp_path / "out"
    free = "ligaments.MC.stiffness,ligaments.PC.stiffness"
    assert cli.main(["fit", str(targets), "--set", slack, "--free", free, "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    warning = next(line for line in printed.splitlines() if line.startswith("warning: "))
    assert "ligaments.PC.stiffness" in warning and "insensitive" in warning
    assert "not determined" in next(line for line in printed.splitlines() if line.startswith("ligaments.PC"))
    record = json.loads((out / "fit.json").read_text())
    assert record["warnings"] == [warning[len("warning: "):]]
    pc, mc = record["free"]["ligaments.PC.stiffness"], record["free"]["ligaments.MC.stiffness"]
    assert pc["identifiable"] is False and pc["std_error"] is None and pc["ci95"] == [None, None]
    assert pc["value"] == pc["start"] == 3.5e7  # no information: it stays where it started
    assert mc["identifiable"] is True and mc["std_error"] > 0
    assert mc["value"] == pytest.approx(1.8e7, rel=1e-6)
    assert record["correlation"]["matrix"][1] == [None, None]
    assert kd.load_parameters(out / "fitted.toml")["ligaments.PC.reference_length"] == 0.045
    assert record["versions"]["kneedae"] == kd.__version__
    assert record["parameters_digest"] == parameters_digest(kd.load_parameters(out / "fitted.toml").data)
    assert record["start_parameters_digest"] == parameters_digest(base.data)


def test_covariance_flags_correlated_and_near_singular_pairs():
    rng = np.random.default_rng(2)
    a = rng.standard_normal(300)
    sens = np.column_stack([a, a + 1e-6 * rng.standard_normal(300), rng.standard_normal(300)])
    keys = ["x", "y", "z"]
    se, corr, warnings = fitting.covariance(sens, keys)
    assert any("x and y are correlated" in w for w in warnings)
    assert any("near-singular" in w for w in warnings)
    assert abs(corr[0, 1]) > 0.99 and abs(corr[0, 2]) < 0.2
    se, corr, warnings = fitting.covariance(rng.standard_normal((300, 3)), keys)
    assert warnings == []
    assert np.all(se > 0)


@pytest.mark.parametrize("method", ["generalized-alpha", "newmark"])
def test_sample_is_the_solution_on_the_grid(method):
    """Each solver's solution is read as that solver sees it: the damped method's N as it is,
    Newmark's with its period-2h mode filtered; between steps on the method's interpolant."""
    sol = kd.simulate(overrides=TRUTH, method=method)
    idx = np.arange(10, 1990, 37)
    values = sample(sol, sol.t[idx], ["force_MC", "flexion_deg", "contact_force"])
    assert np.allclose(values[:, 0], sol["force_MC"][idx], rtol=1e-12, atol=1e-9)
    assert np.allclose(values[:, 1], sol["flexion_deg"][idx], rtol=1e-13)
    filtered = (sol.N[idx - 1] + 2 * sol.N[idx] + sol.N[idx + 1]) / 4
    assert np.allclose(values[:, 2], filtered if method == "newmark" else sol.N[idx], rtol=1e-12)
    mid = sample(sol, sol.t[idx] + 5e-5, ["flexion_deg"])[:, 0]
    lo, hi = np.minimum(sol["flexion_deg"][idx], sol["flexion_deg"][idx + 1]), np.maximum(
        sol["flexion_deg"][idx], sol["flexion_deg"][idx + 1])
    assert np.all((mid >= lo - 1e-9) & (mid <= hi + 1e-9))


def test_t_quantile_matches_tabulated_values():
    # Student's t 0.975 quantiles (scipy.stats.t.ppf), so that the check does not need scipy.
    table = {1: 12.706204736174694, 3: 3.1824463052837078, 12: 2.1788128296672284, 200: 1.9718962236339088,
             5000: 1.9604385517065073}
    for dof, value in table.items():
        assert fitting.t_quantile(0.975, dof) == pytest.approx(value, rel=1e-9)
    assert fitting.t_quantile(0.025, 12) == pytest.approx(-table[12], rel=1e-9)
    assert fitting.t_quantile(0.975, np.inf) == pytest.approx(1.959963984540054, rel=1e-12)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_fit_stopped_at_its_iteration_limit_returns_its_best_point(truth_solution):
    targets = _targets(truth_solution, GRID_TIMES, FORCES)
    stopped = fit(targets, max_iter=1, what_would_help=False)
    assert stopped.status is kd.Status.STOPPED and stopped.stopped_by == "max_iter" and stopped.iterations == 1
    record = stopped.to_dict()
    assert record["status"] == "stopped" and record["stopped_by"] == "max_iter" and record["success"] is False
    assert record["cost"] > 0 and record["gradient_norm"] > 0 and record["step_norm"] > 0
    done = fit(targets, what_would_help=False)
    assert done.status is kd.Status.CONVERGED and done.stopped_by is None
    assert done.cost < 1e-6 * stopped.cost  # noiseless targets: the converged fit reproduces them


# --- the command line ----------------------------------------------------------------------


def _write_csv(path, data):
    """A targets CSV of columns of numbers; NaN as an empty cell (no sample of that column then)."""
    columns = list(data)
    rows = zip(*(np.asarray(data[c]) for c in columns))
    text = "".join(",".join("" if np.isnan(v) else repr(float(v)) for v in r) + "\n" for r in rows)
    path.write_text(",".join(columns) + "\n" + text)
    return path


@pytest.mark.slow
def test_cli_fit_writes_results_that_simulate_accepts(truth_solution, tmp_path, capsys):
    targets = _write_csv(tmp_path / "targets.csv", _targets(truth_solution, GRID_TIMES[::4], FORCES))
    out = tmp_path / "out"
    clock = time.perf_counter()
    assert cli.main(["fit", str(targets), "--out", str(out)]) == 0
    elapsed = time.perf_counter() - clock
    printed = capsys.readouterr().out
    assert "ligaments.MC.stiffness" in printed and "residual RMS" in printed
    record = json.loads((out / "fit.json").read_text())
    assert record["success"] is True and record["status"] == "converged"
    assert set(record["free"]) == set(STIFFNESS)
    for key, entry in record["free"].items():
        assert entry["value"] == pytest.approx(TRUTH[key], rel=1e-6)
        assert entry["ci95"][0] <= entry["value"] <= entry["ci95"][1]
    assert set(record["residual_rms"]) == set(FORCES)
    assert all(rms < 1e-6 for rms in record["residual_rms"].values())
    assert record["correlation"]["keys"] == STIFFNESS
    corr = np.array(record["correlation"]["matrix"])
    assert corr.shape == (4, 4) and np.allclose(np.diag(corr), 1) and np.allclose(corr, corr.T)
    assert np.all(np.abs(corr[~np.eye(4, dtype=bool)]) < 1)
    # the fit's own clock lies within the command's (seconds, not milliseconds), whatever the machine's speed
    assert record["iterations"] > 0 and 0 < record["wall_time_s"] <= elapsed and record["warnings"] == []
    assert (out / "fit.png").stat().st_size > 10_000
    fitted = kd.load_parameters(out / "fitted.toml")
    for key, value in TRUTH.items():
        assert fitted[key] == pytest.approx(value, rel=1e-6)
    assert cli.main(["simulate", "--config", str(out / "fitted.toml"), "--out", str(tmp_path / "sim"),
                     "--no-plots"]) == 0


@pytest.mark.parametrize("content, message", [
    ("", "empty targets file"),
    ("time,force_MC\n0.01,1\n", "no column 't'"),
    ("t,force_XY\n0.01,1\n0.02,2\n", "unknown column 'force_XY'"),
    ("t,force_MC\n0.01,1\n0.3,2\n", "outside the horizon"),
    ("t,force_MC\n0.02,1\n0.01,2\n", "times must increase"),
    ("t,force_MC\n0.01,1\n0.02,nan\n", "is not finite"),
    ("t,force_MC\n0.01,1\n0.02,abc\n", "'abc' is not a number"),
    ("t,force_MC,std_force_MC\n0.01,1,1\n0.02,2,0\n", "must be positive"),
    ("t,force_MC,std_contact_force\n0.01,1,1\n0.02,2,1\n", "not a target column"),
    ("t\n0.01\n", "no target column"),
    ("t,force_MC\n", "no samples"),
    ("\n \n", "empty targets file"),
    ("t,force_MC,\n0.01,1,\n", "line 1: column 3 of the header has no name"),
    ("t,force_MC,force_MC\n0.01,1,1\n", "column 'force_MC' appears twice"),
    ("t,force_MC\n\n0.01,1\n\n0.02,x\n", "line 5, column 'force_MC': 'x' is not a number"),
    ("t,force_MC\n0.01,1,2\n", "line 2 has 3 fields"),
    ("t,force_MC\n-0.01,1\n0.02,2\n", "t = -0.01 is outside the horizon"),
    ("t,force_MC\n0.01,1\n0.01,2\n", "sample 2 has t = 0.01 after t = 0.01"),
    ("t,force_MC\n0.01,inf\n0.02,2\n", "value inf is not finite"),
    (b"t,force_MC\n0.01,1\xe9\n", "not UTF-8 text (byte 0xe9"),
])
def test_cli_bad_targets_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "targets.csv"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    out = tmp_path / "out"
    assert cli.main(["fit", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert "np.float64" not in err  # numbers as the user wrote them, not numpy's repr
    assert not out.exists()


def test_a_directory_as_targets_is_one_line(tmp_path, capsys):
    assert cli.main(["fit", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "cannot read the targets file" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("raw", [
    b"t,force_MC,force_LC\r\n0.01,1,2\r\n0.02,3,4\r\n",  # Windows line endings
    b"\xef\xbb\xbft,force_MC,force_LC\n0.01,1,2\n0.02,3,4\n",  # UTF-8 byte-order mark (Excel's "CSV UTF-8")
    b" t , force_MC ,force_LC\n0.01, 1 ,2\n\n0.02,3, 4\n\n",  # spaces, blank lines
])
def test_read_targets_accepts_what_spreadsheets_write(tmp_path, raw):
    path = tmp_path / "targets.csv"
    path.write_bytes(raw)
    targets = fitting.read_targets(path)
    assert targets.columns == ["force_MC", "force_LC"]
    assert targets.t.tolist() == [0.01, 0.02]
    assert targets.values.tolist() == [[1, 2], [3, 4]]


def test_a_free_key_and_a_bound_are_named_as_their_caller_gives_them(tmp_path, capsys):
    """A key that cannot be freed is ``free='KEY'`` from kd.fit, ``identify='KEY'`` from a design and the flag on
    the command line (``--free KEY``, ``--identify KEY``); a bad bound ``bounds={'KEY': ...}`` or ``--bound
    KEY=LO,HI``. The error is a ParameterError of key free, and survives a trip to a worker process, worded as
    where it was raised."""
    import pickle

    from kneedae.errors import on_the_command_line
    from kneedae.fitting.free import BoundError, FreeError, free_parameters

    params = kd.preset()
    model = kd.get_model(params)
    for given, spoken in (("free", "free='friction.mu'"), ("identify", "identify='friction.mu'")):
        with pytest.raises(FreeError) as error:
            free_parameters(params, model, ["friction.mu", "friction.mu"], given=given)
        assert str(error.value) == f"{spoken}: named twice" and error.value.key == "free"
        assert str(pickle.loads(pickle.dumps(error.value))) == str(error.value)
    with on_the_command_line(flags=["--free", "--bound"]), pytest.raises(FreeError, match="^--free friction.mu: named"):
        free_parameters(params, model, ["friction.mu", "friction.mu"])
    with pytest.raises(BoundError, match=r"^bounds=\{'ligaments.MC.stiffness': \(1.0, 2.0\)\}: "):
        free_parameters(params, model, ["ligaments.MC.stiffness"], {"ligaments.MC.stiffness": (1.0, 2.0)})
    with on_the_command_line(flags=["--bound"]), pytest.raises(BoundError, match="^--bound friction.mu=0,1: not a "):
        free_parameters(params, model, ["ligaments.MC.stiffness"], {"friction.mu": (0, 1)})
    assert cli.main(["design", "--identify", "friction.mu,friction.mu", "--out", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err == "kneedae: error: --identify friction.mu: named twice\n"
    with on_the_command_line(flags=["--free", "--bound"]), pytest.raises(BoundError) as error:
        free_parameters(params, model, ["ligaments.MC.stiffness"], {"friction.mu": (0, 1)})
    assert str(error.value) == "--bound friction.mu=0,1: not a free parameter (bounds apply to the keys of --free)"
    assert str(pickle.loads(pickle.dumps(error.value))) == str(error.value)
    assert str(fitting.free.FreeError("", "no parameter to fit")) == "free=[]: no parameter to fit"


def test_cli_unknown_free_key_and_missing_file(tmp_path, capsys):
    path = _write_csv(tmp_path / "t.csv", {"t": [0.01, 0.02, 0.03], "force_MC": [1.0, 2.0, 3.0]})
    assert cli.main(["fit", str(path), "--free", "ligaments.XX.stiffness", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--free ligaments.XX.stiffness: the parameter set has no ligament XX: define [ligaments.XX]" in err \
        and err.count("\n") == 1
    assert cli.main(["fit", str(path), "--free", "ligaments.MC.stifness", "--out", str(tmp_path)]) == 2
    assert "did you mean ligaments.MC.stiffness?" in capsys.readouterr().err
    assert cli.main(["fit", str(path), "--free", "friction.mu,friction.mu", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--free friction.mu: named twice" in err and err.count("\n") == 1
    for empty in ("", ",", " , "):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["fit", str(path), "--free", empty, "--out", str(tmp_path)])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert "--free: expected comma-separated parameter keys" in err and err.count("\n") == 1
    assert cli.main(["fit", str(tmp_path / "missing.csv"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cannot read" in err and err.count("\n") == 1
    assert not (tmp_path / "fit.json").exists()


@pytest.mark.slow
def test_cli_fit_stopped_at_its_limit_exits_1_with_its_best_point(truth_solution, tmp_path, capsys):
    targets = _write_csv(tmp_path / "targets.csv", _targets(truth_solution, GRID_TIMES[::4], FORCES))
    out = tmp_path / "out"
    assert cli.main(["fit", str(targets), "--out", str(out), "--max-iter", "1", "--no-plots"]) == 1
    captured = capsys.readouterr()
    assert captured.err.splitlines()[-1] == (
        "kneedae: fit stopped at the iteration limit (--max-iter 1) before it converged; the files hold the best "
        "point found: raise --max-iter to go on")
    assert "trust region: stopped at max_iter, 1 iteration in 1 solve" in captured.out
    record = json.loads((out / "fit.json").read_text())
    assert record["status"] == "stopped" and record["stopped_by"] == "max_iter" and record["success"] is False
    fitted = kd.load_parameters(out / "fitted.toml")  # the best point, a complete parameter file
    assert all(fitted[key] == pytest.approx(record["free"][key]["value"], rel=1e-12) for key in STIFFNESS)


def test_targets_from_columns_rejects_ragged_input():
    with pytest.raises(TargetError, match="has 2 values"):
        Targets.from_columns({"t": [0.0, 0.1, 0.2], "force_MC": [1.0, 2.0]})


def _engine(data, free, method, optimizer="trust-region", overrides=None):
    """The optimiser a fit of ``data`` builds (its residuals and their Jacobian)."""
    import sys

    from kneedae.fitting.engines import EngineSpec

    setup = sys.modules["kneedae.fitting.fit"]._setup(data, None, free, overrides, method, optimizer, None, None,
                                                     None, ())
    return EngineSpec(method, optimizer, [(e.params, e.targets, e.grid) for e in setup.experiments], setup.free,
                      10).build()


def _contact_force_gap(method, monkeypatch=None, raw_newmark=False):
    """Largest gap between the NLP's exact sensitivity of contact-force residuals and central finite
    differences of its own residuals (step 1e-3 in the scaled parameters), relative to the largest entry."""
    from kneedae.solvers.newmark import NewmarkSolver

    if raw_newmark:
        monkeypatch.setattr(NewmarkSolver, "observed_contact_force", lambda self, N: N)
    truth = {"ligaments.MC.stiffness": 1.95e7, "ligaments.PC.stiffness": 2.275e7}
    sol = kd.simulate(overrides=truth, method=method)
    data = {"t": GRID_TIMES, "contact_force": sample(sol, GRID_TIMES, ["contact_force"])[:, 0]}
    engine = _engine(data, [*truth, "ligaments.LC.stiffness"], method)
    sigma, u0, step = [np.ones((len(GRID_TIMES), 1))], np.array([0.1, -0.2, 0.05]), 1e-3
    exact = engine.evaluate(u0, sigma)[1]

    def residual(u):
        return engine.evaluate(u, sigma)[0]

    fd = np.column_stack([(residual(u0 + step * e) - residual(u0 - step * e)) / (2 * step) for e in np.eye(3)])
    return float(np.max(np.abs(exact - fd)) / np.max(np.abs(exact)))


@pytest.mark.slow
def test_the_contact_force_is_differentiable_unfiltered(monkeypatch):
    """The damped default method's N is a smooth function of the parameters: exact derivatives and finite
    differences of contact-force residuals agree to 1.3e-5 (relative), with no filter. Newmark's raw N,
    read without its (1, 2, 1)/4 filter, does not: 2.7e-2 (its undamped period-2h mode follows the Newton
    tolerance from one parameter value to the next)."""
    assert kd.api.DEFAULT_METHOD == "generalized-alpha"
    assert _contact_force_gap("generalized-alpha") < 1e-4
    assert _contact_force_gap("newmark", monkeypatch, raw_newmark=True) > 1e-2


# --- bounds on the input of a fit ----------------------------------------------------------------------


@pytest.mark.parametrize("content, message", [
    ("t,force_MC\n0.01," + "1" * 200_000 + "\n", "line 2: a field longer than 131,072 characters"),
    ("t,force_MC\n0.01," + "1" * 5000 + "\n", "line 2, column 'force_MC': '111111"),
    ("t,force_MC\n0.01," + "x" * 100_000 + "\n", "is not a number"),
    ("t,force_MC\n0.01,1e999\n", "line 2, column 'force_MC': '1e999' does not fit a floating-point number"),
    ("t," + "c" * 100_000 + "\n0.01,1\n", "unknown column 'ccccccccc"),
])
def test_cli_targets_beyond_bounds_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "targets.csv"
    path.write_text(content)
    out = tmp_path / "out"
    assert cli.main(["fit", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and len(err) < 500
    assert not out.exists()


def test_targets_file_limits(tmp_path, monkeypatch):
    from kneedae.fitting import targets as module

    monkeypatch.setattr(module, "MAX_FILE_BYTES", 1000)
    big = tmp_path / "big.csv"
    big.write_text("t,force_MC\n" + "0.01,1\n" * 200)
    with pytest.raises(TargetError, match=r"big.csv: cannot read the targets file: larger than 1,000 bytes, the "
                                          r"limit of a targets file"):
        fitting.read_targets(big)
    monkeypatch.setattr(module, "MAX_FILE_BYTES", 64 * 2**20)
    monkeypatch.setattr(module, "MAX_SAMPLES", 50)  # the file is read row by row, and stops at the limit
    with pytest.raises(TargetError, match=r"big.csv: line 52: more than 50 samples, the limit of a fit"):
        fitting.read_targets(big)
    with pytest.raises(TargetError, match=r"targets: 51 samples, more than the limit of a fit \(50\)"):
        Targets.from_columns({"t": np.arange(51) * 1e-3, "force_MC": np.ones(51)})


def test_the_documented_limits_of_a_targets_file_hold(tmp_path):
    """docs/fitting.md's limits, as a user meets them: 100,000 samples are taken and one more refused; a file of
    64 MiB and one byte is refused before it is read."""
    t = np.arange(100_001) * 1e-5
    assert len(Targets.from_columns({"t": t[:-1], "force_MC": np.ones(100_000)}).t) == 100_000
    with pytest.raises(TargetError, match=r"100,001 samples, more than the limit of a fit \(100,000\)"):
        Targets.from_columns({"t": t, "force_MC": np.ones(100_001)})
    big = tmp_path / "big.csv"
    with open(big, "wb") as handle:  # sparse: no 64 MiB written
        handle.truncate(64 * 2**20 + 1)
    with pytest.raises(TargetError, match=r"big.csv: cannot read the targets file: larger than 64 MiB, the limit "
                                          r"of a targets file$"):
        fitting.read_targets(big)


@pytest.mark.skipif(not __import__("os").path.exists("/dev/zero"), reason="no /dev/zero")
def test_cli_fit_of_a_device_is_refused_before_it_is_read(tmp_path, capsys):
    assert cli.main(["fit", "/dev/zero", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == ("kneedae: error: /dev/zero: cannot read the targets file: it is a device, not a regular file; "
                   "give a file\n")
    assert not (tmp_path / "out").exists()


def test_fit_horizon_step_limit():
    with pytest.raises(kd.ParameterError, match=r"simulation.dt = 1e-06: the fit's horizon to t = 0.2 s is 200,000 "
                                                r"steps, more than the limit of a fit \(100,000"):
        fit({"t": [0.1, 0.2], "force_MC": [1.0, 2.0]}, overrides={"simulation.dt": 1e-6},
            free=["ligaments.MC.stiffness"])


@pytest.mark.parametrize("kwargs, message", [
    ({"max_time": 0}, "max_time = 0: must be a positive number"), ({"max_time": float("nan")}, "max_time = nan"),
    ({"max_iter": 0}, "max_iter = 0: must be a whole number, at least 1"),
    ({"max_time": "10"}, "max_time = '10': must be a positive number"), ({"max_iter": 2.5}, "max_iter = 2.5"),
])
def test_fit_limits_must_be_positive(kwargs, message):
    with pytest.raises(kd.OptionError, match=message):
        fit({"t": [0.1, 0.2], "force_MC": [1.0, 2.0]}, **kwargs)


def test_a_column_too_short_to_estimate_its_noise_is_refused_before_any_solve(tmp_path, capsys):
    """One or two samples of a column whose noise level is estimated: the fit would all but zero their residuals
    and report intervals of nothing. Refused, naming the column and the count (one line on the command line,
    exit 2, nothing written); with the level given, or three samples, the same targets are fitted."""
    short = {"simulation.t_end": 0.03}
    clean = sample(kd.simulate(overrides=short), np.array([0.01, 0.02, 0.03]), ["force_MC"])[:, 0]
    two = {"t": [0.01, 0.02], "force_MC": clean[:2]}
    with pytest.raises(TargetError, match=r"column 'force_MC' of targets: 2 samples, and its noise level is "
                                          r"estimated from its residuals, which needs at least 3"):
        fit(two, free=["ligaments.MC.stiffness"], overrides=short)
    given = fit({**two, "std_force_MC": [0.5, 0.5]}, free=["ligaments.MC.stiffness"], overrides=short)
    truth = kd.preset("paper")["ligaments.MC.stiffness"]
    assert given.status is kd.Status.CONVERGED and abs(given.values[0] / truth - 1) < 1e-6
    three = fit({"t": [0.01, 0.02, 0.03], "force_MC": clean}, free=["ligaments.MC.stiffness"], overrides=short)
    assert three.status is kd.Status.CONVERGED and abs(three.values[0] / truth - 1) < 1e-6
    path = tmp_path / "one.csv"
    path.write_text(f"t,force_MC\n0.01,{float(clean[0])!r}\n")
    assert cli.main(["fit", str(path), "--free", "ligaments.MC.stiffness", "--set", "simulation.t_end=0.03",
                     "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"column 'force_MC' of {path}: 1 sample," in err and "--std force_MC=" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_one_free_key_may_be_given_alone():
    from pathlib import Path

    targets = Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv"
    alone = fit(targets, free="ligaments.MC.stiffness", t_range=(0, 0.03))
    listed = fit(targets, free=["ligaments.MC.stiffness"], t_range=(0, 0.03))
    assert alone.keys == listed.keys == ["ligaments.MC.stiffness"]
    np.testing.assert_array_equal(alone.values, listed.values)


def test_a_fit_to_data_the_model_cannot_reach_says_so():
    """Forces given in kN where the targets are read in N: the fit converges somewhere, further from the data than
    zero is, and its warnings say which columns and that the data may be in other units; the same data in N fit with
    no such word."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv"
    data = fitting.read_targets(path)
    options = {"free": ["ligaments.MC.stiffness"], "t_range": (0, 0.03), "what_would_help": False}
    in_newtons = fit(data, **options)
    assert not any("does not reach these data" in w for w in in_newtons.warnings)
    in_kn = Targets.from_columns({"t": data.t, **{c: data.values[:, j] / 1000 for j, c in enumerate(data.columns)}})
    result = fit(in_kn, **options)
    misfits = [w for w in result.warnings if "does not reach these data (are they in N?)" in w]
    assert misfits and all(w.startswith("target force_") for w in misfits)


def test_the_misfit_names_each_columns_own_unit():
    from kneedae.fitting.report import _unit

    assert [_unit(c) for c in ("force_MC", "flexion_deg", "patellar_flexion_deg", "x0", "alpha", "strain_MC")] == \
        ["N", "deg", "deg", "m", "rad", ""]
