"""Independent cloth physics, the judge of a plan: settings, air, and the cloth engines.

- :mod:`~foldopt.physics.settings`: :class:`PhysicsSettings` (material, numerics, air, engine)
  and :class:`PhysicsRun`, shared by every engine.
- :mod:`~foldopt.physics.air`: aerodynamic forces on a triangulated cloth.
- :mod:`~foldopt.physics.mesh`: triangulations of the cloth (mirror-symmetric, isotropic).
- :mod:`~foldopt.physics.settle`: the settled hanging state, computed once and cached.
- :mod:`~foldopt.physics.mujoco_engine`: the MuJoCo flex cloth, :func:`simulate_cloth`.
- :mod:`~foldopt.physics.springs` (with :mod:`~foldopt.physics.lattice`): a numpy mass-spring
  cloth written from scratch, :func:`simulate_springs`, the same interface.

:data:`ENGINES` maps ``PhysicsSettings.engine`` to the engine's function;
:func:`simulate_physics` runs the one the settings name.
"""

from ..errors import PhysicsError
from .mujoco_engine import simulate_cloth
from .settings import ENGINE_NAMES, PhysicsRun, PhysicsSettings
from .springs import simulate_springs

#: Cloth engines by name; each has :func:`simulate_cloth`'s signature and returns a PhysicsRun.
ENGINES = {"mujoco": simulate_cloth, "springs": simulate_springs}
assert tuple(ENGINES) == ENGINE_NAMES


def simulate_physics(rows, cols, link_m, hand_t, hand_pos, settings=None, **kwargs) -> PhysicsRun:
    """Run the engine ``settings.engine`` names (default settings: MuJoCo).

    Same arguments as :func:`simulate_cloth` (``horizon_s``, ``sample_dt_s``, ``progress`` as
    keywords).
    """
    settings = PhysicsSettings() if settings is None else settings
    engine = getattr(settings, "engine", None)
    if engine not in ENGINES:
        raise PhysicsError(f"settings must be a PhysicsSettings naming an engine, got {settings!r}")
    return ENGINES[engine](rows, cols, link_m, hand_t, hand_pos, settings, **kwargs)


__all__ = [
    "ENGINES",
    "ENGINE_NAMES",
    "PhysicsRun",
    "PhysicsSettings",
    "simulate_cloth",
    "simulate_physics",
    "simulate_springs",
]
