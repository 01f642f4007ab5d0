"""Joint trajectories: the CSV format, reading, writing, and limit checks.

Format (one row per sample, ``t`` strictly increasing from 0)::

    t,slider_1,wrist_1,slider_2,wrist_2[,r1_x,r1_y,r1_z,r2_x,r2_y,r2_z]

in s, m, rad, m, rad and, for the optional grasp points, m.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import TrajectoryError
from .robot import JOINT_NAMES, Limits, Robot
from .util import atomic_write_text

JOINT_COLUMNS: tuple[str, ...] = ("t",) + JOINT_NAMES
GRASP_COLUMNS: tuple[str, ...] = ("r1_x", "r1_y", "r1_z", "r2_x", "r2_y", "r2_z")


@dataclass(frozen=True)
class Trajectory:
    """A sampled joint trajectory.

    Attributes:
        t: Sample times (s), shape (K,), strictly increasing, ``t[0] = 0``.
        q: Joint values (m, rad) in :data:`~foldopt.robot.JOINT_NAMES` order, shape (K, 4).
        grasp: Grasp points (m), shape (K, 2, 3), or None when not known.
    """

    t: np.ndarray
    q: np.ndarray
    grasp: np.ndarray | None = None

    def __post_init__(self):
        t, q = np.asarray(self.t, float), np.asarray(self.q, float)
        if t.ndim != 1 or len(t) < 2:
            raise TrajectoryError("trajectory: needs at least two samples")
        if q.shape != (len(t), 4):
            raise TrajectoryError(f"trajectory: q must be ({len(t)}, 4), got {q.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise TrajectoryError("trajectory: NaN or infinite value")
        if np.any(np.diff(t) <= 0):
            k = int(np.nonzero(np.diff(t) <= 0)[0][0]) + 1
            raise TrajectoryError(f"trajectory: t is not strictly increasing at sample {k}")
        if abs(t[0]) > 1e-9:
            raise TrajectoryError(
                f"trajectory: t must start at 0 (the start of the motion), got {t[0]}"
            )

    @property
    def duration_s(self) -> float:
        """T (s)."""
        return float(self.t[-1])

    def velocities(self) -> np.ndarray:
        """Joint speeds (m/s, rad/s), shape (K, 4), by central differences (one-sided at ends)."""
        return np.gradient(self.q, self.t, axis=0)

    def accelerations(self) -> np.ndarray:
        """Joint accelerations (m/s^2, rad/s^2), shape (K, 4), by differences of velocities."""
        return np.gradient(self.velocities(), self.t, axis=0)

    def with_grasp(self, robot: Robot) -> Trajectory:
        """The same trajectory with grasp points from the robot's kinematics."""
        return Trajectory(self.t, self.q, robot.grasp_points_batch(self.q))


@dataclass(frozen=True)
class LimitReport:
    """How a trajectory sits against the limits (ratios are largest |value| / limit)."""

    position_ok: bool
    max_speed_ratio: float
    max_accel_ratio: float
    worst_speed_joint: str
    worst_accel_joint: str
    limits: Limits = field(repr=False, compare=False)  # the limits checked

    @property
    def ok(self) -> bool:
        """Every limit met (ratios <= 1 with a 1e-6 allowance for rounding)."""
        return (
            self.position_ok
            and self.max_speed_ratio <= 1 + 1e-6
            and self.max_accel_ratio <= 1 + 1e-6
        )


