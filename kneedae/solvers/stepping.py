"""One-step methods on the index-3 system: the march they share, each method only its step.

A :class:`Scheme` states one step of a method: the state it carries from step to step (whose head is always
``q, s, N, v, a``, :attr:`~kneedae.model.Sizes.head` entries), the residual of the step's equations in as many
unknowns ``z = (q, s, N)`` at t_{n+1} (:attr:`~kneedae.model.Sizes.z`), and the update of the rest of the state
from ``z``. Every block's length is the model's (:mod:`kneedae.solvers.blocks`). A
:class:`SteppingSolver` marches any scheme, on fixed steps (:class:`FixedSteps`) or error-controlled ones
(:class:`ControlledSteps`), each a :class:`~kneedae.solvers.loop.Method` of the one run loop
(:func:`~kneedae.solvers.loop.run_loop`, which owns the stops, the events and the failures):

- the step is a Newton solve (CasADi's ``fast_newton``, which generates as C) from the predictor
  ``q + h v + h^2 a / 2``; each step also returns the infinity norm of its scaled residual at the
  accepted point and the model's event indicators at the new state;
- steps run as one ``mapaccum`` call per piece of 1000, 100, 10 or 1 steps, compiled (cached on
  disk, :mod:`kneedae.codegen`) or on CasADi's virtual machine: the same Function, the same numbers;
- a step whose residual is not within ``abstol`` (or is not finite) is done again as two half steps,
  recursively, up to ``max_halvings`` times, before the run stops with cause ``newton``; nothing
  is read from CasADi's messages;
- a model event (lift-off, a contact point leaving its domain) is found where an indicator falls
  to zero between two steps, and located inside the step on the method's own interpolant
  (regula falsi to round-off);
- a step ends on every discontinuity of the load and the muscles (each row of a table, the end of a pulse);
  where the forcing jumps, the method starts again from the accelerations and N after it
  (:func:`~kneedae.solvers.base.step_nodes`); a table (the load's, a muscle's) with features narrower than the
  step is ``suspect`` (:func:`~kneedae.solvers.base.unseen_load`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import casadi as ca
import numpy as np

from .. import codegen
from ..errors import OptionError
from ..model import KneeModel, Sizes
from ..parameters import Parameters
from ..schema import DEFAULT_ATOL, MAX_STEPS
from ..solution import Solution, SolverStats
from .accuracy import SUGGESTED_RTOL, ErrorEstimate, force_columns, step_doubling, verdict
from .adaptive import ATTEMPTS, COLLAPSE_CHUNKS, FIRST_STEP, STOP_GAP, AdaptiveMarcher, smallest_step
from .base import (
    Failure,
    Located,
    March,
    Run,
    Settings,
    Solver,
    hermite,
    step_nodes,
    unseen_load_failure,
    unseen_worst,
)
from .blocks import columns, contact_column, head, parts, public_multipliers
from .liftoff import confirm_lift_off
from .loop import Method, Outcome, Piece, Stop, Window, run_loop
from .watch import RunWatch

if TYPE_CHECKING:
    from .sensitivity import SensitivityMarcher

RIGHT_OF = 1e-9  # the load just after a jump at t: at t + RIGHT_OF h
#: This file's digest, in the recipe of a compiled march (a change here builds its library again).
_THIS_MODULE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest().encode()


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
class SteppingSettings(Settings):
    """Options of the one-step methods.

    Attributes
    ----------
    dt : float or None
        Step size (s): the fixed step, or with ``rtol`` the output step; None: ``simulation.dt``.
    compiled : bool or None
        See :class:`~kneedae.solvers.base.Settings`.
    abstol : float, default 1e-14
        Newton tolerance on the scaled residual (m, rad).
    max_iter : int, default 30
        Newton iterations before a step counts as failed.
    max_halvings : int, default 6
        How many times a failed step is split in two before the run gives up.
    chunk : int, default 1000
        Steps marched between two checks for events.
    rtol : float or None, default None
        Error-controlled steps (:mod:`kneedae.solvers.adaptive`): the relative tolerance on the local
        error in the pose, in [1e-14, 1). None: fixed steps of ``dt``. With it, ``dt`` (or ``simulation.dt``)
        is the output step only, as for IDAS and ``kneedae simulate --rtol R --dt H``.
    atol : float or None, default None
        The absolute tolerance with ``rtol`` (m, rad); None: 1e-10, as IDAS's.
    max_step : float or None, default None
        The largest step error control may take (s); None: no bound but the horizon.
    error_estimate : bool, default True
        A fixed-step run estimates its own error (:mod:`kneedae.solvers.accuracy`: the run again at twice and
        four times the step, about 0.9x the run's cost) and is ``suspect`` beyond its limits. False skips it
        (``error_estimate`` null in summary.json): for a sweep of many cases at a step already checked on
        representative ones, where it is most of a case's cost; the self-check of the contact force stays.
    """

    abstol: float = 1e-14
    max_iter: int = 30
    max_halvings: int = 6
    chunk: int = codegen.SIZES[0]
    rtol: float | None = None
    atol: float | None = None
    max_step: float | None = None
    error_estimate: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.error_estimate, bool):
            raise OptionError(f"error_estimate = {self.error_estimate!r}: expected true or false")
        if self.rtol is not None:
            self.tolerance("rtol")
        if self.atol is not None:
            if self.rtol is None:
                raise OptionError(f"atol = {self.atol!r} without rtol: the tolerances ask for error-controlled "
                                  "steps; give rtol too (or dt for a fixed step)")
            self.tolerance("atol")
        if self.max_step is not None:
            self.positive("max_step")

        self.positive("abstol", below=1.0)
        self.positive("max_iter", integer=True)
        self.positive("chunk", integer=True)
        if not (isinstance(self.max_halvings, int) and self.max_halvings >= 0):
            self.positive("max_halvings", integer=True)

    @property
    def adaptive(self) -> bool:
        """Whether the steps are error-controlled (``rtol`` given)."""
        return self.rtol is not None


@dataclass(frozen=True)
class SteppingStats(SolverStats):
    """Statistics of a one-step march.

    Attributes
    ----------
    steps : int
        Grid steps done.
    chunks : int
        Marches between event checks.
    step_retries : int
        Steps split in two after a failed Newton solve (each split counts once).
    steps_redone : int
        Grid steps whose first solve failed.
    max_newton_residual : float
        Largest scaled residual (m, rad) of an accepted step (NaN for a single linearisation).
    period_2h_amplitude : float
        Largest amplitude (N) of an oscillation of the contact force that alternates in sign every step
        (:func:`period_2h_amplitude`, away from the end of the pulse), the quantity of the self-check
        (:func:`self_check`).
    rejected_steps : int
        Error-controlled steps: attempts rejected by the error test or by Newton (``steps`` counts the
        accepted ones).
    smallest_step, largest_step : float
        Error-controlled steps: the smallest and largest accepted step (s); NaN for fixed steps.
    """

    chunks: int = 0
    step_retries: int = 0
    steps_redone: int = 0
    max_newton_residual: float = math.nan
    period_2h_amplitude: float = 0.0
    rejected_steps: int = 0
    smallest_step: float = math.nan
    largest_step: float = math.nan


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
        g = self.model.event_indicators(q, s, N, p)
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


class Marcher:
    """Steps of a scheme by pieces of :data:`codegen.SIZES`, compiled or on the virtual machine, with the
    model's outputs at each new state computed in the same call (no second pass over the run)."""

    def __init__(self, step: ca.Function, outputs: ca.Function, libraries: codegen.Libraries, compiled: bool,
                 label: str):
        self.step, self._outputs, self._label = step, outputs, label
        # The blocks of the state, as the outputs take them: outputs(q, s, N, v, t, p, l).
        self._sizes = Sizes(outputs.size1_in(0), outputs.size1_in(1), outputs.size1_in(2))
        self._built: dict[int, ca.Function] | None = None
        n, n_p, n_l = step.size1_in(0), step.size1_in(3), step.size1_in(4)
        n_g, n_y = step.size1_out(2), outputs.size1_out(0)
        signatures: dict[str, codegen.Signature] = {
            f"{label}_march_{size}": (((n, 1), (1, size), (1, size), (n_p, 1), (n_l, 1)),
                                      ((n, size), (1, size), (n_g, size), (n_y, size)))
            for size in codegen.SIZES}
        # The recipe of the library: the step and outputs it maps, and this module (which maps them).
        recipe = b"\n".join([step.serialize().encode(), outputs.serialize().encode(), _THIS_MODULE_DIGEST,
                             repr(codegen.SIZES).encode()])
        built = libraries.build_from_recipe(label, recipe, signatures, lambda: list(self._functions.values())) \
            if compiled else None
        self.compiled = built is not None
        if built is not None:
            self._evaluators = {size: codegen.Evaluator(built[f"{label}_march_{size}"]) for size in codegen.SIZES}

    @property
    def _functions(self) -> dict[int, ca.Function]:
        """The marches of each size, built when first needed (on the virtual machine, or to compile them: a
        cached library of the same recipe needs neither)."""
        if self._built is None:
            step, label = self.step, self._label
            xn, t, h = ca.MX.sym("x_n", step.size1_in(0)), ca.MX.sym("t"), ca.MX.sym("h")
            p, l = ca.MX.sym("p", step.size1_in(3)), ca.MX.sym("l", step.size1_in(4))  # noqa: E741
            x, worst, g = step(xn, t, h, p, l)
            q, s, N, v, _ = parts(x, self._sizes)
            with_outputs = ca.Function(f"{label}_step_outputs", [xn, t, h, p, l],
                                       [x, worst, g, self._outputs(q, s, N, v, t, p, l)])
            marches = {}
            for size in codegen.SIZES:
                x0, ts, hs = ca.MX.sym("x0", step.size1_in(0)), ca.MX.sym("t", 1, size), ca.MX.sym("h", 1, size)
                X, W, G, Y = with_outputs.mapaccum(f"{label}_accum_{size}", size, [0], [0])(
                    x0, ts, hs, ca.repmat(p, 1, size), ca.repmat(l, 1, size))
                marches[size] = ca.Function(f"{label}_march_{size}", [x0, ts, hs, p, l], [X, W, G, Y])
            self._built = marches
        return self._built

    def function(self, size: int) -> ca.Function:
        """The march of ``size`` steps (one of :data:`codegen.SIZES`): compiled where it was compiled.

        ``(x_0, t (1 x size), h (1 x size), p, l) -> (X, worst, G, Y)``: the states after each step,
        each step's largest scaled residual, the event indicators and the outputs at each new state.
        """
        return self._evaluators[size].function if self.compiled else self._functions[size]

    def __call__(self, rows: Rows, t: np.ndarray, h: np.ndarray, first: int, n: int, p: np.ndarray,
                 l: np.ndarray) -> None:  # noqa: E741
        """Steps ``first`` to ``first + n`` in place: ``rows.states[first + 1:first + n + 1]`` and their
        outputs, and ``worst``, ``g`` of each step; ``t`` and ``h`` are each step's end time and length."""
        for start, size in codegen.pieces(n):
            k = first + start
            new, steps = slice(k + 1, k + size + 1), slice(k, k + size)
            if self.compiled:
                self._evaluators[size]([rows.states[k], t[steps], h[steps], p, l],
                                       [rows.states[new], rows.worst[steps], rows.g[steps], rows.y[new]])
                continue
            X, W, G, Y = self._functions[size](rows.states[k], t[None, steps], h[None, steps], p, l)
            rows.states[new], rows.worst[steps], rows.g[steps], rows.y[new] = \
                np.array(X).T, np.array(W).ravel(), np.array(G).T, np.array(Y).T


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


class _GiveUp(Exception):
    def __init__(self, time: float, h: float):
        self.time, self.h = time, h


class SteppingSolver(Solver):
    """A one-step method on the unknowns (q, s, N); subclasses name their :attr:`scheme_type`."""

    settings_type: ClassVar[type[Settings]] = SteppingSettings
    scheme_type: ClassVar[type[Scheme]]
    settings: SteppingSettings

    # --- pieces built once per model ------------------------------------------------------------

    def scheme(self, model: KneeModel) -> Scheme:
        """This method's :class:`Scheme` on ``model``."""
        return model.artifact(("scheme", self.scheme_key()), lambda: self.make_scheme(model))

    def make_scheme(self, model: KneeModel) -> Scheme:
        return self.scheme_type(model)

    def start(self, scheme: Scheme, x0: np.ndarray, h: float, p: np.ndarray, l: np.ndarray) -> np.ndarray:  # noqa: E741
        """The state the march starts from, given the scheme's start and the first step ``h`` (a method
        may correct its starting values); this one is ``x0``."""
        return x0

    def start_symbolic(self, scheme: Scheme, x0: ca.MX, h: float | ca.MX, p: ca.MX, l: ca.MX) -> ca.MX:  # noqa: E741
        """:meth:`start` for a symbolic initial state (the fit's differentiable march)."""
        return x0

    def scheme_key(self) -> tuple[Any, ...]:
        """What distinguishes this method's step from another's (its name and parameters)."""
        return (self.name,)

    @property
    def build_key(self) -> StepBuild:
        """What the Functions built from this method's step depend on besides the model: their key in the
        model's bounded store (:meth:`~kneedae.model.KneeModel.artifact`)."""
        settings = self.settings
        return StepBuild(self.scheme_key(), float(settings.abstol), int(settings.max_iter), bool(settings.compiled))

    def _step(self, model: KneeModel) -> ca.Function:
        key = ("step", self.build_key)
        return model.artifact(key, lambda: self.scheme(model).step_function(self.settings.abstol,
                                                                            self.settings.max_iter))

    def marcher(self, model: KneeModel) -> Marcher:
        """The marches of this method on ``model`` (compiled when the settings ask for it), built once."""
        key = ("marcher", self.build_key)
        label = self.name.replace("-", "_")
        return model.artifact(key, lambda: Marcher(self._step(model), model.outputs, model.libraries,
                                                    bool(self.settings.compiled), label))

    # --- the march -------------------------------------------------------------------------------

    def restart_function(self, model: KneeModel) -> ca.Function:
        """``(x, t, h, p, l) -> x'``: the scheme started again at ``t`` from the pose and velocity of ``x``,
        with the accelerations and N of the index-1 system just after ``t`` (where the load jumps; ``h``,
        the next step, sets how far after). Its plain start: no starting correction, which assumes rest."""
        def build() -> ca.Function:
            scheme = self.scheme(model)
            x, t, h = ca.MX.sym("x", scheme.state_size), ca.MX.sym("t"), ca.MX.sym("h")
            p, l = ca.MX.sym("p", len(model.parameter_keys)), ca.MX.sym("l", len(model.ligaments))  # noqa: E741
            q, s, _, v, _ = parts(x, model.sizes)
            w = model.contact_rates(q, s, v, p)
            # The load's right-hand value: a rectangular pulse holds its peak at t = duration itself.
            a, _, N = model.accelerations(q, s, v, w, t + RIGHT_OF * h, p, l, ca.MX(0))
            return ca.Function("restart", [x, t, h, p, l], [scheme.start(q, s, N, v, a)])
        return model.artifact(("restart", self.scheme_key()), build)

    def adaptive_marcher(self, model: KneeModel) -> AdaptiveMarcher:
        """The compiled controlled attempts of this method on ``model`` (:mod:`kneedae.solvers.adaptive`)."""
        key = ("adaptive", self.build_key)
        label = self.name.replace("-", "_")
        return model.artifact(key, lambda: AdaptiveMarcher(self.scheme(model), self._step(model),
                                                           self.restart_function(model), model.libraries,
                                                           bool(self.settings.compiled), label))

    def march(self, run: Run) -> March:
        if self.settings.adaptive:
            march = self._march_adaptive(run)
            return self._load_seen(run, self._estimated_on_nodes(run, march), march.nodes)
        if run.steps is None:
            return self._load_seen(run, self._estimated(run, self._fixed_march(run)), run.grid)
        on_steps = dataclasses.replace(run, grid=run.steps, steps=None)
        march = self._load_seen(on_steps, self._estimated(on_steps, self._fixed_march(on_steps)), on_steps.grid)
        return self._resampled(run, on_steps, march)

    def _load_seen(self, run: Run, march: March, nodes: np.ndarray | None) -> March:
        """A march that got to the end made ``suspect`` where a table (the load's, a muscle's) has more than
        :data:`~kneedae.solvers.base.UNSEEN_LOAD` of its integral between ``nodes`` (:func:`unseen_load`): a
        fixed step's grid, whose error estimate does not see what the short steps between rows cost, or an
        error-controlled run's accepted nodes; whatever its error estimate says."""
        if nodes is None or march.event is not None or march.failure is not None:
            return march
        fraction, needed, table = unseen_worst(run.params, nodes, fixed=not self.settings.adaptive)
        unseen = unseen_load_failure(run.params, nodes, fraction, needed, float(nodes[-1]), table)
        if unseen is not None:
            march.suspect = unseen
        return march

    def _resampled(self, run: Run, on_steps: Run, march: March) -> March:
        """A fixed-step march (on ``on_steps``' grid) sampled at ``run``'s output times up to where it got."""
        node_t = on_steps.grid[:march.rows]
        node_x = np.column_stack([march.q[:march.rows], march.s[:march.rows], march.N[:march.rows],
                                  march.v[:march.rows], march.a[:march.rows]])
        end = march.event.time if march.event is not None else float(node_t[-1])
        rows = max(int(np.searchsorted(run.grid, end, side="right" if march.event is None else "left")), 1)
        q, s, N, v, a = self._states_at(run, node_t, node_x, node_x, {}, run.grid[:rows])
        return dataclasses.replace(march, rows=rows, q=q, s=s, N=N, v=v, a=a, outputs=None, series={},
                                   load_work=None, friction_work=None, damping_work=None)

    def _estimated(self, run: Run, march: March) -> March:
        """A fixed-step march with its error estimate (:mod:`kneedae.solvers.accuracy`): the run again at twice
        and four times the step (:meth:`coarse_outputs`), and the verdict of a complete run whose estimate
        exceeds the limits (``suspect``)."""
        grid = run.grid
        if not self.settings.error_estimate or march.rows < 3 or march.outputs is None or len(grid) < 5:
            return march
        every = run.model.output_names
        kept = [every.index("flexion_deg"), *(every.index(c) for c in force_columns(every))]
        fine = np.asarray(march.outputs[:march.rows], dtype=float)
        # Errors step doubling cannot see: Newmark's period-2h oscillation of N (every run carries one), and an
        # inexact step's distance from the converged one at the same h.
        unseen = np.zeros(len(kept))
        column = [every[i] for i in kept].index("contact_force")
        raw = fine[:, kept[column]]
        filtered = self.observed_contact_force(raw)
        unseen[column] = max(float(np.max(np.abs(raw - filtered))) if filtered is not raw and len(raw) > 2 else 0.0,
                             float(getattr(march.stats, "period_2h_amplitude", 0.0) or 0.0))
        companion = self.converged_companion()
        if companion is not None:
            exact = companion._fixed_march(run)
            both = int(min(exact.rows, march.rows))
            if exact.outputs is not None and both:
                unseen += np.max(np.abs(fine[:both, kept] - exact.outputs[:both, kept]), axis=0)
        march.error_estimate, peaks, short = self._estimate(run, grid, fine, unseen)
        if march.event is not None or march.failure is not None or march.suspect is not None:
            return march
        dt = float(grid[1] - grid[0])
        if short is not None:
            march.suspect = Failure(short, "accuracy", dt,
                                    f"the run at twice the step (the error estimate) stopped at t = {short:.6g} s, "
                                    f"so nothing vouches for this one's accuracy (its step in value); rerun with "
                                    f"--dt {dt / 2:.2g} or --rtol {SUGGESTED_RTOL:g} (error-controlled steps)")
            return march
        advice = None if companion is None else (f"--method {companion.name} (the converged step: this one's error, "
                                                 "its distance from it, does not fall with the step)")
        _judge(march, peaks, dt, None, advice, float(grid[march.rows - 1]))
        return march

    def _estimate(self, run: Run, grid: np.ndarray, fine: np.ndarray, unseen: np.ndarray, index1: bool = False
                  ) -> tuple[ErrorEstimate, dict[str, float], float | None]:
        """The error estimate of a run whose outputs at the nodes ``grid`` are ``fine`` (the rows it reached), each
        force's peak, and the time where the run at twice the step stopped short of the fine run's last row (None
        where it did not). The runs at twice and four times the step are :meth:`coarse_outputs`; ``index1``: every
        run's contact force read from the index-1 system at its states, as an error-controlled run's output reads
        it (else as :meth:`observed_contact_force` reads a fixed step's)."""
        every = run.model.output_names
        kept = [every.index("flexion_deg"), *(every.index(c) for c in force_columns(every))]
        names = [every[i] for i in kept]
        column = names.index("contact_force")

        def observed(y: np.ndarray) -> np.ndarray:  # the contact force as the method's results are read
            y = np.array(y[:, kept], dtype=float)
            if not index1:
                y[:, column] = self.observed_contact_force(y[:, column])
            return y

        def halved(nodes: np.ndarray) -> np.ndarray:  # every other node, the last kept
            picked = nodes[::2]
            return picked.copy() if picked[-1] == nodes[-1] else np.append(picked, nodes[-1])

        grid = grid[:len(fine)]
        grid2 = halved(grid)
        grid4 = halved(grid2)
        y2, reached2 = self.coarse_outputs(run, grid2, index1=index1)
        y4, reached4 = self.coarse_outputs(run, grid4, index1=index1)
        rows2, rows4 = np.searchsorted(grid, grid2), np.searchsorted(grid2, grid4)
        common = min(reached2, len(grid2))
        common4 = min(reached4, int(np.count_nonzero(rows4 < common)))
        fine_y = observed(fine[rows2[:common]])
        coarse_y = observed(y2[:common])
        pair = (observed(y2[rows4[:common4]]), observed(y4[:common4])) if common4 >= 3 else None
        peaks = np.max(np.abs(fine[:, kept]), axis=0)
        peak = {c: float(peaks[names.index(c)]) for c in force_columns(names)}
        return (step_doubling(names, fine_y, coarse_y, pair, peaks, unseen), peak,
                None if common == len(grid2) else float(grid2[max(common - 1, 0)]))

    def coarse_outputs(self, run: Run, grid: np.ndarray, index1: bool = False) -> tuple[np.ndarray, int]:
        """The model's outputs of this method's march on the nodes ``grid`` (the error estimate's runs), and the
        rows reached: the compiled march in pieces, the load's discontinuities added as steps' ends and restarts as
        for the run (:func:`step_nodes`), no event search and no states kept. A terminal event indicator changing
        sign, or a state that is not finite, ends it; a step whose Newton solve fails sends the whole march to
        :meth:`_fixed_march` (which halves it). ``index1``: the outputs read N of the index-1 system at each state
        (an error-controlled run's output, :meth:`consistent_state`), not the step's own N."""
        model, init = run.model, run.init
        nodes, keep, restarts = step_nodes(model, run.params, grid)
        scheme, marcher = self.scheme(model), self.marcher(model)
        n = len(nodes) - 1
        rows = Rows.empty(n, scheme.state_size, model.outputs.size1_out(0), len(model.events))
        ends, steps = nodes[1:], np.diff(nodes)
        rows.states[0] = self.start(scheme, scheme.start(init.q, init.s, init.N, init.v, init.a), float(steps[0]),
                                    init.p, init.l)
        rows.y[0] = init.y
        restart_fn = self.restart_function(model)
        first = 0
        for stop in sorted({r for r in restarts if 0 < r < n}) + [n]:
            while first < stop:
                size = min(self.settings.chunk, stop - first)
                marcher(rows, ends, steps, first, size, init.p, init.l)
                first += size
            if stop < n:
                rows.states[stop] = np.array(restart_fn(rows.states[stop], nodes[stop], steps[stop], init.p,
                                                        init.l)).ravel()
        unconverged = np.zeros(n, dtype=bool) if scheme.linearised else ~(rows.worst <= self.settings.abstol)
        if unconverged.any():
            march = self._fixed_march(dataclasses.replace(run, grid=grid))
            reached = int(march.rows) if march.event is None else max(int(march.rows) - 1, 1)
            if index1:
                return self._index1_outputs(run, march.q[:reached], march.s[:reached], march.v[:reached],
                                            np.asarray(grid, dtype=float)[:reached]), reached
            out = march.outputs if march.outputs is not None else np.empty((0, rows.y.shape[1]))
            return out, reached
        bad = ~np.all(np.isfinite(rows.states[1:]), axis=1)
        terminal = [i for i, e in enumerate(model.events) if e.terminal]
        if terminal:
            start = np.sign(np.asarray(init.g, dtype=float)[terminal])
            bad |= np.any(np.sign(rows.g[:, terminal]) != start, axis=1) & np.all(start != 0)
        reached_nodes = n + 1 if not bad.any() else int(np.argmax(bad)) + 1
        reached = int(np.count_nonzero(keep < reached_nodes))
        if index1:
            q, s, _, v, _ = columns(rows.states[keep[:reached]], model.sizes)
            return self._index1_outputs(run, q, s, v, nodes[keep[:reached]]), reached
        return rows.y[keep], reached

    def _index1_outputs(self, run: Run, q: np.ndarray, s: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The model's outputs at the poses and velocities ``q, s, v`` (one a row) at ``t``, with N of the index-1
        system there."""
        model = run.model

        def build() -> ca.Function:
            sizes = model.sizes
            qs, ss, vs, ts = ca.SX.sym("q", sizes.q), ca.SX.sym("s", sizes.s), ca.SX.sym("v", sizes.q), ca.SX.sym("t")
            p, l = ca.SX.sym("p", len(model.parameter_keys)), ca.SX.sym("l", len(model.ligaments))  # noqa: E741
            _, _, N = model.accelerations(qs, ss, vs, model.contact_rates(qs, ss, vs, p), ts, p, l, 0)
            return ca.Function("index1_outputs", [qs, ss, vs, ts, p, l], [model.outputs(qs, ss, N, vs, ts, p, l)])

        f = model.artifact(("index1-outputs",), build)
        if not len(t):
            return np.empty((0, model.outputs.size1_out(0)))
        return np.array(f.map(len(t))(np.atleast_2d(q.T), np.atleast_2d(s.T), np.atleast_2d(v.T), t[None, :],
                                      run.init.p, run.init.l)).T

    def _estimated_on_nodes(self, run: Run, march: March) -> March:
        """An error-controlled march with its error estimate: the method's march on the accepted nodes against
        the marches on every second and every fourth of them, as a fixed step's (:meth:`_estimated`), each read
        as the run's output reads it (N of the index-1 system at each state), and ``suspect`` where the estimate
        is beyond the limits, with the tolerance that would meet them. Where that cannot be made (a run to an
        event, or marches that stop short of its end), the estimate is its tolerances'."""
        atol = self.settings.atol if self.settings.atol is not None else DEFAULT_ATOL
        march.error_estimate = ErrorEstimate("tolerance", rtol=self.settings.rtol, atol=atol)
        nodes = march.nodes
        if not self.settings.error_estimate or nodes is None or len(nodes) < 5 or march.event is not None \
                or march.failure is not None:
            return march
        on_nodes = dataclasses.replace(run, grid=np.asarray(nodes, dtype=float), steps=None)
        fine, reached = self.coarse_outputs(on_nodes, on_nodes.grid, index1=True)
        if reached < len(nodes):
            return march
        # (N of the index-1 system carries no period-2h mode: nothing unseen is added.)
        unseen = np.zeros(1 + len(force_columns(run.model.output_names)))
        estimate, peaks, short = self._estimate(on_nodes, on_nodes.grid, fine, unseen, index1=True)
        if short is not None:
            return march
        march.error_estimate = dataclasses.replace(estimate, rtol=self.settings.rtol, atol=atol)
        if march.suspect is None:
            _judge(march, peaks, None, self.settings.rtol, None, float(nodes[-1]))
        return march

    def _fixed_march(self, run: Run) -> March:
        # Steps end on every discontinuity of the load, and start again at a jump (see step_nodes); the nodes
        # added are not output.
        nodes, keep, restarts = step_nodes(run.model, run.params, run.grid)
        watch = RunWatch(nodes, len(nodes) - 1)  # progress on a terminal, and the budget of step retries
        try:
            on_nodes = run if np.array_equal(nodes, run.grid) else dataclasses.replace(run, grid=nodes)
            method = FixedSteps(self, on_nodes, restarts, watch)
            march = method.finish(run_loop(method, run.t_end))
            return march if on_nodes is run else march.on_rows(keep)
        finally:
            watch.close()

    def _solution(self, run: Run, march: March, start: float) -> Solution:
        # A lift-off that N's trend does not lead to is confirmed at a quarter of the step (liftoff.py).
        sol = super()._solution(run, march, start)
        return confirm_lift_off(self, run, sol) if getattr(self, "confirming", True) else sol

    def _restarted(self, run: Run, x: np.ndarray, row: int) -> np.ndarray:
        h = float(run.grid[row + 1] - run.grid[row])
        return np.array(self.restart_function(run.model)(x, run.grid[row], h, run.init.p, run.init.l)).ravel()

    def _march_adaptive(self, run: Run) -> March:
        """Error-controlled steps (:mod:`kneedae.solvers.adaptive`) to each of the model's discontinuities and
        to the end, events located on the method's interpolant between accepted steps, the states then
        sampled at the output times."""
        method = ControlledSteps(self, run)
        return method.finish(run_loop(method, run.t_end))

    def _states_at(self, run: Run, node_t: np.ndarray, node_x: np.ndarray, hi: np.ndarray,
                   restored: dict[int, np.ndarray] | dict[int, Any], times: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(q, s, N, v, a)`` at ``times`` (from 0, inside the nodes) on :meth:`consistent_state` between the
        nodes ``node_t`` with states ``node_x`` (each interval starting there) and ``hi`` (ending there)."""
        model, sizes = run.model, run.model.sizes
        if len(node_t) < 2:
            q, s, N, v, a = (np.atleast_2d(x) for x in (run.init.q, run.init.s, np.atleast_1d(run.init.N), run.init.v,
                                                        run.init.a))
            return q, s, public_multipliers(N, sizes), v, a
        k = np.clip(np.searchsorted(node_t, times, side="left") - 1, 0, len(node_t) - 2)
        h = node_t[k + 1] - node_t[k]
        tau = np.clip(times - node_t[k], 0.0, h)
        q_b, s_b, n_b, v_b, a_b = head(sizes)
        N_lo = self.observed_contact_force(node_x[:, n_b])
        N_hi = N_lo.copy()
        for row in restored:
            if row < len(N_hi):
                N_hi[row] = hi[row, n_b]

        def at(x: np.ndarray, N: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:  # one column per row
            return x[rows, q_b].T, x[rows, s_b].T, N[rows].T, x[rows, v_b].T, x[rows, a_b].T

        lo_parts, hi_parts = at(node_x, N_lo, k), at(hi, N_hi, k + 1)
        mapped = [np.ascontiguousarray(np.atleast_2d(x).T) for x in (*lo_parts, *hi_parts, tau, h, node_t[k])]
        compiled = self._compiled_consistent(model) if self.settings.compiled else None
        if compiled is not None:
            out = compiled(mapped, [np.ascontiguousarray(run.init.p), np.ascontiguousarray(run.init.l)],
                           np.empty((len(times), sizes.head)))
        else:
            state = self.consistent_state(model).map(len(times))
            out = np.vstack([np.array(o) for o in state(*(m.T for m in mapped), run.init.p, run.init.l)]).T
        q, s, N, v, a = columns(out, sizes)
        N = public_multipliers(N, sizes)
        q[0], s[0], N[0], v[0], a[0] = run.init.q, run.init.s, run.init.N, run.init.v, run.init.a
        return q, s, N, v, a

    def _sampled(self, run: Run, node_t: np.ndarray, node_x: np.ndarray, node_g: np.ndarray,
                 restored: dict[int, np.ndarray], counts: dict, event: Located | None, failure: Failure | None,
                 met: list[Located]) -> March:
        """An error-controlled march on its nodes, sampled at the output times up to where it got."""
        model = run.model
        hi = node_x.copy()  # the states that end each interval (the one before a jump at a restart node)
        for row, x in restored.items():
            if row < len(hi):
                hi[row] = x
        end = event.time if event is not None else float(node_t[-1])
        # Output times inside the run: up to its end, or before an event (the step holding it included).
        rows = int(np.searchsorted(run.grid, end, side="right" if event is None else "left"))
        rows = max(rows, 1)
        q, s, N, v, a = self._states_at(run, node_t, node_x, hi, restored, run.grid[:rows])
        steps = np.diff(node_t)
        steps = steps[steps > 0]
        breaks = tuple(sorted(restored))
        # A damped method's self-check reads N at the nodes as the output reads it, from the index-1 system at
        # each node's pose and velocity: the step's own N carries the Newton tolerance over h^2, noise that at
        # small steps reads as a period-2h oscillation although no output carries it. Undamped Newmark's mode
        # lives in its own N, and leaks into the outputs with friction: there the step's N is read.
        # (Under rigid contact the first event indicator, computed at each node in the attempt, is that N.)
        node_N = node_g[:, 0] if self.scheme(model).index1_estimate and not model.structure.compliant else \
            hi[:, contact_column(model.sizes)]
        amplitude, at = period_2h_peak(node_N, breaks=breaks)
        stats = SteppingStats(steps=len(node_t) - 1, compiled=self.adaptive_marcher(model).compiled,
                              period_2h_amplitude=amplitude,
                              smallest_step=float(np.min(steps)) if steps.size else math.nan,
                              largest_step=float(np.max(steps)) if steps.size else math.nan, **counts)
        suspect = None
        if event is None and failure is None and not self.scheme(model).linearised:
            suspect = self_check(node_N, amplitude, float(node_t[min(at, len(node_t) - 1)]), self.name)
        return March(rows, q, s, N, v, a, stats, event=event, failure=failure, suspect=suspect,
                     events=sorted(met, key=lambda e: e.time), nodes=node_t)

    def _outputs_at(self, run: Run, x: np.ndarray, t: float) -> np.ndarray:
        """The model's outputs at one state (where the compiled march did not compute them)."""
        q, s, N, v, _ = parts(x, run.model.sizes)
        return np.array(run.model.outputs(q, s, N, v, t, run.init.p, run.init.l)).ravel()

    def _stopped(self, run: Run, rows: Rows, reached: int, counts: dict, marcher: Marcher,
                 event: Located | None = None, failure: Failure | None = None,
                 restored: dict[int, np.ndarray] | None = None, events: list[Located] | None = None) -> March:
        states = rows.states
        for row, x in (restored or {}).items():
            states[row] = x
        bad = ~np.all(np.isfinite(states[:reached]), axis=1)
        if bad.any():  # the steps after a non-finite state only carry it on: the march ends at its row
            reached = int(np.argmax(bad)) + 1
        accepted = rows.worst[:reached - 1]
        residual = math.nan if self.scheme(run.model).linearised or reached == 1 else float(np.nanmax(accepted))
        breaks = load_breaks(run.grid[:reached], [d.time for d in run.model.discontinuities(run.params, run.t_end)])
        contact = states[:reached, contact_column(run.model.sizes)]
        amplitude, at = period_2h_peak(contact, breaks=breaks)
        stats = SteppingStats(steps=reached - 1, compiled=marcher.compiled, max_newton_residual=residual,
                              period_2h_amplitude=amplitude, **counts)
        suspect = None
        # The single linearisation is inexact by design (kept to reproduce the paper's procedure): not checked.
        if event is None and failure is None and not self.scheme(run.model).linearised:
            suspect = self_check(contact, amplitude, float(run.grid[min(at, reached - 1)]), self.name)
        q, s, N, v, a = columns(states, run.model.sizes)
        return March(reached, q, s, public_multipliers(N, run.model.sizes), v, a, stats, event=event, failure=failure,
                     suspect=suspect, outputs=rows.y, events=sorted(events or [], key=lambda e: e.time))

    def _first_unconverged(self, worst: np.ndarray, first: int, stop: int) -> int | None:
        ok = worst[first:stop] <= self.settings.abstol  # False for nan
        return None if ok.all() else first + int(np.argmin(ok))

    def _halved(self, run: Run, x: np.ndarray, k: int, depth: int, counts: dict, t0: float | None = None,
                t1: float | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """The step from ``x`` over [t0, t1] (default: grid step ``k``), split in two while it fails."""
        t0 = float(run.grid[k]) if t0 is None else t0
        t1 = float(run.grid[k + 1]) if t1 is None else t1
        x_new, worst, g = (np.array(r).ravel() for r in self._step(run.model)(x, t1, t1 - t0, run.init.p,
                                                                              run.init.l))
        if worst[0] <= self.settings.abstol:
            return x_new, float(worst[0]), g
        if depth >= self.settings.max_halvings:
            raise _GiveUp(t0, t1 - t0)
        counts["step_retries"] += 1
        mid = 0.5 * (t0 + t1)
        x_mid, w1, _ = self._halved(run, x, k, depth + 1, counts, t0, mid)
        x_end, w2, g_end = self._halved(run, x_mid, k, depth + 1, counts, mid, t1)
        return x_end, max(w1, w2), g_end

    # --- events ----------------------------------------------------------------------------------

    def _quantity(self, run: Run, index: int, q, s, N, v, t: float) -> float:
        column = run.model.output_names.index(run.model.events[index].quantity)
        return float(np.array(run.model.outputs(q, s, N, v, t, run.init.p, run.init.l)).ravel()[column])

    def consistent_state(self, model: KneeModel) -> ca.Function:
        """The state inside a step as an error-controlled run reads it (its output and its events).

        ``(q_n, s_n, N_n, v_n, a_n, q, s, N, v, a, tau, h, t_n, p, l) -> (q, s, N, v, a)`` at ``t_n + tau``: q
        and v on the method's interpolant, s cubic between the ends (slopes: the contact rates there), and
        a and N of the index-1 system at that state, so that N is as accurate as q and v (the index-3 N of
        the ends, between which a line would run, carries the Newton tolerance divided by h^2: noise at the
        small steps near an event).
        """
        def build() -> ca.Function:
            interpolate = self.interpolant(model)
            ends = _end_symbols(interpolate)
            tau, h, t_n = ca.SX.sym("tau"), ca.SX.sym("h"), ca.SX.sym("t_n")
            p, l = ca.SX.sym("p", len(model.parameter_keys)), ca.SX.sym("l", len(model.ligaments))  # noqa: E741
            q, _, _, v = interpolate(*ends, tau, h)
            half = len(ends) // 2
            (q0, s0, _, v0, _), (q1, s1, _, v1, _) = ends[:half], ends[half:]
            w0, w1 = model.contact_rates(q0, s0, v0, p), model.contact_rates(q1, s1, v1, p)
            s = hermite(s0, w0, s1, w1, tau, h)
            # The load inside the step (the left end of a jump is the step's start, the right end its end).
            t = t_n + tau * (1 - 2 * RIGHT_OF) + RIGHT_OF * h
            a, _, N = model.accelerations(q, s, v, model.contact_rates(q, s, v, p), t, p, l, 0)
            return ca.Function("consistent_state", [*ends, tau, h, t_n, p, l], [q, s, N, v, a])

        return model.artifact(("consistent-state", self.scheme_key()), build)

    def _compiled_consistent(self, model: KneeModel) -> codegen.ChunkedMap | None:
        """:meth:`consistent_state` compiled over many times (one stacked output), or None without a compiler."""
        def build() -> codegen.ChunkedMap | None:
            f = self.consistent_state(model)
            args = f.mx_in()
            stacked = ca.Function("consistent_stacked", args, [ca.vertcat(*f.call(args))])
            label = f"{self.name.replace('-', '_')}_consistent"
            built = model.libraries.build(label, codegen.mapped_functions(stacked, label, 2))
            return codegen.chunked_map(built, label) if built else None

        return model.artifact(("consistent-compiled", self.scheme_key()), build)

    def _event_probe(self, model: KneeModel) -> ca.Function:
        def build() -> ca.Function:
            interpolate = self.interpolant(model)
            ends = _end_symbols(interpolate)
            tau, h, p = ca.SX.sym("tau"), ca.SX.sym("h"), ca.SX.sym("p", len(model.parameter_keys))
            q, s, N, _ = interpolate(*ends, tau, h)
            return ca.Function("event_probe", [*ends, tau, h, p], [model.event_indicators(q, s, N, p)])

        return model.artifact(("event-probe", self.scheme_key()), build)

    def converged_companion(self) -> SteppingSolver | None:
        """For a method whose step is inexact by design (one linearisation), the same method with converged
        steps, whose distance from it is part of its error estimate; None for a converged method."""
        return None

    def step_size_advice(self) -> str:
        """What to try after error control cut the step below :func:`~kneedae.solvers.adaptive.smallest_step`."""
        return "a looser rtol, a fixed step (dt) or idas may go through"

    def failure_advice(self) -> str:
        """What to try after a step that no halving made converge."""
        return "a smaller step (--dt) or idas may go through"

    def explain(self, run: Run, states: np.ndarray, row: int, index: int) -> str | None:
        """A method's own diagnosis of an event found at grid row ``row`` (None: the event's detail)."""
        return None

    # --- the differentiable march (for fitting) --------------------------------------------------

    def error_controlled_steps(self, model: KneeModel, params: Parameters, t_end: float) -> tuple[Solution, np.ndarray]:
        """An error-controlled run of ``params`` to ``t_end`` and the nodes of its accepted steps (landing on the
        model's declared discontinuities): the step sequence a fit freezes.

        Raises
        ------
        OptionError
            The solver's steps are not error-controlled (no ``rtol``).
        SimulationError
            The run stopped short (an event or a failure).
        """
        if not self.settings.adaptive:
            raise OptionError(f"{self.name}: a step sequence of error-controlled steps needs rtol")
        start = time.perf_counter()
        run = self.prepare(model, params, t_end)
        march = self.march(run)
        sol = self._solution(run, march, start)
        if sol.termination is not None:
            raise sol.termination.error(sol)
        assert march.nodes is not None
        return sol, march.nodes

    def sensitivity_marcher(self, model: KneeModel, directions: int, frozen: bool = False) -> SensitivityMarcher:
        """This method's march with the forward sensitivities of its states in ``directions`` directions
        of the initial values and parameters (:mod:`kneedae.solvers.sensitivity`; ``frozen``: on the frozen
        step sequence of an error-controlled run), built once per model."""
        from .sensitivity import SensitivityMarcher

        key = ("sensitivity", self.build_key, int(directions), bool(frozen))
        return model.artifact(key, lambda: SensitivityMarcher(self, model, directions, frozen))

    def differentiable_samples(self, model: KneeModel, grid: np.ndarray, times: np.ndarray,
                               restarts: tuple[int, ...] = ()) -> ca.Function:
        n = len(grid) - 1
        scheme, step, sizes = self.scheme(model), self._step(model), model.sizes
        q0, s0, v0, a0 = (ca.MX.sym(name, size) for name, size in (("q0", sizes.q), ("s0", sizes.s), ("v0", sizes.q),
                                                                    ("a0", sizes.q)))
        n0 = ca.MX.sym("N0", sizes.N)
        p, l = ca.MX.sym("p", len(model.parameter_keys)), ca.MX.sym("l", len(model.ligaments))  # noqa: E741
        steps = np.diff(grid)
        x0 = self.start_symbolic(scheme, scheme.start(q0, s0, n0, v0, a0), float(steps[0]), p, l)
        label = self.name.replace("-", "_")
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
                x = self.restart_function(model)(x, float(grid[stop]), float(steps[stop]), p, l)
                starts += [X[:, :-1], x]
            else:
                starts.append(X)
            first = stop
        X_lo, X_hi = ca.horzcat(*starts), ca.horzcat(*reached)
        q_b, s_b, n_b, v_b, a_b = head(sizes)
        N_lo, N_hi = self.observed_contact_force(X_lo[n_b, :]), self.observed_contact_force(X_hi[n_b, :])
        k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, n - 1)
        lo, hi = k.tolist(), (k + 1).tolist()

        def at(x: ca.MX, N: ca.MX, picked: list[int]) -> list[ca.MX]:  # (q, s, N, v, a) at the columns picked
            return [x[q_b, picked], x[s_b, picked], N[:, picked], x[v_b, picked], x[a_b, picked]]

        ends = [*at(X_lo, N_lo, lo), *at(X_hi, N_hi, hi)]
        q, s, N, v = self.interpolant(model).map(len(times))(*ends, ca.DM(times - grid[k]).T, ca.DM(steps[k]).T)
        W = ca.mmax(ca.horzcat(*worst))
        return ca.Function(f"{label}_samples", [q0, s0, n0, v0, a0, p, l], [q, s, N, v, W],
                           ["q0", "s0", "N0", "v0", "a0", "p", "l"], ["q", "s", "N", "v", "worst"])


def _judge(march: March, peaks: dict[str, float], dt: float | None, rtol: float | None, advice: str | None,
           end: float) -> None:
    """``march`` made ``suspect`` where its error estimate is beyond the limits (:func:`verdict`)."""
    estimate = march.error_estimate
    detail = verdict(estimate, dt, peaks, advice, rtol=rtol)
    if detail is not None:
        march.suspect = Failure(end, "accuracy", estimate.flexion_deg or 0.0, detail + " (flexion estimate, "
                                "deg, in value)")


def _end_symbols(interpolate: ca.Function) -> list[ca.SX]:
    """Symbols of an interpolant's ends ``(q_n, s_n, N_n, v_n, a_n, q, s, N, v, a)``, sized as it takes them
    (its last two inputs, ``tau`` and ``h``, left out)."""
    return [ca.SX.sym(f"e{i}", interpolate.size1_in(i)) for i in range(interpolate.n_in() - 2)]


class _OneStepMethod(Method):
    """What the one-step methods' :class:`~kneedae.solvers.loop.Method` s share: an event's location and value
    on the state inside a step (:meth:`_inside`, each method's own dense output), and the method's diagnosis of
    a terminal event (:meth:`SteppingSolver.explain`)."""

    solver: SteppingSolver
    run: Run

    def _ends(self, window: Window, k: int) -> tuple[float, float, list[np.ndarray]]:
        """The window's step k: its start, its length and ``(q, s, N, v, a)`` at both ends."""
        t0, t1, x0, x1 = window.step(k)
        sizes = self.run.model.sizes
        return t0, t1 - t0, [np.asarray(x) for x in (*parts(x0, sizes), *parts(x1, sizes))]

    @abstractmethod
    def _inside(self, ends: list[np.ndarray], tau: float, h: float, t0: float) -> Sequence[Any]:
        """``(q, s, N, v)`` at ``t0 + tau`` inside a step of ``h`` between the states ``ends``."""

    def located(self, window: Window, k: int, index: int, tau: float) -> Located:
        t0, h, ends = self._ends(window, k)
        q, s, N, v = (np.array(x).ravel() for x in self._inside(ends, tau, h, t0)[:4])
        value = self.solver._quantity(self.run, index, q, s, N, v, t0 + tau)
        detail = self.solver.explain(self.run, window.x, k + 1, index) if self.events[index].terminal else None
        return Located(index, t0 + tau, value, detail)

    def at_start(self, index: int) -> Located:
        init = self.run.init
        return Located(index, 0.0, self.solver._quantity(self.run, index, init.q, init.s, init.N, init.v, 0.0))


class FixedSteps(_OneStepMethod):
    """A one-step method on the fixed steps of a run's grid, as :func:`~kneedae.solvers.loop.run_loop` drives it.

    Pieces of at most ``chunk`` steps in one compiled march each; a step whose residual is not within ``abstol``
    is redone as two half steps, recursively (at the start of the next piece, after the events before it were
    searched), up to ``max_halvings`` times, before the run fails with cause ``newton``; ``restarts`` are the rows
    of the grid where the load jumps, where the method starts again.
    """

    def __init__(self, solver: SteppingSolver, run: Run, restarts: tuple[int, ...], watch: RunWatch | None = None):
        self.solver, self.run, self.watch = solver, run, watch
        model, grid = run.model, run.grid
        self.events = model.events
        self.scheme, self.marcher = solver.scheme(model), solver.marcher(model)
        self.n_steps = len(grid) - 1
        self.rows = Rows.empty(self.n_steps, self.scheme.state_size, model.outputs.size1_out(0), len(model.events))
        self.restarts = tuple(sorted({r for r in restarts if r < self.n_steps}))
        self.counts = {"chunks": 0, "step_retries": 0, "steps_redone": 0}
        self.before_restart: dict[int, np.ndarray] = {}  # a restart row's state before the jump, kept for output
        self.done = 0  # steps done
        self.unconverged = False  # the step after the last done one is to be redone in halves
        self.ends, self.steps = grid[1:], np.diff(grid)  # once, not per piece

    def start(self) -> tuple[float, np.ndarray, np.ndarray]:
        init, rows = self.run.init, self.rows
        h0 = float(self.steps[0]) if self.n_steps else 0.0
        rows.states[0] = self.solver.start(self.scheme, self.scheme.start(init.q, init.s, init.N, init.v, init.a), h0,
                                           init.p, init.l)
        rows.y[0] = init.y
        return float(self.run.grid[0]), rows.states[0], init.g

    def stops(self) -> list[Stop]:
        return [Stop(float(self.run.grid[r]), True) for r in self.restarts]

    def reached(self, t_stop: float) -> bool:
        return not self.unconverged and self.run.grid[self.done] >= t_stop

    def advance(self, t_stop: float) -> Piece:
        run, rows, solver = self.run, self.rows, self.solver
        init = run.init
        first = self.done + 1  # the first new node
        if self.unconverged:
            self.unconverged = False
            redo = self.done
            self.counts["steps_redone"] += 1
            try:
                rows.states[redo + 1], rows.worst[redo], rows.g[redo] = solver._halved(run, rows.states[redo], redo, 0,
                                                                                    self.counts)
            except _GiveUp as give_up:
                failure = Failure(give_up.time, "newton", give_up.h,
                                  f"Newton did not converge from t = {give_up.time:.6g} s even with the step "
                                  f"halved {solver.settings.max_halvings} times (smallest step in value); "
                                  f"{solver.failure_advice()}")
                return self._piece(first, first - 1, failure)
            rows.y[redo + 1] = solver._outputs_at(run, rows.states[redo + 1], float(run.grid[redo + 1]))
            self.done = redo + 1
            if self.reached(t_stop):
                return self._piece(first, self.done)
        stop_row = int(np.searchsorted(run.grid, t_stop))
        n = min(solver.settings.chunk, stop_row - self.done)
        self.marcher(rows, self.ends, self.steps, self.done, n, init.p, init.l)
        self.counts["chunks"] += 1
        bad = None if self.scheme.linearised else solver._first_unconverged(rows.worst, self.done, self.done + n)
        end = self.done + n if bad is None else bad
        stalled = self.watch.tick(end, self.counts["step_retries"]) if self.watch is not None else None
        self.done, self.unconverged = end, bad is not None
        return self._piece(first, end, stalled)

    def _piece(self, first: int, end: int, failure: Failure | None = None) -> Piece:
        """The nodes ``first`` to ``end`` (their rows, views) as a piece."""
        rows = self.rows
        return Piece(self.run.grid[first:end + 1], rows.states[first:end + 1], rows.g[first - 1:end], failure)

    def restart(self, t: float) -> np.ndarray:
        row, states = self.done, self.rows.states
        self.before_restart[row] = states[row].copy()
        states[row] = self.solver._restarted(self.run, states[row], row)
        return states[row]

    def probe(self, window: Window, k: int) -> Callable[[float], np.ndarray]:
        _, h, ends = self._ends(window, k)
        probe, p = self.solver._event_probe(self.run.model), self.run.init.p
        return lambda tau: np.array(probe(*ends, tau, h, p)).ravel()

    def _inside(self, ends: list[np.ndarray], tau: float, h: float, t0: float) -> Sequence[Any]:
        return self.solver.interpolant(self.run.model)(*ends, tau, h)

    def finish(self, outcome: Outcome) -> March:
        """The march on the grid's rows: those before the event's step, or reached."""
        reached = max(outcome.nodes - 1, 1) if outcome.event is not None else outcome.nodes
        return self.solver._stopped(self.run, self.rows, reached, self.counts, self.marcher, outcome.event,
                                    outcome.failure, restored=self.before_restart, events=outcome.met)


class ControlledSteps(_OneStepMethod):
    """A one-step method on error-controlled steps (:mod:`kneedae.solvers.adaptive`), as
    :func:`~kneedae.solvers.loop.run_loop` drives it: each piece is one compiled call of :data:`ATTEMPTS`
    attempts (acceptance and the next step inside it); the run fails with cause ``step-size`` where the step
    collapses and ``steps`` past :data:`MAX_STEPS` accepted steps."""

    def __init__(self, solver: SteppingSolver, run: Run):
        self.solver, self.run = solver, run
        model, init, settings = run.model, run.init, solver.settings
        self.events = model.events
        self.scheme, self.marcher = solver.scheme(model), solver.adaptive_marcher(model)
        self.n = self.scheme.state_size
        h_max = min(settings.max_step or run.t_end, run.t_end)
        self.tol = np.array([settings.rtol, settings.atol if settings.atol is not None else DEFAULT_ATOL,
                             settings.abstol, h_max], dtype=float)
        self.h = self.h_x = min(FIRST_STEP, h_max)
        self.x = solver.start(self.scheme, self.scheme.start(init.q, init.s, init.N, init.v, init.a), self.h, init.p,
                              init.l)
        self.t = 0.0
        self.times, self.states, self.g = [np.zeros(1)], [self.x[None, :]], [init.g[None, :]]
        self.restored: dict[int, np.ndarray] = {}  # the state before a jump at a restart node (the interval's end)
        self.counts: dict[str, Any] = {"chunks": 0, "step_retries": 0, "steps_redone": 0, "rejected_steps": 0}
        self.nodes, self.worst_accepted = 1, 0.0
        self.h_min = min(smallest_step(run.t_end), 0.1 * h_max)  # a max_step asked below it moves it down
        self.collapsing = 0  # pieces in a row at a step that would take more than MAX_STEPS steps to the end
        self._collapsed_h = 0.0  # the step below the round-off of t that a piece's accepted nodes held

    def start(self) -> tuple[float, np.ndarray, np.ndarray]:
        return 0.0, self.x, self.run.init.g

    def stops(self) -> list[Stop]:
        """The model's discontinuities, but none within :data:`STOP_GAP` (of the horizon, of 1 s at least) of
        the one before, of the start or of the end: landing on both would force a step that short, and the
        damped methods' steps lose their accuracy below about 1e-7 s after steps of 1e-5 s (a table's rows
        1e-8 s apart cost generalized-alpha at rtol 1e-6 a flexion error of 8e-4 deg, 1e-10 s apart 2.5 deg;
        1e-7 s apart 4.7e-6 deg, as without the second row). A jump takes the place of a kink just before it."""
        run = self.run
        gap = STOP_GAP * max(1.0, run.t_end)
        kept: list[Stop] = []
        for d in run.model.discontinuities(run.params, run.t_end):
            if run.t_end - d.time < gap:
                break
            before = kept[-1].time if kept else 0.0
            if d.time - before >= gap:
                kept.append(Stop(d.time, d.jump))
            elif d.jump and kept and not kept[-1].restart and d.time - (kept[-2].time if len(kept) > 1 else 0.0) >= gap:
                kept[-1] = Stop(d.time, True)
        return kept

    def reached(self, t_stop: float) -> bool:
        return not t_stop - self.t > 1e-13 * max(1.0, t_stop)

    def advance(self, t_stop: float) -> Piece:
        run, init, settings, n = self.run, self.run.init, self.solver.settings, self.n
        size = ATTEMPTS[0] if (t_stop - self.t) > ATTEMPTS[1] * self.h else ATTEMPTS[1]
        C, accepted, _, _, worst, G = self.marcher(np.concatenate([self.x, [self.t, self.h, self.h_x]]), t_stop,
                                                   init.p, init.l, self.tol, size)
        self.counts["chunks"] += 1
        ok = accepted > 0.5
        self.counts["rejected_steps"] += int(np.count_nonzero(~ok & (C[:, n] < t_stop - 1e-13 * max(1.0, t_stop))))
        collapsed = self._collapsed(C[ok, n], C[ok, :n], t_stop)
        if collapsed is not None:  # no node from there on is kept: the failure below ends the run before it
            ok[np.flatnonzero(ok)[collapsed]:] = False
        piece = Piece(C[ok, n], C[ok, :n], G[ok])
        if ok.any():
            self.worst_accepted = max(self.worst_accepted, float(np.max(worst[ok])))
            self.times.append(piece.t)
            self.states.append(piece.x)
            self.g.append(piece.g)
            self.nodes += int(np.count_nonzero(ok))
        if collapsed is None:
            self.x, self.t, self.h, self.h_x = C[-1, :n], float(C[-1, n]), float(C[-1, n + 1]), float(C[-1, n + 2])
        else:  # from the last node kept, with the step below the round-off that followed it
            if len(piece.t):
                self.x, self.t = piece.x[-1], float(piece.t[-1])
            self.h = self._collapsed_h
        t, h = self.t, self.h
        self.collapsing = self.collapsing + 1 if self.nodes + (run.t_end - t) / h > MAX_STEPS else 0
        if h < self.h_min or self.collapsing >= COLLAPSE_CHUNKS or not np.all(np.isfinite(self.x)) or \
                collapsed is not None:
            limit = f"below {self.h_min:.3g} s, the round-off of t" if h < self.h_min or not np.isfinite(h) else \
                f"to {h:.3g} s, a step that would take more than {MAX_STEPS:,} steps to t = {run.t_end:g} s"
            piece.failure = Failure(t, "step-size", h,
                                    f"the step size fell {limit}, at t = {t:.6g} s: the Newton solve or the "
                                    f"error test kept cutting it (the next step in value); rtol {settings.rtol:g} "
                                    f"may ask for more than this method resolves within its Newton tolerance "
                                    f"{settings.abstol:g}; {self.solver.step_size_advice()}")
        elif self.nodes > MAX_STEPS:
            piece.failure = Failure(t, "steps", float(self.nodes),
                                    f"more than {MAX_STEPS:,} accepted steps before t = {t:.6g} s (the number in "
                                    "value); a looser rtol, or idas")
        return piece

    def _collapsed(self, times: np.ndarray, states: np.ndarray, t_stop: float) -> int | None:
        """The first of a piece's accepted nodes made by a step below the round-off of t (``h_min``) that does not
        land on the stop, or whose state is not finite: None where there is none. The steps of a controller that
        collapsed carry nothing but round-off (at rtol 1e-14 on the paper's case, steps of 1e-17 s with N of
        1e19 N), whose event indicators would read as an event; the run fails with cause ``step-size`` there."""
        if not len(times):
            return None
        steps = np.diff(np.concatenate([[self.t], times]))
        landed = np.abs(times - t_stop) <= 1e-13 * max(1.0, t_stop)
        bad = ((steps < self.h_min) & ~landed) | ~np.all(np.isfinite(states), axis=1)
        if not bad.any():
            return None
        first = int(np.argmax(bad))
        finite = np.isfinite(steps[first]) and np.all(np.isfinite(states[first]))
        self._collapsed_h = float(steps[first]) if finite else 0.0  # (0: the failure's "below h_min" either way)
        return first

    def restart(self, t: float) -> np.ndarray:
        """Start again from the accelerations and N just after the jump at ``t``."""
        init = self.run.init
        self.restored[self.nodes - 1] = self.x.copy()
        self.x = np.array(self.solver.restart_function(self.run.model)(self.x, t, self.h, init.p, init.l)).ravel()
        self.h_x = self.h  # restarted for the next step's h
        self.states[-1] = self.states[-1].copy()
        self.states[-1][-1] = self.x
        return self.x

    def probe(self, window: Window, k: int) -> Callable[[float], np.ndarray]:
        t0, h, ends = self._ends(window, k)
        model, p = self.run.model, self.run.init.p

        def at(tau: float) -> np.ndarray:
            q, s, N, _ = self._inside(ends, tau, h, t0)[:4]
            return np.array(model.event_indicators(q, s, N, p)).ravel()

        return at

    def _inside(self, ends: list[np.ndarray], tau: float, h: float, t0: float) -> Sequence[Any]:
        """On the consistent state, as the run's output reads it (:meth:`SteppingSolver.consistent_state`)."""
        init = self.run.init
        return self.solver.consistent_state(self.run.model)(*ends, tau, h, t0, init.p, init.l)

    def finish(self, outcome: Outcome) -> March:
        """The accepted nodes (to the end of the event's step) sampled at the output times."""
        nodes = outcome.nodes
        node_t, node_x = np.concatenate(self.times)[:nodes], np.concatenate(self.states)[:nodes]
        node_g = np.concatenate(self.g)[:nodes]
        counts = dict(self.counts)
        counts["max_newton_residual"] = math.nan if self.scheme.linearised or nodes == 1 else self.worst_accepted
        return self.solver._sampled(self.run, node_t, node_x, node_g, self.restored, counts, outcome.event,
                                    outcome.failure, outcome.met)


#: The self-check: a run whose contact force carries a period-2h oscillation larger than this fraction of
#: its largest magnitude is not trusted (status ``suspect``). The damped methods keep it below 2e-6 on
#: the paper's case; Newmark reaches 2.2e-3 over 2 s (its N then 1 N off) and 5e-2 with stiff friction.
SELF_CHECK_RATIO = 1e-3


def self_check(N: np.ndarray, amplitude: float, time: float, method: str) -> Failure | None:
    """The self-check's verdict on a complete run's contact force: None, or why it is suspect."""
    peak = float(np.max(np.abs(N))) if len(N) else 0.0
    if not (amplitude > SELF_CHECK_RATIO * peak):
        return None
    advice = ("a damped method (generalized-alpha) or idas" if method in ("newmark", "newmark-linearised")
              else "a smaller step (--dt), a smaller rho_inf, or idas")
    return Failure(time, "self-check", amplitude,
                   f"the contact force carries an oscillation of period 2h of {amplitude:.3g} N "
                   f"({100 * amplitude / peak:.2g} % of its peak {peak:.4g} N, the self-check allows "
                   f"{100 * SELF_CHECK_RATIO:g} %): an artefact of the method, so N and what follows from it are not "
                   f"to be trusted; rerun with {advice}")


def period_2h_peak(N: np.ndarray, window: int = 32, breaks: Sequence[int] = ()) -> tuple[float, int]:
    """:func:`period_2h_amplitude` and the row at the middle of the window where it is largest."""
    best, at = 0.0, 0
    pieces = _pieces(np.asarray(N, dtype=float), breaks)
    # A piece shorter than the window is left out (a narrower window does not average out a smooth
    # signal), unless no piece is that long: then the longest, with a narrower window.
    long = [(first, piece) for first, piece in pieces if len(piece) >= window]
    for first, piece in long or [max(pieces, key=lambda fp: len(fp[1]))]:
        profile = _alternating_profile(piece, window)
        if profile.size and float(np.max(profile)) > best:
            i = int(np.argmax(profile))
            best, at = float(profile[i]), first + i + min(window, (len(piece) // 2) * 2) // 2
    return best, at


def period_2h_amplitude(N: np.ndarray, window: int = 32, breaks: Sequence[int] = ()) -> float:
    """The largest amplitude of an oscillation that alternates in sign every step, in a sequence.

    The sequence, multiplied by (-1)^n, is averaged over a sliding Hann window of ``window`` steps:
    a pure period-2h mode A (-1)^n gives A, while a smooth sequence averages out (its part at the
    grid's highest frequency is what is left, of order h^2 times its curvature and far below the
    plain second difference, which does not tell the two apart). A jump J in the sequence would read
    as about J/30: no window spans a row of ``breaks``, where the load jumps (:func:`load_breaks`); a
    piece between breaks shorter than the window is left out unless none is longer.

    Parameters
    ----------
    N : array
        Values at consecutive steps (the contact force).
    window : int, default 32
        Steps per average.
    breaks : sequence of int, default ()
        Rows left out, the sequence split there.

    Returns
    -------
    float
        The largest windowed amplitude (0 for fewer than 4 values in every piece).
    """
    return period_2h_peak(N, window, breaks)[0]


def load_breaks(t: np.ndarray, breaks: Sequence[float]) -> tuple[int, ...]:
    """The rows of the output times ``t`` where the load may jump or kink: for each of the model's declared
    discontinuities ``breaks`` (:meth:`KneeModel.discontinuities`) inside the run, the first row at or
    after it."""
    return tuple(int(np.searchsorted(t, b - 1e-12 * max(b, 1.0))) for b in breaks if 0.0 < b < t[-1])


def _pieces(values: np.ndarray, breaks: Sequence[int]) -> list[tuple[int, np.ndarray]]:
    """``values`` split at each of ``breaks``, that row left out: (first row, piece) pairs."""
    pieces, first = [], 0
    for b in sorted(b for b in breaks if 0 <= b < len(values)):
        pieces.append((first, values[first:b]))
        first = b + 1
    pieces.append((first, values[first:]))
    return pieces


@functools.lru_cache(maxsize=8)
def _hann(width: int) -> np.ndarray:
    weights = np.hanning(width + 2)[1:-1]
    weights.setflags(write=False)
    return weights


def _alternating_profile(N: np.ndarray, window: int) -> np.ndarray:
    values = np.asarray(N, dtype=float)
    width = min(window, (len(values) // 2) * 2)
    if width < 4:
        return np.zeros(0)
    weights = _hann(width)
    alternating = values * np.where(np.arange(len(values)) % 2 == 0, 1.0, -1.0)
    return np.abs(np.convolve(alternating, weights / weights.sum(), mode="valid"))
