"""Executors: who carries out a trajectory (the physics, the model, a recorded trial).

The loops that learn from what a trajectory actually did (refine, issue #11; the fold search,
issue #12) call one interface, :class:`Executor`, so that a real robot's data can stand where
the simulator is:

- ``execute(problem, trajectory) -> Execution``: the cloth over the motion and the fold horizon;
- ``execute_many(problem, trajectories, on_done=None) -> list[Execution | FoldoptError]``: many
  at once, in input order; a trajectory that fails is its entry's error, the others complete;
  ``problem`` may be one per trajectory (perturbed cloths), and ``on_done(n, entry)`` hears of
  each trajectory as soon as it is done (a search saves it then).

Implementations:

- :class:`PhysicsExecutor`: an engine of :mod:`foldopt.physics` (MuJoCo by default), with the
  problem's ``[physics]`` settings and overrides; ``execute_many`` runs on Dask through
  :func:`foldopt.batch.run_batch`; ``ensemble=N`` runs N perturbed copies of each trajectory.
- :class:`ModelExecutor`: the algebraic model itself (:func:`foldopt.simulate`, motion and fold
  phase) with some of its parameters changed (lambda, kappa...): a cheap stand-in for a reality
  that differs from the plan's model, for tests of the loops.
- :class:`RecordedExecutor`: recorded trials in the marker format
  (:func:`foldopt.identify.read_markers`), each checked against the trajectory it is claimed to
  execute: its measured hands must follow that trajectory's grasp points within
  ``tolerance_m`` (default :data:`HAND_TOLERANCE_M`, 2 mm).

Time base of an :class:`Execution`: t = 0 is the start of the motion, ``t[stop_index]`` the
stop (the trajectory's last sample), the fold phase after it.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from .batch import PhysicsJob, run_batch
from .errors import DataError, FoldoptError, PhysicsError, ProblemError
from .physics.settings import PhysicsRun, PhysicsSettings

if TYPE_CHECKING:
    from .fold import FoldResult
    from .problem import Problem
    from .trajectory import Trajectory

__all__ = [
    "HAND_TOLERANCE_M",
    "Execution",
    "Executor",
    "ModelExecutor",
    "PhysicsExecutor",
    "RecordedExecutor",
    "physics_job",
]

#: Largest deviation (m) of a recorded trial's hands from the claimed trajectory's grasp points:
#: a tracking error of a few tenths of a mm plus marker noise of a good motion-capture system
#: (~0.5 mm), well below the 2 cm links of the paper's cloth.
HAND_TOLERANCE_M = 2e-3


@dataclass(frozen=True, eq=False)  # holds arrays
class Execution:
    """What a trajectory did to the cloth, over the motion and the fold horizon.

    Attributes:
        t: (K,) times (s), 0 at the start of the motion.
        cloth: (K, rows, cols, 3) joint positions (m); NaN where a recording has no marker.
        hands: (K, 2, 3) grasp points (m), commanded (physics, model) or measured (recorded).
        stop_index: Index of the stop, the motion's last sample.
        source: Where it came from (``"physics"``, ``"model"``, the recording's path).
        engine: The engine (``"mujoco"``...), ``"model"`` or ``"recorded"``.
        wall_time_s: Wall time (s) it took (0 for a recording).
        members: For an ensemble, every member (this one is ``members[0]``); else empty.
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    stop_index: int
    source: str
    engine: str
    wall_time_s: float
    members: tuple[Execution, ...] = field(default=(), repr=False)

    @property
    def stop_time_s(self) -> float:
        """T (s)."""
        return float(self.t[self.stop_index])

    def fold(self, capture_radius_m: float) -> FoldResult:
        """The grasp timing (:func:`foldopt.fold.grasp_timing`) over the samples from the stop.

        Raises:
            DataError: The free edge (row m) has a missing marker after the stop.
        """
        from .fold import grasp_timing

        k = self.stop_index
        if not np.isfinite(self.cloth[k:, -1]).all():
            raise DataError(f"{self.source}: the free edge has missing samples after the stop")
        return grasp_timing(self.t[k:], self.cloth[k:], self.hands[k:], capture_radius_m)


@runtime_checkable
class Executor(Protocol):
    """Carries out trajectories: the physics, the model, or a recorded trial."""

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """The cloth over ``trajectory`` and the fold horizon; raises a FoldoptError on failure."""
        ...

    def execute_many(
        self,
        problem: Problem | Sequence[Problem],
        trajectories: Sequence[Trajectory],
        on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
    ) -> list[Execution | FoldoptError]:
        """One entry per trajectory, in order: its execution, or the error that ended it.

        ``problem`` is one problem for all, or one per trajectory (e.g. perturbed cloths);
        ``on_done(n, entry)`` is called as soon as trajectory ``n`` is done.
        """
        ...


def problems_for(
    problem: Problem | Sequence[Problem], trajectories: Sequence[Trajectory]
) -> list[Problem]:
    """One problem per trajectory: ``problem`` repeated, or the sequence given (checked).

    Raises:
        ProblemError: A sequence of problems whose length is not the number of trajectories.
    """
    if isinstance(problem, Sequence):
        if len(problem) != len(trajectories):
            raise ProblemError(
                f"execute_many: {len(problem)} problems for {len(trajectories)} trajectories"
            )
        return list(problem)
    return [problem] * len(trajectories)


def _hands(problem: Problem, trajectory: Trajectory) -> np.ndarray:
    """Grasp points (K, 2, 3) (m) of a trajectory; limit warnings are the planner's business."""
    from .simulate import grasp_trajectory

    return grasp_trajectory(problem, trajectory, warn_limits=False)


def physics_sample_step(problem: Problem, trajectory: Trajectory) -> float:
    """The sample step (s) a physics run of ``trajectory`` on the problem's cloth uses, after
    the checks every physics run needs.

    Raises:
        PhysicsError: The hand spacing is not the cloth's width (the physics cloth is held by
            the two corners of its grasped edge), or the trajectory is not uniformly sampled.
    """
    cloth = problem.cloth
    width = (cloth.cols - 1) * cloth.link_m
    if abs(problem.robot.hand_spacing_m - width) > 1e-9:
        raise PhysicsError(
            f"{problem.source}: physics holds the cloth by its two corners: hand spacing "
            f"{problem.robot.hand_spacing_m:.4f} m must equal the width {width:.4f} m"
        )
    t = np.asarray(trajectory.t, float)
    dt = float(np.median(np.diff(t)))
    if np.abs(t - dt * np.arange(t.size)).max() > 1e-9:
        raise PhysicsError(
            f"{problem.source}: physics needs a uniformly sampled trajectory (steps from "
            f"{np.diff(t).min() * 1e3:.3f} to {np.diff(t).max() * 1e3:.3f} ms); resample it"
        )
    return dt


def physics_job(
    problem: Problem,
    trajectory: Trajectory,
    settings: PhysicsSettings | None = None,
    horizon_s: float | None = None,
    **job,
) -> PhysicsJob:
    """The physics run of a trajectory on a problem's cloth, as :func:`foldopt.verify.verify`
    runs it: the grasp points as the corners' path, samples at the trajectory's step.

    Args:
        problem: Cloth grid, robot, ``[fold] horizon``, ``[physics]`` section.
        trajectory: A uniformly sampled joint trajectory.
        settings: Physics settings (default the problem's ``[physics]``, ``problem.physics``).
        horizon_s: Time (s) after the stop (default ``[fold] horizon``).
        **job: Further :class:`~foldopt.batch.PhysicsJob` fields (perturb_m, seed, engine,
            keep_from_s, keep_every, label).

    Raises:
        PhysicsError: The hand spacing is not the cloth's width, or the trajectory is not
            uniformly sampled.
    """
    cloth = problem.cloth
    t = np.asarray(trajectory.t, float)
    dt = physics_sample_step(problem, trajectory)
    return PhysicsJob(
        rows=cloth.rows,
        cols=cloth.cols,
        link_m=cloth.link_m,
        hand_t=t,
        hand_pos=_hands(problem, trajectory),
        settings=problem.physics if settings is None else settings,
        horizon_s=problem.fold.horizon_s if horizon_s is None else horizon_s,
        sample_dt_s=dt,
        **job,
    )


def _from_run(run: PhysicsRun, stop_index: int) -> Execution:
    return Execution(
        t=run.t,
        cloth=run.cloth,
        hands=run.hands,
        stop_index=stop_index,
        source="physics",
        engine=run.engine,
        wall_time_s=run.wall_time_s,
    )


def execute_each(
    executor,
    problem: Problem | Sequence[Problem],
    trajectories: Sequence[Trajectory],
    on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
) -> list[Execution | FoldoptError]:
    """``executor.execute`` on each trajectory in turn; a FoldoptError in its entry's place."""
    out: list[Execution | FoldoptError] = []
    for n, (prob, traj) in enumerate(
        zip(problems_for(problem, trajectories), trajectories, strict=True)
    ):
        try:
            out.append(executor.execute(prob, traj))
        except FoldoptError as exc:
            out.append(exc)
        if on_done is not None:
            on_done(n, out[-1])
    return out


class PhysicsExecutor:
    """Trajectories carried out by a cloth physics engine.

    Args:
        settings: Overrides of the problem's ``[physics]`` settings, by
            :class:`~foldopt.physics.PhysicsSettings` field name (e.g. ``{"air": False}``).
        engine: A name in :data:`foldopt.batch.ENGINES` or a ``"module:function"``; default
            the one the problem's ``[physics] engine`` names.
        workers, scheduler, client: Where the runs go (:func:`foldopt.batch.run_batch`); with
            none given, a single run goes in this process, more on a new local cluster. A
            loop that calls it again and again should pass ``client=`` (from
            :func:`foldopt.batch.local_cluster`): a new local cluster costs seconds per call.
        ensemble: Runs per trajectory (>= 1); with more than 1, member k is perturbed after the
            settle by ``perturb_m`` with seed ``seed + k``, and the execution is member 0 with
            every member in ``members``.
        perturb_m: RMS perturbation (m) of the settled state of each ensemble member.
        seed: First seed of the ensemble members.
        horizon_s: Time (s) after the stop (default the problem's ``[fold] horizon``).
        progress: A progress bar over the runs.

    Raises:
        PhysicsError: An unknown settings field, or a bad ensemble size.
    """

    def __init__(
        self,
        settings: Mapping | None = None,
        engine: str | None = None,
        workers: int | None = None,
        scheduler: str | None = None,
        client=None,
        ensemble: int = 1,
        perturb_m: float = 1e-6,
        seed: int = 0,
        horizon_s: float | None = None,
        progress: bool = False,
    ) -> None:
        names = {f.name for f in fields(PhysicsSettings)}
        self.overrides = dict(settings or {})
        unknown = sorted(set(self.overrides) - names)
        if unknown:
            raise PhysicsError(f"PhysicsExecutor: unknown physics setting(s) {', '.join(unknown)}")
        if isinstance(ensemble, bool) or not isinstance(ensemble, int) or ensemble < 1:
            raise PhysicsError(
                f"PhysicsExecutor: ensemble must be an integer >= 1, got {ensemble!r}"
            )
        self.engine, self.ensemble, self.perturb_m, self.seed = engine, ensemble, perturb_m, seed
        self.where = {"workers": workers, "scheduler": scheduler, "client": client}
        self.horizon_s, self.progress = horizon_s, progress

    def settings_for(self, problem: Problem) -> PhysicsSettings:
        """The problem's ``[physics]`` settings with this executor's overrides."""
        return replace(problem.physics, **self.overrides)

    def _jobs(self, problem: Problem, trajectory: Trajectory, label: str) -> list[PhysicsJob]:
        settings = self.settings_for(problem)
        if self.ensemble == 1:
            return [
                physics_job(
                    problem, trajectory, settings, self.horizon_s, engine=self.engine, label=label
                )
            ]
        return [
            physics_job(
                problem,
                trajectory,
                settings,
                self.horizon_s,
                engine=self.engine,
                perturb_m=self.perturb_m,
                seed=self.seed + k,
                label=f"{label}, member {k}",
            )
            for k in range(self.ensemble)
        ]

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """One trajectory in physics (an ensemble if asked).

        Raises:
            PhysicsError: Bad input or divergence (of any ensemble member).
        """
        out = self.execute_many(problem, [trajectory])[0]
        if isinstance(out, FoldoptError):
            raise out
        return out

    def execute_many(
        self,
        problem: Problem | Sequence[Problem],
        trajectories: Sequence[Trajectory],
        on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
    ) -> list[Execution | FoldoptError]:
        """Every trajectory in physics, as one batch; entries in input order (``on_done`` as
        each trajectory's runs are all done)."""
        problems = problems_for(problem, trajectories)
        result: list[Execution | FoldoptError | None] = [None] * len(trajectories)
        owner: list[int] = []  # trajectory of each job
        jobs: list[PhysicsJob] = []
        for n, (prob, traj) in enumerate(zip(problems, trajectories, strict=True)):
            try:
                group = self._jobs(prob, traj, f"trajectory {n}")
            except FoldoptError as exc:
                result[n] = exc
                if on_done is not None:
                    on_done(n, exc)
                continue
            jobs += group
            owner += [n] * len(group)
        pending = Counter(owner)
        done: dict[int, dict[int, object]] = {n: {} for n in pending}

        def collect(outcome) -> None:
            n = owner[outcome.index]
            done[n][outcome.index] = outcome
            if len(done[n]) < pending[n]:
                return
            group = [done[n][k] for k in sorted(done[n])]
            failed = [o for o in group if not o.ok]
            if failed:
                result[n] = PhysicsError(f"{failed[0].job.name}: {failed[0].describe()}")
            else:
                stop = int(np.asarray(trajectories[n].t).size) - 1
                members = [_from_run(o.run, stop) for o in group]
                first = members[0]
                result[n] = replace(first, members=tuple(members)) if len(members) > 1 else first
            if on_done is not None:
                on_done(n, result[n])

        where = dict(self.where)
        if where["client"] is None and where["scheduler"] is None and where["workers"] is None:
            where["workers"] = 0 if len(jobs) <= 1 else None
        run_batch(jobs, progress=self.progress, on_outcome=collect, **where)
        return result  # type: ignore[return-value]


#: ClothModel parameters a :class:`ModelExecutor` may change (``lam`` is ``lam_s_per_m``).
MODEL_PARAMETERS = ("lam_s_per_m", "sag", "blend", "gravity", "eps_m")


class ModelExecutor:
    """Trajectories carried out by the algebraic model (Eq. 1-6 and the fold phase), with some
    of its parameters changed: a cheap stand-in for reality.

    Args:
        overrides: ClothModel parameters (:data:`MODEL_PARAMETERS`; ``lam`` for
            ``lam_s_per_m``), e.g. ``{"lam": 1.2, "sag": 0.1}``; the grid stays the problem's.

    Raises:
        ProblemError: An unknown parameter.
    """

    def __init__(self, overrides: Mapping | None = None) -> None:
        ov = dict(overrides or {})
        if "lam" in ov:
            ov["lam_s_per_m"] = ov.pop("lam")
        unknown = sorted(set(ov) - set(MODEL_PARAMETERS))
        if unknown:
            raise ProblemError(
                f"ModelExecutor: unknown model parameter(s) {', '.join(unknown)} "
                f"(one of lam, {', '.join(MODEL_PARAMETERS)})"
            )
        self.overrides = ov
        self._last: tuple | None = None  # (problem, its changed copy): built functions reused

    def problem_for(self, problem: Problem) -> Problem:
        """The problem with this executor's cloth model (the same object for the same problem,
        so repeated executions reuse the model's built functions)."""
        if self._last is not None and self._last[0] is problem:
            return self._last[1]
        try:
            cloth = replace(problem.cloth, **self.overrides)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"ModelExecutor: {exc}") from None
        changed = replace(problem, cloth=cloth, cache={})
        self._last = (problem, changed)
        return changed

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """The changed model over the motion and the fold phase (``[fold] horizon``)."""
        from .simulate import simulate

        start = time.perf_counter()
        sim = simulate(self.problem_for(problem), trajectory, warn_limits=False)
        return Execution(
            t=sim.t,
            cloth=sim.cloth,
            hands=sim.hands,
            stop_index=sim.stop_index,
            source="model",
            engine="model",
            wall_time_s=time.perf_counter() - start,
        )

    def execute_many(
        self,
        problem: Problem | Sequence[Problem],
        trajectories: Sequence[Trajectory],
        on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
    ) -> list[Execution | FoldoptError]:
        """Each trajectory in turn (the model is fast); errors in place."""
        return execute_each(self, problem, trajectories, on_done)


