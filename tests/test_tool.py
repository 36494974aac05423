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
    # Tilted 30 deg, the shank leaning away from the wall: the ball's margin is 1, the shank's
    # front edge (a 4 mm ring in the ball's equator plane: the shank is wider) comes to
    # x = 4 - 4 cos 30 from the wall.
    a = np.array([-math.sin(math.radians(30)), 0, -math.cos(math.radians(30))])
    m = tool.gouge_margin(frames([[4.0, 0, 5.0]], a), part)
    np.testing.assert_allclose(m, [4.0 - 4.0 * math.cos(math.radians(30))], atol=GOUGE_TOL_MM)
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


def tilted(theta: float, about=(0.0, 1.0, 0.0)) -> np.ndarray:
    """The axis -z turned by ``theta`` rad about ``about``."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(theta * np.asarray(about)).apply([0.0, 0.0, -1.0])


@pytest.mark.parametrize("deg", [0.0, 3.0, 10.0, 25.0])
def test_flat_tilted_on_a_plane_rim_depth_is_r_sin_tilt(deg):
    part = slab_below()
    flat = ToolSolid("flat", radius_mm=3.0)
    t = math.radians(deg)
    m = flat.gouge_margin(frames([[0.0, 0, 0]], tilted(t)), part)
    assert -3.0 * math.sin(t) - 1e-9 <= m[0] <= -3.0 * math.sin(t) + GOUGE_TOL_MM
    # Lifted by its tip offset along the normal, the lowest rim point touches.
    lift = flat.tip_offset(np.array([[0.0, 0, 1]]), tilted(t)[None])
    np.testing.assert_allclose(lift, [3.0 * math.sin(t)], atol=1e-12)
    m = flat.gouge_margin(frames([[0.0, 0, lift[0]]], tilted(t)), part)
    assert -GOUGE_TOL_MM <= m[0] <= GOUGE_TOL_MM
    # Above the plane by h, untilted: h.
    m = flat.gouge_margin(frames([[0.0, 0, 1.5]], [0, 0, -1]), part)
    np.testing.assert_allclose(m, [1.5], atol=GOUGE_TOL_MM)


@pytest.mark.parametrize("deg", [0.0, 10.0, 40.0])
def test_bull_tilted_on_a_plane(deg):
    part = slab_below()
    bull = ToolSolid("bull", radius_mm=3.0, corner_radius_mm=1.0)
    t = math.radians(deg)
    depth = 1.0 + 2.0 * math.sin(t) - 1.0 * math.cos(t)  # lowest torus point below the tip
    m = bull.gouge_margin(frames([[0.0, 0, 0]], tilted(t)), part)
    assert -depth - 1e-9 <= m[0] <= -depth + GOUGE_TOL_MM
    lift = bull.tip_offset(np.array([[0.0, 0, 1]]), tilted(t)[None])
    np.testing.assert_allclose(lift, [depth], atol=1e-12)


def test_flat_in_a_concave_corner_rim_enters_the_wall():
    part = corner()
    flat = ToolSolid("flat", radius_mm=3.0)
    x = np.array([1.0, 2.0, 3.5])
    m = flat.gouge_margin(frames(np.c_[x, 0 * x, 0 * x + 1.0], [0, 0, -1]), part)
    want = np.minimum(1.0, x - 3.0)
    assert np.all(m >= want - 1e-9) and np.all(m <= want + GOUGE_TOL_MM)


def cube_corner_up() -> MeshKeepOut:
    """A 10 mm cube standing on a corner: its top vertex at the origin, the diagonal along z."""
    from scipy.spatial.transform import Rotation

    cube = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    d = np.ones(3) / math.sqrt(3.0)
    R = Rotation.align_vectors([[0.0, 0.0, 1.0]], [d])[0].as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    cube.apply_transform(T)
    cube.apply_translation(-cube.vertices[np.argmax(cube.vertices[:, 2])])
    return MeshKeepOut(cube)


@pytest.mark.parametrize("h", [1.0, 0.2, -0.5])
def test_flat_face_over_a_convex_corner(h):
    # The apex meets the middle of the face: the rim (3 mm out, where the cube has fallen
    # away by 3 tan 35.3 deg) is far, and the face's distance is the apex's height h; at
    # h < 0 the apex pokes through the face by -h.
    part = cube_corner_up()
    flat = ToolSolid("flat", radius_mm=3.0)
    m = flat.gouge_margin(frames([[0.0, 0, h]], [0, 0, -1]), part)
    np.testing.assert_allclose(m, [h], atol=1e-9)
    # Off to the side by 5 mm the apex is outside the disk: the rim's closest approach, against
    # 20000 rim points.
    m = flat.gouge_margin(frames([[5.0, 0, 1.0]], [0, 0, -1]), part)
    a = np.linspace(0, 2 * np.pi, 20000)
    dense = part.signed_distance(np.c_[5 + 3 * np.cos(a), 3 * np.sin(a), 0 * a + 1]).min()
    assert dense - 1e-3 <= m[0] <= dense + GOUGE_TOL_MM


def test_far_end_reports_a_lower_bound():
    part = slab_below()
    flat = ToolSolid("flat", radius_mm=3.0)
    m = flat.gouge_margin(frames([[0.0, 0, 20.0]], tilted(0.3)), part)
    # sdf(tip) - r: 17 <= true (20 - 3 sin 0.3 = 19.1).
    np.testing.assert_allclose(m, [17.0], atol=1e-9)


def test_from_job_reads_the_tool_and_its_shank(job_folder):
    from hrsa_cam.job import load_job

    spec = {
        "version": 1,
        "name": "t",
        "robot": {
            "tool": {
                "type": "bull",
                "radius_mm": 2,
                "corner_radius_mm": 0.5,
                "shank_radius_mm": 1.5,
                "offset_mm": [0, 0, 30],
            }
        },
        "tolerances": {"path_mm": 0.02},
        "operations": [
            {
                "name": "p",
                "type": "path",
                "points_mm": [[0, 0, 100], [1, 0, 100]],
                "sample_interval_mm": 1,
                "project": False,
                "axis": {"mode": "fixed", "direction": [0, 0, 1]},
            }
        ],
    }
    job = load_job(job_folder.job(spec))
    tool = ToolSolid.from_job(job)
    assert tool == ToolSolid("bull", 2.0, 0.5, 1.5, 30.0)
    assert job.tolerances.gouge_mm == 0.02  # default: path_mm
    spec["robot"]["tool"] = {"type": "ball", "radius_mm": 3}
    spec["tolerances"] = {"gouge_mm": 0.1}
    job = load_job(job_folder.job(spec))
    assert ToolSolid.from_job(job) == ToolSolid("ball", 3.0, 0.0, 3.0, 0.0)
    assert job.tolerances.gouge_mm == 0.1
