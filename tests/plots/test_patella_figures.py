"""The figures of a set with the patella (docs/model.md#the-patella): ``kneedae show`` and the animation draw the
trochlea, the patella, its tendon, the quadriceps' line and the patellofemoral contact where the model puts them;
``kneedae simulate`` writes ``patella.png`` with the Solution's columns; the paper's figures keep their own."""

import itertools
from importlib import resources

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.text import Text

import kneedae as kd
from kneedae.cli import main
from kneedae.plots import plot_patella, save_plots
from kneedae.plots.animation import KneeAnimation, load_recording
from kneedae.plots.geometry import COLOURS, QUADRICEPS_SHOWN, pose_summary
from kneedae.style import MIN_FONT_PT

POLY = np.polynomial.polynomial


def _rotate(angle, point):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]]) @ np.asarray(point, float)


@pytest.fixture(scope="module")
def patella():
    return kd.preset("patella")


@pytest.fixture(scope="module")
def start(patella):
    model = kd.get_model(patella)
    return model, model.initial_state(patella), model.parameter_vector(patella)


@pytest.fixture(scope="module")
def run(patella):
    return kd.simulate(patella, t_end=0.02)


@pytest.fixture(scope="module")
def geometry(patella):
    fig = kd.plot_geometry(patella)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return fig, canvas.get_renderer()


def _lines(ax, colour, points=None):
    return [ln for ln in ax.get_lines()
            if ln.get_color() == colour and (points is None or len(ln.get_xdata()) == points)]


def test_the_model_gives_the_patella_s_points(patella, start):
    """``patella_points`` against the geometry restated from the parameters (docs/model.md#the-patella)."""
    model, state, p = start
    q, s = state.q, state.s
    trochlea, surface, normal, pole, tuberosity, insertion, origin = (np.array(x) for x in
                                                                      model.patella_points(q, s, p))
    ut, up = s[2], s[3]
    expected = np.array(patella["patella.trochlea_origin"]) + _rotate(
        patella["patella.trochlea_angle"], [ut, POLY.polyval(ut, patella["patella.trochlea"])])
    np.testing.assert_allclose(trochlea.ravel(), expected, atol=1e-15)
    on_patella = np.array(patella["patella.surface_origin"]) + _rotate(
        patella["patella.surface_angle"], [up, POLY.polyval(up, patella["patella.surface"])])
    np.testing.assert_allclose(surface.ravel(), q[3:5] + _rotate(q[5], on_patella), atol=1e-15)
    np.testing.assert_allclose(surface.ravel(), trochlea.ravel(), atol=1e-12)  # the contact holds
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    np.testing.assert_allclose(pole.ravel(), q[3:5] + _rotate(q[5], patella["patella.tendon_patella"]), atol=1e-15)
    np.testing.assert_allclose(tuberosity.ravel(), q[:2] + _rotate(q[2], patella["patella.tendon_tibia"]), atol=1e-15)
    assert np.linalg.norm(pole - tuberosity) == pytest.approx(patella["patella.tendon_length"], rel=1e-12)
    np.testing.assert_allclose(insertion.ravel(), q[3:5] + _rotate(q[5], patella["muscles.quadriceps.insertion"]),
                               atol=1e-15)
    np.testing.assert_allclose(origin.ravel(), patella["muscles.quadriceps.origin"])


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_show_draws_the_patella_where_the_model_puts_it(patella, start, geometry):
    fig, _ = geometry
    leg, joint = fig.axes
    model, state, p = start
    q, s = state.q, state.s
    _, _, normal, pole, tuberosity, insertion, origin = (np.array(x).ravel() for x in model.patella_points(q, s, p))
    # The tendon, from the patella's pole to the tibial tuberosity, in both panels.
    for ax in (leg, joint):
        (tendon,) = [ln for ln in _lines(ax, COLOURS["tendon"], 2) if ln.get_linestyle() == "-"]
        np.testing.assert_allclose(np.column_stack(tendon.get_data()), [pole, tuberosity], atol=1e-15)
    # The trochlea over its domain (fixed frame), restated here.
    (trochlea,) = [ln for ln in _lines(joint, COLOURS["trochlea"]) if ln.get_linestyle() != "-"]
    x, y = trochlea.get_data()
    u = np.linspace(*patella["patella.trochlea_domain"], len(x))
    expected = np.array(patella["patella.trochlea_origin"])[:, None] + _rotate(
        patella["patella.trochlea_angle"], np.vstack([u, POLY.polyval(u, patella["patella.trochlea"])]))
    np.testing.assert_allclose(np.vstack([x, y]), expected, atol=1e-15)
    # The patella's profile over its domain at its pose, and its outline through the profile, pole and insertion.
    (surface,) = _lines(joint, COLOURS["patella"])
    x, y = surface.get_data()
    u = np.linspace(*patella["patella.surface_domain"], len(x))
    local = np.array(patella["patella.surface_origin"])[:, None] + _rotate(
        patella["patella.surface_angle"], np.vstack([u, POLY.polyval(u, patella["patella.surface"])]))
    np.testing.assert_allclose(np.vstack([x, y]), q[3:5, None] + _rotate(q[5], local), atol=1e-15)
    (outline,) = [patch for patch in joint.patches if patch.get_edgecolor() == to_rgba(COLOURS["patella"])]
    corners = outline.get_xy()
    np.testing.assert_allclose(corners[: len(x)], np.column_stack([x, y]), atol=1e-15)
    np.testing.assert_allclose(corners[len(x): len(x) + 2], [insertion, pole], atol=1e-15)  # proximal, then distal
    # The quadriceps: in the leg its whole line to its femoral point, in the joint its first QUADRICEPS_SHOWN m.
    (muscle,) = _lines(leg, COLOURS["muscle"], 2)
    np.testing.assert_allclose(np.column_stack(muscle.get_data()), [insertion, origin], atol=1e-15)
    arrows = [a for a in joint.texts if a.arrow_patch is not None and np.allclose(a.xyann, insertion)]
    (arrow,) = arrows
    direction = (origin - insertion) / np.linalg.norm(origin - insertion)
    np.testing.assert_allclose(arrow.xy, insertion + QUADRICEPS_SHOWN * direction, atol=1e-15)
    # The patellofemoral contact on both profiles, with the trochlea's normal from it.
    y0 = dict(zip(model.output_names, state.y))
    point = [y0["pf_contact_x"], y0["pf_contact_y"]]
    dots = [ln for ln in joint.get_lines() if ln.get_marker() == "o" and ln.get_color() == COLOURS["contact"]]
    assert any(np.allclose(np.ravel(d.get_data()), point, atol=1e-15) for d in dots)
    normals = [a for a in joint.texts if a.arrow_patch is not None and np.allclose(a.xyann, point)]
    (pf_normal,) = normals
    np.testing.assert_allclose(pf_normal.xy, point + 0.014 * normal, atol=1e-15)


