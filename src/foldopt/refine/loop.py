"""The loop of :mod:`foldopt.refine`: executions, the best one, the stop rules."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import SolverError
from ..execution.executor import Execution, Executor
from ..plan import Plan, ProfileError, compare_profile
from ..problem import Problem
from ..trajectory import Trajectory
from ..util import progress_bar
from .check import Check
from .law import Measured, identify_model, measure, planning_model, propose
from .settings import RefineSettings
from .surrogate import Sensitivity, SurrogateRecord, sensitivity, surrogate_step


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
        """Executed hand 1 profile error at the stop (m RMS); of the members' mean for an
        ensemble, so that the best plan is the best in the mean."""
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
            "mean_profile_rms_m": self.measured.hand1.rms_m,
            "spread_rms_m": self.measured.spread_m,
            "members": self.measured.members,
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
        check: The best plan re-run from perturbed starts (:mod:`foldopt.refine.check`),
            None when not checked.
    """

    iterations: list[Iteration]
    best_index: int | None
    stop_reason: str
    target: np.ndarray = field(repr=False)
    law: str
    next_gain: float = 1.0
    settings: dict = field(default_factory=dict)
    check: Check | None = None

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
            "check": None if self.check is None else self.check.as_dict(),
            "target": self.target,
            **self.settings,
        }


def trajectory_file(index: int) -> str:
    """Where a plan folder keeps the trajectory of execution ``index``."""
    return f"refine/trajectory_{index:03d}.csv"


def record(
    problem: Problem,
    index: int,
    plan: Plan,
    aim: np.ndarray,
    executed: Execution,
    gain: float,
    base_aim: np.ndarray,
    model: Problem,
    started: float,
) -> Iteration:
    """An execution measured against the problem's target: one :class:`Iteration`."""
    target = problem.target_profile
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
        surrogate: The ``surrogate`` law's cheaper physics (:mod:`foldopt.refine.surrogate`).
        sensitivity: Its sensitivity, taken at the first base and secant-corrected by every
            execution since; surrogate_runs: how many runs it took.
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
    surrogate: Executor | None = None
    sensitivity: Sensitivity | None = field(default=None, repr=False)
    surrogate_runs: int = 0

    @property
    def best(self) -> Iteration | None:
        """The best eligible execution so far."""
        return best_of(self.history)

    def model(self) -> Problem:
        """The planning model: the best execution's lambda and kappa (``identify`` re-fits)."""
        best = self.best
        lam, sag = (self.lam, self.sag) if best is None else (best.lam, best.sag)
        return planning_model(self.problem, self.duration_s, lam, sag)

    def add(
        self,
        plan: Plan,
        aim: np.ndarray,
        gain: float,
        executed: Execution,
        started: float | None = None,
    ) -> Iteration:
        """Record an execution of ``plan`` (made for ``aim`` with ``gain``); update the gain."""
        t0 = time.perf_counter() if started is None else started  # the re-plan's start
        before = self.best
        model = self.model()
        base_aim = self.problem.target_profile if before is None else before.aim
        step = record(
            self.problem, len(self.history), plan, aim, executed, gain, base_aim, model, t0
        )
        improved = step.eligible and (before is None or step.rms_m < before.rms_m)
        if improved and self.law == "identify":
            fitted = identify_model(model, executed)
            step = replace(step, lam=fitted.cloth.lam_s_per_m, sag=fitted.cloth.sag)
        if self.sensitivity is not None and isinstance(plan.record, SurrogateRecord):
            # what the executed cloth did for the step from its base corrects J (Broyden)
            change = step.measured.profile - self.base().measured.profile
            self.sensitivity = self.sensitivity.corrected(plan.record.coefficients, change)
        self.history.append(step)
        self.next_gain = self.gain if (improved or len(self.history) == 1) else 0.5 * gain
        return step

    def propose(self) -> tuple[np.ndarray, Plan, float]:
        """The next aim, plan and gain, from the best execution (or the last, if none was
        eligible); a step the optimiser cannot take is halved.

        Raises:
            SolverError: No step down to ``min_gain`` could be planned.
        """
        base = self.base()
        g = self.next_gain
        # the surrogate's runs (and a missing surrogate) are errors of their own, not a step
        sens = self._sensitivity_at(base) if self.law == "surrogate" else None
        while g >= self.min_gain:
            try:
                if sens is not None:
                    aim, plan = surrogate_step(
                        self.model(), self.problem.target_profile, base, g, sens
                    )
                else:
                    aim, plan = propose(
                        self.model(), self.problem.target_profile, base, g, self.law, self.start_xz
                    )
                return aim, plan, g
            except SolverError:
                g *= 0.5
        raise SolverError(
            f"{self.problem.source}: refine could not plan a step from iteration {base.index} "
            f"(the optimiser failed down to gain {self.min_gain})"
        )

    def base(self) -> Iteration:
        """The execution the next step starts from: the best, or the last if none is eligible."""
        return self.best if self.best is not None else self.history[-1]

    def _sensitivity_at(self, base: Iteration) -> Sensitivity:
        """The surrogate's sensitivity: its runs at the first base, then secant-corrected by
        every execution (:meth:`add`)."""
        if self.sensitivity is None:
            if self.surrogate is None:
                raise SolverError("refine: the surrogate law needs a surrogate executor")
            self.sensitivity = sensitivity(self.problem, base.plan.trajectory, self.surrogate)
            self.surrogate_runs += self.sensitivity.runs
        return self.sensitivity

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
            "surrogate_runs": self.surrogate_runs,
        }
        return Refinement(
            list(self.history),
            index,
            stop_reason,
            self.problem.target_profile,
            self.law,
            self.next_gain,
            settings,
        )


