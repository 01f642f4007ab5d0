"""Tests of the numpy mass-spring cloth engine (foldopt.physics.springs, .lattice).

What the physics must satisfy: the membrane and bending calibration against plate theory,
hanging statics, terminal velocities, energy balance, mirror symmetry, exact corner driving.
Small grids and short horizons keep the file to a few seconds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from foldopt.errors import PhysicsError
from foldopt.execution import PhysicsJob, Runner
from foldopt.physics import (
    ENGINE_NAMES,
    ENGINES,
    PhysicsSettings,
    resolve_engine,
    simulate_springs,
)
from foldopt.physics.air import aero_forces
from foldopt.physics.lattice import SpringLattice, cm_to_grid, grid_to_cm
from foldopt.physics.springs import ENGINE_VERSION, SUBSTEP_SAFETY, SpringCloth

from ..helpers import START, min_jerk_hands

G = 9.81
NU = 1.0 / 3.0  # the lattice's Poisson ratio (module docstring of foldopt.physics.lattice)


def flat_grid(rows, cols, link):
    """Rest grid in the engine frame: (i, j) -> [0, (j - (cols-1)/2) link, -i link]."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.stack([0.0 * i, (j - 0.5 * (cols - 1)) * link, -i * link], axis=-1)


# ---------------------------------------------------------------- calibration of the lattice


def test_forces_are_the_gradient_of_the_elastic_energy():
    # Finite differences of the energy (step 1e-7 m, truncation ~1e-9 N) against the force
    # the integrator uses; without damping and at zero velocity the two must agree.
    lat = SpringLattice(4, 5, 0.03, PhysicsSettings(damping=0.0, bending_stiffness=1e-3))
    rng = np.random.default_rng(1)
    x = grid_to_cm(flat_grid(4, 5, 0.03)) + 0.004 * rng.standard_normal((3, 4, 5))
    force = lat.internal_force(np.concatenate([x, np.zeros_like(x)])).copy()
    grad = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        up, down = x.copy(), x.copy()
        up[idx] += 1e-7
        down[idx] -= 1e-7
        grad[idx] = (lat.elastic_energy(up) - lat.elastic_energy(down)) / 2e-7
    assert np.abs(force).max() > 1.0  # the springs are loaded
    np.testing.assert_allclose(force, -grad, rtol=0, atol=1e-6)


def _strained_energy_density(theta, eps, rows=7, cols=9, link=0.02):
    """Membrane energy per area (J/m^2) of a uniform uniaxial-stress strain along ``theta``."""
    s = PhysicsSettings(bending_stiffness=0.0)
    lat = SpringLattice(rows, cols, link, s)
    n = np.array([math.cos(theta), math.sin(theta)])
    strain = eps * (np.outer(n, n) - NU * (np.eye(2) - np.outer(n, n)))  # free lateral
    rest = flat_grid(rows, cols, link)[..., 1:]  # in-plane (y, z)
    x = np.zeros((rows, cols, 3))
    x[..., 1:] = rest + rest @ strain.T
    area = (rows - 1) * (cols - 1) * link**2
    return lat.elastic_energy(grid_to_cm(x)) / area, s.membrane_stiffness


@pytest.mark.parametrize("theta_deg", [0.0, 90.0, 45.0, 30.0])
def test_membrane_is_isotropic_with_stiffness_et(theta_deg):
    # Uniaxial stress (lateral strain -nu eps) stores Y eps^2 / 2 per area in any direction;
    # springs linear in length add a relative O(eps) = 1e-4 to that.
    eps = 1e-4
    w, y = _strained_energy_density(math.radians(theta_deg), eps)
    assert w == pytest.approx(0.5 * y * eps**2, rel=1e-3)


def test_membrane_poisson_ratio_is_one_third():
    # Under uniaxial stress the lateral strain minimises the energy: the vertex of the
    # (exactly quadratic, to O(eps)) energy over the lateral ratio is the Poisson ratio.
    eps, link = 1e-4, 0.02
    lat = SpringLattice(7, 9, link, PhysicsSettings(bending_stiffness=0.0))
    rest = flat_grid(7, 9, link)

    def energy(nu):
        x = rest.copy()
        x[..., 1] *= 1 - nu * eps
        x[..., 2] *= 1 + eps
        return lat.elastic_energy(grid_to_cm(x))

    a, b, c = energy(0.1), energy(0.3), energy(0.5)
    vertex = 0.3 - 0.2 * 0.5 * (c - a) / (a - 2 * b + c)
    assert vertex == pytest.approx(NU, abs=0.005)


