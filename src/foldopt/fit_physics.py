"""Calibrate the ``[physics]`` cloth on recorded trials: ``foldopt fit-physics`` (issue #13).

A fold found on the physics cloth is worth as much as that cloth resembles the user's. This
module finds the ``[physics]`` parameters (by default ``drag_normal``, ``membrane_stiffness``,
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
   - *chaos*: the cloth amplifies any difference of its state (README, "Error budget"), and a
     parameter changes the settled state, so the residuals carry a part that is not a smooth
     function of the parameters; the least-squares surface is rough on the scale of the fit's
     own precision, and the search stops somewhere on its floor (notebook 06: a sum of squares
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

from __future__ import annotations

import contextlib
import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import DataError, FoldoptError, FoldoptWarning, SolverError
from .execution.jobs import DEFAULT_PERTURB_M
from .identify import (
    MIN_MARKERS,
    SMOOTH_S,
    MarkerData,
    hand_noise_m,
    motion_window,
    smooth_trajectory,
)
from .identify import uncertainty as unc
from .util import progress_bar

__all__ = [
    "BOUNDS",
    "DEFAULT_FIT",
    "DIVERGED_M",
    "FD_STEP",
    "IDENTIFIED_FACTOR",
    "SD_STEP",
    "PhysicsFit",
    "Trial",
    "fit_physics",
    "prepare_trial",
]

#: Fittable ``[physics]`` keys (problem-file names) -> (PhysicsSettings attribute, unit).
KEYS = {
    "drag_normal": ("drag_normal", ""),
    "drag_tangential": ("drag_tangential", ""),
    "membrane_stiffness": ("membrane_stiffness", "N/m"),
    "bending_stiffness": ("bending_stiffness", "N m"),
    "damping": ("damping", "s"),
    "mass": ("mass_kg", "kg"),
}
#: Search bounds of each key (its unit in :data:`KEYS`): wide enough for any cloth, from a
#: silk scarf to a towel (the defaults: C_n 1.2, C_t 0.02, 2000 N/m, 1e-5 N m, 1e-4 s, 0.03 kg).
BOUNDS = {
    "drag_normal": (0.05, 20.0),
    "drag_tangential": (1e-4, 1.0),
    "membrane_stiffness": (20.0, 1e5),
    "bending_stiffness": (1e-8, 1e-3),
    "damping": (1e-7, 1e-2),
    "mass": (1e-3, 1.0),
}
DEFAULT_FIT = ("drag_normal", "membrane_stiffness", "bending_stiffness", "damping")
DEFAULT_BUDGET = 200  #: default most physics runs of a fit
FD_STEP = 0.02  #: forward-difference step in log parameters during the search (2 %)
SD_STEP = 0.05  #: central-difference step in log parameters for the uncertainty (5 %)
#: Runs per trial at the optimum from settled states perturbed by ``CHAOS_PERTURB_M`` (the
#: chaos term of the uncertainty, module doc step 4)
CHAOS_MEMBERS = 4
CHAOS_PERTURB_M = DEFAULT_PERTURB_M  #: RMS perturbation (m) of the settled state, chaos term
IDENTIFIED_FACTOR = 1.5  #: identified: 95 % interval within this factor of the estimate
DIVERGED_M = 1.0  #: residual (m) per coordinate of a run that diverged
#: continuation: fit the trials' first halves, then the whole (fractions of each duration)
STAGES = (0.5, 1.0)
MIN_TIMES = 3  #: fewest time samples with markers in a trial
HAND_NOISE_WARN_M = 1e-4  #: estimated hand noise sd (m) above which the fit warns


@dataclass(frozen=True, eq=False)
class Trial:
    """A recorded trial ready for the physics (step 1 of the module's method).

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


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class PhysicsFit:
    """The calibrated ``[physics]`` parameters and how well the data determine them.

    Attributes (dicts keyed by the problem-file names of the fitted keys, :data:`KEYS`):
        keys: The fitted keys, in order.
        values: Fitted values (units in :data:`KEYS`).
        start: Values the search started from (the problem's, clipped into the bounds).
        intervals: 95 % intervals (lo, hi), clipped to the bounds.
        sd_log: sd of the natural log of each value (inf: not determined at all): the root
            sum of squares of ``sd_log_statistical`` and ``sd_log_chaos`` (module doc, step 4).
        sd_log_statistical, sd_log_chaos: Its two parts.
        identified: Whether the data identify each value (module doc, step 5).
        effect_m: RMS marker displacement (m) a 10 % change of each value causes (linearised).
        bounds: Search bounds.
        sources: The trials' files.
        rms_before_m: Per trial, RMS (m) at the start values (the problem's physics).
        rms_after_m: Per trial, RMS (m) at the fitted values.
        samples: Per trial, marker samples fitted.
        hand_noise_m: Per trial, estimated sd (m) of the hands' noise.
        runs_used: Physics runs the fit made.
        budget: The run budget.
        budget_spent: True if the search stopped on the budget, not on its tolerances.
        message: SciPy's message (or the budget's).
        fit_time_s: Wall time (s).
        settings: The problem's PhysicsSettings with the fitted values.
        runs_before, runs_after: Physics runs (:class:`~foldopt.physics.PhysicsRun`) per
            trial at the start and the fitted values, for the figure.
    """

    keys: tuple[str, ...]
    values: dict
    start: dict
    intervals: dict
    sd_log: dict
    identified: dict
    effect_m: dict
    bounds: dict
    sources: tuple[str, ...]
    rms_before_m: tuple[float, ...]
    rms_after_m: tuple[float, ...]
    samples: tuple[int, ...]
    hand_noise_m: tuple[float, ...]
    runs_used: int
    budget: int
    budget_spent: bool
    message: str
    fit_time_s: float
    settings: object = field(repr=False)
    runs_before: tuple = field(repr=False, default=())
    runs_after: tuple = field(repr=False, default=())
    sd_log_statistical: dict = field(default_factory=dict)
    sd_log_chaos: dict = field(default_factory=dict)

    def toml(self) -> str:
        """The fitted values as a ``[physics]`` section to paste into a problem file."""
        lines = ["[physics]"]
        for key in self.keys:
            note = "" if self.identified[key] else "  # not identified by these data"
            lines.append(f"{key} = {self.values[key]:.6g}{note}")
        return "\n".join(lines) + "\n"

    def as_dict(self) -> dict:
        """JSON-ready summary (``physics.json``)."""
        return {
            "physics": {k: self.values[k] for k in self.keys},
            "physics_toml": self.toml(),
            "parameters": {
                k: {
                    "value": self.values[k],
                    "unit": KEYS[k][1],
                    "interval95": list(self.intervals[k]),
                    "identified": bool(self.identified[k]),
                    "sd_log": _finite(self.sd_log[k]),
                    "sd_log_statistical": _finite(self.sd_log_statistical.get(k, math.inf)),
                    "sd_log_chaos": _finite(self.sd_log_chaos.get(k, math.inf)),
                    "effect_of_10pc_m": self.effect_m[k],
                    "start": self.start[k],
                    "bounds": list(self.bounds[k]),
                }
                for k in self.keys
            },
            "not_identified": [k for k in self.keys if not self.identified[k]],
            "trials": [
                {"data": s, "samples": n, "hand_noise_m": h, "rms_before_m": a, "rms_after_m": b}
                for s, n, h, a, b in zip(
                    self.sources,
                    self.samples,
                    self.hand_noise_m,
                    self.rms_before_m,
                    self.rms_after_m,
                    strict=True,
                )
            ],
            "runs_used": self.runs_used,
            "budget": self.budget,
            "budget_spent": self.budget_spent,
            "message": self.message,
            "fit_time_s": self.fit_time_s,
            "method": METHOD,
        }


METHOD = (
    "scipy least_squares (trust-region reflective) on log parameters within the bounds, on "
    "the trials' first halves, then on the whole trials; "
    f"forward-difference Jacobian (step {FD_STEP} in log), its columns run as one batch; "
    "residuals: markers minus physics joints at the recorded times, hands smoothed as fit-lambda "
    f"does; 95 % interval exp(log x +- 1.96 sd) from a central-difference Jacobian (step "
    f"{SD_STEP}), sd^2 = max(Gauss-Newton, time-block sandwich) + the chaos term (the "
    f"parameter shift J^+ (r_k - r) of {CHAOS_MEMBERS} runs from settled states perturbed by "
    f"{CHAOS_PERTURB_M} m); identified when the interval "
    f"is within a factor {IDENTIFIED_FACTOR} of the estimate and off the bounds. It takes the "
    "physics as right and leaves out hand noise: optimistic on real data"
)


class _BudgetSpentError(FoldoptError):
    """Internal: the next batch would exceed the run budget."""


class _Evaluator:
    """Residuals of parameter vectors (log values), a batch of physics runs at a time."""

    def __init__(self, problem, trials, keys, budget, runner):
        self.problem, self.trials, self.keys = problem, trials, keys
        self.budget, self.runner, self.used = budget, runner, 0
        self.cache: dict[bytes, tuple[np.ndarray, list]] = {}
        self.best: tuple[float, np.ndarray] | None = None

    def settings(self, z: np.ndarray):
        values = {KEYS[k][0]: float(math.exp(v)) for k, v in zip(self.keys, z, strict=True)}
        return replace(self.problem.physics, **values)

    def jobs(self, z: np.ndarray, seed: int | None = None) -> list:
        """One physics job per trial at ``z``; with a ``seed``, from a settled state perturbed
        by :data:`CHAOS_PERTURB_M`."""
        from .execution import PhysicsJob

        cloth = self.problem.cloth
        perturbed = seed is not None
        note = f", perturbed ({seed})" if perturbed else ""
        return [
            PhysicsJob(
                cloth.rows,
                cloth.cols,
                cloth.link_m,
                tr.t,
                tr.hands,
                settings=self.settings(z),
                sample_dt_s=tr.sample_dt_s,
                perturb_m=CHAOS_PERTURB_M if perturbed else 0.0,
                seed=seed,
                label=f"{tr.source} at {np.exp(z)}{note}",
            )
            for tr in self.trials
        ]

    def run(self, jobs: list, reserve: int = 0) -> list:
        """The outcomes of ``jobs``, within the budget less ``reserve``; a run that failed for
        another reason than divergence (a bug, a lost worker) is an error."""
        if self.used + len(jobs) > self.budget - reserve:
            raise _BudgetSpentError(f"run budget of {self.budget} spent")
        outcomes = self.runner(jobs) if jobs else []
        self.used += len(jobs)
        for o in outcomes:
            if not o.ok and not o.expected:
                raise SolverError(f"fit-physics: physics run failed: {o.describe()}")
        return outcomes

    def residual(self, outcomes: list) -> np.ndarray:
        """Markers minus physics, all trials concatenated, from one outcome per trial; a
        diverged run counts :data:`DIVERGED_M` per coordinate."""
        return np.concatenate(
            [
                (tr.physics_at(o.run) - tr.xyz).ravel()
                if o.ok
                else np.full(tr.xyz.size, DIVERGED_M)
                for tr, o in zip(self.trials, outcomes, strict=True)
            ]
        )

    def batch(self, Z: list[np.ndarray], reserve: int = 0) -> list[np.ndarray]:
        """Residual vectors of each ``z`` in ``Z`` (all trials, concatenated)."""
        todo = [z for z in Z if z.tobytes() not in self.cache]
        todo = list({z.tobytes(): z for z in todo}.values())
        outcomes = self.run([job for z in todo for job in self.jobs(z)], reserve)
        n = len(self.trials)
        for a, z in enumerate(todo):
            mine = outcomes[a * n : (a + 1) * n]
            r = self.residual(mine)
            self.cache[z.tobytes()] = (r, [o.run for o in mine])
            cost = unc.sumsq(r)
            if self.best is None or cost < self.best[0]:
                self.best = (cost, z.copy())
        return [self.cache[z.tobytes()][0] for z in Z]

    def perturbed(self, z: np.ndarray, members: int) -> list[np.ndarray]:
        """Residual vectors at ``z`` from ``members`` perturbed settled states (seeds 1, 2, ...;
        not cached, not candidates for the best); a member with a diverged run is left out."""
        outcomes = self.run([job for k in range(1, members + 1) for job in self.jobs(z, k)])
        n = len(self.trials)
        members_runs = [outcomes[k * n : (k + 1) * n] for k in range(members)]
        return [self.residual(runs) for runs in members_runs if all(o.ok for o in runs)]

    def runs(self, z: np.ndarray) -> list:
        return self.cache[z.tobytes()][1]


def _search(ev: _Evaluator, z0, lo, hi, reserve: int):
    """least_squares on log parameters; (z, message, budget_spent)."""
    from scipy.optimize import least_squares

    def fun(z):
        return ev.batch([np.asarray(z, float)], reserve)[0]

    def jac(z):
        z = np.asarray(z, float)
        r0 = fun(z)
        steps = []
        for a in range(z.size):  # step inwards at an upper bound
            h = FD_STEP if z[a] + FD_STEP <= hi[a] else -FD_STEP
            steps.append(h)
        Z = [z + h * np.eye(z.size)[a] for a, h in enumerate(steps)]
        cols = ev.batch(Z, reserve)
        return np.column_stack([(c - r0) / h for c, h in zip(cols, steps, strict=True)])

    try:
        res = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0)
    except _BudgetSpentError as exc:
        best = np.asarray(z0, float) if ev.best is None else ev.best[1]
        return best, f"stopped: {exc}", True
    z = np.asarray(res.x, float)
    if z.tobytes() not in ev.cache or unc.sumsq(fun(z)) > ev.best[0]:
        z = ev.best[1]
    return z, str(res.message), False


