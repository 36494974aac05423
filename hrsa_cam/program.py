"""RS274NGC programs: blocks from a timed trajectory, the writer and a strict parser.

The format is documented in ``docs/program-format.md``. In short: ``%``; header comments
``(hrsa key = value)``; ``G21 G90 G93`` (mm, absolute, inverse time); ``G64 P..`` (the
controller's blending tolerance, see :data:`BLEND_SHARE`); a ``G0`` to the start pose; one
``G1`` per timed point with axis words that are a linear image of the bending vector
(:mod:`hrsa_cam.axes`: by default ``X Y Z A B C = u1 v1 u2 v2 u3 v3`` in degrees) and ``F`` =
1/duration in minutes (inverse time), each with its target in a trailing comment; ``G4``
dwells; ``M2``; a footer comment with the SHA-256 of everything before it; ``%``.

A controller interpolates the words linearly between blocks, which is linear interpolation of
the bending vector ``w``: exactly the model under which :mod:`hrsa_cam.blocks` places the blocks
(the tip within the path tolerance of the straight segment between consecutive block targets).
This module formats them, writes the file and reads it back.
"""

from __future__ import annotations

import codecs
import functools
import hashlib
import importlib.metadata
import math
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, NamedTuple, cast

import numpy as np

from . import kinematics as kin
from . import parallel
from .axes import AxisSpace
from .blocks import CHORD_FRACTIONS, BlockRows, chord_deviation, place_blocks
from .exceptions import InputError, ProgramError
from .io import MAX_PROGRAM_BYTES, atomic_open, open_limited
from .kinds import DWELL
from .progress import ProgressFn
from .robot import Robot
from .timing import OperationPath, Trajectory

if TYPE_CHECKING:
    from .job import Job

__all__ = [
    "CALIBRATION_KEYS",
    "CHORD_FRACTIONS",
    "CHUNK_BLOCKS",
    "FORMAT_VERSION",
    "BlockTable",
    "Blocks",
    "ExportResult",
    "Issue",
    "OperationHeader",
    "PointTiming",
    "Program",
    "blend_tolerance",
    "chord_deviation",
    "export_trajectory",
    "fixed_strings",
    "format_program",
    "job_meta",
    "parse_chunks",
    "parse_program",
    "program_chunks",
    "read_program",
    "robot_header",
    "safe_name",
    "tendon_chunks",
    "unsigned_zeros",
    "write_program",
    "write_tendons",
]

FORMAT_VERSION = 2
#: Header tolerances when the trajectory's ``meta`` has none: position (mm) and axis (rad).
DEFAULT_POSITION_MM = 0.01
DEFAULT_AXIS_RAD = math.radians(0.5)
MAX_LINE = 255
#: What a G-code controller does between blocks: the words are linear in ``w``, so this is
#: linear interpolation of the bending vector (and of the tendons).
INTERPOLATION = "linear-in-axis-words"
#: The modal setup before the blocks: mm, absolute, inverse-time feed; then the blending mode.
SETUP = "G21 G90 G93"
#: Share of the tightest tolerance that the controller's blending may use: ``G64 P<p>`` with
#: ``p`` in word units such that the tip moves at most this share of the smaller of the path
#: tolerance and every operation's position tolerance (the blocks' own chords use at most
#: :data:`hrsa_cam.constants.CHORD_SAFETY` of the path tolerance). Blending is needed: in exact
#: path mode (``G61``) LinuxCNC stops at every block end that is not collinear with the next
#: (+11 % on fig8_line, +13 to +26 % on bore_inspect); LinuxCNC's default ``G64`` without ``P``
#: would cut corners by up to 0.0254 word units (~0.56 mm at the tip for degree words).
#: LinuxCNC 2.9 applies ``P`` to the X Y Z part of a blend only; the block placement bounds
#: the rest (:mod:`hrsa_cam.blocks`, ``docs/program-format.md`` *Blending*).
BLEND_SHARE = 0.25


def blend_tolerance(space: AxisSpace, robot: Robot, tolerance_mm: float) -> float:
    """``P`` of ``G64 P``: the word-space blending tolerance whose effect on the tip is at most
    :data:`BLEND_SHARE` ``x tolerance_mm`` (the bound of :meth:`AxisSpace.quant_mm`, per word
    unit), rounded down to 6 decimals, at least ``1e-6``."""
    per_unit = space.quant_mm(float(robot.lengths.sum())) / space.quant_word
    return max(math.floor(BLEND_SHARE * tolerance_mm / per_unit * 1e6) / 1e6, 1e-6)


#: Decimals: F (1/min), positions (mm), axis components, times (s); the axis words' are the
#: space's (:attr:`hrsa_cam.axes.AxisSpace.decimals`).
F_DECIMALS = 6
POS_DECIMALS = 6
DIR_DECIMALS = 9
TIME_DECIMALS = 6


def _num(x: float, decimals: int) -> str:
    s = f"{x:.{decimals}f}"
    return s[1:] if s.startswith("-") and float(s) == 0.0 else s


@functools.cache
def _zero_bound(decimals: int) -> float:
    """The largest float that prints as zero with ``decimals`` decimals (Python rounds the
    exact binary value, ties to even; found with that formatting itself, so exact)."""
    x = float(f"5e-{decimals + 1}")
    while float(f"{x:.{decimals}f}") != 0.0:
        x = math.nextafter(x, 0.0)
    while float(f"{math.nextafter(x, 1.0):.{decimals}f}") == 0.0:
        x = math.nextafter(x, 1.0)
    return x


def unsigned_zeros(a: np.ndarray, decimals: int) -> np.ndarray:
    """``a`` as floats, with every value that would print as ``-0.000..`` at ``decimals``
    decimals replaced by ``0.0``: ``"%.{decimals}f" % x`` of the result is :func:`_num` of
    ``x`` for every float (NaN and inf included), so whole arrays can be formatted at once."""
    a = np.asarray(a, dtype=float)
    return np.where(np.signbit(a) & (np.abs(a) <= _zero_bound(decimals)), 0.0, a)