def min_jerk(s):
    """The minimum-jerk blend ``10 s^3 - 15 s^4 + 6 s^5`` from 0 to 1 over ``s`` in [0, 1]
    (clipped outside): zero speed and acceleration at both ends."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def sample_rates(t: np.ndarray, q: np.ndarray, at_rest: bool = True):
    """Speeds and accelerations of samples ``q`` (K, ...) at times ``t`` (K,) by finite
    differences, as the robot's controller sees them: (K - 1 or K + 1, ...) and (one fewer,
    ...). With ``at_rest`` the samples are padded by one at rest before the start and after
    the end. Linear in ``q``."""
    t, q = np.asarray(t, float), np.asarray(q, float)
    if at_rest:
        dt0, dt1 = t[1] - t[0], t[-1] - t[-2]
        q = np.concatenate([q[:1], q, q[-1:]])
        t = np.r_[t[0] - dt0, t, t[-1] + dt1]
    shape = (-1,) + (1,) * (q.ndim - 1)
    v = np.diff(q, axis=0) / np.diff(t).reshape(shape)
    tm = 0.5 * (t[1:] + t[:-1])
    if len(tm) < 2:
        return v, np.zeros((1,) + q.shape[1:])
    return v, np.diff(v, axis=0) / np.diff(tm).reshape(shape)


def check_limits(traj: Trajectory, limits: Limits, at_rest: bool = True) -> LimitReport:
    """Compare a trajectory's samples with ``limits``.

    Speeds and accelerations come from finite differences of the samples (the robot's
    controller sees these), so they are what a 1 kHz trajectory really asks of the joints.
    With ``at_rest`` the robot holds still one sample before the start and one after the end
    (hands start and end at rest), so a trajectory that starts or stops with a jump in speed
    shows that jump as the acceleration it is.
    """
    q = traj.q
    pos_ok = bool(np.all(q >= limits.lower - 1e-9) and np.all(q <= limits.upper + 1e-9))
    v, a = sample_rates(traj.t, q, at_rest)
    sv = np.abs(v).max(axis=0) / limits.velocity
    sa = np.abs(a).max(axis=0) / limits.acceleration
    return LimitReport(
        pos_ok,
        float(sv.max()),
        float(sa.max()),
        JOINT_NAMES[int(sv.argmax())],
        JOINT_NAMES[int(sa.argmax())],
        limits,
    )


def check_positions(traj: Trajectory, limits: Limits, where: str = "trajectory") -> None:
    """Raise :class:`TrajectoryError` naming the first joint and sample beyond its range."""
    for k, name in enumerate(JOINT_NAMES):
        bad = np.nonzero(
            (traj.q[:, k] < limits.lower[k] - 1e-9) | (traj.q[:, k] > limits.upper[k] + 1e-9)
        )[0]
        if bad.size:
            s = int(bad[0])
            raise TrajectoryError(
                f"{where}: {name} = {traj.q[s, k]:.6g} at t = {traj.t[s]:.4f} s is beyond its "
                f"limits [{limits.lower[k]:.4g}, {limits.upper[k]:.4g}]"
            )


def read_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory CSV (see the module docstring).

    Raises:
        TrajectoryError: Missing or binary file, missing column, unparsable or NaN value,
            non-increasing t.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot read trajectory ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise TrajectoryError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8); a trajectory is a CSV"
        ) from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise TrajectoryError(f"{path}: empty trajectory file")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in JOINT_COLUMNS if c not in header]
    if missing:
        raise TrajectoryError(f"{path}: missing column(s) {', '.join(missing)}")
    has_grasp = all(c in header for c in GRASP_COLUMNS)
    partial = [c for c in GRASP_COLUMNS if c in header]
    if partial and not has_grasp:
        raise TrajectoryError(f"{path}: grasp columns must be all of {', '.join(GRASP_COLUMNS)}")
    cols = list(JOINT_COLUMNS) + (list(GRASP_COLUMNS) if has_grasp else [])
    idx = [header.index(c) for c in cols]
    data = np.empty((len(rows) - 1, len(cols)))
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TrajectoryError(
                f"{path}: line {r} has {len(row)} fields, header has {len(header)}"
            )
        for c, i in enumerate(idx):
            try:
                data[r - 2, c] = float(row[i])
            except ValueError:
                raise TrajectoryError(
                    f"{path}: line {r}, column {cols[c]}: not a number ({row[i]!r})"
                ) from None
            if not math.isfinite(data[r - 2, c]):
                raise TrajectoryError(f"{path}: line {r}, column {cols[c]}: NaN or infinite")
    try:
        return Trajectory(
            data[:, 0], data[:, 1:5], data[:, 5:11].reshape(-1, 2, 3) if has_grasp else None
        )
    except TrajectoryError as exc:
        raise TrajectoryError(f"{path}: {str(exc).removeprefix('trajectory: ')}") from None


def trajectory_csv(traj: Trajectory) -> str:
    """The CSV text of a trajectory (grasp columns included when known)."""
    header = list(JOINT_COLUMNS) + (list(GRASP_COLUMNS) if traj.grasp is not None else [])
    cols = [traj.t[:, None], traj.q]
    if traj.grasp is not None:
        cols.append(traj.grasp.reshape(-1, 6))
    data = np.hstack(cols)
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.10g")
    return buf.getvalue()


def write_trajectory(traj: Trajectory, path: str | Path) -> None:
    """Write a trajectory CSV atomically."""
    atomic_write_text(Path(path), trajectory_csv(traj))
