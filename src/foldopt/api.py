"""File-level jobs behind the CLI: read inputs, run a pipeline stage, write outputs."""

from __future__ import annotations

from pathlib import Path

from . import plots
from .problem import load_problem
from .simulate import Simulation, simulate
from .trajectory import read_trajectory
from .util import staged_output, write_npz


def write_simulation(sim: Simulation, out: Path, title: str, target=None) -> None:
    """``cloth.npz`` and ``side_view.png`` of a simulation into folder ``out``."""
    write_npz(
        out / "cloth.npz", t=sim.t, cloth=sim.cloth, hands=sim.hands, stop_index=sim.stop_index
    )
    plots.side_view(
        sim.t,
        sim.cloth,
        sim.hands,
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


def write_plan(plan, problem, out: Path) -> dict:
    """``trajectory.csv``, ``plan.json``, ``cloth.npz`` and the figures of a plan into ``out``."""
    from .trajectory import write_trajectory
    from .util import write_json

    write_trajectory(plan.trajectory, out / "trajectory.csv")
    summary = {"problem": str(Path(problem.source).resolve()), **plan.summary()}
    write_json(out / "plan.json", summary)
    sim = plan.with_fold
    write_npz(
        out / "cloth.npz",
        t=sim.t,
        cloth=sim.cloth,
        hands=sim.hands,
        stop_index=sim.stop_index,
        target=plan.target,
    )
    plots.profile(plan.target, plan.error.achieved, out / "profile.png", plan.error.rms_m)
    plots.joints(plan.trajectory.t, plan.trajectory.q, out / "joints.png", problem.robot.limits)
    plots.side_view(
        sim.t,
        sim.cloth,
        sim.hands,
        out / "snapshots.png",
        stop_index=sim.stop_index,
        title=f"{problem.name}, {plan.method}",
        target=plan.target,
    )
    return summary


def solve_to_folder(problem_path, out: Path, method: str | None = None):
    """``foldopt solve``: plan a problem file and write the plan into ``out``."""
    from .planners import solve

    problem = load_problem(problem_path)
    plan = solve(problem, method)
    with staged_output(out) as stage:
        write_plan(plan, problem, stage)
    return plan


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
    import json

    from .errors import ProblemError
    from .identify import write_markers
    from .util import write_json
    from .verify import plot_verification, verify

    plan_dir = Path(plan_dir)
    traj_path = plan_dir / "trajectory.csv"
    if problem_path is None:
        try:
            problem_path = json.loads((plan_dir / "plan.json").read_text())["problem"]
        except (OSError, ValueError, KeyError):
            raise ProblemError(
                f"{plan_dir}: no plan.json naming the problem; pass --problem"
            ) from None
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
