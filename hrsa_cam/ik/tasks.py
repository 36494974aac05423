"""The IK tasks: what must match, one class per kind (in the style of mink's ``tasks``).

Each task knows its number of residual rows, its weighted residual and the Jacobian of the
residual's model, its honest errors (from achieved tool frames, for the result), its
convergence test, and what the seeds need (pose features for the table of sampled
configurations, the axis to bend the sections toward, the arc through the target). The
solvers only call these; they never ask which task it is.

``F (k, 4, 4)`` are achieved tool frames, ``T (k, 4, 4)`` the targets, ``weights`` the
``(w_position per mm, w_angle per rad)`` of the least-squares fit.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np

from .. import kinematics as kin
from ..geometry import angle_between, rotation_angle, rotvec

TaskName = Literal["pose", "axis", "position", "aim"]

__all__ = ["TASKS", "AimTask", "AxisTask", "PoseTask", "PositionTask", "Task", "TaskName"]

Errors = tuple[np.ndarray, np.ndarray, np.ndarray]


class Task:
    """The interface, with the parts shared by the tasks that put the tip on the target."""

    name: ClassVar[TaskName]
    #: Rows of the residual (equations).
    rows: ClassVar[int]
    #: The tool tip must reach the target's position: a target beyond the reach is provably
    #: unreachable, and for one free section the arc through it is the exact closed form.
    reaches_point: ClassVar[bool] = True
    #: Seeded from the table of sampled configurations (:meth:`features` is defined).
    table_seeded: ClassVar[bool] = True

    def residual(self, F: np.ndarray, T: np.ndarray, weights: tuple[float, float]) -> Errors:
        """Weighted residual ``r (k, rows)`` and unweighted ``(pos mm, angle rad) (k,)``
        errors for the stopping test."""
        raise NotImplementedError

    def jacobian(
        self,
        Jv: np.ndarray,
        Jw: np.ndarray,
        F: np.ndarray,
        T: np.ndarray,
        weights: tuple[float, float],
    ) -> np.ndarray:
        """Weighted Jacobian ``(k, rows, n)`` of the residual's model (``r - J dw``), from the
        tool tip's linear and angular Jacobians ``Jv, Jw (k, 3, n)``."""
        raise NotImplementedError

    def errors(self, F: np.ndarray, T: np.ndarray) -> Errors:
        """Honest errors of achieved frames ``F (..., 4, 4)``: ``(pos mm, angle rad, standoff
        mm)`` (standoff NaN but for aim)."""
        d = T[..., :3, 3] - F[..., :3, 3]
        standoff = np.full(d.shape[:-1], np.nan)
        return np.linalg.norm(d, axis=-1), angle_between(F[..., :3, 2], T[..., :3, 2]), standoff

    def within(self, pos: np.ndarray, ang: np.ndarray, ptol: float, atol: float) -> np.ndarray:
        """Both errors within their tolerances (mm, rad)."""
        return (pos <= ptol) & (ang <= atol)

    def features(self, T: np.ndarray, scale: float) -> np.ndarray:
        """Pose features ``(k, d)`` whose Euclidean distance mimics the weighted task error;
        ``scale`` mm per rad."""
        return T[:, :3, 3]

    def bend_axis(self, rel: np.ndarray, Tee: np.ndarray) -> np.ndarray | None:
        """The axis ``(k, 3)`` the free sections are bent toward, equally, for a start (or
        None); ``rel`` the tool targets and ``Tee`` the end-effector targets, both relative
        to the held part's tip."""
        return None

    def arc_axis(self, rel: np.ndarray, Tee: np.ndarray, chain_mm: float) -> np.ndarray:
        """Tip axis ``(k, 3)`` of one arc through the end-effector target's position (exact
        for one free section: docs/model-notes.md, the closed form of one section);
        ``chain_mm`` the free chain's length."""
        p = Tee[:, :3, 3]
        return _spherical(2.0 * np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2]), p)


