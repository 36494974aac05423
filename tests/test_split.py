"""Issue 9, point 4: a pass with no continuous branch is split, with nothing left uncut; and a
move whose body collides between clear ends gets waypoints that clear it.

The scene (tests/scenes.py ``branch_limit``) is a straight line in free space whose joint
limits cut the IK solutions into branches: the branch the pass starts on ends before the line
does, and the branch that reaches the end does not reach back to the start. On main the plan
reports "the solutions change branch" and writes no program. Here the pass ends at a point on
the chord, retracts along the tool axis to the standoff, links, approaches, and starts again
at the same position on the other branch; the program is checked by the independent oracle
(tests/oracle.py), by ``verify --job`` without the plan's tool paths, and against the job's
tool path: every piece of the polyline is cut by some chord between two cut points.
"""

from __future__ import annotations

import csv
import itertools
import json

import numpy as np
import oracle
import pytest
import scenes
from test_oracle_programs import plan
from test_planner import _free_space_job

from hrsa_cam import kinematics as kin
from hrsa_cam import planner, toolpath
from hrsa_cam.exceptions import ShapeError
from hrsa_cam.job import load_job
from hrsa_cam.kinds import PointKind
from hrsa_cam.program import read_program
from hrsa_cam.toolpath import ToolPath
from hrsa_cam.verify import verify_program


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    d = tmp_path_factory.mktemp("branch_limit")
    job = scenes.branch_limit().write(d)
    res = plan(job, d / "out")
    return job, d / "out", res


def test_the_branch_change_is_split_and_the_program_written(planned):
    job, out, res = planned
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "branch_limit.summary.json").read_text())
    assert summary["within_tolerance"]
    assert summary["operations"][0]["splits"] == 1
    assert summary["operations"][0]["branch_switches"] == 0
    (line,) = summary["splits"]
    assert line.startswith("line: pass 0 split between points ") and "branch change" in line
    assert line in res.stderr  # hrsa plan lists it
    rows = list(csv.DictReader((out / "branch_limit.report.csv").open()))
    k = [i for i, r in enumerate(rows) if r["split"] == "1"]
    assert len(k) == 1
    k = k[0]
    # the pass ends at k, retracts, approaches and starts again at k + 3, same position
    assert [rows[k + d]["kind"] for d in range(4)] == ["cut", "retract", "approach", "cut"]
    assert rows[k + 3]["pass"] == str(int(rows[k]["pass"]) + 1)
    p = np.array([[float(rows[i][f"target_{c}_mm"]) for c in "xyz"] for i in range(k, k + 4)])
    a = np.array([float(rows[k][f"target_axis_{c}"]) for c in "xyz"])
    assert np.linalg.norm(p[3] - p[0]) < 1e-9
    standoff = load_job(job).safe_standoff_mm
    assert np.linalg.norm(p[1] - (p[0] - standoff * a)) < 1e-6  # the job's standoff, on the axis
    assert np.linalg.norm(p[2] - p[1]) < 1e-9
    # the two copies of the split point are on different branches (the joints jump)
    q = np.array([[float(rows[i][f"{n}_deg"]) for n in ("qd2", "qb2", "qd3")] for i in (k, k + 3)])
    assert np.abs(q[1] - q[0]).max() > 10.0
    assert all(r["ok"] == "1" for r in rows)


def test_the_split_program_passes_the_oracle(planned):
    job, out, res = planned
    assert res.returncode == 0, res.stderr
    rep = oracle.check_program(out / "branch_limit.ngc", job, n=16)
    assert rep.ok, rep.failing()
    # Every point target lies on the job's tool path (or on a chord of it), and the split's
    # retract and approach on the tool axis through the cut point it leaves and resumes.
    prog = oracle.read_program(out / "branch_limit.ngc")
    scene = oracle.Scene.from_job(job, prog)
    assert scene.toolpath_error_mm <= 1e-6
    sel = np.flatnonzero((prog.point >= 0) & np.isin(prog.kind, list("CARL")))
    moves = oracle._split_moves(prog, sel)
    assert {"R", "A"} <= set(prog.kind[list(moves)])


def test_verify_with_the_job_accepts_the_split(planned):
    # the job's own tool path (rebuilt here), not the plan's: the split's points are taken
    # for a split only as the planner makes it (retract on the axis, back at the same point)
    job, out, res = planned
    assert res.returncode == 0, res.stderr
    report = verify_program(read_program(out / "branch_limit.ngc"), load_job(job))
    assert report.ok, report.first(5)


def test_no_piece_of_the_tool_path_is_left_uncut(planned):
    """Independent of the planner: the job's polyline (its cut points, rebuilt), and the
    program's chords between consecutive cut points of a pass (oracle.chords, read with the
    oracle's reader); each of the job's segments is covered by the chords on it, no gap."""
    job, out, res = planned
    assert res.returncode == 0, res.stderr
    j = load_job(job)
    tp = toolpath.build(j.operations[0], j)
    prog = oracle.read_program(out / "branch_limit.ngc")
    pairs = [(prog.p[a], prog.p[b]) for a, b in oracle.chords(prog)]
    cut = np.flatnonzero(tp.kinds == 0)
    for i0, i1 in itertools.pairwise(cut):
        a, b = tp.positions[i0], tp.positions[i1]
        d = b - a
        spans = []
        for pa, pb in pairs:
            ta, tb = ((x - a) @ d / (d @ d) for x in (pa, pb))
            on = all(np.linalg.norm(x - (a + t * d)) < 1e-6 for x, t in ((pa, ta), (pb, tb)))
            if on and min(ta, tb) >= -1e-9 and max(ta, tb) <= 1 + 1e-9:
                spans.append((min(ta, tb), max(ta, tb)))
        spans.sort()
        reach = 0.0
        for lo, hi in spans:
            assert lo <= reach + 1e-9, f"segment {i0}-{i1}: uncut from t={reach:.6f} to {lo:.6f}"
            reach = max(reach, hi)
        assert reach >= 1 - 1e-9, f"segment {i0}-{i1}: uncut from t={reach:.6f}"


