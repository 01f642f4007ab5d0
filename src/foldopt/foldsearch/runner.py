"""Running a fold search's candidates on an executor, and recording their evaluations.

A :class:`CandidateRunner` runs a batch of candidates (each on the nominal cloth and, in robust
mode, on the perturbed ones) and appends each candidate's
:class:`~foldopt.foldsearch.history.Evaluation` to the history as soon as its runs are done; in
the screened robust mode (``[search] robust_screen``) the perturbed runs only follow a good
nominal one (:meth:`CandidateRunner.run_screened`, the rules in
:mod:`~foldopt.foldsearch.search`). A :class:`TrialRunner` runs one motion under given
perturbations (the trials stage). Every runner counts the physics runs it made.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import DataError, FoldoptError
from ..execution.executor import Execution, execute_streamed
from .capture import Capture, CaptureGoal, capture_of_execution
from .history import Evaluation

__all__ = [
    "FAILED_SCORE",
    "ROBUST_FLOOR",
    "CandidateRunner",
    "Measured",
    "TrialRunner",
    "evaluation_of",
    "failed",
    "measured",
    "rank_key",
    "robust_score",
    "same_unit",
]

#: Score of a candidate whose run failed (every real score of a fold within a few metres of the
#: hands is far below).
FAILED_SCORE = 1e3
#: Robust mode: a run whose score is below this counts as this (caught with a margin).
ROBUST_FLOOR = 0.5


@dataclass(frozen=True)
class Measured:
    """One run as a candidate's evaluation needs it, made as the run arrives (the run itself
    is then dropped: a batch's runs are never held, only these).

    Attributes:
        capture: The fold's capture (None if the run failed or its capture cannot be read).
        error: The run's error, or the error reading its capture (None if neither).
        ran: The run completed (its error, if any, is the capture's).
        wall_time_s: The run's time (s).
    """

    capture: Capture | None
    error: FoldoptError | None
    ran: bool
    wall_time_s: float


def measured(entry, goal: CaptureGoal) -> Measured:
    """An executor's entry (an :class:`Execution` or the error that ended it), measured."""
    if not isinstance(entry, Execution):
        return Measured(None, entry, False, 0.0)
    try:
        return Measured(capture_of_execution(entry, goal), None, True, entry.wall_time_s)
    except DataError as exc:
        return Measured(None, exc, True, entry.wall_time_s)


def robust_score(scores, cap: float | None = None) -> float:
    """A candidate's robust score from its runs' scores: their mean, each raised to
    :data:`ROBUST_FLOOR` (a margin beyond it is not paid for) and, with ``cap`` (``[search]
    robust_cap``, >= 1), lowered to it (a far miss counts as a near one, so that the mean ranks
    by how many runs are caught rather than by how far the worst miss is)."""
    high = math.inf if cap is None else cap
    return float(np.mean(np.clip(scores, ROBUST_FLOOR, high)))


def rank_key(ev: Evaluation) -> tuple:
    """Order of candidates, best first: the share of graspable runs (robust mode; nominal: 0
    or 1), then the score, then the order asked."""
    share = ev.extra.get("graspable_share", float(ev.graspable))
    return (-share, ev.score, ev.index)


def evaluation_of(item, stage: str, **fields) -> Evaluation:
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


def failed(item, stage: str, runs: int, error: str, wall: float) -> Evaluation:
    """The evaluation of an item whose run (or its set-up) failed with ``error``."""
    return evaluation_of(
        item,
        stage,
        status="failed",
        score=FAILED_SCORE,
        runs=runs,
        error=error,
        wall_time_s=wall,
    )


def same_unit(unit_a, unit_b) -> bool:
    """The same point of the unit cube (to 1e-9)."""
    a, b = np.asarray(unit_a, float), np.asarray(unit_b, float)
    return a.shape == b.shape and float(np.max(np.abs(a - b))) <= 1e-9


class CandidateRunner:
    """Runs candidates on an executor, records each evaluation as its runs finish."""

    def __init__(
        self, problem, executor, history, goal, perturbations, bar=None, stage="", screen=None
    ) -> None:
        self.problem, self.executor, self.history = problem, executor, history
        self.stage = stage
        self.goal, self.perturbations, self.bar = goal, perturbations, bar
        self.screen = screen  # robust mode: perturbed runs only at a nominal score <= this
        self.runs = 0  # runs made by this runner
        # robust stage on fresh draws: fresh(generation) -> (that generation's perturbations,
        # the tag its evaluations carry in extra); set by the stage, called by cma_stage
        self.fresh: Callable[[int], tuple[list, dict]] | None = None
        self.tag: dict = {}

    @property
    def screened(self) -> bool:
        """Whether candidates run on the perturbed cloths only after a good nominal run."""
        return bool(self.perturbations) and self.screen is not None

    def _ran(self) -> None:
        self.runs += 1
        if self.bar is not None:
            self.bar.update(1)

    def _append(self, evaluation: Evaluation, stage: str) -> None:
        if self.tag:
            evaluation = replace(evaluation, extra={**evaluation.extra, **self.tag})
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

    def _variants_of(self, items, stage: str) -> dict[int, tuple[list, list]]:
        """Each item's :meth:`variants` by its position; an item whose variants cannot be made
        is recorded as failed (the search goes on)."""
        variants: dict[int, tuple[list, list]] = {}
        for n, item in enumerate(items):
            try:
                variants[n] = self.variants(item[4])
            except FoldoptError as exc:
                self._append(failed(item, stage, 0, str(exc), 0.0), stage)
        return variants

    def _execute(
        self, runs: dict[int, tuple[list, list]], complete: Callable[[int, list], None]
    ) -> None:
        """Run every candidate's ``(problems, trajectories)`` in one batch; ``complete(n,
        entries)`` as soon as all of candidate ``n``'s runs are done (its entries in order)."""
        problems, trajs, owner = [], [], []
        for n, (ps, ts) in runs.items():
            problems += ps
            trajs += ts
            owner += [n] * len(ts)
        count = Counter(owner)
        done: dict[int, dict[int, object]] = {n: {} for n in count}

        def on_done(k: int, entry) -> None:
            n = owner[k]
            done[n][k] = measured(entry, self.goal)  # the run dropped: its figures kept
            self._ran()
            if len(done[n]) == count[n]:
                entries = done.pop(n)
                complete(n, [entries[j] for j in sorted(entries)])

        if trajs:
            execute_streamed(self.executor, problems, trajs, on_done)

    def run(
        self,
        items: Sequence[tuple[int, int, np.ndarray, dict, object]],
        stage: str,
        budget_left: int | None = None,
    ) -> None:
        """Evaluate ``(index, generation, unit, params, trajectory)`` items; append each.
        Screened (:attr:`screened`), within ``budget_left`` runs."""
        if self.screened:
            self.run_screened(items, stage, budget_left)
            return

        def complete(n: int, entries: list) -> None:
            self._append(self._evaluation(items[n], entries, stage), stage)

        self._execute(self._variants_of(items, stage), complete)

    def run_screened(self, items, stage: str, budget_left: int | None) -> None:
        """Robust mode, screened: every candidate's nominal run first (one batch); then, in a
        second batch, the perturbed runs of those whose nominal score is at most ``screen``,
        best first, as many as ``budget_left`` allows. A screened-out candidate is scored by
        its nominal run (above ``screen``; one cut for the budget by ``screen`` at best), its
        unrun cloths counted as not graspable; one run
        on every cloth by its robust score capped at ``screen`` (the mean in ``robust_mean``),
        so that a candidate near a fold ranks above every one far from it."""
        variants = self._variants_of(items, stage)
        nominal: dict[int, Measured] = {}

        def first(n: int, entries: list) -> None:
            nominal[n] = entries[0]

        self._execute({n: ([ps[0]], [ts[0]]) for n, (ps, ts) in variants.items()}, first)
        alone = self._nominal(items, list(variants), nominal, stage)
        passing = self._screen(alone, len(variants), budget_left, stage)
        screen = float(self.screen)

        def rest(n: int, entries: list) -> None:
            ev = self._evaluation(items[n], [nominal[n]] + entries, stage)
            if ev.status == "ok":  # capped: it ranks above every screened-out candidate
                extra = {**ev.extra, "robust_mean": ev.score}
                ev = replace(ev, score=min(ev.score, screen), extra=extra)
            self._append(ev, stage)

        self._execute({n: (variants[n][0][1:], variants[n][1][1:]) for n in passing}, rest)

    def _nominal(self, items, order: list[int], nominal: dict, stage: str) -> dict:
        """Each candidate's nominal run evaluated alone, those that ran (``status`` ok); a
        failed run, or a capture that cannot be read, is recorded, nothing more."""
        alone: dict[int, Evaluation] = {}
        for n in order:
            ev = self._evaluation(items[n], [nominal[n]], stage)
            if ev.status == "ok":
                alone[n] = ev
            else:
                self._append(ev, stage)
        return alone

    def _screen(self, alone: dict, asked: int, budget_left: int | None, stage: str) -> list:
        """The candidates to run on the perturbed cloths, best first (nominal score at most
        ``screen``, as many as ``budget_left`` leaves room for after the ``asked`` nominal
        runs); the others recorded, scored by their nominal run."""
        K, screen = len(self.perturbations), float(self.screen)
        passing = sorted(
            (n for n in alone if alone[n].score <= screen), key=lambda n: (alone[n].score, n)
        )
        near = set(passing)
        if budget_left is not None:
            passing = passing[: max(0, (budget_left - asked) // K)]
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
        return passing

    def _evaluation(self, item, entries: list[Measured], stage) -> Evaluation:
        """A candidate's evaluation from its runs, measured (:func:`measured`): failed with
        the first run's error, else the first capture that cannot be read."""
        wall = float(sum(e.wall_time_s for e in entries))
        errors = [e.error for e in entries if not e.ran] or [e.error for e in entries if e.error]
        if errors:
            return failed(item, stage, len(entries), str(errors[0]), wall)
        captures = [e.capture for e in entries if e.capture is not None]
        scores = [c.score for c in captures]
        robust = len(scores) > 1
        return evaluation_of(
            item,
            stage,
            status="ok",
            score=robust_score(scores, self.problem.search.robust_cap) if robust else scores[0],
            runs=len(entries),
            capture=captures[0].as_dict(),
            members=tuple(scores) if robust else (),
            wall_time_s=wall,
            extra={"graspable_share": float(np.mean([c.graspable for c in captures]))}
            if robust
            else {},
        )


class TrialRunner(CandidateRunner):
    """Runs one motion under given perturbations (the trials stage, or ``stage``)."""

    def __init__(self, problem, executor, history, goal, stage: str = "trial") -> None:
        super().__init__(problem, executor, history, goal, [], None, stage)

    def run_trials(self, items, traj) -> None:
        """Evaluate ``(index, trial, unit, params, perturbation)`` items of the motion
        ``traj``, one run each; append each."""
        problems, trajs, kept = [], [], []
        limits = self.problem.robot.limits
        for item in items:
            pert = item[4]
            try:
                trajs.append(pert.trajectory(traj, limits))
            except FoldoptError as exc:
                self.history.append(failed(item[:4] + (None,), self.stage, 0, str(exc), 0.0))
                continue
            problems.append(pert.problem(self.problem))
            kept.append(item)

        def on_done(n: int, entry) -> None:
            index, gen, unit, params, _ = kept[n]
            self._ran()
            ran = measured(entry, self.goal)
            self.history.append(
                self._evaluation((index, gen, unit, params, None), [ran], self.stage)
            )

        if trajs:
            execute_streamed(self.executor, problems, trajs, on_done)
