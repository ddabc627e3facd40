"""Posterior sampling and model comparison: the chain diagnostics, the information criteria, a chain that did
not mix, the coverage of the credible intervals and their agreement with the profile intervals."""

import importlib.util
import json
import math

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import main
from kneedae.fitting import fit, sample
from kneedae.fitting.information import information_criteria
from kneedae.fitting.posterior import ensemble_tau, split_r_hat
from kneedae.fitting.targets import Targets

# Found, not imported: importing emcee at collection would cost every worker its import.
pytestmark = pytest.mark.skipif(importlib.util.find_spec("emcee") is None,
                                reason="needs emcee (pip install '.[uq]')")

KEY = "ligaments.MC.stiffness"
TRUTH = 1.95e7
SHORT = {"simulation.t_end": 0.03}
TIMES = np.arange(1, 31) * 1e-3


def test_split_r_hat_is_one_for_agreeing_chains_and_large_for_disagreeing_ones():
    rng = np.random.default_rng(0)
    agree = rng.standard_normal((2000, 16, 2))
    assert np.all(np.abs(split_r_hat(agree) - 1) < 0.005)
    stuck = agree + np.arange(16)[None, :, None] * 0.5  # walkers that never left their starts
    assert np.all(split_r_hat(stuck) > 1.5)
    drifting = agree + np.linspace(0, 3, 2000)[:, None, None]  # a trend: the two halves of each chain disagree
    assert np.all(split_r_hat(drifting) > 1.1)


def test_r_hat_is_arviz_rank_normalised_one_and_sees_a_walker_wider_than_the_rest():
    """Values of ``arviz.rhat(chain, method="rank")`` (arviz 0.23.4) on the same draws; the classic split R-hat
    of the wider walker's draws is 0.998: only the tail R-hat of the folded draws sees it."""
    rng = np.random.default_rng(3)
    agree = rng.standard_normal((400, 8, 1))
    wider = rng.standard_normal((400, 8, 1)) * np.array([1, 1, 1, 1, 1, 1, 1, 4.0])[None, :, None]
    stuck = agree + np.array([0, 0, 0, 0, 0, 0, 0, 3.0])[None, :, None]
    odd = rng.standard_t(3, size=(401, 6, 2))  # an odd number of steps: the middle one is dropped
    for draws, arviz in ((agree, [1.0009961030760142]), (wider, [1.1211176143524617]),
                         (stuck, [1.2636786120255024]), (odd, [1.002492766973989, 0.9998296804634946])):
        assert split_r_hat(draws) == pytest.approx(arviz, rel=1e-12)


def test_bulk_and_tail_ess_are_arviz_s_and_fall_for_a_correlated_or_stuck_chain():
    """Values of ``arviz.ess(method="bulk")`` and ``(method="tail")`` (arviz 0.23.4) on the same draws, the
    (steps, walkers, k) chain given to arviz as (walkers, steps, k)."""
    from kneedae.fitting.posterior import bulk_tail_ess

    rng = np.random.default_rng(5)
    iid = rng.standard_normal((400, 8, 1))
    odd = rng.standard_t(3, size=(401, 6, 2))  # an odd number of steps: the middle one is dropped
    ar = np.zeros((1000, 8, 1))
    for t in range(1, 1000):
        ar[t] = 0.8 * ar[t - 1] + rng.standard_normal((8, 1))
    stuck = iid + np.array([0, 0, 0, 0, 0, 0, 0, 3.0])[None, :, None]  # one walker apart
    for draws, bulk, tail in ((iid, [3240.239572917284], [3108.115326221489]),
                              (odd, [2529.655607225588, 2448.224716605941], [2559.082686556703, 2300.522868938254]),
                              (ar, [731.5148933721031], [1383.504074486114]),
                              (stuck, [22.96362820426556], [22.799862734428622])):
        got = bulk_tail_ess(draws)
        assert got[0] == pytest.approx(bulk, rel=1e-12) and got[1] == pytest.approx(tail, rel=1e-12)
    # AR(1) at 0.8: about (1 - rho) / (1 + rho) = 1/9 of the 8000 draws; a walker apart leaves almost none
    assert 8000 / 9 * 0.6 < bulk_tail_ess(ar)[0][0] < 8000 / 9 * 1.4 and bulk_tail_ess(stuck)[0][0] < 50
    assert np.isnan(bulk_tail_ess(iid[:3])[0]).all()
    broken = iid.copy()
    broken[7, 2, 0] = np.nan  # one draw not a number: neither estimate, as arviz gives none
    assert np.isnan(bulk_tail_ess(broken)).all()


