"""Pieces both planners use: the reachable target, the start, the paper's grasp path."""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import FoldoptWarning, ProblemError, ReachError
from ..problem import Problem

#: Keep targets this far inside the wrist's reach: at wrist = +-pi/2 the side-view Jacobian
#: loses rank (dz/dwrist = 0), the "singular points" the paper's conversion step avoids.
REACH_MARGIN = 0.995


def reachable_box(problem: Problem, hand: int = 1) -> tuple[float, float, float, float, float]:
    """Side-view reach of a hand: wrist-angle range as ``phi = beta - theta`` (rad), wrist axis
    (x, z) at slider 0 (m), hand length rho (m).

    With ``z - a_z = rho sin(phi)`` and ``x = s + a_x + rho cos(phi)`` (see
    :meth:`~foldopt.robot.Robot.inverse_side_view`), the wrist's position limits bound
    ``phi`` and so z; :data:`REACH_MARGIN` keeps ``|sin(phi)|`` off 1, where the side-view
    Jacobian loses rank.
    """
    robot = problem.robot
    origins, hands, _ = robot._side_geometry
    a, h = origins[hand - 1], hands[hand - 1]
    rho = float(np.hypot(h[0], h[2]))
    beta = float(np.arctan2(h[2], h[0]))
    jw = 2 * (hand - 1) + 1
    edge = float(np.arcsin(REACH_MARGIN))
    phi_lo = max(beta - robot.limits.upper[jw], -edge)
    phi_hi = min(beta - robot.limits.lower[jw], edge)
    return phi_lo, phi_hi, float(a[0]), float(a[2]), rho


def clip_to_reach(problem: Problem, points: np.ndarray) -> np.ndarray:
    """Each side-view point (K, 2) moved to the nearest reachable one: z clipped into the
    wrist's range, then x into the slider's range for that wrist angle."""
    robot = problem.robot
    phi_lo, phi_hi, ax, az, rho = reachable_box(problem)
    z = np.clip(points[:, 1], az + rho * np.sin(phi_lo), az + rho * np.sin(phi_hi))
    reach = rho * np.cos(np.arcsin((z - az) / rho))
    x = np.clip(
        points[:, 0], robot.limits.lower[0] + ax + reach, robot.limits.upper[0] + ax + reach
    )
    return np.column_stack([x, z])


def to_reachable(problem: Problem, profile: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """The paper's conversion step (Section IV-E): move each point into the robot's reach.

    Points out of reach are moved by :func:`clip_to_reach`. Returns the converted profile and
    the 0-based indices of the points moved.

    Raises:
        ReachError: The grasp point at the stop (c_1) is out of reach: the hands must hold it.
    """
    out = clip_to_reach(problem, profile)
    off = np.nonzero(np.abs(out - profile).max(axis=1) > 1e-12)[0]
    if off.size and off[0] == 0:
        x, z = profile[0]
        raise ReachError(
            f"{problem.source}: the target's grasp point c_1 = ({x:.3f}, {z:.3f}) "
            "m is out of the robot's reach"
        )
    moved = [int(i) for i in off]
    if len(moved) == len(profile) - 1:
        raise ReachError(f"{problem.source}: no point of the target but c_1 is within reach")
    if moved:
        warnings.warn(
            f"{problem.source}: target joints {', '.join(f'c_{i + 1}' for i in moved)} "
            "are out of reach; moved to the nearest reachable points",
            FoldoptWarning,
            stacklevel=2,
        )
    return out, moved


def target_of(problem: Problem) -> np.ndarray:
    """The problem's link-corrected target, or a :class:`ProblemError` if it has none."""
    if problem.target is None:
        raise ProblemError(f"{problem.source}: no [target]: planning needs a target profile")
    if problem.robot.hand_spacing_m <= 0:
        raise ProblemError(f"{problem.source}: hand spacing must be positive")
    return problem.target


def start_grasp(problem: Problem, profile: np.ndarray) -> np.ndarray:
    """Grasp point (x, z) at t = 0: ``[start] grasp``, or the target's free end (Eq. 7)."""
    if problem.start_grasp is not None:
        return np.array(problem.start_grasp, float)
    return profile[-1].copy()


def joints_alike(problem: Problem, x: float, z: float) -> np.ndarray:
    """The 4 joint values that put both grasp points at (x, z) in side view."""
    s1, w1 = problem.robot.inverse_side_view(x, z, 1)
    s2, w2 = problem.robot.inverse_side_view(x, z, 2)
    return np.array([s1, w1, s2, w2])


def path_joints(problem: Problem, path: np.ndarray) -> np.ndarray:
    """Joint values (K, 4) along a side-view grasp path (K, 2), both hands alike.

    Raises:
        ReachError: A point of the path is out of reach, naming the problem file.
    """
    try:
        return np.array([joints_alike(problem, x, z) for x, z in path])
    except ReachError as exc:
        raise ReachError(
            f"{problem.source}: the grasp path leaves the robot's reach: {exc}"
        ) from None


def profile_curve(profile: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A smooth curve through the profile's joints at joint index ``u`` (0 = c_1), (len(u), 2).

    Centripetal-free, uniform Catmull-Rom: cubic between consecutive joints, through each joint
    at integer ``u``, with a continuous tangent, so a hand moving along it has a finite
    acceleration everywhere (a polyline would turn its velocity in an instant at each joint).
    The end tangents are one-sided.
    """
    P = np.asarray(profile, float)
    n = len(P)
    u = np.clip(np.asarray(u, float), 0.0, n - 1.0)
    k = np.minimum(np.floor(u).astype(int), n - 2)
    s = (u - k)[:, None]
    tangent = np.empty_like(P)
    tangent[1:-1] = 0.5 * (P[2:] - P[:-2])
    tangent[0] = P[1] - P[0]
    tangent[-1] = P[-1] - P[-2]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * P[k] + h10 * tangent[k] + h01 * P[k + 1] + h11 * tangent[k + 1]


def paper_grasp_path(problem: Problem, profile: np.ndarray, T: float, t: np.ndarray) -> np.ndarray:
    """The paper's grasp path (Section IV-E, Eq. 7) at times ``t``: (len(t), 2) (m).

    From c_N at t = 0 to c_1 at t = T, "linearly" in time: the joint index along the profile
    falls at a constant rate, ``u(t) = (N - 1)(1 - t / T)``, on the smooth curve
    :func:`profile_curve` (so the grasp passes joint i's target when the model's delay puts
    joint i's raw point there, exactly when ``lambda = T / ((N - 1) l)``). Raised by foldopt's
    gravity compensation ``kappa g (T - t)^2 / 2``, the drop the model's ``sag`` term gives a
    raw point the hand left ``T - t`` before the stop.
    """
    cloth = problem.cloth
    tc = np.clip(t, 0.0, T)
    pts = profile_curve(profile, (len(profile) - 1) * (1.0 - tc / T))
    pts[:, 1] += cloth.sag * 0.5 * cloth.gravity * (T - tc) ** 2
    # the curve between reachable joints can bulge out of reach: keep it in
    return clip_to_reach(problem, pts)


def check_start(problem: Problem, start: np.ndarray) -> np.ndarray:
    """Joint values at the start grasp point, or a :class:`ReachError` naming it."""
    try:
        return joints_alike(problem, *start)
    except ReachError as exc:
        raise ReachError(f"{problem.source}: start grasp point: {exc}") from None
