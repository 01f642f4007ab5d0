"""Engines that advance many runs at once: one call per batch here, one per worker on Dask,
each member's failure its own, a lost worker's batch done elsewhere."""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import pytest

from foldopt.errors import PhysicsError
from foldopt.execution import PhysicsExecutor, PhysicsJob, Runner, local_cluster
from foldopt.execution.runner import BATCH_MAX, tasks
from foldopt.physics import PhysicsRun, PhysicsSettings
from foldopt.problem import problem_from_string

from ..helpers import SWING_TOML, swing

CALLS: list[int] = []  # the batch sizes the stand-in saw (in this process)


def frozen_cloth(
    rows,
    cols,
    link_m,
    hand_t,
    hand_pos,
    settings=None,
    horizon_s=0.0,
    sample_dt_s=0.001,
    perturb_m=0.0,
    seed=None,
):
    """One member: the rest grid, moved with hand 1 (an engine's plumbing, not its physics);
    a hand path that leaves the unit box diverges."""
    if np.abs(hand_pos).max() > 1.0:
        raise PhysicsError("stand-in diverged")
    t = np.arange(round((hand_t[-1] + horizon_s) / sample_dt_s) + 1) * sample_dt_s
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    grid = np.stack([0 * i, j * link_m, -i * link_m], axis=-1).astype(float)
    shift = np.stack([np.interp(t, hand_t, hand_pos[:, 0, c]) for c in range(3)], axis=-1)
    cloth = grid[None] + shift[:, None, None, :] + perturb_m
    hands = np.stack([np.interp(t, hand_t, hand_pos[:, h, c]) for h in range(2) for c in range(3)])
    hands = hands.T.reshape(t.size, 2, 3)
    return PhysicsRun(t, cloth, hands, 0.0, "frozen", "0", settings or PhysicsSettings())


def frozen_batch(members):
    """All members in one call; a member that fails is its own entry."""
    CALLS.append(len(members))
    out = []
    for m in members:
        try:
            out.append(frozen_cloth(**m))
        except PhysicsError as exc:
            out.append(exc)
    return out


frozen_cloth.batched = frozen_batch  # type: ignore[attr-defined]


def killing_batch(members):
    """Like frozen_batch, but the first call anywhere ends its worker process (a lost worker)."""
    flag = Path(os.environ["FOLDOPT_TEST_FLAG"])
    if not flag.exists():
        flag.write_text("killed")
        os._exit(1)
    return frozen_batch(members)


def killing_cloth(*args, **kwargs):
    return frozen_cloth(*args, **kwargs)


killing_cloth.batched = killing_batch  # type: ignore[attr-defined]

HERE = f"{__name__}:frozen_cloth"


def jobs(count: int, engine: str = HERE, bad: tuple[int, ...] = ()) -> list[PhysicsJob]:
    t = np.arange(51) / 1000.0
    out = []
    for k in range(count):
        pos = np.zeros((t.size, 2, 3))
        pos[:, 1, 1] = 0.1
        pos[:, :, 2] = (0.01 * k * t / t[-1])[:, None]
        if k in bad:
            pos[25:, :, 0] += 5.0
        out.append(
            PhysicsJob(
                3,
                3,
                0.05,
                t,
                pos,
                horizon_s=0.01,
                perturb_m=1e-3 * k,
                seed=k,
                engine=engine,
                keep_every=2,
                label=f"m{k}",
            )
        )
    return out


def test_a_batched_engine_gets_all_its_jobs_in_one_call():
    CALLS.clear()
    batch = jobs(5, bad=(3,))
    out = Runner.serial().run(batch, progress=False)
    assert CALLS == [5]
    assert [o.index for o in out] == list(range(5))
    assert not out[3].ok and "stand-in diverged" in out[3].error and out[3].expected
    for k in (0, 1, 2, 4):  # each member what it gets alone, its samples reduced as it asked
        (alone,) = Runner.serial().run([batch[k]], progress=False)
        assert np.array_equal(out[k].run.cloth, alone.run.cloth)
        assert out[k].run.t.size == 31 and out[k].job.label == f"m{k}"


