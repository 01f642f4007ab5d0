"""The robot: two hands on two sliders, 4 DOF, loaded from a URDF with Pinocchio.

Each hand ``k = 1, 2`` has a prismatic joint ``slider_k`` along x and a revolute joint
``wrist_k`` (bending-extension, about y), and a frame ``grasp_k`` where it holds the cloth.
Paper Eq. 1:

.. math::

    r_1(t) = f(\\theta_1(t)), \\qquad r_2(t) = f(\\theta_2(t)) + [0, L, 0]^T.

Pinocchio gives the numeric kinematics; a symbolic CasADi forward kinematics is built from the
Pinocchio model (joint placements and joint axes), so that the cloth model and the optimiser can
differentiate through it. ``tests/test_robot.py`` holds the two equal.

Joint order everywhere in foldopt: ``(slider_1, wrist_1, slider_2, wrist_2)`` in (m, rad, m, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import ProblemError, ReachError

JOINT_NAMES: tuple[str, ...] = ("slider_1", "wrist_1", "slider_2", "wrist_2")
GRASP_FRAMES: tuple[str, str] = ("grasp_1", "grasp_2")
BUILTIN_MODELS: tuple[str, ...] = ("dual_hand_slider",)

#: Default limits, per joint kind. The paper gives the slider speed (about 2 m/s) and the hand's
#: joint speed (180 deg / 0.1 s); positions and accelerations are foldopt's assumptions.
DEFAULT_LIMITS: dict[str, dict[str, Any]] = {
    "slider": {"position": (-0.4, 0.4), "velocity": 2.0, "acceleration": 50.0},
    "wrist": {
        "position": (-math.pi / 2, math.pi / 2),
        "velocity": math.pi / 0.1,
        "acceleration": 3000.0,
    },
}


@dataclass(frozen=True)
class Limits:
    """Joint limits, one entry per joint in :data:`JOINT_NAMES` order.

    Attributes:
        lower: Lowest position (m or rad), shape (4,).
        upper: Highest position (m or rad), shape (4,).
        velocity: Largest absolute speed (m/s or rad/s), shape (4,).
        acceleration: Largest absolute acceleration (m/s^2 or rad/s^2), shape (4,).
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @classmethod
    def from_kinds(cls, slider: dict, wrist: dict) -> Limits:
        """Limits with the same values for both hands, from per-kind dictionaries."""
        kinds = [slider, wrist, slider, wrist]
        return cls(
            lower=np.array([float(k["position"][0]) for k in kinds]),
            upper=np.array([float(k["position"][1]) for k in kinds]),
            velocity=np.array([float(k["velocity"]) for k in kinds]),
            acceleration=np.array([float(k["acceleration"]) for k in kinds]),
        )


def _rotation(axis: np.ndarray, angle) -> ca.SX:
    """Rotation matrix about a unit ``axis`` by ``angle`` (Rodrigues), symbolic."""
    x, y, z = (float(a) for a in axis)
    c, s = ca.cos(angle), ca.sin(angle)
    C = 1 - c
    return ca.vertcat(
        ca.horzcat(c + x * x * C, x * y * C - z * s, x * z * C + y * s),
        ca.horzcat(y * x * C + z * s, c + y * y * C, y * z * C - x * s),
        ca.horzcat(z * x * C - y * s, z * y * C + x * s, c + z * z * C),
    )


_AXES = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


def _joint_axis(joint) -> tuple[str, np.ndarray]:
    """Kind ('prismatic' or 'revolute') and unit axis of a 1-DOF Pinocchio joint model."""
    name = joint.shortname()
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return "prismatic", _AXES[name[-1]]
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return "revolute", _AXES[name[-1]]
    if name == "JointModelPrismaticUnaligned":
        return "prismatic", np.asarray(joint.extract().axis, dtype=float)
    if name == "JointModelRevoluteUnaligned":
        return "revolute", np.asarray(joint.extract().axis, dtype=float)
    raise ProblemError(f"robot model: joint type {name} is not supported (prismatic or revolute)")


