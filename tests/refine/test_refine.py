"""refine: learning from the executed cloth, on cheap stand-ins for reality."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from foldopt import api
from foldopt.errors import DataError, FoldoptWarning, PhysicsError, SolverError
from foldopt.execution import ModelExecutor, PhysicsExecutor, Runner
from foldopt.identify import write_markers
from foldopt.planners import solve
from foldopt.refine import correct_links, measure, refine

from ..helpers import LINE_TOML, arc_problem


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


@pytest.mark.parametrize("law", ["ilc", "shift", "identify", "surrogate"])
def test_never_worse_never_beyond_a_limit(small, law):
    problem, plan, reality = small
    surrogate = ModelExecutor() if law == "surrogate" else None  # the plan's own model
    r = refine(problem, plan, reality, iterations=4, tol_m=0.0, law=law, surrogate=surrogate)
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
        refine(problem, plan, Diverging(), iterations=3, law="ilc")


def test_bad_settings_are_errors(small):
    problem, plan, reality = small
    for kw in ({"iterations": 0}, {"gain": -1.0}, {"law": "magic"}, {"tol_m": -1.0}):
        with pytest.raises(SolverError, match="refine: need"):
            refine(problem, plan, reality, **kw)


def test_refine_settings_are_typed_once():
    """One set of defaults (law surrogate): refine(), api.refine_to_folder and the CLI."""
    import inspect
    from dataclasses import FrozenInstanceError

    from foldopt.cli import _parser
    from foldopt.refine import RefineSettings

    d = RefineSettings()
    assert d.law == "surrogate"
    for fn in (refine, api.refine_to_folder):
        params = inspect.signature(fn).parameters
        for name in ("law", "iterations", "tol_m", "gain"):
            assert params[name].default == getattr(d, name), (fn.__name__, name)
    assert inspect.signature(refine).parameters["min_gain"].default == d.min_gain
    args = _parser().parse_args(["refine", "plan"])
    assert (args.law, args.iterations, args.gain) == (d.law, d.iterations, d.gain)
    assert args.tol * 1e-3 == pytest.approx(d.tol_m, rel=1e-15)
    with pytest.raises(FrozenInstanceError):
        d.law = "ilc"
    with pytest.raises(SolverError, match="refine: need"):
        RefineSettings(gain=0.05)  # below the default min_gain
    low = RefineSettings.with_gain(0.05, law="ilc")
    assert (low.gain, low.min_gain, low.law) == (0.05, 0.05, "ilc")
    with pytest.raises(SolverError, match="refine: need"):
        RefineSettings.with_gain(1.0, law="magic")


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
    assert saved["check"] is None and r2.check is None  # a real trial cannot be re-run
    assert saved["iterations"][0]["physics_profile_rms_m"] == pytest.approx(r1.iterations[0].rms_m)
    # one identified update takes this stand-in (in the model family) to the target
    assert r2.iterations[1].rms_m < 0.2 * r2.iterations[0].rms_m
    assert (out / "refine" / "trajectory_001.csv").exists() and (out / "refine.png").exists()


def test_surrogate_law_reaches_the_target_through_a_surrogate(small):
    from foldopt.refine.surrogate import RADIUS

    problem, plan, reality = small
    # the surrogate is the plan's own model: its sensitivity is near reality's, its profile
    # is not (the plan is exact in it); the executed profile is what the step corrects. Within
    # the budget of 10 executions, to 1 mm (from 11.4)
    r = refine(
        problem,
        plan,
        reality,
        iterations=10,
        tol_m=1e-3,
        law="surrogate",
        surrogate=ModelExecutor(),
    )
    first = r.iterations[0].rms_m
    assert first > 5e-3
    assert r.best.rms_m <= 1e-3 and r.stop_reason == "tolerance"
    for it in r.iterations[1:]:
        c = np.asarray(it.plan.record.coefficients)
        # within the trust radius (the QP's active-set solver holds an active bound exactly)
        assert np.abs(c).max() <= it.gain * RADIUS * (1 + 1e-12)
        assert it.plan.limits.ok and it.plan.converged
    assert r.settings["surrogate_runs"] >= 13  # one batch of finite differences at least


def test_surrogate_law_needs_a_surrogate(small):
    problem, plan, reality = small
    with pytest.raises(SolverError, match="surrogate law needs a surrogate executor"):
        refine(problem, plan, reality, law="surrogate")


def test_smooth_steps_keep_the_start_and_end_at_rest(small):
    from foldopt.refine.surrogate import SCALE, STEPS, smooth_steps, stepped

    problem, plan, _ = small
    traj = plan.trajectory
    steps = smooth_steps(traj.t)
    assert steps.shape == (len(traj.t), STEPS)
    assert np.all(steps[0] == 0)  # from rest at 0
    np.testing.assert_allclose(steps[-1], 1.0, rtol=0, atol=1e-12)  # done at T (rounding)
    assert np.all(np.diff(steps, axis=0) >= 0)  # each a monotone rest-to-rest step
    c = np.linspace(-1, 1, 2 * STEPS)
    moved = stepped(traj, c, problem.robot)
    np.testing.assert_allclose(moved.q[0], traj.q[0], atol=1e-15)  # the start stays
    np.testing.assert_allclose(moved.q[:, 0], moved.q[:, 2])  # both hands alike
    dq = moved.q - traj.q
    # rest to rest: sigma(u) = 10 u^3 - ... , so the change over the first and the last sample
    # is at most 10 (dt / w)^3 per unit step (w = 2T / (STEPS + 1)): zero speed and
    # acceleration at both ends, to that order
    dt, w = traj.t[1], 2 * traj.t[-1] / (STEPS + 1)
    bound = 10 * (dt / w) ** 3 * max(SCALE) * np.abs(c).sum()
    assert np.abs(dq[1] - dq[0]).max() <= bound and np.abs(dq[-1] - dq[-2]).max() <= bound


def test_a_surrogate_step_stays_within_the_limits_it_touches(small):
    from foldopt.refine.surrogate import STEPS, step_within_limits, stepped
    from foldopt.trajectory import check_limits

    problem, plan, _ = small
    traj, lim = plan.trajectory, problem.robot.limits
    n = 2 * STEPS
    J = np.zeros((2 * len(problem.target), n))
    J[0, :] = 1.0  # every coefficient moves one coordinate by 1 m per unit
    error = np.zeros_like(J[:, 0])
    error[0] = 1e5  # unreachable: steps of 5000 units (25 m of slider) each would not do
    c = step_within_limits(traj, lim, error, J, radius=1e4)
    report = check_limits(stepped(traj, c, problem.robot), lim)
    assert report.ok  # the QP stops at a limit, not beyond
    touched = max(report.max_speed_ratio, report.max_accel_ratio) > 0.99
    stepped_q = stepped(traj, c, problem.robot).q
    at_range = np.isclose(stepped_q, lim.lower, atol=1e-6) | np.isclose(
        stepped_q, lim.upper, atol=1e-6
    )
    assert touched or at_range.any()  # and does reach one
    # unconstrained (a tiny error), the step is the least-squares one
    J = np.random.default_rng(0).normal(size=(2 * len(problem.target), n))
    want = np.full(n, 0.01)
    c = step_within_limits(traj, lim, -J @ want, J, radius=1.0)
    np.testing.assert_allclose(c, want, atol=1e-6)


def _kkt_certificate(traj, lim, robot, error, J, radius, c):
    """How far ``c`` is from optimal for the step's QP, measured independently of the
    solver's own assembly: the constraints rebuilt from :func:`stepped` and the limits (as the
    module docstring states them), the gradient of ``|e + J c|^2`` written as a non-negative
    combination of the active constraints' outward normals (``nnls``). Returns the largest
    violation, the relative residual of that combination and how many limits (not radius
    bounds) are active."""
    from scipy.optimize import nnls

    from foldopt.refine.surrogate import MARGIN, POSITION_MARGIN, stepped
    from foldopt.trajectory import sample_rates

    def rows_at(x):
        q = stepped(traj, x, robot).q
        v, a = sample_rates(traj.t, q)
        return np.concatenate([v.T.ravel(), a.T.ravel(), q.T.ravel()])

    n = len(c)
    base = rows_at(np.zeros(n))
    A = np.column_stack([rows_at(np.eye(n)[i]) - base for i in range(n)])  # linear in c
    v0, a0 = sample_rates(traj.t, traj.q)

    def band(limit, value):  # within MARGIN of a limit, or the base's own value if nearer
        return np.minimum(limit, np.maximum(MARGIN * limit, np.abs(value)))

    vl = np.concatenate([band(lim.velocity[j], v0[:, j]) for j in range(4)])
    al = np.concatenate([band(lim.acceleration[j], a0[:, j]) for j in range(4)])
    lo = np.concatenate(
        [
            -vl,
            -al,
            np.concatenate(
                [np.minimum(traj.q[:, j], lim.lower[j] + POSITION_MARGIN) for j in range(4)]
            ),
        ]
    )
    hi = np.concatenate(
        [
            vl,
            al,
            np.concatenate(
                [np.maximum(traj.q[:, j], lim.upper[j] - POSITION_MARGIN) for j in range(4)]
            ),
        ]
    )
    A = np.vstack([A, np.eye(n)])
    value = np.concatenate([base + A[:-n] @ c, c])
    lo, hi = np.r_[lo, np.full(n, -radius)], np.r_[hi, np.full(n, radius)]
    scale = np.linalg.norm(A, axis=1) + 1e-300
    violation = float(np.max(np.r_[(lo - value) / scale, (value - hi) / scale, 0.0]))
    at_hi, at_lo = (hi - value) / scale < 1e-9, (value - lo) / scale < 1e-9
    normals = np.vstack([A[at_hi], -A[at_lo]]).T
    gradient = 2 * J.T @ (error + J @ c)
    moved = scale[:-n] > 1e-12 * scale.max()  # rows that some coefficient changes
    limits_active = int(np.sum((at_hi[:-n] | at_lo[:-n]) & moved))
    if normals.shape[1] == 0:
        return violation, float(np.linalg.norm(gradient)), limits_active
    _, residual = nnls(
        normals / scale[np.r_[np.nonzero(at_hi)[0], np.nonzero(at_lo)[0]]],
        -gradient,
        maxiter=50 * normals.shape[1],
    )
    return violation, residual / float(np.linalg.norm(gradient)), limits_active


def test_the_surrogate_step_is_the_constrained_least_squares_optimum(small):
    """The step solves its QP: against SciPy's bounded least squares where only the trust
    radius binds, and by its KKT conditions, rebuilt independently, where the limits bind."""
    from dataclasses import replace

    from scipy.optimize import lsq_linear

    from foldopt.refine.surrogate import STEPS, step_within_limits

    problem, plan, _ = small
    traj, lim = plan.trajectory, problem.robot.limits
    rng = np.random.default_rng(3)
    n, m = 2 * STEPS, 2 * len(problem.target)
    loose = replace(
        lim,
        lower=lim.lower - 10.0,
        upper=lim.upper + 10.0,
        velocity=100 * lim.velocity,
        acceleration=100 * lim.acceleration,
    )
    for _ in range(3):  # only the trust radius binds: the bounded least-squares solution
        J = 0.01 * rng.normal(size=(m, n))
        error = 0.01 * rng.normal(size=m)
        c = step_within_limits(traj, loose, error, J, radius=0.2)
        want = lsq_linear(J, -error, bounds=(-0.2, 0.2), method="bvls", tol=1e-14).x
        assert np.abs(c).max() == pytest.approx(0.2)  # the radius is active
        np.testing.assert_allclose(c, want, rtol=0, atol=1e-9)
    for radius in (10.0, 50.0):  # the limits bind (with some of the radius bounds, at 10)
        rng = np.random.default_rng(11)
        J = 0.01 * rng.normal(size=(m, n))
        error = rng.normal(size=m)
        c = step_within_limits(traj, lim, error, J, radius=radius)
        got = _kkt_certificate(traj, lim, problem.robot, error, J, radius, c)
        violation, residual, active = got
        assert violation < 1e-9 and residual < 1e-6 and active > 0, (radius, got)


def test_a_surrogate_step_with_no_solution_is_a_solver_error(small):
    from dataclasses import replace

    from foldopt.refine.surrogate import STEPS, step_within_limits
    from foldopt.trajectory import sample_rates

    problem, plan, _ = small
    traj, lim = plan.trajectory, problem.robot.limits
    v0, _ = sample_rates(traj.t, traj.q)
    slow = replace(lim, velocity=0.1 * np.abs(v0).max(axis=0))  # the base is far too fast
    J = np.ones((2 * len(problem.target), 2 * STEPS))
    with pytest.raises(SolverError, match="the step's QP"):
        step_within_limits(traj, slow, np.ones(len(J)), J, radius=1e-3)


def test_markers_workflow_with_the_surrogate_law(tmp_path):
    from foldopt import load_problem

    path, out = _problem_file(tmp_path)
    problem = load_problem(path)
    reality = ModelExecutor({"lam": 0.9 * problem.cloth.lam_s_per_m, "sag": 0.2})
    first = _trial(problem, out, reality, tmp_path / "trial0.csv")
    api.refine_to_folder(out, markers=first, law="surrogate", surrogate=ModelExecutor())
    saved = json.loads((out / "refine.json").read_text())
    assert saved["law"] == "surrogate" and saved["surrogate_runs"] == 21  # 2 x 10 steps + base
    written = json.loads((out / "plan.json").read_text())
    assert written["status"] == "qp_solved" and written["refine"]["executed"] is False
    second = _trial(problem, out, reality, tmp_path / "trial1.csv")
    r = api.refine_to_folder(out, markers=second, surrogate=ModelExecutor())
    assert [it.index for it in r.iterations] == [0, 1]
    assert r.iterations[1].rms_m < r.iterations[0].rms_m  # the step through the surrogate helped
    assert all(it.plan.limits.ok for it in r.iterations)


def test_a_markers_update_keeps_its_historys_sensitivity(tmp_path):
    """The sensitivity is the history's: a later trial without ``--sensitivity`` goes on with
    it, another one is refused before anything runs, a history without one takes the given;
    the law is the history's."""
    from foldopt.refine.trial import history_sources

    path, out = _problem_file(tmp_path)
    assert history_sources(out, None) == (None, None)  # no history yet: the defaults
    assert history_sources(out, "physics") == (None, "physics")
    (out / "refine.json").write_text(
        json.dumps({"law": "surrogate", "sensitivity": "physics", "next": {}})
    )
    assert history_sources(out, None) == ("surrogate", "physics")
    assert history_sources(out, "physics") == ("surrogate", "physics")
    before = (out / "refine.json").read_text()
    with pytest.raises(SolverError, match="use --sensitivity physics") as err:
        api.refine_to_folder(out, markers=tmp_path / "never-read.csv", sensitivity="surrogate")
    assert "\n" not in str(err.value) and (out / "refine.json").read_text() == before
    (out / "refine.json").write_text(json.dumps({"law": "identify", "next": {}}))
    assert history_sources(out, "surrogate") == ("identify", "surrogate")
    (out / "refine.json").write_text(json.dumps({"law": "surrogate", "sensitivity": 1}))
    with pytest.raises(DataError, match="refine.json: unknown sensitivity 1"):
        history_sources(out, None)
    (out / "refine.json").write_text("[1, 2")
    with pytest.raises(DataError, match="not a refine history"):
        history_sources(out, None)


