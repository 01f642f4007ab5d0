"""Aerodynamic forces on a triangulated cloth: quadratic normal drag and skin friction.

A 0.03 kg, 0.4 m x 0.4 m cloth falling face-on reaches its terminal velocity
``sqrt(2 m g / (rho C_n A))`` = 1.6 m/s (rho = 1.2 kg/m^3, C_n = 1.2), and the paper's motions
run at 1-5 m/s: air drag is as large as gravity, largest in the fold phase, where the free part
swings face-on. Each triangle of area ``A`` and unit normal ``n`` moving at ``v`` (the mean of
its three vertices' velocities) relative to the air (``wind``) feels

    F = -1/2 rho (C_n A |v.n| (v.n) n + C_t A |v_t| v_t),   v_t = v - (v.n) n,

the pressure drag of a flat plate on the normal component (independent of the side the normal
points to) and a small skin friction on the tangential one, shared equally by its three
vertices. Both terms only ever oppose the relative motion, so in still air they can only remove
energy. The rate they give a vertex, ``rho C_n A_v |v| / (2 m_v)``, is about 4 |v| 1/s on the
default 20 x 20 cloth: 0.01 per 0.5 ms step at 5 m/s, so an explicit force (computed from the
state at the start of the step) is stable at every step the engines use.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import sparse

from .settings import PhysicsSettings

__all__ = ["aero_forces"]


def aero_forces(
    x: np.ndarray, v: np.ndarray, triangles: np.ndarray, settings: PhysicsSettings
) -> np.ndarray:
    """Per-vertex aerodynamic force (N), shape (V, 3).

    Args:
        x: Vertex positions (m), (V, 3).
        v: Vertex velocities (m/s), (V, 3).
        triangles: Vertex indices of each triangle, (F, 3) int.
        settings: ``air``, ``air_density``, ``drag_normal``, ``drag_tangential``, ``wind``.

    Returns:
        Zeros when ``settings.air`` is False.
    """
    if not settings.air:
        return np.zeros_like(x, dtype=float)
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    ab, ac = x[b] - x[a], x[c] - x[a]
    cross = np.empty_like(ab)
    cross[:, 0] = ab[:, 1] * ac[:, 2] - ab[:, 2] * ac[:, 1]
    cross[:, 1] = ab[:, 2] * ac[:, 0] - ab[:, 0] * ac[:, 2]
    cross[:, 2] = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]
    twice_area = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    area = 0.5 * twice_area
    normal = cross / np.maximum(twice_area, 1e-300)[:, None]
    rel = (v[a] + v[b] + v[c]) / 3.0 - np.asarray(settings.wind, float)
    vn = np.einsum("ij,ij->i", rel, normal)
    vt = rel - vn[:, None] * normal
    speed_t = np.sqrt(np.einsum("ij,ij->i", vt, vt))
    half_rho = 0.5 * settings.air_density
    f = -half_rho * (
        (settings.drag_normal * area * np.abs(vn) * vn)[:, None] * normal
        + (settings.drag_tangential * area * speed_t)[:, None] * vt
    )
    return _shares(np.ascontiguousarray(triangles, dtype=np.int64).tobytes(), len(x)) @ f


@functools.lru_cache(maxsize=16)
def _shares(triangles: bytes, vertices: int) -> sparse.csr_matrix:
    """(V, F) matrix that gives each vertex a third of the force on each of its triangles
    (``triangles``: the (F, 3) int64 vertex indices, as bytes)."""
    tri = np.frombuffer(triangles, dtype=np.int64).reshape(-1, 3)
    rows, cols = tri.ravel(), np.repeat(np.arange(len(tri)), 3)
    return sparse.csr_matrix(
        (np.full(rows.size, 1.0 / 3.0), (rows, cols)), shape=(vertices, len(tri))
    )
