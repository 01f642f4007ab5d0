"""Time-parameterisation with toppra, and sampling at the robot's control rate.

The cloth model depends on timing (its delays are in seconds), so retiming must not change
the timing the optimiser designed, only certify and sample it. foldopt's rule: the path's
parameter ``s`` is the planner's own clock, and toppra gets, besides the joints' speed and
acceleration limits, one more constraint, ``ds/dt <= 1``, as the speed limit of a virtual
coordinate that equals ``s``. The time-optimal parameterisation under that cap is ``s = t``
wherever the planned trajectory meets the limits, and slower where it does not; the planner
then re-solves with tightened limits until the retimed duration equals the planned one
(:func:`foldopt.planners.optimize.plan_optimize`). toppra's ``ParametrizeConstAccel`` output is
used: constant path acceleration between grid points, so with ``ds/dt = 1`` it reproduces the
path exactly (its default spline parametrizer can overshoot the acceleration limit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .errors import SolverError


@dataclass(frozen=True)
class PiecewiseQuadraticPath:
    """A joint path with piecewise-constant second derivative, toppra's geometric-path API.

    ``q(s) = Q_k + V_k (s - s_k) + A_k (s - s_k)^2 / 2`` on ``[s_k, s_{k+1}]``; with
    ``virtual`` an extra last coordinate equal to ``s``.

    Attributes:
        knots: s_k, (K,).
        Q: Positions at the knots, (K, J).
        V: First derivatives at the knots, (K, J).
        A: Second derivatives on each interval, (K - 1, J).
        virtual: Append the coordinate ``s`` itself.
    """

    knots: np.ndarray
    Q: np.ndarray
    V: np.ndarray
    A: np.ndarray
    virtual: bool = False

    @property
    def dof(self) -> int:
        return self.Q.shape[1] + int(self.virtual)

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([self.knots[0], self.knots[-1]])

    @property
    def waypoints(self):
        return None

    def __call__(self, s, order: int = 0) -> np.ndarray:
        scalar = np.isscalar(s)
        s = np.atleast_1d(np.asarray(s, float))
        k = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, len(self.knots) - 2)
        tau = (s - self.knots[k])[:, None]
        if order == 0:
            out = self.Q[k] + self.V[k] * tau + 0.5 * self.A[k] * tau**2
            extra = s[:, None]
        elif order == 1:
            out = self.V[k] + self.A[k] * tau
            extra = np.ones((len(s), 1))
        elif order == 2:
            out = np.broadcast_to(self.A[k], (len(s), self.Q.shape[1])).copy()
            extra = np.zeros((len(s), 1))
        else:
            raise ValueError(f"order {order} not supported")
        if self.virtual:
            out = np.hstack([out, extra])
        return out[0] if scalar else out

    def eval(self, s):
        return self(s, 0)

    def evald(self, s):
        return self(s, 1)

    def evaldd(self, s):
        return self(s, 2)


@dataclass(frozen=True)
class Retimed:
    """A retimed, sampled trajectory.

    Attributes:
        t: Sample times (s), uniform at the control rate, from 0 to ``duration_s``.
        q: Joint values at the samples, (K, J).
        duration_s: Duration of the retimed trajectory (s), before rounding to the grid.
        min_path_speed: Smallest ``ds/dt`` (1 = the planned clock kept everywhere).
        time_s: Wall time of toppra plus sampling (s).
    """

    t: np.ndarray
    q: np.ndarray
    duration_s: float
    min_path_speed: float
    time_s: float


def _toppra():
    """toppra, imported on first use (it imports pyplot at module level: Agg first)."""
    import matplotlib

    matplotlib.use("Agg")
    import toppra

    toppra.setup_logging("CRITICAL")
    return toppra


def retime(
    path: PiecewiseQuadraticPath, velocity: np.ndarray, acceleration: np.ndarray, rate_hz: float
) -> Retimed:
    """toppra under the joint limits and ``ds/dt <= 1``, sampled at ``rate_hz``.

    Args:
        path: The planned path, parameterised by the planner's time (s).
        velocity: Speed limit per joint, (J,).
        acceleration: Acceleration limit per joint, (J,).
        rate_hz: Control rate of the output samples (Hz).

    Raises:
        SolverError: toppra finds no feasible parameterisation.
    """
    _toppra()  # the first import (toppra pulls in pyplot) is not part of the retiming time
    t0 = time.perf_counter()
    vpath = PiecewiseQuadraticPath(path.knots, path.Q, path.V, path.A, virtual=True)
    sd_start = 1.0 if np.allclose(path.V[0], 0) else 0.0
    sd_end = 1.0 if np.allclose(path.V[-1], 0) else 0.0
    grid = np.unique(np.r_[path.knots, 0.5 * (path.knots[1:] + path.knots[:-1])])
    return _run(vpath, grid, velocity, acceleration, rate_hz, sd_start, sd_end, t0)


def retime_samples(
    t: np.ndarray,
    q: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    rate_hz: float,
    grid_points: int = 201,
) -> Retimed:
    """toppra on a sampled path (a cubic spline through ``q`` over ``t``), clock-capped.

    For trajectories that were not planned within the limits (the paper method's constant
    speed from rest): the result is as close to the original timing as the limits allow,
    starting and ending at rest.
    """
    toppra = _toppra()
    t0 = time.perf_counter()
    path = toppra.SplineInterpolator(t, np.column_stack([q, t]))
    grid = np.linspace(t[0], t[-1], grid_points)
    # the spline's speed and curvature vary between grid points, where toppra does not look:
    # keep 1 % of the speed and 2 % of the acceleration limit in hand
    v = 0.99 * np.asarray(velocity, float)
    a = 0.98 * np.asarray(acceleration, float)
    return _run(path, grid, v, a, rate_hz, 0.0, 0.0, t0)


def _run(vpath, grid, velocity, acceleration, rate_hz, sd_start, sd_end, t0) -> Retimed:
    """toppra with the joint limits plus ``ds/dt <= 1`` on the path's last (virtual) coordinate."""
    _toppra()
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    v = np.r_[np.asarray(velocity, float), 1.0]
    a = np.r_[np.asarray(acceleration, float), 1e9]
    instance = algo.TOPPRA(
        [
            constraint.JointVelocityConstraint(np.column_stack([-v, v])),
            constraint.JointAccelerationConstraint(np.column_stack([-a, a])),
        ],
        vpath,
        gridpoints=grid,
        parametrizer="ParametrizeConstAccel",
    )
    traj = instance.compute_trajectory(sd_start, sd_end)
    if traj is None:
        traj = instance.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise SolverError("toppra: no feasible time-parameterisation under the joint limits")
    duration = float(traj.duration)
    n = int(round(duration * rate_hz))
    t = np.arange(n + 1) / rate_hz
    ts = np.minimum(t * (duration / t[-1]), duration) if n > 0 else t
    out = traj(ts)[:, :-1]
    sd = np.asarray(instance.problem_data.sd_vec)
    return Retimed(
        t=t,
        q=out,
        duration_s=duration,
        min_path_speed=float(sd.min()),
        time_s=time.perf_counter() - t0,
    )
