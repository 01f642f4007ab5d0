"""The markers workflow of :mod:`foldopt.refine`: one offline update from a recorded trial.

A plan folder's current plan was executed on the real cloth and recorded
(:func:`foldopt.identify.read_markers` format); the trial is added to the history the folder
keeps in ``refine.json`` (:func:`~foldopt.refine.history.restore_loop`), and the loop makes one
update: the next plan to execute, or the best plan once within the tolerance.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..plan import Plan
from ..problem import Problem
from .history import RefineRecord, as_refined, restore_loop
from .loop import Refinement, start_loop
from .settings import RefineSettings


def history_sources(plan_dir: Path, given: str | None) -> tuple[str | None, str | None]:
    """The law and the sensitivity a markers update goes on with: those its history in
    ``refine.json`` recorded (``law``; ``sensitivity``, from its first update), else None and
    ``given`` (None: the default).

    Raises:
        DataError: A history that cannot be read, or records an unknown sensitivity.
        SolverError: ``given`` is another than the history's.
    """
    from ..errors import DataError, SolverError
    from .settings import SENSITIVITIES

    history_path = Path(plan_dir) / "refine.json"
    if not history_path.exists():
        return None, given
    try:
        state = json.loads(history_path.read_text())
        law, recorded = state.get("law"), state.get("sensitivity")
    except (OSError, ValueError, AttributeError):
        raise DataError(f"{history_path}: not a refine history") from None
    if recorded is not None and recorded not in SENSITIVITIES:
        raise DataError(f"{history_path}: unknown sensitivity {recorded!r}")
    if recorded is None:
        return law, given
    if given is not None and given != recorded:
        raise SolverError(
            f"{history_path}: this history's steps use --sensitivity {recorded}; "
            f"--sensitivity {given} would change it in the middle (start a new plan folder)"
        )
    return law, recorded


def refine_from_trial(
    problem: Problem,
    plan: Plan,
    plan_dir: Path,
    markers: Path,
    settings: RefineSettings,
    surrogate=None,
) -> tuple[Refinement, Plan, dict | None]:
    """The trial ``markers`` (a recorded execution of the folder's plan ``plan``) added to the
    history in ``plan_dir / "refine.json"``, and the next plan to execute (or the best, at the
    tolerance).

    A folder without a history starts one with ``settings`` (law, gain, ``min_gain``); one
    with a history goes on with its own law and gains. ``settings.tol_m`` is the tolerance.

    Returns:
        The refinement, the plan to write and the pending update (the next plan's aim, gain
        and solution; None when the loop ended).

    Raises:
        DataError: A malformed history, a history whose loop ended, or a trial that does not
            match the plan (or misses the hand columns' markers at the stop).
        SolverError: No step could be planned.
    """
    from ..errors import DataError
    from ..execution import RecordedExecutor

    history_path = Path(plan_dir) / "refine.json"
    pending = None
    if history_path.exists():
        try:
            state = json.loads(history_path.read_text())
            nxt = state["next"]
        except (OSError, ValueError, KeyError, TypeError):
            raise DataError(f"{history_path}: not a refine history") from None
        if not isinstance(nxt, dict):
            raise DataError(
                f"{history_path}: no plan waits for a trial (the loop ended: "
                f"{state.get('stop_reason')}); the folder holds the best plan"
            )
        loop = restore_loop(problem, plan, state, plan_dir)
        aim, g = np.asarray(nxt["aim"], float), float(nxt["gain"])
        if nxt["solution"] is not None:
            plan = replace(plan, solution=np.asarray(nxt["solution"], float))
    else:
        loop = start_loop(problem, plan, settings.law, settings.gain, settings.min_gain)
        aim, g = problem.target_profile, 0.0
    loop.surrogate = surrogate
    executed = RecordedExecutor(markers).execute(problem, plan.trajectory)
    columns = executed.cloth[executed.stop_index][:, [0, -1]]
    if not np.isfinite(columns).all():
        raise DataError(f"{markers}: the hand columns have missing markers at the stop")
    loop.add(plan, aim, g, executed)
    reason = loop.stop_reason(len(loop.history) + 1, settings.tol_m)
    best = loop.best
    if reason is None or best is None:  # go on: the next plan to execute
        aim, next_plan, g = loop.propose()
        pending = {"aim": aim, "gain": g, "solution": next_plan.solution}
        record = RefineRecord(len(loop.history), False, loop.law, aim, None)
        out_plan = as_refined(problem, next_plan, record)
    else:
        record = RefineRecord(best.index, True, loop.law, best.aim, best.rms_m)
        out_plan = as_refined(problem, best.plan, record)
    result = loop.result(reason or "next plan written")
    return result, out_plan, pending
