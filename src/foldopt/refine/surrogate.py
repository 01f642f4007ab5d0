r"""The ``surrogate`` law of :mod:`foldopt.refine`: a step through a cheaper physics cloth.

The ``ilc`` law steps through the algebraic model's sensitivity of the stop profile; on the
physics that sensitivity is 2-9 times too weak and points elsewhere (docs/refine.md), so
its steps stall. This law takes the sensitivity from a *surrogate*: a cheaper physics cloth (by
default the problem's ``[physics]`` on half the grid, at a 1 ms step, :func:`surrogate_cloth`),
whose stop profile responds to a change of the motion much as the executed cloth's does, even
where the two profiles differ by a centimetre or two.

**The step.** The base (the best execution so far) is changed by smooth steps, the same for
both hands (a symmetric motion stays symmetric):

.. math:: q(t) = q_b(t) + \sum_i c_i\, s_i\, \sigma\bigl((t - a_i) / w\bigr),

``sigma(u) = 10u^3 - 15u^4 + 6u^5`` on [0, 1] (0 before, 1 after: rest to rest), ``STEPS``
transitions of width ``w = 2T / (STEPS + 1)`` spread over the motion for the sliders and as many
for the wrists, scaled by ``s_i`` (``SCALE``: 5 mm, 0.05 rad per unit). The start stays where it
was (so the cloth hangs the same before every execution), the motion still ends at rest at T,
and the samples stay the base's. The surrogate runs the base and each unit step once (one
batch, ``2 STEPS + 1`` runs): its finite differences give the sensitivity ``J`` of the stop
profile, once, at the given plan. The step solves

.. math:: \min_c\; \lVert (y_b - p) + J c \rVert^2 \quad \text{s.t.}\;
          |c_i| \le g\, R,\ \text{every limit on every sample},

a convex QP (qpOASES, an active-set method, through CasADi's ``conic`` interface:
:func:`least_squares_qp`): ``y_b`` the executed profile, ``p`` the target, ``R`` the trust radius
(``RADIUS`` units at gain ``g = 1``; the loop halves ``g`` after a worse execution). The speeds
and accelerations are the samples' finite differences, as
:func:`~foldopt.trajectory.check_limits` measures them (at rest before and after), held within
``MARGIN`` of the limits (or the base's own value, if it is nearer a limit), so the step is
within every limit by construction and checked on its samples again. After each execution,
``J`` is corrected by the change it measured from its base (Broyden's secant update): the
surrogate gives the first sensitivity, the executed cloth corrects it where the steps go.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import SolverError
from ..execution.executor import Execution, Executor
from ..plan import QP_STATUS, Plan, finish_plan
from ..problem import Problem
from ..trajectory import Trajectory, sample_rates
from .law import measure

#: Smooth steps per joint kind (slider, wrist). Measured on paper_fold: with 6 the
#: predicted floor was 7-11 mm and the executions stalled at 12.3 mm; with 10, 8.4 mm.
STEPS = 10
#: Size of a unit step: slider (m), wrist (rad).
SCALE = (0.005, 0.05)
#: Trust radius at gain 1 (units of ``SCALE``). Measured on small_cloth: at 1 and
#: 2 every step was worse than its base; at 0.5 most steps improve.
RADIUS = 0.5
#: Share of a speed or acceleration limit a step may use, and how far (m, rad) it stays inside
#: a joint's range (or the base's own value, if nearer), above the QP solver's tolerances; the
#: samples are checked again.
MARGIN = 0.999
POSITION_MARGIN = 1e-6
#: Default surrogate: the problem's physics on (about) half its grid, at this step (s).
SURROGATE_STEP_S = 1e-3


def surrogate_cloth(problem: Problem) -> dict:
    """The default surrogate's ``[physics]`` overrides: a 1 ms step, on the coarsest grid of
    square cells (the physics needs them) with at most about half the rows, else the
    problem's own grid (:class:`~foldopt.execution.PhysicsExecutor` settings)."""
    rows, cols = problem.physics.grid or (problem.cloth.rows, problem.cloth.cols)
    g = math.gcd(rows - 1, cols - 1)  # grids of square cells: k (rows-1)/g + 1 rows, k = 1..g
    k = max(
        (k for k in range(1, g + 1) if k * (rows - 1) // g + 1 <= max(3, -(-rows // 2))),
        default=g,
    )
    grid = (k * (rows - 1) // g + 1, k * (cols - 1) // g + 1)
    return {"grid": grid, "timestep_s": SURROGATE_STEP_S}


def default_surrogate(problem: Problem, runner=None, progress: bool = False):
    """The surrogate law's default cheaper physics: a
    :class:`~foldopt.execution.PhysicsExecutor` on :func:`surrogate_cloth`, the stop profile
    only (no fold horizon), its runs on ``runner`` (a :class:`~foldopt.execution.Runner`)."""
    from ..execution import PhysicsExecutor

    return PhysicsExecutor(
        surrogate_cloth(problem), horizon_s=0.0, runner=runner, progress=progress
    )


def physics_surrogate(executor=None, runner=None, progress: bool = False):
    """The executed physics as the surrogate: ``executor`` (a
    :class:`~foldopt.execution.PhysicsExecutor`: its ensemble, seeds and overrides, so that
    member k of every trajectory starts as the executions' member k) for the stop profile only
    (no fold horizon), its runs on ``runner`` unless the executor names its own place; anything
    else (a recorded trial's executor, None) stands for the problem's own ``[physics]``, one run
    a trajectory."""
    from ..execution import PhysicsExecutor

    if not isinstance(executor, PhysicsExecutor):
        executor = PhysicsExecutor()
    place = runner if executor.runner.is_default else executor.runner
    return executor.but(horizon_s=0.0, keep_from_stop=False, runner=place, progress=progress)


def smooth_steps(t: np.ndarray, n: int = STEPS) -> np.ndarray:
    """``n`` rest-to-rest smooth steps over the motion ``t`` (K,), (K, n), each 0 -> 1."""
    t = np.asarray(t, float)
    T = float(t[-1])
    w = 2.0 * T / (n + 1)
    u = np.clip((t[:, None] - np.linspace(0.0, T - w, n)[None, :]) / w, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def _displacement(t: np.ndarray) -> np.ndarray:
    """(K * 4, 2 STEPS): the joint samples' change (row-major (K, 4)) per unit coefficient."""
    steps = smooth_steps(t)
    out = np.zeros((len(t), 4, 2 * STEPS))
    for kind in range(2):  # slider, wrist; both hands alike
        cols = slice(kind * STEPS, (kind + 1) * STEPS)
        out[:, kind, cols] = out[:, kind + 2, cols] = SCALE[kind] * steps
    return out.reshape(len(t) * 4, 2 * STEPS)


def stepped(trajectory: Trajectory, c: np.ndarray, robot) -> Trajectory:
    """``trajectory`` changed by the step coefficients ``c`` (2 STEPS,), grasp points filled."""
    t = trajectory.t
    dq = (_displacement(t) @ np.asarray(c, float)).reshape(len(t), 4)
    return Trajectory(t, trajectory.q + dq).with_grasp(robot)


@dataclass(frozen=True)
class Sensitivity:
    """The sensitivity of the stop profile to the step coefficients.

    Attributes:
        jacobian: d(profile) / dc, (2N, 2 STEPS) (m per unit): the surrogate's finite
            differences, then secant-corrected.
        runs: Surrogate runs it took.
    """

    jacobian: np.ndarray
    runs: int

    def corrected(self, c: np.ndarray, change: np.ndarray) -> Sensitivity:
        """Broyden's update by an executed step ``c`` and the measured profile change."""
        c = np.asarray(c, float)
        if float(c @ c) < 1e-24:  # no step: nothing to learn from
            return self
        J = self.jacobian
        J = J + np.outer(np.ravel(change) - J @ c, c) / float(c @ c)
        return Sensitivity(J, self.runs)


def sensitivity(problem: Problem, trajectory: Trajectory, surrogate: Executor) -> Sensitivity:
    """The surrogate's finite differences at ``trajectory``: one batch of 2 STEPS + 1
    executions (of its ensemble's mean, where it runs ensembles: K members each).

    Raises:
        PhysicsError: A surrogate run failed (the executor's error).
    """
    n = 2 * STEPS
    trajs = [trajectory] + [stepped(trajectory, np.eye(n)[i], problem.robot) for i in range(n)]
    runs = []
    for r in surrogate.execute_many(problem, trajs):
        if not isinstance(r, Execution):
            raise r
        runs.append(r)
    target = problem.target_profile
    profiles = [measure(problem, r, target).profile for r in runs]
    J = np.stack([(p - profiles[0]).ravel() for p in profiles[1:]], axis=1)
    return Sensitivity(J, sum(len(r.members or (r,)) for r in runs))  # an ensemble's members


def limit_rows(trajectory: Trajectory, limits, n: int) -> tuple[np.ndarray, ...]:
    """The step's limits as rows ``lower <= A c <= upper`` of the coefficients ``c`` (n,).

    Per joint: the speed and the acceleration of every sample (finite differences, at rest
    before and after, as :func:`~foldopt.trajectory.check_limits` measures them) within
    ``MARGIN`` of its limit (or the base's own value, if it is nearer the limit), and every
    sample's position within ``POSITION_MARGIN`` of the joint's range (or the base's own value).

    Returns:
        ``A`` (R, n), ``lower`` (R,) and ``upper`` (R,).
    """
    t, q = trajectory.t, trajectory.q
    K = len(t)
    D = _displacement(t).reshape(K, 4, n)  # the joints' change per unit coefficient
    # finite differences are linear: the step's rates are the base's plus the steps', as
    # check_limits measures both
    v0, a0 = sample_rates(t, q)
    Dv, Da = sample_rates(t, D)
    rows, lower, upper = [], [], []
    for j in range(4):
        vlim = np.minimum(
            limits.velocity[j], np.maximum(MARGIN * limits.velocity[j], np.abs(v0[:, j]))
        )
        alim = np.minimum(
            limits.acceleration[j], np.maximum(MARGIN * limits.acceleration[j], np.abs(a0[:, j]))
        )
        lo = np.minimum(q[:, j], limits.lower[j] + POSITION_MARGIN)
        hi = np.maximum(q[:, j], limits.upper[j] - POSITION_MARGIN)
        rows += [Dv[:, j, :], Da[:, j, :], D[:, j, :]]
        lower += [-vlim - v0[:, j], -alim - a0[:, j], lo - q[:, j]]
        upper += [vlim - v0[:, j], alim - a0[:, j], hi - q[:, j]]
    return np.vstack(rows), np.concatenate(lower), np.concatenate(upper)


def step_within_limits(
    trajectory: Trajectory, limits, error: np.ndarray, jacobian: np.ndarray, radius: float
) -> np.ndarray:
    """The step coefficients of the QP in the module docstring (:func:`limit_rows`, and
    ``|c_i| <= radius``), by qpOASES.

    Raises:
        SolverError: The QP has no solution (the base beyond a limit where no step can bring
            it back) or qpOASES failed.
    """
    J = np.asarray(jacobian, float)
    A, lower, upper = limit_rows(trajectory, limits, J.shape[1])
    return least_squares_qp(J, np.ravel(error), A, lower, upper, radius)


def least_squares_qp(
    J: np.ndarray,
    e: np.ndarray,
    A: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    radius: float,
) -> np.ndarray:
    """``argmin_c |e + J c|^2`` s.t. ``lower <= A c <= upper`` and ``|c_i| <= radius``.

    Solved by qpOASES through CasADi's ``conic`` interface: an active-set method, so the
    constraints it holds active are met exactly (to round-off). A positive semi-definite
    ``J^T J`` (fewer profile coordinates than coefficients) is allowed; a solution is then one
    of many with the least error. The rows are scaled to unit norm and the objective to a unit
    largest curvature first (the solution is the same, the solver's tolerances mean the same
    whatever the units); rows no coefficient moves are checked here and left out.

    Raises:
        SolverError: No ``c`` meets the constraints, or qpOASES failed.
    """
    import contextlib
    import io

    import casadi as ca

    n = J.shape[1]
    norm = np.linalg.norm(A, axis=1)
    fixed = norm == 0
    if np.any(lower[fixed] > 0) or np.any(upper[fixed] < 0):
        raise SolverError(
            "refine (surrogate): the step's QP has no solution (the base is beyond a limit "
            "where no step changes it)"
        )
    A, lower, upper, norm = A[~fixed], lower[~fixed], upper[~fixed], norm[~fixed]
    H, g = J.T @ J, J.T @ e
    curvature = float(np.max(np.diag(H), initial=0.0)) or 1.0
    qp = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(len(A), n)}
    options: dict[str, Any] = {
        "printLevel": "none",
        "hessian_type": "semidef",
        "error_on_fail": False,
    }
    # CasADi's qpOASES prints its licence on every solver it makes, through Python's stdout
    with contextlib.redirect_stdout(io.StringIO()):
        solver = ca.conic("surrogate_step", "qpoases", qp, options)
        solution = solver(
            h=H / curvature,
            g=g / curvature,
            a=A / norm[:, None],
            lba=lower / norm,
            uba=upper / norm,
            lbx=-radius,
            ubx=radius,
        )
    stats = solver.stats()
    c = np.asarray(solution["x"], float).ravel()
    if not stats.get("success") or not np.all(np.isfinite(c)):
        raise SolverError(
            f"refine (surrogate): the step's QP failed (qpOASES: {stats.get('return_status')})"
        )
    return c


@dataclass(frozen=True)
class SurrogateRecord:
    """What a surrogate step adds to its plan (``plan.json``)."""

    radius: float
    predicted_rms_m: float
    surrogate_runs: int
    coefficients: np.ndarray

    def as_dict(self) -> dict:
        return {
            "law": "surrogate",
            "steps": STEPS,
            "scale": list(SCALE),
            "radius": self.radius,
            "predicted_rms_m": self.predicted_rms_m,
            "surrogate_runs": self.surrogate_runs,
            "coefficients": self.coefficients,
        }


def surrogate_step(
    model: Problem, target: np.ndarray, base, gain: float, sens: Sensitivity
) -> tuple[np.ndarray, Plan]:
    """The next aim (the profile the step predicts) and plan from the ``base`` execution.

    Raises:
        SolverError: The QP failed.
    """
    started = time.perf_counter()
    error = base.measured.profile - target
    radius = gain * RADIUS
    c = step_within_limits(base.plan.trajectory, model.robot.limits, error, sens.jacobian, radius)
    predicted = base.measured.profile + (sens.jacobian @ c).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((predicted - target) ** 2, axis=1))))
    traj = stepped(base.plan.trajectory, c, model.robot)
    plan = finish_plan(
        model,
        base.plan.method,
        QP_STATUS,
        traj,
        predicted,
        time.perf_counter() - started,
        0.0,
        0,
        SurrogateRecord(radius, rms, sens.runs, c),
        warn_target=False,
    )
    return predicted, plan
