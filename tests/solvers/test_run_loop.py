"""The run's shared parts on a dummy problem, apart from any knee model (as PyBaMM's test_dummy_solver.py does):
the one event search every solver runs (:func:`kneedae.solvers.events.scan_events`) and its location on a dense
output, the output times' check, and the run loop (:func:`kneedae.solvers.loop.run_loop`) driving a dummy
method: its pieces, stops, restarts, events, failures."""

import numpy as np
import pytest

import kneedae as kd
from kneedae.model import Event
from kneedae.solvers import loop
from kneedae.solvers.events import locate_crossing, scan_events
from kneedae.solvers.grid import output_times
from kneedae.solvers.loop import Method, Piece, Stop, output_rows, run_loop
from kneedae.solvers.records import Failure, Located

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


# --- the run loop itself, driving a dummy method -------------------------------------------------------------

class Oscillator(Method):
    """x'' = -x from x = 1, x' = 0 (exact: cos t), stepped exactly by pieces of a few steps of h, its dense output
    the exact solution. The indicators: cos t (terminal, at pi / 2 unless ``until`` moves it) and sin 3t both
    ways, as :data:`EVENTS`. ``jumps`` are restarts where the method is handed a new state (x' += 1);
    ``fail_at`` a time past which it fails."""

    events = EVENTS

    def __init__(self, h=0.01, per_piece=7, jumps=(), fail_at=None, terminal=True):
        self.h, self.per_piece, self.jumps, self.fail_at = h, per_piece, jumps, fail_at
        self.t, self.x = 0.0, np.array([1.0, 0.0])
        self.nodes = [(self.t, self.x)]
        self.advances, self.restarted, self.terminal = 0, [], terminal

    def g(self, t):
        row = indicators(t)[0]
        return row if self.terminal else np.array([1.0, row[1], row[2]])

    def start(self):
        return self.t, self.x, self.g(self.t)

    def stops(self):
        return [Stop(t, True) for t in self.jumps]

    def reached(self, t_stop):
        return self.t >= t_stop - 1e-12

    def advance(self, t_stop):
        self.advances += 1
        ts, xs = [], []
        for _ in range(self.per_piece):
            if self.reached(t_stop):
                break
            h = min(self.h, t_stop - self.t)
            c, s = np.cos(h), np.sin(h)
            self.x = np.array([c * self.x[0] + s * self.x[1], -s * self.x[0] + c * self.x[1]])
            self.t = self.t + h if t_stop - self.t > h else t_stop
            ts.append(self.t)
            xs.append(self.x)
            self.nodes.append((self.t, self.x))
            if self.fail_at is not None and self.t > self.fail_at:
                return Piece(np.array(ts), np.array(xs), np.array([self.g(t) for t in ts]),
                             Failure(self.t, "dummy", 1.0, "failed on purpose"))
        return Piece(np.array(ts), np.array(xs).reshape(-1, 2), np.array([self.g(t) for t in ts]).reshape(-1, 3))

    def restart(self, t):
        self.restarted.append(t)
        self.x = self.x + np.array([0.0, 1.0])
        return self.x

    def probe(self, window, k):
        t0 = float(window.t[k])
        return lambda tau: self.g(t0 + tau)

    def located(self, window, k, index, tau):
        return Located(index, float(window.t[k]) + tau, 0.0)

    def at_start(self, index):
        return Located(index, 0.0, 0.0)


def test_the_loop_finds_the_events_of_every_piece_and_stops_at_the_terminal_one():
    method = Oscillator()
    out = run_loop(method, 3.0)
    assert out.failure is None and out.event is not None and EVENTS[out.event.index].name == "stop"
    assert abs(out.event.time - np.pi / 2) < 1e-12
    assert [EVENTS[e.index].name for e in out.met] == ["down"] and abs(out.met[0].time - np.pi / 3) < 1e-12
    # the nodes up to the end of the step holding the event: pi / 2 lies in step 157 (t 1.57 to 1.58)
    assert out.nodes == 159 and method.advances == -(-158 // 7)


def test_the_loop_lands_on_its_stops_and_restarts_there():
    method = Oscillator(h=0.03, jumps=(0.25, 0.5), terminal=False)
    out = run_loop(method, 1.2)
    assert out.event is None and out.failure is None and method.restarted == [0.25, 0.5]
    times = [t for t, _ in method.nodes]
    assert method.t == 1.2 and 0.25 in times and 0.5 in times  # each stop and the end exactly
    # sin 3t falls through zero at pi / 3 only; no event is found twice across pieces
    assert [EVENTS[e.index].name for e in out.met] == ["down"]


def test_the_event_search_reads_the_restarted_state_at_a_restart_node():
    """The step after a restart starts from the state the method restarted from (what its dense output must
    read), not the one it reached."""
    seen = {}

    class Watching(Oscillator):
        def probe(self, window, k):
            seen[round(float(window.t[k]), 9)] = window.x[k].copy()
            return super().probe(window, k)

    method = Watching(h=0.1, jumps=(1.5,))  # the stop at pi / 2 lies in the step from 1.5
    out = run_loop(method, 3.0)
    assert method.restarted == [1.5] and abs(out.event.time - np.pi / 2) < 1e-12
    reached = np.array([np.cos(1.5), -np.sin(1.5)])
    np.testing.assert_allclose(seen[1.5], reached + [0.0, 1.0], atol=1e-12)


def test_a_failure_ends_the_loop_after_the_events_before_it():
    method = Oscillator(fail_at=1.2, terminal=False)
    out = run_loop(method, 3.0)
    assert out.failure is not None and out.failure.cause == "dummy" and out.event is None
    assert [EVENTS[e.index].name for e in out.met] == ["down"]  # at pi / 3, before the failure
    assert out.nodes == len(method.nodes) and 1.2 < method.t <= 1.21


def test_a_terminal_event_at_the_start_stops_before_any_step():
    method = Oscillator()
    method.t, method.x = np.pi / 2 + 0.1, np.array([0.0, 1.0])  # cos t < 0 already
    out = run_loop(method, 3.0)
    assert out.nodes == 1 and out.event is not None and out.event.time == 0.0 and method.advances == 0


def test_a_terminal_event_wins_over_a_failure_in_the_same_piece():
    method = Oscillator(fail_at=1.575, per_piece=50)  # the piece from 1.5 holds pi / 2 and the failure after it
    out = run_loop(method, 3.0)
    assert out.failure is None and out.event is not None and abs(out.event.time - np.pi / 2) < 1e-12


def test_output_rows_keep_the_times_before_an_event_and_up_to_an_end():
    times = np.array([0.0, 0.1, 0.2, 0.3])
    assert output_rows(times, 0.2, stopped_by_event=True) == 2  # 0.2 is the event's own row
    assert output_rows(times, 0.2, stopped_by_event=False) == 3
    assert output_rows(times, 0.0, stopped_by_event=True) == 1


def test_a_method_that_makes_no_step_is_stopped():
    class Stuck(Oscillator):
        def advance(self, t_stop):
            self.advances += 1
            return Piece(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 3)))

    method = Stuck()
    out = run_loop(method, 3.0)
    assert out.failure is not None and out.failure.cause == "no-progress" and out.nodes == 1
    assert method.advances == loop.MAX_IDLE + 1
