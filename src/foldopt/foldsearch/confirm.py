"""The fold search's last stages: confirmation of the best candidates, and trials of the best.

**confirm**: the ``[search] confirm`` best distinct candidates on the *confirm executor* (the
problem's ``[physics]`` cloth; with the robust stage's perturbations too), and after a robust
stage on fresh draws the search's start too when it is not among them; the best of them is
the result. When the confirm executor *is* the search executor, a candidate's search runs are
taken over as its confirmation, without running (the rules in
:mod:`~foldopt.foldsearch.search`). **trials**: the result under ``[search] trials`` fresh draws
of the perturbation set, on the confirm executor: the success rate with its 95 % interval.
Both are recorded by the candidate they ran, so a resumed search that finds a better candidate
confirms and tries that one. :func:`trials_of` runs a motion under given perturbations, for
studies of the success rate.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import DataError, FoldoptError
from ..execution.executor import execute_streamed
from ..util import progress_bar
from .capture import Capture, capture_of_execution, goal_of
from .history import Evaluation, History
from .perturb import sample_perturbations, success_rate
from .runner import CandidateRunner, TrialRunner, rank_key, same_unit

__all__ = ["confirm_and_try", "trial_draws", "trials_of"]


def _recorded(history: History, stage: str, unit, generation: int | None = None):
    """The evaluation of ``stage`` that ran ``unit`` (and ``generation``, for trials)."""
    for ev in history.of_stage(stage):
        if same_unit(ev.unit, unit) and (generation is None or ev.generation == generation):
            return ev
    return None


def _next_index(history: History, stage: str) -> int:
    return max((e.index for e in history.of_stage(stage)), default=-1) + 1


def _distinct(ranked: list[Evaluation], n: int) -> list[Evaluation]:
    """The ``n`` best candidates of ``ranked`` (best first) at distinct points."""
    chosen: list[Evaluation] = []
    for ev in ranked:
        if all(not same_unit(ev.unit, c.unit) for c in chosen):
            chosen.append(ev)
        if len(chosen) == n:
            break
    return chosen


def confirm_and_try(
    problem,
    executor,
    outcome,
    ranked,
    perturbations,
    progress,
    on_stage,
    runners,
    same=False,
    cross_executor=None,
    start=None,
) -> None:
    """The confirm, trial and cross-check stages (module docstring), into ``outcome``;
    ``same``: the confirm executor is the search's (its evaluations are taken over, not run
    again); ``cross_executor``: the cross-check's (None: none); ``start``: the search's start
    (a point of the unit cube), confirmed beside the best when it is not among them, so that
    the result is no worse than it on the confirmation's own draws. Each runner made is
    appended to ``runners``."""
    s, history, family = problem.search, outcome.history, outcome.family
    if on_stage:
        on_stage("confirm")
    chosen = _distinct(ranked, s.confirm)
    given = None if start is None else _recorded(history, "search", start)
    if (
        given is not None
        and given.status == "ok"
        and all(not same_unit(given.unit, c.unit) for c in chosen)
    ):
        chosen.append(given)
    runner = CandidateRunner(problem, executor, history, outcome.goal, perturbations, None)
    runners.append(runner)
    todo = _to_confirm(history, chosen, family, same)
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
    outcome.robustness = {**success_rate(0, 0), "failed_runs": 0}
    if not s.trials:
        return
    if on_stage:
        on_stage("trials")
    _try(problem, executor, outcome, progress, runners)
    if cross_executor is not None and s.cross_check:
        if on_stage:
            on_stage("cross-check")
        _try(problem, cross_executor, outcome, progress, runners, cross=True)


def _to_confirm(history: History, chosen: list[Evaluation], family, same: bool) -> list:
    """The items of the chosen candidates to run on the confirm executor (those not confirmed
    yet); with ``same``, a candidate run on every cloth is taken over into the history."""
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
    return todo


def _try(problem, executor, outcome, progress, runners, cross: bool = False) -> None:
    """The trials of ``outcome.best`` (those not recorded yet), into ``outcome.trials`` and
    ``outcome.robustness``; ``cross``: the cross-check, the first ``[search] cross_check`` of
    the same draws, into ``outcome.cross_trials`` and ``outcome.cross_check``."""
    s, history, best = problem.search, outcome.history, outcome.best
    stage = "cross" if cross else "trial"
    count = min(s.cross_check, s.trials) if cross else s.trials
    perturbs = trial_draws(problem)[:count]
    traj = outcome.family.trajectory(outcome.best_params)
    todo, index = [], _next_index(history, stage)
    for k, pert in enumerate(perturbs):
        if _recorded(history, stage, best.unit, generation=k) is None:
            todo.append((index, k, np.array(best.unit), pert.as_dict(), pert))
            index += 1
    trial_runner = TrialRunner(problem, executor, history, outcome.goal, stage)
    runners.append(trial_runner)
    with progress_bar(len(todo), "cross-check" if cross else "trials", progress) as bar:
        trial_runner.bar = bar
        trial_runner.run_trials(todo, traj)
    trials = [_recorded(history, stage, best.unit, generation=k) for k in range(count)]
    trials = [e for e in trials if e is not None]
    ok = [e for e in trials if e.status == "ok"]
    rate = success_rate(sum(e.graspable for e in trials), len(trials))
    rate["failed_runs"] = len(trials) - len(ok)
    rate["engine"] = _engine_of(problem, executor)
    if cross:
        outcome.cross_trials, outcome.cross_check = trials, rate
    else:
        outcome.trials, outcome.robustness = trials, rate


def trial_draws(problem) -> list:
    """The ``[search] trials`` draws of the perturbation set a search's best is tried on (the
    cross-check: the first ``[search] cross_check`` of them)."""
    s = problem.search
    return sample_perturbations(s.trials, s.seed + 104729, ranges=problem.perturb.ranges)


def _engine_of(problem, executor) -> dict:
    """The engine a stage ran on: its name, time step (s), simulated grid and arithmetic."""
    settings = getattr(executor, "settings_for", None)
    if settings is None:
        return {"name": type(executor).__name__}
    p = settings(problem)
    grid = list(p.grid) if p.grid else [problem.cloth.rows, problem.cloth.cols]
    out = {"name": p.engine, "timestep_s": p.timestep_s, "grid": grid}
    if p.engine == "batch":
        out["precision"] = p.precision
    return out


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
    out: list[Capture | FoldoptError | None] = [None] * len(trajs)

    def capture(n: int, entry) -> None:  # each run dropped once measured
        if isinstance(entry, FoldoptError):
            out[n] = entry
            return
        try:
            out[n] = capture_of_execution(entry, goal)
        except DataError as exc:
            out[n] = exc

    execute_streamed(executor, problems, trajs, capture)
    return out  # type: ignore[return-value]
