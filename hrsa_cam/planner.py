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
  The move from one operation to the next is not checked here;
- and, for the strategy that serves every point, whose **motion between the points** is
  judged as the program will command it (:mod:`hrsa_cam.motion`): each cutting pass's spline
  in the bending vector, sampled 16 per interval, keeps the tip within
  ``(1 - CHORD_SAFETY) path_mm`` of the chord (the blocks use the rest), the axis within the
  points' tolerance of the slerped axis, the joints in their limits, the tool's solid out of
  the part (``gouge_mm``, less the blocks' share) and the body clear (a bound from the points,
  sampled where it does not clear); the moves are checked for gouge (and for the joint
  limits where these are not discs in ``w``). Branch changes are re-solved from a neighbour,
  else the pass is split there (:func:`_split_branch`: it ends at a point of the chord on one
  branch, retracts, links, approaches and starts again at the same point on the other, so no
  piece of the tool path is left uncut; :attr:`Plan.splits` lists them); failing intervals
  are refined with points on the chord, and so are moves that gouge or whose body collides
  between clear ends (waypoints on the straight line); what cannot be mended fails with the
  reason ``motion`` (a move's collision keeps ``collision``) and a line in
  :attr:`Plan.violations`.

Points that collide are mended where they fail (:func:`_repair_collisions`, issue 11): the
redundant strategies re-choose the joints in a window of the pass around each colliding point
(:func:`redundancy.repair_window`, windows of 4, 16 and 64 points each side), each window judged
again with the moves at its ends and kept only if it serves no fewer points and leaves no
branch change in its pass; a pass that still collides is served by
:func:`redundancy.serve_path` on a stretch around its colliding points first
(:data:`SERVE_STAGES`: 64 points, its branch carried through the rest of the pass by a path
solve where it does not join its neighbours; then 256 and 1,024 points joined to the joints at
their ends), judged the same way, and only where those fail whole (kept where it serves more
points, a branch switch inside the pass then split by the motion judge). The cost
grows with the failures, not with the path. Inspection, 2 DoF and paths of at most
:data:`SCREEN_POINTS` that still collide then re-solve the whole path from fixed starts.

Then the points whose body clearance is below ``confinement.clearance_goal_mm`` are moved
along the arm's free motion (:func:`_gain_clearance`, issue 11: the roll about the tool axis at
6 DoF, spread along the pass as a smooth ramp), judged like any joints and kept per stretch
only where no check fails and no clearance drops, before the motion between points is judged:
the program commands the moved joints. :attr:`OperationPlan.clearance_gained` says by how much.

Fewer moving sections is stiffer; the held sections come from the operation's ``hold_deg``.

