"""The MuJoCo model of the cloth: its MJCF text, the compiled model with its vertex -> qpos map
and held corners, and the bending operator read from MuJoCo.

What the model is and how it is driven: :mod:`foldopt.physics.mujoco_engine` (this module
builds it; the engine steps it). Vertex bodies, one per mesh vertex
(:mod:`foldopt.physics.mesh`), with three world-aligned slide joints each (or MuJoCo's grid
``flexcomp`` with ``mesh = "grid"``); the two grasped corners get a huge armature.

Parameter mapping, for a 2-D flex of Young's modulus E, Poisson ratio nu and shell thickness h (see
MuJoCo's ``flex/elasticity`` reference): membrane stiffness ``Y = E h`` (N/m; the tension of a
uniaxially stretched strip is ``Y * strain`` for nu = 0), bending rigidity
``D = E h^3 / (12 (1 - nu^2))`` (N m). Given Y and D, ``h = sqrt(12 (1 - nu^2) D / Y)`` and
``E = Y / h``. Material damping is MuJoCo's Rayleigh stiffness-proportional coefficient (s), the
same on every flex.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import sparse

from ..errors import PhysicsError
from .mesh import ClothMesh, cloth_mesh
from .settings import PhysicsSettings

__all__ = ["MujocoCloth", "bending_matrix"]

#: Armature (kg) of each slide dof of the two held corners: effectively infinite mass in a step.
_CORNER_ARMATURE = 1.0e6


def _rest_grid(rows: int, cols: int, link_m: float, origin: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) rest positions (m): origin + [0, j link, -i link] for 0-based (i, j)."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return origin + np.stack([np.zeros_like(i), j, -i], axis=-1) * link_m


def _num(*values: float) -> str:
    """Space-separated, round-trip exact decimal text of numbers, for MJCF attributes."""
    return " ".join(repr(float(v)) for v in values)


def _option_xml(s: PhysicsSettings) -> tuple[str, str]:
    """The ``<option>`` element and the flex ``<contact>`` element of the cloth."""
    if s.self_collision:
        contact, flag = '<contact contype="1" conaffinity="1" selfcollide="auto"/>', ""
    else:
        contact = '<contact contype="0" conaffinity="0" selfcollide="none"/>'
        flag = '<flag contact="disable"/>'
    option = (
        f'<option timestep="{_num(s.timestep_s)}" gravity="{_num(0, 0, -s.gravity)}" '
        f'integrator="discrete" solver="Newton">{flag}</option>'
    )
    return option, contact


def _elastic(part: str, bending: bool) -> str:
    """``elastic2d`` of the flex that carries the membrane, for a model of the ``part``
    ``"all"``, ``"membrane"`` or ``"bending"`` of the cloth's elasticity."""
    if part == "bending":
        return "bend"
    return "both" if bending and part == "all" else "stretch"


def _grid_xml(
    rows: int, cols: int, link_m: float, rest: np.ndarray, s: PhysicsSettings, part: str = "all"
) -> str:
    """MJCF text of ``mesh = "grid"``: one 2-D grid flexcomp in the y-z plane.

    ``part``: ``"all"`` the whole elasticity, ``"membrane"`` without bending, ``"bending"``
    bending only.
    """
    centre = 0.5 * (rest[0, 0] + rest[-1, -1])
    option, contact = _option_xml(s)
    elastic = _elastic(part, s.bending_stiffness > 0)
    # xyaxes: the grid's local x (cols points) is world +y, its local y (rows points) world +z.
    return f"""
<mujoco model="foldopt_cloth">
  {option}
  <worldbody>
    <flexcomp name="cloth" type="grid" dim="2" dof="full" count="{cols} {rows} 1"
              spacing="{_num(link_m, link_m, link_m)}" mass="{_num(s.mass_kg)}"
              radius="{_num(s.collision_radius_m)}" pos="{_num(*centre)}" xyaxes="0 1 0 0 0 1">
      {contact}
      <edge equality="false"/>
      <elasticity young="{_num(s.young_pa)}" poisson="{_num(s.poisson)}" elastic2d="{elastic}"
                  thickness="{_num(s.thickness_m)}" damping="{_num(s.damping)}"/>
    </flexcomp>
  </worldbody>
</mujoco>
"""


