"""Step-size control and the landing on discontinuities, on dummy problems apart from any knee model: the fixed
grid's halving and its budget (:class:`~kneedae.solvers.control.Halving`), error control's limits
(:class:`~kneedae.solvers.control.ErrorControl`), and where each kind of step lands on the forcing's
discontinuities (:func:`~kneedae.solvers.grid.with_breaks` for fixed steps,
:func:`~kneedae.solvers.control.error_control_stops` for error control, IDAS's segments)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneedae.schema import MAX_STEPS
from kneedae.solvers import control
from kneedae.solvers.adaptive import COLLAPSE_CHUNKS, STOP_GAP, smallest_step
from kneedae.solvers.control import ErrorControl, GiveUp, Halving, Landing, error_control_stops
from kneedae.solvers.grid import SAME_TIME, same_time, with_breaks
from kneedae.solvers.idas_dae import segments


def _decay(largest: float):
    """x' = -x by implicit Euler, a step of h > ``largest`` "not converging" (residual 1), and a log of the steps."""
    taken: list[tuple[float, float]] = []

    def step(x, t1, h):
        taken.append((t1 - h, t1))
        worst = 0.0 if h <= largest * (1 + 1e-12) else 1.0
        return x / (1 + h), np.array([worst]), np.array([t1])

    return step, taken


def test_a_failed_step_is_split_in_two_until_its_parts_converge():
    step, taken = _decay(0.25)
    halving = Halving(step, abstol=1e-14, max_halvings=6)
    x, worst, g = halving.take(np.array([1.0]), 0.0, 1.0)
    # 1 -> 1/2 -> 1/4: the step split twice, each half split once more: 3 retries, 4 quarter steps kept.
    assert halving.retries == 3 and worst == 0.0 and g[0] == 1.0
    quarters = [s for s in taken if math.isclose(s[1] - s[0], 0.25)]
    assert [s[0] for s in quarters] == [0.0, 0.25, 0.5, 0.75]
    assert x[0] == pytest.approx(1 / 1.25**4, rel=1e-15)  # the quarter steps in order, from the start


def test_a_step_that_no_halving_makes_converge_gives_up_at_its_depth():
    step, _ = _decay(1e-3)
    halving = Halving(step, abstol=1e-14, max_halvings=3)
    with pytest.raises(GiveUp) as info:
        halving.take(np.array([1.0]), 2.0, 3.0)
    assert info.value.time == 2.0 and info.value.h == 1 / 8  # the first part tried at depth 3
    assert halving.retries == 3


def test_a_residual_that_is_not_a_number_is_not_converged():
    halving = Halving(lambda x, t1, h: (x, np.array([np.nan]), x), abstol=1e-14, max_halvings=0)
    assert list(halving.converged(np.array([0.0, 1e-14, 2e-14, np.nan]))) == [True, True, False, False]
    with pytest.raises(GiveUp):
        halving.take(np.array([1.0]), 0.0, 1.0)


def test_the_budget_of_retries_counts_steps_not_time(monkeypatch):
    monkeypatch.setattr(control, "RETRY_ALLOWANCE", 10)
    monkeypatch.setattr(control, "RETRIES_PER_STEP", 2)
    halving = Halving(lambda x, t1, h: (x, np.array([0.0]), x), 1e-14, 6)
    halving.retries = 30
    assert halving.stalled(10, 0.5) is None  # 2 x 10 + 10 = 30 retries allowed after 10 steps
    halving.retries = 31
    failure = halving.stalled(10, 0.5)
    assert failure is not None and failure.cause == "stall" and failure.time == 0.5 and failure.value == 31
    assert "31 step retries (halvings) in 10 steps" in failure.detail


def test_error_control_starts_at_its_first_step_within_the_largest():
    ctl = ErrorControl(t_end=2.0, max_step=None)
    assert ctl.h_max == 2.0 and ctl.h == ctl.h_x == 1e-5 and ctl.h_min == smallest_step(2.0)
    small = ErrorControl(t_end=2.0, max_step=1e-12)
    assert small.h == 1e-12 and small.h_min == pytest.approx(1e-13)  # a max_step near the round-off moves it down


