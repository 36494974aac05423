"""The time law against independent truths: finite differences of the sampled motion (mean value
and Peano-kernel bounds: a k-th difference over k steps of 1 ms is a weighted average of the
k-th derivative), ruckig's own velocity interface, FK of the samples against the target path."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
import ruckig
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam import kinematics as kin
from hrsa_cam.kinds import PointKind
from hrsa_cam.robot import Robot
from hrsa_cam.timing import (
    MoveSegment,
    OperationPath,
    PassSegment,
    scurve_distance,
    scurve_duration,
    scurve_reach,
    time_operations,
)

DT = 1e-3


def synthetic_op(robot, n=400, q0=None, dq=None, feed=10.0, name="op", curve=0.1):
    """An operation whose targets are FK of a smooth joint path: APPROACH, CUTs, RETRACT."""
    u = np.linspace(0.0, 1.0, n)[:, None]
    q0 = np.array([0.2, 0.4, -0.5, 0.3, 0.1, 0.2]) if q0 is None else np.asarray(q0)
    dq = np.array([0.3, 0.2, 0.4, 0.1, 0.1, 0.05]) if dq is None else np.asarray(dq)
    q = q0 + dq * u + curve * np.sin(2.0 * u) * np.array([0, 1, 0, 1, 0, 1])
    kinds = np.full(n, PointKind.CUT, np.int8)
    kinds[0], kinds[-1] = PointKind.APPROACH, PointKind.RETRACT
    return OperationPath.from_joint_path(robot, q, name=name, kinds=kinds, feed_mm_s=feed)


def finite_rates(w):
    """Max |k-th difference| / DT^k per component, k = 1, 2, 3 (uniform 1 ms samples)."""
    return [np.abs(np.diff(w, k, axis=0)).max(axis=0) / DT**k for k in (1, 2, 3)]


def sample_uniform(traj):
    # Drop the last, shorter step: the differences need a uniform grid.
    t = np.arange(0.0, traj.duration, DT)
    return t, traj.evaluate(t)[0]


def assert_within_limits(robot, traj):
    _, w = sample_uniform(traj)
    vel, acc, jerk = finite_rates(w)
    assert np.all(vel <= robot.vel_limit * (1 + 1e-9)), vel / robot.vel_limit
    assert np.all(acc <= robot.acc_limit * (1 + 1e-6)), acc / robot.acc_limit
    # 1e-16 rad position noise over a 1e-9 s^3 denominator is ~1e-6 rad/s^3.
    assert np.all(jerk <= robot.jerk_limit * (1 + 1e-6) + 1e-5), jerk / robot.jerk_limit


def polyline_distance(points, poly):
    """Distance of each point (M, 3) from a polyline (K, 3), brute force in chunks."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(points))
    for i in range(0, len(points), 512):
        p = points[i : i + 512, None, :]
        f = np.clip(np.einsum("mki,ki->mk", p - a, ab) / den, 0, 1)
        d = np.linalg.norm(p - (a + f[..., None] * ab), axis=-1)
        out[i : i + 512] = d.min(axis=1)
    return out