class PoseTask(Task):
    """The whole frame. ``angle_error`` is the rotation angle of ``T_R^T F_R``."""

    name = "pose"
    rows = 6

    def residual(self, F: np.ndarray, T: np.ndarray, weights: tuple[float, float]) -> Errors:
        wp, wa = weights
        d = T[:, :3, 3] - F[:, :3, 3]
        er = rotvec(T[:, :3, :3] @ np.swapaxes(F[:, :3, :3], -1, -2))
        r = np.concatenate([wp * d, wa * er], axis=-1)
        return r, np.linalg.norm(d, axis=-1), np.linalg.norm(er, axis=-1)

    def jacobian(
        self,
        Jv: np.ndarray,
        Jw: np.ndarray,
        F: np.ndarray,
        T: np.ndarray,
        weights: tuple[float, float],
    ) -> np.ndarray:
        # The rotation rows are the residual's derivative at the solution (the turn omega
        # itself). That is a better model far from it than the exact derivative (with the
        # inverse SO(3) Jacobian factor): on 10,000 cold 6-DoF targets it took 7% (pose) and
        # 28% (axis) fewer iterations.
        wp, wa = weights
        return np.concatenate([wp * Jv, wa * Jw], axis=1)

    def errors(self, F: np.ndarray, T: np.ndarray) -> Errors:
        d = T[..., :3, 3] - F[..., :3, 3]
        standoff = np.full(d.shape[:-1], np.nan)
        ang = rotation_angle(T[..., :3, :3], F[..., :3, :3])
        return np.linalg.norm(d, axis=-1), ang, standoff

    def features(self, T: np.ndarray, scale: float) -> np.ndarray:
        return np.concatenate([T[:, :3, 3], scale * T[:, :3, 2], scale * T[:, :3, 0]], axis=1)

    def bend_axis(self, rel: np.ndarray, Tee: np.ndarray) -> np.ndarray | None:
        return Tee[:, :3, 2]


class AxisTask(Task):
    """Tool-tip position and tool axis (z), roll free. ``angle_error``: angle of the axes."""

    name = "axis"
    rows = 5

    def residual(self, F: np.ndarray, T: np.ndarray, weights: tuple[float, float]) -> Errors:
        wp, wa = weights
        d = T[:, :3, 3] - F[:, :3, 3]
        ang, ex, ey = _turn(F, T[:, :3, 2])
        r = np.concatenate([wp * d, wa * ex[:, None], wa * ey[:, None]], axis=-1)
        return r, np.linalg.norm(d, axis=-1), ang

    def jacobian(
        self,
        Jv: np.ndarray,
        Jw: np.ndarray,
        F: np.ndarray,
        T: np.ndarray,
        weights: tuple[float, float],
    ) -> np.ndarray:
        # The turn's rows at the solution, as for the pose (see PoseTask.jacobian).
        wp, wa = weights
        R = F[:, :3, :3]
        x, y = R[:, :, 0], R[:, :, 1]
        jx = np.einsum("ki,kin->kn", x, Jw)[:, None]
        jy = np.einsum("ki,kin->kn", y, Jw)[:, None]
        return np.concatenate([wp * Jv, wa * jx, wa * jy], axis=1)

    def features(self, T: np.ndarray, scale: float) -> np.ndarray:
        return np.concatenate([T[:, :3, 3], scale * T[:, :3, 2]], axis=1)

    def bend_axis(self, rel: np.ndarray, Tee: np.ndarray) -> np.ndarray | None:
        return rel[:, :3, 2]


class PositionTask(Task):
    """Tool-tip position only. ``angle_error`` is, for information, the angle between the
    tool axis and the target's z; success is judged on position only."""

    name = "position"
    rows = 3

    def residual(self, F: np.ndarray, T: np.ndarray, weights: tuple[float, float]) -> Errors:
        d = T[:, :3, 3] - F[:, :3, 3]
        return weights[0] * d, np.linalg.norm(d, axis=-1), np.zeros(len(T))

    def jacobian(
        self,
        Jv: np.ndarray,
        Jw: np.ndarray,
        F: np.ndarray,
        T: np.ndarray,
        weights: tuple[float, float],
    ) -> np.ndarray:
        return weights[0] * Jv

    def within(self, pos: np.ndarray, ang: np.ndarray, ptol: float, atol: float) -> np.ndarray:
        return pos <= ptol


