"""The batch engine: the MuJoCo engine's cloth, many runs at once, integrated explicitly in JAX.

The cloth is :mod:`foldopt.physics.mujoco_engine`'s (the same mesh, masses, membrane law,
bending matrix, air and held corners; forces in :mod:`foldopt.physics.batch_forces`), and so is
the start: each member starts from the MuJoCo engine's settled state (the same settle cache,
the MuJoCo engine's own settle; of the rounded material, below), perturbed exactly as
``simulate_cloth`` perturbs it with the member's seed. Then, instead of MuJoCo's implicit step,
every member is integrated at once (a leading member axis) by explicit substeps of
**symplectic Euler** (velocity first, from the forces at the substep's start; then the position
from the new velocity):

    v += h f(x, v) / m,   x += h v.

The held corners are set to the linear interpolation of their hand path at every substep's
start and end, their velocity to the secant over the substep (so the membrane's damping sees the
true corner motion, as in the MuJoCo engine); they get no force.

Materials: a batch's members may differ in their material (mass, membrane and bending
stiffness, drag coefficients: :data:`~foldopt.physics.batch_forces.RATIOS`), as the draws of a
perturbation set do. The masses, the membrane metric, the bending matrix and the drag are
linear in them, so every member's forces are the constants of one cloth
(:func:`~foldopt.physics.batch_material.material_free`: the member's settings with the default
material) scaled by its ratios (the tests check this against each member's own MuJoCo cloth).
Each member starts from the MuJoCo engine's settled state of its cloth with the material
rounded to a coarse grid (:func:`~foldopt.physics.batch_material.settle_material`: a few
settled states for a whole perturbation set, each cached, instead of one MuJoCo settle per
draw; the start moves by well under 0.1 mm).

Substeps: each of a member's sample intervals is split into ``n`` equal substeps, ``n`` the same
for every interval of its run (the shorter last interval gets shorter substeps), no longer than
:data:`SUBSTEP_SAFETY` times the stability limit of its stiffest mode. That mode's ``w^2`` is
bounded by the sum of the membrane's and the bending's stiffest modes, each the largest
eigenvalue of ``M^-1/2 K M^-1/2`` (K: the part's stiffness at the rest mesh, the held corners
fixed), found by :data:`POWER_ITERATIONS` power iterations (JAX Jacobian-vector products of the
undamped force) and raised by 5 % (power iteration approaches it from below, and hanging tension
stiffens the cloth a little), scaled by the member's ratios (:func:`stable_substeps`); with the
membrane's Rayleigh damping ``c`` symplectic Euler is stable for ``w^2 h^2 + 2 h c w^2 <= 4``
(as in :meth:`foldopt.physics.lattice.SpringLattice.stable_step`). The membrane's damping is
MuJoCo's backward difference over the MuJoCo engine's step for that sample interval (its
``timestep``), so the forces are the MuJoCo engine's exactly.

Each member keeps its own time line: its samples end at its own motion's end plus the horizon,
its intervals get its own substeps and MuJoCo steps. A batch runs in chunks within
:data:`CHUNK_BYTES` of inputs and outputs (:func:`chunk_size`, never all at once), each padded
to 4 or 16 members, or above 16 to a power of two or 1.5 times one (copies of the last;
:func:`_bucket`), and to the chunk's largest ``n`` (substeps of zero length, which move
nothing), and integrated :data:`SEGMENT` sample intervals per compiled call (the last segment
padded with intervals of zero length), so that the compiled shapes depend only on the number
of members (rounded up) and substeps. Between segments, the members whose runs have ended
leave: the others move into a smaller bucket, so that a batch of runs of different durations
costs about their sum, not its size times the longest (fold.toml's candidates, 0.15-0.5 s
motions: 69 % of the padded work was theirs). Each member's run is made (its kept samples,
:func:`~foldopt.physics.run.kept_samples`, on the model's grid) as its chunk ends.

Arithmetic in float64 (:func:`foldopt.physics.batch_forces.enable_float64`), or float32 with
``PhysicsSettings.precision = "float32"`` (twice as fast on a CPU). The integration is one
``jax.lax.scan`` over the sample intervals of a ``scan`` over substeps, in the layout
(vertices, 3, members) of :mod:`foldopt.physics.batch_forces`, compiled once per shape and kept
in JAX's persistent compilation cache (``$FOLDOPT_CACHE/jax``, default
``~/.cache/foldopt/jax``) unless that is already configured.

A member's run does not depend on its batch, to the last bit: its substep and the force
constants come from its own settings and the material-free cloth at the origin (the members'
own cloths, at their hands' start, give only their settled states and rest meshes), the forces
do the same operations for any number of members (no reductions over the member axis, none
whose compilation depends on it), a padded substep adds exact zeros, and a single member is
padded to :data:`MIN_MEMBERS` (XLA fuses narrower arrays otherwise, which changes the
rounding; widths from 4 to 256 give the same forces to the last bit, tested).

A member that diverges (NaN, or a joint more than 10 m plus the cloth's size from the hands'
midpoint at a sample) gets its own :class:`~foldopt.errors.PhysicsError`; the members do not
interact, so the others are unchanged.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import PhysicsError
from . import batch_contact as bc
from . import batch_forces as bf
from .batch_material import material_free, settle_material
from .batch_material import ratios as member_ratios
from .mesh import simulated_grid, to_model_grid
from .run import DIVERGE_M, check_inputs, checked_settings, hands_at, kept_samples, sample_times
from .settings import PhysicsRun, PhysicsSettings, check_perturbation

__all__ = [
    "Member",
    "material_free",
    "settle_material",
    "simulate_batch",
    "stable_substeps",
    "stiffest_modes",
]

#: Substep as a fraction of the stability limit of the stiffest mode (module docstring).
#: The shipped fold's stop moves 0.14, 0.31, 0.43 and 0.79 mm RMS at 0.4, 0.6, 0.8 and 1.0
#: against 0.2 (``benchmarks/convergence.py``; MuJoCo's own 0.5 ms error: 3.2 mm); 0.8 leaves
#: a quarter on the stiffest mode's frequency (stretch stiffens the membrane).
SUBSTEP_SAFETY = 0.8
#: Power iterations for the stiffest mode.
POWER_ITERATIONS = 300
#: A batch is padded to at least this many members (copies of the last), because XLA
#: fuses the forces of one or two members differently, which changes the rounding.
MIN_MEMBERS = 4
#: Most members in one compiled call, and the memory (bytes) a call's inputs and outputs may
#: take (:func:`chunk_size`): a bigger batch runs in chunks, one after the other.
MAX_CHUNK = 256
CHUNK_BYTES = 768 * 2**20
#: Sample intervals per compiled call (a run is integrated segment by segment).
SEGMENT = 32


@dataclass(frozen=True)
class Member:
    """One run of a batch: its hand path and its perturbation.

    Attributes:
        hand_t: (K,) hand sample times (s), as ``simulate_cloth``'s.
        hand_pos: (K, 2, 3) hand positions (m), as ``simulate_cloth``'s.
        perturb_m: RMS perturbation (m) of the settled free vertices (0: none).
        seed: Seed of the perturbation.
        settings: The member's own settings (None: the call's); they may differ from the
            call's only in the material (:data:`~foldopt.physics.batch_forces.RATIOS`).
        keep_from_s, keep_every: The samples its run keeps (:func:`~foldopt.physics.run.
            kept_samples`; default all), picked as its chunk ends.
    """

    hand_t: np.ndarray
    hand_pos: np.ndarray
    perturb_m: float = 0.0
    seed: int | None = None
    settings: PhysicsSettings | None = None
    keep_from_s: float = 0.0
    keep_every: int = 1


def _compile_cache() -> None:
    """Turn JAX's persistent compilation cache on (unless already set up)."""
    import jax

    if getattr(jax.config, "jax_compilation_cache_dir", None) is None:
        base = os.environ.get("FOLDOPT_CACHE") or Path.home() / ".cache" / "foldopt"
        jax.config.update("jax_compilation_cache_dir", str(Path(base) / "jax"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def stiffest_modes(forces: bf.ClothForces, p: dict) -> tuple[float, float]:
    """``w^2`` (1/s^2) of the stiffest mode of the membrane and of the bending, each alone
    (the largest eigenvalue of ``M^-1/2 K M^-1/2``, K the part's stiffness at the rest mesh,
    the held corners fixed), by :data:`POWER_ITERATIONS` power iterations of JAX
    Jacobian-vector products, raised by 5 % (power iteration approaches it from below, and
    hanging tension stiffens the cloth a little)."""
    import jax
    import jax.numpy as jnp

    base = jnp.asarray(forces.base, dtype=jnp.float64)[None]  # the rest mesh
    p = p | {"base": base}
    zero = jnp.zeros_like(base)
    scale = p["free"][:, None] / jnp.sqrt(p["mass"])[:, None]  # M^-1/2, 0 on the held corners
    out = []
    for part in (lambda x: bf.membrane(p, x, zero, 1.0), lambda x: bf.bending(p, x, zero)):

        def apply(z, part=part):
            _, df = jax.jvp(part, (base,), (z * scale,))
            return -df * scale

        def body(_, z, apply=apply):
            y = apply(z)
            return y / jnp.maximum(jnp.linalg.norm(y), 1e-300)

        z0 = jax.random.normal(jax.random.PRNGKey(0), base.shape, dtype=jnp.float64)
        z = jax.jit(lambda z, body=body: jax.lax.fori_loop(0, POWER_ITERATIONS, body, z))(
            z0 / jnp.linalg.norm(z0)
        )
        out.append(1.05 * max(0.0, float(jnp.sum(z * apply(z)))))
    return out[0], out[1]


def stable_substeps(
    modes: tuple[float, float], damping_s: float, ratios: np.ndarray, contact: bool = False
):
    """Each member's substep (s): :data:`SUBSTEP_SAFETY` times the symplectic Euler stability
    limit of its stiffest mode (module docstring), bounded by the sum of its membrane's and
    bending's (``w^2 <= (r_m w_m^2 + r_b w_b^2) / r_mass``, r the member's material ratios,
    :data:`~foldopt.physics.batch_forces.RATIOS` order, one row per member; the damping
    ``damping_s`` times its ratio); with ``contact`` the membrane's raised by twice the
    self-contact's share (:mod:`~foldopt.physics.batch_contact`)."""
    r = np.atleast_2d(np.asarray(ratios, float))
    membrane = modes[0] * (1.0 + 2.0 * bc.CONTACT_SHARE if contact else 1.0)
    w2 = (r[:, 1] * membrane + r[:, 2] * modes[1]) / r[:, 0]
    c = w2 * damping_s * r[:, list(bf.RATIOS).index("damping")]
    return SUBSTEP_SAFETY * 4.0 / (c + np.sqrt(c * c + 4.0 * w2))


def _integrate(p, x0, v0, corners, h, mj_dt):
    """Integrate every member over one segment of sample intervals: states (V, 3, M), corner
    paths (S, n + 1, C, 3, M) at the substep times of each interval, each member's substeps
    h (S, n, M) and MuJoCo steps (S, M) (s); the states at the end and the grid joints
    (S, G, 3, M) at the end of each interval. A substep of zero length (past a member's own
    substeps, or its end) moves nothing. The layout of
    :func:`foldopt.physics.batch_forces.total_force_cm`."""
    import jax
    import jax.numpy as jnp

    held = p["held"]
    contact = "contact_far" in p  # self-contact (:mod:`foldopt.physics.batch_contact`)

    def substep(state, ends, step, dt, near):
        x, v = state
        c0, c1 = ends
        x = x.at[held].set(c0)
        v = v.at[held].set((c1 - c0) / jnp.where(step > 0, step, 1.0))
        f = bf.total_force_cm(p, x, v, dt)
        if contact:
            f = f + bc.contact_force_cm(p, x, near) * p["free"][:, None, None]
        v = v + step * f / bf.mass_cm(p)
        x = (x + step * v).at[held].set(c1)
        return (x, v), None

    def interval(state, inputs):
        path, steps, dt = inputs
        near = bc.nearest_cm(p, state[0]) if contact else None
        state, _ = jax.lax.scan(
            lambda s, e: substep(s, e[:2], e[2], dt, near), state, (path[:-1], path[1:], steps)
        )
        return state, state[0][p["grid"]]

    (x, v), out = jax.lax.scan(interval, (x0, v0), (corners, h, mj_dt))
    return x, v, out


def _jitted():
    import jax

    global _RUN
    if _RUN is None:
        _RUN = jax.jit(_integrate)
    return _RUN


_RUN = None


def _bucket(n: int) -> int:
    """``n`` members rounded up to 4, 16, or above 16 a power of two or 1.5 times one: few
    distinct shapes to compile, at most a third of a large chunk padding. Widths from 5 to 15
    are skipped: XLA's code for them is slower than for 16 on a CPU (measured, fold.toml's
    candidates in float32: 10 members padded to 12 took 10.8 s, 16 members 5.4 s; 8 took 6.1 s,
    4 took 2.6 s)."""
    if n <= MIN_MEMBERS:
        return MIN_MEMBERS
    if n <= 16:
        return 16
    size = 1 << (n - 1).bit_length()
    return size * 3 // 4 if size * 3 // 4 >= n else size


def chunk_size(vertices: int, grid_joints: int, intervals: int, substeps: int) -> int:
    """Members per compiled call: as many as fit :data:`CHUNK_BYTES` of inputs and outputs
    (the corner paths and the grid joints of every interval, float64), at most
    :data:`MAX_CHUNK`, at least :data:`MIN_MEMBERS`."""
    per_member = 8 * intervals * (3 * grid_joints + 7 * (substeps + 1) + 2) + 8 * 9 * vertices
    return max(MIN_MEMBERS, min(MAX_CHUNK, CHUNK_BYTES // (3 * per_member)))


def _padded_intervals(gaps: list[np.ndarray]) -> int:
    """The sample intervals the longest of these runs (their intervals ``gaps``) is integrated
    over: a whole number of :data:`SEGMENT` segments."""
    return SEGMENT * math.ceil(max(1, max(g.size for g in gaps)) / SEGMENT)


def _chunk_inputs(forces, times, corners, dt_max, chunk, substeps):
    """The integration's inputs for the members ``chunk`` (one column each): substeps h
    (S, n, k), MuJoCo steps (S, k) and corner paths (S, n + 1, C, 3, k) over S padded sample
    intervals (:func:`_padded_intervals`), n the chunk's largest ``substeps``; the intervals
    past a member's end (and its substeps past its own) of zero length."""
    gaps = [np.diff(times[m]) for m in chunk]
    intervals, n = _padded_intervals(gaps), max(substeps[m] for m in chunk)
    held = len(forces.free) - int(forces.free.sum())
    h = np.zeros((intervals, n, len(chunk)))
    mj_dt = np.ones((intervals, len(chunk)))
    path = np.empty((intervals, n + 1, held, 3, len(chunk)))
    for k, (m, g) in enumerate(zip(chunk, gaps, strict=True)):
        t, own = times[m], substeps[m]
        h[: g.size, :own, k] = (g / own)[:, None]
        mj_dt[: g.size, k] = g / np.maximum(1, np.ceil(g / dt_max - 1e-9))
        sub = t[:-1, None] + (g / own)[:, None] * np.arange(n + 1).clip(max=own)
        sub[:, own:] = t[1:, None]
        where = corners(m, np.append(sub.ravel(), t[-1]))
        path[: g.size, :, :, :, k] = where[:-1].reshape(g.size, n + 1, held, 3)
        path[g.size :, :, :, :, k] = where[-1]
    return h, mj_dt, path


def _run_chunk(forces, p, x0, v0, times, corners, dt_max, dtype, chunk, substeps):
    """:func:`run_states` for the members ``chunk``, member m with ``substeps[m]`` substeps an
    interval: each member's grid joints (S_m, G, 3) (in ``dtype``; S_m its intervals rounded
    up to a whole :data:`SEGMENT`).

    The members are integrated side by side, :func:`_bucket` columns (copies of the last
    member pad them), segment by segment; as members end, the rest move into fewer columns
    (a smaller bucket), so that a short run does not cost a long one's time. A member's
    arithmetic is the same in any width (module docstring)."""
    import jax.numpy as jnp

    h, mj_dt, path = _chunk_inputs(forces, times, corners, dt_max, chunk, substeps)
    ends = np.array([np.diff(times[m]).size for m in chunk])
    f = jnp.float64 if dtype == "float64" else jnp.float32
    per_member = {key: np.asarray(p[key], float) for key in bf.RATIOS.values()}
    per_member = {
        key: np.broadcast_to(r, (len(times),)) if r.size == 1 else r
        for key, r in per_member.items()
    }  # always one per member: a scalar compiles otherwise
    q = {key: (a.astype(f) if jnp.issubdtype(a.dtype, jnp.floating) else a) for key, a in p.items()}
    members = np.asarray(chunk)
    cols = np.zeros(0, int)  # the chunk position of each column
    out: list[list] = [[] for _ in chunk]
    x = v = None
    for lo in range(0, h.shape[0], SEGMENT):
        live = np.flatnonzero(ends > lo) if lo else np.arange(len(chunk))
        width = _bucket(live.size)
        if width != cols.size:  # (re)pack the members still running into ``width`` columns
            new = np.concatenate([live, np.full(width - live.size, live[-1])])
            if x is None:
                x = bf.to_cm(jnp.asarray(x0[members[new]], f))
                v = bf.to_cm(jnp.asarray(v0[members[new]], f))
            else:  # each member from a column that holds it
                column = {int(k): c for c, k in reversed(list(enumerate(cols)))}
                at = np.array([column[int(k)] for k in new])
                x, v = x[..., at], v[..., at]
            for key, ratio in per_member.items():
                q[key] = jnp.asarray(ratio[members[new]], f)
            if p["base"].ndim == 3:
                q["base"] = bf.to_cm(jnp.asarray(np.asarray(p["base"])[members[new]], f))
            cols = new
        part = slice(lo, lo + SEGMENT)
        x, v, grid = _jitted()(
            q,
            x,
            v,
            jnp.asarray(path[part][..., cols], f),
            jnp.asarray(h[part][..., cols], f),
            jnp.asarray(mj_dt[part][..., cols], f),
        )
        grid = np.asarray(grid)  # in the arithmetic's precision
        column = {int(k): c for c, k in reversed(list(enumerate(cols)))}
        for k in live:
            out[k].append(grid[..., column[int(k)]])
    return [np.concatenate(g) for g in out]


def run_states(forces, p, x0, v0, times, corners, dt_max, dtype="float64", substeps_s=None):
    """Integrate from states x0, v0 (M, V, 3), member m over its sample times ``times[m]``
    (K_m,) with its held corners on ``corners(m, t)`` -> (len(t), C, 3). Yields ``(m, grid)``,
    member m's grid joints (K_m, G, 3) in ``dtype``, chunk by chunk: a caller that keeps less
    than the grids holds one chunk's at a time, never the whole batch's. ``dt_max``: the
    MuJoCo engine's step (s), for the membrane damping; ``dtype``: the arithmetic's
    ("float64" or "float32"); ``substeps_s``: each member's largest substep (s), default
    :func:`stable_substeps` of the constants' cloth.

    Every member is integrated exactly as it would be alone: each of its sample intervals
    split into n equal substeps (n from its longest interval and its substep), its own MuJoCo
    steps. The members run in chunks of :func:`chunk_size`, padded to :func:`_bucket` members
    (copies of the last) and to the chunk's largest n (substeps of zero length), and each chunk
    in segments of :data:`SEGMENT` intervals (the last padded with intervals of zero length),
    so that the compiled shapes depend on neither the batch's size nor its runs' length."""
    if substeps_s is None:
        ratios = np.ones((len(times), len(bf.RATIOS)))
        modes, contact = stiffest_modes(forces, p), "contact_far" in p
        substeps_s = stable_substeps(modes, forces.law.damping_s, ratios, contact)
    gaps = [np.diff(t) for t in times]
    substeps = [
        max(1, math.ceil(g.max() / limit - 1e-9)) if g.size else 1
        for g, limit in zip(gaps, substeps_s, strict=True)
    ]
    intervals = _padded_intervals(gaps)
    size = chunk_size(len(forces.base), forces.grid.size, intervals, max(substeps))
    order = sorted(range(len(times)), key=lambda m: (substeps[m], m))  # alike n together
    for lo in range(0, len(order), size):
        chunk = sorted(order[lo : lo + size])
        grids = _run_chunk(forces, p, x0, v0, times, corners, dt_max, dtype, chunk, substeps)
        for m, grid in zip(chunk, grids, strict=True):
            first = np.asarray(x0[m], grid.dtype)[forces.grid][None]
            yield m, np.concatenate([first, grid[: gaps[m].size]])
        del grids


def _checked_members(rows, cols, link_m, members, settings, horizon_s, sample_dt_s):
    """The members' checked (hand_t, hand_pos, perturb_m, seed, settings).

    Raises:
        PhysicsError: No member, or bad input (naming the member), or a member whose settings
            differ from the call's in more than the material.
    """
    if not members:
        raise PhysicsError("a batch needs at least one member")
    out = []
    shared = material_free(settings)
    for n, m in enumerate(members):
        if not isinstance(m, Member):
            raise PhysicsError(f"batch members must be Member, got {type(m).__name__}")
        try:
            hand_t, hand_pos = check_inputs(
                rows, cols, link_m, m.hand_t, m.hand_pos, horizon_s, sample_dt_s
            )
            own = settings if m.settings is None else checked_settings(m.settings)
            if material_free(own) != shared:
                raise PhysicsError(
                    "its settings differ from the batch's in more than the material "
                    f"({', '.join(bf.RATIOS)})"
                )
            keep = _checked_keep(m.keep_from_s, m.keep_every)
            out.append((hand_t, hand_pos, check_perturbation(m.perturb_m), m.seed, own, keep))
        except PhysicsError as exc:
            raise PhysicsError(f"batch member {n}: {exc}") from None
    return out


def _checked_keep(keep_from_s, keep_every) -> tuple[float, int]:
    """A member's (keep_from_s, keep_every), checked."""
    if not (isinstance(keep_from_s, (int, float)) and math.isfinite(keep_from_s)) or (
        keep_from_s < 0
    ):
        raise PhysicsError(f"keep_from_s must be a finite time >= 0 s, got {keep_from_s!r}")
    if (
        isinstance(keep_every, bool)
        or not isinstance(keep_every, (int, np.integer))
        or (keep_every < 1)
    ):
        raise PhysicsError(f"keep_every must be an integer >= 1, got {keep_every!r}")
    return float(keep_from_s), int(keep_every)


def _starts(cloths, checked, cache, cache_dir):
    """Each member's settled, perturbed start (x, v) (M, V, 3), its cloth's rest vertices
    (M, V, 3) and whether each settled state was reused. ``cloths(origin, settings)``: the
    MuJoCo cloth whose rest grid starts at ``origin`` (hand 1's start), as ``simulate_cloth``
    builds it; each member settles as the MuJoCo engine settles the cloth of its
    :func:`~foldopt.physics.batch_material.settle_material` (its own cloth, the material
    rounded)."""
    from .mujoco_engine import _start_state

    xs, vs, bases, reused = [], [], [], []
    for _, hand_pos, perturb_m, seed, own, _ in checked:
        own = settle_material(own)
        cloth = cloths(hand_pos[0, 0], own)
        settle = replace(own, engine="mujoco", precision="float64")  # its settle cache key
        reused.append(_start_state(cloth, hand_pos[0], settle, cache, cache_dir, perturb_m, seed))
        xs.append(cloth.vert_base + cloth.data.qpos[cloth.vert_adr])
        vs.append(cloth.data.qvel[cloth.vert_adr].copy())
        bases.append(cloth.vert_base)
    return np.stack(xs), np.stack(vs), np.stack(bases), reused


def _diverged(x, hands, reach) -> int | None:
    """The first sample index at which grid joints x (K, G, 3) are NaN or farther than
    ``reach`` (m) from the hands' (K, 2, 3) midpoint; None if none."""
    far = np.linalg.norm(x - 0.5 * (hands[:, None, 0] + hands[:, None, 1]), axis=-1).max(axis=1)
    bad = ~(np.isfinite(far) & (far <= reach))
    return int(np.argmax(bad)) if bad.any() else None


def _member_run(m, grid, t, checked, shape, sim, size_m, reused) -> PhysicsRun | PhysicsError:
    """Member m's run from its grid joints (K, G, 3) at its times t (K,): its kept samples on
    the model's grid ``shape``, or its error if it diverged (a joint more than
    :data:`~foldopt.physics.run.DIVERGE_M` plus ``size_m`` from the hands)."""
    import jax
    import mujoco

    hand_t, hand_pos, *_, own, keep = checked
    hands = hands_at(t, hand_t, hand_pos)
    bad = _diverged(grid, hands, DIVERGE_M + size_m)
    try:
        if bad is not None:
            raise PhysicsError(f"batch cloth simulation diverged at t = {t[bad]:.4f} s")
        k = kept_samples(t, *keep)  # only these are made into the model's grid
    except PhysicsError as exc:
        return PhysicsError(f"{exc} (member {m})")
    cloth = to_model_grid(grid[k].reshape(k.size, sim[0], sim[1], 3), *shape)
    version = f"jax {jax.__version__} (MuJoCo {mujoco.__version__} cloth)"
    return PhysicsRun(t[k], cloth, hands[k], 0.0, "batch", version, own, reused)


def simulate_batch(
    rows: int,
    cols: int,
    link_m: float,
    members: list[Member],
    settings: PhysicsSettings | None = None,
    horizon_s: float = 0.0,
    sample_dt_s: float = 0.001,
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> list[PhysicsRun | PhysicsError]:
    """Simulate many runs of one cloth at once: ``simulate_cloth`` for each member.

    The members share the grid, horizon, sample step and settings but the material (a member's
    own ``settings`` may differ in :data:`~foldopt.physics.batch_forces.RATIOS`: its masses,
    membrane, bending and drag are the constants' scaled, and it settles as its own cloth);
    each has its own hand path (of any duration: its samples end at its own end plus the
    horizon) and perturbation. Arguments as ``simulate_cloth``'s.

    Returns:
        One :class:`PhysicsRun` (``engine="batch"``; ``wall_time_s`` the whole batch's) per
        member, in order, or that member's :class:`PhysicsError` if it diverged.

    Raises:
        PhysicsError: On invalid input (for the whole batch).
    """
    import jax.numpy as jnp

    from .mujoco_engine import _Cloth

    start = time.perf_counter()
    settings = checked_settings(settings)
    checked = _checked_members(rows, cols, link_m, members, settings, horizon_s, sample_dt_s)
    bf.enable_float64()
    _compile_cache()
    times = [
        sample_times(float(ht[-1]) + float(horizon_s), float(sample_dt_s)) for ht, *_ in checked
    ]
    sim = simulated_grid(rows, cols, float(link_m), settings)
    built: dict[tuple, _Cloth] = {}

    def cloths(origin, own):
        key = (tuple(map(float, origin)), own)
        if key not in built:
            built[key] = _Cloth(*sim, origin, own)
        return built[key]

    x0, v0, bases, reused = _starts(cloths, checked, cache, cache_dir)
    forces, modes = _constants(sim, settings)
    ratios = member_ratios(checked)
    p = forces.arrays() | {"base": jnp.asarray(bases, dtype=jnp.float64)}  # (M, V, 3)
    p |= {key: jnp.asarray(ratios[:, k]) for k, key in enumerate(bf.RATIOS.values())}
    if settings.self_collision:
        p |= bc.contact_constants(forces, modes[0], settings.collision_radius_m)

    def corners(m, when):
        return hands_at(when, checked[m][0], checked[m][1])

    substeps = stable_substeps(modes, forces.law.damping_s, ratios, settings.self_collision)
    out: list = [None] * len(checked)
    for m, grid in run_states(
        forces, p, x0, v0, times, corners, settings.timestep_s, settings.precision, substeps
    ):  # each member's run made as its chunk ends: the batch never holds all the grids
        size_m = (rows + cols) * float(link_m)
        out[m] = _member_run(m, grid, times[m], checked[m], (rows, cols), sim, size_m, reused[m])
    wall = time.perf_counter() - start
    return [run if isinstance(run, PhysicsError) else replace(run, wall_time_s=wall) for run in out]


def _constants(sim: tuple[int, int, float], settings: PhysicsSettings):
    """The force constants of the material-free cloth at the origin (the same for every batch:
    the members' own cloths differ from it by rounding, and give their rest meshes) and its
    stiffest modes (:func:`stiffest_modes`), cached per cloth."""
    from .mujoco_engine import _Cloth

    key = (*sim, replace(material_free(settings), precision="float64"))
    if key not in _CONSTANTS:
        forces = bf.cloth_forces(_Cloth(*sim, np.zeros(3), key[-1]))
        _CONSTANTS[key] = (forces, stiffest_modes(forces, forces.arrays()))
    return _CONSTANTS[key]


#: The force constants and stiffest modes of each simulated cloth (grid, link, settings).
_CONSTANTS: dict[tuple, tuple] = {}