def _mesh_xml(mesh: ClothMesh, origin: np.ndarray, s: PhysicsSettings, part: str = "all") -> str:
    """MJCF text of an explicit mesh: one body with x, y, z slides per vertex, raw flexes.

    The first flex (the mesh's ``triangles``) carries the membrane ``Y`` and the share ``b`` of
    the bending rigidity: thickness ``h sqrt(b)`` and Young's modulus ``Y / (h sqrt(b))``. Each
    bending-only flex of share ``s`` gets thickness ``h`` and Young's modulus ``s E``.
    ``part``: ``"all"`` the whole elasticity, ``"membrane"`` the first flex's membrane only (no
    bending flexes), ``"bending"`` the bending only.
    """
    option, contact = _option_xml(s)
    radius = _num(s.collision_radius_m)
    bodies = []
    for k, (u, w) in enumerate(mesh.points):
        m = mesh.masses[k]
        bodies.append(
            f'<body name="v{k}" pos="{_num(*(origin + [0.0, u, w]))}">'
            f'<inertial pos="0 0 0" mass="{_num(m)}" diaginertia="{_num(*[m * 1e-6] * 3)}"/>'
            '<joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>'
            '<joint type="slide" axis="0 0 1"/></body>'
        )

    def flex(name, tri, nvert, young, thickness, elastic, contact_xml):
        names = " ".join(f"v{k}" for k in range(nvert))
        return (
            f'<flex name="{name}" dim="2" radius="{radius}" body="{names}" '
            f'element="{" ".join(map(str, tri.ravel()))}">{contact_xml}'
            f'<elasticity young="{_num(young)}" poisson="{_num(s.poisson)}" '
            f'elastic2d="{elastic}" thickness="{_num(thickness)}" damping="{_num(s.damping)}"/>'
            "</flex>"
        )

    h, b = s.thickness_m, mesh.membrane_bending_share
    if s.bending_stiffness > 0:
        flexes = [
            flex(
                "cloth",
                mesh.triangles,
                len(mesh.points),
                s.membrane_stiffness / (h * math.sqrt(b)),
                h * math.sqrt(b),
                _elastic(part, True),
                contact,
            )
        ]
        if part == "membrane":
            return _mjcf(option, bodies, flexes)
        nogrid = '<contact contype="0" conaffinity="0" selfcollide="none"/>'
        for n, (tri, share) in enumerate(mesh.bending):
            flexes.append(
                flex(f"bend{n}", tri, mesh.grid.size, share * s.young_pa, h, "bend", nogrid)
            )
    else:
        flexes = [
            flex("cloth", mesh.triangles, len(mesh.points), s.young_pa, h, "stretch", contact)
        ]
    return _mjcf(option, bodies, flexes)


def _mjcf(option: str, bodies: list[str], flexes: list[str]) -> str:
    """The MJCF document of the vertex bodies and flexes."""
    return (
        f'<mujoco model="foldopt_cloth">{option}<worldbody>{"".join(bodies)}</worldbody>'
        f"<deformable>{''.join(flexes)}</deformable></mujoco>"
    )


