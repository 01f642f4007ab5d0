"""foldopt: trajectory optimisation for dynamic cloth folding.

The pipeline: a problem file becomes a :class:`Problem` (:func:`load_problem`), holding the
robot (:mod:`foldopt.robot`) and the cloth model (:mod:`foldopt.cloth`); :func:`simulate` runs
the forward problem on a :class:`Trajectory`; :func:`solve` plans a :class:`~foldopt.plan.Plan`,
:func:`verify` runs a trajectory on the physics cloth, :func:`fit_lambda` identifies lambda from
recorded markers. (``solve``, ``verify`` and ``fit_lambda`` are imported on first use: they pull
in toppra, MuJoCo and SciPy.)
"""

from .errors import (
    DataError,
    FoldoptError,
    FoldoptWarning,
    PhysicsError,
    ProblemError,
    ReachError,
    RunFailedError,
    SolverError,
    TrajectoryError,
)

__version__ = "0.1.0"

from .cloth import ClothModel  # noqa: E402
from .problem import Problem, load_problem, problem_from_string  # noqa: E402
from .robot import Robot, load_robot  # noqa: E402
from .simulate import Simulation, simulate  # noqa: E402
from .trajectory import Trajectory, read_trajectory, write_trajectory  # noqa: E402

_LAZY = {
    "solve": ("foldopt.planners", "solve"),
    "verify": ("foldopt.verify", "verify"),
    "fit_lambda": ("foldopt.identify", "fit_lambda"),
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'foldopt' has no attribute {name!r}")


__all__ = [
    "ClothModel",
    "DataError",
    "FoldoptError",
    "FoldoptWarning",
    "PhysicsError",
    "Problem",
    "ProblemError",
    "ReachError",
    "Robot",
    "RunFailedError",
    "Simulation",
    "SolverError",
    "Trajectory",
    "TrajectoryError",
    "load_problem",
    "load_robot",
    "problem_from_string",
    "read_trajectory",
    "fit_lambda",
    "simulate",
    "solve",
    "verify",
    "write_trajectory",
    "__version__",
]
