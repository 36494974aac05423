"""Pictures: the workspace, previews of the arm, the part and the tool path, and error plots.

Rendering only: what a preview shows comes from ``hrsa_cam.preview`` (its data and its list of
draw steps); :func:`render_preview` (PNG) and :func:`render_preview_html` (plotly) draw that one
list, each primitive by a small function of its own.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .exceptions import InputError, ShapeError
from .io import atomic_write_bytes, atomic_write_text
from .preview import (
    ArmPose,
    ErrorMarkers,
    GougeMarkers,
    PathLine,
    PreviewData,
    Step,
    StrategyMarkers,
    Surface,
    camera_view,
    draw_steps,
    strategy_label,
    tube,
)

__all__ = [
    "GOUGE_LABEL",
    "STYLE",
    "gouge_colours",
    "parse_size",
    "plot_program_errors",
    "plot_reach",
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
    # diverging about 0: red into the part, yellow touching, blue clear; grey: not judged
    "gouge_cmap": "RdYlBu",
    "gouge_unjudged": "#a6a6a6",
    "gouge_tolerance": "#000000",
    "light": (0.35, -0.45, 0.82),  # direction towards the light, part coordinates
}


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


def _as_points(a: np.typing.ArrayLike, name: str, last: int = 3) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != last:
        raise ShapeError(f"expected shape (N, {last}), got {arr.shape}", where=name)
    return arr


# --------------------------------------------------------------------------- workspace


def _workspace_cloud(ax: Any, tips: np.ndarray, ends: np.ndarray) -> None:
    """(a) The whole cloud of tips ``(N, 3)``, then the section ends ``(M, 3, 3)`` over it (the
    tip is the end of section 3, so the cloud takes its colour), mm."""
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


def _workspace_slice(sl: Any, tips: np.ndarray, ends: np.ndarray, extents: dict[str, Any]) -> None:
    """(b) The slice ``|y| <`` a few mm through the base axis: the profile of the workspace,
    with the extreme heights and the largest radius marked."""
    slab = max(2.0, 0.02 * float(np.ptp(tips[:, 0]) or 1.0))
    on = np.abs(tips[:, 1]) < slab
    sl.scatter(tips[on, 0], tips[on, 2], s=2.0, color="#555555", label=f"tips, |y| < {slab:.0f} mm")
    for k in range(3):
        e = ends[:, k]
        m = np.abs(e[:, 1]) < slab
        sl.scatter(e[m, 0], e[m, 2], s=4.0, color=STYLE["sections"][k])
    for key, style in (("max_height_mm", "-"), ("min_height_mm", "--")):
        if isinstance(extents.get(key), (int, float)):
            v = float(extents[key])
            label = key.removesuffix("_mm").replace("_", " ")
            sl.axhline(v, color=STYLE["tolerance"], ls=style, lw=1, label=label)
    r = extents.get("max_radius_mm")
    if isinstance(r, (int, float)):
        for sgn in (-1, 1):
            which = "max radius" if sgn > 0 else None
            sl.axvline(sgn * float(r), color=STYLE["tolerance"], ls=":", lw=1, label=which)
    sl.set_aspect("equal", adjustable="datalim")
    sl.set_xlabel("x, mm")
    sl.set_ylabel("z, mm")
    sl.grid(True, color=STYLE["grid"])
    sl.legend(loc="lower left", fontsize="small", markerscale=3)
    sl.set_title("(b) slice through the base axis")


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
        _workspace_cloud(fig.add_subplot(gs[:, 0], projection="3d"), tips, ends)
        _workspace_slice(fig.add_subplot(gs[0, 1]), tips, ends, extents)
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


@dataclass(frozen=True, eq=False)
class ReachPanel:
    """One tool-axis group of ``hrsa reach``: the sampled band (``band_along``,
    ``band_lateral`` ``(M,)`` mm: along the axis from the base, and from the base's line along
    it) and the job's points in the same coordinates (``along``, ``lateral`` ``(K,)`` mm) with
    ``reachable`` ``(K,)`` bool; ``label`` names the axis."""

    label: str
    band_along: np.ndarray
    band_lateral: np.ndarray
    along: np.ndarray
    lateral: np.ndarray
    reachable: np.ndarray


def plot_reach(
    panels: Sequence[ReachPanel],
    path: str | os.PathLike,
    size_px: Sequence[int] = (1400, 700),
    title: str = "Where the tip can be",
) -> tuple[int, int]:
    """One panel per tool-axis group: the band of reachable tips (grey) and the job's points
    (green: reachable, red: not), distance along the axis from the base against the distance
    from the base's line along the axis. Returns the written image size, pixels."""
    if not panels:
        raise InputError("nothing to plot: no tool-axis groups", where="reach")
    fig = _figure(size_px)
    with _rc():
        axs = fig.subplots(1, len(panels), squeeze=False)[0]
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.12, top=0.86, wspace=0.25)
        for k, (ax, p) in enumerate(zip(axs, panels, strict=True)):
            ax.scatter(p.band_lateral, p.band_along, s=1.0, color="#b0b0b0", label="reachable tips")
            for ok, colour, name in ((True, "#2ca02c", "reachable"), (False, "#d62728", "not")):
                m = p.reachable == ok
                if np.any(m):
                    ax.scatter(
                        p.lateral[m], p.along[m], s=12.0, color=colour, label=f"job points, {name}"
                    )
            ax.set_xlabel("sideways from the base's line, mm", fontsize="small")
            if k == 0:
                ax.set_ylabel("along the tool axis from the base, mm")
            ax.set_title(p.label, fontsize="small")
            ax.grid(True, color=STYLE["grid"])
            ax.set_aspect("equal", adjustable="box")
            if k == 0:
                ax.legend(loc="lower left", fontsize="small", markerscale=2)
        fig.suptitle(
            f"{title}\ngrey: tips the arm reaches with its tool axis held along the panel's "
            "axis; the job's points in the same coordinates"
        )
    return _write_png(fig, path)


