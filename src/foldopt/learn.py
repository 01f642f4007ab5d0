"""Learning a fold from trials: execute, record, calibrate, search again.

A fold found on foldopt's cloth is worth what it does on the user's. One update of the loop
(:func:`refine_fold`; ``foldopt refine FOLD_OUT/ --markers TRIAL.csv`` on a folder written by
``foldopt fold``), after the folder's current motion was executed and recorded:

1. **Measure** the trial (:func:`measure_trial`): the recording (the markers format of
   ``fit-lambda``, from the start of the motion through the fold phase) must be an execution of
   the current motion (its hands within :data:`~foldopt.execution.recorded.HAND_TOLERANCE_M` of
   the motion's grasp points) and cover the fold phase (``[fold] horizon``); its fold's
   figures (closest approach, speed, dwell, graspable) come from the markers by the problem's
   capture goal, as the physics' do.
2. **Calibrate** the physics on every trial recorded so far (:func:`calibrate`:
   :func:`~foldopt.identify.fit_physics` on the batch engine, by default ``drag_normal``,
   ``membrane_stiffness``, ``bending_stiffness`` and ``damping``, the mass as given). The fit
   sees each trial's motion phase only, up to the stop: the fold phase is chaotic (the same
   motion from states 1 um apart ends centimetres apart), a residual there is a draw, not a
   measurement of the cloth.
3. **Search again** from the current motion on the calibrated cloth (:func:`calibrated`): the
   problem's ``[physics]`` set to the calibration's identified values (the others stay the
   problem's), its perturbation set centred there and, for
   each factor the calibration determines, as wide as its 95 % interval (the others keep the
   problem's ``[perturb]`` ranges: mass, a late hand, a swinging start, and any value the data
   do not identify), judged on the batch engine. The search is ``foldopt fold``'s, smaller
   (:class:`LearnSettings`): a few generations on the nominal calibrated cloth from the current
   motion, the robust stage on fresh draws, confirmation, and the best's trials.
4. **Choose** the next motion: the current motion's trials on the calibrated cloth (the same
   draws as the best's) against the search's best. After a graspable trial the motion is kept
   unless the best's expected success is higher by :data:`MARGIN` (15 points: on 40 paired
   draws a smaller lead is within their noise, and a motion that just worked is evidence the
   calibrated cloth is not); after a missed trial the best replaces it if it is any better.
   The loop never returns a motion worse on its own cloth than the one it was given.

Every trial is kept (:class:`FoldState`): its figures, the motion it executed, the calibration
after it and what the update changed, so that each update calibrates on all of them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import DataError, ProblemError

if TYPE_CHECKING:
    from .problem import Problem
    from .trajectory import Trajectory

__all__ = [
    "MARGIN",
    "FoldState",
    "FoldUpdate",
    "LearnSettings",
    "calibrate",
    "calibrated",
    "file_digest",
    "measure_trial",
    "motion_params",
    "refine_fold",
]

#: The lead (share of draws) a new motion needs over one whose trial was graspable.
MARGIN = 0.15


@dataclass(frozen=True)
class LearnSettings:
    """The sizes of one update (sized for 3 minutes on 2 cores: measured once, 147 s for
    ``fold.toml``'s first update on a towel stand-in).

    Attributes:
        fit: Problem-file keys the calibration fits (default fit-physics'
            :data:`~foldopt.identify.physics.parameters.DEFAULT_FIT`: the mass as given).
        fit_budget: Most physics runs of the calibration, per trial (the calibration fits all
            the trials so far at once).
        search_budget: Runs of the search's nominal stage on the calibrated cloth, from the
            current motion (at least one generation: ``[search] population``).
        robust_budget: Physics runs of the robust stage.
        draws: Fresh draws per candidate and generation in the robust stage.
        trials: Draws the current and the best motion are compared on.
        confirm_draws: Draws the robust stage's best candidates are confirmed on.
        margin: The lead a motion needs over one whose trial was graspable (:data:`MARGIN`).
        precision: The batch engine's arithmetic for the calibration and the search (float32:
            twice as fast; its rounding is far below the 2 % steps of the fit's differences
            and the 1 um perturbations of its chaos estimate).
    """

    fit: tuple[str, ...] | None = None
    fit_budget: int = 60
    search_budget: int = 200
    robust_budget: int = 160
    draws: int = 8
    trials: int = 40
    confirm_draws: int = 16
    margin: float = MARGIN
    precision: str = "float32"

    def __post_init__(self) -> None:
        names = ("fit_budget", "search_budget", "robust_budget", "draws", "trials", "confirm_draws")
        for name in names:
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise ProblemError(
                    f"LearnSettings.{name} must be a positive integer, got {value!r}"
                )
        if not (0.0 <= self.margin < 1.0):
            raise ProblemError(f"LearnSettings.margin must be in [0, 1), got {self.margin!r}")


@dataclass(frozen=True)
class FoldState:
    """What a fold folder holds for learning.

    Attributes:
        trajectory: The current motion (the one the next trial executes).
        params: Its motion-family parameters (:func:`motion_params`).
        trials: The trials so far: their ``fold.json`` entries, in order.
        markers: Their recordings (marker files), in the same order.
    """

    trajectory: Trajectory
    params: np.ndarray
    trials: tuple[dict, ...] = ()
    markers: tuple[Path, ...] = ()


@dataclass
class FoldUpdate:
    """One update: the trial's entry and the next motion.

    Attributes:
        entry: The trial's record (``fold.json``'s ``trials`` gets it appended).
        trajectory: The next motion (with its grasp).
        params: Its parameters.
        kept: True if it is the motion the trial executed.
        calibration: The :class:`~foldopt.identify.PhysicsFit` on all trials.
        problem: The calibrated problem the search ran on.
        current: The current motion's success on the calibrated cloth
            (:func:`~foldopt.foldsearch.success_rate` of its trials).
        best: The search's best's, or None if it found no motion.
        outcome: The search's :class:`~foldopt.foldsearch.SearchOutcome`.
        wall_time_s: Wall time (s) of the update.
    """

    entry: dict
    trajectory: Trajectory
    params: np.ndarray
    kept: bool
    calibration: Any
    problem: Problem
    current: dict
    best: dict | None
    outcome: Any = None
    wall_time_s: float = 0.0


def file_digest(path) -> str:
    """The SHA-256 of a file's bytes (hex): a trial's identity, so that none counts twice."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def motion_params(params, names: tuple[str, ...] | None = None) -> np.ndarray:
    """Motion-family parameters as an array (in the order of ``names``, the family's
    parameters; default :data:`~foldopt.foldsearch.PARAMETERS`), from such an array or a dict
    by name (as ``fold.json`` writes them).

    Raises:
        DataError: A parameter missing or not a number.
    """
    from .foldsearch import PARAMETERS

    names = PARAMETERS if names is None else names
    try:
        if isinstance(params, dict):
            values = np.array([float(params[k]) for k in names])
        else:
            values = np.asarray(params, float).ravel()
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"motion parameters {params!r}: {exc}") from None
    if values.size != len(names) or not np.isfinite(values).all():
        raise DataError(f"motion parameters {params!r}: need {len(names)} finite numbers")
    return values


