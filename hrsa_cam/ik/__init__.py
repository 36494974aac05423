"""Inverse kinematics of stage 4: exact, batched, robust solvers, and the paper's.

:func:`solve` and :func:`solve_path` validate their inputs once (:func:`.problem.setup`) and
dispatch on ``method``: ``"exact"`` (:mod:`.exact`, :mod:`.path`) or ``"paper"``
(:mod:`.paper`, Sec. 3.4 of the paper as written). The returned errors are never the
solver's residual: they come from an independent :func:`hrsa_cam.kinematics.forward` of the
returned joints, and ``success`` is decided from them.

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

from collections.abc import Sequence
from typing import Literal

import numpy as np

from ..constants import DEFAULT_LENGTHS_MM, IK_ANGLE_TOL_RAD, IK_POSITION_TOL_MM
from ..exceptions import InputError, ShapeError
from . import exact, paper, path
from .exact import RESTART_RNG_SEED
from .problem import RIGID_TOL, check_targets, setup
from .result import IKResult, IKStatus
from .tasks import TaskName

ArrayLike = np.typing.ArrayLike
Method = Literal["exact", "paper"]

__all__ = [
    "RESTART_RNG_SEED",
    "RIGID_TOL",
    "IKResult",
    "IKStatus",
    "Method",
    "TaskName",
    "check_targets",
    "solve",
    "solve_path",
]


def _check_method(method: str) -> None:
    if method not in ("exact", "paper"):
        raise InputError(f"expected 'exact' or 'paper', got {method!r}", where="method")


def _check_path(batch: tuple[int, ...]) -> None:
    if len(batch) != 1:
        raise ShapeError(f"expected (N, 4, 4) path targets, got {(*batch, 4, 4)}", where="targets")


def solve(
    targets: ArrayLike,
    dof: int = 6,
    *,
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    hold: ArrayLike | None = None,
    seed: ArrayLike | None = None,
    task: TaskName = "pose",
    method: Method = "exact",
    tool: ArrayLike | None = None,
    joint_limits: ArrayLike | None = None,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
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
        method: ``"exact"`` (:mod:`.exact`) or ``"paper"`` (:mod:`.paper`; no ``"aim"``,
            ``restarts`` and ``weights`` unused).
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
    _check_method(method)
    if method == "paper":
        paper.check_task(task)
        weights = None
    prob, batch, h = setup(
        targets, dof, lengths, hold, task, tool, joint_limits, position_tol, angle_tol, weights
    )
    if method == "paper":
        return paper.solve(prob, batch, h, int(dof), seed, max_iter)
    return exact.solve(prob, batch, h, dof, seed, restarts, max_iter)


def solve_path(
    targets: ArrayLike,
    dof: int = 6,
    *,
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    hold: ArrayLike | None = None,
    seed: ArrayLike | None = None,
    task: TaskName = "pose",
    method: Method = "exact",
    tool: ArrayLike | None = None,
    joint_limits: ArrayLike | None = None,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
    max_iter: int = 60,
    restarts: int | None = None,
    weights: Sequence[float] | None = None,
    q_start: ArrayLike | None = None,
    jump_tol: float = 0.01,
) -> IKResult:
    """IK along an ordered tool path, continuous from point to point (:mod:`.path`).

    Each point starts from its predecessor's solution (extrapolated along the path), so the
    solutions follow one branch; chunks of points are solved batched and accepted up to the
    first point that failed or jumped, which is then solved alone from its predecessor (and
    cold, if that fails). Joints are folded with the predecessor as reference, so a straight
    section or the ``qd = +-pi/2`` edge shows no jump of ``qd``; ``IKResult.w`` (bending
    vectors) is continuous regardless. With ``method="paper"``: Eq. 38 from point to point
    at 6 DoF, the closed forms at 2 and 4.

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
    _check_method(method)
    start = q_start if q_start is not None else seed
    if method == "paper":
        # The paper's path checks the targets' shape before the task and the rest.
        _check_path(check_targets(targets).shape[:-2])
        paper.check_task(task)
        weights = None
    prob, batch, h = setup(
        targets, dof, lengths, hold, task, tool, joint_limits, position_tol, angle_tol, weights
    )
    _check_path(batch)
    if method == "paper":
        return paper.solve_path(prob, batch, h, int(dof), start, max_iter)
    return path.solve_path(prob, batch, h, dof, start, restarts, max_iter, jump_tol)
