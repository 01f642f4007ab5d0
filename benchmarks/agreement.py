"""Do the batch engine and MuJoCo agree on success rates? Five motions on the same draws.

The motions come from a ``foldopt fold`` folder (default ``out/fold``): its fold
(``trajectory.csv``), its search's two best candidates that were not graspable on the search
cloth (near misses) and its worst feasible one (a far miss), each rebuilt from its parameters
in ``evaluations.jsonl``; with ``--robust DIR`` a second folder's fold (e.g. that of
``problems/fold_robust.toml``) as a fifth. Each runs under the same N draws of the problem's
perturbation set on the batch engine (float32, its default substep) and on MuJoCo at
``--mujoco-step`` (default 0.25 ms, the finest step affordable here; MuJoCo approaches the
batch engine as its step shrinks: ``benchmarks/convergence.py``), MuJoCo's runs on 2 local
workers. Printed: per motion the graspable count on each engine with 95 % Wilson intervals,
the difference in points, and on how many draws the verdicts agree. Not a test:

    python benchmarks/agreement.py --trials 40
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from foldopt.execution import PhysicsExecutor, Runner, local_cluster
from foldopt.foldsearch import family_of, goal_of
from foldopt.foldsearch.confirm import trials_of
from foldopt.foldsearch.perturb import sample_perturbations, success_rate
from foldopt.problem import load_problem
from foldopt.trajectory import read_trajectory


def motions(folder: Path, robust: Path | None):
    """(label, trajectory) of the five motions."""
    problem = load_problem(folder / "problem.toml")
    fam = family_of(problem)
    records = [json.loads(line) for line in (folder / "evaluations.jsonl").open()]
    ok = [r for r in records if r["stage"] == "search" and r["status"] == "ok" and r["capture"]]
    misses = sorted((r for r in ok if not r["capture"]["graspable"]), key=lambda r: r["score"])
    out = [("the fold", read_trajectory(folder / "trajectory.csv"))]
    picks = [("near miss 1", misses[0]), ("near miss 2", misses[1])]
    picks.append(("far miss", max(ok, key=lambda r: r["score"])))
    for label, rec in picks:
        params = np.array([rec["params"][k] for k in fam.parameters], float)
        out.append((f"{label} (search #{rec['index']})", fam.trajectory(params)))
    if robust is not None:
        out.append(("fold_robust's fold", read_trajectory(robust / "trajectory.csv")))
    return problem, out


def wilson(k: int, n: int) -> str:
    """The 95 % Wilson interval of k in n, in percent (:func:`success_rate`'s)."""
    lo, hi = success_rate(k, n)["interval"]
    return f"{100 * lo:.0f}-{100 * hi:.0f} %"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fold", type=Path, default=Path("out/fold"))
    ap.add_argument("--robust", type=Path, default=None)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2028)
    ap.add_argument("--mujoco-step", type=float, default=2.5e-4)
    args = ap.parse_args(argv)
    problem, moves = motions(args.fold, args.robust)
    goal = goal_of(problem)
    draws = sample_perturbations(args.trials, args.seed, ranges=problem.perturb.ranges)
    batch = PhysicsExecutor({"engine": "batch", "precision": "float32"}, runner=Runner.serial())
    rows = []
    t0 = time.perf_counter()
    with local_cluster(2) as client:
        mujoco = PhysicsExecutor(
            {"engine": "mujoco", "timestep_s": args.mujoco_step}, runner=Runner(client=client)
        )
        for label, traj in moves:
            a = trials_of(problem, batch, traj, draws, goal)
            b = trials_of(problem, mujoco, traj, draws, goal)
            ga = [bool(getattr(c, "graspable", False)) for c in a]
            gb = [bool(getattr(c, "graspable", False)) for c in b]
            rows.append((label, sum(ga), sum(gb), sum(x == y for x, y in zip(ga, gb, strict=True))))
            print(f"{label}: batch {sum(ga)}, mujoco {sum(gb)} ({time.perf_counter() - t0:.0f} s)")
    n = args.trials
    step = f"{1e3 * args.mujoco_step:g} ms"
    print(f"\n{args.fold}: {n} draws (seed {args.seed}); batch float32 against MuJoCo {step}\n")
    print(f"| motion | batch | MuJoCo {step} | difference (points) | verdicts agree |")
    print("|---|---|---|---|---|")
    for label, ka, kb, agree in rows:
        print(
            f"| {label} | {ka}/{n} ({wilson(ka, n)}) | {kb}/{n} ({wilson(kb, n)}) | "
            f"{100 * (ka - kb) / n:+.0f} | {agree}/{n} |"
        )
    print(f"\nWall time {time.perf_counter() - t0:.0f} s.")


if __name__ == "__main__":
    main()
