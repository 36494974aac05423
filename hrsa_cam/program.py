"""RS274NGC joint programs: blocks from a timed trajectory, the writer and a strict parser.

The format is documented in ``docs/program-format.md``. In short: ``%``; header comments
``(hrsa key = value)``; ``G21 G90 G93``; a ``G0`` to the start pose; one ``G1`` per timed point
with axis words ``X Y Z A B C`` = ``qd1 qb1 qd2 qb2 qd3 qb3`` in degrees and ``F`` = 1/duration
in minutes (inverse time), each with its target in a trailing comment; ``G4`` dwells; ``M2``;
a footer comment with the SHA-256 of everything before it; ``%``.

The controller is to interpolate linearly in the bending vector ``w`` between blocks (tendon
displacements are linear in ``w``). :mod:`hrsa_cam.blocks` places the blocks so that under that
model the tool tip stays within the path tolerance of the straight segment between consecutive
block targets; this module formats them, writes the file and reads it back.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import kinematics as kin
from .blocks import CHORD_FRACTIONS, BlockRows, chord_deviation, place_blocks
from .constants import AXIS_LETTERS, JOINT_NAMES
from .exceptions import InputError, ProgramError
from .io import atomic_write_text
from .kinds import DWELL
from .progress import ProgressFn
from .robot import Robot
from .timing import Trajectory

__all__ = [
    "CHORD_FRACTIONS",
    "FORMAT_VERSION",
    "Blocks",
    "ExportResult",
    "Issue",
    "PointTiming",
    "Program",
    "chord_deviation",
    "export_trajectory",
    "format_program",
    "parse_program",
    "read_program",
    "write_program",
    "write_tendons",
]

FORMAT_VERSION = 1
#: Header tolerances when the trajectory's ``meta`` has none: position (mm) and axis (rad).
DEFAULT_POSITION_MM = 0.01
DEFAULT_AXIS_RAD = math.radians(0.5)
MAX_LINE = 255
INTERPOLATION = "linear-in-bending-vector"
AXES = " ".join(f"{a}={j}" for a, j in zip(AXIS_LETTERS, JOINT_NAMES, strict=True))
#: Decimals: axis words (deg), F (1/min), positions (mm), axis components, times (s).
AXIS_DECIMALS = 6
F_DECIMALS = 6
POS_DECIMALS = 6
DIR_DECIMALS = 9
TIME_DECIMALS = 6


def _num(x: float, decimals: int) -> str:
    s = f"{x:.{decimals}f}"
    return s[1:] if s.startswith("-") and float(s) == 0.0 else s


def _nums(a: np.ndarray, decimals: int, sep: str = " ") -> str:
    return sep.join(_num(float(x), decimals) for x in np.ravel(a))


def _exact(a: np.ndarray) -> str:
    """Floats that read back bit for bit (shortest round-trip repr is deterministic)."""
    return " ".join(repr(float(x)) for x in np.ravel(a))


def tool_version() -> str:
    """``hrsa_cam.__version__``, else the installed distribution's version."""
    try:
        from . import __version__

        return str(__version__)
    except ImportError:
        return importlib.metadata.version("hrsa-cam")


# --------------------------------------------------------------------------- the joints


def _fold(w: np.ndarray) -> np.ndarray:
    """Joints of block bending vectors, folded, with ``qd`` carried through straight sections
    and the ``+-90`` edge from the block before (the only places where it is ambiguous)."""
    q = kin.from_bending_vector(w)
    theta = np.hypot(w[:, 0::2], w[:, 1::2])

    def carry_straight() -> None:
        # A straight section keeps the last bent block's direction (0 before any).
        idx = np.arange(len(q))[:, None]
        last = np.maximum.accumulate(np.where(theta > 0, idx, -1), axis=0)
        qd = q[:, 0::2]
        q[:, 0::2] = np.where(
            theta > 0, qd, np.where(last >= 0, qd[np.maximum(last, 0), np.arange(3)], 0.0)
        )

    carry_straight()
    edge = np.isclose(np.abs(q[:, 0::2]), np.pi / 2, rtol=0, atol=1e-12) & (theta > 0)
    rows = np.flatnonzero(edge.any(axis=1))
    for k in rows[rows > 0]:  # rare: exactly on the edge, keep the previous block's side
        q[k] = kin.from_bending_vector(w[k], reference=q[k - 1])
    if len(rows):
        carry_straight()
    return q


