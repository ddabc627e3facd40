"""``kneedae show`` and ``kd.plot_geometry``: what the figure draws, where, its labels, and a comparison with a
committed reference image.

The reference, ``tests/baseline/show_paper.png``, is the figure of the paper preset drawn without its text
(every label, title and the legend hidden, which also takes fonts out of the layout), so the comparison does
not depend on the machine's font rendering and can be tight; the text is checked by the other tests here.
Regenerate it after an intended change of the figure with
``KNEEDAE_REGENERATE_BASELINE=1 pytest tests/plots/test_show.py`` (then look at it, and commit it).
"""

import itertools
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.testing.compare import compare_images
from matplotlib.text import Text

import kneedae as kd
from kneedae.cli import main
from kneedae.style import MIN_FONT_PT

BASELINE = Path(__file__).parents[1] / "baseline" / "show_paper.png"
BASELINE_DPI = 40
#: RMS difference allowed (of 255 grey levels). Measured: the PC or LC missing gives 2.8 and 3.6, the tibial
#: profile missing 3.6, one degree more initial flexion 15; mu changed (no geometry changed) 0, and so does
#: another font family or size (serif, monospace at 6 pt), the text being out of the picture.
TOLERANCE = 1.0


def _rotate(alpha: float, points: np.ndarray) -> np.ndarray:
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[c, -s], [s, c]]) @ points


def _draw(fig: Figure):
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def _skeleton(fig: Figure, path: Path) -> Path:
    """The figure without any text (labels, titles, tick labels, legend), written at a low resolution."""
    for legend in list(fig.legends):  # removed, not hidden: a hidden legend still takes its room in the layout
        legend.remove()
    for text in fig.findobj(Text):
        text.set_visible(False)
    fig.savefig(path, dpi=BASELINE_DPI)
    return path


@pytest.fixture(scope="module")
def geometry(paper):
    fig = kd.plot_geometry(paper)
    return fig, _draw(fig)


def test_the_joint_is_drawn_where_the_model_puts_it(paper, geometry):
    fig, _ = geometry
    leg, joint = fig.axes
    q0, s0 = kd.get_model(paper).initial_pose(paper)
    poly = np.polynomial.polynomial
    # The tibial profile in the fixed frame, checked against r0 + T(alpha) (x', f2(x')) restated here.
    tibia = [line for line in joint.get_lines() if line.get_color() == "#0072B2" and line.get_linewidth() == 2][0]
    x, y = tibia.get_data()
    xt = np.linspace(*paper["tibia.domain"], len(x))
    expected = q0[:2, None] + _rotate(q0[2], np.vstack([xt, poly.polyval(xt, paper["tibia.profile"])]))
    np.testing.assert_allclose(np.vstack([x, y]), expected, atol=1e-12)
    # The contact point on the femur, and the ligaments between their insertions.
    marker = [line for line in joint.get_lines() if line.get_marker() == "o" and line.get_markersize() == 6][0]
    np.testing.assert_allclose(np.ravel(marker.get_data()), [s0[0], poly.polyval(s0[0], paper["femur.profile"])])
    ends = {tuple(np.round(np.ravel(line.get_data()), 12)) for line in joint.get_lines() if len(line.get_xdata()) == 2}
    for name in paper.ligament_names:
        tib = q0[:2] + _rotate(q0[2], np.array(paper[f"ligaments.{name}.tibia"]))
        fem = paper[f"ligaments.{name}.femur"]
        assert tuple(np.round([tib[0], fem[0], tib[1], fem[1]], 12)) in ends, name


