"""The command line: files written, messages, exit codes."""

import csv
import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

import kneedae as kd
from kneedae.cli import build_parser, main
from kneedae.provenance import canonical_json, parameters_digest, versions

HEADER = ("t,flexion_deg,alpha,x0,y0,xc,xc_tibia,contact_force,friction_force,slip_velocity,load,"
          "length_MC,length_LC,length_AC,length_PC,force_MC,force_LC,force_AC,force_PC")


def run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "kneedae", *args], cwd=cwd, capture_output=True, text=True)


def but_compiling(err):
    """Stderr without the line a cold compile cache adds where a run compiles its model (once)."""
    return "".join(line for line in err.splitlines(keepends=True) if not line.startswith("kneedae: compiling "))


def cli(argv, capsys):
    """The command line in this process: its exit code, stdout and stderr; a warning that a process of its own
    would have printed to its stderr (any but the deprecations Python hides) fails the test."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            code = main(argv)
        except SystemExit as stop:
            code = int(stop.code or 0)
    shown = [w for w in caught if not issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning))]
    assert not shown, [str(w.message) for w in shown]
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_writes_results_in_a_fresh_folder(tmp_path):
    proc = run("simulate", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "results"
    assert (out / "trajectory.csv").read_text().splitlines()[0] == HEADER
    for name in ("motion.png", "ligament_forces.png", "contact_vs_flexion.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["steps"] == 2000 and summary["solver"] == "generalized-alpha"
    assert summary["parameters"]["friction"]["mu"] == 0.008
    assert summary["max_constraint_residual"] < 1e-9
    with open(out / "trajectory.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2001
    peak = max(float(r["contact_force"]) for r in rows)
    assert summary["peak"]["contact_force"]["value"] == pytest.approx(peak)
    assert "results" in proc.stdout and "peak contact force" in proc.stdout and "minimum flexion" in proc.stdout
    # nothing on stderr but, with a cold compile cache, the one line that says the first run compiles
    assert but_compiling(proc.stderr) == ""


def test_options_reach_the_run(tmp_path):
    code = main(["simulate", "--set", "friction.mu=0.02", "--dt", "2e-4", "--t-end", "0.05",
                 "--out", str(tmp_path / "o"), "--no-plots"])
    assert code == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["steps"] == 250 and summary["t_end"] == 0.05
    assert summary["parameters"]["friction"]["mu"] == 0.02
    assert not (tmp_path / "o" / "motion.png").exists()
    assert summary["versions"] == versions() and set(summary["versions"]) == {"kneedae", "casadi", "numpy", "python"}
    assert summary["parameters_digest"] == parameters_digest(kd.load_parameters(overrides=[
        "friction.mu=0.02", "simulation.dt=2e-4", "simulation.t_end=0.05"]).data)


def test_version_is_the_package_version(capsys):
    code, out, _ = cli(["--version"], capsys)
    assert code == 0 and out == f"kneedae {kd.__version__}\n" == "kneedae 0.1.0\n"


def test_the_parameters_digest_is_of_their_canonical_json(paper):
    data = paper.data
    assert parameters_digest(data) == hashlib.sha256(canonical_json(data).encode()).hexdigest()
    shuffled = dict(reversed(list(data.items())))  # the order of the tables does not count
    assert parameters_digest(shuffled) == parameters_digest(data)
    assert parameters_digest(paper.updated({"friction.mu": 0.02}).data) != parameters_digest(data)


@pytest.mark.parametrize("argv, help_of", [
    (["simulate", "--bogus"], "kneedae simulate"),
    (["test", "drawer", "--bogus"], "kneedae test drawer"),
    (["--bogus"], "kneedae"),
])
def test_an_unknown_option_points_to_its_commands_own_help(capsys, argv, help_of):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err == f"kneedae: error: unrecognized arguments: --bogus (see {help_of} --help)\n"


@pytest.mark.parametrize("args,needle", [
    (["--set", "friction.mu=-1"], "parameter friction.mu = -1.0: must be >= 0"),
    (["--set", "body.mass=abc"], "parameter body.mass = 'abc': expected a number"),
    (["--set", "ligaments.MC.stifness=1"], "parameter ligaments.MC.stifness = 1: unknown key"),
    (["--set", "femur.domain=[0.1, 0]"], "parameter femur.domain = [0.1, 0]: empty domain"),
    (["--set", "initial.flexion_deg=80"], "parameter initial.flexion_deg = 80.0: no contact point"),
    (["--set", "nokey"], "expected KEY=VALUE"),
    (["--config", "missing.toml"], "--config missing.toml: cannot read (No such file or directory)"),
])
def test_bad_input_is_one_line(tmp_path, monkeypatch, capsys, args, needle):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and err.startswith("kneedae: error: ")
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("args,needle", [
    (["simulate", "--dt", "-1e-4"], "--dt: expected a positive finite number, got '-1e-4'"),
    (["simulate", "--t-end", "-.5"], "--t-end: expected a positive finite number, got '-.5'"),
    (["compare", "--rtols", "5"], "--rtols 5: a tolerance must lie in [1e-14, 1)"),
    (["compare", "--rtols", "1e-16"], "--rtols 1e-16: a tolerance must lie in [1e-14, 1)"),
])
def test_a_negative_or_out_of_range_value_is_named(tmp_path, monkeypatch, capsys, args, needle):
    """A value that starts with a minus is read as the option's value and refused for what it is, not taken for an
    option ("expected one argument"); --rtols is held to the solvers' own range, and names the value."""
    monkeypatch.chdir(tmp_path)
    try:
        code = main([*args, "--out", "o"])
    except SystemExit as stop:  # argparse's own refusal
        code = stop.code
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_a_range_that_starts_below_zero_is_a_value():
    args = build_parser().parse_args(["fit", "t.csv", "--time-offset", "-0.01,0.01"])
    assert tuple(args.time_offset) == (-0.01, 0.01)
    args = build_parser().parse_args(["design", "--identify", "ligaments.PC.stiffness", "--direction-range", "-90:0"])
    assert tuple(args.direction_range) == (-90.0, 0.0)


