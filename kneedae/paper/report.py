"""REPORT.md: every claim's verdict recomputed from the studies' CSV files only, with the discussion of
where the model and the paper disagree, and :func:`parse_report` to read the verdicts back."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import Staging
from ..style import FORMATS
from .claims import AGREED, CLAIMS, FIGURES, NOT_AGREED, NOT_TESTABLE, Verdict, has_numbers, rule_text, verdicts
from .design import (
    BODY_TABLE,
    BODY_TRACES,
    FIG_DIR,
    FRICTION_TRACES,
    PAPER_LIGAMENTS,
    REPORT,
    SENSITIVITY,
    SENSITIVITY_CSV,
    SENSITIVITY_PNG,
    WINDOW,
    body_figure,
    ligaments_of,
)
from .features import body_features, friction_features
from .tables import BodyTable, read_body_table, read_long_csv, read_sensitivity, table_forces

_SHORT = {AGREED: "yes", NOT_AGREED: "no", NOT_TESTABLE: "n/t"}


#: The studies whose files the report reads and links, by the start of the file names they write.
SOURCE_STUDIES = ("friction", "body-weight", "sensitivity")
Sources = str | Path | Mapping[str, str | Path]


def study_of(name: str) -> str:
    """The study that writes a file, from the file's name.

    Parameters
    ----------
    name : str
        A file name of :mod:`kneedae.paper.design` (``friction_traces.csv``, ``body_weight.csv``, ...).

    Returns
    -------
    str
        One of :data:`SOURCE_STUDIES` (``friction_traces.csv`` -> ``friction``).
    """
    return "body-weight" if name.startswith("body_weight") else name.split("_")[0].split(".")[0]


def _folders(sources: Sources) -> dict[str, Path]:
    """The folder of each study's files: one folder for all, or one per study."""
    if isinstance(sources, (str, Path)):
        return dict.fromkeys(SOURCE_STUDIES, Path(sources))
    unknown = set(sources) - set(SOURCE_STUDIES)
    if unknown or len(sources) != len(SOURCE_STUDIES):
        raise ValueError(f"sources must name a folder for each of {', '.join(SOURCE_STUDIES)}, got {sorted(sources)}")
    return {k: Path(v) for k, v in sources.items()}


class _Data:
    """What the report reads from the studies' folders: the traces, the body-weight table, the sensitivity rows,
    the ligaments (from the traces' headers) and the verdicts."""

    def __init__(self, sources: Sources):
        self.dirs = _folders(sources)
        self.friction, self.friction_errors = read_long_csv(self.path(FRICTION_TRACES))
        self.body, self.body_errors = read_long_csv(self.path(BODY_TRACES))
        self.table = read_body_table(self.path(BODY_TABLE))
        self.ligaments = _ligaments(self.friction, self.body)
        path = self.path(SENSITIVITY_CSV)
        self.has_sensitivity = path.exists()
        self.rows = read_sensitivity(path) if self.has_sensitivity else []
        self.friction_features = friction_features(self.friction, self.friction_errors)
        self.verdicts = verdicts({**self.friction_features,
                                  **body_features(self.table, self.body, self.body_errors)}, self.ligaments)
        base = [r for r in self.rows if r["factor"] == "baseline"]
        self.baseline = self.judge(base[0]) if base else None

    def path(self, name: str) -> Path:
        """Where the file ``name`` of a study is."""
        return self.dirs[study_of(name)] / name

    def shown(self) -> str:
        """The folders, as the report names them (relative to the working folder)."""
        folders = list(dict.fromkeys(_relative(d) for d in self.dirs.values()))
        names = [f"`{d}`" for d in folders]
        return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]

    def judge(self, row: Mapping[str, Any]) -> dict[str, Verdict]:
        """A sensitivity row's verdicts (the row's parameter set has the traces' ligaments)."""
        return verdicts(row["features"], self.ligaments)