def _jacobian(ev: _Evaluator, z) -> tuple[np.ndarray, np.ndarray]:
    """Residuals at ``z`` and their central-difference Jacobian (step :data:`SD_STEP`)."""
    p = z.size
    r = ev.batch([z])[0]
    Z = []
    for a in range(p):
        e = SD_STEP * np.eye(p)[a]  # may step past a bound by SD_STEP: still a valid setting
        Z += [z + e, z - e]
    cols = ev.batch(Z)
    J = np.column_stack([(cols[2 * a] - cols[2 * a + 1]) / (2 * SD_STEP) for a in range(p)])
    return r, J


def _live_columns(J: np.ndarray) -> list[int]:
    """The parameters the residuals depend on: a singular ``J^T J`` loses its weakest columns
    until the rest is invertible."""
    norm = np.sqrt(np.einsum("np,np->p", J, J))
    live = [a for a in range(J.shape[1]) if norm[a] > 0]
    while live and np.linalg.cond(unc.gram(J[:, live])) >= 1e12:
        live.remove(min(live, key=lambda a: norm[a]))
    return live


def _uncertainty(ev: _Evaluator, z, r, J):
    """sd of log parameters (statistical, from the chaos, total) and 10 % effects at the
    optimum ``z`` (steps 4-5), from its residuals ``r`` and Jacobian ``J``."""
    p = J.shape[1]
    e = np.concatenate([tr.k + 1_000_000 * n for n, tr in enumerate(ev.trials)])
    stat, chaos = np.full(p, math.inf), np.full(p, math.inf)
    live = _live_columns(J)
    if live:
        stat[live] = np.sqrt(unc.marker_variance(J[:, live], r, e))
        pinv = np.linalg.pinv(J[:, live])
        shifts = np.array([pinv @ (rk - r) for rk in ev.perturbed(z, CHAOS_MEMBERS)])
        if len(shifts):  # else every member diverged: the chaos part stays infinite
            chaos[live] = np.sqrt(np.mean(shifts**2, axis=0))
    P = r.size // 3
    effect = np.sqrt(np.einsum("np,np->p", J, J) / P) * math.log(1.1)
    return stat, chaos, np.sqrt(stat**2 + chaos**2), effect


