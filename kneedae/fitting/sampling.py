"""Output columns of any solution at any times, as the fit sees its trajectory."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..api import get_model, make_solver
from ..solution import Solution
from ..solvers.grid import SAME_TIME


def sample(solution: Solution, times: Sequence[float] | np.ndarray, columns: Sequence[str]) -> np.ndarray:
    """Output columns of a solution at any times inside it, as :func:`fit` sees its trajectory.

    The states between output times come from the interpolant of the solver that made the solution
    (for Newmark: constant acceleration over a step, q quadratic, v linear, s and N linear, and the
    contact force filtered of the method's period-2h mode), so targets made with it from a forward
    run of the same step are reproduced exactly at the true parameters.

    Parameters
    ----------
    solution : Solution
        A run of any solver.
    times : sequence of float
        Sample times (s) inside the solution's span.
    columns : sequence of str
        Output names, as in ``trajectory.csv``.

    Returns
    -------
    (m, c) numpy.ndarray
        One row per time, one column per name.

    Raises
    ------
    ValueError
        A time outside the solution's span.
    """
    model = get_model(solution.params)
    grid = solution.t
    at = np.asarray(times, dtype=float)
    if at.size and (at.min() < grid[0] or at.max() > grid[-1] * (1 + SAME_TIME)):
        raise ValueError(f"times must lie in [{grid[0]}, {grid[-1]}] s")
    q, s, n, v = make_solver(solution.method).sample(solution, at)
    p, l = model.parameter_vector(solution.params), model.reference_lengths(solution.params)  # noqa: E741
    y = np.array(model.outputs(q, s, n, v, at[None, :], p, l))
    return y[[model.output_names.index(c) for c in columns], :].T