def fixed_strings(a: np.ndarray, decimals: int) -> list[str]:
    """The values of ``a`` (raveled) as fixed-point text, ``decimals`` decimals, negative
    zero printed ``0.0..`` (as :func:`_num`; NaN ``nan``, inf ``inf``/``-inf``): one ``%``
    over the whole array, not a call per value."""
    v = unsigned_zeros(a, decimals).ravel()
    if not len(v):
        return []
    return ((f"%.{decimals}f\n" * len(v)) % tuple(v.tolist())).split("\n")[:-1]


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


# --------------------------------------------------------------------------- the text


def safe_name(name: str) -> str:
    """``name`` with every character outside ``[A-Za-z0-9_.-]`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)) or "_"


@dataclass(frozen=True)
class OperationHeader:
    """One operation's ``operation.K`` header fields: name, type, strategy (``2dof``, ``4dof``,
    ``6dof``, ``none``), feed (mm/s), position tolerance (mm), tool-path points, whether its
    cutting points touch the part, and the dwell at each inspection station (s)."""

    name: str
    type: str
    strategy: str
    feed_mm_s: float
    position_mm: float
    points: int
    touching: bool
    dwell_s: float

    @classmethod
    def from_path(cls, o: OperationPath) -> OperationHeader:
        return cls(
            o.name,
            o.type,
            o.strategy,
            float(o.feed_mm_s),
            float(o.position_tol_mm),
            len(o.q),
            bool(o.touching),
            float(o.dwell_s),
        )

    def fields(self) -> dict[str, str]:
        """The ``key=value`` fields, as written."""
        return {
            "name": safe_name(self.name),
            "type": safe_name(self.type),
            "strategy": safe_name(self.strategy),
            "feed_mm_s": repr(self.feed_mm_s),
            "position_mm": repr(self.position_mm),
            "points": str(self.points),
            "touching": str(int(self.touching)),
            "dwell_s": repr(self.dwell_s),
        }

    def text(self) -> str:
        return " ".join(f"{k}={v}" for k, v in self.fields().items())


def job_meta(job: Job) -> dict[str, Any]:
    """What the header records of a job beyond its robot: name, SHA-256, tolerances, tool."""
    return {
        "job_name": job.name,
        "job_sha256": job.sha256,
        "position_mm": job.tolerances.position_mm,
        "axis_rad": job.tolerances.axis_rad,
        "path_mm": job.tolerances.path_mm,
        "gouge_mm": job.tolerances.gouge_mm,
        "tool_type": job.spec.robot.tool.type,
        "tool_radius_mm": float(job.spec.robot.tool.radius_mm),
    }


#: The header keys of the arm's calibration (``Robot.bend_gain``, ``Robot.direction_offset``),
#: written only when it is not the identity, read as the identity when absent.
CALIBRATION_KEYS = ("robot.bend_gain", "robot.direction_offset_rad")


def robot_header(robot: Robot, meta: dict[str, Any], space: AxisSpace) -> dict[str, str]:
    """The header keys a job determines through its robot, tool and tolerances, as written
    (``meta``: ``position_mm``, ``axis_rad``, ``path_mm``, ``gouge_mm`` (if known),
    ``tool_type``, ``tool_radius_mm``).
    Rate limits are given on ``w`` (rad) and, as bounds, in the words' space (``axis.*``)."""
    h = {"robot.lengths_mm": _exact(robot.lengths)}
    h.update({f"robot.base.row{r}": _exact(robot.base[r]) for r in range(4)})
    h.update({f"robot.tool.row{r}": _exact(robot.tool[r]) for r in range(4)})
    h["robot.tool.type"] = safe_name(meta.get("tool_type", "unknown"))
    h["robot.tool.radius_mm"] = repr(float(meta.get("tool_radius_mm", 0.0)))
    h["robot.joint_lo_rad"] = _exact(robot.joint_limits[:, 0])
    h["robot.joint_hi_rad"] = _exact(robot.joint_limits[:, 1])
    h["robot.body_radius_mm"] = _exact(robot.body_radius)
    h["robot.vel_limit_rad_s"] = _exact(robot.vel_limit)
    h["robot.acc_limit_rad_s2"] = _exact(robot.acc_limit)
    h["robot.jerk_limit_rad_s3"] = _exact(robot.jerk_limit)
    if robot.is_calibrated:  # written only when calibrated: identity programs do not change
        h[CALIBRATION_KEYS[0]] = _exact(robot.bend_gain)
        h[CALIBRATION_KEYS[1]] = _exact(robot.direction_offset)
    h["axis.unit"] = space.unit
    h["axis.vel_limit"] = _exact(space.word_limits(robot.vel_limit))
    h["axis.acc_limit"] = _exact(space.word_limits(robot.acc_limit))
    h["axis.jerk_limit"] = _exact(space.word_limits(robot.jerk_limit))
    h.update(space.header())
    h["tolerance.position_mm"] = repr(float(meta.get("position_mm", DEFAULT_POSITION_MM)))
    h["tolerance.axis_rad"] = repr(float(meta.get("axis_rad", DEFAULT_AXIS_RAD)))
    h["tolerance.path_mm"] = repr(float(meta["path_mm"]))
    if "gouge_mm" in meta:
        h["tolerance.gouge_mm"] = repr(float(meta["gouge_mm"]))
    return h