def fit_physics(
    problem,
    trials,
    fit=DEFAULT_FIT,
    budget: int = DEFAULT_BUDGET,
    runner=None,
    progress: bool = False,
    smooth_s: float = SMOOTH_S,
) -> PhysicsFit:
    """Fit ``[physics]`` parameters to recorded trials (method in the module docstring).

    Args:
        problem: The :class:`~foldopt.problem.Problem`: its cloth grid and ``[physics]``
            (start values and every setting not fitted, e.g. ``grid`` for a coarse physics).
        trials: :class:`~foldopt.identify.MarkerData` (or prepared :class:`Trial`) list.
        fit: Problem-file keys to fit (:data:`KEYS`).
        budget: Most physics runs of the whole fit (start, search and uncertainty).
        runner: Where the physics runs go (:class:`~foldopt.execution.Runner`, opened once
            for the whole fit); default a local cluster of one process per CPU.
        progress: A progress bar over the runs (tqdm).
        smooth_s: Half-width (s) of the hand smoother; 0 drives the physics by the raw hands.

    Raises:
        DataError: A trial that cannot calibrate anything (hands not moving, too few markers).
        SolverError: Bad ``fit`` or ``budget``, or a physics run failing for another reason
            than divergence.
    """
    start_time = time.perf_counter()
    keys = (fit,) if isinstance(fit, str) else tuple(fit)
    if not keys or any(k not in KEYS for k in keys) or len(set(keys)) != len(keys):
        raise SolverError(
            f"fit-physics: --fit must name distinct keys of {', '.join(KEYS)}, got {keys!r}"
        )
    if isinstance(trials, MarkerData):
        trials = [trials]
    trials = [
        tr if isinstance(tr, Trial) else prepare_trial(tr, problem.cloth.link_m, smooth_s)
        for tr in trials
    ]
    if not trials:
        raise DataError("fit-physics: no trial given")
    p, n = len(keys), len(trials)
    minimum = n * (1 + 1 + p + 2 * p + CHAOS_MEMBERS)
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < minimum:
        raise SolverError(
            f"fit-physics: budget must be an integer >= {minimum} runs "
            f"({n} trial(s), {p} parameter(s)), got {budget!r}"
        )
    lo = np.log([BOUNDS[k][0] for k in keys])
    hi = np.log([BOUNDS[k][1] for k in keys])
    phys = problem.physics
    start = {
        k: min(max(float(getattr(phys, KEYS[k][0])), BOUNDS[k][0]), BOUNDS[k][1]) for k in keys
    }
    z0 = np.log([start[k] for k in keys])
    with contextlib.ExitStack() as stack:
        from .execution import Runner

        opened = stack.enter_context((Runner() if runner is None else runner).open())
        bar = stack.enter_context(progress_bar(budget, "fit-physics (budget)", progress))

        def run_jobs(jobs):
            out = opened.run(jobs, progress=False)
            if bar is not None:
                bar.update(len(jobs))
            return out

        ev = _Evaluator(problem, trials, keys, budget, run_jobs)
        r0 = ev.batch([z0])[0]
        z, spent = z0, False
        for fraction in STAGES[:-1]:  # continuation: the trials' beginnings first
            part = [tr.until(fraction) for tr in trials]
            early = _Evaluator(problem, part, keys, budget - ev.used, run_jobs)
            z, _, spent = _search(early, z, lo, hi, reserve=n * (2 + 3 * p + CHAOS_MEMBERS))
            ev.used += early.used
            if spent:
                break
        z, message, spent_now = _search(ev, z, lo, hi, reserve=(2 * p + CHAOS_MEMBERS) * n)
        spent = spent or spent_now
        r, J = _jacobian(ev, z)
        sd_stat, sd_chaos, sd, effect = _uncertainty(ev, z, r, J)
    sds = (sd, sd_stat, sd_chaos)
    return _result(ev, keys, z, z0, start, r0, sds, effect, lo, hi, message, spent, start_time)


