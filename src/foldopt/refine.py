r"""Refinement: learn from the executed cloth until its physical shape at the stop is the target.

A plan exact in the model misses its target on a physical cloth by centimetres (README,
"Physics"); the paper traced its grasp failures to what the cloth really did and named feedback
from the executed cloth as the answer. For a motion that is repeated, the field's standard
answer is iterative learning control: execute, measure, correct, execute again. ``refine`` is
that loop, with the optimiser keeping every limit.

**Update law** (modifier adaptation on the optimiser's aim). The optimiser is asked for an
*aim* profile ``a_k`` (N, 2), not the target ``p``: it plans a trajectory whose model profile at
the stop is ``a_k`` (within the limits). Executing it gives the measured side-view profile
``y_k`` (the mean of the two hand columns, x-z, at the stop). The aim is corrected by the
measured error,

.. math:: a_{k+1} = \Pi\bigl(a_b - g_k\, (y_b - p)\bigr),

from the best execution so far, ``b``, where ``\Pi`` is the paper's link-length correction of a
side-view chain (Eq. 4-6, from the grasp outwards: the aim stays a cloth the model can take) and
the gain ``g_k`` starts at ``gain`` (default 1: the physical profile shifts about as the aim
does, so a full step cancels a bias that varies slowly with the aim). When an execution is
worse than the best, the gain halves and the next step starts again from the best. The start
grasp point stays where it was, so the cloth hangs the same before every execution.

**Safeguards.** The result is the best execution's plan, never a worse one, and never a plan
beyond a limit: every candidate comes from the optimiser and is checked on its 1 kHz samples; a
given plan beyond the limits (the paper method's) is executed and measured but never returned.
The loop stops at the tolerance, after ``iterations`` executions, or when the gain has halved
below ``min_gain`` without improvement.

**Executors.** Anything with ``execute(problem, trajectory)`` returning the executed cloth
(``t``, ``cloth``, ``hands``, ``stop_index``): the physics, a recorded trial, or the model with
other parameters standing in for reality (:mod:`foldopt.executor`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from .errors import SolverError
from .fold import FoldResult, grasp_timing
from .plan import Plan, ProfileError, compare_profile
from .problem import Problem
from .trajectory import Trajectory


class ExecutedCloth(Protocol):
    """What an execution returns: the cloth over the motion (and after it, if recorded)."""

    t: np.ndarray  # (K,) s
    cloth: np.ndarray  # (K, rows, cols, 3) m
    hands: np.ndarray  # (K, 2, 3) m
    stop_index: int


class Executor(Protocol):
    """Runs a trajectory on a cloth: the physics, a recorded trial, or a stand-in."""

    def execute(self, problem: Problem, trajectory: Trajectory) -> ExecutedCloth: ...


@dataclass(frozen=True)
class Measured:
    """An execution measured at the stop against the target.

    Attributes:
        hand1: Hand 1's column, side view, against the target.
        hand2: Hand 2's column likewise.
        profile: The measured profile the update uses, (N, 2) (m): the mean of the two.
        fold: The grasp timing read off the execution after the stop (None without samples
            after the stop).
    """

    hand1: ProfileError
    hand2: ProfileError
    profile: np.ndarray
    fold: FoldResult | None


def measure(problem: Problem, executed: ExecutedCloth, target: np.ndarray) -> Measured:
    """Both hand columns of ``executed`` at its stop against ``target`` (N, 2), and the fold."""
    k = int(executed.stop_index)
    at_stop = np.asarray(executed.cloth[k], float)
    hand1 = compare_profile(at_stop, target, 0)
    hand2 = compare_profile(at_stop, target, -1)
    fold = None
    if len(executed.t) > k + 1:
        fold = grasp_timing(
            np.asarray(executed.t[k:]),
            np.asarray(executed.cloth[k:]),
            np.asarray(executed.hands[k:]),
            problem.fold.capture_radius_m,
        )
    return Measured(hand1, hand2, 0.5 * (hand1.achieved + hand2.achieved), fold)


def correct_links(points: np.ndarray, link_m: float) -> np.ndarray:
    """A side-view chain (N, 2) corrected to link length ``l`` from its first point (Eq. 4-6).

    Each point is moved onto the circle of radius ``l`` about its corrected predecessor, in the
    direction it lies in; a point on its predecessor keeps the direction of the link before.
    """
    pts = np.asarray(points, float)
    out = pts.copy()
    direction = np.array([0.0, -1.0])  # a first link with no direction hangs down
    for i in range(1, len(pts)):
        v = pts[i] - out[i - 1]
        n = float(np.hypot(*v))
        if n > 1e-12:
            direction = v / n
        out[i] = out[i - 1] + link_m * direction
    return out


def next_aim(
    best_aim: np.ndarray, best_profile: np.ndarray, target: np.ndarray, gain: float, link_m: float
) -> np.ndarray:
    """The update law (module docstring): the best aim corrected by ``gain`` x its error."""
    return correct_links(best_aim - gain * (best_profile - target), link_m)


@dataclass(frozen=True)
class Iteration:
    """One execution of the loop.

    Attributes:
        index: 0 for the given plan, then 1, 2, ...
        plan: The plan executed (its ``target`` is the aim it was made for).
        aim: The profile the optimiser aimed at (N, 2) (m).
        measured: The execution measured against the target.
        model_error: The model's own profile at the stop against the target.
        gain: The gain of the update that made this aim (0 for the given plan).
        update_norm_m: RMS over joints of the aim's change from the best before it (m).
        eligible: Whether the plan may be returned (every limit met on its samples).
        wall_time_s: Wall time of the execution and the re-plan before it (s).
    """

    index: int
    plan: Plan
    aim: np.ndarray
    measured: Measured
    model_error: ProfileError
    gain: float
    update_norm_m: float
    eligible: bool
    wall_time_s: float

    @property
    def rms_m(self) -> float:
        """Physics (executed) hand 1 profile error at the stop (m RMS)."""
        return self.measured.hand1.rms_m

    def as_dict(self) -> dict:
        """The iteration's entry in ``refine.json`` (SI units)."""
        fold = self.measured.fold
        return {
            "iteration": self.index,
            "physics_profile_rms_m": self.measured.hand1.rms_m,
            "physics_profile_max_m": self.measured.hand1.max_m,
            "physics_profile_hand2_rms_m": self.measured.hand2.rms_m,
            "model_profile_rms_m": self.model_error.rms_m,
            "max_speed_ratio": self.plan.limits.max_speed_ratio,
            "max_accel_ratio": self.plan.limits.max_accel_ratio,
            "limits_ok": self.plan.limits.ok,
            "eligible": self.eligible,
            "gain": self.gain,
            "update_norm_m": self.update_norm_m,
            "fold_closest_m": None if fold is None else fold.min_distance_m,
            "fold_grasp_time_s": None if fold is None else fold.grasp_time_s,
            "wall_time_s": self.wall_time_s,
            "aim": self.aim,
            "measured_profile": self.measured.profile,
        }


