"""Every solver reads the sizes of the unknowns from the model (``KneeModel.sizes``), not from the paper's model.

Two models with more unknowns, built from the paper's Functions, stand in for a model with more bodies:

- two copies of the paper's knee side by side, uncoupled (q = 6, s = 4, N = 2): each copy must move as the paper's
  knee does, so every block of every state has to be where the solvers look for it;
- the same two knees with their x0 held equal by one more constraint, whose multiplier is a third N, and the second
  knee's forces halved (q = 6, s = 4, N = 3): a coupled system, on which the one-step methods and IDAS must agree.

Both have the Function names and argument orders of the paper's model; outputs and events are the first knee's.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pytest

import kneedae as kd
from kneedae.bounded import BoundedCache
from kneedae.model import InitialState, Sizes

#: Larger models built from the paper's run, through every solver: with the whole suite (they compile their own).
pytestmark = pytest.mark.slow

#: The solvers run on both models (IDAS tighter, to compare with the one-step methods on the coupled one).
RUNS = {
    "generalized-alpha": {},
    "hht": {},
    "newmark": {},
    "newmark-linearised": {},
    "generalized-alpha-rtol": {"rtol": 1e-7},
    "idas": {"rtol": 1e-10, "atol": 1e-12},
}
T_END = 0.12  # past the end of the pulse (0.1 s)


class Bigger:
    """The paper's knee twice (see the module docstring); ``coupled``: with the third multiplier."""

    def __init__(self, paper: kd.KneeModel, coupled: bool):
        self.paper, self.coupled = paper, coupled
        self.sizes = Sizes(q=6, s=4, N=3 if coupled else 2)
        for name in ("structure", "libraries", "parameter_keys", "ligaments", "muscles", "output_names", "events",
                     "check", "discontinuities", "parameter_vector", "reference_lengths"):
            setattr(self, name, getattr(paper, name))
        self._artifacts: BoundedCache[Any, Any] = BoundedCache(64)
        self._build()

    def artifact(self, key, build):
        return self._artifacts.get_or_build(key, build, exclusive=True)

    def _build(self) -> None:
        m, z = self.paper, self.sizes
        q, s, v, w = ca.SX.sym("q", z.q), ca.SX.sym("s", z.s), ca.SX.sym("v", z.q), ca.SX.sym("w", z.s)
        a, b, N, t = ca.SX.sym("a", z.q), ca.SX.sym("b", z.s), ca.SX.sym("N", z.N), ca.SX.sym("t")
        p, l = ca.SX.sym("p", len(m.parameter_keys)), ca.SX.sym("l", len(m.ligaments))  # noqa: E741
        omega = ca.SX.sym("omega")
        knees = [slice(0, 3), slice(3, 6)]
        pairs = [slice(0, 2), slice(2, 4)]
        factor = (1.0, 0.5) if self.coupled else (1.0, 1.0)
        force = ca.vertcat(*(factor[k] * m.generalized_force(q[knees[k]], v[knees[k]], s[pairs[k]], N[k], t, p, l)
                             for k in range(2)))
        C = ca.vertcat(*(m.constraints(q[knees[k]], s[pairs[k]], p) for k in range(2)))
        rates = [m.constraint_rates(q[knees[k]], s[pairs[k]], v[knees[k]], w[pairs[k]], a[knees[k]], b[pairs[k]], p)
                 for k in range(2)]
        C_dot, C_ddot = ca.vertcat(rates[0][0], rates[1][0]), ca.vertcat(rates[0][1], rates[1][1])
        if self.coupled:  # x0 of the second knee held to that of the first: g = x0' - x0, its force N[2]
            e = ca.DM([1, 0, 0, 0, 0, 0]) - ca.DM([0, 0, 0, 1, 0, 0])
            force = force + N[2] * e
            C = ca.vertcat(C, q[3] - q[0])
            C_dot, C_ddot = ca.vertcat(C_dot, v[3] - v[0]), ca.vertcat(C_ddot, a[3] - a[0])
        self.mass = ca.Function("mass", [p], [ca.vertcat(m.mass(p), m.mass(p))])
        self.generalized_force = ca.Function("generalized_force", [q, v, s, N, t, p, l], [force])
        self.constraints = ca.Function("constraints", [q, s, p], [C])
        self.constraint_rates = ca.Function("constraint_rates", [q, s, v, w, a, b, p], [C_dot, C_ddot])
        self.force_law = ca.Function("force_law", [q, v, s, N, p], [ca.SX(0, 1)])
        self.contact_rates = ca.Function("contact_rates", [q, s, v, p], [ca.vertcat(
            *(m.contact_rates(q[knees[k]], s[pairs[k]], v[knees[k]], p) for k in range(2)))])
        # The index-1 system: M a = Q with C'' + 2 omega C' + omega^2 C = 0, linear in (a, b, N).
        unknowns = ca.vertcat(a, b, N)
        system = ca.vertcat(self.mass(p) * a - force, C_ddot + 2 * omega * C_dot + omega**2 * C)
        solved = -ca.solve(ca.jacobian(system, unknowns), ca.substitute(system, unknowns, ca.DM.zeros(z.z)))
        self.accelerations = ca.Function("accelerations", [q, s, v, w, t, p, l, omega],
                                         [solved[0:6], solved[6:10], solved[10:]])
        first = (q[0:3], s[0:2], N[0])
        self.outputs = ca.Function("outputs", [q, s, N, v, t, p, l], [m.outputs(*first, v[0:3], t, p, l)])
        self.event_indicators = ca.Function("event_indicators", [q, s, N, t, p], [m.event_indicators(*first, t, p)])

    def initial_state(self, params: kd.Parameters) -> InitialState:
        init = self.paper.initial_state(params)
        q, s = np.tile(init.q, 2), np.tile(init.s, 2)
        a, b, N = (np.array(x).ravel() for x in self.accelerations(q, s, np.zeros(6), np.zeros(4), 0, init.p, init.l,
                                                                    0))
        return InitialState(q=q, s=s, v=np.zeros(6), w=np.zeros(4), a=a, b=b, N=N, p=init.p, l=init.l, y=init.y,
                            g=init.g)