Each rejected strategy records why, as counts of points by their first failing reason, in this
order: ``unreachable`` (the tip, or for inspection the aim, cannot be brought within tolerance),
``out_of_tolerance`` (the tip is there but the axis, or the standoff, is not), ``limit``,
``collision`` and ``motion`` (between this point and the next). When no strategy serves
every point, the operation keeps the strategy that served
the most points (the higher DoF on a tie) as its best effort, with ``strategy_dof = None``; its
failing points are the ones :attr:`Plan.unserved` lists.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from . import ik, motion, parallel, redundancy
from . import kinematics as kin
from . import toolpath as tp_mod
from .confinement import MeshKeepOut, portable
from .constants import CHORD_SAFETY
from .exceptions import InputError
from .geometry import angle_between
from .job import Job, OperationSpec, Tolerances
from .kinds import PointKind
from .progress import ProgressFn
from .tool import ToolSolid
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
REASONS: tuple[str, ...] = ("unreachable", "out_of_tolerance", "limit", "collision", "motion")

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
        pose_clearance: ``(N,)`` mm, the body clearance at the point's own joints.
        move_clearance: ``(N,)`` mm, the clearance along the move that arrives at the point,
            ``+inf`` where no move arrives (within a pass) or it was not sampled (an end
            failed another check). ``clearance`` is the smaller of the two.
        gouge_margin: ``(N,)`` mm, the tool's smallest margin from the part at the point and
            along the motion to the next point (and the move arriving at it; a pass's last
            point: the interval arriving at it); ``inf`` where not judged (no part), None for
            inspection.
        chord_deviation: ``(N,)`` mm, the largest tip distance from the chord to the next
            point of the pass along the commanded curve; NaN off passes.
        branch_switch, split, inserted: ``(N,)`` bool: the step to the next point changes
            branch (unmended); the pass ends at the point and starts again at the same
            position on another branch three points later (a retract, link and approach
            between); the point was inserted by the planner (not in the job's tool path).
        violations: one line per motion between points that could not be mended.
        splits: one line per split.
        clearance_gained: ``(N,)`` mm, how much the arm's free motion raised the point's
            ``pose_clearance`` (``confinement.clearance_goal_mm``; 0 where it did not move the
            point; may be negative at a point of a window whose least clearance rose), so
            ``pose_clearance - clearance_gained`` is the pose clearance before it; None where
            it was not run (inspection, fewer than 6 DoF, goal 0, nothing kept out).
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
    pose_clearance: np.ndarray | None = None
    move_clearance: np.ndarray | None = None
    gouge_margin: np.ndarray | None = None
    chord_deviation: np.ndarray | None = None
    branch_switch: np.ndarray | None = None
    split: np.ndarray | None = None
    inserted: np.ndarray | None = None
    violations: tuple[str, ...] = ()
    splits: tuple[str, ...] = ()
    clearance_gained: np.ndarray | None = None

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

    @property
    def violations(self) -> list[str]:
        """One line per motion between points that could not be mended, every operation."""
        return [v for op in self.operations for v in op.violations]

    @property
    def splits(self) -> list[str]:
        """One line per pass split at a branch change, every operation."""
        return [v for op in self.operations for v in op.splits]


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
    pose_clearance: np.ndarray | None = None
    move_clearance: np.ndarray | None = None
    tp: ToolPath | None = None
    extra: _MotionFacts | None = None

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
    restarts: int | None = None,
) -> np.ndarray:
    """Joints ``(N, 6)`` for stage-frame tool targets ``(N, 4, 4)``.

    Without ``seed`` the targets are a path: ``ik.solve_path`` from ``start`` (default
    ``hold``; the held joints are ``hold``'s either way), so consecutive
    points stay on one branch. With ``seed (N, 6)`` each point starts from its own seed. With
    ``continuation`` (a strategy with fewer DoF than the task needs), the solve then runs on
    through :data:`UNDERACTUATED_WEIGHTS`, each stage seeded with the previous joints.
    ``task``, ``position_tol`` (mm) and ``angle_tol`` (rad) go to the IK as they are;
    ``restarts`` to the seeded solve (0: local, from the seed only).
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
        q = run(seed, first, restarts)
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

    def solve(idx: np.ndarray | slice, **how: Any) -> np.ndarray:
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


def _judge_cut(
    tp: ToolPath, q: np.ndarray, job: Job, tol: Tolerances, dof: int, moves: bool = True
) -> _Attempt:
    robot = job.robot
    F = robot.tool_pose(q)
    pos = np.linalg.norm(F[:, :3, 3] - tp.positions, axis=1)
    ax = angle_between(F[:, :3, 2], tp.axes)
    far = pos > tol.position_mm
    off = ax > tp.axis_tol
    return _finish(tp, q, F, pos, ax, np.full(len(q), np.nan), far, off, job, dof, moves)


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
    moves: bool = True,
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
        clearance[need] = _body_clearance(job, q[need], tp.touching[need])
    collide = need & ~(clearance >= 0.0)
    reason[collide] = REASONS.index("collision")
    if not moves:
        return _Attempt(dof, q, F, pos, ax, standoff, clearance, reason)
    move = _move_clearance(tp, q, reason, job)
    pose = clearance
    # NaN (not computed yet) stays NaN, for _fill_clearance: fmin alone would turn it into the
    # move's +inf, and an unserved point would report an infinite clearance.
    clearance = np.where(np.isnan(pose), np.nan, np.fmin(pose, move))
    reason[(reason < 0) & (move < 0)] = REASONS.index("collision")
    reason[(reason < 0) & _move_limits(tp, q, reason, job)] = REASONS.index("limit")
    return _Attempt(dof, q, F, pos, ax, standoff, clearance, reason, pose, move)


#: Samples of a point-to-point move checked against joint limits that are not discs.
MOVE_LIMIT_SAMPLES: int = 64


def _move_limits(
    tp: ToolPath, q: np.ndarray, reason: np.ndarray, job: Job, only: np.ndarray | None = None
) -> np.ndarray:
    """``(N,)`` bool: the point-to-point move arriving at the point (a straight line in the
    commanded bending vector) leaves the joint limits, sampled at :data:`MOVE_LIMIT_SAMPLES`
    points. Only where the limits are not discs in ``w`` (:func:`motion.disc_only_limits`:
    a disc is convex, so the line stays in it between two ends in it); only moves whose two
    ends are not failed (``reason < 0``) and, with ``only (N,)``, that have an end there."""
    out = np.zeros(len(q), dtype=bool)
    if len(q) < 2 or motion.disc_only_limits(job.robot):
        return out
    moves = np.flatnonzero(~_within_pass(tp)[1:] & (reason[:-1] < 0) & (reason[1:] < 0))
    if only is not None:
        moves = moves[only[moves] | only[moves + 1]]
    if len(moves) == 0:
        return out
    w = kin.to_bending_vector(job.robot.commanded_joints(q))
    t = np.linspace(0.0, 1.0, MOVE_LIMIT_SAMPLES)
    ws = w[moves, None] + t[None, :, None] * (w[moves + 1] - w[moves])[:, None]
    inside = motion.within_limits_w(job.robot, ws.reshape(-1, 6)).reshape(len(moves), -1)
    out[moves + 1] = ~np.all(inside, axis=1)
    return out


def _move_clearance(
    tp: ToolPath, q: np.ndarray, reason: np.ndarray, job: Job, only: np.ndarray | None = None
) -> np.ndarray:
    """Body clearance along the point-to-point moves, charged to the point each move reaches.

    Approach, retract, link and inspection moves run on straight lines in bending-vector
    coordinates (the time law's rest-to-rest moves), so their clearance is sampled on that line,
    about every ``MOVE_SAMPLE_MM / 2`` of body travel between the ends. This is a sampled check,
    not a certified one like the clearance at the points. Moves within a cutting pass follow the
    cut points and are not moves in this sense. Only moves whose two ends passed every other
    check are sampled (with ``only (N,)``: only the moves with an end there). Returns ``(N,)``
    mm, ``+inf`` where no move arrives or nothing was sampled.
    """
    out = np.full(len(q), np.inf)
    if len(q) < 2 or not job.confinement.keep_outs:
        return out
    kinds, passes = tp.kinds, tp.passes
    cut = kinds == PointKind.CUT
    within_pass = cut[:-1] & cut[1:] & (passes[:-1] == passes[1:])
    ends_ok = (reason[:-1] < 0) & (reason[1:] < 0)
    if only is not None:
        ends_ok &= only[:-1] | only[1:]
    moves = np.flatnonzero(~within_pass & ends_ok)
    if len(moves) == 0:
        return out
    w = kin.to_bending_vector(q)
    dw = w[moves + 1] - w[moves]
    # Samples by how far the body moves between the two ends (backbone points compared), with
    # a factor for the bulge of the straight line in w between them. A bound from |dw| alone
    # is 10-20 times larger on real moves, where the sections trade bends.
    ends = np.unique(np.r_[moves, moves + 1])
    pts = kin.backbone(q[ends], job.robot.lengths, MOVE_BODY_POINTS).points.reshape(
        len(ends), -1, 3
    )  # only the moves' ends: a few of a long path's points
    a, b = np.searchsorted(ends, moves), np.searchsorted(ends, moves + 1)
    travel = np.linalg.norm(pts[b] - pts[a], axis=2).max(axis=1)
    n = np.clip(np.ceil(2.0 * travel / MOVE_SAMPLE_MM), 1, MOVE_SAMPLES_MAX).astype(int)
    which = np.repeat(np.arange(len(moves)), n)
    k = np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n)
    t = (k + 1) / (n[which] + 1)
    ws = w[moves][which] + t[:, None] * dw[which]
    qs = kin.from_bending_vector(ws, reference=q[moves][which])
    # The tool may touch where the move starts or ends on the surface.
    touch = tp.touching[moves][which] | tp.touching[moves + 1][which]
    c = _body_clearance(job, qs, touch)
    worst = np.full(len(moves), np.inf)
    np.minimum.at(worst, which, c)
    out[moves + 1] = worst
    return out


def _fill_clearance(att: _Attempt, tp: ToolPath, job: Job) -> np.ndarray:
    """The attempt's clearance with the points skipped in :func:`_finish` computed too."""
    out = att.clearance.copy()
    todo = np.isnan(out)
    if np.any(todo):
        out[todo] = _body_clearance(job, att.q[todo], tp.touching[todo])
    return out


#: Configurations per piece of the planner's body-clearance evaluations (the pieces that
#: ``plan_job(jobs=N)`` spreads over its processes). The search is per configuration, so the
#: size changes nothing but the overhead: a piece takes about 0.5 s on the blade.
CLEARANCE_PIECE: int = 2048


def _body_clearance(job: Job, q: np.ndarray, touching: np.ndarray) -> np.ndarray:
    """``(N,)`` mm: ``job.confinement.body_clearance`` of ``q (N, 6)`` with ``touching (N,)``,
    in pieces of :data:`CLEARANCE_PIECE` configurations, in :func:`plan_job`'s pool when one is
    open for ``job`` (here otherwise)."""
    cuts = parallel.slices(len(q), CLEARANCE_PIECE)
    parts = _pool(job).map(_clearance_piece, [(q[c], touching[c]) for c in cuts])
    return np.concatenate(parts) if parts else np.zeros(0)


def _pool(job: Job) -> parallel.Pool:
    """The pool open for ``job`` (:func:`plan_job`'s, or the whole job's:
    :func:`hrsa_cam.pipeline.run_job`), or one that runs here. Its context is the job."""
    return parallel.active(job) or parallel.Pool(1, job)


def _clearance_piece(job: Job, piece: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """One piece of :func:`_body_clearance`: ``(q (M, 6), touching (M,))`` -> ``(M,)`` mm."""
    q, touching = piece
    return job.confinement.body_clearance(job.robot, q, touching).clearance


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


# --------------------------------------------------------------------------- the motion

#: Rounds of mending the motion between points (re-solve on one branch, then refine).
MEND_ROUNDS: int = 3
#: Most points inserted into one interval in one round.
MAX_INSERT: int = 8
#: A joint step (bending vector per mm of tip) this many times the pass's median is a branch
#: change, if it is also above :data:`JUMP_MIN_RAD_MM`.
JUMP_FACTOR: float = 4.0
JUMP_MIN_RAD_MM: float = 0.02
JUMP_WINDOW: int = 7
#: Points inserted per round into a point-to-point move that gouges (its bow in the tool's
#: path falls with the square of the move's length).
MOVE_INSERT: int = 3


@dataclass(frozen=True, eq=False)
class _MotionFacts:
    """Per point: the motion to the next point of its pass, and how the path was mended.

    chord: mm (NaN off passes); gouge: mm margin of the tool at the point and along that
    motion (inf: not judged); branch_switch: the step to the next point changes branch;
    inserted: the point was inserted by the planner (on a chord, or a split's retract,
    approach and restart); split: the pass ends at the point and starts again, after a retract,
    link and approach, at the same position on another branch; violations: one line per
    interval that could not be mended; splits: one line per split.
    """

    chord: np.ndarray
    gouge: np.ndarray
    branch_switch: np.ndarray
    inserted: np.ndarray
    split: np.ndarray
    violations: tuple[str, ...]
    splits: tuple[str, ...] = ()


def _motion_spec(job: Job, tol: Tolerances) -> motion.MotionSpec:
    """What the operation's passes are judged against (see :class:`motion.MotionSpec`)."""
    gouge = float(tol.gouge_mm)  # Tolerances.from_spec resolved the default (path_mm)
    return motion.MotionSpec(
        chord_mm=(1.0 - CHORD_SAFETY) * tol.path_mm,
        gouge_mm=gouge,
        curve_gouge_mm=max(gouge - CHORD_SAFETY * tol.path_mm, 0.0),
        # The blocks place themselves by the tip's deviation only (blocks.py): the curve gets
        # the whole axis tolerance (a share would refuse 4 DoF on the dome waterlines).
        axis_share=1.0,
        **_motion_parts(job),
    )


def _motion_parts(job: Job) -> dict[str, Any]:
    """The job's share of a :class:`motion.MotionSpec` (the same for every operation): the
    tool's sphere radius or solid, the part's distances and keep-out, the keep-outs."""
    tool = ToolSolid.from_job(job)
    sphere_only = tool.sphere_tip and (tool.length_mm <= 0 or tool.shank_radius_mm <= 0)
    radius = float(tool.radius_mm) if sphere_only and job.part is not None else None
    part_keep_out = next(
        (k for k in job.confinement.keep_outs if isinstance(k, MeshKeepOut) and k.mesh is job.part),
        None,
    )
    if part_keep_out is None and job.part is not None:
        part_keep_out = MeshKeepOut(job.part)
    return dict(
        tool_radius=radius,
        part=motion.PartDistance(job.part) if job.part is not None else None,
        confinement=job.confinement,
        tool=tool if job.part is not None else None,
        part_keep_out=part_keep_out,
    )


#: The fields of a :class:`motion.MotionSpec` an operation's tolerances set (the rest:
#: :func:`_motion_parts`); a motion piece sent to a worker carries these.
_SPEC_SCALARS = ("chord_mm", "gouge_mm", "curve_gouge_mm", "axis_share")

#: A worker's :func:`_motion_parts` of its job, built on its first motion piece: ``[(job,
#: parts)]`` (the job by identity; a worker serves one job).
_WORKER_PARTS: list[tuple[Job, dict[str, Any]]] = []


def _motion_mapper(job: Job, spec: motion.MotionSpec) -> motion.PieceMapper | None:
    """Runs :func:`motion.judge_passes`'s pieces in the job's pool when it has workers (the
    pieces are the same for any ``--jobs``; None: here)."""
    pool = _pool(job)
    if pool.jobs == 1:
        return None
    scalars = {name: getattr(spec, name) for name in _SPEC_SCALARS}

    def run(pieces: list[motion.JudgePiece]) -> list[motion.JudgedPiece]:
        if len(pieces) < 2:
            return [motion.judge_piece(spec, p) for p in pieces]
        return pool.map(_motion_piece, [(scalars, p) for p in pieces])

    return run


def _motion_piece(job: Job, item: tuple[dict[str, Any], motion.JudgePiece]) -> motion.JudgedPiece:
    """One piece of :func:`motion.judge_passes` in a worker (``job``: its portable job), the
    spec made of the operation's ``scalars`` and the worker's job."""
    scalars, piece = item
    if not _WORKER_PARTS or _WORKER_PARTS[0][0] is not job:
        _WORKER_PARTS[:] = [(job, _motion_parts(job))]
    return motion.judge_piece(motion.MotionSpec(**scalars, **_WORKER_PARTS[0][1]), piece)


def _branch_jumps(tp: ToolPath, q: np.ndarray, runs: list[np.ndarray]) -> np.ndarray:
    """``(N,)`` bool: the step from point ``i`` to the next of its pass is a branch change:
    its ``||dw|| / ||dp||`` (rad of bending vector per mm of tip) is :data:`JUMP_FACTOR`
    times the median of the :data:`JUMP_WINDOW` steps around it and above
    :data:`JUMP_MIN_RAD_MM` (a branch change is a spike; a stretch where the joints move fast
    near a singular pose is not)."""
    out = np.zeros(len(q), dtype=bool)
    w = kin.to_bending_vector(q)
    half = JUMP_WINDOW // 2
    for run in runs:
        dp = np.linalg.norm(np.diff(tp.positions[run], axis=0), axis=1)
        dw = np.linalg.norm(np.diff(w[run], axis=0), axis=1)
        ratio = dw / np.maximum(dp, 1e-9)
        padded = np.pad(ratio, half, mode="edge")
        local = np.median(np.lib.stride_tricks.sliding_window_view(padded, JUMP_WINDOW), axis=1)
        out[run[:-1]] = (ratio > JUMP_FACTOR * local) & (ratio > JUMP_MIN_RAD_MM) & (dp > 0)
    return out


def _describe(
    op_name: str,
    i: int,
    j: int,
    check: int,
    m: motion.MotionJudgement,
    spec: motion.MotionSpec,
    axis_tol: np.ndarray,
) -> str:
    """One line for an interval that could not be mended."""
    what = motion.MOTION_CHECKS[check]
    if what == "limit":
        txt = "the motion leaves the joint limits"
    elif what == "chord":
        txt = f"tip {m.chord[i]:.3f} mm from the chord (allowed {spec.chord_mm:.3f} mm)"
    elif what == "axis":
        allowed = np.degrees(spec.axis_share * min(axis_tol[i], axis_tol[j]))
        txt = (
            f"tool axis {np.degrees(m.axis[i]):.3f} deg from the interpolated axis "
            f"(allowed {allowed:.3f} deg)"
        )
    elif what == "gouge":
        txt = f"tool {-m.gouge[i]:.3f} mm inside the part (allowed {spec.curve_gouge_mm:.3f} mm)"
        if m.chord_gouge[i] < -spec.curve_gouge_mm:
            txt += f"; the tool path's own chord {-m.chord_gouge[i]:.3f} mm"
    else:
        txt = f"body {-m.clearance[i]:.3f} mm into a keep-out"
    return f"{op_name}: between points {i} and {j}: {txt}"


def _solve_cuts(
    targets: np.ndarray,
    dof: int,
    job: Job,
    hold: np.ndarray,
    tol: Tolerances,
    angle_tol: float,
    **how: Any,
) -> np.ndarray:
    """:func:`_solve` for cut targets at the operation's tolerances."""
    return _solve(
        targets,
        dof,
        job,
        hold,
        task="axis",
        position_tol=tol.position_mm,
        angle_tol=angle_tol,
        continuation=dof < 6,
        **how,
    )


def _with_points(att: _Attempt, idx: np.ndarray, sub: _Attempt) -> _Attempt:
    """``att`` with the points ``idx`` replaced by those of ``sub`` (same order)."""
    arrays = {}
    for name in ("q", "achieved", "position_error", "axis_error", "standoff", "clearance"):
        a = getattr(att, name).copy()
        a[idx] = getattr(sub, name)
        arrays[name] = a
    reason = att.reason.copy()
    reason[idx] = sub.reason
    for name, a_sub in _split_clearances(att, sub):
        a = getattr(att, name).copy()
        a[idx] = a_sub
        arrays[name] = a
    return _Attempt(att.dof, reason=reason, tp=att.tp, extra=att.extra, **arrays)


def _split_clearances(att: _Attempt, sub: _Attempt) -> list[tuple[str, np.ndarray]]:
    """``sub``'s pose and move clearances for the ones ``att`` carries: its own, or (a sub-attempt
    that sampled no moves) its clearance at the pose and no arriving move (``+inf``)."""
    out = []
    if att.pose_clearance is not None:
        out.append(("pose_clearance", _or(sub.pose_clearance, sub.clearance)))
    if att.move_clearance is not None:
        out.append(("move_clearance", _or(sub.move_clearance, np.full(len(sub.q), np.inf))))
    return out


def _or(a: np.ndarray | None, default: np.ndarray) -> np.ndarray:
    return default if a is None else a


def _inserted(att: _Attempt, at: np.ndarray, sub: _Attempt, tp: ToolPath) -> _Attempt:
    """``att`` with ``sub``'s points inserted before the indices ``at`` (``np.insert``)."""
    arrays = {
        name: np.insert(getattr(att, name), at, getattr(sub, name), axis=0)
        for name in ("q", "achieved", "position_error", "axis_error", "standoff", "clearance")
    }
    reason = np.insert(att.reason, at, sub.reason).astype(np.int8)
    for name, a_sub in _split_clearances(att, sub):
        arrays[name] = np.insert(getattr(att, name), at, a_sub, axis=0)
    return _Attempt(att.dof, reason=reason, tp=tp, extra=att.extra, **arrays)


def _resolve_branch(
    att: _Attempt,
    tp: ToolPath,
    job: Job,
    tol: Tolerances,
    hold: np.ndarray,
    run: np.ndarray,
    i: int,
) -> _Attempt | None:
    """Re-solve the points of ``run`` after the branch change at point ``i`` from ``q[i]``
    (forward), or those up to ``i`` from ``q[i + 1]`` backward; the first whose points all
    pass and stay on one branch, or None."""
    targets = job.robot.to_stage_frame(tp.poses())
    angle_tol = float(tp.axis_tol.min())
    k = int(np.searchsorted(run, i))
    for idx, start in ((run[k + 1 :], att.q[run[k]]), (run[: k + 1][::-1], att.q[run[k + 1]])):
        q = _solve_cuts(targets[idx], att.dof, job, hold, tol, angle_tol, start=start)
        sub = _judge_cut(_subpath(tp, idx), q, job, tol, att.dof, moves=False)
        if not np.all(sub.ok):
            continue
        trial = _with_points(att, idx, sub)
        if not np.any(_branch_jumps(tp, trial.q, [run])):
            return trial
    return None


#: Points on the chord between the two points of a branch change at which the pass may be
#: split (each solved on both branches).
SPLIT_POINTS: int = 8
#: Most rounds of mending added by splits (each split is judged, then mended, again).
SPLIT_ROUNDS: int = 3


@dataclass(frozen=True, eq=False)
class _Mended:
    """A mended path: the attempt, its tool path, the old indices before which points were
    inserted (``np.insert``), and the per-point masks of the new path (see :class:`_Mending`)."""

    att: _Attempt
    tp: ToolPath
    at: np.ndarray
    masks: dict[str, np.ndarray]


def _grown_masks(masks: dict[str, np.ndarray], at: np.ndarray) -> dict[str, np.ndarray]:
    """The masks with points inserted before the old indices ``at``: ``inserted`` there."""
    return {k: np.insert(v, at, k == "inserted") for k, v in masks.items()}


def _chain(
    att: _Attempt,
    chain: ToolPath,
    job: Job,
    tol: Tolerances,
    hold: np.ndarray,
    q_end: np.ndarray,
    forward: bool,
) -> tuple[np.ndarray, int]:
    """The points of ``chain`` (``K + 2``: a pass's point, ``K`` on the chord, the next point)
    solved along the chord on one branch from ``q_end`` (the first point's joints, forward;
    the last's, backward). Returns the joints ``(K + 2, 6)`` and the index of the farthest
    point reached from that end with every point on the way within tolerance, in limits,
    clear and without a branch change (the end itself when none is)."""
    n = len(chain)
    order = np.arange(1, n) if forward else np.arange(n - 2, -1, -1)
    targets = job.robot.to_stage_frame(chain.poses()[order])
    angle_tol = float(chain.axis_tol.min())
    q = np.empty((n, 6))
    q[0 if forward else n - 1] = q_end
    q[order] = _solve_cuts(targets, att.dof, job, hold, tol, angle_tol, start=q_end)
    ok = np.ones(n, dtype=bool)
    ok[order] = _judge_cut(_subpath(chain, order), q[order], job, tol, att.dof, False).ok
    jump = _branch_jumps(chain, q, [np.arange(n)])[:-1]  # step k -> k + 1
    if forward:
        good = ok & ~np.r_[False, jump]
        return q, (n - 1 if np.all(good) else int(np.argmin(good)) - 1)
    good = ok & ~np.r_[jump, False]
    return q, (0 if np.all(good) else n - int(np.argmin(good[::-1])))


def _split_branch(
    att: _Attempt, tp: ToolPath, op: OperationSpec, job: Job, tol: Tolerances, i: int
) -> tuple[_Attempt, ToolPath, int] | None:
    """Split the pass at the branch change between its points ``i`` and ``i + 1``, with no
    piece of tool path left uncut: :data:`SPLIT_POINTS` points on the chord are solved on the
    branch of each end (:func:`_chain`); where the two reach over each other, at one of the
    points ``p`` both reach (the ends included), the first pass ends at ``p`` on its branch,
    retracts to the standoff along the axis, links, approaches and starts again at ``p`` on
    the other branch (:func:`hrsa_cam.toolpath.split_pass`). The new points are judged at the
    points and along the new moves. Returns the attempt, the path and the index of ``p``'s
    first copy (the split point), or None where no such point is."""
    hold = job.hold(op)
    j, K = i + 1, SPLIT_POINTS
    t = np.arange(1, K + 1) / (K + 1)
    ends = _subpath(tp, np.array([i, j]))
    mid = _chord_points(tp, np.full(K, i), np.full(K, j), t)
    joined: dict[str, Any] = {
        f: np.concatenate([getattr(ends, f)[:1], getattr(mid, f), getattr(ends, f)[1:]])
        for f in _FIELDS
    }
    chain = ToolPath(**joined)
    qa, reach_a = _chain(att, chain, job, tol, hold, att.q[i], forward=True)
    qb, reach_b = _chain(att, chain, job, tol, hold, att.q[j], forward=False)
    if reach_b > reach_a:
        return None
    lo, hi = max(reach_b, 1), min(reach_a, K)  # a point inside the chord if there is one
    at = (lo + hi) // 2 if lo <= hi else (reach_a + reach_b) // 2
    cut_idx = np.r_[np.arange(1, at + 1), np.arange(at, K + 1)]
    cut_q = np.concatenate([qa[1 : at + 1], qb[at : K + 1]])
    standoff = float(op.standoff_mm or job.safe_standoff_mm)
    grown = tp_mod.split_pass(tp, j, _subpath(chain, cut_idx), at, standoff)
    new = np.arange(j, j + len(cut_idx) + 2)
    up = new[at : at + 2]  # the retract and the approach
    seeds = np.stack([qa[at], qb[at]])
    targets = job.robot.to_stage_frame(grown.poses()[up])
    # From the joints of the cut point they leave or reach: locally (on its branch) first,
    # then, where that fails, with restarts as the path's own retracts (_solve_cut_path).
    angle_tol = float(tp.axis_tol.min())
    q_up = _solve_cuts(targets, att.dof, job, hold, tol, angle_tol, seed=seeds, restarts=0)
    far = ~_judge_cut(_subpath(grown, up), q_up, job, tol, att.dof, moves=False).ok
    if np.any(far):
        q_up[far] = _solve_cuts(targets[far], att.dof, job, hold, tol, angle_tol, seed=seeds[far])
    q_new = np.concatenate([cut_q[:at], q_up, cut_q[at:]])
    sub = _judge_cut(_subpath(grown, new), q_new, job, tol, att.dof, moves=False)
    trial = _inserted(att, np.full(len(new), j), sub, grown)
    only = np.zeros(len(grown), dtype=bool)
    only[up] = True
    return _with_moves(trial, grown, job, only), grown, (int(new[at - 1]) if at else i)


def _with_moves(att: _Attempt, tp: ToolPath, job: Job, only: np.ndarray) -> _Attempt:
    """``att`` with the body clearance of the point-to-point moves that have an end in
    ``only (N,)`` judged again (:func:`_move_clearance`): the moves' arriving points get the
    new move clearance and lose or gain the reason ``collision`` by it (a point whose own pose
    is clear collided only in its arriving move)."""
    collision = np.int8(REASONS.index("collision"))
    pose = att.pose_clearance if att.pose_clearance is not None else att.clearance
    move_only = (att.reason == collision) & (pose >= 0.0)
    ends = np.where(move_only, -1, att.reason)
    move = _move_clearance(tp, att.q, ends, job, only)
    arrive = np.r_[False, only[1:] | only[:-1]]
    # sampled: a move (not a step inside a pass) whose two ends pass at their poses
    sampled = arrive & ~_within_pass(tp) & (ends < 0) & np.r_[False, ends[:-1] < 0]
    old = att.move_clearance if att.move_clearance is not None else np.full(len(tp), np.inf)
    move = np.where(arrive, move, old)
    reason = att.reason.copy()
    reason[sampled & move_only & (move >= 0.0)] = -1
    reason[arrive & (reason < 0) & (move < 0.0)] = collision
    limit = _move_limits(tp, att.q, reason, job, only)
    reason[arrive & (reason < 0) & limit] = np.int8(REASONS.index("limit"))
    clearance = np.where(np.isnan(pose), np.nan, np.fmin(pose, move))
    return replace(att, reason=reason, clearance=clearance, move_clearance=move)


def _split_jumps(
    att: _Attempt,
    tp: ToolPath,
    op: OperationSpec,
    job: Job,
    tol: Tolerances,
    jumps: list[int],
    masks: dict[str, np.ndarray],
) -> _Mended:
    """Each branch change ``jumps`` (the first point of its step) split where it can be
    (:func:`_split_branch`, from the last so that the earlier indices hold); the ones that
    cannot are marked ``unsplit`` (not tried again)."""
    at: list[np.ndarray] = []
    for i in sorted(jumps, reverse=True):
        done = _split_branch(att, tp, op, job, tol, i)
        if done is None:
            masks = {**masks, "unsplit": masks["unsplit"].copy()}
            masks["unsplit"][i] = True
            continue
        att, grown, end = done
        where = np.full(len(grown) - len(tp), i + 1)
        at.append(where)
        masks = _grown_masks(masks, where)
        masks["split"][end] = True
        tp = grown
    at_all = np.concatenate(at) if at else np.zeros(0, dtype=np.intp)
    return _Mended(att, tp, at_all, masks)


def _mend_jumps(
    st: _Mending, op: OperationSpec, job: Job, tol: Tolerances, todo: np.ndarray
) -> _Mended | None:
    """The first branch change ``todo`` of each pass re-solved (:func:`_resolve_branch`) or,
    where that fails, split (:func:`_split_jumps`); None where nothing changed."""
    hold = job.hold(op)
    att, tp = st.att, st.tp
    left = []
    for run in st.runs:
        at = np.flatnonzero(todo[run[:-1]])
        if len(at):
            trial = _resolve_branch(att, tp, job, tol, hold, run, int(run[at[0]]))
            if trial is not None:
                att = trial
            else:
                left.append(int(run[at[0]]))
    done = _split_jumps(att, tp, op, job, tol, left, st.masks)
    if att is st.att and not len(done.at):
        st.masks = done.masks  # the unsplit ones, not tried again
        return None
    return done


def _colliding_moves(att: _Attempt) -> np.ndarray:
    """``(N,)`` bool: the point fails only by its arriving move's body clearance (its pose is
    clear) and the point before it is clear at its pose too."""
    collision = REASONS.index("collision")
    pose = att.pose_clearance if att.pose_clearance is not None else att.clearance
    move = att.move_clearance if att.move_clearance is not None else np.full(len(pose), np.inf)
    pose_ok = att.ok | ((att.reason == collision) & (pose >= 0.0))
    out = (att.reason == collision) & (pose >= 0.0) & (move < 0.0) & np.roll(pose_ok, 1)
    out[0] = False
    return out


def _refined(
    st: _Mending,
    job: Job,
    tol: Tolerances,
    hold: np.ndarray,
    intervals: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> _Mended:
    """:func:`_refine` on the intervals ``(a, b, k)`` (sorted by ``b``), the moves at the new
    points judged again (:func:`_with_moves`)."""
    at = np.repeat(intervals[1], intervals[2])
    att, tp, _ = _refine(st.att, st.tp, job, tol, hold, intervals, st.masks["inserted"])
    masks = _grown_masks(st.masks, at)
    new = np.insert(np.zeros(len(st.tp), bool), at, True)
    return _Mended(_with_moves(att, tp, job, new), tp, at, masks)


def _mend_moves(
    st: _Mending, job: Job, tol: Tolerances, hold: np.ndarray, b: np.ndarray
) -> _Mended | None:
    """The moves arriving at the points ``b`` (their bodies collide between clear ends) with
    :data:`MOVE_INSERT` waypoints on their chords (:func:`_refined`), kept for the moves
    whose waypoints and arriving point then pass every check; the others are marked
    ``unmended`` (not tried again). None where none is mended."""
    k = np.full(len(b), MOVE_INSERT)
    trial = _refined(st, job, tol, hold, (b - 1, b, k))
    pos = _new_positions(trial.at, len(st.tp))[b]  # b in the new path
    ok = trial.att.ok
    mended = np.array([bool(np.all(ok[p - MOVE_INSERT : p + 1])) for p in pos.tolist()])
    if np.all(mended):
        return trial
    st.masks = {**st.masks, "unmended": st.masks["unmended"].copy()}
    st.masks["unmended"][b[~mended]] = True
    if not np.any(mended):
        return None
    keep = b[mended]
    return _refined(st, job, tol, hold, (keep - 1, keep, k[mended]))


def _refine_counts(
    m: motion.MotionJudgement, bad: np.ndarray, spec: motion.MotionSpec
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intervals ``(a, b, k)`` of the ``bad (N,)`` pass intervals: chord failures get
    ``ceil(sqrt(chord / allowed)) - 1`` points (the deviation falls with the square of the
    spacing), the others one, at most :data:`MAX_INSERT`."""
    a = np.flatnonzero(bad)
    chord = m.fail[a] == motion.MOTION_CHECKS.index("chord")
    ratio = np.where(chord, np.nan_to_num(m.chord[a], nan=1.0) / spec.chord_mm, 1.0)
    k = np.clip(np.ceil(np.sqrt(ratio)) - 1, 1, MAX_INSERT).astype(int)
    return a, m.end[a], k


def _refine(
    att: _Attempt,
    tp: ToolPath,
    job: Job,
    tol: Tolerances,
    hold: np.ndarray,
    intervals: tuple[np.ndarray, np.ndarray, np.ndarray],
    inserted: np.ndarray,
) -> tuple[_Attempt, ToolPath, np.ndarray]:
    """Insert ``k`` points evenly on the chord of each interval ``(a, b, k)`` (positions
    linear, axes slerped; the kind and pass of the interval's non-cut end, CUT inside a
    pass), solve them locally from the bending vector interpolated between the two ends (no
    restarts: no branch change), judge them, and return the attempt, tool path and
    ``inserted`` mask with the new points in place (before ``b``)."""
    ia, ib, k = intervals
    owner = np.repeat(np.arange(len(ia)), k)
    t = (np.arange(len(owner)) - np.repeat(np.cumsum(k) - k, k) + 1) / (k[owner] + 1)
    a, b = ia[owner], ib[owner]
    new = _chord_points(tp, a, b, t)
    w = kin.to_bending_vector(att.q)
    seed = kin.from_bending_vector(w[a] + t[:, None] * (w[b] - w[a]), reference=att.q[a])
    targets = job.robot.to_stage_frame(new.poses())
    angle_tol = float(tp.axis_tol.min())
    q = _solve_cuts(targets, att.dof, job, hold, tol, angle_tol, seed=seed, restarts=0)
    sub = _judge_cut(new, q, job, tol, att.dof, moves=False)
    fields: dict[str, Any] = {
        f: np.insert(getattr(tp, f), b, getattr(new, f), axis=0) for f in _FIELDS
    }
    grown = replace(tp, **fields)
    return _inserted(att, b, sub, grown), grown, np.insert(inserted, b, True)


#: The per-point fields of a cut tool path.
_FIELDS = ("positions", "axes", "kinds", "passes", "normals", "touching", "axis_tol")


def _chord_points(tp: ToolPath, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> ToolPath:
    """Points at the fractions ``t (K,)`` of the chords from points ``a (K,)`` to ``b (K,)``
    of ``tp``: positions linear, axes slerped, normals blended; the kind and pass of the
    chord's non-cut end (CUT inside a pass, see :func:`_waypoint_kinds`)."""
    end = np.where(tp.kinds[b] != PointKind.CUT, b, a)
    nrm = tp.normals[a] + t[:, None] * (tp.normals[b] - tp.normals[a])
    norm = np.linalg.norm(nrm, axis=1, keepdims=True)
    return ToolPath(
        positions=tp.positions[a] + t[:, None] * (tp.positions[b] - tp.positions[a]),
        axes=motion.slerp(tp.axes[a], tp.axes[b], t),
        kinds=_waypoint_kinds(tp, a, b),
        passes=tp.passes[end],
        normals=np.where(norm > 1e-12, nrm / np.maximum(norm, 1e-300), 0.0),
        # as the moves' clearance: the tool may touch where either end touches
        touching=tp.touching[a] | tp.touching[b],
        axis_tol=np.minimum(tp.axis_tol[a], tp.axis_tol[b]),
    )


def _waypoint_kinds(tp: ToolPath, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Kinds ``(K,)`` of points inserted between points ``a (K,)`` and ``b (K,)``: CUT inside
    a pass, the kind of the non-cut end on a retract or approach (RETRACT, APPROACH), LINK on a
    link (a retract to an approach). verify reads the body's contact exemption from these
    kinds (:func:`hrsa_cam.verify._touching`): an approach's waypoints are exempt as the
    approach is, a link's are not."""
    ka, kb = tp.kinds[a], tp.kinds[b]
    cut = np.int8(PointKind.CUT)
    link = (ka != kb) & (ka != cut) & (kb != cut)
    # a move between two cut points of different passes (a path without approach points)
    link |= (ka == cut) & (kb == cut) & (tp.passes[a] != tp.passes[b])
    return np.where(link, np.int8(PointKind.LINK), np.where(kb != cut, kb, ka)).astype(np.int8)


def _move_gouge(
    tp: ToolPath, q: np.ndarray, job: Job, spec: motion.MotionSpec, only: np.ndarray
) -> np.ndarray:
    """Gouge margin ``(N,)`` mm along the point-to-point moves (straight lines in ``w``),
    charged to the point each move reaches; sampled at most ``2 gouge_mm`` of tip travel
    apart (at least 16, at most 128 samples per move). Only the moves with an end in ``only (N,)``;
    ``inf`` where no such move arrives."""
    out = np.full(len(q), np.inf)
    if (spec.tool_radius is None and spec.tool is None) or len(q) < 2:
        return out
    cut = tp.kinds == PointKind.CUT
    within = cut[:-1] & cut[1:] & (tp.passes[:-1] == tp.passes[1:])
    moves = np.flatnonzero(~within & (only[:-1] | only[1:]))
    if len(moves) == 0:
        return out
    w = kin.to_bending_vector(job.robot.commanded_joints(q))  # motion's w are commanded
    travel = motion.body_travel_bound(job.robot, w[moves + 1], w[moves])
    n = np.clip(np.ceil(travel / (2.0 * spec.gouge_mm)), 16, 128).astype(int) + 1
    which = np.repeat(np.arange(len(moves)), n)
    t = (np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n)) / (n[which] - 1)
    ws = w[moves][which] + t[:, None] * (w[moves + 1] - w[moves])[which]
    tips = motion.tip_and_axis(job.robot, ws)[0]
    spacing = float((travel / (n - 1)).max())
    out[moves + 1] = motion.least_gouge_margin(spec, job.robot, ws, tips, spacing, n)
    return out


def _point_gouge(
    att: _Attempt, job: Job, spec: motion.MotionSpec, m: motion.MotionJudgement
) -> np.ndarray:
    """Gouge margin ``(N,)`` mm of the tool at the solved points that no judged pass interval
    starts or ends at (those are samples of their curves already); ``inf`` elsewhere."""
    out = np.full(len(att.q), np.inf)
    on_curve = np.isfinite(m.gouge)
    on_curve[m.end[on_curve & (m.end >= 0)]] = True
    todo = np.flatnonzero(~on_curve)
    w = kin.to_bending_vector(job.robot.commanded_joints(att.q[todo]))
    out[todo] = motion.gouge_margin(spec, job.robot, w, att.achieved[todo, :3, 3], 0.0)
    return out


def _new_positions(at: np.ndarray, n_old: int) -> np.ndarray:
    """Indices ``(n_old,)`` of the old points after ``np.insert`` before the indices ``at``."""
    return np.arange(n_old) + np.searchsorted(np.sort(at), np.arange(n_old), side="right")


def _remap_values(a: np.ndarray, at: np.ndarray, n: int, fill: float) -> np.ndarray:
    """Per-point values ``a`` moved to a path of ``n`` points with new points before ``at``."""
    out = np.full((n, *a.shape[1:]), fill, dtype=a.dtype)
    out[_new_positions(at, len(a))] = a
    return out


def _remap(m: motion.MotionJudgement, at: np.ndarray, n: int) -> motion.MotionJudgement:
    """A judgement moved to the path with new points before ``at`` (theirs unjudged)."""
    pos = _new_positions(at, len(m.end))
    end = _remap_values(m.end, at, n, -1)
    end[end >= 0] = pos[end[end >= 0]]
    return motion.MotionJudgement(
        chord=_remap_values(m.chord, at, n, np.nan),
        axis=_remap_values(m.axis, at, n, np.nan),
        axis_over=_remap_values(m.axis_over, at, n, np.nan),
        limit=_remap_values(m.limit, at, n, False),
        gouge=_remap_values(m.gouge, at, n, np.inf),
        clearance=_remap_values(m.clearance, at, n, np.inf),
        fail=_remap_values(m.fail, at, n, -1),
        end=end,
        chord_gouge=_remap_values(m.chord_gouge, at, n, np.inf),
    )


def _rejudge(
    m: motion.MotionJudgement | None,
    att: _Attempt,
    tp: ToolPath,
    runs: list[np.ndarray],
    dirty: np.ndarray,
    job: Job,
    spec: motion.MotionSpec,
) -> motion.MotionJudgement:
    """The judgement ``m`` with the passes that hold a ``dirty (N,)`` point judged again
    (every pass when ``m`` is None): the cost follows what changed, not the path."""
    todo = [r for r in runs if np.any(dirty[r])] if m is not None else runs
    new = motion.judge_passes(
        job.robot,
        tp.positions,
        tp.axes,
        tp.axis_tol,
        job.robot.commanded_joints(att.q),
        tp.touching,
        todo,
        spec,
        att.clearance,
        att.ok,
        mapper=_motion_mapper(job, spec),
    )
    if m is None:
        return new
    sel = np.concatenate(todo) if todo else np.zeros(0, dtype=np.intp)
    parts = {}
    names = ("chord", "axis", "axis_over", "limit", "gouge", "clearance", "fail", "end")
    for name in (*names, "chord_gouge"):
        a = getattr(m, name).copy()
        a[sel] = getattr(new, name)[sel]
        parts[name] = a
    return motion.MotionJudgement(**parts)


def _judge_motion(
    att: _Attempt,
    tp: ToolPath,
    op: OperationSpec,
    job: Job,
    tol: Tolerances,
    spec: motion.MotionSpec,
) -> _Attempt:
    """Judge the motion the program will command between the points of ``att`` (its pass
    curves and moves, :mod:`hrsa_cam.motion`), mend what fails, and mark the rest.

    A branch change inside a pass is re-solved from a neighbour (:func:`_resolve_branch`),
    else the pass is split there (:func:`_split_branch`); a move whose body collides between
    clear ends gets waypoints on its chord, kept if they clear it (:func:`_mend_moves`); an
    interval whose curve leaves the limits, the chord, the axis, or gouges or collides is
    refined (:func:`_refine`), and so is a move that gouges, in at most :data:`MEND_ROUNDS`
    rounds (a split adds one, up to :data:`SPLIT_ROUNDS`). Whatever is left fails its
    interval's first point with the reason ``motion`` (a move's arriving point keeps
    ``collision``) and a line in the violations.
    """
    hold = job.hold(op)
    st = _Mending(att, tp)
    rnd, last = 0, MEND_ROUNDS
    while True:
        st.judge(job, spec)
        m, att, tp = st.judgement, st.att, st.tp
        jumps = _branch_jumps(tp, att.q, st.runs)
        ends_ok = (m.end >= 0) & att.ok & att.ok[np.maximum(m.end, 0)]
        jumps &= ends_ok
        bad = ends_ok & (m.fail >= 0) & ~jumps
        mendable = bad & ~(m.chord_gouge < -spec.curve_gouge_mm)
        move_bad = _moves_to_mend(att, st.move_g, spec)
        collide = _colliding_moves(att) & ~st.masks["unmended"]
        todo = jumps & ~st.masks["unsplit"]
        if rnd >= last or not (
            np.any(todo) or np.any(mendable) or len(move_bad) or np.any(collide)
        ):
            break
        rnd += 1
        if np.any(todo) and st.take(_mend_jumps(st, op, job, tol, todo)):
            last = min(last + 1, MEND_ROUNDS + SPLIT_ROUNDS)
            continue  # judge the re-solved and split passes before refining anything
        if np.any(collide) and st.take(_mend_moves(st, job, tol, hold, np.flatnonzero(collide))):
            continue
        a, b, k = _refine_counts(m, mendable, spec)
        a = np.concatenate([a, move_bad - 1])
        b = np.concatenate([b, move_bad])
        k = np.concatenate([k, np.full(len(move_bad), MOVE_INSERT)])
        if len(a) == 0:
            break
        order = np.argsort(b, kind="stable")
        st.take(_refined(st, job, tol, hold, (a[order], b[order], k[order])))
    flags = _Flags(jumps, bad, st.masks["inserted"], st.masks["split"], st.masks["unsplit"])
    return _mark_motion(st.att, st.tp, op, job, st.judgement, flags, st.move_g, spec)


class _Mending:
    """The path :func:`_judge_motion` mends: its attempt, tool path, pass runs, judgement,
    move gouge and per-point masks (``inserted``, ``split``, ``unsplit``: a branch change
    that could not be split, ``unmended``: a colliding move whose waypoints did not clear
    it), kept in step as points are inserted, and which points are to be judged again."""

    def __init__(self, att: _Attempt, tp: ToolPath) -> None:
        n = len(tp)
        self.att, self.tp = att, tp
        self.m: motion.MotionJudgement | None = None
        self.runs: list[np.ndarray] = []
        self.move_g = np.full(n, np.inf)
        names = ("inserted", "split", "unsplit", "unmended")
        self.masks = {k: np.zeros(n, dtype=bool) for k in names}
        self.dirty = np.ones(n, dtype=bool)

    @property
    def judgement(self) -> motion.MotionJudgement:
        assert self.m is not None  # judged before it is read
        return self.m

    def judge(self, job: Job, spec: motion.MotionSpec) -> None:
        """Judge the passes and moves at the dirty points again."""
        self.runs = motion.pass_runs(self.tp.kinds, self.tp.passes)
        self.m = _rejudge(self.m, self.att, self.tp, self.runs, self.dirty, job, spec)
        d = self.dirty
        g = _move_gouge(self.tp, self.att.q, job, spec, d)
        self.move_g = np.where(d | np.roll(d, 1), g, self.move_g)

    def take(self, done: _Mended | None) -> bool:
        """Take a mended path (points inserted before the old indices ``done.at``); False
        (nothing taken) for None."""
        if done is None:
            return False
        n_old, n = len(self.tp), len(done.tp)
        if self.m is not None:
            self.m = _remap(self.m, done.at, n)
        self.move_g = _remap_values(self.move_g, done.at, n, np.inf)
        old = self.att
        changed = np.any(done.att.q[_new_positions(done.at, n_old)] != old.q, axis=1)
        # the points changed or inserted, and the ones that pass now (their runs unjudged)
        was_ok = _remap_values(old.ok, done.at, n, True)
        self.dirty = _remap_values(changed, done.at, n, True) | (done.att.ok & ~was_ok)
        self.masks = done.masks
        self.att, self.tp = done.att, done.tp
        return True


def _moves_to_mend(att: _Attempt, move_g: np.ndarray, spec: motion.MotionSpec) -> np.ndarray:
    """Points (indices) whose arriving move gouges between two points that pass: it gets
    :data:`MOVE_INSERT` waypoints on its chord."""
    gouges = (move_g < -spec.gouge_mm) & att.ok & np.roll(att.ok, 1)
    return np.flatnonzero(gouges & (np.arange(len(move_g)) > 0))


@dataclass(frozen=True, eq=False)
class _Flags:
    """Per point of a judged path: the step to the next point is a branch change (``jumps``),
    its interval fails a motion check (``bad``); the point was inserted, the pass is split
    after it, a branch change after it could not be split."""

    jumps: np.ndarray
    bad: np.ndarray
    inserted: np.ndarray
    split: np.ndarray
    unsplit: np.ndarray


def _mark_motion(
    att: _Attempt,
    tp: ToolPath,
    op: OperationSpec,
    job: Job,
    m: motion.MotionJudgement,
    flags: _Flags,
    move_g: np.ndarray,
    spec: motion.MotionSpec,
) -> _Attempt:
    """The attempt with the unmended intervals' first points failed (reason ``motion``, one
    line each in the violations), the gouge at the points and along the moves judged too,
    and the facts for the report (the splits listed)."""
    point_g = _point_gouge(att, job, spec, m)
    reason = att.reason.copy()
    lines = []
    motion_reason = np.int8(REASONS.index("motion"))
    jumps, bad = flags.jumps, flags.bad
    for i in np.flatnonzero(jumps | bad):
        j = int(m.end[i])
        if jumps[i]:
            why = " and no split point was found" if flags.unsplit[i] else ""
            lines.append(f"{op.name}: between points {i} and {j}: the solutions change branch{why}")
        else:
            lines.append(_describe(op.name, int(i), j, int(m.fail[i]), m, spec, tp.axis_tol))
        reason[i] = motion_reason
    for i in np.flatnonzero(att.ok & (np.fmin(point_g, move_g) < -spec.gouge_mm)):
        g = float(min(point_g[i], move_g[i]))
        where = "at point" if point_g[i] <= move_g[i] else "on the move to point"
        lines.append(f"{op.name}: {where} {i}: tool {-g:.3f} mm inside the part")
        reason[i] = motion_reason
    gouge = np.fmin(np.fmin(point_g, m.gouge), move_g)
    # A pass's last point is judged as the end of the interval before it, whose margin is
    # charged to that interval's first point: it takes that margin (which includes it).
    ends = np.flatnonzero((m.end >= 0) & np.isfinite(m.gouge))
    last = m.end[ends]
    unset = ~np.isfinite(gouge[last])
    gouge[last[unset]] = m.gouge[ends[unset]]
    facts = _MotionFacts(
        chord=m.chord,
        gouge=gouge,
        branch_switch=jumps,
        inserted=flags.inserted,
        split=flags.split,
        violations=tuple(lines),
        splits=_split_lines(op.name, tp, flags.split, reason),
    )
    return _Attempt(
        att.dof,
        att.q,
        att.achieved,
        att.position_error,
        att.axis_error,
        att.standoff,
        att.clearance,
        reason,
        att.pose_clearance,
        att.move_clearance,
        tp=tp,
        extra=facts,
    )


def _split_lines(name: str, tp: ToolPath, split: np.ndarray, reason: np.ndarray) -> tuple[str, ...]:
    """One line per split (``split (N,)``: the pass ends at the point): its pass, the point
    where it ends and the one where it starts again (the same position, another branch)."""
    out = []
    for k in np.flatnonzero(split).tolist():
        line = (
            f"{name}: pass {int(tp.passes[k])} split between points {k} and {k + 3} (one "
            f"position, two branches; retract, link, approach at {k + 1}-{k + 2}): branch change"
        )
        if np.any(reason[k : k + 4] >= 0):
            line += "; the split's points or moves fail (see the unserved points)"
        out.append(line)
    return tuple(out)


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


#: Repair windows tried in turn on the points that still collide, points each side of a failure.
#: No wider: a failure that a window joined to the joints 16 points each side cannot mend is
#: one whose pass is on the wrong branch there, which a wider joined window asks again at
#: ~3 ms a point (on the 100k blade raster +-64 mended 1 of 21 in 4 s) and the carried
#: stretches of :data:`SERVE_STAGES` answer.
REPAIR_WINDOWS: tuple[int, ...] = (4, 16)


def _within_pass(tp: ToolPath) -> np.ndarray:
    """``(N,)`` bool: the step arriving at the point runs between two cut points of one pass
    (no checked move arrives there, so no branch switch is allowed)."""
    cut = tp.kinds == PointKind.CUT
    return np.r_[False, cut[1:] & cut[:-1] & (tp.passes[1:] == tp.passes[:-1])]


def _rejudge_windows(
    att: _Attempt,
    tp: ToolPath,
    q: np.ndarray,
    win: np.ndarray,
    job: Job,
    tol: Tolerances,
    switches: bool = False,
    no_lower: bool = False,
) -> _Attempt:
    """``att`` with the joints ``q`` taken in the windows ``win (W, 2)`` ``[start, stop)`` where
    that serves no fewer points there (and, with ``no_lower``, leaves the window's least
    clearance no lower): each window is judged with the point before it (so the moves at both
    ends are checked) and the point after it (whose arriving move changed).
    With ``switches``, a window that leaves a branch change inside its pass is taken too (and
    then split by the motion judge) if it serves more points there."""
    n = len(tp)
    lo = np.maximum(win[:, 0] - 1, 0)
    hi = np.minimum(win[:, 1] + 1, n)
    idx = np.concatenate([np.arange(a, b) for a, b in zip(lo.tolist(), hi.tolist(), strict=True)])
    wid = np.repeat(np.arange(len(win)), hi - lo)
    sub = _judge_cut(_subpath(tp, idx), q[idx], job, tol, att.dof)
    # The point before a window keeps its verdict (its arriving move is not in the sub-path);
    # the point after it is taken unless it belongs to another window.
    inside = np.zeros(n, bool)
    for a, b in win.tolist():
        inside[a:b] = True
    keep = (idx >= win[wid, 0]) & ((idx < win[wid, 1]) | ~inside[idx])
    new_ok = np.bincount(wid[keep], weights=sub.ok[keep], minlength=len(win))
    old_ok = np.bincount(wid[keep], weights=att.ok[idx[keep]], minlength=len(win))
    moved = np.bincount(wid, weights=np.any(q[idx] != att.q[idx], axis=1), minlength=len(win))
    take = keep & ((new_ok >= old_ok) & (moved > 0))[wid]
    if no_lower:
        take &= _no_lower(att, sub, idx, wid, keep, len(win))[wid]
    if not np.any(take):
        return att
    sel = np.flatnonzero(take)
    trial = _with_points(att, idx[sel], _take(sub, sel))
    # A window that leaves a branch change inside its pass (a step the motion judge would
    # reject) is not taken: a switch there needs a checked link move.
    runs = [r for r in motion.pass_runs(tp.kinds, tp.passes) if np.any(take[np.isin(idx, r)])]
    jumps = _branch_jumps(tp, trial.q, runs)
    jumped = np.bincount(
        wid, weights=(jumps[idx] | jumps[np.maximum(idx - 1, 0)]), minlength=len(win)
    )
    take &= ((jumped == 0) | (switches & (new_ok > old_ok)))[wid]
    if not np.any(take):
        return att
    sel = np.flatnonzero(take)
    return _with_points(att, idx[sel], _take(sub, sel))


def _no_lower(
    att: _Attempt, sub: _Attempt, idx: np.ndarray, wid: np.ndarray, keep: np.ndarray, n: int
) -> np.ndarray:
    """``(n,)`` bool per window: ``sub`` (the window's points ``idx``, window ``wid``, those
    ``keep`` counted) leaves the window's least clearance, and its least clearance at the
    points' own joints, no lower than ``att`` has them (NaN: not computed, left out)."""
    ok = np.ones(n, bool)
    for name in ("clearance", "pose_clearance"):
        new, old = getattr(sub, name), getattr(att, name)
        if new is None or old is None:
            continue
        least = np.full((2, n), np.inf)
        np.fmin.at(least[0], wid[keep], new[keep])
        np.fmin.at(least[1], wid[keep], old[idx[keep]])
        ok &= least[0] >= least[1]
    return ok


def _take(att: _Attempt, sel: np.ndarray) -> _Attempt:
    """The points ``sel`` of an attempt."""

    def part(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[sel]

    return _Attempt(
        att.dof,
        att.q[sel],
        att.achieved[sel],
        att.position_error[sel],
        att.axis_error[sel],
        att.standoff[sel],
        att.clearance[sel],
        att.reason[sel],
        part(att.pose_clearance),
        part(att.move_clearance),
    )


def _repair_how(tp: ToolPath, op: OperationSpec, job: Job, tol: Tolerances) -> dict[str, Any]:
    """The keyword arguments every repair solve of an operation shares
    (:func:`redundancy.repair_window`'s; the stretches' :func:`redundancy.serve_path` reads
    them by name): the held joints, the position (mm) and axis (rad) tolerances, the
    confinement and the touching points ``(N,)``."""
    return dict(
        hold=job.hold(op),
        position_tol=tol.position_mm,
        angle_tol=float(tp.axis_tol.min()),
        confinement=job.confinement,
        touching=tp.touching,
    )


def _repair_collisions(
    att: _Attempt, tp: ToolPath, op: OperationSpec, job: Job, tol: Tolerances
) -> _Attempt:
    """Mend the points that collide where they fail, at a cost that grows with the failures.

    Cut operations: :func:`redundancy.repair_window` re-chooses the joints within
    ``+-window`` points of each colliding point (widened through :data:`REPAIR_WINDOWS`), the
    windows re-judged here with the moves at their ends; a pass that still collides is served
    by :func:`redundancy.serve_path` on stretches around its failures, then whole
    (:func:`_serve_passes`), the whole pass taken (if it serves more points) even where it
    switches branch inside a pass: :func:`_judge_motion` splits the pass there. Inspection and
    short paths that still collide then try the old whole-path re-solves from
    :func:`_alternative_starts` (cheap there)."""
    collision = REASONS.index("collision")
    if op.type == "inspect" or att.dof < 4:
        return _avoid_collisions(att, tp, op, job, tol)
    if not np.any(att.reason == collision):
        return att
    targets = job.robot.to_stage_frame(tp.poses())
    within = _within_pass(tp)
    how = _repair_how(tp, op, job, tol)
    for window in REPAIR_WINDOWS:
        bad = att.reason == collision
        if not np.any(bad):
            return att
        rep = redundancy.repair_window(
            targets,
            att.q,
            ~bad,
            att.dof,
            job.robot,
            passes=tp.passes,
            link_allowed=~within,
            window=window,
            **how,
        )
        att = _rejudge_windows(att, tp, rep.q, rep.windows, job, tol)
    att = _serve_passes(att, tp, targets, within, job, tol, how)
    if np.any(att.reason == collision) and len(tp) <= SCREEN_POINTS:
        return _avoid_collisions(att, tp, op, job, tol)
    return att


#: Stretches of a pass that still collides after :data:`REPAIR_WINDOWS`, tried in turn before
#: the whole pass: ``(points, carried)``, ``+-points // 2`` around each colliding point (merged,
#: clipped to the pass) served by :func:`redundancy.serve_path`. Carried: the stretch chooses
#: its branch free of its ends and the branch is carried through the rest of its pass by a
#: path solve (:func:`_carried`; the failures that reach here are those the joined windows of
#: :data:`REPAIR_WINDOWS` could not mend: their pass's branch is wrong, as at the ends of the
#: 100k blade raster's passes); joined: the stretch joins the joints just outside it. A joined
#: stretch over :data:`SERVE_WHOLE_SHARE` of its pass is left to the whole pass. The carried
#: stretch is +-16 points: on the 100k blade raster it serves all 21 failures that reach it
#: (+-32 left 2 for the joined stages, and cost twice the IK: 15.5 s of repair, now 10.7 s).
SERVE_STAGES: tuple[tuple[int, bool], ...] = ((32, True), (256, False), (1024, False))
SERVE_WHOLE_SHARE: float = 0.75


def _serve_passes(
    att: _Attempt,
    tp: ToolPath,
    targets: np.ndarray,
    within: np.ndarray,
    job: Job,
    tol: Tolerances,
    how: dict[str, Any],
) -> _Attempt:
    """Serve the points that still collide by :func:`redundancy.serve_path`, on the stretches
    of :data:`SERVE_STAGES` around them, then the passes that still collide whole (seeded
    with their current joints): the cost follows the failures. Each stretch is kept as
    :func:`_rejudge_windows` keeps a window (every check at its points, the moves at its ends,
    no fewer points served), and only if it switches branch where a checked move arrives
    (a whole pass: or where the motion judge splits the pass)."""
    collision = REASONS.index("collision")
    starts = np.flatnonzero(np.r_[True, tp.passes[1:] != tp.passes[:-1]])
    stops = np.r_[starts[1:], len(tp)]
    tried: set[tuple[int, int, bool]] = set()
    for size, carry in (*SERVE_STAGES, (0, False)):
        bad = np.flatnonzero(att.reason == collision)
        if bad.size == 0:
            return att
        run = np.searchsorted(starts, bad, side="right") - 1
        if size == 0:  # the whole passes
            win = np.stack([starts[np.unique(run)], stops[np.unique(run)]], axis=1)
        else:
            win = redundancy.failure_windows(bad, tp.passes, size // 2)
            of = np.searchsorted(starts, win[:, 0], side="right") - 1
            if carry:  # the first stretch of each pass (its branch is carried through it)
                win = win[np.r_[True, of[1:] != of[:-1]]]
            else:
                share = (win[:, 1] - win[:, 0]) / (stops[of] - starts[of])
                win = win[share <= SERVE_WHOLE_SHARE]
        key = [(a, b, carry) for a, b in win.tolist()]
        win = win[[k not in tried for k in key]].reshape(-1, 2)
        tried.update(key)
        if len(win):
            bounds = np.stack([starts, stops], axis=1)
            att = _serve_stretches(att, tp, targets, within, job, tol, how, win, carry, bounds)
    return att


def _serve_stretches(
    att: _Attempt,
    tp: ToolPath,
    targets: np.ndarray,
    within: np.ndarray,
    job: Job,
    tol: Tolerances,
    how: dict[str, Any],
    win: np.ndarray,
    carry: bool = False,
    bounds: np.ndarray | None = None,
) -> _Attempt:
    """The stretches ``win (W, 2)`` ``[start, stop)`` (each within one pass, two of a pass
    apart) served by :func:`redundancy.serve_path`, joined to the joints of the points of
    their pass just outside them, then judged and taken in order, one pass at a time (a
    stretch's ends are its pass's points outside every stretch, so serving them from the
    joints before any is taken is serving them from the joints at their turn).

    With ``carry`` (one stretch per pass), a stretch is served free of its ends and its
    branch carried through the rest of its pass (:func:`_carried`; ``bounds (P, 2)``: each
    pass's ``[start, stop)``), the pass judged whole with no branch change inside."""
    served = _served_stretches(att, tp, targets, within, job, how, win, carry)
    of_pass = tp.passes[win[:, 0]]
    for p in np.unique(of_pass):  # in pass order; the windows of a pass judged together
        mine = np.flatnonzero(of_pass == p)
        q = att.q.copy()
        for i in mine.tolist():
            q[win[i, 0] : win[i, 1]] = served[i].q
        if carry:
            i = int(mine[0])
            assert bounds is not None  # given with carry
            run = bounds[np.searchsorted(bounds[:, 0], win[i, 0], side="right") - 1]
            span = _carried(q, tp, targets, att.dof, job, tol, how["hold"], win[i], run)
            att = _rejudge_windows(att, tp, q, span[None], job, tol)
            continue
        # A branch switch inside the pass is kept: the motion judge splits the pass there
        # (_judge_motion) or reports it.
        switches = any(bool(np.any(served[i].switch)) for i in mine.tolist())
        att = _rejudge_windows(att, tp, q, win[mine], job, tol, switches=switches)
    return att


#: Stretches served free of their ends (carried) are served together, as the passes of one
#: :func:`redundancy.serve_path` call of up to about this many points (whole stretches, in
#: order; the same pieces for any ``--jobs``): the IK's cost per call is mostly per iteration,
#: not per point, so 21 stretches of 33 points cost one call, not 21.
SERVE_PIECE_POINTS: int = 512


def _served_stretches(
    att: _Attempt,
    tp: ToolPath,
    targets: np.ndarray,
    within: np.ndarray,
    job: Job,
    how: dict[str, Any],
    win: np.ndarray,
    carry: bool,
) -> list[redundancy.ServedPath]:
    """:func:`redundancy.serve_path` of each stretch ``win (W, 2)``, in the job's pool: one
    per stretch where it is joined to its ends, the carried ones grouped (see
    :data:`SERVE_PIECE_POINTS`). Returns one :class:`redundancy.ServedPath` per stretch."""
    n = len(tp)
    size = win[:, 1] - win[:, 0]
    if carry:  # whole stretches, a new group once a group reaches the size
        group = np.r_[0, np.cumsum(size)[:-1]] // SERVE_PIECE_POINTS
        groups = [np.flatnonzero(group == g) for g in np.unique(group)]
    else:
        groups = [np.array([i]) for i in range(len(win))]
    work = []
    for members in groups:
        idx = np.concatenate([np.arange(*win[i]) for i in members.tolist()])
        a, b = (int(v) for v in win[members[0]])
        before = att.q[a - 1] if a > 0 and tp.passes[a - 1] == tp.passes[a] else None
        inside = b < n and tp.passes[b] == tp.passes[a]
        ends = redundancy.PathEnds(before, att.q[b] if inside else None, inside and not within[b])
        joined = not carry and (before is not None or inside)
        work.append(
            _ServeWork(
                targets[idx],
                att.dof,
                ~within[idx],
                how["hold"],
                how["position_tol"],
                how["angle_tol"],
                how["touching"][idx],
                att.q[idx][:, None],
                ends if joined else None,
                np.repeat(np.arange(len(members)), size[members]) if carry else None,
            )
        )
    out: list[redundancy.ServedPath] = []
    for members, got in zip(groups, _pool(job).map(_serve_piece, work), strict=True):
        cut = np.r_[0, np.cumsum(size[members])]
        out += [_served_part(got, int(lo), int(hi)) for lo, hi in itertools.pairwise(cut.tolist())]
    return out


def _served_part(sp: redundancy.ServedPath, lo: int, hi: int) -> redundancy.ServedPath:
    """The points ``[lo, hi)`` of a served path (``solved``: the whole call's count)."""
    return redundancy.ServedPath(
        sp.q[lo:hi],
        sp.ok[lo:hi],
        sp.clearance[lo:hi],
        sp.switch[lo:hi],
        sp.gained[lo:hi],
        sp.solved,
    )


def _carried(
    q: np.ndarray,
    tp: ToolPath,
    targets: np.ndarray,
    dof: int,
    job: Job,
    tol: Tolerances,
    hold: np.ndarray,
    win: np.ndarray,
    run: np.ndarray,
) -> np.ndarray:
    """Carry the branch of the served stretch ``win = [a, b)`` of ``q (N, 6)`` (rad, changed
    in place) through the rest of its pass ``run = [lo, hi)``: the points before it solved
    along the path backward from ``q[a]``, those after it forward from ``q[b - 1]`` (one IK
    start per point, as the path solve), on each side where the stretch's end is not on the
    branch of its neighbour already (a step in the bending vector of at most the pass
    choice's ``switch_rad``: the stretch joins it there). Returns the ``[start, stop)``
    changed: the stretch and the sides carried."""
    a, b = int(win[0]), int(win[1])
    lo, hi = int(run[0]), int(run[1])
    angle_tol = float(tp.axis_tol.min())
    w = kin.to_bending_vector(q)
    joined = redundancy.PassCost().switch_rad
    span = [a, b]
    for side, idx, end in ((0, np.arange(a - 1, lo - 1, -1), a), (1, np.arange(b, hi), b - 1)):
        if len(idx) and np.linalg.norm(w[idx[0]] - w[end]) > joined:
            q[idx] = _solve_cuts(targets[idx], dof, job, hold, tol, angle_tol, start=q[end])
            span[side] = (lo, hi)[side]
    return np.array(span)


#: The clearance gain's budget per operation: at most this many seeds, plus this share of the
#: points, the least clear first (each moves its ramp of at most 2 x
#: ``redundancy.GAIN_RAMP_MAX`` neighbours too). It keeps the gain's cost a few per cent of the
#: plan (issue 11: the 10k blade raster's plan time grows by under 10 %).
GAIN_SEEDS_MIN: int = 16
GAIN_SEED_SHARE: float = 0.001


def _gain_clearance(
    att: _Attempt, tp: ToolPath, op: OperationSpec, job: Job, tol: Tolerances
) -> tuple[_Attempt, np.ndarray | None]:
    """Raise the body clearance of the points below ``confinement.clearance_goal_mm`` by the
    arm's free motion (:func:`redundancy.improve_along_passes`: the roll about the tool axis of
    a 6-DoF axis task; 4 DoF has no freedom left in that task and inspection aims, so they
    are left as solved), judged here as any joints are (:func:`_rejudge_windows`: every check
    at the points and the moves at the windows' ends, no fewer points served, no branch
    change, and each window's least clearance no lower); the motion judge then judges the
    passes. Returns the attempt and the clearance gained per point, mm (0 where unmoved; a
    ramp point may lose some while its window's least rises), or None where it is not run."""
    goal = float(job.spec.confinement.clearance_goal_mm)
    n = len(tp)
    none = np.zeros(n)
    if op.type == "inspect" or att.dof < 6 or goal <= 0 or not job.confinement.keep_outs:
        return att, None
    pose = att.pose_clearance if att.pose_clearance is not None else att.clearance
    low = np.flatnonzero(att.ok & (pose < goal))
    if low.size == 0:
        return att, none
    budget = GAIN_SEEDS_MIN + int(np.ceil(GAIN_SEED_SHARE * n))
    seeds = low[np.argsort(pose[low], kind="stable")[:budget]]
    gain = redundancy.improve_along_passes(
        att.q,
        job.robot.to_stage_frame(tp.poses()),
        job.robot,
        job.confinement,
        seeds=seeds,
        runs=motion.pass_runs(tp.kinds, tp.passes),
        position_tol=tol.position_mm,
        angle_tol=float(tp.axis_tol.min()),
        touching=tp.touching,
        goal_mm=goal,
    )
    if len(gain.windows) == 0:
        return att, none
    new = _rejudge_windows(att, tp, gain.q, gain.windows, job, tol, no_lower=True)
    if new is att:
        return att, none
    before = att.pose_clearance if att.pose_clearance is not None else att.clearance
    after = new.pose_clearance if new.pose_clearance is not None else new.clearance
    moved = np.any(new.q != att.q, axis=1)
    return new, np.where(moved, np.nan_to_num(after - before), 0.0)


def _carried_gain(gained: np.ndarray | None, q: np.ndarray, final: _Attempt) -> np.ndarray | None:
    """The gain per point (on the path of ``q (N, 6)``) carried to the final attempt's path:
    0 at points the motion judge inserted or solved again after the gain."""
    if gained is None:
        return None
    inserted = final.extra.inserted if final.extra is not None else np.zeros(len(final.q), bool)
    out = np.zeros(len(final.q))
    old = np.flatnonzero(~inserted)
    out[old] = np.where(np.all(final.q[old] == q, axis=1), gained, 0.0)
    return out


@dataclass(frozen=True, eq=False)
class _ServeWork:
    """One call of :func:`redundancy.serve_path` (its arguments, see there): a pass, a stretch
    joined to its ``ends``, or stretches served free of their ends as its ``passes``."""

    targets: np.ndarray
    dof: int
    link_allowed: np.ndarray
    hold: np.ndarray
    position_tol: float
    angle_tol: float
    touching: np.ndarray
    extra_seeds: np.ndarray
    ends: redundancy.PathEnds | None = None
    passes: np.ndarray | None = None


def _serve_piece(job: Job, work: _ServeWork) -> redundancy.ServedPath:
    """:func:`redundancy.serve_path` of one pass, with the job's robot and keep-outs."""
    robot, confinement = job.robot, job.confinement
    return redundancy.serve_path(
        work.targets,
        work.dof,
        robot,
        confinement,
        passes=work.passes,
        link_allowed=work.link_allowed,
        hold=work.hold,
        position_tol=work.position_tol,
        angle_tol=work.angle_tol,
        touching=work.touching,
        extra_seeds=work.extra_seeds,
        ends=work.ends,
    )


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


def _full_attempt(
    tp: ToolPath,
    op: OperationSpec,
    job: Job,
    tol: Tolerances,
    dof: int,
    spec: motion.MotionSpec | None,
) -> tuple[_Attempt, np.ndarray | None]:
    """Solve every point with ``dof``, repair the collisions, gain clearance, and judge the
    motion between the points (``spec``; None for inspection). Should the gained joints leave
    more points unserved than the joints before the gain, those are judged and kept instead (a
    gain that breaks the motion is worse than none). Returns the attempt and its clearance
    gained per point (:func:`_gain_clearance`, on the attempt's final path)."""
    att = _attempt(tp, op, job, tol, dof)
    pre = _repair_collisions(att, tp, op, job, tol)
    att, gained = _gain_clearance(pre, tp, op, job, tol)
    q_gained = att.q
    if spec is not None:
        judged = _judge_motion(att, tp, op, job, tol, spec)
        if att is not pre and not np.all(judged.ok):
            plain = _judge_motion(pre, tp, op, job, tol, spec)
            # Fewer unserved points (the judge may insert points: counts of served differ).
            if np.count_nonzero(~plain.ok) < np.count_nonzero(~judged.ok):
                judged, q_gained = plain, pre.q
                gained = None if gained is None else np.zeros(len(pre.q))
        att = judged
    return att, _carried_gain(gained, q_gained, att)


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
    gains: dict[int, np.ndarray | None] = {}  # per DoF tried in full: clearance gained, mm
    spec: motion.MotionSpec | None = None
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
        if op.type != "inspect" and spec is None:
            spec = _motion_spec(job, tol)
        att, gains[dof] = _full_attempt(tp, op, job, tol, dof, spec)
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
    tp = best.tp if best.tp is not None else tp
    facts = best.extra
    clearance = _fill_clearance(best, tp, job)
    pose = best.pose_clearance if best.pose_clearance is not None else clearance
    return OperationPlan(
        name=op.name,
        type=op.type,
        toolpath=tp,
        strategy_dof=chosen.dof if chosen is not None else None,
        q=best.q,
        achieved=best.achieved,
        position_error=best.position_error,
        axis_error=best.axis_error,
        clearance=clearance,
        ok=best.ok,
        rejected=rejected,
        tolerances=tol,
        standoff=best.standoff,
        reason=best.reason,
        dof_tried=tuple(a.dof for a in tried),
        pose_clearance=np.where(np.isnan(pose), clearance, pose),
        move_clearance=best.move_clearance,
        gouge_margin=None if facts is None else facts.gouge,
        chord_deviation=None if facts is None else facts.chord,
        branch_switch=None if facts is None else facts.branch_switch,
        split=None if facts is None else facts.split,
        inserted=None if facts is None else facts.inserted,
        violations=() if facts is None else facts.violations,
        splits=() if facts is None else facts.splits,
        clearance_gained=gains[best.dof],
    )


def plan_job(job: Job, progress: ProgressFn | None = None, jobs: int = 1) -> Plan:
    """Plan every operation of ``job`` in order (see the module docstring).

    Args:
        job: a loaded :class:`~hrsa_cam.job.Job`.
        progress: optional ``progress(done, total, label)``, counted in strategies tried.
        jobs: processes (``0``: every core) for the body-clearance evaluations, in pieces of
            :data:`CLEARANCE_PIECE` configurations, and the passes served whole in the repair
            (one piece each). The pieces are the same whatever ``jobs`` is, so the plan is the
            same for any ``jobs`` (:mod:`hrsa_cam.parallel`); 1 runs here. Where a pool is
            already open for ``job`` (:func:`hrsa_cam.pipeline.run_job`'s), the plan runs in
            it and ``jobs`` is not used. The workers get the job rebuilt by
            :func:`hrsa_cam.confinement.portable`.

    Returns:
        A :class:`Plan`; ``within_tolerance`` is True when every operation found a strategy
        that served every point.
    """
    total = sum(len(_strategies(op, job)) for op in job.operations)
    done = 0
    ops: list[OperationPlan] = []
    with parallel.pool_for(job, jobs, job, portable=portable, preload=(__name__,)):
        for op in job.operations:
            n = len(_strategies(op, job))
            ops.append(plan_operation(job, op, progress=progress, done=done, total=total))
            done += n
    within = all(op.strategy_dof is not None for op in ops)
    return Plan(job=job, operations=ops, within_tolerance=within)