def test_ensemble_tau_of_independent_draws_is_one_and_of_an_ar1_chain_its_theory():
    rng = np.random.default_rng(1)
    assert np.allclose(ensemble_tau(rng.standard_normal((4000, 8, 1))), 1.0, atol=0.15)
    rho, x = 0.8, np.zeros((20000, 8, 1))
    for t in range(1, len(x)):
        x[t] = rho * x[t - 1] + rng.standard_normal((8, 1))
    assert ensemble_tau(x)[0] == pytest.approx((1 + rho) / (1 - rho), rel=0.1)  # 9 steps


def targets(values, std=None, weights=None):
    values = np.asarray(values, dtype=float)[:, None]
    return Targets(np.arange(1, len(values) + 1) * 1e-3, ["force_MC"], values,
                   np.full_like(values, np.nan) if std is None else np.asarray(std, dtype=float)[:, None],
                   weights=None if weights is None else np.asarray(weights, dtype=float)[:, None])


def test_information_criteria_are_the_gaussian_likelihood_at_the_fit():
    rng = np.random.default_rng(2)
    y = rng.standard_normal(50)
    data = y + 0.3 * rng.standard_normal(50)
    # known noise: the normal density of every residual, no noise parameter
    known = information_criteria([targets(data, std=np.full(50, 0.3))], [y[:, None]], 2)
    log_l = float(np.sum(-0.5 * np.log(2 * np.pi * 0.09) - 0.5 * ((data - y) / 0.3) ** 2))
    assert known["log_likelihood"] == pytest.approx(log_l, rel=1e-12) and known["k"] == 2
    assert known["aic"] == pytest.approx(4 - 2 * log_l) and known["bic"] == pytest.approx(2 * math.log(50) - 2 * log_l)
    assert known["aicc"] == pytest.approx(known["aic"] + 12 / 47)
    # estimated noise: the likelihood maximised over the level (no other level does better), one more parameter
    weights = rng.uniform(0.5, 2.0, 50)
    est = information_criteria([targets(data, weights=weights)], [y[:, None]], 2)

    def at(level):
        s = level / np.sqrt(weights)
        return float(np.sum(-0.5 * np.log(2 * np.pi * s * s) - 0.5 * ((data - y) / s) ** 2))

    levels = np.linspace(0.1, 1.0, 901)
    assert est["log_likelihood"] == pytest.approx(max(at(v) for v in levels), abs=1e-3) and est["k"] == 3
    assert est["log_likelihood"] >= max(at(v) for v in levels) - 1e-9


def noisy(seed, noise=0.5):
    clean = sample(kd.simulate(overrides={**SHORT, KEY: TRUTH}), TIMES, ["force_MC"])[:, 0]
    rng = np.random.default_rng(seed)
    return {"t": TIMES, "force_MC": clean + noise * rng.standard_normal(len(TIMES)),
            "std_force_MC": np.full(len(TIMES), noise)}


@pytest.mark.slow
def test_the_likelihood_s_value_only_residuals_are_those_of_the_jacobian_path():
    """The walkers' density reads the residuals without their Jacobian (no sensitivities carried through the
    march): the same numbers as the fit's residuals with it, at a point off the truth, over two experiments."""
    import sys

    from kneedae.fitting.engines import EngineSpec
    from kneedae.fitting.experiments import Experiment

    other = {**noisy(1), "force_PC": noisy(2)["force_MC"]}
    setup = sys.modules["kneedae.fitting.fit"]._setup(noisy(0), None, [KEY, "ligaments.PC.stiffness"], SHORT,
                                                     kd.api.DEFAULT_METHOD, "trust-region", None, None, None,
                                                     [Experiment(other)])
    engine = EngineSpec(kd.api.DEFAULT_METHOD, "trust-region", [(e.params, e.targets, e.grid)
                                                                 for e in setup.experiments], setup.free, 10).build()
    sigmas = [np.full(e.targets.values.shape, 0.5) for e in setup.experiments]
    w = np.array([0.07, -0.11])
    full, jacobian = engine.evaluate(w, sigmas)
    values = engine.values(w, sigmas)
    assert len(setup.experiments) == 2 and jacobian.shape == (len(full), 2) and np.all(np.abs(jacobian).max(0) > 0)
    assert values.shape == full.shape and np.max(np.abs(values - full)) <= 1e-12 * np.max(np.abs(full))
    assert np.max(np.abs(full)) > 1  # a point off the fit, where the residuals are not noise alone


