"""Pictures: the workspace, previews of the arm, the part and the tool path, and error plots.

Everything renders headless with matplotlib's Agg canvas on a private :class:`Figure` (no global
``pyplot`` state, safe in a notebook or a server), to PNG bytes that are written atomically.
Sizes are exact pixels: a figure of ``size_px`` at :data:`STYLE` ``dpi``, never cropped. The same
input gives the same bytes (no timestamps in the PNG; fixed HTML element ids).

The interactive view (:func:`render_preview_html`) uses plotly with its library embedded in the
file, so it works offline; plotly is the optional ``html`` extra.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kinematics as kin
from .confinement import Bore, Box, Cylinder, MeshKeepOut
from .exceptions import InputError, ShapeError
from .io import atomic_write_bytes, atomic_write_text
from .robot import Robot

__all__ = [
    "STYLE",
    "PreviewData",
    "parse_at",
    "parse_size",
    "plot_program_errors",
    "plot_workspace",
    "render_preview",
    "render_preview_html",
]

#: The one look of every picture. Colours are matplotlib colour strings.
STYLE: dict[str, Any] = {
    "dpi": 100,
    "font_size": 10,
    "background": "#ffffff",
    "grid": "#d9d9d9",
    "part": "#8fa8c8",  # steel blue, shaded by a fixed light
    "keep_out": "#e45756",
    "keep_out_alpha": 0.16,
    "path_line": "#7f7f7f",
    "error_cmap": "viridis",
    "sections": ("#d62728", "#1f77b4", "#2ca02c"),  # sections 1, 2, 3 (Fig. 5 of the paper)
    "arm_alpha": 0.55,
    "strategy": {2: "#1f77b4", 4: "#ff7f0e", 6: "#9467bd", 0: "#d62728"},  # 0: none served
    "tolerance": "#d62728",
    "light": (0.35, -0.45, 0.82),  # direction towards the light, part coordinates
}

_STRATEGY_LABEL = {2: "2 DoF", 4: "4 DoF", 6: "6 DoF", 0: "no strategy"}


# --------------------------------------------------------------------------- infrastructure


def parse_size(text: str) -> tuple[int, int]:
    """``"1600x1200"`` -> ``(1600, 1200)`` pixels (each 64..8000)."""
    try:
        w, h = (int(x) for x in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"expected WIDTHxHEIGHT in pixels, got {text!r}", where="size") from None
    _check_size((w, h))
    return w, h


def _check_size(size_px: Sequence[int]) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size_px)
    except (TypeError, ValueError):
        raise InputError(
            f"expected (width, height) pixels, got {size_px!r}", where="size"
        ) from None
    if not (64 <= w <= 8000 and 64 <= h <= 8000):
        raise InputError(f"each side must be 64..8000 pixels, got {w}x{h}", where="size")
    return w, h


def _figure(size_px: Sequence[int]):
    """A private Agg figure of exactly ``size_px`` pixels."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = _check_size(size_px)
    dpi = STYLE["dpi"]
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, facecolor=STYLE["background"])
    FigureCanvasAgg(fig)
    return fig


def _write_png(fig, path: str | os.PathLike) -> tuple[int, int]:
    """Render to PNG bytes (no timestamp, no crop) and write them atomically."""
    buf = io.BytesIO()
    with _rc():
        fig.savefig(
            buf,
            format="png",
            dpi=STYLE["dpi"],
            facecolor=STYLE["background"],
            metadata={"Software": "hrsa-cam"},
        )
    atomic_write_bytes(path, buf.getvalue())
    w, h = fig.canvas.get_width_height()
    return int(w), int(h)


def _rc():
    import matplotlib

    return matplotlib.rc_context({"font.size": STYLE["font_size"], "svg.hashsalt": "hrsa"})