# --------------------------------------------------------------------------- PNG preview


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


def _strategy_colour(dof: int) -> str:
    return STYLE["strategy"].get(int(dof), STYLE["strategy"][0])


@dataclass
class _Canvas:
    """A 3-D matplotlib axes being drawn on, with what the legend, the bounds and the notes
    collect from the steps."""

    fig: Any
    ax: Any
    view: tuple[float, float]
    handles: list[Any] = field(default_factory=list)
    extent: list[np.ndarray] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    arms: int = 0


def _png_surface(cv: _Canvas, s: Surface) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if s.role == "part":
        colours = _shade(s.mesh.face_normals, STYLE["part"], cv.view)
        pc = Poly3DCollection(s.mesh.triangles, facecolors=colours, linewidths=0, zorder=1)
        cv.extent.append(np.asarray(s.mesh.bounds, float))
    else:
        pc = Poly3DCollection(
            s.mesh.triangles,
            facecolors=STYLE["keep_out"],
            alpha=STYLE["keep_out_alpha"],
            linewidths=0,
            zorder=2,
        )
    cv.ax.add_collection3d(pc)


def _png_path(cv: _Canvas, s: PathLine) -> None:
    """The path line, operation by operation."""
    for o in np.unique(s.operation):
        sel = s.operation == o
        cv.ax.plot(*s.points[sel].T, color=STYLE["path_line"], lw=0.7, zorder=4)


def _png_error_markers(cv: _Canvas, s: ErrorMarkers) -> None:
    """Markers on the error colour scale, with its colour bar (and the tolerance on it)."""
    sc = cv.ax.scatter(
        *s.points.T,
        c=s.error,
        cmap=STYLE["error_cmap"],
        vmin=0.0,
        vmax=s.vmax if s.vmax > 0 else 1.0,
        s=14,
        depthshade=False,
        zorder=6,
    )
    cb = cv.fig.colorbar(sc, ax=cv.ax, shrink=0.55, pad=0.02, fraction=0.04)
    cb.set_label("position error, mm (independent FK)")
    if math.isfinite(s.tol_mm) and s.tol_mm <= s.vmax:
        cb.ax.axhline(s.tol_mm, color=STYLE["tolerance"], lw=2)
        cb.set_label("position error, mm (independent FK); red: tolerance")


