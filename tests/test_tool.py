"""The tool's solid and its gouge margin against closed forms (planes, a concave corner)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scenes import heightfield_slab

from hrsa_cam.confinement import MeshKeepOut
from hrsa_cam.exceptions import InputError, ShapeError
from hrsa_cam.geometry import frame_from_axis
from hrsa_cam.tool import GOUGE_TOL_MM, ToolSolid


def slab_below(top: float = 0.0) -> MeshKeepOut:
    """A 200 x 200 x 20 mm slab whose top face is the plane z = ``top`` (material below)."""
    T = np.eye(4)
    T[2, 3] = top - 10.0
    return MeshKeepOut(trimesh.creation.box(extents=(200.0, 200.0, 20.0), transform=T))


def corner() -> MeshKeepOut:
    """A concave 90 deg corner: floor z = 0 for x > 0 and a wall x = 0 rising above it
    (material at z < 0, and at x < 0 up to z = 20), seen from x > 0, z > 0."""
    xs = np.array([-30.0, -1e-7, 0.0, 30.0])
    ys = np.linspace(-30, 30, 3)
    under = np.where(xs[:, None] < 0, 20.0, 0.0) + 0 * ys
    # The slab's underside is our surface seen from below: flip it so material is below.
    m = heightfield_slab(xs, ys, -under, 25.0)
    m.apply_transform(np.diag([1.0, 1.0, -1.0, 1.0]))
    trimesh.repair.fix_normals(m)
    return MeshKeepOut(m)


def frames(points, axes) -> np.ndarray:
    p = np.atleast_2d(np.asarray(points, float))
    a = np.broadcast_to(np.asarray(axes, float), p.shape)
    return frame_from_axis(a / np.linalg.norm(a, axis=-1, keepdims=True), p)


def test_ball_beside_a_plane_is_distance_minus_radius():
    part = slab_below()
    ball = ToolSolid("ball", radius_mm=3.0)
    h = np.array([5.0, 3.0, 2.5, 1.0, -0.5])
    m = ball.gouge_margin(frames(np.c_[0 * h, 0 * h, h], [0, 0, -1]), part)
    np.testing.assert_allclose(m, h - 3.0, atol=1e-9)


def test_ball_normal_offset_in_a_concave_corner_gouges_the_wall():
    # The classic CAM failure: a floor point 1 mm from the wall, offset along the floor
    # normal by r = 3, puts the centre 1 mm from the wall: 2 mm inside it.
    part = corner()
    ball = ToolSolid("ball", radius_mm=3.0)
    x = np.array([1.0, 2.0, 3.0, 5.0])
    m = ball.gouge_margin(frames(np.c_[x, 0 * x, 0 * x + 3.0], [0, 0, -1]), part)
    np.testing.assert_allclose(m, np.minimum(x, 3.0) - 3.0, atol=1e-9)


def test_shank_against_a_wall():
    # Tool pointing down (-z) at (x, 0, 5), ball r = 3 clear of the floor; a 4 mm shank 40 mm
    # long rises along +z beside the wall x = 0 (its axis starts 4 mm behind the centre, so its
    # front stays behind the ball's equator): margin x - 4, below the ball's x - 3.
    part = corner()
    tool = ToolSolid("ball", radius_mm=3.0, shank_radius_mm=4.0, length_mm=40.0)
    x = np.array([3.5, 4.5, 6.0])
    f = frames(np.c_[x, 0 * x, 0 * x + 5.0], [0, 0, -1])
    np.testing.assert_allclose(tool.gouge_margin(f, part), x - 4.0, atol=GOUGE_TOL_MM + 1e-6)
    # Without the shank only the ball counts.
    np.testing.assert_allclose(
        ToolSolid("ball", radius_mm=3.0).gouge_margin(f, part), np.minimum(x, 5.0) - 3.0, atol=1e-6
    )
    # Tilted 30 deg, the shank leaning away from the wall: its nearest axis point is
    # (4 + 4 sin 30, 0, 5 + 4 cos 30), 6 mm from the wall (margin 2); the ball's margin is 1.
    a = np.array([-math.sin(math.radians(30)), 0, -math.cos(math.radians(30))])
    np.testing.assert_allclose(
        tool.gouge_margin(frames([[4.0, 0, 5.0]], a), part), [1.0], atol=1e-6
    )
    # Leaning toward the wall: the axis (4 - s/2, 0, 5 + s cos 30) enters the wall (x < 0,
    # z < 20); deepest where s/2 - 4 = 15 - s cos 30, margin -(that depth) - 4.
    c30 = math.cos(math.radians(30))
    b = np.array([0.5, 0, -c30])
    depth = 19.0 / (0.5 + c30) / 2 - 4.0
    m = tool.gouge_margin(frames([[4.0, 0, 5.0]], b), part)
    assert -depth - 4.0 <= m[0] <= -depth - 4.0 + GOUGE_TOL_MM


def test_validation():
    with pytest.raises(InputError):
        ToolSolid("drill", radius_mm=1.0)  # type: ignore[arg-type]
    with pytest.raises(InputError):
        ToolSolid("ball", radius_mm=-1.0)
    with pytest.raises(InputError):
        ToolSolid("bull", radius_mm=1.0, corner_radius_mm=2.0)
    with pytest.raises(ShapeError):
        ToolSolid("ball", radius_mm=1.0).gouge_margin(np.eye(4), slab_below())
    assert ToolSolid("ball", 1.0).gouge_margin(np.zeros((0, 4, 4)), slab_below()).shape == (0,)
