"""Lambda identification from markers: recovery from model-made data, the CSV format, errors.

Tolerances follow from the noise. For white marker noise of sd ``sigma`` on exact hands the
least-squares estimate has sd ``sigma / ||dr/dlambda||`` (Gauss-Newton), with ``dr/dlambda``
the sensitivity of all observed coordinates, computed here independently of the fit by central
differences of the model; the estimate must lie within 4 sd of the truth and the fit must report
that sd. With noise on the hands too the reported interval must contain the truth.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from foldopt import DataError
from foldopt.api import fit_lambda_to_folder
from foldopt.identify import (
    LambdaFit,
    MarkerData,
    fit_lambda,
    markers_from_cloth,
    read_markers,
    smooth_trajectory,
    synthetic_trial,
    well_conditioned,
    write_markers,
)

from ..helpers import make_problem

ROWS, COLS, LAM, SAG = 10, 6, 0.8, 0.4
PROBLEM_TOML = f"""
[cloth]
rows = {ROWS}
cols = {COLS}
link = 0.02
lam = 1.0
[motion]
duration = 0.4
"""


@pytest.fixture(scope="module")
def problem():
    return make_problem(rows=ROWS, cols=COLS, lam=1.0)


def truth_model(problem, sag=0.0):
    return replace(problem.cloth, lam_s_per_m=LAM, sag=sag)


def trial(problem, sag=0.0, hold_s=0.1):
    """Noise-free model-made trial (hands up 0.3 m, back 0.2 m, min-jerk 0.4 s, then held)."""
    return synthetic_trial(truth_model(problem, sag), noise_m=0.0, hold_s=hold_s)


def predicted_sd(problem, data: MarkerData, fit: LambdaFit, sigma: float, sag=0.0) -> float:
    """sd of lambda for white noise ``sigma`` on the fitted observations (see module doc).

    The fitted observations: those in the fit's window, on the fit's subsample of times, and
    well conditioned at the truth.
    """
    t = data.t - data.t[0]
    k = np.unique(data.k[(data.t[data.k] >= fit.window_s[0]) & (data.t[data.k] <= fit.window_s[1])])
    k = k[np.unique(np.round(np.linspace(0, len(k) - 1, fit.times_used)).astype(int))]
    sel = np.isin(data.k, k)
    pos = np.searchsorted(k, data.k[sel])
    i, j = data.ij[sel, 0] - 1, data.ij[sel, 1] - 1
    truth = replace(problem.cloth, lam_s_per_m=LAM, sag=sag)
    ok = well_conditioned(truth, t[k], t, data.hands)[pos, i, j]

    def observed(lam):
        c = replace(truth, lam_s_per_m=lam).evaluate(t[k], t, data.hands)
        return c[pos[ok], i[ok], j[ok]].ravel()

    h = 1e-5
    J = (observed(LAM + h) - observed(LAM - h)) / (2 * h)
    return sigma / float(np.linalg.norm(J))


def drop_rows(path, fraction, seed, cols=COLS):
    """Delete a random ``fraction`` of the non-corner, non-NaN rows of a marker CSV (absent)."""
    lines = path.read_text().splitlines()
    rng = np.random.default_rng(seed)
    keep = [lines[0]]
    for line in lines[1:]:
        _, i, j = line.split(",")[:3]
        keep_anyway = "nan" in line or (i == "1" and j in ("1", str(cols)))
        if keep_anyway or rng.random() >= fraction:
            keep.append(line)
    path.write_text("\n".join(keep) + "\n")
    return len(lines) - len(keep)


# ---------------------------------------------------------------------------------- recovery
def test_recovers_lambda_exactly_without_noise(problem):
    t, cloth = trial(problem)
    joints = [(i, j) for i in range(1, ROWS + 1) for j in range(1, COLS + 1) if (i + j) % 3]
    data = markers_from_cloth(t, cloth, joints=joints)
    fit = fit_lambda(problem, data, smooth_s=0.0)  # exact hands: nothing to smooth
    assert abs(fit.lam - LAM) < 1e-6
    assert fit.lam_interval[0] <= LAM <= fit.lam_interval[1]
    assert fit.sag is None and fit.sag_interval is None
    assert fit.rms_m < 1e-5
    # the default window is the motion (hand speed > 2 % of its peak), not the 0.1 s hold
    assert 0.0 < fit.window_s[0] < 0.03 and 0.37 < fit.window_s[1] < 0.4
    assert fit.samples_skipped == 0
    assert fit.markers_used == len(joints) - 2
    # with the default smoother its own bias (a cubic over +-10 ms of a quintic, ~1e-7 m) is all
    # that is left: the ill-conditioned samples that would amplify it are not fitted
    smoothed = fit_lambda(problem, data)
    assert abs(smoothed.lam - LAM) < 1e-6
    assert smoothed.lam_interval[0] <= LAM <= smoothed.lam_interval[1]


def test_recovers_lambda_from_noisy_markers_with_gaps(problem, tmp_path):
    sigma = 1e-3
    t, cloth = trial(problem)
    rng = np.random.default_rng(1)
    noisy = cloth + sigma * rng.standard_normal(cloth.shape)
    noisy[:, 0, 0], noisy[:, 0, -1] = cloth[:, 0, 0], cloth[:, 0, -1]  # exact hands
    gaps = rng.random(noisy.shape[:3]) < 0.05
    gaps[:, 0, 0] = gaps[:, 0, -1] = False
    noisy[gaps] = np.nan  # written as nan: skipped and counted
    path = tmp_path / "markers.csv"
    write_markers(path, t, noisy)
    absent = drop_rows(path, 0.1, seed=2)
    data = read_markers(path, ROWS, COLS)
    assert data.skipped == int(gaps.sum())
    assert len(data.xyz) == ROWS * COLS * len(t) - 2 * len(t) - gaps.sum() - absent
    fit = fit_lambda(problem, data)
    sd = predicted_sd(problem, data, fit, sigma)
    assert abs(fit.lam - LAM) < 4 * sd
    assert fit.lam_interval[0] <= LAM <= fit.lam_interval[1]
    reported = (fit.lam_interval[1] - fit.lam_interval[0]) / (2 * 1.96)
    assert 0.7 * sd < reported < 1.6 * sd
    assert fit.rms_m == pytest.approx(sigma * np.sqrt(3), rel=0.1)  # 3-D distance of noise


def test_noisy_hands_are_smoothed_and_counted_in_the_interval(problem):
    sigma = 5e-4
    t, cloth = trial(problem)
    rng = np.random.default_rng(3)
    data = markers_from_cloth(t, cloth + sigma * rng.standard_normal(cloth.shape))
    fit = fit_lambda(problem, data)
    half = fit.lam_interval[1] - fit.lam
    assert fit.lam_interval[0] <= LAM <= fit.lam_interval[1]
    assert abs(fit.lam - LAM) < 2 * half  # within ~4 sd
    # the noisy hands widen the interval beyond the marker noise alone
    assert half / 1.96 > predicted_sd(problem, data, fit, sigma)
    # and the window keeps clear of the slow ends, where the noise would be amplified
    assert fit.window_s[0] > 0.015 and fit.window_s[1] < 0.385


@pytest.mark.parametrize("sigma", [0.0, 5e-4])
def test_recovers_lambda_and_sag_jointly(problem, sigma):
    t, cloth = trial(problem, sag=SAG)
    rng = np.random.default_rng(4)
    noisy = cloth + sigma * rng.standard_normal(cloth.shape)
    noisy[:, 0, 0], noisy[:, 0, -1] = cloth[:, 0, 0], cloth[:, 0, -1]
    data = markers_from_cloth(t, noisy)
    fit = fit_lambda(problem, data, fit_sag=True, smooth_s=0.0)  # the problem's kappa is 0
    if sigma == 0:
        assert abs(fit.lam - LAM) < 1e-6 and abs(fit.sag - SAG) < 1e-5
    assert fit.lam_interval[0] <= LAM <= fit.lam_interval[1]
    assert fit.sag_interval[0] <= SAG <= fit.sag_interval[1]
    assert fit.sag_interval[1] - fit.sag_interval[0] < 0.05
    # fitting lambda alone with kappa = 0 cannot explain the sag
    alone = fit_lambda(problem, data)
    assert alone.rms_m > 5 * max(fit.rms_m, 1e-4)
    assert not alone.lam_interval[0] <= LAM <= alone.lam_interval[1]


def test_given_window_and_as_dict(problem):
    t, cloth = trial(problem)
    data = markers_from_cloth(t, cloth)
    fit = fit_lambda(problem.cloth, data, window=(0.1, 0.3))
    assert fit.window_s == (0.1, 0.3)
    assert abs(fit.lam - LAM) < 1e-5
    d = json.loads(json.dumps(fit.as_dict()))
    for key in (
        "lam",
        "lam_interval",
        "rms_m",
        "grid",
        "markers_used",
        "samples_skipped",
        "window_s",
        "sag",
        "sag_interval",
        "uncertainty_method",
    ):
        assert key in d
    assert len(d["grid"]) == len(fit.grid_lam) and set(d["grid"][0]) == {"lam", "rms_m"}
    assert int(np.argmin(fit.grid_rms_m)) in np.argsort(np.abs(np.log(fit.grid_lam / LAM)))[:2]


def test_fit_to_folder_writes_json_and_figure(tmp_path):
    problem_path = tmp_path / "p.toml"
    problem_path.write_text(PROBLEM_TOML)
    p = make_problem(rows=ROWS, cols=COLS, lam=1.0)
    t, cloth = trial(p)
    write_markers(tmp_path / "m.csv", t[::4], cloth[::4])
    fit = fit_lambda_to_folder(tmp_path / "m.csv", problem_path, tmp_path / "out")
    summary = json.loads((tmp_path / "out" / "lambda.json").read_text())
    assert summary["lam"] == pytest.approx(fit.lam) and abs(fit.lam - LAM) < 1e-4
    assert summary["data"] == str(tmp_path / "m.csv")
    assert (tmp_path / "out" / "lambda_fit.png").exists()
    # a failing fit leaves no output folder behind
    write_markers(tmp_path / "still.csv", t[:3], cloth[:1].repeat(3, axis=0))
    with pytest.raises(DataError):
        fit_lambda_to_folder(tmp_path / "still.csv", problem_path, tmp_path / "out2")
    assert not (tmp_path / "out2").exists()


def test_figure_shows_the_rms_curve_and_the_model_through_the_markers(problem, tmp_path):
    from foldopt import plots

    t, cloth = trial(problem)
    data = markers_from_cloth(t, cloth)
    fit = fit_lambda(problem, data)
    fig = plots.lambda_fit(fit, data, problem, tmp_path / "fit.png", count=3)
    curve, *side = fig.axes
    assert len(side) == 3
    (grid,) = [ln for ln in curve.get_lines() if ln.get_label() == "grid"]
    np.testing.assert_allclose(grid.get_xdata(), fit.grid_lam)
    np.testing.assert_allclose(grid.get_ydata(), 1000 * fit.grid_rms_m)
    # the lambda marked is the grid's minimum cell: the curve shows where the fit landed
    (mark,) = [ln for ln in curve.get_lines() if ln.get_label().startswith("lambda =")]
    assert np.allclose(mark.get_xdata(), fit.lam)
    for ax in side:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        joints = ax.get_lines()[0]  # every joint of the model, drawn first
        model = np.column_stack([joints.get_xdata(), joints.get_ydata()])
        shown = [lines[k] for k in ("data", "left out") if k in lines]
        markers = np.concatenate([np.transpose(ln.get_data()) for ln in shown])
        # noise-free model-made data, the model drawn at the fitted lambda: every marker shown
        # lies on one of its joints (x-z), up to the smoother's bias (~5 um near the start). A
        # lambda 10 % off puts them 2-11 mm away (checked by hand), a link is 20 mm
        gap = np.linalg.norm(markers[:, None] - model[None], axis=2).min(axis=1)
        assert len(markers) == ROWS * COLS - 2 and gap.max() < 1e-4
    assert (tmp_path / "fit.png").exists()


# ---------------------------------------------------------------------------------- format
def test_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    t = np.round(np.sort(rng.random(7)), 4)
    cloth = rng.standard_normal((7, 4, 5, 3))
    cloth[2, 3, 1] = np.nan
    joints = [(2, 2), (4, 2), (3, 5)]
    path = tmp_path / "m.csv"
    write_markers(path, t, cloth, joints=joints)
    data = read_markers(path, 4, 5)
    assert data.source == str(path) and data.skipped == 1
    np.testing.assert_array_equal(data.t, t)
    np.testing.assert_allclose(data.hands, cloth[:, 0, [0, 4]], rtol=1e-9)
    mem = markers_from_cloth(t, cloth, joints=joints)
    np.testing.assert_array_equal(data.k, mem.k)
    np.testing.assert_array_equal(data.ij, mem.ij)
    np.testing.assert_allclose(data.xyz, mem.xyz, rtol=1e-9)
    assert len(data.xyz) == 7 * 3 - 1
    np.testing.assert_allclose(data.xyz, cloth[data.k, data.ij[:, 0] - 1, data.ij[:, 1] - 1])


def test_uneven_times_and_skipped_samples(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text(
        "t,i,j,x,y,z,camera\n"
        "0.0,1,1,0,0,0,a\n0.0,1,3,0,0.04,0,a\n0.0,2,2,0,0.02,-0.02,a\n"
        "0.001,2,2,,0.02,-0.02,a\n"  # empty x: skipped
        "0.002,1,1,0,0,0.001,a\n0.002,1,3,0,0.04,0.001,a\n0.002,2,1,nan,0,-0.02,a\n"
        "0.003,1,1,0,0,0.002,a\n0.003,1,3,0,0.04,0.002,a\n0.003,2,3,0,0.04,-0.02,a\n"
        "0.004,1,1,0,0,0.003,a\n0.004,3,3,0,0.04,-0.04,a\n"  # no hand 2 at 0.004: skipped
    )
    data = read_markers(path, 3, 3)
    np.testing.assert_array_equal(data.t, [0.0, 0.002, 0.003])
    assert data.skipped == 4
    np.testing.assert_array_equal(data.k, [0, 2])
    np.testing.assert_array_equal(data.ij, [[2, 2], [2, 3]])


def test_smoother_is_exact_for_cubics_and_reduces_noise():
    rng = np.random.default_rng(6)
    t = np.sort(rng.random(300)) * 0.3  # uneven
    x = 2 - t + 3 * t**2 - 40 * t**3
    xs, v = smooth_trajectory(t, x[:, None], 0.01)
    np.testing.assert_allclose(xs[:, 0], x, atol=1e-12)
    np.testing.assert_allclose(v[:, 0], -1 + 6 * t - 120 * t**2, atol=1e-8)
    noisy = x + 1e-3 * rng.standard_normal(len(t))
    assert np.std(smooth_trajectory(t, noisy, 0.01)[0] - x) < 0.5e-3


# ---------------------------------------------------------------------------------- errors
GOOD = "t,i,j,x,y,z\n" + "".join(
    f"{k * 0.01},1,1,0,0,{k * 0.01}\n{k * 0.01},1,3,0,0.04,{k * 0.01}\n" for k in range(4)
)


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty marker file"),
        ("t,i,j,x,y,z\n", "no data rows"),
        ("t,i,j,x,y\n0,1,1,0,0\n", r"missing column\(s\) z"),
        (GOOD + "nan,2,2,0,0,0\n", "line 10, column t: NaN"),
        (GOOD + ",2,2,0,0,0\n", "line 10, column t: empty"),
        (GOOD + "0.0,2,2,0,abc,0\n", r"line 10, column y: not a number \('abc'\)"),
        (GOOD + "0.0,4,2,0,0,0\n", "line 10: i = 4 is outside 1..3"),
        (GOOD + "0.0,2,0,0,0,0\n", "line 10: j = 0 is outside 1..3"),
        (GOOD + "0.0,2,1.5,0,0,0\n", "column j: not an integer"),
        (GOOD + "0.0,1,1,0,0,0\n", r"line 10: marker \(1, 1\) repeated at t = 0 s"),
        (GOOD + "0.0,2,2,0,0,inf\n", "infinite"),
        ("t,i,j,x,y,z\n0,1,1,0,0,0\n0,2,2,0,0,0\n", r"corner \(1, 3\) \(hand 2\) has no sample"),
        (GOOD.replace("0.04,0.01\n", ",,\n").replace("0.04,0.02\n", "0.04,nan\n"), "only 2"),
        ("t,i,j,x,y,z\n0,1,1,0,0,0\n0,1,3,0,0,0\n0,1,3,1,0,0\n", "line 4: marker"),
        ("t,i,j,x,y,z\n0,1,1,0,0\n", "line 2 has 5 fields"),
    ],
)
def test_bad_files_fail_loudly(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=match) as info:
        read_markers(path, 3, 3)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "content, match",
    [
        (b"\x89PNG\r\n\x1a\n" + bytes(range(256)), "not a text file .byte 0 is not UTF-8"),
        (b"t,i,j,x,y,z\n0,1,1,0,0,0\x00\x00\n", "not a text file .it holds NUL bytes"),
    ],
)
def test_binary_file_is_a_one_line_data_error(tmp_path, content, match):
    path = tmp_path / "markers.bin"
    path.write_bytes(content)
    with pytest.raises(DataError, match=match) as info:
        read_markers(path, 3, 3)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_missing_file():
    with pytest.raises(DataError, match="cannot read marker file"):
        read_markers("/nonexistent/m.csv", 3, 3)


def test_data_that_cannot_identify_lambda(problem):
    t, cloth = trial(problem)
    with pytest.raises(DataError, match="do not move|move only"):
        still = np.repeat(cloth[:1], 50, axis=0)
        fit_lambda(problem, markers_from_cloth(t[:50], still, source="still.csv"))
    with pytest.raises(DataError, match="move only 0.0"):
        fit_lambda(problem, markers_from_cloth(t, cloth), window=(0.45, 0.5))
    with pytest.raises(DataError, match="only 1 observed non-corner marker"):
        fit_lambda(problem, markers_from_cloth(t, cloth, joints=[(5, 2)]))
    sparse = markers_from_cloth(t, cloth, joints=[(5, 2), (3, 4)])
    keep = sparse.k < 2  # markers at 2 instants only
    sparse = replace(sparse, k=sparse.k[keep], ij=sparse.ij[keep], xyz=sparse.xyz[keep])
    with pytest.raises(DataError, match="only 2 time sample"):
        fit_lambda(problem, sparse, window=(0.0, 0.4))
    with pytest.raises(DataError, match="t0 < t1"):
        fit_lambda(problem, markers_from_cloth(t, cloth), window=(0.3, 0.1))
    with pytest.raises(DataError, match="markers on a 4 x 5 grid"):
        fit_lambda(problem, markers_from_cloth(t[:5], np.zeros((5, 4, 5, 3))))


def test_well_conditioned_marks_coinciding_raw_points(problem):
    model = truth_model(problem)
    t = np.arange(201) / 1000.0
    still = np.zeros((len(t), 2, 3))
    still[:, 1, 1] = (COLS - 1) * 0.02
    ok = well_conditioned(model, t, t, still)
    assert ok[0].all()  # t = 0: the cloth hangs, raw points a link apart
    # a resting hand: once a joint's delay has passed, its raw point is the hand's
    late = t > model.delays_s.max() + 0.01
    assert not ok[late][:, 1:].any() and ok[late][:, 0].all()
    t_move, cloth = trial(problem)
    hands = cloth[:, 0, [0, -1]]
    mid = well_conditioned(model, [0.25], t_move, hands)[0]
    assert mid[:3, 0].all() and mid[:3, -1].all()  # the hand's own column, near the hand


def test_lambda_at_the_bound_warns(problem):
    from foldopt import FoldoptWarning

    t, cloth = trial(problem)
    with pytest.warns(FoldoptWarning, match="at the bound"):
        fit = fit_lambda(problem, markers_from_cloth(t, cloth), lam_bounds=(0.1, 0.5))
    assert fit.lam == pytest.approx(0.5, rel=1e-6)


def test_fast_and_careful_parsers_agree(tmp_path):
    rng = np.random.default_rng(7)
    t = np.arange(5) / 100
    cloth = rng.standard_normal((5, 3, 4, 3))
    cloth[1, 2, 2, 0] = np.nan
    write_markers(tmp_path / "plain.csv", t, cloth)  # numbers only: numpy's parser
    lines = (tmp_path / "plain.csv").read_text().splitlines()
    extra = [lines[0] + ",note"] + [line + ",x" for line in lines[1:]]  # text: the csv module
    (tmp_path / "extra.csv").write_text("\n".join(extra) + "\n")
    a, b = (read_markers(tmp_path / n, 3, 4) for n in ("plain.csv", "extra.csv"))
    for name in ("t", "hands", "k", "ij", "xyz"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.skipped == b.skipped == 1


def test_a_recording_that_starts_at_rest_fits_as_one_that_does_not(problem):
    # a recording usually starts before the motion: 100 ms of the cloth hanging at rest in
    # front of the trial. The model's clock starts at the motion, so the fit is unchanged
    # (noise-free: exact to the fit's own tolerance)
    t, cloth = trial(problem)
    rest = 100
    t2 = np.r_[np.arange(rest) / 1000.0, t + rest / 1000.0]
    cloth2 = np.concatenate([np.repeat(cloth[:1], rest, axis=0), cloth])
    fit = fit_lambda(problem, markers_from_cloth(t2, cloth2))
    assert fit.lam == pytest.approx(LAM, abs=1e-5)


def test_data_the_model_cannot_describe_never_fit_silently_at_a_bracket_edge(problem):
    # a cloth with strong sag fitted without sag: the selection of well-conditioned samples
    # moves with lambda. The fit stays within one grid step of the best lambda over all
    # samples, and if it ends on that bracket's edge it says so
    import warnings

    t, cloth = synthetic_trial(truth_model(problem, sag=0.8), hold_s=0.1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_lambda(problem, markers_from_cloth(t, cloth))
    best = int(np.argmin(fit.grid_rms_m))
    lo = fit.grid_lam[max(best - 1, 0)]
    hi = fit.grid_lam[min(best + 1, len(fit.grid_lam) - 1)]
    assert lo <= fit.lam <= hi
    at_edge = min(abs(fit.lam - lo), abs(fit.lam - hi)) <= 1e-6 * fit.lam
    warned = any("edge of its search bracket" in str(w.message) for w in caught)
    assert warned == at_edge
