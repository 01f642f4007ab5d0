"""The fold search: the capture score, the motion family, the search and its record."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foldopt import DataError, PhysicsError, ProblemError, problem_from_string
from foldopt.execution import Execution, Executor, PhysicsExecutor, Runner
from foldopt.execution.executor import execute_each
from foldopt.foldsearch import (
    PARAMETERS,
    CaptureGoal,
    Evaluation,
    History,
    InfeasibleMotionError,
    Perturbation,
    capture,
    family_of,
    fold_search,
    sample_perturbations,
    search_cloth,
    start_from,
    success_rate,
)
from foldopt.foldsearch.family import Move
from foldopt.trajectory import check_limits

from ..helpers import FOLD_TOML as FOLD

WIDTH = 0.38  # m, the grasp line of the paper's cloth


def edge_cloth(offset: np.ndarray, rows: int = 4, cols: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """A cloth whose free edge is the grasp line shifted by ``offset`` (F, 3); hands at rest at
    (0, 0, 0) and (0, WIDTH, 0)."""
    F = offset.shape[0]
    cloth = np.zeros((F, rows, cols, 3))
    y = np.linspace(0.0, WIDTH, cols)
    cloth[:, -1, :, 1] = y
    cloth[:, -1] += offset[:, None, :]
    cloth[:, :-1] = cloth[:, -1:] - np.array([0.0, 0.0, 0.2])  # the rest of the cloth below
    hands = np.zeros((F, 2, 3))
    hands[:, 1, 1] = WIDTH
    return cloth, hands


GOAL = CaptureGoal(radius_m=0.03, speed_mps=1.5, dwell_s=0.03)


def test_an_edge_arriving_slowly_is_graspable():
    # from 0.2 m above, down at 0.5 m/s, stopping 1 cm above the grasp line
    t = np.arange(0, 0.6, 1e-3)
    z = np.maximum(0.2 - 0.5 * t, 0.01)
    cloth, hands = edge_cloth(np.column_stack([0 * t, 0 * t, z]))
    c = capture(t, cloth, hands, GOAL)
    assert c.graspable and c.score <= 1
    assert c.closest_m == pytest.approx(0.01, abs=1e-12)
    # arrival: max(d/R, v/S) is smallest once at rest at 1 cm: 0.01 / 0.03
    assert c.arrival == pytest.approx(1 / 3, abs=1e-9)
    assert c.fold_over  # it came from above the hands
    # it is first graspable when it enters the radius at 0.5 m/s: z = 0.03 at t = 0.34 s
    assert c.grasp_time_s == pytest.approx(0.34, abs=1.5e-3)
    assert c.dwell_s == pytest.approx(t[-1] - 0.34, abs=2e-3)


def test_a_fast_pass_is_not_graspable():
    # through the grasp line at 8.5 m/s, 6 mm off it: within 3 cm for ~7 ms only
    t = np.arange(0, 0.2, 1e-3)
    x = -0.5 + 8.5 * t
    cloth, hands = edge_cloth(np.column_stack([x, 0 * t, 0 * t + 0.006]))
    c = capture(t, cloth, hands, GOAL)
    assert not c.graspable and c.score > 1
    assert c.closest_m == pytest.approx(0.006, abs=5e-3)
    assert c.dwell_s < 0.01
    assert c.speed_mps == pytest.approx(8.5, rel=1e-6)


@pytest.mark.parametrize(
    "stay_s, graspable", [(0.040, True), (0.020, False), (0.029, False), (0.030, True)]
)
def test_the_dwell_is_counted(stay_s, graspable):
    # circling the grasp line 1 cm away at 2 m/s (faster than capture_speed) for stay_s
    dt = 1e-3
    t = np.arange(0, 0.3, dt)
    omega = 2.0 / 0.01
    # samples within the radius spanning stay_s: round(stay_s / dt) + 1 of them
    inside = (t >= 0.1 - dt / 2) & (t < 0.1 + stay_s + dt / 2)
    r = np.where(inside, 0.01, 0.2)
    off = np.column_stack([r * np.cos(omega * t), 0 * t, r * np.sin(omega * t)])
    cloth, hands = edge_cloth(off)
    c = capture(t, cloth, hands, GOAL)
    assert c.dwell_s == pytest.approx(stay_s, abs=dt + 1e-12)
    assert c.graspable is graspable
    assert (c.score <= 1) is graspable  # the smooth score agrees with the verdict
    assert c.arrival > 1  # never slow enough to be caught on arrival


def test_capture_needs_the_whole_edge():
    # one corner far away: the edge is not within the radius
    t = np.arange(0, 0.1, 1e-3)
    cloth, hands = edge_cloth(np.zeros((t.size, 3)))
    cloth[:, -1, 0, 2] = 0.1
    c = capture(t, cloth, hands, GOAL)
    assert c.closest_m == pytest.approx(0.1) and not c.graspable


def test_capture_bad_input():
    t = np.arange(0, 0.1, 1e-3)
    cloth, hands = edge_cloth(np.zeros((t.size, 3)))
    cloth[5, -1, 2, 0] = np.nan
    with pytest.raises(DataError, match="NaN"):
        capture(t, cloth, hands, GOAL)
    with pytest.raises(DataError):
        CaptureGoal(radius_m=0.0)


# ---------------------------------------------------------------------- the motion family


@pytest.fixture(scope="module")
def fold_problem():
    return problem_from_string(FOLD)


@given(st.lists(st.floats(0, 1), min_size=8, max_size=8))
@settings(max_examples=60, deadline=None)
def test_every_motion_of_the_family_is_within_the_limits(fold_problem, unit):
    fam = family_of(fold_problem)
    params = fam.from_unit(unit)
    try:
        traj = fam.trajectory(params)
    except InfeasibleMotionError as exc:
        assert exc.duration_s > fam.longest_s and exc.excess > 0
        return
    report = check_limits(traj, fold_problem.robot.limits)
    assert report.ok, report
    q = traj.q
    assert np.allclose(q[0], fam.start, atol=1e-12)  # starts at the start pose
    assert q[-1, 0] == pytest.approx(params[0], abs=1e-9)  # ends where asked
    assert q[-1, 1] == pytest.approx(params[4], abs=1e-9)
    assert np.array_equal(q[:, :2], q[:, 2:])  # both hands alike
    assert fam.min_s - 1e-9 <= traj.duration_s <= fam.max_s + 1e-9


@given(
    st.floats(-1, 1).filter(lambda d: abs(d) > 1e-3),
    st.floats(0.1, 2),
    st.floats(1, 50),
    st.floats(1, 50),
)
@settings(max_examples=80, deadline=None)
def test_a_move_is_rest_to_rest_within_its_speed_and_acceleration(d, v, a, b):
    m = Move(d, v, a, b)
    T = m.duration_s
    t = np.linspace(0, T, 4001)
    x = m.displacement(t)
    assert x[0] == 0 and x[-1] == pytest.approx(d, abs=1e-12)
    speed = np.abs(np.diff(x)) / np.diff(t)
    assert speed.max() <= v * (1 + 1e-9)
    acc = np.diff(np.diff(x)) / np.diff(t)[0] ** 2 * math.copysign(1.0, d)
    t_a, _, t_d = m.ramps_s
    mid = t[1:-1]
    assert acc[mid < t_a].max(initial=0) <= a * (1 + 1e-6)  # speeding up at most at a
    assert -acc[mid > T - t_d].min(initial=0) <= b * (1 + 1e-6)  # braking at most at b
    assert np.abs(acc).max() <= max(a, b) * (1 + 1e-6)
    assert m.displacement(np.array([-1.0, T + 1]))[1] == pytest.approx(d)


def test_the_family_rejects_bad_parameters(fold_problem):
    fam = family_of(fold_problem)
    with pytest.raises(ProblemError, match="8 finite"):
        fam.trajectory([0.1] * 7)
    with pytest.raises(ProblemError, match="slider_speed"):
        fam.trajectory([0.0, 2.0, 0.5, 0.5, 0.0, 0.5, 0.5, 0.5])
    with pytest.raises(ProblemError, match=r"\[start\] grasp"):
        family_of(
            problem_from_string(
                FOLD.replace("[start]\ngrasp = [0.2, -0.2]\n", "").replace('goal = "capture"\n', "")
            )
        )


def test_a_capture_problem_needs_a_start():
    with pytest.raises(ProblemError, match="needs \\[start\\] grasp"):
        problem_from_string(FOLD.replace("[start]\ngrasp = [0.2, -0.2]\n", ""))


# ---------------------------------------------------------------------- perturbations
def test_a_late_hand_and_a_swing_stay_within_the_limits(fold_problem):
    fam = family_of(fold_problem)
    traj = fam.trajectory(fam.from_unit(np.full(8, 0.5)))
    lim = fold_problem.robot.limits
    late = Perturbation(late_s=1.5e-3, late_hand=1).trajectory(traj, lim)
    assert check_limits(late, lim).ok
    # hand 1 is hand 2 delayed by 1.5 ms: at t + 1.5 ms it is where hand 2 was at t
    k = np.arange(10, traj.t.size - 10)
    mid = np.interp(late.t[k] - 1.5e-3, late.t, late.q[:, 2])
    assert np.allclose(late.q[k, 0], mid, atol=1e-12)
    assert late.duration_s == pytest.approx(traj.duration_s + 2e-3)
    swing = Perturbation(swing_m=0.01).trajectory(traj, lim)
    assert check_limits(swing, lim).ok
    n = swing.t.size - traj.t.size
    assert n == 200 and np.allclose(swing.q[n:], traj.q)  # the motion follows the swing
    assert np.abs(swing.q[:n, 0] - traj.q[0, 0]).max() == pytest.approx(0.01, abs=1e-6)


def test_perturbations_are_drawn_within_their_ranges():
    ps = sample_perturbations(200, seed=3)
    mass = np.array([p.mass for p in ps])
    assert mass.min() >= 0.8 and mass.max() <= 1.2 and mass.std() > 0.08  # uniform: 0.115
    assert all(0 <= p.late_s <= 2e-3 and abs(p.swing_m) <= 0.01 for p in ps)
    alone = sample_perturbations(20, seed=3, factors=("drag",))
    assert all(p.mass == 1 and p.late_s == 0 and p.drag != 1 for p in alone)
    assert sample_perturbations(5, seed=3) == sample_perturbations(5, seed=3)


def test_success_rate_has_the_wilson_interval():
    # Wilson (1927): centre (p + z^2/2n)/(1 + z^2/n), half-width z/(1 + z^2/n) sqrt(p(1-p)/n +
    # z^2/4n^2), z = 1.95996 for 95 %
    k, n, z = 12, 20, 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    r = success_rate(k, n)
    assert r["success_rate"] == 0.6
    assert r["interval"] == pytest.approx([centre - half, centre + half], abs=1e-9)
    assert success_rate(0, 0)["success_rate"] is None


# ---------------------------------------------------------------------- the search
class StandIn:
    """A cheap stand-in for the physics: the free edge settles onto the grasp line at a
    distance that grows with the motion's distance from a known optimum (slider end -0.1 m,
    wrist end -0.8 rad), arriving at 0.5 m/s. Fails (diverges) for wrist ends above 1.2 rad."""

    OPT = (-0.1, -0.8)

    def __init__(self, fail_after: int | None = None) -> None:
        self.calls = 0
        self.trajectories = []
        self.fail_after = fail_after

    def execute(self, problem, traj) -> Execution:
        if self.fail_after is not None and self.calls >= self.fail_after:
            raise KeyboardInterrupt  # an interruption, not a failed run
        self.calls += 1
        self.trajectories.append(traj)
        s_end, w_end = traj.q[-1, 0], traj.q[-1, 1]
        if w_end > 1.2:
            raise PhysicsError("stand-in: diverged")
        miss = 0.01 + abs(s_end - self.OPT[0]) + 0.1 * abs(w_end - self.OPT[1])
        T = traj.duration_s
        t = np.r_[traj.t, T + np.arange(1, 301) * 1e-3]
        z = np.maximum(miss, 0.15 - 0.5 * np.clip(t - T, 0, None))
        cloth, hands = edge_cloth(np.column_stack([0 * t, 0 * t, z]))
        return Execution(t, cloth, hands, traj.t.size - 1, "stand-in", "model", 0.0)

    def execute_many(self, problem, trajectories, on_done=None):  # the interface before keep
        return execute_each(self, problem, trajectories, on_done)


SEARCH = (
    FOLD
    + """
