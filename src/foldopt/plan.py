"""A :class:`Plan`: what a planner returns, and how it is judged against the target."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from .errors import FoldoptWarning, ProblemError
from .fold import FoldResult
from .problem import Problem
from .simulate import Simulation, model_fold, simulate
from .trajectory import LimitReport, Trajectory, check_limits


@dataclass(frozen=True)
class ProfileError:
    """The model's side-view profile at the stop against the target.

    Attributes:
        achieved: Hand 1's column at the stop, (N, 2) (m), x and z.
        per_joint_m: Distance of each joint to its target point (m), (N,).
        rms_m: Root mean square of ``per_joint_m`` (m).
        max_m: Largest of ``per_joint_m`` (m).
    """

    achieved: np.ndarray
    per_joint_m: np.ndarray
    rms_m: float
    max_m: float


def profile_against(achieved: np.ndarray, target: np.ndarray) -> ProfileError:
    """A side-view profile (N, 2) (x, z) against ``target`` (N, 2): the one measure of a
    profile's error (:func:`compare_profile`, and refine's histories read back)."""
    achieved = np.asarray(achieved, float)
    d = np.linalg.norm(achieved - target, axis=1)
    return ProfileError(achieved, d, float(np.sqrt(np.mean(d**2))), float(d.max()))


def compare_profile(cloth_at_stop: np.ndarray, target: np.ndarray, column: int = 0) -> ProfileError:
    """Hand ``column``'s (0 or -1) side view of a cloth (rows, cols, 3) against ``target``."""
    return profile_against(cloth_at_stop[:, column][:, [0, 2]], target)


def profile_error(sim: Simulation, target: np.ndarray, column: int = 0) -> ProfileError:
    """Compare hand ``column``'s (0 or -1) side view at the stop with ``target`` (N, 2)."""
    return compare_profile(sim.cloth[sim.stop_index], target, column)


class PlannerRecord(Protocol):
    """What a planner adds to its plan (rounds, chosen duration, gravity compensation ...)."""

    def as_dict(self) -> dict:
        """JSON-ready values, merged into ``plan.json``."""


#: Status of a refine step solved as a QP (:mod:`foldopt.refine.surrogate`).
QP_STATUS = "qp_solved"
#: Statuses of a converged plan: IPOPT's success, the paper's algebraic solution, a refine QP.
CONVERGED_STATUSES = ("Solve_Succeeded", "algebraic", QP_STATUS)


@dataclass(frozen=True)
class Plan:
    """A planned motion, judged on its final, retimed samples.

    Attributes:
        method: ``"paper"`` or ``"optimize"``.
        status: The solver's status text (``"Solve_Succeeded"``, ``"algebraic"``...).
        converged: Whether the planner converged (an unconverged but feasible iterate is kept
            and measured like any other plan, with ``converged`` False).
        trajectory: The final joint trajectory at the sample rate, grasp points filled in.
        simulation: The model's cloth over the final trajectory and, once computed
            (:func:`with_fold`), the fold phase beside it.
        error: Hand 1's profile at the stop against the target.
        error_hand2: Hand 2's column against the target (shifted by L).
        limits: The final samples against the robot's limits.
        lam: lambda used (s/m).
        solve_time_s: Wall time of the planner proper (s).
        retime_time_s: Wall time of the time-parameterisation (s).
        iterations: Solver iterations (summed over rounds).
        target: The target profile, (N, 2) (m).
        record: The planner's own record (:class:`PlannerRecord`).
        source: The problem file the plan was made for, as given.
        solution: The optimiser's solution vector, to warm-start a re-solve (or None).
    """

    method: str
    status: str
    converged: bool
    trajectory: Trajectory
    simulation: Simulation
    error: ProfileError
    error_hand2: ProfileError
    limits: LimitReport
    lam: float
    solve_time_s: float
    retime_time_s: float
    iterations: int
    target: np.ndarray
    record: PlannerRecord
    source: str
    solution: np.ndarray | None = field(default=None, repr=False)

    @property
    def fold(self) -> FoldResult | None:
        """The model's fold phase after the stop (paper Section IV-F), if computed."""
        return self.simulation.fold

    @property
    def name(self) -> str:
        """The problem's name (its file stem)."""
        return Path(self.source).stem

    @property
    def duration_s(self) -> float:
        """T (s) of the final trajectory."""
        return self.trajectory.duration_s

    def summary(self) -> dict:
        """The JSON-ready content of ``plan.json`` (the planner's record merged in)."""
        return {
            "method": self.method,
            "status": self.status,
            "converged": self.converged,
            "profile_rms_m": self.error.rms_m,
            "profile_max_m": self.error.max_m,
            "profile_rms_hand2_m": self.error_hand2.rms_m,
            "duration_s": self.duration_s,
            "lam": self.lam,
            "limits_ok": self.limits.ok,
            "max_speed_ratio": self.limits.max_speed_ratio,
            "max_accel_ratio": self.limits.max_accel_ratio,
            "worst_speed_joint": self.limits.worst_speed_joint,
            "worst_accel_joint": self.limits.worst_accel_joint,
            "solve_time_s": self.solve_time_s,
            "retime_time_s": self.retime_time_s,
            "iterations": self.iterations,
            "samples": len(self.trajectory.t),
            "sample_rate_hz": float(round(1.0 / np.median(np.diff(self.trajectory.t)), 6)),
            "per_joint_error_m": self.error.per_joint_m,
            "fold": None if self.fold is None else self.fold.as_dict(),
            **self.record.as_dict(),
        }


