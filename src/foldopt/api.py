"""File-level jobs behind the CLI: read inputs, run a pipeline stage, write outputs."""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from . import plots
from .errors import FoldoptWarning, ProblemError
from .plan import Plan
from .problem import load_problem
from .refine.settings import SENSITIVITIES, RefineSettings
from .simulate import Simulation, simulate
from .trajectory import read_trajectory, write_trajectory
from .util import atomic_write_text, staged_output, write_json, write_npz

if TYPE_CHECKING:
    from .identify import LambdaFit


def write_simulation(sim: Simulation, out: Path, title: str, target=None) -> None:
    """``cloth.npz`` and ``side_view.png`` of a simulation (motion, then fold) into ``out``."""
    t, cloth, hands = sim.timeline()
    write_npz(out / "cloth.npz", t=t, cloth=cloth, hands=hands, stop_index=sim.stop_index)
    plots.side_view(
        t,
        cloth,
        hands,
        out / "side_view.png",
        stop_index=sim.stop_index,
        title=title,
        target=target,
    )


def simulate_to_folder(problem_path, trajectory_path, out: Path, fold: bool = True) -> Simulation:
    """``foldopt simulate``: the model's cloth for a trajectory file, into ``out``."""
    problem = load_problem(problem_path)
    traj = read_trajectory(trajectory_path)
    sim = simulate(problem, traj, where=str(trajectory_path), fold=fold)
    with staged_output(out) as stage:
        write_simulation(sim, stage, title=f"{problem.name}, {Path(trajectory_path).name}")
    return sim


def write_plan(plan: Plan, out: Path, problem_ref: str | None = None) -> dict:
    """``trajectory.csv``, ``plan.json``, ``cloth.npz`` and the figures of a plan into ``out``.

    ``problem_ref`` is the problem file as ``plan.json`` records it (default: as the plan
    names it); :func:`solve_to_folder` records it relative to the output folder.
    """
    write_trajectory(plan.trajectory, out / "trajectory.csv")
    summary = {"problem": problem_ref or plan.source, **plan.summary()}
    write_json(out / "plan.json", summary)
    t, cloth, hands = plan.simulation.timeline()
    stop = plan.simulation.stop_index
    write_npz(out / "cloth.npz", t=t, cloth=cloth, hands=hands, stop_index=stop, target=plan.target)
    plots.profile(plan.target, plan.error.achieved, out / "profile.png", plan.error.rms_m)
    plots.joints(plan.trajectory.t, plan.trajectory.q, out / "joints.png", plan.limits.limits)
    plots.side_view(
        t,
        cloth,
        hands,
        out / "snapshots.png",
        stop_index=stop,
        title=f"{plan.name}, {plan.method}",
        target=plan.target,
    )
    return summary


#: The copy of its problem file a plan folder keeps (used when the original cannot be read).
PROBLEM_COPY = "problem.toml"


def keep_problem(stage: Path, problem_path) -> None:
    """A copy of the problem file's text in the folder being written (:data:`PROBLEM_COPY`)."""
    atomic_write_text(stage / PROBLEM_COPY, Path(problem_path).read_text())


def problem_reference(problem_path, out: Path) -> str:
    """The problem file as seen from the output folder ``out`` (what ``plan.json`` records)."""
    return os.path.relpath(Path(problem_path).resolve(), Path(out).resolve())


def solve_to_folder(problem_path, out: Path, method: str | None = None) -> Plan:
    """``foldopt solve``: plan a problem file and write the plan into ``out``."""
    from .planners import solve

    problem = load_problem(problem_path)
    plan = solve(problem, method)
    with staged_output(out) as stage:
        write_plan(plan, stage, problem_reference(problem_path, out))
        keep_problem(stage, problem_path)
    return plan


def plan_folder(plan_dir) -> Path:
    """``plan_dir`` as a path.

    Raises:
        ProblemError: No such folder.
    """
    plan_dir = Path(plan_dir)
    if not plan_dir.is_dir():
        raise ProblemError(f"{plan_dir}: no such plan folder")
    return plan_dir


