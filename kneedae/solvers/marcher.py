"""The compiled march of a one-step method: its step mapped over pieces of :data:`kneedae.codegen.SIZES` steps
(``mapaccum``), the model's outputs at each new state computed in the same call, on CasADi's virtual machine or
compiled and cached on disk (:mod:`kneedae.codegen`): the same Function, the same numbers. A march is compiled
once it pays (:class:`kneedae.codegen.WhenItPays`): at once where the library is cached, else after the solver's
``compile_after`` steps on the virtual machine (never with ``compile_after`` None).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .. import codegen
from ..model import Sizes
from .blocks import parts

#: This file's digest, in the recipe of a compiled march (a change here builds its library again).
_THIS_MODULE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest().encode()


class Marcher:
    """Steps of a scheme by pieces of :data:`codegen.SIZES`, compiled or on the virtual machine, with the
    model's outputs at each new state computed in the same call (no second pass over the run)."""

    def __init__(self, step: ca.Function, outputs: ca.Function, libraries: codegen.Libraries,
                 compile_after: int | None, label: str):
        self.step, self._outputs, self._label = step, outputs, label
        # The blocks of the state, as the outputs take them: outputs(q, s, N, v, t, p, l).
        self._sizes = Sizes(outputs.size1_in(0), outputs.size1_in(1), outputs.size1_in(2))
        self._built: dict[int, ca.Function] = {}
        self._step_outputs: ca.Function | None = None
        n, n_p, n_l = step.size1_in(0), step.size1_in(3), step.size1_in(4)
        n_g, n_y = step.size1_out(2), outputs.size1_out(0)
        signatures: dict[str, codegen.Signature] = {
            f"{label}_march_{size}": (((n, 1), (1, size), (1, size), (n_p, 1), (n_l, 1)),
                                      ((n, size), (1, size), (n_g, size), (n_y, size)))
            for size in codegen.SIZES}
        # The recipe of the library: the step and outputs it maps, and this module (which maps them).
        recipe = b"\n".join([step.serialize().encode(), outputs.serialize().encode(), _THIS_MODULE_DIGEST,
                             repr(codegen.SIZES).encode()])
        every = lambda: [self._march(size) for size in codegen.SIZES]  # noqa: E731
        self._library = codegen.WhenItPays(libraries, label, recipe, signatures, every, compile_after)

    @property
    def compiled(self) -> bool:
        """Whether the march runs compiled (from now on: it may have begun on the virtual machine)."""
        return self._library.functions is not None

    def _with_outputs(self) -> ca.Function:
        """One step and the model's outputs at its new state: ``(x_n, t, h, p, l) -> (x, worst, g, y)``."""
        if self._step_outputs is None:
            step, label = self.step, self._label
            xn, t, h = ca.MX.sym("x_n", step.size1_in(0)), ca.MX.sym("t"), ca.MX.sym("h")
            p, l = ca.MX.sym("p", step.size1_in(3)), ca.MX.sym("l", step.size1_in(4))  # noqa: E741
            x, worst, g = step(xn, t, h, p, l)
            q, s, N, v, _ = parts(x, self._sizes)
            self._step_outputs = ca.Function(f"{label}_step_outputs", [xn, t, h, p, l],
                                             [x, worst, g, self._outputs(q, s, N, v, t, p, l)])
        return self._step_outputs

    def _march(self, size: int) -> ca.Function:
        """The march of ``size`` steps on the virtual machine, built when first needed: a short run between a
        table's rows never pays for the 1000-step piece (46 ms to build on the paper's model)."""
        if size not in self._built:
            step, label = self.step, self._label
            p, l = ca.MX.sym("p", step.size1_in(3)), ca.MX.sym("l", step.size1_in(4))  # noqa: E741
            x0, ts, hs = ca.MX.sym("x0", step.size1_in(0)), ca.MX.sym("t", 1, size), ca.MX.sym("h", 1, size)
            X, W, G, Y = self._with_outputs().mapaccum(f"{label}_accum_{size}", size, [0], [0])(
                x0, ts, hs, ca.repmat(p, 1, size), ca.repmat(l, 1, size))
            self._built[size] = ca.Function(f"{label}_march_{size}", [x0, ts, hs, p, l], [X, W, G, Y])
        return self._built[size]

    def function(self, size: int) -> ca.Function:
        """The march of ``size`` steps (one of :data:`codegen.SIZES`): compiled where it was compiled.

        ``(x_0, t (1 x size), h (1 x size), p, l) -> (X, worst, G, Y)``: the states after each step,
        each step's largest scaled residual, the event indicators and the outputs at each new state.
        """
        if self.compiled:
            return self._library.evaluator(f"{self._label}_march_{size}").function
        return self._march(size)

    def __call__(self, rows: Rows, t: np.ndarray, h: np.ndarray, first: int, n: int, p: np.ndarray,
                 l: np.ndarray) -> None:  # noqa: E741
        """Steps ``first`` to ``first + n`` in place: ``rows.states[first + 1:first + n + 1]`` and their
        outputs, and ``worst``, ``g`` of each step; ``t`` and ``h`` are each step's end time and length."""
        for start, size in codegen.pieces(n):
            k = first + start
            new, steps = slice(k + 1, k + size + 1), slice(k, k + size)
            if self.compiled:
                self._library.evaluator(f"{self._label}_march_{size}")(
                    [rows.states[k], t[steps], h[steps], p, l],
                    [rows.states[new], rows.worst[steps], rows.g[steps], rows.y[new]])
                continue
            march, began = self._march(size), time.perf_counter()
            X, W, G, Y = march(rows.states[k], t[None, steps], h[None, steps], p, l)
            rows.states[new], rows.worst[steps], rows.g[steps], rows.y[new] = \
                np.array(X).T, np.array(W).ravel(), np.array(G).T, np.array(Y).T
            self._library.ran(size, time.perf_counter() - began)


@dataclass
class Rows:
    """What a march fills, row by row: the states (row 0 the start), their outputs, and per step its largest
    scaled residual and the event indicators at its new state."""

    states: np.ndarray
    y: np.ndarray
    worst: np.ndarray
    g: np.ndarray

    @classmethod
    def empty(cls, steps: int, state_size: int, outputs: int, events: int) -> Rows:
        return cls(np.empty((steps + 1, state_size)), np.empty((steps + 1, outputs)), np.full(steps, np.nan),
                   np.empty((steps, events)))


