"""Robot kinematics: symbolic CasADi FK equals Pinocchio; inverse kinematics round-trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foldopt import ProblemError, ReachError, load_robot

ROBOT = load_robot("dual_hand_slider", hand_spacing_m=0.38)
joint = st.tuples(
    st.floats(-0.4, 0.4),
    st.floats(-math.pi / 2, math.pi / 2),
    st.floats(-0.4, 0.4),
    st.floats(-math.pi / 2, math.pi / 2),
)


@settings(max_examples=60, deadline=None)
@given(joint)
def test_symbolic_fk_equals_pinocchio(q):
    q = np.array(q)
    sym = np.asarray(ROBOT.fk_function(q)).T
    assert np.allclose(sym, ROBOT.grasp_points(q), atol=1e-9)


def test_batch_fk_equals_pinocchio():
    rng = np.random.default_rng(1)
    Q = rng.uniform(ROBOT.limits.lower, ROBOT.limits.upper, size=(25, 4))
    batch = ROBOT.grasp_points_batch(Q)
    for k in range(len(Q)):
        assert np.allclose(batch[k], ROBOT.grasp_points(Q[k]), atol=1e-9)


def test_geometry_matches_the_issue():
    # at q = 0 the hands point along +x, grasp 0.2 m from the wrist axis, hand 2 offset by L
    r = ROBOT.grasp_points(np.zeros(4))
    assert np.allclose(r, [[0.2, 0, 0], [0.2, 0.38, 0]], atol=1e-12)
    assert ROBOT.hand_length_m(1) == pytest.approx(0.2)


def test_jacobian_matches_finite_differences():
    q = np.array([0.1, 0.4, -0.2, -0.3])
    J = ROBOT.grasp_jacobians(q)
    h = 1e-6
    for k in range(4):
        dq = np.zeros(4)
        dq[k] = h
        fd = (ROBOT.grasp_points(q + dq) - ROBOT.grasp_points(q - dq)) / (2 * h)
        assert np.allclose(J[:, :, k], fd, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.35, 0.35), st.floats(-1.5, 1.5), st.integers(1, 2))
def test_inverse_side_view_round_trips(slider, wrist, hand):
    q = np.zeros(4)
    q[2 * (hand - 1)], q[2 * (hand - 1) + 1] = slider, wrist
    r = ROBOT.grasp_points(q)[hand - 1]
    s, w = ROBOT.inverse_side_view(r[0], r[2], hand)
    assert s == pytest.approx(slider, abs=1e-9)
    assert w == pytest.approx(wrist, abs=1e-9)


def test_inverse_out_of_reach_names_the_point():
    with pytest.raises(ReachError, match=r"z=0\.3000"):
        ROBOT.inverse_side_view(0.1, 0.3)
    with pytest.raises(ReachError, match="beyond the joint limits"):
        ROBOT.inverse_side_view(0.9, 0.0)


def test_user_urdf_with_missing_names_is_rejected(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text('<robot name="r"><link name="world"/></robot>')
    with pytest.raises(ProblemError, match="missing joints"):
        load_robot(str(bad))
    with pytest.raises(ProblemError, match="neither a built-in"):
        load_robot("no_such_robot")


def test_user_urdf_keeps_its_own_spacing(tmp_path):
    from importlib import resources

    text = resources.files("foldopt").joinpath("data/dual_hand_slider.urdf").read_text()
    path = tmp_path / "wide.urdf"
    path.write_text(text.replace("HAND_SPACING", "0.5"))
    robot = load_robot(str(path), hand_spacing_m=0.1)
    assert robot.hand_spacing_m == pytest.approx(0.5)


def _builtin_text():
    from importlib import resources

    return resources.files("foldopt").joinpath("data/dual_hand_slider.urdf").read_text()


def test_a_wrist_turning_about_minus_y_is_rejected(tmp_path):
    path = tmp_path / "flipped.urdf"
    text = _builtin_text().replace("HAND_SPACING", "0.38")
    path.write_text(text.replace('<axis xyz="0 1 0"/>', '<axis xyz="0 -1 0"/>'))
    with pytest.raises(ProblemError, match=r"wrist_1 must turn about \+y"):
        load_robot(str(path))


def test_user_urdf_limits_are_the_defaults_and_problem_keys_override_them(tmp_path):
    from foldopt import load_problem

    text = _builtin_text().replace("HAND_SPACING", "0.38")
    text = text.replace(
        'lower="-0.4" upper="0.4" velocity="2.0"', 'lower="-0.1" upper="0.1" velocity="0.5"'
    )
    (tmp_path / "robot.xml").write_text(text)
    body = (
        "[cloth]\nrows = 5\ncols = 20\nlink = 0.02\n[motion]\nduration = 0.3\n"
        '[robot]\nmodel = "robot.xml"\n'
    )
    (tmp_path / "p.toml").write_text(body)
    p = load_problem(tmp_path / "p.toml")  # the URDF path is relative to the problem file
    assert p.robot.limits.upper[0] == pytest.approx(0.1)
    assert p.robot.limits.velocity[0] == pytest.approx(0.5)
    (tmp_path / "q.toml").write_text(body + "slider_velocity = 0.7\n")
    q = load_problem(tmp_path / "q.toml")
    assert q.robot.limits.velocity[[0, 2]].tolist() == [0.7, 0.7]
    assert q.robot.limits.upper[0] == pytest.approx(0.1)
    (tmp_path / "r.toml").write_text(body.replace("link = 0.02", "link = 0.02\nhand_spacing = 0.3"))
    with pytest.raises(ProblemError, match="hand_spacing = 0.3 m, but the URDF"):
        load_problem(tmp_path / "r.toml")
