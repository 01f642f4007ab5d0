"""What every cloth engine's run shares: input and settings checks, output times, the hand
path, the divergence check and the progress bar (the engines differ only in the cloth they
step)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Generator, Iterable, Iterator

import numpy as np

from ..errors import FoldoptWarning, PhysicsError, one_line
from .settings import PhysicsSettings

#: A joint farther than this (m), plus the cloth's own size, from the hands means divergence.
DIVERGE_M = 10.0


def checked_settings(settings) -> PhysicsSettings:
    """An engine's ``settings``: the default :class:`PhysicsSettings` for None.

    Raises:
        PhysicsError: Anything but a PhysicsSettings.
    """
    settings = PhysicsSettings() if settings is None else settings
    if not isinstance(settings, PhysicsSettings):
        raise PhysicsError(f"settings must be a PhysicsSettings, got {type(settings).__name__}")
    return settings


def check_inputs(rows, cols, link_m, hand_t, hand_pos, horizon_s, sample_dt_s):
    """Validate an engine's ``simulate_cloth`` inputs; return float arrays (hand_t, hand_pos)."""
    for name, n in (("rows", rows), ("cols", cols)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise PhysicsError(f"{name} must be an integer >= 2, got {n!r}")
    for name, value, positive in (
        ("link_m", link_m, True),
        ("sample_dt_s", sample_dt_s, True),
        ("horizon_s", horizon_s, False),
    ):
        number = isinstance(value, (int, float, np.integer, np.floating))
        if (
            not number
            or isinstance(value, bool)
            or not math.isfinite(value)
            or value < 0
            or (positive and value == 0)
        ):
            bound = "> 0" if positive else ">= 0"
            raise PhysicsError(f"{name} must be a finite number {bound}, got {value!r}")
    hand_t = np.asarray(hand_t, dtype=float)
    hand_pos = np.asarray(hand_pos, dtype=float)
    if hand_t.ndim != 1 or hand_t.size < 1:
        raise PhysicsError(f"hand_t must have shape (K,) with K >= 1, got {hand_t.shape}")
    if hand_pos.shape != (hand_t.size, 2, 3):
        raise PhysicsError(f"hand_pos must have shape ({hand_t.size}, 2, 3), got {hand_pos.shape}")
    if not np.all(np.isfinite(hand_t)):
        raise PhysicsError("hand_t contains NaN or inf")
    if not np.all(np.isfinite(hand_pos)):
        raise PhysicsError("hand_pos contains NaN or inf")
    if hand_t[0] != 0.0:
        raise PhysicsError(f"hand_t[0] must be 0, got {hand_t[0]!r}")
    if np.any(np.diff(hand_t) <= 0):
        raise PhysicsError("hand_t must be strictly increasing")
    return hand_t, hand_pos


def sample_times(t_end: float, dt: float) -> np.ndarray:
    """0, dt, 2 dt, ... up to ``t_end`` (s), plus ``t_end`` itself if off that grid."""
    t = np.arange(math.floor(t_end / dt + 1e-9) + 1) * dt
    if t_end - t[-1] > 1e-9 * max(1.0, t_end):
        t = np.append(t, t_end)
    return t


def kept_samples(t: np.ndarray, keep_from_s: float = 0.0, keep_every: int = 1) -> np.ndarray:
    """Indices of the samples ``t`` (s) a job sends back: those at or after ``keep_from_s``
    (s), every ``keep_every``-th of them, the last always.

    Raises:
        PhysicsError: ``keep_from_s`` is after the last sample.
    """
    first = int(np.searchsorted(t, keep_from_s - 1e-9))
    if first >= t.size:
        raise PhysicsError(f"keep_from_s = {keep_from_s} s is after the run's end {t[-1]} s")
    idx = np.arange(first, t.size, keep_every)
    return idx if idx[-1] == t.size - 1 else np.append(idx, t.size - 1)


def hands_at(times: np.ndarray, hand_t: np.ndarray, hand_pos: np.ndarray) -> np.ndarray:
    """(n, 2, 3) linear interpolation of the hand path at ``times`` (s), held past the end."""
    out = np.empty((times.size, 2, 3))
    for h in range(2):
        for c in range(3):
            out[:, h, c] = np.interp(times, hand_t, hand_pos[:, h, c])
    return out


class Samples:
    """The output array of a run, filled sample by sample with a divergence check: NaN, or a
    joint more than :data:`DIVERGE_M` plus the cloth's size from the hands' midpoint."""

    def __init__(self, t, hands, shape, size_m: float, engine: str) -> None:
        self.t, self.hands, self.engine = t, hands, engine
        self.reach = DIVERGE_M + size_m
        self.out = np.empty((t.size, *shape, 3))

    def put(self, k: int, x: np.ndarray, when: str, unstable: bool = False) -> None:
        """Store sample ``k``; raise :class:`PhysicsError` if the cloth diverged."""
        far = np.linalg.norm(x - 0.5 * (self.hands[k, 0] + self.hands[k, 1]), axis=-1).max()
        if unstable or not np.isfinite(far) or far > self.reach:
            raise PhysicsError(
                f"{self.engine} cloth simulation diverged {when} t = {self.t[k]:.4f} s "
                f"(try a smaller timestep_s)"
            )
        self.out[k] = x


class Progress:
    """A tqdm bar over simulated time (s), or nothing (no ``progress``, or no tqdm)."""

    def __init__(self, progress: bool, total_s: float, desc: str) -> None:
        self.bar = None
        if progress:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=round(total_s, 9), unit="sim s", desc=desc)

    def update(self, seconds: float) -> None:
        if self.bar is not None:
            self.bar.update(max(0.0, min(seconds, self.bar.total - self.bar.n)))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def each_once(
    entries: Iterator[tuple[int, object]], members: Iterable[int], engine: str
) -> Generator[tuple[int, object], None, None]:
    """A batched engine's entries ``(n, run or error)`` as they come, each of ``members``
    once: an error while they come is the entry of each member not yet given (as a whole
    call's error is every member's; one after every member was given, a
    :class:`~foldopt.errors.FoldoptWarning` naming ``engine``), and a member never given gets
    an error of its own. Closing it closes ``entries`` (the engine stops at once)."""
    left = set(members)
    try:
        for n, entry in entries:
            if n in left:
                left.discard(n)
                yield n, entry
    except Exception as exc:
        if not left:
            warnings.warn(
                f"{engine}: an error after every run was made: {one_line(exc)}",
                FoldoptWarning,
                stacklevel=2,
            )
        for n in sorted(left):
            yield n, exc
        return
    finally:  # closed by the caller, or done: the engine stops (if it can be stopped)
        close = getattr(entries, "close", None)
        if close is not None:
            close()
    for n in sorted(left):
        yield n, PhysicsError(f"{engine} returned no run for member {n}")
