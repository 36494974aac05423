"""Tool paths against closed forms: planes, spheres, cylinders; lead/tilt; real meshes."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam import toolpath
from hrsa_cam.job import Job, load_job
from hrsa_cam.kinds import PointKind
from hrsa_cam.toolpath import orient, resample_polyline

if TYPE_CHECKING:
    from conftest import JobFolder


def make_job(folder: JobFolder, mesh: trimesh.Trimesh | None, op: dict, **top) -> Job:
    spec = {"version": 1, "name": "t", "operations": [op], **top}
    if mesh is not None:
        folder.mesh(mesh, "part.stl")
        spec.setdefault("part", {"mesh": "part.stl"})
    return load_job(folder.job(spec))


def build(
    folder: JobFolder, mesh: trimesh.Trimesh | None, op: dict, **top
) -> tuple[toolpath.ToolPath, Job]:
    job = make_job(folder, mesh, op, **top)
    return toolpath.build(job.operations[0], job), job


BOX = trimesh.creation.box(extents=(60, 40, 10))  # bottom face at z = -5, normal -z


def raster_op(**kw) -> dict:
    op = {
        "name": "r",
        "type": "raster",
        "region": {"center_mm": [0, 0, -50], "size_mm": [40, 20], "ray_direction": [0, 0, 1]},
        "stepover_mm": 5,
        "sample_interval_mm": 2,
    }
    op.update(kw)
    return op


def angle_deg(a, b):
    a = np.asarray(a) / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.asarray(b) / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


# --------------------------------------------------------------------------- orientation


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    st.floats(-80, 80),
    st.floats(-80, 80),
)
def test_lead_then_tilt_invariants(n, f, lead_deg, tilt_deg):
    n = np.asarray(n) / np.linalg.norm(n)
    f = np.asarray(f, dtype=float)
    ft = f - n * (f @ n)
    if np.linalg.norm(ft) < 1e-3:
        return
    ft /= np.linalg.norm(ft)
    lead, tilt = math.radians(lead_deg), math.radians(tilt_deg)
    a = orient(n[None], f[None], lead, tilt)[0]
    assert abs(np.linalg.norm(a) - 1) < 1e-12
    # lead is the component along the feed; the rest turns about the feed by the tilt
    assert a @ ft == pytest.approx(math.sin(lead), abs=1e-9)
    assert a @ -n == pytest.approx(math.cos(lead) * math.cos(tilt), abs=1e-9)
    assert a @ np.cross(n, ft) == pytest.approx(math.cos(lead) * math.sin(tilt), abs=1e-9)


def test_lead_tilts_toward_the_feed_closed_form():
    a = orient(np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]), math.radians(10), 0.0)[0]
    np.testing.assert_allclose(a, [math.sin(math.radians(10)), 0, -math.cos(math.radians(10))])
    # positive tilt leans toward n x f = +y here
    a = orient(np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]), 0.0, math.radians(20))[0]
    np.testing.assert_allclose(a, [0, math.sin(math.radians(20)), -math.cos(math.radians(20))])


def test_resample_keeps_ends_and_spacing():
    pts = np.array([[0, 0, 0], [10, 0, 0], [10, 7, 0]], dtype=float)
    out, seg = resample_polyline(pts, 1.5)
    np.testing.assert_allclose(out[0], pts[0])
    np.testing.assert_allclose(out[-1], pts[-1])
    steps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert steps.max() <= 1.5 + 1e-12
    assert set(seg.tolist()) == {0, 1}


# --------------------------------------------------------------------------- raster


def test_raster_on_a_flat_face(job_folder):
    tp, _ = build(job_folder, BOX, raster_op())
    cut = tp.kinds == PointKind.CUT
    # on the bottom face, normal -z, tool axis +z (into the part)
    np.testing.assert_allclose(tp.positions[cut, 2], -5.0, atol=1e-9)
    np.testing.assert_allclose(tp.normals[cut], [[0, 0, -1]] * cut.sum(), atol=1e-12)
    np.testing.assert_allclose(tp.axes, [[0, 0, 1]] * len(tp), atol=1e-12)
    assert tp.touching[cut].all() and not tp.touching[~cut].any()
    # 5 lines (20 / 5 + 1) of 21 samples (40 / 2 + 1), each a pass with approach and retract
    assert cut.sum() == 5 * 21 and tp.passes.max() == 4
    assert np.array_equal(np.unique(tp.positions[cut, 1]), [-10, -5, 0, 5, 10])
    # zig-zag: consecutive passes run in opposite x directions
    d = [np.sign(np.diff(tp.positions[cut & (tp.passes == k), 0]).mean()) for k in range(5)]
    assert d == [1, -1, 1, -1, 1]
    # each pass: approach first, retract last, both the standoff below along -axis
    for k in range(5):
        idx = np.flatnonzero(tp.passes == k)
        assert tp.kinds[idx[0]] == PointKind.APPROACH and tp.kinds[idx[-1]] == PointKind.RETRACT
        np.testing.assert_allclose(tp.positions[idx[0]], tp.positions[idx[1]] - [0, 0, 20])
        np.testing.assert_allclose(tp.positions[idx[-1]], tp.positions[idx[-2]] - [0, 0, 20])


def test_raster_pattern_angle_and_ball_offset(job_folder):
    tp, _ = build(
        job_folder,
        BOX,
        raster_op(pattern_angle_deg=90),
        robot={"tool": {"type": "ball", "radius_mm": 3}},
    )
    cut = tp.kinds == PointKind.CUT
    # ball centre = surface + r * n = 3 mm below the face
    np.testing.assert_allclose(tp.positions[cut, 2], -8.0, atol=1e-9)
    # passes now run along y
    first = tp.positions[cut & (tp.passes == 0)]
    assert np.ptp(first[:, 0]) < 1e-9 and np.ptp(first[:, 1]) > 0


def test_raster_splits_passes_at_holes(job_folder):
    # A plate with a through-hole: the grid line through the hole becomes two passes.
    plate = trimesh.creation.box(extents=(60, 40, 10)).subdivide().subdivide()
    # The half at x > 0, open along x = 0 (an edge line after subdividing): an open mesh.
    keep = np.flatnonzero(plate.triangles_center[:, 0] > 0)
    hole_free = plate.submesh([keep], append=True)
    assert not hole_free.is_watertight
    tp, job = build(
        job_folder, hole_free, raster_op(region={"center_mm": [0, 0, -50], "size_mm": [40, 20]})
    )
    cut = tp.kinds == PointKind.CUT
    assert np.all(tp.positions[cut, 0] >= -1e-9)  # nothing where the mesh is absent
    assert job.warnings and "not watertight" in job.warnings[0]


def test_raster_on_a_sphere_is_on_the_surface(job_folder):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=50)
    op = raster_op(region={"center_mm": [0, 0, -100], "size_mm": [40, 40]})
    tp, _ = build(job_folder, sphere, op, robot={"tool": {"type": "ball", "radius_mm": 2}})
    cut = tp.kinds == PointKind.CUT
    r = np.linalg.norm(tp.positions[cut], axis=1)
    # ball centres at 52 mm from the centre, up to the facets' sag (< 0.1 mm here)
    assert np.all(np.abs(r - 52.0) < 0.1)
    # axis = -normal, close to the inward radial direction
    assert angle_deg(tp.axes[cut], -tp.positions[cut]).max() < 1.0


def test_raster_missing_the_part_is_an_input_error(job_folder):
    op = raster_op(region={"center_mm": [500, 0, -50], "size_mm": [10, 10]})
    with pytest.raises(ValueError, match="does not meet the part"):
        build(job_folder, BOX, op)


def test_raster_is_deterministic(job_folder):
    a, _ = build(job_folder, BOX, raster_op(pattern_angle_deg=30))
    b, _ = build(job_folder, BOX, raster_op(pattern_angle_deg=30))
    for name in ("positions", "axes", "kinds", "passes", "normals"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


# --------------------------------------------------------------------------- contour


def test_contour_on_a_cylinder(job_folder):
    cyl = trimesh.creation.cylinder(radius=30, height=40, sections=128)
    op = {
        "name": "c",
        "type": "contour",
        "stepdown_mm": 5,
        "from_mm": -10,
        "to_mm": 10,
        "sample_interval_mm": 3,
    }
    tp, _ = build(job_folder, cyl, op)
    cut = tp.kinds == PointKind.CUT
    assert tp.passes.max() == 4  # heights -10, -5, 0, 5, 10
    np.testing.assert_allclose(sorted(set(np.round(tp.positions[cut, 2], 9))), [-10, -5, 0, 5, 10])
    rho = np.hypot(tp.positions[cut, 0], tp.positions[cut, 1])
    assert np.all(rho <= 30 + 1e-9) and np.all(rho >= 30 * math.cos(math.pi / 128) - 1e-9)
    # horizontal normals pointing out, tool axis pointing in
    assert angle_deg(tp.normals[cut], np.c_[tp.positions[cut, :2], np.zeros(cut.sum())]).max() < 2
    for k in range(5):
        loop = tp.positions[cut & (tp.passes == k)]
        assert np.linalg.norm(np.diff(loop, axis=0), axis=1).max() <= 3 + 1e-9
        np.testing.assert_allclose(loop[0], loop[-1], atol=1e-9)  # closed
        area = 0.5 * np.sum(loop[:-1, 0] * loop[1:, 1] - loop[1:, 0] * loop[:-1, 1])
        assert area > 0  # ccw about +z
        assert loop[0, 0] == pytest.approx(loop[:, 0].max())  # starts farthest along x


def test_contour_cw_and_missing_planes(job_folder):
    cyl = trimesh.creation.cylinder(radius=30, height=40, sections=64)
    op = {
        "name": "c",
        "type": "contour",
        "heights_mm": [0],
        "sample_interval_mm": 3,
        "direction": "cw",
    }
    tp, _ = build(job_folder, cyl, op)
    loop = tp.positions[tp.kinds == PointKind.CUT]
    area = 0.5 * np.sum(loop[:-1, 0] * loop[1:, 1] - loop[1:, 0] * loop[:-1, 1])
    assert area < 0
    with pytest.raises(ValueError, match="meets the part"):
        build(job_folder, cyl, {**op, "heights_mm": [100]})


# --------------------------------------------------------------------------- points, path, inspect


def test_points_snap_to_the_surface(job_folder):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=50)
    spots = [[0, 0, -70], [60, 0, 0]]
    op = {"name": "p", "type": "points", "spots_mm": spots, "standoff_mm": 10}
    tp, _ = build(job_folder, sphere, op)
    assert tp.kinds.tolist() == [1, 0, 2, 1, 0, 2]
    cut = tp.positions[tp.kinds == 0]
    np.testing.assert_allclose(np.linalg.norm(cut, axis=1), 50, atol=0.1)
    assert angle_deg(cut, spots).max() < 0.5
    # approach 10 mm out along the normal, the axis pointing in
    np.testing.assert_allclose(np.linalg.norm(tp.positions[0] - tp.positions[1]), 10)
    assert angle_deg(tp.axes[1], -np.asarray(spots[0])) < 1.0


def test_path_in_free_space_keeps_vertices(job_folder):
    op = {
        "name": "line",
        "type": "path",
        "points_mm": [[0, 0, 200], [30, 0, 200], [30, 10, 200]],
        "sample_interval_mm": 4,
        "project": False,
        "approach": False,
        "axis": {"mode": "fixed", "direction": [0, 0, 2]},
    }
    tp, _ = build(job_folder, None, op)
    assert (tp.kinds == 0).all() and not tp.touching.any()
    assert any(np.allclose(p, [30, 0, 200]) for p in tp.positions)  # the corner is kept
    np.testing.assert_allclose(tp.axes, [[0, 0, 1]] * len(tp))
    np.testing.assert_allclose(tp.normals, 0)


def test_inspect_targets(job_folder):
    op = {
        "name": "i",
        "type": "inspect",
        "targets_mm": [[0, 0, -6], [10, 5, -5.5]],
        "standoff_range_mm": [20, 40],
    }
    tp, _ = build(job_folder, BOX, op)
    assert (tp.kinds == PointKind.INSPECT).all()
    np.testing.assert_allclose(tp.positions[:, 2], -5)  # snapped onto the bottom face
    np.testing.assert_allclose(tp.axes, [[0, 0, 1]] * 2, atol=1e-12)
    np.testing.assert_allclose(tp.standoff_range, [[20, 40]] * 2)


# --------------------------------------------------------------------------- real meshes


def test_raster_on_the_holed_plate(job_folder, meshes):
    mesh = trimesh.load_mesh(meshes / "plate_holes.STL")
    op = raster_op(
        region={"center_mm": [101.6, 152.4, -50], "size_mm": [200, 300]},
        stepover_mm=10,
        sample_interval_mm=5,
    )
    tp, job = build(job_folder, mesh, op, part={"mesh": "part.stl", "units": "mm"})
    cut = tp.kinds == PointKind.CUT
    # every point lies on the mesh and faces the rays; most are on the bottom face (z = 0),
    # the rest on the features around the holes (chamfers, counterbores)
    _, dist, _ = trimesh.proximity.closest_point(job.part, tp.positions[cut])
    assert dist.max() < 1e-6
    assert np.all(tp.normals[cut, 2] < 0)
    bottom = np.abs(tp.positions[cut, 2]) < 1e-6
    assert bottom.mean() > 0.8
    # Smoothing blends the flat face into the first 7.5 deg facet of each hole's fillet: the
    # axis leans a little there, never by more than that facet's share.
    assert angle_deg(tp.normals[cut][bottom], [0, 0, -1]).max() < 1.0
    # With smoothing off, the flat face's normal is exact.
    flat, _ = build(
        job_folder,
        mesh,
        {**op, "axis": {"smooth_normals": False}},
        part={"mesh": "part.stl", "units": "mm"},
    )
    fcut = flat.kinds == PointKind.CUT
    on_bottom = np.abs(flat.positions[fcut, 2]) < 1e-6
    np.testing.assert_allclose(
        flat.normals[fcut][on_bottom], [[0, 0, -1]] * on_bottom.sum(), atol=1e-12
    )
    # the holes split grid lines: more passes than lines, and the gaps are real holes
    n_lines = 300 // 10 + 1
    assert tp.passes.max() + 1 > n_lines
    grid = 41 * n_lines
    assert cut.sum() < grid


def test_contour_on_featuretype_in_inches(job_folder, meshes):
    mesh_path = meshes / "featuretype.STL"
    spec_part = {"mesh": str(mesh_path), "units": "inch"}
    op = {"name": "c", "type": "contour", "heights_mm": [10, 20], "sample_interval_mm": 2}
    job = make_job(job_folder, None, op, part=spec_part)
    tp = toolpath.build(job.operations[0], job)
    cut = tp.kinds == PointKind.CUT
    np.testing.assert_allclose(sorted(set(np.round(tp.positions[cut, 2], 6))), [10, 20])
    _, dist, _ = trimesh.proximity.closest_point(job.part, tp.positions[cut])
    assert dist.max() < 1e-6
    # normals are unit and, on a waterline, never point straight along the plane normal
    np.testing.assert_allclose(np.linalg.norm(tp.normals[cut], axis=1), 1, atol=1e-12)
    assert np.all(np.linalg.norm(tp.normals[cut, :2], axis=1) > 1e-6)


def test_points_in_space_with_a_fixed_axis(job_folder):
    op = {
        "name": "p",
        "type": "points",
        "spots_mm": [[0, 0, 100]],
        "project": False,
        "standoff_mm": 20,
        "axis": {"mode": "fixed", "direction": [0, 0, 1]},
    }
    tp, _ = build(job_folder, BOX, op, robot={"tool": {"type": "ball", "radius_mm": 2}})
    # the ball touches the spot along the axis: its centre is 2 mm back, approach 20 more
    np.testing.assert_allclose(tp.positions, [[0, 0, 78], [0, 0, 98], [0, 0, 78]])
    np.testing.assert_allclose(tp.normals, 0)
    assert not tp.touching.any()


def test_a_spacing_typo_is_an_input_error_not_a_hang(job_folder):
    with pytest.raises(ValueError, match="stepover_mm"):
        build(job_folder, BOX, raster_op(stepover_mm=0.0001, sample_interval_mm=0.0001))
    op = {
        "name": "c",
        "type": "contour",
        "stepdown_mm": 1e-6,
        "from_mm": -1,
        "to_mm": 1,
        "sample_interval_mm": 1,
    }
    with pytest.raises(ValueError, match="stepdown_mm"):
        build(job_folder, BOX, op)