def test_a_markers_update_records_its_sensitivity_and_law(tmp_path):
    """The first update on the default surrogate (a coarser physics cloth) records where its
    sensitivity came from; a later update with another law given goes on with the history's."""
    from foldopt import load_problem

    path, out = _problem_file(tmp_path)
    problem = load_problem(path)
    reality = ModelExecutor({"lam": 0.9 * problem.cloth.lam_s_per_m, "sag": 0.2})
    first = _trial(problem, out, reality, tmp_path / "trial0.csv")
    api.refine_to_folder(out, markers=first, law="surrogate")
    saved = json.loads((out / "refine.json").read_text())
    assert saved["law"] == "surrogate" and saved["sensitivity"] == "surrogate"
    assert saved["surrogate_runs"] == 21
    second = _trial(problem, out, reality, tmp_path / "trial1.csv")
    r = api.refine_to_folder(out, markers=second, law="ilc")  # the history's law goes on
    saved = json.loads((out / "refine.json").read_text())
    assert r.law == "surrogate" and saved["sensitivity"] == "surrogate"
    assert [e["iteration"] for e in saved["iterations"]] == [0, 1]


@pytest.mark.parametrize(
    ("rows", "cols", "grid"),
    [(20, 20, (10, 10)), (12, 12, (6, 6)), (17, 16, (17, 16)), (21, 11, (11, 6))],
)
def test_the_default_surrogate_is_a_coarser_cloth_of_square_cells(tmp_path, rows, cols, grid):
    from foldopt import problem_from_string
    from foldopt.refine.surrogate import SURROGATE_STEP_S, surrogate_cloth

    problem = problem_from_string(problem_text(rows, cols, 0.3))
    got = surrogate_cloth(problem)
    assert got == {"grid": grid, "timestep_s": SURROGATE_STEP_S}
    # square cells: the physics refuses others (17 x 16 has no coarser grid of them)
    assert (grid[0] - 1) * (cols - 1) == (grid[1] - 1) * (rows - 1)


