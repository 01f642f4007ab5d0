"""Problem files: every key validated with a one-line error naming the key and the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from foldopt import ProblemError, load_problem, problem_from_string
from foldopt.problem import SCHEMA

BASE = """
[cloth]
rows = 20
cols = 20
link = 0.02
[motion]
duration = 0.4
"""


def test_defaults_follow_the_paper():
    p = problem_from_string(BASE)
    # Eq. 7: lambda = T / ((N - 1) l)
    assert p.cloth.lam_s_per_m == pytest.approx(0.4 / (19 * 0.02))
    assert p.robot.hand_spacing_m == pytest.approx(19 * 0.02)
    assert p.motion.sample_rate_hz == 1000
    assert p.robot.limits.velocity[0] == 2.0
    assert p.robot.limits.velocity[1] == pytest.approx(np.pi / 0.1)


@pytest.mark.parametrize(
    "extra, match",
    [
        ("[cloth]\nrows = 1\n", None),  # duplicate table is a TOML error
        ("[clothes]\nx = 1\n", r"unknown section \[clothes\]"),
        ("[robot]\nmodel = 3\n", r"\[robot\] model: must be a string"),
        ("[robot]\nslider_velocity = -1.0\n", r"\[robot\] slider_velocity: must be positive"),
        ("[robot]\nwrist_position = [1.0, -1.0]\n", r"wrist_position: must be \[lower"),
        ("[robot]\nspeed = 2\n", r"\[robot\] speed: unknown key"),
        ('[solver]\nmethod = "magic"\n', r"\[solver\] method: must be one of"),
        ('[fold]\nhorizon = "long"\n', r"\[fold\] horizon: must be a finite number"),
        ('[physics]\nbending_force = "sideways"\n', r"\[physics\] bending_force: must be one of"),
    ],
)
def test_bad_values_name_the_key(extra, match):
    with pytest.raises(ProblemError, match=match or "not valid TOML"):
        problem_from_string(BASE + extra, where="p.toml")


@pytest.mark.parametrize(
    "body, match",
    [
        (
            "[cloth]\nrows = 1\ncols = 20\nlink = 0.02\n[motion]\nduration = 0.4\n",
            r"\[cloth\] rows: must be at least 2",
        ),
        (
            "[cloth]\nrows = 20\ncols = 20\nlink = 0.0\n[motion]\nduration = 0.4\n",
            r"\[cloth\] link: must be positive",
        ),
        (
            "[cloth]\nrows = 20.5\ncols = 20\nlink = 0.02\n[motion]\nduration = 0.4\n",
            r"\[cloth\] rows: must be an integer",
        ),
        ("[cloth]\ncols = 20\nlink = 0.02\n[motion]\nduration = 0.4\n", r"\[cloth\] rows: missing"),
        (
            '[cloth]\nrows = 3\ncols = 3\nlink = 0.02\n[motion]\nduration = "free"\n',
            r"needs min and max",
        ),
        (
            "[cloth]\nrows = 3\ncols = 3\nlink = 0.02\n[motion]\nduration = -1.0\n",
            r"\[motion\] duration: must be positive",
        ),
        (
            "[cloth]\nrows = 3\ncols = 3\nlink = 0.02\nlam = nan\n[motion]\nduration = 1.0\n",
            r"\[cloth\] lam: must be a finite number",
        ),
    ],
)
def test_bad_sizes_and_missing_keys(body, match):
    with pytest.raises(ProblemError, match=match):
        problem_from_string(body, where="p.toml")


def test_error_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(BASE + "[robot]\nmodel = 1\n")
    with pytest.raises(ProblemError, match="broken.toml"):
        load_problem(path)
    with pytest.raises(ProblemError, match="cannot read"):
        load_problem(tmp_path / "missing.toml")


def test_limit_overrides_reach_the_robot():
    p = problem_from_string(
        BASE + "[robot]\nslider_acceleration = 20.0\nwrist_position = [-1.0, 1.2]\n"
    )
    assert p.robot.limits.acceleration[[0, 2]].tolist() == [20.0, 20.0]
    assert p.robot.limits.upper[[1, 3]].tolist() == [1.2, 1.2]


def test_typed_settings_and_schema_agree():
    """Every [solver], [fold], [physics] key sets a field of its settings class, and every field
    of [solver] and [fold] comes from a key (so no setting is read by string or defaulted twice);
    the [physics] defaults are the physics engine's own."""
    from dataclasses import fields

    from foldopt.physics import PhysicsSettings
    from foldopt.problem import FoldSettings, SolverSettings, section_settings

    for section, cls in (("solver", SolverSettings), ("fold", FoldSettings)):
        names = {f.name for f in fields(cls)}
        from_keys = {spec.attr or key for key, spec in SCHEMA[section].items()}
        assert names == from_keys, section
    physics_fields = {f.name for f in fields(PhysicsSettings)}
    for key, spec in SCHEMA["physics"].items():
        assert (spec.attr or key) in physics_fields, key
    assert section_settings("physics") == PhysicsSettings()


