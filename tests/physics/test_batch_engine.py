"""Tests of foldopt.physics.batch_engine: the MuJoCo cloth, explicit in JAX, many runs at once.

All on a 6 x 6 cloth (5 cm links): a 0.2 s min-jerk swing and 0.1 s at rest, sampled at 10 ms.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from foldopt.errors import PhysicsError
from foldopt.physics import PhysicsRun, PhysicsSettings, resolve_engine, simulate_cloth
from foldopt.physics import batch_forces as bf
from foldopt.physics.batch_engine import (
    Member,
    run_states,
    simulate_batch,
)
from foldopt.physics.batch_jobs import simulate_batch_cloth, simulate_members
from foldopt.physics.mujoco_model import MujocoCloth

from ..helpers import START, min_jerk_hands

N, LINK = 6, 0.05
WIDTH = (N - 1) * LINK
T_MOVE, HORIZON, DT = 0.2, 0.1, 0.01
MOVE = [-0.1, 0.0, 0.1]


@pytest.fixture(scope="module", autouse=True)
def _private_cache(tmp_path_factory):
    """Settled states and compiled code go to a temporary folder, not the user's cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FOLDOPT_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


def swing(move=MOVE, squeeze=0.0):
    return min_jerk_hands(N, LINK, T_MOVE, move, squeeze=squeeze)


def batch(members, settings=None, **kw):
    kw = dict(horizon_s=HORIZON, sample_dt_s=DT) | kw
    return simulate_batch(N, N, LINK, members, settings, **kw)


@pytest.fixture(scope="module")
def members():
    """Four members: the symmetric swing, a squeezed sideways swing perturbed, the swing
    perturbed, the swing from another start; and their batch run."""
    t, pos = swing()
    t2, pos2 = swing([0.05, 0.02, 0.1], squeeze=0.02)
    ms = [Member(t, pos), Member(t2, pos2, 1e-6, 3), Member(t, pos, 1e-6, 5)]
    ms.append(Member(t, pos + [0.05, -0.02, 0.1]))
    return ms, batch(ms)


def _mirror(x, centre_y):
    m = x[..., ::-1, :].copy()
    m[..., 1] = 2 * centre_y - m[..., 1]
    return m


def test_corners_follow_the_hand_path_exactly_and_float64(members):
    ms, runs = members
    for run in runs:
        assert run.engine == "batch" and run.cloth.dtype == np.float64
        assert run.cloth.shape == (run.t.size, N, N, 3)
        np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    # uneven samples (7 ms does not divide the 0.2 s swing): the corners are still exact
    t, pos = swing()
    run = simulate_batch_cloth(N, N, LINK, t, pos, horizon_s=0.0, sample_dt_s=0.007)
    assert np.isclose(run.t[-1], T_MOVE) and run.t.size == 30
    np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    import jax.numpy as jnp

    assert jnp.zeros(1).dtype == jnp.float64


def test_mirror_symmetric_motion_gives_a_mirror_symmetric_cloth(members):
    # The isotropic mesh and the symmetric settled state (the MuJoCo engine's) are mirror
    # symmetric; only rounding separates the halves (4e-13 m measured after 0.3 s).
    run = members[1][0]
    gap = np.linalg.norm(run.cloth - _mirror(run.cloth, START[1] + WIDTH / 2), axis=-1).max()
    assert gap < 1e-9


