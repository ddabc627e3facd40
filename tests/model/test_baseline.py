"""The paper's presets keep their numbers: a fixed set of runs (every method, fixed and error-controlled steps,
friction, pulse shapes, a table, compliant contact, the Blankevoort preset, a lift-off and a domain exit) is held
to the trajectories stored in ``tests/baseline/trajectories.npz`` (written by ``make_trajectories.py`` beside it).

Fixed-step runs are held to 1e-9 deg, 1e-10 m and 1e-6 N, with the same steps and events. An error-controlled
run's steps follow the floating-point path (libm and the CPU), so it is held to its own tolerance instead: 100 rtol
of each column's range.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "baseline"))

import make_trajectories as baseline  # noqa: E402

STORED = np.load(Path(__file__).resolve().parents[1] / "baseline" / "trajectories.npz")
FAST = {"paper-generalized-alpha", "paper-lift-off"}


def _controlled(name: str) -> float | None:
    """The run's rtol, or None for fixed steps."""
    return baseline.RUNS[name][2].get("rtol")


@pytest.mark.parametrize("name", [n if n in FAST else pytest.param(n, marks=pytest.mark.slow)
                                  for n in baseline.RUNS])
def test_the_stored_trajectories_are_reproduced(name):
    sol = baseline.run(name)
    keep = baseline.rows(sol)
    rtol = _controlled(name)
    assert str(STORED[f"{name}/status"]) == sol.status.value
    if rtol is None:
        assert int(STORED[f"{name}/steps"]) == sol.steps
        assert list(STORED[f"{name}/events"]) == [f"{e.cause}@{e.time!r}" for e in sol.events] or \
            _same_events(STORED[f"{name}/events"], sol.events, 1e-12)
    else:
        assert _same_events(STORED[f"{name}/events"], sol.events, 100 * rtol)
    t = STORED[f"{name}/t"]
    assert len(keep) == len(t) and np.allclose(sol.t[keep], t, rtol=0, atol=1e-15)
    for column in baseline.columns(sol)[1:]:
        stored, got = STORED[f"{name}/{column}"], np.asarray(sol[column])[keep]
        if rtol is not None:
            limit = 100 * rtol * max(np.ptp(stored), 1e-12)
        else:
            limit = 1e-9 if column == "flexion_deg" else 1e-10 if column in ("x0", "y0") else 1e-6
        assert np.max(np.abs(got - stored)) <= limit, (column, np.max(np.abs(got - stored)), limit)


def _same_events(stored, events, tolerance: float) -> bool:
    pairs = [s.split("@") for s in stored]
    return len(pairs) == len(events) and all(c == e.cause and abs(float(t) - e.time) <= tolerance
                                             for (c, t), e in zip(pairs, events))
