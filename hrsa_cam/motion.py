"""The motion the program commands between tool-path points, in bending-vector coordinates.

Two kinds of motion exist (see :mod:`hrsa_cam.timing`):

- a cutting pass is a C2 cubic spline ``w(s)`` through the IK solutions of its points,
  parameterised by the arc length ``s`` (mm) of the curve the tool tip follows
  (:func:`pass_curve`);
- approach, retract, link and inspection moves are straight lines in ``w``
  (:func:`move_line`).

The time law and the planner both build the curves here, so that the planner judges exactly
the curve the program will command. Units: mm and radians. Joints and bending vectors here are
the commanded ones (the program's); the arm's geometry is the calibrated model's (``Robot``:
``commanded_forward_bending``, ``actual_bending``, ``actual_joints``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from . import kinematics as kin
from .exceptions import ShapeError
from .robot import Robot

__all__ = [
    "DUPLICATE_MM",
    "PassCurve",
    "curve_length",
    "move_line",
    "pass_curve",
    "tip_rate",
]

#: Consecutive targets closer than this are one point of the pass (mm).
DUPLICATE_MM = 1e-9


def tip_rate(robot: Robot, spline: CubicSpline, s: np.ndarray) -> np.ndarray:
    """``|d tip / ds|`` of the tool tip along ``w(s)``, ``(M,)`` (1 for unit-speed curves)."""
    return _tip_rate_w(robot, spline(s), spline(s, 1))


def _tip_rate_w(robot: Robot, w: np.ndarray, dw: np.ndarray) -> np.ndarray:
    """``|d tip / ds|`` at bending vectors ``w (M, 6)`` moving at ``dw (M, 6)`` per mm."""
    J = robot.commanded_bending_jacobian(w)
    v = np.einsum("mij,mj->mi", J[:, :3], dw)
    if not np.any(robot.tool[:3, 3]) and np.all(np.isfinite(J)):
        # A tip at the end effector's origin has no lever: om x 0 is a zero vector, and v
        # plus it is v up to the sign of a zero, so the norm is the same, bit for bit.
        return np.linalg.norm(v, axis=1)
    T = robot.commanded_forward_bending(w)
    lever = T[:, :3, :3] @ robot.tool[:3, 3]
    om = np.einsum("mij,mj->mi", J[:, 3:], dw)
    return np.linalg.norm(v + np.cross(om, lever), axis=1)


def curve_length(robot: Robot, spline: CubicSpline, s: np.ndarray) -> np.ndarray:
    """Arc length of the tip's curve at the knots ``s``, mm (3-point Gauss-Legendre per
    interval)."""
    h = np.diff(s)
    nodes = np.array([0.5 - math.sqrt(0.15), 0.5, 0.5 + math.sqrt(0.15)])
    weights = np.array([5.0, 8.0, 5.0]) / 18.0
    at = (s[:-1, None] + h[:, None] * nodes).ravel()
    rate = tip_rate(robot, spline, at).reshape(-1, 3)
    # Strictly increasing even where the tip all but stops (the spline needs it).
    return np.concatenate([[0.0], np.cumsum(np.maximum(h * (rate @ weights), 1e-6 * h))])


@dataclass(frozen=True, eq=False)
class PassCurve:
    """The commanded curve of one cutting pass: ``w(s)``.

    Attributes:
        points: ``(K,)`` indices (into the positions given to :func:`pass_curve`) of the knots,
            consecutive duplicates (closer than :data:`DUPLICATE_MM`) dropped.
        s: ``(K,)`` arc length of the knots along the tip's curve, mm (strictly increasing).
        spline: ``w(s)``, a C2 cubic spline (not-a-knot ends), rad per mm^k.
    """

    points: np.ndarray
    s: np.ndarray
    spline: CubicSpline

    def sample(self, per_interval: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``per_interval`` samples in every knot interval, the interval's start included, and
        the last knot.

        Returns:
            ``w (M, 6)`` rad, ``interval (M,)`` int (knot interval ``i`` runs from knot ``i``
            to ``i + 1``; the last knot has interval ``K - 2``) and ``frac (M,)`` in
            ``[0, 1]``, the fraction of the interval's arc length, with
            ``M = (K - 1) * per_interval + 1``.
        """
        if per_interval < 1:
            raise ShapeError(f"per_interval must be >= 1, got {per_interval}")
        n = len(self.s) - 1
        frac = np.tile(np.arange(per_interval) / per_interval, n)
        interval = np.repeat(np.arange(n), per_interval)
        frac = np.append(frac, 1.0)
        interval = np.append(interval, n - 1)
        at = self.s[interval] + frac * (self.s[interval + 1] - self.s[interval])
        return self.spline(at), interval, frac


