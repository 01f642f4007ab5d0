"""Figures, in the manner of the paper's Fig. 7 and 9-11. matplotlib is imported lazily."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    import os
    import tempfile

    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    from .util import _umask_mode

    os.chmod(tmp, _umask_mode())
    os.replace(tmp, path)
    _plt().close(fig)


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
    plt = _plt()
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
    _save(fig, path)


def profile(
    target: np.ndarray,
    achieved: np.ndarray,
    path: Path,
    rms_m: float,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Target and achieved side-view profile at the stop (paper Fig. 9)."""
    plt = _plt()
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
    _save(fig, path)


def joints(t: np.ndarray, q: np.ndarray, path: Path, limits=None) -> None:
    """Wrist angle and slider position over time (paper Fig. 10)."""
    plt = _plt()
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
    _save(fig, path)


def lambda_fit(fit, data, model, path: Path, count: int = 4):
    """Figure of a lambda fit: RMS against lambda, and model against data in side view (x-z).

    The side views show the model at the fit (hand 1's column as a line, the other joints as
    dots), the markers fitted and those left out as ill-conditioned, and the hands.

    Args:
        fit: The fit (:class:`~foldopt.identify.LambdaFit`).
        data: The markers it was fitted to (:class:`~foldopt.identify.MarkerData`).
        model: The Problem or ClothModel it was fitted with.
        path: PNG file.
        count: Instants shown in side view, spread over the window.

    Returns:
        The (closed) matplotlib Figure: axes 0 the RMS curve, then one axes per instant.
    """
    from dataclasses import replace

    from .identify.prepare import as_model, prepare, well_conditioned

    model = as_model(model)
    s = prepare(model, data, fit.window_s, fit.smooth_s, len(data.t))
    sag = fit.sag if fit.sag is not None else model.sag
    show = s.times[np.unique(np.linspace(0, len(s.times) - 1, count).round().astype(int))]
    t_show = s.hand_t[show]
    m = replace(model, lam_s_per_m=fit.lam, sag=float(sag))
    cloth = m.evaluate(t_show, s.hand_t, s.hand_r)
    ok = well_conditioned(m, t_show, s.hand_t, s.hand_r)
    plt = _plt()
    fig, axes = plt.subplots(1, 1 + len(show), figsize=(4.2 + 3.0 * len(show), 3.6))
    ax = axes[0]
    ax.semilogx(fit.grid_lam, fit.grid_rms_m * 1000, ".-", color="tab:blue", label="grid")
    ax.axvspan(*fit.lam_interval, color="tab:orange", alpha=0.3, label="95 % interval")
    ax.axvline(fit.lam, color="tab:orange", label=f"lambda = {fit.lam:.4g} s/m")
    ax.set_xlabel("lambda (s/m)")
    ax.set_ylabel("RMS marker error (mm)")
    ax.set_title(f"RMS at the fit {fit.rms_m * 1000:.2f} mm", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    for ax, k, c, good in zip(axes[1:], show, cloth, ok, strict=True):
        obs = np.nonzero(data.k == k)[0]
        used = good[data.ij[obs, 0] - 1, data.ij[obs, 1] - 1]
        ax.plot(c[..., 0].ravel(), c[..., 2].ravel(), ".", color="tab:blue", ms=1.5, alpha=0.25)
        ax.plot(c[:, 0, 0], c[:, 0, 2], "-", color="tab:blue", lw=1, label="model")
        for sel, color, label in ((used, "tab:red", "data"), (~used, "grey", "left out")):
            x = data.xyz[obs[sel]]
            ax.plot(x[:, 0], x[:, 2], "x", color=color, ms=3, label=label)
        ax.plot(data.hands[k, :, 0], data.hands[k, :, 2], "ko", ms=5)
        ax.set_title(f"t = {data.t[k]:.3f} s", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[1].set_ylabel("z (m)")
    axes[1].legend(fontsize=7)
    fig.suptitle(
        f"lambda fit, {Path(data.source).name}: model (blue), markers fitted (red) and left out "
        "as ill-conditioned (grey)",
        fontsize=10,
    )
    fig.tight_layout()
    _save(fig, Path(path))
    return fig


def refinement(result, path: Path):
    """``refine.png``: executed profile error against iteration; the target with the first and
    the best executed profiles; the joints of the first and the best plans. Returns the
    (closed) Figure."""
    plt = _plt()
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
    _save(fig, path)
    return fig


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
    plt = _plt()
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
    _save(fig, Path(path))
    return fig


def fold_views(ex, capture, path: Path, title: str = "physics", count: int = 6) -> None:
    """``fold.png``: the cloth in side (x-z) and front (y-z) view over the motion and the fold.

    ``ex`` is an :class:`~foldopt.execution.Execution`; ``capture`` its
    :class:`~foldopt.foldsearch.capture.Capture`. Snapshots from the start to past the grasp
    time, always with the stop and the grasp; the free edge red, the hands black.
    """
    plt = _plt()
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
    _save(fig, path)


def fold_search(outcome, path: Path) -> None:
    """``search.png``: each evaluation's score and the best so far, against evaluations."""
    plt = _plt()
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
    _save(fig, path)


def fold_robustness(outcome, path: Path) -> None:
    """``robustness.png``: each trial's score against each perturbation factor."""
    from .foldsearch.perturb import RANGES

    plt = _plt()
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
    _save(fig, path)
