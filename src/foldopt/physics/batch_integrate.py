"""The batch engine's integration: substeps, chunks, padded widths, and streams on a CPU.

What :mod:`foldopt.physics.batch_engine` integrates, and how the members of a batch share the
machine:

- **Substeps** (:func:`stable_substeps`): each member's largest substep is
  :data:`SUBSTEP_SAFETY` times the symplectic Euler stability limit of its stiffest mode
  (:func:`stiffest_modes`, the engine's docstring).
- **Chunks** (:func:`chunk_size`): a batch runs in chunks within :data:`CHUNK_BYTES` of inputs
  and outputs, never all at once, each padded to 4 or 16 members, or above 16 to a power of
  two or 1.5 times one (copies of the last; :func:`_bucket`), and to the chunk's largest
  ``n`` (substeps of zero length, which move nothing), and integrated :data:`SEGMENT` sample
  intervals per compiled call (the last segment padded with intervals of zero length), so
  that the compiled shapes depend only on the number of members (rounded up) and substeps.
- **Members that end leave** between segments: the others move into a smaller bucket, so
  that a batch of runs of different durations costs about their sum, not its size times the
  longest (fold.toml's candidates, 0.15-0.5 s motions: 69 % of the padded work was theirs).
- **Streams** (:func:`streams_for`): on a CPU, a batch of at least ``2 x`` :data:`STREAM_MIN`
  members is dealt into one stream per core (at most :data:`MAX_STREAMS`), each stream's
  chunks run by its own thread (XLA computes outside Python's lock): XLA's own threads share
  one computation's loops less well than two computations share the cores (measured on 2
  cores, the forces of 64 members: 5.3 us a member and substep in one call, 2.75 in two
  concurrent calls of 64). A member's arithmetic is the same in any width and any stream.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time

import numpy as np

from . import batch_contact as bc
from . import batch_forces as bf

__all__ = ["MAX_STREAMS", "run_states", "stable_substeps", "stiffest_modes", "streams_for"]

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


def chunk_size(
    vertices: int, grid_joints: int, intervals: int, substeps: int, streams: int = 1
) -> int:
    """Members per compiled call: as many as fit :data:`CHUNK_BYTES` of inputs and outputs
    (the corner paths and the grid joints of every interval, float64; shared by ``streams``
    chunks running at once), at most :data:`MAX_CHUNK`, at least :data:`MIN_MEMBERS`."""
    per_member = 8 * intervals * (3 * grid_joints + 7 * (substeps + 1) + 2) + 8 * 9 * vertices
    return max(MIN_MEMBERS, min(MAX_CHUNK, CHUNK_BYTES // (3 * streams * per_member)))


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
    ends = np.array([times[m].size - 1 for m in chunk])  # each member's sample intervals
    f = jnp.float64 if dtype == "float64" else jnp.float32
    per_member = {  # always one per member: a scalar compiles otherwise
        key: np.broadcast_to(np.asarray(p[key], float), (len(times),)) for key in bf.RATIOS.values()
    }
    q = {key: (a.astype(f) if jnp.issubdtype(a.dtype, jnp.floating) else a) for key, a in p.items()}
    members = np.asarray(chunk)
    cols = np.zeros(0, int)  # the chunk position of each column
    column: dict[int, int] = {}  # a column of each chunk position in ``cols``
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
                at = np.array([column[int(k)] for k in new])
                x, v = x[..., at], v[..., at]
            for key, ratio in per_member.items():
                q[key] = jnp.asarray(ratio[members[new]], f)
            if p["base"].ndim == 3:
                q["base"] = bf.to_cm(jnp.asarray(np.asarray(p["base"])[members[new]], f))
            cols = new
            column = {int(k): c for c, k in reversed(list(enumerate(cols)))}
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
        for k in live:
            out[k].append(grid[..., column[int(k)]])
    return [np.concatenate(g) for g in out]


#: Members a stream needs at least (a stream of fewer is padded to 16: no gain), and the most
#: streams (threads) one batch is dealt into.
STREAM_MIN = 16
MAX_STREAMS = 8


def _cores() -> int:
    """The CPU cores this process's batches may use: a Dask worker's threads (the cluster's
    own share of its machine), else the cores this process may run on."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):  # not in a Dask worker
        worker = None
    if worker is not None:  # its threads (one if its version says not: never the machine's)
        return max(1, int(getattr(getattr(worker, "state", None), "nthreads", 1) or 1))
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def streams_for(members: int) -> int:
    """Streams a batch of ``members`` runs in: one per CPU core it may use (:func:`_cores`; a
    Dask worker's threads), at most :data:`MAX_STREAMS`, each of at least
    :data:`STREAM_MIN` members; one on an accelerator (its one computation fills it)."""
    import jax

    if jax.default_backend() != "cpu":
        return 1
    return max(1, min(_cores(), MAX_STREAMS, members // STREAM_MIN))


def run_states(forces, p, x0, v0, times, corners, dt_max, dtype="float64", substeps_s=None):
    """Integrate from states x0, v0 (M, V, 3), member m over its sample times ``times[m]``
    (K_m,) with its held corners on ``corners(m, t)`` -> (len(t), C, 3). Yields ``(m, grid,
    seconds)``, member m's grid joints (K_m, G, 3) in ``dtype`` and its share of its chunk's
    wall time (s), chunk by chunk: a caller that keeps less than the grids holds a chunk's per
    stream at a time, never the whole batch's. ``dt_max``:
    the MuJoCo engine's step (s), for the membrane damping; ``dtype``: the arithmetic's
    ("float64" or "float32"); ``substeps_s``: each member's largest substep (s), default
    :func:`stable_substeps` of the constants' cloth.

    Every member is integrated exactly as it would be alone: each of its sample intervals
    split into n equal substeps (n from its longest interval and its substep), its own MuJoCo
    steps (the module docstring: chunks, padded widths, members that leave, streams).

    Raises:
        Whatever a stream's integration raised (the other streams are stopped first).
    """
    if substeps_s is None:
        ratios = np.ones((len(times), len(bf.RATIOS)))
        modes, contact = stiffest_modes(forces, p), "contact_far" in p
        substeps_s = stable_substeps(modes, forces.law.damping_s, ratios, contact)
    gaps = [np.diff(t) for t in times]
    substeps = [
        max(1, math.ceil(g.max() / limit - 1e-9)) if g.size else 1
        for g, limit in zip(gaps, substeps_s, strict=True)
    ]
    # alike n and length together; dealt in turn, so the streams get alike loads
    order = sorted(range(len(times)), key=lambda m: (substeps[m], gaps[m].size, m))
    streams = streams_for(len(order))
    size = chunk_size(
        len(forces.base), forces.grid.size, _padded_intervals(gaps), max(substeps), streams
    )

    def chunks(stream: int):
        mine = order[stream::streams]
        for lo in range(0, len(mine), size):
            chunk = sorted(mine[lo : lo + size])
            began = time.perf_counter()
            grids = _run_chunk(forces, p, x0, v0, times, corners, dt_max, dtype, chunk, substeps)
            share = (time.perf_counter() - began) / len(chunk)
            for m, grid in zip(chunk, grids, strict=True):
                first = np.asarray(x0[m], grid.dtype)[forces.grid][None]
                yield m, np.concatenate([first, grid[: gaps[m].size]]), share
            del grids, grid  # not held while the next chunk runs

    if streams == 1:
        yield from chunks(0)
    else:
        yield from _threaded([chunks(k) for k in range(streams)])


def _threaded(sources):
    """The items of the generators ``sources``, each drained by its own thread, as they come;
    the first error of any is raised here once every thread has stopped (each finishes the
    chunk it is in, then leaves)."""
    items: queue.Queue = queue.Queue()  # unbounded: a thread never waits on the caller
    stop = threading.Event()

    def drain(source) -> None:
        try:
            for item in source:
                items.put(("item", item))
                if stop.is_set():
                    break
        except BaseException as exc:  # handed to the caller's thread
            items.put(("error", exc))
        finally:
            items.put(("done", None))

    _jitted()  # made once, before the threads
    threads = [threading.Thread(target=drain, args=(s,), daemon=True) for s in sources]
    for t in threads:
        t.start()
    errors, running = [], len(threads)
    try:
        while running:
            kind, item = items.get()
            running -= kind == "done"
            if kind == "error":
                stop.set()
                errors.append(item)
            elif kind == "item" and not errors:
                yield item
    finally:
        stop.set()
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
