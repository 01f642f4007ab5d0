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
    """The model's cloth over a motion and, beside it, the fold phase after the stop.

    Attributes:
        t: The motion's sample times (s), shape (K,), from 0 to the stop T.
        cloth: Joint positions (m), shape (K, rows, cols, 3).
        hands: Grasp points (m), shape (K, 2, 3).
        fold: The fold phase (paper Section IV-F) from the stop, with the grasp timing, or None.
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    fold: FoldResult | None = None

    @property
    def stop_index(self) -> int:
        """Index of the stop (t = T), the motion's last sample."""
        return len(self.t) - 1

    @property
    def stop_time_s(self) -> float:
        """T (s)."""
        return float(self.t[-1])

    def timeline(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, cloth, hands)`` of the motion followed by the fold (if any), for outputs.

        The fold's first sample is the stop, so it is dropped; ``stop_index`` still indexes
        the stop in the joined arrays.
        """
        if self.fold is None:
            return self.t, self.cloth, self.hands
        f = self.fold
        return (
            np.concatenate([self.t, f.t[1:]]),
            np.concatenate([self.cloth, f.cloth[1:]]),
            np.concatenate([self.hands, f.hands[1:]]),
        )


def grasp_trajectory(
    problem: Problem, traj: Trajectory, where: str = "trajectory", warn_limits: bool = True
) -> np.ndarray:
    """Grasp points (K, 2, 3) (m) of a trajectory, by the robot's kinematics (Eq. 1).

    A trajectory beyond the speed or acceleration limits is run as it is, with a
    :class:`~foldopt.errors.FoldoptWarning` (unless ``warn_limits`` is False: a planner that
    reports the limits itself).

    Raises:
        TrajectoryError: A joint is beyond its range, or the trajectory's own grasp columns
            disagree with the kinematics by more than 1 mm.
    """
    check_positions(traj, problem.robot.limits, where)
    report = check_limits(traj, problem.robot.limits)
    if warn_limits and (report.max_speed_ratio > 1 + 1e-6 or report.max_accel_ratio > 1 + 1e-6):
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
    warn_limits: bool = True,
) -> Simulation:
    """The model's cloth at every sample of ``trajectory`` (Eq. 1-6), then the fold phase.

    Args:
        problem: The problem (its cloth model, robot and ``[fold]`` section).
        trajectory: Joint trajectory from t = 0 to the stop.
        backend: ``"numpy"`` (fast path) or ``"casadi"`` (the symbolic definition, mapped).
        where: Name of the trajectory's source, for messages.
        fold: Add the fold phase (:func:`foldopt.fold.fold_after`) over ``[fold] horizon``.
        warn_limits: Warn when the trajectory is beyond the speed or acceleration limits.

    Returns:
        A :class:`Simulation`; repeated calls on the same problem reuse its built functions.
    """
    hands = grasp_trajectory(problem, trajectory, where, warn_limits)
    t = np.asarray(trajectory.t, float)
    cloth = problem.cloth.evaluate(t, t, hands, backend=backend)
    after = model_fold(problem, t, hands, cloth[-1]) if fold else None
    return Simulation(t=t, cloth=cloth, hands=hands, fold=after)


def model_fold(problem: Problem, t: np.ndarray, hands: np.ndarray, stop_cloth: np.ndarray):
    """The model's fold phase after a motion (``[fold]`` horizon and capture radius)."""
    from .fold import fold_after

    return fold_after(
        problem.cloth,
        t,
        hands,
        stop_cloth,
        problem.fold.horizon_s,
        problem.fold.capture_radius_m,
    )
