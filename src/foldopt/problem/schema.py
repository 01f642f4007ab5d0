"""The problem schema: every section and key of a problem file, and its validation.

Every section and key foldopt knows is declared once, in :data:`SCHEMA`, with its type, default,
range and meaning; :func:`validate` checks a parsed file against it and fills in the defaults,
:func:`schema_text` prints it (``foldopt schema``, the docs' problem-file reference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..physics.settings import FIELD_RULES, NON_NEGATIVE, POSITIVE, PhysicsSettings
from ..robot import DEFAULT_LIMITS
from .perturb import PerturbSettings

REQUIRED = object()

#: The fold search's motion families (``[search] family``; their parameters:
#: :data:`foldopt.foldsearch.family.FAMILIES`).
FAMILY_NAMES = ("pull-swing", "pull-swing-return")


@dataclass(frozen=True)
class Key:
    """One key of the schema: accepted kinds, default, range check and meaning (with units)."""

    kind: str  # "int", "float", "str", "bool", "pair", "triple", "points", "float|free"
    default: Any
    doc: str
    check: Any = None  # callable(value) -> message or None
    choices: tuple | None = None
    attr: str | None = None  # the field of the section's settings dataclass, if not the key


#: The range rules ``PhysicsSettings`` checks its fields against, for the other keys too.
_positive = POSITIVE.problem_check
_non_negative = NON_NEGATIVE.problem_check


def _at_least_two(v):
    return None if v >= 2 else "must be at least 2"


def _at_least_one(v):
    return None if v >= 1 else "must be at least 1"


def _unit_interval(v):
    return None if 0 <= v <= 1 else "must be within [0, 1]"


def _ordered_pair(v):
    return None if v[0] < v[1] else "must be [lower, upper] with lower < upper"


def _range(low_rule: str, low_ok):
    """A perturbation range ``[lower, upper]``, lower <= upper, lower ``low_rule``."""

    def check(v):
        if v[0] > v[1]:
            return "must be [lower, upper] with lower <= upper"
        return None if low_ok(v[0]) else f"lower must be {low_rule}"

    return check


#: The ``[perturb]`` keys' meanings; their defaults are ``PerturbSettings``' (one definition).
_PERTURB_DOCS = {
    "mass": ("multiplier of [physics] mass", "> 0", lambda x: x > 0),
    "membrane": ("multiplier of [physics] membrane_stiffness", "> 0", lambda x: x > 0),
    "bending": ("multiplier of [physics] bending_stiffness", "> 0", lambda x: x > 0),
    "drag": ("multiplier of [physics] drag_normal and drag_tangential", "> 0", lambda x: x > 0),
    "late": ("delay (s) of one hand, 1 or 2 at random", ">= 0", lambda x: x >= 0),
    "swing": ("sliders' excursion (m) before the motion", "any", lambda x: True),
}


def _perturb_keys() -> dict[str, Key]:
    default = PerturbSettings()
    return {
        key: Key(
            "pair",
            list(getattr(default, key)),
            f"perturbation set: range [lower, upper] of the {doc}, drawn uniformly in each "
            "trial and robust cloth",
            _range(rule, ok),
        )
        for key, (doc, rule, ok) in _PERTURB_DOCS.items()
    }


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


#: The ``[physics]`` keys: key -> (the :class:`~foldopt.physics.settings.PhysicsSettings` field
#: it sets, meaning). Kind, default, range and choices are the field's own: its default and its
#: rule in :data:`~foldopt.physics.settings.FIELD_RULES`.
_PHYSICS_KEYS = {
    "mass": ("mass_kg", "cloth mass (kg)"),
    "mass_skew": (
        "mass_skew",
        "left-right mass difference: vertex masses scaled by 1 + mass_skew (2 y / W - 1) "
        "across the width (y from hand 1's corner), the total unchanged (0.05: the hand-2 half "
        "about 5 % heavier)",
    ),
    "membrane_stiffness": ("membrane_stiffness", "membrane stiffness E t (N/m)"),
    "bending_stiffness": ("bending_stiffness", "bending stiffness D (N m)"),
    "damping": ("damping", "stiffness-proportional (Rayleigh) damping coefficient (s)"),
    "timestep": ("timestep_s", "largest time step (s)"),
    "settle": ("settle_s", "settling time before the motion (s)"),
    "air": ("air", "aerodynamic drag on the cloth (false: a vacuum)"),
    "air_density": ("air_density", "density of the air (kg/m^3)"),
    "drag_normal": ("drag_normal", "normal drag coefficient C_n of a cloth element moving face-on"),
    "drag_tangential": ("drag_tangential", "tangential (skin-friction) coefficient C_t"),
    "wind": ("wind", "constant wind velocity [x, y, z] (m/s)"),
    "self_collision": (
        "self_collision",
        "self-contact: MuJoCo's flex self-collision (mujoco engine) or a repulsion between "
        "vertices that are not neighbours within 2 collision_radius (batch engine)",
    ),
    "collision_radius": (
        "collision_radius_m",
        "contact radius (m): MuJoCo's flex element radius, half the batch engine's contact gap",
    ),
    "mesh": (
        "mesh",
        "triangulation: isotropic (mirror-symmetric, isotropic bending) or grid (MuJoCo's "
        "grid flexcomp, one diagonal per cell)",
    ),
    "grid": (
        "grid",
        "[rows, cols] of a coarser simulated cloth of the same size (square cells), "
        "mapped back onto the model's grid; default the model's grid",
    ),
    "engine": (
        "engine",
        "cloth engine: mujoco (MuJoCo flex), springs (numpy mass-spring lattice) or batch "
        "(the MuJoCo cloth, explicit in JAX, many runs at once)",
    ),
    "bending_force": (
        "bending_force",
        "MuJoCo engine: explicit (MuJoCo's linear bending force applied at the start of "
        "each step; faster) or implicit (inside MuJoCo's implicit step)",
    ),
    "precision": (
        "precision",
        "batch engine's arithmetic: float64 (MuJoCo's forces to rounding) or float32 (about "
        "twice as fast on a CPU)",
    ),
}


def _physics_keys() -> dict[str, Key]:
    """The ``[physics]`` section of :data:`SCHEMA`: the physics engines' own defaults and rules."""
    defaults = PhysicsSettings()
    keys = {}
    for key, (attr, doc) in _PHYSICS_KEYS.items():
        rule = FIELD_RULES[attr]
        default = getattr(defaults, attr)
        keys[key] = Key(
            rule.kind,
            list(default) if isinstance(default, tuple) else default,
            doc,
            rule.problem_check,
            rule.choices,
            attr=None if attr == key else attr,
        )
    return keys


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
        "robust_fresh": Key(
            "bool",
            True,
            "fold search: robust stage on fresh draws: each generation's candidates run on K new "
            "draws of the perturbation set, the incumbent re-run on each, candidates ranked by "
            "their pooled success (false: the same K cloths for every candidate)",
        ),
        "restarts": Key(
            "int",
            1,
            "fold search: CMA-ES runs of the robust stage, each with its share of robust_budget, "
            "from the search's best distinct candidates",
            _positive,
        ),
        "confirm_draws": Key(
            "int",
            None,
            "fold search: after a robust stage on fresh draws, the best candidates are confirmed "
            "on this many new draws (and the nominal cloth); default robust",
            _positive,
        ),
        "cross_check": Key(
            "int",
            0,
            "fold search: the first N trials again on MuJoCo at its default step (the "
            "independent cross-check, in fold.json's cross_check); 0: none",
            _non_negative,
        ),
        "family": Key(
            "str",
            FAMILY_NAMES[0],
            "fold search: the motion family: pull-swing (eight parameters), or pull-swing-return "
            "(and a second wrist knot: wrist_return_rad, wrist_return_accel, "
            "wrist_return_delay_s; foldopt.foldsearch.family)",
            choices=FAMILY_NAMES,
        ),
        "robust_cap": Key(
            "float",
            None,
            "fold search: robust stage: each run's score counts at most this (>= 1) in a "
            "candidate's mean score, so that the mean ranks by the runs caught rather than by "
            "the farthest miss; default uncapped",
            _at_least_one,
            attr="robust_cap",
        ),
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
            "fold search: start motion {slider_end_m = ..., ...}, all parameters of the "
            "family (its first candidate; a pull-swing-return search may start from the "
            "eight of pull-swing: no return); default the paper's motion in outline",
        ),
    },
    "perturb": _perturb_keys(),
    "physics": _physics_keys(),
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


