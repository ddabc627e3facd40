"""The generalised-alpha family (HHT among it): Newmark as its undamped member, second order in the
motion, the contact force and every ligament force, no period-2h mode, long runs without spurious
lift-off, and the energy its damping takes, vanishing as h -> 0."""

import numpy as np
import pytest

import kneedae as kd
from kneedae.solvers.alpha import AlphaParameters
from kneedae.solvers.newmark import filtered_contact_force
from kneedae.solvers.selfcheck import period_2h_amplitude

FORCES = ["force_MC", "force_LC", "force_AC", "force_PC"]
STEPS = (4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5)


def test_the_parameters_of_the_family():
    for rho in (0.0, 0.3, 0.7, 1.0):
        c = AlphaParameters.from_rho_inf(rho)
        assert c.rho_inf == pytest.approx(rho, abs=1e-15)
        assert c.gamma == pytest.approx(0.5 + c.alpha_f - c.alpha_m)
        assert c.beta == pytest.approx((c.gamma + 0.5) ** 2 / 4)
    assert AlphaParameters.from_rho_inf(1.0) == AlphaParameters(0.5, 0.5, 0.25, 0.5)  # the trapezoidal rule
    hht = AlphaParameters.hht(-1 / 3)
    assert hht.alpha_m == 0 and hht.rho_inf == pytest.approx(0.5) and AlphaParameters.hht(-0.2).rho_inf == \
        pytest.approx(2 / 3)
    for bad in ({"rho_inf": 1.5}, {"rho_inf": -0.1}):
        with pytest.raises(kd.OptionError, match="rho_inf must lie in"):
            kd.make_solver("generalized-alpha", **bad)
    with pytest.raises(kd.OptionError, match=r"alpha must lie in \[-1/3, 0\]"):
        kd.make_solver("hht", alpha=-0.5)


@pytest.mark.slow
def test_rho_inf_one_is_newmark(paper):
    """rho_inf = 1 is the trapezoidal rule: the same motion and ligament forces as Newmark to
    round-off (measured 8e-12 m in q). Its contact force carries the same undamped period-2h mode,
    whose realisation follows round-off (7e-4 N here); without that mode, N agrees to 5e-7 N."""
    newmark = kd.simulate(paper, method="newmark")
    undamped = kd.simulate(paper, method="generalized-alpha", rho_inf=1.0)
    assert np.max(np.abs(undamped.q - newmark.q)) < 1e-10
    for name in FORCES:
        assert np.max(np.abs(undamped[name] - newmark[name])) < 1e-8 * np.max(newmark[name])
    assert np.max(np.abs(filtered_contact_force(undamped.N) - filtered_contact_force(newmark.N))) < 1e-5
    hht = kd.simulate(paper, method="hht", alpha=0.0)  # HHT's undamped member is the same rule
    assert np.max(np.abs(hht.q - undamped.q)) < 1e-10


def _errors(params, method, options, ref):
    out = []
    for h in STEPS:
        sol = kd.simulate(params, method=method, dt=h, **options)
        k = int(round(h / (ref.t[1] - ref.t[0])))
        out.append([np.max(np.abs(sol[c] - ref[c][::k])) for c in ["flexion_deg", "contact_force"] + FORCES])
    return np.array(out)  # steps x outputs


@pytest.mark.slow
@pytest.mark.parametrize("t_end", [0.2, 2.0])
def test_second_order_in_every_output(paper, t_end):
    """Against IDAS at rtol 1e-12: the default method (rho_inf = 0.7) converges at order 2 in flexion,
    N and every ligament force, and N's error falls at every halving of h from 4e-4 to 2.5e-5 s.
    Measured over 2 s: N errors 0.25, 0.065, 0.017, 4.2e-3, 1.1e-3 N (Newmark: 2.3, 1.0, 1.1,
    2.6 N, then a spurious lift-off at 1.84 s)."""
    params = paper.updated({"simulation.t_end": t_end})
    ref = kd.simulate(params, method="idas", rtol=1e-12, atol=1e-14, dt=STEPS[-1])
    errors = _errors(params, "generalized-alpha", {}, ref)
    assert np.all(np.diff(errors[:, 1]) < 0), errors[:, 1]  # N, at every halving
    slopes = [np.polyfit(np.log(STEPS), np.log(errors[:, j]), 1)[0] for j in range(errors.shape[1])]
    # Measured over 0.2 s: 1.98, 1.91, 1.96, 1.96, 1.96, 1.80 (flexion, N, MC, LC, AC, PC). PC goes slack at
    # about 0.04 s, where its force K max(L - l, 0)^2 has a jump in its second derivative.
    assert np.all(np.abs(np.array(slopes) - 2) < 0.25), slopes


