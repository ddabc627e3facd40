"""The generalised-alpha family on the index-3 system (Chung & Hulbert 1993; Arnold & Bruls 2007).

Per step from t_n to t_{n+1} = t_n + h, with the pose q, its velocity v, the true acceleration
a = q'' and an acceleration-like variable abar:

    q_{n+1} = q_n + h v_n + h^2 ((1/2 - beta) abar_n + beta abar_{n+1})
    v_{n+1} = v_n + h ((1 - gamma) abar_n + gamma abar_{n+1})
    (1 - alpha_m) abar_{n+1} + alpha_m abar_n = (1 - alpha_f) a_{n+1} + alpha_f a_n

and the unknowns (q, s, N) at t_{n+1} (for the paper's model the six (x0, y0, alpha, xc, xc', N)) solve the
equations of motion M a_{n+1} = Q at t_{n+1} (scaled into metres and radians, like Newmark's) with the position
constraints. One parameter, the spectral radius at infinite frequency rho_inf in [0, 1], sets the rest:

    alpha_m = (2 rho_inf - 1) / (rho_inf + 1),  alpha_f = rho_inf / (rho_inf + 1),
    gamma = 1/2 + alpha_f - alpha_m,  beta = (gamma + 1/2)^2 / 4,

which keeps second order and damps the highest frequencies by rho_inf per step: the period-2h mode
that average-acceleration Newmark leaves in N (rho_inf = 1, where this is Newmark's step) dies out.
HHT-alpha (Hilber, Hughes & Taylor 1977) is the subfamily alpha_m = 0, alpha_f = -alpha with
alpha in [-1/3, 0], gamma = 1/2 - alpha, beta = (1 - alpha)^2 / 4.

Starting values (Arnold & Bruls 2007): with abar_0 = a_0 the multiplier N, like a, may carry an
error of order h that decays like rho_inf^n over the first steps; the starting value
abar_0 = a_0 + (alpha_m - alpha_f) h a'_0, with the jerk a'_0 of the index-1 system at t = 0,
removes it. On this model the transient is not visible (``start_correction`` measures it), so the
default starts from abar_0 = a_0, consistent with the index-1 accelerations as Newmark does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import OptionError, option
from ..model import KneeModel
from .blocks import head, parts, unknowns
from .onestep import SteppingSettings
from .scheme import Scheme, contact_rows
from .stepping import SteppingSolver


@dataclass(frozen=True)
class AlphaParameters:
    """The four parameters of a generalised-alpha step."""

    alpha_m: float
    alpha_f: float
    beta: float
    gamma: float

    @classmethod
    def from_rho_inf(cls, rho_inf: float) -> AlphaParameters:
        """Chung & Hulbert's optimal family for a spectral radius ``rho_inf`` at infinite frequency."""
        alpha_m = (2 * rho_inf - 1) / (rho_inf + 1)
        alpha_f = rho_inf / (rho_inf + 1)
        gamma = 0.5 + alpha_f - alpha_m
        return cls(alpha_m, alpha_f, 0.25 * (gamma + 0.5) ** 2, gamma)

    @classmethod
    def hht(cls, alpha: float) -> AlphaParameters:
        """HHT-alpha, ``alpha`` in [-1/3, 0] (0: the trapezoidal rule)."""
        return cls(0.0, -alpha, (1 - alpha) ** 2 / 4, 0.5 - alpha)

    @property
    def rho_inf(self) -> float:
        """The spectral radius at infinite frequency these parameters give."""
        return (1 + self.alpha_m - self.alpha_f) / (1 - self.alpha_m + self.alpha_f)


