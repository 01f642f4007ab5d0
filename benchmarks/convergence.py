"""Convergence study: MuJoCo's step against the batch engine, on paper_fold's plan and the fold.

For each motion (paper_fold's solved plan, ``out/paper_fold``; the shipped fold, ``out/fold``)
the same trajectory runs on:

- MuJoCo at 0.5, 0.25 and 0.125 ms (``PhysicsSettings.timestep_s``);
- the batch engine in float64 at its default substep safety (``SUBSTEP_SAFETY``, 0.8), at
  half of it (0.4) and at a quarter (0.2: the reference every other row is measured against);
- the batch engine in float32 (the default safety).

Columns: the stop profile's RMS distance (mm) to the reference over all joints and over hand 1's
column (``cloth[stop, :, 0]``), the final sample's (end of the fold phase) the same way, and the
fold's figures (:func:`foldopt.foldsearch.capture.capture_of_execution`): mean closest approach,
mean speed, graspable count, over an ensemble (the fold: 5 members perturbed by 1e-6 m, seeds
0-4; paper_fold: one unperturbed run unless ``--paper-ensemble``). Distances of an ensemble row
are member 0's against the reference's member 0 (the same seed).

The batch engine's membrane damping is MuJoCo's backward difference over ``timestep_s``; its
rows keep the default 0.5 ms there, so they are the 0.5 ms MuJoCo cloth integrated with small
explicit substeps.

Optionally (``--trials N``) the success-rate agreement: the fold under N fresh draws of the
perturbation set on the batch engine (float32) and on MuJoCo at 0.25 ms, graspable per draw.

Runs serially in this process (the batch engine's substep is set by monkeypatching
``foldopt.physics.batch_integrate.SUBSTEP_SAFETY``, which needs the runs in this process).

    python benchmarks/convergence.py --out convergence.md --trials 20
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from foldopt.execution import PhysicsExecutor, Runner
from foldopt.foldsearch import goal_of
from foldopt.foldsearch.capture import capture_of_execution
from foldopt.foldsearch.confirm import trials_of
from foldopt.foldsearch.perturb import sample_perturbations
from foldopt.physics import batch_engine, batch_integrate, batch_material
from foldopt.physics.mesh import simulated_grid
from foldopt.problem import load_problem
from foldopt.trajectory import read_trajectory

ROOT = Path(__file__).resolve().parents[1]
#: The batch engine's own substep safety, restored after each row.
DEFAULT_SAFETY = batch_integrate.SUBSTEP_SAFETY
REFERENCE = "batch f64, safety 0.2"
#: (row label, settings overrides, batch substep safety or None for MuJoCo)
CONFIGS = [
    ("mujoco 0.5 ms", {"engine": "mujoco", "timestep_s": 5e-4}, None),
    ("mujoco 0.25 ms", {"engine": "mujoco", "timestep_s": 2.5e-4}, None),
    ("mujoco 0.125 ms", {"engine": "mujoco", "timestep_s": 1.25e-4}, None),
    ("batch f64, safety 0.8", {"engine": "batch", "precision": "float64"}, 0.8),
    ("batch f64, safety 0.4", {"engine": "batch", "precision": "float64"}, 0.4),
    (REFERENCE, {"engine": "batch", "precision": "float64"}, 0.2),
    ("batch f32, safety 0.8", {"engine": "batch", "precision": "float32"}, 0.8),
]
#: The batch reference with MuJoCo's finest step as its damping step (and its settle):
#: what MuJoCo at 0.125 ms should approach.
MATCHED = (
    "batch f64, safety 0.2, timestep 0.125 ms",
    {"engine": "batch", "precision": "float64", "timestep_s": 1.25e-4},
    0.2,
)


def set_safety(safety: float) -> None:
    """The batch engine's substep as ``safety`` times its stability limit."""
    batch_integrate.SUBSTEP_SAFETY = safety


def rms_mm(a: np.ndarray, b: np.ndarray) -> float:
    """RMS over joints of the distance (mm) between two (..., 3) position arrays."""
    return 1e3 * float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


