"""The paper's inverse kinematics (Sec. 3.4), as written, for reproduction and comparison.

- 2 DoF, Eqs. 21-26: ``qb3`` from the fourth-order Taylor quartic in ``Pz / S`` (Eq. 24), the
  root with the smallest ``|Pz/S - sin(qb)/qb|``; ``qd3`` by the ``Px = 0`` rule (Eqs. 25-26).
- 4 DoF, Eqs. 27-37: ``qd2`` by Case I (Eq. 28), ``phi = qb2 + qb3`` by Case II (Eqs. 29-30),
  ``alpha`` by the law of cosines (Eqs. 31-34), ``qb2 = kappa alpha`` with ``kappa`` from the
  Eq. 36 polynomial, ``qb3 = phi - qb2`` (Eq. 37) and ``qd3`` from Eqs. 18 and 26; the loop
  over the constraint ``c`` (Table I's values) keeps the ``c`` with the smallest maximum
  element error of the pose.
- 6 DoF, Eq. 38: resolved rate ``q += J^-1 v_e dt`` with the paper's Jacobian (Eqs. 40-51,
  :func:`hrsa_cam.kinematics.jacobian` with ``method="paper"``), ``v_e`` the pose error and
  ``dt`` the halving of 1 (or 0) that minimises the error.

Faithful, errors included: the paper's order of Eqs. 18/27 is corrected (docs/model-notes.md,
the order of Eqs. 18/27: the distal target is ``inverse(T_held) @ x_ef``), and where the
paper leaves a choice open it is stated below. The paper solves for the target pose; ``task``
only says how the result is judged (``"aim"`` is not a paper task). Every result gets honest
errors from an independent FK and a ``success`` flag, like :func:`hrsa_cam.ik.solve`; a
result outside tolerance has status ``APPROXIMATE`` (2 and 4 DoF) or ``NOT_CONVERGED``
(6 DoF).

Gaps filled (the paper is silent):

- Eq. 24's roots come in ``+-`` pairs with equal error; the sign is taken so that the bend
  points toward ``(Px, Py)`` along ``qd`` (otherwise half the workspace is unreachable).
- Eq. 35 gives ``alpha >= 0``; it takes the sign of ``phi`` (Eqs. 29-30's ``Px`` rule).
- Eq. 38 needs a start: ``seed``, or :data:`PAPER_START` (an all-straight start makes the
  paper's Jacobian singular).
- Joints are clipped into the limits after each step (the paper states the ranges only).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .. import kinematics as kin
from ..constants import DEFAULT_LENGTHS_MM, IK_ANGLE_TOL_RAD, IK_POSITION_TOL_MM
from ..exceptions import InputError
from ..geometry import rotvec
from .problem import Problem, check_limits, make_result
from .result import IKResult, IKStatus

ArrayLike = np.typing.ArrayLike

__all__ = [
    "PAPER_START",
    "TABLE_I",
    "check_task",
    "four_dof",
    "kappa_eq36",
    "resolved_rate",
    "solve",
    "solve_or_pinv",
    "solve_path",
    "two_dof",
]

#: Table I: constraint ``c = qb3 / qb2`` and the paper's ``kappa``.
TABLE_I: tuple[tuple[float, float], ...] = (
    (1.0, 1.0),
    (0.9, 1.0249),
    (0.8, 1.0512),
    (0.7, 1.0791),
    (0.6, 1.1086),
    (0.5, 1.1399),
    (0.4, 1.1732),
    (0.3, 1.2087),
    (0.2, 1.2464),
    (0.1, 1.2867),
    (-0.1, 1.3760),
    (-0.2, 1.4255),
    (-0.3, 1.4787),
    (-0.4, 1.5361),
    (-0.5, 1.5981),
    (-0.6, 1.6653),
    (-0.7, 1.7382),
    (-0.8, 1.8177),
    (-0.9, 1.9046),
    (-1.0, 2.0),
)

#: Start of the Eq. 38 iteration when no seed is given, rad: every section bent 0.3 rad.
PAPER_START: tuple[float, ...] = (0.0, 0.3, 0.0, 0.3, 0.0, 0.3)
#: The ``dt`` candidates of Eq. 38 ("a scalar that minimizes the error"): halvings from 1;
#: if none lowers the error, ``dt = 0`` (the iteration stays put).
_DT = tuple(0.5**k for k in range(11))


def kappa_eq36(c: ArrayLike) -> np.ndarray:
    """Eq. 36: ``kappa`` as a polynomial in the constraint ``c = qb3 / qb2``."""
    c = np.asarray(c, dtype=float)
    return 0.0183 * c**4 - 0.0555 * c**3 + 0.1518 * c**2 - 0.4441 * c + 1.3299


def _atan_rule(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Eqs. 25-26 (and 28): ``qd = 0`` if ``Px == 0``, else ``atan(Py / Px)``."""
    safe = np.where(px == 0.0, 1.0, px)
    return np.where(px == 0.0, 0.0, np.arctan(py / safe))


