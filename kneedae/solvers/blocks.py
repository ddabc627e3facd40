"""Where each block of the unknowns sits in the solvers' states, by the model's :class:`~kneedae.model.Sizes`.

Every one-step method's state starts with the head ``(q, s, N, v, a)`` (:attr:`~kneedae.model.Sizes.head`
entries), and its step solves for ``z = (q, s, N)`` (:attr:`~kneedae.model.Sizes.z`); IDAS's differential state is
``(q, s, v, w)`` and its algebraic one ``(a, b, N)``. N is a vector of ``Sizes.N`` multipliers, the first of them
the contact force the lift-off logic and the self-check read (:func:`contact_column`). A solution's ``N``, like
any per-step array of N a user sees, has one column per multiplier, or none where there is one
(:func:`public_multipliers`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..model import Sizes


def _blocks(*lengths: int) -> tuple[slice, ...]:
    """Consecutive slices of the given lengths, from 0."""
    out, start = [], 0
    for length in lengths:
        out.append(slice(start, start + length))
        start += length
    return tuple(out)


def head(sizes: Sizes) -> tuple[slice, slice, slice, slice, slice]:
    """The slices of ``q, s, N, v, a`` in the head of a one-step method's state."""
    q, s, n, v, a = _blocks(sizes.q, sizes.s, sizes.N, sizes.q, sizes.q)
    return q, s, n, v, a


def differential(sizes: Sizes) -> tuple[slice, slice, slice, slice]:
    """The slices of ``q, s, v, w`` in IDAS's differential state."""
    q, s, v, w = _blocks(sizes.q, sizes.s, sizes.q, sizes.s)
    return q, s, v, w


def algebraic(sizes: Sizes) -> tuple[slice, slice, slice]:
    """The slices of ``a, b, N`` in IDAS's algebraic state."""
    a, b, n = _blocks(sizes.q, sizes.s, sizes.N)
    return a, b, n


def parts(x: Any, sizes: Sizes) -> tuple[Any, Any, Any, Any, Any]:
    """``(q, s, N, v, a)`` from the head of a scheme's state, a vector (numpy or CasADi); N is a vector."""
    q, s, n, v, a = head(sizes)
    return x[q], x[s], x[n], x[v], x[a]


def columns(states: np.ndarray, sizes: Sizes) -> tuple[np.ndarray, ...]:
    """``(q, s, N, v, a)`` of states one per row (numpy), each (n, its size)."""
    return tuple(states[:, block] for block in head(sizes))


def unknowns(z: Any, sizes: Sizes) -> tuple[Any, Any, Any]:
    """``(q, s, N)`` from a step's unknowns ``z``."""
    q, s, n = _blocks(sizes.q, sizes.s, sizes.N)
    return z[q], z[s], z[n]


def contact_column(sizes: Sizes) -> int:
    """Where the contact force, the first multiplier N[0], sits in the head of a state."""
    return sizes.q + sizes.s


def public_multipliers(N: np.ndarray, sizes: Sizes) -> np.ndarray:
    """Per-step multipliers ``(n, sizes.N)`` as a solution holds them: ``(n,)`` where the model has one."""
    return N[:, 0] if sizes.N == 1 else N


def by_rows(N: Any) -> np.ndarray:
    """A solution's per-step multipliers (``(n,)`` or ``(n, k)``) with one row per step: ``(n, k)``."""
    N = np.asarray(N)
    return N.reshape(len(N), -1)


def contact_force(N: Any) -> np.ndarray:
    """The contact force, the first multiplier, from a solution's per-step multipliers (``(n,)`` or ``(n, k)``)."""
    N = np.asarray(N)
    return N if N.ndim == 1 else N[:, 0]


def first(N: Any) -> float:
    """The contact force from the multipliers of one state (a float, or a vector of ``Sizes.N``)."""
    return float(np.ravel(np.asarray(N, dtype=float))[0])