# --------------------------------------------------------------------------- the text


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)) or "_"


def _header_lines(traj: Trajectory, n_blocks: int, meta: dict[str, Any]) -> list[str]:
    """The ``(hrsa key = value)`` header comments: format, job, robot, tolerances, operations,
    block count and cycle times."""
    robot = traj.robot
    lines: list[str] = []

    def h(key: str, value: str) -> None:
        lines.append(f"(hrsa {key} = {value})")

    h("format", f"hrsa-program {FORMAT_VERSION}")
    h("job.name", _safe(meta.get("job_name", "unnamed")))
    h("job.sha256", str(meta.get("job_sha256", "none")))
    h("tool.version", tool_version())
    h("units", "mm rad s; axis words deg; F inverse time 1/min")
    h("axes", AXES)
    h("interpolation", INTERPOLATION)
    h("robot.lengths_mm", _exact(robot.lengths))
    for r in range(4):
        h(f"robot.base.row{r}", _exact(robot.base[r]))
    for r in range(4):
        h(f"robot.tool.row{r}", _exact(robot.tool[r]))
    h("robot.joint_lo_rad", _exact(robot.joint_limits[:, 0]))
    h("robot.joint_hi_rad", _exact(robot.joint_limits[:, 1]))
    h("robot.body_radius_mm", _exact(robot.body_radius))
    h("robot.vel_limit_rad_s", _exact(robot.vel_limit))
    h("robot.acc_limit_rad_s2", _exact(robot.acc_limit))
    h("robot.jerk_limit_rad_s3", _exact(robot.jerk_limit))
    h("tolerance.position_mm", repr(float(meta.get("position_mm", DEFAULT_POSITION_MM))))
    h("tolerance.axis_rad", repr(float(meta.get("axis_rad", DEFAULT_AXIS_RAD))))
    h("tolerance.path_mm", repr(float(meta["path_mm"])))
    for k, o in enumerate(traj.operations):
        h(
            f"operation.{k}",
            f"name={_safe(o.name)} type={_safe(o.type)} strategy={_safe(o.strategy)} "
            f"feed_mm_s={o.feed_mm_s!r} position_mm={o.position_tol_mm!r} points={len(o.q)} "
            f"touching={int(o.touching)}",
        )
    h("blocks", str(n_blocks))
    h("cycle_time_s", _num(traj.duration, TIME_DECIMALS))
    h("feed_limited_time_s", _num(traj.feed_limited_time_s, TIME_DECIMALS))
    return lines


def _block_lines(rows: BlockRows, q: np.ndarray) -> list[str]:
    """One ``N.. G0/G1/G4`` line per placed block, with joints ``q (M, 6)`` rad (folded) and
    its target comment."""
    t = rows.cat("t")
    op, point, kind = rows.cat("op"), rows.cat("point"), rows.cat("kind")
    pos, axis, ax_tol = rows.cat("pos"), rows.cat("axis"), rows.cat("axis_tol")
    axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    q_deg = np.rad2deg(q)
    sr = rows.cat("sr")
    sr_text = ["" if np.isnan(r[0]) else f" sr={_nums(r, POS_DECIMALS, ',')}" for r in sr]
    dur = np.diff(t, prepend=0.0)
    lines = []
    for k in range(len(t)):
        target = (
            f"(t={_num(t[k], TIME_DECIMALS)} o={op[k]} i={point[k]} k={kind[k]} "
            f"p={_nums(pos[k], POS_DECIMALS, ',')} a={_nums(axis[k], DIR_DECIMALS, ',')} "
            f"ta={_num(np.rad2deg(ax_tol[k]), 6)}{sr_text[k]})"
        )
        words = " ".join(
            f"{a}{_num(v, AXIS_DECIMALS)}" for a, v in zip(AXIS_LETTERS, q_deg[k], strict=True)
        )
        if k == 0:
            lines.append(f"N{k + 1} G0 {words} {target}")
        elif kind[k] == DWELL:
            lines.append(f"N{k + 1} G4 P{_num(dur[k], TIME_DECIMALS)} {target}")
        else:
            lines.append(f"N{k + 1} G1 {words} F{_num(60.0 / dur[k], F_DECIMALS)} {target}")
    return lines


