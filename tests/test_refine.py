"""refine: learning from the executed cloth, on cheap stand-ins for reality."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from foldopt import api
from foldopt.errors import DataError, FoldoptWarning, PhysicsError, SolverError
from foldopt.executor import ModelExecutor
from foldopt.identify import write_markers
from foldopt.planners import solve
from foldopt.refine import correct_links, refine

from .test_planners import arc_problem


@pytest.fixture(scope="module")
def small():
    """A 10-joint arc, its optimiser plan, and a 'reality' whose lambda is 10 % shorter and
    which sags (kappa 0.2): a model the plan's model is not, but the fit can describe."""
    problem = arc_problem(rows=10, cols=4, T=0.3, knots=41)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldoptWarning)
        plan = solve(problem, fold=False)
    reality = ModelExecutor({"lam": 0.9 * problem.cloth.lam_s_per_m, "sag": 0.2})
    return problem, plan, reality


def test_identify_law_reaches_the_target_on_a_stand_in(small):
    problem, plan, reality = small
    r = refine(problem, plan, reality, iterations=6, tol_m=0.5e-3, law="identify")
    first = r.iterations[0].rms_m
    assert first > 5e-3  # the plan misses in 'reality' by millimetres
    # the stand-in is in the model family, so re-fitting lambda and kappa explains it and the
    # loop ends at the tolerance
    assert r.stop_reason == "tolerance" and r.best.rms_m <= 0.5e-3
    assert r.best.lam == pytest.approx(0.9 * problem.cloth.lam_s_per_m, rel=0.02)


@pytest.mark.parametrize("law", ["ilc", "shift", "identify"])
def test_never_worse_never_beyond_a_limit(small, law):
    problem, plan, reality = small
    r = refine(problem, plan, reality, iterations=4, tol_m=0.0, law=law)
    eligible = [it for it in r.iterations if it.eligible]
    assert r.best.rms_m == min(it.rms_m for it in eligible)
    assert r.best.rms_m <= r.iterations[0].rms_m  # never worse than the plan it was given
    for it in r.iterations:  # every plan it made is within every limit on its 1 kHz samples
        assert it.plan.limits.ok, (it.index, it.plan.limits)
    assert r.plan.limits.ok
    # each entry's wall time covers its re-plan and execution (a plan takes milliseconds at least)
    assert all(it.wall_time_s > 1e-3 for it in r.iterations)


def test_a_plan_beyond_the_limits_is_executed_but_never_returned(small):
    problem, _, reality = small
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldoptWarning)
        paper = solve(problem, "paper", fold=False)
    assert not paper.limits.ok
    r = refine(problem, paper, reality, iterations=3, tol_m=0.0, law="shift")
    assert not r.iterations[0].eligible
    assert r.best.index > 0 and r.plan.limits.ok


def test_a_diverging_execution_is_a_clean_error(small):
    problem, plan, _ = small

    class Diverging:
        def execute(self, problem, trajectory):
            raise PhysicsError("MuJoCo cloth simulation diverged at t = 0.1000 s")

    with pytest.raises(PhysicsError, match="diverged"):
        refine(problem, plan, Diverging(), iterations=3)


def test_bad_settings_are_errors(small):
    problem, plan, reality = small
    for kw in ({"iterations": 0}, {"gain": -1.0}, {"law": "magic"}, {"tol_m": -1.0}):
        with pytest.raises(SolverError, match="refine: need"):
            refine(problem, plan, reality, **kw)


def test_correct_links_keeps_the_first_point_and_the_link():
    pts = np.array([[0.0, 0.0], [0.03, 0.0], [0.03, -0.01], [0.03, -0.01]])
    out = correct_links(pts, 0.02)
    assert np.allclose(out[0], pts[0])
    assert np.allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), 0.02)
    assert np.allclose(out[1], [0.02, 0.0])  # along its own direction


# ---------------------------------------------------------------- the markers workflow
def _trial(problem, folder, reality, path):
    """Execute the folder's plan on the stand-in and write it as a recorded trial."""
    from foldopt.trajectory import read_trajectory

    run = reality.execute(problem, read_trajectory(folder / "trajectory.csv"))
    k = run.stop_index
    write_markers(path, run.t[: k + 1], run.cloth[: k + 1])
    return path


def _problem_file(tmp_path):
    from foldopt.api import solve_to_folder

    body = problem_text(rows=10, cols=4, T=0.3)
    path = tmp_path / "arc.toml"
    path.write_text(body)
    out = tmp_path / "plan"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldoptWarning)
        solve_to_folder(path, out)
    return path, out


def problem_text(rows, cols, T, link=0.02, sweep=-90.0, center=(0.0, -0.1)):
    length = (rows - 1) * link
    radius = length / np.radians(abs(sweep))
    return (
        f"[cloth]\nrows = {rows}\ncols = {cols}\nlink = {link}\nlam = {T / length}\n"
        f'[motion]\nduration = {T}\n[target]\nshape = "arc"\ncenter = [{center[0]}, '
        f"{center[1]}]\nradius = {radius}\nstart_deg = 90.0\nend_deg = {90.0 + sweep}\n"
        "[solver]\nknots = 41\n[fold]\nhorizon = 0.05\n"
    )


def test_markers_workflow_keeps_its_history_and_refuses_a_mismatched_trial(tmp_path):
    from foldopt import load_problem

    path, out = _problem_file(tmp_path)
    problem = load_problem(path)
    reality = ModelExecutor({"lam": 0.9 * problem.cloth.lam_s_per_m, "sag": 0.2})
    first = _trial(problem, out, reality, tmp_path / "trial0.csv")
    r1 = api.refine_to_folder(out, markers=first, law="identify")
    saved = json.loads((out / "refine.json").read_text())
    assert len(saved["iterations"]) == 1 and saved["next"] is not None
    assert json.loads((out / "plan.json").read_text())["refine"]["executed"] is False
    # the same trial again no longer matches the plan now in the folder
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(DataError, match="deviate"):
        api.refine_to_folder(out, markers=first)
    assert sorted(p.name for p in out.iterdir()) == before
    second = _trial(problem, out, reality, tmp_path / "trial1.csv")
    r2 = api.refine_to_folder(out, markers=second)
    saved = json.loads((out / "refine.json").read_text())
    assert [e["iteration"] for e in saved["iterations"]] == [0, 1]
    assert saved["iterations"][0]["physics_profile_rms_m"] == pytest.approx(r1.iterations[0].rms_m)
    # one identified update takes this stand-in (in the model family) to the target
    assert r2.iterations[1].rms_m < 0.2 * r2.iterations[0].rms_m
    assert (out / "refine" / "trajectory_001.csv").exists() and (out / "refine.png").exists()
