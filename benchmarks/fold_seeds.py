"""A robust fold with every seed: ``foldopt fold`` once per ``[search] seed``, as a user runs it.

For each seed the problem file is copied with ``[search] seed`` set (nothing else changed) and
``foldopt fold COPY -o OUT/seed-N`` runs in a process of its own (``--workers``, ``--start`` as
given). Printed, one row per seed (issue #25's table): the physics runs, the wall time, the
fold's figures on the nominal cloth, the judge's success rate with its 95 % interval and the
cross-check's (``fold.json``'s ``robustness`` and ``cross_check``). ``--search KEY=VALUE``
sets ``[search]`` values in every copy, ``--factors`` draws only the factors named (the others'
``[perturb]`` ranges set to no change). Not a test:

    python benchmarks/fold_seeds.py problems/fold_batch.toml --seeds 1 2 3 --workers 0
    python benchmarks/fold_seeds.py problems/fold_batch.toml --seeds 1 --workers 0 \\
        --start out/fold --search robust=32 population=12 robust_budget=6336 restarts=1 \\
        confirm_draws=64 --factors swing
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path


def with_keys(text: str, section: str, values: dict[str, str]) -> str:
    """The problem file's text with ``[section] key = value`` for each of ``values`` (TOML
    text; added, or replacing the section's own line; the section added if it is missing)."""
    lines = text.splitlines()
    own = [f"{key} = {value}" for key, value in values.items()]
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == f"[{section}]")
    except StopIteration:
        return "\n".join([*lines, "", f"[{section}]", *own]) + "\n"
    end = next(
        (i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")),
        len(lines),
    )
    keys = "|".join(map(re.escape, values))
    body = [line for line in lines[start + 1 : end] if not re.match(rf"\s*({keys})\s*=", line)]
    return "\n".join([*lines[: start + 1], *own, *body, *lines[end:]]) + "\n"


def with_seed(text: str, seed: int) -> str:
    """The problem file's text with ``[search] seed = seed`` (added, or replacing its own)."""
    return with_keys(text, "search", {"seed": str(seed)})


def with_factors(text: str, factors: list[str]) -> str:
    """The problem file's text with only ``factors`` of the perturbation set drawn: every
    other factor's ``[perturb]`` range set to no change (a multiplier of 1, no delay or
    swing)."""
    from foldopt.foldsearch.perturb import FACTORS

    unknown = sorted(set(factors) - set(FACTORS))
    if unknown:
        raise SystemExit(f"fold_seeds: unknown factor(s) {', '.join(unknown)}")
    none = {f: "[0.0, 0.0]" if f in ("late", "swing") else "[1.0, 1.0]" for f in FACTORS}
    return with_keys(text, "perturb", {f: v for f, v in none.items() if f not in factors})


def rate(record: dict | None) -> str:
    """``k/n = p % (lo-hi %)`` of a ``fold.json`` success record."""
    if not record:
        return "n/a"
    k, n, (lo, hi) = record["successes"], record["trials"], record["interval"]
    return f"{k}/{n} = {100 * record['success_rate']:.0f} % ({100 * lo:.0f}-{100 * hi:.0f} %)"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--out", type=Path, default=Path("out/fold_seeds"))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--start", type=Path, default=None)
    ap.add_argument(
        "--search",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="[search] values to set in each copy (TOML values, e.g. robust=32)",
    )
    ap.add_argument(
        "--factors",
        nargs="+",
        default=None,
        help="draw only these perturbation factors (the others' [perturb] ranges: no change)",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    text = args.problem.read_text()
    if args.search:
        pairs = [item.split("=", 1) for item in args.search]
        if any(len(pair) != 2 for pair in pairs):
            raise SystemExit("fold_seeds: --search takes KEY=VALUE pairs")
        text = with_keys(text, "search", {k.strip(): v.strip() for k, v in pairs})
    if args.factors is not None:
        text = with_factors(text, args.factors)
    rows, judge = [], "n/a"
    for seed in args.seeds:
        copy = args.out / f"{args.problem.stem}-seed-{seed}.toml"
        copy.write_text(with_seed(text, seed))
        out = args.out / f"seed-{seed}"
        cmd = [sys.executable, "-m", "foldopt", "fold", str(copy), "-o", str(out), "-q"]
        cmd += [] if args.workers is None else ["--workers", str(args.workers)]
        cmd += [] if args.start is None else ["--start", str(args.start)]
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        last = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
        if done.returncode:
            rows.append(f"| {seed} | | {wall:.0f} s | failed: {last} | | |")
            continue
        summary = json.loads((out / "fold.json").read_text())
        best = summary["best"] or {}
        fold = (
            f"{'graspable' if best.get('graspable') else 'not graspable'}: "
            f"{1e3 * best.get('closest_m', float('nan')):.1f} mm at "
            f"{best.get('speed_mps', float('nan')):.2f} m/s"
        )
        runs = summary["search"]["runs_this_call"]
        own = (summary.get("robustness") or {}).get("engine") or {}
        rows.append(
            f"| {seed} | {runs} | {wall:.0f} s | {fold} | {rate(summary.get('robustness'))} | "
            f"{rate(summary.get('cross_check'))} |"
        )
        judge = f"{own.get('name')} {own.get('timestep_s')} s {own.get('grid')}"
        print(rows[-1], flush=True)
    print(f"\n{args.problem}, seeds {args.seeds}; the judge: {judge}\n")
    print("| seed | physics runs | wall | best fold (nominal) | judge | cross-check |")
    print("| --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
