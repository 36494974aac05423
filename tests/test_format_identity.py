"""The column-at-once formatting of the program, the report and the tendon file writes, for
every value, the text the documented per-value rules give: ``f"{x:.{d}f}"`` with a ``-0.0..``
printed ``0.0..``; in the report, NaN (not judged) an empty cell and inf ``inf``/``-inf``,
clearances empty when not finite. The references here format one value at a time, as the
documented format says; the real arrays of planned jobs are overwritten with random and edge
values (signed zeros, rounding ties, the last values that print as zero, tiny, huge, NaN, inf)
and every line compared, across many pieces."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam import kinematics as kin
from hrsa_cam import program, report
from hrsa_cam.axes import AxisSpace
from hrsa_cam.exceptions import InputError
from hrsa_cam.job import load_job
from hrsa_cam.kinds import DWELL, PointKind
from hrsa_cam.pipeline import JobResult, run_job
from hrsa_cam.planner import REASONS
from hrsa_cam.program import BlockTable, fixed_strings, program_chunks, tendon_chunks

ROOT = Path(__file__).resolve().parents[1]
DECIMALS = (0, 3, 4, 6, 9)


def _ties_and_bounds() -> list[float]:
    """Exact binary ties at each tested number of decimals ((2j+1) / 2^(d+1) is halfway
    between two d-decimal numbers and exact in binary), and the floats next to the half unit
    of the last decimal (where the text turns from 0 to 1 in the last place)."""
    out = []
    for d in DECIMALS:
        out += [(2 * j + 1) / 2 ** (d + 1) for j in (0, 1, 2, 7, 100)]
        half = 0.5 * 10.0**-d
        for _ in range(3):
            out += [half, math.nextafter(half, 1.0), math.nextafter(half, 0.0)]
            half = math.nextafter(half, 0.0)
    return out + [-x for x in out]


EDGES = [
    0.0,
    -0.0,
    1e-17,
    -1e-17,
    5e-324,
    -5e-324,
    2.0**53 + 2,
    -(2.0**60),
    1e22,
    1e300,
    -1.7976931348623157e308,
    123.4565,
    -0.0004999,
    1.0000005,
    0.00005,
    -0.00005,
    *_ties_and_bounds(),
]
SPECIAL = [math.nan, -math.nan, math.inf, -math.inf]
#: What a program's fields take (its lines are at most 255 characters: moderate values).
SMALL = [x for x in EDGES if abs(x) < 1e3]


def ref_num(x: float, d: int) -> str:
    """The documented text of a number: ``d`` fixed decimals, negative zero unsigned."""
    s = f"{float(x):.{d}f}"
    return s[1:] if s.startswith("-") and float(s) == 0.0 else s


def ref_cell(x: float, d: int, finite: bool = False) -> str:
    """A report cell: NaN empty (with ``finite``, any non-finite value), inf ``inf``/``-inf``."""
    x = float(x)
    if math.isnan(x) or (finite and math.isinf(x)):
        return ""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return ref_num(x, d)


def ref_quote(c: str) -> str:
    return f'"{c.replace(chr(34), chr(34) * 2)}"' if any(ch in c for ch in ',"\n') else c


values = st.lists(st.one_of(st.floats(), st.sampled_from(EDGES + SPECIAL)), min_size=1, max_size=80)


@settings(max_examples=300, deadline=None)
@given(values, st.sampled_from(DECIMALS))
def test_fixed_strings_are_the_per_value_text(xs, d):
    a = np.array(xs)
    assert fixed_strings(a, d) == [ref_num(x, d) for x in xs]
    assert fixed_strings(a.reshape(-1, 1), d) == [ref_num(x, d) for x in xs]  # raveled


def test_fixed_strings_at_every_edge_and_of_nothing():
    for d in DECIMALS:
        assert fixed_strings(np.array(EDGES + SPECIAL), d) == [
            ref_num(x, d) for x in EDGES + SPECIAL
        ]
    assert fixed_strings(np.zeros(0), 6) == []
    assert fixed_strings(np.array([-0.0, -4e-7, -5e-7, -6e-7]), 6) == [
        "0.000000",
        "0.000000",
        "0.000000",  # 5e-7 is a little under the half unit in binary: rounds to 0
        "-0.000001",
    ]


# --------------------------------------------------------------------------- the report


@pytest.fixture(scope="module")
def jobs() -> list[JobResult]:
    """Two small examples planned and exported: a contour (cut points, moves) and an
    inspection (standoffs, aim blocks with standoff ranges, dwells)."""
    out = [run_job(load_job(ROOT / "jobs" / f"{n}.yaml")) for n in ("fig8_line", "bore_inspect")]
    assert all(r.export is not None for r in out)
    return out


def ref_csv(plan, export) -> str:
    """The report, one cell at a time, from the documented columns (module docstring)."""
    lines = [",".join(report.CSV_COLUMNS)]
    timings = export.points if export is not None else (None,) * len(plan.operations)
    kind_names = {int(k): k.name.lower() for k in PointKind}
    for op, tm in zip(plan.operations, timings, strict=True):
        tp, n = op.toolpath, len(op.toolpath)
        nan = np.full(n, np.nan)
        q = np.degrees(plan.job.robot.commanded_joints(op.q))
        pose = op.pose_clearance if op.pose_clearance is not None else op.clearance
        move = op.move_clearance if op.move_clearance is not None else np.full(n, np.inf)
        gouge = nan if op.gouge_margin is None else op.gouge_margin
        chord = nan if op.chord_deviation is None else op.chord_deviation
        flags = [
            np.zeros(n, bool) if f is None else f for f in (op.branch_switch, op.split, op.inserted)
        ]
        moves = report.arriving_moves(op)
        for i in range(n):
            r = int(op.reason[i]) if op.reason is not None else (-1 if op.ok[i] else 0)
            row = [op.name, str(i), kind_names[int(tp.kinds[i])], str(int(tp.passes[i]))]
            row += [ref_cell(v, 6) for v in tp.positions[i]] + [ref_cell(v, 9) for v in tp.axes[i]]
            row += [ref_cell(v, 6) for v in op.achieved[i, :3, 3]]
            row += [ref_cell(v, 9) for v in op.achieved[i, :3, 2]]
            row += [ref_cell(op.position_error[i], 6), ref_cell(math.degrees(op.axis_error[i]), 6)]
            row += [ref_cell(op.clearance[i], 3, True)]
            row += [ref_cell(math.nan if op.standoff is None else op.standoff[i], 6)]
            row += ["" if op.strategy_dof is None else str(op.strategy_dof)]
            row += ["1" if op.ok[i] else "0", "" if r < 0 else REASONS[r]]
            row += [ref_cell(v, 9) for v in q[i]]
            if tm is None:
                row += [""] * 8
            else:
                row += [ref_cell(tm.time_s[i], 6), ref_cell(tm.deviation_mm[i], 6)]
                row += [ref_cell(v, 4) for v in tm.velocity_use[i]]
            row += [ref_cell(pose[i], 3, True), ref_cell(move[i], 3, True)]
            row += [moves[i] if math.isfinite(move[i]) else ""]
            g = math.nan if math.isinf(gouge[i]) else gouge[i]  # not judged
            row += [ref_cell(g, 6), ref_cell(chord[i], 6)]
            row += ["1" if f[i] else "0" for f in flags]
            gained = math.nan if op.clearance_gained is None else op.clearance_gained[i]
            row += [ref_cell(gained, 3)]
            assert len(row) == len(report.CSV_COLUMNS)
            lines.append(",".join(ref_quote(c) for c in row))
    return "\n".join(lines) + "\n"


def _scrambled(rng: np.random.Generator, pool: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    return rng.choice(pool, size=shape)


def _scrambled_op(op, rng: np.random.Generator, pool: np.ndarray):
    """``op`` with every float column the report formats replaced by values from ``pool``,
    a name that needs quoting, and random flags and reasons."""
    n = len(op.toolpath)

    def f(*shape: int) -> np.ndarray:
        return _scrambled(rng, pool, (n, *shape))

    achieved = op.achieved.copy()
    achieved[:, :3, 2:4] = f(3, 2)
    tp = dataclasses.replace(op.toolpath, positions=f(3), axes=f(3))
    return dataclasses.replace(
        op,
        name='cut, "first"',
        toolpath=tp,
        q=rng.choice(
            pool[np.isfinite(pool) & (np.abs(pool) < 1e3)], size=(n, 6)
        ),  # FK needs finite joints
        achieved=achieved,
        position_error=f(),
        axis_error=f(),
        clearance=f(),
        standoff=f() if rng.random() < 0.7 else None,
        reason=rng.integers(-1, len(REASONS), n),
        ok=rng.random(n) < 0.5,
        pose_clearance=f() if rng.random() < 0.7 else None,
        move_clearance=f() if rng.random() < 0.7 else None,
        gouge_margin=f() if rng.random() < 0.7 else None,
        chord_deviation=f(),
        branch_switch=rng.random(n) < 0.3,
        split=None,
        inserted=rng.random(n) < 0.3,
        clearance_gained=f() if rng.random() < 0.7 else None,
    )


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf/NaN made on purpose
@settings(max_examples=40, deadline=None)
@given(values, st.integers(0, 2**32 - 1), st.sampled_from([1, 3, 7, 2000]))
def test_report_is_the_per_cell_text(jobs, xs, seed, rows):
    rng = np.random.default_rng(seed)
    pool = np.array(xs + EDGES + SPECIAL)
    for result in jobs:
        plan, export = result.plan, result.export
        assert report.csv_text(plan, export) == ref_csv(plan, export)  # as planned
        ops = [_scrambled_op(op, rng, pool) for op in plan.operations]
        plan = dataclasses.replace(plan, operations=ops)
        timed = [
            program.PointTiming(*(_scrambled(rng, pool, p.shape) for p in dataclasses.astuple(pt)))
            for pt in export.points
        ]
        export = dataclasses.replace(export, points=tuple(timed))
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(report, "CHUNK_ROWS", rows)
            assert report.csv_text(plan, export) == ref_csv(plan, export)
            assert report.csv_text(plan, None) == ref_csv(plan, None)


# --------------------------------------------------------------------------- the program


def ref_block_lines(b: BlockTable, space) -> list[str]:
    """The program's block lines, one number at a time (``docs/program-format.md``)."""
    words, dur = space.words(b.w), np.diff(b.t, prepend=0.0)
    out = []
    for k in range(len(b)):
        r = b.sr[k]
        sr = "" if np.isnan(r[0]) else f" sr={ref_num(r[0], 6)},{ref_num(r[1], 6)}"
        p = ",".join(ref_num(v, 6) for v in b.pos[k])
        a = ",".join(ref_num(v, 9) for v in b.axis[k])
        target = (
            f"(t={ref_num(b.t[k], 6)} o={b.op[k]} i={b.point[k]} k={b.kind[k]} p={p} a={a} "
            f"ta={ref_num(np.rad2deg(b.axis_tol[k]), 6)}{sr})"
        )
        text = " ".join(
            f"{c}{ref_num(v, space.decimals)}" for c, v in zip(space.letters, words[k], strict=True)
        )
        if k == 0:
            out.append(f"N1 G0 {text} {target}")
        elif b.kind[k] == DWELL:
            out.append(f"N{k + 1} G4 P{ref_num(dur[k], 6)} {target}")
        else:
            out.append(f"N{k + 1} G1 {text} F{ref_num(60.0 / dur[k], 6)} {target}")
    return out


