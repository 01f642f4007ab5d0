"""Tests of the MuJoCo cloth simulation (foldopt.physics): what the physics must satisfy.

Simulations use small grids (5x4 to 8x8) and short horizons so the file runs in well under a minute.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from foldopt.errors import PhysicsError  # noqa: E402
from foldopt.physics import PhysicsRun, PhysicsSettings, simulate_cloth  # noqa: E402
from foldopt.physics.mujoco_engine import _Cloth  # noqa: E402

G = 9.81
N = 8  # grid of the motion tests: 8 x 8 joints, 0.2 m square
WIDTH = 0.2
LINK = WIDTH / (N - 1)
T_MOVE = 0.3  # s, min-jerk move: up 0.15 m and back (-x) 0.1 m
UP, BACK = 0.15, 0.10
HORIZON = 0.3  # s after the move
START = np.array([0.1, -0.1, 1.0])


def rest_grid(rows, cols, link, origin):
    """Rest position of joint (i, j): origin + [0, (j-1) link, -(i-1) link] (0-based arrays)."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return origin + np.stack([0 * i, j, -i], axis=-1) * link


def min_jerk_hands(cols, link, duration, up, back, dt=0.001):
    """Hand samples of a min-jerk move of both hands by [-back, 0, up] from START."""
    t = np.linspace(0.0, duration, round(duration / dt) + 1)
    s = t / duration
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = np.empty((t.size, 2, 3))
    pos[:, 0] = START
    pos[:, 1] = START + [0.0, (cols - 1) * link, 0.0]
    pos += (shape[:, None] * [-back, 0.0, up])[:, None, :]
    return t, pos


def link_strain(a, b, link):
    return np.linalg.norm(a - b, axis=-1) / link - 1.0


@pytest.fixture(scope="module")
def motion() -> PhysicsRun:
    """8x8 cloth, min-jerk move, sampled at every 0.5 ms step (exact discrete velocities)."""
    t, pos = min_jerk_hands(N, LINK, T_MOVE, UP, BACK)
    return simulate_cloth(N, N, LINK, t, pos, horizon_s=HORIZON, sample_dt_s=0.0005)


def test_settings_map_to_membrane_and_bending_stiffness():
    s = PhysicsSettings(poisson=0.3)
    # Y = E t and D = E t^3 / (12 (1 - nu^2)), the 2-D flex constants documented by MuJoCo.
    assert math.isclose(s.young_pa * s.thickness_m, s.membrane_stiffness, rel_tol=1e-12)
    d = s.young_pa * s.thickness_m**3 / (12 * (1 - s.poisson**2))
    assert math.isclose(d, s.bending_stiffness, rel_tol=1e-12)


def test_zero_bending_stiffness_is_a_pure_membrane():
    s = PhysicsSettings(bending_stiffness=0.0)
    assert math.isclose(s.young_pa * s.thickness_m, s.membrane_stiffness, rel_tol=1e-12)
    t, pos = min_jerk_hands(4, 0.05, 0.05, 0.02, 0.02)
    run = simulate_cloth(4, 4, 0.05, t, pos, PhysicsSettings(bending_stiffness=0.0, settle_s=0.02))
    assert np.all(np.isfinite(run.cloth))


@pytest.mark.parametrize("origin", [np.zeros(3), np.array([0.3, -0.2, 0.8])])
def test_initial_state_is_the_rest_grid(origin):
    # 5 rows x 3 cols (not square) so that a swapped or flipped vertex ordering would show.
    rows, cols, link = 5, 3, 0.05
    hand = np.stack([origin, origin + [0, (cols - 1) * link, 0]])[None]
    run = simulate_cloth(rows, cols, link, np.zeros(1), hand, PhysicsSettings(settle_s=0.0))
    assert run.cloth.shape == (1, rows, cols, 3) and run.t.tolist() == [0.0]
    expected = rest_grid(rows, cols, link, origin)
    np.testing.assert_allclose(run.cloth[0], expected, rtol=0, atol=1e-12)
    assert run.engine == "mujoco" and run.version


