"""Independent check of a program: everything is re-derived from the program text alone.

Checks (each violation names its line):

- ``syntax``, ``structure``, ``truncated``: what the strict parser found.
- ``checksum``: SHA-256 of the body against the footer.
- ``order``: N words ``1..M`` in order, the G0 first, the ``t=`` of each target against the
  block durations, operations and tool-path points in non-decreasing order, the block count and
  cycle time against the header.
- ``limits``: folded joints in ``[-90, 90]`` deg and within the recorded joint limits.
- ``velocity``, ``acceleration``, ``jerk``: divided differences of ``w`` over the block times.
  For a trajectory whose jerk is bounded (C2, piecewise-smooth third derivative) the k-th
  divided difference times ``k!`` is a weighted average of the k-th derivative (Peano kernel
  theorem; the kernel is a non-negative B-spline), so the estimates never exceed the true
  maxima: a reported violation is real. The tolerance added is the exact worst-case effect of
  the axis words' rounding on each difference, plus ``1e-6`` relative.
- ``feed``: tip speed between consecutive blocks of a pass (chord over duration) at most the
  operation's feed, plus 0.1 %.
- ``position``, ``axis``: FK of every block against its target: tool-path points within their
  operation's position tolerance, blocks between points within the path tolerance, the axis
  within the block's ``ta``; plus :data:`QUANT_MM` / :data:`QUANT_AXIS_RAD` for rounding.
- ``path``: tip deviation between consecutive blocks under linear-in-``w`` interpolation,
  at :data:`hrsa_cam.blocks.CHORD_FRACTIONS`, from the segment between their targets.
- ``clearance`` (with a job): the arm's body at every block and between blocks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import kinematics as kin
from .blocks import CHORD_FRACTIONS, chord_deviation
from .constants import JOINT_NAMES
from .geometry import angle_between, unit_rows
from .kinds import AIM_LETTERS, INTERPOLATED_MOVE, ON_PASS_LETTERS, POINT_LETTERS
from .program import Blocks, Issue, Program
from .progress import ProgressFn

if TYPE_CHECKING:
    from .job import Job

__all__ = ["QUANT_AXIS_RAD", "QUANT_MM", "CheckSummary", "VerifyReport", "verify_program"]

#: Rounding allowance on tip positions, mm: 6-decimal degrees are <= 8.7e-9 rad per joint,
#: <= 2.3e-8 rad per bending-vector component, under 5e-5 mm at the tip of a 300 mm arm.
QUANT_MM = 1e-4
#: Rounding allowance on tool-axis angles, rad.
QUANT_AXIS_RAD = 5e-7
#: Largest rounding of a joint angle in an axis word, rad (half of the last decimal).
QUANT_Q_RAD = math.radians(0.5e-6)
#: Allowed difference between a block's ``t=`` and its start plus its duration, s.
TIME_TOL_S = 2e-6
#: Allowed excess of the tip speed over the feed along a pass (a chord is never longer than
#: its arc, so this only absorbs the time law's estimate of the curve's length).
FEED_REL_TOL = 1e-3
#: Relative slack on the rate limits (floating-point evaluation of the differences).
RATE_REL_TOL = 1e-6

CHECKS = (
    "syntax",
    "structure",
    "truncated",
    "checksum",
    "order",
    "limits",
    "velocity",
    "acceleration",
    "jerk",
    "feed",
    "position",
    "axis",
    "path",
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
        position_error: ``(M,)`` mm, FK tip against each block's target.
        axis_error: ``(M,)`` rad.
        deviation: ``(M,)`` mm, chord deviation of the interval ending at each block.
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


def _rates(
    t: np.ndarray, w: np.ndarray, eps: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Divided differences of orders 1..3 scaled by k!: ``(estimate (M-k, 6), rounding bound
    (M-k, 6), index of the block each belongs to)``; the block is the last one of the stencil."""
    out = []
    dd, err = w, np.broadcast_to(eps[:, None], w.shape)
    fact = 1.0
    for k in (1, 2, 3):
        span = (t[k:] - t[:-k])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            dd = (dd[1:] - dd[:-1]) / span
            err = (err[1:] + err[:-1]) / span
        fact *= k
        out.append((fact * dd, fact * err, np.arange(k, len(t))))
    return out


