"""Executors: physics, the model as a stand-in, and recorded trials behind one interface."""

from __future__ import annotations

import numpy as np
import pytest

from foldopt import (
    DataError,
    FoldoptError,
    PhysicsError,
    ProblemError,
    Trajectory,
    problem_from_string,
)
from foldopt import simulate as model_simulate
from foldopt.execution import (
    Execution,
    Executor,
    ModelExecutor,
    PhysicsExecutor,
    RecordedExecutor,
    Runner,
)
from foldopt.identify import write_markers
from foldopt.physics import simulate_cloth
from foldopt.simulate import grasp_trajectory

from ..helpers import SWING_TOML, swing


@pytest.fixture(scope="module")
def problem():
    return problem_from_string(SWING_TOML)


def shifted(traj: Trajectory, slider_m: float) -> Trajectory:
    """The same motion with both sliders moved by ``slider_m`` (m) throughout."""
    q = traj.q.copy()
    q[:, [0, 2]] += slider_m
    return Trajectory(traj.t, q)


@pytest.mark.parametrize("kind", ["physics", "model", "recorded"])
def test_every_executor_keeps_the_interface(kind, problem, recording):
    """The contract the loops rely on, for each executor alike: ``execute_many`` answers every
    trajectory in input order, a failing one as its entry's FoldoptError (the others complete),
    ``on_done`` hears of each index once; ``execute`` gives the stop at T and raises what
    ``execute_many`` returns as an entry."""
    path, _, _ = recording
    ex: Executor = {
        "physics": lambda: PhysicsExecutor(runner=Runner.serial()),
        "model": lambda: ModelExecutor({"lam": 1.2 * problem.cloth.lam_s_per_m}),
        "recorded": lambda: RecordedExecutor(path),
    }[kind]()
    good = swing()
    bad = Trajectory(good.t, np.full_like(good.q, 10.0))  # beyond every joint's range
    heard = []
    out = ex.execute_many(problem, [bad, good, bad], on_done=lambda n, e: heard.append(n))
    assert sorted(heard) == [0, 1, 2]
    assert isinstance(out[0], FoldoptError) and isinstance(out[2], FoldoptError)
    assert isinstance(out[1], Execution)
    one = ex.execute(problem, good)
    assert one.t[one.stop_index] == pytest.approx(good.t[-1], abs=1e-9)
    assert np.array_equal(one.cloth, out[1].cloth, equal_nan=True)
    with pytest.raises(FoldoptError):
        ex.execute(problem, bad)


def test_physics_executor_is_the_engine_run(problem):
    traj = swing()
    ex = PhysicsExecutor(runner=Runner.serial())
    run = ex.execute(problem, traj)
    hands = grasp_trajectory(problem, traj)
    dt = float(np.median(np.diff(traj.t)))  # verify's sample step, 1 ms to rounding
    direct = simulate_cloth(
        6,
        6,
        0.03,
        traj.t,
        hands,
        settings=problem.physics,
        horizon_s=0.05,
        sample_dt_s=dt,
    )
    assert isinstance(run, Execution) and run.engine == "mujoco" and run.source == "physics"
    assert np.array_equal(run.cloth, direct.cloth) and np.array_equal(run.t, direct.t)
    assert run.stop_index == 100 and run.stop_time_s == pytest.approx(0.1, abs=1e-12)
    assert run.t[-1] == pytest.approx(0.15, abs=1e-12)  # the fold horizon after the stop
    # the grasp timing of the execution is the one read off the run after the stop
    assert run.fold(0.03).min_distance_m == pytest.approx(
        np.linalg.norm(run.cloth[100:, -1, :, None] - run.hands[100:, None], axis=-1).min(),
        abs=1e-3,  # the refined minimum lies between samples, within a sample's motion of it
    )


@pytest.mark.parametrize("engine", ["mujoco", "springs", "batch"])
def test_keep_from_stop_is_the_run_from_its_stop(problem, engine):
    """``keep_from_stop`` sends back the fold phase of the same run: the full run's samples
    from the stop on, the stop its first (so a fold search measures the same fold)."""
    traj = swing()
    full = PhysicsExecutor(engine=engine, runner=Runner.serial())
    ran, cut = full.execute(problem, traj), full.but(keep_from_stop=True).execute(problem, traj)
    k = ran.stop_index
    assert cut.stop_index == 0 and cut.t[0] == pytest.approx(traj.t[-1], abs=1e-9)
    assert np.array_equal(cut.t, ran.t[k:]) and np.array_equal(cut.hands, ran.hands[k:])
    assert np.array_equal(cut.cloth, ran.cloth[k:])
    folds = cut.fold(0.03), ran.fold(0.03)
    assert np.array_equal(folds[0].distance_m, folds[1].distance_m)
    assert folds[0].grasp_time_s == folds[1].grasp_time_s


