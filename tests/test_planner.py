"""The strategy planner, judged by an independent forward kinematics, never by its own numbers."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import trimesh
import yaml

from hrsa_cam import kinematics as kin
from hrsa_cam import planner
from hrsa_cam.job import Job, load_job
from hrsa_cam.kinds import PointKind
from hrsa_cam.toolpath import ToolPath

if TYPE_CHECKING:
    from conftest import JobFolder

ROOT = Path(__file__).resolve().parents[1]

EXPECTED = {"blade_raster": 6, "bore_inspect": 2, "dome_contour": 4, "fig8_line": 6}


def independent_check(job, op_plan) -> np.ndarray:
    """Per-point ok from a forward kinematics written out here, not Robot.tool_pose."""
    r = job.robot
    F = r.base @ kin.forward(op_plan.q, r.lengths) @ r.tool
    tp = op_plan.toolpath
    tol = op_plan.tolerances
    z, p = F[:, :3, 2], F[:, :3, 3]
    if op_plan.type == "inspect":
        d = tp.positions - p
        standoff = np.sum(d * z, axis=1)
        cosang = standoff / np.linalg.norm(d, axis=1)
        good = np.arccos(np.clip(cosang, -1, 1)) <= tp.axis_tol + 1e-12
        good &= (standoff >= tp.standoff_range[:, 0]) & (standoff <= tp.standoff_range[:, 1])
    else:
        good = np.linalg.norm(p - tp.positions, axis=1) <= tol.position_mm
        cosang = np.sum(z * tp.axes, axis=1)
        good &= np.arccos(np.clip(cosang, -1, 1)) <= tp.axis_tol + 1e-9
    lo, hi = r.joint_limits[:, 0], r.joint_limits[:, 1]
    good &= np.all((op_plan.q >= lo - 1e-12) & (op_plan.q <= hi + 1e-12), axis=1)
    return good


@pytest.fixture(scope="module")
def example_plans():
    out = {}
    for name in EXPECTED:
        job = load_job(ROOT / "jobs" / f"{name}.yaml")
        out[name] = (job, planner.plan_job(job))
    return out


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_example_jobs_plan_within_tolerance(example_plans, name):
    job, plan = example_plans[name]
    assert plan.within_tolerance and not plan.unserved
    for op in plan.operations:
        assert op.strategy_dof == EXPECTED[name]
        assert np.all(independent_check(job, op)), "a success an independent FK rejects"
        assert np.all(op.clearance >= 0) or job.confinement.keep_outs == ()
        # every lower strategy tried was rejected, with reasons that add up to the points
        lower = [d for d in (2, 4, 6) if d < op.strategy_dof and d <= job.max_dof]
        assert sorted(op.rejected) == lower
        for counts in op.rejected.values():
            assert set(counts) == {*planner.REASONS, "checked"}
            assert 0 < sum(counts[r] for r in planner.REASONS) <= counts["checked"]
            # small jobs: no screening; the rejected ones judged the job's own points
            assert counts["checked"] == len(op.toolpath) - np.count_nonzero(op.inserted)


def test_examples_use_all_three_strategies():
    assert set(EXPECTED.values()) == {2, 4, 6}


def test_held_sections_are_held(example_plans):
    for job, plan in example_plans.values():
        for op in plan.operations:
            hold = np.deg2rad(next(o for o in job.operations if o.name == op.name).hold_deg)
            n_held = 6 - op.strategy_dof
            assert np.array_equal(
                op.q[:, :n_held], np.broadcast_to(hold[:n_held], (len(op.q), n_held))
            )


def test_reported_errors_are_the_fk_errors(example_plans):
    job, plan = example_plans["blade_raster"]
    op = plan.operations[0]
    r = job.robot
    F = r.base @ kin.forward(op.q, r.lengths) @ r.tool
    np.testing.assert_allclose(op.achieved, F, atol=1e-9)
    np.testing.assert_allclose(
        op.position_error, np.linalg.norm(F[:, :3, 3] - op.toolpath.positions, axis=1), atol=1e-9
    )


def test_cut_passes_are_continuous_in_joint_space(example_plans):
    # Consecutive cut points of one pass a few mm apart: the bending vectors move little.
    for key in ("blade_raster", "dome_contour"):
        _, plan = example_plans[key]
        op = plan.operations[0]
        tp = op.toolpath
        w = kin.to_bending_vector(op.q)
        cut = tp.kinds == PointKind.CUT
        same = cut[1:] & cut[:-1] & (tp.passes[1:] == tp.passes[:-1])
        steps = np.linalg.norm(np.diff(w, axis=0), axis=1)[same]
        assert steps.max() < 0.2, key


# --------------------------------------------------------------------------- escalation


def _free_space_job(folder: JobFolder, keep_out: list, max_dof: int = 6) -> Job:
    spec = {
        "version": 1,
        "name": "esc",
        "confinement": {"clearance_mm": 2, "keep_out": keep_out, "max_dof": max_dof},
        "tolerances": {"position_mm": 0.01, "axis_deg": 0.1},
        "operations": [
            {
                "name": "arc",
                "type": "path",
                "points_mm": [[0, 0, 0], [1, 0, 0]],
                "sample_interval_mm": 1,
                "project": False,
                "axis": {"mode": "fixed", "direction": [0, 0, 1]},
            }
        ],
    }
    return load_job(folder.job(spec))


def _section3_targets() -> ToolPath:
    """Tool poses that section 3 alone reaches exactly: FK with sections 1-2 straight. The
    points are 1.7 mm apart on a 34 mm circle: the chords between them stay within the path
    tolerance's share of the arc the arm follows (sagitta 0.011 mm)."""
    q = np.zeros((13, 6))
    q[:, 4] = np.linspace(-0.3, 0.3, 13)
    q[:, 5] = 0.7
    T = kin.forward(q)
    n = len(q)
    return ToolPath(
        positions=T[:, :3, 3].copy(),
        axes=T[:, :3, 2].copy(),
        kinds=np.zeros(n, np.int8),
        passes=np.zeros(n, np.int32),
        normals=np.zeros((n, 3)),
        touching=np.zeros(n, bool),
        axis_tol=np.full(n, np.radians(0.1)),
    )


