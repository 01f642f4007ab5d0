"""The robust stage of the fold search: CMA-ES on the expected success over the perturbation set.

The stage starts from the search stage's best and runs ``[search] restarts`` CMA-ES runs, each
with its share of ``robust_budget`` and its own seed, the first from the search's best and
restart r from its r-th best distinct candidate that was graspable (the best when fewer were;
any, when none was: :func:`_starts`). A candidate runs on the nominal cloth and on
``[search] robust = K`` perturbed ones (:mod:`~foldopt.foldsearch.perturb`), and scores the mean
of ``max(score, ROBUST_FLOOR)`` over them, each at most ``[search] robust_cap`` if set
(:func:`~foldopt.foldsearch.runner.robust_score`; run by
:class:`~foldopt.foldsearch.runner.CandidateRunner`; the screen of ``robust_screen`` applies).
Which perturbed cloths:

- **fresh draws** (``[search] robust_fresh = true``, the default): K new draws for every
  generation of every restart, shared by the generation's candidates (common random numbers
  within a generation, none across: no fixed cloths to overfit). The draws' seed comes from
  the search's seed, the restart and the generation (:func:`draws_seed`) and is recorded in
  each evaluation's ``extra`` (``restart``, ``draws_seed``). The noise is handled by
  re-evaluation: each generation after the first runs the restart's incumbent again on its new
  draws (:func:`~foldopt.foldsearch.cmaes.cma_stage`), and candidates rank by their **pooled**
  record, every run of that motion in the stage counted: the Wilson lower bound (95 %) of its
  graspable share first, then its mean score (:func:`pooled_ranking`), so that a motion lucky
  on one generation's K draws does not outrank one that held over many.
- **fixed cloths** (``robust_fresh = false``): the same K draws for every candidate (the
  earlier behaviour; the search's own cloths can be overfitted).

The stage's ranking goes to the confirmation (:mod:`~foldopt.foldsearch.confirm`), which on
fresh draws runs the best candidates on draws none of them was scored on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..util import progress_bar
from .cmaes import cma_stage, new_cma
from .history import Evaluation, History
from .perturb import sample_perturbations
from .runner import CandidateRunner, rank_key, same_unit

__all__ = ["Pooled", "draws_seed", "pooled_ranking", "robust_stage", "wilson_low"]

#: Index stride between restarts in the stage (restart r's candidates from r * stride).
RESTART_STRIDE = 1_000_000


def draws_seed(seed: int, restart: int, generation: int) -> int:
    """The seed of a generation's fresh draws (``[search] seed``, restart, generation)."""
    return int(np.random.SeedSequence([int(seed), 7919, restart, generation]).generate_state(1)[0])


def wilson_low(successes: float, trials: float, z: float = 1.959964) -> float:
    """Lower end of the 95 % Wilson score interval of a share (0 for no trial)."""
    if trials <= 0:
        return 0.0
    p = successes / trials
    centre = p + z * z / (2 * trials)
    spread = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return max(0.0, (centre - spread) / (1 + z * z / trials))


@dataclass(frozen=True)
class Pooled:
    """Every run of one motion in a stage: ``successes`` graspable of ``trials`` cloths, the
    mean score of its evaluations, and its latest evaluation."""

    evaluation: Evaluation
    successes: int
    trials: int
    mean_score: float

    @property
    def key(self) -> tuple:
        """Rank, best first: Wilson lower bound, share, mean score, order asked."""
        share = self.successes / self.trials if self.trials else 0.0
        low = wilson_low(self.successes, self.trials)
        return (-low, -share, self.mean_score, self.evaluation.index)


def _cloths(ev: Evaluation) -> int:
    """The cloths an evaluation stands for: the nominal and its generation's draws (a
    screened-out one's unrun cloths too), else its runs."""
    if "cloths" in ev.extra:
        return 1 + int(ev.extra["cloths"])
    return max(ev.runs, len(ev.members), 1)