def _cylinder(rows, cols, link, kappa, axis_deg):
    """Grid bent onto a cylinder of curvature kappa (1/m); bend direction at axis_deg."""
    rest = flat_grid(rows, cols, link)[..., 1:]
    a = math.radians(axis_deg)
    d, e = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    s, t = rest @ d, rest @ e
    x = np.zeros((rows, cols, 3))
    x[..., 1:] = (np.sin(kappa * s) / kappa)[..., None] * d + t[..., None] * e
    x[..., 0] = (1 - np.cos(kappa * s)) / kappa
    return x


@pytest.mark.parametrize("axis_deg", [0.0, 90.0, 45.0, -45.0])
def test_cylinder_bend_stores_d_kappa2_area_over_2(axis_deg):
    # The bulk energy per cell is the mixed difference of the total over grid sizes (edge
    # terms cancel exactly). Exact arcs: the discrete model is low by (kappa l)^2 / 12 = 1e-4
    # (l <= 0.028 m the triple spacing). The chords of the arc are shorter than the links by
    # (kappa l)^2 / 24: at E t = 2000 N/m that membrane energy would be 6 % of the bending
    # energy, so the membrane is made negligibly soft here.
    link, kappa = 0.02, 1.0
    s = PhysicsSettings(membrane_stiffness=1e-6, bending_stiffness=1e-5)

    def energy(rows, cols):
        x = _cylinder(rows, cols, link, kappa, axis_deg)
        lat = SpringLattice(rows, cols, link, s)
        return lat.elastic_energy(grid_to_cm(x))

    per_cell = energy(9, 9) - energy(9, 8) - energy(8, 9) + energy(8, 8)
    expected = 0.5 * s.bending_stiffness * kappa**2 * link**2
    assert per_cell == pytest.approx(expected, rel=0.01)


def test_air_is_aero_forces_on_both_triangulations():
    # The cell-wise air of the lattice against foldopt.physics.air on the lattice's own
    # triangle list (both triangulations) at half the density: the same law, to rounding.
    rng = np.random.default_rng(2)
    for settings in (PhysicsSettings(), PhysicsSettings(wind=(0.5, 0.2, -1.0))):
        lat = SpringLattice(5, 4, 0.03, settings)
        x = grid_to_cm(flat_grid(5, 4, 0.03)) + 0.01 * rng.standard_normal((3, 5, 4))
        v = 2.0 * rng.standard_normal((3, 5, 4))
        mine = lat.air_force(np.concatenate([x, v]))
        half = replace(settings, air_density=0.5 * settings.air_density)
        ref = aero_forces(x.reshape(3, -1).T, v.reshape(3, -1).T, lat.triangles, half)
        np.testing.assert_allclose(cm_to_grid(mine), ref.reshape(5, 4, 3), rtol=0, atol=1e-14)
        assert np.abs(ref).max() > 1e-4


def test_damping_and_air_only_remove_power():
    rng = np.random.default_rng(3)
    s = PhysicsSettings()
    lat = SpringLattice(5, 6, 0.02, s)
    for _ in range(5):
        x = grid_to_cm(flat_grid(5, 6, 0.02)) + 0.003 * rng.standard_normal((3, 5, 6))
        v = rng.standard_normal((3, 5, 6))
        q = np.concatenate([x, v])
        damped = lat.membrane_force(q).copy()
        elastic = lat.membrane_force(np.concatenate([x, 0 * v])).copy()
        assert np.sum((damped - elastic) * v) < 0
        assert np.sum(lat.air_force(q) * v) < 0


# ---------------------------------------------------------------- statics and air


