"""Planners: each turns a :class:`~foldopt.problem.Problem` into a :class:`~foldopt.plan.Plan`.

``paper`` is the paper's algebraic inverse (Section IV-E); ``optimize`` a CasADi/IPOPT NLP
retimed with toppra. :func:`solve` picks the one the problem's ``[solver] method`` names.
"""

from __future__ import annotations

from ..plan import Plan
from ..problem import Problem
from .optimize import plan_optimize
from .paper import plan_paper

PLANNERS = {"paper": plan_paper, "optimize": plan_optimize}


def solve(problem: Problem, method: str | None = None) -> Plan:
    """Plan ``problem`` with ``method`` (default: the problem's ``[solver] method``)."""
    method = method or problem.solver["method"]
    if method not in PLANNERS:
        raise ValueError(f"unknown method {method!r}: one of {', '.join(PLANNERS)}")
    return PLANNERS[method](problem)


__all__ = ["PLANNERS", "plan_optimize", "plan_paper", "solve"]
