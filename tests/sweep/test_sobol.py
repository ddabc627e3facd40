"""Sobol sweeps: the estimators against Ishigami's analytic indices, an inactive key, a brute-force
conditional variance on the knee, resume byte for byte, time-resolved indices, bad specs."""

import csv
import importlib.util
import math

import numpy as np
import pytest

import kneedae as kd
from kneedae import sweep as sw
from kneedae.cli import main
from kneedae.sweep.sampling import Distribution, sobol_design
from kneedae.sweep.sobol import COLUMNS, group_size, sobol_indices

# Found, not imported: importing SALib at collection would cost every worker its import.
pytestmark = pytest.mark.skipif(importlib.util.find_spec("SALib") is None,
                                reason="needs SALib (pip install '.[uq]')")

# friction.mu = 0 makes friction.slip_velocity inactive: the friction force is mu N tanh(v / v_s) = 0.
SPEC = """set = { "simulation.t_end" = 0.03, "friction.mu" = 0.0 }
chunk = 16
[sample]
design = "sobol"
n = 8
seed = 2
"ligaments.MC.stiffness" = { dist = "uniform", lower = 1.0e7, upper = 2.0e7 }
"ligaments.AC.stiffness" = { dist = "lognormal", mean = 3.0e7, sd = 6.0e6 }
"friction.slip_velocity" = { dist = "uniform", lower = 0.0005, upper = 0.002 }
[sobol]
outputs = ["contact_force", "force_AC"]
"""


def rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def ishigami_indices(a=7.0, b=0.1):
    """Analytic first- and total-order indices (Ishigami and Homma 1990)."""
    v1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * math.pi**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def test_ishigami_indices_through_the_sweeps_design_and_estimators():
    keys = ["x1", "x2", "x3", "dummy"]
    dists = [Distribution(k, "uniform", lower=-math.pi, upper=math.pi) for k in keys[:3]]
    dists.append(Distribution("dummy", "uniform", lower=0.0, upper=1.0))  # the function ignores it
    x = sobol_design(dists, 4096, seed=1)
    assert x.shape == (4096 * group_size(4), 4)
    found = sobol_indices(ishigami(x), keys, seed=1)
    s1, st = ishigami_indices()
    assert np.max(np.abs(found.S1[:3] - s1)) < 0.01
    assert np.max(np.abs(found.ST[:3] - st)) < 0.01
    # the intervals hold the analytic values, and the ignored input's indices are within theirs of zero
    assert np.all(np.abs(found.S1[:3] - s1) <= found.S1_conf[:3])
    assert np.all(np.abs(found.ST[:3] - st) <= found.ST_conf[:3])
    assert abs(found.S1[3]) <= found.S1_conf[3] and abs(found.ST[3]) <= found.ST_conf[3]


def test_a_failed_case_drops_its_base_point_only():
    dists = [Distribution(k, "uniform", lower=-math.pi, upper=math.pi) for k in ("a", "b", "c")]
    x = sobol_design(dists, 256, seed=4)
    y = ishigami(x)
    y[7] = np.nan  # a case of base point 1
    assert sobol_indices(y, ["a", "b", "c"], seed=4).n == 255
    assert np.isnan(sobol_indices(np.ones(len(y)), ["a", "b", "c"]).S1).all()  # nothing varies: no index


@pytest.mark.slow
def test_a_sobol_sweep_resumes_byte_for_byte_with_its_indices(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    whole = sw.run_sweep(spec, tmp_path / "whole", workers=1, progress=False, plots=False)
    assert whole.n_cases == 8 * 5 and whole.status["complete"] == 40

    def stop(index):
        if index == 0:
            raise KeyboardInterrupt

    with pytest.raises(sw.SweepInterrupted, match="1 of 3 chunks are saved"):
        sw.run_sweep(spec, tmp_path / "cut", workers=1, progress=False, on_chunk=stop, plots=False)
    again = sw.run_sweep(spec, tmp_path / "cut", workers=2, progress=False, resume=True, plots=False)
    assert again.resumed_chunks == 1
    for name in ("cases.csv", "sobol.csv", "sobol_time.csv"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    table = rows(tmp_path / "whole" / "sobol.csv")
    assert list(table[0]) == COLUMNS
    inactive = [r for r in table if r["key"] == "friction.slip_velocity" and r["metric"] == "peak_contact_force"][0]
    for index in ("S1", "ST"):
        assert float(inactive[f"{index}_low"]) <= 0.0 <= float(inactive[f"{index}_high"])
    active = [r for r in table if r["key"] == "ligaments.AC.stiffness" and r["metric"] == "peak_force_PC"][0]
    assert float(active["ST_low"]) > 0.0  # AC's stiffness moves PC's peak: its total index is clearly not zero
    # the cases are Saltelli's design mapped through the distributions: row A and row B of base point 0
    cases = rows(tmp_path / "whole" / "cases.csv")
    a, ab1, b = cases[0], cases[1], cases[4]
    assert ab1["ligaments.MC.stiffness"] == b["ligaments.MC.stiffness"]
    assert ab1["ligaments.AC.stiffness"] == a["ligaments.AC.stiffness"]
    timed = rows(tmp_path / "whole" / "sobol_time.csv")
    assert {r["output"] for r in timed} == {"contact_force", "force_AC"}
    assert len(timed) == 2 * sw.sobol.TIME_POINTS * 3


@pytest.mark.parametrize("text, message", [
    ('[sample]\ndesign = "lhs"\nn = 4\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n',
     "sample.design = 'lhs': unknown design"),
    ('[grid]\n"load.peak" = [50.0, 60.0]\n[sample]\ndesign = "sobol"\nn = 4\nseed = 1\n'
     '"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n',
     "a Sobol design varies its sampled keys only"),
    ('[sample]\nn = 4\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n'
     '[sobol]\noutputs = ["force_AC"]\n', "needs [sample] design"),
    ('[sample]\ndesign = "sobol"\nn = 4\nseed = 1\n"friction.mu" = { dist = "uniform", lower = 0.0, upper = 0.01 }\n'
     '[sobol]\noutputs = ["force_XY"]\n', "sobol.outputs = 'force_XY': not a trajectory column"),
])
def test_bad_sobol_specs_are_one_line_naming_the_key(tmp_path, capsys, text, message):
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_knee_first_order_index_matches_a_brute_force_conditional_variance(tmp_path):
    """S1 of MC's stiffness for the peak MC force: Var(E[Y | x]) / Var(Y) by nested sampling (x on a
    grid of 24 quantiles, 24 draws of the other key each), against the Sobol sweep's estimate."""
    dists = {"ligaments.MC.stiffness": (1.0e7, 2.0e7), "ligaments.AC.stiffness": (2.0e7, 4.0e7)}
    text = 'set = { "simulation.t_end" = 0.05 }\nchunk = 200\n[sample]\ndesign = "sobol"\nn = 256\nseed = 5\n' + \
        "".join(f'"{k}" = {{ dist = "uniform", lower = {lo}, upper = {hi} }}\n' for k, (lo, hi) in dists.items())
    (tmp_path / "s.toml").write_text(text)
    result = sw.run_sweep(tmp_path / "s.toml", tmp_path / "o", workers=2, progress=False, plots=False)
    sobol = result.sobol.metrics["peak_force_MC"]
    outer, inner = 24, 24
    rng = np.random.default_rng(0)
    cases = []
    for xi in (np.arange(outer) + 0.5) / outer:
        for u in rng.random(inner):
            cases.append({"ligaments.MC.stiffness": 1.0e7 + xi * 1.0e7, "ligaments.AC.stiffness": 2.0e7 + u * 2.0e7})
    job = sw.ChunkJob(0, kd.load_parameters(None, {"simulation.t_end": 0.05}).data, "generalized-alpha", {}, False,
                      list(enumerate(cases)))
    y = np.array([r["peak_force_MC"] for r in sw.run_chunk(job).rows]).reshape(outer, inner)
    conditional = y.mean(axis=1).var() - y.var(axis=1, ddof=1).mean() / inner  # bias of the inner means removed
    s1_brute = conditional / y.var()
    assert abs(sobol.S1[0] - s1_brute) <= sobol.S1_conf[0] + 0.03
