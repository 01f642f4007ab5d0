"""The cloth model (Eq. 2-6) against a plain, slow reference and the paper's invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foldopt.cloth import ClothModel
from foldopt.trajectory import min_jerk

# ---------------------------------------------------------------- a slow, obvious reference


def reference_cloth(model: ClothModel, t: float, hand_t, hand_r):
    """Eq. 2-6 with loops, scalar interpolation and Eq. 5-6 in polar form (atan2)."""
    m, n, l, lam = model.rows, model.cols, model.link_m, model.lam_s_per_m

    def hand(k, tau, delta):
        if tau >= 0:
            return np.array([np.interp(tau, hand_t, hand_r[:, k, c]) for c in range(3)])
        climb = max(0.0, -tau / lam - delta * l)
        return hand_r[0, k] - np.array([0, 0, climb])

    def polar(prev, raw):  # Eq. 4-6 with atan2 in place of acos
        dx, dy, dz = raw - prev
        theta = math.atan2(math.hypot(dx, dy), dz)
        phi = math.atan2(dy, dx)
        return prev + l * np.array(
            [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
        )

    raw = np.zeros((m, n, 3))
    for i in range(m):
        for j in range(n):
            k = 0 if j + 1 <= n / 2 else 1
            delta = j if k == 0 else n - 1 - j
            d = lam * l * (i + delta)
            raw[i, j] = hand(k, t - d, delta) + [0, (1 if k == 0 else -1) * delta * l, 0]
            raw[i, j, 2] -= model.sag * 0.5 * model.gravity * min(max(t, 0), d) ** 2
    c = np.zeros_like(raw)
    halves = [list(range(0, n)), list(range(n - 1, -1, -1))]
    for k, half in enumerate(halves):
        half = [j for j in half if (0 if j + 1 <= n / 2 else 1) == k]
        for i in range(m):
            for a, j in enumerate(half):
                if i == 0 and a == 0:
                    c[i, j] = raw[i, j]
                elif a == 0:
                    c[i, j] = polar(c[i - 1, j], raw[i, j])
                elif i == 0:
                    c[i, j] = polar(c[i, half[a - 1]], raw[i, j])
                else:
                    lon = polar(c[i - 1, j], raw[i, j])
                    lat = polar(c[i, half[a - 1]], raw[i, j])
                    c[i, j] = model.blend * lon + (1 - model.blend) * lat
    return c


def swing(model: ClothModel, T=0.4, samples=401, dx=-0.25, dz=0.3, L=None):
    """Both hands alike on a min-jerk swing; returns (t, hands)."""
    L = (model.cols - 1) * model.link_m if L is None else L
    t = np.linspace(0, T, samples)
    s = min_jerk(t / T)
    hands = np.zeros((samples, 2, 3))
    hands[:, :, 0] = 0.2 + dx * s[:, None]
    hands[:, :, 2] = -0.1 + dz * s[:, None]
    hands[:, 1, 1] = L
    return t, hands


@pytest.mark.parametrize("shape", [(20, 20), (6, 5), (3, 2), (2, 7)])
@pytest.mark.parametrize("backend", ["numpy", "casadi"])
def test_model_equals_slow_reference(shape, backend):
    model = ClothModel(*shape, link_m=0.02, lam_s_per_m=1.053, blend=0.3, sag=0.2)
    t, hands = swing(model)
    times = np.array([0.0, 0.013, 0.1, 0.2537, 0.4])
    got = model.evaluate(times, t, hands, backend=backend)
    for k, tk in enumerate(times):
        # the 1e-9 m guard shifts a link's direction by ~eps/|v|: far below 1e-7 m here
        assert np.allclose(got[k], reference_cloth(model, tk, t, hands), atol=1e-7)


def test_numpy_fast_path_equals_symbolic_definition():
    model = ClothModel(20, 20, 0.02, 1.053)
    t, hands = swing(model)
    raw = model.raw_positions(t, t, hands)
    assert np.abs(model.correct(raw, "numpy") - model.correct(raw, "casadi")).max() < 1e-12


@pytest.mark.parametrize("shape", [(6, 5), (4, 6)])
def test_symbolic_raw_points_equal_the_numeric_ones(shape):
    """Eq. 3 built symbolically (what the optimiser uses) equals :meth:`raw_positions` at every
    joint, before the delays have passed (the history) and after, with the sag term on."""
    import casadi as ca

    model = ClothModel(*shape, link_m=0.02, lam_s_per_m=1.053, sag=0.3)
    t, hands = swing(model)
    knots = ca.SX.sym("r", 3, 2 * len(t))  # hand positions at the samples, symbolic

    def hand_at(k):
        def at(tau):  # linear between samples, as raw_positions interpolates
            s = min(tau / (t[1] - t[0]), len(t) - 1.0)
            a = min(int(s), len(t) - 2)
            w = s - a
            return (1 - w) * knots[:, 2 * a + k] + w * knots[:, 2 * (a + 1) + k]

        return at

    values = hands.transpose(2, 0, 1).reshape(3, -1)  # column 2a + k: hand k at sample a
    for tq in (0.0, 0.031, 0.2537, 0.4):
        sym = ca.horzcat(
            *[
                model.raw_point(hand_at(model.owner[j]), tq, i, j)
                for i in range(model.rows)
                for j in range(model.cols)
            ]
        )
        got = np.asarray(ca.Function("raw", [knots], [sym])(values)).T.reshape(*shape, 3)
        want = model.raw_positions(np.array([tq]), t, hands)[0]
        assert np.abs(got - want).max() < 1e-12


def test_grasped_corners_are_the_hands_and_hand_columns_keep_their_links():
    model = ClothModel(20, 20, 0.02, 1.053)
    t, hands = swing(model)
    c = model.evaluate(t, t, hands)
    assert np.allclose(c[:, 0, 0], hands[:, 0], atol=1e-12)
    assert np.allclose(c[:, 0, -1], hands[:, 1], atol=1e-12)
    lon, _ = model.link_lengths(c)
    # exactly l up to the guard: l * (1 - eps^2 / (2 |v|^2)) with eps = 1e-9 m
    assert np.allclose(lon[:, :, [0, -1]], 0.02, atol=1e-12)


def test_at_t0_the_cloth_is_the_initial_shape():
    model = ClothModel(12, 9, 0.03, 0.9)
    t, hands = swing(model)
    c0 = model.evaluate([0.0], t, hands)[0]
    # the guard tilts each link by eps / l = 5e-8 rad at most: <= 1e-9 m per link
    assert np.allclose(c0, model.initial_shape(hands[0]), atol=12 * 1e-9)


@pytest.mark.parametrize("cols", [10, 7])
def test_identical_hands_mirror_the_cloth(cols):
    model = ClothModel(10, cols, 0.02, 1.0)
    t, hands = swing(model)
    c = model.evaluate(t[::40], t, hands)
    L = (cols - 1) * 0.02
    mirror = c[:, :, ::-1].copy()
    mirror[..., 1] = L - mirror[..., 1]
    keep = [j for j in range(cols) if not (cols % 2 and j == cols // 2)]
    # odd n: the centre column belongs to hand 2 (Eq. 3, j > n/2), so it alone is not mirrored
    assert np.allclose(c[:, :, keep], mirror[:, :, keep], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-1, 1),
    st.floats(-1, 1),
    st.floats(0.2, 1),
    st.floats(0.5, 2.0),
    st.floats(0.05, 0.4),
)
def test_straight_line_at_speed_one_over_lambda_lays_the_column_on_it(ux, uy, uz, lam, t_end):
    # a hand moving at 1/lambda along a line: every joint reached by the motion lies on it, l
    # apart, behind the hand (uz > 0 so the initial hanging column continues the line)
    u = np.array([ux, uy, uz]) / np.linalg.norm([ux, uy, uz])
    model = ClothModel(15, 4, 0.02, lam)
    t = np.linspace(0, t_end, 200)
    hands = np.zeros((200, 2, 3))
    hands[:, 0] = t[:, None] / lam * u
    hands[:, 1] = hands[:, 0] + [0, 3 * 0.02, 0]
    c = model.evaluate([t_end], t, hands)[0]
    reached = model.delays_s[:, 0] <= t_end
    expected = hands[-1, 0] - np.arange(15)[:, None] * 0.02 * u
    assert np.allclose(c[reached, 0], expected[reached], atol=1e-9)


def test_no_nan_when_raw_points_coincide():
    # hands at rest: after the delays every raw point of a hand column is the hand itself
    model = ClothModel(8, 6, 0.02, 1.0)
    t = np.linspace(0, 0.5, 51)
    hands = np.zeros((51, 2, 3))
    hands[:, 1, 1] = 0.1
    for backend in ("numpy", "casadi"):
        c = model.evaluate(t, t, hands, backend=backend)
        assert np.all(np.isfinite(c))
        lon, _ = model.link_lengths(c)
        assert np.allclose(lon[:, :, [0, -1]], 0.02, atol=1e-9)
        # where the raw point is its predecessor the guard points the link straight down
        assert np.allclose(c[-1, 1, 0] - c[-1, 0, 0], [0, 0, -0.02], atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(2, 9),
    st.integers(2, 9),
    st.floats(0.005, 0.05),
    st.floats(0.3, 3.0),
    st.sampled_from([0.0, 1.0]) | st.floats(0, 1),
    st.floats(0.0, 0.5),
)
def test_invariants_hold_for_any_grid(rows, cols, link, lam, blend, t_query):
    model = ClothModel(rows, cols, link, lam, blend=blend)
    t, hands = swing(model, T=0.4, samples=81)
    c = model.evaluate([t_query], t, hands)[0]
    lon, lat = model.link_lengths(c)
    assert np.all(np.isfinite(c))
    assert np.allclose(lon[:, [0, -1]], link, rtol=1e-9)
    corner = [np.interp(min(t_query, 0.4), t, hands[:, 0, k]) for k in range(3)]
    assert np.allclose(c[0, 0], corner, atol=1e-12)
    # the pure corrections keep their own links exactly: blend 1 all longitudinal links, blend
    # 0 all lateral links within each hand's half (the centre link joins no predecessor pair)
    if blend == 1.0:
        assert np.allclose(lon, link, rtol=1e-9)
    if blend == 0.0:
        within = [j for j in range(cols - 1) if model.owner[j] == model.owner[j + 1]]
        assert np.allclose(lat[:, within], link, rtol=1e-9)


def test_a_modified_copy_does_not_reuse_the_old_functions():
    from dataclasses import replace

    model = ClothModel(5, 4, 0.02, 1.0, blend=0.5)
    t, hands = swing(model)
    model.evaluate([0.2], t, hands, backend="casadi")  # builds and caches the Function
    other = replace(model, blend=0.9)
    raw = other.raw_positions([0.2], t, hands)
    assert np.abs(other.correct(raw, "casadi") - other.correct(raw, "numpy")).max() < 1e-12
