"""The documentation is executable and cannot go stale.

README.md and docs/*.md are read as a sequence of fenced blocks, each run by its language, in document
order, in a fresh folder per document (the repository's ``studies/`` files are linked into it, so a
command that names ``studies/fit_targets.csv`` finds it, and nothing is written into the repository):

- ``python``: executed; all Python blocks of a document share one namespace, like a notebook.
- ``pycon``: a Python session (``>>>`` prompts), run by :mod:`doctest` in the same namespace, so every
  value it shows is checked (``...`` stands for the rest of a number or a line).
- ``bash``: each command is run (``kneedae ...`` as ``python -m kneedae ...``, ``python studies/X.py``
  with this interpreter) and must succeed.
- ``console``: ``$ command`` lines followed by what the command prints; the command is run and its output
  compared line by line: words exactly, numbers exactly or within the block's stated tolerance, timing
  figures not at all (:data:`TIMINGS`). A line ``...`` stands for any number of lines.
- ``toml``: a parameter file must load (merged onto the preset), a sweep spec must validate.
- ``text``: a command's synopsis; every option it names must be an option of that command.
- ``math``: equations, not run.

A block may be preceded by a marker comment ``<!-- docs: ... -->``: ``slow`` (run only by the slow test),
``skip="why"`` (never run: installing packages, a cluster), ``rtol=X``/``atol=X`` (tolerances of a
``console`` block), ``file=NAME`` (a ``toml`` block is also saved as NAME for the blocks after it).

The fast test runs every block not marked slow and checks, without running them, that every command in
every block parses; the slow test runs everything. Links inside the documents and every
``docs/model.md#...`` reference in the repository must point to a heading that exists (GitHub's slugs).
"""

from __future__ import annotations

import doctest
import math
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import kneedae as kd
from kneedae import cli
from kneedae.paper.claims import CLAIMS, rule_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]
#: Figures in printed output that are wall times: masked before comparing (the group is the time).
TIMINGS = (r"(\d+(?:\.\d+)?) ms\b", r"wall time (\d+(?:\.\d+)?) s", r"solves?, (\d+(?:\.\d+)?) s$",
           r"done in (\d+(?:\.\d+)?) s")
#: Counts of an iterative solver's work in printed output (iterations, solves, evaluations, IDAS's own steps):
#: they follow the floating-point path, which differs between CPUs (BLAS kernels), so they are masked like the
#: timings; what the solver found (its values, status and intervals) is compared.
COUNTS = {r"\b\d+ iterations?\b": "<n> iterations", r"\b\d+ solves?\b": "<n> solves",
          r"\b\d+ (?:function )?evaluations?\b": "<n> evaluations", r"\(idas, \d+ steps\b": "(idas, <n> steps"}
#: Columns of printed tables that hold wall times (right-aligned under their header).
TIMING_COLUMNS = ("wall_s",)
NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
FENCE = re.compile(r"^```(\S*)\s*$")
MARKER = re.compile(r"^<!--\s*docs:(.*?)-->\s*$")
SKIP_PROGRAMS = {"pip": "installs packages (.ci/run installs and tests in a fresh environment)",
                 "pytest": "the test suite itself"}


# --- reading the documents ------------------------------------------------------------------------


@dataclass
class Block:
    """A fenced block of a document: its language, text, first line number and marker options."""

    doc: str
    line: int
    language: str
    text: str
    options: dict[str, str] = field(default_factory=dict)

    @property
    def where(self) -> str:
        return f"{self.doc}:{self.line}"

    @property
    def slow(self) -> bool:
        return "slow" in self.options


def _options(marker: str) -> dict[str, str]:
    """``slow skip="why" rtol=0.01`` -> {"slow": "", "skip": "why", "rtol": "0.01"}."""
    return {k: v for k, _, v in (part.partition("=") for part in shlex.split(marker))}


