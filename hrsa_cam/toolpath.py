"""Tool paths: operations of a job turned into tool-tip targets and tool axes on the part.

Conventions (docs/design.md):

- The tool axis (tool z) points from the arm INTO the part. On a surface with outward normal
  ``n`` the nominal axis is ``-n``. ``lead_deg`` tilts it toward the feed direction ``f`` first
  (a rotation about the side direction), then ``tilt_deg`` rotates it about ``f``, positive
  toward the side ``s = n x f`` (left of the feed, seen from outside the part):
  ``a = sin(lead) f + cos(lead) (cos(tilt) (-n) + sin(tilt) s)``.
- A ball end's or a probe's tip target is its tip sphere's centre, ``surface point + radius *
  n`` (the sphere touches the surface there, :data:`SPHERE_TIPS`). A flat or bull end's tip
  target is the centre of its end face, lifted along ``n`` by the tool's ``tip_offset`` so that
  under lead and tilt its lowest rim (torus) point touches the surface's tangent plane
  (``r sin(theta)`` for a flat end, ``theta`` the axis's angle from ``-n``). Cameras put the tip
  on the surface point.
- Targets whose tool solid still enters the part (a ball's normal offset in a concave corner
  tighter than the ball, a rim across a crease) by more than :data:`LIFT_BELOW_MM` are pushed
  out until it touches: a ball along the direction from its closest part point (onto the
  offset surface), other tools along ``n``.
- Creases: ``smooth_normals`` averages only faces within ``axis.crease_angle_deg`` (default
  15) of each other. Where consecutive cut points of a pass have normals or axes farther apart
  than that, transition points are inserted between them: their surface points are the chord's
  points projected onto the part, their axes blend (slerp) from one axis to the other in steps
  of at most ``axis_deg``, their normals blend likewise, and their tips are offset and pushed
  out as above.
- Raster rays start on the plane through ``region.center_mm`` and run along ``ray_direction``;
  points over holes are dropped and counted (``holes: lift|skip``). Contours machine the
  section loops ``loops`` selects. Tool paths carry one-line ``warnings`` (holes, inner loops,
  surfaces facing away from the arm's base, projection onto an open mesh) and JSON ``notes``
  for the summary.
- Approach and retract points stand off by the safe standoff along ``-axis`` from the first and
  last point of each pass. The link between passes is a joint-space move from one retract point
  to the next approach point, both at standoff, so no separate LINK points are emitted.
- For ``inspect``, ``positions`` are the points looked at (on the surface), not tip targets:
  the tip is wherever the solve puts it, within ``standoff_range`` along the axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .confinement import MeshKeepOut
from .exceptions import InputError, JobError, ShapeError
from .geometry import angle_between, frame_from_axis, perp_basis, reference_x, unit_rows
from .job import ContourSpec, InspectSpec, Job, OperationSpec, PathSpec, PointsSpec, RasterSpec
from .kinds import PointKind
from .mesh import surface_normals
from .tool import ToolSolid

__all__ = [
    "ToolPath",
    "build",
    "orient",
    "pose_frames",
    "resample_polyline",
    "split_pass",
]


#: Most points one operation's tool path may have, and most contour levels: beyond them a
#: spacing is taken for a typo (a 0.001 mm stepover) rather than planned for hours.
MAX_POINTS: int = 1_000_000
MAX_LEVELS: int = 10_000

#: Tool types whose tip is a sphere of ``radius_mm``: a ball end, and a touch probe's stylus
#: ball. Their tip target is the sphere's centre, ``surface point + radius * n``, so the sphere
#: touches the surface at the point (a probe is offset like a ball, never pressed into it).
SPHERE_TIPS: tuple[str, ...] = ("ball", "probe")

#: Raster rays start this far behind the region's plane (mm), so that a centre placed on the
#: surface itself still sees it.
CAST_BACKOFF_MM: float = 0.01

#: Ray-triangle pairs tested per piece by the raster's caster (:func:`_grid_first_hits`): it
#: holds one piece's pairs at once (a few hundred MB at this size).
CAST_CHUNK_PAIRS: int = 2_000_000

#: Most grid lines of a raster listed one by one in its holes warning.
MAX_LINES_LISTED: int = 8

#: A target whose tool solid enters the part by more than this, mm, is pushed out (see the
#: module text). Smaller overlaps are the facets' departure from the smoothed normals.
LIFT_BELOW_MM: float = 0.01

#: Most transition points inserted across one crease, and the largest normal step between
#: them, rad.
MAX_BLEND_POINTS: int = 90
_BLEND_AXIS_STEP = math.radians(3.0)

# A tool with no size (a direct caller's context without a job).
_POINT_TOOL = ToolSolid("flat")


@dataclass(frozen=True, eq=False)
class ToolPath:
    """Targets of one operation, in part coordinates.

    Attributes:
        positions: ``(N, 3)`` tool-tip targets, mm (for INSPECT: the points looked at).
        axes: ``(N, 3)`` unit tool axes, pointing from the arm into the part.
        kinds: ``(N,)`` int8 :class:`PointKind`.
        passes: ``(N,)`` int32 index of the continuous pass a point belongs to.
        normals: ``(N, 3)`` outward surface normal at the point, zeros off the surface.
        touching: ``(N,)`` bool, the tool touches the part (tip exempt from clearance).
        axis_tol: ``(N,)`` allowed tool-axis (or aim) angle error, rad.
        standoff_range: ``(N, 2)`` mm for inspect points, else None.
        warnings: one-line warnings about the path (points dropped over holes, surfaces that
            face away from the arm, projection onto an open mesh), for the summary and stderr.
        notes: JSON-ready facts for the summary (a contour's loops per level, a raster's
            dropped points), empty when there is nothing to say.
    """

    positions: np.ndarray
    axes: np.ndarray
    kinds: np.ndarray
    passes: np.ndarray
    normals: np.ndarray
    touching: np.ndarray
    axis_tol: np.ndarray
    standoff_range: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    notes: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.positions)
        for name in ("axes", "kinds", "passes", "normals", "touching", "axis_tol"):
            if len(getattr(self, name)) != n:
                rows = len(getattr(self, name))
                raise ShapeError(
                    f"has {rows} rows, not {n} like positions", where=f"ToolPath.{name}"
                )
        for name in ("positions", "axes", "kinds", "passes", "normals", "touching", "axis_tol"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return len(self.positions)

    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` tool poses with z = axis and origin = position (roll arbitrary)."""
        return pose_frames(self.positions, self.axes)


