"""Problem files: the one schema, its validation, and the :class:`Problem` they become.

A problem file is TOML. Every section and key foldopt knows is declared once, in
:data:`SCHEMA`, with its type, default, range and meaning; ``foldopt schema`` prints it, and the
README's table is made from it. An unknown section or key, a wrong type, or a value out of range
is a :class:`~foldopt.errors.ProblemError` whose one-line message names the file and the key.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .cloth import ClothModel
from .errors import PhysicsError, ProblemError
from .physics.settings import BENDING_FORCES, ENGINE_NAMES, PhysicsSettings
from .robot import BUILTIN_MODELS, DEFAULT_LIMITS, Limits, Robot, load_robot

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REQUIRED = object()


@dataclass(frozen=True)
class Key:
    """One key of the schema: accepted kinds, default, range check and meaning (with units)."""

    kind: str  # "int", "float", "str", "bool", "pair", "triple", "points", "float|free"
    default: Any
    doc: str
    check: Any = None  # callable(value) -> message or None
    choices: tuple | None = None
    attr: str | None = None  # the field of the section's settings dataclass, if not the key


#: The physics engines' own defaults, which the ``[physics]`` keys take.
_PHYSICS = PhysicsSettings()


def _positive(v):
    return None if v > 0 else "must be positive"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _at_least_two(v):
    return None if v >= 2 else "must be at least 2"


def _at_least_one(v):
    return None if v >= 1 else "must be at least 1"


def _unit_interval(v):
    return None if 0 <= v <= 1 else "must be within [0, 1]"


def _ordered_pair(v):
    return None if v[0] < v[1] else "must be [lower, upper] with lower < upper"


def _limit_keys(kind: str, unit: str) -> dict[str, Key]:
    """The position, speed and acceleration keys of one joint kind (both hands)."""
    d = DEFAULT_LIMITS[kind]
    return {
        f"{kind}_position": Key(
            "pair",
            list(d["position"]),
            f"{kind} range [lo, hi] ({unit}); default the URDF's <limit> (the built-in's shown)",
            _ordered_pair,
        ),
        f"{kind}_velocity": Key(
            "float", d["velocity"], f"{kind} speed limit ({unit}/s); default the URDF's", _positive
        ),
        f"{kind}_acceleration": Key(
            "float", d["acceleration"], f"{kind} acceleration limit ({unit}/s^2)", _positive
        ),
    }


#: The problem schema: section -> key -> :class:`Key`. The one source of truth.
SCHEMA: dict[str, dict[str, Key]] = {
    "cloth": {
        "rows": Key("int", REQUIRED, "m, joints away from the grasped edge", _at_least_two),
        "cols": Key("int", REQUIRED, "n, joints along the grasped edge", _at_least_two),
        "link": Key("float", REQUIRED, "l, link length (m)", _positive),
        "lam": Key(
            "float",
            None,
            "lambda, normalised time delay (s/m); default T / ((rows-1) l) (Eq. 7)",
            _positive,
        ),
        "blend": Key(
            "float",
            0.5,
            "weight of the longitudinal correction where a joint has "
            "both predecessors (lateral: 1 - blend)",
            _unit_interval,
        ),
        "sag": Key(
            "float",
            0.0,
            "kappa, gravity gain of the raw positions (0 = the paper's "
            "model); the paper planner compensates it",
            _non_negative,
        ),
        "hand_spacing": Key(
            "float", None, "L, hand 2's offset along +y (m); default (cols-1) link", _positive
        ),
    },
    "robot": {
        "model": Key(
            "str",
            "dual_hand_slider",
            "built-in model name or URDF path (relative to the problem file)",
        ),
        **_limit_keys("slider", "m"),
        **_limit_keys("wrist", "rad"),
    },
    "motion": {
        "duration": Key(
            "float|free",
            REQUIRED,
            'T, motion time (s), or "free": the optimiser chooses it within [min, max]',
            _positive,
        ),
        "min": Key("float", None, 'shortest T when duration = "free" (s)', _positive),
        "max": Key("float", None, 'longest T when duration = "free" (s)', _positive),
        "sample_rate": Key(
            "float", 1000.0, "control rate of the output trajectory (Hz)", _positive
        ),
    },
    "target": {
        "points": Key(
            "points",
            None,
            "side-view profile [[x, z], ...] (m) of hand 1's column at "
            "the stop, from the grasp (c_1) to the free end (c_N)",
        ),
        "shape": Key("str", None, "a named profile instead of points", choices=("arc", "line")),
        "center": Key("pair", None, "arc: centre [x, z] (m)"),
        "radius": Key("float", None, "arc: radius (m)", _positive),
        "start_deg": Key("float", None, "arc: angle of c_1 from +x towards +z (deg)"),
        "end_deg": Key("float", None, "arc: angle of c_N (deg)"),
        "start": Key("pair", None, "line: c_1 [x, z] (m)"),
        "end": Key("pair", None, "line: c_N [x, z] (m)"),
    },
    "start": {
        "grasp": Key(
            "pair",
            None,
            "grasp point [x, z] (m) at t = 0; default the target's free "
            "end (Eq. 7); the cloth hangs straight down from it",
        ),
    },
    "solver": {
        "method": Key("str", "optimize", "planner", choices=("optimize", "paper")),
        "hands": Key(
            "str", "alike", "optimise both hands alike or separately", choices=("alike", "separate")
        ),
        "knots": Key("int", 81, "knots of the optimised joint trajectory", _at_least_two),
        "smoothness": Key(
            "float", 1e-3, "weight of the jerk term against the profile error (mm^2)", _non_negative
        ),
        "max_iter": Key("int", 500, "IPOPT iteration limit", _positive),
        "tol": Key("float", 1e-8, "IPOPT tolerance", _positive),
        "eps": Key(
            "float",
            1e-4,
            "guard of the model's normalisation in the optimiser (m)",
            _positive,
            attr="eps_m",
        ),
        "retime_rounds": Key("int", 4, "most re-solve rounds to reconcile with toppra", _positive),
        "verbose": Key("bool", False, "print the solver's log"),
    },
    "fold": {
        "horizon": Key(
            "float", 0.5, "time simulated after the stop (s)", _non_negative, attr="horizon_s"
        ),
        "capture_radius": Key(
            "float",
            0.03,
            "the free edge is captured within this distance of the grasp points (m)",
            _positive,
            attr="capture_radius_m",
        ),
        "goal": Key(
            "str",
            "report",
            "report: the fold phase is reported; capture: foldopt fold searches for a graspable "
            "fold (the free edge's corners and middle within capture_radius of the grasp line)",
            choices=("report", "capture"),
        ),
        "capture_speed": Key(
            "float",
            1.5,
            "capture: the free edge is graspable within the radius at up to this speed "
            "relative to the hands (m/s)",
            _positive,
            attr="capture_speed_mps",
        ),
        "dwell": Key(
            "float",
            0.03,
            "capture: ... or when it stays within the radius this long (s), about a fast "
            "hand's closing time",
            _positive,
            attr="dwell_s",
        ),
    },
    "search": {
        "budget": Key("int", 100, "fold search: physics runs of the search cloth", _positive),
        "grid": Key(
            "intpair",
            [8, 8],
            "fold search: [rows, cols] of the coarse physics cloth the search runs on (the "
            "best candidates are confirmed on the [physics] cloth)",
        ),
        "timestep": Key(
            "float",
            None,
            "fold search: time step of the search cloth (s); default the [physics] timestep",
            _positive,
            attr="timestep_s",
        ),
        "population": Key(
            "int", 10, "fold search: CMA-ES population (candidates per generation)", _at_least_two
        ),
        "sigma": Key(
            "float",
            0.25,
            "fold search: CMA-ES initial step, in the unit cube of the motion parameters",
            _positive,
        ),
        "seed": Key(
            "int", 1, "fold search: seed of CMA-ES and of the perturbations", _non_negative
        ),
        "confirm": Key(
            "int", 3, "fold search: best candidates re-run on the [physics] cloth", _positive
        ),
        "trials": Key(
            "int",
            20,
            "fold search: perturbed runs of the best motion for its success rate (0: none)",
            _non_negative,
        ),
        "robust": Key(
            "int",
            0,
            "fold search: K > 0 adds a robust stage after the search: CMA-ES again from its best, "
            "each candidate run on the nominal and K perturbed cloths (0: no robust stage)",
            _non_negative,
        ),
        "robust_budget": Key("int", 96, "fold search: physics runs of the robust stage", _positive),
        "robust_sigma": Key(
            "float", 0.08, "fold search: CMA-ES initial step of the robust stage", _positive
        ),
        "robust_screen": Key(
            "float",
            None,
            "fold search: robust stage: a candidate runs on the perturbed cloths only if its "
            "nominal score is at most this (>= 1; else it scores its nominal run, and one run on "
            "all cloths its robust score capped at this); default every candidate runs on all",
            _at_least_one,
            attr="robust_screen",
        ),
        "start": Key(
            "table",
            None,
            "fold search: start motion {slider_end_m = ..., ...}, all eight parameters of "
            "foldopt.foldsearch.family (its first candidate); default the paper's motion in "
            "outline",
        ),
    },
    "physics": {
        "mass": Key("float", _PHYSICS.mass_kg, "cloth mass (kg)", _positive, attr="mass_kg"),
        "membrane_stiffness": Key(
            "float", _PHYSICS.membrane_stiffness, "membrane stiffness E t (N/m)", _positive
        ),
        "bending_stiffness": Key(
            "float", _PHYSICS.bending_stiffness, "bending stiffness D (N m)", _non_negative
        ),
        "damping": Key(
            "float",
            _PHYSICS.damping,
            "stiffness-proportional (Rayleigh) damping coefficient (s)",
            _non_negative,
        ),
        "timestep": Key(
            "float", _PHYSICS.timestep_s, "largest time step (s)", _positive, attr="timestep_s"
        ),
        "settle": Key(
            "float",
            _PHYSICS.settle_s,
            "settling time before the motion (s)",
            _non_negative,
            attr="settle_s",
        ),
        "air": Key("bool", _PHYSICS.air, "aerodynamic drag on the cloth (false: a vacuum)"),
        "air_density": Key(
            "float", _PHYSICS.air_density, "density of the air (kg/m^3)", _non_negative
        ),
        "drag_normal": Key(
            "float",
            _PHYSICS.drag_normal,
            "normal drag coefficient C_n of a cloth element moving face-on",
            _non_negative,
        ),
        "drag_tangential": Key(
            "float",
            _PHYSICS.drag_tangential,
            "tangential (skin-friction) coefficient C_t",
            _non_negative,
        ),
        "wind": Key("triple", list(_PHYSICS.wind), "constant wind velocity [x, y, z] (m/s)"),
        "mesh": Key(
            "str",
            _PHYSICS.mesh,
            "triangulation: isotropic (mirror-symmetric, isotropic bending) or grid (MuJoCo's "
            "grid flexcomp, one diagonal per cell)",
            choices=("isotropic", "grid"),
        ),
        "grid": Key(
            "intpair",
            None,
            "[rows, cols] of a coarser simulated cloth of the same size (square cells), "
            "mapped back onto the model's grid; default the model's grid",
        ),
        "engine": Key(
            "str",
            _PHYSICS.engine,
            "cloth engine: mujoco (MuJoCo flex) or springs (numpy mass-spring lattice)",
            choices=ENGINE_NAMES,
        ),
        "bending_force": Key(
            "str",
            _PHYSICS.bending_force,
            "MuJoCo engine: explicit (MuJoCo's linear bending force applied at the start of "
            "each step; faster) or implicit (inside MuJoCo's implicit step)",
            choices=BENDING_FORCES,
        ),
    },
}


def _kind_ok(kind: str, v: Any) -> tuple[bool, Any]:
    """Whether ``v`` is of ``kind``; returns the normalised value."""
    is_num = isinstance(v, (int, float)) and not isinstance(v, bool)
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool), v
    if kind == "float":
        return is_num and math.isfinite(v), float(v) if is_num else v
    if kind == "float|free":
        if v == "free":
            return True, v
        return is_num and math.isfinite(v), float(v) if is_num else v
    if kind == "str":
        return isinstance(v, str), v
    if kind == "bool":
        return isinstance(v, bool), v
    if kind == "intpair":
        ok = (
            isinstance(v, list)
            and len(v) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= 2 for x in v)
        )
        return ok, tuple(v) if ok else v
    if kind in ("pair", "triple"):
        ok = (
            isinstance(v, list)
            and len(v) == (2 if kind == "pair" else 3)
            and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in v
            )
        )
        return ok, [float(x) for x in v] if ok else v
    if kind == "table":
        ok = isinstance(v, dict) and all(_kind_ok("float", x)[0] for x in v.values())
        return ok, {str(k): float(x) for k, x in v.items()} if ok else v
    if kind == "points":
        ok = isinstance(v, list) and len(v) >= 2 and all(_kind_ok("pair", p)[0] for p in v)
        return ok, np.array(v, dtype=float) if ok else v
    raise AssertionError(kind)


_KIND_TEXT = {
    "int": "an integer",
    "float": "a finite number",
    "str": "a string",
    "bool": "true or false",
    "pair": "a pair of numbers [a, b]",
    "triple": "three numbers [x, y, z]",
    "intpair": "two integers >= 2 [rows, cols]",
    "points": "a list of at least 2 pairs [[x, z], ...]",
    "float|free": 'a positive number or "free"',
    "table": "a table of finite numbers {name = value, ...}",
}


def validate(data: dict, where: str) -> dict[str, dict[str, Any]]:
    """Check ``data`` (a parsed TOML document) against :data:`SCHEMA`; fill in defaults.

    Raises:
        ProblemError: naming ``where`` and the offending ``[section] key``.
    """
    out: dict[str, dict[str, Any]] = {}
    for section, body in data.items():
        if section not in SCHEMA:
            raise ProblemError(f"{where}: unknown section [{section}] (known: {', '.join(SCHEMA)})")
        if not isinstance(body, dict):
            raise ProblemError(f"{where}: [{section}] must be a table")
    for section, keys in SCHEMA.items():
        body = data.get(section, {})
        values: dict[str, Any] = {}
        for key in body:
            if key not in keys:
                raise ProblemError(
                    f"{where}: [{section}] {key}: unknown key (known: {', '.join(keys)})"
                )
        for key, spec in keys.items():
            if key not in body:
                if spec.default is REQUIRED:
                    raise ProblemError(f"{where}: [{section}] {key}: missing ({spec.doc})")
                values[key] = None if spec.default is REQUIRED else spec.default
                continue
            ok, v = _kind_ok(spec.kind, body[key])
            if not ok:
                raise ProblemError(
                    f"{where}: [{section}] {key}: must be {_KIND_TEXT[spec.kind]},"
                    f" got {body[key]!r}"
                )
            if spec.choices is not None and v not in spec.choices:
                raise ProblemError(
                    f"{where}: [{section}] {key}: must be one of "
                    f"{', '.join(map(repr, spec.choices))}, got {v!r}"
                )
            if spec.check is not None and v != "free":
                msg = spec.check(v)
                if msg:
                    raise ProblemError(f"{where}: [{section}] {key}: {msg}, got {body[key]!r}")
            values[key] = v
        out[section] = values
    return out


@dataclass(frozen=True)
class SolverSettings:
    """``[solver]``: the planner and the optimiser's settings (meanings in :data:`SCHEMA`)."""

    method: str
    hands: str
    knots: int
    smoothness: float
    max_iter: int
    tol: float
    eps_m: float
    retime_rounds: int
    verbose: bool