def _header_lines(
    traj: Trajectory, n_blocks: int, meta: dict[str, Any], space: AxisSpace
) -> list[str]:
    """The ``(hrsa key = value)`` header comments: format, job, axes, robot, tolerances,
    operations, block count and cycle times."""
    h: dict[str, str] = {
        "format": f"hrsa-program {FORMAT_VERSION}",
        "job.name": safe_name(meta.get("job_name", "unnamed")),
        "job.sha256": str(meta.get("job_sha256", "none")),
        "tool.version": tool_version(),
        "units": f"mm rad s; axis words {space.unit}; F inverse time 1/min",
        "axes": space.declaration,
        "interpolation": INTERPOLATION,
    }
    h.update(robot_header(traj.robot, meta, space))
    for k, o in enumerate(traj.operations):
        h[f"operation.{k}"] = OperationHeader.from_path(o).text()
    h["blocks"] = str(n_blocks)
    h["cycle_time_s"] = _num(traj.duration, TIME_DECIMALS)
    h["feed_limited_time_s"] = _num(traj.feed_limited_time_s, TIME_DECIMALS)
    return [f"(hrsa {k} = {v})" for k, v in h.items()]


@dataclass(frozen=True, eq=False)
class BlockTable:
    """The placed blocks as arrays, what the program text is formatted from (``M`` blocks).

    Attributes:
        t: ``(M,)`` block end times, s. w: ``(M, 6)`` bending vectors, rad. op, point:
            ``(M,)`` operation and tool-path point (-1: interpolated). kind: ``(M,)`` letters.
        pos: ``(M, 3)`` recorded targets, mm. axis: ``(M, 3)`` unit target axes. axis_tol:
            ``(M,)`` rad. sr: ``(M, 2)`` standoff ranges, mm (NaN off aim blocks). dev: ``(M,)``
            chord deviation of the interval ending at each block, mm.
    """

    t: np.ndarray
    w: np.ndarray
    op: np.ndarray
    point: np.ndarray
    kind: np.ndarray
    pos: np.ndarray
    axis: np.ndarray
    axis_tol: np.ndarray
    sr: np.ndarray
    dev: np.ndarray

    @classmethod
    def from_rows(cls, rows: BlockRows) -> BlockTable:
        """The concatenated rows of :func:`hrsa_cam.blocks.place_blocks` (the per-segment lists
        are not kept)."""
        axis = rows.cat("axis")
        return cls(
            t=rows.cat("t"),
            w=rows.cat("w"),
            op=rows.cat("op"),
            point=rows.cat("point"),
            kind=rows.cat("kind"),
            pos=rows.cat("pos"),
            axis=axis / np.linalg.norm(axis, axis=1, keepdims=True),
            axis_tol=rows.cat("axis_tol"),
            sr=rows.cat("sr"),
            dev=rows.cat("dev"),
        )

    def __len__(self) -> int:
        return len(self.t)


#: Blocks formatted per piece of a streamed program (:func:`program_chunks`): bounds the
#: strings held at once (about 200 bytes a block) whatever the program's length.
CHUNK_BLOCKS = 20_000


def _block_lines(
    b: BlockTable, words: np.ndarray, dur: np.ndarray, space: AxisSpace, lo: int, hi: int
) -> list[str]:
    """One ``N.. G0/G1/G4`` line per placed block ``lo <= k < hi``, with its axis ``words (M,
    n)``, its duration ``dur (M,)`` s and its target comment.

    Formatted a column at a time (the axis words, F and durations: one ``%`` over a column;
    negative zeros made unsigned first, :func:`unsigned_zeros`), then one ``%`` per line for
    the rest: every number is the text :func:`_num` gives it (tests/test_format_identity.py
    compares them, edge values included)."""
    n = hi - lo
    if n <= 0:
        return []
    sl = slice(lo, hi)
    dec = space.decimals
    word_fmt = " ".join(f"{a.replace('%', '%%')}%.{dec}f" for a in space.letters)
    flat = unsigned_zeros(words[sl], dec).ravel().tolist()
    word_text = ((word_fmt + "\n") * n % tuple(flat)).split("\n")[:-1]
    first = np.arange(lo, hi) == 0  # the G0 to the start pose, even if it is a dwell
    dwell = (b.kind[sl] == DWELL) & ~first
    g1 = np.flatnonzero(~(dwell | first))
    # G1 <words> F<1/min>; G4 P<duration>; G0 <words>. F only of G1 blocks (a dwell's or the
    # G0's duration may be 0).
    held = np.ones(n)
    held[g1] = dur[sl][g1]
    f_text = fixed_strings(60.0 / held, F_DECIMALS)
    body = [f"1 {w} F{f}" for w, f in zip(word_text, f_text, strict=True)]
    at = np.flatnonzero(dwell)
    for k, d in zip(at.tolist(), fixed_strings(dur[sl][at], TIME_DECIMALS), strict=True):
        body[k] = f"4 P{d}"
    if first[0]:
        body[0] = f"0 {word_text[0]}"
    r = b.sr[sl]
    sr_text = [""] * n
    has = np.flatnonzero(~np.isnan(r[:, 0]))
    pairs = fixed_strings(r[has], POS_DECIMALS)
    for j, k in enumerate(has.tolist()):
        sr_text[k] = f" sr={pairs[2 * j]},{pairs[2 * j + 1]}"
    line = (
        f"N%d G%s (t=%.{TIME_DECIMALS}f o=%s i=%s k=%s "
        f"p=%.{POS_DECIMALS}f,%.{POS_DECIMALS}f,%.{POS_DECIMALS}f "
        f"a=%.{DIR_DECIMALS}f,%.{DIR_DECIMALS}f,%.{DIR_DECIMALS}f ta=%.6f%s)"
    )
    cols = (
        range(lo + 1, hi + 1),
        body,
        unsigned_zeros(b.t[sl], TIME_DECIMALS).tolist(),
        b.op[sl].tolist(),
        b.point[sl].tolist(),
        b.kind[sl].tolist(),
        *unsigned_zeros(b.pos[sl], POS_DECIMALS).T.tolist(),
        *unsigned_zeros(b.axis[sl], DIR_DECIMALS).T.tolist(),
        unsigned_zeros(np.rad2deg(b.axis_tol[sl]), 6).tolist(),
        sr_text,
    )
    return [line % row for row in zip(*cols, strict=True)]


