"""Fits of a patella set: the tendon's stiffness and a ligament's from the patella's forces, recovered."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.fitting import TargetError, fit, sample
from kneedae.parameters import apply_overrides

T_END = 0.05
TIMES = np.arange(1, 51) * 1e-3  # a sample every 1 ms
PATELLA_FORCES = ["tendon_force", "pf_contact_force"]


def _params(**changes):
    return apply_overrides(kd.preset("patella"), {"simulation.t_end": T_END, **changes})


def _targets(params, noise, seed=0):
    """The columns of ``noise`` from a run of ``params`` every 1 ms, with Gaussian noise of each one's level (N),
    known to the fit."""
    columns = list(noise)
    values = sample(kd.simulate(params), TIMES, columns)
    rng = np.random.default_rng(seed)
    data = {"t": TIMES}
    for j, c in enumerate(columns):
        data[c] = values[:, j] + noise[c] * rng.standard_normal(len(TIMES))
        data[f"std_{c}"] = np.full(len(TIMES), noise[c])
    return data


def _within(result, key, truth, relative):
    i = result.keys.index(key)
    value, se = result.values[i], result.std_errors[i]
    assert result.status == "converged"
    assert abs(value - truth) <= 3 * se, (value, se, truth)
    assert abs(value / truth - 1) < relative


def test_fit_recovers_the_linear_tendons_stiffness():
    """The tendon's and the patellofemoral contact's forces (0.05 N of noise) give the tendon's stiffness back,
    from a start 6 % off (the tendon's force oscillates at the patella's frequency on its tendon, so the misfit has
    local minima a few per cent further)."""
    linear = {"patella.tendon_law": "linear"}
    data = _targets(_params(**linear, **{"patella.tendon_stiffness": 25000.0}), dict.fromkeys(PATELLA_FORCES, 0.05))
    result = fit(data, _params(**linear, **{"patella.tendon_stiffness": 23500.0}), free=["patella.tendon_stiffness"],
                 what_would_help=False)
    _within(result, "patella.tendon_stiffness", 25000.0, relative=2e-3)
    assert result.params["patella.tendon_stiffness"] == pytest.approx(result.values[0])


@pytest.mark.slow
def test_fit_recovers_a_ligaments_stiffness_beside_the_inextensible_tendon():
    """MC's stiffness from its force and the patella's (1 N and 0.1 N of noise), the preset's inextensible tendon."""
    truth = 2.0e7
    noise = {"force_MC": 1.0, **dict.fromkeys(PATELLA_FORCES, 0.1)}
    data = _targets(_params(**{"ligaments.MC.stiffness": truth}), noise)
    result = fit(data, _params(), free=["ligaments.MC.stiffness"], what_would_help=False)
    _within(result, "ligaments.MC.stiffness", truth, relative=1e-2)


def test_the_patellas_columns_are_targets_of_a_patella_set_only():
    data = {"t": TIMES[:3], "tendon_force": [1.0, 2.0, 3.0]}
    with pytest.raises(TargetError, match="unknown column 'tendon_force'"):
        fit(data, apply_overrides(kd.preset("paper"), {"simulation.t_end": T_END}))