def measure_trial(problem, trajectory, markers: Path):
    """The recorded trial ``markers`` of ``trajectory``: its execution and its fold's capture.

    Raises:
        DataError: The file is not a trial of this motion (its hands deviate from the motion's
            grasp points, or it ends before the stop), or it ends before the fold phase does.
    """
    from .execution import RecordedExecutor
    from .foldsearch import goal_of
    from .foldsearch.capture import capture_of_execution

    executed = RecordedExecutor(markers).execute(problem, trajectory)
    horizon = problem.fold.horizon_s
    end = float(trajectory.t[-1]) + horizon
    step = float(np.median(np.diff(executed.t))) if executed.t.size > 1 else 0.0
    if executed.t[-1] < end - 0.5 * step - 1e-9:
        raise DataError(
            f"{markers}: the trial ends at {executed.t[-1]:.4f} s, before the end of the fold "
            f"phase ({end:.4f} s: the stop plus [fold] horizon = {horizon} s)"
        )
    if not np.isfinite(executed.cloth[executed.stop_index :, -1]).any():
        raise DataError(f"{markers}: no marker of the free edge in the fold phase")
    return executed, capture_of_execution(executed, goal_of(problem))


def _commanded(problem, data, trajectory):
    """Marker data of a trial of ``trajectory`` cut at its stop, its hands the motion's grasp
    points at the recorded times (the trial's own hands follow them within
    :data:`~foldopt.execution.recorded.HAND_TOLERANCE_M`, checked)."""
    from .execution.executor import grasp_path
    from .physics.run import hands_at

    t_motion = np.asarray(trajectory.t, float)
    keep = data.t <= data.t[0] + t_motion[-1] + 1e-9
    k_max = int(keep.sum())
    samples = data.k < k_max
    when = data.t[:k_max] - data.t[0]
    commanded = hands_at(when, t_motion, grasp_path(problem, trajectory))
    return replace(
        data,
        t=data.t[:k_max],
        hands=commanded,
        k=data.k[samples],
        ij=data.ij[samples],
        xyz=data.xyz[samples],
    )