# A box beside the straight section 2, on the side away from the bend: 1 mm from the body.
BLOCK = {"type": "box", "center_mm": [-12, 0, 150], "size_mm": [10, 40, 40]}


def test_two_dof_serves_in_free_space(job_folder):
    job = _free_space_job(job_folder, [])
    op = planner.plan_operation(job, job.operations[0], toolpath=_section3_targets())
    assert op.strategy_dof == 2 and op.rejected == {}


def test_keep_out_forces_escalation(job_folder):
    job = _free_space_job(job_folder, [BLOCK])
    tp = _section3_targets()
    op = planner.plan_operation(job, job.operations[0], toolpath=tp)
    # 2 and 4 DoF keep section 2 straight (held, or the only exact fit): they hit the box
    assert op.rejected[2]["collision"] == len(tp)
    assert op.strategy_dof == 6
    assert np.all(independent_check(job, op))
    # the clearance is real: sample the body and measure against the box directly
    bb = kin.backbone(op.q, job.robot.lengths, 41).points.reshape(len(tp), -1, 3)
    lo = np.array(BLOCK["center_mm"]) - np.array(BLOCK["size_mm"]) / 2
    hi = np.array(BLOCK["center_mm"]) + np.array(BLOCK["size_mm"]) / 2
    outside = np.linalg.norm(np.maximum(np.maximum(lo - bb, bb - hi), 0), axis=-1)
    assert outside.min() >= 6 + 2 - 0.05  # body radius + clearance, less the sampling


def test_keep_out_with_a_cap_reports_unserved(job_folder):
    job = _free_space_job(job_folder, [BLOCK], max_dof=2)
    tp = _section3_targets()
    op = planner.plan_operation(job, job.operations[0], toolpath=tp)
    assert op.strategy_dof is None
    assert op.unserved.tolist() == list(range(len(tp)))
    assert set(op.reason.tolist()) == {planner.REASONS.index("collision")}
    assert np.all(op.clearance < 0)
    # the best effort still reports honest errors: the tip itself is on target
    assert op.position_error.max() < 0.01


