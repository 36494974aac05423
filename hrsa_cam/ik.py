"""Inverse kinematics of stage 4: exact, batched, robust solvers (and a door to the paper's).

Every solver here works in the bending vector ``w = (u1, v1, u2, v2, u3, v3)`` (see
:mod:`hrsa_cam.kinematics`), where the section transform is smooth through a straight section
and the ``|qb| <= pi/2`` limit is a disc. The numerical core is a batched Levenberg-Marquardt
iteration with per-target damping (which carries it through the rank-4 all-straight pose),
steps projected back into the joint limits (sliding along a limit circle rather than stopping
at it), and iteration only on the not-yet-converged targets. Narrower joint limits make the
feasible set of a section two sectors; the misses there are tried again in joint coordinates.

Starts, deterministic and in this order, each only for the targets the earlier ones missed:
the user's ``seed``; the nearest of a fixed table of sampled configurations (a KD-tree on
the tool frame; for one free section, the exact closed form of NOTES.md goes first); the
sections bent equally in the plane of the target's axis or of its position; further table
neighbours; then pseudo-random restarts from ``np.random.default_rng(RESTART_RNG_SEED)``.
A target takes the first start that converged, so its answer does not depend on the batch.
Redundant tasks end with null-space steps toward ``seed`` (:func:`_settle`).

The returned errors are never the solver's residual: they come from an independent
:func:`hrsa_cam.kinematics.forward` of the returned joints, and ``success`` is decided from them.

Tasks (what must match; ``F = forward(q) @ tool`` is the tool frame, ``T`` the target):

- ``"pose"``: the whole frame. ``angle_error`` is the rotation angle of ``T_R^T F_R``.
- ``"axis"``: tool-tip position and tool axis (z), roll free. ``angle_error``: angle of the axes.
- ``"position"``: tool-tip position only. ``angle_error`` is, for information, the angle between
  the tool axis and the target's z; success is judged on position only.
- ``"aim"``: the tool axis line must pass through the target's position, in front of the tip
  (inspection). ``position_error``: distance of the point from the axis line; ``angle_error``:
  angle between the axis and the direction from the tip to the point; ``standoff``: the signed
  distance from the tip to the point along the axis, mm.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from . import kinematics as kin
from .constants import (
    DEFAULT_ANGLE_TOL_RAD,
    DEFAULT_JOINT_LIMITS_RAD,
    DEFAULT_LENGTHS_MM,
    DEFAULT_POSITION_TOL_MM,
)
from .exceptions import InputError, NonFiniteError, NotRigidError, ShapeError

ArrayLike = np.typing.ArrayLike
Task = Literal["pose", "axis", "position", "aim"]
Method = Literal["exact", "paper"]

__all__ = [
    "IKResult",
    "IKStatus",
    "check_targets",
    "solve",
    "solve_path",
]

#: Orthonormality tolerance for target rotations (``|R^T R - I|`` entries), dimensionless.
RIGID_TOL: float = 1e-6
#: Fixed seed of the deterministic restart table.
RESTART_RNG_SEED: int = 20240603
#: Internal stopping point as a fraction of the user tolerance: the iteration runs on until
#: the errors are this far inside the tolerance, so that the independent FK check has margin.
_INNER_FRACTION = 1e-3
#: Levenberg-Marquardt damping: initial value (relative to the mean diagonal of the normal
#: matrix), the factor it falls by after an accepted step, and the value that declares a
#: target stationary (no step of any length lowers its error).
_LAMBDA0 = 1e-3
_LAMBDA_DOWN = 10.0
_LAMBDA_MAX = 1e7
#: Undamped Newton steps tried from a near miss (see :func:`_newton_rescue`).
_RESCUE_STEPS = 8
#: Null-space steps toward the seed for redundant tasks (see :func:`_settle`).
_SETTLE_STEPS = 4
#: Deviation from the neighbours' midpoint below which a path point is never re-solved, rad.
_GLITCH_RAD = 1e-5
#: Largest replicated batch (targets x starts) run at once by :func:`_multistart`.
_GROUP_ROWS = 60000
#: Iterations given to each deterministic start before moving on to the next.
_FIRST_ITER = 16


class IKStatus(IntEnum):
    """Outcome per target.

    - ``OK``: the independent FK check is within both tolerances (for ``"position"``: position).
    - ``NOT_CONVERGED``: the iteration budget ran out with the error still decreasing.
    - ``OFF_REACHABLE_SET``: every start ended at a stationary best fit (or a joint limit) with
      an error above tolerance: the target is, as far as the search can tell, not reachable.
    - ``APPROXIMATE``: a paper method that only approximates ran; its error is above tolerance.
    """

    OK = 0
    NOT_CONVERGED = 1
    OFF_REACHABLE_SET = 2
    APPROXIMATE = 3


@dataclass(frozen=True)
class IKResult:
    """Result of :func:`solve` or :func:`solve_path`; arrays have the targets' batch shape.

    Attributes:
        q: ``(..., 6)`` joints, rad, within the joint limits; held joints as given.
        w: ``(..., 6)`` the same configuration as bending vectors, rad (what the time law uses).
        position_error: ``(...)`` mm, from an independent FK of ``q`` (see the module doc).
        angle_error: ``(...)`` rad, likewise.
        success: ``(...)`` bool, the errors within tolerance.
        status: ``(...)`` int8 :class:`IKStatus` codes.
        iterations: ``(...)`` int32, solver iterations spent, over all starts.
        standoff: ``(...)`` mm for ``task="aim"``, NaN otherwise.
        task, dof, method: what was solved.
    """

    q: np.ndarray
    w: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    success: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    standoff: np.ndarray
    task: str
    dof: int
    method: str

    @property
    def success_rate(self) -> float:
        """Fraction of targets solved (1.0 for an empty batch)."""
        return float(np.mean(self.success)) if self.success.size else 1.0


# --------------------------------------------------------------------------- validation


def check_targets(targets: ArrayLike, name: str = "targets") -> np.ndarray:
    """Validate ``(..., 4, 4)`` rigid transforms (finite, orthonormal, det +1, last row 0001).

    Raises:
        ShapeError, NonFiniteError, NotRigidError (all :class:`InputError`), naming the first
        offending index.
    """
    try:
        T = np.asarray(targets, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"expected (..., 4, 4) numbers, got {type(targets).__name__}", where=name
        ) from exc
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ShapeError(f"expected shape (..., 4, 4), got {T.shape}", where=name)
    bad = ~np.all(np.isfinite(T), axis=(-1, -2))
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise NonFiniteError(f"pose {idx} holds NaN or inf", where=name)
    R = T[..., :3, :3]
    dev = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)), axis=(-1, -2))
    row = np.max(np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])), axis=-1)
    det = np.linalg.det(R)
    bad = (dev > RIGID_TOL) | (row > RIGID_TOL) | (det < 0)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise NotRigidError(
            f"pose {idx} is not a rigid transform (|R^T R - I| = {dev[idx]:.3g}, "
            f"det R = {det[idx]:.6g}, last row deviation {row[idx]:.3g}; tolerance {RIGID_TOL:g})",
            where=name,
            index=idx,
        )
    return T


def _check_limits(joint_limits: ArrayLike | None) -> np.ndarray:
    if joint_limits is None:
        return np.array(DEFAULT_JOINT_LIMITS_RAD, dtype=float)
    try:
        lim = np.asarray(joint_limits, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError("expected (6, 2) numbers in rad", where="joint_limits") from exc
    if lim.shape != (6, 2):
        raise ShapeError(f"expected shape (6, 2), got {lim.shape}", where="joint_limits")
    if not np.all(np.isfinite(lim)):
        raise NonFiniteError("must be finite", where="joint_limits")
    if np.any(lim[:, 0] > lim[:, 1]):
        raise InputError("each lower limit must not exceed its upper", where="joint_limits")
    if np.any(np.abs(lim) > np.pi / 2 + 1e-12):
        raise InputError("limits must lie within the model's [-pi/2, pi/2]", where="joint_limits")
    return lim


def _check_tool(tool: ArrayLike | None) -> np.ndarray:
    if tool is None:
        return np.eye(4)
    T = check_targets(tool, "tool")
    if T.shape != (4, 4):
        raise ShapeError(f"expected shape (4, 4), got {T.shape}", where="tool")
    return T


def _check_dof(dof: int) -> int:
    if isinstance(dof, bool) or dof not in (2, 4, 6):
        raise InputError(f"expected 2, 4 or 6, got {dof!r}", where="dof")
    return int(dof)


def _check_hold(hold: ArrayLike | None, limits: np.ndarray, dof: int) -> np.ndarray:
    if hold is None:
        h = np.zeros(6)
    else:
        try:
            h = np.array(hold, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError("expected 6 joint values in rad", where="hold") from exc
        if h.shape != (6,):
            raise ShapeError(f"expected shape (6,), got {h.shape}", where="hold")
        if not np.all(np.isfinite(h)):
            raise NonFiniteError("must be finite", where="hold")
    held = slice(0, 6 - dof)
    hh, lo, hi = h[held], limits[held, 0], limits[held, 1]
    if np.any((hh < lo) | (hh > hi)):
        raise InputError(f"held joints {hh.tolist()} lie outside the joint limits", where="hold")
    return h


def _check_weights(weights: Sequence[float] | None, lengths: np.ndarray) -> tuple[float, float]:
    if weights is None:
        # One radian of orientation counts like one mean section length of position.
        return 1.0, float(np.mean(lengths))
    try:
        wp, wa = (float(x) for x in weights)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"expected (w_position, w_angle), got {weights!r}", where="weights"
        ) from exc
    if not (np.isfinite(wp) and np.isfinite(wa) and wp > 0 and wa > 0):
        raise InputError(f"weights must be finite and > 0, got {weights!r}", where="weights")
    return wp, wa


# --------------------------------------------------------------------------- small geometry


def _vee(S: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3): the axial vector of ``S - S^T``, halved."""
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotations ``(..., 3, 3)``, robust up to and at pi."""
    s_vec = _vee(R)
    s = np.linalg.norm(s_vec, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(s, c)
    out = s_vec / np.sinc(theta / np.pi)[..., None]
    near_pi = c < -0.9
    if np.any(near_pi):
        # sin(theta) is small and loses the axis: take it from the symmetric part instead.
        from scipy.spatial.transform import Rotation

        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


def _angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors ``(..., 3)``, accurate for small and large angles."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle of ``Ra^T Rb``, rad, accurate near 0."""
    D = np.swapaxes(Ra, -1, -2) @ Rb
    s = np.linalg.norm(_vee(D), axis=-1)
    c = 0.5 * (np.trace(D, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


# --------------------------------------------------------------------------- errors (honest)


def _task_errors(
    F: np.ndarray, T: np.ndarray, task: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True errors of achieved tool frames ``F`` against targets ``T``: (pos mm, angle rad,
    standoff mm)."""
    p, z = F[..., :3, 3], F[..., :3, 2]
    pt = T[..., :3, 3]
    d = pt - p
    standoff = np.full(p.shape[:-1], np.nan)
    if task == "pose":
        return np.linalg.norm(d, axis=-1), _rotation_angle(T[..., :3, :3], F[..., :3, :3]), standoff
    if task in ("axis", "position"):
        return np.linalg.norm(d, axis=-1), _angle_between(z, T[..., :3, 2]), standoff
    # aim
    standoff = np.sum(d * z, axis=-1)
    perp = np.linalg.norm(d - standoff[..., None] * z, axis=-1)
    ang = np.where(np.all(d == 0.0, axis=-1), 0.0, _angle_between(z, d))
    return perp, ang, standoff


def _judge(pos: np.ndarray, ang: np.ndarray, task: str, ptol: float, atol: float) -> np.ndarray:
    if task == "position":
        return pos <= ptol
    return (pos <= ptol) & (ang <= atol)


# --------------------------------------------------------------------------- the problem


@dataclass(frozen=True)
class _Problem:
    """A flat batch of targets and everything the iteration needs."""

    targets: np.ndarray  # (N, 4, 4) tool-frame targets
    task: str
    lengths: np.ndarray
    tool: np.ndarray  # (4, 4)
    limits: np.ndarray  # (6, 2)
    free: np.ndarray  # indices of the free components (of w or q)
    w_held: np.ndarray  # (6,) bending vector of the held configuration
    q_held: np.ndarray  # (6,) joints of the held configuration
    coords: str  # "w": iterate in bending vectors (limit discs); "q": in joints (limit box)
    weights: tuple[float, float]
    position_tol: float
    angle_tol: float
    inner_pos: float
    inner_ang: float

    @property
    def n(self) -> int:
        return len(self.free)

    @property
    def m(self) -> int:
        return {"pose": 6, "axis": 5, "position": 3, "aim": 2}[self.task]

    def full(self, xf: np.ndarray) -> np.ndarray:
        """Free coordinates ``(k, n)`` -> all six, in the iteration's coordinates."""
        if self.n == 6:
            return xf
        held = self.w_held if self.coords == "w" else self.q_held
        x = np.broadcast_to(held, (*xf.shape[:-1], 6)).copy()
        x[..., self.free] = xf
        return x

    def from_w(self, wf: np.ndarray) -> np.ndarray:
        """Starts (free bending vectors) -> the iteration's coordinates, within the limits."""
        if self.coords == "w":
            return _project(wf, self.limits, self.free)
        w = np.broadcast_to(self.w_held, (len(wf), 6)).copy()
        w[:, self.free] = wf
        return _to_joints(w, self.limits, None)[:, self.free]

    def frame(self, xf: np.ndarray) -> np.ndarray:
        if self.coords == "w":
            F = kin.forward_bending(self.full(xf), self.lengths)
        else:
            F = kin.forward(self.full(xf), self.lengths)
        return F if self.identity_tool else F @ self.tool

    def project(self, xf: np.ndarray) -> np.ndarray:
        if self.coords == "w":
            return _project(xf, self.limits, self.free)
        return np.clip(xf, self.limits[self.free, 0], self.limits[self.free, 1])

    @functools.cached_property
    def beyond_reach(self) -> np.ndarray:
        """``(N,)`` targets whose tool tip lies farther from the base than any configuration
        can put it (a chord is no longer than its arc): provably unreachable."""
        if self.task == "aim":
            return np.zeros(len(self.targets), bool)
        reach = float(np.sum(self.lengths)) + float(np.linalg.norm(self.tool[:3, 3]))
        return np.linalg.norm(self.targets[:, :3, 3], axis=-1) > reach * (1 + 1e-9)

    @functools.cached_property
    def identity_tool(self) -> bool:
        return bool(np.all(self.tool == np.eye(4)))

    def residual(self, F: np.ndarray, idx: np.ndarray):
        """Weighted residual ``r (k, m)`` and unweighted (pos, angle) errors for stopping."""
        T = self.targets[idx]
        wp, wa = self.weights
        p, z = F[:, :3, 3], F[:, :3, 2]
        d = T[:, :3, 3] - p
        if self.task == "pose":
            er = _rotvec(T[:, :3, :3] @ np.swapaxes(F[:, :3, :3], -1, -2))
            r = np.concatenate([wp * d, wa * er], axis=-1)
            return r, np.linalg.norm(d, axis=-1), np.linalg.norm(er, axis=-1)
        if self.task == "axis":
            zt = T[:, :3, 2]
            cr = np.cross(z, zt)
            sn = np.linalg.norm(cr, axis=-1)
            ang = np.arctan2(sn, np.sum(z * zt, axis=-1))
            # Rotation vector taking z to zt; antiparallel axes: any perpendicular axis will do.
            axis = np.where(sn[:, None] > 0, cr / np.where(sn > 0, sn, 1.0)[:, None], F[:, :3, 0])
            er = ang[:, None] * axis
            ex = np.sum(F[:, :3, 0] * er, axis=-1)
            ey = np.sum(F[:, :3, 1] * er, axis=-1)
            r = np.concatenate([wp * d, wa * ex[:, None], wa * ey[:, None]], axis=-1)
            return r, np.linalg.norm(d, axis=-1), ang
        if self.task == "position":
            return wp * d, np.linalg.norm(d, axis=-1), np.zeros(len(idx))
        # Aim: the rotation vector that takes the tool axis to the direction of the point.
        # Its size is pi for a point straight behind the tip, so that is no solution.
        dist = np.linalg.norm(d, axis=-1)
        cr = np.cross(z, d)
        sn = np.linalg.norm(cr, axis=-1)
        ang = np.arctan2(sn, np.sum(z * d, axis=-1))
        axis = np.where(sn[:, None] > 0, cr / np.where(sn > 0, sn, 1.0)[:, None], F[:, :3, 0])
        er = ang[:, None] * axis
        ex = np.sum(F[:, :3, 0] * er, axis=-1)
        ey = np.sum(F[:, :3, 1] * er, axis=-1)
        r = wa * np.stack([ex, ey], axis=-1)
        return r, dist * np.sin(np.minimum(ang, np.pi / 2)) + (ang > np.pi / 2) * dist, ang

    def jacobian(self, wf: np.ndarray, F: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Weighted task Jacobian ``(k, m, n)`` of the residual's model (``r - J dw``)."""
        if self.coords == "w":
            J = kin.bending_jacobian(self.full(wf), self.lengths)
        else:
            J = kin.jacobian(self.full(wf), self.lengths, method="exact")
        if self.n < 6:
            J = J[:, :, self.free]
        Jv, Jw = J[:, :3], J[:, 3:]
        wp, wa = self.weights
        if np.any(self.tool[:3, 3] != 0):
            lever = F[:, :3, 3] - _ee_origin(F, self.tool)  # tool tip relative to the EE origin
            # v_tool = v_ee + omega x lever = v_ee - lever x omega
            Jv = Jv - np.cross(lever[:, :, None], Jw, axisa=1, axisb=1, axisc=1)
        R = F[:, :3, :3]
        # Pose and axis: the rotation rows are the residual's derivative at the solution
        # (the turn omega itself). That is a better model far from it than the exact derivative
        # (with the inverse SO(3) Jacobian factor): on 10,000 cold 6-DoF targets it took 7%
        # (pose) and 28% (axis) fewer iterations.
        if self.task == "pose":
            return np.concatenate([wp * Jv, wa * Jw], axis=1)
        if self.task == "position":
            return wp * Jv
        if self.task == "axis":
            x, y = R[:, :, 0], R[:, :, 1]
            jx = np.einsum("ki,kin->kn", x, Jw)[:, None]
            jy = np.einsum("ki,kin->kn", y, Jw)[:, None]
            return np.concatenate([wp * Jv, wa * jx, wa * jy], axis=1)
        # Aim needs the exact derivative: the first-order one, valid near the solution only,
        # gives no descent from a start that looks away from the point (17% of cold starts).
        # Aim: r = f(theta) (-a_y, a_x) with a = R^T d/|d| the point's direction in the tool
        # frame, theta its angle from z and f = theta / sin(theta) (the rotation vector that
        # turns z onto it, in tool x-y). Its derivative: da = R^T ([d^] omega - P v / |d|)
        # with P = I - d^ d^T; see :func:`_direction_rows` for the rest.
        d = self.targets[idx, :3, 3] - F[:, :3, 3]
        dist = np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
        dh = d / dist[:, None]
        cross = np.cross(dh[:, :, None], Jw, axisa=1, axisb=1, axisc=1)
        proj = Jv - dh[:, :, None] * np.einsum("ki,kin->kn", dh, Jv)[:, None, :]
        A = np.swapaxes(R, -1, -2) @ (cross - proj / dist[:, None, None])
        return wa * _direction_rows(R, dh, A)

    def converged(self, pos: np.ndarray, ang: np.ndarray) -> np.ndarray:
        if self.task == "position":
            return pos <= self.inner_pos
        return (pos <= self.inner_pos) & (ang <= self.inner_ang)


def _direction_rows(R: np.ndarray, dh: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Rows ``(k, 2, n)`` of ``-d r`` for ``r = f(theta) (-a_y, a_x)``, ``a = R^T dh``,
    given ``A = da/dw (k, 3, n)``: ``df = g (a_z (a_x da_x + a_y da_y) - s^2 da_z)`` with
    ``s = sin(theta)``, ``g = f'(theta) / s = (sin - theta cos) / sin^3`` (1/3 at 0)."""
    a = np.einsum("kji,kj->ki", R, dh)
    sn = np.hypot(a[:, 0], a[:, 1])
    theta = np.arctan2(sn, a[:, 2])
    # Pointing away (theta ~ pi) the map is singular: bound the factors there.
    f = np.where(theta < np.pi / 2, 1.0 / np.sinc(theta / np.pi), theta / np.maximum(sn, 1e-3))
    small = theta < 1e-2
    th_s = np.where(small, 1.0, theta)
    g = np.where(
        small,
        1.0 / 3.0 + (2.0 / 15.0) * theta**2,
        (np.sin(th_s) - th_s * np.cos(th_s)) / np.maximum(np.sin(th_s), 1e-3) ** 3,
    )
    df = (g * a[:, 2])[:, None] * (a[:, 0, None] * A[:, 0] + a[:, 1, None] * A[:, 1]) - (g * sn**2)[
        :, None
    ] * A[:, 2]
    j1 = df * a[:, 1, None] + f[:, None] * A[:, 1]
    j2 = -df * a[:, 0, None] - f[:, None] * A[:, 0]
    return np.stack([j1, j2], axis=1)


def _ee_origin(F: np.ndarray, tool: np.ndarray) -> np.ndarray:
    """EE origin from tool frames ``F (k, 4, 4)``: ``F @ inv(tool)`` translation."""
    Rt, pt = tool[:3, :3], tool[:3, 3]
    # EE origin = p_F - R_ee pt, with R_ee = R_F Rt^T.
    return F[:, :3, 3] - F[:, :3, :3] @ (Rt.T @ pt)


# --------------------------------------------------------------------------- limits


def _project(wf: np.ndarray, limits: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Bring bending vectors of the free sections back into the joint limits.

    With full ``qd`` ranges and symmetric ``qb`` limits the feasible set of a section is a disc
    and this is the exact (radial) projection; otherwise both joint representations of each
    section are clipped to the box and the one nearer the input is taken.
    """
    secs = free[0::2] // 2
    u, v = wf[..., 0::2], wf[..., 1::2]
    lo_d, hi_d = limits[2 * secs, 0], limits[2 * secs, 1]
    lo_b, hi_b = limits[2 * secs + 1, 0], limits[2 * secs + 1, 1]
    disc = (lo_d <= -np.pi / 2) & (hi_d >= np.pi / 2) & (lo_b == -hi_b)
    out = np.empty_like(wf)
    if np.all(disc):
        theta = np.hypot(u, v)
        scale = np.minimum(1.0, hi_b / np.where(theta > 0, theta, 1.0))
        out[..., 0::2], out[..., 1::2] = u * scale, v * scale
        return out
    theta = np.hypot(u, v)
    qd = np.arctan2(v, u)
    best = None
    for qd_c, qb_c in ((qd, theta), (qd - np.copysign(np.pi, qd), -theta)):
        qd_k = np.clip(qd_c, lo_d, hi_d)
        qb_k = np.clip(qb_c, lo_b, hi_b)
        uk, vk = qb_k * np.cos(qd_k), qb_k * np.sin(qd_k)
        dist = (uk - u) ** 2 + (vk - v) ** 2
        if best is None:
            best = (dist, uk, vk)
        else:
            take = dist < best[0]
            best = (
                np.where(take, dist, best[0]),
                np.where(take, uk, best[1]),
                np.where(take, vk, best[2]),
            )
    out[..., 0::2], out[..., 1::2] = best[1], best[2]
    return out


def _to_joints(w: np.ndarray, limits: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
    """Bending vectors ``(k, 6)`` -> joints within ``limits``, nearest ``reference`` where the
    representation is ambiguous."""
    q = kin.from_bending_vector(w, reference=reference)
    lo, hi = limits[:, 0], limits[:, 1]
    qd, qb = q[:, 0::2], q[:, 1::2]
    # The other representation of the same arc; used where the first lies outside the limits.
    qd2 = qd - np.copysign(np.pi, qd)
    qb2 = -qb
    ok1 = (qd >= lo[0::2] - 1e-12) & (qd <= hi[0::2] + 1e-12)
    ok2 = (
        (qd2 >= lo[0::2] - 1e-12)
        & (qd2 <= hi[0::2] + 1e-12)
        & (qb2 >= lo[1::2])
        & (qb2 <= hi[1::2])
    )
    use2 = ~ok1 & ok2
    q[:, 0::2] = np.where(use2, qd2, qd)
    q[:, 1::2] = np.where(use2, qb2, qb)
    # Only rounding can leave a joint outside by now (the iterate was projected): clip it.
    return np.clip(q, lo, hi)


# --------------------------------------------------------------------------- seeds

#: A start: given target indices ``(k,)``, bending vectors of the free sections ``(k, n)``.
Start = Callable[[np.ndarray], np.ndarray]

#: Size of the table of sampled configurations whose nearest neighbours seed a target, per
#: number of free sections. Bigger tables seed closer (fewer iterations) but cost a query.
_TABLE_SIZE = {1: 1024, 2: 4096, 3: 16384}
#: How many nearest table neighbours are tried as starts before pseudo-random restarts.
_TABLE_NEIGHBOURS = 4
#: KD-tree query options: an approximate neighbour (within 2x the nearest distance) seeds as
#: well and is several times faster to find. One thread: on this 2-core machine, shared,
#: more were slower.
_QUERY = {"eps": 1.0, "workers": 1}


def _bend_equal(axis: np.ndarray, nsec: int) -> np.ndarray:
    """Bending vectors ``(k, 2 nsec)``: ``nsec`` sections bent equally in one plane so that the
    chain's tip axis is ``axis (k, 3)`` (coplanar bends add their angles)."""
    phi = np.arctan2(np.hypot(axis[:, 0], axis[:, 1]), axis[:, 2]) / nsec
    delta = np.arctan2(axis[:, 1], axis[:, 0])
    one = np.stack([phi * np.cos(delta), phi * np.sin(delta)], axis=-1)
    return np.tile(one, (1, nsec))


def _features(T: np.ndarray, task: str, scale: float) -> np.ndarray:
    """Pose features ``(k, d)`` whose Euclidean distance mimics the weighted task error."""
    p = T[:, :3, 3]
    if task == "pose":
        return np.concatenate([p, scale * T[:, :3, 2], scale * T[:, :3, 0]], axis=1)
    if task == "axis":
        return np.concatenate([p, scale * T[:, :3, 2]], axis=1)
    return p


@functools.lru_cache(maxsize=16)
def _table(key: tuple) -> tuple[np.ndarray, cKDTree]:
    """Sampled free-chain configurations and a KD-tree of their tool-frame features."""
    lengths, tool_b, limits_b, nsec, task = key
    L = np.array(lengths)
    tool = np.frombuffer(tool_b).reshape(4, 4)
    limits = np.frombuffer(limits_b).reshape(6, 2)
    free = np.arange(6 - 2 * nsec, 6)
    rng = np.random.default_rng(RESTART_RNG_SEED + nsec)
    q = rng.uniform(limits[free, 0], limits[free, 1], size=(_TABLE_SIZE[nsec], 2 * nsec))
    qf = np.zeros((len(q), 6))
    qf[:, free] = q
    wf = kin.to_bending_vector(qf)[:, free]
    T = _chain(wf, L[3 - nsec :]) @ tool
    return wf, cKDTree(_features(T, task, float(np.mean(L))))


_TABLE_JACOBIANS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _table_jacobians(prob: _Problem, key: tuple, table_w: np.ndarray):
    """Frames and weighted task Jacobians of the (6-DoF) table, cached per robot and task."""
    full = (*key, prob.weights)
    if full not in _TABLE_JACOBIANS:
        if len(_TABLE_JACOBIANS) > 16:
            _TABLE_JACOBIANS.clear()
        F = prob.frame(table_w)
        _TABLE_JACOBIANS[full] = (F, prob.jacobian(table_w, F, np.zeros(len(table_w), int)))
    return _TABLE_JACOBIANS[full]


def _chain(wf: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Product of the section transforms of bending vectors ``(k, 2 j)`` with ``j`` lengths."""
    T = np.broadcast_to(np.eye(4), (len(wf), 4, 4))
    for j, L in enumerate(lengths):
        T = T @ kin.section_bending_transform(wf[:, 2 * j], wf[:, 2 * j + 1], L)
    return T


def _cold_starts(prob: _Problem) -> list[Start]:
    """Deterministic starts, best first; each evaluated only for the targets still unsolved."""
    T = prob.targets
    nsec = prob.n // 2
    # Targets relative to the held part's tip (NOTES.md: inverse(T_held) @ target); the free
    # chain's map from there does not depend on the held joints.
    Th = _chain(prob.w_held[None, : 6 - prob.n], prob.lengths[: 3 - nsec])[0]
    Thi = np.linalg.inv(Th)
    rel = Thi @ T
    rel_len = prob.lengths[3 - nsec :]
    scale = float(np.mean(prob.lengths))
    starts: list[Start] = []
    if prob.task != "aim":
        key = (
            tuple(prob.lengths.tolist()),
            prob.tool.tobytes(),
            prob.limits.tobytes(),
            nsec,
            prob.task,
        )
        table_w, tree = _table(key)
        cache: dict[str, np.ndarray] = {}

        def neighbour(j: int) -> Start:
            def start(idx: np.ndarray) -> np.ndarray:
                if j == 0:
                    _, nn = tree.query(_features(rel[idx], prob.task, scale), k=1, **_QUERY)
                    cache["first"] = nn
                    return table_w[nn]
                if "nn" not in cache:
                    # The further neighbours are only wanted for the few the first missed.
                    _, nn = tree.query(
                        _features(rel, prob.task, scale), k=_TABLE_NEIGHBOURS, **_QUERY
                    )
                    cache["nn"] = nn
                return table_w[cache["nn"][idx, j]]

            return start

        first = neighbour(0)
        if prob.n == 6 and prob.task in ("pose", "axis", "position"):
            # With no held section the table's configurations are in the base frame: their
            # frames and task Jacobians, computed once, spare the first evaluation of both.
            def pre(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                F_tab, J_tab = _table_jacobians(prob, key, table_w)
                nn = cache["first"]
                return F_tab[nn], J_tab[nn]

            first.pre = pre  # type: ignore[attr-defined]
        starts.append(first)
    Tee = rel @ np.linalg.inv(prob.tool)
    if prob.task in ("pose", "axis"):
        axis = Tee[:, :3, 2] if prob.task == "pose" else rel[:, :3, 2]
        starts.append(lambda idx: _bend_equal(axis[idx], nsec))
    p = rel[:, :3, 3] if prob.task == "aim" else Tee[:, :3, 3]
    rho = np.hypot(p[:, 0], p[:, 1])
    if prob.task == "aim":
        # Point the tip axis from about mid-chain at the target.
        theta = np.arctan2(rho, p[:, 2] - 0.5 * rel_len.sum())
    else:
        # One arc through the position (exact for one free section: NOTES.md).
        theta = 2.0 * np.arctan2(rho, p[:, 2])
    delta = np.arctan2(p[:, 1], p[:, 0])
    axis2 = np.stack(
        [np.sin(theta) * np.cos(delta), np.sin(theta) * np.sin(delta), np.cos(theta)], -1
    )

    def arc(idx: np.ndarray) -> np.ndarray:
        return _bend_equal(axis2[idx], nsec)

    if nsec == 1 and prob.task != "aim":
        # One free section: the arc through the position is the exact closed form on the
        # section's reachable set, so it goes first.
        starts.insert(0, arc)
    else:
        starts.append(arc)
    if prob.task != "aim":
        starts.extend(neighbour(j) for j in range(1, _TABLE_NEIGHBOURS))
    return starts


def _restart_table(count: int, limits: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``(count, n)`` deterministic pseudo-random starts, uniform in the joint box."""
    rng = np.random.default_rng(RESTART_RNG_SEED)
    q = rng.uniform(limits[:, 0], limits[:, 1], size=(count, 6))
    return kin.to_bending_vector(q)[:, free]


# --------------------------------------------------------------------------- the iteration


def _step(J: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Damped Gauss-Newton steps ``(k, n)`` for ``J (k, m, n)``, ``r (k, m)``, ``lam (k,)``.

    Square or tall: ``(J^T J + lam s I) dw = J^T r``. Wide (redundant): the minimum-norm step
    ``J^T (J J^T + lam s I)^-1 r``, which stays near the start. ``s`` is the mean diagonal, so
    ``lam`` is relative.
    """
    m, n = J.shape[-2:]
    JT = np.swapaxes(J, -1, -2)
    if m >= n:
        H = JT @ J
        scale = np.trace(H, axis1=-2, axis2=-1) / n + 1e-300
        H = H + (lam * scale)[:, None, None] * np.eye(n)
        return np.linalg.solve(H, JT @ r[..., None])[..., 0]
    K = J @ JT
    scale = np.trace(K, axis1=-2, axis2=-1) / m + 1e-300
    K = K + (lam * scale)[:, None, None] * np.eye(m)
    return (JT @ np.linalg.solve(K, r[..., None]))[..., 0]


def _disc_radius(limits: np.ndarray, free: np.ndarray) -> np.ndarray | None:
    """``(nsec,)`` limit radii when every free section's feasible set is a disc, else None."""
    secs = free[0::2] // 2
    lo_d, hi_d = limits[2 * secs, 0], limits[2 * secs, 1]
    lo_b, hi_b = limits[2 * secs + 1, 0], limits[2 * secs + 1, 1]
    if np.all((lo_d <= -np.pi / 2) & (hi_d >= np.pi / 2) & (lo_b == -hi_b)):
        return hi_b
    return None


def _lm(
    prob: _Problem,
    w0: np.ndarray,
    idx: np.ndarray,
    max_iter: int,
    native: bool = False,
    F0: np.ndarray | None = None,
    J0: np.ndarray | None = None,
):
    """Batched Levenberg-Marquardt from starts ``w0 (k, n)`` for targets ``idx (k,)``.

    ``w0`` are free bending vectors, or with ``native`` already the iteration's coordinates.

    Returns ``(w, cost, converged, stationary, iterations)``, all ``(k, ...)``.
    """
    k, n = w0.shape
    m = prob.m
    w = prob.project(np.array(w0, dtype=float)) if native else prob.from_w(w0)
    F = prob.frame(w) if F0 is None else np.array(F0)
    r, pos, ang = prob.residual(F, idx)
    cost = np.sum(r * r, axis=-1)
    conv = prob.converged(pos, ang)
    stat = np.zeros(k, bool)
    iters = np.zeros(k, np.int32)
    lam = np.full(k, _LAMBDA0)
    act = np.flatnonzero(~conv)
    if J0 is not None:
        J = np.array(J0)
    else:
        J = np.empty((k, m, n))
        if act.size:
            J[act] = prob.jacobian(w[act], F[act], idx[act])
    radius = _disc_radius(prob.limits, prob.free) if prob.coords == "w" else None
    # Relative cost decrease of an accepted step below which the fit counts as stationary. A
    # best fit with a residual converges only linearly, so an over-determined task stops
    # earlier (the fit's cost is then within about that fraction of its minimum).
    flat = 1e-6 if prob.m > prob.n else 1e-10
    for _ in range(max_iter):
        if act.size == 0:
            break
        Ja, ra, la = J[act], r[act], lam[act]
        dw = _step(Ja, ra, la)
        if radius is not None:
            # Sections on the limit circle whose step points outward: take the outward
            # component out of their columns and solve again, so that the step slides along
            # the limit instead of being projected back to where it started.
            wa = w[act]
            u, v = wa[:, 0::2], wa[:, 1::2]
            th = np.hypot(u, v)
            on = th >= radius * (1.0 - 1e-9)
            nu, nv = u / np.where(on, th, 1.0), v / np.where(on, th, 1.0)
            outward = on & (nu * dw[:, 0::2] + nv * dw[:, 1::2] > 0)
            rows = np.flatnonzero(np.any(outward, axis=1))
            if rows.size:
                P = np.broadcast_to(np.eye(n), (rows.size, n, n)).copy()
                for j in range(n // 2):
                    o = outward[rows, j]
                    a, b = nu[rows, j] * o, nv[rows, j] * o
                    P[:, 2 * j, 2 * j] -= a * a
                    P[:, 2 * j, 2 * j + 1] -= a * b
                    P[:, 2 * j + 1, 2 * j] -= a * b
                    P[:, 2 * j + 1, 2 * j + 1] -= b * b
                dw[rows] = (P @ _step(Ja[rows] @ P, ra[rows], la[rows])[..., None])[..., 0]
        elif prob.coords == "q":
            # Joints on a bound whose step points outward: drop those columns and solve again.
            wa = w[act]
            lo, hi = prob.limits[prob.free, 0], prob.limits[prob.free, 1]
            blocked = ((wa <= lo) & (dw < 0)) | ((wa >= hi) & (dw > 0))
            rows = np.flatnonzero(np.any(blocked, axis=1))
            if rows.size:
                keep = (~blocked[rows]).astype(float)
                dw[rows] = keep * _step(Ja[rows] * keep[:, None, :], ra[rows], la[rows])
        wa_before = w[act]
        wt = prob.project(wa_before + dw)
        Ft = prob.frame(wt)
        rt, post, angt = prob.residual(Ft, idx[act])
        ct = np.sum(rt * rt, axis=-1)
        iters[act] += 1
        cost_before = cost[act]
        better = ct < cost_before
        acc = act[better]
        w[acc], F[acc], r[acc], cost[acc] = wt[better], Ft[better], rt[better], ct[better]
        lam[acc] = np.maximum(lam[acc] / _LAMBDA_DOWN, 1e-15)
        rej = act[~better]
        lam[rej] *= 6.0
        conv[acc] = prob.converged(post[better], angt[better])
        # A rejected step with high damping, or a step that no longer moves: a stationary point.
        stat[rej] = lam[rej] > _LAMBDA_MAX
        # ... or an accepted step that no longer lowers the cost: a best fit (or a limit).
        tiny = (np.max(np.abs(dw[better]), axis=-1) < 1e-15) | (
            cost_before[better] - ct[better] <= flat * cost_before[better]
        )
        stat[acc[tiny & ~conv[acc]]] = True
        need_j = acc[~conv[acc]]
        if need_j.size:
            J[need_j] = prob.jacobian(w[need_j], F[need_j], idx[need_j])
        act = act[~(conv[act] | stat[act])]
    return w, cost, conv, stat, iters


def _settle(
    prob: _Problem, x: np.ndarray, idx: np.ndarray, x_ref: np.ndarray, steps: int = _SETTLE_STEPS
) -> np.ndarray:
    """Redundant tasks: slide converged solutions ``x (k, n)`` along the solution set toward
    ``x_ref`` (native coordinates), by steps ``J^+ r + (I - J^+ J)(x_ref - x)``, finishing with
    Newton steps. A target keeps the moved solution only if it is still converged and nearer.
    """
    if prob.m >= prob.n or len(x) == 0:
        return x
    eye = np.eye(prob.n)
    y = x.copy()
    for it in range(steps + 2):
        F = prob.frame(y)
        r = prob.residual(F, idx)[0]
        J = prob.jacobian(y, F, idx)
        JT = np.swapaxes(J, -1, -2)
        K = J @ JT
        K = K + (1e-12 * np.trace(K, axis1=-2, axis2=-1) + 1e-300)[:, None, None] * np.eye(prob.m)
        Jp = JT @ np.linalg.inv(K)
        dy = (Jp @ r[..., None])[..., 0]
        if it < steps:
            dy = dy + ((eye - Jp @ J) @ (x_ref - y)[..., None])[..., 0]
        y = prob.project(y + dy)
    _, pos, ang = prob.residual(prob.frame(y), idx)
    keep = prob.converged(pos, ang) & (
        np.linalg.norm(y - x_ref, axis=1) < np.linalg.norm(x - x_ref, axis=1)
    )
    return np.where(keep[:, None], y, x)


def _multistart(
    prob: _Problem,
    starts: list[Start],
    restarts: int,
    max_iter: int,
    first_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first start for every target; for the targets it missed, the other deterministic
    starts together; for those still missed, the pseudo-random restarts together.

    Running a group of starts as one batch (targets replicated) avoids long tails of
    iterations on a handful of targets. Each target takes the first start, in order, that
    converged, so its answer does not depend on the rest of the batch; where none did, the
    lowest weighted cost (the best fit). Deterministic starts get ``first_iter`` iterations,
    restarts ``max_iter``.

    Returns ``(x (N, n), converged (N,), stationary (N,), iterations (N,))`` with ``x`` in the
    iteration's coordinates.
    """
    N = len(prob.targets)
    table = _restart_table(restarts, prob.limits, prob.free)
    rand = [(lambda idx, t=t: np.broadcast_to(t, (len(idx), prob.n))) for t in table]
    groups = [(starts[:1], first_iter), (starts[1:], first_iter), (rand, max_iter)]
    best_w = np.zeros((N, prob.n))
    best_c = np.full(N, np.inf)
    conv = np.zeros(N, bool)
    stat = np.zeros(N, bool)
    iters = np.zeros(N, np.int32)
    todo = np.arange(N)
    for g, (group, n_it) in enumerate(groups):
        if g == 2:
            # No restarts for a target out of reach: every start ends at a best fit, and the
            # deterministic ones have found one.
            todo = todo[~prob.beyond_reach[todo]]
        if todo.size == 0 or not group:
            continue
        # Bound the replicated batch; the blocks are independent.
        per = max(1, _GROUP_ROWS // len(group))
        for b0 in range(0, todo.size, per):
            blk = todo[b0 : b0 + per]
            x0 = np.concatenate([np.array(st(blk), dtype=float) for st in group])
            pre = getattr(group[0], "pre", None) if len(group) == 1 else None
            F0, J0 = pre(blk) if pre is not None else (None, None)
            w, c, cv, sta, it = _lm(prob, x0, np.tile(blk, len(group)), n_it, F0=F0, J0=J0)
            S = len(group)
            w, c = w.reshape(S, len(blk), -1), c.reshape(S, len(blk))
            cv, sta, it = cv.reshape(S, -1), sta.reshape(S, -1), it.reshape(S, -1)
            iters[blk] += it.sum(axis=0)
            first = np.argmax(cv, axis=0)
            anyc = cv[first, np.arange(len(blk))]
            pick = np.where(anyc, first, np.argmin(c, axis=0))
            col = np.arange(len(blk))
            pc = c[pick, col]
            take = anyc | (pc < best_c[blk])
            tb = blk[take]
            best_w[tb] = w[pick, col][take]
            best_c[tb] = pc[take]
            conv[tb] = anyc[take]
            stat[tb] = sta[pick, col][take]
        todo = todo[~conv[todo]]
        if todo.size and prob.m <= prob.n:
            # Near a singular solution the Newton step can raise the error once before it
            # falls quadratically, and the damping then stalls a start just short of it: from
            # the best fits so far, a few undamped steps accepted unconditionally.
            x, cv, it = _newton_rescue(prob, best_w[todo], todo)
            iters[todo] += it
            got = todo[cv]
            best_w[got], conv[got], stat[got] = x[cv], True, False
            todo = todo[~cv]
    stat[prob.beyond_reach & ~conv] = True  # provably off the reachable set
    return best_w, conv, stat, iters


def _newton_rescue(
    prob: _Problem, x: np.ndarray, idx: np.ndarray, steps: int = _RESCUE_STEPS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undamped (minimum-norm) Newton steps from ``x (k, n)``; returns the converged ones'
    coordinates, a converged flag and the steps taken. Only for square or wide tasks."""
    y = x.copy()
    conv = np.zeros(len(x), bool)
    it = np.zeros(len(x), np.int32)
    act = np.arange(len(x))
    for _ in range(steps):
        F = prob.frame(y[act])
        r, pos, ang = prob.residual(F, idx[act])
        done = prob.converged(pos, ang)
        conv[act[done]] = True
        act, F, r = act[~done], F[~done], r[~done]
        if act.size == 0:
            break
        J = prob.jacobian(y[act], F, idx[act])
        dy = _step(J, r, np.full(act.size, 1e-14))
        ok = np.all(np.isfinite(dy), axis=1)
        y[act[ok]] = prob.project(y[act[ok]] + dy[ok])
        it[act] += 1
    return np.where(conv[:, None], y, x), conv, it


# --------------------------------------------------------------------------- public API


def solve(
    targets: ArrayLike,
    dof: int = 6,
    *,
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    hold: ArrayLike | None = None,
    seed: ArrayLike | None = None,
    task: Task = "pose",
    method: Method = "exact",
    tool: ArrayLike | None = None,
    joint_limits: ArrayLike | None = None,
    position_tol: float = DEFAULT_POSITION_TOL_MM,
    angle_tol: float = DEFAULT_ANGLE_TOL_RAD,
    max_iter: int = 60,
    restarts: int | None = None,
    weights: Sequence[float] | None = None,
) -> IKResult:
    """Inverse kinematics for a batch of targets.

    Args:
        targets: ``(..., 4, 4)`` target tool frames relative to the stage-4 base, mm.
        dof: 2 (section 3 moves), 4 (sections 2 and 3) or 6 (all three).
        lengths: ``(3,)`` section arc lengths, mm.
        hold: ``(6,)`` joints, rad; the held ones (``hold[:6 - dof]``) come back bit-for-bit.
            Zeros by default.
        seed: ``(6,)`` or ``(..., 6)`` joints, rad: the first start (then the built-in ones).
        task: ``"pose"``, ``"axis"``, ``"position"`` or ``"aim"`` (module docstring).
        method: ``"exact"`` (this module) or ``"paper"`` (:mod:`hrsa_cam.ik_paper`).
        tool: ``(4, 4)`` tool frame in the end-effector frame; the task applies to
            ``forward(q) @ tool``. Identity by default.
        joint_limits: ``(6, 2)`` rad, default ``+-pi/2``. Every returned ``q`` lies inside.
        position_tol, angle_tol: success tolerances, mm and rad.
        max_iter: iterations per start.
        restarts: pseudo-random restarts for targets the first starts miss (default 24, or 2
            when the task has more equations than free joints, where misses are expected).
            ``0`` with a ``seed``: a local solve from the seed alone (no branch change).
        weights: ``(w_position, w_angle)`` of the least-squares fit, per mm and per rad;
            default ``(1, mean(lengths))``. Matters only where the task cannot be met.

    Returns:
        :class:`IKResult` with the targets' batch shape.

    Raises:
        InputError: bad targets (not rigid, NaN), ``hold``, ``dof``, ``task``, limits, tool.
    """
    if method == "paper":
        from . import ik_paper

        return ik_paper.solve(
            targets,
            dof,
            lengths=lengths,
            hold=hold,
            seed=seed,
            task=task,
            tool=tool,
            joint_limits=joint_limits,
            position_tol=position_tol,
            angle_tol=angle_tol,
            max_iter=max_iter,
        )
    if method != "exact":
        raise InputError(f"expected 'exact' or 'paper', got {method!r}", where="method")
    ctx = _setup(
        targets, dof, lengths, hold, task, tool, joint_limits, position_tol, angle_tol, weights
    )
    prob, batch, h = ctx
    N = len(prob.targets)
    starts: list[Start] = []
    if seed is not None:
        sq = kin.check_joints(seed, "seed")
        sw = kin.to_bending_vector(np.broadcast_to(sq, (*batch, 6)).reshape(N, 6))[:, prob.free]
        starts.append(lambda idx: sw[idx])
    if seed is None or restarts != 0:
        starts.extend(_cold_starts(prob))
    if restarts is None:
        # With more equations than joints most misses are off the reachable set, where
        # every start ends at a best fit: a few are enough to pick the best of them.
        restarts = 2 if prob.m > prob.n else 24
    wf, _conv, stat, iters = _multistart(
        prob, starts, int(restarts), int(max_iter), min(int(max_iter), _FIRST_ITER)
    )
    _narrow_retry(prob, wf, _conv, stat, iters, int(restarts), int(max_iter))
    if seed is not None and prob.m < prob.n:
        # One start was the seed: of the solutions, prefer the one nearest it.
        near = np.flatnonzero(_conv)
        wf[near] = _settle(prob, wf[near], near, prob.from_w(sw[near]))
    return _finish(prob, wf, stat, iters, batch, h, dof, reference=None)


def _narrow_retry(
    prob: _Problem,
    wf: np.ndarray,
    conv: np.ndarray,
    stat: np.ndarray,
    iters: np.ndarray,
    restarts: int,
    max_iter: int,
) -> None:
    """Narrow limits: the feasible set in bending vectors is not convex (two sectors per
    section), and the projection can trap an iterate. Joint coordinates have a box instead
    (but the straight-section singularity): the misses are tried there too, from their best
    fit and the cold starts. Updates the arrays in place."""
    if _disc_radius(prob.limits, prob.free) is not None or np.all(conv):
        return
    miss = np.flatnonzero(~conv)
    sub = dataclasses.replace(prob, targets=prob.targets[miss], coords="q")
    best = wf[miss].copy()
    starts = [lambda idx: best[idx], *_cold_starts(sub)]
    xq, cq, sq, iq = _multistart(sub, starts, restarts, max_iter, min(max_iter, _FIRST_ITER))
    got = miss[cq]
    wf[got], conv[got], stat[got] = _native_to_w(sub, xq[cq]), True, sq[cq]
    iters[miss] += iq


def solve_path(
    targets: ArrayLike,
    dof: int = 6,
    *,
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    hold: ArrayLike | None = None,
    seed: ArrayLike | None = None,
    task: Task = "pose",
    method: Method = "exact",
    tool: ArrayLike | None = None,
    joint_limits: ArrayLike | None = None,
    position_tol: float = DEFAULT_POSITION_TOL_MM,
    angle_tol: float = DEFAULT_ANGLE_TOL_RAD,
    max_iter: int = 60,
    restarts: int | None = None,
    weights: Sequence[float] | None = None,
    q_start: ArrayLike | None = None,
    jump_tol: float = 0.01,
) -> IKResult:
    """IK along an ordered tool path, continuous from point to point.

    Each point starts from its predecessor's solution (extrapolated along the path), so the
    solutions follow one branch; chunks of points are solved batched and accepted up to the
    first point that failed or jumped, which is then solved alone from its predecessor (and
    cold, if that fails). Joints are folded with the predecessor as reference, so a straight
    section or the ``qd = +-pi/2`` edge shows no jump of ``qd``; ``IKResult.w`` (bending
    vectors) is continuous regardless.

    Args:
        targets: ``(N, 4, 4)`` tool frames in path order, stage-4 base frame, mm.
        q_start: ``(6,)`` joints the arm is at before the first point (the first start).
        seed: alias of ``q_start`` for symmetry with :func:`solve`; ``q_start`` wins.
        jump_tol: rad; a step of the bending vector larger than this and than four times the
            previous step counts as a jump and is re-solved from the predecessor.
        Other arguments as in :func:`solve`.

    Returns:
        :class:`IKResult` of shape ``(N,)``.
    """
    if method == "paper":
        from . import ik_paper

        return ik_paper.solve_path(
            targets,
            dof,
            lengths=lengths,
            hold=hold,
            task=task,
            tool=tool,
            joint_limits=joint_limits,
            position_tol=position_tol,
            angle_tol=angle_tol,
            max_iter=max_iter,
            q_start=q_start if q_start is not None else seed,
        )
    if method != "exact":
        raise InputError(f"expected 'exact' or 'paper', got {method!r}", where="method")
    prob, batch, h = _setup(
        targets, dof, lengths, hold, task, tool, joint_limits, position_tol, angle_tol, weights
    )
    if len(batch) != 1:
        raise ShapeError(f"expected (N, 4, 4) path targets, got {(*batch, 4, 4)}", where="targets")
    N = batch[0]
    start_q = q_start if q_start is not None else seed
    x = np.zeros((N, prob.n))
    stat = np.zeros(N, bool)
    iters = np.zeros(N, np.int32)
    if N == 0:
        return _finish(prob, x, stat, iters, batch, h, dof, reference=None)
    if restarts is None:
        restarts = 2 if prob.m > prob.n else 24
    first = min(int(max_iter), _FIRST_ITER)

    def cold(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cold multistart of the points ``idx``, batched: ``(x, converged, stationary, it)``."""
        sub = dataclasses.replace(prob, targets=prob.targets[idx])
        # Along a path an over-determined miss is mostly a stretch off the reachable set: the
        # deterministic starts suffice to find a way back onto it (and a best fit meanwhile).
        n_rand = 0 if prob.m > prob.n else int(restarts)
        xs, cv, st, it = _multistart(sub, _cold_starts(sub), n_rand, int(max_iter), first)
        _narrow_retry(sub, xs, cv, st, it, n_rand, int(max_iter))
        return xs, cv, st, it

    def cost(xs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        r = prob.residual(prob.frame(xs), idx)[0]
        return np.sum(r * r, axis=-1)

    ref_q = None
    if start_q is not None:
        sq = kin.check_joints(start_q, "q_start")
        if sq.shape != (6,):
            raise ShapeError(f"expected shape (6,), got {sq.shape}", where="q_start")
        ref_q = sq
        x_prev = prob.from_w(kin.to_bending_vector(sq)[None, prob.free])[0]
    else:
        xc, cvc, stc, itc = cold(np.array([0]))
        x[0], stat[0], iters[0] = xc[0], stc[0], itc[0]
        x_prev = x[0]
    i = 0 if start_q is not None else 1
    vel = np.zeros(prob.n)
    B = 8
    while i < N:
        idx = np.arange(i, min(i + B, N))
        k = np.arange(1, len(idx) + 1)[:, None]
        guess = prob.project(x_prev + k * vel)
        xs, _c, cv, st, it = _lm(prob, guess, idx, first, native=True)
        # Points the warm start missed: is a cold start any better there? (batched)
        cold_ok = np.zeros(len(idx), bool)
        miss = np.flatnonzero(~cv)
        if miss.size:
            xc, cvc, stc, itc = cold(idx[miss])
            it[miss] += itc
            cold_ok[miss] = cvc
            # Where both fail, keep the better fit (its true error is reported).
            both = miss[~cvc]
            better = cost(xc[~cvc], idx[both]) < cost(xs[both], idx[both])
            xs[both[better]], st[both[better]] = xc[~cvc][better], stc[~cvc][better]
        steps = np.diff(np.vstack([x_prev[None], xs]), axis=0)
        size = np.max(np.abs(steps), axis=1)
        prev_size = np.concatenate([[np.max(np.abs(vel))], size[:-1]])
        jump = cv & (size > jump_tol) & (size > 4.0 * prev_size)
        # A point breaks the chunk if it jumped, or if only a cold start solved it.
        brk = jump | cold_ok
        nok = int(np.argmax(brk)) if np.any(brk) else len(idx)
        if nok:
            sel = idx[:nok]
            x[sel], stat[sel], iters[sel] = xs[:nok], st[:nok], it[:nok]
            last = x_prev if nok < 2 else xs[nok - 2]
            x_prev = xs[nok - 1]
            vel = x_prev - last
            i += nok
        if nok == len(idx):
            B = min(2 * B, 256)
            continue
        # Point i jumped, or needs another branch: solve it from its predecessor alone; if
        # that fails too, take the cold solution (the branch change is real).
        B = max(B // 2, 4)
        j = i
        xw, _cw, cvw, stw, itw = _lm(prob, x_prev[None], np.array([j]), int(max_iter), native=True)
        if cvw[0]:
            x[j], stat[j] = xw[0], stw[0]
        elif cold_ok[nok]:
            x[j], stat[j] = xc[np.searchsorted(miss, nok)], False
        else:
            x[j], stat[j] = xs[nok], st[nok]
        iters[j] = it[nok] + itw[0]
        x_prev, vel = x[j], np.zeros(prob.n)
        i = j + 1
    x, extra = _smooth(prob, x, stat, int(max_iter))
    iters += extra
    return _finish(prob, x, stat, iters, batch, h, dof, reference=ref_q, path=True)


def _smooth(
    prob: _Problem, x: np.ndarray, stat: np.ndarray, max_iter: int, passes: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Repair isolated glitches of a solved path (near a fold two solutions lie close together
    and a warm start can land on the other for one point): a point whose second difference
    stands out is solved again from the midpoint of its neighbours and takes that solution if
    it converged and lies nearer the midpoint. Vectorised over the flagged points."""
    extra = np.zeros(len(x), np.int32)
    if len(x) < 3:
        return x, extra
    for _ in range(passes):
        _, pos, ang = prob.residual(prob.frame(x), np.arange(len(x)))
        ok = prob.converged(pos, ang)
        mid = 0.5 * (x[:-2] + x[2:])
        dev = np.max(np.abs(x[1:-1] - mid), axis=1)
        typical = np.median(dev) if dev.size else 0.0
        flag = np.flatnonzero(
            (dev > max(10.0 * typical, _GLITCH_RAD)) & ok[1:-1] & ok[:-2] & ok[2:]
        )
        if flag.size == 0:
            break
        idx = flag + 1
        xs, _c, cv, _st, it = _lm(prob, mid[flag], idx, max_iter, native=True)
        extra[idx] += it
        nearer = cv & (
            np.max(np.abs(xs - mid[flag]), axis=1) < np.max(np.abs(x[idx] - mid[flag]), axis=1)
        )
        x = x.copy()
        x[idx[nearer]] = xs[nearer]
    return x, extra


def _native_to_w(prob: _Problem, xf: np.ndarray) -> np.ndarray:
    """Iteration coordinates ``(k, n)`` -> free bending vectors."""
    if prob.coords == "w":
        return xf
    return kin.to_bending_vector(prob.full(xf))[:, prob.free]


def _setup(targets, dof, lengths, hold, task, tool, joint_limits, position_tol, angle_tol, weights):
    dof = _check_dof(dof)
    if task not in ("pose", "axis", "position", "aim"):
        raise InputError(
            f"expected 'pose', 'axis', 'position' or 'aim', got {task!r}", where="task"
        )
    T = check_targets(targets)
    L = kin.check_lengths(lengths)
    lim = _check_limits(joint_limits)
    h = _check_hold(hold, lim, dof)
    tl = _check_tool(tool)
    for name, v in (("position_tol", position_tol), ("angle_tol", angle_tol)):
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"expected a finite tolerance >= 0, got {v!r}", where=name)
    batch = T.shape[:-2]
    free = np.arange(6 - dof, 6)
    w_held = kin.to_bending_vector(h)
    coords = "w"
    prob = _Problem(
        targets=T.reshape(-1, 4, 4),
        task=task,
        lengths=L,
        tool=tl,
        limits=lim,
        free=free,
        w_held=w_held,
        q_held=h,
        coords=coords,
        weights=_check_weights(weights, L),
        position_tol=float(position_tol),
        angle_tol=float(angle_tol),
        inner_pos=max(position_tol * _INNER_FRACTION, 1e-11),
        inner_ang=max(angle_tol * _INNER_FRACTION, 1e-14),
    )
    return prob, batch, h


def _finish(
    prob: _Problem,
    wf: np.ndarray,
    stat: np.ndarray,
    iters: np.ndarray,
    batch: tuple[int, ...],
    h: np.ndarray,
    dof: int,
    reference: np.ndarray | None,
    method: str = "exact",
    approximate: bool = False,
    path: bool = False,
) -> IKResult:
    """Joints from the free coordinates; honest errors from an independent FK of them.

    With ``path``, each point's ambiguous joints (straight section, ``qd`` edge) are folded
    nearest its predecessor (the first nearest ``reference``).
    """
    if prob.coords == "w":
        w_all = prob.full(wf)
        q = _to_joints(w_all, prob.limits, reference if not path else None)
        if path:
            u, v = w_all[:, 0::2], w_all[:, 1::2]
            th = np.hypot(u, v)
            ambiguous = np.any(
                (th == 0.0) | (np.abs(np.abs(q[:, 0::2]) - np.pi / 2) < 1e-12), axis=1
            )
            # Only these depend on their predecessor; the rest fold the same either way.
            for i in np.flatnonzero(ambiguous):
                ref = q[i - 1 : i] if i > 0 else (None if reference is None else reference[None])
                if ref is not None:
                    q[i : i + 1] = _to_joints(w_all[i : i + 1], prob.limits, ref)
    else:
        q = np.clip(prob.full(wf), prob.limits[:, 0], prob.limits[:, 1])
    q[:, : 6 - dof] = h[: 6 - dof]  # held joints bit-for-bit, whatever the folding did
    stat = np.asarray(stat, bool) | prob.beyond_reach
    fail = np.where(
        stat,
        IKStatus.APPROXIMATE if approximate else IKStatus.OFF_REACHABLE_SET,
        IKStatus.NOT_CONVERGED,
    )
    return _result(prob, q, fail, iters, batch, dof, method)


def _result(
    prob: _Problem,
    q: np.ndarray,
    fail: np.ndarray,
    iters: np.ndarray,
    batch: tuple[int, ...],
    dof: int,
    method: str,
) -> IKResult:
    """The result for joints ``q (N, 6)``: errors and success from an independent FK of
    ``q``; ``fail (N,)`` is the status where that check fails."""
    w = kin.to_bending_vector(q)
    F = kin.forward(q, prob.lengths) @ prob.tool
    pos, ang, standoff = _task_errors(F, prob.targets, prob.task)
    success = _judge(pos, ang, prob.task, prob.position_tol, prob.angle_tol)
    status = np.asarray(fail, np.int8).copy()
    status[success] = IKStatus.OK
    shape = tuple(batch)
    return IKResult(
        q=q.reshape(*shape, 6),
        w=w.reshape(*shape, 6),
        position_error=pos.reshape(shape),
        angle_error=ang.reshape(shape),
        success=success.reshape(shape),
        status=status.reshape(shape),
        iterations=np.asarray(iters, np.int32).reshape(shape),
        standoff=standoff.reshape(shape),
        task=prob.task,
        dof=dof,
        method=method,
    )