def _ligaments(*traces_sets: Mapping[float, Mapping[str, Any]]) -> list[str]:
    """The ligaments of the traces' columns, in order, over all the files."""
    out: list[str] = []
    for traces in traces_sets:
        for tr in traces.values():
            out += [m for m in ligaments_of(list(tr)) if m not in out]
    return out


def report_verdicts(figures_dir: Sources = FIG_DIR) -> dict[str, Verdict]:
    """The verdicts, recomputed from ``friction_traces.csv``, ``body_weight.csv`` and ``body_weight_traces.csv``.

    Parameters
    ----------
    figures_dir : str, Path or mapping, default ``studies/figures``
        The folder of the studies' files, or a folder per study (keys :data:`SOURCE_STUDIES`).

    Returns
    -------
    dict of str to Verdict
        By claim, for the ligaments the CSV files have.
    """
    return _Data(figures_dir).verdicts


def _flips(data: _Data) -> dict[str, list[str] | None]:
    """Per claim, the settings of ``sensitivity.csv`` whose verdict differs from the report's (None: no file)."""
    if not data.has_sensitivity:
        return {c: None for c in CLAIMS}
    flips: dict[str, list[str] | None] = {c: [] for c in CLAIMS}
    for r in data.rows:
        if r["factor"] == "baseline":
            continue
        v = data.judge(r)
        for c, found in flips.items():
            if found is not None and v[c][0] != data.verdicts[c][0]:
                found.append(f"{r['factor']} = {r['value']} -> {v[c][0]}")
    return flips


def _flip_text(flips: list[str] | None, short: bool = False) -> str:
    if flips is None:
        return "not run"
    if not flips:
        return "no" if short else "no setting flips it"
    return f"yes ({len(flips)} of the settings)" if short else "flipped by " + "; ".join(flips)


def _sensitivity_summary(data: _Data) -> list[str]:
    if not data.has_sensitivity:
        return []
    lines = ["| setting | " + " | ".join(CLAIMS) + " | run errors |", "|---|" + "---|" * (len(CLAIMS) + 1)]
    for r in data.rows:
        v = data.judge(r)
        label = "baseline" if r["factor"] == "baseline" else f"{r['factor']} = {r['value']}"
        err = (r["errors"][:80] + "...") if len(r["errors"]) > 80 else r["errors"]
        lines.append(f"| {label} | " + " | ".join(_SHORT[v[c][0]] for c in CLAIMS) + f" | {err} |")
    return lines


def _ratios(f: Mapping[str, float], suffix: str = "") -> str:
    """LC ratio, MC drop and peak contact change from mu 0.008 to 0.02 (``suffix`` ``_window``: on [0, WINDOW])."""
    def peak(name: str, tag: str) -> float:
        return f[f"peak_{name}_{tag}{suffix}"]

    return (f"LC ratio {peak('LC', 'high') / peak('LC', 'low'):.4f}, MC drop "
            f"{100 * (1 - peak('MC', 'high') / peak('MC', 'low')):.2f}%, peak contact change "
            f"{100 * (peak('contact', 'high') / peak('contact', 'low') - 1):+.3f}%")


def _solver_row(data: _Data, r: Mapping[str, Any]) -> str:
    """One baseline or solver row of the discussion: its friction numbers and the verdicts it changes."""
    f = r["features"]
    label = "converged Newmark (baseline)" if r["factor"] == "baseline" else f"`{r['value']}`"
    text = (f"   - {label}: whole run: {_ratios(f)}, max|F_f|/max N at mu 0.02 "
            f"{f['max_abs_friction_high'] / f['peak_contact_high']:.4f}")
    if has_numbers(f, "peak_LC_low_window", "peak_MC_low_window", "peak_contact_low_window"):
        text += f"; on [0, {WINDOW:g}] s: {_ratios(f, '_window')}"
    if r["factor"] == "method" and data.baseline is not None:
        v, base = data.judge(r), data.baseline
        changed = [f"{c} {base[c][0]} -> {v[c][0]}" for c in CLAIMS if v[c][0] != base[c][0]]
        text += ". Verdicts it changes: " + ("; ".join(changed) if changed else "none")
    return text


