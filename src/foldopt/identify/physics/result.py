"""The result of a fit: :class:`PhysicsFit`, its ``[physics]`` section and its JSON summary.

:func:`build_result` makes it at the optimum: the 95 % intervals and identifiability (steps 4
and 5 of the method in the package doc, :mod:`foldopt.identify.physics`) and each trial's RMS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import uncertainty as unc
from .parameters import (
    BOUNDS,
    CHAOS_MEMBERS,
    CHAOS_PERTURB_M,
    FD_STEP,
    IDENTIFIED_FACTOR,
    KEYS,
    SD_STEP,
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
            sum of squares of ``sd_log_statistical`` and ``sd_log_chaos`` (package doc, step 4).
        sd_log_statistical, sd_log_chaos: Its two parts.
        identified: Whether the data identify each value (package doc, step 5).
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


def build_result(ev, keys, z, z0, start, r0, sds, effect, lo, hi, message, spent, t0) -> PhysicsFit:
    """The :class:`PhysicsFit` at the optimum ``z`` (log values) of the evaluator ``ev``.

    ``z0`` and ``start`` are the start (log values, values), ``r0`` its residuals, ``sds`` the
    sd of the log values (total, statistical, chaos), ``effect`` the 10 % effects, ``lo`` and
    ``hi`` the log bounds, ``message`` and ``spent`` the search's end, ``t0`` its start time
    (:func:`time.perf_counter`).
    """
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