#: ``worst[check] = (worst value, its limit, unit)`` of the summary rows.
Worst = dict[str, tuple[float | None, float | None, str]]


@dataclass(eq=False)
class _Run:
    """What the checks share: the program, its blocks' joints, and what earlier checks derived.

    ``found`` collects the violations in the order the checks run; ``worst`` the summary values.
    ``w`` ``(M, 6)`` rad; ``tip`` ``(M, 3)`` mm and ``chord_ref`` ``(M, 3)`` mm (the tip
    positions the path check measures chords against) come from the target check.
    """

    program: Program
    job: Job | None
    q: np.ndarray
    w: np.ndarray
    found: list[Issue]
    worst: Worst = field(default_factory=dict)
    velocity_use: np.ndarray = field(default_factory=lambda: np.zeros(0))
    position_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    axis_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    deviation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tip: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    chord_ref: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    clearance_note: str = "no job given"

    @classmethod
    def from_program(cls, program: Program, job: Job | None) -> _Run:
        m = len(program.blocks)
        q = program.blocks.q
        w = kin.to_bending_vector(q) if m else np.zeros((0, 6))
        run = cls(program, job, q, w, list(program.issues))
        run.velocity_use, run.deviation = np.zeros(m), np.zeros(m)
        return run

    @property
    def blocks(self) -> Blocks:
        return self.program.blocks

    @property
    def m(self) -> int:
        return len(self.program.blocks)

    @property
    def total_s(self) -> float:
        """Sum of the block durations, s."""
        return float(self.blocks.times[-1]) if self.m else 0.0

    @property
    def last_line(self) -> int:
        """The line a whole-program issue is reported at: the last block's, or the file's end."""
        return int(self.blocks.line[-1]) if self.m else self.program.n_lines

    def flag(self, check: str, idx: np.ndarray, msgs: list[str]) -> None:
        """One issue per block index in ``idx``, at the block's line."""
        for k, msg in zip(idx, msgs, strict=True):
            self.found.append(Issue(int(self.blocks.line[k]), check, msg))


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


def _check_order(run: _Run) -> None:
    """Numbers, times and order of the blocks; the block count and cycle time of the header."""
    p, m = run.program, run.m
    _check_numbers(run)
    if m:
        _check_sequence(run)
    if m != p.declared_blocks:
        msg = f"{m} blocks, the header declares {p.declared_blocks}"
        run.found.append(Issue(run.last_line, "order", msg))
    total = run.total_s
    if abs(total - p.cycle_time_s) > TIME_TOL_S + 1e-9 * m:
        msg = f"the blocks last {total:.6f} s, the header says {p.cycle_time_s:.6f} s"
        run.found.append(Issue(run.last_line, "order", msg))


def _check_limits(run: _Run) -> None:
    """Folded joints within ``[-90, 90]`` deg and the recorded joint limits."""
    q, robot = run.q, run.program.robot
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    qt = QUANT_Q_RAD * 1.01
    over = (q < lo - qt) | (q > hi + qt) | (np.abs(q) > np.pi / 2 + qt)
    rows = np.flatnonzero(over.any(axis=1))
    msgs = []
    for k in rows:
        j = int(np.flatnonzero(over[k])[0])
        msgs.append(
            f"{JOINT_NAMES[j]} = {math.degrees(q[k, j]):.6f} deg outside "
            f"[{math.degrees(lo[j]):.6f}, {math.degrees(hi[j]):.6f}] deg"
        )
    run.flag("limits", rows, msgs)
    if run.m:
        excess = float(np.maximum(lo - q, q - hi).max())
        run.worst["limits"] = (math.degrees(excess), 0.0, "deg past (<0: margin)")
    else:
        run.worst["limits"] = (None, 0.0, "deg past (<0: margin)")


