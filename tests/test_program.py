"""Program export: format, determinism, atomic write, quantisation, rs274, tendons, the
controller's linear-in-w motion against the intended path."""

from __future__ import annotations

import hashlib
import itertools
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam import kinematics as kin
from hrsa_cam.exceptions import InputError, ProgramError
from hrsa_cam.kinds import PointKind
from hrsa_cam.pipeline import trajectory_from_plan
from hrsa_cam.program import parse_program, read_program, write_program, write_tendons
from hrsa_cam.robot import Robot, tool_frame
from hrsa_cam.timing import OperationPath, PassSegment, time_operations

META = {"job_name": "synthetic", "job_sha256": "ab" * 32, "path_mm": 0.05, "axis_rad": 0.01}


def synthetic_op(robot, n=300, q0=(0.2, 0.4, -0.5, 0.3, 0.1, 0.2), name="op", feed=10.0):
    u = np.linspace(0.0, 1.0, n)[:, None]
    q = np.asarray(q0) + np.array([0.3, 0.2, 0.4, 0.1, 0.1, 0.05]) * u
    q = q + 0.1 * np.sin(2 * u) * np.array([0, 1, 0, 1, 0, 1])
    kinds = np.full(n, PointKind.CUT, np.int8)
    kinds[0], kinds[-1] = PointKind.APPROACH, PointKind.RETRACT
    return OperationPath.from_joint_path(robot, q, name=name, kinds=kinds, feed_mm_s=feed)


@pytest.fixture(scope="module")
def robot():
    base = np.eye(4)
    base[:3, 3] = (10.0, -20.0, 5.0)
    return Robot(base=base, tool=tool_frame((0.0, 0.0, 15.0)))


@pytest.fixture(scope="module")
def traj(robot):
    ops = [synthetic_op(robot, 300, name="a"), synthetic_op(robot, 200, q0=[0.4] * 6, name="b")]
    return time_operations(robot, ops, meta=META)


@pytest.fixture(scope="module")
def written(traj, tmp_path_factory):
    path = tmp_path_factory.mktemp("prog") / "p.ngc"
    result = write_program(path, traj)
    return path, result


def test_format_shape(written):
    path, result = written
    text = path.read_text()
    lines = text.split("\n")[:-1]
    assert lines[0] == "%" and lines[-1] == "%" and lines[-3] == "M2"
    setup = lines.index("G21 G90 G93")
    assert re.fullmatch(r"G64 P\d\.\d{6}", lines[setup + 1])
    assert all(len(ln) < 256 for ln in lines)
    # Comments: one pair of parentheses at most, never nested.
    for ln in lines:
        assert ln.count("(") == ln.count(")") <= 1
    blocks = [ln for ln in lines if re.match(r"N\d+ G[014] ", ln)]
    assert len(blocks) == result.summary["blocks"] == len(result.program.blocks)
    assert blocks[0].startswith("N1 G0 ")
    assert all(" F" in b for b in blocks[1:] if " G1 " in b)
    # The footer is the SHA-256 of everything before it.
    body = text[: text.index("(hrsa body.sha256")]
    assert f"(hrsa body.sha256 = {hashlib.sha256(body.encode()).hexdigest()})" in text


def test_deterministic_and_atomic(traj, written, tmp_path):
    path, _ = written
    again = tmp_path / "again.ngc"
    write_program(again, traj)
    assert again.read_bytes() == path.read_bytes()
    # A failure leaves the old file as it was and no temporary file behind.
    keep = tmp_path / "keep.ngc"
    keep.write_text("old")
    with pytest.raises(InputError):
        write_program(keep, traj, meta={"path_mm": 0.0})
    assert keep.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.ngc", "keep.ngc"]


