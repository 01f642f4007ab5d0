"""How reproducible the refined plan's figure is: its plan re-run from perturbed starts.

The loop returns the best of its executions, and an execution's stop profile can be chaotic:
re-run from a settled state moved by 1e-6 m (a thousandth of a millimetre,
:data:`foldopt.execution.DEFAULT_PERTURB_M`), the same trajectory gives a profile that differs
by 1-3 mm RMS on ``paper_fold`` and by 6-45 mm on ``hook`` (docs/refine.md). The best
of ten such draws is then an optimistic figure. :func:`check_plan` runs the refined plan
``runs`` times more on fresh members (member k perturbed with seed ``s + k``, ``s`` the first
seed after the loop's own: 1 after unperturbed single executions, K after an ensemble of K),
measures each as the loop does (hand 1's column at the stop, RMS), the members' mean as an
ensemble's execution is measured, and the spread of the profiles about their mean: what a user
can expect of the plan, next to the one figure it was selected by.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..errors import FoldoptError, FoldoptWarning, SolverError
from ..execution import DEFAULT_PERTURB_M, PhysicsExecutor, Runner, spread
from ..physics.settings import check_perturbation
from ..plan import Plan
from ..problem import Problem
from ..util import is_count
from .law import measure, spread_about_mean

#: Re-runs of the refined plan by default (``foldopt refine --check``).
CHECK_RUNS = 4


@dataclass(frozen=True)
class Check:
    """The refined plan re-run from perturbed settled states.

    Attributes:
        seeds: The re-runs' perturbation seeds, one per re-run asked for.
        rms_m: Hand 1's profile error at the stop of each re-run (m RMS), against the target.
        spread_m: Each re-run's profile (hand 1) from the re-runs' mean profile (m RMS): the
            chaos of the stop, independent of the target.
        perturb_m: RMS perturbation (m) of each re-run's settled state.
        error: A failed re-run's message (then ``rms_m`` and ``spread_m`` are empty).
        mean_rms_m: The re-runs' mean profile (hand 1) against the target (m RMS), as the
            loop measures an ensemble's execution (None if a re-run failed).
    """

    seeds: tuple[int, ...]
    rms_m: np.ndarray
    spread_m: np.ndarray
    perturb_m: float
    error: str | None = None
    mean_rms_m: float | None = None

    @property
    def runs(self) -> int:
        """Re-runs asked for."""
        return len(self.seeds)

    @property
    def median_rms_m(self) -> float | None:
        """The re-runs' median profile error (m RMS), None if one failed."""
        return None if self.error is not None else float(np.median(self.rms_m))

    def as_dict(self) -> dict:
        """The ``check`` section of ``refine.json``."""
        return {
            "runs": self.runs,
            "perturb_m": self.perturb_m,
            "seeds": list(self.seeds),
            "physics_profile_rms_m": spread(self.rms_m),
            "spread_rms_m": spread(self.spread_m),
            "each_rms_m": self.rms_m,
            "mean_profile_rms_m": self.mean_rms_m,
            "error": self.error,
        }

    def line(self) -> str:
        """One line for the command line."""
        if self.error is not None:
            return f"check: a re-run of the refined plan failed ({self.error})"
        r, s = spread(self.rms_m), spread(self.spread_m)
        return (
            f"check: the refined plan re-run {self.runs} times (settled state perturbed "
            f"{self.perturb_m:g} m): {1e3 * r['median']:.1f} mm RMS [{1e3 * r['min']:.1f}, "
            f"{1e3 * r['max']:.1f}]; their mean {_mm(self.mean_rms_m)}; each re-run "
            f"{1e3 * s['median']:.1f} mm RMS from their mean (median)"
        )


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{1e3 * value:.1f} mm"


def check_runs(runs) -> None:
    """Raise a one-line :class:`SolverError` unless ``runs`` is an integer >= 2 (one re-run has
    no spread)."""
    if not is_count(runs, 2):
        raise SolverError(f"refine: the check needs at least 2 re-runs, got {runs!r}")


