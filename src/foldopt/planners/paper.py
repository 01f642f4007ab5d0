"""The paper's own inverse (Section IV-E): profile -> grasp path -> inverse kinematics.

1. The target is corrected to the link length (Eq. 4-6; done when the problem is loaded).
2. It is converted into the robot's reachable set (:func:`~.common.to_reachable`).
3. The grasp point moves along it from c_N at t = 0 to c_1 at t = T at constant speed
   ("linearly", Eq. 7), with foldopt's gravity compensation (:func:`~.common.paper_grasp_path`).
4. Inverse kinematics gives slider and wrist at every sample; both hands alike.

Limits are only checked, never enforced: constant speed from rest is a velocity step, which a
1 kHz trajectory sees as a large acceleration at the start and at the stop.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import FoldoptWarning, ProblemError, SolverError
from ..plan import Plan, finish_plan, profile_error
from ..problem import Problem
from ..retime import retime_samples
from ..simulate import simulate
from ..trajectory import Trajectory, check_limits
from .common import check_start, paper_grasp_path, path_joints, target_of, to_reachable


def paper_duration(problem: Problem) -> float:
    """T (s): the fixed duration, or for a free one Eq. 7's ``lambda (N - 1) l`` clipped."""
    m = problem.motion
    if m.duration_s is not None:
        return float(m.duration_s)
    T = problem.cloth.lam_s_per_m * (problem.cloth.rows - 1) * problem.cloth.link_m
    return float(np.clip(T, m.min_s, m.max_s))


def sample_times(T: float, rate_hz: float) -> np.ndarray:
    """Uniform samples from 0 to T at ``rate_hz`` (T rounded to the sample grid)."""
    count = int(round(T * rate_hz))
    return np.arange(count + 1) / rate_hz


def plan_paper(problem: Problem) -> Plan:
    """Plan with the paper's method (module docstring). Both hands alike."""
    t0 = time.perf_counter()
    target = target_of(problem)
    if problem.solver.hands == "separate":
        warnings.warn(
            f"{problem.source}: the paper method plans both hands alike; [solver] "
            'hands = "separate" applies to the optimiser',
            FoldoptWarning,
            stacklevel=2,
        )
    profile, moved = to_reachable(problem, target)
    if (
        problem.start_grasp is not None
        and np.linalg.norm(np.subtract(problem.start_grasp, profile[-1])) > 1e-9
    ):
        raise ProblemError(
            f"{problem.source}: the paper method starts at the target's free end "
            '(Eq. 7); drop [start] grasp or use method = "optimize"'
        )
    check_start(problem, profile[-1])
    T = paper_duration(problem)
    t = sample_times(T, problem.motion.sample_rate_hz)
    path = paper_grasp_path(problem, profile, t[-1], t)
    q = path_joints(problem, path)
    solve = time.perf_counter() - t0
    record = PaperRecord(
        moved_target_joints=[i + 1 for i in moved],
        gravity_compensation=problem.cloth.sag,
        within_limits=within_limits(problem, t, q, target),
    )
    traj = Trajectory(t, q)
    return finish_plan(problem, "paper", "algebraic", traj, target, solve, 0.0, 0, record)


@dataclass(frozen=True)
class PaperRecord:
    """What the paper method adds to its plan (``plan.json``).

    Attributes:
        moved_target_joints: Target joints (1-based) moved into the robot's reach.
        gravity_compensation: kappa of the path's gravity compensation (the model's ``sag``).
        within_limits: The same path toppra-retimed under the limits, and what that does to
            the profile (:func:`within_limits`).
    """

    moved_target_joints: list[int]
    gravity_compensation: float
    within_limits: dict

    def as_dict(self) -> dict:
        """JSON-ready values."""
        return asdict(self)


def within_limits(problem: Problem, t: np.ndarray, q: np.ndarray, target: np.ndarray) -> dict:
    """The paper trajectory made feasible: toppra-retimed under the limits, clock-capped.

    The paper method only checks limits; this is what the same path gives when the robot is
    held to them (slower where it must be, so the cloth model's timing and profile change).
    """
    lim = problem.robot.limits
    try:
        rt = retime_samples(t, q, lim.velocity, lim.acceleration, problem.motion.sample_rate_hz)
    except SolverError as exc:
        return {"error": str(exc)}
    traj = Trajectory(rt.t, rt.q)
    err = profile_error(simulate(problem, traj, fold=False, warn_limits=False), target)
    rep = check_limits(traj, lim)
    return {
        "profile_rms_m": err.rms_m,
        "profile_max_m": err.max_m,
        "duration_s": rt.duration_s,
        "limits_ok": rep.ok,
        "max_speed_ratio": rep.max_speed_ratio,
        "max_accel_ratio": rep.max_accel_ratio,
        "retime_time_s": rt.time_s,
    }
