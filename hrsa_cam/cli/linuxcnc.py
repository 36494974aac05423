"""``hrsa linuxcnc``: a LinuxCNC machine configuration for a job's robot."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ..exceptions import InputError
from . import command, err


@command("linuxcnc")
def linuxcnc_cmd(
    job: Path = typer.Argument(..., help="The job YAML (its robot: limits, joint limits)."),
    outdir: Path = typer.Option(..., "-o", "--out", help="Directory for hrsa.ini, hrsa.hal."),
    axes: str = typer.Option(
        "bending",
        "--axes",
        help="What the axis words carry: bending (u1..v3, deg), tendons (9 tendons, mm) or "
        "joints (qd1..qb3, deg: the words of format-1 programs).",
    ),
    acc_factor: float = typer.Option(
        8.0,
        "--acc-factor",
        help="Controller acceleration limits = this x the robot's (>= 1; the default lets "
        "LinuxCNC's planner run the blocks in their durations; the program keeps the robot's).",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the axes and limits as JSON."),
) -> None:
    """Write a LinuxCNC configuration (trivkins, 6 or 9 axes) for the job's robot.

    Axis velocity and acceleration limits come from the robot's bending-vector limits,
    converted to the axis space; soft limits from the joint limits (for bending-vector words
    the box around each section's disc; the disc itself stays verify's to check). The HAL
    loops each joint's command back as its feedback: connect real drives there. Load it with
    `linuxcnc DIR/hrsa.ini` and open the program.

    Example: `hrsa linuxcnc jobs/blade_raster.yaml -o cnc` (then `hrsa plan` writes bending
    words for it; `--axes tendons` with `hrsa plan --axes tendons`)
    """
    from ..job import load_job
    from ..linuxcnc import SPACES, MachineConfig

    if axes not in SPACES:
        raise InputError(f"expected one of {', '.join(SPACES)}, got {axes!r}", where="--axes")
    loaded = load_job(job)
    for w in loaded.warnings:
        err(w)
    config = MachineConfig.from_robot(loaded.robot, loaded.name, axes, acc_factor=acc_factor)
    paths = config.write(outdir)
    ax = config.space
    if as_json:
        doc = {
            "axes": axes,
            "unit": ax.unit,
            "files": [str(p) for p in paths],
            "letters": list(ax.letters),
            "quantities": list(ax.quantities),
            "min_limit": ax.lo.tolist(),
            "max_limit": ax.hi.tolist(),
            "max_velocity": ax.vel.tolist(),
            "max_acceleration": (ax.acc * acc_factor).tolist(),
        }
        typer.echo(json.dumps(doc, sort_keys=True, indent=2))
    else:
        for p in paths:
            typer.echo(str(p))
    err(f"{loaded.name}: {len(ax.letters)} axes ({axes}, {ax.unit}); run: linuxcnc {paths[0]}")
