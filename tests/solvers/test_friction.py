"""The friction force's square wave on the default case: reversals of a real slip, not the integrator's chatter."""

import numpy as np
import pytest

import kneedae as kd


def _reversals(sol) -> tuple[np.ndarray, np.ndarray]:
    """Where the slip velocity changes sign: the times (linear between rows) and the rows before them."""
    t, v = sol.t, sol["slip_velocity"]
    i = np.nonzero(v[1:-1] * v[2:] < 0)[0] + 1  # row 0 starts from rest (v_s = 0)
    return t[i] - v[i] * (t[i + 1] - t[i]) / (v[i + 1] - v[i]), i


@pytest.fixture(scope="module")
def idas(paper):
    return kd.simulate(paper, method="idas", rtol=1e-10, atol=1e-12)


def test_the_friction_force_reverses_where_the_slip_does_as_in_idas(paper, idas):
    """Seven reversals between 30 and 23.5 deg in the first 0.083 s, each at a zero of the slip velocity with
    the slip in between many times v_eps (the friction force saturated at mu N: the square wave), at the same
    times as IDAS at rtol 1e-10; then the slip stays near v_eps (the regularised law's sticking branch)."""
    sol = kd.simulate(paper)
    mu, v_eps = paper["friction.mu"], paper["friction.slip_velocity"]
    v, f, N = sol["slip_velocity"], sol["friction_force"], sol["contact_force"]
    moving = np.abs(v) > 1e-9
    assert np.all(np.sign(f[moving]) == -np.sign(v[moving]))  # its sign is the slip's, row by row
    times, rows = _reversals(sol)
    reference = _reversals(idas)[0]
    assert len(times) == len(reference) == 10
    np.testing.assert_allclose(times, reference, atol=2e-5)
    square = times < 0.085
    assert square.sum() == 7 and sol["flexion_deg"][rows[6]] == pytest.approx(23.46, abs=0.05)
    start = 0
    for k, i in enumerate(rows):
        fastest = start + int(np.argmax(np.abs(v[start:i + 1])))
        if k < 7:  # saturated between reversals: |v_s| > 10 v_eps, |F_f| = mu N
            assert abs(v[fastest]) > 10 * v_eps and abs(f[fastest]) == pytest.approx(mu * N[fastest], rel=1e-6)
        else:  # sticking branch: below 2 v_eps, |F_f| < mu N
            assert abs(v[fastest]) < 2 * v_eps and abs(f[fastest]) < 0.9 * mu * N[fastest]
        start = i + 1
    assert np.max(np.abs(v[rows[6] + 1:])) < 2 * v_eps


def test_the_friction_force_converges_to_idas_at_second_order(paper, idas):
    """Chatter would not converge with the step: the friction force's largest distance from IDAS's falls by
    about 4 at each halving of h (0.026, 0.0065, 0.0016 N at 1e-4, 5e-5, 2.5e-5 s)."""
    gaps = [np.max(np.abs(kd.simulate(paper, dt=h)["friction_force"][::round(1e-4 / h)] - idas["friction_force"]))
            for h in (1e-4, 5e-5, 2.5e-5)]
    assert gaps[0] < 0.03 and 0.02 * np.max(np.abs(idas["friction_force"])) > gaps[0]
    assert np.log2(gaps[0] / gaps[1]) == pytest.approx(2, abs=0.2)
    assert np.log2(gaps[1] / gaps[2]) == pytest.approx(2, abs=0.2)


def test_without_friction_the_slip_oscillates_all_the_same(paper, idas):
    """The slip's reversals are the tibia's own sliding on the femur, not caused by friction: with mu = 0 the
    slip velocity reverses at nearly the same first times and keeps on oscillating to the end."""
    free = kd.simulate(paper.updated({"friction.mu": 0.0}), method="idas", rtol=1e-10, atol=1e-12)
    times = _reversals(free)[0]
    np.testing.assert_allclose(times[:3], _reversals(idas)[0][:3], atol=1e-3)
    assert len(times) > 15 and times[-1] > 0.19
