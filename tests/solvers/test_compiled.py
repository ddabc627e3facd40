"""The compiled path: same results as the CasADi virtual machine, a disk cache shared between
processes, failures detected, and a fallback without a C compiler."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import kneedae as kd
from kneedae import codegen
from kneedae.cli import main

ROOT = Path(__file__).resolve().parents[2]
needs_compiler = pytest.mark.skipif(codegen.find_compiler() is None or not codegen.compile_enabled(),
                                    reason="no C compiler, or KNEEDAE_COMPILE=0")


def _relative_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference of each column, relative to the column's largest magnitude."""
    scale = np.maximum(np.max(np.abs(b), axis=0), 1e-300)
    return float(np.max(np.abs(a - b) / scale))


@needs_compiler
def test_compiled_newmark_matches_uncompiled(paper, model):
    fast = kd.make_solver("newmark", compiled=True, compile_after=0).solve(model, paper)
    slow = kd.make_solver("newmark", compiled=False).solve(model, paper)
    assert fast.stats["compiled"] and not slow.stats["compiled"]
    assert fast.stats["steps_redone"] == 0
    # One step Function, compiled or on CasADi's virtual machine (no fused multiply-add): the same bits.
    for name in ("q", "s", "N", "v", "a", "outputs"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    assert fast.stats["max_newton_residual"] == slow.stats["max_newton_residual"]


@needs_compiler
def test_compiled_linearised_matches_uncompiled(paper, model):
    # suspect (its error, 0.25 deg, does not fall with h): the two are compared, not trusted
    fast = kd.make_solver("newmark-linearised", compile_after=0).solve(model, paper, t_end=0.05, on_failure="return")
    slow = kd.make_solver("newmark-linearised", compiled=False).solve(model, paper, t_end=0.05, on_failure="return")
    assert fast.stats["compiled"]
    assert _relative_gap(fast.outputs, slow.outputs) <= 1e-12


@needs_compiler
def test_compiled_idas_matches_uncompiled(paper, model):
    fast = kd.make_solver("idas", rtol=1e-6, atol=1e-8, compiled=True).solve(model, paper)
    slow = kd.make_solver("idas", rtol=1e-6, atol=1e-8, compiled=False).solve(model, paper)
    # The Jacobian is summed in another order, and IDAS's steps follow the floating-point path: the same steps here
    # (562), a few apart where that path differs; a wrong Jacobian would cost many more. The trajectories agree to
    # well within the tolerance both were held to (measured 4e-10 apart; a change of rtol by 1e-15 moves them 7e-9).
    # (The trajectory's columns: the constraint residuals are round-off themselves in both runs.)
    assert abs(fast.stats["steps"] - slow.stats["steps"]) <= 0.02 * slow.stats["steps"]
    assert _relative_gap(fast.trajectory(), slow.trajectory()) <= 1e-7


@needs_compiler
@pytest.mark.slow
def test_unconverged_steps_are_found_by_their_residual_and_halved(paper, model):
    """With max_iter = 3 many steps need a fourth Newton iteration: the Newton solve returns them
    unconverged, the residual check catches every one, and each is redone as two half steps, the
    same way compiled or not (the error estimate's marches, not the subject, are left out)."""
    options = {"max_iter": 3, "error_estimate": False}
    fast = kd.make_solver("newmark", compile_after=0, **options).solve(model, paper, on_failure="return")
    slow = kd.make_solver("newmark", compiled=False, **options).solve(model, paper, on_failure="return")
    # The uneven steps feed Newmark's undamped period-2h mode in N (17 N): its self-check says so.
    assert fast.status is slow.status is kd.Status.SUSPECT and fast.termination.cause == "self-check"
    assert fast.stats["steps_redone"] > 100 and fast.stats["steps_redone"] == slow.stats["steps_redone"]
    assert fast.stats["step_retries"] == slow.stats["step_retries"] > 0
    assert fast.stats["max_newton_residual"] <= 1e-14  # every accepted step converged
    assert _relative_gap(fast.outputs, slow.outputs) <= 1e-12
    for compiled in (True, False):  # two iterations are too few anywhere: the run stops, it is not wrong
        with pytest.raises(kd.SimulationError) as info:
            kd.make_solver("newmark", max_iter=2, compiled=compiled, compile_after=0).solve(model, paper, t_end=0.01)
        assert info.value.cause == "newton"


@needs_compiler
def test_compiled_run_still_stops_at_lift_off(paper, model):
    pulling = paper.updated({"load.direction": [0.0, -1.0], "load.peak": 2000.0})
    causes = {}
    for compiled in (True, False):
        with pytest.raises(kd.SimulationError) as info:
            kd.make_solver("newmark", compiled=compiled, compile_after=0).solve(model, pulling)
        causes[compiled] = (info.value.cause, info.value.time)
    assert causes[True] == causes[False] and causes[True][0] in ("lift-off", "domain")


SCRIPT = """
import json, sys
import kneedae as kd
from kneedae import codegen
overrides = json.loads(sys.argv[1])
sol = kd.simulate(overrides=overrides, t_end=0.01)
print(json.dumps({"stats": kd.default_cache().libraries.stats, "compiled": sol.stats["compiled"],
                  "N": sol.N.tolist()}))
"""


def _run(cache: Path, overrides: dict | None = None, **env) -> tuple[dict, str]:
    environ = {**os.environ, "KNEEDAE_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT), "KNEEDAE_COMPILE_AFTER": "0",
               **env}
    environ.pop("KNEEDAE_COMPILE", None)
    done = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(overrides or {})], env=environ,
                          capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def _libraries(cache: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in cache.glob("*.so")}


