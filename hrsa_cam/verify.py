"""Independent check of a program: everything is re-derived from the program text alone.

The motion between blocks is what a G-code controller does: each axis word linear in time
over the block, which (the words being a linear image of the bending vector ``w``,
:mod:`hrsa_cam.axes`) is linear interpolation of ``w``. The checks sample it at
:data:`SAMPLES_PER_BLOCK` points per block and compare with the tool path (the cut targets in
the block comments) and the robot's limits, never with FK of the program's own spline.

Checks (each violation names its line; ``docs/program-format.md`` has the table with bounds):

- ``syntax``, ``structure``, ``truncated``: what the strict parser found; ``checksum``: SHA-256
  of the body as written against the footer.
- ``header``: a repeated key; values that cannot be right (tolerances, limits, feeds, times,
  geometry out of their physical ranges); word-space limits that do not follow from the robot's.
- ``order``: N words ``1..M``, the G0 first, the ``t=`` of each target against the durations,
  operations and points in order, every tool-path point of the header's count served, no block
  longer than :data:`hrsa_cam.blocks.MAX_BLOCK_S`, dwells as long as their operation's, block
  count and cycle time against the header.
- ``words``: tendon words that no bending vector has.
- ``limits``: every sample representable by joints within the recorded limits.
- ``velocity``, ``acceleration``, ``jerk``: divided differences of ``w`` (and of the words)
  over the block times (Peano kernel: the estimates never exceed the true maxima).
- ``feed``: tip speed between consecutive blocks of a pass at most the operation's feed.
- ``position``, ``axis``: FK of every tool-path-point block against its target.
- ``chord``, ``chord_axis``: between consecutive cut points of a pass, every sample's tip within
  the path tolerance of the chord between their targets, its axis within the smaller ``ta`` of
  the axis slerped between the two planned axes.
- with a job: ``job`` (every header value the job determines, and the point targets against
  the job's tool path; a point the job does not have must be a planner's waypoint on the chord
  between two of the job's, or a pass split: a retract, link and approach on the tool axis
  behind a cut point, then that point again), ``gouge`` (the tool's solid at most
  ``gouge_mm`` into the part, everywhere: passes and moves alike) and ``clearance`` (the
  body; its contact exemption only at touching cut points and on the retracts and approaches
  that leave or reach them, waypoints included, never on a link: the planner's rule,
  :func:`_touching`).

The gouge and clearance checks, the costly ones, run in pieces of :data:`CHUNK_INTERVALS`
intervals (or blocks) that ``verify_program(jobs=N)`` spreads over ``N`` processes
(:mod:`hrsa_cam.parallel`); the pieces do not depend on ``N``, nor the report.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import kinematics as kin
from . import parallel
from .blocks import MAX_BLOCK_S, tip_axis
from .geometry import angle_between, unit_rows
from .kinds import AIM_LETTERS, ON_PASS_LETTERS, POINT_LETTERS
from .program import (
    CALIBRATION_KEYS,
    Blocks,
    Issue,
    OperationHeader,
    Program,
    job_meta,
    robot_header,
    safe_name,
)
from .progress import ProgressFn

if TYPE_CHECKING:
    from .job import Job
    from .robot import Robot
    from .toolpath import ToolPath

__all__ = [
    "CHECKS",
    "QUANT_AXIS_RAD",
    "SAMPLES_PER_BLOCK",
    "CheckSummary",
    "VerifyReport",
    "block_gouge_margin",
    "cut_chords",
    "gouge_tolerance_mm",
    "interval_body_travel",
    "limit_excess",
    "slerp",
    "verify_program",
]

#: Interior-and-end samples per block of the word-linear motion (the block's start is the
#: previous block's end).
SAMPLES_PER_BLOCK = 16
#: Rounding allowance on tool-axis angles, rad.
QUANT_AXIS_RAD = 5e-7
#: Allowed difference between a block's ``t=`` and its start plus its duration, s.
TIME_TOL_S = 2e-6
#: Allowed excess of the tip speed over the feed along a pass (a chord is never longer than
#: its arc, so this only absorbs the time law's estimate of the curve's length).
FEED_REL_TOL = 1e-3
#: Relative slack on the rate limits (floating-point evaluation of the differences).
RATE_REL_TOL = 1e-6
#: Allowance on the joint limits, rad (1e-5 deg: 5e-5 mm at the tip of a 300 mm arm; the
#: time law's spline may graze a limit it was fitted to by a few 1e-6 deg).
LIMIT_TOL_RAD = math.radians(1e-5)
#: Largest word residual of tendon words, in units of their rounding.
WORD_RESIDUAL_QUANTS = 20.0
#: Intervals between blocks per piece of the sampled checks (limits, chords, gouge,
#: clearance): their samples, poses and the searches on them take a few tens of KB per
#: interval, so a piece is a few hundred MB at most, whatever the program's length.
CHUNK_INTERVALS = 8192

CHECKS = (
    "syntax",
    "structure",
    "truncated",
    "checksum",
    "header",
    "order",
    "words",
    "limits",
    "velocity",
    "acceleration",
    "jerk",
    "feed",
    "position",
    "axis",
    "chord",
    "chord_axis",
    "job",
    "gouge",
    "clearance",
)


@dataclass(frozen=True)
class CheckSummary:
    """One row of the summary: ``violations`` found, ``worst`` value and its ``limit``."""

    name: str
    violations: int
    worst: float | None = None
    limit: float | None = None
    unit: str = ""
    note: str = ""


@dataclass(frozen=True, eq=False)
class VerifyReport:
    """What :func:`verify_program` found.

    Attributes:
        file: the program file, or None. blocks: how many blocks were read.
        violations: every violation, in line order (:class:`~hrsa_cam.program.Issue`).
        checks: one :class:`CheckSummary` per check, in :data:`CHECKS` order.
        cycle_time_s: sum of the block durations, s.
        position_error: ``(M,)`` mm, FK tip against each point block's target (0 elsewhere).
        axis_error: ``(M,)`` rad (0 off point blocks).
        deviation: ``(M,)`` mm, the largest sampled tip distance from the chord between the cut
            points around the interval ending at each block (0 off passes).
        velocity_use: ``(M,)`` max over components of ``|dw/dt| / vel_limit`` of that interval.
    """

    file: str | None
    blocks: int
    violations: tuple[Issue, ...]
    checks: tuple[CheckSummary, ...]
    cycle_time_s: float
    position_error: np.ndarray
    axis_error: np.ndarray
    deviation: np.ndarray
    velocity_use: np.ndarray

    @property
    def ok(self) -> bool:
        return not self.violations

    def first(self, n: int = 1) -> list[str]:
        """The first ``n`` violations as ``line N: check: message``."""
        return [f"line {v.line}: {v.check}: {v.message}" for v in self.violations[:n]]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, deterministic."""

        def r(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else round(float(x), 9)

        return {
            "file": self.file,
            "ok": self.ok,
            "blocks": self.blocks,
            "cycle_time_s": r(self.cycle_time_s),
            "checks": [
                {
                    "name": c.name,
                    "violations": c.violations,
                    "worst": r(c.worst),
                    "limit": r(c.limit),
                    "unit": c.unit,
                    "note": c.note,
                }
                for c in self.checks
            ],
            "violations": [
                {"line": v.line, "check": v.check, "message": v.message} for v in self.violations
            ],
        }


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _samples(w0: np.ndarray, w1: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """``(J, S, 6)``: the word-linear motion from ``w0`` to ``w1`` ``(J, 6)`` at ``frac``
    ``(S,)`` (the one formula, here and in the pool's workers)."""
    f = frac[None, :, None]
    return (1 - f) * w0[:, None, :] + f * w1[:, None, :]


#: ``worst[check] = (worst value, its limit, unit)`` of the summary rows.
Worst = dict[str, tuple[float | None, float | None, str]]


@dataclass(eq=False)
class _Run:
    """What the checks share: the program, its blocks' bending vectors, the dense samples of
    the word-linear motion, and what earlier checks derived.

    ``found`` collects the violations in the order the checks run; ``worst`` the summary values;
    ``notes`` the summary notes. ``w`` ``(M, 6)`` rad. :meth:`ws_at` ``(J, S, 6)``: the motion
    of the intervals ``j`` (ending at blocks ``j + 1``) at fractions ``frac`` ``(S,)`` (``S`` =
    :data:`SAMPLES_PER_BLOCK` ``+ 1``, ends included), taken in :meth:`pieces` (never all at
    once). ``tip`` ``(M, 3)`` mm: FK of the blocks. ``pool``: where the gouge and clearance
    pieces run (its context is the job).
    """

    program: Program
    job: Job | None
    toolpaths: Sequence[ToolPath] | None
    w: np.ndarray
    found: list[Issue]
    worst: Worst = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    velocity_use: np.ndarray = field(default_factory=lambda: np.zeros(0))
    position_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    axis_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    deviation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tip: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    frac: np.ndarray = field(default_factory=lambda: np.linspace(0, 1, SAMPLES_PER_BLOCK + 1))
    pool: parallel.Pool = field(default_factory=parallel.Pool)

    @classmethod
    def from_program(
        cls, program: Program, job: Job | None, toolpaths: Sequence[ToolPath] | None
    ) -> _Run:
        m = len(program.blocks)
        run = cls(program, job, toolpaths, program.blocks.w, list(program.issues))
        run.velocity_use, run.deviation = np.zeros(m), np.zeros(m)
        run.position_error, run.axis_error = np.zeros(m), np.zeros(m)
        run.tip = tip_axis(program.robot, run.w)[0] if m else np.zeros((0, 3))
        return run

    @property
    def blocks(self) -> Blocks:
        return self.program.blocks

    @property
    def m(self) -> int:
        return len(self.program.blocks)

    def ws_at(self, j: np.ndarray) -> np.ndarray:
        """``(len(j), S, 6)`` the word-linear motion of the intervals ``j`` (ending at blocks
        ``j + 1``), sampled at :attr:`frac`."""
        return _samples(self.w[j], self.w[j + 1], self.frac)

    def pieces(self, idx: np.ndarray | None = None) -> Iterator[np.ndarray]:
        """Interval indices (all ``M - 1``, or ``idx``) in pieces of :data:`CHUNK_INTERVALS`:
        the sampled checks go piece by piece, so their memory does not grow with the program."""
        idx = np.arange(max(self.m - 1, 0)) if idx is None else idx
        for lo in range(0, len(idx), CHUNK_INTERVALS):
            yield idx[lo : lo + CHUNK_INTERVALS]

    def piece_ends(self, j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(w[j], w[j + 1], frac)``: what a worker needs to sample the intervals ``j``
        (:func:`_samples`, as :meth:`ws_at` does here)."""
        return self.w[j], self.w[j + 1], self.frac

    @property
    def quant_mm(self) -> float:
        """The words' rounding on the tip, mm (:meth:`hrsa_cam.axes.AxisSpace.quant_mm`)."""
        return self.program.space.quant_mm(float(self.program.robot.lengths.sum()))

    @property
    def total_s(self) -> float:
        """Sum of the block durations, s."""
        return float(self.blocks.times[-1]) if self.m else 0.0

    @property
    def last_line(self) -> int:
        """The line a whole-program issue is reported at: the last block's, or the file's end."""
        return int(self.blocks.line[-1]) if self.m else self.program.n_lines

    def header_line(self, key: str) -> int:
        return self.program.header_lines.get(key, 2)

    def flag(self, check: str, idx: np.ndarray, msgs: list[str]) -> None:
        """One issue per block index in ``idx``, at the block's line."""
        for k, msg in zip(idx, msgs, strict=True):
            self.found.append(Issue(int(self.blocks.line[k]), check, msg))

    def flag_line(self, line: int, check: str, msg: str) -> None:
        self.found.append(Issue(line, check, msg))


# --------------------------------------------------------------------------- the header


#: Physical ranges of header values (a 300 mm arm; nothing in a job needs more), as
#: ``key: (lo, hi, lo_open)``; a value outside cannot have come from a job.
HEADER_RANGES: dict[str, tuple[float, float, bool]] = {
    "robot.lengths_mm": (0.0, 1e4, True),
    "robot.body_radius_mm": (0.0, 1e3, False),
    "robot.tool.radius_mm": (0.0, 1e3, False),
    "robot.vel_limit_rad_s": (0.0, 1e3, True),
    "robot.acc_limit_rad_s2": (0.0, 1e5, True),
    "robot.jerk_limit_rad_s3": (0.0, 1e7, True),
    "robot.joint_lo_rad": (-math.pi / 2, math.pi / 2, False),
    "robot.joint_hi_rad": (-math.pi / 2, math.pi / 2, False),
    "tolerance.position_mm": (0.0, 100.0, True),
    "tolerance.axis_rad": (0.0, math.pi, True),
    "tolerance.path_mm": (0.0, 100.0, True),
    "cycle_time_s": (0.0, 1e8, False),
    "feed_limited_time_s": (0.0, 1e8, False),
}
#: The same for the operation fields.
OPERATION_RANGES: dict[str, tuple[float, float, bool]] = {
    "feed_mm_s": (0.0, 1e4, True),
    "position_mm": (0.0, 100.0, True),
    "points": (1, 1e7, False),
    "dwell_s": (0.0, 1e5, False),
}


def _out_of_range(x: np.ndarray, lo: float, hi: float, lo_open: bool) -> bool:
    below = x <= lo if lo_open else x < lo
    return bool(np.any(below | (x > hi) | ~np.isfinite(x)))


def _range_text(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"


def _check_header(run: _Run) -> None:
    """Header values within their physical ranges, consistent with each other."""
    p = run.program
    for key, (lo, hi, lo_open) in HEADER_RANGES.items():
        x = p.header_floats(key)
        if _out_of_range(x, lo, hi, lo_open):
            msg = f"header {key} = {p.header[key]}: outside {_range_text(lo, hi, lo_open)}"
            run.flag_line(run.header_line(key), "header", msg)
    for k, op in enumerate(p.operations):
        for key, (lo, hi, lo_open) in OPERATION_RANGES.items():
            if _out_of_range(np.array([op[key]], float), lo, hi, lo_open):
                msg = (
                    f"header operation.{k} {key}={op[key]}: outside {_range_text(lo, hi, lo_open)}"
                )
                run.flag_line(run.header_line(f"operation.{k}"), "header", msg)
    lim = p.robot.joint_limits
    if np.any(lim[:, 0] >= lim[:, 1]):
        run.flag_line(run.header_line("robot.joint_lo_rad"), "header", "joint limits lo >= hi")
    if p.feed_limited_time_s > p.cycle_time_s * (1 + 1e-6) + TIME_TOL_S:
        msg = f"feed_limited_time_s {p.feed_limited_time_s} exceeds cycle_time_s {p.cycle_time_s}"
        run.flag_line(run.header_line("feed_limited_time_s"), "header", msg)
    _check_word_limits(run)


def _check_word_limits(run: _Run) -> None:
    """The word-space limits are the bounds that follow from the robot's limits on ``w``."""
    p, space = run.program, run.program.space
    for key, lim in (
        ("axis.vel_limit", p.robot.vel_limit),
        ("axis.acc_limit", p.robot.acc_limit),
        ("axis.jerk_limit", p.robot.jerk_limit),
    ):
        want = space.word_limits(lim)
        if not np.allclose(p.header_floats(key), want, rtol=1e-12, atol=0):
            msg = (
                f"header {key} does not follow from the robot's limits on w ({_fmt(want[0])}, ...)"
            )
            run.flag_line(run.header_line(key), "header", msg)


# --------------------------------------------------------------------------- order


def _check_checksum(run: _Run) -> None:
    """The body's SHA-256 against the footer's."""
    p = run.program
    if p.checksum_recorded is not None and p.checksum_recorded != p.checksum_computed:
        msg = "body SHA-256 differs from the footer: the file was edited"
        run.found.append(Issue(p.n_lines - 1, "checksum", msg))


def _check_numbers(run: _Run) -> None:
    """N words 1..M, the G0 first and only there."""
    b, m = run.blocks, run.m
    # Each N against the one before it, so that one deleted block is one violation, not one
    # per block after it.
    expect = np.concatenate([[1], b.number[:-1] + 1]) if m else np.zeros(0, int)
    bad = np.flatnonzero(b.number != expect)
    run.flag(
        "order",
        bad,
        [
            f"N{b.number[k]} after N{b.number[k - 1]}" if k else f"N{b.number[k]} first, not N1"
            for k in bad
        ],
    )
    if m and b.code[0] != 0:
        run.flag("order", np.array([0]), ["the first block must be the G0 to the start pose"])
    late_g0 = np.flatnonzero(b.code[1:] == 0) + 1
    run.flag("order", late_g0, ["G0 after the first block"] * len(late_g0))


def _check_sequence(run: _Run) -> None:
    """Each ``t=`` against the durations; operations and tool-path points in order."""
    b = run.blocks
    start = np.concatenate([[0.0], b.recorded_t[:-1]])
    gap = b.recorded_t - (start + b.duration)
    bad = np.flatnonzero(np.abs(gap) > TIME_TOL_S)
    run.flag(
        "order",
        bad,
        [
            f"t={b.recorded_t[k]:.6f} s but the block before ends at {start[k]:.6f} s and "
            f"this one lasts {b.duration[k]:.6f} s"
            for k in bad
        ],
    )
    back = np.flatnonzero(np.diff(b.op) < 0) + 1
    run.flag("order", back, [f"operation {b.op[k]} after operation {b.op[k - 1]}" for k in back])
    pts = np.flatnonzero(b.point >= 0)
    same = b.op[pts][1:] == b.op[pts][:-1]
    back = pts[1:][same & (b.point[pts][1:] < b.point[pts][:-1])]
    run.flag("order", back, [f"tool-path point {b.point[k]} after a later one" for k in back])
    n_ops = len(run.program.operations)
    off = np.flatnonzero((b.op < 0) | (b.op >= n_ops))
    run.flag("order", off, [f"operation {b.op[k]} is not in the header" for k in off])


def _check_durations(run: _Run) -> None:
    """No motion block longer than the format's longest; dwells as long as their operation's."""
    b, ops = run.blocks, run.program.operations
    long = np.flatnonzero((b.code == 1) & (b.duration > MAX_BLOCK_S + TIME_TOL_S))
    run.flag(
        "order",
        long,
        [
            f"block lasts {b.duration[k]:.6f} s, the format's longest is {MAX_BLOCK_S} s"
            for k in long
        ],
    )
    dwell_s = np.array([o["dwell_s"] for o in ops])[_op_index(run)]
    bad = np.flatnonzero((b.code == 4) & (np.abs(b.duration - dwell_s) > TIME_TOL_S))
    run.flag(
        "order",
        bad,
        [f"dwell of {b.duration[k]:.6f} s, the operation's is {dwell_s[k]:g} s" for k in bad],
    )


def _check_points(run: _Run) -> None:
    """Every operation's tool-path points ``0 .. points-1`` are served by a block."""
    b = run.blocks
    for k, op in enumerate(run.program.operations):
        served = np.unique(b.point[(b.op == k) & (b.point >= 0)])
        n = int(op["points"])
        missing = np.setdiff1d(np.arange(n), served)
        extra = served[served >= n]
        line = run.header_line(f"operation.{k}")
        if len(missing):
            msg = (
                f"operation {k}: {len(missing)} of its {n} tool-path points have no block "
                f"(first: point {int(missing[0])})"
            )
            run.flag_line(line, "order", msg)
        if len(extra):
            msg = f"operation {k}: blocks serve point {int(extra[0])}, the header has {n} points"
            run.flag_line(line, "order", msg)


def _check_order(run: _Run) -> None:
    """Numbers, times and order of the blocks; points, block count and cycle time."""
    p, m = run.program, run.m
    _check_numbers(run)
    if m:
        _check_sequence(run)
        _check_durations(run)
    _check_points(run)
    if m != p.declared_blocks:
        msg = f"{m} blocks, the header declares {p.declared_blocks}"
        run.found.append(Issue(run.last_line, "order", msg))
    total = run.total_s
    if abs(total - p.cycle_time_s) > TIME_TOL_S + 1e-9 * m:
        msg = f"the blocks last {total:.6f} s, the header says {p.cycle_time_s:.6f} s"
        run.found.append(Issue(run.last_line, "order", msg))


def _check_words(run: _Run) -> None:
    """Tendon words that are not the image of a bending vector (beyond their rounding)."""
    space = run.program.space
    lim = WORD_RESIDUAL_QUANTS * space.quant_word
    bad = np.flatnonzero(run.blocks.word_residual > lim)
    run.flag(
        "words",
        bad,
        [
            f"the {space.kind} words are {_fmt(run.blocks.word_residual[k])} {space.unit} "
            "from any bending vector's"
            for k in bad
        ],
    )
    if space.kind != "bending" and run.m:
        run.worst["words"] = (float(run.blocks.word_residual.max()), lim, space.unit)


# --------------------------------------------------------------------------- limits and rates


def limit_excess(w: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """How far bending vectors are from any joints within the limits, rad per section.

    Args:
        w: ``(..., 6)`` bending vectors. limits: ``(6, 2)`` joint limits ``(lo, hi)``, rad.

    Returns:
        ``(..., 3)``: per section the smaller over its two joint representations
        ``(qd, |w|)`` and ``(qd -+ pi, -|w|)`` of the larger of ``|w| x`` (``qd`` outside its
        range) and (``qb`` outside its range); ``<= 0`` inside (its margin). A straight
        section has any ``qd``.
    """
    u, v = w[..., 0::2], w[..., 1::2]
    theta = np.hypot(u, v)
    qd = np.arctan2(v, u)
    lo_d, hi_d, lo_b, hi_b = limits[0::2, 0], limits[0::2, 1], limits[1::2, 0], limits[1::2, 1]

    def excess(qd_c: np.ndarray, qb_c: np.ndarray) -> np.ndarray:
        e_d = theta * np.maximum(lo_d - qd_c, qd_c - hi_d)
        e_b = np.maximum(lo_b - qb_c, qb_c - hi_b)
        return np.maximum(e_d, e_b)

    return np.minimum(excess(qd, theta), excess(qd - np.copysign(np.pi, qd), -theta))


def _check_limits(run: _Run) -> None:
    """Every sample of the motion (and every block) representable within the joint limits."""
    if not run.m:
        run.worst["limits"] = (None, 0.0, "deg past (<0: margin)")
        return
    lim = run.program.robot.joint_limits
    tol = LIMIT_TOL_RAD + 2.02 * float(run.program.space.quant_w.max())
    at_block = limit_excess(run.w, lim).max(axis=1)
    per = at_block.copy()
    if run.m > 1:
        between = [limit_excess(run.ws_at(j), lim).max(axis=(1, 2)) for j in run.pieces()]
        per[1:] = np.maximum(per[1:], np.concatenate(between))
    rows = np.flatnonzero(per > tol)
    msgs = []
    for k in rows:
        where = "at this block" if at_block[k] > tol else "between this block and the one before"
        sec = int(np.argmax(limit_excess(run.w[k], lim))) if at_block[k] > tol else -1
        sec_text = f" (section {sec + 1})" if sec >= 0 else ""
        msgs.append(f"joint limits exceeded by {math.degrees(per[k]):.6g} deg {where}{sec_text}")
    run.flag("limits", rows, msgs)
    run.worst["limits"] = (math.degrees(float(per.max())), 0.0, "deg past (<0: margin)")
    if run.m > 1:
        step = np.abs(np.diff(run.w, axis=0)).max() / SAMPLES_PER_BLOCK
        run.notes["limits"] = (
            f"{SAMPLES_PER_BLOCK} samples per block; |w| <= qb_max is convex (exact), the rest "
            f"moves <= {math.degrees(step):.3g} deg between samples"
        )


def _rates(
    t: np.ndarray, x: np.ndarray, eps: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Divided differences of ``x (M, n)`` of orders 1..3 scaled by k!: ``(estimate (M-k, n),
    rounding bound (M-k, n), index of the block each belongs to)``, from a rounding of at most
    ``eps (n,)`` per value; the block is the last one of the stencil."""
    out = []
    dd, err = x, np.broadcast_to(eps[None, :], x.shape)
    fact = 1.0
    for k in (1, 2, 3):
        span = (t[k:] - t[:-k])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            dd = (dd[1:] - dd[:-1]) / span
            err = (err[1:] + err[:-1]) / span
        fact *= k
        out.append((fact * dd, fact * err, np.arange(k, len(t))))
    return out


def _check_rate(
    run: _Run,
    name: str,
    unit: str,
    lim: np.ndarray,
    rate: tuple[np.ndarray, np.ndarray, np.ndarray],
    labels: Sequence[str],
) -> None:
    """One rate (``name``: velocity, acceleration or jerk) against its limit ``lim (n,)``.

    ``rate`` is ``(estimate, rounding bound, block index)`` from :func:`_rates`; ``labels``
    name the components.
    """
    est, err, at = rate
    if not len(at):
        run.worst.setdefault(name, (None, None, unit))
        return
    ok_dt = np.all(np.isfinite(est), axis=1)
    ratio = np.where(ok_dt[:, None], np.abs(est) / lim, 0.0)
    bad = ok_dt[:, None] & (np.abs(est) > lim * (1 + RATE_REL_TOL) + err)
    rows = np.flatnonzero(bad.any(axis=1))
    msgs = []
    for r in rows:
        j = int(np.argmax(np.where(bad[r], ratio[r], -1)))
        msgs.append(f"{name} of {labels[j]} is {_fmt(abs(est[r, j]))} {unit}, limit {_fmt(lim[j])}")
    run.flag(name, at[rows], msgs)
    if unit.startswith("rad"):
        if name == "velocity":
            zero = np.flatnonzero(~ok_dt)
            run.flag("order", at[zero], ["zero duration"] * len(zero))
            run.velocity_use[at] = ratio.max(axis=1)
        # The true maximum is at least |estimate| - rounding bound: report that.
        with np.errstate(invalid="ignore"):
            floor = np.where(ok_dt[:, None], np.maximum(np.abs(est) - err, 0.0), 0.0)
        at_max = np.unravel_index(np.argmax(floor / lim), floor.shape)
        run.worst[name] = (float(floor[at_max]), float(lim[at_max[1]]), unit)


def _check_rates(run: _Run) -> None:
    """Velocity, acceleration and jerk of ``w`` (and of tendon words) from divided differences
    over the block times."""
    if run.m < 2:
        return
    p, robot, space = run.program, run.program.robot, run.program.space
    names = ("velocity", "acceleration", "jerk")
    w_labels = [f"w{j + 1} ({'uv'[j % 2]}{j // 2 + 1})" for j in range(6)]
    limits = (robot.vel_limit, robot.acc_limit, robot.jerk_limit)
    units = ("rad/s", "rad/s^2", "rad/s^3")
    rates = _rates(run.blocks.times, run.w, space.quant_w * 1.01)
    for rate, lim, name, unit in zip(rates, limits, names, units, strict=True):
        _check_rate(run, name, unit, lim, rate, w_labels)
    if space.kind == "bending":
        return  # the words are w in degrees: the same check
    eps = np.full(len(space.names), space.quant_word * 1.01)
    rates = _rates(run.blocks.times, run.blocks.words, eps)
    for rate, key, name, k in zip(rates, ("vel", "acc", "jerk"), names, (1, 2, 3), strict=True):
        lim = p.header_floats(f"axis.{key}_limit")
        _check_rate(run, name, f"{space.unit}/s^{k}", lim, rate, space.names)


# --------------------------------------------------------------------------- targets


def _check_targets(run: _Run) -> None:
    """FK of every tool-path-point block against its target: tip position (or aim and
    standoff) and axis. Blocks between points are judged by the chord check instead."""
    if not run.m:
        return
    b, p = run.blocks, run.program
    T = p.robot.commanded_tool_pose(b.q)
    tip, ax = T[:, :3, 3], T[:, :3, 2]
    is_point = np.isin(b.kind, list(POINT_LETTERS))
    aim = np.isin(b.kind, list(AIM_LETTERS))
    # Aim blocks look at their target from a standoff along the axis: check the aim angle
    # and the standoff range; the others put the tip on the target.
    d = b.target_pos - tip
    standoff = np.einsum("ij,ij->i", d, ax)
    miss = np.linalg.norm(d - standoff[:, None] * ax, axis=1)
    pos_err = np.where(aim, miss, np.linalg.norm(d, axis=1))
    ax_err = angle_between(ax, unit_rows(np.where(aim[:, None], d, b.target_axis)))
    op_tol = np.array([o["position_mm"] for o in p.operations])
    pos_lim = op_tol[_op_index(run)]
    bad = np.flatnonzero(is_point & ~aim & (pos_err > pos_lim + run.quant_mm))
    run.flag(
        "position",
        bad,
        [
            f"tip {_fmt(pos_err[k])} mm from its target (tolerance {_fmt(pos_lim[k])} mm)"
            for k in bad
        ],
    )
    _check_standoff(run, aim, standoff)
    _check_axis(run, is_point, aim, ax_err, np.linalg.norm(b.target_axis, axis=1))
    judged = is_point & ~aim
    if judged.any():
        k = int(np.argmax(np.where(judged, pos_err / pos_lim, -np.inf)))
        run.worst["position"] = (float(pos_err[k]), float(pos_lim[k]), "mm")
    run.position_error = np.where(is_point, pos_err, 0.0)
    run.axis_error = np.where(is_point, ax_err, 0.0)


def _op_index(run: _Run) -> np.ndarray:
    """``(M,)`` each block's operation, clipped to the header's operations."""
    return np.clip(run.blocks.op, 0, len(run.program.operations) - 1)


def _check_standoff(run: _Run, aim: np.ndarray, standoff: np.ndarray) -> None:
    """Aim blocks: the tip's distance along the axis within the block's ``sr=`` range."""
    lo, hi = run.blocks.standoff_range[:, 0], run.blocks.standoff_range[:, 1]
    q = run.quant_mm
    bad = np.flatnonzero(aim & ~((standoff >= lo - q) & (standoff <= hi + q)))
    run.flag(
        "position",
        bad,
        [f"standoff {_fmt(standoff[k])} mm outside [{_fmt(lo[k])}, {_fmt(hi[k])}] mm" for k in bad],
    )


def _check_axis(
    run: _Run, is_point: np.ndarray, aim: np.ndarray, ax_err: np.ndarray, n_ax: np.ndarray
) -> None:
    """The tool axis within the block's ``ta`` of its target axis (aim: line of sight)."""
    axis_tol = run.blocks.axis_tol
    bad = np.flatnonzero(is_point & ((ax_err > axis_tol + QUANT_AXIS_RAD) | ~(n_ax >= 0.5)))
    run.flag(
        "axis",
        bad,
        [
            f"tool axis {math.degrees(ax_err[k]):.6g} deg from its "
            f"{'line of sight' if aim[k] else 'target'} "
            f"(tolerance {math.degrees(axis_tol[k]):.6g} deg)"
            for k in bad
        ],
    )
    if is_point.any():
        k = int(np.argmax(np.where(is_point, ax_err / np.maximum(axis_tol, 1e-300), -np.inf)))
        run.worst["axis"] = (math.degrees(ax_err[k]), math.degrees(axis_tol[k]), "deg")


def _check_feed(run: _Run) -> None:
    """Tip speed between consecutive blocks of a pass at most the operation's feed."""
    if not run.m:
        return
    b, tip = run.blocks, run.tip
    # Along a pass the tip runs at the feed at most: a chord is never longer than its arc.
    on_pass = np.isin(b.kind, list(ON_PASS_LETTERS))
    pair = np.flatnonzero(on_pass[1:] & on_pass[:-1] & (b.op[1:] == b.op[:-1])) + 1
    if not len(pair):
        return
    feed = np.array([o["feed_mm_s"] for o in run.program.operations])[_op_index(run)[pair]]
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.linalg.norm(tip[pair] - tip[pair - 1], axis=1) / b.duration[pair]
        lim = feed * (1 + FEED_REL_TOL) + 2 * run.quant_mm / b.duration[pair]
    over = np.flatnonzero(~(speed <= lim))
    run.flag(
        "feed",
        pair[over],
        [f"tip at {_fmt(speed[k])} mm/s on a pass, feed {_fmt(feed[k])} mm/s" for k in over],
    )
    k = int(np.argmax(speed / feed))
    run.worst["feed"] = (float(speed[k]), float(feed[k]), "mm/s")


# --------------------------------------------------------------------------- chords


def cut_chords(kind: np.ndarray, op: np.ndarray) -> np.ndarray:
    """``(K, 2)`` block indices ``(a, b)`` of consecutive cut points of a pass: ``C`` blocks of
    one operation with only ``I`` blocks between them."""
    cuts = np.flatnonzero(kind == "C")
    a, b = cuts[:-1], cuts[1:]
    # Between consecutive C blocks there is no other C: only I blocks iff no block that is
    # not an I lies strictly between them.
    not_i = np.concatenate([[0], np.cumsum(kind != "I")])
    keep = (op[a] == op[b]) & (not_i[b] - not_i[a + 1] == 0)
    return np.stack([a[keep], b[keep]], axis=1).astype(int)


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors ``(3,), (3,), t (...) -> (..., 3)`` on the great circle from ``a`` to ``b``."""
    om = math.acos(float(np.clip(a @ b, -1.0, 1.0)))
    if om < 1e-12:
        return np.broadcast_to(a, (*t.shape, 3)).copy()
    return (np.sin((1 - t) * om)[..., None] * a + np.sin(t * om)[..., None] * b) / math.sin(om)


def _chord_of_intervals(chords: np.ndarray) -> tuple[np.ndarray, ...]:
    """For the intervals inside chords ``(K, 2)``: ``(interval j (block j + 1 ends it), chord
    start a, chord end c)`` index arrays."""
    a, c = chords[:, 0], chords[:, 1]
    n = c - a
    # j runs a, a + 1, ..., c - 1 for each chord: the chord's start plus the rank within it.
    rank = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    return np.repeat(a, n) + rank, np.repeat(a, n), np.repeat(c, n)


def _check_chords(run: _Run) -> None:
    """Between consecutive cut points, the sampled tip within ``path_mm`` of their chord and
    the axis within the smaller ``ta`` of the slerp between their planned axes; in pieces of
    :data:`CHUNK_INTERVALS` intervals in the run's pool."""
    b = run.blocks
    if run.m < 2:
        return
    path_mm = run.program.tolerances["path_mm"]
    chords = cut_chords(b.kind, b.op)
    j, a, c = _chord_of_intervals(chords)
    pieces = list(run.pieces(np.arange(len(j))))
    work = [
        (
            run.program.robot,
            *run.piece_ends(j[p]),
            b.target_pos[a[p]],
            b.target_pos[c[p]],
            b.target_axis[a[p]],
            b.target_axis[c[p]],
            np.minimum(b.axis_tol[a[p]], b.axis_tol[c[p]]),
        )
        for p in pieces
    ]
    dev = np.zeros(run.m)
    over = np.full(run.m, -np.inf)
    spacing = 0.0
    for p, (d, o, sp) in zip(pieces, run.pool.map(_chord_piece, work), strict=True):
        dev[j[p] + 1], over[j[p] + 1], spacing = d, o, max(spacing, sp)
    run.deviation = dev
    lim = path_mm + run.quant_mm
    bad = np.flatnonzero(dev > lim)
    run.flag(
        "chord",
        bad,
        [
            f"tip {_fmt(dev[k])} mm from the chord between its cut points (path tolerance "
            f"{_fmt(path_mm)} mm)"
            for k in bad
        ],
    )
    bad = np.flatnonzero(over > QUANT_AXIS_RAD)
    run.flag(
        "chord_axis",
        bad,
        [f"tool axis {math.degrees(over[k]):.6g} deg beyond ta from the slerped axis" for k in bad],
    )
    if len(chords):
        run.worst["chord"] = (float(dev.max()), path_mm, "mm")
        run.worst["chord_axis"] = (math.degrees(float(over.max())), 0.0, "deg past ta")
        run.notes["chord"] = (
            f"{len(chords)} chords, {SAMPLES_PER_BLOCK} samples per block; the tip moves "
            f"<= {spacing:.3g} mm between samples"
        )


def _chord_piece(_job: Any, piece: tuple[Any, ...]) -> tuple[np.ndarray, np.ndarray, float]:
    """One piece of :func:`_check_chords` (any process): ``(robot, w0, w1 (J, 6), frac (S,),
    chord start and end positions pa, pc (J, 3) mm and axes ua, uc (J, 3), ta (J,) rad)`` ->
    the tip's largest distance from the chord ``(J,)`` mm, the axis's largest excess over
    ``ta`` ``(J,)`` rad, and the largest tip step between samples, mm."""
    robot, w0, w1, frac, pa, pc, ua, uc, ta = piece
    tip, ax = tip_axis(robot, _samples(w0, w1, frac))  # (J, S, 3)
    pa, d = pa[:, None], (pc - pa)[:, None]
    den = np.maximum(np.einsum("jsi,jsi->js", d, d), 1e-300)
    tau = np.clip(np.einsum("jsi,jsi->js", tip - pa, d) / den, 0.0, 1.0)
    dev = np.linalg.norm(tip - (pa + tau[..., None] * d), axis=-1).max(axis=1)
    ang = angle_between(ax, _slerp_rows(unit_rows(ua), unit_rows(uc), tau))
    over = (ang - ta[:, None]).max(axis=1)
    return dev, over, float(np.linalg.norm(np.diff(tip, axis=1), axis=-1).max())


def _slerp_rows(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Row-wise :func:`slerp`: unit ``a, b (J, 3)``, ``t (J, S)`` -> ``(J, S, 3)``."""
    om = np.arccos(np.clip(np.einsum("ji,ji->j", a, b), -1.0, 1.0))[:, None]
    small = om < 1e-12
    s = np.where(small, 1.0, np.sin(om))
    wa = np.where(small, 1.0 - t, np.sin((1 - t) * om) / s)
    wb = np.where(small, t, np.sin(t * om) / s)
    out = wa[..., None] * a[:, None] + wb[..., None] * b[:, None]
    return unit_rows(out.reshape(-1, 3)).reshape(out.shape)


# --------------------------------------------------------------------------- with a job


def _check_job(run: _Run) -> None:
    """With a job: every header value it determines, and the point targets against its tool
    path."""
    if run.job is None:
        return
    job, p = run.job, run.program
    if job.sha256 != p.header.get("job.sha256"):
        msg = "the job file is not the one the program was made from (job.sha256)"
        run.flag_line(run.header_line("job.sha256"), "job", msg)
    want = {"job.name": safe_name(job.name), **robot_header(job.robot, job_meta(job), p.space)}
    for key, value in want.items():
        if p.header.get(key) != value:
            msg = f"header {key} = {p.header.get(key)} but the job gives {value}"
            run.flag_line(run.header_line(key), "job", msg)
    for key in sorted(set(CALIBRATION_KEYS) & set(p.header) - set(want)):
        msg = f"header {key} = {p.header[key]} but the job's robot has no calibration"
        run.flag_line(run.header_line(key), "job", msg)
    toolpaths = run.toolpaths if run.toolpaths is not None else _build_toolpaths(job)
    if len(toolpaths) != len(p.operations):
        msg = f"{len(p.operations)} operations, the job has {len(toolpaths)}"
        run.flag_line(run.header_line("operation.0"), "job", msg)
    for k, (spec, tp) in enumerate(zip(job.operations, toolpaths, strict=False)):
        if k < len(p.operations):
            _compare_operation(run, k, spec, tp)


def _build_toolpaths(job: Job) -> list[ToolPath]:
    from .toolpath import build

    return [build(op, job) for op in job.operations]


def _compare_operation(run: _Run, k: int, spec: Any, tp: ToolPath) -> None:
    """Operation ``k``'s header fields and its point blocks' targets against the job's."""
    job, p = run.job, run.program
    assert job is not None
    line = run.header_line(f"operation.{k}")
    want = OperationHeader(
        spec.name,
        spec.type,
        "",
        float(spec.feed_mm_s or job.feed_mm_s),
        job.tolerances_for(spec).position_mm,
        len(tp.positions),
        bool(np.any(tp.touching)),
        float(getattr(spec, "dwell_s", 0.0) or 0.0),
    ).fields()
    have = {key: str(v) for key, v in _raw_fields(p.header[f"operation.{k}"]).items()}
    # more points than the job's: the planner's waypoints, each checked in _compare_targets
    more = have.get("points", "").isdigit() and int(have["points"]) > len(tp.positions)
    for key, value in want.items():
        if key == "points" and more:
            continue
        if key != "strategy" and have.get(key) != value:
            msg = f"header operation.{k} {key}={have.get(key)} but the job gives {value}"
            run.flag_line(line, "job", msg)
    _compare_targets(run, k, tp)


def _raw_fields(raw: str) -> dict[str, str]:
    return dict(kv.split("=", 1) for kv in raw.split() if "=" in kv)


def _compare_targets(run: _Run, k: int, tp: ToolPath) -> None:
    """Point blocks of operation ``k``: ``p``, ``a``, ``ta``, ``sr`` as the job's tool path.

    The program may hold more points than the job's tool path: the waypoints the planner
    inserts to mend the motion (hrsa_cam.planner: a pass refined, a retract kept off the
    part, a pass split at a branch change). A point that is not the job's next one is taken
    for a waypoint only if its target lies on the chord between the job's two points around
    it (position within 1e-5 mm of the segment, axis on the arc between the two axes within
    1e-7 rad, ``ta`` their smaller), or for a split's (:func:`_split_points`); every job point
    must still appear, in order.
    """
    b = run.blocks
    blk = np.flatnonzero((b.op == k) & (b.point >= 0))
    if not len(blk):
        return
    # one row per program point (a dwell repeats its station's point): its first block
    points, first = np.unique(b.point[blk], return_index=True)
    idx = blk[first]
    job_of = _align_points(b, idx, tp)
    at = np.searchsorted(points, b.point[blk])
    mapped = job_of[at] >= 0
    bad = np.zeros(len(blk), dtype=bool)
    rows_m = blk[mapped]
    bad[mapped] = ~_same_targets(b, rows_m, tp, job_of[at][mapped])
    bad[~mapped] = job_of[at][~mapped] == -1  # -2: a waypoint on the chord
    rows = blk[bad]
    run.flag(
        "job",
        rows,
        [f"target of tool-path point {b.point[j]} is not the job's" for j in rows],
    )
    waypoints = int(np.sum(job_of == -2))
    if len(idx) - waypoints != len(tp.positions):
        msg = (
            f"{len(idx)} tool-path points ({waypoints} waypoints), the job has {len(tp.positions)}"
        )
        run.flag("job", blk[-1:], [msg])


def _align_points(b: Any, idx: np.ndarray, tp: ToolPath) -> np.ndarray:
    """``(len(idx),)`` the job's tool-path point each program point ``idx`` (rows of its first
    block) carries, ``-2`` for a waypoint on the chord between two job points, ``-1`` for a
    target that is neither (see :func:`_compare_targets`)."""
    n = len(tp.positions)
    extra = len(idx) - n
    ax = unit_rows(b.target_axis[idx])
    job_of = np.full(len(idx), -1)
    off, i = 0, 0
    while i < len(idx):  # one vectorised comparison per waypoint found (few: mends only)
        j = np.arange(i, len(idx)) - off
        ok = (j < n) & _same_targets(b, idx[i:], tp, np.clip(j, 0, n - 1))
        if off >= extra:  # no waypoint left to find: the rest is compared as it stands
            job_of[i:] = np.where(ok, j, -1)
            break
        miss = np.flatnonzero(~ok)
        stop = len(ok) if not len(miss) else int(miss[0])
        job_of[i : i + stop] = j[:stop]
        i += stop
        if i == len(idx):
            break
        split = _split_points(b, idx, i, ax)
        if 0 < split <= extra - off:
            job_of[i : i + split] = -2  # a pass split: off the job's path, back on it
            off += split
            i += split
            continue
        ja = i - off - 1
        if (
            off < extra
            and 0 <= ja < n - 1
            and _on_chord(b.target_pos[idx[i]], ax[i], float(b.axis_tol[idx[i]]), tp, ja)
        ):
            off += 1  # a waypoint between job points ja and ja + 1
            job_of[i] = -2
        i += 1
    return job_of


def _split_points(b: Any, idx: np.ndarray, i: int, ax: np.ndarray) -> int:
    """How many program points from ``i`` are a planner's pass split (0 if none): after a cut
    point, a retract, links and an approach (``R``, ``L``, ``A`` blocks, waypoints included)
    whose targets all lie on its tool axis behind it, with its axis, then a cut point with its
    target again: the pass ends there and starts again at the same position (another branch).
    """
    if i == 0 or b.kind[idx[i]] != "R" or b.kind[idx[i - 1]] != "C":
        return 0
    p0, a0 = b.target_pos[idx[i - 1]], ax[i - 1]
    k = i
    while k < len(idx) and b.kind[idx[k]] in ("R", "L", "A"):
        d = b.target_pos[idx[k]] - p0
        back = -float(d @ a0)
        if back < 0.0 or np.linalg.norm(d + back * a0) > 1e-5 or angle_between(ax[k], a0) > 1e-7:
            return 0
        k += 1
    if k == len(idx) or b.kind[idx[k - 1]] != "A" or b.kind[idx[k]] != "C":
        return 0
    same = np.linalg.norm(b.target_pos[idx[k]] - p0) <= 1e-5 and angle_between(ax[k], a0) <= 1e-7
    return k - i + 1 if same else 0


def _same_targets(b: Any, rows: np.ndarray, tp: ToolPath, i: np.ndarray) -> np.ndarray:
    """``(len(rows),)`` bool: blocks ``rows`` carry the job's targets of tool-path points ``i``."""
    # written as "not over" so that a NaN (a field the block does not carry) is no mismatch
    same = ~(np.linalg.norm(b.target_pos[rows] - tp.positions[i], axis=1) > 1e-5)
    same &= ~(angle_between(unit_rows(b.target_axis[rows]), tp.axes[i]) > 1e-7)
    same &= ~(np.abs(b.axis_tol[rows] - tp.axis_tol[i]) > math.radians(1e-5))
    if tp.standoff_range is not None:
        sr = b.standoff_range[rows]
        has = ~np.isnan(sr[:, 0])
        same &= ~(has & (np.abs(sr - tp.standoff_range[i]).max(axis=1) > 1e-5))
    return same


def _on_chord(p: np.ndarray, a: np.ndarray, ta: float, tp: ToolPath, j: int) -> bool:
    """The target ``p (3,)``, axis ``a (3,)``, ``ta`` rad lies strictly between the job's
    tool-path points ``j`` and ``j + 1`` (a planner waypoint; see :func:`_compare_targets`)."""
    p0, p1 = tp.positions[j], tp.positions[j + 1]
    d = p1 - p0
    t = float(np.dot(p - p0, d) / max(float(np.dot(d, d)), 1e-300))
    on_line = float(np.linalg.norm(p0 + t * d - p)) <= 1e-5 and 0.0 < t < 1.0
    a0, a1 = tp.axes[j : j + 2]
    gap = float(angle_between(a0, a) + angle_between(a, a1) - angle_between(a0, a1))
    ta_ok = abs(ta - float(min(tp.axis_tol[j], tp.axis_tol[j + 1]))) <= math.radians(1e-5)
    return on_line and gap <= 1e-7 and ta_ok


def _part_keep_out(job: Job) -> Any:
    """The part as a :class:`~hrsa_cam.confinement.MeshKeepOut` (None without a part)."""
    from .confinement import MeshKeepOut

    if job.part is None:
        return None
    for ko in job.confinement.keep_outs:
        if isinstance(ko, MeshKeepOut) and ko.mesh is job.part:
            return ko
    return MeshKeepOut(job.part)


def gouge_tolerance_mm(job: Job) -> float:
    """How far the tool's solid may enter the part, mm: ``tolerances.gouge_mm``, by default
    ``path_mm``."""
    return float(job.tolerances.gouge_mm)  # Tolerances.from_spec resolved the default


def _tool_margin(robot: Robot, job: Job) -> Callable[[np.ndarray], np.ndarray] | None:
    """``margin(w (K, 6)) -> (K,)`` mm: the job's tool solid
    (:meth:`hrsa_cam.tool.ToolSolid.gouge_margin`) at the poses that ``robot`` (the
    program's) commands for bending vectors ``w``, against the job's part; None without a
    part."""
    from .tool import ToolSolid

    part = _part_keep_out(job)
    if part is None:
        return None
    solid = ToolSolid.from_job(job)

    def margin(w: np.ndarray) -> np.ndarray:
        frames = robot.commanded_tool_pose(kin.from_bending_vector(w))
        return np.asarray(solid.gouge_margin(frames, part), float)

    return margin


def block_gouge_margin(program: Program, job: Job) -> np.ndarray | None:
    """The tool's gouge margin at each block of a program, mm ``(M,)``: its solid at the pose
    that FK of the block's words commands, against the job's part (negative: into the part by
    that much), as :func:`verify_program` samples it along the motion; None without a part."""
    margin = _tool_margin(program.robot, job)
    if margin is None:
        return None
    return margin(np.asarray(program.blocks.w, dtype=float).reshape(-1, 6))


def _check_gouge(run: _Run) -> None:
    """With a job: the tool's solid (:meth:`hrsa_cam.tool.ToolSolid.gouge_margin`: its end,
    sphere, disk or torus, and the shank) against the part at every sample of every block."""
    if run.job is None or run.m < 1:
        return
    from .tool import ToolSolid

    job, robot = run.job, run.program.robot
    margin = _tool_margin(robot, job)
    if margin is None:
        run.notes["gouge"] = "no part"
        return
    gouge_mm = gouge_tolerance_mm(job)
    solid = ToolSolid.from_job(job)
    if run.m > 1:
        pieces = [(robot, *run.piece_ends(j)) for j in run.pieces()]
        per_block = np.concatenate([[np.inf], *run.pool.map(_gouge_piece, pieces)])
    else:
        per_block = margin(run.w)
    bad = np.flatnonzero(per_block < -gouge_mm)
    run.flag(
        "gouge",
        bad,
        [
            f"tool {_fmt(-per_block[k])} mm into the part at or before this block "
            f"(gouge tolerance {_fmt(gouge_mm)} mm)"
            for k in bad
        ],
    )
    run.worst["gouge"] = (float(per_block.min()), -gouge_mm, "mm margin")
    run.notes["gouge"] = (
        f"the {solid.kind} tool's solid at {SAMPLES_PER_BLOCK} samples per block; certified "
        f"per sample within {solid.bound_mm:.3g} mm"
    )


def _gouge_piece(job: Job, piece: tuple[Robot, np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """One piece of :func:`_check_gouge` (here or in a worker, whose ``job`` is the portable
    one): ``(robot, w0 (J, 6), w1 (J, 6), frac (S,))`` -> ``(J,)`` mm, the least margin of
    the tool's solid over the samples of each interval."""
    robot, w0, w1, frac = piece
    margin = _tool_margin(robot, job)
    if margin is None:  # pragma: no cover - the caller found a part
        raise ValueError("a gouge piece of a job without a part")
    return margin(_samples(w0, w1, frac).reshape(-1, 6)).reshape(len(w0), -1).min(axis=1)


def _touching(program: Program) -> tuple[np.ndarray, np.ndarray]:
    """Where the body's contact exemption applies: ``(M,)`` per block and ``(M - 1,)`` per
    interval between blocks (the one rule the planner judges by, :mod:`hrsa_cam.planner`).

    A touching configuration is a cut point of a touching operation, or a waypoint the
    planner put into a retract or approach (an ``R`` block followed by another ``R`` of the
    same retract, an ``A`` preceded by another ``A`` of the same approach; link waypoints are
    ``L``). A point-to-point move between two point blocks is judged with the exemption
    where either end touches: it leaves or reaches the surface there. The approach's first
    and the retract's last point (at standoff) and the links between passes are not exempt.
    """
    b = program.blocks
    op_touch = np.array([bool(o.get("touching", True)) for o in program.operations])
    op_ok = op_touch[np.clip(b.op, 0, len(op_touch) - 1)]
    on_pass = np.isin(b.kind, list(ON_PASS_LETTERS)) & op_ok
    pts = np.flatnonzero(np.isin(b.kind, list(POINT_LETTERS)) | on_pass)
    if not len(pts):
        return on_pass, on_pass[1:] & on_pass[:-1]
    k, op = b.kind[pts], b.op[pts]
    t = on_pass[pts].copy()
    same_next = np.r_[op[1:] == op[:-1], False]
    same_prev = np.r_[False, op[1:] == op[:-1]]
    r_way = (k == "R") & np.r_[k[1:] == "R", False] & same_next
    a_way = (k == "A") & np.r_[False, k[:-1] == "A"] & same_prev
    for _ in range(len(pts)):
        grown = t | (r_way & np.r_[False, t[:-1]] & same_prev)
        grown |= a_way & np.r_[grown[1:], False] & same_next
        if np.array_equal(grown, t):
            break
        t = grown
    touch_pt = np.zeros(len(b.kind), dtype=bool)
    touch_pt[pts] = t
    idx = np.arange(len(b.kind))
    is_pt = np.zeros(len(b.kind), dtype=bool)
    is_pt[pts] = True
    prev_pt = np.maximum.accumulate(np.where(is_pt, idx, 0))
    next_pt = np.minimum.accumulate(np.where(is_pt, idx, len(b.kind) - 1)[::-1])[::-1]
    seg = touch_pt[prev_pt] | touch_pt[next_pt]  # per block: its move's exemption
    interval = touch_pt[prev_pt[:-1]] | touch_pt[next_pt[1:]]
    blocks = np.where(is_pt, touch_pt, seg) | on_pass
    return blocks, interval | (on_pass[1:] & on_pass[:-1])


def _check_clearance(run: _Run) -> None:
    """With a job: the arm's body at the blocks and at :data:`SAMPLES_PER_BLOCK` samples of
    every interval the blocks' own clearance does not already rule out."""
    if run.job is None or not run.m:
        run.notes.setdefault("clearance", "no job given")
        return
    pr, w = run.program.robot, run.w
    touching, across = _touching(run.program)
    c_per, sec_per, tol_mm = _clearance_at_blocks(run, touching)
    n_dense = 0
    if run.m > 1:
        # An interval whose ends clear the margin by more than the body can move cannot enter it.
        reach = interval_body_travel(pr, w)
        c_end = np.minimum(c_per[1:], c_per[:-1])
        same = (touching[1:] == across) & (touching[:-1] == across)
        dense = np.flatnonzero(~(same & (c_end - tol_mm > reach)))
        n_dense = len(dense)
        _clearance_between(run, dense, across, c_per, sec_per)
    bad = np.flatnonzero(c_per < 0)
    run.flag(
        "clearance",
        bad,
        [
            f"arm body {_fmt(-c_per[k])} mm inside the keep-out margin at or before this block "
            f"(section {int(sec_per[k]) + 1})"
            for k in bad
        ],
    )
    finite = c_per[np.isfinite(c_per)]
    run.worst["clearance"] = (float(finite.min()) if len(finite) else None, 0.0, "mm")
    run.notes["clearance"] = (
        f"{run.m} blocks; {n_dense} of {max(run.m - 1, 0)} intervals sampled "
        f"{SAMPLES_PER_BLOCK} times (the others cleared by the motion bound)"
    )


def interval_body_travel(robot: Robot, w: np.ndarray) -> np.ndarray:
    """``(M - 1,)`` mm: how far any point of the arm's body can move from its place at either
    end of each interval between commanded bending vectors ``w (M, 6)`` (moving on a line).

    Per section ``k``: ``|delta w_k|`` (of the actual bending, a linear image of the words)
    times the arm's length from section ``k``'s base on. A change of ``w_k`` turns everything
    past the section's tip by at most ``|delta w_k|`` (at most the rest of the arm away) and
    moves the tip by at most ``L_k / 2`` times it (the derivative of the arc's end), and the
    bound holds along the line, so for the whole interval."""
    dw = np.linalg.norm(np.diff(robot.actual_bending(w), axis=0).reshape(-1, 3, 2), axis=2)
    beyond = np.cumsum(np.asarray(robot.lengths, float)[::-1])[::-1]  # (3,) base of k to end
    return dw @ beyond


def _clearance_at_blocks(run: _Run, touching: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The body's clearance at the blocks ``(M,)`` mm, its sections ``(M,)`` and the largest
    tolerance of the search, mm; in pieces of :data:`CHUNK_INTERVALS` blocks in the run's
    pool (each configuration's search is its own, so the pieces give the whole's values)."""
    pr = run.program.robot
    q = pr.actual_joints(run.blocks.q)
    cuts = parallel.slices(run.m, CHUNK_INTERVALS)
    parts = run.pool.map(_block_clearance_piece, [(pr, q[c], touching[c]) for c in cuts])
    clearance = np.concatenate([p[0] for p in parts])
    section = np.concatenate([p[1] for p in parts])
    return clearance, section, max(p[2] for p in parts)


def _block_clearance_piece(
    job: Job, piece: tuple[Robot, np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, float]:
    """One piece of :func:`_clearance_at_blocks`: ``(robot, q (N, 6) actual joints, touching
    (N,))`` -> ``(clearance (N,) mm, section (N,), tolerance mm)``."""
    robot, q, touching = piece
    res = job.confinement.body_clearance(robot, q, touching=touching)
    return res.clearance, res.section, res.tolerance_mm


def _clearance_between(
    run: _Run, dense: np.ndarray, across: np.ndarray, c_per: np.ndarray, sec_per: np.ndarray
) -> None:
    """The body's clearance at the interior samples of the intervals ``dense``, in pieces of
    :data:`CHUNK_INTERVALS` in the run's pool; lowers ``c_per`` and ``sec_per`` ``(M,)`` of
    the blocks ``j + 1`` that end them where a sample is closer."""
    pr = run.program.robot
    pieces = list(run.pieces(dense))
    work = [(pr, *run.piece_ends(j), across[j]) for j in pieces]
    for j, (c, sec) in zip(pieces, run.pool.map(_interval_clearance_piece, work), strict=True):
        better = c < c_per[j + 1]
        c_per[j + 1] = np.where(better, c, c_per[j + 1])
        sec_per[j + 1] = np.where(better, sec, sec_per[j + 1])


def _interval_clearance_piece(
    job: Job, piece: tuple[Robot, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """One piece of :func:`_clearance_between`: ``(robot, w0 (J, 6), w1 (J, 6), frac (S,),
    touching (J,))`` -> the least clearance over each interval's interior samples ``(J,)`` mm
    and its section ``(J,)``."""
    robot, w0, w1, frac, touching = piece
    ws = _samples(w0, w1, frac)[:, 1:-1].reshape(-1, 6)
    touch = np.repeat(touching, len(frac) - 2)
    q_actual = kin.from_bending_vector(robot.actual_bending(ws))
    between = job.confinement.body_clearance(robot, q_actual, touching=touch)
    n = len(w0)
    c = between.clearance.reshape(n, -1)
    k = np.argmin(c, axis=1)
    return c[np.arange(n), k], between.section.reshape(n, -1)[np.arange(n), k]


#: The checks in the order they run: ``(progress label, check)``. Each check appends its
#: violations to the run (in block order) and may set its summary values.
CHECK_TABLE: tuple[tuple[str, Callable[[_Run], None]], ...] = (
    ("checksum", _check_checksum),
    ("header", _check_header),
    ("order", _check_order),
    ("words", _check_words),
    ("limits", _check_limits),
    ("rates", _check_rates),
    ("fk", _check_targets),
    ("feed", _check_feed),
    ("chords", _check_chords),
    ("job", _check_job),
    ("gouge", _check_gouge),
    ("clearance", _check_clearance),
)


def verify_program(
    program: Program,
    job: Job | None = None,
    *,
    toolpaths: Sequence[ToolPath] | None = None,
    progress: ProgressFn | None = None,
    jobs: int = 1,
) -> VerifyReport:
    """Check a parsed program; see the module docstring for what is checked.

    Args:
        program: from :func:`hrsa_cam.program.read_program`.
        job: optional :class:`~hrsa_cam.job.Job`: adds the header and tool-path comparison,
            the gouge and the clearance checks.
        toolpaths: the job's tool paths, one per operation, if already built (else built).
        progress: optional ``progress(done, total, label)``.
        jobs: processes (``0``: every core) for the gouge and clearance checks, in pieces of
            :data:`CHUNK_INTERVALS` intervals (or blocks) whatever ``jobs`` is, so the report
            is the same for any ``jobs`` (:mod:`hrsa_cam.parallel`); 1 runs here. Where a
            pool is already open for ``job`` (:func:`hrsa_cam.pipeline.run_job`'s), the
            checks run in it and ``jobs`` is not used. Without a job nothing runs in a pool.
    """
    from .confinement import portable

    jobs = parallel.resolve_jobs(jobs)  # a bad value fails even where a pool is open
    run = _Run.from_program(program, job, toolpaths)
    # The job's pool (its context is the job); without a job no check has pieces for one.
    pool = (
        parallel.pool_for(job, jobs, job, portable=portable, preload=(__name__,))
        if job is not None
        else parallel.Pool(1)
    )
    with pool as run.pool:
        for done, (label, check) in enumerate(CHECK_TABLE):
            if progress:
                progress(done, len(CHECK_TABLE), label)
            check(run)
    if progress:
        progress(len(CHECK_TABLE), len(CHECK_TABLE), "done")
    found = sorted(
        run.found, key=lambda v: (v.line, CHECKS.index(v.check) if v.check in CHECKS else 99)
    )
    return VerifyReport(
        file=program.file,
        blocks=run.m,
        violations=tuple(found),
        checks=_summaries(run),
        cycle_time_s=run.total_s,
        position_error=run.position_error,
        axis_error=run.axis_error,
        deviation=run.deviation,
        velocity_use=run.velocity_use,
    )


def _summaries(run: _Run) -> tuple[CheckSummary, ...]:
    """One :class:`CheckSummary` per name in :data:`CHECKS`."""
    counts = dict.fromkeys(CHECKS, 0)
    for v in run.found:
        counts[v.check] = counts.get(v.check, 0) + 1
    checks = []
    for c in CHECKS:
        wv, lv, unit = run.worst.get(c, (None, None, ""))
        checks.append(CheckSummary(c, counts.get(c, 0), wv, lv, unit, run.notes.get(c, "")))
    return tuple(checks)