@dataclass(frozen=True)
class FoldSettings:
    """``[fold]``: the fold phase after the stop (meanings in :data:`SCHEMA`)."""

    horizon_s: float
    capture_radius_m: float
    goal: str
    capture_speed_mps: float
    dwell_s: float


@dataclass(frozen=True)
class SearchSettings:
    """``[search]``: the fold search's budget and optimiser (meanings in :data:`SCHEMA`)."""

    budget: int
    grid: tuple[int, int]
    population: int
    sigma: float
    seed: int
    confirm: int
    trials: int
    robust: int
    robust_budget: int
    robust_sigma: float
    start: tuple[tuple[str, float], ...] | None = None  # (name, value) pairs, as in the file
    timestep_s: float | None = None  # None: the [physics] timestep
    robust_screen: float | None = None  # None: every robust candidate on every cloth

    def __post_init__(self) -> None:
        object.__setattr__(self, "grid", tuple(int(n) for n in self.grid))
        if self.start is not None:
            pairs = self.start.items() if isinstance(self.start, dict) else self.start
            object.__setattr__(self, "start", tuple((str(k), float(v)) for k, v in pairs))


def section_settings(section: str, values: dict[str, Any] | None = None, **extra):
    """The typed settings of a ``section`` from its validated ``values`` (default: defaults).

    ``[solver]`` gives a :class:`SolverSettings`, ``[fold]`` a :class:`FoldSettings`,
    ``[physics]`` a :class:`~foldopt.physics.settings.PhysicsSettings`; each key goes to the
    field its :class:`Key` names (``attr``), ``extra`` adds fields no key sets.
    """
    cls = {
        "solver": SolverSettings,
        "fold": FoldSettings,
        "search": SearchSettings,
        "physics": PhysicsSettings,
    }[section]
    keys = SCHEMA[section]
    if values is None:
        values = {key: spec.default for key, spec in keys.items()}
    return cls(**{spec.attr or key: values[key] for key, spec in keys.items()}, **extra)