class AlphaScheme(Scheme):
    """One generalised-alpha step. State ``x = (q, s, N, v, a, abar)`` (the head and abar, one per pose
    coordinate): ``a`` the true acceleration."""

    index1_estimate = True  # the error estimate reads the index-1 accelerations (Scheme.local_error)

    def __init__(self, model: KneeModel, parameters: AlphaParameters):
        super().__init__(model)
        sizes = self.sizes
        self.state_size = sizes.head + sizes.q
        self._abar_rows = slice(sizes.head, sizes.head + sizes.q)  # where abar sits, after the head
        self._a_rows = head(sizes)[4]
        self.c = parameters
        self.beta = parameters.beta
        self._jerk = _jerk_function(model)

    def start(self, q, s, N, v, a):
        """The state at t = 0 with Arnold & Bruls's starting value ``abar_0 = a_0 + (alpha_m - alpha_f) h a'_0``.

        ``h`` is not known here: it is applied by :meth:`first_state`; this gives ``abar_0 = a_0``.
        """
        if isinstance(q, np.ndarray):
            return np.concatenate([q, s, np.atleast_1d(N), v, a, a])
        return ca.vertcat(q, s, N, v, a, a)

    def _abar(self, z, x_n, h):
        qn, _, _, vn, _ = parts(x_n, self.sizes)
        abar_n, c = x_n[self._abar_rows], self.c
        return (unknowns(z, self.sizes)[0] - qn - h * vn - h**2 * (0.5 - c.beta) * abar_n) / (h**2 * c.beta)

    def _velocity_and_acceleration(self, z, x_n, h):
        _, _, _, vn, an = parts(x_n, self.sizes)
        abar_n, c = x_n[self._abar_rows], self.c
        abar = self._abar(z, x_n, h)
        v = vn + h * ((1 - c.gamma) * abar_n + c.gamma * abar)
        a = ((1 - c.alpha_m) * abar + c.alpha_m * abar_n - c.alpha_f * an) / (1 - c.alpha_f)
        return v, a, abar

    def residual(self, z, x_n, t, h, p, l):  # noqa: E741
        q, s, N = unknowns(z, self.sizes)
        v, a, _ = self._velocity_and_acceleration(z, x_n, h)
        mass = self.model.mass(p)
        force = self.model.generalized_force(q, v, s, N, t, p, l)
        c = self.c
        scale = h**2 * c.beta * (1 - c.alpha_f) / ((1 - c.alpha_m) * mass)  # d a / d q = 1 / scale: metres
        return contact_rows(self.model, (mass * a - force) * scale, scale[0], q, v, s, N, p)

    def advance(self, z, x_n, h):
        v, a, abar = self._velocity_and_acceleration(z, x_n, h)
        return ca.vertcat(z, v, a, abar)

    def guess(self, x_n, h):
        """The predictor of q from the scheme's own update with abar_{n+1} = abar_n."""
        q, s, N, v, _ = parts(x_n, self.sizes)
        return ca.vertcat(q + h * v + h**2 / 2 * x_n[self._abar_rows], s, N)

    def changed_step(self, x, restarted, ratio):
        """abar after a change of h by ``ratio``: abar - a is (alpha_m - alpha_f) h a' to first order, so it is
        scaled by the ratio and added to the consistent a (which drops the period-2h part of a and N)."""
        a, a_new = x[self._a_rows], restarted[self._a_rows]
        return ca.vertcat(restarted[0:self.sizes.head], a_new + ratio * (x[self._abar_rows] - a))

    def corrected_start(self, x0: np.ndarray, h: float, p: np.ndarray, l: np.ndarray) -> np.ndarray:  # noqa: E741
        """``x0`` with abar_0 = a_0 + (alpha_m - alpha_f) h a'_0 (Arnold & Bruls's starting value)."""
        q, s, N, v, a = parts(x0, self.sizes)
        jerk = np.array(self._jerk(q, s, v, a, p, l)).ravel()
        out = np.array(x0, dtype=float)
        out[self._abar_rows] = a + (self.c.alpha_m - self.c.alpha_f) * h * jerk
        return out

    def corrected_start_symbolic(self, x0: ca.MX, h: float | ca.MX, p: ca.MX, l: ca.MX) -> ca.MX:  # noqa: E741
        """The same for a symbolic start (the fit's differentiable march)."""
        q, s, _, v, a = parts(x0, self.sizes)
        jerk = self._jerk(q, s, v, a, p, l)
        return ca.vertcat(x0[0:self.sizes.head], a + (self.c.alpha_m - self.c.alpha_f) * h * jerk)


def _jerk_function(model: KneeModel) -> ca.Function:
    """The time derivative of the index-1 acceleration at a state at rest (t = 0): ``(q, s, v, a, p, l) -> a'``.

    Along the motion a = A(q, s, v, w, t); at t = 0 with v = w = 0, a' = A_v a + A_w b + A_t.
    """
    sizes = model.sizes
    q, s, v, a = ca.SX.sym("q", sizes.q), ca.SX.sym("s", sizes.s), ca.SX.sym("v", sizes.q), ca.SX.sym("a", sizes.q)
    w, t = ca.SX.sym("w", sizes.s), ca.SX.sym("t")
    p, l = ca.SX.sym("p", len(model.parameter_keys)), ca.SX.sym("l", len(model.ligaments))  # noqa: E741
    acc, b, _ = model.accelerations(q, s, v, w, t, p, l, 0)
    state, rate = ca.vertcat(q, s, v, w, t), ca.vertcat(v, w, acc, b, 1)
    jerk = ca.jtimes(acc, state, rate)
    zero_w = ca.substitute(ca.substitute(jerk, w, ca.DM.zeros(sizes.s)), t, 0)
    return ca.Function("jerk_at_start", [q, s, v, a, p, l], [zero_w])


