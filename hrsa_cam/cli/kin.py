"""``hrsa fk`` and ``hrsa workspace``: the forward model from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from .. import kinematics as kin
from .. import workspace as ws
from ..exceptions import InputError
from . import command, err

# Negative numbers must reach the command as values, not be taken for options.
_NUMBERS = {"ignore_unknown_options": True, "allow_extra_args": False}


def parse_floats(text: str, n: int, name: str) -> np.ndarray:
    """``"a,b,c"`` -> ``(n,)`` floats, or an InputError naming the option."""
    try:
        vals = [float(t) for t in text.replace(";", ",").split(",") if t.strip()]
    except ValueError:
        msg = f"expected {n} comma-separated numbers, got {text!r}"
        raise InputError(msg, where=name) from None
    if len(vals) != n:
        raise InputError(f"expected {n} comma-separated numbers, got {len(vals)}", where=name)
    return np.asarray(vals)


def _fmt_matrix(T: np.ndarray) -> str:
    return "\n".join("  ".join(f"{x:14.9f}" for x in row) for row in T)


@command("fk", context_settings=_NUMBERS)
def fk_cmd(
    joints: list[str] = typer.Argument(
        ...,
        metavar="QD1 QB1 QD2 QB2 QD3 QB3",
        help="Six joint values (rad, or deg with --degrees).",
    ),
    degrees: bool = typer.Option(False, "--degrees", help="Joint values are in degrees."),
    lengths: str = typer.Option("100,100,100", "--lengths", help="Section lengths a,b,c in mm."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Forward kinematics: the end-effector pose and the three section tips.

    Example: `hrsa fk 0 0.5 -1.2 0.3 0 -0.7` or `hrsa fk --degrees 0 30 -60 20 0 -45 --json`.
    """
    if len(joints) != 6:
        raise InputError(f"expected 6 joint values, got {len(joints)}", where="joints")
    try:
        q = np.array([float(j) for j in joints])
    except ValueError:
        raise InputError(f"expected numbers, got {' '.join(joints)!r}", where="joints") from None
    if degrees:
        q = np.deg2rad(q)
    L = kin.check_lengths(parse_floats(lengths, 3, "--lengths"))
    q = kin.check_joints(q)
    F = kin.frames(q, L)
    pose = F[8]
    tips = F[[2, 5, 8]][:, :3, 3]
    if as_json:
        out = {
            "q_rad": q.tolist(),
            "lengths_mm": L.tolist(),
            "pose": pose.tolist(),
            "section_tips_mm": tips.tolist(),
        }
        typer.echo(json.dumps(out, indent=2))
        return
    typer.echo("end-effector pose (stage-4 base frame, mm):")
    typer.echo(_fmt_matrix(pose))
    for k, p in enumerate(tips, 1):
        typer.echo(f"section {k} tip (mm): {p[0]:.9f} {p[1]:.9f} {p[2]:.9f}")


@command("workspace")
def workspace_cmd(
    lengths: str = typer.Option("100,100,100", "--lengths", help="Section lengths a,b,c in mm."),
    samples: int = typer.Option(20000, "--samples", min=1, help="Random configurations to draw."),
    plot: Path | None = typer.Option(None, "--plot", help="Write a PNG of the cloud (Fig. 5a/5b)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sample."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Workspace of the tip over the joint limits (Sec. 3.3): true extents by optimisation.

    Example: `hrsa workspace --json` or `hrsa workspace --samples 50000 --plot ws.png`.
    """
    L = kin.check_lengths(parse_floats(lengths, 3, "--lengths"))
    e = ws.extents(L, samples=samples, seed=seed)
    if plot is not None:
        from .. import plots

        cloud = ws.sample(samples, L, seed=seed)
        plots.plot_workspace(
            cloud.tips,
            cloud.section_ends[:: max(1, samples // 2000)],
            e.as_dict(),
            plot,
            title=f"Stage-4 workspace, sections {', '.join(f'{x:g}' for x in L)} mm",
        )
        err(f"wrote {plot}")
    out = {"lengths_mm": L.tolist(), "samples": samples, **e.as_dict()}
    if as_json:
        typer.echo(json.dumps(out, indent=2))
        return
    typer.echo(f"max height   {e.max_height_mm:10.4f} mm")
    typer.echo(f"min height   {e.min_height_mm:10.4f} mm")
    typer.echo(f"max radius   {e.max_radius_mm:10.4f} mm  (diameter {2 * e.max_radius_mm:.4f} mm)")
