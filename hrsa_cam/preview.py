"""What a preview shows: the data of a plan or a program, and the list of steps that draw it.

:class:`PreviewData` gathers, in path order, everything a picture of a job or a program needs
(the robot, the part, the keep-outs, the tool-path points with their errors, clearance,
strategy and the tool's gouge margin, the joints). :func:`draw_steps` turns it into a list of
primitives (:class:`Surface`, :class:`PathLine`, :class:`ErrorMarkers`,
:class:`StrategyMarkers`, :class:`GougeMarkers`, :class:`ArmPose`) in drawing order;
``hrsa_cam.plots`` renders that one list as a PNG and as HTML, so the two views show the same
things.

It sits at the end of the flow: it reads plans, programs and verify reports, and nothing below
imports it. Units: mm and radians.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Union

import numpy as np
import trimesh

from . import kinematics as kin
from .confinement import Bore, Box, Cylinder, KeepOut, MeshKeepOut
from .exceptions import InputError
from .geometry import frame_from_axis, reference_x
from .kinds import DWELL, INTERPOLATED_MOVE, KIND_LETTER, ON_PASS_LETTERS, PointKind
from .program import Program
from .robot import Robot
from .verify import VerifyReport, block_gouge_margin, gouge_tolerance_mm, verify_program

if TYPE_CHECKING:
    from .job import Job
    from .planner import OperationPlan, Plan

__all__ = [
    "COLORS",
    "ArmPose",
    "ErrorMarkers",
    "GougeMarkers",
    "PathLine",
    "PreviewData",
    "Step",
    "StrategyMarkers",
    "Surface",
    "camera_view",
    "draw_steps",
    "other_keep_outs",
    "parse_at",
    "parse_view",
    "plan_gouge",
    "program_clearance",
    "program_series",
    "strategy_label",
    "tube",
]

#: Block letters drawn with a marker: cutting points, inspection stations and their dwells
#: (approach, retract, link and interpolated blocks are only part of the path line).
_MARKED_LETTERS = (KIND_LETTER[PointKind.CUT], KIND_LETTER[PointKind.INSPECT], DWELL)
_ON_PASS = sorted(ON_PASS_LETTERS)


#: What ``--color`` may colour the path by (:func:`draw_steps`).
COLORS: tuple[str, ...] = ("error", "strategy", "gouge")


def strategy_label(dof: int) -> str:
    """``2 -> "2 DoF"``; 0 (no strategy served the point) -> ``"no strategy"``."""
    return "no strategy" if int(dof) == 0 else f"{int(dof)} DoF"


# --------------------------------------------------------------------------- preview data


@dataclass(frozen=True, eq=False)
class PreviewData:
    """What a preview shows, from a plan or from a program. ``K`` path points, in path order.

    Attributes:
        title: names the job (or program).
        robot: the robot (lengths, base, body radii).
        part: the part mesh, part coordinates, mm, or None.
        keep_outs: keep-out primitives and meshes other than the part itself.
        positions: ``(K, 3)`` tool-tip targets, mm. axes: ``(K, 3)`` unit tool axes (into the
            part), used to put the camera on the side the tool works from.
        position_error: ``(K,)`` mm, from an independent FK. axis_error: ``(K,)`` rad.
        clearance: ``(K,)`` mm body clearance, NaN where not known.
        strategy: ``(K,)`` int DoF of the strategy that serves the point, 0 for none.
        operation: ``(K,)`` int index into ``operation_names``. point: ``(K,)`` int index of
            the point within its operation (-1 for interpolated program blocks).
        q: ``(K, 6)`` the arm's actual joints, rad (a program's commanded ones, mapped).
        marked: ``(K,)`` bool: points drawn with a marker (cutting and inspection points;
            approach, retract and link points are only part of the path line).
        position_tol_mm: the position tolerance, mm, marked on the colour bar.
        ok: ``(K,)`` bool: the point passed its judge (the planner's tolerance, limit and
            clearance tests; for a program, no violation of the independent check on its line).
            None: every point passed (see :attr:`passed`).
        gouge: ``(K,)`` mm, the tool's gouge margin from the part (its solid against the part
            mesh: 0 touching, negative = inside by that much), NaN where it was not judged;
            None where it is not known at all (a program shown without its job).
        gouge_tol_mm: how far the tool may enter the part, mm (``tolerances.gouge_mm``), NaN
            unknown. gouge_unjudged: why the NaN points of :attr:`gouge` were not judged.
    """

    title: str
    robot: Robot
    part: trimesh.Trimesh | None
    keep_outs: tuple[KeepOut, ...]
    positions: np.ndarray
    axes: np.ndarray
    position_error: np.ndarray
    axis_error: np.ndarray
    clearance: np.ndarray
    strategy: np.ndarray
    operation: np.ndarray
    operation_names: tuple[str, ...]
    point: np.ndarray
    q: np.ndarray
    marked: np.ndarray
    position_tol_mm: float = float("nan")
    ok: np.ndarray | None = None
    gouge: np.ndarray | None = None
    gouge_tol_mm: float = float("nan")
    gouge_unjudged: str = "not judged"

    def __post_init__(self) -> None:
        if self.ok is None:
            object.__setattr__(self, "ok", np.ones(len(self.positions), dtype=bool))

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def passed(self) -> np.ndarray:
        """``(K,)`` bool: :attr:`ok`, never None."""
        return np.ones(len(self), dtype=bool) if self.ok is None else self.ok

    @classmethod
    def from_plan(cls, plan: Plan) -> PreviewData:
        """From a :class:`~hrsa_cam.planner.Plan` (errors, clearance and gouge margins as the
        planner judged them; see :func:`plan_gouge`)."""
        job = plan.job
        ops = list(plan.operations)
        if not ops or sum(len(op.q) for op in ops) == 0:
            raise InputError("the plan has no points to show", where=str(job.name))

        def cat(f):
            return np.concatenate([np.asarray(f(op)) for op in ops])

        kinds = cat(lambda op: op.toolpath.kinds)
        gouge = np.concatenate([plan_gouge(op) for op in ops])
        return cls(
            title=str(job.name),
            robot=job.robot,
            part=job.part,
            keep_outs=other_keep_outs(job.confinement.keep_outs, job.part),
            positions=cat(lambda op: op.toolpath.positions).astype(float),
            axes=cat(lambda op: op.toolpath.axes).astype(float),
            position_error=cat(lambda op: op.position_error).astype(float),
            axis_error=cat(lambda op: op.axis_error).astype(float),
            clearance=cat(lambda op: op.clearance).astype(float),
            strategy=cat(lambda op: np.full(len(op.q), op.strategy_dof or 0)).astype(int),
            operation=np.concatenate([np.full(len(op.q), i) for i, op in enumerate(ops)]),
            operation_names=tuple(op.name for op in ops),
            point=np.concatenate([np.arange(len(op.q)) for op in ops]),
            q=cat(lambda op: op.q).astype(float),
            marked=np.isin(kinds, [int(PointKind.CUT), int(PointKind.INSPECT)]),
            position_tol_mm=float(job.tolerances.position_mm),
            ok=cat(lambda op: op.ok).astype(bool),
            gouge=gouge,
            gouge_tol_mm=gouge_tolerance_mm(job),
            gouge_unjudged=_unjudged_why(plan, kinds, gouge),
        )

    @classmethod
    def from_program(
        cls, program: Program, report: VerifyReport | None = None, job: Job | None = None
    ) -> PreviewData:
        """From a parsed program (``program.read_program``), one point per motion block.

        Args:
            program: the :class:`~hrsa_cam.program.Program`.
            report: its :class:`~hrsa_cam.verify.VerifyReport` (errors from an independent FK);
                computed here if None.
            job: optional job: adds the part, the keep-outs, the body clearance and the tool's
                gouge margin at each block (:func:`hrsa_cam.verify.block_gouge_margin`: FK of
                the block's words, independent of the planner).
        """
        b = program.blocks
        if len(b) == 0:
            raise InputError("the program has no blocks", where=str(program.file))
        if report is None:
            report = verify_program(program, job)
        op = np.asarray(b.op, dtype=int)
        strategies = _program_strategies(program)
        known = (op >= 0) & (op < len(strategies))
        strategy = np.where(known, np.asarray([*strategies, 0])[np.where(known, op, -1)], 0)
        part: trimesh.Trimesh | None = None
        keep: tuple[KeepOut, ...] = ()
        clearance = np.full(len(b), np.nan)
        gouge: np.ndarray | None = None
        gouge_tol = float("nan")
        if job is not None:
            part = job.part
            keep = other_keep_outs(job.confinement.keep_outs, job.part)
            clearance = program_clearance(program, job)
            g = block_gouge_margin(program, job)
            gouge = np.full(len(b), np.nan) if g is None else np.asarray(g, dtype=float)
            gouge_tol = gouge_tolerance_mm(job)
        name = program.header.get("job.name", "program")
        return cls(
            title=f"{name} ({os.path.basename(str(program.file))})" if program.file else name,
            robot=program.robot,
            part=part,
            keep_outs=keep,
            positions=np.asarray(b.target_pos, dtype=float),
            axes=np.asarray(b.target_axis, dtype=float),
            position_error=np.asarray(report.position_error, dtype=float),
            axis_error=np.asarray(report.axis_error, dtype=float),
            clearance=clearance,
            strategy=strategy.astype(int),
            operation=np.where(known, op, 0),
            operation_names=tuple(
                str(o.get("name", f"op{i}")) for i, o in enumerate(program.operations)
            )
            or ("program",),
            point=np.asarray(b.point, dtype=int),
            q=program.robot.actual_joints(np.asarray(b.q, dtype=float)),
            marked=np.isin(b.kind, _MARKED_LETTERS),
            position_tol_mm=float(program.tolerances.get("position_mm", float("nan"))),
            ok=~np.isin(b.line, [v.line for v in report.violations]),
            gouge=gouge,
            gouge_tol_mm=gouge_tol,
            gouge_unjudged="no part" if job is not None and job.part is None else "not judged",
        )


def plan_gouge(op: OperationPlan) -> np.ndarray:
    """The planner's gouge margin of an operation per point, mm ``(N,)``, NaN where it was not
    judged (inspection, no part)."""
    if op.gouge_margin is None:
        return np.full(len(op.q), np.nan)
    g = np.asarray(op.gouge_margin, dtype=float).copy()
    g[~np.isfinite(g)] = np.nan
    return g


def _unjudged_why(plan: Plan, kinds: np.ndarray, gouge: np.ndarray) -> str:
    """Why the marked points without a gouge margin were not judged: ``"no part"``,
    ``"inspection"`` or ``"not judged by the planner"``."""
    if plan.job.part is None:
        return "no part"
    inspect = kinds == int(PointKind.INSPECT)
    unjudged = np.isnan(gouge) & np.isin(kinds, [int(PointKind.CUT), int(PointKind.INSPECT)])
    if unjudged.any() and not (unjudged & ~inspect).any():
        return "inspection"
    return "not judged by the planner"


def _program_strategies(program: Program) -> list[int]:
    """The DoF of each operation's strategy from its header (``"4dof"`` -> 4; none -> 0)."""
    out = []
    for o in program.operations:
        s = str(o.get("strategy", "none")).removesuffix("dof")
        out.append(int(s) if s.isdigit() else 0)
    return out


def other_keep_outs(
    keep_outs: Sequence[KeepOut], part: trimesh.Trimesh | None
) -> tuple[KeepOut, ...]:
    """The keep-outs without the part itself (drawn shaded, not as a keep-out)."""
    return tuple(k for k in keep_outs if not (isinstance(k, MeshKeepOut) and k.mesh is part))


def program_clearance(program: Program, job: Job) -> np.ndarray:
    """Body clearance at each block of a program against a job's keep-outs, mm ``(M,)``.

    The tip exemption follows ``verify``: cutting blocks (``C``, ``I``) of touching operations,
    and the interpolated move blocks (``M``) of a move that starts or ends at one (an approach
    ends on the surface, so its last millimetres are inside the margin by design).
    """
    b = program.blocks
    m = len(b)
    touch_op = np.array([bool(o.get("touching", True)) for o in program.operations] or [False])
    op = np.clip(np.asarray(b.op, dtype=int), 0, len(touch_op) - 1)
    cut = np.isin(b.kind, _ON_PASS) & touch_op[op]
    move = np.asarray(b.kind) == INTERPOLATED_MOVE
    idx = np.arange(m)
    prev_end = np.maximum.accumulate(np.where(~move, idx, 0))
    next_end = np.minimum.accumulate(np.where(~move, idx, m - 1)[::-1])[::-1]
    touching = cut | (move & (cut[prev_end] | cut[next_end]))
    q = program.robot.actual_joints(b.q)
    return job.confinement.body_clearance(program.robot, q, touching=touching).clearance


def program_series(
    program: Program, report: VerifyReport | None = None, job: Job | None = None
) -> dict[str, np.ndarray]:
    """Per-block series of a program for ``plots.plot_program_errors``.

    Returns a dict of ``(M,)`` arrays ``time_s``, ``position_error`` (mm), ``axis_error`` (rad),
    ``clearance`` (mm, NaN without a job), ``tip_speed`` (mm/s, of the chord into each block),
    ``feed`` (mm/s, the operation's feed on cutting blocks, NaN elsewhere), and
    ``velocity_use`` ``(M, 6)``: ``|dw/dt| / vel_limit`` per bending-vector component.
    """
    b = program.blocks
    if report is None:
        report = verify_program(program, None)
    robot = program.robot
    tip = robot.commanded_tool_pose(b.q)[:, :3, 3]
    dur = np.asarray(b.duration, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.linalg.norm(np.diff(tip, axis=0), axis=1)
        speed = np.concatenate([[np.nan], np.where(dur[1:] > 0, step / dur[1:], np.nan)])
        dw = np.abs(np.diff(kin.to_bending_vector(b.q), axis=0))
        use = np.where(dur[1:, None] > 0, dw / dur[1:, None] / robot.vel_limit, np.nan)
    feeds = np.array([float(o.get("feed_mm_s", np.nan)) for o in program.operations] or [np.nan])
    op = np.clip(np.asarray(b.op, dtype=int), 0, len(feeds) - 1)
    feed = np.where(np.isin(b.kind, _ON_PASS), feeds[op], np.nan)
    return {
        "time_s": np.asarray(b.times, dtype=float),
        "position_error": np.asarray(report.position_error, dtype=float),
        "axis_error": np.asarray(report.axis_error, dtype=float),
        "clearance": program_clearance(program, job)
        if job is not None
        else np.full(len(b), np.nan),
        "tip_speed": speed,
        "feed": feed,
        "velocity_use": np.concatenate([np.full((1, 6), np.nan), use]),
    }


def parse_at(text: str, data: PreviewData) -> list[int]:
    """``"first,worst,last"`` or point indices (0-based, in path order) -> indices.

    ``worst`` is the point with the largest position error.
    """
    k = len(data)
    out: list[int] = []
    for tok in str(text).split(","):
        tok = tok.strip().lower()
        if tok == "first":
            out.append(0)
        elif tok == "last":
            out.append(k - 1)
        elif tok == "worst":
            err_ = np.where(np.isfinite(data.position_error), data.position_error, -np.inf)
            out.append(int(np.argmax(err_)))
        elif tok.lstrip("-").isdigit():
            i = int(tok)
            if not 0 <= i < k:
                raise InputError(f"point {i} is not in 0..{k - 1}", where="--at")
            out.append(i)
        else:
            raise InputError(
                f"expected first, worst, last or a point index, got {tok!r}", where="--at"
            )
    return list(dict.fromkeys(out))


# --------------------------------------------------------------------------- geometry to draw


def keep_out_mesh(k: KeepOut) -> trimesh.Trimesh:
    """A triangle mesh that draws a keep-out (a bore as a short-walled tube)."""
    if isinstance(k, MeshKeepOut):
        return k.mesh
    if isinstance(k, Box):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = k.rotation, k.center
        return trimesh.creation.box(extents=k.size, transform=T)
    if isinstance(k, Cylinder):
        return trimesh.creation.cylinder(radius=k.radius, segment=[k.p0, k.p1], sections=48)
    if isinstance(k, Bore):
        wall = max(2.0, 0.15 * k.radius)
        return trimesh.creation.annulus(
            r_min=k.radius, r_max=k.radius + wall, segment=[k.p0, k.p1], sections=48
        )
    raise InputError(f"cannot draw a {type(k).__name__}", where="keep_outs")


def tube(points: np.ndarray, radius: float, m: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A tube of ``radius`` (mm) around a polyline ``(n, 3)``: vertices ``(n * m, 3)`` (ring
    by ring, ``m`` per point) and triangles ``(2 (n - 1) m, 3)``."""
    n = len(points)
    t = np.gradient(points, axis=0)
    # Frames from the tangents, as everywhere (geometry.frame_from_axis), but with one roll
    # reference for the whole tube, chosen from its first tangent: a per-point reference would
    # switch from x to y where the tube turns past |t_x| = 0.9 and twist the rings there.
    F = frame_from_axis(t, ref=reference_x(t[0]))
    u, v = F[:, :3, 1], -F[:, :3, 0]  # the rings start on y = t x x (a quarter turn on)
    a = np.linspace(0.0, 2 * np.pi, m, endpoint=False)
    ring = np.cos(a)[None, :, None] * u[:, None] + np.sin(a)[None, :, None] * v[:, None]
    verts = (points[:, None, :] + radius * ring).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(m), indexing="ij")
    a0, a1 = i * m + j, i * m + (j + 1) % m
    b0, b1 = a0 + m, a1 + m
    faces = np.concatenate([np.stack([a0, a1, b1], -1), np.stack([a0, b1, b0], -1)]).reshape(-1, 3)
    return verts, faces


def arm_backbones(data: PreviewData, idx: Sequence[int], n: int = 41) -> np.ndarray:
    """Backbone points of the chosen configurations in part coordinates, ``(len, 3, n, 3)``."""
    q = data.q[list(idx)]
    bb = kin.backbone(q, data.robot.lengths, n)
    R, t = data.robot.base[:3, :3], data.robot.base[:3, 3]
    return bb.points @ R.T + t


#: Named views, ``(elev, azim)`` in degrees (matplotlib's convention: the camera sits along
#: ``(cos e cos a, cos e sin a, sin e)`` from the scene); ``across-arm`` and ``along-arm``
#: depend on the job and are computed by :func:`camera_view`.
NAMED_VIEWS: dict[str, tuple[float, float]] = {
    "front": (0.0, -90.0),  # from -y, looking along +y
    "side": (0.0, 0.0),  # from +x, looking along -x
    "top": (90.0, -90.0),  # from +z, looking down
    "iso": (30.0, -60.0),
}
#: The views :func:`parse_view` accepts by name (the default first).
VIEW_NAMES: tuple[str, ...] = ("across-arm", "along-arm", *NAMED_VIEWS)
#: Elevation of the across-arm view above the plane of the arm's line, deg.
ACROSS_ARM_ELEV_DEG: float = 20.0


def _arm_line(data: PreviewData) -> tuple[np.ndarray, np.ndarray]:
    """``(base (3,), d (3,))``: the arm's base and the unit direction from it to the work (the
    part's centre, or the path's mean point), part coords; ``d`` is +z if they coincide."""
    target = (
        np.asarray(data.part.bounds, float).mean(axis=0)
        if data.part is not None
        else np.nanmean(data.positions, axis=0)
    )
    base = np.asarray(data.robot.base[:3, 3], dtype=float)
    d = target - base
    n = float(np.linalg.norm(d))
    return base, d / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])


def _elev_azim(c: np.ndarray) -> tuple[float, float]:
    """Camera direction ``(3,)`` (from the scene towards the camera) -> ``(elev, azim)`` deg."""
    c = c / np.linalg.norm(c)
    elev = float(np.degrees(np.arcsin(np.clip(c[2], -1.0, 1.0))))
    azim = float(np.degrees(np.arctan2(c[1], c[0]))) if np.hypot(c[0], c[1]) > 1e-9 else -90.0
    return round(elev, 6) + 0.0, round(azim, 6) + 0.0


def camera_view(data: PreviewData, view: str = "across-arm") -> tuple[float, float]:
    """Camera ``(elev, azim)`` in degrees for a named view (:data:`VIEW_NAMES`).

    ``across-arm`` (the default) looks at right angles to the line from the arm's base to the
    part, from :data:`ACROSS_ARM_ELEV_DEG` above that line's horizontal side, so the arm's depth
    into the part and its clearance are seen side-on; ``along-arm`` looks from behind the base
    down that line (the view of a job whose tool axis runs along the arm, where depth is lost).
    """
    if view in NAMED_VIEWS:
        return NAMED_VIEWS[view]
    _, d = _arm_line(data)
    if view == "along-arm":
        return _elev_azim(-d)
    if view != "across-arm":
        raise InputError(f"expected one of {', '.join(VIEW_NAMES)}, got {view!r}", where="--view")
    side = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(side) < 0.2:  # the arm runs (nearly) vertically: look from -y
        side = np.cross([1.0, 0.0, 0.0], d)
    side /= np.linalg.norm(side)
    up = np.cross(side, d)
    up = up if up[2] >= 0 else -up
    e = np.radians(ACROSS_ARM_ELEV_DEG)
    return _elev_azim(np.cos(e) * side + np.sin(e) * up)


def parse_view(text: str, data: PreviewData) -> tuple[float, float]:
    """``--view``: a name of :data:`VIEW_NAMES`, or ``AZIMUTH,ELEVATION`` in degrees ->
    camera ``(elev, azim)`` deg."""
    t = str(text).strip().lower()
    if t in VIEW_NAMES:
        return camera_view(data, t)
    try:
        az, el = (float(x) for x in t.split(","))
    except ValueError:
        raise InputError(
            f"expected {', '.join(VIEW_NAMES)} or AZIMUTH,ELEVATION in degrees, got {text!r}",
            where="--view",
        ) from None
    if not (np.isfinite(az) and np.isfinite(el) and -90.0 <= el <= 90.0):
        raise InputError(f"elevation must be -90..90 deg, got {text!r}", where="--view")
    return el, az


# --------------------------------------------------------------------------- draw steps


@dataclass(frozen=True, eq=False)
class Surface:
    """A triangle mesh: the part (``role="part"``, shaded) or a keep-out (translucent)."""

    mesh: trimesh.Trimesh
    role: Literal["part", "keep_out"]
    name: str


@dataclass(frozen=True, eq=False)
class PathLine:
    """The tool path through all ``(K, 3)`` points, mm, in path order; ``operation`` ``(K,)``
    says which operation each point belongs to (a renderer may break the line between them)."""

    points: np.ndarray
    operation: np.ndarray


@dataclass(frozen=True, eq=False)
class ErrorMarkers:
    """Markers coloured by position error: path points ``index`` ``(k,)``, at ``points``
    ``(k, 3)`` mm, with ``error`` ``(k,)`` mm; the colour scale runs ``0..vmax`` mm and the
    tolerance ``tol_mm`` (NaN: none) is marked on it when within the scale."""

    index: np.ndarray
    points: np.ndarray
    error: np.ndarray
    vmax: float
    tol_mm: float


@dataclass(frozen=True, eq=False)
class StrategyMarkers:
    """Markers of the path points ``index`` ``(k,)`` at ``points`` ``(k, 3)`` mm served by one
    strategy of ``dof`` DoF (0: none)."""

    index: np.ndarray
    points: np.ndarray
    dof: int
    label: str


@dataclass(frozen=True, eq=False)
class GougeMarkers:
    """Markers coloured by the tool's gouge margin: path points ``index`` ``(k,)`` at
    ``points`` ``(k, 3)`` mm with ``margin`` ``(k,)`` mm (negative: into the part; NaN: not
    judged, drawn grey, ``unjudged`` says why). The colour scale is diverging about 0 with
    symmetric limits ``-vlim..vlim`` mm; ``tol_mm`` (NaN: none) is the gouge tolerance, marked
    at ``-tol_mm``."""

    index: np.ndarray
    points: np.ndarray
    margin: np.ndarray
    vlim: float
    tol_mm: float
    unjudged: str

    @property
    def judged(self) -> np.ndarray:
        """``(k,)`` bool: the markers with a margin."""
        return np.isfinite(self.margin)


@dataclass(frozen=True, eq=False)
class ArmPose:
    """The arm's body at path point ``index``: ``backbone`` ``(3, n, 3)`` mm per section with
    body ``radius`` ``(3,)`` mm, a ``label`` placed at ``label_at`` ``(3,)`` and a one-line
    ``note`` of its errors and clearance."""

    index: int
    label: str
    backbone: np.ndarray
    radius: np.ndarray
    label_at: np.ndarray
    note: str


Step = Union[Surface, PathLine, ErrorMarkers, StrategyMarkers, GougeMarkers, ArmPose]  # noqa: UP007


def draw_steps(
    data: PreviewData, color: str = "error", at: Sequence[int] | None = None
) -> list[Step]:
    """What a preview draws, in order: the part, the keep-outs, the path line, its markers
    (coloured by ``color``: ``"error"``, ``"strategy"`` or ``"gouge"``, which needs
    :attr:`PreviewData.gouge`) and the arm at the path points ``at`` (None: first, worst and
    last)."""
    if color not in COLORS:
        raise InputError(f"expected one of {', '.join(COLORS)}, got {color!r}", where="color")
    if color == "gouge" and data.gouge is None:
        raise InputError("no gouge margins: a program needs its job (the part)", where="color")
    idx = parse_at("first,worst,last", data) if at is None else [int(i) for i in at]
    for i in idx:
        if not 0 <= i < len(data):
            raise InputError(f"point {i} is not in 0..{len(data) - 1}", where="at")
    steps: list[Step] = []
    if data.part is not None:
        steps.append(Surface(data.part, "part", "part"))
    for n, k in enumerate(other_keep_outs(data.keep_outs, data.part)):
        steps.append(Surface(keep_out_mesh(k), "keep_out", f"keep-out {n}"))
    steps.append(PathLine(data.positions, data.operation))
    steps += _markers(data, color)
    steps += _arm_poses(data, idx)
    return steps


def _markers(data: PreviewData, color: str) -> list[Step]:
    """The marked points (all points if none is marked), one group per strategy or one group
    coloured by error."""
    mk = data.marked if data.marked.any() else np.ones(len(data), bool)
    if color == "gouge":
        return [_gouge_markers(data, mk)]
    if color == "error":
        err_ = data.position_error[mk]
        vmax = float(np.nanmax(err_)) if np.isfinite(err_).any() else 1.0
        tol = float(data.position_tol_mm)
        if np.isfinite(tol):
            vmax = max(vmax, tol)
        return [ErrorMarkers(np.flatnonzero(mk), data.positions[mk], err_, vmax, tol)]
    out: list[Step] = []
    for dof in sorted(np.unique(data.strategy[mk])):
        sel = mk & (data.strategy == dof)
        out.append(
            StrategyMarkers(np.flatnonzero(sel), data.positions[sel], int(dof), strategy_label(dof))
        )
    return out


def _gouge_markers(data: PreviewData, mk: np.ndarray) -> GougeMarkers:
    """The marked points on a diverging scale of the gouge margin, its limits symmetric: the
    largest margin in size, at least the gouge tolerance (so that margins within it, the
    rounding of a tool that touches, stay near the scale's middle)."""
    assert data.gouge is not None
    g = np.asarray(data.gouge, dtype=float)[mk]
    fin = np.isfinite(g)
    tol = float(data.gouge_tol_mm)
    vlim = float(np.abs(g[fin]).max()) if fin.any() else 0.0
    if np.isfinite(tol):
        vlim = max(vlim, tol)
    vlim = vlim if vlim > 0 else 1.0
    return GougeMarkers(np.flatnonzero(mk), data.positions[mk], g, vlim, tol, data.gouge_unjudged)


def _arm_poses(data: PreviewData, idx: Sequence[int]) -> list[Step]:
    """One :class:`ArmPose` per chosen point, named first / worst / last or ``#i``."""
    arms = arm_backbones(data, idx)
    names = {0: "first", len(data) - 1: "last"}
    names.setdefault(parse_at("worst", data)[0], "worst")
    out: list[Step] = []
    for j, i in enumerate(idx):
        label = names.get(i, f"#{i}")
        c = data.clearance[i]
        note = (
            f"{label}: point {i} ({data.operation_names[data.operation[i]]} "
            f"{data.point[i]}), error {data.position_error[i]:.3g} mm, "
            f"{np.degrees(data.axis_error[i]):.3g} deg"
        )
        if np.isfinite(c):
            note += f", clearance {c:.2f} mm"
        # Labels step back along section 2 so that arms drawn close together stay readable.
        out.append(ArmPose(i, label, arms[j], data.robot.body_radius, arms[j, 1, -1 - 6 * j], note))
    return out