[search]
budget = 150
population = 8
confirm = 2
trials = 0
"""
)


def test_the_search_finds_a_known_optimum_within_the_limits():
    problem = problem_from_string(SEARCH)
    ex = StandIn()
    assert isinstance(ex, Executor)
    out = fold_search(problem, ex, ex, progress=False)
    assert out.found and out.best.stage == "confirm"
    s_end, w_end = out.best_params[0], out.best_params[4]
    assert abs(s_end - StandIn.OPT[0]) < 0.01  # a capture needs miss < 3 cm, the score < 1
    assert abs(w_end - StandIn.OPT[1]) < 0.15
    assert out.history.runs <= 150 + 2  # the budget, plus the confirmations
    lim = problem.robot.limits
    assert all(check_limits(tr, lim).ok for tr in ex.trajectories)


def test_a_failing_run_is_recorded_and_the_search_goes_on():
    problem = problem_from_string(SEARCH.replace("budget = 150", "budget = 40"))
    out = fold_search(problem, StandIn(), StandIn(), progress=False, x0=np.full(8, 0.9))
    failed = [e for e in out.history.of_stage("search") if e.status == "failed"]
    assert failed and all("diverged" in e.error for e in failed)
    assert sum(e.status == "ok" for e in out.history.of_stage("search")) > 0


def test_resume_continues_where_it_left_off(tmp_path):
    problem = problem_from_string(SEARCH.replace("budget = 150", "budget = 48"))
    ex = StandIn()  # search and confirm on the same executor: confirmations taken over
    whole = fold_search(problem, ex, ex, progress=False)
    path = tmp_path / "evaluations.jsonl"
    first = StandIn(fail_after=20)
    with pytest.raises(KeyboardInterrupt):
        fold_search(problem, first, first, History(path), progress=False)
    done = History.load(path)
    assert sum(e.runs for e in done.evaluations) == 20  # each run recorded as it finished
    with open(path, "a") as f:
        f.write('{"index": 99, "stage": "sea')  # a line cut short by the interruption
    second = StandIn()
    resumed = fold_search(problem, second, second, History.load(path), progress=False)
    assert second.calls == whole.history.runs - 20  # nothing run twice
    key = [(e.stage, e.index, e.score) for e in whole.history.evaluations]
    assert sorted(key) == sorted((e.stage, e.index, e.score) for e in resumed.history.evaluations)
    assert np.array_equal(resumed.best_params, whole.best_params)
    # the line cut short is gone from the file: it reads again, every evaluation once
    again = History.load(path)
    assert len(again.evaluations) == len(resumed.history.evaluations)


def test_resume_refuses_another_search(tmp_path):
    problem = problem_from_string(SEARCH.replace("budget = 150", "budget = 16"))
    path = tmp_path / "e.jsonl"
    fold_search(problem, StandIn(), StandIn(), History(path), progress=False)
    other = problem_from_string(SEARCH.replace("budget = 150", "budget = 16\nseed = 5"))
    with pytest.raises(DataError, match="not the candidate"):
        fold_search(other, StandIn(), StandIn(), History.load(path), progress=False)


def test_history_reading(tmp_path):
    ev = Evaluation(0, "search", 0, (0.5,), {}, "ok", 2.0, 1)
    path = tmp_path / "h.jsonl"
    h = History(path)
    h.append(ev)
    h.append(Evaluation(1, "search", 0, (0.5,), {}, "failed", 1e3, 1, error="x"))
    assert [e.index for e in History.load(path).evaluations] == [0, 1]
    lines = path.read_text().splitlines()
    path.write_text(lines[0] + "\nnot json\n" + lines[1] + "\n")
    with pytest.raises(DataError, match="line 2 is not JSON"):
        History.load(path)
    path.write_text(lines[0] + "\n" + lines[0] + "\n")
    with pytest.raises(DataError, match="appears twice"):
        History.load(path)
    bad = json.loads(lines[0])
    bad["status"] = "great"
    path.write_text(json.dumps(bad) + "\n")
    with pytest.raises(DataError, match="malformed"):
        History.load(path)


# ---------------------------------------------------------------------- on the physics
TINY = """
[cloth]
rows = 4
cols = 4
link = 0.05
lam = 1.0
[motion]
duration = "free"
min = 0.05
max = 0.12
[start]
grasp = [0.2, -0.1]
[fold]
goal = "capture"
horizon = 0.04
[search]
budget = 4
population = 2
grid = [3, 3]
confirm = 1
trials = 2
[physics]
settle = 0.05
"""


def test_the_dask_path_equals_the_serial_one():
    from foldopt.execution import local_cluster

    problem = problem_from_string(TINY)
    serial = PhysicsExecutor({"grid": (3, 3)}, runner=Runner.serial())
    a = fold_search(problem, serial, PhysicsExecutor(runner=Runner.serial()), progress=False)
    with local_cluster(2) as client:
        coarse = PhysicsExecutor({"grid": (3, 3)}, runner=Runner(client=client))
        b = fold_search(
            problem, coarse, PhysicsExecutor(runner=Runner(client=client)), progress=False
        )
    key = sorted((e.stage, e.index, e.score, e.unit) for e in a.history.evaluations)
    assert key == sorted((e.stage, e.index, e.score, e.unit) for e in b.history.evaluations)
    assert a.history.runs == b.history.runs > 0
    assert a.robustness["trials"] == 2


def test_foldopt_fold_writes_a_plan_that_verify_runs(tmp_path, capsys):
    from foldopt.cli import main

    problem = tmp_path / "tiny.toml"
    problem.write_text(TINY.replace("trials = 2", "trials = 1"))
    out = tmp_path / "out"
    assert main(["fold", str(problem), "-o", str(out), "--workers", "0", "-q"]) == 0
    printed = capsys.readouterr().out
    assert "physics runs" in printed
    # the success rate names the cloth it was measured on (TINY: MuJoCo, its [physics] grid)
    grid = " x ".join(map(str, problem_from_string(problem.read_text()).physics.grid or (4, 4)))
    assert "success 0/1 (95 % interval 0-79 %) under the perturbation set on the mujoco " in printed
    assert f"engine ({grid}, 0.5 ms step)" in printed
    names = {
        "trajectory.csv",
        "plan.json",
        "fold.json",
        "fold.png",
        "search.png",
        "robustness.png",
        "evaluations.jsonl",
    }
    assert names <= {p.name for p in out.iterdir()}
    fold = json.loads((out / "fold.json").read_text())
    plan = json.loads((out / "plan.json").read_text())
    assert plan["method"] == "fold" and plan["limits_ok"]
    best = fold["best"]
    for key in ("closest_m", "speed_mps", "dwell_s", "grasp_time_s", "graspable", "fold_over"):
        assert key in best
    assert fold["robustness"]["trials"] == 1 and len(fold["robustness"]["interval"]) == 2
    n = len(fold["history"])
    assert n == len((out / "evaluations.jsonl").read_text().splitlines())
    # a resumed search with the same budget runs nothing new and gives the same result
    assert main(["fold", str(problem), "-o", str(out), "--workers", "0", "-q", "--resume"]) == 0
    again = json.loads((out / "fold.json").read_text())
    assert again["search"]["runs"] == fold["search"]["runs"] and len(again["history"]) == n
    assert again["best"] == best
    assert main(["verify", str(out), "-q"]) == 0


def test_foldopt_fold_refuses_a_problem_without_the_capture_goal(tmp_path, capsys):
    from foldopt.cli import main

    problem = tmp_path / "p.toml"
    problem.write_text(TINY.replace('goal = "capture"\n', ""))
    assert main(["fold", str(problem), "-o", str(tmp_path / "o"), "--workers", "0"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "goal" in err[0] and "p.toml" in err[0]
    assert not (tmp_path / "o").exists()


def test_trials_of_scores_each_perturbed_run(fold_problem):
    from foldopt.foldsearch import trials_of

    fam = family_of(fold_problem)
    traj = fam.trajectory(fam.from_unit(np.full(8, 0.5)))
    perts = sample_perturbations(3, seed=0, factors=("late", "swing"))
    ex = StandIn()
    caps = trials_of(fold_problem, ex, traj, perts)
    assert len(caps) == 3 and ex.calls == 3
    # the stand-in sees each perturbed trajectory: longer by the swing (0.2 s) and the delay
    for p, tr in zip(perts, ex.trajectories, strict=True):
        extra = 0.2 + math.ceil(p.late_s / 1e-3 - 1e-9) * 1e-3
        assert tr.duration_s == pytest.approx(traj.duration_s + extra, abs=1e-9)
    assert all(c.closest_m > 0 for c in caps)


def test_the_robust_stage_scores_the_mean_over_perturbed_runs():
    text = SEARCH.replace("budget = 150", "budget = 24").replace(
        "trials = 0", "trials = 0\nrobust = 3\nrobust_fresh = false\nrobust_budget = 64"
    )
    problem = problem_from_string(text)
    ex = StandIn()
    out = fold_search(problem, ex, ex, progress=False)
    nominal = [e for e in out.history.of_stage("search") if e.status == "ok"]
    robust = [e for e in out.history.of_stage("robust") if e.status == "ok"]
    assert nominal and all(e.runs == 1 for e in nominal)
    assert robust and all(e.runs == 4 and len(e.members) == 4 for e in robust)  # nominal + 3
    for e in robust:
        # the stand-in's edge comes to rest `miss` from the grasp line, whatever the cloth,
        # the late hand or the swing: every member scores miss / R, floored at 0.5
        s_end, w_end = e.params["slider_end_m"], e.params["wrist_end_rad"]
        miss = 0.01 + abs(s_end - StandIn.OPT[0]) + 0.1 * abs(w_end - StandIn.OPT[1])
        assert e.members == pytest.approx([miss / 0.03] * 4, rel=1e-9)
        assert e.score == pytest.approx(max(miss / 0.03, 0.5), rel=1e-9)
    assert sum(e.runs for e in out.history.of_stage("robust")) <= 64
    # the robust stage starts with the search's best itself: it never ends worse than that
    first = min(out.history.of_stage("robust"), key=lambda e: e.index)
    best_nominal = min(nominal, key=lambda e: (e.score, e.index))
    assert np.allclose(first.unit, best_nominal.unit, atol=1e-12)
    assert out.best.score <= first.score
    # the best comes from the robust stage; the same executor: confirmed without new runs
    conf = out.history.of_stage("confirm")
    assert conf and all(e.runs == 0 and "robust" in e.extra["taken_over_from"] for e in conf)
    assert out.best.extra["graspable_share"] == 1.0


def _screened(robust_budget: int = 64) -> str:
    return SEARCH.replace("budget = 150", "budget = 24").replace(
        "trials = 0",
        f"trials = 0\nrobust = 3\nrobust_fresh = false\nrobust_budget = {robust_budget}\n"
        "robust_screen = 2.0\n"
        "robust_sigma = 0.3",
    )


def test_a_screened_robust_stage_runs_the_perturbed_cloths_only_near_a_fold(tmp_path):
    problem = problem_from_string(_screened())
    ex = StandIn()
    out = fold_search(problem, ex, ex, progress=False)
    robust = [e for e in out.history.of_stage("robust") if e.status == "ok"]
    screened = [e for e in robust if e.extra.get("screened")]
    full = [e for e in robust if not e.extra.get("screened")]
    assert screened and full
    for e in robust:
        s_end, w_end = e.params["slider_end_m"], e.params["wrist_end_rad"]
        score = (0.01 + abs(s_end - StandIn.OPT[0]) + 0.1 * abs(w_end - StandIn.OPT[1])) / 0.03
        if e in screened and e.extra["screened"] == "budget":  # near, cut for the budget
            assert e.runs == 1 and score <= 2.0 and e.score == 2.0
        elif e in screened:  # far from a fold: one run, scored by it, nothing caught
            assert e.runs == 1 and score > 2.0 and e.score == pytest.approx(score, rel=1e-9)
            assert e.extra["graspable_share"] == 0.0
        else:  # near: the nominal and the three perturbed cloths, as unscreened
            assert e.runs == 4 and e.capture["score"] <= 2.0
            assert e.members == pytest.approx([score] * 4, rel=1e-9)
            assert e.score == pytest.approx(max(score, 0.5), rel=1e-9)  # below the screen
            assert e.extra["robust_mean"] == e.score
    # every candidate run on all cloths ranks above every screened-out one
    assert max(e.score for e in full) <= 2.0 <= min(e.score for e in screened)
    # the same budget evaluates more candidates than 64 runs / 4 runs each
    assert sum(e.runs for e in out.history.of_stage("robust")) <= 64 and len(robust) > 16
    # a screened-out candidate is never taken over as a confirmation with one run
    conf = out.history.of_stage("confirm")
    assert conf and all(not e.extra.get("screened") for e in conf)
    assert all(e.runs == 4 or "taken_over_from" in e.extra for e in conf)
    # resume: an interrupted screened search continues to the same evaluations
    path = tmp_path / "evaluations.jsonl"
    first = StandIn(fail_after=60)
    with pytest.raises(KeyboardInterrupt):
        fold_search(problem, first, first, History(path), progress=False)
    again = StandIn()
    resumed = fold_search(problem, again, again, History.load(path), progress=False)
    key = sorted((e.stage, e.index, e.score, e.runs) for e in out.history.evaluations)
    assert key == sorted((e.stage, e.index, e.score, e.runs) for e in resumed.history.evaluations)


class Fragile(StandIn):
    """The stand-in whose fold is fragile: a perturbed cloth's mass moves its miss a lot."""

    def execute(self, problem, traj) -> Execution:
        out = StandIn.execute(self, problem, traj)
        factor = 1.0 + 30.0 * abs(problem.physics.mass_kg / 0.03 - 1.0)
        cloth = out.cloth.copy()
        cloth[:, -1, :, 2] *= factor  # the free edge's height above the grasp line
        return replace(out, cloth=cloth)


