"""Executors: who carries out a trajectory (the physics, the model, a recorded trial).

The loops that learn from what a trajectory actually did (refine, the fold search) call one
interface, :class:`Executor`, so that a real robot's data can stand where the simulator is:

- ``execute(problem, trajectory) -> Execution``: the cloth over the motion and the fold horizon;
- ``execute_many(problem, trajectories, on_done=None, keep=True) -> list[Execution |
  FoldoptError]``: many at once, in input order; a trajectory that fails is its entry's error,
  the others complete; ``problem`` may be one per trajectory (perturbed cloths), and
  ``on_done(n, entry)`` hears of each trajectory as soon as it is done (a search saves it
  then); ``keep=False`` hands each entry to ``on_done`` only and holds none (a loop that keeps
  each run's figures, not the runs, never holds a batch's runs).

Implementations:

- :class:`PhysicsExecutor` (here): an engine of :mod:`foldopt.physics` (MuJoCo by default),
  with the problem's ``[physics]`` settings and overrides; its runs go to a
  :class:`~foldopt.execution.runner.Runner` as one batch; ``ensemble=N`` runs N perturbed
  copies of each trajectory.
- :class:`~foldopt.execution.model.ModelExecutor`: the algebraic model itself with some of its
  parameters changed: a cheap stand-in for a reality that differs from the plan's model.
- :class:`~foldopt.execution.recorded.RecordedExecutor`: recorded trials in the marker format,
  each checked against the trajectory it is claimed to execute.

Time base of an :class:`Execution`: t = 0 is the start of the motion, ``t[stop_index]`` the
stop (the trajectory's last sample), the fold phase after it.
"""

from __future__ import annotations

import inspect
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ..errors import DataError, FoldoptError, PhysicsError, ProblemError, RunFailedError
from ..physics.settings import PhysicsRun, PhysicsSettings
from ..util import is_count
from .jobs import DEFAULT_PERTURB_M, PhysicsJob, RunOutcome
from .runner import Runner

if TYPE_CHECKING:
    from ..fold import FoldResult
    from ..problem import Problem
    from ..trajectory import Trajectory

__all__ = [
    "Execution",
    "Executor",
    "PhysicsExecutor",
    "execute_each",
    "execute_streamed",
    "grasp_path",
    "physics_job",
    "physics_sample_step",
    "problems_for",
]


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
        wall_time_s: Wall time (s) it took (0 for a recording; a member of a batched engine's
            call: its share of the call).
        members: For an ensemble, every member (this one is ``members[0]``); else empty.
        run: The engine's :class:`~foldopt.physics.PhysicsRun` (physics only; its samples as
            the job kept them).
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    stop_index: int
    source: str
    engine: str
    wall_time_s: float
    members: tuple[Execution, ...] = field(default=(), repr=False)
    run: PhysicsRun | None = field(default=None, repr=False)

    @property
    def stop_time_s(self) -> float:
        """T (s)."""
        return float(self.t[self.stop_index])

    def fold(self, capture_radius_m: float) -> FoldResult:
        """The grasp timing (:func:`foldopt.fold.grasp_timing`) over the samples from the stop.

        Raises:
            DataError: The free edge (row m) has a missing marker after the stop.
        """
        from ..fold import grasp_timing

        k = self.stop_index
        if not np.isfinite(self.cloth[k:, -1]).all():
            raise DataError(f"{self.source}: the free edge has missing samples after the stop")
        return grasp_timing(self.t[k:], self.cloth[k:], self.hands[k:], capture_radius_m)


