"""MuJoCo's membrane (stretch) force of a 2-D flex, written in array operations.

The same force as MuJoCo's ``elastic2d="stretch"`` elasticity of a non-interpolated 2-D flex, for
a batched engine that must simulate the same cloth as :mod:`foldopt.physics.mujoco_engine`. Only
array operations (gathers, ``einsum``, one scatter-add), so a leading batch axis works and the
code ports to ``jax.numpy`` (the scatter as ``.at[...].add``).

The law, as MuJoCo 4.1 has it (``src/engine/engine_passive.c``: ``mj_flexPassiveStretch``, with
the helpers ``mj_stretchEdgeVectors``, ``mj_stretchElongation``, ``mj_stretchTension`` and
``mj_stretchForce`` of ``src/engine/engine_core_util.h``; the metric from the compiler,
``src/user/user_mesh.cc``: ``ComputeStiffness``, ``ComputeBasis<Stencil2D>``, ``MetricTensor``).
A triangle with vertices ``x_0, x_1, x_2`` has the local edges ``e = 0, 1, 2`` = ``(1, 2), (2,
0), (0, 1)`` (edge ``e`` opposite vertex ``e``), edge vectors ``d_e = x_p - x_q`` for ``e = (p,
q)`` and squared-length changes ``s_e = |d_e|^2 - L_e^2`` (``L_e``: rest length, m). Its energy
is ``W = s' K s / 4`` with a constant symmetric 3 x 3 metric ``K`` (N/m^3) per triangle, so the
edge tensions are ``t = K s`` (N/m) and the force on the vertices is

    f_p -= t_e d_e,   f_q += t_e d_e        (N, for every local edge e = (p, q)),

a central pair force along each edge: the forces sum to zero and so do their torques.
``K_ab = mu' tr(B_a B_b) + lambda' tr(B_a) tr(B_b)`` from the rest triangle of area ``A`` and
unit normal ``n``: ``B_e = (g_e h_e' + h_e g_e') / (8 A^2)`` with ``g_e = n x (x_{e+2} - x_e)``
and ``h_e = (x_{e+1} - x_e) x n`` (indices mod 3), so that ``sum_e s_e B_e = 2 G`` (G: the
Green strain of the constant-strain triangle); ``mu' = mu A h``, ``lambda' = lambda A h / 2``
with the plane-stress Lame constants ``mu = E / (2 (1 + nu))``, ``lambda = E nu / (1 - nu^2)``
(E: Young's modulus, Pa; nu: Poisson ratio; h: thickness, m). So ``W = A h (mu tr(G^2) +
lambda tr(G)^2 / 2)``: Saint Venant-Kirchhoff, plane stress, on linear triangles; ``K`` depends
on E and h only through ``E h``. (MuJoCo 3.x's compiler had ``mu' = mu A h / 4`` and
``lambda' = A h E nu / (4 (1 + nu) (1 - 2 nu))``, the 3-D Lame constant.)

Damping (``damping`` c, s; timestep dt, s): the same metric on the squared-length change over one
step backwards, ``s^d_e = (c / dt) dL_e (2 |d_e| - dL_e)`` with ``dL_e = v_e dt`` and ``v_e =
d_e . (v_p - v_q) / |d_e|`` the edge's rate of length change (MuJoCo's ``flexedge_velocity``);
then ``t^d = K s^d`` acts like ``t``. So ``s^d = c (ds_e/dt - v_e^2 dt)``: Rayleigh damping ``c
K_m v`` with the material (Gauss-Newton) part ``K_m`` of the stiffness, plus the ``- c v_e^2 dt``
of the backward difference. It depends on the model's timestep, and vanishes for rigid motions.

The constants are read from the compiled model (:func:`membrane_law`): ``flex_stiffness`` (the
upper triangle of ``K``, 21 numbers per element, the first 6 used), ``flex_elem``,
``flex_elemedge`` with ``flexedge_length0`` (``L_e``), ``flex_damping`` and ``opt.timestep``.
:func:`triangle_metric` recomputes ``K`` from the material, as MuJoCo's compiler does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PhysicsError
from .mujoco_model import MujocoCloth

__all__ = ["MembraneLaw", "membrane_force", "membrane_law", "triangle_metric"]

#: Local edges (p, q) of a triangle, in MuJoCo's stiffness order: edge e is opposite vertex e.
EDGES = np.array([[1, 2], [2, 0], [0, 1]])


@dataclass(frozen=True)
class MembraneLaw:
    """The constants of MuJoCo's membrane force on a triangulated cloth (:func:`membrane_force`).

    Attributes:
        triangles: (T, 3) vertex ids of each triangle, in MuJoCo's local vertex order.
        rest_sq_m2: (T, 3) squared rest lengths ``L_e^2`` (m^2) of the local edges
            (:data:`EDGES`).
        metric_n_m3: (T, 3, 3) symmetric metric ``K`` (N/m^3) of each triangle.
        damping_s: Rayleigh damping coefficient ``c`` (s).
        timestep_s: The timestep ``dt`` (s) of the damping's backward difference.
        n_vertices: Number of vertices V.
    """

    triangles: np.ndarray
    rest_sq_m2: np.ndarray
    metric_n_m3: np.ndarray
    damping_s: float
    timestep_s: float
    n_vertices: int


def membrane_force(
    law: MembraneLaw, positions_m: np.ndarray, velocities_m_s: np.ndarray | None = None
) -> np.ndarray:
    """The membrane force (N) on every vertex, (..., V, 3), of positions (m) and velocities (m/s)
    of shape (..., V, 3) (any leading batch axes); no velocities: undamped.

    MuJoCo's ``mj_flexPassiveStretch`` (module docstring), the elastic and the damping part.
    Edges of zero length have no damping direction (MuJoCo's edge velocity is then undefined too).
    """
    x = np.asarray(positions_m, dtype=float)
    if x.ndim < 2 or x.shape[-2:] != (law.n_vertices, 3):
        raise PhysicsError(f"positions must be (..., {law.n_vertices}, 3), got {x.shape}")
    corner = x[..., law.triangles, :]  # (..., T, 3, 3) the triangles' vertices
    d = corner[..., EDGES[:, 0], :] - corner[..., EDGES[:, 1], :]  # (..., T, 3, 3) edge vectors
    length_sq = np.sum(d * d, axis=-1)
    s = length_sq - law.rest_sq_m2  # (..., T, 3) m^2
    if velocities_m_s is not None:
        v = np.asarray(velocities_m_s, dtype=float)
        if v.shape != x.shape:
            raise PhysicsError(f"velocities must be {x.shape} like the positions, got {v.shape}")
        if law.damping_s > 0 and law.timestep_s > 0:
            w = v[..., law.triangles, :]
            w = w[..., EDGES[:, 0], :] - w[..., EDGES[:, 1], :]
            length = np.sqrt(length_sq)
            step = np.sum(d * w, axis=-1) / length * law.timestep_s  # dL_e (m)
            s = s + (law.damping_s / law.timestep_s) * step * (2.0 * length - step)
    tension = np.einsum("...ta,tab->...tb", s, law.metric_n_m3)  # (..., T, 3) N/m, K symmetric
    pull = tension[..., None] * d  # (..., T, 3, 3): t_e d_e, N
    # vertex i is q of edge i + 1 and p of edge i + 2 (mod 3)
    local = pull[..., [1, 2, 0], :] - pull[..., [2, 0, 1], :]  # (..., T, 3 vertices, 3)
    flat = np.moveaxis(local.reshape(local.shape[:-3] + (-1, 3)), -2, 0)  # (3 T, ..., 3)
    force = np.zeros((law.n_vertices,) + x.shape[:-2] + (3,))
    np.add.at(force, law.triangles.ravel(), flat)  # jax: force.at[triangles.ravel()].add(flat)
    return np.moveaxis(force, 0, -2)


def triangle_metric(
    rest_m: np.ndarray, young_pa: float, poisson: float, thickness_m: float
) -> np.ndarray:
    """(T, 3, 3) metric ``K`` (N/m^3) of rest triangles (T, 3, 3) (m), as MuJoCo's compiler
    computes it (``user_mesh.cc``: ``ComputeStiffness<Stencil2D>``; module docstring)."""
    x = np.asarray(rest_m, dtype=float)
    cross = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=-1)  # (T,)
    normal = cross / (2.0 * area[:, None])
    rolled = [np.roll(x, -k, axis=1) for k in range(3)]  # rolled[k][:, e] = x_{e+k}
    g = np.cross(normal[:, None], rolled[2] - rolled[0])  # (T, 3 edges, 3)
    h = np.cross(rolled[1] - rolled[0], normal[:, None])
    outer = np.einsum("tei,tej->teij", g, h)
    basis = (outer + np.swapaxes(outer, -1, -2)) / (8.0 * area[:, None, None, None] ** 2)
    measure = area * thickness_m  # (T,) m^3
    mu = young_pa / (2.0 * (1.0 + poisson)) * measure
    lam = young_pa * poisson / (2.0 * (1.0 - poisson**2)) * measure
    trace = np.einsum("teii->te", basis)
    tr_bb = np.einsum("taij,tbji->tab", basis, basis)
    return mu[:, None, None] * tr_bb + lam[:, None, None] * trace[:, :, None] * trace[:, None, :]


def membrane_law(cloth: MujocoCloth) -> MembraneLaw:
    """The membrane law of ``cloth``, read from MuJoCo's compiled membrane-only model of it.

    Vertices numbered as the cloth's mesh (``cloth.mesh.points``, ``cloth.vert_adr``). Reads the
    first flex's ``flex_stiffness`` (``K``), ``flex_elemedge`` with ``flexedge_length0``
    (``L_e``), ``flex_damping`` and ``opt.timestep``.

    Raises:
        PhysicsError: If the membrane model's flex is not the cloth's (vertices, elements), or is
            not a plain 2-D flex with a stretch stiffness.
    """
    import mujoco

    model = mujoco.MjModel.from_xml_string(cloth.part_xml("membrane"))
    ref = cloth.model
    nvert, nelem = int(model.flex_vertnum[0]), int(model.flex_elemnum[0])
    va, ea = int(model.flex_vertadr[0]), int(model.flex_elemdataadr[0])
    same = (
        nvert == int(ref.flex_vertnum[0]) == len(cloth.mesh_of_flex)
        and nelem == int(ref.flex_elemnum[0])
        and np.array_equal(model.flex_elem[ea : ea + 3 * nelem], ref.flex_elem[ea : ea + 3 * nelem])
        and np.array_equal(
            model.body_pos[model.flex_vertbodyid[va : va + nvert]],
            ref.body_pos[ref.flex_vertbodyid[va : va + nvert]],
        )
    )
    adr = int(model.flex_stiffnessadr[0])
    if not same or model.flex_dim[0] != 2 or model.flex_interp[0] != 0 or adr < 0:
        raise PhysicsError("the membrane model's flex is not the cloth's plain 2-D flex")
    if getattr(model, "flex_plasticadr", [-1])[0] >= 0:
        raise PhysicsError("the membrane flex is plastic: not MuJoCo's elastic law")
    packed = model.flex_stiffness[adr : adr + 21 * nelem].reshape(nelem, 21)[:, :6]
    upper = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])  # (a, b) -> packed (a <= b) index
    metric = packed[:, upper]
    if not np.any(metric):
        raise PhysicsError("the membrane flex has no stretch stiffness")
    edge = model.flex_elemedge[model.flex_elemedgeadr[0] :][: 3 * nelem] + model.flex_edgeadr[0]
    rest = model.flexedge_length0[edge].reshape(nelem, 3)
    triangles = cloth.mesh_of_flex[model.flex_elem[ea : ea + 3 * nelem].reshape(nelem, 3)]
    return MembraneLaw(
        triangles=triangles,
        rest_sq_m2=rest * rest,
        metric_n_m3=metric,
        damping_s=float(model.flex_damping[0]),
        timestep_s=float(model.opt.timestep),
        n_vertices=nvert,
    )
