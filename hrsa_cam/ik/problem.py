"""The IK problem: validated inputs, the flat batch the solvers iterate on, joint-limit
projection, and the finish (joints from the iterate, honest errors from an independent FK).

Every solver works in the bending vector ``w = (u1, v1, u2, v2, u3, v3)`` (see
:mod:`hrsa_cam.kinematics`), where the section transform is smooth through a straight section
and the ``|qb| <= pi/2`` limit is a disc; narrower limits are iterated in joints (``coords="q"``).
The returned errors are never the solver's residual: :func:`make_result` takes them from an
independent :func:`hrsa_cam.kinematics.forward` of the returned joints and decides ``success``
from them.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import kinematics as kin
from ..constants import DEFAULT_JOINT_LIMITS_RAD
from ..exceptions import InputError, NonFiniteError, NotRigidError, ShapeError
from .result import IKResult, IKStatus
from .tasks import TASKS, Task

ArrayLike = np.typing.ArrayLike

__all__ = [
    "RIGID_TOL",
    "Problem",
    "check_limits",
    "check_targets",
    "disc_radius",
    "finish",
    "make_result",
    "native_to_w",
    "project_limits",
    "setup",
    "to_joints",
]

#: Orthonormality tolerance for target rotations (``|R^T R - I|`` entries), dimensionless.
RIGID_TOL: float = 1e-6
#: Internal stopping point as a fraction of the user tolerance: the iteration runs on until
#: the errors are this far inside the tolerance, so that the independent FK check has margin.
_INNER_FRACTION = 1e-3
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


def check_limits(joint_limits: ArrayLike | None) -> np.ndarray:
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


# --------------------------------------------------------------------------- the problem


@dataclass(frozen=True)
class Problem:
    """A flat batch of targets and everything the iteration needs."""

    targets: np.ndarray  # (N, 4, 4) tool-frame targets
    task: Task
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
        return self.task.rows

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
            return project_limits(wf, self.limits, self.free)
        w = np.broadcast_to(self.w_held, (len(wf), 6)).copy()
        w[:, self.free] = wf
        return to_joints(w, self.limits, None)[:, self.free]

    def frame(self, xf: np.ndarray) -> np.ndarray:
        if self.coords == "w":
            F = kin.forward_bending(self.full(xf), self.lengths)
        else:
            F = kin.forward(self.full(xf), self.lengths)
        return F if self.identity_tool else F @ self.tool

    def frame_sections(self, xf: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`frame`, and (bending-vector coordinates) the section transforms it was built
        from, for :meth:`jacobian` at the same points (the same values, computed once)."""
        if self.coords != "w":
            return self.frame(xf), None
        T = kin.section_transforms(self.full(xf), self.lengths)
        F = T[..., 0, :, :] @ T[..., 1, :, :] @ T[..., 2, :, :]
        return (F if self.identity_tool else F @ self.tool), T

    def project(self, xf: np.ndarray) -> np.ndarray:
        if self.coords == "w":
            return project_limits(xf, self.limits, self.free)
        return np.clip(xf, self.limits[self.free, 0], self.limits[self.free, 1])

    @functools.cached_property
    def beyond_reach(self) -> np.ndarray:
        """``(N,)`` targets whose tool tip lies farther from the base than any configuration
        can put it (a chord is no longer than its arc): provably unreachable."""
        if not self.task.reaches_point:
            return np.zeros(len(self.targets), bool)
        reach = float(np.sum(self.lengths)) + float(np.linalg.norm(self.tool[:3, 3]))
        return np.linalg.norm(self.targets[:, :3, 3], axis=-1) > reach * (1 + 1e-9)

    @functools.cached_property
    def identity_tool(self) -> bool:
        return bool(np.all(self.tool == np.eye(4)))

    def residual(self, F: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Weighted residual ``r (k, m)`` and unweighted (pos, angle) errors for stopping."""
        return self.task.residual(F, self.targets[idx], self.weights)

    def jacobian(
        self, wf: np.ndarray, F: np.ndarray, idx: np.ndarray, sections: np.ndarray | None = None
    ) -> np.ndarray:
        """Weighted task Jacobian ``(k, m, n)`` of the residual's model (``r - J dw``);
        ``sections``: :meth:`frame_sections`'s transforms at ``wf``, if known."""
        if self.coords == "w":
            J = kin.bending_jacobian(self.full(wf), self.lengths, sections=sections)
        else:
            J = kin.jacobian(self.full(wf), self.lengths, method="exact")
        if self.n < 6:
            J = J[:, :, self.free]
        Jv, Jw = J[:, :3], J[:, 3:]
        if np.any(self.tool[:3, 3] != 0):
            lever = F[:, :3, 3] - _ee_origin(F, self.tool)  # tool tip relative to the EE origin
            # v_tool = v_ee + omega x lever = v_ee - lever x omega
            Jv = Jv - np.cross(lever[:, :, None], Jw, axisa=1, axisb=1, axisc=1)
        return self.task.jacobian(Jv, Jw, F, self.targets[idx], self.weights)

    def converged(self, pos: np.ndarray, ang: np.ndarray) -> np.ndarray:
        """The iteration's stopping test: the errors this far inside the tolerances."""
        return self.task.within(pos, ang, self.inner_pos, self.inner_ang)


def _ee_origin(F: np.ndarray, tool: np.ndarray) -> np.ndarray:
    """EE origin from tool frames ``F (k, 4, 4)``: ``F @ inv(tool)`` translation."""
    Rt, pt = tool[:3, :3], tool[:3, 3]
    # EE origin = p_F - R_ee pt, with R_ee = R_F Rt^T.
    return F[:, :3, 3] - F[:, :3, :3] @ (Rt.T @ pt)


# --------------------------------------------------------------------------- limits


def project_limits(wf: np.ndarray, limits: np.ndarray, free: np.ndarray) -> np.ndarray:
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
    best: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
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
    assert best is not None
    out[..., 0::2], out[..., 1::2] = best[1], best[2]
    return out


def to_joints(w: np.ndarray, limits: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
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


def disc_radius(limits: np.ndarray, free: np.ndarray) -> np.ndarray | None:
    """``(nsec,)`` limit radii when every free section's feasible set is a disc, else None."""
    secs = free[0::2] // 2
    lo_d, hi_d = limits[2 * secs, 0], limits[2 * secs, 1]
    lo_b, hi_b = limits[2 * secs + 1, 0], limits[2 * secs + 1, 1]
    if np.all((lo_d <= -np.pi / 2) & (hi_d >= np.pi / 2) & (lo_b == -hi_b)):
        return hi_b
    return None


def native_to_w(prob: Problem, xf: np.ndarray) -> np.ndarray:
    """Iteration coordinates ``(k, n)`` -> free bending vectors."""
    if prob.coords == "w":
        return xf
    return kin.to_bending_vector(prob.full(xf))[:, prob.free]


def setup(
    targets: ArrayLike,
    dof: int,
    lengths: ArrayLike,
    hold: ArrayLike | None,
    task: str,
    tool: ArrayLike | None,
    joint_limits: ArrayLike | None,
    position_tol: float,
    angle_tol: float,
    weights: Sequence[float] | None,
) -> tuple[Problem, tuple[int, ...], np.ndarray]:
    """Validate the inputs once: ``(problem, batch shape of the targets, hold (6,) rad)``.

    Raises:
        InputError: bad ``dof``, ``task``, targets, lengths, limits, ``hold``, tool,
            tolerances or weights (checked in that order).
    """
    dof = _check_dof(dof)
    if not isinstance(task, str) or task not in TASKS:
        raise InputError(
            f"expected 'pose', 'axis', 'position' or 'aim', got {task!r}", where="task"
        )
    T = check_targets(targets)
    L = kin.check_lengths(lengths)
    lim = check_limits(joint_limits)
    h = _check_hold(hold, lim, dof)
    tl = _check_tool(tool)
    for name, v in (("position_tol", position_tol), ("angle_tol", angle_tol)):
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"expected a finite tolerance >= 0, got {v!r}", where=name)
    batch = T.shape[:-2]
    free = np.arange(6 - dof, 6)
    w_held = kin.to_bending_vector(h)
    coords = "w"
    prob = Problem(
        targets=T.reshape(-1, 4, 4),
        task=TASKS[task],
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


def finish(
    prob: Problem,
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
        q = to_joints(w_all, prob.limits, reference if not path else None)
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
                    q[i : i + 1] = to_joints(w_all[i : i + 1], prob.limits, ref)
    else:
        q = np.clip(prob.full(wf), prob.limits[:, 0], prob.limits[:, 1])
    q[:, : 6 - dof] = h[: 6 - dof]  # held joints bit-for-bit, whatever the folding did
    stat = np.asarray(stat, bool) | prob.beyond_reach
    fail = np.where(
        stat,
        IKStatus.APPROXIMATE if approximate else IKStatus.OFF_REACHABLE_SET,
        IKStatus.NOT_CONVERGED,
    )
    return make_result(prob, q, fail, iters, batch, dof, method)


def make_result(
    prob: Problem,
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
    pos, ang, standoff = prob.task.errors(F, prob.targets)
    success = prob.task.within(pos, ang, prob.position_tol, prob.angle_tol)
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
        task=prob.task.name,
        dof=dof,
        method=method,
    )