def run_config(problem, traj, overrides, safety, ensemble, runner):
    """One configuration's execution (an ensemble if ``ensemble`` > 1), its wall time (s) and
    the batch substep (s) used (None for MuJoCo)."""
    if safety is not None:
        set_safety(safety)
    if ensemble > 1:
        ex = PhysicsExecutor(overrides, runner=runner, ensemble=ensemble, perturb_m=1e-6, seed=0)
    else:
        ex = PhysicsExecutor(overrides, runner=runner)
    t0 = time.perf_counter()
    execution = ex.execute(problem, traj)
    wall = time.perf_counter() - t0
    substep = None
    if safety is not None:
        settings = ex.settings_for(problem)
        sim = simulated_grid(problem.cloth.rows, problem.cloth.cols, problem.cloth.link_m, settings)
        forces, modes = batch_engine._constants(sim, settings)
        ratios = batch_material.ratios([(None, None, 0.0, None, settings)])
        substep = float(batch_engine.stable_substeps(modes, forces.law.damping_s, ratios)[0])
        set_safety(DEFAULT_SAFETY)
    return execution, wall, substep


def study(name, problem, traj, ensemble, runner, skip=()):
    """The rows of one motion's table (dicts), the reference first computed."""
    goal = goal_of(problem)
    configs = CONFIGS + [MATCHED]
    order = [c for c in configs if c[0] == REFERENCE] + [c for c in configs if c[0] != REFERENCE]
    runs = {}
    for label, overrides, safety in order:
        if label in skip:
            continue
        k = 1 if (label == "mujoco 0.125 ms" and name == "paper_fold") else ensemble
        execution, wall, substep = run_config(problem, traj, overrides, safety, k, runner)
        runs[label] = (execution, wall, substep, k)
        print(f"  {name}: {label}: {wall:.1f} s ({k} run(s))", flush=True)
    ref = runs[REFERENCE][0]
    stop = ref.stop_index
    rows = []
    for label, *_ in configs:
        if label not in runs:
            continue
        execution, wall, substep, k = runs[label]
        members = execution.members or (execution,)
        caps = [capture_of_execution(m, goal) for m in members]
        assert execution.stop_index == stop and np.allclose(execution.t, ref.t)
        rows.append(
            {
                "config": label,
                "runs": len(members),
                "start_all_mm": rms_mm(execution.cloth[0], ref.cloth[0]),
                "stop_all_mm": rms_mm(execution.cloth[stop], ref.cloth[stop]),
                "stop_hand1_mm": rms_mm(execution.cloth[stop, :, 0], ref.cloth[stop, :, 0]),
                "final_all_mm": rms_mm(execution.cloth[-1], ref.cloth[-1]),
                "closest_mm": 1e3 * float(np.mean([c.closest_m for c in caps])),
                "closest_range_mm": (
                    1e3 * min(c.closest_m for c in caps),
                    1e3 * max(c.closest_m for c in caps),
                ),
                "speed_mps": float(np.mean([c.speed_mps for c in caps])),
                "graspable": sum(c.graspable for c in caps),
                "wall_s": wall,
                "substep_us": None if substep is None else 1e6 * substep,
            }
        )
    if MATCHED[0] in runs and "mujoco 0.125 ms" in runs:
        a, b = runs["mujoco 0.125 ms"][0], runs[MATCHED[0]][0]
        rows.append(
            {
                "matched": True,
                "start_all_mm": rms_mm(a.cloth[0], b.cloth[0]),
                "stop_all_mm": rms_mm(a.cloth[stop], b.cloth[stop]),
                "stop_hand1_mm": rms_mm(a.cloth[stop, :, 0], b.cloth[stop, :, 0]),
                "final_all_mm": rms_mm(a.cloth[-1], b.cloth[-1]),
            }
        )
    return rows


def table(rows) -> list[str]:
    head = (
        "| run | start (t = 0), all (mm) | stop, all joints (mm) | stop, hand 1 column (mm) "
        "| final sample, all (mm) "
        "| closest mean (range) (mm) | speed mean (m/s) | graspable | substep (us) | wall (s) |"
    )
    lines = [head, "|" + "---|" * 10]
    matched = [r for r in rows if r.get("matched")]
    for r in rows:
        if r.get("matched"):
            continue
        sub = "-" if r["substep_us"] is None else f"{r['substep_us']:.1f}"
        lo, hi = r["closest_range_mm"]
        lines.append(
            f"| {r['config']} | {r['start_all_mm']:.3f} | {r['stop_all_mm']:.3f} "
            f"| {r['stop_hand1_mm']:.3f} "
            f"| {r['final_all_mm']:.1f} | {r['closest_mm']:.1f} ({lo:.1f}-{hi:.1f}) "
            f"| {r['speed_mps']:.3f} | {r['graspable']}/{r['runs']} | {sub} | {r['wall_s']:.1f} |"
        )
    for r in matched:
        lines += [
            "",
            f"MuJoCo 0.125 ms against the batch engine at the same `timestep_s` (its damping "
            f"step and settle; {MATCHED[0]}): start {r['start_all_mm']:.3f} mm, stop "
            f"{r['stop_all_mm']:.3f} mm (all joints), {r['stop_hand1_mm']:.3f} mm (hand 1's "
            f"column), final sample {r['final_all_mm']:.1f} mm.",
        ]
    return lines


