r"""The optimiser: a CasADi NLP over the joint trajectories, solved by IPOPT, retimed by toppra.

Decision variables, on ``K`` knots ``t_k = k h`` (``h = T / (K - 1)``), per joint ``j``
(2 joints with both hands alike, 4 with ``hands = "separate"``): positions ``Q_jk``, speeds
``V_jk`` and a piecewise-constant acceleration ``A_jk``, tied by exact double-integrator steps

.. math:: Q_{k+1} = Q_k + h V_k + \tfrac{h^2}{2} A_k, \qquad V_{k+1} = V_k + h A_k,

so the trajectory between knots is exactly quadratic: ``|V| <= v_max`` at the knots bounds the
speed everywhere and ``|A| <= a_max`` the acceleration. Start: ``Q_0`` at the start grasp point
(inverse kinematics), ``V_0 = V_{K-1} = 0`` (rest at both ends).

Objective, in two stages (both least squares in millimetres, the scaling that makes IPOPT
converge (``docs/model.md``); ``w`` is ``[solver] smoothness``, ``A~`` the accelerations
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

import time
from dataclasses import asdict, dataclass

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
from .nlp import NLP, build_nlp

#: Limits the NLP sees are this fraction of the robot's: room for IPOPT's tolerance.
LIMIT_MARGIN = 0.999
#: Stage 1 keeps each raw point at least this many links ahead of its predecessor's target.
AHEAD = 0.25
#: Stage 2 (the profile error itself) runs when stage 1 leaves more than this RMS (mm).
POLISH_ABOVE_MM = 0.05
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


def _initial_guess(problem: Problem, nlp: NLP, profile: np.ndarray, q0: np.ndarray):
    """The paper method's trajectory at the knots (never from a constant: ``docs/model.md``)."""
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
    problem: Problem,
    nlp: NLP,
    target: np.ndarray,
    q0: np.ndarray,
    x0: np.ndarray,
    scale: float,
    proximal: tuple[np.ndarray, float] | None = None,
) -> _Solved:
    """Both stages at one duration (module docstring); with ``proximal = (x_ref, rho)`` only
    the profile stage, from ``x_ref``, with ``rho |x - x_ref|^2`` added (a step that stays near
    a known solution: :mod:`foldopt.refine`)."""
    lbx, ubx = _bounds(problem, nlp, q0, scale)
    stages = _Stages(nlp, target.ravel(), lbx, ubx)
    if proximal is not None:
        return stages.proximal(*proximal)
    return stages.lines_then_profile(x0)


def _bounds(problem: Problem, nlp: NLP, q0: np.ndarray, scale: float):
    """The NLP's variable bounds ``(lbx, ubx)``: the limits times ``scale`` (and
    :data:`LIMIT_MARGIN`), the start at ``q0``, rest at both ends."""
    lim = problem.robot.limits
    js = nlp.joints
    K = nlp.K
    vmax = lim.velocity[js] * scale * LIMIT_MARGIN
    amax = lim.acceleration[js] * scale * LIMIT_MARGIN
    # positions bounded at the knots, inside the range by the most a quadratic segment can
    # bulge past its two end values, |A| h^2 / 8, so the whole trajectory keeps the range
    h = nlp.T / (K - 1)
    margin = amax * h * h / 8.0
    lbQ = np.tile(lim.lower[js] + margin, (K, 1))
    ubQ = np.tile(lim.upper[js] - margin, (K, 1))
    lbQ[0] = ubQ[0] = q0[js]
    lbV, ubV = np.tile(-vmax, (K, 1)), np.tile(vmax, (K, 1))
    lbV[0] = ubV[0] = lbV[-1] = ubV[-1] = 0.0
    lbA, ubA = np.tile(-amax, (K - 1, 1)), np.tile(amax, (K - 1, 1))
    return nlp.pack(lbQ, lbV, lbA), nlp.pack(ubQ, ubV, ubA)


