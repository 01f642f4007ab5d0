"""Ensembles of physics runs: the fold figures as a median and a range.

The fold phase is chaotic: a free edge flung over the hands, swinging face-on through the air,
amplifies a tiny difference of its start into a different path. On a paper-like fold motion,
perturbing the settled cloth by 1e-9 m moves the free edge's closest approach to the hands
between 2.2 and 3.7 cm over seven runs. One run's fold figures are one sample, not a result.

:func:`run_ensemble` runs ``n`` copies of the same trajectory in physics, on Dask
(a :class:`~foldopt.execution.executor.PhysicsExecutor` with ``ensemble=n``, its runs on a
:class:`~foldopt.execution.runner.Runner`), each with its settled state perturbed by a different
tiny displacement: after the settle, member k (k = 0 .. n-1) moves every free joint by an
independent Gaussian vector of RMS length ``perturb_m`` drawn with seed ``seed + k`` (the
engine's ``perturb_m``/``seed``); velocities are left alone. Default ``perturb_m``:
:data:`~foldopt.execution.jobs.DEFAULT_PERTURB_M`. ``perturb_m = 0`` gives n identical members
(the engine is deterministic).

Per member: the grasp timing after the stop (:func:`foldopt.fold.grasp_timing` on the samples
from the stop) and the physics profile at the stop against the target
(:func:`foldopt.plan.compare_profile`). :meth:`Ensemble.summary` gives each figure's median,
min and max over the members that completed, and how many failed (diverged).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import FoldoptError, PhysicsError, RunFailedError
from ..fold import FoldResult, grasp_timing
from ..physics.settings import check_perturbation
from ..plan import ProfileError, compare_profile
from ..problem import Problem
from ..trajectory import Trajectory
from ..util import is_count
from .executor import Execution, PhysicsExecutor
from .jobs import DEFAULT_PERTURB_M
from .runner import Runner

__all__ = ["Ensemble", "Member", "run_ensemble", "spread"]


def spread(values: Sequence[float] | np.ndarray) -> dict:
    """``{"median", "min", "max", "count"}`` of the finite-or-not values given (None if empty).

    The median of an even count is the mean of the two middle values (``numpy.median``).
    """
    v = np.asarray([float(x) for x in values], dtype=float)
    if v.size == 0:
        return {"median": None, "min": None, "max": None, "count": 0}
    return {
        "median": float(np.median(v)),
        "min": float(v.min()),
        "max": float(v.max()),
        "count": int(v.size),
    }


@dataclass(frozen=True, eq=False)
class Member:
    """One member of an ensemble.

    Attributes:
        index: k, 0 .. n-1.
        seed: Seed of its perturbation.
        fold: Its grasp timing after the stop, None if the run failed.
        profile: Its physics profile at the stop against the target, None if the run failed
            or the problem has no target.
        error: The message of a failed run, else None.
        execution: Its execution from the stop on (``stop_index`` 0), None if it failed.
    """

    index: int
    seed: int
    fold: FoldResult | None = field(repr=False)
    profile: ProfileError | None = field(repr=False)
    error: str | None
    execution: Execution | None = field(repr=False)

    @property
    def ok(self) -> bool:
        """The run completed."""
        return self.error is None

    def figures(self) -> dict:
        """This member's fold and stop-profile figures (JSON-ready; empty if it failed)."""
        if self.fold is None:
            return {}
        out = self.fold.as_dict()
        if self.profile is not None:
            out["profile_rms_m"] = self.profile.rms_m
            out["profile_max_m"] = self.profile.max_m
        return out


@dataclass(frozen=True, eq=False)
class Ensemble:
    """n physics runs of one trajectory from perturbed settled states.

    Attributes:
        members: The members, by index.
        perturb_m: RMS perturbation (m) of each member's settled state.
        seed: Seed of member 0 (member k: ``seed + k``).
        stop_time_s: T (s).
        wall_time_s: Wall time (s) of the whole ensemble, cluster start-up included.
    """

    members: tuple[Member, ...]
    perturb_m: float
    seed: int
    stop_time_s: float
    wall_time_s: float

    @property
    def completed(self) -> list[Member]:
        """The members whose run completed."""
        return [m for m in self.members if m.ok]

    def values(self, name: str) -> np.ndarray:
        """A figure (a key of :meth:`Member.figures`) over the completed members that have it."""
        vals = [m.figures().get(name) for m in self.completed]
        return np.asarray([v for v in vals if v is not None], dtype=float)

    def summary(self) -> dict:
        """The JSON-ready ``ensemble`` section: median/min/max of each figure, and counts."""
        done = self.completed
        fold: dict = {
            name: spread(self.values(name).tolist())
            for name in ("min_distance_m", "grasp_time_s", "capture_time_s")
        }
        fold["captured"] = sum(bool(m.fold is not None and m.fold.captured) for m in done)
        out = {
            "members": len(self.members),
            "completed": len(done),
            "failed": len(self.members) - len(done),
            "perturb_m": self.perturb_m,
            "seeds": [m.seed for m in self.members],
            "fold": fold,
            "stop_profile": None,
            "errors": [
                f"member {m.index} (seed {m.seed}): {m.error}" for m in self.members if not m.ok
            ],
            "wall_time_s": self.wall_time_s,
        }
        profiles = [m.profile for m in done if m.profile is not None]
        if profiles:
            per_joint = np.stack([p.per_joint_m for p in profiles])
            out["stop_profile"] = {
                "rms_m": spread([p.rms_m for p in profiles]),
                "max_m": spread([p.max_m for p in profiles]),
                "per_joint_m": {
                    "median": np.median(per_joint, axis=0).tolist(),
                    "min": per_joint.min(axis=0).tolist(),
                    "max": per_joint.max(axis=0).tolist(),
                },
            }
        return out


