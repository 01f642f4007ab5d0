"""The fold search: motions that fold the cloth, found with the physics in the loop.

- :mod:`~foldopt.foldsearch.family`: the pull-and-swing motion family, within every limit by
  construction;
- :mod:`~foldopt.foldsearch.capture`: the capture goal and its smooth score;
- :mod:`~foldopt.foldsearch.perturb`: the perturbation set and the success rate;
- :mod:`~foldopt.foldsearch.history`: the evaluations file a search appends to and resumes from;
- :mod:`~foldopt.foldsearch.start`: where the search starts (an earlier fold, ``[search]
  start``, the paper's motion in outline);
- :mod:`~foldopt.foldsearch.runner`: candidates run on an executor, their evaluations recorded
  (the screened robust mode, the trial runner);
- :mod:`~foldopt.foldsearch.cmaes`: one CMA-ES stage, generation by generation;
- :mod:`~foldopt.foldsearch.robust`: the robust stage (fresh draws, restarts, pooled ranking);
- :mod:`~foldopt.foldsearch.search`: the stages in order, :func:`fold_search`
  (:func:`fold_search_on`: on the physics, where a runner says);
- :mod:`~foldopt.foldsearch.confirm`: confirmation on the problem's cloth, trials under the
  perturbation set.
"""

from .capture import Capture, CaptureGoal, capture, goal_of
from .confirm import trials_of
from .family import FAMILIES, PARAMETERS, InfeasibleMotionError, MotionFamily, family_of
from .history import Evaluation, History
from .perturb import FACTORS, Perturbation, sample_perturbations, success_rate
from .search import SearchOutcome, fold_search, fold_search_on, search_cloth
from .start import start_from, start_of, start_point

__all__ = [
    "FACTORS",
    "FAMILIES",
    "PARAMETERS",
    "Capture",
    "CaptureGoal",
    "Evaluation",
    "History",
    "InfeasibleMotionError",
    "MotionFamily",
    "Perturbation",
    "SearchOutcome",
    "capture",
    "family_of",
    "fold_search",
    "fold_search_on",
    "goal_of",
    "sample_perturbations",
    "search_cloth",
    "start_from",
    "start_of",
    "start_point",
    "success_rate",
    "trials_of",
]
