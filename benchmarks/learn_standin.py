"""Learning a fold from trials on a stand-in for a real cloth: the loop of ``foldopt refine
FOLD_OUT/ --markers``, trial by trial.

The stand-in is a cloth the loop never sees into: MuJoCo (the independent engine) on the
model's full grid with the other triangulation (``mesh = "grid"``) at 0.25 ms, of another
material than the judge's and outside the perturbation set:

- ``towel``: 2.5 times the mass, 3 times the membrane and bending stiffness;
- ``light``: half the mass, a fifth of the bending stiffness;

each with a left-right difference the loop does not model (``mass_skew`` :data:`SKEW`: the
hand-2 half about 5 % heavier; ``--skew 0`` for none). ``--engine-only``: the stand-in on the
judge's own mesh and grid, so that only its engine (MuJoCo at 0.25 ms against the batch
engine) and its material differ from the loop's judge.

From a copy of a ``foldopt fold`` folder (default ``out/fold``; its ``[physics] mass`` set to
the stand-in's, as a user who weighs the cloth would), each trial runs the folder's
current motion on the stand-in (from a settled state perturbed by 1 um, its own seed), records
it as a marker file (the free edge whole, every third joint elsewhere, 1 ms samples), and makes
one update (:func:`foldopt.api.learn_fold_folder`). After each update the stand-in's success
with the folder's motion, twice: ``--success`` repeat trials (draws of a late hand and a
swinging start, :data:`RUN_FACTORS`: what differs between two trials of one cloth on a robot;
the material is the stand-in's own), and ``--success`` draws of the whole perturbation set
(the material drawn too, centred on the stand-in's). Not a test:

    python benchmarks/learn_standin.py --standin towel --trials 8 --work /tmp/learn
"""

from __future__ import annotations

import argparse
import shutil
import time
from dataclasses import replace
from pathlib import Path

from foldopt import api
from foldopt.execution import PhysicsExecutor, Runner, local_cluster
from foldopt.foldsearch import goal_of
from foldopt.foldsearch.confirm import trials_of
from foldopt.foldsearch.perturb import FACTORS, sample_perturbations
from foldopt.identify import write_markers
from foldopt.identify.physics.parameters import KEYS
from foldopt.problem import load_problem
from foldopt.trajectory import read_trajectory

STANDINS = {
    "towel": {"mass": 2.5, "membrane_stiffness": 3.0, "bending_stiffness": 3.0},
    "light": {"mass": 0.5, "bending_stiffness": 0.2},
}

#: The stand-ins' left-right difference (``[physics] mass_skew``).
SKEW = 0.05


def standin_problem(problem, name: str, skew: float = SKEW, engine_only: bool = False):
    """The problem with the stand-in's cloth as its ``[physics]``: MuJoCo at 0.25 ms on the
    model's full grid with the other mesh, or with ``engine_only`` on the judge's own mesh and
    grid (then only the engine differs from the loop's judge)."""
    p = problem.physics
    changed = {KEYS[k][0]: getattr(p, KEYS[k][0]) * f for k, f in STANDINS[name].items()}
    mesh = {} if engine_only else {"mesh": "grid", "grid": None}
    physics = replace(p, **changed, **mesh, mass_skew=skew, engine="mujoco", timestep_s=2.5e-4)
    return replace(problem, physics=physics)


def record_trial(standin, traj, path: Path, seed: int) -> None:
    """One run of ``traj`` on the stand-in, written as a marker file."""
    ex = PhysicsExecutor(perturb_m=1e-6, seed=seed, runner=Runner.serial())
    run = ex.execute(standin, traj)
    rows, cols = standin.cloth.rows, standin.cloth.cols
    joints = [
        (i, j)
        for i in range(1, rows + 1)
        for j in range(1, cols + 1)
        if i == rows or (i % 3 == 1 and j % 3 == 1)
    ]
    write_markers(path, run.t, run.cloth, joints)


#: The factors that differ between two trials of one cloth on a robot (its timing, how it
#: hangs when the motion starts); the material factors are the cloth's own, fixed.
RUN_FACTORS = ("late", "swing")


def success(standin, traj, n: int, client, factors=FACTORS) -> tuple[int, int]:
    """Graspable runs of ``traj`` on the stand-in in ``n`` draws (seed 4242) of ``factors``
    of its perturbation set (default all: its material drawn too)."""
    draws = sample_perturbations(n, 4242, factors, standin.perturb.ranges)
    ex = PhysicsExecutor(runner=Runner(client=client))
    caps = trials_of(standin, ex, traj, draws, goal_of(standin))
    return sum(bool(getattr(c, "graspable", False)) for c in caps), n


