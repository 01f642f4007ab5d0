"""``[perturb]``'s typed settings: the perturbation set's ranges (defined here, once; the
schema's ``[perturb]`` keys take their defaults from them)."""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = ["PerturbSettings"]


@dataclass(frozen=True)
class PerturbSettings:
    """``[perturb]``: the range of each factor of the perturbation set a fold must survive
    (:mod:`foldopt.foldsearch.perturb`), each drawn uniformly within it: multipliers of the
    ``[physics]`` mass, membrane and bending stiffness and drag; ``late``, one hand's delay (s);
    ``swing``, the sliders' excursion before the motion (m)."""

    mass: tuple[float, float] = (0.8, 1.2)
    membrane: tuple[float, float] = (0.5, 1.5)
    bending: tuple[float, float] = (0.5, 1.5)
    drag: tuple[float, float] = (0.75, 1.25)
    late: tuple[float, float] = (0.0, 2e-3)
    swing: tuple[float, float] = (-0.01, 0.01)

    def __post_init__(self) -> None:
        for name in self.ranges:
            lo, hi = (float(x) for x in getattr(self, name))
            object.__setattr__(self, name, (lo, hi))

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """Each factor's range, by factor name, in the order of the table."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
