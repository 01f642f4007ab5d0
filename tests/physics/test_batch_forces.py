"""Tests of foldopt.physics.batch_forces: the JAX forces are the numpy ones and MuJoCo's."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from foldopt.physics import PhysicsSettings
from foldopt.physics import batch_forces as bf
from foldopt.physics.air import aero_forces
from foldopt.physics.membrane import membrane_force
from foldopt.physics.mujoco_model import MujocoCloth

ORIGIN = np.array([0.1, -0.2, 1.0])
REL = 1e-9


@functools.cache
def setup(mesh: str, bending: float = 1e-5):
    settings = PhysicsSettings(mesh=mesh, bending_stiffness=bending, wind=(0.3, -0.2, 0.1))
    cloth = MujocoCloth(6, 6, 0.05, ORIGIN, settings)
    forces = bf.cloth_forces(cloth)
    return cloth, forces, forces.arrays()


def states(cloth, members=3, seed=0):
    rng = np.random.default_rng(seed)
    base = cloth.vert_base
    x = base + rng.normal(scale=0.005, size=(members,) + base.shape)
    v = rng.normal(scale=1.0, size=x.shape)
    return x, v


def relative(got, want):
    return np.abs(np.asarray(got) - want).max() / np.abs(want).max()


@pytest.mark.parametrize("mesh", ["isotropic", "grid"])
def test_membrane_is_numpy_membrane(mesh):
    cloth, forces, p = setup(mesh)
    x, v = states(cloth)
    got = bf.membrane(p, x, v, forces.law.timestep_s)
    assert got.dtype == np.float64
    assert relative(got, membrane_force(forces.law, x, v)) < REL


@pytest.mark.parametrize("mesh", ["isotropic", "grid"])
def test_air_is_numpy_air(mesh):
    cloth, _, p = setup(mesh)
    x, v = states(cloth)
    got = bf.air(p, x, v)
    assert got.dtype == np.float64
    for m in range(len(x)):
        assert relative(got[m], aero_forces(x[m], v[m], cloth.triangles, cloth.settings)) < REL


def test_no_air_is_zero():
    settings = PhysicsSettings(air=False)
    cloth = MujocoCloth(4, 4, 0.05, ORIGIN, settings)
    p = bf.cloth_forces(cloth).arrays()
    x, v = states(cloth)
    assert np.all(np.asarray(bf.air(p, x, v)) == 0.0)


@pytest.mark.parametrize("mesh", ["isotropic", "grid"])
def test_total_is_mujoco_passive_plus_gravity_and_air(mesh):
    """Against MuJoCo's qfrc_passive of the all-elasticity model (its own bending)."""
    import mujoco

    cloth, forces, p = setup(mesh)
    model = mujoco.MjModel.from_xml_string(cloth.part_xml("all"))
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    data = mujoco.MjData(model)
    x, v = states(cloth, seed=1)
    got = np.asarray(bf.total_force(p, x, v, model.opt.timestep))
    s = cloth.settings
    for m in range(len(x)):
        data.qpos[:], data.qvel[:] = 0.0, 0.0
        data.qpos[cloth.vert_adr] = x[m] - cloth.vert_base
        data.qvel[cloth.vert_adr] = v[m]
        mujoco.mj_forward(model, data)
        want = data.qfrc_passive[cloth.vert_adr].copy()
        want += aero_forces(x[m], v[m], cloth.triangles, s)
        want[:, 2] -= s.gravity * cloth.vert_mass
        want[~cloth.free] = 0.0
        assert relative(got[m], want) < REL
    assert np.all(got[:, ~cloth.free] == 0.0)


def test_bending_is_numpy_bending():
    cloth, forces, p = setup("isotropic")
    x, v = states(cloth)
    want = -np.einsum("uw,mwk->muk", forces.bending, x - cloth.vert_base + 1e-4 * v)
    assert relative(bf.bending(p, x, v), want) < REL
    flat = replace(cloth.settings, bending_stiffness=0.0)
    assert not bf.cloth_forces(MujocoCloth(4, 4, 0.05, ORIGIN, flat)).bending.any()
