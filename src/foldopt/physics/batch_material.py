"""The material of a batch engine member: what it may have of its own, what it settles with.

A batch's members share one cloth's force constants (:func:`material_free`: their settings with
the default material), scaled by each member's material ratios (:func:`ratios`;
:data:`~foldopt.physics.batch_forces.RATIOS`), and start from the settled state of their
material rounded to a coarse grid (:func:`settle_material`). See
:mod:`foldopt.physics.batch_engine`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from . import batch_forces as bf
from .settings import PhysicsSettings

__all__ = ["SETTLE_GRID", "material_free", "ratios", "settle_material"]


def material_free(settings: PhysicsSettings) -> PhysicsSettings:
    """The settings with the material (:data:`~foldopt.physics.batch_forces.RATIOS`) at
    :class:`PhysicsSettings`' defaults: the cloth whose force constants a batch scales."""
    default = PhysicsSettings()
    return replace(settings, **{f: getattr(default, f) for f in bf.RATIOS})


#: The settle's material grid (:func:`settle_material`): ratio between neighbouring values.
SETTLE_GRID = 1.25


def settle_material(settings: PhysicsSettings) -> PhysicsSettings:
    """The settings a member's start settles with: its mass and membrane stiffness rounded to
    the nearest point (in log scale) of a grid of ratio :data:`SETTLE_GRID` through the
    defaults, its bending stiffness, drag and damping at the defaults (a hanging cloth's
    equilibrium does not depend on them: measured 0.000 mm over the perturbation set's ranges,
    and for the damping x 0.2 and x 10); the rest as
    given. So the draws of a perturbation set share a few settled states (cached as the MuJoCo
    engine caches its own) instead of one settle each. Measured on fold.toml's 10 x 10 judge
    (MuJoCo's settle, ``benchmarks/settle_material.py``): the hanging state moves 0.06 mm for a
    mass x 0.8 or x 1.2, 0.29 mm for a membrane stiffness x 0.5, 0.40 mm for both extremes at
    once, so a rounding within a factor 1.12 of the member's own moves its start by well under
    0.1 mm."""
    default = PhysicsSettings()

    def rounded(value: float, ref: float) -> float:
        return ref * SETTLE_GRID ** round(math.log(value / ref) / math.log(SETTLE_GRID))

    return replace(
        settings,
        mass_kg=rounded(settings.mass_kg, default.mass_kg),
        membrane_stiffness=rounded(settings.membrane_stiffness, default.membrane_stiffness),
        bending_stiffness=default.bending_stiffness,
        drag_normal=default.drag_normal,
        drag_tangential=default.drag_tangential,
        damping=default.damping,
    )


def ratios(checked) -> np.ndarray:
    """(M, 6) each member's material over :func:`material_free`'s, in
    :data:`~foldopt.physics.batch_forces.RATIOS` order (a zero bending stiffness: 0)."""
    default = PhysicsSettings()
    return np.array(
        [[getattr(c[4], f) / getattr(default, f) for f in bf.RATIOS] for c in checked], float
    )
