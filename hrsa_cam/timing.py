"""Time law: a jerk-limited timed trajectory in bending-vector coordinates.

Everything is timed in ``w = (u1, v1, u2, v2, u3, v3)`` (rad), where the section transforms are
smooth through a straight section and across the ``qd = +-pi/2`` edge, and where the robot's
``vel_limit``, ``acc_limit``, ``jerk_limit`` apply per component (rad/s, rad/s^2, rad/s^3).

- A cutting pass (a run of CUT points of one pass) is parameterised by the arc length ``s`` (mm)
  of the curve the tip follows; ``w(s)`` is a C2 cubic spline through the IK solutions. A path
  speed ceiling ``C(s)`` (mm/s) keeps ``|w'| sdot``, ``|w''| sdot^2 + |w'| sddot`` and
  ``|w'''| sdot^3 + 3 |w''| sdot |sddot| + |w'| |sdddot|`` within the limits, given path-space
  acceleration and jerk budgets ``A_s``, ``J_s``: a share of what the limits allow at the worst
  point (the curvature terms keep the rest; of a few shares, the one giving the fastest pass
  wins; where the ceiling binds, it is then raised while the sampled profile keeps every
  component under 95 % of its limits). The pass starts and ends at rest, cruises at the feed
  wherever ``C(s)`` allows it, and changes speed with jerk-limited S-curves (the profile
  ruckig's velocity interface gives; the tests check that). It never stops inside a pass.
- Approach, retract, link and inspection moves are rest-to-rest, time-optimal ruckig moves in
  ``w`` with phase synchronisation (a straight line in ``w``).
- Every junction is at rest with zero acceleration, so position, velocity and acceleration are
  continuous everywhere.

Joints and ``w`` here are the *commanded* ones (what the drives get, so the limits bind them);
the tip's geometry comes from the calibrated model (``Robot.commanded_*``).

Units: mm, rad, s. Nothing here writes files; :mod:`hrsa_cam.program` turns a
:class:`Trajectory` into blocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import ruckig
from scipy.interpolate import CubicSpline

from . import kinematics as kin
from . import motion, parallel
from .exceptions import InputError, ShapeError, TimingError
from .kinds import PointKind
from .progress import ProgressFn
from .robot import Robot

__all__ = [
    "DwellSegment",
    "MoveSamples",
    "MoveSegment",
    "OperationPath",
    "PassSegment",
    "Profile",
    "Trajectory",
    "scurve_distance",
    "scurve_duration",
    "scurve_reach",
    "time_operations",
]

#: Fraction of each joint limit the path speed ceiling may use; the rest absorbs the spline's
#: variation between the grid points where the ceiling is evaluated.
CEILING_SAFETY = 0.9
#: Shares of the acceleration and jerk limits given to the path's speed changes, tried per pass.
BUDGET_SHARES = (0.3, 0.5, 0.7, 0.9)
#: Where a pass's ceiling binds, it is raised while the profile sampled every RELAX_STEP_S
#: seconds uses at most RELAX_TARGET of every limit, in at most RELAX_ROUNDS tries.
RELAX_TARGET = 0.95
RELAX_STEP_S = 4e-3
RELAX_ROUNDS = 6
#: Ceiling samples per knot interval of a pass.
CEILING_GRID = 4
#: Speed levels below the feed are rounded down to powers of this ratio, so that a slowly
#: varying ceiling gives a few constant-speed regions instead of one per grid point.
LEVEL_RATIO = 0.9
#: Floor of the path speed ceiling, mm/s (a pass whose joints would need less is absurd, not
#: a reason to divide by zero).
MIN_SPEED_MM_S = 1e-6

# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True, eq=False)
class OperationPath:
    """One operation's targets and joint solutions, what the time law needs.

    Attributes:
        name: operation name. type: operation type (``raster``, ``contour``, ...).
        positions: ``(N, 3)`` tool-tip targets, part coordinates, mm.
        axes: ``(N, 3)`` unit tool-axis targets.
        kinds: ``(N,)`` point kinds (:class:`hrsa_cam.kinds.PointKind` values).
        passes: ``(N,)`` pass index of each point.
        q: ``(N, 6)`` commanded joint solutions, rad (``Robot.commanded_joints`` of the IK's).
        axis_tol: ``(N,)`` allowed tool-axis error per point, rad.
        position_tol_mm: allowed tip position error at the points, mm.
        feed_mm_s: tool-tip speed along cutting passes, mm/s.
        strategy: the strategy that served the operation (``"6dof"``, ``"none"``, ...).
        dwell_s: time to stay still at each INSPECT point, s.
        standoff_range: ``(N, 2)`` mm, the allowed tip distance along the axis from an INSPECT
            point's target (the point looked at), or None without inspect points.
        touching: whether the operation's CUT points touch the part (tip exempt from clearance).
    """

    name: str
    type: str
    positions: np.ndarray
    axes: np.ndarray
    kinds: np.ndarray
    passes: np.ndarray
    q: np.ndarray
    axis_tol: np.ndarray
    position_tol_mm: float
    feed_mm_s: float
    strategy: str = "none"
    dwell_s: float = 0.0
    standoff_range: np.ndarray | None = None
    touching: bool = True

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        n = np.asarray(self.positions).shape[0] if np.ndim(self.positions) == 2 else -1
        if n < 1:
            raise ShapeError(
                "expected (N, 3) positions with N >= 1", where=f"{self.name}.positions"
            )
        for name, shape, dtype in (
            ("positions", (n, 3), float),
            ("axes", (n, 3), float),
            ("kinds", (n,), np.int8),
            ("passes", (n,), np.int64),
            ("q", (n, 6), float),
            ("axis_tol", (n,), float),
        ):
            arr = np.array(getattr(self, name), dtype=dtype)
            if arr.shape != shape:
                raise ShapeError(f"expected {shape}, got {arr.shape}", where=f"{self.name}.{name}")
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise InputError("must be finite", where=f"{self.name}.{name}")
            arr.setflags(write=False)
            set_(self, name, arr)
        if np.any((self.kinds < PointKind.CUT) | (self.kinds > PointKind.INSPECT)):
            raise InputError("point kinds must be 0..4 (PointKind)", where=f"{self.name}.kinds")
        if self.standoff_range is not None:
            sr = np.array(self.standoff_range, dtype=float)
            if sr.shape != (n, 2) or np.any(~np.isfinite(sr[self.kinds == PointKind.INSPECT])):
                raise ShapeError(
                    f"expected ({n}, 2), got {sr.shape}", where=f"{self.name}.standoff"
                )
            sr.setflags(write=False)
            set_(self, "standoff_range", sr)
        elif np.any(self.kinds == PointKind.INSPECT):
            raise InputError("inspect points need a standoff range", where=f"{self.name}.standoff")
        if not (np.isfinite(self.feed_mm_s) and self.feed_mm_s > 0):
            raise InputError(f"must be > 0 mm/s, got {self.feed_mm_s}", where=f"{self.name}.feed")
        if not (np.isfinite(self.dwell_s) and self.dwell_s >= 0):
            raise InputError(f"must be >= 0 s, got {self.dwell_s}", where=f"{self.name}.dwell_s")

    @classmethod
    def from_joint_path(
        cls,
        robot: Robot,
        q: np.ndarray,
        *,
        name: str = "op",
        type: str = "path",
        kinds: np.ndarray | None = None,
        passes: np.ndarray | None = None,
        feed_mm_s: float = 5.0,
        axis_tol: float = 1e-3,
        position_tol_mm: float = 0.01,
        strategy: str = "6dof",
    ) -> OperationPath:
        """An operation whose targets are the FK of the given joints (all CUT, one pass)."""
        q = kin.check_joints(q)
        T = robot.commanded_tool_pose(q)
        n = len(q)
        return cls(
            name=name,
            type=type,
            positions=T[:, :3, 3],
            axes=T[:, :3, 2],
            kinds=np.zeros(n, np.int8) if kinds is None else kinds,
            passes=np.zeros(n, np.int64) if passes is None else passes,
            q=q,
            axis_tol=np.full(n, axis_tol),
            position_tol_mm=position_tol_mm,
            feed_mm_s=feed_mm_s,
            strategy=strategy,
        )


# --------------------------------------------------------------------------- 1-D profiles


def scurve_duration(dv: np.ndarray | float, acc: float, jerk: float) -> np.ndarray:
    """Time of a jerk-limited speed change by ``|dv|`` starting and ending at zero acceleration.

    With ``|dv| >= acc^2/jerk`` the acceleration saturates: ``T = |dv|/acc + acc/jerk``; else
    ``T = 2 sqrt(|dv|/jerk)``. Units follow the arguments (mm/s, mm/s^2, mm/s^3 -> s).
    """
    dv = np.abs(np.asarray(dv, dtype=float))
    sat = dv >= acc * acc / jerk
    return np.where(sat, dv / acc + acc / jerk, 2.0 * np.sqrt(dv / jerk))


def scurve_distance(v0: np.ndarray | float, v1: np.ndarray | float, acc: float, jerk: float):
    """Distance covered by that speed change: ``(v0 + v1)/2 * T`` (the profile is point-symmetric
    about its midpoint)."""
    v0, v1 = np.asarray(v0, float), np.asarray(v1, float)
    return 0.5 * (v0 + v1) * scurve_duration(v1 - v0, acc, jerk)


def _sdist(v0: float, v1: float, acc: float, jerk: float) -> float:
    """:func:`scurve_distance` for Python floats (the profile search calls it many times)."""
    d = abs(v1 - v0)
    t = d / acc + acc / jerk if d >= acc * acc / jerk else 2.0 * math.sqrt(d / jerk)
    return 0.5 * (v0 + v1) * t


def _scurve_phases(v0: float, v1: float, acc: float, jerk: float) -> list[tuple[float, float]]:
    """(jerk, duration) of the constant-jerk phases of a speed change v0 -> v1."""
    dv = v1 - v0
    if dv == 0.0:
        return []
    sgn = 1.0 if dv > 0 else -1.0
    d = abs(dv)
    if d >= acc * acc / jerk:
        tj, ta = acc / jerk, d / acc - acc / jerk
    else:
        tj, ta = math.sqrt(d / jerk), 0.0
    out = [(sgn * jerk, tj)]
    if ta > 0:
        out.append((0.0, ta))
    out.append((-sgn * jerk, tj))
    return out


def scurve_reach(v0: float, length: float, acc: float, jerk: float, vmax: float) -> float:
    """The highest speed ``<= vmax`` reachable from ``v0`` (up) within ``length``.

    Closed form: with the acceleration saturated (``dv >= acc^2/jerk``) the distance is a
    quadratic in ``dv``; otherwise ``x = sqrt(dv)`` solves ``x^3 + 2 v0 x = length sqrt(jerk)``,
    taken by Newton from above (convex, increasing). Bisection is the fallback.
    """
    if _sdist(v0, vmax, acc, jerk) <= length:
        return vmax
    c = acc * acc / jerk
    bq = 2 * v0 + c
    dv = 0.5 * (-bq + math.sqrt(max(bq * bq - 4 * (2 * v0 * c - 2 * acc * length), 0.0)))
    if dv < c:
        q = length * math.sqrt(jerk)
        x = max(q ** (1 / 3), 1e-300)
        for _ in range(50):
            step = (x**3 + 2 * v0 * x - q) / (3 * x * x + 2 * v0)
            x -= step
            if abs(step) <= 1e-15 * x:
                break
        dv = x * x
    v = min(v0 + dv * (1 - 1e-12), vmax)
    if _sdist(v0, v, acc, jerk) <= length:
        return v
    # Rounding of v - v0 pushed it just past: the answer is within a hair below v.
    lo, hi = v0, v
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _sdist(v0, mid, acc, jerk) <= length:
            lo = mid
        else:
            hi = mid
    return lo


def _peaks(
    b0: np.ndarray, b1: np.ndarray, length: np.ndarray, cap: np.ndarray, acc: float, jerk: float
) -> np.ndarray:
    """Per region, the highest cruise speed ``<= cap`` with room to go ``b0 -> v -> b1`` within
    ``length`` (bisection, all regions at once; ``max(b0, b1)`` always fits)."""

    def need(v: np.ndarray) -> np.ndarray:
        return scurve_distance(b0, v, acc, jerk) + scurve_distance(v, b1, acc, jerk)

    lo, hi = np.maximum(b0, b1), cap.copy()
    fits = need(hi) <= length
    for _ in range(44):  # 2^-44 of the range: far below any speed that matters
        mid = 0.5 * (lo + hi)
        ok = need(mid) <= length
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return np.where(fits, cap, lo)


@dataclass(frozen=True, eq=False)
class Profile:
    """A 1-D piecewise-constant-jerk motion ``s(t)``, starting at ``s = 0``.

    Attributes:
        t0, s0, v0, a0, jerk: ``(P,)`` start time (s), position (mm), speed (mm/s), acceleration
            (mm/s^2) and the constant jerk (mm/s^3) of each phase.
        duration: total time, s. length: the ``s`` reached at the end, mm.
    """

    t0: np.ndarray
    s0: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    jerk: np.ndarray
    duration: float
    length: float

    @classmethod
    def from_phases(cls, phases: Sequence[tuple[float, float]]) -> Profile:
        """Integrate ``(jerk, duration)`` phases from rest at ``s = 0``."""
        n = len(phases)
        t0, s0, v0, a0, jk = (np.zeros(n) for _ in range(5))
        t = s = v = a = 0.0
        for i, (j, d) in enumerate(phases):
            t0[i], s0[i], v0[i], a0[i], jk[i] = t, s, v, a, j
            s = s + v * d + a * d * d / 2 + j * d**3 / 6
            v = v + a * d + j * d * d / 2
            a = a + j * d
            t = t + d
        return cls(t0, s0, v0, a0, jk, float(t), float(s))

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(s, sdot, sddot, sdddot)`` at times ``t`` (clipped to the profile)."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        tau = t - self.t0[i]
        j, a, v = self.jerk[i], self.a0[i], self.v0[i]
        s = self.s0[i] + v * tau + a * tau**2 / 2 + j * tau**3 / 6
        return s, v + a * tau + j * tau**2 / 2, a + j * tau, j

    def time_at(self, s: np.ndarray) -> np.ndarray:
        """Times at which the motion reaches the (non-decreasing) positions ``s``, by bisection."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        t_end = np.append(self.t0[1:], self.duration)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        lo, hi = self.t0[i].copy(), t_end[i].copy()
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            below = self.evaluate(mid)[0] < s
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        return 0.5 * (lo + hi)


def _pass_profile(
    ceiling: np.ndarray, s_grid: np.ndarray, feed: float, acc: float, jerk: float
) -> Profile:
    """Rest-to-rest profile over ``[0, s_grid[-1]]`` under a speed ceiling sampled on a grid.

    The ceiling of a grid interval is the lower of its end values, capped by the feed and rounded
    down to a level ``feed * LEVEL_RATIO^k``; runs of equal level are regions. Boundary speeds
    come from a forward and a backward pass (each region must fit the S-curve between its two
    boundary speeds); each region then cruises at the highest speed that fits.
    """
    c = np.clip(np.minimum(ceiling[:-1], ceiling[1:]), MIN_SPEED_MM_S, feed)
    with np.errstate(divide="ignore"):
        k = np.where(c >= feed, 0.0, np.ceil(np.log(c / feed) / np.log(LEVEL_RATIO) - 1e-12))
    level = feed * LEVEL_RATIO**k
    level = np.where(c >= feed, feed, np.minimum(level, c))
    cuts = np.flatnonzero(np.diff(level) != 0) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(level)]])
    lengths = s_grid[ends] - s_grid[starts]
    caps = level[starts]
    r = len(caps)
    lengths, caps = lengths.tolist(), caps.tolist()
    b = [0.0] * (r + 1)
    for i in range(r):  # forward: how fast can we be at each boundary
        if i == r - 1:
            break
        cap = min(caps[i], caps[i + 1])
        b[i + 1] = cap if cap <= b[i] else scurve_reach(b[i], lengths[i], acc, jerk, cap)
    for i in range(r - 1, -1, -1):  # backward: slow enough to stop in time
        if b[i] > b[i + 1]:
            b[i] = scurve_reach(b[i + 1], lengths[i], acc, jerk, b[i])
    phases: list[tuple[float, float]] = []
    ba = np.array(b)
    peaks = _peaks(ba[:-1], ba[1:], np.array(lengths), np.array(caps), acc, jerk).tolist()
    for i in range(r):
        vp = peaks[i]
        up = _sdist(b[i], vp, acc, jerk)
        down = _sdist(vp, b[i + 1], acc, jerk)
        phases += _scurve_phases(b[i], vp, acc, jerk)
        cruise = lengths[i] - up - down
        if cruise > 0 and vp > 0:
            phases.append((0.0, cruise / vp))
        phases += _scurve_phases(vp, b[i + 1], acc, jerk)
    if not phases:
        phases = [(0.0, 0.0)]
    return Profile.from_phases(phases)


