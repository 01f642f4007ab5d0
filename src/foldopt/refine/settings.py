"""The settings of the refine loop, typed once: the defaults of :func:`~foldopt.refine.refine`,
:func:`foldopt.api.refine_to_folder` and ``foldopt refine`` all come from
:class:`RefineSettings`."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import SolverError

#: The update laws (:mod:`foldopt.refine`).
LAWS = ("ilc", "identify", "shift", "surrogate")
#: Where the ``surrogate`` law's sensitivity comes from: ``"surrogate"``, the cheaper cloth of
#: :func:`~foldopt.refine.surrogate.default_surrogate`; ``"physics"``, the executed physics
#: itself (the problem's ``[physics]``, its grid and step) as the executions' ensemble: each
#: unit step's members run from the same perturbed starts as the base's (common random
#: numbers), so that the finite differences are of the ensemble's mean
#: (:func:`~foldopt.refine.surrogate.physics_surrogate`).
SENSITIVITIES = ("surrogate", "physics")
#: Members of each execution on the physics by default (``foldopt refine --ensemble``; a
#: recorded trial is one). Measured (docs/refine.md, 10 executions, the surrogate law, the
#: plan re-run on 8 fresh members after the loop, their mean's error): paper_fold 11.8 mm
#: with single executions against 7.7 mm with ensembles of 4, small_cloth 6.2 against 5.0,
#: limit_bound 8.2 against 5.3; each execution 2-26 s on 2 cores.
ENSEMBLE = 4


@dataclass(frozen=True)
class RefineSettings:
    """The loop's settings, checked when made (:func:`check_settings`).

    Attributes:
        law: The update law, one of :data:`LAWS`; by default ``"surrogate"`` (a step through a
            cheaper physics cloth's sensitivity, :mod:`foldopt.refine.surrogate`).
        iterations: Most executions, the first included (>= 1).
        tol_m: Stop when the executed profile is within this RMS of the target (m, >= 0).
        gain: The first learning gain (> 0).
        min_gain: Stop when the gain would fall below this without improvement
            (0 < min_gain <= gain).
    """

    law: str = "surrogate"
    iterations: int = 10
    tol_m: float = 0.005
    gain: float = 1.0
    min_gain: float = 0.1

    def __post_init__(self) -> None:
        check_settings(self.iterations, self.tol_m, self.gain, self.min_gain, self.law)

    @classmethod
    def with_gain(cls, gain: float, **values) -> RefineSettings:
        """Settings with ``gain``, the default ``min_gain`` lowered to it where it is larger
        (``foldopt refine --gain`` sets the gain, not its floor), the other ``values`` as
        given."""
        return cls(gain=gain, min_gain=min(cls.min_gain, gain), **values)


def check_settings(iterations: int, tol_m: float, gain: float, min_gain: float, law: str):
    """Raise a one-line :class:`SolverError` for settings the loop cannot run with."""
    ok = iterations >= 1 and gain > 0 and 0 < min_gain <= gain and tol_m >= 0 and law in LAWS
    if not ok:
        raise SolverError(
            f"refine: need iterations >= 1, gain > 0, 0 < min_gain <= gain, tol >= 0 and a law "
            f"in {', '.join(LAWS)}; got {iterations}, {gain}, {min_gain}, {tol_m}, {law!r}"
        )
