"""Figures of the fold: the model's fold phase, and the fold search in the physics (``fold.png``,
``search.png``, ``robustness.png``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .common import equal_limits, pyplot, save_figure

if TYPE_CHECKING:
    from ..fold import FoldResult


def fold_result(result: FoldResult, path: str | Path, count: int = 8) -> None:
    """Side view (x-z) of hand 1's column over the fold, and the free edge's distance vs time.

    Left: ``count`` snapshots of column 1 from the stop (light) to the end (dark), hand 1 and the
    capture circle around it, the free-edge corner's path dotted. Right: the distance of the free
    edge from the grasp points, the capture radius and the grasp time.
    """
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.2))
    col = result.cloth[:, :, 0, :]
    idx = np.unique(np.linspace(0, len(result.t) - 1, count).round().astype(int))
    colours = plt.cm.viridis(np.linspace(0.9, 0.0, len(idx)))
    for k, colour in zip(idx, colours, strict=True):
        ax.plot(
            col[k, :, 0],
            col[k, :, 2],
            "o-",
            ms=2.5,
            lw=1,
            color=colour,
            label=f"t = {result.t[k]:.3f} s",
        )
    ax.plot(col[:, -1, 0], col[:, -1, 2], ":", lw=0.8, color="tab:gray", label="free corner")
    hand = result.hands[0, 0]
    ax.add_patch(
        plt.Circle(
            (hand[0], hand[2]), result.capture_radius_m, fill=False, ls="--", color="tab:red"
        )
    )
    ax.plot(hand[0], hand[2], "ks", ms=7, label="hand 1")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("fold phase: hand 1's column (side view)", fontsize=10)
    bx.plot(result.t, result.distance_m * 1000, color="tab:blue", label="free edge")
    bx.axhline(result.capture_radius_m * 1000, ls="--", color="tab:red", label="capture radius")
    bx.axvline(
        result.grasp_time_s,
        ls=":",
        color="k",
        label=f"closest {result.min_distance_m * 1000:.1f} mm at {result.grasp_time_s:.3f} s",
    )
    bx.set_xlabel("t (s)")
    bx.set_ylabel("distance to the grasp points (mm)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=7, loc="best")
    bx.set_title("captured" if result.captured else "not captured", fontsize=10)
    fig.tight_layout()
    save_figure(fig, Path(path))


def fold_views(ex, capture, path: Path, title: str = "physics", count: int = 6) -> None:
    """``fold.png``: the cloth in side (x-z) and front (y-z) view over the motion and the fold.

    ``ex`` is an :class:`~foldopt.execution.Execution`; ``capture`` its
    :class:`~foldopt.foldsearch.capture.Capture`. Snapshots from the start to past the grasp
    time, always with the stop and the grasp; the free edge red, the hands black.
    """
    plt = pyplot()
    t, cloth, hands, stop = ex.t, ex.cloth, ex.hands, ex.stop_index
    end = min(len(t) - 1, int(np.searchsorted(t, capture.grasp_time_s + 0.08)))
    grasp = int(np.argmin(np.abs(t - capture.grasp_time_s)))
    idx = np.unique(
        np.r_[np.linspace(0, stop, max(2, count - 3)).round().astype(int), stop, grasp, end]
    )
    fig, axes = plt.subplots(2, len(idx), figsize=(2.6 * len(idx), 5.4), squeeze=False)
    for row, (a, name) in enumerate(((0, "x"), (1, "y"))):
        pts = np.concatenate(
            [cloth[idx][..., [a, 2]].reshape(-1, 2), hands[idx][..., [a, 2]].reshape(-1, 2)]
        )
        for ax, k in zip(axes[row], idx, strict=True):
            c = cloth[k]
            ax.plot(c[..., a].ravel(), c[..., 2].ravel(), ".", color="tab:blue", ms=1.5, alpha=0.3)
            ax.plot(c[-1, :, a], c[-1, :, 2], "-", color="tab:red", lw=1.5)
            ax.plot(hands[k, :, a], hands[k, :, 2], "ko-", ms=5)
            label = "stop" if k == stop else ("grasp" if k == grasp else "")
            ax.set_title(f"t = {t[k]:.3f} s {label}".strip(), fontsize=9)
            equal_limits(ax, pts)
            ax.grid(alpha=0.3)
            ax.set_xlabel(f"{name} (m)")
        axes[row, 0].set_ylabel(f"z (m), {'side' if a == 0 else 'front'}")
    verdict = "graspable" if capture.graspable else "not graspable"
    fig.suptitle(
        f"{title}: {verdict}; free edge (red) within {1e3 * capture.closest_m:.0f} mm of the grasp "
        f"line, {capture.speed_mps:.2f} m/s, dwell {1e3 * capture.dwell_s:.0f} ms",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path)


def fold_search(outcome, path: Path) -> None:
    """``search.png``: each evaluation's score and the best so far, against evaluations."""
    plt = pyplot()
    ev = outcome.history.of_stage("search")
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    ok = [e for e in ev if e.status == "ok"]
    if ok:
        ax.semilogy(
            [e.index for e in ok],
            [e.score for e in ok],
            ".",
            color="tab:blue",
            label="candidate (search cloth)",
        )
        best = np.minimum.accumulate([e.score for e in ok])
        ax.semilogy([e.index for e in ok], best, "-", color="tab:green", label="best so far")
    failed = [e for e in ev if e.status == "failed"]
    if failed:
        top = max([e.score for e in ok], default=10.0)
        ax.plot([e.index for e in failed], [top] * len(failed), "rx", label="failed run")
    rob = [e for e in outcome.history.of_stage("robust") if e.status == "ok"]
    n = len(ev)
    if rob:
        x = [n + e.index for e in rob]
        ax.semilogy(
            x,
            [e.score for e in rob],
            ".",
            color="tab:purple",
            label="robust stage: mean over cloths",
        )
        ax.semilogy(x, np.minimum.accumulate([e.score for e in rob]), "-", color="tab:purple")
        n += max(e.index for e in rob) + 1
    conf = outcome.history.of_stage("confirm")
    for k, e in enumerate(c for c in conf if c.status == "ok"):
        ax.plot(
            [n + 1 + k],
            [e.score],
            "*",
            color="tab:orange",
            ms=11,
            label="confirmed (problem's cloth)" if k == 0 else None,
        )
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="graspable below")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("capture score")
    runs = sum(e.runs for e in ev)
    ax.set_title(f"fold search: {len(ev)} candidates, {runs} physics runs", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def fold_robustness(outcome, path: Path) -> None:
    """``robustness.png``: each trial's score against each perturbation factor."""
    from ..foldsearch.perturb import RANGES

    plt = pyplot()
    trials = [e for e in outcome.trials if e.status == "ok"]
    keys = [
        ("mass", "mass x"),
        ("membrane", "membrane x"),
        ("bending", "bending x"),
        ("drag", "drag x"),
        ("late_s", "late (ms)"),
        ("swing_m", "swing (cm)"),
    ]
    scale = {"late_s": 1e3, "swing_m": 1e2}
    fig, axes = plt.subplots(2, 3, figsize=(11, 6), sharey=True)
    for ax, (key, label) in zip(axes.flat, keys, strict=True):
        x = np.array([e.params[key] * scale.get(key, 1.0) for e in trials])
        y = np.array([e.score for e in trials])
        ok = np.array([e.graspable for e in trials], dtype=bool)
        if trials:
            ax.scatter(x[ok], y[ok], s=20, color="tab:green", label="graspable")
            ax.scatter(x[~ok], y[~ok], s=20, color="tab:red", label="not graspable")
        ax.set_yscale("log")
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3, which="both")
    for ax in axes[:, 0]:
        ax.set_ylabel("capture score (graspable below 1)")
    r = outcome.robustness
    if r.get("trials"):
        lo, hi = r["interval"]
        text = (
            f"success {r['successes']}/{r['trials']} = {100 * r['success_rate']:.0f} % "
            f"(95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
        )
    else:
        text = "no trials"
    fig.suptitle(
        f"the best fold under the perturbation set ({len(RANGES)} factors): {text}", fontsize=10
    )
    fig.tight_layout()
    save_figure(fig, path)


