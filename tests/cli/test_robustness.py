"""A hostile user's inputs and an unkind machine: planted links, FIFOs, deep nesting, overflowing
distributions, absurd counts, tolerances below round-off, a library copied over another's, a compiler
that hangs, SIGTERM and SIGHUP, and lift-offs that are not."""

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import kneedae as kd
from kneedae import codegen, files
from kneedae import sweep as sw
from kneedae.cli import main

#: How long a test waits for a process to reach a state (a file made, a process gone, a pipe closed) before it calls
#: the process hung: a guard against a hang, never a measure of speed (no test here asserts how fast anything is).
HANG_GUARD_S = 600

SHORT = ["--t-end", "0.02", "--dt", "1e-3", "--set", "load.duration=0.01"]
GRID = 'set = { "simulation.t_end" = 0.02, "simulation.dt" = 1e-3 }\nchunk = 1\n[grid]\n"friction.mu" = [0.0, 0.02]\n'


class _FixedNames:
    """tempfile's name sequence made repeatable: every call draws fixed001, fixed002, ... afresh."""

    def __init__(self):
        self.i = 0

    def __iter__(self):
        return self

    def __next__(self):
        self.i += 1
        return f"fixed{self.i:03d}"


@pytest.fixture
def recorded(monkeypatch):
    """Repeatable temporary names, and every temporary file and folder the writers create, recorded."""
    monkeypatch.setattr(tempfile, "_get_candidate_names", _FixedNames)
    made = []
    real_file, real_folder = tempfile.mkstemp, tempfile.mkdtemp

    def mkstemp(*args, **kwargs):
        fd, path = real_file(*args, **kwargs)
        made.append(Path(path))
        return fd, path

    def mkdtemp(*args, **kwargs):
        path = real_folder(*args, **kwargs)
        made.append(Path(path))
        return path

    monkeypatch.setattr(files.tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(files.tempfile, "mkdtemp", mkdtemp)
    monkeypatch.setattr(sw.store.tempfile, "mkstemp", mkstemp)
    return made


def _plant(paths, tmp_path):
    """A symbolic link at every path (to a file outside, or to a folder outside for a folder's name)."""
    victim, victims = tmp_path / "victim.txt", tmp_path / "victims"
    victim.write_text("precious\n")
    victims.mkdir(exist_ok=True)
    planted = 0
    for path in paths:
        if path.parent.is_dir() and not os.path.lexists(path):
            path.symlink_to(victims if path.name.endswith(".partial") else victim)
            planted += 1
    return planted


def _untouched(tmp_path):
    assert (tmp_path / "victim.txt").read_text() == "precious\n"
    assert all(p.is_symlink() for p in (tmp_path / "victims").iterdir())  # links planted through, no file


@pytest.mark.slow
def test_links_planted_at_every_temporary_name_of_a_run_are_never_followed(tmp_path, recorded, capsys):
    out = tmp_path / "o"
    assert main(["simulate", *SHORT, "--out", str(out)]) == 0
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    names = list(recorded)
    assert any(p.name.endswith(".partial") for p in names) and any(p.name.endswith(".tmp") for p in names)
    assert _plant(names, tmp_path) >= 2
    recorded.clear()
    assert main(["simulate", *SHORT, "--out", str(out)]) == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()}.keys() == first.keys()
    assert (out / "trajectory.csv").read_bytes() == first["trajectory.csv"]
    assert set(recorded).isdisjoint(names)  # every name taken was another than the planted ones
    _untouched(tmp_path)


def test_links_planted_at_a_sweeps_temporary_names_are_never_followed(tmp_path, recorded):
    spec = tmp_path / "spec.toml"
    spec.write_text(GRID)
    out = tmp_path / "s"
    sw.run_sweep(spec, out, workers=1, progress=False, plots=False)
    table = (out / "cases.csv").read_bytes()
    names = [p for p in recorded if out in p.parents]
    assert any(".chunk_00001.csv." in p.name for p in names) and any(".cases.csv." in p.name for p in names)
    shutil.rmtree(out)
    out.mkdir()
    planted = [_plant(names, tmp_path)]  # the folder's own files now, each chunk's as the first is saved
    sw.run_sweep(spec, out, workers=1, progress=False, plots=False,
                 on_chunk=lambda index: planted.append(_plant(names, tmp_path)))
    assert sum(planted) >= 4 and (out / "cases.csv").read_bytes() == table
    _untouched(tmp_path)


