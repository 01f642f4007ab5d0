"""Planners on problems the tests generate: paper inverse, optimiser, toppra reconciliation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from foldopt import FoldoptWarning, ReachError, SolverError, problem_from_string, simulate
from foldopt.plan import profile_error
from foldopt.planners import plan_optimize, plan_paper, solve

from ..helpers import arc_problem


def _quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldoptWarning)
        return fn(*args, **kw)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rows=st.integers(6, 14),
    T=st.integers(300, 500).map(lambda ms: ms / 1000),  # on the 1 kHz sample grid
    sweep=st.floats(-110.0, -40.0),
    top=st.floats(0.0, 0.12),
)
def test_optimizer_reaches_generated_arcs_within_limits(rows, T, sweep, top):
    problem = arc_problem(rows=rows, T=T, sweep=sweep, top=top)
    plan = _quiet(plan_optimize, problem)
    # the bar is 5 mm; on these reachable arcs at moderate speed the NLP must do far
    # better (IPOPT converged to a zero-residual line stage)
    assert plan.error.rms_m < 0.5e-3
    assert plan.limits.ok
    # toppra kept the planned clock: retimed duration equals the plan's, to a tenth sample
    last = plan.record.rounds[-1]
    assert abs(last["retimed_s"] - last["planned_s"]) <= 0.1 / problem.motion.sample_rate_hz
    assert plan.duration_s == pytest.approx(T, abs=1e-3)


def test_reported_profile_comes_from_the_final_trajectory():
    problem = arc_problem()
    plan = _quiet(plan_optimize, problem)
    again = profile_error(simulate(problem, plan.trajectory), problem.target)
    assert again.rms_m == pytest.approx(plan.error.rms_m, rel=1e-9, abs=1e-12)
    # the trajectory is the 1 kHz one: uniform samples from 0 to T
    assert np.allclose(np.diff(plan.trajectory.t), 1e-3)


def test_paper_method_follows_eq7_exactly_in_the_model():
    # lambda = T / ((N - 1) l): the grasp passes joint i's target when joint i's delayed raw
    # point is taken, so the model profile is the target up to 1 kHz interpolation
    problem = arc_problem(rows=16, T=0.4)
    plan = _quiet(plan_paper, problem)
    assert plan.error.rms_m < 0.05e-3
    # constant speed from rest is a velocity step: the 1 kHz samples see it as acceleration
    assert plan.limits.max_accel_ratio > 5 and not plan.limits.ok


def test_paper_method_misses_when_lambda_disagrees_with_eq7():
    problem = arc_problem(rows=16, T=0.4, lam=0.7)
    plan = _quiet(plan_paper, problem)
    assert plan.error.rms_m > 1e-3


def test_limit_bound_case_optimizer_beats_paper():
    extra = "[robot]\nslider_velocity = 1.0\n"
    problem = arc_problem(rows=20, T=0.35, extra=extra, knots=81)
    opt = _quiet(plan_optimize, problem)
    pap = _quiet(plan_paper, problem)
    assert opt.limits.ok and not pap.limits.ok
    assert opt.limits.max_speed_ratio == pytest.approx(1.0, abs=0.01)  # the limit binds
    within = pap.record.within_limits
    assert within["limits_ok"]
    assert opt.error.rms_m < within["profile_rms_m"]


def test_free_duration_is_chosen_on_the_sample_grid():
    free = problem_from_string(
        f"""
