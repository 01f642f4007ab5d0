"""Figures of a plan: side-view snapshots, the profile at the stop and the joints (paper Fig. 7,
9-11)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import equal_limits, pyplot, save_figure, snapshot_indices


def side_view(
    t,
    cloth,
    hands,
    path: Path,
    stop_index: int | None = None,
    title: str = "model",
    count: int = 8,
    target: np.ndarray | None = None,
) -> None:
    """Side-view (x-z) snapshots of the cloth and the hands (paper Fig. 7, 11).

    Hand 1's column is drawn as a line, every other joint as a faint dot, the hands black.
    """
    plt = pyplot()
    idx = snapshot_indices(t, count, stop_index)
    ncols = min(4, len(idx))
    nrows = int(np.ceil(len(idx) / ncols))
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(3.1 * ncols, 3.0 * nrows), squeeze=False, sharex=True, sharey=True
    )
    lo = np.minimum(cloth[..., [0, 2]].min(axis=(0, 1, 2)), hands[..., [0, 2]].min(axis=(0, 1)))
    hi = np.maximum(cloth[..., [0, 2]].max(axis=(0, 1, 2)), hands[..., [0, 2]].max(axis=(0, 1)))
    pad = 0.05 * (hi - lo).max() + 0.01
    for ax, k in zip(axes.flat, idx, strict=False):
        c = cloth[k]
        ax.plot(c[..., 0].ravel(), c[..., 2].ravel(), ".", color="tab:blue", ms=1.5, alpha=0.25)
        ax.plot(c[:, 0, 0], c[:, 0, 2], "o-", color="tab:blue", ms=3, lw=1)
        ax.plot(hands[k, :, 0], hands[k, :, 2], "ko", ms=6)
        if target is not None and stop_index is not None and k == stop_index:
            ax.plot(
                target[:, 0], target[:, 1], "x--", color="tab:red", ms=4, lw=0.8, label="target"
            )
            ax.legend(loc="best", fontsize=7)
        label = (
            "stop"
            if k == stop_index
            else ("fold" if stop_index is not None and k > stop_index else "")
        )
        ax.set_title(f"t = {t[k]:.3f} s {label}".strip(), fontsize=9)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(idx) :]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("x (m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("z (m)")
    fig.suptitle(
        f"side view, {title}: hand 1's column (line), all joints (dots), hands (black)", fontsize=10
    )
    fig.tight_layout()
    save_figure(fig, path)


def profile(
    target: np.ndarray,
    achieved: np.ndarray,
    path: Path,
    rms_m: float,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Target and achieved side-view profile at the stop (paper Fig. 9)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(target[:, 0], target[:, 1], "o", mfc="none", color="tab:blue", label="target")
    ax.plot(
        achieved[:, 0],
        achieved[:, 1],
        ".-",
        color="tab:orange",
        label=f"model at the stop (RMS {rms_m * 1000:.2f} mm)",
    )
    for name, pts in (extra or {}).items():
        ax.plot(pts[:, 0], pts[:, 1], ".--", lw=0.8, label=name)
    ax.plot(target[0, 0], target[0, 1], "ks", label="grasp c_1")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    equal_limits(ax, np.concatenate([target, achieved]))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("cloth profile at the stop (hand 1's column)")
    fig.tight_layout()
    save_figure(fig, path)


def joints(t: np.ndarray, q: np.ndarray, path: Path, limits=None) -> None:
    """Wrist angle and slider position over time (paper Fig. 10)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    for k, (name, unit) in enumerate((("slider", "m"), ("wrist", "rad"))):
        ax = axes[k]
        for hand in (0, 1):
            j = 2 * hand + k
            ax.plot(t, q[:, j], ["-", "--"][hand], label=f"{name}_{hand + 1}")
            if limits is not None and hand == 0:
                for b in (limits.lower[j], limits.upper[j]):
                    ax.axhline(b, color="grey", lw=0.6, ls=":")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("joint trajectories (dotted: position limits)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