def test_a_library_compiled_beside_planted_links_leaves_them_alone(tmp_path, recorded):
    x = ca.SX.sym("x")
    f = ca.Function("kneedae_test_square", [x], [x * x])
    libraries = codegen.Libraries(folder=tmp_path / "cache")
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    assert libraries.build("square", [f]) is not None
    names = list(recorded)
    for path in (tmp_path / "cache").iterdir():
        path.unlink()
    assert _plant(names, tmp_path) >= 1
    compiled = codegen.Libraries(folder=tmp_path / "cache").build("square", [f])
    assert compiled is not None and float(compiled["kneedae_test_square"](3.0)) == 9.0
    _untouched(tmp_path)


def test_a_library_copied_over_another_structures_name_is_compiled_again(tmp_path, caplog):
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    x = ca.SX.sym("x", 2)
    small = ca.Function("kneedae_test_f", [x[0]], [x[0] * 2])
    large = ca.Function("kneedae_test_f", [x], [x * 3])
    lib = codegen.Libraries(folder=tmp_path)
    lib.build("one", [small])
    lib.build("two", [large])
    (path_small,), (path_large,) = (sorted(tmp_path.glob(f"kneedae_{k}_*.so")) for k in ("one", "two"))
    # The larger structure's library and record copied over the smaller one's (same Function name); by a
    # rename, as cp to a new name and mv would: the loaded file's bytes are not changed under this process.
    for source, target in ((path_large, path_small), (codegen._record(path_large), codegen._record(path_small))):
        shutil.copy(source, tmp_path / "copy")
        os.replace(tmp_path / "copy", target)
    with caplog.at_level("WARNING", logger="kneedae"):
        again = codegen.Libraries(folder=tmp_path).build("one", [small])
    assert again is not None and float(again["kneedae_test_f"](5.0)) == 10.0
    assert any("built for another model's structure" in r.getMessage() for r in caplog.records)


def _fake_compiler(tmp_path):
    """A 'compiler' that starts a child (as gcc starts cc1) and hangs; the child's pid in a file."""
    script = tmp_path / "fakecc"
    script.write_text(textwrap.dedent(f"""\
        #!{sys.executable}
        import subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep({4 * HANG_GUARD_S})"])
        open({str(tmp_path / 'child.pid')!r}, "w").write(str(child.pid))
        time.sleep({4 * HANG_GUARD_S})
        """))  # longer than any wait for its end: only a kill ends it in time
    script.chmod(0o755)
    return script