def test_file_values_reach_the_typed_settings():
    p = problem_from_string(
        BASE + "[solver]\nknots = 41\neps = 2e-4\n[fold]\nhorizon = 0.3\ncapture_radius = 0.05\n"
        "[physics]\nmass = 0.05\nair = false\nwind = [1.0, 0.0, -0.5]\ndrag_normal = 1.5\n"
    )
    assert (p.solver.knots, p.solver.eps_m) == (41, 2e-4)
    assert (p.fold.horizon_s, p.fold.capture_radius_m) == (0.3, 0.05)
    assert (p.physics.mass_kg, p.physics.air, p.physics.drag_normal) == (0.05, False, 1.5)
    assert p.physics.wind == (1.0, 0.0, -0.5)
    assert p.physics.gravity == p.cloth.gravity
    with pytest.raises(ProblemError, match=r"\[physics\] wind"):
        problem_from_string(BASE + "[physics]\nwind = [1.0, 0.0]\n")


def test_shipped_problems_load():
    from pathlib import Path

    files = sorted(Path(__file__).parents[2].joinpath("problems").glob("*.toml"))
    assert files
    for f in files:
        load_problem(f)


def test_resampled_profile_starts_at_the_grasp_and_keeps_links():
    import warnings

    from foldopt.errors import FoldoptWarning
    from foldopt.profiles import arc_points, line_points, resample_to_links

    line = resample_to_links(line_points([0.0, 0.0], [0.08, 0.0]), 5, 0.02)
    assert np.allclose(line, [[0.0, 0], [0.02, 0], [0.04, 0], [0.06, 0], [0.08, 0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldoptWarning)
        fine = resample_to_links(arc_points([0, -0.12], 0.24192, 90, 0), 20, 0.001)
    assert np.allclose(fine[0], [0.0, 0.12192])
    # a first segment spanning several links, then a turn
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, -0.1]])
    out = resample_to_links(pts, 11, 0.02)
    assert np.allclose(out[0], [0.0, 0.0])
    assert np.allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), 0.02)
    # every joint lies on the polyline
    on_first = np.isclose(out[:, 1], 0.0) & (out[:, 0] <= 0.1 + 1e-12)
    on_second = np.isclose(out[:, 0], 0.1) & (out[:, 1] <= 1e-12)
    assert np.all(on_first | on_second)


def test_shipped_hook_target_starts_where_the_file_says():
    from pathlib import Path

    p = load_problem(Path(__file__).parents[2] / "problems" / "hook.toml")
    assert np.allclose(p.target[0], [0.0, 0.10])
    assert np.allclose(np.linalg.norm(np.diff(p.target, axis=0), axis=1), p.cloth.link_m)