#: The gouge colour bar's label.
GOUGE_LABEL = "gouge margin mm (< 0: into the part)"


def gouge_colours(s: GougeMarkers) -> np.ndarray:
    """RGBA ``(k, 4)`` of the markers of ``s``: the margin on :data:`STYLE` ``gouge_cmap``
    over ``-vlim..vlim`` mm (0 in the middle), ``gouge_unjudged`` grey where NaN."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize, to_rgba

    norm = Normalize(-s.vlim, s.vlim, clip=True)
    out = np.asarray(colormaps[STYLE["gouge_cmap"]](norm(np.nan_to_num(s.margin))), float)
    out[~s.judged] = to_rgba(STYLE["gouge_unjudged"])
    return out


def _png_gouge_markers(cv: _Canvas, s: GougeMarkers) -> None:
    """Markers on the diverging gouge scale, with its colour bar (the tolerance on it) and the
    unjudged ones grey in the legend."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D

    cv.ax.scatter(
        *s.points.T,
        c=gouge_colours(s),
        s=14,
        edgecolors="#404040",
        linewidths=0.3,
        depthshade=False,
        zorder=6,
    )
    if s.judged.any():
        sm = ScalarMappable(Normalize(-s.vlim, s.vlim), STYLE["gouge_cmap"])
        cb = cv.fig.colorbar(sm, ax=cv.ax, shrink=0.55, pad=0.02, fraction=0.04)
        cb.set_label(GOUGE_LABEL)
        if math.isfinite(s.tol_mm) and 0 < s.tol_mm <= s.vlim:
            cb.ax.axhline(-s.tol_mm, color=STYLE["gouge_tolerance"], lw=1.5, ls="--")
            cb.set_label(f"{GOUGE_LABEL}; dashed: -tolerance")
    n = int(np.count_nonzero(~s.judged))
    if n:
        col = STYLE["gouge_unjudged"]
        label = f"gouge not judged ({s.unjudged}): {n} points"
        cv.handles.append(Line2D([], [], marker="o", ls="", color=col, label=label))


def _png_strategy_markers(cv: _Canvas, s: StrategyMarkers) -> None:
    from matplotlib.lines import Line2D

    col = _strategy_colour(s.dof)
    cv.ax.scatter(*s.points.T, color=col, s=14, depthshade=False, zorder=6)
    cv.handles.append(Line2D([], [], marker="o", ls="", color=col, label=s.label))