# --------------------------------------------------------------------------- segments


@dataclass(frozen=True, eq=False)
class PassSegment:
    """A cutting pass: ``w(t) = spline(s(t))``.

    Attributes:
        op: operation index. points: ``(K,)`` indices of the pass's knots in the operation.
        s: ``(K,)`` arc length of the knots along the tip's curve, mm.
        spline: ``w(s)``, a C2 cubic spline, rad per mm^k.
        profile: ``s(t)``. t_start: start time in the program, s.
        knot_times: ``(K,)`` time of each knot in the program, s.
        positions, axes: ``(K, 3)`` the knots' targets.
    """

    op: int
    points: np.ndarray
    s: np.ndarray
    spline: CubicSpline
    profile: Profile
    t_start: float
    knot_times: np.ndarray
    positions: np.ndarray
    axes: np.ndarray

    @property
    def duration(self) -> float:
        return self.profile.duration

    @property
    def length_mm(self) -> float:
        return float(self.s[-1])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(w, wdot, wddot)`` at program times ``t``: ``(M, 6)`` each."""
        s, sd, sdd, _ = self.profile.evaluate(np.asarray(t) - self.t_start)
        s = np.clip(s, 0.0, self.s[-1])
        d1, d2 = self.spline(s, 1), self.spline(s, 2)
        return self.spline(s), d1 * sd[:, None], d2 * (sd**2)[:, None] + d1 * sdd[:, None]

    def s_at(self, t: np.ndarray) -> np.ndarray:
        """Arc length reached at program times ``t``, mm."""
        return np.clip(self.profile.evaluate(np.asarray(t) - self.t_start)[0], 0.0, self.s[-1])


@dataclass(frozen=True, eq=False)
class MoveSegment:
    """A rest-to-rest ruckig move in ``w`` (a straight line in ``w``).

    Attributes:
        op: operation index the move leads into. point: index of the destination point in that
            operation. kind: the destination's point kind.
        w_start, w_end: ``(6,)`` rad. t_start, duration: s. trajectory: the ruckig result.
    """

    op: int
    point: int
    kind: int
    w_start: np.ndarray
    w_end: np.ndarray
    t_start: float
    duration: float
    trajectory: ruckig.Trajectory
    limits: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # ruckig's Trajectory does not pickle: a process that gets a move times it again from
        # the same input and limits (velocity, acceleration, jerk; ruckig is deterministic).
        if self.limits is None:
            raise TypeError("a move made without its limits cannot be sent to another process")
        fields = (self.op, self.point, self.kind, self.w_start, self.w_end, self.t_start)
        return _move_again, (*fields, self.duration, self.limits)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # ruckig evaluates one time per call; moves are short, so this loop is over few samples.
        tau = np.clip(np.asarray(t, dtype=float) - self.t_start, 0.0, self.duration)
        out = np.array([self.trajectory.at_time(float(x)) for x in tau]).reshape(len(tau), 3, 6)
        return out[:, 0], out[:, 1], out[:, 2]


@dataclass(frozen=True, eq=False)
class DwellSegment:
    """Standing still at an inspection point for ``duration`` s."""

    op: int
    point: int
    w: np.ndarray
    t_start: float
    duration: float

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = np.asarray(t).shape[0]
        w = np.broadcast_to(self.w, (n, 6)).copy()
        return w, np.zeros((n, 6)), np.zeros((n, 6))


Segment = PassSegment | MoveSegment | DwellSegment


@dataclass(frozen=True)
class MoveSamples:
    """Samples of the point-to-point moves, for a clearance check of their swept path.

    Attributes:
        times: ``(M,)`` s. w: ``(M, 6)`` bending vectors. q: ``(M, 6)`` joints (folded).
        tip: ``(M, 3)`` tool tip in part coordinates, mm. segment: ``(M,)`` index into
        ``Trajectory.segments``.
    """

    times: np.ndarray
    w: np.ndarray
    q: np.ndarray
    tip: np.ndarray
    segment: np.ndarray


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The timed program before blocks: segments in time order, from rest to rest.

    Attributes:
        robot: the robot the limits come from.
        operations: the inputs, in order.
        segments: passes, moves and dwells, contiguous in time from ``t = 0``.
        point_times: per operation, ``(N,)`` time at which each tool-path point is reached, s.
        duration: cycle time, s.
        feed_limited_time_s: the cycle time if every pass ran at its feed over its whole length
            (no ramps, no slow-downs), plus the moves and dwells as timed (they are time-optimal
            already). ``feed_limited_time_s / duration`` measures the time lost to the time law.
    """

    robot: Robot
    operations: tuple[OperationPath, ...]
    segments: tuple[Segment, ...]
    point_times: tuple[np.ndarray, ...]
    duration: float
    feed_limited_time_s: float
    meta: dict = field(default_factory=dict)

    @property
    def segment_starts(self) -> np.ndarray:
        return np.array([seg.t_start for seg in self.segments])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(w, wdot, wddot)`` at times ``t`` ``(M,)``: ``(M, 6)`` each, rad, rad/s, rad/s^2."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w, wd, wdd = (np.zeros((len(t), 6)) for _ in range(3))
        if not self.segments or not len(t):
            return w, wd, wdd
        idx = np.clip(np.searchsorted(self.segment_starts, t, side="right") - 1, 0, None)
        # The times of each segment, in their order, found by one stable sort (a mask per
        # segment would cost times x segments).
        order = np.argsort(idx, kind="stable")
        ks, first = np.unique(idx[order], return_index=True)
        for k, sel in zip(ks, np.split(order, first[1:]), strict=True):
            w[sel], wd[sel], wdd[sel] = self.segments[k].evaluate(t[sel])
        return w, wd, wdd

    def velocity_use(self) -> tuple[np.ndarray, ...]:
        """Per operation ``(N, 6)``: ``|w_dot| / vel_limit`` at each tool-path point."""
        return tuple(
            np.abs(self.evaluate(t)[1]) / self.robot.vel_limit if len(t) else np.zeros((0, 6))
            for t in self.point_times
        )

    def move_samples(self, step_s: float = 0.01) -> MoveSamples:
        """The moves' swept path, sampled every ``step_s`` (ends included)."""
        ts, segs = [], []
        for k, seg in enumerate(self.segments):
            if isinstance(seg, MoveSegment):
                n = max(2, int(np.ceil(seg.duration / step_s)) + 1)
                ts.append(seg.t_start + np.linspace(0.0, seg.duration, n))
                segs.append(np.full(n, k))
        if not ts:
            z = np.zeros((0, 6))
            return MoveSamples(np.zeros(0), z, z, np.zeros((0, 3)), np.zeros(0, int))
        t, seg_idx = np.concatenate(ts), np.concatenate(segs)
        w = np.concatenate(
            [self.segments[k].evaluate(tt)[0] for k, tt in zip(np.unique(seg_idx), ts, strict=True)]
        )
        q = kin.from_bending_vector(w)
        tip = (self.robot.base @ self.robot.commanded_forward_bending(w) @ self.robot.tool)[
            :, :3, 3
        ]
        return MoveSamples(t, w, q, tip, seg_idx)