def _member(k: int, seed: int, entry, stop_time: float, radius: float, target) -> Member:
    if isinstance(entry, FoldoptError):
        reason = entry.reason if isinstance(entry, RunFailedError) else str(entry)
        return Member(k, seed, None, None, reason, None)
    if abs(entry.t[0] - stop_time) > 1e-9:  # the executor kept the samples from the stop on
        raise PhysicsError(f"ensemble member {k}: run starts at {entry.t[0]} s, not the stop")
    fold = grasp_timing(entry.t, entry.cloth, entry.hands, radius)
    profile = None if target is None else compare_profile(entry.cloth[0], target)
    return Member(k, seed, fold, profile, None, entry)


def run_ensemble(
    problem: Problem,
    trajectory: Trajectory,
    n: int,
    perturb_m: float = DEFAULT_PERTURB_M,
    seed: int = 0,
    runner: Runner | None = None,
    progress: bool = False,
    engine: str | None = None,
    target: np.ndarray | None = None,
) -> Ensemble:
    """Run ``n`` perturbed copies of ``trajectory`` in physics and read each one's fold.

    Args:
        problem: The problem (cloth, robot, ``[fold]`` horizon and capture radius,
            ``[physics]``).
        trajectory: A uniformly sampled joint trajectory (a plan's ``trajectory.csv``).
        n: Members (>= 1).
        perturb_m: RMS perturbation (m) of each member's settled state (>= 0).
        seed: Member k's perturbation seed is ``seed + k``.
        runner: Where the runs go (:class:`~foldopt.execution.runner.Runner`).
        progress: A progress bar over the members.
        engine: The physics engine (:data:`foldopt.physics.engines.ENGINES`); default the
            problem's.
        target: The target profile (N, 2) (m); default the problem's.

    Raises:
        PhysicsError: Bad arguments, a trajectory physics cannot run (see
            :func:`foldopt.execution.executor.physics_job`); a diverging member is not an
            error, it is counted in the summary.
    """
    if not is_count(n, 1):
        raise PhysicsError(f"ensemble: the member count must be an integer >= 1, got {n!r}")
    if not is_count(seed, 0):
        raise PhysicsError(f"ensemble: seed must be an integer >= 0, got {seed!r}")
    try:
        perturb_m = check_perturbation(perturb_m)
    except PhysicsError as exc:
        raise PhysicsError(f"ensemble: {exc}") from None
    start = time.perf_counter()
    stop_time = float(np.asarray(trajectory.t, float)[-1])
    executor = PhysicsExecutor(
        engine=engine,
        runner=runner,
        ensemble=int(n),
        perturb_m=float(perturb_m),
        seed=int(seed),
        keep_from_stop=True,  # only the stop and the fold phase travel back
        progress=progress,
    )
    members = executor.execute_members(problem, trajectory)
    radius = problem.fold.capture_radius_m
    target = problem.target if target is None else target
    done = tuple(
        _member(k, int(seed) + k, entry, stop_time, radius, target)
        for k, entry in enumerate(members)
    )
    return Ensemble(done, float(perturb_m), int(seed), stop_time, time.perf_counter() - start)


def summary_line(summary: dict) -> str:
    """One line of an ensemble summary (:meth:`Ensemble.summary`), for the command line."""
    d = summary["fold"]["min_distance_m"]
    g = summary["fold"]["grasp_time_s"]
    head = f"ensemble of {summary['members']} (perturbed {summary['perturb_m']:g} m): "
    if not d["count"]:
        return head + f"all {summary['failed']} failed"
    return head + (
        f"closest approach {d['median'] * 1e3:.1f} mm [{d['min'] * 1e3:.1f}, {d['max'] * 1e3:.1f}]"
        f", at {g['median']:.3f} s [{g['min']:.3f}, {g['max']:.3f}]; captured "
        f"{summary['fold']['captured']}/{summary['completed']}; {summary['failed']} failed"
    )