def format_program(
    traj: Trajectory, rows: BlockRows, meta: dict[str, Any]
) -> tuple[str, np.ndarray]:
    """The program text for placed blocks (:func:`hrsa_cam.blocks.place_blocks`).

    Returns:
        ``(text, q_blocks)``: the whole file, and the ``(M, 6)`` folded joints of the blocks.

    Raises:
        InputError: a line would be longer than ``MAX_LINE`` characters.
    """
    q = _fold(rows.cat("w"))
    lines = ["%", *_header_lines(traj, len(q), meta), "G21 G90 G93", *_block_lines(rows, q)]
    lines.append("M2")
    body = "\n".join(lines) + "\n"
    digest = hashlib.sha256(body.encode()).hexdigest()
    text = body + f"(hrsa body.sha256 = {digest})\n%\n"
    too_long = [i + 1 for i, ln in enumerate(lines) if len(ln) > MAX_LINE]
    if too_long:
        raise InputError(
            f"line {too_long[0]} would be longer than {MAX_LINE} characters", where="program"
        )
    return text, q


# --------------------------------------------------------------------------- export


@dataclass(frozen=True)
class PointTiming:
    """Per tool-path point of one operation, for the report.

    Attributes:
        time_s: ``(N,)`` time the point is reached, s.
        deviation_mm: ``(N,)`` largest tip deviation between blocks from this point to the next
            (linear-in-``w`` model, against the intended path), mm.
        velocity_use: ``(N, 6)`` ``|w_dot| / vel_limit`` per bending-vector component.
    """

    time_s: np.ndarray
    deviation_mm: np.ndarray
    velocity_use: np.ndarray


@dataclass(frozen=True, eq=False)
class ExportResult:
    """What :func:`write_program` made: the program text, the parsed program, the trajectory,
    per-point timing and summary figures (``cycle_time_s``, ``feed_limited_time_s``, ...)."""

    text: str
    program: Program
    trajectory: Trajectory
    points: tuple[PointTiming, ...]
    summary: dict


def export_trajectory(
    traj: Trajectory, *, meta: dict | None = None, progress: ProgressFn | None = None
) -> ExportResult:
    """Place blocks on a timed trajectory and format the program (nothing is written).

    ``meta`` (default ``traj.meta``): ``job_name``, ``job_sha256``, ``position_mm``,
    ``axis_rad``, ``path_mm`` (required).
    """
    meta = {**traj.meta, **(meta or {})}
    if "path_mm" not in meta or not float(meta["path_mm"]) > 0:
        raise InputError("a path tolerance > 0 mm is needed to place blocks", where="path_mm")
    path_mm = float(meta["path_mm"])
    axis_rad = float(meta.get("axis_rad", DEFAULT_AXIS_RAD))
    if progress:
        progress(0, 2, "placing blocks")
    rows = place_blocks(traj, path_mm, axis_rad)
    text, _ = format_program(traj, rows, meta)
    if progress:
        progress(1, 2, "checking the text")
    program = parse_program(text)
    t, dev, op = rows.cat("t"), rows.cat("dev"), rows.cat("op")
    use = traj.velocity_use()
    points = []
    for k, pt in enumerate(traj.point_times):
        d = np.zeros(len(pt))
        mine = np.flatnonzero(op == k)
        if len(pt) and len(mine):
            # The interval ending at block j starts at the block before it.
            starts = t[np.maximum(mine - 1, 0)]
            owner = np.clip(np.searchsorted(pt, starts, side="right") - 1, 0, len(pt) - 1)
            np.maximum.at(d, owner, dev[mine])
        points.append(PointTiming(pt, d, use[k]))
    # Velocity use over the whole program (moves included), at the block times.
    all_use = np.abs(traj.evaluate(t)[1]) / traj.robot.vel_limit
    summary = {
        "blocks": len(t),
        "cycle_time_s": round(traj.duration, TIME_DECIMALS),
        "feed_limited_time_s": round(traj.feed_limited_time_s, TIME_DECIMALS),
        "feed_ratio": round(traj.feed_limited_time_s / traj.duration, 6) if traj.duration else 1.0,
        "max_block_deviation_mm": round(float(dev.max()) if len(dev) else 0.0, 9),
        "max_velocity_use": round(float(all_use.max()) if all_use.size else 0.0, 6),
    }
    if progress:
        progress(2, 2, "done")
    return ExportResult(text, program, traj, tuple(points), summary)