@runtime_checkable
class Executor(Protocol):
    """Carries out trajectories: the physics, the model, or a recorded trial.

    An executor that derives from it inherits an ``execute_many`` that calls ``execute`` on
    each trajectory in turn (for executors with nothing to run in parallel).
    """

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """The cloth over ``trajectory`` and the fold horizon; raises a FoldoptError on failure."""
        ...

    def execute_many(
        self,
        problem: Problem | Sequence[Problem],
        trajectories: Sequence[Trajectory],
        on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
        keep: bool = True,
    ) -> list[Execution | FoldoptError]:
        """One entry per trajectory, in order: its execution, or the error that ended it.

        ``problem`` is one problem for all, or one per trajectory (e.g. perturbed cloths);
        ``on_done(n, entry)`` is called as soon as trajectory ``n`` is done; ``keep=False``:
        the entries go to ``on_done`` only, none is held, and the list is empty (a loop that
        keeps each run's figures, not the runs).
        """
        return execute_each(self, problem, trajectories, on_done, keep)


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


def grasp_path(problem: Problem, trajectory: Trajectory) -> np.ndarray:
    """Grasp points (K, 2, 3) (m) of a trajectory; limit warnings are the planner's business."""
    from ..simulate import grasp_trajectory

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
        **job: Further :class:`~foldopt.execution.jobs.PhysicsJob` fields (perturb_m, seed, engine,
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
        hand_pos=grasp_path(problem, trajectory),
        settings=problem.physics if settings is None else settings,
        horizon_s=problem.fold.horizon_s if horizon_s is None else horizon_s,
        sample_dt_s=dt,
        **job,
    )


def _from_run(run: PhysicsRun, stop_index: int, wall_time_s: float) -> Execution:
    """An execution of ``run`` taking ``wall_time_s``: its job's time as the jobs layer measured
    it (for a member of a batched engine, its share of the call), not ``run.wall_time_s`` (a
    batched engine's whole call, the same for every member)."""
    return Execution(
        t=run.t,
        cloth=run.cloth,
        hands=run.hands,
        stop_index=stop_index,
        source="physics",
        engine=run.engine,
        wall_time_s=wall_time_s,
        run=run,
    )


def execute_each(
    executor,
    problem: Problem | Sequence[Problem],
    trajectories: Sequence[Trajectory],
    on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
    keep: bool = True,
) -> list[Execution | FoldoptError]:
    """``executor.execute`` on each trajectory in turn; a FoldoptError in its entry's place
    (``keep=False``: each to ``on_done`` only, the list empty).

    Raises:
        PhysicsError: ``keep=False`` without ``on_done``.
    """
    _check_keep(keep, on_done)
    out: list[Execution | FoldoptError] = []
    for n, (prob, traj) in enumerate(
        zip(problems_for(problem, trajectories), trajectories, strict=True)
    ):
        entry: Execution | FoldoptError
        try:
            entry = executor.execute(prob, traj)
        except FoldoptError as exc:
            entry = exc
        if keep:
            out.append(entry)
        if on_done is not None:
            on_done(n, entry)
    return out


def execute_streamed(
    executor,
    problem: Problem | Sequence[Problem],
    trajectories: Sequence[Trajectory],
    on_done: Callable[[int, Execution | FoldoptError], None],
) -> None:
    """``executor.execute_many(problem, trajectories, on_done, keep=False)``: each entry to
    ``on_done`` only, none held (a loop that keeps each run's figures). An executor whose
    ``execute_many`` takes no ``keep`` (written before it) is called without: its entries
    are then held until it returns, as it always held them."""
    try:
        takes_keep = any(
            p.name == "keep" or p.kind is inspect.Parameter.VAR_KEYWORD
            for p in inspect.signature(executor.execute_many).parameters.values()
        )
    except (TypeError, ValueError):  # no signature to read: the interface as it was
        takes_keep = False
    if takes_keep:
        executor.execute_many(problem, trajectories, on_done=on_done, keep=False)
    else:
        executor.execute_many(problem, trajectories, on_done=on_done)


def _check_keep(keep: bool, on_done) -> None:
    if not keep and on_done is None:
        raise PhysicsError("execute_many: keep=False needs on_done (nothing would remain)")


