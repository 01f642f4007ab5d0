"""Calibrate the ``[physics]`` cloth on recorded trials: ``foldopt fit-physics``.

A fold found on the physics cloth is worth as much as that cloth resembles the user's. This
package finds the ``[physics]`` parameters (by default ``drag_normal``, ``membrane_stiffness``,
``bending_stiffness`` and ``damping``; ``mass`` only when asked, a scale weighs a cloth) that
make the physics reproduce recorded trials in the markers format of ``fit-lambda``
(:mod:`foldopt.identify.markers`).

Method (:func:`fit_physics`):

1. Each trial is read as ``fit-lambda`` reads it (same checks; NaN and gaps skipped). Its hands,
   the grasped corners ``(1, 1)`` and ``(1, n)``, are smoothed by the local cubic smoother of
   ``fit-lambda`` (:func:`~foldopt.identify.smooth_trajectory`, half-width ``smooth_s``,
   default 10 ms) and drive the physics from the trial's first sample (``t = 0``), the cloth
   settled with its corners at the hands' first position. A trial whose hands do not move
   (:func:`~foldopt.identify.motion_window`, or less than one link of travel) is a
   :class:`~foldopt.errors.DataError`. The physics is very sensitive to hand-path errors (8 x 8
   cloth, 0.4 s swing: 1 mm of hand noise smoothed over 10 / 30 ms moves the cloth by 4.4 / 1.6
   mm RMS, more than a 40 % change of the membrane does), so hand noise above
   :data:`HAND_NOISE_WARN_M` (:func:`~foldopt.identify.hand_noise_m`) is a
   :class:`~foldopt.errors.FoldoptWarning`: the fit is then biased, its intervals too narrow.
2. Residuals: every present non-corner marker sample minus the physics joint at the recorded
   time (the physics samples, at the trial's median sample step, linearly interpolated onto the
   recorded times); the trials' residuals are concatenated. The RMS of a trial is
   ``sqrt(sum_p |r_p|^2 / P)`` over its ``P`` marker samples.
3. Search: ``scipy.optimize.least_squares`` (trust-region reflective) on the natural logarithm
   of each fitted parameter within :data:`BOUNDS`, from the problem's ``[physics]`` values
   (clipped into the bounds). Its Jacobian is by forward differences of :data:`FD_STEP` in the
   log parameters, all columns of all trials as one batch of physics runs (on a
   :class:`foldopt.execution.Runner`: in this process, or in parallel on Dask). The search stops
   at SciPy's tolerances or when the run budget is spent (then at the best point evaluated).
   A run that diverges counts as a residual of :data:`DIVERGED_M` per coordinate.
   Continuation (:data:`STAGES`): the search first fits the trials' first halves (hands and
   markers up to half the duration), then the whole trials from there. The cloth's response
   to the parameters grows ever more nonlinear with time (wrinkles, the fold's whip), and a
   search on the whole trial can stop in a local minimum (a 0.3 s swing, 8 x 8 cloth: 1716 N/m
   for 1200, RMS 3.0 mm for 1.73 mm of noise; with the continuation 1200 N/m and 1.73 mm).
4. Uncertainty at the optimum, from a central-difference Jacobian ``J`` (step
   :data:`SD_STEP` in the log parameters, one batch), in two parts:

   - *statistical*: the larger of the Gauss-Newton ``s^2 (J^T J)^-1`` (``s^2 = SSR / (N - p)``)
     and the time-block cluster-robust sandwich of ``fit-lambda``
     (:func:`foldopt.identify.uncertainty.marker_variance`). It takes the physics as a smooth
     function of the parameters, which it is not:
   - *chaos*: the cloth amplifies any difference of its state (docs/physics.md, "Error
     budget"), and a parameter changes the settled state, so the residuals carry a part that
     is not a smooth function of the parameters; the least-squares surface is rough on the
     scale of the fit's own precision, and the search stops somewhere on its floor (notebook
     06: a sum of squares
     0.4 % above the truth's, 0.2-0.9 % from the true values, while the statistical sd is
     0.01-0.16 %; Gauss-Newton steps from there do not get nearer). So the trials are run again at
     the optimum from :data:`CHAOS_MEMBERS` settled states perturbed by
     :data:`CHAOS_PERTURB_M` (the ensembles' perturbation), and the parameter shift that
     explains each run's change of the residuals, ``J^+ (r_k - r)``, gives the chaos sd: their
     RMS over the runs. That is the spread between two chaotic outcomes (a perturbed run's and
     the fit's), which is what separates a fit from the truth: the data are one outcome at the
     true values, the fit's runs another at its own. From 4 runs it is a rough figure (its
     relative error is about 35 %); a member whose run diverges is left out (none left: the
     chaos sd is infinite, the parameter not identified).

   The total sd is the root sum of squares of both; the 95 % interval is
   ``exp(log x +- 1.96 sd)``, clipped to the bounds. It leaves out the hands' noise, which the
   smoother reduces.
5. Identifiability: a parameter is *identified* when its 95 % interval lies within a factor
   :data:`IDENTIFIED_FACTOR` of the estimate and the estimate is not on a search bound. A
   parameter the markers do not depend on (``J``'s column zero, e.g. the drag in a vacuum, or
   too small for the noise, e.g. the drag of a motion that never moves the cloth face-on) gets
   an infinite sd, the whole bound range as its interval, and ``identified = False``: the data
   do not tell it, keep your own value.
"""

from .fit import fit_physics
from .parameters import (
    BOUNDS,
    CHAOS_MEMBERS,
    CHAOS_PERTURB_M,
    DEFAULT_BUDGET,
    DEFAULT_FIT,
    DIVERGED_M,
    FD_STEP,
    IDENTIFIED_FACTOR,
    KEYS,
    SD_STEP,
    STAGES,
)
from .result import METHOD, PhysicsFit
from .trial import HAND_NOISE_WARN_M, Trial, prepare_trial

__all__ = [
    "BOUNDS",
    "CHAOS_MEMBERS",
    "CHAOS_PERTURB_M",
    "DEFAULT_BUDGET",
    "DEFAULT_FIT",
    "DIVERGED_M",
    "FD_STEP",
    "HAND_NOISE_WARN_M",
    "IDENTIFIED_FACTOR",
    "KEYS",
    "METHOD",
    "SD_STEP",
    "STAGES",
    "PhysicsFit",
    "Trial",
    "fit_physics",
    "prepare_trial",
]
