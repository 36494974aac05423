"""``hrsa calibrate`` (the arm's model from measured poses) and ``hrsa register`` (the part's
pose from a scan): the two in-situ corrections."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import typer
import yaml

from ..exceptions import InputError
from . import command, err, progress_bar

_CALIBRATE_HELP = """Calibrate the arm's model from measured tool tips.

MEASUREMENTS.csv: one row per pose, columns `qd1_deg,qb1_deg,qd2_deg,qb2_deg,qd3_deg,qb3_deg`
(the commanded joints), `x_mm,y_mm,z_mm` (the measured tip in the job frame) and optionally
`ax,ay,az` (the measured unit tool axis). Fits the section lengths, the base pose, the tool tip
offset and per section a bend gain and a direction offset. The base's roll about its own z axis
equals a common direction offset for tip measurements, so it is held at the job's value.

`--json` prints `parameters`, `std`, `rms_before_mm`, `rms_after_mm`, `max_after_mm`,
`holdout_rms_mm`, `outliers` (file line numbers) and `unidentifiable` (parameters these
measurements cannot separate, held at the job's values). `-o ROBOT.yaml` writes the calibrated
`robot:` block. `--plan-poses N -o poses.csv` proposes N well-conditioned poses clear of the
confinement instead.

Exit 0: calibrated; 1: some parameters are unidentifiable (no file written); 2: unusable input.

Examples: `hrsa calibrate meas.csv --job job.yaml -o robot.yaml --json`,
`hrsa calibrate --plan-poses 30 --job job.yaml -o poses.csv`
"""

_REGISTER_HELP = """Register a scan of the part: the part's real pose in the job frame.

SCAN: PLY, or text with `x y z` per line (commas or spaces), in the job frame, mm. Large scans
are voxel-downsampled. Trimmed, robust point-to-plane ICP against the part mesh from the job's
`part.pose`; `--global` first tries principal-axis alignments and turned starts (for a scan far
from the nominal pose).

`--json` prints `pose` (4x4, part in the job frame), `rms_mm`, `inlier_fraction`, `iterations`
and `degenerate` (directions the surface does not fix, e.g. a cylinder's roll). `-o
REGISTERED.yaml` writes the job with the registered `part.pose`; keep-outs marked
`with_part: true` move with the part. `--residuals FILE.csv` writes each scan point's distance to
the registered mesh; `--plot FILE.png` colours the scan by it.

Exit 0: registered; 1: the fit is degenerate (refused unless `--allow-degenerate`; no file
written); 2: unusable input.

Example: `hrsa register scan.ply --job job.yaml -o registered.yaml --json`, then
`hrsa plan registered.yaml -o out/`
"""


# --------------------------------------------------------------------------- calibrate


@command("calibrate", help=_CALIBRATE_HELP)
def calibrate_cmd(
    measurements: Path | None = typer.Argument(
        None, help="The measurement CSV.", show_default=False
    ),
    job_file: Path = typer.Option(..., "--job", help="The job YAML (the nominal robot)."),
    out: Path | None = typer.Option(
        None, "-o", "--output", help="Write the robot: block here (poses CSV with --plan-poses)."
    ),
    plan_n: int | None = typer.Option(
        None, "--plan-poses", min=1, help="Propose this many measurement poses instead."
    ),
    plot: Path | None = typer.Option(None, "--plot", help="PNG of the residuals per row."),
    as_json: bool = typer.Option(False, "--json", help="Print the result JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    from .. import calibration as cal
    from ..job import load_job

    job = load_job(job_file)
    if plan_n is not None:
        _plan_poses(job, plan_n, out, as_json, quiet)
        return
    if measurements is None:
        raise InputError("give MEASUREMENTS.csv, or --plan-poses N", where="MEASUREMENTS")
    m = cal.Measurements.from_csv(measurements)
    with progress_bar("calibrating", quiet=quiet):
        result = cal.calibrate(job.robot, m)
    doc = result.as_dict()
    if plot is not None:
        _plot_calibration(result, plot)
        err(f"wrote {plot}")
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
    else:
        _calibration_text(doc)
    if result.unidentifiable:
        err(
            "unidentifiable: " + ", ".join(result.unidentifiable) + " (held at the job's "
            "values; measure more varied poses: hrsa calibrate --plan-poses N)"
        )
        if out is not None:
            err(f"not written: {out}")
        raise typer.Exit(1)
    if out is not None:
        from ..io import atomic_write_text

        block = {"robot": cal.robot_block(job.spec.robot, result)}
        atomic_write_text(out, yaml.safe_dump(block, sort_keys=False, default_flow_style=None))
        err(f"wrote {out}")


def _plan_poses(job: Any, n: int, out: Path | None, as_json: bool, quiet: bool) -> None:
    from .. import calibration as cal

    if out is None:
        raise InputError("--plan-poses needs -o poses.csv", where="-o")
    with progress_bar("planning poses", quiet=quiet):
        q, cond, never = cal.plan_poses(job.robot, n, job.confinement)
    cal.write_poses_csv(out, q)
    if as_json:
        doc = {"poses": len(q), "condition_number": cond, "unidentifiable": list(never)}
        typer.echo(json.dumps(doc))
    err(f"wrote {out}: {len(q)} poses, condition number {cond:.3g}")
    if never:
        err(f"unidentifiable from any pose of this arm: {', '.join(never)}")
        raise typer.Exit(1)


def _calibration_text(doc: dict[str, Any]) -> None:
    p, s = doc["parameters"], doc["std"]

    def row(name: str, vals: list, stds: list, unit: str) -> None:
        cells = "  ".join(
            f"{v:11.5f} ± {'held' if e is None else f'{e:.5f}'}"
            for v, e in zip(vals, stds, strict=True)
        )
        typer.echo(f"{name:22s} {cells}  {unit}")

    row("lengths", p["lengths_mm"], s["lengths_mm"], "mm")
    row("base position", p["base"]["position_mm"], s["base"]["position_mm"], "mm")
    row("base rpy", p["base"]["rpy_deg"], s["base"]["rpy_deg"], "deg")
    row("tool offset", p["tool_offset_mm"], s["tool_offset_mm"], "mm")
    row("bend gain", p["bend_gain"], s["bend_gain"], "")
    row("direction offset", p["direction_offset_deg"], s["direction_offset_deg"], "deg")
    hold = doc["holdout_rms_mm"]
    typer.echo(
        f"tip rms {doc['rms_before_mm']:.4f} -> {doc['rms_after_mm']:.4f} mm "
        f"(max {doc['max_after_mm']:.4f}); hold-out rms "
        + ("n/a (too few rows)" if hold is None else f"{hold:.4f} mm")
        + f"; outliers: {', '.join(map(str, doc['outliers'])) or 'none'}"
    )


def _figure(width_in: float = 8.0, height_in: float = 4.5) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _write_png(fig: Any, path: Path) -> None:
    from ..io import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": "hrsa-cam"})
    atomic_write_bytes(path, buf.getvalue())


def _plot_calibration(result: Any, path: Path) -> None:
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    rows = np.arange(1, len(result.lines) + 1)
    ax.semilogy(rows, np.maximum(result.residual_before, 1e-6), "o", ms=3, label="before")
    ax.semilogy(rows, np.maximum(result.residual_after, 1e-6), "o", ms=3, label="after")
    out = np.isin(result.lines, result.outliers)
    if np.any(out):
        ax.semilogy(rows[out], result.residual_after[out], "x", color="red", label="outlier")
    ax.set_xlabel("measurement row")
    ax.set_ylabel("tip error, mm")
    ax.set_title(f"calibration: rms {result.rms_before_mm:.3f} -> {result.rms_after_mm:.4f} mm")
    ax.legend()
    fig.tight_layout()
    _write_png(fig, path)


# --------------------------------------------------------------------------- register


@command("register", help=_REGISTER_HELP)
def register_cmd(
    scan_file: Path = typer.Argument(..., help="The scan (PLY, XYZ, CSV).", show_default=False),
    job_file: Path = typer.Option(..., "--job", help="The job YAML (part mesh and pose)."),
    out: Path | None = typer.Option(None, "-o", "--output", help="Write the registered job."),
    global_search: bool = typer.Option(
        False, "--global", help="Coarse search first (scans far from the nominal pose)."
    ),
    allow_degenerate: bool = typer.Option(
        False, "--allow-degenerate", help="Write the result even if the fit is degenerate."
    ),
    trim: float = typer.Option(
        0.98, "--trim", min=0.2, max=1.0, help="Share of the points kept per iteration."
    ),
    residuals: Path | None = typer.Option(
        None, "--residuals", help="CSV of each scan point's distance to the registered mesh."
    ),
    plot: Path | None = typer.Option(None, "--plot", help="PNG of the scan coloured by residual."),
    as_json: bool = typer.Option(False, "--json", help="Print the result JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    from .. import registration as reg
    from ..job import load_job
    from ..mesh import load_mesh

    job = load_job(job_file)
    spec = job.spec.part
    if spec is None:
        raise InputError("the job has no part section to register", where=str(job_file))
    mesh = load_mesh(job.path.parent / spec.mesh, scale=spec.factor())
    scan = reg.load_scan(scan_file)
    with progress_bar("registering", quiet=quiet):
        result = reg.register(
            mesh, scan, spec.pose.matrix(), global_search=global_search, trim=trim
        )
    if as_json:
        typer.echo(json.dumps(result.as_dict(), indent=2))
    else:
        _registration_text(result)
    if residuals is not None or plot is not None:
        dist = reg.point_distances(mesh, scan, result.pose)
        if residuals is not None:
            _write_residuals(residuals, scan, dist)
            err(f"wrote {residuals}")
        if plot is not None:
            _plot_scan(scan, dist, plot)
            err(f"wrote {plot}")
    if result.degenerate and not allow_degenerate:
        for d in result.degenerate:
            err(f"degenerate: {_describe(d)}")
        err("refused: the scan does not fix the pose (use --allow-degenerate to go on)")
        raise typer.Exit(1)
    if out is not None:
        _write_registered(job, result.pose, out)
        err(f"wrote {out}")


def _describe(d: Any) -> str:
    v = ", ".join(f"{x:.4f}" for x in d.direction)
    if d.kind == "rotation":
        p = ", ".join(f"{x:.3f}" for x in d.point_mm)
        return f"rotation about ({v}) through ({p}) mm"
    return f"translation along ({v})"


def _registration_text(result: Any) -> None:
    typer.echo("part pose in the job frame (mm):")
    for row in result.pose:
        typer.echo("  ".join(f"{x:14.9f}" for x in row))
    typer.echo(
        f"rms {result.rms_mm:.4f} mm, inliers {100 * result.inlier_fraction:.1f} % of "
        f"{result.fitted_points} points"
        + (f" (voxel {result.voxel_mm:.3f} mm)" if result.voxel_mm else "")
        + f", {result.iterations} iterations"
    )


def _write_residuals(path: Path, scan: np.ndarray, dist: np.ndarray) -> None:
    from ..io import atomic_open

    with atomic_open(path, "w") as fh:
        fh.write("x_mm,y_mm,z_mm,distance_mm\n")
        np.savetxt(fh, np.column_stack([scan, dist]), fmt="%.6f", delimiter=",")


def _plot_scan(scan: np.ndarray, dist: np.ndarray, path: Path) -> None:
    fig = _figure(7.0, 6.0)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    step = max(1, len(scan) // 20000)
    p, d = scan[::step], dist[::step]
    top = max(float(np.quantile(d, 0.99)), 1e-6)
    sc = ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=np.minimum(d, top), s=1, cmap="viridis")
    fig.colorbar(sc, ax=ax, shrink=0.7, label="distance to the registered part, mm")
    ax.set_xlabel("x mm")
    ax.set_ylabel("y mm")
    ax.set_zlabel("z mm")
    _write_png(fig, path)


def _write_registered(job: Any, pose: np.ndarray, out: Path) -> None:
    """The job file with the registered part pose, the part-bound keep-outs moved, and mesh
    paths made relative to the output's folder. Checked by the job parser before writing."""
    from .. import registration as reg
    from ..io import atomic_write_text
    from ..job import parse_job

    data = yaml.safe_load(job.path.read_text(encoding="utf-8"))
    old = job.spec.part.pose.matrix()
    data["part"]["pose"] = reg.pose_mapping(pose)
    delta = pose @ np.linalg.inv(old)
    conf = data.get("confinement") or {}
    if conf.get("keep_out"):
        conf["keep_out"] = reg.moved_keep_outs(conf["keep_out"], delta)
    src, dst = job.path.parent.resolve(), out.parent.resolve()
    for item in [data["part"], *(conf.get("keep_out") or [])]:
        if isinstance(item, dict) and "mesh" in item and not Path(item["mesh"]).is_absolute():
            item["mesh"] = os.path.relpath(src / item["mesh"], dst)
    text = f"# registered from {job.path.name} by hrsa register\n" + yaml.safe_dump(
        data, sort_keys=False, default_flow_style=None
    )
    parse_job(text, str(out))
    atomic_write_text(out, text)