def test_a_mass_skew_mirrors_into_the_opposite_skew(members):
    # As in the MuJoCo engine's test: masses 1 + s (2 y / W - 1), so under the symmetric
    # swing the run with skew s mirrored is the run with skew -s, to rounding, and lopsided.
    # The skew is in the integrated forces, not only in the settled start: the batch's force
    # constants carry the skewed cloth's masses.
    from foldopt.physics.batch_engine import _constants
    from foldopt.physics.mesh import simulated_grid

    def masses(skew):
        s = PhysicsSettings(mass_skew=skew)
        return _constants(simulated_grid(N, N, LINK, s), s)[0].mass

    skewed = MujocoCloth(N, N, LINK, np.zeros(3), PhysicsSettings(mass_skew=0.2))
    np.testing.assert_allclose(masses(0.2), skewed.vert_mass, rtol=1e-12)
    assert np.abs(masses(0.2) - masses(0.0)).max() > 0.1 * masses(0.0).max()
    member = members[0][0]
    runs = {s: batch([member], PhysicsSettings(mass_skew=s))[0] for s in (0.2, -0.2)}
    mirrored = _mirror(runs[0.2].cloth, START[1] + WIDTH / 2)
    assert np.linalg.norm(mirrored - runs[-0.2].cloth, axis=-1).max() < 1e-9
    assert np.linalg.norm(mirrored - runs[0.2].cloth, axis=-1).max() > 2e-3


def test_a_batch_gives_each_member_its_run_alone(members):
    ms, runs = members
    for m, run in zip(ms, runs, strict=True):
        (alone,) = batch([m])
        np.testing.assert_allclose(run.cloth, alone.cloth, rtol=0, atol=1e-12)
    # the perturbation moves the cloth; the shifted start gives the shifted run
    assert np.abs(runs[2].cloth - runs[0].cloth).max() > 1e-7
    shifted = runs[3].cloth - [0.05, -0.02, 0.1]
    np.testing.assert_allclose(shifted, runs[0].cloth, rtol=0, atol=1e-9)


def test_a_diverging_member_is_its_own_error(members):
    ms, runs = members
    t = np.array([0.0, 0.1, T_MOVE])
    hand = np.repeat(np.stack([START, START + [0, WIDTH, 0]])[None], 3, axis=0)
    hand[1:] += [1000.0, 0, 0]  # a 1 km jump in 0.1 s
    out = batch([ms[0], Member(t, hand), ms[1]])
    assert isinstance(out[1], PhysicsError) and "diverged" in str(out[1])
    for got, want in zip((out[0], out[2]), runs[:2], strict=True):
        np.testing.assert_allclose(got.cloth, want.cloth, rtol=0, atol=1e-12)
    with pytest.raises(PhysicsError, match="diverged"):
        simulate_batch_cloth(N, N, LINK, t, hand, horizon_s=0.0, sample_dt_s=DT)


def test_members_of_other_durations_run_together_each_as_alone(members):
    # a shorter motion in the batch: its samples end at its own end plus the horizon, and
    # every member's run is still bit for bit the one it gets alone
    ms, runs = members
    t, pos = min_jerk_hands(N, LINK, 0.13, MOVE, dt=DT, start=START)
    out = batch([ms[0], Member(t, pos, 1e-6, 7)])
    assert out[1].t[-1] == pytest.approx(0.13 + HORIZON) and out[0].t[-1] == runs[0].t[-1]
    np.testing.assert_allclose(out[0].cloth, runs[0].cloth, rtol=0, atol=1e-12)
    (alone,) = batch([Member(t, pos, 1e-6, 7)])
    np.testing.assert_allclose(out[1].cloth, alone.cloth, rtol=0, atol=1e-12)


def test_members_that_end_early_leave_the_batch_each_run_as_alone(monkeypatch):
    # 19 members of three durations, interleaved (a member's column is not its index): the
    # chunk runs 24 columns wide, then, once the short ones have ended, the middle and long
    # ones in 16, then the long ones in 4; every member's run is bit for bit its own alone
    from foldopt.physics import batch_integrate

    dt = 0.002  # 150 sample intervals (5 segments) long, 110 (4) middle, 75 (3) short
    paths = {d: min_jerk_hands(N, LINK, d, MOVE, start=START) for d in (T_MOVE, 0.12, 0.05)}
    kinds = [0.05, T_MOVE, 0.12, 0.05, 0.12, 0.05, T_MOVE, 0.05, 0.12, 0.05, 0.12, 0.05]
    kinds += [T_MOVE, 0.05, 0.12, 0.05, 0.12, 0.05, 0.05]
    ms = [Member(*paths[d], 1e-6, k) for k, d in enumerate(kinds)]
    widths = []
    real = batch_integrate._jitted()

    def recorded(q, x, *args):
        widths.append(x.shape[-1])
        return real(q, x, *args)

    monkeypatch.setattr(batch_integrate, "_jitted", lambda: recorded)
    runs = batch(ms, sample_dt_s=dt)
    monkeypatch.undo()
    assert widths == [24, 24, 24, 16, 4]
    for k in (0, 1, 2, 6, 14, 18):  # of each duration, early and late in the batch
        (alone,) = batch([ms[k]], sample_dt_s=dt)
        assert runs[k].t.size == alone.t.size == round((kinds[k] + HORIZON) / dt) + 1
        assert np.array_equal(runs[k].cloth, alone.cloth)


