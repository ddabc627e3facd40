"""The paper's studies on reduced grids, the verdict rules on constructed data, and the report against its CSVs."""

from pathlib import Path

import numpy as np
import pytest

from kneedae import paper as st

T = np.arange(0.0, 0.1 + 5e-4, 1e-3)
ROOT = Path(__file__).resolve().parents[2]


def trace(**columns) -> dict[str, np.ndarray]:
    """A trace on T with every column; unspecified columns are a constant 10 N / 30 deg."""
    out = {c: np.full_like(T, 10.0) for c in st.TRACE_COLUMNS}
    out["t"], out["flexion_deg"] = T.copy(), 30.0 - 100.0 * T
    out.update({k: np.asarray(v, float) for k, v in columns.items()})
    return out


# ------------------------------------------------------------------------------------------ rules C1-C4
def friction(**kw) -> dict[str, float]:
    base = {"friction_complete": 1.0, "mean_contact_low": 300.0, "mean_contact_high": 290.0,
            "peak_contact_low": 400.0, "peak_contact_high": 380.0, "max_abs_friction_low": 2.0,
            "max_abs_friction_high": 5.0, "peak_LC_low": 100.0, "peak_LC_high": 150.0,
            "peak_MC_low": 200.0, "peak_MC_high": 128.0}
    return {**base, **kw}


def test_c1_rule():
    assert st.rule_c1(friction())[0] == st.AGREED
    assert st.rule_c1(friction(mean_contact_high=310.0))[0] == st.NOT_AGREED
    assert st.rule_c1(friction(peak_contact_high=401.0))[0] == st.NOT_AGREED
    assert st.rule_c1(friction(friction_complete=0.0))[0] == st.NOT_TESTABLE


def test_c2_rule():
    assert st.rule_c2(friction())[0] == st.AGREED
    assert st.rule_c2(friction(max_abs_friction_high=30.0))[0] == st.NOT_AGREED


def test_c3_rule():
    assert st.rule_c3(friction())[0] == st.AGREED
    assert st.rule_c3(friction(peak_LC_high=101.0))[0] == st.NOT_AGREED
    assert st.rule_c3(friction(peak_LC_high=180.0))[0] == st.NOT_AGREED


def test_c4_rule():
    assert st.rule_c4(friction())[0] == st.AGREED  # 36% drop
    assert st.rule_c4(friction(peak_MC_high=199.0))[0] == st.NOT_AGREED
    assert st.rule_c4(friction(peak_MC_high=220.0))[0] == st.NOT_AGREED


# ---------------------------------------------------------------------------------------------- rule C5
def paper_like_cruciates():
    """At low mu: up to 0.02 s, down to 0.04 s, then a sharp rise; at high mu: AC linear, PC with an inflection
    at 0.07 s; the high-mu peaks below the low-mu ones."""
    low = np.where(T <= 0.04, 20 + 10 * np.sin(np.pi * T / 0.04), 20 + 5000 * (T - 0.04) ** 2)
    ac_high = 20 + 150 * T
    pc_high = 10 + 5 * np.tanh((T - 0.07) / 0.01)
    return {0.008: trace(force_AC=low, force_PC=low), 0.02: trace(force_AC=ac_high, force_PC=pc_high)}


def test_c5_rule_agrees_on_the_papers_shapes():
    verdict, why = st.rule_c5(st.friction_features(paper_like_cruciates()))
    assert verdict == st.AGREED, why


def test_c5_rule_disagrees_when_the_shapes_are_swapped():
    tr = paper_like_cruciates()
    assert st.rule_c5(st.friction_features({0.008: tr[0.02], 0.02: tr[0.008]}))[0] == st.NOT_AGREED


def test_c5_rule_disagrees_when_high_mu_ac_has_an_inflection():
    tr = paper_like_cruciates()
    tr[0.02]["force_AC"] = 20 + 10 * np.tanh((T - 0.05) / 0.01)
    assert st.rule_c5(st.friction_features(tr))[0] == st.NOT_AGREED


def test_inflections_and_extrema_helpers():
    assert st.inflections(T, T**3) == []  # the inflection of t^3 is at t = 0, the window's edge
    assert abs(st.inflections(T, np.tanh((T - 0.05) / 0.01))[0] - 0.05) < 2e-3
    y = np.sin(2 * np.pi * T / 0.05)
    assert [k for _, k in st.significant_extrema(y, 0.1)] == ["max", "min", "max", "min"]
    assert st.significant_extrema(y + 1e-3 * np.sin(2e3 * T), 0.1)[0][1] == "max"