def pass_curve(robot: Robot, positions: np.ndarray, q: np.ndarray) -> PassCurve:
    """The curve the time law commands through the points of one pass.

    Args:
        robot: the robot (lengths and tool, for the tip's arc length).
        positions: ``(K, 3)`` tool-tip targets of the pass, mm (at least two distinct).
        q: ``(K, 6)`` their commanded joints, rad (``Robot.commanded_joints``; the tip's
            geometry is the calibrated model's).

    Returns:
        The :class:`PassCurve`: ``w(s)`` through ``to_bending_vector(q)``, with ``s`` the arc
        length of the tip's curve at the knots (the polyline's length, then one fixed-point
        step onto the length of the curve the tip follows; that leaves ``|d tip / ds|``
        within ~1e-4 of 1).
    """
    positions = np.asarray(positions, dtype=float)
    q = np.asarray(q, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or q.shape != (len(positions), 6):
        raise ShapeError(
            f"expected (K, 3) positions and (K, 6) q, got {positions.shape}, {q.shape}"
        )
    step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    keep = np.concatenate([[True], step > DUPLICATE_MM])
    idx = np.flatnonzero(keep)
    pos = positions[idx]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    w = kin.to_bending_vector(q[idx])
    s = curve_length(robot, CubicSpline(s, w, axis=0), s)
    return PassCurve(points=idx, s=s, spline=CubicSpline(s, w, axis=0))


def pass_curves(
    robot: Robot, positions: np.ndarray, q: np.ndarray, runs: list[np.ndarray]
) -> list[PassCurve]:
    """:func:`pass_curve` of each run of point indices (``(K,)``, K >= 2), with the tip-rate
    evaluations of all runs in one batch: the same curves, bit for bit (the tests check it),
    at a fraction of the cost for many short passes."""
    nodes = np.array([0.5 - math.sqrt(0.15), 0.5, 0.5 + math.sqrt(0.15)])
    weights = np.array([5.0, 8.0, 5.0]) / 18.0
    parts = []
    for run in runs:
        pos = positions[run]
        step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        idx = np.flatnonzero(np.concatenate([[True], step > DUPLICATE_MM]))
        pos = pos[idx]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
        w = kin.to_bending_vector(q[run][idx])
        h = np.diff(s)
        at = (s[:-1, None] + h[:, None] * nodes).ravel()
        first = CubicSpline(s, w, axis=0)
        parts.append((idx, s, w, h, first(at), first(at, 1)))
    if not parts:
        return []
    rates = _tip_rate_w(
        robot, np.concatenate([p[4] for p in parts]), np.concatenate([p[5] for p in parts])
    )
    out, k = [], 0
    for idx, s, w, h, w_at, _ in parts:
        rate = rates[k : k + len(w_at)].reshape(-1, 3)
        k += len(w_at)
        s = np.concatenate([[0.0], np.cumsum(np.maximum(h * (rate @ weights), 1e-6 * h))])
        out.append(PassCurve(points=idx, s=s, spline=CubicSpline(s, w, axis=0)))
    return out


def move_line(w0: np.ndarray, w1: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spread on the straight line in ``w`` from ``w0 (6,)`` to
    ``w1 (6,)``, both ends included (``n >= 2``): ``(n, 6)`` rad. The time law's
    rest-to-rest moves follow this line (phase-synchronised ruckig moves)."""
    if n < 2:
        raise ShapeError(f"a move line needs n >= 2 samples, got {n}")
    t = np.linspace(0.0, 1.0, n)[:, None]
    w0, w1 = np.asarray(w0, dtype=float), np.asarray(w1, dtype=float)
    return w0 + t * (w1 - w0)


# --------------------------------------------------------------------------- judging the motion

#: Samples per knot interval at which the pass curves are judged (the program's blocks are
#: about one per point on rasters: the independent dense check samples 16 per block).
JUDGE_SAMPLES = 16
#: Slack on the joint limits along the curves, rad: 1e-5 deg, ten times the resolution of the
#: program's joint words (1e-6 deg); the spline through points on a limit may bulge past it
#: by rounding-level amounts (5.6e-6 deg on a pass held at qb3 = 90 deg).
LIMIT_SLACK_RAD = math.radians(1e-5)

#: The gouge stand-in takes every GOUGE_STRIDE-th of those samples (its distance queries
#: are the expensive part): 8 per interval.
GOUGE_STRIDE = 2


def pass_runs(kinds: np.ndarray, passes: np.ndarray) -> list[np.ndarray]:
    """Index runs ``(K,)`` of consecutive CUT points of one pass with ``K >= 2``: the cutting
    passes the time law times as splines (PointKind.CUT is 0)."""
    cut = np.asarray(kinds) == 0
    passes = np.asarray(passes)
    n = len(cut)
    same = np.zeros(max(n - 1, 0), dtype=bool)
    if n > 1:
        same = cut[:-1] & cut[1:] & (passes[:-1] == passes[1:])
    # runs of True in `same`: interval i joins points i and i + 1
    edges = np.flatnonzero(np.diff(np.concatenate([[0], same.astype(np.int8), [0]])))
    return [np.arange(a, b + 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


@dataclass(frozen=True, eq=False)
class CurveSamples:
    """Samples of the pass curves of an operation.

    Attributes:
        w: ``(M, 6)`` bending vectors, rad. start, end: ``(M,)`` operation indices of the two
        points whose knot interval holds the sample. frac: ``(M,)`` fraction of the interval's
        arc length.
    """

    w: np.ndarray
    start: np.ndarray
    end: np.ndarray
    frac: np.ndarray


def sample_runs(
    robot: Robot, positions: np.ndarray, q: np.ndarray, runs: list[np.ndarray], per: int
) -> CurveSamples:
    """The pass curves of ``runs`` (see :func:`pass_runs`), ``per`` samples per interval (its
    start included; each run's last knot too)."""
    ws, starts, ends, fracs = [], [], [], []
    for run, curve in zip(runs, pass_curves(robot, positions, q, runs), strict=True):
        if len(curve.points) < 2:
            continue
        w, interval, frac = curve.sample(per)
        knots = run[curve.points]
        ws.append(w)
        starts.append(knots[interval])
        ends.append(knots[interval + 1])
        fracs.append(frac)
    if not ws:
        z = np.zeros(0, dtype=np.intp)
        return CurveSamples(np.zeros((0, 6)), z, z, np.zeros(0))
    return CurveSamples(
        np.concatenate(ws), np.concatenate(starts), np.concatenate(ends), np.concatenate(fracs)
    )


def _rotate(r: tuple[np.ndarray, ...], x: list[np.ndarray]) -> list[np.ndarray]:
    """A section's rotation (its six distinct entries ``r00, r01, r02, r11, r12, r22``; the
    matrix is symmetric but for the signs of ``r20, r21``) applied to vectors ``x``."""
    r00, r01, r02, r11, r12, r22 = r
    return [
        r00 * x[0] + r01 * x[1] + r02 * x[2],
        r01 * x[0] + r11 * x[1] + r12 * x[2],
        -r02 * x[0] - r12 * x[1] + r22 * x[2],
    ]


def tip_and_axis(robot: Robot, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool tip ``(M, 3)`` mm and tool axis ``(M, 3)`` in part coordinates of bending vectors
    ``(M, 6)``: the section transforms of :func:`hrsa_cam.kinematics.section_bending_transform`
    applied to the two vectors only, elementwise (no batched 4x4 products: ~10x faster on
    the 10^5 samples a pass check takes). Equal to
    ``base @ robot.commanded_forward_bending(w) @ tool`` to
    rounding (the tests check it)."""
    w = robot.actual_bending(w) if robot.is_calibrated else np.asarray(w, dtype=float)
    p = [np.full(len(w), c) for c in robot.tool[:3, 3]]
    z = [np.full(len(w), c) for c in robot.tool[:3, 2]]
    for k in (2, 1, 0):
        u, v = w[:, 2 * k], w[:, 2 * k + 1]
        theta = np.hypot(u, v)
        g, h = np.sinc(theta / np.pi), 0.5 * np.sinc(theta / (2 * np.pi)) ** 2
        r = (1.0 - h * u * u, -h * u * v, g * u, 1.0 - h * v * v, g * v, np.cos(theta))
        length = float(robot.lengths[k])
        z, p = _rotate(r, z), _rotate(r, p)
        p = [p[0] + length * h * u, p[1] + length * h * v, p[2] + length * g]
    R, t = robot.base[:3, :3], robot.base[:3, 3]
    return np.stack(p, axis=1) @ R.T + t, np.stack(z, axis=1) @ R.T


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors on the great circles from ``a`` to ``b`` ``(M, 3)`` at ``t (M,)``."""
    cos = np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)
    om = np.arccos(cos)
    sin = np.sin(om)
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    ka = np.where(small, 1.0 - t, np.sin((1.0 - t) * om) / safe)
    kb = np.where(small, t, np.sin(t * om) / safe)
    out = ka[:, None] * a + kb[:, None] * b
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def chord_deviation(
    tips: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance ``(M,)`` mm of ``tips (M, 3)`` from the segments ``[a, b]`` ``(M, 3)`` and the
    parameter ``(M,)`` in ``[0, 1]`` of the closest segment point."""
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    tau = np.clip(np.einsum("ij,ij->i", tips - a, d) / dd, 0.0, 1.0)
    return np.linalg.norm(tips - (a + tau[:, None] * d), axis=1), tau


def within_limits_w(robot: Robot, w: np.ndarray) -> np.ndarray:
    """``(M,)`` bool: the bending vectors ``(M, 6)`` are joints within the robot's limits.

    The folded joints (``qd`` in ``(-pi/2, pi/2]``) are the only representation within the
    model's range, so this is exact. For a straight line in ``w`` it holds everywhere between
    two ends that satisfy it when the ``qd`` limits are the full ``+-90`` deg: each section's
    allowed set is then the disc ``|(u, v)| <= qb_max`` (convex).
    """
    return robot.within_limits(kin.from_bending_vector(w), tol=LIMIT_SLACK_RAD)


def disc_only_limits(robot: Robot) -> bool:
    """True when the limits are a disc per section in ``w`` (every ``qd`` range the full
    ``[-90, 90]`` deg and every ``qb`` range symmetric): then they are convex in ``w``."""
    lim = robot.joint_limits
    qd, qb = lim[0::2], lim[1::2]
    full = np.all(np.abs(np.abs(qd) - np.pi / 2) < 1e-9)
    return bool(full and np.all(np.abs(qb[:, 0] + qb[:, 1]) < 1e-12))


def body_travel_bound(robot: Robot, w: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
    """Upper bound ``(M,)`` mm on how far any point of the backbone (and the tool tip) moves
    between configurations ``w_ref`` and ``w`` ``(M, 6)``.

    Section ``k``'s rotation vector is ``(-v_k, u_k, 0)``, so its base-to-tip rotation turns by
    at most ``|dw_k|``, and its tip moves by at most ``S_k |dw_k|``: every point beyond the
    section's base moves by at most ``|dw_k| L_k`` with ``L_k`` the length from that base to
    the tool tip (the sections after it and the tool's offset). Summed over the sections
    (first order in ``|dw|``; the second-order rest is below 1e-3 of it for the sub-degree
    steps between neighbouring points).
    """
    lengths = np.asarray(robot.lengths, dtype=float)
    reach = np.cumsum(lengths[::-1])[::-1] + float(np.linalg.norm(robot.tool[:3, 3]))
    dw = np.asarray(w) - np.asarray(w_ref)
    per = np.hypot(dw[:, 0::2], dw[:, 1::2]) * robot.bend_gain  # |M_k dw_k| = g_k |dw_k|
    return per @ reach


class PartDistance:
    """Distances of points to a part mesh, for the gouge of the tool's solid.

    Unsigned distances come from a libigl AABB tree (exact point-triangle distances); the side
    (winding number) is computed only for points nearer than ``reach``: on a path that starts
    outside and is sampled at most ``reach`` apart, the first sample inside lies within
    ``reach`` of the crossing (the distance is 1-Lipschitz), so it is signed; a sample
    farther than ``reach`` whose predecessor is outside is outside. Past a sample found
    inside, later ones may be read unsigned: the gouge is found, its depth may be understated.
    """

    def __init__(self, mesh: Any) -> None:
        import igl

        self._mesh = mesh
        self._V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        self._F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self._V, self._F)
        self._signed = bool(mesh.is_watertight)
        # Outside the vertices' box (grown by a rounding margin) nothing is inside: no
        # winding-number call there (each one first builds a hierarchy over the whole mesh).
        lo, hi = self._V.min(axis=0), self._V.max(axis=0)
        pad = 1e-9 * (float(np.max(hi - lo)) + 1.0)
        self._box = (lo - pad, hi + pad)

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners ``(3,)`` of the part's box, grown by a rounding margin: a point outside it
        is at least its distance from it (less nothing) from every triangle, mm."""
        return self._box

    def distance(self, points: np.ndarray, reach: float) -> np.ndarray:
        """Signed distance ``(M,)`` mm of ``points (M, 3)`` (negative inside), signed where the
        unsigned distance is below ``reach``."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        return self.signed(p, self.unsigned(p), reach)

    def unsigned(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance ``(M,)`` mm of ``points (M, 3)`` from the triangles."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        if len(p) == 0:
            return np.zeros(0)
        d2, _, _ = self._tree.squared_distance(self._V, self._F, p)
        return np.sqrt(d2)

    def signed(self, points: np.ndarray, d: np.ndarray, reach: float) -> np.ndarray:
        """:meth:`distance` of ``points (M, 3)`` from their unsigned distances ``d (M,)``: each
        point's value is its own (one winding-number call for the batch, whatever it holds)."""
        import igl

        p = np.ascontiguousarray(points, dtype=np.float64)
        d = np.array(d, dtype=float)
        if len(p) == 0:
            return d
        lo, hi = self._box
        boxed = np.all((p >= lo) & (p <= hi), axis=1)
        near = np.flatnonzero((d < reach) & (d > 0) & boxed)
        if self._signed and len(near):
            wn = igl.winding_number(self._V, self._F, p[near])
            d[near[np.abs(wn) > 0.5]] *= -1.0
        return d


def gouge_margin(
    spec: MotionSpec, robot: Robot, w: np.ndarray, tips: np.ndarray, spacing: float
) -> np.ndarray:
    """The tool's gouge margin ``(M,)`` mm at bending vectors ``w (M, 6)`` with tool tips
    ``tips (M, 3)``: :func:`ball_gouge_margin` for a tool that is only a sphere, else the
    tool solid's ``gouge_margin`` on the full frames; ``inf`` without a part or a tool."""
    if spec.part is not None and spec.tool_radius is not None:
        return ball_gouge_margin(spec.part, tips, spec.tool_radius, spacing)
    if spec.tool is None or spec.part_keep_out is None or len(w) == 0:
        return np.full(len(w), np.inf)
    frames = robot.base @ robot.commanded_forward_bending(w) @ robot.tool
    return np.asarray(spec.tool.gouge_margin(frames, spec.part_keep_out), dtype=float)


#: The least-margin search along runs (:func:`least_gouge_margin`) queries the runs' ends
#: first, then at each of these strides only the samples that its bound does not rule out.
LEAST_STRIDES = (16, 4, 1)
#: Margin of that bound, mm: far above the rounding of the distances it compares (~1e-13
#: mm), far below any figure reported.
LEAST_MARGIN_MM = 1e-9


def least_gouge_margin(
    spec: MotionSpec,
    robot: Robot,
    w: np.ndarray,
    tips: np.ndarray,
    spacing: float,
    count: np.ndarray,
) -> np.ndarray:
    """The least :func:`gouge_margin` ``(R,)`` mm of each of ``R`` runs of consecutive samples
    (``count (R,)`` samples each, in order) at bending vectors ``w (M, 6)`` with tool tips
    ``tips (M, 3)``: the minimum of :func:`gouge_margin` over each run, bit for bit, with the
    ball's distance queries only where they can give it (:func:`_least_ball`)."""
    if spec.part is None or spec.tool_radius is None or len(w) == 0:
        g = gouge_margin(spec, robot, w, tips, spacing)
        worst = np.full(len(count), np.inf)
        np.minimum.at(worst, np.repeat(np.arange(len(count)), count), g)
        return worst
    return _least_ball(spec.part, tips, spec.tool_radius, spacing, count)


def _least_ball(
    part: PartDistance, centres: np.ndarray, radius: float, spacing: float, count: np.ndarray
) -> np.ndarray:
    """The least :func:`ball_gouge_margin` of each run of ``count (R,)`` consecutive centres
    ``(M, 3)``, exactly: each run's two ends queried, then at each of :data:`LEAST_STRIDES`
    only the centres a bound does not rule out.

    The bound: a margin is the centre's distance from the part minus the radius, signed only
    nearer than ``reach`` (:class:`PartDistance`). The unsigned distance is 1-Lipschitz, so a
    centre ``p`` is at least ``|d_j| - |p - p_j|`` from the part for each queried centre ``j``
    (its queried neighbours in the run are taken), and at least its distance from the part's
    box (grown by a rounding margin); the larger, less :data:`LEAST_MARGIN_MM`. Where that is
    at least ``reach``, the centre's value is its unsigned distance (no side), at least the
    bound; where the bound is also above its run's least queried unsigned distance (no less
    than its least value, and it only falls as more are queried), the centre cannot be the
    least: it is never queried. The queried centres are signed last, in one batch.
    ``min(d) - radius`` is ``min(d - radius)`` (subtracting a constant keeps the order).
    """
    reach = (spacing if spacing > 0 else radius) + 1e-6  # as ball_gouge_margin
    m = len(centres)
    run = np.repeat(np.arange(len(count)), count)
    k = np.arange(m) - np.repeat(np.cumsum(count) - count, count)
    asked = (k == 0) | (k == count[run] - 1)
    d = np.full(m, np.nan)  # unsigned while the search runs: its sides are tested once, last
    d[asked] = part.unsigned(centres[asked])
    idx = np.arange(m)
    box = np.linalg.norm(
        np.maximum(np.maximum(part.box[0] - centres, centres - part.box[1]), 0), axis=1
    )
    for stride in LEAST_STRIDES:
        least = np.full(len(count), np.inf)
        np.minimum.at(least, run[asked], d[asked])
        # The queried neighbours of each centre within its run (a run's first and last are).
        before = np.maximum.accumulate(np.where(asked, idx, 0))
        after = np.minimum.accumulate(np.where(asked, idx, m - 1)[::-1])[::-1]
        bound = (
            np.maximum(
                np.maximum(
                    np.abs(d[before]) - np.linalg.norm(centres - centres[before], axis=1),
                    np.abs(d[after]) - np.linalg.norm(centres - centres[after], axis=1),
                ),
                box,
            )
            - LEAST_MARGIN_MM
        )
        ask = ~asked & (k % stride == 0) & ~((bound >= reach) & (bound > least[run]))
        d[ask] = part.unsigned(centres[ask])
        asked |= ask
    d[asked] = part.signed(centres[asked], d[asked], reach)
    worst = np.full(len(count), np.inf)
    np.minimum.at(worst, run[asked], d[asked] - radius)
    return worst


def ball_gouge_margin(
    part: PartDistance, centres: np.ndarray, radius: float, spacing: float
) -> np.ndarray:
    """Gouge margin ``(M,)`` mm of a ball (or sphere-tipped probe) of ``radius`` centred at
    ``centres (M, 3)``: the centre's signed distance from the part minus the radius (0 =
    touching, negative = inside by that much). ``spacing``: the largest distance between
    consecutive samples of a path that starts outside, for the side test (see
    :class:`PartDistance`); 0 for points on their own: then the side is tested where the
    centre is nearer than the radius (a tool-path point deeper inside than its radius,
    which no surface offset makes, is not looked for).

    A stand-in for the tool's full solid (``hrsa_cam.tool``): the shank is not included.
    """
    reach = spacing if spacing > 0 else radius
    return part.distance(centres, reach + 1e-6) - radius


#: The checks along the motion, in the order a failing interval reports them.
MOTION_CHECKS: tuple[str, ...] = ("limit", "chord", "axis", "gouge", "clearance")


@dataclass(frozen=True, eq=False)
class MotionJudgement:
    """The pass curves of an operation judged against its tool path and part, per point ``i``
    for the motion from ``i`` to the next point of its pass (NaN / inf where no interval
    starts at ``i``).

    Attributes:
        chord: ``(N,)`` mm, largest tip distance from the chord ``[p_i, p_{i+1}]``.
        axis: ``(N,)`` rad, largest angle of the tool axis from the axis slerped between the
            two planned axes, at the parameter of the tip's projection onto the chord.
        axis_over: ``(N,)`` rad, the largest ``angle - axis_share * min(axis_tol_i,
            axis_tol_{i+1})``.
        limit: ``(N,)`` bool, the curve leaves the joint limits.
        gouge: ``(N,)`` mm, the tool's smallest margin from the part (``inf``: not judged).
        clearance: ``(N,)`` mm, a lower bound of the body clearance along the interval
            (``inf``: nothing kept out, or not judged).
        fail: ``(N,)`` int8, index into :data:`MOTION_CHECKS` of the first failing check,
            -1 if the interval is fine.
        end: ``(N,)`` the index of the interval's other point (-1 where none).
        chord_gouge: ``(N,)`` mm, where the gouge fails: the margin of the tool moved along
            the chord itself (the tool path's polyline); below the allowance no refinement
            of the curve can mend it. ``inf`` elsewhere.
    """

    chord: np.ndarray
    axis: np.ndarray
    axis_over: np.ndarray
    limit: np.ndarray
    gouge: np.ndarray
    clearance: np.ndarray
    fail: np.ndarray
    end: np.ndarray
    chord_gouge: np.ndarray


@dataclass(frozen=True)
class MotionSpec:
    """What the pass curves are judged against (mm, rad).

    Attributes:
        chord_mm: the share of ``path_mm`` the curve may use off the chord.
        gouge_mm: allowed penetration of the tool's solid (at the points and on the moves,
            which the program commands exactly).
        curve_gouge_mm: allowed penetration along the pass curves: ``gouge_mm`` less the
            share of ``path_mm`` the program's blocks may deviate from the curve.
        axis_share: the share of the points' axis tolerance the curve may use off the
            slerped axis (the blocks' interpolation takes the rest).
        tool_radius: radius of a tool that is only a sphere about the tip target (ball,
            probe or camera without a shank), mm: its margin is ``sdf(centre) - r``, taken
            here with :class:`PartDistance`; None for the others.
        part: the part's distances, or None without a part.
        tool, part_keep_out: the tool's solid (``hrsa_cam.tool.ToolSolid``) and the part
            (``confinement.MeshKeepOut``): ``tool.gouge_margin`` judges the tools that are
            not only a sphere (flat and bull ends, shanks). None: no gouge check.
        confinement: the body's keep-outs (``hrsa_cam.confinement.Confinement``).
    """

    chord_mm: float
    gouge_mm: float
    curve_gouge_mm: float
    axis_share: float
    tool_radius: float | None
    part: PartDistance | None
    confinement: Any
    tool: Any = None
    part_keep_out: Any = None


#: Points per piece of :func:`judge_passes`: the samples of a piece's pass curves and their
#: frames are held a piece at a time (whole, the 1,000,000-point blade raster's judge peaked
#: at about 6 GB). Whole runs go in a piece; a longer run is a piece of its own.
JUDGE_PIECE_POINTS = 8192

#: What :func:`judge_passes` keeps per point, with the value where nothing is judged and how
#: a point's samples combine.
_PER_POINT: dict[str, tuple[float, str]] = {
    "chord": (np.nan, "max"),
    "axis": (np.nan, "max"),
    "axis_over": (np.nan, "max"),
    "limit": (0.0, "max"),
    "gouge": (np.inf, "min"),
    "clearance": (np.inf, "min"),
    "chord_gouge": (np.inf, "min"),
}


def _pieces(runs: list[np.ndarray], size: int) -> list[list[np.ndarray]]:
    """Consecutive runs grouped into pieces of at most ``size`` points (a longer run alone)."""
    out: list[list[np.ndarray]] = []
    count = size
    for r in runs:
        if count + len(r) > size:
            out.append([])
            count = 0
        out[-1].append(r)
        count += len(r)
    return out


@dataclass(frozen=True, eq=False)
class JudgePiece:
    """One piece of :func:`judge_passes`: its points' values (shapes as there, over the
    piece's ``P`` points only) and its ``runs`` in indices into them.

    Attributes:
        at: ``(P,)`` the points' indices in the operation's path (sorted).
    """

    robot: Robot
    at: np.ndarray
    positions: np.ndarray
    axes: np.ndarray
    axis_tol: np.ndarray
    q: np.ndarray
    touching: np.ndarray
    point_clearance: np.ndarray
    judged: np.ndarray
    runs: list[np.ndarray]


@dataclass(frozen=True, eq=False)
class JudgedPiece:
    """What :func:`judge_piece` found: per interval start ``starts (S,)`` (indices into the
    piece's points) the values of :data:`_PER_POINT` (``values[name] (S,)``), the first
    failing check ``fail (S,)`` and the interval's other point ``end (S,)`` (piece indices)."""

    starts: np.ndarray
    values: dict[str, np.ndarray]
    fail: np.ndarray
    end: np.ndarray


#: ``mapper(pieces) -> judged``: runs :func:`judge_piece` on each piece, in order (a process
#: pool's, say; the caller gives each worker the spec).
PieceMapper = Callable[[list[JudgePiece]], list[JudgedPiece]]


def judge_passes(
    robot: Robot,
    positions: np.ndarray,
    axes: np.ndarray,
    axis_tol: np.ndarray,
    q: np.ndarray,
    touching: np.ndarray,
    runs: list[np.ndarray],
    spec: MotionSpec,
    point_clearance: np.ndarray,
    judged: np.ndarray,
    mapper: PieceMapper | None = None,
) -> MotionJudgement:
    """Judge the pass curves of ``runs`` (see :func:`pass_runs`) at :data:`JUDGE_SAMPLES`
    samples per interval: chord and axis deviation, joint limits, gouge (the ball stand-in)
    and the body clearance (bounded from ``point_clearance (N,)`` at the points by
    :func:`body_travel_bound`, sampled with ``Confinement.body_clearance`` where the bound
    does not clear). Gouge and clearance are judged only on intervals whose two ends are
    ``judged (N,)`` (the points that passed every point check). Shapes: ``(N, 3)`` positions
    and axes, ``(N,)`` axis_tol (rad) and touching, ``(N, 6)`` q. The runs are judged in
    pieces of :data:`JUDGE_PIECE_POINTS` points (memory; each interval is in one piece and
    each piece is a pure function of its points), by ``mapper`` if given, else here."""
    n = len(positions)
    out = {k: np.full(n, fill) for k, (fill, _) in _PER_POINT.items()}
    fail = np.full(n, -1, dtype=np.int8)
    end = np.full(n, -1)
    pieces = []
    for piece in _pieces(runs, JUDGE_PIECE_POINTS):
        at = np.unique(np.concatenate(piece))
        local = [np.searchsorted(at, r) for r in piece]
        pieces.append(
            JudgePiece(
                robot,
                at,
                positions[at],
                axes[at],
                axis_tol[at],
                q[at],
                touching[at],
                point_clearance[at],
                judged[at],
                local,
            )
        )
    results = mapper(pieces) if mapper is not None else [judge_piece(spec, p) for p in pieces]
    for p, r in zip(pieces, results, strict=True):
        g = p.at[r.starts]
        for name, values in r.values.items():
            out[name][g] = values
        fail[g] = r.fail
        end[g] = np.where(r.end >= 0, p.at[r.end], -1)
    limit = out.pop("limit") > 0
    return MotionJudgement(**out, limit=limit, fail=fail, end=end)


def judge_piece(spec: MotionSpec, piece: JudgePiece) -> JudgedPiece:
    """:func:`judge_passes` of one piece (see :class:`JudgePiece`), against ``spec``."""
    robot, positions, axes, axis_tol, q = (
        piece.robot,
        piece.positions,
        piece.axes,
        piece.axis_tol,
        piece.q,
    )
    n = len(positions)
    out = {k: np.full(n, fill) for k, (fill, _) in _PER_POINT.items()}
    fail = np.full(n, -1, dtype=np.int8)
    end = np.full(n, -1)
    judged, runs = piece.judged, piece.runs
    smp = sample_runs(robot, positions, q, runs, JUDGE_SAMPLES)
    tips, zs = tip_and_axis(robot, smp.w)
    a, b = positions[smp.start], positions[smp.end]
    dev, tau = chord_deviation(tips, a, b)
    ref = slerp(axes[smp.start], axes[smp.end], tau)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", ref, zs), -1.0, 1.0))
    over = ang - spec.axis_share * np.minimum(axis_tol[smp.start], axis_tol[smp.end])
    if disc_only_limits(robot):  # the same test, without folding 10^5 joint sets
        qb_max = robot.joint_limits[1::2, 1] + LIMIT_SLACK_RAD
        theta = np.hypot(smp.w[:, 0::2], smp.w[:, 1::2])
        bad_limit = np.any(theta > qb_max, axis=1)
    else:
        bad_limit = ~within_limits_w(robot, smp.w)
    both = judged[smp.start] & judged[smp.end]
    gouge = np.full(len(smp.w), np.inf)
    spacing = 0.0
    if (spec.tool_radius is not None or spec.tool is not None) and np.any(both):
        # Every GOUGE_STRIDE-th sample of each interval, its two points included.
        k = np.rint(smp.frac * JUDGE_SAMPLES).astype(int)
        on = both & (k % GOUGE_STRIDE == 0)
        step = np.linalg.norm(np.diff(tips, axis=0), axis=1)
        spacing = GOUGE_STRIDE * float(step.max(initial=0.0))
        gouge[on] = gouge_margin(spec, robot, smp.w[on], tips[on], spacing)
    clear = _curve_clearance(robot, smp, q, piece.touching, spec, piece.point_clearance, both)
    end[smp.start] = smp.end
    per_sample = {
        "chord": dev,
        "axis": ang,
        "axis_over": over,
        "limit": bad_limit.astype(float),
        "gouge": gouge,
        "clearance": clear,
    }
    for name, values in per_sample.items():
        (np.fmax if _PER_POINT[name][1] == "max" else np.fmin).at(out[name], smp.start, values)
    pts = np.unique(smp.start)
    failing = (
        out["limit"][pts] > 0,
        out["chord"][pts] > spec.chord_mm,
        out["axis_over"][pts] > 0,
        out["gouge"][pts] < -spec.curve_gouge_mm,
        out["clearance"][pts] < 0,
    )
    f = np.full(len(pts), -1, dtype=np.int8)
    for i, bad in enumerate(failing):
        f[(f < 0) & bad] = i
    fail[pts] = f
    on = np.flatnonzero(np.isfinite(gouge) & (fail[smp.start] == MOTION_CHECKS.index("gouge")))
    if len(on) and spec.part is not None and spec.tool_radius is not None:
        at = a[on] + tau[on, None] * (b[on] - a[on])
        np.fmin.at(
            out["chord_gouge"],
            smp.start[on],
            ball_gouge_margin(spec.part, at, spec.tool_radius, spacing),
        )
    return JudgedPiece(pts, {k: v[pts] for k, v in out.items()}, f, end[pts])


def _curve_clearance(
    robot: Robot,
    smp: CurveSamples,
    q: np.ndarray,
    touching: np.ndarray,
    spec: MotionSpec,
    point_clearance: np.ndarray,
    both: np.ndarray,
) -> np.ndarray:
    """Per sample ``(M,)`` mm: a lower bound of the body clearance near it (``inf`` where
    not judged). From the two ends: ``c_end - body_travel_bound`` (the better of the two),
    less half the travel to the next sample; where that is below 0, the clearance sampled
    there (``body_clearance``, certified per configuration)."""
    out = np.full(len(smp.w), np.inf)
    if not getattr(spec.confinement, "keep_outs", ()) or not np.any(both):
        return out
    w_all = kin.to_bending_vector(q)
    c0 = np.nan_to_num(point_clearance[smp.start], nan=-np.inf)
    c1 = np.nan_to_num(point_clearance[smp.end], nan=-np.inf)
    lb = np.maximum(
        c0 - body_travel_bound(robot, smp.w, w_all[smp.start]),
        c1 - body_travel_bound(robot, smp.w, w_all[smp.end]),
    )
    hop = np.append(body_travel_bound(robot, smp.w[1:], smp.w[:-1]), 0.0)
    hop = np.maximum(hop, np.roll(hop, 1))
    lb = lb - 0.5 * hop
    out[both] = lb[both]
    need = np.flatnonzero(both & (lb < 0))
    if len(need):
        qs = kin.from_bending_vector(smp.w[need], reference=q[smp.start[need]])
        touch = touching[smp.start[need]] | touching[smp.end[need]]
        out[need] = spec.confinement.body_clearance(robot, robot.actual_joints(qs), touch).clearance
    return out
