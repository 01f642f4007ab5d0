"""Preparing markers for the fit: hand smoothing, noise, motion window and onset, sample choice.

Steps 1, 2 and 4 of the method (:mod:`foldopt.identify`):

- the measured hands are smoothed by a local cubic least-squares fit (a Savitzky-Golay filter
  that also allows uneven sampling, numpy only), and their noise sd is estimated from its
  residual (:func:`smooth_trajectory`, :func:`hand_noise_m`);
- the default window is the span in which the hands move (:func:`motion_window`), and the
  model's clock starts at the motion onset (:func:`motion_onset`);
- only samples where the model's link-length correction is well conditioned are fitted
  (:func:`well_conditioned`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..cloth import ClothModel
from ..errors import DataError
from .markers import MIN_TIMES, MarkerData

MIN_MARKERS = 2  #: fewest distinct non-corner markers in the window
ONSET_SIGMAS = 3.0  # the motion starts where the hands leave their rest by this many sd
MOTION_FRACTION = 0.02  #: default window: hand speed above this fraction of its peak
NOISE_SIGMAS = 5.0  #: ... and above this many sds of the speed noise
SMOOTH_S = 0.01  #: default half-width of the hand smoother (s)
WELL_CONDITIONED = 0.5  #: smallest |raw - predecessor| / l of a well-conditioned joint


@dataclass(frozen=True)
class _Smoother:
    """Weights of the local cubic least-squares smoother (:func:`smooth_trajectory`).

    Attributes:
        idx: Samples of each sample's window, shape (K, W).
        value: Weights of the smoothed value, shape (K, W).
        slope: Weights of the slope (per s), shape (K, W).
        gain: Slope sd per unit position noise, ``||slope_k||``, shape (K,).
        leverage: Weight of sample k in its own smoothed value, shape (K,).
    """

    idx: np.ndarray
    value: np.ndarray
    slope: np.ndarray
    gain: np.ndarray
    leverage: np.ndarray

    @classmethod
    def build(cls, t: np.ndarray, half_width_s: float) -> _Smoother | None:
        """The smoother of times ``t`` (s), or None when the window has < 2 samples a side."""
        K = len(t)
        dt = float(np.median(np.diff(t))) if K > 1 else 1.0
        w = int(round(half_width_s / dt)) if half_width_s > 0 else 0
        w = min(w, (K - 1) // 2)
        if w < 2:
            return None
        W = 2 * w + 1
        start = np.clip(np.arange(K) - w, 0, K - W)
        idx = start[:, None] + np.arange(W)
        h = w * dt
        V = ((t[idx] - t[:, None]) / h)[..., None] ** np.arange(4)  # (K, W, 4)
        A = np.einsum("kwa,kwb->kab", V, V)
        weights = np.linalg.solve(A, V.transpose(0, 2, 1))  # (K, 4, W)
        value, slope = weights[:, 0], weights[:, 1] / h
        own = np.arange(K) - start
        return cls(idx, value, slope, np.sqrt((slope**2).sum(axis=1)), value[np.arange(K), own])

    def apply(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed values and slopes (per s) of ``x``, shape (K, ...) each."""
        flat = np.asarray(x, float).reshape(len(self.idx), -1)[self.idx]  # (K, W, D)
        value = np.einsum("kw,kwd->kd", self.value, flat).reshape(np.shape(x))
        slope = np.einsum("kw,kwd->kd", self.slope, flat).reshape(np.shape(x))
        return value, slope

    def noise(self, x: np.ndarray) -> float:
        """Position noise sd of ``x`` from the smoothing residual, robust and leverage-corrected.

        ``sigma = 1.4826 median|x - x_smooth| / sqrt(1 - median leverage)``.
        """
        mad = float(np.median(np.abs(np.asarray(x, float) - self.apply(x)[0])))
        return 1.4826 * mad / math.sqrt(max(1.0 - float(np.median(self.leverage)), 1e-3))


