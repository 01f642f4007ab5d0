"""Identify the cloth's lambda (and optionally its gravity gain kappa) from recorded markers.

Data format: a long CSV, one row per marker sample, header ``t,i,j,x,y,z`` (extra columns are
ignored)::

    t,i,j,x,y,z
    0.000,1,1,0.0,0.0,0.0
    0.000,1,20,0.0,0.38,0.0
    0.000,5,3,0.0,0.04,-0.08
    ...

``t`` in s, ``i`` (row, away from the grasped edge) and ``j`` (column, along it) grid indices
from 1, ``x, y, z`` in m. Any subset of the grid's joints may carry markers, and times need not
be the same for every marker: rows are grouped by exact ``t``. The grasped corners ``(1, 1)``
and ``(1, n)`` are the hand trajectories ``r_1, r_2``; only the times at which both are present
are used. A sample with an empty or NaN ``x``, ``y`` or ``z`` is skipped and counted, and so is
every sample at a time without both corners. An empty file, a missing column, an unparsable
number, a missing or non-finite ``t``, ``i``/``j`` outside the grid or a repeated ``(t, i, j)``
is a :class:`~foldopt.errors.DataError`.

Time base: the model needs ``t = 0`` at the start of the motion (its history before ``t = 0``
is the cloth hanging at rest, model notes), so the model sees ``t - t_first``, the first used
sample at 0. A recording should therefore start when the hands start; a rest before it makes
the model's raw points coincide (they are then left out, step 4). Windows and reported times
are in the file's own time base.

Method (:func:`fit_lambda`):

1. Smooth the measured hands by a local cubic least-squares fit (a Savitzky-Golay filter that
   also allows uneven sampling, numpy only): at each sample a cubic in ``t`` is fitted to the
   ``2w + 1`` nearest samples, ``w = round(smooth_s / median dt)`` (default ``smooth_s`` =
   10 ms, 21 samples at 1 kHz), and its value and slope are the smoothed position and the hand
   velocity. The hands' noise sd is estimated from the smoothing residual (robust, corrected
   for each sample's weight in its own smoothed value).
2. Window: by default the samples while the hands move, from the first to the last sample at
   which the faster hand's smoothed speed exceeds both ``MOTION_FRACTION`` (2 %) of its peak
   and ``NOISE_SIGMAS`` (5) sds of the speed noise that the estimated position noise gives
   through the smoother (so noise at rest is not taken for motion). After the stop the real
   cloth folds ballistically, which the model (Eq. 2-6) does not describe.
3. Residuals ``r_p = c_model(t_p; lambda, kappa)[i_p, j_p] - x_p`` for every non-corner marker
   sample ``p`` in the window, through :meth:`~foldopt.cloth.ClothModel.evaluate` with the
   smoothed hands. When the window holds more than ``max_times`` (150) time samples, an evenly
   spaced subset of that many is used: the cost is linear in the number of times and at 1 kHz
   neighbouring samples carry nearly the same information.
4. Only well-conditioned samples are fitted (:func:`well_conditioned`): the link-length
   correction is singular where a raw point meets its predecessor (a slow or resting hand,
   the cloth's history meeting the hand's path at the start), and there the model's joints
   swing within a sample or two, at instants that move with lambda. Those samples make the
   RMS jump with lambda and amplify the hands' noise (model notes: 0.5 mm of hand noise, up
   to 32 mm of chain), so a sample is left out when, on its joint's chain from the hand, a raw
   point lies within ``WELL_CONDITIONED`` (0.5) link lengths of its predecessor. The selection
   is made at the current estimate and the fit repeated until it no longer changes (at most
   ``MASK_ROUNDS``).
5. ``lambda`` minimises ``RMS = sqrt(sum_p |r_p|^2 / P)``: a geometric grid of
   ``GRID_POINTS`` over ``lam_bounds`` (on all samples, to find the basin), then Brent's
   bounded minimisation between the grid neighbours of the best grid point. With ``fit_sag``
   the start is the best of a coarse table over lambda and ``SAG_GRID`` and ``(lambda,
   kappa)`` are refined jointly by Levenberg-Marquardt (finite-difference Jacobians, steps
   projected on ``kappa >= 0`` and ``lam_bounds``).
6. Uncertainty at the optimum, from the Jacobian ``J`` of the ``N = 3P`` scalar residuals
   (central differences) in the ``p`` fitted parameters, as the sum of

   - marker noise: the larger of the Gauss-Newton covariance ``s^2 (J^T J)^-1``,
     ``s^2 = SSR / (N - p)``, and a cluster-robust sandwich
     ``(J^T J)^-1 (sum_b J_b^T r_b r_b^T J_b) (J^T J)^-1 B / (B - 1)`` over ``B`` (20) blocks
     of consecutive time samples (residuals correlated within a block);
   - hand noise, which moves every later prediction and so is correlated over the whole
     trial: a linearised parametric bootstrap, ``HAND_DRAWS`` draws of white noise with the
     estimated sd, smoothed like the data and mapped through the Gauss-Newton step
     ``dp = -(J^T J)^-1 J^T (r(hands + delta) - r(hands))`` (fixed seed).

   The 95 % interval is ``estimate +- 1.96 sd``. On model-made data (tests) it covers the
   truth as it should; it takes the model as right, so on real data, where residuals are
   dominated by model error correlated across the trial, it is optimistic.
"""