def write_program(
    path: str | os.PathLike,
    traj: Trajectory,
    *,
    meta: dict | None = None,
    progress: ProgressFn | None = None,
) -> ExportResult:
    """Place blocks on a timed trajectory and write the program atomically.

    Args:
        path: the ``.ngc`` file.
        traj: the timed trajectory (:func:`hrsa_cam.pipeline.trajectory_from_plan` times a
            plan).
        meta: header values overriding the trajectory's (see :func:`export_trajectory`).
    """
    result = export_trajectory(traj, meta=meta, progress=progress)
    atomic_write_text(path, result.text)
    return result


def write_tendons(
    path: str | os.PathLike, program: Program, layout: kin.TendonLayout | None = None
) -> None:
    """The program's timed trajectory in actuator space, as CSV: one row per block.

    Columns ``t_s`` and ``s<k>_t<i>_mm`` (tendon ``i`` of section ``k``, length change from the
    straight pose, mm). Written atomically, fixed 6 decimals.
    """
    w = kin.to_bending_vector(program.blocks.q)
    d = kin.tendon_displacements(w, layout)  # (M, 3, m)
    m = d.shape[-1]
    head = ["t_s"] + [f"s{k + 1}_t{i + 1}_mm" for k in range(3) for i in range(m)]
    t = program.blocks.times
    flat = d.reshape(len(w), -1)
    out = [",".join(head)]
    out += [_num(t[j], TIME_DECIMALS) + "," + _nums(flat[j], 6, ",") for j in range(len(w))]
    atomic_write_text(path, "\n".join(out) + "\n")


# --------------------------------------------------------------------------- parsing

_NUM = r"-?\d+\.\d+"
_AX = r"-?\d+\.\d{6}"
_TARGET = (
    rf"\(t=({_NUM}) o=(\d+) i=(-?\d+) k=([A-Z]) p=({_NUM}),({_NUM}),({_NUM}) "
    rf"a=({_NUM}),({_NUM}),({_NUM}) ta=({_NUM})(?: sr=({_NUM}),({_NUM}))?\)"
)
_AXES = rf"X({_AX}) Y({_AX}) Z({_AX}) A({_AX}) B({_AX}) C({_AX})"
_RE_G1 = re.compile(rf"N(\d+) G([01]) {_AXES}(?: F({_NUM}))? {_TARGET}")
_RE_G4 = re.compile(rf"N(\d+) G4 P({_NUM}) {_TARGET}")
_RE_HEADER = re.compile(r"\(hrsa ([a-z0-9_.]+) = ([^()]*)\)")
_RE_FOOTER = re.compile(r"\(hrsa body\.sha256 = ([0-9a-f]{64})\)")
_REQUIRED = (
    "format",
    "job.name",
    "job.sha256",
    "tool.version",
    "interpolation",
    "robot.lengths_mm",
    "robot.joint_lo_rad",
    "robot.joint_hi_rad",
    "robot.body_radius_mm",
    "robot.vel_limit_rad_s",
    "robot.acc_limit_rad_s2",
    "robot.jerk_limit_rad_s3",
    "tolerance.position_mm",
    "tolerance.axis_rad",
    "tolerance.path_mm",
    "blocks",
    "cycle_time_s",
    "feed_limited_time_s",
)