class AimTask(Task):
    """The tool axis line must pass through the target's position, in front of the tip
    (inspection). ``position_error``: distance of the point from the axis line;
    ``angle_error``: angle between the axis and the direction from the tip to the point;
    ``standoff``: the signed distance from the tip to the point along the axis, mm."""

    name = "aim"
    rows = 2
    reaches_point = False
    table_seeded = False

    def residual(self, F: np.ndarray, T: np.ndarray, weights: tuple[float, float]) -> Errors:
        # The rotation vector that takes the tool axis to the direction of the point. Its
        # size is pi for a point straight behind the tip, so that is no solution.
        d = T[:, :3, 3] - F[:, :3, 3]
        dist = np.linalg.norm(d, axis=-1)
        ang, ex, ey = _turn(F, d)
        r = weights[1] * np.stack([ex, ey], axis=-1)
        return r, dist * np.sin(np.minimum(ang, np.pi / 2)) + (ang > np.pi / 2) * dist, ang

    def jacobian(
        self,
        Jv: np.ndarray,
        Jw: np.ndarray,
        F: np.ndarray,
        T: np.ndarray,
        weights: tuple[float, float],
    ) -> np.ndarray:
        # Aim needs the exact derivative: the first-order one, valid near the solution only,
        # gives no descent from a start that looks away from the point (17% of cold starts).
        # r = f(theta) (-a_y, a_x) with a = R^T d/|d| the point's direction in the tool
        # frame, theta its angle from z and f = theta / sin(theta) (the rotation vector that
        # turns z onto it, in tool x-y). Its derivative: da = R^T ([d^] omega - P v / |d|)
        # with P = I - d^ d^T; see :func:`_direction_rows` for the rest.
        R = F[:, :3, :3]
        d = T[:, :3, 3] - F[:, :3, 3]
        dist = np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
        dh = d / dist[:, None]
        cross = np.cross(dh[:, :, None], Jw, axisa=1, axisb=1, axisc=1)
        proj = Jv - dh[:, :, None] * np.einsum("ki,kin->kn", dh, Jv)[:, None, :]
        A = np.swapaxes(R, -1, -2) @ (cross - proj / dist[:, None, None])
        return weights[1] * _direction_rows(R, dh, A)

    def errors(self, F: np.ndarray, T: np.ndarray) -> Errors:
        z = F[..., :3, 2]
        d = T[..., :3, 3] - F[..., :3, 3]
        standoff = np.sum(d * z, axis=-1)
        perp = np.linalg.norm(d - standoff[..., None] * z, axis=-1)
        ang = np.where(np.all(d == 0.0, axis=-1), 0.0, angle_between(z, d))
        return perp, ang, standoff

    def features(self, T: np.ndarray, scale: float) -> np.ndarray:
        raise NotImplementedError("aim is not seeded from the table")

    def arc_axis(self, rel: np.ndarray, Tee: np.ndarray, chain_mm: float) -> np.ndarray:
        # Point the tip axis from about mid-chain at the target.
        p = rel[:, :3, 3]
        return _spherical(np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2] - 0.5 * chain_mm), p)


#: The tasks by name.
TASKS: dict[str, Task] = {t.name: t for t in (PoseTask(), AxisTask(), PositionTask(), AimTask())}


def _spherical(theta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Unit axes ``(k, 3)`` at polar angle ``theta (k,)`` in the azimuth of ``p (k, 3)``."""
    delta = np.arctan2(p[:, 1], p[:, 0])
    return np.stack(
        [np.sin(theta) * np.cos(delta), np.sin(theta) * np.sin(delta), np.cos(theta)], -1
    )


def _turn(F: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotation vector that turns the tool axis of ``F (k, 4, 4)`` onto the direction of
    ``v (k, 3)``: its angle (rad) and its tool-x and tool-y components, ``(k,)`` each.
    Antiparallel: any perpendicular axis will do (tool x)."""
    z = F[:, :3, 2]
    cr = kin.cross3(z, v)
    sn = np.linalg.norm(cr, axis=-1)
    ang = np.arctan2(sn, np.sum(z * v, axis=-1))
    axis = np.where(sn[:, None] > 0, cr / np.where(sn > 0, sn, 1.0)[:, None], F[:, :3, 0])
    er = ang[:, None] * axis
    ex = np.sum(F[:, :3, 0] * er, axis=-1)
    ey = np.sum(F[:, :3, 1] * er, axis=-1)
    return ang, ex, ey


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
