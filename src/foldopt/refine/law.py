"""The update laws of :mod:`foldopt.refine`: measuring an execution, the next aim and plan."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..execution.executor import Execution
from ..fold import FoldResult, grasp_timing
from ..plan import Plan, ProfileError, compare_profile
from ..problem import Problem
from ..trajectory import Trajectory

if TYPE_CHECKING:
    from .loop import Iteration


@dataclass(frozen=True)
class Measured:
    """An execution measured at the stop against the target.

    An ensemble's execution (``members``) is measured by its mean: the members' mean cloth at
    the stop against the target, and the spread of the members about that mean.

    Attributes:
        hand1: Hand 1's column, side view, against the target (of the members' mean).
        hand2: Hand 2's column likewise.
        profile: The measured profile the update uses, (N, 2) (m): the mean of the two.
        fold: The grasp timing read off the execution after the stop (None without samples
            after the stop; an ensemble's: its first member's).
        members: The executions measured (1 for a single one).
        spread_m: The median over the members of each one's hand 1 column's RMS distance
            (m) from the members' mean column at the stop (0 for a single execution).
    """

    hand1: ProfileError
    hand2: ProfileError
    profile: np.ndarray
    fold: FoldResult | None
    members: int = 1
    spread_m: float = 0.0


def spread_about_mean(profiles: np.ndarray) -> np.ndarray:
    """Each profile's RMS distance (m) from the profiles' mean: ``profiles`` (members, N, 2),
    the result (members,)."""
    return np.sqrt(np.mean(np.sum((profiles - profiles.mean(axis=0)) ** 2, axis=-1), axis=-1))


def measure(problem: Problem, executed: Execution, target: np.ndarray) -> Measured:
    """Both hand columns of ``executed`` at its stop against ``target`` (N, 2), and the fold;
    an ensemble's by the mean of its members (:class:`Measured`)."""
    k = int(executed.stop_index)
    members = executed.members or (executed,)
    stops = np.stack([np.asarray(m.cloth[m.stop_index], float) for m in members])
    at_stop = stops.mean(axis=0)
    hand1 = compare_profile(at_stop, target, 0)
    each = spread_about_mean(stops[:, :, 0][:, :, [0, 2]])  # hand 1's side-view column
    hand2 = compare_profile(at_stop, target, -1)
    fold = None
    if len(executed.t) > k + 1 and np.isfinite(executed.cloth[k:, -1]).all():
        fold = grasp_timing(
            np.asarray(executed.t[k:]),
            np.asarray(executed.cloth[k:]),
            np.asarray(executed.hands[k:]),
            problem.fold.capture_radius_m,
        )
    profile = 0.5 * (hand1.achieved + hand2.achieved)
    return Measured(hand1, hand2, profile, fold, len(members), float(np.median(each)))


def correct_links(points: np.ndarray, link_m: float) -> np.ndarray:
    """A side-view chain (N, 2) corrected to link length ``l`` from its first point (Eq. 4-6).

    Each point is moved onto the circle of radius ``l`` about its corrected predecessor, in the
    direction it lies in; a point on its predecessor keeps the direction of the link before.
    """
    pts = np.asarray(points, float)
    out = pts.copy()
    direction = np.array([0.0, -1.0])  # a first link with no direction hangs down
    for i in range(1, len(pts)):
        v = pts[i] - out[i - 1]
        n = float(np.hypot(*v))
        if n > 1e-12:
            direction = v / n
        out[i] = out[i - 1] + link_m * direction
    return out


#: Proximity weight of the ``ilc`` law's step (mm^2 per unit of the NLP's scaled variables).
#: Measured on paper_fold with the default physics (air, isotropic mesh): at 100 the
#: first step made the stop profile worse (54.1 -> 57.9 mm RMS, best 40.4 mm in 7 runs); at
#: 2000, 54.1 -> 15.1 mm at once, then no better (21.5, 17.9, 15.3, 15.4); at 10000 the motion
#: stays nearer the one executed, where the physics answers the model's step consistently:
#: 54.1 -> 23.1 -> 16.3 -> 14.9 -> 13.0 mm, each at gain 1.
ILC_PROXIMITY = 10000.0
#: The ``identify`` law's: its re-fitted model explains the execution, so its step is trusted
#: further (in the model family one identified step reaches the target:
#: tests/refine/test_refine.py).
IDENTIFY_PROXIMITY = 100.0


def aimed_problem(problem: Problem, aim: np.ndarray, start_xz: np.ndarray) -> Problem:
    """``problem`` with the optimiser aimed at ``aim`` from a fixed start grasp point."""
    return replace(problem, target=aim, start_grasp=(float(start_xz[0]), float(start_xz[1])))


def planning_model(problem: Problem, duration_s: float, lam: float, sag: float) -> Problem:
    """The model refine plans with: ``problem`` at a fixed T (refine keeps it), lambda, kappa."""
    motion = replace(problem.motion, duration_s=float(duration_s), min_s=None, max_s=None)
    fitted = replace(problem, motion=motion).with_lam(lam)
    return replace(fitted, cloth=replace(fitted.cloth, sag=float(sag)))


def model_profile(problem: Problem, trajectory: Trajectory) -> np.ndarray:
    """The model's side-view profile at the stop, mean of the two hand columns, (N, 2) (m)."""
    from ..simulate import simulate

    stop = simulate(problem, trajectory, fold=False, warn_limits=False).cloth[-1]
    return 0.5 * (stop[:, 0][:, [0, 2]] + stop[:, -1][:, [0, 2]])


def identify_model(model: Problem, executed: Execution) -> Problem:
    """``model`` with lambda and kappa fitted to an execution's motion (``fit-lambda``).

    An execution that cannot identify them (:class:`~foldopt.errors.DataError`) leaves the
    model as it is.
    """
    from ..errors import DataError
    from ..identify import fit_lambda, markers_from_cloth

    k = int(executed.stop_index)
    data = markers_from_cloth(executed.t[: k + 1], executed.cloth[: k + 1], source="execution")
    try:
        fit = fit_lambda(model, data, fit_sag=True)
    except DataError:
        return model
    sag = model.cloth.sag if fit.sag is None else fit.sag
    return planning_model(model, model.motion.longest_s, fit.lam, sag)  # T is fixed


def propose(
    model: Problem,
    target: np.ndarray,
    base: Iteration,
    gain: float,
    law: str,
    start_xz: np.ndarray,
) -> tuple[np.ndarray, Plan]:
    """The next aim and plan from the ``base`` execution (module docstring).

    Raises:
        SolverError: The optimiser failed on the aim.
    """
    from ..planners import plan_optimize

    predicted = model_profile(model, base.plan.trajectory)
    error = base.measured.profile - target
    link = model.cloth.link_m
    if law in ("ilc", "identify") and base.plan.solution is not None:
        aim = predicted - gain * error
        proximity = ILC_PROXIMITY if law == "ilc" else IDENTIFY_PROXIMITY
    else:
        # what the planning model does not explain of the base execution, taken off the target
        full = correct_links(target - (base.measured.profile - predicted), link)
        aim = correct_links((1 - gain) * base.aim + gain * full, link)
        proximity = None
    plan = plan_optimize(
        aimed_problem(model, aim, start_xz),
        warm_start=base.plan.solution,
        proximity=proximity,
        warn_target=False,
    )
    return aim, plan
