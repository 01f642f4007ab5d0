"""The command line: outputs in their documented formats, one-line errors, nothing half-written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foldopt.cli import main

from .helpers import LINE_TOML

ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = ROOT / "problems"


def run(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "foldopt.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert "foldopt 0.1.0" in capsys.readouterr().out
    assert main([]) == 0
    assert "simulate" in capsys.readouterr().out


def test_simulate_writes_npz_and_figure(tmp_path):
    out = tmp_path / "sim"
    rc = main(
        [
            "simulate",
            str(PROBLEMS / "forward_example.toml"),
            "--trajectory",
            str(PROBLEMS / "forward_example_trajectory.csv"),
            "-o",
            str(out),
        ]
    )
    assert rc == 0
    data = np.load(out / "cloth.npz")
    K = len(data["t"])
    assert data["cloth"].shape[:2] == (K, 20) and data["cloth"].shape[2:] == (20, 3)
    assert data["hands"].shape == (K, 2, 3)
    # the motion, then the fold phase ([fold] horizon 0.5 s at the 1 ms sample step)
    stop = int(data["stop_index"])
    assert K - 1 - stop == 500
    assert data["t"][-1] - data["t"][stop] == pytest.approx(0.5)
    assert (out / "side_view.png").exists()


def test_solve_writes_the_plan(tmp_path):
    out = tmp_path / "plan"
    rc = main(["solve", str(PROBLEMS / "paper_fold.toml"), "-o", str(out)])
    assert rc == 0
    plan = json.loads((out / "plan.json").read_text())
    for key in (
        "method",
        "status",
        "profile_rms_m",
        "profile_max_m",
        "duration_s",
        "lam",
        "limits_ok",
        "max_speed_ratio",
        "max_accel_ratio",
        "solve_time_s",
        "retime_time_s",
        "iterations",
    ):
        assert key in plan
    assert plan["limits_ok"] and plan["profile_rms_m"] < 5e-3
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t,slider_1,wrist_1,slider_2,wrist_2,r1_x,r1_y,r1_z,r2_x,r2_y,r2_z"
    assert plan["converged"] and plan["fold"]["horizon_s"] == pytest.approx(0.5)
    # the problem as seen from the plan folder, not an absolute path of this machine
    assert not Path(plan["problem"]).is_absolute()
    assert (out / plan["problem"]).resolve() == (PROBLEMS / "paper_fold.toml").resolve()
    assert {"profile.png", "joints.png", "snapshots.png", "cloth.npz"} <= {
        p.name for p in out.iterdir()
    }


@pytest.mark.parametrize(
    "body, message",
    [
        (
            "[cloth]\nrows = 1\ncols = 3\nlink = 0.02\n[motion]\nduration = 0.3\n",
            r"\[cloth\] rows: must be at least 2",
        ),
        (
            "[cloth]\nrows = 5\ncols = 3\nlink = 0.02\n[motion]\nduration = 0.3\n[target]\n"
            "points = [[0.0, 0.5], [0.08, 0.5]]\n",
            "out of the robot's reach",
        ),
        ("[cloth]\nrows = 5\ncols = 3\nlink = 0.02\n[motion]\nduration = 0.3\n", "no \\[target\\]"),
        ("this is not toml", "not valid TOML"),
    ],
)
def test_bad_problems_fail_in_one_line_and_leave_nothing(tmp_path, body, message):
    import re

    path = tmp_path / "bad.toml"
    path.write_text(body)
    out = tmp_path / "out"
    res = run("solve", str(path), "-o", str(out))
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("foldopt: error: ")
    assert re.search(message, lines[0]), lines[0]
    assert "Traceback" not in res.stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_failed_command_keeps_previous_outputs(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plan.json").write_text("{}")
    res = run(
        "simulate",
        str(PROBLEMS / "forward_example.toml"),
        "--trajectory",
        str(tmp_path / "missing.csv"),
        "-o",
        str(out),
    )
    assert res.returncode == 1 and "cannot read trajectory" in res.stderr
    assert (out / "plan.json").read_text() == "{}"
    assert sorted(p.name for p in out.iterdir()) == ["plan.json"]


def test_solve_replaces_the_folder_whole(tmp_path):
    out = tmp_path / "plan"
    out.mkdir()
    (out / "verify.json").write_text("{}")  # from an earlier plan: describes another motion
    assert main(["solve", str(PROBLEMS / "paper_fold.toml"), "-o", str(out)]) == 0
    assert not (out / "verify.json").exists()
    assert (out / "plan.json").exists()


def test_verify_finds_the_problem_from_any_folder(tmp_path):
    (tmp_path / "problems").mkdir()
    (tmp_path / "problems" / "small.toml").write_text(LINE_TOML)
    assert run("solve", "problems/small.toml", "-o", "out/small", cwd=tmp_path).returncode == 0
    recorded = json.loads((tmp_path / "out" / "small" / "plan.json").read_text())["problem"]
    assert recorded == "../../problems/small.toml"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    res = run("verify", "../out/small", "-q", cwd=elsewhere)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "out" / "small" / "verify.json").exists()


def test_a_copied_plan_folder_stands_alone(tmp_path):
    """A plan folder keeps its problem file's text: copied where the recorded path does not
    lead, it is verified with its own copy, and the command says so (one warning line)."""
    import shutil

    (tmp_path / "problems").mkdir()
    (tmp_path / "problems" / "small.toml").write_text(LINE_TOML)
    assert run("solve", "problems/small.toml", "-o", "out/small", cwd=tmp_path).returncode == 0
    assert (tmp_path / "out" / "small" / "problem.toml").read_text() == LINE_TOML
    moved = tmp_path / "elsewhere" / "deep" / "small"
    shutil.copytree(tmp_path / "out" / "small", moved)
    res = run("verify", str(moved), "-q")
    assert res.returncode == 0, res.stderr
    warned = [line for line in res.stderr.splitlines() if "warning" in line]
    assert len(warned) == 1 and "using the folder's copy, problem.toml" in warned[0]
    report = json.loads((moved / "verify.json").read_text())
    assert report["problem"] == str(moved / "problem.toml")
    # the original folder still uses the original file, without a warning
    res = run("verify", "out/small", "-q", cwd=tmp_path)
    assert res.returncode == 0 and "warning" not in res.stderr


def test_verify_names_a_missing_plan_folder(tmp_path):
    res = run("verify", str(tmp_path / "nowhere"), "-q")
    assert res.returncode == 1
    assert res.stderr.strip() == f"foldopt: error: {tmp_path / 'nowhere'}: no such plan folder"


def test_failed_verify_export_writes_nothing(tmp_path):
    out = tmp_path / "plan"
    small = tmp_path / "small.toml"
    small.write_text(LINE_TOML)
    assert main(["solve", str(small), "-o", str(out)]) == 0
    before = sorted(p.name for p in out.iterdir())
    export = tmp_path / "a_folder"
    export.mkdir()
    res = run("verify", str(out), "-q", "--export-markers", str(export))
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == before


def test_duration_off_the_sample_grid_is_an_error(tmp_path):
    path = tmp_path / "odd.toml"
    path.write_text("[cloth]\nrows = 5\ncols = 5\nlink = 0.02\n[motion]\nduration = 0.4049\n")
    res = run("solve", str(path), "-o", str(tmp_path / "o"))
    assert res.returncode == 1 and "not a whole number of samples" in res.stderr


BINARY = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256))  # a PNG's start


@pytest.mark.parametrize(
    "command",
    [
        ["fit-lambda", "{file}", "--problem", str(PROBLEMS / "paper_fold.toml")],
        [
            "simulate",
            str(PROBLEMS / "forward_example.toml"),
            "--trajectory",
            "{file}",
        ],
    ],
    ids=["fit-lambda markers", "simulate trajectory"],
)
def test_binary_input_file_is_a_one_line_error(tmp_path, command):
    data = tmp_path / "input.csv"
    data.write_bytes(BINARY)
    out = tmp_path / "out"
    res = run(*[str(data) if a == "{file}" else a for a in command], "-o", str(out))
    assert res.returncode == 1, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("foldopt: error: "), res.stderr
    assert str(data) in lines[0] and "not a text file" in lines[0]
    assert not out.exists()


def test_refine_on_the_physics_writes_the_best_plan(tmp_path):
    out = tmp_path / "plan"
    small = tmp_path / "small.toml"
    small.write_text(LINE_TOML)
    assert main(["solve", str(small), "-o", str(out)]) == 0
    res = run("refine", str(out), "--iterations", "2", "-q")
    assert res.returncode == 0, res.stderr
    history = json.loads((out / "refine.json").read_text())
    entries = history["iterations"]
    assert len(entries) == 2
    for key in (
        "physics_profile_rms_m",
        "physics_profile_max_m",
        "model_profile_rms_m",
        "max_speed_ratio",
        "max_accel_ratio",
        "update_norm_m",
        "fold_closest_m",
        "fold_grasp_time_s",
        "wall_time_s",
    ):
        assert all(key in e for e in entries), key
    best = history["best_iteration"]
    assert entries[best]["physics_profile_rms_m"] == min(
        e["physics_profile_rms_m"] for e in entries if e["eligible"]
    )
    plan = json.loads((out / "plan.json").read_text())
    assert plan["limits_ok"] and plan["refine"]["iteration"] == best
    assert {"refine.png", "trajectory.csv", "refine"} <= {p.name for p in out.iterdir()}
    # each execution the default ensemble of 4 (seeds 0-3); the refined plan re-run 4 times
    # from fresh perturbed starts (seeds 4-7), as the loop measures it
    assert all(e["members"] == 4 for e in entries)
    check = history["check"]
    assert check["runs"] == 4 and check["error"] is None and check["seeds"] == [4, 5, 6, 7]
    rms = check["physics_profile_rms_m"]
    assert rms["count"] == 4 and 0 < rms["min"] <= rms["median"] <= rms["max"]
    assert len(check["each_rms_m"]) == 4 and check["spread_rms_m"]["min"] >= 0
    # the best plan was re-run: a 1e-6 m perturbation of this 5 x 5 cloth moves its stop
    # profile by micrometres (measured: 3e-6 m), far below the loop's steps
    best_rms = entries[best]["physics_profile_rms_m"]
    assert max(abs(r - best_rms) for r in check["each_rms_m"]) < 1e-4
    assert "check: the refined plan re-run 4 times" in res.stdout


def test_refine_of_a_missing_folder_is_one_line(tmp_path):
    res = run("refine", str(tmp_path / "nowhere"), "-q")
    assert res.returncode == 1
    assert res.stderr.strip() == f"foldopt: error: {tmp_path / 'nowhere'}: no such plan folder"


@pytest.mark.parametrize("count", ["1", "-2", "two"])
def test_refine_check_needs_0_or_at_least_2_re_runs(tmp_path, count):
    res = run("refine", str(tmp_path / "plan"), "--check", count)
    assert res.returncode == 2
    assert f"must be 0 or an integer >= 2, got '{count}'" in res.stderr.strip().splitlines()[-1]
