"""The fuzz suite: seeded cases of every input a user gives, each of which must end complete or with one line.

- valid parameter sets around the paper's (tests/cli/fuzzing.py ``physics_case``): every one-step run that
  completes agrees with IDAS within 1 % in peak N and 0.01 deg in minimum flexion, or its self-check
  marks it suspect; IDAS itself never fails on them;
- short intense pulses (1-10 ms, 1-6 kN) at coarse steps (10-40 per pulse, ``intense_pulse_case``),
  judged against IDAS at rtol 1e-10: no complete one-step run is off by more than 0.01 deg in flexion
  or 1 % of a force's peak anywhere in the run (the error estimate marks it suspect first);
- damaged parameter files and ``--set`` values through ``kneedae simulate`` (in this process): exit 0
  with a complete summary.json, or exit 1 or 2 with exactly one line on stderr and, for bad input, no
  summary.json; never a traceback;
- damaged target CSVs (read and checked against the model) and sweep specs (loaded; the small valid ones
  run): accepted, or a KneedaeError whose message is one line.

Every case runs under an alarm, so a hang is a failure naming the case. The fast set runs 100 cases; the
slow set 550 (seeds differ). Compiled code is off (KNEEDAE_COMPILE=0): the many model structures the
damage makes would each be compiled otherwise, and the virtual machine gives the same numbers.
"""

from __future__ import annotations

import json
import re
import signal
from contextlib import contextmanager

import numpy as np
import pytest
from fuzzing import assignment, intense_pulse_cases, parameter_file, physics_case, sweep_spec, targets_csv

import kneedae as kd
from kneedae.cli import main
from kneedae.fitting.targets import checked_targets, read_targets
from kneedae.sweep import load_spec, run_sweep

ALARM_S = 60


class Hang(Exception):
    pass


