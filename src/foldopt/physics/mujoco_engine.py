"""Independent cloth physics in MuJoCo, used to check the algebraic cloth model.

The cloth is a MuJoCo 2-D flex, one point-mass body with three world-aligned slide joints per
vertex, with continuum elasticity (a Saint Venant-Kirchhoff membrane plus a discrete-hinge
bending model) integrated by MuJoCo's ``discrete`` integrator, which is implicit in position and
therefore stable for the stiff membrane at a 0.5 ms step. Requires MuJoCo >= 4. The triangulation
is ``PhysicsSettings.mesh`` (:mod:`foldopt.physics.mesh`): by default mirror-symmetric and
isotropic in bending (raw ``<flex>`` elements with cell-centre vertices), or MuJoCo's grid
``flexcomp`` (``"grid"``, the engine before the mesh choice existed).

Grid convention (0-based arrays, 1-based names): joint (i, j) is ``cloth[k, i-1, j-1]``; row i
counts away from the grasped edge (i = 1 is the grasped edge) and column j runs along it. Hand 1
holds joint (1, 1), hand 2 holds joint (1, cols). World z is up, gravity is -z. The rest (and
initial) position of joint (i, j) is ``hand1_start + [0, (j-1) link, -(i-1) link]``: the grasped
edge runs along +y and the cloth hangs straight down. Only the grid joints are output (cell
centres are not).

Driving the corners: the two grasped joints are prescribed kinematically. Their slide dofs get a
huge armature (``_CORNER_ARMATURE``), so inside a step the cloth cannot accelerate them (drift
~1e-13 m per step). Before each step their qpos is set to the commanded position and their qvel to
the secant velocity of the commanded path over that step (so the implicit solve and the elastic
damping see the true corner motion); after the step their qpos is overwritten with the commanded
position. The corners thus follow the commanded path exactly (to rounding) at every step, and
between hand samples the path is the linear interpolation of ``hand_pos``. (A flexcomp ``pin`` can
only attach to the flexcomp's single parent body, and MuJoCo does not support mocap attachments of
elastic flexes, hence this design.)

Parameter mapping (MuJoCo's Young's modulus and thickness from the membrane stiffness ``Y`` and
the bending rigidity ``D``): :mod:`foldopt.physics.mujoco_model`, which builds the model.

Bending (``PhysicsSettings.bending_force``): MuJoCo's bending energy of a 2-D flex is quadratic
in the vertex positions (its discrete-hinge model with constant coefficients on a flat rest
mesh), so its bending force is exactly linear: ``f = -(B (x) I3)(q + c v)`` with a constant,
symmetric vertex matrix ``B``, ``c`` the Rayleigh damping coefficient, ``q`` the displacements
from rest and ``v`` the velocities. With ``"explicit"`` (the default) the flexes carry only the
membrane (``elastic2d="stretch"``) and the engine applies that force itself through
``qfrc_applied`` before every step, from the state at its start. ``B`` is read once per cloth
from a bending-only copy of the model (one probe per vertex; verified on a random state and
velocity against MuJoCo's force, to rounding). MuJoCo's implicit step assembles the bending
stiffness of every hinge at every step, which was 80 % of a step's cost on the 10 x 10 cloth;
the cloth's bending is so soft (its fastest bending mode about 60 rad/s on a 4.4 cm grid) that
an explicit force is stable at any step the membrane allows (``omega h = 0.03`` at 0.5 ms), and
differs from the implicit one by ``O(h)`` of the bending force. ``"implicit"`` keeps MuJoCo's
own bending inside its implicit step.

Air: MuJoCo's own fluid models act on bodies (their equivalent inertia box) or on
geoms with ``fluidshape="ellipsoid"``; flex vertices are point-mass bodies without geoms, so they
see no drag from it that depends on the cloth's surface. The engine therefore applies
:func:`foldopt.physics.air.aero_forces` on the membrane flex's own triangles before every step,
through ``qfrc_applied`` on the free vertices (explicit; stable at the engine's steps, see
:mod:`foldopt.physics.air`). The held corners get none: they are prescribed.

Physics note: a sheet hung from two corners is in compression just below its top edge and, having
almost no bending stiffness, buckles out of plane (a few mm for a 0.2 m cloth) once round-off has
grown; the perfectly planar hanging state is an unstable equilibrium. The wrinkling grows fast
(e-folding time about 15 ms), so it also amplifies rounding into left-right differences; the
settled state of a symmetric start is therefore symmetrised (see :meth:`_Cloth.symmetrise`).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .air import aero_forces
from .mesh import simulated_grid, to_model_grid
from .mujoco_model import MujocoCloth
from .run import Progress, Samples, check_inputs, checked_settings, hands_at, sample_times
from .settings import PhysicsRun, PhysicsSettings, check_perturbation
from .settle import settle_key, settled_state

__all__ = ["simulate_cloth"]


class _Cloth(MujocoCloth):
    """The MuJoCo cloth in motion: its state read and symmetrised, its explicit forces, its
    steps with the corners on a path (the model itself: :class:`MujocoCloth`)."""

    def symmetrise(self) -> None:
        """Average the state with its mirror image about the centre line (y = mid-width).

        For a mirror-symmetric mesh whose held corners are at the same x and z. Used on the
        settled state: the compressed region under the top edge wrinkles (e-folding time about
        15 ms on an 8 x 8 cloth), so the settle amplifies rounding into a left-right difference
        (0.05 mm after 0.5 s) that would keep growing in the motion.
        """
        d, adr = self.data, self.vert_adr
        partner = adr[self.mirror]
        sign = np.array([1.0, -1.0, 1.0])
        for field in (d.qpos, d.qvel, d.qacc_warmstart):
            field[adr] = 0.5 * (field[adr] + sign * field[partner])
        d.qfrc_applied[:] = 0.0

    def positions(self) -> np.ndarray:
        """(rows, cols, 3) grid joint positions (m) from qpos (valid right after a step)."""
        return self.base + self.data.qpos[self.qadr]

    def vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (m) and velocities (m/s) of all mesh vertices, (V, 3) each."""
        d = self.data
        return self.vert_base + d.qpos[self.vert_adr], d.qvel[self.vert_adr]

    def set_drag(self, rate: float) -> None:
        """Set a drag of ``rate`` (1/s) times the joint mass on every free slide dof."""
        self.model.dof_damping[self.free_adr] = rate * self.joint_mass

    def unstable(self) -> bool:
        """True if MuJoCo flagged a bad step (it then silently resets the state)."""
        return self.data.warning[self.mujoco.mjtWarning.mjWARN_BADQACC].number > 0

    def bending_force(self) -> np.ndarray:
        """(V, 3) explicit bending force (N) at the current state; zeros if MuJoCo applies it."""
        d = self.data
        if self.bending is None:
            return np.zeros((len(self.mesh.points), 3))
        return self._bending_at(d.qpos[self.vert_adr], d.qvel[self.vert_adr])

    def _bending_at(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``-(B (x) I3)(q + c v)`` (N) for displacements ``q`` (m) and velocities ``v`` (m/s),
        (V, 3) each."""
        return -(self.bending @ (q + self.settings.damping * v))

    def elastic_forces(self) -> np.ndarray:
        """(V, 3) elastic forces (N): MuJoCo's passive forces (valid after ``mj_forward``) and
        the explicit bending force."""
        return self.data.qfrc_passive[self.vert_adr] + self.bending_force()

    def apply_forces(self) -> None:
        """Set ``qfrc_applied`` to the explicit forces (N) on the free vertices at this state.

        The air forces (:mod:`foldopt.physics.air` says why an explicit force is stable at the
        engine's steps) and, with ``bending_force = "explicit"``, MuJoCo's bending force
        ``-(B (x) I3)(q + c v)`` (module docstring). The held corners get none.
        """
        if not self.settings.air and self.bending is None:
            return
        d = self.data
        q, v = d.qpos[self.vert_adr], d.qvel[self.vert_adr]  # read once for both forces
        force = np.zeros_like(q)
        if self.settings.air:
            force += aero_forces(self.vert_base + q, v, self.triangles, self.settings)
        if self.bending is not None:
            force += self._bending_at(q, v)
        force[~self.free] = 0.0
        self.data.qfrc_applied[self.vert_adr] = force

    def advance(self, corner: np.ndarray | None, h: np.ndarray) -> None:
        """Take steps ``h`` ((n,), s) with the corners on the path ``corner`` ((n+1, 2, 3), m).

        ``corner=None`` (a cloth built with ``held=False``): no vertex is prescribed.
        """
        mj, m, d = self.mujoco, self.model, self.data
        adr = self.corner_adr
        if corner is not None:
            q = corner - self.corner_base
            v = np.diff(q, axis=0) / h[:, None, None]  # secant velocity of each step
        for s in range(h.size):
            if m.opt.timestep != h[s]:
                m.opt.timestep = h[s]
            if corner is not None:
                d.qpos[adr] = q[s]
                d.qvel[adr] = v[s]
            self.apply_forces()
            mj.mj_step(m, d)
            if corner is not None:
                d.qpos[adr] = q[s + 1]


def _steps(t0: float, t1: float, h_max: float) -> np.ndarray:
    """Equal steps (s) covering [t0, t1], none longer than h_max (up to 1e-9 relative slack)."""
    n = max(1, math.ceil((t1 - t0) / h_max - 1e-9))
    return np.full(n, (t1 - t0) / n)


def _settle(cloth: _Cloth, hand_start: np.ndarray, s: PhysicsSettings) -> np.ndarray:
    """Settle the cloth with its corners at ``hand_start`` (2, 3); its integration state."""
    mj = cloth.mujoco
    if s.settle_s > 0:
        h = _steps(0.0, s.settle_s, s.timestep_s)
        cloth.set_drag(s.settle_drag)
        cloth.advance(np.repeat(hand_start[None], h.size + 1, axis=0), h)
        cloth.set_drag(0.0)
    else:
        cloth.data.qpos[cloth.corner_adr] = hand_start - cloth.corner_base
    # a symmetric start: corner 2 where the rest grid has it (hand 1 + width along y)
    width = cloth.rest[0, -1] - cloth.rest[0, 0]
    if s.mesh == "isotropic" and np.allclose(hand_start[1] - hand_start[0], width, atol=1e-9):
        cloth.symmetrise()
        cloth.data.qpos[cloth.corner_adr] = hand_start - cloth.corner_base
    state = np.empty(mj.mj_stateSize(cloth.model, mj.mjtState.mjSTATE_INTEGRATION))
    mj.mj_getState(cloth.model, cloth.data, state, mj.mjtState.mjSTATE_INTEGRATION)
    return state


def _start_state(cloth, hand_start, settings, cache, cache_dir, perturb_m, seed):
    """Put the cloth in its settled (and perturbed) state; True if the state was reused."""
    mj, m, d = cloth.mujoco, cloth.model, cloth.data
    key = settle_key(
        len(cloth.rest),
        cloth.rest.shape[1],
        cloth.link_m,
        hand_start,
        settings,
        "mujoco",
        mj.__version__,
    )
    size = mj.mj_stateSize(m, mj.mjtState.mjSTATE_INTEGRATION)
    settled = settled_state(
        key, size, lambda: _settle(cloth, hand_start, settings), cache=cache, cache_dir=cache_dir
    )
    mj.mj_setState(m, d, settled.state, mj.mjtState.mjSTATE_INTEGRATION)
    if perturb_m > 0:
        rng = np.random.default_rng(seed)
        free = cloth.vert_adr[cloth.free]
        d.qpos[free] += rng.normal(scale=perturb_m / math.sqrt(3.0), size=free.shape)
    return settled.reused


def simulate_cloth(
    rows: int,
    cols: int,
    link_m: float,
    hand_t: np.ndarray,
    hand_pos: np.ndarray,
    settings: PhysicsSettings | None = None,
    horizon_s: float = 0.0,
    sample_dt_s: float = 0.001,
    progress: bool = False,
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    perturb_m: float = 0.0,
    seed: int | None = None,
) -> PhysicsRun:
    """Simulate a hanging cloth whose two grasped corners follow a hand trajectory.

    The cloth starts hanging straight down from hand 1's start position (grid convention in the
    module docstring), settles for ``settings.settle_s`` with both corners held at the hands'
    start positions (the settled state is computed once and reused, see
    :mod:`foldopt.physics.settle`), then its corners follow the linear interpolation of
    ``hand_pos`` exactly; after ``hand_t[-1]`` they stay at the last position for ``horizon_s``
    more seconds. With ``settings.grid`` the cloth is simulated on that grid and its joints are
    interpolated back onto the (rows, cols) grid.

    Args:
        rows: Number of grid rows (>= 2); row 1 is the grasped edge.
        cols: Number of grid columns (>= 2) along the grasped edge.
        link_m: Grid spacing (m) of the unstretched cloth.
        hand_t: (K,) strictly increasing sample times (s) of the hand trajectory, hand_t[0] = 0.
        hand_pos: (K, 2, 3) positions (m) of the corners held by hand 1 (joint (1, 1)) and
            hand 2 (joint (1, cols)). Hand 2 normally starts (cols - 1) link along +y from
            hand 1; otherwise the cloth starts with its grasped edge stretched or compressed.
        settings: Material and numerical settings (default :class:`PhysicsSettings`).
        horizon_s: Simulated time (s) after the end of the motion, hands at rest.
        sample_dt_s: Output sample spacing (s). Samples are at 0, dt, 2 dt, ... and at the final
            time ``hand_t[-1] + horizon_s``; each sample interval is split into equal steps no
            longer than ``settings.timestep_s``.
        progress: Show a tqdm progress bar over simulated time, if tqdm is importable.
        cache: Reuse (and store) the settled state; False settles from scratch, caching nothing.
        cache_dir: Base folder of the disk cache (default ``$FOLDOPT_CACHE`` or
            ``~/.cache/foldopt``).
        perturb_m: After the settle, displace every free vertex (the held corners excepted) by
            an independent Gaussian vector of RMS length ``perturb_m`` (m), e.g. 1e-6 m for an
            ensemble of runs; 0 leaves the settled state exact.
        seed: Seed of that perturbation (``numpy.random.default_rng``).

    Returns:
        The sampled cloth and hand positions, with timing and provenance.

    Raises:
        PhysicsError: On invalid input, a model MuJoCo cannot build, or divergence (NaN, a step
            MuJoCo flags as unstable, or a joint more than 10 m plus the cloth's size from the
            midpoint of the hands).
    """
    start = time.perf_counter()
    settings = checked_settings(settings)
    hand_t, hand_pos = check_inputs(rows, cols, link_m, hand_t, hand_pos, horizon_s, sample_dt_s)
    perturb_m = check_perturbation(perturb_m)
    link_m, sample_dt_s = float(link_m), float(sample_dt_s)
    t = sample_times(float(hand_t[-1]) + float(horizon_s), sample_dt_s)
    hands = hands_at(t, hand_t, hand_pos)
    sim_rows, sim_cols, sim_link = simulated_grid(rows, cols, link_m, settings)
    cloth = _Cloth(sim_rows, sim_cols, sim_link, hand_pos[0, 0], settings)
    samples = Samples(t, hands, (sim_rows, sim_cols), (rows + cols) * link_m, "MuJoCo")
    reused = _drive(cloth, samples, hand_t, hand_pos, progress, cache, cache_dir, perturb_m, seed)
    return PhysicsRun(
        t=t,
        cloth=to_model_grid(samples.out, rows, cols),
        hands=hands,
        wall_time_s=time.perf_counter() - start,
        engine="mujoco",
        version=cloth.mujoco.__version__,
        settings=settings,
        settle_reused=reused,
    )


def _drive(
    cloth: _Cloth, samples: Samples, hand_t, hand_pos, progress, cache, cache_dir, perturb_m, seed
) -> bool:
    """Settle (and perturb) the cloth (:func:`_start_state`), then drive its corners along the
    hand path, sample by sample into ``samples``; whether the settled state was reused."""
    settings, t = cloth.settings, samples.t
    bar = Progress(progress, settings.settle_s + t[-1], "MuJoCo cloth")
    try:
        reused = _start_state(cloth, hand_pos[0], settings, cache, cache_dir, perturb_m, seed)
        bar.update(settings.settle_s)
        samples.put(0, cloth.positions(), "while settling, at", cloth.unstable())
        for k in range(1, t.size):
            h = _steps(t[k - 1], t[k], settings.timestep_s)
            times = np.append(t[k - 1] + np.cumsum(np.append(0.0, h[:-1])), t[k])
            cloth.advance(hands_at(times, hand_t, hand_pos), h)
            samples.put(k, cloth.positions(), "at", cloth.unstable())
            bar.update(t[k] - t[k - 1])
    finally:
        bar.close()
    return reused
