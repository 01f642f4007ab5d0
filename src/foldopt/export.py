"""A plan's trajectory for a robot's controller: ROS 2 goal YAML, a rosbag2, or CSV.

Every format carries, per sample, the positions (m, rad), velocities (m/s, rad/s) and
accelerations (m/s^2, rad/s^2) of the four joints, in the URDF's joint names
(:data:`foldopt.robot.JOINT_NAMES`), and the time from the start of the motion. The rates are
the finite differences the limit checks measure (:func:`foldopt.trajectory.sample_rates`, the
robot at rest before and after): a sample's velocity is the mean of the two interval
velocities around it, its acceleration the difference of those two over a sample step.

- ``ros2``: a ``control_msgs/action/FollowJointTrajectory`` goal as YAML, its ``trajectory``
  a ``trajectory_msgs/msg/JointTrajectory`` (``ros2 action send_goal <action>
  control_msgs/action/FollowJointTrajectory "$(cat FILE)"``);
- ``bag``: the same ``JointTrajectory`` as one message of a rosbag2 (a folder, SQLite 3
  storage, CDR serialised by ``rosbags``' ROS 2 Humble typestore) on the topic
  :data:`BAG_TOPIC`;
- ``csv``: ``t`` then each joint's position, ``<joint>_velocity`` and
  ``<joint>_acceleration`` columns.

Each output is written whole or not at all (a temporary file or folder, then renamed).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .errors import DataError
from .robot import JOINT_NAMES
from .trajectory import Trajectory, sample_rates
from .util import atomic_write_text

__all__ = ["BAG_TOPIC", "FORMATS", "export_trajectory", "joint_trajectory", "rates"]

#: The formats :func:`export_trajectory` writes.
FORMATS = ("ros2", "bag", "csv")
#: The topic of the bag's message.
BAG_TOPIC = "/joint_trajectory"


def rates(trajectory: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations (K, 4) at the samples (module docstring)."""
    v, a = sample_rates(trajectory.t, trajectory.q, at_rest=True)  # (K + 1, 4), (K, 4)
    return 0.5 * (v[:-1] + v[1:]), a


def _duration(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def joint_trajectory(trajectory: Trajectory) -> dict:
    """The ``trajectory_msgs/msg/JointTrajectory`` as plain data (field names as in ROS 2)."""
    v, a = rates(trajectory)
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": list(JOINT_NAMES),
        "points": [
            {
                "positions": [float(x) for x in q],
                "velocities": [float(x) for x in vk],
                "accelerations": [float(x) for x in ak],
                "effort": [],
                "time_from_start": _duration(float(t)),
            }
            for t, q, vk, ak in zip(trajectory.t, trajectory.q, v, a, strict=True)
        ],
    }


def _ros2_yaml(trajectory: Trajectory) -> str:
    import yaml

    goal = {"trajectory": joint_trajectory(trajectory)}
    return yaml.safe_dump(goal, sort_keys=False, default_flow_style=None, width=1000)


def _csv(trajectory: Trajectory) -> str:
    v, a = rates(trajectory)
    header = ["t", *JOINT_NAMES]
    header += [f"{n}_velocity" for n in JOINT_NAMES] + [f"{n}_acceleration" for n in JOINT_NAMES]
    rows = np.column_stack([trajectory.t, trajectory.q, v, a])
    lines = [",".join(header)] + [",".join(f"{x:.10g}" for x in row) for row in rows]
    return "\n".join(lines) + "\n"


def _message(trajectory: Trajectory, typestore):
    """The ``JointTrajectory`` as the typestore's message object."""
    types = typestore.types
    Time, Duration = types["builtin_interfaces/msg/Time"], types["builtin_interfaces/msg/Duration"]
    Header = types["std_msgs/msg/Header"]
    Point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    data = joint_trajectory(trajectory)
    points = [
        Point(
            positions=np.asarray(p["positions"], float),
            velocities=np.asarray(p["velocities"], float),
            accelerations=np.asarray(p["accelerations"], float),
            effort=np.zeros(0),
            time_from_start=Duration(**p["time_from_start"]),
        )
        for p in data["points"]
    ]
    return types["trajectory_msgs/msg/JointTrajectory"](
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
        joint_names=data["joint_names"],
        points=points,
    )


def _write_bag(trajectory: Trajectory, path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_HUMBLE)
    msgtype = "trajectory_msgs/msg/JointTrajectory"
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}-", dir=path.parent))
    bag = stage / path.name
    try:
        with Writer(bag, version=9) as writer:
            connection = writer.add_connection(BAG_TOPIC, msgtype, typestore=typestore)
            raw = typestore.serialize_cdr(_message(trajectory, typestore), msgtype)
            writer.write(connection, 0, raw)
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        os.replace(bag, path)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def export_trajectory(trajectory: Trajectory, fmt: str, path: str | Path) -> Path:
    """Write ``trajectory`` for a robot's controller in format ``fmt`` (:data:`FORMATS`).

    Raises:
        DataError: An unknown format, a trajectory that is not uniformly sampled from t = 0,
            or a folder that does not exist for the output.
    """
    path = Path(path)
    if fmt not in FORMATS:
        raise DataError(f"{path}: unknown export format {fmt!r} (one of {', '.join(FORMATS)})")
    t = np.asarray(trajectory.t, float)
    if t.size < 2 or abs(t[0]) > 1e-12 or not np.all(np.diff(t) > 0) or not math.isfinite(t[-1]):
        raise DataError(f"{path}: the trajectory must start at t = 0 and increase")
    if not path.parent.is_dir():
        raise DataError(f"{path}: no folder {path.parent} to write into")
    if fmt == "bag":
        _write_bag(trajectory, path)
    else:
        atomic_write_text(path, _ros2_yaml(trajectory) if fmt == "ros2" else _csv(trajectory))
    return path