def test_a_screened_robust_candidate_ranks_above_every_screened_out_one():
    problem = problem_from_string(_screened())
    out = fold_search(problem, Fragile(), Fragile(), progress=False)
    robust = [e for e in out.history.of_stage("robust") if e.status == "ok"]
    full = [e for e in robust if not e.extra.get("screened")]
    capped = [e for e in full if e.extra["robust_mean"] > 2.0]
    assert capped and all(e.score == 2.0 for e in capped)  # its perturbed cloths missed
    assert all(e.score == e.extra["robust_mean"] for e in full if e not in capped)
    assert all(e.score >= 2.0 for e in robust if e.extra.get("screened"))
    # a confirmation taken over from the stage scores its mean, not the capped score
    stage = {e.index: e for e in robust}
    for c in out.history.of_stage("confirm"):
        assert "robust_mean" not in c.extra
        if "taken_over_from" in c.extra:
            source = stage[int(c.extra["taken_over_from"].split()[1])]
            assert c.score == source.extra.get("robust_mean", source.score)
        else:  # a screened-out candidate, run on every cloth now
            assert c.runs == 4
            assert c.score == pytest.approx(np.mean(np.maximum(c.members, 0.5)), rel=1e-12)


@pytest.mark.parametrize("robust_budget", [32, 40, 57])
def test_a_screened_robust_stage_keeps_its_budget(robust_budget):
    problem = problem_from_string(_screened(robust_budget))
    out = fold_search(problem, StandIn(), StandIn(), progress=False)
    robust = out.history.of_stage("robust")
    assert 0 < sum(e.runs for e in robust) <= robust_budget
    # near a fold but cut for the budget: never ranked above one that ran on every cloth
    cut = [e for e in robust if e.extra.get("screened") == "budget"]
    assert all(e.runs == 1 and e.score >= 2.0 for e in cut)


