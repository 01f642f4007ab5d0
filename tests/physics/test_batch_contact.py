"""Tests of foldopt.physics.batch_contact: the batch engine's self-contact (a repulsion between
vertices that are not neighbours, within the contact gap)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldopt.physics import PhysicsSettings
from foldopt.physics import batch_contact as bc
from foldopt.physics import batch_forces as bf
from foldopt.physics.batch_engine import run_states, simulate_batch
from foldopt.physics.mujoco_model import MujocoCloth

from ..helpers import min_jerk_hands

N, LINK = 6, 0.05
GAP = 0.002


def _free_cloth():
    cloth = MujocoCloth(N, N, LINK, np.zeros(3), PhysicsSettings(air=False), held=False)
    forces = bf.cloth_forces(cloth)
    p = forces.arrays()
    p |= {
        k: np.asarray(a)
        for k, a in bc.contact_arrays(cloth.triangles, forces.mass, 1e8, GAP).items()
    }
    return cloth, forces, p


def test_pairs_push_apart_along_their_line_within_the_gap_and_neighbours_never():
    import jax.numpy as jnp

    cloth, forces, p = _free_cloth()
    far = p["contact_far"]
    tri = cloth.triangles
    assert far.diagonal().sum() == 0 and np.array_equal(far, far.T)
    assert all(far[a, b] == 0 for t in tri for a in t for b in t)
    i, j = 0, len(forces.base) - 1  # opposite corners: not neighbours
    assert far[i, j] == 1
    x = forces.base.copy()
    d = 0.0015
    x[j] = x[i] + [0.0, 0.0, d]  # j 1.5 mm above i
    x[1] = x[0] - [0.0, 0.0, 0.001]  # a neighbour of i 1 mm below it (2.5 mm from j): no force
    assert far[0, 1] == 0
    xs = jnp.asarray(x[:, :, None])
    p = p | {"membrane_ratio": jnp.ones(1)}
    near = bc.nearest_cm(p, xs)
    f = np.asarray(bc.contact_force_cm(p, xs, near))[:, :, 0]
    push = p["contact_k"] * (GAP - d)
    np.testing.assert_allclose(f[j], [0.0, 0.0, push], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(f[i], [0.0, 0.0, -push], rtol=1e-12, atol=1e-15)
    others = np.delete(np.arange(len(x)), [i, j])
    assert np.abs(f[others]).max() == 0.0


def test_nearest_are_the_closest_pairs_that_may_touch():
    import jax.numpy as jnp

    _, forces, p = _free_cloth()
    rng = np.random.default_rng(0)
    x = forces.base[:, :, None] + 0.03 * rng.standard_normal((len(forces.base), 3, 2))
    near = np.asarray(bc.nearest_cm(p, jnp.asarray(x)))
    for m in range(2):
        dist = np.linalg.norm(x[:, None, :, m] - x[None, :, :, m], axis=-1)
        dist[p["contact_far"] == 0] = np.inf
        want = np.sort(dist, axis=1)[:, : bc.CANDIDATES]
        got = np.take_along_axis(dist, near[:, :, m], axis=1)
        np.testing.assert_allclose(np.sort(got, axis=1), want, rtol=0, atol=0)


def test_two_layers_meeting_head_on_bounce_elastically_instead_of_passing():
    # Free vertices (no membrane, bending, air or gravity): the half of the cloth beyond its
    # middle is laid 4 mm above its mirror image and sent down at 1 m/s. Each vertex meets its
    # partner head on; the pairs are far from every other vertex (>= 4 cm), so each is a
    # head-on elastic collision of equal masses (the mesh is mirror symmetric): the velocities
    # swap (to the integrator's (h w)^2), and the pair never comes closer than the gap less
    # the penetration v / w (w = sqrt(2 k / m): the pair's relative motion's frequency).
    cloth, forces, p = _free_cloth()
    p = p | {"metric": np.zeros_like(p["metric"]), "bending_ratio": np.zeros(1)}
    p["gravity"] = np.zeros(3)
    base = forces.base
    mid = 0.5 * (N - 1) * LINK
    lower, upper = base[:, 1] < mid - 1e-9, base[:, 1] > mid + 1e-9
    x0 = base.copy()
    x0[upper, 1] = 2 * mid - base[upper, 1]
    x0[upper, 2] += 0.004
    x0[~(lower | upper), 2] += 0.5  # the middle line out of the way
    v0 = np.zeros_like(x0)
    v0[upper, 2] = -1.0
    grid = np.asarray(cloth.mesh.grid).ravel()  # vertex ids of the grid joints
    rows, cols = np.divmod(np.arange(N * N), N)
    # pairs of grid joints (col c, col N-1-c) that are not neighbours: c = 0, 1
    pairs = [(grid[r * N + c], grid[r * N + N - 1 - c]) for r in range(N) for c in (0, 1)]
    masses = forces.mass
    k = p["contact_k"]
    h = 2e-6
    t = np.linspace(0.0, 0.012, 13)
    for contact in (True, False):
        q = p if contact else {key: a for key, a in p.items() if not key.startswith("contact")}
        ((_, out, _),) = run_states(
            forces,
            q,
            x0[None],
            v0[None],
            [t],
            lambda m, w: np.zeros((w.size, 0, 3)),
            5e-4,
            substeps_s=[h],
        )
        out = out.reshape(t.size, N * N, 3)
        gaps = []
        for a, b in pairs:
            ga, gb = np.flatnonzero(grid == a)[0], np.flatnonzero(grid == b)[0]
            gaps.append(np.linalg.norm(out[:, gb] - out[:, ga], axis=-1).min())
            if contact:
                m = masses[a]
                assert masses[b] == pytest.approx(m, rel=1e-12)
                w = math.sqrt(2 * k / m)
                assert h * w < 0.1
                assert gaps[-1] > GAP - 1.0 / w
                va = (out[-1, ga] - out[-2, ga]) / 0.001
                vb = (out[-1, gb] - out[-2, gb]) / 0.001
                # symplectic Euler keeps a modified energy, within (h w)^2 relative
                np.testing.assert_allclose(va, [0.0, 0.0, -1.0], atol=(h * w) ** 2)
                np.testing.assert_allclose(vb, [0.0, 0.0, 0.0], atol=(h * w) ** 2)
        if not contact:
            assert max(gaps) < 1e-3  # they pass through each other (exact crossing at 4 ms)


def test_self_collision_changes_only_a_cloth_that_comes_near_itself():
    # A swing that never folds: no two non-neighbour vertices come within the gap, so the
    # contact adds exact zeros and only the substep changes (a smaller one: the contact's
    # share of the stiffest mode); the runs agree to the substep's effect.
    t, pos = min_jerk_hands(N, LINK, 0.2, [-0.1, 0.0, 0.1])
    s = PhysicsSettings(engine="batch")
    on = PhysicsSettings(engine="batch", self_collision=True)
    (a,) = simulate_batch(N, N, LINK, [_member(t, pos)], s, 0.05, 0.01)
    (b,) = simulate_batch(N, N, LINK, [_member(t, pos)], on, 0.05, 0.01)
    assert a.settings.self_collision is False and b.settings.self_collision is True
    assert 0 < np.abs(a.cloth - b.cloth).max() < 1e-3


def _member(t, pos):
    from foldopt.physics.batch_engine import Member

    return Member(t, pos)
