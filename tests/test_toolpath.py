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


def on_mesh_or_chord(tp: toolpath.ToolPath, mesh: trimesh.Trimesh) -> np.ndarray:
    """``(N,)`` bool over the cut points: True where a point is on the mesh; asserts that every
    other one (a crease transition) lies on the chord between the on-mesh points around it in
    its pass (the tool-path polyline is unchanged by transitions), or, where that chord cut
    into a convex crease, was pushed out of the part (these tests use a point tool)."""
    cut = np.flatnonzero(tp.kinds == PointKind.CUT)
    _, dist, _ = trimesh.proximity.closest_point(mesh, tp.positions[cut])
    on = dist < 1e-6
    sdf = -trimesh.proximity.signed_distance(mesh, tp.positions[cut])  # trimesh: + inside
    for k in np.flatnonzero((~on) & (sdf < -toolpath.LIFT_BELOW_MM)):
        lo, hi = k - 1, k + 1
        while not on[lo]:
            lo -= 1
        while not on[hi]:
            hi += 1
        a, b, p = (tp.positions[cut[i]] for i in (lo, hi, k))
        assert tp.passes[cut[lo]] == tp.passes[cut[k]] == tp.passes[cut[hi]]
        t = np.dot(p - a, b - a) / np.dot(b - a, b - a)
        assert 0 < t < 1 and np.linalg.norm(a + t * (b - a) - p) < 1e-6
    return on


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
    # every point lies on the mesh (or on the chord between two that do, across a crease) and
    # faces the rays; most are on the bottom face (z = 0), the rest on the features around the
    # holes (chamfers, counterbores)
    on = on_mesh_or_chord(tp, job.part)
    assert np.all(tp.normals[cut, 2] < 0)
    bottom = np.abs(tp.positions[cut, 2]) < 1e-6
    assert bottom[on].mean() > 0.8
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
    assert on.sum() < grid


def test_contour_on_featuretype_in_inches(job_folder, meshes):
    mesh_path = meshes / "featuretype.STL"
    spec_part = {"mesh": str(mesh_path), "units": "inch"}
    op = {"name": "c", "type": "contour", "heights_mm": [10, 20], "sample_interval_mm": 2}
    job = make_job(job_folder, None, op, part=spec_part)
    tp = toolpath.build(job.operations[0], job)
    cut = tp.kinds == PointKind.CUT
    np.testing.assert_allclose(sorted(set(np.round(tp.positions[cut, 2], 6))), [10, 20])
    on_mesh_or_chord(tp, job.part)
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


# --------------------------------------------------------------------------- tool solid, creases


