"""Block placement: where the program's blocks go on a timed trajectory.

The controller moves every axis word linearly over a block, and the words are a fixed linear
image of the bending vector (:mod:`hrsa_cam.axes`), so between blocks ``w`` moves linearly:
:func:`chord_deviation`, which interpolates ``w`` linearly, is exactly the controller's motion
(up to the words' rounding, :meth:`hrsa_cam.axes.AxisSpace.quant_mm`). Blocks are placed so
that under that model the tool tip stays within the path tolerance of the straight segment
between consecutive block targets: every tool-path point is a block, and intervals are split
at their midpoints until each chord is within ``CHORD_SAFETY`` of the tolerance and no
block lasts longer than ``MAX_BLOCK_S``.

Junctions between segments are rest points of the time law and corners of the path (a pass
ends, a retract leaves along the normal, a link turns sideways, an approach comes in). A
blending controller does not stop there: LinuxCNC 2.9's ``G64 P`` bounds only the X Y Z part
of a blend (its planner ignores A B C U V W for the tolerance and for tangency), and its
parabolic blend may take up to half of the block before a junction and the whole block after
it. So the first and last interval of every segment are split further until each moves the tip
by at most ``REST_BLOCK_SHARE`` of the tightest tolerance: whatever the controller's blend
there, it stays within ``1.5 * REST_BLOCK_SHARE`` (a quarter) of it.

Units: mm, rad, s. :mod:`hrsa_cam.program` formats the placed blocks as text.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kinematics as kin
from . import parallel
from .constants import CHORD_SAFETY
from .kinds import (
    AIM_LETTERS,
    DWELL,
    INTERPOLATED_MOVE,
    INTERPOLATED_PASS,
    KIND_LETTER,
    KIND_LETTERS,
)
from .robot import Robot
from .timing import DwellSegment, MoveSegment, PassSegment, Segment, Trajectory

__all__ = [
    "BLEND_CUT_SHARE",
    "CHORD_FRACTIONS",
    "CONTROLLER_ACC_FACTOR",
    "MAX_BLOCK_S",
    "MIN_BLOCK_S",
    "PLACE_PIECE_POINTS",
    "REST_BLOCK_SHARE",
    "WRITE_FRACTIONS",
    "BlockRows",
    "blend_cut",
    "chord_deviation",
    "place_blocks",
    "tip_axis",
]

#: Longest time between blocks, s: keeps the timing law visible to the controller and to verify.
MAX_BLOCK_S = 0.25
#: Blocks closer in time than this are not split further, s (a path the spline cannot follow
#: within tolerance is reported, not refined forever).
MIN_BLOCK_S = 2e-3
# The writer splits a block until its chord deviation is under CHORD_SAFETY (constants) of the
# path tolerance, checked at ``WRITE_FRACTIONS``; verify checks at ``CHORD_FRACTIONS``.
WRITE_FRACTIONS = np.arange(1, 8) / 8.0
CHORD_FRACTIONS = np.array([0.25, 0.5, 0.75])

#: Largest tip travel of a block at a segment's end (a rest point), as a share of the tightest
#: of the path tolerance and the operations' position tolerances: a controller's blend that
#: takes at most half of the block before the junction and all of the block after keeps
#: ``1.5 x`` this share (see the module docstring; LinuxCNC measured in
#: ``tests/test_linuxcnc.py``).
REST_BLOCK_SHARE = 1.0 / 6.0

#: The controller's acceleration limits, x the robot's (``hrsa linuxcnc`` writes this machine:
#: :data:`hrsa_cam.linuxcnc.DEFAULT_ACC_FACTOR`): sets how long its blends last.
CONTROLLER_ACC_FACTOR = 8.0
#: Largest corner cut of the controller's blend at a junction inside a segment, as a share of
#: the tightest tolerance (estimated by :func:`blend_cut`).
BLEND_CUT_SHARE = 0.25

#: ``sample(t) -> (w, tip, axis)``: the trajectory at times ``t (K,)`` and the intended path.
Sampler = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def tip_axis(robot: Robot, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool tip ``(..., 3)`` mm and tool axis ``(..., 3)`` of commanded bending vectors
    ``w (..., 6)`` (the calibrated model's)."""
    T = robot.base @ robot.commanded_forward_bending(w) @ robot.tool
    return T[..., :3, 3], T[..., :3, 2]


