"""``kneedae show`` and the animation draw a ligament on the patella between its insertions, where the poses put
them (docs/model.md#ligaments): the illustrative femur-patella band of tests/model/test_patella_ligaments.py."""

import numpy as np
import pytest

import kneedae as kd
from kneedae.plots.animation import KneeAnimation, load_recording
from kneedae.plots.geometry import COLOURS

SPF_FEMUR, SPF_PATELLA = [-0.020, -0.015], [0.0, -0.016]


def _rotate(angle, point):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]]) @ np.asarray(point, float)


@pytest.fixture(scope="module")
def band():
    return kd.preset("patella").updated({"ligaments.SPF.stiffness": 1.5e7, "ligaments.SPF.femur": SPF_FEMUR,
                                         "ligaments.SPF.patella": SPF_PATELLA, "simulation.t_end": 0.02})


def _ends(q):
    """SPF's insertions in the fixed frame, restated here: the patella's (q[3:6]) and the femur's."""
    return q[3:5] + _rotate(q[5], SPF_PATELLA), np.asarray(SPF_FEMUR)


def test_show_draws_the_band_from_the_patella_to_the_femur(band):
    fig = kd.plot_geometry(band)
    joint = fig.axes[1]
    q = kd.get_model(band).initial_state(band).q
    patella, femur = _ends(q)
    colour = COLOURS["ligament"]
    lines = {tuple(np.round(np.ravel(ln.get_data()), 12)) for ln in joint.get_lines()
             if ln.get_color() == colour and len(ln.get_xdata()) == 2}
    assert tuple(np.round([patella[0], femur[0], patella[1], femur[1]], 12)) in lines
    # Its patellar insertion marked as one (a triangle), its femoral one among the femoral squares.
    (triangle,) = [ln for ln in joint.get_lines() if ln.get_color() == colour and ln.get_marker() == "^"]
    np.testing.assert_allclose(np.ravel(triangle.get_data()), patella, atol=1e-12)
    squares = [ln for ln in joint.get_lines() if ln.get_color() == colour and ln.get_marker() == "s"]
    assert any(np.any(np.all(np.isclose(np.array(ln.get_data()).T, femur, atol=1e-12), axis=1)) for ln in squares)
    assert "SPF" in {t.get_text() for t in joint.texts}
    assert "patellar insertion" in [t.get_text() for t in fig.legends[0].get_texts()]


@pytest.mark.slow
def test_the_animation_moves_the_band_with_the_patella(band, tmp_path):
    run = kd.simulate(band)
    run.save(tmp_path)
    anim = KneeAnimation(load_recording(tmp_path), fps=25, speed=0.05)
    j = kd.get_model(band).ligaments.index("SPF")
    for k in (0, anim.frames - 1):
        anim.update(k)
        patella, femur = _ends(run.q[int(anim.rows[k])])
        np.testing.assert_allclose(np.column_stack(anim.ligament_lines[j].get_data()), [patella, femur], atol=1e-12)
