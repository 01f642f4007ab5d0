"""Figures against the physics cloth: a verification (``verify.png``) and a physics calibration
(``physics_fit.png``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .common import pyplot, save_figure, snapshot_indices

if TYPE_CHECKING:
    from ..verify import Verification


def verification(v: Verification, path: Path, count: int = 8) -> None:
    """Model and physics side by side (side view, hand 1's column) over the motion and the
    fold, and the model-physics RMS over time."""
    plt = pyplot()
    t_all = v.physics.t
    stop = v.model.stop_index
    t_model, model_all, _ = v.model.timeline()
    idx = snapshot_indices(t_all, count, stop)
    ncols = min(5, len(idx))
    nrows = int(np.ceil(len(idx) / ncols)) + 1
    fig = plt.figure(figsize=(3.0 * ncols, 2.9 * nrows))
    grid = fig.add_gridspec(nrows, ncols)
    pts = np.concatenate(
        [v.physics.cloth[..., [0, 2]].reshape(-1, 2), model_all[..., [0, 2]].reshape(-1, 2)]
    )
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.03
    for n, k in enumerate(idx):
        ax = fig.add_subplot(grid[n // ncols, n % ncols])
        km = int(np.argmin(np.abs(t_model - t_all[k])))
        ax.plot(
            v.physics.cloth[k, :, 0, 0],
            v.physics.cloth[k, :, 0, 2],
            "o-",
            ms=2,
            lw=1,
            color="tab:green",
            label="physics",
        )
        ax.plot(
            model_all[km, :, 0, 0],
            model_all[km, :, 0, 2],
            ".-",
            ms=2,
            lw=1,
            color="tab:blue",
            label="model",
        )
        if v.target is not None and k == stop:
            ax.plot(v.target[:, 0], v.target[:, 1], "x", color="tab:red", ms=3, label="target")
        ax.plot(v.physics.hands[k, 0, 0], v.physics.hands[k, 0, 2], "ko", ms=5)
        phase = "stop" if k == stop else ("fold" if k > stop else "")
        ax.set_title(f"t = {t_all[k]:.3f} s {phase}".strip(), fontsize=9)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        if n == 0:
            ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[-1, :])
    ax.plot(v.model.t, 1000 * v.error_over_time_m, color="tab:purple")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("model - physics, RMS (mm)")
    ax.grid(alpha=0.3)
    ax.set_title(
        f"model vs physics over the motion (all joints): "
        f"{1000 * v.model_vs_physics_motion_rms_m:.1f} mm RMS, "
        f"{1000 * v.model_vs_physics_stop_rms_m:.1f} mm at the stop",
        fontsize=9,
    )
    fig.suptitle("hand 1's column, side view: model (blue) and MuJoCo physics (green)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def physics_fit(fit, trials, path: Path, count: int = 4, most_trials: int = 3):
    """Figure of a physics calibration: markers against the calibrated and the start physics.

    One row per trial (at most ``most_trials``): side views (x-z) at ``count`` instants spread
    over the trial, the markers (red), the calibrated physics (blue: hand 1's column as a line,
    the other joints as dots) and the physics at the start values, the problem's (grey); then
    the RMS marker error over time of both.

    Args:
        fit: The fit (:class:`~foldopt.identify.PhysicsFit`, with its runs).
        trials: The :class:`~foldopt.identify.physics.Trial` list it was fitted to.
        path: PNG file.
        count: Instants shown in side view per trial.
        most_trials: Trials shown.

    Returns:
        The (closed) matplotlib Figure.
    """
    plt = pyplot()
    shown = list(zip(trials, fit.runs_before, fit.runs_after, strict=True))[:most_trials]
    fig, axes = plt.subplots(
        len(shown), count + 1, figsize=(3.0 * count + 4.2, 3.2 * len(shown)), squeeze=False
    )
    for row, (tr, before, after) in zip(axes, shown, strict=True):
        times = np.unique(tr.k)
        show = times[np.unique(np.linspace(0, len(times) - 1, count).round().astype(int))]
        for ax, k in zip(row[:count], show, strict=False):
            obs = tr.k == k
            for run, color, label in ((before, "grey", "start"), (after, "tab:blue", "fitted")):
                c = run.cloth[int(np.argmin(np.abs(run.t - tr.t[k])))]
                ax.plot(c[..., 0].ravel(), c[..., 2].ravel(), ".", color=color, ms=2, alpha=0.4)
                ax.plot(c[:, 0, 0], c[:, 0, 2], "-", color=color, lw=1, label=label)
            ax.plot(tr.xyz[obs, 0], tr.xyz[obs, 2], "x", color="tab:red", ms=3, label="markers")
            ax.plot(tr.hands[k, :, 0], tr.hands[k, :, 2], "ko", ms=4)
            ax.set_title(f"{Path(tr.source).name}, t = {tr.t[k]:.3f} s", fontsize=8)
            ax.set_xlabel("x (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
        row[0].set_ylabel("z (m)")
        row[0].legend(fontsize=7)
        ax = row[count]
        for run, color, label in ((before, "grey", "start"), (after, "tab:blue", "fitted")):
            d2 = np.sum((tr.physics_at(run) - tr.xyz) ** 2, axis=1)
            ssr = np.bincount(tr.k, d2, minlength=tr.t.size)
            n = np.bincount(tr.k, minlength=tr.t.size)
            ok = n > 0
            ax.plot(tr.t[ok], np.sqrt(ssr[ok] / n[ok]) * 1000, color=color, lw=1, label=label)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("RMS marker error (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    values = ", ".join(
        f"{k} {fit.values[k]:.3g}{'' if fit.identified[k] else ' (not identified)'}"
        for k in fit.keys
    )
    fig.suptitle(f"physics fit: {values}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, Path(path))
    return fig