def test_the_secant_update_matches_the_measured_change():
    from foldopt.refine.surrogate import Sensitivity

    rng = np.random.default_rng(1)
    s = Sensitivity(rng.normal(size=(6, 4)), 5)
    c, change = rng.normal(size=4), rng.normal(size=6)
    new = s.corrected(c, change)
    np.testing.assert_allclose(new.jacobian @ c, change)  # the step now predicts what it did
    d = rng.normal(size=4)
    d -= (d @ c) / (c @ c) * c
    np.testing.assert_allclose(new.jacobian @ d, s.jacobian @ d)  # unchanged across the step
    assert s.corrected(np.zeros(4), change) is s  # no step, nothing learnt


# ---------------------------------------------------------------- the check of the refined plan
def test_the_check_re_runs_the_plan_as_the_loop_measures_it(tmp_path):
    """Unperturbed re-runs reproduce the loop's execution (default horizon) exactly, on the
    executor's own physics settings (the engine is deterministic), with no spread; perturbed
    ones are each measured like an execution."""
    from foldopt import load_problem
    from foldopt.refine import check_plan, measure

    path = tmp_path / "small.toml"
    path.write_text(LINE_TOML)
    problem = load_problem(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldoptWarning)
        plan = solve(problem, fold=False)
    target = problem.target
    figures = []
    for overrides in ({}, {"drag_normal": 3.0}):
        physics = PhysicsExecutor(overrides, runner=Runner.serial())
        once = measure(problem, physics.execute(problem, plan.trajectory), target).hand1
        same = check_plan(problem, plan, physics, runs=2, perturb_m=0.0)
        assert same.error is None and same.runs == 2
        np.testing.assert_array_equal(same.rms_m, [once.rms_m, once.rms_m])
        np.testing.assert_allclose(same.spread_m, 0.0, atol=1e-15)
        figures.append(once.rms_m)
    # the overrides reached the re-runs: another cloth, another figure
    assert abs(figures[1] - figures[0]) > 1e-4
    moved = check_plan(problem, plan, physics, runs=3)
    assert moved.seeds == (1, 2, 3) and np.all(np.isfinite(moved.rms_m))
    assert np.all(moved.spread_m > 0)  # three different perturbations, three profiles
    assert moved.as_dict()["physics_profile_rms_m"]["count"] == 3
    # the re-runs' mean, measured as an ensemble execution of those members is
    ensemble = physics.but(ensemble=3, seed=1)
    as_loop = measure(problem, ensemble.execute(problem, plan.trajectory), target).hand1.rms_m
    assert moved.mean_rms_m == pytest.approx(as_loop, abs=1e-15)
    # after a loop on ensembles of 3 (seeds 0-2) the check's members are fresh ones
    assert check_plan(problem, plan, physics.but(ensemble=3), runs=2).seeds == (3, 4)
    with pytest.raises(SolverError, match="at least 2 re-runs"):
        check_plan(problem, plan, physics, runs=1)
    with pytest.raises(PhysicsError, match="perturb_m"):
        check_plan(problem, plan, physics, runs=2, perturb_m=float("nan"))