def test_show_of_the_patella_is_labelled_readable_and_to_scale(patella, geometry):
    fig, renderer = geometry
    leg, joint = fig.axes
    assert fig.get_suptitle() == "Knee model at its initial pose, to scale (patella preset)"
    assert joint.get_title() == "the joint: profiles, ligaments, contacts, the patella and its tendon"
    assert leg.get_title() == "the leg: frames, load, gravity, muscles and the patella"
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for label in ("trochlear profile (fixed)", "patellar profile", "patella: profile, pole, insertion",
                  "patellar tendon, pole to tuberosity", "muscle on the patella, its line",
                  "contact point, femur / trochlea", "contact point, tibia / patella"):
        assert label in labels
    texts = {t.get_text() for t in joint.texts}
    assert {"patellar tendon", "n", "t"} <= texts and any(t.startswith("patellofemoral contact") for t in texts)
    assert sorted(t for t in texts if t in patella.ligament_names) == sorted(patella.ligament_names)
    for ax in fig.axes:
        assert ax.get_aspect() == 1.0  # to scale
        boxes = [(t.get_text(), Text.get_window_extent(t, renderer)) for t in ax.texts if t.get_text().strip()]
        for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2):
            assert not box_a.overlaps(box_b), (a, b)
    legend_box = fig.legends[0].get_window_extent(renderer)
    assert 0 <= legend_box.x0 and legend_box.x1 <= fig.bbox.width  # the longer legend fits the figure
    assert min(t.get_fontsize() for t in fig.findobj(Text) if t.get_text().strip()) >= MIN_FONT_PT


