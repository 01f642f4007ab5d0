"""Trajectory CSV: round trip and clear errors on bad files."""

from __future__ import annotations

import numpy as np
import pytest

from foldopt import Trajectory, TrajectoryError, read_trajectory, simulate, write_trajectory
from foldopt.trajectory import check_limits, min_jerk

from .helpers import make_problem


def _traj(K=101, T=0.4):
    t = np.linspace(0, T, K)
    s = min_jerk(t / T)
    q = np.column_stack([0.1 - 0.2 * s, 0.5 - s, 0.1 - 0.2 * s, 0.5 - s])
    return Trajectory(t, q)


def test_round_trip(tmp_path, paper_problem):
    tr = _traj().with_grasp(paper_problem.robot)
    write_trajectory(tr, tmp_path / "a.csv")
    back = read_trajectory(tmp_path / "a.csv")
    assert np.allclose(back.q, tr.q, atol=1e-9) and np.allclose(back.grasp, tr.grasp, atol=1e-9)


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,slider_1,wrist_1,slider_2\n0,0,0,0\n", "missing column"),
        ("t,slider_1,wrist_1,slider_2,wrist_2\n0,0,0,0,0\n0.1,0,nan,0,0\n", "NaN"),
        ("t,slider_1,wrist_1,slider_2,wrist_2\n0,0,0,0,0\n0,0,0,0,0\n", "not strictly"),
        ("t,slider_1,wrist_1,slider_2,wrist_2\n0,0,0,0,0\n0.1,0,abc,0,0\n", "not a number"),
        ("t,slider_1,wrist_1,slider_2,wrist_2\n0,0,0,0,0\n0.1,0,0\n", "has 3 fields"),
        ("t,slider_1,wrist_1,slider_2,wrist_2,r1_x\n0,0,0,0,0,0\n0.1,0,0,0,0,0\n", "all of"),
        ("t,slider_1,wrist_1,slider_2,wrist_2\n0.5,0,0,0,0\n0.6,0,0,0,0\n", "start at 0"),
        ("", "empty"),
    ],
)
def test_bad_files_are_clear_errors(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=match):
        read_trajectory(path)


def test_binary_file_is_a_one_line_error(tmp_path):
    path = tmp_path / "trajectory.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(TrajectoryError, match="not a text file .byte 0 is not UTF-8") as info:
        read_trajectory(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_joint_beyond_limits_is_an_error(paper_problem):
    tr = _traj()
    q = tr.q.copy()
    q[50, 1] = 2.0
    with pytest.raises(TrajectoryError, match=r"wrist_1 = 2 at t = 0\.2000 s is beyond"):
        simulate(paper_problem, Trajectory(tr.t, q))


def test_grasp_columns_must_agree_with_kinematics(paper_problem):
    tr = _traj().with_grasp(paper_problem.robot)
    g = tr.grasp.copy()
    g[10, 0, 2] += 0.01
    with pytest.raises(TrajectoryError, match="disagree"):
        simulate(paper_problem, Trajectory(tr.t, tr.q, g))


def test_limit_ratios_are_measured_on_the_samples():
    p = make_problem()
    t = np.linspace(0, 1, 1001)
    q = np.zeros((1001, 4))
    q[:, 0] = 0.3 * t  # 0.3 m/s on a 2 m/s slider
    rep = check_limits(Trajectory(t, q), p.robot.limits, at_rest=False)
    assert rep.max_speed_ratio == pytest.approx(0.15)
    assert rep.max_accel_ratio == pytest.approx(0.0, abs=1e-6)
    assert rep.ok
    # held at rest before and after: the speed jumps by 0.3 m/s within one 1 ms sample, 300
    # m/s^2 on a 50 m/s^2 slider
    rep = check_limits(Trajectory(t, q), p.robot.limits)
    assert rep.max_accel_ratio == pytest.approx(0.3 / 0.001 / 50, rel=1e-6)
    assert not rep.ok and rep.worst_accel_joint == "slider_1"
