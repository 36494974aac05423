"""The strategy planner: for each operation, the fewest moving sections that do the job.

For every operation the planner builds its tool path, then tries 2, then 4, then 6 DoF (up to the
confinement's ``max_dof``; or only the forced ``strategy``), and takes the first strategy under
which **every** point

- meets the tolerances, judged from an independent forward kinematics of the solved joints
  (``Robot.tool_pose``), never from the solver's own residual: tip position and tool axis for
  cutting points; for inspection, the aim angle (tool axis to the target) and the standoff
  range;
- stays within the joint limits (on the commanded joints, which the controller limits; the IK
  solves the actual joints within ``Robot.actual_joint_limits``);
- keeps the arm's body clear of the confinement (``Confinement.body_clearance``), at the point
  and along the rest-to-rest move that arrives at it (approach, retract, link and inspection
  moves are straight lines in bending-vector space in the time law; they are sampled there).
  The move from one operation to the next is not checked here.

Fewer moving sections is stiffer; the held sections come from the operation's ``hold_deg``.

Each rejected strategy records why, as counts of points by their first failing reason, in this
order: ``unreachable`` (the tip, or for inspection the aim, cannot be brought within tolerance),
``out_of_tolerance`` (the tip is there but the axis, or the standoff, is not), ``limit`` and
``collision``. When no strategy serves every point, the operation keeps the strategy that served
the most points (the higher DoF on a tie) as its best effort, with ``strategy_dof = None``; its
failing points are the ones :attr:`Plan.unserved` lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from . import ik
from . import kinematics as kin
from . import toolpath as tp_mod
from .exceptions import InputError
from .geometry import angle_between
from .job import Job, OperationSpec, Tolerances
from .kinds import PointKind
from .progress import ProgressFn
from .toolpath import ToolPath

__all__ = [
    "REASONS",
    "OperationPlan",
    "Plan",
    "plan_job",
    "plan_operation",
]

#: The IK tasks the planner asks for: tip and tool axis (cutting), or aim (inspection).
SolveTask = Literal["axis", "aim"]

#: Reasons a point rejects a strategy, in the order they are tested.
REASONS: tuple[str, ...] = ("unreachable", "out_of_tolerance", "limit", "collision")

#: Least-squares weights ``(per mm, per rad)`` for a strategy that cannot meet position and
#: axis together, tried in turn, each solve started from the previous one's joints. The first
#: (the solver's default, one radian like one mean section length) finds a good compromise;
#: the later ones shift the weight onto the position (it is the part's geometry; the axis has a
#: tolerance) while the iteration stays near that compromise. A single solve with the final
#: weights lands on the tip too, but wherever the axis happens to be: the axis term is too weak
#: to steer it. The position error the final weights leave is about
#: ``(w_angle / w_position)^2 * axis_error / lever`` (1e-7 mm for 0.2 rad on a 100 mm lever).
UNDERACTUATED_WEIGHTS: tuple[tuple[float, float] | None, ...] = (
    None,
    (1.0, 3.0),
    (1.0, 0.3),
    (1.0, 0.03),
    (1.0, 0.01),
)

#: Bend of the alternative starting poses tried when the default branch collides, rad.
ALT_START_BEND_RAD: float = 0.35

#: Above this many points, a strategy that is not the last candidate is first tried on a
#: screen of this many (in :data:`SCREEN_WINDOWS` runs of consecutive points). If any of them
#: is unreachable, out of tolerance or off limits, the strategy cannot serve every point and is
#: rejected with the screen's counts (``checked`` says how many points were solved); otherwise
#: the whole path is solved. It spares a 10,000-point raster two hopeless full solves.
SCREEN_POINTS: int = 256
SCREEN_WINDOWS: int = 8

#: Spacing bound of the clearance samples along point-to-point moves, mm of body travel, and
#: the most samples per move.
MOVE_SAMPLE_MM: float = 5.0
MOVE_SAMPLES_MAX: int = 24
#: Backbone points per section compared between a move's ends to size its sampling.
MOVE_BODY_POINTS: int = 11

#: Slack on the joint-limit test, rad: the solver returns joints inside the limits, but a limit
#: written in degrees converts to radians with a rounding error.
LIMIT_SLACK_RAD: float = 1e-12


@dataclass(frozen=True, eq=False)
class OperationPlan:
    """The planned joints of one operation and how well they do.

    Attributes:
        name, type: the operation's name and type.
        toolpath: its :class:`~hrsa_cam.toolpath.ToolPath`.
        strategy_dof: 2, 4 or 6; None if no strategy served every point.
        q: ``(N, 6)`` the arm's actual joints, rad: the chosen strategy's (or the best
            effort's). A program carries ``Robot.commanded_joints(q)``.
        achieved: ``(N, 4, 4)`` tool poses from an independent FK of ``q``, part coords.
        position_error: ``(N,)`` mm: tip to target; for inspect, the target's distance from the
            tool-axis line.
        axis_error: ``(N,)`` rad: tool axis to target axis; for inspect, the aim angle.
        clearance: ``(N,)`` mm, body clearance (``>= 0`` is clear; ``inf`` with no keep-outs),
            at the point and along the point-to-point move that arrives at it (approach,
            retract, link, inspection moves: straight lines in bending-vector space).
        ok: ``(N,)`` bool: within tolerance, in limits and clear.
        rejected: per strategy tried and rejected, counts ``{reason: points}`` (:data:`REASONS`)
            and ``checked``: the points solved (all, or a screen of :data:`SCREEN_POINTS`).
        tolerances: the operation's tolerances (job values with its overrides).
        standoff: ``(N,)`` mm along the tool axis to the target for inspect points, NaN else.
        reason: ``(N,)`` index into :data:`REASONS` of each point's first failure, -1 if ok.
    """

    name: str
    type: str
    toolpath: ToolPath
    strategy_dof: int | None
    q: np.ndarray
    achieved: np.ndarray
    position_error: np.ndarray
    axis_error: np.ndarray
    clearance: np.ndarray
    ok: np.ndarray
    rejected: dict[int, dict[str, int]]
    tolerances: Tolerances | None = None
    standoff: np.ndarray | None = None
    reason: np.ndarray | None = None
    dof_tried: tuple[int, ...] = field(default=())

    @property
    def unserved(self) -> np.ndarray:
        """Indices of the points that are not ok."""
        return np.flatnonzero(~self.ok)


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned job: one :class:`OperationPlan` per operation, in order."""

    job: Job
    operations: list[OperationPlan]
    within_tolerance: bool

    @property
    def unserved(self) -> list[tuple[str, int]]:
        """``(operation, index)`` of every point no strategy served."""
        return [(op.name, int(i)) for op in self.operations for i in op.unserved]


@dataclass(frozen=True, eq=False)
class _Attempt:
    dof: int
    q: np.ndarray
    achieved: np.ndarray
    position_error: np.ndarray
    axis_error: np.ndarray
    standoff: np.ndarray
    clearance: np.ndarray
    reason: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.reason < 0

    def counts(self) -> dict[str, int]:
        out = {r: int(np.count_nonzero(self.reason == i)) for i, r in enumerate(REASONS)}
        out["checked"] = len(self.reason)
        return out


def _solve(
    targets: np.ndarray,
    dof: int,
    job: Job,
    hold: np.ndarray,
    *,
    task: SolveTask,
    position_tol: float,
    angle_tol: float,
    continuation: bool = False,
    seed: np.ndarray | None = None,
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Joints ``(N, 6)`` for stage-frame tool targets ``(N, 4, 4)``.

    Without ``seed`` the targets are a path: ``ik.solve_path`` from ``start`` (default
    ``hold``; the held joints are ``hold``'s either way), so consecutive
    points stay on one branch. With ``seed (N, 6)`` each point starts from its own seed. With
    ``continuation`` (a strategy with fewer DoF than the task needs), the solve then runs on
    through :data:`UNDERACTUATED_WEIGHTS`, each stage seeded with the previous joints.
    ``task``, ``position_tol`` (mm) and ``angle_tol`` (rad) go to the IK as they are.
    """
    robot = job.robot
    if len(targets) == 0:
        return np.zeros((0, 6))
    first, *rest = UNDERACTUATED_WEIGHTS if continuation else (None,)

    def run(
        seed_q: np.ndarray, weights: tuple[float, float] | None, restarts: int | None
    ) -> np.ndarray:
        return ik.solve(
            targets,
            dof,
            lengths=robot.lengths,
            hold=hold,
            seed=seed_q,
            task=task,
            tool=robot.tool,
            joint_limits=robot.actual_joint_limits,
            position_tol=position_tol,
            angle_tol=angle_tol,
            restarts=restarts,
            weights=weights,
        ).q

    if seed is None:
        q = ik.solve_path(
            targets,
            dof,
            lengths=robot.lengths,
            hold=hold,
            task=task,
            tool=robot.tool,
            joint_limits=robot.actual_joint_limits,
            position_tol=position_tol,
            angle_tol=angle_tol,
            weights=first,
            q_start=hold if start is None else start,
        ).q
    else:
        q = run(seed, first, None)
    for weights in rest:
        # Local refinement from each point's own joints: no restarts, so no branch changes.
        q = run(q, weights, 0)
    return q


def _solve_cut_path(
    tp: ToolPath,
    targets: np.ndarray,
    dof: int,
    job: Job,
    hold: np.ndarray,
    tol: Tolerances,
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Cut points along the path first; then each approach/retract point from the joints of
    the cut point it leads to or comes from (a short move off the surface, so a near start).

    Every point is an ``"axis"`` task at the operation's position tolerance and the path's
    tightest axis tolerance; fewer than 6 DoF run the :data:`UNDERACTUATED_WEIGHTS`.
    """
    cut = tp.kinds == PointKind.CUT
    q = np.zeros((len(tp), 6))
    angle_tol = float(tp.axis_tol.min()) if len(tp) else tol.axis_rad

    def solve(idx: np.ndarray | slice, **how: np.ndarray | None) -> np.ndarray:
        return _solve(
            targets[idx],
            dof,
            job,
            hold,
            task="axis",
            position_tol=tol.position_mm,
            angle_tol=angle_tol,
            continuation=dof < 6,
            **how,
        )

    if not np.any(cut) or np.all(cut):
        return solve(slice(None), start=start)
    q[cut] = solve(cut, start=start)
    idx = np.flatnonzero(~cut)
    cut_idx = np.flatnonzero(cut)
    # The neighbouring cut point in the same pass: the next for approach, the previous else.
    ahead = tp.kinds[idx] == PointKind.APPROACH
    pos = np.searchsorted(cut_idx, idx)
    nb = np.where(
        ahead, cut_idx[np.minimum(pos, len(cut_idx) - 1)], cut_idx[np.maximum(pos - 1, 0)]
    )
    same = tp.passes[nb] == tp.passes[idx]
    seeds = np.where(same[:, None], q[nb], hold)
    q[idx] = solve(idx, seed=seeds)
    return q


def _judge_cut(tp: ToolPath, q: np.ndarray, job: Job, tol: Tolerances, dof: int) -> _Attempt:
    robot = job.robot
    F = robot.tool_pose(q)
    pos = np.linalg.norm(F[:, :3, 3] - tp.positions, axis=1)
    ax = angle_between(F[:, :3, 2], tp.axes)
    far = pos > tol.position_mm
    off = ax > tp.axis_tol
    return _finish(tp, q, F, pos, ax, np.full(len(q), np.nan), far, off, job, dof)


def _aim_errors(F: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Miss distance (mm), aim angle (rad) and standoff (mm) of tool frames at points."""
    z = F[:, :3, 2]
    d = points - F[:, :3, 3]
    standoff = np.einsum("ni,ni->n", d, z)
    miss = np.linalg.norm(d - standoff[:, None] * z, axis=1)
    return miss, angle_between(z, d), standoff


def _standoff_range(tp: ToolPath) -> np.ndarray:
    """``(N, 2)`` standoff range of an inspection tool path, mm."""
    if tp.standoff_range is None:
        raise InputError("an inspection tool path needs its standoff_range")
    return tp.standoff_range


def _judge_inspect(tp: ToolPath, q: np.ndarray, job: Job, dof: int) -> _Attempt:
    F = job.robot.tool_pose(q)
    miss, aim, standoff = _aim_errors(F, tp.positions)
    lo, hi = _standoff_range(tp)[:, 0], _standoff_range(tp)[:, 1]
    far = aim > tp.axis_tol
    off = (standoff < lo) | (standoff > hi)
    return _finish(tp, q, F, miss, aim, standoff, far, off, job, dof)


def _finish(
    tp: ToolPath,
    q: np.ndarray,
    F: np.ndarray,
    pos: np.ndarray,
    ax: np.ndarray,
    standoff: np.ndarray,
    far: np.ndarray,
    off: np.ndarray,
    job: Job,
    dof: int,
) -> _Attempt:
    """Judge solved joints ``q (N, 6)`` with tool frames ``F (N, 4, 4)``: errors ``pos`` (mm)
    and ``ax`` (rad), ``standoff`` (mm, NaN off inspection), and the first two reasons already
    decided (``far``: unreachable, ``off``: out of tolerance, ``(N,)`` bool); limits and
    clearance (at the points, then along the moves) are tested here."""
    robot = job.robot
    limit = ~robot.commanded_within_limits(q, tol=LIMIT_SLACK_RAD)
    reason = np.full(len(q), -1, dtype=np.int8)
    for i, bad in enumerate((far, off, limit)):
        reason = np.where((reason < 0) & bad, i, reason).astype(np.int8)
    # Clearance is the expensive check (distance queries along the body): only where nothing
    # else has failed. The rest stay NaN until a plan reports them (see _fill_clearance).
    clearance = np.full(len(q), np.nan)
    need = reason < 0
    if np.any(need):
        clearance[need] = job.confinement.body_clearance(
            robot, q[need], tp.touching[need]
        ).clearance
    collide = need & ~(clearance >= 0.0)
    reason[collide] = REASONS.index("collision")
    move = _move_clearance(tp, q, reason, job)
    clearance = np.fmin(clearance, move)
    reason[(reason < 0) & (move < 0)] = REASONS.index("collision")
    return _Attempt(dof, q, F, pos, ax, standoff, clearance, reason)


def _move_clearance(tp: ToolPath, q: np.ndarray, reason: np.ndarray, job: Job) -> np.ndarray:
    """Body clearance along the point-to-point moves, charged to the point each move reaches.

    Approach, retract, link and inspection moves run on straight lines in bending-vector
    coordinates (the time law's rest-to-rest moves), so their clearance is sampled on that line,
    about every ``MOVE_SAMPLE_MM / 2`` of body travel between the ends. This is a sampled check,
    not a certified one like the clearance at the points. Moves within a cutting pass follow the
    cut points and are not moves in this sense. Only moves whose two ends passed every other
    check are sampled. Returns ``(N,)`` mm, ``+inf`` where no move arrives or nothing was
    sampled.
    """
    out = np.full(len(q), np.inf)
    if len(q) < 2 or not job.confinement.keep_outs:
        return out
    kinds, passes = tp.kinds, tp.passes
    cut = kinds == PointKind.CUT
    within_pass = cut[:-1] & cut[1:] & (passes[:-1] == passes[1:])
    ends_ok = (reason[:-1] < 0) & (reason[1:] < 0)
    moves = np.flatnonzero(~within_pass & ends_ok)
    if len(moves) == 0:
        return out
    w = kin.to_bending_vector(q)
    dw = w[moves + 1] - w[moves]
    # Samples by how far the body moves between the two ends (backbone points compared), with
    # a factor for the bulge of the straight line in w between them. A bound from |dw| alone
    # is 10-20 times larger on real moves, where the sections trade bends.
    ends = np.unique(np.r_[moves, moves + 1])
    pts = np.zeros((len(q), 3 * MOVE_BODY_POINTS, 3))
    pts[ends] = kin.backbone(q[ends], job.robot.lengths, MOVE_BODY_POINTS).points.reshape(
        len(ends), -1, 3
    )
    travel = np.linalg.norm(pts[moves + 1] - pts[moves], axis=2).max(axis=1)
    n = np.clip(np.ceil(2.0 * travel / MOVE_SAMPLE_MM), 1, MOVE_SAMPLES_MAX).astype(int)
    which = np.repeat(np.arange(len(moves)), n)
    k = np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n)
    t = (k + 1) / (n[which] + 1)
    ws = w[moves][which] + t[:, None] * dw[which]
    qs = kin.from_bending_vector(ws, reference=q[moves][which])
    # The tool may touch where the move starts or ends on the surface.
    touch = tp.touching[moves][which] | tp.touching[moves + 1][which]
    c = job.confinement.body_clearance(job.robot, qs, touch).clearance
    worst = np.full(len(moves), np.inf)
    np.minimum.at(worst, which, c)
    out[moves + 1] = worst
    return out


def _fill_clearance(att: _Attempt, tp: ToolPath, job: Job) -> np.ndarray:
    """The attempt's clearance with the points skipped in :func:`_finish` computed too."""
    out = att.clearance.copy()
    todo = np.isnan(out)
    if np.any(todo):
        out[todo] = job.confinement.body_clearance(
            job.robot, att.q[todo], tp.touching[todo]
        ).clearance
    return out


def _attempt(
    tp: ToolPath,
    op: OperationSpec,
    job: Job,
    tol: Tolerances,
    dof: int,
    start: np.ndarray | None = None,
) -> _Attempt:
    """Solve and judge every point of ``tp`` with ``dof`` moving joints, the path's solve
    starting from ``start`` (default: the operation's hold pose)."""
    hold = job.hold(op)
    if op.type != "inspect":
        targets = job.robot.to_stage_frame(tp.poses())
        q = _solve_cut_path(tp, targets, dof, job, hold, tol, start=start)
        return _judge_cut(tp, q, job, tol, dof)
    return _attempt_inspect(tp, job, hold, tol, dof, start)


def _attempt_inspect(
    tp: ToolPath,
    job: Job,
    hold: np.ndarray,
    tol: Tolerances,
    dof: int,
    start: np.ndarray | None,
) -> _Attempt:
    """:func:`_attempt` for inspection stations."""
    robot = job.robot
    # Inspection: first aim at each target; where that leaves the standoff out of range, put
    # the tip at mid-standoff on the nominal view axis and aim from there. Per point, keep the
    # first that passes (or the aim solution).
    aim_targets = robot.to_stage_frame(tp_mod.pose_frames(tp.positions, tp.axes))
    q_aim = _solve(
        aim_targets,
        dof,
        job,
        hold,
        start=start,
        task="aim",
        position_tol=tol.position_mm,
        angle_tol=float(tp.axis_tol.min()),
    )
    first = _judge_inspect(tp, q_aim, job, dof)
    redo = ~first.ok
    if not np.any(redo):
        return first
    standoff_range = _standoff_range(tp)
    mid = standoff_range.mean(axis=1)
    tips = tp.positions - mid[:, None] * tp.axes
    axis_targets = robot.to_stage_frame(tp_mod.pose_frames(tips[redo], tp.axes[redo]))
    q_axis = _solve(
        axis_targets,
        dof,
        job,
        hold,
        task="axis",
        position_tol=float(np.ptp(standoff_range[redo], axis=1).min()) / 2,
        angle_tol=float(tp.axis_tol.min()),
        continuation=dof < 6,
    )
    q = q_aim.copy()
    q[redo] = q_axis
    second = _judge_inspect(tp, q, job, dof)
    better = second.ok & ~first.ok
    q = np.where(better[:, None], q, q_aim)
    return _judge_inspect(tp, q, job, dof)


def _alternative_starts(hold: np.ndarray, dof: int) -> list[np.ndarray]:
    """Deterministic starting poses that bend the free sections other than the last one.

    The IK knows nothing of the keep-outs; where the arm is redundant (4 and 6 DoF), the branch
    a path's solve follows is set by its start. These starts bend sections 1-2 (6 DoF) or
    section 2 (4 DoF) by ``ALT_START_BEND_RAD`` in four directions, and for 6 DoF also into
    S-shapes, so that a collision of the default branch can be tried around.
    """
    if dof < 4:
        return []
    b = ALT_START_BEND_RAD
    out = []
    for qd in (0.0, np.pi / 2):
        for sign in (1.0, -1.0):
            s = hold.copy()
            if dof == 6:
                s[0:4] = (qd, sign * b, qd, sign * b)
                out.append(s.copy())
                s[0:4] = (qd, sign * b, qd, -sign * b)
            else:
                s[2:4] = (qd, sign * b)
            out.append(s)
    return out


def _avoid_collisions(
    att: _Attempt, tp: ToolPath, op: OperationSpec, job: Job, tol: Tolerances
) -> _Attempt:
    """If body collisions reject points, solve again from :func:`_alternative_starts` and keep
    the attempt that serves the most points (the first such on a tie)."""
    collision = REASONS.index("collision")
    if not np.any(att.reason == collision):
        return att
    best = att
    for start in _alternative_starts(job.hold(op), att.dof):
        alt = _attempt(tp, op, job, tol, att.dof, start=start)
        if np.count_nonzero(alt.ok) > np.count_nonzero(best.ok):
            best = alt
        if np.all(best.ok):
            break
    return best


def _screen_indices(n: int) -> np.ndarray:
    """:data:`SCREEN_WINDOWS` evenly spread runs of consecutive points, :data:`SCREEN_POINTS`
    in all: dense enough that a path solve over them behaves as over the whole path."""
    size = SCREEN_POINTS // SCREEN_WINDOWS
    starts = np.round(np.linspace(0, n - size, SCREEN_WINDOWS)).astype(int)
    return np.unique((starts[:, None] + np.arange(size)).ravel())


def _subpath(tp: ToolPath, idx: np.ndarray) -> ToolPath:
    """The points ``idx`` of a tool path, as a tool path."""
    return ToolPath(
        positions=tp.positions[idx],
        axes=tp.axes[idx],
        kinds=tp.kinds[idx],
        passes=tp.passes[idx],
        normals=tp.normals[idx],
        touching=tp.touching[idx],
        axis_tol=tp.axis_tol[idx],
        standoff_range=None if tp.standoff_range is None else tp.standoff_range[idx],
    )


def _strategies(op: OperationSpec, job: Job) -> tuple[int, ...]:
    """The DoF to try for ``op``, in order: 2, 4, 6 up to the cap, or the forced one."""
    cap = job.max_dof
    if op.strategy == "auto":
        return tuple(d for d in (2, 4, 6) if d <= cap)
    if int(op.strategy) > cap:
        raise InputError(
            f"strategy {op.strategy} exceeds confinement.max_dof {cap}",
            where=f"operations.{op.name}.strategy",
        )
    return (int(op.strategy),)


def plan_operation(
    job: Job,
    op: OperationSpec,
    toolpath: ToolPath | None = None,
    progress: ProgressFn | None = None,
    done: int = 0,
    total: int = 0,
) -> OperationPlan:
    """Plan one operation of ``job``: try its strategies in order, take the first that serves
    every point. ``progress(done, total, label)`` is called after each strategy tried."""
    tp = toolpath if toolpath is not None else tp_mod.build(op, job)
    tol = job.tolerances_for(op)
    tried: list[_Attempt] = []
    chosen: _Attempt | None = None
    dofs = _strategies(op, job)
    full: list[_Attempt] = []
    for k, dof in enumerate(dofs):
        if progress is not None:
            progress(done + k, total, f"{op.name}: {dof} DoF")
        if k < len(dofs) - 1 and len(tp) > SCREEN_POINTS:
            screen = _attempt(_subpath(tp, _screen_indices(len(tp))), op, job, tol, dof)
            # Collisions on the screen may come from joining the windows; only the other
            # reasons reject a strategy without the full solve.
            if np.any((screen.reason >= 0) & (screen.reason != REASONS.index("collision"))):
                tried.append(screen)
                continue
        att = _attempt(tp, op, job, tol, dof)
        att = _avoid_collisions(att, tp, op, job, tol)
        tried.append(att)
        full.append(att)
        if np.all(att.ok):
            chosen = att
            break
    if progress is not None:
        progress(done + len(dofs), total, f"{op.name}: done")
    if chosen is None:
        # Best effort: most points served, the higher DoF on a tie. The last strategy is
        # never screened, so there is always a full attempt.
        best = max(full, key=lambda a: (int(np.count_nonzero(a.ok)), a.dof))
    else:
        best = chosen
    rejected = {a.dof: a.counts() for a in tried if a is not chosen}
    return OperationPlan(
        name=op.name,
        type=op.type,
        toolpath=tp,
        strategy_dof=chosen.dof if chosen is not None else None,
        q=best.q,
        achieved=best.achieved,
        position_error=best.position_error,
        axis_error=best.axis_error,
        clearance=_fill_clearance(best, tp, job),
        ok=best.ok,
        rejected=rejected,
        tolerances=tol,
        standoff=best.standoff,
        reason=best.reason,
        dof_tried=tuple(a.dof for a in tried),
    )


def plan_job(job: Job, progress: ProgressFn | None = None) -> Plan:
    """Plan every operation of ``job`` in order (see the module docstring).

    Args:
        job: a loaded :class:`~hrsa_cam.job.Job`.
        progress: optional ``progress(done, total, label)``, counted in strategies tried.

    Returns:
        A :class:`Plan`; ``within_tolerance`` is True when every operation found a strategy
        that served every point.
    """
    total = sum(len(_strategies(op, job)) for op in job.operations)
    done = 0
    ops: list[OperationPlan] = []
    for op in job.operations:
        n = len(_strategies(op, job))
        ops.append(plan_operation(job, op, progress=progress, done=done, total=total))
        done += n
    within = all(op.strategy_dof is not None for op in ops)
    return Plan(job=job, operations=ops, within_tolerance=within)