def test_physics_executor_overrides_and_errors(problem):
    traj = swing()
    stiff = PhysicsExecutor(settings={"bending_stiffness": 1e-3}, runner=Runner.serial())
    assert stiff.settings_for(problem).bending_stiffness == 1e-3
    uneven = Trajectory(np.append(traj.t[:-1], 0.1005), traj.q)
    soft, bad = PhysicsExecutor(runner=Runner.serial()).execute_many(problem, [traj, uneven])
    (stiffer,) = stiff.execute_many(problem, [traj])
    assert isinstance(bad, PhysicsError) and "uniformly sampled" in str(bad)
    # a cloth 100 times stiffer in bending swings otherwise: the runs part
    assert np.abs(soft.cloth - stiffer.cloth).max() > 1e-4
    with pytest.raises(PhysicsError, match="unknown physics setting\\(s\\) stiffness"):
        PhysicsExecutor(settings={"stiffness": 1.0})
    with pytest.raises(PhysicsError, match="ensemble must be an integer >= 1"):
        PhysicsExecutor(ensemble=0)
    with pytest.raises(PhysicsError, match="timestep_s must be a finite number > 0"):
        PhysicsExecutor(settings={"timestep_s": -1.0}).execute(problem, traj)


def test_physics_executor_ensemble(problem):
    ex = PhysicsExecutor(ensemble=2, perturb_m=1e-6, seed=5, runner=Runner.serial())
    run = ex.execute(problem, swing())
    assert len(run.members) == 2 and run.members[0].cloth is run.cloth
    assert not np.array_equal(run.members[0].cloth, run.members[1].cloth)
    # 1e-6 m after the settle: the members are far closer to each other than a link (3 cm)
    assert np.abs(run.members[0].cloth - run.members[1].cloth).max() < 1e-3


def test_model_executor_is_the_changed_model(problem):
    traj = swing()
    same = ModelExecutor().execute(problem, traj)
    nominal = model_simulate(problem, traj)
    assert np.array_equal(same.cloth, nominal.cloth) and same.stop_index == nominal.stop_index
    lam = 1.3 * problem.cloth.lam_s_per_m
    changed = ModelExecutor({"lam": lam, "sag": 0.2})
    other = changed.execute(problem, traj)
    # the same cloth as a problem file that says so itself
    written = problem_from_string(
        SWING_TOML.replace("link = 0.03", f"link = 0.03\nlam = {lam!r}\nsag = 0.2")
    )
    expected = model_simulate(written, traj)
    assert np.array_equal(other.cloth, expected.cloth)
    assert np.abs(other.cloth - nominal.cloth).max() > 1e-3  # a different cloth, not a copy
    assert np.array_equal(other.hands, nominal.hands)  # the same hands
    assert problem.cloth.sag == 0.0  # the problem itself is untouched
    with pytest.raises(ProblemError, match="unknown model parameter\\(s\\) rows"):
        ModelExecutor({"rows": 3})


@pytest.fixture(scope="module")
def recording(problem, tmp_path_factory):
    """A "recorded trial" of swing(): the model with a larger lambda, at 1 kHz, 2 rows of
    markers (the grasped edge's neighbours and the free edge) beside the corners."""
    folder = tmp_path_factory.mktemp("trial")
    trial = ModelExecutor({"lam": 1.2 * problem.cloth.lam_s_per_m}).execute(problem, swing())
    path = folder / "trial.csv"
    joints = [(i, j) for i in (2, 6) for j in range(1, 7)]
    write_markers(path, trial.t, trial.cloth, joints=joints)
    return path, trial, joints


def test_recorded_executor_reads_the_trial(problem, recording):
    path, trial, joints = recording
    rec = RecordedExecutor(path).execute(problem, swing())
    assert rec.engine == "recorded" and rec.source == str(path)
    assert rec.stop_index == 100 and rec.stop_time_s == pytest.approx(0.1, abs=1e-12)
    marked = np.zeros((6, 6), bool)
    for i, j in joints + [(1, 1), (1, 6)]:
        marked[i - 1, j - 1] = True
    # written with 10 significant digits: positions below 1 m come back within 1e-10 m
    assert np.allclose(rec.cloth[:, marked], trial.cloth[:, marked], rtol=0, atol=1e-10)
    assert np.isnan(rec.cloth[:, ~marked]).all()
    assert rec.fold(0.03).min_distance_m == pytest.approx(trial.fold(0.03).min_distance_m, abs=1e-9)


def test_recorded_executor_checks_the_hands(problem, recording, tmp_path):
    path, trial, _ = recording
    ex = RecordedExecutor(path)
    near = shifted(swing(), 1e-3)  # a 1 mm tracking error: within the 2 mm tolerance
    assert ex.execute(problem, near).source == str(path)
    far = shifted(swing(), 5e-3)
    dev = np.linalg.norm(grasp_trajectory(problem, far) - trial.hands[:101], axis=-1).max()
    with pytest.raises(
        DataError, match=f"{path.name}: recorded hands deviate .* by {dev * 1e3:.2f} mm"
    ):
        ex.execute(problem, far)
    # several recordings: each trajectory gets the one that matches, else a DataError entry
    other = tmp_path / "other.csv"
    moved = ModelExecutor().execute(problem, far)
    write_markers(other, moved.t, moved.cloth)
    both = RecordedExecutor([path, other])
    a, b = both.execute_many(problem, [swing(), far])
    assert (a.source, b.source) == (str(path), str(other))
    (miss,) = both.execute_many(problem, [shifted(swing(), 2.5e-3)])
    assert isinstance(miss, DataError) and "closest of 2 recordings" in str(miss)
    short = tmp_path / "short.csv"
    write_markers(short, trial.t[:60], trial.cloth[:60])
    with pytest.raises(DataError, match="short.csv: the recording ends at 0.0590 s"):
        RecordedExecutor(short).execute(problem, swing())
    with pytest.raises(DataError, match="cannot read marker file"):
        RecordedExecutor(tmp_path / "missing.csv").execute(problem, swing())
