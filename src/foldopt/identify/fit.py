"""The fit of lambda (and optionally kappa) to prepared markers, with SciPy's optimisers.

Steps 3-6 of the method (:mod:`foldopt.identify`): ``lambda`` minimises
``RMS = sqrt(sum_p |r_p|^2 / P)`` over the well-conditioned samples; a geometric grid of
:data:`GRID_POINTS` over ``lam_bounds`` (on all samples, to find the basin), then
``scipy.optimize.minimize_scalar(method="bounded")`` (Brent's bounded method) between the grid
neighbours of the best grid point. With ``fit_sag`` the start is the best of a coarse table over
lambda and :data:`SAG_GRID`, and ``(lambda, kappa)`` are refined jointly by
``scipy.optimize.least_squares`` (trust-region reflective, bounds ``kappa >= 0`` and the
lambda bracket, finite-difference Jacobian).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from ..cloth import ClothModel
from ..errors import DataError, FoldoptWarning, SolverError
from . import uncertainty as unc
from .markers import MarkerData
from .prepare import (
    SMOOTH_S,
    Setup,
    as_model,
    check_enough,
    conditioned_samples,
    prepare,
    residuals,
)

MAX_TIMES = 150  #: default most time samples the fit evaluates
GRID_POINTS = 17  #: points of the coarse lambda grid
SAG_GRID = (0.0, 0.02, 0.05, 0.13, 0.32, 0.8, 2.0)  #: kappa of the coarse table (fit_sag)
MASK_ROUNDS = 3  #: most rounds of refit and re-selection of the well-conditioned samples
#: absolute part of the bounded Brent tolerance (s/m): SciPy stops when lambda is known to
#: ``1.5e-8 |lambda| + XATOL / 3``, so the relative part dominates (as in the hand-written
#: Brent it replaces, ``1.5e-8 |lambda| + 1e-12``)
XATOL = 3e-12
#: relative finite-difference step of least_squares: steps over the kinks the hands' linear
#: interpolation puts into the model (one per hand sample)
DIFF_STEP = 1e-5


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
        prepared: What the fit was made from (:func:`~foldopt.identify.prepare.prepare`): the
            smoothed hands on the model's clock and every observation in the window (the
            figure, :func:`foldopt.plots.lambda_fit`, shows them); not in :meth:`as_dict`.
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
    prepared: Setup = field(repr=False, compare=False)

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


def _ssr(model: ClothModel, s: Setup, sag: float, lam: float) -> float:
    """Sum of squared residuals (m^2) at (lam, sag)."""
    return unc.sumsq(residuals(model, s, lam, sag))


def _bounded_min(f, a: float, b: float, where: str) -> float:
    """``argmin f`` on ``[a, b]`` by SciPy's bounded Brent; SolverError if it does not converge."""
    res = minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": XATOL})
    if not res.success:
        raise SolverError(f"{where}: lambda search on [{a:.4g}, {b:.4g}] failed: {res.message}")
    return float(res.x)


def _joint_fit(model, s: Setup, lam: float, sag: float, bracket, where: str):
    """Least squares in (lambda, kappa), kappa >= 0, lambda within ``bracket`` (SciPy TRF)."""
    res = least_squares(
        lambda p: residuals(model, s, p[0], p[1]),
        [lam, sag],
        bounds=([bracket[0], 0.0], [bracket[1], np.inf]),
        method="trf",
        x_scale="jac",
        diff_step=DIFF_STEP,
    )
    if res.status <= 0:
        raise SolverError(f"{where}: joint fit of lambda and kappa failed: {res.message}")
    return float(res.x[0]), float(res.x[1])