def pose_frames(positions: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Frames with origin ``positions (N, 3)`` and z ``axes (N, 3)``: ``(N, 4, 4)``.

    The x axis is part x made orthogonal to z (part y where z is within 25 deg of x), so the
    roll is deterministic; tasks that ignore roll ("axis", "aim") do not depend on it.
    """
    return frame_from_axis(np.asarray(axes, dtype=float), np.asarray(positions, dtype=float))


def _unit(v: Sequence[float] | np.ndarray) -> np.ndarray:
    """``(3,)`` unit vector along a non-zero ``v`` (the schema rejects zero vectors)."""
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


def orient(
    normals: np.ndarray, feed: np.ndarray, lead: float = 0.0, tilt: float = 0.0
) -> np.ndarray:
    """Tool axes from outward normals and feed directions, with lead then tilt (rad).

    Args:
        normals: ``(N, 3)`` unit outward normals. feed: ``(N, 3)`` feed directions (projected
            onto the tangent plane here; a feed along the normal falls back to any tangent).

    Returns:
        ``(N, 3)`` unit axes ``sin(lead) f + cos(lead) (cos(tilt) (-n) + sin(tilt) (n x f))``.
    """
    n = unit_rows(np.asarray(normals, dtype=float))
    f = np.asarray(feed, dtype=float)
    f = f - n * np.einsum("ni,ni->n", f, n)[:, None]
    bad = np.linalg.norm(f, axis=1) < 1e-9
    if np.any(bad):
        # Any tangent will do: the roll reference of frame_from_axis, projected.
        ref = reference_x(n[bad])
        f[bad] = ref - n[bad] * np.einsum("ni,ni->n", ref, n[bad])[:, None]
    f = unit_rows(f)
    s = np.cross(n, f)
    return unit_rows(
        math.sin(lead) * f + math.cos(lead) * (math.cos(tilt) * -n + math.sin(tilt) * s)
    )


def resample_polyline(points: np.ndarray, interval: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline ``(M, 3)`` evenly, spacing at most ``interval`` mm, ends kept.

    Returns ``(samples (K, 3), segment (K,))``: the points and the index of the input segment
    each lies on (for carrying per-segment data such as the face it crosses).
    """
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return points[:1].copy(), np.zeros(1, dtype=np.int64)
    k = max(1, math.ceil(total / interval - 1e-9))
    t = np.linspace(0.0, total, k + 1)
    out = np.stack([np.interp(t, s, points[:, i]) for i in range(3)], axis=1)
    idx = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(seg) - 1)
    return out, idx