@dataclass(frozen=True)
class Refinement:
    """The loop's result: every execution, and the best eligible one.

    Attributes:
        iterations: Every execution, in order.
        best_index: Index into ``iterations`` of the best eligible execution.
        stop_reason: ``"tolerance"``, ``"iterations"`` or ``"no improvement"``.
        target: The target profile (N, 2) (m).
    """

    iterations: list[Iteration]
    best_index: int
    stop_reason: str
    target: np.ndarray = field(repr=False)

    @property
    def best(self) -> Iteration:
        """The best eligible execution."""
        return self.iterations[self.best_index]

    @property
    def plan(self) -> Plan:
        """The refined plan: the best eligible execution's."""
        return self.best.plan

    def summary(self) -> dict:
        """The JSON-ready content of ``refine.json``."""
        return {
            "iterations": [it.as_dict() for it in self.iterations],
            "best_iteration": self.best.index,
            "stop_reason": self.stop_reason,
            "target": self.target,
            "law": "aim shift (modifier adaptation), gain halved on a worse execution",
        }


def _aimed_problem(problem: Problem, aim: np.ndarray, start_xz: np.ndarray) -> Problem:
    """``problem`` with the optimiser aimed at ``aim`` from a fixed start grasp point."""
    return replace(problem, target=aim, start_grasp=(float(start_xz[0]), float(start_xz[1])))


def _model_profile(problem: Problem, trajectory: Trajectory) -> np.ndarray:
    """The model's side-view profile at the stop, mean of the two hand columns, (N, 2) (m)."""
    from .simulate import simulate

    stop = simulate(problem, trajectory, fold=False, warn_limits=False).cloth[-1]
    return 0.5 * (stop[:, 0][:, [0, 2]] + stop[:, -1][:, [0, 2]])


def identify_model(problem: Problem, executed: ExecutedCloth) -> Problem:
    """``problem`` with lambda and kappa fitted to an execution's motion (``fit-lambda``).

    An execution that cannot identify them (:class:`~foldopt.errors.DataError`) leaves the
    model as it is.
    """
    from .errors import DataError
    from .identify import fit_lambda, markers_from_cloth

    k = int(executed.stop_index)
    data = markers_from_cloth(executed.t[: k + 1], executed.cloth[: k + 1], source="execution")
    try:
        fit = fit_lambda(problem, data, fit_sag=True)
    except DataError:
        return problem
    sag = problem.cloth.sag if fit.sag is None else fit.sag
    fitted = problem.with_lam(fit.lam)
    return replace(fitted, cloth=replace(fitted.cloth, sag=float(sag)))


