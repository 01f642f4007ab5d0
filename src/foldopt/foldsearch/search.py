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

import json
import math
import time
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import DataError, FoldoptError, ProblemError
from ..execution.executor import Execution
from ..util import progress_bar
from .capture import Capture, CaptureGoal, capture_of_execution
from .family import PARAMETERS, InfeasibleMotionError, MotionFamily, family_of
from .history import Evaluation, History
from .perturb import sample_perturbations, success_rate

__all__ = [
    "FAILED_SCORE",
    "INFEASIBLE_SCORE",
    "SearchOutcome",
    "default_start",
    "fold_search",
    "goal_of",
    "search_cloth",
    "start_from",
    "start_of",
    "start_point",
    "trials_of",
]

#: Score of a candidate whose run failed, and the base of an infeasible one (every real score
#: of a fold within a few metres of the hands is far below).
FAILED_SCORE = 1e3
INFEASIBLE_SCORE = 1e3
#: Robust mode: a run whose score is below this counts as this (caught with a margin).
ROBUST_FLOOR = 0.5


def goal_of(problem) -> CaptureGoal:
    """The problem's ``[fold]`` capture goal."""
    f = problem.fold
    return CaptureGoal(f.capture_radius_m, f.capture_speed_mps, f.dwell_s)


def search_cloth(problem) -> dict:
    """The ``[physics]`` settings the fold search's cloth changes (``[search] grid`` and
    ``timestep``); empty when the search runs on the judge cloth itself."""
    judge_grid = problem.physics.grid or (problem.cloth.rows, problem.cloth.cols)
    changed = {}
    if tuple(problem.search.grid) != tuple(judge_grid):
        changed["grid"] = tuple(problem.search.grid)
    step = problem.search.timestep_s
    if step is not None and step != problem.physics.timestep_s:
        changed["timestep_s"] = float(step)
    return changed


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