def test_hanging_strain_matches_statics():
    # A cloth held along its whole top edge, settled under a heavy drag (300 1/s, to rest in
    # 0.1 s): at mid-height the vertical strain averaged over the width is the weight below
    # over Y W (exact force balance; the clamp's hold on the lateral contraction has decayed;
    # 1.4e-3 measured). Just below the clamp the lateral contraction is partly blocked: the
    # strain lies between the plane-strain (1 - nu^2) and the uniaxial values (0.95 measured).
    rows, cols, link = 10, 6, 0.02
    s = PhysicsSettings(mass_kg=0.03 * rows * cols / 400)
    rest = flat_grid(rows, cols, link)
    cloth = SpringCloth(rows, cols, link, s, rest, [(0, j) for j in range(cols)])
    cloth.advance(0.1, lambda t: np.broadcast_to(rest[0], (t.size, cols, 3)), drag_rate=300.0)
    assert np.abs(cloth.q[3:]).max() < 1e-6  # at rest (m/s)
    x = cloth.positions()
    strain = (x[:-1, :, 2] - x[1:, :, 2]) / link - 1.0  # per gap between rows
    width = (cols - 1) * link

    def statics(gap):
        weight = (rows - 1 - gap) * cols * cloth.lattice.vertex_mass * G
        return weight / (s.membrane_stiffness * width)

    mid = rows // 2
    assert strain[mid].mean() == pytest.approx(statics(mid), rel=0.01)
    assert (1 - NU**2) * statics(0) < strain[0].mean() < statics(0)


def _fall(face_on: bool, duration: float):
    """A free 6x6, 0.2 m cloth (areal density of the paper's) released at rest: its mean
    vertical velocity (m/s) at 10 ms samples, and the settings."""
    n, width = 6, 0.2
    link = width / (n - 1)
    # E t lowered to 500 N/m and 1 ms steps (fewer substeps; the air changes by 1 % per step):
    # the flat cloth is hardly stretched either way
    s = PhysicsSettings(
        mass_kg=0.03 * (width / 0.4) ** 2, membrane_stiffness=500.0, timestep_s=0.001
    )
    x0 = flat_grid(n, n, link)
    if face_on:
        x0[..., 0], x0[..., 2] = x0[..., 2] + 0.5 * width, 0.0  # horizontal
    cloth = SpringCloth(n, n, link, s, x0)
    z = [cloth.positions()[..., 2].mean()]
    for t1 in np.arange(1, round(duration / 0.01) + 1) * 0.01:
        cloth.advance(t1, lambda t: np.zeros((t.size, 0, 3)))
        z.append(cloth.positions()[..., 2].mean())
    return -np.diff(z) / 0.01, s, width


def test_face_on_terminal_velocity():
    # sqrt(2 m g / (rho C_n A)) = 1.60 m/s for a flat plate; the free edges carry less drag
    # per mass (the lumped mass is equal, the tributary area smaller) and droop, so the cloth
    # falls slightly faster (2.5 % measured for the 8x8 paper-density cloth); 10 % allowed.
    # After 0.5 s, 3.1 time constants, v = v_t tanh(g t / v_t) is within 0.5 % of v_t.
    v, s, width = _fall(True, 0.5)
    terminal = math.sqrt(2 * s.mass_kg * G / (s.air_density * s.drag_normal * width**2))
    assert v[-10:].mean() == pytest.approx(terminal, rel=0.10)
    assert np.ptp(v[-10:]) < 0.02 * terminal  # it has reached it


def test_edge_on_falls_almost_freely():
    # Edge-on only skin friction acts: 1/2 rho C_t A v^2 is 6 % of the weight at the free-fall
    # speed after 0.3 s, so the speed (the last 10 ms average, at 0.295 s) is within 6 % of
    # g t, and far above face-on's 1.6 m/s.
    v, _, _ = _fall(False, 0.3)
    assert 0.94 * G * 0.295 < v[-1] < G * 0.295
    assert v[-1] > 1.7 * 1.6


# ---------------------------------------------------------------- dynamics


