"""Is a fold graspable? The capture goal (``[fold] goal = "capture"``) and its smooth score.

After the stop the hands close on the free edge. The edge is tracked by three points: its two
corners (row m, columns 1 and n) and its middle (row m, the mean of the one or two middle
columns). At each sample after the stop:

- ``distance``: the largest of the three points' distances to the *segment between the hands*
  (the grasp line; every point of the edge must be within the hands' reach, not only one);
- ``speed``: the largest of the three points' speeds relative to the hands (central differences
  of the samples; the hands are at rest after the stop).

A fold is **graspable** when, at some sample, ``distance <= capture_radius`` and ``speed <=
capture_speed`` (a slow arrival: a hand closing on it holds it), or when ``distance <=
capture_radius`` holds for ``dwell`` seconds in a row (it stays long enough for a hand to close,
``dwell`` about a fast hand's closing time).

The smooth score the search minimises, ``score = min(arrival, stay)``, is graspable exactly when
``score <= 1``:

- ``arrival = min_k max(distance_k / radius, speed_k / capture_speed)``;
- ``stay = min`` over windows of ``dwell`` seconds of ``max(distance) / radius`` in the window.

Far from a fold it is the closest normalised approach (smaller is closer), so a search is led
towards the hands even when nothing is caught yet.

``fold_over``: the free edge's middle rises to the hands' height after the stop, before (or at)
its closest approach: the cloth folds over the hands, as in the paper, rather than swinging up
to them from below.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import DataError

__all__ = [
    "Capture",
    "CaptureGoal",
    "capture",
    "capture_of_execution",
    "edge_points",
    "goal_of",
    "segment_distance",
]


@dataclass(frozen=True)
class CaptureGoal:
    """What counts as a graspable fold (``[fold]`` keys ``capture_radius``, ``capture_speed``,
    ``dwell``).

    Attributes:
        radius_m: Largest distance (m) of the edge's points from the grasp line.
        speed_mps: Largest speed (m/s) of the edge's points relative to the hands.
        dwell_s: Time (s) within the radius that makes a fold graspable at any speed.
    """

    radius_m: float = 0.03
    speed_mps: float = 1.5
    dwell_s: float = 0.03

    def __post_init__(self) -> None:
        for name in ("radius_m", "speed_mps", "dwell_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise DataError(f"CaptureGoal.{name} must be a finite number > 0, got {value!r}")


def goal_of(problem) -> CaptureGoal:
    """The problem's ``[fold]`` capture goal."""
    f = problem.fold
    return CaptureGoal(f.capture_radius_m, f.capture_speed_mps, f.dwell_s)


@dataclass(frozen=True)
class Capture:
    """How a fold went against a :class:`CaptureGoal`.

    Attributes:
        score: ``min(arrival, stay)`` (module docstring); graspable iff ``<= 1``.
        arrival: The slow-arrival part of the score.
        stay: The dwell part of the score.
        closest_m: Smallest distance (m) of the edge from the grasp line after the stop.
        closest_time_s: When (s, absolute) it is smallest.
        speed_mps: The edge's speed (m/s) at the sample that gives ``arrival``.
        grasp_time_s: When (s, absolute) a hand would close: the first sample the fold is
            graspable, on a slow arrival or at the start of a stay of ``dwell`` within the
            radius (the best ``arrival`` sample when it never is).
        dwell_s: Longest time (s) the edge stays within the radius without a break.
        graspable: The fold can be grasped.
        fold_over: The edge's middle reaches the hands' height after the stop, by its closest
            approach.
    """

    score: float
    arrival: float
    stay: float
    closest_m: float
    closest_time_s: float
    speed_mps: float
    grasp_time_s: float
    dwell_s: float
    graspable: bool
    fold_over: bool

    def as_dict(self) -> dict:
        """Plain JSON-ready values (s, m, m/s)."""
        return {
            k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v))
            for k, v in asdict(self).items()
        }