def test_no_period_2h_mode(paper):
    """max |N_n - (N_{n-1} + N_{n+1}) / 2| at h = 2.5e-5 s: 0.51 N for Newmark, 3.2e-3 N (the force's
    own curvature) for the default method; the alternating part alone (windowed) 0.25 N against 4e-5 N."""
    fine = paper.updated({"simulation.dt": 2.5e-5})
    newmark, damped = kd.simulate(fine, method="newmark"), kd.simulate(fine)

    def wiggle(N):
        return np.max(np.abs(N[1:-1] - (N[:-2] + N[2:]) / 2))

    assert wiggle(damped.N) < wiggle(newmark.N) / 100
    assert period_2h_amplitude(damped.N) < period_2h_amplitude(newmark.N) / 1000


@pytest.mark.slow
def test_a_long_run_keeps_the_contact_and_matches_idas(paper):
    """5 s at h = 1e-4 s: Newmark stops at 4.17 s on a lift-off of its own oscillation; the default
    method completes, 5.6e-4 deg and 0.036 N from IDAS, and its period-2h amplitude does not grow
    (1.5e-4 N in the second second, 1.3e-4 N in the fifth)."""
    long = paper.updated({"simulation.t_end": 5.0})
    ref = kd.simulate(long, method="idas", rtol=1e-12, atol=1e-14)
    sol = kd.simulate(long)
    assert sol.complete and np.min(sol.N) > 50
    assert np.max(np.abs(sol["flexion_deg"] - ref["flexion_deg"])) < 0.01
    assert np.max(np.abs(sol.N - ref.N)) < 0.05
    per_second = [period_2h_amplitude(sol.N[i * 10000:(i + 1) * 10000]) for i in range(1, 5)]
    assert max(per_second) < 1.5 * per_second[0]
    assert kd.simulate(long, method="newmark", on_failure="return").termination.cause == "lift-off"


@pytest.mark.slow
def test_the_energy_the_damping_takes_vanishes_at_second_order(paper):
    """With mu = 0 the exact balance is constant. Measured max |balance| (J) at h = 2e-4, 1e-4, 5e-5 s:
    rho_inf 0.9 3.4e-6, 8.6e-7, 2.2e-7 (Newmark's own); 0.7 4.2e-6, 1.0e-6, 2.5e-7; 0 7.6e-5,
    1.2e-5, 2.2e-6: the more damping, the more it takes, and it vanishes at order >= 2."""
    frictionless = paper.updated({"friction.mu": 0.0})
    drift = {}
    for rho in (0.9, 0.7, 0.0):
        # (rho_inf 0 at h = 2e-4 s is suspect: its error estimate is beyond the limits; the balance is measured)
        drift[rho] = [np.max(np.abs(kd.simulate(frictionless, method="generalized-alpha", rho_inf=rho, dt=h,
                                                on_failure="return").energy_balance())) for h in (2e-4, 1e-4, 5e-5)]
        assert np.all(np.log2(np.array(drift[rho][:-1]) / np.array(drift[rho][1:])) > 1.9), (rho, drift[rho])
    assert drift[0.0][-1] > drift[0.7][-1] > drift[0.9][-1]


def test_the_default_method_is_the_damped_one(default_run):
    """kd.simulate()'s method damps the period-2h mode of N that the same family's undamped member (rho_inf = 1,
    Newmark's step) carries, and says which it is."""
    undamped = kd.simulate(rho_inf=1.0)
    assert default_run.method == "generalized-alpha" and default_run.settings["rho_inf"] == 0.7
    assert default_run.stats["period_2h_amplitude"] < undamped.stats["period_2h_amplitude"] / 3
