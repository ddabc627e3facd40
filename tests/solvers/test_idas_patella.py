"""IDAS on the patella set at tight tolerances: a linear tendon's patella starts at rest, its accelerations 0."""

import numpy as np
import pytest

import kneedae as kd
from kneedae.parameters import apply_overrides
from kneedae.solvers.idas_dae import PATELLA_ALGEBRAIC_ATOL


@pytest.mark.slow
def test_a_linear_tendon_runs_at_the_tightest_tolerances():
    """At rtol 1e-12, atol 1e-14 (compare's reference) the run completes and agrees with rtol 1e-10 to within that
    run's own error."""
    params = apply_overrides(kd.preset("patella"), {"patella.tendon_law": "linear", "simulation.t_end": 0.02})
    # At rest to round-off (about 1e-9 rad/s^2): what the algebraic tolerance is for.
    assert np.max(np.abs(kd.get_model(params).initial_state(params).a[3:])) < 1e-8
    tight = kd.simulate(params, method="idas", rtol=1e-12, atol=1e-14)
    loose = kd.simulate(params, method="idas", rtol=1e-10, atol=1e-12)
    assert tight.complete and loose.complete
    for column in ("tendon_force", "pf_contact_force", "contact_force"):
        assert np.max(np.abs(tight[column] - loose[column])) < 1e-4


def test_the_tolerances_of_the_two_body_knee_are_as_given(paper):
    solver = kd.make_solver("idas", rtol=1e-12, atol=1e-14)
    opts = solver.settings.options()
    assert solver.dae(kd.get_model(paper)).tolerances(opts) is opts
    patella = kd.preset("patella")
    widened = solver.dae(kd.get_model(patella)).tolerances(opts)
    sizes = kd.get_model(patella).sizes
    assert "abstol" not in widened
    assert widened["abstolv"] == [1e-14] * (2 * (sizes.q + sizes.s)) + [PATELLA_ALGEBRAIC_ATOL] * sizes.z