def test_blocks_reproduce_the_trajectory(traj, written, robot):
    """Parsed joints are the trajectory at the block times, within the axis-word rounding, and
    the durations add up to the cycle time."""
    prog = written[1].program
    b = prog.blocks
    assert b.times[-1] == pytest.approx(traj.duration, abs=1e-6)
    w_traj = traj.evaluate(b.times)[0]
    w_prog = kin.to_bending_vector(b.q)
    assert np.abs(w_traj - w_prog).max() < 3 * np.deg2rad(0.5e-6)
    # Tool-path points land on their targets (FK of the synthetic q).
    knots = b.point >= 0
    for k, op in enumerate(traj.operations):
        sel = knots & (b.op == k)
        tip = robot.tool_pose(b.q[sel])[:, :3, 3]
        assert np.abs(tip - op.positions[b.point[sel]]).max() < 1e-4


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-np.pi / 2, np.pi / 2), min_size=6, max_size=6),
    st.sampled_from(["bending", "tendons"]),
)
def test_axis_word_rounding_within_its_bound(q, kind):
    """The words rounded to their decimals move the tip of a 300 mm arm (plus 15 mm tool) by
    less than the space's stated bound, which is under 0.1 um for the bending vector."""
    from hrsa_cam.axes import AxisSpace

    robot = Robot(tool=tool_frame((0, 0, 15.0)))
    space = AxisSpace.named(kind)
    w = kin.to_bending_vector(np.array(q))
    rounded, _ = space.to_bending(np.round(space.words(w), space.decimals))
    d = robot.tool_pose(kin.from_bending_vector(w))[:3, 3]
    d = d - robot.tool_pose(kin.from_bending_vector(rounded))[:3, 3]
    assert np.linalg.norm(d) <= space.quant_mm(315.0)
    if kind == "bending":
        assert space.quant_mm(315.0) < 1e-4


def test_controller_motion_within_path_tolerance(written, traj, robot):
    """Each axis word linear between blocks (what a controller does), sampled at 1 ms: the tip
    stays within the path tolerance of the target polyline on every pass. The words are read
    as the format says, u1 v1 u2 v2 u3 v3 in degrees."""
    prog = written[1].program
    b = prog.blocks
    assert prog.header["axes"] == "X=u1 Y=v1 Z=u2 A=v2 B=u3 C=v3"
    w = np.deg2rad(b.words)
    for seg in traj.segments:
        if not isinstance(seg, PassSegment):
            continue
        sel = np.flatnonzero((b.times >= seg.t_start - 1e-9) & (b.times <= seg.knot_times[-1]))
        samples = []
        for j0, j1 in itertools.pairwise(sel):
            n = max(2, int(np.ceil((b.times[j1] - b.times[j0]) / 1e-3)))
            f = np.linspace(0, 1, n)[:, None]
            samples.append((1 - f) * w[j0] + f * w[j1])
        tip = robot.tool_pose(kin.from_bending_vector(np.concatenate(samples)))[:, :3, 3]
        poly = seg.positions
        a, ab = poly[:-1], np.diff(poly, axis=0)
        den = np.einsum("ij,ij->i", ab, ab)
        worst = 0.0
        for i in range(0, len(tip), 256):
            p = tip[i : i + 256, None]
            fr = np.clip(np.einsum("mki,ki->mk", p - a, ab) / den, 0, 1)
            worst = max(worst, np.linalg.norm(p - (a + fr[..., None] * ab), axis=-1).min(1).max())
        assert worst <= META["path_mm"]


def test_edge_crossing_is_smooth_in_the_words_and_joint_words_would_leave_the_path(robot, tmp_path):
    """A pass crossing qd = 90 deg: the words (u, v in degrees) move smoothly, and
    word-linear interpolation keeps the path tolerance. Joint words (qd, qb folded into
    [-90, 90]) jump by 180 deg there, and interpolating them linearly would swing the arm off
    the path: why the format has no joint words."""
    n = 200
    u = np.linspace(0, 1, n)
    w = np.zeros((n, 6))
    ang = np.deg2rad(80 + 20 * u)
    w[:, 0], w[:, 1] = 0.5 * np.cos(ang), 0.5 * np.sin(ang)
    w[:, 2], w[:, 3] = 0.3, 0.1
    op = OperationPath.from_joint_path(robot, kin.from_bending_vector(w))
    result = write_program(tmp_path / "edge.ngc", time_operations(robot, [op], meta=META))
    words = result.program.blocks.words
    assert np.abs(np.diff(words, axis=0)).max() < 1.0  # deg per block: no jump
    assert np.abs(np.deg2rad(words) - result.program.blocks.w).max() < 1e-12
    q = kin.from_bending_vector(np.deg2rad(words))
    assert np.ptp(q[:, 0]) > np.deg2rad(170)  # the folded qd1 flips at the edge

    def worst_off_path(wl):
        tip = robot.tool_pose(kin.from_bending_vector(wl))[..., :3, 3]
        return np.linalg.norm(tip - tip[:, :1], axis=-1).max()

    f = np.linspace(0, 1, 17)[None, :, None]
    j = int(np.argmax(np.abs(np.diff(q[:, 0]))))
    by_words = (1 - f) * words[j : j + 1, None] + f * words[j + 1 : j + 2, None]
    by_joints = (1 - f) * q[j : j + 1, None] + f * q[j + 1 : j + 2, None]
    # Against the block's start: word-linear moves the tip by about the block's step, joint
    # words by tens of mm.
    assert worst_off_path(np.deg2rad(by_words)) < 1.0
    assert worst_off_path(kin.to_bending_vector(by_joints)) > 20.0