def recorded_trials(problem, traj, fold_json: Path, runner) -> tuple[list[str], float]:
    """The search's own trials (``fold.json``'s ``robustness.per_trial``) run again on the
    problem's ``[physics]`` (the judge, MuJoCo 0.5 ms): graspable again as recorded?"""
    import json

    from foldopt.foldsearch.perturb import Perturbation

    t0 = time.perf_counter()
    per_trial = json.loads(fold_json.read_text())["robustness"]["per_trial"]
    perts = [Perturbation(**e["perturbation"]) for e in per_trial]
    caps = trials_of(problem, PhysicsExecutor(runner=runner), traj, perts, goal_of(problem))
    same = 0
    again = 0
    for e, c in zip(per_trial, caps, strict=True):
        g = getattr(c, "graspable", None)
        again += bool(g)
        same += g == e["capture"]["graspable"]
    recorded = sum(e["capture"]["graspable"] for e in per_trial)
    d = [
        abs(c.closest_m - e["capture"]["closest_m"])
        for e, c in zip(per_trial, caps, strict=True)
        if hasattr(c, "closest_m")
    ]
    lines = [
        f"The search's own {len(perts)} trials (`{fold_json}`, robustness.per_trial) run again "
        f"on the problem's `[physics]` (MuJoCo 0.5 ms, 10 x 10): graspable {again}/{len(perts)} "
        f"(recorded {recorded}/{len(perts)}), the same verdict on {same}/{len(perts)}; "
        f"closest approach differs from the recorded by at most {1e3 * max(d):.3f} mm.",
    ]
    return lines, time.perf_counter() - t0


def agreement(problem, traj, n, seed, runner, judge=False) -> tuple[list[str], float]:
    """The fold under ``n`` draws of the perturbation set on batch (float32) and MuJoCo at
    0.25 ms (and at 0.5 ms, the judge, with ``judge``): a markdown table of the draws and the
    wall time (s)."""
    t0 = time.perf_counter()
    goal = goal_of(problem)
    perts = sample_perturbations(n, seed, ranges=problem.perturb.ranges)
    set_safety(DEFAULT_SAFETY)
    engines = {
        "batch f32": PhysicsExecutor({"engine": "batch", "precision": "float32"}, runner=runner),
        "mujoco 0.25 ms": PhysicsExecutor(
            {"engine": "mujoco", "timestep_s": 2.5e-4}, runner=runner
        ),
    }
    if judge:
        engines["mujoco 0.5 ms"] = PhysicsExecutor(
            {"engine": "mujoco", "timestep_s": 5e-4}, runner=runner
        )
    out = {}
    for label, ex in engines.items():
        s = time.perf_counter()
        out[label] = trials_of(problem, ex, traj, perts, goal)
        print(f"  trials: {label}: {time.perf_counter() - s:.1f} s", flush=True)
    extra = " | mujoco 0.5 ms: closest (mm), speed (m/s), graspable" if judge else ""
    lines = [
        "| draw | perturbation | batch f32: closest (mm), speed (m/s), graspable "
        f"| mujoco 0.25 ms: closest (mm), speed (m/s), graspable{extra} "
        "| batch f32 and mujoco 0.25 ms agree |",
        "|---|---|---|---|" + ("---|" if judge else "") + "---|",
    ]
    counts = dict.fromkeys(engines, 0)
    agree = 0

    def cell(c):
        if not hasattr(c, "graspable"):
            return f"failed: {c}"
        return f"{1e3 * c.closest_m:.1f}, {c.speed_mps:.2f}, {'yes' if c.graspable else 'no'}"

    for k, pert in enumerate(perts):
        a, b = out["batch f32"][k], out["mujoco 0.25 ms"][k]
        ga, gb = getattr(a, "graspable", None), getattr(b, "graspable", None)
        counts["batch f32"] += bool(ga)
        counts["mujoco 0.25 ms"] += bool(gb)
        same = ga is not None and ga == gb
        agree += same
        desc = ", ".join(
            f"{key} {val:.3g}" if isinstance(val, float) else f"{key} {val}"
            for key, val in pert.as_dict().items()
        )
        third = ""
        if judge:
            c = out["mujoco 0.5 ms"][k]
            counts["mujoco 0.5 ms"] += bool(getattr(c, "graspable", None))
            third = f" | {cell(c)}"
        lines.append(f"| {k} | {desc} | {cell(a)} | {cell(b)}{third} | {'yes' if same else 'NO'} |")
    lines += [
        "",
        f"Graspable: batch f32 {counts['batch f32']}/{n}, mujoco 0.25 ms "
        f"{counts['mujoco 0.25 ms']}/{n}"
        + (f", mujoco 0.5 ms (the judge) {counts['mujoco 0.5 ms']}/{n}" if judge else "")
        + f"; batch f32 and mujoco 0.25 ms agree on {agree}/{n} draws.",
    ]
    return lines, time.perf_counter() - t0


