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

**Laws.** ``shift`` (above, the planning model as the problem gives it); ``ilc`` (a step of the
model's own profile by the measured error, solved near the base trajectory: the optimiser's
profile stage with ``rho |x - x_b|^2`` added, a norm-optimal ILC step through the model's
sensitivity); ``identify`` (the ``ilc`` step on a planning model whose lambda and kappa are
re-fitted to the best execution by ``fit-lambda``, so that the step corrects only what the
re-fitted model does not explain). Their measured behaviour is in the README ("Refinement").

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


@dataclass(frozen=True)
class Iteration:
    """One execution of the loop.

    Attributes:
        index: 0 for the given plan, then 1, 2, ...
        plan: The plan executed (its ``target`` is the aim it was made for).
        aim: The profile the optimiser aimed at (N, 2) (m).
        measured: The execution measured against the target.
        model_error: The problem's model's own profile at the stop against the target.
        gain: The gain of the update that made this aim (0 for the given plan).
        update_norm_m: RMS over joints of the aim's change from the best before it (m).
        lam: lambda (s/m) of the planning model after this execution (``identify`` re-fits).
        sag: kappa of the planning model after this execution.
        wall_time_s: Wall time of the execution and the re-plan before it (s).
    """

    index: int
    plan: Plan
    aim: np.ndarray
    measured: Measured
    model_error: ProfileError
    gain: float
    update_norm_m: float
    lam: float
    sag: float
    wall_time_s: float

    @property
    def rms_m(self) -> float:
        """Executed hand 1 profile error at the stop (m RMS)."""
        return self.measured.hand1.rms_m

    @property
    def eligible(self) -> bool:
        """Whether the plan may be returned: every limit met on its samples."""
        return self.plan.limits.ok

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
            "lam": self.lam,
            "sag": self.sag,
            "wall_time_s": self.wall_time_s,
            "aim": self.aim,
            "measured_profile": self.measured.profile,
            "measured_hand1": self.measured.hand1.achieved,
            "measured_hand2": self.measured.hand2.achieved,
            "status": self.plan.status,
            "plan_lam": self.plan.lam,
            "solution": self.plan.solution,
            "trajectory_file": trajectory_file(self.index),
        }


@dataclass(frozen=True)
class Refinement:
    """The loop's result: every execution, and the best eligible one.

    Attributes:
        iterations: Every execution, in order.
        best_index: Index into ``iterations`` of the best eligible execution, or None when
            none was eligible (a given plan beyond the limits, executed once).
        stop_reason: ``"tolerance"``, ``"iterations"``, ``"no improvement"`` (the gain fell
            below ``min_gain``, or no step could be planned) or ``"converged"`` (the update no
            longer changes the motion).
        target: The target profile (N, 2) (m).
        law: The update law.
        next_gain: The gain the next update would use (for the markers workflow).
    """

    iterations: list[Iteration]
    best_index: int | None
    stop_reason: str
    target: np.ndarray = field(repr=False)
    law: str = "ilc"
    next_gain: float = 1.0
    settings: dict = field(default_factory=dict)

    @property
    def best(self) -> Iteration:
        """The best eligible execution."""
        if self.best_index is None:
            raise SolverError("refine: no execution within the limits yet")
        return self.iterations[self.best_index]

    @property
    def plan(self) -> Plan:
        """The refined plan: the best eligible execution's."""
        return self.best.plan

    def summary(self) -> dict:
        """The JSON-ready content of ``refine.json``."""
        return {
            "iterations": [it.as_dict() for it in self.iterations],
            "best_iteration": None if self.best_index is None else self.best.index,
            "stop_reason": self.stop_reason,
            "law": self.law,
            "next_gain": self.next_gain,
            "target": self.target,
            **self.settings,
        }


LAWS = ("ilc", "identify", "shift")


def trajectory_file(index: int) -> str:
    """Where a plan folder keeps the trajectory of execution ``index``."""
    return f"refine/trajectory_{index:03d}.csv"


