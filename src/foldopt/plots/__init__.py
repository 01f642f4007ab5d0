"""Every figure, in the manner of the paper's Fig. 7 and 9-11. matplotlib is imported lazily.

Modules by stage: ``plan`` (side views, the profile at the stop, the joints), ``physics`` (a
verification against the physics cloth, a physics calibration), ``fold`` (the model's fold
phase, the fold search), ``identify`` (a lambda fit), ``refine`` (a refinement); ``common``
what they share. Every figure is written atomically (:func:`foldopt.util.atomic_write`), in the
format its file's suffix names.
"""

from .common import equal_limits, pyplot, save_figure, snapshot_indices
from .fold import fold_result, fold_robustness, fold_search, fold_views, learning
from .identify import lambda_fit
from .physics import physics_fit, verification
from .plan import joints, profile, side_view
from .refine import refinement

__all__ = [
    "equal_limits",
    "fold_result",
    "fold_robustness",
    "fold_search",
    "learning",
    "fold_views",
    "joints",
    "lambda_fit",
    "physics_fit",
    "profile",
    "pyplot",
    "refinement",
    "save_figure",
    "side_view",
    "snapshot_indices",
    "verification",
]
