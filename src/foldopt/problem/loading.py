"""Loading a problem file: TOML, validated against the schema, built into a :class:`Problem`."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cloth import ClothModel
from ..errors import PhysicsError, ProblemError
from ..physics.settings import PhysicsSettings
from ..robot import BUILTIN_MODELS, Limits, Robot, load_robot
from .perturb import PerturbSettings
from .schema import validate
from .settings import FoldSettings, Motion, SearchSettings, SolverSettings, section_settings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class Problem:
    """A loaded problem: the robot and the cloth it holds, and what is asked of them.

    Attributes:
        cloth: The cloth model (its lambda is the problem's lambda).
        robot: The robot with the problem's limits.
        motion: Timing.
        target: The link-length-corrected target profile, (N, 2) (m), or None.
        start_grasp: Grasp point (x, z) at t = 0 (m), or None for the default.
        solver: ``[solver]`` settings.
        fold: ``[fold]`` settings.
        search: ``[search]`` settings (the fold search, :mod:`foldopt.foldsearch`).
        perturb: ``[perturb]``, the perturbation set's ranges (a fold's robustness).
        physics: ``[physics]`` settings (the physics cloth that judges a plan).
        source: The file it came from ("<string>" when built in memory).
        lam_given: Whether the file set lambda (otherwise it follows Eq. 7).
    """

    cloth: ClothModel
    robot: Robot
    motion: Motion
    target: np.ndarray | None
    start_grasp: tuple[float, float] | None
    solver: SolverSettings
    fold: FoldSettings
    search: SearchSettings
    perturb: PerturbSettings
    physics: PhysicsSettings
    source: str
    lam_given: bool
    cache: dict = field(repr=False, default_factory=dict, compare=False)

    @property
    def target_profile(self) -> np.ndarray:
        """The target profile (N, 2) (m), for a stage that needs one.

        Raises:
            ProblemError: The problem has no ``[target]``.
        """
        if self.target is None:
            raise ProblemError(f"{self.source}: no [target] profile")
        return self.target

    @property
    def name(self) -> str:
        """The problem's name: its file stem."""
        return Path(self.source).stem

    def with_lam(self, lam: float) -> Problem:
        """The same problem with another lambda (s/m)."""
        from dataclasses import replace

        return replace(self, cloth=replace(self.cloth, lam_s_per_m=float(lam)), lam_given=True)


def _override_limits(base: Limits, r: dict, given: set[tuple[str, str]]) -> Limits:
    """The robot's own limits (its URDF's), with the ``[robot]`` keys the file gives on top."""
    lower, upper = base.lower.copy(), base.upper.copy()
    velocity, acceleration = base.velocity.copy(), base.acceleration.copy()
    for kind, joints in (("slider", [0, 2]), ("wrist", [1, 3])):
        if ("robot", f"{kind}_position") in given:
            lower[joints], upper[joints] = r[f"{kind}_position"]
        if ("robot", f"{kind}_velocity") in given:
            velocity[joints] = r[f"{kind}_velocity"]
        if ("robot", f"{kind}_acceleration") in given:
            acceleration[joints] = r[f"{kind}_acceleration"]
    return Limits(lower, upper, velocity, acceleration)


def _motion(mo: dict, where: str) -> Motion:
    """The ``[motion]`` section: a fixed duration on the sample grid, or a free one in range."""
    if mo["duration"] == "free":
        if mo["min"] is None or mo["max"] is None:
            raise ProblemError(f'{where}: [motion] duration = "free" needs min and max')
        if mo["min"] >= mo["max"]:
            raise ProblemError(f"{where}: [motion] min must be below max")
        motion = Motion(None, mo["min"], mo["max"], mo["sample_rate"])
    else:
        if mo["min"] is not None or mo["max"] is not None:
            raise ProblemError(f'{where}: [motion] min and max go with duration = "free"')
        motion = Motion(mo["duration"], None, None, mo["sample_rate"])
        samples = mo["duration"] * mo["sample_rate"]
        if abs(samples - round(samples)) > 1e-6:
            raise ProblemError(
                f"{where}: [motion] duration = {mo['duration']} s is not a whole number of "
                f"samples at sample_rate = {mo['sample_rate']} Hz"
            )
    if motion.sample_rate_hz * motion.longest_s < 2:
        raise ProblemError(f"{where}: [motion] sample_rate gives fewer than 2 samples")
    return motion


