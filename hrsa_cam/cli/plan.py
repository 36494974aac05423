"""``hrsa plan`` (a job to planned joints, a per-point report and a summary) and ``hrsa schema``."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer

from . import command, err, progress_bar

if TYPE_CHECKING:
    from ..planner import OperationPlan

_PLAN_HELP = """Plan a job: tool paths on the part, the fewest DoF (2, 4, 6) that serve each
operation.

Times the motion (jerk-limited, at the feed), runs `hrsa verify` (with the job) on the program
in memory, and writes the program `OUTDIR/<job>.ngc`, `OUTDIR/<job>.report.csv` (one row per
point) and `OUTDIR/<job>.summary.json` (OUTDIR: `-o`, default `./out/`), says where they went,
and prints a summary table on stderr. The axis words are the bending vector
`X Y Z A B C = u1 v1 u2 v2 u3 v3` in degrees, or with `--axes tendons` the nine tendon length
changes `X Y Z A B C U V W` in mm: a controller's linear interpolation of either is the motion
that was planned and verified. Preview it without planning again with
`hrsa show OUTDIR/<job>.ngc --job JOB -o preview.png`.

Exit 0: every point within tolerance and the program verified; 1: planned, but some points
are out of tolerance or unserved, or verify rejects the program (listed on stderr; then no
program is written); 2: unusable input.

Without `-o` the files go to `./out/` (made if missing); the folder is printed.

Examples: `hrsa plan jobs/blade_raster.yaml -o out/`, `hrsa plan JOB -o out/ --axes tendons`,
`hrsa plan JOB -o out/ --jobs 0` (every core; the same files as `--jobs 1`)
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


#: Where ``hrsa plan`` writes without ``-o``: a plan takes seconds to minutes, so it is never
#: thrown away; the folder is relative to the working directory and printed.
DEFAULT_OUTDIR = Path("out")

#: The words the table uses for what the summary holds as ``null``.
NO_STRATEGY, NOT_CHECKED = "none", "not checked"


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
        # inspect: the aim miss, judged by the aim angle, not position_mm (see the footnote).
        mark = "*" if op["type"] == "inspect" else ""
        table.add_row(
            op["name"],
            op["type"],
            NO_STRATEGY if op["strategy_dof"] is None else str(op["strategy_dof"]),
            str(op["points"]),
            str(op["served"]),
            f"{op['max_position_error_mm']:.4f}{mark}",
            f"{op['max_axis_error_deg']:.3f}",
            NOT_CHECKED if clear is None else f"{clear:.2f}",
            rejected or "-",
        )
    console = Console(stderr=True, width=160)
    console.print(table)
    if any(op["type"] == "inspect" for op in summary["operations"]):
        console.print(
            "* inspect: pos mm is the aim miss (the target's distance from the line of sight); "
            "the aim angle (axis deg) and the standoff range judge it, not position_mm"
        )


@command("plan", help=_PLAN_HELP)
def plan_cmd(
    job_file: Path = typer.Argument(..., help="The job YAML.", show_default=False),
    outdir: Path | None = typer.Option(
        None,
        "-o",
        "--outdir",
        help="Write the program, report CSV and summary JSON here (made if missing); "
        "default ./out/.",
        show_default=False,
    ),
    tendons: bool = typer.Option(
        False, "--tendons", help="Also write <job>.tendons.csv: the timed trajectory in tendons."
    ),
    axes: str = typer.Option(
        "bending", "--axes", help="Axis words: bending (u1..v3, deg) or tendons (9, mm)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No table, no progress bar."),
    max_points: int = typer.Option(
        50_000, "--max-points", min=1, help="Refuse a job estimated to have more tool-path points."
    ),
    jobs: int = typer.Option(
        1,
        "--jobs",
        "-j",
        help="Processes for the body clearance, the time law and verify's gouge and clearance "
        "checks: 1 plans in this process, 0 uses every core. The files are the same for any "
        "value.",
    ),
) -> None:
    from ..axes import AXIS_SPACES
    from ..exceptions import InputError
    from ..io import output_folder, short_path
    from ..job import check_budget, load_job
    from ..parallel import resolve_jobs
    from ..pipeline import run_job, write_outputs
    from ..report import summary

    if axes not in AXIS_SPACES:
        raise InputError(f"--axes {axes!r}: expected one of {', '.join(AXIS_SPACES)}")
    processes = resolve_jobs(jobs)  # a bad --jobs fails before the work
    job = load_job(job_file)
    check_budget(job, max_points)
    out_arg = DEFAULT_OUTDIR if outdir is None else outdir
    label = (
        f"-o {short_path(out_arg)}"
        if outdir is not None
        else f"output folder {short_path(out_arg)}"
    )
    out = output_folder(out_arg, label)  # fail before the work, not after it
    for w in job.warnings:
        err(w)
    with progress_bar("planning", quiet=quiet) as update:
        result = run_job(job, axes=axes, progress=update, jobs=processes)
    plan = result.plan
    for w in (w for op in plan.operations for w in op.toolpath.warnings):
        err(w)
    paths = write_outputs(result, out, tendons=tendons, label=label)
    if not quiet:
        err(f"wrote {len(paths)} files to {out}/: " + ", ".join(p.name for p in paths))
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
        for o in (o for o in summ["operations"] if (o["clearance_gain"] or {}).get("points")):
            g = o["clearance_gain"]
            err(
                f"clearance gained: {o['name']}: least at the points "
                f"{g['min_pose_clearance_before_mm']:.3f} -> {g['min_pose_clearance_after_mm']:.3f}"
                f" mm ({g['points']} points moved by the free roll, most {g['max_gained_mm']:+.3f})"
            )
    for op in plan.operations:
        for line in _unserved_lines(op, job_file):
            err(line)
    for v in plan.splits:
        err(v)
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


def _unserved_lines(op: OperationPlan, job_file: Path) -> list[str]:
    """What to say about an operation's unserved points: how many, the worst errors, the
    collisions a move (not the pose) caused, and where to look when points are unreachable."""
    from ..planner import REASONS
    from ..report import arriving_moves

    bad = op.unserved
    if not len(bad):
        return []
    worst = op.position_error[bad].max()
    lines = [
        f"unserved: {op.name}: {len(bad)} of {len(op.toolpath)} points "
        f"(index {_ranges(bad.tolist())}); worst position error {worst:.3f} mm, "
        f"axis {math.degrees(op.axis_error[bad].max()):.3f} deg"
    ]
    reason = op.reason if op.reason is not None else np.zeros(len(op.ok), dtype=int)
    pose = op.pose_clearance if op.pose_clearance is not None else op.clearance
    move = op.move_clearance if op.move_clearance is not None else np.full(len(op.ok), np.inf)
    by_move = np.flatnonzero((reason == REASONS.index("collision")) & (pose >= 0) & (move < 0))
    if len(by_move):
        names = arriving_moves(op)
        k = int(by_move[np.argmin(move[by_move])])
        lines.append(
            f"unserved: {op.name}: {len(by_move)} collide only in the move arriving at them, not "
            f"at their pose (worst: the {names[k] or 'point-to-point'} move into point {k}, "
            f"{move[k]:.2f} mm; the pose itself clears by {pose[k]:.2f} mm)"
        )
    if np.any(reason[bad] == REASONS.index("unreachable")):
        lines.append(
            f"unserved: {op.name}: some points are unreachable: `hrsa reach {job_file}` shows "
            "where the tip can be for this job's tool axes and how far each point is from it"
        )
    return lines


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