def _solver_error(data: _Data) -> list[str]:
    """The linearised solver's error against the converged one at the same mu, next to the friction effect."""
    lin = next((r["features"] for r in data.rows if r["factor"] == "method" and r["value"] == "newmark-linearised"),
               None)
    ref = next((r["features"] for r in data.rows if r["factor"] == "baseline"), None)
    if lin is None or ref is None or not has_numbers(lin, "peak_LC_low", "peak_LC_high", "peak_MC_low", "peak_MC_high"):
        return []
    d_lo, d_hi = lin["peak_LC_low"] - ref["peak_LC_low"], lin["peak_LC_high"] - ref["peak_LC_high"]
    m_lo, m_hi = lin["peak_MC_low"] - ref["peak_MC_low"], lin["peak_MC_high"] - ref["peak_MC_high"]
    step = ref["peak_LC_high"] - ref["peak_LC_low"]
    text = (f"   - linearised minus converged, same mu: peak LC {d_lo:+.1f} N (mu 0.008), {d_hi:+.1f} N (mu 0.02);"
            f" peak MC {m_lo:+.1f} N, {m_hi:+.1f} N; the converged LC change from mu 0.008 to 0.02 is"
            f" {step:+.2f} N")
    if abs(d_hi) > abs(d_lo) and abs(d_hi - d_lo) > 10 * abs(step):
        text += (". The solver's error grows with mu and is more than ten times the friction effect, so the"
                 " change it reports between the two mu is mostly its own error")
    return [text]


def _c3_c4_numbers(data: _Data) -> list[str]:
    """The friction numbers of the baseline and of each solver row, over the whole run and over [0, WINDOW]
    (the paper's time axis), and which verdicts the solver flips: the discussion's numbers."""
    if not data.has_sensitivity:
        return ["   (sensitivity study not run)"]
    keys = ("peak_LC_low", "peak_LC_high", "peak_MC_low")
    out = [_solver_row(data, r) for r in data.rows
           if r["factor"] in ("baseline", "method") and has_numbers(r["features"], *keys)]
    return out + _solver_error(data)


def _monotone_counts(table: BodyTable) -> tuple[int, int]:
    """How many (force, time) curves against body mass are monotone, of how many."""
    masses = sorted({m for m, _ in table})
    times = sorted({t for _, t in table})
    n = total = 0
    for name in table_forces(table):
        for t in times:
            dy = np.diff([table[(m, t)][name] for m in masses])
            total += 1
            n += int(bool(np.all(dy >= -1e-9) or np.all(dy <= 1e-9)))
    return n, total


def _flipped(data: _Data, factor: str) -> str:
    """The claims whose verdict a factor's settings flip, against the baseline row."""
    if data.baseline is None:
        return "(sensitivity study not run)"
    out = []
    for r in data.rows:
        if r["factor"] == factor:
            v = data.judge(r)
            out += [f"{c} at {r['value']}" for c in CLAIMS if v[c][0] != data.baseline[c][0]]
    return "verdicts flipped: " + (", ".join(out) if out else "none")


def _friction_summary(f: Mapping[str, float]) -> list[str]:
    if not has_numbers(f, "max_abs_friction_high", "peak_contact_high", "peak_LC_low", "peak_LC_high"):
        return []
    return [
        f"In the converged model friction is small: at most {f['max_abs_friction_high']:.2f} N at mu = 0.02 against"
        f" a contact force peaking at {f['peak_contact_high']:.0f} N (C2). Raising mu from 0.008 to 0.02 moves the",
        f"peak LC force by {f['peak_LC_high'] - f['peak_LC_low']:+.2f} N and the peak MC force by"
        f" {f['peak_MC_high'] - f['peak_MC_low']:+.2f} N, fractions of a percent, not the 36-50% the paper",
        "reports (C3, C4); C1 turns on the sign of a sub-percent change of the contact force. Likely causes:",
        "",
    ]


