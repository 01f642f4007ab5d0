"""Triangulations of the rectangular cloth for the MuJoCo flex, and their bending weights.

MuJoCo's grid ``flexcomp`` splits every cell along the same diagonal. Its discrete-hinge bending
(normalised so that a cylinder of curvature kappa stores the plate energy ``D kappa^2 / 2`` per
unit area) is then anisotropic: a cylinder whose generator runs along the *other* diagonal costs
about 3 times the plate value (2.9 on a 21 x 21 grid), one along the axes 0.95-1.0. It also
breaks the cloth's mirror symmetry about its centre line (the split diagonal maps to the other
one), so a mirror-symmetric motion gives a lopsided cloth.

``mesh = "isotropic"`` (the default) is mirror-symmetric about both centre lines and isotropic
in bending to first order in the curvature:

- a *centred* flex: every cell gets a centre vertex and four triangles around it; it carries the
  whole membrane and half the bending rigidity ``D``;
- two bending-only flexes on the grid vertices, the cells split along one diagonal and along the
  other, each with ``D / 8``.

Why these weights: on a mesh with the square's symmetries, the small-curvature hinge energy of a
cylinder whose generator makes an angle phi with the cloth's axes is ``a0 + a4 cos(4 phi)``
(a quadratic form in the curvature tensor). Measured in the interior of large meshes (81 x 81,
relative to the plate value): the centred mesh gives 1.5 along the axes and 1.0 along the
diagonals (``a0 = 1.25, a4 = 0.25``); the two diagonal splits overlaid at equal weight 1.0 and
2.0 (``a0 = 1.5, a4 = -0.5``). ``0.5 * centred + 0.25 * overlay`` has ``a0 = 1, a4 = 0``: the
plate energy in every direction. A finite cloth's boundary hinges lower the figure by a few
per cent on coarse grids (0.95 along the axes of a 21 x 21 cloth).

The mass is lumped on the vertices of the centred triangles by area (a third of each triangle's
area to each of its vertices): a cell's centre gets ``L^2 / 3``, an interior grid joint
``2 L^2 / 3`` of the areal density, so that a uniformly loaded flat cloth stays flat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PhysicsError

__all__ = ["MESHES", "ClothMesh", "cloth_mesh", "simulated_grid", "to_model_grid"]

#: Triangulations understood by :func:`cloth_mesh` and ``PhysicsSettings.mesh``.
MESHES = ("isotropic", "grid")
#: Share of the bending rigidity carried by the centred flex and by each diagonal split.
CENTRED_BENDING_SHARE = 0.5
DIAGONAL_BENDING_SHARE = 0.125


@dataclass(frozen=True)
class ClothMesh:
    """A triangulated cloth in its flat rest state.

    Attributes:
        points: (V, 2) rest coordinates (m) in the cloth plane: ``[(j-1) L, -(i-1) L]`` for grid
            joint (i, j), the cell centres after the ``rows * cols`` grid joints.
        grid: (rows, cols) vertex index of each grid joint.
        triangles: (F, 3) counter-clockwise vertex triples of the flex that carries the membrane
            (and the air forces).
        membrane_bending_share: Share of the bending rigidity carried by ``triangles``.
        bending: Bending-only flexes on the grid joints: (triangles (F', 3), share of D).
        masses: (V,) vertex masses (kg).
    """

    points: np.ndarray
    grid: np.ndarray
    triangles: np.ndarray
    membrane_bending_share: float
    bending: tuple[tuple[np.ndarray, float], ...]
    masses: np.ndarray


def _split(gid: np.ndarray, anti: bool) -> np.ndarray:
    """Two triangles per cell, split along the (i, j)-(i+1, j+1) diagonal or the other one."""
    a, b = gid[:-1, :-1].ravel(), gid[:-1, 1:].ravel()  # (i, j), (i, j+1)
    d, c = gid[1:, :-1].ravel(), gid[1:, 1:].ravel()  # (i+1, j), (i+1, j+1)
    if anti:
        tri = np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, c], 1)])
    else:
        tri = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return tri


def _counter_clockwise(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """The triangles with their last two vertices swapped where they run clockwise."""
    p = points[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    flip = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tri = tri.copy()
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri


def _lumped_masses(points: np.ndarray, tri: np.ndarray, mass_kg: float) -> np.ndarray:
    """(V,) masses (kg): a third of each triangle's area to each of its vertices."""
    p = points[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    share = np.bincount(tri.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(points))
    return mass_kg * share / share.sum()


def cloth_mesh(rows: int, cols: int, link_m: float, kind: str, mass_kg: float) -> ClothMesh:
    """The triangulation ``kind`` (one of :data:`MESHES`) of a rows x cols cloth.

    ``"grid"`` is MuJoCo's grid ``flexcomp`` triangulation (every cell split along the same
    diagonal, masses equal on the joints); the engine builds it as a flexcomp, this description
    serves the air forces and the tests. ``"isotropic"`` is described in the module docstring.
    """
    if kind not in MESHES:
        raise PhysicsError(f"PhysicsSettings.mesh must be one of {MESHES}, got {kind!r}")
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    gid = np.arange(rows * cols).reshape(rows, cols)
    points = np.stack([j.ravel() * link_m, -i.ravel() * link_m], axis=-1).astype(float)
    if kind == "grid":
        tri = _counter_clockwise(points, _split(gid, anti=False))
        masses = np.full(rows * cols, mass_kg / (rows * cols))
        return ClothMesh(points, gid, tri, 1.0, (), masses)
    ci, cj = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    centres = np.stack([(cj.ravel() + 0.5) * link_m, -(ci.ravel() + 0.5) * link_m], axis=-1)
    e = rows * cols + np.arange((rows - 1) * (cols - 1))
    a, b = gid[:-1, :-1].ravel(), gid[:-1, 1:].ravel()
    d, c = gid[1:, :-1].ravel(), gid[1:, 1:].ravel()
    tri = np.concatenate([np.stack(t, 1) for t in ((a, d, e), (d, c, e), (c, b, e), (b, a, e))])
    points = np.concatenate([points, centres])
    tri = _counter_clockwise(points, tri)
    bending = tuple(
        (_counter_clockwise(points, _split(gid, anti)), DIAGONAL_BENDING_SHARE)
        for anti in (False, True)
    )
    masses = _lumped_masses(points, tri, mass_kg)
    return ClothMesh(points, gid, tri, CENTRED_BENDING_SHARE, bending, masses)


def simulated_grid(rows: int, cols: int, link_m: float, s) -> tuple[int, int, float]:
    """(rows', cols', link' (m)) of the simulated cloth: the model's grid, or ``s.grid`` of the
    :class:`~foldopt.physics.PhysicsSettings` ``s``, over the same cloth size."""
    if s.grid is None or tuple(s.grid) == (rows, cols):
        return rows, cols, link_m
    r, c = s.grid
    link_r, link_c = (rows - 1) * link_m / (r - 1), (cols - 1) * link_m / (c - 1)
    if abs(link_r - link_c) > 1e-9 * link_c:
        raise PhysicsError(
            f"PhysicsSettings.grid {r} x {c} gives non-square cells on a {rows} x {cols} cloth "
            f"({link_r:.5g} m x {link_c:.5g} m); keep (rows - 1) / (cols - 1)"
        )
    return r, c, link_c


def to_model_grid(x: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Bilinear interpolation of (K, r, c, 3) joint positions onto a (rows, cols) grid of the
    same cloth (joint (i, j) sits at the cloth coordinates (i / (rows - 1), j / (cols - 1))):
    linear along the rows, then along the columns (two small matrix products)."""
    _, r, c, _ = x.shape
    if (r, c) == (rows, cols):
        return x

    def weights(n_out: int, n_in: int) -> np.ndarray:
        """(n_out, n_in) linear interpolation weights."""
        a = np.arange(n_out) * (n_in - 1) / (n_out - 1)
        i0 = np.minimum(np.floor(a).astype(int), n_in - 2)
        w = np.zeros((n_out, n_in), dtype=x.dtype)  # the positions' precision is kept
        w[np.arange(n_out), i0] = 1.0 - (a - i0)
        w[np.arange(n_out), i0 + 1] = a - i0
        return w

    k = x.shape[0]
    along_rows = np.matmul(weights(rows, r), x.reshape(k, r, c * 3))  # (K, rows, c * 3)
    out = np.matmul(weights(cols, c), along_rows.reshape(k * rows, c, 3))  # (K rows, cols, 3)
    return out.reshape(k, rows, cols, 3)