def plan_problem_path(plan_dir: Path) -> Path:
    """The problem file a plan folder's ``plan.json`` names (relative to the folder); where
    that file cannot be read (a folder copied or moved), the folder's own copy
    (:data:`PROBLEM_COPY`), with a warning saying so.

    Raises:
        ProblemError: The folder does not exist, or has no readable ``plan.json`` naming it.
    """
    plan_dir = plan_folder(plan_dir)
    try:
        recorded = json.loads((plan_dir / "plan.json").read_text())["problem"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ProblemError(f"{plan_dir}: no plan.json naming the problem; pass --problem") from None
    named = plan_dir / recorded  # an absolute recorded path stays as it is
    copy = plan_dir / PROBLEM_COPY
    if not named.is_file() and copy.is_file():
        warnings.warn(
            f"{plan_dir}: {recorded} cannot be read; using the folder's copy, {PROBLEM_COPY}",
            FoldoptWarning,
            stacklevel=2,
        )
        return copy
    return named


def verify_folder(
    plan_dir: Path,
    problem_path=None,
    export_markers: Path | None = None,
    progress: bool = False,
    ensemble: int = 0,
    runner=None,
):
    """``foldopt verify``: a plan folder's trajectory in physics; ``verify.json``, ``verify.png``.

    The problem is ``problem_path``, or the one ``plan.json`` names. With ``export_markers`` the
    physics run is also written in ``fit-lambda``'s marker format (every joint). With
    ``ensemble`` = N > 0, N perturbed copies run too (:func:`foldopt.execution.run_ensemble`,
    on the :class:`~foldopt.execution.Runner` ``runner``) and ``verify.json`` gets their
    ``ensemble`` section.
    """
    from .identify import write_markers
    from .verify import verify

    plan_dir = plan_folder(plan_dir)
    traj_path = plan_dir / "trajectory.csv"
    if problem_path is None:
        problem_path = plan_problem_path(plan_dir)
    problem = load_problem(problem_path)
    traj = read_trajectory(traj_path)
    result = verify(problem, traj, progress=progress)
    summary = {"problem": str(problem_path), "trajectory": str(traj_path), **result.summary()}
    if ensemble:  # the fold figures as median and range over perturbed copies
        from .execution import run_ensemble

        ens = run_ensemble(problem, traj, ensemble, runner=runner, progress=progress)
        summary["ensemble"] = ens.summary()
    with staged_output(plan_dir, replace=False) as stage:
        write_json(stage / "verify.json", summary)
        plots.verification(result, stage / "verify.png")
        write_npz(
            stage / "verify.npz",
            t=result.physics.t,
            physics=result.physics.cloth,
            hands=result.physics.hands,
            stop_index=result.model.stop_index,
        )
        if export_markers is not None:  # inside the block: if it fails, nothing is written
            write_markers(Path(export_markers), result.physics.t, result.physics.cloth)
    return result


def fit_lambda_to_folder(
    data_path, problem_path, out: Path, window: tuple[float, float] | None = None, fit_sag=False
) -> LambdaFit:
    """``foldopt fit-lambda``: fit lambda to a marker CSV; ``lambda.json``, ``lambda_fit.png``.

    Both files go into ``out`` only if everything succeeds (staged). ``lambda.json`` is
    :meth:`~foldopt.identify.LambdaFit.as_dict` with the ``data`` and ``problem`` paths.

    Raises:
        ProblemError: The problem file is bad.
        DataError: The marker file is bad or cannot identify lambda.
    """
    from .identify import fit_lambda, read_markers

    problem = load_problem(problem_path)
    data = read_markers(data_path, problem.cloth.rows, problem.cloth.cols)
    fit = fit_lambda(problem, data, window=window, fit_sag=fit_sag)
    summary = {"data": str(data_path), "problem": str(problem_path), **fit.as_dict()}
    with staged_output(Path(out)) as stage:
        write_json(stage / "lambda.json", summary)
        plots.lambda_fit(fit, data, problem, stage / "lambda_fit.png")
    return fit


def fit_physics_to_folder(
    data_paths,
    problem_path,
    out: Path,
    fit=None,
    budget: int | None = None,
    runner=None,
    progress: bool = False,
):
    """``foldopt fit-physics``: calibrate ``[physics]`` on marker CSVs.

    Writes ``physics.json`` (:meth:`~foldopt.identify.PhysicsFit.as_dict` with the data and
    problem paths) and ``physics_fit.png`` into ``out``, only if everything succeeds (staged).

    Raises:
        ProblemError: The problem file is bad.
        DataError: A marker file is bad or cannot calibrate anything.
        SolverError: A bad ``fit`` or ``budget``.
    """
    from .identify import fit_physics, prepare_trial, read_markers

    problem = load_problem(problem_path)
    paths = [data_paths] if isinstance(data_paths, (str, Path)) else list(data_paths)
    c = problem.cloth
    trials = [prepare_trial(read_markers(p, c.rows, c.cols), c.link_m) for p in paths]
    result = fit_physics(
        problem,
        trials,
        fit=fit,
        budget=budget,
        runner=runner,
        progress=progress,
    )
    summary = {"data": [str(p) for p in paths], "problem": str(problem_path), **result.as_dict()}
    with staged_output(Path(out)) as stage:
        write_json(stage / "physics.json", summary)
        plots.physics_fit(result, trials, stage / "physics_fit.png")
    return result


def refine_to_folder(
    plan_dir: Path,
    iterations: int = RefineSettings.iterations,
    tol_m: float = RefineSettings.tol_m,
    markers: Path | None = None,
    law: str = RefineSettings.law,
    gain: float = RefineSettings.gain,
    problem_path=None,
    executor=None,
    progress: bool = False,
    surrogate=None,
    check: int | None = None,
    ensemble: int | None = None,
    sensitivity: str | None = None,
):
    """``foldopt refine``: refine a plan folder against the physics, or one step from a trial.

    Without ``markers`` the executor (default: the physics with the problem's ``[physics]``)
    runs up to ``iterations`` executions and the folder gets the best plan. With ``markers``
    (a recorded execution of the folder's current plan) the trial is added to the history kept
    in ``refine.json`` and the folder gets the next plan to execute. The folder is replaced
    whole, only when the command succeeds. The ``surrogate`` law's cheaper physics is
    ``surrogate`` (default: :func:`~foldopt.refine.surrogate.surrogate_cloth` on a local
    cluster, one worker per CPU). With a physics executor, the refined plan is then re-run
    ``check`` times from perturbed settled states (:mod:`foldopt.refine.check`; default
    ``CHECK_RUNS``, 0: not). The defaults are those of :class:`~foldopt.refine.RefineSettings`;
    the gain's floor ``min_gain`` is its default, or ``gain`` if that is smaller. Each
    execution on the default physics is an ensemble of ``ensemble`` members (default
    :data:`~foldopt.refine.settings.ENSEMBLE`; 1 with ``markers`` or a given executor) from
    perturbed settled states, and the loop measures, and chooses its best by, their mean.
    ``sensitivity`` (the ``surrogate`` law's, one of
    :data:`~foldopt.refine.settings.SENSITIVITIES`): ``"surrogate"``, the cheaper cloth
    (default); ``"physics"``, finite differences of the executions' own physics, as their
    ensemble from their perturbed starts (:func:`~foldopt.refine.surrogate.physics_surrogate`);
    ignored with a given ``surrogate``. With ``markers`` and a history, the history's
    (recorded in ``refine.json``); another one given is an error.

    Raises:
        ProblemError: No such folder, no plan in it, or a problem without a target.
        DataError: A trial that does not match the plan, or a malformed history.
        SolverError: Bad settings (a ``check`` of 1), or no plan within the limits.
    """
    from .plan import read_plan
    from .refine import CHECK_RUNS, check_runs, refine_and_check, refine_from_trial

    plan_dir, problem_path, problem = _refine_problem(plan_dir, problem_path)
    settings = RefineSettings.with_gain(gain, law=law, iterations=iterations, tol_m=tol_m)
    plan, pending = read_plan(problem, plan_dir), None
    check = CHECK_RUNS if check is None else check
    if check and markers is None:
        check_runs(check)
    members = _members(executor, markers, ensemble)
    history = plan_dir if markers is not None else None
    source = _sensitivity(sensitivity, settings.law, surrogate, history)
    default_physics = executor is None and markers is None
    with _refine_runner(default_physics or source is not None) as opened:
        if default_physics:
            from .execution import PhysicsExecutor

            executor = PhysicsExecutor(ensemble=members, runner=opened)
        if source is not None:
            from .refine.surrogate import default_surrogate, physics_surrogate

            surrogate = (
                physics_surrogate(executor, opened, progress)
                if source == "physics"
                else default_surrogate(problem, opened, progress)
            )
        if markers is None:
            result, out_plan = refine_and_check(
                problem, plan, executor, settings, surrogate, check, opened, progress, plan_dir
            )
        else:
            result, out_plan, pending = refine_from_trial(
                problem, plan, plan_dir, Path(markers), settings, surrogate
            )
        if source is not None:
            result = replace(result, settings={**result.settings, "sensitivity": source})
    _write_refined(plan_dir, problem, problem_path, out_plan, result, pending)
    return result


def _refine_problem(plan_dir, problem_path):
    """The plan folder, the problem file (default: the one its ``plan.json`` names) and the
    problem of a refine.

    Raises:
        ProblemError: No such folder, or a problem without a target.
    """
    plan_dir = plan_folder(plan_dir)
    problem_path = problem_path or plan_problem_path(plan_dir)
    problem = load_problem(problem_path)
    if problem.target is None:
        raise ProblemError(f"{problem_path}: refine needs a [target] profile")
    return plan_dir, problem_path, problem


def _write_refined(plan_dir: Path, problem, problem_path, out_plan: Plan, result, pending) -> None:
    """The refined folder, replaced whole: the plan ``out_plan``, every execution's trajectory
    in ``refine/``, ``refine.json`` (the refinement, and the ``pending`` update) and
    ``refine.png``."""
    from .refine import trajectory_file

    summary = result.summary()
    summary["next"] = pending
    with staged_output(plan_dir) as stage:
        write_plan(
            with_fold_of(problem, out_plan), stage, problem_reference(problem_path, plan_dir)
        )
        (stage / "refine").mkdir()
        for it in result.iterations:
            write_trajectory(it.plan.trajectory, stage / trajectory_file(it.index))
        write_json(stage / "refine.json", summary)
        plots.refinement(result, stage / "refine.png")
        keep_problem(stage, problem_path)


def _sensitivity(sensitivity: str | None, law: str, surrogate, history: Path | None) -> str | None:
    """Where the ``surrogate`` law's sensitivity comes from, checked (None: another law, or a
    given surrogate): ``sensitivity``, or the one the markers workflow's ``history`` folder
    recorded, else the default; the law is the history's where it has one.

    Raises:
        SolverError: Not one of :data:`~foldopt.refine.settings.SENSITIVITIES`, or another than
            the history's.
    """
    from .errors import SolverError
    from .refine.trial import history_sources

    if history is not None:
        recorded_law, sensitivity = history_sources(history, sensitivity)
        law = recorded_law or law
    sensitivity = SENSITIVITIES[0] if sensitivity is None else sensitivity

    if sensitivity not in SENSITIVITIES:
        raise SolverError(
            f"refine: --sensitivity must be one of {', '.join(SENSITIVITIES)}, got {sensitivity!r}"
        )
    return sensitivity if law == "surrogate" and surrogate is None else None


@contextlib.contextmanager
def _refine_runner(needed: bool):
    """One opened :class:`~foldopt.execution.Runner` (a local cluster, one worker per CPU,
    started once) for the length of a refine's default physics and surrogate; None if
    neither is the default."""
    if not needed:
        yield None
        return
    from .execution import Runner

    with Runner().open() as opened:
        yield opened


def _members(executor, markers, ensemble: int | None) -> int:
    """The members of each execution on the default physics: ``ensemble``, default
    :data:`~foldopt.refine.settings.ENSEMBLE` (1 for a recorded trial or a given executor, whose
    ensemble is its own).

    Raises:
        SolverError: Not an integer >= 1, or an ensemble with a recorded trial (one trial is
            one execution) or with a given executor.
    """
    from .errors import SolverError
    from .refine.settings import ENSEMBLE
    from .util import is_count

    own = markers is not None or executor is not None
    if ensemble is None:
        ensemble = 1 if own else ENSEMBLE
    if not is_count(ensemble, 1):
        raise SolverError(f"refine: --ensemble must be an integer >= 1, got {ensemble!r}")
    if ensemble > 1 and own:
        raise SolverError("refine: an ensemble runs on the physics, not on a recorded trial")
    return ensemble


def with_fold_of(problem, plan: Plan) -> Plan:
    """``plan`` with the model's fold phase (for its outputs)."""
    from .plan import with_fold

    return with_fold(problem, plan)


def fold_to_folder(
    problem_path,
    out: Path,
    budget: int | None = None,
    runner=None,
    resume: bool = False,
    progress: bool = True,
    start=None,
):
    """``foldopt fold``: search for a graspable fold with the physics in the loop.

    Every evaluation is appended to ``out/evaluations.jsonl`` as it finishes (``resume``
    continues from it; without ``resume`` an earlier one is set aside as
    ``evaluations-<its time>.jsonl.old``). At the end the folder is replaced whole by
    ``trajectory.csv``, ``plan.json`` (method ``fold``), ``fold.json``
    (:mod:`foldopt.foldsearch.report`), ``fold.png``, ``search.png``, ``robustness.png`` and the
    evaluation records; a search that fails leaves the folder as it was, with the records of
    its evaluations (to resume from). The runs go where the
    :class:`~foldopt.execution.Runner` ``runner`` says (default a local cluster of one process
    per CPU, started once for the whole search); the search runs on ``[search] grid`` (and
    ``timestep``), confirmation and trials
    on the problem's ``[physics]`` cloth. ``start``: an earlier fold's folder (or its
    ``fold.json``), whose best motion is the search's start point and first candidate (instead of
    ``[search] start``).

    Returns:
        The :class:`~foldopt.foldsearch.search.SearchOutcome`.

    Raises:
        ProblemError: The problem asks for no capture or is malformed.
        DataError: A history of another search (with ``resume``).
        PhysicsError: Every confirmation run failed.
    """
    import time

    from .errors import PhysicsError
    from .execution import Runner
    from .foldsearch import family_of, fold_search_on, goal_of, start_point
    from .foldsearch.capture import capture_of_execution
    from .foldsearch.report import fold_summary, found_motion, plan_record
    from .foldsearch.search import require_capture

    started = time.perf_counter()
    if (Path(out) / "trials").is_dir():
        raise ProblemError(
            f"{out}: holds recorded trials (trials/, from foldopt refine --markers) that a new "
            "search would replace; write it to another folder, or move them"
        )
    problem = load_problem(problem_path)
    require_capture(problem)
    x0 = start_point(problem, family_of(problem), start)  # checked before anything is touched
    out = Path(out)
    history = _fold_history(out, resume)
    outcome, traj, shown = fold_search_on(
        problem, Runner() if runner is None else runner, history, budget, x0, progress
    )
    if outcome.best is None:
        raise PhysicsError(
            f"{problem_path}: no candidate of the search could be confirmed on the "
            f"problem's cloth ({outcome.stop_reason}); see {history.path}"
        )
    shown_capture = capture_of_execution(shown, goal_of(problem))
    model, limits = found_motion(problem, traj, str(problem_path))
    summary = fold_summary(outcome, problem, model, time.perf_counter() - started)
    record = {
        "problem": problem_reference(problem_path, out),
        **plan_record(outcome, problem, traj, limits),
    }
    _write_fold(out, problem, outcome, traj, record, summary, shown, shown_capture)
    return outcome


def learn_fold_folder(folder, markers, runner=None, settings=None, progress: bool = True):
    """``foldopt refine FOLD_OUT/ --markers TRIAL.csv``: :func:`foldopt.learn_folder.
    learn_fold_folder` (one update of the learning loop on a fold folder)."""
    from .learn_folder import learn_fold_folder as learn

    return learn(folder, markers, runner, settings, progress)


def _fold_history(out: Path, resume: bool):
    """``out/evaluations.jsonl``, the fold search's history (the folder made if need be);
    without ``resume`` an earlier one is set aside as ``evaluations-<its time>.jsonl.old``."""
    import time

    from .foldsearch import History

    out.mkdir(parents=True, exist_ok=True)
    path = out / "evaluations.jsonl"
    if not resume and path.exists():
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(path.stat().st_mtime))
        os.replace(path, out / f"evaluations-{stamp}.jsonl.old")
    return History.load(path)