_LINEARISATION = [
    "1. **A single linearisation per step.** The paper neglects Delta^2 terms and solves one linear system",
    "   per Newmark step; this package measured that scheme as not convergent (`kneedae compare`: about",
    "   0.25 deg of flexion and ~120 N of ligament force off at every step size, while with mu = 0 it is",
    "   second order: expanding about the previous state makes the Newmark trial velocity -v_n, so the",
    "   friction law is linearised at the opposite slip velocity, a gap that does not shrink with h). Tested: the",
    "   `method = newmark-linearised` row of the sensitivity table reruns every claim with that solver:",
    "",
]


def _causes(data: _Data) -> list[str]:
    """The likely causes of the disagreement, 2-4, each with what the sensitivity study says about it."""
    mono, total = _monotone_counts(data.table)
    return [
        "",
        "   A verdict that the linearised solver turns to \"agreed\" is one the paper may owe to its numerics",
        "   rather than to friction.",
        "2. **The friction sign rule.** The paper sets the friction direction by extension/flexion",
        "   (delta = +-gamma); the model uses the regularised Coulomb law against the slip velocity",
        "   (`docs/model.md#friction`). A rule fixed by the rotation sense applies the full mu N even where the",
        "   slip is nearly zero and may oppose the actual slip. The `friction.slip_velocity` rows (v_eps 1e-4 to",
        "   1e-2 m/s, from nearly sign(v_s) to",
        f"   strongly smoothed) bound the effect of the law's shape: {_flipped(data, 'friction.slip_velocity')}. The",
        "   paper's rule itself is not implemented here, so it is not tested directly.",
        "3. **The garbled equations.** The paper's equations of motion and its friction terms are partly",
        "   illegible and the model reconstructs them (`docs/model.md#decisions`). In this reconstruction body",
        "   mass enters only through the shank's mass and inertia (gravity is off in the paper preset), and "
        f"{mono} of the {total} force-against-mass curves at the",
        "   study's times are monotone; the paper's non-monotone patterns (a minimum for 70-90 kg, an AC",
        "   maximum at 80 kg; C6, C7) are not what this reconstruction produces: they may come from terms the",
        "   paper's garbled text hides, or from its numerics (the linearised row above tests the latter).",
        "4. **Undocumented inputs** (decisions, `docs/model.md#decisions`): "
        + "; ".join(f"`{k}`: {_flipped(data, k)}" for k in SENSITIVITY) + ".",
        "",
    ]


def _discussion(data: _Data) -> list[str]:
    """The discussion, its numbers computed from the CSVs."""
    return _friction_summary(data.friction_features) + _LINEARISATION + _c3_c4_numbers(data) + _causes(data)


def _relative(d: Path, start: Path | None = None) -> Path:
    """``d`` relative to ``start`` (default the working folder), or as given where no relative path exists."""
    try:
        return Path(os.path.relpath(d, start)) if start is not None else Path(os.path.relpath(d))
    except ValueError:  # another drive on Windows
        return d


def _figure(data: _Data, name: str) -> Path:
    """Where ``name`` is, or the same figure in the format the studies wrote it in (``--format svg``)."""
    path = data.path(name)
    if path.exists():
        return path
    found = [path.with_suffix(f".{fmt}") for fmt in FORMATS]
    return next((f for f in found if f.exists()), path)