#: The range of generalized-alpha's ``rho_inf`` and of HHT's ``alpha`` (the settings' checks and the command line's).
RHO_INF_RANGE = (0.0, 1.0)
HHT_ALPHA_RANGE = (-1 / 3, 0.0)
#: How the ranges read in a message.
RHO_INF_TEXT, HHT_ALPHA_TEXT = "[0, 1]", "[-1/3, 0]"


def in_range(value: object, bounds: tuple[float, float]) -> bool:
    """Whether ``value`` is a number within ``bounds`` (to round-off of its ends: -1/3 as typed is in)."""
    low, high = bounds
    return isinstance(value, (int, float)) and not isinstance(value, bool) and low - 1e-12 <= value <= high + 1e-12


@dataclass(frozen=True)
class GeneralizedAlphaSettings(SteppingSettings):
    """Options of :class:`GeneralizedAlphaSolver` (and of :class:`~kneedae.solvers.onestep.SteppingSettings`).

    Attributes
    ----------
    rho_inf : float, default 0.7
        Spectral radius at infinite frequency, in [0, 1]: 1 is the trapezoidal rule (Newmark's
        step, undamped), 0 annihilates the highest frequencies in one step. 0.7 was chosen by
        measurement (README, "Choosing an integrator").
    start_correction : bool, default False
        Start from Arnold & Bruls's value abar_0 = a_0 + (alpha_m - alpha_f) h a'_0 instead of
        abar_0 = a_0. Measured on the paper's case, their starting transient in N is not visible
        (N is of second order from the first steps either way), and with friction the correction
        makes the first steps worse: the regularised friction law changes the jerk within the first
        step, so a'_0 does not represent it.
    """

    rho_inf: float = 0.7
    start_correction: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not in_range(self.rho_inf, RHO_INF_RANGE):
            raise OptionError(f"{option('rho_inf')} must lie in {RHO_INF_TEXT}, got {self.rho_inf!r}")

    def parameters(self) -> AlphaParameters:
        return AlphaParameters.from_rho_inf(float(self.rho_inf))


@dataclass(frozen=True)
class HHTSettings(SteppingSettings):
    """Options of :class:`HHTSolver`.

    Attributes
    ----------
    alpha : float, default -0.2
        HHT's alpha, in [-1/3, 0] (Project Chrono's HHT index-3 stepper uses -0.2 by default); 0
        is the trapezoidal rule, -1/3 the strongest damping (rho_inf = 0.5).
    start_correction : bool, default False
        As for the generalised-alpha method.
    """

    alpha: float = -0.2
    start_correction: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not in_range(self.alpha, HHT_ALPHA_RANGE):
            raise OptionError(f"{option('alpha')} must lie in {HHT_ALPHA_TEXT}, got {self.alpha!r}")

    def parameters(self) -> AlphaParameters:
        return AlphaParameters.hht(float(self.alpha))


class _AlphaSolver(SteppingSolver):
    """What the generalised-alpha and HHT solvers share: the scheme and its starting value."""

    settings: Any

    def make_scheme(self, model: KneeModel) -> Scheme:
        return AlphaScheme(model, self.settings.parameters())

    @property
    def damped(self) -> bool:
        return bool(self.settings.parameters().rho_inf < 1)

    def scheme_key(self) -> tuple[Any, ...]:
        c = self.settings.parameters()
        return (self.name, c.alpha_m, c.alpha_f, c.beta, c.gamma)

    def start(self, scheme: Scheme, x0: np.ndarray, h: float, p: np.ndarray, l: np.ndarray) -> np.ndarray:  # noqa: E741
        assert isinstance(scheme, AlphaScheme)
        return scheme.corrected_start(x0, h, p, l) if self.settings.start_correction else x0

    def start_symbolic(self, scheme: Scheme, x0: ca.MX, h: float | ca.MX, p: ca.MX, l: ca.MX) -> ca.MX:  # noqa: E741
        assert isinstance(scheme, AlphaScheme)
        return scheme.corrected_start_symbolic(x0, h, p, l) if self.settings.start_correction else x0


class GeneralizedAlphaSolver(_AlphaSolver):
    """The generalised-alpha method on the unknowns (q, s, N) (see the module docstring).

    Options: ``rho_inf`` (0.7), ``start_correction`` (False) and those of every one-step method
    (``dt``, ``abstol``, ``max_iter``, ``max_halvings``, ``chunk``, ``compiled``).
    """

    name = "generalized-alpha"
    settings_type = GeneralizedAlphaSettings


class HHTSolver(_AlphaSolver):
    """HHT-alpha, the generalised-alpha subfamily with alpha_m = 0 (see the module docstring).

    Options: ``alpha`` (-0.2), ``start_correction`` (False) and those of every one-step method.
    """

    name = "hht"
    settings_type = HHTSettings


__all__ = ["AlphaParameters", "AlphaScheme", "GeneralizedAlphaSettings", "GeneralizedAlphaSolver", "HHTSettings",
           "HHTSolver"]