def _shadow_energies(settings, duration=0.15, rows=6, cols=6, link=0.04):
    """A 6x6 cloth released swung out by 60 degrees, corners held still: the energy at every
    0.5 ms outer step, corrected to symplectic Euler's modified energy (see below), and the
    largest kinetic energy (J)."""
    rest = flat_grid(rows, cols, link)
    a = math.radians(60)
    x0 = rest.copy()
    x0[..., 0], x0[..., 2] = -rest[..., 2] * math.sin(a), rest[..., 2] * math.cos(a)
    cloth = SpringCloth(rows, cols, link, settings, x0, ((0, 0), (0, -1)))
    lat, m = cloth.lattice, cloth.lattice.vertex_mass
    elastic = SpringLattice(rows, cols, link, replace(settings, damping=0.0))
    big = settings.timestep_s
    small = big / math.ceil(big / lat.stable_step(SUBSTEP_SAFETY) - 1e-9)
    free = np.ones((rows, cols), bool)
    free[0, 0] = free[0, -1] = False
    energy, kinetic = [], 0.0
    for k in range(round(duration / big)):
        x, v = cloth.q[:3].copy(), cloth.q[3:].copy()
        ke = 0.5 * m * np.sum(v[:, free] ** 2)
        total = ke + m * settings.gravity * np.sum(x[2]) + lat.elastic_energy(x)
        # Kick-then-drift holds velocities half a step behind positions: to first order the
        # conserved quantity is H + (h / 2) v . F for each force integrated with step h.
        f_fast = elastic.membrane_force(np.concatenate([x, 0 * v])).copy()
        f_fast[2] -= m * settings.gravity
        f_slow = lat.bending_force(x)  # kicked once per outer step
        total += 0.5 * small * np.sum((v * f_fast)[:, free])
        total += 0.5 * big * np.sum((v * f_slow)[:, free])
        energy.append(total)
        kinetic = max(kinetic, ke)
        cloth.advance((k + 1) * big, lambda t: np.broadcast_to(x0[0, [0, -1]], (t.size, 2, 3)))
    return np.array(energy), kinetic


def test_energy_is_conserved_without_damping_and_air():
    # The modified energy's next-order terms are O((w h)^2) of the membrane energy: measured
    # 1.4e-5 of the kinetic energy over 0.3 s; allow 1e-4.
    energy, kinetic = _shadow_energies(PhysicsSettings(damping=0.0, air=False))
    assert kinetic > 1e-3
    assert np.ptp(energy) < 1e-4 * kinetic


@pytest.mark.parametrize(
    "settings",
    [PhysicsSettings(air=False), PhysicsSettings(damping=0.0)],
    ids=["damping", "air"],
)
def test_energy_never_grows_without_input(settings):
    # Held corners at rest do no work; damping and air only remove energy. Up to the
    # conservative run's band (1e-4 of the kinetic energy) the energy never rises, and it
    # falls by more than that band (damping alone: 8e-4 of it, the swing hardly stretches
    # the cloth; air: 20 %).
    energy, kinetic = _shadow_energies(settings)
    rise = max(np.max(energy[k:] - energy[k]) for k in range(0, energy.size, 10))
    assert rise < 1e-4 * kinetic
    assert energy[-1] < energy[0] - 2e-4 * kinetic


def test_mirror_symmetric_motion_gives_a_mirror_symmetric_cloth():
    # Every force is mirror-equivariant bit for bit in the engine's frame: only the rounding
    # of the hand positions into that frame (~1e-16 m) can differ, and the asymmetric control
    # run shows that a real asymmetry is far above the 1e-9 m bound.
    n, link = 6, 0.04
    t, pos = min_jerk_hands(n, link, 0.15, [-0.1, 0.0, 0.12], squeeze=0.02)
    s = PhysicsSettings(settle_s=0.05)
    run = simulate_springs(n, n, link, t, pos, s, horizon_s=0.1)
    mid_y = START[1] + 0.5 * (n - 1) * link
    mirror = run.cloth[:, :, ::-1] * [1.0, -1.0, 1.0] + [0.0, 2 * mid_y, 0.0]
    assert np.abs(run.cloth - mirror).max() < 1e-9
    pos[:, 1, 2] += 0.01 * t / t[-1]  # hand 2 rises 1 cm more
    tilted = simulate_springs(n, n, link, t, pos, s)
    mirror = tilted.cloth[:, :, ::-1] * [1.0, -1.0, 1.0] + [0.0, 2 * mid_y, 0.0]
    assert np.abs(tilted.cloth - mirror).max() > 1e-3


