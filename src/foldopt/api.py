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
    sim = simulate(problem, traj, where=str(trajectory_path))
    with staged_output(out) as stage:
        write_simulation(sim, stage, title=f"{problem.name}, {Path(trajectory_path).name}")
    return sim


def write_plan(plan, problem, out: Path) -> dict:
    """``trajectory.csv``, ``plan.json``, ``cloth.npz`` and the figures of a plan into ``out``."""
    from .trajectory import write_trajectory
    from .util import write_json

    write_trajectory(plan.trajectory, out / "trajectory.csv")
    summary = {"problem": problem.source, **plan.summary()}
    write_json(out / "plan.json", summary)
    sim = plan.simulation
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
