"""What every figure shares: pyplot (imported on first use), saving, axis helpers."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (matplotlib is imported here, on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    """Save ``fig`` to ``path`` (format from its suffix) atomically, and close it."""
    import os
    import tempfile

    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    from ..util import _umask_mode

    os.chmod(tmp, _umask_mode())
    os.replace(tmp, path)
    pyplot().close(fig)


def equal_limits(ax, points: np.ndarray, pad: float = 0.02) -> None:
    """Equal-aspect x-z limits around ``points`` (..., 2), never degenerate (a flat profile)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max() + pad
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")


def snapshot_indices(t: np.ndarray, count: int, stop_index: int | None = None) -> np.ndarray:
    """``count`` sample indices spread over ``t``, always including the stop."""
    idx = np.unique(np.linspace(0, len(t) - 1, count).round().astype(int))
    if stop_index is not None:
        idx = np.unique(np.r_[idx, stop_index])
    return idx
