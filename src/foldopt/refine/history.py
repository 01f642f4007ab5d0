"""A plan folder's refine history: the record in ``plan.json``, ``refine.json`` read back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..plan import Plan, compare_profile, profile_against
from ..problem import Problem
from .law import Measured, aimed_problem, planning_model
from .loop import Iteration, Loop, start_loop


@dataclass(frozen=True)
class RefineRecord:
    """What refine adds to a plan's ``plan.json``.

    Attributes:
        iteration: The execution this plan is (or, not yet executed, will be).
        executed: Whether it was executed (the markers workflow writes the next plan to run).
        law: The update law.
        aim: The profile the optimiser aimed at (N, 2) (m).
        physics_profile_rms_m: Its executed profile error at the stop (m), if executed.
    """

    iteration: int
    executed: bool
    law: str
    aim: np.ndarray
    physics_profile_rms_m: float | None

    def as_dict(self) -> dict:
        """JSON-ready values, under ``refine`` in ``plan.json``."""
        return {
            "refine": {
                "iteration": self.iteration,
                "executed": self.executed,
                "law": self.law,
                "aim": self.aim,
                "physics_profile_rms_m": self.physics_profile_rms_m,
            }
        }


def as_refined(problem: Problem, plan: Plan, record_: RefineRecord) -> Plan:
    """``plan`` measured against the problem's true target, with refine's record (what
    ``plan.json`` says of a refined plan: its model profile is off the target on purpose)."""
    from ..plan import finish_plan

    return finish_plan(
        problem,
        plan.method,
        plan.status,
        plan.trajectory,
        problem.target,
        plan.solve_time_s,
        plan.retime_time_s,
        plan.iterations,
        record_,
        solution=plan.solution,
        warn_target=False,
    )


def restore_loop(problem: Problem, plan: Plan, summary: dict, folder) -> Loop:
    """The :class:`Loop` a plan folder's ``refine.json`` describes (the markers workflow).

    Raises:
        DataError: ``refine.json`` or a trajectory it names is malformed.
    """
    from pathlib import Path

    from ..errors import DataError
    from ..plan import finish_plan
    from ..trajectory import read_trajectory

    folder = Path(folder)
    where = folder / "refine.json"
    try:
        loop = start_loop(problem, plan, summary["law"], summary["gain"], summary["min_gain"])
        loop.start_xz = np.asarray(summary["start_xz"], float)
        loop.duration_s, loop.lam, loop.sag = (
            float(summary["duration_s"]),
            float(summary["lam"]),
            float(summary["sag"]),
        )
        target = np.asarray(summary["target"], float)
        if (
            target.shape != problem.target_profile.shape
            or np.abs(target - problem.target_profile).max() > 1e-9
        ):
            raise DataError(f"{where}: its target is not the problem's")
        for e in summary["iterations"]:
            traj = read_trajectory(folder / e["trajectory_file"])
            model = planning_model(problem, loop.duration_s, e["plan_lam"], e["sag"])
            aim = np.asarray(e["aim"], float)
            sol = None if e["solution"] is None else np.asarray(e["solution"], float)
            rec = RefineRecord(e["iteration"], True, loop.law, aim, e["physics_profile_rms_m"])
            made = finish_plan(
                aimed_problem(model, aim, loop.start_xz),
                "optimize" if e["iteration"] else plan.method,
                e["status"],
                traj,
                aim,
                0.0,
                0.0,
                0,
                rec,
                solution=sol,
                warn_target=False,
            )
            h1 = profile_against(e["measured_hand1"], target)
            h2 = profile_against(e["measured_hand2"], target)
            loop.history.append(
                Iteration(
                    index=int(e["iteration"]),
                    plan=made,
                    aim=aim,
                    measured=Measured(h1, h2, 0.5 * (h1.achieved + h2.achieved), None),
                    model_error=compare_profile(made.simulation.cloth[-1], target, 0),
                    gain=float(e["gain"]),
                    update_norm_m=float(e["update_norm_m"]),
                    lam=float(e["lam"]),
                    sag=float(e["sag"]),
                    wall_time_s=float(e["wall_time_s"]),
                )
            )
        loop.next_gain = float(summary["next_gain"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise DataError(f"{where}: malformed ({type(exc).__name__}: {exc})") from None
    return loop