def test_streams_give_each_member_what_one_stream_gives(monkeypatch):
    # 32 members of two durations dealt into 2 streams (threads) give, bit for bit, what one
    # stream gives; an error in one stream is raised once both have stopped; so is a caller's
    from foldopt.physics import batch_engine, batch_integrate

    long_t, long_pos = swing()
    short_t, short_pos = min_jerk_hands(N, LINK, 0.05, MOVE, start=START)
    ms = [Member(long_t, long_pos, 1e-6, k) for k in range(12)]
    ms += [Member(short_t, short_pos, 1e-6, 20 + k) for k in range(20)]
    runs = {}
    for streams in (1, 2):
        monkeypatch.setattr(batch_integrate, "streams_for", lambda members, s=streams: s)
        runs[streams] = batch(ms)
    for one, two in zip(runs[1], runs[2], strict=True):
        assert np.array_equal(one.cloth, two.cloth) and np.array_equal(one.t, two.t)
    real = batch_integrate._run_chunk
    seen = []

    def failing(forces, p, x0, v0, times, corners, dt_max, dtype, chunk, substeps):
        seen.append(chunk)
        if 0 in chunk:
            raise FloatingPointError("stream 0 broke")
        return real(forces, p, x0, v0, times, corners, dt_max, dtype, chunk, substeps)

    before = set(threading.enumerate())
    monkeypatch.setattr(batch_integrate, "_run_chunk", failing)
    with pytest.raises(FloatingPointError, match="stream 0 broke"):
        batch(ms)
    assert len(seen) == 2  # both streams ran a chunk
    assert set(threading.enumerate()) <= before  # and both have stopped
    monkeypatch.setattr(batch_integrate, "_run_chunk", real)
    made = batch_engine._member_run

    def first_only(m, *args):
        if m != ms_first[0]:
            raise RuntimeError("the caller stops")
        return made(m, *args)

    ms_first = []
    monkeypatch.setattr(batch_engine, "run_states", _recording(batch_engine.run_states, ms_first))
    monkeypatch.setattr(batch_engine, "_member_run", first_only)
    monkeypatch.setattr(batch_integrate, "chunk_size", lambda *args: MIN_CHUNK)  # 4 a stream
    with pytest.raises(RuntimeError, match="the caller stops"):  # after the first run it gets
        batch(ms)
    assert set(threading.enumerate()) <= before  # the streams finish their chunks and leave


MIN_CHUNK = 4