def test_a_step_below_the_round_off_of_t_collapses_the_control_unless_it_lands_on_the_stop():
    ctl = ErrorControl(t_end=1.0, max_step=None)
    tiny = 0.1 * ctl.h_min
    times = np.array([0.1, 0.2, 0.2 + tiny, 0.3])
    states = np.zeros((4, 2))
    assert ctl.collapsed(0.0, times, states, t_stop=0.5) == 2 and ctl.collapsed_h == pytest.approx(tiny)
    assert ctl.collapsed(0.0, times, states, t_stop=0.2 + tiny) is None  # the short step lands on the stop
    states[1, 0] = np.inf
    assert ctl.collapsed(0.0, times, states, t_stop=0.5) == 1 and ctl.collapsed_h == 0.0
    assert ctl.collapsed(0.0, times[:0], states[:0], t_stop=0.5) is None


def test_error_control_stops_a_run_whose_step_collapses_or_whose_steps_run_out():
    ctl = ErrorControl(t_end=1.0, max_step=None)
    ctl.h = 1e-3
    assert ctl.limit(0.5, 100, finite=True, collapsed=False, advice="") is None
    ctl.h = 0.5 * ctl.h_min
    below = ctl.limit(0.5, 100, finite=True, collapsed=False, advice="try idas")
    assert below.cause == "step-size" and "round-off of t" in below.detail and below.detail.endswith("try idas")
    # A step that would need more than MAX_STEPS to the end, for COLLAPSE_CHUNKS pieces in a row.
    ctl = ErrorControl(t_end=1.0, max_step=None)
    ctl.h = 0.5 / MAX_STEPS
    outcomes = [ctl.limit(0.0, 10, True, False, "") for _ in range(COLLAPSE_CHUNKS)]
    assert all(o is None for o in outcomes[:-1]) and outcomes[-1].cause == "step-size"
    ctl.h = 1e-3  # a step that reaches the end in time resets the count
    assert ctl.limit(0.0, 10, True, False, "") is None and ctl.collapsing == 0
    assert ctl.limit(0.9, MAX_STEPS + 1, True, False, "").cause == "steps"
    assert ctl.limit(0.9, 10, False, False, "").cause == "step-size"  # a state that is not finite


def test_error_control_lands_on_each_discontinuity_but_none_too_close_to_another():
    t_end, gap = 1.0, STOP_GAP
    found = [Landing(0.1, False), Landing(0.1 + 0.5 * gap, True), Landing(0.3, True), Landing(0.3 + 0.1 * gap, False),
             Landing(0.6, False), Landing(1.0 - 0.5 * gap, True)]
    stops = error_control_stops(found, t_end)
    # The jump just after a kink takes its place; a kink just after a jump is dropped; none just before the end.
    assert stops == [Landing(0.1 + 0.5 * gap, True), Landing(0.3, True), Landing(0.6, False)]
    assert error_control_stops([Landing(0.5 * gap, True)], t_end) == []  # too close to the start


def test_fixed_steps_land_on_every_discontinuity_and_restart_at_the_jumps():
    grid = np.arange(11) * 0.1  # 3 x 0.1 is 0.30000000000000004
    nodes, keep, restarts = with_breaks(grid, (0.25, 0.3, 0.7), restart_at=(0.25,))
    assert np.allclose(nodes, [0, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0], rtol=0, atol=1e-15)
    assert grid[3] != 0.3 and nodes[4] == 0.3  # a node that is a break but for round-off takes the break's time
    assert all(same_time(a, b) for a, b in zip(nodes[keep], grid)) and len(keep) == len(grid) and restarts == (3,)


def test_idas_segments_end_on_each_discontinuity_on_or_off_the_grid():
    grid = np.linspace(0.0, 1.0, 11)
    parts = segments(grid, [0.25, 0.5 + 0.1 * SAME_TIME])
    assert [p.t0 for p in parts] == [0.0, 0.25, 0.5 + 0.1 * SAME_TIME]
    assert list(parts[0].tout) == [0.1, 0.2, 0.25] and list(parts[0].rows) == [1, 2, -1]  # 0.25 is not a row
    assert parts[1].tout[-1] == 0.5 + 0.1 * SAME_TIME and parts[1].rows[-1] == 5  # on the grid but for round-off
    assert list(parts[2].rows) == [6, 7, 8, 9, 10]
