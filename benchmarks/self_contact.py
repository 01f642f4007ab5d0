"""What the batch engine's self-contact changes on a fold: the same draws with and without.

The fold of a ``foldopt fold`` folder (default ``out/fold``: the shipped fold) under N fresh
draws of its problem's perturbation set, each draw run on the batch engine (float32) without
self-contact and with it (``[physics] self_collision``, contact gap 2 ``collision_radius``, for
each radius given): per configuration the fold's figures over the draws (closest approach of
the free edge, its speed, graspable) and the success rate with its 95 % Wilson interval, and
how many draws change their verdict. Not a test:

    python benchmarks/self_contact.py --trials 40 --radius 0.001 0.002
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from foldopt.execution import PhysicsExecutor, Runner
from foldopt.foldsearch import goal_of
from foldopt.foldsearch.confirm import trials_of
from foldopt.foldsearch.perturb import sample_perturbations, success_rate
from foldopt.problem import load_problem
from foldopt.trajectory import read_trajectory


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fold", type=Path, default=Path("out/fold"), help="a foldopt fold folder")
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--radius", type=float, nargs="+", default=[0.001], help="contact radii (m)")
    args = ap.parse_args(argv)
    problem = load_problem(args.fold / "problem.toml")
    traj = read_trajectory(args.fold / "trajectory.csv")
    goal = goal_of(problem)
    draws = sample_perturbations(args.trials, args.seed, ranges=problem.perturb.ranges)
    base = {"engine": "batch", "precision": "float32"}
    configs = [("no self-contact", base)] + [
        (
            f"self-contact, gap {2e3 * r:g} mm",
            base | {"self_collision": True, "collision_radius_m": r},
        )
        for r in args.radius
    ]
    results = {}
    for label, overrides in configs:
        t0 = time.perf_counter()
        ex = PhysicsExecutor(overrides, runner=Runner.serial())
        results[label] = trials_of(problem, ex, traj, draws, goal)
        print(f"{label}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(
        f"\n{args.fold}: {problem.cloth.rows} x {problem.cloth.cols} cloth, judged on "
        f"{problem.physics.grid or 'its own grid'}; batch engine, float32; {args.trials} draws "
        f"(seed {args.seed})\n"
    )
    print("| run | closest mean (mm) | speed mean (m/s) | graspable | 95 % interval | changed |")
    print("|---|---|---|---|---|---|")
    ref = results[configs[0][0]]
    for label, _ in configs:
        caps = results[label]
        ok = [c for c in caps if hasattr(c, "graspable")]
        wins = sum(c.graspable for c in ok)
        lo, hi = success_rate(wins, len(caps))["interval"]
        changed = sum(
            getattr(a, "graspable", None) != getattr(b, "graspable", None)
            for a, b in zip(caps, ref, strict=True)
        )
        print(
            f"| {label} | {1e3 * np.mean([c.closest_m for c in ok]):.1f} | "
            f"{np.mean([c.speed_mps for c in ok]):.2f} | {wins}/{len(caps)} | "
            f"{100 * lo:.0f}-{100 * hi:.0f} % | {changed} |"
        )


if __name__ == "__main__":
    main()
