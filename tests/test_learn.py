"""Learning a fold from trials (foldopt.learn, ``foldopt refine FOLD_OUT/ --markers``): the trial
measured from its markers, refused when it is not a trial of the motion, the physics calibrated
on every trial so far, the folder kept as it was when an update fails."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from foldopt import DataError, ProblemError, api, problem_from_string
from foldopt.execution import PhysicsExecutor, Runner
from foldopt.foldsearch import PARAMETERS, family_of, goal_of
from foldopt.foldsearch.capture import capture_of_execution
from foldopt.identify import write_markers
from foldopt.learn import LearnSettings, calibrated, measure_trial, motion_params
from foldopt.trajectory import read_trajectory, write_trajectory

FOLD = """
[cloth]
rows = 6
cols = 6
link = 0.05
lam = 1.0
[motion]
duration = "free"
min = 0.15
max = 0.4
[start]
grasp = [0.2, -0.2]
[fold]
goal = "capture"
horizon = 0.1
[physics]
settle = 0.1
[search]
population = 4
grid = [6, 6]
"""

#: The hidden cloth of the stand-in: the membrane 60 % stiffer than the problem says. The
#: stand-in is the batch engine's own cloth (the calibration's), so that the fit can recover
#: it exactly: MuJoCo at its 0.5 ms step is 13 mm RMS from the converged cloth on this fast
#: motion, more than the membrane changes it (benchmarks/learn_standin.py runs the loop
#: against MuJoCo at 0.25 ms on another mesh).
HIDDEN = 1.6


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """The problem, two motions of its family, and a recorded trial of the first on the
    stand-in (the membrane HIDDEN times the problem's), through the fold phase."""
    problem = problem_from_string(FOLD)
    fam = family_of(problem)
    params = fam.from_unit(np.full(fam.dimension, 0.5))
    other = fam.from_unit(np.r_[np.full(fam.dimension - 1, 0.5), 0.9])
    traj = fam.trajectory(params).with_grasp(problem.robot)
    standin = replace(
        problem,
        physics=replace(
            problem.physics,
            membrane_stiffness=HIDDEN * problem.physics.membrane_stiffness,
            engine="batch",
        ),
    )
    run = PhysicsExecutor(runner=Runner.serial()).execute(standin, traj)
    folder = tmp_path_factory.mktemp("trials")
    trial = folder / "trial.csv"
    write_markers(trial, run.t, run.cloth)
    return problem, fam, params, other, traj, run, trial


def test_a_trial_is_measured_from_its_markers_as_the_physics_measures_its_run(case):
    problem, _, _, _, traj, run, trial = case
    _, got = measure_trial(problem, traj, trial)
    want = capture_of_execution(run, goal_of(problem))
    # the markers keep 10 significant digits (0.1 um here)
    assert got.closest_m == pytest.approx(want.closest_m, abs=1e-6)
    assert got.speed_mps == pytest.approx(want.speed_mps, rel=1e-3)
    assert got.graspable == want.graspable


def test_a_trial_of_another_motion_or_without_its_fold_phase_is_refused(case, tmp_path):
    problem, fam, _, other, traj, run, trial = case
    with pytest.raises(DataError, match=r"trial\.csv: recorded hands deviate"):
        measure_trial(problem, fam.trajectory(other).with_grasp(problem.robot), trial)
    short = tmp_path / "short.csv"
    stop = run.stop_index
    write_markers(short, run.t[: stop + 20], run.cloth[: stop + 20])
    with pytest.raises(
        DataError, match=r"short\.csv: the trial ends .* before the end of the fold"
    ):
        measure_trial(problem, traj, short)


def test_the_calibrated_cloth_is_centred_on_the_fit_and_as_wide_as_its_intervals():
    problem = problem_from_string(FOLD)

    class Fit:
        values = {"membrane_stiffness": 3000.0, "damping": 2e-4, "bending_stiffness": 9e-5}
        intervals = {
            "membrane_stiffness": (2700.0, 3600.0),
            "damping": (1e-4, 4e-4),
            "bending_stiffness": (1e-6, 1e-3),
        }
        identified = {"membrane_stiffness": True, "damping": True, "bending_stiffness": False}

    cal = calibrated(problem, Fit(), LearnSettings(), seed=5)
    assert cal.physics.membrane_stiffness == 3000.0 and cal.physics.damping == 2e-4
    # a value the trials do not determine stays the problem's, its range too
    assert cal.physics.bending_stiffness == problem.physics.bending_stiffness
    assert cal.physics.engine == "batch"
    assert cal.perturb.membrane == pytest.approx((0.9, 1.2))
    # the factors the fit does not determine keep the problem's ranges
    assert cal.perturb.mass == problem.perturb.mass
    assert cal.perturb.bending == problem.perturb.bending
    assert cal.search.seed == 5 and cal.search.robust_fresh and cal.search.cross_check == 0
    with pytest.raises(ProblemError, match="margin"):
        LearnSettings(margin=1.5)


def _fold_folder(path: Path, problem_text: str, traj, params) -> Path:
    path.mkdir()
    (path / "problem.toml").write_text(problem_text)
    write_trajectory(traj, path / "trajectory.csv")
    (path / "plan.json").write_text(json.dumps({"method": "fold", "problem": "problem.toml"}))
    best = {"params": dict(zip(PARAMETERS, map(float, params), strict=True))}
    (path / "fold.json").write_text(json.dumps({"best": best}))
    return path


SMALL = LearnSettings(
    fit=("membrane_stiffness",),
    fit_budget=24,
    search_budget=4,
    robust_budget=24,
    draws=2,
    trials=4,
    confirm_draws=2,
)


def test_an_update_recovers_the_hidden_cloth_and_the_folder_keeps_every_trial(case, tmp_path):
    problem, fam, params, other, traj, run, trial = case
    folder = _fold_folder(tmp_path / "fold", FOLD, traj, params)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    # a trial of another motion: refused, the folder as it was
    wrong = tmp_path / "wrong.csv"
    moved = PhysicsExecutor(runner=Runner.serial()).execute(
        problem, fam.trajectory(other).with_grasp(problem.robot)
    )
    write_markers(wrong, moved.t, moved.cloth)
    with pytest.raises(DataError, match="wrong.csv"):
        api.learn_fold_folder(folder, wrong, Runner.serial(), SMALL, progress=False)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    # the stand-in's trial: the membrane recovered (the truth within the interval)
    update = api.learn_fold_folder(folder, trial, Runner.serial(), SMALL, progress=False)
    truth = HIDDEN * problem.physics.membrane_stiffness
    lo, hi = update.calibration.intervals["membrane_stiffness"]
    assert lo <= truth <= hi
    assert update.calibration.values["membrane_stiffness"] == pytest.approx(truth, rel=0.05)
    summary = json.loads((folder / "fold.json").read_text())
    assert [e["markers"] for e in summary["trials"]] == ["trial-001.csv"]
    # the same recording again: refused (it would count twice), the folder as it was
    written = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    with pytest.raises(DataError, match="the same recording as trial 1"):
        api.learn_fold_folder(folder, trial, Runner.serial(), SMALL, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == written
    # a new search into the folder would replace its recorded trials: refused
    with pytest.raises(ProblemError, match="holds recorded trials"):
        api.fold_to_folder(folder / "problem.toml", folder)
    assert (folder / "trials" / "trial-001.csv").read_bytes() == trial.read_bytes()
    entry = summary["trials"][0]
    assert entry["graspable"] == update.entry["graspable"]
    assert motion_params(entry["motion"]) == pytest.approx(params)
    # the decision: kept unless the best leads by the margin (a graspable trial) or at all
    lead = (
        -1.0
        if update.best is None
        else update.best["success_rate"] - update.current["success_rate"]
    )
    need = SMALL.margin if entry["graspable"] else 1e-12
    assert update.kept == (lead < need)
    assert motion_params(summary["learning"]["params"]) == pytest.approx(update.params)
    # a second trial, of the motion now in the folder: the calibration sees both trials
    now = read_trajectory(folder / "trajectory.csv")
    standin = replace(
        problem, physics=replace(problem.physics, membrane_stiffness=truth, engine="batch")
    )
    again = PhysicsExecutor(perturb_m=1e-6, seed=2, runner=Runner.serial()).execute(standin, now)
    second = tmp_path / "second.csv"
    write_markers(second, again.t, again.cloth)
    update2 = api.learn_fold_folder(folder, second, Runner.serial(), SMALL, progress=False)
    assert len(update2.calibration.sources) == 2
    summary = json.loads((folder / "fold.json").read_text())
    assert [e["index"] for e in summary["trials"]] == [1, 2]
    assert (folder / "trials" / "trial-002.csv").read_bytes() == second.read_bytes()
    assert (folder / "learn.png").stat().st_size > 0
    lo, hi = update2.calibration.intervals["membrane_stiffness"]
    assert lo <= truth <= hi


def test_the_command_line_refuses_a_fold_folder_without_a_trial_or_with_a_wrong_one(case, tmp_path):
    import subprocess
    import sys

    problem, fam, params, other, traj, run, trial = case
    folder = _fold_folder(tmp_path / "fold", FOLD, traj, params)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    short = tmp_path / "short.csv"
    write_markers(short, run.t[: run.stop_index + 5], run.cloth[: run.stop_index + 5])
    for extra, message in (([], "give --markers"), (["--markers", str(short)], "short.csv")):
        res = subprocess.run(
            [sys.executable, "-m", "foldopt.cli", "refine", str(folder), "-q", *extra],
            capture_output=True,
            text=True,
        )
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 1 and len(lines) == 1, res.stderr
        assert lines[0].startswith("foldopt: error: ") and message in lines[0]
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_a_folder_of_the_return_family_is_read_with_its_parameters(tmp_path):
    """A fold folder whose problem searches ``pull-swing-return``: its motion is read by that
    family's eleven parameters, and a trajectory that is not that motion is refused."""
    from foldopt.learn_folder import _fold_folder_state

    text = FOLD + 'family = "pull-swing-return"\n'
    problem = problem_from_string(text)
    fam = family_of(problem)
    params = fam.from_unit(np.r_[np.full(8, 0.5), 0.3, 0.5, 0.25])
    traj = fam.trajectory(params).with_grasp(problem.robot)
    folder = _fold_folder(tmp_path / "fold", text, traj, params[:8])
    best = {"params": fam.named(params)}
    (folder / "fold.json").write_text(json.dumps({"best": best}))
    _, _, state = _fold_folder_state(folder)
    assert state.params == pytest.approx(params) and state.params.size == 11
    # the trajectory without the return is not the motion fold.json names
    no_return = fam.trajectory(np.r_[params[:8], params[4], 0.5, 0.0]).with_grasp(problem.robot)
    write_trajectory(no_return, folder / "trajectory.csv")
    with pytest.raises(DataError, match="not the motion"):
        _fold_folder_state(folder)
    # a summary that lacks a return parameter is refused
    del best["params"]["wrist_return_rad"]
    (folder / "fold.json").write_text(json.dumps({"best": best}))
    with pytest.raises(DataError, match="not a fold summary with the best motion"):
        _fold_folder_state(folder)
