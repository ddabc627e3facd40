"""Newmark's average-acceleration method on the step's equations.

Per step from t_n to t_{n+1} = t_n + h, with the pose q (for the paper's model (x0, y0, alpha)):

    v_{n+1} = 2/h (q_{n+1} - q_n) - v_n
    a_{n+1} = 4/h^2 (q_{n+1} - q_n) - 4/h v_n - a_n

and the unknowns (q, s, N) at t_{n+1} (the paper's six: x0, y0, alpha, xc, xc', N) solve the equations of
motion, scaled by h^2 / (4 m_i) so that their residual is in metres (radians) like the constraints', together
with the contact constraints. The default solves them to convergence (a Newton solve per step);
``linearised=True`` takes one Newton step from the previous state instead, the paper's "Delta^2 and
higher orders neglected". The march, its retries and its events are those of every one-step
method (:mod:`kneedae.solvers.stepping`).

The average-acceleration rule has spectral radius 1 at infinite frequency: applied to this index-3
system it leaves an undamped period-2h mode in the contact force, fed by the Newton tolerance (hence
the tight default ``abstol``). Results are read with that mode filtered where it matters
(:func:`filtered_contact_force`, used when sampling a solution), and a lift-off reached by the mode
says so (:func:`oscillation_lift_off`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ..errors import either, other_methods, step_option
from ..model import KneeModel, Sizes
from .base import Settings
from .blocks import contact_column, parts, unknowns
from .onestep import SteppingSettings
from .records import Run
from .scheme import Scheme, contact_rows
from .stepping import SteppingSolver


def newmark_update(qn, vn, an, q, h):
    """Velocity and acceleration at t_n + h implied by the new position q (beta = 1/4, gamma = 1/2)."""
    v = 2 / h * (q - qn) - vn
    a = 4 / h**2 * (q - qn) - 4 / h * vn - an
    return v, a


class NewmarkScheme(Scheme):
    """The converged average-acceleration step. State ``x = (q, s, N, v, a)``, the head alone."""

    def start(self, q, s, N, v, a):
        if isinstance(q, np.ndarray):
            return np.concatenate([q, s, np.atleast_1d(N), v, a])
        return ca.vertcat(q, s, N, v, a)

    def residual(self, z, x_n, t, h, p, l):  # noqa: E741
        qn, _, _, vn, an = parts(x_n, self.sizes)
        q, s, N = unknowns(z, self.sizes)
        v, a = newmark_update(qn, vn, an, q, h)
        mass = self.model.mass(p)
        force = self.model.generalized_force(q, v, s, N, t, p, l)
        return contact_rows(self.model, (mass * a - force) * h**2 / (4 * mass), h**2 / (4 * mass[0]), q, v, s, N, p)

    def advance(self, z, x_n, h):
        qn, _, _, vn, an = parts(x_n, self.sizes)
        v, a = newmark_update(qn, vn, an, unknowns(z, self.sizes)[0], h)
        return ca.vertcat(z, v, a)


class LinearisedNewmarkScheme(NewmarkScheme):
    """The same step with one linearisation about the previous state instead of a Newton solve."""

    linearised: ClassVar[bool] = True


@dataclass(frozen=True)
class NewmarkSettings(SteppingSettings):
    """Options of :class:`NewmarkSolver` (see :class:`~kneedae.solvers.onestep.SteppingSettings`).

    Attributes
    ----------
    linearised : bool, default False
        One linearisation per step about the previous state (the paper's procedure) instead of a
        converged Newton solve. Not checked for convergence: the constraint error it leaves is
        reported in the solution.
    abstol : float, default 1e-14
        Tight on purpose: the Newton tolerance feeds the period-2h mode (1e-12 lets it reach ~14 N
        at h = 2.5e-5 s, 1e-14 keeps it below ~0.5 N there and ~0.04 N at the default h = 1e-4 s).
    """

    linearised: bool = False


class NewmarkSolver(SteppingSolver):
    """Average-acceleration Newmark with a converged (or single) Newton solve per step.

    Options are those of :class:`NewmarkSettings`: ``dt``, ``linearised`` (False), ``abstol``
    (1e-14), ``max_iter`` (30), ``max_halvings`` (6), ``chunk`` (1000), ``compiled`` (from
    ``KNEEDAE_COMPILE``; without a C compiler, one logged line and the virtual machine).
    """

    settings_type = NewmarkSettings
    scheme_type = NewmarkScheme
    settings: NewmarkSettings

    def __init__(self, **options: Any):
        super().__init__(**options)
        self.name = "newmark-linearised" if self.settings.linearised else "newmark"

    def make_scheme(self, model: KneeModel) -> Scheme:
        return (LinearisedNewmarkScheme if self.settings.linearised else NewmarkScheme)(model)

    def converged_companion(self) -> SteppingSolver | None:
        if not self.settings.linearised:
            return None
        return NewmarkSolver(**{**self.settings.as_dict(), "linearised": False})

    def interpolant(self, model: KneeModel) -> ca.Function:
        """The method's own view between two steps: constant acceleration (a_n + a)/2, so q is quadratic
        and v linear; s and N linear."""
        return model.artifact("newmark-interpolant", lambda: _newmark_interpolant(model.sizes))

    def observed_contact_force(self, N: Any) -> Any:
        return filtered_contact_force(N)

    def step_size_advice(self) -> str:
        # Measured: frictionless over 0.4 s at rtol 1e-5 the step fell to 1.1e-7 s, the contact force's
        # period-2h oscillation at 64 % of its peak (docs/integrators.md).
        return ("Newmark's undamped period-2h mode keeps its error estimate from falling with the step: "
                + either(*other_methods("generalized-alpha", "hht", "idas")) + " may go through")

    def failure_advice(self) -> str:
        damped, idas = other_methods("generalized-alpha", "idas")
        return either(damped, (True, f"a smaller step ({step_option()})"), idas) + " may go through"

    def explain(self, run: Run, states: np.ndarray, row: int, index: int) -> str | None:
        if run.model.events[index].cause != "lift-off":
            return None
        return oscillation_lift_off(states[max(row - 2, 0):row + 1, contact_column(run.model.sizes)])


def _newmark_interpolant(sizes: Sizes) -> ca.Function:
    names = ("q_n", "s_n", "N_n", "v_n", "a_n", "q", "s", "N", "v", "a")
    lengths = (sizes.q, sizes.s, sizes.N, sizes.q, sizes.q) * 2
    ends = [ca.SX.sym(n, k) for n, k in zip(names, lengths)]
    qn, sn, n_n, vn, an, _, s1, n1, _, a1 = ends
    tau, h = ca.SX.sym("tau"), ca.SX.sym("h")
    mean_a, theta = (an + a1) / 2, tau / h
    return ca.Function(
        "newmark_interpolate", [*ends, tau, h],
        [qn + vn * tau + mean_a * tau**2 / 2, sn + theta * (s1 - sn), n_n + theta * (n1 - n_n), vn + mean_a * tau],
        [*names, "tau", "h"], ["q_t", "s_t", "N_t", "v_t"],
    )


def oscillation_lift_off(N: np.ndarray) -> str | None:
    """The message of a lift-off that Newmark's period-2h oscillation in N caused, or None.

    Over long runs the mode grows until its low swing reaches N <= 0 while the force's mean is still
    well above zero (IDAS, which has no such mode, keeps the contact). Over the last three values
    (N_{k-2}, N_{k-1}, N_k), the mean (N_{k-2} + 2 N_{k-1} + N_k) / 4 removes that mode exactly and
    |N_{k-2} - 2 N_{k-1} + N_k| / 4 is its amplitude; a lift-off counts as the oscillation's when the
    mean is positive and the amplitude at least half of it (a real separation has a smooth N, whose
    amplitude is of order h^2 N'').

    Parameters
    ----------
    N : numpy.ndarray
        The contact force up to and including the first row with N <= 0.

    Returns
    -------
    str or None
        The detail for the :class:`~kneedae.SimulationError`; None when the lift-off looks real
        (or fewer than three values are given).
    """
    if len(N) < 3:
        return None
    a, b, c = (float(x) for x in N[-3:])
    mean, swing = (a + 2 * b + c) / 4, abs(a - 2 * b + c) / 4
    if not (mean > 0 and swing >= 0.5 * mean):
        return None
    return (f"contact force N <= 0 at a low swing of Newmark's period-2h oscillation in N (+-{swing:.3g} N "
            f"about a mean of {mean:.3g} N over the last steps): a numerical artefact of the method, not "
            "evidence that the bones separate; rerun with " + either(*other_methods("generalized-alpha", "idas")))


def filtered_contact_force(N):
    """N with the period-2h mode of the average-acceleration rule removed: the (1, 2, 1)/4 filter.

    ``(N[j-1] + 2 N[j] + N[j+1]) / 4`` inside, ``N[0]`` (consistent, no oscillation yet) at the start,
    ``(N[-2] + N[-1]) / 2`` at the end, for each multiplier. The mode alternates sign every step and is fed
    by the Newton tolerance, so raw N is not a smooth function of the parameters at the ~0.01 N level; the
    filtered N is, and differs from the true force by O(h^2).

    Parameters
    ----------
    N : numpy.ndarray or casadi.MX or casadi.SX
        The multipliers at consecutive steps: numpy, one step per row (a vector for one multiplier), or
        CasADi, one step per column (a row for one multiplier).

    Returns
    -------
    numpy.ndarray or casadi.MX or casadi.SX
        The filtered multipliers, same type and shape (fewer than three steps are returned unchanged).
    """
    if isinstance(N, np.ndarray):
        if len(N) < 3:
            return N.copy()
        return np.concatenate([N[:1], (N[:-2] + 2 * N[1:-1] + N[2:]) / 4, (N[-2:-1] + N[-1:]) / 2])
    n = N.size2()
    if n < 3:
        return N
    return ca.horzcat(N[:, 0], (N[:, 0:n - 2] + 2 * N[:, 1:n - 1] + N[:, 2:n]) / 4, (N[:, n - 2] + N[:, n - 1]) / 2)


__all__ = ["NewmarkScheme", "NewmarkSettings", "NewmarkSolver", "Settings", "filtered_contact_force",
           "newmark_update", "oscillation_lift_off"]
