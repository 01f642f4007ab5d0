"""foldopt fit-physics: recovery, identifiability, bad data, Dask = serial.

A short, coarse cloth keeps each physics run well under a second: 4 x 4 joints of 0.06 m links,
a 0.1 s swing back and up, 0.05 s of settle, 1 ms steps. The trials are exported from the same
physics with one parameter changed, 1 mm of Gaussian noise on every non-corner marker.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from foldopt.cli import main
from foldopt.errors import DataError, FoldoptWarning, SolverError
from foldopt.execution import Runner
from foldopt.identify import fit_physics, markers_from_cloth, prepare_trial, write_markers
from foldopt.identify.physics import BOUNDS, HAND_NOISE_WARN_M
from foldopt.physics import simulate_cloth
from foldopt.problem import problem_from_string
from foldopt.trajectory import min_jerk

ROWS, LINK, T = 4, 0.06, 0.1
NOISE_M = 1e-3
PHYSICS = "settle = 0.05\ntimestep = 0.001\n"


def _problem(extra: str = ""):
    return problem_from_string(
        f"[cloth]\nrows = {ROWS}\ncols = {ROWS}\nlink = {LINK}\n[motion]\nduration = 0.4\n"
        f"[physics]\n{PHYSICS}{extra}"
    )


def _swing(still: bool = False):
    """A 0.1 s min-jerk swing, 0.15 m back and 0.15 m up, 1 kHz (or the hands at rest)."""
    t = np.arange(101) / 1000.0
    s = t / T
    blend = 0.0 * s if still else min_jerk(s)
    pos = np.zeros((t.size, 2, 3))
    pos[:, 1, 1] = (ROWS - 1) * LINK
    pos[:, :, 0] = (-0.15 * blend)[:, None]
    pos[:, :, 2] = (0.15 * blend)[:, None]
    return t, pos


def _trial_cloth(problem, truth: dict, still=False, seed=1):
    """(t, cloth) of the physics with ``truth``, markers noisy (1 mm), the hands exact."""
    t, pos = _swing(still)
    c = problem.cloth
    run = simulate_cloth(
        c.rows, c.cols, c.link_m, t, pos, replace(problem.physics, **truth), sample_dt_s=1e-3
    )
    noise = np.random.default_rng(seed).normal(scale=NOISE_M, size=run.cloth.shape)
    noise[:, 0, [0, -1]] = 0.0  # the hands as the robot executed them
    return run.t, run.cloth + noise


def _trial(problem, truth: dict, seed=1):
    return markers_from_cloth(*_trial_cloth(problem, truth, seed=seed), source="trial")


def test_recovers_membrane_stiffness_with_an_interval_holding_the_truth():
    problem = _problem()
    truth = 800.0  # N/m, the default is 2000
    fit = fit_physics(
        problem,
        [_trial(problem, {"membrane_stiffness": truth})],
        fit=("membrane_stiffness",),
        runner=Runner.serial(),
        smooth_s=0.0,
    )
    value, (lo, hi) = fit.values["membrane_stiffness"], fit.intervals["membrane_stiffness"]
    assert fit.identified["membrane_stiffness"]
    assert lo <= truth <= hi
    # the physics is the generator and the hands are exact: only marker noise (sd 1 mm over
    # ~4000 numbers) separates fit and truth; measured over seeds 1-5 the estimate scatters by
    # 0.2 % (sd) and the interval is +-0.7 %, so 5 % fails only on a real error
    assert abs(value / truth - 1) < 0.05
    # at the fit the residual is the noise: RMS of a 3-D Gaussian of sd 1 mm is sqrt(3) mm, the
    # sample RMS of ~4000 numbers within ~1 % (1 / sqrt(2 N)); 5 % leaves room for the fit's
    # own small error
    assert fit.rms_after_m[0] == pytest.approx(math.sqrt(3) * NOISE_M, rel=0.05)
    assert fit.rms_before_m[0] > 1.5 * fit.rms_after_m[0]  # 2000 N/m is visibly wrong
    assert fit.runs_used <= fit.budget
    # the interval's two parts: the total is their root sum of squares
    stat = fit.sd_log_statistical["membrane_stiffness"]
    chaos = fit.sd_log_chaos["membrane_stiffness"]
    # (a 1 um perturbation of the settled state moves the markers, so the chaos part is > 0)
    assert 0 < stat < math.inf and 0 < chaos < math.inf
    assert math.log(hi / lo) == pytest.approx(2 * 1.959964 * math.hypot(stat, chaos), rel=1e-4)


def test_drag_in_a_vacuum_is_reported_not_identified():
    problem = _problem("air = false\n")
    fit = fit_physics(
        problem,
        [_trial(problem, {"membrane_stiffness": 1200.0})],
        fit=("drag_normal", "membrane_stiffness"),
        runner=Runner.serial(),
        smooth_s=0.0,
    )
    # without air the drag coefficient is not used: the markers do not depend on it at all
    assert not fit.identified["drag_normal"]
    assert math.isinf(fit.sd_log["drag_normal"])
    assert fit.intervals["drag_normal"] == BOUNDS["drag_normal"]
    assert fit.effect_m["drag_normal"] == 0.0
    assert fit.values["drag_normal"] == pytest.approx(1.2)  # left where it started
    assert fit.identified["membrane_stiffness"]
    lo, hi = fit.intervals["membrane_stiffness"]
    assert lo <= 1200.0 <= hi
    summary = fit.as_dict()
    assert summary["not_identified"] == ["drag_normal"]
    assert "not identified" in summary["physics_toml"]


def test_the_dask_path_equals_the_serial_one():
    from foldopt.execution import local_cluster

    problem = _problem()
    trial = _trial(problem, {"drag_normal": 2.0})
    kw = dict(fit=("drag_normal",), budget=12, smooth_s=0.0)
    serial = fit_physics(problem, [trial], runner=Runner.serial(), **kw)
    with local_cluster(2) as client:
        dask = fit_physics(problem, [trial], runner=Runner(client=client), **kw)
    # the physics is deterministic: every run, hence every step of the search, is the same
    assert dask.values == serial.values
    assert dask.intervals == serial.intervals
    assert dask.runs_used == serial.runs_used
    assert dask.rms_after_m == serial.rms_after_m


def test_hands_that_do_not_move_are_an_error():
    problem = _problem()
    data = markers_from_cloth(*_trial_cloth(problem, {}, still=True), source="still.csv")
    with pytest.raises(DataError, match="still.csv: the hands do not move"):
        prepare_trial(data, LINK)
    with pytest.raises(DataError, match="do not move"):
        fit_physics(problem, [data], runner=Runner.serial())


def test_bad_settings_are_errors():
    problem = _problem()
    trial = _trial(problem, {})
    with pytest.raises(SolverError, match="--fit must name"):
        fit_physics(problem, [trial], fit=("stiffness",), runner=Runner.serial())
    with pytest.raises(SolverError, match="budget must be an integer >= 9"):
        fit_physics(problem, [trial], fit=("damping",), budget=4, runner=Runner.serial())
    with pytest.raises(DataError, match="no trial"):
        fit_physics(problem, [], runner=Runner.serial())


@pytest.fixture
def files(tmp_path):
    problem_path = tmp_path / "p.toml"
    problem_path.write_text(
        f"[cloth]\nrows = {ROWS}\ncols = {ROWS}\nlink = {LINK}\n[motion]\nduration = 0.4\n"
        f"[physics]\n{PHYSICS}"
    )
    data = tmp_path / "trial.csv"
    write_markers(data, *_trial_cloth(_problem(), {"membrane_stiffness": 1000.0}))
    return problem_path, data


def test_cli_writes_physics_json_and_the_figure(files, tmp_path, capsys):
    problem_path, data = files
    out = tmp_path / "out"
    argv = ["fit-physics", str(data), "--problem", str(problem_path), "-o", str(out)]
    status = main([*argv, "--fit", "membrane_stiffness", "--budget", "9", "--workers", "0", "-q"])
    assert status == 0, capsys.readouterr().err
    summary = json.loads((out / "physics.json").read_text())
    assert set(summary["physics"]) == {"membrane_stiffness"}
    assert summary["runs_used"] <= 9 and summary["budget_spent"]
    assert summary["trials"][0]["data"] == str(data)
    entry = summary["parameters"]["membrane_stiffness"]
    assert {"interval95", "sd_log", "sd_log_statistical", "sd_log_chaos"} <= set(entry)
    assert (out / "physics_fit.png").stat().st_size > 0
    assert "membrane_stiffness = " in capsys.readouterr().out


def test_cli_bad_files_are_one_line_errors(files, tmp_path, capsys):
    problem_path, _ = files
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    for path, message in (
        (tmp_path / "missing.csv", "cannot read marker file"),
        (binary, "not a text file"),
    ):
        out = tmp_path / "out"
        status = main(["fit-physics", str(path), "--problem", str(problem_path), "-o", str(out)])
        err = capsys.readouterr().err
        assert status == 1
        assert message in err and err.count("\n") == 1
        assert not out.exists()


def test_noisy_hands_are_warned_about():
    problem = _problem()
    t, cloth = _trial_cloth(problem, {})
    noisy = cloth.copy()
    # 1 mm of noise on the hands' markers: the physics driven by them is off by millimetres
    noisy[:, 0, [0, -1]] += np.random.default_rng(0).normal(scale=1e-3, size=(t.size, 2, 3))
    with pytest.warns(FoldoptWarning, match="hands' markers are noisy"):
        trial = prepare_trial(markers_from_cloth(t, noisy), LINK)
    # the estimate (fit-lambda's smoother residual) finds the noise it was given, to ~20 %
    # (a robust median estimate over 2 x 3 x 101 numbers)
    assert trial.hand_noise_m == pytest.approx(1e-3, rel=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # exact hands: no warning (what is left is the cubic smoother's misfit of the quintic)
        assert prepare_trial(markers_from_cloth(t, cloth), LINK).hand_noise_m < HAND_NOISE_WARN_M