def _value(spec: Key, value: Any, where: str) -> Any:
    """One given value checked against its key (``where`` names the file, section and key)."""
    ok, v = _kind_ok(spec.kind, value)
    if not ok:
        raise ProblemError(f"{where}: must be {_KIND_TEXT[spec.kind]}, got {value!r}")
    if spec.choices is not None and v not in spec.choices:
        raise ProblemError(
            f"{where}: must be one of {', '.join(map(repr, spec.choices))}, got {v!r}"
        )
    if spec.check is not None and v != "free":
        msg = spec.check(v)
        if msg:
            raise ProblemError(f"{where}: {msg}, got {value!r}")
    return v


def _section(section: str, body: dict, where: str) -> dict[str, Any]:
    """One section's values, checked, with defaults filled in."""
    keys = SCHEMA[section]
    for key in body:
        if key not in keys:
            raise ProblemError(
                f"{where}: [{section}] {key}: unknown key (known: {', '.join(keys)})"
            )
    values: dict[str, Any] = {}
    for key, spec in keys.items():
        if key in body:
            values[key] = _value(spec, body[key], f"{where}: [{section}] {key}")
        elif spec.default is REQUIRED:
            raise ProblemError(f"{where}: [{section}] {key}: missing ({spec.doc})")
        else:
            values[key] = spec.default
    return values


def validate(data: dict, where: str) -> dict[str, dict[str, Any]]:
    """Check ``data`` (a parsed TOML document) against :data:`SCHEMA`; fill in defaults.

    Raises:
        ProblemError: naming ``where`` and the offending ``[section] key``.
    """
    for section, body in data.items():
        if section not in SCHEMA:
            raise ProblemError(f"{where}: unknown section [{section}] (known: {', '.join(SCHEMA)})")
        if not isinstance(body, dict):
            raise ProblemError(f"{where}: [{section}] must be a table")
    return {section: _section(section, data.get(section, {}), where) for section in SCHEMA}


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