def refine(
    problem: Problem,
    plan: Plan,
    executor: Executor,
    iterations: int = RefineSettings.iterations,
    tol_m: float = RefineSettings.tol_m,
    gain: float = RefineSettings.gain,
    min_gain: float = RefineSettings.min_gain,
    law: str = RefineSettings.law,
    progress: bool = False,
    surrogate: Executor | None = None,
) -> Refinement:
    """Refine ``plan`` by executing it and correcting the optimiser's aim (module docstring).

    Args:
        problem: The problem the plan was made for (its target is the goal).
        plan: The plan to start from (executed first, as iteration 0).
        executor: Runs a trajectory (:class:`Executor`).
        iterations, tol_m, gain, min_gain, law: The loop's settings
            (:class:`~foldopt.refine.settings.RefineSettings`, whose defaults they are; law
            ``"surrogate"``, ``"ilc"``, ``"shift"`` or ``"identify"``, module docstring).
        progress: Show a progress bar over the executions.
        surrogate: The ``surrogate`` law's cheaper physics (required by it; for example
            ``default_surrogate(problem)`` (:mod:`~foldopt.refine.surrogate`),
            :mod:`foldopt.refine.surrogate`).

    Returns:
        The :class:`Refinement`; ``.plan`` is the best eligible execution's plan.

    Raises:
        SolverError: No plan within the limits was executed (a given plan beyond the limits and
            no re-plan succeeded), or a bad argument.
        FoldoptError: The executor's, as it raised it (a diverging physics run is a
            :class:`~foldopt.errors.PhysicsError`).
    """
    s = RefineSettings(law, iterations, tol_m, gain, min_gain)  # checked
    if s.law == "surrogate" and surrogate is None:
        raise SolverError("refine: the surrogate law needs a surrogate executor")
    loop = start_loop(problem, plan, s.law, s.gain, s.min_gain)
    loop.surrogate = surrogate
    aim, current, g = loop.problem.target_profile, plan, 0.0
    started = time.perf_counter()
    with progress_bar(s.iterations, "refine", progress) as bar:
        while True:
            loop.add(current, aim, g, executor.execute(problem, current.trajectory), started)
            _tick(bar, loop)
            reason = loop.stop_reason(s.iterations, s.tol_m)
            if reason is not None:
                break
            started = time.perf_counter()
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
    grasp = plan.trajectory.grasp
    if grasp is None:
        grasp = problem.robot.grasp_points_batch(plan.trajectory.q)
    return Loop(
        problem=problem,
        law=law,
        gain=gain,
        min_gain=min_gain,
        start_xz=np.asarray(grasp[0, 0][[0, 2]], float),
        duration_s=plan.duration_s,
        lam=plan.lam,
        sag=problem.cloth.sag,
        next_gain=gain,
    )


def _tick(bar, loop: Loop) -> None:
    if bar is not None:
        bar.update(1)
        shown = loop.best if loop.best is not None else loop.history[-1]
        bar.set_postfix_str(f"best {1e3 * shown.rms_m:.1f} mm")