def test_tendons_csv(written, tmp_path):
    prog = written[1].program
    out = tmp_path / "t.csv"
    write_tendons(out, prog)
    rows = out.read_text().strip().split("\n")
    head = rows[0].split(",")
    assert head[0] == "t_s" and len(head) == 1 + 9
    assert len(rows) == 1 + len(prog.blocks)
    # Independent: tendon i of section k shortens by r (u_j cos b + v_j sin b) over j <= k.
    layout = kin.TendonLayout()
    j = len(prog.blocks) // 2
    w = prog.blocks.w[j]
    vals = np.array([float(x) for x in rows[1 + j].split(",")])
    assert vals[0] == pytest.approx(prog.blocks.times[j], abs=1e-6)
    for k in range(3):
        for i, b in enumerate(layout.angles[k]):
            expect = -layout.radius * sum(
                w[2 * s] * np.cos(b) + w[2 * s + 1] * np.sin(b) for s in range(k + 1)
            )
            assert vals[1 + 3 * k + i] == pytest.approx(expect, abs=1e-6)


def test_not_a_program(tmp_path):
    for text in ("hello\n", "%\nG1 X1\n%\n", ""):
        with pytest.raises(ProgramError):
            parse_program(text)
    binary = tmp_path / "b.ngc"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(ProgramError, match=r"b\.ngc"):
        read_program(binary)
    with pytest.raises(ProgramError, match=r"missing\.ngc: no such program"):
        read_program(tmp_path / "missing.ngc")


