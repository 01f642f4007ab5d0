"""The pull-and-swing family with a second wrist knot (`[search] family = "pull-swing-return"`)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foldopt import ProblemError, problem_from_string
from foldopt.foldsearch import (
    FAMILIES,
    PARAMETERS,
    InfeasibleMotionError,
    family_of,
    start_of,
)
from foldopt.foldsearch.family import RETURN_PARAMETERS
from foldopt.foldsearch.start import default_start
from foldopt.trajectory import check_limits

from ..helpers import FOLD_TOML as FOLD

RETURN = FOLD + '[search]\nfamily = "pull-swing-return"\n'


@pytest.fixture(scope="module")
def families():
    return family_of(problem_from_string(FOLD)), family_of(problem_from_string(RETURN))


def test_the_families_parameters(families):
    base, ret = families
    assert base.parameters == PARAMETERS == FAMILIES["pull-swing"] and not base.has_return
    assert ret.parameters == PARAMETERS + RETURN_PARAMETERS and ret.has_return
    assert ret.dimension == 11
    lim = problem_from_string(FOLD).robot.limits
    # the second knot anywhere in the wrist's range, a ratio of its acceleration, a pause
    assert ret.lower[8] == lim.lower[1] and ret.upper[8] == lim.upper[1]
    assert ret.upper[10] == pytest.approx(0.2)
    assert np.array_equal(ret.lower[:8], base.lower) and np.array_equal(ret.upper[:8], base.upper)


@given(st.lists(st.floats(0, 1), min_size=8, max_size=8), st.floats(0, 1), st.floats(0, 1))
@settings(max_examples=40, deadline=None)
def test_a_return_to_where_the_wrist_is_is_the_pull_and_swing_motion(families, unit, a, d):
    """Contains the other family exactly: a second knot at the first's angle, without a pause,
    moves nothing and takes no time, whatever its ramps; a pause only lengthens the wrist's
    time (T continuous in the parameters)."""
    base, ret = families
    p = base.from_unit(unit)
    q = np.r_[p, p[4], ret.from_unit(np.r_[unit, 0.0, a, 0.0])[9], 0.0]
    try:
        expected = base.trajectory(p)
    except InfeasibleMotionError:
        with pytest.raises(InfeasibleMotionError):
            ret.trajectory(q)
        return
    got = ret.trajectory(q)
    assert np.array_equal(got.t, expected.t) and np.array_equal(got.q, expected.q)
    paused = np.r_[q[:10], 0.2 * d]
    assert ret.wrist_time_s(paused) == pytest.approx(ret.wrist_time_s(q) + 0.2 * d, abs=1e-12)
    nearly = np.r_[q[:8], q[8] + 1e-9, q[9], 0.0]  # a return of 1 nrad: T does not jump
    assert ret.wrist_time_s(nearly) == pytest.approx(ret.wrist_time_s(q), abs=1e-3)


@given(st.lists(st.floats(0, 1), min_size=11, max_size=11))
@settings(max_examples=60, deadline=None)
def test_every_motion_with_a_return_is_within_the_limits(families, unit):
    _, ret = families
    p = ret.from_unit(unit)
    try:
        traj = ret.trajectory(p)
    except InfeasibleMotionError as exc:
        assert exc.duration_s > ret.longest_s
        return
    assert check_limits(traj, problem_from_string(RETURN).robot.limits).ok
    q = traj.q
    assert np.allclose(q[0], ret.start, atol=1e-12)
    assert q[-1, 0] == pytest.approx(p[0], abs=1e-9)
    assert q[-1, 1] == pytest.approx(p[8], abs=1e-9)  # the wrist ends at its second knot
    assert np.array_equal(q[:, :2], q[:, 2:])
    assert ret.wrist_time_s(p) <= traj.duration_s + 1e-9


def test_the_wrist_rests_at_its_first_knot_for_the_pause(families):
    _, ret = families
    # a quarter turn up, a 50 ms pause, then back by 0.4 rad
    p = np.array([0.15, 0.6, 0.3, 1.0, 1.2, 0.6, 0.3, 0.0, 0.8, 0.5, 0.05])
    traj = ret.trajectory(p)
    _, first = ret.moves(p)
    delay, second = ret.wrist_return(p)
    assert delay == 0.05 and second.distance == pytest.approx(0.8 - 1.2)
    t1 = first.duration_s  # wrist_timing 0: the wrist starts at once
    resting = (traj.t > t1 + 1e-3) & (traj.t < t1 + delay - 1e-3)
    assert resting.sum() >= 45
    assert np.allclose(traj.q[resting, 1], 1.2, atol=1e-12)
    assert ret.wrist_time_s(p) == pytest.approx(t1 + delay + second.duration_s)


def test_a_pull_and_swing_start_starts_the_return_family_without_a_return(families):
    _, ret = families
    given_ = dict(zip(PARAMETERS, [-0.1, 0.7, 0.3, 0.9, -0.8, 0.6, 0.3, 0.5], strict=True))
    p = ret.from_unit(start_of(ret, given_, "here"))
    assert p[8] == pytest.approx(-0.8) and p[10] == 0.0  # the knot at the first: no return
    base = family_of(problem_from_string(FOLD))
    assert np.array_equal(ret.trajectory(p).q, base.trajectory(p[:8]).q)
    assert ret.from_unit(default_start(ret))[8] == pytest.approx(
        ret.from_unit(default_start(ret))[4]
    )
    with pytest.raises(ProblemError, match="wrist_end_rad = 'up' is not a finite number"):
        start_of(ret, given_ | {"wrist_end_rad": "up"}, "here")
    with pytest.raises(ProblemError, match="lacks wrist_return_accel"):
        start_of(ret, given_ | {"wrist_return_rad": 0.0}, "here")
    # a fold with a return does not start the family without one (it would drop the return)
    with_return = given_ | {"wrist_return_rad": 0.0, "wrist_return_accel": 0.3}
    with pytest.raises(ProblemError, match="has a second wrist knot"):
        start_of(base, with_return | {"wrist_return_delay_s": 0.0}, "here")
    no_knot = given_ | {"wrist_return_rad": -0.8, "wrist_return_accel": 0.3}
    assert np.allclose(base.from_unit(start_of(base, no_knot, "here")), p[:8])


def test_a_bad_family_is_a_one_line_error_naming_the_key():
    with pytest.raises(ProblemError, match="family") as err:
        problem_from_string(FOLD + '[search]\nfamily = "flick"\n')
    assert "\n" not in str(err.value)
    with pytest.raises(ProblemError, match="unknown parameter 'wrist_return_rad'"):
        family_of(problem_from_string(FOLD), upper={"wrist_return_rad": 0.5})
