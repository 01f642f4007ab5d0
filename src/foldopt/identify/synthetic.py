"""Trials made by the cloth model: data with a known truth, to try an identification on."""

from __future__ import annotations

import numpy as np

from ..trajectory import min_jerk

__all__ = ["synthetic_trial"]


def synthetic_trial(
    model,
    noise_m: float = 0.0,
    duration_s: float = 0.4,
    rate_hz: float = 1000.0,
    hold_s: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A trial made by the cloth model: hands up 0.3 m and back 0.2 m, min-jerk, then held.

    Args:
        model: The :class:`~foldopt.cloth.ClothModel` (its lambda and kappa are the truth).
        noise_m: sd of the Gaussian noise on every coordinate, corners included (m).
        duration_s: Duration of the motion (s).
        rate_hz: Sample rate (Hz).
        hold_s: Time the hands are held still after the motion (s).
        seed: Seed of the noise.

    Returns:
        Times (s), shape (K,), and the cloth (m), shape (K, rows, cols, 3); write it as markers
        with :func:`~foldopt.identify.markers_from_cloth`.
    """
    t = np.arange(round((duration_s + hold_s) * rate_hz) + 1) / rate_hz
    mj = min_jerk(t / duration_s)
    hands = np.zeros((len(t), 2, 3))
    hands[:, 1, 1] = (model.cols - 1) * model.link_m
    hands[..., 0] -= 0.2 * mj[:, None]
    hands[..., 2] += 0.3 * mj[:, None]
    cloth = model.evaluate(t, t, hands)
    rng = np.random.default_rng(seed)
    return t, cloth + noise_m * rng.standard_normal(cloth.shape)
