"""The MuJoCo cloth's forces in ``jax.numpy``, on a leading member axis (the batch engine's).

The forces of :mod:`foldopt.physics.mujoco_engine`'s cloth, each the port of its numpy or
MuJoCo original, for states of shape (M, V, 3) (M members, V mesh vertices in
:mod:`foldopt.physics.mesh`'s order):

- the membrane: MuJoCo's ``elastic2d="stretch"`` law, :func:`foldopt.physics.membrane.
  membrane_force`, with its constants from :func:`~foldopt.physics.membrane.membrane_law`; the
  damping's backward difference uses the step passed in (the MuJoCo engine's step);
- the bending: ``-(B (x) I3)(q + c v)``, B the cloth's linear bending matrix
  (:func:`foldopt.physics.mujoco_model.bending_matrix`), q the displacement from
  ``vert_base``;
- gravity on the vertex masses;
- the air: :func:`foldopt.physics.air.aero_forces`;
- none on the held corners (``free`` False).

Float64: :func:`enable_float64` turns JAX's ``jax_enable_x64`` flag on, process-wide, at the
batch engine's first use (a context manager around each call would not cover the arrays the
engine hands back, and JAX's x64 context managers are experimental); every array here is
created as float64 and the tests assert it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .membrane import EDGES, MembraneLaw, membrane_law
from .mujoco_model import MujocoCloth, bending_matrix

__all__ = ["ClothForces", "cloth_forces", "enable_float64", "total_force"]


def enable_float64() -> None:
    """Turn on JAX's 64-bit mode (process-wide; idempotent)."""
    import jax

    if not jax.config.read("jax_enable_x64"):
        jax.config.update("jax_enable_x64", True)


@dataclass(frozen=True)
class ClothForces:
    """The constants of the cloth's forces, as numpy arrays (a JAX pytree via :meth:`arrays`).

    Attributes:
        law: The membrane law (mesh vertex numbering).
        bending: (V, V) dense bending matrix B (N/m); zeros without bending.
        base: (V, 3) rest positions (m) of the vertices (``vert_base``).
        mass: (V,) vertex masses (kg).
        free: (V,) True for the free vertices, False for the held corners.
        damping_s: Rayleigh coefficient c (s) of the bending force.
        gravity: Gravitational acceleration (m/s^2) along -z.
        air: (density, C_n, C_t) if the air is on, else None.
        wind: (3,) wind velocity (m/s).
        grid: (G,) vertex ids of the grid joints, row by row.
    """

    law: MembraneLaw
    bending: np.ndarray
    base: np.ndarray
    mass: np.ndarray
    free: np.ndarray
    damping_s: float
    gravity: float
    air: tuple[float, float, float] | None
    wind: np.ndarray
    grid: np.ndarray

    def arrays(self) -> dict[str, Any]:
        """The arrays the jitted forces take (float64 and int64), as a dict pytree."""
        import jax.numpy as jnp

        enable_float64()
        law = self.law
        return {
            "triangles": jnp.asarray(law.triangles, dtype=jnp.int64),
            "rest_sq": jnp.asarray(law.rest_sq_m2, dtype=jnp.float64),
            "metric": jnp.asarray(law.metric_n_m3, dtype=jnp.float64),
            "mem_damping": jnp.asarray(law.damping_s, dtype=jnp.float64),
            "bending": jnp.asarray(self.bending, dtype=jnp.float64),
            "bend_damping": jnp.asarray(self.damping_s, dtype=jnp.float64),
            "base": jnp.asarray(self.base, dtype=jnp.float64),
            "mass": jnp.asarray(self.mass, dtype=jnp.float64),
            "free": jnp.asarray(self.free, dtype=jnp.float64),
            "held": jnp.asarray(np.flatnonzero(~self.free), dtype=jnp.int64),
            "grid": jnp.asarray(self.grid, dtype=jnp.int64),
            "gravity": jnp.asarray([0.0, 0.0, -self.gravity], dtype=jnp.float64),
            "air": jnp.asarray(self.air if self.air else (0.0, 0.0, 0.0), dtype=jnp.float64),
            "wind": jnp.asarray(self.wind, dtype=jnp.float64),
        }