def _equal_3d(ax, points: np.ndarray) -> None:
    """One scale on the three axes around ``points`` ``(K, 3)``, mm, the box shaped to fit."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) == 0:
        pts = np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2 * 1.05, max(float((hi - lo).max()) * 0.1, 1.0))
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
    ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
    ax.set_box_aspect(tuple(half / half.max()))
    ax.set_xlabel("x, mm")
    ax.set_ylabel("y, mm")
    ax.set_zlabel("z, mm")


def _as_points(a: Any, name: str, last: int = 3) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != last:
        raise ShapeError(f"expected shape (N, {last}), got {arr.shape}", where=name)
    return arr


# --------------------------------------------------------------------------- workspace


def plot_workspace(
    tips: np.ndarray,
    section_ends: np.ndarray,
    extents: dict[str, Any],
    path: str | os.PathLike,
    size_px: Sequence[int] = (1200, 900),
    title: str = "Stage-4 workspace",
) -> tuple[int, int]:
    """The reachable cloud of the tip and the section end points (Fig. 5a/5b) and a slice.

    Args:
        tips: ``(N, 3)`` tip positions, stage-4 base frame, mm.
        section_ends: ``(M, 3, 3)`` the tips of sections 1, 2, 3 of ``M`` configurations, mm;
            drawn red, blue, green.
        extents: figures to print and mark, mm (``max_height_mm``, ``min_height_mm``,
            ``max_radius_mm``; other numeric entries are listed, non-numeric ones ignored).
        path: the PNG to write. size_px: ``(width, height)``. title: the figure title.

    Returns:
        The written image size, pixels.
    """
    tips = _as_points(tips, "tips")
    ends = np.asarray(section_ends, dtype=float)
    if ends.ndim != 3 or ends.shape[1:] != (3, 3):
        raise ShapeError(f"expected shape (M, 3, 3), got {ends.shape}", where="section_ends")
    fig = _figure(size_px)
    with _rc():
        gs = fig.add_gridspec(
            2,
            2,
            width_ratios=(1.3, 1.0),
            height_ratios=(1.6, 1.0),
            hspace=0.25,
            wspace=0.12,
            left=0.02,
            right=0.97,
            top=0.9,
            bottom=0.07,
        )
        ax = fig.add_subplot(gs[:, 0], projection="3d")
        # The whole cloud of tips, then the section ends of a subset over it (the tip is the end
        # of section 3, so the cloud takes its colour).
        ax.scatter(*tips.T, s=0.6, color=STYLE["sections"][2], alpha=0.25, depthshade=False)
        for k in range(3):
            ax.scatter(
                *ends[:, k].T,
                s=4.0,
                color=STYLE["sections"][k],
                depthshade=False,
                label="tip (end of section 3)" if k == 2 else f"end of section {k + 1}",
            )
        _equal_3d(ax, np.concatenate([tips, ends.reshape(-1, 3), np.zeros((1, 3))]))
        ax.zaxis.labelpad = 12
        ax.view_init(elev=18, azim=-60)
        ax.legend(loc="upper left", fontsize="small", markerscale=3)
        ax.set_title("(a) reachable tip positions and section ends")

        # (b) the slice |y| < a few mm through the base axis: the profile of the workspace.
        sl = fig.add_subplot(gs[0, 1])
        slab = max(2.0, 0.02 * float(np.ptp(tips[:, 0]) or 1.0))
        on = np.abs(tips[:, 1]) < slab
        sl.scatter(
            tips[on, 0], tips[on, 2], s=2.0, color="#555555", label=f"tips, |y| < {slab:.0f} mm"
        )
        for k in range(3):
            e = ends[:, k]
            m = np.abs(e[:, 1]) < slab
            sl.scatter(e[m, 0], e[m, 2], s=4.0, color=STYLE["sections"][k])
        for key, style in (("max_height_mm", "-"), ("min_height_mm", "--")):
            if isinstance(extents.get(key), (int, float)):
                v = float(extents[key])
                sl.axhline(
                    v,
                    color=STYLE["tolerance"],
                    ls=style,
                    lw=1,
                    label=key.removesuffix("_mm").replace("_", " "),
                )
        r = extents.get("max_radius_mm")
        if isinstance(r, (int, float)):
            for sgn in (-1, 1):
                sl.axvline(
                    sgn * float(r),
                    color=STYLE["tolerance"],
                    ls=":",
                    lw=1,
                    label="max radius" if sgn > 0 else None,
                )
        sl.set_aspect("equal", adjustable="datalim")
        sl.set_xlabel("x, mm")
        sl.set_ylabel("z, mm")
        sl.grid(True, color=STYLE["grid"])
        sl.legend(loc="lower left", fontsize="small", markerscale=3)
        sl.set_title("(b) slice through the base axis")

        tx = fig.add_subplot(gs[1, 1])
        tx.axis("off")
        lines = [
            f"{k.removesuffix('_mm').replace('_', ' ')}: {float(v):.3f} mm"
            for k, v in sorted(extents.items())
            if isinstance(v, (int, float)) and not isinstance(v, bool)
        ]
        lines.append(f"{len(tips)} sampled configurations")
        tx.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace")
        fig.suptitle(title)
    return _write_png(fig, path)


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
        q: ``(K, 6)`` joints, rad.
        marked: ``(K,)`` bool: points drawn with a marker (cutting and inspection points;
            approach, retract and link points are only part of the path line).
        position_tol_mm: the position tolerance, mm, marked on the colour bar.
        ok: ``(K,)`` bool: the point passed its judge (the planner's tolerance, limit and
            clearance tests; for a program, no violation of the independent check on its line).
    """

    title: str
    robot: Robot
    part: Any
    keep_outs: tuple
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

    def __post_init__(self) -> None:
        if self.ok is None:
            object.__setattr__(self, "ok", np.ones(len(self.positions), dtype=bool))

    def __len__(self) -> int:
        return len(self.positions)

    @classmethod
    def from_plan(cls, plan: Any) -> PreviewData:
        """From a :class:`~hrsa_cam.planner.Plan` (errors and clearance as the planner judged)."""
        from .toolpath import PointKind

        job = plan.job
        ops = list(plan.operations)
        if not ops or sum(len(op.q) for op in ops) == 0:
            raise InputError("the plan has no points to show", where=str(job.name))

        def cat(f):
            return np.concatenate([np.asarray(f(op)) for op in ops])

        kinds = cat(lambda op: op.toolpath.kinds)
        tol = getattr(job, "tolerances", None)
        return cls(
            title=str(job.name),
            robot=job.robot,
            part=job.part,
            keep_outs=_other_keep_outs(job.confinement.keep_outs, job.part),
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
            position_tol_mm=float(getattr(tol, "position_mm", float("nan"))),
            ok=cat(lambda op: op.ok).astype(bool),
        )

    @classmethod
    def from_program(cls, program: Any, report: Any = None, job: Any = None) -> PreviewData:
        """From a parsed program (``program.read_program``), one point per motion block.

        Args:
            program: the :class:`~hrsa_cam.program.Program`.
            report: its :class:`~hrsa_cam.verify.VerifyReport` (errors from an independent FK);
                computed here if None.
            job: optional job: adds the part, the keep-outs and the body clearance.
        """
        from .verify import verify_program

        b = program.blocks
        if len(b) == 0:
            raise InputError("the program has no blocks", where=str(program.file))
        if report is None:
            report = verify_program(program, None)
        strategies = []
        for o in program.operations:
            s = str(o.get("strategy", "none")).removesuffix("dof")
            strategies.append(int(s) if s.isdigit() else 0)
        op = np.asarray(b.op, dtype=int)
        known = (op >= 0) & (op < len(strategies))
        strategy = np.where(known, np.asarray([*strategies, 0])[np.where(known, op, -1)], 0)
        part, keep, clearance = None, (), np.full(len(b), np.nan)
        if job is not None:
            part = job.part
            keep = _other_keep_outs(job.confinement.keep_outs, job.part)
            clearance = program_clearance(program, job)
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
            q=np.asarray(b.q, dtype=float),
            marked=np.isin(b.kind, ["C", "S", "D"]),
            position_tol_mm=float(program.tolerances.get("position_mm", float("nan"))),
            ok=~np.isin(b.line, [v.line for v in report.violations]),
        )


