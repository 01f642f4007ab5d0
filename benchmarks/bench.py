"""``make bench``: foldopt's speed figures, printed and written to ``out/bench.json``.

Each figure is the median over repeated runs (seconds); ratios are measured side by side in
the same run, because the machine is shared and noisy. ``python benchmarks/bench.py --only NAME``
runs a subset. This script is not part of the installed package: it runs against the installed
foldopt.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from foldopt.errors import FoldoptError
from foldopt.trajectory import min_jerk

BENCHES: dict[str, Callable[[dict], None]] = {}


def bench(name: str):
    """Register a benchmark writing its figures into the results dict."""

    def register(fn):
        BENCHES[name] = fn
        return fn

    return register


def median_time(fn, repeat: int = 15, warmup: int = 1) -> float:
    """Median wall time (s) of ``fn()`` over ``repeat`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _paper_swing(problem):
    from foldopt.trajectory import Trajectory

    t = np.arange(401) / 1000.0
    s = t / 0.4
    mj = min_jerk(s)
    q = np.column_stack([0.15 - 0.3 * mj, 0.6 - 1.4 * mj, 0.15 - 0.3 * mj, 0.6 - 1.4 * mj])
    return Trajectory(t, q)


@bench("forward")
def _forward(results: dict) -> None:
    from foldopt.problem import problem_from_string
    from foldopt.simulate import simulate

    problem = problem_from_string(
        "[cloth]\nrows = 20\ncols = 20\nlink = 0.02\n[motion]\nduration = 0.4\n"
    )
    traj = _paper_swing(problem)
    results["forward_s"] = median_time(lambda: simulate(problem, traj, fold=False))
    results["forward_casadi_s"] = median_time(
        lambda: simulate(problem, traj, backend="casadi", fold=False), repeat=5
    )
    results["forward_casadi_over_numpy"] = results["forward_casadi_s"] / results["forward_s"]
    sim = simulate(problem, traj, fold=False)
    from foldopt.fold import fold_after

    results["fold_s"] = median_time(
        lambda: fold_after(problem.cloth, sim.t, sim.hands, sim.cloth[-1], 0.5, 0.03), repeat=5
    )


def _paper_fold_text(shift_m: float = 0.0) -> str:
    path = Path(__file__).resolve().parents[1] / "problems" / "paper_fold.toml"
    text = path.read_text()
    return text.replace("center = [0.0, -0.12]", f"center = [0.0, {-0.12 + shift_m}]")


@bench("solve")
def _solve(results: dict) -> None:
    import warnings

    from foldopt import planners
    from foldopt.errors import FoldoptWarning
    from foldopt.planners import optimize
    from foldopt.problem import problem_from_string

    warnings.simplefilter("ignore", FoldoptWarning)
    t0 = time.perf_counter()
    plan = planners.solve(problem_from_string(_paper_fold_text()), fold=False)
    results["solve_first_call_s"] = time.perf_counter() - t0

    def cold():
        planners.clear_cache()
        return planners.solve(problem_from_string(_paper_fold_text()), fold=False)

    results["solve_cold_s"] = median_time(cold, repeat=5, warmup=0)
    moved = problem_from_string(_paper_fold_text(shift_m=0.002))
    plan = planners.solve(problem_from_string(_paper_fold_text()), fold=False)
    results["solve_warm_s"] = median_time(
        lambda: optimize.plan_optimize(moved, warm_start=plan.solution), repeat=5, warmup=0
    )
    warm = optimize.plan_optimize(moved, warm_start=plan.solution)
    results["solve_cold_profile_rms_m"] = plan.error.rms_m
    results["solve_warm_profile_rms_m"] = warm.error.rms_m
    results["solve_warm_over_cold"] = results["solve_warm_s"] / results["solve_cold_s"]


def bench_fit_lambda(repeat: int = 5) -> float:
    """Median wall time (s) of :func:`~foldopt.identify.fit_lambda` on a 20 x 20 trial.

    :func:`synthetic_trial` with lambda = 1 s/m, 0.4 s at 1 kHz and a 0.1 s hold after the
    motion (the default window leaves it out), every joint a marker, 0.5 mm noise on all of
    them (hands too). The data are built in memory; reading a file is not timed.
    """
    from foldopt.cloth import ClothModel
    from foldopt.identify import fit_lambda, markers_from_cloth, synthetic_trial

    model = ClothModel(rows=20, cols=20, link_m=0.02, lam_s_per_m=1.0)
    t, cloth = synthetic_trial(model, noise_m=5e-4, hold_s=0.1)
    data = markers_from_cloth(t, cloth, source="<bench>")
    return median_time(lambda: fit_lambda(model, data), repeat=repeat, warmup=0)


@bench("fit_lambda")
def _fit_lambda(results: dict) -> None:
    results["fit_lambda_s"] = bench_fit_lambda()


@bench("physics")
def _physics(results: dict) -> None:
    import warnings
    from dataclasses import replace

    from foldopt import planners
    from foldopt.errors import FoldoptWarning
    from foldopt.problem import problem_from_string
    from foldopt.simulate import simulate
    from foldopt.verify import verify

    warnings.simplefilter("ignore", FoldoptWarning)
    problem = problem_from_string(_paper_fold_text())
    plan = planners.solve(problem)
    forward = median_time(lambda: simulate(problem, plan.trajectory, fold=False))
    with _FreshSettleCache():
        v = verify(problem, plan.trajectory)  # settles from scratch
        warm = verify(problem, plan.trajectory)  # the settled state reused
        coarse = _coarse_physics(problem, v, (10, 10))
        implicit = _coarse_physics(problem, v, (10, 10), bending_force="implicit")
        implicit_full = verify(
            replace(problem, physics=replace(problem.physics, bending_force="implicit")),
            plan.trajectory,
        )
    results["physics_s"] = v.physics.wall_time_s
    results["physics_warm_s"] = warm.physics.wall_time_s
    results["physics_warm_over_cold"] = warm.physics.wall_time_s / v.physics.wall_time_s
    results["physics_coarse_s"] = coarse.wall_time_s
    results["physics_coarse_over_full"] = coarse.wall_time_s / v.physics.wall_time_s
    stop = v.model.stop_index
    gap = np.linalg.norm(coarse.cloth[stop] - v.physics.cloth[stop], axis=-1)
    results["physics_coarse_stop_rms_m"] = float(np.sqrt(np.mean(gap**2)))
    results["physics_coarse_implicit_s"] = implicit.wall_time_s
    results["physics_implicit_over_explicit_coarse"] = implicit.wall_time_s / coarse.wall_time_s
    results["physics_implicit_over_explicit"] = (
        implicit_full.physics.wall_time_s / v.physics.wall_time_s
    )
    gap = np.linalg.norm(implicit.cloth[stop] - coarse.cloth[stop], axis=-1)
    results["physics_implicit_stop_rms_m"] = float(np.sqrt(np.mean(gap**2)))
    results["physics_forward_s"] = forward
    results["physics_over_forward"] = v.physics.wall_time_s / forward
    results["physics_profile_rms_m"] = v.physics_profile.rms_m
    results["model_vs_physics_motion_rms_m"] = v.model_vs_physics_motion_rms_m


@bench("refine")
def _refine(results: dict) -> None:
    import warnings

    from foldopt import planners
    from foldopt.errors import FoldoptWarning
    from foldopt.execution import PhysicsExecutor, Runner, local_cluster
    from foldopt.problem import problem_from_string
    from foldopt.refine import refine
    from foldopt.refine.settings import ENSEMBLE
    from foldopt.refine.surrogate import default_surrogate

    warnings.simplefilter("ignore", FoldoptWarning)
    problem = problem_from_string(_paper_fold_text())
    plan = planners.solve(problem, fold=False)
    with local_cluster(2) as client:
        runner = Runner(client=client)
        surrogate = default_surrogate(problem, runner)
        for members, name in ((1, "refine"), (ENSEMBLE, "refine_ensemble")):
            t0 = time.perf_counter()
            r = refine(
                problem,
                plan,
                # one run in this process; an ensemble's members on the workers
                PhysicsExecutor(
                    horizon_s=0.0, ensemble=members, runner=runner if members > 1 else None
                ),
                iterations=10,
                law="surrogate",
                surrogate=surrogate,
            )
            results[f"{name}_s"] = time.perf_counter() - t0
            results[f"{name}_iterations"] = float(len(r.iterations))
            results[f"{name}_surrogate_runs"] = float(r.settings["surrogate_runs"])
            results[f"{name}_start_rms_m"] = r.iterations[0].rms_m
            results[f"{name}_best_rms_m"] = r.best.rms_m  # of the members' mean


def _batch_jobs(count: int, rows: int = 10, link_m: float = 0.04) -> list:
    """``count`` physics runs of a paper-like swing (0.4 s, then a 0.3 s fold), each with its
    settled state perturbed by 1e-6 m (seed k): a 10 x 10 cloth of 0.36 m, default settings."""
    from foldopt.execution import PhysicsJob

    t = np.arange(401) / 1000.0
    s = t / 0.4
    blend = min_jerk(s)
    pos = np.zeros((t.size, 2, 3))
    pos[:, 1, 1] = (rows - 1) * link_m
    pos[:, :, 0] = (-0.25 * blend)[:, None]
    pos[:, :, 2] = (0.3 * blend)[:, None]
    return [
        PhysicsJob(rows, rows, link_m, t, pos, horizon_s=0.3, perturb_m=1e-6, seed=k)
        for k in range(count)
    ]


@bench("physics_batch")
def _physics_batch(results: dict) -> None:
    """16 runs one after another against the same 16 on 2 local workers, interleaved in 4
    rounds of 4 so that a change of the machine's load hits both sides alike."""
    from foldopt.execution import Runner, local_cluster

    jobs = _batch_jobs(16)
    serial_s = parallel_s = 0.0
    serial, parallel = [], []
    t0 = time.perf_counter()
    with local_cluster(2) as client:
        results["physics_batch_cluster_start_s"] = time.perf_counter() - t0
        Runner(client=client).run(jobs[:2], progress=False)  # workers import the engine
        for r in range(4):
            chunk = jobs[4 * r : 4 * r + 4]
            t0 = time.perf_counter()
            serial += Runner.serial().run(chunk, progress=False)
            serial_s += time.perf_counter() - t0
            t0 = time.perf_counter()
            parallel += Runner(client=client).run(chunk, progress=False)
            parallel_s += time.perf_counter() - t0
        t0 = time.perf_counter()
    results["physics_batch_cluster_stop_s"] = time.perf_counter() - t0
    results["physics_batch_serial_s"] = serial_s
    results["physics_batch_parallel_s"] = parallel_s
    results["physics_batch_run_serial_s"] = statistics.median(o.wall_time_s for o in serial)
    results["physics_batch_run_worker_s"] = statistics.median(o.wall_time_s for o in parallel)
    results["physics_batch_identical"] = float(
        all(
            a.ok and b.ok and np.array_equal(a.run.cloth, b.run.cloth)
            for a, b in zip(serial, parallel, strict=True)
        )
    )
    # the machine is shared (and the kernel shares CPU between sessions, not processes): also
    # the speedup if each worker had a core, from CPU times: serial total / busiest worker's
    per_worker: dict = {}
    for o in parallel:
        per_worker[o.worker] = per_worker.get(o.worker, 0.0) + o.cpu_time_s
    results["physics_batch_serial_cpu_s"] = sum(o.cpu_time_s for o in serial)
    results["physics_batch_speedup_cpu"] = results["physics_batch_serial_cpu_s"] / max(
        per_worker.values()
    )
    results["physics_batch_speedup"] = serial_s / parallel_s
    results["physics_batch_speedup_cold"] = serial_s / (
        parallel_s
        + results["physics_batch_cluster_start_s"]
        + results["physics_batch_cluster_stop_s"]
    )


def fit_physics_case(rows: int = 6, link_m: float = 0.04, duration_s: float = 0.15):
    """(problem, trial) of the fit-physics benchmark: a coarse cloth (6 x 6, 0.04 m links,
    settle 0.1 s, 1 ms steps) swung 0.15 m back and up in 0.15 s, exported from the physics
    with membrane 1200 N/m, 1 mm noise on the non-corner markers (seed 0)."""
    from dataclasses import replace

    from foldopt.identify import markers_from_cloth
    from foldopt.physics import simulate_cloth
    from foldopt.problem import problem_from_string

    problem = problem_from_string(
        f"[cloth]\nrows = {rows}\ncols = {rows}\nlink = {link_m}\n[motion]\nduration = 0.4\n"
        "[physics]\nsettle = 0.1\ntimestep = 0.001\n"
    )
    t = np.arange(round(duration_s * 1000) + 1) / 1000.0
    s = t / duration_s
    blend = min_jerk(s)
    pos = np.zeros((t.size, 2, 3))
    pos[:, 1, 1] = (rows - 1) * link_m
    pos[:, :, 0] = (-0.15 * blend)[:, None]
    pos[:, :, 2] = (0.15 * blend)[:, None]
    settings = replace(problem.physics, membrane_stiffness=1200.0)
    run = simulate_cloth(rows, rows, link_m, t, pos, settings, sample_dt_s=1e-3)
    noise = np.random.default_rng(0).normal(scale=1e-3, size=run.cloth.shape)
    noise[:, 0, [0, -1]] = 0.0
    return problem, markers_from_cloth(run.t, run.cloth + noise, source="bench")


@bench("fit_physics")
def _fit_physics(results: dict) -> None:
    """One parameter (membrane) on one trial, on a warm local cluster of 2 workers."""
    from foldopt.execution import Runner, local_cluster
    from foldopt.identify import fit_physics

    problem, trial = fit_physics_case()
    with local_cluster(2) as client:
        t0 = time.perf_counter()
        fit = fit_physics(
            problem, [trial], fit=("membrane_stiffness",), runner=Runner(client=client)
        )
        results["fit_physics_s"] = time.perf_counter() - t0
    results["fit_physics_runs"] = float(fit.runs_used)
    results["fit_physics_error"] = fit.values["membrane_stiffness"] / 1200.0 - 1


@bench("fold")
def _fold(results: dict) -> None:
    """Fold-search evaluations (problems/fold.toml's search cloth) per minute: 8 candidates
    one after another against the same 8 on 2 local workers, in 2 interleaved rounds of 4."""
    from foldopt.execution import PhysicsExecutor, Runner, local_cluster
    from foldopt.foldsearch import search_cloth

    problem, trajs = _fold_candidates(8)
    grid = search_cloth(problem)  # the search's own cloth ([search] grid and timestep)
    serial_s = parallel_s = 0.0
    PhysicsExecutor(grid, runner=Runner.serial()).execute(
        problem, trajs[0]
    )  # settle cached, imports warm
    with local_cluster(2) as client:
        coarse = PhysicsExecutor(grid, runner=Runner(client=client))
        coarse.execute_many(problem, trajs[:2])  # workers import the engine
        for r in range(2):
            chunk = trajs[4 * r : 4 * r + 4]
            t0 = time.perf_counter()
            PhysicsExecutor(grid, runner=Runner.serial()).execute_many(problem, chunk)
            serial_s += time.perf_counter() - t0
            t0 = time.perf_counter()
            coarse.execute_many(problem, chunk)
            parallel_s += time.perf_counter() - t0
    results["fold_evaluations_per_min_serial"] = 8 * 60.0 / serial_s
    results["fold_evaluations_per_min_2_workers"] = 8 * 60.0 / parallel_s
    results["fold_parallel_speedup"] = serial_s / parallel_s


@bench("robust_fold")
def _robust_fold(results: dict) -> None:
    """``foldopt fold problems/fold.toml`` with its default budget and seed, as a user runs it
    (2 local workers): its wall time, physics runs and the robustness its ``fold.json``
    certifies (the judge's trials). Minutes: the longest benchmark."""
    import json
    import tempfile
    import warnings

    from foldopt import api
    from foldopt.errors import FoldoptWarning

    warnings.simplefilter("ignore", FoldoptWarning)
    path = Path(__file__).resolve().parents[1] / "problems" / "fold.toml"
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        outcome = api.fold_to_folder(path, Path(tmp) / "fold", progress=False)
        results["robust_fold_s"] = time.perf_counter() - t0
        summary = json.loads((Path(tmp) / "fold" / "fold.json").read_text())
    results["robust_fold_runs"] = float(outcome.runs_this_call)
    robust = summary.get("robustness") or {}
    rate = robust.get("success_rate")  # None without trials
    results["robust_fold_success_rate"] = float("nan") if rate is None else float(rate)
    low, high = robust.get("interval") or (float("nan"), float("nan"))
    results["robust_fold_interval_low"], results["robust_fold_interval_high"] = low, high


def _fold_candidates(count: int, seed: int = 0) -> tuple:
    """``problems/fold.toml`` and ``count`` feasible candidates of its family, drawn like a
    first generation."""
    from foldopt.foldsearch import family_of
    from foldopt.problem import load_problem

    problem = load_problem(Path(__file__).resolve().parents[1] / "problems" / "fold.toml")
    fam = family_of(problem)
    rng = np.random.default_rng(seed)
    trajs = []
    while len(trajs) < count:
        try:
            trajs.append(fam.trajectory(fam.from_unit(rng.uniform(0.2, 0.8, fam.dimension))))
        except FoldoptError:
            continue
    return problem, trajs


def _batch_rate(problem, trajs, settings: dict, repeat: int = 1) -> tuple[float, float]:
    """Runs per second of the batch engine on the candidates (one in-process call, after a
    first one that compiles), and the first call's extra time (s): the compile."""
    from foldopt.execution import PhysicsExecutor, Runner

    ex = PhysicsExecutor({"engine": "batch", **settings}, runner=Runner.serial())
    t0 = time.perf_counter()
    ex.execute_many(problem, trajs)
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        ex.execute_many(problem, trajs)
        times.append(time.perf_counter() - t0)
    best = statistics.median(times)
    return len(trajs) / best, first - best


_PEAK = """
import resource, sys
from foldopt.execution import PhysicsExecutor, Runner
from foldopt.foldsearch.capture import capture_of_execution, goal_of
sys.path.insert(0, {here!r})
from bench import _fold_candidates
problem, trajs = _fold_candidates(8)
settings = {{"engine": "batch", "precision": "float32"}}
ex = PhysicsExecutor(settings, runner=Runner.serial(), keep_from_stop={keep})
ex.execute_many(problem, trajs[:2])
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
batch = [trajs[k % 8] for k in range({members})]
if {streamed}:  # as a fold search: each run measured on arrival, none held
    goal, captures = goal_of(problem), []
    heard = lambda n, e: captures.append(capture_of_execution(e, goal))
    ex.execute_many(problem, batch, on_done=heard, keep=False)
    held = 0.0
else:
    runs = ex.execute_many(problem, batch)
    held = sum(r.cloth.nbytes + r.hands.nbytes + r.t.nbytes for r in runs) / 2**20
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(held, before / 1024, peak / 1024)
"""


@bench("batch")
def _batch(results: dict) -> None:
    """The batch engine against the MuJoCo engine on fold.toml's candidates (10 x 10 judge
    cloth, motion + 0.3 s fold, settled state reused), side by side in one run: the batch
    engine in this process (XLA on both cores), MuJoCo on 2 local workers."""
    import subprocess
    import sys

    from foldopt.execution import PhysicsExecutor, Runner, local_cluster

    problem, trajs = _fold_candidates(64)
    mujoco_n = 16
    with local_cluster(2) as client:
        ex = PhysicsExecutor(runner=Runner(client=client))
        ex.execute_many(problem, trajs[:2])  # workers import, settle cached
        t0 = time.perf_counter()
        ex.execute_many(problem, trajs[:mujoco_n])
        mujoco_rate = mujoco_n / (time.perf_counter() - t0)
    rate32, compile32 = _batch_rate(problem, trajs, {"precision": "float32"})
    rate64, _ = _batch_rate(problem, trajs, {"precision": "float64"})
    full = {"precision": "float32", "grid": None}
    rate_full, _ = _batch_rate(problem, trajs[:16], full)
    mujoco_full = PhysicsExecutor({"grid": None}, runner=Runner.serial())
    mujoco_full.execute(problem, trajs[0])
    t0 = time.perf_counter()
    mujoco_full.execute_many(problem, trajs[:2])
    mujoco_full_rate = 2 / (time.perf_counter() - t0)
    results["batch_runs_per_s"] = rate32
    results["batch_runs_per_s_float64"] = rate64
    results["batch_compile_s"] = compile32
    results["batch_runs_per_s_20x20"] = rate_full
    results["mujoco_runs_per_s_2_workers"] = mujoco_rate
    results["batch_over_mujoco"] = rate32 / mujoco_rate
    results["batch_over_mujoco_20x20"] = rate_full / mujoco_full_rate
    forms = (
        (True, True, "batch_peak_mb"),
        (True, False, "batch_peak_held_mb"),
        (False, False, "batch_peak_full_mb"),
    )
    for keep, streamed, name in forms:
        here = str(Path(__file__).resolve().parent)
        script = _PEAK.format(here=here, members=1024, keep=keep, streamed=streamed)
        done = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, check=True
        )
        held, before, peak = map(float, done.stdout.split()[-3:])
        results[name] = peak
        if not streamed:
            results[name.replace("peak", "results")] = held
    results["batch_peak_over_start_mb"] = peak - before
    results["batch_peak_beyond_results_mb"] = peak - held


class _FreshSettleCache:
    """Context: an empty temporary settle cache (disk and memory), so that runs start cold."""

    def __enter__(self):
        import os
        import tempfile

        from foldopt.physics import settle

        self._dir = tempfile.TemporaryDirectory()
        self._old = os.environ.get("FOLDOPT_CACHE")
        os.environ["FOLDOPT_CACHE"] = self._dir.name
        settle.clear_memory()

    def __exit__(self, *exc):
        import os

        from foldopt.physics import settle

        if self._old is None:
            os.environ.pop("FOLDOPT_CACHE", None)
        else:
            os.environ["FOLDOPT_CACHE"] = self._old
        settle.clear_memory()
        self._dir.cleanup()


def _coarse_physics(problem, v, grid, **settings):
    """The physics run of verification ``v`` again on a coarser grid (settled from scratch),
    with ``settings`` changed."""
    from dataclasses import replace

    from foldopt.physics import simulate_cloth

    cloth = problem.cloth
    return simulate_cloth(
        cloth.rows,
        cloth.cols,
        cloth.link_m,
        v.model.t,
        v.model.hands,
        settings=replace(problem.physics, grid=grid, **settings),
        horizon_s=problem.fold.horizon_s,
        sample_dt_s=float(np.median(np.diff(v.model.t))),
        cache=False,
    )


@bench("engines")
def _engines(results: dict) -> None:
    """The paper_fold plan on both cloth engines, side by side in the same run."""
    import warnings

    from foldopt import planners
    from foldopt.errors import FoldoptWarning
    from foldopt.problem import problem_from_string
    from foldopt.verify import verify

    warnings.simplefilter("ignore", FoldoptWarning)
    runs = {}
    for engine in ("mujoco", "springs"):
        problem = problem_from_string(_paper_fold_text() + f'\n[physics]\nengine = "{engine}"\n')
        plan = planners.solve(problem)
        runs[engine] = verify(problem, plan.trajectory)
    mj, sp = runs["mujoco"], runs["springs"]
    stop = mj.model.stop_index
    gap = mj.physics.cloth[stop] - sp.physics.cloth[stop]
    results["engines_mujoco_s"] = mj.physics.wall_time_s
    results["engines_springs_s"] = sp.physics.wall_time_s
    results["engines_springs_over_mujoco"] = sp.physics.wall_time_s / mj.physics.wall_time_s
    results["engines_stop_rms_m"] = float(np.sqrt(np.mean(np.sum(gap**2, axis=-1))))
    results["engines_springs_profile_rms_m"] = sp.physics_profile.rms_m
    results["engines_mujoco_profile_rms_m"] = mj.physics_profile.rms_m


DESCRIPTIONS = {
    "forward_s": "model, 20 x 20 cloth at all 401 samples of a 0.4 s motion (numpy fast path)",
    "forward_casadi_s": "the same through the symbolic CasADi Function, mapped",
    "forward_casadi_over_numpy": "ratio of the two, same run",
    "fold_s": "fold phase after that motion, 0.5 s at 1 ms (20 x 20)",
    "solve_first_call_s": "paper_fold planned in a fresh process: imports (toppra, matplotlib) "
    "+ NLP build + solve + retime",
    "solve_cold_s": "paper_fold planned from a new problem, NLP built anew (imports warm; the "
    "fold phase, solve(fold=False), not included)",
    "solve_warm_s": "re-solve after a 2 mm change of the target, NLP reused, warm start",
    "solve_cold_profile_rms_m": "model profile error of the cold solve (m)",
    "solve_warm_profile_rms_m": "model profile error of the warm re-solve (m)",
    "solve_warm_over_cold": "ratio, same run",
    "physics_s": "MuJoCo run of the paper_fold plan from scratch: settle 0.5 s, motion 0.4 s, "
    "fold 0.5 s",
    "physics_warm_s": "the same run again, the settled hanging state reused (settle cache)",
    "physics_warm_over_cold": "ratio warm / from scratch, same run",
    "physics_coarse_s": "the same run on a 10 x 10 physics grid (same cloth), from scratch",
    "physics_coarse_over_full": "ratio coarse / full grid, same run",
    "physics_coarse_stop_rms_m": "coarse vs full physics at the stop, all joints (m)",
    "physics_coarse_implicit_s": "the coarse run with MuJoCo's bending inside its implicit step "
    '(bending_force = "implicit"), from scratch',
    "physics_implicit_over_explicit_coarse": "ratio implicit / explicit bending, 10 x 10, same run",
    "physics_implicit_over_explicit": "the same on the full 20 x 20 grid (settled state reused "
    "for neither: the settle differs)",
    "physics_implicit_stop_rms_m": "implicit vs explicit bending at the stop, 10 x 10, all "
    "joints (m)",
    "physics_forward_s": "the model over the same motion, same run",
    "physics_over_forward": "ratio physics / model, same run",
    "physics_profile_rms_m": "physics hand column at the stop vs the target (m)",
    "model_vs_physics_motion_rms_m": "model vs physics over the motion, all joints (m)",
    "physics_batch_serial_s": "16 MuJoCo runs (10 x 10 cloth, settle 0.5 s, swing 0.4 s, fold "
    "0.3 s) one after another in this process (4 rounds of 4, interleaved with the parallel)",
    "physics_batch_parallel_s": "the same 16 on a warm local Dask cluster of 2 worker processes",
    "physics_batch_cluster_start_s": "starting that cluster (2 worker processes)",
    "physics_batch_cluster_stop_s": "shutting it down",
    "physics_batch_run_serial_s": "median wall time of one run, in this process",
    "physics_batch_run_worker_s": "median wall time of one run, in a worker (2 at once)",
    "physics_batch_identical": "1 if the parallel runs equal the serial ones bit for bit",
    "physics_batch_speedup": "serial / parallel (warm cluster), same run",
    "physics_batch_speedup_cold": "serial / (parallel + cluster start + stop), same run",
    "physics_batch_serial_cpu_s": "CPU time of the 16 serial runs",
    "physics_batch_speedup_cpu": "serial CPU / the busiest worker's CPU: the speedup with a core "
    "per worker (dispatch not counted), for a machine shared with other work",
    "engines_mujoco_s": "paper_fold plan verified on the MuJoCo engine (settle, motion, fold)",
    "engines_springs_s": "the same on the springs engine (numpy mass-spring, air on)",
    "engines_springs_over_mujoco": "ratio springs / MuJoCo, same run",
    "engines_stop_rms_m": "MuJoCo vs springs at the stop, all joints (m)",
    "engines_springs_profile_rms_m": "springs hand column at the stop vs the target (m)",
    "engines_mujoco_profile_rms_m": "MuJoCo hand column at the stop vs the target (m)",
    "refine_s": "refine paper_fold on the physics (surrogate law, stop profile only: "
    "PhysicsExecutor(horizon_s=0.0)), at most 10 executions, from the plan to the best; "
    "its surrogate (10 x 10 at 1 ms) on 2 local workers",
    "refine_iterations": "physics executions refine used (iteration 0 included)",
    "refine_surrogate_runs": "runs of the surrogate cloth (one batch of finite differences)",
    "refine_start_rms_m": "physics hand 1 profile error at the stop of the unrefined plan (m)",
    "refine_best_rms_m": "the same for refine's best plan (m)",
    "robust_fold_s": "foldopt fold problems/fold.toml, default budget and seed, 2 workers (s)",
    "robust_fold_runs": "the physics runs it made (search, robust stage, confirmation, trials)",
    "robust_fold_success_rate": "the judge's success rate fold.json certifies",
    "robust_fold_interval_low": "its 95 % interval, low end",
    "robust_fold_interval_high": "its 95 % interval, high end",
    "refine_ensemble_s": "the same refine with each execution an ensemble of 4 (2 workers)",
    "refine_ensemble_iterations": "its executions (iteration 0 included)",
    "refine_ensemble_surrogate_runs": "its surrogate runs",
    "refine_ensemble_start_rms_m": "the members' mean profile error at the stop, unrefined (m)",
    "refine_ensemble_best_rms_m": "the same for its best plan (m)",
    "fit_physics_s": "fit-physics, membrane stiffness on one trial (6 x 6 cloth, 0.15 s swing, "
    "1 mm marker noise), 2 local Dask workers (cluster start not included)",
    "fit_physics_runs": "physics runs that fit used",
    "fit_physics_error": "fitted / true membrane stiffness - 1",
    "fold_evaluations_per_min_serial": "fold-search evaluations (fold.toml's 10 x 10 search "
    "cloth, motion + its [fold] horizon) per minute, one after another",
    "fold_evaluations_per_min_2_workers": "the same on a warm local cluster of 2 workers",
    "fold_parallel_speedup": "ratio, same run (interleaved rounds)",
    "batch_runs_per_s": "batch engine, float32: fold.toml's candidates (10 x 10 judge, motion + "
    "0.3 s fold), 64 in one call in this process",
    "batch_runs_per_s_float64": "the same in float64",
    "batch_compile_s": "the first call's extra time (compiling; JAX's persistent cache then "
    "keeps it)",
    "batch_runs_per_s_20x20": "batch engine, float32, 16 of them on the 20 x 20 cloth itself",
    "mujoco_runs_per_s_2_workers": "MuJoCo engine, 16 of them on 2 local workers (10 x 10)",
    "batch_over_mujoco": "batch (both cores) / MuJoCo (2 workers), same candidates, same run",
    "batch_over_mujoco_20x20": "the same on 20 x 20 (MuJoCo one process)",
    "batch_peak_mb": "peak resident memory (MB) of a process running 1024 fold runs (10 x 10) "
    "as the fold search does: each run keeps the samples from the stop on and is measured "
    "(its capture) as it arrives, none held (keep=False)",
    "batch_peak_held_mb": "the same 1024 runs held (all returned at once)",
    "batch_results_held_mb": "those 1024 results' own arrays (MB: cloth, hands, times)",
    "batch_peak_full_mb": "the same 1024 runs keeping every sample (motion and fold)",
    "batch_results_full_mb": "their results' own arrays (MB)",
    "batch_peak_over_start_mb": "the full runs' peak less the process's peak before the 1024",
    "batch_peak_beyond_results_mb": "the full runs' peak less their results: engine and process",
    "fit_lambda_s": "fit lambda on one 0.4 s trial of 20 x 20 markers at 1 kHz (model-made, "
    "0.5 mm noise)",
}


def main(argv=None) -> int:
    """Run the benchmarks, print the figures, write ``out/bench.json``."""
    import json

    from foldopt.util import write_json

    parser = argparse.ArgumentParser(prog="python benchmarks/bench.py")
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHES), help="benchmarks to run")
    parser.add_argument("-o", "--out", default="out/bench.json")
    args = parser.parse_args(argv)
    results: dict = {}
    out = Path(args.out)
    if out.exists() and args.only:
        results.update(json.loads(out.read_text()))
    for name in args.only or BENCHES:
        BENCHES[name](results)
    for key, value in results.items():
        unit = " s" if key.endswith("_s") else (" m" if key.endswith("_m") else "")
        print(f"{key:28s} {value:10.4g}{unit}   {DESCRIPTIONS.get(key, '')}")
    write_json(out, results)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
