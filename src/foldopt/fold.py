"""The fold phase (paper Section IV-F): the cloth after the hands stop, and the grasp timing.

From the stop ``t = T`` the hands hold still at ``r_k(T)`` and every free joint continues in
parabolic motion from its velocity at the stop ("folding can be simulated by calculating the
parabolic motion of each joint ... the velocity of each joint at the moment that the robot stops
is considered as the initial condition"), while the links hold the cloth together. The grasp
timing is read off this phase: when the free edge (row m) comes closest to the grasp points, and
whether it comes within the capture radius.

The rule, per time step ``dt`` (paper indices: row 1 is the grasped edge, row m the free edge):

1. Held: the hands **and the grasped edge** (row 1) stay where they were at the stop. In the
   model's link graph (Eq. 4-6) the grasped edge hangs from each hand towards the centre and
   nothing else, so a ballistic edge would fall away from the centre; a real edge of length
   ``(n-1) l`` between hands ``(n-1) l`` apart is taut and stays with the hands. Holding it
   keeps a cloth at rest, at rest. (Its velocity at the stop is ignored.)
2. Free flight of rows 2..m, Stoermer-Verlet:

   .. math:: x^*_{k+1} = 2 x_k - x_{k-1} + g\\,dt^2, \\qquad
       x_{-1} = x_0 - v_0\\,dt + \\tfrac12 g\\,dt^2,

   which is ``x_0 + v_0 t + g t^2 / 2`` exactly (to round-off) for a joint no link acts on.
   (Predicting ``x + v dt + g dt^2 / 2`` with ``v = (x_new - x_old) / dt``, the step's mean
   velocity, would halve gravity from the second step on.)
3. Links are inextensible strings: a link may go slack, never longer than its limit
   ``L = max(l, its length at the stop)``. (The model keeps the hand columns at exactly ``l`` but
   leaves blended interior links longer: up to 1.56 l on a paper-like stop; a limit of ``l``
   there would snap them shut in the first step.) The prediction is projected, joints of equal
   mass, held joints immovable:

   a. lateral links (along the rows, including the pair across the centre, which the model does
      not link): two Gauss-Seidel sweeps of pairwise projections, each link kept from growing in
      the step beyond ``max(L, its length at the step's start)``. So lateral links are held only
      approximately: over a 0.5 s fold of a paper-like 20 x 20 stop at 1 ms, the worst ends 11 mm
      over its limit, the mean 0.6 mm (4 mm and 0.2 mm at 0.25 ms);
   b. longitudinal links (the columns; the hand columns are the side-view profile of Section
      IV-E): the exact projection, to ``LINK_TOL_M``, by Newton steps on the taut links
      (``J W J^T lambda = C``, W the inverse masses; tridiagonal per column) with an active set:
      a taut link that would have to push is released.

   A joint none of whose links is taut is left exactly at its prediction.

Why not the model's own correction (Eq. 4-6, follow-the-leader from the hands) as the projection:
it moves each joint onto its predecessor's sphere and never moves the predecessor, so every joint
is driven like a pendulum from a support of infinite mass, and energy pours down the chain.
Measured: a 20-joint hanging chain released at 60 degrees goes from -18.6 to 4.1e4 J/kg within
2 s, and on a paper-like 20 x 20 stop joints pass 20 m/s after 26 ms and reach 150 m/s. A
mass-weighted projection acts on both ends of a link (momentum is kept link by link), and one
exact projection onto a convex set containing ``x_k`` (slack-or-taut strings form one) cannot add
energy: with ``y = 2 x_k - x_{k-1} + g dt^2``, ``<y - x_{k+1}, x_k - x_{k+1}> <= 0`` gives that
``sum(|x_{k+1} - x_k|^2 / (2 dt^2) + g z_{k+1})`` never grows. Here the sweeps and the column
projection are a sequence of such projections, each onto a set containing ``x_k``; measured, the
energy of the free joints never grows beyond round-off. It loses what a string loses when it goes
taut, plus the position-based step's own damping of a swinging link, of order ``(v dt / l)^2``
of its kinetic energy per step: a 2 cm pendulum swinging from 60 degrees loses 29 % of its swing
energy in 0.5 s at 1 ms, 16 % at 0.5 ms, 8 % at 0.25 ms.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import solveh_banded

from .errors import FoldoptWarning, PhysicsError, TrajectoryError

if TYPE_CHECKING:
    from .cloth import ClothModel

LINK_TOL_M = 1e-12  # a taut column link is within this of its limit after the projection
LATERAL_SWEEPS = 2  # Gauss-Seidel sweeps over the lateral links per step
_NEWTON_STEPS = 10  # per active set
_ACTIVE_ROUNDS = 20  # active-set changes allowed per time step


#: Bounds of the default fold step (s): a 100 Hz trajectory still folds at 1 ms, and a stray
#: tiny sample step cannot make the fold phase take millions of steps.
MIN_STEP_S = 1e-4
MAX_STEP_S = 1e-3


@dataclass(frozen=True)
class FoldResult:
    """The cloth over the fold phase and the grasp timing read off it.

    Attributes:
        t: Absolute times (s), shape (F,), from the stop T to T + horizon; ``t[0]`` is the stop.
        cloth: Joint positions (m), shape (F, rows, cols, 3); ``cloth[0]`` is the stop state.
        hands: Grasp points (m), shape (F, 2, 3), constant.
        distance_m: Distance (m) of the free edge from the grasp points at each sample, shape
            (F,): the minimum over the row-m joints of the distance to the nearer hand.
        grasp_time_s: Absolute time (s) at which the free edge comes closest to the grasp points
            (refined between samples by a parabola through the squared distance).
        min_distance_m: That smallest distance (m).
        captured: ``min_distance_m <= capture_radius_m``.
        capture_time_s: First time (s) the free edge is within the capture radius, None if never.
        capture_radius_m: The capture radius (m).
    """

    t: np.ndarray
    cloth: np.ndarray
    hands: np.ndarray
    distance_m: np.ndarray
    grasp_time_s: float
    min_distance_m: float
    captured: bool
    capture_time_s: float | None
    capture_radius_m: float

    @property
    def stop_time_s(self) -> float:
        """T (s), the first sample."""
        return float(self.t[0])

    @property
    def horizon_s(self) -> float:
        """Length of the fold phase (s)."""
        return float(self.t[-1] - self.t[0])

    def as_dict(self) -> dict:
        """The grasp timing as plain JSON-ready values (times absolute, s; lengths m)."""
        return {
            "grasp_time_s": float(self.grasp_time_s),
            "min_distance_m": float(self.min_distance_m),
            "captured": bool(self.captured),
            "capture_time_s": None if self.capture_time_s is None else float(self.capture_time_s),
            "capture_radius_m": float(self.capture_radius_m),
            "horizon_s": self.horizon_s,
        }


# ---------------------------------------------------------------------- velocity at the stop
def stop_velocities(
    model: ClothModel,
    hand_t: np.ndarray,
    hand_r: np.ndarray,
    stop_time_s: float,
    h: float = 1e-5,
) -> np.ndarray:
    """Velocity (m/s) of every joint at the stop, from the model itself, shape (rows, cols, 3).

    The left derivative of the model's cloth (Eq. 2-6) at T, by the second-order one-sided
    difference

    .. math:: \\dot c(T^-) \\approx \\frac{3 c(T) - 4 c(T - h) + c(T - 2h)}{2h}.

    One-sided because the model's hands stop at T (their velocity jumps there); second order and
    ``h = 1e-5 s`` because the model's velocity varies fast near the stop: on a paper-like motion
    the first-order difference with h = 1 ms is off by up to 3.5 m/s (10 mm/s on the hand
    columns), this one by 7e-4 m/s. The hand path is interpolated linearly between samples, so a
    joint whose delayed time ``T - d_ij`` lies within 2h after a sample sees a blend of two
    segment slopes.

    Args:
        model: The cloth model.
        hand_t: Sample times of the hand trajectory (s), shape (S,), increasing.
        hand_r: Hand positions (m), shape (S, 2, 3).
        stop_time_s: T (s).
        h: Difference step (s), > 0.

    Raises:
        TrajectoryError: Malformed or non-finite input, or ``h <= 0``.
    """
    hand_t = np.asarray(hand_t, float)
    hand_r = np.asarray(hand_r, float)
    if hand_t.ndim != 1 or hand_t.size < 1 or hand_r.shape != (hand_t.size, 2, 3):
        raise TrajectoryError(
            f"stop velocities: need hand_t (S,) and hand_r (S, 2, 3), got {hand_t.shape} "
            f"and {hand_r.shape}"
        )
    if not (np.isfinite(hand_t).all() and np.isfinite(hand_r).all()):
        raise TrajectoryError("stop velocities: hand trajectory has NaN or inf")
    if hand_t.size > 1 and np.any(np.diff(hand_t) <= 0):
        raise TrajectoryError("stop velocities: hand_t is not increasing")
    if not (math.isfinite(h) and h > 0):
        raise TrajectoryError(f"stop velocities: difference step h must be > 0, got {h}")
    if not math.isfinite(stop_time_s):
        raise TrajectoryError(f"stop velocities: stop time is not finite: {stop_time_s}")
    c = model.evaluate(
        np.array([stop_time_s - 2 * h, stop_time_s - h, stop_time_s]), hand_t, hand_r
    )
    return (3 * c[2] - 4 * c[1] + c[0]) / (2 * h)


# ---------------------------------------------------------------------- the fold phase
def fold_phase(
    model: ClothModel,
    stop_cloth: np.ndarray,
    stop_velocity: np.ndarray,
    hands: np.ndarray,
    horizon_s: float = 0.5,
    capture_radius_m: float = 0.03,
    dt_s: float = 0.001,
    stop_time_s: float = 0.0,
) -> FoldResult:
    """Simulate the fold phase from the stop state (Section IV-F; rule in the module docstring).

    Args:
        model: The cloth model (grid, link length l, gravity g along -z).
        stop_cloth: Joint positions at the stop (m), shape (rows, cols, 3).
        stop_velocity: Joint velocities at the stop (m/s), same shape (see
            :func:`stop_velocities`); row 1 (the grasped edge, held) is ignored.
        hands: Grasp points at the stop (m), shape (2, 3): joints (1, 1) and (1, n).
        horizon_s: Length of the fold phase (s), >= 0.
        capture_radius_m: Capture radius (m), > 0.
        dt_s: Largest time step (s), > 0; the step used is ``horizon / ceil(horizon / dt)``, so
            that the last sample is T + horizon.
        stop_time_s: T (s), the absolute time of the first sample.

    Returns:
        A :class:`FoldResult`.

    Raises:
        TrajectoryError: Malformed or non-finite input, hands off the cloth's grasped corners,
            negative horizon, or non-positive step or radius.
        PhysicsError: The simulation produced non-finite positions.
    """
    m, n = model.rows, model.cols
    x0 = _checked(stop_cloth, (m, n, 3), "stop cloth")
    v0 = _checked(stop_velocity, (m, n, 3), "stop velocity")
    hands = _checked(hands, (2, 3), "hands")
    for name, value, ok in (
        ("horizon", horizon_s, horizon_s >= 0),
        ("time step", dt_s, dt_s > 0),
        ("capture radius", capture_radius_m, capture_radius_m > 0),
        ("stop time", stop_time_s, True),
    ):
        if not (math.isfinite(value) and ok):
            raise TrajectoryError(f"fold phase: bad {name}: {value}")
    corner_err = float(np.abs(x0[0, [0, n - 1]] - hands).max())
    if corner_err > 1e-9:
        raise TrajectoryError(
            f"fold phase: hands are {corner_err * 1000:.3g} mm off the cloth's grasped corners"
        )

    steps = math.ceil(horizon_s / dt_s - 1e-9) if horizon_s > 0 else 0
    dt = horizon_s / steps if steps else dt_s
    cloth = np.empty((steps + 1, m, n, 3))
    cloth[0] = x0
    if steps:
        _integrate(model, x0, v0, dt, cloth)
    t = stop_time_s + dt * np.arange(steps + 1)
    if steps:
        t[-1] = stop_time_s + horizon_s
    return grasp_timing(t, cloth, np.repeat(hands[None], steps + 1, axis=0), capture_radius_m)


def fold_after(
    model: ClothModel,
    t: np.ndarray,
    hands: np.ndarray,
    stop_cloth: np.ndarray,
    horizon_s: float = 0.5,
    capture_radius_m: float = 0.03,
    dt_s: float | None = None,
) -> FoldResult:
    """The fold phase after a motion of the model: from its stop, with the model's velocities.

    Args:
        model: The cloth model of the motion (``problem.cloth``).
        t: The motion's sample times (s), shape (K,), from 0 to the stop T = ``t[-1]``.
        hands: Grasp points at those times (m), shape (K, 2, 3).
        stop_cloth: The model's cloth at the stop (m), shape (rows, cols, 3).
        horizon_s: Length of the fold phase (s) (``[fold] horizon``).
        capture_radius_m: Capture radius (m) (``[fold] capture_radius``).
        dt_s: Time step (s); default: the motion's median sample step, within
            [``MIN_STEP_S``, ``MAX_STEP_S``] = [0.1, 1] ms (the fold's accuracy depends on it).

    Raises:
        TrajectoryError: As :func:`fold_phase` and :func:`stop_velocities`.
    """
    t = np.asarray(t, float)
    hands = np.asarray(hands, float)
    if t.ndim != 1 or t.size < 1:
        raise TrajectoryError(f"fold phase: need sample times of shape (K,), got {t.shape}")
    if dt_s is None:
        if t.size < 2:
            raise TrajectoryError("fold phase: the motion has one sample; give dt_s")
        dt_s = float(np.clip(np.median(np.diff(t)), MIN_STEP_S, MAX_STEP_S))
    stop = float(t[-1])
    velocity = stop_velocities(model, t, hands, stop)
    return fold_phase(
        model,
        stop_cloth,
        velocity,
        hands[-1],
        horizon_s=horizon_s,
        capture_radius_m=capture_radius_m,
        dt_s=dt_s,
        stop_time_s=stop,
    )


# ---------------------------------------------------------------------- internals
def _checked(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(a, float)
    if a.shape != shape:
        raise TrajectoryError(f"fold phase: {name} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise TrajectoryError(f"fold phase: {name} has NaN or inf")
    return a


def _integrate(
    model: ClothModel, x0: np.ndarray, v0: np.ndarray, dt: float, out: np.ndarray
) -> None:
    """Fill ``out[1:]`` (F, m, n, 3) with the fold phase from ``x0``, ``v0`` (module rule)."""
    g_step = np.array([0.0, 0.0, -model.gravity]) * dt * dt  # g dt^2 (m)
    lateral = np.maximum(model.link_m, np.linalg.norm(np.diff(x0[1:], axis=1), axis=-1))
    columns = _Columns(np.maximum(model.link_m, np.linalg.norm(np.diff(x0, axis=0), axis=-1)))
    x = x0.copy()
    step = v0 * dt - 0.5 * g_step  # x_0 - x_{-1}
    step[0] = 0.0
    for k in range(1, out.shape[0]):
        pred = x + step
        pred[1:] += g_step
        # in this step a lateral link is only kept from growing beyond max(limit, its length
        # now): the set projected onto contains x_k, so an old excess gives no velocity kick
        now = np.linalg.norm(np.diff(x[1:], axis=1), axis=-1)
        _lateral_sweeps(pred, np.maximum(lateral, now), LATERAL_SWEEPS)
        new = columns.project(pred)
        if not np.isfinite(new).all():
            raise PhysicsError(f"fold phase diverged at step {k} (t = T + {k * dt:.4f} s)")
        step = new - x
        out[k] = x = new
    if columns.unsettled:
        warnings.warn(
            f"fold phase: the taut/slack links did not settle in {columns.unsettled} step(s); "
            "there the taut links acted as rods",
            FoldoptWarning,
            stacklevel=3,
        )


def _lateral_sweeps(y: np.ndarray, limit_m: np.ndarray, sweeps: int) -> None:
    """Gauss-Seidel projections of the lateral links of rows 2..m, in place, equal masses.

    A link longer than its limit is shortened to it, both ends moving by half the excess along
    the link; odd and even links in turn, so each half-sweep is one vectorised step.
    """
    for _ in range(sweeps):
        for parity in (0, 1):
            left = y[1:, parity:-1:2]
            right = y[1:, parity + 1 :: 2]
            d = right - left
            length = np.sqrt(np.einsum("...c,...c->...", d, d))
            excess = np.maximum(length - limit_m[:, parity::2], 0.0)
            shift = (0.5 * excess / np.where(length > 0, length, 1.0))[..., None] * d
            left += shift
            right -= shift


class _Columns:
    """Exact projection of every column onto ``|c_{i+1,j} - c_{i,j}| <= L_ij``, row 1 held.

    Link i of a column joins rows i and i+1 (0-based), unit ``u_i`` from i to i+1, stretch
    ``C_i = |c_{i+1} - c_i| - L_i``. On the active (taut) links Newton's step solves
    ``J W J^T lambda = C`` (W: inverse masses, 0 for the held row, 1 otherwise), a tridiagonal
    system per column: diagonal 1 for the first link and 2 for the others, ``-u_i . u_{i+1}``
    between neighbours, and moves joint i+1 by ``-lambda_i u_i + lambda_{i+1} u_{i+1}``. The
    columns are solved together as one banded system.
    """

    def __init__(self, limit_m: np.ndarray):
        self.limit = limit_m  # (m-1, n)
        self.diag = np.full(limit_m.shape, 2.0)
        self.diag[0] = 1.0
        self.unsettled = 0

    def _stretch(self, y):
        d = y[1:] - y[:-1]
        length = np.sqrt(np.einsum("...c,...c->...", d, d))
        return d, length, length - self.limit

    def _solve(self, unit, active, stretch):
        links, n = self.limit.shape
        band = np.zeros((2, links * n))
        band[0] = np.where(active, self.diag, 1.0).T.ravel()
        couple = np.zeros(self.limit.shape)
        couple[:-1] = -np.einsum("...c,...c->...", unit[:-1], unit[1:]) * (active[:-1] & active[1:])
        band[1] = couple.T.ravel()  # last link of a column: zero, the columns are independent
        rhs = np.where(active, stretch, 0.0).T.ravel()
        lam = solveh_banded(band, rhs, lower=True, check_finite=False)
        return np.where(active, lam.reshape(n, links).T, 0.0)

    def _newton(self, y, active, mult):
        for _ in range(_NEWTON_STEPS):
            d, length, stretch = self._stretch(y)
            if np.abs(stretch[active]).max(initial=0.0) <= LINK_TOL_M:
                return y, mult, stretch
            unit = d / np.where(length > 0, length, 1.0)[..., None]
            lam = self._solve(unit, active, stretch)
            mult = mult + lam
            pull = lam[..., None] * unit
            y = y.copy()
            y[1:] -= pull
            y[1:-1] += pull[1:]
        return y, mult, self._stretch(y)[2]

    def project(self, pred: np.ndarray) -> np.ndarray:
        """The projected positions (m, n, 3); ``pred`` row 0 is held."""
        stretch = self._stretch(pred)[2]
        active = stretch > -LINK_TOL_M
        if not active.any():
            return pred
        y, mult = pred, np.zeros(self.limit.shape)
        for _ in range(_ACTIVE_ROUNDS):
            y, mult, stretch = self._newton(y, active, mult)
            release = active & (mult < 0)
            join = ~active & (stretch > LINK_TOL_M)
            if release.any():  # a taut link would push: release it and start again
                active = (active & ~release) | join
                y, mult = pred, np.zeros(self.limit.shape)
            elif join.any():
                active |= join
            else:
                return y
        self.unsettled += 1
        return self._newton(y, active | (stretch > LINK_TOL_M), mult)[0]


def grasp_timing(t, cloth, hands, radius_m) -> FoldResult:
    """Closest approach of the free edge (row m) to the nearer grasp point, and the capture."""
    edge = cloth[:, -1]  # (F, n, 3)
    sq = ((edge[:, :, None, :] - hands[:, None, :, :]) ** 2).sum(-1)  # (F, n, 2)
    flat = sq.reshape(len(t), -1)
    pair = flat.argmin(axis=1)
    dist = np.sqrt(flat[np.arange(len(t)), pair])
    k = int(dist.argmin())
    grasp_t, grasp_sq = float(t[k]), float(flat[k, pair[k]])
    if 0 < k < len(t) - 1:
        # parabola through the squared distance of the same joint-hand pair at k-1, k, k+1
        f_m, f_0, f_p = flat[k - 1 : k + 2, pair[k]]
        curv = f_m - 2 * f_0 + f_p
        if curv > 0:
            s = float(np.clip(0.5 * (f_m - f_p) / curv, -0.5, 0.5))  # |s| <= 1/2 at a minimum
            step = t[k + 1] - t[k] if s > 0 else t[k] - t[k - 1]
            grasp_t = float(t[k] + s * step)
            grasp_sq = float(min(f_0, f_0 + 0.5 * (f_p - f_m) * s + 0.5 * curv * s * s))
    d_min = math.sqrt(max(grasp_sq, 0.0))
    captured = d_min <= radius_m
    capture_t = None
    if captured:
        inside = np.flatnonzero(dist <= radius_m)
        if inside.size == 0:
            capture_t = grasp_t  # only the refined minimum dips inside
        elif inside[0] == 0:
            capture_t = float(t[0])
        else:
            j = int(inside[0])
            frac = (dist[j - 1] - radius_m) / (dist[j - 1] - dist[j])
            capture_t = float(t[j - 1] + frac * (t[j] - t[j - 1]))
    return FoldResult(
        t=t,
        cloth=cloth,
        hands=hands,
        distance_m=dist,
        grasp_time_s=grasp_t,
        min_distance_m=d_min,
        captured=captured,
        capture_time_s=capture_t,
        capture_radius_m=float(radius_m),
    )
