"""Numbers read from text (a TOML literal, a CSV cell) and checked: the one place every input reads them.

A literal too large for a float is kept as an :class:`Overflowed` (TOML reads ``1e400`` as ``inf``), so that
the check (:func:`number`) can name it for what it is.
"""

from __future__ import annotations

import math
import re
from typing import Any

from .errors import ParameterError


class Overflowed(float):
    """A number literal too large for a float: infinite, with the text it was written as (TOML reads
    ``1e400`` or a float of 5000 digits as ``inf``; :func:`number` refuses it by what it is)."""

    text: str

    def __new__(cls, text: str) -> Overflowed:
        out = super().__new__(cls, -math.inf if text.lstrip().startswith("-") else math.inf)
        out.text = text
        return out

    def __reduce__(self) -> tuple[type, tuple[str]]:  # copies (a parameter set is deep-copied) keep the text
        return Overflowed, (self.text,)


def read_float(text: str) -> float:
    """``float(text)`` (a TOML float literal, a CSV cell), or an :class:`Overflowed` where it does not fit a float."""
    value = float(text)
    if math.isinf(value) and text.strip().lstrip("+-").lower() not in ("inf", "infinity"):
        return Overflowed(text)
    return value


#: A number as a CSV cell writes it: ASCII digits, an optional sign, point and exponent (or inf and nan, which
#: the checks refuse by name). Python's ``float`` also reads ``6_0`` and other scripts' digits.
CELL_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[+-]?(?:inf(?:inity)?|nan)",
                         re.IGNORECASE)


def read_cell(text: str) -> float:
    """A CSV cell (surrounding blanks aside) as :func:`read_float` reads it, if it is a number in
    :data:`CELL_NUMBER`'s grammar; ``ValueError`` otherwise."""
    if not CELL_NUMBER.fullmatch(text.strip(" \t")):
        raise ValueError(f"not a number: {text!r}")
    return read_float(text.strip(" \t"))


def number(key: str, value: Any) -> float:
    """A finite float from an int or float (never a bool), or ParameterError naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(key, value, "expected a number")
    if isinstance(value, Overflowed):
        shown = value.text if len(value.text) <= 40 else f"<number of {len(value.text)} characters>"
        raise ParameterError(key, shown, "does not fit a floating-point number")
    try:
        out = float(value)
    except OverflowError:  # an integer of hundreds of digits
        raise ParameterError(key, f"<integer of {len(str(value))} digits>", "does not fit a floating-point number") \
            from None
    if not math.isfinite(out):
        raise ParameterError(key, out, "must be finite")
    return out


def plain(value: Any) -> Any:
    """``value`` with numpy's numbers and arrays as Python's (``np.int64(50)`` is 50, an array a list, a list of
    numpy numbers a list of Python's), so that a value from numpy is the number it is; anything else as it is."""
    if type(value).__module__ == "numpy":
        return value.tolist() if hasattr(value, "tolist") else value
    if isinstance(value, (list, tuple)) and any(type(v).__module__ == "numpy" for v in value):
        return [plain(v) for v in value]
    return value
