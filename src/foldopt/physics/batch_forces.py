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

__all__ = ["RATIOS", "ClothForces", "cloth_forces", "enable_float64", "slot_tables", "total_force"]

#: The material settings a member of a batch may have of its own, and the key of its ratio to
#: the force constants' (an array along the member axis) in :meth:`ClothForces.arrays`: the
#: masses, the membrane metric, the bending matrix, each drag coefficient and the Rayleigh
#: damping of the membrane and the bending are linear in them (the tests check it against
#: each member's own cloth).
RATIOS = {
    "mass_kg": "mass_ratio",
    "membrane_stiffness": "membrane_ratio",
    "bending_stiffness": "bending_ratio",
    "drag_normal": "drag_normal_ratio",
    "drag_tangential": "drag_tangential_ratio",
    "damping": "damping_ratio",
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
            **{
                key: jnp.asarray(a, dtype=jnp.int64 if a.dtype.kind == "i" else jnp.float64)
                for key, a in slot_tables(law.triangles, self.bending).items()
            },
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


# The forces work in the component-major layout (V, 3, M) (the ``*_cm`` functions): every
# elementwise operation runs along the member axis, which vectorises. The sums onto the
# vertices are gathers, not scatters: each vertex sums the rows of its slot table (its
# triangle corners, or its bending row's nonzeros), padded with zeros, by explicit
# additions (the same operations in the same order for every number of members; XLA's
# scatter-add and reductions are slower on a CPU and compiled per shape). The public forces
# take and give (M, V, 3).


def slot_tables(triangles: np.ndarray, bending: np.ndarray) -> dict[str, np.ndarray]:
    """The gather tables of the sums onto the vertices (V vertices, T triangles):

    - ``corner_slots`` (V, K): the rows ``3 t + i`` (triangle t's corner i is the vertex) of
      a per-corner array of 3 T rows, padded with 3 T (out of range: gathered as zeros);
    - ``bend_index``, ``bend_value`` (V, J): the columns and values of each row's nonzeros of
      the bending matrix, padded with column 0 and value 0.
    """
    tri = np.asarray(triangles, int)
    nvert = bending.shape[0]
    slots: list[list[int]] = [[] for _ in range(nvert)]
    for row, vertex in enumerate(tri.ravel()):
        slots[vertex].append(row)
    corner = np.full((nvert, max(map(len, slots))), tri.size, dtype=np.int64)
    nonzero = [np.flatnonzero(row) for row in bending]
    index = np.zeros((nvert, max(1, max(map(len, nonzero)))), dtype=np.int64)
    value = np.zeros(index.shape)
    for vertex, (own, cols) in enumerate(zip(slots, nonzero, strict=True)):
        corner[vertex, : len(own)] = own
        index[vertex, : len(cols)] = cols
        value[vertex, : len(cols)] = bending[vertex, cols]
    return {"corner_slots": corner, "bend_index": index, "bend_value": value}


def _onto_vertices(p: dict, local):
    """Sum per-triangle-corner values (T, 3, 3, M) onto the vertices, (V, 3, M): each vertex
    the rows of its ``corner_slots``, the padding (row 3 T, out of range) gathered as zeros.
    (A zero row concatenated instead makes XLA fuse the sum differently for members in the
    vector and the scalar part of a loop, which changes the rounding with the batch size.)"""
    flat = local.reshape((-1,) + local.shape[2:])  # (3 T, 3, M), row t * 3 + i: tri[t, i]
    slots = p["corner_slots"]
    out = flat.at[slots[:, 0]].get(mode="fill", fill_value=0.0)
    for k in range(1, slots.shape[1]):
        out = out + flat.at[slots[:, k]].get(mode="fill", fill_value=0.0)
    return out


def _dot3(a, b):
    """The sum over the component axis 1 of ``a * b``, written out (as the sums onto the
    vertices are)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _base_cm(p: dict):
    """The rest vertices, (V, 3, 1) or, one rest mesh per member, (V, 3, M)."""
    base = p["base"]
    return base[:, :, None] if base.ndim == 2 else base


def _corners(p: dict, a):
    """A vertex array (V, 3, M) at each triangle's three corners: three (T, 3, M) arrays."""
    tri = p["triangles"]
    return a[tri[:, 0]], a[tri[:, 1]], a[tri[:, 2]]


def _membrane_corners(p: dict, xs, vs, timestep):
    """The membrane force (N) on each triangle's corners, (T, 3 corners, 3, M), from the
    corner positions and velocities (:func:`_corners`)."""
    import jax.numpy as jnp

    rest, metric = p["rest_sq"], p["metric"]
    d, s = [], []
    for e, (a, b) in enumerate(EDGES):
        edge, rate = xs[a] - xs[b], vs[a] - vs[b]
        length_sq = _dot3(edge, edge)  # (T, M)
        length = jnp.sqrt(length_sq)
        step = _dot3(edge, rate) / length * timestep
        rate_coef = p["mem_damping"] * p["damping_ratio"] / timestep
        damped = rate_coef * step * (2.0 * length - step)
        d.append(edge)
        s.append(length_sq - rest[:, e, None] + damped)
    pull = []
    for e in range(3):  # K symmetric: tension_e = sum_a s_a K_ae
        tension = s[0] * metric[:, 0, e, None] + s[1] * metric[:, 1, e, None]
        tension = tension + s[2] * metric[:, 2, e, None]
        pull.append((tension * p["membrane_ratio"])[:, None] * d[e])
    return jnp.stack([pull[1] - pull[2], pull[2] - pull[0], pull[0] - pull[1]], axis=1)


def _air_triangles(p: dict, xs, vs):
    """The aerodynamic force (N) on each triangle, (T, 3, M)."""
    import jax.numpy as jnp

    xa, xb, xc = xs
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
    rel = (vs[0] + vs[1] + vs[2]) / 3.0 - p["wind"][:, None]
    vn = _dot3(rel, normal)
    vt = rel - vn[:, None] * normal
    speed_t = jnp.sqrt(_dot3(vt, vt))
    density = p["air"][0]
    c_n, c_t = p["air"][1] * p["drag_normal_ratio"], p["air"][2] * p["drag_tangential_ratio"]
    normal_part = (c_n * area * jnp.abs(vn) * vn)[:, None] * normal
    return -0.5 * density * (normal_part + (c_t * area * speed_t)[:, None] * vt)


def membrane_cm(p: dict, x, v, timestep):
    """:func:`membrane` in the layout (V, 3, M)."""
    return _onto_vertices(p, _membrane_corners(p, _corners(p, x), _corners(p, v), timestep))


def air_cm(p: dict, x, v):
    """:func:`air` in the layout (V, 3, M)."""
    import jax.numpy as jnp

    f = _air_triangles(p, _corners(p, x), _corners(p, v)) / 3.0
    return _onto_vertices(p, jnp.broadcast_to(f[:, None], (f.shape[0], 3, *f.shape[1:])))


def bending_cm(p: dict, x, v):
    """:func:`bending` in the layout (V, 3, M): the bending matrix's nonzeros, row by row."""
    q = x - _base_cm(p) + (p["bend_damping"] * p["damping_ratio"]) * v
    index, value = p["bend_index"], p["bend_value"]
    out = q[index[:, 0]] * value[:, 0, None, None]
    for k in range(1, index.shape[1]):
        out = out + q[index[:, k]] * value[:, k, None, None]
    return -out * p["bending_ratio"]


def total_force_cm(p: dict, x, v, timestep):
    """:func:`total_force` in the layout (V, 3, M): the membrane and the air summed onto the
    vertices in one gather (each triangle's air force a third on each corner)."""
    xs, vs = _corners(p, x), _corners(p, v)
    local = _membrane_corners(p, xs, vs, timestep) + (_air_triangles(p, xs, vs) / 3.0)[:, None]
    f = _onto_vertices(p, local) + bending_cm(p, x, v)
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
