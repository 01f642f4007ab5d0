"""Tests of the MuJoCo cloth simulation (foldopt.physics): what the physics must satisfy.

Simulations use small grids (5x4 to 8x8) and short horizons so the file runs in well under a minute.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from foldopt.errors import PhysicsError
from foldopt.physics import PhysicsRun, PhysicsSettings, simulate_cloth
from foldopt.physics.mesh import cloth_mesh
from foldopt.physics.mujoco_engine import _Cloth

from ..helpers import START, min_jerk_hands

G = 9.81
N = 8  # grid of the motion tests: 8 x 8 joints, 0.2 m square
WIDTH = 0.2
LINK = WIDTH / (N - 1)
T_MOVE = 0.3  # s, min-jerk move: up 0.15 m and back (-x) 0.1 m
UP, BACK = 0.15, 0.10
HORIZON = 0.3  # s after the move


def rest_grid(rows, cols, link, origin):
    """Rest position of joint (i, j): origin + [0, (j-1) link, -(i-1) link] (0-based arrays)."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return origin + np.stack([0 * i, j, -i], axis=-1) * link


def link_strain(a, b, link):
    return np.linalg.norm(a - b, axis=-1) / link - 1.0


@pytest.fixture(scope="module", autouse=True)
def _private_settle_cache(tmp_path_factory):
    """Settled states go to a temporary folder, not the user's cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FOLDOPT_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def motion() -> PhysicsRun:
    """8x8 cloth, min-jerk move, sampled at every 0.5 ms step (exact discrete velocities)."""
    t, pos = min_jerk_hands(N, LINK, T_MOVE, [-BACK, 0.0, UP])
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
    t, pos = min_jerk_hands(4, 0.05, 0.05, [-0.02, 0.0, 0.02])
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
    t, pos = min_jerk_hands(N, LINK, T_MOVE, [-BACK, 0.0, UP])
    for h in range(2):
        for c in range(3):
            expected = np.interp(motion.t, t, pos[:, h, c])
            np.testing.assert_allclose(motion.hands[:, h, c], expected, rtol=0, atol=1e-15)
    assert motion.t[0] == 0 and math.isclose(motion.t[-1], T_MOVE + HORIZON, abs_tol=1e-12)


def test_corners_exact_with_sub_steps_and_uneven_samples():
    # 0.7 ms samples are not a multiple of the 0.5 ms step (two 0.35 ms steps each), and the
    # end time 0.2 + 0.0515 s is off the sample grid (a last, shorter interval).
    t, pos = min_jerk_hands(4, 0.05, 0.2, [-0.05, 0.0, 0.1])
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
    (Y / 2) |E|^2 with Y = E thickness, the membrane stiffness. For the grid mesh, whose
    vertices are the grid joints.
    """
    _, rows, cols, _ = cloth.shape
    model = _Cloth(rows, cols, link, START, PhysicsSettings(mesh="grid"))
    tri = model.triangles  # the flex's own triangles, as grid indices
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
    differences (their norms, which bound the normal components), times 6: the grid mesh's hinge
    energy is up to 3 times the plate value (for a cylinder along its unsplit diagonal, see
    test_bending_energy_of_cylinders), doubled for the discretisation of the curvatures.
    """
    k_rr = np.linalg.norm(x[2:, 1:-1] - 2 * x[1:-1, 1:-1] + x[:-2, 1:-1], axis=-1) / link**2
    k_cc = np.linalg.norm(x[1:-1, 2:] - 2 * x[1:-1, 1:-1] + x[1:-1, :-2], axis=-1) / link**2
    k_rc = np.linalg.norm(x[2:, 2:] - x[2:, :-2] - x[:-2, 2:] + x[:-2, :-2], axis=-1) / link**2 / 4
    return 3 * settings.bending_stiffness * (k_rr**2 + k_cc**2 + 2 * k_rc**2).sum() * link**2


@pytest.mark.parametrize("air", [False, True])
def test_energy_does_not_grow_after_the_hands_stop(air):
    # The grid mesh (vertices = grid joints, equal masses) so that the energy can be computed
    # from the output alone; in still air the drag can only remove energy as well.
    s = PhysicsSettings(mesh="grid", air=air)
    t, pos = min_jerk_hands(N, LINK, T_MOVE, [-BACK, 0.0, UP])
    run = simulate_cloth(N, N, LINK, t, pos, s, horizon_s=HORIZON, sample_dt_s=0.0005)
    c, t = run.cloth, run.t
    assert s.poisson == 0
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
    # After the stop no work enters (the corners are still) and damping, air and the implicit
    # integrator only dissipate, so the total can rise by at most the bending energy stored at
    # the stop (not computed exactly here: bounded), plus rounding.
    bending = _bending_energy_bound(c[stop + 1], s, LINK)
    assert bending < 0.15 * kinetic[stop]  # the allowance is small
    assert np.max(total[stop:] - total[stop]) <= bending + 1e-9
    # Kinetic + gravitational energy alone can also take up the stored membrane energy.
    assert np.max(gravity[stop:] - gravity[stop]) <= total[stop] - gravity[stop] + bending + 1e-9
    assert total[-1] < total[stop] - 0.1 * kinetic[stop]  # and it does dissipate


def test_motion_converges_with_the_timestep(motion):
    # The discrete integrator is first order: halving the step moves the cloth's centre of mass
    # by well under 1 % of the 0.18 m move (about 1 mm measured). Individual joints of the
    # almost bendless, wrinkling cloth converge more slowly (a few mm; not asserted).
    t, pos = min_jerk_hands(N, LINK, T_MOVE, [-BACK, 0.0, UP])
    fine = simulate_cloth(
        N,
        N,
        LINK,
        t,
        pos,
        PhysicsSettings(timestep_s=0.00025),
        horizon_s=0.0,  # only the motion is compared
        sample_dt_s=0.0005,
    )
    moving = motion.t <= T_MOVE + 1e-9
    com_fine = fine.cloth.mean(axis=(1, 2))
    com = motion.cloth[moving].mean(axis=(1, 2))
    gap = np.linalg.norm(com - com_fine, axis=-1).max()
    assert gap < 0.01 * math.hypot(UP, BACK)


def test_divergence_raises():
    # A hand that jumps 1 km in 1 ms leaves the cloth far behind: reported, not returned.
    t = np.array([0.0, 0.001])
    hand = np.repeat(np.stack([START, START + [0, 0.1, 0]])[None], 2, axis=0)
    hand[1] += [1000.0, 0, 0]
    with pytest.raises(PhysicsError, match="diverged"):
        simulate_cloth(3, 3, 0.05, t, hand, PhysicsSettings(settle_s=0.0))


def test_self_collision_and_progress_bar(capsys):
    t, pos = min_jerk_hands(4, 0.05, 0.05, [-0.02, 0.0, 0.02])
    settings = PhysicsSettings(self_collision=True, settle_s=0.02)
    run = simulate_cloth(4, 4, 0.05, t, pos, settings, horizon_s=0.02, progress=True)
    assert np.all(np.isfinite(run.cloth))
    np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    assert "MuJoCo cloth" in capsys.readouterr().err


def _mirror(x, centre_y):
    """Positions (..., rows, cols, 3) mirrored about the plane y = centre_y, columns reversed."""
    m = x[..., ::-1, :].copy()
    m[..., 1] = 2 * centre_y - m[..., 1]
    return m


def test_isotropic_mesh_is_mirror_symmetric_and_lumps_mass_by_area():
    rows, cols, link = 5, 6, 0.04
    mesh = cloth_mesh(rows, cols, link, "isotropic", 0.03)
    width = (cols - 1) * link
    mirrored = mesh.points * [-1, 1] + [width, 0]  # u -> width - u

    def as_set(tri):
        return {frozenset(map(tuple, np.round(p / link * 2).astype(int))) for p in tri}

    # the centred triangles map onto themselves, the two diagonal splits onto each other
    assert as_set(mesh.points[mesh.triangles]) == as_set(mirrored[mesh.triangles])
    (diag, w1), (anti, w2) = mesh.bending
    assert w1 == w2 and as_set(mesh.points[diag]) == as_set(mirrored[anti])
    assert as_set(mesh.points[mesh.triangles]) != as_set(
        mesh.points[cloth_mesh(rows, cols, link, "grid", 0.03).triangles] * [-1, 1] + [width, 0]
    )
    # area lumping: mass / area is the cloth's areal density at every vertex's share
    assert math.isclose(mesh.masses.sum(), 0.03, rel_tol=1e-12)
    density = 0.03 / (width * (rows - 1) * link)
    corner, centre = mesh.grid[0, 0], rows * cols
    assert math.isclose(mesh.masses[corner], density * link**2 / 6, rel_tol=1e-12)
    assert math.isclose(mesh.masses[centre], density * link**2 / 3, rel_tol=1e-12)
    assert math.isclose(mesh.masses[mesh.grid[2, 2]], density * 2 * link**2 / 3, rel_tol=1e-12)


@pytest.mark.parametrize(("mesh", "symmetric"), [("isotropic", True), ("grid", False)])
def test_mirror_symmetric_motion_gives_a_mirror_symmetric_cloth(mesh, symmetric):
    # Both hands make the same move, so the problem is symmetric about the cloth's centre line
    # y = START_y + WIDTH / 2: the cloth must be too, at every time. The isotropic mesh is
    # symmetric itself (only rounding separates the halves); the grid mesh splits every cell
    # along the same diagonal and goes lopsided by millimetres.
    t, pos = min_jerk_hands(N, LINK, T_MOVE, [-BACK, 0.0, UP])
    run = simulate_cloth(N, N, LINK, t, pos, PhysicsSettings(mesh=mesh), sample_dt_s=0.01)
    gap = np.linalg.norm(run.cloth - _mirror(run.cloth, START[1] + WIDTH / 2), axis=-1).max()
    if symmetric:
        assert gap < 1e-3
    else:
        assert gap > 2e-3


def test_a_mass_skew_is_a_left_right_difference_and_its_mirror_image_the_opposite_skew():
    # Masses scaled by 1 + s (2 y / W - 1): the total kept, the hand-2 half heavier. Mirrored
    # about the centre line (y -> W - y), the scale is 1 - s (2 y / W - 1): under a symmetric
    # motion the cloth with skew s is the mirror image of the cloth with skew -s, to rounding
    # (the isotropic mesh is mirror symmetric), and no longer its own (the asymmetry is real).
    skew = 0.2
    plain = _Cloth(N, N, LINK, START, PhysicsSettings())
    skewed = _Cloth(N, N, LINK, START, PhysicsSettings(mass_skew=skew))
    y = (plain.vert_base[:, 1] - START[1]) / WIDTH
    np.testing.assert_allclose(skewed.vert_mass, plain.vert_mass * (1 + skew * (2 * y - 1)))
    assert math.isclose(skewed.vert_mass.sum(), plain.vert_mass.sum(), rel_tol=1e-12)
    t, pos = min_jerk_hands(N, LINK, T_MOVE, [-BACK, 0.0, UP])
    runs = {
        s: simulate_cloth(N, N, LINK, t, pos, PhysicsSettings(mass_skew=s), sample_dt_s=0.01)
        for s in (skew, -skew)
    }
    centre = START[1] + WIDTH / 2
    mirrored = _mirror(runs[skew].cloth, centre)
    assert np.linalg.norm(mirrored - runs[-skew].cloth, axis=-1).max() < 1e-9  # 2e-14 measured
    assert np.linalg.norm(mirrored - runs[skew].cloth, axis=-1).max() > 2e-3
    with pytest.raises(PhysicsError, match=r"mass_skew must be a finite number in \(-1, 1\)"):
        PhysicsSettings(mass_skew=1.0)


def test_settled_corners_sit_at_the_hands_for_any_spacing():
    # A grasped edge held compressed (spacing 0.9 of the width) is a symmetric start too, but
    # not the rest grid's: the corners must still be exactly at the hands after the settle.
    rows, cols, link = 4, 5, 0.05
    hand = np.stack([START, START + [0, 0.9 * (cols - 1) * link, 0]])[None]
    run = simulate_cloth(rows, cols, link, np.zeros(1), hand, PhysicsSettings(settle_s=0.05))
    np.testing.assert_allclose(run.cloth[0, 0, [0, -1]], hand[0], rtol=0, atol=1e-12)


def _cylinder(points, kappa, angle):
    """(V, 3) flat rest points (u, w) bent into a cylinder of curvature kappa (1/m) whose
    generator makes the angle ``angle`` (rad) with the u axis (x: out of plane)."""
    a = np.array([math.cos(angle), math.sin(angle)])
    n = np.array([-a[1], a[0]])
    rel = points - points.mean(axis=0)
    s, w = rel @ a, rel @ n
    if kappa == 0:
        bent, x = w, 0 * w
    else:
        bent, x = np.sin(kappa * w) / kappa, (1 - np.cos(kappa * w)) / kappa
    uv = s[:, None] * a + bent[:, None] * n
    return np.column_stack([x, uv])


def _bending_energy(cloth, kappa, angle, nodes=8):
    """MuJoCo's bending energy (J) of the cloth bent into a cylinder, from its elastic forces.

    The work of the elastic forces (MuJoCo's passive forces and the explicit bending force)
    along the family of cylinders of curvature s kappa,
    s = 0..1 (Gauss-Legendre in s): E = -int F(q(s)) . dq/ds ds, with dq/ds by central
    differences. Independent of the hinge formula: only MuJoCo's forces enter.
    """
    import mujoco

    m, d = cloth.model, cloth.data
    pts = cloth.mesh.points
    xs, ws = np.polynomial.legendre.leggauss(nodes)
    flat = _cylinder(pts, 0.0, angle)
    energy = 0.0
    for x, w in zip(0.5 * (xs + 1), 0.5 * ws, strict=True):
        q = _cylinder(pts, x * kappa, angle) - flat
        dq = _cylinder(pts, (x + 1e-6) * kappa, angle) - _cylinder(pts, (x - 1e-6) * kappa, angle)
        d.qpos[cloth.vert_adr] = q
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        energy -= w * cloth.elastic_forces().ravel() @ (dq / 2e-6).ravel()
    return energy


# MuJoCo warns that the membrane-only flex of this near-zero membrane stiffness has no passive
# forces: with explicit bending, they are the engine's.
@pytest.mark.filterwarnings("ignore:flex 'cloth' is not rigid")
@pytest.mark.parametrize("bending_force", ["explicit", "implicit"])
@pytest.mark.parametrize(("mesh", "isotropic"), [("isotropic", True), ("grid", False)])
def test_bending_energy_of_cylinders(mesh, isotropic, bending_force):
    # A flat cloth bent into a cylinder of curvature kappa stores the plate energy
    # D kappa^2 A / 2 whatever the direction of the cylinder (an isotropic plate). A near-zero
    # membrane stiffness (with the same D) keeps the chords' second-order stretch out of it.
    n, width, kappa = 11, 0.4, 1 / 0.3
    s = PhysicsSettings(
        membrane_stiffness=1e-3,
        damping=0.0,
        gravity=0.0,
        mesh=mesh,
        bending_force=bending_force,
    )
    cloth = _Cloth(n, n, width / (n - 1), np.zeros(3), s, held=False)
    plate = s.bending_stiffness * kappa**2 * width**2 / 2
    ratios = [
        _bending_energy(cloth, kappa, angle) / plate
        for angle in (0.0, math.pi / 2, math.pi / 4, -math.pi / 4)  # axes, diagonals
    ]
    if isotropic:
        # 15 %: the hinges missing beyond the cloth's edge lower the figure by 5-8 % here.
        np.testing.assert_allclose(ratios, 1.0, rtol=0.15)
    else:
        assert max(ratios) > 2.5  # along the unsplit diagonal: about 3 times the plate value


def _fall(settings, gravity_dir, times, n=6, width=0.4):
    """Mean velocities (m/s) of a free cloth (no held corners) released at rest in the y-z plane
    falling along ``gravity_dir``, at the increasing ``times`` (s), (len(times), 3)."""
    cloth = _Cloth(n, n, width / (n - 1), np.zeros(3), settings, held=False)
    cloth.model.opt.gravity[:] = settings.gravity * np.asarray(gravity_dir, float)
    out, done = [], 0
    for t in times:
        steps = round(t / settings.timestep_s) - done
        cloth.advance(None, np.full(steps, settings.timestep_s))
        done += steps
        _, v = cloth.vertices()
        out.append((cloth.vert_mass[:, None] * v).sum(axis=0) / cloth.vert_mass.sum())
    return np.array(out)


def test_air_terminal_velocity_face_on_and_edge_on():
    # A flat cloth falling face-on or edge-on does not bend: bending off, for speed.
    s = PhysicsSettings(bending_stiffness=0.0)
    # Face-on (gravity along the cloth's normal x): drag balances weight at
    # v_t = sqrt(2 m g / (rho C_n A)) = 1.60 m/s, approached as v_t tanh(g t / v_t) (within
    # 1e-4 after 0.8 s). The mass is lumped by area, so the flat cloth stays flat and falls as
    # a plate; 10 % as the issue asks (the measured gap is far smaller).
    v_t = math.sqrt(2 * s.mass_kg * s.gravity / (s.air_density * s.drag_normal * 0.4**2))
    assert 1.55 < v_t < 1.65
    face = _fall(s, [-1, 0, 0], [0.5, 0.8])
    assert abs(-face[1, 0] - v_t) < 0.1 * v_t
    assert np.abs(face[:, 1:]).max() < 1e-6  # straight down
    # Edge-on (gravity in the plane): only skin friction, the cloth falls almost freely:
    # after 0.5 s about 4.7 m/s (tanh law with C_t = 0.02) against 1.6 m/s face-on.
    edge = _fall(s, [0, 0, -1], [0.5])
    assert -edge[0, 2] > 2.5 * -face[0, 0]
    # In a vacuum both fall at g t.
    vacuum = _fall(replace(s, air=False), [-1, 0, 0], [0.5])
    assert abs(-vacuum[0, 0] - s.gravity * 0.5) < 1e-9


def test_quadratic_drag_decelerates_a_moving_cloth_and_wind_carries_it():
    # No gravity, a flat free cloth moving face-on at v0: m dv/dt = -rho C_n A v^2 / 2, so
    # v(t) = v0 / (1 + k v0 t), k = rho C_n A / (2 m). The explicit drag lags by O(h k v):
    # 1e-3 relative at most here.
    s = PhysicsSettings(gravity=0.0, bending_stiffness=0.0)  # a flat cloth: no bending
    v0, seconds = 3.0, 0.5
    cloth = _Cloth(6, 6, 0.08, np.zeros(3), s, held=False)
    cloth.data.qvel[cloth.vert_adr[:, 0]] = v0
    cloth.advance(None, np.full(round(seconds / s.timestep_s), s.timestep_s))
    k = s.air_density * s.drag_normal * 0.4**2 / (2 * s.mass_kg)
    _, v = cloth.vertices()
    np.testing.assert_allclose(v[:, 0], v0 / (1 + k * v0 * seconds), rtol=2e-3)
    # A wind equal to the cloth's velocity exerts no force: it keeps moving at v0.
    windy = _Cloth(6, 6, 0.08, np.zeros(3), replace(s, wind=(v0, 0, 0)), held=False)
    windy.data.qvel[windy.vert_adr[:, 0]] = v0
    windy.advance(None, np.full(100, s.timestep_s))
    np.testing.assert_allclose(windy.vertices()[1][:, 0], v0, rtol=1e-9)


def test_air_only_removes_energy_during_a_motion():
    # In still air the drag opposes every element's motion: the power it delivers to the cloth,
    # measured from the forces MuJoCo actually received, is never positive, and it is nonzero
    # (the check is not void); the held corners get none. Bending inside MuJoCo's step, so that
    # the applied force is the air's alone.
    t, pos = min_jerk_hands(5, 0.05, 0.2, [-0.1, 0.0, 0.1])
    cloth = _Cloth(5, 5, 0.05, START, PhysicsSettings(bending_force="implicit"))
    hands = np.stack(
        [np.interp(np.arange(401) * 0.0005, t, pos[:, h, c]) for h in range(2) for c in range(3)],
        -1,
    ).reshape(-1, 2, 3)
    power = []
    for k in range(400):
        cloth.advance(hands[k : k + 2], np.array([0.0005]))
        f = cloth.data.qfrc_applied
        power.append(f @ cloth.data.qvel)
        assert np.all(f[cloth.corner_adr.ravel()] == 0)
    power = np.array(power)
    assert power.max() <= 1e-15 and power.min() < -1e-3


def test_grid_mesh_without_air_gives_the_previous_figures():
    # Recorded with the engine before the air, the isotropic mesh, the settle cache and the
    # explicit bending force existed (commit 5f86b19), on MuJoCo 4.0.1; 4.1.0 gives them to
    # 3e-15 m. The same model and steps give the same numbers (MuJoCo is deterministic; 1e-12 m
    # leaves room for another CPU's rounding): a MuJoCo that does not is another judge
    # (pyproject admits 4.0.1 - 4.1).
    t = np.linspace(0, 0.1, 101)
    sh = 10 * (t / 0.1) ** 3 - 15 * (t / 0.1) ** 4 + 6 * (t / 0.1) ** 5
    pos = np.empty((t.size, 2, 3))
    pos[:, 0], pos[:, 1] = START, START + [0, 0.15, 0]
    pos += (sh[:, None] * [-0.05, 0, 0.05])[:, None, :]
    s = PhysicsSettings(settle_s=0.1, mesh="grid", air=False, bending_force="implicit")
    run = simulate_cloth(5, 4, 0.05, t, pos, s, horizon_s=0.05, cache=False)
    recorded = [
        [0.10042543630612391, -0.10912690248777324, 0.8868601453869555],
        [0.10047435421866083, -0.05914111620838122, 0.885999585707061],
        [0.10009843390216444, -0.00915357187017003, 0.8851441202715404],
        [0.10005868749356502, 0.04083784206860578, 0.8842994354835297],
    ]
    np.testing.assert_allclose(run.cloth[-1, -1], recorded, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        run.cloth[-1, 2, 1],
        [0.08351040795143057, -0.05649679704559893, 0.9821402452343369],
        rtol=0,
        atol=1e-12,
    )


def _short(settings=None, **kw):
    t, pos = min_jerk_hands(5, 0.05, 0.05, [-0.02, 0.0, 0.02])
    s = settings or PhysicsSettings(settle_s=0.05)
    return simulate_cloth(5, 5, 0.05, t, pos, s, horizon_s=0.01, **kw)


def test_settled_state_is_cached_and_reuse_is_exact(tmp_path):
    from foldopt.physics import settle

    settle.clear_memory()
    cold = _short(cache_dir=tmp_path)
    files = list((tmp_path / "settle").glob("*.npz"))
    assert not cold.settle_reused and len(files) == 1
    warm = _short(cache_dir=tmp_path)  # from memory
    settle.clear_memory()
    disk = _short(cache_dir=tmp_path)  # from the file
    fresh = _short(cache=False)
    assert warm.settle_reused and disk.settle_reused and not fresh.settle_reused
    # the whole integration state is stored: reuse is bit-identical to settling anew
    for run in (warm, disk, fresh):
        np.testing.assert_array_equal(run.cloth, cold.cloth)
    # a changed setting, or start point, settles anew
    other = _short(PhysicsSettings(settle_s=0.05, damping=2e-4), cache_dir=tmp_path)
    assert not other.settle_reused
    assert len(list((tmp_path / "settle").glob("*.npz"))) == 2
    # a corrupt file is not trusted: recomputed (and rewritten), the same result
    settle.clear_memory()
    files[0].write_bytes(b"not an npz")
    again = _short(cache_dir=tmp_path)
    assert not again.settle_reused
    np.testing.assert_array_equal(again.cloth, cold.cloth)
    settle.clear_memory()
    assert _short(cache_dir=tmp_path).settle_reused


def test_settle_key_covers_every_input():
    from dataclasses import fields

    from foldopt.physics.settle import settle_key

    hand = np.stack([START, START + [0, 0.2, 0]])
    base = PhysicsSettings()
    key = settle_key(5, 5, 0.05, hand, base, "mujoco", "4.0.1")
    changed = {
        settle_key(6, 5, 0.05, hand, base, "mujoco", "4.0.1"),
        settle_key(5, 5, 0.0500001, hand, base, "mujoco", "4.0.1"),
        settle_key(5, 5, 0.05, hand + 1e-12, base, "mujoco", "4.0.1"),
        settle_key(5, 5, 0.05, hand, base, "mujoco", "4.0.2"),
    }
    alt = dict(
        mesh="grid",
        grid=(3, 3),
        wind=(1.0, 0, 0),
        air=False,
        self_collision=True,
        engine="springs",
        bending_force="implicit",
        precision="float32",
    )
    for f in fields(PhysicsSettings):
        value = getattr(base, f.name)
        new = alt.get(f.name, value * 1.5 + 0.1 if isinstance(value, float) else value)
        changed.add(settle_key(5, 5, 0.05, hand, replace(base, **{f.name: new}), "mujoco", "4.0.1"))
    assert key not in changed and len(changed) == 4 + len(fields(PhysicsSettings))


def test_perturbation_has_the_asked_size_and_is_reproducible(tmp_path):
    hand = np.stack([START, START + [0, 0.35, 0]])[None]
    s = PhysicsSettings(settle_s=0.0)
    base = simulate_cloth(8, 8, 0.05, np.zeros(1), hand, s, cache_dir=tmp_path)
    a = simulate_cloth(8, 8, 0.05, np.zeros(1), hand, s, cache_dir=tmp_path, perturb_m=1e-6, seed=3)
    b = simulate_cloth(8, 8, 0.05, np.zeros(1), hand, s, cache_dir=tmp_path, perturb_m=1e-6, seed=3)
    np.testing.assert_array_equal(a.cloth, b.cloth)
    d = (a.cloth - base.cloth)[0]
    np.testing.assert_array_equal(d[0, [0, -1]], 0.0)  # the held corners are not moved
    free = np.ones((8, 8), dtype=bool)
    free[0, [0, -1]] = False
    rms = np.sqrt((d[free] ** 2).sum(axis=-1).mean())
    # 62 joints x 3 components: the sample RMS is within ~5 % (one sigma) of 1e-6 m
    assert 0.8e-6 < rms < 1.2e-6


def test_coarse_grid_maps_back_onto_the_model_grid():
    rows = cols = 9
    link = 0.05
    hand = np.stack([START, START + [0, (cols - 1) * link, 0]])[None]
    s = PhysicsSettings(settle_s=0.0, grid=(5, 5))
    run = simulate_cloth(rows, cols, link, np.zeros(1), hand, s)
    # the rest state is a plane: its bilinear interpolation is exact
    np.testing.assert_allclose(run.cloth[0], rest_grid(rows, cols, link, START), atol=1e-12)
    with pytest.raises(PhysicsError, match="non-square"):
        simulate_cloth(rows, cols, link, np.zeros(1), hand, PhysicsSettings(grid=(5, 4)))
    # a motion: corners exact, the hanging cloth close to the full grid's
    t, pos = min_jerk_hands(cols, link, 0.1, [-0.03, 0.0, 0.03])
    coarse = simulate_cloth(
        rows, cols, link, t, pos, PhysicsSettings(settle_s=0.1, grid=(5, 5)), sample_dt_s=0.01
    )
    full = simulate_cloth(rows, cols, link, t, pos, PhysicsSettings(settle_s=0.1), sample_dt_s=0.01)
    np.testing.assert_allclose(coarse.cloth[:, 0, [0, -1]], coarse.hands, atol=1e-12)
    assert coarse.cloth.shape == full.cloth.shape
    # the same continuum at half the resolution: the sag of the settled cloth and the
    # short move agree to a small fraction of the 0.4 m cloth (1 cm)
    assert np.abs(coarse.cloth - full.cloth).max() < 0.01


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
        dict(mesh="triangles"),
        dict(bending_force="sideways"),
        dict(bending_force=None),
        dict(grid=(1, 5)),
        dict(grid=(5.0, 5)),
    ],
)
def test_bad_settings_raise(change):
    with pytest.raises(PhysicsError, match="PhysicsSettings"):
        PhysicsSettings(**change)


@pytest.mark.parametrize("mesh", ["isotropic", "grid"])
def test_explicit_bending_force_is_mujocos_own(mesh):
    # MuJoCo's bending force is linear in the positions and velocities: the explicit engine's
    # bending operator gives MuJoCo's own bending force (with its damping), the implicit
    # engine's elastic force less the membrane's, at any state, to rounding.
    import mujoco

    s = PhysicsSettings(mesh=mesh, bending_stiffness=1e-4)
    explicit = _Cloth(6, 6, 0.05, START, s)
    implicit = _Cloth(6, 6, 0.05, START, replace(s, bending_force="implicit"))
    assert explicit.bending is not None and implicit.bending is None
    np.testing.assert_array_equal(explicit.vert_adr, implicit.vert_adr)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = rng.normal(scale=0.02, size=explicit.model.nv)
        v = rng.normal(scale=2.0, size=explicit.model.nv)
        passive = []
        for cloth in (explicit, implicit):
            cloth.data.qpos[:], cloth.data.qvel[:] = q, v
            mujoco.mj_forward(cloth.model, cloth.data)
            passive.append(cloth.data.qfrc_passive[cloth.vert_adr])
        mujocos = passive[1] - passive[0]  # MuJoCo's bending: all less the membrane
        assert np.abs(mujocos).max() > 0.01  # N: not void
        np.testing.assert_allclose(
            explicit.bending_force(), mujocos, rtol=0, atol=1e-9 * np.abs(mujocos).max()
        )
        np.testing.assert_array_equal(
            explicit.elastic_forces(), passive[0] + explicit.bending_force()
        )


def test_explicit_bending_differs_from_implicit_less_than_the_step_does():
    # Applied at the start of each step, the bending force lags by O(h) of itself, a small
    # part of all the forces the step integrates: the explicit and implicit engines differ by
    # far less than the implicit engine at h and at h / 2 (measured: 0.6 mm against 19 mm on
    # this cloth, a factor 31; the test asks for 5).
    t, pos = min_jerk_hands(6, 0.05, 0.2, [-0.1, 0.0, 0.1])
    runs = {}
    for force, h in (("explicit", 5e-4), ("implicit", 5e-4), ("implicit", 2.5e-4)):
        s = PhysicsSettings(bending_force=force, timestep_s=h, settle_s=0.1)
        runs[force, h] = simulate_cloth(6, 6, 0.05, t, pos, s, horizon_s=0.1, cache=False).cloth

    def gap(a, b):
        return np.linalg.norm(runs[a] - runs[b], axis=-1).max()

    step = gap(("implicit", 5e-4), ("implicit", 2.5e-4))
    assert step > 1e-3  # the comparison is not void
    assert gap(("explicit", 5e-4), ("implicit", 5e-4)) < step / 5
