"""The model's physics, checked independently of the solvers."""

import math

import numpy as np
import pytest

import kneedae as kd
from kneedae.model import ENGIN_PEAK

poly = np.polynomial.polynomial


def test_initial_pose_satisfies_contact_geometry(paper, model):
    q, s = model.initial_pose(paper)
    assert math.degrees(math.pi - q[2]) == pytest.approx(30.0, abs=1e-12)
    assert s[1] == 0.0
    assert np.max(np.abs(np.array(model.constraints(q, s, model.parameter_vector(paper))))) < 1e-14
    # The femoral and tibial normals are collinear (written here from the profiles alone).
    f1, f2 = np.array(paper["femur.profile"]), np.array(paper["tibia.profile"])
    n1 = np.array([-poly.polyval(s[0], poly.polyder(f1)), 1.0])
    rot = np.array([[math.cos(q[2]), -math.sin(q[2])], [math.sin(q[2]), math.cos(q[2])]])
    n2 = rot @ np.array([-poly.polyval(s[1], poly.polyder(f2)), 1.0])
    assert abs(n1[0] * n2[1] - n1[1] * n2[0]) < 1e-14
    assert n1 @ n2 < 0  # outward normals of two touching convex bodies point against each other


def test_initial_state_is_consistent(paper, model):
    init = model.initial_state(paper)
    assert init.N > 0
    # Equations of motion hold at t = 0 with the computed accelerations and N.
    mass = np.array(model.mass(init.p)).ravel()
    force = np.array(model.generalized_force(init.q, init.v, init.s, init.N, 0.0, init.p, init.l)).ravel()
    assert np.max(np.abs(mass * init.a - force)) < 1e-9 * np.max(np.abs(force))
    # Second derivative of the constraints vanishes: along q0 + a t^2/2, s0 + b t^2/2 (from rest)
    # the constraints stay O(t^4), checked by evaluation rather than by the model's derivative.
    def c_at(tau, b):
        q = init.q + 0.5 * init.a * tau**2
        s = init.s + 0.5 * b * tau**2
        return np.max(np.abs(np.array(model.constraints(q, s, init.p))))

    tau = 1e-4
    assert c_at(tau, init.b) < 1e-11
    assert c_at(tau, np.zeros(2)) > 1e-9  # the check can fail: without b it does
    assert c_at(2 * tau, init.b) / c_at(tau, init.b) == pytest.approx(16, rel=0.2)  # O(t^4)


def test_reference_lengths_follow_initial_strain(paper, default_run):
    eps0 = paper["ligaments.initial_strain"]
    for name in paper.ligament_names:
        length0 = default_run[f"length_{name}"][0]
        expected = paper[f"ligaments.{name}.stiffness"] * (length0 - length0 / (1 + eps0)) ** 2
        assert default_run[f"force_{name}"][0] == pytest.approx(expected, rel=1e-12)
    lc = default_run["length_LC"][0]
    assert 0.05 < lc < 0.07  # docs/model.md#lc-tibial-insertion: about 6 cm at 30 degrees


def test_given_reference_length_replaces_strain(paper, model):
    params = paper.updated({"ligaments.AC.reference_length": 0.05})
    lengths = model.reference_lengths(params)
    assert lengths[2] == 0.05
    assert lengths[0] == pytest.approx(model.reference_lengths(paper)[0])


@pytest.mark.parametrize("shape", ["engin", "half-sine", "rectangular"])
def test_load_peak_and_support(paper, model, shape):
    params = paper.updated({"load.shape": shape})
    m = kd.get_model(params)
    init = m.initial_state(params)
    t = np.linspace(-0.01, 0.12, 13001)  # 1e-5 s apart: the sampled peak within 5e-8 of the true one
    cols = m.output_names.index("load")
    y = np.array(m.outputs(np.tile(init.q[:, None], len(t)), init.s, init.N, init.v, t[None, :], init.p, init.l))
    load = y[cols]
    assert np.max(load) == pytest.approx(60.0, rel=1e-7)
    assert np.all(load[(t < 0) | (t > 0.1)] == 0)


def test_engin_peak_is_the_maximum_of_the_shape():
    tau = np.linspace(0, 1, 2_000_001)
    shape = np.exp(-4.73 * tau**2) * np.sin(np.pi * tau)
    assert ENGIN_PEAK == pytest.approx(shape.max(), rel=1e-12)
    assert ENGIN_PEAK >= shape.max()


def test_friction_opposes_slip_and_vanishes_with_mu(paper, default_run):
    friction, slip = default_run["friction_force"], default_run["slip_velocity"]
    assert np.all(friction * slip <= 0)
    assert np.max(np.abs(friction)) > 0
    mu, veps = paper["friction.mu"], paper["friction.slip_velocity"]
    expected = -mu * default_run["contact_force"] * np.tanh(slip / veps)
    assert np.allclose(friction, expected, rtol=1e-12, atol=1e-15)
    frictionless = kd.simulate(paper.updated({"friction.mu": 0.0}), t_end=0.02)
    assert np.all(frictionless["friction_force"] == 0)


def test_slip_velocity_is_that_of_the_tibial_point_at_the_contact(default_run):
    """Independent of the model's formula: follow the tibial material point that sits at the
    contact at t_n, by finite differences of its position r0 + T(alpha) rho' over t_n +- h."""
    sol, h = default_run, default_run.t[1] - default_run.t[0]
    for n in (100, 500, 999, 1500):
        xc = sol["xc"][n]
        yc = np.polynomial.polynomial.polyval(xc, sol.params["femur.profile"])
        def rot(a):
            return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        rho = rot(sol.q[n, 2]).T @ (np.array([xc, yc]) - sol.q[n, :2])
        pos = [sol.q[k, :2] + rot(sol.q[k, 2]) @ rho for k in (n - 1, n + 1)]
        velocity = (pos[1] - pos[0]) / (2 * h)
        slope = np.polynomial.polynomial.polyval(xc, np.polynomial.polynomial.polyder(sol.params["femur.profile"]))
        tangent = np.array([1.0, slope]) / np.hypot(1.0, slope)
        # central differences are O(h^2): about 3e-4 of the speed here
        assert velocity @ tangent == pytest.approx(sol["slip_velocity"][n], abs=2e-3 * np.linalg.norm(velocity))


def test_ligaments_pull_only_in_tension(paper):
    slack = paper.updated({"ligaments.PC.reference_length": 0.06})  # PC is about 38 mm long: slack
    sol = kd.simulate(slack, t_end=0.05)
    assert np.all(sol["length_PC"] < 0.06)
    assert np.all(sol["force_PC"] == 0)
    assert np.all(sol["force_MC"] > 0)