def _result(ev, keys, z, z0, start, r0, sds, effect, lo, hi, message, spent, t0) -> PhysicsFit:
    values = {k: float(math.exp(v)) for k, v in zip(keys, z, strict=True)}
    sd, sd_stat, sd_chaos = sds
    intervals, identified, sd_log = {}, {}, {}
    for a, k in enumerate(keys):
        half = unc.Z95 * sd[a]
        a_lo = float(math.exp(max(lo[a], z[a] - half))) if math.isfinite(half) else BOUNDS[k][0]
        a_hi = float(math.exp(min(hi[a], z[a] + half))) if math.isfinite(half) else BOUNDS[k][1]
        intervals[k] = (a_lo, a_hi)
        on_bound = z[a] <= lo[a] + 1e-6 or z[a] >= hi[a] - 1e-6
        identified[k] = bool(half <= math.log(IDENTIFIED_FACTOR) and not on_bound)
        sd_log[k] = float(sd[a])
    r = ev.batch([z])[0]
    sizes = [tr.xyz.size for tr in ev.trials]
    split = np.cumsum(sizes)[:-1]

    def rms(res):
        return tuple(float(math.sqrt(unc.sumsq(x) / (x.size // 3))) for x in np.split(res, split))

    return PhysicsFit(
        keys=keys,
        values=values,
        start=start,
        intervals=intervals,
        sd_log=sd_log,
        sd_log_statistical={k: float(v) for k, v in zip(keys, sd_stat, strict=True)},
        sd_log_chaos={k: float(v) for k, v in zip(keys, sd_chaos, strict=True)},
        identified=identified,
        effect_m={k: float(e) for k, e in zip(keys, effect, strict=True)},
        bounds={k: BOUNDS[k] for k in keys},
        sources=tuple(tr.source for tr in ev.trials),
        rms_before_m=rms(r0),
        rms_after_m=rms(r),
        samples=tuple(s // 3 for s in sizes),
        hand_noise_m=tuple(tr.hand_noise_m for tr in ev.trials),
        runs_used=ev.used,
        budget=ev.budget,
        budget_spent=spent,
        message=message,
        fit_time_s=time.perf_counter() - t0,
        settings=ev.settings(z),
        runs_before=tuple(ev.runs(z0)),
        runs_after=tuple(ev.runs(z)),
    )
