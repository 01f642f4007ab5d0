"""The figure of a refinement (:mod:`foldopt.refine`, ``refine.png``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import equal_limits, pyplot, save_figure


def refinement(result, path: Path):
    """``refine.png``: executed profile error against iteration; the target with the first and
    the best executed profiles; the joints of the first and the best plans. Returns the
    (closed) Figure."""
    plt = pyplot()
    its = result.iterations
    best = result.best
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    ax = axes[0]
    k = [it.index for it in its]
    ax.semilogy(k, [1e3 * it.measured.hand1.rms_m for it in its], "o-", label="hand 1, RMS")
    ax.semilogy(k, [1e3 * it.measured.hand1.max_m for it in its], ".--", label="hand 1, max")
    ax.semilogy(k, [1e3 * it.measured.hand2.rms_m for it in its], "x:", label="hand 2, RMS")
    ax.plot([best.index], [1e3 * best.rms_m], "r*", ms=12, label="best")
    check = getattr(result, "check", None)
    if check is not None and check.error is None:
        x = best.index + 0.15
        ax.plot([x] * check.runs, 1e3 * check.rms_m, "_", color="tab:red", ms=10)
        ax.vlines(x, 1e3 * check.rms_m.min(), 1e3 * check.rms_m.max(), color="tab:red", lw=1)
        ax.plot([], [], "_", color="tab:red", label=f"best, re-run x {check.runs}")
        if check.mean_rms_m is not None and best.measured.members > 1:
            ax.plot(
                [x],
                [1e3 * check.mean_rms_m],
                "D",
                color="tab:red",
                ms=5,
                mfc="none",
                label="their mean",
            )
    ax.set_xlabel("execution")
    ax.set_ylabel("executed profile at the stop vs target (mm)")
    ax.set_title(f"refine ({result.law}): {result.stop_reason}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax = axes[1]
    target = result.target
    ax.plot(target[:, 0], target[:, 1], "o", mfc="none", color="k", label="target")
    first = its[0].measured.hand1.achieved
    ax.plot(
        first[:, 0],
        first[:, 1],
        ".-",
        color="tab:gray",
        label=f"first ({1e3 * its[0].rms_m:.1f} mm)",
    )
    ach = best.measured.hand1.achieved
    ax.plot(
        ach[:, 0], ach[:, 1], ".-", color="tab:green", label=f"best ({1e3 * best.rms_m:.1f} mm)"
    )
    ax.plot(best.aim[:, 0], best.aim[:, 1], "x", color="tab:blue", ms=4, label="aim of the best")
    equal_limits(ax, np.concatenate([target, first, ach, best.aim]))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("hand 1's column at the stop, executed", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax = axes[2]
    for it, style in ((its[0], ":"), (best, "-")):
        tr = it.plan.trajectory
        ax.plot(tr.t, tr.q[:, 0], style, color="tab:blue", label=f"slider 1 ({it.index})")
        ax.plot(tr.t, tr.q[:, 1], style, color="tab:orange", label=f"wrist 1 ({it.index})")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("m, rad")
    ax.set_title("joints: first (dotted) and best (solid)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    return fig