def test_show_prints_the_patella_s_pose(patella, start):
    model, state, _ = start
    lines = pose_summary(patella)
    assert len(lines) == 4 and lines[2].startswith("patella: xp = ")
    y = dict(zip(model.output_names, state.y))
    assert f"contact force {y['pf_contact_force']:.2f} N, tendon force {y['tendon_force']:.2f} N" in lines[2]


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_show_draws_the_patella_at_later_times_too(patella, run):
    fig = kd.plot_geometry(patella, sol=run, times=(0.02,))
    joint = fig.axes[1]
    model, p = kd.get_model(patella), kd.get_model(patella).parameter_vector(patella)
    dashed = [ln for ln in _lines(joint, COLOURS["patella"]) if ln.get_linestyle() == "--"]
    (later,) = dashed
    i = len(run.t) - 1
    surface = np.array(model.patella_points(run.q[i], run.s[i], p)[1]).ravel()  # the contact point on the patella
    x, y = later.get_data()
    # the contact point lies on the dashed profile, drawn at the pose of t = 0.02 s
    assert np.min(np.hypot(x - surface[0], y - surface[1])) < 0.5 * np.max(np.hypot(np.diff(x), np.diff(y)))
    assert "patellar profile, t = 0.020 s" in [t.get_text() for t in fig.legends[0].get_texts()]


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_animation_moves_the_patella_with_the_run(run, tmp_path):
    run.save(tmp_path)
    rec = load_recording(tmp_path)
    anim = KneeAnimation(rec, fps=25, speed=0.05)
    model = kd.get_model(rec.params)
    p = model.parameter_vector(rec.params)
    assert anim.frames == 11
    for k in (0, anim.frames - 1):
        anim.update(k)
        row = int(anim.rows[k])
        q, s = run.q[row], run.s[row]
        trochlea, surface, normal, pole, tuberosity, insertion, _ = (
            np.array(x).ravel() for x in model.patella_points(q, s, p))
        np.testing.assert_allclose(np.column_stack(anim.tendon_line.get_data()), [pole, tuberosity], atol=1e-12)
        np.testing.assert_allclose(np.ravel(anim.trochlea_point.get_data()), trochlea, atol=1e-12)
        np.testing.assert_allclose(np.ravel(anim.patella_point.get_data()), surface, atol=1e-12)
        np.testing.assert_allclose(anim.quadriceps_lines[0].get_data()[0][0], insertion[0], atol=1e-12)
        force = run["pf_contact_force"][row]
        np.testing.assert_allclose([anim.pf_arrow.U[0], anim.pf_arrow.V[0]], force * normal, rtol=1e-9)
        assert anim.pf_arrow.scale == anim.arrow.scale  # the two contact forces on one scale
        assert f"Np = {force:.1f} N" in anim.clock.get_text()
    assert anim.figure.get_suptitle() == "generalized-alpha; patella preset"
    FigureCanvasAgg(anim.figure).draw()
    assert min(t.get_fontsize() for t in anim.figure.findobj(Text) if t.get_text().strip()) >= MIN_FONT_PT


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_the_patella_figure_holds_the_solution_s_columns(run):
    fig = plot_patella(run)
    forces, ratio, angle, arm = fig.axes
    assert [ln.get_label() for ln in forces.get_lines()] == [
        "patellofemoral contact force Np", "patellar tendon force Ft", "quadriceps force (the muscles on the patella)"]
    for line, column in zip(forces.get_lines(), ("pf_contact_force", "tendon_force", "quadriceps_force")):
        np.testing.assert_array_equal(line.get_xdata(), run.t)
        np.testing.assert_array_equal(line.get_ydata(), run[column])
    assert forces.get_xlabel() == "time (s)" and forces.get_ylabel() == "force (N)"
    for ax, column, label in ((ratio, "tendon_ratio", "tendon / quadriceps force"),
                              (angle, "tendon_angle_deg", "patellar tendon angle (deg)"),
                              (arm, "moment_arm_mm", "tendon moment arm (mm)")):
        (line,) = ax.get_lines()
        np.testing.assert_array_equal(line.get_xdata(), run["flexion_deg"])
        np.testing.assert_array_equal(line.get_ydata(), run[column])
        assert ax.get_xlabel() == "flexion angle (deg)" and ax.get_ylabel() == label
        assert "direction of time" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert fig.get_suptitle() == "the patella: generalized-alpha; patella preset"
    assert run.plot("patella").axes[0].get_lines()[0].get_ydata()[0] == run["pf_contact_force"][0]
    FigureCanvasAgg(fig).draw()
    assert min(t.get_fontsize() for t in fig.findobj(Text) if t.get_text().strip()) >= MIN_FONT_PT


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_the_simulate_figures_name_the_tibiofemoral_contact(run, tmp_path):
    paths = save_plots(run, tmp_path)
    assert [p.name for p in paths] == ["motion.png", "ligament_forces.png", "contact_vs_flexion.png", "patella.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    top = run.plot("contact_vs_flexion").axes[0]
    assert top.get_ylabel() == "tibiofemoral contact force (N)"
    assert run.plot().axes[0].get_title() == "generalized-alpha; patella preset"


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_the_paper_s_run_has_no_patella_figure(default_run, tmp_path):
    new = tmp_path / "not" / "there"  # made, as Solution.save makes its folder
    assert [p.name for p in save_plots(default_run.truncated(11), new)] == [
        "motion.png", "ligament_forces.png", "contact_vs_flexion.png"]
    assert sorted(p.name for p in new.iterdir()) == ["contact_vs_flexion.png", "ligament_forces.png", "motion.png"]
    with pytest.raises(kd.OptionError, match=r"figure 'patella': the run's parameter set has no \[patella\] table"):
        default_run.plot("patella")


@pytest.mark.slow  # two runs with every figure
def test_simulate_writes_patella_png_and_a_run_without_the_patella_removes_it(tmp_path, capsys):
    config = resources.files("kneedae.presets").joinpath("patella.toml")
    out = tmp_path / "o"
    assert main(["simulate", "--config", str(config), "--t-end", "0.005", "--out", str(out)]) == 0
    assert (out / "patella.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "patella.png" in capsys.readouterr().out
    assert main(["simulate", "--t-end", "0.005", "--out", str(out)]) == 0
    assert not (out / "patella.png").exists()
    assert "removed the earlier patella.png" in capsys.readouterr().out
