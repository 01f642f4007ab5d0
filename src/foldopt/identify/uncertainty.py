"""Uncertainty of the fitted parameters: Gauss-Newton, cluster-robust sandwich, hand bootstrap.

Step 6 of the method (:mod:`foldopt.identify`). At the optimum, from the Jacobian ``J`` of the
``N = 3P`` scalar residuals (m, central differences) in the ``p`` fitted parameters
(``lambda`` in s/m, ``kappa`` dimensionless), the variance of the estimate is the sum of

- marker noise: the larger of the Gauss-Newton covariance ``s^2 (J^T J)^-1``,
  ``s^2 = SSR / (N - p)``, and a cluster-robust sandwich
  ``(J^T J)^-1 (sum_b J_b^T r_b r_b^T J_b) (J^T J)^-1 B / (B - 1)`` over ``B`` (:data:`BLOCKS`)
  blocks of consecutive time samples (residuals correlated within a block);
- hand noise, which moves every later prediction and so is correlated over the whole trial:
  a linearised parametric bootstrap, :data:`HAND_DRAWS` draws of white noise with the
  estimated sd, smoothed like the data and mapped through the Gauss-Newton step
  ``dp = -(J^T J)^-1 J^T (r(hands + delta) - r(hands))`` (fixed seed).

The 95 % interval is ``estimate +- 1.96 sd``. It takes the model as right: on model-made data
it covers the truth as it should, on real data (residuals dominated by model error correlated
across the trial) it is optimistic.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

BLOCKS = 20  #: time blocks of the cluster-robust covariance
HAND_DRAWS = 20  #: draws of the hands' noise in the linearised bootstrap
Z95 = 1.959964  #: two-sided 95 % quantile of the standard normal
REL_STEP = 1e-5  #: relative step of the central differences (s/m for lambda; kappa: >= 1e-5)


def sumsq(r: np.ndarray) -> float:
    """``r^T r`` without BLAS (its threads spin on a loaded machine, costing milliseconds)."""
    return float(np.einsum("i,i->", r, r))


def gram(J: np.ndarray) -> np.ndarray:
    """``J^T J``, shape (p, p), without BLAS."""
    return np.einsum("np,nq->pq", J, J)


def central_jacobian(res: Callable, params, steps=None, *, batched: bool = False) -> np.ndarray:
    """Central-difference Jacobian of ``res(p)`` (N,), shape (N, p).

    The residuals are evaluated at ``p + h_a e_a`` and ``p - h_a e_a`` for each parameter ``a``
    in turn, in that order.

    Args:
        res: The residuals (N,) at a parameter vector; with ``batched``, the list of residual
            vectors of a list of parameter vectors, all the points in one call (fit-physics:
            one batch of physics runs).
        params: Where, shape (p,).
        steps: The step ``h_a`` of each parameter (one number: the same for all). Default
            ``REL_STEP lambda`` for ``p[0] = lambda`` and ``REL_STEP max(|kappa|, 1)`` for
            ``p[1] = kappa``: large enough to step over the kinks the hands' linear
            interpolation puts into the model (a kink per hand sample), small enough for a
            smooth optimum.
        batched: Whether ``res`` takes the list of all points.
    """
    p = np.asarray(params, float)
    if steps is None:
        steps = [REL_STEP * p[0]] + [REL_STEP * max(abs(x), 1.0) for x in p[1:]]
    else:
        steps = np.broadcast_to(np.asarray(steps, float), p.shape)
    points = []
    for a, h in enumerate(steps):
        dp = np.zeros_like(p)
        dp[a] = h
        points += [p + dp, p - dp]
    values = res(points) if batched else [res(x) for x in points]
    return np.column_stack(
        [(values[2 * a] - values[2 * a + 1]) / (2 * h) for a, h in enumerate(steps)]
    )


def marker_variance(J: np.ndarray, r: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Larger of the Gauss-Newton and time-block sandwich variances, shape (p,).

    Args:
        J: Jacobian of the residuals (m per unit parameter), shape (N, p), N = 3P.
        r: Residuals (m), shape (N,).
        e: Evaluated time index of each of the P observations, shape (P,).
    """
    N, p = J.shape
    bread = np.linalg.pinv(gram(J))
    gn = sumsq(r) / max(N - p, 1) * np.diag(bread)
    _, block = np.unique(e, return_inverse=True)  # consecutive evaluated times, 0..E-1
    B = min(BLOCKS, int(block.max()) + 1)
    block = np.repeat(block * B // (int(block.max()) + 1), 3)
    g = np.zeros((B, p))
    np.add.at(g, block, J * r[:, None])
    meat = np.einsum("bp,bq->pq", g, g) * (B / (B - 1) if B > 1 else 1.0)
    return np.maximum(gn, np.diag(bread @ meat @ bread))


def hand_variance(
    res_with_hands: Callable[[np.ndarray], np.ndarray],
    J: np.ndarray,
    r: np.ndarray,
    hand_r: np.ndarray,
    noise_m: float,
    smooth: Callable[[np.ndarray], np.ndarray] | None,
) -> np.ndarray:
    """Variance (p,) of the estimate from the hands' noise: linearised parametric bootstrap.

    Draws :data:`HAND_DRAWS` white perturbations ``delta`` (sd ``noise_m``, m) of the hands,
    smooths them as the data were (the smoother is linear), and maps each through the
    Gauss-Newton step ``dp = -(J^T J)^-1 J^T (r(hands + delta) - r(hands))`` (one model
    evaluation per draw, fixed seed); returns the mean of ``dp^2``.

    Args:
        res_with_hands: Residuals (N,) at the estimate for given (smoothed) hands (S, 2, 3).
        J: Jacobian (N, p) at the estimate.
        r: Residuals (N,) at the estimate with the hands as fitted.
        hand_r: The hands as fitted (m), shape (S, 2, 3).
        noise_m: Estimated sd of the measured hands' noise (m); 0 gives 0.
        smooth: The smoother applied to the measured hands, or None.
    """
    if noise_m <= 0:
        return np.zeros(J.shape[1])
    rng = np.random.default_rng(0)
    bread = np.linalg.pinv(gram(J))
    dps = []
    for _ in range(HAND_DRAWS):
        delta = noise_m * rng.standard_normal(hand_r.shape)
        if smooth is not None:
            delta = smooth(delta)
        rb = res_with_hands(hand_r + delta)
        dps.append(-bread @ np.einsum("np,n->p", J, rb - r))
    return np.mean(np.square(dps), axis=0)


def interval(estimate: float, sd: float) -> tuple[float, float]:
    """The 95 % interval ``estimate +- 1.96 sd``."""
    return float(estimate - Z95 * sd), float(estimate + Z95 * sd)
