"""The MuJoCo cloth's forces in ``jax.numpy``, on a leading member axis (the batch engine's).

The forces of :mod:`foldopt.physics.mujoco_engine`'s cloth, each the port of its numpy or
MuJoCo original, for states of shape (M, V, 3) (M members, V mesh vertices in
:mod:`foldopt.physics.mesh`'s order); the engine uses their forms in the layout (V, 3, M)
(``*_cm``: the member axis last, so that every operation vectorises along it; twice as fast as
(M, V, 3) for 64 members on a CPU):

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

__all__ = ["RATIOS", "ClothForces", "cloth_forces", "enable_float64", "total_force"]

#: The material settings a member of a batch may have of its own, and the key of its ratio to
#: the force constants' (an array along the member axis) in :meth:`ClothForces.arrays`: the
#: masses, the membrane metric, the bending matrix and each drag coefficient are linear in
#: them (the tests check it against each member's own cloth).
RATIOS = {
    "mass_kg": "mass_ratio",
    "membrane_stiffness": "membrane_ratio",
    "bending_stiffness": "bending_ratio",
    "drag_normal": "drag_normal_ratio",
    "drag_tangential": "drag_tangential_ratio",
}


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
            # each member's material against these constants' (:data:`RATIOS`): ones here
            **{key: jnp.ones(1, dtype=jnp.float64) for key in RATIOS.values()},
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


# The forces work in the component-major layout (V, 3, M) (the ``*_cm`` functions): the
# gathers and the scatter move whole (3, M) blocks and every elementwise operation runs along
# the member axis, which vectorises. The public forces take and give (M, V, 3).


def _scatter(p: dict, local):
    """Sum per-triangle-vertex values (T, 3, 3, M) onto the vertices: (V, 3, M)."""
    import jax

    flat = local.reshape((-1,) + local.shape[2:])  # (3 T, 3, M), row t * 3 + i: tri[t, i]
    return jax.ops.segment_sum(flat, p["triangles"].ravel(), num_segments=p["mass"].shape[0])


def _dot3(a, b):
    """The sum over the component axis 1 of ``a * b``, written out: the same operations, in the
    same order, for every number of members (a reduction or ``einsum`` is compiled differently
    for different batch sizes, which changes the rounding)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _base_cm(p: dict):
    """The rest vertices, (V, 3, 1) or, one rest mesh per member, (V, 3, M)."""
    base = p["base"]
    return base[:, :, None] if base.ndim == 2 else base


def membrane_cm(p: dict, x, v, timestep):
    """:func:`membrane` in the layout (V, 3, M)."""
    import jax.numpy as jnp

    tri = p["triangles"]
    corner = x[tri]  # (T, 3 vertices, 3, M)
    d = corner[:, EDGES[:, 0]] - corner[:, EDGES[:, 1]]  # (T, 3 edges, 3, M)
    d_, w_ = jnp.swapaxes(d, 1, 2), None  # (T, 3 components, 3 edges, M)
    length_sq = _dot3(d_, d_)  # (T, 3, M)
    s = length_sq - p["rest_sq"][..., None]
    w = v[tri]
    w_ = jnp.swapaxes(w[:, EDGES[:, 0]] - w[:, EDGES[:, 1]], 1, 2)
    length = jnp.sqrt(length_sq)
    step = _dot3(d_, w_) / length * timestep
    s = s + (p["mem_damping"] / timestep) * step * (2.0 * length - step)
    tension = _dot3(s[:, :, None], p["metric"][..., None])  # K symmetric: sum_a s_a K_ab
    pull = (tension * p["membrane_ratio"])[:, :, None] * d
    return _scatter(p, pull[:, [1, 2, 0]] - pull[:, [2, 0, 1]])