def program_chunks(
    traj: Trajectory, blocks: BlockTable, meta: dict[str, Any], space: AxisSpace | None = None
) -> Iterator[str]:
    """The program text in pieces of at most :data:`CHUNK_BLOCKS` blocks, the footer's SHA-256
    computed as they go: ``"".join(program_chunks(...))`` is :func:`format_program`'s text.

    Raises (when the piece is reached, so a writer that streams them leaves no file):
        InputError: a line would be longer than ``MAX_LINE`` characters, or a number is not
            finite.
    """
    space = space or AxisSpace.bending()
    w, t = blocks.w, blocks.t
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(t))):
        raise InputError("the timed trajectory has non-finite values", where="program")
    # A dwell repeats the block before it: the words of a G4 are those of the previous block.
    tightest = min([float(meta["path_mm"]), *(float(o.position_tol_mm) for o in traj.operations)])
    p_blend = blend_tolerance(space, traj.robot, tightest)
    digest = hashlib.sha256()
    done = 0  # lines emitted so far

    def piece(lines: list[str]) -> str:
        nonlocal done
        too_long = [done + i + 1 for i, ln in enumerate(lines) if len(ln) > MAX_LINE]
        if too_long:
            raise InputError(
                f"line {too_long[0]} would be longer than {MAX_LINE} characters", where="program"
            )
        done += len(lines)
        text = "\n".join(lines) + "\n"
        digest.update(text.encode())
        return text

    yield piece(["%", *_header_lines(traj, len(w), meta, space), SETUP, f"G64 P{p_blend:.6f}"])
    # The words of every block at once (one product: the same numbers whatever the pieces).
    words, dur = space.words(w), np.diff(t, prepend=0.0)
    for lo in range(0, len(t), CHUNK_BLOCKS):
        yield piece(_block_lines(blocks, words, dur, space, lo, min(lo + CHUNK_BLOCKS, len(t))))
    yield piece(["M2"])
    yield f"(hrsa body.sha256 = {digest.hexdigest()})\n%\n"


def format_program(
    traj: Trajectory, rows: BlockRows, meta: dict[str, Any], space: AxisSpace | None = None
) -> str:
    """The program text for placed blocks (:func:`hrsa_cam.blocks.place_blocks`), with axis
    words in ``space`` (default: the bending vector in degrees); see :func:`program_chunks`.

    Raises:
        InputError: a line would be longer than ``MAX_LINE`` characters, or a number is not
            finite.
    """
    return "".join(program_chunks(traj, BlockTable.from_rows(rows), meta, space))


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
    """What :func:`export_trajectory` made: the placed blocks, the header values, the axis
    words, the parsed program, the trajectory, per-point timing and summary figures
    (``cycle_time_s``, ``feed_limited_time_s``, ...).

    The text is not held: :meth:`chunks` formats it again in pieces (a writer streams them,
    :meth:`write`); :attr:`text` joins them, for a small program.
    """

    blocks: BlockTable
    meta: dict
    space: AxisSpace
    program: Program
    trajectory: Trajectory
    points: tuple[PointTiming, ...]
    summary: dict

    def chunks(self) -> Iterator[str]:
        """The program text in pieces (:func:`program_chunks`)."""
        return program_chunks(self.trajectory, self.blocks, self.meta, self.space)

    @property
    def text(self) -> str:
        """The whole program text (formatted on each access)."""
        return "".join(self.chunks())

    def write(self, path: str | os.PathLike) -> str:
        """Write the program to ``path`` atomically, streamed; returns its SHA-256 (hex)."""
        digest = hashlib.sha256()
        with atomic_open(path, "wb") as fh:
            for chunk in self.chunks():
                data = chunk.encode()
                digest.update(data)
                fh.write(data)
        return digest.hexdigest()


def export_trajectory(
    traj: Trajectory,
    *,
    meta: dict | None = None,
    axes: str = "bending",
    progress: ProgressFn | None = None,
    pool: parallel.Pool | None = None,
) -> ExportResult:
    """Place blocks on a timed trajectory, format the program and parse it back (nothing is
    written; the text is streamed into the parser, never held whole).

    ``meta`` (default ``traj.meta``): ``job_name``, ``job_sha256``, ``position_mm``,
    ``axis_rad``, ``path_mm`` (required), ``tool_type``, ``tool_radius_mm``. ``axes``: the axis
    words, ``bending`` or ``tendons`` (:mod:`hrsa_cam.axes`). ``pool``: where the placement's
    pieces run (:func:`hrsa_cam.blocks.place_blocks`; default here): the result is the same.
    """
    meta = {**traj.meta, **(meta or {})}
    if "path_mm" not in meta or not float(meta["path_mm"]) > 0:
        raise InputError("a path tolerance > 0 mm is needed to place blocks", where="path_mm")
    path_mm = float(meta["path_mm"])
    axis_rad = float(meta.get("axis_rad", DEFAULT_AXIS_RAD))
    if progress:
        progress(0, 2, "placing blocks")
    blocks = BlockTable.from_rows(place_blocks(traj, path_mm, axis_rad, pool))
    space = AxisSpace.named(axes)
    if progress:
        progress(1, 2, "checking the text")
    program = parse_chunks(program_chunks(traj, blocks, meta, space))
    t, dev, op = blocks.t, blocks.dev, blocks.op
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
    return ExportResult(blocks, meta, space, program, traj, tuple(points), summary)


