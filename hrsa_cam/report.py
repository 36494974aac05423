"""The per-point CSV report and the summary JSON of a plan.

Both are text with fixed float formats and sorted JSON keys, so the same plan gives
byte-identical files (:func:`hrsa_cam.pipeline.write_outputs` writes them atomically). Degrees
appear here (the edge), in columns and keys named ``*_deg``.

The summary's keys are fixed (scripts and CI read them): ``job``, ``within_tolerance`` and
``operations: [{name, type, strategy_dof, points, max_position_error_mm, max_axis_error_deg,
min_clearance_mm, rejected}]``, and for the timed program ``cycle_time_s`` and
``feed_limited_time_s`` (``null`` when no program was made because points are unserved). Extra
keys (``sha256``, ``unserved``, ``warnings``, ``program``, per operation ``served`` and the
tolerances) only add to those. ``min_clearance_mm`` is ``null`` when nothing is kept out.

For ``inspect`` rows, ``target_*`` is the point looked at, ``position_error_mm`` the **aim
miss**: its distance from the tool-axis line (the line of sight), ``axis_error_deg`` the aim
angle, and ``standoff_mm`` the distance from the tip to the point along the axis. The tip may be
anywhere within the standoff range, so ``position_mm`` does not apply to inspection: the aim
angle (``axis_deg``) and the standoff range judge it, and the summary's ``tolerances`` of an
inspect operation have ``position_mm: null``; ``hrsa verify`` judges aim blocks the same way.

``clearance_mm`` is the smaller of ``pose_clearance_mm`` (at the point's joints) and
``move_clearance_mm`` (along the move that arrives at it, named in ``arriving_move``: ``link``,
``approach``, ``retract`` or ``station``); ``reason`` is the first failing check of a point that
is not ``ok``, and a ``collision`` with a clear pose was caused by that move. Unserved points'
figures are those of the best-effort joints.

One vocabulary for what was not checked: an empty CSV cell, ``null`` in the summary and "not
checked" in the table (a clearance with nothing kept out, a move that was not sampled); an
operation no strategy serves has ``strategy_dof`` empty / ``null`` / "none", and its unserved
points are counted the same way everywhere: ``points - served``.

The motion between points (:mod:`hrsa_cam.motion`): ``gouge_mm`` is the tool's smallest
margin from the part at the point, along the curve to the next point and on the move arriving
at it (negative: inside by that much; empty where not judged), ``chord_mm`` the largest
distance of the commanded tip from the chord to the next point of the pass, ``branch_switch``
whether the joints change branch on that step (left unmended), ``split`` whether the pass
ends at the point and starts again three points later at the same position on another branch
(a retract, link and approach between), ``inserted`` whether the point was inserted by the
planner (on a chord, or a split's points; not a point of the job's own tool path). The summary
counts them per operation (``min_gouge_mm``, ``max_chord_mm``, ``branch_switches``,
``splits``, ``inserted``), lists the motions that could not be mended in ``violations`` and
the splits in ``splits``.

``clearance_gained_mm`` is how much the arm's free motion (``confinement.clearance_goal_mm``:
the roll about the tool axis at 6 DoF) raised the point's ``pose_clearance_mm`` (0 where it
did not move the point; negative at a point of a window whose least clearance rose; empty
where it was not run); the summary's ``clearance_gain`` gives per operation the least pose
clearance before and after it (``min_clearance_mm`` is never lower for it either).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from .constants import JOINT_NAMES
from .kinds import PointKind
from .planner import REASONS, OperationPlan, Plan
from .program import ExportResult, PointTiming, fixed_strings
from .robot import Robot

__all__ = [
    "CSV_COLUMNS",
    "clearance_gain",
    "csv_chunks",
    "csv_text",
    "summary",
    "summary_json",
]

#: Bending-vector components, whose rates the time law limits.
BENDING_NAMES: tuple[str, ...] = ("u1", "v1", "u2", "v2", "u3", "v3")

#: Columns of the per-point CSV, in order.
CSV_COLUMNS: tuple[str, ...] = (
    "operation",
    "index",
    "kind",
    "pass",
    "target_x_mm",
    "target_y_mm",
    "target_z_mm",
    "target_axis_x",
    "target_axis_y",
    "target_axis_z",
    "achieved_x_mm",
    "achieved_y_mm",
    "achieved_z_mm",
    "achieved_axis_x",
    "achieved_axis_y",
    "achieved_axis_z",
    "position_error_mm",
    "axis_error_deg",
    "clearance_mm",
    "standoff_mm",
    "strategy_dof",
    "ok",
    "reason",
    *(f"{n}_deg" for n in JOINT_NAMES),
    "time_s",
    "block_deviation_mm",
    *(f"vel_use_{c}" for c in BENDING_NAMES),
    "pose_clearance_mm",
    "move_clearance_mm",
    "arriving_move",
    "gouge_mm",
    "chord_mm",
    "branch_switch",
    "split",
    "inserted",
    "clearance_gained_mm",
)

#: Names of the point-to-point move that arrives at a point, by the kinds of its two ends
#: (``""``: none arrives, the point follows the previous one along a pass).
MOVE_NAMES: dict[tuple[int, int], str] = {
    (PointKind.RETRACT, PointKind.APPROACH): "link",
    (PointKind.APPROACH, PointKind.CUT): "approach",
    (PointKind.CUT, PointKind.RETRACT): "retract",
    (PointKind.INSPECT, PointKind.INSPECT): "station",
}

#: Decimals of the float cells: mm (1 nm: far below any tolerance, stable across platforms),
#: unit-vector components and joints (deg), angles (deg), clearances (mm), velocity use, s.
_MM, _UNIT, _DEG, _CLEAR, _USE, _TIME = 6, 9, 6, 3, 4, 6
_KIND = {int(k): k.name.lower() for k in PointKind}


def arriving_moves(op: OperationPlan) -> list[str]:
    """``(N,)`` the name of the move that arrives at each point (:data:`MOVE_NAMES`): ``link``
    (retract to the next pass's approach), ``approach`` (onto the surface), ``retract``,
    ``station`` (inspection to inspection); ``""`` at the first point and along a pass."""
    tp = op.toolpath
    k, p = tp.kinds.astype(int), tp.passes
    out = [""] * len(k)
    for i in range(1, len(k)):
        pair = (int(k[i - 1]), int(k[i]))
        if pair == (PointKind.CUT, PointKind.CUT):
            out[i] = "" if p[i] == p[i - 1] else "link"
        else:
            out[i] = MOVE_NAMES.get(pair, "link")
    return out


#: Rows formatted per piece of the streamed CSV (:func:`csv_chunks`): bounds the strings held
#: at once (a row's 60 cells take about 3.5 KB as Python strings, its text about 400 bytes;
#: 10,000 rows a piece measured 59 MB of heap at the write) whatever the plan's length.
CHUNK_ROWS = 2_000


def _cells(x: np.ndarray, decimals: int, finite: bool = False) -> list[str]:
    """``(N,)`` floats as cells, a column at once (:func:`fixed_strings`): fixed ``decimals``,
    ``-0.000`` printed ``0.000`` (one number, one text), inf ``inf``/``-inf``, NaN (not
    judged) empty; with ``finite`` every non-finite value empty (a clearance not checked:
    nothing kept out, no move arrives, or not sampled; the summary's ``null``)."""
    x = np.asarray(x, dtype=float)
    out = fixed_strings(x, decimals)
    for i in np.flatnonzero(~np.isfinite(x) if finite else np.isnan(x)).tolist():
        out[i] = ""
    return out


def _flags(x: np.ndarray) -> list[str]:
    return ["1" if v else "0" for v in np.asarray(x).tolist()]


def _rows(op: OperationPlan, timing: PointTiming | None, robot: Robot) -> Iterator[str]:
    """The operation's rows as CSV text, :data:`CHUNK_ROWS` at a time: a column's cells are
    formatted at once (:func:`_cells`) and joined row by row. Only text cells can need CSV
    quoting (numbers have no comma, quote or LF): they are quoted once per distinct value."""
    tp = op.toolpath
    n = len(tp)
    standoff = op.standoff if op.standoff is not None else np.full(n, np.nan)
    reason = op.reason if op.reason is not None else np.where(op.ok, -1, 0)
    q_deg = np.degrees(robot.commanded_joints(op.q))
    pose = op.pose_clearance if op.pose_clearance is not None else op.clearance
    move = op.move_clearance if op.move_clearance is not None else np.full(n, np.inf)
    moves = arriving_moves(op)
    gouge, chord, flags = _motion_columns(op)
    gained = op.clearance_gained if op.clearance_gained is not None else np.full(n, np.nan)
    name = _csv_cell(op.name)
    strategy = _csv_cell("" if op.strategy_dof is None else str(op.strategy_dof))
    kinds = {k: _csv_cell(v) for k, v in _KIND.items()}
    reasons = [_csv_cell(r) for r in REASONS]
    named = {v: _csv_cell(v) for v in set(moves)}
    untimed = [""] * (2 + len(BENDING_NAMES))
    for lo in range(0, n, CHUNK_ROWS):
        hi = min(lo + CHUNK_ROWS, n)
        sl = slice(lo, hi)
        m = hi - lo
        fin = np.isfinite(move[sl]).tolist()
        arrived = [named[v] if f else "" for v, f in zip(moves[lo:hi], fin, strict=True)]
        if timing is None:
            timed = [[c] * m for c in untimed]
        else:
            timed = [_cells(timing.time_s[sl], _TIME), _cells(timing.deviation_mm[sl], _MM)]
            timed += [_cells(c, _USE) for c in timing.velocity_use[sl].T]
        cols = [
            [name] * m,
            [str(i) for i in range(lo, hi)],
            [kinds[k] for k in tp.kinds[sl].astype(int).tolist()],
            [str(int(v)) for v in tp.passes[sl].tolist()],
            *(_cells(c, _MM) for c in tp.positions[sl].T),
            *(_cells(c, _UNIT) for c in tp.axes[sl].T),
            *(_cells(c, _MM) for c in op.achieved[sl, :3, 3].T),
            *(_cells(c, _UNIT) for c in op.achieved[sl, :3, 2].T),
            _cells(op.position_error[sl], _MM),
            _cells(np.degrees(op.axis_error[sl]), _DEG),
            _cells(op.clearance[sl], _CLEAR, finite=True),
            _cells(standoff[sl], _MM),
            [strategy] * m,
            _flags(op.ok[sl]),
            ["" if r < 0 else reasons[int(r)] for r in reason[sl].tolist()],
            *(_cells(c, _UNIT) for c in q_deg[sl].T),
            *timed,
            _cells(pose[sl], _CLEAR, finite=True),
            _cells(move[sl], _CLEAR, finite=True),
            arrived,
            _cells(gouge[sl], _MM),
            _cells(chord[sl], _MM),
            *(_flags(f[sl]) for f in flags),
            _cells(gained[sl], _CLEAR),
        ]
        yield "".join(",".join(row) + "\n" for row in zip(*cols, strict=True))


def _motion_columns(op: OperationPlan) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Per point: gouge margin (mm; NaN where not judged), chord deviation to the next point
    (mm; NaN off passes) and the flags ``branch_switch, split, inserted``."""
    n = len(op.toolpath)
    nan, no = np.full(n, np.nan), np.zeros(n, dtype=bool)
    gouge = (
        nan
        if op.gouge_margin is None
        else np.where(np.isinf(op.gouge_margin), np.nan, op.gouge_margin)
    )
    chord = nan if op.chord_deviation is None else op.chord_deviation
    flags = [no if f is None else f for f in (op.branch_switch, op.split, op.inserted)]
    return gouge, chord, flags


def csv_chunks(plan: Plan, export: ExportResult | None = None) -> Iterator[str]:
    """The per-point report as CSV text (LF line ends), one row per tool-path point, in pieces
    of at most :data:`CHUNK_ROWS` rows (the header first): ``"".join`` of them is
    :func:`csv_text`.

    With the program's ``export``, each row also has the time the point is reached, the largest
    tip deviation between blocks from it to the next point (linear-in-bending-vector
    interpolation, against the intended path), and the velocity use ``|w_dot| / limit`` of each
    bending-vector component there. Without it those cells are empty. The joint columns are
    the commanded joints (the program's; the planner's actual ones on a calibrated arm differ).
    """
    yield ",".join(CSV_COLUMNS) + "\n"
    timings = export.points if export is not None else (None,) * len(plan.operations)
    for op, timing in zip(plan.operations, timings, strict=True):
        yield from _rows(op, timing, plan.job.robot)


def csv_text(plan: Plan, export: ExportResult | None = None) -> str:
    """The per-point report as CSV text, whole (see :func:`csv_chunks`)."""
    return "".join(csv_chunks(plan, export))


def _csv_cell(c: str) -> str:
    return f'"{c.replace(chr(34), chr(34) * 2)}"' if any(ch in c for ch in ',"\n') else c


def _num(x: float, digits: int = 6) -> float | None:
    """A JSON-safe rounded float (None for inf/NaN, which JSON cannot hold)."""
    if not math.isfinite(x):
        return None
    r = round(float(x), digits)
    return 0.0 if r == 0 else r


def min_clearance(op: OperationPlan) -> float | None:
    """The operation's least body clearance, mm (3 decimals), or None ("not checked") when no
    point had anything to be kept out of. Unserved points count too: their clearance is that of
    the best effort's joints."""
    c = op.clearance[np.isfinite(op.clearance)]
    return _num(float(c.min()), 3) if len(c) else None


def clearance_gain(op: OperationPlan) -> dict[str, Any] | None:
    """What the arm's free motion gained (``confinement.clearance_goal_mm``): the least
    clearance at the points' joints before and after it, mm (3 decimals), the points it
    changed and the most any gained; None when nothing is kept out or it was not run."""
    g = op.clearance_gained
    pose = op.pose_clearance if op.pose_clearance is not None else op.clearance
    fin = np.isfinite(pose)
    if g is None or not np.any(fin):
        return None
    return {
        "min_pose_clearance_before_mm": _num(float(np.min(pose[fin] - g[fin])), 3),
        "min_pose_clearance_after_mm": _num(float(np.min(pose[fin])), 3),
        "points": int(np.count_nonzero(g)),
        "max_gained_mm": _num(float(np.max(g)), 3),  # g is not empty: pose has a finite value
    }


def summary(plan: Plan, export: ExportResult | None = None) -> dict[str, Any]:
    """The summary as a JSON-ready dict (see the module docstring for its fixed keys).

    ``cycle_time_s`` and ``feed_limited_time_s`` come from the program's ``export`` (``None``
    when there is no program), and ``program`` holds its block count, feed ratio, largest
    deviation between blocks and largest velocity use.
    """
    ops = []
    for op in plan.operations:
        n = len(op.toolpath)
        tol = op.tolerances
        ops.append(
            {
                "name": op.name,
                "type": op.type,
                "strategy_dof": op.strategy_dof,
                "points": n,
                "served": int(np.count_nonzero(op.ok)),
                "max_position_error_mm": _num(op.position_error.max(), 9) if n else 0.0,
                "max_axis_error_deg": _num(math.degrees(op.axis_error.max()), 9) if n else 0.0,
                "min_clearance_mm": min_clearance(op),
                "rejected": {str(d): dict(c) for d, c in sorted(op.rejected.items())},
                "tolerances": {
                    # inspect: the tip may be anywhere in the standoff range along the line
                    # of sight; position_mm does not apply (the aim angle judges the miss).
                    "position_mm": None if op.type == "inspect" else _num(tol.position_mm, 9),
                    "axis_deg": _num(math.degrees(tol.axis_rad), 9),
                }
                if tol is not None
                else None,
                "dof_tried": list(op.dof_tried),
                **({"toolpath": op.toolpath.notes} if op.toolpath.notes else {}),
                **_motion_summary(op),
                "clearance_gain": clearance_gain(op),
            }
        )
    job = plan.job
    return {
        "job": job.name,
        "file": job.path.name,
        "sha256": job.sha256,
        "within_tolerance": bool(plan.within_tolerance),
        "operations": ops,
        "unserved": [{"operation": name, "index": i} for name, i in plan.unserved],
        "violations": list(plan.violations),
        "splits": list(plan.splits),
        "warnings": list(job.warnings)
        + [w for op in plan.operations for w in op.toolpath.warnings],
        "cycle_time_s": None if export is None else export.summary["cycle_time_s"],
        "feed_limited_time_s": None if export is None else export.summary["feed_limited_time_s"],
        "program": None if export is None else dict(sorted(export.summary.items())),
    }


def _motion_summary(op: OperationPlan) -> dict[str, Any]:
    """Per operation: the motion between points (smallest gouge margin and largest chord
    deviation, mm, ``None`` where not judged) and how the path was mended (counts)."""
    gouge, chord, flags = _motion_columns(op)
    return {
        "min_gouge_mm": _num(float(np.nanmin(gouge))) if np.any(~np.isnan(gouge)) else None,
        "max_chord_mm": _num(float(np.nanmax(chord))) if np.any(~np.isnan(chord)) else None,
        "branch_switches": int(np.count_nonzero(flags[0])),
        "splits": int(np.count_nonzero(flags[1])),
        "inserted": int(np.count_nonzero(flags[2])),
    }


def summary_json(plan: Plan, export: ExportResult | None = None) -> str:
    """The summary as JSON text: sorted keys, indent 2, trailing newline."""
    return json.dumps(summary(plan, export), sort_keys=True, indent=2, allow_nan=False) + "\n"
