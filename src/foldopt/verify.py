"""Verification: a plan's trajectory on an independent cloth simulation (MuJoCo).

The algebraic model (Eq. 2-6) is a bold simplification; this stage runs the same joint
trajectory on a physical cloth (:mod:`foldopt.physics`: a MuJoCo flex grid of the same size, grid
and hand spacing, hanging under gravity and settled before the motion, then followed through
the whole fold horizon) and measures:

- the physics profile at the stop (hand 1's column, side view) against the target;
- the model against physics, over the motion and at the stop (RMS over all joints);
- the fold in physics (grasp timing, closest approach, capture) beside the model's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import PhysicsError, RunFailedError
from .fold import FoldResult, grasp_timing
from .physics import PhysicsRun
from .plan import ProfileError, compare_profile
from .problem import Problem
from .simulate import Simulation, simulate
from .trajectory import Trajectory


def _rms(a: np.ndarray, b: np.ndarray, axis=None) -> np.ndarray:
    return np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1), axis=axis))


@dataclass(frozen=True)
class Verification:
    """A trajectory in the model and in physics, side by side.

    Attributes:
        model: The model over the motion, its fold phase beside it (``model.fold``).
        physics: The physics run over the motion and the fold (same sample times).
        physics_fold: The grasp timing read off the physics run after the stop.
        physics_profile: Physics hand 1's column at the stop against the target (or None).
        model_vs_physics_motion_rms_m: RMS distance (m) model-physics over all joints and all
            samples of the motion.
        model_vs_physics_stop_rms_m: The same at the stop.
        model_vs_physics_profile_stop_rms_m: Hand 1's column only, side view, at the stop.
        error_over_time_m: RMS over all joints at each motion sample (m), (K,).
        wall_time_s: Physics wall time (s); ``model_time_s`` the model's, same run.
    """

    model: Simulation
    physics: PhysicsRun
    physics_fold: FoldResult
    physics_profile: ProfileError | None
    model_vs_physics_motion_rms_m: float
    model_vs_physics_stop_rms_m: float
    model_vs_physics_profile_stop_rms_m: float
    error_over_time_m: np.ndarray
    model_time_s: float
    target: np.ndarray | None = field(default=None, repr=False)

    def table(self) -> str:
        """The model's and the physics' figures side by side, as lines for a terminal: the
        profile at the stop against the target, the fold's closest approach, its time and
        the capture, and how far the two cloths part."""
        rows: list[tuple[str, str, str]] = [("", "model", "physics")]
        if self.target is not None:
            stop = self.model.stop_index
            model = compare_profile(self.model.cloth[stop], self.target)
            physics = self.physics_profile
            rows.append(
                (
                    "profile at the stop (RMS from the target)",
                    f"{1e3 * model.rms_m:.1f} mm",
                    "-" if physics is None else f"{1e3 * physics.rms_m:.1f} mm",
                )
            )
        model_fold, physics_fold = self.model.fold, self.physics_fold
        if model_fold is not None:
            rows += [
                (
                    "fold: closest approach to the hands",
                    f"{1e3 * model_fold.min_distance_m:.1f} mm",
                    f"{1e3 * physics_fold.min_distance_m:.1f} mm",
                ),
                (
                    "fold: at",
                    f"{model_fold.grasp_time_s:.3f} s",
                    f"{physics_fold.grasp_time_s:.3f} s",
                ),
                (
                    "fold: captured",
                    "yes" if model_fold.captured else "no",
                    "yes" if physics_fold.captured else "no",
                ),
            ]
        width = max(len(r[0]) for r in rows)
        lines = [f"{a:<{width}}  {b:>10}  {c:>10}" for a, b, c in rows]
        lines.append(
            f"model vs physics: {1e3 * self.model_vs_physics_motion_rms_m:.1f} mm RMS over the "
            f"motion, {1e3 * self.model_vs_physics_stop_rms_m:.1f} mm at the stop (all joints)"
        )
        return "\n".join(lines)

    def summary(self) -> dict:
        """The JSON-ready content of ``verify.json``."""
        s = self.physics.settings
        out: dict[str, Any] = {
            "physics_profile_rms_m": None
            if self.physics_profile is None
            else self.physics_profile.rms_m,
            "physics_profile_max_m": None
            if self.physics_profile is None
            else self.physics_profile.max_m,
            "model_vs_physics_rms_m": {
                "motion_all_joints": self.model_vs_physics_motion_rms_m,
                "stop_all_joints": self.model_vs_physics_stop_rms_m,
                "stop_hand1_profile": self.model_vs_physics_profile_stop_rms_m,
            },
            "fold": {
                "physics": self.physics_fold.as_dict(),
                "model": None if self.model.fold is None else self.model.fold.as_dict(),
            },
            "engine": self.physics.engine,
            "version": self.physics.version,
            "settings": {k: getattr(s, k) for k in s.__dataclass_fields__},
            "physics_wall_time_s": self.physics.wall_time_s,
            "model_wall_time_s": self.model_time_s,
            "stop_time_s": self.model.stop_time_s,
        }
        if self.physics_profile is not None:
            out["per_joint_physics_error_m"] = self.physics_profile.per_joint_m
        return out


def verify(
    problem: Problem,
    trajectory: Trajectory,
    target: np.ndarray | None = None,
    progress: bool = False,
    executor=None,
) -> Verification:
    """Run ``trajectory`` in the model and in physics and compare them.

    Args:
        problem: The problem (cloth, robot, ``[fold]`` horizon and capture radius,
            ``[physics]`` material).
        trajectory: The joint trajectory (a plan's ``trajectory.csv``).
        target: The target profile (N, 2) (m); default the problem's.
        progress: Show a progress bar over simulated time.
        executor: The physics (a :class:`~foldopt.execution.PhysicsExecutor`; one run of it,
            over the motion and the problem's fold horizon, whatever its ensemble, horizon or
            samples kept); default the problem's ``[physics]``, run in this process.

    Raises:
        PhysicsError: The hand spacing differs from the cloth's width (the physics cloth is
            held by two corners of its grasped edge), or the simulation diverges.
        RuntimeError: The engine failed for another reason (a bug, a lost worker).
    """
    from .execution import PhysicsExecutor, Runner, physics_sample_step

    physics_sample_step(problem, trajectory)  # refused before the model runs
    if executor is None:
        executor = PhysicsExecutor(runner=Runner.serial(), progress=progress)
    else:
        executor = executor.but(ensemble=1, horizon_s=None, keep_from_stop=False, progress=progress)
    target = problem.target if target is None else target
    radius = problem.fold.capture_radius_m
    t0 = time.perf_counter()
    model = simulate(problem, trajectory)  # the motion and the fold phase
    model_time = time.perf_counter() - t0
    K = model.stop_index + 1
    try:
        run = executor.execute(problem, trajectory).run
    except RunFailedError as exc:
        if exc.expected:
            raise
        raise RuntimeError(f"physics run failed: {exc.reason}") from None
    assert run is not None  # a physics execution holds its run
    # physics samples: k dt, plus the exact end; the motion's samples are the first K
    if not np.allclose(run.t[:K], model.t, atol=1e-9):
        raise PhysicsError("physics: sample times do not match the trajectory's")
    stop = K - 1
    phys_motion = run.cloth[:K]
    per_time = _rms(model.cloth, phys_motion, axis=(1, 2))
    physics_profile = None if target is None else compare_profile(run.cloth[stop], target)
    # hand 1's side-view column in physics against the model's, at the stop
    model_vs_physics_profile = compare_profile(run.cloth[stop], model.cloth[stop, :, 0][:, [0, 2]])
    physics_fold = grasp_timing(run.t[stop:], run.cloth[stop:], run.hands[stop:], radius)
    return Verification(
        model=model,
        physics=run,
        physics_fold=physics_fold,
        physics_profile=physics_profile,
        model_vs_physics_motion_rms_m=float(np.sqrt(np.mean(per_time**2))),
        model_vs_physics_stop_rms_m=float(per_time[stop]),
        model_vs_physics_profile_stop_rms_m=model_vs_physics_profile.rms_m,
        error_over_time_m=per_time,
        model_time_s=model_time,
        target=target,
    )