@pytest.mark.slow
def test_a_chain_that_did_not_mix_says_so_and_exits_1(tmp_path, capsys):
    data = noisy(0)
    path = tmp_path / "t.csv"
    path.write_text("t,force_MC,std_force_MC\n" + "".join(f"{float(a)!r},{float(b)!r},{float(c)!r}\n" for a, b, c in
                                                          zip(data["t"], data["force_MC"], data["std_force_MC"])))
    code = main(["fit", str(path), "--free", KEY, "--set", "simulation.t_end=0.03", "--sample", "--sample-steps",
                 "150", "--walkers", "4", "--out", str(tmp_path / "o"), "--no-plots"])
    err = capsys.readouterr().err
    assert code == 1 and "the chain did not mix" in err, err
    saved = json.loads((tmp_path / "o" / "fit.json").read_text())
    assert saved["posterior_sampling"]["mixed"] is False and set(saved["posterior"]) == {KEY}
    assert set(saved["posterior"][KEY]) == {"mean", "median", "ci95", "r_hat", "ess", "ess_bulk", "ess_tail"}
    assert {"aic", "aicc", "bic"} <= set(saved)
    with np.load(tmp_path / "o" / "posterior.npz") as chain:
        assert chain["chain"].shape == (150, 4, 1)


@pytest.mark.slow
def test_credible_intervals_cover_the_truth_and_agree_with_the_profile():
    """Over 6 noise seeds the 95 % credible interval holds the truth at least 4 times (P(X <= 3) = 0.002
    for a binomial of 6 draws at 0.95); on the first seed the model is near linear in log stiffness at this
    noise, so the posterior is near Gaussian and its interval is the profile interval within 10 %."""
    hits = 0
    for seed in range(6):
        result = fit(noisy(seed), free=[KEY], overrides=SHORT, profile=seed == 0, sample=True, seed=seed,
                     sampling={"walkers": 8, "steps": 1500})
        post = result.posterior
        assert post is not None and post.mixed, post.problems
        lo, hi = post.stats[KEY]["ci95"]
        hits += lo <= TRUTH <= hi
        if seed == 0:
            plo, phi = result.profile_intervals[0]
            assert hi - lo == pytest.approx(phi - plo, rel=0.10)
            assert (lo + hi) / 2 == pytest.approx((plo + phi) / 2, abs=0.1 * (phi - plo))
    assert hits >= 4


def fake_chain(free, steps=300, walkers=8, seed=0):
    """A posterior of independent normal draws in the scaled variables: mixed."""
    from kneedae.fitting.posterior import _diagnose

    chain = 0.01 * np.random.default_rng(seed).standard_normal((steps, walkers, len(free)))
    return _diagnose(free, chain, len(free), np.zeros((steps, walkers)))


def test_the_sampling_meter_says_what_it_knows(monkeypatch, capsys):
    """Off a terminal the meter writes how the chain runs and when it stops, then after each block the steps
    done of at most the maximum, the time left to the maximum as "at most", and the largest R-hat, the least
    ESS and the chain's length in autocorrelation times against their targets."""
    from types import SimpleNamespace

    from kneedae.fitting import posterior
    from kneedae.fitting.free import FreeParameter

    free = [FreeParameter(KEY, TRUTH, True, TRUTH)]
    unmixed = fake_chain(free)
    unmixed.stats[KEY]["r_hat"] = 1.0432
    mixed = fake_chain(free, seed=1)

    def sampler(engine, spec, free, targets, sigmas, w, cov, *, on_block, steps, **options):
        assert steps == 4000
        on_block(100, unmixed)
        on_block(200, mixed)
        mixed.settings = {"walkers": 8, "steps": 200}
        return mixed

    monkeypatch.setattr(posterior, "sample_posterior", sampler)
    setup = SimpleNamespace(free=free, experiments=[])
    estimate = SimpleNamespace(reported=[], best=SimpleNamespace(w=np.zeros(1)))
    covar = SimpleNamespace(se=np.array([0.01]), correlation=np.eye(1))
    posterior.posterior_of_fit(None, None, setup, estimate, covar, seed=0, workers=1, progress=True,
                               options={"walkers": 8})
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("posterior: 8 walkers, at most 4000 steps in blocks of 100; stops once every split "
                               "R-hat < 1.01, every ESS >= 400")
    first, second = lines[1], lines[2]
    assert "100 of at most 4000 steps" in first and "at most" in first.split("steps/s")[1] and "s left" in first
    assert "R-hat 1.0432 (< 1.01)" in first and "(>= 400)" in first and "(>= 20): not mixed" in first
    assert "200 of at most 4000 steps" in second and second.endswith(": mixed")
    assert lines[-1].startswith("posterior [") and "200 of at most 4000 steps" in lines[-1]
    assert "left" not in lines[-1]  # the final line: the time taken, not a time left to the maximum


