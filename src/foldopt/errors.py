"""Exceptions raised by foldopt.

Every error foldopt raises on purpose derives from :class:`FoldoptError`, so a caller (and the
CLI, which turns it into a one-line message and a non-zero exit) can catch them all at once.
"""

from __future__ import annotations


class FoldoptError(Exception):
    """Base class of every error foldopt raises on purpose."""


class ProblemError(FoldoptError):
    """A problem file is malformed: unknown key, wrong type, value out of range."""


class TrajectoryError(FoldoptError):
    """A trajectory is malformed (NaN, missing column, non-increasing time) or breaks a limit."""


class ReachError(FoldoptError):
    """A grasp point or target profile lies outside the robot's reachable set."""


class SolverError(FoldoptError):
    """An optimiser or time-parameterisation failed; the result is not usable."""


class DataError(FoldoptError):
    """Recorded data cannot be read or cannot identify what is asked of it."""


class PhysicsError(FoldoptError):
    """The physics simulation could not be built or diverged."""


class RunFailedError(PhysicsError):
    """One physics run of a batch failed (diverged, bad input, a lost worker).

    Attributes:
        run: The run's name (its job's label).
        reason: ``"<ErrorType>: <message>"`` of what ended it.
        expected: It ended as foldopt says a run can end (a FoldoptError: divergence, bad
            input); False for a bug in an engine or a lost worker.
    """

    def __init__(self, run: str, reason: str, expected: bool = True) -> None:
        super().__init__(f"{run}: {reason}")
        self.run, self.reason, self.expected = run, reason, expected


class FoldoptWarning(UserWarning):
    """Something works but not as asked (a profile cut or extended, a target reached in part)."""


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type's name if it has none)."""
    text = str(exc).strip()
    return (text.splitlines() or [type(exc).__name__])[0]
