"""Independent cloth physics, the judge of a plan: settings, air, and the cloth engines.

- :mod:`~foldopt.physics.settings`: :class:`PhysicsSettings` (material, numerics, air, engine)
  and :class:`PhysicsRun`, shared by every engine.
- :mod:`~foldopt.physics.engines`: the engines' registry (:data:`ENGINES`, name -> where).
- :mod:`~foldopt.physics.air`: aerodynamic forces on a triangulated cloth.
- :mod:`~foldopt.physics.mesh`: triangulations of the cloth (mirror-symmetric, isotropic).
- :mod:`~foldopt.physics.settle`: the settled hanging state, computed once and cached.
- :mod:`~foldopt.physics.mujoco_engine`: the MuJoCo flex cloth, :func:`simulate_cloth`.
- :mod:`~foldopt.physics.mujoco_model`: its MuJoCo model (MJCF, vertex map, bending operator).
- :mod:`~foldopt.physics.membrane`: MuJoCo's membrane (stretch) force in array operations,
  its constants read from the compiled model (for a batched engine).
- :mod:`~foldopt.physics.springs` (with :mod:`~foldopt.physics.lattice`): a numpy mass-spring
  cloth written from scratch, :func:`simulate_springs`, the same interface.
- :mod:`~foldopt.physics.batch_engine`: the MuJoCo engine's cloth, many runs at once,
  integrated explicitly in JAX (``simulate_batch``); its forces
  (:mod:`~foldopt.physics.batch_forces`, :mod:`~foldopt.physics.batch_contact`), members'
  materials (:mod:`~foldopt.physics.batch_material`), integration and scheduling
  (:mod:`~foldopt.physics.batch_integrate`), and its face to the executor's jobs
  (:mod:`~foldopt.physics.batch_jobs`).

A run of a trajectory goes through :mod:`foldopt.execution` (a
:class:`~foldopt.execution.PhysicsExecutor`, or a :class:`~foldopt.execution.PhysicsJob` on a
:class:`~foldopt.execution.Runner`), which resolves the engine the settings name.
"""

from .engines import ENGINE_NAMES, ENGINES, resolve_engine
from .mujoco_engine import simulate_cloth
from .settings import PhysicsRun, PhysicsSettings
from .springs import simulate_springs

__all__ = [
    "ENGINES",
    "ENGINE_NAMES",
    "PhysicsRun",
    "PhysicsSettings",
    "resolve_engine",
    "simulate_cloth",
    "simulate_springs",
]
