"""The commanded curves between points (hrsa_cam.motion) against independent truths: the knots
are interpolated, the arc length matches a dense FK polyline, samples lie where they say."""

from __future__ import annotations

import numpy as np
import pytest

from hrsa_cam import kinematics as kin
from hrsa_cam.exceptions import ShapeError
from hrsa_cam.motion import move_line, pass_curve
from hrsa_cam.robot import Robot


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