@pytest.fixture(scope="module")
def uncoupled(model):
    return Bigger(model, coupled=False)


@pytest.fixture(scope="module")
def coupled(model):
    return Bigger(model, coupled=True)


def _solve(model, params, run: str, t_eval=None):
    solver = kd.make_solver(run.removesuffix("-rtol"), **RUNS[run])
    return solver.solve(model, params, T_END, on_failure="return", t_eval=t_eval)


@pytest.mark.parametrize("run", list(RUNS))
def test_two_uncoupled_knees_each_move_as_the_paper_knee(paper, model, uncoupled, run):
    sol, one = _solve(uncoupled, paper, run), _solve(model, paper, run)
    assert sol.status is one.status and len(sol.t) == len(one.t)
    assert sol.q.shape == (len(sol.t), 6) and sol.s.shape == (len(sol.t), 4) and sol.N.shape == (len(sol.t), 2)
    assert sol.v.shape == sol.a.shape == sol.q.shape
    for knee, pair in ((slice(0, 3), slice(0, 2)), (slice(3, 6), slice(2, 4))):
        assert np.allclose(sol.q[:, knee], one.q, rtol=0, atol=1e-10)
        assert np.allclose(sol.s[:, pair], one.s, rtol=0, atol=1e-10)
        assert np.allclose(sol.v[:, knee], one.v, rtol=0, atol=1e-7)
    # Newmark's undamped period-2h mode in N is fed by round-off, which a larger Newton system changes.
    scale = np.max(np.abs(one.N)) * (1e-5 if run.startswith("newmark") else 1e-6)
    for k in range(2):
        assert np.max(np.abs(sol.N[:, k] - one.N)) < scale
    assert np.max(np.abs(sol["contact_force"] - one["contact_force"])) < scale
    assert np.max(np.abs(sol["flexion_deg"] - one["flexion_deg"])) < 1e-8