def check_plan(
    problem: Problem,
    plan: Plan,
    executor: PhysicsExecutor,
    runs: int = CHECK_RUNS,
    perturb_m: float = DEFAULT_PERTURB_M,
    runner: Runner | None = None,
    progress: bool = False,
) -> Check:
    """Run ``plan`` ``runs`` times on ``executor``'s physics from perturbed settled states.

    The stop profile only (no fold phase; the stop is the same sample whatever the horizon).
    The runs go where ``executor`` sends its runs, or to ``runner`` if the executor names no
    place (by default a local cluster, one worker per CPU). A failed re-run is recorded in the
    :class:`Check`, not raised: the refined plan stands, its check says what went wrong.

    Raises:
        SolverError: ``runs`` < 2.
        PhysicsError: A bad ``perturb_m``.
    """
    check_runs(runs)
    perturb_m = check_perturbation(perturb_m)
    if runner is None or not executor.runner.is_default:
        runner = executor.runner
    # fresh members: the seeds after the loop's own (seed 0 unperturbed for single executions)
    seed = executor.seed + executor.ensemble
    repeat = executor.but(
        runner=runner,
        ensemble=runs,
        perturb_m=perturb_m,
        seed=seed,
        horizon_s=0.0,
        keep_from_stop=False,
        progress=progress,
    )
    seeds = tuple(range(seed, seed + runs))
    try:
        executed = repeat.execute(problem, plan.trajectory)
    except FoldoptError as exc:
        return Check(seeds, np.zeros(0), np.zeros(0), perturb_m, str(exc))
    hand1 = [measure(problem, m, problem.target_profile).hand1 for m in executed.members]
    spread_m = spread_about_mean(np.stack([h.achieved for h in hand1]))
    mean = measure(problem, executed, problem.target_profile).hand1.rms_m
    return Check(seeds, np.array([h.rms_m for h in hand1]), spread_m, perturb_m, None, mean)


def refine_and_check(
    problem, plan, executor, settings, surrogate, check: int, runner, progress: bool, where
):
    """The loop on ``executor`` (:func:`~foldopt.refine.refine`, ``settings`` a
    :class:`~foldopt.refine.RefineSettings`), then, on a physics executor, ``check`` re-runs of
    its best plan (none at 0; on ``runner`` if the executor names no place), with a warning
    naming ``where`` when the best was a lucky draw. Returns the refinement and the plan to
    write (the best, as refined)."""
    from .history import RefineRecord, as_refined
    from .loop import refine

    result = refine(
        problem, plan, executor, **asdict(settings), progress=progress, surrogate=surrogate
    )
    best = result.best
    record = RefineRecord(best.index, True, settings.law, best.aim, best.rms_m)
    out_plan = as_refined(problem, best.plan, record)
    if check and isinstance(executor, PhysicsExecutor):
        found = check_plan(problem, best.plan, executor, check, runner=runner, progress=progress)
        result = replace(result, check=found)
        warn_if_lucky(where, result, settings.tol_m)
    return result, out_plan


def warn_if_lucky(where, result, tol_m: float) -> None:
    """Warn when the refined plan's re-runs are worse than its execution by more than the
    tolerance: the loop's figure was a lucky draw of a chaotic stop. The same figure on both
    sides: a single execution against the re-runs' median, an ensemble's mean against the
    re-runs' mean."""
    c, best = result.check, result.best
    if c.error is not None:
        return
    ensemble = best.measured.members > 1 and c.mean_rms_m is not None
    figure, what = (c.mean_rms_m, "their mean") if ensemble else (c.median_rms_m, "median")
    if figure - best.rms_m > tol_m:
        warnings.warn(
            f"{where}: the best execution's {1e3 * best.rms_m:.1f} mm is a lucky draw of a "
            f"chaotic stop: its plan re-run {c.runs} times gives {1e3 * figure:.1f} mm "
            f"({what}; each {1e3 * c.rms_m.min():.1f}-{1e3 * c.rms_m.max():.1f}; refine.json, "
            "check)",
            FoldoptWarning,
            stacklevel=2,
        )
