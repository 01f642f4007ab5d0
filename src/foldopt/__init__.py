"""foldopt: trajectory optimisation for dynamic cloth folding.

The pipeline: a problem file becomes a :class:`Problem` (:func:`load_problem`), holding the
robot (:mod:`foldopt.robot`) and the cloth model (:mod:`foldopt.cloth`); :func:`simulate` runs
the forward problem on a :class:`Trajectory`.
"""

from .errors import (
    DataError,
    FoldoptError,
    FoldoptWarning,
    PhysicsError,
    ProblemError,
    ReachError,
    SolverError,
    TrajectoryError,
)

__version__ = "0.1.0"

from .cloth import ClothModel  # noqa: E402
from .problem import Problem, load_problem, problem_from_string  # noqa: E402
from .robot import Robot, load_robot  # noqa: E402
from .simulate import Simulation, simulate  # noqa: E402
from .trajectory import Trajectory, read_trajectory, write_trajectory  # noqa: E402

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
    "Simulation",
    "SolverError",
    "Trajectory",
    "TrajectoryError",
    "load_problem",
    "load_robot",
    "problem_from_string",
    "read_trajectory",
    "simulate",
    "write_trajectory",
    "__version__",
]
