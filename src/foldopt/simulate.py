"""The forward problem (paper Fig. 6): joint trajectory -> grasp points -> cloth -> fold."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import FoldoptWarning, TrajectoryError
from .problem import Problem
from .trajectory import Trajectory, check_limits, check_positions

if TYPE_CHECKING:
    from .fold import FoldResult


@dataclass(frozen=True)
class Simulation:
    """The model's cloth over a motion and, when asked, the fold phase after it.

    Attributes:
        t: Sample times (s), shape (K,): the motion's samples, then the fold's.
        cloth: Joint positions (m), shape (K, rows, cols, 3).
        hands: Grasp points (m), shape (K, 2, 3).
        stop_index: Index of the stop (t = T), the motion's last sample.
        fold: The fold phase (paper Section IV-F) with the grasp timing, or None.
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    stop_index: int
    fold: FoldResult | None = None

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
    problem: Problem,
    trajectory: Trajectory,
    backend: str = "numpy",
    where: str = "trajectory",
    fold: bool = True,
) -> Simulation:
    """The model's cloth at every sample of ``trajectory`` (Eq. 1-6), then the fold phase.

    Args:
        problem: The problem (its cloth model, robot and ``[fold]`` section).
        trajectory: Joint trajectory from t = 0 to the stop.
        backend: ``"numpy"`` (fast path) or ``"casadi"`` (the symbolic definition, mapped).
        where: Name of the trajectory's source, for messages.
        fold: Append the fold phase (:func:`foldopt.fold.fold_after`) over ``[fold] horizon``.

    Returns:
        A :class:`Simulation`; repeated calls on the same problem reuse its built functions.
    """
    hands = grasp_trajectory(problem, trajectory, where)
    t = np.asarray(trajectory.t, float)
    cloth = problem.cloth.evaluate(t, t, hands, backend=backend)
    sim = Simulation(t=t, cloth=cloth, hands=hands, stop_index=len(t) - 1)
    return with_fold(problem, sim) if fold else sim


def with_fold(problem: Problem, sim: Simulation) -> Simulation:
    """``sim`` (a motion) followed by its fold phase over ``[fold] horizon``."""
    from .fold import fold_after

    k = sim.stop_index
    result = fold_after(
        problem.cloth, sim, float(problem.fold["horizon"]), float(problem.fold["capture_radius"])
    )
    return Simulation(
        t=np.concatenate([sim.t[: k + 1], result.t[1:]]),
        cloth=np.concatenate([sim.cloth[: k + 1], result.cloth[1:]]),
        hands=np.concatenate([sim.hands[: k + 1], result.hands[1:]]),
        stop_index=k,
        fold=result,
    )
