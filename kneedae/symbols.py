"""A parameter vector read by key: the model's physics and its parts name parameters, never count positions."""

from __future__ import annotations

from typing import Any

import casadi as ca


class ParameterReader:
    """The symbolic parameter vector ``p`` read by key, so the physics never counts positions."""

    def __init__(self, keys: list[str], p: Any):
        self._entries = dict(zip(keys, ca.vertsplit(p)))

    def __getitem__(self, key: str) -> Any:
        return self._entries[key]

    def vector(self, key: str) -> list:
        """The entries ``key[0]``, ``key[1]``, ... in order."""
        out, i = [], 0
        while f"{key}[{i}]" in self._entries:
            out.append(self._entries[f"{key}[{i}]"])
            i += 1
        return out
