"""TOML written from plain data (the reverse of :mod:`tomllib`, which only reads): a parameter set's file
(:meth:`kneedae.Parameters.to_toml`) and a sweep spec given as a mapping (:func:`kneedae.sweep.spec.as_spec`)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

#: The characters of a TOML bare key.
BARE_KEY = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")


def key(name: Any) -> str:
    """A key: bare where TOML allows it, else a basic string. A key that is not a string is a ``TypeError``."""
    if not isinstance(name, str):
        raise TypeError(f"the key {name!r} is not a string")
    return name if name and all(c in BARE_KEY for c in name) else text(name)


def text(value: str) -> str:
    """A basic string: JSON's escapes are TOML's, as long as no character beyond U+FFFF is escaped."""
    return json.dumps(value, ensure_ascii=False)


def value(v: Any, numbers_as_float: bool = False) -> str:
    """A value (a string, a number, a boolean, a list or a table of them, a table inline); ``numbers_as_float``:
    every number written as a float (a parameter set's). A value TOML has no word for is a ``TypeError``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) and not numbers_as_float:
        return str(v)
    if isinstance(v, (int, float)):
        v = float(v)
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return text(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{key(k)} = {value(x, numbers_as_float)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value(x, numbers_as_float) for x in v) + "]"
    raise TypeError(f"{type(v).__name__} {v!r} is not a TOML value")


def table(name: str, rows: Mapping[str, Any], numbers_as_float: bool = False) -> list[str]:
    """The lines of the table ``[name]`` (a dotted name as it is) and a blank line after it."""
    return [f"[{name}]"] + [f"{key(k)} = {value(v, numbers_as_float)}" for k, v in rows.items()] + [""]


def document(data: Mapping[str, Any]) -> str:
    """``data`` (its plain keys, then its tables, a table's table inline) as the TOML that reads back as it."""
    lines = [f"{key(k)} = {value(v)}" for k, v in data.items() if not isinstance(v, Mapping)]
    for name, rows in data.items():
        if isinstance(rows, Mapping):
            lines += [""] + table(key(name), rows)[:-1]
    return "\n".join(lines).lstrip("\n") + "\n"