@contextmanager
def bounded(what: str):
    """Fail, naming ``what``, if the block takes longer than ALARM_S seconds."""
    def ring(signum, frame):
        raise Hang(f"{what}: no answer within {ALARM_S} s")
    previous = signal.signal(signal.SIGALRM, ring)
    signal.alarm(ALARM_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.fixture(autouse=True)
def uncompiled(monkeypatch):
    monkeypatch.setenv("KNEEDAE_COMPILE", "0")


def one_line(err: Exception, what: str) -> None:
    message = str(err)
    assert message and "\n" not in message and "Traceback" not in message, (what, message)


def values_of(params: kd.Parameters) -> dict[str, str]:
    """Every dotted key of ``params`` and its value as TOML."""
    def walk(table, prefix):
        for k, v in table.items():
            if isinstance(v, dict):
                yield from walk(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", json.dumps(v)
    return dict(walk(params.data, ""))


# --- valid cases: the solvers against each other ---------------------------------------------------

def check_physics(paper: kd.Parameters, overrides: dict, what: str) -> str:
    params = paper.updated(overrides)
    model = kd.get_model(params)
    sols = {}
    for method in ("newmark", "generalized-alpha", "idas"):
        sol = kd.make_solver(method, compiled=False).solve(model, params, on_failure="return")
        if sol.termination is not None:
            one_line(sol.termination.error(sol), what)
        sols[method] = sol
    reference = sols.pop("idas")
    assert reference.status is not kd.Status.FAILED, (what, reference.error)
    for method, sol in sols.items():
        if sol.complete:
            assert reference.complete, (what, method, reference.error)
            peak = np.max(reference.N)
            assert abs(np.max(sol.N) - peak) <= 0.01 * peak, (what, method, np.max(sol.N), peak)
            gap = abs(np.min(sol["flexion_deg"]) - np.min(reference["flexion_deg"]))
            assert gap <= 0.01, (what, method, gap)
    return reference.status.value


def check_accuracy(paper: kd.Parameters, overrides: dict, what: str) -> dict[str, str]:
    """Each one-step method's status on a case; a complete run must be within the accuracy limits of the
    truth (IDAS at rtol 1e-10) over the whole run, in flexion and in every force."""
    from kneedae.solvers.accuracy import FLEXION_LIMIT, FORCE_LIMIT, force_columns

    params = paper.updated(overrides)
    model = kd.get_model(params)
    truth = kd.make_solver("idas", rtol=1e-10, atol=1e-12, compiled=False).solve(model, params, on_failure="return")
    statuses = {}
    for method in ("generalized-alpha", "hht", "newmark"):
        solver = kd.make_solver(method, compiled=False)
        sol = solver.solve(model, params, on_failure="return")
        statuses[method] = sol.status.value
        if sol.termination is not None:
            one_line(sol.termination.error(sol), what)
        if not sol.complete:
            continue
        assert truth.complete, (what, method, truth.error)
        flexion = np.max(np.abs(sol["flexion_deg"] - truth["flexion_deg"]))
        assert flexion <= FLEXION_LIMIT, (what, method, flexion, sol.error_estimate)
        for column in force_columns(sol.output_names):
            mine = solver.observed_contact_force(np.asarray(sol.N)) if column == "contact_force" else sol[column]
            error = np.max(np.abs(mine - truth[column]))
            assert error <= FORCE_LIMIT * np.max(np.abs(truth[column])), (what, method, column, error)
    return statuses


@pytest.mark.parametrize("seed,n", [(2026, 3), pytest.param(11, 40, marks=pytest.mark.slow)])
def test_short_intense_pulses_at_coarse_steps_are_never_complete_and_wrong(paper, seed, n):
    """Measured on 40 such cases (seed 7): 90 one-step runs, none complete beyond the limits, 11 suspect
    within them (the estimate is conservative where the order falls), 28 complete."""
    seen: dict[str, int] = {}
    for i, case in enumerate(intense_pulse_cases(seed, n)):
        what = f"intense pulse seed {seed} case {i}"
        with bounded(what):
            for status in check_accuracy(paper, case, what).values():
                seen[status] = seen.get(status, 0) + 1
    assert sum(seen.values()) == 3 * n and (n < 10 or seen.get("complete", 0) > 0), seen


# --- damaged inputs through the command line -------------------------------------------------------

def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's usage errors
        code = int(stop.code or 0)
    out, err = capsys.readouterr()
    return code, out, COMPILING.sub("", err)  # a cold cache's note that a first run compiles is not the case's


#: The line kneedae prints once when a command compiles C code (a cold cache), apart from what a case says.
COMPILING = re.compile(r"^kneedae: compiling .*\n", re.M)


def check_simulate(argv: list[str], out_dir, capsys, what: str) -> int:
    code, out, err = run_cli(["simulate", *argv, "--t-end", "0.01", "--no-plots", "--out", str(out_dir)], capsys)
    assert code in (0, 1, 2), (what, code, err)
    summary = out_dir / "summary.json"
    if code == 0:
        assert err == "" and json.loads(summary.read_text())["status"] == "complete", (what, err)
    else:
        assert err.count("\n") == 1 and err.startswith("kneedae: ") and "Traceback" not in err, (what, err)
    if code == 1:  # the run started: its results up to where it stopped, marked so
        assert json.loads(summary.read_text())["status"] in ("incomplete", "suspect"), what
    if code == 2:  # bad input: nothing that looks like a result
        assert not summary.exists() and "wrote" not in out, (what, out)
    return code


def check_targets(path, model, t_end: float, what: str) -> str:
    try:
        checked_targets(read_targets(path), model, t_end)
    except kd.KneedaeError as err:
        one_line(err, what)
        return "error"
    return "accepted"


def check_spec(path, out_dir, what: str, run_small: bool) -> str:
    try:
        spec = load_spec(path)
    except kd.KneedaeError as err:
        one_line(err, what)
        return "error"
    if run_small and spec.n_cases <= 4:
        try:
            run_sweep(path, out_dir, workers=1, progress=False)
        except kd.KneedaeError as err:
            one_line(err, what)
            return "error after start"
    return "accepted"


# --- the suite -------------------------------------------------------------------------------------

def fuzz(tmp_path, capsys, paper, seed: int, counts: dict[str, int], run_small_specs: bool) -> dict:
    rng = np.random.default_rng(seed)
    seen: dict[str, dict] = {name: {} for name in counts}
    text = kd.preset("paper").to_toml()
    current = values_of(paper)
    keys = sorted(current)
    model, t_end = kd.get_model(paper), float(paper["simulation.t_end"])

    def tally(kind, outcome):
        seen[kind][outcome] = seen[kind].get(outcome, 0) + 1

    for i in range(counts["physics"]):
        what = f"physics seed {seed} case {i}"
        with bounded(what):
            tally("physics", check_physics(paper, physics_case(rng), what))
    for i in range(counts["file"]):
        what, path = f"parameter file seed {seed} case {i}", tmp_path / f"params_{i}.toml"
        path.write_bytes(parameter_file(rng, text))
        with bounded(what):
            tally("file", check_simulate(["--config", str(path)], tmp_path / f"file_{i}", capsys, what))
    for i in range(counts["set"]):
        argv = [a for _ in range(int(rng.integers(1, 3))) for a in ("--set", assignment(rng, current))]
        what = f"--set seed {seed} case {i}: {argv!r:.200}"
        with bounded(what):
            tally("set", check_simulate(argv, tmp_path / f"set_{i}", capsys, what))
    for i in range(counts["csv"]):
        what, path = f"targets seed {seed} case {i}", tmp_path / f"targets_{i}.csv"
        path.write_bytes(targets_csv(rng, t_end))
        with bounded(what):
            tally("csv", check_targets(path, model, t_end, what))
    for i in range(counts["spec"]):
        what, path = f"sweep spec seed {seed} case {i}", tmp_path / f"spec_{i}.toml"
        path.write_bytes(sweep_spec(rng, keys))
        with bounded(what):
            tally("spec", check_spec(path, tmp_path / f"sweep_{i}", what, run_small_specs))
    return seen


@pytest.mark.slow
def test_fuzzed_cases_of_every_kind(tmp_path, capsys, paper):
    counts = {"physics": 10, "file": 30, "set": 30, "csv": 10, "spec": 10}
    seen = fuzz(tmp_path, capsys, paper, seed=2026, counts=counts, run_small_specs=False)
    # The generators reach both ends: some inputs are accepted and run, some are refused.
    assert seen["physics"].get("complete", 0) > 3
    assert 0 in seen["file"] and 2 in seen["file"] and 0 in seen["set"] and 2 in seen["set"]
    assert "error" in seen["csv"] and "error" in seen["spec"]


@pytest.mark.slow
def test_five_hundred_and_fifty_fuzzed_cases(tmp_path, capsys, paper):
    counts = {"physics": 200, "file": 150, "set": 100, "csv": 50, "spec": 50}
    seen = fuzz(tmp_path, capsys, paper, seed=7, counts=counts, run_small_specs=True)
    assert sum(sum(s.values()) for s in seen.values()) == 550
    assert seen["physics"].get("complete", 0) > 100 and seen["csv"].get("accepted", 0) > 0
    assert seen["spec"].get("accepted", 0) > 0
