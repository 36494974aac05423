"""``hrsa verify``: the independent check of a program."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from . import command, err, progress_bar

if TYPE_CHECKING:
    from ..job import Job
    from ..verify import VerifyReport

#: Violations printed in full before "... and N more" (``--json`` has them all).
SHOWN_VIOLATIONS = 50


def _table(report: VerifyReport) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"hrsa verify: {report.file}", title_justify="left")
    for col in ("check", "violations", "worst", "limit", "unit", "note"):
        table.add_column(
            col, justify="right" if col in ("violations", "worst", "limit") else "left"
        )
    for c in report.checks:
        table.add_row(
            c.name,
            str(c.violations),
            "" if c.worst is None else f"{c.worst:.6g}",
            "" if c.limit is None else f"{c.limit:.6g}",
            c.unit,
            c.note,
        )
    Console(stderr=True, width=120).print(table)


def _load_job(path: Path) -> Job:
    from ..job import load_job

    job = load_job(path)
    for w in job.warnings:
        err(w)
    return job


@command("verify")
def verify_cmd(
    program: Path = typer.Argument(..., help="The .ngc program to check."),
    job: Path | None = typer.Option(
        None,
        "--job",
        help="The job YAML: also compare the header and targets with it, gouge and clearance.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable report on stdout."),
    jobs: int = typer.Option(
        1,
        "--jobs",
        "-j",
        help="Processes for the gouge and clearance checks (with --job): 1 checks in this "
        "process, 0 uses every core. The report is the same for any value.",
    ),
) -> None:
    """Check a program independently, from the program alone.

    Judges the motion a controller executes (each axis word linear over a block, 16 samples
    per block): syntax, checksum, header sanity, block order and point count, joint limits,
    velocity, acceleration and jerk (from the block durations), the feed, FK of every
    tool-path point against its target, and the tip and axis between cut points against the
    chord and the slerped axis. With --job also every header value and point target the job
    determines, the gouge and the body clearance. Violations go to stdout as
    `FILE:LINE: check: message`, the summary table to stderr.

    Exit codes: 0 clean, 1 violations, 2 unreadable.

    Example: `hrsa verify out/blade.ngc --job jobs/blade.yaml`, `... --jobs 0` (every core;
    the same report as `--jobs 1`)
    """
    from ..parallel import resolve_jobs
    from ..program import read_program
    from ..verify import verify_program

    processes = resolve_jobs(jobs)  # a bad --jobs fails before the work
    prog = read_program(program)
    job_obj = _load_job(job) if job is not None else None
    with progress_bar("verifying") as update:
        report = verify_program(prog, job_obj, progress=update, jobs=processes)
    if as_json:
        typer.echo(json.dumps(report.to_dict(), sort_keys=True, indent=2))
    else:
        for v in report.violations[:SHOWN_VIOLATIONS]:
            typer.echo(f"{program}:{v.line}: {v.check}: {v.message}")
        extra = len(report.violations) - SHOWN_VIOLATIONS
        if extra > 0:
            typer.echo(f"... and {extra} more (--json lists them all)")
        _table(report)
        status = "clean" if report.ok else f"{len(report.violations)} violations"
        err(f"{program}: {report.blocks} blocks, {report.cycle_time_s:.3f} s: {status}")
    raise typer.Exit(0 if report.ok else 1)