def _robot(r: dict, c: dict, where: str, base_dir: Path, given: set[tuple[str, str]]) -> Robot:
    """The ``[robot]`` section: the built-in or a URDF (relative to the problem file), with the
    hand spacing and the limits the file gives."""
    spacing = c["hand_spacing"] if c["hand_spacing"] is not None else (c["cols"] - 1) * c["link"]
    model = r["model"]
    if model in BUILTIN_MODELS:
        robot = load_robot(model, spacing)
    else:  # a URDF path, relative to the problem file
        path = Path(model)
        robot = load_robot(str(path if path.is_absolute() else base_dir / path), spacing)
        if c["hand_spacing"] is not None and abs(robot.hand_spacing_m - spacing) > 1e-9:
            raise ProblemError(
                f"{where}: [cloth] hand_spacing = {spacing} m, but the URDF places hand 2 at "
                f"{robot.hand_spacing_m:.4f} m"
            )
    return robot.with_limits(_override_limits(robot.limits, r, given))


def _build(values: dict, where: str, base_dir: Path, given: set[tuple[str, str]]) -> Problem:
    from ..profiles import target_from_values

    c = values["cloth"]
    motion = _motion(values["motion"], where)
    fold = section_settings("fold", values["fold"])
    link = c["link"]
    lam = c["lam"]
    if lam is None:
        if motion.duration_s is None and fold.goal != "capture":
            raise ProblemError(
                f'{where}: [cloth] lam: required when duration = "free" (except for a fold '
                'search, [fold] goal = "capture", whose model follows Eq. 7 at the T found)'
            )
        # Eq. 7 at the duration (a fold search's free one: at its longest until a T is found;
        # the model only predicts there, see foldopt.foldsearch.report.model_problem)
        lam = motion.longest_s / ((c["rows"] - 1) * link)
    cloth = ClothModel(
        rows=c["rows"], cols=c["cols"], link_m=link, lam_s_per_m=lam, blend=c["blend"], sag=c["sag"]
    )
    robot = _robot(values["robot"], c, where, base_dir, given)
    target = target_from_values(values["target"], cloth, where)
    grasp = values["start"]["grasp"]
    if fold.goal == "capture" and grasp is None:
        raise ProblemError(
            f'{where}: [fold] goal = "capture" needs [start] grasp, where the hands start'
        )
    try:
        physics = section_settings("physics", values["physics"], gravity=cloth.gravity)
    except PhysicsError as exc:
        raise ProblemError(f"{where}: [physics]: {exc}") from None
    return Problem(
        cloth=cloth,
        robot=robot,
        motion=motion,
        target=target,
        start_grasp=tuple(grasp) if grasp is not None else None,
        solver=section_settings("solver", values["solver"]),
        fold=fold,
        search=section_settings("search", values["search"]),
        perturb=section_settings("perturb", values["perturb"]),
        physics=physics,
        source=where,
        lam_given=c["lam"] is not None,
    )


def load_problem(path: str | Path) -> Problem:
    """Read, validate and build a problem file.

    Raises:
        ProblemError: The file is missing, not TOML, or breaks the schema.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ProblemError(f"{path}: cannot read problem file ({exc.strerror})") from None
    return problem_from_string(text, where=str(path), base_dir=path.parent)


def problem_from_string(
    text: str, where: str = "<string>", base_dir: Path | None = None
) -> Problem:
    """Build a problem from TOML text (for notebooks and tests)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{where}: not valid TOML ({exc})") from None
    given = {(sec, key) for sec, body in data.items() if isinstance(body, dict) for key in body}
    return _build(validate(data, where), where, base_dir or Path.cwd(), given)