@pytest.mark.skipif(shutil.which("rs274") is None, reason="LinuxCNC's rs274 is not installed")
def test_rs274_reads_the_program(written, tmp_path):
    path, _ = written
    run = subprocess.run(["rs274", "-g", str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-500:]
    assert "STRAIGHT_FEED" in run.stdout and "PROGRAM_END" in run.stdout
    bad = tmp_path / "bad.ngc"
    bad.write_text("%\nG1 X1 (a (nested) comment)\n%\n")
    run = subprocess.run(["rs274", "-g", str(bad)], capture_output=True, text=True, timeout=60)
    assert run.returncode != 0


# --------------------------------------------------------------------------- the example jobs

JOBS = sorted((Path(__file__).resolve().parents[1] / "jobs").glob("*.yaml"))


@pytest.fixture(scope="module", params=[p.stem for p in JOBS])
def example(request, tmp_path_factory):
    planner = pytest.importorskip("hrsa_cam.planner")
    from hrsa_cam.job import load_job

    job = load_job(JOBS[[p.stem for p in JOBS].index(request.param)])
    plan = planner.plan_job(job)
    path = tmp_path_factory.mktemp("ex") / f"{job.name}.ngc"
    return job, plan, path, write_program(path, trajectory_from_plan(plan))


def test_example_limits_at_1ms_and_path(example):
    """Each example's timed trajectory, sampled at 1 ms: every bending-vector component within
    its velocity, acceleration and jerk limits (finite differences, which the mean-value and
    Peano-kernel theorems bound by the true maxima); the controller's linear-in-w motion between
    blocks within the path tolerance of the timed path; tool-path points on their targets."""
    job, plan, _, result = example
    traj, robot = result.trajectory, job.robot
    t = np.arange(0.0, traj.duration, 1e-3)
    w = traj.evaluate(t)[0]
    for k, lim in ((1, robot.vel_limit), (2, robot.acc_limit), (3, robot.jerk_limit)):
        rate = np.abs(np.diff(w, k, axis=0)).max(axis=0) / 1e-3**k
        assert np.all(rate <= lim * (1 + 1e-6) + 1e-5), (k, rate / lim)
    b = result.program.blocks
    wb = np.deg2rad(b.words)
    # Linear in w between blocks, at 1 ms, against the timed trajectory at the same fraction
    # of arc: the distance to the nearest of a dense sampling of the trajectory's tip path.
    tip_path = robot.tool_pose(kin.from_bending_vector(w))[:, :3, 3]
    j = np.flatnonzero(np.diff(b.times) > 0) + 1
    worst = 0.0
    for k in j[:: max(1, len(j) // 200)]:  # a spread of 200 blocks keeps the test fast
        n = max(2, int(np.ceil((b.times[k] - b.times[k - 1]) / 1e-3)) + 1)
        f = np.linspace(0, 1, n)[:, None]
        lin = robot.tool_pose(kin.from_bending_vector((1 - f) * wb[k - 1] + f * wb[k]))
        near = (t >= b.times[k - 1] - 0.01) & (t <= b.times[k] + 0.01)
        d = np.linalg.norm(lin[:, None, :3, 3] - tip_path[near][None], axis=-1).min(axis=1)
        worst = max(worst, d.max())
    # The trajectory sampled at 1 ms is a polyline of chords: allow their sagitta on top.
    step = np.linalg.norm(np.diff(tip_path, axis=0), axis=1).max()
    assert worst <= job.tolerances.path_mm + step / 2
    for op, pt in zip(plan.operations, traj.point_times, strict=True):
        tip = robot.tool_pose(kin.from_bending_vector(traj.evaluate(pt)[0]))[:, :3, 3]
        on = op.toolpath.kinds != 4  # inspect targets are looked at, not touched
        if on.any():
            err = np.linalg.norm(tip - op.toolpath.positions, axis=1)[on]
            assert err.max() <= op.tolerances.position_mm


#: Example programs that verify rejects: none since issue 9's planner (dome_contour was).
ISSUE_9: dict[str, str] = {}


def test_example_programs_verify_and_parse(example, request):
    from hrsa_cam.verify import verify_program

    job, _, path, result = example
    if job.name in ISSUE_9:
        request.applymarker(pytest.mark.xfail(strict=True, reason=ISSUE_9[job.name]))
    report = verify_program(read_program(path))
    assert report.ok, report.violations[:5]
    assert result.summary["cycle_time_s"] == pytest.approx(result.program.blocks.times[-1], 1e-6)
    if shutil.which("rs274"):
        run = subprocess.run(["rs274", "-g", str(path)], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr[-300:]


def test_inspection_stations_with_dwell(robot, tmp_path):
    """Stations are reached at rest and held with G4; their targets are the points looked at."""
    q = np.array([[0.1, 0.3, 0.2, 0.2, 0.0, 0.3], [0.4, 0.2, -0.2, 0.3, 0.5, 0.2]])
    T = robot.tool_pose(q)
    look = T[:, :3, 3] + 30.0 * T[:, :3, 2]  # 30 mm ahead along the axis
    op = OperationPath(
        name="look",
        type="inspect",
        positions=look,
        axes=T[:, :3, 2],
        kinds=np.full(2, 4, np.int8),
        passes=np.arange(2),
        q=q,
        axis_tol=np.full(2, np.deg2rad(0.2)),
        position_tol_mm=0.01,
        feed_mm_s=5.0,
        dwell_s=0.5,
        standoff_range=np.tile([20.0, 60.0], (2, 1)),
        touching=False,
    )
    traj = time_operations(robot, [op], meta=META)
    path = tmp_path / "look.ngc"
    result = write_program(path, traj)
    text = path.read_text()
    assert text.count(" G4 P0.500000 ") == 2
    assert traj.duration == pytest.approx(sum(s.duration for s in traj.segments))
    b = result.program.blocks
    assert np.all(np.isfinite(b.standoff_range[np.isin(b.kind, ["S", "D"])]))
    from hrsa_cam.verify import verify_program

    assert verify_program(result.program).ok
    if shutil.which("rs274"):
        run = subprocess.run(["rs274", "-g", str(path)], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and "DWELL(0.5000)" in run.stdout


def _refine_from_scratch(robot, t, sample, w, pos, axis, is_knot, tol, end_mm):
    """blocks._refine as its docstring defines it: every round judges every interval and
    junction afresh and halves every one that fails (the code keeps what a round did not
    change)."""
    from hrsa_cam import blocks as bl

    while True:
        dev = bl.chord_deviation(robot, w[:-1], w[1:], pos[:-1], pos[1:], bl.WRITE_FRACTIONS)
        dt = np.diff(t)
        bad = ((dev > bl.CHORD_SAFETY * tol) & (dt > 2 * bl.MIN_BLOCK_S)) | (dt > bl.MAX_BLOCK_S)
        ends = bl.tip_axis(robot, w[[0, 1, -2, -1]])[0]
        travel = np.linalg.norm(ends[[1, 3]] - ends[[0, 2]], axis=1)
        bad[[0, -1]] |= (travel > end_mm) & (dt[[0, -1]] > 2 * bl.MIN_BLOCK_S)
        sharp = bl.blend_cut(robot, t, w) > bl.BLEND_CUT_SHARE * end_mm / bl.REST_BLOCK_SHARE
        bad[:-1] |= sharp & (dt[:-1] > 2 * bl.MIN_BLOCK_S)
        bad[1:] |= sharp & (dt[1:] > 2 * bl.MIN_BLOCK_S)
        if not bad.any():
            return t, w, pos, axis, is_knot, np.concatenate([[0.0], dev])
        at = np.flatnonzero(bad)
        tm = 0.5 * (t[at] + t[at + 1])
        wm, pm, am = sample(tm)
        t = np.insert(t, at + 1, tm)
        w = np.insert(w, at + 1, wm, axis=0)
        pos = np.insert(pos, at + 1, pm, axis=0)
        axis = np.insert(axis, at + 1, am, axis=0)
        is_knot = np.insert(is_knot, at + 1, False)


def test_block_placement_equals_judging_every_block_every_round(example, monkeypatch):
    # The placement re-judges only the intervals and junctions a round's splits changed; the
    # blocks must be those of judging every one every round, bit for bit, on every example
    # (passes, moves with corners, dwells).
    from hrsa_cam import blocks as bl

    *_, result = example
    traj = result.trajectory
    path_mm, axis_rad = float(traj.meta["path_mm"]), float(traj.meta["axis_rad"])
    fast = bl.place_blocks(traj, path_mm, axis_rad)
    rounds = []
    real = bl._rejudged

    def counting(*a, **k):
        rounds.append(1)
        return real(*a, **k)

    monkeypatch.setattr(bl, "_rejudged", counting)
    bl.place_blocks(traj, path_mm, axis_rad)
    assert rounds  # the placement did split somewhere
    monkeypatch.setattr(bl, "_refine", _refine_from_scratch)
    slow = bl.place_blocks(traj, path_mm, axis_rad)
    for name in ("t", "w", "pos", "axis", "tip", "dev", "kind", "point", "axis_tol"):
        assert np.array_equal(fast.cat(name), slow.cat(name)), name


@settings(max_examples=30, deadline=None)
@given(
    turn=st.floats(0.05, 1.5),
    speed=st.floats(0.05, 0.6),
    knots=st.integers(2, 9),
    seed=st.integers(0, 2**16),
)
def test_block_refinement_at_corners_equals_judging_every_block(turn, speed, knots, seed):
    # A segment whose bending vector turns a corner at random knots: the controller's blend
    # there is cut down by splitting round after round (the new junctions stay sharp), and the
    # chords around the corner too; the result must be that of judging everything every round.
    from hrsa_cam import blocks as bl

    robot = Robot()
    rng = np.random.default_rng(seed)
    corner = rng.uniform(0.2, 0.8)
    d0 = rng.normal(size=6)
    d1 = d0 + turn * rng.normal(size=6)
    d0, d1 = speed * d0 / np.linalg.norm(d0), speed * d1 / np.linalg.norm(d1)
    w0 = np.array([0.2, 0.3, -0.2, 0.4, 0.1, -0.3])

    def w_at(t):
        t = np.asarray(t, float)[:, None]
        return w0 + np.minimum(t, corner) * d0 + np.maximum(t - corner, 0.0) * d1

    def sample(tm):
        wm = w_at(tm)
        pm, am = bl.tip_axis(robot, wm)
        return wm, pm, am

    t = np.sort(np.r_[0.0, 1.0, rng.uniform(0.0, 1.0, knots - 2)])
    w = w_at(t)
    pos, axis = bl.tip_axis(robot, w)
    args = (robot, t, sample, w, pos, axis, np.ones(len(t), bool), 0.05, 0.05 / 6)
    fast, slow = bl._refine(*args), _refine_from_scratch(*args)
    assert len(fast[0]) > len(t) + 2
    for a, b in zip(fast, slow, strict=True):
        assert np.array_equal(a, b)
