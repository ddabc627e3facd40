"""Output files appear whole or not at all; a failed or interrupted run leaves nothing that looks finished."""

import errno
import json
import os
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd
from kneedae import outputs
from kneedae.cli import main

SHORT = ["--t-end", "0.02", "--dt", "1e-3", "--set", "load.duration=0.01"]


@pytest.fixture(autouse=True)
def blank_figures(monkeypatch):
    """The standard figures drawn blank but written as every figure is (``kneedae.style.finish_figure``, through a
    temporary): these tests are about how a command stages its files; what a figure shows is tests/plots'."""
    from matplotlib.figure import Figure

    from kneedae.style import finish_figure

    def blank(sol, path=None, fmt=None):
        return finish_figure(Figure(figsize=(1, 1)), path, fmt)

    for name in ("plot_motion", "plot_ligament_forces", "plot_contact_vs_flexion"):
        monkeypatch.setattr(f"kneedae.plots.series.{name}", blank)


def _no_space(path=None):
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), *([str(path)] if path is not None else []))


def _strict_json(text):
    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


def _earlier_run(out):
    assert main(["simulate", *SHORT, "--out", str(out)]) == 0
    assert _strict_json((out / "summary.json").read_text())["status"] == "complete"
    return _contents(out)


def _contents(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _leftovers(folder):
    return [p.name for p in folder.parent.iterdir() if p.name.endswith(".partial")] + \
           [p.name for p in folder.iterdir() if p.name.endswith(".partial")] if folder.exists() else []


def _kept_folder(err):
    """The folder a failed run's line names for its partial files."""
    assert "this run's partial files are in " in err
    return Path(err.split("this run's partial files are in ")[1].split(")")[0])


@pytest.mark.parametrize("where", ["csv", "plot"])
def test_a_write_failure_halfway_keeps_the_earlier_result_and_says_where_the_partial_one_is(
        tmp_path, capsys, monkeypatch, where):
    out = tmp_path / "o"
    earlier = _earlier_run(out)
    capsys.readouterr()
    if where == "csv":  # half a trajectory, then the disk is full
        def to_csv(self, path, extra=()):
            with open(path, "w") as handle:
                handle.write("t,flexion_deg\n0.0,")
            raise _no_space()

        monkeypatch.setattr(kd.Solution, "to_csv", to_csv)
    else:  # the CSV and JSON are written, then the second figure fails
        def plot(sol, path):
            raise _no_space(path)

        monkeypatch.setattr("kneedae.plots.series.plot_ligament_forces", plot)
    assert main(["simulate", *SHORT, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    where_text = "cannot write ligament_forces.png into" if where == "plot" else "cannot write into"
    assert err.startswith(f"kneedae: {where_text} --out '{out}': No space left on device; this run's files were "
                          "not written (the earlier ") and err.count("\n") == 1
    assert f"summary.json, motion.png, ligament_forces.png, contact_vs_flexion.png in {out} kept" in err
    assert _contents(out) == earlier  # the earlier complete result, whole
    kept = _kept_folder(err)
    assert kept.is_dir() and kept.name.startswith(".o.") and kept.name.endswith(".partial")
    assert (kept / "trajectory.csv").exists() and [p for p in tmp_path.iterdir() if p != out] == [kept]


def test_an_interrupted_run_keeps_the_earlier_result_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    earlier = _earlier_run(out)
    capsys.readouterr()

    def interrupt(sol, path):
        raise KeyboardInterrupt

    monkeypatch.setattr("kneedae.plots.series.plot_contact_vs_flexion", interrupt)
    assert main(["simulate", *SHORT, "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert err.startswith("kneedae: interrupted; this run's files were not written (the earlier trajectory.csv, ")
    assert err.count("\n") == 1 and _contents(out) == earlier and _leftovers(out) == []


def test_a_stopped_run_does_not_replace_an_earlier_complete_one(tmp_path, capsys):
    out = tmp_path / "o"
    earlier = _earlier_run(out)
    capsys.readouterr()
    assert main(["simulate", *SHORT, "--set", "load.peak=3000", "--t-end", "0.05", "--out", str(out),
                 "--no-plots"]) == 1
    printed = capsys.readouterr()
    assert _contents(out) == earlier
    kept = _kept_folder(printed.out)
    assert f"the earlier complete result in {out} is kept" in printed.err and str(kept) in printed.err
    assert _strict_json((kept / "summary.json").read_text())["status"] == "incomplete"
    # The next run into the same --out, once the run that left the folder is gone, removes it.
    dead = kept.with_name(f".o.{2**31 - 1}.abcdefgh.partial")
    kept.rename(dead)
    assert main(["simulate", *SHORT, "--out", str(out), "--no-plots"]) == 0
    assert not dead.exists() and _leftovers(out) == []


def test_an_empty_or_dangling_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(kd.Solution, "save", lambda *a: pytest.fail("the run went on"))
    assert main(["simulate", *SHORT, "--out", ""]) == 2
    assert capsys.readouterr().err == "kneedae: error: --out '': an empty folder name; give a folder (--out . for " \
                                      "the current one)\n"
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    for command in (["simulate", *SHORT], ["show"], ["sweep", "spec.toml"]):
        assert main([*command, "--out", "link"]) == 2
        err = capsys.readouterr().err
        assert err == f"kneedae: error: --out 'link' is a symbolic link to '{tmp_path / 'nowhere'}', which does not " \
                      "exist; create it or choose another --out\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link"]


def test_a_move_that_fails_midway_mixes_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    earlier = _earlier_run(out)
    capsys.readouterr()
    real, calls = outputs._move, []

    def move(src, dst):
        calls.append(dst)
        if dst.parent == out and len([c for c in calls if c.parent == out]) == 2:
            raise _no_space(dst)
        real(src, dst)

    monkeypatch.setattr(outputs, "_move", move)
    # The command's staging moves the earlier files aside, then this run's in: the second into out fails.
    assert main(["simulate", *SHORT, "--out", str(out), "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"kneedae: cannot write summary.json into --out '{out}': No space left on device")
    assert err.count("\n") == 1 and f"in {out} kept" in err
    assert _contents(out) == earlier  # the earlier files, moved back whole


def test_an_out_that_cannot_be_written_is_a_usage_error_before_any_work(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    out.mkdir()
    monkeypatch.setattr(outputs, "_writable", lambda folder: False)  # as a read-only folder (root ignores modes)
    monkeypatch.setattr(kd.Solution, "save", lambda *a: pytest.fail("the run went on"))
    assert main(["simulate", *SHORT, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"kneedae: error: cannot write into --out '{out}': Permission denied\n"
    (tmp_path / "file").write_text("")
    assert main(["simulate", "--out", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err
    assert "cannot write into --out" in err and "Not a directory" in err


def test_a_later_run_without_plots_removes_the_earlier_plots(tmp_path, capsys):
    out = tmp_path / "o"
    _earlier_run(out)
    assert (out / "motion.png").exists()
    capsys.readouterr()
    assert main(["simulate", *SHORT, "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "(removed the earlier motion.png, ligament_forces.png, contact_vs_flexion.png in" in printed
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trajectory.csv"]


def test_summary_json_is_valid_json_when_the_run_is_not_finite(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", *SHORT, "--set", "body.leg_mass_fraction=1e-150", "--out", str(out), "--no-plots"]) == 1
    summary = _strict_json((out / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["termination"]["cause"] == "non-finite"
    assert summary["termination"]["value"] is None
    rows = (out / "trajectory.csv").read_text().splitlines()[1:]
    # What it says it computed is what it wrote: the rows up to the first non-finite one, and its steps.
    assert summary["steps"] == len(rows) and summary["t_end"] == float(rows[-1].split(",")[0])


def test_json_text_writes_non_finite_numbers_as_null():
    data = {"a": float("nan"), "b": [1.0, np.float64("inf"), (np.int64(3), -np.inf)], "c": "x"}
    assert _strict_json(outputs.json_text(data)) == {"a": None, "b": [1.0, None, [3, None]], "c": "x"}


def test_solution_save_is_whole_or_nothing(tmp_path, default_run, monkeypatch):
    paths = default_run.save(tmp_path / "o")
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["summary.json", "trajectory.csv"]
    assert paths["summary"] == tmp_path / "o" / "summary.json"
    earlier = _contents(tmp_path / "o")
    monkeypatch.setattr(outputs, "json_text", lambda data: (_ for _ in ()).throw(_no_space()))
    monkeypatch.setattr("kneedae.solution.json_text", outputs.json_text)
    with pytest.raises(OSError):
        default_run.save(tmp_path / "o")
    assert _contents(tmp_path / "o") == earlier


def test_compare_write_failure(tmp_path, capsys, monkeypatch):
    out = tmp_path / "c"
    out.mkdir()
    (out / "compare.csv").write_text("an earlier comparison\n")

    def plot(rows, path, params):
        raise _no_space(path)

    monkeypatch.setattr("kneedae.plots.plot_work_precision", plot)
    code = main(["compare", "--methods", "newmark", "--steps", "4e-4,2e-4", "--t-end", "0.01", "--out", str(out)])
    assert code == 1
    err = capsys.readouterr().err
    assert err.startswith(f"kneedae: cannot write work_precision.png into --out '{out}': No space left on device; "
                          f"this run's files were not written (the earlier compare.csv in {out} kept; this run's "
                          "partial files are in ")
    assert err.count("\n") == 1 and (out / "compare.csv").read_text() == "an earlier comparison\n"
    assert (_kept_folder(err) / "compare.csv").exists()


def test_study_write_failure_keeps_the_earlier_studies(tmp_path, capsys, monkeypatch):
    out = tmp_path / "figs"
    out.mkdir()
    for name in ("friction_traces.csv", "friction_fig3_contact_vs_flexion.png", "sensitivity.csv"):
        (out / name).write_text("earlier\n")

    def study(name, params, folder, **kwargs):
        (folder / "friction_traces.csv").write_text("t,mu\n")
        raise _no_space(folder / "friction_fig4_5_ligaments.png")

    monkeypatch.setattr("kneedae.paper.run_study", study)
    assert main(["study", "friction", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "cannot write friction_fig4_5_ligaments.png into --out" in err and err.count("\n") == 1
    assert "the earlier friction_fig3_contact_vs_flexion.png, friction_traces.csv" in err
    assert sorted(p.name for p in out.iterdir()) == ["friction_fig3_contact_vs_flexion.png", "friction_traces.csv",
                                                    "sensitivity.csv"]
    assert all(p.read_text() == "earlier\n" for p in out.iterdir())
    assert (_kept_folder(err) / "friction_traces.csv").read_text() == "t,mu\n"


def test_fit_write_failure(tmp_path, capsys, monkeypatch):
    out = tmp_path / "f"
    out.mkdir()
    (out / "fit.json").write_text('{"success": true}')

    class Result:
        stopped_by, posterior = None, None

        def save(self, folder):
            (folder / "fit.json").write_text('{"succ')
            raise _no_space()

    monkeypatch.setattr("kneedae.fitting.fit", lambda *a, **k: Result())
    targets = tmp_path / "t.csv"
    targets.write_text("t,force_MC\n0.01,1\n0.02,2\n")
    assert main(["fit", str(targets), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"kneedae: cannot write into --out '{out}': No space left on device; this run's files "
                          f"were not written (the earlier fit.json in {out} kept; this run's partial files are in ")
    assert (out / "fit.json").read_text() == '{"success": true}' and [p.name for p in out.iterdir()] == ["fit.json"]


def test_staging_falls_back_inside_out_when_its_parent_is_read_only(tmp_path, monkeypatch):
    from kneedae import files

    real, calls = files.tempfile.mkdtemp, []

    def mkdtemp(**kwargs):
        calls.append(kwargs["dir"])
        if len(calls) == 1:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(kwargs["dir"]))
        return real(**kwargs)

    monkeypatch.setattr(files.tempfile, "mkdtemp", mkdtemp)
    with outputs.Staging(tmp_path / "o", ("a.txt",), last="a.txt") as stage:
        assert stage.folder.parent == tmp_path / "o"
        (stage.folder / "a.txt").write_text("whole")
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["a.txt"]


def test_staging_is_inside_an_out_on_another_file_system(tmp_path, monkeypatch):
    out = tmp_path / "mount"
    out.mkdir()
    real = outputs._device
    # As if out were a mount point: a move from its parent would fail.
    monkeypatch.setattr(outputs, "_device", lambda path: -1 if path == out else real(path))
    with outputs.Staging(out, ("a.txt",)) as stage:
        assert stage.folder.parent == out
        (stage.folder / "a.txt").write_text("whole")
    assert [p.name for p in out.iterdir()] == ["a.txt"]


def test_a_read_only_file_system_is_named(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(outputs, "_writable", lambda folder: False)
    monkeypatch.setattr(outputs, "_read_only", lambda folder: True)
    assert main(["simulate", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"kneedae: error: cannot write into --out '{tmp_path}': Read-only file system\n"


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_study_moves_in_exactly_its_stated_files(tmp_path, capsys):
    from kneedae.paper import study_files

    out = tmp_path / "figs"
    assert main(["study", "friction", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(study_files("friction", kd.preset().ligament_names))
    assert _leftovers(out) == []


def test_a_fit_stopped_at_its_limit_does_not_replace_an_earlier_converged_fit(tmp_path, capsys, monkeypatch):
    out = tmp_path / "f"
    out.mkdir()
    (out / "fit.json").write_text('{"status": "converged"}')

    class Stopped:
        stopped_by, posterior, warnings = "max_iter", None, []

        def save(self, folder):
            (folder / "fit.json").write_text('{"status": "stopped"}')
            return [folder / "fit.json"]

        def table(self):
            return "table"

    monkeypatch.setattr("kneedae.fitting.fit", lambda *a, **k: Stopped())
    targets = tmp_path / "t.csv"
    targets.write_text("t,force_MC\n0.01,1\n0.02,2\n")
    assert main(["fit", str(targets), "--out", str(out), "--no-plots", "--max-iter", "3"]) == 1
    err = capsys.readouterr().err
    assert f"the earlier converged fit in {out} is kept): raise --max-iter to go on" in err and err.count("\n") == 1
    assert (out / "fit.json").read_text() == '{"status": "converged"}'
    kept = Path(err.split("best point found (in ")[1].split(";")[0])
    assert (kept / "fit.json").read_text() == '{"status": "stopped"}'
    (out / "fit.json").write_text('{"status": "stopped"}')  # an earlier stopped fit is replaced
    assert main(["fit", str(targets), "--out", str(out), "--no-plots", "--max-iter", "3"]) == 1
    assert "is kept" not in capsys.readouterr().err


@pytest.mark.skipif(os.name != "posix", reason="file modes and the umask are POSIX's")
@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_written_files_have_the_mode_the_umask_gives_a_new_file(tmp_path, capsys, umask):
    """Every file a command writes, figures included (each written through a temporary), has the mode open() gives
    a new file under the process's umask: readable by those the umask lets read it; a rewritten file keeps its
    mode."""
    from kneedae import files

    previous = os.umask(umask)
    try:
        out = tmp_path / "results"
        assert main(["simulate", "--t-end", "0.005", "--out", str(out)]) == 0
        written = sorted(out.iterdir())
        modes = {p.name: p.stat().st_mode & 0o777 for p in written}
        assert {"motion.png", "trajectory.csv", "summary.json"} <= set(modes)
        assert set(modes.values()) == {0o666 & ~umask}, modes
        files.write_atomic(tmp_path / "one.txt", "x")
        assert (tmp_path / "one.txt").stat().st_mode & 0o777 == 0o666 & ~umask
        before = os.stat("/dev/null").st_mode
        with open("/dev/null", "wb") as device:  # a temporary that is no regular file (a test's /dev/full) is let be
            files._give_mode(device.fileno(), tmp_path / "one.txt")
        assert os.stat("/dev/null").st_mode == before
        (tmp_path / "one.txt").chmod(0o640)  # a rewrite keeps the mode its owner set
        files.write_atomic(tmp_path / "one.txt", "y")
        assert (tmp_path / "one.txt").stat().st_mode & 0o777 == 0o640 and (tmp_path / "one.txt").read_text() == "y"
    finally:
        os.umask(previous)


def test_an_out_of_blanks_is_refused_as_an_empty_one(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *SHORT, "--out", " "]) == 2
    assert capsys.readouterr().err == "kneedae: error: --out ' ': an empty folder name; give a folder (--out . for " \
                                      "the current one)\n"
    assert list(tmp_path.iterdir()) == []