def test_physics_keys_refuse_what_physics_settings_refuses():
    """The [physics] ranges and choices are PhysicsSettings' own: a value it refuses, the
    problem file refuses too, naming the key."""
    from foldopt.errors import PhysicsError
    from foldopt.physics import PhysicsSettings

    for key, spec in SCHEMA["physics"].items():
        if spec.kind == "float":
            bad, toml = -1.0, "-1.0"
        elif spec.choices is not None:
            bad, toml = "nothing", '"nothing"'
        else:
            continue
        with pytest.raises(PhysicsError, match=f"PhysicsSettings.{spec.attr or key} must be"):
            PhysicsSettings(**{spec.attr or key: bad})
        with pytest.raises(ProblemError, match=rf"p\.toml: \[physics\] {key}: must be"):
            problem_from_string(BASE + f"[physics]\n{key} = {toml}\n", where="p.toml")


def test_the_perturbation_set_is_the_problem_s():
    """``[perturb]`` sets each factor's range; the draws are the same unit stream scaled to the
    ranges, and a bad range names its key."""
    from foldopt.foldsearch import sample_perturbations
    from foldopt.foldsearch.perturb import RANGES

    base = "[cloth]\nrows = 4\ncols = 4\nlink = 0.05\n[motion]\nduration = 0.2\n"
    default = problem_from_string(base)
    assert default.perturb.ranges == RANGES
    narrow = problem_from_string(base + "[perturb]\nmass = [1.0, 1.1]\nlate = [0.0, 0.0]\n")
    assert narrow.perturb.mass == (1.0, 1.1) and narrow.perturb.membrane == RANGES["membrane"]
    a = sample_perturbations(50, 3, ranges=default.perturb.ranges)
    b = sample_perturbations(50, 3, ranges=narrow.perturb.ranges)
    for p, q in zip(a, b, strict=True):
        u = (p.mass - 0.8) / 0.4  # the same unit draw, in either range
        assert q.mass == pytest.approx(1.0 + 0.1 * u, abs=1e-12)
        assert 1.0 <= q.mass <= 1.1 and q.late_s == 0.0 and q.membrane == p.membrane
    for body, message in (
        ("mass = [1.2, 0.8]", r"\[perturb\] mass: must be \[lower, upper\] with lower <= upper"),
        ("drag = [0.0, 1.0]", r"\[perturb\] drag: lower must be > 0"),
        ("late = [-0.001, 0.0]", r"\[perturb\] late: lower must be >= 0"),
        ("wind = [0.0, 1.0]", r"\[perturb\] wind: unknown key"),
    ):
        with pytest.raises(ProblemError, match=message):
            problem_from_string(base + "[perturb]\n" + body + "\n")


def test_a_fold_search_with_a_free_duration_needs_no_lambda():
    """lambda only sets a fold search's model prediction: without one the model follows Eq. 7
    at the duration found; a planning problem with a free duration still needs it."""
    from foldopt import Trajectory
    from foldopt.foldsearch.report import model_problem

    root = Path(__file__).parents[2] / "problems" / "fold.toml"
    text = "\n".join(line for line in root.read_text().splitlines() if not line.startswith("lam"))
    problem = problem_from_string(text)
    assert not problem.lam_given
    t = np.arange(172) / 1000.0  # a motion of T = 0.171 s, as the shipped fold's
    model = model_problem(problem, Trajectory(t, np.zeros((t.size, 4))))
    c = problem.cloth
    assert model.cloth.lam_s_per_m == pytest.approx(0.171 / ((c.rows - 1) * c.link_m), rel=1e-12)
    given = problem_from_string(root.read_text())
    assert model_problem(given, Trajectory(t, np.zeros((t.size, 4)))) is given
    plan_text = '[cloth]\nrows = 4\ncols = 4\nlink = 0.05\n[motion]\nduration = "free"\n'
    with pytest.raises(ProblemError, match='lam: required when duration = "free"'):
        problem_from_string(plan_text + "min = 0.2\nmax = 0.4\n")
