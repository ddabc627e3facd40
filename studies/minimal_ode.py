"""The knee model of docs/model.md restated in plain numpy, independently of kneedae, to check it.

This module deliberately does not import ``kneedae.model`` nor any kneedae solver: it writes the
equations of docs/model.md again, by hand and in another formulation, so that agreement with kneedae
checks the model's code and not only its solvers. Only the numbers are taken from a
:class:`kneedae.Parameters` set (a validated dictionary).

Two uses:

- :class:`Knee` gives the forces, the constraints and the masses at any pose (docs/model.md#contact-constraints
  to docs/model.md#inertia-from-body-mass): the benchmark's baseline (a) solves Newmark's equations with them by
  ``scipy.optimize.fsolve`` the way a user without kneedae would.
- :meth:`Knee.solve` integrates the model in the minimal coordinates ``u = (xc, xc')``
  (baseline (b), and the test suite's independent check). The common tangent gives
  ``alpha = pi + atan f1'(xc) - atan f2'(xc')`` and the coincidence of the contact points gives
  ``r0 = (xc, f1(xc)) - T(alpha) (xc', f2(xc'))``, so the pose is ``q = Phi(u)`` and
  ``q'' = J(u) u'' + c(u, u')`` with ``J = dPhi/du``, all by hand-derived derivatives. The three
  equations of motion ``diag(M, M, I) q'' = Q_applied + N Q_contact`` (the contact force per unit N,
  normal plus the smoothed friction ``-mu tanh(v_s / v_eps)`` along the tangent) are then three
  linear equations in ``(u'', N)``: an explicit ODE in four states for ``scipy.integrate.solve_ivp``,
  with N recovered at every output time. The run is integrated to the end of the pulse and
  restarted there (its kink).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import polynomial as P


def _rotation(alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """T(alpha) and dT/dalpha."""
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[c, -s], [s, c]]), np.array([[-s, -c], [c, -s]])


def _cross(r: np.ndarray, f: np.ndarray) -> float:
    return float(r[0] * f[1] - r[1] * f[0])


class Knee:
    """The knee of docs/model.md for one parameter set, in numpy.

    Parameters
    ----------
    params : kneedae.Parameters
        Read for its numbers only.
    """

    def __init__(self, params):
        self.f1 = [np.array(params["femur.profile"], float)]
        self.f2 = [np.array(params["tibia.profile"], float)]
        for _ in range(3):  # the first three derivatives of each profile
            self.f1.append(P.polyder(self.f1[-1]))
            self.f2.append(P.polyder(self.f2[-1]))
        self.ligaments = params.ligament_names
        table = params["ligaments"]
        self.K = np.array([table[m]["stiffness"] for m in self.ligaments])
        self.tibia_pt = np.array([table[m]["tibia"] for m in self.ligaments])
        self.femur_pt = np.array([table[m]["femur"] for m in self.ligaments])
        self.mass = params["body.leg_mass_fraction"] * params["body.mass"]
        self.inertia = self.mass * (params["body.gyration_ratio"] * params["body.tibia_length"]) ** 2
        self.M = np.array([self.mass, self.mass, self.inertia])
        direction = np.array(params["load.direction"], float)
        self.direction = direction / np.linalg.norm(direction)
        self.peak, self.duration = params["load.peak"], params["load.duration"]
        self.moment, self.shape = params["load.moment"], params["load.shape"]
        if self.shape == "engin":  # the load is given by its maximum: locate the maximum of the shape
            from scipy.optimize import minimize_scalar  # imported where used, not by the tests' collection

            best = minimize_scalar(lambda x: -math.exp(-4.73 * x * x) * math.sin(math.pi * x), bounds=(0, 1),
                                   method="bounded", options={"xatol": 1e-12})
            self.engin_peak = -best.fun
        self.mu, self.v_eps = params["friction.mu"], params["friction.slip_velocity"]
        self.gravity = np.array(params["gravity.vector"], float)
        self.theta0 = math.radians(params["initial.flexion_deg"])
        self.xcp0 = params["initial.tibia_contact"]
        self.t_end = params["simulation.t_end"]
        self.dt = params["simulation.dt"]
        q0, _ = self.initial_pose()
        lengths = self.ligament_lengths(q0)
        eps0 = params["ligaments.initial_strain"]
        self.l_ref = np.array([table[m].get("reference_length", length / (1 + eps0))
                               for m, length in zip(self.ligaments, lengths)])

    # --- docs/model.md#articular-profiles to docs/model.md#forces-on-the-tibia, at a pose ---------

    def load(self, t: float) -> float:
        """Magnitude of the external force (N) at time t."""
        tau = t / self.duration
        if not 0 <= tau <= 1:
            return 0.0
        if self.shape == "engin":
            return self.peak * math.exp(-4.73 * tau * tau) * math.sin(math.pi * tau) / self.engin_peak
        if self.shape == "half-sine":
            return self.peak * math.sin(math.pi * tau)
        return self.peak

    def initial_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(x0, y0, alpha) and (xc, xc') at t = 0: flexion theta0, tibial contact xc'0."""
        alpha = math.pi - self.theta0
        slope = math.tan(math.atan(P.polyval(self.xcp0, self.f2[1])) - self.theta0)
        poly = self.f1[1].copy()
        poly[0] -= slope
        roots = [r.real for r in P.polyroots(poly) if abs(r.imag) < 1e-12]
        xc = min(roots, key=abs)
        T, _ = _rotation(alpha)
        r0 = np.array([xc, P.polyval(xc, self.f1[0])]) - T @ np.array([self.xcp0, P.polyval(self.xcp0, self.f2[0])])
        return np.array([r0[0], r0[1], alpha]), np.array([xc, self.xcp0])

    def constraints(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Coincident contact points (2) and common tangent (1)."""
        T, _ = _rotation(q[2])
        xc, xcp = s
        gap = np.array([xc, P.polyval(xc, self.f1[0])]) - q[:2] - T @ np.array([xcp, P.polyval(xcp, self.f2[0])])
        d1, d2 = P.polyval(xc, self.f1[1]), P.polyval(xcp, self.f2[1])
        tangent = math.sin(q[2]) * (1 + d1 * d2) - math.cos(q[2]) * (d1 - d2)
        return np.array([gap[0], gap[1], tangent])

    def ligament_lengths(self, q: np.ndarray) -> np.ndarray:
        T, _ = _rotation(q[2])
        d = self.femur_pt - q[:2] - self.tibia_pt @ T.T
        return np.hypot(d[:, 0], d[:, 1])

    def _ligament(self, q: np.ndarray, m: int) -> tuple[float, np.ndarray, np.ndarray]:
        """Length, tension vector (on the tibia, towards the femur) and lever arm of ligament m."""
        T, _ = _rotation(q[2])
        arm = T @ self.tibia_pt[m]
        d = self.femur_pt[m] - q[:2] - arm
        length = float(np.hypot(d[0], d[1]))
        stretch = max(length - self.l_ref[m], 0.0)
        return length, self.K[m] * stretch**2 * d / length, arm

    def ligament_forces(self, q: np.ndarray) -> np.ndarray:
        return np.array([np.linalg.norm(self._ligament(q, m)[1]) for m in range(len(self.ligaments))])

    def _applied(self, q: np.ndarray, t: float) -> np.ndarray:
        """Generalised force of the ligaments, the load and gravity (x, y, moment about the centre)."""
        force = self.load(t) * self.direction + self.mass * self.gravity
        moment = self.moment * (self.load(t) / self.peak if self.peak else 0.0)
        for m in range(len(self.ligaments)):
            _, f, arm = self._ligament(q, m)
            force = force + f
            moment += _cross(arm, f)
        return np.array([force[0], force[1], moment])

    def _contact_per_newton(self, q: np.ndarray, v: np.ndarray, xc: float) -> tuple[np.ndarray, float, float]:
        """Generalised contact force per unit N (normal and friction), the slip velocity, and the
        friction coefficient times direction (-mu tanh(v_s / v_eps))."""
        d1 = P.polyval(xc, self.f1[1])
        root = math.hypot(1.0, d1)
        normal, tangent = np.array([-d1, 1.0]) / root, np.array([1.0, d1]) / root
        arm = np.array([xc, P.polyval(xc, self.f1[0])]) - q[:2]
        slip = float(tangent @ (v[:2] + v[2] * np.array([-arm[1], arm[0]])))
        phi = -self.mu * math.tanh(slip / self.v_eps)
        f = normal + phi * tangent
        return np.array([f[0], f[1], _cross(arm, f)]), slip, phi

    def generalized_force(self, q: np.ndarray, v: np.ndarray, s: np.ndarray, N: float, t: float) -> np.ndarray:
        """All forces on the tibia as (sum x, sum y, moment about the centre of mass)."""
        per_n, _, _ = self._contact_per_newton(q, v, s[0])
        return self._applied(q, t) + N * per_n

    # --- minimal coordinates ------------------------------------------------------------------

    def pose(self, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q = Phi(u), q' = J w, and J and c such that q'' = J u'' + c."""
        xc, xcp = u
        g1 = [P.polyval(xc, c) for c in self.f1]  # f1, f1', f1'', f1'''
        g2 = [P.polyval(xcp, c) for c in self.f2]
        alpha = math.pi + math.atan(g1[1]) - math.atan(g2[1])
        a1 = g1[2] / (1 + g1[1] ** 2)
        a2 = -g2[2] / (1 + g2[1] ** 2)
        a11 = g1[3] / (1 + g1[1] ** 2) - 2 * g1[1] * g1[2] ** 2 / (1 + g1[1] ** 2) ** 2
        a22 = -(g2[3] / (1 + g2[1] ** 2) - 2 * g2[1] * g2[2] ** 2 / (1 + g2[1] ** 2) ** 2)
        T, dT = _rotation(alpha)
        R1, R1p, R1pp = np.array([xc, g1[0]]), np.array([1.0, g1[1]]), np.array([0.0, g1[2]])
        R2, R2p, R2pp = np.array([xcp, g2[0]]), np.array([1.0, g2[1]]), np.array([0.0, g2[2]])
        r0 = R1 - T @ R2
        J = np.zeros((3, 2))
        J[:2, 0] = R1p - dT @ R2 * a1
        J[:2, 1] = -T @ R2p - dT @ R2 * a2
        J[2] = a1, a2
        alpha_dot = a1 * w[0] + a2 * w[1]
        c_alpha = a11 * w[0] ** 2 + a22 * w[1] ** 2
        c_r = (R1pp * w[0] ** 2 + T @ R2 * alpha_dot**2 - 2 * dT @ R2p * alpha_dot * w[1]
               - T @ R2pp * w[1] ** 2 - dT @ R2 * c_alpha)
        return np.array([r0[0], r0[1], alpha]), J @ w, J, np.append(c_r, c_alpha)

    def accelerations(self, t: float, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
        """u'' and N from the three equations of motion."""
        q, v, J, c = self.pose(u, w)
        per_n, _, _ = self._contact_per_newton(q, v, u[0])
        A = np.column_stack([self.M[:, None] * J, -per_n])
        sol = np.linalg.solve(A, self._applied(q, t) - self.M * c)
        return sol[:2], float(sol[2])

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        b, _ = self.accelerations(t, y[:2], y[2:])
        return np.concatenate([y[2:], b])

    def solve(self, method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-12,
              t_eval: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Integrate with ``scipy.integrate.solve_ivp``; restart at the end of the pulse.

        Returns the output times ``t`` (default: the Newmark grid of ``simulation.dt``) and, there,
        ``flexion_deg``, ``contact_force``, ``force_<ligament>``, ``xc``, ``xc_tibia`` and ``nfev``.
        """
        if t_eval is None:
            n = int(math.ceil(self.t_end / self.dt - 1e-9))
            t_eval = np.arange(n + 1) * self.dt
            t_eval[-1] = self.t_end
        from scipy.integrate import solve_ivp

        _, s0 = self.initial_pose()
        y = np.array([s0[0], s0[1], 0.0, 0.0])
        breaks = [0.0] + ([self.duration] if 0 < self.duration < self.t_end else []) + [float(t_eval[-1])]
        ts, ys, nfev = [], [], 0
        for k, (a, b) in enumerate(zip(breaks[:-1], breaks[1:])):
            last = k == len(breaks) - 2
            inside = t_eval[(t_eval >= a) & ((t_eval <= b) if last else (t_eval < b))]
            times = inside if inside.size and inside[-1] == b else np.append(inside, b)
            result = solve_ivp(self.rhs, (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=times)
            if not result.success:
                raise RuntimeError(f"solve_ivp ({method}) failed at t = {result.t[-1]:.6g}: {result.message}")
            ts.append(result.t[:inside.size])
            ys.append(result.y[:, :inside.size])
            nfev += result.nfev
            y = result.y[:, -1]  # at b: the restart
        t = np.concatenate(ts)
        Y = np.hstack(ys)
        out: dict[str, np.ndarray] = {"t": t, "xc": Y[0], "xc_tibia": Y[1]}
        flexion, contact, forces = [], [], []
        for i, ti in enumerate(t):
            q, _, _, _ = self.pose(Y[:2, i], Y[2:, i])
            _, N = self.accelerations(ti, Y[:2, i], Y[2:, i])
            flexion.append(math.degrees(math.pi - q[2]))
            contact.append(N)
            forces.append(self.ligament_forces(q))
        out["flexion_deg"] = np.array(flexion)
        out["contact_force"] = np.array(contact)
        for m, name in enumerate(self.ligaments):
            out[f"force_{name}"] = np.array(forces)[:, m]
        out["nfev"] = np.array(nfev)
        return out


def main(argv: list[str] | None = None) -> int:
    """``python studies/minimal_ode.py``: integrate the paper preset in minimal coordinates and print its peaks."""
    import argparse

    import kneedae as kd

    parser = argparse.ArgumentParser(allow_abbrev=False, prog="python studies/minimal_ode.py",
                                     description="Integrate the model restated in numpy (minimal coordinates, "
                                                 "scipy's solve_ivp) on the paper preset, or on --set overrides, "
                                                 "and print the peak forces and the minimum flexion. Writes nothing.")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
                        help="override one parameter by its dotted key (repeatable)")
    parser.add_argument("--method", default="DOP853", help="solve_ivp method (default DOP853)")
    parser.add_argument("--rtol", type=float, default=1e-10, help="relative tolerance (default 1e-10)")
    args = parser.parse_args(argv)
    knee = Knee(kd.load_parameters(overrides=args.overrides))
    out = knee.solve(args.method, rtol=args.rtol, atol=args.rtol * 1e-2)
    for name in ["contact_force"] + [f"force_{m}" for m in knee.ligaments]:
        i = int(np.argmax(out[name]))
        print(f"peak {name} {out[name][i]:.2f} N at t = {out['t'][i]:.4f} s")
    i = int(np.argmin(out["flexion_deg"]))
    print(f"minimum flexion {out['flexion_deg'][i]:.3f} deg at t = {out['t'][i]:.4f} s "
          f"({int(out['nfev'])} evaluations)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