def learning(trials: list[dict], path: Path, capture_radius_m: float) -> None:
    """The learning loop trial by trial (``learn.png``): left, each trial's closest approach
    of the free edge (filled: graspable) against the capture radius; right, after each update,
    the expected success on the calibrated cloth of the trial's motion and of the search's
    best, with their 95 % intervals, and which one the folder kept."""
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 3.8))
    k = np.arange(1, len(trials) + 1)
    closest = np.array([1e3 * e["closest_m"] for e in trials])
    grasp = np.array([bool(e["graspable"]) for e in trials])
    ax.plot(k, closest, "-", color="tab:gray", lw=0.8)
    ax.plot(k[grasp], closest[grasp], "o", color="tab:green", label="graspable")
    ax.plot(k[~grasp], closest[~grasp], "o", mfc="none", color="tab:red", label="missed")
    ax.axhline(1e3 * capture_radius_m, ls="--", color="tab:red", lw=0.8, label="capture radius")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("trial")
    ax.set_ylabel("closest approach (mm)")
    ax.set_xticks(k)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("the trials (from their markers)", fontsize=10)
    for name, key, colour, dx in (
        ("trial's motion", "current", "tab:blue", -0.08),
        ("search's best", "best", "tab:orange", 0.08),
    ):
        rate = [e["update"][f"{key}_success"] for e in trials]
        box = [e["update"][f"{key}_interval"] for e in trials]
        has = [r is not None for r in rate]
        x = k[has] + dx
        y = np.array([100 * r for r in rate if r is not None])
        lo = np.array([100 * b[0] for b, h in zip(box, has, strict=True) if h])
        hi = np.array([100 * b[1] for b, h in zip(box, has, strict=True) if h])
        if x.size:
            bx.errorbar(x, y, yerr=[y - lo, hi - y], fmt="o", color=colour, capsize=3, label=name)
    for kk, e in zip(k, trials, strict=True):
        bx.annotate("kept" if e["update"]["kept"] else "new", (kk, 103), ha="center", fontsize=7)
    bx.set_ylim(-5, 110)
    bx.set_xticks(k)
    bx.set_xlabel("update after trial")
    bx.set_ylabel("expected success (%)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8, loc="lower right")
    bx.set_title("on the calibrated cloth (95 % intervals)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