@dataclass(frozen=True)
class Issue:
    """A problem found in a program: 1-based ``line``, ``check`` name, one-line ``message``."""

    line: int
    check: str
    message: str


@dataclass(frozen=True, eq=False)
class Blocks:
    """The parsed blocks, ``M`` of them, as arrays.

    Attributes:
        line: ``(M,)`` 1-based line numbers. number: ``(M,)`` N words.
        code: ``(M,)`` 0 (G0), 1 (G1), 4 (G4 dwell).
        q: ``(M, 6)`` joints, rad (a dwell repeats the block before).
        duration: ``(M,)`` s (0 for the G0). times: ``(M,)`` cumulative durations, s.
        recorded_t: ``(M,)`` the ``t=`` of each target comment, s.
        op, point: ``(M,)`` operation and tool-path point the block serves (-1: interpolated).
        kind: ``(M,)`` kind letters. target_pos: ``(M, 3)`` mm. target_axis: ``(M, 3)``.
        axis_tol: ``(M,)`` rad.
        standoff_range: ``(M, 2)`` mm for aim blocks (kinds ``S``, ``D``), NaN elsewhere.
    """

    line: np.ndarray
    number: np.ndarray
    code: np.ndarray
    q: np.ndarray
    duration: np.ndarray
    times: np.ndarray
    recorded_t: np.ndarray
    op: np.ndarray
    point: np.ndarray
    kind: np.ndarray
    target_pos: np.ndarray
    target_axis: np.ndarray
    axis_tol: np.ndarray
    standoff_range: np.ndarray

    def __len__(self) -> int:
        return len(self.line)


@dataclass(frozen=True, eq=False)
class Program:
    """A parsed program. Parsing stops only at what makes the file unusable (raised as
    :class:`~hrsa_cam.exceptions.ProgramError`); everything else is an :class:`Issue`.

    Attributes:
        file: where it came from, or None. n_lines: lines in the file.
        header: raw ``key -> value`` of the header comments.
        robot: the robot rebuilt from the header. tolerances: ``position_mm``, ``axis_rad``,
            ``path_mm``. operations: per operation, its header fields (strings; numbers parsed
            for ``feed_mm_s``, ``position_mm``, ``points``).
        blocks: :class:`Blocks`. checksum_recorded / checksum_computed: hex SHA-256 of the body.
        issues: syntax and structure problems, in line order.
    """

    file: str | None
    n_lines: int
    header: dict[str, str]
    robot: Robot
    tolerances: dict[str, float]
    operations: tuple[dict, ...]
    blocks: Blocks
    checksum_recorded: str | None
    checksum_computed: str | None
    issues: tuple[Issue, ...]

    @property
    def declared_blocks(self) -> int:
        return int(self.header["blocks"])

    @property
    def cycle_time_s(self) -> float:
        return float(self.header["cycle_time_s"])

    @property
    def feed_limited_time_s(self) -> float:
        return float(self.header["feed_limited_time_s"])


def _floats(header: dict[str, str], key: str, n: int, file: str | None, line: int) -> np.ndarray:
    try:
        arr = np.array([float(x) for x in header[key].split()])
    except ValueError:
        raise ProgramError(f"header {key}: expected {n} numbers", file=file, line=line) from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ProgramError(f"header {key}: expected {n} finite numbers", file=file, line=line)
    return arr