def test_a_failed_check_is_recorded_not_raised(small):
    from foldopt.refine import check_plan

    problem, plan, _ = small
    physics = PhysicsExecutor(
        engine=f"{__name__}:_diverging", runner=Runner.serial(), horizon_s=0.0
    )
    c = check_plan(problem, plan, physics, runs=2)
    assert c.runs == 2 and c.rms_m.size == 0 and "diverged at t = 0.1000 s" in c.error
    assert c.median_rms_m is None and c.as_dict()["error"] == c.error
    assert c.line().startswith("check: a re-run of the refined plan failed")


def _diverging(*args, perturb_m=0.0, seed=0, **kwargs):
    """A physics engine whose every run diverges."""
    raise PhysicsError("stand-in: diverged at t = 0.1000 s")


class _Noisy(ModelExecutor):
    """'reality' with a random rigid offset of the whole cloth per member (sd ``sd_m`` per
    coordinate), ``members`` of them an execution: the chaos of a stop as a stand-in."""

    def __init__(self, overrides, members: int, sd_m: float, seed: int) -> None:
        super().__init__(overrides)
        self.members, self.sd_m = members, sd_m
        self.rng = np.random.default_rng(seed)

    def execute(self, problem, trajectory):
        from dataclasses import replace

        base = super().execute(problem, trajectory)
        offsets = self.rng.normal(0.0, self.sd_m, (self.members, 3))
        offsets[:, 1] = 0.0  # in the side view's plane
        members = tuple(replace(base, cloth=base.cloth + off) for off in offsets)
        return replace(members[0], members=members) if self.members > 1 else members[0]