def test_bad_file_is_one_line_without_traceback(tmp_path, monkeypatch, capsys):
    (tmp_path / "p.toml").write_text("[body]\nmass = -70\n")
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(["simulate", "--config", "p.toml"], capsys)
    assert code == 2
    assert err.strip() == "kneedae: error: parameter body.mass = -70.0: must be >= 1 (range [1, 1000] kg)"
    assert "Traceback" not in err and out == ""
    assert not (tmp_path / "results").exists()


@pytest.mark.slow  # a second or more of the quick part's time: the whole suite runs it
def test_failed_run_writes_what_it_computed_marked_incomplete(tmp_path):
    proc = run("simulate", "--set", "load.peak=3000", "--no-plots", cwd=tmp_path)
    assert proc.returncode == 1
    assert "INCOMPLETE" in proc.stderr and "domain" in proc.stderr and "t = 0.027" in proc.stderr
    assert "Traceback" not in proc.stderr and "Input 0" not in proc.stderr
    summary = json.loads((tmp_path / "results" / "summary.json").read_text())
    assert summary["status"] == "incomplete" and "domain" in summary["error"]
    rows = (tmp_path / "results" / "trajectory.csv").read_text().splitlines()
    assert rows[0] == HEADER and float(rows[-1].split(",")[0]) == pytest.approx(summary["t_end"])
    assert proc.stdout.startswith("INCOMPLETE RUN")


def test_usage_errors_are_one_line(tmp_path, monkeypatch, capsys):
    """What argparse refuses (a word that is no number, no method) and what the settings refuse (a value out of
    its range) alike: exit 2, one line, nothing written."""
    monkeypatch.chdir(tmp_path)
    for args in (["simulate", "--t-end", "0"], ["simulate", "--method", "foo"], ["simulate", "--dt", "abc"],
                 ["simulate", "--method", "idas", "--atol", "1e300"], ["compare", "--rtols", "1e-6,1e-6"]):
        code, out, err = cli(args, capsys)
        assert code == 2 and out == "" and err.count("\n") == 1 and err.startswith("kneedae: error: "), (args, err)
        assert list(tmp_path.iterdir()) == [], args


def test_an_abbreviated_option_is_refused_not_taken_for_the_longer_one(capsys):
    with pytest.raises(SystemExit) as info:
        main(["compare", "--rtol", "1e-6"])  # not --rtols
    assert info.value.code == 2
    assert "unrecognized arguments: --rtol 1e-6" in capsys.readouterr().err