def _start(model: ClothModel, every: Setup, grid: np.ndarray, fit_sag: bool):
    """Starting point, its bracket, and the grid's SSR over all samples (step 5).

    Returns:
        lambda (s/m), kappa, the bracket (lo, hi) (s/m) and the SSR (m^2) at each grid point
        (None with ``fit_sag``: computed later at the final kappa).
    """
    sag = float(model.sag)
    if fit_sag:
        # start from the best of a coarse (lambda, kappa) table: the fit with kappa = 0 can sit
        # in a corner (kappa pushed below 0) from which a local method does not escape
        coarse = grid[::2]
        table = np.array([[_ssr(model, every, k, x) for x in coarse] for k in SAG_GRID])
        a, b = (int(k) for k in np.unravel_index(int(np.argmin(table)), table.shape))
        bracket = (float(coarse[max(b - 1, 0)]), float(coarse[min(b + 1, len(coarse) - 1)]))
        return float(coarse[b]), SAG_GRID[a], bracket, None
    # squared residual of every observation at every grid point
    sq = np.array([residuals(model, every, x, sag).reshape(-1, 3) for x in grid])
    grid_ssr = np.einsum("gpc,gpc->g", sq, sq)
    g = int(np.argmin(grid_ssr))
    bracket = (float(grid[max(g - 1, 0)]), float(grid[min(g + 1, len(grid) - 1)]))
    return float(grid[g]), sag, bracket, grid_ssr


def _refine(model, every: Setup, lam, sag, bracket, fit_sag: bool, where: str):
    """Refit on the well-conditioned samples until their selection settles (steps 4-5).

    The selection depends on lambda; left free, the estimate can drift to a lambda that simply
    excludes what it cannot fit (measured on physics data: to the lower bound, most samples
    dropped). So lambda stays within the bracket the grid found on *all* samples.

    Returns:
        lambda (s/m), kappa, and the well-conditioned observations fitted.
    """
    keep = None
    for round_ in range(MASK_ROUNDS):
        now = conditioned_samples(model, every, lam, sag)
        if keep is not None and np.array_equal(now, keep):
            break
        keep = now
        s = every.subset(keep)
        check_enough(s, where, "well-conditioned")
        if fit_sag:
            lam, sag = _joint_fit(model, s, lam, sag, bracket, where)
        elif round_ == 0:  # within the bracket
            lam = _bounded_min(partial(_ssr, model, s, sag), bracket[0], bracket[1], where)
        else:  # the selection changed a little: refine near the last estimate
            a, b = max(bracket[0], lam / 1.02), min(bracket[1], lam * 1.02)
            lam = _bounded_min(partial(_ssr, model, s, sag), a, b, where)
    return lam, sag, s


def _warn_at_edges(lam: float, lam_bounds, bracket, where: str) -> None:
    """FoldoptWarning when lambda ends on ``lam_bounds`` or on its bracket's edge."""
    lo, hi = lam_bounds
    if lam <= lo * (1 + 1e-6) or lam >= hi * (1 - 1e-6):
        warnings.warn(
            f"{where}: lambda = {lam:.4g} s/m is at the bound of {tuple(lam_bounds)}",
            FoldoptWarning,
            stacklevel=3,
        )
    elif any(abs(lam - edge) <= 1e-6 * edge for edge in bracket):
        warnings.warn(
            f"{where}: lambda = {lam:.4g} s/m is at the edge of its search bracket "
            f"[{bracket[0]:.4g}, {bracket[1]:.4g}] (the all-sample grid's best cell): on the "
            "well-conditioned samples the fit would leave it, so the model does not describe "
            "these data well and the interval means little",
            FoldoptWarning,
            stacklevel=3,
        )


def _sd(model, s: Setup, lam: float, sag: float, fit_sag: bool, where: str):
    """sd of the fitted parameters (step 6, :mod:`~foldopt.identify.uncertainty`), residuals."""

    def res(p):
        return residuals(model, s, p[0], p[1] if fit_sag else sag)

    r = res([lam, sag])
    J = unc.central_jacobian(res, [lam, sag] if fit_sag else [lam])
    A = unc.gram(J)
    if not np.all(np.diag(A) > 0):
        raise DataError(
            f"{where}: the fitted markers do not depend on "
            f"{'lambda' if A[0, 0] <= 0 else 'kappa'}: it cannot be identified"
        )
    smoother = s.smoother
    smooth = None if smoother is None else (lambda d: smoother.apply(d)[0])
    var = unc.marker_variance(J, r, s.e) + unc.hand_variance(
        lambda hands: residuals(model, s, lam, sag, hand_r=hands),
        J,
        r,
        s.hand_r,
        s.hand_noise_m,
        smooth,
    )
    return np.sqrt(var), r