[cloth]
rows = 10
cols = 4
link = 0.02
lam = {0.3 / (9 * 0.02)}
[motion]
duration = "free"
min = 0.2
max = 0.45
[target]
shape = "arc"
center = [0.0, -0.1]
radius = {9 * 0.02 / (np.pi / 2)}
start_deg = 90.0
end_deg = 0.0
[solver]
knots = 31
"""
    )
    plan = _quiet(plan_optimize, free)
    T = plan.duration_s
    assert 0.2 <= T <= 0.45
    assert abs(T * 1000 - round(T * 1000)) < 1e-6
    assert plan.error.rms_m < 0.5e-3
    # Eq. 7's duration (N - 1) l lambda = 0.3 s reaches the target exactly, so the shortest
    # duration that does as well cannot be longer (up to the bisection's 2 ms resolution)
    assert T <= 0.3 + 0.002


def test_separate_hands_agree_with_alike():
    problem = arc_problem(extra='hands = "separate"')
    plan = _quiet(plan_optimize, problem)
    assert plan.error.rms_m < 0.5e-3 and plan.error_hand2.rms_m < 0.5e-3
    q = plan.trajectory.q
    assert np.abs(q[:, :2] - q[:, 2:]).max() < 1e-3  # same target, same start: same motion


def test_warm_restart_after_a_small_change_needs_fewer_iterations():
    problem = arc_problem(rows=14)
    first = _quiet(plan_optimize, problem)
    moved = arc_problem(rows=14, center=(0.0, -0.095))
    cold = _quiet(plan_optimize, moved)
    warm = _quiet(plan_optimize, moved, warm_start=first.solution)
    assert warm.error.rms_m < 0.5e-3
    assert warm.iterations < cold.iterations


def test_unreachable_grasp_is_a_reach_error():
    problem = arc_problem(center=(0.0, 0.15))  # c_1 at z = 0.15 + 0.14 > the 0.2 m hand
    with pytest.raises(ReachError, match="c_1"):
        solve(problem)
    with pytest.raises(ReachError, match="c_1"):
        solve(problem, "paper")


def test_partly_reachable_target_warns_naming_joints():
    # the arc's lower end dips below the wrist's reach (z < -0.2 m)
    problem = arc_problem(rows=14, center=(0.0, -0.19), sweep=-100.0)
    with pytest.warns(FoldoptWarning, match=r"c_\d+"):
        solve(problem)


def test_slow_limits_are_kept_and_the_miss_is_reported():
    # a trajectory meeting these limits exists (barely moving): it is returned, within the
    # limits, with a warning that it reaches the target only in part
    problem = arc_problem(extra="[robot]\nslider_velocity = 0.05\nwrist_velocity = 0.3\n")
    with pytest.warns(FoldoptWarning, match="only in part"):
        plan = plan_optimize(problem)
    assert plan.limits.ok and plan.error.rms_m > 5e-3


def test_limits_no_trajectory_can_meet_fail_loudly():
    # a start beyond the slider's range: no trajectory can start there
    problem = arc_problem(extra="[start]\ngrasp = [0.7, 0.0]\n")
    with pytest.raises(ReachError, match="start grasp point"):
        solve(problem)


def test_failed_solve_is_an_error_not_a_result(monkeypatch):
    from foldopt.planners import optimize

    real = optimize._solve_nlp

    def failing(*args):
        s = real(*args)
        s.success, s.status = False, "Infeasible_Problem_Detected"
        return s

    monkeypatch.setattr(optimize, "_solve_nlp", failing)
    with pytest.raises(SolverError, match="IPOPT failed at T = 0.300 s: Infeasible"):
        _quiet(plan_optimize, arc_problem())


def test_unconverged_iterate_is_flagged_not_hidden():
    with pytest.warns(FoldoptWarning, match="did not converge"):
        plan = plan_optimize(arc_problem(extra="max_iter = 3\n"))
    assert plan.status != "Solve_Succeeded"
    assert plan.limits.ok


def test_duration_search_returns_the_shortest_good_duration():
    from types import SimpleNamespace

    from foldopt.planners.optimize import _choose_duration
    from foldopt.problem import Motion

    # a score flat from 0.35 s on: the shortest good T is 0.35 s (to the 1 ms grid), not the
    # best-scoring grid point, wherever that is
    motion = Motion(duration_s=None, min_s=0.2, max_s=0.5, sample_rate_hz=1000.0)
    fake = SimpleNamespace(motion=motion)

    def score(T):
        return SimpleNamespace(f=(0.0 if T >= 0.35 else 1.0) + 1e-9 * (0.5 - T))

    assert _choose_duration(fake, score) == pytest.approx(0.35, abs=1.5e-3)


def test_wrist_position_limits_bound_the_reachable_set():
    # wrist within +-0.3 rad: the grasp reaches z in +-0.2 sin(0.3) = +-0.059 m only; the
    # arc's lower joints are moved into that band with a warning, not a failed solve
    problem = arc_problem(top=0.05, extra="[robot]\nwrist_position = [-0.3, 0.3]\n")
    with pytest.warns(FoldoptWarning, match=r"c_\d+.*out of reach"):
        plan = solve(problem)
    assert plan.limits.ok
    assert np.all(np.abs(plan.trajectory.q[:, [1, 3]]) <= 0.3 + 1e-9)
