"""A one-step run's states at output times between its nodes: on the method's interpolant for q and v, s cubic
between the ends, a and N of the index-1 system there
(:meth:`~kneedae.solvers.stepping.SteppingSolver.consistent_state`), compiled over many times where a compiler
is there. Error-controlled runs are read this way at their output times, and fixed steps at the output times
``t_eval`` (:func:`resampled`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from .blocks import columns, head, public_multipliers
from .loop import output_rows
from .records import March, Run

if TYPE_CHECKING:
    from .stepping import SteppingSolver


def states_at(solver: SteppingSolver, run: Run, node_t: np.ndarray, node_x: np.ndarray, hi: np.ndarray,
              restored: dict[int, np.ndarray] | dict[int, Any], times: np.ndarray, from_start: bool = True
              ) -> tuple[np.ndarray, ...]:
    """``(q, s, N, v, a)`` at ``times`` (from 0, inside the nodes) on ``solver``'s consistent state
    (:meth:`~kneedae.solvers.stepping.SteppingSolver.consistent_state`) between the nodes ``node_t`` with states
    ``node_x`` (each interval starting there) and ``hi`` (ending there). ``from_start``: ``times`` are output
    times from 0, whose first row is the initial state itself."""
    model, sizes = run.model, run.model.sizes
    if len(node_t) < 2:
        q, s, N, v, a = (np.atleast_2d(x) for x in (run.init.q, run.init.s, np.atleast_1d(run.init.N), run.init.v,
                                                    run.init.a))
        return q, s, public_multipliers(N, sizes), v, a
    k = np.clip(np.searchsorted(node_t, times, side="left") - 1, 0, len(node_t) - 2)
    h = node_t[k + 1] - node_t[k]
    tau = np.clip(times - node_t[k], 0.0, h)
    q_b, s_b, n_b, v_b, a_b = head(sizes)
    N_lo = solver.observed_contact_force(node_x[:, n_b])
    N_hi = N_lo.copy()
    for row in restored:
        if row < len(N_hi):
            N_hi[row] = hi[row, n_b]

    def at(x: np.ndarray, N: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:  # one column per row
        return x[rows, q_b].T, x[rows, s_b].T, N[rows].T, x[rows, v_b].T, x[rows, a_b].T

    lo_parts, hi_parts = at(node_x, N_lo, k), at(hi, N_hi, k + 1)
    mapped = [np.ascontiguousarray(np.atleast_2d(x).T) for x in (*lo_parts, *hi_parts, tau, h, node_t[k])]
    out = solver.consistent_map(model)(mapped, [np.ascontiguousarray(run.init.p), np.ascontiguousarray(run.init.l)],
                                       np.empty((len(times), sizes.head)))
    q, s, N, v, a = columns(out, sizes)
    N = public_multipliers(N, sizes)
    if from_start:
        q[0], s[0], N[0], v[0], a[0] = run.init.q, run.init.s, run.init.N, run.init.v, run.init.a
    return q, s, N, v, a


def resampled(solver: SteppingSolver, run: Run, on_steps: Run, march: March) -> March:
    """A fixed-step march (on ``on_steps``' grid) sampled at ``run``'s output times up to where it got."""
    node_t = on_steps.grid[:march.rows]
    node_x = np.column_stack([march.q[:march.rows], march.s[:march.rows], march.N[:march.rows],
                              march.v[:march.rows], march.a[:march.rows]])
    end = march.event.time if march.event is not None else float(node_t[-1])
    rows = output_rows(run.grid, end, march.event is not None)
    q, s, N, v, a = states_at(solver, run, node_t, node_x, node_x, {}, run.grid[:rows])

    def dense(times: np.ndarray) -> tuple[np.ndarray, ...]:
        return states_at(solver, run, node_t, node_x, node_x, {}, times, from_start=False)

    return dataclasses.replace(march, rows=rows, q=q, s=s, N=N, v=v, a=a, outputs=None, series={},
                               load_work=None, friction_work=None, damping_work=None, dense=dense)
