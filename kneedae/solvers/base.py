"""What every solver shares: the interface and the run-stopping checks."""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import weakref
from abc import ABC, abstractmethod

import numpy as np

from .. import codegen
from ..model import KneeModel
from ..parameters import Parameters
from ..solution import SimulationError, Solution


class Solver(ABC):
    """A solver takes a model and a parameter set and returns a :class:`~kneedae.Solution`.

    Subclasses implement :meth:`solve`; a failed run raises :class:`~kneedae.SimulationError`
    carrying the solution up to the last good time.
    """

    #: Name written as ``solver`` in summary.json.
    name: str = ""

    @abstractmethod
    def solve(self, model: KneeModel, params: Parameters, t_end: float | None = None) -> Solution:
        """Integrate from the consistent initial state to ``t_end`` (default ``simulation.t_end``)."""

    @property
    @abstractmethod
    def settings(self) -> dict:
        """The solver's options, as written to summary.json."""


def first_violation(
    params: Parameters, t: np.ndarray, s: np.ndarray, N: np.ndarray
) -> tuple[int, str, float, str] | None:
    """The first row where the single-point contact model stops holding, or None.

    Returns ``(row, cause, value, detail)``: lift-off when N <= 0, ``domain`` when a contact point
    leaves its profile's validity interval.
    """
    lo1, hi1 = params["femur.domain"]
    lo2, hi2 = params["tibia.domain"]
    bad_n = N <= 0
    bad_f = (s[:, 0] < lo1) | (s[:, 0] > hi1)
    bad_t = (s[:, 1] < lo2) | (s[:, 1] > hi2)
    bad = bad_n | bad_f | bad_t | ~np.isfinite(N)
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    if not np.isfinite(N[i]):
        return i, "non-finite", float(N[i]), "the contact force is not a finite number"
    if bad_n[i]:
        detail = "contact force N <= 0: the bones separate, single-point contact no longer holds"
        return i, "lift-off", float(N[i]), detail
    if bad_f[i]:
        return i, "domain", float(s[i, 0]), f"femoral contact point xc left the femur's domain [{lo1}, {hi1}]"
    return i, "domain", float(s[i, 1]), f"tibial contact point xc' left the tibia's domain [{lo2}, {hi2}]"


def time_grid(t_end: float, dt: float) -> np.ndarray:
    """Uniform steps of ``dt`` from 0, the last one shortened to land on ``t_end`` exactly."""
    n = int(np.ceil(t_end / dt - 1e-9))
    t = np.arange(n + 1) * dt
    t[-1] = t_end
    return t


def stop(sol: Solution, row: int, cause: str, value: float, detail: str) -> SimulationError:
    """A SimulationError at ``row`` with the solution up to the row before, marked incomplete."""
    partial = sol.truncated(max(row, 1))
    err = SimulationError(float(sol.t[row]), cause, value, detail)
    partial.complete, partial.error = False, str(err)
    err.solution = partial
    return err


@contextlib.contextmanager
def casadi_errors_quiet(passthrough: bool = True):
    """Hold back what CasADi writes to stderr while a call fails.

    A failing CasADi call dumps every input of every nested Function to stderr (through Python's
    ``sys.stderr`` or the C stream) before it raises; the solvers turn the failure into one
    SimulationError instead. Text written by a call that succeeds is passed on, unless
    ``passthrough`` is False; either way it is left in the yielded list.
    """
    held: list[str] = []
    sys.stderr.flush()
    saved_fd, saved_stream = os.dup(2), sys.stderr
    buffer = io.StringIO()
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        sys.stderr = buffer
        failed = False
        try:
            yield held
        except Exception:
            failed = True
            raise
        finally:
            sys.stderr = saved_stream
            os.dup2(saved_fd, 2)
            os.close(saved_fd)
            capture.seek(0)
            text = capture.read().decode(errors="replace") + buffer.getvalue()
            held.append(text)
            if text and passthrough and not failed:
                sys.stderr.write(text)


_OUTPUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def use_compiled(option: bool | None) -> bool:
    """Whether a solver with option ``compiled`` tries compiled code: None follows ``KNEEDAE_COMPILE``."""
    return codegen.compile_enabled() if option is None else bool(option)


def model_outputs(model: KneeModel, t, q, s, N, v, p, l, compiled: bool) -> np.ndarray:  # noqa: E741
    """Every output of ``model.outputs`` at the given states, as an (n, k) array.

    With ``compiled``, the outputs run as compiled C over the grid (built once per model, falling
    back to the CasADi virtual machine when no compiler is available); the values are the same.
    """
    n = len(t)
    if compiled:
        if model not in _OUTPUTS:
            built = codegen.build("outputs", codegen.mapped_functions(model.outputs, "outputs", 2))
            _OUTPUTS[model] = codegen.chunked_map(built, "outputs") if built else None
        evaluate = _OUTPUTS[model]
        if evaluate is not None:
            mapped = [np.ascontiguousarray(x, dtype=float) for x in (q, s, np.reshape(N, (n, 1)), v,
                                                                      np.reshape(t, (n, 1)))]
            shared = [np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(l, dtype=float)]
            return evaluate(mapped, shared, np.empty((n, model.outputs.size1_out(0))))
    return np.array(model.outputs(q.T, s.T, np.asarray(N)[None, :], v.T, np.asarray(t)[None, :], p, l)).T
