"""Where physics runs go: :class:`Runner`, serial, on local worker processes, or on a Dask
cluster.

Every physics run of foldopt (verify, ensembles, refine, the fold search, fit-physics) is a
:class:`~foldopt.execution.jobs.PhysicsJob` that a :class:`Runner` runs: :meth:`Runner.run`
takes a list of jobs and returns one :class:`~foldopt.execution.jobs.RunOutcome` per job, in
input order (or, with ``keep=False``, hands each to a callback as it comes and holds none); a
diverging run does not stop the others.

Where the jobs run:

- ``Runner(workers=0)`` (:meth:`Runner.serial`): in this process, one after another (the same
  per-job function as on a cluster, so results are the same bit for bit);
- ``Runner()`` (default) or ``Runner(workers=N)``: a :class:`distributed.LocalCluster` of N
  worker processes with one thread each (default: one per CPU, at most one per job; a single
  job runs in this process), started and shut down by each call;
- ``Runner(scheduler="tcp://host:8786")``: an existing cluster, by its scheduler's address;
- ``Runner(client=...)``: an existing :class:`distributed.Client`.

A loop that runs batch after batch opens the runner once (``with runner.open() as here:``),
which starts the local cluster or connects to the scheduler for the length of the block:
starting worker processes costs seconds.

The workers import foldopt and the engine themselves: on a remote cluster they need the same
foldopt and MuJoCo installed (a mismatch of versions is a :class:`~foldopt.errors.FoldoptWarning`).
"""

from __future__ import annotations

import contextlib
import math
import os
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import FoldoptWarning, PhysicsError
from ..util import is_count, progress_bar
from .jobs import (
    PhysicsJob,
    RunOutcome,
    batched_groups,
    each_outcome,
    one_line,
    run_job,
    run_jobs,
)

__all__ = ["CONNECT_TIMEOUT_S", "Runner", "local_cluster"]

#: How long (s) connecting to a scheduler by address may take.
CONNECT_TIMEOUT_S = 20


@dataclass(frozen=True)
class Runner:
    """Where physics jobs run (see the module docstring).

    Attributes:
        workers: 0: in this process; N >= 1: a new local cluster of N processes per call (or
            per :meth:`open`); None: one process per CPU (at most one per job; a single job
            here).
        scheduler: Address of an existing Dask scheduler (``"tcp://host:8786"``).
        client: An existing :class:`distributed.Client` (kept open).

    Raises:
        PhysicsError: A bad worker count or address, or more than one place given.
    """

    workers: int | None = None
    scheduler: str | None = None
    client: Any = None

    def __post_init__(self) -> None:
        if self.workers is not None and not is_count(self.workers, 0):
            raise PhysicsError(f"Runner: workers must be an integer >= 0, got {self.workers!r}")
        if self.scheduler is not None and self.client is not None:
            raise PhysicsError("Runner: give a scheduler address or a client, not both")
        if (self.scheduler is not None or self.client is not None) and self.workers is not None:
            raise PhysicsError(
                "Runner: workers sets the size of a local cluster; with a "
                "scheduler or a client the cluster has its own workers"
            )
        if self.scheduler is not None and (
            not isinstance(self.scheduler, str) or not self.scheduler
        ):
            raise PhysicsError(
                f"Runner: scheduler must be an address string, got {self.scheduler!r}"
            )

    @classmethod
    def serial(cls) -> Runner:
        """Every job in this process, one after another."""
        return cls(workers=0)

    @property
    def is_default(self) -> bool:
        """No place named: local processes, one per CPU."""
        return self.workers is None and self.scheduler is None and self.client is None

    @contextlib.contextmanager
    def open(self) -> Iterator[Runner]:
        """This runner for a block of many batches: a local cluster started once (one process
        per CPU unless ``workers`` says), a scheduler connected once; serial and client runners
        as they are."""
        if self.client is not None or self.workers == 0:
            yield self
        elif self.scheduler is not None:
            with _connected(self.scheduler) as client:
                yield Runner(client=client)
        else:
            with local_cluster(self.workers) as client:
                yield Runner(client=client)

    def run(
        self,
        jobs: Sequence[PhysicsJob],
        progress: bool = True,
        on_outcome: Callable[[RunOutcome], None] | None = None,
        keep: bool = True,
    ) -> list[RunOutcome]:
        """Run physics jobs; outcomes in input order.

        Args:
            jobs: The runs.
            progress: A tqdm progress bar over the runs (a single job run here: the engine's
                bar over simulated time).
            on_outcome: Called with each outcome as soon as its run ends (in completion order),
                e.g. to save results as they come; an exception it raises ends the batch.
            keep: False: the outcomes go to ``on_outcome`` only and none is held here (in this
                process a batched engine's runs then come one by one as they are made), so
                that a caller that keeps less than the runs (their figures) never holds the
                batch's; the return is then empty.

        Returns:
            One :class:`RunOutcome` per job, ``outcomes[k]`` for ``jobs[k]``; a run that failed
            holds its error, and the others are complete. Empty with ``keep=False``.

        Raises:
            PhysicsError: Not a sequence of jobs, no connection to the scheduler, or
                ``keep=False`` without ``on_outcome``.
        """
        if not keep and on_outcome is None:
            raise PhysicsError("Runner.run: keep=False needs on_outcome (nothing would remain)")
        jobs = _checked(jobs)
        if not jobs:
            return []
        if self.client is not None:
            return _run_on(self.client, jobs, progress, on_outcome, keep)
        if self.scheduler is not None:
            with _connected(self.scheduler) as remote:
                return _run_on(remote, jobs, progress, on_outcome, keep)
        n = self.workers if self.workers is not None else min(len(jobs), os.cpu_count() or 1)
        if n == 0 or (self.workers is None and n == 1):
            return _run_serial(jobs, progress, on_outcome, keep)
        with local_cluster(n) as local:
            return _run_on(local, jobs, progress, on_outcome, keep)