def edge_points(cloth: np.ndarray) -> np.ndarray:
    """The free edge's two corners and middle, (K, 3, 3) (m), from (K, rows, cols, 3)."""
    edge = cloth[:, -1]
    n = edge.shape[1]
    middle = 0.5 * (edge[:, (n - 1) // 2] + edge[:, n // 2])
    return np.stack([edge[:, 0], middle, edge[:, -1]], axis=1)


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (m) of ``points`` (K, P, 3) from the segments ``a``-``b`` (K, 3), (K, P)."""
    ab = (b - a)[:, None, :]
    ap = points - a[:, None, :]
    length2 = np.maximum((ab**2).sum(-1), 1e-300)
    s = np.clip((ap * ab).sum(-1) / length2, 0.0, 1.0)
    return np.linalg.norm(ap - s[..., None] * ab, axis=-1)


def capture(
    t: np.ndarray, cloth: np.ndarray, hands: np.ndarray, goal: CaptureGoal, source: str = "fold"
) -> Capture:
    """The capture of a fold from the samples from the stop on.

    Args:
        t: (F,) times (s), ``t[0]`` the stop, uniformly or not, increasing.
        cloth: (F, rows, cols, 3) joint positions (m).
        hands: (F, 2, 3) grasp points (m).
        goal: The capture goal.
        source: Names the data in errors.

    Raises:
        DataError: Fewer than 3 samples, shapes that do not fit, or NaN on the free edge.
    """
    t = np.asarray(t, float)
    cloth, hands = np.asarray(cloth, float), np.asarray(hands, float)
    if t.ndim != 1 or t.size < 3 or cloth.ndim != 4 or cloth.shape[0] != t.size:
        raise DataError(
            f"{source}: capture needs >= 3 samples of (rows, cols, 3), got {cloth.shape}"
        )
    if hands.shape != (t.size, 2, 3):
        raise DataError(f"{source}: hands must be ({t.size}, 2, 3), got {hands.shape}")
    pts = edge_points(cloth)
    if not (np.isfinite(pts).all() and np.isfinite(hands).all() and np.isfinite(t).all()):
        raise DataError(f"{source}: the free edge or the hands have NaN or inf after the stop")
    dist = segment_distance(pts, hands[:, 0], hands[:, 1]).max(axis=1)
    grip = hands.mean(axis=1)
    rel = pts - grip[:, None, :]
    speed = np.linalg.norm(np.gradient(rel, t, axis=0), axis=-1).max(axis=1)

    arrival_k = np.maximum(dist / goal.radius_m, speed / goal.speed_mps)
    k_arr = int(arrival_k.argmin())
    inside = dist <= goal.radius_m
    stay, first_stay = _stay(t, dist / goal.radius_m, goal.dwell_s)
    dwell = _longest_run(t, inside)
    graspable_k = (dist <= goal.radius_m) & (speed <= goal.speed_mps)
    firsts = [k for k in (first_stay,) if k is not None]
    if graspable_k.any():
        firsts.append(int(np.argmax(graspable_k)))
    k_grasp = min(firsts) if firsts else k_arr
    score = min(float(arrival_k[k_arr]), stay)
    k_close = int(dist.argmin())
    height = pts[:, 1, 2] - hands[:, :, 2].max(axis=1)
    return Capture(
        score=score,
        arrival=float(arrival_k[k_arr]),
        stay=stay,
        closest_m=float(dist[k_close]),
        closest_time_s=float(t[k_close]),
        speed_mps=float(speed[k_arr]),
        grasp_time_s=float(t[k_grasp]),
        dwell_s=dwell,
        graspable=bool(graspable_k.any() or dwell >= goal.dwell_s - 1e-12),
        fold_over=bool((height[: k_close + 1] >= 0).any()),
    )


def _longest_run(t: np.ndarray, inside: np.ndarray) -> float:
    """Longest time (s) of consecutive samples that are inside (a run of one sample: 0)."""
    best, start = 0.0, None
    for k, flag in enumerate(inside):
        if flag and start is None:
            start = k
        if start is not None and (not flag or k == inside.size - 1):
            end = k if flag else k - 1
            best = max(best, float(t[end] - t[start]))
            start = None
    return best


def _stay(t: np.ndarray, ratio: np.ndarray, dwell_s: float) -> tuple[float, int | None]:
    """Smallest over windows ``[t_k, t_k + dwell]`` of the largest ratio in the window (inf if
    the samples span less than the dwell), and the first k whose window stays within (ratio
    <= 1), or None."""
    if t[-1] - t[0] < dwell_s - 1e-12:
        return math.inf, None
    end = np.searchsorted(t, t + dwell_s - 1e-12, side="left")
    best, first = math.inf, None
    for k in range(t.size):
        if end[k] >= t.size:
            break
        worst = float(ratio[k : end[k] + 1].max())
        best = min(best, worst)
        if first is None and worst <= 1.0:
            first = k
    return best, first


def capture_of_execution(execution, goal: CaptureGoal) -> Capture:
    """The capture of an :class:`~foldopt.execution.Execution`, from its stop on."""
    k = execution.stop_index
    return capture(
        execution.t[k:], execution.cloth[k:], execution.hands[k:], goal, source=execution.source
    )