def _claim_sections(data: _Data, here: Path) -> list[str]:
    """Per claim: the claim, its rule, its numbers and verdict, its figures (linked from ``here``) and what
    flips it."""
    flips = _flips(data)
    absent = {body_figure(f"force_{m}") for m in PAPER_LIGAMENTS if m not in data.ligaments}
    lines = ["| claim | verdict | flipped by sensitivity? |", "|---|---|---|"]
    lines += [f"| {c} | {data.verdicts[c][0]} | {_flip_text(flips[c], short=True)} |" for c in CLAIMS] + [""]
    for c, text in CLAIMS.items():
        found = [_figure(data, x) for x in FIGURES[c] if x not in absent]
        figures = [f"[{x.name}]({_relative(x, here)})" for x in found]
        lines += [f"## {c}", "", f"- Claim: {text}", f"- Rule: {rule_text(c)}",
                  f"- Numbers: {data.verdicts[c][1]}", f"- **Verdict: {data.verdicts[c][0]}**",
                  "- Figure: " + (", ".join(figures) or "none for this parameter set"),
                  "- Sensitivity: " + _flip_text(flips[c]), ""]
    return lines


_PREAMBLE = [
    "and then this command). The claims are those of `docs/model.md#the-papers-claims`. Verdicts are computed",
    "from the data by the rules stated in `kneedae/paper/claims.py` (`rule_c1` ... `rule_c8`); the sensitivity",
    "column says whether any one-factor change (the model's decisions, `docs/model.md#decisions`: initial strain,",
    "initial flexion, slip velocity, pulse duration and peak) or the paper's single-linearisation solver",
    "(`newmark-linearised`) changes the verdict.",
    "",
]


def write_report(figures_dir: Sources = FIG_DIR, path: str | Path = REPORT,
                 command: str = "python studies/run_studies.py report --write-committed") -> Path:
    """Write REPORT.md from the studies' CSVs only.

    Parameters
    ----------
    figures_dir : str, Path or mapping, default ``studies/figures``
        Where the studies wrote their CSV files and figures: one folder, or a folder per study (keys
        :data:`SOURCE_STUDIES`). The figures are linked relative to ``path``.
    path : str or Path, default ``studies/REPORT.md``
    command : str
        The command the report says it was generated by.

    Returns
    -------
    Path
        ``path``: per claim the claim, its rule, deciding numbers, verdict, figures and whether a sensitivity
        setting flips it; the sensitivity table; then the discussion.

    Raises
    ------
    FileNotFoundError
        A study's CSV file is missing (``sensitivity.csv`` may be).
    """
    data, path = _Data(figures_dir), Path(path)
    here = path.parent
    heat_map = _figure(data, SENSITIVITY_PNG)
    lines = ["# Paper claims C1-C8 against the model", "",
             f"Generated by `{command}` from the CSV files in {data.shown()} (do not edit by hand; rerun the studies",
             *_PREAMBLE, *_claim_sections(data, here),
             "## Sensitivity table", "", f"From `{_relative(data.path(SENSITIVITY_CSV))}`; figure "
             f"[{heat_map.name}]({_relative(heat_map, here)}). yes = agreed, no = not agreed, "
             "n/t = not testable.", "",
             *_sensitivity_summary(data), "",
             "## Discussion: where the model and the paper disagree", "", *_discussion(data)]
    path.parent.mkdir(parents=True, exist_ok=True)
    with Staging(path.parent, (path.name,), last=path.name) as stage:  # an old report or the whole new one
        (stage.folder / path.name).write_text("\n".join(lines) + "\n")
    return path


def parse_report(path: str | Path) -> dict[str, str]:
    """The verdict of each claim as written in REPORT.md.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict of str to str
        By claim, from its ``**Verdict: ...**`` line.
    """
    found, claim = {}, None
    for line in Path(path).read_text().splitlines():
        if re.fullmatch(r"## C\d+", line.strip()):
            claim = line.strip()[3:]
        elif claim and line.startswith("- **Verdict: "):
            found[claim] = line[len("- **Verdict: "):].rstrip("*")
            claim = None
    return found