def with_fold(problem: Problem, plan: Plan) -> Plan:
    """``plan`` with the model's fold phase after its stop (``[fold]`` of ``problem``)."""
    sim = plan.simulation
    fold = model_fold(problem, sim.t, sim.hands, sim.cloth[-1])
    return replace(plan, simulation=replace(sim, fold=fold))


def finish_plan(
    problem: Problem,
    method: str,
    status: str,
    traj: Trajectory,
    target,
    solve_time_s: float,
    retime_time_s: float,
    iterations: int,
    record: PlannerRecord,
    solution: np.ndarray | None = None,
    warn_target: bool = True,
) -> Plan:
    """Simulate the final trajectory, measure it, warn where the target is missed (unless
    ``warn_target`` is False: a refined plan misses the model's target on purpose)."""
    traj = traj.with_grasp(problem.robot)
    # the limits are measured and reported in the plan: the simulation need not warn of them
    sim = simulate(problem, traj, where=f"{method} plan", fold=False, warn_limits=False)
    err = profile_error(sim, target, 0)
    err2 = profile_error(sim, target, -1)  # hand 2's column: the same x-z target
    converged = status in CONVERGED_STATUSES
    if not converged:
        warnings.warn(
            f"{problem.source}: {method} did not converge ({status}); the plan is the "
            "last feasible iterate, measured as it is",
            FoldoptWarning,
            stacklevel=2,
        )
    worst = np.argsort(err.per_joint_m)[::-1][:3]
    if warn_target and err.max_m > 5e-3:
        names = ", ".join(f"c_{i + 1} ({err.per_joint_m[i] * 1000:.1f} mm)" for i in worst)
        warnings.warn(
            f"{problem.source}: {method} reaches the target only in part; worst joints {names}",
            FoldoptWarning,
            stacklevel=2,
        )
    return Plan(
        method=method,
        status=status,
        converged=converged,
        trajectory=traj,
        simulation=sim,
        error=err,
        error_hand2=err2,
        limits=check_limits(traj, problem.robot.limits),
        lam=problem.cloth.lam_s_per_m,
        solve_time_s=solve_time_s,
        retime_time_s=retime_time_s,
        iterations=iterations,
        target=target,
        record=record,
        source=problem.source,
        solution=solution,
    )


class _NoRecord:
    """A plan read back from a folder: its planner's record is in its ``plan.json``."""

    def as_dict(self) -> dict:
        return {}


def read_plan(problem: Problem, plan_dir: Path) -> Plan:
    """The plan a folder holds, measured again; an optimiser plan with its NLP solution (the
    problem re-solved, and used only if it gives the folder's trajectory again).

    Raises:
        ProblemError: No readable ``plan.json``.
    """
    import json

    from .planners import solve
    from .trajectory import read_trajectory

    plan_dir = Path(plan_dir)
    try:
        saved = json.loads((plan_dir / "plan.json").read_text())
        method, status = str(saved["method"]), str(saved["status"])
    except (OSError, ValueError, KeyError, TypeError):
        raise ProblemError(f"{plan_dir}: no readable plan.json") from None
    traj = read_trajectory(plan_dir / "trajectory.csv")
    if method == "optimize" and problem.target is not None:
        again = solve(problem, "optimize", fold=False)
        q = again.trajectory.q
        if q.shape == traj.q.shape and float(abs(q - traj.q).max()) < 1e-9:
            return again
    target = problem.target
    record = _NoRecord()
    return finish_plan(
        problem, method, status, traj, target, 0.0, 0.0, 0, record, warn_target=False
    )