def _dead(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:  # a zombie is dead too (its parent, killed, cannot reap it; init will)
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"
    except OSError:
        return True


@pytest.mark.slow
def test_a_hung_compilers_whole_process_group_is_killed_at_the_timeout(tmp_path, monkeypatch, caplog):
    script = _fake_compiler(tmp_path)
    monkeypatch.setenv("CC", str(script))
    monkeypatch.setenv(codegen.TIMEOUT_ENV, "1")
    x = ca.SX.sym("x")
    with caplog.at_level("WARNING", logger="kneedae"):
        assert codegen.Libraries(folder=tmp_path / "cache").build("hang", [ca.Function("kneedae_h", [x], [x])]) is None
    child = int((tmp_path / "child.pid").read_text())
    deadline = time.monotonic() + HANG_GUARD_S
    while not _dead(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _dead(child)  # the compiler's own child, not only the driver
    assert any("did not finish within 1 s" in r.getMessage() for r in caplog.records)
    assert not [p for p in (tmp_path / "cache").iterdir() if p.name.endswith(".partial")]


@pytest.mark.slow
def test_a_compiler_dies_with_the_run_that_started_it(tmp_path):
    script = _fake_compiler(tmp_path)
    env = {**os.environ, "CC": str(script), codegen.TIMEOUT_ENV: "100", codegen.CACHE_ENV: str(tmp_path / "cache"),
           codegen.AFTER_ENV: "0"}  # compiling before the first step, as a long run does
    proc = subprocess.Popen([sys.executable, "-m", "kneedae", "simulate", *SHORT, "--no-plots", "--out",
                             str(tmp_path / "o")], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + HANG_GUARD_S
    while not (tmp_path / "child.pid").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    child = int((tmp_path / "child.pid").read_text())
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    # the run's one line (after, with a cold cache, the one that says it compiles, which it was doing)
    lines = [line for line in err.splitlines() if not line.startswith("kneedae: compiling ")]
    assert proc.returncode == 143 and len(lines) == 1 and "terminated by SIGTERM" in lines[0], err
    deadline = time.monotonic() + HANG_GUARD_S
    while not _dead(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _dead(child)


@pytest.mark.slow
@pytest.mark.parametrize("name,status", [("SIGTERM", 143), ("SIGHUP", 129)])
def test_sigterm_and_sighup_stop_simulate_as_ctrl_c_does(tmp_path, name, status):
    out = tmp_path / "o"
    assert main(["simulate", *SHORT, "--out", str(out), "--no-plots"]) == 0
    earlier = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = subprocess.Popen([sys.executable, "-m", "kneedae", "simulate", "--t-end", "120", "--dt", "1e-4",
                             "--no-plots", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    # Inside the run: its staging folder, made before the work, exists (a wait up to a timeout, not a guess of
    # how long the run takes; 120 s of motion are 1.2 million steps, far more than the signal's way there).
    deadline = time.monotonic() + HANG_GUARD_S
    while not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")] and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be signalled"
    proc.send_signal(getattr(signal, name))
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == status
    assert err == f"kneedae: terminated by {name}; this run's files were not written (the earlier trajectory.csv, " \
                  f"summary.json in {out} kept)\n"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs")
@pytest.mark.parametrize("command", [["simulate", "--config", "F"], ["sweep", "F"], ["fit", "F"],
                                     ["fit", "t.csv", "--experiment", "F"],
                                     ["simulate", "--set", "femur.points=F"],
                                     ["simulate", "--set", "load.shape=table", "--set", "load.table=F"]])
def test_a_fifo_given_as_an_input_is_one_line_not_a_hang(tmp_path, monkeypatch, capsys, command):
    monkeypatch.chdir(tmp_path)
    os.mkfifo("F")
    Path("t.csv").write_text("t,force_MC\n0.01,1\n0.02,2\n")
    assert main([*command, "--out", "o"]) == 2  # returns at once: nothing opens the FIFO
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a FIFO (named pipe), not a regular file; give a file" in err
    assert not (tmp_path / "o").exists()


def test_nesting_beyond_the_limit_is_one_line(tmp_path, capsys):
    deep = "[" * 500 + "]" * 500
    (tmp_path / "p.toml").write_text(f"[body]\nmass = {deep}\n")
    assert main(["simulate", "--config", str(tmp_path / "p.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nested more than 32 deep" in err and "Traceback" not in err
    assert main(["simulate", "--set", f"body.mass={deep}", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == "kneedae: error: parameter body.mass = '<a value of 1000 characters>': tables and lists nested " \
                  "more than 32 deep\n"
    with pytest.raises(kd.ParameterError, match="nested more than 32"):
        kd.load_parameters(overrides=[f"friction.mu={'[' * 40}{']' * 40}"])
    assert kd.load_parameters(overrides=["friction.mu=0.02"]) is not None


@pytest.mark.parametrize("table,key", [
    ({"dist": "lognormal", "mean": 1.0, "sd": 1e160}, "sd = 1e+160"),
    ({"dist": "normal", "mean": 0.01, "sd": 1e308}, "sd = 1e+308"),
    ({"dist": "uniform", "lower": -1e308, "upper": 1e308}, "upper = 1e+308"),
])
def test_a_distribution_whose_draws_overflow_is_refused_by_name(table, key):
    with pytest.raises(kd.SpecError) as info:
        sw.parse_spec({"sample": {"n": 4, "seed": 1, "friction.mu": table}})
    assert f"sample.friction.mu.{key}" in str(info.value) and "overflow a floating-point number" in str(info.value)
    ok = sw.parse_spec({"sample": {"n": 4, "seed": 1, "friction.mu": {"dist": "lognormal", "mean": 0.01, "sd": 0.004}}})
    assert np.all(np.isfinite(ok.draws)) and np.all(ok.draws > 0)


@pytest.mark.parametrize("args,needle", [
    (["fit", "t.csv", "--starts", "1000000000"], "argument --starts: expected at most 1000, got '1000000000'"),
    (["fit", "t.csv", "--workers", "100000"], "argument --workers: expected at most 256"),
    (["sweep", "s.toml", "--workers", "100000"], "argument --workers: expected at most 256"),
])
def test_counts_have_an_upper_bound(tmp_path, monkeypatch, capsys, args, needle):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(args)
    err = capsys.readouterr().err
    assert info.value.code == 2 and needle in err and err.count("\n") == 1


def test_fit_counts_are_bounded_in_python_too():
    from kneedae.fitting.fit import _check_options

    with pytest.raises(kd.OptionError, match="starts = 1000000000: must be a whole number from 1 to 1000"):
        _check_options(10, 1.0, "trust-region", 10**9, 1, 0, None)


@pytest.mark.parametrize("option", ["rtol", "atol"])
def test_tolerances_below_round_off_are_refused_with_the_bound(option):
    with pytest.raises(kd.OptionError, match=fr"{option} must lie in \[1e-14, 1\), got 1e-300"):
        kd.make_solver("idas", **{option: 1e-300})
    assert kd.make_solver("idas", **{option: 1e-14}).settings.rtol > 0


def test_a_run_larger_than_the_free_memory_is_refused_before_work(monkeypatch):
    from kneedae import schema

    monkeypatch.setattr(schema, "available_memory", lambda: 2.0 * 2**30)
    problem = schema.steps_problem(0.2, 2e-8, 4)
    assert problem is not None and "which need about 5.81 GiB of memory" in problem and "2 GiB free" in problem
    assert schema.steps_problem(0.2, 1e-4, 4) is None


def test_a_run_without_preload_presses_in_and_is_no_lift_off(paper):
    """With ligaments.initial_strain = 0 the run starts at N = 0 (no ligament tension) and the load presses
    the bones together: every method completes, N rising as IDAS's does."""
    params = paper.updated({"ligaments.initial_strain": 0.0})
    idas = kd.simulate(params, method="idas")
    for method in ("generalized-alpha", "newmark"):
        sol = kd.simulate(params, method=method)
        assert sol.complete and sol.N[0] == pytest.approx(0.0, abs=1e-9) and sol.N.max() > 400
        assert sol.N.max() == pytest.approx(idas.N.max(), rel=2e-3)
    # A run whose contact force is clearly negative at the start still cannot start.
    from kneedae.model import EVENTS
    from kneedae.solvers.events import at_start, event_crossings

    assert at_start(EVENTS[0], -1.0) and not at_start(EVENTS[0], -1e-12) and not at_start(EVENTS[0], 0.0)
    crossed = event_crossings(EVENTS[:1], np.array([[0.0], [0.0], [5.0], [-0.1]]))
    assert crossed[:, 0].tolist() == [False, False, True]


@pytest.mark.slow
def test_a_lift_off_against_the_forces_trend_is_retried_and_not_reported_as_physics():
    """The Blankevoort preset with mu = 0.3 under Newmark's single linearisation at dt = 1e-3 s: N jumps from
    60 N through zero in one step at 0.115 s, where IDAS keeps N >= 59.8 N. A run at a quarter of the step
    keeps contact, so the run ends as step-size (with the step to use), not as a lift-off."""
    params = kd.preset("blankevoort").updated({"friction.mu": 0.3, "simulation.dt": 1e-3, "simulation.t_end": 0.12})
    sol = kd.simulate(params, method="newmark-linearised", on_failure="return")
    assert sol.termination.cause == "step-size" and "not a lift-off: use simulation.dt=0.00025" in sol.error
    assert not [e for e in sol.events if e.cause == "lift-off"]
    idas = kd.simulate(params, method="idas")
    assert idas.complete and idas.N.min() > 59


STIFF = {"friction.mu": 0.3, "friction.slip_velocity": 1e-5, "simulation.t_end": 0.01}


def test_a_run_beyond_its_budget_of_step_retries_stops_with_a_line(paper, monkeypatch):
    """Stiff friction halves steps from its first milliseconds; with the budget made tiny the run stops
    there, cause stall, where the budget is spent (counted in steps, so always at the same step)."""
    from kneedae.solvers import control

    monkeypatch.setattr(control, "RETRY_ALLOWANCE", 10)
    monkeypatch.setattr(control, "RETRIES_PER_STEP", 0)
    sol = kd.simulate(paper.updated(STIFF), on_failure="return")
    assert sol.status is kd.Status.FAILED and sol.termination.cause == "stall"
    assert sol.stats["step_retries"] == 11 and "beyond the budget" in sol.error and "method='idas'" in sol.error
    again = kd.simulate(paper.updated(STIFF), on_failure="return")
    assert again.termination.time == sol.termination.time
    monkeypatch.undo()
    assert kd.simulate(paper.updated(STIFF)).complete  # the real budget lets the run through


class _Terminal(__import__("io").StringIO):
    def isatty(self):
        return True


def test_a_long_run_shows_its_progress_on_a_terminal_only(paper, monkeypatch):
    from kneedae.solvers import watch

    monkeypatch.setattr(watch, "SHOW_AFTER", 0.0)
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    kd.simulate(paper, t_end=0.05)
    shown = terminal.getvalue()
    assert "simulate [" in shown and "/500 steps" in shown and shown.endswith("\n")
    log = __import__("io").StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    kd.simulate(paper, t_end=0.05)
    assert log.getvalue() == ""


@pytest.mark.slow
def test_what_a_run_killed_with_9_leaves_is_removed_by_the_next_run(tmp_path):
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "kneedae", "simulate", "--t-end", "30", "--no-plots", "--out",
                             str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + HANG_GUARD_S
    while not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")] and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    left = [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    assert len(left) == 1 and left[0].name.startswith(f".o.{proc.pid}.")
    assert main(["simulate", *SHORT, "--no-plots", "--out", str(out)]) == 0
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".partial")]
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trajectory.csv"]


def test_simulate_stops_at_its_wall_time_limit_in_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", "--t-end", "30", "--no-plots", "--max-time", "0.3", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err == "kneedae: stopped at the time limit of 0.3 s (--max-time; raise it, or a larger --dt); this run's " \
                  "files were not written\n"
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


@pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="--max-time needs SIGALRM")
@pytest.mark.parametrize("swallowed_by", ["a call that clears it", "a call that turns it into a SystemError",
                                          "a call after the march that clears it"])
def test_a_time_limit_a_c_call_swallowed_still_stops_the_run(tmp_path, capsys, monkeypatch, swallowed_by):
    """The limit's signal can land inside a C function that calls Python (CasADi's conversions of numpy arrays,
    building the model): one that clears the exception and goes on, or one that returns "a result with an
    exception set", a SystemError. Either way the run stops at the limit in one line, where it would otherwise run
    on to a complete run (exit 0) or end in that SystemError's traceback (at --max-time 1-9 ms, 1 run in 4 and 2 in
    35)."""
    solver_type = type(kd.make_solver())
    real = solver_type.solve

    def limit():
        try:
            signal.raise_signal(signal.SIGALRM)  # the limit, here rather than after a wall time
        except KeyboardInterrupt as err:
            if swallowed_by == "a call that turns it into a SystemError":
                raise SystemError("<method 'get' of 'dict' objects> returned a result with an exception set") from err

    def solve(self, *args, **kwargs):
        if swallowed_by == "a call after the march that clears it":  # no march left to raise it
            sol = real(self, *args, **kwargs)
            limit()
            return sol
        limit()
        return real(self, *args, **kwargs)

    monkeypatch.setattr(solver_type, "solve", solve)
    out = tmp_path / "o"
    assert main(["simulate", "--t-end", "0.01", "--no-plots", "--max-time", "60", "--out", str(out)]) == 1
    assert capsys.readouterr().err == ("kneedae: stopped at the time limit of 60 s (--max-time; raise it, or a "
                                       "larger --dt); this run's files were not written\n")
    assert not out.exists() and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_a_stop_signal_a_call_swallowed_after_the_march_still_stops_the_run(tmp_path, capsys, monkeypatch):
    solver_type = type(kd.make_solver())
    real = solver_type.solve

    def solve(self, *args, **kwargs):
        sol = real(self, *args, **kwargs)
        try:
            signal.raise_signal(signal.SIGTERM)
        except KeyboardInterrupt:  # as a C call that clears the exception and goes on
            pass
        return sol

    monkeypatch.setattr(solver_type, "solve", solve)
    out = tmp_path / "o"
    assert main(["simulate", "--t-end", "0.01", "--no-plots", "--out", str(out)]) == 143
    err = capsys.readouterr().err
    assert err.startswith("kneedae: terminated by SIGTERM") and err.count("\n") == 1 and not out.exists()


@pytest.mark.slow
def test_sigterm_stops_a_fit_inside_its_compiled_calls_in_one_line(tmp_path):
    """A signal that arrives inside a CasADi call comes back as CasADi's RuntimeError: still one line, the
    signal's exit status, and the earlier fit kept."""
    targets = Path(__file__).resolve().parents[2] / "studies" / "fit_targets.csv"
    out = tmp_path / "f"
    assert main(["fit", str(targets), "--out", str(out), "--no-plots"]) == 0
    earlier = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = subprocess.Popen([sys.executable, "-m", "kneedae", "fit", str(targets), "--starts", "400", "--no-plots",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # 400 starts take about 90 s; 6 s in, the fit is in them, mostly inside IPOPT (its meter, on a pipe, draws only
    # its last line, so there is no word of its own to wait for). Wherever the signal lands, the run must stop alike.
    time.sleep(6)
    assert proc.poll() is None, "the fit ended before it could be signalled"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    last = err.strip().splitlines()[-1]
    assert proc.returncode == 143 and last.startswith("kneedae: terminated by SIGTERM") and "Traceback" not in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier
