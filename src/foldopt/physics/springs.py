"""The ``"springs"`` cloth engine: a numpy mass-spring cloth, independent of MuJoCo.

Same interface, grid convention, driving and outputs as :func:`~foldopt.physics.simulate_cloth`
(see :mod:`foldopt.physics.mujoco_engine`): joint (i, j) is ``cloth[k, i-1, j-1]``, row 1 is the
grasped edge, hand 1 holds joint (1, 1) and hand 2 joint (1, cols), the cloth starts hanging
straight down from hand 1's start, settles for ``settle_s`` with the corners held and a drag
``settle_drag`` on every free joint, then the corners follow the linear interpolation of the
hand path exactly (at every substep), and the samples are at 0, dt, 2 dt, ... and at the end.
The lattice (membrane springs from ``E t``, bending from ``D``, Rayleigh damping, air drag) is
:mod:`foldopt.physics.lattice`; its Poisson ratio is 1/3 whatever ``settings.poisson``.

Integration (chosen by measurement, numbers below): each sample interval is split into equal outer
steps ``H <= settings.timestep_s``. Each outer step starts with a bending kick, ``v += H F_bend(x)
/ m`` (bending is soft: its stiffest mode has ``w H = 0.05`` by default, stable below 2, and
kick-then-drift keeps it symplectic), and evaluates the air and the settle drag once; then ``n``
substeps ``h = H / n`` of symplectic Euler with the membrane springs and their damping, gravity,
and the air and drag held from the step's start: ``v += h F(x, v) / m; x += h v``, the held joints
set to the hand path at every substep (their velocity the secant over the substep). ``h`` is the
largest stable substep of the stiffest membrane mode times :data:`SUBSTEP_SAFETY` = 0.4
(:meth:`SpringLattice.stable_step`): 43 us for the default 20 x 20, 0.03 kg, E t = 2000 N/m cloth
(12 substeps per 0.5 ms step; stiffest mode 1.1e4 rad/s, its Rayleigh damping rate ``beta w^2 =
1.2e4 1/s``). Near the stability limit (0.8 of it) the explicit damping of the stiff modes is too
strong: on the violent hook plan the cloth then holds 5 % less energy 0.1 s into the motion than
with 0.4 or 0.2 (1 % apart). Gravity and the air act at every substep: as impulses once per outer
step they would ring the membrane at the step's period and bias the sampled stretch by ``(w H)^2 /
12`` (1 % for the lowest stretch mode of a 0.2 m cloth). Explicit in velocity, air and damping only
remove energy while ``rate * H`` is small (air: about 0.01 per 0.5 ms at 5 m/s).

Measured (20 x 20, in vacuum; wall times on the loaded shared machine): on a paper-like motion
(min-jerk 0.36 m in 0.4 s, 0.5 s after the stop) with substeps at 0.8 of the limit, against a
reference with 0.1 ms steps and 0.4: RMS over all joints 0.26 mm at the stop with 0.5 ms steps
(0.18 mm with 0.25 ms steps, 0.06 mm with the bending kicked at every substep), 5 mm for all of
them 0.5 s after the stop, where the free swing amplifies any difference; on the paper_fold plan
0.8 and 0.2 differ by 0.9 mm at the stop, on the hook plan by 5 % of the energy (above). Symplectic
Euler keeps a modified energy (``H + (h / 2) v . F``) to 1e-5 of the kinetic energy without damping
and air (tests). An implicit (backward-Euler) step at 0.5 ms would need a sparse factorisation per
step and damps every mode with ``w H > 1``; the explicit substeps cost less here and add no
numerical damping.

All of it runs in a frame whose origin is the middle of the grasped edge at rest (hand 1's
start + (cols - 1) link / 2 along +y) and whose y = 0 is the cloth's mirror plane, and every
force is mirror-equivariant bit for bit: a mirror-symmetric motion gives a mirror-symmetric
cloth up to the rounding of the hand positions in that frame.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import PhysicsError
from .lattice import SpringLattice, cm_to_grid
from .run import Progress, Samples, check_inputs, checked_settings, hands_at, sample_times
from .settings import PhysicsRun, PhysicsSettings, check_perturbation

__all__ = ["ENGINE_VERSION", "SUBSTEP_SAFETY", "SpringCloth", "simulate_springs"]

#: ``PhysicsRun.version`` of this engine; bump it when its results change.
ENGINE_VERSION = "foldopt-springs 1"
#: Substep as a fraction of the membrane's stability limit (module docstring).
SUBSTEP_SAFETY = 0.4


class SpringCloth:
    """A spring-lattice cloth in motion: state, held joints, and the integrator.

    Args:
        rows, cols, link_m: The grid (link in m).
        settings: Material and numerical settings.
        positions: (rows, cols, 3) initial positions (m) in the engine's frame (see ``origin``).
        held: Grid indices (i, j) (0-based, negative allowed) of the joints that follow a
            prescribed path; may be empty (a free cloth).
        origin: (3,) position (m) of the engine frame's origin in the world; outputs are
            ``positions + origin``.
    """

    def __init__(self, rows, cols, link_m, settings, positions, held=(), origin=(0, 0, 0)):
        self.lattice = SpringLattice(rows, cols, link_m, settings)
        self.settings = settings
        self.origin = np.asarray(origin, float)
        self.q = np.zeros((6, rows, cols))
        self.q[:3] = np.moveaxis(np.asarray(positions, float), -1, 0)
        held = [(i % rows, j % cols) for i, j in held]
        self.held = (np.array([h[0] for h in held], int), np.array([h[1] for h in held], int))
        self.t = 0.0
        weight = np.zeros((3, rows, cols))
        weight[2] = -settings.gravity * self.lattice.vertex_mass
        self._gravity = weight

    def positions(self) -> np.ndarray:
        """(rows, cols, 3) world positions (m)."""
        return cm_to_grid(self.q[:3]) + self.origin

    def held_force(self, drag_rate: float) -> np.ndarray:
        """Gravity, air and drag (``drag_rate`` 1/s times the joint mass) (N), (3, rows, cols):
        held constant over an outer step."""
        q, lat = self.q, self.lattice
        f = self._gravity + lat.air_force(q)
        if drag_rate > 0:
            f -= (drag_rate * lat.vertex_mass) * q[3:]
        return f

    def advance(self, t1: float, held_path, drag_rate: float = 0.0) -> None:
        """Integrate from ``self.t`` to ``t1`` (s).

        Args:
            t1: End time (s), > ``self.t``.
            held_path: Callable ``times (n,) -> (n, len(held), 3)`` positions (m, engine frame)
                of the held joints; called once with every substep time of the interval.
            drag_rate: Drag (1/s) on every joint, times its mass.
        """
        lat, q = self.lattice, self.q
        span = t1 - self.t
        n_outer = max(1, math.ceil(span / self.settings.timestep_s - 1e-9))
        # the drag is held over an outer step: keep drag_rate * H <= 1/2 (stable, monotone)
        n_outer = max(n_outer, math.ceil(2.0 * drag_rate * span - 1e-9))
        big = span / n_outer
        n_sub = max(1, math.ceil(big / lat.stable_step(SUBSTEP_SAFETY) - 1e-9))
        n = n_outer * n_sub
        times = self.t + span * (np.arange(n + 1) / n)
        times[-1] = t1
        path = held_path(times)
        hi, hj = self.held
        inv_m = 1.0 / lat.vertex_mass
        x, v = q[:3], q[3:]
        held = None
        for s in range(n):
            h = times[s + 1] - times[s]
            if s % n_sub == 0:
                held = self.held_force(drag_rate)
                v += (big * inv_m) * lat.bending_force(x)  # the bending kick
            f = lat.membrane_force(q)
            f += held
            f *= h * inv_m
            v += f
            x += h * v
            if hi.size:
                x[:, hi, hj] = path[s + 1].T
                v[:, hi, hj] = ((path[s + 1] - path[s]) / h).T
        self.t = t1


def simulate_springs(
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
    perturb_m: float = 0.0,
    seed: int | None = None,
) -> PhysicsRun:
    """Simulate a hanging cloth whose two grasped corners follow a hand trajectory.

    The spring-lattice twin of :func:`~foldopt.physics.simulate_cloth`: same arguments, same
    semantics, same outputs (``engine="springs"``, ``version=ENGINE_VERSION``).

    Args:
        rows: Number of grid rows (>= 2); row 1 is the grasped edge.
        cols: Number of grid columns (>= 2) along the grasped edge.
        link_m: Grid spacing (m) of the unstretched cloth.
        hand_t: (K,) strictly increasing sample times (s) of the hand trajectory, hand_t[0] = 0.
        hand_pos: (K, 2, 3) positions (m) of the corners held by hand 1 (joint (1, 1)) and
            hand 2 (joint (1, cols)).
        settings: Material and numerical settings (default :class:`PhysicsSettings`).
        horizon_s: Simulated time (s) after the end of the motion, hands at rest.
        sample_dt_s: Output sample spacing (s).
        progress: Show a tqdm progress bar over simulated time, if tqdm is importable.
        perturb_m: After the settle, displace every free joint (the held corners excepted) by
            an independent Gaussian vector of RMS length ``perturb_m`` (m), as the MuJoCo
            engine does (an ensemble member).
        seed: Seed of that displacement.

    Settings: every field of :class:`PhysicsSettings` is honoured except ``poisson`` (the
    lattice's Poisson ratio is 1/3, see :mod:`foldopt.physics.lattice`) and
    ``collision_radius_m``; ``self_collision`` must be False and ``mass_skew`` 0 (not
    modelled).

    Raises:
        PhysicsError: On invalid input, ``self_collision``, ``mass_skew``, or divergence
            (NaN, or a joint more than 10 m plus the cloth's size from the midpoint of the
            hands).
    """
    start = time.perf_counter()
    perturb_m = check_perturbation(perturb_m)
    settings = checked_settings(settings)
    if settings.self_collision:
        raise PhysicsError(
            "the springs engine has no self-collision: PhysicsSettings.self_collision must be "
            "False with engine 'springs'"
        )
    if settings.mass_skew != 0:
        raise PhysicsError(
            "the springs engine has equal joint masses: PhysicsSettings.mass_skew must be 0 "
            "with engine 'springs'"
        )
    hand_t, hand_pos = check_inputs(rows, cols, link_m, hand_t, hand_pos, horizon_s, sample_dt_s)
    link_m, sample_dt_s = float(link_m), float(sample_dt_s)
    t = sample_times(float(hand_t[-1]) + float(horizon_s), sample_dt_s)
    hands = hands_at(t, hand_t, hand_pos)
    cloth = _hanging(rows, cols, link_m, settings, hand_pos[0, 0])
    samples = Samples(t, hands, (rows, cols), (rows + cols) * link_m, "springs")
    _drive(cloth, samples, hand_t, hand_pos, progress, perturb_m, seed)
    return PhysicsRun(
        t=t,
        cloth=samples.out,
        hands=hands,
        wall_time_s=time.perf_counter() - start,
        engine="springs",
        version=ENGINE_VERSION,
        settings=settings,
    )


def _hanging(rows: int, cols: int, link_m: float, settings, hand1: np.ndarray) -> SpringCloth:
    """The cloth at rest, hanging straight down from ``hand1`` ((3,), m), its two top corners
    held, in the engine frame (module docstring: origin mid-edge at rest, y = 0 the mirror
    plane)."""
    origin = hand1 + [0.0, 0.5 * (cols - 1) * link_m, 0.0]
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    rest = np.stack([0.0 * i, (j - 0.5 * (cols - 1)) * link_m, -i * link_m], axis=-1)
    return SpringCloth(rows, cols, link_m, settings, rest, ((0, 0), (0, -1)), origin)


def _drive(cloth: SpringCloth, samples: Samples, hand_t, hand_pos, progress, perturb_m, seed):
    """Settle the cloth for ``settle_s`` with its corners at the hands' start (a drag
    ``settle_drag`` on every joint), displace its free joints by ``perturb_m`` RMS (``seed``),
    then drive its corners along the hand path, sample by sample into ``samples``."""
    settings, t, origin = cloth.settings, samples.t, cloth.origin
    rows, cols = cloth.q.shape[1:]
    start_pos = hand_pos[0] - origin
    bar = Progress(progress, settings.settle_s + t[-1], "springs cloth")
    try:
        held_still = lambda times: np.broadcast_to(start_pos, (times.size, 2, 3))  # noqa: E731
        cloth.q[:3, 0, [0, -1]] = start_pos.T
        cloth.t = -settings.settle_s
        if settings.settle_s > 0:
            cloth.advance(0.0, held_still, settings.settle_drag)
            cloth.t = 0.0
            bar.update(settings.settle_s)
        if perturb_m > 0:
            noise = np.random.default_rng(seed).normal(
                scale=perturb_m / math.sqrt(3.0), size=(3, rows, cols)
            )
            noise[:, 0, 0] = noise[:, 0, -1] = 0.0
            cloth.q[:3] += noise
        samples.put(0, cloth.positions(), "while settling, at")
        moving = lambda times: hands_at(times, hand_t, hand_pos) - origin  # noqa: E731
        for k in range(1, t.size):
            cloth.advance(t[k], moving)
            samples.put(k, cloth.positions(), "at")
            bar.update(t[k] - t[k - 1])
    finally:
        bar.close()
