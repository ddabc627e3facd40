"""The differentiable march of a one-step method, for fitting: its steps on a fixed grid as one CasADi graph in
the initial values and the parameters, sampled at the data's times on the method's interpolant, so that IPOPT
differentiates through the run (:mod:`kneedae.fitting`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .blocks import head

if TYPE_CHECKING:
    from ..model import KneeModel
    from .stepping import SteppingSolver


def differentiable_samples(solver: SteppingSolver, model: KneeModel, grid: np.ndarray, times: np.ndarray,
                           restarts: tuple[int, ...] = ()) -> ca.Function:
    """The fit's differentiable march of ``solver`` on ``model``
    (:meth:`~kneedae.solvers.base.Solver.differentiable_samples`): the steps of ``grid`` as one CasADi graph, one
    ``mapaccum`` between two restarts (``restarts``, the rows where the load jumps), sampled at ``times`` on the
    method's interpolant."""
    n = len(grid) - 1
    scheme, step, sizes = solver.scheme(model), solver.step_function(model), model.sizes
    q0, s0, v0, a0 = (ca.MX.sym(name, size) for name, size in (("q0", sizes.q), ("s0", sizes.s), ("v0", sizes.q),
                                                                ("a0", sizes.q)))
    n0 = ca.MX.sym("N0", sizes.N)
    p, l = ca.MX.sym("p", len(model.parameter_keys)), ca.MX.sym("l", len(model.ligaments))  # noqa: E741
    steps = np.diff(grid)
    x0 = solver.start_symbolic(scheme, scheme.start(q0, s0, n0, v0, a0), float(steps[0]), p, l)
    label = solver.name.replace("-", "_")
    # Between restarts, one march each; an interval ends on the state the march reached (before a jump
    # of the load) and starts from the restarted one (after it).
    starts, reached, worst, x, first = [x0], [x0], [], x0, 0
    for stop in sorted({r for r in restarts if 0 < r < n}) + [n]:
        X, W, _ = step.mapaccum(f"{label}_fit_march_{first}", stop - first)(
            x, ca.DM(grid[first + 1:stop + 1]).T, ca.DM(steps[first:stop]).T, p, l)
        reached.append(X)
        worst.append(W)
        x = X[:, -1]
        if stop < n:
            x = solver.restart_function(model)(x, float(grid[stop]), float(steps[stop]), p, l)
            starts += [X[:, :-1], x]
        else:
            starts.append(X)
        first = stop
    X_lo, X_hi = ca.horzcat(*starts), ca.horzcat(*reached)
    q_b, s_b, n_b, v_b, a_b = head(sizes)
    N_lo, N_hi = solver.observed_contact_force(X_lo[n_b, :]), solver.observed_contact_force(X_hi[n_b, :])
    k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, n - 1)
    lo, hi = k.tolist(), (k + 1).tolist()

    def at(x: ca.MX, N: ca.MX, picked: list[int]) -> list[ca.MX]:  # (q, s, N, v, a) at the columns picked
        return [x[q_b, picked], x[s_b, picked], N[:, picked], x[v_b, picked], x[a_b, picked]]

    ends = [*at(X_lo, N_lo, lo), *at(X_hi, N_hi, hi)]
    q, s, N, v = solver.interpolant(model).map(len(times))(*ends, ca.DM(times - grid[k]).T, ca.DM(steps[k]).T)
    W = ca.mmax(ca.horzcat(*worst))
    return ca.Function(f"{label}_samples", [q0, s0, n0, v0, a0, p, l], [q, s, N, v, W],
                       ["q0", "s0", "N0", "v0", "a0", "p", "l"], ["q", "s", "N", "v", "worst"])
