"""The run every solver shares, and the interface an integrator implements.

A :class:`Solver` owns the run: parameters -> consistent initial state -> output grid -> the
integrator's march -> the model's outputs -> an immutable :class:`~kneedae.Solution`, and the
stopping policy (raise, or return the partial solution). An integrator implements only
:meth:`Solver.march`: given a :class:`Run`, it fills the states on the grid and says how far it got
(:class:`March`): to the end, to a model event it located, or to a failure of its own.

Events (lift-off, a contact point leaving its profile's domain) are the model's
(:attr:`KneeModel.events`): each integrator finds them inside its own steps, by the one search of
:mod:`kneedae.solvers.events`. What a run carries is in :mod:`kneedae.solvers.records`, its times in
:mod:`kneedae.solvers.grid`. Settings are frozen
dataclasses (:class:`Settings`), complete by construction, so ``settings`` in summary.json is too.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np

from .. import codegen
from ..cache import default_cache
from ..errors import OptionError, option
from ..model import KneeModel
from ..parameters import Parameters, preset, preset_names
from ..schema import MAX_DT, MIN_DT, TOLERANCE_RANGE, step_problem
from ..solution import EventRecord, Record, Solution, Status, Termination
from .accuracy import METHOD as STEP_DOUBLING
from .accuracy import REFINEMENTS, ErrorEstimate, StepChoice, excess, refined_step
from .blocks import by_rows
from .grid import load_jumps, on_jumps, output_times, time_grid, unseen_load_failure, unseen_worst
from .records import Located, March, Run

OnFailure = Literal["raise", "return"]


@functools.cache
def default_step() -> float:
    """The presets' ``simulation.dt`` (s), the default's first step (every preset has the same; a parameter set
    with another is a choice of grid, :meth:`Solver.chooses_step`)."""
    steps = {float(preset(name)["simulation.dt"]) for name in preset_names()}
    if len(steps) != 1:
        raise RuntimeError(f"the presets' simulation.dt differ: {sorted(steps)}")
    return steps.pop()


@dataclass(frozen=True)
class Settings(Record):
    """Options every solver has.

    Attributes
    ----------
    dt : float or None
        Output step (s); for a fixed-step method, its step. None: the parameter set's
        ``simulation.dt`` (the value used is what a Solution records).
    compiled : bool or None
        Run compiled C where the solver has it. None when the solver is made: compiled unless the
        environment variable ``KNEEDAE_COMPILE`` is 0 (read once, then fixed for the solver).
    compile_after : int or None
        Steps a one-step method's march runs on CasADi's virtual machine, counted over the processes that
        share the cache folder, before it is compiled (or :data:`kneedae.codegen.COMPILE_AFTER_SECONDS` of
        them, 1 s, if that comes first; :class:`kneedae.codegen.WhenItPays`); 0
        compiles before the first step. A march already compiled into the cache runs compiled at once, and
        the numbers are the same either way. None when the solver is made:
        ``KNEEDAE_COMPILE_AFTER``, else :data:`kneedae.codegen.COMPILE_AFTER` (50,000). IDAS
        compiles its DAE at once: its round-off differs on the virtual machine.
    """

    dt: float | None = None
    compiled: bool | None = None
    compile_after: int | None = None

    def __post_init__(self) -> None:
        if self.dt is not None and not (isinstance(self.dt, (int, float)) and not isinstance(self.dt, bool)
                                        and self.dt > 0):
            raise OptionError(f"dt = {self.dt!r}: expected a positive number of seconds")
        if self.dt is not None and not MIN_DT <= self.dt <= MAX_DT:
            raise OptionError(f"dt = {self.dt!r}: outside its range [{MIN_DT:g}, {MAX_DT:g}] s")
        if self.compiled is not None and not isinstance(self.compiled, bool):
            raise OptionError(f"compiled = {self.compiled!r}: expected true or false")
        try:  # the variables are read (and refused in one line) here, not at a first compilation
            if self.compiled is None:
                object.__setattr__(self, "compiled", codegen.compile_enabled())
            codegen.compile_timeout()  # whether or not this solver compiles: a bad value is never silent
        except ValueError as err:
            raise OptionError(str(err)) from None
        if self.compile_after is not None and not (isinstance(self.compile_after, int)
                                                   and not isinstance(self.compile_after, bool)
                                                   and self.compile_after >= 0):
            raise OptionError(f"compile_after = {self.compile_after!r}: expected a whole number >= 0")
        if self.compile_after is None:
            try:
                object.__setattr__(self, "compile_after", codegen.compile_after())
            except ValueError as err:
                raise OptionError(str(err)) from None

    def tolerance(self, name: str) -> None:
        """Check that tolerance ``name`` lies in :data:`TOLERANCE_RANGE` (one rule for every method)."""
        value = getattr(self, name)
        low, high = TOLERANCE_RANGE
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and low <= value < high):
            why = ""
            if isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < low:
                why = f": below {low:g} no method resolves it in double precision (the run would only grind)"
            elif isinstance(value, (int, float)) and not isinstance(value, bool) and value >= high:
                why = ": a tolerance of 1 or more asks for no accuracy at all"
            raise OptionError(f"{option(name)} must lie in [{low:g}, {high:g}), got {value!r}{why}")

    def positive(self, name: str, integer: bool = False, below: float | None = None) -> None:
        """Check that option ``name`` is a positive number (a whole one; below ``below``)."""
        value = getattr(self, name)
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
        if integer:
            ok = ok and float(value).is_integer()
        if below is not None:
            ok = ok and value < below
        if not ok:
            what = "a whole number >= 1" if integer else "positive" + (f" and below {below:g}" if below else "")
            raise OptionError(f"{name} must be {what}, got {value!r}")



class Solver(ABC):
    """A solver takes a model and a parameter set and returns a :class:`~kneedae.Solution`.

    Subclasses set :attr:`name` and :attr:`settings_type`, and implement :meth:`march`.
    Options are the fields of the settings type, given as keywords.
    """

    #: Name written as ``solver`` in summary.json.
    name: str = ""
    #: The frozen dataclass of the solver's options.
    settings_type: ClassVar[type[Settings]] = Settings

    def __init__(self, **options: Any):
        known = [f.name for f in dataclasses.fields(self.settings_type)]
        unknown = [name for name in options if name not in known]
        if unknown:  # said with the method's options, not the settings class's signature
            from ..schema import did_you_mean

            method = self.name or ("newmark-linearised" if options.get("linearised") else "newmark")
            raise OptionError(f"{method}: unknown option {unknown[0]!r}{did_you_mean(unknown[0], known)} (its options: "
                              f"{', '.join(known)})")
        self.settings = self.settings_type(**options)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.settings})"

    # --- the run ---------------------------------------------------------------------------

    def solve(self, model: KneeModel, params: Parameters, t_end: float | None = None, *,
              on_failure: OnFailure = "raise", t_eval: Sequence[float] | np.ndarray | None = None,
              refine: bool = False) -> Solution:
        """Integrate from the consistent initial state to ``t_end`` (default ``simulation.t_end``).

        Parameters
        ----------
        model : KneeModel
            The built model of ``params``' structure.
        params : Parameters
        t_end : float, optional
        on_failure : {"raise", "return"}, default "raise"
            What a run that stops short does: raise :class:`~kneedae.SimulationError` (carrying
            the partial solution as ``err.solution``), or return that solution, whose ``status``
            is ``stopped`` (a model event) or ``failed`` (the solver).
        t_eval : sequence of float, optional
            The output times, apart from the step: increasing from 0 (the initial state) to the end (which
            they set when ``t_end`` is not given); default the grid of ``dt``. A fixed step is sampled
            there on the method's interpolant (a and N from the index-1 system there).
        refine : bool, default False
            Where the step is the default's (:meth:`chooses_step`) and the run's error estimate misses the
            accuracy claim, march it again at the step the estimate advises (:func:`~.accuracy.refined_step`),
            at most :data:`~.accuracy.REFINEMENTS` times; the Solution returned is the last run's, its
            ``step_choice`` says so and its ``wall_time`` counts every run. A run still beyond the claim stays
            ``suspect``. :func:`kneedae.simulate` and ``kneedae simulate`` refine; sweeps, fits and
            :meth:`solve_many` keep the step they are given.

        Returns
        -------
        Solution
        """
        if on_failure not in ("raise", "return"):
            raise OptionError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
        start = time.perf_counter()
        run = self.prepare(model, params, t_end, t_eval)
        sol = self._solution(run, self.march(run), start)
        if refine and self.chooses_step(params):
            sol = self._refined(model, params, t_end, t_eval, sol, start)
        if sol.termination is not None and on_failure == "raise":
            raise sol.termination.error(sol)
        return sol

    def chooses_step(self, params: Parameters) -> bool:
        """Whether the step of a run of ``params`` is the default's, which :meth:`solve` with ``refine`` may
        change: a fixed-step method that estimates its error (a one-step method, ``error_estimate`` on, no
        ``rtol``, not ``newmark-linearised``, whose error does not fall with the step), given no ``dt`` option, on a
        parameter set whose ``simulation.dt`` is the presets' (:func:`default_step`). Any other ``simulation.dt``
        (a parameter file's, ``--set simulation.dt``) is a choice of grid and is kept; ``--dt`` and ``dt=`` are
        kept whatever their value."""
        settings = self.settings
        return (settings.dt is None and getattr(settings, "error_estimate", False) is True
                and getattr(settings, "rtol", 0.0) is None and not getattr(settings, "linearised", False)
                and params["simulation.dt"] == default_step())

    def _refined(self, model: KneeModel, params: Parameters, t_end: float | None,
                 t_eval: Sequence[float] | np.ndarray | None, sol: Solution, start: float) -> Solution:
        """``sol`` marched again at the step its estimate advises while it is suspect by its estimate alone
        (:func:`~.accuracy.refined_step`), at most :data:`~.accuracy.REFINEMENTS` times (:meth:`solve`)."""
        first, runs, steps = sol, 1, int(sol.steps)
        while runs <= REFINEMENTS and sol.termination is not None and sol.status is Status.SUSPECT \
                and sol.termination.cause == "accuracy" and isinstance(sol.error_estimate, ErrorEstimate) \
                and sol.error_estimate.method == STEP_DOUBLING and not self._misses_a_table(params, sol):
            horizon = float(sol.t[-1])
            dt = refined_step(sol.error_estimate, float(sol.settings["dt"]), horizon)
            if dt is None or step_problem(dt, horizon, float(params["load.duration"]),
                                          len(params.ligament_names)) is not None:
                break
            again = copy.copy(self)
            again.settings = dataclasses.replace(self.settings, dt=dt)
            sol = again.solve(model, params, t_end, on_failure="return", t_eval=t_eval)
            runs, steps = runs + 1, steps + int(sol.steps)
        if runs == 1:
            return sol
        assert isinstance(first.error_estimate, ErrorEstimate)
        choice = StepChoice(float(first.settings["dt"]), float(sol.settings["dt"]), runs, steps,
                            excess(first.error_estimate), sol.complete)
        return dataclasses.replace(sol, step_choice=choice, wall_time=time.perf_counter() - start)

    @staticmethod
    def _misses_a_table(params: Parameters, sol: Solution) -> bool:
        """Whether ``sol`` is suspect for a table's features narrower than its steps (:func:`~.grid.unseen_load`),
        which a step from the error estimate does not answer: the run keeps its step and its line names the step
        that sees the table."""
        nodes = np.asarray(sol.t, dtype=float)  # a fixed step's grid, as its march judged it
        fraction, needed, table = unseen_worst(params, nodes, fixed=True)
        return unseen_load_failure(params, nodes, fraction, needed, float(sol.t[-1]), table) is not None

    def solve_many(self, model: KneeModel, cases: Sequence[Parameters], t_end: float | None = None
                   ) -> list[Solution]:
        """Each case as ``solve(model, params, t_end, on_failure="return")`` solves it, in order. A solver
        may run them side by side where that is faster (the one-step methods do), with the same numbers.

        Raises
        ------
        ParameterError
            A case whose initial pose does not exist (check cases first where one must not stop the rest).
        """
        return [self.solve(model, params, t_end, on_failure="return") for params in cases]

    def prepare(self, model: KneeModel, params: Parameters, t_end: float | None = None,
                t_eval: Sequence[float] | np.ndarray | None = None) -> Run:
        """The consistent initial state and the output grid of a run."""
        model.check(params)
        times = None if t_eval is None else output_times(t_eval, t_end)
        if times is not None and t_end is None:
            t_end = float(times[-1])
        dt = self.settings.dt if self.settings.dt is not None else params["simulation.dt"]
        if t_end is not None and not (isinstance(t_end, (int, float)) and not isinstance(t_end, bool)
                                      and 0 < t_end < math.inf):
            raise OptionError(f"t_end = {t_end!r}: expected a positive finite number of seconds")
        t_end = t_end if t_end is not None else params["simulation.t_end"]
        if self.settings.dt is not None or t_end != params["simulation.t_end"]:
            # The parameter set's own step was checked when it was built; the same check for one given here.
            problem = step_problem(dt, t_end, float(params["load.duration"]), len(params.ligament_names))
            if problem is not None:
                key, reason = problem
                raise OptionError(f"{key} = {dt if key == 'dt' else t_end!r}: {reason}")
        jumps = load_jumps(model, params, t_end)
        grid = on_jumps(time_grid(t_end, dt), jumps)
        if times is None:
            return Run(model, params, model.initial_state(params), grid, dt)
        return Run(model, params, model.initial_state(params), on_jumps(times, jumps), dt, steps=grid)

    @abstractmethod
    def march(self, run: Run) -> March:
        """Integrate ``run``: fill the states on its grid up to the end, an event or a failure."""

    def _solution(self, run: Run, march: March, start: float) -> Solution:
        n = march.rows
        states = (march.q[:n], march.s[:n], march.N[:n], march.v[:n], march.a[:n])
        outputs = march.outputs[:n] if march.outputs is not None else self.outputs(run, *states)
        termination, events = self._termination(run, march, states, outputs)
        evaluator = functools.partial(self._evaluate, run.model) if march.dense is None else \
            functools.partial(_evaluate_dense, run, march.dense)
        if termination is not None and termination.status is Status.FAILED and termination.cause == "non-finite":
            n = max(int(np.argmax(~np.all(np.isfinite(outputs), axis=1))), 1)
        extras = {k: (v[:n] if v is not None else None) for k, v in
                  (("load_work", march.load_work), ("friction_work", march.friction_work),
                   ("damping_work", march.damping_work))}
        # The step used, as the settings record it (an error-controlled run has none: dt stays None).
        settings = self.settings if getattr(self.settings, "adaptive", False) else \
            dataclasses.replace(self.settings, dt=run.dt)
        for array in (run.grid, march.q, march.s, march.N, march.v, march.a, outputs, *extras.values(),
                      *march.series.values()):
            _seal(array)
        return Solution(
            t=run.grid[:n], q=states[0][:n], s=states[1][:n], N=states[2][:n], v=states[3][:n], a=states[4][:n],
            outputs=outputs[:n], output_names=tuple(run.model.output_names), ligaments=tuple(run.model.ligaments),
            params=run.params, method=self.name, settings=settings, stats=march.stats,
            wall_time=time.perf_counter() - start, termination=termination, events=events,
            error_estimate=march.error_estimate, evaluator=evaluator,
            series={k: v[:n] for k, v in march.series.items()}, load_work=extras["load_work"],
            friction_work=extras["friction_work"], damping_work=extras["damping_work"],
        )

    def _termination(self, run: Run, march: March, states, outputs) -> tuple[Termination | None, tuple]:
        def record(found: Located) -> EventRecord:
            event = run.model.events[found.index]
            return EventRecord(event.name, event.cause, found.time, found.value, event.terminal)

        events = tuple(record(found) for found in march.events)  # met on the way: the run went on
        if march.event is not None:
            found = march.event
            event = run.model.events[found.index]
            detail = found.detail or event.describe(run.params)
            return Termination(Status.STOPPED, found.time, event.cause, found.value, detail), \
                events + (record(found),)
        bad = ~np.all(np.isfinite(outputs), axis=1) if not np.isfinite(np.sum(outputs)) else None
        if bad is not None and bad.any():  # (a finite sum, the common case, needs no look at each row)
            row = int(np.argmax(bad))
            failed_at = float(run.grid[row])
            return Termination(Status.FAILED, failed_at, "non-finite", float("nan"),
                               "an output is not a finite number"), tuple(e for e in events if e.time <= failed_at)
        if march.failure is not None:
            f = march.failure
            return Termination(Status.FAILED, f.time, f.cause, f.value, f.detail), events
        if march.suspect is not None:
            f = march.suspect
            return Termination(Status.SUSPECT, f.time, f.cause, f.value, f.detail), events
        return None, events

    # --- outputs and sampling, shared by every solver ------------------------------------------

    def outputs(self, run: Run, q, s, N, v, a) -> np.ndarray:
        """Every output of ``model.outputs`` at the given states, as an (n, k) array.

        On CasADi's virtual machine, compiled once it pays (:class:`kneedae.codegen.MapWhenItPays`, after
        the settings' ``compile_after`` states; never with ``compiled = False``). The values are the same.
        """
        model, n = run.model, len(q)
        t = run.grid[:n]
        N = np.reshape(N, (n, -1))  # one row per state
        after = self.settings.compile_after if self.settings.compiled else None
        evaluate = model.artifact(("outputs-map", after),
                                  lambda: codegen.MapWhenItPays(model.libraries, model.outputs, "outputs", 2, after))
        mapped = [np.ascontiguousarray(x, dtype=float) for x in (q, s, N, v, np.reshape(t, (n, 1)))]
        shared = [np.ascontiguousarray(run.init.p), np.ascontiguousarray(run.init.l)]
        return evaluate(mapped, shared, np.empty((n, model.outputs.size1_out(0))))

    def interpolant(self, model: KneeModel) -> ca.Function:
        """The state between two output times as this solver sees it.

        ``(q_n, s_n, N_n, v_n, a_n, q, s, N, v, a, tau, h) -> (q, s, N, v)`` at ``t_n + tau``. This
        default is the cubic Hermite interpolant of q (from q and v) and of v (from v and a), and
        linear in s and N; a one-step method replaces it with its own.
        """
        return model.artifact("hermite-interpolant", lambda: _hermite(model))

    def _evaluate(self, model: KneeModel, solution: Solution, times: np.ndarray) -> np.ndarray:
        """Every output at ``times`` on :meth:`interpolant` between ``solution``'s output times."""
        q, s, N, v = self._sample_on(model, solution, times)
        p, l = model.parameter_vector(solution.params), model.reference_lengths(solution.params)  # noqa: E741
        return np.array(model.outputs(q, s, N, v, times[None, :], p, l)).T

    def observed_contact_force(self, N: Any) -> Any:
        """The contact force as this solver's results should be read (a row of N, numpy or CasADi)."""
        return N

    def sample(self, solution: Solution, times: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(q, s, N, v)`` of ``solution`` at ``times`` inside it (each k x m), by :meth:`interpolant`."""
        if solution.method != self.name:
            raise OptionError(f"a {solution.method} solution cannot be sampled as {self.name} sees it")
        return self._sample_on(solution_model(solution), solution, times)

    def _sample_on(self, model: KneeModel, solution: Solution, times: np.ndarray) -> tuple[np.ndarray, ...]:
        grid = solution.t
        times = np.asarray(times, dtype=float)
        k = np.clip(np.searchsorted(grid, times, side="right") - 1, 0, max(len(grid) - 2, 0))
        h = np.diff(grid)[k]
        N = self.observed_contact_force(by_rows(solution.N))
        ends = [(x[k].T, x[k + 1].T) for x in (solution.q, solution.s, N, solution.v, solution.a)]
        args = [e[0] for e in ends] + [e[1] for e in ends] + [(times - grid[k])[None, :], h[None, :]]
        interpolate = self.interpolant(model)
        return tuple(np.array(x) for x in codegen.by_columns(interpolate, len(times), *args))

    def differentiable_samples(self, model: KneeModel, grid: np.ndarray, times: np.ndarray,
                               restarts: tuple[int, ...] = ()) -> ca.Function:
        """The states at ``times`` as a differentiable CasADi Function of the initial state and parameters.

        ``grid`` holds the nodes of the march, ``restarts`` the rows where it starts again after a
        jump of the load (:func:`with_breaks`).

        ``(q0, s0, N0, v0, a0, p, l) -> (q, s, N, v, worst)`` with each state k x m at the m
        ``times`` and ``worst`` the largest scaled step residual (a converged march keeps it within
        the solver's tolerance). Offered by solvers whose march can be differentiated exactly;
        this one cannot.
        """
        raise OptionError(no_differentiable_march(self.name))



def _evaluate_dense(run: Run, dense: Callable[[np.ndarray], tuple[np.ndarray, ...]], solution: Solution,
                    times: np.ndarray) -> np.ndarray:
    """Every output at ``times`` on the method's own steps (:attr:`~kneedae.solvers.records.March.dense`)."""
    q, s, N, v, _ = dense(np.asarray(times, dtype=float))
    N = np.reshape(N, (len(times), -1))
    return np.array(run.model.outputs(q.T, s.T, N.T, v.T, np.asarray(times)[None, :], run.init.p, run.init.l)).T


def _seal(array: np.ndarray | None) -> None:
    """Make ``array`` and what it is a view of read-only: the march's buffers become the solution's
    arrays without a copy (nothing writes them after the march), and no one can change them."""
    while isinstance(array, np.ndarray):
        array.flags.writeable = False
        array = array.base


def no_differentiable_march(name: str) -> str:
    """The refusal of a solver that cannot be differentiated through (for the fit)."""
    return (f"the {name} solver offers no differentiable march (IDAS sensitivities of outputs that depend on "
            "algebraic states are unreliable, casadi#4063); fit with a Newmark-family method")


def solution_model(solution: Solution) -> KneeModel:
    """The built model of a solution's parameter structure (from the default cache)."""
    return default_cache().model(solution.params)


def hermite(x0: Any, d0: Any, x1: Any, d1: Any, tau: Any, h: Any) -> Any:
    """The cubic Hermite interpolant at ``tau`` in a step of ``h`` from values ``x0``, ``x1`` and slopes ``d0``,
    ``d1`` at its ends (numpy or CasADi): the one every solver's dense output is built from."""
    u = tau / h
    return ((2 * u**3 - 3 * u**2 + 1) * x0 + (u**3 - 2 * u**2 + u) * h * d0 + (-2 * u**3 + 3 * u**2) * x1
            + (u**3 - u**2) * h * d1)


def _hermite(model: KneeModel) -> ca.Function:
    sizes = model.sizes
    lengths = (sizes.q, sizes.s, sizes.N, sizes.q, sizes.q) * 2
    names = ("q_n", "s_n", "N_n", "v_n", "a_n", "q", "s", "N", "v", "a")
    ends = [ca.SX.sym(name, size) for name, size in zip(names, lengths)]
    qn, sn, n_n, vn, an, q, s, N, v, a = ends
    tau, h = ca.SX.sym("tau"), ca.SX.sym("h")
    x = tau / h
    q_t, v_t = hermite(qn, vn, q, v, tau, h), hermite(vn, an, v, a, tau, h)
    return ca.Function("hermite_interpolate", [*ends, tau, h], [q_t, sn + x * (s - sn), n_n + x * (N - n_n), v_t],
                       ["q_n", "s_n", "N_n", "v_n", "a_n", "q", "s", "N", "v", "a", "tau", "h"],
                       ["q_t", "s_t", "N_t", "v_t"])
