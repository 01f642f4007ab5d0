"""How near can the surrogate law's steps bring a plan's ensemble mean to its target?

A reachability study for refine (issue #27): CMA-ES (``cma``) over the ``surrogate`` law's
step coefficients (:func:`foldopt.refine.surrogate.stepped`: 10 smooth slider steps and 10
wrist steps, both hands alike) around a plan folder's plan, each candidate projected onto the
limits on every 1 kHz sample (the law's own QP, :func:`~foldopt.refine.surrogate.limit_rows`)
and scored by its ensemble's mean stop profile against the target (hand 1's column, RMS; the
figure refine minimises), K members from settled states 1 um apart. The steps may be up to
``--radius`` units each (the law takes at most 0.5 a step, 5 over 10 executions). Not a test:

    foldopt solve problems/hook.toml -o out/hook
    python benchmarks/hook_reach.py out/hook --generations 30 --ensemble 4 --workers 2

prints each generation's best and the best's figure re-measured on 8 fresh members.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> None:
    import cma

    from foldopt.errors import FoldoptError
    from foldopt.execution import PhysicsExecutor, Runner
    from foldopt.plan import read_plan
    from foldopt.problem import load_problem
    from foldopt.refine.law import measure
    from foldopt.refine.surrogate import STEPS, least_squares_qp, limit_rows, stepped
    from foldopt.trajectory import check_limits

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plan", type=Path)
    parser.add_argument("--generations", type=int, default=30)
    parser.add_argument("--population", type=int, default=12)
    parser.add_argument("--ensemble", type=int, default=4)
    parser.add_argument("--radius", type=float, default=6.0)
    parser.add_argument("--sigma", type=float, default=1.5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--physics", default="", help="overrides, e.g. engine=batch")
    args = parser.parse_args()

    problem = load_problem(args.plan / "problem.toml")
    base = read_plan(problem, args.plan).trajectory
    limits = problem.robot.limits
    n = 2 * STEPS
    A, lower, upper = limit_rows(base, limits, n)
    target = problem.target_profile
    overrides = {}
    for item in filter(None, args.physics.split(",")):
        key, value = item.split("=")
        overrides[key] = value if not value.replace(".", "").isdigit() else float(value)

    def feasible(c):
        return least_squares_qp(np.eye(n), -np.asarray(c, float), A, lower, upper, args.radius)

    def trajectories(cs):
        out = [stepped(base, feasible(c), problem.robot) for c in cs]
        for t in out:
            check_limits(t, limits)
        return out

    with Runner(workers=args.workers).open() as runner:  # one cluster, or in this process
        ex = PhysicsExecutor(overrides, runner=runner, ensemble=args.ensemble, horizon_s=0.0)
        fresh = ex.but(seed=1000, ensemble=8)

        def scores(trajs, executor=ex):
            out = []
            for r in executor.execute_many(problem, trajs):
                if isinstance(r, FoldoptError):
                    out.append(1.0)
                    continue
                out.append(measure(problem, r, target).hand1.rms_m)
            return out

        start = time.perf_counter()
        f0 = scores([base])[0]
        print(f"start: mean {f0 * 1e3:.1f} mm", flush=True)
        es = cma.CMAEvolutionStrategy(
            np.zeros(n),
            args.sigma,
            {
                "popsize": args.population,
                "seed": args.seed,
                "bounds": [-args.radius, args.radius],
                "verbose": -9,
            },
        )
        best = (f0, np.zeros(n))
        for g in range(args.generations):
            cs = es.ask()
            fs = scores(trajectories(cs))
            es.tell(cs, fs)
            k = int(np.argmin(fs))
            if fs[k] < best[0]:
                best = (fs[k], feasible(cs[k]))
            wall = time.perf_counter() - start
            print(
                f"generation {g + 1}: best {min(fs) * 1e3:.1f} mm, median "
                f"{np.median(fs) * 1e3:.1f}; so far {best[0] * 1e3:.1f} mm ({wall:.0f} s)",
                flush=True,
            )
        again = scores(trajectories([best[1]]), fresh)[0]
        print(f"best {best[0] * 1e3:.1f} mm in the search; {again * 1e3:.1f} mm on 8 fresh members")
        print("coefficients", np.round(best[1], 2).tolist())


if __name__ == "__main__":
    main()