def _checked(jobs) -> list[PhysicsJob]:
    if isinstance(jobs, (str, bytes)) or not isinstance(jobs, Sequence):
        raise PhysicsError(f"Runner.run: jobs must be a sequence of PhysicsJob, got {type(jobs)}")
    for k, job in enumerate(jobs):
        if not isinstance(job, PhysicsJob):
            raise PhysicsError(f"Runner.run: jobs[{k}] is a {type(job).__name__}, not a PhysicsJob")
    return list(jobs)


#: Most members of a batched engine in one task (a bigger batch is split: its memory).
BATCH_MAX = 256


def _run_on_worker(jobs: list[PhysicsJob], indices: list[int]) -> list[RunOutcome]:
    """The task a Dask worker runs: :func:`run_jobs`, tagged with the worker's address."""
    try:
        from distributed import get_worker

        where = get_worker().address
    except (ImportError, ValueError):
        where = "dask"
    return run_jobs(jobs, indices, where)


def tasks(jobs: Sequence[PhysicsJob], workers: int) -> list[list[int]]:
    """The jobs' indices as tasks: a job alone, or, for a batched engine, its jobs in one task
    per worker (at most :data:`BATCH_MAX` each), in input order."""
    alone, groups = batched_groups(jobs)
    out = [[n] for n in alone]
    for _, members in groups.values():
        count = max(1, min(workers, len(members)), math.ceil(len(members) / BATCH_MAX))
        out += [part.tolist() for part in np.array_split(np.asarray(members), count)]
    return sorted(out)


def _check_versions(client) -> None:
    """Warn when a worker runs another foldopt or MuJoCo than this process."""
    here = _versions()
    try:
        there = client.run(_versions)
    except Exception:  # noqa: BLE001 - a check only; the runs themselves will report
        return
    bad = {w: v for w, v in there.items() if v != here}
    if bad:
        worker, versions = next(iter(bad.items()))
        warnings.warn(
            f"Dask worker {worker} runs {versions}, this process {here}: results may differ",
            FoldoptWarning,
            stacklevel=3,
        )


def _versions() -> dict:
    import foldopt

    try:
        import mujoco

        mj = mujoco.__version__
    except ImportError:
        mj = None
    return {"foldopt": foldopt.__version__, "mujoco": mj}