def two_dof(P: ArrayLike, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 21-26 for tip positions ``P (..., 3)`` relative to the section's base, mm.

    Returns ``(qd, qb)`` rad, ``(...)`` each. ``qb`` is the root of Eq. 24 (of the real ones)
    with the smallest ``|Pz/S - sin(qb)/qb|``; with no real root, the real part of the best.
    """
    P = np.asarray(P, dtype=float)
    ratio = P[..., 2] / length
    disc = np.sqrt((120.0 * ratio - 20.0).astype(complex))
    roots = []
    for x in (10.0 + disc, 10.0 - disc):
        r = np.sqrt(x)
        roots.extend([r, -r])
    R = np.stack(roots, axis=-1)  # (..., 4) complex
    real = np.abs(R.imag) < 1e-12
    qb_c = R.real
    err = np.abs(ratio[..., None] - np.sinc(qb_c / np.pi))
    err = np.where(real, err, err + 1e6)  # real roots first
    # Ties between +-qb: prefer the non-negative root, its sign is set below.
    err = err + 1e-15 * (qb_c < 0)
    qb = np.take_along_axis(qb_c, np.argmin(err, axis=-1)[..., None], axis=-1)[..., 0]
    qd = _atan_rule(P[..., 0], P[..., 1])
    toward = P[..., 0] * np.cos(qd) + P[..., 1] * np.sin(qd)
    qb = np.where(toward < 0, -np.abs(qb), np.abs(qb))
    return qd, qb


def four_dof(
    T_rel: ArrayLike,
    lengths: Sequence[float] | np.ndarray,
    c_values: Sequence[float] | None = None,
    kappa: str = "eq36",
) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 27-37 for targets ``T_rel (..., 4, 4)`` of section 3's tip relative to section 2's
    base.

    Args:
        lengths: ``(S2, S3)`` mm.
        c_values: the constraints tried in the loop; Table I's by default.
        kappa: ``"eq36"`` (the polynomial) or ``"table"`` (Table I's values, only for Table I's
            ``c``).

    Returns:
        ``(q (..., 4) as (qd2, qb2, qd3, qb3), c (...))``: the joints for the best ``c`` and
        that ``c``.
    """
    T = np.asarray(T_rel, dtype=float)
    S2, S3 = float(lengths[0]), float(lengths[1])
    if c_values is None:
        c_values = [c for c, _ in TABLE_I]
    table = dict(TABLE_I)
    P, a = T[..., :3, 3], T[..., :3, 2]
    px, py, pz = P[..., 0], P[..., 1], P[..., 2]
    qd2 = _atan_rule(px, py)  # Case I, Eq. 28
    acos_az = np.arccos(np.clip(a[..., 2], -1.0, 1.0))
    phi = np.where(px >= 0, acos_az, -acos_az)  # Case II, Eqs. 29-30
    v1 = S2  # Eq. 31
    v2 = np.linalg.norm(P, axis=-1)  # Eq. 32
    v3 = np.sqrt(px**2 + py**2 + (pz - S2) ** 2)  # Eq. 33
    cos_alpha = (v2**2 + v1**2 - v3**2) / (2.0 * v1 * np.where(v2 > 0, v2, 1.0))
    alpha = np.arccos(np.clip(cos_alpha, -1.0, 1.0)) * np.where(px >= 0, 1.0, -1.0)  # Eq. 34
    best_q = np.zeros((*px.shape, 4))
    best_err = np.full(px.shape, np.inf)
    best_c = np.zeros(px.shape)
    for c in c_values:
        k = kappa_eq36(c) if kappa == "eq36" else table[float(c)]
        qb2 = k * alpha  # Eq. 35
        qb3 = phi - qb2  # Eq. 37
        T2 = kin.section_transform(qd2, qb2, S2)
        rel3 = np.linalg.inv(T2) @ T  # Eq. 18, corrected order
        qd3 = _atan_rule(rel3[..., 0, 3], rel3[..., 1, 3])  # Eq. 26
        F = T2 @ kin.section_transform(qd3, qb3, S3)
        err = np.max(np.abs(F - T), axis=(-1, -2))
        take = err < best_err
        best_err = np.where(take, err, best_err)
        best_c = np.where(take, c, best_c)
        q = np.stack([qd2, qb2, qd3, qb3], axis=-1)
        best_q = np.where(take[..., None], q, best_q)
    return best_q, best_c


def _pose_error(F: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``(N, 6)``: position error (mm) and rotation vector of ``T_R F_R^T`` (rad)."""
    return np.concatenate(
        [T[:, :3, 3] - F[:, :3, 3], rotvec(T[:, :3, :3] @ np.swapaxes(F[:, :3, :3], -1, -2))],
        axis=1,
    )


def solve_or_pinv(J: np.ndarray, e: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(J, e[..., None])[..., 0]
    except np.linalg.LinAlgError:
        # A singular J^-1 (e.g. a straight section in the paper's model): least squares instead.
        return (np.linalg.pinv(J) @ e[..., None])[..., 0]


def resolved_rate(
    targets: ArrayLike,
    q0: ArrayLike,
    *,
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    joint_limits: ArrayLike | None = None,
    jacobian: kin.JacobianMethod = "paper",
    max_iter: int = 100,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 38 iterated to a pose, batched: ``q += J^-1(q) e dt`` until the error is within
    tolerance (``e`` the position error and rotation vector, ``dt`` the best of 1, 1/2, ...
    1/1024, or 0 if none lowers the error ``|e_p| + mean(S) |e_r|``).

    Args:
        targets: ``(N, 4, 4)`` end-effector targets. q0: ``(N, 6)`` or ``(6,)`` starts, rad.
        jacobian: ``"paper"`` (Eqs. 40-51) or ``"exact"``, for comparison.

    Returns:
        ``(q (N, 6), iterations (N,))``.
    """
    T = np.asarray(targets, dtype=float)
    L = kin.check_lengths(lengths)
    lim = check_limits(joint_limits)
    q = np.array(np.broadcast_to(np.asarray(q0, dtype=float), (len(T), 6)))
    iters = np.zeros(len(T), np.int32)
    act = np.arange(len(T))
    for _ in range(int(max_iter)):
        F = kin.forward(q[act], L)
        e = _pose_error(F, T[act])
        done = (np.linalg.norm(e[:, :3], axis=1) <= position_tol) & (
            np.linalg.norm(e[:, 3:], axis=1) <= angle_tol
        )
        act, e = act[~done], e[~done]
        if act.size == 0:
            break
        iters[act] += 1
        with np.errstate(all="ignore"):
            dq = solve_or_pinv(kin.jacobian(q[act], L, method=jacobian), e)
        # A (numerically) singular J^-1 gives no usable step: the iteration is stuck there.
        dq[~np.all(np.isfinite(dq), axis=1)] = 0.0
        best = q[act]
        best_n = np.linalg.norm(e[:, :3], axis=1) + np.mean(L) * np.linalg.norm(e[:, 3:], axis=1)
        for dt in _DT:
            qt = np.clip(q[act] + dt * dq, lim[:, 0], lim[:, 1])
            et = _pose_error(kin.forward(qt, L), T[act])
            nt = np.linalg.norm(et[:, :3], axis=1) + np.mean(L) * np.linalg.norm(et[:, 3:], axis=1)
            take = nt < best_n
            best[take], best_n[take] = qt[take], nt[take]
        q[act] = best
    return q, iters


def _ee_targets(prob: Problem) -> np.ndarray:
    """End-effector targets from the tool targets (the paper has no tool)."""
    return prob.targets @ np.linalg.inv(prob.tool)


def check_task(task: str) -> None:
    """The paper solves poses: ``"aim"`` is refused (before any other validation)."""
    if task == "aim":
        raise InputError(
            "the paper's methods solve poses; use method='exact' for aim", where="task"
        )


def solve(
    prob: Problem,
    batch: tuple[int, ...],
    h: np.ndarray,
    dof: int,
    seed: ArrayLike | None,
    max_iter: int,
) -> IKResult:
    """The paper's method for ``dof`` on a validated problem; the result as from
    :func:`hrsa_cam.ik.solve` (which has the arguments)."""
    Tee = _ee_targets(prob)
    N = len(Tee)
    L = prob.lengths
    if dof == 6:
        start = PAPER_START if seed is None else kin.check_joints(seed, "seed")
        start = np.broadcast_to(start, (*batch, 6)).reshape(N, 6)
        q, iters = resolved_rate(
            Tee,
            start,
            lengths=L,
            joint_limits=prob.limits,
            max_iter=max_iter,
            position_tol=prob.position_tol,
            angle_tol=prob.angle_tol,
        )
        fail = IKStatus.NOT_CONVERGED
    else:
        q, iters = _closed_form(prob, Tee, h, dof)
        fail = IKStatus.APPROXIMATE
    return make_result(prob, q, np.full(N, fail, np.int8), iters, batch, dof, "paper")


def _closed_form(
    prob: Problem, Tee: np.ndarray, h: np.ndarray, dof: int
) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 21-26 (2 DoF) or 27-37 (4 DoF) for end-effector targets ``Tee (N, 4, 4)``:
    ``(q (N, 6) clipped into the limits, held joints as ``h``, iterations (N,))``."""
    N, L = len(Tee), prob.lengths
    q = np.broadcast_to(h, (N, 6)).copy()
    nsec_held = (6 - dof) // 2
    Th = np.eye(4)
    for k in range(nsec_held):
        Th = Th @ kin.section_transform(h[2 * k], h[2 * k + 1], L[k])
    rel = np.linalg.inv(Th) @ Tee  # Eqs. 18/27 in the corrected order
    if dof == 2:
        qd, qb = two_dof(rel[:, :3, 3], L[2])
        q[:, 4], q[:, 5] = qd, qb
        iters = np.zeros(N, np.int32)
    else:
        q4, _c = four_dof(rel, L[1:])
        q[:, 2:] = q4
        iters = np.full(N, len(TABLE_I), np.int32)
    q = np.clip(q, prob.limits[:, 0], prob.limits[:, 1])
    q[:, : 6 - dof] = h[: 6 - dof]
    return q, iters


def solve_path(
    prob: Problem,
    batch: tuple[int, ...],
    h: np.ndarray,
    dof: int,
    q_start: ArrayLike | None,
    max_iter: int,
) -> IKResult:
    """The paper's methods along a validated ``(N,)`` path: at 6 DoF, Eq. 38 from point to
    point (each point's iteration starts from the previous answer, from ``q_start`` or
    :data:`PAPER_START` at first); at 2 and 4 DoF the closed forms, point by point."""
    if dof != 6:
        return solve(prob, batch, h, dof, None, max_iter)
    Tee = _ee_targets(prob)
    n = len(Tee)
    q = np.zeros((n, 6))
    iters = np.zeros(n, np.int32)
    prev = np.asarray(PAPER_START if q_start is None else kin.check_joints(q_start, "q_start"))
    for i in range(n):
        qi, it = resolved_rate(
            Tee[i : i + 1],
            prev,
            lengths=prob.lengths,
            joint_limits=prob.limits,
            max_iter=max_iter,
            position_tol=prob.position_tol,
            angle_tol=prob.angle_tol,
        )
        q[i], iters[i] = qi[0], it[0]
        prev = q[i]
    fail = np.full(n, IKStatus.NOT_CONVERGED, np.int8)
    return make_result(prob, q, fail, iters, batch, 6, "paper")