@needs_compiler
@pytest.mark.slow
def test_cache_is_reused_by_a_second_process_and_rebuilt_for_a_new_structure(tmp_path):
    cache = tmp_path / "cache"
    first, _ = _run(cache)
    # (the march computes the outputs too: one library for the default run)
    assert first["compiled"] and first["stats"]["compiled"] >= 1 and first["stats"]["loaded"] == 0
    libraries = _libraries(cache)
    assert len(libraries) == first["stats"]["compiled"]
    records = {p.name for p in cache.glob("*.so.sha256")}
    assert records == {f"{name}.sha256" for name in libraries}  # each library's size and hash beside it
    # no temporary files left; the march's library is also indexed by its recipe
    assert not [p for p in cache.iterdir() if p.suffix not in (".so", ".sha256", ".recipe")]
    assert len(list(cache.glob("*.recipe"))) >= 1

    second, _ = _run(cache)
    assert second["stats"] == {"compiled": 0, "loaded": first["stats"]["compiled"]}
    assert _libraries(cache) == libraries  # nothing written again
    assert second["N"] == first["N"]

    # Another structure (a fifth ligament) is other code: compiled anew, the old libraries kept.
    fifth = {"ligaments.OBL.stiffness": 1e7, "ligaments.OBL.tibia": [0.0, 0.17], "ligaments.OBL.femur": [0.0, 0.02]}
    third, _ = _run(cache, fifth)
    assert third["stats"]["compiled"] >= 1
    now = _libraries(cache)
    assert set(libraries) < set(now) and all(now[k] == v for k, v in libraries.items())
    # Other numbers with the same structure reuse the code.
    fourth, _ = _run(cache, {"friction.mu": 0.02, "body.mass": 50.0})
    assert fourth["stats"]["compiled"] == 0 and fourth["N"] != first["N"]


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_without_a_compiler_one_line_and_the_same_results(tmp_path, paper):
    result, stderr = _run(tmp_path / "cache", CC="/nonexistent/kneedae-cc")
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "running uncompiled" in lines[0] and "kneedae-cc" in lines[0], stderr
    assert not result["compiled"] and result["stats"] == {"compiled": 0, "loaded": 0}
    reference = kd.make_solver(compiled=False).solve(kd.get_model(paper), paper, t_end=0.01)  # the default method
    np.testing.assert_allclose(result["N"], reference.N, rtol=1e-12)


