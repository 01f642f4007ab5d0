"""The motion family the fold search explores: a pull of the sliders and a swing of the wrists.

The paper's fold (Section IV, Fig. 12) is a pull of the cloth with the hand swung during it,
then a hard stop: the cloth, still moving, rolls over the hands. The family holds exactly that,
both hands alike (a mirror-symmetric motion of a mirror-symmetric cloth), from a fixed start
pose (``[start] grasp``; fixed so that the settled hanging cloth is computed once and reused,
:mod:`foldopt.physics.settle`):

- the sliders move rest to rest from the start to ``slider_end_m`` with a trapezoidal speed
  profile: accelerate at ``slider_accel`` times the acceleration limit, cruise at
  ``slider_speed`` times the speed limit, brake at ``slider_decel`` times the acceleration
  limit (a hard stop is ``slider_decel`` = 1), and they stop at the end of the motion, T;
- the wrists move rest to rest from the start to ``wrist_end_rad``, the same kind of profile
  (``wrist_speed``; ``wrist_accel`` for both ramps), starting at ``wrist_timing`` times the slack
  ``T - (wrist move time)`` (0: at the start of the motion, 1: ending at the stop).

T is the longer of the two moves, rounded up to a whole sample (``[motion] duration``: fixed, the
sliders then wait at rest at the start for the difference, the wrists' start anywhere in the
slack as ``wrist_timing`` says; ``"free"``, T at least ``min``). A
profile too short for its distance at the given speed becomes a triangle with the highest speed
it reaches. So every motion of the family meets the position, speed and acceleration limits by
construction, on every sample (the samples of a piecewise-quadratic move have finite-difference
speeds and accelerations that average the continuous ones); the only way out of the family is a
T beyond the problem's fixed duration or ``max``: :class:`InfeasibleMotionError`, found before any
physics runs.

The search works on the unit cube: :meth:`MotionFamily.from_unit` maps ``u in [0, 1]^n`` to the
parameters within :attr:`MotionFamily.lower`, :attr:`MotionFamily.upper`.

**With a return** (``[search] family = "pull-swing-return"``, :data:`FAMILIES`): a second wrist
knot. After the first wrist move and a pause of ``wrist_return_delay_s``, the wrists move rest
to rest on to ``wrist_return_rad`` (at ``wrist_speed``, both ramps at ``wrist_return_accel``
times the limit), for example part of the way back before the stop. The wrist's time is then
the first move, the pause and the second, placed in the slack by ``wrist_timing`` as before,
and T is the longer of the slider's and this (so the wrists, as the sliders, end by the stop;
a longer wrist time makes the sliders wait at the start). With ``wrist_return_rad`` =
``wrist_end_rad`` and no pause the motion is the pull-and-swing one exactly (a move of no
distance takes no time): the family contains the other, and a start motion of the other
(:func:`~foldopt.foldsearch.start.start_of`) starts it so. (The pause counts with a return of
no distance too, so that T is continuous in the parameters.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import FoldoptError, ProblemError
from ..problem.schema import FAMILY_NAMES
from ..robot import Limits
from ..trajectory import Trajectory

__all__ = [
    "FAMILIES",
    "PARAMETERS",
    "RETURN_PARAMETERS",
    "InfeasibleMotionError",
    "MotionFamily",
    "Move",
    "family_of",
]

#: The family's parameters, in order (positions in m and rad; the rest are ratios of a limit,
#: or the wrist's timing in [0, 1]).
PARAMETERS: tuple[str, ...] = (
    "slider_end_m",
    "slider_speed",
    "slider_accel",
    "slider_decel",
    "wrist_end_rad",
    "wrist_speed",
    "wrist_accel",
    "wrist_timing",
)

#: The second wrist knot's parameters (module docstring), after :data:`PARAMETERS`.
RETURN_PARAMETERS: tuple[str, ...] = (
    "wrist_return_rad",
    "wrist_return_accel",
    "wrist_return_delay_s",
)
#: The families (``[search] family``) and their parameters, in order.
FAMILIES: dict[str, tuple[str, ...]] = dict(
    zip(FAMILY_NAMES, (PARAMETERS, PARAMETERS + RETURN_PARAMETERS), strict=True)
)
#: Longest pause (s) between the wrist's two moves.
MAX_RETURN_DELAY_S = 0.2

#: Smallest ratio of a limit a move may use: slower moves are not what a dynamic fold is made of,
#: and a ratio near 0 would make a move's time unbounded.
MIN_RATIO = 0.05


class InfeasibleMotionError(FoldoptError):
    """Parameters whose motion does not fit the problem's duration.

    Attributes:
        duration_s: The T the motion needs (s).
        longest_s: The longest T allowed (s).
    """

    def __init__(self, message: str, duration_s: float, longest_s: float) -> None:
        super().__init__(message)
        self.duration_s, self.longest_s = duration_s, longest_s

    @property
    def excess(self) -> float:
        """How far beyond the allowed T, relative to it (> 0)."""
        return (self.duration_s - self.longest_s) / self.longest_s


@dataclass(frozen=True)
class Move:
    """A rest-to-rest move of one joint: trapezoidal speed, constant-acceleration ramps.

    Attributes:
        distance: Signed displacement (m or rad).
        speed: Cruise speed (> 0, m/s or rad/s); lowered to the peak a triangle reaches when the
            distance is too short to cruise.
        accel: Acceleration of the first ramp (> 0).
        decel: Deceleration of the last ramp (> 0).
    """

    distance: float
    speed: float
    accel: float
    decel: float

    @property
    def peak_speed(self) -> float:
        """Highest speed reached (the cruise speed, or a triangle's peak)."""
        d = abs(self.distance)
        triangle = math.sqrt(2.0 * d / (1.0 / self.accel + 1.0 / self.decel))
        return min(self.speed, triangle)

    @property
    def ramps_s(self) -> tuple[float, float, float]:
        """Times (s) of the acceleration, cruise and braking phases."""
        v = self.peak_speed
        if v == 0.0:
            return 0.0, 0.0, 0.0
        t_a, t_d = v / self.accel, v / self.decel
        cruise = abs(self.distance) / v - 0.5 * (t_a + t_d)
        return t_a, max(cruise, 0.0), t_d

    @property
    def duration_s(self) -> float:
        """Time (s) from rest to rest."""
        return float(sum(self.ramps_s))

    def displacement(self, t: np.ndarray) -> np.ndarray:
        """Displacement from the start at times ``t`` (s) after the move's start (0 before, the
        whole distance after)."""
        t = np.clip(np.asarray(t, float), 0.0, self.duration_s)
        t_a, t_c, _ = self.ramps_s
        v = self.peak_speed
        up = 0.5 * self.accel * np.minimum(t, t_a) ** 2
        cruise = v * np.clip(t - t_a, 0.0, t_c)
        tb = np.clip(t - t_a - t_c, 0.0, None)
        brake = v * tb - 0.5 * self.decel * tb**2
        s = up + cruise + brake
        s = np.where(t >= self.duration_s, abs(self.distance), s)
        return math.copysign(1.0, self.distance) * s


@dataclass(frozen=True)
class MotionFamily:
    """Pull-and-swing motions of a problem's robot (module docstring).

    Attributes:
        start: Joint values at t = 0, (4,) in :data:`~foldopt.robot.JOINT_NAMES` order, both
            hands alike.
        limits: The robot's limits.
        sample_rate_hz: Sample rate of the emitted trajectories (Hz).
        duration_s: A fixed T (s), or None for a free one within ``[min_s, max_s]``.
        min_s, max_s: Bounds of a free T (s).
        lower, upper: Bounds of the parameters, in :attr:`parameters` order.
        parameters: The parameters' names (:data:`FAMILIES`): :data:`PARAMETERS`, or those and
            :data:`RETURN_PARAMETERS`.
    """

    start: np.ndarray
    limits: Limits
    sample_rate_hz: float
    duration_s: float | None
    min_s: float | None
    max_s: float | None
    lower: np.ndarray
    upper: np.ndarray
    parameters: tuple[str, ...] = PARAMETERS

    @property
    def dimension(self) -> int:
        """Number of parameters."""
        return len(self.parameters)

    @property
    def has_return(self) -> bool:
        """Whether the wrists have a second knot (:data:`RETURN_PARAMETERS`)."""
        return self.parameters[len(PARAMETERS) :] == RETURN_PARAMETERS

    @property
    def longest_s(self) -> float:
        """The longest T (s) a motion may take."""
        longest = self.duration_s if self.duration_s is not None else self.max_s
        assert longest is not None  # a free T has its bounds
        return float(longest)

    @property
    def shortest_s(self) -> float:
        """The shortest T (s) a motion may take."""
        shortest = self.duration_s if self.duration_s is not None else self.min_s
        assert shortest is not None  # a free T has its bounds
        return float(shortest)

    def from_unit(self, u) -> np.ndarray:
        """Parameters for a point of the unit cube (clipped into it)."""
        u = np.clip(np.asarray(u, float), 0.0, 1.0)
        return self.lower + u * (self.upper - self.lower)

    def to_unit(self, params) -> np.ndarray:
        """The unit-cube point of parameters (clipped into the bounds)."""
        p = np.clip(np.asarray(params, float), self.lower, self.upper)
        span = np.where(self.upper > self.lower, self.upper - self.lower, 1.0)
        return (p - self.lower) / span

    def moves(self, params) -> tuple[Move, Move]:
        """The slider's and the wrist's (first) moves (both hands alike)."""
        p = self.check(params)
        lim = self.limits
        slider = Move(
            p[0] - self.start[0],
            p[1] * lim.velocity[0],
            p[2] * lim.acceleration[0],
            p[3] * lim.acceleration[0],
        )
        wrist = Move(
            p[4] - self.start[1],
            p[5] * lim.velocity[1],
            p[6] * lim.acceleration[1],
            p[6] * lim.acceleration[1],
        )
        return slider, wrist

    def wrist_return(self, params) -> tuple[float, Move]:
        """The pause (s) after the wrist's first move and its second move (a move of no
        distance without the return)."""
        p = self.check(params)
        if not self.has_return:
            return 0.0, Move(0.0, 1.0, 1.0, 1.0)
        accel = p[9] * self.limits.acceleration[1]
        second = Move(p[8] - p[4], p[5] * self.limits.velocity[1], accel, accel)
        return float(p[10]), second

    def wrist_time_s(self, params) -> float:
        """The wrist's time (s) from the start of its first move to the end of its last."""
        _, wrist = self.moves(params)
        delay, second = self.wrist_return(params)
        return wrist.duration_s + delay + second.duration_s

    def check(self, params) -> np.ndarray:
        """``params`` as an array of :attr:`dimension` numbers, within the bounds.

        Raises:
            ProblemError: Wrong length, NaN, or a value outside the bounds.
        """
        p = np.asarray(params, float)
        if p.shape != (self.dimension,) or not np.isfinite(p).all():
            raise ProblemError(
                f"motion family: need {self.dimension} finite parameters "
                f"({', '.join(self.parameters)}), got {np.asarray(params).tolist()}"
            )
        tol = 1e-9 * np.maximum(1.0, np.abs(self.upper - self.lower))
        bad = np.nonzero((p < self.lower - tol) | (p > self.upper + tol))[0]
        if bad.size:
            k = int(bad[0])
            raise ProblemError(
                f"motion family: {self.parameters[k]} = {p[k]:.6g} is outside "
                f"[{self.lower[k]:.6g}, {self.upper[k]:.6g}]"
            )
        return np.clip(p, self.lower, self.upper)

    def duration_of(self, params) -> float:
        """The motion's T (s): the longer move, at least a free T's ``min``, on a whole sample.

        Raises:
            InfeasibleMotionError: T beyond the fixed duration or ``max``.
        """
        slider, _ = self.moves(params)
        dt = 1.0 / self.sample_rate_hz
        need = max(slider.duration_s, self.wrist_time_s(params), dt)
        T = math.ceil(max(need, self.shortest_s) / dt - 1e-9) * dt
        if self.longest_s + 1e-9 < T:
            raise InfeasibleMotionError(
                f"motion family: the motion needs T = {need:.4f} s, more than "
                f"{self.longest_s:.4f} s",
                need,
                self.longest_s,
            )
        return float(T)

    def trajectory(self, params) -> Trajectory:
        """The sampled trajectory of ``params``, both hands alike, within every limit.

        Raises:
            ProblemError: Malformed parameters.
            InfeasibleMotionError: The motion does not fit the duration.
        """
        slider, wrist = self.moves(params)
        delay, second = self.wrist_return(params)
        T = self.duration_of(params)
        n = int(round(T * self.sample_rate_hz))
        t = np.arange(n + 1) / self.sample_rate_hz
        s = self.start[0] + slider.displacement(t - (T - slider.duration_s))
        w_start = float(self.check(params)[7]) * max(T - self.wrist_time_s(params), 0.0)
        w = self.start[1] + wrist.displacement(t - w_start)
        w = w + second.displacement(t - w_start - wrist.duration_s - delay)
        q = np.column_stack([s, w, s, w])
        return Trajectory(t, np.clip(q, self.limits.lower, self.limits.upper))

    def named(self, params) -> dict[str, float | None]:
        """The parameters by name (as ``fold.json`` writes them)."""
        p = np.asarray(params, float).ravel()
        return {name: float(v) for name, v in zip(self.parameters, p, strict=True)}

    def describe(self, params) -> dict:
        """The parameters by name, with T (s) when the motion fits (else None)."""
        p = self.check(params)
        out: dict[str, float | None] = self.named(p)
        try:
            out["duration_s"] = self.duration_of(p)
        except InfeasibleMotionError:
            out["duration_s"] = None
        return out


def family_of(problem, lower: dict | None = None, upper: dict | None = None) -> MotionFamily:
    """The motion family of a problem: its robot's limits, ``[start] grasp``, ``[motion]``,
    ``[search] family``.

    The sliders may end anywhere within their range, the wrists anywhere within theirs; ratios
    lie in ``[MIN_RATIO, 1]``, the timing in [0, 1], the return's pause in
    ``[0, MAX_RETURN_DELAY_S]``. ``lower`` / ``upper`` narrow a bound by parameter name.

    Raises:
        ProblemError: No ``[start] grasp`` (a fold problem has no target to start from), a
            bound that is not a parameter or is outside the default range.
    """
    from ..planners.common import check_start

    if problem.start_grasp is None:
        raise ProblemError(
            f"{problem.source}: a fold search needs [start] grasp, the hands' start point"
        )
    start = check_start(problem, np.array(problem.start_grasp, float))
    lim = problem.robot.limits
    lo = np.array([lim.lower[0], MIN_RATIO, MIN_RATIO, MIN_RATIO, lim.lower[1]] + [MIN_RATIO] * 2)
    hi = np.array([lim.upper[0], 1.0, 1.0, 1.0, lim.upper[1], 1.0, 1.0])
    lo, hi = np.r_[lo, 0.0], np.r_[hi, 1.0]
    names = FAMILIES[problem.search.family]
    if names != PARAMETERS:
        lo = np.r_[lo, lim.lower[1], MIN_RATIO, 0.0]
        hi = np.r_[hi, lim.upper[1], 1.0, MAX_RETURN_DELAY_S]
    for given, bound, which in ((lower, lo, "lower"), (upper, hi, "upper")):
        for name, value in (given or {}).items():
            if name not in names:
                raise ProblemError(f"{problem.source}: {which} bound of unknown parameter {name!r}")
            k = names.index(name)
            default_lo, default_hi = lo[k], hi[k]
            if not (default_lo <= value <= default_hi):
                raise ProblemError(
                    f"{problem.source}: {which} bound {name} = {value} is outside "
                    f"[{default_lo}, {default_hi}]"
                )
            bound[k] = float(value)
    if np.any(lo >= hi):
        k = int(np.nonzero(lo >= hi)[0][0])
        raise ProblemError(f"{problem.source}: bounds of {names[k]} leave nothing to search")
    m = problem.motion
    return MotionFamily(
        start=start,
        limits=lim,
        sample_rate_hz=m.sample_rate_hz,
        duration_s=m.duration_s,
        min_s=m.min_s,
        max_s=m.max_s,
        lower=lo,
        upper=hi,
        parameters=names,
    )