def test_a_streamed_batch_gives_the_kept_runs_and_stops_on_a_callers_error(monkeypatch):
    """Through the runner with ``keep=False``: the same runs, bit for bit, as the batch held
    whole, each with its share of its chunk's time; a callback's error ends the batch, its
    streams stopped before the error leaves."""
    from foldopt.execution import PhysicsJob, Runner
    from foldopt.physics import batch_integrate

    monkeypatch.setattr(batch_integrate, "streams_for", lambda members: 2)
    monkeypatch.setattr(batch_integrate, "chunk_size", lambda *args: MIN_CHUNK)
    long_t, long_pos = swing()
    short_t, short_pos = min_jerk_hands(N, LINK, 0.05, MOVE, start=START)
    settings = PhysicsSettings(settle_s=0.05)
    jobs = [
        PhysicsJob(N, N, LINK, t, pos, settings, HORIZON, DT, perturb_m=1e-6, seed=k)
        for k, (t, pos) in enumerate([(long_t, long_pos)] * 6 + [(short_t, short_pos)] * 10)
    ]
    jobs = [replace(job, engine="batch") for job in jobs]
    kept = Runner.serial().run(jobs, progress=False)
    heard = []
    start = time.perf_counter()
    assert Runner.serial().run(jobs, progress=False, on_outcome=heard.append, keep=False) == []
    elapsed = time.perf_counter() - start
    assert sorted(o.index for o in heard) == list(range(len(jobs)))
    for o in heard:
        assert np.array_equal(o.run.cloth, kept[o.index].run.cloth)
    walls = [o.wall_time_s for o in heard]
    assert all(w > 0 for w in walls) and sum(walls) <= 2 * elapsed  # two streams at once

    def stop(outcome):
        raise RuntimeError("the caller stops")

    before = set(threading.enumerate())
    with pytest.raises(RuntimeError, match="the caller stops"):
        Runner.serial().run(jobs, progress=False, on_outcome=stop, keep=False)
    assert set(threading.enumerate()) <= before  # the streams finished their chunks and left


def _recording(states, first: list):
    """``run_states`` that notes the first member it yields."""

    def wrapped(*args, **kwargs):
        for m, grid, seconds in states(*args, **kwargs):
            first.append(m) if not first else None
            yield m, grid, seconds

    return wrapped


