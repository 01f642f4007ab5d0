"""File-level jobs behind the CLI: read inputs, run a pipeline stage, write outputs."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from . import plots
from .errors import ProblemError
from .plan import Plan
from .problem import load_problem
from .simulate import Simulation, simulate
from .trajectory import read_trajectory, write_trajectory
from .util import staged_output, write_json, write_npz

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
    return plan


def plan_problem_path(plan_dir: Path) -> Path:
    """The problem file a plan folder's ``plan.json`` names (relative to the folder).

    Raises:
        ProblemError: The folder does not exist, or has no readable ``plan.json`` naming it.
    """
    plan_dir = Path(plan_dir)
    if not plan_dir.is_dir():
        raise ProblemError(f"{plan_dir}: no such plan folder")
    try:
        recorded = json.loads((plan_dir / "plan.json").read_text())["problem"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ProblemError(f"{plan_dir}: no plan.json naming the problem; pass --problem") from None
    return plan_dir / recorded  # an absolute recorded path stays as it is


def verify_folder(
    plan_dir: Path,
    problem_path=None,
    export_markers: Path | None = None,
    progress: bool = False,
    ensemble: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
):
    """``foldopt verify``: a plan folder's trajectory in physics; ``verify.json``, ``verify.png``.

    The problem is ``problem_path``, or the one ``plan.json`` names. With ``export_markers`` the
    physics run is also written in ``fit-lambda``'s marker format (every joint). With
    ``ensemble`` = N > 0, N perturbed copies run too (:func:`foldopt.ensemble.run_ensemble`, on
    ``workers`` local processes or the Dask ``scheduler``) and ``verify.json`` gets their
    ``ensemble`` section.
    """
    from .identify import write_markers
    from .verify import plot_verification, verify

    plan_dir = Path(plan_dir)
    if not plan_dir.is_dir():
        raise ProblemError(f"{plan_dir}: no such plan folder")
    traj_path = plan_dir / "trajectory.csv"
    if problem_path is None:
        problem_path = plan_problem_path(plan_dir)
    problem = load_problem(problem_path)
    traj = read_trajectory(traj_path)
    result = verify(problem, traj, progress=progress)
    summary = {"problem": str(problem_path), "trajectory": str(traj_path), **result.summary()}
    if ensemble:  # issue #15.3: the fold figures as median and range over perturbed copies
        from .ensemble import run_ensemble

        ens = run_ensemble(
            problem, traj, ensemble, workers=workers, scheduler=scheduler, progress=progress
        )
        summary["ensemble"] = ens.summary()
    with staged_output(plan_dir, replace=False) as stage:
        write_json(stage / "verify.json", summary)
        plot_verification(result, stage / "verify.png")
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