def test_unreachable_spot_is_listed(job_folder):
    job_folder.mesh(trimesh.creation.box(extents=(40, 40, 10)), "box.stl")
    spec = {
        "version": 1,
        "name": "far",
        "part": {"mesh": "box.stl", "pose": {"position_mm": [0, 0, 800]}},
        "operations": [{"name": "spot", "type": "points", "spots_mm": [[0, 0, 790]]}],
    }
    job = load_job(job_folder.job(spec, "job.yaml"))
    plan = planner.plan_job(job)
    assert not plan.within_tolerance
    assert plan.unserved == [("spot", 0), ("spot", 1), ("spot", 2)]
    op = plan.operations[0]
    assert all(c["unreachable"] == 3 == c["checked"] for c in op.rejected.values())
    assert op.position_error.min() > 400  # 800 mm away, the arm is 300 long


def test_progress_is_reported(job_folder):
    job = _free_space_job(job_folder, [])
    calls = []
    planner.plan_job(job, progress=lambda d, t, label: calls.append((d, t, label)))
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1] and calls[-1][1] == 3


# --------------------------------------------------------------------------- real meshes


def test_plan_on_the_holed_plate(job_folder, meshes):
    # The real plate (mm), under the arm's reach; a coarse raster over part of its underside.
    spec = {
        "version": 1,
        "name": "plate",
        "robot": {
            "base": {"position_mm": [101.6, 152.4, -285], "rpy_deg": [0, 0, 0]},
            "tool": {"type": "ball", "radius_mm": 2},
        },
        "part": {"mesh": str(meshes / "plate_holes.STL"), "units": "mm"},
        "confinement": {"clearance_mm": 1, "tip_exempt_mm": 12},
        "tolerances": {"position_mm": 0.01, "axis_deg": 0.5},
        "safe_standoff_mm": 8,
        "operations": [
            {
                "name": "under",
                "type": "raster",
                "region": {"center_mm": [101.6, 152.4, -50], "size_mm": [40, 20]},
                "stepover_mm": 10,
                "sample_interval_mm": 8,
            }
        ],
    }
    job = load_job(job_folder.job(spec, "plate.yaml"))
    plan = planner.plan_job(job)
    op = plan.operations[0]
    # Whatever it decides, a point is ok exactly when the independent check says so ...
    assert np.array_equal(op.ok, independent_check(job, op) & (op.clearance >= 0))
    # ... and here the flat underside is served.
    assert plan.within_tolerance, op.rejected


def test_inspect_on_the_idler_riser_in_inches(job_folder, meshes):
    # Look at three spots on the inch-unit riser from below with a camera.
    raw = trimesh.load_mesh(meshes / "idler_riser.STL")
    c = raw.bounds.mean(axis=0) * 25.4
    spec = {
        "version": 1,
        "name": "riser",
        "robot": {
            "base": {"position_mm": [float(c[0]), float(c[1]), -330.0]},
            "tool": {"type": "camera"},
        },
        "part": {"mesh": str(meshes / "idler_riser.STL"), "units": "inch"},
        "confinement": {"tip_exempt_mm": 0},
        "tolerances": {"axis_deg": 0.5},
        "operations": [
            {
                "name": "look",
                "type": "inspect",
                "targets_mm": [
                    [float(c[0]) + dx, float(c[1]) + dy, -10.0]
                    for dx, dy in ((0, 0), (10, 5), (-10, -5))
                ],
                "standoff_range_mm": [20, 80],
            }
        ],
    }
    job = load_job(job_folder.job(spec, "riser.yaml"))
    plan = planner.plan_job(job)
    op = plan.operations[0]
    assert np.array_equal(op.ok, independent_check(job, op) & (op.clearance >= 0))
    assert plan.within_tolerance, (op.rejected, op.standoff)
    assert op.strategy_dof in (2, 4, 6)