def growth(name, problem, traj) -> tuple[list[str], float]:
    """How the stop's differences arise: RMS (mm, all joints) over time between unperturbed
    runs (batch f64 at safety 0.8 and 0.4, float32; MuJoCo 0.5, 0.25, 0.125 ms) and runs
    perturbed by 1e-6 m (seed 0) of the same engine: the perturbation's growth beside the
    step's effect."""
    from dataclasses import replace

    from foldopt.execution import physics_job
    from foldopt.execution.jobs import run_jobs

    t0 = time.perf_counter()
    cases = {
        "batch f64 0.8": ({"engine": "batch", "precision": "float64"}, 0.8, True),
        "batch f64 0.4": ({"engine": "batch", "precision": "float64"}, 0.4, False),
        "batch f32 0.8": ({"engine": "batch", "precision": "float32"}, 0.8, False),
        "mujoco 0.5 ms": ({"engine": "mujoco", "timestep_s": 5e-4}, None, True),
        "mujoco 0.25 ms": ({"engine": "mujoco", "timestep_s": 2.5e-4}, None, False),
        "mujoco 0.125 ms": ({"engine": "mujoco", "timestep_s": 1.25e-4}, None, False),
    }
    runs = {}
    for label, (overrides, safety, perturbed) in cases.items():
        if safety is not None:
            set_safety(safety)
        settings = replace(problem.physics, **overrides)
        jobs = [physics_job(problem, traj, settings)]
        if perturbed:
            jobs.append(physics_job(problem, traj, settings, perturb_m=1e-6, seed=0))
        outcomes = run_jobs(jobs, list(range(len(jobs))))
        for o in outcomes:
            if o.run is None:
                raise RuntimeError(f"{label}: {o.describe()}")
        runs[label] = [o.run for o in outcomes]
        print(f"  growth {name}: {label}: {time.perf_counter() - t0:.0f} s", flush=True)
    set_safety(DEFAULT_SAFETY)
    t = runs["batch f64 0.8"][0].t
    stop = traj.t.size - 1
    picks = sorted(
        {int(round(f * stop)) for f in (0.25, 0.5, 0.75, 1.0)}
        | {stop + int(round(f * (t.size - 1 - stop))) for f in (0.25, 0.5, 1.0)}
    )
    pairs = [
        ("batch f64 0.8: 1e-6 m perturbation", runs["batch f64 0.8"][0], runs["batch f64 0.8"][1]),
        ("mujoco 0.5 ms: 1e-6 m perturbation", runs["mujoco 0.5 ms"][0], runs["mujoco 0.5 ms"][1]),
        ("batch f64: safety 0.8 vs 0.4", runs["batch f64 0.8"][0], runs["batch f64 0.4"][0]),
        ("batch: float32 vs float64 (0.8)", runs["batch f32 0.8"][0], runs["batch f64 0.8"][0]),
        ("mujoco 0.5 ms vs batch f64 0.4", runs["mujoco 0.5 ms"][0], runs["batch f64 0.4"][0]),
        ("mujoco 0.25 ms vs batch f64 0.4", runs["mujoco 0.25 ms"][0], runs["batch f64 0.4"][0]),
        ("mujoco 0.125 ms vs batch f64 0.4", runs["mujoco 0.125 ms"][0], runs["batch f64 0.4"][0]),
    ]
    head = "| pair | " + " | ".join(
        f"t = {t[k]:.3f} s{' (stop)' if k == stop else ''}" for k in picks
    )
    lines = [head + " |", "|" + "---|" * (len(picks) + 1)]
    for label, a, b in pairs:
        cells = " | ".join(f"{rms_mm(a.cloth[k], b.cloth[k]):.4g}" for k in picks)
        lines.append(f"| {label} | {cells} |")
    return lines, time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "convergence.md")
    ap.add_argument("--plans", default="/work/main/out", help="folder of paper_fold/ and fold/")
    ap.add_argument("--ensemble", type=int, default=5, help="members of the fold's ensemble")
    ap.add_argument("--paper-ensemble", type=int, default=1, help="members for paper_fold")
    ap.add_argument("--trials", type=int, default=0, help="draws for the agreement study")
    ap.add_argument("--trial-seed", type=int, default=2026)
    ap.add_argument("--only", choices=("paper_fold", "fold"), default=None)
    ap.add_argument(
        "--trials-only",
        action="store_true",
        help="only the agreement study (--trials), with MuJoCo 0.5 ms (the judge) as a third "
        "column and the search's own recorded trials run again",
    )
    ap.add_argument(
        "--growth",
        action="store_true",
        help="instead of the tables: the differences' growth over time (--only's motions)",
    )
    args = ap.parse_args(argv)
    runner = Runner.serial()
    start = time.perf_counter()
    md = [
        "# Convergence: MuJoCo's step against the batch engine",
        "",
        f"Command: `{' '.join(['python', 'benchmarks/convergence.py', *sys.argv[1:]])}`",
        "",
        f"Machine: {platform.machine()}, {platform.python_version()}, 2 CPU cores shared with "
        "another developer (run under `nice -n 10`, serially, one process): wall times are "
        "indicative only.",
        "",
        f"Reference: **{REFERENCE}** (the batch engine at half its default substep, float64). "
        "Distances are RMS over the joints named, in mm. The batch rows keep "
        "`timestep_s` = 0.5 ms, which sets their membrane damping (MuJoCo's backward "
        "difference over that step).",
        "",
    ]
    motions = [("paper_fold", args.paper_ensemble), ("fold", args.ensemble)]
    if args.growth:
        md[0] = "# Convergence: how the differences grow over time"
        for name, _ in motions:
            if args.only and name != args.only:
                continue
            problem = load_problem(Path(args.plans) / name / "problem.toml")
            traj = read_trajectory(Path(args.plans) / name / "trajectory.csv")
            lines, wall = growth(name, problem, traj)
            md += [f"## {name}: RMS (mm, all joints) between runs", "", *lines, ""]
            md += [f"Wall time: {wall:.0f} s.", ""]
            print("\n".join(lines), flush=True)
        motions = []
    if args.trials_only:
        md[0] = "# Success-rate agreement: the batch engine against MuJoCo"
        motions = []
    for name, ensemble in motions:
        if args.only and name != args.only:
            continue
        problem = load_problem(Path(args.plans) / name / "problem.toml")
        traj = read_trajectory(Path(args.plans) / name / "trajectory.csv")
        t0 = time.perf_counter()
        rows = study(name, problem, traj, ensemble, runner)
        grid = problem.physics.grid or (problem.cloth.rows, problem.cloth.cols)
        section = [
            f"## {name} ({problem.cloth.rows} x {problem.cloth.cols} cloth, simulated "
            f"{grid[0]} x {grid[1]}; T = {traj.t[-1]:.3f} s, horizon "
            f"{problem.fold.horizon_s} s)",
            "",
            *table(rows),
            "",
            f"Runs per row: {ensemble if ensemble > 1 else 1}"
            + (
                f" (perturb 1e-6 m, seeds 0-{ensemble - 1}; distances of member 0)"
                if ensemble > 1
                else " (unperturbed)"
            )
            + (
                "; MuJoCo 0.125 ms: one unperturbed run (its cost on 20 x 20)"
                if name == "paper_fold" and ensemble > 1
                else ""
            )
            + f". Wall time of this table: {time.perf_counter() - t0:.0f} s.",
            "",
        ]
        md += section
        print("\n".join(section), flush=True)
    if args.trials and args.only in (None, "fold") and not args.growth:
        problem = load_problem(Path(args.plans) / "fold" / "problem.toml")
        traj = read_trajectory(Path(args.plans) / "fold" / "trajectory.csv")
        lines, wall = agreement(
            problem, traj, args.trials, args.trial_seed, runner, judge=args.trials_only
        )
        if args.trials_only:
            more, more_wall = recorded_trials(
                problem, traj, Path(args.plans) / "fold" / "fold.json", runner
            )
            lines += ["", *more]
            wall += more_wall
        md += [
            f"## Success-rate agreement: the fold under {args.trials} draws of the perturbation "
            f"set (seed {args.trial_seed})",
            "",
            *lines,
            "",
            f"Wall time: {wall:.0f} s.",
            "",
        ]
        print("\n".join(lines), flush=True)
    md.append(f"Total wall time: {time.perf_counter() - start:.0f} s.")
    args.out.write_text("\n".join(md) + "\n")
    print(f"wrote {args.out} ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
