"""A recorded trial ready for the physics: hands smoothed, markers kept (step 1 of the method).

The method is in the package doc (:mod:`foldopt.identify.physics`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from ...errors import DataError, FoldoptWarning
from ..markers import MIN_TIMES, MarkerData
from ..prepare import MIN_MARKERS, SMOOTH_S, hand_noise_m, motion_window, smooth_trajectory

HAND_NOISE_WARN_M = 1e-4  #: estimated hand noise sd (m) above which the fit warns


@dataclass(frozen=True, eq=False)
class Trial:
    """A recorded trial ready for the physics (step 1 of the method in the package doc).

    Attributes:
        source: The file (or label).
        t: (K,) times (s) from the trial's first sample (file time minus ``t0_s``).
        t0_s: File time (s) of the first sample.
        hands: (K, 2, 3) smoothed hand positions (m) driving the physics.
        k: (P,) time index of each non-corner marker sample.
        ij: (P, 2) grid indices from 1.
        xyz: (P, 3) marker positions (m).
        sample_dt_s: Physics output step (s): the median recorded step.
        skipped: Samples skipped on reading.
        hand_noise_m: Estimated sd (m) of the measured hands' noise.
    """

    source: str
    t: np.ndarray
    t0_s: float
    hands: np.ndarray
    k: np.ndarray
    ij: np.ndarray
    xyz: np.ndarray
    sample_dt_s: float
    skipped: int
    hand_noise_m: float = 0.0

    def until(self, fraction: float) -> Trial:
        """The trial's first ``fraction`` of its duration: hands and markers up to then."""
        end = fraction * float(self.t[-1])
        K = max(int(np.searchsorted(self.t, end, side="right")), MIN_TIMES)
        keep = self.k < K
        return replace(
            self,
            t=self.t[:K],
            hands=self.hands[:K],
            k=self.k[keep],
            ij=self.ij[keep],
            xyz=self.xyz[keep],
        )

    def physics_at(self, run) -> np.ndarray:
        """(P, 3) joints (m) of a physics run at the marker samples (linear in time)."""
        last = run.t.size - 1
        pos = np.clip(np.interp(self.t[self.k], run.t, np.arange(run.t.size)), 0, last)
        lo = np.clip(np.floor(pos).astype(int), 0, max(last - 1, 0))
        hi = np.minimum(lo + 1, last)
        w = (pos - lo)[:, None]
        i, j = self.ij[:, 0] - 1, self.ij[:, 1] - 1
        return (1 - w) * run.cloth[lo, i, j] + w * run.cloth[hi, i, j]


def prepare_trial(data: MarkerData, link_m: float, smooth_s: float = SMOOTH_S) -> Trial:
    """A :class:`Trial` of markers read by :func:`~foldopt.identify.read_markers`.

    Raises:
        DataError: The hands do not move (no motion above the noise, or less than one link
            ``link_m`` (m) of travel), or too few markers or times.
    """
    src = data.source
    t = data.t - data.t[0]
    if motion_window(t, data.hands, smooth_s) is None:
        raise DataError(f"{src}: the hands do not move, nothing to calibrate the physics on")
    hands = smooth_trajectory(t, data.hands, smooth_s)[0] if smooth_s > 0 else data.hands
    travel = float(np.linalg.norm(hands - hands[:1], axis=2).max())
    if travel < link_m:
        raise DataError(
            f"{src}: the hands do not move: only {travel * 1000:.2f} mm (less than one link, "
            f"{link_m * 1000:g} mm): no motion to calibrate the physics on"
        )
    times, markers = np.unique(data.k).size, data.marker_count
    if times < MIN_TIMES or markers < MIN_MARKERS:
        raise DataError(
            f"{src}: {markers} non-corner marker(s) at {times} time(s), need at least "
            f"{MIN_MARKERS} markers at {MIN_TIMES} times"
        )
    noise = hand_noise_m(t, data.hands, smooth_s)
    if noise > HAND_NOISE_WARN_M:
        warnings.warn(
            f"{src}: the hands' markers are noisy (sd {noise * 1000:.2f} mm): the physics is "
            "sensitive to errors of the hand path, so the fit is biased and its intervals too "
            "narrow",
            FoldoptWarning,
            stacklevel=2,
        )
    return Trial(
        source=src,
        t=t,
        t0_s=float(data.t[0]),
        hands=hands,
        k=data.k,
        ij=data.ij,
        xyz=data.xyz,
        sample_dt_s=float(np.median(np.diff(t))),
        skipped=data.skipped,
        hand_noise_m=noise,
    )
