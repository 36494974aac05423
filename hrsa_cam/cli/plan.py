"""``hrsa plan`` (a job to planned joints, a per-point report and a summary) and ``hrsa schema``."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import typer

from . import command, err, progress_bar

_PLAN_HELP = """Plan a job: tool paths on the part, the fewest DoF (2, 4, 6) that serve each
operation.

Times the motion (jerk-limited, at the feed), runs `hrsa verify` (with the job) on the program
in memory, and writes the program `OUTDIR/<job>.ngc`, `OUTDIR/<job>.report.csv` (one row per
point) and `OUTDIR/<job>.summary.json`, and prints a summary table on stderr. The axis words
are the bending vector `X Y Z A B C = u1 v1 u2 v2 u3 v3` in degrees, or with `--axes tendons`
the nine tendon length changes `X Y Z A B C U V W` in mm: a controller's linear interpolation
of either is the motion that was planned and verified.

Exit 0: every point within tolerance and the program verified; 1: planned, but some points
are out of tolerance or unserved, or verify rejects the program (listed on stderr; then no
program is written); 2: unusable input.

Examples: `hrsa plan jobs/blade_raster.yaml -o out/`, `hrsa plan JOB -o out/ --axes tendons`
"""


def _ranges(idx: Iterable[int]) -> str:
    """Compact index list: 0-3,7,9-10."""
    runs: list[list[int]] = []
    for i in idx:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def _table(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"job {summary['job']}", title_justify="left")
    for col in ("operation", "type", "DoF", "points", "served", "pos mm", "axis deg", "clear mm"):
        table.add_column(col, justify="left" if col in ("operation", "type") else "right")
    table.add_column("rejected (points by reason)")
    short = {"unreachable": "unreach", "out_of_tolerance": "tol", "limit": "limit"}
    for op in summary["operations"]:
        rejected = "; ".join(
            f"{d}: " + ", ".join(f"{short.get(k, k)} {v}" for k, v in counts.items() if v)
            for d, counts in op["rejected"].items()
        )
        clear = op["min_clearance_mm"]
        table.add_row(
            op["name"],
            op["type"],
            "-" if op["strategy_dof"] is None else str(op["strategy_dof"]),
            str(op["points"]),
            str(op["served"]),
            f"{op['max_position_error_mm']:.4f}",
            f"{op['max_axis_error_deg']:.3f}",
            "none" if clear is None else f"{clear:.2f}",
            rejected or "-",
        )
    Console(stderr=True, width=160).print(table)


@command("plan", help=_PLAN_HELP)
def plan_cmd(
    job_file: Path = typer.Argument(..., help="The job YAML.", show_default=False),
    outdir: Path | None = typer.Option(
        None, "-o", "--outdir", help="Write the program, report CSV and summary JSON here."
    ),
    tendons: bool = typer.Option(
        False, "--tendons", help="Also write <job>.tendons.csv: the timed trajectory in tendons."
    ),
    axes: str = typer.Option(
        "bending", "--axes", help="Axis words: bending (u1..v3, deg) or tendons (9, mm)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No table, no progress bar."),
) -> None:
    from ..axes import AXIS_SPACES
    from ..exceptions import InputError
    from ..job import load_job
    from ..pipeline import run_job, write_outputs
    from ..report import summary

    if axes not in AXIS_SPACES:
        raise InputError(f"--axes {axes!r}: expected one of {', '.join(AXIS_SPACES)}")
    job = load_job(job_file)
    for w in job.warnings:
        err(w)
    with progress_bar("planning", quiet=quiet) as update:
        result = run_job(job, axes=axes, progress=update)
    plan = result.plan
    if outdir is not None:
        paths = write_outputs(result, outdir, tendons=tendons)
        if not quiet:
            err("wrote " + ", ".join(str(p) for p in paths))
    if as_json:
        typer.echo(result.summary_json(), nl=False)
    elif not quiet:
        summ = summary(plan, result.export)
        _table(summ)
        if result.accepted:
            err(
                f"program: {summ['program']['blocks']} blocks, cycle {summ['cycle_time_s']:.3f} s"
                f" (feed-limited {summ['feed_limited_time_s']:.3f} s)"
            )
    for op in plan.operations:
        bad = op.unserved
        if len(bad):
            worst = op.position_error[bad].max()
            err(
                f"unserved: {op.name}: {len(bad)} of {len(op.toolpath)} points "
                f"(index {_ranges(bad.tolist())}); worst position error {worst:.3f} mm, "
                f"axis {math.degrees(op.axis_error[bad].max()):.3f} deg"
            )
    for v in plan.violations[:20]:
        err(v)
    if len(plan.violations) > 20:
        err(f"... and {len(plan.violations) - 20} more (the summary JSON lists them all)")
    if not plan.within_tolerance:
        err("no program written: a program must serve every point")
        raise typer.Exit(1)
    report = result.verification
    if report is not None and not report.ok:
        err(
            f"no program written: verify rejects it ({len(report.violations)} violations; "
            f"first: {report.first(1)[0]})"
        )
        raise typer.Exit(1)


@command("schema")
def schema_cmd(
    out: Path | None = typer.Option(None, "-o", "--output", help="Write to this file."),
) -> None:
    """Print the JSON Schema of job files, for editors that check YAML as it is typed.

    Example: `hrsa schema -o hrsa-job.schema.json`, then point your editor's YAML schema setting
    (e.g. `# yaml-language-server: $schema=hrsa-job.schema.json`) at it.
    """
    from ..io import atomic_write_text
    from ..job import job_json_schema

    text = json.dumps(job_json_schema(), indent=2, sort_keys=True) + "\n"
    if out is None:
        typer.echo(text, nl=False)
    else:
        atomic_write_text(out, text)
