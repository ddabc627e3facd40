"""Quasi-static extension: the patella and the tibia in equilibrium at held flexions under a quadriceps force
(docs/patellofemoral.md#quasi-static-extension).

At a held flexion theta (alpha = pi - theta) and a given quadriceps force Fq, thirteen unknowns

    z = (x0, y0, xc, xc', N, M,   xp, yp, beta, ut, up, Np, Ft)

solve thirteen rows: the tibiofemoral contact rows of the model (``constraints``, ``force_law``), the tibia's static
equilibrium (the model's ``generalized_force`` at rest, before its load starts, plus the tendon's force on the tibia
and the holding moment M), the patellofemoral contact rows (3), the tendon's row (its length, or its law) and the
patella's equilibrium (3: the quadriceps, the tendon, the PF contact force). M is the couple that holds the flexion
against what the quadriceps produces. One CasADi Newton rootfinder, built once per model and geometry structure;
every answer is judged by its residual (max |row| <= 1e-9 in m, rad, N, N m), and a continuation in flexion goes
from the start point up and down, each point from the last (secant predictor, halved steps).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..clinical.static import (
    RESIDUAL_TOLERANCE,
    REST_TIME,
    StaticError,
    StaticModel,
    check_flexion,
    check_range,
    contraction,
    flexion_grid,
    flexion_span,
    overstrained,
)
from ..errors import ParameterError
from ..model import KneeModel
from ..parameters import Parameters
from .geometry import LENHART2015, PatellaGeometry
from .parts import INDICATORS, PatellofemoralParts, parts, tendon_out_of_reach, tendon_reach_reason

#: The flexion (deg) the curves start from: the model's initial flexion, where the patella sits in the trochlea.
START_FLEXION = 30.0
#: The continuation's step (deg) and its halvings where Newton fails.
FLEXION_STEP = 0.5
MAX_HALVINGS = 10


def ligament_columns(model: KneeModel) -> list[str]:
    """The columns after :data:`COLUMNS`: each ligament's force (N), then each one's strain."""
    return [f"force_{m}" for m in model.ligaments] + [f"strain_{m}" for m in model.ligaments]


#: The per-point columns of the CSV (then :func:`ligament_columns`).
COLUMNS = ("flexion_deg", "quadriceps_force", "tendon_force", "ratio", "tendon_angle_deg", "moment_arm_mm",
           "pf_contact_force", "pf_ratio", "pf_contact_x", "pf_contact_y", "trochlea_abscissa", "patella_abscissa",
           "patellar_flexion_deg", "xp", "yp", "beta", "tf_contact_force", "tf_contact_x", "tf_contact_y",
           "holding_moment", "tendon_moment", "ligament_moment", "tendon_length", "x0", "y0", "xc", "xc_tibia",
           "residual")


@dataclass(frozen=True)
class ExtensionPoint:
    """One equilibrium; ``values`` holds :data:`COLUMNS`."""

    flexion_deg: float
    z: np.ndarray
    residual: float
    values: dict[str, float]


@dataclass
class ExtensionResult:
    """The curve in increasing flexion, where it stopped at either end, and what it was solved with."""

    model: KneeModel
    params: Parameters
    geometry: PatellaGeometry
    quadriceps_force: float
    points: list[ExtensionPoint]
    stops: list[StaticError] = field(default_factory=list)
    lower: float = 0.0
    upper: float = 0.0

    @property
    def complete(self) -> bool:
        return bool(self.points) and not self.stops

    def column(self, name: str) -> np.ndarray:
        return np.array([pt.values[name] for pt in self.points])

    @property
    def warnings(self) -> list[str]:
        """Ligament strains beyond :data:`~kneedae.clinical.static.STRAIN_LIMIT` along the curve
        (:func:`~kneedae.clinical.static.overstrained`)."""
        ligaments = self.model.ligaments
        return overstrained(ligaments, [
            (pt.flexion_deg, f"under a quadriceps force of {self.quadriceps_force:g} N",
             {m: (pt.values[f"strain_{m}"], pt.values[f"force_{m}"]) for m in ligaments}) for pt in self.points])

    def __repr__(self) -> str:  # not the model, the set and every point's arrays
        span = flexion_span([pt.flexion_deg for pt in self.points])
        stops = f", stopped: {len(self.stops)}" if self.stops else ""
        return (f"ExtensionResult({'complete' if self.complete else 'incomplete'}, quadriceps "
                f"{self.quadriceps_force:g} N, tendon {self.geometry.tendon_law}, {span}{stops})")


class ExtensionModel:
    """The extension problem of one built knee model, one parameter set and one patellofemoral geometry."""

    def __init__(self, model: KneeModel, params: Parameters, geometry: PatellaGeometry = LENHART2015):
        model.check(params)
        self.model, self.params, self.geometry = model, params, geometry
        self.static = StaticModel(model, params)
        self.p, self.l = self.static.p, self.static.l
        self.g = geometry.vector()
        self.parts = parts(geometry)
        self.domains = np.r_[geometry.trochlea.domain, geometry.patella.domain]
        self.f = model.artifact(("patellofemoral-extension", geometry.structure()),
                                lambda: _build(model, self.parts))

    def par(self, flexion_deg: float, fq: float) -> np.ndarray:
        return np.r_[math.pi - math.radians(flexion_deg), fq, self.p, self.l, self.g]

    def solve(self, flexion_deg: float, fq: float, guess: np.ndarray) -> tuple[np.ndarray, float]:
        par = self.par(flexion_deg, fq)
        z = np.array(self.f.solve(guess, par)).ravel()
        return z, float(np.max(np.abs(np.array(self.f.rows(z, par)))))

    def event(self, z: np.ndarray, flexion_deg: float) -> tuple[str, str] | None:
        """(cause, detail) of the first indicator (the model's, then the parts') that is not positive, or None."""
        found = self.static.event(self.static.indicators(z[:5], flexion_deg))
        if found is not None:
            return found
        g = np.array(self.parts.indicators(z[6:9], z[9:11], z[11], z[12], self.g, self.domains)).ravel()
        for value, (cause, detail) in zip(g, INDICATORS):
            if not value > 0:
                return cause, detail
        return None

    # --- the start --------------------------------------------------------------------------

    def start(self, flexion_deg: float, fq: float) -> ExtensionPoint:
        """The equilibrium at ``flexion_deg``: the tibia's unloaded one (the passive path from where it rests), the
        patella placed on it by a scan of starting guesses, then all thirteen unknowns together."""
        rest = self.static.rest()
        steps = max(1, math.ceil(abs(flexion_deg - rest.flexion_deg) / FLEXION_STEP))
        path = self.static.passive_path([float(x) for x in np.linspace(rest.flexion_deg, flexion_deg, steps + 1)[1:]],
                                        rest)
        if path.stop is not None:
            raise path.stop
        tibia = path.points[-1] if path.points else rest
        patella = self._place_patella(tibia.q, fq)
        if patella is None:
            inextensible = self.geometry.tendon_law == "inextensible"
            reach = self.parts.tendon_reach(tibia.q, self.g, self.domains)
            if tendon_out_of_reach(self.geometry.tendon_length, reach, inextensible):
                raise ParameterError("patella.tendon_length", self.geometry.tendon_length,
                                     tendon_reach_reason(reach, f"flexion {flexion_deg:g} deg", inextensible))
            raise StaticError("flexion", flexion_deg, "no-equilibrium",
                              "no patellar equilibrium found on the trochlea from the scanned starting guesses")
        guess = np.r_[tibia.q[:2], tibia.s, tibia.N, tibia.moment, patella]
        z, residual = self.solve(flexion_deg, fq, guess)
        if not (residual <= RESIDUAL_TOLERANCE and np.all(np.isfinite(z))):
            raise StaticError("flexion", flexion_deg, "no-equilibrium",
                              "no equilibrium of the tibia and the patella together at the start flexion")
        found = self.event(z, flexion_deg)
        if found is not None:
            raise StaticError("flexion", flexion_deg, *found)
        return self.point(flexion_deg, fq, z, residual)

    def _place_patella(self, q: np.ndarray, fq: float) -> np.ndarray | None:
        """The patella's unknowns (xp, yp, beta, ut, up, Np, Ft) in equilibrium on the tibia at pose ``q``."""
        theta = math.pi - q[2]
        lo_t, hi_t = self.geometry.trochlea.domain
        for ut in np.linspace(lo_t, hi_t, 9)[1:-1]:
            for factor in (0.7, 0.5, 0.9, 0.3, 1.1):
                beta = -factor * theta
                rt = np.array(self.parts.trochlea_geometry(ut, self.g)[0]).ravel()
                rpc = np.array(self.parts.patella_geometry(np.r_[0.0, 0.0, beta], 0.0, self.g)[0]).ravel()
                w0 = np.r_[rt - rpc, beta, ut, 0.0, fq, fq]
                par = np.r_[q, fq, self.g]
                w = np.array(self.f.patella_solve(w0, par)).ravel()
                residual = float(np.max(np.abs(np.array(self.f.patella_rows(w, par)))))
                if not (residual <= RESIDUAL_TOLERANCE and np.all(np.isfinite(w))):
                    continue
                ind = np.array(self.parts.indicators(w[0:3], w[3:5], w[5], w[6], self.g, self.domains)).ravel()
                if np.all(ind > 0):
                    return w
        return None

    # --- the curve ---------------------------------------------------------------------------

    def march(self, start: ExtensionPoint, targets: Sequence[float], fq: float) -> tuple[list[ExtensionPoint],
                                                                                         StaticError | None]:
        """Points at ``targets`` (monotonic from ``start``), each from the last; an event or a failed step ends it."""
        out: list[ExtensionPoint] = []
        last, prev = start, None
        for target in targets:
            pending = [float(target)]
            while pending:
                x = pending[-1]
                guess = last.z.copy()
                if prev is not None and prev.flexion_deg != last.flexion_deg:
                    guess = guess + (last.z - prev.z) / (last.flexion_deg - prev.flexion_deg) * (x - last.flexion_deg)
                z, residual = self.solve(x, fq, guess)
                ok = residual <= RESIDUAL_TOLERANCE and np.all(np.isfinite(z))
                found = self.event(z, x) if ok else None
                if not ok or found is not None:
                    if len(pending) > MAX_HALVINGS:
                        cause, detail = found if found is not None else (
                            "no-equilibrium", f"Newton found no equilibrium within {RESIDUAL_TOLERANCE:g}")
                        return out, StaticError("flexion", x, cause, detail)
                    pending.append(0.5 * (last.flexion_deg + x))
                    continue
                prev, last = last, self.point(x, fq, z, residual)
                pending.pop()
            out.append(last)
        return out, None

    def point(self, flexion_deg: float, fq: float, z: np.ndarray, residual: float) -> ExtensionPoint:
        par = self.par(flexion_deg, fq)
        v = np.array(self.f.report(z, par)).ravel()
        values = dict(zip(COLUMNS, [float(x) for x in (flexion_deg, fq, *v, residual)]))
        values.update(zip(ligament_columns(self.model), (float(x) for x in np.array(self.f.ligaments(z, par)).ravel())))
        return ExtensionPoint(flexion_deg, z, residual, values)