def test_labels_are_complete_readable_and_never_overlap(paper, geometry):
    fig, renderer = geometry
    leg, joint = fig.axes
    names = [t.get_text() for t in joint.texts if t.get_text() in paper.ligament_names]
    assert sorted(names) == sorted(paper.ligament_names)
    assert {"X", "Y", "X'", "Y'", "flexion 30°", "load, peak 60 N"} <= {t.get_text() for t in leg.texts}
    assert not any(t.get_text().startswith("gravity") for t in leg.texts)  # gravity is off in the preset
    assert {"n", "t"} <= {t.get_text() for t in joint.texts}
    assert fig.get_suptitle() == "Knee model at its initial pose, to scale (paper preset)"
    assert leg.get_xlabel() == joint.get_xlabel() == "X (m), fixed frame"
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "femoral profile f1 (fixed)", "tibial profile f2", "bone side", "ligament", "tibial insertion",
        "femoral insertion", "contact point, femur", "contact point, tibia", "normal n, tangent t",
        "tibial axis Y'", "full extension (-Y)", "external load"]
    for ax in fig.axes:
        boxes = [(t.get_text(), Text.get_window_extent(t, renderer)) for t in ax.texts if t.get_text().strip()]
        for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2):
            assert not box_a.overlaps(box_b), (a, b)
    assert min(t.get_fontsize() for t in fig.findobj(Text) if t.get_text().strip()) >= MIN_FONT_PT


@pytest.mark.slow
def test_gravity_and_a_ligament_of_ones_own(paper):
    params = paper.updated({"gravity.vector": [0.0, -9.81], "friction.mu": 0.02, "ligaments.OBL.stiffness": 1e7,
                            "ligaments.OBL.tibia": [-0.012, 0.17], "ligaments.OBL.femur": [-0.04, 0.012]})
    fig = kd.plot_geometry(params)
    renderer = _draw(fig)
    leg, joint = fig.axes
    assert "gravity (0, -9.81) m/s²" in [t.get_text() for t in leg.texts]
    assert "gravity" in [t.get_text() for t in fig.legends[0].get_texts()]
    assert sorted(t.get_text() for t in joint.texts if t.get_text() in params.ligament_names) == sorted(
        params.ligament_names)
    assert fig.get_suptitle() == ("Knee model at its initial pose, to scale (mu = 0.02, gravity = [0, -9.81] m/s^2, "
                                  "ligament OBL added)")
    for ax in fig.axes:
        boxes = [Text.get_window_extent(t, renderer) for t in ax.texts if t.get_text().strip()]
        assert not any(a.overlaps(b) for a, b in itertools.combinations(boxes, 2))


def test_show_matches_the_reference_image(paper, tmp_path):
    actual = _skeleton(kd.plot_geometry(paper), tmp_path / "show.png")
    if os.environ.get("KNEEDAE_REGENERATE_BASELINE"):
        BASELINE.parent.mkdir(exist_ok=True)
        shutil.copyfile(actual, BASELINE)
    assert compare_images(str(BASELINE), str(actual), tol=TOLERANCE) is None


