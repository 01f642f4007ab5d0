"""Carrying out trajectories: every physics run of foldopt goes through here.

- :mod:`~foldopt.execution.jobs`: :class:`PhysicsJob` (one cloth run as data),
  :class:`RunOutcome`, :func:`run_job`.
- :mod:`~foldopt.execution.runner`: :class:`Runner`, where jobs run (serial, local worker
  processes, a Dask cluster).
- :mod:`~foldopt.execution.executor`: the :class:`Executor` interface the loops call,
  :class:`Execution`, and :class:`PhysicsExecutor` (a trajectory to jobs, on a runner).
- :mod:`~foldopt.execution.model`: :class:`ModelExecutor`, the model as a stand-in.
- :mod:`~foldopt.execution.recorded`: :class:`RecordedExecutor`, recorded trials.
- :mod:`~foldopt.execution.ensemble`: :func:`run_ensemble`, perturbed copies of one run and
  the spread of their figures.
"""

from .ensemble import Ensemble, Member, run_ensemble, spread
from .executor import Execution, Executor, PhysicsExecutor, physics_job, physics_sample_step
from .jobs import DEFAULT_PERTURB_M, PhysicsJob, RunOutcome, run_job
from .model import MODEL_PARAMETERS, ModelExecutor
from .recorded import HAND_TOLERANCE_M, RecordedExecutor
from .runner import Runner, local_cluster

__all__ = [
    "DEFAULT_PERTURB_M",
    "HAND_TOLERANCE_M",
    "MODEL_PARAMETERS",
    "Ensemble",
    "Execution",
    "Executor",
    "Member",
    "ModelExecutor",
    "PhysicsExecutor",
    "PhysicsJob",
    "RecordedExecutor",
    "RunOutcome",
    "Runner",
    "local_cluster",
    "physics_job",
    "physics_sample_step",
    "run_ensemble",
    "run_job",
    "spread",
]