# ----------------------------------------------------------------------------- moves


def test_a_colliding_link_gets_waypoints_that_clear_it(job_folder):
    """Two stations (section 3 bent +-0.8 rad, sections 1-2 straight: their tips 38 mm each
    side of the axis), solved at 6 DoF, each clear, with a small box over the straight arm's
    tip: the straight line in the bending vector between the two solutions sweeps the body
    through the box (on main the second station is unserved: the body 7.5 mm into it). The
    planner puts waypoints on the chord between the two tips (LINK points, solved for the
    interpolated poses) and keeps them because every move then clears. Checked here
    independently: each move, as the time law commands it (a straight line in the commanded
    bending vector), at 200 samples, the oracle's backbone (its own forward kinematics, 64
    points per section) against the box's exact distance."""
    q = np.zeros((2, 6))
    q[:, 5] = [0.8, -0.8]
    T = kin.forward(q)
    tp = ToolPath(
        positions=T[:, :3, 3].copy(),
        axes=T[:, :3, 2].copy(),
        kinds=np.zeros(2, np.int8),
        passes=np.arange(2, dtype=np.int32),
        normals=np.zeros((2, 3)),
        touching=np.zeros(2, bool),
        axis_tol=np.full(2, np.radians(0.1)),
    )
    center, half = np.array([0.0, 0.0, 303.0]), 3.0
    box = {"type": "box", "center_mm": center.tolist(), "size_mm": [6, 6, 6]}
    job = _free_space_job(job_folder, [box], max_dof=6)  # clearance_mm 2
    op = planner.plan_operation(job, job.operations[0], toolpath=tp)
    assert op.strategy_dof == 6 and np.all(op.ok), op.violations
    kinds = op.toolpath.kinds
    assert kinds[0] == kinds[-1] == PointKind.CUT
    assert np.all(kinds[1:-1] == PointKind.LINK) and len(kinds) > 2
    assert op.inserted is not None and op.inserted.tolist() == [
        False,
        *[True] * (len(kinds) - 2),
        False,
    ]
    # the waypoints lie on the chord between the two stations
    a, b = tp.positions
    p = op.toolpath.positions[1:-1]
    t = (p - a) @ (b - a) / ((b - a) @ (b - a))
    assert np.all((t > 0) & (t < 1))
    assert np.abs(p - (a + t[:, None] * (b - a))).max() < 1e-9
    # independent: the moves' bodies against the box
    w = oracle.joints_to_bending(job.robot.commanded_joints(op.q))
    s = np.linspace(0.0, 1.0, 200)[:, None, None]
    ws = (w[:-1] + s * (w[1:] - w[:-1])).reshape(-1, 6)
    pts = oracle.backbone_points(ws, job.robot.lengths, 64).reshape(-1, 3)
    d = np.linalg.norm(np.maximum(np.abs(pts - center) - half, 0.0), axis=1)
    margin = d.min() - float(job.robot.body_radius.max()) - 2.0
    assert margin >= -0.05, f"a move's body {-margin:.3f} mm into the box"  # 200 samples


def test_split_pass_inserts_a_retract_and_an_approach_and_renumbers_the_passes():
    # two passes of three cut points each, split inside the first after an inserted point
    n = 6
    x = np.arange(n, dtype=float)
    tp = ToolPath(
        positions=np.stack([x, np.zeros(n), np.full(n, 10.0)], 1),
        axes=np.tile([0.0, 0.0, 1.0], (n, 1)),
        kinds=np.zeros(n, np.int8),
        passes=np.array([0, 0, 0, 1, 1, 1], np.int32),
        normals=np.tile([0.0, 0.0, -1.0], (n, 1)),
        touching=np.ones(n, bool),
        axis_tol=np.full(n, 0.01),
        warnings=("kept",),
    )
    cuts = ToolPath(
        positions=np.array([[1.5, 0, 10], [1.5, 0, 10]]),
        axes=np.tile([0.0, 0.0, 1.0], (2, 1)),
        kinds=np.zeros(2, np.int8),
        passes=np.zeros(2, np.int32),
        normals=np.tile([0.0, 0.0, -1.0], (2, 1)),
        touching=np.ones(2, bool),
        axis_tol=np.full(2, 0.01),
    )
    out = toolpath.split_pass(tp, 2, cuts, 1, 5.0)
    assert len(out) == n + 4 and out.warnings == ("kept",)
    assert out.kinds.tolist() == [0, 0, 0, 2, 1, 0, 0, 0, 0, 0]
    assert out.passes.tolist() == [0, 0, 0, 0, 1, 1, 1, 2, 2, 2]
    # the retract and the approach stand off 5 mm along -axis from the split point (1.5, 0, 10)
    assert np.allclose(out.positions[3:5], [[1.5, 0, 5], [1.5, 0, 5]])
    assert not np.any(out.touching[3:5]) and np.all(out.normals[3:5] == 0)
    assert np.array_equal(out.positions[5], out.positions[2])
    with pytest.raises(ShapeError, match="cannot split"):
        toolpath.split_pass(tp, 0, cuts, 1, 5.0)