def parse_program(text: str, file: str | None = None) -> Program:
    """Parse program text strictly (see ``docs/program-format.md``).

    Raises:
        ProgramError: not a program of this format (first line not ``%``, no ``hrsa format``
            header, a required header key missing or malformed).
    """
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if not lines or lines[0].strip() != "%":
        raise ProgramError("not an hrsa program: the first line is not '%'", file=file, line=1)
    issues: list[Issue] = []
    header = _parse_header(lines, file, issues)
    robot, tolerances = _parse_robot(header, file)
    operations = _parse_operations(header, file)
    body = _parse_body(lines, header.end, issues)
    return Program(
        file=file,
        n_lines=len(lines),
        header=header.values,
        robot=robot,
        tolerances=tolerances,
        operations=operations,
        blocks=body.blocks,
        checksum_recorded=body.footer,
        checksum_computed=body.computed,
        issues=tuple(sorted(issues, key=lambda x: x.line)),
    )


@dataclass(frozen=True)
class _Header:
    """The header comments: ``values[key]``, the 1-based ``lines[key]`` it is on, and ``end``,
    the 0-based index of the first line after the header."""

    values: dict[str, str]
    lines: dict[str, int]
    end: int

    def line(self, key: str) -> int:
        """The line of ``key``, or the first line after the header if it is not there."""
        return self.lines.get(key, self.end)


def _parse_header(lines: list[str], file: str | None, issues: list[Issue]) -> _Header:
    """The ``(hrsa key = value)`` comments after the opening ``%``: format, required keys and
    the supported interpolation and axes; malformed comments are issues."""
    values: dict[str, str] = {}
    where: dict[str, int] = {}
    i = 1
    while i < len(lines) and lines[i].startswith("(hrsa ") and not _RE_FOOTER.fullmatch(lines[i]):
        m = _RE_HEADER.fullmatch(lines[i])
        if not m:
            issues.append(Issue(i + 1, "syntax", "malformed header comment"))
        else:
            values[m.group(1)] = m.group(2).strip()
            where[m.group(1)] = i + 1
        i += 1
    if values.get("format") != f"hrsa-program {FORMAT_VERSION}":
        raise ProgramError(
            f"not an hrsa program: no '(hrsa format = hrsa-program {FORMAT_VERSION})' header",
            file=file,
            line=2,
        )
    missing = [k for k in _REQUIRED if k not in values]
    if missing:
        raise ProgramError(f"header key {missing[0]!r} is missing", file=file, line=i + 1)
    for key, want in (("interpolation", INTERPOLATION), ("axes", AXES)):
        if key in values and values[key] != want:
            raise ProgramError(
                f"header {key}: only {want!r} is supported, got {values[key]!r}",
                file=file,
                line=where[key],
            )
    return _Header(values, where, i)


def _parse_robot(header: _Header, file: str | None) -> tuple[Robot, dict[str, float]]:
    """The robot and the tolerances the header records; checks the numeric header keys."""

    def get(key: str, n: int) -> np.ndarray:
        return _floats(header.values, key, n, file, header.line(key))

    try:
        robot = Robot(
            lengths=get("robot.lengths_mm", 3),
            joint_limits=np.stack([get("robot.joint_lo_rad", 6), get("robot.joint_hi_rad", 6)], 1),
            base=np.stack([get(f"robot.base.row{r}", 4) for r in range(4)]),
            tool=np.stack([get(f"robot.tool.row{r}", 4) for r in range(4)]),
            body_radius=get("robot.body_radius_mm", 3),
            vel_limit=get("robot.vel_limit_rad_s", 6),
            acc_limit=get("robot.acc_limit_rad_s2", 6),
            jerk_limit=get("robot.jerk_limit_rad_s3", 6),
        )
        tolerances = {k: float(get(f"tolerance.{k}", 1)[0]) for k in ("position_mm", "axis_rad")}
        tolerances["path_mm"] = float(get("tolerance.path_mm", 1)[0])
        for key in ("cycle_time_s", "feed_limited_time_s"):
            get(key, 1)
        if not re.fullmatch(r"\d+", header.values["blocks"]):
            raise ProgramError(
                f"header blocks: expected a whole number, got {header.values['blocks']!r}",
                file=file,
                line=header.lines["blocks"],
            )
    except ProgramError:
        raise
    except (KeyError, InputError) as exc:
        raise ProgramError(f"header: {exc}", file=file, line=header.end) from None
    return robot, tolerances


