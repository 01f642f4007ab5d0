"""The spring lattice of the ``"springs"`` cloth engine: calibration, forces, energy, triangles.

A square grid of ``rows x cols`` joints with spacing ``h`` (m), positions ``x[i, j]`` (m), lumped
masses ``m_v = mass / (rows cols)`` (kg) on the joints (as in the MuJoCo engine).

Membrane (in-plane stiffness ``Y = E t``, N/m). Linear springs (tension ``k (l - l0)``) on every
grid edge (rest length ``h``) and on both diagonals of every cell (rest length ``sqrt(2) h``).
Each cell contributes ``k_s / 2`` to each of its four edges and ``k_d`` to each of its two
diagonals, so an interior edge (two cells) has ``k_s``, a boundary edge ``k_s / 2``. A uniform
small strain ``eps`` stores ``1/2 sum_e k_e (l0_e n_e.eps.n_e)^2`` per cell of area ``h^2``:

    W = 1/2 [(k_s + k_d)(e_xx^2 + e_yy^2) + 2 k_d e_xx e_yy + 4 k_d e_xy^2]     (J/m^2)

against the isotropic plane-stress sheet ``W = Y / (2 (1 - nu^2)) [e_xx^2 + e_yy^2 + 2 nu e_xx
e_yy + 2 (1 - nu) e_xy^2]``. Isotropy needs ``C66 = (C11 - C12) / 2``, i.e. ``k_d = k_s / 2``; the
central-force lattice then has ``C12 = C66`` (the Cauchy relation), hence a fixed Poisson ratio
``nu = C12 / C11 = 1/3``, and uniaxial stiffness ``C11 - C12^2 / C11 = 4 k_s / 3``. So

    k_s = 3 Y / 4,   k_d = 3 Y / 8    (N/m),   nu = 1/3 (``PhysicsSettings.poisson`` unused),

and a sheet stretched uniaxially by ``eps`` along any direction (axes and diagonals alike)
carries a tension ``Y eps`` per width, the same membrane stiffness as the MuJoCo engine's (whose
default is nu = 0: the lateral contraction differs, the stiffness does not).

Bending (rigidity ``D``, N m). A quadratic (linear-force) model on the grid lines: for every
triple of consecutive joints along a row, a column, or either diagonal, with second difference
``d = x_a - 2 x_b + x_c``, the energy ``c / 2 |d|^2`` (zero for the flat rest state). For an
out-of-plane displacement ``w = 1/2 kappa_ab x_a x_b`` a triple of spacing ``s`` along the unit
direction ``n`` has ``|d| = s^2 n.kappa.n``; one triple of each of the four kinds per cell gives

    W = h^2 / 2 [(c_a + 2 c_d)(k_xx^2 + k_yy^2) + 4 c_d k_xx k_yy + 8 c_d k_xy^2],

and matching the plate ``W = D / 2 [k_xx^2 + k_yy^2 + 2 nu k_xx k_yy + 2 (1 - nu) k_xy^2]`` is
possible (isotropically) exactly for nu = 1/3, the membrane's ratio, with

    c_a = 2 D / (3 h^2),   c_d = D / (6 h^2)    (N/m),

so a cylinder of curvature ``kappa`` (1/m) about any in-plane axis stores ``D kappa^2 A / 2``.
Triples along a boundary row or column get ``c_a / 2`` (half a strip, as the edges). For a bend
of angle ``theta`` per link the model stores ``4 sin^2(theta / 2)`` instead of ``theta^2``: 1 %
low at 0.35 rad per link (a loop of 57 mm radius on 0.02 m links).

Damping (Rayleigh, stiffness-proportional, ``damping = beta``, s): each spring's tension gets
``beta k (dv . n)``, ``dv`` the relative velocity of its ends: the force ``-beta K_m v`` with
``K_m`` the springs' material stiffness, a mode of angular frequency w gets damping ratio
``beta w / 2``, as MuJoCo's. It only removes energy (power ``-beta k (dv . n)^2`` per spring).

Air: the law of :func:`foldopt.physics.air.aero_forces` (quadratic normal drag, skin friction)
on both triangulations of every cell (the two triangles along each diagonal), each at half the
air density: the same drag as one triangulation for a flat cloth, mirror-symmetric by
construction. It is evaluated cell-wise in the engine's array layout rather than by calling
``aero_forces`` on a triangle list (whose ``np.cross`` and ``np.add.at`` cost 2 ms per call
here, and whose accumulation order is not mirror-symmetric); a test holds the two equal to
rounding.

Mirror symmetry: every force a joint receives is summed as ``(a + b)`` pairs whose members swap
under the mirror ``j -> cols - 1 - j`` (left/right edge springs, the two diagonals, ...), and
floating-point addition is commutative: in a frame whose y = 0 is the mirror plane, a mirrored
state gets exactly (bit for bit) mirrored forces.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .settings import PhysicsSettings

__all__ = ["SpringLattice"]


#: Component-major layout: a state is (6, rows, cols), positions ``q[:3]`` (m) and velocities
#: ``q[3:]`` (m/s); forces are (3, rows, cols) (N). ``grid_to_cm`` / ``cm_to_grid`` convert.


def grid_to_cm(x: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) -> (3, rows, cols), a contiguous copy."""
    return np.ascontiguousarray(np.moveaxis(np.asarray(x, float), -1, 0))


