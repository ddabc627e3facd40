"""The run's shared parts on a dummy problem, apart from any knee model (as PyBaMM's test_dummy_solver.py does):
the one event search every solver runs (:func:`kneedae.solvers.base.scan_events`) and its location on a dense
output, and the output times' check."""

import numpy as np
import pytest

import kneedae as kd
from kneedae.model import Event
from kneedae.solvers.base import Located, locate_crossing, output_times, scan_events

# A dummy "model": a terminal indicator falling through zero at t = pi / 2 (cos t) and a non-terminal one
# that changes sign both ways (sin 3t: falls at pi / 3, rises at 2 pi / 3), with a dense output that is
# the functions themselves.
EVENTS = (Event("stop", "stop", "x", "cos t reached 0"),
          Event("down", "down", "x", "sin 3t fell through 0", terminal=False),
          Event("up", "up", "x", "sin 3t rose through 0", direction=1, terminal=False))


def indicators(t):
    t = np.asarray(t, dtype=float)
    return np.column_stack([np.cos(t), np.sin(3 * t), np.sin(3 * t)])


def march(grid):
    """The dummy run: events located on the dense output by the solvers' own regula falsi."""
    def locate(step, indices):
        a, b = grid[step], grid[step + 1]
        found = [Located(i, locate_crossing(lambda t, i=i: float(indicators(t)[0, i]), a, b, EVENTS[i].direction),
                         0.0) for i in indices]
        return min(found, key=lambda e: e.time)

    return scan_events(EVENTS, indicators(grid), 0, locate)


@pytest.mark.parametrize("h", [0.1, 0.037, 0.5])
def test_events_on_a_dummy_problem_are_found_in_order_and_located_to_round_off(h):
    grid = np.arange(0.0, 3.0, h)
    found, terminal = march(grid)
    assert [(EVENTS[e.index].name) for e in found] == ["down"] and terminal is not None
    assert abs(found[0].time - np.pi / 3) < 1e-12
    step, stop = terminal
    assert EVENTS[stop.index].name == "stop" and abs(stop.time - np.pi / 2) < 1e-12
    assert grid[step] < stop.time <= grid[step + 1]


def test_a_non_terminal_event_after_the_terminal_one_in_its_step_is_dropped():
    grid = np.array([0.1, 1.2, 2.2, 3.0])  # the second step holds pi / 2 (stop) and 2 pi / 3 (up) after it
    found, (step, stop) = march(grid)
    assert step == 1 and [EVENTS[e.index].name for e in found] == ["down"]
    assert all(e.time <= stop.time for e in found)


def test_no_crossing_no_event():
    grid = np.linspace(0.0, 0.3, 7)
    assert march(grid) == ([], None)


def test_output_times_are_checked_once():
    np.testing.assert_array_equal(output_times([0.0, 0.5, 1.0], 1.0), [0.0, 0.5, 1.0])
    for bad in ([0.0], [0.1, 0.2], [0.0, 0.2, 0.1], [0.0, np.inf]):
        with pytest.raises(kd.OptionError, match="t_eval"):
            output_times(bad, None)