# --------------------------------------------------------------------------- the time law


def _jerk_ceiling(d2: np.ndarray, d3: np.ndarray, rem: np.ndarray, acc_s: float) -> np.ndarray:
    """Largest ``V >= 0`` with ``d3 V^3 + 3 d2 acc_s V <= rem``, elementwise.

    The left side is convex and increasing in ``V``: Newton from a feasible start overshoots
    once and then falls monotonically onto the root; the last iterate is kept only if it is
    feasible, else the (feasible) start.
    """
    tiny = 1e-300
    a, b = np.maximum(d3, tiny), 3.0 * np.maximum(d2, tiny) * acc_s
    v0 = np.minimum(np.cbrt(rem / (2 * a)), rem / (2 * b))
    v = v0.copy()
    for _ in range(8):
        v = v - (a * v**3 + b * v - rem) / (3 * a * v**2 + b)
    v = v * (1 - 1e-12)
    return np.where(a * v**3 + b * v <= rem, v, v0)


def limit_use(robot: Robot, spline: CubicSpline, profile: Profile, step_s: float) -> float:
    """Largest ``|rate| / limit`` over the components of ``w(s(t))`` and over velocity,
    acceleration and jerk, from the analytic chain rule sampled every ``step_s`` (finer if a
    knot interval is shorter) and at each phase start of the profile (where the jerk of ``s(t)``
    changes)."""
    # At least two samples in every knot interval (the spline's third derivative is constant on
    # each, and jumps at the knots); the speed never exceeds the highest phase speed.
    vmax = max(float(profile.v0.max()), 1e-12)
    step_s = min(step_s, 0.5 * float(np.diff(spline.x).min()) / vmax)
    t = np.unique(np.concatenate([np.arange(0.0, profile.duration, step_s), profile.t0]))
    s, sd, sdd, sddd = profile.evaluate(t)
    s = np.clip(s, 0.0, spline.x[-1])
    d1, d2, d3 = (spline(s, k) for k in (1, 2, 3))
    sd, sdd, sddd = sd[:, None], sdd[:, None], np.broadcast_to(sddd, s.shape)[:, None]
    vel = np.abs(d1 * sd) / robot.vel_limit
    acc = np.abs(d2 * sd**2 + d1 * sdd) / robot.acc_limit
    jerk = np.abs(d3 * sd**3 + 3 * d2 * sd * sdd + d1 * sddd) / robot.jerk_limit
    return float(max(vel.max(), acc.max(), jerk.max()))


