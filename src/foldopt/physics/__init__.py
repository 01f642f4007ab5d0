"""Independent cloth physics, the judge of a plan: settings, air, and the cloth engines.

- :mod:`~foldopt.physics.settings`: :class:`PhysicsSettings` (material, numerics, air) and
  :class:`PhysicsRun`, shared by every engine.
- :mod:`~foldopt.physics.air`: aerodynamic forces on a triangulated cloth.
- :mod:`~foldopt.physics.mesh`: triangulations of the cloth (mirror-symmetric, isotropic).
- :mod:`~foldopt.physics.settle`: the settled hanging state, computed once and cached.
- :mod:`~foldopt.physics.mujoco_engine`: the MuJoCo flex cloth, :func:`simulate_cloth`.
"""

from .mujoco_engine import simulate_cloth
from .settings import PhysicsRun, PhysicsSettings

__all__ = ["PhysicsRun", "PhysicsSettings", "simulate_cloth"]
