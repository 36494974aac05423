"""Where the tool tip can be for a job's tool axes, and how far its points are from there.

A CAM user places the part (or the arm's base) before anything else; this module answers "where
must the part be?" for the job as written.

- :func:`axis_band`: for one tool axis ``a`` (part coordinates), the tips the arm can put there
  with its tool axis exactly ``a``: sections 1-2 are sampled in their joint limits, and section 3
  is solved in closed form to turn the end effector's z onto ``a`` (a constant-curvature
  section's end z is ``(cos qd sin qb, sin qd sin qb, cos qb)`` in its base frame). Each tip is
  described by ``along``, its distance from the base along ``a``, and ``lateral``, its distance
  from the line through the base along ``a``. With the tool axis along the base z and three
  100 mm sections, only about 270-300 mm out is reachable: the band is thin.
- :func:`job_reach`: the job's tool axes grouped (within :data:`GROUP_ANGLE_DEG`), a band per
  group, and for every tool-path point (approach and retract too) the distance from its tip
  target to the nearest tip the arm reaches with that point's own axis: a 6-DoF solve that
  holds the axis (least squares weighted :data:`AXIS_WEIGHT` per rad against 1 per mm),
  started from the band's nearest sample, and again with the solver's restarts where that
  leaves it out of tolerance. It is an upper bound of the true distance (a local optimum); 0 (within
  the position tolerance) means reachable, with any strategy's 6 DoF, before limits of
  clearance. For ``inspect`` the tip target is the mid-standoff point on the line of sight.

The band supports tools whose axis is the end effector's z (``robot.tool.axis: [0, 0, 1]``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from . import ik
from . import kinematics as kin
from . import toolpath as tp_mod
from .exceptions import InputError
from .geometry import angle_between, unit_rows
from .job import Job

__all__ = ["AxisBand", "OperationReach", "axis_band", "job_reach"]

#: Tool axes within this angle of a group's first axis share its band, deg.
GROUP_ANGLE_DEG: float = 10.0
#: Most axis groups drawn and tabulated (the points of the rest use the nearest group's seeds).
MAX_GROUPS: int = 6
#: Samples of sections 1-2 per band.
BAND_SAMPLES: int = 40_000
#: Least-squares weight of the axis error, per rad, against 1 per mm of position.
AXIS_WEIGHT: float = 1.0e4


@dataclass(frozen=True, eq=False)
class AxisBand:
    """Reachable tips with the tool axis held along ``axis``.

    Attributes:
        axis: ``(3,)`` unit tool axis, part coords.
        tips: ``(M, 3)`` sampled reachable tips, part coords, mm.
        q: ``(M, 6)`` their joints, rad.
        along: ``(M,)`` mm, ``(tip - base) . axis``. lateral: ``(M,)`` mm, the distance of the
            tip from the line through the base along the axis.
    """

    axis: np.ndarray
    tips: np.ndarray
    q: np.ndarray
    along: np.ndarray
    lateral: np.ndarray

    def rows(self, n: int = 8) -> list[tuple[float, float, float, float]]:
        """``n`` slices of the band along the axis: ``(along_lo, along_hi, lateral_lo,
        lateral_hi)`` mm each (slices without samples are left out)."""
        if not len(self.along):
            return []
        edges = np.linspace(self.along.min(), self.along.max(), n + 1)
        out = []
        for lo, hi in itertools.pairwise(edges):
            m = (self.along >= lo) & (self.along <= hi)
            if np.any(m):
                lat = self.lateral[m]
                out.append((float(lo), float(hi), float(lat.min()), float(lat.max())))
        return out


@dataclass(frozen=True, eq=False)
class OperationReach:
    """How far an operation's points are from reachable.

    Attributes:
        name: the operation. group: ``(K,)`` the axis group of each point.
        index: ``(K,)`` the points' indices in the operation's tool path.
        targets: ``(K, 3)`` tip targets, part coords, mm.
        distance: ``(K,)`` mm from each target to the nearest reachable tip with its axis
            (an upper bound; NaN where the solve did not hold the axis).
        nearest: ``(K, 3)`` that tip, part coords, mm.
        tolerance: the operation's position tolerance, mm.
    """

    name: str
    index: np.ndarray
    group: np.ndarray
    targets: np.ndarray
    distance: np.ndarray
    nearest: np.ndarray
    tolerance: float

    @property
    def reachable(self) -> np.ndarray:
        """``(K,)`` bool: within the position tolerance of a reachable tip."""
        return self.distance <= self.tolerance

    def shift(self) -> np.ndarray:
        """``(3,)`` mm: the mean move from the unreachable targets to their nearest reachable
        tips (moving the part by it brings them nearer); zeros when every point is reachable."""
        bad = ~self.reachable & np.isfinite(self.distance)
        if not np.any(bad):
            return np.zeros(3)
        return (self.nearest[bad] - self.targets[bad]).mean(axis=0)


def _section3(R2: np.ndarray, axis_stage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Section-3 joints turning the end z onto ``axis_stage (3,)``, from the frames ``R2
    (M, 3, 3)`` at the end of section 2: ``(qd3 (M,), qb3 (M,))``, with ``|qd3| <= pi/2``."""
    b = np.einsum("mji,j->mi", R2, axis_stage)
    qb = np.arccos(np.clip(b[:, 2], -1.0, 1.0))
    qd = np.arctan2(b[:, 1], b[:, 0])
    flip = np.abs(qd) > math.pi / 2
    qd = np.where(flip, qd - np.sign(qd) * math.pi, qd)
    return qd, np.where(flip, -qb, qb)