def _write_fold(out: Path, problem, outcome, traj, record, summary, shown, shown_capture) -> None:
    """A fold folder's files. The folder is replaced whole (no file of an earlier search left
    beside the new ones), the search's records carried over."""
    import shutil

    with staged_output(out) as stage:
        for kept in out.glob("evaluations*.jsonl*"):
            shutil.copy2(kept, stage / kept.name)
        write_trajectory(traj, stage / "trajectory.csv")
        write_json(stage / "plan.json", record)
        write_json(stage / "fold.json", summary)
        plots.fold_views(shown, shown_capture, stage / "fold.png", title=f"{problem.name}, physics")
        plots.fold_search(outcome, stage / "search.png")
        plots.fold_robustness(outcome, stage / "robustness.png")
        keep_problem(stage, problem.source)


#: What each export format holds (for the command's summary line).
EXPORT_TEXT = {
    "ros2": "a control_msgs/action/FollowJointTrajectory goal",
    "bag": "a rosbag2 with one trajectory_msgs/msg/JointTrajectory",
    "csv": "positions, velocities and accelerations per sample",
}


def export_folder(plan_dir, fmt: str, out: Path) -> Path:
    """``foldopt export``: a plan folder's ``trajectory.csv`` for a robot's controller
    (:func:`foldopt.export.export_trajectory`)."""
    from .export import export_trajectory

    plan_dir = plan_folder(plan_dir)
    return export_trajectory(read_trajectory(plan_dir / "trajectory.csv"), fmt, out)
