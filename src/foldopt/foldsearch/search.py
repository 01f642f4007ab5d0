"""The fold search: CMA-ES over the motion family, with the physics as the judge.

Stages, each recorded in the :class:`~foldopt.foldsearch.history.History` as it goes:

1. **search**: CMA-ES (``cma``) on the unit cube of the family's parameters
   (:mod:`~foldopt.foldsearch.family`), minimising the capture score
   (:mod:`~foldopt.foldsearch.capture`) of each candidate run once by the *search executor*
   (``[search] grid`` and ``timestep``: a coarser cloth, or the problem's own), from a start point
   (``--start``, ``[search] start``, or the paper's motion in outline; :func:`start_point`) that is
   itself the first candidate, so that the stage's best is never worse than its start by the search
   cloth's score (confirmation and the robust stage then rank on their own cloths). A candidate
   whose motion does not fit the duration is scored without a run (a penalty above every real score,
   growing with the excess); a run that fails (diverges) is recorded as failed, scored with a
   penalty, and the search goes on. The stage stops when the next
   generation would take it beyond ``[search] budget`` runs, or when CMA-ES stops.
2. **robust** (``[search] robust = K > 0``): CMA-ES again, from the search's best distinct
   candidates that were graspable (``[search] restarts`` runs, each with its share of
   ``robust_budget``; :mod:`~foldopt.foldsearch.robust` says which start where), each
   candidate run on the nominal cloth and K perturbed ones: by default K **fresh draws** of the
   perturbation set for every generation, the incumbent re-run on each, candidates ranked by
   their pooled success (:mod:`~foldopt.foldsearch.robust`, which has the rules; with
   ``robust_fresh = false``, K fixed cloths). Its score is the mean over the K + 1 runs of
   ``max(score, ROBUST_FLOOR)`` (a run caught with a margin counts as caught: the optimiser is
   not paid for trading one run's miss for another's margin), each at most ``[search]
   robust_cap`` if set (:func:`~foldopt.foldsearch.runner.robust_score`). With ``[search]
   robust_screen = S`` a generation runs every candidate on the nominal cloth first, and only
   those whose nominal score is at most S (best first, as many as the budget leaves room for)
   on the K perturbed ones: a candidate far from a fold costs one run, not K + 1. A screened-out
   candidate is scored by its nominal run (above S; one near a fold but cut for the budget, S
   at best), its unrun cloths counted as not graspable; a candidate run on every cloth by its
   robust score capped at S (the mean itself in ``extra["robust_mean"]``), so that one near a
   fold ranks above every one far from it.
3. **confirm**: the ``[search] confirm`` best distinct candidates (of the robust stage if it
   ran) on the *confirm executor* (the problem's ``[physics]`` cloth; with the robust stage's
   K fixed cloths too, or, after fresh draws, ``[search] confirm_draws`` new ones that no
   candidate was scored on, and then the search's start too when it is not among them); the
   best of them is the result. When the confirm executor *is* the
   search executor (the search ran on the problem's cloth), the physics is deterministic and
   a confirmation would repeat the search's runs: they are taken over without running, with
   their uncapped robust score (a screened-out candidate, run on the nominal cloth only, is run
   on all).
4. **trials**: the result under ``[search] trials`` fresh draws of the perturbation set (not
   the robust stage's), on the confirm executor: the success rate with its 95 % interval.
5. **cross-check** (``[search] cross_check = N``): the first N of those draws again on MuJoCo
   at its default step (:func:`cross_check_cloth`), the independent check of a judge that is
   another engine or step.

Resume: CMA-ES is deterministic for its seed (its samples come from a private generator, never
NumPy's global one), so a search asked again with the same problem, settings and seed asks for
the same candidates in the same order; those the history holds are not run again (a recorded
search candidate must equal the one asked for, else the history is of another search: an
error). Confirmations and trials are recorded by the candidate they ran, so a search resumed
with a larger budget that finds a better candidate confirms and tries that one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import ProblemError
from ..util import progress_bar
from .capture import CaptureGoal, goal_of
from .cmaes import INFEASIBLE_SCORE, cma_stage, new_cma
from .confirm import confirm_and_try, trials_of
from .family import MotionFamily, family_of
from .history import Evaluation, History
from .perturb import sample_perturbations
from .robust import robust_stage
from .runner import FAILED_SCORE, CandidateRunner, rank_key
from .start import default_start, start_from, start_of, start_point

# goal_of, trials_of, FAILED_SCORE and the start points are defined in capture, confirm, runner
# and start; they stay importable from here
__all__ = [
    "FAILED_SCORE",
    "INFEASIBLE_SCORE",
    "SearchOutcome",
    "default_start",
    "fold_search",
    "fold_search_on",
    "goal_of",
    "cross_check_cloth",
    "search_cloth",
    "start_from",
    "start_of",
    "start_point",
    "trials_of",
]


def search_cloth(problem) -> dict:
    """The ``[physics]`` settings the fold search's cloth changes (``[search] grid`` and
    ``timestep``); empty when the search runs on the judge cloth itself."""
    judge_grid = problem.physics.grid or (problem.cloth.rows, problem.cloth.cols)
    changed: dict[str, object] = {}
    if tuple(problem.search.grid) != tuple(judge_grid):
        changed["grid"] = tuple(problem.search.grid)
    step = problem.search.timestep_s
    if step is not None and step != problem.physics.timestep_s:
        changed["timestep_s"] = float(step)
    return changed


@dataclass
class SearchOutcome:
    """What a fold search found.

    Attributes:
        family: The motion family searched.
        goal: The capture goal.
        history: Every evaluation (all stages).
        best: The confirmed best evaluation (None if nothing could be confirmed).
        best_params: Its parameters (None likewise).
        trials: The trial evaluations of the best motion.
        robustness: Success rate and interval over the trials (:func:`success_rate`), with the
            engine they ran on.
        cross_trials: The cross-check's trials (the first ``[search] cross_check`` draws of the
            trials, on the cross-check engine).
        cross_check: Their success rate and interval, with their engine.
        wall_time_s: Wall time (s) of this call (a resumed search counts only its own part).
        stop_reason: Why the search stage ended.
        budget: The search stage's budget (runs) of this call.
        runs_this_call: Physics runs this call made (a resumed search made the rest before).
    """

    family: MotionFamily
    goal: CaptureGoal
    history: History
    best: Evaluation | None
    best_params: np.ndarray | None
    trials: list[Evaluation] = field(default_factory=list)
    robustness: dict = field(default_factory=dict)
    cross_trials: list[Evaluation] = field(default_factory=list)
    cross_check: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    stop_reason: str = ""
    budget: int = 0
    runs_this_call: int = 0

    @property
    def found(self) -> bool:
        """The confirmed best fold is graspable."""
        return self.best is not None and self.best.graspable

    def search_stage(self) -> list[Evaluation]:
        """The search stage's evaluations, by index."""
        return self.history.of_stage("search")


