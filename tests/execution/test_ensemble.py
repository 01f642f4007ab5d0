"""Ensembles: the fold figures over perturbed copies of one physics run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from foldopt import PhysicsError, Trajectory, problem_from_string, read_trajectory, write_trajectory
from foldopt.cli import main
from foldopt.execution import Ensemble, Member, Runner, run_ensemble, spread
from foldopt.execution.ensemble import summary_line
from foldopt.fold import FoldResult

from ..helpers import SWING_TOML, swing


@pytest.fixture(scope="module")
def problem():
    return problem_from_string(SWING_TOML)


def stop_states(ens: Ensemble) -> np.ndarray:
    return np.stack([m.execution.cloth for m in ens.members])  # (n, F, rows, cols, 3)


def test_zero_perturbation_gives_identical_members(problem):
    ens = run_ensemble(problem, swing(), 3, perturb_m=0.0, runner=Runner.serial())
    runs = stop_states(ens)
    assert all(np.array_equal(runs[0], r) for r in runs[1:])  # deterministic engine
    s = ens.summary()
    assert (s["members"], s["completed"], s["failed"], s["seeds"]) == (3, 3, 0, [0, 1, 2])
    for fig in (s["fold"]["min_distance_m"], s["fold"]["grasp_time_s"], s["stop_profile"]["rms_m"]):
        assert fig["min"] == fig["median"] == fig["max"] and fig["count"] == 3
    # only the stop and the fold phase came back: the first sample is the stop
    assert ens.members[0].execution.t[0] == pytest.approx(0.1, abs=1e-12)
    assert ens.members[0].fold.stop_time_s == pytest.approx(0.1, abs=1e-12)


def test_perturbed_members_differ_but_stay_near(problem):
    small = run_ensemble(problem, swing(), 2, perturb_m=1e-8, runner=Runner.serial())
    large = run_ensemble(problem, swing(), 2, perturb_m=1e-7, runner=Runner.serial())
    gaps = []
    for ens in (small, large):
        runs = stop_states(ens)
        gap = np.abs(runs[1] - runs[0])  # (F, rows, cols, 3)
        assert gap[0].max() > 0  # the members differ
        gaps.append(gap[0].max())
        # the closest approach is a minimum of distances, each 1-Lipschitz in the free edge's
        # positions (the hands are the same): members' minima differ by at most the edge's gap
        d0, d1 = (m.fold.distance_m.min() for m in ens.members)
        assert abs(d1 - d0) <= np.linalg.norm(runs[1] - runs[0], axis=-1)[:, -1].max() + 1e-15
    # small perturbations of a smooth flow grow linearly: the same seeds (directions) ten times
    # larger give a gap at the stop ten times larger (measured 9.99; the quadratic term is of
    # relative order gap / cloth scale, 2e-5 m / 3 cm ~ 1e-3)
    assert gaps[1] / gaps[0] == pytest.approx(10.0, rel=0.05)
    # and the stop states stay near each other: 1e-7 m grows to 2e-5 m (measured, ~190x)
    assert gaps[1] < 1e-3


def fold_result(distance_min: float, grasp_t: float, capture_t: float | None) -> FoldResult:
    return FoldResult(
        t=np.array([0.1, 0.2]),
        cloth=np.zeros((2, 2, 2, 3)),
        hands=np.zeros((2, 2, 3)),
        distance_m=np.array([0.1, distance_min]),
        grasp_time_s=grasp_t,
        min_distance_m=distance_min,
        captured=capture_t is not None,
        capture_time_s=capture_t,
        capture_radius_m=0.03,
    )


def test_summary_on_constructed_numbers():
    def member(k, fold):
        if fold is None:
            return Member(k, 7 + k, None, None, "PhysicsError: diverged", None)
        return Member(k, 7 + k, fold, None, None, None)

    folds = [
        fold_result(0.03, 0.30, None),
        fold_result(0.01, 0.20, 0.18),
        None,  # a diverged member
        fold_result(0.02, 0.40, 0.25),
        fold_result(0.10, 0.10, 0.21),
    ]
    ens = Ensemble(tuple(member(k, f) for k, f in enumerate(folds)), 1e-6, 7, 0.1, 1.0)
    s = ens.summary()
    assert (s["members"], s["completed"], s["failed"]) == (5, 4, 1)
    assert s["errors"] == ["member 2 (seed 9): PhysicsError: diverged"]
    # four distances 0.03, 0.01, 0.02, 0.10: median of an even count = mean of 0.02 and 0.03
    assert s["fold"]["min_distance_m"] == {
        "median": pytest.approx(0.025),
        "min": 0.01,
        "max": 0.10,
        "count": 4,
    }
    assert s["fold"]["grasp_time_s"]["median"] == pytest.approx(0.25)
    # capture times of the three captured members only: 0.18, 0.25, 0.21
    assert s["fold"]["capture_time_s"] == {"median": 0.21, "min": 0.18, "max": 0.25, "count": 3}
    assert s["fold"]["captured"] == 3 and s["stop_profile"] is None
    assert spread([]) == {"median": None, "min": None, "max": None, "count": 0}
    assert "closest approach 25.0 mm [10.0, 100.0]" in summary_line(s)
    assert "1 failed" in summary_line(s)


def test_bad_ensemble_arguments(problem):
    for kw, msg in (
        ({"n": 0}, "member count"),
        ({"n": 2, "seed": -1}, "seed"),
        ({"n": 2, "perturb_m": -1e-6}, "perturb_m"),
    ):
        with pytest.raises(PhysicsError, match=msg):
            run_ensemble(problem, swing(), runner=Runner.serial(), **kw)
    uneven = Trajectory(np.append(swing().t[:-1], 0.1005), swing().q)
    with pytest.raises(PhysicsError, match="uniformly sampled"):
        run_ensemble(problem, uneven, 2, runner=Runner.serial())


def test_cli_verify_ensemble_writes_the_section(problem, tmp_path, capsys):
    plan = tmp_path / "plan"
    plan.mkdir()
    (tmp_path / "small.toml").write_text(SWING_TOML)
    write_trajectory(swing(), plan / "trajectory.csv")
    code = main(
        [
            "verify",
            str(plan),
            "--problem",
            str(tmp_path / "small.toml"),
            "-q",
            "--ensemble",
            "3",
            "--workers",
            "0",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    assert "ensemble of 3" in out
    report = json.loads((plan / "verify.json").read_text())
    ens = report["ensemble"]
    assert (ens["members"], ens["completed"], ens["failed"]) == (3, 3, 0)
    assert ens["perturb_m"] == 1e-6 and ens["seeds"] == [0, 1, 2]
    dist = ens["fold"]["min_distance_m"]
    # the same three members run here, on the trajectory as the file holds it: the report is
    # their closest approaches' median and range, and each is the brute-force minimum over the
    # samples of the free edge's distance to the hands, within a sample's motion (the grasp
    # timing refines between samples)
    written = read_trajectory(plan / "trajectory.csv")
    again = run_ensemble(problem, written, 3, runner=Runner.serial())
    closest = [m.fold.min_distance_m for m in again.members]
    assert (dist["min"], dist["median"], dist["max"]) == (
        min(closest),
        float(np.median(closest)),
        max(closest),
    )
    for m in again.members:
        ex = m.execution
        gap = np.linalg.norm(ex.cloth[:, -1, :, None] - ex.hands[:, None], axis=-1).min()
        assert m.fold.min_distance_m == pytest.approx(gap, abs=1e-3)
    # 1e-6 m at the settle grows ~190x by the stop on this motion (measured): the members'
    # closest approaches agree with the nominal run's to well under a millimetre
    nominal = report["fold"]["physics"]["min_distance_m"]
    assert abs(dist["median"] - nominal) < 1e-3
    assert len(ens["stop_profile"]["per_joint_m"]["median"]) == 6