def _parse_operations(header: _Header, file: str | None) -> tuple[dict[str, Any], ...]:
    """``operation.0``, ``operation.1``, ... of the header: ``key=value`` fields, with
    ``feed_mm_s``, ``position_mm`` (float), ``points`` (int) and ``touching`` (bool) parsed."""
    operations = []
    for k in range(len(header.values)):
        raw = header.values.get(f"operation.{k}")
        if raw is None:
            break
        fields: dict[str, Any] = dict(kv.split("=", 1) for kv in raw.split() if "=" in kv)
        try:
            fields["feed_mm_s"] = float(fields["feed_mm_s"])
            fields["position_mm"] = float(fields["position_mm"])
            fields["points"] = int(fields["points"])
            fields["touching"] = fields.get("touching", "1") == "1"
        except (KeyError, ValueError):
            raise ProgramError(
                f"header operation.{k}: expected name, type, strategy, feed_mm_s, "
                "position_mm, points",
                file=file,
                line=header.lines[f"operation.{k}"],
            ) from None
        operations.append(fields)
    if not operations:
        raise ProgramError("header: no operation.0", file=file, line=header.end + 1)
    return tuple(operations)


@dataclass(frozen=True)
class _Block:
    """One parsed block line: N word, G code (0, 1, 4), joints ``(6,)`` rad, duration s, and
    the target comment's fields as strings (``t o i k p p p a a a ta sr sr``, ``sr`` or None)."""

    number: int
    code: int
    q: np.ndarray
    duration: float
    target: tuple[str | None, ...]


def _parse_block(ln: str, lno: int, q_prev: np.ndarray, issues: list[Issue]) -> _Block | None:
    """A ``G0``/``G1``/``G4`` block line, or None (with an issue) if it is not one."""
    if len(ln) > MAX_LINE:
        issues.append(Issue(lno, "syntax", f"longer than {MAX_LINE} characters"))
    m = _RE_G1.fullmatch(ln)
    if m:
        g = m.groups()
        code = int(g[1])
        if (code == 1) != (g[8] is not None):
            issues.append(Issue(lno, "syntax", "G1 needs an F word and G0 has none"))
            return None
        q = np.deg2rad(np.array([float(x) for x in g[2:8]]))
        f = float(g[8]) if g[8] is not None else 0.0
        if code == 1 and not f > 0:
            issues.append(Issue(lno, "syntax", f"F must be > 0, got {g[8]}"))
            return None
        return _Block(int(g[0]), code, q, 60.0 / f if code == 1 else 0.0, g[9:])
    m = _RE_G4.fullmatch(ln)
    if not m:
        shown = ln if len(ln) <= 60 else ln[:57] + "..."
        issues.append(Issue(lno, "syntax", f"not a block of this format: {shown!r}"))
        return None
    g = m.groups()
    return _Block(int(g[0]), 4, q_prev, float(g[1]), g[2:])


@dataclass(frozen=True)
class _Body:
    """The blocks, the footer's recorded SHA-256 and the one computed from the text (or None
    without a footer)."""

    blocks: Blocks
    footer: str | None
    computed: str | None


