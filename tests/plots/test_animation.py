"""``kneedae animate`` and ``simulate --animate``: frames, what the first and last frames draw, the files
written, and the one-line errors."""

import os
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.text import Text
from PIL import Image

import kneedae as kd
from kneedae.cli import main
from kneedae.plots.animation import (
    MAX_GIF_FRAMES,
    AnimationError,
    KneeAnimation,
    frame_count,
    frame_rows,
    load_recording,
    write_animation,
)
from kneedae.style import MIN_FONT_PT


@pytest.fixture(scope="module")
def results(default_run, tmp_path_factory) -> Path:
    """A short run (0.012 s) saved as ``kneedae simulate --out`` saves it."""
    folder = tmp_path_factory.mktemp("run")
    default_run.truncated(121).save(folder)
    return folder


def test_frame_count_and_frame_times():
    assert frame_count(0.2) == 101  # the default run at the defaults: 25 fps, 0.05 simulated s per s
    assert frame_count(0.2, fps=10, speed=0.1) == 21
    assert frame_count(0.0) == 1
    assert frame_count(0.21, fps=25, speed=0.05) == 106  # 105 intervals, whatever the rounding of 0.21 / 0.05
    assert frame_count(0.2101, fps=25, speed=0.05) == 107  # 105.05 intervals: rounded up, never a frame short
    t = np.linspace(0.0, 0.2, 2001)
    rows = frame_rows(t, fps=25, speed=0.05)
    assert len(rows) == 101 and rows[0] == 0 and rows[-1] == 2000
    np.testing.assert_allclose(t[rows], np.linspace(0.0, 0.2, 101), atol=1e-12)
    for fps, speed in ((0.0, 0.05), (25.0, -1.0), (float("nan"), 0.05)):
        with pytest.raises(kd.OptionError):
            frame_count(0.2, fps, speed)


def _rotate(alpha, point):
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([c * point[0] - s * point[1], s * point[0] + c * point[1]])