def _png_arm(cv: _Canvas, s: ArmPose) -> None:
    """The three section bodies as tubes around their backbones, labelled."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for k in range(3):
        pts = s.backbone[k]
        v, f = tube(pts, float(s.radius[k]))
        cv.ax.add_collection3d(
            Poly3DCollection(
                v[f],
                facecolors=STYLE["sections"][k],
                alpha=STYLE["arm_alpha"],
                linewidths=0,
                zorder=3,
            )
        )
        cv.ax.plot(*pts.T, color="#222222", lw=0.8, zorder=3)
    cv.ax.text(*s.label_at, f" {s.label}", fontsize="small", zorder=10)
    cv.notes.append(s.note)
    cv.extent.append(s.backbone.reshape(-1, 3))
    cv.arms += 1


_PNG_DRAW: dict[type, Callable[[_Canvas, Any], None]] = {
    Surface: _png_surface,
    PathLine: _png_path,
    ErrorMarkers: _png_error_markers,
    StrategyMarkers: _png_strategy_markers,
    GougeMarkers: _png_gouge_markers,
    ArmPose: _png_arm,
}


def render_preview(
    data: PreviewData,
    path: str | os.PathLike,
    size_px: Sequence[int] = (1600, 1200),
    color: str = "error",
    at: Sequence[int] | None = None,
    view: tuple[float, float] | None = None,
) -> tuple[int, int]:
    """A shaded still of the part, the keep-outs, the tool path and the arm at chosen points.

    Args:
        data: what to show (:meth:`PreviewData.from_plan` / :meth:`PreviewData.from_program`).
        path: the PNG to write. size_px: ``(width, height)``.
        color: ``"error"`` (position error, colour bar in mm), ``"strategy"`` (DoF, legend) or
            ``"gouge"`` (the tool's gouge margin, a diverging colour bar in mm about 0).
        at: path-point indices at which to draw the arm; None: first, worst and last.
        view: camera ``(elev, azim)`` deg (``preview.parse_view``); None: across the arm.

    Returns:
        The written image size, pixels.
    """
    steps = draw_steps(data, color, at)
    fig = _figure(size_px)
    with _rc():
        ax = fig.add_axes((0.0, 0.06, 0.86, 0.82), projection="3d")
        # Fixed drawing order instead of mplot3d's per-collection depth sort, which hides a
        # path on the surface behind the part: part, keep-outs, arm, then the path on top.
        ax.computed_zorder = False
        view = camera_view(data) if view is None else view
        cv = _Canvas(fig, ax, view, extent=[data.positions, data.robot.base[None, :3, 3]])
        for step in steps:
            _PNG_DRAW[type(step)](cv, step)
        _equal_3d(ax, np.concatenate(cv.extent))
        ax.view_init(*view)
        _png_legend(cv, data)
        fig.text(0.01, 0.01, "\n".join(cv.notes), fontsize="small", family="monospace", va="bottom")
        what = {"error": "position error", "gouge": "gouge margin"}.get(color, color)
        n_bad = int(np.count_nonzero(~data.passed))
        arms = [str(s.index) for s in steps if isinstance(s, ArmPose)]
        sub = f"{len(data)} points, coloured by {what}{_least_margin(steps)}"
        sub += f"; arm at {', '.join(arms)}"
        sub += f"; {n_bad} failing" if n_bad else "; all pass"
        fig.suptitle(f"{data.title}\n{sub}", fontsize=STYLE["font_size"] + 2)
    return _write_png(fig, path)


def _least_margin(steps: Sequence[Step]) -> str:
    """``" (least -0.500 mm, at point 14)"`` of the gouge markers drawn, or ``""``."""
    for s in steps:
        if isinstance(s, GougeMarkers) and s.judged.any():
            k = int(np.nanargmin(s.margin))
            return f" (least {s.margin[k]:.3f} mm, at point {int(s.index[k])})"
    return ""


def _png_legend(cv: _Canvas, data: PreviewData) -> None:
    """The strategies (if drawn), the section bodies, the part, the keep-outs, the path."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = cv.handles
    handles += [Patch(color=STYLE["sections"][s], label=f"section {s + 1} body") for s in range(3)]
    if data.part is not None:
        handles.append(Patch(color=STYLE["part"], label="part"))
    if data.keep_outs:
        handles.append(Patch(color=STYLE["keep_out"], alpha=0.4, label="keep-out"))
    handles.append(Line2D([], [], color=STYLE["path_line"], label="tool path"))
    cv.ax.legend(handles=handles, loc="upper left", fontsize="small")


# --------------------------------------------------------------------------- HTML preview


def _hover(data: PreviewData) -> np.ndarray:
    """``(K,)`` hover text per path point: operation, point, errors, clearance, gouge margin,
    strategy."""
    gouge = np.full(len(data), np.nan) if data.gouge is None else data.gouge
    hover = [
        f"{data.operation_names[o]} point {p}<br>position error {e:.6f} mm<br>"
        f"axis error {np.degrees(a):.4f} deg<br>"
        + (f"clearance {c:.3f} mm<br>" if np.isfinite(c) else "")
        + (f"gouge margin {g:.4f} mm<br>" if np.isfinite(g) else "")
        + strategy_label(s)
        for o, p, e, a, c, g, s in zip(
            data.operation,
            data.point,
            data.position_error,
            data.axis_error,
            data.clearance,
            gouge,
            data.strategy,
            strict=True,
        )
    ]
    return np.asarray(hover, dtype=object)


def _mesh3d(go: Any, v: np.ndarray, f: np.ndarray, **style: Any) -> Any:
    """A plotly Mesh3d of vertices ``(V, 3)`` and triangles ``(F, 3)``."""
    return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], **style)


