"""The search: residuals of parameter vectors as batches of physics runs, least squares on them.

Steps 2-4 of the method in the package doc (:mod:`foldopt.identify.physics`): the residuals
(:class:`_Evaluator`), the continued search (:func:`fit_physics`) and the uncertainty at the
optimum; the result is made by :func:`~foldopt.identify.physics.result.build_result`.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import replace

import numpy as np

from ...errors import DataError, FoldoptError, SolverError
from ...util import progress_bar
from .. import uncertainty as unc
from ..markers import MarkerData
from ..prepare import SMOOTH_S
from .parameters import (
    BOUNDS,
    CHAOS_MEMBERS,
    CHAOS_PERTURB_M,
    DEFAULT_BUDGET,
    DEFAULT_FIT,
    DIVERGED_M,
    FD_STEP,
    KEYS,
    SD_STEP,
    STAGES,
)
from .result import PhysicsFit, build_result
from .trial import Trial, prepare_trial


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
        from ...execution import PhysicsJob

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
        spent = np.asarray(z0, float) if ev.best is None else ev.best[1]
        return spent, f"stopped: {exc}", True
    z = np.asarray(res.x, float)
    best = ev.best
    assert best is not None  # least_squares has evaluated z0 at least
    if z.tobytes() not in ev.cache or unc.sumsq(fun(z)) > best[0]:
        z = best[1]
    return z, str(res.message), False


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


def _checked(problem, trials, fit, budget, smooth_s) -> tuple[tuple[str, ...], list[Trial]]:
    """The fitted keys and the prepared trials; an error for bad ones or too small a budget."""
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
    return keys, trials


def _job_runner(stack: contextlib.ExitStack, runner, budget: int, progress: bool):
    """A function running a list of physics jobs on ``runner`` (opened on ``stack``; default a
    local cluster), each batch counted on a progress bar of ``budget`` runs."""
    from ...execution import Runner

    opened = stack.enter_context((Runner() if runner is None else runner).open())
    bar = stack.enter_context(progress_bar(budget, "fit-physics (budget)", progress))

    def run_jobs(jobs):
        out = opened.run(jobs, progress=False)
        if bar is not None:
            bar.update(len(jobs))
        return out

    return run_jobs


def _continued_search(ev: _Evaluator, z0, lo, hi):
    """The search with continuation (:data:`STAGES`): the trials' beginnings first, then the
    whole trials from there; (z, message, budget_spent)."""
    p, n = len(ev.keys), len(ev.trials)
    z, spent = z0, False
    for fraction in STAGES[:-1]:
        part = [tr.until(fraction) for tr in ev.trials]
        early = _Evaluator(ev.problem, part, ev.keys, ev.budget - ev.used, ev.runner)
        z, _, spent = _search(early, z, lo, hi, reserve=n * (2 + 3 * p + CHAOS_MEMBERS))
        ev.used += early.used
        if spent:
            break
    z, message, spent_now = _search(ev, z, lo, hi, reserve=(2 * p + CHAOS_MEMBERS) * n)
    return z, message, spent or spent_now


def fit_physics(
    problem,
    trials,
    fit=None,
    budget: int | None = None,
    runner=None,
    progress: bool = False,
    smooth_s: float = SMOOTH_S,
) -> PhysicsFit:
    """Fit ``[physics]`` parameters to recorded trials (method in the package doc).

    Args:
        problem: The :class:`~foldopt.problem.Problem`: its cloth grid and ``[physics]``
            (start values and every setting not fitted, e.g. ``grid`` for a coarse physics).
        trials: :class:`~foldopt.identify.MarkerData` (or prepared :class:`Trial`) list.
        fit: Problem-file keys to fit (:data:`KEYS`); default :data:`DEFAULT_FIT`.
        budget: Most physics runs of the whole fit (start, search and uncertainty); default
            :data:`DEFAULT_BUDGET`.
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
    fit = DEFAULT_FIT if fit is None else fit
    budget = DEFAULT_BUDGET if budget is None else budget
    keys, trials = _checked(problem, trials, fit, budget, smooth_s)
    lo = np.log([BOUNDS[k][0] for k in keys])
    hi = np.log([BOUNDS[k][1] for k in keys])
    phys = problem.physics
    start = {
        k: min(max(float(getattr(phys, KEYS[k][0])), BOUNDS[k][0]), BOUNDS[k][1]) for k in keys
    }
    z0 = np.log([start[k] for k in keys])
    with contextlib.ExitStack() as stack:
        ev = _Evaluator(problem, trials, keys, budget, _job_runner(stack, runner, budget, progress))
        r0 = ev.batch([z0])[0]
        z, message, spent = _continued_search(ev, z0, lo, hi)
        r = ev.batch([z])[0]
        # one batch of physics runs; a step may pass a bound by SD_STEP: still a valid setting
        J = unc.central_jacobian(ev.batch, z, SD_STEP, batched=True)
        sd_stat, sd_chaos, sd, effect = _uncertainty(ev, z, r, J)
    sds = (sd, sd_stat, sd_chaos)
    return build_result(ev, keys, z, z0, start, r0, sds, effect, lo, hi, message, spent, start_time)
