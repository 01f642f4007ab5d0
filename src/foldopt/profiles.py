"""Target side-view profiles: named generators and resampling to the link length (Eq. 4-6).

A profile is an (N, 2) array of side-view points ``(x, z)`` (m) of hand 1's column at the stop,
from the grasp ``c_1`` to the free end ``c_N``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .cloth import ClothModel
from .errors import FoldoptWarning, ProblemError


def arc_points(
    center, radius: float, start_deg: float, end_deg: float, count: int = 200
) -> np.ndarray:
    """Points (m) on a circular arc in the x-z plane, angles from +x towards +z (deg)."""
    a = np.radians(np.linspace(start_deg, end_deg, count))
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def line_points(start, end, count: int = 2) -> np.ndarray:
    """Points (m) on the segment from ``start`` to ``end``."""
    s = np.linspace(0.0, 1.0, count)[:, None]
    return (1 - s) * np.asarray(start, float) + s * np.asarray(end, float)


def resample_to_links(
    points: np.ndarray, count: int, link_m: float, where: str = "target"
) -> np.ndarray:
    """``count`` points on the polyline ``points``, consecutive ones exactly ``link_m`` apart.

    Walks the polyline from its first point; each next joint is where the polyline first
    crosses the circle of radius ``l`` about the previous joint (so it lies on the curve and the
    chord is the link, Eq. 4-6). A polyline more than 0.5 % too short for the cloth is extended
    straight along its last segment, with a :class:`FoldoptWarning`; one more than 0.5 % too
    long is cut, with one too (within 0.5 % the cut or extension is silent).

    Raises:
        ProblemError: Fewer than two distinct points, or non-finite ones.
    """
    pts = np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ProblemError(f"{where}: profile points must be finite [x, z] pairs")
    keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12]
    pts = pts[keep]
    if len(pts) < 2:
        raise ProblemError(f"{where}: profile needs at least two distinct points")
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    need = (count - 1) * link_m
    if length < need * (1 - 5e-3):
        warnings.warn(
            f"{where}: profile is {length:.4f} m long, shorter than the cloth's "
            f"{need:.4f} m; extended straight beyond its end",
            FoldoptWarning,
            stacklevel=2,
        )
        d = pts[-1] - pts[-2]
        pts = np.vstack([pts, pts[-1] + d / np.linalg.norm(d) * (need - length + 2 * link_m)])
    elif length > need * (1 + 5e-3):
        warnings.warn(
            f"{where}: profile is {length:.4f} m long, longer than the cloth's "
            f"{need:.4f} m; the cloth covers its first {need:.4f} m",
            FoldoptWarning,
            stacklevel=2,
        )
    out = [pts[0].copy()]
    seg = 0  # the segment the walk is on
    start = pts[0].copy()  # where on it the walk continues (the last joint, or its start)
    past_end = 0.0
    for _ in range(count - 1):
        prev = out[-1]
        # the first crossing of |p - prev| = l along the polyline from `start` on
        while True:
            if seg >= len(pts) - 1:
                # past the end: go straight on along the last segment
                d = pts[-1] - pts[-2]
                u = d / np.linalg.norm(d)
                nxt = _circle_hit(prev, start, start + 10 * link_m * u, link_m)
                past_end = float(np.linalg.norm(nxt - pts[-1]))
                break
            b = pts[seg + 1]
            if np.linalg.norm(b - prev) >= link_m:
                nxt = _circle_hit(prev, start, b, link_m)
                break
            seg += 1
            start = pts[seg].copy()
        out.append(nxt)
        start = nxt.copy()
    if past_end > 0.5 * link_m and length >= need * (1 - 5e-3):
        # chords cut the corners of a bent polyline: it can run out although it is long enough
        warnings.warn(
            f"{where}: the cloth's joints run {past_end:.4f} m past the profile's end "
            "(its chords cut the corners); extended straight",
            FoldoptWarning,
            stacklevel=2,
        )
    return np.array(out)


def _circle_hit(centre, a, b, radius):
    """The point of segment a-b (b outside the circle) at distance ``radius`` from ``centre``."""
    d = b - a
    f = a - centre
    qa, qb, qc = d @ d, 2 * f @ d, f @ f - radius * radius
    disc = max(qb * qb - 4 * qa * qc, 0.0)
    s = (-qb + math.sqrt(disc)) / (2 * qa)
    return a + min(max(s, 0.0), 1.0) * d


def target_from_values(values: dict, cloth: ClothModel, where: str) -> np.ndarray | None:
    """The link-corrected target profile (rows, 2) from a validated ``[target]`` section."""
    given = {k: v for k, v in values.items() if v is not None}
    if not given:
        return None
    shape = given.pop("shape", None)
    pts = given.pop("points", None)
    if (shape is None) == (pts is None):
        raise ProblemError(f"{where}: [target] needs either points or shape, not both or none")
    params = {"arc": ("center", "radius", "start_deg", "end_deg"), "line": ("start", "end")}
    if shape is not None:
        need = params[shape]
        missing = [k for k in need if k not in given]
        extra = [k for k in given if k not in need]
        if missing or extra:
            raise ProblemError(
                f"{where}: [target] shape = {shape!r} takes {', '.join(need)}"
                + (f"; missing {', '.join(missing)}" if missing else "")
                + (f"; not {', '.join(extra)}" if extra else "")
            )
        if shape == "arc":
            pts = arc_points(given["center"], given["radius"], given["start_deg"], given["end_deg"])
        else:
            pts = line_points(given["start"], given["end"])
    elif given:
        raise ProblemError(f"{where}: [target] {', '.join(given)}: only with shape")
    return resample_to_links(pts, cloth.rows, cloth.link_m, where=f"{where}: [target]")
