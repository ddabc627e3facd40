"""A load that jumps between grid points (the end of a rectangular pulse): the one-step methods step onto
the jump and start again from the accelerations after it, so they keep their order; the fit's march does
the same."""

import numpy as np
import pytest

import kneedae as kd
from kneedae.solvers.grid import BREAK_MERGE, load_jumps, with_breaks

# The pulse ends 0.4 of a step after a grid point (h = 1e-4 s).
OFF_GRID = {"load.shape": "rectangular", "load.duration": 0.05004, "load.peak": 150.0, "simulation.t_end": 0.1}


@pytest.fixture(scope="module")
def off_grid(paper):
    return paper.updated(OFF_GRID)


@pytest.fixture(scope="module")
def reference(off_grid):
    return kd.simulate(off_grid, method="idas", rtol=1e-12, atol=1e-14)


def test_a_break_inside_a_step_becomes_a_node():
    grid = np.arange(11) * 0.1
    nodes, keep, rows = with_breaks(grid, (0.34,))
    assert len(nodes) == 12 and nodes[4] == 0.34 and rows == (4,)
    np.testing.assert_array_equal(nodes[keep], grid)
    # Within BREAK_MERGE of a step of a node: left at the nearer node, no sub-step that short.
    nodes, keep, rows = with_breaks(grid, (0.3 + 0.5 * BREAK_MERGE * 0.1,))
    np.testing.assert_array_equal(nodes, grid)
    assert rows == (3,)
    nodes, _, rows = with_breaks(grid, (0.4 - 0.5 * BREAK_MERGE * 0.1,))
    assert len(nodes) == 11 and rows == (4,)
    assert with_breaks(grid, ())[2] == ()


def test_only_a_rectangular_pulse_ending_inside_the_run_jumps(paper):
    assert load_jumps(kd.get_model(paper.updated(OFF_GRID)), paper.updated(OFF_GRID), 0.1) == (0.05004,)
    half_sine = paper.updated({**OFF_GRID, "load.shape": "half-sine"})
    assert load_jumps(kd.get_model(half_sine), half_sine, 0.1) == ()  # a kink only
    assert load_jumps(kd.get_model(paper.updated(OFF_GRID)), paper.updated(OFF_GRID), 0.05) == ()


# generalized-alpha, the default, in the fast suite; Newmark and HHT (each its own compiled march) in the whole one
@pytest.mark.parametrize("method", [pytest.param("newmark", marks=pytest.mark.slow), "generalized-alpha",
                                    pytest.param("hht", marks=pytest.mark.slow)])
def test_the_order_is_kept_across_the_jump(off_grid, reference, method):
    """Measured (flexion at t = 0.1 s against IDAS at rtol 1e-12): 8.2e-5, 1.3e-5, 3.5e-6 deg at
    h = 2e-4, 1e-4, 5e-5 s for generalized-alpha, order 1.9-2.7; stepping across the jump instead gave
    1.1e-2, 1.8e-3, 3.0e-3 deg, no order at all (the pulse's end moved to the next node)."""
    errors = []
    for dt in (2e-4, 1e-4, 5e-5):
        sol = kd.simulate(off_grid, method=method, dt=dt, on_failure="return")
        assert sol.t[-1] == 0.1 and len(sol.t) == round(0.1 / dt) + 1  # the node added is not output
        errors.append(abs(sol["flexion_deg"][-1] - reference["flexion_deg"][-1]))
    assert errors[1] < 3e-5
    assert np.log2(errors[1] / errors[2]) > 1.7


def test_the_output_row_at_a_jump_on_the_grid_is_the_state_before_it(paper):
    """A pulse ending on a grid point: that row holds the state the march reached, as IDAS's does (its
    first segment ends there); the load column there is still the peak."""
    params = paper.updated({**OFF_GRID, "load.duration": 0.05})
    row = 500
    damped, idas = kd.simulate(params), kd.simulate(params, method="idas")
    assert damped.t[row] == idas.t[row] == 0.05 and damped["load"][row] == 150.0
    assert abs(damped.N[row] - idas.N[row]) < 1e-3 * np.max(idas.N)
    assert abs(damped.N[row + 1] - idas.N[row + 1]) < 1e-3 * np.max(idas.N)


