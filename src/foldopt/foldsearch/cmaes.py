"""One CMA-ES stage of the fold search: generations of candidates run on an executor.

:func:`cma_stage` asks CMA-ES (``cma``) for a generation, turns each point of the unit cube into
a motion of the family (a motion that does not fit the duration is scored without a run, by
:data:`INFEASIBLE_SCORE` growing with the excess), has a
:class:`~foldopt.foldsearch.runner.CandidateRunner` run and record them, and tells CMA-ES the
scores, until CMA-ES stops or the next generation would pass the budget. Its first candidate is
the stage's start itself, so that a stage never ends worse than it started; in a robust stage on
fresh draws the runner's perturbations are drawn anew for every generation
(:attr:`~foldopt.foldsearch.runner.CandidateRunner.fresh`) and the stage's incumbent (its best
so far, pooled over every generation that ran it) is run again in each generation on the new
draws: CMA-ES is told its new score (a noisy objective's re-evaluated incumbent), and its pooled
estimate sharpens.

Resume: CMA-ES is deterministic for its seed (its samples come from a private generator), so a
stage asked again asks for the same candidates in the same order; those the history holds are
not run again (a recorded candidate must be the one asked for, else the history is of another
search: a :class:`~foldopt.errors.DataError`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np

from ..errors import DataError
from .family import InfeasibleMotionError, MotionFamily
from .history import Evaluation
from .runner import CandidateRunner, evaluation_of, same_unit

__all__ = ["INFEASIBLE_SCORE", "cma_stage", "new_cma"]

#: The base score of a candidate whose motion does not fit the duration (above every real
#: score, as :data:`~foldopt.foldsearch.runner.FAILED_SCORE`).
INFEASIBLE_SCORE = 1e3


def new_cma(x0: np.ndarray, s, sigma: float, seed: int):
    """CMA-ES on the unit cube from ``x0`` (``s``: the ``[search]`` settings, its population),
    its samples from a private generator."""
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


def _check_recorded(ev: Evaluation, unit: np.ndarray, where: str) -> None:
    if not same_unit(ev.unit, unit):
        raise DataError(
            f"{where}: {ev.stage} evaluation {ev.index} of the history is not the candidate "
            "this search asks for (another problem, seed or settings): start afresh without "
            "resume"
        )


def _items(runner, family, X, index, gen, where) -> tuple[list, list, int]:
    """A generation's items to run, its infeasible evaluations, and the runs recorded ones
    took (a resumed stage)."""
    items, infeasible, recorded = [], [], 0
    for n, u in enumerate(X):
        ev = runner.history.find(runner.stage, index + n)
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
                    extra=dict(runner.tag),
                )
            )
            continue
        items.append((index + n, gen, u, family.describe(params), traj))
    return items, infeasible, recorded


def cma_stage(
    runner: CandidateRunner,
    es,
    first: np.ndarray,
    family: MotionFamily,
    budget: int,
    where: str,
    first_index: int = 0,
    incumbent: Callable[[int], np.ndarray | None] | None = None,
) -> str:
    """A CMA-ES stage from ``es`` (centred on ``first``), within ``budget`` runs; returns why it
    stopped. Candidates get the indices ``first_index``, ``first_index + 1``, ...; with
    ``incumbent(first_index)`` (the stage's best so far, or None), the second candidate of
    every generation after the first is it (module docstring)."""
    import cma

    history = runner.history
    used, index, gen = 0, first_index, 0
    while True:
        if es.stop():
            return "CMA-ES stopped: " + ", ".join(str(k) for k in es.stop())
        best = incumbent(first_index) if incumbent is not None and gen > 0 else None
        es.inject([first] if gen == 0 else ([best] if best is not None else []), force=True)
        X = np.array(es.ask())
        if gen == 0:
            X[0] = first  # exactly (CMA-ES's boundary handling moves an injected point)
        elif best is not None:
            X[0] = best
        if runner.fresh is not None:
            runner.perturbations, runner.tag = runner.fresh(gen)
        items, infeasible, recorded = _items(runner, family, X, index, gen, where)
        # a screened generation needs its nominal runs; its perturbed ones fit what is left
        per_candidate = 1 + len(runner.perturbations)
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
            # the injected candidates are exact, not CMA-ES's boundary-handled copies: CMA-ES
            # calls them orphaned (at once, or some generations later), harmlessly
            warnings.simplefilter("ignore", cma.evolution_strategy.InjectionWarning)
            es.tell(list(X), scores)
        index += len(X)
        gen += 1
