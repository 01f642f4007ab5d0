"""The fold search: CMA-ES over the motion family, with the physics as the judge.

Stages, each recorded in the :class:`~foldopt.foldsearch.history.History` as it goes:

1. **search**: CMA-ES (``cma``) on the unit cube of the family's parameters
   (:mod:`~foldopt.foldsearch.family`), minimising the capture score
   (:mod:`~foldopt.foldsearch.capture`) of each candidate run by the *search executor* (the
   coarse cloth, ``[search] grid``). With ``[search] robust = K`` each candidate runs on K
   perturbed cloths (:mod:`~foldopt.foldsearch.perturb`, one fixed set for all candidates:
   common random numbers) and the score is their mean. A candidate whose motion does not fit
   the duration is scored without a run (a penalty above every real score, growing with the
   excess); a run that fails (diverges) is recorded as failed, scored with a penalty, and the
   search goes on. The search stops when the next generation would take it beyond the budget of
   physics runs, or when CMA-ES stops.
2. **confirm**: the ``[search] confirm`` best distinct candidates run on the *confirm executor*
   (the problem's ``[physics]`` cloth); the best of them is the result.
3. **trials**: the result under ``[search] trials`` draws of the perturbation set, on the
   confirm executor: the success rate with its 95 % interval.

Resume: CMA-ES is deterministic for its seed, so a search asked again with the same problem,
settings and seed asks for the same candidates in the same order; those the history holds are
not run again (a recorded candidate must equal the one asked for, else the history is of another
search: an error).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, FoldoptError, ProblemError
from ..executor import Execution
from .capture import Capture, CaptureGoal, capture_of_execution
from .family import InfeasibleMotionError, MotionFamily, family_of
from .history import Evaluation, History
from .perturb import sample_perturbations, success_rate

__all__ = [
    "FAILED_SCORE",
    "INFEASIBLE_SCORE",
    "SearchOutcome",
    "default_start",
    "fold_search",
    "goal_of",
    "trials_of",
]

#: Score of a candidate whose run failed, and the base of an infeasible one (every real score
#: of a fold within a few metres of the hands is far below).
FAILED_SCORE = 1e3
INFEASIBLE_SCORE = 1e3


def goal_of(problem) -> CaptureGoal:
    """The problem's ``[fold]`` capture goal."""
    f = problem.fold
    return CaptureGoal(f.capture_radius_m, f.capture_speed_mps, f.dwell_s)


def default_start(family: MotionFamily) -> np.ndarray:
    """The search's start point in the unit cube: the paper's fold motion in outline.

    The sliders pull back towards the body (-x) by 0.35 m, or as far as their range lets them;
    the wrists swing to the far end of their range; the ramps are moderate, the stop hard.
    """
    start = family.start
    p = np.array(
        [
            max(start[0] - 0.35, family.lower[0]),
            0.6,
            0.3,
            1.0,
            family.lower[4]
            if start[1] > 0.5 * (family.lower[4] + family.upper[4])
            else family.upper[4],
            0.5,
            0.3,
            0.5,
        ]
    )
    return family.to_unit(np.clip(p, family.lower, family.upper))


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

    @property
    def found(self) -> bool:
        """The confirmed best fold is graspable."""
        return self.best is not None and self.best.graspable

    def search_stage(self) -> list[Evaluation]:
        """The search stage's evaluations, by index."""
        return self.history.of_stage("search")


class _Runner:
    """Runs candidates on an executor, records each evaluation as its runs finish."""

    def __init__(self, problem, executor, history, goal, perturbations, bar=None) -> None:
        self.problem, self.executor, self.history = problem, executor, history
        self.goal, self.perturbations, self.bar = goal, perturbations, bar
        self.kept: dict[int, Execution] = {}  # index -> its (first) execution, if keep
        self.keep = False

    def variants(self, traj, limits) -> tuple[list, list]:
        if not self.perturbations:
            return [self.problem], [traj]
        problems = [p.problem(self.problem) for p in self.perturbations]
        trajs = [p.trajectory(traj, limits) for p in self.perturbations]
        return problems, trajs

    def run(self, items: list[tuple[int, int, np.ndarray, dict, object]], stage: str) -> None:
        """Evaluate ``(index, generation, unit, params, trajectory)`` items; append each."""
        problems, trajs, owner = [], [], []
        for n, (_, _, _, _, traj) in enumerate(items):
            ps, ts = self.variants(traj, self.problem.robot.limits)
            problems += ps
            trajs += ts
            owner += [n] * len(ts)
        count = {n: owner.count(n) for n in range(len(items))}
        done: dict[int, dict[int, object]] = {n: {} for n in range(len(items))}
        started = time.perf_counter()

        def on_done(k: int, entry) -> None:
            n = owner[k]
            done[n][k] = entry
            if self.bar is not None:
                self.bar.update(1)
            if len(done[n]) == count[n]:
                entries = [done[n][j] for j in sorted(done[n])]
                if self.keep and isinstance(entries[0], Execution):
                    self.kept[items[n][0]] = entries[0]
                self.history.append(self._evaluation(items[n], entries, stage, started))
                if self.bar is not None:
                    best = min((e.score for e in self.history.of_stage(stage)), default=math.nan)
                    self.bar.set_postfix(best=f"{best:.3g}")

        self.executor.execute_many(problems, trajs, on_done=on_done)

    def _evaluation(self, item, entries, stage, started) -> Evaluation:
        index, gen, unit, params, _ = item
        common = dict(index=index, stage=stage, generation=gen, unit=tuple(map(float, unit)))
        wall = float(
            sum(getattr(e, "wall_time_s", 0.0) for e in entries if isinstance(e, Execution))
        )
        failed = [e for e in entries if isinstance(e, FoldoptError)]
        captures: list[Capture] = []
        if not failed:
            try:
                captures = [capture_of_execution(e, self.goal) for e in entries]
            except DataError as exc:
                failed = [exc]
        if failed:
            return Evaluation(
                **common,
                params=params,
                status="failed",
                score=FAILED_SCORE,
                runs=len(entries),
                error=str(failed[0]),
                wall_time_s=wall,
            )
        scores = [c.score for c in captures]
        return Evaluation(
            **common,
            params=params,
            status="ok",
            score=float(np.mean(scores)),
            runs=len(entries),
            capture=captures[0].as_dict(),
            members=tuple(scores) if len(scores) > 1 else (),
            wall_time_s=wall,
            extra={"graspable_members": sum(c.graspable for c in captures)}
            if len(captures) > 1
            else {},
        )


