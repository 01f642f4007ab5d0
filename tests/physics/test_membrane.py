"""Tests of foldopt.physics.membrane: our membrane force is MuJoCo's, to rounding.

MuJoCo's own force is ``qfrc_passive`` at the vertices' dofs of the cloth's membrane-only model
(``MujocoCloth.part_xml("membrane")``), after ``mj_forward`` with the Euler integrator.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from foldopt.errors import PhysicsError
from foldopt.physics import PhysicsSettings
from foldopt.physics.membrane import EDGES, membrane_force, membrane_law, triangle_metric
from foldopt.physics.mujoco_model import MujocoCloth

#: (rows = cols, link (m)) of the cloths
SIZES = ((10, 0.04), (6, 0.06))
MESHES = ("isotropic", "grid")
ORIGIN = np.array([0.1, -0.2, 1.0])
#: Relative agreement with MuJoCo: max abs difference / max abs force.
REL = 1e-9


@functools.cache
def setup(n: int, link: float, mesh: str, poisson: float = 0.0):
    """(cloth, law, MuJoCo membrane model, its data) of an n x n cloth."""
    import mujoco

    cloth = MujocoCloth(n, n, link, ORIGIN, PhysicsSettings(mesh=mesh, poisson=poisson))
    model = mujoco.MjModel.from_xml_string(cloth.part_xml("membrane"))
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER  # forces only: no implicit metric
    return cloth, membrane_law(cloth), model, mujoco.MjData(model)


def mujoco_force(n, link, mesh, x, v):
    """MuJoCo's membrane force (V, 3) (N) at positions x and velocities v (V, 3)."""
    import mujoco

    cloth, _, model, data = setup(n, link, mesh)
    data.qpos[:], data.qvel[:] = 0.0, 0.0
    data.qpos[cloth.vert_adr] = x - cloth.vert_base
    data.qvel[cloth.vert_adr] = v
    mujoco.mj_forward(model, data)
    return data.qfrc_passive[cloth.vert_adr].copy()


def relative(got, want):
    return np.abs(got - want).max() / np.abs(want).max()


def states(cloth, seed, damped):
    """Two perturbed states (2, V, 3) of the rest cloth, 3 mm and 1 cm, and their velocities."""
    rng = np.random.default_rng(seed)
    base = cloth.vert_base
    x = base + rng.normal(size=(2,) + base.shape) * np.array([0.003, 0.01])[:, None, None]
    v = rng.normal(scale=1.0, size=x.shape) if damped else np.zeros_like(x)
    return x, v


def rigid(cloth, seed):
    """A rigid rotation and translation of the rest cloth, with a rigid velocity field."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.linalg.det(q))
    centre = cloth.vert_base.mean(axis=0)
    x = (cloth.vert_base - centre) @ rotation.T + centre + rng.normal(size=3)
    omega, u = rng.normal(scale=5.0, size=3), rng.normal(size=3)
    return x, np.cross(omega, x - centre) + u


def force_scale(cloth) -> float:
    """Y L (N): the tension of a link-wide strip at 100 % strain, the scale of 'zero'."""
    return cloth.settings.membrane_stiffness * cloth.link_m


@pytest.mark.parametrize("damped", [False, True], ids=["undamped", "damped"])
@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("n, link", SIZES, ids=[f"{n}x{n}" for n, _ in SIZES])
def test_force_is_mujocos(n, link, mesh, damped):
    cloth, law, _, _ = setup(n, link, mesh)
    assert law.damping_s == cloth.settings.damping > 0
    x, v = states(cloth, seed=n, damped=damped)
    batch = membrane_force(law, x, v if damped else None)  # (2, V, 3), one batched call
    for k in range(len(x)):
        want = mujoco_force(n, link, mesh, x[k], v[k])
        assert np.abs(want).max() > 1.0  # N: a real force, not rounding
        assert relative(batch[k], want) < REL
        assert relative(membrane_force(law, x[k], v[k]), want) < REL


@pytest.mark.parametrize("mesh", MESHES)
def test_damping_is_mujocos_and_not_plain_rayleigh(mesh):
    """The damping part alone (damped minus undamped force) is MuJoCo's; it differs from the
    plain Rayleigh ``c K_m v`` by the backward difference's ``- c v_e^2 dt`` term."""
    n, link = SIZES[1]
    cloth, law, _, _ = setup(n, link, mesh)
    x, v = states(cloth, seed=3, damped=True)
    x, v = x[1], v[1]
    ours = membrane_force(law, x, v) - membrane_force(law, x)
    want = mujoco_force(n, link, mesh, x, v) - mujoco_force(n, link, mesh, x, 0 * v)
    assert relative(ours, want) < REL
    instant = replace(law, timestep_s=1e-12)  # dt -> 0: c K_m v
    rayleigh = membrane_force(instant, x, v) - membrane_force(instant, x)
    assert 1e-4 < relative(rayleigh, want) < 0.1