@dataclass(frozen=True)
class Robot:
    """The 4-DOF robot: Pinocchio model, limits and kinematics (numeric and symbolic).

    Build it with :func:`load_robot`. Attributes:
        model: The Pinocchio model.
        limits: Joint limits in :data:`JOINT_NAMES` order.
        hand_spacing_m: L, the offset of hand 2's base along +y (m).
        source: Built-in model name or URDF path it was loaded from.
    """

    model: Any  # a pinocchio.Model
    limits: Limits
    hand_spacing_m: float
    source: str
    _q_index: tuple[int, ...] = field(repr=False, default=())

    # ----------------------------------------------------------------- numeric (Pinocchio)
    def _to_pin(self, q: np.ndarray) -> np.ndarray:
        qp = np.zeros(self.model.nq)
        qp[list(self._q_index)] = q
        return qp

    def grasp_points(self, q: np.ndarray) -> np.ndarray:
        """Grasp points ``[r_1, r_2]`` (m), shape (2, 3), at one configuration, by Pinocchio."""
        import pinocchio as pin

        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self._to_pin(np.asarray(q, float)))
        return np.array(
            [data.oMf[self.model.getFrameId(f)].translation.copy() for f in GRASP_FRAMES]
        )

    def grasp_jacobians(self, q: np.ndarray) -> np.ndarray:
        """World-aligned translation Jacobians of the grasp frames, (2, 3, 4), by Pinocchio."""
        import pinocchio as pin

        data = self.model.createData()
        qp = self._to_pin(np.asarray(q, float))
        pin.computeJointJacobians(self.model, data, qp)
        pin.framesForwardKinematics(self.model, data, qp)
        out = np.zeros((2, 3, 4))
        for k, f in enumerate(GRASP_FRAMES):
            J = pin.getFrameJacobian(
                self.model, data, self.model.getFrameId(f), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            out[k] = J[:3][:, list(self._q_index)]
        return out

    # ----------------------------------------------------------------- symbolic (CasADi)
    @cached_property
    def fk_function(self) -> ca.Function:
        """Symbolic forward kinematics ``q (4,) -> r (3, 2)`` (columns r_1, r_2), in CasADi.

        Built from the Pinocchio model: for joint i with parent p,
        ``oMi = oMp * jointPlacement_i * M_i(q_i)`` with ``M_i`` a rotation about, or a
        translation along, the joint axis; a frame's pose is ``oMi * framePlacement``.
        """
        model = self.model
        q = ca.SX.sym("q", 4)
        qpin: list[Any] = [None] * model.nq
        for k, idx in enumerate(self._q_index):
            qpin[idx] = q[k]
        rot = [ca.SX.eye(3)] * model.njoints
        pos = [ca.SX.zeros(3)] * model.njoints
        for i in range(1, model.njoints):
            joint = model.joints[i]
            if joint.nq != 1:
                raise ProblemError(f"robot model: joint {model.names[i]} is not 1-DOF")
            kind, axis = _joint_axis(joint)
            p = model.parents[i]
            placement = model.jointPlacements[i]
            R0 = rot[p] @ ca.DM(placement.rotation)
            p0 = pos[p] + rot[p] @ ca.DM(placement.translation)
            qi = qpin[joint.idx_q]
            if qi is None:
                qi = 0.0
            if kind == "revolute":
                rot[i], pos[i] = R0 @ _rotation(axis, qi), p0
            else:
                rot[i], pos[i] = R0, p0 + R0 @ ca.DM(axis) * qi
        cols = []
        for f in GRASP_FRAMES:
            frame = model.frames[model.getFrameId(f)]
            j = frame.parentJoint
            cols.append(pos[j] + rot[j] @ ca.DM(frame.placement.translation))
        return ca.Function("fk", [q], [ca.horzcat(*cols)], ["q"], ["r"])

    @cached_property
    def _fk_map_cache(self) -> dict:
        return {}

    def grasp_points_batch(self, Q: np.ndarray) -> np.ndarray:
        """Grasp points for many configurations: ``Q`` (K, 4) -> (K, 2, 3) (m), by CasADi."""
        Q = np.atleast_2d(np.asarray(Q, float))
        K = Q.shape[0]
        fmap = self._fk_map_cache.get(K)
        if fmap is None:
            fmap = self._fk_map_cache.setdefault(K, self.fk_function.map(K))
        R = np.asarray(fmap(Q.T))  # (3, 2K): [r1_0 r2_0 r1_1 r2_1 ...]
        return R.T.reshape(K, 2, 3)

    # ----------------------------------------------------------------- inverse kinematics
    @cached_property
    def _side_geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per hand: wrist-axis origin at slider 0 (3,), hand vector at wrist 0 (3,)."""
        origins, hands = [], []
        fk = self.fk_function
        r0 = np.asarray(fk(np.zeros(4)))
        for k in range(2):
            # the grasp point at wrist = pi/2 and -pi/2 gives the circle centre (wrist axis point)
            qa = np.zeros(4)
            qa[2 * k + 1] = math.pi / 2
            qb = qa.copy()
            qb[2 * k + 1] = -math.pi / 2
            ra, rb = np.asarray(fk(qa))[:, k], np.asarray(fk(qb))[:, k]
            centre = 0.5 * (ra + rb)
            origins.append(centre)
            hands.append(r0[:, k] - centre)
        return np.array(origins), np.array(hands), r0

    def check_side_view_structure(self) -> None:
        """Raise :class:`ProblemError` unless sliders move along x and wrists turn about y."""
        fk = self.fk_function
        r0 = np.asarray(fk(np.zeros(4)))
        for k in range(2):
            dq = np.zeros(4)
            dq[2 * k] = 0.1
            d = np.asarray(fk(dq))[:, k] - r0[:, k]
            if not np.allclose(d, [0.1, 0, 0], atol=1e-9):
                raise ProblemError(f"robot model: slider_{k + 1} must translate along +x")
            dq = np.zeros(4)
            dq[2 * k + 1] = 0.3
            centre = self._side_geometry[0][k]
            turned = np.asarray(fk(dq))[:, k] - centre
            h = r0[:, k] - centre
            c, s = math.cos(0.3), math.sin(0.3)  # rotation about +y by 0.3 rad
            expected = np.array([c * h[0] + s * h[2], h[1], -s * h[0] + c * h[2]])
            if not np.allclose(turned, expected, atol=1e-9):
                raise ProblemError(
                    f"robot model: wrist_{k + 1} must turn about +y (the side-view inverse "
                    "kinematics assumes it)"
                )

    def hand_length_m(self, hand: int = 1) -> float:
        """Distance (m) from hand ``hand``'s wrist axis to its grasp frame in the x-z plane."""
        _, hands, _ = self._side_geometry
        h = hands[hand - 1]
        return float(math.hypot(h[0], h[2]))

    def inverse_side_view(self, x: float, z: float, hand: int = 1) -> tuple[float, float]:
        """Slider position (m) and wrist angle (rad) that put hand ``hand``'s grasp at (x, z).

        With the wrist axis at ``(s + a_x, a_z)`` and the hand vector ``h`` at wrist 0 rotating
        about y, ``z - a_z = rho * sin(beta - theta)`` with ``rho = |h|``, ``beta = atan2(h_z,
        h_x)``; foldopt takes the branch with the hand pointing forwards (``|beta - theta| <=
        pi/2``), then ``s = x - a_x - rho * cos(beta - theta)``.

        Raises:
            ReachError: The point is out of the wrist's reach or beyond the joint limits.
        """
        origins, hands, _ = self._side_geometry
        a, h = origins[hand - 1], hands[hand - 1]
        rho = math.hypot(h[0], h[2])
        beta = math.atan2(h[2], h[0])
        ratio = (z - a[2]) / rho
        if not np.isfinite(ratio) or abs(ratio) > 1 + 1e-12:
            raise ReachError(
                f"grasp point (x={x:.4f}, z={z:.4f}) m is out of reach of hand {hand}: "
                f"|z - {a[2]:.3f}| exceeds the hand length {rho:.3f} m"
            )
        phi = math.asin(max(-1.0, min(1.0, ratio)))
        theta = beta - phi
        s = x - a[0] - rho * math.cos(phi)
        lo, hi = self.limits.lower, self.limits.upper
        js, jw = 2 * (hand - 1), 2 * (hand - 1) + 1
        tol = 1e-9
        if not (lo[js] - tol <= s <= hi[js] + tol and lo[jw] - tol <= theta <= hi[jw] + tol):
            raise ReachError(
                f"grasp point (x={x:.4f}, z={z:.4f}) m needs slider_{hand}={s:.4f} m, "
                f"wrist_{hand}={theta:.4f} rad, beyond the joint limits"
            )
        return float(np.clip(s, lo[js], hi[js])), float(np.clip(theta, lo[jw], hi[jw]))

    def with_limits(self, limits: Limits) -> Robot:
        """The same robot with other limits."""
        return replace(self, limits=limits)


def urdf_limits(pmodel, q_index: tuple[int, ...]) -> Limits:
    """Position and speed limits from a Pinocchio model's URDF ``<limit>`` tags (accelerations,
    which URDF does not carry, from :data:`DEFAULT_LIMITS`)."""
    idx = list(q_index)
    acc = Limits.from_kinds(DEFAULT_LIMITS["slider"], DEFAULT_LIMITS["wrist"]).acceleration
    return Limits(
        lower=np.asarray(pmodel.lowerPositionLimit)[idx].astype(float),
        upper=np.asarray(pmodel.upperPositionLimit)[idx].astype(float),
        velocity=np.asarray(pmodel.velocityLimit)[idx].astype(float),
        acceleration=acc,
    )


def _urdf_text(model: str) -> tuple[str, str]:
    if model in BUILTIN_MODELS:
        text = resources.files("foldopt").joinpath(f"data/{model}.urdf").read_text()
        return text, model
    path = Path(model)
    if not path.is_file():
        raise ProblemError(
            f"robot model {model!r} is neither a built-in model {BUILTIN_MODELS} nor a URDF file"
        )
    return path.read_text(), str(path)


def load_robot(
    model: str = "dual_hand_slider", hand_spacing_m: float = 0.38, limits: Limits | None = None
) -> Robot:
    """Load the robot from a built-in name or a URDF path.

    Args:
        model: ``"dual_hand_slider"`` or a path to a URDF with joints ``slider_1, wrist_1,
            slider_2, wrist_2`` and frames ``grasp_1, grasp_2``. The built-in model's hand 2 base
            is placed at ``[0, hand_spacing_m, 0]``; a user URDF keeps its own spacing.
        hand_spacing_m: L (m), used by the built-in model.
        limits: Joint limits; default :data:`DEFAULT_LIMITS`.

    Raises:
        ProblemError: The model cannot be found, parsed, or lacks the required names.
    """
    import pinocchio as pin

    text, source = _urdf_text(model)
    text = text.replace("HAND_SPACING", repr(float(hand_spacing_m)))
    try:
        pmodel = pin.buildModelFromXML(text)
    except Exception as exc:  # pinocchio raises plain exceptions on bad XML
        raise ProblemError(f"robot model {source}: cannot parse URDF ({exc})") from None
    names = list(pmodel.names)
    missing = [n for n in JOINT_NAMES if n not in names]
    missing += [f for f in GRASP_FRAMES if not pmodel.existFrame(f)]
    if missing:
        raise ProblemError(f"robot model {source}: missing joints or frames {missing}")
    q_index = tuple(pmodel.joints[pmodel.getJointId(n)].idx_q for n in JOINT_NAMES)
    if limits is None:
        limits = urdf_limits(pmodel, q_index)
    robot = Robot(
        model=pmodel,
        limits=limits,
        hand_spacing_m=float(hand_spacing_m),
        source=source,
        _q_index=q_index,
    )
    if model not in BUILTIN_MODELS:
        # a user URDF carries its own spacing: read it off the model
        r = robot.grasp_points(np.zeros(4))
        robot = replace(robot, hand_spacing_m=float(r[1, 1] - r[0, 1]))
    robot.check_side_view_structure()
    return robot