def cm_to_grid(x: np.ndarray) -> np.ndarray:
    """(3, rows, cols) -> (rows, cols, 3), a contiguous copy."""
    return np.ascontiguousarray(np.moveaxis(x, 0, -1))


class SpringLattice:
    """The discretised cloth of the ``"springs"`` engine (formulas in the module docstring).

    Arrays are component-major: positions and velocities (3, rows, cols), a state (6, rows,
    cols) with positions first. The force methods reuse internal buffers: copy what they
    return before the next call.

    Attributes:
        rows, cols: Grid size; link_m: spacing ``h`` (m).
        vertex_mass: Lumped joint mass (kg).
        k_edge, k_diag: Bulk edge and diagonal spring constants ``3 Y / 4``, ``3 Y / 8`` (N/m).
        c_axis, c_diag: Bending constants ``2 D / (3 h^2)``, ``D / (6 h^2)`` (N/m).
        triangles: (4 (rows-1)(cols-1), 3) joint indices (row-major) of both triangulations.
    """

    def __init__(self, rows: int, cols: int, link_m: float, settings: PhysicsSettings) -> None:
        self.rows, self.cols, self.link_m = rows, cols, float(link_m)
        self.settings = settings
        h, y, d = self.link_m, settings.membrane_stiffness, settings.bending_stiffness
        self.vertex_mass = settings.mass_kg / (rows * cols)
        self.k_edge, self.k_diag = 0.75 * y, 0.375 * y
        self.c_axis, self.c_diag = 2.0 * d / (3.0 * h * h), d / (6.0 * h * h)
        self.beta = settings.damping
        r, c = rows, cols
        # springs: along rows (i, j)-(i, j+1), along columns (i, j)-(i+1, j), diagonals
        # (i, j)-(i+1, j+1) and (i, j+1)-(i+1, j); boundary edges (one cell) at half stiffness
        k_row = np.full((r, c - 1), self.k_edge)
        k_row[[0, -1]] *= 0.5
        k_col = np.full((r - 1, c), self.k_edge)
        k_col[:, [0, -1]] *= 0.5
        k_dia = np.full(2 * (r - 1) * (c - 1), self.k_diag)
        self._k = np.concatenate([k_row.ravel(), k_col.ravel(), k_dia])
        self._rest = np.concatenate(
            [np.full(k_row.size + k_col.size, h), np.full(k_dia.size, math.sqrt(2.0) * h)]
        )
        self._buf = np.empty((6, self._k.size))
        self._length, self._rate = np.empty(self._k.size), np.empty(self._k.size)
        sizes = np.cumsum([0, k_row.size, k_col.size, k_dia.size // 2, k_dia.size // 2])
        shapes = [(r, c - 1), (r - 1, c), (r - 1, c - 1), (r - 1, c - 1)]

        def views(buf: np.ndarray) -> list[np.ndarray]:
            n = buf.shape[0]
            spans = zip(sizes[:-1], sizes[1:], shapes, strict=True)
            return [buf[:, a:b].reshape(n, *s) for a, b, s in spans]

        self._dviews, self._gviews = views(self._buf), views(self._buf[:3])
        self._force = np.empty((3, r, c))
        self._pair = np.empty((3, r, c))
        # bending: triples along rows, columns (boundary lines half) and the two diagonals
        c_row = np.full((r, 1), self.c_axis)
        c_row[[0, -1]] *= 0.5
        c_col = np.full((1, c), self.c_axis)
        c_col[:, [0, -1]] *= 0.5
        self._c_row, self._c_col = c_row, c_col
        self.triangles, self._groups = self._triangulate()
        self._half_air = replace(settings, air_density=0.5 * settings.air_density)
        self._wind = np.asarray(settings.wind, float).reshape(3, 1, 1, 1)

    def _triangulate(self):
        """Both triangulations, as four groups whose mirror images are each other's."""
        rows, cols = self.rows, self.cols
        idx = np.arange(rows * cols).reshape(rows, cols)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()  # (i, j), (i, j+1)
        c, e = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()  # (i+1, j), (i+1, j+1)
        groups = [
            np.stack([a, c, e], 1),  # below the diagonal (i, j)-(i+1, j+1)
            np.stack([b, e, c], 1),  # its mirror image: below (i, j+1)-(i+1, j)
            np.stack([a, e, b], 1),  # above the diagonal (i, j)-(i+1, j+1)
            np.stack([b, c, a], 1),  # its mirror image
        ]
        return np.concatenate(groups), groups

    # ------------------------------------------------------------------ forces

    def membrane_force(self, q: np.ndarray) -> np.ndarray:
        """Spring plus spring-damping force (N), (3, rows, cols), of the state ``q`` (6, r, c).

        Every joint's force is summed from pairs that the mirror swaps (right + left edge
        springs; down-right + down-left and up-left + up-right diagonals), see the module
        docstring.
        """
        vr, vc, v1, v2 = self._dviews
        np.subtract(q[:, :, 1:], q[:, :, :-1], out=vr)
        np.subtract(q[:, 1:], q[:, :-1], out=vc)
        np.subtract(q[:, 1:, 1:], q[:, :-1, :-1], out=v1)
        np.subtract(q[:, 1:, :-1], q[:, :-1, 1:], out=v2)
        d = self._buf
        length, rate = self._length, self._rate
        np.einsum("ij,ij->j", d[:3], d[:3], out=length)
        np.sqrt(length, out=length)
        np.einsum("ij,ij->j", d[3:], d[:3], out=rate)
        rate /= length  # (dv . dx) / |dx|, the stretch rate (m/s)
        rate *= self.beta
        rate += length
        rate -= self._rest
        rate *= self._k  # the tension (N)
        rate /= length
        d[:3] *= rate  # the force on each spring's first end, (3, n)
        gr, gc, g1, g2 = self._gviews
        f, pair = self._force, self._pair
        f[:, :, :-1] = gr  # from the right neighbour
        f[:, :, -1] = 0.0
        f[:, :, 1:] -= gr  # + from the left one
        f[:, :-1] += gc
        f[:, 1:] -= gc
        pair[:, :-1, :-1] = g1  # to (i+1, j+1)
        pair[:, -1] = 0.0
        pair[:, :-1, -1] = 0.0
        pair[:, :-1, 1:] += g2  # + to (i+1, j-1)
        f += pair
        pair[:, 1:, 1:] = g1  # from (i-1, j-1)
        pair[:, 0] = 0.0
        pair[:, 1:, 0] = 0.0
        pair[:, 1:, :-1] += g2  # + from (i-1, j+1)
        f -= pair
        return f

    def bending_force(self, x: np.ndarray) -> np.ndarray:
        """Bending force (N), (3, rows, cols), of positions ``x`` (3, rows, cols) (m).

        Linear in ``x``: with ``P`` the weighted second differences of a family of triples,
        joint b gets ``2 P_b - (P_a + P_c)`` from the triple centred on it and those centred on
        its two neighbours along the family's direction; the two diagonal families (mirror
        images of each other) are added as a pair.
        """
        shape = x.shape
        p = self._c_row * ((x[:, :, :-2] + x[:, :, 2:]) - 2.0 * x[:, :, 1:-1])
        centre, side = _triples(shape, p, (0, 1), (0, 0), (0, 2))
        f = centre - side
        p = self._c_col * ((x[:, :-2] + x[:, 2:]) - 2.0 * x[:, 1:-1])
        centre, side = _triples(shape, p, (1, 0), (0, 0), (2, 0))
        f += centre - side
        if self.rows > 2 and self.cols > 2:
            mid = 2.0 * x[:, 1:-1, 1:-1]
            p = self.c_diag * ((x[:, :-2, :-2] + x[:, 2:, 2:]) - mid)
            centre1, side1 = _triples(shape, p, (1, 1), (0, 0), (2, 2))
            p = self.c_diag * ((x[:, :-2, 2:] + x[:, 2:, :-2]) - mid)
            centre2, side2 = _triples(shape, p, (1, 1), (0, 2), (2, 0))
            f += (centre1 + centre2) - (side1 + side2)
        return f

    def internal_force(self, q: np.ndarray) -> np.ndarray:
        """Membrane, damping and bending force (N), (3, rows, cols), of the state ``q``."""
        f = self.membrane_force(q)
        f += self.bending_force(q[:3])
        return f

    def air_force(self, q: np.ndarray) -> np.ndarray:
        """Aerodynamic force (N), (3, rows, cols), of the state ``q`` (6, rows, cols).

        :func:`foldopt.physics.air.aero_forces`' law on the four triangles of every cell (both
        triangulations) at half the air density, computed cell-wise in the component-major
        layout and summed in mirror-swapped pairs (module docstring; a test checks it against
        ``aero_forces``).
        """
        s = self.settings
        if not s.air:
            return np.zeros((3, self.rows, self.cols))
        corner = [q[:, :-1, :-1], q[:, :-1, 1:], q[:, 1:, :-1], q[:, 1:, 1:]]  # a, b, c, e
        a, b, c, e = corner
        p0 = np.stack([a, b, a, b], axis=1)  # (6, 4, rows-1, cols-1): triangles T1..T4
        p1 = np.stack([c, e, e, c], axis=1)
        p2 = np.stack([e, c, b, a], axis=1)
        u, w = p1[:3] - p0[:3], p2[:3] - p0[:3]
        cross = np.stack(
            [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]]
        )
        twice = np.sqrt(cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2])
        normal = cross / np.maximum(twice, 1e-300)
        rel = ((p0[3:] + p1[3:]) + p2[3:]) / 3.0 - self._wind
        vn = rel[0] * normal[0] + rel[1] * normal[1] + rel[2] * normal[2]
        vt = rel - vn * normal
        speed_t = np.sqrt(vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2])
        k = -0.5 * self._half_air.air_density * (0.5 * twice) / 3.0  # a third to each vertex
        share = (k * s.drag_normal * np.abs(vn) * vn) * normal
        share += (k * s.drag_tangential * speed_t) * vt
        s1, s2, s3, s4 = share[:, 0], share[:, 1], share[:, 2], share[:, 3]
        f = np.zeros((3, self.rows, self.cols))
        f[:, :-1, :-1] = (s3 + s4) + s1  # corner a is in T1, T3, T4
        f[:, :-1, 1:] += (s4 + s3) + s2  # b: T2, T3, T4 (the mirror of a)
        low = np.zeros_like(f)
        low[:, 1:, :-1] = (s1 + s2) + s4  # c: T1, T2, T4
        low[:, 1:, 1:] += (s2 + s1) + s3  # e: T1, T2, T3 (the mirror of c)
        return f + low

    # ------------------------------------------------------------------ energy, stability

    def elastic_energy(self, x: np.ndarray) -> float:
        """Membrane plus bending energy (J) of positions ``x`` (3, rows, cols) (m)."""
        h, s = self.link_m, math.sqrt(2.0) * self.link_m
        n_row, n_col = self.rows * (self.cols - 1), (self.rows - 1) * self.cols
        k_row, k_col = self._k[:n_row], self._k[n_row : n_row + n_col]

        def springs(dx: np.ndarray, rest: float, k) -> float:
            stretch = np.sqrt(np.sum(dx * dx, axis=0)) - rest
            return 0.5 * float(np.sum(k * stretch**2))

        e = springs(x[:, :, 1:] - x[:, :, :-1], h, k_row.reshape(self.rows, -1))
        e += springs(x[:, 1:] - x[:, :-1], h, k_col.reshape(-1, self.cols))
        e += springs(x[:, 1:, 1:] - x[:, :-1, :-1], s, self.k_diag)
        e += springs(x[:, 1:, :-1] - x[:, :-1, 1:], s, self.k_diag)
        rows = (x[:, :, :-2] + x[:, :, 2:]) - 2.0 * x[:, :, 1:-1]
        e += 0.5 * float(np.sum(self._c_row * rows**2))
        cols = (x[:, :-2] + x[:, 2:]) - 2.0 * x[:, 1:-1]
        e += 0.5 * float(np.sum(self._c_col * cols**2))
        mid = 2.0 * x[:, 1:-1, 1:-1]
        e += 0.5 * self.c_diag * float(np.sum(((x[:, :-2, :-2] + x[:, 2:, 2:]) - mid) ** 2))
        e += 0.5 * self.c_diag * float(np.sum(((x[:, :-2, 2:] + x[:, 2:, :-2]) - mid) ** 2))
        return e

    def max_stiffness(self) -> float:
        """Upper bound (N/m) of the largest eigenvalue of the lattice's stiffness at rest.

        The membrane part is a sum of positive semi-definite spring terms, a subset (boundary
        ones halved) of the infinite lattice's, so it is bounded by the infinite lattice's
        maximum, ``4 k_s + 4 k_d`` (the in-plane wave of wavevector (pi / h, 0) polarised along
        it). Each bending family is ``c D2^T D2`` with D2 the (1, -2, 1) stencil, eigenvalues
        at most ``16 c``. Tension adds a geometric stiffness ``k strain`` across each spring,
        covered by the step's safety factor.
        """
        return 4.0 * (self.k_edge + self.k_diag) + 32.0 * (self.c_axis + self.c_diag)

    def stable_step(self, safety: float = 1.0) -> float:
        """Largest stable substep (s) of symplectic Euler for the membrane, times ``safety``.

        A mode ``x'' = -w^2 x - beta w^2 x'`` integrated by symplectic Euler (velocity first,
        damping explicit) is stable iff ``w^2 h^2 + 2 h beta w^2 <= 4``; with
        ``w^2 = max_stiffness / m_v`` this gives ``h``.
        """
        w2 = self.max_stiffness() / self.vertex_mass
        c = self.beta * w2
        return safety * 4.0 / (c + math.sqrt(c * c + 4.0 * w2))


def _triples(shape, p: np.ndarray, centre, first, second) -> tuple[np.ndarray, np.ndarray]:
    """``2 P`` at the triples' centres, and the sum of ``P`` over each joint's two neighbours.

    ``p`` (3, a, b) holds one value per triple; joint (i, j) takes ``p[i - o0, j - o1]`` for an
    offset ``(o0, o1)``: ``centre`` for its own triple, ``first`` and ``second`` for the two
    triples it ends. The two are summed as a pair (one ``+``), so that the mirror, which swaps
    them, gives bit for bit the mirrored sum.
    """
    a, b = p.shape[1:]
    mid = np.zeros(shape)
    mid[:, centre[0] : centre[0] + a, centre[1] : centre[1] + b] = 2.0 * p
    side = np.zeros(shape)
    side[:, first[0] : first[0] + a, first[1] : first[1] + b] = p
    side[:, second[0] : second[0] + a, second[1] : second[1] + b] += p
    return mid, side
