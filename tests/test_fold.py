"""The fold phase (paper Section IV-F): what the physics of a ballistic, inextensible cloth says."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from foldopt import plots
from foldopt.cloth import ClothModel
from foldopt.errors import FoldoptError, TrajectoryError
from foldopt.fold import (
    LINK_TOL_M,
    FoldResult,
    fold_after,
    fold_phase,
    stop_velocities,
)
from foldopt.simulate import Simulation

from .helpers import make_problem

T_STOP = 0.4  # s


# ---------------------------------------------------------------- helpers
def line_motion(model: ClothModel, T=T_STOP, samples=401):
    """Paper-like motion (Eq. 7): both hands at speed 1/lambda along a line up and back, then stop.

    Returns hand_t (S,), hand_r (S, 2, 3), the stop cloth and the model's velocities there.
    """
    hand_t = np.linspace(0.0, T, samples)
    hand_r = np.zeros((samples, 2, 3))
    hand_r[:, 1, 1] = (model.cols - 1) * model.link_m
    direction = np.array([-0.6, 0.0, 0.8])
    hand_r += (hand_t / model.lam_s_per_m)[:, None, None] * direction
    stop = model.evaluate([T], hand_t, hand_r)[0]
    return hand_t, hand_r, stop, stop_velocities(model, hand_t, hand_r, T)


def energies(result: FoldResult, g: float):
    """Energy per unit joint mass (J/kg) of the free joints (rows 2..m) over each step.

    Returns (E_mid, E_end), shape (F-1,): kinetic energy of the step's mean velocity plus the
    potential at the step's midpoint (exactly constant in free flight), or at its end (the one
    an exact projection provably never increases; see the module docstring).
    """
    x = result.cloth[:, 1:]
    dt = np.diff(result.t)[:, None, None]
    kinetic = 0.5 * (np.diff(x, axis=0) ** 2).sum(-1) / dt**2
    e_mid = (kinetic + g * 0.5 * (x[1:, ..., 2] + x[:-1, ..., 2])).sum((1, 2))
    e_end = (kinetic + g * x[1:, ..., 2]).sum((1, 2))
    return e_mid, e_end


def noise_bound(result: FoldResult, g: float) -> float:
    """How much a step's energy can seem to grow from the solver's tolerance and round-off (J/kg).

    A taut column link ends within LINK_TOL_M of its limit, so a joint i rows down a column is
    placed to within ``i * LINK_TOL_M``; that moves a step's mean velocity u by up to
    ``2 i tol / dt`` and its kinetic energy by ``|u| 2 i tol / dt``, its potential by ``g i tol``.
    Plus 1e-13 relative round-off of the sums.
    """
    x = result.cloth[:, 1:]
    dt = float(np.diff(result.t).min())
    u_max = float(np.linalg.norm(np.diff(x, axis=0), axis=-1).max() / dt)
    rows = x.shape[1]
    per_joint = rows * LINK_TOL_M * (2 * u_max / dt + g)
    e_mid, _ = energies(result, g)
    return x[0].size / 3 * per_joint + 1e-13 * float(np.abs(e_mid).max())


def thrown(gravity, p0, v0, horizon=0.3, radius=0.03, dt=1e-3, link=0.1):
    """Two-row cloth: each hand holds one joint, thrown from ``hand + p0`` with ``v0``.

    Both columns move alike (mirror images across the plane between the hands, no y motion),
    so the lateral link keeps its length exactly and only the joint's own link can act; it is
    slack while the joint is within ``link`` of its hand.
    """
    model = ClothModel(2, 2, link, 1.0, gravity=gravity)
    hands = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    x0 = model.initial_shape(hands)
    x0[1] = hands + p0
    v = np.zeros_like(x0)
    v[1] = v0
    result = fold_phase(model, x0, v, hands, horizon, radius, dt, stop_time_s=T_STOP)
    return model, result


# ---------------------------------------------------------------- velocity at the stop
def test_stop_velocities_of_a_translating_cloth_are_the_hand_velocity():
    # hands at constant velocity V: every raw point is the hand's path delayed, so once every
    # delay has elapsed (T >= d_max) the raw cloth, and with it the corrected one (the
    # correction commutes with translation), translates rigidly at V
    model = ClothModel(6, 5, 0.02, 1.0)
    V = np.array([0.9, 0.0, 0.7])
    hand_t = np.linspace(0.0, 0.3, 301)
    hand_r = np.zeros((301, 2, 3))
    hand_r[:, 1, 1] = 4 * model.link_m
    hand_r += hand_t[:, None, None] * V
    assert model.delays_s.max() < 0.3 - 1e-3
    v = stop_velocities(model, hand_t, hand_r, 0.3)
    assert v.shape == (6, 5, 3)
    # round-off of positions (~1e-16 m) over 2h = 2e-5 s: 1e-11 m/s
    np.testing.assert_allclose(v, np.broadcast_to(V, v.shape), rtol=0, atol=1e-8)


# ---------------------------------------------------------------- the free phase
def test_a_cloth_at_rest_hanging_straight_down_stays_at_rest():
    for cols in (20, 5):  # even and odd: both lateral parities, a centre column
        model = ClothModel(20, cols, 0.02, 1.053)
        hands = np.array([[0.1, 0.0, 0.3], [0.1, (cols - 1) * 0.02, 0.3]])
        x0 = model.initial_shape(hands)
        r = fold_phase(model, x0, np.zeros_like(x0), hands, 0.5, 0.03, 1e-3)
        # gravity pulls every free joint down by g dt^2 = 1e-5 m a step; the column links,
        # taut and vertical, take it back exactly (one Newton step of a linear constraint)
        assert np.abs(r.cloth - x0).max() < 1e-12
        assert r.cloth.shape == (501, 20, cols, 3)


def test_a_joint_with_no_taut_link_follows_its_parabola_exactly():
    # rows: hand, a joint hanging at rest, and a free-end joint thrown upwards inside the
    # sphere of radius l around the joint above, so its link is slack until it reaches l
    link, g = 0.1, 9.81
    model = ClothModel(3, 2, link, 1.0, gravity=g)
    hands = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    x0 = model.initial_shape(hands)
    x0[2] = x0[1] + [0.03, 0.0, 0.02]
    v0 = np.zeros_like(x0)
    v0[2] = [-0.8, 0.0, 1.0]
    r = fold_phase(model, x0, v0, hands, 0.3, 0.03, 1e-3)
    tau = r.t - r.t[0]
    parabola = (
        x0[2][None]
        + v0[2][None] * tau[:, None, None]
        + 0.5 * np.array([0.0, 0.0, -g]) * tau[:, None, None] ** 2
    )
    slack = np.linalg.norm(parabola[:, 0] - x0[1, 0], axis=-1) < link
    free = np.flatnonzero(~slack)[0]  # first sample at which the link would have to pull
    assert 50 < free < 250  # a real flight, and then a real catch
    ok = slice(0, free)
    # Verlet's recursion is exact for a quadratic; what is left is round-off (positions ~0.1 m)
    assert np.abs(r.cloth[ok, 2] - parabola[ok]).max() < 1e-12
    # the joint above is not pulled: it hangs at rest (its own link is taut and vertical)
    assert np.abs(r.cloth[ok, 1] - x0[1]).max() < 1e-12
    # energy of the free flight: exactly constant for E_mid
    x = r.cloth[:free, 2, 0]
    e = 0.5 * (np.diff(x, axis=0) ** 2).sum(-1) / 1e-6 + g * 0.5 * (x[1:, 2] + x[:-1, 2])
    assert np.ptp(e) < 1e-10 * np.abs(e).max()
    # once caught, the link is never longer than l
    lon, _ = model.link_lengths(r.cloth)
    assert lon.max() <= link + LINK_TOL_M
    assert np.abs(r.cloth[free + 5, 2] - parabola[free + 5]).max() > 1e-4  # it did act


def test_energy_of_the_free_phase_never_grows():
    # a paper-like stop: taut and slack links, inconsistent model velocities, lateral sweeps
    model = ClothModel(10, 10, 0.02, 1.053)
    _, hand_r, stop, v = line_motion(model)
    r = fold_phase(model, stop, v, hand_r[-1], 0.5, 0.03, 1e-3, T_STOP)
    e_mid, e_end = energies(r, model.gravity)
    bound = noise_bound(r, model.gravity)
    assert bound < 1e-4  # the tolerance argument leaves the test something to say
    assert np.diff(e_mid).max() <= bound
    assert np.diff(e_end).max() <= bound
    # and it removes energy: 44 J/kg of the 218 (sum over 90 unit-mass joints) at 1 ms
    assert 20 < e_mid[0] - e_mid[-1] < 80


def test_the_step_damps_a_swinging_link_at_first_order_in_dt():
    # how much the projection removes from a motion that should keep its energy: a 2 cm
    # pendulum released at 60 degrees (both columns alike, lateral link constant)
    model = ClothModel(2, 2, 0.02, 1.0)
    hands = np.array([[0.0, 0.0, 0.0], [0.0, 0.02, 0.0]])
    x0 = model.initial_shape(hands)
    a = math.radians(60)
    x0[1, :, 0] = 0.02 * math.sin(a)
    x0[1, :, 2] = -0.02 * math.cos(a)
    lost = []
    for dt in (1e-3, 5e-4):
        r = fold_phase(model, x0, np.zeros_like(x0), hands, 0.5, 0.03, dt)
        e_mid, _ = energies(r, model.gravity)
        assert np.diff(e_mid).max() <= noise_bound(r, model.gravity)
        swing = e_mid[0] / 2 + model.gravity * 0.02  # above the bottom, per joint
        lost.append((e_mid[0] - e_mid[-1]) / 2 / swing)
    # measured 29 % and 16 % (module docstring): first order in dt
    assert 0.25 < lost[0] < 0.33
    assert 0.45 < lost[1] / lost[0] < 0.65


def test_hand_columns_keep_their_links_and_the_grasp_is_held():
    model = ClothModel(20, 20, 0.02, 1.053)
    _, hand_r, stop, v = line_motion(model)
    r = fold_phase(model, stop, v, hand_r[-1], 0.5, 0.03, 1e-3, T_STOP)
    assert r.t[0] == T_STOP and r.t[-1] == pytest.approx(T_STOP + 0.5, abs=1e-12)
    np.testing.assert_array_equal(r.cloth[0], stop)
    assert np.all(r.hands == hand_r[-1])
    assert np.all(r.cloth[:, 0] == stop[0])  # the grasped edge, hands included, is held
    lon, lat = model.link_lengths(r.cloth)
    hand_cols = lon[:, :, [0, -1]]
    assert hand_cols.max() <= model.link_m + 2 * LINK_TOL_M
    taut = np.abs(hand_cols - model.link_m) < 1e-9
    assert taut.mean() > 0.5  # mostly taut: the hand columns do carry the cloth
    # lateral links only approximately (docstring: worst 11 mm, mean 0.6 mm over the limit)
    limit = np.maximum(model.link_m, lat[0])
    excess = lat[:, 1:] - limit[None, 1:]
    assert excess.max() < 0.015
    assert np.maximum(excess[-1], 0).mean() < 1e-3
    # the free edge's distance is what the result says it is
    edge = r.cloth[:, -1]
    d = np.linalg.norm(edge[:, :, None] - r.hands[:, None], axis=-1).min(axis=(1, 2))
    np.testing.assert_allclose(r.distance_m, d, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- grasp timing
def test_grasp_timing_of_a_joint_thrown_past_the_hand_without_gravity():
    # straight line p(t) = p0 + v0 t: closest at t* = -p0.v0 / |v0|^2; the squared distance is
    # exactly quadratic, so the parabola through three samples finds it to round-off
    p0, v0 = np.array([0.06, 0.0, -0.03]), np.array([-0.5, 0.0, 0.4])
    _, r = thrown(0.0, p0, v0, radius=0.03)
    t_star = -p0 @ v0 / (v0 @ v0)
    assert r.grasp_time_s == pytest.approx(T_STOP + t_star, abs=1e-12)
    assert r.min_distance_m == pytest.approx(np.linalg.norm(p0 + v0 * t_star), abs=1e-12)
    assert r.captured
    # entry into the 30 mm sphere: |p0 + v0 t| = R, the earlier root; found by linear
    # interpolation of the distance between samples: error dt^2 |d''| / (8 |d'|) ~ 1e-7 s
    a, b, c = v0 @ v0, 2 * p0 @ v0, p0 @ p0 - 0.03**2
    t_in = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert r.capture_time_s == pytest.approx(T_STOP + t_in, abs=1e-6)
    _, missed = thrown(0.0, p0, v0, radius=0.01)  # passes at 14 mm
    assert not missed.captured and missed.capture_time_s is None
    assert missed.min_distance_m == pytest.approx(r.min_distance_m, abs=1e-15)


def test_grasp_timing_of_a_joint_thrown_past_the_hand_under_gravity():
    # p(t) = p0 + v0 t + g t^2 / 2; closest where p . p' = 0, a cubic in t
    g = 9.81
    p0, v0 = np.array([0.06, 0.0, -0.02]), np.array([-0.6, 0.0, 0.9])
    model, r = thrown(g, p0, v0)
    G = np.array([0.0, 0.0, -g])
    roots = np.roots([0.5 * G @ G, 1.5 * v0 @ G, v0 @ v0 + p0 @ G, p0 @ v0])
    roots = roots[np.abs(roots.imag) < 1e-12].real
    roots = roots[(roots > 0) & (roots < 0.3)]

    def dist(t):
        return float(np.linalg.norm(p0 + v0 * t + 0.5 * G * t * t))

    t_star = min(roots, key=dist)
    # the squared distance is quartic: the three-point parabola is off by O(dt^2):
    # 2.2e-6 s and 1.4e-8 m measured at dt = 1 ms
    assert r.grasp_time_s == pytest.approx(T_STOP + t_star, abs=1e-5)
    assert r.min_distance_m == pytest.approx(dist(t_star), abs=1e-7)
    assert r.captured and r.capture_time_s < r.grasp_time_s
    # the flight really was free up to the closest approach (the link slack)
    k = int(np.searchsorted(r.t, r.grasp_time_s))
    assert np.linalg.norm(r.cloth[:k, 1, 0] - r.hands[:k, 0], axis=-1).max() < model.link_m


def test_zero_horizon_gives_the_stop_alone():
    _, r = thrown(0.0, np.array([0.06, 0.0, -0.03]), np.array([-0.5, 0.0, 0.4]), horizon=0.0)
    assert r.t.shape == (1,) and r.cloth.shape == (1, 2, 2, 3)
    assert r.grasp_time_s == T_STOP and r.horizon_s == 0.0
    assert r.min_distance_m == pytest.approx(math.hypot(0.06, 0.03), abs=1e-15)


def test_as_dict_is_json_ready():
    _, r = thrown(0.0, np.array([0.06, 0.0, -0.03]), np.array([-0.5, 0.0, 0.4]))
    d = json.loads(json.dumps(r.as_dict()))
    assert set(d) == {
        "grasp_time_s",
        "min_distance_m",
        "captured",
        "capture_time_s",
        "capture_radius_m",
        "horizon_s",
    }
    assert d["captured"] is True and d["horizon_s"] == pytest.approx(0.3)


# ---------------------------------------------------------------- from a simulation
def test_fold_after_a_motion_uses_its_stop_and_a_bounded_sample_step():
    problem = make_problem(rows=8, cols=6, T=0.3, lam=1.0)
    model = problem.cloth
    hand_t = np.linspace(0.0, 0.3, 121)  # 2.5 ms samples
    hand_r = np.zeros((121, 2, 3))
    hand_r[:, 1, 1] = 5 * model.link_m
    hand_r += (hand_t / 0.3)[:, None, None] * np.array([-0.2, 0.0, 0.25])
    sim = Simulation(hand_t, model.evaluate(hand_t, hand_t, hand_r), hand_r)
    r = fold_after(
        model,
        sim.t,
        sim.hands,
        sim.cloth[-1],
        problem.fold.horizon_s,
        problem.fold.capture_radius_m,
    )
    # the fold step is the sample step, kept within [0.1, 1] ms: 2.5 ms samples fold at 1 ms
    np.testing.assert_allclose(np.diff(r.t), 1e-3, rtol=1e-9)
    assert r.t[0] == 0.3 and r.horizon_s == pytest.approx(0.5)
    np.testing.assert_array_equal(r.cloth[0], sim.cloth[-1])
    direct = fold_phase(
        model,
        sim.cloth[-1],
        stop_velocities(model, hand_t, hand_r, 0.3),
        hand_r[-1],
        0.5,
        0.03,
        1e-3,
        0.3,
    )
    np.testing.assert_array_equal(r.cloth, direct.cloth)
    assert r.as_dict() == direct.as_dict()


def test_the_fold_figure_is_written(tmp_path):
    _, r = thrown(9.81, np.array([0.06, 0.0, -0.02]), np.array([-0.6, 0.0, 0.9]))
    path = tmp_path / "fold.png"
    plots.fold_result(r, path)
    assert path.exists()


# ---------------------------------------------------------------- bad input
def _good():
    model = ClothModel(3, 2, 0.1, 1.0)
    hands = np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0]])
    x0 = model.initial_shape(hands)
    return model, x0, np.zeros_like(x0), hands


@pytest.mark.parametrize(
    "change",
    [
        {"stop_cloth": np.zeros((3, 3, 3))},
        {"stop_velocity": np.full((3, 2, 3), np.nan)},
        {"hands": np.zeros(3)},
        {"hands": np.array([[0.0, 0.0, 0.01], [0.0, 0.1, 0.0]])},  # off the grasped corner
        {"horizon_s": -0.1},
        {"horizon_s": math.nan},
        {"dt_s": 0.0},
        {"dt_s": -1e-3},
        {"capture_radius_m": 0.0},
        {"stop_time_s": math.inf},
    ],
)
def test_bad_fold_input_raises_a_foldopt_error(change):
    model, x0, v0, hands = _good()
    kwargs = {"stop_cloth": x0, "stop_velocity": v0, "hands": hands} | change
    with pytest.raises(TrajectoryError, match="fold phase"):
        fold_phase(model, **kwargs)


def test_bad_stop_velocity_input_raises_a_foldopt_error():
    model = ClothModel(3, 2, 0.1, 1.0)
    t = np.linspace(0.0, 0.2, 21)
    r = np.zeros((21, 2, 3))
    for args, kwargs in [
        ((t, r, 0.2), {"h": 0.0}),
        ((t, r[:, :1], 0.2), {}),
        ((t[::-1], r, 0.2), {}),
        ((np.where(t > 0.1, np.nan, t), r, 0.2), {}),
        ((t, r, math.nan), {}),
    ]:
        with pytest.raises(FoldoptError, match="stop velocities"):
            stop_velocities(model, *args, **kwargs)
    with pytest.raises(TrajectoryError, match="one sample"):
        fold_after(model, t[:1], r[:1], np.zeros((3, 2, 3)))