def test_qpos_readout_matches_mujoco_vertex_positions():
    import mujoco

    cloth = _Cloth(4, 6, 0.03, START, PhysicsSettings())
    assert math.isclose(cloth.model.body_mass[1:].sum(), 0.03, rel_tol=1e-12)  # mass lumped
    mujoco.mj_step(cloth.model, cloth.data, 200)
    mujoco.mj_forward(cloth.model, cloth.data)  # mj_kinematics alone leaves them stale
    vert = cloth.data.flexvert_xpos[cloth.index]
    np.testing.assert_allclose(cloth.positions(), vert, rtol=0, atol=1e-12)
    assert np.abs(vert - cloth.rest).max() > 1e-4  # it did move: the check is not void
    # Only the two grasped corners are (effectively) immovable inside a step.
    armature = cloth.model.dof_armature[cloth.qadr]
    assert np.all(armature[0, [0, -1]] >= 1e6) and armature.sum() == 6 * armature[0, 0, 0]
    before = cloth.data.qpos[cloth.corner_adr].copy()
    cloth.data.qvel[cloth.corner_adr] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]]  # m/s
    mujoco.mj_step(cloth.model, cloth.data)
    moved = cloth.data.qpos[cloth.corner_adr] - before
    step = cloth.model.opt.timestep
    np.testing.assert_allclose(moved, step * cloth.data.qvel[cloth.corner_adr], atol=1e-15)
    np.testing.assert_allclose(moved, [[0, 0, step], [-step, 0, 0]], rtol=0, atol=1e-12)


def test_without_gravity_the_cloth_stays_at_rest():
    # Rest lengths equal the link and the flat reference has no bending: no spurious forces.
    rows, cols, link = 5, 4, 0.05
    hand = np.repeat(np.stack([START, START + [0, (cols - 1) * link, 0]])[None], 2, axis=0)
    run = simulate_cloth(
        rows,
        cols,
        link,
        np.array([0.0, 0.001]),
        hand,
        PhysicsSettings(gravity=0.0, settle_s=0.05),
        horizon_s=0.1,
    )
    expected = rest_grid(rows, cols, link, START)
    np.testing.assert_allclose(
        run.cloth, np.broadcast_to(expected, run.cloth.shape), rtol=0, atol=1e-12
    )


def test_grasped_corners_follow_the_commanded_path(motion):
    # Corner qpos is overwritten with the commanded position after every step, so only
    # floating-point rounding (~1e-16 m) separates the two.
    np.testing.assert_allclose(motion.cloth[:, 0, [0, -1]], motion.hands, rtol=0, atol=1e-12)
    t, pos = min_jerk_hands(N, LINK, T_MOVE, UP, BACK)
    for h in range(2):
        for c in range(3):
            expected = np.interp(motion.t, t, pos[:, h, c])
            np.testing.assert_allclose(motion.hands[:, h, c], expected, rtol=0, atol=1e-15)
    assert motion.t[0] == 0 and math.isclose(motion.t[-1], T_MOVE + HORIZON, abs_tol=1e-12)


def test_corners_exact_with_sub_steps_and_uneven_samples():
    # 0.7 ms samples are not a multiple of the 0.5 ms step (two 0.35 ms steps each), and the
    # end time 0.2 + 0.0515 s is off the sample grid (a last, shorter interval).
    t, pos = min_jerk_hands(4, 0.05, 0.2, 0.1, 0.05)
    run = simulate_cloth(
        5, 4, 0.05, t, pos, PhysicsSettings(settle_s=0.05), horizon_s=0.0515, sample_dt_s=0.0007
    )
    assert math.isclose(run.t[-1], 0.2515, abs_tol=1e-12)
    assert np.all(np.diff(run.t) > 0) and np.diff(run.t).max() <= 0.0007 + 1e-12
    np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.hands[-1], pos[-1], rtol=0, atol=1e-15)  # held after the end


def test_cloth_with_hands_at_rest_hangs_straight_down():
    settings = PhysicsSettings()
    t = np.array([0.0, 0.001])
    hand = np.repeat(np.stack([START, START + [0, WIDTH, 0]])[None], 2, axis=0)
    run = simulate_cloth(N, N, LINK, t, hand, settings, horizon_s=0.5, sample_dt_s=0.01)
    dev = run.cloth - rest_grid(N, N, LINK, START)
    weight = settings.mass_kg * G
    # Linear 2-D elasticity: in-plane displacements scale as weight / membrane stiffness
    # (1.5e-4 m here) times a shape factor of a few (log-singular at the two point supports).
    scale = weight / settings.membrane_stiffness
    assert np.abs(dev[..., 1:]).max() < 10 * scale
    # Nothing rises: every joint sags (up to rounding).
    assert dev[..., 2].max() < 1e-9
    # Fewer supports mean more compliance: the mean sag is at least that of a sheet held along
    # its whole top edge, rho g H^2 / (3 Y) = W H / (3 Y w) (10 % allowance for the lumping).
    full_edge = weight * WIDTH / (3 * settings.membrane_stiffness * WIDTH)
    assert dev[..., 2].mean(axis=(1, 2)).max() < -0.9 * full_edge
    # The planar state is unstable (compression under the top edge buckles the almost bendless
    # sheet out of plane), but the buckle stays a few mm: 3.6 mm at equilibrium for this cloth,
    # 4.0 mm here while it still oscillates (no drag after the settle); allow 4 % of the width.
    assert np.abs(dev[..., 0]).max() < 0.04 * WIDTH