class RecordedExecutor:
    """Recorded trials standing in for the executor: each trajectory is answered by the
    recording whose measured hands follow it.

    A recording is a marker file (:func:`foldopt.identify.read_markers`, format ``t,i,j,x,y,z``)
    of the problem's grid, its corners ``(1, 1)`` and ``(1, n)`` the hands. Its time base: the
    motion starts at file time ``time_offset_s`` (default: the file's first sample with both
    corners, as ``foldopt verify --export-markers`` writes it). A recording *matches* a
    trajectory when it covers the motion (to half a sample step) and its hands stay within
    ``tolerance_m`` of the trajectory's grasp points (linear between the trajectory's samples,
    held after the stop) at every recorded sample.

    Args:
        paths: One marker file or several.
        tolerance_m: Largest allowed hand deviation (m), default :data:`HAND_TOLERANCE_M`.
        time_offset_s: File time (s) of the start of the motion; default the first sample.

    Raises:
        DataError: No file given, or a bad tolerance.
    """

    def __init__(
        self,
        paths: str | Path | Sequence[str | Path],
        tolerance_m: float = HAND_TOLERANCE_M,
        time_offset_s: float | None = None,
    ) -> None:
        self.paths = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
        if not self.paths:
            raise DataError("RecordedExecutor: no marker file given")
        if not (isinstance(tolerance_m, (int, float)) and tolerance_m > 0):
            raise DataError(f"RecordedExecutor: tolerance_m must be > 0 (m), got {tolerance_m!r}")
        self.tolerance_m, self.time_offset_s = float(tolerance_m), time_offset_s
        self._cache: dict = {}

    def recording(self, path: Path, rows: int, cols: int) -> Execution:
        """The trial in ``path`` on a ``rows x cols`` grid (stop index not yet known: 0).

        Raises:
            DataError: The file cannot be read (see ``read_markers``), or samples precede
                ``time_offset_s``.
        """
        from . import identify

        key = (str(path), rows, cols)
        if key not in self._cache:
            data = identify.read_markers(path, rows, cols)
            t0 = float(data.t[0]) if self.time_offset_s is None else float(self.time_offset_s)
            if data.t[0] < t0 - 1e-9:
                raise DataError(f"{path}: samples before time_offset_s = {t0} s")
            cloth = np.full((data.t.size, rows, cols, 3), np.nan)
            cloth[data.k, data.ij[:, 0] - 1, data.ij[:, 1] - 1] = data.xyz
            cloth[:, 0, 0], cloth[:, 0, -1] = data.hands[:, 0], data.hands[:, 1]
            self._cache[key] = Execution(
                t=data.t - t0,
                cloth=cloth,
                hands=data.hands,
                stop_index=0,
                source=str(path),
                engine="recorded",
                wall_time_s=0.0,
            )
        return self._cache[key]

    @staticmethod
    def deviation(rec: Execution, t: np.ndarray, hands: np.ndarray) -> tuple[float, float]:
        """Largest distance (m) of the recorded hands from the path ``hands`` at times ``t``,
        and the recorded time (s) where it occurs; inf if the recording ends before ``t[-1]``
        by more than half its sample step."""
        step = float(np.median(np.diff(rec.t))) if rec.t.size > 1 else 0.0
        if rec.t[-1] < t[-1] - 0.5 * step - 1e-9:
            return float("inf"), float(rec.t[-1])
        claimed = np.empty_like(rec.hands)
        for h in range(2):
            for c in range(3):
                claimed[:, h, c] = np.interp(rec.t, t, hands[:, h, c])
        dist = np.linalg.norm(rec.hands - claimed, axis=-1).max(axis=1)
        k = int(dist.argmax())
        return float(dist[k]), float(rec.t[k])

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """The recording that matches ``trajectory``, its stop at the sample nearest T.

        Raises:
            DataError: No recording matches; the message names the closest file, its
                deviation and where it occurs.
        """
        rows, cols = problem.cloth.rows, problem.cloth.cols
        t = np.asarray(trajectory.t, float)
        hands = _hands(problem, trajectory)
        best = None
        for path in self.paths:
            rec = self.recording(path, rows, cols)
            dev, when = self.deviation(rec, t, hands)
            if dev <= self.tolerance_m:
                stop = int(np.argmin(np.abs(rec.t - t[-1])))
                return replace(rec, stop_index=stop)
            if best is None or dev < best[0]:
                best = (dev, when, path)
        dev, when, path = best
        if not np.isfinite(dev):
            raise DataError(
                f"{path}: the recording ends at {when:.4f} s, before the trajectory's stop "
                f"{t[-1]:.4f} s"
            )
        others = f" (closest of {len(self.paths)} recordings)" if len(self.paths) > 1 else ""
        raise DataError(
            f"{path}: recorded hands deviate from the trajectory by {dev * 1e3:.2f} mm at "
            f"t = {when:.4f} s, more than the {self.tolerance_m * 1e3:.2f} mm tolerance{others}"
        )

    def execute_many(
        self,
        problem: Problem | Sequence[Problem],
        trajectories: Sequence[Trajectory],
        on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
    ) -> list[Execution | FoldoptError]:
        """Each trajectory's matching recording; a DataError entry where none matches."""
        return execute_each(self, problem, trajectories, on_done)
