"""``hrsa verify`` (independent check of a program) and ``hrsa export`` (plan, time, write)."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

import typer

from . import command, err

#: Violations printed in full before "... and N more" (``--json`` has them all).
SHOWN_VIOLATIONS = 50


@contextlib.contextmanager
def _progress(label: str) -> Iterator:
    """A rich progress bar on stderr (transient); yields a ``progress(done, total, label)``."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task(label, total=1)

        def update(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=max(total, 1), description=what)

        yield update


def _table(report) -> None:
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


def _load_job(path: Path):
    try:
        from ..job import load_job
    except ImportError:
        err("note: hrsa_cam.job is not available: clearance not checked")
        return None
    return load_job(path)


@command("verify")
def verify_cmd(
    program: Path = typer.Argument(..., help="The .ngc program to check."),
    job: Path | None = typer.Option(
        None, "--job", help="The job YAML: also check clearance against its keep-outs."
    ),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable report on stdout."),
) -> None:
    """Check a program independently, from the program alone.

    Re-derives syntax, checksum, block order, joint limits, velocity, acceleration and jerk
    (from the block durations), FK of every block against its target, and the tip deviation
    between blocks. Violations go to stdout as `FILE:LINE: check: message`, the summary
    table to stderr.

    Exit codes: 0 clean, 1 violations, 2 unreadable.

    Example: `hrsa verify out/blade.ngc --job jobs/blade.yaml`
    """
    from ..program import read_program
    from ..verify import verify_program

    prog = read_program(program)
    job_obj = _load_job(job) if job is not None else None
    with _progress("verifying") as update:
        report = verify_program(prog, job_obj, progress=update)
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