def start_of(family: MotionFamily, params: dict, where: str, error=ProblemError) -> np.ndarray:
    """The unit-cube point of a start motion given by its eight parameters by name
    (:data:`~foldopt.foldsearch.family.PARAMETERS`; ``duration_s`` and other extra keys, as an
    earlier ``fold.json`` holds them, are ignored).

    Raises:
        ``error`` (ProblemError): A parameter missing, not a finite number, or outside this
            problem's family (another problem's limits); the message names ``where``.
    """
    params = dict(params)
    missing = [name for name in PARAMETERS if name not in params]
    if missing:
        raise error(f"{where}: the start motion lacks {', '.join(missing)}")
    values = []
    for name, lo, hi in zip(PARAMETERS, family.lower, family.upper, strict=True):
        v = params[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise error(f"{where}: start parameter {name} = {v!r} is not a finite number")
        if not lo - 1e-9 <= v <= hi + 1e-9:
            raise error(
                f"{where}: start parameter {name} = {v!r} is not within this problem's range "
                f"[{lo:.6g}, {hi:.6g}]"
            )
        values.append(float(v))
    return family.to_unit(values)


def start_point(problem, family: MotionFamily, start=None) -> np.ndarray:
    """The search's start point: an earlier fold's (``start``, :func:`start_from`), else
    ``[search] start`` (:func:`start_of`), else :func:`default_start`.

    Raises:
        DataError: A ``start`` fold that cannot be read or does not fit this problem.
        ProblemError: A ``[search] start`` that does not fit this problem.
    """
    if start is not None:
        return start_from(family, start)
    if problem.search.start is not None:
        return start_of(family, problem.search.start, f"{problem.source}: [search] start")
    return default_start(family)


def start_from(family: MotionFamily, path) -> np.ndarray:
    """A start point in the unit cube: an earlier fold's best motion (its ``fold.json``, or the
    folder that holds it), for example to make a found fold robust in a second search.

    Raises:
        DataError: No readable ``fold.json``, no ``best.params`` in it, or a parameter missing,
            not finite or outside this problem's family (:func:`start_of`).
    """
    path = Path(path)
    file = path / "fold.json" if path.is_dir() else path
    try:
        params = json.loads(file.read_text())["best"]["params"]
    except OSError as exc:
        raise DataError(f"{file}: cannot read the start fold ({exc.strerror or exc})") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{file}: not a fold.json with best.params ({exc!r})") from exc
    if not isinstance(params, dict):
        raise DataError(f"{file}: best.params is not a table of the motion's parameters")
    return start_of(family, params, str(file), DataError)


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


def rank_key(ev: Evaluation) -> tuple:
    """Order of candidates, best first: the share of graspable runs (robust mode; nominal: 0
    or 1), then the score, then the order asked."""
    share = ev.extra.get("graspable_share", float(ev.graspable))
    return (-share, ev.score, ev.index)


class _Runner:
    """Runs candidates on an executor, records each evaluation as its runs finish."""

    def __init__(
        self, problem, executor, history, goal, perturbations, bar=None, stage="", screen=None
    ) -> None:
        self.problem, self.executor, self.history = problem, executor, history
        self.stage = stage
        self.goal, self.perturbations, self.bar = goal, perturbations, bar
        self.screen = screen  # robust mode: perturbed runs only at a nominal score <= this
        self.kept: dict[int, Execution] = {}  # index -> its nominal execution, if keep
        self.keep = False
        self.runs = 0  # runs made by this runner

    @property
    def screened(self) -> bool:
        """Whether candidates run on the perturbed cloths only after a good nominal run."""
        return bool(self.perturbations) and self.screen is not None

    def _ran(self) -> None:
        self.runs += 1
        if self.bar is not None:
            self.bar.update(1)

    def _append(self, evaluation: Evaluation, stage: str) -> None:
        self.history.append(evaluation)
        if self.bar is not None:
            best = min((e.score for e in self.history.of_stage(stage)), default=math.nan)
            self.bar.set_postfix(best=f"{best:.3g}")

    def variants(self, traj) -> tuple[list, list]:
        """The nominal run and, in robust mode, the perturbed ones (problems, trajectories).

        Raises:
            ProblemError: A perturbation that does not fit the motion (a swing beyond the range).
        """
        limits = self.problem.robot.limits
        problems = [self.problem] + [p.problem(self.problem) for p in self.perturbations]
        trajs = [traj] + [p.trajectory(traj, limits) for p in self.perturbations]
        return problems, trajs

    def run(
        self,
        items: list[tuple[int, int, np.ndarray, dict, object]],
        stage: str,
        budget_left: int | None = None,
    ) -> None:
        """Evaluate ``(index, generation, unit, params, trajectory)`` items; append each.
        Screened (:attr:`screened`), within ``budget_left`` runs."""
        if self.screened:
            self._run_screened(items, stage, budget_left)
            return
        problems, trajs, owner = [], [], []
        for n, item in enumerate(items):
            try:
                ps, ts = self.variants(item[4])
            except FoldoptError as exc:  # recorded as failed, the search goes on
                self.history.append(_failed(item, stage, 0, str(exc), 0.0))
                continue
            problems += ps
            trajs += ts
            owner += [n] * len(ts)
        count = Counter(owner)
        done: dict[int, dict[int, object]] = {n: {} for n in count}

        def on_done(k: int, entry) -> None:
            n = owner[k]
            done[n][k] = entry
            self._ran()
            if len(done[n]) == count[n]:
                entries = [done[n][j] for j in sorted(done[n])]
                if self.keep and isinstance(entries[0], Execution):
                    self.kept[items[n][0]] = entries[0]
                self._append(self._evaluation(items[n], entries, stage), stage)

        if trajs:
            self.executor.execute_many(problems, trajs, on_done=on_done)

    def _run_screened(self, items, stage: str, budget_left: int | None) -> None:
        """Robust mode, screened: every candidate's nominal run first (one batch); then, in a
        second batch, the perturbed runs of those whose nominal score is at most ``screen``,
        best first, as many as ``budget_left`` allows. A screened-out candidate is scored by
        its nominal run (above ``screen``; one cut for the budget by ``screen`` at best), its
        unrun cloths counted as not graspable; one run
        on every cloth by its robust score capped at ``screen`` (the mean in ``robust_mean``),
        so that a candidate near a fold ranks above every one far from it."""
        variants: dict[int, tuple[list, list]] = {}
        for n, item in enumerate(items):
            try:
                variants[n] = self.variants(item[4])
            except FoldoptError as exc:  # recorded as failed, the search goes on
                self.history.append(_failed(item, stage, 0, str(exc), 0.0))
        order = list(variants)
        nominal: dict[int, object] = {}

        def first(k: int, entry) -> None:
            nominal[order[k]] = entry
            self._ran()

        if order:
            self.executor.execute_many(
                [variants[n][0][0] for n in order], [variants[n][1][0] for n in order], first
            )
        alone: dict[int, Evaluation] = {}  # each candidate's nominal run, evaluated alone
        for n in order:
            ev = self._evaluation(items[n], [nominal[n]], stage)
            if ev.status == "ok":
                alone[n] = ev
            else:  # a failed run, or a capture that cannot be read: recorded, nothing more
                self._append(ev, stage)
        K, screen = len(self.perturbations), float(self.screen)
        passing = sorted(
            (n for n in alone if alone[n].score <= screen), key=lambda n: (alone[n].score, n)
        )
        near = set(passing)
        if budget_left is not None:
            passing = passing[: max(0, (budget_left - len(order)) // K)]
        for n in sorted(set(alone) - set(passing)):
            ev = alone[n]
            # cut for the budget though near a fold: no better than the screen (it was never
            # run on the perturbed cloths, so it must not outrank one that was)
            cut = n in near
            self._append(
                replace(
                    ev,
                    score=max(ev.score, screen) if cut else ev.score,
                    members=(ev.score,),
                    extra={
                        "graspable_share": float(ev.graspable) / (K + 1),
                        "screened": "budget" if cut else True,
                    },
                ),
                stage,
            )
        problems, trajs, owner = [], [], []
        for n in passing:
            problems += variants[n][0][1:]
            trajs += variants[n][1][1:]
            owner += [n] * K
        done: dict[int, dict[int, object]] = {n: {} for n in passing}

        def rest(k: int, entry) -> None:
            n = owner[k]
            done[n][k] = entry
            self._ran()
            if len(done[n]) == K:
                entries = [nominal[n]] + [done[n][j] for j in sorted(done[n])]
                ev = self._evaluation(items[n], entries, stage)
                if ev.status == "ok":  # capped: it ranks above every screened-out candidate
                    extra = {**ev.extra, "robust_mean": ev.score}
                    ev = replace(ev, score=min(ev.score, screen), extra=extra)
                self._append(ev, stage)

        if trajs:
            self.executor.execute_many(problems, trajs, on_done=rest)

    def _evaluation(self, item, entries, stage) -> Evaluation:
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
            return _failed(item, stage, len(entries), str(failed[0]), wall)
        scores = [c.score for c in captures]
        robust = len(scores) > 1
        return _evaluation_of(
            item,
            stage,
            status="ok",
            score=float(np.mean(np.maximum(scores, ROBUST_FLOOR))) if robust else scores[0],
            runs=len(entries),
            capture=captures[0].as_dict(),
            members=tuple(scores) if robust else (),
            wall_time_s=wall,
            extra={"graspable_share": float(np.mean([c.graspable for c in captures]))}
            if robust
            else {},
        )


def _evaluation_of(item, stage: str, **fields) -> Evaluation:
    """The evaluation of ``(index, generation, unit, params, _)`` in ``stage``."""
    index, gen, unit, params, _ = item
    return Evaluation(
        index=index,
        stage=stage,
        generation=gen,
        unit=tuple(map(float, unit)),
        params=params,
        **fields,
    )


def _failed(item, stage: str, runs: int, error: str, wall: float) -> Evaluation:
    return _evaluation_of(
        item,
        stage,
        status="failed",
        score=FAILED_SCORE,
        runs=runs,
        error=error,
        wall_time_s=wall,
    )


def _same(unit_a, unit_b) -> bool:
    a, b = np.asarray(unit_a, float), np.asarray(unit_b, float)
    return a.shape == b.shape and float(np.max(np.abs(a - b))) <= 1e-9


def _check_recorded(ev: Evaluation, unit: np.ndarray, where: str) -> None:
    if not _same(ev.unit, unit):
        raise DataError(
            f"{where}: search evaluation {ev.index} of the history is not the candidate this "
            "search asks for (another problem, seed or settings): start afresh without resume"
        )


def _recorded(history: History, stage: str, unit, generation: int | None = None):
    """The evaluation of ``stage`` that ran ``unit`` (and ``generation``, for trials)."""
    for ev in history.of_stage(stage):
        if _same(ev.unit, unit) and (generation is None or ev.generation == generation):
            return ev
    return None


def _next_index(history: History, stage: str) -> int:
    return max((e.index for e in history.of_stage(stage)), default=-1) + 1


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
    if problem.fold.goal != "capture":
        raise ProblemError(f'{problem.source}: a fold search needs [fold] goal = "capture"')
    started = time.perf_counter()
    s = problem.search
    budget = s.budget if budget is None else int(budget)
    if budget < s.population:
        raise ProblemError(
            f"{problem.source}: a search budget of {budget} runs is less than one generation "
            f"([search] population {s.population})"
        )
    history = History() if history is None else history
    where = str(history.path or "history")
    family, goal = family_of(problem), goal_of(problem)
    perturbations = sample_perturbations(s.robust, s.seed + 7919) if s.robust else []
    if s.robust and s.robust_budget < s.population * (1 + s.robust):
        raise ProblemError(
            f"{problem.source}: [search] robust_budget = {s.robust_budget} runs is less than one "
            f"generation (population {s.population} x {1 + s.robust} runs per candidate)"
        )
    x0 = start_point(problem, family) if x0 is None else np.asarray(x0, float)
    if x0.shape != (family.dimension,) or not np.all((x0 >= 0) & (x0 <= 1)):
        raise ProblemError(f"x0 must be {family.dimension} numbers in [0, 1], got {x0.tolist()}")
    outcome = SearchOutcome(family, goal, history, None, None, budget=budget)
    runners = []

    if on_stage:
        on_stage("search")
    with progress_bar(budget, "fold search", progress) as bar:
        runner = _Runner(problem, search_executor, history, goal, [], bar, "search")
        runners.append(runner)
        if bar is not None:
            bar.update(min(budget, sum(e.runs for e in history.of_stage("search"))))
        es = _cma(x0, s, s.sigma, s.seed)
        outcome.stop_reason = _search(runner, es, x0, family, budget, where)
    ranked = sorted((e for e in history.of_stage("search") if e.status == "ok"), key=rank_key)
    if ranked and s.robust:
        if on_stage:
            on_stage("robust")
        with progress_bar(s.robust_budget, "robust stage", progress) as bar:
            screen = s.robust_screen
            runner = _Runner(
                problem, search_executor, history, goal, perturbations, bar, "robust", screen
            )
            runners.append(runner)
            if bar is not None:
                bar.update(min(s.robust_budget, sum(e.runs for e in history.of_stage("robust"))))
            best = np.array(ranked[0].unit)  # the search's best
            es = _cma(best, s, s.robust_sigma, s.seed + 1)
            reason = _search(runner, es, best, family, s.robust_budget, where)
            outcome.stop_reason += f"; robust stage: {reason}"
        robust = [e for e in history.of_stage("robust") if e.status == "ok"]
        ranked = sorted(robust, key=rank_key) or ranked
    if ranked:
        same = confirm_executor is search_executor
        _confirm_and_try(
            problem,
            confirm_executor,
            outcome,
            ranked,
            perturbations if s.robust else [],
            progress,
            on_stage,
            runners,
            same,
        )
    outcome.runs_this_call = sum(r.runs for r in runners)
    outcome.wall_time_s = time.perf_counter() - started
    return outcome


def _search(
    runner: _Runner, es, first: np.ndarray, family: MotionFamily, budget: int, where: str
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
                    _evaluation_of(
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


def _confirm_and_try(
    problem, executor, outcome, ranked, perturbations, progress, on_stage, runners, same=False
) -> None:
    """The confirm and trial stages (module docstring), into ``outcome``; ``same``: the confirm
    executor is the search's (its evaluations are taken over, not run again)."""
    s, history, family = problem.search, outcome.history, outcome.family
    if on_stage:
        on_stage("confirm")
    chosen: list[Evaluation] = []
    for ev in ranked:
        if all(not _same(ev.unit, c.unit) for c in chosen):
            chosen.append(ev)
        if len(chosen) == s.confirm:
            break
    runner = _Runner(problem, executor, history, outcome.goal, perturbations, None)
    runner.keep = True
    runners.append(runner)
    todo, index = [], _next_index(history, "confirm")
    for rank, ev in enumerate(chosen):
        if _recorded(history, "confirm", ev.unit) is not None:
            continue
        if same and not ev.extra.get("screened"):
            # the same deterministic physics: the search's runs are the confirmation, scored as
            # a confirmation scores them (a screened stage's capped score: its mean again)
            extra = {k: v for k, v in ev.extra.items() if k != "robust_mean"}
            history.append(
                replace(
                    ev,
                    index=index,
                    stage="confirm",
                    generation=rank,
                    runs=0,
                    score=float(ev.extra.get("robust_mean", ev.score)),
                    extra={**extra, "taken_over_from": f"{ev.stage} {ev.index}"},
                )
            )
        else:
            params = family.from_unit(np.array(ev.unit))
            todo.append((index, rank, np.array(ev.unit), ev.params, family.trajectory(params)))
        index += 1
    with progress_bar(len(todo) * (1 + len(perturbations)), "confirm", progress) as bar:
        runner.bar = bar
        runner.run(todo, "confirm")
    confirmed = [_recorded(history, "confirm", c.unit) for c in chosen]
    confirmed = [e for e in confirmed if e is not None and e.status == "ok"]
    if not confirmed:
        return
    best = min(confirmed, key=rank_key)
    outcome.best = best
    outcome.best_params = family.from_unit(np.array(best.unit))
    outcome.best_execution = runner.kept.get(best.index)
    outcome.robustness = {**success_rate(0, 0), "failed_runs": 0}
    if not s.trials:
        return
    if on_stage:
        on_stage("trials")
    perturbs = sample_perturbations(s.trials, s.seed + 104729)
    traj = family.trajectory(outcome.best_params)
    todo, index = [], _next_index(history, "trial")
    for k, pert in enumerate(perturbs):
        if _recorded(history, "trial", best.unit, generation=k) is None:
            todo.append((index, k, np.array(best.unit), pert.as_dict(), pert))
            index += 1
    trial_runner = _TrialRunner(problem, executor, history, outcome.goal)
    runners.append(trial_runner)
    with progress_bar(len(todo), "trials", progress) as bar:
        trial_runner.bar = bar
        trial_runner.run_trials(todo, traj)
    outcome.trials = [_recorded(history, "trial", best.unit, generation=k) for k in range(s.trials)]
    outcome.trials = [e for e in outcome.trials if e is not None]
    ok = [e for e in outcome.trials if e.status == "ok"]
    rate = success_rate(sum(e.graspable for e in outcome.trials), len(outcome.trials))
    rate["failed_runs"] = len(outcome.trials) - len(ok)
    outcome.robustness = rate


class _TrialRunner(_Runner):
    """Runs one motion under given perturbations (the trials stage)."""

    def __init__(self, problem, executor, history, goal) -> None:
        super().__init__(problem, executor, history, goal, [], None)

    def run_trials(self, items, traj) -> None:
        problems, trajs, kept = [], [], []
        limits = self.problem.robot.limits
        for item in items:
            pert = item[4]
            try:
                trajs.append(pert.trajectory(traj, limits))
            except FoldoptError as exc:
                self.history.append(_failed(item[:4] + (None,), "trial", 0, str(exc), 0.0))
                continue
            problems.append(pert.problem(self.problem))
            kept.append(item)

        def on_done(n: int, entry) -> None:
            index, gen, unit, params, _ = kept[n]
            self._ran()
            self.history.append(
                self._evaluation((index, gen, unit, params, None), [entry], "trial")
            )

        if trajs:
            self.executor.execute_many(problems, trajs, on_done=on_done)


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