def test_corners_follow_the_hand_path_exactly():
    # 0.7 ms samples are not a multiple of the 0.5 ms step and the end time is off the sample
    # grid; the corners are set to the interpolated path at every substep.
    t, pos = min_jerk_hands(4, 0.05, 0.1, [-0.05, 0.0, 0.1])
    run = simulate_springs(
        5, 4, 0.05, t, pos, PhysicsSettings(settle_s=0.02), horizon_s=0.0515, sample_dt_s=0.0007
    )
    assert run.engine == "springs" and run.version == ENGINE_VERSION
    assert math.isclose(run.t[-1], 0.1515, abs_tol=1e-12)
    assert np.all(np.diff(run.t) > 0) and np.diff(run.t).max() <= 0.0007 + 1e-12
    for h in range(2):
        for c in range(3):
            expected = np.interp(run.t, t, pos[:, h, c])
            np.testing.assert_allclose(run.hands[:, h, c], expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    assert np.abs(run.cloth[-1, -1] - run.cloth[0, -1]).max() > 0.01  # the cloth moved


def test_initial_state_is_the_rest_grid_and_stays_without_gravity():
    rows, cols, link = 5, 3, 0.05
    hand = np.stack([START, START + [0, (cols - 1) * link, 0]])[None]
    run = simulate_springs(rows, cols, link, np.zeros(1), hand, PhysicsSettings(settle_s=0.0))
    assert run.cloth.shape == (1, rows, cols, 3) and run.t.tolist() == [0.0]
    expected = START + flat_grid(rows, cols, link) + [0, 0.5 * (cols - 1) * link, 0]
    np.testing.assert_allclose(run.cloth[0], expected, rtol=0, atol=1e-15)
    still = simulate_springs(
        rows,
        cols,
        link,
        np.array([0.0, 0.001]),
        np.repeat(hand, 2, axis=0),
        PhysicsSettings(gravity=0.0, settle_s=0.05),
        horizon_s=0.05,
    )
    expected = np.broadcast_to(expected, still.cloth.shape)
    np.testing.assert_allclose(still.cloth, expected, rtol=0, atol=1e-14)


def test_default_cloth_is_stable_at_the_default_step():
    # 20 x 20, 0.03 kg, E t = 2000 N/m: the stiffest membrane mode (1.1e4 rad/s, Rayleigh rate
    # beta w^2 = 1.2e4 1/s) needs substeps with w^2 h^2 + 2 beta w^2 h <= 4: 0.108 ms. A
    # violent 50 ms min-jerk of the hands (0.28 m, peak 650 m/s^2) must run without divergence:
    # the link at each corner carries about half the cloth's inertial load over about one link
    # of width, m (g + a) / (2 Y l) = 25 %; allow twice.
    lat = SpringLattice(20, 20, 0.02, PhysicsSettings())
    w2 = 4.5 * 2000.0 / (0.03 / 400)
    limit = (-1e-4 * w2 + math.sqrt((1e-4 * w2) ** 2 + 4 * w2)) / w2
    # (the bending adds 32 (c_a + c_d) = 0.7 N/m to the 9000 N/m of the membrane bound)
    assert lat.stable_step() == pytest.approx(limit, rel=1e-4) and 1.0e-4 < limit < 1.1e-4
    t, pos = min_jerk_hands(20, 0.02, 0.05, [-0.2, 0.0, 0.2])
    run = simulate_springs(20, 20, 0.02, t, pos, PhysicsSettings(settle_s=0.02), horizon_s=0.02)
    edge = np.linalg.norm(np.diff(run.cloth[:, 0], axis=1), axis=-1) / 0.02 - 1.0
    estimate = 0.03 * (G + 5.7735 * math.hypot(0.2, 0.2) / 0.05**2) / (2 * 2000.0 * 0.02)
    assert np.all(np.isfinite(run.cloth))
    assert 0.2 * estimate < np.abs(edge).max() < 2 * estimate


def test_a_heavy_settle_drag_only_slows_the_cloth():
    # The drag is held over a step; steps are shortened so that drag * step <= 1/2, where the
    # explicit update still only shrinks velocities: 1e4 1/s (a 0.1 ms time constant) settles.
    t, pos = min_jerk_hands(4, 0.05, 0.02, [0.0, 0.0, 0.02])
    settings = PhysicsSettings(settle_s=0.02, settle_drag=1e4, air=False)
    run = simulate_springs(4, 4, 0.05, t, pos, settings)
    assert np.all(np.isfinite(run.cloth))
    # so heavily damped the cloth has barely started to fall in the 20 ms settle: the sag is
    # about g / drag * t = 2e-5 m (the drag's terminal speed times t), free fall's is 2 mm
    sag = (run.cloth[0, -1, :, 2] - (START[2] - 3 * 0.05)).min()
    assert -1e-4 < sag <= 0.0


def test_engines_registry_and_dispatch():
    assert tuple(ENGINES) == ENGINE_NAMES == ("mujoco", "springs", "batch")
    assert resolve_engine("springs") is simulate_springs
    with pytest.raises(PhysicsError, match=r"PhysicsSettings.engine must be one of .*'bullet'"):
        PhysicsSettings(engine="bullet")
    with pytest.raises(PhysicsError, match="unknown physics engine 'bullet'"):
        resolve_engine("bullet")
    t, pos = min_jerk_hands(3, 0.05, 0.01, [0.0, 0.0, 0.01])
    # a job runs the engine its settings name
    job = PhysicsJob(3, 3, 0.05, t, pos, PhysicsSettings(engine="springs", settle_s=0.0))
    (outcome,) = Runner.serial().run([job], progress=False)
    assert outcome.unwrap().engine == "springs"
    with pytest.raises(PhysicsError, match="PhysicsSettings"):
        PhysicsJob(3, 3, 0.05, t, pos, "springs")


def test_divergence_raises_one_line():
    # A hand that jumps 1 km in 1 ms leaves the cloth far behind: reported, not returned.
    t = np.array([0.0, 0.001])
    hand = np.repeat(np.stack([START, START + [0, 0.1, 0]])[None], 2, axis=0)
    hand[1] += [1000.0, 0, 0]
    with pytest.raises(PhysicsError, match="springs cloth simulation diverged") as err:
        simulate_springs(3, 3, 0.05, t, hand, PhysicsSettings(settle_s=0.0))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (PhysicsSettings(self_collision=True), "self-collision"),
        (PhysicsSettings(mass_skew=0.1), "mass_skew"),
    ],
)
def test_what_the_lattice_does_not_model_is_refused(settings, message):
    t = np.array([0.0, 0.001])
    pos = np.repeat(np.stack([START, START + [0, 0.1, 0]])[None], 2, axis=0)
    with pytest.raises(PhysicsError, match=message) as err:
        simulate_springs(3, 3, 0.05, t, pos, settings)
    assert "\n" not in str(err.value)


