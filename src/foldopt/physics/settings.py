"""Settings and results of a physics run, shared by every cloth engine."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import PhysicsError
from .engines import ENGINE_NAMES
from .mesh import MESHES

#: How the MuJoCo engine applies the bending force (``PhysicsSettings.bending_force``).
BENDING_FORCES = ("explicit", "implicit")
#: The batch engine's arithmetic (``PhysicsSettings.precision``).
PRECISIONS = ("float64", "float32")
#: Gravitational acceleration g (m/s^2), of the physics cloth and of the model (``foldopt.cloth``).
GRAVITY = 9.81

_NUMBER = (int, float, np.integer, np.floating)


class _Rule:
    """What one field of :class:`PhysicsSettings` must be: ``check(name, value)`` returns the
    value to keep or raises a PhysicsError naming ``PhysicsSettings.<name>``; the problem file's
    key (:mod:`foldopt.problem.schema`) takes its ``kind``, ``choices`` and ``problem_check``."""

    kind: str = ""
    choices: tuple[str, ...] | None = None
    problem_check: Callable[[Any], str | None] | None = None

    def check(self, name: str, value: Any) -> Any:
        """The value to keep; raises a PhysicsError naming ``PhysicsSettings.<name>``."""
        raise NotImplementedError


@dataclass(frozen=True)
class Number(_Rule):
    """A finite number that ``ok`` accepts: ``rule`` says which in PhysicsSettings' message
    (``"> 0"``), ``problem`` in the problem file's (default ``"must be " + rule``)."""

    ok: Callable[[float], bool]
    rule: str = ""
    problem: str = ""
    kind = "float"

    def check(self, name: str, value):
        number = isinstance(value, _NUMBER) and not isinstance(value, bool)
        if not number or not math.isfinite(value) or not self.ok(value):
            rule = f" {self.rule}" if self.rule else ""
            raise PhysicsError(
                f"PhysicsSettings.{name} must be a finite number{rule}, got {value!r}"
            )
        return value

    def problem_check(self, value) -> str | None:
        """The problem file's check of a finite number: what is wrong with it, or None."""
        return None if self.ok(value) else (self.problem or f"must be {self.rule}")


@dataclass(frozen=True)
class Flag(_Rule):
    """True or False."""

    kind = "bool"

    def check(self, name: str, value):
        if not isinstance(value, bool):
            raise PhysicsError(f"PhysicsSettings.{name} must be True or False, got {value!r}")
        return value


@dataclass(frozen=True)
class Vector(_Rule):
    """Three finite numbers in ``unit``, kept as a tuple of floats."""

    unit: str
    kind = "triple"

    def check(self, name: str, value):
        v = tuple(value)
        if len(v) != 3 or not all(isinstance(x, _NUMBER) and math.isfinite(x) for x in v):
            raise PhysicsError(
                f"PhysicsSettings.{name} must be 3 finite numbers ({self.unit}), got {v!r}"
            )
        return tuple(float(x) for x in v)


@dataclass(frozen=True)
class Choice(_Rule):
    """One of the strings ``choices``; ``said`` names them in the message (default: "one of
    a, b")."""

    choices: tuple[str, ...]
    said: str = ""
    kind = "str"

    def check(self, name: str, value):
        if not isinstance(value, str) or value not in self.choices:
            said = self.said or f"one of {', '.join(self.choices)}"
            raise PhysicsError(f"PhysicsSettings.{name} must be {said}, got {value!r}")
        return value


@dataclass(frozen=True)
class Grid(_Rule):
    """None, or (rows, cols): 2 integers >= 2, kept as a tuple of ints."""

    kind = "intpair"

    def check(self, name: str, value):
        if value is None:
            return None
        v = tuple(value)
        if len(v) != 2 or not all(
            isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 2 for n in v
        ):
            raise PhysicsError(
                f"PhysicsSettings.{name} must be None or 2 integers >= 2, got {value!r}"
            )
        return tuple(int(n) for n in v)


POSITIVE = Number(lambda v: v > 0, "> 0", "must be positive")
NON_NEGATIVE = Number(lambda v: v >= 0, ">= 0")