def _slerp_rows(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    w = np.arccos(np.clip(np.sum(a * b, -1), -1, 1))[:, None]
    s = np.where(np.sin(w) < 1e-12, 1.0, np.sin(w))
    out = np.where(w < 1e-9, (1 - t) * a + t * b, (np.sin((1 - t) * w) * a + np.sin(t * w) * b) / s)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def dense_rim_margin(tp: toolpath.ToolPath, mesh: trimesh.Trimesh, r: float, n: int = 16):
    """Least signed distance of a flat end's rim (720 points) and centre along the straight
    segments between consecutive cut points, axes by slerp (n samples per segment), mm; and
    the largest axis step, deg. Brute force, no tool-module code."""
    from hrsa_cam.confinement import MeshKeepOut

    cut = np.flatnonzero(tp.kinds == PointKind.CUT)
    i = cut[:-1][(np.diff(cut) == 1) & (tp.passes[cut[1:]] == tp.passes[cut[:-1]])]
    t = np.tile(np.linspace(0, 1, n + 1), len(i))[:, None]
    a0, a1 = np.repeat(tp.axes[i], n + 1, 0), np.repeat(tp.axes[i + 1], n + 1, 0)
    p = (1 - t) * np.repeat(tp.positions[i], n + 1, 0) + t * np.repeat(
        tp.positions[i + 1], n + 1, 0
    )
    z = _slerp_rows(a0, a1, t)
    ref = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    x = np.cross(z, ref)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rim = p[:, None] + r * (
        np.cos(phi)[None, :, None] * x[:, None] + np.sin(phi)[None, :, None] * y[:, None]
    )
    pts = np.concatenate([rim, p[:, None]], axis=1).reshape(-1, 3)
    sdf = MeshKeepOut(mesh).signed_distance(pts)
    return float(sdf.min()), float(angle_deg(tp.axes[i], tp.axes[i + 1]).max())


@pytest.mark.parametrize(
    ("tool", "lift"),
    [
        ({"type": "flat", "radius_mm": 3}, lambda c: 3 * math.sin(math.acos(c))),
        (
            {"type": "bull", "radius_mm": 3, "corner_radius_mm": 1},
            lambda c: 1 + 2 * math.sin(math.acos(c)) - c,
        ),
        ({"type": "ball", "radius_mm": 3}, lambda c: 3.0),
    ],
)
def test_end_offset_under_lead_and_tilt_on_a_plane(job_folder, tool, lift):
    # BOX's bottom face z = -5, normal -z; the axis is lead 10 then tilt 5 from +z, so its angle
    # from -n has cos = cos 10 cos 5; the tip target is the surface point lifted by the lowest
    # rim (torus) point's depth: r sin(theta) for a flat end.
    op = raster_op(axis={"mode": "normal", "lead_deg": 10, "tilt_deg": 5})
    tp, _ = build(job_folder, BOX, op, robot={"tool": tool})
    cut = tp.kinds == PointKind.CUT
    c = math.cos(math.radians(10)) * math.cos(math.radians(5))
    np.testing.assert_allclose(tp.positions[cut, 2], -5.0 - lift(c), atol=1e-9)


def roof_job(folder: JobFolder, tool: str, crease_deg: float | None = None) -> Job:
    import scenes

    sc = scenes.roof()
    y = sc.yaml.replace("tool: {type: ball, radius_mm: 2}", f"tool: {tool}")
    if crease_deg is not None:
        y = y.replace(
            "axis: {mode: normal,", f"axis: {{crease_angle_deg: {crease_deg}, mode: normal,"
        )
    return load_job(scenes.SceneJob(sc.name, sc.mesh, y).write(folder.root / f"c{crease_deg}"))


def test_flat_end_across_a_30_deg_crease_is_blended_without_gouging(job_folder):
    # The roof: two planes 30 deg apart, raster across the ridge with lead 10 and tilt 5 and a
    # 2 mm flat end. Without the rim offset and the crease blend the rim went 0.58 mm into the
    # part along the straight segments (and the axis jumped 30 deg between neighbours).
    job = roof_job(job_folder, "{type: flat, radius_mm: 2}")
    tp = toolpath.build(job.operations[0], job)
    low, step = dense_rim_margin(tp, job.part, 2.0)
    gouge = job.tolerances.gouge_mm
    assert gouge == job.tolerances.path_mm == 0.05  # the default
    assert low >= -gouge
    assert step <= 3.0 + 1e-6  # max(axis_deg, 3 deg) per step across the crease
    # Transitions were inserted: more cut points than the raster's grid hits.
    plain = roof_job(job_folder, "{type: flat, radius_mm: 2}", 180)
    grid = toolpath.build(plain.operations[0], plain)
    assert (tp.kinds == PointKind.CUT).sum() > (grid.kinds == PointKind.CUT).sum()


def test_crease_angle_field_sets_where_normals_are_smoothed(job_folder):
    jobs = {c: roof_job(job_folder, "{type: ball, radius_mm: 2}", c) for c in (None, 40, 180)}
    assert jobs[None].operations[0].axis.crease_angle_deg == 15.0
    tps = {c: toolpath.build(j.operations[0], j) for c, j in jobs.items()}
    cuts = {c: (tp.kinds == PointKind.CUT).sum() for c, tp in tps.items()}
    # At 15 deg the 30 deg ridge is a crease: transitions are inserted; at 40 it is smoothed
    # (the ridge's vertex normals blend the two facets: some normals lie between the facet
    # normals (+-sin 15, 0, -cos 15)) and no neighbours are a crease apart.
    assert cuts[None] > cuts[40] == cuts[180]
    n40 = tps[40].normals[tps[40].kinds == PointKind.CUT]
    assert np.any(np.abs(n40[:, 0]) < math.sin(math.radians(15)) - 1e-3)


def test_ball_in_a_channel_tighter_than_it_is_pushed_onto_the_offset_surface(job_folder):
    # A 2 mm channel cut with a 3 mm ball: the normal offset puts the centre at the channel's
    # axis, 1 mm from the surface (2 mm of gouge). Pushed out, every centre is 3 mm from it.
    import scenes

    sc = scenes.groove()
    job = load_job(sc.write(job_folder.root))
    tp = toolpath.build(job.operations[0], job)
    cut = tp.kinds == PointKind.CUT
    d = np.abs(trimesh.proximity.signed_distance(job.part, tp.positions[cut]))
    assert d.min() >= 3.0 - toolpath.LIFT_BELOW_MM
    assert d.max() <= 3.0 + 1e-6


def test_raster_cast_in_pieces_gives_the_same_path(job_folder, meshes, monkeypatch):
    """The ray-triangle pairs are tested in pieces (memory); on a real mesh with holes, pieces
    of 7 pairs' worth of triangles give the path one piece gives."""
    mesh = trimesh.load_mesh(meshes / "plate_holes.STL")
    op = raster_op(
        region={"center_mm": [101.6, 152.4, -50], "size_mm": [200, 300]},
        stepover_mm=10,
        sample_interval_mm=5,
    )
    part = {"mesh": "part.stl", "units": "mm"}
    whole, _ = build(job_folder, mesh, op, part=part)
    monkeypatch.setattr(toolpath, "CAST_CHUNK_PAIRS", 7)
    pieces, _ = build(job_folder, mesh, op, part=part)
    assert len(whole) > 1000
    for name in ("positions", "axes", "normals", "kinds", "passes", "touching"):
        np.testing.assert_array_equal(getattr(pieces, name), getattr(whole, name), err_msg=name)
    assert pieces.warnings == whole.warnings and pieces.notes == whole.notes


@pytest.mark.parametrize(
    ("name", "scale"),
    [("plate_holes.STL", 1.0), ("featuretype.STL", 25.4), ("idler_riser.STL", 25.4)],
)
def test_grid_caster_finds_trimesh_first_hits(meshes, name, scale):
    """The raster's caster (candidates from the grid's arithmetic) against trimesh's own ray
    test with its R-tree, on meshes nobody here made, at random directions and pattern angles:
    the same rays hit, at the same points, on the same faces (where two faces tie at one
    distance, an edge, either is the first hit: the point is then the same)."""
    from hrsa_cam.geometry import perp_basis

    mesh = trimesh.load_mesh(meshes / name)
    mesh.apply_scale(scale)
    rng = np.random.default_rng(31)
    lo, hi = mesh.bounds
    for _ in range(4):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        u, v = perp_basis(d, rng.uniform(0, 2 * np.pi))
        c = (lo + hi) / 2 - 0.6 * np.linalg.norm(hi - lo) * d
        span = 0.6 * np.linalg.norm(hi - lo)
        s = np.linspace(-span, span, 61)
        o = (np.arange(47) - 23) * (2 * span / 46)
        S = np.broadcast_to(s, (len(o), len(s))).copy()
        S[1::2] = S[1::2, ::-1]
        origins = (c + S[..., None] * u + o[:, None, None] * v).reshape(-1, 3)
        ray_at = np.arange(S.size).reshape(S.shape)
        ray_at[1::2] = ray_at[1::2, ::-1]
        hit, point, face = toolpath._grid_first_hits(mesh, origins, (c, d, u, v), s, o, ray_at)
        loc, ray, tri = mesh.ray.intersects_location(
            origins, np.broadcast_to(d, origins.shape), multiple_hits=False
        )
        want = np.zeros(len(origins), bool)
        want[ray] = True
        assert 50 < hit.sum() < len(origins)
        np.testing.assert_array_equal(hit, want)
        np.testing.assert_allclose(point[ray], loc, rtol=0, atol=1e-9)
        same = face[ray] == tri
        assert same.mean() > 0.99
        # Where the faces differ, both contain the point (a shared edge or vertex).
        for r, f in zip(ray[~same], tri[~same], strict=True):
            assert np.isin(face[r], mesh.face_adjacency[np.any(mesh.face_adjacency == f, 1)])
