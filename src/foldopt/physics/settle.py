"""The settled hanging state of the cloth, computed once and reused.

Before every motion the cloth settles under gravity with its corners held at the hands' start
positions (``PhysicsSettings.settle_s``, about a third of a paper_fold run). The settled state
depends only on the simulated grid, the link, the two start points, the settings and the engine,
so it is computed once per such combination and reused:

- in memory, within a process (the last :data:`MEMORY_SIZE` states);
- on disk, as ``<key>.npz`` in the cache folder (``$FOLDOPT_CACHE``, default
  ``~/.cache/foldopt``, subfolder ``settle``), written atomically
  (:func:`foldopt.util.atomic_write`: a temporary file, then ``os.replace``). A file that cannot
  be read, or whose stored key, size or values do not fit, is ignored and recomputed, never
  trusted.

The key is a SHA-256 hash of every input of the settle, conservatively all of them: the cache
format, the engine and its version, the simulated grid and link, the exact start points and
*every* :class:`PhysicsSettings` field (including those that only act after the settle), so a
changed setting never reuses a stale state. The stored state is MuJoCo's full integration state
(``mjSTATE_INTEGRATION``: time, qpos, qvel, warm start, applied forces ...), so a run from a
reused state is bit-identical to one that settles from scratch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FoldoptWarning
from ..util import atomic_write
from .settings import PhysicsSettings

__all__ = ["SettledState", "cache_folder", "settle_key", "settled_state"]

#: Bump when the settle procedure changes: older cache files then no longer match.
CACHE_FORMAT = 3
#: Number of settled states kept in memory.
MEMORY_SIZE = 8
_MEMORY: OrderedDict[str, np.ndarray] = OrderedDict()


@dataclass(frozen=True)
class SettledState:
    """A settled cloth.

    Attributes:
        key: The cache key (hex SHA-256) of the inputs.
        state: MuJoCo's ``mjSTATE_INTEGRATION`` vector of the settled cloth.
        source: ``"computed"``, ``"memory"`` or ``"disk"``.
    """

    key: str
    state: np.ndarray
    source: str

    @property
    def reused(self) -> bool:
        """True if the state came from a cache."""
        return self.source != "computed"


def cache_folder(cache_dir: str | os.PathLike | None = None) -> Path:
    """The settle cache folder: ``cache_dir``, else ``$FOLDOPT_CACHE``, else ``~/.cache/foldopt``,
    each with the subfolder ``settle``."""
    if cache_dir is None:
        cache_dir = os.environ.get("FOLDOPT_CACHE") or Path.home() / ".cache" / "foldopt"
    return Path(cache_dir) / "settle"


def settle_key(
    rows: int,
    cols: int,
    link_m: float,
    hand_start: np.ndarray,
    settings: PhysicsSettings,
    engine: str,
    version: str,
) -> str:
    """Hex SHA-256 of every input of the settle (floats by their exact ``repr``)."""
    fields = {k: repr(v) for k, v in dataclasses.asdict(settings).items()}
    data = {
        "format": CACHE_FORMAT,
        "engine": engine,
        "version": version,
        "grid": [int(rows), int(cols)],
        "link_m": repr(float(link_m)),
        "hand_start": [repr(float(x)) for x in np.asarray(hand_start, float).ravel()],
        "settings": fields,
    }
    text = json.dumps(data, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _read(path: Path, key: str, size: int) -> np.ndarray | None:
    """The state stored at ``path`` if it is readable and fits ``key`` and ``size``."""
    try:
        with np.load(path, allow_pickle=False) as f:
            stored_key = str(f["key"])
            state = np.array(f["state"], dtype=float)
    except (OSError, ValueError, KeyError, EOFError):
        return None
    if stored_key != key or state.shape != (size,) or not np.all(np.isfinite(state)):
        return None
    return state


def _write(path: Path, key: str, state: np.ndarray) -> None:
    """Write the state atomically; a folder that cannot be written only warns."""
    try:
        atomic_write(path, lambda f: np.savez(f, key=np.array(key), state=state))
    except OSError as exc:
        warnings.warn(
            f"settle cache {path.parent}: cannot write ({exc}); not cached on disk",
            FoldoptWarning,
            stacklevel=3,
        )


def settled_state(
    key: str,
    size: int,
    compute: Callable[[], np.ndarray],
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> SettledState:
    """The settled state of ``key``: from memory, else from disk, else ``compute()`` (stored).

    Args:
        key: :func:`settle_key` of the inputs.
        size: Length of the state vector (``mj_stateSize``); a stored state of another length
            is not used.
        compute: Settles the cloth and returns its state vector.
        cache: False computes afresh and neither reads nor writes any cache.
        cache_dir: Cache base folder (see :func:`cache_folder`).
    """
    if not cache:
        return SettledState(key, np.asarray(compute(), float), "computed")
    state = _MEMORY.get(key)
    if state is not None and state.shape == (size,):
        _MEMORY.move_to_end(key)
        return SettledState(key, state.copy(), "memory")
    path = cache_folder(cache_dir) / f"{key}.npz"
    state = _read(path, key, size) if path.exists() else None
    source = "disk"
    if state is None:
        state, source = np.asarray(compute(), float), "computed"
        _write(path, key, state)
    _MEMORY[key] = state.copy()
    while len(_MEMORY) > MEMORY_SIZE:
        _MEMORY.popitem(last=False)
    return SettledState(key, state, source)


def clear_memory() -> None:
    """Forget the settled states kept in memory (the disk cache stays)."""
    _MEMORY.clear()