def blocks(doc: str) -> list[Block]:
    """The fenced blocks of ``doc`` (a path relative to the repository), in order."""
    out, lines, i, marker = [], (ROOT / doc).read_text().splitlines(), 0, ""
    while i < len(lines):
        found, fence = MARKER.match(lines[i]), FENCE.match(lines[i])
        if found:
            marker = found.group(1)
        elif fence:
            end = next(j for j in range(i + 1, len(lines)) if lines[j].rstrip() == "```")
            out.append(Block(doc, i + 1, fence.group(1), "\n".join(lines[i + 1:end]) + "\n", _options(marker)))
            i, marker = end, ""
        elif lines[i].strip():
            marker = ""
        i += 1
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: markup dropped, lower case, punctuation removed, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"[`*_]", "", text).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(doc: Path) -> set[str]:
    """The anchors of a Markdown file's headings (outside code blocks), with GitHub's -1, -2 for repeats."""
    seen: dict[str, int] = {}
    inside = False
    for line in doc.read_text().splitlines():
        if line.startswith("```"):
            inside = not inside
        elif not inside and (m := re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)):
            base = slug(m.group(1))
            seen[base if base not in seen else f"{base}-{seen[base]}"] = 0
            seen[base] = seen.get(base, 0) + 1
    return set(seen)


def repository_files() -> Iterator[Path]:
    """The repository's text files (no build, cache or results folders)."""
    skip = {".git", "results", "build", "__pycache__", ".pytest_cache", ".ruff_cache", ".mypy_cache", ".venv"}
    for path in ROOT.rglob("*"):
        rel = path.relative_to(ROOT)
        if path.is_file() and not skip.intersection(rel.parts) and not rel.parts[0].endswith(".egg-info") \
                and path.suffix in (".py", ".md", ".toml", ".cff", ".txt", ".cfg", ""):
            yield path


# --- the links -------------------------------------------------------------------------------------


def test_every_model_anchor_in_the_repository_exists():
    known = anchors(ROOT / "docs" / "model.md")
    found = []
    for path in repository_files():
        for m in re.finditer(r"docs/model\.md#([\w-]+)", path.read_text(errors="replace")):
            found.append((path.relative_to(ROOT), m.group(1)))
    missing = [f"{path}: #{anchor}" for path, anchor in found if anchor not in known]
    assert found and not missing, missing


GENERATED = ROOT / "docs" / "_generated"
GENERATED_PAGES = ("cli.md", "parameters.md", "api.md")


@pytest.mark.parametrize("doc", DOCS)
def test_links_inside_the_documents_exist(doc):
    path = ROOT / doc
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        file, _, anchor = target.partition("#")
        linked = (path.parent / file).resolve() if file else path
        if linked.parent == GENERATED:  # written by the site's build from the parser, schema and API
            if linked.name not in GENERATED_PAGES:
                missing.append(target)
        elif not linked.exists():
            missing.append(target)
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
            missing.append(target)
    assert not missing, missing


def test_the_slugs_are_githubs():
    assert slug("The paper's claims") == "the-papers-claims"
    assert slug("Inertia from Winter's tables") == "inertia-from-winters-tables"
    assert slug("IDAS on the index-1 reduction") == "idas-on-the-index-1-reduction"
    assert slug("`kneedae compare` (all methods)") == "kneedae-compare-all-methods"


def test_the_model_states_each_claim_and_rule_as_the_report_tests_it():
    text = " ".join((ROOT / "docs" / "model.md").read_text().split())
    for claim, statement in CLAIMS.items():
        assert statement in text and rule_text(claim) in text, claim


# --- running the blocks ----------------------------------------------------------------------------


def commands(text: str) -> Iterator[list[str]]:
    """The commands of a shell block: continuation lines joined, comments dropped, ``&&`` chains split."""
    for line in re.sub(r"\\\n\s*", " ", text).splitlines():
        words = shlex.split(line, comments=True)
        while words:
            head, words = (words[:words.index("&&")], words[words.index("&&") + 1:]) if "&&" in words \
                else (words, [])
            if head:
                yield head


def argv(words: list[str]) -> list[str] | None:
    """The interpreter's argv that runs a documented command, or None for one that is not run."""
    if words[0] == "kneedae":
        return [sys.executable, "-m", "kneedae", *words[1:]]
    if words[:3] == ["python", "-m", "kneedae"]:
        return [sys.executable, *words[1:]]
    if words[0] == "python" and len(words) > 1 and words[1].startswith("studies/"):
        return [sys.executable, str(ROOT / words[1]), *words[2:]]
    if words[0] in SKIP_PROGRAMS:
        return None
    raise AssertionError(f"a documented command that the docs test cannot run: {shlex.join(words)}")


#: The documents whose ``kneedae`` commands run in a new interpreter each, as typed (the README's: the first a new
#: user meets); the other documents' run in the test's own process, through the command line's ``main``.
NEW_PROCESS_DOCS = ("README.md",)


