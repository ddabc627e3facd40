"""A time offset between a rig's record and the model, fitted by its profile likelihood
(kneedae.fitting.offset, docs/fitting.md#a-time-offset)."""

from __future__ import annotations

import numpy as np
import pytest

import kneedae as kd
from kneedae.errors import OptionError
from kneedae.fitting import fit, sample

TRUTH = {"ligaments.MC.stiffness": 1.5e7 * 1.3, "ligaments.AC.stiffness": 3.0e7 * 0.8}
OFFSET = 0.0123  # s: the record's clock starts 12.3 ms before the load


@pytest.fixture(scope="module")
def record():
    sol = kd.simulate(overrides=TRUTH)
    model_times = np.arange(1, 181) * 1e-3
    columns = ["force_MC", "force_AC"]
    values = sample(sol, model_times, columns)
    rng = np.random.default_rng(1)
    return {"t": model_times + OFFSET, **{c: values[:, j] + 0.5 * rng.standard_normal(len(model_times))
                                          for j, c in enumerate(columns)}}


@pytest.mark.slow
def test_the_offset_and_the_stiffnesses_are_recovered_inside_their_intervals(record):
    result = fit(record, free=list(TRUTH), time_offset=(0.0, 0.02), what_would_help=False)
    offset = result.time_offset
    assert offset is not None and offset.interval[0] < OFFSET < offset.interval[1]
    assert offset.interval[1] - offset.interval[0] < 2e-4  # s: a 0.5 N noise on forces of ~100 N
    for key, (lo, hi) in zip(result.keys, result.intervals):
        assert lo < TRUTH[key] < hi, key
    assert "time offset of the record: 12.3" in result.table()
    assert result.to_dict()["time_offset"]["value"] == pytest.approx(offset.value)


@pytest.mark.slow
def test_a_fit_that_ignores_the_offset_misses_the_truth(record):
    """Without the offset the same record gives stiffnesses far outside their intervals: the offset matters."""
    result = fit(record, free=list(TRUTH), what_would_help=False)
    missed = [not (lo < TRUTH[k] < hi) for k, (lo, hi) in zip(result.keys, result.intervals)]
    assert all(missed)


@pytest.mark.parametrize("bad,match", [((0.02, 0.0), r"^time_offset=\(0.02, 0\): expected finite lo < hi"),
                                       ((0.0, 1.0), r"^time_offset=\(0, 1\): wider than the horizon"),
                                       ((0.0, float("nan")), "finite"),
                                       ("0.1", r"^time_offset='0.1': must be a range")])
def test_a_bad_offset_range_is_one_line(record, bad, match):
    with pytest.raises(OptionError, match=match):
        fit(record, free=list(TRUTH), time_offset=bad)


def test_the_command_line_names_a_bad_offset_range_by_its_option(record, tmp_path, capsys):
    from kneedae.cli import main

    out, csv = tmp_path / "o", tmp_path / "record.csv"
    np.savetxt(csv, np.column_stack([record[c] for c in record]), delimiter=",", header=",".join(record), comments="")
    assert main(["fit", str(csv), "--free", "ligaments.AC.stiffness", "--time-offset", "0,1", "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kneedae: error: --time-offset 0,1: wider than the horizon") and not out.exists()
