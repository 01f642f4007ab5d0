"""Verification in physics: a plan's trajectory on the MuJoCo cloth, beside the model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from foldopt import PhysicsError, problem_from_string
from foldopt.api import solve_to_folder, verify_folder
from foldopt.cli import main
from foldopt.identify import fit_lambda, markers_from_cloth, read_markers

SMALL = """
[cloth]
rows = 6
cols = 6
link = 0.03
[motion]
duration = 0.2
[target]
shape = "arc"
center = [0.0, -0.05]
radius = 0.0955
start_deg = 90.0
end_deg = 0.0
[solver]
knots = 41
[fold]
horizon = 0.1
[physics]
settle = 0.2
"""


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan")
    path = folder / "small.toml"
    path.write_text(SMALL)
    solve_to_folder(path, folder / "out")
    return path, folder / "out"


def test_verify_writes_the_comparison(small_plan):
    problem_path, out = small_plan
    v = verify_folder(out)
    report = json.loads((out / "verify.json").read_text())
    assert report["engine"] == "mujoco" and report["version"]
    for key in (
        "physics_profile_rms_m",
        "model_vs_physics_rms_m",
        "fold",
        "settings",
        "physics_wall_time_s",
    ):
        assert key in report
    for side in ("physics", "model"):
        assert set(report["fold"][side]) >= {"grasp_time_s", "min_distance_m", "captured"}
    assert (out / "verify.png").exists()
    # the grasped corners follow the trajectory exactly, in physics as in the model
    K = v.model.stop_index + 1
    assert np.allclose(v.physics.cloth[:K, 0, 0], v.model.hands[:, 0], atol=1e-9)
    assert np.allclose(v.physics.cloth[:K, 0, -1], v.model.hands[:, 1], atol=1e-9)
    # at t = 0 both hang from the same corners: the settled physics cloth sags a little under
    # its weight (membrane 2000 N/m: strain ~ 0.03 kg * 9.81 / 2000 N/m ~ 1.5e-4 per link)
    assert v.error_over_time_m[0] < 5e-3
    # and they part as the hands move fast: the model is an approximation. Measured on this
    # 0.2 s motion: 24 mm RMS at the stop, 28 mm at most, 21 mm over the motion. They part by
    # far more than the settle's sag (tenfold), and stay within a third of the cloth's 15 cm
    # length (the model's chain hangs from the same hands and has the same links)
    err = v.error_over_time_m
    assert err[K - 1] > 10 * err[0]
    assert err.max() < (6 - 1) * 0.03 / 3
    # the figures are the RMS distances of the two clouds of joints, computed here anew
    per_time = np.sqrt(np.mean(np.sum((v.model.cloth - v.physics.cloth[:K]) ** 2, -1), (1, 2)))
    assert np.allclose(err, per_time, rtol=0, atol=1e-15)
    motion = float(np.sqrt(np.mean(per_time**2)))
    assert report["model_vs_physics_rms_m"]["motion_all_joints"] == pytest.approx(motion, abs=1e-15)
    assert report["model_vs_physics_rms_m"]["stop_all_joints"] == pytest.approx(
        per_time[-1], abs=1e-15
    )
    # physics covers the fold horizon after the stop
    assert v.physics.t[-1] == pytest.approx(v.model.stop_time_s + 0.1, abs=1e-9)
    # the terminal's side-by-side table holds the same figures
    lines = v.table().splitlines()
    assert lines[0].split() == ["model", "physics"]
    profile = next(line for line in lines if line.startswith("profile at the stop"))
    assert profile.endswith(f"{1e3 * v.physics_profile.rms_m:.1f} mm")
    closest = next(line for line in lines if line.startswith("fold: closest"))
    assert closest.endswith(f"{1e3 * v.physics_fold.min_distance_m:.1f} mm")
    assert f"{1e3 * v.model.fold.min_distance_m:.1f} mm" in closest


def test_exported_markers_feed_fit_lambda(small_plan, tmp_path):
    problem_path, out = small_plan
    markers = tmp_path / "markers.csv"
    v = verify_folder(out, problem_path, export_markers=markers)  # one physics run
    data = read_markers(markers, 6, 6)
    # the file holds the physics run: corners are the hands, other joints as simulated
    assert np.allclose(data.t, v.physics.t, atol=1e-9)
    assert np.allclose(data.hands[:, 0], v.physics.cloth[:, 0, 0], atol=1e-9)
    k, (i, j) = data.k[0], data.ij[0]
    assert np.allclose(data.xyz[0], v.physics.cloth[k, i - 1, j - 1], atol=1e-9)
    problem = problem_from_string(SMALL)
    fit = fit_lambda(problem, data)  # default window: while the hands move
    # the round trip loses nothing the fit sees: the same fit on the physics run in memory
    # (positions written to 10 significant digits, ~1e-10 m, against an interval ~0.6 s/m wide)
    direct = fit_lambda(problem, markers_from_cloth(v.physics.t, v.physics.cloth))
    assert fit.lam == pytest.approx(direct.lam, abs=1e-6)
    assert fit.samples_used == direct.samples_used and fit.samples_skipped == 0
    # physics has a best lambda, well inside the search range: the RMS over lambda falls from
    # both ends of the grid (measured: 82 and 38 mm) to a minimum (19 mm) inside it, and the
    # fit lies within one grid step of that minimum, between the ends' neighbours
    g = int(np.argmin(fit.grid_rms_m))
    assert 2 <= g <= len(fit.grid_lam) - 3
    assert fit.grid_rms_m[[0, -1]].min() > 1.5 * fit.grid_rms_m[g]
    assert fit.grid_lam[g - 1] <= fit.lam <= fit.grid_lam[g + 1]
    assert fit.lam_interval[0] < fit.lam < fit.lam_interval[1]


def test_verify_without_a_problem_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "trajectory.csv").write_text("t,slider_1,wrist_1,slider_2,wrist_2\n")
    assert main(["verify", str(tmp_path), "-q"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pass --problem" in err[0]
    assert not (tmp_path / "verify.json").exists()


def test_non_uniform_trajectory_is_refused_before_the_physics_runs(small_plan):
    from foldopt import Trajectory, load_problem
    from foldopt.verify import verify

    problem_path, out = small_plan
    problem = load_problem(problem_path)
    t = np.r_[np.arange(0, 101) / 1000.0, 0.1 + np.arange(1, 51) / 500.0]
    q = np.tile(np.array([[0.0, 0.5, 0.0, 0.5]]), (len(t), 1))
    with pytest.raises(PhysicsError, match="uniformly sampled"):
        verify(problem, Trajectory(t, q))


def test_hand_spacing_must_match_the_physics_cloth(small_plan):
    problem_path, out = small_plan
    wide = problem_path.parent / "wide.toml"
    wide.write_text(SMALL.replace("link = 0.03", "link = 0.03\nhand_spacing = 0.2"))
    with pytest.raises(PhysicsError, match="hand spacing"):
        verify_folder(out, wide)


def test_an_engine_s_bug_is_an_internal_error_not_a_physics_one(small_plan, monkeypatch, capsys):
    """A run that fails for another reason than the physics (here a bug in the engine) is not
    reported as the plan's physics failing: verify raises it as internal, the CLI exits 2."""
    from foldopt import load_problem, read_trajectory
    from foldopt.physics import mujoco_engine
    from foldopt.verify import verify

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    problem_path, out = small_plan
    monkeypatch.setattr(mujoco_engine, "simulate_cloth", broken)
    problem = load_problem(problem_path)
    with pytest.raises(RuntimeError, match="ZeroDivisionError: a bug"):
        verify(problem, read_trajectory(out / "trajectory.csv"))
    assert main(["verify", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a bug" in err[0]