def in_this_process(words: list[str]) -> bool:
    """Whether a ``kneedae`` command may run through ``main`` here: one that starts no processes of its own (a sweep
    or a fit on several workers, or on a scheduler, runs in a new interpreter, as typed)."""
    args = [part for word in (words[1:] if words[0] == "kneedae" else words[3:]) for part in word.split("=", 1)]
    if "--scheduler" in args:
        return False
    if "--workers" in args:  # --workers N and --workers=N alike
        return args[args.index("--workers") + 1:][:1] == ["1"]
    return bool(args) and args[0] != "sweep"  # a sweep's default workers are the cores


def run_command(words: list[str], cwd: Path, capfd: pytest.CaptureFixture | None = None
                ) -> subprocess.CompletedProcess | None:
    """Run a documented command in ``cwd`` (None: not run, see :data:`SKIP_PROGRAMS`): a ``kneedae`` command,
    with ``capfd``, through the command line's ``main`` in this process where :func:`in_this_process` (its
    output read from the file descriptors, as a new process's would be), else in a new interpreter."""
    args = argv(words)
    if args is None:
        return None
    if capfd is not None and args[1:3] == ["-m", "kneedae"] and in_this_process(words):
        return _run_main(args, cwd, capfd)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


def _run_main(args: list[str], cwd: Path, capfd: pytest.CaptureFixture) -> subprocess.CompletedProcess:
    """``python -m kneedae ARGS`` as ``main(ARGS)`` in ``cwd``: its exit status (a SystemExit's too) and what it
    wrote to standard output and error, Python's and the C libraries' alike."""
    capfd.readouterr()
    before = os.getcwd()
    os.chdir(cwd)
    try:
        try:
            code = cli.main(args[3:])
        except SystemExit as stop:  # as the interpreter ends on it: a message goes to stderr, status 1
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
            if not isinstance(stop.code, int) and stop.code is not None:
                print(stop.code, file=sys.stderr)
    finally:
        os.chdir(before)
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(args, int(code or 0), out, err)


def _masked(lines: list[str]) -> list[str]:
    """Timing figures replaced by ``<t>`` (the patterns of :data:`TIMINGS` and the :data:`TIMING_COLUMNS`),
    solver counts by ``<n>`` (:data:`COUNTS`)."""
    out, columns = [], []
    for line in lines:
        for pattern in TIMINGS:
            line = re.sub(pattern, lambda m: m.group(0).replace(m.group(1), "<t>"), line)
        for pattern, token in COUNTS.items():
            line = re.sub(pattern, token, line)
        heads = [line.index(c) + len(c) for c in TIMING_COLUMNS if re.search(rf"(^|\s){c}(\s|$)", line)]
        if heads:
            columns = heads
        else:
            for end in columns:
                line = re.sub(r"\S+(?=\s|$)", lambda m, e=end: "<t>" if m.end() == e else m.group(0), line)
        out.append(line.rstrip())
    return out


def _same_line(expected: str, actual: str, rtol: float, atol: float) -> bool:
    """Words equal (spaces collapsed) and numbers equal, or within ``rtol``/``atol`` when either is set."""
    e_parts, a_parts = NUMBER.split(expected), NUMBER.split(actual)
    e_nums, a_nums = NUMBER.findall(expected), NUMBER.findall(actual)
    if len(e_nums) != len(a_nums) or [" ".join(p.split()) for p in e_parts] != [" ".join(p.split()) for p in a_parts]:
        return False
    if rtol == 0 and atol == 0:
        return e_nums == a_nums
    return all(math.isclose(float(x), float(y), rel_tol=rtol, abs_tol=max(atol, last_digit(x) * (1 + 1e-9)))
               for x, y in zip(e_nums, a_nums))


def last_digit(number: str) -> float:
    """One unit in the last printed digit of ``number`` ("4.2" 0.1, "1.5626e+07" 1e3, "2000" 1): a value a
    round-off away from a rounding boundary prints one unit apart, so a block with a tolerance allows that."""
    mantissa, _, exponent = number.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 10.0 ** (int(exponent or 0) - decimals)


def _matches(expected: list[str], actual: list[str], rtol: float, atol: float) -> bool:
    """Line by line; an expected ``...`` line matches any number of actual lines."""
    if not expected:
        return not actual
    if expected[0].strip() == "...":
        return any(_matches(expected[1:], actual[k:], rtol, atol) for k in range(len(actual) + 1))
    return bool(actual) and _same_line(expected[0], actual[0], rtol, atol) and \
        _matches(expected[1:], actual[1:], rtol, atol)


