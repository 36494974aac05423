"""The robot as a value: stage-4 geometry, limits, base pose and tool."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kinematics as kin
from .constants import (
    DEFAULT_ACC_LIMIT,
    DEFAULT_BODY_RADIUS_MM,
    DEFAULT_JERK_LIMIT,
    DEFAULT_JOINT_LIMITS_RAD,
    DEFAULT_LENGTHS_MM,
    DEFAULT_VEL_LIMIT,
)
from .exceptions import InputError, ShapeError
from .geometry import frame_from_axis, invert_pose

__all__ = ["Robot", "tool_frame"]

ArrayLike = np.typing.ArrayLike


def _frozen(a: ArrayLike, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.shape != shape:
        raise ShapeError(f"expected shape {shape}, got {arr.shape}", where=name)
    if not np.all(np.isfinite(arr)):
        raise InputError("must be finite", where=name)
    arr.setflags(write=False)
    return arr


def tool_frame(
    offset_mm: ArrayLike = (0.0, 0.0, 0.0), axis: ArrayLike = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """Tool frame in the end-effector frame: origin at the tool tip, z along the tool axis.

    Args:
        offset_mm: ``(3,)`` tool tip in the end-effector frame, mm.
        axis: ``(3,)`` tool axis in the end-effector frame (normalised here).

    Returns:
        ``(4, 4)``. The x axis is the end-effector x projected off the tool axis (y if x is
        parallel to it), so the frame is deterministic.
    """
    p = _frozen(offset_mm, (3,), "tool.offset_mm")
    a = _frozen(axis, (3,), "tool.axis")
    if np.linalg.norm(a) < 1e-12:
        raise InputError("tool axis must be a non-zero vector", where="tool.axis")
    return frame_from_axis(a, p)


@dataclass(frozen=True, eq=False)
class Robot:
    """Stage 4 of the HRSA with its base pose and tool. All arrays are read-only.

    Attributes:
        lengths: ``(3,)`` section arc lengths, mm.
        joint_limits: ``(6, 2)`` (lo, hi) per joint in the paper's order, rad.
        base: ``(4, 4)`` stage-4 base (frame 18) in part coordinates, mm. Stages 1-3 are
            rigidised, as in the paper, so this is fixed for a job.
        tool: ``(4, 4)`` tool frame in the end-effector frame (see :func:`tool_frame`).
        body_radius: ``(3,)`` radius of each section's body, mm.
        vel_limit, acc_limit, jerk_limit: ``(6,)`` limits on the bending-vector components
            ``(u1, v1, u2, v2, u3, v3)``: rad/s, rad/s^2, rad/s^3. Tendon travel is linear in
            them, and, unlike ``qd`` rates, they stay finite through a straight section.
        bend_gain: ``(3,)`` per section, actual ``qb = gain * qb_cmd`` (1: ideal), > 0.
        direction_offset: ``(3,)`` per section, actual ``qd = qd_cmd + offset``, rad (0: ideal).

    Calibration: the kinematic methods (:meth:`tool_pose`, :meth:`end_effector`, ...) take the
    *actual* joints, so IK and planning solve the ideal model for them; a program carries the
    *commanded* joints, :meth:`commanded_joints` of the actual ones (and
    :meth:`commanded_tool_pose` is the FK of a commanded vector). In bending vectors the map is
    linear per section, ``w_actual = gain R(offset) w_cmd`` (:meth:`calibration_matrix`).
    """

    lengths: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_LENGTHS_MM))
    joint_limits: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_JOINT_LIMITS_RAD))
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    tool: np.ndarray = field(default_factory=lambda: np.eye(4))
    body_radius: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_BODY_RADIUS_MM))
    vel_limit: np.ndarray = field(default_factory=lambda: np.full(6, DEFAULT_VEL_LIMIT))
    acc_limit: np.ndarray = field(default_factory=lambda: np.full(6, DEFAULT_ACC_LIMIT))
    jerk_limit: np.ndarray = field(default_factory=lambda: np.full(6, DEFAULT_JERK_LIMIT))
    bend_gain: np.ndarray = field(default_factory=lambda: np.ones(3))
    direction_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "lengths", _frozen(kin.check_lengths(self.lengths), (3,), "lengths"))
        lim = _frozen(self.joint_limits, (6, 2), "joint_limits")
        if np.any(lim[:, 0] > lim[:, 1]):
            raise InputError(
                "each joint's lower limit must not exceed its upper", where="joint_limits"
            )
        if np.any(np.abs(lim) > np.pi / 2 + 1e-12):
            raise InputError(
                "limits must lie within the model's [-90, 90] deg", where="joint_limits"
            )
        set_(self, "joint_limits", lim)
        for name in ("base", "tool"):
            T = _frozen(getattr(self, name), (4, 4), name)
            R = T[:3, :3]
            if not (np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0):
                raise InputError("rotation part is not a proper rotation", where=name)
            if not np.allclose(T[3], [0, 0, 0, 1]):
                raise InputError("last row must be (0, 0, 0, 1)", where=name)
            set_(self, name, T)
        rad = _frozen(self.body_radius, (3,), "body_radius")
        if np.any(rad < 0):
            raise InputError("body radius must be >= 0 mm", where="body_radius")
        set_(self, "body_radius", rad)
        for name in ("vel_limit", "acc_limit", "jerk_limit"):
            arr = _frozen(np.broadcast_to(np.asarray(getattr(self, name), float), (6,)), (6,), name)
            if np.any(arr <= 0):
                raise InputError("must be > 0", where=name)
            set_(self, name, arr)
        gain = _frozen(self.bend_gain, (3,), "bend_gain")
        if np.any(gain <= 0):
            raise InputError("bend gains must be > 0", where="bend_gain")
        set_(self, "bend_gain", gain)
        set_(self, "direction_offset", _frozen(self.direction_offset, (3,), "direction_offset"))

    # -- kinematics on top of :func:`hrsa_cam.kinematics.forward`

    def end_effector(self, q: ArrayLike) -> np.ndarray:
        """End-effector (section-3 tip) in part coordinates: ``(..., 6) -> (..., 4, 4)``."""
        return self.base @ kin.forward(q, self.lengths)

    def tool_pose(self, q: ArrayLike) -> np.ndarray:
        """Tool frame in part coordinates: ``(..., 6) -> (..., 4, 4)``, mm."""
        return self.base @ kin.forward(q, self.lengths) @ self.tool

    def to_stage_frame(self, poses: np.ndarray) -> np.ndarray:
        """Part-coordinate poses ``(..., 4, 4)`` -> the same poses in the stage-4 base frame."""
        return invert_pose(self.base) @ poses

    def ee_targets(self, tool_poses: np.ndarray) -> np.ndarray:
        """Tool poses in part coordinates -> end-effector targets in the stage-4 base frame."""
        return invert_pose(self.base) @ tool_poses @ invert_pose(self.tool)

    def within_limits(self, q: ArrayLike, tol: float = 0.0) -> np.ndarray:
        """``(..., 6) -> (...)`` bool: every joint within its limits (plus ``tol`` rad)."""
        q = kin.check_joints(q)
        lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
        return np.all((q >= lo - tol) & (q <= hi + tol), axis=-1)

    # -- calibration: commanded <-> actual joints

    @property
    def is_calibrated(self) -> bool:
        """True unless the calibration is the identity (gains 1, offsets 0)."""
        return bool(np.any(self.bend_gain != 1.0) or np.any(self.direction_offset != 0.0))

    def calibration_matrix(self) -> np.ndarray:
        """``(6, 6)`` block-diagonal ``M`` with ``w_actual = M @ w_cmd``: per section
        ``gain * R(offset)``, ``R`` the 2-D rotation."""
        M = np.zeros((6, 6))
        c, s = np.cos(self.direction_offset), np.sin(self.direction_offset)
        for k in range(3):
            g = self.bend_gain[k]
            M[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = g * np.array([[c[k], -s[k]], [s[k], c[k]]])
        return M

    def actual_bending(self, w_cmd: ArrayLike) -> np.ndarray:
        """Commanded bending vectors ``(..., 6)`` -> the arm's actual ones, rad."""
        return kin.check_joints(w_cmd, "w") @ self.calibration_matrix().T

    def commanded_bending(self, w_actual: ArrayLike) -> np.ndarray:
        """Actual bending vectors ``(..., 6)`` -> the commands that produce them, rad."""
        return kin.check_joints(w_actual, "w") @ np.linalg.inv(self.calibration_matrix()).T

    def actual_joints(self, q_cmd: ArrayLike) -> np.ndarray:
        """Commanded joints ``(..., 6)`` -> actual: ``qd + offset``, ``gain * qb``, rad (a copy;
        with the identity calibration, equal bit for bit, zeros' signs too)."""
        q = kin.check_joints(q_cmd).copy()
        if not self.is_calibrated:
            return q
        q[..., 0::2] += self.direction_offset
        q[..., 1::2] *= self.bend_gain
        return q

    def actual_joints_in_range(self, q_cmd: ArrayLike) -> np.ndarray:
        """:meth:`actual_joints` folded into the model's range (``qd + offset`` past
        ``+-pi/2`` is the same arc as ``qd + offset -+ pi`` with ``-qb``), rad: what the IK can
        hold. Identity calibration: ``q_cmd`` itself, bit for bit."""
        q = self.actual_joints(q_cmd)
        if not self.is_calibrated:
            return q
        return kin.from_bending_vector(kin.to_bending_vector(q), reference=q)

    def commanded_joints(self, q_actual: ArrayLike) -> np.ndarray:
        """Actual joints ``(..., 6)`` -> the commanded joints, rad: the exact inverse of
        :meth:`actual_joints` (``qd - offset``, ``qb / gain``)."""
        q = kin.check_joints(q_actual).copy()
        q[..., 0::2] -= self.direction_offset
        q[..., 1::2] /= self.bend_gain
        return q

    def commanded_tool_pose(self, q_cmd: ArrayLike) -> np.ndarray:
        """Tool frame in part coordinates of *commanded* joints ``(..., 6) -> (..., 4, 4)``."""
        return self.tool_pose(self.actual_joints(q_cmd))

    # -- the calibrated model of commanded motion: what programs, the time law, verify and
    # the previews use. With the identity calibration each equals the ideal-model call
    # (:mod:`hrsa_cam.kinematics`) bit for bit, so uncalibrated outputs do not change.

    @property
    def actual_joint_limits(self) -> np.ndarray:
        """``(6, 2)`` box of *actual* joints, rad, for the IK to solve in. The limits are the
        drives', on the commanded joints: ``qb`` limits scale by the gain (clipped to the
        model's ``[-pi/2, pi/2]``); a ``qd`` range that is the whole ``[-pi/2, pi/2]`` (with
        signed ``qb``, every direction) stays whole, a narrower one shifts by the offset
        (clipped), so its commands stay in range. The box is exact but near ``qd = +-pi/2``
        with unequal ``qb`` limits; :meth:`commanded_within_limits` is the exact test."""
        if not self.is_calibrated:
            return self.joint_limits
        lim = self.joint_limits.copy()
        whole = (lim[0::2, 0] <= -np.pi / 2 + 1e-12) & (lim[0::2, 1] >= np.pi / 2 - 1e-12)
        lim[0::2] += np.where(whole, 0.0, self.direction_offset)[:, None]
        lim[1::2] *= self.bend_gain[:, None]
        return np.clip(lim, -np.pi / 2, np.pi / 2)

    def commanded_within_limits(self, q_actual: ArrayLike, tol: float = 0.0) -> np.ndarray:
        """``(..., 6)`` *actual* joints -> ``(...)`` bool: their command is within the joint
        limits (plus ``tol`` rad), as the program's bending vector is: some joints of the
        commanded arc, ``(qd, qb)`` or ``(qd -+ pi, -qb)``, lie within them (a straight
        section has any ``qd``). Identity calibration: :meth:`within_limits`."""
        if not self.is_calibrated:
            return self.within_limits(q_actual, tol)
        q = kin.from_bending_vector(self.commanded_bending(kin.to_bending_vector(q_actual)))
        flipped = q.copy()
        flipped[..., 0::2] -= np.copysign(np.pi, q[..., 0::2])
        flipped[..., 1::2] *= -1.0
        lo, hi = self.joint_limits[:, 0] - tol, self.joint_limits[:, 1] + tol
        straight = q[..., 1::2] == 0.0
        ok = []
        for x in (q, flipped):
            inside = (x >= lo) & (x <= hi)
            ok.append((inside[..., 0::2] | straight) & inside[..., 1::2])
        return np.all(ok[0] | ok[1], axis=-1)

    def commanded_forward_bending(self, w_cmd: ArrayLike) -> np.ndarray:
        """End-effector pose in the stage-4 base frame of *commanded* bending vectors:
        ``(..., 6) -> (..., 4, 4)``, mm (:func:`hrsa_cam.kinematics.forward_bending` of the
        actual ones)."""
        if not self.is_calibrated:
            return kin.forward_bending(w_cmd, self.lengths)
        return kin.forward_bending(self.actual_bending(w_cmd), self.lengths)

    def commanded_bending_jacobian(self, w_cmd: ArrayLike) -> np.ndarray:
        """Jacobian of :meth:`commanded_forward_bending` w.r.t. the commanded bending vector:
        ``(..., 6) -> (..., 6, 6)``, ``J(M w) M`` (rows as in
        :func:`hrsa_cam.kinematics.bending_jacobian`)."""
        if not self.is_calibrated:
            return kin.bending_jacobian(w_cmd, self.lengths)
        M = self.calibration_matrix()
        return kin.bending_jacobian(self.actual_bending(w_cmd), self.lengths) @ M
