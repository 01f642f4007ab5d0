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

Substeps (in :mod:`foldopt.physics.batch_integrate`, as the names below): each of a member's
sample intervals is split into ``n`` equal substeps, ``n`` the same for every interval of its
run (the shorter last interval gets shorter substeps), no longer than :data:`SUBSTEP_SAFETY`
times the stability limit of its stiffest mode. That mode's ``w^2`` is bounded by the sum of
the membrane's and the bending's stiffest modes, each the largest eigenvalue of
``M^-1/2 K M^-1/2`` (K: the part's stiffness at the rest mesh, the held corners fixed), found
by :data:`POWER_ITERATIONS` power iterations (JAX Jacobian-vector products of the undamped
force) and raised by 5 % (power iteration approaches it from below, and hanging tension
stiffens the cloth a little), scaled by the member's ratios (:func:`stable_substeps`); with
the membrane's Rayleigh damping ``c`` symplectic Euler is stable for
``w^2 h^2 + 2 h c w^2 <= 4`` (as in :meth:`foldopt.physics.lattice.SpringLattice.stable_step`).
The membrane's damping is MuJoCo's backward difference over the MuJoCo engine's step for that
sample interval (its ``timestep``), so the forces are the MuJoCo engine's exactly.

Each member keeps its own time line: its samples end at its own motion's end plus the horizon,
its intervals get its own substeps and MuJoCo steps. How the members share the machine (chunks
within a memory budget, padded widths, members that leave as their runs end, one stream per
CPU core) is :mod:`foldopt.physics.batch_integrate`'s. Each member's run is made (its kept
samples, :func:`~foldopt.physics.run.kept_samples`, on the model's grid) as its chunk ends.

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

import os
import time
from collections.abc import Generator
from contextlib import closing
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import PhysicsError
from ..util import is_count
from . import batch_contact as bc
from . import batch_forces as bf
from .batch_integrate import run_states, stable_substeps, stiffest_modes
from .batch_material import material_free, settle_material
from .batch_material import ratios as member_ratios
from .mesh import simulated_grid, to_model_grid
from .run import DIVERGE_M, check_inputs, checked_settings, hands_at, kept_samples, sample_times
from .settings import PhysicsRun, PhysicsSettings, check_non_negative, check_perturbation

__all__ = [
    "Member",
    "each_batch_run",
    "material_free",
    "run_states",
    "settle_material",
    "simulate_batch",
    "stable_substeps",
    "stiffest_modes",
]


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
    keep_from_s = check_non_negative(keep_from_s, "keep_from_s", "s")
    if not is_count(keep_every, 1):
        raise PhysicsError(f"keep_every must be an integer >= 1, got {keep_every!r}")
    return keep_from_s, int(keep_every)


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


def _member_run(
    m, grid, t, checked, shape, sim, size_m, reused, seconds
) -> PhysicsRun | PhysicsError:
    """Member m's run from its grid joints (K, G, 3) at its times t (K,), taking ``seconds``:
    its kept samples on the model's grid ``shape``, or its error if it diverged (a joint more
    than :data:`~foldopt.physics.run.DIVERGE_M` plus ``size_m`` from the hands)."""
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
    return PhysicsRun(t[k], cloth, hands[k], seconds, "batch", version, own, reused)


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
    start = time.perf_counter()
    runs = each_batch_run(
        rows,
        cols,
        link_m,
        members,
        settings,
        horizon_s,
        sample_dt_s,
        cache=cache,
        cache_dir=cache_dir,
    )
    out: list = [None] * len(members)  # checked by now
    for m, run in runs:
        out[m] = run
    wall = time.perf_counter() - start
    return [run if isinstance(run, PhysicsError) else replace(run, wall_time_s=wall) for run in out]


def each_batch_run(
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
) -> Generator[tuple[int, PhysicsRun | PhysicsError], None, None]:
    """:func:`simulate_batch`'s runs one by one, ``(m, member m's run or error)``, each as it
    is made (as its chunk ends, in no fixed order): a caller that keeps less than the runs
    (a fold search keeps each one's figures) never holds the batch's. A run's
    ``wall_time_s`` is its share of its chunk's time (the chunk's over its members; the chunks
    of two streams run at once, so the shares add up to the streams' time). Closing the
    iterator stops the batch.

    Raises:
        PhysicsError: On invalid input (for the whole batch), here, before any run.
    """
    import jax.numpy as jnp

    from .mujoco_engine import _Cloth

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
    states = run_states(
        forces, p, x0, v0, times, corners, settings.timestep_s, settings.precision, substeps
    )
    size_m = (rows + cols) * float(link_m)

    def made():
        with closing(states):  # an error, or the caller's close, stops the streams first
            for m, grid, seconds in states:  # each run made as its chunk ends
                member = (times[m], checked[m], (rows, cols), sim, size_m, reused[m], seconds)
                yield m, _member_run(m, grid, *member)

    return made()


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