def air_cm(p: dict, x, v):
    """:func:`air` in the layout (V, 3, M)."""
    import jax.numpy as jnp

    tri = p["triangles"]
    xa, xb, xc = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]  # (T, 3, M)
    ab, ac = xb - xa, xc - xa
    cross = jnp.stack(
        [
            ab[:, 1] * ac[:, 2] - ab[:, 2] * ac[:, 1],
            ab[:, 2] * ac[:, 0] - ab[:, 0] * ac[:, 2],
            ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0],
        ],
        axis=1,
    )
    twice_area = jnp.sqrt(_dot3(cross, cross))  # (T, M)
    normal = cross / jnp.maximum(twice_area, 1e-300)[:, None]
    area = 0.5 * twice_area
    rel = (v[tri[:, 0]] + v[tri[:, 1]] + v[tri[:, 2]]) / 3.0 - p["wind"][:, None]
    vn = _dot3(rel, normal)
    vt = rel - vn[:, None] * normal
    speed_t = jnp.sqrt(_dot3(vt, vt))
    density = p["air"][0]
    c_n, c_t = p["air"][1] * p["drag_normal_ratio"], p["air"][2] * p["drag_tangential_ratio"]
    normal_part = (c_n * area * jnp.abs(vn) * vn)[:, None] * normal
    f = -0.5 * density * (normal_part + (c_t * area * speed_t)[:, None] * vt)  # (T, 3, M)
    return _scatter(p, jnp.repeat((f / 3.0)[:, None], 3, axis=1))


def bending_cm(p: dict, x, v):
    """:func:`bending` in the layout (V, 3, M)."""
    import jax.numpy as jnp

    q = x - _base_cm(p) + p["bend_damping"] * v
    return -jnp.einsum("uw,wkm->ukm", p["bending"], q) * p["bending_ratio"]


def total_force_cm(p: dict, x, v, timestep):
    """:func:`total_force` in the layout (V, 3, M)."""
    f = membrane_cm(p, x, v, timestep) + bending_cm(p, x, v) + air_cm(p, x, v)
    f = f + mass_cm(p) * p["gravity"][:, None]
    return f * p["free"][:, None, None]


def mass_cm(p: dict):
    """The vertex masses (kg), (V, 1, M) (each member's, with its mass ratio)."""
    return p["mass"][:, None, None] * p["mass_ratio"]


def to_cm(a):
    """(M, V, 3) -> (V, 3, M)."""
    import jax.numpy as jnp

    return jnp.transpose(jnp.asarray(a), (1, 2, 0))


def from_cm(a):
    """(V, 3, M) -> (M, V, 3)."""
    import jax.numpy as jnp

    return jnp.transpose(a, (2, 0, 1))


def _member_major(fn, p: dict, x, v, *args):
    """``fn(p, x, v, *args)`` of a (V, 3, M) force on (M, V, 3) states (and base)."""
    if p["base"].ndim == 3:
        p = p | {"base": to_cm(p["base"])}
    return from_cm(fn(p, to_cm(x), to_cm(v), *args))


def membrane(p: dict, x, v, timestep):
    """MuJoCo's membrane force (N), (M, V, 3), at positions x and velocities v (M, V, 3), its
    damping's backward difference over ``timestep`` (s)."""
    return _member_major(membrane_cm, p, x, v, timestep)


def air(p: dict, x, v):
    """The aerodynamic force (N), (M, V, 3): :func:`foldopt.physics.air.aero_forces` (zero
    when the air is off: its coefficients are then zero)."""
    return _member_major(air_cm, p, x, v)


def bending(p: dict, x, v):
    """``-(B (x) I3)(q + c v)`` (N), (M, V, 3), q = x - base (base (V, 3) or, one rest mesh
    per member, (M, V, 3))."""
    return _member_major(bending_cm, p, x, v)


def total_force(p: dict, x, v, timestep):
    """All forces (N) on the vertices, (M, V, 3): membrane, bending, gravity, air; zero on the
    held corners."""
    return _member_major(total_force_cm, p, x, v, timestep)