def test_a_link_move_through_a_keep_out_is_caught(job_folder):
    # Two stations, section 3 bent one way, then the other: both poses are clear, but the
    # straight move between them in bending-vector space swings the tip through z = 300,
    # where a small box sits.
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
    box = {"type": "box", "center_mm": [0, 0, 300], "size_mm": [10, 10, 10]}
    job = _free_space_job(job_folder, [box], max_dof=2)
    op = planner.plan_operation(job, job.operations[0], toolpath=tp)
    direct = job.confinement.body_clearance(job.robot, op.q, tp.touching).clearance
    assert np.all(direct >= 0)  # each pose on its own is clear
    assert op.ok.tolist() == [True, False]  # the move into the second is not
    assert op.reason[1] == planner.REASONS.index("collision") and op.clearance[1] < 0
    assert op.clearance[0] == pytest.approx(direct[0])


def test_large_paths_screen_lower_strategies(job_folder):
    spec = yaml.safe_load((ROOT / "jobs" / "fig8_line.yaml").read_text())
    spec["operations"][0]["sample_interval_mm"] = 0.1  # 301 points
    job = load_job(job_folder.job(spec, "fine.yaml"))
    op = planner.plan_job(job).operations[0]
    assert len(op.toolpath) == 301 and op.strategy_dof == 6
    for dof in (2, 4):
        assert op.rejected[dof]["checked"] == planner.SCREEN_POINTS
    assert np.all(independent_check(job, op))


def test_screening_does_not_reject_a_strategy_that_serves(job_folder):
    job = _free_space_job(job_folder, [])
    q = np.zeros((300, 6))
    q[:, 4] = np.linspace(-0.6, 0.6, 300)
    q[:, 5] = 0.7
    T = kin.forward(q)
    tp = ToolPath(
        positions=T[:, :3, 3].copy(),
        axes=T[:, :3, 2].copy(),
        kinds=np.zeros(300, np.int8),
        passes=np.zeros(300, np.int32),
        normals=np.zeros((300, 3)),
        touching=np.zeros(300, bool),
        axis_tol=np.full(300, np.radians(0.1)),
    )
    op = planner.plan_operation(job, job.operations[0], toolpath=tp)
    assert op.strategy_dof == 2 and np.all(independent_check(job, op))


def test_points_on_featuretype_from_above(job_folder, meshes):
    # The inch-unit part, the arm coming down from above (base z axis pointing down).
    spec = {
        "version": 1,
        "name": "ft",
        "robot": {
            "base": {"position_mm": [0, 0, 34.925 + 290], "rpy_deg": [180, 0, 0]},
            "tool": {"type": "ball", "radius_mm": 2},
        },
        "part": {"mesh": str(meshes / "featuretype.STL"), "units": "inch"},
        "confinement": {"clearance_mm": 1, "tip_exempt_mm": 12},
        "safe_standoff_mm": 8,
        "operations": [
            {"name": "spots", "type": "points", "spots_mm": [[20, 10, 40], [-20, -5, 40]]}
        ],
    }
    job = load_job(job_folder.job(spec, "ft.yaml"))
    plan = planner.plan_job(job)
    op = plan.operations[0]
    assert np.array_equal(op.ok, independent_check(job, op) & (op.clearance >= 0))
    assert plan.within_tolerance, op.rejected
    # the spots were snapped onto the top face (34.925 mm = 1.375 in), ball centre 2 mm above
    cut = op.toolpath.kinds == PointKind.CUT
    np.testing.assert_allclose(op.achieved[cut, 2, 3], 34.925 + 2, atol=0.01)


# --------------------------------------------------------------------------- the motion (issue 9)


def _trajectory_tips(job: Job, plan: planner.Plan, per_s: float = 2000.0):
    """Per cutting pass of the timed program: the knots' targets and the tip sampled densely
    in time along the time law's own trajectory (FK of its bending vectors, kinematics only)."""
    from hrsa_cam.pipeline import trajectory_from_plan
    from hrsa_cam.timing import PassSegment

    traj = trajectory_from_plan(plan)
    out = []
    for seg in traj.segments:
        if isinstance(seg, PassSegment):
            t = seg.t_start + np.linspace(0.0, seg.duration, max(64, int(seg.duration * per_s)))
            w = seg.evaluate(t)[0]
            T = job.robot.base @ kin.forward_bending(w, job.robot.lengths) @ job.robot.tool
            out.append((seg.positions, seg.s_at(t), seg.s, T[:, :3, 3], w))
    return out