@pytest.mark.parametrize("method", ["newmark", "generalized-alpha"])
def test_the_fit_march_restarts_as_the_solver_does(off_grid, method):
    model, solver = kd.get_model(off_grid), kd.make_solver(method, compiled=False)
    sol = solver.solve(model, off_grid, on_failure="return")  # Newmark: suspect, its 2h mode in N
    nodes, _, restarts = with_breaks(sol.t, load_jumps(model, off_grid, 0.1))
    assert restarts == (501,)
    times = sol.t[[100, 499, 500, 501, 502, 900]]
    init = model.initial_state(off_grid)
    samples = solver.differentiable_samples(model, nodes, times, restarts)
    q = np.array(samples(init.q, init.s, init.N, init.v, init.a, init.p, init.l)[0])
    np.testing.assert_allclose(q.T, sol.q[[100, 499, 500, 501, 502, 900]], rtol=1e-10, atol=1e-13)


@pytest.mark.slow
def test_a_jump_on_a_node_but_for_round_off_is_on_the_node():
    """A table that ends with 100 N at 0.3 ms: the grid's node there is 3 x 1e-4 = 0.00030000000000000003, past
    the jump by round-off, and the step ending on it saw the load after the jump (none): every fixed-step method
    ran to the end. The node takes the jump's time, and the pull stops every method at lift-off as IDAS does
    (and as it does with the jump at 0.4 ms, a node without round-off)."""
    params = kd.preset().updated({"load.shape": "table", "load.table": [[0.0, 0.0, 0.0], [0.0003, 0.0, 100.0]],
                                  "simulation.t_end": 0.01})
    reference = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12, t_eval=np.linspace(0, 0.01, 1001),
                            on_failure="return")
    assert reference.termination.cause == "lift-off"
    for method in ("newmark", "generalized-alpha", "hht"):
        sol = kd.simulate(params, method=method, on_failure="return")
        assert sol.termination is not None and sol.termination.cause == "lift-off"
        assert abs(sol.termination.time - reference.termination.time) < 1e-7


@pytest.mark.parametrize("load", [
    {"load.shape": "rectangular", "load.peak": 60.0, "load.duration": 0.0875},
    {"load.shape": "table", "load.table": [[0.0, -60.0, 0.0], [0.0875, -60.0, 0.0]]},
])
def test_the_row_at_a_jump_but_for_round_off_is_the_state_before_it_for_every_method(paper, load):
    """The grid's row 875 x 1e-4 = 0.08750000000000001 s lies a round-off past a jump at 0.0875 s: IDAS gave there
    the state after it (load 0, N 397.79 N), the one-step methods the state before it (60 N, 418.52 N). The row
    takes the jump's time, for every method and for output times given (t_eval)."""
    params = paper.updated({**load, "simulation.t_end": 0.1})
    rows = {}
    for method in ("idas", "generalized-alpha", "newmark"):
        sol = kd.simulate(params, method=method, on_failure="return")
        assert sol.t[875] == 0.0875 and sol["load"][875] == 60.0 and sol["load"][876] == 0.0, method
        rows[method] = sol.N[875]
    assert abs(rows["idas"] - rows["generalized-alpha"]) < 1e-3 * rows["idas"]
    assert rows["idas"] == pytest.approx(418.52, abs=0.01)
    sol = kd.simulate(params, method="idas", t_eval=np.arange(1001) * 1e-4)
    assert sol.t[875] == 0.0875 and sol["load"][875] == 60.0 and sol.N[875] == pytest.approx(418.52, abs=0.01)
