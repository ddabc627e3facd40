"""The march of a one-step method with the forward sensitivities of its states (for fitting).

Each step of :class:`~kneedae.solvers.stepping.SteppingSolver` is a Newton solve; differentiating it
(CasADi's forward mode through the rootfinder: the implicit-function theorem on the step's own
equations) carries ``k`` directional derivatives of the state along with the state. The directions
are seeds of the initial values and of the parameters ``p`` and ``l``, given at run time, so one
compiled march serves any choice of free parameters of the same number. The steps run as
``mapaccum`` pieces of :data:`~kneedae.codegen.SIZES` steps, compiled through the model's
:class:`~kneedae.codegen.Libraries` (cached on disk) or on CasADi's virtual machine, as the plain march.

On a frozen step sequence (``frozen=True``: the nodes an error-controlled run took, :mod:`.adaptive`) each
step is the controller's accepted attempt: after a change of h the method starts again from consistent
accelerations as the controlled run did (:func:`~.adaptive.stepped_from`), and each step's error measure
(:func:`~.adaptive.weighted_error`, at most 1 where the controller would accept the step) comes with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .. import codegen
from ..model import KneeModel
from .adaptive import index1_state, stepped_from, weighted_error
from .blocks import parts

if TYPE_CHECKING:
    from .stepping import SteppingSolver


@dataclass
class SensitivityRun:
    """States and sensitivities at the nodes of a march.

    Attributes
    ----------
    leaving, arriving : (n + 1, head) arrays
        ``(q, s, N, v, a)`` at each node (the head of the state, :attr:`~kneedae.model.Sizes.head` entries):
        the state a step starts from, and the one the step before reached. They differ only where the march
        started again (after a jump of the load).
    d_leaving, d_arriving : (n + 1, k, head) arrays
        Their derivatives along each of the ``k`` directions.
    worst : float
        The largest scaled step residual (NaN when one is not a number); a converged march keeps it
        within the solver's ``abstol``.
    step_error : float
        On a frozen step sequence, the largest step's error measure (:func:`~.adaptive.weighted_error`:
        at most 1 where every step passes the controller's test); NaN otherwise.
    """

    leaving: np.ndarray
    arriving: np.ndarray
    d_leaving: np.ndarray
    d_arriving: np.ndarray
    worst: float
    step_error: float = float("nan")


class SensitivityMarcher:
    """A one-step method's march with forward sensitivities in ``directions`` directions.

    Parameters
    ----------
    solver : SteppingSolver
        The method (its step, restart and starting value).
    model : KneeModel
    directions : int
        The number ``k`` of directional derivatives carried.
    frozen : bool, default False
        March a frozen step sequence of an error-controlled run (see the module docstring); the call then
        takes the tolerances.
    """

    def __init__(self, solver: SteppingSolver, model: KneeModel, directions: int, frozen: bool = False):
        self.k, self.frozen = int(directions), bool(frozen)
        scheme = solver.scheme(model)
        step = solver.step_function(model)
        ss, n_p, n_l = scheme.state_size, len(model.parameter_keys), len(model.ligaments)
        self.state_size, self.head = ss, model.sizes.head
        k = self.k
        x, dx = ca.MX.sym("x", ss), ca.MX.sym("dx", ss, k)
        t, h = ca.MX.sym("t"), ca.MX.sym("h")
        p, dp, l, dl = ca.MX.sym("p", n_p), ca.MX.sym("dp", n_p, k), ca.MX.sym("l", n_l), ca.MX.sym("dl", n_l, k)  # noqa: E741
        restart = solver.restart_function(model)
        zero = ca.MX.zeros(1, k)
        if self.frozen:
            h_x, tol = ca.MX.sym("h_x"), ca.MX.sym("tol", 2)
            restarted = restart(x, t - h, h, p, l)
            x_in = stepped_from(scheme, x, restarted, h, h_x)
            dx_in = ca.jtimes(x_in, ca.vertcat(x, p, l), ca.vertcat(dx, dp, dl))
            x1, worst, g = step(x_in, t, h, p, l)
            dx1 = step.forward(k)(x_in, t, h, p, l, x1, worst, g, dx_in, zero, zero, dp, dl)[0]
            err = weighted_error(scheme, x_in, x1, h, tol[0], tol[1], solver.settings.abstol,
                                 parts(restarted, model.sizes)[4], index1_state(model, x1, t, p, l)[0])
            sens_step = ca.Function("sensitivity_step", [x, dx, t, h, p, dp, l, dl, h_x, tol], [x1, dx1, worst, err])
        else:
            x1, worst, g = step(x, t, h, p, l)
            dx1 = step.forward(k)(x, t, h, p, l, x1, worst, g, dx, zero, zero, dp, dl)[0]
            sens_step = ca.Function("sensitivity_step", [x, dx, t, h, p, dp, l, dl], [x1, dx1, worst])
        x_r = restart(x, t, h, p, l)
        self._restart = ca.Function("sensitivity_restart", [x, dx, t, h, p, dp, l, dl],
                                    [x_r, ca.jtimes(x_r, ca.vertcat(x, p, l), ca.vertcat(dx, dp, dl))])
        init, d_init = ca.MX.sym("init", self.head), ca.MX.sym("d_init", self.head, k)
        x0 = solver.start_symbolic(scheme, scheme.start(*parts(init, model.sizes)), h, p, l)
        self._start = ca.Function("sensitivity_start", [init, d_init, h, p, dp, l, dl],
                                  [x0, ca.jtimes(x0, ca.vertcat(init, p, l), ca.vertcat(d_init, dp, dl))])
        label = f"{solver.name.replace('-', '_')}_sensitivity{'_frozen' if self.frozen else ''}_{k}"
        marches = [self._piece(sens_step, label, size) for size in codegen.SIZES]
        built = model.libraries.build(label, marches) if solver.settings.compiled else None
        self.compiled = built is not None
        self._functions = {size: f for size, f in zip(codegen.SIZES, marches)}
        self._evaluators = ({size: codegen.Evaluator(built[f.name()]) for size, f in self._functions.items()}
                            if built is not None else {})

    @staticmethod
    def _piece(sens_step: ca.Function, label: str, size: int) -> ca.Function:
        names = ["x0", "dx0", "t", "h", "p", "dp", "l", "dl", "h_x", "tol"][:sens_step.n_in()]
        mapped = ("t", "h", "h_x")
        args = [ca.MX.sym(n, sens_step.size1_in(i), sens_step.size2_in(i) * (size if n in mapped else 1))
                for i, n in enumerate(names)]
        inputs = [a if n in mapped or n in ("x0", "dx0") else ca.repmat(a, 1, size) for n, a in zip(names, args)]
        outs = sens_step.mapaccum(f"{label}_accum_{size}", size, [0, 1], [0, 1])(*inputs)
        return ca.Function(f"{label}_march_{size}", args, list(outs))

    def __call__(self, init: np.ndarray, d_init: np.ndarray, grid: np.ndarray, restarts: tuple[int, ...],
                 p: np.ndarray, dp: np.ndarray, l: np.ndarray, dl: np.ndarray,  # noqa: E741
                 tolerances: tuple[float, float] | None = None) -> SensitivityRun:
        """March from the consistent initial values over ``grid``.

        Parameters
        ----------
        init : (head,) array
            ``(q0, s0, N0, v0, a0)``.
        d_init : (k, head) array
            Their derivatives along each direction.
        grid : (n + 1,) array
            The nodes of the march (with the load's jumps, :func:`~kneedae.solvers.grid.with_breaks`).
        restarts : tuple of int
            The rows where the method starts again after a jump of the load.
        p, l : arrays
            The parameter vector and reference lengths.
        dp, dl : (k, n_p) and (k, n_l) arrays
            Their derivatives along each direction.
        tolerances : (rtol, atol), optional
            A frozen march's tolerances (those of the error-controlled run that took its steps).

        Returns
        -------
        SensitivityRun
        """
        n, k, ss = len(grid) - 1, self.k, self.state_size
        t, h = np.ascontiguousarray(grid[1:], dtype=float), np.ascontiguousarray(np.diff(grid), dtype=float)
        args = [np.ascontiguousarray(a, dtype=float) for a in (p, dp, l, dl)]
        states, sens, worst, err = np.empty((n + 1, ss)), np.empty((n + 1, k, ss)), np.empty(n), np.full(n, np.nan)
        extra: list[np.ndarray] = []
        if self.frozen:
            if tolerances is None:
                raise ValueError("a frozen march needs the tolerances of the run that took its steps")
            h_x = np.concatenate([h[:1], h[:-1]])  # the step that made each step's start
            restarted = [r for r in restarts if 0 < r < n]
            h_x[restarted] = h[restarted]  # started again there: no change of h to make up for
            extra = [np.ascontiguousarray(h_x), np.ascontiguousarray(tolerances, dtype=float)]
        x0, dx0 = self._start(init, np.asarray(d_init, dtype=float).T, float(h[0]), args[0], args[1].T, args[2],
                              args[3].T)
        states[0], sens[0] = np.array(x0).ravel(), np.array(dx0).T
        leaving_rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        first = 0
        for stop in sorted({r for r in restarts if 0 < r < n}) + [n]:
            if first > 0:  # the method starts again after a jump of the load
                xr, dxr = self._restart(states[first], sens[first].T, float(grid[first]), float(h[first]), args[0],
                                        args[1].T, args[2], args[3].T)
                leaving_rows[first] = (np.array(xr).ravel(), np.array(dxr).T)
            x_start, dx_start = leaving_rows.get(first, (states[first], sens[first]))
            self._march(x_start, dx_start, states, sens, worst, err, t, h, first, stop - first, args, extra)
            first = stop
        leaving, d_leaving = states.copy(), sens.copy()
        for row, (x, dx) in leaving_rows.items():
            leaving[row], d_leaving[row] = x, dx
        bad = not np.all(np.isfinite(worst))
        step_error = float(np.max(err, initial=0.0)) if self.frozen else float("nan")
        head = self.head
        return SensitivityRun(leaving[:, :head], states[:, :head], d_leaving[:, :, :head], sens[:, :, :head],
                              float("nan") if bad else float(np.max(worst, initial=0.0)), step_error)

    def _march(self, x0: np.ndarray, dx0: np.ndarray, states: np.ndarray, sens: np.ndarray, worst: np.ndarray,
               err: np.ndarray, t: np.ndarray, h: np.ndarray, first: int, n: int, args: list[np.ndarray],
               extra: list[np.ndarray]) -> None:
        """Steps ``first`` to ``first + n`` from ``(x0, dx0)``, in place, by pieces (``extra``: a frozen march's
        ``h_x`` over the whole grid and its tolerances)."""
        x, dx = np.ascontiguousarray(x0), np.ascontiguousarray(dx0)
        for start, size in codegen.pieces(n):
            i = first + start
            more = [extra[0][i:i + size], extra[1]] if self.frozen else []
            if self.compiled:
                outs = [states[i + 1:i + size + 1], sens[i + 1:i + size + 1], worst[i:i + size]]
                self._evaluators[size]([x, dx, t[i:i + size], h[i:i + size], *args, *more],
                                       outs + ([err[i:i + size]] if self.frozen else []))
            else:
                vm_more = [more[0][None, :], more[1]] if more else []
                res = self._functions[size](x, dx.T, t[None, i:i + size], h[None, i:i + size], args[0],
                                            args[1].T, args[2], args[3].T, *vm_more)
                states[i + 1:i + size + 1] = np.array(res[0]).T
                sens[i + 1:i + size + 1] = np.array(res[1]).T.reshape(size, self.k, self.state_size)
                worst[i:i + size] = np.array(res[2]).ravel()
                if self.frozen:
                    err[i:i + size] = np.array(res[3]).ravel()
            x, dx = states[i + size], sens[i + size]