def fold_search(
    problem,
    search_executor,
    confirm_executor,
    history: History | None = None,
    budget: int | None = None,
    x0: np.ndarray | None = None,
    progress: bool = True,
    on_stage: Callable[[str], None] | None = None,
    cross_executor=None,
) -> SearchOutcome:
    """Search the problem's motion family for a graspable fold (module docstring).

    Args:
        problem: A problem with ``[fold] goal = "capture"`` and ``[start] grasp``.
        search_executor: Runs the search stage (the coarse cloth).
        confirm_executor: Runs the confirm and trial stages (the problem's cloth).
        history: Evaluations so far (resume) and where new ones go; default a new one in memory.
        budget: Physics runs of the search stage (default ``[search] budget``).
        x0: Start point in the unit cube, run first; default :func:`start_point` (``[search]
            start``, else :func:`default_start`).
        progress: A tqdm progress bar per stage.
        on_stage: Called with each stage's name as it begins.
        cross_executor: Runs the cross-check (``[search] cross_check`` of the trials on
            another engine); None: no cross-check.

    Raises:
        ProblemError: The problem asks for no capture, has no start grasp, or a budget below
            one generation's runs.
        DataError: A history of another search.
    """
    started = time.perf_counter()
    budget = _checked_budget(problem, budget)
    s = problem.search
    history = History() if history is None else history
    family, goal = family_of(problem), goal_of(problem)
    perturbations = (  # the fixed cloths of a robust stage without fresh draws
        sample_perturbations(s.robust, s.seed + 7919, ranges=problem.perturb.ranges)
        if s.robust and not s.robust_fresh
        else []
    )
    _check_robust_budget(problem)
    x0 = start_point(problem, family) if x0 is None else _checked_x0(family, x0)
    outcome = SearchOutcome(family, goal, history, None, None, budget=budget)
    runners: list[CandidateRunner] = []
    ranked = _search_stage(problem, search_executor, outcome, x0, progress, on_stage, runners)
    confirm_draws = perturbations
    if ranked and s.robust:
        runner, robust = robust_stage(
            problem, search_executor, outcome, ranked, perturbations, progress, on_stage
        )
        runners.append(runner)
        ranked = robust or ranked
        if s.robust_fresh:  # the winner chosen on draws no candidate was scored on
            count = s.robust if s.confirm_draws is None else s.confirm_draws
            seed = s.seed + 31337
            confirm_draws = sample_perturbations(count, seed, ranges=problem.perturb.ranges)
    if ranked:
        fresh = bool(s.robust and s.robust_fresh)
        confirm_and_try(
            problem,
            confirm_executor,
            outcome,
            ranked,
            confirm_draws,
            progress,
            on_stage,
            runners,
            confirm_executor is search_executor and not fresh,
            cross_executor,
            x0 if fresh else None,
        )
    outcome.runs_this_call = sum(r.runs for r in runners)
    outcome.wall_time_s = time.perf_counter() - started
    return outcome


