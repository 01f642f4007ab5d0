"""The perturbation set a fold must survive, and its success rate.

A fold found on the nominal cloth is worth as much as it survives what differs between that
cloth and the one a robot folds: the set below, each factor drawn uniformly and
independently within its range for each trial (the problem's ``[perturb]`` section sets the
ranges, :class:`~foldopt.problem.PerturbSettings`; the defaults are these):

==========  =========================================================  =================
factor      what changes                                               range
==========  =========================================================  =================
mass        ``[physics] mass``                                         x [0.8, 1.2]
membrane    ``[physics] membrane_stiffness``                           x [0.5, 1.5]
bending     ``[physics] bending_stiffness``                            x [0.5, 1.5]
drag        ``[physics] drag_normal`` and ``drag_tangential``          x [0.75, 1.25]
late        one hand (1 or 2, at random) starts and ends late by       [0, 2] ms
swing       the cloth swings at the start: before the motion the       [-1, 1] cm
            sliders go out and back by this much (a raised cosine
            over :data:`SWING_TIME_S`), then the motion starts at once
==========  =========================================================  =================

The late hand follows the same trajectory delayed (linearly interpolated between samples, so
its speeds and accelerations stay within the limits), and the motion ends when it stops. The
swing's excursion is turned inwards at a slider limit. Both change only the trajectory: any
executor can run them (a real robot too); the material factors change the problem's
``[physics]`` section.

The success rate of ``k`` graspable folds in ``n`` trials comes with the Wilson score interval
at 95 % (:func:`success_rate`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..problem.perturb import PerturbSettings
from ..trajectory import Trajectory

__all__ = [
    "FACTORS",
    "MATERIAL_FIELDS",
    "RANGES",
    "SWING_TIME_S",
    "Perturbation",
    "sample_perturbations",
    "success_rate",
]

#: Default range of each factor (``[perturb]``'s defaults): multipliers for the material, s for
#: ``late``, m for ``swing``.
RANGES = PerturbSettings().ranges
#: The perturbation factors, in the order of the table.
FACTORS = tuple(RANGES)
#: The ``[physics]`` fields each material factor multiplies (the drag scales both coefficients).
MATERIAL_FIELDS = {
    "mass": ("mass_kg",),
    "membrane": ("membrane_stiffness",),
    "bending": ("bending_stiffness",),
    "drag": ("drag_normal", "drag_tangential"),
}
#: Duration (s) of the out-and-back slider excursion that sets the cloth swinging.
SWING_TIME_S = 0.2


@dataclass(frozen=True)
class Perturbation:
    """One trial's differences from the nominal cloth and motion (module docstring).

    Attributes:
        mass, membrane, bending, drag: Multipliers of the ``[physics]`` values.
        late_s: Delay (s) of ``late_hand``.
        late_hand: The hand that is late (1 or 2).
        swing_m: Slider excursion (m) before the motion (0: none).
    """

    mass: float = 1.0
    membrane: float = 1.0
    bending: float = 1.0
    drag: float = 1.0
    late_s: float = 0.0
    late_hand: int = 2
    swing_m: float = 0.0

    def as_dict(self) -> dict:
        """Plain values."""
        return {k: float(v) if k != "late_hand" else int(v) for k, v in asdict(self).items()}

    def problem(self, problem):
        """The problem with its ``[physics]`` material scaled."""
        p = problem.physics
        scaled = {
            name: getattr(p, name) * getattr(self, factor)
            for factor, names in MATERIAL_FIELDS.items()
            for name in names
        }
        return replace(problem, physics=replace(p, **scaled))

    def trajectory(self, trajectory: Trajectory, limits) -> Trajectory:
        """The trajectory with the late hand and the swing before it.

        Raises:
            ProblemError: A swing that does not fit the slider's range either way.
        """
        t, q = np.asarray(trajectory.t, float), np.asarray(trajectory.q, float)
        dt = float(t[1] - t[0])
        if self.late_s > 0:
            extra = math.ceil(self.late_s / dt - 1e-9)
            t_new = np.arange(t.size + extra) * dt
            q_new = np.vstack([q, np.repeat(q[-1:], extra, axis=0)])
            cols = [0, 1] if self.late_hand == 1 else [2, 3]
            for c in cols:
                q_new[:, c] = np.interp(t_new - self.late_s, t, q[:, c])
            t, q = t_new, q_new
        if self.swing_m != 0:
            n = int(round(SWING_TIME_S / dt))
            s = np.arange(n) * dt
            bump = 0.5 * (1 - np.cos(2 * math.pi * s / SWING_TIME_S))
            amp = self.swing_m
            for c in (0, 2):
                if not (limits.lower[c] <= q[0, c] + amp <= limits.upper[c]):
                    amp = -amp
                if not (limits.lower[c] <= q[0, c] + amp <= limits.upper[c]):
                    raise ProblemError(
                        f"a swing of {abs(amp) * 100:.1f} cm does not fit the slider's range"
                    )
            pre = np.repeat(q[:1], n, axis=0)
            pre[:, [0, 2]] += amp * bump[:, None]
            q = np.vstack([pre, q])
            t = np.arange(q.shape[0]) * dt
        return Trajectory(t, q)


def sample_perturbations(
    n: int,
    seed: int,
    factors: tuple[str, ...] = FACTORS,
    ranges: dict[str, tuple[float, float]] | None = None,
) -> list[Perturbation]:
    """``n`` trials with ``factors`` drawn uniformly in ``ranges`` (default :data:`RANGES`,
    e.g. a problem's ``problem.perturb.ranges``), the others nominal. The draws are the same
    stream whatever the ranges: the same seed gives the same unit draws, scaled to the ranges.

    Raises:
        ProblemError: An unknown factor, or ``n < 0``.
    """
    unknown = sorted(set(factors) - set(FACTORS))
    if unknown:
        raise ProblemError(f"unknown perturbation factor(s) {', '.join(unknown)}")
    if n < 0:
        raise ProblemError(f"number of trials must be >= 0, got {n}")
    bounds = RANGES if ranges is None else ranges
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        draw = {f: float(rng.uniform(*bounds[f])) for f in FACTORS}  # all drawn: same stream
        hand = int(rng.integers(1, 3))
        kw: dict[str, Any] = {
            f: draw[f] for f in ("mass", "membrane", "bending", "drag") if f in factors
        }
        if "late" in factors:
            kw.update(late_s=draw["late"], late_hand=hand)
        if "swing" in factors:
            kw["swing_m"] = draw["swing"]
        out.append(Perturbation(**kw))
    return out


def success_rate(successes: int, trials: int) -> dict:
    """Rate and 95 % Wilson score interval of ``successes`` in ``trials`` (None if no trial)."""
    if trials <= 0:
        return {"trials": 0, "successes": 0, "success_rate": None, "interval": None}
    from scipy.stats import binomtest

    ci = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return {
        "trials": int(trials),
        "successes": int(successes),
        "success_rate": successes / trials,
        "interval": [float(ci.low), float(ci.high)],
    }
