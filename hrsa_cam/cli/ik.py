"""``hrsa ik``: inverse kinematics of one pose or a file of poses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from .. import ik
from .. import kinematics as kin
from ..exceptions import InputError, ShapeError
from ..robot import tool_frame
from . import command, err

#: Above this many targets the solve runs in chunks behind a progress bar.
_CHUNK = 2000


def _floats(text: str, name: str) -> list[float]:
    try:
        return [float(t) for t in text.replace(",", " ").replace(";", " ").split()]
    except ValueError:
        raise InputError(f"expected numbers, got {text!r}", where=name) from None


def _rows_to_poses(rows: np.ndarray, where: str) -> np.ndarray:
    """``(N, 16)`` row-major poses, ``(N, 6)`` ``x, y, z, ax, ay, az`` (tip and tool axis) or
    ``(N, 3)`` points (identity rotation; for ``position`` and ``aim``) -> ``(N, 4, 4)``."""
    if rows.ndim == 3 and rows.shape[1:] == (4, 4):
        return rows
    if rows.ndim != 2 or rows.shape[1] not in (16, 6, 3):
        raise ShapeError(
            f"expected 16 numbers (a row-major 4x4 pose), 6 (x, y, z, ax, ay, az) or 3 "
            f"(x, y, z) per row, got shape {rows.shape}",
            where=where,
        )
    if not np.all(np.isfinite(rows)):
        bad = int(np.argwhere(~np.all(np.isfinite(rows), axis=1))[0, 0])
        raise InputError(f"row {bad + 1} holds NaN or inf", where=where)
    if rows.shape[1] == 16:
        return rows.reshape(-1, 4, 4)
    if rows.shape[1] == 3:
        out = np.tile(np.eye(4), (len(rows), 1, 1))
        out[:, :3, 3] = rows
        return out
    out = np.empty((len(rows), 4, 4))
    for i, r in enumerate(rows):
        try:
            out[i] = tool_frame(r[:3], r[3:])
        except InputError as exc:
            raise InputError(f"row {i + 1}: {exc}", where=where) from None
    return out


def _load(path: Path) -> np.ndarray:
    where = str(path)
    if not path.is_file():
        raise InputError("no such file", where=where)
    if path.suffix.lower() == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"not a readable .npy array ({exc})", where=where) from None
        return _rows_to_poses(np.asarray(arr, dtype=float), where)
    rows = []
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            try:
                vals = [float(t) for t in text.replace(",", " ").replace(";", " ").split()]
            except ValueError:
                if not rows:
                    continue  # a header line
                raise InputError(f"expected numbers, got {text!r}", where=f"{where}:{n}") from None
            if rows and len(vals) != len(rows[0]):
                raise InputError(
                    f"expected {len(rows[0])} numbers like the first row, got {len(vals)}",
                    where=f"{where}:{n}",
                )
            rows.append(vals)
    if not rows:
        raise InputError("no poses found", where=where)
    return _rows_to_poses(np.asarray(rows), where)


@command("ik")
def ik_cmd(
    pose: str | None = typer.Option(
        None,
        "--pose",
        help="One target: 16 numbers (row-major 4x4, mm); 6: x y z ax ay az (tip and axis, for "
        "--task axis); or 3: x y z (for --task position or aim).",
    ),
    file: Path | None = typer.Option(
        None,
        "--file",
        help="Targets: .csv (16, 6 or 3 numbers per row, as --pose; a header line is skipped) "
        "or .npy ((N,4,4), (N,16), (N,6), (N,3)).",
    ),
    dof: int = typer.Option(6, "--dof", help="2 (section 3), 4 (sections 2-3) or 6."),
    task: str = typer.Option("pose", "--task", help="pose, axis, position or aim."),
    method: str = typer.Option("exact", "--method", help="exact or paper (Eqs. 21-38)."),
    hold_deg: str | None = typer.Option(
        None, "--hold-deg", help="Six joints in degrees; the held ones stay there. Default 0."
    ),
    lengths: str = typer.Option("100,100,100", "--lengths", help="Section lengths a,b,c in mm."),
    position_tol: float = typer.Option(1e-6, "--position-tol", help="Success tolerance, mm."),
    angle_tol: float = typer.Option(1e-9, "--angle-tol", help="Success tolerance, rad."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Inverse kinematics: joints for end-effector targets in the stage-4 base frame.

    Errors come from an independent forward kinematics of the answer. Exit code 1 if any
    target is not solved within tolerance, 2 for unusable input.

    Examples: `hrsa ik --pose "1 0 0 0  0 1 0 0  0 0 1 300  0 0 0 1"`,
    `hrsa ik --pose "120 0 260 0.78 0 0.62" --task axis --json`,
    `hrsa ik --pose "0 40 330" --task aim --json`,
    `hrsa ik --file poses.csv --dof 4 --hold-deg "10,20,0,0,0,0"`.
    """
    if (pose is None) == (file is None):
        raise InputError("give exactly one of --pose or --file", where="ik")
    if pose is not None:
        targets = _rows_to_poses(np.asarray([_floats(pose, "--pose")]), "--pose")
    else:
        targets = _load(file)
    L = kin.check_lengths(_floats(lengths, "--lengths"))
    hold = None
    if hold_deg is not None:
        h = _floats(hold_deg, "--hold-deg")
        if len(h) != 6:
            raise InputError(
                f"expected 6 joint values in degrees, got {len(h)}", where="--hold-deg"
            )
        hold = np.deg2rad(h)
    kw = dict(
        lengths=L,
        hold=hold,
        task=task,
        method=method,
        position_tol=position_tol,
        angle_tol=angle_tol,
    )
    ik.check_targets(targets)  # bad input fails before any work
    if len(targets) <= _CHUNK:
        res = [ik.solve(targets, dof, **kw)]
    else:
        from rich.console import Console
        from rich.progress import Progress

        res = []
        # On stderr: stdout carries the results (and must stay clean for --json).
        with Progress(transient=True, console=Console(stderr=True)) as bar:
            job = bar.add_task("solving", total=len(targets))
            for a in range(0, len(targets), _CHUNK):
                res.append(ik.solve(targets[a : a + _CHUNK], dof, **kw))
                bar.advance(job, len(res[-1].q))
    q = np.concatenate([r.q for r in res])
    pos = np.concatenate([r.position_error for r in res])
    ang = np.concatenate([r.angle_error for r in res])
    ok = np.concatenate([r.success for r in res])
    status = np.concatenate([r.status for r in res])
    standoff = np.concatenate([r.standoff for r in res])
    names = [ik.IKStatus(int(s)).name for s in status]
    if as_json:
        out = {
            "dof": dof,
            "task": task,
            "method": method,
            "lengths_mm": L.tolist(),
            "solved": int(ok.sum()),
            "total": len(q),
            "results": [
                {
                    "q_rad": q[i].tolist(),
                    "q_deg": np.rad2deg(q[i]).tolist(),
                    "position_error_mm": float(pos[i]),
                    "angle_error_rad": float(ang[i]),
                    "success": bool(ok[i]),
                    "status": names[i],
                    **({"standoff_mm": float(standoff[i])} if task == "aim" else {}),
                }
                for i in range(len(q))
            ],
        }
        typer.echo(json.dumps(out, indent=2, sort_keys=True))
    else:
        typer.echo(
            "#   ok  status             pos_err_mm   angle_err_rad  q_deg (qd1 qb1 qd2 qb2 qd3 qb3)"
        )
        for i in range(len(q)):
            qs = " ".join(f"{x:12.7f}" for x in np.rad2deg(q[i]))
            flag = "yes" if ok[i] else "NO"
            extra = f"  standoff {standoff[i]:.6f} mm" if task == "aim" else ""
            typer.echo(
                f"{i:<4d}{flag:4s}{names[i]:18s} {pos[i]:11.3e}  {ang[i]:11.3e}  {qs}{extra}"
            )
    if not np.all(ok):
        err(f"{int((~ok).sum())} of {len(q)} targets not solved within tolerance")
        raise typer.Exit(1)