def _nearest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The points of segments ``[a, b]`` nearest to points ``p`` (``(..., d)`` each)."""
    ab = b - a
    den = np.einsum("...i,...i->...", ab, ab)
    f = np.where(den > 0, np.einsum("...i,...i->...", p - a, ab) / np.where(den > 0, den, 1), 0)
    return a + np.clip(f, 0, 1)[..., None] * ab


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``p (..., 3)`` from segments ``[a, b]``."""
    return np.linalg.norm(p - _nearest_on_segment(p, a, b), axis=-1)


def chord_deviation(
    robot: Robot,
    w0: np.ndarray,
    w1: np.ndarray,
    p0: np.ndarray,
    p1: np.ndarray,
    fractions: np.ndarray = CHORD_FRACTIONS,
) -> np.ndarray:
    """Tip deviation between blocks under linear-in-``w`` interpolation, mm.

    Args:
        w0, w1: ``(M, 6)`` bending vectors of consecutive blocks. p0, p1: ``(M, 3)`` their
            target tip positions. fractions: interior fractions where the chord is evaluated.

    Returns:
        ``(M,)`` the largest distance of ``FK((1-f) w0 + f w1)`` from the segment ``[p0, p1]``.
    """
    f = np.asarray(fractions)[None, :, None]
    w = (1.0 - f) * w0[:, None, :] + f * w1[:, None, :]
    tip, _ = tip_axis(robot, w)
    d = _segment_distance(tip, p0[:, None, :], p1[:, None, :])
    return d.max(axis=1) if d.shape[1] else np.zeros(len(w0))