from __future__ import annotations

import csv
import io
import math
import time
import warnings
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from .cloth import ClothModel
from .errors import DataError, FoldoptWarning
from .util import atomic_write_text, staged_output, write_json

COLUMNS = ("t", "i", "j", "x", "y", "z")
MIN_TIMES = 3  #: fewest time samples with markers in the window
MIN_MARKERS = 2  #: fewest distinct non-corner markers in the window
ONSET_SIGMAS = 3.0  # the motion starts where the hands leave their rest by this many sd
MOTION_FRACTION = 0.02  #: default window: hand speed above this fraction of its peak
NOISE_SIGMAS = 5.0  #: ... and above this many sds of the speed noise
SMOOTH_S = 0.01  #: default half-width of the hand smoother (s)
MAX_TIMES = 150  #: default most time samples the fit evaluates
GRID_POINTS = 17  #: points of the coarse lambda grid
BLOCKS = 20  #: time blocks of the cluster-robust covariance
HAND_DRAWS = 20  #: draws of the hands' noise in the linearised bootstrap
SAG_GRID = (0.0, 0.02, 0.05, 0.13, 0.32, 0.8, 2.0)  #: kappa of the coarse table (fit_sag)
WELL_CONDITIONED = 0.5  #: smallest |raw - predecessor| / l of a well-conditioned joint
MASK_ROUNDS = 3  #: most rounds of refit and re-selection of the well-conditioned samples
Z95 = 1.959964


# ---------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class MarkerData:
    """Recorded markers on a ``rows x cols`` grid.

    Attributes:
        t: Times at which both grasped corners are present (s, file time base), shape (K,),
            increasing.
        hands: The corners ``(1, 1)`` and ``(1, n)`` as measured: hand trajectories
            ``r_1, r_2`` (m), shape (K, 2, 3).
        k: Time index into ``t`` of each non-corner marker sample, shape (P,).
        ij: Grid indices ``(i, j)`` from 1 of each sample, shape (P, 2).
        xyz: Marker positions (m), shape (P, 3), finite.
        skipped: Samples (rows) not used: an empty or NaN ``x/y/z``, or at a time without both
            corners.
        source: Where the data came from (a path, or a label).
        rows: m of the grid.
        cols: n of the grid.
    """

    t: np.ndarray
    hands: np.ndarray
    k: np.ndarray
    ij: np.ndarray
    xyz: np.ndarray
    skipped: int
    source: str
    rows: int
    cols: int

    @property
    def marker_count(self) -> int:
        """Distinct non-corner markers observed."""
        return len(np.unique(self.ij[:, 0] * (self.cols + 1) + self.ij[:, 1]))


def _group(t, i, j, xyz, rows: int, cols: int, where: str, lines=None) -> MarkerData:
    """Group long-format samples by time into a :class:`MarkerData` (see the module doc)."""

    def line(p: int) -> str:
        return f"line {lines[p]}" if lines is not None else f"sample {p}"

    n = len(t)
    for name, v, hi in (("i", i, rows), ("j", j, cols)):
        bad = np.nonzero((v < 1) | (v > hi))[0]
        if bad.size:
            p = int(bad[0])
            raise DataError(f"{where}: {line(p)}: {name} = {v[p]} is outside 1..{hi}")
    times, inv = np.unique(t, return_inverse=True)
    code = (inv * (rows + 1) + i) * (cols + 1) + j
    order = np.argsort(code, kind="stable")
    repeat = order[1:][code[order][1:] == code[order][:-1]]
    if repeat.size:
        p = int(repeat.min())
        raise DataError(f"{where}: {line(p)}: marker ({i[p]}, {j[p]}) repeated at t = {t[p]:g} s")
    valid = np.all(np.isfinite(xyz), axis=1)
    corner = [(i == 1) & (j == 1), (i == 1) & (j == cols)]
    present = np.zeros((2, len(times)), bool)
    for h in (0, 1):
        if not np.any(corner[h] & valid):
            raise DataError(
                f"{where}: corner (1, {1 if h == 0 else cols}) (hand {h + 1}) has no sample"
            )
        present[h, inv[corner[h] & valid]] = True
    used = present[0] & present[1]
    K = int(used.sum())
    if K < MIN_TIMES:
        raise DataError(
            f"{where}: both corners are present at only {K} time(s), need at least {MIN_TIMES}"
        )
    new_index = np.cumsum(used) - 1
    hands = np.empty((K, 2, 3))
    for h in (0, 1):
        sel = corner[h] & valid & used[inv]
        hands[new_index[inv[sel]], h] = xyz[sel]
    keep = valid & used[inv] & ~corner[0] & ~corner[1]
    order = np.lexsort((j[keep], i[keep], inv[keep]))
    return MarkerData(
        t=times[used],
        hands=hands,
        k=new_index[inv[keep]][order],
        ij=np.column_stack([i[keep], j[keep]])[order].astype(int),
        xyz=xyz[keep][order],
        skipped=int(n - 2 * K - keep.sum()),
        source=where,
        rows=rows,
        cols=cols,
    )


