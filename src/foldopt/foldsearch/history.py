"""The search's record of evaluations: one JSON line per evaluation, appended as it finishes.

``OUT/evaluations.jsonl`` holds every evaluation of a fold search, in the order they finished
(which, on a cluster, is not the order they were asked for: ``index`` says that). Each line is
written whole, flushed and fsynced before the next, so an interrupted search leaves a file
whose lines are all complete except, at worst, a last one cut short, which reading cuts off the
file (a resumed search evaluates that candidate again). ``--resume`` reads it back:
evaluations already made are not run again.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..errors import DataError

__all__ = ["Evaluation", "History", "STATUSES"]

#: What became of a candidate: run and scored, out of the family's duration (no run), or a
#: physics run that failed (diverged): recorded, and the search goes on.
STATUSES = ("ok", "infeasible", "failed")


@dataclass(frozen=True)
class Evaluation:
    """One candidate motion and what the physics made of it.

    Attributes:
        index: Order in which the search asked for it (0, 1, ...); unique per stage.
        stage: ``"search"`` (the coarse cloth), ``"confirm"`` (the problem's cloth).
        generation: CMA-ES generation (search stage), or the rank confirmed (confirm stage).
        unit: The point of the unit cube (the optimiser's variables).
        params: The motion's parameters by name (its family's,
            :attr:`~foldopt.foldsearch.family.MotionFamily.parameters`) and ``duration_s``.
        status: One of :data:`STATUSES`.
        score: The score the optimiser saw (:mod:`~foldopt.foldsearch.capture`; a penalty above
            every real score for ``infeasible`` and ``failed``).
        runs: Physics runs it took.
        capture: :meth:`Capture.as_dict` of its (first) run, or None.
        members: For a robust score, the score of each perturbed run.
        error: The error's one-line message, for ``infeasible`` and ``failed``.
        wall_time_s: Wall time (s) of its runs.
    """

    index: int
    stage: str
    generation: int
    unit: tuple[float, ...]
    params: dict
    status: str
    score: float
    runs: int
    capture: dict | None = None
    members: tuple[float, ...] = ()
    error: str | None = None
    wall_time_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def graspable(self) -> bool:
        """The run gave a graspable fold."""
        return bool(self.capture and self.capture.get("graspable"))

    def as_dict(self) -> dict:
        """JSON-ready (a NaN or inf becomes None)."""
        d = asdict(self)
        d["unit"], d["members"] = list(self.unit), list(self.members)
        return _finite(d)

    @classmethod
    def from_dict(cls, d: dict, where: str) -> Evaluation:
        """From :meth:`as_dict`'s output; a malformed entry is a DataError naming ``where``."""
        try:
            ev = cls(
                index=int(d["index"]),
                stage=str(d["stage"]),
                generation=int(d["generation"]),
                unit=tuple(float(u) for u in d["unit"]),
                params=dict(d["params"]),
                status=str(d["status"]),
                score=float(d["score"]),
                runs=int(d["runs"]),
                capture=d.get("capture"),
                members=tuple(math.nan if v is None else float(v) for v in d.get("members", [])),
                error=d.get("error"),
                wall_time_s=float(d.get("wall_time_s") or 0.0),
                extra=dict(d.get("extra") or {}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"{where}: malformed evaluation ({type(exc).__name__}: {exc})"
            ) from None
        if ev.status not in STATUSES or not math.isfinite(ev.score):
            raise DataError(
                f"{where}: malformed evaluation (status {ev.status!r}, score {ev.score})"
            )
        return ev


def _finite(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _drop_last_line(path: Path) -> None:
    """Cut the file back to its last complete line (what follows is a write cut short)."""
    data = path.read_bytes()
    keep = data[: data.rfind(b"\n") + 1]
    with open(path, "r+b") as f:
        f.truncate(len(keep))
        f.flush()
        os.fsync(f.fileno())


class History:
    """The evaluations of a search, kept in a JSON-lines file (module docstring).

    Args:
        path: The file (created on the first append); None keeps them in memory only.
    """

    def __init__(self, path: str | os.PathLike | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.evaluations: list[Evaluation] = []

    @classmethod
    def load(cls, path: str | os.PathLike) -> History:
        """Read a search's file; a last line cut short (an interrupted write) is dropped.

        Raises:
            DataError: A line other than the last that is not a complete evaluation, or two
                evaluations of the same stage and index.
        """
        history = cls(path)
        p = Path(path)
        if not p.exists():
            return history
        try:
            lines = p.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise DataError(f"{p}: cannot read the search history ({exc})") from None
        seen = set()
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines):  # cut short by an interruption: evaluated again on resume
                    _drop_last_line(p)
                    break
                raise DataError(f"{p}: line {n} is not JSON") from None
            ev = Evaluation.from_dict(d, f"{p}: line {n}")
            if (ev.stage, ev.index) in seen:
                raise DataError(f"{p}: line {n}: {ev.stage} evaluation {ev.index} appears twice")
            seen.add((ev.stage, ev.index))
            history.evaluations.append(ev)
        return history

    def find(self, stage: str, index: int) -> Evaluation | None:
        """The evaluation of ``stage`` and ``index``, if recorded."""
        for ev in self.evaluations:
            if ev.stage == stage and ev.index == index:
                return ev
        return None

    def of_stage(self, stage: str) -> list[Evaluation]:
        """Evaluations of a stage, by index."""
        return sorted((e for e in self.evaluations if e.stage == stage), key=lambda e: e.index)

    def append(self, ev: Evaluation) -> None:
        """Record an evaluation, and write it to the file at once (flushed and fsynced)."""
        self.evaluations.append(ev)
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(ev.as_dict()) + "\n")
            f.flush()
            os.fsync(f.fileno())

    @property
    def name(self) -> str:
        """The history as an error message names it: its file, or "history" in memory."""
        return str(self.path or "history")

    @property
    def runs(self) -> int:
        """Physics runs taken so far (all stages)."""
        return sum(e.runs for e in self.evaluations)