class PhysicsExecutor:
    """Trajectories carried out by a cloth physics engine.

    Args:
        settings: Overrides of the problem's ``[physics]`` settings, by
            :class:`~foldopt.physics.PhysicsSettings` field name (e.g. ``{"air": False}``).
        engine: A name in :data:`foldopt.physics.engines.ENGINES` or a ``"module:function"``;
            default the one the problem's ``[physics] engine`` names.
        runner: Where the runs go (:class:`~foldopt.execution.runner.Runner`; default: a single
            run in this process, more on a new local cluster per call). A loop that calls it
            again and again should pass an opened runner (``with Runner().open() as here``): a
            new local cluster costs seconds per call.
        ensemble: Runs per trajectory (>= 1); member k is perturbed after the settle by
            ``perturb_m`` with seed ``seed + k``, and the execution is member 0 with every
            member in ``members`` (with more than one).
        perturb_m: RMS perturbation (m) of the settled state of each member; default
            :data:`~foldopt.execution.jobs.DEFAULT_PERTURB_M` for an ensemble, none for a
            single run.
        seed: First seed of the ensemble members.
        horizon_s: Time (s) after the stop (default the problem's ``[fold] horizon``).
        keep_from_stop: Send back only the samples from the stop on (``stop_index`` 0): the
            fold phase, without the motion.
        progress: A progress bar over the runs.

    Raises:
        PhysicsError: An unknown settings field, or a bad ensemble size.
    """

    def __init__(
        self,
        settings: Mapping | None = None,
        engine: str | None = None,
        runner: Runner | None = None,
        ensemble: int = 1,
        perturb_m: float | None = None,
        seed: int = 0,
        horizon_s: float | None = None,
        keep_from_stop: bool = False,
        progress: bool = False,
    ) -> None:
        names = {f.name for f in fields(PhysicsSettings)}
        self.overrides = dict(settings or {})
        unknown = sorted(set(self.overrides) - names)
        if unknown:
            raise PhysicsError(f"PhysicsExecutor: unknown physics setting(s) {', '.join(unknown)}")
        if not is_count(ensemble, 1):
            raise PhysicsError(
                f"PhysicsExecutor: ensemble must be an integer >= 1, got {ensemble!r}"
            )
        if runner is not None and not isinstance(runner, Runner):
            raise PhysicsError(f"PhysicsExecutor: runner must be a Runner, got {runner!r}")
        self.engine, self.ensemble, self.perturb_m, self.seed = engine, ensemble, perturb_m, seed
        self.runner = Runner() if runner is None else runner
        self.horizon_s, self.keep_from_stop, self.progress = horizon_s, keep_from_stop, progress

    def but(self, **changes) -> PhysicsExecutor:
        """A copy with some of the constructor's arguments changed (e.g. ``ensemble=4``)."""
        args = {
            "settings": self.overrides,
            "engine": self.engine,
            "runner": self.runner,
            "ensemble": self.ensemble,
            "perturb_m": self.perturb_m,
            "seed": self.seed,
            "horizon_s": self.horizon_s,
            "keep_from_stop": self.keep_from_stop,
            "progress": self.progress,
        }
        unknown = sorted(set(changes) - set(args))
        if unknown:
            raise PhysicsError(f"PhysicsExecutor.but: unknown argument(s) {', '.join(unknown)}")
        return PhysicsExecutor(**{**args, **changes})

    def settings_for(self, problem: Problem) -> PhysicsSettings:
        """The problem's ``[physics]`` settings with this executor's overrides."""
        return replace(problem.physics, **self.overrides)

    def _jobs(self, problem: Problem, trajectory: Trajectory, label: str) -> list[PhysicsJob]:
        common: dict[str, Any] = {"engine": self.engine}
        if self.keep_from_stop:
            common["keep_from_s"] = float(trajectory.t[-1])
        if self.ensemble == 1 and self.perturb_m is None:  # one run of the settled state itself
            members: list[dict[str, Any]] = [{"label": label}]
        else:
            perturb = self.perturb_m if self.perturb_m is not None else DEFAULT_PERTURB_M
            members = [
                {"label": f"{label}, member {k}" if self.ensemble > 1 else label}
                | ({"perturb_m": perturb, "seed": self.seed + k} if perturb > 0 else {})
                for k in range(self.ensemble)
            ]
        settings = self.settings_for(problem)
        return [
            physics_job(problem, trajectory, settings, self.horizon_s, **common, **member)
            for member in members
        ]

    def _member(self, outcome: RunOutcome, trajectory: Trajectory) -> Execution | FoldoptError:
        if outcome.run is None:
            return RunFailedError(outcome.job.name, outcome.describe(), outcome.expected)
        stop = 0 if self.keep_from_stop else int(np.asarray(trajectory.t).size) - 1
        return _from_run(outcome.run, stop, outcome.wall_time_s)

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """One trajectory in physics (an ensemble if asked).

        Raises:
            PhysicsError: Bad input or divergence (of any ensemble member).
        """
        out = self.execute_many(problem, [trajectory])[0]
        if isinstance(out, FoldoptError):
            raise out
        return out

    def execute_members(
        self, problem: Problem, trajectory: Trajectory
    ) -> list[Execution | FoldoptError]:
        """One trajectory's ensemble, member by member: each member's execution, or the error
        that ended that member alone (the others are complete).

        Raises:
            PhysicsError: A trajectory physics cannot run (see :func:`physics_job`).
        """
        members: list = []
        self._run([problem], [trajectory], lambda n, group: members.append(group))
        if isinstance(members[0], FoldoptError):
            raise members[0]  # the trajectory itself was refused: no member ran
        return members[0]

    def execute_many(
        self,
        problem: Problem | Sequence[Problem],
        trajectories: Sequence[Trajectory],
        on_done: Callable[[int, Execution | FoldoptError], None] | None = None,
        keep: bool = True,
    ) -> list[Execution | FoldoptError]:
        """Every trajectory in physics, as one batch; entries in input order (``on_done`` as
        each trajectory's runs are all done; ``keep=False``: to ``on_done`` only, none held
        here or by the runner, the list empty). A trajectory any of whose members failed is
        the first failure's error.

        Raises:
            PhysicsError: ``keep=False`` without ``on_done``.
        """
        _check_keep(keep, on_done)
        result: list[Execution | FoldoptError | None] = [None] * len(trajectories) if keep else []

        def collect(n: int, group: list | FoldoptError) -> None:
            entry: Execution | FoldoptError
            if isinstance(group, FoldoptError):
                entry = group
            elif failed := [m for m in group if isinstance(m, FoldoptError)]:
                entry = failed[0]
            else:
                first = group[0]
                entry = replace(first, members=tuple(group)) if len(group) > 1 else first
            if keep:
                result[n] = entry
            if on_done is not None:
                on_done(n, entry)

        self._run(problems_for(problem, trajectories), trajectories, collect, keep)
        return result  # type: ignore[return-value]

    def _run(
        self, problems: list, trajectories: Sequence, on_group: Callable, keep: bool = True
    ) -> None:
        """Run every trajectory's jobs as one batch; ``on_group(n, members)`` as trajectory
        ``n``'s runs are all done (``on_group(n, error)`` when its jobs could not be made);
        each trajectory's runs are dropped here once handed on (the runner keeps its outcomes
        only with ``keep``)."""
        owner: list[int] = []  # trajectory of each job
        jobs: list[PhysicsJob] = []
        for n, (prob, traj) in enumerate(zip(problems, trajectories, strict=True)):
            try:
                group = self._jobs(prob, traj, f"trajectory {n}")
            except FoldoptError as exc:
                on_group(n, exc)
                continue
            jobs += group
            owner += [n] * len(group)
        pending = Counter(owner)
        done: dict[int, dict[int, RunOutcome]] = {n: {} for n in pending}

        def collect(outcome: RunOutcome) -> None:
            n = owner[outcome.index]
            done[n][outcome.index] = outcome
            if len(done[n]) == pending[n]:
                traj, outcomes = trajectories[n], done.pop(n)
                on_group(n, [self._member(outcomes[k], traj) for k in sorted(outcomes)])

        self.runner.run(jobs, progress=self.progress, on_outcome=collect, keep=keep)