def _chord_distance(targets, s_knots, s, tips) -> float:
    """Largest distance of the tips from the chord between the two knots around them."""
    i = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(s_knots) - 2)
    a, b = targets[i], targets[i + 1]
    d = b - a
    tau = np.clip(np.sum((tips - a) * d, axis=1) / np.sum(d * d, axis=1), 0, 1)
    return float(np.linalg.norm(tips - (a + tau[:, None] * d), axis=1).max())


def test_dome_waterlines_at_5mm_stay_near_their_chords_or_are_reported(job_folder):
    # The example's first settings (5 mm sampling, path_mm 0.05): today the spline between
    # waterline points leaves the chord by 0.144 mm and the plan says within tolerance.
    spec = yaml.safe_load((ROOT / "jobs" / "dome_contour.yaml").read_text())
    spec["part"]["mesh"] = str(ROOT / "jobs" / "dome.stl")
    spec["tolerances"]["path_mm"] = 0.05
    spec["operations"][0]["sample_interval_mm"] = 5
    job = load_job(job_folder.job(spec))
    plan = planner.plan_job(job)
    if not plan.within_tolerance:
        assert plan.violations and all(
            "between points" in v or "point" in v for v in plan.violations
        )
        op = plan.operations[0]
        assert set(op.reason[~op.ok].tolist()) == {planner.REASONS.index("motion")}
        return
    for targets, s, s_knots, tips, _ in _trajectory_tips(job, plan):
        assert _chord_distance(targets, s_knots, s, tips) <= 0.5 * 0.05 + 1e-6


def test_shipped_dome_program_follows_its_chords(example_plans):
    job, plan = example_plans["dome_contour"]
    path_mm = job.tolerances.path_mm
    worst = max(
        _chord_distance(t, sk, s, tips) for t, s, sk, tips, _ in _trajectory_tips(job, plan)
    )
    assert worst <= 0.5 * path_mm + 1e-6  # the other half is the blocks'
    op = plan.operations[0]
    assert np.nanmax(op.chord_deviation) == pytest.approx(worst, rel=0.05)


def _limit_arc_targets(n: int = 5) -> ToolPath:
    """Section 3 bent to its limit (qb3 = 90 deg), turning qd3 by 0.3 rad between points,
    sections 1-2 straight: every point on the limit, the curve between them in the disc's
    edge; the spline through them bulges past it."""
    q = np.zeros((n, 6))
    q[:, 4] = np.linspace(-0.6, 0.6, n)
    q[:, 5] = np.pi / 2
    T = kin.forward(q)
    return ToolPath(
        positions=T[:, :3, 3].copy(),
        axes=T[:, :3, 2].copy(),
        kinds=np.zeros(n, np.int8),
        passes=np.zeros(n, np.int32),
        normals=np.zeros((n, 3)),
        touching=np.zeros(n, bool),
        axis_tol=np.full(n, np.radians(0.1)),
    )


def test_pass_on_the_qb_limit_is_refined_or_reported(job_folder):
    job = _free_space_job(job_folder, [])
    tp = _limit_arc_targets()
    op = planner.plan_operation(job, job.operations[0], toolpath=tp)
    if op.strategy_dof is None:
        assert any("joint limits" in v for v in op.violations)
        return
    plan = planner.Plan(job, [op], True)
    slack = np.radians(1e-5)
    for *_, w in _trajectory_tips(job, plan, per_s=20000.0):
        q = kin.from_bending_vector(w)
        assert np.all(np.abs(q[:, 1::2]) <= np.pi / 2 + slack), np.degrees(np.abs(q).max())


