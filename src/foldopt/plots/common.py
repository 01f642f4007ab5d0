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
    """Save ``fig`` to ``path`` atomically (:func:`~foldopt.util.atomic_write`), in the format
    its suffix names (matplotlib's default without one), and close it."""
    from ..util import atomic_write

    path = Path(path)
    fmt = path.suffix[1:].lower() or None
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=110, format=fmt))
    finally:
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