LAWS = ("shift", "identify")


def refine(
    problem: Problem,
    plan: Plan,
    executor: Executor,
    iterations: int = 10,
    tol_m: float = 0.005,
    gain: float = 1.0,
    min_gain: float = 0.1,
    law: str = "shift",
    progress: bool = False,
) -> Refinement:
    """Refine ``plan`` by executing it and correcting the optimiser's aim (module docstring).

    Args:
        problem: The problem the plan was made for (its target is the goal).
        plan: The plan to start from (executed first, as iteration 0).
        executor: Runs a trajectory (:class:`Executor`).
        iterations: Most executions, the first included (>= 1).
        tol_m: Stop when the executed profile is within this RMS of the target (m).
        gain: First learning gain (> 0).
        min_gain: Stop when the gain would fall below this without improvement.
        law: ``"shift"`` (the model as the problem gives it) or ``"identify"`` (lambda and
            kappa re-fitted to every execution, the aim correcting what they do not explain).
        progress: Show a progress bar over the executions.

    Returns:
        The :class:`Refinement`; ``.plan`` is the best eligible execution's plan.

    Raises:
        SolverError: No plan within the limits was executed (a given plan beyond the limits and
            every re-plan failed), or a bad argument.
        FoldoptError: The executor's, as it raised it (a diverging physics run is a
            :class:`~foldopt.errors.PhysicsError`).
    """
    if (
        iterations < 1
        or not gain > 0
        or not 0 < min_gain <= gain
        or not tol_m >= 0
        or law not in LAWS
    ):
        raise SolverError(
            f"refine: need iterations >= 1, gain > 0, 0 < min_gain <= gain, tol >= 0, law in "
            f"{LAWS}; got {iterations}, {gain}, {min_gain}, {tol_m}, {law!r}"
        )
    target = np.asarray(plan.target if problem.target is None else problem.target, float)
    start_xz = np.asarray(plan.trajectory.grasp[0, 0][[0, 2]], float)
    link = problem.cloth.link_m
    bar = _bar(iterations, progress)
    history: list[Iteration] = []
    best: Iteration | None = None
    model = problem  # the model the optimiser plans with
    aim, g, current, stop_reason = target.copy(), 0.0, plan, "iterations"
    try:
        for k in range(iterations):
            t0 = time.perf_counter()
            if k > 0:
                base = best if best is not None else history[-1]
                # what the planning model does not explain of the base execution
                residual = base.measured.profile - _model_profile(model, base.plan.trajectory)
                full = correct_links(target - residual, link)
                aim = correct_links((1 - g) * base.aim + g * full, link)
                current = _replan(model, aim, start_xz, base.plan)
            executed = executor.execute(problem, current.trajectory)
            measured = measure(problem, executed, target)
            base_aim = target if best is None else best.aim
            step = Iteration(
                index=k,
                plan=current,
                aim=aim,
                measured=measured,
                model_error=_model_error(problem, current, target),
                gain=g,
                update_norm_m=float(np.sqrt(np.mean(np.sum((aim - base_aim) ** 2, axis=1)))),
                eligible=current.limits.ok,
                wall_time_s=time.perf_counter() - t0,
            )
            history.append(step)
            improved = step.eligible and (best is None or step.rms_m < best.rms_m)
            if improved:
                best = step
                if law == "identify":
                    model = identify_model(problem, executed)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"best {1e3 * (best or step).rms_m:.1f} mm")
            if best is not None and best.rms_m <= tol_m:
                stop_reason = "tolerance"
                break
            # the next gain: the first step full, then halved after a worse execution
            g = gain if k == 0 or improved else 0.5 * (g or gain)
            if g < min_gain:
                stop_reason = "no improvement"
                break
    finally:
        if bar is not None:
            bar.close()
    if best is None:
        raise SolverError(
            f"{problem.source}: refine executed no plan within the limits (the given plan breaks "
            "them and no re-plan was executed; run more iterations)"
        )
    return Refinement(history, history.index(best), stop_reason, target)


def _replan(model: Problem, aim: np.ndarray, start_xz, warm: Plan) -> Plan:
    from .planners import plan_optimize

    return plan_optimize(_aimed_problem(model, aim, start_xz), warm_start=warm.solution)


def _model_error(problem: Problem, plan: Plan, target: np.ndarray) -> ProfileError:
    """The problem's model's own profile at the stop of ``plan`` against the target."""
    return compare_profile(plan.simulation.cloth[-1], target, 0)


def _bar(total: int, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="refine")


__all__ = [
    "ExecutedCloth",
    "Executor",
    "Iteration",
    "Measured",
    "Refinement",
    "correct_links",
    "measure",
    "next_aim",
    "refine",
]
