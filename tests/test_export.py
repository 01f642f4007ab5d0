"""Export for a robot's controller: each format reads back into the ROS 2 message with every
field and the trajectory's values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from foldopt import DataError, Trajectory, write_trajectory
from foldopt.cli import main
from foldopt.export import BAG_TOPIC, export_trajectory, rates
from foldopt.robot import JOINT_NAMES
from foldopt.trajectory import min_jerk

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
MSGTYPE = "trajectory_msgs/msg/JointTrajectory"


def motion() -> Trajectory:
    t = np.arange(201) / 1000.0
    s = min_jerk(t / 0.2)
    q = np.column_stack([0.1 - 0.2 * s, 0.5 - 1.0 * s, 0.1 - 0.2 * s, 0.5 - 1.0 * s])
    return Trajectory(t, q)


def _from_data(data: dict):
    """The typestore's message from plain data, every field given (a missing one raises)."""
    types = TYPESTORE.types
    Point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    Duration = types["builtin_interfaces/msg/Duration"]
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](**data["header"]["stamp"]),
        frame_id=data["header"]["frame_id"],
    )
    points = [
        Point(
            positions=np.asarray(p["positions"], float),
            velocities=np.asarray(p["velocities"], float),
            accelerations=np.asarray(p["accelerations"], float),
            effort=np.asarray(p["effort"], float),
            time_from_start=Duration(**p["time_from_start"]),
        )
        for p in data["points"]
    ]
    fields = {f.name for f in dataclasses.fields(types[MSGTYPE])} - {"__msgtype__"}
    assert set(data) == fields
    point_fields = {f.name for f in dataclasses.fields(Point)} - {"__msgtype__"}
    assert all(set(p) == point_fields for p in data["points"])
    return types[MSGTYPE](header=header, joint_names=data["joint_names"], points=points)


def _check(msg, traj: Trajectory) -> None:
    v, a = rates(traj)
    assert list(msg.joint_names) == list(JOINT_NAMES)
    assert len(msg.points) == traj.t.size
    for k, p in enumerate(msg.points):
        assert np.array_equal(p.positions, traj.q[k])
        assert np.array_equal(p.velocities, v[k]) and np.array_equal(p.accelerations, a[k])
        ns = p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
        assert ns == round(traj.t[k] * 1e9)


def test_rates_are_exact_for_a_constant_acceleration():
    t = np.arange(11) * 0.01
    q = np.tile((1.5 * t**2)[:, None], (1, 4))
    v, a = rates(Trajectory(t, q))
    # central differences of a quadratic are exact inside; the robot is at rest outside
    assert np.allclose(v[1:-1, 0], 3.0 * t[1:-1], rtol=0, atol=1e-12)
    assert np.allclose(a[1:-1, 0], 3.0, rtol=0, atol=1e-9)


def test_ros2_goal_reads_back_into_the_message(tmp_path):
    traj = motion()
    path = export_trajectory(traj, "ros2", tmp_path / "goal.yaml")
    goal = yaml.safe_load(path.read_text())
    assert set(goal) == {"trajectory"}
    msg = _from_data(goal["trajectory"])
    again = TYPESTORE.deserialize_cdr(TYPESTORE.serialize_cdr(msg, MSGTYPE), MSGTYPE)
    _check(again, traj)


def test_bag_holds_the_message(tmp_path):
    traj = motion()
    export_trajectory(traj, "bag", tmp_path / "bag")
    export_trajectory(traj, "bag", tmp_path / "bag")  # replaced whole, not refused
    with Reader(tmp_path / "bag") as reader:
        (connection,) = reader.connections
        assert (connection.topic, connection.msgtype) == (BAG_TOPIC, MSGTYPE)
        messages = list(reader.messages())
    assert len(messages) == 1
    _check(TYPESTORE.deserialize_cdr(messages[0][2], MSGTYPE), traj)
    assert [p.name for p in tmp_path.iterdir()] == ["bag"]  # no staging folder left


def test_csv_has_the_rates(tmp_path):
    traj = motion()
    path = export_trajectory(traj, "csv", tmp_path / "t.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header[:5] == ["t", *JOINT_NAMES] and header[5] == "slider_1_velocity"
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    v, a = rates(traj)
    expected = np.column_stack([traj.t, traj.q, v, a])
    # ten significant digits
    assert np.allclose(data, expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())


def test_bad_exports_are_one_line_errors(tmp_path, capsys):
    plan = tmp_path / "plan"
    plan.mkdir()
    write_trajectory(motion(), plan / "trajectory.csv")
    with pytest.raises(DataError, match="unknown export format 'ros1'"):
        export_trajectory(motion(), "ros1", tmp_path / "x")
    assert main(["export", str(plan), "--format", "ros2", "-o", str(tmp_path / "no" / "g")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no folder" in err[0]
    assert main(["export", str(tmp_path / "none"), "--format", "csv", "-o", "x.csv"]) == 1
    assert "no such plan folder" in capsys.readouterr().err
    assert main(["export", str(plan), "--format", "bag", "-o", str(tmp_path / "b")]) == 0
    assert "JointTrajectory" in capsys.readouterr().out


def test_an_unknown_format_on_the_command_line_is_one_line(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "g.yaml"
    argv = ["export", str(tmp_path), "--format", "ros1", "-o", str(out)]
    res = subprocess.run(
        [sys.executable, "-m", "foldopt.cli", *argv], capture_output=True, text=True
    )
    assert res.returncode == 2
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'ros1'" in err[0] and not out.exists()
