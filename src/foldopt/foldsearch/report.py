"""What a fold search writes: ``fold.json``'s content and the plan record of the found motion.

``fold.json`` (all lengths m, times s, speeds m/s; times absolute, 0 at the start of the motion):

- ``goal``: ``capture_radius_m``, ``capture_speed_mps``, ``dwell_s``;
- ``best``: the confirmed best motion on the problem's cloth: ``closest_m``, ``speed_mps``,
  ``dwell_s``, ``grasp_time_s``, ``graspable``, ``fold_over``, ``score`` (and the rest of
  :class:`~foldopt.foldsearch.capture.Capture`, of the nominal run), ``params`` (the family's
  parameters and ``duration_s``), ``search_score`` (its score in the search stage, if it was a
  search candidate), ``stage``; after a robust stage also ``robust_score``,
  ``member_scores`` (nominal first) and ``graspable_share``;
- ``model``: the algebraic model's fold phase for the same motion, scored the same way (or
  ``{"error": ...}`` if the model cannot run it);
- ``search``: ``budget`` (of the search stage, this call), ``runs`` (physics runs by stage,
  every call of a resumed search), ``runs_this_call``, ``evaluations``, ``graspable``
  (graspable search evaluations; robust mode: the nominal run), ``stop_reason``,
  ``wall_time_s`` (this call, set-up and figures included), ``run_time_s`` (the runs' own wall
  times summed over every call, on all workers), ``grid`` (search cloth), ``population``,
  ``sigma``, ``seed``, ``robust``;
- ``history``: every evaluation (:meth:`~foldopt.foldsearch.history.Evaluation.as_dict`), all
  stages, in the order they finished;
- ``robustness``: the judge's (the problem's ``[physics]`` cloth) trials of the best motion:
  ``engine`` (``name``, ``timestep_s``, ``grid``, and ``precision`` for the batch engine),
  ``trials``, ``successes``, ``success_rate``, ``interval`` (95 % Wilson), ``failed_runs``,
  ``per_trial`` (each trial's perturbation and capture) and ``perturbation_set`` (the ranges);
- ``cross_check``: the same keys for the first ``[search] cross_check`` of those trials on
  MuJoCo at its default step (the independent cross-check; empty when there is none).
"""

from __future__ import annotations

from .capture import capture
from .perturb import FACTORS

__all__ = ["fold_summary", "found_motion", "model_capture", "plan_record"]


def found_motion(problem, trajectory, where: str) -> tuple[dict, object]:
    """The model's prediction for the found motion (``{"error": ...}`` where the model cannot
    run it: a comparison, not the result) and its limit report.

    Raises:
        SolverError: The motion breaks a limit (the family is within the limits by
            construction: a defect if not); ``where`` names the problem.
    """
    from ..errors import FoldoptError, SolverError
    from ..trajectory import check_limits
    from .capture import goal_of

    try:
        model = model_capture(problem, trajectory, goal_of(problem))
    except FoldoptError as exc:
        model = {"error": str(exc)}
    limits = check_limits(trajectory, problem.robot.limits)
    if not limits.ok:
        raise SolverError(
            f"{where}: the found motion breaks a limit (speed x{limits.max_speed_ratio:.3f}"
            f", acceleration x{limits.max_accel_ratio:.3f}); not written"
        )
    return model, limits


def model_problem(problem, trajectory):
    """The problem whose model predicts ``trajectory``'s fold: lambda as the file gives it, or
    else by Eq. 7 at the trajectory's duration, ``lambda = T / ((N - 1) l)``."""
    if problem.lam_given:
        return problem
    c = problem.cloth
    return problem.with_lam(float(trajectory.t[-1]) / ((c.rows - 1) * c.link_m))