def _column(values: list[str], name: str, path, lines: list[int], missing_ok: bool) -> np.ndarray:
    """Parse one CSV column to floats; empty fields are NaN where ``missing_ok``."""
    try:
        return np.array(values, dtype=float)
    except ValueError:
        pass
    out = np.empty(len(values))
    for p, s in enumerate(values):
        s = s.strip()
        if not s and missing_ok:
            out[p] = math.nan
            continue
        try:
            out[p] = float(s)
        except ValueError:
            what = "empty" if not s else f"not a number ({s!r})"
            raise DataError(f"{path}: line {lines[p]}, column {name}: {what}") from None
    return out


def read_markers(path: str | Path, rows: int, cols: int) -> MarkerData:
    """Read a marker CSV (format in the module docstring).

    Args:
        path: The CSV file.
        rows: m of the cloth's grid.
        cols: n of the cloth's grid.

    Raises:
        DataError: Unreadable or empty file, missing column, unparsable number, NaN ``t``,
            ``i``/``j`` off the grid, repeated sample, corners missing.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet export may carry a BOM
    except OSError as exc:
        raise DataError(f"{path}: cannot read marker file ({exc.strerror})") from None
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if not header or not any(h.strip() for h in header):
        raise DataError(f"{path}: empty marker file")
    header = [h.strip().lower() for h in header]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)} (need t,i,j,x,y,z)")
    where = [header.index(c) for c in COLUMNS]
    v = _fast_columns(text, where, len(header))
    if v is not None:
        lines = list(range(2, len(v["t"]) + 2))
        return _checked(v, lines, path, rows, cols)
    fields: list[list[str]] = []
    lines: list[int] = []
    for row in reader:
        if not row or not any(f.strip() for f in row):
            continue
        if len(row) < len(header):
            raise DataError(
                f"{path}: line {reader.line_num} has {len(row)} fields, header has {len(header)}"
            )
        fields.append([row[c] for c in where])
        lines.append(reader.line_num)
    if not fields:
        raise DataError(f"{path}: no data rows")
    cols_text = list(zip(*fields, strict=True))
    v = {
        name: _column(list(cols_text[c]), name, path, lines, missing_ok=name in "xyz")
        for c, name in enumerate(COLUMNS)
    }
    return _checked(v, lines, path, rows, cols)


def _fast_columns(text: str, where: list[int], width: int) -> dict[str, np.ndarray] | None:
    """The columns by numpy's C parser, or None when anything is unusual.

    Unusual: a blank or short line, an empty field, quotes, text. The careful path then finds
    and names the problem.
    """
    body = text.split("\n", 1)[1] if "\n" in text else ""
    if not body.strip() or "\n\n" in body.rstrip("\n") or '"' in body:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=float, comments=None)
    except ValueError:
        return None
    if data.shape[1] != width:
        return None
    return {name: data[:, c] for name, c in zip(COLUMNS, where, strict=True)}


def _checked(v: dict[str, np.ndarray], lines: list[int], path, rows: int, cols: int):
    """Check parsed columns (finite t, integer i/j, no infinite x/y/z) and group them."""
    for name in ("t", "i", "j"):
        bad = np.nonzero(~np.isfinite(v[name]))[0]
        if bad.size:
            raise DataError(f"{path}: line {lines[bad[0]]}, column {name}: NaN or infinite")
    for name in ("i", "j"):
        bad = np.nonzero(v[name] != np.round(v[name]))[0]
        if bad.size:
            p = int(bad[0])
            raise DataError(
                f"{path}: line {lines[p]}, column {name}: not an integer ({v[name][p]})"
            )
    xyz = np.column_stack([v["x"], v["y"], v["z"]])
    bad = np.nonzero(np.isinf(xyz).any(axis=1))[0]
    if bad.size:
        raise DataError(f"{path}: line {lines[bad[0]]}: infinite x/y/z")
    i, j = v["i"].astype(int), v["j"].astype(int)
    return _group(v["t"], i, j, xyz, rows, cols, str(path), lines)


def _table(t, cloth, joints, where: str) -> np.ndarray:
    """Long-format rows ``(t, i, j, x, y, z)``, shape (K * J, 6), ordered by t, i, j."""
    t = np.asarray(t, float)
    cloth = np.asarray(cloth, float)
    if cloth.ndim != 4 or cloth.shape[0] != len(t) or cloth.shape[3] != 3:
        raise DataError(f"{where}: cloth must be (K, rows, cols, 3) with K = {len(t)} samples")
    _, rows, cols, _ = cloth.shape
    if joints is None:
        ij = np.argwhere(np.ones((rows, cols), bool)) + 1
    else:
        ij = np.array(sorted({(1, 1), (1, cols), *((int(a), int(b)) for a, b in joints)}))
        if np.any(ij < 1) or np.any(ij[:, 0] > rows) or np.any(ij[:, 1] > cols):
            raise DataError(f"{where}: joints must lie within 1..{rows} x 1..{cols}")
    K, J = len(t), len(ij)
    out = np.empty((K, J, 6))
    out[..., 0] = t[:, None]
    out[..., 1:3] = ij[None]
    out[..., 3:] = cloth[:, ij[:, 0] - 1, ij[:, 1] - 1]
    return out.reshape(K * J, 6)


def markers_from_cloth(t, cloth, joints=None, source: str = "<memory>") -> MarkerData:
    """:class:`MarkerData` from a sampled cloth, as if written and read back.

    Args:
        t: Times (s), shape (K,).
        cloth: Joint positions (m), shape (K, rows, cols, 3); NaN marks a missing sample.
        joints: ``(i, j)`` pairs from 1 that carry markers (default all); the corners are
            always included.
        source: A label for messages.
    """
    tab = _table(t, cloth, joints, source)
    rows, cols = np.shape(cloth)[1:3]
    ij = tab[:, 1:3].astype(int)
    return _group(tab[:, 0], ij[:, 0], ij[:, 1], tab[:, 3:], rows, cols, source)


def write_markers(path: str | Path, t, cloth, joints=None) -> None:
    """Write a sampled cloth as a marker CSV (format in the module docstring), atomically.

    Args:
        path: The CSV file.
        t: Times (s), shape (K,).
        cloth: Joint positions (m), shape (K, rows, cols, 3); NaN is written as ``nan`` (a
            missing sample).
        joints: ``(i, j)`` pairs from 1 to write (default all); the corners ``(1, 1)`` and
            ``(1, n)``, the hand trajectories, are always written.
    """
    tab = _table(t, cloth, joints, str(path))
    buf = io.StringIO()
    buf.write(",".join(COLUMNS) + "\n")
    np.savetxt(buf, tab, delimiter=",", fmt=["%.15g", "%d", "%d", "%.10g", "%.10g", "%.10g"])
    atomic_write_text(Path(path), buf.getvalue())


# ---------------------------------------------------------------------------------- fit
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
class _Setup:
    """What the residual needs: hands (model time base) and the observations in the window."""

    hand_t: np.ndarray  # (K,) s, from 0
    hand_r: np.ndarray  # (K, 2, 3) m, smoothed
    smoother: _Smoother | None  # None: smoothing off
    hand_noise_m: float  # estimated sd of the measured hands' noise
    window_s: tuple[float, float]  # file time base
    times: np.ndarray  # (E,) indices into data.t evaluated
    e: np.ndarray  # (P,) index into times of each observation
    ij: np.ndarray  # (P, 2) grid indices from 1
    xyz: np.ndarray  # (P, 3) m
    flat: np.ndarray  # (P,) row of each observation in the cloth reshaped to (E*m*n, 3)

    @property
    def markers(self) -> int:
        """Distinct markers observed."""
        return len(np.unique(self.ij[:, 0] * 100003 + self.ij[:, 1]))

    def subset(self, keep: np.ndarray) -> _Setup:
        """The same with only the observations ``keep`` (P,) bool."""
        return replace(
            self, e=self.e[keep], ij=self.ij[keep], xyz=self.xyz[keep], flat=self.flat[keep]
        )


def _as_model(problem_or_model) -> ClothModel:
    model = getattr(problem_or_model, "cloth", problem_or_model)
    if not isinstance(model, ClothModel):
        raise TypeError("fit_lambda: pass a Problem or a ClothModel")
    return model


def _check_enough(s: _Setup, src: str, what: str) -> None:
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


def _prepare(model: ClothModel, data: MarkerData, window, smooth_s: float, max_times: int):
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
    times = np.unique(data.k[inside[data.k]])
    if len(times) > max_times:
        times = times[np.unique(np.round(np.linspace(0, len(times) - 1, max_times)).astype(int))]
    pos = np.full(len(data.t), -1)
    pos[times] = np.arange(len(times))
    sel = pos[data.k] >= 0
    e, ij = pos[data.k[sel]], data.ij[sel]
    s = _Setup(
        hand_t=hand_t,
        hand_r=hand_r,
        smoother=sm,
        hand_noise_m=noise,
        window_s=(t0, t1),
        times=times,
        e=e,
        ij=ij,
        xyz=data.xyz[sel],
        flat=(e * model.rows + ij[:, 0] - 1) * model.cols + ij[:, 1] - 1,
    )
    _check_enough(s, src, "observed")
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


def _keep(model: ClothModel, s: _Setup, lam: float, sag: float) -> np.ndarray:
    """Observations (P,) whose prediction is well conditioned at (lam, sag)."""
    m = replace(model, lam_s_per_m=float(lam), sag=float(sag))
    ok = well_conditioned(m, s.hand_t[s.times], s.hand_t, s.hand_r, WELL_CONDITIONED)
    return ok.reshape(-1)[s.flat]


def _sumsq(r: np.ndarray) -> float:
    """``r^T r`` without BLAS (its threads spin on a loaded machine, costing milliseconds)."""
    return float(np.einsum("i,i->", r, r))


def _gram(J: np.ndarray) -> np.ndarray:
    """``J^T J``, shape (p, p), without BLAS."""
    return np.einsum("np,nq->pq", J, J)


def _residuals(model: ClothModel, s: _Setup, lam: float, sag: float) -> np.ndarray:
    """``r = c_model - x`` of every observation, flattened, shape (3P,) (m)."""
    m = replace(model, lam_s_per_m=float(lam), sag=float(sag))
    c = m.evaluate(s.hand_t[s.times], s.hand_t, s.hand_r).reshape(-1, 3)
    return (np.take(c, s.flat, axis=0) - s.xyz).ravel()


def _ssr(model: ClothModel, s: _Setup, sag: float, lam: float) -> float:
    """Sum of squared residuals (m^2) at (lam, sag)."""
    return _sumsq(_residuals(model, s, lam, sag))


def _brent(f, a: float, b: float, x0: float, f0: float, maxiter: int = 60):
    """Brent's bounded minimisation of scalar ``f`` on ``[a, b]``, starting at ``x0``.

    Parabolic interpolation through the three best points, falling back to golden-section
    steps; stops when ``x`` is known to within ``1.5e-8 |x| + 1e-12``.
    """
    golden = 0.5 * (3.0 - math.sqrt(5.0))
    x = w = v = x0
    fx = fw = fv = f0
    d = e = 0.0
    for _ in range(maxiter):
        mid = 0.5 * (a + b)
        tol1 = 1.5e-8 * abs(x) + 1e-12
        tol2 = 2.0 * tol1
        if abs(x - mid) <= tol2 - 0.5 * (b - a):
            break
        parabolic = False
        if abs(e) > tol1:
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0:
                p = -p
            q = abs(q)
            if abs(p) < abs(0.5 * q * e) and q * (a - x) < p < q * (b - x):
                e, d = d, p / q
                parabolic = True
                u = x + d
                if u - a < tol2 or b - u < tol2:
                    d = math.copysign(tol1, mid - x)
        if not parabolic:
            e = (a - x) if x >= mid else (b - x)
            d = golden * e
        u = x + (d if abs(d) >= tol1 else math.copysign(tol1, d))
        fu = f(u)
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v in (x, w):
                v, fv = u, fu
    return x, fx


def _jacobian(model, s: _Setup, params, sag0: float, central: bool, r0=None) -> np.ndarray:
    """Finite-difference Jacobian of the residuals in ``params`` = [lam] or [lam, sag]."""

    def res(p):
        return _residuals(model, s, p[0], p[1] if len(p) > 1 else sag0)

    p = np.asarray(params, float)
    steps = [1e-5 * p[0], 1e-5 * max(abs(p[1]), 1.0)] if len(p) > 1 else [1e-5 * p[0]]
    cols = []
    for a, h in enumerate(steps):
        dp = np.zeros_like(p)
        dp[a] = h
        if central:
            cols.append((res(p + dp) - res(p - dp)) / (2 * h))
        else:
            cols.append((res(p + dp) - (res(p) if r0 is None else r0)) / h)
    return np.column_stack(cols)


def _levenberg_marquardt(model, s: _Setup, lam: float, sag: float, bounds, iters: int = 40):
    """Joint least squares in (lambda, kappa), kappa >= 0, lambda within ``bounds``.

    Marquardt's diagonal scaling, forward-difference Jacobians, steps projected on the bounds.
    """
    lo, hi = bounds
    p = np.array([lam, sag])
    r = _residuals(model, s, *p)
    f = _sumsq(r)
    mu = 1e-3
    for _ in range(iters):
        J = _jacobian(model, s, p, sag, central=False, r0=r)
        A, g = _gram(J), np.einsum("np,n->p", J, r)
        d = np.diag(A).copy()
        d[d == 0] = 1.0
        for _ in range(20):
            step = np.linalg.solve(A + mu * np.diag(d), -g)
            q = np.array([np.clip(p[0] + step[0], lo, hi), max(p[1] + step[1], 0.0)])
            rq = _residuals(model, s, *q)
            fq = _sumsq(rq)
            if fq <= f:
                break
            mu *= 4.0
        else:
            break
        moved = np.abs(q - p)
        p, r, f = q, rq, fq
        mu = max(mu / 3.0, 1e-9)
        if np.all(moved <= 1e-9 * (np.abs(p) + 1e-6)):
            break
    return float(p[0]), float(p[1])


def _covariance(J: np.ndarray, r: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Larger of the Gauss-Newton and time-block sandwich variances, shape (p,) (module doc)."""
    N, p = J.shape
    bread = np.linalg.pinv(_gram(J))
    gn = _sumsq(r) / max(N - p, 1) * np.diag(bread)
    _, block = np.unique(e, return_inverse=True)  # consecutive evaluated times, 0..E-1
    B = min(BLOCKS, int(block.max()) + 1)
    block = np.repeat(block * B // (int(block.max()) + 1), 3)
    g = np.zeros((B, p))
    np.add.at(g, block, J * r[:, None])
    meat = np.einsum("bp,bq->pq", g, g) * (B / (B - 1) if B > 1 else 1.0)
    return np.maximum(gn, np.diag(bread @ meat @ bread))


def _hand_variance(model, s: _Setup, J, r, lam: float, sag: float) -> np.ndarray:
    """Variance (p,) of the estimate from the hands' noise: linearised parametric bootstrap.

    Draws ``HAND_DRAWS`` white perturbations ``delta`` of the measured hands with the estimated
    sd (:func:`hand_noise_m`), smooths them as the data were, and maps each through the
    Gauss-Newton step ``dp = -(J^T J)^-1 J^T (r(hands + delta) - r(hands))`` (one model
    evaluation per draw, fixed seed); returns the mean of ``dp^2``.
    """
    if s.hand_noise_m <= 0:
        return np.zeros(J.shape[1])
    rng = np.random.default_rng(0)
    bread = np.linalg.pinv(_gram(J))
    dps = []
    for _ in range(HAND_DRAWS):
        delta = s.hand_noise_m * rng.standard_normal(s.hand_r.shape)
        if s.smoother is not None:
            delta = s.smoother.apply(delta)[0]  # the smoother is linear
        rb = _residuals(model, replace(s, hand_r=s.hand_r + delta), lam, sag)
        dps.append(-bread @ np.einsum("np,n->p", J, rb - r))
    return np.mean(np.square(dps), axis=0)


@dataclass(frozen=True)
class LambdaFit:
    """The identified lambda (and kappa) with its uncertainty.

    Attributes:
        lam: lambda (s/m).
        lam_interval: 95 % interval (lo, hi) (s/m).
        sag: Fitted kappa, or None when not fitted (the model's kappa was used).
        sag_interval: 95 % interval of kappa (lo clipped at 0), or None.
        rms_m: RMS marker distance at the fit, ``sqrt(SSR / P)`` (m).
        grid_lam: Coarse grid of lambda (s/m), shape (G,).
        grid_rms_m: RMS at each grid point (m), shape (G,), over the fitted samples, at the
            final kappa.
        markers_used: Distinct non-corner markers in the fit.
        samples_used: Marker samples ``P`` in the fit.
        samples_excluded: Samples in the window left out as ill-conditioned
            (:func:`well_conditioned` at the fit).
        samples_skipped: Samples skipped on reading (:attr:`MarkerData.skipped`).
        times_used: Time samples evaluated (after subsampling).
        window_s: Fit window (t0, t1) (s, file time base).
        smooth_s: Half-width of the hand smoother (s).
        hand_noise_m: Estimated sd of the measured hands' noise (m).
        method: How the fit and its uncertainty were computed.
        fit_time_s: Wall time of the fit (s).
    """

    lam: float
    lam_interval: tuple[float, float]
    sag: float | None
    sag_interval: tuple[float, float] | None
    rms_m: float
    grid_lam: np.ndarray
    grid_rms_m: np.ndarray
    markers_used: int
    samples_used: int
    samples_excluded: int
    samples_skipped: int
    times_used: int
    window_s: tuple[float, float]
    smooth_s: float
    hand_noise_m: float
    method: str
    fit_time_s: float

    def as_dict(self) -> dict:
        """JSON-ready summary (``lambda.json``)."""
        return {
            "lam": self.lam,
            "lam_interval": list(self.lam_interval),
            "sag": self.sag,
            "sag_interval": None if self.sag_interval is None else list(self.sag_interval),
            "rms_m": self.rms_m,
            "grid": [
                {"lam": float(a), "rms_m": float(b)}
                for a, b in zip(self.grid_lam, self.grid_rms_m, strict=True)
            ],
            "markers_used": self.markers_used,
            "samples_used": self.samples_used,
            "samples_excluded": self.samples_excluded,
            "samples_skipped": self.samples_skipped,
            "times_used": self.times_used,
            "window_s": list(self.window_s),
            "smooth_s": self.smooth_s,
            "hand_noise_m": self.hand_noise_m,
            "uncertainty_method": self.method,
            "fit_time_s": self.fit_time_s,
        }


def fit_lambda(
    problem_or_model,
    data: MarkerData,
    window: tuple[float, float] | None = None,
    fit_sag: bool = False,
    lam_bounds: tuple[float, float] = (0.05, 5.0),
    smooth_s: float = SMOOTH_S,
    max_times: int = MAX_TIMES,
) -> LambdaFit:
    """Fit lambda (s/m), and optionally kappa, to recorded markers (method in the module doc).

    Args:
        problem_or_model: A :class:`~foldopt.problem.Problem` or a
            :class:`~foldopt.cloth.ClothModel`; its grid, link, blend and (unless fitted)
            kappa are used.
        data: The markers (:func:`read_markers`).
        window: Fit window (t0, t1) (s, file time base); default while the hands move.
        fit_sag: Also fit kappa >= 0, jointly with lambda.
        lam_bounds: Search range of lambda (s/m).
        smooth_s: Half-width of the hand smoother (s); 0 turns it off.
        max_times: Most time samples evaluated (an even subset of the window).

    Raises:
        DataError: The data cannot identify lambda (no motion, too few markers or samples).
    """
    start = time.perf_counter()
    model = _as_model(problem_or_model)
    lo, hi = (float(b) for b in lam_bounds)
    if not 0 < lo < hi:
        raise ValueError(f"fit_lambda: lam_bounds must be 0 < lo < hi, got {lam_bounds}")
    every = _prepare(model, data, window, smooth_s, int(max_times))
    grid = np.geomspace(lo, hi, GRID_POINTS)
    sag = float(model.sag)
    if fit_sag:
        # start from the best of a coarse (lambda, kappa) table: the fit with kappa = 0 can sit
        # in a corner (kappa pushed below 0) from which a local method does not escape
        coarse = grid[::2]
        table = np.array([[_ssr(model, every, k, x) for x in coarse] for k in SAG_GRID])
        a, b = np.unravel_index(int(np.argmin(table)), table.shape)
        lam, sag = float(coarse[b]), SAG_GRID[a]
        bracket = (float(coarse[max(b - 1, 0)]), float(coarse[min(b + 1, len(coarse) - 1)]))
    else:
        # squared residual of every observation at every grid point, for any subset later
        sq = np.array([_residuals(model, every, x, sag).reshape(-1, 3) for x in grid])
        sq = np.einsum("gpc,gpc->gp", sq, sq)
        g = int(np.argmin(sq.sum(axis=1)))
        lam = float(grid[g])
        bracket = (float(grid[max(g - 1, 0)]), float(grid[min(g + 1, len(grid) - 1)]))
    # The refinement runs on the well-conditioned samples only, and which samples those are
    # depends on lambda; left free, the estimate can drift to a lambda that simply excludes
    # what it cannot fit (measured on physics data: to the lower bound, most samples dropped).
    # So lambda stays within the bracket the grid found on *all* samples.
    keep = None
    for round_ in range(MASK_ROUNDS):
        now = _keep(model, every, lam, sag)
        if keep is not None and np.array_equal(now, keep):
            break
        keep = now
        s = every.subset(keep)
        _check_enough(s, data.source, "well-conditioned")
        if fit_sag:
            lam, sag = _levenberg_marquardt(model, s, lam, sag, bracket)
            continue
        ssr = partial(_ssr, model, s, sag)
        if round_ == 0:  # within the bracket, from the best grid point in it
            lam, _ = _brent(ssr, bracket[0], bracket[1], lam, ssr(lam))
        else:  # the selection changed a little: refine near the last estimate
            a, b = max(bracket[0], lam / 1.02), min(bracket[1], lam * 1.02)
            lam, _ = _brent(ssr, a, b, lam, ssr(lam))
    # the curve shown and saved: RMS over all samples in the window, the same set at every
    # lambda (the fit's own RMS, `rms_m`, is over the well-conditioned ones)
    grid_ssr = np.array([_ssr(model, every, sag, x) for x in grid]) if fit_sag else sq.sum(axis=1)
    if lam <= lo * (1 + 1e-6) or lam >= hi * (1 - 1e-6):
        warnings.warn(
            f"{data.source}: lambda = {lam:.4g} s/m is at the bound of {lam_bounds}",
            FoldoptWarning,
            stacklevel=2,
        )
    elif any(abs(lam - edge) <= 1e-6 * edge for edge in bracket):
        warnings.warn(
            f"{data.source}: lambda = {lam:.4g} s/m is at the edge of its search bracket "
            f"[{bracket[0]:.4g}, {bracket[1]:.4g}] (the all-sample grid's best cell): on the "
            "well-conditioned samples the fit would leave it, so the model does not describe "
            "these data well and the interval means little",
            FoldoptWarning,
            stacklevel=2,
        )
    params = [lam, sag] if fit_sag else [lam]
    r = _residuals(model, s, lam, sag)
    J = _jacobian(model, s, params, sag, central=True)
    if not np.all(np.diag(_gram(J)) > 0):
        raise DataError(
            f"{data.source}: the fitted markers do not depend on "
            f"{'lambda' if _gram(J)[0, 0] <= 0 else 'kappa'}: it cannot be identified"
        )
    sd = np.sqrt(_covariance(J, r, s.e) + _hand_variance(model, s, J, r, lam, sag))
    P = len(s.xyz)
    method = (
        f"least squares over lambda{' and kappa' if fit_sag else ''} on the well-conditioned "
        f"samples: {GRID_POINTS}-point geometric grid, "
        f"{'Levenberg-Marquardt' if fit_sag else 'Brent refinement'}; 95 % interval "
        "estimate +- 1.96 sd, sd^2 = max(Gauss-Newton s^2 (J^T J)^-1 with s^2 = SSR/(N-p), "
        f"cluster-robust sandwich over {min(BLOCKS, len(s.times))} blocks of consecutive time "
        f"samples) + hand noise ({HAND_DRAWS}-draw linearised parametric bootstrap); J by "
        "central differences; it assumes the model is right, so it is optimistic under model "
        "error"
    )
    return LambdaFit(
        lam=float(lam),
        lam_interval=(float(lam - Z95 * sd[0]), float(lam + Z95 * sd[0])),
        sag=float(sag) if fit_sag else None,
        sag_interval=(max(0.0, float(sag - Z95 * sd[1])), float(sag + Z95 * sd[1]))
        if fit_sag
        else None,
        rms_m=math.sqrt(_sumsq(r) / P),
        grid_lam=grid,
        grid_rms_m=np.sqrt(grid_ssr / len(every.xyz)),
        markers_used=s.markers,
        samples_used=P,
        samples_excluded=len(every.xyz) - P,
        samples_skipped=data.skipped,
        times_used=len(s.times),
        window_s=s.window_s,
        smooth_s=float(smooth_s),
        hand_noise_m=s.hand_noise_m,
        method=method,
        fit_time_s=time.perf_counter() - start,
    )


# ---------------------------------------------------------------------------------- output
def plot_fit(fit: LambdaFit, data: MarkerData, model, path: str | Path, count: int = 4) -> None:
    """Figure of a fit: RMS against lambda, and model against data in side view (x-z).

    The side views show the model at the fit (hand 1's column as a line, the other joints as
    dots), the markers fitted and those left out as ill-conditioned, and the hands.

    Args:
        fit: The fit.
        data: The markers it was fitted to.
        model: The Problem or ClothModel it was fitted with.
        path: PNG file.
        count: Instants shown in side view, spread over the window.
    """
    from .plots import _plt, _save

    model = _as_model(model)
    s = _prepare(model, data, fit.window_s, fit.smooth_s, len(data.t))
    sag = fit.sag if fit.sag is not None else model.sag
    show = s.times[np.unique(np.linspace(0, len(s.times) - 1, count).round().astype(int))]
    t_show = s.hand_t[show]
    m = replace(model, lam_s_per_m=fit.lam, sag=float(sag))
    cloth = m.evaluate(t_show, s.hand_t, s.hand_r)
    ok = well_conditioned(m, t_show, s.hand_t, s.hand_r)
    plt = _plt()
    fig, axes = plt.subplots(1, 1 + len(show), figsize=(4.2 + 3.0 * len(show), 3.6))
    ax = axes[0]
    ax.semilogx(fit.grid_lam, fit.grid_rms_m * 1000, ".-", color="tab:blue", label="grid")
    ax.axvspan(*fit.lam_interval, color="tab:orange", alpha=0.3, label="95 % interval")
    ax.axvline(fit.lam, color="tab:orange", label=f"lambda = {fit.lam:.4g} s/m")
    ax.set_xlabel("lambda (s/m)")
    ax.set_ylabel("RMS marker error (mm)")
    ax.set_title(f"RMS at the fit {fit.rms_m * 1000:.2f} mm", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    for ax, k, c, good in zip(axes[1:], show, cloth, ok, strict=True):
        obs = np.nonzero(data.k == k)[0]
        used = good[data.ij[obs, 0] - 1, data.ij[obs, 1] - 1]
        ax.plot(c[..., 0].ravel(), c[..., 2].ravel(), ".", color="tab:blue", ms=1.5, alpha=0.25)
        ax.plot(c[:, 0, 0], c[:, 0, 2], "-", color="tab:blue", lw=1, label="model")
        for sel, color, label in ((used, "tab:red", "data"), (~used, "grey", "left out")):
            x = data.xyz[obs[sel]]
            ax.plot(x[:, 0], x[:, 2], "x", color=color, ms=3, label=label)
        ax.plot(data.hands[k, :, 0], data.hands[k, :, 2], "ko", ms=5)
        ax.set_title(f"t = {data.t[k]:.3f} s", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[1].set_ylabel("z (m)")
    axes[1].legend(fontsize=7)
    fig.suptitle(
        f"lambda fit, {Path(data.source).name}: model (blue), markers fitted (red) and left out "
        "as ill-conditioned (grey)",
        fontsize=10,
    )
    fig.tight_layout()
    _save(fig, Path(path))


def fit_lambda_to_folder(
    data_path: str | Path,
    problem_path: str | Path,
    out_dir: str | Path,
    window: tuple[float, float] | None = None,
    fit_sag: bool = False,
) -> LambdaFit:
    """``foldopt fit-lambda``: fit lambda to a marker CSV; write ``lambda.json`` and a figure.

    Both files go into ``out_dir`` only if everything succeeds (staged).

    Raises:
        ProblemError: The problem file is bad.
        DataError: The marker file is bad or cannot identify lambda.
    """
    from .problem import load_problem

    problem = load_problem(problem_path)
    data = read_markers(data_path, problem.cloth.rows, problem.cloth.cols)
    fit = fit_lambda(problem, data, window=window, fit_sag=fit_sag)
    summary = {"data": str(data_path), "problem": str(problem_path), **fit.as_dict()}
    with staged_output(Path(out_dir)) as stage:
        write_json(stage / "lambda.json", summary)
        plot_fit(fit, data, problem, stage / "lambda_fit.png")
    return fit


# ---------------------------------------------------------------------------------- bench
def synthetic_trial(
    model: ClothModel,
    noise_m: float = 0.0,
    duration_s: float = 0.4,
    rate_hz: float = 1000.0,
    hold_s: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A model-made trial: hands up 0.3 m and back 0.2 m, min-jerk, then held.

    Returns:
        Times (s), shape (K,), and the cloth with Gaussian noise of ``noise_m`` (m) on every
        coordinate (corners included), shape (K, rows, cols, 3).
    """
    t = np.arange(round((duration_s + hold_s) * rate_hz) + 1) / rate_hz
    u = np.clip(t / duration_s, 0.0, 1.0)
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    hands = np.zeros((len(t), 2, 3))
    hands[:, 1, 1] = (model.cols - 1) * model.link_m
    hands[..., 0] -= 0.2 * mj[:, None]
    hands[..., 2] += 0.3 * mj[:, None]
    cloth = model.evaluate(t, t, hands)
    rng = np.random.default_rng(seed)
    return t, cloth + noise_m * rng.standard_normal(cloth.shape)


def bench_fit_lambda(repeat: int = 5) -> float:
    """Median wall time (s) of :func:`fit_lambda` on a 20 x 20, 0.4 s, 1 kHz trial.

    :func:`synthetic_trial` with lambda = 1 s/m, a 0.1 s hold after the motion (the default
    window leaves it out), every joint a marker, 0.5 mm noise on all of them (hands too). The
    data are built in memory; reading a file is not timed.
    """
    import statistics

    model = ClothModel(rows=20, cols=20, link_m=0.02, lam_s_per_m=1.0)
    t, cloth = synthetic_trial(model, noise_m=5e-4, hold_s=0.1)
    data = markers_from_cloth(t, cloth, source="<bench>")
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fit_lambda(model, data)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)
