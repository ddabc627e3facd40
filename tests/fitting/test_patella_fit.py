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


@pytest.mark.slow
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


TABLE_FORCES = ["muscles.quadriceps.table.force[0]", "muscles.quadriceps.table.force[1]"]


def _tabled(tone: float, force: float):
    """The preset with its quadriceps' tone at ``tone`` and a table of ``force`` over the run above it."""
    return _params(**{"muscles.quadriceps.tone": tone, "muscles.quadriceps.shape": "table",
                      "muscles.quadriceps.table": [[0.0, force], [T_END, force]]})


def test_a_freed_muscle_table_force_is_bounded_below_by_zero_and_a_negative_bound_refused():
    """A muscle only pulls: the entries of its table's force column, freed, keep a lower bound of 0 (the default
    bounds of a start of 100 N were -200 to 400 N), its times one of 0; a bound below is refused in one line."""
    from kneedae.fitting.free import BoundError, free_parameters

    params = _tabled(100.0, 100.0)
    model = kd.get_model(params)
    free = free_parameters(params, model, [*TABLE_FORCES, "muscles.quadriceps.table.t[1]"])
    assert [(f.lower, f.upper) for f in free] == [(0.0, 400.0), (0.0, 400.0), (0.0, pytest.approx(4 * T_END))]
    with pytest.raises(BoundError) as error:
        free_parameters(params, model, TABLE_FORCES[:1], {TABLE_FORCES[0]: [-10.0, 200.0]})
    assert str(error.value) == ("bounds={'muscles.quadriceps.table.force[0]': [-10.0, 200.0]}: below the values the "
                                "parameter may take (must be >= 0)")


@pytest.mark.slow
def test_a_fit_that_would_push_with_a_muscle_stops_at_its_zero_bound():
    """The data from the preset (a 100 N tone), the fit's quadriceps at a 110 N tone with a table above it: the
    misfit's minimum is the table at -10 N, a push; bounded, the fit converges with both entries at 0 N (it used
    to reach -10 N and end in a FitError, the best point not a valid parameter set)."""
    columns = ["tendon_force", "pf_contact_force"]
    values = sample(kd.simulate(_params()), TIMES, columns)
    data = {"t": TIMES, **{c: values[:, j] for j, c in enumerate(columns)},
            **{f"std_{c}": np.full(len(TIMES), 0.1) for c in columns}}
    result = fit(data, _tabled(110.0, 5.0), free=TABLE_FORCES, what_would_help=False)
    assert result.status == "converged"
    assert np.all(result.values == 0.0)
    assert result.params["muscles.quadriceps.table.force"] == [0.0, 0.0]
    assert np.all(result.bounds[:, 0] == 0.0)