def model_capture(problem, trajectory, goal) -> dict:
    """The model's fold phase for ``trajectory`` (:func:`foldopt.simulate`, lambda from
    :func:`model_problem`), scored like the physics
    (:func:`~foldopt.foldsearch.capture.capture`)."""
    from ..simulate import simulate

    sim = simulate(model_problem(problem, trajectory), trajectory, warn_limits=False)
    t, cloth, hands = sim.timeline()
    k = sim.stop_index
    return capture(t[k:], cloth[k:], hands[k:], goal, source="model").as_dict()


def fold_summary(outcome, problem, model: dict | None, wall_time_s: float) -> dict:
    """The content of ``fold.json`` (module docstring)."""
    g, s = outcome.goal, problem.search
    history = outcome.history
    search = history.of_stage("search")
    best = None
    if outcome.best is not None:
        first = next((e for e in search if e.unit == outcome.best.unit), None)
        best = {
            **(outcome.best.capture or {}),
            "params": outcome.best.params,
            "search_score": None if first is None else first.score,
            "stage": outcome.best.extra.get("taken_over_from", outcome.best.stage),
        }
        if outcome.best.members:  # robust stage: the nominal and the K perturbed runs
            best["robust_score"] = outcome.best.score
            best["member_scores"] = list(outcome.best.members)
            best["graspable_share"] = outcome.best.extra.get("graspable_share")
    runs = {
        stage: sum(e.runs for e in history.of_stage(stage))
        for stage in ("search", "robust", "confirm", "trial", "cross")
    }
    robustness = _trials_record(outcome.robustness, outcome.trials, problem)
    cross_check = _trials_record(outcome.cross_check, outcome.cross_trials, problem)
    return {
        "goal": {
            "kind": "capture",
            "capture_radius_m": g.radius_m,
            "capture_speed_mps": g.speed_mps,
            "dwell_s": g.dwell_s,
        },
        "found": outcome.found,
        "best": best,
        "model": model,
        "search": {
            "budget": outcome.budget,
            "runs": runs,
            "runs_this_call": outcome.runs_this_call,
            "evaluations": len(search),
            "graspable": sum(e.graspable for e in search),
            "stop_reason": outcome.stop_reason,
            "wall_time_s": wall_time_s,
            "run_time_s": sum(e.wall_time_s for e in history.evaluations),
            "grid": list(s.grid),
            "population": s.population,
            "sigma": s.sigma,
            "seed": s.seed,
            "robust": s.robust,
            "robust_fresh": s.robust_fresh,
            "restarts": s.restarts,
        },
        "history": [e.as_dict() for e in history.evaluations],
        "robustness": robustness,
        "cross_check": cross_check,
    }


def _trials_record(rate: dict, trials: list, problem) -> dict:
    """A success rate with each trial's perturbation and capture, and the set's ranges."""
    record = dict(rate)
    if trials:
        record["per_trial"] = [
            {"perturbation": e.params, "status": e.status, "capture": e.capture, "error": e.error}
            for e in trials
        ]
        ranges = problem.perturb.ranges
        record["perturbation_set"] = {f: list(ranges[f]) for f in FACTORS}
    return record


def plan_record(outcome, problem, trajectory, limits) -> dict:
    """``plan.json`` of the found motion, with the keys ``solve`` writes where they apply."""
    best = outcome.best
    t = trajectory.t
    return {
        "method": "fold",
        "status": "graspable" if outcome.found else "not graspable",
        "converged": outcome.found,
        "duration_s": float(t[-1]),
        "limits_ok": limits.ok,
        "max_speed_ratio": limits.max_speed_ratio,
        "max_accel_ratio": limits.max_accel_ratio,
        "worst_speed_joint": limits.worst_speed_joint,
        "worst_accel_joint": limits.worst_accel_joint,
        "samples": int(t.size),
        "sample_rate_hz": problem.motion.sample_rate_hz,
        "lam": model_problem(problem, trajectory).cloth.lam_s_per_m,
        "params": best.params if best is not None else None,
        "fold": best.capture if best is not None else None,
    }