def _build(model: KneeModel, pf: PatellofemoralParts) -> _Functions:
    n_p, n_l, n_g = len(model.parameter_keys), len(model.ligaments), len(pf.keys)  # noqa: F841
    z = ca.SX.sym("z", 13)
    alpha, fq = ca.SX.sym("alpha"), ca.SX.sym("Fq")
    p, l, g = ca.SX.sym("p", n_p), ca.SX.sym("l", n_l), ca.SX.sym("g", n_g)  # noqa: E741
    q, s, N, M = ca.vertcat(z[0], z[1], alpha), z[2:4], z[4], z[5]
    qp, sp, Np, Ft = z[6:9], z[9:11], z[11], z[12]
    zero3 = ca.DM.zeros(3)
    Q = model.generalized_force(q, zero3, s, N, REST_TIME, p, l)
    tub, f_tib, m_tib = pf.tendon_on_tibia(q, qp, Ft, g)
    rows = ca.vertcat(
        model.constraints(q, s, p), model.force_law(q, zero3, s, N, p),
        Q[0] + f_tib[0], Q[1] + f_tib[1], Q[2] + m_tib + M,
        pf.constraints(qp, sp, g), pf.tendon_row(q, qp, Ft, g), pf.patella_balance(q, qp, sp, Np, Ft, fq, g),
    )
    par = ca.vertcat(alpha, fq, p, l, g)
    opts = {"error_on_fail": False, "abstol": 1e-11, "abstolStep": 1e-15, "max_iter": 40,
            "show_eval_warnings": False}
    f_rows = ca.Function("extension_rows", [z, par], [rows], ["z", "par"], ["r"])

    # The patella alone on a given tibia (the start's first step).
    w, qt = ca.SX.sym("w", 7), ca.SX.sym("q", 3)
    prow = ca.vertcat(pf.constraints(w[0:3], w[3:5], g), pf.tendon_row(qt, w[0:3], w[6], g),
                      pf.patella_balance(qt, w[0:3], w[3:5], w[5], w[6], fq, g))
    f_prow = ca.Function("patella_rows", [w, ca.vertcat(qt, fq, g)], [prow], ["w", "par"], ["r"])

    # The reported quantities (COLUMNS between the first two and the residual).
    _, _, length = pf.tendon(q, qp, g)
    femoral_point = model.contact_geometry(q, s, p)[0]
    angle, arm = pf.tendon_measures(q, qp, femoral_point, g)
    rt = pf.trochlea_geometry(sp[0], g)[0]
    tib_ins, fem_ins = model.insertions(q, p)
    lig_moment = 0
    outputs = model.outputs(q, s, N, zero3, REST_TIME, p, l)
    for i, name in enumerate(model.ligaments):  # the ligaments' moment about the tibiofemoral contact point
        d = fem_ins[:, i] - tib_ins[:, i]
        force = outputs[model.output_names.index(f"force_{name}")]
        lig_moment = lig_moment + _cross2(tib_ins[:, i] - femoral_point, force * d / ca.norm_2(d))
    report = ca.vertcat(
        Ft, Ft / fq, angle, 1000 * arm, Np, Np / fq, rt[0], rt[1], sp[0], sp[1], -qp[2] * 180 / ca.pi,
        qp[0], qp[1], qp[2], N, femoral_point[0], femoral_point[1], M, Ft * arm, lig_moment, length,
        z[0], z[1], z[2], z[3],
    )
    return _Functions(
        rows=f_rows, solve=ca.rootfinder("extension_solve", "newton", f_rows, opts),
        patella_rows=f_prow, patella_solve=ca.rootfinder("patella_solve", "newton", f_prow, opts),
        report=ca.Function("extension_report", [z, par], [report], ["z", "par"], ["values"]),
        ligaments=ca.Function("extension_ligaments", [z, par], [ca.vertcat(
            *(outputs[model.output_names.index(f"force_{m}")] for m in model.ligaments),
            *(outputs[model.output_names.index(f"strain_{m}")] for m in model.ligaments))], ["z", "par"], ["values"]),
    )