def test_the_fit_s_table_is_printed_before_the_sampling_begins(tmp_path, monkeypatch):
    """With stdout and stderr one pipe (not a terminal), the fit's table comes first, flushed, then the
    sampler's lines, then the posterior's summary."""
    import io
    import sys

    from kneedae.fitting import posterior

    def sampler(engine, spec, free, *args, on_block, **options):
        print("the sampler ran", file=sys.stderr)
        chain = fake_chain(free)
        on_block(100, chain)
        chain.settings = {"walkers": 8, "steps": 300, "acceptance": 0.3, "wall_time_s": 0.1}
        return chain

    monkeypatch.setattr(posterior, "sample_posterior", sampler)
    data = noisy(0)
    path = tmp_path / "t.csv"
    path.write_text("t,force_MC,std_force_MC\n" + "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, b, c in
                                                          zip(data["t"], data["force_MC"], data["std_force_MC"])))
    both = io.StringIO()
    monkeypatch.setattr(sys, "stdout", both)
    monkeypatch.setattr(sys, "stderr", both)
    code = main(["fit", str(path), "--free", KEY, "--set", "simulation.t_end=0.03", "--sample", "--walkers", "8",
                 "--out", str(tmp_path / "o"), "--no-plots"])
    text = both.getvalue()
    assert code == 0, text
    table, start, ran = (text.index(s) for s in ("parameter ", "posterior: 8 walkers", "the sampler ran"))
    assert table < start < ran < text.index("wrote ") < text.index("posterior: 8 walkers x 300 steps")
    assert text.count("residual RMS") == 1  # the table once


def test_on_a_terminal_each_block_s_line_stays_above_the_redrawn_bar():
    import io

    from kneedae.progress import Progress

    tty = io.StringIO()
    meter = Progress(400, "posterior", unit="step", stream=tty, interactive=True, interval=0.0, at_most=True)
    meter.advance(100)
    meter.note("R-hat 1.2000 (< 1.01)")
    meter.advance(100)
    meter.close()
    kept = [line.rsplit("\r", 1)[-1] for line in tty.getvalue().split("\n")[:-1]]
    assert len(kept) == 2 and tty.getvalue().endswith("\n")
    assert "100 of at most 400 steps" in kept[0] and "at most" in kept[0].split("steps/s")[1]
    assert kept[0].endswith("R-hat 1.2000 (< 1.01)")
    assert "200 of at most 400 steps" in kept[1] and "left" not in kept[1]


@pytest.mark.parametrize("args, text", [
    (["--walkers", "8"], "--walkers 8: only with --sample"),
    (["--sample-steps", "100"], "--sample-steps 100: only with --sample"),
    (["--prior", "lognormal"], "--prior lognormal: only with --sample"),
    (["--sample", "--prior-sd", "2"], "--prior-sd 2: only with --prior lognormal"),
])
def test_a_sampling_option_that_would_change_nothing_is_refused(tmp_path, capsys, args, text):
    from pathlib import Path

    targets = Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv"
    code = main(["fit", str(targets), *args, "--out", str(tmp_path / "o"), "--no-plots"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and text in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_an_unmixed_chain_is_a_warning_of_the_fit_and_sampling_options_need_sample():
    """From Python as from the command line: a chain that did not mix is said (the fit's warnings), and sampling
    options without sample=True are refused, not ignored."""
    from pathlib import Path

    targets = Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv"
    result = fit(targets, free=["ligaments.MC.stiffness"], t_range=(0, 0.03), sample=True, sampling={"steps": 150})
    assert not result.posterior.mixed
    shown = repr(result.posterior)  # its shape and the key's numbers, not the chain's
    assert shown.startswith("Posterior(") and "not mixed" in shown and "ligaments.MC.stiffness: median" in shown
    assert len(shown) < 400 and len(shown.splitlines()) == 2
    assert any(w.startswith("the posterior's chain did not mix (") for w in result.warnings)
    with pytest.raises(kd.OptionError, match="sampling = .*only with sample=True"):
        fit(targets, free=["ligaments.MC.stiffness"], sampling={"steps": 150})
    for sampling, said in (({"walkers": 3}, r"^sampling=\{'walkers': 3\}: must be a whole number from 4"),
                           ({"prior": "flat"}, r"^sampling=\{'prior': 'flat'\}: choose uniform or lognormal")):
        with pytest.raises(kd.OptionError, match=said):  # named as the call takes it, not as --walkers
            fit(targets, free=["ligaments.MC.stiffness"], sample=True, sampling=sampling)
