"""The forward problem (paper Fig. 6): joint trajectory -> grasp points -> cloth."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .errors import FoldoptWarning, TrajectoryError
from .problem import Problem
from .trajectory import Trajectory, check_limits, check_positions


@dataclass(frozen=True)
class Simulation:
    """The model's cloth over a motion (and, once the fold phase is added, after it).

    Attributes:
        t: Sample times (s), shape (K,).
        cloth: Joint positions (m), shape (K, rows, cols, 3).
        hands: Grasp points (m), shape (K, 2, 3).
        stop_index: Index of the last sample of the motion (the stop, t = T).
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    stop_index: int

    @property
    def stop_time_s(self) -> float:
        """T (s)."""
        return float(self.t[self.stop_index])


def grasp_trajectory(problem: Problem, traj: Trajectory, where: str = "trajectory") -> np.ndarray:
    """Grasp points (K, 2, 3) (m) of a trajectory, by the robot's kinematics (Eq. 1).

    Raises:
        TrajectoryError: A joint is beyond its range, or the trajectory's own grasp columns
            disagree with the kinematics by more than 1 mm.
    """
    check_positions(traj, problem.robot.limits, where)
    report = check_limits(traj, problem.robot.limits)
    if report.max_speed_ratio > 1 + 1e-6 or report.max_accel_ratio > 1 + 1e-6:
        warnings.warn(
            f"{where}: beyond the robot's limits: speed x{report.max_speed_ratio:.2f}"
            f" ({report.worst_speed_joint}), acceleration x"
            f"{report.max_accel_ratio:.2f} ({report.worst_accel_joint})",
            FoldoptWarning,
            stacklevel=2,
        )
    hands = problem.robot.grasp_points_batch(traj.q)
    if traj.grasp is not None:
        err = float(np.abs(traj.grasp - hands).max())
        if err > 1e-3:
            raise TrajectoryError(
                f"{where}: grasp columns disagree with the robot's kinematics "
                f"by {err * 1000:.1f} mm"
            )
    return hands


def simulate(
    problem: Problem, trajectory: Trajectory, backend: str = "numpy", where: str = "trajectory"
) -> Simulation:
    """The model's cloth at every sample of ``trajectory`` (paper Eq. 1-6).

    Args:
        problem: The problem (its cloth model and robot).
        trajectory: Joint trajectory from t = 0 to the stop.
        backend: ``"numpy"`` (fast path) or ``"casadi"`` (the symbolic definition, mapped).
        where: Name of the trajectory's source, for messages.

    Returns:
        A :class:`Simulation`; repeated calls on the same problem reuse its built functions.
    """
    hands = grasp_trajectory(problem, trajectory, where)
    cloth = problem.cloth.evaluate(trajectory.t, trajectory.t, hands, backend=backend)
    return Simulation(
        t=np.asarray(trajectory.t, float),
        cloth=cloth,
        hands=hands,
        stop_index=len(trajectory.t) - 1,
    )