def test_a_budget_below_one_generation_is_refused():
    problem = problem_from_string(
        SEARCH.replace(
            "trials = 0", "trials = 0\nrobust = 3\nrobust_fresh = false\nrobust_budget = 20"
        )
    )
    with pytest.raises(ProblemError, match="less than one generation"):
        fold_search(problem, StandIn(), StandIn(), progress=False)
    problem = problem_from_string(SEARCH.replace("budget = 150", "budget = 5"))
    with pytest.raises(ProblemError, match="less than one generation"):
        fold_search(problem, StandIn(), StandIn(), progress=False)


def test_resume_with_a_larger_budget_confirms_the_new_best(tmp_path):
    small = problem_from_string(
        SEARCH.replace("budget = 150", "budget = 24").replace("trials = 0", "trials = 2")
    )
    large = problem_from_string(
        SEARCH.replace("budget = 150", "budget = 120").replace("trials = 0", "trials = 2")
    )
    path = tmp_path / "evaluations.jsonl"
    first = fold_search(small, StandIn(), StandIn(), History(path), progress=False)
    fresh = fold_search(large, StandIn(), StandIn(), progress=False)
    ex = StandIn()
    resumed = fold_search(large, ex, ex, History.load(path), progress=False)
    assert np.array_equal(resumed.best_params, fresh.best_params)
    assert resumed.best.score == fresh.best.score < first.best.score
    assert len(resumed.trials) == 2 and all(_same_unit(e, resumed.best) for e in resumed.trials)
    # nothing run twice: the new search runs, the new confirmations and trials only
    assert ex.calls == resumed.runs_this_call
    assert History.load(path).runs == first.history.runs + resumed.runs_this_call


