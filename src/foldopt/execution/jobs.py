"""One physics run as data: a :class:`PhysicsJob` in, a :class:`RunOutcome` out.

A job holds everything one cloth run needs (grid, hand path, settings, horizon, sample step,
perturbation and seed, the engine's name) and pickles small: the arrays of the hand path only.
:func:`run_job` runs one job in this process and turns any exception into the outcome's error
(type and one-line message): a diverging run is that run's error, never the batch's. It is the
function every worker runs, and the serial path too, so results are the same bit for bit
wherever a job runs (the physics is deterministic for given inputs).

An engine may also advance many runs at once: its function then carries a ``batched``
attribute, a function of a list of members (each a dict of the engine function's keyword
arguments: ``rows``, ``cols``, ``link_m``, ``hand_t``, ``hand_pos``, ``settings``,
``horizon_s``, ``sample_dt_s``, ``perturb_m``, ``seed``) that returns one entry per member, its
:class:`~foldopt.physics.settings.PhysicsRun` or the exception that ended that member alone
(and, optionally, an ``each`` attribute: the same entries one by one as ``(n, entry)``, as
they are made, each run's ``wall_time_s`` its share of the engine's time). :func:`run_jobs`
gives such an engine all of its jobs in one call; :func:`each_outcome` hands the outcomes on
as they come.

What crosses the wire back: a run's cloth, ``K x rows x cols x 3`` doubles (13 MB for 1401
samples of a 20 x 20 cloth; half that in float32 from the batch engine at that precision). A job
can ask for less: ``keep_from_s`` drops the samples before that time, ``keep_every`` keeps every
k-th sample of the rest (the first and the last always kept).
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import FoldoptError, PhysicsError, one_line
from ..physics.engines import ENGINE_NAMES, is_engine_name, resolve_engine
from ..physics.run import each_once, kept_samples
from ..physics.settings import PhysicsRun, PhysicsSettings
from ..util import is_count

__all__ = [
    "DEFAULT_PERTURB_M",
    "PhysicsJob",
    "RunOutcome",
    "batched_form",
    "batched_groups",
    "each_outcome",
    "one_line",
    "run_job",
    "run_jobs",
]

#: Default RMS perturbation (m) of a settled state, for ensembles and re-runs: a thousandth of
#: a millimetre, far below any cloth's manufacturing or hanging tolerance, so that every
#: perturbed run is an equally valid "same" experiment, yet far above round-off (1e-16 m), so
#: that the runs' spread is the motion's sensitivity, not the arithmetic's.
DEFAULT_PERTURB_M = 1e-6


def _number(name: str, value, low: float, strict: bool) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value < low or (strict and value == low):
        raise PhysicsError(
            f"PhysicsJob.{name} must be a finite number {'>' if strict else '>='} {low:g}, "
            f"got {value!r}"
        )
    return float(value)


def _count(name: str, value, low: int) -> int:
    if not is_count(value, low):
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
        engine: A name in :data:`~foldopt.physics.engines.ENGINES` or a ``"module:function"``
            path; default the one ``settings.engine`` names.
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
        if not is_engine_name(self.engine):
            raise PhysicsError(
                f"PhysicsJob.engine must be one of {', '.join(ENGINE_NAMES)} or 'module:function', "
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


def _reduce(run: PhysicsRun, job: PhysicsJob) -> PhysicsRun:
    """The samples of ``run`` the job asked for (all of them by default)."""
    if job.keep_from_s == 0.0 and job.keep_every == 1:
        return run
    try:
        idx = kept_samples(run.t, job.keep_from_s, job.keep_every)
    except PhysicsError as exc:
        raise PhysicsError(f"PhysicsJob.{exc}") from None
    return replace(
        run,
        t=run.t[idx],
        cloth=np.ascontiguousarray(run.cloth[idx]),
        hands=np.ascontiguousarray(run.hands[idx]),
    )


def _parameters(fn) -> set[str]:
    try:
        return set(inspect.signature(fn).parameters)
    except (TypeError, ValueError):  # a builtin without a signature: assume it takes them all
        return {"perturb_m", "seed", "progress"}


def _engine_call(job: PhysicsJob, progress: bool) -> PhysicsRun:
    fn = resolve_engine(str(job.engine))  # set from the settings when not given
    kwargs = {
        "settings": job.settings,
        "horizon_s": job.horizon_s,
        "sample_dt_s": job.sample_dt_s,
    }
    takes = _parameters(fn)
    if job.perturb_m > 0 or job.seed is not None:
        if "perturb_m" not in takes or "seed" not in takes:
            raise PhysicsError(f"physics engine {job.engine!r} takes no perturb_m/seed arguments")
        kwargs.update(perturb_m=job.perturb_m, seed=job.seed)
    if progress and "progress" in takes:
        kwargs["progress"] = True
    run = fn(job.rows, job.cols, job.link_m, job.hand_t, job.hand_pos, **kwargs)
    if not isinstance(run, PhysicsRun):
        raise PhysicsError(f"physics engine {job.engine!r} returned {type(run).__name__}")
    return _reduce(run, job)


def run_job(
    job: PhysicsJob, index: int = 0, worker: str = "local", progress: bool = False
) -> RunOutcome:
    """Run one job here and now; every exception becomes the outcome's error.

    This is the function every worker runs, and the serial path too. ``progress``: the
    engine's own bar over simulated time (where the engine has one).
    """
    start, cpu = time.perf_counter(), time.process_time()
    try:
        run = _engine_call(job, progress)
    except Exception as exc:  # the run's error, reported with it; the batch goes on
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        return _failed(job, index, worker, exc, wall, cpu)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return RunOutcome(index, job, run, None, None, True, wall, worker, cpu)


def batched_form(engine: str):
    """The engine's function of a list of members, or None if it runs one job at a time.

    Raises:
        PhysicsError: An unknown engine.
    """
    return getattr(resolve_engine(engine), "batched", None)


def _member(job: PhysicsJob, keeps: bool = False) -> dict:
    """The engine's keyword arguments for one job (with ``keeps``, the samples to send back:
    ``keep_from_s``, ``keep_every``)."""
    kept = {"keep_from_s": job.keep_from_s, "keep_every": job.keep_every} if keeps else {}
    return kept | {
        "rows": job.rows,
        "cols": job.cols,
        "link_m": job.link_m,
        "hand_t": job.hand_t,
        "hand_pos": job.hand_pos,
        "settings": job.settings,
        "horizon_s": job.horizon_s,
        "sample_dt_s": job.sample_dt_s,
        "perturb_m": job.perturb_m,
        "seed": job.seed,
    }


def _failed(job, index, worker, exc: BaseException, wall: float, cpu: float) -> RunOutcome:
    return RunOutcome(
        index=index,
        job=job,
        run=None,
        error_type=type(exc).__name__,
        error=one_line(exc),
        expected=isinstance(exc, FoldoptError),
        wall_time_s=wall,
        worker=worker,
        cpu_time_s=cpu,
    )


def _run_together(batched, jobs, indices, worker: str) -> Iterator[RunOutcome]:
    """Jobs of one batched engine in one call, each outcome as it comes. An engine whose
    batched form says ``keeps_samples`` is given each job's samples to keep and makes each run
    with only those (a batch then never holds its full runs); the others' runs are reduced
    here. A form with ``each`` (entries one by one, as made) is read as it goes, so that a
    caller that keeps less than the runs never holds the batch's; a member's time is then its
    run's own ``wall_time_s`` (the engine's share of its time) and its CPU time the process's
    while it was awaited (not while the caller had it); else its share of the call."""
    start, cpu = time.perf_counter(), time.process_time()
    keeps = bool(getattr(batched, "keeps_samples", False))
    members = [_member(job, keeps) for job in jobs]
    each = getattr(batched, "each", None)
    entries: Iterator[tuple[int, object]]
    try:
        if each is None:
            listed = list(batched(members))
            if len(listed) != len(jobs):
                raise PhysicsError(f"batched engine returned {len(listed)} runs for {len(jobs)}")
            entries = iter(enumerate(listed))
        else:
            entries = each_once(each(members), range(len(jobs)), "batched engine")
    except Exception as exc:  # the call's error is every member's; the batch goes on
        entries = iter([(n, exc) for n in range(len(jobs))])
    wall_share = (time.perf_counter() - start) / len(jobs)
    cpu_share = (time.process_time() - cpu) / len(jobs)
    resumed, resumed_cpu = time.perf_counter(), time.process_time()
    try:
        for n, entry in entries:
            if each is None:
                wall, cpu_time = wall_share, cpu_share
            else:  # the engine's share of its own time; the waiting here, not the caller's
                waited = time.perf_counter() - resumed
                wall = entry.wall_time_s if isinstance(entry, PhysicsRun) else waited
                cpu_time = time.process_time() - resumed_cpu
            yield _outcome(jobs[n], indices[n], entry, keeps, worker, wall, cpu_time)
            resumed, resumed_cpu = time.perf_counter(), time.process_time()
    finally:  # closed by the caller (or an error): the engine's streams stop now
        close = getattr(entries, "close", None)
        if close is not None:
            close()


def _outcome(job, index, entry, keeps: bool, worker: str, wall: float, cpu: float) -> RunOutcome:
    """A batched engine's entry for ``job`` as its outcome (a function of its own, so that the
    caller's frame holds no reduced copy's source beyond the entry it is on)."""
    try:
        if isinstance(entry, BaseException):
            raise entry
        if not isinstance(entry, PhysicsRun):
            raise PhysicsError(f"physics engine {job.engine!r} returned {type(entry).__name__}")
        run = entry if keeps else _reduce(entry, job)  # a keeping engine kept its samples
        return RunOutcome(index, job, run, None, None, True, wall, worker, cpu)
    except Exception as exc:  # this member's error
        return _failed(job, index, worker, exc, wall, cpu)


def batched_groups(jobs: Sequence[PhysicsJob]) -> tuple[list[int], dict[str, tuple]]:
    """Which jobs run alone and which together: the positions of those run one by one, and per
    batched engine ``(its batched form, the positions of its jobs)``, in input order. A job of
    an unknown engine runs alone (:func:`run_job` reports the engine as its error)."""
    alone: list[int] = []
    groups: dict[str, tuple] = {}
    for n, job in enumerate(jobs):
        try:
            batched = batched_form(str(job.engine))
        except PhysicsError:
            batched = None
        if batched is None:
            alone.append(n)
        else:
            groups.setdefault(str(job.engine), (batched, []))[1].append(n)
    return alone, groups


def run_jobs(
    jobs: Sequence[PhysicsJob], indices: Sequence[int], worker: str = "local"
) -> list[RunOutcome]:
    """Run jobs here and now, in input order: those of a batched engine together, one call per
    engine, the others one by one (:func:`run_job`); every exception becomes its run's error."""
    out = {outcome.index: outcome for outcome in each_outcome(jobs, indices, worker)}
    return [out[k] for k in indices]


def each_outcome(
    jobs: Sequence[PhysicsJob], indices: Sequence[int], worker: str = "local"
) -> Generator[RunOutcome, None, None]:
    """:func:`run_jobs`' outcomes one by one, as each run ends (those run alone first, then
    each batched engine's as its call makes them), ``outcome.index`` from ``indices``: the
    form of a caller that keeps less than the runs."""
    alone, groups = batched_groups(jobs)
    for n in alone:
        yield run_job(jobs[n], indices[n], worker)
    for batched, members in groups.values():
        yield from _run_together(
            batched, [jobs[n] for n in members], [indices[n] for n in members], worker
        )
