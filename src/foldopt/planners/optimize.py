r"""The optimiser: a CasADi NLP over the joint trajectories, solved by IPOPT, retimed by toppra.

Decision variables, on ``K`` knots ``t_k = k h`` (``h = T / (K - 1)``), per joint ``j``
(2 joints with both hands alike, 4 with ``hands = "separate"``): positions ``Q_jk``, speeds
``V_jk`` and a piecewise-constant acceleration ``A_jk``, tied by exact double-integrator steps

.. math:: Q_{k+1} = Q_k + h V_k + \tfrac{h^2}{2} A_k, \qquad V_{k+1} = V_k + h A_k,

so the trajectory between knots is exactly quadratic: ``|V| <= v_max`` at the knots bounds the
speed everywhere and ``|A| <= a_max`` the acceleration. Start: ``Q_0`` at the start grasp point
(inverse kinematics), ``V_0 = V_{K-1} = 0`` (rest at both ends).

Objective, in two stages (both least squares in millimetres, the scaling that makes IPOPT
converge, per the model notes; ``w`` is ``[solver] smoothness``, ``A~`` the accelerations
divided by their limits):

1. *Lines* (teacher forcing). If the model's joint ``i - 1`` sits on its target ``p_{i-1}``,
   the correction (Eq. 5-6) puts joint ``i`` on ``p_i`` exactly when the raw point
   ``c^_i = r(T - d_i)`` lies on the ray from ``p_{i-1}`` through ``p_i``. So stage 1
   minimises the raw points' distances from those lines (side view, 2-D cross product),

   .. math:: \| 10^3 (r(T) - p_1) \|^2 + \sum_{i=2}^{N} \left(10^3\,
       (\hat c_i - p_{i-1}) \times u_i\right)^2 + w \sum \|\Delta \tilde A\|^2,
       \qquad u_i = \frac{p_i - p_{i-1}}{\|p_i - p_{i-1}\|},

   subject to ``(c^_i - p_{i-1}) . u_i >= 0.25 l`` (on the ray, ahead of the predecessor).
   Zero residuals mean the model's profile *is* the target, by induction over i; and the
   residuals are nearly linear in the raw points, so this stage is well conditioned where the
   profile error itself (below) compounds through the chain and IPOPT crawls.
2. *Profile*. If stage 1 leaves the model's profile more than 0.05 mm RMS from the target
   (limits bind, the target is reachable only in part), the profile error itself,

   .. math:: \sum_{i=1}^{N} \| 10^3 (P c_i(T) - p_i) \|^2 + w \sum \|\Delta \tilde A\|^2,

   is minimised from stage 1's solution, with a Gauss-Newton Hessian; the better of the two is
   kept. ``c_i(T)`` is the model's hand-column joint at the stop (Eq. 3-6, through the robot's
   symbolic kinematics and the model's own column correction), ``P`` the side-view projection.

Gradients and Hessians come from CasADi.

A free duration is chosen by an outer search over T (a grid, then bisection for the shortest T
that does as well as the best; each T a warm-started NLP), since the knot grid moves with T.

Reconciliation with toppra (:mod:`foldopt.retime`): the planned trajectory is retimed under the
limits with its own clock as a speed cap; if toppra has to slow it anywhere (retimed duration
longer than planned by more than a tenth of a sample), the limits the NLP sees are scaled by
``T / T_retimed`` and it is re-solved, up to ``retime_rounds`` rounds. Each round only tightens
the limits, so the loop ends; the rounds and the mismatch are reported in ``plan.json``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

import casadi as ca
import numpy as np

from ..errors import SolverError
from ..plan import Plan, finish_plan
from ..problem import Problem
from ..retime import PiecewiseQuadraticPath, retime
from ..trajectory import Trajectory
from .common import (
    check_start,
    paper_grasp_path,
    path_joints,
    start_grasp,
    target_of,
    to_reachable,
)

#: Limits the NLP sees are this fraction of the robot's: room for IPOPT's tolerance.
LIMIT_MARGIN = 0.999
#: Built NLPs by structure (a few hundred ms to build each), oldest dropped first.
_NLP_CACHE: dict[tuple, _NLP] = {}
#: Stage 1 keeps each raw point at least this many links ahead of its predecessor's target.
AHEAD = 0.25
#: Stage 2 (the profile error itself) runs when stage 1 leaves more than this RMS (mm).
POLISH_ABOVE_MM = 0.05
GN_LINES = False
#: IPOPT statuses whose iterate is kept if it is feasible (dynamics and bounds hold): the plan
#: is then measured like any other, and its status says it did not converge.
UNCONVERGED_BUT_USABLE = (
    "Maximum_Iterations_Exceeded",
    "Search_Direction_Becomes_Too_Small",
    "Solved_To_Acceptable_Level",
)


@dataclass(frozen=True)
class OptimizeRecord:
    """What the optimiser adds to its plan (``plan.json``).

    Attributes:
        rounds: Every solve/retime round: limit scale, planned and retimed duration (s),
            smallest path speed, IPOPT status and iterations, and its stages.
        moved_target_joints: Target joints (1-based) moved into the robot's reach.
        hands: ``"alike"`` or ``"separate"``.
        knots: Knots of the joint trajectory.
        duration_free: Whether the optimiser chose T.
        nlp_objective: The NLP's profile error at the optimum (mm^2).
        wall_time_s: Wall time of the whole plan (s).
    """

    rounds: list[dict]
    moved_target_joints: list[int]
    hands: str
    knots: int
    duration_free: bool
    nlp_objective: float
    wall_time_s: float

    def as_dict(self) -> dict:
        """JSON-ready values."""
        return asdict(self)


def clear_cache() -> None:
    """Forget every built NLP (they are cached by structure; see :func:`plan_optimize`)."""
    _NLP_CACHE.clear()


@dataclass
class _NLP:
    """A built NLP for one (problem, T): solver, sizes and index layout."""

    lines: ca.Function  # stage 1: teacher-forced line residuals, raw points ahead
    polish: ca.Function  # stage 2: the model's profile error itself
    profile_error: ca.Function  # (x, target) -> per-coordinate profile error (mm)
    dynamics_error: ca.Function  # x -> double-integrator residuals (m, m/s)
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


def _hand_joints(problem: Problem) -> tuple[int, list[int]]:
    separate = problem.solver.hands == "separate"
    return (4, [0, 1, 2, 3]) if separate else (2, [0, 1])


def _build(problem: Problem, T: float) -> _NLP:
    """Build (or fetch from the problem's cache) the NLP for duration ``T``."""
    sv = problem.solver
    K = int(sv.knots)
    J, joints = _hand_joints(problem)
    robot, cloth0 = problem.robot, problem.cloth
    lim = robot.limits
    # everything the built NLP depends on; the target and the bounds are run-time inputs, so
    # a re-solve after a change of target (or of limits' values) reuses it
    key = (
        robot.source,
        robot.hand_spacing_m,
        tuple(lim.velocity),
        tuple(lim.acceleration),
        cloth0.rows,
        cloth0.link_m,
        cloth0.lam_s_per_m,
        cloth0.sag,
        round(T, 12),
        K,
        J,
        sv.smoothness,
        sv.eps_m,
        sv.tol,
        sv.max_iter,
        sv.verbose,
    )
    if key in _NLP_CACHE:
        return _NLP_CACHE[key]
    cloth = replace(problem.cloth, eps_m=float(sv.eps_m))
    N, lam, link = cloth.rows, cloth.lam_s_per_m, cloth.link_m
    h = T / (K - 1)
    # variables scaled by the nominal limits: speeds and accelerations of order 1
    vnom = ca.DM(problem.robot.limits.velocity[joints])
    anom = ca.DM(problem.robot.limits.acceleration[joints])
    Q = ca.SX.sym("Q", J, K)
    Vs = ca.SX.sym("V", J, K)
    As = ca.SX.sym("A", J, K - 1)
    V = Vs * ca.repmat(vnom, 1, K)
    A = As * ca.repmat(anom, 1, K - 1)
    target = ca.SX.sym("target", 2, N)
    fk = problem.robot.fk_function
    column = cloth.column_correction_function()

    def joints_at(t: float):
        if t <= 0:
            return Q[:, 0]
        k = min(int(t / h), K - 2)
        tau = t - k * h
        return Q[:, k] + V[:, k] * tau + 0.5 * A[:, k] * tau**2

    def grasp(q):
        full = ca.vertcat(q, q) if J == 2 else q
        return fk(full)

    hands = (0,) if J == 2 else (0, 1)
    r0 = grasp(Q[:, 0])
    raw = {k: [] for k in hands}
    for i in range(N):
        d = lam * link * i
        t = T - d
        r = grasp(joints_at(max(t, 0.0)))
        for k in hands:
            p = r[:, k]
            if t < 0:  # history: the joint still climbs its hanging column (Eq. 3, notes)
                p = r0[:, k] - ca.DM([0, 0, (-t) / lam])
            if cloth.sag:
                p = p - ca.DM([0, 0, cloth.sag * 0.5 * cloth.gravity * min(T, d) ** 2])
            raw[k].append(p)
    smooth = math.sqrt(sv.smoothness) * ca.vec(As[:, 1:] - As[:, :-1])
    profile_res, line_res, ahead = [], [], []
    for k in hands:
        R = ca.horzcat(*raw[k])
        c = column(R)
        profile_res.append(1e3 * ca.vec(ca.vertcat(c[0, :], c[2, :]) - target))  # mm
        # teacher-forced residuals: raw point i on the target's link line i (module docstring)
        line_res.append(1e3 * (R[[0, 2], 0] - target[:, 0]))
        for i in range(1, N):
            u = target[:, i] - target[:, i - 1]
            u = u / ca.sqrt(ca.sumsqr(u) + 1e-18)  # guarded: targets moved into reach may meet
            w = R[[0, 2], i] - target[:, i - 1]
            line_res.append(1e3 * (w[0] * u[1] - w[1] * u[0]))
            ahead.append(ca.dot(w, u) / link)
    dynamics = ca.vertcat(
        ca.vec(Q[:, 1:] - Q[:, :-1] - h * V[:, :-1] - 0.5 * h * h * A),
        ca.vec(V[:, 1:] - V[:, :-1] - h * A),
    )
    x = ca.vertcat(ca.vec(Q), ca.vec(Vs), ca.vec(As))  # knot-major, as unpack reads it
    p = ca.vec(target)
    opts = {
        "ipopt.print_level": 5 if sv.verbose else 0,
        "print_time": bool(sv.verbose),
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(sv.max_iter),
        "ipopt.tol": float(sv.tol),
        "ipopt.acceptable_tol": 1e-6,
    }

    def least_squares(name: str, res: ca.SX, g: ca.SX, gauss_newton: bool) -> ca.Function:
        # Gauss-Newton Hessian 2 J^T J of the least-squares objective plus the exact curvature
        # of the constraints (the dynamics are linear; `ahead` is not), and a Levenberg term
        # 1e-6 I since J^T J alone is singular (tens of residuals, hundreds of knot values).
        # The objective's exact Hessian is indefinite where the link correction bends sharply,
        # and IPOPT then crawls.
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", g.shape[0])
        Jr = ca.jacobian(res, x)
        curvature = ca.hessian(ca.dot(lam_g, g), x)[0]
        gn = lam_f * 2 * (ca.mtimes(Jr.T, Jr) + 1e-6 * ca.SX.eye(x.shape[0]))
        hess = ca.triu(gn + curvature)
        o = dict(opts)
        if not gauss_newton:
            return ca.nlpsol(name, "ipopt", {"x": x, "p": p, "f": ca.sumsqr(res), "g": g}, o)
        o["hess_lag"] = ca.Function(
            f"{name}_hess_l",
            [x, p, lam_f, lam_g],
            [hess],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )
        return ca.nlpsol(name, "ipopt", {"x": x, "p": p, "f": ca.sumsqr(res), "g": g}, o)

    lines = least_squares(
        "foldopt_lines", ca.vertcat(*line_res, smooth), ca.vertcat(dynamics, *ahead), GN_LINES
    )
    polish = least_squares(
        "foldopt_profile", ca.vertcat(*profile_res, smooth), ca.vertcat(dynamics, *ahead), True
    )
    profile_error = ca.Function("profile_error", [x, p], [ca.vertcat(*profile_res)])
    dynamics_error = ca.Function("dynamics_error", [x], [dynamics])
    nlp = _NLP(
        lines=lines,
        polish=polish,
        profile_error=profile_error,
        dynamics_error=dynamics_error,
        n_dyn=dynamics.shape[0],
        n_ahead=len(ahead),
        K=K,
        J=J,
        T=T,
        joints=joints,
        vnom=np.asarray(vnom).ravel(),
        anom=np.asarray(anom).ravel(),
    )
    if len(_NLP_CACHE) >= 32:
        _NLP_CACHE.pop(next(iter(_NLP_CACHE)))
    _NLP_CACHE[key] = nlp
    return nlp


def _initial_guess(problem: Problem, nlp: _NLP, profile: np.ndarray, q0: np.ndarray):
    """The paper method's trajectory at the knots (the notes: never start from a constant)."""
    t = np.linspace(0.0, nlp.T, nlp.K)
    path = paper_grasp_path(problem, profile, nlp.T, t)
    path[0] = problem.robot.grasp_points(q0)[0][[0, 2]]
    q = path_joints(problem, path)[:, nlp.joints]
    V = np.gradient(q, t, axis=0)
    V[0] = V[-1] = 0
    A = np.diff(V, axis=0) / np.diff(t)[:, None]
    return nlp.pack(q, V, A)


@dataclass
class _Solved:
    x: np.ndarray
    f: float
    status: str
    success: bool
    iterations: int
    time_s: float
    stages: list


def _solve_nlp(
    problem: Problem, nlp: _NLP, target: np.ndarray, q0: np.ndarray, x0: np.ndarray, scale: float
) -> _Solved:
    lim = problem.robot.limits
    js = nlp.joints
    K = nlp.K
    vmax = lim.velocity[js] * scale * LIMIT_MARGIN
    amax = lim.acceleration[js] * scale * LIMIT_MARGIN
    lbQ = np.tile(lim.lower[js], (K, 1))
    ubQ = np.tile(lim.upper[js], (K, 1))
    lbQ[0] = ubQ[0] = q0[js]
    lbV, ubV = np.tile(-vmax, (K, 1)), np.tile(vmax, (K, 1))
    lbV[0] = ubV[0] = lbV[-1] = ubV[-1] = 0.0
    lbA, ubA = np.tile(-amax, (K - 1, 1)), np.tile(amax, (K - 1, 1))
    lbx, ubx = nlp.pack(lbQ, lbV, lbA), nlp.pack(ubQ, ubV, ubA)
    t0 = time.perf_counter()
    p = target.ravel()  # column-major (x_1, z_1, x_2, ...), as the NLP's target parameter
    zeros = np.zeros(nlp.n_dyn)

    def run(solver: ca.Function, start: np.ndarray, ahead_lo: float):
        """One stage: its solution, IPOPT's stats and the model's profile error (mm)."""
        sol = solver(
            x0=start,
            p=p,
            lbx=lbx,
            ubx=ubx,
            lbg=np.r_[zeros, np.full(nlp.n_ahead, ahead_lo)],
            ubg=np.r_[zeros, np.full(nlp.n_ahead, np.inf)],
        )
        xs = np.asarray(sol["x"]).ravel()
        return xs, solver.stats(), np.asarray(nlp.profile_error(xs, p)).ravel()

    x, stats, err = run(nlp.lines, np.clip(x0, lbx, ubx), AHEAD)
    status, success, iterations = stats["return_status"], stats["success"], stats["iter_count"]
    stages = [("lines", status, int(iterations), _joint_rms(err))]
    if not success or _joint_rms(err) > POLISH_ABOVE_MM:
        # the profile error itself, from stage 1's result, its raw points still kept ahead of
        # their predecessors (out of the correction's folding regime). Where stage 1 failed its
        # rays cannot all be followed (a target moved into reach): then without that bound,
        # from stage 1's iterate as a start nonetheless.
        x2, stats2, err2 = run(nlp.polish, x, AHEAD if success else -np.inf)
        iterations += stats2["iter_count"]
        stages.append(
            ("profile", stats2["return_status"], int(stats2["iter_count"]), _joint_rms(err2))
        )
        usable = stats2["success"] or (
            stats2["return_status"] in UNCONVERGED_BUT_USABLE
            and np.abs(np.asarray(nlp.dynamics_error(x2))).max() < 1e-8
            and np.all(x2 >= lbx - 1e-9)
            and np.all(x2 <= ubx + 1e-9)
        )
        # a converged stage 1 gives way only to a converged, better stage 2
        better = stats2["success"] and err2 @ err2 < err @ err
        if (success and better) or (not success and usable):
            x, err, status, success = x2, err2, stats2["return_status"], True
    return _Solved(
        x=x,
        f=float(err @ err),
        status=str(status),
        success=bool(success),
        iterations=int(iterations),
        time_s=time.perf_counter() - t0,
        stages=stages,
    )


def _joint_rms(err_mm: np.ndarray) -> float:
    """RMS over joints (mm) of a per-coordinate (x, z) profile error vector."""
    return float(np.sqrt(2.0 * np.mean(err_mm**2)))


def _full_joints(nlp: _NLP, q: np.ndarray) -> np.ndarray:
    """NLP joints (K, J) -> robot joints (K, 4) (both hands alike: copied)."""
    return np.hstack([q, q]) if nlp.J == 2 else q


def _choose_duration(problem: Problem, solved_cb) -> float:
    """T for a free duration: a grid over [min, max], then bisection for the shortest T.

    Each T (on the sample grid) is scored by the model's profile error (sum of squares, mm^2)
    of its NLP optimum. Of the durations that reach the target as well as the best grid point
    (within 1e-3 mm^2, or 1 % of it), the shortest wins: the model notes measure a faster
    motion closer to physics (gravity matters less). The bisection between the shortest good
    grid point and its shorter neighbour assumes the score falls with T there, as it does when
    a longer motion lets the delays reach more of the cloth (Eq. 7); it is a search, not a
    proof.
    """
    m = problem.motion
    rate = m.sample_rate_hz
    lo, hi = m.min_s, m.max_s
    scores: dict[float, float] = {}

    def f(T: float) -> float:
        T = round(T * rate) / rate
        if T not in scores:
            scores[T] = solved_cb(T).f
        return scores[T]

    grid = np.linspace(lo, hi, 5)
    values = [f(T) for T in grid]
    best = min(values)
    threshold = best + max(1e-3, 0.01 * best)
    # the shortest grid point within the threshold, then bisection between it and its shorter
    # neighbour (which scores worse, or is the lower bound itself)
    k = next(i for i, v in enumerate(values) if v <= threshold)
    good = grid[k]
    bad = grid[k - 1] if k > 0 else None
    if bad is not None:
        while good - bad > 1.5 / rate:
            mid = round(0.5 * (good + bad) * rate) / rate
            if mid in (good, bad):
                break
            if f(mid) <= threshold:
                good = mid
            else:
                bad = mid
    return round(good * rate) / rate


def plan_optimize(problem: Problem, warm_start: np.ndarray | None = None) -> Plan:
    """Plan with the optimiser (module docstring).

    Args:
        problem: The problem; its ``[solver]`` section sets knots, weights and tolerances.
        warm_start: A previous plan's ``solution`` for the same structure (a re-solve after a
            small change of the target starts from it).

    Raises:
        SolverError: IPOPT fails, or toppra cannot retime the result.
        ReachError: The start or the target's grasp point is out of reach.
    """
    t_start = time.perf_counter()
    target = target_of(problem)
    profile, moved = to_reachable(problem, target)
    start = start_grasp(problem, profile)
    q0 = check_start(problem, start)
    solve_time = 0.0
    iterations = 0
    guesses: dict[float, np.ndarray] = {}

    def solve_at(T: float, scale: float = 1.0) -> _Solved:
        nonlocal solve_time, iterations
        nlp = _build(problem, T)
        if warm_start is not None and len(warm_start) == 3 * nlp.J * nlp.K - nlp.J:
            x0 = warm_start
        else:
            x0 = guesses.get(T)
            if x0 is None and guesses:
                # a free duration: start from the nearest duration solved (same layout)
                x0 = guesses[min(guesses, key=lambda known: abs(known - T))]
            if x0 is None:
                x0 = _initial_guess(problem, nlp, profile, q0)
        s = _solve_nlp(problem, nlp, profile, q0, x0, scale)
        solve_time += s.time_s
        iterations += s.iterations
        if not s.success:
            raise SolverError(
                f"{problem.source}: IPOPT failed at T = {T:.3f} s: {s.status} "
                f"after {s.iterations} iterations (limits too tight for the "
                "target, or try more [solver] max_iter)"
            )
        guesses[T] = s.x
        return s

    if problem.motion.free:
        T = _choose_duration(problem, solve_at)
    else:
        T = (
            round(problem.motion.duration_s * problem.motion.sample_rate_hz)
            / problem.motion.sample_rate_hz
        )
    lim = problem.robot.limits
    rate = problem.motion.sample_rate_hz
    scale = 1.0
    rounds = []
    retime_time = 0.0
    for _round in range(problem.solver.retime_rounds):
        sol = solve_at(T, scale)
        nlp = _build(problem, T)
        Q, V, A = nlp.unpack(sol.x)
        knots = np.linspace(0.0, T, nlp.K)
        path = PiecewiseQuadraticPath(
            knots, _full_joints(nlp, Q), _full_joints(nlp, V), _full_joints(nlp, A)
        )
        rt = retime(path, lim.velocity, lim.acceleration, rate)
        retime_time += rt.time_s
        mismatch = rt.duration_s - T
        rounds.append(
            {
                "limit_scale": scale,
                "planned_s": T,
                "retimed_s": rt.duration_s,
                "min_path_speed": rt.min_path_speed,
                "ipopt_status": sol.status,
                "iterations": sol.iterations,
                "stages": [
                    {"objective": n, "status": st, "iterations": it, "model_rms_mm": e}
                    for n, st, it, e in sol.stages
                ],
            }
        )
        if mismatch <= 0.1 / rate:
            break
        scale *= T / rt.duration_s
    else:
        raise SolverError(
            f"{problem.source}: retiming did not reconcile with the plan in "
            f"{len(rounds)} rounds (retimed {rt.duration_s:.4f} s vs {T:.4f} s)"
        )
    traj = Trajectory(rt.t, rt.q)
    total = time.perf_counter() - t_start
    record = OptimizeRecord(
        rounds=rounds,
        moved_target_joints=[i + 1 for i in moved],
        hands=problem.solver.hands,
        knots=problem.solver.knots,
        duration_free=problem.motion.free,
        nlp_objective=sol.f,
        wall_time_s=total,
    )
    return finish_plan(
        problem,
        "optimize",
        sol.status,
        traj,
        target,
        solve_time,
        retime_time,
        iterations,
        record,
        solution=sol.x,
    )