def _relax(
    robot: Robot,
    spline: CubicSpline,
    profile: Profile,
    s_grid: np.ndarray,
    feed: float,
    ceiling: np.ndarray,
    acc_s: float,
    jerk_s: float,
) -> Profile:
    """Where the ceiling binds it is conservative (the speed-change budget is held back
    everywhere). Scale it up by the margin the sampled profile leaves (jerk scales with the
    cube of the speed, the most cautious law) while the sampled use stays under
    :data:`RELAX_TARGET`; keep the fastest profile that passes."""
    use = limit_use(robot, spline, profile, RELAX_STEP_S)
    gain, step = 1.0, (RELAX_TARGET * 0.97 / use) ** (1 / 3)
    for _ in range(RELAX_ROUNDS):
        if use >= RELAX_TARGET * 0.97 or step < 1.01:
            break
        trial = _pass_profile(ceiling * gain * step, s_grid, feed, acc_s, jerk_s)
        trial_use = limit_use(robot, spline, trial, RELAX_STEP_S)
        if trial_use > RELAX_TARGET:
            step = math.sqrt(step)  # too far: try half the way (in log scale)
            continue
        gain, use = gain * step, trial_use
        step = (RELAX_TARGET * 0.97 / use) ** (1 / 3)
        if trial.duration < profile.duration:
            profile = trial
    return profile