def calibrate(problem, trials, settings: LearnSettings, runner, progress: bool):
    """:func:`~foldopt.identify.fit_physics` of ``settings.fit`` on the batch engine, on every
    trial of ``trials`` ((marker file, the trajectory it executed) pairs): each cut at its stop,
    the physics driven by the motion's commanded grasp points, unsmoothed. (fit-physics'
    default smoother, a 10 ms local cubic for noisy hands, moves a fold motion's hands at its
    hard stop so far that the replay of a noise-free trial is 13 mm RMS from it at the true
    cloth, against 2 um with the commanded hands: 6 x 6 cloth, a 0.23 s motion.)"""
    from .identify import fit_physics, read_markers

    rows, cols = problem.cloth.rows, problem.cloth.cols
    data = [_commanded(problem, read_markers(m, rows, cols), traj) for m, traj in trials]
    physics = replace(problem.physics, engine="batch", precision=settings.precision)
    batch = replace(problem, physics=physics)
    return fit_physics(
        batch,
        data,
        fit=settings.fit,
        budget=settings.fit_budget * len(data),
        runner=runner,
        progress=progress,
        smooth_s=0.0,
    )


def calibrated(problem, fit, settings: LearnSettings, seed: int):
    """The problem the search runs on: ``[physics]`` at the calibration's identified values
    (the others as the problem's: a value the trials do not determine is the fit's accident,
    e.g. a damping 18 times the default from one towel trial, which would also shrink the
    batch engine's substep tenfold), on the batch engine; ``[perturb]`` centred there and as
    wide as each identified value's 95 % interval (the others as the problem's); and a
    ``[search]`` of ``settings``' sizes on the judge itself, from ``seed``."""
    from .foldsearch.perturb import MATERIAL_FIELDS
    from .identify.physics.parameters import KEYS

    known = {k: float(v) for k, v in fit.values.items() if fit.identified.get(k, False)}
    physics = replace(
        problem.physics,
        **{KEYS[k][0]: v for k, v in known.items()},
        engine="batch",
        precision=settings.precision,
    )
    ranges = {}
    for factor, names in MATERIAL_FIELDS.items():  # a factor's first field sets its range
        key = next((k for k in known if KEYS[k][0] == names[0]), None)
        if key is not None:
            lo, hi = fit.intervals[key]
            ranges[factor] = (min(1.0, lo / known[key]), max(1.0, hi / known[key]))
    s = problem.search
    generation = s.population * (1 + settings.draws)
    if settings.robust_budget < generation:
        raise ProblemError(
            f"LearnSettings.robust_budget = {settings.robust_budget} runs is less than one "
            f"generation ([search] population {s.population} x {1 + settings.draws} runs)"
        )
    grid = tuple(physics.grid) if physics.grid else (problem.cloth.rows, problem.cloth.cols)
    search = replace(
        s,
        budget=max(settings.search_budget, s.population),
        grid=grid,
        timestep_s=None,
        seed=int(seed),
        robust=settings.draws,
        robust_budget=settings.robust_budget,
        robust_fresh=True,
        restarts=1,
        confirm_draws=settings.confirm_draws,
        trials=settings.trials,
        cross_check=0,
        start=None,
    )
    return replace(
        problem, physics=physics, perturb=replace(problem.perturb, **ranges), search=search
    )


def _entry(index: int, trial, capture, executed, fit, cal, settings: LearnSettings, family) -> dict:
    """A trial's ``fold.json`` entry: its fold's figures, the motion it executed (by
    ``family``'s parameter names), its file's
    SHA-256, the physics the search ran on after it (``physics``: the identified values, the
    others the problem's) and the whole fit (``fit``), the update's rule and perturbation set
    (the rest of ``update`` is the caller's)."""
    from .identify.physics.parameters import KEYS

    return {
        "index": index,
        "markers": Path(trial).name,
        "sha256": file_digest(trial),
        "closest_m": capture.closest_m,
        "speed_mps": capture.speed_mps,
        "dwell_s": capture.dwell_s,
        "graspable": bool(capture.graspable),
        "motion": family.named(executed),
        "physics": {k: float(getattr(cal.physics, KEYS[k][0])) for k in fit.values},
        "fit": {
            "values": {k: float(v) for k, v in fit.values.items()},
            "intervals": {k: [float(a), float(b)] for k, (a, b) in fit.intervals.items()},
            "identified": {k: bool(v) for k, v in fit.identified.items()},
        },
        "update": {
            "needs_lead": settings.margin if capture.graspable else "any",
            "perturb": {k: list(v) for k, v in cal.perturb.ranges.items()},
        },
    }


