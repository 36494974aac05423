"""Robot value type: tool-tip FK on top of forward, frames, validation."""

from __future__ import annotations

import numpy as np
import pytest

from hrsa_cam import kinematics as kin
from hrsa_cam.geometry import invert_pose
from hrsa_cam.robot import Robot, tool_frame


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_tool_pose_straight_arm_closed_form():
    base = np.eye(4)
    base[:3, :3] = rot_x(np.pi / 2)  # base z axis along -y of the part
    base[:3, 3] = [10, 20, 30]
    robot = Robot(base=base, tool=tool_frame([0, 0, 15], [0, 0, 1]))
    T = robot.tool_pose(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [10, 20 - 315, 30], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, -1, 0], atol=1e-15)


def test_ee_targets_inverts_tool_pose():
    rng = np.random.default_rng(3)
    base = np.eye(4)
    base[:3, :3] = rot_x(0.3)
    base[:3, 3] = [1, -2, 3]
    robot = Robot(base=base, tool=tool_frame([2, 1, 12], [0.1, 0.2, 1.0]))
    q = rng.uniform(-1.5, 1.5, (20, 6))
    np.testing.assert_allclose(robot.ee_targets(robot.tool_pose(q)), kin.forward(q), atol=1e-11)
    np.testing.assert_allclose(invert_pose(base) @ base, np.eye(4), atol=1e-15)


def test_tool_frame_is_orthonormal_with_z_along_axis():
    for axis in ([0, 0, 1], [1, 0, 0], [0.3, -0.2, 0.9], [1, 1e-9, 0]):
        T = tool_frame([1, 2, 3], axis)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) > 0
        np.testing.assert_allclose(R[:, 2], np.asarray(axis) / np.linalg.norm(axis), atol=1e-15)


def test_within_limits():
    r = Robot(joint_limits=np.tile([-0.5, 0.5], (6, 1)))
    assert r.within_limits(np.zeros(6))
    assert not r.within_limits(np.array([0, 0.6, 0, 0, 0, 0]))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"lengths": [100, 0, 100]}, "lengths"),
        ({"joint_limits": np.tile([0.5, -0.5], (6, 1))}, "joint_limits"),
        ({"joint_limits": np.tile([-2.0, 2.0], (6, 1))}, "joint_limits"),
        ({"base": np.diag([1.0, 1.0, -1.0, 1.0])}, "base"),
        ({"tool": np.ones((3, 3))}, "tool"),
        ({"body_radius": [1, -1, 1]}, "body_radius"),
        ({"vel_limit": 0.0}, "vel_limit"),
    ],
)
def test_bad_robot(kwargs, key):
    with pytest.raises(ValueError, match=key):
        Robot(**kwargs)


def test_tool_frame_rejects_zero_axis():
    with pytest.raises(ValueError, match=r"tool\.axis"):
        tool_frame([0, 0, 0], [0, 0, 0])
