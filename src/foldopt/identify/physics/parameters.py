"""The fittable ``[physics]`` keys, their search bounds and the constants of the fit's method.

The method is in the package doc (:mod:`foldopt.identify.physics`); its steps refer to these.
"""

from __future__ import annotations

from ...execution.jobs import DEFAULT_PERTURB_M

#: Fittable ``[physics]`` keys (problem-file names) -> (PhysicsSettings attribute, unit).
KEYS = {
    "drag_normal": ("drag_normal", ""),
    "drag_tangential": ("drag_tangential", ""),
    "membrane_stiffness": ("membrane_stiffness", "N/m"),
    "bending_stiffness": ("bending_stiffness", "N m"),
    "damping": ("damping", "s"),
    "mass": ("mass_kg", "kg"),
}
#: Search bounds of each key (its unit in :data:`KEYS`): wide enough for any cloth, from a
#: silk scarf to a towel (the defaults: C_n 1.2, C_t 0.02, 2000 N/m, 1e-5 N m, 1e-4 s, 0.03 kg).
BOUNDS = {
    "drag_normal": (0.05, 20.0),
    "drag_tangential": (1e-4, 1.0),
    "membrane_stiffness": (20.0, 1e5),
    "bending_stiffness": (1e-8, 1e-3),
    "damping": (1e-7, 1e-2),
    "mass": (1e-3, 1.0),
}
DEFAULT_FIT = ("drag_normal", "membrane_stiffness", "bending_stiffness", "damping")
DEFAULT_BUDGET = 200  #: default most physics runs of a fit
FD_STEP = 0.02  #: forward-difference step in log parameters during the search (2 %)
SD_STEP = 0.05  #: central-difference step in log parameters for the uncertainty (5 %)
#: Runs per trial at the optimum from settled states perturbed by ``CHAOS_PERTURB_M`` (the
#: chaos term of the uncertainty, package doc step 4)
CHAOS_MEMBERS = 4
CHAOS_PERTURB_M = DEFAULT_PERTURB_M  #: RMS perturbation (m) of the settled state, chaos term
IDENTIFIED_FACTOR = 1.5  #: identified: 95 % interval within this factor of the estimate
DIVERGED_M = 1.0  #: residual (m) per coordinate of a run that diverged
#: continuation: fit the trials' first halves, then the whole (fractions of each duration)
STAGES = (0.5, 1.0)