@pytest.mark.slow
def test_a_coupled_model_with_three_multipliers_runs_through_every_solver(paper, coupled):
    reference = _solve(coupled, paper, "idas")
    assert reference.complete and reference.N.shape == (len(reference.t), 3)
    assert np.max(np.abs(reference.N[:, 2])) > 1.0  # the coupling carries a force
    assert np.max(np.abs(reference.q[:, 3] - reference.q[:, 0])) < 1e-9  # and holds
    for run in RUNS:
        if run == "idas":
            continue
        sol = _solve(coupled, paper, run)
        assert sol.N.shape == (len(sol.t), 3), run
        assert sol.status in (kd.Status.COMPLETE, kd.Status.SUSPECT), (run, sol.termination)
        if run == "newmark-linearised":  # one linearisation per step: not converged, so not held to the reference
            continue
        assert np.max(np.abs(sol.q[:, 3] - sol.q[:, 0])) < 1e-9, run
        error = np.max(np.abs(sol.N - reference.N), axis=0) / np.max(np.abs(reference.N), axis=0)
        assert np.all(error < 0.01), (run, error)
        assert np.max(np.abs(sol["flexion_deg"] - reference["flexion_deg"])) < 0.01, run


def test_a_coupled_run_is_sampled_and_located_on_every_block(paper, coupled):
    for run in ("generalized-alpha", "generalized-alpha-rtol", "idas"):
        times = np.linspace(0.0, T_END, 25)
        sol = _solve(coupled, paper, run, t_eval=times) if run != "idas" else _solve(coupled, paper, run)
        solver = kd.make_solver(run.removesuffix("-rtol"), **RUNS[run])
        q, s, N, v = solver._sample_on(coupled, sol, times)
        assert q.shape == (6, 25) and s.shape == (4, 25) and N.shape == (3, 25) and v.shape == (6, 25)
        rows = np.searchsorted(sol.t, times - 1e-12)  # the sample times are output times
        assert np.allclose(q, sol.q[rows].T, rtol=0, atol=1e-12) and np.allclose(s, sol.s[rows].T, rtol=0, atol=1e-12)
        assert np.allclose(N, sol.N[rows].T, rtol=1e-9, atol=1e-6)
    lift = paper.updated({"load.direction": [0.0, 1.0], "load.peak": 1000.0})
    for run in RUNS:
        sol = _solve(coupled, lift, run)
        assert sol.termination is not None and sol.termination.cause == "lift-off", (run, sol.termination)


def test_the_differentiable_march_and_its_sensitivities_take_the_models_sizes(paper, coupled):
    solver = kd.make_solver("generalized-alpha")
    init = coupled.initial_state(paper)
    grid = np.linspace(0.0, 0.01, 101)
    times = np.linspace(0.0, 0.01, 11)
    samples = solver.differentiable_samples(coupled, grid, times)
    q, s, N, v, worst = samples(init.q, init.s, init.N, init.v, init.a, init.p, init.l)
    assert q.shape == (6, 11) and s.shape == (4, 11) and N.shape == (3, 11) and float(worst) < 1e-12
    sol = solver.solve(coupled, paper, 0.01)  # on the same steps, output at each
    rows = np.searchsorted(sol.t, times - 1e-12)
    assert np.allclose(np.array(q).T, sol.q[rows], rtol=0, atol=1e-12)
    assert np.allclose(np.array(N).T, sol.N[rows], rtol=1e-9, atol=1e-9)
    marcher = solver.sensitivity_marcher(coupled, 1)
    head = np.concatenate([init.q, init.s, init.N, init.v, init.a])
    k_p = len(init.p)
    marched = marcher(head, np.zeros((1, len(head))), grid, (), init.p, np.eye(1, k_p), init.l,
                      np.zeros((1, len(init.l))))
    n = coupled.sizes.head
    assert marched.arriving.shape == (101, n) and marched.d_arriving.shape == (101, 1, n)
    assert np.all(np.isfinite(marched.d_arriving)) and marched.worst < 1e-12
    assert np.allclose(marched.arriving[-1, 0:6], np.array(q)[:, -1], atol=1e-9)
