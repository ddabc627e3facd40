"""One step of a one-step method: the :class:`Scheme` a method is (its start, the residual of its step's
equations in the unknowns ``z = (q, s, N)``, the update of the rest of its state, its local error estimate), and
the Function of one step built from it (:meth:`Scheme.step_function`: a Newton solve, CasADi's ``fast_newton``,
from the predictor ``q + h v + h^2 a / 2``, returning the new state, the largest scaled residual at the accepted
point and the model's event indicators at the new state). Every block's length is the model's
(:mod:`kneedae.solvers.blocks`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca

from ..model import KneeModel, Sizes
from .blocks import parts

RIGHT_OF = 1e-9  # the load just after a jump at t: at t + RIGHT_OF h


def contact_rows(model: KneeModel, motion, scale, q, v, s, N, p):
    """The step's equations: the equations of motion ``motion`` (one per pose coordinate), already scaled into
    metres and radians, then the model's contact equations: its constraints (under rigid contact one per
    abscissa and multiplier), or, under compliant contact, the closest-point conditions and the force law
    N - law = 0, in newtons, times ``scale`` (metres per newton, as the translational equations of motion are
    scaled)."""
    rows = [motion, model.constraints(q, s, p)]
    if model.structure.compliant:
        rows.append(model.force_law(q, v, s, N, p) * scale)
    return ca.vertcat(*rows)



@dataclass(frozen=True)
class StepBuild:
    """What a one-step method's compiled pieces (its step, marches, sensitivities) are built from beside the
    model: the method (its name and parameters, :meth:`SteppingSolver.scheme_key`) and the settings that enter
    its step's code. Two solvers with equal ones share what is built; any other setting (the step, the
    tolerances of error control, the chunk) is an argument of the built Functions, not a part of them."""

    method: tuple[Any, ...]
    abstol: float
    max_iter: int
    compiled: bool


class Scheme(ABC):
    """One step of a one-step method, for one model (built once, kept on the model).

    Subclasses give :meth:`start`, :meth:`residual` and :meth:`advance`, and :attr:`state_size` where they carry
    more than the head.
    """

    #: Whether the step is a single linearisation (no Newton iterations, no convergence check).
    linearised: ClassVar[bool] = False

    def __init__(self, model: KneeModel):
        self.model = model
        self.sizes: Sizes = model.sizes
        #: Length of the state carried from step to step; its head is ``q, s, N, v, a``.
        self.state_size: int = self.sizes.head

    @abstractmethod
    def start(self, q, s, N, v, a):
        """The state at t = 0 from the consistent initial values (numpy or CasADi)."""

    @abstractmethod
    def residual(self, z, x_n, t, h, p, l):  # noqa: E741
        """The equations of the step in its unknowns ``z = (q, s, N)`` at ``t = t_n + h``."""

    @abstractmethod
    def advance(self, z, x_n, h):
        """The state after the step, from its solved unknowns ``z``."""

    #: Newmark's beta of the position update (the local error's constant, :meth:`local_error`).
    beta: float = 0.25

    #: Whether :meth:`local_error` reads the accelerations of the index-1 system at the step's ends (True), or the
    #: step's own (False: a method whose period-2h mode the controller must see, undamped Newmark).
    index1_estimate: ClassVar[bool] = False

    def local_error(self, x_n, x, h, a_n, a):
        """The estimate of the step's local error in the pose q (m, m, rad) of index-3 generalised-alpha codes
        (Geradin & Cardona 2001, section 7.7): ``(beta - 1/6) h^2 (a_{n+1} - a_n)``.

        The position update is exact for a cubic up to ``(beta - 1/6) h^3`` times the third derivative of q,
        and ``a_{n+1} - a_n`` is h times that to first order. With :attr:`index1_estimate` it reads ``a_n`` and
        ``a``, the accelerations of the index-1 system at the step's ends; else the step's own accelerations,
        which carry the Newton tolerance over beta h^2 and the method's period-2h mode: for a damped method
        these swamp the difference the estimate reads at small steps (measured at rtol 1e-9 on the paper's
        case: 0.7 rejected attempts per accepted step after the pulse, and at 1e-10 a collapse of the step).
        """
        if self.index1_estimate:
            return (self.beta - 1 / 6) * h**2 * (a - a_n)
        return (self.beta - 1 / 6) * h**2 * (parts(x, self.sizes)[4] - parts(x_n, self.sizes)[4])

    def changed_step(self, x, restarted, ratio):
        """The state to step on with h = ``ratio`` times the step that made ``x``, given ``restarted``, x with the
        accelerations and N of the index-1 system: that (a method that carries more scales it, see
        :meth:`AlphaScheme.changed_step`)."""
        return restarted

    def guess(self, x_n, h):
        """Newton's starting point: the constant-acceleration predictor of q, the previous s and N."""
        q, s, N, v, a = parts(x_n, self.sizes)
        return ca.vertcat(q + h * v + h**2 / 2 * a, s, N)

    def step_function(self, abstol: float, max_iter: int) -> ca.Function:
        """``(x_n, t, h, p, l) -> (x, worst, g)``: the state after a step, its largest scaled residual,
        and the model's event indicators at the new state."""
        n_p, n_l = len(self.model.parameter_keys), len(self.model.ligaments)
        z_s, xn_s = ca.SX.sym("z", self.sizes.z), ca.SX.sym("x_n", self.state_size)
        t_s, h_s, p_s, l_s = ca.SX.sym("t"), ca.SX.sym("h"), ca.SX.sym("p", n_p), ca.SX.sym("l", n_l)
        residual = ca.Function("step_residual", [z_s, xn_s, t_s, h_s, p_s, l_s],
                               [self.residual(z_s, xn_s, t_s, h_s, p_s, l_s)])
        xn, t, h = ca.MX.sym("x_n", self.state_size), ca.MX.sym("t"), ca.MX.sym("h")
        p, l = ca.MX.sym("p", n_p), ca.MX.sym("l", n_l)  # noqa: E741
        if self.linearised:
            z = self._linearised(residual)(xn, t, h, p, l)
        else:
            # fast_newton returns its last update unevaluated; the check below evaluates it.
            solver = ca.rootfinder(f"{type(self).__name__}_newton", "fast_newton", residual,
                                   {"abstol": abstol, "abstolStep": 1e-15, "max_iter": max(max_iter - 1, 0),
                                    "error_on_fail": False})
            z = solver(self.guess(xn, h), xn, t, h, p, l)
        worst = ca.mmax(ca.fabs(residual(z, xn, t, h, p, l)))
        x = self.advance(z, xn, h)
        q, s, N, _, _ = parts(x, self.sizes)
        g = self.model.event_indicators(q, s, N, t, p)
        return ca.Function(f"{type(self).__name__}_step", [xn, t, h, p, l], [x, worst, g],
                           ["x_n", "t", "h", "p", "l"], ["x", "worst", "g"])

    def _linearised(self, residual: ca.Function) -> ca.Function:
        """One Newton step from the previous state's unknowns (the paper's "Delta^2 neglected")."""
        n_p, n_l = residual.size1_in(4), residual.size1_in(5)
        xn, t, h = ca.SX.sym("x_n", self.state_size), ca.SX.sym("t"), ca.SX.sym("h")
        p, l = ca.SX.sym("p", n_p), ca.SX.sym("l", n_l)  # noqa: E741
        z, z0 = ca.SX.sym("z", self.sizes.z), xn[0:self.sizes.z]
        r = residual(z, xn, t, h, p, l)
        step = ca.substitute(ca.jacobian(r, z), z, z0)
        z_next = z0 - ca.solve(step, ca.substitute(r, z, z0))
        return ca.Function("linearised_step", [xn, t, h, p, l], [z_next])


