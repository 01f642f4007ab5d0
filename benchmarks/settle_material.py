"""How far the hanging (settled) state moves with the material: the batch engine's settle grid.

The batch engine starts a member from the MuJoCo settled state of its material rounded to a
grid (``foldopt.physics.batch_material.settle_material``). This prints, for fold.toml's judge
(the 20 x 20 paper cloth simulated on 10 x 10), how far MuJoCo's settled state of each extreme
of the perturbation set is from the nominal one (max and RMS over the grid joints). Not a test;
``python benchmarks/settle_material.py``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from foldopt.physics import PhysicsSettings, simulate_cloth

N, LINK = 20, 0.02
CASES = [
    ("mass x 1.2", {"mass_kg": 0.036}),
    ("mass x 0.8", {"mass_kg": 0.024}),
    ("membrane x 0.5", {"membrane_stiffness": 1000.0}),
    ("membrane x 1.5", {"membrane_stiffness": 3000.0}),
    ("bending x 1.5", {"bending_stiffness": 1.5e-5}),
    ("bending x 0.5", {"bending_stiffness": 0.5e-5}),
    ("drag x 1.25", {"drag_normal": 1.5, "drag_tangential": 0.025}),
    ("damping x 10", {"damping": 1e-3}),
    ("damping x 0.2", {"damping": 2e-5}),
    (
        "mass x 1.2, membrane x 0.5, bending x 0.5",
        {
            "mass_kg": 0.036,
            "membrane_stiffness": 1000.0,
            "bending_stiffness": 0.5e-5,
        },
    ),
]


def settled(settings: PhysicsSettings) -> np.ndarray:
    """The settled grid joints (rows, cols, 3) (m): the first sample of a run at rest."""
    t = np.array([0.0, 0.001])
    pos = np.zeros((2, 2, 3))
    pos[:, 0] = [0.2, 0.0, 1.0]
    pos[:, 1] = [0.2, (N - 1) * LINK, 1.0]
    return simulate_cloth(N, N, LINK, t, pos, settings, 0.0, 0.001).cloth[0]


def main() -> None:
    base = PhysicsSettings(grid=(10, 10))
    ref = settled(base)
    for name, change in CASES:
        d = np.linalg.norm(settled(replace(base, **change)) - ref, axis=-1)
        rms = np.sqrt(np.mean(d**2))
        print(f"{name:44s} max {d.max() * 1e3:.3f} mm, RMS {rms * 1e3:.3f} mm")


if __name__ == "__main__":
    main()
