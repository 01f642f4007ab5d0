"""The figure of a lambda fit (:mod:`foldopt.identify`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import pyplot, save_figure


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

    from ..identify.prepare import as_model, well_conditioned

    model = as_model(model)
    s = fit.prepared  # the smoothed hands and the window the fit used
    sag = fit.sag if fit.sag is not None else model.sag
    show = s.window_times[
        np.unique(np.linspace(0, len(s.window_times) - 1, count).round().astype(int))
    ]
    t_show = s.hand_t[show]
    m = replace(model, lam_s_per_m=fit.lam, sag=float(sag))
    cloth = m.evaluate(t_show, s.hand_t, s.hand_r)
    ok = well_conditioned(m, t_show, s.hand_t, s.hand_r)
    plt = pyplot()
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
    save_figure(fig, Path(path))
    return fig
