"""Runs per second of the batch engine against the MuJoCo engine, on the same fold runs.

A 10 x 10 cloth (4 cm links): a 0.2 s min-jerk swing (hands up 0.15 m and back 0.1 m, each
member's amplitude a little different) and 0.3 s of fold (hands at rest), sampled every 5 ms,
each member perturbed by 1 um with its own seed. The MuJoCo engine runs the members one by one
(``simulate_cloth``, settled state cached); the batch engine runs them at once
(``simulate_batch``), timed after a first call that compiles. Also prints how far the batch
engine's member 0 is from the MuJoCo engine's (and the MuJoCo engine's own step-halving
difference, for scale). Not a test; ``python benchmarks/batch_engine.py [--sizes 1 16 64]``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from foldopt.physics import PhysicsSettings, simulate_cloth
from foldopt.physics.batch_engine import Member, simulate_batch
from foldopt.trajectory import min_jerk

N, LINK, SWING, FOLD, DT = 10, 0.04, 0.2, 0.3, 0.005
START = np.array([0.0, 0.0, 1.0])


def member(k: int) -> Member:
    """Member k: its swing amplitude and perturbation seed."""
    t = np.linspace(0.0, SWING, 201)
    scale = 1.0 + 0.01 * (k % 7)
    move = np.array([-0.1, 0.0, 0.15]) * scale
    pos = np.empty((t.size, 2, 3))
    pos[:, 0] = START
    pos[:, 1] = START + [0.0, (N - 1) * LINK, 0.0]
    pos += (min_jerk(t / SWING)[:, None] * move)[:, None, :]
    return Member(t, pos, perturb_m=1e-6, seed=k)


def mujoco_runs(members, settings):
    return [
        simulate_cloth(
            N,
            N,
            LINK,
            m.hand_t,
            m.hand_pos,
            settings,
            horizon_s=FOLD,
            sample_dt_s=DT,
            perturb_m=m.perturb_m,
            seed=m.seed,
        )
        for m in members
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--mujoco-runs", type=int, default=8)
    parser.add_argument("--precision", choices=("float64", "float32"), default="float64")
    args = parser.parse_args()
    settings = PhysicsSettings()
    batch_settings = replace(settings, engine="batch", precision=args.precision)
    members = [member(k) for k in range(max(args.sizes))]
    mujoco_runs(members[:1], settings)  # settle (cached)
    t0 = time.perf_counter()
    mj = mujoco_runs(members[: args.mujoco_runs], settings)
    mj_rate = args.mujoco_runs / (time.perf_counter() - t0)
    print(f"mujoco  {args.mujoco_runs:3d} runs one by one: {mj_rate:8.2f} runs/s")
    for size in args.sizes:
        t0 = time.perf_counter()
        simulate_batch(N, N, LINK, members[:size], batch_settings, FOLD, DT)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        runs = simulate_batch(N, N, LINK, members[:size], batch_settings, FOLD, DT)
        rate = size / (time.perf_counter() - t0)
        print(
            f"batch   {size:3d} members:          {rate:8.2f} runs/s "
            f"({rate / mj_rate:5.2f} x mujoco; first call {first:.1f} s with compiling)"
        )
    half = mujoco_runs(members[:1], replace(settings, timestep_s=settings.timestep_s / 2))

    def gaps(a, b):
        com = np.linalg.norm(a.mean(axis=(1, 2)) - b.mean(axis=(1, 2)), axis=-1).max()
        return np.linalg.norm(a - b, axis=-1).max() * 1e3, com * 1e3

    batch_gap, batch_com = gaps(runs[0].cloth, mj[0].cloth)
    half_gap, half_com = gaps(half[0].cloth, mj[0].cloth)
    print(
        "member 0, max over samples, mm (joints; centre of mass): "
        f"batch - mujoco {batch_gap:.2f}; {batch_com:.2f}, "
        f"mujoco 0.5 ms - 0.25 ms {half_gap:.2f}; {half_com:.2f}"
    )


if __name__ == "__main__":
    main()
