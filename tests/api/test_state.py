"""Explicit state: a bounded cache of built models that can be cleared, CasADi's messages held per
thread, one error base, and no global side effect of importing kneedae."""

import io
import re
import subprocess
import sys
import threading

import pytest

import kneedae as kd
from kneedae import messages


def test_the_cache_is_bounded_and_drops_what_was_derived_from_a_model(paper):
    cache = kd.Cache(max_models=2)
    structures = [paper, paper.updated({"load.shape": "half-sine"}), paper.updated({"load.shape": "rectangular"})]
    models = [cache.model(p) for p in structures]
    assert len(cache) == 2
    assert cache.model(structures[2]) is models[2] and cache.model(structures[1]) is models[1]
    assert cache.model(structures[0]) is not models[0]  # the least recently used went first
    model = cache.model(paper.updated({"friction.mu": 0.03}))  # other numbers, same structure: same model
    assert model is cache.model(paper)
    kd.make_solver("newmark", compiled=False).solve(model, paper, t_end=0.001)
    assert model.artifact("nothing-built-under-this-key", lambda: 1) == 1
    cache.clear()
    assert len(cache) == 0 and cache.model(paper) is not model
    with pytest.raises(ValueError):
        kd.Cache(max_models=0)


def test_the_default_cache_serves_simulate_and_can_be_cleared(paper):
    model = kd.get_model(paper)
    assert kd.default_cache().model(paper) is model
    kd.clear_cache()
    assert kd.get_model(paper) is not model
    assert kd.simulate(paper, t_end=0.001).complete


def test_messages_are_held_for_the_calling_thread_only(capsys):
    seen_elsewhere = []

    def other():
        print("from another thread", file=sys.stderr)
        seen_elsewhere.append(True)

    with messages.held() as buffer:
        print("held", file=sys.stderr)
        thread = threading.Thread(target=other)
        thread.start()
        thread.join()
    assert buffer.getvalue() == "held\n" and seen_elsewhere
    assert capsys.readouterr().err == "from another thread\n"
    assert not isinstance(sys.stderr, messages._ThreadFilter)  # put back once no thread holds


def test_an_idas_failure_prints_nothing(paper, capsys):
    sol = kd.simulate(paper, method="idas", max_num_steps=20, on_failure="return")
    assert sol.status is kd.Status.FAILED and "IDA_TOO_MUCH_WORK" in sol.error
    assert capsys.readouterr().err == ""


def test_every_error_on_purpose_has_one_base():
    for cls in (kd.ParameterError, kd.SimulationError, kd.OptionError, kd.FitError, kd.TargetError, kd.SweepError,
                kd.SpecError, kd.SweepAborted, kd.SweepInterrupted):
        assert issubclass(cls, kd.KneedaeError)
    with pytest.raises(kd.KneedaeError, match="^file missing.toml: cannot read"):
        kd.load_parameters("missing.toml")
    with pytest.raises(kd.OptionError, match="unknown method 'euler'"):
        kd.make_solver("euler")
    with pytest.raises(kd.OptionError, match=r"rtol must lie in \[1e-14, 1\)"):
        kd.make_solver("idas", rtol=2.0)
    with pytest.raises(kd.OptionError, match=r"^atol must lie in \[1e-14, 1\), got -1$"):
        kd.make_solver("newmark", atol=-1)
    for bad in (42, True, [1.0]):  # not a parameter set nor a path: one of kneedae's errors, naming the value
        with pytest.raises(kd.OptionError, match=rf"^params = {re.escape(repr(bad))}: expected a Parameters"):
            kd.simulate(bad)
        with pytest.raises(kd.ParameterError, match=rf"^file {re.escape(repr(bad))}: expected the path"):
            kd.load_parameters(bad)


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_importing_kneedae_leaves_matplotlib_and_stderr_alone(tmp_path):
    code = ("import matplotlib, sys; before = matplotlib.get_backend(); stream = sys.stderr\n"
            "import kneedae, kneedae.plots, kneedae.cli\n"
            "sol = kneedae.simulate(t_end=0.001)\n"
            "kneedae.plots.save_plots(sol, sys.argv[1])\n"
            "assert matplotlib.get_backend() == before, (before, matplotlib.get_backend())\n"
            "assert sys.stderr is stream\n"
            "assert 'matplotlib.pyplot' not in sys.modules\n")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                          env={"MPLBACKEND": "svg", "PATH": ""})
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["contact_vs_flexion.png", "ligament_forces.png",
                                                           "motion.png"]


def test_the_progress_meter_draws_only_on_a_terminal():
    from kneedae.progress import Progress

    log = io.StringIO()
    meter = Progress(4, "sweep", unit="case", stream=log)  # a StringIO is not a terminal
    for _ in range(4):
        meter.advance()
    assert log.getvalue().count("\n") == 1 and "4/4 cases" in log.getvalue() and "\r" not in log.getvalue()
    tty = io.StringIO()
    meter = Progress(3, "study", stream=tty, interactive=True, interval=0.0)
    meter.advance(3)
    assert tty.getvalue().count("\r") >= 2 and tty.getvalue().endswith("\n")
