"""The commanded curves between points (hrsa_cam.motion) against independent truths: the knots
are interpolated, the arc length matches a dense FK polyline, samples lie where they say."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hrsa_cam import kinematics as kin
from hrsa_cam.exceptions import ShapeError
from hrsa_cam.motion import (
    PartDistance,
    ball_gouge_margin,
    body_travel_bound,
    chord_deviation,
    disc_only_limits,
    move_line,
    pass_curve,
    pass_curves,
    pass_runs,
    slerp,
    tip_and_axis,
    within_limits_w,
)
from hrsa_cam.robot import Robot, tool_frame


def _pose():
    T = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = (5.0, -3.0, 20.0)
    return T


def _joint_path(n=30):
    u = np.linspace(0.0, 1.0, n)[:, None]
    q0 = np.array([0.2, 0.4, -0.5, 0.3, 0.1, 0.2])
    return q0 + np.array([0.3, 0.2, 0.4, 0.1, 0.1, 0.05]) * u


def test_pass_curve_interpolates_and_measures_the_tip_arc_length():
    robot = Robot()
    q = _joint_path()
    tips = robot.tool_pose(q)[:, :3, 3]
    # A duplicate point is one knot.
    q2, tips2 = np.insert(q, 5, q[5], axis=0), np.insert(tips, 5, tips[5], axis=0)
    curve = pass_curve(robot, tips2, q2)
    np.testing.assert_array_equal(curve.points, np.delete(np.arange(len(q2)), 6))
    np.testing.assert_allclose(curve.spline(curve.s), kin.to_bending_vector(q), atol=1e-12)
    # Arc length of the tip's curve, from a dense FK polyline (independent of the quadrature).
    w, interval, frac = curve.sample(64)
    assert w.shape == (64 * (len(q) - 1) + 1, 6) and interval[-1] == len(q) - 2
    assert frac[-1] == 1.0
    tip = (robot.base @ kin.forward_bending(w, robot.lengths) @ robot.tool)[:, :3, 3]
    dense = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tip, axis=0), axis=1))])
    np.testing.assert_allclose(dense[::64], curve.s, rtol=1e-3, atol=1e-6)


def test_move_line_is_straight_and_checks_its_input():
    w0, w1 = np.zeros(6), np.arange(6.0)
    line = move_line(w0, w1, 5)
    np.testing.assert_allclose(line[[0, -1]], [w0, w1])
    np.testing.assert_allclose(np.diff(line, axis=0), np.tile(w1 / 4, (4, 1)))
    with pytest.raises(ShapeError):
        move_line(w0, w1, 1)
    with pytest.raises(ShapeError):
        pass_curve(Robot(), np.zeros((3, 2)), np.zeros((3, 6)))


def test_batched_pass_curves_are_the_time_laws_curves_bit_for_bit():
    robot = Robot()
    q = np.concatenate([_joint_path(20), _joint_path(9)[::-1] + 0.05])
    tips = robot.tool_pose(q)[:, :3, 3]
    runs = [np.arange(20), np.arange(20, 29)]
    for run, c in zip(runs, pass_curves(robot, tips, q, runs), strict=True):
        one = pass_curve(robot, tips[run], q[run])
        np.testing.assert_array_equal(c.s, one.s)
        np.testing.assert_array_equal(c.spline.c, one.spline.c)


def test_tip_and_axis_is_the_forward_kinematics():
    robot = Robot(tool=tool_frame((1.0, -2.0, 30.0)), base=_pose())
    w = np.random.default_rng(3).normal(0.0, 0.6, (500, 6))
    w[0] = 0.0  # straight sections
    tip, axis = tip_and_axis(robot, w)
    F = robot.base @ kin.forward_bending(w, robot.lengths) @ robot.tool
    np.testing.assert_allclose(tip, F[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(axis, F[:, :3, 2], atol=1e-12)


def test_body_travel_bound_holds_on_the_backbone():
    # Every backbone point (and the tip) moves at most the bound, for small and large steps.
    robot = Robot(tool=tool_frame((0.0, 0.0, 20.0)))
    rng = np.random.default_rng(5)
    w0 = rng.normal(0.0, 0.5, (300, 6))
    for scale in (1e-3, 1e-2, 5e-2):
        w1 = w0 + rng.normal(0.0, scale, w0.shape)
        q0, q1 = kin.from_bending_vector(w0), kin.from_bending_vector(w1)
        b0 = kin.backbone(q0, robot.lengths, 21).points.reshape(len(w0), -1, 3)
        b1 = kin.backbone(q1, robot.lengths, 21).points.reshape(len(w0), -1, 3)
        moved = np.linalg.norm(b1 - b0, axis=2).max(axis=1)
        tips = [robot.tool_pose(q)[:, :3, 3] for q in (q0, q1)]
        moved = np.maximum(moved, np.linalg.norm(tips[1] - tips[0], axis=1))
        assert np.all(moved <= body_travel_bound(robot, w1, w0) * (1 + 1e-3) + 1e-12)


def test_part_distance_matches_trimesh_and_finds_the_inside():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    part = PartDistance(mesh)
    rng = np.random.default_rng(2)
    p = rng.normal(0.0, 8.0, (400, 3))
    expect = -trimesh.proximity.signed_distance(mesh, p)  # trimesh: positive inside
    np.testing.assert_allclose(part.distance(p, np.inf), expect, atol=1e-9)
    # Signed only near the surface: outside points beyond reach read their (true) distance.
    far = p[expect > 2.0]
    np.testing.assert_allclose(part.distance(far, 1.0), expect[expect > 2.0], atol=1e-9)
    # A ball at 1 mm from the surface of radius 3 is 2 mm in.
    c = np.array([[0.0, 0.0, -11.0]])
    g = ball_gouge_margin(part, c, 3.0, 0.0)
    assert abs(g[0] - (np.linalg.norm(c) - 10.0 - 3.0)) < 0.1  # the facets are within 0.1


def test_chord_slerp_and_runs_against_closed_forms():
    a, b = np.array([[0.0, 0, 0]]), np.array([[10.0, 0, 0]])
    d, t = chord_deviation(np.array([[4.0, 3.0, 0.0]]), a, b)
    assert d[0] == pytest.approx(3.0) and t[0] == pytest.approx(0.4)
    d, t = chord_deviation(np.array([[-4.0, 3.0, 0.0]]), a, b)
    assert d[0] == pytest.approx(5.0) and t[0] == 0.0
    x, z = np.array([[1.0, 0, 0]]), np.array([[0.0, 0, 1]])
    mid = slerp(x, z, np.array([0.5]))
    np.testing.assert_allclose(mid, [[np.sqrt(0.5), 0, np.sqrt(0.5)]], atol=1e-15)
    kinds = np.array([1, 0, 0, 0, 2, 1, 0, 0, 2, 0], np.int8)
    passes = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 2])
    runs = pass_runs(kinds, passes)
    assert [r.tolist() for r in runs] == [[1, 2, 3], [6, 7]]


def test_limits_in_w_are_the_disc_of_each_section():
    robot = Robot()
    assert disc_only_limits(robot)
    edge = np.pi / 2
    w = np.array(
        [
            [edge, 0, 0, 0, 0, 0],  # on the disc's edge
            [edge * np.cos(1.0), edge * np.sin(1.0), 0, 0, 0, 0],
            [edge * 1.001, 0, 0, 0, 0, 0],  # just beyond
            [0, 0, 0, 0, edge * 0.8, -edge * 0.7],  # beyond, off the axes
        ]
    )
    assert within_limits_w(robot, w).tolist() == [True, True, False, False]


def test_the_judge_in_pieces_is_the_judge_whole(monkeypatch):
    """judge_passes holds one piece of runs at a time (memory): on the blade example (a raster
    with its ball against the mesh, so gouge, chord and clearance are all judged), pieces of a
    few points give the plan that one piece gives, value for value."""
    from pathlib import Path

    from hrsa_cam import motion, planner
    from hrsa_cam.job import load_job

    job = load_job(Path(__file__).parents[1] / "jobs" / "blade_raster.yaml")
    op = job.operations[0]
    whole = planner.plan_operation(job, op)
    monkeypatch.setattr(motion, "JUDGE_PIECE_POINTS", 5)
    pieces = planner.plan_operation(job, op)
    assert whole.gouge_margin is not None and np.isfinite(whole.gouge_margin).sum() > 100
    for name in ("q", "ok", "gouge_margin", "chord_deviation", "clearance", "move_clearance"):
        np.testing.assert_array_equal(getattr(pieces, name), getattr(whole, name), err_msg=name)
    assert pieces.violations == whole.violations


class _CountedPart(PartDistance):
    """A PartDistance that counts the points it is asked about."""

    asked = 0

    def unsigned(self, points: np.ndarray) -> np.ndarray:
        self.asked += len(points)
        return super().unsigned(points)


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_least_ball_margin_per_run_is_the_minimum_of_every_sample_bit_for_bit(shape):
    # motion._least_ball skips the centres that a Lipschitz bound from their queried
    # neighbours, or their distance from the part's box, proves are not the least of their
    # run; the result is the minimum of ball_gouge_margin over every centre of each run, bit
    # for bit. Runs are straight lines towards, along, through and away from the part (some
    # end deep inside it, where the margin is signed only near the surface), with 17 to 129
    # samples; beside the box's faces its box distance is the exact distance.
    from hrsa_cam.motion import _least_ball

    if shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    else:
        mesh = trimesh.creation.box(extents=(20.0, 14.0, 8.0))
    part = PartDistance(mesh)
    rng = np.random.default_rng(31)
    count = rng.integers(17, 130, 300)
    a = rng.normal(0.0, 1.0, (300, 3))
    a *= (rng.uniform(5.0, 30.0, 300) / np.linalg.norm(a, axis=1))[:, None]
    b = a + rng.normal(0.0, 10.0, (300, 3))
    b[:60] = a[:60] + rng.normal(0.0, 10.0, (60, 3)) * (1.0, 1.0, 0.0)  # level runs
    run = np.repeat(np.arange(300), count)
    t = (np.arange(len(run)) - np.repeat(np.cumsum(count) - count, count)) / (count[run] - 1)
    centres = a[run] + t[:, None] * (b - a)[run]
    step = np.linalg.norm(np.diff(centres, axis=0), axis=1)[run[1:] == run[:-1]]
    for radius, spacing in ((3.0, float(step.max())), (1.0, 0.0), (0.5, 0.2)):
        every = ball_gouge_margin(part, centres, radius, spacing)
        expect = np.full(300, np.inf)
        np.minimum.at(expect, run, every)
        counted = _CountedPart(mesh)
        got = _least_ball(counted, centres, radius, spacing, count)
        np.testing.assert_array_equal(got, expect)
        assert counted.asked < 0.6 * len(centres)  # the skip is exercised
        assert np.any(expect < -radius) and np.any(expect > 0.0)  # inside and clear runs


def test_tip_rate_without_a_tool_offset_is_the_general_formula_bit_for_bit():
    # motion._tip_rate_w skips the lever term when the tip is the end effector's origin; the
    # general formula (v + om x lever, lever = R @ offset) gives the same norms, bit for bit.
    from hrsa_cam.motion import _tip_rate_w

    robot = Robot(tool=tool_frame(offset_mm=(0.0, 0.0, 0.0)))
    assert not np.any(robot.tool[:3, 3])
    rng = np.random.default_rng(41)
    w = rng.uniform(-1.2, 1.2, (2000, 6))
    w[:100] = 0.0  # straight sections
    dw = rng.normal(0.0, 0.01, (2000, 6))
    J = robot.commanded_bending_jacobian(w)
    lever = robot.commanded_forward_bending(w)[:, :3, :3] @ robot.tool[:3, 3]
    v = np.einsum("mij,mj->mi", J[:, :3], dw)
    om = np.einsum("mij,mj->mi", J[:, 3:], dw)
    expect = np.linalg.norm(v + np.cross(om, lever), axis=1)
    np.testing.assert_array_equal(_tip_rate_w(robot, w, dw), expect)


def test_every_cut_point_of_the_blade_has_a_gouge_margin():
    """A pass's last point is judged as the end of the interval before it: the report gives it
    that interval's margin (it was ``inf``, an empty cell, on every pass end), which is never
    above the ball's own margin there (trimesh's signed distance of the centre less the
    radius, independent of our distance code)."""
    from pathlib import Path

    import trimesh

    from hrsa_cam import planner
    from hrsa_cam.job import load_job
    from hrsa_cam.kinds import PointKind

    job = load_job(Path(__file__).parents[1] / "jobs" / "blade_raster.yaml")
    op = planner.plan_operation(job, job.operations[0])
    cut = op.toolpath.kinds == PointKind.CUT
    assert op.gouge_margin is not None and np.all(np.isfinite(op.gouge_margin[cut]))
    nxt = np.r_[op.toolpath.passes[1:], -1]
    last = np.flatnonzero(cut & ((nxt != op.toolpath.passes) | ~np.r_[cut[1:], False]))
    assert len(last) >= 2
    centre = op.achieved[last, :3, 3]
    own = -trimesh.proximity.signed_distance(job.part, centre) - job.spec.robot.tool.radius_mm
    assert np.all(op.gouge_margin[last] <= own + 1e-6)