def _refuse_repeat(trial, state: FoldState) -> None:
    """Raises DataError if ``trial`` is the recording of an earlier trial (by its SHA-256)."""
    digest = file_digest(trial)
    for e in state.trials:
        if e.get("sha256") == digest:
            raise DataError(f"{trial}: the same recording as trial {e.get('index')}, already used")


def _recorded(problem, family, state: FoldState) -> list:
    """(marker file, the trajectory it executed) of each earlier trial."""
    executed = [
        family.trajectory(motion_params(e["motion"], family.parameters)).with_grasp(problem.robot)
        for e in state.trials
    ]
    return list(zip(state.markers, executed, strict=True))


def refine_fold(
    problem,
    state: FoldState,
    trial: Path,
    runner=None,
    settings: LearnSettings | None = None,
    progress: bool = False,
) -> FoldUpdate:
    """One update of the learning loop (module docstring) from the recorded ``trial`` of
    ``state``'s current motion.

    Args:
        problem: The fold problem (its ``[physics]`` the calibration's start).
        state: The folder's current motion and trials so far.
        trial: The new trial's marker file.
        runner: Where the physics runs go (:class:`~foldopt.execution.Runner`); default in
            this process (the batch engine uses both cores there).
        settings: The update's sizes.
        progress: Progress bars.

    Raises:
        DataError: A trial of another motion, or without the fold phase; a malformed file.
        SolverError: The calibration failed.
    """
    from .execution import PhysicsExecutor, Runner
    from .foldsearch import family_of, fold_search, success_rate, trials_of
    from .foldsearch.confirm import trial_draws

    started = time.perf_counter()
    settings = LearnSettings() if settings is None else settings
    runner = Runner.serial() if runner is None else runner
    traj = state.trajectory
    _refuse_repeat(trial, state)
    _, capture = measure_trial(problem, traj, Path(trial))
    family = family_of(problem)
    trials = [*_recorded(problem, family, state), (Path(trial), traj)]
    with runner.open() as opened:
        fit = calibrate(problem, trials, settings, opened, progress)
        calibrated_at = time.perf_counter()
        cal = calibrated(problem, fit, settings, problem.search.seed + len(trials))
        ex = PhysicsExecutor(runner=opened, keep_from_stop=True)  # the fold phase is measured
        outcome = fold_search(
            cal,
            ex,
            ex,
            budget=cal.search.budget,
            x0=family.to_unit(state.params),
            progress=progress,
        )
        searched_at = time.perf_counter()
        draws = trial_draws(cal)
        own = trials_of(cal, ex, traj, draws)
    current = success_rate(sum(bool(getattr(c, "graspable", False)) for c in own), len(own))
    best = outcome.robustness if outcome.found else None
    lead = -1.0 if best is None else best["success_rate"] - current["success_rate"]
    switch = lead >= settings.margin if capture.graspable else lead > 0
    if switch:
        params = np.asarray(outcome.best_params, float)
        nxt = family.trajectory(params).with_grasp(problem.robot)
    else:
        params, nxt = np.asarray(state.params, float), traj
    runs = outcome.runs_this_call + len(own) + fit.runs_used
    entry = _entry(len(state.trials) + 1, trial, capture, state.params, fit, cal, settings, family)
    entry["update"] |= {
        "kept": not switch,
        "current_success": current["success_rate"],
        "current_interval": list(current["interval"]),
        "best_success": None if best is None else best["success_rate"],
        "best_interval": None if best is None else list(best["interval"]),
        "motion": family.named(params),
        "runs": runs,
        "calibration_s": calibrated_at - started,
        "search_s": searched_at - calibrated_at,
        "comparison_s": time.perf_counter() - searched_at,
    }
    wall = time.perf_counter() - started
    entry["update"]["wall_time_s"] = wall
    return FoldUpdate(entry, nxt, params, not switch, fit, cal, current, best, outcome, wall)