@dataclass(frozen=True, eq=False)
class _PassShape:
    """A pass's timing apart from where it starts: ``keep (K,)`` the run's points that are
    knots (duplicates dropped), ``s (K,)`` mm, the spline ``w(s)``, the profile ``s(t)``, and
    ``knot_rel (K,)`` the knots' times from the pass's start, s."""

    keep: np.ndarray
    s: np.ndarray
    spline: CubicSpline
    profile: Profile
    knot_rel: np.ndarray


def _pass_shape(robot: Robot, positions: np.ndarray, q: np.ndarray, feed_mm_s: float) -> _PassShape:
    """The timing of a pass through ``positions (K, 3)`` with joints ``q (K, 6)`` at the
    feed: a pure function of its arguments (a pass starts and ends at rest, so it does not
    depend on what comes before it)."""
    curve = motion.pass_curve(robot, positions, q)
    s, spline = curve.s, curve.spline
    frac = np.arange(CEILING_GRID) / CEILING_GRID + 0.5 / CEILING_GRID
    s_grid = np.concatenate([(s[:-1, None] + np.diff(s)[:, None] * frac).ravel(), s[-1:]])
    s_grid = np.concatenate([[0.0], s_grid])
    d1, d2, d3 = (np.abs(spline(s_grid, k)) for k in (1, 2, 3))
    feed = feed_mm_s / max(1.0, float(motion.tip_rate(robot, spline, s_grid).max()))
    vel, acc, jerk = (
        CEILING_SAFETY * lim for lim in (robot.vel_limit, robot.acc_limit, robot.jerk_limit)
    )
    tiny = 1e-300
    d1max = np.maximum(d1.max(axis=0), tiny)
    c_v = np.min(vel / np.maximum(d1, tiny), axis=1)
    profile = None
    # The share of the acceleration and jerk limits left to speed changes (the rest bounds the
    # cruise ceiling): a bigger share gives short ramps, a smaller one a higher ceiling on
    # curved stretches. Try a few and keep the fastest profile.
    for share in sorted(BUDGET_SHARES, reverse=True):
        acc_s = share * float(np.min(acc / d1max))
        jerk_s = share * float(np.min(jerk / d1max))
        with np.errstate(divide="ignore"):
            c_a = np.min(np.sqrt((acc - d1 * acc_s) / np.maximum(d2, tiny)), axis=1)
            c_j = np.min(_jerk_ceiling(d2, d3, jerk - d1 * jerk_s, acc_s), axis=1)
        ceiling = np.minimum(np.minimum(c_v, c_a), c_j)
        trial = _pass_profile(ceiling, s_grid, feed, acc_s, jerk_s)
        if profile is None or trial.duration < profile.duration:
            profile, best = trial, (ceiling, acc_s, jerk_s)
        if np.all(ceiling >= feed):
            break  # nothing binds: the largest share (shortest ramps) is the best
    else:
        assert profile is not None  # BUDGET_SHARES is not empty
        profile = _relax(robot, spline, profile, s_grid, feed, *best)
    return _PassShape(curve.points, s, spline, profile, profile.time_at(s))