def test_edge_strain_stays_small_during_motion(motion):
    c = motion.cloth
    edge = link_strain(c[:, 0, 1:], c[:, 0, :-1], LINK)  # grasped edge
    hand1 = link_strain(c[:, 1:, 0], c[:, :-1, 0], LINK)  # column under hand 1
    hand2 = link_strain(c[:, 1:, -1], c[:, :-1, -1], LINK)  # column under hand 2
    worst = max(np.abs(edge).max(), np.abs(hand1).max(), np.abs(hand2).max())
    # The link at each corner carries about half the cloth's weight plus its inertial load,
    # spread over a width of about one link: m (g + a_max) / (2 Y L) = 0.6 % for this min-jerk
    # move (a_max = 5.77 d / T^2); allow 5x for stress concentration and dynamic overshoot.
    a_max = 5.7735 * math.hypot(UP, BACK) / T_MOVE**2
    estimate = (
        motion.settings.mass_kg * (G + a_max) / (2 * motion.settings.membrane_stiffness * LINK)
    )
    assert worst < 5 * estimate < 0.035
    assert worst > 0.1 * estimate  # the motion did load the cloth


def _membrane_energy(cloth, link):
    """Membrane energy (J) of positions cloth (K, rows, cols, 3) on MuJoCo's own triangles.

    MuJoCo's 2-D flex stretching energy per unit area is thickness * (mu tr(E^2) +
    lambda*/2 tr(E)^2) for the Green strain E of each linear triangle; with nu = 0 this is
    (Y / 2) |E|^2 with Y = E thickness, the membrane stiffness.
    """
    _, rows, cols, _ = cloth.shape
    model = _Cloth(rows, cols, link, START, PhysicsSettings())
    flat = np.empty(rows * cols, dtype=int)
    flat[model.index.ravel()] = np.arange(rows * cols)
    tri = flat[model.model.flex_elem.reshape(-1, 3)]  # triangles as grid indices
    rest = rest_grid(rows, cols, link, START).reshape(-1, 3)[:, 1:]
    r = np.stack([rest[tri[:, 1]] - rest[tri[:, 0]], rest[tri[:, 2]] - rest[tri[:, 0]]], -1)
    area = 0.5 * np.abs(np.linalg.det(r))
    x = cloth.reshape(cloth.shape[0], -1, 3)
    p = np.stack([x[:, tri[:, 1]] - x[:, tri[:, 0]], x[:, tri[:, 2]] - x[:, tri[:, 0]]], -1)
    f = p @ np.linalg.inv(r)
    green = 0.5 * (np.swapaxes(f, -1, -2) @ f - np.eye(2))
    stiffness = PhysicsSettings().membrane_stiffness
    return (0.5 * stiffness * (green**2).sum(axis=(-1, -2)) * area).sum(axis=-1)


def _bending_energy_bound(x, settings, link):
    """Upper estimate (J) of the bending energy of grid positions x (rows, cols, 3).

    Plate energy (D / 2)(k_rr^2 + k_cc^2 + 2 k_rc^2) per area with curvatures from second
    differences (their norms, which bound the normal components), doubled for the
    discretisation (MuJoCo uses a hinge model matching D k^2 / 2 for cylinders).
    """
    k_rr = np.linalg.norm(x[2:, 1:-1] - 2 * x[1:-1, 1:-1] + x[:-2, 1:-1], axis=-1) / link**2
    k_cc = np.linalg.norm(x[1:-1, 2:] - 2 * x[1:-1, 1:-1] + x[1:-1, :-2], axis=-1) / link**2
    k_rc = np.linalg.norm(x[2:, 2:] - x[2:, :-2] - x[:-2, 2:] + x[:-2, :-2], axis=-1) / link**2 / 4
    return settings.bending_stiffness * (k_rr**2 + k_cc**2 + 2 * k_rc**2).sum() * link**2