class MujocoCloth:
    """Compiled MuJoCo cloth, its vertex -> qpos mapping, its two held corners and its air
    (the flex's triangles); the engine's cloth (``mujoco_engine``) steps it.

    Mesh vertices (``self.mesh.points``: the grid joints, then any cell centres) are numbered as
    in :mod:`foldopt.physics.mesh`; ``held=False`` builds a cloth whose corners are free (for
    tests of free fall).
    """

    def __init__(
        self,
        rows: int,
        cols: int,
        link_m: float,
        origin: np.ndarray,
        settings: PhysicsSettings,
        held: bool = True,
    ) -> None:
        import mujoco

        self.mujoco = mujoco
        self.settings = settings
        origin = np.asarray(origin, dtype=float)
        self.rest = _rest_grid(rows, cols, link_m, origin)
        self.link_m = float(link_m)
        self.mesh = cloth_mesh(rows, cols, link_m, settings.mesh, settings.mass_kg)
        explicit = settings.bending_force == "explicit" and settings.bending_stiffness > 0
        xml = self.part_xml
        try:
            spec = mujoco.MjSpec.from_string(xml("membrane" if explicit else "all"))
            held_bodies = 0
            y0, width = self.rest[0, 0, 1], self.rest[0, -1, 1] - self.rest[0, 0, 1]
            for body in spec.worldbody.bodies:  # the vertex bodies
                if settings.mass_skew:  # a left-right difference, the total unchanged
                    scale = 1.0 + settings.mass_skew * (2.0 * (body.pos[1] - y0) / width - 1.0)
                    body.mass, body.inertia = scale * body.mass, scale * body.inertia
                if held and any(
                    np.allclose(body.pos, c, rtol=0, atol=1e-6 * link_m)
                    for c in (self.rest[0, 0], self.rest[0, -1])
                ):
                    for joint in body.joints:
                        joint.armature = _CORNER_ARMATURE
                    held_bodies += 1
            self.model = spec.compile()
        except (ValueError, mujoco.FatalError) as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise PhysicsError(f"cannot build the MuJoCo cloth model: {first}") from exc
        if held_bodies != (2 if held else 0):
            raise PhysicsError(f"found {held_bodies} grasped-corner bodies in the flex, not 2")
        self.data = mujoco.MjData(self.model)
        self._map_vertices(origin, link_m)
        self.free = np.ones(len(self.mesh.points), dtype=bool)
        if held:
            self.free[self.mesh.grid[0, [0, -1]]] = False
        self.free_adr = self.vert_adr[self.free].ravel()
        self.joint_mass = self.vert_mass[self.free].repeat(3)
        self.corner_adr = np.stack([self.qadr[0, 0], self.qadr[0, -1]])  # (2, 3)
        self.corner_base = np.stack([self.base[0, 0], self.base[0, -1]])
        # B from the bending-only model: the same bodies, so the same qpos layout
        adr = tuple(map(tuple, self.vert_adr.tolist()))
        self.bending = bending_matrix(xml("bending"), adr) if explicit else None

    def part_xml(self, part: str) -> str:
        """MJCF text of the ``part`` ``"all"``, ``"membrane"`` or ``"bending"`` of this cloth's
        elasticity: the same vertex bodies (so the same qpos layout), and for ``"all"`` and
        ``"membrane"`` the same first flex (vertices and elements) as :attr:`model`."""
        rows, cols = self.rest.shape[:2]
        if self.settings.mesh == "grid":
            return _grid_xml(rows, cols, self.link_m, self.rest, self.settings, part)
        return _mesh_xml(self.mesh, self.rest[0, 0], self.settings, part)

    def _map_vertices(self, origin: np.ndarray, link_m: float) -> None:
        """Find each mesh vertex's flex vertex from its compiled position, and its slide qpos."""
        m, mesh = self.model, self.mesh
        nvert = int(m.flex_vertnum[0])
        bodies = m.flex_vertbodyid[m.flex_vertadr[0] : m.flex_vertadr[0] + nvert]
        base = m.body_pos[bodies]  # (nvert, 3), parent is the world
        expected = origin + np.column_stack([np.zeros(len(mesh.points)), mesh.points])
        # rest coordinates are multiples of link / 2: match them on that lattice
        where = {
            tuple(np.rint(2 * (p - origin) / link_m).astype(int)): k for k, p in enumerate(base)
        }
        flex_of = np.array(
            [where.get(tuple(np.rint(2 * (p - origin) / link_m).astype(int)), -1) for p in expected]
        )
        if (
            nvert != len(mesh.points)
            or np.any(flex_of < 0)
            or not np.allclose(base[flex_of], expected, rtol=0, atol=1e-9 + 1e-6 * link_m)
        ):
            raise PhysicsError("flex vertices do not match the expected rest mesh")
        vert_adr = np.empty((nvert, 3), dtype=int)
        for k, v in enumerate(flex_of):
            b = bodies[v]
            jnt = m.body_jntadr[b] + np.arange(3)
            if (
                m.body_parentid[b] != 0
                or m.body_jntnum[b] != 3
                or not np.allclose(m.body_quat[b], [1, 0, 0, 0])
                or np.any(m.jnt_type[jnt] != self.mujoco.mjtJoint.mjJNT_SLIDE)
                or not np.allclose(m.jnt_axis[jnt], np.eye(3))
            ):
                raise PhysicsError("unexpected flex body layout (need x, y, z slide joints)")
            vert_adr[k] = m.jnt_qposadr[jnt]
        if m.nq != m.nv or np.any(m.qpos0 != 0) or np.any(m.jnt_dofadr != m.jnt_qposadr):
            raise PhysicsError("unexpected flex qpos layout")
        mesh_of = np.empty(nvert, dtype=int)
        mesh_of[flex_of] = np.arange(nvert)
        elem = m.flex_elem[m.flex_elemdataadr[0] : m.flex_elemdataadr[0] + 3 * m.flex_elemnum[0]]
        self.mesh_of_flex = mesh_of  # (V,) mesh vertex id of each flex vertex
        self.triangles = mesh_of[elem.reshape(-1, 3)]  # the flex's own triangles, mesh ids
        self.vert_adr = vert_adr  # (V, 3) qpos = dof addresses
        self.vert_base = base[flex_of]  # (V, 3) m, as compiled
        self.vert_mass = m.body_mass[bodies[flex_of]]  # (V,) kg
        grid = mesh.grid
        self.index = flex_of[grid]  # (rows, cols) flex vertex ids of the grid joints
        self.base = self.vert_base[grid]  # (rows, cols, 3) m
        self.qadr = vert_adr[grid]  # (rows, cols, 3)
        # mirror partner of each mesh vertex about the centre line u = width / 2
        lattice = {tuple(np.rint(2 * p / link_m).astype(int)): k for k, p in enumerate(mesh.points)}
        width = mesh.points[grid[0, -1], 0]
        self.mirror = np.array(
            [
                lattice[tuple(np.rint(2 * np.array([width - u, w]) / link_m).astype(int))]
                for u, w in mesh.points
            ]
        )