def _check_rate(
    run: _Run,
    name: str,
    unit: str,
    lim: np.ndarray,
    rate: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """One rate (``name``: velocity, acceleration or jerk) against its limit ``lim (6,)``.

    ``rate`` is ``(estimate, rounding bound, block index)`` from :func:`_rates`.
    """
    est, err, at = rate
    if not len(at):
        run.worst[name] = (None, None, unit)
        return
    ok_dt = np.all(np.isfinite(est), axis=1)
    ratio = np.where(ok_dt[:, None], np.abs(est) / lim, 0.0)
    bad = ok_dt[:, None] & (np.abs(est) > lim * (1 + RATE_REL_TOL) + err)
    rows = np.flatnonzero(bad.any(axis=1))
    msgs = []
    for r in rows:
        j = int(np.argmax(np.where(bad[r], ratio[r], -1)))
        msgs.append(
            f"{name} of w{j + 1} ({'uv'[j % 2]}{j // 2 + 1}) is {_fmt(abs(est[r, j]))} "
            f"{unit}, limit {_fmt(lim[j])}"
        )
    run.flag(name, at[rows], msgs)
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
    """Velocity, acceleration and jerk of ``w`` from divided differences over the block times."""
    if run.m < 2:
        return
    robot, q = run.program.robot, run.q
    eps = QUANT_Q_RAD * (1.0 + np.max(np.abs(q[:, 1::2]), axis=1)) * 1.01
    limits = (robot.vel_limit, robot.acc_limit, robot.jerk_limit)
    names = ("velocity", "acceleration", "jerk")
    units = ("rad/s", "rad/s^2", "rad/s^3")
    rates = _rates(run.blocks.times, run.w, eps)
    for rate, lim, name, unit in zip(rates, limits, names, units, strict=True):
        _check_rate(run, name, unit, lim, rate)


def _check_targets(run: _Run) -> None:
    """FK of every block against its target: tip position (or aim and standoff) and axis."""
    if not run.m:
        return
    b, p = run.blocks, run.program
    T = p.robot.tool_pose(run.q)
    tip, ax = T[:, :3, 3], T[:, :3, 2]
    aim = np.isin(b.kind, list(AIM_LETTERS))
    # Aim blocks look at their target from a standoff along the axis: check the aim angle
    # and the standoff range; the others put the tip on the target.
    d = b.target_pos - tip
    standoff = np.einsum("ij,ij->i", d, ax)
    miss = np.linalg.norm(d - standoff[:, None] * ax, axis=1)
    pos_err = np.where(aim, miss, np.linalg.norm(d, axis=1))
    ax_err = angle_between(ax, unit_rows(np.where(aim[:, None], d, b.target_axis)))
    op_tol = np.array([o["position_mm"] for o in p.operations])
    is_point = np.isin(b.kind, list(POINT_LETTERS))
    pos_lim = np.where(is_point, op_tol[_op_index(run)], p.tolerances["path_mm"])
    bad = np.flatnonzero(~aim & (pos_err > pos_lim + QUANT_MM))
    run.flag(
        "position",
        bad,
        [
            f"tip {_fmt(pos_err[k])} mm from its target "
            f"({'point' if is_point[k] else 'path'} tolerance {_fmt(pos_lim[k])} mm)"
            for k in bad
        ],
    )
    _check_standoff(run, aim, standoff)
    _check_axis(run, aim, ax_err, np.linalg.norm(b.target_axis, axis=1))
    k = int(np.argmax(np.where(aim, 0.0, pos_err / pos_lim)))
    run.worst["position"] = (float(pos_err[k]), float(pos_lim[k]), "mm")
    run.position_error, run.axis_error, run.tip = pos_err, ax_err, tip
    run.chord_ref = np.where(aim[:, None], tip, b.target_pos)


def _op_index(run: _Run) -> np.ndarray:
    """``(M,)`` each block's operation, clipped to the header's operations."""
    return np.clip(run.blocks.op, 0, len(run.program.operations) - 1)


def _check_standoff(run: _Run, aim: np.ndarray, standoff: np.ndarray) -> None:
    """Aim blocks: the tip's distance along the axis within the block's ``sr=`` range."""
    lo, hi = run.blocks.standoff_range[:, 0], run.blocks.standoff_range[:, 1]
    bad = np.flatnonzero(aim & ~((standoff >= lo - QUANT_MM) & (standoff <= hi + QUANT_MM)))
    run.flag(
        "position",
        bad,
        [f"standoff {_fmt(standoff[k])} mm outside [{_fmt(lo[k])}, {_fmt(hi[k])}] mm" for k in bad],
    )


def _check_axis(run: _Run, aim: np.ndarray, ax_err: np.ndarray, n_ax: np.ndarray) -> None:
    """The tool axis within the block's ``ta`` of its target axis (aim: line of sight)."""
    axis_tol = run.blocks.axis_tol
    bad = np.flatnonzero((ax_err > axis_tol + QUANT_AXIS_RAD) | (n_ax < 0.5))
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
    k = int(np.argmax(ax_err / np.maximum(axis_tol, 1e-300)))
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
    lim = feed * (1 + FEED_REL_TOL) + 2 * QUANT_MM / b.duration[pair]
    over = np.flatnonzero(~(speed <= lim))
    run.flag(
        "feed",
        pair[over],
        [f"tip at {_fmt(speed[k])} mm/s on a pass, feed {_fmt(feed[k])} mm/s" for k in over],
    )
    k = int(np.argmax(speed / feed))
    run.worst["feed"] = (float(speed[k]), float(feed[k]), "mm/s")


def _check_path(run: _Run) -> None:
    """Tip deviation between consecutive blocks under linear-in-``w`` interpolation."""
    if run.m < 2:
        return
    w, ref, path_mm = run.w, run.chord_ref, run.program.tolerances["path_mm"]
    deviation = run.deviation
    deviation[1:] = chord_deviation(
        run.program.robot, w[:-1], w[1:], ref[:-1], ref[1:], CHORD_FRACTIONS
    )
    bad = np.flatnonzero(deviation > path_mm + QUANT_MM)
    run.flag(
        "path",
        bad,
        [
            f"tip leaves the path by {_fmt(deviation[k])} mm between this block and the one "
            f"before (tolerance {_fmt(path_mm)} mm)"
            for k in bad
        ],
    )
    run.worst["path"] = (float(deviation.max()), path_mm, "mm")


def _check_clearance(run: _Run) -> None:
    """With a job: the arm's body against its keep-outs, at and between the blocks."""
    if run.job is not None:
        run.clearance_note = _clearance(run, run.job)


#: The checks in the order they run: ``(progress label, check)``. Each check appends its
#: violations to the run (in block order) and may set its summary values.
CHECK_TABLE: tuple[tuple[str, Callable[[_Run], None]], ...] = (
    ("checksum", _check_checksum),
    ("order", _check_order),
    ("limits", _check_limits),
    ("rates", _check_rates),
    ("fk", _check_targets),
    ("feed", _check_feed),
    ("path", _check_path),
    ("clearance", _check_clearance),
)


def verify_program(
    program: Program, job: Job | None = None, *, progress: ProgressFn | None = None
) -> VerifyReport:
    """Check a parsed program; see the module docstring for what is checked.

    Args:
        program: from :func:`hrsa_cam.program.read_program`.
        job: optional :class:`~hrsa_cam.job.Job`: adds the clearance check against its
            keep-outs.
        progress: optional ``progress(done, total, label)``.
    """
    run = _Run.from_program(program, job)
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
        note = run.clearance_note if c == "clearance" else ""
        checks.append(CheckSummary(c, counts.get(c, 0), wv, lv, unit, note))
    return tuple(checks)


# --------------------------------------------------------------------------- clearance


def _job_matches(run: _Run, job: Job) -> None:
    """The job file and robot are the ones the program header records."""
    if job.sha256 != run.program.header.get("job.sha256"):
        msg = "the job file is not the one the program was made from"
        run.found.append(Issue(2, "clearance", msg))
    jr, pr = job.robot, run.program.robot
    same = (
        np.allclose(jr.lengths, pr.lengths)
        and np.allclose(jr.base, pr.base)
        and np.allclose(jr.tool, pr.tool)
        and np.allclose(jr.body_radius, pr.body_radius)
    )
    if not same:
        run.found.append(Issue(2, "clearance", "the job's robot differs from the program header's"))


def _touching(program: Program) -> np.ndarray:
    """``(M,)`` bool: blocks where the tool is meant to touch the part (tip exempt)."""
    b = program.blocks
    op_touch = np.array([bool(o.get("touching", True)) for o in program.operations])
    cut = np.isin(b.kind, list(ON_PASS_LETTERS)) & op_touch[np.clip(b.op, 0, len(op_touch) - 1)]
    # A move's blocks share the tip exemption of a touching point it starts or ends at: an
    # approach ends on the surface, so its last millimetres are inside the margin by design.
    move = b.kind == INTERPOLATED_MOVE
    idx = np.arange(len(b))
    prev_end = np.maximum.accumulate(np.where(~move, idx, 0))
    next_end = np.minimum.accumulate(np.where(~move, idx, len(b) - 1)[::-1])[::-1]
    return cut | (move & (cut[prev_end] | cut[next_end]))


def _clearance(run: _Run, job: Job) -> str:
    """Body clearance at the blocks and at the midpoints between them (linear in ``w``), where
    the blocks' own clearance does not already rule a violation out. Returns the summary note."""
    conf = job.confinement
    _job_matches(run, job)
    m, q, w = run.m, run.q, run.w
    if not m:
        return "no blocks"
    pr = run.program.robot
    touching = _touching(run.program)
    at_blocks = conf.body_clearance(pr, q, touching=touching)
    # Between two blocks no body point moves further than (arm length) x (sum over sections of
    # |delta w_k|) from either end (a section's rotation changes by at most |delta w_k|, and
    # every body point is within the arm length of the section it rides on); half of that to the
    # midpoint. A midpoint whose ends clear the margin by more than that (less the clearance
    # tolerance) cannot be inside it: only the others are computed.
    dw = np.linalg.norm(np.diff(w, axis=0).reshape(-1, 3, 2), axis=2).sum(axis=1)
    reach = 0.5 * float(pr.lengths.sum()) * dw
    c_end = np.minimum(at_blocks.clearance[1:], at_blocks.clearance[:-1])
    same_touch = touching[1:] == touching[:-1]
    mid = np.flatnonzero(~(same_touch & (c_end - at_blocks.tolerance_mm > reach)))
    c_mid, sec_mid = np.zeros(0), np.zeros(0, int)
    if len(mid):
        mid_w = 0.5 * (w[mid + 1] + w[mid])
        between = conf.body_clearance(
            pr, kin.from_bending_vector(mid_w), touching=touching[mid + 1] & touching[mid]
        )
        c_mid, sec_mid = between.clearance, between.section
    c = np.concatenate([at_blocks.clearance, c_mid])
    section = np.concatenate([at_blocks.section, sec_mid])
    owner = np.concatenate([np.arange(m), mid + 1])
    for k in np.flatnonzero(c < 0):
        where = "at this block" if k < m else "between this block and the one before"
        msg = (
            f"arm body {_fmt(-c[k])} mm inside the keep-out margin {where} "
            f"(section {int(section[k]) + 1})"
        )
        run.found.append(Issue(int(run.blocks.line[owner[k]]), "clearance", msg))
    finite = c[np.isfinite(c)]
    run.worst["clearance"] = (float(finite.min()) if len(finite) else None, 0.0, "mm")
    return f"{m} blocks and {len(mid)} of {m - 1} midpoints computed"
