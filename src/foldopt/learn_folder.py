"""The learning loop on a fold folder: ``foldopt refine FOLD_OUT/ --markers TRIAL.csv``.

Reads the folder (its problem, ``fold.json``, the motion it holds now and its trials so far),
makes one update (:func:`foldopt.learn.refine_fold`) and writes the folder again whole, only
when the update succeeds. :func:`learn_fold_folder` is also :func:`foldopt.api.learn_fold_folder`.
"""

from __future__ import annotations

import json
from pathlib import Path

from . import plots
from .errors import ProblemError
from .problem import load_problem
from .trajectory import read_trajectory, write_trajectory
from .util import staged_output, write_json

__all__ = ["learn_fold_folder"]


def _fold_folder_state(folder: Path):
    """A fold folder's problem, ``fold.json`` and :class:`~foldopt.learn.FoldState` (the
    motion it holds now and its trials so far), each checked.

    Raises:
        ProblemError: Not a fold folder.
        DataError: A malformed ``fold.json`` or trial entry (naming it), a trial file missing,
            or a ``trajectory.csv`` that is not the motion ``fold.json`` names.
    """
    import numpy as np

    from .errors import DataError
    from .foldsearch import family_of
    from .foldsearch.start import current_params
    from .learn import FoldState, motion_params

    summary_path = folder / "fold.json"
    if not summary_path.exists():
        raise ProblemError(f"{folder}: not a fold folder (no fold.json; from foldopt fold)")
    from .api import PROBLEM_COPY

    problem = load_problem(folder / PROBLEM_COPY)
    family = family_of(problem)
    try:
        summary = json.loads(summary_path.read_text())
        params = motion_params(current_params(summary), family.parameters)
        entries = list(summary.get("trials", []))
    except (OSError, ValueError, KeyError, TypeError, DataError):
        raise DataError(f"{summary_path}: not a fold summary with the best motion") from None
    earlier = []
    for n, e in enumerate(entries, 1):
        try:
            motion_params(e["motion"], family.parameters)
            float(e["closest_m"]), bool(e["graspable"]), dict(e["update"])
            earlier.append(folder / "trials" / str(e["markers"]))
        except (KeyError, TypeError, ValueError, DataError) as exc:
            raise DataError(f"{summary_path}: trial {n}: a malformed entry ({exc!r})") from None
        if not earlier[-1].exists():
            raise DataError(f"{summary_path}: trial {n}: {earlier[-1].name} is not in trials/")
    trajectory = read_trajectory(folder / "trajectory.csv")
    held = family.trajectory(params).with_grasp(problem.robot)
    if held.q.shape != trajectory.q.shape or np.abs(held.q - trajectory.q).max() > 1e-6:
        raise DataError(
            f"{folder / 'trajectory.csv'}: not the motion {summary_path} names (learning.params "
            "or best.params); the folder was changed by hand"
        )
    return problem, summary, FoldState(trajectory, params, tuple(entries), tuple(earlier))


def learn_fold_folder(folder, markers, runner=None, settings=None, progress: bool = True):
    """``foldopt refine FOLD_OUT/ --markers TRIAL.csv``: one update of the learning loop
    (:func:`foldopt.learn.refine_fold`) on a folder written by ``foldopt fold``.

    The folder's current motion (``trajectory.csv``; its parameters ``fold.json``'s
    ``learning.params``, else ``best.params``) was executed and recorded in ``markers``. The
    trial is copied into ``trials/`` beside the earlier ones, the physics calibrated on all of
    them, the search run again, and the folder rewritten whole (only when the update succeeds):
    ``fold.json`` gains the trial's entry in ``trials`` and the state in ``learning`` (the
    motion now in the folder, the calibration, the perturbation set and both expected
    successes); ``trajectory.csv`` and ``plan.json`` hold the next motion; ``learn.png`` shows
    the trials and the updates.

    Returns:
        The :class:`~foldopt.learn.FoldUpdate`.

    Raises:
        ProblemError: Not a fold folder.
        DataError: A malformed ``fold.json``, or a trial of another motion or without its fold
            phase (naming the file).
    """
    import shutil

    from .api import plan_folder
    from .foldsearch import family_of
    from .foldsearch.report import found_motion, plan_record
    from .learn import refine_fold

    folder = plan_folder(folder)
    problem, summary, state = _fold_folder_state(folder)
    entries = list(state.trials)
    update = refine_fold(problem, state, Path(markers), runner, settings, progress)
    name = f"trial-{len(entries) + 1:03d}.csv"
    update.entry["markers"] = name
    summary["trials"] = [*entries, update.entry]
    cal = update.problem
    summary["learning"] = {
        "params": family_of(problem).named(update.params),
        "kept": update.kept,
        "physics": update.entry["physics"],
        "perturb": update.entry["update"]["perturb"],
        "engine": {"name": cal.physics.engine, "precision": cal.physics.precision},
        "current_success": update.current,
        "best_success": update.best,
    }
    with staged_output(folder) as stage:
        for item in folder.iterdir():
            target = stage / item.name
            if item.is_dir():
                shutil.copytree(item, target)
            else:
                shutil.copy2(item, target)
        (stage / "trials").mkdir(exist_ok=True)
        shutil.copy2(markers, stage / "trials" / name)
        if not update.kept:
            _, limits = found_motion(problem, update.trajectory, str(folder))
            record = json.loads((folder / "plan.json").read_text())
            record.update(plan_record(update.outcome, cal, update.trajectory, limits))
            write_trajectory(update.trajectory, stage / "trajectory.csv")
            write_json(stage / "plan.json", record)
        write_json(stage / "fold.json", summary)
        plots.learning(summary["trials"], stage / "learn.png", problem.fold.capture_radius_m)
    return update