def blend_cut(robot: Robot, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Estimated corner cut of a parabolic blend at each interior junction of blocks at times
    ``t (K,)`` s and bending vectors ``w (K, 6)`` rad: ``(K - 2,)`` tip distance, mm.

    The model is LinuxCNC 2.9's parabolic blend (``tp.c``), whose ``G64 P`` tolerance bounds
    only the X Y Z part of the motion: the block before a junction decelerates to rest with half
    the controller's acceleration while the next accelerates, over ``T = 2 max_i |w'_i| / a_i``
    (``a = CONTROLLER_ACC_FACTOR x acc_limit``), at most either block's duration; the path
    passes the corner at about ``c = T / 8 (w'_b - w'_a)`` from it in ``w``; the cut is the
    tip distance between ``FK(w_k + c)`` and ``FK`` of the nearest point of the two chords in
    ``w`` (a speed change along a straight line in ``w`` cuts nothing). Measured against
    LinuxCNC (``tests/test_linuxcnc.py``): the cut targets miss by 0.95 to 1.3 x this.
    """
    if len(t) < 3:
        return np.zeros(0)
    k = np.arange(len(t) - 2)[:, None] + np.arange(3)
    return _blend_cut_at(robot, t[k], w[k])


def _blend_cut_at(robot: Robot, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """:func:`blend_cut` of junctions given as block triples: times ``t (M, 3)`` s, bending
    vectors ``w (M, 3, 6)`` rad (the junction is the middle block); ``(M,)`` mm."""
    dt = np.diff(t, axis=1)  # (M, 2)
    v = np.diff(w, axis=1) / dt[..., None]  # (M, 2, 6)
    acc = CONTROLLER_ACC_FACTOR * robot.acc_limit
    ramp = 2.0 * np.max(np.abs(v) / acc, axis=2)  # (M, 2) each block's stop time
    T = np.minimum.reduce([np.maximum(ramp[:, 0], ramp[:, 1]), dt[:, 0], dt[:, 1]])
    cut = (T / 8.0)[:, None] * (v[:, 1] - v[:, 0])
    p = w[:, 1] + cut
    qa = _nearest_on_segment(p, w[:, 0], w[:, 1])
    qb = _nearest_on_segment(p, w[:, 1], w[:, 2])
    da, db = np.linalg.norm(p - qa, axis=1), np.linalg.norm(p - qb, axis=1)
    q = np.where((da <= db)[:, None], qa, qb)
    tips = tip_axis(robot, np.concatenate([p, q]))[0]
    return np.linalg.norm(tips[: len(p)] - tips[len(p) :], axis=1)


@dataclass
class BlockRows:
    """Blocks under construction: per field a list of arrays, concatenated by :meth:`cat`.

    Fields (each list entry has a leading block axis ``K``): ``t`` s, ``w`` ``(K, 6)`` rad,
    ``op``, ``point`` (-1: interpolated), ``kind`` letters, ``pos`` ``(K, 3)`` mm (the recorded
    target), ``axis`` ``(K, 3)``, ``axis_tol`` rad, ``tip`` ``(K, 3)`` mm (what the chord of the
    block is measured against: the target, or for an aim block its FK tip), ``sr`` ``(K, 2)`` mm
    (NaN off aim blocks), ``dev`` mm (chord deviation of the interval ending at the block).
    """

    t: list = field(default_factory=list)
    w: list = field(default_factory=list)
    op: list = field(default_factory=list)
    point: list = field(default_factory=list)
    kind: list = field(default_factory=list)
    pos: list = field(default_factory=list)
    axis: list = field(default_factory=list)
    axis_tol: list = field(default_factory=list)
    tip: list = field(default_factory=list)
    sr: list = field(default_factory=list)
    dev: list = field(default_factory=list)

    def add(self, **kw: Any) -> None:
        for k, v in kw.items():
            getattr(self, k).append(v)

    def cat(self, name: str) -> np.ndarray:
        return np.concatenate(getattr(self, name))

    def extend(self, other: BlockRows) -> None:
        """Append ``other``'s rows after these."""
        for k in _ROW_FIELDS:
            getattr(self, k).extend(getattr(other, k))


_ROW_FIELDS = ("t", "w", "op", "point", "kind", "pos", "axis", "axis_tol", "tip", "sr", "dev")


@dataclass(frozen=True, eq=False)
class _Knots:
    """What a pass's points carry for placing besides its segment (a worker gets this, not
    the whole operation): ``axis_tol (K,)`` rad and ``kinds (K,)`` of its points."""

    axis_tol: np.ndarray
    kinds: np.ndarray

    @classmethod
    def of(cls, traj: Trajectory, seg: PassSegment) -> _Knots:
        op = traj.operations[seg.op]
        return cls(op.axis_tol[seg.points], op.kinds[seg.points])


def _refine(
    robot: Robot,
    t: np.ndarray,
    sample: Sampler,
    w: np.ndarray,
    pos: np.ndarray,
    axis: np.ndarray,
    is_knot: np.ndarray,
    tol: float,
    end_mm: float,
) -> tuple[np.ndarray, ...]:
    """Insert blocks at interval midpoints until every chord is within ``CHORD_SAFETY * tol``,
    no block is longer than ``MAX_BLOCK_S``, and the first and last block (the segment starts
    and ends at rest) move the tip by at most ``end_mm``. ``sample(t) -> (w, pos, axis)``
    gives the trajectory and the intended path. Returns the refined arrays and each block's
    chord deviation (of the interval ending at it; 0 for the first).

    Each round judges only what the last round's splits changed: the two halves of a split
    interval and the junctions next to them (an interval's chord and a junction's blend
    depend on its own blocks alone)."""
    dev = chord_deviation(robot, w[:-1], w[1:], pos[:-1], pos[1:], WRITE_FRACTIONS)
    cut = blend_cut(robot, t, w)
    sharp_mm = BLEND_CUT_SHARE * end_mm / REST_BLOCK_SHARE
    while True:
        dt = np.diff(t)
        bad = ((dev > CHORD_SAFETY * tol) & (dt > 2 * MIN_BLOCK_S)) | (dt > MAX_BLOCK_S)
        ends = tip_axis(robot, w[[0, 1, -2, -1]])[0]
        travel = np.linalg.norm(ends[[1, 3]] - ends[[0, 2]], axis=1)
        bad[[0, -1]] |= (travel > end_mm) & (dt[[0, -1]] > 2 * MIN_BLOCK_S)
        # A corner the controller would cut too far: both blocks at it are split (halving
        # them halves the turn at each junction, so the cut).
        sharp = cut > sharp_mm
        bad[:-1] |= sharp & (dt[:-1] > 2 * MIN_BLOCK_S)
        bad[1:] |= sharp & (dt[1:] > 2 * MIN_BLOCK_S)
        if not bad.any():
            return t, w, pos, axis, is_knot, np.concatenate([[0.0], dev])
        at = np.flatnonzero(bad)
        tm = 0.5 * (t[at] + t[at + 1])
        wm, pm, am = sample(tm)
        t = np.insert(t, at + 1, tm)
        w = np.insert(w, at + 1, wm, axis=0)
        pos = np.insert(pos, at + 1, pm, axis=0)
        axis = np.insert(axis, at + 1, am, axis=0)
        is_knot = np.insert(is_knot, at + 1, False)
        dev, cut = _rejudged(robot, t, w, pos, at, bad, dev, cut)


def _rejudged(
    robot: Robot,
    t: np.ndarray,
    w: np.ndarray,
    pos: np.ndarray,
    at: np.ndarray,
    split: np.ndarray,
    dev: np.ndarray,
    cut: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The chord deviations ``(K - 1,)`` and blend cuts ``(K - 2,)`` of the blocks ``t (K,)``,
    ``w``, ``pos`` after the intervals ``at`` (``split``: the old intervals' mask) were halved:
    the old values where an interval or junction kept its blocks, the rest computed."""
    first = at + np.arange(len(at))  # the first half of each split interval, in the new blocks
    fresh = np.zeros(len(t) - 1, bool)
    fresh[first] = fresh[first + 1] = True
    new_dev = np.empty(len(t) - 1)
    new_dev[~fresh] = dev[~split]
    f = np.flatnonzero(fresh)
    new_dev[f] = chord_deviation(robot, w[f], w[f + 1], pos[f], pos[f + 1], WRITE_FRACTIONS)
    new_cut = np.empty(max(len(t) - 2, 0))
    if len(new_cut) == 0:
        return new_dev, new_cut
    # Junction j (block j + 1) is between intervals j and j + 1; an old one keeps its cut if
    # neither was split. Old block b is new block b + (splits before it).
    keep = ~split[:-1] & ~split[1:]
    old_j = np.flatnonzero(keep)
    new_j = old_j + np.searchsorted(at, old_j + 1)
    new_cut[new_j] = cut[old_j]
    redo = np.ones(len(new_cut), bool)
    redo[new_j] = False
    j = np.flatnonzero(redo)
    k = j[:, None] + np.arange(3)
    new_cut[j] = _blend_cut_at(robot, t[k], w[k])
    return new_dev, new_cut


def _point_row(
    rows: BlockRows,
    robot: Robot,
    op_k: int,
    i: int,
    target: _Target,
    w: np.ndarray,
    t: float,
    kind: str | None = None,
) -> None:
    """One block at tool-path point ``i`` (``target``) of operation ``op_k``, at bending
    vector ``w (6,)``."""
    letter = kind or KIND_LETTER.get(target.kind, "C")
    aim = letter in AIM_LETTERS
    rows.add(
        t=np.array([t]),
        w=w[None],
        op=np.array([op_k]),
        point=np.array([i]),
        kind=np.array([letter]),
        pos=target.position[None],
        tip=tip_axis(robot, w)[0][None] if aim else target.position[None],
        axis=target.axis[None],
        axis_tol=np.array([target.axis_tol]),
        sr=target.standoff[None] if aim and target.standoff is not None else _NAN2,
        dev=np.zeros(1),
    )


_NAN2 = np.full((1, 2), np.nan)


def _pass_rows(
    rows: BlockRows,
    robot: Robot,
    seg: PassSegment,
    knots: _Knots,
    w_prev: np.ndarray,
    path_mm: float,
    end_mm: float,
) -> None:
    """The blocks of a cutting pass after its first point (the block before is its start);
    ``knots``: what the pass's points carry besides the segment."""
    w = seg.spline(seg.s)
    w[0] = w_prev

    def sample(tm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Between tool-path points the intended path is the smooth curve the pass follows at
        # the feed (a polyline's corners cannot be taken without stopping).
        wm = seg.spline(seg.s_at(tm))
        pm, am = tip_axis(robot, wm)
        return wm, pm, am

    t, w, pos, axis, knot, dev = _refine(
        robot,
        seg.knot_times.copy(),
        sample,
        w,
        seg.positions,
        seg.axes,
        np.ones(len(seg.knot_times), bool),
        path_mm,
        end_mm,
    )
    # Interpolated blocks get the looser of the two neighbouring knots' axis tolerances.
    knot_idx = np.cumsum(knot) - 1
    tol_k = knots.axis_tol
    nxt = np.minimum(knot_idx + 1, len(tol_k) - 1)
    ax_tol = np.where(knot, tol_k[knot_idx], np.maximum(tol_k[knot_idx], tol_k[nxt]))
    kinds = KIND_LETTERS[knots.kinds]
    kind = np.where(knot, kinds[knot_idx], INTERPOLATED_PASS)
    point = np.where(knot, seg.points[knot_idx], -1)
    sl = slice(1, None)
    n = len(t) - 1
    rows.add(
        t=t[sl],
        w=w[sl],
        op=np.full(n, seg.op),
        point=point[sl],
        kind=kind[sl],
        pos=pos[sl],
        tip=pos[sl],
        axis=axis[sl],
        axis_tol=ax_tol[sl],
        sr=np.full((n, 2), np.nan),
        dev=dev[sl],
    )


def _move_rows(
    rows: BlockRows,
    robot: Robot,
    seg: MoveSegment,
    target: _Target,
    path_mm: float,
    axis_rad: float,
    end_mm: float,
) -> None:
    """The blocks of a rest-to-rest move from the last block placed to ``seg``'s point
    (``target``)."""
    w_prev, tip_prev, a_prev = rows.w[-1][-1], rows.tip[-1][-1], rows.axis[-1][-1]
    letter = KIND_LETTER.get(seg.kind, "L")
    aim = letter in AIM_LETTERS
    end_tip = tip_axis(robot, seg.w_end)[0] if aim else target.position

    def sample(tm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        wm = seg.evaluate(tm)[0]
        pm, am = tip_axis(robot, wm)
        return wm, pm, am

    t, w, pos, axis, knot, dev = _refine(
        robot,
        np.array([seg.t_start, seg.t_start + seg.duration]),
        sample,
        np.stack([w_prev, seg.w_end]),
        np.stack([tip_prev, end_tip]),
        np.stack([a_prev, target.axis]),
        np.ones(2, bool),
        path_mm,
        end_mm,
    )
    n = len(t) - 1
    tip = pos[1:].copy()
    pos = pos[1:].copy()
    pos[-1] = target.position
    sr = np.full((n, 2), np.nan)
    if aim and target.standoff is not None:
        sr[-1] = target.standoff
    rows.add(
        t=t[1:],
        w=w[1:],
        op=np.full(n, seg.op),
        point=np.where(knot[1:], seg.point, -1),
        kind=np.where(knot[1:], letter, INTERPOLATED_MOVE),
        pos=pos,
        tip=tip,
        axis=axis[1:],
        axis_tol=np.where(knot[1:], target.axis_tol, axis_rad),
        sr=sr,
        dev=dev[1:],
    )


#: Tool-path points per piece of the block placement (``place_blocks(pool=...)`` spreads the
#: pieces over the pool's processes): a piece is a run of segments of about this many points
#: that starts with a pass right after a move. Such a pass's first block is the move's end,
#: known before the move is placed, so the pieces give the whole's blocks, bit for bit.
PLACE_PIECE_POINTS: int = 65_536


def place_blocks(
    traj: Trajectory, path_mm: float, axis_rad: float, pool: parallel.Pool | None = None
) -> BlockRows:
    """The blocks of every segment of ``traj``, in time order, from its first point.

    Args:
        path_mm: path tolerance, mm (chords are split to half of it). axis_rad: the axis
            tolerance of interpolated move blocks, rad. pool: where the pieces of
            :data:`PLACE_PIECE_POINTS` run (default: here); the blocks do not depend on it.
    """
    tightest = min([path_mm, *(float(o.position_tol_mm) for o in traj.operations)])
    end_mm = REST_BLOCK_SHARE * tightest
    rows = BlockRows()
    w0 = kin.to_bending_vector(traj.operations[0].q[0])
    _point_row(rows, traj.robot, 0, 0, _Target.of(traj, 0, 0), w0, 0.0)
    segs = traj.segments
    runs = _segment_runs(segs, PLACE_PIECE_POINTS)
    # The row before each run: the first point's for the first; else the move's end before
    # it (a pass reads only the bending vector of the row before it).
    before = [(rows.w[0], rows.tip[0], rows.axis[0])]
    before += [(_move_end(segs[lo - 1])[None], _NAN3, _NAN3) for lo, _ in runs[1:]]
    work = [
        (traj.robot, [_item(traj, seg) for seg in segs[lo:hi]], b, path_mm, axis_rad, end_mm)
        for (lo, hi), b in zip(runs, before, strict=True)
    ]
    for b, part in zip(before, (pool or parallel.Pool()).map(_place_run, work), strict=True):
        if not np.array_equal(rows.w[-1][-1], b[0][0]):
            raise RuntimeError("a run of segments does not start where the last one ended")
        rows.extend(part)
    return rows


_NAN3 = np.full((1, 3), np.nan)


@dataclass(frozen=True, eq=False)
class _Target:
    """What a tool-path point carries for placing (a worker gets this, not the operation):
    ``position (3,)`` mm, ``axis (3,)``, ``axis_tol`` rad, ``standoff (2,)`` mm or None, its
    point ``kind``."""

    position: np.ndarray
    axis: np.ndarray
    axis_tol: float
    standoff: np.ndarray | None
    kind: int

    @classmethod
    def of(cls, traj: Trajectory, op_k: int, i: int) -> _Target:
        op = traj.operations[op_k]
        sr = None if op.standoff_range is None else op.standoff_range[i].copy()
        return cls(
            op.positions[i].copy(), op.axes[i].copy(), float(op.axis_tol[i]), sr, int(op.kinds[i])
        )


def _item(traj: Trajectory, seg: Segment) -> tuple[Segment, _Knots | _Target]:
    """A segment with what its points carry (:class:`_Knots` of a pass, else the
    :class:`_Target` of its point)."""
    if isinstance(seg, PassSegment):
        return seg, _Knots.of(traj, seg)
    return seg, _Target.of(traj, seg.op, seg.point)


def _move_end(seg: Segment) -> np.ndarray:
    """``(6,)`` the bending vector of a move's last block (its end: placing inserts blocks
    between a move's ends, never at them)."""
    if not isinstance(seg, MoveSegment):
        raise TypeError(f"expected a move, got {type(seg).__name__}")
    return seg.w_end


def _segment_runs(segs: tuple[Segment, ...], size: int) -> list[tuple[int, int]]:
    """``(lo, hi)`` runs of the segments of about ``size`` tool-path points each (a pass
    counts its points, a move or dwell one); a run after the first starts with a pass that
    follows a move."""
    runs, lo, count = [], 0, 0
    for k, seg in enumerate(segs):
        starts = isinstance(seg, PassSegment) and k > 0 and isinstance(segs[k - 1], MoveSegment)
        if starts and count >= size:
            runs.append((lo, k))
            lo, count = k, 0
        count += len(seg.points) if isinstance(seg, PassSegment) else 1
    runs.append((lo, len(segs)))
    return runs


def _place_run(_context: Any, piece: tuple[Any, ...]) -> BlockRows:
    """One piece of :func:`place_blocks` (any process): ``(robot, [(segment, its points'
    values)], the row before them as (w, tip, axis) (1, n) arrays, path_mm, axis_rad,
    end_mm)`` -> their blocks."""
    robot, items, (w0, tip0, axis0), path_mm, axis_rad, end_mm = piece
    rows = BlockRows(w=[w0], tip=[tip0], axis=[axis0])
    for seg, extra in items:
        if isinstance(seg, PassSegment):
            assert isinstance(extra, _Knots)  # _item pairs them so
            _pass_rows(rows, robot, seg, extra, rows.w[-1][-1], path_mm, end_mm)
            continue
        assert isinstance(extra, _Target)
        if isinstance(seg, MoveSegment):
            _move_rows(rows, robot, seg, extra, path_mm, axis_rad, end_mm)
        elif isinstance(seg, DwellSegment):
            t = seg.t_start + seg.duration
            _point_row(rows, robot, seg.op, seg.point, extra, seg.w, t, DWELL)
    for k in ("w", "tip", "axis"):  # the row before is the caller's
        getattr(rows, k).pop(0)
    return rows