def _cross2(r: Any, f: Any) -> Any:
    return r[0] * f[1] - r[1] * f[0]


@dataclass(frozen=True)
class _Functions:
    rows: ca.Function
    solve: ca.Function
    patella_rows: ca.Function
    patella_solve: ca.Function
    report: ca.Function
    #: Each ligament's force (N), then its strain, at a point (the columns :func:`ligament_columns`).
    ligaments: ca.Function


def left_out_of_extension(params: Parameters, quadriceps_force: float) -> list[str]:
    """What of ``params`` the quasi-static extension leaves out, one phrase each: a compliant patellofemoral contact
    (the extension's is rigid), each ligament with an end on the patella, and a muscle's tone on the patella where it
    is not ``quadriceps_force`` (the extension's quadriceps pulls with that force)."""
    from ..clinical.static import ligaments_on_patella

    if not params.has_patella:
        return []
    out = []
    if params["patella.contact_law"] != "rigid":
        out.append(f"patella.contact_law = {params['patella.contact_law']!r} (the extension's patellofemoral contact "
                   "is rigid)")
    out += [f"ligaments.{m} (a ligament on the patella)" for m in ligaments_on_patella(params)]
    on_patella = [m for m in params.muscle_names if params[f"muscles.{m}.body"] == "patella"]
    if on_patella and params[f"muscles.{on_patella[0]}.tone"] != quadriceps_force:
        m = on_patella[0]
        out.append(f"muscles.{m}.tone = {params[f'muscles.{m}.tone']:g} N (the quadriceps pulls with "
                   f"{quadriceps_force:g} N)")
    out += [f"muscles.{m} (a second muscle on the patella: the extension's quadriceps is muscles.{on_patella[0]})"
            for m in on_patella[1:]]
    out += [f"{key} (a contraction, a function of time)" for m in params.muscle_names if m not in on_patella[1:]
            for key in [contraction(params, m)] if key is not None]
    return out