def smooth_trajectory(
    t: np.ndarray, x: np.ndarray, half_width_s: float = SMOOTH_S
) -> tuple[np.ndarray, np.ndarray]:
    """Local cubic least-squares smoothing (Savitzky-Golay for uneven samples).

    At each sample ``t_k`` a cubic ``x(t) = sum_a c_a ((t - t_k) / h)^a`` is fitted to the
    ``2w + 1`` nearest samples (shifted inwards at the ends), ``w = round(half_width_s / dt)``
    with ``dt`` the median step and ``h = w dt``; ``c_0`` is the smoothed value and ``c_1 / h``
    the slope. Fewer than 2 samples each side: returned unsmoothed with a finite-difference
    slope.

    Args:
        t: Times (s), shape (K,), increasing.
        x: Values, shape (K, ...).
        half_width_s: Half-width of the window (s); 0 turns smoothing off.

    Returns:
        Smoothed values (shape of ``x``) and their time derivatives (per s).
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    sm = _Smoother.build(t, half_width_s)
    if sm is None:
        return x, np.gradient(x, t, axis=0)
    return sm.apply(x)


def hand_noise_m(t: np.ndarray, hands: np.ndarray, half_width_s: float = SMOOTH_S) -> float:
    """Estimated sd (m) of the measured hands' position noise, per coordinate (0 if unknown).

    From the residual of the smoother of :func:`smooth_trajectory` (half-width
    ``half_width_s``, or :data:`SMOOTH_S` when smoothing is off), robust (median absolute
    residual) and corrected for the sample's own weight in its smoothed value.
    """
    t = np.asarray(t, float)
    sm = _Smoother.build(t, half_width_s if half_width_s > 0 else SMOOTH_S)
    return 0.0 if sm is None else sm.noise(hands)


def motion_window(t: np.ndarray, hands: np.ndarray, half_width_s: float = SMOOTH_S):
    """Indices of the first and last sample at which the hands move, or None.

    A sample moves when the faster hand's smoothed speed exceeds both ``MOTION_FRACTION`` of
    its peak and ``NOISE_SIGMAS`` times the speed noise the position noise alone would give,
    ``sigma gain_k``, with ``gain_k`` the smoother's slope gain and ``sigma`` from
    :func:`hand_noise_m` (a 3-D Gaussian exceeds 5 sd with probability ~1e-5).

    Args:
        t: Times (s), shape (K,).
        hands: Hand positions (m), shape (K, 2, 3).
        half_width_s: Half-width of the smoother (s).
    """
    t = np.asarray(t, float)
    hands = np.asarray(hands, float)
    sm = _Smoother.build(t, half_width_s)
    if sm is None:
        vel, floor = np.gradient(hands, t, axis=0), np.zeros(len(t))
    else:
        vel, floor = sm.apply(hands)[1], NOISE_SIGMAS * sm.noise(hands) * sm.gain
    speed = np.linalg.norm(vel, axis=2).max(axis=1)
    peak = float(speed.max())
    moving = np.nonzero((speed > MOTION_FRACTION * peak) & (speed > floor))[0]
    if peak <= 0 or moving.size == 0:
        return None
    return int(moving[0]), int(moving[-1])


def motion_onset(t: np.ndarray, hands: np.ndarray, first_moving: int, noise_m: float) -> int:
    """Index of the last sample at rest before the motion (0 if it starts at once).

    The hands rest at their position at the first sample; the motion starts where the
    (smoothed) hands first leave it by more than ``ONSET_SIGMAS`` position-noise sd (and
    1 nm), searched no later than the first sample :func:`motion_window` calls moving. With
    noise the onset is found late by the time the hands take to move that far, which biases
    lambda a little; a recording trimmed to the motion's start avoids it.
    """
    disp = np.linalg.norm(hands - hands[:1], axis=2).max(axis=1)
    threshold = max(ONSET_SIGMAS * noise_m, 1e-9)
    left = np.nonzero(disp[: first_moving + 1] > threshold)[0]
    return int(max(left[0] - 1, 0)) if left.size else int(first_moving)


@dataclass(frozen=True)
class Setup:
    """What the residual needs: hands (model time base) and the observations in the window."""

    hand_t: np.ndarray  # (K,) s, from 0
    hand_r: np.ndarray  # (K, 2, 3) m, smoothed
    smoother: _Smoother | None  # None: smoothing off
    hand_noise_m: float  # estimated sd of the measured hands' noise
    window_s: tuple[float, float]  # file time base
    times: np.ndarray  # (E,) indices into data.t evaluated
    window_times: np.ndarray  # (W,) indices into data.t of every sample in the window (W >= E)
    e: np.ndarray  # (P,) index into times of each observation
    ij: np.ndarray  # (P, 2) grid indices from 1
    xyz: np.ndarray  # (P, 3) m
    flat: np.ndarray  # (P,) row of each observation in the cloth reshaped to (E*m*n, 3)

    @property
    def markers(self) -> int:
        """Distinct markers observed."""
        return len(np.unique(self.ij[:, 0] * 100003 + self.ij[:, 1]))

    def subset(self, keep: np.ndarray) -> Setup:
        """The same with only the observations ``keep`` (P,) bool."""
        return replace(
            self, e=self.e[keep], ij=self.ij[keep], xyz=self.xyz[keep], flat=self.flat[keep]
        )


def as_model(problem_or_model) -> ClothModel:
    """The :class:`~foldopt.cloth.ClothModel` of a Problem, or the model itself."""
    model = getattr(problem_or_model, "cloth", problem_or_model)
    if not isinstance(model, ClothModel):
        raise TypeError("fit_lambda: pass a Problem or a ClothModel")
    return model


def check_enough(s: Setup, src: str, what: str) -> None:
    """DataError unless ``s`` has MIN_TIMES time samples and MIN_MARKERS distinct markers."""
    times, markers = len(np.unique(s.e)), s.markers
    if times < MIN_TIMES:
        raise DataError(
            f"{src}: only {times} time sample(s) with {what} markers in the window "
            f"[{s.window_s[0]:g}, {s.window_s[1]:g}] s, need at least {MIN_TIMES}"
        )
    if markers < MIN_MARKERS:
        raise DataError(
            f"{src}: only {markers} {what} non-corner marker(s) in the window, need at least "
            f"{MIN_MARKERS}"
        )


def prepare(model: ClothModel, data: MarkerData, window, smooth_s: float, max_times: int) -> Setup:
    """Smoothed hands on the model's clock and the observations in the window (steps 1-3).

    Args:
        model: The cloth model (its grid and link).
        data: The markers.
        window: Fit window (t0, t1) (s, file time base), or None: while the hands move.
        smooth_s: Half-width of the hand smoother (s); 0 turns it off.
        max_times: Most time samples kept (an evenly spaced subset of the window).

    Raises:
        DataError: Grid mismatch, no motion, bad window, too few samples or markers.
    """
    src = data.source
    if (data.rows, data.cols) != (model.rows, model.cols):
        raise DataError(
            f"{src}: markers on a {data.rows} x {data.cols} grid, the model's cloth is "
            f"{model.rows} x {model.cols}"
        )
    hand_t = data.t - data.t[0]
    sm = _Smoother.build(hand_t, smooth_s)
    hand_r = data.hands if sm is None else sm.apply(data.hands)[0]
    moving = motion_window(hand_t, data.hands, smooth_s)
    if moving is None:
        raise DataError(f"{src}: the hands do not move, nothing to identify lambda from")
    noise = hand_noise_m(hand_t, data.hands, smooth_s)
    # the model's clock starts when the motion does (Eq. 3: before it the cloth hangs); a
    # recording that starts with the hands at rest has its rest cut off the model's time base
    onset = motion_onset(hand_t, hand_r, moving[0], noise)
    hand_t = hand_t - hand_t[onset]
    if window is None:
        t0, t1 = float(data.t[moving[0]]), float(data.t[moving[-1]])
    else:
        t0, t1 = (float(w) for w in window)
        if not t0 < t1:
            raise DataError(f"{src}: window [{t0:g}, {t1:g}] s must have t0 < t1")
    inside = (data.t >= t0) & (data.t <= t1)
    travel = 0.0
    if inside.any():
        r = hand_r[inside]
        travel = float(np.linalg.norm(r - r[:1], axis=2).max())
    if travel < model.link_m:
        raise DataError(
            f"{src}: the hands move only {travel * 1000:.2f} mm in the window "
            f"[{t0:g}, {t1:g}] s (less than one link, {model.link_m * 1000:g} mm): no motion "
            "to identify lambda from"
        )
    window_times = times = np.unique(data.k[inside[data.k]])
    if len(times) > max_times:
        times = times[np.unique(np.round(np.linspace(0, len(times) - 1, max_times)).astype(int))]
    pos = np.full(len(data.t), -1)
    pos[times] = np.arange(len(times))
    sel = pos[data.k] >= 0
    e, ij = pos[data.k[sel]], data.ij[sel]
    s = Setup(
        hand_t=hand_t,
        hand_r=hand_r,
        smoother=sm,
        hand_noise_m=noise,
        window_s=(t0, t1),
        times=times,
        window_times=window_times,
        e=e,
        ij=ij,
        xyz=data.xyz[sel],
        flat=(e * model.rows + ij[:, 0] - 1) * model.cols + ij[:, 1] - 1,
    )
    check_enough(s, src, "observed")
    return s


def well_conditioned(
    model: ClothModel, t, hand_t, hand_r, ratio: float = WELL_CONDITIONED
) -> np.ndarray:
    """Where the model's link-length correction is well conditioned, shape (K, m, n) bool.

    Eq. 5-6 put ``c = c_p + l (c^ - c_p) / |c^ - c_p|``: a change ``delta`` of the raw point
    turns the link by ``|delta| / |c^ - c_p|``, so where the raw point nearly meets its
    predecessor (the hand slow or at rest, the cloth's history meeting the hand's path) the
    prediction jumps with lambda and amplifies the hands' noise. A joint is well conditioned
    when ``|c^_ij - c_p| >= ratio l`` for each of its predecessors and every joint on its chain
    back to the hand is too (the correction runs outwards from the hands).

    Args:
        model: The cloth model (its lambda and kappa).
        t: Times (s), shape (K,).
        hand_t: Hand sample times (s), shape (S,), from 0.
        hand_r: Hand positions (m), shape (S, 2, 3).
        ratio: Smallest ``|c^ - c_p| / l`` accepted.
    """
    raw = model.raw_positions(t, hand_t, hand_r)
    c = model.correct(raw)
    near = ratio * model.link_m
    bad = np.zeros(raw.shape[:3], bool)
    bad[:, 1:] = np.linalg.norm(raw[:, 1:] - c[:, :-1], axis=-1) < near
    side = np.nonzero(model.lateral_index > 0)[0]
    pred = np.where(model.owner[side] == 0, side - 1, side + 1)
    bad[:, :, side] |= np.linalg.norm(raw[:, :, side] - c[:, :, pred], axis=-1) < near
    inward = side[np.argsort(model.lateral_index[side], kind="stable")]  # nearer the hand first
    for i in range(model.rows):
        if i:
            bad[:, i] |= bad[:, i - 1]
        for j in inward:
            bad[:, i, j] |= bad[:, i, j - 1 if model.owner[j] == 0 else j + 1]
    return ~bad


def conditioned_samples(model: ClothModel, s: Setup, lam: float, sag: float) -> np.ndarray:
    """Observations (P,) whose prediction is well conditioned at (lam, sag)."""
    m = replace(model, lam_s_per_m=float(lam), sag=float(sag))
    ok = well_conditioned(m, s.hand_t[s.times], s.hand_t, s.hand_r, WELL_CONDITIONED)
    return ok.reshape(-1)[s.flat]


def residuals(model: ClothModel, s: Setup, lam: float, sag: float, hand_r=None) -> np.ndarray:
    """``r = c_model - x`` of every observation, flattened, shape (3P,) (m).

    Through :meth:`~foldopt.cloth.ClothModel.evaluate` (Eq. 2-6) at lambda ``lam`` (s/m) and
    gravity gain ``sag``, driven by ``hand_r`` (default the smoothed hands of ``s``).
    """
    m = replace(model, lam_s_per_m=float(lam), sag=float(sag))
    hands = s.hand_r if hand_r is None else hand_r
    c = m.evaluate(s.hand_t[s.times], s.hand_t, hands).reshape(-1, 3)
    return (np.take(c, s.flat, axis=0) - s.xyz).ravel()