def test_problem_physics_engine_key():
    from foldopt import ProblemError, problem_from_string

    base = "[cloth]\nrows = 4\ncols = 4\nlink = 0.05\n[motion]\nduration = 0.2\n"
    problem = problem_from_string(base + '[physics]\nengine = "springs"\n')
    assert problem.physics.engine == "springs"
    assert problem_from_string(base).physics.engine == "mujoco"
    with pytest.raises(ProblemError, match="engine"):
        problem_from_string(base + '[physics]\nengine = "bullet"\n')


def test_perturbation_of_the_settled_state():
    # as the MuJoCo engine: every free joint displaced after the settle by an RMS of perturb_m,
    # the corners untouched, reproducible per seed; 6 x 6 = 34 free joints, so the sample RMS
    # is within 25 % of perturb_m (chi^2 with 102 degrees of freedom: ~3.5 standard deviations)
    n, link = 6, 0.04
    t, pos = min_jerk_hands(n, link, 0.05, [-0.02, 0.0, 0.02])
    s = PhysicsSettings(settle_s=0.02)
    base = simulate_springs(n, n, link, t, pos, s)
    a = simulate_springs(n, n, link, t, pos, s, perturb_m=1e-4, seed=3)
    b = simulate_springs(n, n, link, t, pos, s, perturb_m=1e-4, seed=3)
    np.testing.assert_array_equal(a.cloth, b.cloth)
    d = a.cloth[0] - base.cloth[0]
    assert np.abs(d[0, [0, -1]]).max() == 0.0
    rms = np.sqrt(np.sum(d**2) / (n * n - 2))
    assert 0.75e-4 < rms < 1.25e-4
    with pytest.raises(PhysicsError, match="perturb_m"):
        simulate_springs(n, n, link, t, pos, s, perturb_m=-1.0)