def test_neighbours_on_different_branches_are_mended_or_reported():
    # tests/scenes.py: a 3 mm sphere at z = 270 on a 0.44 mm raster, where today's planner
    # solves neighbouring points on different branches (the spline between them dives 3 mm
    # into the sphere) and calls the plan within tolerance.
    import tempfile

    import scenes

    with tempfile.TemporaryDirectory() as d:
        job = load_job(scenes.sphere_cap().write(d))
        plan = planner.plan_job(job)
    op = plan.operations[0]
    if plan.within_tolerance:
        for targets, s, s_knots, tips, _ in _trajectory_tips(job, plan):
            assert _chord_distance(targets, s_knots, s, tips) <= 0.5 * job.tolerances.path_mm
        assert not np.any(op.branch_switch)
    else:
        assert plan.violations
        assert np.all(op.reason[~op.ok] >= 0)
        # never a silent pass: every unmended step is a listed violation
        assert len(plan.violations) >= np.count_nonzero(
            op.reason == planner.REASONS.index("motion")
        )


def test_channel_between_boxes_is_served_at_6_dof(job_folder):
    # Issue 11's channel, on boxes: walls at x = +-10 mm around section 1 (z < 95 mm), the
    # body 6 mm in radius, 0.5 mm clearance asked. The path is the FK of a line in the
    # bending vector with section 1 straight, so the 4-DoF branch is clear by 3.5 mm; the
    # default 6-DoF path solve bends section 1 into the walls. The planner, forced to 6 DoF,
    # must serve every point, judged by an independent FK and the certified clearance.
    walls = [
        {"type": "box", "center_mm": [55, 0, 42.5], "size_mm": [90, 400, 105]},
        {"type": "box", "center_mm": [-55, 0, 42.5], "size_mm": [90, 400, 105]},
    ]
    spec = {
        "version": 1,
        "name": "channel",
        "robot": {"tool": {"type": "ball", "radius_mm": 3}, "body_radius_mm": 6},
        "confinement": {
            "clearance_mm": 0.5,
            "tip_exempt_mm": 0,
            "include_part": False,
            "max_dof": 6,
            "keep_out": walls,
        },
        "tolerances": {"position_mm": 0.01, "axis_deg": 0.5, "path_mm": 0.05},
        "operations": [
            {
                "name": "channel",
                "type": "path",
                "strategy": 6,
                "points_mm": [[0, 0, 250], [1, 0, 250]],
                "sample_interval_mm": 1,
                "project": False,
                "approach": False,
                "axis": {"mode": "fixed", "direction": [0, 0, 1]},
            }
        ],
    }
    job = load_job(job_folder.job(spec))
    robot, conf = job.robot, job.confinement
    t = np.linspace(0, 1, 39)[:, None]
    w = np.array([0, 0, 0.5, 0.3, -0.2, 0.4]) + t * np.array([0, 0, -0.9, 0.1, 0.5, -0.6])
    F = robot.tool_pose(kin.from_bending_vector(w))
    n = len(F)
    tp = ToolPath(
        positions=F[:, :3, 3].copy(),
        axes=F[:, :3, 2].copy(),
        kinds=np.full(n, PointKind.CUT, np.int8),
        passes=np.zeros(n, np.int32),
        normals=np.zeros((n, 3)),
        touching=np.zeros(n, bool),
        axis_tol=np.full(n, np.radians(0.5)),
    )
    from hrsa_cam import ik

    default = ik.solve_path(robot.to_stage_frame(tp.poses()), 6, task="axis")
    assert np.count_nonzero(conf.body_clearance(robot, default.q).clearance < 0) > 10
    op = job.operations[0]
    plan = planner.plan_operation(job, op, toolpath=tp)
    assert plan.strategy_dof == 6 and plan.ok.all(), plan.rejected
    assert independent_check(job, plan).all()
    clear = conf.body_clearance(robot, plan.q).clearance
    assert clear.min() >= 0.0
    on_pass = plan.toolpath.kinds == PointKind.CUT
    steps = np.linalg.norm(np.diff(kin.to_bending_vector(plan.q)[on_pass], axis=0), axis=1)
    assert steps.max() < 0.2