def _html_traces(go: Any, step: Step, hover: np.ndarray) -> list[Any]:
    """The plotly traces of one draw step."""
    if isinstance(step, Surface):
        part = step.role == "part"
        return [
            _mesh3d(
                go,
                np.asarray(step.mesh.vertices, float),
                np.asarray(step.mesh.faces),
                color=STYLE["part"] if part else STYLE["keep_out"],
                opacity=1.0 if part else 0.25,
                name=step.name,
                showlegend=True,
                hoverinfo="name",
                flatshading=True,
                lighting={"ambient": 0.45, "diffuse": 0.7, "specular": 0.1},
            )
        ]
    if isinstance(step, PathLine):
        x, y, z = step.points.T
        line = {"color": STYLE["path_line"], "width": 2}
        return [
            go.Scatter3d(x=x, y=y, z=z, mode="lines", line=line, name="tool path", hoverinfo="skip")
        ]
    if isinstance(step, (ErrorMarkers, StrategyMarkers)):
        return [_html_markers(go, step, hover)]
    if isinstance(step, GougeMarkers):
        return _html_gouge(go, step, hover)
    return [
        _mesh3d(
            go,
            *tube(step.backbone[k], float(step.radius[k]), m=12),
            color=STYLE["sections"][k],
            opacity=0.6,
            name=f"arm at {step.index}: section {k + 1}",
            hoverinfo="name",
            showlegend=(k == 0),
        )
        for k in range(3)
    ]


def _html_markers(go: Any, step: ErrorMarkers | StrategyMarkers, hover: np.ndarray) -> Any:
    x, y, z = step.points.T
    if isinstance(step, ErrorMarkers):
        name = "points"
        marker = {
            "size": 3,
            "color": step.error,
            "colorscale": "Viridis",
            "cmin": 0.0,
            "colorbar": {"title": {"text": "position error, mm"}},
        }
    else:
        name, marker = step.label, {"size": 3, "color": _strategy_colour(step.dof)}
    return go.Scatter3d(
        x=x,
        y=y,
        z=z,
        mode="markers",
        name=name,
        marker=marker,
        hovertext=hover[step.index],
        hoverinfo="text",
    )


def _html_gouge(go: Any, step: GougeMarkers, hover: np.ndarray) -> list[Any]:
    """The judged markers on the diverging gouge scale (its colour bar), the others grey."""
    out = []
    for judged in (True, False):
        sel = step.judged == judged
        if not sel.any():
            continue
        x, y, z = step.points[sel].T
        if judged:
            name = "points"
            marker: dict[str, Any] = {
                "size": 3,
                "color": step.margin[sel],
                "colorscale": STYLE["gouge_cmap"],
                "cmin": -step.vlim,
                "cmax": step.vlim,
                "colorbar": {"title": {"text": GOUGE_LABEL}},
            }
        else:
            name = f"gouge not judged ({step.unjudged})"
            marker = {"size": 3, "color": STYLE["gouge_unjudged"]}
        out.append(
            go.Scatter3d(
                x=x,
                y=y,
                z=z,
                mode="markers",
                name=name,
                marker=marker,
                hovertext=hover[step.index[sel]],
                hoverinfo="text",
            )
        )
    return out


def _eye(view: tuple[float, float], distance: float = 2.0) -> dict[str, float]:
    """plotly's camera eye for ``(elev, azim)`` deg, ``distance`` scene units out."""
    e, a = np.radians(view)
    return {
        "x": round(float(distance * np.cos(e) * np.cos(a)), 6),
        "y": round(float(distance * np.cos(e) * np.sin(a)), 6),
        "z": round(float(distance * np.sin(e)), 6),
    }


