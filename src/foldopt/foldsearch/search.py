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
2. **robust** (``[search] robust = K > 0``): CMA-ES again, from the search's best with the
   step ``robust_sigma`` (the search's best itself its first candidate), each candidate run on
   the nominal cloth and on K perturbed ones (:mod:`~foldopt.foldsearch.perturb`; one fixed
   set for all candidates, common random numbers), within ``robust_budget`` runs. Its score is
   the mean over the K + 1 runs of ``max(score, ROBUST_FLOOR)`` (a run caught with a margin
   counts as caught: the optimiser is not paid for trading one run's miss for another's
   margin), and candidates rank by their share of graspable runs first, then that score.
   With ``[search] robust_screen = S`` a generation runs every candidate on the nominal cloth
   first, and only those whose nominal score is at most S (best first, as many as the budget
   leaves room for) on the K perturbed ones: a candidate far from a fold costs one run, not
   K + 1. A screened-out candidate is scored by its nominal run (above S; one near a fold but
   cut for the budget, S at best), its unrun cloths counted as not graspable; a candidate run
   on every cloth by its robust score capped at S
   (the mean itself in ``extra["robust_mean"]``), so that one near a fold ranks above every
   one far from it. The stage is then a nominal search until candidates near a fold appear,
   and a robust one among them.
3. **confirm**: the ``[search] confirm`` best distinct candidates (of the robust stage if it
   ran) on the *confirm executor* (the problem's ``[physics]`` cloth; with the robust stage's
   K perturbations too); the best of them is the result. When the confirm executor *is* the
   search executor (the search ran on the problem's cloth), the physics is deterministic and
   a confirmation would repeat the search's runs: they are taken over without running, with
   their uncapped robust score (a screened-out candidate, run on the nominal cloth only, is run
   on all).
4. **trials**: the result under ``[search] trials`` fresh draws of the perturbation set (not
   the robust stage's), on the confirm executor: the success rate with its 95 % interval.

Resume: CMA-ES is deterministic for its seed (its samples come from a private generator, never
NumPy's global one), so a search asked again with the same problem, settings and seed asks for
the same candidates in the same order; those the history holds are not run again (a recorded
search candidate must equal the one asked for, else the history is of another search: an
error). Confirmations and trials are recorded by the candidate they ran, so a search resumed
with a larger budget that finds a better candidate confirms and tries that one.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, ProblemError
from ..execution.executor import Execution
from ..util import progress_bar
from .capture import CaptureGoal, goal_of
from .confirm import confirm_and_try, trials_of
from .family import InfeasibleMotionError, MotionFamily, family_of
from .history import Evaluation, History
from .perturb import sample_perturbations
from .runner import FAILED_SCORE, CandidateRunner, evaluation_of, rank_key, same_unit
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
    "search_cloth",
    "start_from",
    "start_of",
    "start_point",
    "trials_of",
]

#: The base score of a candidate whose motion does not fit the duration (above every real
#: score, as :data:`~foldopt.foldsearch.runner.FAILED_SCORE`).
INFEASIBLE_SCORE = 1e3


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
            perturbation of each trial.
        wall_time_s: Wall time (s) of this call (a resumed search counts only its own part).
        stop_reason: Why the search stage ended.
        best_execution: The best's confirmation run, if this call made it (not on a resume
            that found it recorded).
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
    wall_time_s: float = 0.0
    stop_reason: str = ""
    best_execution: Execution | None = None
    budget: int = 0
    runs_this_call: int = 0

    @property
    def found(self) -> bool:
        """The confirmed best fold is graspable."""
        return self.best is not None and self.best.graspable

    def search_stage(self) -> list[Evaluation]:
        """The search stage's evaluations, by index."""
        return self.history.of_stage("search")


def _check_recorded(ev: Evaluation, unit: np.ndarray, where: str) -> None:
    if not same_unit(ev.unit, unit):
        raise DataError(
            f"{where}: search evaluation {ev.index} of the history is not the candidate this "
            "search asks for (another problem, seed or settings): start afresh without resume"
        )


def _cma(x0: np.ndarray, s, sigma: float, seed: int):
    """CMA-ES on the unit cube from ``x0``, its samples from a private generator."""
    import cma

    rng = np.random.default_rng(seed)
    opts = {
        "bounds": [0, 1],
        "popsize": s.population,
        "seed": math.nan,  # never reseed NumPy's global generator
        "randn": lambda *shape: rng.standard_normal(shape),
        "verbose": -9,
    }
    return cma.CMAEvolutionStrategy(x0.tolist(), sigma, opts)


def fold_search(
    problem,
    search_executor,
    confirm_executor,
    history: History | None = None,
    budget: int | None = None,
    x0: np.ndarray | None = None,
    progress: bool = True,
    on_stage: Callable[[str], None] | None = None,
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
    perturbations = (
        sample_perturbations(s.robust, s.seed + 7919, ranges=problem.perturb.ranges)
        if s.robust
        else []
    )
    _check_robust_budget(problem)
    x0 = start_point(problem, family) if x0 is None else _checked_x0(family, x0)
    outcome = SearchOutcome(family, goal, history, None, None, budget=budget)
    runners: list[CandidateRunner] = []
    ranked = _search_stage(problem, search_executor, outcome, x0, progress, on_stage, runners)
    if ranked and s.robust:
        robust = _robust_stage(
            problem, search_executor, outcome, ranked[0], perturbations, progress, on_stage, runners
        )
        ranked = robust or ranked
    if ranked:
        same = confirm_executor is search_executor
        confirm_and_try(
            problem,
            confirm_executor,
            outcome,
            ranked,
            perturbations,
            progress,
            on_stage,
            runners,
            same,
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
        The outcome, the best motion's trajectory (with its grasp) and a run of it on the
        problem's cloth (its confirmation, or run again where an earlier, resumed call
        confirmed it); those two None if no candidate could be confirmed.
    """
    from ..execution import PhysicsExecutor

    with runner.open() as opened:
        full = PhysicsExecutor(runner=opened)
        searcher = search_cloth(problem)
        coarse = (  # the same object when the search runs on the judge: no re-runs to confirm
            full if not searcher else PhysicsExecutor(searcher, runner=opened)
        )
        outcome = fold_search(
            problem, coarse, full, history, budget=budget, x0=x0, progress=progress
        )
        if outcome.best is None:
            return outcome, None, None
        traj = outcome.family.trajectory(outcome.best_params).with_grasp(problem.robot)
        shown = outcome.best_execution
        if shown is None:  # confirmed in an earlier, resumed call: run it again
            shown = full.execute(problem, traj)
    return outcome, traj, shown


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
    """Raises ProblemError if a robust stage's budget is below one generation's runs."""
    s = problem.search
    if s.robust and s.robust_budget < s.population * (1 + s.robust):
        raise ProblemError(
            f"{problem.source}: [search] robust_budget = {s.robust_budget} runs is less than one "
            f"generation (population {s.population} x {1 + s.robust} runs per candidate)"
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
        es = _cma(x0, s, s.sigma, s.seed)
        outcome.stop_reason = _search(runner, es, x0, outcome.family, budget, _where(history))
    return sorted((e for e in history.of_stage("search") if e.status == "ok"), key=rank_key)


def _robust_stage(problem, executor, outcome, best, perturbations, progress, on_stage, runners):
    """The robust stage (module docstring), from the search's ``best``, within ``[search]
    robust_budget`` runs; its stop reason added to ``outcome``'s. Returns the stage's
    evaluations that ran, best first."""
    s, history = problem.search, outcome.history
    if on_stage:
        on_stage("robust")
    with progress_bar(s.robust_budget, "robust stage", progress) as bar:
        screen = s.robust_screen
        runner = CandidateRunner(
            problem, executor, history, outcome.goal, perturbations, bar, "robust", screen
        )
        runners.append(runner)
        if bar is not None:
            bar.update(min(s.robust_budget, sum(e.runs for e in history.of_stage("robust"))))
        start = np.array(best.unit)  # the search's best
        es = _cma(start, s, s.robust_sigma, s.seed + 1)
        reason = _search(runner, es, start, outcome.family, s.robust_budget, _where(history))
        outcome.stop_reason += f"; robust stage: {reason}"
    robust = [e for e in history.of_stage("robust") if e.status == "ok"]
    return sorted(robust, key=rank_key)


def _where(history: History) -> str:
    """The history as an error message names it."""
    return str(history.path or "history")


def _search(
    runner: CandidateRunner, es, first: np.ndarray, family: MotionFamily, budget: int, where: str
) -> str:
    """A CMA-ES stage from ``es`` (centred on ``first``); returns why it stopped. ``first``
    itself is the stage's first candidate, injected and then set exactly (CMA-ES's boundary
    handling moves an injected point near a bound), so that the stage never ends worse than it
    started."""
    import cma

    es.inject([first], force=True)
    history = runner.history
    per_candidate = 1 + len(runner.perturbations)
    used, index, gen = 0, 0, 0
    while True:
        if es.stop():
            return "CMA-ES stopped: " + ", ".join(str(k) for k in es.stop())
        X = np.array(es.ask())
        if gen == 0:
            X[0] = first
        items, infeasible, recorded = [], [], 0
        for n, u in enumerate(X):
            ev = history.find(runner.stage, index + n)
            if ev is not None:
                _check_recorded(ev, u, where)
                recorded += ev.runs
                continue
            params = family.from_unit(u)
            try:
                traj = family.trajectory(params)
            except InfeasibleMotionError as exc:
                item = (index + n, gen, u, family.describe(params), None)
                infeasible.append(
                    evaluation_of(
                        item,
                        runner.stage,
                        status="infeasible",
                        score=INFEASIBLE_SCORE * (1.0 + exc.excess),
                        runs=0,
                        error=str(exc),
                    )
                )
                continue
            items.append((index + n, gen, u, family.describe(params), traj))
        # a screened generation needs its nominal runs; its perturbed ones fit what is left
        needed = len(items) if runner.screened else per_candidate * len(items)
        if used + recorded + needed > budget:
            return f"budget of {budget} runs reached ({used} used)"
        for ev in infeasible:  # only for a generation CMA-ES is told of
            history.append(ev)
        runner.run(items, runner.stage, budget - used - recorded)
        scores = []
        for n in range(len(X)):
            ev = history.find(runner.stage, index + n)
            scores.append(ev.score)
            used += ev.runs
        with warnings.catch_warnings():
            # the first candidate is the exact start, not CMA-ES's boundary-handled copy of
            # it: CMA-ES calls the injected point orphaned (at once, or some generations
            # later), harmlessly
            warnings.simplefilter("ignore", cma.evolution_strategy.InjectionWarning)
            es.tell(list(X), scores)
        index += len(X)
        gen += 1