@settings(max_examples=40, deadline=None)
@given(
    v0=st.floats(0, 50),
    v1=st.floats(0, 50),
    acc=st.floats(10, 2000),
    jerk=st.floats(100, 20000),
)
def test_scurve_matches_ruckig_velocity_interface(v0, v1, acc, jerk):
    inp = ruckig.InputParameter(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_velocity, inp.target_velocity = [v0], [v1]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [100.0], [acc], [jerk]
    traj = ruckig.Trajectory(1)
    ruckig.Ruckig(1).calculate(inp, traj)
    assert scurve_duration(v1 - v0, acc, jerk) == pytest.approx(traj.duration, rel=1e-9, abs=1e-12)
    pos = traj.at_time(traj.duration)[0][0]
    assert scurve_distance(v0, v1, acc, jerk) == pytest.approx(pos, rel=1e-8, abs=1e-10)


def test_limits_hold_at_1ms_and_feed_is_kept():
    robot = Robot()
    ops = [synthetic_op(robot, 400, name="a"), synthetic_op(robot, 300, q0=[0.5] * 6, name="b")]
    traj = time_operations(robot, ops)
    assert_within_limits(robot, traj)
    # Limits do not bind here: the time law loses under 5 % to ramps.
    assert traj.feed_limited_time_s / traj.duration >= 0.95
    for seg in traj.segments:
        if not isinstance(seg, PassSegment):
            continue
        t = np.arange(seg.t_start, seg.t_start + seg.duration, DT)
        w = seg.evaluate(t)[0]
        tip = robot.tool_pose(kin.from_bending_vector(w))[:, :3, 3]
        speed = np.linalg.norm(np.diff(tip, axis=0), axis=1) / DT
        feed = ops[seg.op].feed_mm_s
        # Chords are never longer than arcs; the spline's arc may exceed the polyline's by a hair.
        assert speed.max() <= feed * (1 + 1e-3)
        # Cruising at the feed in the middle, never stopping inside the pass.
        mid = slice(len(speed) // 4, 3 * len(speed) // 4)
        assert np.allclose(speed[mid], feed, rtol=2e-3)
        assert speed[1:-1].min() > 0


def test_tip_follows_target_polyline():
    robot = Robot()
    op = synthetic_op(robot, 300)
    traj = time_operations(robot, [op])
    for seg in traj.segments:
        if isinstance(seg, PassSegment):
            t = np.arange(seg.t_start, seg.t_start + seg.duration, DT)
            tip = robot.tool_pose(kin.from_bending_vector(seg.evaluate(t)[0]))[:, :3, 3]
            assert polyline_distance(tip, op.positions[seg.points]).max() < 0.05


def test_velocity_limit_binds_and_is_respected():
    """At a feed the joints cannot follow, the pass slows to what the limits allow."""
    robot = Robot(vel_limit=np.full(6, 0.05))
    op = synthetic_op(robot, 300, feed=200.0)
    traj = time_operations(robot, [op])
    assert_within_limits(robot, traj)
    seg = next(s for s in traj.segments if isinstance(s, PassSegment))
    assert seg.duration > seg.length_mm / 200.0 * 2
    # And the binding component runs close to its limit somewhere (no needless slowness).
    use = traj.velocity_use()[0]
    assert use.max() > 0.7


def test_junctions_continuous_and_derivatives_match_differences():
    robot = Robot()
    traj = time_operations(robot, [synthetic_op(robot, 200, name="a"), synthetic_op(robot, 200)])
    h = 1e-6
    for seg in traj.segments[1:]:
        t0 = seg.t_start
        w, wd, wdd = traj.evaluate(np.array([t0 - h, t0, t0 + h]))
        assert np.abs(wd).max() < 1e-3 and np.abs(wdd).max() < 1e-1  # at rest
        assert np.abs(w[2] - w[0]).max() < 1e-8  # no jump
    t = np.linspace(0.01, traj.duration - 0.01, 50)
    _, wd0, wdd0 = traj.evaluate(t)
    wp, wm = traj.evaluate(t + h)[0], traj.evaluate(t - h)[0]
    assert np.allclose((wp - wm) / (2 * h), wd0, atol=1e-6)
    vp, vm = traj.evaluate(t + h)[1], traj.evaluate(t - h)[1]
    assert np.allclose((vp - vm) / (2 * h), wdd0, atol=1e-3)


def test_moves_are_straight_in_w_and_sampled():
    robot = Robot()
    traj = time_operations(robot, [synthetic_op(robot, 100, name="a"), synthetic_op(robot, 100)])
    samples = traj.move_samples(0.01)
    assert len(samples.times) > 0
    for k in np.unique(samples.segment):
        seg = traj.segments[k]
        assert isinstance(seg, MoveSegment)
        sel = samples.segment == k
        d = seg.w_end - seg.w_start
        rel = samples.w[sel] - seg.w_start
        frac = rel @ d / (d @ d)
        assert np.allclose(rel, frac[:, None] * d, atol=1e-9)
        tip = robot.tool_pose(samples.q[sel])[:, :3, 3]
        assert np.allclose(tip, samples.tip[sel], atol=1e-9)


def test_a_move_sent_to_another_process_moves_the_same():
    # ruckig's Trajectory does not pickle; a move is timed again from its input where it is
    # unpickled, and must give the same motion, bit for bit, at any time (and a move whose
    # input is unknown refuses to be sent rather than arrive different).
    robot = Robot()
    traj = time_operations(robot, [synthetic_op(robot, 60, name="a"), synthetic_op(robot, 60)])
    moves = [s for s in traj.segments if isinstance(s, MoveSegment)]
    assert len(moves) >= 2
    for seg in moves:
        back = pickle.loads(pickle.dumps(seg))
        t = seg.t_start + np.linspace(-0.1, 1.1, 97) * seg.duration
        assert back.duration == seg.duration and back.t_start == seg.t_start
        for a, b in zip(seg.evaluate(t), back.evaluate(t), strict=True):
            assert np.array_equal(a, b)
    bare = dataclasses.replace(moves[0], limits=None)
    with pytest.raises(TypeError, match="without its limits"):
        pickle.dumps(bare)


def test_edge_and_straight_crossings_are_smooth():
    """qd1 crosses +90 deg and section 2 passes through straight: no jump counts as motion."""
    robot = Robot()
    n = 300
    u = np.linspace(0, 1, n)
    # Section 1: direction sweeps across +90 deg at a constant bend; section 2: a bend through 0.
    w = np.zeros((n, 6))
    ang = np.deg2rad(80 + 20 * u)
    w[:, 0], w[:, 1] = 0.5 * np.cos(ang), 0.5 * np.sin(ang)
    w[:, 2], w[:, 3] = 0.3 - 0.6 * u, 0.1
    w[:, 4], w[:, 5] = 0.2, 0.1 + 0.1 * u
    q = kin.from_bending_vector(w)
    assert np.ptp(q[:, 0]) > np.pi / 2  # the folded qd1 jumps
    op = OperationPath.from_joint_path(robot, q, feed_mm_s=10.0)
    traj = time_operations(robot, [op])
    assert_within_limits(robot, traj)
    assert traj.feed_limited_time_s / traj.duration >= 0.95


def test_bad_input_is_input_error():
    robot = Robot()
    with pytest.raises(ValueError, match="feed"):
        synthetic_op(robot, 10, feed=0.0)
    with pytest.raises(ValueError, match="no operations"):
        time_operations(robot, [])


@settings(max_examples=200, deadline=None)
@given(
    v0=st.floats(0, 50),
    length=st.floats(1e-4, 100),
    acc=st.floats(10, 3000),
    jerk=st.floats(100, 30000),
    vmax=st.floats(0, 100),
)
def test_reach_is_feasible_and_nearly_maximal(v0, length, acc, jerk, vmax):
    """The fastest speed reachable within a length: checked against the distance formula."""
    vmax = max(vmax, v0)
    v = scurve_reach(v0, length, acc, jerk, vmax)
    assert v0 <= v <= vmax
    assert scurve_distance(v0, v, acc, jerk) <= length
    if v < vmax:
        assert scurve_distance(v0, v + 1e-6 * (1 + v), acc, jerk) > length


def test_acceleration_and_jerk_binding_pass_stays_within_and_near_limits():
    """A pass where the tip nearly stops while the joints keep moving: the law slows there, stays
    within every limit at 1 ms, and uses most of the binding one (it is not needlessly slow)."""
    robot = Robot()
    u = np.linspace(0.0, 1.0, 400)[:, None]
    q = np.array([0.1, 0.5, -0.3, 0.4, 0.2, 0.3]) + u * [0, 0, 0, 0, 0.6, 0]
    q = q + 0.05 * np.sin(3 * u) * np.array([0, 1, 0, 1, 0, 0])
    op = OperationPath.from_joint_path(robot, q, feed_mm_s=20.0)
    traj = time_operations(robot, [op])
    assert_within_limits(robot, traj)
    _, w = sample_uniform(traj)
    vel, acc, jerk = finite_rates(w)
    use = max(
        (vel / robot.vel_limit).max(),
        (acc / robot.acc_limit).max(),
        (jerk / robot.jerk_limit).max(),
    )
    assert use > 0.8
    seg = traj.segments[0]
    assert seg.duration > 1.2 * seg.length_mm / 20.0  # it did have to slow down