# ------------------------------------------------------------------------------------------ rules C6-C8
MASSES = st.MASSES
TIMES = st.TIMES


def body_table(contact=None, lc=None, pc=None, mc=None, ac_last=None, pc_last=None):
    """A table (mass, t) -> forces; every callable takes (mass, t)."""
    def u_shape(m, t):
        return 100.0 if t < 0.03 else 100 + (m - 80) ** 2 / 10

    contact, lc, pc = contact or u_shape, lc or u_shape, pc or u_shape
    mc = mc or (lambda m, t: 100 - 1e4 * (t - 0.06) ** 2)
    ac_last = ac_last or (lambda m: 100 - (m - 80) ** 2 / 10)
    pc_last = pc_last or (lambda m: 50 - (m - 80) ** 3 / 1000)
    table = {}
    for m in MASSES:
        for t in TIMES:
            last = abs(t - TIMES[-1]) < 1e-12
            table[(float(m), float(t))] = {
                "flexion_deg": 25.0, "contact_force": contact(m, t), "force_LC": lc(m, t),
                "force_MC": mc(m, t), "force_AC": ac_last(m) if last else 50.0,
                "force_PC": pc_last(m) if last else pc(m, t)}
    return table


def test_c6_rule():
    assert st.rule_c6(st.body_features(body_table(), {}))[0] == st.AGREED
    falling = body_table(contact=lambda m, t: 100.0 if t < 0.03 else 300 - 2 * m)
    assert st.rule_c6(st.body_features(falling, {}))[0] == st.NOT_AGREED
    sloped = body_table(contact=lambda m, t: 100 + 2 * m if t < 0.03 else 100 + (m - 80) ** 2 / 10)
    assert st.rule_c6(st.body_features(sloped, {}))[0] == st.NOT_AGREED
    assert st.rule_c6(st.body_features(body_table(), {}, {50.0: "lift-off"}))[0] == st.NOT_TESTABLE


def test_c7_rule():
    verdict, why = st.rule_c7(st.body_features(body_table(), {}))
    assert verdict == st.AGREED, why
    for bad in (body_table(ac_last=lambda m: 200 - m),                       # AC largest at 50 kg
                body_table(mc=lambda m, t: 100 * t),                          # MC largest at 0.10 s
                body_table(lc=lambda m, t: 300 - 2 * m),                      # LC not the C6 pattern
                body_table(pc_last=lambda m: 50 + (m - 80) ** 2 / 10)):       # PC not mirrored, no inflection
        assert st.rule_c7(st.body_features(bad, {}))[0] == st.NOT_AGREED


def mass_traces(scale, trend):
    """Per mass: every force = scale(m) * trend(m, flexion)."""
    out = {}
    for m in MASSES:
        flex = 30.0 - 100.0 * T
        f = scale(m) * trend(m, flex)
        out[float(m)] = trace(flexion_deg=flex, **{name: f for name in st.FORCES})
    return out


def test_c8_rule():
    table = body_table()
    same = mass_traces(lambda m: m / 70, lambda m, x: 50 + (30 - x) ** 2)
    verdict, why = st.rule_c8(st.body_features(table, same))
    assert verdict == st.AGREED, why
    reversed_trend = mass_traces(lambda m: m / 70, lambda m, x: 50 + (30 - x) ** 2 if m < 90 else 200 - (30 - x) ** 2)
    assert st.rule_c8(st.body_features(table, reversed_trend))[0] == st.NOT_AGREED
    no_change = mass_traces(lambda m: 1.0, lambda m, x: 50 + (30 - x) ** 2)
    assert st.rule_c8(st.body_features(table, no_change))[0] == st.NOT_AGREED


# ---------------------------------------------------------------------- the studies on reduced grids
@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    import kneedae as kd

    out = tmp_path_factory.mktemp("studies") / "figures"
    params = kd.preset()
    paths = st.friction_study(params, out)
    paths += st.body_weight_study(params, out, masses=(60, 70, 100), times=(0.02, 0.04))
    paths += st.sensitivity_study(params, out, factors={"load.peak": (50.0, 70.0)}, methods=(),
                                  masses=(60, 70, 100), times=(0.02, 0.04))
    report = st.write_report(out, out.parent / "REPORT.md", command="pytest tests/analysis/test_studies.py")
    return out, paths, report


@pytest.mark.slow
def test_reduced_studies_write_their_files(reduced):
    out, paths, report = reduced
    for p in paths + [report]:
        assert p.exists() and p.stat().st_size > 0, p
    names = {p.name for p in paths}
    assert {"friction_traces.csv", "body_weight.csv", "body_weight_traces.csv", "sensitivity.csv",
            "friction_fig3_contact_vs_flexion.png", "body_weight_fig6_contact.png", "sensitivity.png"} <= names
    rows = st.read_sensitivity(out / "sensitivity.csv")
    assert [r["factor"] for r in rows] == ["baseline", "load.peak", "load.peak"]
    assert report.read_text().splitlines()[2].startswith("Generated by `pytest tests/analysis/test_studies.py`")


@pytest.mark.slow
def test_reduced_report_verdicts_match_the_csvs(reduced):
    out, _, report = reduced
    written = st.parse_report(report)
    assert set(written) == set(st.CLAIMS)
    assert written == {c: v for c, (v, _) in st.report_verdicts(out).items()}
    assert all(v in (st.AGREED, st.NOT_AGREED, st.NOT_TESTABLE) for v in written.values())


@pytest.mark.slow
def test_friction_verdicts_from_csv_match_the_simulation(reduced):
    import kneedae as kd

    out, _, _ = reduced
    low, high = (kd.simulate(overrides={"friction.mu": mu}) for mu in st.MUS)
    expected = (high["contact_force"].max() < low["contact_force"].max()
                and high["contact_force"].mean() < low["contact_force"].mean())
    assert (st.report_verdicts(out)["C1"][0] == st.AGREED) == expected


def test_the_committed_report_matches_the_csvs_beside_it():
    figures, report = ROOT / "studies" / "figures", ROOT / "studies" / "REPORT.md"
    if not (report.exists() and (figures / "friction_traces.csv").exists()):
        pytest.skip("run python studies/run_studies.py all first")
    assert st.parse_report(report) == {c: v for c, (v, _) in st.report_verdicts(figures).items()}


# ------------------------------------------------------------------ ligaments other than the paper's
def test_a_claim_about_a_missing_ligament_is_not_testable():
    three = ["MC", "LC", "AC"]
    v = st.verdicts(friction(), three)
    assert v["C3"][0] == st.AGREED and v["C4"][0] == st.AGREED
    assert v["C5"] == (st.NOT_TESTABLE, "the parameter set has no PC ligament (the claim is about AC, PC)")
    assert v["C7"][0] == st.NOT_TESTABLE and "no PC ligament" in v["C7"][1]
    assert st.rule_c3({"friction_complete": 1.0})[0] == st.NOT_TESTABLE  # no LC numbers: no KeyError


def test_features_follow_the_traces_ligaments():
    columns = ("t", "flexion_deg", "contact_force", "friction_force", "force_MC", "force_OBL")
    tr = {c: trace()[c] if c in st.TRACE_COLUMNS else np.full_like(T, 5.0) for c in columns}
    f = st.friction_features({0.008: tr, 0.02: tr})
    assert f["peak_OBL_low"] == 5.0 and "peak_OBL_high_window" in f
    assert not any(k.startswith(("peak_LC", "peak_PC", "AC_", "PC_")) for k in f)
    assert st.trace_columns(["MC", "OBL"]) == columns and st.forces(["OBL"]) == ("contact_force", "force_OBL")


@pytest.fixture(scope="module")
def other_ligaments(tmp_path_factory):
    """The paper preset with PC removed and a fifth ligament, OBL, added; friction and reduced body-weight
    studies over 0.1 s, and the report."""
    import kneedae as kd

    data = kd.preset().data
    del data["ligaments"]["PC"]
    data["ligaments"]["OBL"] = {"stiffness": 1e7, "tibia": [0.0, 0.17], "femur": [0.0, 0.015]}
    data["simulation"]["t_end"] = 0.1
    params = kd.Parameters(data)
    out = tmp_path_factory.mktemp("ligaments") / "figures"
    paths = st.friction_study(params, out)
    paths += st.body_weight_study(params, out, masses=(60, 70, 100), times=(0.02, 0.04))
    report = st.write_report(out, out.parent / "REPORT.md", command="pytest")
    return out, paths, report