@dataclass(frozen=True)
class RefineRecord:
    """What refine adds to a plan's ``plan.json``.

    Attributes:
        iteration: The execution this plan is (or, not yet executed, will be).
        executed: Whether it was executed (the markers workflow writes the next plan to run).
        law: The update law.
        aim: The profile the optimiser aimed at (N, 2) (m).
        physics_profile_rms_m: Its executed profile error at the stop (m), if executed.
    """

    iteration: int
    executed: bool
    law: str
    aim: np.ndarray
    physics_profile_rms_m: float | None

    def as_dict(self) -> dict:
        """JSON-ready values, under ``refine`` in ``plan.json``."""
        return {
            "refine": {
                "iteration": self.iteration,
                "executed": self.executed,
                "law": self.law,
                "aim": self.aim,
                "physics_profile_rms_m": self.physics_profile_rms_m,
            }
        }


def as_refined(problem: Problem, plan: Plan, record_: RefineRecord) -> Plan:
    """``plan`` measured against the problem's true target, with refine's record (what
    ``plan.json`` says of a refined plan: its model profile is off the target on purpose)."""
    from .plan import finish_plan

    return finish_plan(
        problem,
        plan.method,
        plan.status,
        plan.trajectory,
        problem.target,
        plan.solve_time_s,
        plan.retime_time_s,
        plan.iterations,
        record_,
        solution=plan.solution,
        warn_target=False,
    )


def _profile(achieved, target: np.ndarray) -> ProfileError:
    achieved = np.asarray(achieved, float)
    d = np.linalg.norm(achieved - target, axis=1)
    return ProfileError(achieved, d, float(np.sqrt(np.mean(d**2))), float(d.max()))


