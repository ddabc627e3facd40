"""One-step methods on the index-3 system: the march they share, each method only its step.

A method is its :class:`~kneedae.solvers.scheme.Scheme` (one step: the state it carries from step to step, whose
head is always ``q, s, N, v, a``; the residual of the step's equations in the unknowns ``z = (q, s, N)`` at
t_{n+1}; the update of the rest of the state from ``z``) and its interpolant inside a step. A
:class:`SteppingSolver` marches any scheme, on fixed steps (:class:`~kneedae.solvers.fixed.FixedSteps`) or
error-controlled ones (:class:`~kneedae.solvers.controlled.ControlledSteps`), each a
:class:`~kneedae.solvers.loop.Method` of the one run loop (:func:`~kneedae.solvers.loop.run_loop`, which owns the
stops, the events and the failures). The checks after a run are the solver's: of its march (the error estimate and
a table's unseen features, :mod:`kneedae.solvers.estimate`), :attr:`SteppingSolver.march_checks`, and of its solution
(the lift-off confirmation, :mod:`kneedae.solvers.liftoff`), :attr:`SteppingSolver.post_run_checks`; the period-2h
self-check reads the nodes, inside the method's ``finish``:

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
  (Brent's method, to round-off);
- a step ends on every discontinuity of the load and the muscles (each row of a table, the end of a pulse);
  where the forcing jumps, the method starts again from the accelerations and N after it
  (:func:`~kneedae.solvers.grid.step_nodes`); a table (the load's, a muscle's) with features narrower than the
  step is ``suspect`` (:func:`~kneedae.solvers.grid.unseen_load`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

import casadi as ca
import numpy as np

from .. import codegen
from ..errors import OptionError, either, offered, option, other_methods, step_option
from ..model import KneeModel
from ..parameters import Parameters
from ..solution import Solution
from .adaptive import AdaptiveMarcher
from .base import Settings, Solver, hermite
from .blocks import parts
from .controlled import ControlledSteps
from .differentiable import differentiable_samples
from .estimate import error_estimate, unseen_load_check
from .fixed import FixedSteps
from .grid import step_nodes
from .liftoff import confirm_lift_off
from .loop import run_loop
from .marcher import Marcher
from .onestep import SteppingSettings, SteppingStats
from .records import March, Run
from .sampling import resampled
from .scheme import RIGHT_OF, Scheme, StepBuild, contact_rows
from .watch import RunWatch

if TYPE_CHECKING:
    from .sensitivity import SensitivityMarcher

__all__ = ["ControlledSteps", "FixedSteps", "Marcher", "Scheme", "SteppingSettings", "SteppingSolver",
           "SteppingStats", "contact_rows"]

#: A check of a finished one-step run: ``(solver, run, solution) -> solution``, the solution as it was or with
#: its termination changed (:attr:`SteppingSolver.post_run_checks`).
PostRunCheck = Callable[["SteppingSolver", Run, Solution], Solution]
#: A check of a finished march, before its solution is made: ``(solver, run, march) -> march``, with its error
#: estimate or its verdict (:attr:`SteppingSolver.march_checks`).
MarchCheck = Callable[["SteppingSolver", Run, March], March]


class SteppingSolver(Solver):
    """A one-step method on the unknowns (q, s, N); subclasses name their :attr:`scheme_type`."""

    settings_type: ClassVar[type[Settings]] = SteppingSettings
    scheme_type: ClassVar[type[Scheme]]
    settings: SteppingSettings
    #: The checks run on each solution, in order, after its march and its error estimate: a lift-off that N's
    #: trend does not lead to is confirmed at a quarter of the step (:func:`~kneedae.solvers.liftoff.confirm_lift_off`,
    #: whose own run at that step runs none).
    post_run_checks: tuple[PostRunCheck, ...] = (confirm_lift_off,)
    #: The checks run on each march, in order, on the steps it took (before it is sampled at other output times):
    #: the error estimate and its verdict (:func:`~kneedae.solvers.estimate.error_estimate`), then a table's
    #: features between the nodes (:func:`~kneedae.solvers.estimate.unseen_load_check`).
    march_checks: tuple[MarchCheck, ...] = (error_estimate, unseen_load_check)

    @property
    def damped(self) -> bool:
        """Whether the method damps the period-2h mode of N, so that it falls with the step (generalised-alpha with
        rho_inf < 1, HHT with alpha < 0); Newmark's step does not."""
        return False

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


    def step_function(self, model: KneeModel) -> ca.Function:
        """``(x_n, t, h, p, l) -> (x, worst, g)``: this method's step on ``model`` (:meth:`Scheme.step_function`),
        built once."""
        key = ("step", self.build_key)
        return model.artifact(key, lambda: self.scheme(model).step_function(self.settings.abstol,
                                                                            self.settings.max_iter))

    def marcher(self, model: KneeModel) -> Marcher:
        """The marches of this method on ``model`` (compiled when the settings ask for it), built once."""
        key = ("marcher", self.build_key, self.settings.compile_after)
        label = self.name.replace("-", "_")
        return model.artifact(key, lambda: Marcher(self.step_function(model), model.outputs, model.libraries,
                                                    self._compile_after(), label))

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
        key = ("adaptive", self.build_key, self.settings.compile_after)
        label = self.name.replace("-", "_")
        return model.artifact(key, lambda: AdaptiveMarcher(self.scheme(model), self.step_function(model),
                                                           self.restart_function(model), model.libraries,
                                                           self._compile_after(), label))

    def _compile_after(self) -> int | None:
        """Steps on the virtual machine before a march compiles; None: never (``compiled = False``)."""
        return self.settings.compile_after if self.settings.compiled else None

    def march(self, run: Run) -> March:
        if self.settings.adaptive:
            method = ControlledSteps(self, run)
            return self._checked(run, method.finish(run_loop(method, run.t_end)))
        if run.steps is None:
            return self._checked(run, self.fixed_march(run))
        on_steps = dataclasses.replace(run, grid=run.steps, steps=None)
        return resampled(self, run, on_steps, self._checked(on_steps, self.fixed_march(on_steps)))

    def _checked(self, run: Run, march: March) -> March:
        """``march`` through :attr:`march_checks`."""
        for check in self.march_checks:
            march = check(self, run, march)
        return march

    def fixed_march(self, run: Run) -> March:
        """The march on fixed steps of ``run``'s grid (:class:`~kneedae.solvers.fixed.FixedSteps`), without the
        checks after it: steps end on every discontinuity of the load, and start again at a jump
        (:func:`~kneedae.solvers.grid.step_nodes`); the nodes added are not output."""
        nodes, keep, restarts = step_nodes(run.model, run.params, run.grid)
        watch = RunWatch(nodes, len(nodes) - 1)  # progress on a terminal
        try:
            on_nodes = run if np.array_equal(nodes, run.grid) else dataclasses.replace(run, grid=nodes)
            method = FixedSteps(self, on_nodes, restarts, watch)
            march = method.finish(run_loop(method, run.t_end))
            return march if on_nodes is run else march.on_rows(keep)
        finally:
            watch.close()

    def _solution(self, run: Run, march: March, start: float) -> Solution:
        sol = super()._solution(run, march, start)
        for check in self.post_run_checks:
            sol = check(self, run, sol)
        return sol

    # --- events and the state inside a step ----------------------------------------------------------

    def quantity(self, run: Run, index: int, q, s, N, v, t: float) -> float:
        """The value of the model's event ``index``'s quantity (an output) at the state ``(q, s, N, v)`` at ``t``."""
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

    def consistent_map(self, model: KneeModel) -> codegen.MapWhenItPays:
        """:meth:`consistent_state` over many times (one stacked output), compiled once it pays."""
        after = self._compile_after()

        def build() -> codegen.MapWhenItPays:
            f = self.consistent_state(model)
            args = f.mx_in()
            stacked = ca.Function("consistent_stacked", args, [ca.vertcat(*f.call(args))])
            return codegen.MapWhenItPays(model.libraries, stacked, f"{self.name.replace('-', '_')}_consistent", 2,
                                         after)

        return model.artifact(("consistent-map", self.scheme_key(), after), build)

    def event_probe(self, model: KneeModel) -> ca.Function:
        """``(ends, tau, h, t0, p) -> g``: the model's event indicators at ``t0 + tau`` inside a step from ``t0``, on
        the method's interpolant."""
        def build() -> ca.Function:
            interpolate = self.interpolant(model)
            ends = _end_symbols(interpolate)
            tau, h, t0 = ca.SX.sym("tau"), ca.SX.sym("h"), ca.SX.sym("t0")
            p = ca.SX.sym("p", len(model.parameter_keys))
            q, s, N, _ = interpolate(*ends, tau, h)
            return ca.Function("event_probe", [*ends, tau, h, t0, p], [model.event_indicators(q, s, N, t0 + tau, p)])

        return model.artifact(("event-probe", self.scheme_key()), build)

    def converged_companion(self) -> SteppingSolver | None:
        """For a method whose step is inexact by design (one linearisation), the same method with converged
        steps, whose distance from it is part of its error estimate; None for a converged method."""
        return None

    def step_size_advice(self) -> str:
        """What to try after error control cut the step below :func:`~kneedae.solvers.adaptive.smallest_step`."""
        return either((offered("--rtol"), f"a looser {option('rtol')}"), (True, f"a fixed step ({step_option()})"),
                      *other_methods("idas")) + " may go through"

    def failure_advice(self) -> str:
        """What to try after a step that no halving made converge."""
        return either((True, f"a smaller step ({step_option()})"), *other_methods("idas")) + " may go through"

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
        return differentiable_samples(self, model, grid, times, restarts)


def _end_symbols(interpolate: ca.Function) -> list[ca.SX]:
    """Symbols of an interpolant's ends ``(q_n, s_n, N_n, v_n, a_n, q, s, N, v, a)``, sized as it takes them
    (its last two inputs, ``tau`` and ``h``, left out)."""
    return [ca.SX.sym(f"e{i}", interpolate.size1_in(i)) for i in range(interpolate.n_in() - 2)]