def test_compile_switches(monkeypatch, tmp_path, paper, model):
    monkeypatch.setenv("KNEEDAE_COMPILE", "0")
    solver = kd.make_solver("newmark")  # the environment is read once, here
    monkeypatch.delenv("KNEEDAE_COMPILE")
    sol = solver.solve(model, paper, t_end=0.001)
    assert not sol.stats["compiled"] and sol.settings["compiled"] is False
    assert main(["simulate", "--no-compile", "--no-plots", "--t-end", "0.001", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["settings"]["compiled"] is False and summary["stats"]["compiled"] is False


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("KNEEDAE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codegen.cache_dir() == tmp_path / "xdg" / "kneedae"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert codegen.cache_dir() == Path.home() / ".cache" / "kneedae"
    monkeypatch.setenv("KNEEDAE_CACHE_DIR", str(tmp_path / "mine"))
    assert codegen.cache_dir() == tmp_path / "mine"


SIGNATURE = {"recipe_test_f": (((1, 1),), ((1, 1),))}


@needs_compiler
def test_a_library_is_found_by_its_recipe_without_building_its_functions(tmp_path):
    import casadi as ca

    x = ca.SX.sym("x")
    built = []

    def make():
        built.append(1)
        return [ca.Function("recipe_test_f", [x], [2 * x + 1])]

    def find(recipe=b"one"):
        return codegen.Libraries(tmp_path).build_from_recipe("recipe_test", recipe, SIGNATURE, make)

    assert float(find()["recipe_test_f"](3)) == 7 and built == [1]
    assert float(find()["recipe_test_f"](3)) == 7 and built == [1]  # another process's view: not built again
    assert float(find(b"two")["recipe_test_f"](3)) == 7 and built == [1, 1]  # another recipe: built
    for damage in (b"0" * 24, b"\xff" * 30):  # a stale or a damaged index: built, and found by its source
        for index in tmp_path.glob("*.recipe"):
            index.write_bytes(damage)
        libraries = codegen.Libraries(tmp_path)
        found = libraries.build_from_recipe("recipe_test", b"one", SIGNATURE, make)
        assert float(found["recipe_test_f"](3)) == 7 and libraries.stats == {"compiled": 0, "loaded": 1}
    assert built == [1, 1, 1, 1]
    assert float(find()["recipe_test_f"](3)) == 7 and built == [1, 1, 1, 1]  # the index written again
    # A library of the index whose Functions have other shapes than asked for is not used: built again.
    other = {"recipe_test_f": (((2, 1),), ((2, 1),))}
    libraries = codegen.Libraries(tmp_path)
    assert libraries.build_from_recipe("recipe_test", b"one", other, make) is not None and built == [1, 1, 1, 1, 1]


def test_a_march_states_the_shapes_of_the_functions_it_builds(paper, monkeypatch):
    """The shapes a march checks a library of its recipe against are those of the Functions it builds (else
    every process would build them again)."""
    from kneedae.solvers.marcher import Marcher

    model = kd.get_model(paper)
    step = kd.make_solver("newmark").step_function(model)
    stated = {}
    monkeypatch.setattr(codegen.Libraries, "build_from_recipe",
                        lambda self, kind, recipe, signatures, make: stated.update(signatures))  # nothing compiled
    marcher = Marcher(step, model.outputs, codegen.Libraries(), 0, "shape_test")
    assert not marcher.compiled
    built = {f.name(): codegen.signature(f) for f in (marcher.function(size) for size in codegen.SIZES)}
    assert len(stated) == len(codegen.SIZES) and stated == built


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
@needs_compiler
def test_a_march_runs_on_the_virtual_machine_until_its_limit_then_compiled_to_the_same_bits(tmp_path, paper,
                                                                                           monkeypatch):
    """Compiling pays only past some steps: below ``compile_after`` nothing is compiled, past it the march
    compiles between two of its pieces and goes on compiled, and the numbers are those of a run that never
    compiles. The steps are counted over the processes of one cache folder (its tally), so that short runs in
    new processes compile once they have passed the limit together; a later process finds the library and runs
    compiled from its first step."""
    monkeypatch.setattr(codegen, "COMPILE_AFTER_SECONDS", float("inf"))  # steps alone decide here
    libraries = codegen.Libraries(tmp_path)
    model = kd.KneeModel(paper, libraries=libraries)
    never = kd.make_solver("generalized-alpha", compiled=False).solve(model, paper, t_end=0.1)  # 1000 steps
    short = kd.make_solver("generalized-alpha", compile_after=6000).solve(model, paper, t_end=0.1)
    assert not short.stats["compiled"] and libraries.stats == {"compiled": 0, "loaded": 0}
    # Another process (a Libraries of its own on the same folder) counts on from the first's 1750 steps (1000 and
    # the estimate's 500 + 250): 3500 after its first run, 4500 after its second's first piece.
    other = kd.KneeModel(paper, libraries=codegen.Libraries(tmp_path))
    solver = kd.make_solver("generalized-alpha", compile_after=4500)
    first = solver.solve(other, paper, t_end=0.1)
    assert not first.stats["compiled"] and other.libraries.stats["compiled"] == 0
    switched = solver.solve(other, paper, t_end=0.1)
    assert switched.stats["compiled"] and other.libraries.stats["compiled"] == 1
    for sol in (short, first, switched):
        for name in ("q", "s", "N", "v", "a", "outputs"):
            np.testing.assert_array_equal(getattr(sol, name), getattr(never, name), err_msg=name)
        assert sol.error_estimate == never.error_estimate
    later = kd.KneeModel(paper, libraries=codegen.Libraries(tmp_path))  # another process's view of the cache
    again = kd.make_solver("generalized-alpha", compile_after=10**9).solve(later, paper, t_end=0.1)
    assert again.stats["compiled"] and later.libraries.stats == {"compiled": 0, "loaded": 1}
    np.testing.assert_array_equal(again.outputs, never.outputs)


def test_the_tally_of_steps_on_the_virtual_machine_is_a_hint(tmp_path, monkeypatch):
    """A recipe's tally counts its steps over one folder's processes; a damaged one counts from zero; one process
    compiles, the one that holds the tally's lock (a stale lock is taken over); a build that fails marks the
    tally, so that a failing compiler is not tried by every later process for a day; steps a process cannot
    write are still counted by it."""
    monkeypatch.setattr(codegen, "COMPILE_AFTER_SECONDS", float("inf"))
    monkeypatch.setattr(codegen, "find_compiler", lambda: ["cc"])  # keys the files; nothing is compiled
    builds = []
    monkeypatch.setattr(codegen.Libraries, "build_from_recipe",
                        lambda self, kind, recipe, signatures, make: builds.append(kind))  # a failed build: None
    folder = tmp_path / "not yet made"

    def process(after=100, where=folder):  # a new process's view of the folder
        return codegen.WhenItPays(codegen.Libraries(where), "tally_test", b"recipe", {}, list, after)

    first = process()
    first.ran(30, 0.01)
    first.ran(30, 0.01)
    tally = codegen.Libraries(folder).tally_path("tally_test", b"recipe")
    assert tally is not None and tally.read_text().split()[0] == "60" and not builds
    second = process()
    second.ran(30, 0.01)
    assert not builds and tally.read_text().split()[0] == "90"
    import fcntl

    lock = os.open(tally.with_name(tally.name + ".lock"), os.O_WRONLY | os.O_CREAT)
    fcntl.flock(lock, fcntl.LOCK_EX)  # another process compiles it now
    second.ran(30, 0.01)  # 120: past the limit of 100, but not this process's to compile
    assert not builds and tally.read_text().split()[0] == "90"
    os.close(lock)  # that process ended (its kernel lock with it, however it ended)
    second.ran(1, 0.0)
    assert builds == ["tally_test"] and second.functions is None
    assert tally.read_text().split()[0] == "failed"  # the build failed: nobody tries for a day
    second.ran(500, 1.0)
    process().ran(500, 1.0)
    assert builds == ["tally_test"]
    tally.write_text(f"failed {time.time() - 2 * codegen.TALLY_FAILED_SECONDS}\n")  # two days ago: counted again
    for damaged in (None, b"", b"garbage", b"-5 0.1", b"12 nan", b"\xff\xfe"):
        if damaged is not None:
            tally.write_bytes(damaged)
        third = process()
        third.ran(99, 0.0)
        assert builds == ["tally_test"] and tally.read_text().split()[0] == "99", damaged
    process(after=None).ran(10**6, 10.0)  # never compiled: not counted
    assert tally.read_text().split()[0] == "99"
    assert process(after=0).functions is None and builds == ["tally_test"] * 2  # at once, whatever the tally
    tally.write_text("123456789 0.123456789\n")
    codegen._write_tally(tally, 5, 0.1)  # a shorter line over a longer one: read back alone, whatever the moment
    assert len(tally.read_bytes()) == codegen.TALLY_WIDTH + 1 and codegen._read_tally(tally).steps == 5
    (tmp_path / "a file").write_text("")
    unwritable = process(where=tmp_path / "a file" / "cache")  # its steps are its own: still counted
    unwritable.ran(60, 0.0)
    unwritable.ran(60, 0.0)
    assert builds == ["tally_test"] * 3
    # The limit passed at the first step of a folder not made yet: the lock is taken there, one process compiles.
    fresh = tmp_path / "fresh"
    lock = codegen.Libraries(fresh).tally_path("tally_test", b"recipe").with_name(tally.name + ".lock")
    with codegen._claimed(lock.with_name(tally.name)) as mine:
        assert mine and lock.exists()
        process(where=fresh).ran(500, 0.0)
        assert builds == ["tally_test"] * 3  # the other process waits for this one's library
    # A build that succeeds leaves the tally as it was: the index finds the library from then on.
    monkeypatch.setattr(codegen.Libraries, "build_from_recipe", lambda self, kind, recipe, signatures, make: {})
    process(where=fresh).ran(500, 0.0)
    assert codegen._read_tally(codegen.Libraries(fresh).tally_path("tally_test", b"recipe")) == codegen._Tally()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
@needs_compiler
def test_a_march_whose_steps_cost_more_compiles_after_its_seconds_on_the_virtual_machine(tmp_path, paper,
                                                                                        monkeypatch):
    """Whatever its steps, a march compiles once it has spent COMPILE_AFTER_SECONDS on the virtual machine (a long
    load table's steps cost a hundred times the paper's): here 0 s, so after its first piece, to the same bits."""
    monkeypatch.setattr(codegen, "COMPILE_AFTER_SECONDS", 0.0)
    libraries = codegen.Libraries(tmp_path)
    model = kd.KneeModel(paper, libraries=libraries)
    never = kd.make_solver("newmark", compiled=False).solve(model, paper, t_end=0.05)
    sol = kd.make_solver("newmark", compile_after=10**9).solve(model, paper, t_end=0.05)
    assert sol.stats["compiled"] and libraries.stats["compiled"] == 1
    np.testing.assert_array_equal(sol.outputs, never.outputs)


def test_compile_after_is_a_whole_number_at_least_zero(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv(codegen.AFTER_ENV, raising=False)
    assert kd.make_solver("newmark").settings.compile_after == codegen.compile_after() == codegen.COMPILE_AFTER
    for bad in (-1, 2.5, True, "10"):
        with pytest.raises(kd.OptionError, match="compile_after"):
            kd.make_solver("newmark", compile_after=bad)
    monkeypatch.setenv(codegen.AFTER_ENV, "20000")
    assert kd.make_solver("newmark").settings.compile_after == 20000
    for bad in ("-5", "1e4", "many"):  # the variable too: one line naming it and its value, nothing written
        monkeypatch.setenv(codegen.AFTER_ENV, bad)
        with pytest.raises(kd.OptionError, match=f"KNEEDAE_COMPILE_AFTER = '{bad}'"):
            kd.make_solver("newmark")
        assert main(["simulate", "--no-plots", "--t-end", "0.001", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"KNEEDAE_COMPILE_AFTER = '{bad}'" in err and "Traceback" not in err
        assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("variable,bad", [("KNEEDAE_COMPILE", "maybe"), ("KNEEDAE_COMPILE_TIMEOUT", "soon"),
                                          ("KNEEDAE_COMPILE_TIMEOUT", "0"), ("KNEEDAE_COMPILE_TIMEOUT", "nan")])
def test_a_compile_variable_that_means_nothing_is_one_line(monkeypatch, tmp_path, capsys, variable, bad):
    """Neither read as its default nor met at a first compilation: refused when a solver is made, and on the command
    line one line naming the variable and the value, exit 2, nothing written."""
    monkeypatch.setenv(variable, bad)
    with pytest.raises(kd.OptionError, match=f"{variable} = '{bad}'"):
        kd.make_solver("newmark")
    assert main(["simulate", "--no-plots", "--t-end", "0.001", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{variable} = '{bad}'" in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()
    if variable == "KNEEDAE_COMPILE_TIMEOUT":  # refused whether or not the solver compiles
        monkeypatch.setenv("KNEEDAE_COMPILE", "0")
        with pytest.raises(kd.OptionError, match=f"{variable} = '{bad}'"):
            kd.make_solver("newmark")
    for good, compiled in (("off", False), ("Yes", True), ("", True)):
        monkeypatch.setenv("KNEEDAE_COMPILE", good)
        monkeypatch.setenv("KNEEDAE_COMPILE_TIMEOUT", "90")
        assert kd.make_solver("newmark").settings.compiled is compiled and codegen.compile_timeout() == 90.0


def test_column_wise_evaluation_is_the_map_to_the_bit_and_takes_no_columns(paper, default_run):
    """codegen.by_columns against Function.map on the solver's interpolant, at 1 and 7 columns, and with none."""
    solver = kd.make_solver("generalized-alpha", compiled=False)
    for times in ([0.05], np.linspace(0.01, 0.19, 7)):
        sampled = solver.sample(default_run, times)
        f = solver.interpolant(kd.get_model(paper))
        grid = default_run.t
        k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, len(grid) - 2)
        N = solver.observed_contact_force(default_run.N.reshape(len(grid), -1))
        ends = [(x[k].T, x[k + 1].T) for x in (default_run.q, default_run.s, N, default_run.v, default_run.a)]
        args = [e[0] for e in ends] + [e[1] for e in ends] + [(np.asarray(times) - grid[k])[None, :],
                                                              np.diff(grid)[k][None, :]]
        mapped = f.map(len(times))(*args)
        for a, b in zip(sampled, mapped):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [np.shape(x) for x in solver.sample(default_run, [])] == [(3, 0), (2, 0), (1, 0), (3, 0)]


def test_pieces_cover_any_count():
    for n in (0, 1, 9, 10, 999, 1000, 2001, 12345):
        parts = codegen.pieces(n)
        assert sum(size for _, size in parts) == n
        assert [start for start, _ in parts] == list(np.cumsum([0] + [size for _, size in parts])[:-1])
        assert all(size in codegen.SIZES for _, size in parts)


@pytest.mark.slow  # three processes, compiling the default libraries into a fresh cache
@needs_compiler
def test_a_damaged_cached_library_is_compiled_again(tmp_path):
    """A truncated library used to crash every later run (SIGBUS while loading it). Its size and hash are
    checked first: it is compiled again, with one line, and the results are the same."""
    cache = tmp_path / "cache"
    first, _ = _run(cache)
    victim = max(cache.glob("*.so"), key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    second, stderr = _run(cache)
    assert second["N"] == first["N"] and second["stats"]["compiled"] == 1
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and victim.name in lines[0] and "damaged" in lines[0] and "bytes" in lines[0]
    third, stderr = _run(cache)
    assert third["stats"] == {"compiled": 0, "loaded": first["stats"]["compiled"]} and stderr.strip() == ""


@pytest.mark.slow  # waits for the hung compiler's time limit
@needs_compiler
def test_a_compiler_that_hangs_is_abandoned(tmp_path):
    """A compiler that does not finish within KNEEDAE_COMPILE_TIMEOUT (default 60 s; 1 s here) is abandoned
    for the uncompiled path, with one line."""
    hang, calls = tmp_path / "cc", tmp_path / "calls"
    hang.write_text(f"#!/bin/sh\necho called >> {calls}\nexec sleep 30\n")
    hang.chmod(0o755)
    result, stderr = _run(tmp_path / "cache", CC=str(hang), KNEEDAE_COMPILE_TIMEOUT="1")
    assert calls.read_text() == "called\n"  # one wait, not one per library: the run stops compiling
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "did not finish within 1 s" in lines[0] and "running uncompiled" in lines[0]
    assert not result["compiled"]


@needs_compiler
def test_a_compilation_is_announced_before_it_runs_and_timed(tmp_path, monkeypatch):
    import time

    import casadi as ca

    x = ca.SX.sym("x")
    f = ca.Function("announce_test_f", [x], [3 * x])
    said: list[str] = []
    compiler_runs: list[float] = []
    real = codegen._compile

    def timed(*args):  # the compiler's own time, as the caller sees it
        start = time.perf_counter()
        real(*args)
        compiler_runs.append(time.perf_counter() - start)

    monkeypatch.setattr(codegen, "_compile", timed)
    first = codegen.Libraries(tmp_path)
    first.on_compile = said.append
    start = time.perf_counter()
    assert float(first.build("announce", [f])["announce_test_f"](2)) == 6
    elapsed = time.perf_counter() - start
    assert said == [f"compiling the model's announce functions into C code, once: later runs load them from {tmp_path}"]
    assert first.stats["compiled"] == 1 and len(compiler_runs) == 1
    assert compiler_runs[0] <= first.compile_seconds <= elapsed  # the compiler's time, within the build's
    again = codegen.Libraries(tmp_path)  # another process: loads the library, compiles nothing, says nothing
    again.on_compile = said.append
    assert float(again.build("announce", [f])["announce_test_f"](2)) == 6
    assert len(said) == 1 and again.compile_seconds == 0 and again.stats["loaded"] == 1


@pytest.mark.slow  # two processes, compiling the default libraries into a fresh cache
@needs_compiler
def test_the_command_line_says_once_that_a_first_run_compiles(tmp_path):
    environ = {**os.environ, "KNEEDAE_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    environ.pop("KNEEDAE_COMPILE", None)
    environ.pop("KNEEDAE_COMPILE_AFTER", None)
    command = [sys.executable, "-m", "kneedae", "simulate", "--t-end", "0.002", "--no-plots",
               "--out", str(tmp_path / "r")]
    # The command line's own main, its seconds guard off (tested on its own above): steps alone decide, not load.
    unguarded = [sys.executable, "-c", "import sys; from kneedae import codegen; codegen.COMPILE_AFTER_SECONDS = "
                 "float('inf'); from kneedae.cli import main; sys.exit(main(sys.argv[1:]))", *command[3:]]
    short = subprocess.run(unguarded, env=environ, capture_output=True, text=True, cwd=tmp_path)
    # 20 steps: below the default compile_after, a run on the virtual machine with nothing to compile or say; the
    # cache holds its tally of those steps alone
    assert short.returncode == 0 and short.stderr == ""
    assert [p.suffix for p in (tmp_path / "cache").iterdir()] == [".tally"]
    environ["KNEEDAE_COMPILE_AFTER"] = "0"
    # stderr a pipe (a log, a script): the run compiles and says nothing, stderr kept for a failure's one line
    piped = subprocess.run(command, env={**environ, "KNEEDAE_CACHE_DIR": str(tmp_path / "piped")},
                           capture_output=True, text=True, cwd=tmp_path)
    assert piped.returncode == 0 and piped.stderr == "" and any((tmp_path / "piped").glob("*.so"))
    code, said = _on_a_terminal(command, environ, tmp_path)  # stderr a terminal: one line says so
    assert code == 0, said
    (line,) = said.splitlines()
    assert line.startswith("kneedae: compiling the model's ") and "into C code, once" in line
    assert str(tmp_path / "cache") in line and "in this run's printed time" in line
    code, said = _on_a_terminal(command, environ, tmp_path)
    assert code == 0 and said == ""  # loaded from the cache: nothing to say


def _on_a_terminal(command: list[str], environ: dict[str, str], cwd: Path) -> tuple[int, str]:
    """The exit status and stderr of ``command`` run with its stderr on a pseudo-terminal, read while it runs (a
    terminal's buffer is a few kB: a child that wrote more would wait on it), within the hang guard."""
    import select

    pty = pytest.importorskip("pty")  # POSIX only
    master, slave = pty.openpty()
    proc = subprocess.Popen(command, env=environ, cwd=cwd, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError:  # EIO: the child's end is closed and read to its end
                    break
                if not chunk:
                    break
                chunks.append(chunk)
            elif proc.poll() is not None and not select.select([master], [], [], 0)[0]:
                break
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    return proc.wait(timeout=10), b"".join(chunks).decode().replace("\r\n", "\n")