@pytest.mark.slow
def test_studies_write_the_parameter_sets_ligaments(other_ligaments):
    out, paths, _ = other_ligaments
    header = ["status", "t", "flexion_deg", "contact_force", "friction_force",
              "force_MC", "force_LC", "force_AC", "force_OBL"]
    assert (out / "friction_traces.csv").read_text().splitlines()[0].split(",") == ["mu"] + header
    assert (out / "body_weight_traces.csv").read_text().splitlines()[0].split(",") == ["mass"] + header
    assert (out / "body_weight.csv").read_text().splitlines()[0] == \
        "mass,t,status,flexion_deg,contact_force,force_MC,force_LC,force_AC,force_OBL"
    names = {p.name for p in paths}
    assert {"body_weight_OBL.png", "body_weight_fig8_MC.png"} <= names and "body_weight_fig10_PC.png" not in names
    traces, errors = st.read_long_csv(out / "friction_traces.csv")
    assert set(traces) == set(st.MUS) and not any(errors.values())
    assert len(traces[0.02]["force_OBL"]) == len(traces[0.02]["t"]) > 100


@pytest.mark.slow
def test_claims_on_the_paper_ligaments_left_are_decided(other_ligaments):
    out, _, report = other_ligaments
    v = st.report_verdicts(out)
    assert v["C3"][0] in (st.AGREED, st.NOT_AGREED) and v["C4"][0] in (st.AGREED, st.NOT_AGREED), v
    for claim in ("C5", "C7"):
        assert v[claim][0] == st.NOT_TESTABLE and "no PC ligament" in v[claim][1]
    assert "OBL: peak spread" in v["C8"][1] and "PC:" not in v["C8"][1]
    assert st.parse_report(report) == {c: verdict for c, (verdict, _) in v.items()}
    c7 = report.read_text().split("## C7")[1].split("## C8")[0]
    assert "body_weight_fig9_AC.png" in c7 and "fig10_PC" not in c7


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_run_that_stops_short_is_recorded_not_raised(tmp_path):
    import kneedae as kd

    params = kd.preset().updated({"load.direction": [0.0, 1.0], "load.peak": 1000.0})  # the bones separate
    st.friction_study(params, tmp_path, mus=(0.008,))
    traces, errors = st.read_long_csv(tmp_path / "friction_traces.csv")
    sol = kd.simulate(params, method="newmark", on_failure="return")  # the studies' method
    assert errors[0.008] == "failed: " + sol.termination.message and "lift-off" in errors[0.008]
    assert len(traces[0.008]["t"]) == len(sol.t) > 0
    assert st.rule_c1(st.friction_features(traces, errors))[0] == st.NOT_TESTABLE


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_figures_leave_the_matplotlib_backend_alone(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys, matplotlib; matplotlib.use('svg'); import numpy as np; from pathlib import Path\n"
        "from kneedae.paper.figures import plot_friction_contact\n"
        "t = np.linspace(0, 0.1, 11); tr = dict(t=t, flexion_deg=30 - t, contact_force=t, friction_force=t)\n"
        f"plot_friction_contact({{0.008: tr}}, Path({str(tmp_path / 'f.png')!r}))\n"
        "assert matplotlib.get_backend() == 'svg' and 'matplotlib.pyplot' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


def test_run_study_names(tmp_path):
    with pytest.raises(ValueError, match="unknown study"):
        st.run_study("nope", None, tmp_path)
    assert st.STUDIES == ("friction", "body-weight", "sensitivity", "report")


def test_progress_meter_redraws_on_a_terminal_and_writes_one_line_otherwise():
    import io

    from kneedae.progress import Progress

    buf = io.StringIO()
    with Progress(2, "x", width=4, stream=buf, interactive=True, interval=0.0) as bar:
        bar.advance()
        bar.advance()
    text = buf.getvalue()
    assert text.count("\r") >= 3 and "x [####] 2/2 runs" in text and text.endswith("\n")
    buf = io.StringIO()
    with Progress(2, "x", width=4, stream=buf, interactive=False) as bar:
        bar.advance()
        assert buf.getvalue() == ""
        bar.advance()
    assert "\r" not in buf.getvalue() and buf.getvalue().count("\n") == 1
    assert buf.getvalue().startswith("x [####] 2/2 runs") and buf.getvalue().endswith("\n")


def test_no_module_of_kneedae_selects_a_backend_or_draws_through_pyplot():
    """Every figure is a Figure of its own, saved directly (test_figures_leave_the_matplotlib_backend_alone runs
    one): no module calls matplotlib.use or imports pyplot, which would change a notebook's backend."""
    banned = ("matplotlib.use(", "import matplotlib.pyplot", "from matplotlib import pyplot")
    found = [f"{path.relative_to(ROOT)}:{n}" for path in sorted((ROOT / "kneedae").rglob("*.py"))
             for n, line in enumerate(path.read_text().splitlines(), start=1) if any(b in line for b in banned)]
    assert not found, found