def test_the_comparison_sees_a_missing_ligament_or_profile(paper, tmp_path):
    data = paper.data
    del data["ligaments"]["PC"]
    fewer = _skeleton(kd.plot_geometry(kd.Parameters(data)), tmp_path / "no_pc.png")
    assert compare_images(str(BASELINE), str(fewer), tol=TOLERANCE) is not None
    fig = kd.plot_geometry(paper)
    for line in fig.axes[1].get_lines():
        if line.get_color() == "#0072B2":  # the tibial profile
            line.set_visible(False)
    bare = _skeleton(fig, tmp_path / "no_tibia.png")
    assert compare_images(str(BASELINE), str(bare), tol=TOLERANCE) is not None


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_show_command(tmp_path, capsys):
    assert main(["show", "--out", str(tmp_path), "--format", "pdf", "--set", "body.mass=90"]) == 0
    assert (tmp_path / "geometry.pdf").read_bytes()[:4] == b"%PDF"
    assert capsys.readouterr().out.splitlines() == [
        "initial pose: x0 = 0.11970 m, y0 = 0.21970 m, alpha = 150 deg (flexion 30 deg)",
        "contact point: xc = 13.009 mm on the femur, xc' = 0.000 mm on the tibia; contact force at t = 0: 73.78 N",
        "load: peak 60 N along (-1, 0) at the centre of mass; gravity (0, 0) m/s^2",
        f"wrote {tmp_path / 'geometry.pdf'}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["geometry.pdf"]  # no temporary file left
    with pytest.raises(SystemExit) as info:
        main(["show", "--format", "jpg"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--format" in err and "'jpg'" in err


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_show_says_when_its_pose_cannot_start_a_run(tmp_path, capsys):
    """A pose whose contact force at t = 0 pulls (the MC's tibial insertion far off): the figure and the numbers,
    and one line on stderr that a run would stop at once, as simulate then does."""
    bad = ["--set", "ligaments.MC.tibia=[0.5,0.5]"]
    assert main(["show", *bad, "--out", str(tmp_path / "s")]) == 0
    out, err = capsys.readouterr()
    force = float(out.split("contact force at t = 0: ")[1].split(" N")[0])
    assert force < 0 and err.count("\n") == 1 and f"is {force:.2f} N, a tension" in err
    assert main(["simulate", *bad, "--no-plots", "--out", str(tmp_path / "r")]) == 1
    assert "lift-off" in capsys.readouterr().err
    for fine in ([], ["--set", "ligaments.initial_strain=0"]):  # a compression, and no preload (0 N), which runs
        assert main(["show", *fine, "--out", str(tmp_path / "t")]) == 0 and capsys.readouterr().err == ""


def test_digitised_points_are_drawn_with_the_profiles_fitted_to_them(paper):
    """Points sampled from the preset's profiles: the femur's drawn where they are (fixed frame), the tibia's
    carried into the fixed frame by the initial pose; the title names the points, not the refitted
    coefficients."""
    def sampled(section, n):
        lo, hi = paper[f"{section}.domain"]
        x = np.linspace(lo, hi, n)
        y = np.polynomial.polynomial.polyval(x, paper[f"{section}.profile"])
        return [[float(a), float(b)] for a, b in zip(x, y)]

    params = paper.updated({"femur.points": sampled("femur", 40), "tibia.points": sampled("tibia", 25)})
    fig = kd.plot_geometry(params)
    joint = fig.axes[1]
    from kneedae.style import POINTS_COLOUR

    dots = [ln for ln in joint.lines if ln.get_linestyle() == "None" and ln.get_markeredgecolor() == POINTS_COLOUR]
    assert len(dots) == 2
    # visible on the profiles: hollow markers above the lines, in a colour no profile line has
    lines = [ln for ln in joint.lines if ln.get_linestyle() != "None"]
    assert all(d.get_zorder() > max(ln.get_zorder() for ln in lines) for d in dots)
    assert {d.get_markeredgecolor() for d in dots}.isdisjoint({ln.get_color() for ln in lines})
    femur = np.array(params["femur.points"])
    np.testing.assert_allclose(np.column_stack(dots[0].get_data()), femur)
    model, state = kd.get_model(params), kd.get_model(params).initial_state(params)
    tibia = np.array(params["tibia.points"])
    expected = np.array([np.array(model.to_fixed(state.q, pt)).ravel() for pt in tibia])
    np.testing.assert_allclose(np.column_stack(dots[1].get_data()), expected, atol=1e-15)
    assert "femur from 40 digitised points" in fig._suptitle.get_text()
    assert "profile" not in fig._suptitle.get_text()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_times_outside_the_run_or_without_one_are_refused_before_drawing(paper):
    sol = kd.simulate(paper, t_end=0.02, dt=1e-3)
    fig = kd.plot_geometry(paper, sol=sol, times=(0.01, 0.0204))  # within half a row of the last: its last row
    assert "t = 0.010 s, t = 0.020 s" in fig._suptitle.get_text().replace("\n", " ")
    for times in (np.array([0.01, 0.02]), [0.01, np.float32(0.02)], (t for t in (0.01, 0.02))):
        fig = kd.plot_geometry(paper, sol=sol, times=times)  # an array, a list, a generator: each time drawn
        assert "t = 0.010 s, t = 0.020 s" in fig._suptitle.get_text().replace("\n", " ")
    for times, run, needle in (((0.05,), sol, "0.05 is not a time of the run, which has rows from 0 to 0.02 s"),
                               ((-0.01,), sol, "-0.01 is not a time of the run"),
                               ((float("nan"),), sol, "nan is not a time of the run"),
                               (("0.01",), sol, "'0.01' is not a time of the run"),
                               ((0.01,), None, "without sol")):
        with pytest.raises(kd.OptionError, match=needle):
            kd.plot_geometry(paper, sol=run, times=times)
    with pytest.raises(kd.OptionError, match="sol: a run of another knee .3 pose coordinates"):
        kd.plot_geometry(kd.preset("patella"), sol=sol, times=(0.01,))