def console_session(text: str) -> Iterator[tuple[list[str], list[str]]]:
    """``(command words, expected output lines)`` of each ``$ `` command of a console block."""
    lines, i = text.splitlines(), 0
    while i < len(lines):
        if not lines[i].startswith("$ "):
            raise AssertionError(f"a console block's line is neither a command nor its output: {lines[i]!r}")
        command = lines[i][2:]
        while command.endswith("\\"):
            i += 1
            command = command[:-1] + " " + lines[i].strip()
        i += 1
        start = i
        while i < len(lines) and not lines[i].startswith("$ "):
            i += 1
        words = next(commands(command))
        yield words, lines[start:i]


class Session:
    """One document's run: its folder, its Python namespace, what it skipped."""

    def __init__(self, doc: str, folder: Path, capfd: pytest.CaptureFixture | None = None):
        self.doc, self.folder = doc, folder
        self.capfd = None if doc in NEW_PROCESS_DOCS else capfd
        self.namespace: dict = {"__name__": "__docs__"}
        self.skipped: list[str] = []
        studies = folder / "studies"
        studies.mkdir()
        for path in (ROOT / "studies").iterdir():
            if path.is_file():
                (studies / path.name).symlink_to(path)

    def run(self, block: Block) -> None:
        """Run one block by its language."""
        if "skip" in block.options:
            self.skipped.append(f"{block.where}: {block.options['skip']}")
            return
        runner = getattr(self, f"_{block.language}", None)
        if runner is None:
            raise AssertionError(f"{block.where}: a block in an unknown language {block.language!r}")
        runner(block)

    def _python(self, block: Block) -> None:
        exec(compile(block.text, block.where, "exec"), self.namespace)  # noqa: S102 - the documentation's own code

    def _pycon(self, block: Block) -> None:
        test = doctest.DocTestParser().get_doctest(block.text, self.namespace, block.where, block.doc, block.line)
        runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        report: list[str] = []
        runner.run(test, out=report.append, clear_globs=False)
        self.namespace.update(test.globs)  # a DocTest works on a copy of the namespace
        assert runner.failures == 0, "".join(report)

    def _bash(self, block: Block) -> None:
        for words in commands(block.text):
            proc = run_command(words, self.folder, self.capfd)
            if proc is None:
                self.skipped.append(f"{block.where}: {shlex.join(words)}: {SKIP_PROGRAMS[words[0]]}")
                continue
            assert proc.returncode == 0, f"{block.where}: {shlex.join(words)}\n{proc.stdout}\n{proc.stderr}"

    def _console(self, block: Block) -> None:
        rtol, atol = float(block.options.get("rtol", 0)), float(block.options.get("atol", 0))
        for words, expected in console_session(block.text):
            proc = run_command(words, self.folder, self.capfd)
            assert proc is not None, f"{block.where}: a console block shows the output of a command that is not run"
            assert proc.returncode == int(block.options.get("status", 0)), \
                f"{block.where}: {shlex.join(words)}\n{proc.stdout}\n{proc.stderr}"
            got = _masked(proc.stdout.rstrip("\n").splitlines())
            want = _masked([line.rstrip() for line in expected])
            assert _matches(want, got, rtol, atol), (f"{block.where}: {shlex.join(words)} printed\n"
                                                     + "\n".join(got) + "\ninstead of\n" + "\n".join(want))

    def _toml(self, block: Block) -> None:
        data = tomllib.loads(block.text)
        if "file" in block.options:
            (self.folder / block.options["file"]).write_text(block.text)
        if {"grid", "sample", "base", "set", "solver"} & set(data):
            from kneedae.sweep import parse_spec

            parse_spec(data, self.folder, source=block.where)
        else:  # a parameter file, merged onto the preset
            path = self.folder / "_block.toml"
            path.write_text(block.text)
            kd.load_parameters(path)
            path.unlink()

    def _text(self, block: Block) -> None:
        _check_synopsis(block)

    def _math(self, block: Block) -> None:
        """Equations: nothing to run."""


def _subparser(name: str):
    """The parser of ``kneedae NAME``."""
    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(getattr(a, "choices", None), dict))
    return action.choices[name]