@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("n, link", SIZES, ids=[f"{n}x{n}" for n, _ in SIZES])
def test_zero_force_at_rest(n, link, mesh):
    cloth, law, _, _ = setup(n, link, mesh)
    still = np.zeros_like(cloth.vert_base)
    assert np.abs(membrane_force(law, cloth.vert_base, still)).max() < 1e-12 * force_scale(cloth)
    assert np.abs(mujoco_force(n, link, mesh, cloth.vert_base, still)).max() < 1e-12 * force_scale(
        cloth
    )


@pytest.mark.parametrize("damped", [False, True], ids=["undamped", "damped"])
@pytest.mark.parametrize("mesh", MESHES)
def test_newtons_third_law(mesh, damped):
    """Central pair forces: no net force and no net torque about the origin."""
    n, link = SIZES[0]
    cloth, law, _, _ = setup(n, link, mesh)
    x, v = states(cloth, seed=7, damped=damped)
    f = membrane_force(law, x, v)
    size = np.abs(f).max(axis=(-2, -1))  # (2,) N
    assert np.all(np.abs(f.sum(axis=-2)).max(axis=-1) < 1e-12 * size)
    torque = np.cross(x, f).sum(axis=-2)  # about the origin, the cloth about 1 m away
    assert np.all(np.abs(torque).max(axis=-1) < 1e-12 * size * np.abs(x).max())


@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("n, link", SIZES, ids=[f"{n}x{n}" for n, _ in SIZES])
def test_rigid_motion_gives_zero_force(n, link, mesh):
    cloth, law, _, _ = setup(n, link, mesh)
    x, v = rigid(cloth, seed=n)
    assert np.abs(membrane_force(law, x, v)).max() < 1e-12 * force_scale(cloth)
    assert np.abs(mujoco_force(n, link, mesh, x, v)).max() < 1e-12 * force_scale(cloth)


@pytest.mark.parametrize("poisson", [0.0, 0.3, 0.45])
@pytest.mark.parametrize("mesh", MESHES)
def test_metric_from_the_material_is_mujocos(mesh, poisson):
    """MuJoCo's compiled ``flex_stiffness`` is our ``triangle_metric`` of the rest triangles;
    only ``E h`` matters (the mesh flex gets its own E and h, of product Y)."""
    n, link = SIZES[1]
    cloth, law, _, _ = setup(n, link, mesh, poisson)
    metric = triangle_metric(
        cloth.vert_base[law.triangles], cloth.settings.membrane_stiffness, poisson, 1.0
    )
    assert relative(metric, law.metric_n_m3) < 1e-12


def test_energy_is_saint_venant_kirchhoff():
    """``s' K s / 4`` of a homogeneous deformation F of one triangle is ``A h (mu tr(G^2) +
    lambda tr(G)^2 / 2)``, G the in-plane Green strain, plane-stress Lame constants."""
    rng = np.random.default_rng(0)
    young, poisson, thickness = 3.0e5, 0.3, 2e-3
    rest = rng.normal(size=(1, 3, 3))
    metric = triangle_metric(rest, young, poisson, thickness)[0]
    a, b = rest[0, 1] - rest[0, 0], rest[0, 2] - rest[0, 0]
    area = 0.5 * np.linalg.norm(np.cross(a, b))
    tangent = np.linalg.qr(np.column_stack([a, b]))[0].T  # (2, 3) orthonormal in-plane axes
    for _ in range(5):
        f = np.eye(3) + rng.normal(scale=0.1, size=(3, 3))
        moved = rest[0] @ f.T
        d0 = rest[0, EDGES[:, 0]] - rest[0, EDGES[:, 1]]
        d = moved[EDGES[:, 0]] - moved[EDGES[:, 1]]
        s = np.sum(d * d, axis=1) - np.sum(d0 * d0, axis=1)
        green = 0.5 * (tangent @ f.T @ f @ tangent.T - np.eye(2))
        mu, lam = young / (2 * (1 + poisson)), young * poisson / (1 - poisson**2)
        svk = area * thickness * (mu * np.trace(green @ green) + 0.5 * lam * np.trace(green) ** 2)
        assert np.isclose(s @ metric @ s / 4, svk, rtol=1e-12, atol=0)


def test_bad_shapes_raise():
    cloth, law, _, _ = setup(*SIZES[1], "grid")
    with pytest.raises(PhysicsError, match="positions"):
        membrane_force(law, cloth.vert_base[:-1])
    with pytest.raises(PhysicsError, match="velocities"):
        membrane_force(law, cloth.vert_base, np.zeros((2,) + cloth.vert_base.shape))