def _body(text: str) -> list[str]:
    return [ln for ln in text.split("\n") if ln.startswith("N")]


def _scrambled_blocks(b: BlockTable, rng: np.random.Generator, pool: np.ndarray) -> BlockTable:
    """``b`` with its times, bending vectors, targets, tolerances and standoff ranges from
    ``pool`` (moderate finite values: a line is at most 255 characters), some blocks dwells,
    some with a standoff range (NaN first: none), equal times (a zero duration) included."""
    m = len(b)

    def f(*shape: int) -> np.ndarray:
        return _scrambled(rng, pool, (m, *shape))

    t = np.cumsum(rng.choice([0.0, 1e-7, 0.004, 0.1, 2.5], m))
    odd = rng.random(m) < 0.2
    t[odd] = f()[odd]  # also out of order: negative durations
    sr = f(2)
    sr[rng.random(m) < 0.5, 0] = np.nan
    kind = b.kind.copy()
    kind[rng.random(m) < 0.2] = DWELL
    return dataclasses.replace(
        b, t=t, w=np.radians(f(6)) / 100, pos=f(3), axis=f(3), axis_tol=f(), sr=sr, kind=kind
    )


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf/NaN made on purpose
@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(SMALL), min_size=1, max_size=40), st.integers(0, 2**32 - 1))
def test_program_blocks_are_the_per_number_text(jobs, xs, seed):
    rng = np.random.default_rng(seed)
    pool = np.array(xs + SMALL)
    for result in jobs:
        ex = result.export
        for space in (ex.space, AxisSpace.named("tendons")):
            assert _body("".join(program_chunks(ex.trajectory, ex.blocks, ex.meta, space))) == (
                ref_block_lines(ex.blocks, space)
            )
        b = _scrambled_blocks(ex.blocks, rng, pool)
        want = ref_block_lines(b, ex.space)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(program, "CHUNK_BLOCKS", int(rng.integers(1, 9)))
            if any(len(ln) > program.MAX_LINE for ln in want):  # refused, as the format says
                with pytest.raises(InputError, match="longer than"):
                    "".join(program_chunks(ex.trajectory, b, ex.meta, ex.space))
                continue
            text = "".join(program_chunks(ex.trajectory, b, ex.meta, ex.space))
        assert _body(text) == want


def test_tendon_rows_are_the_per_number_text(jobs):
    for result in jobs:
        prog = result.export.program
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(program, "CHUNK_BLOCKS", 4)
            got = "".join(tendon_chunks(prog)).split("\n")
        d = kin.tendon_displacements(prog.blocks.w).reshape(len(prog.blocks), -1)
        t = prog.blocks.times
        want = [",".join([ref_num(t[j], 6), *(ref_num(v, 6) for v in d[j])]) for j in range(len(t))]
        assert got[1:] == [*want, ""]
