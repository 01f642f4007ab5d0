"""Recorded trials as an executor: a real robot's data standing where the simulator is."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import DataError
from .executor import Execution, Executor, grasp_path

if TYPE_CHECKING:
    from ..problem import Problem
    from ..trajectory import Trajectory

__all__ = ["HAND_TOLERANCE_M", "RecordedExecutor"]

#: Largest deviation (m) of a recorded trial's hands from the claimed trajectory's grasp points:
#: a tracking error of a few tenths of a mm plus marker noise of a good motion-capture system
#: (~0.5 mm), well below the 2 cm links of the paper's cloth.
HAND_TOLERANCE_M = 2e-3


class RecordedExecutor(Executor):
    """Recorded trials standing in for the executor: each trajectory is answered by the
    recording whose measured hands follow it.

    A recording is a marker file (:func:`foldopt.identify.read_markers`, format ``t,i,j,x,y,z``)
    of the problem's grid, its corners ``(1, 1)`` and ``(1, n)`` the hands. Its time base: the
    motion starts at file time ``time_offset_s`` (default: the file's first sample with both
    corners, as ``foldopt verify --export-markers`` writes it). A recording *matches* a
    trajectory when it covers the motion (to half a sample step) and its hands stay within
    ``tolerance_m`` of the trajectory's grasp points (linear between the trajectory's samples,
    held after the stop) at every recorded sample.

    Args:
        paths: One marker file or several.
        tolerance_m: Largest allowed hand deviation (m), default :data:`HAND_TOLERANCE_M`.
        time_offset_s: File time (s) of the start of the motion; default the first sample.

    Raises:
        DataError: No file given, or a bad tolerance.
    """

    def __init__(
        self,
        paths: str | Path | Sequence[str | Path],
        tolerance_m: float = HAND_TOLERANCE_M,
        time_offset_s: float | None = None,
    ) -> None:
        self.paths = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
        if not self.paths:
            raise DataError("RecordedExecutor: no marker file given")
        if not (isinstance(tolerance_m, (int, float)) and tolerance_m > 0):
            raise DataError(f"RecordedExecutor: tolerance_m must be > 0 (m), got {tolerance_m!r}")
        self.tolerance_m, self.time_offset_s = float(tolerance_m), time_offset_s
        self._cache: dict = {}

    def recording(self, path: Path, rows: int, cols: int) -> Execution:
        """The trial in ``path`` on a ``rows x cols`` grid (stop index not yet known: 0).

        Raises:
            DataError: The file cannot be read (see ``read_markers``), or samples precede
                ``time_offset_s``.
        """
        from .. import identify

        key = (str(path), rows, cols)
        if key not in self._cache:
            data = identify.read_markers(path, rows, cols)
            t0 = float(data.t[0]) if self.time_offset_s is None else float(self.time_offset_s)
            if data.t[0] < t0 - 1e-9:
                raise DataError(f"{path}: samples before time_offset_s = {t0} s")
            cloth = np.full((data.t.size, rows, cols, 3), np.nan)
            cloth[data.k, data.ij[:, 0] - 1, data.ij[:, 1] - 1] = data.xyz
            cloth[:, 0, 0], cloth[:, 0, -1] = data.hands[:, 0], data.hands[:, 1]
            self._cache[key] = Execution(
                t=data.t - t0,
                cloth=cloth,
                hands=data.hands,
                stop_index=0,
                source=str(path),
                engine="recorded",
                wall_time_s=0.0,
            )
        return self._cache[key]

    @staticmethod
    def deviation(rec: Execution, t: np.ndarray, hands: np.ndarray) -> tuple[float, float]:
        """Largest distance (m) of the recorded hands from the path ``hands`` at times ``t``,
        and the recorded time (s) where it occurs; inf if the recording ends before ``t[-1]``
        by more than half its sample step."""
        step = float(np.median(np.diff(rec.t))) if rec.t.size > 1 else 0.0
        if rec.t[-1] < t[-1] - 0.5 * step - 1e-9:
            return float("inf"), float(rec.t[-1])
        claimed = np.empty_like(rec.hands)
        for h in range(2):
            for c in range(3):
                claimed[:, h, c] = np.interp(rec.t, t, hands[:, h, c])
        dist = np.linalg.norm(rec.hands - claimed, axis=-1).max(axis=1)
        k = int(dist.argmax())
        return float(dist[k]), float(rec.t[k])

    def execute(self, problem: Problem, trajectory: Trajectory) -> Execution:
        """The recording that matches ``trajectory``, its stop at the sample nearest T.

        Raises:
            DataError: No recording matches; the message names the closest file, its
                deviation and where it occurs.
        """
        rows, cols = problem.cloth.rows, problem.cloth.cols
        t = np.asarray(trajectory.t, float)
        hands = grasp_path(problem, trajectory)
        best = None
        for path in self.paths:
            rec = self.recording(path, rows, cols)
            dev, when = self.deviation(rec, t, hands)
            if dev <= self.tolerance_m:
                stop = int(np.argmin(np.abs(rec.t - t[-1])))
                return replace(rec, stop_index=stop)
            if best is None or dev < best[0]:
                best = (dev, when, path)
        assert best is not None  # the constructor refuses an empty list of paths
        dev, when, path = best
        if not np.isfinite(dev):
            raise DataError(
                f"{path}: the recording ends at {when:.4f} s, before the trajectory's stop "
                f"{t[-1]:.4f} s"
            )
        others = f" (closest of {len(self.paths)} recordings)" if len(self.paths) > 1 else ""
        raise DataError(
            f"{path}: recorded hands deviate from the trajectory by {dev * 1e3:.2f} mm at "
            f"t = {when:.4f} s, more than the {self.tolerance_m * 1e3:.2f} mm tolerance{others}"
        )
