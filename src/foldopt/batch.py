"""Many physics runs at once, in worker processes on a Dask cluster (issue #10).

A :class:`PhysicsJob` holds everything one cloth run needs (grid, hand path, settings, horizon,
sample step, perturbation and seed, the engine's name) and pickles small: the arrays of the hand
path only. :func:`run_batch` runs a list of jobs and returns one :class:`RunOutcome` per job, in
input order, each holding the :class:`~foldopt.physics.PhysicsRun` or the error that ended that
run (type and one-line message); a diverging run does not stop the others.

Where the jobs run:

- ``workers=0``: in this process, one after another (the same per-job function as on a cluster,
  so results are the same bit for bit: the physics is deterministic for given inputs);
- default, or ``workers=N``: a :class:`distributed.LocalCluster` of N worker processes with one
  thread each (default: one per CPU, at most one per job), started and shut down by the call;
- ``scheduler="tcp://host:8786"``: an existing cluster, by its scheduler's address;
- ``client=``: an existing :class:`distributed.Client`, e.g. from :func:`local_cluster`, to reuse
  one cluster across batches (starting worker processes costs seconds).

The workers import foldopt and the engine themselves: on a remote cluster they need the same
foldopt and MuJoCo installed (a mismatch of versions is a :class:`~foldopt.errors.FoldoptWarning`).

What crosses the wire back: a run's cloth, ``K x rows x cols x 3`` doubles (13 MB for 1401
samples of a 20 x 20 cloth). A job can ask for less: ``keep_from_s`` drops the samples before that
time, ``keep_every`` keeps every k-th sample of the rest (the first and the last always kept).
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import math
import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import FoldoptError, FoldoptWarning, PhysicsError
from .physics.settings import ENGINE_NAMES, PhysicsRun, PhysicsSettings
from .util import progress_bar

__all__ = [
    "ENGINES",
    "PhysicsJob",
    "RunOutcome",
    "cluster_for",
    "local_cluster",
    "resolve_engine",
    "run_batch",
    "run_job",
]

#: The built-in engines' names (:data:`foldopt.physics.ENGINES`, the one registry). A job may
#: also name any importable ``"package.module:function"`` of
#: :func:`foldopt.physics.mujoco_engine.simulate_cloth`'s signature.
ENGINES = ENGINE_NAMES

#: How long (s) connecting to a scheduler by address may take.
CONNECT_TIMEOUT_S = 20


def resolve_engine(engine: str) -> Callable[..., PhysicsRun]:
    """The engine function of a name in :data:`ENGINES` or a ``"module:function"`` path.

    Raises:
        PhysicsError: Unknown name, or a module or function that cannot be imported.
    """
    if not isinstance(engine, str) or not engine:
        raise PhysicsError(f"engine must be a name ({', '.join(ENGINES)}), got {engine!r}")
    if engine in ENGINES:
        from .physics import ENGINES as BUILT_IN

        return BUILT_IN[engine]
    module_name, _, func_name = engine.partition(":")
    if not func_name:
        raise PhysicsError(f"unknown physics engine {engine!r} (one of {', '.join(ENGINES)})")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PhysicsError(
            f"physics engine {engine!r}: cannot import {module_name}: {exc}"
        ) from None
    fn = getattr(module, func_name, None)
    if not callable(fn):
        raise PhysicsError(f"physics engine {engine!r}: {module_name} has no {func_name}()")
    return fn


def _number(name: str, value, low: float, strict: bool) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value < low or (strict and value == low):
        raise PhysicsError(
            f"PhysicsJob.{name} must be a finite number {'>' if strict else '>='} {low:g}, "
            f"got {value!r}"
        )
    return float(value)


def _count(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise PhysicsError(f"PhysicsJob.{name} must be an integer >= {low}, got {value!r}")
    return int(value)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields, not jobs
class PhysicsJob:
    """One cloth run: the arguments of an engine's ``simulate_cloth`` and what to send back.

    Attributes:
        rows, cols: Grid size (>= 2 each); row 1 is the grasped edge.
        link_m: Grid spacing (m).
        hand_t: (K,) sample times (s) of the hand path, from 0, increasing.
        hand_pos: (K, 2, 3) positions (m) of the two grasped corners.
        settings: Material and numerics (default :class:`PhysicsSettings`).
        horizon_s: Time (s) simulated after the motion, hands at rest.
        sample_dt_s: Output sample spacing (s).
        perturb_m: RMS displacement (m) of every free joint after the settle (0: none).
        seed: Seed of that perturbation (None: a fresh one, not reproducible).
        engine: A name in :data:`ENGINES` or a ``"module:function"`` path; default the one
            ``settings.engine`` names.
        keep_from_s: Send back only the samples at or after this time (s); 0 keeps all.
        keep_every: Of those, every k-th (the first and the last always).
        label: Free text naming the job in messages (e.g. ``"member 3"``).

    Raises:
        PhysicsError: A malformed field (type, shape, range, NaN, unknown engine name).
    """

    rows: int
    cols: int
    link_m: float
    hand_t: np.ndarray
    hand_pos: np.ndarray
    settings: PhysicsSettings | None = None
    horizon_s: float = 0.0
    sample_dt_s: float = 0.001
    perturb_m: float = 0.0
    seed: int | None = None
    engine: str | None = None
    keep_from_s: float = 0.0
    keep_every: int = 1
    label: str = ""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "rows", _count("rows", self.rows, 2))
        set_(self, "cols", _count("cols", self.cols, 2))
        set_(self, "link_m", _number("link_m", self.link_m, 0.0, True))
        set_(self, "horizon_s", _number("horizon_s", self.horizon_s, 0.0, False))
        set_(self, "sample_dt_s", _number("sample_dt_s", self.sample_dt_s, 0.0, True))
        set_(self, "perturb_m", _number("perturb_m", self.perturb_m, 0.0, False))
        set_(self, "keep_from_s", _number("keep_from_s", self.keep_from_s, 0.0, False))
        set_(self, "keep_every", _count("keep_every", self.keep_every, 1))
        if self.seed is not None:
            set_(self, "seed", _count("seed", self.seed, 0))
        if self.settings is not None and not isinstance(self.settings, PhysicsSettings):
            raise PhysicsError(
                f"PhysicsJob.settings must be a PhysicsSettings, got {type(self.settings).__name__}"
            )
        if self.engine is None:  # the engine the settings name
            set_(self, "engine", (self.settings or PhysicsSettings()).engine)
        if not isinstance(self.engine, str) or (
            self.engine not in ENGINES and ":" not in self.engine
        ):
            raise PhysicsError(
                f"PhysicsJob.engine must be one of {', '.join(ENGINES)} or 'module:function', "
                f"got {self.engine!r}"
            )
        try:
            t = np.array(self.hand_t, dtype=float)
            pos = np.array(self.hand_pos, dtype=float)
        except (TypeError, ValueError):
            raise PhysicsError("PhysicsJob.hand_t and hand_pos must be numeric arrays") from None
        if t.ndim != 1 or t.size < 1 or pos.shape != (t.size, 2, 3):
            raise PhysicsError(
                f"PhysicsJob: hand_t must be (K,) and hand_pos (K, 2, 3), got {t.shape} and "
                f"{pos.shape}"
            )
        if not (np.isfinite(t).all() and np.isfinite(pos).all()):
            raise PhysicsError("PhysicsJob: hand_t or hand_pos contains NaN or inf")
        t.setflags(write=False)
        pos.setflags(write=False)
        set_(self, "hand_t", t)
        set_(self, "hand_pos", pos)

    @property
    def name(self) -> str:
        """The label, or a short description of the job, for messages."""
        return self.label or f"{self.engine} {self.rows}x{self.cols}"


@dataclass(frozen=True, eq=False)
class RunOutcome:
    """What became of one job: its run, or the error that ended it.

    Attributes:
        index: Position of the job in the batch.
        job: The job.
        run: The run (samples reduced as the job asked), None when the run failed.
        error_type: Class name of the error (e.g. ``"PhysicsError"``), None on success.
        error: Its one-line message, None on success.
        expected: The error is a :class:`~foldopt.errors.FoldoptError` (divergence, bad input),
            not a bug or a lost worker.
        wall_time_s: Wall time (s) of the run in its worker, including the engine's model build.
        worker: Where it ran (``"local"``, or the Dask worker's address).
        cpu_time_s: CPU time (s) of its process during the run (``time.process_time``): on a
            busy machine, what the run cost regardless of how long it waited for a core.
    """

    index: int
    job: PhysicsJob = field(repr=False)
    run: PhysicsRun | None = field(repr=False)
    error_type: str | None
    error: str | None
    expected: bool
    wall_time_s: float
    worker: str
    cpu_time_s: float = math.nan

    @property
    def ok(self) -> bool:
        """The run completed."""
        return self.run is not None

    def unwrap(self) -> PhysicsRun:
        """The run.

        Raises:
            PhysicsError: The run failed (its error type and message, and the job's name).
        """
        if self.run is None:
            raise PhysicsError(f"batch run {self.index} ({self.job.name}): {self.describe()}")
        return self.run

    def describe(self) -> str:
        """``"ok"`` or ``"<ErrorType>: <message>"``."""
        return "ok" if self.run is not None else f"{self.error_type}: {self.error}"


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return (text.splitlines() or [type(exc).__name__])[0]


def _reduce(run: PhysicsRun, job: PhysicsJob) -> PhysicsRun:
    """The samples of ``run`` the job asked for (all of them by default)."""
    if job.keep_from_s == 0.0 and job.keep_every == 1:
        return run
    first = int(np.searchsorted(run.t, job.keep_from_s - 1e-9))
    if first >= run.t.size:
        raise PhysicsError(
            f"PhysicsJob.keep_from_s = {job.keep_from_s} s is after the run's end {run.t[-1]} s"
        )
    idx = np.arange(first, run.t.size, job.keep_every)
    if idx[-1] != run.t.size - 1:
        idx = np.append(idx, run.t.size - 1)
    return replace(
        run,
        t=run.t[idx],
        cloth=np.ascontiguousarray(run.cloth[idx]),
        hands=np.ascontiguousarray(run.hands[idx]),
    )


def _engine_call(job: PhysicsJob) -> PhysicsRun:
    fn = resolve_engine(job.engine)
    kwargs = {
        "settings": job.settings,
        "horizon_s": job.horizon_s,
        "sample_dt_s": job.sample_dt_s,
    }
    if job.perturb_m > 0 or job.seed is not None:
        try:
            params = inspect.signature(fn).parameters
        except (TypeError, ValueError):
            params = {"perturb_m": None, "seed": None}
        if "perturb_m" not in params or "seed" not in params:
            raise PhysicsError(f"physics engine {job.engine!r} takes no perturb_m/seed arguments")
        kwargs.update(perturb_m=job.perturb_m, seed=job.seed)
    run = fn(job.rows, job.cols, job.link_m, job.hand_t, job.hand_pos, **kwargs)
    if not isinstance(run, PhysicsRun):
        raise PhysicsError(f"physics engine {job.engine!r} returned {type(run).__name__}")
    return _reduce(run, job)


def run_job(job: PhysicsJob, index: int = 0, worker: str = "local") -> RunOutcome:
    """Run one job here and now; every exception becomes the outcome's error.

    This is the function every worker runs, and the serial path (``workers=0``) too.
    """
    start, cpu = time.perf_counter(), time.process_time()
    try:
        run = _engine_call(job)
    except Exception as exc:  # the run's error, reported with it; the batch goes on
        return RunOutcome(
            index=index,
            job=job,
            run=None,
            error_type=type(exc).__name__,
            error=_one_line(exc),
            expected=isinstance(exc, FoldoptError),
            wall_time_s=time.perf_counter() - start,
            worker=worker,
            cpu_time_s=time.process_time() - cpu,
        )
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return RunOutcome(index, job, run, None, None, True, wall, worker, cpu)


def _run_on_worker(job: PhysicsJob, index: int) -> RunOutcome:
    """The task a Dask worker runs: :func:`run_job`, tagged with the worker's address."""
    try:
        from distributed import get_worker

        where = get_worker().address
    except (ImportError, ValueError):
        where = "dask"
    return run_job(job, index, where)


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
            first = run_batch(jobs, client=client)
            second = run_batch(more_jobs, client=client)  # no new start-up
    """
    import logging

    from distributed import Client, LocalCluster

    n = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise PhysicsError(f"local cluster: workers must be an integer >= 1, got {workers!r}")
    cluster = LocalCluster(
        n_workers=int(n),
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def cluster_for(workers: int | None = None, scheduler: str | None = None):
    """Where a loop's batches go, as a context giving a :class:`distributed.Client` or None:
    the scheduler's cluster; else, ``workers = 0``, None (run in this process); else a new
    local cluster of ``workers`` processes (default one per CPU), shut down on leaving."""
    if scheduler is not None:
        return _connected(scheduler)
    if workers == 0:
        return contextlib.nullcontext(None)
    return local_cluster(workers)


@contextlib.contextmanager
def _connected(scheduler: str) -> Iterator:
    from distributed import Client

    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise PhysicsError(
            f"cannot connect to the Dask scheduler at {scheduler!r}: {_one_line(exc)}"
        ) from None
    try:
        yield client
    finally:
        client.close()


def _check_args(jobs, workers, scheduler, client) -> list[PhysicsJob]:
    if isinstance(jobs, (str, bytes)) or not isinstance(jobs, Sequence):
        raise PhysicsError(f"run_batch: jobs must be a sequence of PhysicsJob, got {type(jobs)}")
    for k, job in enumerate(jobs):
        if not isinstance(job, PhysicsJob):
            raise PhysicsError(f"run_batch: jobs[{k}] is a {type(job).__name__}, not a PhysicsJob")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 0
    ):
        raise PhysicsError(f"run_batch: workers must be an integer >= 0, got {workers!r}")
    if scheduler is not None and client is not None:
        raise PhysicsError("run_batch: give a scheduler address or a client, not both")
    if (scheduler is not None or client is not None) and workers is not None:
        raise PhysicsError(
            "run_batch: workers sets the size of a local cluster; with a "
            "scheduler or a client the cluster has its own workers"
        )
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler):
        raise PhysicsError(f"run_batch: scheduler must be an address string, got {scheduler!r}")
    return list(jobs)


def run_batch(
    jobs: Sequence[PhysicsJob],
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    progress: bool = True,
    on_outcome: Callable[[RunOutcome], None] | None = None,
) -> list[RunOutcome]:
    """Run physics jobs, in parallel on Dask or here one after another; outcomes in input order.

    Args:
        jobs: The runs.
        workers: 0 runs them in this process, one after another; N >= 1 on a new local cluster
            of N worker processes; None (default) on a new local cluster of one worker per CPU
            (at most one per job; a single job runs in this process).
        scheduler: Address of an existing Dask scheduler (``"tcp://host:8786"``).
        client: An existing :class:`distributed.Client` (kept open).
        progress: A tqdm progress bar over the runs (if tqdm is importable).
        on_outcome: Called with each outcome as soon as its run ends (in completion order), e.g.
            to save results as they come; an exception it raises ends the batch.

    Returns:
        One :class:`RunOutcome` per job, ``outcomes[k]`` for ``jobs[k]``; a run that failed holds
        its error, and the others are complete.

    Raises:
        PhysicsError: Bad arguments, or no connection to the scheduler.
    """
    jobs = _check_args(jobs, workers, scheduler, client)
    if not jobs:
        return []
    if client is None and scheduler is None:
        n = workers if workers is not None else min(len(jobs), os.cpu_count() or 1)
        if n == 0 or (workers is None and n == 1):
            return _run_serial(jobs, progress, on_outcome)
        with local_cluster(n) as local:
            return _run_on(local, jobs, progress, on_outcome)
    if client is not None:
        return _run_on(client, jobs, progress, on_outcome)
    with _connected(scheduler) as remote:
        return _run_on(remote, jobs, progress, on_outcome)


def _run_serial(jobs: list[PhysicsJob], progress: bool, on_outcome=None) -> list[RunOutcome]:
    out = []
    with progress_bar(len(jobs), "physics runs", progress) as bar:
        for k, job in enumerate(jobs):
            out.append(run_job(job, k))
            if on_outcome is not None:
                on_outcome(out[-1])
            if bar is not None:
                bar.update(1)
    return out


def _run_on(client, jobs: list[PhysicsJob], progress: bool, on_outcome=None) -> list[RunOutcome]:
    """Submit every job to ``client``'s cluster and collect the outcomes as they complete."""
    from distributed import as_completed

    _check_versions(client)
    batch = uuid.uuid4().hex[:8]
    futures = [
        client.submit(_run_on_worker, job, k, key=f"foldopt-physics-{batch}-{k}", pure=False)
        for k, job in enumerate(jobs)
    ]
    where = {f.key: k for k, f in enumerate(futures)}
    out: list[RunOutcome | None] = [None] * len(jobs)
    try:
        with progress_bar(len(jobs), "physics runs", progress) as bar:
            for fut in as_completed(futures):
                k = where[fut.key]
                if fut.status == "finished":
                    out[k] = replace(fut.result(), job=jobs[k])
                else:  # the task itself never raises: a lost worker, or a result that cannot travel
                    try:
                        exc = fut.exception()
                    except Exception as lost:  # noqa: BLE001 - e.g. cancelled
                        exc = lost
                    out[k] = RunOutcome(
                        k,
                        jobs[k],
                        None,
                        type(exc).__name__,
                        _one_line(exc),
                        False,
                        math.nan,
                        "dask",
                    )
                fut.release()
                if on_outcome is not None:
                    on_outcome(out[k])
                if bar is not None:
                    bar.update(1)
    finally:
        for fut in futures:
            fut.release()
    return out  # type: ignore[return-value]