def _method(fit_sag: bool, blocks: int) -> str:
    return (
        f"least squares over lambda{' and kappa' if fit_sag else ''} on the well-conditioned "
        f"samples: {GRID_POINTS}-point geometric grid, then "
        + (
            "scipy least_squares (trust-region reflective, kappa >= 0)"
            if fit_sag
            else "scipy minimize_scalar (bounded Brent)"
        )
        + "; 95 % interval estimate +- 1.96 sd, sd^2 = max(Gauss-Newton s^2 (J^T J)^-1 with "
        f"s^2 = SSR/(N-p), cluster-robust sandwich over {blocks} blocks of consecutive time "
        f"samples) + hand noise ({unc.HAND_DRAWS}-draw linearised parametric bootstrap); J by "
        "central differences; it assumes the model is right, so it is optimistic under model "
        "error"
    )


def fit_lambda(
    problem_or_model,
    data: MarkerData,
    window: tuple[float, float] | None = None,
    fit_sag: bool = False,
    lam_bounds: tuple[float, float] = (0.05, 5.0),
    smooth_s: float = SMOOTH_S,
    max_times: int = MAX_TIMES,
) -> LambdaFit:
    """Fit lambda (s/m), and optionally kappa, to recorded markers (method in the package doc).

    Args:
        problem_or_model: A :class:`~foldopt.problem.Problem` or a
            :class:`~foldopt.cloth.ClothModel`; its grid, link, blend and (unless fitted)
            kappa are used.
        data: The markers (:func:`~foldopt.identify.read_markers`).
        window: Fit window (t0, t1) (s, file time base); default while the hands move.
        fit_sag: Also fit kappa >= 0, jointly with lambda.
        lam_bounds: Search range of lambda (s/m).
        smooth_s: Half-width of the hand smoother (s); 0 turns it off.
        max_times: Most time samples evaluated (an even subset of the window).

    Raises:
        DataError: The data cannot identify lambda (no motion, too few markers or samples).
        SolverError: SciPy's optimiser did not converge.
    """
    start = time.perf_counter()
    model = as_model(problem_or_model)
    lo, hi = (float(b) for b in lam_bounds)
    if not 0 < lo < hi:
        raise ValueError(f"fit_lambda: lam_bounds must be 0 < lo < hi, got {lam_bounds}")
    every = prepare(model, data, window, smooth_s, int(max_times))
    grid = np.geomspace(lo, hi, GRID_POINTS)
    lam, sag, bracket, grid_ssr = _start(model, every, grid, fit_sag)
    lam, sag, s = _refine(model, every, lam, sag, bracket, fit_sag, data.source)
    if grid_ssr is None:
        # the curve shown and saved: RMS over all samples in the window, the same set at every
        # lambda (the fit's own RMS, `rms_m`, is over the well-conditioned ones)
        grid_ssr = np.array([_ssr(model, every, sag, x) for x in grid])
    _warn_at_edges(lam, (lo, hi), bracket, data.source)
    sd, r = _sd(model, s, lam, sag, fit_sag, data.source)
    P = len(s.xyz)
    return LambdaFit(
        lam=float(lam),
        lam_interval=unc.interval(lam, sd[0]),
        sag=float(sag) if fit_sag else None,
        sag_interval=(max(0.0, unc.interval(sag, sd[1])[0]), unc.interval(sag, sd[1])[1])
        if fit_sag
        else None,
        rms_m=math.sqrt(unc.sumsq(r) / P),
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
        method=_method(fit_sag, min(unc.BLOCKS, len(s.times))),
        fit_time_s=time.perf_counter() - start,
        prepared=every,
    )
