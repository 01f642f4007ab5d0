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
    results["forward_s"] = median_time(lambda: simulate(problem, traj))
    results["forward_casadi_s"] = median_time(
        lambda: simulate(problem, traj, backend="casadi"), repeat=5
    )
    results["forward_casadi_over_numpy"] = results["forward_casadi_s"] / results["forward_s"]


DESCRIPTIONS = {
    "forward_s": "model, 20 x 20 cloth at all 401 samples of a 0.4 s motion (numpy fast path)",
    "forward_casadi_s": "the same through the symbolic CasADi Function, mapped",
    "forward_casadi_over_numpy": "ratio of the two, same run",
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
        unit = "" if "_over_" in key else " s"
        print(f"{key:28s} {value:10.4f}{unit}   {DESCRIPTIONS.get(key, '')}")
    write_json(out, results)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