def test_first_and_last_frames_draw_the_first_and_last_states(results, default_run):
    rec = load_recording(results)
    anim = KneeAnimation(rec, fps=25, speed=0.05)
    assert anim.frames == frame_count(0.012) == 7
    params, poly = rec.params, np.polynomial.polynomial
    for k, row in ((0, 0), (anim.frames - 1, 120)):
        anim.update(k)
        q, s = default_run.q[row], default_run.s[row]
        femoral = [s[0], poly.polyval(s[0], params["femur.profile"])]
        np.testing.assert_allclose(np.ravel(anim.femur_point.get_data()), femoral, atol=1e-12)
        x, y = anim.tibia_line.get_data()
        first = q[:2] + _rotate(q[2], [params["tibia.domain"][0], poly.polyval(params["tibia.domain"][0],
                                                                               params["tibia.profile"])])
        np.testing.assert_allclose([x[0], y[0]], first, atol=1e-12)
        for name, line in zip(params.ligament_names, anim.ligament_lines):
            tib = q[:2] + _rotate(q[2], params[f"ligaments.{name}.tibia"])
            np.testing.assert_allclose(np.ravel(line.get_data()), [tib[0], *params[f"ligaments.{name}.femur"][:1],
                                                                   tib[1], params[f"ligaments.{name}.femur"][1]],
                                       atol=1e-12)
            np.testing.assert_allclose(line.get_color(), anim.cmap.to_rgba(default_run[f"force_{name}"][row]))
        n = default_run.N[row]
        u, v = anim.arrow.U[0], anim.arrow.V[0]
        assert np.hypot(u, v) == pytest.approx(n)
        assert anim.clock.get_text().startswith(f"t = {default_run.t[row]:.4f} s")
        assert anim.cursors[0].get_xdata()[0] == pytest.approx(default_run.t[row])
        np.testing.assert_allclose(np.ravel(anim.dots[1].get_data()), [default_run.t[row], n])
    knee, bar, top, bottom = anim.figure.axes
    assert top.get_ylabel() == "flexion angle (deg)" and bottom.get_ylabel() == "contact force (N)"
    assert bottom.get_xlabel() == "time (s)"
    assert bar.get_ylabel() == "ligament force (N)"  # the colour bar, in N
    assert knee.get_xlabel() == "X (m), fixed frame" and knee.get_ylabel() == "Y (m), fixed frame"
    assert anim.figure.get_suptitle() == "generalized-alpha; paper preset"
    texts = [t for t in anim.figure.findobj(Text) if t.get_visible() and t.get_text().strip()]
    assert min(t.get_fontsize() for t in texts) >= MIN_FONT_PT


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_animate_writes_a_gif_of_the_frames_and_nothing_else(results, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "no-ffmpeg-here"))
    path = tmp_path / "knee.gif"
    assert main(["animate", str(results), "--fps", "20", "--speed", "0.1", "--out", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [f"writing {path}: GIF through Pillow (ffmpeg is not on PATH, which MP4 needs)", f"wrote {path}"]
    with Image.open(path) as gif:
        assert gif.n_frames == frame_count(0.012, 20, 0.1) == 4 and gif.size == (960, 480)
        assert gif.info["duration"] == 50
    assert [p.name for p in tmp_path.iterdir()] == ["knee.gif"]
    # 30 fps: 30 ms a frame (GIF's hundredths of a second), not Pillow's floor of 33 ms
    assert main(["animate", str(results), "--fps", "30", "--speed", "0.1", "--out", str(path)]) == 0
    with Image.open(path) as gif:
        assert gif.info["duration"] == 30


@pytest.mark.slow
def test_an_interrupted_render_leaves_no_file(results, tmp_path, monkeypatch):
    calls = []

    def interrupt(self, k):
        calls.append(k)
        if len(calls) > 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(KneeAnimation, "update", interrupt)
    with pytest.raises(KeyboardInterrupt):
        write_animation(load_recording(results), tmp_path / "knee.gif")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_mp4_goes_through_ffmpeg(results, tmp_path, monkeypatch):
    # A stand-in for ffmpeg that keeps the raw frames it is sent: the pipe's size says the frames and their size.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "ffmpeg"
    fake.write_text(f"#!{sys.executable}\nimport sys\ndata = sys.stdin.buffer.read()\n"
                    "open(sys.argv[-1], 'wb').write(len(data).to_bytes(8, 'little') + ' '.join(sys.argv).encode())\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    path = write_animation(load_recording(results), tmp_path / "knee.mp4", fps=25, speed=0.05)
    written = path.read_bytes()
    assert int.from_bytes(written[:8], "little") == 7 * 960 * 480 * 4
    assert b"-s 960x480" in written and b"-r 25" in written and b"libx264" in written


def test_bad_results_folders_are_one_line(results, tmp_path, capsys):
    with pytest.raises(AnimationError, match="not a folder"):
        load_recording(tmp_path / "missing")
    (tmp_path / "summary.json").write_text((results / "summary.json").read_text())
    with pytest.raises(AnimationError, match="trajectory.csv: not found"):
        load_recording(tmp_path)
    lines = (results / "trajectory.csv").read_text().splitlines()
    header = lines[0].split(",")
    k = header.index("xc_tibia")
    (tmp_path / "trajectory.csv").write_text("\n".join(",".join(c for j, c in enumerate(line.split(",")) if j != k)
                                                       for line in lines) + "\n")
    with pytest.raises(AnimationError, match="no column 'xc_tibia', which the animation needs"):
        load_recording(tmp_path)
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(AnimationError, match="holds no \"parameters\""):
        load_recording(tmp_path)
    for args, needle in ((["animate", str(tmp_path)], "holds no \"parameters\""),
                         (["animate", str(results), "--out", str(tmp_path / "a.avi")], "--out"),
                         (["animate", str(results), "--out", str(tmp_path / "a.mp4")], "needs ffmpeg")):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    for args, needle in ((["--fps", "1e9"], "240000001 frames, more than the limit of"),
                         (["--speed", "1e-9", "--out", str(tmp_path / "a.gif")], "more than the limit of 5000"),
                         (["--fps", "60", "--out", str(tmp_path / "a.gif")], "at most 50 frames per second")):
        assert main(["animate", str(results), *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "a.gif").exists()
    for option in ("--fps", "--speed"):
        with pytest.raises(SystemExit) as info:
            main(["animate", str(results), option, "0"])
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and option in err and "'0'" in err


@pytest.mark.slow
def test_simulate_animate(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "no-ffmpeg-here"))
    assert main(["simulate", "--t-end", "0.004", "--no-plots", "--animate", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote {tmp_path / 'animation.gif'}"
    with Image.open(tmp_path / "animation.gif") as gif:
        assert gif.n_frames == frame_count(0.004) == 3


def test_simulate_animate_of_a_run_too_long_for_its_animation_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "no-ffmpeg-here"))  # a GIF: at most MAX_GIF_FRAMES
    out = tmp_path / "o"
    assert main(["simulate", "--t-end", "10.5", "--dt", "2e-3", "--no-plots", "--animate", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kneedae: error: --animate: the run's 10.5 s at 25 fps and speed 0.05") and not out.exists()
    speed = float(err.split("--speed ")[1].split()[0])  # the speed it names fits the limit; a hundredth less does not
    assert frame_count(10.5, 25, speed) <= MAX_GIF_FRAMES < frame_count(10.5, 25, speed - 0.01)
    assert "--fps" not in err  # simulate has no such option