def fold_search_on(problem, runner, history=None, budget=None, x0=None, progress=True):
    """:func:`fold_search` on the physics, its runs where the
    :class:`~foldopt.execution.Runner` ``runner`` says (opened for the search): the search on
    ``[search] grid`` and ``timestep`` (:func:`search_cloth`), confirmation and trials on the
    problem's ``[physics]`` cloth.

    Returns:
        The outcome, the best motion's trajectory (with its grasp) and a whole run of it on
        the problem's cloth (the motion and the fold phase, for the figures: the search's own
        runs keep the fold phase only; this run is not one of the search's ``runs_this_call``);
        those two None if no candidate could be confirmed.
    """
    from ..execution import PhysicsExecutor

    with runner.open() as opened:
        full = PhysicsExecutor(runner=opened, keep_from_stop=True)  # a search measures the fold
        searcher = search_cloth(problem)
        coarse = (  # the same object when the search runs on the judge: no re-runs to confirm
            full if not searcher else full.but(settings=searcher)
        )
        cross = cross_check_cloth(problem)
        outcome = fold_search(
            problem,
            coarse,
            full,
            history,
            budget=budget,
            x0=x0,
            progress=progress,
            cross_executor=None if cross is None else full.but(settings=cross),
        )
        if outcome.best is None:
            return outcome, None, None
        traj = outcome.family.trajectory(outcome.best_params).with_grasp(problem.robot)
        shown = full.but(keep_from_stop=False).execute(problem, traj)  # the motion too
    return outcome, traj, shown


def cross_check_cloth(problem) -> dict | None:
    """The ``[physics]`` settings the cross-check changes: MuJoCo at its default step, in
    float64 (None when the judge is that already, or ``[search] cross_check`` is 0)."""
    from ..physics import PhysicsSettings

    if not problem.search.cross_check:
        return None
    default = PhysicsSettings()
    p = problem.physics
    if p.engine == "mujoco" and p.timestep_s == default.timestep_s:
        return None
    return {"engine": "mujoco", "timestep_s": default.timestep_s, "precision": "float64"}


def require_capture(problem) -> None:
    """Raise a ProblemError unless the problem asks for a capture (``[fold] goal``)."""
    if problem.fold.goal != "capture":
        raise ProblemError(f'{problem.source}: a fold search needs [fold] goal = "capture"')


def _checked_budget(problem, budget: int | None) -> int:
    """The search stage's budget (default ``[search] budget``), of a problem that asks for a
    capture.

    Raises:
        ProblemError: No capture goal, or a budget below one generation's runs.
    """
    require_capture(problem)
    s = problem.search
    budget = s.budget if budget is None else int(budget)
    if budget < s.population:
        raise ProblemError(
            f"{problem.source}: a search budget of {budget} runs is less than one generation "
            f"([search] population {s.population})"
        )
    return budget


def _check_robust_budget(problem) -> None:
    """Raises ProblemError if a robust stage's budget (each restart's share) is below one
    generation's runs."""
    s = problem.search
    generation = s.population * (1 + s.robust)
    if s.robust and s.robust_budget // s.restarts < generation:
        each = f" ({s.robust_budget // s.restarts} for each of {s.restarts} restarts)"
        raise ProblemError(
            f"{problem.source}: [search] robust_budget = {s.robust_budget} runs"
            f"{each if s.restarts > 1 else ''} is less than one generation (population "
            f"{s.population} x {1 + s.robust} runs per candidate)"
        )


def _checked_x0(family: MotionFamily, x0) -> np.ndarray:
    """A start point given in the unit cube, checked.

    Raises:
        ProblemError: Not ``family.dimension`` numbers in [0, 1].
    """
    x0 = np.asarray(x0, float)
    if x0.shape != (family.dimension,) or not np.all((x0 >= 0) & (x0 <= 1)):
        raise ProblemError(f"x0 must be {family.dimension} numbers in [0, 1], got {x0.tolist()}")
    return x0


def _search_stage(problem, executor, outcome, x0, progress, on_stage, runners) -> list:
    """The search stage (module docstring), from ``x0``, within ``outcome.budget`` runs; its
    stop reason into ``outcome``. Returns the stage's evaluations that ran, best first."""
    s, history, budget = problem.search, outcome.history, outcome.budget
    if on_stage:
        on_stage("search")
    with progress_bar(budget, "fold search", progress) as bar:
        runner = CandidateRunner(problem, executor, history, outcome.goal, [], bar, "search")
        runners.append(runner)
        if bar is not None:
            bar.update(min(budget, sum(e.runs for e in history.of_stage("search"))))
        es = new_cma(x0, s, s.sigma, s.seed)
        outcome.stop_reason = cma_stage(runner, es, x0, outcome.family, budget, history.name)
    return sorted((e for e in history.of_stage("search") if e.status == "ok"), key=rank_key)