@dataclass(frozen=True)
class Motion:
    """Motion timing: fixed ``duration_s``, or free within ``[min_s, max_s]``."""

    duration_s: float | None
    min_s: float | None
    max_s: float | None
    sample_rate_hz: float

    @property
    def free(self) -> bool:
        """Whether the optimiser chooses the duration."""
        return self.duration_s is None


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
    physics: PhysicsSettings
    source: str
    lam_given: bool
    cache: dict = field(repr=False, default_factory=dict, compare=False)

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


def _build(values: dict, where: str, base_dir: Path, given: set[tuple[str, str]]) -> Problem:
    from .profiles import target_from_values

    c, r, mo = values["cloth"], values["robot"], values["motion"]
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
    if motion.sample_rate_hz * (motion.duration_s or motion.max_s) < 2:
        raise ProblemError(f"{where}: [motion] sample_rate gives fewer than 2 samples")
    link = c["link"]
    lam = c["lam"]
    if lam is None:
        T = motion.duration_s if motion.duration_s is not None else None
        if T is None:
            raise ProblemError(f'{where}: [cloth] lam: required when duration = "free"')
        lam = T / ((c["rows"] - 1) * link)
    spacing = c["hand_spacing"] if c["hand_spacing"] is not None else (c["cols"] - 1) * link
    cloth = ClothModel(
        rows=c["rows"], cols=c["cols"], link_m=link, lam_s_per_m=lam, blend=c["blend"], sag=c["sag"]
    )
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
    robot = robot.with_limits(_override_limits(robot.limits, r, given))
    target = target_from_values(values["target"], cloth, where)
    grasp = values["start"]["grasp"]
    fold = section_settings("fold", values["fold"])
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


def schema_text() -> str:
    """The schema as Markdown tables, one per section (``foldopt schema``)."""
    lines = []
    for section, keys in SCHEMA.items():
        lines += [
            f"### [{section}]",
            "",
            "| key | type | default | meaning |",
            "| --- | --- | --- | --- |",
        ]
        for key, spec in keys.items():
            default = (
                "required"
                if spec.default is REQUIRED
                else ("-" if spec.default is None else repr(spec.default))
            )
            doc = spec.doc + (f" (one of {', '.join(spec.choices)})" if spec.choices else "")
            lines.append(f"| {key} | {spec.kind} | {default} | {doc} |")
        lines.append("")
    return "\n".join(lines)