def _same_unit(a, b) -> bool:
    return np.allclose(a.unit, b.unit, atol=1e-12)


def test_the_start_is_the_first_candidate():
    problem = problem_from_string(SEARCH.replace("budget = 150", "budget = 16"))
    family = family_of(problem)
    near = family.to_unit([-0.1, 0.7, 0.3, 0.9, -0.8, 0.6, 0.3, 0.5])  # near the optimum
    ex = StandIn()
    out = fold_search(problem, ex, ex, x0=near, progress=False)
    first = out.history.find("search", 0)
    assert np.allclose(first.unit, near, atol=1e-12)


def test_start_from_an_earlier_fold(tmp_path):
    problem = problem_from_string(SEARCH)
    family = family_of(problem)
    params = [-0.1, 0.7, 0.3, 0.9, -0.8, 0.6, 0.3, 0.5]
    folder = tmp_path / "earlier"
    folder.mkdir()
    best = {"params": dict(zip(PARAMETERS, params, strict=True))}
    (folder / "fold.json").write_text(json.dumps({"best": best}))
    assert np.allclose(family.from_unit(start_from(family, folder)), params)
    assert np.allclose(start_from(family, folder / "fold.json"), start_from(family, folder))
    with pytest.raises(DataError, match="cannot read"):
        start_from(family, tmp_path / "missing")
    (folder / "fold.json").write_text('{"best": {}}')
    with pytest.raises(DataError, match="best.params"):
        start_from(family, folder)
    best["params"]["wrist_end_rad"] = 99.0  # another problem's range
    (folder / "fold.json").write_text(json.dumps({"best": best}))
    with pytest.raises(DataError, match="wrist_end_rad = 99.0 is not within"):
        start_from(family, folder)