def _pass_segment(
    op_index: int, op: OperationPath, idx: np.ndarray, t_start: float, shape: _PassShape
) -> PassSegment:
    """The pass of the points ``idx`` of ``op``, timed as ``shape``, placed at ``t_start``."""
    idx = idx[shape.keep]
    knot_t = t_start + shape.knot_rel
    knot_t[0], knot_t[-1] = t_start, t_start + shape.profile.duration
    return PassSegment(
        op_index,
        idx,
        shape.s,
        shape.spline,
        shape.profile,
        t_start,
        knot_t,
        op.positions[idx],
        op.axes[idx],
    )


#: Points per piece of the time law's passes (``time_operations(jobs=N)`` spreads the pieces
#: over its processes): whole passes, grouped in order up to this many points.
TIMING_PIECE_POINTS: int = 4000

#: One pass to time: ``(positions (K, 3), q (K, 6), feed mm/s)``.
PassWork = tuple[np.ndarray, np.ndarray, float]


def _pass_runs(op: OperationPath) -> list[tuple[int, int]]:
    """``[start, stop)`` of the runs of >= 2 CUT points of one pass (the time law's passes)."""
    cut = op.kinds == PointKind.CUT
    n = len(cut)
    new = np.ones(n, dtype=bool)
    new[1:] = ~cut[1:] | ~cut[:-1] | (op.passes[1:] != op.passes[:-1])
    starts = np.flatnonzero(new)
    stops = np.append(starts[1:], n)
    keep = cut[starts] & (stops - starts >= 2)
    return list(zip(starts[keep].tolist(), stops[keep].tolist(), strict=True))


