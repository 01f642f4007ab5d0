"""Where physics runs go (Runner): order, equality with the serial runs, failures, arguments."""

from __future__ import annotations

import contextlib
import multiprocessing

import numpy as np
import pytest

from foldopt import PhysicsError
from foldopt.execution import PhysicsJob, Runner, local_cluster, run_job
from foldopt.execution import jobs as jobs_mod
from foldopt.execution import runner as runner_mod
from foldopt.physics import PhysicsRun, PhysicsSettings, resolve_engine
from foldopt.trajectory import min_jerk

ROWS, COLS, LINK = 6, 6, 0.03
# a short settle and a short motion: each run is a few hundred 0.5 ms steps of a 6 x 6 cloth
FAST = PhysicsSettings(settle_s=0.05)


def swing(amp: float, T: float = 0.1, jump_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A min-jerk swing of both corners by ``amp`` (m) in -x and +z; ``jump_m`` teleports the
    hands by that much in x half-way (a path no cloth can follow)."""
    t = np.arange(round(T * 1000) + 1) / 1000.0
    s = t / T
    blend = min_jerk(s)
    pos = np.zeros((t.size, 2, 3))
    pos[:, 1, 1] = (COLS - 1) * LINK
    pos[:, :, 0] = (-amp * blend)[:, None]
    pos[:, :, 2] = (amp * blend)[:, None]
    pos[t.size // 2 :, :, 0] += jump_m
    return t, pos


def job(amp: float = 0.1, **kw) -> PhysicsJob:
    t, pos = swing(amp, jump_m=kw.pop("jump_m", 0.0))
    kw.setdefault("horizon_s", 0.05)
    return PhysicsJob(ROWS, COLS, LINK, t, pos, settings=FAST, **kw)


def mixed_jobs() -> list[PhysicsJob]:
    """Five runs of different amplitudes, the third one diverging (a 100 m jump)."""
    jobs = [job(0.05 + 0.03 * k, perturb_m=1e-7 * (k % 2), seed=k) for k in range(5)]
    jobs[2] = job(0.1, jump_m=100.0, label="jump")
    return jobs


def check_mixed(outcomes, jobs) -> None:
    assert [o.index for o in outcomes] == list(range(len(jobs)))
    for k, (o, j) in enumerate(zip(outcomes, jobs, strict=True)):
        assert o.job.label == j.label
        if k == 2:
            assert not o.ok and o.run is None and o.expected
            assert o.error_type == "PhysicsError" and "diverged" in o.error
            with pytest.raises(PhysicsError, match="batch run 2 \\(jump\\).*diverged"):
                o.unwrap()
            continue
        assert o.ok, o.describe()
        assert o.cpu_time_s > 0 and o.wall_time_s > 0
        # in input order: each run's corners followed its own job's path (exactly, at t = 0.1)
        assert np.array_equal(o.run.cloth[100, 0, 0], j.hand_pos[-1, 0])


def test_local_cluster_equals_serial_bit_for_bit(monkeypatch):
    jobs = mixed_jobs()
    serial = Runner.serial().run(jobs, progress=False)
    check_mixed(serial, jobs)
    assert {o.worker for o in serial} == {"local"}
    before = set(multiprocessing.active_children())
    with local_cluster(2) as client:  # one cluster start for the whole test (seconds)
        parallel = Runner(client=client).run(jobs, progress=False)
        again = Runner(client=client).run([jobs[3], jobs[0]], progress=False)  # reused
        # Runner(workers=2) starts a local cluster of 2 of its own: route it to this one
        sizes = []

        @contextlib.contextmanager
        def same_cluster(n):
            sizes.append(n)
            yield client

        monkeypatch.setattr(runner_mod, "local_cluster", same_cluster)
        owned = Runner(workers=2).run([jobs[2], jobs[1]], progress=False)
        assert sizes == [2] and client.status == "running"
        assert len(client.scheduler_info()["workers"]) == 2
    # the cluster is gone: no worker process left behind
    assert set(multiprocessing.active_children()) <= before
    check_mixed(parallel, jobs)
    assert [o.index for o in again + owned] == [0, 1, 0, 1]
    assert not owned[0].ok and "diverged" in owned[0].error
    pairs = list(zip(serial, parallel, strict=True))
    pairs += [(serial[3], again[0]), (serial[0], again[1]), (serial[1], owned[1])]
    for a, b in pairs:
        assert b.worker.startswith("tcp://")
        if a.ok:  # the same inputs through the same deterministic engine: the same bits
            assert np.array_equal(a.run.cloth, b.run.cloth)
            assert np.array_equal(a.run.t, b.run.t)


def test_perturbation_of_the_settled_state():
    base, pert, again, other = Runner.serial().run(
        [
            job(),
            job(perturb_m=1e-6, seed=1),
            job(perturb_m=1e-6, seed=1),
            job(perturb_m=1e-6, seed=2),
        ],
        progress=False,
    )
    d = pert.run.cloth[0] - base.run.cloth[0]
    # the held corners do not move; the 34 free joints move by RMS perturb_m: the mean square of
    # 102 standard normal components has relative sd sqrt(2/102) = 0.14, so RMS within 25 % is
    # more than 3 sd
    assert np.all(d[0, 0] == 0) and np.all(d[0, -1] == 0)
    free = np.delete(d.reshape(-1, 3), [0, COLS - 1], axis=0)
    rms = np.sqrt(np.mean(np.sum(free**2, axis=1)))
    assert rms == pytest.approx(1e-6, rel=0.25)
    assert np.array_equal(pert.run.cloth, again.run.cloth)  # a seed is reproducible
    assert not np.array_equal(pert.run.cloth, other.run.cloth)


def test_reduced_results_are_the_full_run_s_samples():
    full, reduced = Runner.serial().run([job(), job(keep_from_s=0.1, keep_every=7)], progress=False)
    t = full.run.t
    idx = np.append(np.arange(100, t.size, 7), t.size - 1)  # from the stop, every 7th, the end
    assert np.array_equal(reduced.run.t, t[idx])
    assert np.array_equal(reduced.run.cloth, full.run.cloth[idx])
    assert np.array_equal(reduced.run.hands, full.run.hands[idx])


def constant_engine(
    rows,
    cols,
    link_m,
    hand_t,
    hand_pos,
    settings=None,
    horizon_s=0.0,
    sample_dt_s=0.001,
    progress=False,
):
    """A stand-in engine: the cloth frozen at its rest grid (for the engine plumbing only)."""
    t = np.arange(round((hand_t[-1] + horizon_s) / sample_dt_s) + 1) * sample_dt_s
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    grid = np.stack([0 * i, j * link_m, -i * link_m], axis=-1).astype(float)
    cloth = np.broadcast_to(grid, (t.size, rows, cols, 3)).copy()
    hands = np.broadcast_to(hand_pos[0], (t.size, 2, 3)).copy()
    return PhysicsRun(t, cloth, hands, 0.0, "constant", "0", settings or PhysicsSettings())


def bad_engine(*args, **kwargs):
    return "not a run"


def test_any_engine_function_by_path():
    here = f"{__name__}:constant_engine"
    ok, no_perturb, wrong, missing = Runner.serial().run(
        [
            job(engine=here),
            job(engine=here, perturb_m=1e-6, seed=0),
            job(engine=f"{__name__}:bad_engine"),
            job(engine="foldopt.no_such_module:simulate_cloth"),
        ],
        progress=False,
    )
    assert ok.ok and ok.run.engine == "constant" and ok.run.t[-1] == pytest.approx(0.15)
    assert "takes no perturb_m/seed" in no_perturb.error
    assert wrong.error_type == "PhysicsError" and "returned str" in wrong.error
    assert missing.expected and "cannot import foldopt.no_such_module" in missing.error
    assert resolve_engine("mujoco").__name__ == "simulate_cloth"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"rows": 1}, "rows must be an integer >= 2"),
        ({"link_m": -0.01}, "link_m must be a finite number > 0"),
        ({"hand_pos": np.zeros((3, 2, 3))}, "hand_pos \\(K, 2, 3\\)"),
        ({"hand_pos": np.full((101, 2, 3), np.nan)}, "NaN or inf"),
        ({"engine": "bullet"}, "engine must be one of"),
        ({"seed": -1}, "seed must be an integer >= 0"),
        ({"perturb_m": float("inf")}, "perturb_m must be a finite number"),
        ({"keep_every": 0}, "keep_every must be an integer >= 1"),
        ({"settings": {"timestep_s": 1e-3}}, "settings must be a PhysicsSettings"),
    ],
)
def test_bad_jobs_are_clean_errors(kwargs, message):
    t, pos = swing(0.1)
    args = {"rows": ROWS, "cols": COLS, "link_m": LINK, "hand_t": t, "hand_pos": pos, **kwargs}
    with pytest.raises(PhysicsError, match=message):
        PhysicsJob(**args)


def test_bad_batch_arguments_are_clean_errors(monkeypatch):
    with pytest.raises(PhysicsError, match="sequence of PhysicsJob"):
        Runner.serial().run(job())
    with pytest.raises(PhysicsError, match="jobs\\[1\\] is a dict"):
        Runner.serial().run([job(), {}])
    with pytest.raises(PhysicsError, match="workers must be an integer >= 0"):
        Runner(workers=-1)
    with pytest.raises(PhysicsError, match="not both"):
        Runner(scheduler="tcp://127.0.0.1:1", client=object())
    with pytest.raises(PhysicsError, match="cluster has its own workers"):
        Runner(workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(PhysicsError, match="address string"):
        Runner(scheduler="")
    assert Runner().run([], progress=False) == []
    monkeypatch.setattr(runner_mod, "CONNECT_TIMEOUT_S", 1)
    with pytest.raises(PhysicsError, match="cannot connect to the Dask scheduler"):
        Runner(scheduler="tcp://127.0.0.1:9").run([job()])  # the discard port: nothing listens


def test_an_unexpected_error_is_that_run_s_error(monkeypatch):
    def broken(job, progress):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(jobs_mod, "_engine_call", broken)
    out = run_job(job(), index=4)
    assert out.index == 4 and not out.ok and not out.expected
    assert out.describe() == "ZeroDivisionError: a bug"


def test_two_local_clusters_start_quietly(recwarn):
    """A local cluster asks for no dashboard, and its HTTP server takes a free port: a second
    cluster beside the first says nothing ("Port 8787 is already in use")."""
    with local_cluster(1), local_cluster(1):
        pass
    assert not [w for w in recwarn if "already in use" in str(w.message)]


def test_a_worker_killed_in_the_middle_of_a_batch_leaves_the_results_unchanged():
    # The first outcome to arrive kills the worker that ran it (its process exits); the
    # scheduler runs that worker's remaining tasks elsewhere (the nanny starts a new worker),
    # and every run is still the serial one, bit for bit.
    import os

    jobs = [job(0.05 + 0.01 * k, horizon_s=0.2, seed=k, perturb_m=1e-7) for k in range(8)]
    serial = Runner.serial().run(jobs, progress=False)
    killed = []
    with local_cluster(2) as client:
        here = Runner(client=client)

        def kill_once(outcome):
            if not killed:
                killed.append(outcome.worker)
                with contextlib.suppress(Exception):  # the worker dies mid-call
                    client.run(os._exit, 1, workers=[outcome.worker])

        parallel = here.run(jobs, progress=False, on_outcome=kill_once)
        assert killed and killed[0] not in client.scheduler_info()["workers"]  # it is gone
    # the runs after the kill: some on the other or a new worker
    assert {o.worker for o in parallel} - set(killed)
    for a, b in zip(serial, parallel, strict=True):
        assert a.ok and b.ok, b.describe()
        assert np.array_equal(a.run.cloth, b.run.cloth)