def _other_keep_outs(keep_outs: Sequence[Any], part: Any) -> tuple:
    """The keep-outs without the part itself (drawn shaded, not as a keep-out)."""
    return tuple(k for k in keep_outs if not (isinstance(k, MeshKeepOut) and k.mesh is part))


def program_clearance(program: Any, job: Any) -> np.ndarray:
    """Body clearance at each block of a program against a job's keep-outs, mm ``(M,)``.

    The tip exemption follows ``verify``: cutting blocks (``C``, ``I``) of touching operations,
    and the interpolated move blocks (``M``) of a move that starts or ends at one (an approach
    ends on the surface, so its last millimetres are inside the margin by design).
    """
    b = program.blocks
    m = len(b)
    touch_op = np.array([bool(o.get("touching", True)) for o in program.operations] or [False])
    op = np.clip(np.asarray(b.op, dtype=int), 0, len(touch_op) - 1)
    cut = np.isin(b.kind, ["C", "I"]) & touch_op[op]
    move = np.asarray(b.kind) == "M"
    idx = np.arange(m)
    prev_end = np.maximum.accumulate(np.where(~move, idx, 0))
    next_end = np.minimum.accumulate(np.where(~move, idx, m - 1)[::-1])[::-1]
    touching = cut | (move & (cut[prev_end] | cut[next_end]))
    return job.confinement.body_clearance(program.robot, b.q, touching=touching).clearance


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