def _parse_body(lines: list[str], start: int, issues: list[Issue]) -> _Body:
    """The lines from ``start`` (0-based) on: setup, blocks, ``M2``, footer, closing ``%``;
    what is out of place or missing is an issue."""
    blocks: list[tuple[int, _Block]] = []
    setup_seen = end_seen = closed = False
    footer: str | None = None
    footer_line: int | None = None
    q_prev = np.zeros(6)
    for j in range(start, len(lines)):
        ln, lno = lines[j], j + 1
        if closed:
            issues.append(Issue(lno, "structure", "text after the closing '%'"))
            break
        if footer is not None:
            if ln == "%":
                closed = True
            else:
                issues.append(Issue(lno, "structure", "expected the closing '%' after the footer"))
            continue
        if ln == "G21 G90 G93":
            if setup_seen or blocks:
                issues.append(Issue(lno, "structure", "G21 G90 G93 again"))
            setup_seen = True
            continue
        if ln == "M2":
            end_seen = True
            continue
        m = _RE_FOOTER.fullmatch(ln)
        if m:
            footer, footer_line = m.group(1), lno
            if not end_seen:
                issues.append(Issue(lno, "structure", "footer before M2"))
            continue
        if end_seen:
            issues.append(Issue(lno, "structure", "block after M2"))
            continue
        block = _parse_block(ln, lno, q_prev, issues)
        if block is None:
            continue
        if not setup_seen:
            issues.append(Issue(lno, "structure", "block before G21 G90 G93"))
            setup_seen = True
        q_prev = block.q
        blocks.append((lno, block))
    _check_ending(len(lines), end_seen, footer is not None, closed, issues)
    computed = None
    if footer_line is not None:
        body = "\n".join(lines[: footer_line - 1]) + "\n"
        computed = hashlib.sha256(body.encode()).hexdigest()
    return _Body(_blocks_from(blocks), footer, computed)


def _check_ending(
    last: int, end_seen: bool, has_footer: bool, closed: bool, issues: list[Issue]
) -> None:
    """Issues for a file that stops before its ``M2``, footer or closing ``%``."""
    if not end_seen:
        issues.append(Issue(last, "truncated", "the file ends without M2"))
    if not has_footer:
        issues.append(Issue(last, "truncated", "the file ends without the checksum footer"))
    elif not closed:
        issues.append(Issue(last, "truncated", "the file ends without the closing '%'"))


def _blocks_from(parsed: list[tuple[int, _Block]]) -> Blocks:
    """:class:`Blocks` of ``(line, block)`` pairs, their target fields parsed."""
    n = len(parsed)
    tg = [b.target for _, b in parsed]
    dur = np.array([b.duration for _, b in parsed], float)

    def num(x: str | None) -> float:
        return float(x) if x is not None else math.nan

    def whole(x: str | None) -> int:
        return int(x) if x is not None else -1

    return Blocks(
        line=np.array([lno for lno, _ in parsed], int),
        number=np.array([b.number for _, b in parsed], int),
        code=np.array([b.code for _, b in parsed], np.int8),
        q=np.array([b.q for _, b in parsed], float).reshape(n, 6),
        duration=dur,
        times=np.cumsum(dur),
        recorded_t=np.array([num(x[0]) for x in tg]),
        op=np.array([whole(x[1]) for x in tg], int),
        point=np.array([whole(x[2]) for x in tg], int),
        kind=np.array([x[3] for x in tg], dtype="<U1"),
        target_pos=np.array([[num(v) for v in x[4:7]] for x in tg]).reshape(n, 3),
        target_axis=np.array([[num(v) for v in x[7:10]] for x in tg]).reshape(n, 3),
        axis_tol=np.deg2rad(np.array([num(x[10]) for x in tg])),
        standoff_range=np.array(
            [[np.nan, np.nan] if x[11] is None else [num(x[11]), num(x[12])] for x in tg]
        ).reshape(n, 2),
    )


def read_program(path: str | os.PathLike) -> Program:
    """Read and parse a program file (see :func:`parse_program`).

    Raises:
        ProgramError: missing, unreadable, not UTF-8 text, or not a program of this format.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ProgramError(f"cannot read: {exc.strerror or exc}", file=str(p)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ProgramError("not a text file (not UTF-8)", file=str(p)) from None
    if "\r" in text:
        text = text.replace("\r\n", "\n")
    return parse_program(text, file=str(p))