def axis_band(job: Job, axis: np.ndarray, samples: int = BAND_SAMPLES, seed: int = 0) -> AxisBand:
    """The reachable tips with the tool axis along ``axis (3,)`` (part coords); see the module
    docstring. Deterministic for a given ``seed``."""
    robot = job.robot
    if not np.allclose(robot.tool[:3, 2], [0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(
            "hrsa reach supports tools whose axis is the end effector's z", where="robot.tool.axis"
        )
    a = unit_rows(np.asarray(axis, dtype=float)[None])[0]
    a_stage = robot.base[:3, :3].T @ a
    lim = robot.actual_joint_limits  # actual joints; the limits bind the commanded ones
    rng = np.random.default_rng(seed)
    q = np.zeros((int(samples), 6))
    q[:, :4] = rng.uniform(lim[:4, 0], lim[:4, 1], size=(int(samples), 4))
    R2 = kin.frames(q, robot.lengths)[:, 5, :3, :3]  # the tip frame of section 2
    q[:, 4], q[:, 5] = _section3(R2, a_stage)
    ok = robot.commanded_within_limits(q, tol=1e-12)
    q = q[ok]
    tips = robot.tool_pose(q)[:, :3, 3]
    rel = tips - robot.base[:3, 3]
    along = rel @ a
    lateral = np.linalg.norm(rel - along[:, None] * a, axis=1)
    return AxisBand(a, tips, q, along, lateral)


def _group_axes(axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy groups of unit axes ``(N, 3)`` within :data:`GROUP_ANGLE_DEG` of a group's first
    axis: ``(representatives (G, 3), group (N,))``; past :data:`MAX_GROUPS` groups, a point
    joins the nearest one."""
    reps: list[np.ndarray] = []
    group = np.zeros(len(axes), dtype=int)
    tol = math.radians(GROUP_ANGLE_DEG)
    for i, a in enumerate(axes):
        ang = angle_between(np.asarray(reps).reshape(-1, 3), np.broadcast_to(a, (len(reps), 3)))
        if len(ang) and (np.min(ang) <= tol or len(reps) >= MAX_GROUPS):
            group[i] = int(np.argmin(ang))
        else:
            reps.append(a)
            group[i] = len(reps) - 1
    return np.asarray(reps).reshape(-1, 3), group


@dataclass(frozen=True, eq=False)
class _Targets:
    """One operation's tool-path points: ``index (K,)``, tip targets ``pos (K,
    3)`` (inspect: mid-standoff on the nominal line of sight), ``axes (K, 3)``, and for inspect
    the points looked at ``looked (K, 3)`` and the ``standoff_range (K, 2)``."""

    index: np.ndarray
    pos: np.ndarray
    axes: np.ndarray
    looked: np.ndarray | None = None
    standoff_range: np.ndarray | None = None


def _op_targets(job: Job, k: int) -> _Targets:
    """The :class:`_Targets` of operation ``k``."""
    tp = tp_mod.build(job.operations[k], job)
    idx = np.arange(len(tp))  # approach and retract points must be reached too
    pos, ax = tp.positions[idx], tp.axes[idx]
    if tp.standoff_range is None:
        return _Targets(idx, pos, ax)
    sr = tp.standoff_range[idx]
    return _Targets(idx, pos - sr.mean(axis=1)[:, None] * ax, ax, pos, sr)


def _aim_distances(job: Job, t: _Targets) -> tuple[np.ndarray, np.ndarray]:
    """Inspect points: a 6-DoF aim solve; the distance is the target's miss from the line of
    sight and the standoff's excess beyond its range, combined (``hypot``); and the tip."""
    assert t.looked is not None and t.standoff_range is not None
    robot = job.robot
    T = robot.to_stage_frame(tp_mod.pose_frames(t.looked, t.axes))
    q = ik.solve(
        T,
        6,
        lengths=robot.lengths,
        task="aim",
        tool=robot.tool,
        joint_limits=robot.actual_joint_limits,
    ).q
    F = robot.tool_pose(q)
    z, d = F[:, :3, 2], t.looked - F[:, :3, 3]
    s = np.einsum("ni,ni->n", d, z)
    miss = np.linalg.norm(d - s[:, None] * z, axis=1)
    excess = np.maximum.reduce([t.standoff_range[:, 0] - s, s - t.standoff_range[:, 1], 0 * s])
    return np.hypot(miss, excess), F[:, :3, 3]


def _axis_solve(
    job: Job, targets: np.ndarray, axes: np.ndarray, seeds: np.ndarray, restarts: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """One axis-holding 6-DoF solve: ``(distance (K,), tip (K, 3))``, NaN where the axis is
    not held within the job's axis tolerance."""
    robot = job.robot
    T = robot.to_stage_frame(tp_mod.pose_frames(targets, axes))
    q = ik.solve(
        T,
        6,
        lengths=robot.lengths,
        seed=seeds,
        task="axis",
        tool=robot.tool,
        joint_limits=robot.actual_joint_limits,
        restarts=restarts,
        weights=(1.0, AXIS_WEIGHT),
    ).q
    F = robot.tool_pose(q)
    held = angle_between(F[:, :3, 2], axes) <= job.tolerances.axis_rad
    return np.where(held, np.linalg.norm(F[:, :3, 3] - targets, axis=1), np.nan), F[:, :3, 3]


def _distances(
    job: Job, targets: np.ndarray, axes: np.ndarray, seeds: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(distance (K,), nearest (K, 3))``: a 6-DoF solve per target that holds its axis, from
    the band's nearest sample; targets left farther than ``tol`` are solved again with the
    solver's restarts, and the nearer result kept."""
    dist, tip = _axis_solve(job, targets, axes, seeds, 0)
    again = np.flatnonzero(~(dist <= tol))
    if len(again):
        d2, t2 = _axis_solve(job, targets[again], axes[again], seeds[again], None)
        better = ~(dist[again] <= d2)
        dist[again[better]], tip[again[better]] = d2[better], t2[better]
    return dist, tip


def _nearest_axis(reps: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """``(N,)`` index of the representative ``(G, 3)`` nearest in angle to each axis."""
    return np.argmax(unit_rows(axes) @ unit_rows(reps).T, axis=1)


def job_reach(
    job: Job, samples: int = BAND_SAMPLES, axes: np.ndarray | None = None
) -> tuple[list[AxisBand], list[OperationReach]]:
    """Bands for the job's tool-axis groups and each operation's distances (module docstring).

    ``axes (G, 3)`` (part coords), if given, are the bands' axes instead of the job's groups;
    each point is then grouped with the nearest (its distance still uses its own axis).
    """
    per_op = [_op_targets(job, k) for k in range(len(job.operations))]
    all_axes = np.vstack([t.axes for t in per_op])
    if axes is None:
        reps, group = _group_axes(all_axes)
    else:
        reps = unit_rows(np.asarray(axes, dtype=float).reshape(-1, 3))
        group = _nearest_axis(reps, all_axes)
    bands = [axis_band(job, a, samples) for a in reps]
    trees = [cKDTree(b.tips) if len(b.tips) else None for b in bands]
    out, start = [], 0
    for k, t in enumerate(per_op):
        g = group[start : start + len(t.pos)]
        start += len(t.pos)
        seeds = np.zeros((len(t.pos), 6))
        for j in np.unique(g):
            tree, m = trees[j], g == j
            if tree is not None:
                seeds[m] = bands[j].q[tree.query(t.pos[m])[1]]
        tol = job.tolerances_for(job.operations[k]).position_mm
        dist, nearest = _distances(job, t.pos, t.axes, seeds, tol)
        if t.looked is not None:
            # Inspection: any line of sight through the target will do, not only the nominal.
            d_aim, tip_aim = _aim_distances(job, t)
            better = ~(dist <= d_aim)
            dist = np.where(better, d_aim, dist)
            nearest = np.where(better[:, None], tip_aim, nearest)
        if t.standoff_range is not None:
            # Inspection: position_mm does not apply; the miss the aim tolerance allows does.
            tol = float(t.standoff_range.mean()) * math.tan(
                job.tolerances_for(job.operations[k]).axis_rad
            )
        out.append(OperationReach(job.operations[k].name, t.index, g, t.pos, dist, nearest, tol))
    return bands, out