def extension_curve(params: Parameters | None = None, geometry: PatellaGeometry | None = None,
                    quadriceps_force: float = 100.0, lower: float = 0.0, upper: float = 90.0, step: float = 1.0,
                    start: float = START_FLEXION, model: KneeModel | None = None) -> ExtensionResult:
    """Quasi-static extension curves: at every ``step`` deg from ``lower``, and at ``upper`` (solved every
    :data:`FLEXION_STEP`), the equilibrium of the tibia and the patella under the quadriceps force, continued from
    ``start`` up and down; each end stops where the model stops holding (the error names the flexion and why).

    ``geometry`` defaults to the set's ``[patella]`` table (:func:`~kneedae.patella.geometry.from_parameters`) when it
    has one, else :data:`~kneedae.patella.geometry.LENHART2015`. The tibia is the set's two-body part
    (:func:`~kneedae.clinical.static.tibiofemoral`: the patella's table and the muscles on it are this problem's own
    unknowns and force); ``model``, when given, is used when it is that part's."""
    from ..api import get_model, load_parameters
    from ..clinical.static import tibiofemoral
    from .geometry import from_parameters

    if not (math.isfinite(quadriceps_force) and quadriceps_force > 0):
        raise ParameterError("quadriceps force", quadriceps_force, "expected a positive finite force (N)")
    lower, upper, step = check_range(lower, upper, step)
    start = check_flexion("start flexion", start)
    if not lower <= start <= upper:
        start = min(max(start, lower), upper)
    params = load_parameters() if params is None else params
    if geometry is None:
        geometry = from_parameters(params) if params.has_patella else LENHART2015
    part = tibiofemoral(params)
    model = get_model(part) if model is None or part is not params else model
    ext = ExtensionModel(model, part, geometry)
    first = ext.start(start, quadriceps_force)
    grid = flexion_grid(lower, upper, step)
    keep = {round(float(x), 9) for x in grid}
    points, stops = [], []
    for targets in ([float(x) for x in grid[::-1] if x < start], [float(x) for x in grid if x > start]):
        if not targets:
            continue
        fine, last = [], start
        for t in targets:
            n = max(1, math.ceil(abs(t - last) / FLEXION_STEP))
            fine += [float(x) for x in np.linspace(last, t, n + 1)[1:]]
            last = t
        solved, stop = ext.march(first, fine, quadriceps_force)
        points += [pt for pt in solved if round(pt.flexion_deg, 9) in keep]
        if stop is not None:
            stops.append(stop)
    if round(start, 9) in keep:
        points.append(first)
    points.sort(key=lambda pt: pt.flexion_deg)
    return ExtensionResult(model, params, geometry, float(quadriceps_force), points, stops, float(lower), float(upper))