#: What each field of :class:`PhysicsSettings` must be, in the order ``__post_init__`` checks
#: them. The one definition: the problem file's
#: ``[physics]`` keys (:mod:`foldopt.problem.schema`) take their kinds, ranges and choices
#: from here.
FIELD_RULES: dict[str, _Rule] = {
    "mass_kg": POSITIVE,
    "membrane_stiffness": POSITIVE,
    "timestep_s": POSITIVE,
    "collision_radius_m": POSITIVE,
    "bending_stiffness": NON_NEGATIVE,
    "damping": NON_NEGATIVE,
    "settle_s": NON_NEGATIVE,
    "settle_drag": NON_NEGATIVE,
    "air_density": NON_NEGATIVE,
    "drag_normal": NON_NEGATIVE,
    "drag_tangential": NON_NEGATIVE,
    "gravity": Number(lambda v: True),
    "mass_skew": Number(lambda v: -1 < v < 1, "in (-1, 1)"),
    "poisson": Number(lambda v: 0 <= v < 0.5, "in [0, 0.5)"),
    "air": Flag(),
    "self_collision": Flag(),
    "wind": Vector("m/s"),
    "mesh": Choice(MESHES, " or ".join(map(repr, MESHES))),
    "grid": Grid(),
    "bending_force": Choice(BENDING_FORCES),
    "engine": Choice(ENGINE_NAMES),
    "precision": Choice(PRECISIONS),
}


@dataclass(frozen=True)
class PhysicsSettings:
    """Material and numerical settings of the MuJoCo cloth.

    Attributes:
        mass_kg: Mass of the whole cloth (kg), lumped on the vertices by area (``"isotropic"``
            mesh) or equally on the grid joints (``"grid"``).
        mass_skew: A left-right difference of the mass: each vertex's mass scaled by
            ``1 + mass_skew (2 y / W - 1)``, ``y`` its distance (m) across the cloth from hand
            1's corner and ``W`` the width, the total unchanged (0.05: the hand-2 half about
            5 % heavier than the hand-1 half, as a real cloth's sides may differ; negative:
            the hand-1 half). The MuJoCo and batch engines; the springs engine has none.
        membrane_stiffness: In-plane stiffness ``E * thickness`` (N/m).
        bending_stiffness: Plate bending rigidity ``E t^3 / (12 (1 - nu^2))`` (N m); 0 turns
            bending off (MuJoCo ``elastic2d="stretch"``).
        poisson: Poisson ratio (dimensionless, in [0, 0.5)).
        damping: Rayleigh stiffness-proportional damping coefficient (s); a mode of angular
            frequency w gets damping ratio ``damping * w / 2`` (1e-4 s: ~2 % for the lowest
            stretch mode of a 0.4 m cloth, ~1e-4 for its swinging). The discrete integrator adds
            a little numerical dissipation of its own.
        timestep_s: Maximum integration step (s).
        settle_s: Time (s) the cloth settles under gravity, corners held at the hands' start
            positions, before the motion starts; not part of the output.
        settle_drag: Drag rate (1/s) on every free joint during the settle only (joint damping
            ``settle_drag * joint mass``), to damp the settle oscillations; 0 disables it.
        gravity: Gravitational acceleration (m/s^2), acting along -z.
        self_collision: Self-contact (off by default, for speed): the MuJoCo engine's flex
            self-collision, or the batch engine's repulsion between vertices that are not
            neighbours within ``2 collision_radius_m`` (:mod:`~foldopt.physics.batch_contact`);
            the springs engine has none.
        collision_radius_m: The cloth's contact radius (m): MuJoCo's flex element radius,
            half the batch engine's contact gap; only relevant with self-collision; keep it
            below half the link length then.
        air: Aerodynamic forces on (:mod:`foldopt.physics.air`); False is a vacuum.
        air_density: Density of the air (kg/m^3).
        drag_normal: Normal (pressure) drag coefficient ``C_n`` of a cloth element moving face-on
            (a flat plate: about 1.2).
        drag_tangential: Tangential (skin-friction) coefficient ``C_t`` (about 0.02).
        wind: Constant wind velocity (m/s), world frame; the air is still by default.
        mesh: Triangulation of the cloth (:mod:`foldopt.physics.mesh`): ``"isotropic"`` (mirror
            symmetric, isotropic bending; cell centres added as extra vertices) or ``"grid"``
            (MuJoCo's grid flexcomp, every cell split along the same diagonal: 3 times stiffer
            in bending along the other diagonal and not mirror symmetric; kept for comparison).
        grid: (rows, cols) of the simulated cloth, None for the model's grid. A coarser grid
            simulates the same cloth (size, total mass, material) with fewer joints, and the
            result is interpolated bilinearly back onto the model's grid; the cells must stay
            square.
        engine: The cloth engine, one of :data:`ENGINE_NAMES`: ``"mujoco"`` (MuJoCo flex,
            :mod:`~foldopt.physics.mujoco_engine`), ``"springs"`` (numpy mass-spring
            lattice, :mod:`~foldopt.physics.springs`) or ``"batch"`` (the MuJoCo cloth
            integrated explicitly in JAX, many runs at once,
            :mod:`~foldopt.physics.batch_engine`).
        bending_force: How the MuJoCo engine applies bending, one of :data:`BENDING_FORCES`:
            ``"explicit"`` (MuJoCo's own bending force, which is linear in the positions, as
            an applied force at the start of each step; 3-5 times cheaper a step) or
            ``"implicit"`` (inside MuJoCo's implicit step).
            See :mod:`~foldopt.physics.mujoco_engine`.
        precision: The batch engine's arithmetic, one of :data:`PRECISIONS`: ``"float64"``
            (its forces equal MuJoCo's to rounding) or ``"float32"`` (about twice as fast on a
            CPU; a rounding of 1e-7 relative, far below the 1 um perturbations that the fold
            phase's ensembles start from). The other engines compute in float64.
    """

    mass_kg: float = 0.03
    mass_skew: float = 0.0
    membrane_stiffness: float = 2000.0
    bending_stiffness: float = 1e-5
    poisson: float = 0.0
    damping: float = 1e-4
    timestep_s: float = 0.0005
    settle_s: float = 0.5
    settle_drag: float = 10.0
    gravity: float = GRAVITY
    self_collision: bool = False
    collision_radius_m: float = 0.001
    air: bool = True
    air_density: float = 1.2
    drag_normal: float = 1.2
    drag_tangential: float = 0.02
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mesh: str = "isotropic"
    grid: tuple[int, int] | None = None
    engine: str = "mujoco"
    bending_force: str = "explicit"
    precision: str = "float64"

    def __post_init__(self) -> None:
        for name, rule in FIELD_RULES.items():
            object.__setattr__(self, name, rule.check(name, getattr(self, name)))

    @property
    def thickness_m(self) -> float:
        """Shell thickness (m) given to MuJoCo: ``sqrt(12 (1 - nu^2) D / Y)``.

        With zero bending stiffness (bending then off) a nominal 1 mm; only ``E t`` matters.
        """
        if self.bending_stiffness == 0:
            return 1e-3
        return math.sqrt(
            12.0 * (1.0 - self.poisson**2) * self.bending_stiffness / self.membrane_stiffness
        )

    @property
    def young_pa(self) -> float:
        """Young's modulus (Pa) given to MuJoCo: membrane stiffness / thickness."""
        return self.membrane_stiffness / self.thickness_m


