"""An independent check of the model: the equations restated in minimal coordinates (xc, xc') in
plain numpy (``studies/minimal_ode.py``, which does not use kneedae.model) and integrated by
scipy agree with kneedae's Newmark and IDAS solutions."""

import sys
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd

pytest.importorskip("scipy")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
from minimal_ode import Knee  # noqa: E402


def _gaps(sol: kd.Solution, minimal: dict) -> tuple[float, float]:
    """Largest flexion gap (deg) and largest force gap relative to that force's peak."""
    assert np.allclose(sol.t, minimal["t"], rtol=0, atol=1e-12)
    flexion = float(np.max(np.abs(sol["flexion_deg"] - minimal["flexion_deg"])))
    names = ["contact_force"] + [f"force_{m}" for m in sol.ligaments]
    force = max(float(np.max(np.abs(sol[c] - minimal[c])) / np.max(np.abs(sol[c]))) for c in names)
    return flexion, force


CASES = {
    "paper": {},
    "more friction, heavier, gravity, half-sine": {"friction.mu": 0.02, "body.mass": 90.0,
                                                   "gravity.vector": [0.0, -9.81], "load.shape": "half-sine",
                                                   "simulation.t_end": 0.1},
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_minimal_coordinates_agree_with_newmark_and_idas(paper, case):
    params = paper.updated(CASES[case]) if CASES[case] else paper
    minimal = Knee(params).solve("DOP853", rtol=1e-8, atol=1e-10)
    for method in ("newmark", "idas"):
        flexion, force = _gaps(kd.simulate(params, method=method), minimal)
        assert flexion < 1e-3, (method, flexion)
        assert force < 5e-3, (method, force)


def test_minimal_initial_state_is_kneedae_s(paper, model):
    """Same consistent start from another route: the pose from the tangent's closed form, N and
    the contact accelerations from the 3 x 3 system in (u'', N)."""
    knee = Knee(paper)
    init = model.initial_state(paper)
    q0, s0 = knee.initial_pose()
    np.testing.assert_allclose(q0, init.q, atol=1e-14)
    np.testing.assert_allclose(knee.l_ref, init.l, rtol=1e-13)
    b0, n0 = knee.accelerations(0.0, s0, np.zeros(2))
    assert n0 == pytest.approx(init.N, rel=1e-10)
    np.testing.assert_allclose(b0, init.b, rtol=1e-9)