class _Stages:
    """The NLP's stages at one duration, within the bounds ``lbx, ubx``, for the target ``p``
    (column-major ``(x_1, z_1, x_2, ...)``, as the NLP's target parameter)."""

    def __init__(self, nlp: NLP, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> None:
        self.nlp, self.p, self.lbx, self.ubx = nlp, p, lbx, ubx
        self.t0 = time.perf_counter()

    def run(self, solver: ca.Function, start: np.ndarray, ahead_lo, params=None):
        """One stage: its solution, IPOPT's stats and the model's profile error (mm)."""
        nlp, zeros = self.nlp, np.zeros(self.nlp.n_dyn)
        sol = solver(
            x0=start,
            p=self.p if params is None else params,
            lbx=self.lbx,
            ubx=self.ubx,
            lbg=np.r_[zeros, np.broadcast_to(ahead_lo, (nlp.n_ahead,))],
            ubg=np.r_[zeros, np.full(nlp.n_ahead, np.inf)],
        )
        xs = np.asarray(sol["x"]).ravel()
        return xs, solver.stats(), np.asarray(nlp.profile_error(xs, self.p)).ravel()

    def usable(self, stats, x: np.ndarray) -> bool:
        """An unconverged stage whose iterate is kept: a usable status, and feasible."""
        return stats["return_status"] in UNCONVERGED_BUT_USABLE and _feasible(
            self.nlp, x, self.lbx, self.ubx
        )

    def solved(self, x, err, status, success, iterations, stages) -> _Solved:
        """The result ``x`` (its profile error ``err``), timed from the stages' start."""
        return _Solved(
            x=x,
            f=float(err @ err),
            status=str(status),
            success=bool(success),
            iterations=int(iterations),
            time_s=time.perf_counter() - self.t0,
            stages=stages,
        )

    def proximal(self, x_ref: np.ndarray, rho: float) -> _Solved:
        """The profile stage alone from ``x_ref``, with ``rho |x - x_ref|^2`` added."""
        nlp, p = self.nlp, self.p
        x_ref, rho = np.clip(x_ref, self.lbx, self.ubx), float(rho)
        params = np.r_[p, x_ref, np.sqrt(rho)]
        x, stats, err = self.run(nlp.polish, x_ref, AHEAD, params)
        if stats["return_status"] == "Infeasible_Problem_Detected":
            # the aim's rays exclude every nearby motion: the ray bound relaxed to what the
            # reference has (feasible there), so no raw point falls further behind its
            # predecessor than in the reference
            ahead_ref = np.asarray(nlp.ahead_values(x_ref, p)).ravel()
            x, stats, err = self.run(nlp.polish, x_ref, np.minimum(AHEAD, ahead_ref - 1e-9), params)
        status, success = stats["return_status"], stats["success"]
        if not success and self.usable(stats, x):
            success = True  # kept, and flagged by its status
        iterations = int(stats["iter_count"])
        stages = [("proximal", status, iterations, _joint_rms(err))]
        return self.solved(x, err, status, success, iterations, stages)

    def lines_then_profile(self, x0: np.ndarray) -> _Solved:
        """Stage 1 (the lines) from ``x0``, then stage 2 (the profile) where stage 1 failed or
        left more than :data:`POLISH_ABOVE_MM`; the better kept."""
        nlp = self.nlp
        x, stats, err = self.run(nlp.lines, np.clip(x0, self.lbx, self.ubx), AHEAD)
        status, success, iterations = stats["return_status"], stats["success"], stats["iter_count"]
        stages = [("lines", status, int(iterations), _joint_rms(err))]
        if not success or _joint_rms(err) > POLISH_ABOVE_MM:
            # the profile error itself, from stage 1's result, its raw points still kept ahead of
            # their predecessors (out of the correction's folding regime). Where stage 1 failed
            # its rays cannot all be followed (a target moved into reach): then without that
            # bound, from stage 1's iterate as a start nonetheless.
            no_proximity = np.r_[np.zeros_like(x0), 0.0]
            ahead = AHEAD if success else -np.inf
            x2, stats2, err2 = self.run(nlp.polish, x, ahead, np.r_[self.p, no_proximity])
            iterations += stats2["iter_count"]
            stages.append(
                ("profile", stats2["return_status"], int(stats2["iter_count"]), _joint_rms(err2))
            )
            usable = stats2["success"] or self.usable(stats2, x2)
            # a converged stage 1 gives way only to a converged, better stage 2
            better = stats2["success"] and err2 @ err2 < err @ err
            if (success and better) or (not success and usable):
                x, err, status, success = x2, err2, stats2["return_status"], True
        return self.solved(x, err, status, success, iterations, stages)


def _feasible(nlp: NLP, x: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> bool:
    """The dynamics hold and every bound is kept (an unconverged iterate may be used)."""
    return bool(
        np.abs(np.asarray(nlp.dynamics_error(x))).max() < 1e-8
        and np.all(x >= lbx - 1e-9)
        and np.all(x <= ubx + 1e-9)
    )


def _joint_rms(err_mm: np.ndarray) -> float:
    """RMS over joints (mm) of a per-coordinate (x, z) profile error vector."""
    return float(np.sqrt(2.0 * np.mean(err_mm**2)))


def _full_joints(nlp: NLP, q: np.ndarray) -> np.ndarray:
    """NLP joints (K, J) -> robot joints (K, 4) (both hands alike: copied)."""
    return np.hstack([q, q]) if nlp.J == 2 else q


def _choose_duration(problem: Problem, solved_cb) -> float:
    """T for a free duration: a grid over [min, max], then bisection for the shortest T.

    Each T (on the sample grid) is scored by the model's profile error (sum of squares, mm^2)
    of its NLP optimum. Of the durations that reach the target as well as the best grid point
    (within 1e-3 mm^2, or 1 % of it), the shortest wins: ``docs/model.md`` records a faster
    motion closer to physics (gravity matters less). The bisection between the shortest good
    grid point and its shorter neighbour assumes the score falls with T there, as it does when
    a longer motion lets the delays reach more of the cloth (Eq. 7); it is a search, not a
    proof.
    """
    m = problem.motion
    rate = m.sample_rate_hz
    lo, hi = m.shortest_s, m.longest_s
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


def _reconcile(problem: Problem, T: float, solve_at):
    """Solve at ``T``, retime with toppra, and re-solve with tighter limits until toppra keeps
    the plan's clock (module docstring). Returns the solution, the retimed samples, the rounds
    (JSON-ready) and the retiming's wall time (s).

    Raises:
        SolverError: Not reconciled in ``[solver] retime_rounds`` rounds.
    """
    lim = problem.robot.limits
    rate = problem.motion.sample_rate_hz
    scale, rounds, retime_time = 1.0, [], 0.0
    for _round in range(problem.solver.retime_rounds):
        sol = solve_at(T, scale)
        nlp = build_nlp(problem, T)
        Q, V, A = nlp.unpack(sol.x)
        knots = np.linspace(0.0, T, nlp.K)
        path = PiecewiseQuadraticPath(
            knots, _full_joints(nlp, Q), _full_joints(nlp, V), _full_joints(nlp, A)
        )
        rt = retime(path, lim.velocity, lim.acceleration, rate)
        retime_time += rt.time_s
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
        if rt.duration_s - T <= 0.1 / rate:
            return sol, rt, rounds, retime_time
        scale *= T / rt.duration_s
    raise SolverError(
        f"{problem.source}: retiming did not reconcile with the plan in "
        f"{len(rounds)} rounds (retimed {rt.duration_s:.4f} s vs {T:.4f} s)"
    )


def plan_optimize(
    problem: Problem,
    warm_start: np.ndarray | None = None,
    proximity: float | None = None,
    warn_target: bool = True,
) -> Plan:
    """Plan with the optimiser (module docstring).

    Args:
        problem: The problem; its ``[solver]`` section sets knots, weights and tolerances.
        warm_start: A previous plan's ``solution`` for the same structure (a re-solve after a
            small change of the target starts from it).
        proximity: With ``warm_start``, solve only the profile stage from it, penalised by
            ``proximity |x - warm_start|^2`` (mm^2 per unit of the scaled variables): a step
            that stays near a known solution (:mod:`foldopt.refine`).
        warn_target: Warn when the plan reaches the target only in part (refine's aims are
            often reachable only in part, by design).

    Raises:
        SolverError: IPOPT fails, or toppra cannot retime the result.
        ReachError: The start or the target's grasp point is out of reach.
    """
    t_start = time.perf_counter()
    target = target_of(problem)
    profile, moved = to_reachable(problem, target)
    start = start_grasp(problem, profile)
    q0 = check_start(problem, start)
    solve_at = _SolveAt(problem, profile, q0, warm_start, proximity)
    T = _choose_duration(problem, solve_at) if problem.motion.free else _fixed_duration(problem)
    sol, rt, rounds, retime_time = _reconcile(problem, T, solve_at)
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
        solve_at.solve_time,
        retime_time,
        solve_at.iterations,
        record,
        solution=sol.x,
        warn_target=warn_target,
    )


def _fixed_duration(problem: Problem) -> float:
    """``[motion] duration`` on the sample grid (s)."""
    return (
        round(problem.motion.longest_s * problem.motion.sample_rate_hz)
        / problem.motion.sample_rate_hz
    )


class _SolveAt:
    """Solves the NLP at a duration T and a limit scale (``solve_at(T, scale)``): from
    ``warm_start`` where it fits the layout (with ``proximity``: the proximal stage from it),
    else from the solution at the nearest duration solved, else from the paper method's
    trajectory; counts IPOPT's time and iterations.

    Raises:
        SolverError: IPOPT failed (:meth:`__call__`).
    """

    def __init__(self, problem: Problem, profile, q0, warm_start, proximity) -> None:
        self.problem, self.profile, self.q0 = problem, profile, q0
        self.warm_start, self.proximity = warm_start, proximity
        self.solve_time = 0.0
        self.iterations = 0
        self.guesses: dict[float, np.ndarray] = {}

    def _start(self, nlp: NLP, T: float) -> np.ndarray:
        warm_start, guesses = self.warm_start, self.guesses
        if warm_start is not None and len(warm_start) == 3 * nlp.J * nlp.K - nlp.J:
            return warm_start
        x0 = guesses.get(T)
        if x0 is None and guesses:
            # a free duration: start from the nearest duration solved (same layout)
            x0 = guesses[min(guesses, key=lambda known: abs(known - T))]
        if x0 is None:
            x0 = _initial_guess(self.problem, nlp, self.profile, self.q0)
        return x0

    def __call__(self, T: float, scale: float = 1.0) -> _Solved:
        problem = self.problem
        nlp = build_nlp(problem, T)
        x0 = self._start(nlp, T)
        near = None
        if self.proximity is not None and x0 is self.warm_start:
            near = (self.warm_start, self.proximity)
        s = _solve_nlp(problem, nlp, self.profile, self.q0, x0, scale, near)
        self.solve_time += s.time_s
        self.iterations += s.iterations
        if not s.success:
            raise SolverError(
                f"{problem.source}: IPOPT failed at T = {T:.3f} s: {s.status} "
                f"after {s.iterations} iterations (limits too tight for the "
                "target, or try more [solver] max_iter)"
            )
        self.guesses[T] = s.x
        return s