def test_a_dask_worker_runs_as_many_streams_as_it_has_threads():
    # a worker runs as many streams as it has threads (its cluster shares the machine's cores
    # out), whatever the machine's cores; a batch too small for two streams of 16 runs in one
    from distributed import Client, LocalCluster

    from foldopt.execution import local_cluster
    from foldopt.physics.batch_integrate import STREAM_MIN, streams_for

    assert streams_for(2 * STREAM_MIN - 1) == 1
    with local_cluster(1) as client:
        assert client.submit(streams_for, 8 * STREAM_MIN).result() == 1
    with (
        LocalCluster(n_workers=1, threads_per_worker=2, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        assert client.submit(streams_for, 8 * STREAM_MIN).result() == 2


def test_bad_members_are_one_line_errors_naming_the_member():
    t, pos = swing()
    bad = pos.copy()
    bad[5, 0, 2] = np.nan
    with pytest.raises(PhysicsError, match=r"^batch member 1: hand_pos contains NaN") as err:
        batch([Member(t, pos), Member(t, bad)])
    assert "\n" not in str(err.value)
    with pytest.raises(PhysicsError, match=r"^batch member 0: hand_pos must have shape"):
        batch([Member(t, pos[:, :1])])
    with pytest.raises(PhysicsError, match="at least one"):
        batch([])
    with pytest.raises(PhysicsError, match="must be Member"):
        batch([(t, pos)])
    with pytest.raises(PhysicsError, match=r"^batch member 1: keep_every must be an integer"):
        batch([Member(t, pos), Member(t, pos, keep_every=0)])
    with pytest.raises(PhysicsError, match=r"^batch member 0: keep_from_s must be a finite"):
        batch([Member(t, pos, keep_from_s=float("nan"))])
    job = {"rows": N, "cols": N, "link_m": LINK, "hand_t": t, "hand_pos": pos, "keep_every": 2.5}
    (error,) = simulate_members([job])  # the batched form: not rounded, refused, this member's
    assert isinstance(error, PhysicsError) and "keep_every must be an integer" in str(error)
    late = batch([Member(t, pos), Member(t, pos, keep_from_s=t[-1] + 1.0)])  # that member's
    assert isinstance(late[1], PhysicsError) and "after the run's end" in str(late[1])
    assert isinstance(late[0], PhysicsRun)


def test_float32_runs_the_same_cloth_to_its_rounding(members):
    # float32 rounds each operation at 6e-8 relative. Measured on this swing, 9 members (one
    # unperturbed, 8 perturbed by 1 um): float32 against float64 4-18 um at the stop (0.2 s)
    # and 0.12-0.58 mm at 0.3 s (median 0.19 mm), where the cloth's own sensitivity has grown
    # a 1 um perturbation of the start to 0.18-1.12 mm (median 0.67 mm): float32 is one more
    # perturbation, smaller than the one every ensemble member gets.
    ms, runs = members
    t, pos = ms[0].hand_t, ms[0].hand_pos
    draws = [ms[0]] + [Member(t, pos, 1e-6, seed) for seed in range(1, 9)]
    wide = batch(draws)
    out = batch(draws, PhysicsSettings(precision="float32"))
    # the runs come back in the precision they were computed in (half the memory)
    assert out[0].cloth.dtype == np.float32 and out[0].settings.precision == "float32"
    assert wide[0].cloth.dtype == np.float64
    stop = int(round(T_MOVE / DT))

    def gap(a, b, k):
        return np.linalg.norm(a.cloth[k] - b.cloth[k], axis=-1).max()

    assert all(0 < gap(a, b, stop) < 5e-5 for a, b in zip(out, wide, strict=True))
    rounding = np.median([gap(a, b, -1) for a, b in zip(out, wide, strict=True)])
    perturbation = np.median([gap(b, wide[0], -1) for b in wide[1:]])
    assert rounding < perturbation
    np.testing.assert_allclose(out[0].cloth[:, 0, [0, -1]], out[0].hands, rtol=0, atol=1e-6)


def test_flat_cloth_falling_face_on_reaches_the_drag_terminal_velocity():
    # No held corners; gravity along the cloth's normal (x). v_t = sqrt(2 m g / (rho C_n A)).
    s = PhysicsSettings(bending_stiffness=0.0)
    cloth = MujocoCloth(N, N, 0.4 / (N - 1), np.zeros(3), s, held=False)
    forces = bf.cloth_forces(cloth)
    p = forces.arrays()
    p["gravity"] = p["gravity"][np.array([2, 1, 0])]  # -g along x
    t = np.array([0.0, 0.4, 0.79, 0.8])
    x0 = cloth.vert_base[None]
    ((_, grid, _),) = run_states(
        forces, p, x0, np.zeros_like(x0), [t], lambda m, when: np.zeros((when.size, 0, 3)), 5e-4
    )
    v = (grid[3] - grid[2]).mean(axis=0) / 0.01
    v_t = math.sqrt(2 * s.mass_kg * s.gravity / (s.air_density * s.drag_normal * 0.4**2))
    assert abs(-v[0] - v_t) < 0.01 * v_t  # tanh(g t / v_t) = 0.9999 at 0.8 s
    assert np.abs(v[1:]).max() < 1e-9


def test_agrees_with_the_mujoco_engine_within_its_step_halving():
    # The batch engine integrates the MuJoCo engine's forces with ~40 times smaller substeps
    # (its own substep halving moves a joint by 0.2 mm, the centre of mass by 9 um), so it is
    # within the MuJoCo engine's discretisation error of it. That error is about e / (1 - r),
    # e the MuJoCo engine's difference to its run at half the step and r the ratio of
    # successive such differences: r = 0.5 for a first-order method; measured 0.68 for the
    # centre of mass (2.2 mm at 0.5 -> 0.25 ms, 1.5 mm at 0.25 -> 0.125 ms), so 3.1 e. And
    # the MuJoCo engine approaches the batch engine as its step shrinks (centre of mass 3.7,
    # 2.2 and 0.9 mm apart at 0.5, 0.25 and 0.125 ms; measured, not asserted: too slow).
    # Asserted: the joints within 2 e (measured 0.53 e: 10 mm against 19 mm, the cloth's
    # wrinkles), the centre of mass within 3 e (measured 1.7 e).
    t, pos = swing()
    kw = dict(horizon_s=HORIZON, sample_dt_s=DT)
    s = PhysicsSettings()
    mj = simulate_cloth(N, N, LINK, t, pos, s, **kw).cloth
    half = simulate_cloth(N, N, LINK, t, pos, replace(s, timestep_s=0.00025), **kw).cloth
    ours = simulate_batch_cloth(N, N, LINK, t, pos, replace(s, engine="batch"), **kw).cloth

    def gaps(a, b):
        com = np.linalg.norm(a.mean(axis=(1, 2)) - b.mean(axis=(1, 2)), axis=-1).max()
        return np.linalg.norm(a - b, axis=-1).max(), com

    joints, com = gaps(ours, mj)
    joints_halving, com_halving = gaps(mj, half)
    assert joints < 2.0 * joints_halving
    assert com < 3.0 * com_halving


def test_registered_as_batch():
    assert resolve_engine("batch") is simulate_batch_cloth
    assert PhysicsSettings(engine="batch").engine == "batch"


def test_a_coarser_simulated_grid_is_mapped_back():
    # settings.grid: simulated on 4 x 4, output on the 6 x 6 model grid (as simulate_cloth).
    t, pos = min_jerk_hands(N, LINK, 0.05, MOVE)
    s = PhysicsSettings(grid=(4, 4), settle_s=0.1)
    run = simulate_batch_cloth(N, N, LINK, t, pos, s, horizon_s=0.0, sample_dt_s=DT)
    assert run.cloth.shape == (run.t.size, N, N, 3)
    np.testing.assert_allclose(run.cloth[:, 0, [0, -1]], run.hands, rtol=0, atol=1e-12)
    # the MuJoCo engine's settled state: it reuses the batch's settle and starts identically
    mj = simulate_cloth(N, N, LINK, t, pos, s, horizon_s=0.0, sample_dt_s=DT)
    assert mj.settle_reused and not run.settle_reused
    np.testing.assert_allclose(run.cloth[0], mj.cloth[0], rtol=0, atol=1e-12)


def test_the_executor_runs_a_batch_in_one_call_and_dask_gives_the_same(members, monkeypatch):
    """Through a PhysicsExecutor on ``engine = "batch"``: the trajectories' jobs reach the
    engine in one call here (its batched form), in one call per worker on a Dask cluster, and
    every member's run is the one the engine gives it alone, a member of another end time
    among them; a job that keeps only some samples gets those of its full run (the engine
    makes them as its chunk ends: the batch never holds its full runs)."""
    from foldopt.execution import PhysicsJob, Runner, local_cluster
    from foldopt.physics import batch_jobs
    from foldopt.physics.run import kept_samples

    ms, _ = members
    settings = PhysicsSettings(settle_s=0.05)
    jobs = [
        PhysicsJob(N, N, LINK, m.hand_t, m.hand_pos, settings, HORIZON, DT, engine="batch")
        for m in ms
    ]
    t, pos = min_jerk_hands(N, LINK, 0.1, MOVE, dt=DT, start=START)  # another end time
    jobs.append(PhysicsJob(N, N, LINK, t, pos, settings, HORIZON, DT, engine="batch"))
    jobs.append(replace(jobs[0], keep_from_s=T_MOVE, keep_every=3))
    calls = []
    real = batch_jobs.each_batch_run

    def counted(rows, cols, link_m, batch, *args, **kwargs):
        calls.append(len(batch))
        kept.append([(m.keep_from_s, m.keep_every) for m in batch])
        return real(rows, cols, link_m, batch, *args, **kwargs)

    kept: list = []
    monkeypatch.setattr(batch_jobs, "each_batch_run", counted)
    serial = Runner.serial().run(jobs, progress=False)
    assert calls == [len(jobs)]
    assert kept[0][-1] == (T_MOVE, 3) and kept[0][0] == (0.0, 1)  # the engine keeps them
    monkeypatch.setattr(batch_jobs, "each_batch_run", real)
    with local_cluster(2) as client:
        parallel = Runner(client=client).run(jobs, progress=False)
    for job, a, b in zip(jobs, serial, parallel, strict=True):
        assert a.ok and b.ok, (a.describe(), b.describe())
        alone = simulate_batch_cloth(N, N, LINK, job.hand_t, job.hand_pos, settings, HORIZON, DT)
        kept = kept_samples(alone.t, job.keep_from_s, job.keep_every)
        assert kept.size < alone.t.size or job.keep_every == 1
        for run in (a.run, b.run):
            assert np.array_equal(run.t, alone.t[kept])
            assert np.array_equal(run.cloth, alone.cloth[kept])
            assert np.array_equal(run.hands, alone.hands[kept])


MATERIAL = dict(
    mass_kg=0.036,
    membrane_stiffness=1000.0,
    bending_stiffness=1.5e-5,
    drag_normal=0.9,
    drag_tangential=0.025,
    damping=3e-4,
)


def test_a_members_material_is_the_constants_scaled_as_its_own_cloth_has_them():
    # The batch runs every member on the material-free cloth's constants times the member's
    # ratios; the member's own MuJoCo cloth must have exactly those forces (linearity of the
    # masses, metric, bending matrix and drag in the material), to rounding.
    from foldopt.physics.batch_material import material_free, ratios
    from foldopt.physics.mujoco_engine import _Cloth

    own = PhysicsSettings(**MATERIAL)
    cloth = _Cloth(N, N, LINK, np.zeros(3), own)
    exact = bf.cloth_forces(cloth).arrays()
    scaled = bf.cloth_forces(_Cloth(N, N, LINK, np.zeros(3), material_free(own))).arrays()
    scale = ratios([(None, None, 0.0, None, own)])[0]
    scaled |= {key: np.array([r]) for key, r in zip(bf.RATIOS.values(), scale, strict=True)}
    rng = np.random.default_rng(4)
    x = cloth.vert_base[None] + 0.01 * rng.standard_normal((3, len(cloth.vert_base), 3))
    v = rng.standard_normal(x.shape)
    want = np.asarray(bf.total_force(exact, x, v, 5e-4))
    got = np.asarray(bf.total_force(scaled, x, v, 5e-4))
    assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max()


def test_members_of_other_materials_run_together_each_as_alone(members):
    ms, runs = members
    other = Member(ms[0].hand_t, ms[0].hand_pos, 1e-6, 11, PhysicsSettings(**MATERIAL))
    out = batch([ms[0], other, ms[1]])
    np.testing.assert_allclose(out[0].cloth, runs[0].cloth, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[2].cloth, runs[1].cloth, rtol=0, atol=1e-12)
    (alone,) = batch([other])
    np.testing.assert_allclose(out[1].cloth, alone.cloth, rtol=0, atol=1e-12)
    assert out[1].settings.mass_kg == 0.036
    # a heavier, softer cloth hangs and swings otherwise
    assert np.abs(out[1].cloth - out[0].cloth).max() > 1e-4
    bad = Member(ms[0].hand_t, ms[0].hand_pos, settings=PhysicsSettings(timestep_s=1e-4))
    with pytest.raises(PhysicsError, match=r"^batch member 1: its settings differ .* material"):
        batch([ms[0], bad])


def test_members_settle_on_a_coarse_material_grid():
    from foldopt.physics.batch_material import SETTLE_GRID, settle_material

    default = PhysicsSettings()
    assert settle_material(default) == default
    own = PhysicsSettings(**MATERIAL)
    settle = settle_material(own)
    # the static hanging state depends on mass and stretch stiffness only: those are rounded
    # within half a grid step (log scale), the rest set to the defaults
    for field in ("mass_kg", "membrane_stiffness"):
        ratio = getattr(settle, field) / getattr(own, field)
        assert SETTLE_GRID**-0.5 <= ratio <= SETTLE_GRID**0.5
    assert settle.bending_stiffness == default.bending_stiffness
    assert settle.drag_normal == default.drag_normal
    assert settle_material(replace(own, mass_kg=0.98 * own.mass_kg)) == settle  # shared
