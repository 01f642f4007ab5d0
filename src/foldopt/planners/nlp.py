"""The optimiser's NLP (:mod:`foldopt.planners.optimize` has the formulation): variables,
the model at the stop, residuals and IPOPT solvers, built once per structure and cached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from ..problem import Problem

#: Built NLPs by structure (a few hundred ms to build each), oldest dropped first.
_NLP_CACHE: dict[tuple, NLP] = {}
#: Stage 1 with the exact Hessian (Gauss-Newton is used for stage 2 only).
GN_LINES = False


def clear_cache() -> None:
    """Forget every built NLP (they are cached by structure; see :func:`plan_optimize`)."""
    _NLP_CACHE.clear()


@dataclass
class NLP:
    """A built NLP for one (problem, T): solver, sizes and index layout."""

    lines: ca.Function  # stage 1: teacher-forced line residuals, raw points ahead; p = target
    polish: ca.Function  # stage 2: the model's profile error itself; p = (target, x_ref, sqrt rho)
    profile_error: ca.Function  # (x, target) -> per-coordinate profile error (mm)
    dynamics_error: ca.Function  # x -> double-integrator residuals (m, m/s)
    ahead_values: ca.Function  # (x, target) -> each raw point's advance along its ray (links)
    n_dyn: int
    n_ahead: int
    K: int
    J: int
    T: float
    joints: list  # robot joint index of each NLP joint (both hands alike: 0, 1)
    vnom: np.ndarray  # speed scaling of the V variables, (J,)
    anom: np.ndarray  # acceleration scaling of the A variables, (J,)

    def unpack(self, x: np.ndarray):
        """Solution vector -> Q (K, J), V (K, J), A (K - 1, J) in joint units."""
        K, J = self.K, self.J
        x = np.asarray(x).ravel()
        Q = x[: J * K].reshape(K, J)
        V = x[J * K : 2 * J * K].reshape(K, J) * self.vnom
        A = x[2 * J * K :].reshape(K - 1, J) * self.anom
        return Q, V, A

    def pack(self, Q, V, A) -> np.ndarray:
        """Q, V, A in joint units -> solution vector."""
        return np.r_[Q.ravel(), (V / self.vnom).ravel(), (A / self.anom).ravel()]


def hand_joints(problem: Problem) -> tuple[int, list[int]]:
    """NLP joints: 2 (slider, wrist) with both hands alike, 4 with ``hands = "separate"``."""
    separate = problem.solver.hands == "separate"
    return (4, [0, 1, 2, 3]) if separate else (2, [0, 1])


def _cache_key(problem: Problem, T: float) -> tuple:
    """Everything a built NLP depends on. The target and the bounds' values are run-time
    inputs, so a re-solve after a change of target (or of the limits' values) reuses it."""
    sv, robot, cloth = problem.solver, problem.robot, problem.cloth
    J, _ = hand_joints(problem)
    return (
        robot.source,
        robot.hand_spacing_m,
        tuple(robot.limits.velocity),
        tuple(robot.limits.acceleration),
        cloth.rows,
        cloth.link_m,
        cloth.lam_s_per_m,
        cloth.sag,
        round(T, 12),
        sv.knots,
        J,
        sv.smoothness,
        sv.eps_m,
        sv.tol,
        sv.max_iter,
        sv.verbose,
    )


@dataclass
class _Variables:
    """The NLP's decision variables on ``K`` knots: positions ``Q``, speeds ``V`` and
    accelerations ``A`` (the last two scaled by the nominal limits, so of order 1)."""

    Q: ca.SX  # (J, K) joint units
    Vs: ca.SX  # (J, K) scaled
    As: ca.SX  # (J, K - 1) scaled
    V: ca.SX  # (J, K) joint units
    A: ca.SX  # (J, K - 1) joint units
    h: float  # knot spacing (s)
    vnom: np.ndarray
    anom: np.ndarray

    @property
    def x(self) -> ca.SX:
        """The solution vector, knot-major, as :meth:`NLP.unpack` reads it."""
        return ca.vertcat(ca.vec(self.Q), ca.vec(self.Vs), ca.vec(self.As))

    def joints_at(self, t: float) -> ca.SX:
        """Joint values at time ``t`` (s): exactly quadratic between knots."""
        K = self.Q.shape[1]
        if t <= 0:
            return self.Q[:, 0]
        k = min(int(t / self.h), K - 2)
        tau = t - k * self.h
        return self.Q[:, k] + self.V[:, k] * tau + 0.5 * self.A[:, k] * tau**2

    def dynamics(self) -> ca.SX:
        """Exact double-integrator residuals between knots (m, m/s; rad, rad/s)."""
        Q, V, A, h = self.Q, self.V, self.A, self.h
        return ca.vertcat(
            ca.vec(Q[:, 1:] - Q[:, :-1] - h * V[:, :-1] - 0.5 * h * h * A),
            ca.vec(V[:, 1:] - V[:, :-1] - h * A),
        )


def _variables(problem: Problem, T: float, joints: list[int]) -> _Variables:
    K, J = problem.solver.knots, len(joints)
    vnom = problem.robot.limits.velocity[joints]
    anom = problem.robot.limits.acceleration[joints]
    Q = ca.SX.sym("Q", J, K)
    Vs = ca.SX.sym("V", J, K)
    As = ca.SX.sym("A", J, K - 1)
    V = Vs * ca.repmat(ca.DM(vnom), 1, K)
    A = As * ca.repmat(ca.DM(anom), 1, K - 1)
    return _Variables(Q, Vs, As, V, A, T / (K - 1), vnom, anom)


def _raw_hand_columns(problem: Problem, var: _Variables, T: float) -> dict[int, ca.SX]:
    """The raw points (3, N) of each optimised hand's column at the stop, through the robot's
    symbolic kinematics and the model's own Eq. 3 (:meth:`~foldopt.cloth.ClothModel.raw_point`).
    """
    cloth, fk = problem.cloth, problem.robot.fk_function
    J = var.Q.shape[0]

    def grasp(q):
        return fk(ca.vertcat(q, q) if J == 2 else q)  # (3, 2): both hands

    hands = (0,) if J == 2 else (0, 1)
    columns = {0: 0, 1: cloth.cols - 1}
    return {
        k: ca.horzcat(
            *[
                cloth.raw_point(lambda tau, k=k: grasp(var.joints_at(tau))[:, k], T, i, columns[k])
                for i in range(cloth.rows)
            ]
        )
        for k in hands
    }


def _residuals(problem: Problem, raw: dict[int, ca.SX], target: ca.SX, var: _Variables):
    """Least-squares residuals (mm) of both stages and the raw-points-ahead constraints."""
    sv, link = problem.solver, problem.cloth.link_m
    column = replace(problem.cloth, eps_m=sv.eps_m).column_correction_function()
    smooth = math.sqrt(sv.smoothness) * ca.vec(var.As[:, 1:] - var.As[:, :-1])
    profile_res, line_res, ahead = [], [], []
    for R in raw.values():
        c = column(R)
        profile_res.append(1e3 * ca.vec(ca.vertcat(c[0, :], c[2, :]) - target))  # mm
        # teacher-forced residuals: raw point i on the target's link line i (module docstring)
        line_res.append(1e3 * (R[[0, 2], 0] - target[:, 0]))
        for i in range(1, R.shape[1]):
            u = target[:, i] - target[:, i - 1]
            u = u / ca.sqrt(ca.sumsqr(u) + 1e-18)  # guarded: targets moved into reach may meet
            w = R[[0, 2], i] - target[:, i - 1]
            line_res.append(1e3 * (w[0] * u[1] - w[1] * u[0]))
            ahead.append(ca.dot(w, u) / link)
    return ca.vertcat(*profile_res), ca.vertcat(*line_res), ca.vertcat(*ahead), smooth


def _least_squares(
    name: str, x: ca.SX, p: ca.SX, res: ca.SX, g: ca.SX, gauss_newton: bool, sv
) -> ca.Function:
    """An IPOPT solver of ``min |res|^2 s.t. g``, with a Gauss-Newton Hessian if asked.

    Gauss-Newton Hessian ``2 J^T J`` of the least-squares objective plus the exact curvature
    of the constraints (the dynamics are linear; ``ahead`` is not), and a Levenberg term
    ``1e-6 I`` since ``J^T J`` alone is singular (tens of residuals, hundreds of knot values).
    The objective's exact Hessian is indefinite where the link correction bends sharply, and
    IPOPT then crawls.
    """
    opts: dict[str, Any] = {
        "ipopt.print_level": 5 if sv.verbose else 0,
        "print_time": bool(sv.verbose),
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(sv.max_iter),
        "ipopt.tol": float(sv.tol),
        "ipopt.acceptable_tol": 1e-6,
    }
    nlp = {"x": x, "p": p, "f": ca.sumsqr(res), "g": g}
    if not gauss_newton:
        return ca.nlpsol(name, "ipopt", nlp, opts)
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", g.shape[0])
    Jr = ca.jacobian(res, x)
    curvature = ca.hessian(ca.dot(lam_g, g), x)[0]
    gn = lam_f * 2 * (ca.mtimes(Jr.T, Jr) + 1e-6 * ca.SX.eye(x.shape[0]))
    opts["hess_lag"] = ca.Function(
        f"{name}_hess_l",
        [x, p, lam_f, lam_g],
        [ca.triu(gn + curvature)],
        ["x", "p", "lam_f", "lam_g"],
        ["triu_hess_gamma_x_x"],
    )
    return ca.nlpsol(name, "ipopt", nlp, opts)


def build_nlp(problem: Problem, T: float) -> NLP:
    """Build (or fetch from the NLP cache) the NLP for duration ``T``."""
    key = _cache_key(problem, T)
    if key in _NLP_CACHE:
        return _NLP_CACHE[key]
    J, joints = hand_joints(problem)
    var = _variables(problem, T, joints)
    target = ca.SX.sym("target", 2, problem.cloth.rows)
    raw = _raw_hand_columns(problem, var, T)
    profile_res, line_res, ahead, smooth = _residuals(problem, raw, target, var)
    dynamics = var.dynamics()
    x, p, g = var.x, ca.vec(target), ca.vertcat(dynamics, ahead)
    # the profile stage may be held near a reference solution (refine's proximal step):
    # rho |x - x_ref|^2 on top, as the residual w (x - x_ref) with w = sqrt(rho) the parameter;
    # w = 0 for an ordinary plan
    x_ref, w = ca.SX.sym("x_ref", x.shape[0]), ca.SX.sym("w")
    proximal = w * (x - x_ref)
    sv = problem.solver
    nlp = NLP(
        lines=_least_squares("foldopt_lines", x, p, ca.vertcat(line_res, smooth), g, GN_LINES, sv),
        polish=_least_squares(
            "foldopt_profile",
            x,
            ca.vertcat(p, x_ref, w),
            ca.vertcat(profile_res, smooth, proximal),
            g,
            True,
            sv,
        ),
        profile_error=ca.Function("profile_error", [x, p], [profile_res]),
        dynamics_error=ca.Function("dynamics_error", [x], [dynamics]),
        ahead_values=ca.Function("ahead_values", [x, p], [ahead]),
        n_dyn=dynamics.shape[0],
        n_ahead=ahead.shape[0],
        K=sv.knots,
        J=J,
        T=T,
        joints=joints,
        vnom=np.asarray(var.vnom, float),
        anom=np.asarray(var.anom, float),
    )
    if len(_NLP_CACHE) >= 32:
        _NLP_CACHE.pop(next(iter(_NLP_CACHE)))
    _NLP_CACHE[key] = nlp
    return nlp
