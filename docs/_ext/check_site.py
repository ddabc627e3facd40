"""Check a built documentation site: its pages name every command of the command line, every parameter key
of the catalogue and every public name of ``kneedae`` (``kneedae.__all__``), and no option is shown with an en
or em dash in place of its ``--`` (as the site's typography sets ``--config`` in running text).

Usage: ``python docs/_ext/check_site.py docs/_build/html`` (after ``sphinx-build -W -b html docs
docs/_build/html``); prints what is missing and exits 1, or prints a one-line count and exits 0.
"""

from __future__ import annotations

import html
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def site_text(folder: Path) -> str:
    """The text of every HTML page of the site, tags removed, entities decoded."""
    pages = sorted(folder.rglob("*.html"))
    if not pages:
        raise SystemExit(f"{folder}: no HTML pages; build the site first")
    return "\n".join(html.unescape(re.sub(r"<[^>]+>", " ", p.read_text(errors="replace"))) for p in pages)


def missing(text: str) -> dict[str, list[str]]:
    """What the site's text does not name: commands, parameter keys, public names."""
    import kneedae
    from kneedae.catalogue import every_key

    words = set(re.findall(r"[\w.\[\]<>-]+", text))  # <> for the keys of a named part (muscles.<name>.peak)
    return {
        "commands": [c for c in _commands() if f"kneedae {c}" not in text],
        "parameter keys": [k for k in every_key() if k not in words],
        "public names": [n for n in kneedae.__all__ if n not in words and f"kneedae.{n}" not in words],
    }


def dashed_options(text: str) -> list[str]:
    """The options the site's text shows with an en or em dash for their ``--`` ("\u2013config", as the site's
    typography sets ``--config`` outside a code span): a command copied from the page would fail."""
    options = {o[2:] for sub in _commands().values() for a in sub._actions for o in a.option_strings
               if o.startswith("--")}
    return sorted({d + o for d, o in re.findall(r"([\u2013\u2014])([a-z][\w-]*)", text) if o in options})


def _commands() -> dict:
    from kneedae import cli

    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(getattr(a, "choices", None), dict))
    return dict(action.choices)


def main(argv: list[str]) -> int:
    folder = Path(argv[0] if argv else ROOT / "docs" / "_build" / "html")
    text = site_text(folder)
    found, dashed = missing(text), dashed_options(text)
    if any(found.values()) or dashed:
        for what, names in found.items():
            if names:
                print(f"the site does not name these {what}: {', '.join(names)}")
        if dashed:
            print(f"the site shows these options with a dash for their --: {', '.join(dashed)} (write them as "
                  "code: `--option`)")
        return 1
    print(f"{folder}: every command, parameter key and public name is on the site, every option with its --")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