@functools.lru_cache(maxsize=8)
def bending_matrix(xml: str, vert_adr: tuple[tuple[int, int, int], ...]) -> sparse.csr_matrix:
    """The vertex matrix ``B`` of the bending force of the bending-only model ``xml``.

    ``vert_adr``: each mesh vertex's x, y, z qpos addresses. One probe per vertex (a unit x
    displacement, ``B[:, k] = -f_x``), then a check of the whole force law on a random state
    and velocity: ``f = -(B (x) I3)(q + c v)`` to rounding.

    Raises:
        PhysicsError: If MuJoCo's bending force is not that law (another MuJoCo's bending).
    """
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER  # forces only: no implicit metric
    data = mujoco.MjData(model)
    adr = np.asarray(vert_adr, dtype=int)

    def force(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_forward(model, data)
        return data.qfrc_passive[adr].copy()  # (V, 3)

    nv = model.nv
    zero = np.zeros(nv)
    columns = []
    for k in range(len(adr)):
        q = zero.copy()
        q[adr[k, 0]] = 1.0
        columns.append(-force(q, zero)[:, 0])
    matrix = np.column_stack(columns)
    matrix[np.abs(matrix) <= 1e-14 * np.abs(matrix).max()] = 0.0
    bending = sparse.csr_matrix(matrix)
    rng = np.random.default_rng(0)
    q, v = rng.normal(scale=0.05, size=nv), rng.normal(scale=1.0, size=nv)
    damping = float(model.flex_damping[0])
    want = force(q, v)
    got = -(bending @ (q[adr] + damping * v[adr]))
    scale = np.abs(want).max()
    if not np.all(np.isfinite(want)) or np.abs(got - want).max() > 1e-9 * scale:
        raise PhysicsError(
            "MuJoCo's flex bending force is not linear in the positions and velocities "
            f"(error {np.abs(got - want).max():.3g} N of {scale:.3g} N): use "
            'bending_force = "implicit"'
        )
    return bending