def _pass_shapes_piece(_context: object, piece: tuple[Robot, list[PassWork]]) -> list[_PassShape]:
    """One piece of the time law: the shapes of its passes, in order. The piece carries its
    robot (a few hundred bytes), so it runs in any pool, whatever the pool's context."""
    robot, work = piece
    return [_pass_shape(robot, pos, q, feed) for pos, q, feed in work]


def _pass_shapes(
    robot: Robot,
    operations: Sequence[OperationPath],
    jobs: int,
    pool: parallel.Pool | None = None,
) -> list[dict[int, _PassShape]]:
    """Per operation, the shape of each pass by its first point (:func:`_pass_runs`), the
    passes timed in pieces of whole passes up to :data:`TIMING_PIECE_POINTS` points, in
    ``pool`` (else in ``jobs`` processes)."""
    work: list[tuple[int, int, PassWork]] = []
    for k, op in enumerate(operations):
        for i, j in _pass_runs(op):
            work.append((k, i, (op.positions[i:j], op.q[i:j], op.feed_mm_s)))
    pieces: list[list[PassWork]] = []
    size = TIMING_PIECE_POINTS + 1  # a new piece at the first pass
    for _k, _i, item in work:
        if size + len(item[0]) > TIMING_PIECE_POINTS:
            pieces.append([])
            size = 0
        pieces[-1].append(item)
        size += len(item[0])
    todo = [(robot, piece) for piece in pieces]
    if pool is not None:
        shapes = pool.map(_pass_shapes_piece, todo)
    else:
        shapes = parallel.map_pieces(_pass_shapes_piece, todo, jobs, preload=(__name__,))
    out: list[dict[int, _PassShape]] = [{} for _ in operations]
    flat = [shape for part in shapes for shape in part]
    for (k, i, _item), shape in zip(work, flat, strict=True):
        out[k][i] = shape
    return out


def _move(
    robot: Robot, otg: ruckig.Ruckig, w0: np.ndarray, w1: np.ndarray, t_start: float, **kw
) -> MoveSegment:
    limits = (robot.vel_limit, robot.acc_limit, robot.jerk_limit)
    traj = _ruckig_move(otg, w0, w1, limits, kw)
    return MoveSegment(
        w_start=w0,
        w_end=w1,
        t_start=t_start,
        duration=float(traj.duration),
        trajectory=traj,
        limits=limits,
        **kw,
    )


def _ruckig_move(
    otg: ruckig.Ruckig,
    w0: np.ndarray,
    w1: np.ndarray,
    limits: tuple[np.ndarray, np.ndarray, np.ndarray],
    where: dict[str, Any],
) -> ruckig.Trajectory:
    """ruckig's rest-to-rest, phase-synchronised move ``w0 -> w1`` ``(6,)`` rad under the
    velocity, acceleration and jerk limits ``(6,)`` each."""
    inp = ruckig.InputParameter(6)
    inp.current_position = w0.tolist()
    inp.target_position = w1.tolist()
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (x.tolist() for x in limits)
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(6)
    result = otg.calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TimingError(f"ruckig could not time a move ({result}) into {where}")
    return traj


