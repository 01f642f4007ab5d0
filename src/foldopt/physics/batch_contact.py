"""The batch engine's self-contact: a repulsion between vertices that are not neighbours.

With ``PhysicsSettings.self_collision`` the batch engine adds, to every free vertex i, a
frictionless penalty force from each vertex j that is not i's neighbour (does not share a
triangle with it) and is closer than the contact gap ``g = 2 collision_radius_m`` (two cloth
surfaces of that radius touch):

    f_i = sum_j k (g - |x_i - x_j|) (x_i - x_j) / |x_i - x_j|,   |x_i - x_j| < g,

so two layers cannot come closer than about ``g`` at a vertex. The sum runs over i's
:data:`CANDIDATES` nearest non-neighbours, found once per sample interval (at its start) from
all pairs; within an interval the candidates stay. This is the pair potential ``k (g - d)^2 / 2``
summed over all pairs (each pair's forces equal and opposite) as long as every vertex has at
most :data:`CANDIDATES` non-neighbours within the gap plus an interval's relative motion; with a
gap below the mesh spacing (2 mm against 2.8-4 cm on the shipped cloths) a layer has at most one
vertex that close, so a vertex sandwiched in a fold of several layers still has them all.

The stiffness is a share of the membrane's: ``k = CONTACT_SHARE w_m^2 m_min / CANDIDATES``
(``w_m^2`` the membrane's stiffest mode, ``m_min`` the lightest vertex' mass; scaled with each
member's membrane ratio). A vertex has at most :data:`CANDIDATES` contact springs, each
coupling two free masses, so by Gershgorin's bound the contacts raise the stiffest mode's
``w^2`` by at most ``2 CONTACT_SHARE w_m^2`` along the pairs' lines (the sideways stiffness
``k (g / d - 1)`` stays below ``k`` while a pair is farther than half the gap); the substep
(:func:`foldopt.physics.batch_integrate.stable_substeps`) budgets that. At the shipped cloth's
8800 rad/s membrane mode one contact stops a 2 m/s approach within about 0.7 mm, a third of
the gap.

Vertices, not surfaces: two layers can still pass through each other between vertices (the
mesh spacing is ten times the gap), as MuJoCo's flex contacts, which act on elements, would
not; the option measures how much the folds' vertices approach each other matters.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CANDIDATES",
    "CONTACT_SHARE",
    "contact_arrays",
    "contact_constants",
    "contact_force_cm",
    "nearest_cm",
]

#: Nearest non-neighbour vertices per vertex in the contact sum (refreshed each interval).
CANDIDATES = 4
#: The contacts' share of the membrane's stiffest mode (module docstring).
CONTACT_SHARE = 0.5


def contact_arrays(triangles: np.ndarray, mass: np.ndarray, membrane_w2: float, gap_m: float):
    """The contact constants: ``contact_far`` (V, V) 1.0 for the pairs that may touch (not the
    same vertex, not sharing a triangle) and 0.0 otherwise, ``contact_gap`` (m) and
    ``contact_k`` (N/m, :data:`CONTACT_SHARE` of the membrane's stiffest mode ``membrane_w2``
    (1/s^2) on the lightest vertex, over :data:`CANDIDATES`)."""
    nvert = len(mass)
    far = np.ones((nvert, nvert))
    tri = np.asarray(triangles, int)
    for a in range(3):
        for b in range(3):
            far[tri[:, a], tri[:, b]] = 0.0
    stiffness = CONTACT_SHARE * membrane_w2 * float(np.min(mass)) / CANDIDATES
    return {"contact_far": far, "contact_gap": float(gap_m), "contact_k": stiffness}


def contact_constants(forces, membrane_w2: float, radius_m: float) -> dict:
    """:func:`contact_arrays` of a cloth's force constants (a
    :class:`~foldopt.physics.batch_forces.ClothForces`) as float64 JAX arrays, for the batch
    engine's force pytree: the gap two radii ``radius_m`` (m)."""
    import jax.numpy as jnp

    arrays = contact_arrays(forces.law.triangles, forces.mass, membrane_w2, 2.0 * radius_m)
    return {key: jnp.asarray(a, dtype=jnp.float64) for key, a in arrays.items()}


def nearest_cm(p: dict, x):
    """Each vertex' :data:`CANDIDATES` nearest vertices that may touch it, (V, K, M) indices,
    from positions x (V, 3, M)."""
    import jax
    import jax.numpy as jnp

    dist_sq = sum((x[:, None, c] - x[None, :, c]) ** 2 for c in range(3))  # (V, V, M)
    dist_sq = jnp.where(p["contact_far"][..., None] > 0, dist_sq, jnp.inf)
    _, index = jax.lax.top_k(-jnp.moveaxis(dist_sq, 2, 0), CANDIDATES)  # (M, V, K)
    return jnp.moveaxis(index, 0, 2)


def contact_force_cm(p: dict, x, index):
    """The contact force (N), (V, 3, M), at positions x (V, 3, M) from the candidates ``index``
    (:func:`nearest_cm`); zero outside the gap."""
    import jax.numpy as jnp

    nvert, _, members = x.shape
    rows = jnp.moveaxis(x, 2, 1).reshape(nvert * members, 3)  # row j * M + m: vertex j, member m
    other = rows[index * members + jnp.arange(members)]  # (V, K, M, 3)
    delta = x[:, None] - jnp.moveaxis(other, 3, 2)  # (V, K, 3, M)
    dist = jnp.sqrt(delta[:, :, 0] ** 2 + delta[:, :, 1] ** 2 + delta[:, :, 2] ** 2)
    push = p["contact_k"] * p["membrane_ratio"] * jnp.maximum(p["contact_gap"] - dist, 0.0)
    part = (push / jnp.maximum(dist, 1e-12))[:, :, None] * delta
    out = part[:, 0]
    for k in range(1, index.shape[1]):
        out = out + part[:, k]
    return out