def _check_synopsis(block: Block) -> None:
    """A ``kneedae COMMAND [--option ...]`` synopsis names only options that COMMAND has; a line that does not
    start with ``kneedae`` continues the synopsis above it."""
    synopses: list[str] = []
    for line in block.text.splitlines():
        if line.startswith("kneedae "):
            synopses.append(line)
        else:
            assert synopses, f"{block.where}: a text block must be a kneedae synopsis"
            synopses[-1] += " " + line
    assert synopses, f"{block.where}: a text block must be a kneedae synopsis"
    for text in synopses:
        sub = _subparser(text.split()[1])
        known = {opt for a in sub._actions for opt in a.option_strings}
        named = set(re.findall(r"(?<![\w-])--[a-z][\w-]*", text))
        assert named <= known, f"{block.where}: unknown options {sorted(named - known)}"


def _parse_only(block: Block) -> None:
    """Check a block's kneedae commands against the command line's parser, without running them."""
    texts = [w for w, _ in console_session(block.text)] if block.language == "console" else \
        list(commands(block.text)) if block.language == "bash" else []
    for words in texts:
        if words[0] == "kneedae" or words[:3] == ["python", "-m", "kneedae"]:
            args = words[1:] if words[0] == "kneedae" else words[3:]
            try:
                cli.build_parser().parse_args(args)
            except SystemExit as stop:
                raise AssertionError(f"{block.where}: {shlex.join(words)} does not parse") from stop


def _run_document(doc: str, folder: Path, slow: bool, capfd: pytest.CaptureFixture | None = None) -> Session:
    session = Session(doc, folder, capfd)
    for block in blocks(doc):
        if slow or not block.slow:
            session.run(block)
        else:
            _parse_only(block)
    return session


