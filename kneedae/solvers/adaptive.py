"""Error-controlled steps for the one-step methods: the estimate, the controller and the compiled attempts.

A step of any :class:`~kneedae.solvers.scheme.Scheme` from t_n with size h is attempted, its local
error in the pose estimated (:meth:`Scheme.local_error`, Geradin & Cardona's
``(beta - 1/6) h^2 (a_{n+1} - a_n)``) and weighed against the tolerance

    err = max_i |e_i| / ((atol + rtol max(|q_i,n|, |q_i,n+1|)) h / T_UNIT)

(an error per unit step, :data:`T_UNIT`, so that the error at the end is proportional to ``rtol``
rather than to ``rtol^(2/3)``). The attempt is accepted when ``err <= 1`` and its Newton solve
converged; either way the next h is ``h min(GROW, max(SHRINK, SAFETY err^(-1/2)))`` (``err`` of an
h^3 estimate per h falls like h^2), a quarter of h after a Newton failure. A step never crosses a stop
(a declared discontinuity of the model, or the end): the last step before it is cut to land on it
(split in two equal steps where one would be short).

The attempts, their acceptance and the next h run inside one compiled ``mapaccum`` of
:data:`ATTEMPTS` attempts: the carried state is ``(x, t, h)``; once t reaches the stop the remaining
attempts leave it as it is. Python reads the accepted rows, looks for events on them and goes on.

The state the method carries (for generalised-alpha, the acceleration-like ``abar``) is kept across a
change of h, as Project Chrono's and Arnold & Bruls's variable-step codes keep it; a growth of at most
:data:`GROW` per step keeps the period-2h mode the change excites below the self-check's limit
(measured in docs/model.md, tested in tests/solvers/test_adaptive.py).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import casadi as ca
import numpy as np

from .. import codegen
from .blocks import head, parts
from .grid import SAME_TIME

#: This file's digest, in the recipe of the compiled attempts (a change here builds their library again).
_THIS_MODULE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest().encode()
#: The controller's safety factor, largest growth and largest cut of h per attempt.
SAFETY, GROW, SHRINK = 0.9, 2.0, 0.2
#: The cut of h after an attempt whose Newton solve did not converge.
NEWTON_SHRINK = 0.25
#: The time unit of the error per unit step (s): the local error allowed in a step of h is the tolerance
#: times h / T_UNIT. Chosen by measurement so that rtol means what it means to IDAS on the paper's case
#: (the flexion error at a given rtol within a factor 10 of IDAS's; docs/integrators.md).
T_UNIT = 0.2
#: The noise floor of the estimate, in Newton tolerances.
NOISE = 2.0
#: A growth of h by less than this factor is not taken (h is held): each change costs a restart.
HOLD = 1.25
#: Entries carried after the scheme's state: t, the next h, and the h that made the state.
CARRIED = 3
#: Attempts per compiled call.
ATTEMPTS = (100, 10)
#: The first step tried (s).
FIRST_STEP = 1e-5
#: The least time (s, per second of horizon beyond 1 s) between two discontinuities the steps land on: one
#: closer to the one before is stepped over (:meth:`~kneedae.solvers.controlled.ControlledSteps.stops`).
STOP_GAP = 1e-6
#: A step below this fraction of the horizon (of 1 s at least) is lost in the round-off of t: the run stops there
#: (:func:`smallest_step`).
ROUND_OFF_STEP = 1e-12
#: Chunks of attempts in a row whose step would take the run past :data:`~kneedae.schema.MAX_STEPS` steps before
#: its end: then the step has collapsed and the run stops (cause ``step-size``). A step that only dips (at an
#: impact, or a load's jump) grows again within a chunk or two; undamped Newmark over a frictionless horizon cuts
#: its step without end (its period-2h mode keeps the error estimate from falling with h), and so does a
#: tolerance below the Newton solve's noise floor.
COLLAPSE_CHUNKS = 10


def smallest_step(t_end: float) -> float:
    """The step (s) below which an error-controlled run over ``[0, t_end]`` stops at once: the round-off of t
    (:data:`ROUND_OFF_STEP`)."""
    return ROUND_OFF_STEP * max(1.0, t_end)


def index1_state(model, x, t, p, l):  # noqa: E741
    """The accelerations and N of the index-1 system at the pose and velocity of the scheme state ``x`` at ``t``."""
    q, s, _, v, _ = parts(x, model.sizes)
    a, _, N = model.accelerations(q, s, v, model.contact_rates(q, s, v, p), t, p, l, 0)
    return a, N


def weighted_error(scheme, x, x_new, h, rtol, atol, abstol, a_n, a_new):
    """The controller's measure of a step of h from ``x`` (the state it stepped from) to ``x_new``: the local
    error estimate over its share of the tolerance (the module docstring's ``err``); a step passes at ``err <= 1``.
    ``a_n`` and ``a_new`` are the accelerations of the index-1 system at both ends, which the estimate reads."""
    e = scheme.local_error(x, x_new, h, a_n, a_new)
    pose = head(scheme.model.sizes)[0]
    q_n, q = x[pose], x_new[pose]
    weight = (atol + rtol * ca.fmax(ca.fabs(q_n), ca.fabs(q))) * h / T_UNIT
    # The Newton tolerance (metres, radians) is the estimate's noise floor: a estimated from q solved to abstol
    # carries abstol / h^2, so e carries about abstol at any h. What lies within it is not error that a smaller
    # step would remove.
    return ca.mmax(ca.fmax(ca.fabs(e) - NOISE * abstol, 0) / weight)


def stepped_from(scheme, x_made, restarted, h, h_x):
    """The state a step of h starts from, given ``x_made`` (made by a step of ``h_x``) and ``restarted`` (it with
    the index-1 accelerations and N): a change of h restarts from consistent accelerations, so the period-2h
    mode is not fed."""
    return ca.if_else(h == h_x, x_made, scheme.changed_step(x_made, restarted, h / h_x))


def attempt_function(scheme, step: ca.Function, restart: ca.Function) -> ca.Function:
    """``(c, t_stop, p, l, tol) -> (c', accepted, err, h, worst, g)``: one controlled attempt.

    ``c = (x, t, h, h_x)`` is the carried state (``h_x`` the step that made ``x``), ``tol = (rtol, atol,
    abstol, h_max)``; an attempt with another h than ``h_x`` starts from ``restart(x)``, the accelerations
    and N of the index-1 system at x (the scheme's start there). ``accepted`` is 1 for an
    accepted step (then ``c'`` holds its new state and time), ``err`` the weighted estimate, ``h`` the size
    tried, ``worst`` the Newton residual, ``g`` the event indicators at the new state.
    """
    n = scheme.state_size
    n_p, n_l = step.size1_in(3), step.size1_in(4)
    c, t_stop = ca.MX.sym("c", n + CARRIED), ca.MX.sym("t_stop")
    p, l, tol = ca.MX.sym("p", n_p), ca.MX.sym("l", n_l), ca.MX.sym("tol", 4)  # noqa: E741
    x_made, t, h, h_x = c[0:n], c[n], c[n + 1], c[n + 2]
    rtol, atol, abstol, h_max = tol[0], tol[1], tol[2], tol[3]
    remaining = t_stop - t
    done = remaining <= SAME_TIME * ca.fmax(1.0, ca.fabs(t_stop))
    h_try = ca.if_else(remaining <= 1.1 * h, remaining, ca.if_else(remaining < 2 * h, remaining / 2, h))
    h_use = ca.if_else(done, h, h_try)
    restarted = restart(x_made, t, h_use, p, l)
    x = stepped_from(scheme, x_made, restarted, h_use, h_x)
    x_new, worst, _ = step(x, t + h_use, h_use, p, l)
    # The events on the index-1 N at the new state (the index-3 N carries abstol / h^2 of noise at small steps).
    a1, N1 = index1_state(scheme.model, x_new, t + h_use, p, l)
    q_new, s_new, _, _, _ = parts(x_new, scheme.model.sizes)
    g = scheme.model.event_indicators(q_new, s_new, N1, t + h_use, p)
    err = weighted_error(scheme, x, x_new, h_use, rtol, atol, abstol, parts(restarted, scheme.model.sizes)[4], a1)
    converged = ca.logic_and(worst <= abstol, err == err)  # False for NaN
    accept = ca.logic_and(ca.logic_not(done), ca.logic_and(converged, err <= 1))
    factor = ca.if_else(converged, ca.fmin(GROW, ca.fmax(SHRINK, SAFETY * ca.power(ca.fmax(err, 1e-12), -0.5))),
                        NEWTON_SHRINK)
    factor = ca.if_else(ca.logic_and(accept, ca.logic_and(factor >= 1, factor < HOLD)), 1, factor)
    shortened = h_try < h
    h_next = ca.if_else(done, h, ca.if_else(ca.logic_and(accept, shortened), h, h_try * factor))
    h_next = ca.fmin(h_next, h_max)
    t_new = ca.if_else(h_use == remaining, t_stop, t + h_use)  # on the stop exactly
    c_next = ca.vertcat(ca.if_else(accept, x_new, x_made), ca.if_else(accept, t_new, t), h_next,
                        ca.if_else(accept, h_use, h_x))
    return ca.Function("controlled_attempt", [c, t_stop, p, l, tol],
                       [c_next, accept, ca.if_else(done, 0, err), h_use, worst, g],
                       ["c", "t_stop", "p", "l", "tol"], ["c_next", "accepted", "err", "h", "worst", "g"])


class AdaptiveMarcher:
    """Attempts by :data:`ATTEMPTS` per call, on the virtual machine or compiled (the same numbers), compiled once
    it pays (:class:`kneedae.codegen.WhenItPays`, each attempt counted as a step)."""

    def __init__(self, scheme, step: ca.Function, restart: ca.Function, libraries: codegen.Libraries,
                 compile_after: int | None, label: str):
        attempt = attempt_function(scheme, step, restart)
        self.state_size = scheme.state_size
        self.n_g = attempt.size1_out(5)
        functions = {}
        for size in ATTEMPTS:
            c0, t_stop = ca.MX.sym("c0", attempt.size1_in(0)), ca.MX.sym("t_stop")
            p, l, tol = ca.MX.sym("p", attempt.size1_in(2)), ca.MX.sym("l", attempt.size1_in(3)), ca.MX.sym("tol", 4)  # noqa: E741
            outs = attempt.mapaccum(f"{label}_attempts_{size}", size, [0], [0])(
                c0, ca.repmat(t_stop, 1, size), ca.repmat(p, 1, size), ca.repmat(l, 1, size), ca.repmat(tol, 1, size))
            functions[size] = ca.Function(f"{label}_controlled_{size}", [c0, t_stop, p, l, tol], list(outs))
        self._functions = functions
        recipe = b"\n".join([attempt.serialize().encode(), _THIS_MODULE_DIGEST, repr(ATTEMPTS).encode()])
        signatures = {f.name(): codegen.signature(f) for f in functions.values()}
        self._library = codegen.WhenItPays(libraries, f"{label}_controlled", recipe, signatures,
                                           lambda: list(functions.values()), compile_after)

    @property
    def compiled(self) -> bool:
        """Whether the attempts run compiled (from now on: the run may have begun on the virtual machine)."""
        return self._library.functions is not None

    def __call__(self, c: np.ndarray, t_stop: float, p: np.ndarray, l: np.ndarray, tol: np.ndarray,  # noqa: E741
                 size: int) -> tuple[np.ndarray, ...]:
        """``size`` attempts from ``c``: the carried states after each (size x (n + 2)), accepted, err, h,
        worst (size), g (size x events)."""
        if self.compiled:
            out = [np.empty((size, self.state_size + CARRIED)), np.empty(size), np.empty(size), np.empty(size),
                   np.empty(size), np.empty((size, self.n_g))]
            attempts = self._library.evaluator(self._functions[size].name())
            attempts([np.ascontiguousarray(c), np.array([t_stop]), np.ascontiguousarray(p), np.ascontiguousarray(l),
                      np.ascontiguousarray(tol)], out)
            return tuple(out)
        start = time.perf_counter()
        res = self._functions[size](c, t_stop, p, l, tol)
        self._library.ran(size, time.perf_counter() - start)
        return tuple(np.array(r).T if r.size1() > 1 else np.array(r).ravel() for r in res)