def restore_loop(problem: Problem, plan: Plan, summary: dict, folder) -> Loop:
    """The :class:`Loop` a plan folder's ``refine.json`` describes (the markers workflow).

    Raises:
        DataError: ``refine.json`` or a trajectory it names is malformed.
    """
    from pathlib import Path

    from .errors import DataError
    from .plan import finish_plan
    from .trajectory import read_trajectory

    folder = Path(folder)
    where = folder / "refine.json"
    try:
        loop = start_loop(problem, plan, summary["law"], summary["gain"], summary["min_gain"])
        loop.start_xz = np.asarray(summary["start_xz"], float)
        loop.duration_s, loop.lam, loop.sag = (
            float(summary["duration_s"]),
            float(summary["lam"]),
            float(summary["sag"]),
        )
        target = np.asarray(summary["target"], float)
        if target.shape != problem.target.shape or np.abs(target - problem.target).max() > 1e-9:
            raise DataError(f"{where}: its target is not the problem's")
        for e in summary["iterations"]:
            traj = read_trajectory(folder / e["trajectory_file"])
            model = planning_model(problem, loop.duration_s, e["plan_lam"], e["sag"])
            aim = np.asarray(e["aim"], float)
            sol = None if e["solution"] is None else np.asarray(e["solution"], float)
            rec = RefineRecord(e["iteration"], True, loop.law, aim, e["physics_profile_rms_m"])
            made = finish_plan(
                _aimed_problem(model, aim, loop.start_xz),
                "optimize" if e["iteration"] else plan.method,
                e["status"],
                traj,
                aim,
                0.0,
                0.0,
                0,
                rec,
                solution=sol,
                warn_target=False,
            )
            h1, h2 = _profile(e["measured_hand1"], target), _profile(e["measured_hand2"], target)
            loop.history.append(
                Iteration(
                    index=int(e["iteration"]),
                    plan=made,
                    aim=aim,
                    measured=Measured(h1, h2, 0.5 * (h1.achieved + h2.achieved), None),
                    model_error=compare_profile(made.simulation.cloth[-1], target, 0),
                    gain=float(e["gain"]),
                    update_norm_m=float(e["update_norm_m"]),
                    lam=float(e["lam"]),
                    sag=float(e["sag"]),
                    wall_time_s=float(e["wall_time_s"]),
                )
            )
        loop.next_gain = float(summary["next_gain"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise DataError(f"{where}: malformed ({type(exc).__name__}: {exc})") from None
    return loop


#: Proximity weight of the ``ilc`` law's step (mm^2 per unit of the NLP's scaled variables).
ILC_PROXIMITY = 100.0


def _aimed_problem(problem: Problem, aim: np.ndarray, start_xz: np.ndarray) -> Problem:
    """``problem`` with the optimiser aimed at ``aim`` from a fixed start grasp point."""
    return replace(problem, target=aim, start_grasp=(float(start_xz[0]), float(start_xz[1])))


def planning_model(problem: Problem, duration_s: float, lam: float, sag: float) -> Problem:
    """The model refine plans with: ``problem`` at a fixed T (refine keeps it), lambda, kappa."""
    motion = replace(problem.motion, duration_s=float(duration_s), min_s=None, max_s=None)
    fitted = replace(problem, motion=motion).with_lam(lam)
    return replace(fitted, cloth=replace(fitted.cloth, sag=float(sag)))


def _model_profile(problem: Problem, trajectory: Trajectory) -> np.ndarray:
    """The model's side-view profile at the stop, mean of the two hand columns, (N, 2) (m)."""
    from .simulate import simulate

    stop = simulate(problem, trajectory, fold=False, warn_limits=False).cloth[-1]
    return 0.5 * (stop[:, 0][:, [0, 2]] + stop[:, -1][:, [0, 2]])


def identify_model(model: Problem, executed: ExecutedCloth) -> Problem:
    """``model`` with lambda and kappa fitted to an execution's motion (``fit-lambda``).

    An execution that cannot identify them (:class:`~foldopt.errors.DataError`) leaves the
    model as it is.
    """
    from .errors import DataError
    from .identify import fit_lambda, markers_from_cloth

    k = int(executed.stop_index)
    data = markers_from_cloth(executed.t[: k + 1], executed.cloth[: k + 1], source="execution")
    try:
        fit = fit_lambda(model, data, fit_sag=True)
    except DataError:
        return model
    sag = model.cloth.sag if fit.sag is None else fit.sag
    return planning_model(model, model.motion.duration_s, fit.lam, sag)


def propose(
    model: Problem,
    target: np.ndarray,
    base: Iteration,
    gain: float,
    law: str,
    start_xz: np.ndarray,
) -> tuple[np.ndarray, Plan]:
    """The next aim and plan from the ``base`` execution (module docstring).

    Raises:
        SolverError: The optimiser failed on the aim.
    """
    from .planners import plan_optimize

    predicted = _model_profile(model, base.plan.trajectory)
    error = base.measured.profile - target
    link = model.cloth.link_m
    if law in ("ilc", "identify") and base.plan.solution is not None:
        aim = predicted - gain * error
        proximity = ILC_PROXIMITY
    else:
        # what the planning model does not explain of the base execution, taken off the target
        full = correct_links(target - (base.measured.profile - predicted), link)
        aim = correct_links((1 - gain) * base.aim + gain * full, link)
        proximity = None
    plan = plan_optimize(
        _aimed_problem(model, aim, start_xz), warm_start=base.plan.solution, proximity=proximity
    )
    return aim, plan


def record(
    problem: Problem,
    index: int,
    plan: Plan,
    aim: np.ndarray,
    executed: ExecutedCloth,
    gain: float,
    base_aim: np.ndarray,
    model: Problem,
    started: float,
) -> Iteration:
    """An execution measured against the problem's target: one :class:`Iteration`."""
    target = problem.target
    return Iteration(
        index=index,
        plan=plan,
        aim=aim,
        measured=measure(problem, executed, target),
        model_error=compare_profile(plan.simulation.cloth[-1], target, 0),
        gain=gain,
        update_norm_m=float(np.sqrt(np.mean(np.sum((aim - base_aim) ** 2, axis=1)))),
        lam=model.cloth.lam_s_per_m,
        sag=model.cloth.sag,
        wall_time_s=time.perf_counter() - started,
    )


def best_of(history: list[Iteration]) -> Iteration | None:
    """The eligible execution with the smallest profile error (the earliest of equals)."""
    eligible = [it for it in history if it.eligible]
    return min(eligible, key=lambda it: it.rms_m) if eligible else None


@dataclass
class Loop:
    """The loop's state between executions; the markers workflow keeps it in ``refine.json``.

    Attributes:
        problem: The problem (its target is the goal).
        law: The update law.
        gain: The first gain.
        min_gain: The smallest gain tried.
        start_xz: The start grasp point (x, z) (m), kept fixed.
        duration_s: T (s), kept fixed.
        lam: lambda (s/m) of the planning model before any execution.
        sag: kappa of the planning model before any execution.
        history: Every execution so far.
        next_gain: The gain of the next update.
    """

    problem: Problem
    law: str
    gain: float
    min_gain: float
    start_xz: np.ndarray
    duration_s: float
    lam: float
    sag: float
    history: list[Iteration] = field(default_factory=list)
    next_gain: float = 1.0

    @property
    def best(self) -> Iteration | None:
        """The best eligible execution so far."""
        return best_of(self.history)

    def model(self) -> Problem:
        """The planning model: the best execution's lambda and kappa (``identify`` re-fits)."""
        best = self.best
        lam, sag = (self.lam, self.sag) if best is None else (best.lam, best.sag)
        return planning_model(self.problem, self.duration_s, lam, sag)

    def add(self, plan: Plan, aim: np.ndarray, gain: float, executed: ExecutedCloth) -> Iteration:
        """Record an execution of ``plan`` (made for ``aim`` with ``gain``); update the gain."""
        t0 = time.perf_counter()
        before = self.best
        model = self.model()
        base_aim = self.problem.target if before is None else before.aim
        step = record(
            self.problem, len(self.history), plan, aim, executed, gain, base_aim, model, t0
        )
        improved = step.eligible and (before is None or step.rms_m < before.rms_m)
        if improved and self.law == "identify":
            fitted = identify_model(model, executed)
            step = replace(step, lam=fitted.cloth.lam_s_per_m, sag=fitted.cloth.sag)
        self.history.append(step)
        self.next_gain = self.gain if (improved or len(self.history) == 1) else 0.5 * gain
        return step

    def propose(self) -> tuple[np.ndarray, Plan, float]:
        """The next aim, plan and gain, from the best execution (or the last, if none was
        eligible); a step the optimiser cannot take is halved.

        Raises:
            SolverError: No step down to ``min_gain`` could be planned.
        """
        base = self.best if self.best is not None else self.history[-1]
        g = self.next_gain
        while g >= self.min_gain:
            try:
                aim, plan = propose(
                    self.model(), self.problem.target, base, g, self.law, self.start_xz
                )
                return aim, plan, g
            except SolverError:
                g *= 0.5
        raise SolverError(
            f"{self.problem.source}: refine could not plan a step from iteration {base.index} "
            f"(the optimiser failed down to gain {self.min_gain})"
        )

    def stop_reason(self, iterations: int, tol_m: float) -> str | None:
        """Why the loop should stop now, or None to go on."""
        best = self.best
        if best is not None and best.rms_m <= tol_m:
            return "tolerance"
        if len(self.history) >= iterations:
            return "iterations"
        if self.next_gain < self.min_gain:
            return "no improvement"
        return None

    def result(self, stop_reason: str) -> Refinement:
        """The :class:`Refinement` so far."""
        best = self.best
        index = None if best is None else self.history.index(best)
        settings = {
            "gain": self.gain,
            "min_gain": self.min_gain,
            "start_xz": self.start_xz,
            "duration_s": self.duration_s,
            "lam": self.lam,
            "sag": self.sag,
        }
        return Refinement(
            list(self.history),
            index,
            stop_reason,
            self.problem.target,
            self.law,
            self.next_gain,
            settings,
        )


def refine(
    problem: Problem,
    plan: Plan,
    executor: Executor,
    iterations: int = 10,
    tol_m: float = 0.005,
    gain: float = 1.0,
    min_gain: float = 0.1,
    law: str = "ilc",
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
        law: ``"ilc"``, ``"shift"`` or ``"identify"`` (module docstring).
        progress: Show a progress bar over the executions.

    Returns:
        The :class:`Refinement`; ``.plan`` is the best eligible execution's plan.

    Raises:
        SolverError: No plan within the limits was executed (a given plan beyond the limits and
            no re-plan succeeded), or a bad argument.
        FoldoptError: The executor's, as it raised it (a diverging physics run is a
            :class:`~foldopt.errors.PhysicsError`).
    """
    check_settings(iterations, tol_m, gain, min_gain, law)
    loop = start_loop(problem, plan, law, gain, min_gain)
    bar = _bar(iterations, progress)
    aim, current, g = problem.target, plan, 0.0
    try:
        while True:
            loop.add(current, aim, g, executor.execute(problem, current.trajectory))
            _tick(bar, loop)
            reason = loop.stop_reason(iterations, tol_m)
            if reason is not None:
                break
            try:
                aim, current, g = loop.propose()
            except SolverError:
                if loop.best is None:
                    raise
                reason = "no improvement"
                break
            if _same_motion(current.trajectory, loop.best or loop.history[-1]):
                reason = "converged"  # the update no longer changes the motion
                break
    finally:
        if bar is not None:
            bar.close()
    if loop.best is None:
        raise SolverError(
            f"{problem.source}: refine executed no plan within the limits (the given plan breaks "
            "them and no re-plan succeeded)"
        )
    return loop.result(reason)


def _same_motion(trajectory: Trajectory, base: Iteration) -> bool:
    """Whether ``trajectory`` is the base execution's, to 1 nm / 1 nrad on every sample."""
    q = base.plan.trajectory.q
    return trajectory.q.shape == q.shape and float(np.abs(trajectory.q - q).max()) < 1e-9


def start_loop(problem: Problem, plan: Plan, law: str, gain: float, min_gain: float) -> Loop:
    """A new :class:`Loop` for ``plan`` (its T and start grasp point are kept)."""
    if problem.target is None:
        problem = replace(problem, target=np.asarray(plan.target, float))
    return Loop(
        problem=problem,
        law=law,
        gain=gain,
        min_gain=min_gain,
        start_xz=np.asarray(plan.trajectory.grasp[0, 0][[0, 2]], float),
        duration_s=plan.duration_s,
        lam=plan.lam,
        sag=problem.cloth.sag,
        next_gain=gain,
    )


def check_settings(iterations: int, tol_m: float, gain: float, min_gain: float, law: str):
    """Raise a one-line :class:`SolverError` for settings the loop cannot run with."""
    ok = iterations >= 1 and gain > 0 and 0 < min_gain <= gain and tol_m >= 0 and law in LAWS
    if not ok:
        raise SolverError(
            f"refine: need iterations >= 1, gain > 0, 0 < min_gain <= gain, tol >= 0 and a law "
            f"in {', '.join(LAWS)}; got {iterations}, {gain}, {min_gain}, {tol_m}, {law!r}"
        )


def _tick(bar, loop: Loop) -> None:
    if bar is not None:
        bar.update(1)
        shown = loop.best if loop.best is not None else loop.history[-1]
        bar.set_postfix_str(f"best {1e3 * shown.rms_m:.1f} mm")


def _bar(total: int, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="refine")


__all__ = [
    "LAWS",
    "ExecutedCloth",
    "Executor",
    "Iteration",
    "Loop",
    "Measured",
    "RefineRecord",
    "Refinement",
    "as_refined",
    "correct_links",
    "restore_loop",
    "measure",
    "propose",
    "refine",
]