def _tangents(points: np.ndarray, passes: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Feed directions along each pass: central differences, one-sided at pass ends."""
    nxt = np.roll(points, -1, axis=0)
    prv = np.roll(points, 1, axis=0)
    same_next = np.roll(passes, -1) == passes
    same_prev = np.roll(passes, 1) == passes
    same_next[-1] = False
    same_prev[0] = False
    ahead = np.where(same_next[:, None], nxt, points)
    behind = np.where(same_prev[:, None], prv, points)
    t = ahead - behind
    lone = np.linalg.norm(t, axis=1) < 1e-12
    t[lone] = np.broadcast_to(fallback, points.shape)[lone]
    return unit_rows(t)


# --------------------------------------------------------------------------- assembly


@dataclass(frozen=True)
class _Context:
    """What the strategies need of an operation and its job, in internal units (mm, rad)."""

    mesh: trimesh.Trimesh | None
    ball_radius: float
    standoff: float
    axis_tol: float
    lead: float
    tilt: float
    fixed_axis: np.ndarray | None
    smooth: bool = True
    base: np.ndarray = field(default_factory=lambda: np.zeros(3))
    where: str = "operation"
    tool: ToolSolid = _POINT_TOOL
    crease: float = math.radians(15.0)
    gouge: float = 0.05
    keep_out: MeshKeepOut | None = None

    @property
    def part(self) -> trimesh.Trimesh:
        """The part mesh; an :class:`InputError` if the job has none (``load_job`` rejects
        such jobs for the operations that need it, so this guards direct callers)."""
        if self.mesh is None:
            raise InputError("this operation needs the part mesh, and the job has none")
        return self.mesh


def _context(op: OperationSpec, job: Job) -> _Context:
    tool = job.spec.robot.tool
    tol = job.tolerances_for(op)
    direction = op.axis.direction  # set exactly when the mode is "fixed" (the schema's rule)
    fixed = _unit(direction) if op.axis.mode == "fixed" and direction is not None else None
    return _Context(
        mesh=job.part,
        ball_radius=float(tool.radius_mm) if tool.type in SPHERE_TIPS else 0.0,
        standoff=float(op.standoff_mm or job.safe_standoff_mm),
        axis_tol=tol.axis_rad,
        lead=math.radians(op.axis.lead_deg),
        tilt=math.radians(op.axis.tilt_deg),
        fixed_axis=fixed,
        smooth=bool(op.axis.smooth_normals),
        base=np.asarray(job.robot.base[:3, 3], dtype=float),
        where=f"{job.path}: operations.{op.name}",
        tool=ToolSolid.from_job(job),
        crease=math.radians(op.axis.crease_angle_deg),
        gouge=tol.gouge_mm,
        keep_out=None if job.part is None else MeshKeepOut(job.part),
    )


def _slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors ``(K, 3)`` a fraction ``t (K,)`` of the way along the great circle from the
    unit rows ``a`` to ``b`` (straight blend where they coincide)."""
    w = angle_between(a, b)[:, None]
    tt = t[:, None]
    s = np.sin(w)
    small = s < 1e-9
    wa = np.where(small, 1.0 - tt, np.sin((1.0 - tt) * w) / np.where(small, 1.0, s))
    wb = np.where(small, tt, np.sin(tt * w) / np.where(small, 1.0, s))
    return unit_rows(wa * a + wb * b)


def _tip_offset(ctx: _Context, normals: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Distance of each tip target above its surface point along the normal, mm ``(N,)``."""
    if ctx.tool.kind in ("flat", "bull"):
        return ctx.tool.tip_offset(normals, axes)
    return np.full(len(normals), ctx.ball_radius)


def _blend_creases(
    ctx: _Context, surface: np.ndarray, normals: np.ndarray, axes: np.ndarray, passes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Insert transition points between neighbours of a pass whose normals or axes differ by
    more than the crease angle (see the module text): ``(surface, normals, axes, passes)``."""
    n = len(surface)
    if n < 2 or ctx.mesh is None:
        return surface, normals, axes, passes
    da = angle_between(axes[:-1], axes[1:])
    dn = angle_between(normals[:-1], normals[1:])
    crease = (passes[1:] == passes[:-1]) & ((da > ctx.crease) | (dn > ctx.crease))
    if not crease.any():
        return surface, normals, axes, passes
    # Steps small enough that the chord between neighbouring offsets of a convex crease cuts
    # in by at most gouge_mm (the sagitta of an arc of the tool's reach), and that the axis
    # turns by at most max(axis_deg, _BLEND_AXIS_STEP) per step.
    reach = max(ctx.tool.end_reach_mm, 1.0)
    phi = 2.0 * math.acos(max(1.0 - ctx.gouge / reach, -1.0))
    turn = np.maximum(dn / phi, da / max(ctx.axis_tol, _BLEND_AXIS_STEP))
    k = np.where(crease, np.clip(np.ceil(turn) - 1, 1, MAX_BLEND_POINTS), 0).astype(np.intp)
    counts = 1 + np.r_[k, 0]
    src = np.repeat(np.arange(n), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    j = np.arange(len(src)) - start  # 0 at the original point, 1.. k at its transitions
    t = j / np.repeat(counts, counts)
    new = j > 0
    i, i1, tn = src[new], src[new] + 1, t[new]
    out_s, out_n, out_a = surface[src].copy(), normals[src].copy(), axes[src].copy()
    # On the chord: in the cut's plane (a contour's level); where it cuts into a convex crease
    # the tips are pushed out (``_lift``), at a concave one they stay off the surface.
    out_s[new] = (1.0 - tn)[:, None] * surface[i] + tn[:, None] * surface[i1]
    out_n[new] = _slerp(normals[i], normals[i1], tn)
    out_a[new] = _slerp(axes[i], axes[i1], tn)
    return out_s, out_n, out_a, passes[src]


def _lift(
    ctx: _Context,
    tips: np.ndarray,
    normals: np.ndarray,
    axes: np.ndarray,
    keep_plane: np.ndarray | None = None,
) -> np.ndarray:
    """Tips whose tool solid enters the part by more than :data:`LIFT_BELOW_MM`, pushed out
    until it touches: along the normal (each point on its own normal line, so a pass keeps its
    order), then, for a ball the normal does not free (a wall beside the floor), away from its
    closest part point (onto the offset surface); with ``keep_plane`` (a contour's plane
    normal, ``(3,)``) within their level. A target these fixed-point steps do not clear is
    left where it was (the planner's gouge check reports it)."""
    part, tool = ctx.keep_out, ctx.tool
    if part is None or len(tips) == 0:
        return tips
    out = tips.copy()
    bad = np.flatnonzero(tool.gouge_margin(pose_frames(out, axes), part) < -LIFT_BELOW_MM)
    modes = ["normal", "closest"] if tool.sphere_tip else ["normal"]
    for mode in modes:
        m = tool.gouge_margin(pose_frames(out[bad], axes[bad]), part)
        bad, m = _push(ctx, out, normals, axes, keep_plane, bad, m, mode)
    out[bad] = tips[bad]
    return out


def _push(
    ctx: _Context,
    out: np.ndarray,
    normals: np.ndarray,
    axes: np.ndarray,
    keep_plane: np.ndarray | None,
    bad: np.ndarray,
    m: np.ndarray,
    mode: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Up to 8 steps of ``tip -= margin * direction`` on the rows ``bad`` of ``out`` (in
    place), direction the normal or (``mode == "closest"``) away from the closest part point;
    the rows still gouging and their margins."""
    part, tool = ctx.keep_out, ctx.tool
    assert part is not None
    for _ in range(8):
        if len(bad) == 0:
            break
        if mode == "closest":
            d, near = part.closest_points(out[bad])
            away = np.where(d < 0, -1.0, 1.0)[:, None] * unit_rows(out[bad] - near)
        else:
            away = normals[bad].copy()
        if keep_plane is not None:
            away -= np.outer(away @ keep_plane, keep_plane)
        ok = np.linalg.norm(away, axis=1) > 1e-6
        bad, m, away = bad[ok], m[ok], unit_rows(away[ok])
        out[bad] -= m[:, None] * away
        m = tool.gouge_margin(pose_frames(out[bad], axes[bad]), part)
        keep = m < -LIFT_BELOW_MM / 10
        bad, m = bad[keep], m[keep]
    return bad, m


def _cut_path(
    ctx: _Context,
    surface: np.ndarray,
    normals: np.ndarray,
    passes: np.ndarray,
    feed_fallback: np.ndarray,
    touching: bool,
    approach: bool = True,
    level_normal: np.ndarray | None = None,
) -> ToolPath:
    """Cut points on the surface -> ToolPath with tip offsets, axes, approach and retract
    (``level_normal``: a contour's plane normal, which transitions and lifts keep to)."""
    feed = _tangents(surface, passes, feed_fallback)
    if ctx.fixed_axis is not None:
        axes = np.broadcast_to(ctx.fixed_axis, surface.shape).copy()
    else:
        axes = orient(normals, feed, ctx.lead, ctx.tilt)
    if touching:
        surface, normals, axes, passes = _blend_creases(ctx, surface, normals, axes, passes)
    tips = surface + _tip_offset(ctx, normals, axes)[:, None] * normals
    if touching:
        tips = _lift(ctx, tips, normals, axes, level_normal)
    n = len(tips)
    kinds = np.full(n, PointKind.CUT, dtype=np.int8)
    touch = np.full(n, touching)
    if approach and n:
        first = np.flatnonzero(np.r_[True, passes[1:] != passes[:-1]])
        last = np.r_[first[1:] - 1, n - 1]
        # Insert approach before each pass's first point and retract after its last.
        # Sort keys: approach 3i before its cut 3i+1, retract 3j+2 after the pass's last cut
        # 3j+1 and before the next pass's approach 3(j+1); no ties, even for one-point passes.
        order = np.concatenate([np.arange(n) * 3 + 1, first * 3, last * 3 + 2])
        kind = np.concatenate(
            [kinds, np.full(len(first), PointKind.APPROACH), np.full(len(last), PointKind.RETRACT)]
        ).astype(np.int8)
        src = np.concatenate([np.arange(n), first, last])
        up = np.concatenate([np.zeros(n), np.full(len(first) + len(last), ctx.standoff)])
        perm = np.argsort(order, kind="stable")
        src, kind, up = src[perm], kind[perm], up[perm]
        on = kind == PointKind.CUT
        tips = tips[src] - up[:, None] * axes[src]
        axes, kinds = axes[src], kind
        normals = np.where(on[:, None], normals[src], 0.0)
        passes = passes[src]
        touch = touch[src] & on
    return ToolPath(
        positions=np.ascontiguousarray(tips),
        axes=np.ascontiguousarray(axes),
        kinds=kinds,
        passes=passes.astype(np.int32),
        normals=np.ascontiguousarray(normals),
        touching=touch,
        axis_tol=np.full(len(tips), ctx.axis_tol),
    )


def _project(ctx: _Context, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface points and their normals: ``(N, 3) -> (N, 3), (N, 3)``."""
    closest, _, tri = trimesh.proximity.closest_point(ctx.part, points)
    return closest, _normals(ctx, ctx.part, closest, tri)


def _normals(
    ctx: _Context, mesh: trimesh.Trimesh, pts: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """Outward normals at points on faces, smoothed as the operation says (its crease angle)."""
    return surface_normals(mesh, pts, faces, smooth=ctx.smooth, crease_angle_rad=ctx.crease)


def facing_away(base: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the outward normal at a surface point faces away from the arm's base.

    ``n . (base - p) < 0`` for ``points``, ``normals`` ``(N, 3)`` and the base position ``(3,)``
    (part coords, mm). Such a point is on the far side of the part as the arm sees it (a
    reversed ray, a spot snapped onto an inner or back surface); zero normals are never away.
    """
    to_base = unit_rows(np.asarray(base, dtype=float) - points)
    return np.einsum("ni,ni->n", normals, to_base) < -1e-9


def _away_warning(ctx: _Context, points: np.ndarray, normals: np.ndarray, what: str) -> list[str]:
    """A warning naming how many of ``points`` lie on surface facing away from the base (none
    when the base is inside a watertight part: then every outward normal faces away from it)."""
    if ctx.mesh is not None and ctx.mesh.is_watertight and ctx.mesh.contains(ctx.base[None])[0]:
        return []
    away = facing_away(ctx.base, points, normals)
    if not np.any(away):
        return []
    first = int(np.flatnonzero(away)[0])
    return [
        f"warning: {ctx.where}: {int(away.sum())} of {len(points)} {what} lie on surface facing "
        f"away from the arm's base (outward normal . (base - point) < 0; first: {what} {first}"
        f" at {np.round(points[first], 3).tolist()} mm): the arm would have to reach round "
        "the part; check the direction or the points"
    ]


def _open_mesh_warning(ctx: _Context) -> list[str]:
    """A warning when points are projected onto a part mesh that is not watertight."""
    if ctx.part.is_watertight:
        return []
    return [
        f"warning: {ctx.where}: the part mesh is not watertight: points projected onto it may "
        "land on an inner or open surface (a spout, a bore's far wall)"
    ]


def _projection_warnings(
    ctx: _Context, surface: np.ndarray, normals: np.ndarray, what: str
) -> tuple[str, ...]:
    """Open-mesh and facing-away warnings for points projected onto the part."""
    return tuple(_open_mesh_warning(ctx) + _away_warning(ctx, surface, normals, what))


# --------------------------------------------------------------------------- strategies


def _check_count(n: int, op: OperationSpec, what: str) -> None:
    # A slip of a decimal point in a spacing must not fill the memory before anything is said.
    if n > MAX_POINTS:
        raise InputError(
            f"{n} tool-path points (more than {MAX_POINTS}): check {what}",
            where=f"operations.{op.name}",
        )


def _levels(op: ContourSpec) -> np.ndarray:
    if op.heights_mm is None:
        # The schema guarantees from_mm and to_mm with stepdown_mm.
        assert op.from_mm is not None and op.to_mm is not None and op.stepdown_mm is not None
        n = math.floor(abs(op.to_mm - op.from_mm) / op.stepdown_mm + 1e-9) + 1
        if n > MAX_LEVELS:
            raise InputError(
                f"{n} contour levels (more than {MAX_LEVELS}): check stepdown_mm",
                where=f"operations.{op.name}",
            )
    return op.levels()


def _cast_grid(op: RasterSpec, ctx: _Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The raster's grid on the region plane, cast from there along ``ray_direction``.

    Returns ``(hit (L, A) bool, point (L*A, 3), normal (L*A, 3))`` for ``L`` grid lines of
    ``A`` samples each, in zigzag order: ``hit`` where a ray meets a surface facing it (the
    front of the part as seen from the region's centre plane).
    """
    mesh, reg = ctx.part, op.region
    d = _unit(reg.ray_direction)
    u, v = perp_basis(d, math.radians(op.pattern_angle_deg))
    length, width = reg.size_mm
    n_along = max(1, math.ceil(length / op.sample_interval_mm - 1e-9)) + 1
    n_lines = math.floor(width / op.stepover_mm + 1e-9) + 1
    _check_count(n_along * n_lines, op, "stepover_mm and sample_interval_mm")
    s = np.linspace(-length / 2, length / 2, n_along)
    o = (np.arange(n_lines) - (n_lines - 1) / 2) * op.stepover_mm
    S = np.broadcast_to(s, (n_lines, n_along)).copy()
    if op.zigzag:
        S[1::2] = S[1::2, ::-1]
    off = np.broadcast_to(o[:, None], S.shape)
    center = np.asarray(reg.center_mm, dtype=float)
    # Rays start on the region's plane through center_mm: surface behind that plane (as the
    # ray runs) is not seen, so the centre chooses which skin is machined.
    origins = (center - CAST_BACKOFF_MM * d + S[..., None] * u + off[..., None] * v).reshape(-1, 3)
    ray_at = np.arange(S.size).reshape(S.shape)
    if op.zigzag:
        ray_at[1::2] = ray_at[1::2, ::-1]  # ray_at[line, k]: the ray at the k-th lowest s
    frame = (center - CAST_BACKOFF_MM * d, d, u, v)
    hit, point, face = _grid_first_hits(mesh, origins, frame, s, o, ray_at)
    normal = np.zeros_like(origins)
    normal[hit] = _normals(ctx, mesh, point[hit], face[hit])
    hit &= np.einsum("ni,i->n", normal, d) < -1e-6
    return hit.reshape(n_lines, n_along), point, normal


def _grid_first_hits(
    mesh: trimesh.Trimesh,
    origins: np.ndarray,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    s: np.ndarray,
    o: np.ndarray,
    ray_at: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first hit of each ray of a raster grid: ``(hit (R,) bool, point (R, 3), face (R,))``.

    ``origins (R, 3)``: the rays' starts ``c + s_k u + o_l v`` on the plane of ``frame = (c,
    d, u, v)`` (``d`` the rays' unit direction, ``u, v`` an orthonormal basis across it),
    ``s (A,)`` and ``o (L,)`` ascending, ``ray_at (L, A)`` the ray index at line ``l`` and
    ``s_k``. trimesh's ray test (the same plane intersection, barycentric and forward tests,
    :func:`trimesh.ray.ray_triangle.ray_triangle_id`) on each ray's candidate triangles, but
    the candidates found by the grid's arithmetic: the rays whose ``(s, o)`` fall in a
    triangle's box across ``d`` (grown by 1e-6 of the grid's size, far beyond rounding), not a
    per-ray R-tree query (a Python step per ray). The nearest forward hit wins, ties to the
    lowest face index.
    """
    from trimesh.constants import tol as tm_tol

    c, d, u, v = frame
    tri = mesh.triangles.view(np.ndarray)
    rel = tri - c
    tu, tv = rel @ u, rel @ v  # (F, 3) the corners across the rays
    size = 1.0 + float(max(np.ptp(tu), np.ptp(tv), np.ptp(s), np.ptp(o) if len(o) else 0.0))
    eps = 1e-6 * size
    l0 = np.searchsorted(o, tv.min(axis=1) - eps, "left")
    l1 = np.searchsorted(o, tv.max(axis=1) + eps, "right")
    k0 = np.searchsorted(s, tu.min(axis=1) - eps, "left")
    k1 = np.searchsorted(s, tu.max(axis=1) + eps, "right")
    nk = np.maximum(k1 - k0, 0)
    count = np.maximum(l1 - l0, 0) * nk
    faces = np.flatnonzero(count)
    normals = mesh.face_normals.view(np.ndarray)
    found: list[tuple[np.ndarray, ...]] = []
    # Pieces of whole triangles holding up to CAST_CHUNK_PAIRS pairs (one big triangle alone
    # may hold more).
    ends = np.cumsum(count[faces])
    cuts = np.searchsorted(
        ends,
        np.arange(CAST_CHUNK_PAIRS, int(ends[-1]) if len(ends) else 0, CAST_CHUNK_PAIRS),
        "right",
    )
    for piece in np.split(faces, np.unique(cuts)):
        if len(piece) == 0:
            continue
        n = count[piece]
        f = np.repeat(piece, n)
        j = np.arange(len(f)) - np.repeat(np.cumsum(n) - n, n)
        ray = ray_at[l0[f] + j // nk[f], k0[f] + j % nk[f]]
        dirs = np.broadcast_to(d, (len(f), 3))
        loc, valid = trimesh.intersections.planes_lines(tri[f, 0], normals[f], origins[ray], dirs)
        f, ray = f[valid], ray[valid]
        bary = trimesh.triangles.points_to_barycentric(tri[f], loc)
        inside = (bary > -tm_tol.zero).all(axis=1) & (bary < 1 + tm_tol.zero).all(axis=1)
        f, ray, loc = f[inside], ray[inside], loc[inside]
        dist = trimesh.util.diagonal_dot(loc - origins[ray], dirs[: len(ray)])
        ahead = dist > -1e-6
        found.append((ray[ahead], f[ahead], dist[ahead], loc[ahead]))
    hit = np.zeros(len(origins), dtype=bool)
    point = np.zeros_like(origins)
    face = np.zeros(len(origins), dtype=np.int64)
    if found:
        ray, f, dist, loc = (np.concatenate(x) for x in zip(*found, strict=True))
        order = np.lexsort((f, dist, ray))
        first = order[np.r_[True, ray[order][1:] != ray[order][:-1]]] if len(order) else order
        hit[ray[first]], point[ray[first]], face[ray[first]] = True, loc[first], f[first]
    return hit, point, face


def _holes(hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid points over holes: missed between two hits of the same line.

    Args:
        hit: ``(L, A)`` bool, ray hits per grid line.

    Returns:
        ``(gap (L, A) bool, holes (L,) int)``: the points in interior gaps, and how many gaps
        (holes crossed) each line has. Misses before a line's first hit or after its last are
        off the part's edge, not holes.
    """
    cols = np.arange(hit.shape[1])
    any_hit = np.asarray(hit.any(axis=1))
    first = np.argmax(hit, axis=1)
    last = hit.shape[1] - 1 - np.argmax(hit[:, ::-1], axis=1)
    inside = any_hit[:, None] & (cols >= first[:, None]) & (cols <= last[:, None])
    gap = inside & ~hit
    starts = gap & ~np.pad(gap, ((0, 0), (1, 0)))[:, :-1]
    return gap, starts.sum(axis=1)


def _holes_warning(op: RasterSpec, ctx: _Context, gap: np.ndarray, holes: np.ndarray) -> str:
    """One line: the grid points dropped over holes, per grid line, and what was done."""
    per_line = gap.sum(axis=1)
    lines = np.flatnonzero(per_line)
    listed = ", ".join(f"line {k}: {per_line[k]}" for k in lines[:MAX_LINES_LISTED])
    more = (
        f", ... ({len(lines) - MAX_LINES_LISTED} more lines)"
        if len(lines) > MAX_LINES_LISTED
        else ""
    )
    how = (
        "holes: lift: the pass retracts before each hole and re-approaches after it"
        if op.holes == "lift"
        else "holes: skip: the pass runs on across each hole without lifting"
    )
    return (
        f"warning: {ctx.where}: {int(per_line.sum())} of {gap.size} grid points fall over "
        f"{int(holes.sum())} hole(s) (no surface facing the ray) and are dropped ({listed}"
        f"{more}); {how}"
    )


def raster(op: RasterSpec, job: Job) -> ToolPath:
    """Zig-zag passes: a grid on the region's plane, cast along ``ray_direction`` onto the part.

    Rays start on the plane through ``center_mm`` (normal to the ray) and run along
    ``ray_direction``: the first surface beyond that plane facing the ray is machined. Passes
    run along the pattern direction (part x projected on the region plane, rotated by
    ``pattern_angle_deg`` about the ray direction), ``stepover_mm`` apart, sampled at most
    ``sample_interval_mm`` apart. Grid points over a hole (a miss, or a surface met from behind,
    between two hits of a line) are dropped and counted in a warning; with ``holes: lift`` the
    pass is split there (retract, re-approach), with ``holes: skip`` it runs on across.
    """
    ctx = _context(op, job)
    hit2, point, normal = _cast_grid(op, ctx)
    if not np.any(hit2):
        raise InputError(
            "the raster region does not meet the part along ray_direction (rays start on the "
            "plane through region.center_mm, which must lie on the arm's side of the surface)",
            where=f"operations.{op.name}.region",
        )
    n_lines, n_along = hit2.shape
    hit = hit2.ravel()
    line = np.repeat(np.arange(n_lines), n_along)
    if op.holes == "lift":
        # Passes: runs of consecutive hits within one grid line.
        brk = np.r_[True, (line[1:] != line[:-1]) | ~hit[:-1]]
        pass_id = np.cumsum(brk & hit) - 1
    else:
        pass_id = line
    gap, holes = _holes(hit2)
    warnings = [_holes_warning(op, ctx, gap, holes)] if np.any(gap) else []
    d = _unit(op.region.ray_direction)
    u, _ = perp_basis(d, math.radians(op.pattern_angle_deg))
    sign = np.where(np.arange(n_lines) % 2 == 1, -1.0, 1.0) if op.zigzag else np.ones(n_lines)
    fallback = sign[line[hit]][:, None] * u
    passes = np.unique(pass_id[hit], return_inverse=True)[1]
    warnings += _away_warning(ctx, point[hit], normal[hit], "cut points")
    tp = _cut_path(ctx, point[hit], normal[hit], passes, fallback, touching=True)
    notes = {
        "grid_points": int(hit.size),
        "cut_points": int(hit.sum()),
        "dropped_over_holes": int(gap.sum()),
        "dropped_off_edges": int(hit.size - hit.sum() - gap.sum()),
        "holes_crossed": int(holes.sum()),
        "holes": op.holes,
        "passes": int(passes.max()) + 1,
    }
    return replace(tp, warnings=tuple(warnings), notes=notes)


def _chain_segments(segments: np.ndarray) -> list[np.ndarray]:
    """Order plane-section segments ``(E, 2, 3)`` into polylines of segment indices.

    Endpoints are merged on a grid fine enough not to join distinct curves. The walk visits each
    segment once; it is per segment, not per point, and the topology needs it.
    """
    pts = segments.reshape(-1, 3)
    scale = max(float(np.ptp(pts, axis=0).max()), 1e-9)
    # Endpoints within a tolerance are one vertex: pairs from a KD-tree, joined transitively
    # (rounding to a grid would split pairs that straddle a grid line).
    pairs = cKDTree(pts).query_pairs(r=scale * 1e-9, output_type="ndarray")
    graph = coo_matrix(
        (np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts))
    )
    _, vid = connected_components(graph, directed=False)
    vid = vid.reshape(-1, 2)
    ok = vid[:, 0] != vid[:, 1]
    n_v = int(vid.max()) + 1
    inc: list[list[int]] = [[] for _ in range(n_v)]
    for edge in np.flatnonzero(ok).tolist():
        inc[vid[edge, 0]].append(edge)
        inc[vid[edge, 1]].append(edge)
    used = ~ok
    chains: list[np.ndarray] = []
    # Start open chains at their ends, then closed loops anywhere.
    starts = [v for v in range(n_v) if len(inc[v]) == 1] + list(range(n_v))
    for v0 in starts:
        free = [e for e in inc[v0] if not used[e]]
        if not free:
            continue
        chain: list[tuple[int, bool]] = []
        v: int = v0
        e: int | None = free[0]
        while e is not None:
            used[e] = True
            chain.append((e, bool(vid[e, 0] == v)))
            v = int(vid[e, 1] if vid[e, 0] == v else vid[e, 0])
            nxt = [x for x in inc[v] if not used[x]]
            e = nxt[0] if nxt else None
        chains.append(np.array([(c if fwd else ~c) for c, fwd in chain], dtype=np.int64))
    return chains


@dataclass(frozen=True, eq=False)
class _Loop:
    """One section curve of a contour level: ``poly (K, 3)`` mm (closed: last == first),
    ``faces (K-1,)`` the face each segment crosses, ``closed``, and ``depth``: how many closed
    loops of the same level enclose it (even: an outer wall, odd: a hole's wall)."""

    poly: np.ndarray
    faces: np.ndarray
    closed: bool
    depth: int = 0


def _inside(poly2: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """``(K,)`` bool: points ``(K, 2)`` inside the closed polygon ``(M, 2)`` (last == first),
    by the even-odd crossing rule."""
    a, b = poly2[:-1], poly2[1:]
    x, y = pts2[:, :1], pts2[:, 1:]
    straddle = (a[:, 1] > y) != (b[:, 1] > y)
    dy = np.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
    return np.count_nonzero(straddle & (x < xc), axis=1) % 2 == 1


def _chain_loops(segs: np.ndarray, fcs: np.ndarray, scale: float) -> list[_Loop]:
    """The section segments ``(E, 2, 3)`` of one level chained into loops (unoriented)."""
    out = []
    for chain in _chain_segments(segs):
        fwd = chain >= 0
        idx = np.where(fwd, chain, ~chain)
        a = np.where(fwd[:, None], segs[idx, 0], segs[idx, 1])
        b = np.where(fwd[:, None], segs[idx, 1], segs[idx, 0])
        poly = np.vstack([a, b[-1:]])
        closed = bool(np.linalg.norm(poly[0] - poly[-1]) < 1e-6 * max(1.0, scale))
        out.append(_Loop(poly, np.asarray(fcs)[idx], closed))
    return out


def _nest(loops: list[_Loop], basis: np.ndarray) -> list[_Loop]:
    """The loops with their nesting ``depth`` in the plane (``basis (3, 2)``: in-plane axes)."""
    flat = [lp.poly @ basis for lp in loops]
    out = []
    for i, lp in enumerate(loops):
        depth = sum(
            bool(_inside(flat[j], flat[i][:1])[0])
            for j, other in enumerate(loops)
            if j != i and other.closed
        )
        out.append(replace(lp, depth=depth))
    return out


def _select(loops: list[_Loop], op: ContourSpec, basis: np.ndarray) -> list[_Loop]:
    """The loops ``op.loops`` asks for: ``all``, ``outer`` (even depth), ``inner`` (odd), or
    the innermost closed loop enclosing ``contains_mm`` (projected onto the level's plane)."""
    sel = op.loops
    if sel == "all":
        return loops
    if sel == "outer":
        return [lp for lp in loops if lp.depth % 2 == 0]
    if sel == "inner":
        return [lp for lp in loops if lp.depth % 2 == 1]
    p2 = np.asarray(sel.contains_mm, dtype=float)[None] @ basis
    around = [lp for lp in loops if lp.closed and bool(_inside(lp.poly @ basis, p2)[0])]
    return [max(around, key=lambda lp: lp.depth)] if around else []


def _orient_loop(lp: _Loop, op: ContourSpec, nz: np.ndarray, u: np.ndarray) -> _Loop:
    """Run ``ccw`` or ``cw`` about ``nz``; a closed loop starts at its point farthest along
    ``u`` (so the output does not depend on trimesh's segment order)."""
    poly, seg_faces = lp.poly, lp.faces
    rel = poly - poly.mean(axis=0)
    area = 0.5 * np.sum(np.cross(rel[:-1], rel[1:]) @ nz)
    if (area > 0) != (op.direction == "ccw"):
        poly, seg_faces = poly[::-1], seg_faces[::-1]
    if lp.closed:
        start = int(np.argmax(poly[:-1] @ u))
        poly = np.vstack([np.roll(poly[:-1], -start, axis=0), poly[start : start + 1]])
        seg_faces = np.roll(seg_faces, -start)
    return replace(lp, poly=poly, faces=seg_faces)


def _sections(
    mesh: trimesh.Trimesh, nz: np.ndarray, levels: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Plane sections at ``levels`` along ``nz``, lifted to part coordinates: per level the
    ``(E, 2, 3)`` segments, and the ``(E,)`` faces they cross."""
    lines2d, to_3d, faces = trimesh.intersections.mesh_multiplane(
        mesh, plane_origin=np.zeros(3), plane_normal=nz, heights=levels
    )
    lines = [
        trimesh.transform_points(
            np.column_stack([np.asarray(seg).reshape(-1, 2), np.zeros(2 * len(seg))]), T
        ).reshape(-1, 2, 3)
        for seg, T in zip(lines2d, to_3d, strict=True)
    ]
    return lines, [np.asarray(f) for f in faces]


def _contour_loops(op: ContourSpec, ctx: _Context) -> tuple[list[list[_Loop]], list[dict]]:
    """Per level, the selected and oriented loops; and per level, how many it had."""
    mesh = ctx.part
    nz = _unit(op.plane_normal)
    levels = _levels(op)
    u, v = perp_basis(nz)
    basis = np.column_stack([u, v])
    lines, faces = _sections(mesh, nz, levels)
    kept_all, counts = [], []
    for h, segs, fcs in zip(levels, lines, faces, strict=True):
        loops = _nest(_chain_loops(np.asarray(segs), fcs, mesh.scale), basis) if len(segs) else []
        kept = [_orient_loop(lp, op, nz, u) for lp in _select(loops, op, basis)]
        inner = sum(lp.depth % 2 for lp in loops)
        counts.append(
            {"height_mm": float(h), "loops": len(loops), "inner": inner, "kept": len(kept)}
        )
        kept_all.append(kept)
    if not any(len(lp) for lp in kept_all):
        raise InputError(
            f"no contour plane at {levels.tolist()} mm along {list(op.plane_normal)} "
            + (
                "meets the part"
                if op.loops == "all" or not any(c["loops"] for c in counts)
                else f"has a loop to machine with loops: {_loops_text(op)}"
            ),
            where=f"operations.{op.name}",
        )
    return kept_all, counts


def _loops_text(op: ContourSpec) -> str:
    """``op.loops`` as written."""
    sel = op.loops
    return sel if isinstance(sel, str) else f"{{contains_mm: {list(sel.contains_mm)}}}"


def _contour_warning(op: ContourSpec, ctx: _Context, counts: list[dict]) -> list[str]:
    """With ``loops: all``, a warning when loops inside others (holes' walls) are machined."""
    inner = [c for c in counts if c["inner"] and op.loops == "all"]
    if not inner:
        return []
    where = ", ".join(f"{c['height_mm']:g} mm: {c['loops']} ({c['inner']} inner)" for c in inner)
    return [
        f"warning: {ctx.where}: loops inside other loops (a bore's or a pocket's wall, worked "
        f"from inside) are machined too, at {where}; loops: outer leaves them"
    ]


def contour(op: ContourSpec, job: Job) -> ToolPath:
    """Waterline loops: sections of the part by planes normal to ``plane_normal``.

    Each selected section curve (``loops``: all, outer, inner, or the one containing a point;
    a loop is inner when an odd number of closed loops of its level enclose it) is one pass,
    resampled at ``sample_interval_mm``, run ``ccw`` or ``cw`` about the plane normal, starting
    at its point farthest along the region's reference direction (part x projected), so the
    output does not depend on trimesh's segment order. The summary's notes list, per level,
    how many loops it had and how many were kept.
    """
    ctx = _context(op, job)
    mesh = ctx.part
    nz = _unit(op.plane_normal)
    u, _ = perp_basis(nz)
    kept, counts = _contour_loops(op, ctx)
    pts_all: list[np.ndarray] = []
    faces_all: list[np.ndarray] = []
    pass_all: list[np.ndarray] = []
    n_total = 0
    for lp in (lp for level in kept for lp in level):
        length = float(np.linalg.norm(np.diff(lp.poly, axis=0), axis=1).sum())
        n_total += math.ceil(length / op.sample_interval_mm) + 1
        _check_count(n_total, op, "sample_interval_mm")
        samples, seg = resample_polyline(lp.poly, op.sample_interval_mm)
        pts_all.append(samples)
        faces_all.append(lp.faces[seg])
        pass_all.append(np.full(len(samples), len(pass_all)))
    pts = np.vstack(pts_all)
    fcs = np.concatenate(faces_all)
    normals = _normals(ctx, mesh, pts, fcs)
    passes = np.concatenate(pass_all)
    feed0 = np.broadcast_to(u, pts.shape)
    tp = _cut_path(ctx, pts, normals, passes, feed0, touching=True, level_normal=nz)
    # No facing-away check here: a waterline runs round the part, half of it on the far side.
    warnings = _contour_warning(op, ctx, counts)
    return replace(tp, warnings=tuple(warnings), notes={"loops": _loops_text(op), "levels": counts})


def points(op: PointsSpec, job: Job) -> ToolPath:
    """Explicit spots, each its own pass: approach, the spot, retract.

    Spots are snapped to the closest surface point with ``project``. With no feed direction at a
    spot, lead and tilt are taken relative to part x projected onto the tangent plane.
    """
    ctx = _context(op, job)
    spots = np.asarray(op.spots_mm, dtype=float)
    if op.project:
        surface, normals = _project(ctx, spots)
    else:
        surface = spots
        if ctx.fixed_axis is None:
            raise InputError("axis mode normal needs project: true", where=f"operations.{op.name}")
        normals = -np.broadcast_to(ctx.fixed_axis, spots.shape)
    passes = np.arange(len(spots))
    tp = _cut_path(ctx, surface, normals, passes, np.array([1.0, 0.0, 0.0]), touching=op.project)
    if not op.project:
        # The axis stood in for the normal (for the ball offset); off the surface it is zero.
        return replace(tp, normals=np.zeros_like(tp.normals))
    return replace(tp, warnings=_projection_warnings(ctx, surface, normals, "spots"))


def path(op: PathSpec, job: Job) -> ToolPath:
    """An explicit polyline, resampled segment by segment (corners kept), one pass.

    With ``project: false`` it runs in free space (the paper's Fig. 8 line) with a fixed axis:
    normals are then zero and the tool is not touching.
    """
    ctx = _context(op, job)
    poly = np.asarray(op.points_mm, dtype=float)
    length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
    _check_count(math.ceil(length / op.sample_interval_mm) + len(poly), op, "sample_interval_mm")
    # Keep the given vertices exactly: resample each segment on its own.
    parts = [
        resample_polyline(poly[i : i + 2], op.sample_interval_mm)[0] for i in range(len(poly) - 1)
    ]
    samples = np.vstack([parts[0]] + [p[1:] for p in parts[1:]])
    if op.project:
        surface, normals = _project(ctx, samples)
    else:
        surface, normals = samples, np.zeros_like(samples)
    passes = np.zeros(len(surface), dtype=np.int64)
    feed0 = _unit(poly[-1] - poly[0]) if np.linalg.norm(poly[-1] - poly[0]) > 0 else [1, 0, 0]
    # Off the surface the normals are zero, so a ball centre is not offset: tips are as given.
    tp = _cut_path(ctx, surface, normals, passes, np.asarray(feed0), op.project, op.approach)
    if not op.project:
        return tp
    return replace(tp, warnings=_projection_warnings(ctx, surface, normals, "path points"))


def inspect(op: InspectSpec, job: Job) -> ToolPath:
    """Inspection stations: the tool axis must pass through each target, from a standoff in
    ``standoff_range_mm``. The nominal axis is ``-n`` (or the fixed direction)."""
    ctx = _context(op, job)
    targets = np.asarray(op.targets_mm, dtype=float)
    if op.project:
        surface, normals = _project(ctx, targets)
    else:
        surface, normals = targets, np.zeros_like(targets)
    if ctx.fixed_axis is not None:
        axes = np.broadcast_to(ctx.fixed_axis, surface.shape).copy()
    else:
        if not op.project:
            raise InputError("axis mode normal needs project: true", where=f"operations.{op.name}")
        axes = -normals
    n = len(surface)
    lo, hi = op.standoff_range_mm
    return ToolPath(
        positions=surface,
        axes=unit_rows(axes),
        kinds=np.full(n, PointKind.INSPECT, dtype=np.int8),
        passes=np.arange(n, dtype=np.int32),
        normals=normals,
        touching=np.zeros(n, dtype=bool),
        axis_tol=np.full(n, ctx.axis_tol),
        standoff_range=np.tile([float(lo), float(hi)], (n, 1)),
        warnings=_projection_warnings(ctx, surface, normals, "targets") if op.project else (),
    )


def split_pass(tp: ToolPath, before: int, cuts: ToolPath, first: int, standoff: float) -> ToolPath:
    """``tp`` with the cut points ``cuts`` inserted before point ``before`` (inside a pass,
    between ``before - 1`` and ``before``) and the pass split after the inserted point
    ``first - 1`` (``first = 0``: after point ``before - 1``): a retract and an approach
    inserted there, both at ``standoff`` mm along ``-axis`` from that last point of the first
    pass, as :func:`build` makes them (not touching, no normal). The points after the
    retract (``cuts[first:]`` and ``tp[before:]``) belong to a new pass: their pass indices
    and every later one go up by one. Returns a path with ``len(cuts) + 2`` more points.
    """
    k = len(cuts)
    if tp.standoff_range is not None or not 0 < before < len(tp) or not 0 <= first <= k:
        raise ShapeError(f"cannot split before point {before} after {first} of {k} new points")
    end = cuts.positions[first - 1] if first else tp.positions[before - 1]
    axis = cuts.axes[first - 1] if first else tp.axes[before - 1]
    tol = cuts.axis_tol[first - 1] if first else tp.axis_tol[before - 1]
    p = int(tp.passes[before - 1])
    up = end - standoff * axis
    kinds = np.r_[cuts.kinds[:first], PointKind.RETRACT, PointKind.APPROACH, cuts.kinds[first:]]
    new = {
        "positions": np.concatenate([cuts.positions[:first], [up, up], cuts.positions[first:]]),
        "axes": np.concatenate([cuts.axes[:first], [axis, axis], cuts.axes[first:]]),
        "kinds": kinds.astype(np.int8),
        "passes": np.r_[np.full(first + 1, p), np.full(k - first + 1, p + 1)].astype(np.int32),
        "normals": np.concatenate([cuts.normals[:first], np.zeros((2, 3)), cuts.normals[first:]]),
        "touching": np.r_[cuts.touching[:first], False, False, cuts.touching[first:]],
        "axis_tol": np.r_[cuts.axis_tol[:first], tol, tol, cuts.axis_tol[first:]],
    }
    out = {f: np.insert(getattr(tp, f), before, v, axis=0) for f, v in new.items()}
    out["passes"][before + k + 2 :] += 1
    return replace(tp, **out)


def _dispatch(op: OperationSpec, job: Job) -> ToolPath:
    """The strategy of the operation's type."""
    if isinstance(op, RasterSpec):
        return raster(op, job)
    if isinstance(op, ContourSpec):
        return contour(op, job)
    if isinstance(op, PointsSpec):
        return points(op, job)
    if isinstance(op, PathSpec):
        return path(op, job)
    return inspect(op, job)


def build(op: OperationSpec, job: Job) -> ToolPath:
    """The tool path of one operation of ``job`` (a :class:`hrsa_cam.job.Job`).

    Raises:
        JobError: the operation cannot make a tool path (its region misses the part, a spacing
            gives too many points), named by the job file, line and operation.
    """
    try:
        return _dispatch(op, job)
    except JobError:
        raise
    except InputError as exc:
        reason = str(exc).split(": ", 1)[-1] if exc.where else str(exc)
        raise job.error(op, f"{op.name}: {reason}") from None
