"""``hrsa ik``: inverse kinematics of one pose or a file of poses."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import typer

from .. import ik
from .. import kinematics as kin
from ..exceptions import InputError, ShapeError
from ..robot import tool_frame
from . import command, err

#: Above this many targets the solve runs in chunks behind a progress bar.
_CHUNK = 2000
#: Largest target coordinate, mm: the arm reaches about 300 mm; 1e308 overflows the solver.
_MAX_COORD_MM = 1e6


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
    if np.abs(rows).max(initial=0.0) > _MAX_COORD_MM:
        bad = int(np.argwhere(np.abs(rows).max(axis=1) > _MAX_COORD_MM)[0, 0])
        raise InputError(
            f"row {bad + 1}: coordinates must be within +-{_MAX_COORD_MM:g} mm, got "
            f"{rows[bad][np.argmax(np.abs(rows[bad]))]:g}",
            where=where,
        )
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
    rows: list[list[float]] = []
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
    targets = _targets(pose, file)
    L = kin.check_lengths(_floats(lengths, "--lengths"))
    if L.max() > _MAX_COORD_MM:
        raise InputError(f"section lengths must be at most {_MAX_COORD_MM:g} mm", where="--lengths")
    hold = _hold(hold_deg)
    ik.check_targets(targets)  # bad input fails before any work

    def solve(T: np.ndarray) -> ik.IKResult:
        # task and method are checked by ik.solve itself (an InputError naming them).
        return ik.solve(
            T,
            dof,
            lengths=L,
            hold=hold,
            task=cast(ik.TaskName, task),
            method=cast(ik.Method, method),
            position_tol=position_tol,
            angle_tol=angle_tol,
        )

    out = _Solved.join(_solve_chunked(targets, solve))
    if as_json:
        head = {"dof": dof, "task": task, "method": method, "lengths_mm": L.tolist()}
        typer.echo(json.dumps(_json_report(out, head, task == "aim"), indent=2, sort_keys=True))
    else:
        for line in _text_report(out, task == "aim"):
            typer.echo(line)
    if not np.all(out.ok):
        err(f"{int((~out.ok).sum())} of {len(out.q)} targets not solved within tolerance")
        raise typer.Exit(1)


def _targets(pose: str | None, file: Path | None) -> np.ndarray:
    """The targets ``(N, 4, 4)`` from ``--pose`` or ``--file`` (exactly one of them)."""
    if (pose is None) == (file is None):
        raise InputError("give exactly one of --pose or --file", where="ik")
    if pose is not None:
        return _rows_to_poses(np.asarray([_floats(pose, "--pose")]), "--pose")
    assert file is not None
    return _load(file)


def _hold(hold_deg: str | None) -> np.ndarray | None:
    """``--hold-deg``: six joints in degrees -> ``(6,)`` rad, or None."""
    if hold_deg is None:
        return None
    h = _floats(hold_deg, "--hold-deg")
    if len(h) != 6:
        raise InputError(f"expected 6 joint values in degrees, got {len(h)}", where="--hold-deg")
    if not all(abs(x) <= 90 for x in h):  # also NaN
        raise InputError("joints must be within +-90 deg (the model's range)", where="--hold-deg")
    return np.deg2rad(h)


def _solve_chunked(
    targets: np.ndarray, solve: Callable[[np.ndarray], ik.IKResult]
) -> list[ik.IKResult]:
    """All targets at once, or above :data:`_CHUNK` in chunks behind a progress bar."""
    if len(targets) <= _CHUNK:
        return [solve(targets)]
    from rich.console import Console
    from rich.progress import Progress

    res = []
    # On stderr: stdout carries the results (and must stay clean for --json).
    with Progress(transient=True, console=Console(stderr=True)) as bar:
        job = bar.add_task("solving", total=len(targets))
        for a in range(0, len(targets), _CHUNK):
            res.append(solve(targets[a : a + _CHUNK]))
            bar.advance(job, len(res[-1].q))
    return res


@dataclass(frozen=True)
class _Solved:
    """The chunks' results joined: ``q (N, 6)`` rad, errors mm and rad, ``ok``, status names
    and standoffs ``(N,)``."""

    q: np.ndarray
    pos: np.ndarray
    ang: np.ndarray
    ok: np.ndarray
    names: list[str]
    standoff: np.ndarray

    @classmethod
    def join(cls, res: list[ik.IKResult]) -> _Solved:
        status = np.concatenate([r.status for r in res])
        return cls(
            q=np.concatenate([r.q for r in res]),
            pos=np.concatenate([r.position_error for r in res]),
            ang=np.concatenate([r.angle_error for r in res]),
            ok=np.concatenate([r.success for r in res]),
            names=[ik.IKStatus(int(s)).name for s in status],
            standoff=np.concatenate([r.standoff for r in res]),
        )


def _json_report(out: _Solved, head: dict[str, object], aim: bool) -> dict[str, object]:
    """The ``--json`` document: ``head``, the counts and one entry per target."""
    results = [
        {
            "q_rad": out.q[i].tolist(),
            "q_deg": np.rad2deg(out.q[i]).tolist(),
            "position_error_mm": float(out.pos[i]),
            "angle_error_rad": float(out.ang[i]),
            "success": bool(out.ok[i]),
            "status": out.names[i],
            **({"standoff_mm": float(out.standoff[i])} if aim else {}),
        }
        for i in range(len(out.q))
    ]
    return {**head, "solved": int(out.ok.sum()), "total": len(out.q), "results": results}


def _text_report(out: _Solved, aim: bool) -> list[str]:
    """The text table: a header line and one line per target."""
    lines = [
        "#   ok  status             pos_err_mm   angle_err_rad  q_deg (qd1 qb1 qd2 qb2 qd3 qb3)"
    ]
    for i in range(len(out.q)):
        qs = " ".join(f"{x:12.7f}" for x in np.rad2deg(out.q[i]))
        flag = "yes" if out.ok[i] else "NO"
        extra = f"  standoff {out.standoff[i]:.6f} mm" if aim else ""
        pos, ang = out.pos[i], out.ang[i]
        lines.append(f"{i:<4d}{flag:4s}{out.names[i]:18s} {pos:11.3e}  {ang:11.3e}  {qs}{extra}")
    return lines