def render_preview_html(
    data: PreviewData,
    path: str | os.PathLike,
    color: str = "error",
    at: Sequence[int] | None = None,
    view: tuple[float, float] | None = None,
) -> None:
    """A self-contained interactive 3-D view (rotate, zoom, hover a point for its errors).

    plotly's JavaScript is embedded in the file (no CDN, works offline) and the element id is
    fixed, so the same input gives the same bytes. Needs the ``html`` extra (plotly). The
    camera starts at ``view`` ``(elev, azim)`` deg (None: across the arm).
    """
    try:
        import plotly.graph_objects as go
    except ImportError:
        raise InputError(
            "the HTML view needs plotly: pip install hrsa-cam[html]", where="--html"
        ) from None
    steps = draw_steps(data, color, at)
    hover = _hover(data)
    fig = go.Figure([t for step in steps for t in _html_traces(go, step, hover)])
    fig.update_layout(
        title={"text": f"{data.title}: {len(data)} points"},
        scene={
            "aspectmode": "data",
            "camera": {"eye": _eye(camera_view(data) if view is None else view)},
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


def _panel(ax: Any, t: np.ndarray, y: np.ndarray, label: str, colour: str = "#1f77b4") -> None:
    ax.plot(t, y, color=colour, lw=1.0)
    ax.set_ylabel(label)
    ax.grid(True, color=STYLE["grid"])


def _error_panels(
    axs: Any, t: np.ndarray, arrs: dict[str, np.ndarray], clear: np.ndarray, tol: dict[str, float]
) -> None:
    """Position error (mm), axis error (deg) and clearance (mm) against time, with their
    tolerances and the clearance's zero as red lines."""
    red = STYLE["tolerance"]
    _panel(axs[0], t, arrs["position_error"], "position error, mm")
    if "position_mm" in tol:
        axs[0].axhline(tol["position_mm"], color=red, lw=1, ls="--", label="tolerance")
        axs[0].legend(loc="upper right", fontsize="small")
    _panel(axs[1], t, np.degrees(arrs["axis_error"]), "axis error, deg")
    if "axis_rad" in tol:
        axs[1].axhline(np.degrees(tol["axis_rad"]), color=red, lw=1, ls="--")
    if np.isfinite(clear).any():
        _panel(axs[2], t, np.where(np.isfinite(clear), clear, np.nan), "clearance, mm")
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


def _speed_panels(axs: Any, t: np.ndarray, arrs: dict[str, np.ndarray], use: np.ndarray) -> None:
    """Tip speed against feed (mm/s) and the velocity use of each bending-vector component
    ``(M, C)`` (the limit as a red line) against time."""
    axs[0].plot(t, arrs["tip_speed"], color="#1f77b4", lw=1.0, label="tip speed")
    axs[0].plot(t, arrs["feed"], color="#ff7f0e", lw=1.5, ls="--", label="feed")
    axs[0].set_ylabel("speed, mm/s")
    axs[0].grid(True, color=STYLE["grid"])
    axs[0].legend(loc="upper right", fontsize="small")
    for c in range(use.shape[1]):
        name = ("u1", "v1", "u2", "v2", "u3", "v3")[c] if use.shape[1] == 6 else "max"
        axs[1].plot(
            t,
            use[:, c],
            lw=0.9,
            color=STYLE["sections"][c // 2 % 3],
            ls="-" if c % 2 == 0 else ":",
            label=name,
        )
    axs[1].axhline(1.0, color=STYLE["tolerance"], lw=1, ls="--")
    axs[1].set_ylabel("velocity use")
    axs[1].set_xlabel("time, s")
    axs[1].grid(True, color=STYLE["grid"])
    axs[1].legend(loc="upper right", fontsize="small", ncol=6)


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
        _error_panels(axs[:3], t, arrs, clear, tol)
        _speed_panels(axs[3:], t, arrs, use)
        fig.suptitle(f"{title}: errors and speeds along the program ({m} blocks)")
    return _write_png(fig, path)
