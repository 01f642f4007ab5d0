"""How reproducible the refined plan's figure is: its plan re-run from perturbed starts.

The loop returns the best of its executions, and an execution's stop profile can be chaotic:
re-run from a settled state moved by 1e-6 m (a thousandth of a millimetre,
:data:`foldopt.ensemble.DEFAULT_PERTURB_M`), the same trajectory gives a profile that differs
by 1-3 mm RMS on ``paper_fold`` and by 6-45 mm on ``hook`` (README, "Refinement"). The best
of ten such draws is then an optimistic figure. :func:`check_plan` runs the refined plan
``runs`` times more (member k perturbed with seed ``1 + k``, the loop's executions being
unperturbed), measures each as the loop does (hand 1's column at the stop, RMS), and gives the
spread of the profiles about their mean: what a user can expect of the plan, next to the one
figure it was selected by.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ensemble import DEFAULT_PERTURB_M, spread
from ..errors import FoldoptError, SolverError
from ..executor import PhysicsExecutor
from ..plan import Plan
from ..problem import Problem
from .law import measure

#: Re-runs of the refined plan by default (``foldopt refine --check``).
CHECK_RUNS = 4


@dataclass(frozen=True)
class Check:
    """The refined plan re-run ``len(rms_m)`` times from perturbed settled states.

    Attributes:
        rms_m: Hand 1's profile error at the stop of each re-run (m RMS), against the target.
        spread_m: Each re-run's profile (hand 1) from the re-runs' mean profile (m RMS): the
            chaos of the stop, independent of the target.
        perturb_m: RMS perturbation (m) of each re-run's settled state.
        error: A failed re-run's message (then the arrays are empty).
    """

    rms_m: np.ndarray
    spread_m: np.ndarray
    perturb_m: float
    error: str | None = None

    @property
    def runs(self) -> int:
        return int(self.rms_m.size)

    def as_dict(self) -> dict:
        """The ``check`` section of ``refine.json``."""
        return {
            "runs": self.runs,
            "perturb_m": self.perturb_m,
            "seeds": [1 + k for k in range(self.runs)],
            "physics_profile_rms_m": spread(self.rms_m),
            "spread_rms_m": spread(self.spread_m),
            "each_rms_m": self.rms_m,
            "error": self.error,
        }

    def line(self) -> str:
        """One line for the command line."""
        if self.error is not None:
            return f"check: a re-run failed ({self.error})"
        r, s = spread(self.rms_m), spread(self.spread_m)
        return (
            f"check: the refined plan re-run {self.runs} times (settled state perturbed "
            f"{self.perturb_m:g} m): {1e3 * r['median']:.1f} mm RMS [{1e3 * r['min']:.1f}, "
            f"{1e3 * r['max']:.1f}]; the re-runs differ from their mean by "
            f"{1e3 * s['median']:.1f} mm RMS (median)"
        )


def check_runs(runs) -> None:
    """Raise a one-line :class:`SolverError` unless ``runs`` is an integer >= 2 (one re-run has
    no spread)."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 2:
        raise SolverError(f"refine: the check needs at least 2 re-runs, got {runs!r}")


def check_plan(
    problem: Problem,
    plan: Plan,
    executor: PhysicsExecutor,
    runs: int = CHECK_RUNS,
    perturb_m: float = DEFAULT_PERTURB_M,
    client=None,
) -> Check:
    """Run ``plan`` ``runs`` times on ``executor``'s physics from perturbed settled states.

    The stop profile only (no fold phase); on ``client`` if given, else where ``executor``
    runs. A failed re-run is recorded in the :class:`Check`, not raised: the refined plan
    stands, its check says what went wrong.

    Raises:
        SolverError: ``runs`` < 2 (one re-run has no spread).
    """
    check_runs(runs)
    where = {"client": client} if client is not None else dict(executor.where)
    repeat = PhysicsExecutor(
        executor.overrides,
        engine=executor.engine,
        ensemble=runs,
        perturb_m=perturb_m,
        seed=1,
        horizon_s=0.0,
        **where,
    )
    try:
        executed = repeat.execute(problem, plan.trajectory)
    except FoldoptError as exc:
        return Check(np.zeros(0), np.zeros(0), perturb_m, str(exc))
    members = executed.members or (executed,)
    hand1 = [measure(problem, m, problem.target).hand1 for m in members]
    profiles = np.stack([h.achieved for h in hand1])
    mean = profiles.mean(axis=0)
    spread_m = np.sqrt(np.mean(np.sum((profiles - mean) ** 2, axis=-1), axis=-1))
    return Check(np.array([h.rms_m for h in hand1]), spread_m, perturb_m)
