"""``hrsa show`` (a preview of a job or a program) and ``hrsa report`` (error plots)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from ..exceptions import InputError
from ..progress import ProgressFn
from . import command, err, progress_bar

if TYPE_CHECKING:
    from ..job import Job
    from ..preview import PreviewData

_SHOW_HELP = """Preview a job or a program before cutting: the part (shaded), the keep-outs
(translucent), the tool path coloured by position error, by strategy or by the tool's gouge
margin, and the arm's body at chosen points.

A job (`.yaml`) is planned first (seconds to a minute). A program (`.ngc`, such as the one
`hrsa plan` wrote) is not planned again: it is checked by an independent FK, and `--job` adds
its part, keep-outs, body clearance and gouge margins; so after `hrsa plan JOB -o out/`,
preview with `hrsa show out/<job>.ngc --job JOB`. A plan with unserved points writes no
program; show the job itself then.

`--color gouge` colours each point by the tool's gouge margin from the part, mm (its solid
against the part mesh; negative: inside the part by that much) on a diverging scale about 0
(red into the part, yellow touching, blue clear; grey: not judged, e.g. inspection or no
part). For a job these are the planner's margins; for a program they are computed from FK of
its words against the part of `--job`, which it therefore needs.

`--view` sets the camera: `across-arm` (the default: at right angles to the line from the
arm's base to the part, so depth and clearance can be judged), `along-arm`, `front`, `side`,
`top`, `iso`, or `AZIMUTH,ELEVATION` in degrees.

Exit 0: written and every point passes (the planner's tolerance, limit and clearance tests;
for a program, the independent check); 1: written, but some points are unserved (a job) or fail
the check (a program); 2: unusable input.

Examples: `hrsa show out/blade_raster.ngc --job jobs/blade_raster.yaml -o preview.png`;
`hrsa show out/blade_raster.ngc --job jobs/blade_raster.yaml -o gouge.png --color gouge`
"""

_REPORT_HELP = """Plot a program's position error, axis error, body clearance, tip speed against
feed and velocity use of each bending-vector component, against time.

Prints the worst figures (JSON with `--json`). Exit 0: no violations by the independent check;
1: violations (see `hrsa verify`); 2: unusable input.

Example: `hrsa report out/blade.ngc --job jobs/blade_raster.yaml --plot errors.png`
"""


def _load_job(path: Path) -> Job:
    from ..job import load_job

    job = load_job(path)
    for w in job.warnings:
        err(w)
    return job


def _is_job(path: Path) -> bool:
    return path.suffix.lower() in (".yaml", ".yml")


@command("show", help=_SHOW_HELP)
def show_cmd(
    source: Path = typer.Argument(
        ..., help="A job (.yaml) or a program (.ngc).", show_default=False
    ),
    output: Path | None = typer.Option(None, "-o", "--output", help="The PNG to write."),
    html: Path | None = typer.Option(
        None, "--html", help="Also write a self-contained interactive view (needs plotly)."
    ),
    color: str = typer.Option(
        "error",
        "--color",
        help="Colour the path by `error`, `strategy` or `gouge` (the tool's gouge margin, mm; "
        "a program needs --job).",
    ),
    at: str = typer.Option(
        "first,worst,last",
        "--at",
        help="Where to draw the arm: `first`, `worst`, `last` or 0-based point indices, "
        "comma-separated.",
    ),
    size: str = typer.Option("1600x1200", "--size", help="PNG size, WIDTHxHEIGHT pixels."),
    view: str = typer.Option(
        "across-arm",
        "--view",
        help="Camera: across-arm, along-arm, front, side, top, iso, or AZIMUTH,ELEVATION deg.",
    ),
    job_file: Path | None = typer.Option(
        None,
        "--job",
        help="For a program: the job YAML, for its part, keep-outs, clearance, gouge.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print what was written as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    from .. import plots, preview

    if output is None and html is None:
        raise InputError("nothing to write: give -o PREVIEW.png and/or --html PREVIEW.html")
    if color not in preview.COLORS:
        raise InputError(f"expected {', '.join(preview.COLORS)}, got {color!r}", where="--color")
    if color == "gouge" and job_file is None and not _is_job(source):
        raise InputError(
            "needs --job for a program (the part the tool is measured against)",
            where="--color gouge",
        )
    size_px = plots.parse_size(size)
    with progress_bar("starting", quiet=quiet) as update:
        data = _preview_data(source, job_file, update)
        idx = preview.parse_at(at, data)
        camera = preview.parse_view(view, data)
        update(0, 1, "rendering")
        written: dict[str, dict[str, object]] = {}
        if output is not None:
            w, h = plots.render_preview(
                data, output, size_px=size_px, color=color, at=idx, view=camera
            )
            written["png"] = {"path": str(output), "size_px": [w, h]}
        if html is not None:
            plots.render_preview_html(data, html, color=color, at=idx, view=camera)
            written["html"] = {"path": str(html)}
    _say(data, source, idx, camera, written, as_json=as_json, quiet=quiet)


def _say(
    data: PreviewData,
    source: Path,
    idx: list[int],
    camera: tuple[float, float],
    written: dict[str, dict[str, object]],
    *,
    as_json: bool,
    quiet: bool,
) -> None:
    """What `hrsa show` prints, and its exit 1 when points are unserved or blocks failing.

    One vocabulary with `hrsa plan` and the summary: a job's points that are not ok are
    "unserved" (points - served); a program's blocks that fail the independent check are
    "failing". The other count is 0.
    """
    bad = int(np.count_nonzero(~data.passed))
    unserved, failing = (bad, 0) if _is_job(source) else (0, bad)
    summary = {
        "source": str(source),
        "title": data.title,
        "points": len(data),
        "at": idx,
        "view": {"elev_deg": camera[0], "azim_deg": camera[1]},
        "max_position_error_mm": float(np.nanmax(data.position_error)),
        "min_gouge_margin_mm": _least(data.gouge),
        "failing": failing,
        "unserved": unserved,
        **written,
    }
    if as_json:
        typer.echo(json.dumps(summary, indent=2, sort_keys=True))
    else:
        for key in ("png", "html"):
            if key in written:
                typer.echo(written[key]["path"])
        if not quiet:
            what = (
                f"unserved: {unserved} of {len(data)} points"
                if _is_job(source)
                else f"failing the check: {failing} of {len(data)} blocks"
            )
            err(f"{data.title}: {len(data)} points, arm at {','.join(map(str, idx))}; {what}")
    if failing or unserved:
        raise typer.Exit(1)


def _least(a: np.ndarray | None) -> float | None:
    """The least finite value of ``a``, or None (none, or no array)."""
    if a is None or not np.isfinite(a).any():
        return None
    return round(float(np.nanmin(np.where(np.isfinite(a), a, np.nan))), 9)


#: Lines at the head of a program searched for the job's digest.
_HEADER_LINES = 40


def _planned_program(job: Job) -> Path | None:
    """``./out/<job>.ngc`` if it exists and its header names this job file's sha256 (the
    default output of `hrsa plan`), else None."""
    path = Path("out") / f"{job.name}.ngc"
    try:
        with path.open(encoding="utf-8", errors="replace") as f:
            head = [next(f, "") for _ in range(_HEADER_LINES)]
    except OSError:
        return None
    return path if f"(hrsa job.sha256 = {job.sha256})\n" in head else None


def _preview_data(source: Path, job_file: Path | None, update: ProgressFn) -> PreviewData:
    """A job planned, or a program checked (with the job's part, keep-outs and clearance)."""
    from ..preview import PreviewData

    if _is_job(source):
        if job_file is not None:
            raise InputError("--job is for programs; the source is already a job")
        from ..planner import plan_job

        job = _load_job(source)
        done = _planned_program(job)
        if done is not None:
            err(
                f"note: {done} was planned from this very job file; "
                f"`hrsa show {done} --job {source}` shows it without planning again"
            )
        plan = plan_job(job, progress=update)
        for w in (w for op in plan.operations for w in op.toolpath.warnings):
            err(w)
        return PreviewData.from_plan(plan)
    from ..program import read_program
    from ..verify import verify_program

    program = read_program(source)
    its_job = _load_job(job_file) if job_file is not None else None
    update(0, 2, "checking")
    report = verify_program(program, its_job)
    update(1, 2, "clearance" if its_job is not None else "checking")
    return PreviewData.from_program(program, report, its_job)


@command("report", help=_REPORT_HELP)
def report_cmd(
    program_file: Path = typer.Argument(..., help="The .ngc program.", show_default=False),
    plot: Path | None = typer.Option(None, "--plot", help="Write the error plots (PNG) here."),
    job_file: Path | None = typer.Option(
        None, "--job", help="The job YAML: adds the body clearance against its keep-outs."
    ),
    size: str = typer.Option("1400x1100", "--size", help="PNG size, WIDTHxHEIGHT pixels."),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    from .. import plots, preview
    from ..program import read_program
    from ..verify import verify_program

    size_px = plots.parse_size(size)
    with progress_bar("starting", quiet=quiet) as update:
        program = read_program(program_file)
        job = _load_job(job_file) if job_file is not None else None
        update(0, 3, "checking")
        report = verify_program(program, job)
        update(1, 3, "series")
        s = preview.program_series(program, report, job)
        if plot is not None:
            update(2, 3, "plotting")
            plots.plot_program_errors(
                **s,
                path=plot,
                size_px=size_px,
                title=str(program.header.get("job.name", program_file.name)),
                tolerances=program.tolerances,
            )

    figures = _report_figures(s)
    cycle_time_s = round(float(report.cycle_time_s), 6)
    out = {
        "program": str(program_file),
        "blocks": len(program.blocks),
        "cycle_time_s": cycle_time_s,
        **figures,
        "violations": len(report.violations),
        "plot": None if plot is None else str(plot),
    }
    if as_json:
        typer.echo(json.dumps(out, indent=2, sort_keys=True))
    else:
        typer.echo(f"blocks              {out['blocks']}")
        typer.echo(f"cycle time          {cycle_time_s:.3f} s")
        for label, key, fmt, unit in _REPORT_LINES:
            v = figures[key]
            typer.echo(f"{label:<20}{'not checked' if v is None else format(v, fmt) + unit}")
        typer.echo(f"violations          {out['violations']}")
        if plot is not None and not quiet:
            err(f"wrote {plot}")
    if report.violations:
        raise typer.Exit(1)


#: The report's figures as printed: label, key, format, unit.
_REPORT_LINES = (
    ("max position error", "max_position_error_mm", ".6f", " mm"),
    ("max axis error", "max_axis_error_deg", ".6f", " deg"),
    ("min clearance", "min_clearance_mm", ".3f", " mm"),
    ("max tip speed", "max_tip_speed_mm_s", ".3f", " mm/s"),
    ("max velocity use", "max_velocity_use", ".4f", ""),
)


def _report_figures(s: dict[str, np.ndarray]) -> dict[str, float | None]:
    """The extremes of a program's series (None where nothing was checked)."""

    def worst(a: np.ndarray, fn: Callable[[np.ndarray], Any]) -> float | None:
        a = a[np.isfinite(a)]
        return round(float(fn(a)), 9) if len(a) else None

    return {
        "max_position_error_mm": worst(s["position_error"], np.max),
        "max_axis_error_deg": worst(np.degrees(s["axis_error"]), np.max),
        "min_clearance_mm": worst(s["clearance"], np.min),
        "max_tip_speed_mm_s": worst(s["tip_speed"], np.max),
        "max_velocity_use": worst(s["velocity_use"].ravel(), np.max),
    }