def write_program(
    path: str | os.PathLike,
    traj: Trajectory,
    *,
    meta: dict | None = None,
    axes: str = "bending",
    progress: ProgressFn | None = None,
) -> ExportResult:
    """Place blocks on a timed trajectory and write the program atomically.

    Args:
        path: the ``.ngc`` file.
        traj: the timed trajectory (:func:`hrsa_cam.pipeline.trajectory_from_plan` times a
            plan).
        meta: header values overriding the trajectory's (see :func:`export_trajectory`).
    """
    result = export_trajectory(traj, meta=meta, axes=axes, progress=progress)
    result.write(path)
    return result


def tendon_chunks(program: Program, layout: kin.TendonLayout | None = None) -> Iterator[str]:
    """The program's timed trajectory in actuator space, as CSV text in pieces of at most
    :data:`CHUNK_BLOCKS` rows: one row per block.

    Columns ``t_s`` and ``s<k>_t<i>_mm`` (tendon ``i`` of section ``k``, length change from the
    straight pose, mm), fixed 6 decimals.
    """
    w = program.blocks.w
    d = kin.tendon_displacements(w, layout)  # (M, 3, m)
    m = d.shape[-1]
    yield ",".join(["t_s"] + [f"s{k + 1}_t{i + 1}_mm" for k in range(3) for i in range(m)]) + "\n"
    t = program.blocks.times
    flat = d.reshape(len(w), -1)
    row = f"%.{TIME_DECIMALS}f" + ",%.6f" * flat.shape[1] + "\n"
    for lo in range(0, len(w), CHUNK_BLOCKS):
        hi = min(lo + CHUNK_BLOCKS, len(w))
        cells = np.column_stack(
            [unsigned_zeros(t[lo:hi], TIME_DECIMALS), unsigned_zeros(flat[lo:hi], 6)]
        )
        yield row * (hi - lo) % tuple(cells.ravel().tolist())


def write_tendons(
    path: str | os.PathLike, program: Program, layout: kin.TendonLayout | None = None
) -> None:
    """Write :func:`tendon_chunks` to ``path`` atomically, streamed."""
    with atomic_open(path, "w") as fh:
        for chunk in tendon_chunks(program, layout):
            fh.write(chunk)


# --------------------------------------------------------------------------- parsing

