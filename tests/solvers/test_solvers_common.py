"""What every solver must do, tested once over the list of solvers: constraints, energy, friction,
the model's events (lift-off, a contact point leaving its domain) located inside the steps, partial
results, and the choice between raising and returning."""

import sys
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd

#: Every solver, with the tolerances it is held to on the default case.
SOLVERS = {
    "newmark": {"options": {}, "constraint": 1e-12, "energy": 1.5e-6, "energy_friction": 2e-6},
    "generalized-alpha": {"options": {}, "constraint": 1e-12, "energy": 1.5e-6, "energy_friction": 2e-6},
    "hht": {"options": {}, "constraint": 1e-12, "energy": 2e-6, "energy_friction": 2.5e-6},
    "idas": {"options": {"rtol": 1e-10, "atol": 1e-12}, "constraint": 3e-9, "energy": 1e-8, "energy_friction": 1e-8},
}
PULL_OFF = {"load.direction": [0.0, 1.0], "load.peak": 1000.0}  # N reaches 0 at 1.49 ms
PAST_DOMAIN = {"load.peak": 3000.0}  # xc' reaches the tibial bound 0.03 at 27.26 ms


@pytest.fixture(scope="module", params=list(SOLVERS))
def solver(request):
    return request.param, SOLVERS[request.param]


def _run(params, solver, **kwargs):
    name, spec = solver
    return kd.simulate(params, method=name, **{**spec["options"], **kwargs})


def test_constraints_hold(paper, solver):
    sol = _run(paper, solver)
    assert sol.complete and sol.status is kd.Status.COMPLETE and sol.termination is None
    assert np.max(sol.constraint_residual) < solver[1]["constraint"]
    assert sol.t[-1] == 0.2 and len(sol.t) == 2001


def test_energy_balance_without_friction(paper, solver):
    sol = _run(paper.updated({"friction.mu": 0.0}), solver)
    balance = np.max(np.abs(sol.energy_balance()))
    assert balance < solver[1]["energy"]
    assert np.max(sol["kinetic_energy"]) > 1e3 * balance  # the balance is not trivially small


def test_friction_dissipates(paper, solver):
    sol = _run(paper, solver)
    assert np.all(sol["friction_power"] <= 1e-15)
    power, t = sol["friction_power"], sol.t
    assert -np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)) > 0
    assert np.max(np.abs(sol.energy_balance())) < solver[1]["energy_friction"]  # the work of friction balances


_EVENT_TIMES: dict = {}


def _independent_event_time(params, quantity):
    """The event time from the equations restated in minimal coordinates (studies/minimal_ode.py, no
    kneedae code), integrated by scipy at rtol 1e-13 and the crossing found by Brent's method on
    its dense output."""
    pytest.importorskip("scipy")
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
    from minimal_ode import Knee

    knee = Knee(params)
    _, s0 = knee.initial_pose()
    run = solve_ivp(knee.rhs, (0, 0.05), [s0[0], s0[1], 0.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-15,
                    dense_output=True)

    def indicator(t):
        y = run.sol(t)
        return knee.accelerations(t, y[:2], y[2:])[1] if quantity == "N" else 0.03 - y[1]

    values = [indicator(t) for t in run.t]
    i = next(i for i, v in enumerate(values) if v <= 0)
    return brentq(indicator, run.t[i - 1], run.t[i], xtol=1e-16)


@pytest.mark.parametrize("case,quantity,cause", [(PULL_OFF, "N", "lift-off"), (PAST_DOMAIN, "xc'", "domain")],
                         ids=["lift-off", "domain"])
def test_an_event_stops_the_run_at_its_located_time(paper, solver, case, quantity, cause):
    """Measured against the independent time: lift-off 1.8e-10 s (Newmark, h = 1e-4 s) and 5e-13 s
    (IDAS); the domain exit 7.4e-7 s (Newmark) and 1e-9 s (IDAS)."""
    params = paper.updated(case)
    key = (repr(sorted(case.items())), quantity)  # the same for every solver: integrated once
    exact = _EVENT_TIMES[key] if key in _EVENT_TIMES else _EVENT_TIMES.setdefault(
        key, _independent_event_time(params, quantity))
    with pytest.raises(kd.SimulationError) as info:
        _run(params, solver)
    err = info.value
    assert err.cause == cause and abs(err.time - exact) < 1e-6
    if cause == "lift-off":
        assert abs(err.value) < 1e-6 and "the bones separate" in str(err) and "period-2h" not in str(err)
    else:
        assert err.value == pytest.approx(0.03, abs=1e-8) and "left the tibia's domain [-0.03, 0.03]" in str(err)
    partial = err.solution
    assert partial.status is kd.Status.STOPPED and not partial.complete
    assert partial.termination.time == err.time and partial.termination.message == str(err)
    assert partial.events[0].cause == cause and partial.events[0].time == err.time
    assert partial.t[-1] < err.time < partial.t[-1] + 1e-4 + 1e-12  # every row before the event is kept
    assert np.all(partial["contact_force"] > 0) and np.all(np.abs(partial["xc_tibia"]) <= 0.03)
    summary = partial.summary()
    assert summary["status"] == "incomplete" and summary["termination"]["status"] == "stopped"
    assert summary["events"] == [{"name": partial.events[0].name, "cause": cause, "time": err.time,
                                  "value": err.value, "terminal": True}]


def test_on_failure_return_gives_the_same_partial_solution(paper, solver):
    params = paper.updated(PULL_OFF)
    with pytest.raises(kd.SimulationError) as info:
        _run(params, solver)
    returned = _run(params, solver, on_failure="return")
    assert returned.status is kd.Status.STOPPED
    np.testing.assert_array_equal(returned.outputs, info.value.solution.outputs)
    assert returned.termination == info.value.solution.termination
    with pytest.raises(kd.OptionError, match="on_failure"):
        _run(params, solver, on_failure="ignore")


def test_a_solution_cannot_be_changed(paper, solver):
    sol = _run(paper, solver, t_end=0.01)
    with pytest.raises(ValueError):
        sol.N[0] = 0.0
    with pytest.raises(AttributeError):
        sol.termination = None
    assert sol.settings["dt"] == 1e-4 and sol.stats["steps"] == sol.stats.steps > 0
    short = sol.truncated(5)
    assert len(short.t) == 5 and len(sol.t) == 101 and short.outputs.shape[0] == 5


def test_settings_are_complete_and_frozen(solver):
    name, _ = solver
    made = kd.make_solver(name)
    recorded = made.settings.as_dict()
    assert recorded["compiled"] in (True, False) and "dt" in recorded
    with pytest.raises(AttributeError):
        made.settings.dt = 1.0
    with pytest.raises(kd.OptionError, match=f"^{name}: unknown option 'no_such_option' \\(its options: dt, "):
        kd.make_solver(name, no_such_option=1)
    with pytest.raises(kd.OptionError, match="unknown option 'dtt'; did you mean dt\\?"):
        kd.make_solver(name, dtt=1e-4)
