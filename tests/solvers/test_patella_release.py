"""The quadriceps let go (docs/model.md#the-patella): a run whose muscles on the patella stop pulling ends at the
physical event that comes first, the patella lifting off the trochlea or, with the tendon slack, the patella left a
free body (``patella-free``), each located as IDAS locates it; a start with nothing pressing the patella on is
refused in one line."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.errors import ParameterError
from kneedae.parameters import preset


def released(duration: float, law: str = "linear") -> kd.Parameters:
    """The patella preset with its quadriceps falling linearly from 100 N at t = 0 to 0 N at ``duration``, no tone."""
    return preset("patella").updated({
        "patella.tendon_law": law, "muscles.quadriceps.tone": 0.0, "muscles.quadriceps.shape": "table",
        "muscles.quadriceps.table": [[0.0, 100.0], [duration, 0.0]]})


@pytest.mark.slow
def test_a_quadriceps_falling_to_zero_behind_a_slack_tendon_ends_the_run_with_the_patella_free():
    """The colleague's case of issue 32 (it failed as non-finite at 0.02 s: the tendon-to-quadriceps ratio is 0/0
    there). The linear tendon goes slack while the force still falls (at 0.0196 s), and where the quadriceps reaches
    0 N (0.02 s) nothing but the contact acts on the patella: the trochlea carries it by its motion alone, with a
    contact force of 6e-5 N, which the methods would each follow, or lift off, on round-off."""
    params = released(0.02)
    ref = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    runs = {"idas": ref}
    for method, options in (("generalized-alpha", {}), ("generalized-alpha", {"rtol": 1e-8}), ("hht", {}),
                            ("newmark", {})):
        runs[f"{method} {options}"] = kd.simulate(params, method=method, on_failure="return", **options)
    for name, run in runs.items():
        end = run.termination
        print(f"{name}: {end.cause} at {end.time!r} s, value {end.value:.3g} N")
        assert end.status is kd.Status.STOPPED and end.cause == "patella-free", name
        assert abs(end.time - ref.termination.time) < 1e-9 and abs(end.time - 0.02) < 1e-9, name
        assert 0 < end.value < 1e-6 * 100.0, name  # the contact force left: inertia, not a pull
        assert np.all(np.isfinite(run.outputs)), name
        # The tendon was slack before the quadriceps let go, and the quadriceps still pulled on every row kept.
        assert run["tendon_force"][-1] == 0 and run["tendon_length"][-1] < params["patella.tendon_length"], name
        assert np.all(run["quadriceps_force"] > 0), name
    slack = ref.t[np.argmax(ref["tendon_force"] == 0)]
    assert 0.019 < slack < 0.02


@pytest.mark.slow  # 6 s with its compiling; the release's other tests are in the fast suite
def test_a_faster_release_lifts_the_patella_off_before_the_quadriceps_reaches_zero():
    """Released over 5 ms, the patella's inertia outruns the falling pull: the contact force falls to 0 N before the
    quadriceps does, a lift-off, located by generalized-alpha within 1e-9 s of IDAS (measured 2.4e-13 s)."""
    params = released(0.005)
    ref = kd.simulate(params, method="idas", rtol=1e-11, atol=1e-13, on_failure="return")
    sol = kd.simulate(params, method="generalized-alpha", rtol=1e-8, on_failure="return")
    for run in (ref, sol):
        assert run.termination.cause == "pf-lift-off" and run.termination.time < 0.005
        assert abs(run.termination.value) < 1e-9
    print(f"pf-lift-off at {ref.termination.time!r} s (IDAS), {sol.termination.time!r} s (generalized-alpha)")
    assert abs(sol.termination.time - ref.termination.time) < 1e-9


@pytest.mark.parametrize("law", ["inextensible", "linear", "blankevoort"])
def test_a_start_with_nothing_pressing_the_patella_on_is_refused_in_one_line(law):
    """No tone and no force at t = 0: the patella's rest needs no contact force, and every pose along the trochlea
    with a slack tendon is one (the start used to pick one, and the run to lift off at t = 0 or run on)."""
    params = preset("patella").updated({"patella.tendon_law": law, "muscles.quadriceps.tone": 0.0})
    with pytest.raises(ParameterError) as error:
        kd.simulate(params)
    text = str(error.value)
    assert "initial.flexion_deg" in text and "needs no patellofemoral force" in text and "\n" not in text
