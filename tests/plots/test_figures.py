"""The figures: what each draws (artists, data, labels with units, titles), their text sizes, formats and
atomic writing."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.text import Text

import kneedae as kd
from kneedae.paper.figures import plot_friction_contact, plot_vs_flexion
from kneedae.plots import (
    plot_contact_vs_flexion,
    plot_ligament_forces,
    plot_motion,
    plot_work_precision,
    save_plots,
)
from kneedae.plots.series import ARROWS
from kneedae.style import (
    METHOD_COLOURS,
    MIN_FONT_PT,
    PALETTE,
    describe_differences,
    differences,
    figure_path,
    save_figure,
)


def texts(fig: Figure) -> list[Text]:
    """Every visible, non-empty text of a figure."""
    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


def assert_readable(fig: Figure) -> None:
    small = [(t.get_text(), t.get_fontsize()) for t in texts(fig) if t.get_fontsize() < MIN_FONT_PT]
    assert not small, small


def test_what_differs_from_the_preset(paper):
    assert describe_differences(paper) == "paper preset"
    changed = paper.updated({"friction.mu": 0.02, "body.mass": 90.0})
    assert describe_differences(changed) == "body mass = 90 kg, mu = 0.02"  # in file order, with units
    many = changed.updated({"load.peak": 80.0, "gravity.vector": [0.0, -9.81], "ligaments.MC.stiffness": 2e7})
    assert describe_differences(many) == ("body mass = 90 kg, load peak = 80 N, mu = 0.02; also changed: gravity, "
                                          "ligaments.MC.stiffness")  # no changed key hidden
    assert describe_differences(many, limit=5).endswith(
        "gravity = [0, -9.81] m/s^2, ligaments.MC.stiffness = 2e+07 N/m^2")
    added = paper.updated({"ligaments.OBL.stiffness": 1e7, "ligaments.OBL.tibia": [0.0, 0.17],
                           "ligaments.OBL.femur": [0.0, 0.015]})
    # (its law is the default, written out when the set is checked)
    assert sorted(k for k, _ in differences(added)) == ["ligaments.OBL.femur", "ligaments.OBL.law",
                                                        "ligaments.OBL.stiffness", "ligaments.OBL.tibia"]
    assert describe_differences(added) == "ligament OBL added"
    data = paper.data
    del data["ligaments"]["PC"]
    assert describe_differences(kd.Parameters(data)) == "ligament PC removed"


def test_motion_figure(default_run):
    sol = default_run
    fig = plot_motion(sol)
    top, bottom, load = fig.axes
    assert top.get_ylabel() == "flexion angle (deg)" and bottom.get_ylabel() == "contact point abscissa (mm)"
    assert load.get_ylabel() == "external load (N)" and load.get_xlabel() == "time (s)"
    (applied,) = load.get_lines()  # the load applied, |F| against time: the pulse's peak is the preset's 60 N
    np.testing.assert_array_equal(applied.get_ydata(), sol["load"])
    assert max(applied.get_ydata()) == pytest.approx(60.0, rel=1e-3)
    assert [t.get_text() for t in load.get_legend().get_texts()] == [
        "|F| at the centre of mass: engin pulse along [-1, 0], peak 60 N"]
    assert top.get_title() == "generalized-alpha; paper preset"
    (flexion,) = top.get_lines()
    np.testing.assert_array_equal(flexion.get_ydata(), sol["flexion_deg"])
    xc, xct = bottom.get_lines()
    np.testing.assert_allclose(xc.get_ydata(), sol["xc"] * 1e3)
    assert [t.get_text() for t in bottom.get_legend().get_texts()] == [
        "xc, on the femur (fixed frame)", "xc', on the tibia (tibial frame)"]
    assert_readable(fig)


def test_ligament_forces_figure_names_each_ligament_in_the_palette(default_run):
    fig = plot_ligament_forces(default_run)
    (ax,) = fig.axes
    lines = ax.get_lines()
    assert [line.get_label() for line in lines] == ["MC", "LC", "AC", "PC"]
    assert [line.get_color().upper() for line in lines] == list(PALETTE[:4])
    np.testing.assert_array_equal(lines[3].get_ydata(), default_run["force_PC"])
    assert ax.get_ylabel() == "ligament force (N)" and ax.get_xlabel() == "time (s)"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["MC", "LC", "AC", "PC"]


def test_contact_against_flexion_shows_the_direction_of_time(default_run):
    sol = default_run.truncated(1201)
    fig = plot_contact_vs_flexion(sol)
    top, bottom, bar = fig.axes
    assert top.get_ylabel() == "contact force (N)" and bottom.get_ylabel() == "friction force along t (N)"
    assert bottom.get_xlabel() == "flexion angle (deg)" and bar.get_ylabel() == "time (s)"
    for ax, column in ((top, "contact_force"), (bottom, "friction_force")):
        (curve,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        segments = curve.get_segments()
        assert len(segments) == len(sol.t) - 1
        np.testing.assert_allclose(segments[0][0], (sol["flexion_deg"][0], sol[column][0]))
        np.testing.assert_allclose(segments[-1][1], (sol["flexion_deg"][-1], sol[column][-1]))
        np.testing.assert_allclose(curve.get_array(), 0.5 * (sol.t[1:] + sol.t[:-1]))  # coloured by time
        arrows = [a for a in ax.texts if a.arrow_patch is not None]
        assert len(arrows) == ARROWS
        # Each arrow points the way time runs: from an earlier sample to a later one on the curve.
        start, end = np.array(arrows[0].xyann), np.array(arrows[0].xy)
        i = int(np.argmin(np.hypot(*(np.column_stack([sol["flexion_deg"], sol[column]]) - start).T)))
        j = int(np.argmin(np.hypot(*(np.column_stack([sol["flexion_deg"], sol[column]]) - end).T)))
        assert j > i
    assert [t.get_text() for t in top.get_legend().get_texts()] == ["coloured by time (colour bar)",
                                                                    "direction of time"]
    assert_readable(fig)


def test_titles_say_what_differs(paper):
    sol = kd.simulate(paper.updated({"friction.mu": 0.02, "body.mass": 90.0, "simulation.t_end": 0.01}))
    title = plot_ligament_forces(sol).axes[0].get_title()
    assert title == "generalized-alpha; body mass = 90 kg, mu = 0.02, t_end = 0.01 s"


def test_a_tabulated_load_is_titled_by_its_rows(paper):
    table = paper.updated({"load.shape": "table", "load.table": [[0.0, 0.0, 0.0], [0.05, -90.0, 0.0], [0.1, 0.0, 0.0]]})
    assert describe_differences(table) == "tabulated load of 3 rows"  # not "digitised points", nor the unused peak
    (legend,) = plot_motion(kd.simulate(table, t_end=0.01)).axes[2].get_legend().get_texts()
    assert legend.get_text() == "|F| at the centre of mass: table of 3 rows, largest at t = 0.05 s, peak 90 N"


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_stopped_runs_title_says_where_it_stopped_and_fits_the_figure(paper):
    many = {"friction.mu": 0.02, "body.mass": 90.0, "initial.flexion_deg": 25.0, "load.peak": 3000.0}
    sol = kd.simulate(paper.updated(many), on_failure="return")
    for draw in (plot_motion, plot_ligament_forces, plot_contact_vs_flexion):
        fig = draw(sol)
        title = fig.axes[0].title
        assert title.get_text().replace("\n", " ") == (
            f"[STOPPED at t = {sol.termination.time:.4g} s: domain] generalized-alpha; body mass = 90 kg, "
            "load peak = 3000 N, mu = 0.02; also changed: initial flexion")
        assert "\n" in title.get_text() and "90\nkg" not in title.get_text()
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        box = title.get_window_extent(canvas.get_renderer())
        assert 0 <= box.x0 and box.x1 <= fig.bbox.width, (draw.__name__, box)  # inside the figure, not cut


def test_a_format_changes_the_suffix_only(tmp_path):
    assert figure_path(tmp_path / "motion.png", "svg") == tmp_path / "motion.svg"
    assert figure_path(tmp_path / "motion.png") == tmp_path / "motion.png"
    with pytest.raises(kd.OptionError, match="format 'jpg': unknown; choose one of png, svg, pdf"):
        figure_path(tmp_path / "motion.png", "jpg")


@pytest.mark.slow
def test_vector_formats_keep_the_names(default_run, tmp_path):
    sol = default_run.truncated(101)
    paths = save_plots(sol, tmp_path, "svg")
    assert [p.name for p in paths] == ["motion.svg", "ligament_forces.svg", "contact_vs_flexion.svg"]
    assert all(b"<svg" in p.read_bytes()[:400] for p in paths)
    pdf = save_figure(plot_motion(sol), tmp_path / "motion.png", "pdf")
    assert pdf.name == "motion.pdf" and pdf.read_bytes()[:4] == b"%PDF"
    with pytest.raises(kd.OptionError, match="format 'jpg'"):
        save_figure(plot_motion(sol), tmp_path / "motion.png", "jpg")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["contact_vs_flexion.svg", "ligament_forces.svg",
                                                         "motion.pdf", "motion.svg"]


def test_a_failed_write_leaves_no_file(tmp_path, monkeypatch):
    fig = Figure()
    fig.subplots().plot([0, 1])

    def broken(handle, **kwargs):
        handle.write(b"half a figure")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fig, "savefig", broken)
    with pytest.raises(OSError):
        save_figure(fig, tmp_path / "motion.png")
    assert list(tmp_path.iterdir()) == []


def _rows():
    rows = []
    for method, label, values in (("newmark", "newmark", (2e-4, 1e-4)), ("idas", "idas", (1e-6, 1e-8))):
        for k, value in enumerate(values):
            rows.append({"method": method, "label": label, "value": value, "wall_s": 0.004 * (k + 1),
                         "max_flexion_error_deg": 1e-4 / 4**k, "max_contact_force_error_N": 1e-2 / 4**k,
                         "max_ligament_force_error_N": 1e-2 / 3**k})
    return rows


def test_work_precision_figure(paper):
    fig = plot_work_precision(_rows(), params=paper.updated({"friction.mu": 0.02}))
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == ["max flexion error (deg)", "max contact force error (N)",
                                                "max ligament force error (N)"]
    assert [ax.get_xlabel() for ax in axes] == ["", "wall time of one run (s)", ""]
    assert all(len(ax.get_lines()) == 2 for ax in axes)
    assert fig.get_suptitle() == "Work-precision over 0.2 s, mu = 0.02; errors against IDAS at rtol 1e-12"
    (legend,) = fig.legends
    assert legend.get_title().get_text() == ("along each line, coarse to fine: h = 0.0002, 0.0001 s; "
                                             "idas rtol = 1e-06, 1e-08")
    assert [t.get_text() for t in legend.get_texts()] == ["newmark", "idas"]
    assert_readable(fig)


@pytest.mark.slow
def test_study_figures(default_run, tmp_path, paper):
    sol = default_run
    trace = {c: sol[c] for c in ["t", "flexion_deg", "contact_force", "friction_force", "force_MC", "force_PC"]}
    traces = {0.008: trace, 0.02: trace}
    fig3 = plot_friction_contact(traces, tmp_path / "fig3.png", paper, "svg")
    assert (tmp_path / "fig3.svg").exists() and not (tmp_path / "fig3.png").exists() and fig3.axes
    masses = {50.0: trace, 70.0: trace}
    plot_vs_flexion(masses, ["contact_force", "force_MC", "force_PC", "force_MC"], tmp_path / "v.png")
    assert (tmp_path / "v.png").exists() and not (tmp_path / "v.svg").exists()


def test_study_figure_grid_has_shared_labels_and_no_small_text(default_run, paper):
    import kneedae.paper.figures as figures

    sol = default_run
    trace = {c: sol[c] for c in ["t", "flexion_deg", "contact_force", "friction_force"] + [
        f"force_{m}" for m in sol.ligaments]}
    names = ["contact_force"] + [f"force_{m}" for m in sol.ligaments]
    grid = figures.plot_vs_flexion({50.0: trace, 90.0: trace}, names, None, paper.updated({"friction.mu": 0.02}))
    fig3 = figures.plot_friction_contact({0.008: trace, 0.02: trace}, None, paper)
    panels = [ax for ax in grid.axes if ax.get_visible() and ax.axison]
    assert [ax.get_title() for ax in panels] == ["contact force", "MC force", "LC force", "AC force", "PC force"]
    assert grid._supxlabel.get_text() == "flexion angle (deg)" and grid._supylabel.get_text() == "force (N)"
    assert grid.get_suptitle() == "Forces against flexion for t <= 0.1 s, by body mass (mu = 0.02)"
    legend = [ax for ax in grid.axes if not ax.axison][0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["50 kg", "90 kg", "direction of time"]
    top, bottom = fig3.axes
    assert top.get_title() == "Fig. 3: contact and friction force against flexion (paper preset)"
    assert len([a for a in top.texts if a.arrow_patch is not None]) == 8  # 4 arrows per friction coefficient
    for fig in (grid, fig3):
        assert_readable(fig)


def test_fit_figure_labels_its_columns_with_units(default_run, paper):
    from types import SimpleNamespace

    from kneedae.plots import plot_fit

    sol, columns = default_run, ["force_MC", "flexion_deg"]
    t = sol.t[::100]
    values = np.column_stack([sol[c][::100] for c in columns])
    targets = SimpleNamespace(columns=columns, t=t, values=values, std=np.full(values.shape, np.nan))
    result = SimpleNamespace(targets=targets, start_solution=sol, solution=sol, fitted=values + 0.5,
                             residual_rms={"force_MC": 0.5, "flexion_deg": 0.5}, keys=["ligaments.MC.stiffness"],
                             status=kd.Status.CONVERGED, stopped_by=None, settings={},
                             start_params=paper.updated({"friction.mu": 0.02}))
    fig = plot_fit(result)
    top = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert [ax.get_ylabel() for ax in top] == ["MC force (N)", "flexion angle (deg)"]
    bottom = [ax for ax in fig.axes if ax.get_legend() is None]
    assert [ax.get_ylabel() for ax in bottom] == ["fitted - target (N)", "fitted - target (deg)"]
    assert [ax.get_title() for ax in bottom] == ["residual RMS 0.5 N", "residual RMS 0.5 deg"]
    assert fig._supxlabel.get_text() == "time (s)"
    assert fig.get_suptitle() == "fit of ligaments.MC.stiffness (converged); start: mu = 0.02"
    assert [t.get_text() for t in top[0].get_legend().get_texts()] == ["targets", "start", "fitted (generalized-alpha)"]
    np.testing.assert_allclose(bottom[0].get_lines()[0].get_ydata(), 0.5)
    assert_readable(fig)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_command_line_and_a_run_need_no_matplotlib():
    import subprocess
    import sys

    code = ("import sys, kneedae, kneedae.cli; kneedae.cli.build_parser(); "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_every_run_figure_draws_into_the_callers_axes_and_returns_their_figure(default_run):
    for draw, count in ((plot_motion, 3), (plot_ligament_forces, 1), (plot_contact_vs_flexion, 2)):
        mine = Figure()
        axes = mine.subplots(1, count) if count > 1 else mine.subplots()
        assert draw(default_run, ax=axes) is mine
        assert all(ax.lines or ax.collections for ax in np.atleast_1d(axes))
    with pytest.raises(kd.OptionError, match="this figure draws into 3 axes, got 1"):
        plot_motion(default_run, ax=Figure().subplots())


def test_one_colour_per_method_in_every_figure():
    rows = [{"label": f"{m} h={h}", "method": m, "value": h, "wall_s": 0.1 * k + 0.01,
             "max_flexion_error_deg": 1e-3 / (k + 1), "max_contact_force_error_N": 1e-2 / (k + 1),
             "max_ligament_force_error_N": 1e-2 / (k + 1)}
            for m in ("idas", "newmark", "generalized-alpha") for k, h in enumerate((2e-4, 1e-4))]
    first = plot_work_precision(rows)
    again = plot_work_precision(list(reversed(rows)))  # another order of the methods: the same colours
    for fig in (first, again):
        for line in fig.axes[0].lines:
            assert line.get_color() == METHOD_COLOURS[line.get_label().split()[0]]
    assert len(set(METHOD_COLOURS.values())) == len(METHOD_COLOURS)


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_sobol_figure_labels_its_indices_and_the_posterior_figures_their_units(paper):
    from kneedae.fitting.posterior import Posterior
    from kneedae.plots.uncertainty import plot_posterior_corner, plot_posterior_trace, plot_sobol
    from kneedae.sweep.sobol import Indices, SobolResult

    half = np.array([0.5, 0.3])
    indices = Indices(half, 0.1 * half, half, 0.1 * half, 64)
    result = SobolResult(["friction.mu", "body.mass"], {"peak_contact_force": indices, "min_flexion_deg": indices,
                                                        "t_peak_contact_force": indices}, np.array([]), {})
    axes = [a for a in plot_sobol(result).axes if a.get_visible()]
    assert [a.get_title() for a in axes] == ["peak contact force (N)", "minimum flexion angle (deg)"]
    assert {a.get_ylabel() for a in axes} == {"Sobol index (share of the variance)"}

    keys = ["ligaments.MC.stiffness", "friction.mu", "body.mass"]
    chain = np.random.default_rng(0).normal(1.0, 0.1, (40, 8, 3))
    stats = {k: {"median": 1.0, "ci95": [0.8, 1.2], "r_hat": 1.0, "ess": 500.0} for k in keys}
    posterior = Posterior(keys, chain, np.zeros((40, 8)), 10, np.ones(3), stats)
    corner = plot_posterior_corner(posterior)
    bottom = [a.get_xlabel() for a in corner.axes if a.get_visible() and a.get_xlabel()]
    left = [a.get_ylabel() for a in corner.axes if a.get_visible() and a.get_ylabel()]
    assert bottom == ["ligaments.MC.stiffness (N/m^2)", "friction.mu", "body.mass (kg)"]
    assert left == ["friction.mu", "body.mass (kg)"]
    blankevoort = plot_posterior_corner(posterior, params=kd.preset("blankevoort"))
    assert blankevoort.axes[6].get_xlabel() == "ligaments.MC.stiffness (N per unit strain)"
    trace = plot_posterior_trace(posterior)
    assert [a.get_ylabel() for a in trace.axes] == ["value (N/m^2)", "value", "value (kg)"]
    two = plot_posterior_corner(Posterior(keys[:2], chain[..., :2], np.zeros((40, 8)), 10, np.ones(2), stats))
    canvas = FigureCanvasAgg(two)
    canvas.draw()
    box = two._suptitle.get_window_extent(canvas.get_renderer())
    assert 0 <= box.x0 and box.x1 <= two.bbox.width  # wrapped to the figure's width, not cut at its edges
    assert_readable(corner)


def test_a_solution_draws_its_standard_figures(default_run, tmp_path):
    fig = default_run.plot()
    assert [ax.get_ylabel() for ax in fig.axes] == ["flexion angle (deg)", "contact point abscissa (mm)",
                                                    "external load (N)"]
    assert default_run.plot("ligament_forces", tmp_path / "forces.png", "svg").axes[0].get_ylabel() == \
        "ligament force (N)"
    assert (tmp_path / "forces.svg").read_text().lstrip().startswith("<?xml")
    mine = Figure()
    assert default_run.plot("contact_vs_flexion", ax=mine.subplots(2, 1)) is mine
    with pytest.raises(kd.OptionError, match="figure 'motions': unknown; choose one of motion, ligament_forces"):
        default_run.plot("motions")
