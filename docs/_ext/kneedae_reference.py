"""The site's generated reference pages: the command line from its parser, the parameter catalogue from the
schema, the API from ``kneedae.__all__``; written into ``docs/_generated/`` when a build starts (not
committed), so that they cannot disagree with the code.

Also usable without Sphinx: ``pages()`` returns ``{file name: Markdown text}`` (the tests read it).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

GENERATED = Path(__file__).resolve().parents[1] / "_generated"


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(getattr(a, "choices", None), dict))
    return dict(action.choices)


#: A long option in running text: ``--config``, ``--set``, ``--t-end`` (not the ``--`` of ``a -- b``).
OPTION = re.compile(r"(?<![\w`-])--[a-z][a-z0-9-]*")


def literal_options(text: str) -> str:
    """``text`` with every long option a code span: in running text the site would set ``--config`` with an
    en dash ("\u2013config"), and a command copied from it would fail."""
    return OPTION.sub(lambda m: f"`{m.group(0)}`", text)


def cli_page() -> str:
    """The command line reference: every command's usage, description and options, from the parser."""
    from kneedae import cli

    parser = cli.build_parser()
    lines = ["# Command line reference", "",
             "Generated from the parser of `kneedae` (`kneedae COMMAND --help` prints the same).", "",
             "```none", parser.format_usage().strip(), "```", "", literal_options(parser.description or ""), ""]
    for name, sub in _subparsers(parser).items():
        lines += [f"## kneedae {name}", "", literal_options(cli.COMMANDS[name][1]), "", "```none",
                  sub.format_usage().strip(), "```", ""]
        lines += _options(sub)
        nested = [a for a in sub._actions if isinstance(getattr(a, "choices", None), dict)]
        for inner, test in (dict(nested[0].choices) if nested else {}).items():  # kneedae test drawer, ...
            lines += [f"### kneedae {name} {inner}", "", literal_options(test.description or ""), "", "```none",
                      test.format_usage().strip(), "```", ""]
            lines += _options(test)
    return "\n".join(lines)


def _options(sub: argparse.ArgumentParser) -> list[str]:
    lines = []
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        flags = ", ".join(f"`{o}`" for o in action.option_strings) or f"`{action.metavar or action.dest}`"
        metavar = "" if action.nargs == 0 or not action.option_strings else \
            f" {action.metavar or action.dest.upper()}"
        choices = f" (one of {', '.join(map(str, action.choices))})" if action.choices and \
            not isinstance(action.choices, dict) else ""
        text = literal_options((action.help or "").replace("%%", "%"))
        lines.append(f"- {flags}{metavar}{choices}: {text}")
    lines.append("")
    return lines


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|")


def parameters_page() -> str:
    """The parameter catalogue: every key with its unit, default, range, meaning and law."""
    from kneedae.catalogue import _shown, params

    lines = ["# Parameter catalogue", "",
             "Every key of a parameter set, generated from the schema that validation reads (`kneedae params "
             "[PATTERN]` prints the same; `kd.params(pattern)` returns it as records). The default is the `paper` "
             "preset's value; the range is checked before any work, and a value outside it is refused in one line "
             "naming the key, the value and the range. The ligaments are the preset's; one of your own has the "
             "same keys (`ligaments.<name>.stiffness`, `.tibia` and `.femur` required).", "",
             "| key | default | unit | range | meaning | law |", "|---|---|---|---|---|---|"]
    for r in params():
        lines.append(f"| `{r.key}` | {_cell(_shown(r.default))} | {_cell(r.unit)} | {_cell(r.range)} | "
                     f"{_cell(r.meaning)} | {_cell(r.law)} |")
    return "\n".join(lines) + "\n"


def api_page() -> str:
    """The API reference: every name of ``kneedae.__all__``, from its docstring."""
    import kneedae

    lines = ["# Python API reference", "", "Every public name of `kneedae` (`kneedae.__all__`), from its docstring.",
             "", "```{eval-rst}", ".. currentmodule:: kneedae", ""]
    for name in sorted(kneedae.__all__, key=str.lower):
        obj = getattr(kneedae, name)
        if name == "__version__":
            lines += [".. data:: __version__", "", "   The version of kneedae.", ""]
        elif isinstance(obj, type):
            lines += [f".. autoclass:: {name}", "   :members:", ""]
        elif callable(obj):
            lines += [f".. autofunction:: {name}", ""]
        else:
            lines += [f".. autodata:: {name}", "   :annotation:", ""]
    lines += ["```", ""]
    return "\n".join(lines)


def pages() -> dict[str, str]:
    return {"cli.md": cli_page(), "parameters.md": parameters_page(), "api.md": api_page()}


def write_pages(app: Any = None) -> None:
    GENERATED.mkdir(exist_ok=True)
    for name, text in pages().items():
        path = GENERATED / name
        if not path.exists() or path.read_text() != text:  # unchanged pages keep their time: no rebuild
            path.write_text(text)


def setup(app: Any) -> dict[str, Any]:
    app.connect("builder-inited", write_pages)
    return {"parallel_read_safe": True, "version": "1"}