def test_no_parser_of_the_command_line_takes_an_abbreviation(capsys):
    """Every option of every command, less its last letter, is refused (where no option is spelt that way)."""
    from kneedae.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(getattr(a, "choices", None), dict))
    tried = 0
    for name, sub in action.choices.items():
        flags = {o: a for a in sub._actions for o in a.option_strings}
        for flag in sorted(f for f in flags if f.startswith("--") and f[:-1] not in flags and len(f) > 4):
            value = [] if flags[flag].nargs == 0 else ["1"]
            with pytest.raises(SystemExit) as info:
                parser.parse_args([name, flag[:-1], *value])
            assert info.value.code == 2, (name, flag)
            tried += 1
    capsys.readouterr()
    assert tried > 50 and all(sub.allow_abbrev is False for sub in [parser, *action.choices.values()])


def test_idas_through_the_cli(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(["simulate", "--method", "idas", "--rtol", "1e-8", "--no-plots"], capsys)
    assert code == 0, err
    assert (tmp_path / "results" / "trajectory.csv").read_text().splitlines()[0] == HEADER
    summary = json.loads((tmp_path / "results" / "summary.json").read_text())
    assert summary["solver"] == "idas" and summary["settings"]["rtol"] == 1e-8
    assert summary["stats"]["max_position_drift"] < 3e-9 and summary["stats"]["error_test_failures"] > 0


@pytest.mark.slow  # a study's runs and figures
def test_study_command_writes_figures_and_csv(tmp_path, capsys, monkeypatch):
    proc = run("study", "friction", cwd=tmp_path)  # by default under ./results, never beside the package
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "results" / "study-friction"
    assert (out / "friction_traces.csv").exists()
    assert (out / "friction_fig3_contact_vs_flexion.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
    monkeypatch.chdir(tmp_path)
    for args in (["--out", "figs"], ["--from", "results/study-friction", "--out", "figs"]):
        assert main(["study", "report", *args]) == 2  # the body-weight study has not run
        err = capsys.readouterr().err
        assert "body_weight" in err and "not found" in err and "Traceback" not in err
    assert main(["study", "friction", "--from", "x"]) == 2
    assert "--from applies to kneedae study report only" in capsys.readouterr().err


def test_help_explains_every_option(capsys):
    code, out, _ = cli(["simulate", "--help"], capsys)
    for option in ("--config", "--set", "--dt", "--t-end", "--out", "--method", "--rtol", "--atol"):
        assert option in out
    assert code == 0 and "dotted key" in out and "SUNDIALS IDAS" in out and "default ./results" in out
    code, out, _ = cli(["--help"], capsys)
    assert "simulate" in out and code == 0


@pytest.mark.parametrize("args,needle", [
    (["--set", "body.mass=1" + "0" * 400], "body.mass = '<integer of 401 digits>': does not fit a floating-point"),
    (["--set", "body.mass=1" + "0" * 100_000], "'<integer of 100001 digits>': does not fit a floating-point"),
    (["--set", "body.mass=1" + "0" * 5000 + ".0"], "'<number of 5003 characters>': does not fit a floating-point"),
    (["--set", "body.mass=70\nfriction.mu=5"], "a value is one line: it contains a line break"),
    (["--set", "body.leg_mass_fraction=1e-320"], "parameter body.leg_mass_fraction = 1e-320: the leg's mass"),
    (["--set", "body.mass=1e-320"], "parameter body.mass = 1e-320: must be >= 1 (range [1, 1000] kg)"),
    (["--set", "tibia.profile=[1e308, 1e308, 1e308]"], "tibia.profile[0] = 1e+308: must be <= 1e+10"),
    (["--set", "load.peak=1e308"], "parameter load.peak = 1e+308: must be <= 100000 (range [0, 100000] N)"),
    (["--set", "ligaments.MC.stiffness=1e300"], "ligaments.MC.stiffness = 1e+300: must be <= 1e+12"),
    (["--set", "initial.flexion_deg=720"], "initial.flexion_deg = 720.0: must be <= 180 (range [-180, 180] deg)"),
    (["--set", "ligaments.initial_strain=1e300"], "ligaments.initial_strain = 1e+300: must be <= 0.5"),
    (["--set", "load.shape=" + "x" * 100_000], "unknown load shape"),
    (["--t-end", "1e308"], "parameter simulation.t_end = 1e+308: must be <= 3600 (range (0, 3600] s)"),
    (["--dt", "1e-300"], "parameter simulation.dt = 1e-300: must be >= 1e-08 (range [1e-08, 0.1] s)"),
    (["--dt", "1e-8"], "2e+07 steps, more than the limit of 10,000,000 (they would need about 11.6 GiB of memory)"),
    (["--config", "/dev/zero"], "--config /dev/zero: is a device, not a regular file; give a file"),
    (["--config", "."], "--config .: cannot read (Is a directory)"),
])
def test_out_of_bounds_input_is_one_line_before_any_work(tmp_path, monkeypatch, capsys, args, needle):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and err.startswith("kneedae: error: ") and len(err) < 400
    assert list(tmp_path.iterdir()) == []  # nothing written, no results folder


def test_preset_that_is_not_a_name_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for preset in ("paper.toml/x", "pa\\u0000per"):
        (tmp_path / "p.toml").write_text(f'preset = "{preset}"\n')
        assert main(["simulate", "--config", "p.toml"]) == 2
        err = capsys.readouterr().err
        assert "parameter preset = " in err and "no such preset" in err and err.count("\n") == 1
    assert not (tmp_path / "results").exists()


def test_compare_refuses_a_step_too_fine(tmp_path, capsys):
    assert main(["compare", "--steps", "1e-9", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "the finest step 1e-09 s: t_end / dt = 0.2 s / 1e-09 s is 2e+08 steps" in err and err.count("\n") == 1
    assert not (tmp_path / "c").exists()


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_run_without_plots_imports_only_what_it_uses(tmp_path):
    """`kneedae simulate --no-plots` loads neither matplotlib, scipy, dask nor the fit's modules (their
    import is a third of a process's start)."""
    import subprocess
    import sys

    code = ("import sys; from kneedae.cli import main; status = main(['simulate', '--no-plots', '--out', "
            f"{str(tmp_path / 'run')!r}]); "
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'scipy', 'dask', "
            "'distributed') or m.startswith('kneedae.fitting')); "
            "assert status == 0 and not heavy, heavy")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run" / "summary.json").exists()
    # The studies' package draws with matplotlib, imported by the functions that draw.
    code = ("import sys, kneedae.paper; heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', "
            "'scipy')); assert not heavy, heavy")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.slow  # about half a second or more of the quick part's time: the whole suite runs it
def test_a_reader_that_leaves_the_output_ends_the_command_quietly(tmp_path):
    """``kneedae params | head -1``: the pipe's reader gone is not bad input: no line, status 141 (as SIGPIPE's);
    a run blames no folder for it, and what it wrote before its first line is its finished result."""
    import os
    import subprocess
    import sys

    for argv in (["params"], ["simulate", "--t-end", "0.02", "--no-plots", "--out", str(tmp_path / "o")]):
        read, write = os.pipe()
        os.close(read)  # the reader is gone before the first line
        try:
            proc = subprocess.run([sys.executable, "-m", "kneedae", *argv], stdout=write, stderr=subprocess.PIPE,
                                  text=True, timeout=600, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        finally:
            os.close(write)
        assert proc.returncode == 141 and "Broken pipe" not in proc.stderr and "error" not in proc.stderr, proc.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())  # written whole before the first print
    assert summary["status"] == "complete" and not list(tmp_path.glob("*.partial"))


def test_a_commands_parser_alone_parses_and_helps_as_the_whole_parser(capsys):
    """``main`` builds the named command's parser alone: the same help, the same arguments parsed, and a misspelt
    command still gets the whole parser's refusal naming the commands."""
    from kneedae import cli
    from kneedae.cli.common import COMMANDS

    assert set(cli.ADD_COMMAND) == set(COMMANDS)
    for name in cli.ADD_COMMAND:
        helps = []
        for parser in (cli.build_parser(), cli.build_parser(name)):
            with pytest.raises(SystemExit):
                parser.parse_args([name, "--help"])
            helps.append(capsys.readouterr().out)
        assert helps[0] == helps[1] and helps[0].startswith(f"usage: kneedae {name}"), name
    args = ["simulate", "--dt", "5e-5", "--no-plots", "--set", "friction.mu=0.1"]
    assert vars(cli.build_parser("simulate").parse_args(args)) == vars(cli.build_parser().parse_args(args))
    helps = {}
    for words in (["simulat"], ["--help"], ["--version"], ["-h", "simulate"], []):
        said = []
        for run in (lambda w=words: cli.build_parser().parse_args(w), lambda w=words: main(w)):
            with pytest.raises(SystemExit) as info:
                status = run()
                raise SystemExit(status)
            said.append((info.value.code, capsys.readouterr()))
        assert said[0] == said[1] or (words == [] and said[1][0] == 2), words
        helps[" ".join(words)] = said[1][1].out
    assert all(f"\n    {name} " in helps["--help"] for name in cli.ADD_COMMAND), helps["--help"]  # every command
    assert helps[""] == helps["--help"]
    assert len(cli.build_parser("fit")._subparsers._group_actions[0].choices) == 1


def test_simulate_warns_of_a_ligament_no_knee_has(tmp_path, capsys):
    """A run stands on what it was given, but says where no knee does: a stiffness typed in the literature's N/mm
    (40.6 N/mm is the MC's slope at the initial pose), which pulls 0.0018 N at 10 % strain; and a pulse that
    strains the PCL beyond 15 %, where knee ligaments rupture (as the clinical tests say it). On stdout with the
    report: the run is complete, exit 0, stderr empty."""
    from kneedae.catalogue import weak_ligaments

    assert main(["simulate", "--set", "ligaments.MC.stiffness=40", "--no-plots", "--out", str(tmp_path / "a")]) == 0
    out, err = capsys.readouterr()
    assert but_compiling(err) == "" and out.count("warning: ") == 1
    assert "warning: ligaments.MC.stiffness = 40 pulls 0.0018 N at 10 % strain (its reference length 67.7 mm)" in out
    assert "the quadratic law takes it in N/m^2" in out
    assert main(["simulate", "--set", "load.peak=191", "--no-plots", "--out", str(tmp_path / "b")]) == 0
    out, err = capsys.readouterr()
    assert but_compiling(err) == "" and out.count("warning: ") == 1
    assert "warning: ligament PC at 17.6 % strain (1534 N) at 41.46 deg at t = 0.2 s: beyond 15 %" in out
    assert main(["simulate", "--no-plots", "--out", str(tmp_path / "c")]) == 0
    assert "warning" not in capsys.readouterr().out  # the paper's case: none
    from kneedae.cli.simulate import run_warnings

    strained = kd.load_run(tmp_path / "b")  # read back: the quadratic law's run writes no strain columns
    assert "strain_PC" not in strained.output_names and run_warnings(strained) == []
    import dataclasses

    sol = kd.simulate(overrides={"load.peak": 191.0})
    outputs = np.array(sol.outputs)
    outputs[0, sol.output_names.index("strain_PC")] = np.nan  # a row that is not finite is passed over
    (warning,) = run_warnings(dataclasses.replace(sol, outputs=outputs))
    assert warning.startswith("ligament PC at 17.6 % strain")
    # Blankevoort's law takes N per unit strain: its AC's 9840 typed in kN pulls 0.69 N at 10 %, the preset's 689 N
    blankevoort = kd.preset("blankevoort")
    assert weak_ligaments(blankevoort) == []
    (weak,) = weak_ligaments(blankevoort.updated({"ligaments.AC.stiffness": 9.84}))
    assert weak.startswith("ligaments.AC.stiffness = 9.84 pulls 0.69 N") and "N per unit strain" in weak


def test_a_command_called_from_python_notes_its_compiles_and_leaves_no_note_behind(tmp_path, monkeypatch, capsys):
    """The note that a command compiles is the command's: set while it runs (said once, on a terminal), and the
    library's hook as it was once it ends, so that kd.simulate after kneedae.cli.main in one process prints nothing
    of it; where stderr is no terminal (a log, a pipe) it keeps to a failure's one line."""
    from kneedae.cli import common
    from kneedae.cli import simulate as command
    from kneedae.codegen import default_libraries

    monkeypatch.delenv("KNEEDAE_COMPILE", raising=False)  # compiling on, whatever the suite runs with

    libraries = default_libraries()
    before = libraries.on_compile
    real = command.make_solver

    def make_solver(*args, **kwargs):  # inside the command: what a first compile would say
        libraries.on_compile("compiling the model's test functions")
        libraries.on_compile("compiling the model's other functions")
        return real(*args, **kwargs)

    monkeypatch.setattr(command, "make_solver", make_solver)
    assert main(["simulate", "--t-end", "0.002", "--no-plots", "--out", str(tmp_path / "o")]) == 0
    assert capsys.readouterr().err == ""  # captured: no terminal
    monkeypatch.setattr(common, "on_a_terminal", lambda stream: True)
    assert main(["simulate", "--t-end", "0.002", "--no-plots", "--out", str(tmp_path / "o")]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "compiling" in line]
    assert said == ["kneedae: compiling the model's test functions (a few seconds, in this run's printed time)"]
    assert libraries.on_compile is before