def _check_recorded(ev: Evaluation, unit: np.ndarray, where: str) -> None:
    if len(ev.unit) != unit.size or np.max(np.abs(np.array(ev.unit) - unit)) > 1e-9:
        raise DataError(
            f"{where}: evaluation {ev.index} of the history is not the candidate this search "
            "asks for (another problem, seed or settings): start afresh without resume"
        )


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
        x0: Start point in the unit cube (default :func:`default_start`).
        progress: A tqdm progress bar per stage.
        on_stage: Called with each stage's name as it begins.

    Raises:
        ProblemError: The problem asks for no capture, or has no start grasp.
        DataError: A history of another search.
    """
    import cma

    if problem.fold.goal != "capture":
        raise ProblemError(f'{problem.source}: a fold search needs [fold] goal = "capture"')
    started = time.perf_counter()
    s = problem.search
    budget = s.budget if budget is None else int(budget)
    if budget < 1:
        raise ProblemError(f"{problem.source}: the search budget must be >= 1 run, got {budget}")
    history = History() if history is None else history
    where = str(history.path or "history")
    family, goal = family_of(problem), goal_of(problem)
    perturbations = sample_perturbations(s.robust, s.seed + 7919) if s.robust else []
    x0 = default_start(family) if x0 is None else np.asarray(x0, float)
    if x0.shape != (family.dimension,) or np.any((x0 < 0) | (x0 > 1)):
        raise ProblemError(f"x0 must be {family.dimension} numbers in [0, 1], got {x0.tolist()}")
    es = cma.CMAEvolutionStrategy(
        x0.tolist(),
        s.sigma,
        {"bounds": [0, 1], "popsize": s.population, "seed": s.seed + 1, "verbose": -9},
    )
    per_candidate = max(1, s.robust)

    if on_stage:
        on_stage("search")
    bar = _bar(budget, "fold search", progress)
    runner = _Runner(problem, search_executor, history, goal, perturbations, bar)
    if bar is not None:
        bar.update(min(budget, sum(e.runs for e in history.of_stage("search"))))
    used, index, gen, reason = 0, 0, 0, ""
    try:
        while True:
            if es.stop():
                reason = "CMA-ES stopped: " + ", ".join(f"{k}" for k in es.stop())
                break
            X = np.array(es.ask())
            items, scores = [], [None] * len(X)
            need = 0
            for n, u in enumerate(X):
                ev = history.find("search", index + n)
                if ev is not None:
                    _check_recorded(ev, u, where)
                    continue
                params = family.from_unit(u)
                try:
                    traj = family.trajectory(params)
                except InfeasibleMotionError as exc:
                    history.append(_infeasible(index + n, gen, u, family, params, exc))
                    continue
                items.append((index + n, gen, u, family.describe(params), traj))
                need += per_candidate
            recorded_runs = sum(
                (history.find("search", index + n) or _NONE).runs for n in range(len(X))
            )
            if used + recorded_runs + need > budget:
                reason = f"budget of {budget} runs reached ({used} used)"
                break
            runner.run(items, "search")
            for n in range(len(X)):
                scores[n] = history.find("search", index + n).score
                used += history.find("search", index + n).runs
            es.tell(list(X), scores)
            index += len(X)
            gen += 1
    finally:
        if bar is not None:
            bar.close()

    searched = [e for e in history.of_stage("search") if e.status == "ok"]
    outcome = SearchOutcome(family, goal, history, None, None, stop_reason=reason)
    if not searched:
        outcome.wall_time_s = time.perf_counter() - started
        return outcome

    # confirm: the best distinct candidates on the problem's cloth
    if on_stage:
        on_stage("confirm")
    ranked = sorted(searched, key=lambda e: (e.score, e.index))
    chosen: list[Evaluation] = []
    for ev in ranked:
        if all(np.max(np.abs(np.array(ev.unit) - np.array(c.unit))) > 1e-6 for c in chosen):
            chosen.append(ev)
        if len(chosen) == s.confirm:
            break
    confirm_runner = _Runner(problem, confirm_executor, history, goal, [], None)
    confirm_runner.keep = True
    todo = []
    for rank, ev in enumerate(chosen):
        rec = history.find("confirm", rank)
        if rec is not None:
            _check_recorded(rec, np.array(ev.unit), where)
            continue
        params = family.from_unit(np.array(ev.unit))
        todo.append((rank, rank, np.array(ev.unit), ev.params, family.trajectory(params)))
    if todo:
        with _BarContext(len(todo), "confirm", progress) as cbar:
            confirm_runner.bar = cbar
            confirm_runner.run(todo, "confirm")
    confirmed = [e for e in history.of_stage("confirm") if e.status == "ok"]
    if not confirmed:
        outcome.wall_time_s = time.perf_counter() - started
        return outcome
    best = min(confirmed, key=lambda e: (e.score, e.index))
    outcome.best = best
    outcome.best_params = family.from_unit(np.array(best.unit))
    outcome.best_execution = confirm_runner.kept.get(best.index)

    # trials: the best motion under the perturbation set
    if s.trials:
        if on_stage:
            on_stage("trials")
        perturbs = sample_perturbations(s.trials, s.seed + 104729)
        traj = family.trajectory(outcome.best_params)
        todo = []
        for k, pert in enumerate(perturbs):
            rec = history.find("trial", k)
            if rec is not None:
                _check_recorded(rec, np.array(best.unit), where)
                continue
            todo.append((k, k, np.array(best.unit), pert.as_dict(), pert))
        trial_runner = _TrialRunner(problem, confirm_executor, history, goal)
        if todo:
            with _BarContext(len(todo), "trials", progress) as tbar:
                trial_runner.bar = tbar
                trial_runner.run_trials(todo, traj)
        outcome.trials = history.of_stage("trial")[: s.trials]
        ok = [e for e in outcome.trials if e.status == "ok"]
        rate = success_rate(sum(e.graspable for e in outcome.trials), len(outcome.trials))
        rate["failed_runs"] = len(outcome.trials) - len(ok)
        outcome.robustness = rate
    outcome.wall_time_s = time.perf_counter() - started
    return outcome


class _NoEvaluation:
    runs = 0


_NONE = _NoEvaluation()


class _TrialRunner(_Runner):
    """Runs one motion under given perturbations (the trials stage)."""

    def __init__(self, problem, executor, history, goal) -> None:
        super().__init__(problem, executor, history, goal, [], None)

    def run_trials(self, items, traj) -> None:
        problems, trajs = [], []
        for _, _, _, _, pert in items:
            problems.append(pert.problem(self.problem))
            trajs.append(pert.trajectory(traj, self.problem.robot.limits))
        started = time.perf_counter()

        def on_done(n: int, entry) -> None:
            index, gen, unit, params, _ = items[n]
            if self.bar is not None:
                self.bar.update(1)
            self.history.append(
                self._evaluation((index, gen, unit, params, None), [entry], "trial", started)
            )

        self.executor.execute_many(problems, trajs, on_done=on_done)


def _infeasible(index, gen, unit, family, params, exc: InfeasibleMotionError) -> Evaluation:
    return Evaluation(
        index=index,
        stage="search",
        generation=gen,
        unit=tuple(map(float, unit)),
        params=family.describe(params),
        status="infeasible",
        score=INFEASIBLE_SCORE * (1.0 + exc.excess),
        runs=0,
        error=str(exc),
    )


def _bar(total: int, desc: str, progress: bool):
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, unit="run", desc=desc)


class _BarContext:
    def __init__(self, total, desc, progress) -> None:
        self.bar = _bar(total, desc, progress)

    def __enter__(self):
        return self.bar

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()


def trials_of(
    problem, executor, trajectory, perturbations, goal=None
) -> list[Capture | FoldoptError]:
    """The capture of ``trajectory`` under each perturbation (one run each, in one batch).

    For studies of the success rate (e.g. each factor alone, :func:`sample_perturbations` with
    ``factors=``); an entry is the run's error if it failed.
    """
    goal = goal_of(problem) if goal is None else goal
    limits = problem.robot.limits
    problems = [p.problem(problem) for p in perturbations]
    trajs = [p.trajectory(trajectory, limits) for p in perturbations]
    out: list[Capture | FoldoptError] = []
    for entry in executor.execute_many(problems, trajs):
        if isinstance(entry, FoldoptError):
            out.append(entry)
            continue
        try:
            out.append(capture_of_execution(entry, goal))
        except DataError as exc:
            out.append(exc)
    return out