def cloth_forces(cloth: MujocoCloth) -> ClothForces:
    """The force constants of a MuJoCo cloth (its membrane law, B whatever ``bending_force``
    says, masses, held corners and air settings)."""
    s = cloth.settings
    nvert = len(cloth.mesh.points)
    if s.bending_stiffness > 0:
        adr = tuple(map(tuple, cloth.vert_adr.tolist()))
        bending = bending_matrix(cloth.part_xml("bending"), adr).toarray()
    else:
        bending = np.zeros((nvert, nvert))
    return ClothForces(
        law=membrane_law(cloth),
        bending=bending,
        base=np.asarray(cloth.vert_base, float),
        mass=np.asarray(cloth.vert_mass, float),
        free=np.asarray(cloth.free, bool),
        damping_s=float(s.damping),
        gravity=float(s.gravity),
        air=(s.air_density, s.drag_normal, s.drag_tangential) if s.air else None,
        wind=np.asarray(s.wind, float),
        grid=np.asarray(cloth.mesh.grid, int).ravel(),
    )


def _scatter(p: dict, local):
    """Sum per-triangle-vertex values (M, T, 3, 3) onto the vertices: (M, V, 3)."""
    import jax

    tri = p["triangles"]
    flat = local.reshape(local.shape[0], -1, 3)  # (M, 3 T, 3)
    moved = jax.numpy.moveaxis(flat, 1, 0)  # (3 T, M, 3)
    summed = jax.ops.segment_sum(moved, tri.ravel(), num_segments=p["mass"].shape[0])
    return jax.numpy.moveaxis(summed, 0, 1)


def membrane(p: dict, x, v, timestep):
    """MuJoCo's membrane force (N), (M, V, 3), at positions x and velocities v (M, V, 3), its
    damping's backward difference over ``timestep`` (s)."""
    import jax.numpy as jnp

    tri = p["triangles"]
    corner = x[:, tri]  # (M, T, 3, 3)
    d = corner[:, :, EDGES[:, 0]] - corner[:, :, EDGES[:, 1]]
    length_sq = jnp.sum(d * d, axis=-1)
    s = length_sq - p["rest_sq"]
    w = v[:, tri]
    w = w[:, :, EDGES[:, 0]] - w[:, :, EDGES[:, 1]]
    length = jnp.sqrt(length_sq)
    step = jnp.sum(d * w, axis=-1) / length * timestep
    s = s + (p["mem_damping"] / timestep) * step * (2.0 * length - step)
    tension = jnp.einsum("mta,tab->mtb", s, p["metric"])
    pull = tension[..., None] * d
    local = pull[:, :, [1, 2, 0]] - pull[:, :, [2, 0, 1]]  # (M, T, 3 vertices, 3)
    return _scatter(p, local)


def air(p: dict, x, v):
    """The aerodynamic force (N), (M, V, 3): :func:`foldopt.physics.air.aero_forces` (zero
    when the air is off: its coefficients are then zero)."""
    import jax.numpy as jnp

    tri = p["triangles"]
    xa, xb, xc = x[:, tri[:, 0]], x[:, tri[:, 1]], x[:, tri[:, 2]]
    cross = jnp.cross(xb - xa, xc - xa)
    twice_area = jnp.sqrt(jnp.sum(cross * cross, axis=-1))
    normal = cross / jnp.maximum(twice_area, 1e-300)[..., None]
    area = 0.5 * twice_area
    rel = (v[:, tri[:, 0]] + v[:, tri[:, 1]] + v[:, tri[:, 2]]) / 3.0 - p["wind"]
    vn = jnp.sum(rel * normal, axis=-1)
    vt = rel - vn[..., None] * normal
    speed_t = jnp.sqrt(jnp.sum(vt * vt, axis=-1))
    density, c_n, c_t = p["air"][0], p["air"][1], p["air"][2]
    f = (
        -0.5
        * density
        * (
            (c_n * area * jnp.abs(vn) * vn)[..., None] * normal
            + (c_t * area * speed_t)[..., None] * vt
        )
    )  # (M, T, 3)
    share = jnp.broadcast_to((f / 3.0)[:, :, None, :], f.shape[:2] + (3, 3))
    return _scatter(p, share)


def bending(p: dict, x, v):
    """``-(B (x) I3)(q + c v)`` (N), (M, V, 3), q = x - base (base (V, 3) or, one rest mesh
    per member, (M, V, 3))."""
    import jax.numpy as jnp

    q = x - p["base"] + p["bend_damping"] * v
    return -jnp.einsum("uw,mwk->muk", p["bending"], q)


def total_force(p: dict, x, v, timestep):
    """All forces (N) on the vertices, (M, V, 3): membrane, bending, gravity, air; zero on the
    held corners."""

    f = membrane(p, x, v, timestep) + bending(p, x, v) + air(p, x, v)
    f = f + p["mass"][:, None] * p["gravity"]
    return f * p["free"][:, None]