def test_an_ensemble_loop_learns_the_mean_where_single_executions_wander(small):
    """Each execution's members scatter by sd 4 mm about the stand-in's cloth (a rigid offset
    each). Measured one at a time, the loop chases each draw and keeps a lucky one; measured
    as the mean of 16 (a quarter of the noise), it returns the plan the noiseless loop finds."""
    problem, plan, reality = small
    sd = 4e-3
    overrides = {"lam": 0.9 * problem.cloth.lam_s_per_m, "sag": 0.2}
    results = {}
    for members in (1, 16):
        noisy = _Noisy(overrides, members, sd, seed=11)
        r = refine(problem, plan, noisy, iterations=6, tol_m=0.0, law="identify")
        assert r.best.rms_m <= r.iterations[0].rms_m  # never worse in the mean than its start
        assert all(it.plan.limits.ok for it in r.iterations)  # every plan within the limits
        assert all(it.measured.members == members for it in r.iterations)
        results[members] = r
    spread = results[16].best.measured.spread_m
    # a rigid offset moves every joint alike: a member's RMS distance from the mean is the
    # norm of its offset's (x, z) part (median of a chi with 2 dof: 1.18 sd)
    assert 0.6 * sd < spread < 2.0 * sd
    assert results[1].best.measured.spread_m == 0.0
    # each returned plan on 64 fresh members: their mean has noise sd sqrt(2) / 8 of its own
    # (0.7 mm RMS); the ensemble loop's plan is within twice that of the target, the single
    # loop's is not, and its own best figure was a lucky draw
    fresh = _Noisy(overrides, 64, sd, seed=99)
    mean_rms = {
        m: measure(
            problem, fresh.execute(problem, r.best.plan.trajectory), problem.target
        ).hand1.rms_m
        for m, r in results.items()
    }
    floor = 2 * sd * np.sqrt(2) / 8
    assert mean_rms[16] < floor < mean_rms[1]
    assert results[1].best.rms_m < mean_rms[1]