def test_the_batch_is_split_by_workers_and_size():
    batch = jobs(7)
    assert tasks(batch, 1) == [list(range(7))]
    assert tasks(batch, 3) == [[0, 1, 2], [3, 4], [5, 6]]
    mixed = jobs(2) + jobs(1, engine="mujoco")
    assert tasks(mixed, 4) == [[0], [1], [2]]
    many = jobs(BATCH_MAX + 1)
    assert [len(t) for t in tasks(many, 1)] == [BATCH_MAX // 2 + 1, BATCH_MAX // 2]


def test_dask_gives_the_batch_what_serial_gives_and_a_lost_worker_s_batch_is_redone(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("FOLDOPT_TEST_FLAG", str(tmp_path / "flag"))  # workers inherit it
    batch = jobs(6, bad=(1,))
    serial = Runner.serial().run(batch, progress=False)
    killing = [PhysicsJob(**{**_fields(j), "engine": f"{__name__}:killing_cloth"}) for j in batch]
    with local_cluster(2) as client:
        here = Runner(client=client)
        parallel = here.run(batch, progress=False)
        redone = here.run(killing, progress=False)  # one worker dies in its first batch
    assert (tmp_path / "flag").exists()
    for a, b, c in zip(serial, parallel, redone, strict=True):
        assert a.ok == b.ok == c.ok and a.index == b.index == c.index
        if a.ok:
            assert np.array_equal(a.run.cloth, b.run.cloth)
            assert np.array_equal(a.run.cloth, c.run.cloth)
    assert {o.worker for o in parallel} != {"local"}


def _fields(job: PhysicsJob) -> dict:
    return {f.name: getattr(job, f.name) for f in dataclasses.fields(job)}


def test_a_batched_engine_that_breaks_fails_each_of_its_runs():
    def broken(members):
        raise ZeroDivisionError("a bug")

    frozen_cloth.batched = broken  # type: ignore[attr-defined]
    try:
        out = Runner.serial().run(jobs(3), progress=False)
    finally:
        frozen_cloth.batched = frozen_batch  # type: ignore[attr-defined]
    assert all(not o.ok and not o.expected and o.error == "a bug" for o in out)
    with pytest.raises(PhysicsError, match="a bug"):
        out[0].unwrap()


def whole_call_batch(members):
    """frozen_batch's runs, each saying it took 100 s, as a batched engine's runs carry the
    whole call's time."""
    return [
        r if isinstance(r, Exception) else dataclasses.replace(r, wall_time_s=100.0)
        for r in frozen_batch(members)
    ]


def whole_call_cloth(*args, **kwargs):
    return frozen_cloth(*args, **kwargs)


whole_call_cloth.batched = whole_call_batch  # type: ignore[attr-defined]


def test_an_execution_takes_its_share_of_a_batched_call():
    """A batched member's execution takes its share of the call, not the call's time (a fold
    search adds its runs' times up: a batch of 64 is not 64 calls)."""
    problem = problem_from_string(SWING_TOML)
    ex = PhysicsExecutor(engine=f"{__name__}:whole_call_cloth", runner=Runner.serial())
    start = time.perf_counter()
    runs = ex.execute_many(problem, [swing()] * 4)
    elapsed = time.perf_counter() - start
    walls = [r.wall_time_s for r in runs]
    assert all(w > 0 for w in walls) and sum(walls) <= elapsed < 100.0
    assert all(r.run.wall_time_s == 100.0 for r in runs)  # the engine's own figure stays


def streamed_batch(members):
    return frozen_batch(members)


MADE: list = []  # weak references to the runs streamed_each made


def streamed_each(members):
    """frozen_batch's entries one by one, each made as it is asked for (as the batch engine's
    are, chunk by chunk); a member whose hand path leaves [-10, 10] ends the call there."""
    import weakref

    CALLS.append(len(members))
    for n, m in enumerate(members):
        if np.abs(m["hand_pos"]).max() > 10.0:
            raise RuntimeError("stand-in: the call broke")
        try:
            run = frozen_cloth(**m)
        except PhysicsError as exc:
            yield n, exc
            continue
        MADE.append(weakref.ref(run))
        yield n, run
        del run


def streamed_cloth(*args, **kwargs):
    return frozen_cloth(*args, **kwargs)


streamed_batch.each = streamed_each  # type: ignore[attr-defined]
streamed_cloth.batched = streamed_batch  # type: ignore[attr-defined]


def test_a_streamed_batch_holds_no_run_once_handed_on():
    """With ``keep=False`` each outcome goes to the callback as its run is made and nothing
    keeps it: when run k is heard of, every earlier run is already freed (weak references),
    and the runs are those of the kept form."""
    import gc
    import weakref

    batch = jobs(6, engine=f"{__name__}:streamed_cloth", bad=(2,))
    refs: list = []
    alive_at: list[int] = []

    def heard(outcome) -> None:  # what is alive of the runs made and handed on before this
        gc.collect()
        earlier = refs + MADE[: len(refs)]  # the outcomes' runs, and the engine's own
        alive_at.append(sum(r() is not None for r in earlier))
        if outcome.ok:
            refs.append(weakref.ref(outcome.run.cloth))

    CALLS.clear()
    MADE.clear()
    assert Runner.serial().run(batch, progress=False, on_outcome=heard, keep=False) == []
    assert CALLS == [6] and alive_at == [0] * 6 and len(refs) == len(MADE) == 5
    kept = Runner.serial().run(batch, progress=False)
    assert not kept[2].ok and "stand-in diverged" in kept[2].error
    assert [o.run.t.size for o in kept if o.ok] == [31] * 5
    with pytest.raises(PhysicsError, match="keep=False needs on_outcome"):
        Runner.serial().run(batch, progress=False, keep=False)


def test_a_streamed_call_that_breaks_fails_only_the_runs_not_yet_made():
    batch = jobs(5, engine=f"{__name__}:streamed_cloth")
    broken = dataclasses.replace(batch[3], hand_pos=batch[3].hand_pos + 20.0)
    out = Runner.serial().run(batch[:3] + [broken] + batch[4:], progress=False)
    assert [o.ok for o in out] == [True, True, True, False, False]
    assert all("the call broke" in o.error for o in out[3:])


def test_an_executor_that_keeps_nothing_hands_each_execution_on():
    import gc
    import weakref

    problem = problem_from_string(SWING_TOML)
    ex = PhysicsExecutor(engine=f"{__name__}:streamed_cloth", runner=Runner.serial(), ensemble=2)
    refs: list = []
    alive_at: list[int] = []

    def heard(n, execution) -> None:
        gc.collect()
        alive_at.append(sum(r() is not None for r in refs))
        refs.append(weakref.ref(execution.cloth))
        assert len(execution.members) == 2

    assert ex.execute_many(problem, [swing()] * 3, on_done=heard, keep=False) == []
    assert alive_at == [0, 0, 0]
    kept = ex.execute_many(problem, [swing()] * 3)
    assert len(kept) == 3 and all(len(e.members) == 2 for e in kept)