def pooled_ranking(evaluations: list[Evaluation]) -> list[Pooled]:
    """The ``ok`` evaluations grouped by motion (unit cube point), best first (module
    docstring). A screened-out evaluation counts all its cloths, the unrun ones as misses."""
    groups: list[list[Evaluation]] = []
    for ev in sorted((e for e in evaluations if e.status == "ok"), key=lambda e: e.index):
        for g in groups:
            if same_unit(g[0].unit, ev.unit):
                g.append(ev)
                break
        else:
            groups.append([ev])
    out = []
    for g in groups:
        share = [e.extra.get("graspable_share", float(e.graspable)) for e in g]
        cloths = [_cloths(e) for e in g]
        successes = sum(round(s * c) for s, c in zip(share, cloths, strict=True))
        out.append(
            Pooled(g[-1], int(successes), int(sum(cloths)), float(np.mean([e.score for e in g])))
        )
    return sorted(out, key=lambda p: p.key)


def _starts(search_ranked: list[Evaluation], restarts: int) -> list[np.ndarray]:
    """Restart r's start: the r-th best distinct search candidate that was graspable (the
    best of them when fewer: the restart then differs by its seed, its CMA-ES stream and its
    draws), or the r-th best distinct candidate when none was. (A restart from a candidate
    that was no fold spent its whole share on cloths none of its motions caught: fold_batch
    from the shipped fold, restart 2, 0 of 360 runs.)"""
    distinct: list[Evaluation] = []
    for ev in search_ranked:
        if all(not same_unit(ev.unit, d.unit) for d in distinct):
            distinct.append(ev)
    folds = [ev for ev in distinct if ev.graspable] or distinct
    return [np.array(folds[r if r < len(folds) else 0].unit) for r in range(restarts)]


def robust_stage(problem, executor, outcome, search_ranked, perturbations, progress, on_stage):
    """The robust stage (module docstring), from the search stage's evaluations
    ``search_ranked`` (best first), within ``[search] robust_budget`` runs; its stop reasons
    added to ``outcome``'s. ``perturbations``: the fixed cloths (``robust_fresh = false``).
    Returns the stage's runner and its candidates, best first (fresh draws: by their pooled
    record, each with ``pooled_successes`` and ``pooled_trials`` in ``extra``)."""
    s, history = problem.search, outcome.history
    fresh = s.robust_fresh
    if on_stage:
        on_stage("robust")
    share = s.robust_budget // s.restarts
    with progress_bar(s.robust_budget, "robust stage", progress) as bar:
        runner = CandidateRunner(
            problem, executor, history, outcome.goal, perturbations, bar, "robust", s.robust_screen
        )
        if bar is not None:
            bar.update(min(s.robust_budget, sum(e.runs for e in history.of_stage("robust"))))
        reasons = []
        for r, start in enumerate(_starts(search_ranked, s.restarts)):
            if fresh:
                runner.fresh = _fresh_draws(problem, r)
            es = new_cma(start, s, s.robust_sigma, s.seed + 1 + 1000 * r)
            first = r * RESTART_STRIDE
            incumbent = _incumbent(history, r) if fresh else None
            reason = cma_stage(
                runner, es, start, outcome.family, share, history.name, first, incumbent
            )
            reasons.append(reason if s.restarts == 1 else f"restart {r + 1}: {reason}")
        runner.fresh, runner.tag = None, {}
        outcome.stop_reason += "; robust stage: " + "; ".join(reasons)
    robust = [e for e in history.of_stage("robust") if e.status == "ok"]
    if not fresh:
        return runner, sorted(robust, key=rank_key)
    ranked = []
    for p in pooled_ranking(robust):
        extra = {**p.evaluation.extra, "pooled_successes": p.successes, "pooled_trials": p.trials}
        ranked.append(replace(p.evaluation, extra=extra))
    return runner, ranked


def _fresh_draws(problem, restart: int):
    """``fresh(generation)`` of a restart: that generation's draws and their tag."""
    s = problem.search

    def fresh(generation: int):
        seed = draws_seed(s.seed, restart, generation)
        draws = sample_perturbations(s.robust, seed, ranges=problem.perturb.ranges)
        return draws, {"restart": restart, "draws_seed": seed, "cloths": s.robust}

    return fresh


def _incumbent(history: History, restart: int):
    """``incumbent(first_index)``: the restart's best motion so far by its pooled record."""

    def best(first_index: int):
        mine = [
            e
            for e in history.of_stage("robust")
            if first_index <= e.index < first_index + RESTART_STRIDE
        ]
        ranked = pooled_ranking(mine)
        return np.array(ranked[0].evaluation.unit) if ranked else None

    return best