_NUM = r"-?\d+\.\d+"
_TARGET = (
    rf"\(t=({_NUM}) o=(\d+) i=(-?\d+) k=([A-Z]) p=({_NUM}),({_NUM}),({_NUM}) "
    rf"a=({_NUM}),({_NUM}),({_NUM}) ta=({_NUM})(?: sr=({_NUM}),({_NUM}))?\)"
)
_RE_BLEND = re.compile(rf"G64 P({_NUM})")
_RE_G4 = re.compile(rf"N(\d+) G4 P({_NUM}) {_TARGET}")
_RE_HEADER = re.compile(r"\(hrsa ([a-z0-9_.]+) = ([^()]*)\)")
_RE_FOOTER = re.compile(r"\(hrsa body\.sha256 = ([0-9a-f]{64})\)")
_REQUIRED = (
    "format",
    "job.name",
    "job.sha256",
    "tool.version",
    "interpolation",
    "axes",
    "robot.lengths_mm",
    "robot.joint_lo_rad",
    "robot.joint_hi_rad",
    "robot.body_radius_mm",
    "robot.vel_limit_rad_s",
    "robot.acc_limit_rad_s2",
    "robot.jerk_limit_rad_s3",
    "robot.tool.type",
    "robot.tool.radius_mm",
    "axis.unit",
    "axis.vel_limit",
    "axis.acc_limit",
    "axis.jerk_limit",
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
        words: ``(M, n)`` the axis words as written (a dwell repeats the block before).
        w: ``(M, 6)`` the bending vector they stand for, rad. word_residual: ``(M,)`` how far
            the words are from any bending vector's (word units; 0 unless tendon words).
        q: ``(M, 6)`` joints of ``w``, rad, folded into ``[-pi/2, pi/2]`` (for the body's
            geometry: either of a section's two joint representations is the same arc).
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
    words: np.ndarray
    w: np.ndarray
    word_residual: np.ndarray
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
        header: raw ``key -> value`` of the header comments (the first of a repeated key).
        header_lines: ``key -> `` its 1-based line.
        space: the axis words (:class:`~hrsa_cam.axes.AxisSpace`).
        robot: the robot rebuilt from the header. tolerances: ``position_mm``, ``axis_rad``,
            ``path_mm``. operations: per operation, its header fields (strings; numbers parsed
            for ``feed_mm_s``, ``position_mm``, ``points``, ``dwell_s``, ``touching``).
        blocks: :class:`Blocks`. blend_tolerance: the ``P`` of the ``G64`` line (word units).
        checksum_recorded / checksum_computed: hex SHA-256 of the body.
        issues: syntax and structure problems, in line order.
    """

    file: str | None
    n_lines: int
    header: dict[str, str]
    header_lines: dict[str, int]
    space: AxisSpace
    robot: Robot
    tolerances: dict[str, float]
    operations: tuple[dict, ...]
    blocks: Blocks
    blend_tolerance: float | None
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

    def header_floats(self, key: str) -> np.ndarray:
        """The numbers of header ``key`` (checked when parsed)."""
        return np.array([float(x) for x in self.header[key].split()])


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

    Line ends are ``\\n``; a ``\\r`` before one is an issue (and stays in the bytes the
    checksum covers: the checksum is of the text exactly as given).

    Raises:
        ProgramError: not a program of this format (first line not ``%``, no ``hrsa format``
            header, a required header key missing or malformed).
    """
    step = 1 << 20
    return parse_chunks((text[i : i + step] for i in range(0, len(text), step)), file)


def parse_chunks(chunks: Iterable[str], file: str | None = None) -> Program:
    """:func:`parse_program` of the text that ``chunks`` make when joined, parsed as the pieces
    come: the memory it needs is the parsed arrays', not the text's (no line is kept).

    Raises:
        ProgramError: as :func:`parse_program`.
    """
    src = _LineSource(_split_lines(chunks))
    issues: list[Issue] = []
    first = next(src, None)
    if first is None or first.strip() != "%":
        raise ProgramError("not an hrsa program: the first line is not '%'", file=file, line=1)
    head = [first]
    for ln in src:
        if not ln.startswith("(hrsa ") or _RE_FOOTER.fullmatch(ln):
            src.again()  # the first line of the body
            break
        head.append(ln)
    header = _parse_header(head, file, issues)
    space = _parse_space(header, file)
    robot, tolerances = _parse_robot(header, file)
    operations = _parse_operations(header, file)
    body = _parse_body(src, header.end, space, issues)
    if src.crlf:
        msg = f"{src.crlf} lines end in CR LF; the format's line ends are LF"
        issues.insert(0, Issue(src.first_crlf, "structure", msg))
    return Program(
        file=file,
        n_lines=src.count,
        header=header.values,
        header_lines=header.lines,
        space=space,
        robot=robot,
        tolerances=tolerances,
        operations=operations,
        blocks=body.blocks,
        blend_tolerance=body.blend,
        checksum_recorded=body.footer,
        checksum_computed=body.computed,
        issues=tuple(sorted(issues, key=lambda x: x.line)),
    )


def _split_lines(chunks: Iterable[str]) -> Iterator[str]:
    """The lines of the joined ``chunks``, split at LF only (as ``str.split("\\n")``), without
    the empty piece after a final LF."""
    rest = ""
    for chunk in chunks:
        parts = (rest + chunk).split("\n")
        rest = parts.pop()
        yield from parts
    if rest:
        yield rest


class _LineSource:
    """The lines of a program as they are read, without a trailing CR (an iterator).

    Keeps their ``count``, how many ended in CR (``crlf``, the first at line ``first_crlf``),
    and the SHA-256 of the raw lines, each with its LF, up to the line :meth:`seal` is called
    at (the checksum footer's: the body it vouches for is everything before it).
    :meth:`again` hands the current line out once more.
    """

    def __init__(self, raw: Iterator[str]) -> None:
        self._raw = raw
        self.count = 0
        self.crlf = 0
        self.first_crlf = 0
        self._digest: Any = hashlib.sha256()
        self._pending: str | None = None  # the current raw line, hashed when passed
        self._repeat = False
        self._line = ""

    def __iter__(self) -> _LineSource:
        return self

    def __next__(self) -> str:
        if self._repeat:
            self._repeat = False
            return self._line
        raw = next(self._raw)  # StopIteration ends the lines
        if self._pending is not None and self._digest is not None:
            self._digest.update((self._pending + "\n").encode())
        self._pending = raw
        self.count += 1
        if raw.endswith("\r"):
            self.crlf += 1
            self.first_crlf = self.first_crlf or self.count
        self._line = raw.removesuffix("\r")
        return self._line

    def again(self) -> None:
        self._repeat = True

    def seal(self) -> str:
        """The SHA-256 (hex) of the raw lines before the current one; hashing stops."""
        digest, self._digest = self._digest, None
        return str(digest.hexdigest())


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
    the supported interpolation; malformed comments and repeated keys are issues."""
    values: dict[str, str] = {}
    where: dict[str, int] = {}
    i = 1
    while i < len(lines) and lines[i].startswith("(hrsa ") and not _RE_FOOTER.fullmatch(lines[i]):
        m = _RE_HEADER.fullmatch(lines[i])
        if not m:
            issues.append(Issue(i + 1, "syntax", "malformed header comment"))
        elif m.group(1) in values:
            msg = f"header key {m.group(1)} given again (first on line {where[m.group(1)]})"
            issues.append(Issue(i + 1, "header", msg))
        else:
            values[m.group(1)] = m.group(2).strip()
            where[m.group(1)] = i + 1
        i += 1
    if values.get("format") != f"hrsa-program {FORMAT_VERSION}":
        raise ProgramError(
            f"not an hrsa program of format {FORMAT_VERSION}: no "
            f"'(hrsa format = hrsa-program {FORMAT_VERSION})' header",
            file=file,
            line=2,
        )
    missing = [k for k in _REQUIRED if k not in values]
    if missing:
        raise ProgramError(f"header key {missing[0]!r} is missing", file=file, line=i + 1)
    if values["interpolation"] != INTERPOLATION:
        raise ProgramError(
            f"header interpolation: only {INTERPOLATION!r} is supported, "
            f"got {values['interpolation']!r}",
            file=file,
            line=where["interpolation"],
        )
    return _Header(values, where, i)


def _parse_space(header: _Header, file: str | None) -> AxisSpace:
    """The axis words the header declares."""
    try:
        space = AxisSpace.from_header(header.values["axes"], header.values)
    except InputError as exc:
        raise ProgramError(str(exc), file=file, line=header.line("axes")) from None
    if header.values["axis.unit"] != space.unit:
        raise ProgramError(
            f"header axis.unit: the {space.kind} words are in {space.unit}, "
            f"got {header.values['axis.unit']!r}",
            file=file,
            line=header.line("axis.unit"),
        )
    return space


def _parse_robot(header: _Header, file: str | None) -> tuple[Robot, dict[str, float]]:
    """The robot and the tolerances the header records; checks the numeric header keys."""

    def get(key: str, n: int) -> np.ndarray:
        return _floats(header.values, key, n, file, header.line(key))

    gain_key, offset_key = CALIBRATION_KEYS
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
            bend_gain=get(gain_key, 3) if gain_key in header.values else np.ones(3),
            direction_offset=(get(offset_key, 3) if offset_key in header.values else np.zeros(3)),
        )
        tolerances = {k: float(get(f"tolerance.{k}", 1)[0]) for k in ("position_mm", "axis_rad")}
        tolerances["path_mm"] = float(get("tolerance.path_mm", 1)[0])
        n_words = len(header.values["axes"].split())
        for key in ("axis.vel_limit", "axis.acc_limit", "axis.jerk_limit"):
            get(key, n_words)
        for key in ("cycle_time_s", "feed_limited_time_s", "robot.tool.radius_mm"):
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


_OP_NUMBERS = {"feed_mm_s": float, "position_mm": float, "points": int, "dwell_s": float}


def _parse_operations(header: _Header, file: str | None) -> tuple[dict[str, Any], ...]:
    """``operation.0``, ``operation.1``, ... of the header: ``key=value`` fields, with
    ``feed_mm_s``, ``position_mm``, ``dwell_s`` (float), ``points`` (int) and ``touching``
    (bool) parsed."""
    operations = []
    for k in range(len(header.values)):
        raw = header.values.get(f"operation.{k}")
        if raw is None:
            break
        fields: dict[str, Any] = dict(kv.split("=", 1) for kv in raw.split() if "=" in kv)
        try:
            for key, kind in _OP_NUMBERS.items():
                fields[key] = kind(fields[key])
            if fields["touching"] not in ("0", "1"):
                raise ValueError
            fields["touching"] = fields["touching"] == "1"
            if not all(math.isfinite(fields[key]) for key in _OP_NUMBERS):
                raise ValueError
        except (KeyError, ValueError):
            raise ProgramError(
                f"header operation.{k}: expected name, type, strategy, feed_mm_s, "
                "position_mm, points, touching (0 or 1), dwell_s",
                file=file,
                line=header.lines[f"operation.{k}"],
            ) from None
        operations.append(fields)
    if not operations:
        raise ProgramError("header: no operation.0", file=file, line=header.end + 1)
    return tuple(operations)


class _Block(NamedTuple):
    """One parsed block line: N word, G code (0, 1, 4), axis words ``(n,)``, duration s, and
    the target comment's fields as strings (``t o i k p p p a a a ta sr sr``, ``sr`` or None;
    the others are always there: the grammar requires them). A tuple: made once a line."""

    number: int
    code: int
    words: tuple[float, ...]
    duration: float
    target: tuple[str | None, ...]


@dataclass(frozen=True)
class _Grammar:
    """The block regexes of one axis space."""

    g01: re.Pattern[str]
    g4: re.Pattern[str]

    @classmethod
    def of(cls, space: AxisSpace) -> _Grammar:
        word = rf"-?\d+\.\d{{{space.decimals}}}"
        words = " ".join(f"{a}({word})" for a in space.letters)
        return cls(
            re.compile(rf"N(\d+) G([01]) {words}(?: F({_NUM}))? {_TARGET}"),
            re.compile(rf"N(\d+) G4 P({_NUM}) {_TARGET}"),
        )


def _parse_block(
    ln: str, lno: int, prev: tuple[float, ...], grammar: _Grammar, issues: list[Issue]
) -> _Block | None:
    """A ``G0``/``G1``/``G4`` block line, or None (with an issue) if it is not one."""
    if len(ln) > MAX_LINE:
        issues.append(Issue(lno, "syntax", f"longer than {MAX_LINE} characters"))
    m = grammar.g01.fullmatch(ln)
    n = len(prev)
    if m:
        g = m.groups()
        code = int(g[1])
        f_word = g[2 + n]
        if (code == 1) != (f_word is not None):
            issues.append(Issue(lno, "syntax", "G1 needs an F word and G0 has none"))
            return None
        words = tuple(map(float, g[2 : 2 + n]))
        f = float(f_word) if f_word is not None else 0.0
        if code == 1 and not f > 0:
            issues.append(Issue(lno, "syntax", f"F must be > 0, got {f_word}"))
            return None
        return _Block(int(g[0]), code, words, 60.0 / f if code == 1 else 0.0, g[3 + n :])
    m = grammar.g4.fullmatch(ln)
    if not m:
        shown = ln if len(ln) <= 60 else ln[:57] + "..."
        issues.append(Issue(lno, "syntax", f"not a block of this format: {shown!r}"))
        return None
    g = m.groups()
    return _Block(int(g[0]), 4, prev, float(g[1]), g[2:])


@dataclass(frozen=True)
class _Body:
    """The blocks, the footer's recorded SHA-256 and the one computed from the text (or None
    without a footer)."""

    blocks: Blocks
    footer: str | None
    computed: str | None
    blend: float | None


def _parse_body(src: _LineSource, start: int, space: AxisSpace, issues: list[Issue]) -> _Body:
    """The lines from ``start`` (0-based) on, as ``src`` hands them out: setup, blocks,
    ``M2``, footer, closing ``%``; what is out of place or missing is an issue. The checksum
    covers the raw lines before the footer (``src`` hashes them as they pass)."""
    blocks = _BlockColumns(len(space.letters))
    setup_seen = end_seen = closed = False
    footer: str | None = None
    computed: str | None = None
    blend: float | None = None
    prev = (0.0,) * len(space.letters)
    grammar = _Grammar.of(space)
    for ln in src:
        lno = src.count
        if closed:
            issues.append(Issue(lno, "structure", "text after the closing '%'"))
            break
        if footer is not None:
            if ln == "%":
                closed = True
            else:
                issues.append(Issue(lno, "structure", "expected the closing '%' after the footer"))
            continue
        is_block = ln[:1] == "N"  # the setup, G64, M2 and footer lines do not start with N
        if ln == SETUP:
            if setup_seen or len(blocks):
                issues.append(Issue(lno, "structure", f"{SETUP} again"))
            setup_seen = True
            continue
        m = None if is_block else _RE_BLEND.fullmatch(ln)
        if m:
            if blend is not None or len(blocks) or not setup_seen:
                issues.append(Issue(lno, "structure", "G64 out of place (once, after the setup)"))
            blend = float(m.group(1))
            continue
        if ln == "M2":
            end_seen = True
            continue
        m = None if is_block else _RE_FOOTER.fullmatch(ln)
        if m:
            footer, computed = m.group(1), src.seal()
            if not end_seen:
                issues.append(Issue(lno, "structure", "footer before M2"))
            continue
        if end_seen:
            issues.append(Issue(lno, "structure", "block after M2"))
            continue
        block = _parse_block(ln, lno, prev, grammar, issues)
        if block is None:
            continue
        if not setup_seen:
            issues.append(Issue(lno, "structure", f"block before {SETUP}"))
            setup_seen = True
        prev = block.words
        blocks.add(lno, block)
    for _ in src:  # what follows text after the closing '%' still counts as lines
        pass
    _check_ending(src.count, end_seen, footer is not None, closed, issues)
    if blend is None:
        issues.append(Issue(start + 1, "structure", "no G64 P.. blending tolerance"))
    return _Body(blocks.finish(space), footer, computed, blend)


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


class _BlockColumns:
    """Parsed blocks, gathered into arrays every :data:`CHUNK_BLOCKS` blocks: the memory a
    block takes is its arrays' (about 300 bytes), not its Python objects'."""

    def __init__(self, n_words: int) -> None:
        self.n_words = n_words
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.done = 0
        self._ints: list[tuple[int, int, int, int, int]] = []
        self._floats: list[tuple[float, ...]] = []
        self._kinds: list[str | None] = []

    def __len__(self) -> int:
        return self.done + len(self._ints)

    def add(self, lno: int, b: _Block) -> None:
        """Block ``b`` of line ``lno``, its target fields parsed (``sr`` NaN where absent)."""
        x = cast("tuple[str, ...]", b.target[:11])  # the grammar requires these fields
        self._ints.append((lno, b.number, b.code, int(x[1]), int(x[2])))
        self._kinds.append(x[3])
        s0, s1 = b.target[11:13]  # the standoff range: both or neither (the grammar)
        sr = (math.nan, math.nan) if s0 is None or s1 is None else (float(s0), float(s1))
        self._floats.append((b.duration, *b.words, float(x[0]), *map(float, x[4:11]), *sr))
        if len(self._ints) >= CHUNK_BLOCKS:
            self._flush()

    def _flush(self) -> None:
        n = len(self._ints)
        ints = np.array(self._ints, int).reshape(n, 5)
        floats = np.array(self._floats, float).reshape(n, 1 + self.n_words + 10)
        self.parts.append((ints, floats, np.array(self._kinds, dtype="<U1")))
        self.done += n
        self._ints, self._floats, self._kinds = [], [], []

    def finish(self, space: AxisSpace) -> Blocks:
        """:class:`Blocks` of every block added."""
        self._flush()
        ints = np.concatenate([p[0] for p in self.parts])
        f = np.concatenate([p[1] for p in self.parts])
        kind = np.concatenate([p[2] for p in self.parts])
        self.parts = []
        n, nw = len(ints), self.n_words
        dur = f[:, 0].copy()
        words = f[:, 1 : 1 + nw].copy()
        w, resid = space.to_bending(words)
        t = f[:, 1 + nw :]  # t, p p p, a a a, ta, sr sr
        return Blocks(
            line=ints[:, 0].copy(),
            number=ints[:, 1].copy(),
            code=ints[:, 2].astype(np.int8),
            words=words,
            w=w,
            word_residual=resid,
            q=kin.from_bending_vector(w) if n else np.zeros((0, 6)),
            duration=dur,
            times=np.cumsum(dur),
            recorded_t=t[:, 0].copy(),
            op=ints[:, 3].copy(),
            point=ints[:, 4].copy(),
            kind=kind,
            target_pos=t[:, 1:4].copy(),
            target_axis=t[:, 4:7].copy(),
            axis_tol=np.deg2rad(t[:, 7]),
            standoff_range=t[:, 8:10].copy(),
        )


def _decoded(fh: IO[bytes], max_bytes: int, file: str) -> Iterator[str]:
    """The UTF-8 text of an open file, 1 MiB at a time (at most ``max_bytes`` of it)."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    total = 0
    while True:
        try:
            data = fh.read(1 << 20)
        except OSError as exc:
            raise ProgramError(f"cannot read the program ({exc.strerror})", file=file) from None
        total += len(data)
        if total > max_bytes:  # grew while being read
            msg = f"the program is larger than the cap of {max_bytes} bytes"
            raise ProgramError(msg, file=file)
        try:
            yield decoder.decode(data, final=not data)
        except UnicodeDecodeError:
            raise ProgramError("not a text file (not UTF-8)", file=file) from None
        if not data:
            return


def read_program(path: str | os.PathLike) -> Program:
    """Read and parse a program file (see :func:`parse_program`), streamed: the text is never
    held whole.

    Raises:
        ProgramError: missing, unreadable, not UTF-8 text, or not a program of this format.
    """
    p = Path(path)
    try:
        # Bounded, and refusing what is no regular file (a FIFO or /dev/zero would never end).
        fh = open_limited(p, MAX_PROGRAM_BYTES, "program")
    except InputError as exc:
        message = str(exc).removeprefix(f"{exc.where}: ") if exc.where else str(exc)
        raise ProgramError(message, file=str(p)) from None
    with fh:
        return parse_chunks(_decoded(fh, MAX_PROGRAM_BYTES, str(p)), file=str(p))
