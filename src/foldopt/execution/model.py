"""The model as an executor: a cheap stand-in for a reality that differs from the plan's model."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING

from ..errors import ProblemError
from .executor import Execution, Executor

if TYPE_CHECKING:
    from ..problem import Problem
    from ..trajectory import Trajectory

__all__ = ["MODEL_PARAMETERS", "ModelExecutor"]

#: ClothModel parameters a :class:`ModelExecutor` may change (``lam`` is ``lam_s_per_m``).
MODEL_PARAMETERS = ("lam_s_per_m", "sag", "blend", "gravity", "eps_m")


class ModelExecutor(Executor):
    """Trajectories carried out by the algebraic model (Eq. 1-6 and the fold phase), with some
    of its parameters changed: a cheap stand-in for reality.

    Args:
        overrides: ClothModel parameters (:data:`MODEL_PARAMETERS`; ``lam`` for
            ``lam_s_per_m``), e.g. ``{"lam": 1.2, "sag": 0.1}``; the grid stays the problem's.

    Raises:
        ProblemError: An unknown parameter.
    """

    def __init__(self, overrides: Mapping | None = None) -> None:
        ov = dict(overrides or {})
        if "lam" in ov:
            ov["lam_s_per_m"] = ov.pop("lam")
        unknown = sorted(set(ov) - set(MODEL_PARAMETERS))
        if unknown:
            raise ProblemError(
                f"ModelExecutor: unknown model parameter(s) {', '.join(unknown)} "
                f"(one of lam, {', '.join(MODEL_PARAMETERS)})"
            )
        self.overrides = ov
        self._last: tuple | None = None  # (problem, its changed copy): built functions reused

    def problem_for(self, problem: Problem) -> Problem:
        """The problem with this executor's cloth model (the same object for the same problem,
        so repeated executions reuse the model's built functions)."""
        if self._last is not None and self._last[0] is problem:
            return self._last[1]
        try:
            cloth = replace(problem.cloth, **self.overrides)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"ModelExecutor: {exc}") from None
        changed = replace(problem, cloth=cloth, cache={})
        self._last = (problem, changed)
        return changed

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """The changed model over the motion and the fold phase (``[fold] horizon``)."""
        from ..simulate import simulate

        start = time.perf_counter()
        sim = simulate(self.problem_for(problem), trajectory, warn_limits=False)
        return Execution(
            t=sim.t,
            cloth=sim.cloth,
            hands=sim.hands,
            stop_index=sim.stop_index,
            source="model",
            engine="model",
            wall_time_s=time.perf_counter() - start,
        )