def test_foldopt_fold_refuses_a_start_it_cannot_read(tmp_path, capsys):
    from foldopt.cli import main

    problem = tmp_path / "tiny.toml"
    problem.write_text(TINY)
    out = tmp_path / "o"
    code = main(["fold", str(problem), "-o", str(out), "--start", str(tmp_path / "nope"), "-q"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and "start" in err[0]
    assert not out.exists()
    # a bad start in the problem file: refused before an earlier search's records are touched
    out.mkdir()
    (out / "evaluations.jsonl").write_text("")
    problem.write_text(TINY.replace("[search]\n", "[search]\nstart = {slider_end_m = 0.1}\n"))
    assert main(["fold", str(problem), "-o", str(out), "--workers", "0", "-q"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[search] start" in err[0] and "lacks" in err[0]
    assert [p.name for p in out.iterdir()] == ["evaluations.jsonl"]


def test_a_start_motion_in_the_problem_file():
    params = dict(zip(PARAMETERS, [-0.1, 0.7, 0.3, 0.9, -0.8, 0.6, 0.3, 0.5], strict=True))
    table = "start = {" + ", ".join(f"{k} = {v}" for k, v in params.items()) + "}\n"
    problem = problem_from_string(SEARCH.replace("budget = 150\n", "budget = 8\n" + table))
    assert dict(problem.search.start) == params
    hash(problem.search)  # frozen settings stay hashable
    out = fold_search(problem, StandIn(), StandIn(), progress=False)
    first = out.history.find("search", 0)
    assert np.allclose(family_of(problem).from_unit(first.unit), list(params.values()))
    lacking = "start = {" + ", ".join(f"{k} = {v}" for k, v in list(params.items())[:7]) + "}\n"
    bad = problem_from_string(SEARCH.replace("budget = 150\n", "budget = 8\n" + lacking), "p.toml")
    with pytest.raises(ProblemError, match=r"p.toml: \[search\] start: .* lacks wrist_timing"):
        fold_search(bad, StandIn(), StandIn(), progress=False)
    with pytest.raises(ProblemError, match=r"\[search\] start: must be a table"):
        problem_from_string(SEARCH.replace("budget = 150\n", 'start = "fast"\n'))


@pytest.mark.parametrize(
    "name",
    [
        "fold.toml",
        "fold_robust.toml",
        "fold_small.toml",
        "fold_batch.toml",
        "fold_small_batch.toml",
        "fold_long_batch.toml",
    ],
)
def test_the_shipped_fold_problems_load_and_their_start_fits(name):
    from pathlib import Path

    from foldopt import load_problem
    from foldopt.foldsearch import start_point

    problem = load_problem(Path(__file__).parents[2] / "problems" / name)
    assert problem.fold.goal == "capture"
    family = family_of(problem)
    x0 = start_point(problem, family)  # a start beyond this problem's limits is an error
    assert x0.shape == (8,) and np.all((x0 >= 0) & (x0 <= 1))
    if problem.search.start is not None:  # given in the file: the very motion, not a clipped one
        given = dict(problem.search.start)
        assert np.allclose(family.from_unit(x0), [given[k] for k in PARAMETERS])


def test_the_search_cloth_is_what_search_grid_and_timestep_change():
    judge = "[physics]\ngrid = [8, 8]\ntimestep = 0.0005\n"
    same = problem_from_string(SEARCH + "grid = [8, 8]\n" + judge)
    assert search_cloth(same) == {}  # the search runs on the judge itself: nothing re-run
    step = problem_from_string(SEARCH + "grid = [8, 8]\ntimestep = 0.001\n" + judge)
    assert step.search.timestep_s == 0.001
    assert search_cloth(step) == {"timestep_s": 0.001}
    both = problem_from_string(SEARCH + "grid = [6, 6]\ntimestep = 0.001\n" + judge)
    assert search_cloth(both) == {"grid": (6, 6), "timestep_s": 0.001}
    assert PhysicsExecutor(search_cloth(both)).settings_for(both).timestep_s == 0.001
    with pytest.raises(ProblemError, match=r"p.toml: \[search\] timestep: must be positive"):
        problem_from_string(SEARCH + "timestep = -0.001\n", "p.toml")


# ---------------------------------------------------------------------- robust on fresh draws
class FragileStandIn(StandIn):
    """Two folds: a fragile one at slider end -0.1 m (5 mm from the grasp line on the nominal
    cloth, but 0.5 m farther per unit of mass change: caught only when the mass is within 5 %
    of nominal, a quarter of the perturbation set's draws), and a robust one at slider end
    +0.1 m (15 mm on every cloth); both wide (0.3 m per m of slider end, 0.03 m per rad of
    wrist end from -0.8 rad). The nominal search finds the fragile one (its score 1/6 against
    1/2); the expected success prefers the robust one (100 % against 25 %)."""

    FRAGILE, ROBUST = -0.1, 0.1

    def execute(self, problem, traj) -> Execution:
        self.calls += 1
        self.trajectories.append(traj)
        s_end, w_end = traj.q[-1, 0], traj.q[-1, 1]
        mass = problem.physics.mass_kg / 0.03
        wrist = 0.03 * abs(w_end - self.OPT[1])
        fragile = 0.005 + 0.3 * abs(s_end - self.FRAGILE) + wrist + 0.5 * abs(mass - 1.0)
        robust = 0.015 + 0.3 * abs(s_end - self.ROBUST) + wrist
        miss = min(fragile, robust)
        T = traj.duration_s
        t = np.r_[traj.t, T + np.arange(1, 301) * 1e-3]
        z = np.maximum(miss, 0.15 - 0.5 * np.clip(t - T, 0, None))
        cloth, hands = edge_cloth(np.column_stack([0 * t, 0 * t, z]))
        return Execution(t, cloth, hands, traj.t.size - 1, "stand-in", "model", 0.0)


FRESH = SEARCH.replace("budget = 150", "budget = 80").replace(
    "trials = 0",
    "trials = 40\nrobust = 4\nrobust_budget = 400\nrobust_sigma = 0.3\nrestarts = 2\n"
    "confirm_draws = 12",
)


def test_the_robust_search_on_fresh_draws_finds_the_robust_fold():
    problem = problem_from_string(FRESH)
    ex = FragileStandIn()
    out = fold_search(problem, ex, ex, progress=False)
    search_best = min(
        (e for e in out.history.of_stage("search") if e.status == "ok"), key=lambda e: e.score
    )
    assert abs(search_best.params["slider_end_m"] - FragileStandIn.FRAGILE) < 0.05
    # the result is the robust fold, and its success rate on fresh trials is that fold's
    assert abs(out.best_params[0] - FragileStandIn.ROBUST) < 0.05
    assert out.robustness["success_rate"] == 1.0 and out.robustness["trials"] == 40
    assert out.robustness["engine"] == {"name": "FragileStandIn"}
    robust = out.history.of_stage("robust")
    assert sum(e.runs for e in robust) <= 400
    # every generation of every restart had its own draws, recorded with its evaluations
    seeds = {}
    for e in robust:
        seeds.setdefault((e.extra["restart"], e.generation), set()).add(e.extra["draws_seed"])
    assert {r for r, _ in seeds} == {0, 1} and all(len(s) == 1 for s in seeds.values())
    assert len({next(iter(s)) for s in seeds.values()}) == len(seeds) > 4
    # the incumbent is run again in later generations: some motion is scored several times
    units = [e.unit for e in robust if e.status == "ok"]
    assert max(sum(np.allclose(u, v, atol=1e-9) for v in units) for u in units) >= 3
    # the winner was chosen on new draws: the confirmations ran (none taken over)
    conf = out.history.of_stage("confirm")
    assert conf and all(e.runs == 1 + 12 and "taken_over_from" not in e.extra for e in conf)
    # the search's start (its first candidate, not among the best) was confirmed beside them
    start = out.history.of_stage("search")[0].unit
    assert len(conf) == problem.search.confirm + 1
    assert sum(np.allclose(e.unit, start, atol=1e-12) for e in conf) == 1
    assert not np.allclose(out.best.unit, start)  # and lost to the robust fold
    lim = problem.robot.limits
    assert all(check_limits(tr, lim).ok for tr in ex.trajectories)


@pytest.mark.parametrize(
    "line, key",
    [
        ("restarts = 0", "restarts"),
        ("cross_check = -1", "cross_check"),
        ("confirm_draws = 0", "confirm_draws"),
        ("robust_fresh = 1", "robust_fresh"),
        ("robust_cap = 0.9", "robust_cap"),
        ('family = "flick"', "family"),
    ],
)
def test_bad_robust_search_keys_are_one_line_errors_naming_the_key(line, key):
    with pytest.raises(ProblemError, match=rf"\[search\] {key}") as err:
        problem_from_string(SEARCH.replace("trials = 0", f"trials = 0\n{line}"))
    assert "\n" not in str(err.value)


def test_a_robust_search_on_fresh_draws_resumes_to_the_same_result(tmp_path):
    problem = problem_from_string(FRESH.replace("robust_budget = 400", "robust_budget = 120"))
    ex = FragileStandIn()
    whole = fold_search(problem, ex, ex, progress=False)
    path = tmp_path / "evaluations.jsonl"

    class Interrupted(FragileStandIn):
        def execute(self, problem, traj):
            if self.calls >= 150:  # within the robust stage
                raise KeyboardInterrupt
            return super().execute(problem, traj)

    first = Interrupted()
    with pytest.raises(KeyboardInterrupt):
        fold_search(problem, first, first, History(path), progress=False)
    done = History.load(path)
    # a candidate is recorded when all its cloths have run: at most one was cut short
    recorded = done.runs
    assert 150 - 5 < recorded <= 150
    second = FragileStandIn()
    resumed = fold_search(problem, second, second, done, progress=False)
    assert second.calls == whole.history.runs - recorded  # nothing recorded is run again
    np.testing.assert_array_equal(resumed.best_params, whole.best_params)
    assert resumed.robustness == whole.robustness
    # resumed once more when all is done: nothing runs, the start's confirmation included
    third = FragileStandIn()
    again = fold_search(problem, third, third, History.load(path), progress=False)
    assert third.calls == 0 and again.robustness == whole.robustness
    start = whole.history.of_stage("search")[0].unit
    assert any(np.allclose(e.unit, start) for e in again.history.of_stage("confirm"))


def test_the_cross_check_runs_the_first_trials_on_its_own_executor():
    problem = problem_from_string(FRESH.replace("trials = 40", "trials = 10\ncross_check = 4"))
    ex, other = FragileStandIn(), FragileStandIn()
    out = fold_search(problem, ex, ex, progress=False, cross_executor=other)
    assert other.calls == 4 and out.cross_check["trials"] == 4
    trial = [e.params for e in out.trials[:4]]
    assert [e.params for e in out.cross_trials] == trial  # the same draws
    assert out.cross_check["success_rate"] == 1.0


def test_the_dask_path_equals_the_serial_one_on_fresh_draws():
    from foldopt.execution import local_cluster

    text = TINY.replace(
        "trials = 2", "trials = 2\nrobust = 1\nrobust_budget = 8\nconfirm_draws = 1"
    )
    problem = problem_from_string(text)

    def search(runner):
        coarse = PhysicsExecutor({"grid": (3, 3)}, runner=runner)
        return fold_search(problem, coarse, PhysicsExecutor(runner=runner), progress=False)

    a = search(Runner.serial())
    with local_cluster(2) as client:
        b = search(Runner(client=client))
    key = sorted((e.stage, e.index, e.score, e.unit) for e in a.history.evaluations)
    assert key == sorted((e.stage, e.index, e.score, e.unit) for e in b.history.evaluations)
    assert any(e.stage == "robust" for e in a.history.evaluations)
    assert a.robustness == b.robustness


def test_the_cross_check_is_mujoco_at_its_default_step_unless_the_judge_is():
    from foldopt.foldsearch import search

    on = SEARCH.replace("trials = 0", "trials = 4\ncross_check = 2")
    assert search.cross_check_cloth(problem_from_string(on)) is None  # the judge is MuJoCo
    batch = problem_from_string(on + '[physics]\nengine = "batch"\nprecision = "float32"\n')
    want = {"engine": "mujoco", "timestep_s": 0.0005, "precision": "float64"}
    assert search.cross_check_cloth(batch) == want
    finer = problem_from_string(on + "[physics]\ntimestep = 0.00025\n")
    assert search.cross_check_cloth(finer) == want
    assert search.cross_check_cloth(problem_from_string(SEARCH)) is None  # none asked


def test_a_restart_budget_below_one_generation_is_refused():
    text = FRESH.replace("robust_budget = 400", "robust_budget = 60")  # 30 each; 8 x 5 = 40
    with pytest.raises(ProblemError, match=r"30 for each of 2 restarts.*one generation"):
        fold_search(problem_from_string(text), FragileStandIn(), FragileStandIn(), progress=False)


def test_restarts_start_from_folds_and_from_the_best_again_when_fewer():
    from foldopt.foldsearch.robust import _starts

    def ev(i, score, graspable):
        unit = (i / 10,) * 8
        cap = {"graspable": graspable}
        return Evaluation(i, "search", 0, unit, {}, "ok", score, 1, capture=cap)

    fold, other_fold, miss = ev(1, 0.8, True), ev(2, 0.9, True), ev(3, 1.1, False)
    ranked = [fold, ev(1, 0.8, True), miss, other_fold]  # a repeat of the best is one
    starts = _starts(ranked, 3)
    assert [s[0] for s in starts] == [0.1, 0.2, 0.1]  # the second fold, the best again; no miss
    assert [s[0] for s in _starts([fold, miss], 2)] == [0.1, 0.1]
    assert [s[0] for s in _starts([miss, ev(4, 2.0, False)], 2)] == [0.3, 0.4]  # no fold


def test_the_robust_score_is_the_floored_and_capped_mean():
    from foldopt.foldsearch.runner import robust_score

    scores = [0.2, 0.9, 1.4, 6.0]  # a hit with a margin, a hit, a near miss, a far miss
    assert robust_score(scores) == pytest.approx((0.5 + 0.9 + 1.4 + 6.0) / 4)
    assert robust_score(scores, 2.0) == pytest.approx((0.5 + 0.9 + 1.4 + 2.0) / 4)
    # capped, two hits and two far misses rank above one hit and three near misses
    assert robust_score([0.8, 0.8, 9.0, 9.0], 1.5) < robust_score([0.8, 1.4, 1.4, 1.4], 1.5)
    assert robust_score([0.8, 0.8, 9.0, 9.0]) > robust_score([0.8, 1.4, 1.4, 1.4])
    problem = problem_from_string(SEARCH.replace("trials = 0", "trials = 0\nrobust_cap = 2.5"))
    assert problem.search.robust_cap == 2.5