def _move_again(
    op: int,
    point: int,
    kind: int,
    w0: np.ndarray,
    w1: np.ndarray,
    t_start: float,
    duration: float,
    limits: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> MoveSegment:
    """A :class:`MoveSegment` unpickled: timed again from its input, to the same duration."""
    where = {"op": op, "point": point, "kind": kind}
    traj = _ruckig_move(ruckig.Ruckig(6), w0, w1, limits, where)
    if float(traj.duration) != duration:
        raise TimingError(f"a move timed again took {traj.duration!r} s, not {duration!r} s")
    return MoveSegment(op, point, kind, w0, w1, t_start, duration, traj, limits)


@dataclass(eq=False)
class _Timeline:
    """Segments under construction: the time ``t`` (s) and the bending vector ``w_now`` (rad)
    reached so far, and the feed-limited time (s) of what is placed."""

    robot: Robot
    otg: ruckig.Ruckig
    segments: list[Segment] = field(default_factory=list)
    t: float = 0.0
    feed_time: float = 0.0
    w_now: np.ndarray | None = None

    def add(self, seg: Segment, feed_time: float) -> None:
        self.segments.append(seg)
        self.feed_time += feed_time
        self.t += seg.duration

    def move_to(self, w: np.ndarray, op: int, point: int, kind: int) -> None:
        """A rest-to-rest move to ``w (6,)`` if it is not where the timeline is."""
        if self.w_now is not None and np.max(np.abs(w - self.w_now)) > 0.0:
            seg = _move(self.robot, self.otg, self.w_now, w, self.t, op=op, point=point, kind=kind)
            self.add(seg, seg.duration)


def _time_operation(
    line: _Timeline, k: int, op: OperationPath, shapes: dict[int, _PassShape]
) -> np.ndarray:
    """Append operation ``k``'s segments to ``line`` (its passes timed already: ``shapes`` by
    first point); returns ``(N,)`` its points' times, s."""
    n = len(op.q)
    times = np.zeros(n)
    w_all = kin.to_bending_vector(op.q)
    runs = dict(_pass_runs(op))  # the passes, as shapes has them: start -> stop
    i = 0
    while i < n:  # a step per pass or point off a pass
        j = runs.get(i, i + 1)
        line.move_to(w_all[i], k, i, int(op.kinds[i]))
        if j - i >= 2:
            seg = _pass_segment(k, op, np.arange(i, j), line.t, shapes[i])
            line.add(seg, seg.length_mm / op.feed_mm_s)
            # Points dropped as duplicates take the time of the knot before them.
            times[i:j] = seg.knot_times[np.searchsorted(seg.points, np.arange(i, j), "right") - 1]
            line.w_now = w_all[seg.points[-1]]
        else:
            times[i] = line.t
            line.w_now = w_all[i]
            if op.kinds[i] == PointKind.INSPECT and op.dwell_s > 0:
                line.add(DwellSegment(k, i, line.w_now, line.t, op.dwell_s), op.dwell_s)
        i = j
    return times


def time_operations(
    robot: Robot,
    operations: Sequence[OperationPath],
    *,
    meta: dict | None = None,
    progress: ProgressFn | None = None,
    jobs: int = 1,
    pool: parallel.Pool | None = None,
) -> Trajectory:
    """Time a job's operations in order, from rest at the first point to rest at the last.

    Args:
        robot: limits (``vel_limit``, ``acc_limit``, ``jerk_limit`` on ``w``) and geometry.
        operations: the operations, each with its points, kinds, passes and joints.
        meta: what the program header records about the job (name, sha256, tolerances).
        progress: optional ``progress(done, total, label)``.
        jobs: processes for the passes (``0``: every core). Each pass starts and ends at
            rest, so it is timed on its own; the passes go in pieces of whole passes up to
            :data:`TIMING_PIECE_POINTS` points whatever ``jobs`` is, and the moves between
            them are placed here in order: the trajectory is the same for any ``jobs``.
        pool: an open :class:`~hrsa_cam.parallel.Pool` to run the passes in instead of one
            of ``jobs`` opened for the call (:func:`hrsa_cam.pipeline.run_job`: one pool for
            the whole job); its context is not used.

    Returns:
        The :class:`Trajectory`. Each run of >= 2 CUT points of one pass is a
        :class:`PassSegment`; every other point is a waypoint reached by a rest-to-rest
        :class:`MoveSegment`; INSPECT points get a :class:`DwellSegment` if ``dwell_s > 0``.
    """
    if not operations:
        raise InputError("no operations to time", where="operations")
    line = _Timeline(robot, ruckig.Ruckig(6))
    point_times: list[np.ndarray] = []
    total = sum(len(op.q) for op in operations)
    done = 0
    shapes = _pass_shapes(robot, operations, jobs, pool)
    for k, op in enumerate(operations):
        point_times.append(_time_operation(line, k, op, shapes[k]))
        done += len(op.q)
        if progress is not None:
            progress(done, total, f"timing {op.name}")
    return Trajectory(
        robot=robot,
        operations=tuple(operations),
        segments=tuple(line.segments),
        point_times=tuple(point_times),
        duration=float(line.t),
        feed_limited_time_s=float(line.feed_time),
        meta=dict(meta or {}),
    )
