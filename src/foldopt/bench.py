"""``make bench``: foldopt's speed figures, printed and written to ``out/bench.json``.

Each figure is the median over repeated runs (seconds); ratios are measured side by side in
the same run, because the machine is shared and noisy. ``python -m foldopt.bench --only NAME``
runs a subset.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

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
    from .trajectory import Trajectory

    t = np.arange(401) / 1000.0
    s = t / 0.4
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    q = np.column_stack([0.15 - 0.3 * mj, 0.6 - 1.4 * mj, 0.15 - 0.3 * mj, 0.6 - 1.4 * mj])
    return Trajectory(t, q)


@bench("forward")
def _forward(results: dict) -> None:
    from .problem import problem_from_string
    from .simulate import simulate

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
    from .fold import fold_after

    results["fold_s"] = median_time(lambda: fold_after(problem.cloth, sim, 0.5, 0.03), repeat=5)


def _paper_fold_text(shift_m: float = 0.0) -> str:
    path = Path(__file__).resolve().parents[2] / "problems" / "paper_fold.toml"
    text = path.read_text()
    return text.replace("center = [0.0, -0.12]", f"center = [0.0, {-0.12 + shift_m}]")


@bench("solve")
def _solve(results: dict) -> None:
    import warnings

    from . import planners
    from .errors import FoldoptWarning
    from .planners import optimize
    from .problem import problem_from_string

    warnings.simplefilter("ignore", FoldoptWarning)
    t0 = time.perf_counter()
    plan = planners.solve(problem_from_string(_paper_fold_text()))
    results["solve_first_call_s"] = time.perf_counter() - t0

    def cold():
        optimize._NLP_CACHE.clear()
        return planners.solve(problem_from_string(_paper_fold_text()))

    results["solve_cold_s"] = median_time(cold, repeat=5, warmup=0)
    moved = problem_from_string(_paper_fold_text(shift_m=0.002))
    plan = planners.solve(problem_from_string(_paper_fold_text()))
    results["solve_warm_s"] = median_time(
        lambda: optimize.plan_optimize(moved, warm_start=plan.solution), repeat=5, warmup=0
    )
    warm = optimize.plan_optimize(moved, warm_start=plan.solution)
    results["solve_cold_profile_rms_m"] = plan.error.rms_m
    results["solve_warm_profile_rms_m"] = warm.error.rms_m
    results["solve_warm_over_cold"] = results["solve_warm_s"] / results["solve_cold_s"]


@bench("fit_lambda")
def _fit_lambda(results: dict) -> None:
    from .identify import bench_fit_lambda

    results["fit_lambda_s"] = bench_fit_lambda()


@bench("physics")
def _physics(results: dict) -> None:
    import warnings

    from . import planners
    from .errors import FoldoptWarning
    from .problem import problem_from_string
    from .simulate import simulate
    from .verify import verify

    warnings.simplefilter("ignore", FoldoptWarning)
    problem = problem_from_string(_paper_fold_text())
    plan = planners.solve(problem)
    forward = median_time(lambda: simulate(problem, plan.trajectory, fold=False))
    v = verify(problem, plan.trajectory)
    results["physics_s"] = v.physics.wall_time_s
    results["physics_forward_s"] = forward
    results["physics_over_forward"] = v.physics.wall_time_s / forward
    results["physics_profile_rms_m"] = v.physics_profile.rms_m
    results["model_vs_physics_motion_rms_m"] = v.model_vs_physics_motion_rms_m


@bench("engines")
def _engines(results: dict) -> None:
    """The paper_fold plan on both cloth engines, side by side in the same run."""
    import warnings

    from . import planners
    from .errors import FoldoptWarning
    from .problem import problem_from_string
    from .verify import verify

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
    "fold phase, computed on demand, not included)",
    "solve_warm_s": "re-solve after a 2 mm change of the target, NLP reused, warm start",
    "solve_cold_profile_rms_m": "model profile error of the cold solve (m)",
    "solve_warm_profile_rms_m": "model profile error of the warm re-solve (m)",
    "solve_warm_over_cold": "ratio, same run",
    "physics_s": "MuJoCo run of the paper_fold plan: settle 0.5 s, motion 0.4 s, fold 0.5 s",
    "physics_forward_s": "the model over the same motion, same run",
    "physics_over_forward": "ratio physics / model, same run",
    "physics_profile_rms_m": "physics hand column at the stop vs the target (m)",
    "model_vs_physics_motion_rms_m": "model vs physics over the motion, all joints (m)",
    "engines_mujoco_s": "paper_fold plan verified on the MuJoCo engine (settle, motion, fold)",
    "engines_springs_s": "the same on the springs engine (numpy mass-spring, air on)",
    "engines_springs_over_mujoco": "ratio springs / MuJoCo, same run",
    "engines_stop_rms_m": "MuJoCo vs springs at the stop, all joints (m)",
    "engines_springs_profile_rms_m": "springs hand column at the stop vs the target (m)",
    "engines_mujoco_profile_rms_m": "MuJoCo hand column at the stop vs the target (m)",
    "fit_lambda_s": "fit lambda on one 0.4 s trial of 20 x 20 markers at 1 kHz (model-made, "
    "0.5 mm noise)",
}


def main(argv=None) -> int:
    """Run the benchmarks, print the figures, write ``out/bench.json``."""
    import json

    from .util import write_json

    parser = argparse.ArgumentParser(prog="python -m foldopt.bench")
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
        unit = "" if "_over_" in key else (" m" if key.endswith("_m") else " s")
        print(f"{key:28s} {value:10.4g}{unit}   {DESCRIPTIONS.get(key, '')}")
    write_json(out, results)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
