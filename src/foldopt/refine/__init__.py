r"""Refinement: learn from the executed cloth until its physical shape at the stop is the target.

A plan exact in the model misses its target on a physical cloth by centimetres
(docs/physics.md); the paper traced its grasp failures to what the cloth really did and named
feedback from the executed cloth as the answer. For a motion that is repeated, the field's standard
answer is iterative learning control: execute, measure, correct, execute again. ``refine`` is
that loop, with the optimiser keeping every limit.

**Update law** (modifier adaptation on the optimiser's aim). The optimiser is asked for an
*aim* profile ``a_k`` (N, 2), not the target ``p``: it plans a trajectory whose model profile at
the stop is ``a_k`` (within the limits). Executing it gives the measured side-view profile
``y_k`` (the mean of the two hand columns, x-z, at the stop). The aim is corrected by the
measured error,

.. math:: a_{k+1} = \Pi\bigl(a_b - g_k\, (y_b - p)\bigr),

from the best execution so far, ``b``, where ``\Pi`` is the paper's link-length correction of a
side-view chain (Eq. 4-6, from the grasp outwards: the aim stays a cloth the model can take) and
the gain ``g_k`` starts at ``gain`` (default 1: the physical profile shifts about as the aim
does, so a full step cancels a bias that varies slowly with the aim). When an execution is
worse than the best, the gain halves and the next step starts again from the best. The start
grasp point stays where it was, so the cloth hangs the same before every execution.

**Safeguards.** The result is the best execution's plan, never a worse one, and never a plan
beyond a limit: every candidate comes from the optimiser and is checked on its 1 kHz samples; a
given plan beyond the limits (the paper method's) is executed and measured but never returned.
The loop stops at the tolerance, after ``iterations`` executions, or when the gain has halved
below ``min_gain`` without improvement.

**Laws.** ``shift`` (above, the planning model as the problem gives it); ``ilc`` (a step of the
model's own profile by the measured error, solved near the base trajectory: the optimiser's
profile stage with ``rho |x - x_b|^2`` added, a norm-optimal ILC step through the model's
sensitivity); ``identify`` (the ``ilc`` step on a planning model whose lambda and kappa are
re-fitted to the best execution by ``fit-lambda``, so that the step corrects only what the
re-fitted model does not explain); ``surrogate`` (no optimiser: smooth steps of the joints,
both hands alike, solved as a QP within every limit through the stop profile's sensitivity
measured on a cheaper physics cloth and corrected by each execution;
:mod:`foldopt.refine.surrogate`). Their measured behaviour is in docs/refine.md.

**Settings.** The law (default ``surrogate``), the most executions, the tolerance and the
gains are a :class:`RefineSettings` (:mod:`foldopt.refine.settings`), the defaults of
:func:`refine`, :func:`foldopt.api.refine_to_folder` and ``foldopt refine`` alike.

**The markers workflow.** :func:`refine_from_trial` (:mod:`foldopt.refine.trial`) adds a
recorded trial of a plan folder's plan to the history in its ``refine.json`` and makes one
update: the next plan to execute.

**The check.** The stop profile can be chaotic, so the best of the executions is an optimistic
draw; :func:`check_plan` re-runs the refined plan from perturbed settled states and gives what
to expect of it (:mod:`foldopt.refine.check`; ``foldopt refine`` does it by default).

**Executors.** Any :class:`~foldopt.execution.Executor`: the physics, a recorded trial, or the
model with other parameters standing in for reality (:mod:`foldopt.execution`).
"""

from .check import CHECK_RUNS, Check, check_plan, check_runs, refine_and_check, warn_if_lucky
from .history import RefineRecord, as_refined, restore_loop
from .law import Measured, correct_links, measure, propose
from .loop import Iteration, Loop, Refinement, refine, start_loop, trajectory_file
from .settings import LAWS, RefineSettings, check_settings
from .trial import refine_from_trial

__all__ = [
    "CHECK_RUNS",
    "LAWS",
    "Check",
    "Iteration",
    "Loop",
    "Measured",
    "RefineRecord",
    "RefineSettings",
    "Refinement",
    "as_refined",
    "check_plan",
    "check_runs",
    "check_settings",
    "correct_links",
    "measure",
    "propose",
    "refine",
    "refine_and_check",
    "refine_from_trial",
    "restore_loop",
    "start_loop",
    "trajectory_file",
    "warn_if_lucky",
]
