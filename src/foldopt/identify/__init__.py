"""Identify the cloth from recorded markers: the model's lambda (and optionally its gravity gain
kappa), and the physics cloth's ``[physics]`` parameters.

Modules: ``markers`` (the marker file format), ``prepare`` (smoothing, motion window and
onset, choice of samples), ``fit`` (the fit of lambda, with SciPy), ``uncertainty`` (its
covariance).
The figure of a fit is :func:`foldopt.plots.lambda_fit`, the ``foldopt fit-lambda`` folder job
:func:`foldopt.api.fit_lambda_to_folder`; ``synthetic`` makes trials with the model (a known
truth to try a fit on).

The sub-package ``physics`` (``foldopt fit-physics``, :func:`fit_physics`) calibrates the
``[physics]`` cloth (drag, stiffnesses, damping, mass) on the same marker files: a least-squares
fit of physics runs driven by the recorded hands, its intervals from the same ``uncertainty``
module; its method is in :mod:`foldopt.identify.physics`.

Time base: the model needs ``t = 0`` at the start of the motion (its history before ``t = 0``
is the cloth hanging at rest, ``docs/model.md``), so the model sees ``t - t_first``, the first used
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
   RMS jump with lambda and amplify the hands' noise (``docs/model.md``: 0.5 mm of hand noise, up
   to 32 mm of chain), so a sample is left out when, on its joint's chain from the hand, a raw
   point lies within ``WELL_CONDITIONED`` (0.5) link lengths of its predecessor. The selection
   is made at the current estimate and the fit repeated until it no longer changes (at most
   ``MASK_ROUNDS``).
5. ``lambda`` minimises ``RMS = sqrt(sum_p |r_p|^2 / P)``: a geometric grid of
   ``GRID_POINTS`` over ``lam_bounds`` (on all samples, to find the basin), then
   ``scipy.optimize.minimize_scalar(method="bounded")`` (Brent's bounded method) between the
   grid neighbours of the best grid point. With ``fit_sag`` the start is the best of a coarse
   table over lambda and ``SAG_GRID`` and ``(lambda, kappa)`` are refined jointly by
   ``scipy.optimize.least_squares`` (trust-region reflective, finite-difference Jacobian,
   bounds ``kappa >= 0`` and that bracket of lambda).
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

from .fit import GRID_POINTS, MASK_ROUNDS, MAX_TIMES, SAG_GRID, LambdaFit, fit_lambda
from .markers import COLUMNS, MIN_TIMES, MarkerData, markers_from_cloth, read_markers, write_markers
from .physics import PhysicsFit, fit_physics, prepare_trial
from .prepare import (
    MIN_MARKERS,
    MOTION_FRACTION,
    NOISE_SIGMAS,
    SMOOTH_S,
    WELL_CONDITIONED,
    hand_noise_m,
    motion_onset,
    motion_window,
    smooth_trajectory,
    well_conditioned,
)
from .synthetic import synthetic_trial
from .uncertainty import BLOCKS, HAND_DRAWS, Z95

__all__ = [
    "BLOCKS",
    "COLUMNS",
    "GRID_POINTS",
    "HAND_DRAWS",
    "MASK_ROUNDS",
    "MAX_TIMES",
    "MIN_MARKERS",
    "MIN_TIMES",
    "MOTION_FRACTION",
    "NOISE_SIGMAS",
    "SAG_GRID",
    "SMOOTH_S",
    "WELL_CONDITIONED",
    "Z95",
    "LambdaFit",
    "MarkerData",
    "PhysicsFit",
    "fit_lambda",
    "fit_physics",
    "hand_noise_m",
    "markers_from_cloth",
    "motion_onset",
    "motion_window",
    "prepare_trial",
    "read_markers",
    "smooth_trajectory",
    "synthetic_trial",
    "well_conditioned",
    "write_markers",
]