@contextlib.contextmanager
def local_cluster(workers: int | None = None) -> Iterator:
    """A :class:`distributed.Client` on a new local cluster, shut down on leaving the block.

    Args:
        workers: Worker processes (one thread each); default one per CPU.

    Example::

        with local_cluster(2) as client:
            here = Runner(client=client)
            first = here.run(jobs)
            second = here.run(more_jobs)  # no new start-up

    (``Runner(workers=2).open()`` does the same.)
    """
    import logging

    from distributed import Client, LocalCluster

    n = (os.cpu_count() or 1) if workers is None else workers
    if not is_count(n, 1):
        raise PhysicsError(f"local cluster: workers must be an integer >= 1, got {workers!r}")
    cluster = LocalCluster(
        n_workers=int(n),
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,  # no dashboard unless asked for
        scheduler_kwargs={"dashboard_address": ":0"},  # its health server on a free port
        silence_logs=logging.ERROR,
    )
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


@contextlib.contextmanager
def _connected(scheduler: str) -> Iterator:
    from distributed import Client

    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise PhysicsError(
            f"cannot connect to the Dask scheduler at {scheduler!r}: {one_line(exc)}"
        ) from None
    try:
        yield client
    finally:
        client.close()


def _run_serial(
    jobs: list[PhysicsJob], progress: bool, on_outcome=None, keep: bool = True
) -> list[RunOutcome]:
    if len(jobs) == 1:  # one run: the engine's bar over simulated time says more
        out = [run_job(jobs[0], 0, progress=progress)]
        if on_outcome is not None:
            on_outcome(out[0])
        return out if keep else []
    done: list[RunOutcome | None] = [None] * len(jobs) if keep else []
    with progress_bar(len(jobs), "physics runs", progress) as bar:
        for task in tasks(jobs, 1):
            outcomes = each_outcome([jobs[k] for k in task], task)
            with contextlib.closing(outcomes):  # an error here stops the engine at once
                for outcome in outcomes:
                    if keep:
                        done[outcome.index] = outcome
                    if on_outcome is not None:
                        on_outcome(outcome)
                    del outcome  # not held while the next run comes
                    if bar is not None:
                        bar.update(1)
    return done  # type: ignore[return-value]


def _run_on(
    client, jobs: list[PhysicsJob], progress: bool, on_outcome=None, keep: bool = True
) -> list[RunOutcome]:
    """Submit every job to ``client``'s cluster and collect the outcomes as they complete."""
    from distributed import as_completed

    _check_versions(client)
    batch = uuid.uuid4().hex[:8]
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    parts = tasks(jobs, workers)
    futures = [
        client.submit(
            _run_on_worker,
            [jobs[k] for k in part],
            part,
            key=f"foldopt-physics-{batch}-{part[0]}",
            pure=False,
        )
        for part in parts
    ]
    where = {f.key: part for f, part in zip(futures, parts, strict=True)}
    out: list[RunOutcome | None] = [None] * len(jobs) if keep else []
    try:
        with progress_bar(len(jobs), "physics runs", progress) as bar:
            for fut in as_completed(futures):
                for outcome in _task_outcomes(fut, where[fut.key], jobs):
                    if keep:
                        out[outcome.index] = outcome
                    if on_outcome is not None:
                        on_outcome(outcome)
                    if bar is not None:
                        bar.update(1)
                fut.release()
    finally:
        for fut in futures:
            fut.release()
    return out  # type: ignore[return-value]


def _task_outcomes(fut, part: list[int], jobs: list[PhysicsJob]) -> list[RunOutcome]:
    """A finished task's outcomes (their jobs restored: a job travels once, not twice), or,
    for a task that failed as a whole (a lost worker, a result that cannot travel), its error
    as each of its runs' outcome."""
    if fut.status == "finished":
        return [replace(o, job=jobs[o.index]) for o in fut.result()]
    try:
        exc = fut.exception()
    except Exception as lost:  # noqa: BLE001 - e.g. cancelled
        exc = lost
    return [
        RunOutcome(k, jobs[k], None, type(exc).__name__, one_line(exc), False, math.nan, "dask")
        for k in part
    ]
