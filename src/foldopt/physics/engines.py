"""The cloth engines' registry: one name per engine, resolved to its function on first use.

Every engine has :func:`foldopt.physics.mujoco_engine.simulate_cloth`'s signature and returns a
:class:`~foldopt.physics.settings.PhysicsRun`. A run names its engine by a key of
:data:`ENGINES` or by any importable ``"package.module:function"`` of that signature.
Importing this module imports no engine (MuJoCo is loaded when a run needs it).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from ..errors import PhysicsError

__all__ = ["ENGINES", "ENGINE_NAMES", "is_engine_name", "resolve_engine"]

#: The built-in engines: name -> ``"module:function"``.
ENGINES = {
    "mujoco": "foldopt.physics.mujoco_engine:simulate_cloth",
    "springs": "foldopt.physics.springs:simulate_springs",
    "batch": "foldopt.physics.batch_jobs:simulate_batch_cloth",
}
#: Their names, in order (``PhysicsSettings.engine`` is one of them).
ENGINE_NAMES = tuple(ENGINES)


def is_engine_name(engine) -> bool:
    """A built-in engine's name or a ``"module:function"`` path (not yet imported)."""
    return isinstance(engine, str) and (engine in ENGINES or ":" in engine)


def resolve_engine(engine: str) -> Callable:
    """The engine function of a name in :data:`ENGINES` or a ``"module:function"`` path.

    Raises:
        PhysicsError: Unknown name, or a module or function that cannot be imported.
    """
    if not isinstance(engine, str) or not engine:
        raise PhysicsError(f"engine must be a name ({', '.join(ENGINES)}), got {engine!r}")
    path = ENGINES.get(engine, engine)
    module_name, _, func_name = path.partition(":")
    if not func_name:
        raise PhysicsError(f"unknown physics engine {engine!r} (one of {', '.join(ENGINES)})")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PhysicsError(
            f"physics engine {engine!r}: cannot import {module_name}: {exc}"
        ) from None
    fn = getattr(module, func_name, None)
    if not callable(fn):
        raise PhysicsError(f"physics engine {engine!r}: {module_name} has no {func_name}()")
    return fn