def test_refine_folder_with_an_ensemble_records_the_mean_and_spread(tmp_path):
    """``--ensemble K``: each execution K perturbed physics runs; refine.json's iterations give
    the mean's error, the spread and the member count; an ensemble of a recorded trial is
    refused."""
    path = tmp_path / "small.toml"
    path.write_text(LINE_TOML)
    api.solve_to_folder(path, tmp_path / "plan")
    r = api.refine_to_folder(tmp_path / "plan", iterations=1, law="ilc", check=0, ensemble=2)
    (entry,) = json.loads((tmp_path / "plan" / "refine.json").read_text())["iterations"]
    assert entry["members"] == 2 and entry["spread_rms_m"] > 0
    assert entry["mean_profile_rms_m"] == pytest.approx(r.best.rms_m, abs=1e-15)
    with pytest.raises(SolverError, match="ensemble runs on the physics"):
        api.refine_to_folder(tmp_path / "plan", markers=path, ensemble=2, check=0)


def test_the_physics_sensitivity_is_the_finite_differences_of_what_the_loop_measures(tmp_path):
    """``--sensitivity physics``: the surrogate is the executed physics as the executions'
    ensemble, so each column of J is the change of exactly the mean the loop measures (the same
    seeded members, the stop independent of the fold horizon) for a unit step; refine.json
    names the source and counts every member run."""
    from foldopt import load_problem
    from foldopt.plan import read_plan
    from foldopt.refine.surrogate import STEPS, physics_surrogate, sensitivity, stepped

    path = tmp_path / "small.toml"
    path.write_text(LINE_TOML)
    api.solve_to_folder(path, tmp_path / "plan")
    problem = load_problem(path)
    traj = read_plan(problem, tmp_path / "plan").trajectory
    executor = PhysicsExecutor(ensemble=2)  # the loop's, with the fold horizon
    sens = sensitivity(problem, traj, physics_surrogate(executor))
    assert sens.runs == 2 * (2 * STEPS + 1) and sens.jacobian.shape[1] == 2 * STEPS
    target = problem.target_profile
    base = measure(problem, executor.execute(problem, traj), target).profile
    for i in (0, STEPS):  # a slider step and a wrist step
        moved = stepped(traj, np.eye(2 * STEPS)[i], problem.robot)
        change = measure(problem, executor.execute(problem, moved), target).profile - base
        np.testing.assert_allclose(sens.jacobian[:, i], change.ravel(), rtol=0, atol=1e-12)
    assert np.abs(sens.jacobian).max() > 1e-4  # a unit step moves the stop (m)
    api.refine_to_folder(
        tmp_path / "plan", iterations=2, check=0, ensemble=2, sensitivity="physics"
    )
    summary = json.loads((tmp_path / "plan" / "refine.json").read_text())
    assert summary["sensitivity"] == "physics"
    assert summary["surrogate_runs"] == 2 * (2 * STEPS + 1)  # the step was taken through it
    with pytest.raises(SolverError, match="--sensitivity must be one of"):
        api.refine_to_folder(tmp_path / "plan", check=0, sensitivity="model")


def test_a_lucky_draw_is_told_by_the_figure_the_loop_chose_by():
    """A single execution's figure against the fresh re-runs' median; an ensemble's mean
    against the fresh members' mean (each member is farther from the target than their mean:
    on hook 68 mm each against 56 mm for the mean, where the loop's best mean was 52 mm)."""
    from types import SimpleNamespace

    from foldopt.refine import Check, warn_if_lucky

    check = Check((4, 5), np.array([0.066, 0.070]), np.array([0.02, 0.02]), 1e-6, None, 0.0556)
    for members, lucky in ((4, False), (1, True)):
        best = SimpleNamespace(rms_m=0.052, measured=SimpleNamespace(members=members))
        result = SimpleNamespace(check=check, best=best)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warn_if_lucky("plan", result, 0.005)
        assert bool(caught) == lucky, members
    assert "their mean 55.6 mm" in check.line()
    assert "their mean n/a" in Check((1, 2), np.zeros(2), np.zeros(2), 1e-6).line()