def successes(standin, traj, n: int, client) -> tuple[tuple[int, int], tuple[int, int]]:
    """The stand-in's success over its repeat trials (:data:`RUN_FACTORS` only, the stand-in's
    own material) and over its whole perturbation set."""
    return success(standin, traj, n, client, RUN_FACTORS), success(standin, traj, n, client)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fold", type=Path, default=Path("out/fold"))
    ap.add_argument("--standin", choices=sorted(STANDINS), default="towel")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--success", type=int, default=20)
    ap.add_argument("--work", type=Path, default=Path("/tmp/learn"))
    ap.add_argument("--skew", type=float, default=SKEW, help="the stand-in's mass_skew")
    ap.add_argument("--start-only", action="store_true", help="the start's success only")
    ap.add_argument(
        "--engine-only",
        action="store_true",
        help="the stand-in on the judge's mesh and grid: only its engine differs",
    )
    args = ap.parse_args(argv)
    work = args.work / args.standin
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(args.fold, work)
    problem = load_problem(work / "problem.toml")
    standin = standin_problem(problem, args.standin, args.skew, args.engine_only)
    # the user weighs the cloth: the folder's problem states the stand-in's mass
    mass = problem.physics.mass_kg * STANDINS[args.standin].get("mass", 1.0)
    text = (work / "problem.toml").read_text()
    (work / "problem.toml").write_text(
        text.replace("[physics]\n", f"[physics]\nmass = {mass!r}\n", 1)
    )
    rows = []
    with local_cluster(2) as client:
        traj = read_trajectory(work / "trajectory.csv")
        rows.append(("start", None, successes(standin, traj, args.success, client), 0.0))
        print(f"start: {_rates(rows[-1][2])}", flush=True)
        for k in range(1, 0 if args.start_only else args.trials + 1):
            path = args.work / f"{args.standin}-trial-{k}.csv"
            record_trial(standin, traj, path, seed=k)
            t0 = time.perf_counter()
            update = api.learn_fold_folder(work, path, progress=False)
            wall = time.perf_counter() - t0
            traj = read_trajectory(work / "trajectory.csv")
            rate = successes(standin, traj, args.success, client)
            rows.append((f"trial {k}", update, rate, wall))
            e = update.entry
            print(
                f"trial {k}: {'graspable' if e['graspable'] else 'missed'} "
                f"({1e3 * e['closest_m']:.1f} mm, {e['speed_mps']:.2f} m/s); "
                f"{'kept' if update.kept else 'new motion'}; stand-in {_rates(rate)}; "
                f"update {wall:.0f} s",
                flush=True,
            )
    print(
        f"\n{args.standin} stand-in ({STANDINS[args.standin]}, mass_skew {args.skew}"
        f"{', the judge mesh and grid' if args.engine_only else ''}), from {args.fold}\n"
    )
    print(
        "| after | trial: closest (mm), speed (m/s), graspable | calibrated | motion | "
        "stand-in: repeat trials | its perturbation set | update (s) |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, update, rate, wall in rows:
        if update is None:
            print(f"| {label} | | | | {_cells(rate)} | |")
            continue
        e = update.entry
        cal = ", ".join(f"{k} {v:.3g}" for k, v in e["physics"].items())
        print(
            f"| {label} | {1e3 * e['closest_m']:.1f}, {e['speed_mps']:.2f}, "
            f"{'yes' if e['graspable'] else 'no'} | {cal} | "
            f"{'kept' if update.kept else 'new'} | {_cells(rate)} | {wall:.0f} |"
        )
    print(
        f"\nStand-in success: {args.success} draws (seed 4242) of its repeat trials (a late "
        "hand and a swinging start, its own material) and of its whole perturbation set "
        "(the material drawn too, centred on the stand-in's)."
    )


def _rates(rate) -> str:
    """The repeat trials' and the whole set's ``k/n``, in words."""
    (a, n), (b, m) = rate
    return f"repeat trials {a}/{n}, whole set {b}/{m}"


def _cells(rate) -> str:
    """The same as two table cells."""
    (a, n), (b, m) = rate
    return f"{a}/{n} | {b}/{m}"


if __name__ == "__main__":
    main()