@pytest.mark.parametrize("doc", DOCS)
def test_the_documents_quick_blocks_run(doc, tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    session = _run_document(doc, tmp_path, slow=False, capfd=capfd)
    assert all(": " in s for s in session.skipped)  # every skipped block says why


@pytest.mark.slow
@pytest.mark.parametrize("doc", DOCS)
def test_every_block_of_the_documents_runs(doc, tmp_path, monkeypatch, capfd):
    """Every block, the quick ones among them (tests/conftest.py then leaves the quick-blocks test of the same
    document out: one run of each block)."""
    monkeypatch.chdir(tmp_path)
    session = _run_document(doc, tmp_path, slow=True, capfd=capfd)
    assert all(": " in s for s in session.skipped)  # every skipped block says why


#: Phrases that narrate the project's history, which a reader of the documents cannot place.
HISTORY = re.compile(r"\b(the issue|issue's|today's|new in this version|before this version|than before|as before|"
                     r"used to|no longer (gets|carries)|is gone)\b", re.I)


@pytest.mark.parametrize("doc", DOCS)
def test_the_documents_speak_of_the_project_not_its_history(doc):
    text = (ROOT / doc).read_text()
    found = [(text.count("\n", 0, m.start()) + 1, m.group(0)) for m in HISTORY.finditer(text)]
    assert not found, f"{doc}: {found}"


def test_the_readme_installs_every_users_extra_and_every_page_installs_from_the_checkout():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    readme = (ROOT / "README.md").read_text()
    for extra in set(extras) - {"test", "bench"}:  # the developers' extras are in docs/development.md
        assert f"pip install '.[{extra}]'" in readme, extra
    for doc in DOCS:
        assert "'kneedae[" not in (ROOT / doc).read_text(), doc  # kneedae is installed from a copy of it


def test_the_command_line_page_names_every_command_in_its_first_sentence():
    first = (ROOT / "docs" / "command-line.md").read_text().split("; the")[0]
    named = re.findall(r"`(\w[\w-]*)`", first)
    assert sorted(named) == sorted(cli.COMMANDS), named


def test_the_site_names_every_command_parameter_key_and_public_name():
    """The site's generated pages (command line, catalogue, API) name everything; CI checks the built site the
    same way (docs/_ext/check_site.py after sphinx-build -W)."""
    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    try:
        import check_site
        import kneedae_reference
    finally:
        sys.path.remove(str(ROOT / "docs" / "_ext"))
    pages = kneedae_reference.pages()
    assert sorted(pages) == sorted(GENERATED_PAGES)  # the pages the documents may link to
    assert not any(check_site.missing("\n".join(pages.values())).values())
    assert all(check_site.missing("just some words").values())  # the check can fail
    assert check_site.dashed_options("run \u2013config x.toml \u2014set a=1, --out d, a \u2013 b") == [
        "\u2013config", "\u2014set"]
    # the generated pages write every option as code, which the site does not retype
    for name, page in pages.items():
        prose = re.sub(r"```.*?```|`[^`]*`", "", page, flags=re.S)
        assert not kneedae_reference.OPTION.search(prose), (name, kneedae_reference.OPTION.search(prose))
    for name in cli.COMMANDS:
        assert f"## kneedae {name}" in pages["cli.md"]
    for key in kd.params():
        assert f"| `{key.key}` |" in pages["parameters.md"]
    index = (ROOT / "docs" / "index.md").read_text()
    for doc in (ROOT / "docs").glob("*.md"):
        assert doc.name == "index.md" or f"\n{doc.stem}\n" in index, f"{doc.name} is in no table of contents"


def test_the_packaging_facts_agree():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License\n\nCopyright (c) 2026 the kneedae developers\n")
    citation = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^version: (\S+)$", citation, re.M).group(1) == kd.__version__
    assert re.search(r"^license: (\S+)$", citation, re.M).group(1) == "MIT"
    assert "Two-dimensional dynamic modelling of human knee joint" in citation


def test_the_harness_compares_numbers_and_masks_timings():
    out = ["minimum flexion 17.902 deg at t = 0.1619 s (generalized-alpha, 2000 steps, 59.2 ms)"]
    doc = ["minimum flexion 17.902 deg at t = 0.1619 s (generalized-alpha, 2000 steps, 4.1 ms)"]
    assert _matches(_masked(doc), _masked(out), 0, 0)
    assert not _matches(_masked(["minimum flexion 17.903 deg at t = 0.1619 s"]),
                        _masked(["minimum flexion 17.902 deg at t = 0.1619 s"]), 0, 0)
    assert _matches(["a 1.00e-03 b"], ["a 1.01e-03 b"], 0.02, 0)
    table = ["method   setting  wall_s  steps", "newmark  h=1e-4   0.0031   2000"]
    assert _masked(table)[1] == "newmark  h=1e-4   <t>   2000"
    assert _matches(["head", "...", "tail"], ["head", "a", "b", "tail"], 0, 0)


def test_the_harness_masks_solver_counts_but_not_what_the_solver_found():
    doc = ["trust region: converged, 26 iterations in 4 solves, 7.65 s"]
    assert _matches(_masked(doc), _masked(["trust region: converged, 29 iterations in 5 solves, 7.9 s"]), 0, 0)
    assert _matches(_masked(["converged, 1 iteration in 1 solve, 0.2 s"]),
                    _masked(["converged, 3 iterations in 2 solves, 0.2 s"]), 0, 0)
    assert not _matches(_masked(doc), _masked(["trust region: stopped, 26 iterations in 4 solves, 7.65 s"]), 0, 0)
    assert _masked(["(generalized-alpha, 2000 steps, 72.6 ms)"]) == ["(generalized-alpha, 2000 steps, <t> ms)"]
    assert _masked(["(idas, 1063 steps, 55.0 ms)"]) == ["(idas, <n> steps, <t> ms)"]
    assert _masked(["26 iterations in 4 solves"]) == ["<n> iterations in <n> solves"]
    assert last_digit("4.2") == 0.1 and last_digit("1.5626e+07") == 1e3 and last_digit("2000") == 1
    assert _matches(["+/-4.2 %"], ["+/-4.1 %"], 1e-3, 0) and not _matches(["+/-4.2 %"], ["+/-4.0 %"], 1e-3, 0)
    assert not _matches(["+/-4.2 %"], ["+/-4.1 %"], 0, 0)  # a block without a tolerance compares exactly
    assert not _matches(_masked(["ligaments.MC.stiffness 1.95188e+07"]),
                        _masked(["ligaments.MC.stiffness 1.95189e+07"]), 0, 0)
    assert list(commands("pip install . && kneedae simulate \\\n  --t-end 0.1  # the default case\n")) == \
        [["pip", "install", "."], ["kneedae", "simulate", "--t-end", "0.1"]]


def test_a_documented_command_runs_here_only_when_it_starts_no_processes_of_its_own():
    assert in_this_process(["kneedae", "simulate", "--out", "x"]) and in_this_process(["kneedae", "fit", "--workers",
                                                                                      "1"])
    assert not in_this_process(["kneedae", "sweep", "s.toml"])  # its default workers are the cores
    assert not in_this_process(["kneedae", "fit", "t.csv", "--workers=2"])
    assert not in_this_process(["python", "-m", "kneedae", "sweep", "s.toml", "--scheduler", "tcp://x:1"])
    assert in_this_process(["python", "-m", "kneedae", "sweep", "s.toml", "--workers=1"])
