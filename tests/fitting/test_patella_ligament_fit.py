"""Fits of a femur-patella ligament's numbers (docs/model.md#ligaments): the patella's placement moves with them."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.fitting import fit, sample
from kneedae.parameters import apply_overrides

TIMES = np.arange(1, 51) * 1e-3  # a sample every 1 ms
#: The illustrative band of tests/model/test_patella_ligaments.py: the patella's superior pole to the femur's anterior
#: surface.
SPF = {"ligaments.SPF.femur": [-0.020, -0.015], "ligaments.SPF.patella": [0.0, -0.016]}


def _params(stiffness):
    return apply_overrides(kd.preset("patella"), {"simulation.t_end": 0.05, **SPF,
                                                   "ligaments.SPF.stiffness": stiffness})


@pytest.mark.slow
def test_fit_recovers_a_femur_patella_ligaments_stiffness():
    """From its own force and the patella's (0.05 N of noise), from a start 20 % off: the ligament's force moves
    with its stiffness through the patella's placement at rest as well as along the run."""
    truth, noise = 1.5e7, {"force_SPF": 0.05, "tendon_force": 0.05, "pf_contact_force": 0.05}
    columns = list(noise)
    values = sample(kd.simulate(_params(truth)), TIMES, columns)
    rng = np.random.default_rng(0)
    data = {"t": TIMES}
    for j, c in enumerate(columns):
        data[c] = values[:, j] + noise[c] * rng.standard_normal(len(TIMES))
        data[f"std_{c}"] = np.full(len(TIMES), noise[c])
    result = fit(data, _params(1.2e7), free=["ligaments.SPF.stiffness"], what_would_help=False)
    value, se = result.values[0], result.std_errors[0]
    print(f"SPF stiffness {value:.6g} +- {se:.3g} (truth {truth:g})")
    assert result.status == "converged"
    assert abs(value - truth) <= 3 * se
    assert abs(value / truth - 1) < 1e-2


@pytest.mark.slow
def test_fit_recovers_a_femur_patella_ligaments_reference_strain():
    """Its strain at the initial pose, 3 % (the set's initial strain 2 % the start): the patella's placement reads
    the ligament at its reference length there, which moves with the strain."""
    truth, noise = 0.03, {"force_SPF": 0.05, "tendon_force": 0.05, "pf_contact_force": 0.05}
    params = _params(1.5e7)
    columns = list(noise)
    values = sample(kd.simulate(apply_overrides(params, {"ligaments.SPF.reference_strain": truth})), TIMES, columns)
    rng = np.random.default_rng(1)
    data = {"t": TIMES}
    for j, c in enumerate(columns):
        data[c] = values[:, j] + noise[c] * rng.standard_normal(len(TIMES))
        data[f"std_{c}"] = np.full(len(TIMES), noise[c])
    result = fit(data, params, free=["ligaments.SPF.reference_strain"], what_would_help=False)
    value, se = result.values[0], result.std_errors[0]
    print(f"SPF reference strain {value:.6g} +- {se:.3g} (truth {truth:g})")
    assert result.status == "converged"
    assert abs(value - truth) <= 3 * se
    assert abs(value / truth - 1) < 1e-2