def test_energy_does_not_grow_after_the_hands_stop(motion):
    s, c, t = motion.settings, motion.cloth, motion.t
    assert s.poisson == 0 and s == PhysicsSettings()
    free = np.ones((N, N), dtype=bool)
    free[0, 0] = free[0, -1] = False
    m = s.mass_kg / N**2
    # Sampling at every step makes the backward difference the integrator's own velocity.
    v = np.diff(c[:, free], axis=0) / np.diff(t)[:, None, None]
    kinetic = 0.5 * m * (v**2).sum(axis=(1, 2))
    gravity = kinetic + m * s.gravity * c[1:, free, 2].sum(axis=1)  # at t[1:]
    total = gravity + _membrane_energy(c[1:], LINK)
    stop = np.searchsorted(t[1:], T_MOVE - 1e-9)
    assert kinetic[stop] > 1e-3  # the cloth is swinging at the stop
    # After the stop no work enters (the corners are still) and damping and the implicit
    # integrator only dissipate, so the total can rise by at most the bending energy stored at
    # the stop (not computed exactly here: bounded), plus rounding.
    bending = _bending_energy_bound(c[stop + 1], s, LINK)
    assert bending < 0.05 * kinetic[stop]  # the allowance is small
    assert np.max(total[stop:] - total[stop]) <= bending + 1e-9
    # Kinetic + gravitational energy alone can also take up the stored membrane energy.
    assert np.max(gravity[stop:] - gravity[stop]) <= total[stop] - gravity[stop] + bending + 1e-9
    assert total[-1] < total[stop] - 0.1 * kinetic[stop]  # and it does dissipate


def test_motion_converges_with_the_timestep(motion):
    # The discrete integrator is first order: halving the step moves the cloth's centre of mass
    # by well under 1 % of the 0.18 m move (about 1 mm measured). Individual joints of the
    # almost bendless, wrinkling cloth converge more slowly (a few mm; not asserted).
    t, pos = min_jerk_hands(N, LINK, T_MOVE, UP, BACK)
    fine = simulate_cloth(
        N,
        N,
        LINK,
        t,
        pos,
        PhysicsSettings(timestep_s=0.00025),
        horizon_s=HORIZON,
        sample_dt_s=0.0005,
    )
    com_fine = fine.cloth.mean(axis=(1, 2))
    com = motion.cloth.mean(axis=(1, 2))
    moving = motion.t <= T_MOVE + 1e-9
    gap = np.linalg.norm(com - com_fine, axis=-1)[moving].max()
    assert gap < 0.01 * math.hypot(UP, BACK)


def test_divergence_raises():
    # A hand that jumps 1 km in 1 ms leaves the cloth far behind: reported, not returned.
    t = np.array([0.0, 0.001])
    hand = np.repeat(np.stack([START, START + [0, 0.1, 0]])[None], 2, axis=0)
    hand[1] += [1000.0, 0, 0]
    with pytest.raises(PhysicsError, match="diverged"):
        simulate_cloth(3, 3, 0.05, t, hand, PhysicsSettings(settle_s=0.0))


def test_self_collision_and_progress_bar(capsys):
    t, pos = min_jerk_hands(4, 0.05, 0.05, 0.02, 0.02)
    settings = PhysicsSettings(self_collision=True, settle_s=0.02)
    run = simulate_cloth(4, 4, 0.05, t, pos, settings, horizon_s=0.02, progress=True)
    assert np.all(np.isfinite(run.cloth))
    np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    assert "MuJoCo cloth" in capsys.readouterr().err


def _good():
    t = np.array([0.0, 0.001])
    return t, np.repeat(np.stack([START, START + [0, 0.1, 0]])[None], 2, axis=0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(rows=1), "rows"),
        (dict(cols=2.0), "cols"),
        (dict(link_m=0.0), "link_m"),
        (dict(link_m=float("nan")), "link_m"),
        (dict(hand_t=np.array([0.0, 0.001, 0.002])), "shape"),
        (dict(hand_pos=np.zeros((2, 3))), "shape"),
        (dict(hand_pos=np.full((2, 2, 3), np.nan)), "NaN"),
        (dict(hand_t=np.array([0.001, 0.002])), r"hand_t\[0\]"),
        (dict(hand_t=np.array([0.0, 0.0])), "increasing"),
        (dict(horizon_s=-1.0), "horizon_s"),
        (dict(sample_dt_s=0.0), "sample_dt_s"),
        (dict(settings="fast"), "PhysicsSettings"),
    ],
)
def test_bad_input_raises(change, message):
    t, pos = _good()
    args = dict(rows=3, cols=3, link_m=0.05, hand_t=t, hand_pos=pos) | change
    with pytest.raises(PhysicsError, match=message):
        simulate_cloth(**args)


@pytest.mark.parametrize(
    "change",
    [
        dict(mass_kg=0.0),
        dict(membrane_stiffness=-1.0),
        dict(bending_stiffness=np.inf),
        dict(bending_stiffness=-1e-5),
        dict(damping=None),
        dict(gravity="9.81"),
        dict(damping=-1e-4),
        dict(timestep_s=0.0),
        dict(poisson=0.5),
        dict(settle_s=float("nan")),
        dict(settle_drag=-1.0),
    ],
)
def test_bad_settings_raise(change):
    with pytest.raises(PhysicsError, match="PhysicsSettings"):
        PhysicsSettings(**change)