@dataclass(frozen=True)
class PhysicsRun:
    """Result of :func:`simulate_cloth`.

    Attributes:
        t: (K,) sample times (s); t = 0 is the start of the motion (the settle is excluded).
        cloth: (K, rows, cols, 3) positions (m) of all grid joints, ``cloth[k, i-1, j-1]``
            (float64; float32 from the batch engine at ``precision = "float32"``, the
            precision it computed them in).
        hands: (K, 2, 3) commanded positions (m) of the two grasped corners.
        wall_time_s: Wall-clock time (s) of building the model and simulating.
        engine: The engine's name (``"mujoco"``, ``"springs"``, ``"batch"``).
        version: The engine's version (``mujoco.__version__`` for MuJoCo).
        settings: The settings used.
        settle_reused: True if the settled hanging state came from the settle cache
            (:mod:`foldopt.physics.settle`) instead of being simulated in this call.
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    wall_time_s: float
    engine: str
    version: str
    settings: PhysicsSettings
    settle_reused: bool = False


def check_non_negative(value, name: str, unit: str) -> float:
    """``value`` of an engine call's argument ``name`` (in ``unit``), checked: a finite number
    >= 0.

    Raises:
        PhysicsError: Anything else.
    """
    number = isinstance(value, (int, float, np.integer, np.floating))
    if isinstance(value, bool) or not number or not (0 <= value < math.inf):
        raise PhysicsError(f"{name} must be a finite number >= 0 ({unit}), got {value!r}")
    return float(value)


def check_perturbation(perturb_m) -> float:
    """``perturb_m`` (m) of an engine call, checked: a finite number >= 0.

    Raises:
        PhysicsError: Anything else.
    """
    return check_non_negative(perturb_m, "perturb_m", "m")
