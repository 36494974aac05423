"""``hrsa reach``: where the tool tip can be for a job's tool axes, and how far its points are."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from . import command, err, progress_bar

if TYPE_CHECKING:
    from ..job import Job
    from ..reach import AxisBand, OperationReach

_REACH_HELP = """Where must the part be? For the job's tool axes (grouped within 10 deg), the
band of tip positions the arm reaches with its tool axis held there, as a table (distance along
the axis from the base, against the distance from the base's line along the axis) and, with
`--plot`, a picture; and for the job as given, how far each operation's points are from
reachable (an upper bound from a 6-DoF solve holding each point's axis), with the mean shift
that would bring the unreachable ones nearer.

Nothing is planned or written but the picture. Exit 0: every point is reachable; 1: some are
not; 2: unusable input.

`--axis X,Y,Z` draws the band for that tool axis (part coordinates) instead.

Example: `hrsa reach jobs/blade_raster.yaml --plot reach.png`
"""


def _bands_json(bands: list[AxisBand]) -> list[dict[str, Any]]:
    return [
        {
            "axis": np.round(b.axis, 6).tolist(),
            "samples": len(b.tips),
            "along_mm": [round(float(b.along.min()), 3), round(float(b.along.max()), 3)]
            if len(b.tips)
            else None,
            "rows": [[round(v, 3) for v in r] for r in b.rows()],
        }
        for b in bands
    ]


def _ops_json(ops: list[OperationReach]) -> list[dict[str, Any]]:
    out = []
    for o in ops:
        d = o.distance[np.isfinite(o.distance)]
        out.append(
            {
                "name": o.name,
                "points": len(o.distance),
                "reachable": int(np.count_nonzero(o.reachable)),
                "max_distance_mm": round(float(d.max()), 3) if len(d) else None,
                "not_solved": int(np.count_nonzero(~np.isfinite(o.distance))),
                "shift_mm": np.round(o.shift(), 3).tolist(),
                "tolerance_mm": round(o.tolerance, 6),
            }
        )
    return out


def _print(bands_js: list[dict[str, Any]], ops_js: list[dict[str, Any]]) -> None:
    for i, b in enumerate(bands_js):
        typer.echo(f"tool axis {i + 1}: {b['axis']} (part coords), {b['samples']} sampled tips")
        typer.echo("  along axis from base, mm   from base line, mm")
        for lo, hi, llo, lhi in b["rows"]:
            typer.echo(f"  {lo:8.1f} .. {hi:8.1f}      {llo:7.1f} .. {lhi:7.1f}")
        if not b["rows"]:
            typer.echo("  (no tip reaches this axis within the joint limits)")
    typer.echo("operation             points  reachable  max distance mm  shift mm")
    for o in ops_js:
        dist = "not solved" if o["max_distance_mm"] is None else f"{o['max_distance_mm']:.3f}"
        shift = "-" if o["reachable"] == o["points"] else str(o["shift_mm"])
        typer.echo(f"{o['name']:<20} {o['points']:>7} {o['reachable']:>10} {dist:>16}  {shift}")


def _panels(job: Job, bands: list[AxisBand], ops: list[OperationReach]) -> list[Any]:
    from ..plots import ReachPanel

    base = job.robot.base[:3, 3]
    out = []
    for j, b in enumerate(bands):
        pts = [(o.targets[o.group == j], o.reachable[o.group == j]) for o in ops]
        tgt = np.vstack([p for p, _ in pts]).reshape(-1, 3)
        ok = np.concatenate([r for _, r in pts])
        rel = tgt - base
        along = rel @ b.axis
        lateral = np.linalg.norm(rel - along[:, None] * b.axis, axis=1)
        label = f"tool axis {j + 1}: {np.round(b.axis, 3).tolist()}"
        out.append(ReachPanel(label, b.along, b.lateral, along, lateral, ok))
    return out


def _parse_axis(text: str) -> np.ndarray:
    """``"0,0,1"`` -> ``(1, 3)`` non-zero direction."""
    from ..exceptions import InputError

    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise InputError(f"expected X,Y,Z, a non-zero direction, got {text!r}", where="--axis")
    return v[None]


@command("reach", help=_REACH_HELP)
def reach_cmd(
    job_file: Path = typer.Argument(..., help="The job YAML.", show_default=False),
    plot: Path | None = typer.Option(None, "--plot", help="Write the band picture (PNG) here."),
    size: str = typer.Option("1400x700", "--size", help="PNG size, WIDTHxHEIGHT pixels."),
    axis: str | None = typer.Option(
        None,
        "--axis",
        help="X,Y,Z: the band for this tool axis (part coords) instead of the job's axes.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    from .. import plots, reach
    from ..job import load_job

    size_px = plots.parse_size(size)
    axes = None if axis is None else _parse_axis(axis)
    job = load_job(job_file)
    for w in job.warnings:
        err(w)
    with progress_bar("sampling the reach", quiet=quiet) as update:
        update(0, 1, "sampling the reach")
        bands, ops = reach.job_reach(job, axes=axes)
        if plot is not None:
            update(0, 1, "plotting")
            plots.plot_reach(_panels(job, bands, ops), plot, size_px, title=f"{job.name}: reach")
    bands_js, ops_js = _bands_json(bands), _ops_json(ops)
    if as_json:
        out: dict[str, Any] = {"job": job.name, "axes": bands_js, "operations": ops_js}
        out["plot"] = None if plot is None else str(plot)
        typer.echo(json.dumps(out, indent=2, sort_keys=True))
    else:
        _print(bands_js, ops_js)
        if plot is not None and not quiet:
            err(f"wrote {plot}")
    if any(o["reachable"] < o["points"] for o in ops_js):
        raise typer.Exit(1)
