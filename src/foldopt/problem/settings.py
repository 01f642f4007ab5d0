"""The typed settings of the problem file's sections (their keys and meanings in :data:`SCHEMA`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..physics.settings import PhysicsSettings
from .perturb import PerturbSettings
from .schema import FAMILY_NAMES, SCHEMA


@dataclass(frozen=True)
class SolverSettings:
    """``[solver]``: the planner and the optimiser's settings (meanings in :data:`SCHEMA`)."""

    method: str
    hands: str
    knots: int
    smoothness: float
    max_iter: int
    tol: float
    eps_m: float
    retime_rounds: int
    verbose: bool


@dataclass(frozen=True)
class FoldSettings:
    """``[fold]``: the fold phase after the stop (meanings in :data:`SCHEMA`)."""

    horizon_s: float
    capture_radius_m: float
    goal: str
    capture_speed_mps: float
    dwell_s: float


@dataclass(frozen=True)
class SearchSettings:
    """``[search]``: the fold search's budget and optimiser (meanings in :data:`SCHEMA`)."""

    budget: int
    grid: tuple[int, int]
    population: int
    sigma: float
    seed: int
    confirm: int
    trials: int
    robust: int
    robust_budget: int
    robust_sigma: float
    start: tuple[tuple[str, float], ...] | None = None  # (name, value) pairs, as in the file
    timestep_s: float | None = None  # None: the [physics] timestep
    robust_screen: float | None = None  # None: every robust candidate on every cloth
    robust_fresh: bool = True
    restarts: int = 1
    confirm_draws: int | None = None  # None: robust
    cross_check: int = 0
    family: str = FAMILY_NAMES[0]
    robust_cap: float | None = None  # None: the robust score's runs uncapped

    def __post_init__(self) -> None:
        object.__setattr__(self, "grid", tuple(int(n) for n in self.grid))
        if self.start is not None:
            pairs = self.start.items() if isinstance(self.start, dict) else self.start
            object.__setattr__(self, "start", tuple((str(k), float(v)) for k, v in pairs))


def section_settings(section: str, values: dict[str, Any] | None = None, **extra):
    """The typed settings of a ``section`` from its validated ``values`` (default: defaults).

    ``[solver]`` gives a :class:`SolverSettings`, ``[fold]`` a :class:`FoldSettings`,
    ``[physics]`` a :class:`~foldopt.physics.settings.PhysicsSettings`; each key goes to the
    field its :class:`Key` names (``attr``), ``extra`` adds fields no key sets.
    """
    cls = {
        "solver": SolverSettings,
        "fold": FoldSettings,
        "search": SearchSettings,
        "perturb": PerturbSettings,
        "physics": PhysicsSettings,
    }[section]
    keys = SCHEMA[section]
    if values is None:
        values = {key: spec.default for key, spec in keys.items()}
    return cls(**{spec.attr or key: values[key] for key, spec in keys.items()}, **extra)


@dataclass(frozen=True)
class Motion:
    """Motion timing: fixed ``duration_s``, or free within ``[min_s, max_s]``."""

    duration_s: float | None
    min_s: float | None
    max_s: float | None
    sample_rate_hz: float

    @property
    def free(self) -> bool:
        """Whether the optimiser chooses the duration."""
        return self.duration_s is None

    @property
    def shortest_s(self) -> float:
        """The shortest duration allowed (s): the fixed one, or ``min_s``."""
        value = self.duration_s if self.duration_s is not None else self.min_s
        assert value is not None  # a free duration has its range (checked on loading)
        return float(value)

    @property
    def longest_s(self) -> float:
        """The longest duration allowed (s): the fixed one, or ``max_s``."""
        value = self.duration_s if self.duration_s is not None else self.max_s
        assert value is not None  # a free duration has its range (checked on loading)
        return float(value)
