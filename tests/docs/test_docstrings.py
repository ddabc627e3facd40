"""The examples in the package's docstrings (shown on the site's API pages) run and print what they say."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import kneedae

MODULES = sorted(m.name for m in pkgutil.walk_packages(kneedae.__path__, "kneedae.") if not m.name.endswith("__main__"))


def _with_examples() -> list[str]:
    out = []
    for name in MODULES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.origin and ">>> " in open(spec.origin, encoding="utf-8").read():
            out.append(name)
    return out


@pytest.mark.parametrize("name", _with_examples())
def test_the_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