def _keep_out_mesh(k: Any):
    """A triangle mesh that draws a keep-out (a bore as a short-walled tube)."""
    import trimesh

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


def _tube(points: np.ndarray, radius: float, m: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A tube of ``radius`` around a polyline ``(n, 3)``: vertices ``(n * m, 3)``, triangles."""
    n = len(points)
    t = np.gradient(points, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    # One reference direction for the whole section keeps the rings from twisting.
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(t, ref)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    v = np.cross(t, u)
    a = np.linspace(0.0, 2 * np.pi, m, endpoint=False)
    ring = np.cos(a)[None, :, None] * u[:, None] + np.sin(a)[None, :, None] * v[:, None]
    verts = (points[:, None, :] + radius * ring).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(m), indexing="ij")
    a0, a1 = i * m + j, i * m + (j + 1) % m
    b0, b1 = a0 + m, a1 + m
    faces = np.concatenate([np.stack([a0, a1, b1], -1), np.stack([a0, b1, b0], -1)]).reshape(-1, 3)
    return verts, faces


def _arm(data: PreviewData, idx: Sequence[int], n: int = 41) -> np.ndarray:
    """Backbone points of the chosen configurations in part coordinates, ``(len, 3, n, 3)``."""
    q = data.q[list(idx)]
    bb = kin.backbone(q, data.robot.lengths, n)
    R, t = data.robot.base[:3, :3], data.robot.base[:3, 3]
    return bb.points @ R.T + t


def _shade(normals: np.ndarray, colour: str, view: tuple[float, float]) -> np.ndarray:
    """Two-sided Lambert shading of a base colour under a headlight at the camera ``(elev,
    azim)`` deg, so whatever side the camera sees is lit: ``(F, 3)`` normals -> ``(F, 4)``."""
    from matplotlib.colors import to_rgba

    e, a = np.radians(view)
    light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    lam = np.abs(normals @ light)
    base = np.asarray(to_rgba(colour))
    rgba = np.tile(base, (len(normals), 1))
    rgba[:, :3] *= (0.4 + 0.6 * lam)[:, None]
    return rgba


def _view(data: PreviewData) -> tuple[float, float]:
    """Camera ``(elev, azim)`` in degrees: from the side the tool works from (against the mean
    tool axis) when the axes agree on one; else across the line from the arm's base to the part,
    so that both are seen side by side."""
    ax_ = data.axes[np.all(np.isfinite(data.axes), axis=1)]
    c = -ax_.mean(axis=0) if len(ax_) else np.zeros(3)
    n = float(np.linalg.norm(c))
    target = (
        np.asarray(data.part.bounds, float).mean(axis=0)
        if data.part is not None
        else np.nanmean(data.positions, axis=0)
    )
    d = target - data.robot.base[:3, 3]
    side = (
        float(np.degrees(np.arctan2(d[1], d[0]))) - 60.0 if np.hypot(d[0], d[1]) > 1e-6 else -60.0
    )
    if n < 0.3:
        return 22.0, side
    elev = float(np.clip(np.degrees(np.arcsin(c[2] / n)), -35.0, 35.0))
    azim = float(np.degrees(np.arctan2(c[1], c[0]))) if np.hypot(c[0], c[1]) > 0.2 * n else side
    return elev, azim


# --------------------------------------------------------------------------- PNG preview


def render_preview(
    data: PreviewData,
    path: str | os.PathLike,
    size_px: Sequence[int] = (1600, 1200),
    color: str = "error",
    at: Sequence[int] | None = None,
) -> tuple[int, int]:
    """A shaded still of the part, the keep-outs, the tool path and the arm at chosen points.

    Args:
        data: what to show (:meth:`PreviewData.from_plan` / :meth:`PreviewData.from_program`).
        path: the PNG to write. size_px: ``(width, height)``.
        color: ``"error"`` (position error, colour bar in mm) or ``"strategy"`` (DoF, legend).
        at: path-point indices at which to draw the arm; None: first, worst and last.

    Returns:
        The written image size, pixels.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if color not in ("error", "strategy"):
        raise InputError(f"expected 'error' or 'strategy', got {color!r}", where="color")
    idx = parse_at("first,worst,last", data) if at is None else [int(i) for i in at]
    for i in idx:
        if not 0 <= i < len(data):
            raise InputError(f"point {i} is not in 0..{len(data) - 1}", where="at")
    fig = _figure(size_px)
    with _rc():
        ax = fig.add_axes((0.0, 0.06, 0.86, 0.82), projection="3d")
        # Fixed drawing order instead of mplot3d's per-collection depth sort, which hides a
        # path on the surface behind the part: part, keep-outs, arm, then the path on top.
        ax.computed_zorder = False
        view = _view(data)
        extent = [data.positions, data.robot.base[None, :3, 3]]
        if data.part is not None:
            tri = data.part.triangles
            pc = Poly3DCollection(
                tri,
                facecolors=_shade(data.part.face_normals, STYLE["part"], view),
                linewidths=0,
                zorder=1,
            )
            ax.add_collection3d(pc)
            extent.append(np.asarray(data.part.bounds, float))
        for k in _other_keep_outs(data.keep_outs, data.part):
            m = _keep_out_mesh(k)
            ax.add_collection3d(
                Poly3DCollection(
                    m.triangles,
                    facecolors=STYLE["keep_out"],
                    alpha=STYLE["keep_out_alpha"],
                    linewidths=0,
                    zorder=2,
                )
            )
        # The path line, operation by operation, then markers on the working points.
        for o in np.unique(data.operation):
            sel = data.operation == o
            ax.plot(*data.positions[sel].T, color=STYLE["path_line"], lw=0.7, zorder=4)
        mk = data.marked if data.marked.any() else np.ones(len(data), bool)
        handles: list[Any] = []
        if color == "error":
            err_ = data.position_error[mk]
            vmax = float(np.nanmax(err_)) if np.isfinite(err_).any() else 1.0
            if math.isfinite(data.position_tol_mm):
                vmax = max(vmax, data.position_tol_mm)
            sc = ax.scatter(
                *data.positions[mk].T,
                c=err_,
                cmap=STYLE["error_cmap"],
                vmin=0.0,
                vmax=vmax if vmax > 0 else 1.0,
                s=14,
                depthshade=False,
                zorder=6,
            )
            cb = fig.colorbar(sc, ax=ax, shrink=0.55, pad=0.02, fraction=0.04)
            cb.set_label("position error, mm (independent FK)")
            if math.isfinite(data.position_tol_mm) and data.position_tol_mm <= vmax:
                cb.ax.axhline(data.position_tol_mm, color=STYLE["tolerance"], lw=2)
                cb.set_label("position error, mm (independent FK); red: tolerance")
        else:
            for dof in sorted(np.unique(data.strategy[mk])):
                sel = mk & (data.strategy == dof)
                col = STYLE["strategy"].get(int(dof), STYLE["strategy"][0])
                ax.scatter(*data.positions[sel].T, color=col, s=14, depthshade=False, zorder=6)
                handles.append(
                    Line2D(
                        [],
                        [],
                        marker="o",
                        ls="",
                        color=col,
                        label=_STRATEGY_LABEL.get(int(dof), f"{dof} DoF"),
                    )
                )
        arms = _arm(data, idx)
        names = {0: "first", len(data) - 1: "last"}
        worst = parse_at("worst", data)[0]
        names.setdefault(worst, "worst")
        notes: list[str] = []
        for j, i in enumerate(idx):
            for s in range(3):
                pts = arms[j, s]
                v, f = _tube(pts, float(data.robot.body_radius[s]))
                ax.add_collection3d(
                    Poly3DCollection(
                        v[f],
                        facecolors=STYLE["sections"][s],
                        alpha=STYLE["arm_alpha"],
                        linewidths=0,
                        zorder=3,
                    )
                )
                ax.plot(*pts.T, color="#222222", lw=0.8, zorder=3)
            label = names.get(i, f"#{i}")
            ax.text(*arms[j, 1, -1 - 6 * j], f" {label}", fontsize="small", zorder=10)
            c = data.clearance[i]
            note = (
                f"{label}: point {i} ({data.operation_names[data.operation[i]]} "
                f"{data.point[i]}), error {data.position_error[i]:.3g} mm, "
                f"{np.degrees(data.axis_error[i]):.3g} deg"
            )
            if np.isfinite(c):
                note += f", clearance {c:.2f} mm"
            notes.append(note)
            extent.append(arms[j].reshape(-1, 3))
        _equal_3d(ax, np.concatenate(extent))
        ax.view_init(*view)
        handles += [
            Patch(color=STYLE["sections"][s], label=f"section {s + 1} body") for s in range(3)
        ]
        if data.part is not None:
            handles.append(Patch(color=STYLE["part"], label="part"))
        if data.keep_outs:
            handles.append(Patch(color=STYLE["keep_out"], alpha=0.4, label="keep-out"))
        handles.append(Line2D([], [], color=STYLE["path_line"], label="tool path"))
        ax.legend(handles=handles, loc="upper left", fontsize="small")
        fig.text(0.01, 0.01, "\n".join(notes), fontsize="small", family="monospace", va="bottom")
        what = "position error" if color == "error" else "strategy"
        n_bad = int(np.count_nonzero(~data.ok))
        sub = f"{len(data)} points, coloured by {what}; arm at {', '.join(map(str, idx))}"
        sub += f"; {n_bad} failing" if n_bad else "; all pass"
        fig.suptitle(f"{data.title}\n{sub}", fontsize=STYLE["font_size"] + 2)
    return _write_png(fig, path)


# --------------------------------------------------------------------------- HTML preview


def render_preview_html(
    data: PreviewData,
    path: str | os.PathLike,
    color: str = "error",
    at: Sequence[int] | None = None,
) -> None:
    """A self-contained interactive 3-D view (rotate, zoom, hover a point for its errors).

    plotly's JavaScript is embedded in the file (no CDN, works offline) and the element id is
    fixed, so the same input gives the same bytes. Needs the ``html`` extra (plotly).
    """
    try:
        import plotly.graph_objects as go
    except ImportError:
        raise InputError(
            "the HTML view needs plotly: pip install hrsa-cam[html]", where="--html"
        ) from None
    if color not in ("error", "strategy"):
        raise InputError(f"expected 'error' or 'strategy', got {color!r}", where="color")
    idx = parse_at("first,worst,last", data) if at is None else [int(i) for i in at]
    traces: list[Any] = []

    def mesh3d(m, colour: str, opacity: float, name: str) -> Any:
        v, f = np.asarray(m.vertices, float), np.asarray(m.faces)
        return go.Mesh3d(
            x=v[:, 0],
            y=v[:, 1],
            z=v[:, 2],
            i=f[:, 0],
            j=f[:, 1],
            k=f[:, 2],
            color=colour,
            opacity=opacity,
            name=name,
            showlegend=True,
            hoverinfo="name",
            flatshading=True,
            lighting={"ambient": 0.45, "diffuse": 0.7, "specular": 0.1},
        )

    if data.part is not None:
        traces.append(mesh3d(data.part, STYLE["part"], 1.0, "part"))
    for n, k in enumerate(_other_keep_outs(data.keep_outs, data.part)):
        traces.append(mesh3d(_keep_out_mesh(k), STYLE["keep_out"], 0.25, f"keep-out {n}"))
    hover = [
        f"{data.operation_names[o]} point {p}<br>position error {e:.6f} mm<br>"
        f"axis error {np.degrees(a):.4f} deg<br>"
        + (f"clearance {c:.3f} mm<br>" if np.isfinite(c) else "")
        + _STRATEGY_LABEL.get(int(s), f"{s} DoF")
        for o, p, e, a, c, s in zip(
            data.operation,
            data.point,
            data.position_error,
            data.axis_error,
            data.clearance,
            data.strategy,
            strict=True,
        )
    ]
    hover = np.asarray(hover, dtype=object)
    x, y, z = data.positions.T
    traces.append(
        go.Scatter3d(
            x=x,
            y=y,
            z=z,
            mode="lines",
            line={"color": STYLE["path_line"], "width": 2},
            name="tool path",
            hoverinfo="skip",
        )
    )
    mk = data.marked if data.marked.any() else np.ones(len(data), bool)
    if color == "error":
        traces.append(
            go.Scatter3d(
                x=x[mk],
                y=y[mk],
                z=z[mk],
                mode="markers",
                name="points",
                marker={
                    "size": 3,
                    "color": data.position_error[mk],
                    "colorscale": "Viridis",
                    "cmin": 0.0,
                    "colorbar": {"title": {"text": "position error, mm"}},
                },
                hovertext=hover[mk],
                hoverinfo="text",
            )
        )
    else:
        for dof in sorted(np.unique(data.strategy[mk])):
            sel = mk & (data.strategy == dof)
            traces.append(
                go.Scatter3d(
                    x=x[sel],
                    y=y[sel],
                    z=z[sel],
                    mode="markers",
                    name=_STRATEGY_LABEL.get(int(dof), f"{dof} DoF"),
                    marker={"size": 3, "color": STYLE["strategy"].get(int(dof), "#d62728")},
                    hovertext=hover[sel],
                    hoverinfo="text",
                )
            )
    arms = _arm(data, idx)
    for j, i in enumerate(idx):
        for s in range(3):
            v, f = _tube(arms[j, s], float(data.robot.body_radius[s]), m=12)
            traces.append(
                go.Mesh3d(
                    x=v[:, 0],
                    y=v[:, 1],
                    z=v[:, 2],
                    i=f[:, 0],
                    j=f[:, 1],
                    k=f[:, 2],
                    color=STYLE["sections"][s],
                    opacity=0.6,
                    name=f"arm at {i}: section {s + 1}",
                    hoverinfo="name",
                    showlegend=(s == 0),
                )
            )
    fig = go.Figure(traces)
    fig.update_layout(
        title={"text": f"{data.title}: {len(data)} points"},
        scene={
            "aspectmode": "data",
            "xaxis": {"title": {"text": "x, mm"}},
            "yaxis": {"title": {"text": "y, mm"}},
            "zaxis": {"title": {"text": "z, mm"}},
        },
        legend={"itemsizing": "constant"},
        margin={"l": 0, "r": 0, "t": 40, "b": 0},
        template="plotly_white",
    )
    html = fig.to_html(
        include_plotlyjs=True,
        full_html=True,
        div_id="hrsa-preview",
        config={"displaylogo": False, "responsive": True},
    )
    atomic_write_text(path, html)


# --------------------------------------------------------------------------- program plots


def program_series(program: Any, report: Any = None, job: Any = None) -> dict[str, np.ndarray]:
    """Per-block series of a program for :func:`plot_program_errors`.

    Returns a dict of ``(M,)`` arrays ``time_s``, ``position_error`` (mm), ``axis_error`` (rad),
    ``clearance`` (mm, NaN without a job), ``tip_speed`` (mm/s, of the chord into each block),
    ``feed`` (mm/s, the operation's feed on cutting blocks, NaN elsewhere), and
    ``velocity_use`` ``(M, 6)``: ``|dw/dt| / vel_limit`` per bending-vector component.
    """
    from .verify import verify_program

    b = program.blocks
    if report is None:
        report = verify_program(program, None)
    robot = program.robot
    tip = robot.tool_pose(b.q)[:, :3, 3]
    dur = np.asarray(b.duration, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.linalg.norm(np.diff(tip, axis=0), axis=1)
        speed = np.concatenate([[np.nan], np.where(dur[1:] > 0, step / dur[1:], np.nan)])
        dw = np.abs(np.diff(kin.to_bending_vector(b.q), axis=0))
        use = np.where(dur[1:, None] > 0, dw / dur[1:, None] / robot.vel_limit, np.nan)
    feeds = np.array([float(o.get("feed_mm_s", np.nan)) for o in program.operations] or [np.nan])
    op = np.clip(np.asarray(b.op, dtype=int), 0, len(feeds) - 1)
    feed = np.where(np.isin(b.kind, ["C", "I"]), feeds[op], np.nan)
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


def plot_program_errors(
    time_s: np.ndarray,
    position_error: np.ndarray,
    axis_error: np.ndarray,
    clearance: np.ndarray | None,
    tip_speed: np.ndarray,
    feed: np.ndarray,
    velocity_use: np.ndarray,
    path: str | os.PathLike,
    size_px: Sequence[int] = (1400, 1100),
    title: str = "program",
    tolerances: dict[str, float] | None = None,
) -> tuple[int, int]:
    """Position error, axis error, clearance, tip speed against feed and joint velocity use
    along a program, one panel each, against time.

    Args:
        time_s: ``(M,)`` s. position_error: ``(M,)`` mm. axis_error: ``(M,)`` rad (drawn in
            deg). clearance: ``(M,)`` mm or None (NaN: not checked). tip_speed, feed: ``(M,)``
            mm/s (feed NaN off the cutting blocks). velocity_use: ``(M, 6)`` (or ``(M,)``)
            fraction of each bending-vector component's velocity limit.
        tolerances: optional ``position_mm``, ``axis_rad``, drawn as red lines.

    Returns:
        The written image size, pixels.
    """
    t = np.asarray(time_s, dtype=float)
    m = len(t)
    series = {"position_error": position_error, "axis_error": axis_error, "tip_speed": tip_speed}
    series["feed"] = feed
    arrs = {k: np.asarray(v, dtype=float) for k, v in series.items()}
    for k, v in arrs.items():
        if v.shape != (m,):
            raise ShapeError(f"expected shape ({m},), got {v.shape}", where=k)
    clear = np.full(m, np.nan) if clearance is None else np.asarray(clearance, dtype=float)
    if clear.shape != (m,):
        raise ShapeError(f"expected shape ({m},), got {clear.shape}", where="clearance")
    use = np.asarray(velocity_use, dtype=float)
    use = use[:, None] if use.ndim == 1 else use
    if use.shape[0] != m:
        raise ShapeError(f"expected {m} rows, got {use.shape}", where="velocity_use")
    tol = tolerances or {}
    fig = _figure(size_px)
    with _rc():
        axs = fig.subplots(5, 1, sharex=True, gridspec_kw={"hspace": 0.12})
        fig.subplots_adjust(left=0.08, right=0.97, top=0.93, bottom=0.06)
        red = STYLE["tolerance"]

        def panel(ax, y, label, colour="#1f77b4"):
            ax.plot(t, y, color=colour, lw=1.0)
            ax.set_ylabel(label)
            ax.grid(True, color=STYLE["grid"])

        panel(axs[0], arrs["position_error"], "position error, mm")
        if "position_mm" in tol:
            axs[0].axhline(tol["position_mm"], color=red, lw=1, ls="--", label="tolerance")
            axs[0].legend(loc="upper right", fontsize="small")
        panel(axs[1], np.degrees(arrs["axis_error"]), "axis error, deg")
        if "axis_rad" in tol:
            axs[1].axhline(np.degrees(tol["axis_rad"]), color=red, lw=1, ls="--")
        if np.isfinite(clear).any():
            panel(axs[2], np.where(np.isfinite(clear), clear, np.nan), "clearance, mm")
            axs[2].axhline(0.0, color=red, lw=1, ls="--")
        else:
            axs[2].set_ylabel("clearance, mm")
            axs[2].text(
                0.5,
                0.5,
                "not checked (no job given)",
                ha="center",
                va="center",
                transform=axs[2].transAxes,
                color="#777777",
            )
        axs[3].plot(t, arrs["tip_speed"], color="#1f77b4", lw=1.0, label="tip speed")
        axs[3].plot(t, arrs["feed"], color="#ff7f0e", lw=1.5, ls="--", label="feed")
        axs[3].set_ylabel("speed, mm/s")
        axs[3].grid(True, color=STYLE["grid"])
        axs[3].legend(loc="upper right", fontsize="small")
        for c in range(use.shape[1]):
            name = ("u1", "v1", "u2", "v2", "u3", "v3")[c] if use.shape[1] == 6 else "max"
            axs[4].plot(
                t,
                use[:, c],
                lw=0.9,
                color=STYLE["sections"][c // 2 % 3],
                ls="-" if c % 2 == 0 else ":",
                label=name,
            )
        axs[4].axhline(1.0, color=red, lw=1, ls="--")
        axs[4].set_ylabel("velocity use")
        axs[4].set_xlabel("time, s")
        axs[4].grid(True, color=STYLE["grid"])
        axs[4].legend(loc="upper right", fontsize="small", ncol=6)
        fig.suptitle(f"{title}: errors and speeds along the program ({m} blocks)")
    return _write_png(fig, path)
