"""Planners: each turns a :class:`~foldopt.problem.Problem` into a :class:`~foldopt.plan.Plan`.

``paper`` is the paper's algebraic inverse (Section IV-E); ``optimize`` a CasADi/IPOPT NLP
retimed with toppra. :func:`solve` picks the one the problem's ``[solver] method`` names.
"""

from __future__ import annotations

from ..errors import ProblemError
from ..plan import Plan, with_fold
from ..problem import Problem
from .nlp import clear_cache
from .optimize import OptimizeRecord, plan_optimize
from .paper import PaperRecord, plan_paper

PLANNERS = {"paper": plan_paper, "optimize": plan_optimize}


def solve(problem: Problem, method: str | None = None, fold: bool = True) -> Plan:
    """Plan ``problem`` with ``method`` (default: the problem's ``[solver] method``).

    Args:
        problem: The problem.
        method: ``"optimize"`` or ``"paper"``.
        fold: Also compute the model's fold phase after the stop (``plan.fold``; about 0.3 s
            on a 20 x 20 cloth); ``with_fold(problem, plan)`` adds it later.

    Raises:
        ProblemError: An unknown method.
    """
    method = method or problem.solver.method
    if method not in PLANNERS:
        raise ProblemError(f"unknown method {method!r}: one of {', '.join(PLANNERS)}")
    plan = PLANNERS[method](problem)
    return with_fold(problem, plan) if fold else plan


__all__ = [
    "PLANNERS",
    "OptimizeRecord",
    "PaperRecord",
    "clear_cache",
    "plan_optimize",
    "plan_paper",
    "solve",
    "with_fold",
]
