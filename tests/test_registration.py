"""Registration: a partial, noisy scan with outliers of meshes nobody here made, moved by a
random pose, is put back where it was; a cylinder reports the directions it cannot fix; the
scan reader, the downsampling and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from hrsa_cam import registration as reg
from hrsa_cam.cli import app, load_commands
from hrsa_cam.exceptions import InputError
from hrsa_cam.job import load_job
from hrsa_cam.mesh import load_mesh

MESHES = Path(__file__).parents[2] / "shared" / "meshes"
if not MESHES.is_dir():
    MESHES = Path("/work/shared/meshes")
NOISE_MM = 0.02


def _random_pose(rng: np.random.Generator, deg: float, mm: float) -> np.ndarray:
    axis = rng.standard_normal(3)
    shift = rng.standard_normal(3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = mm * shift / np.linalg.norm(shift)
    return T


def _scan(mesh: trimesh.Trimesh, pose: np.ndarray, seed: int, n: int = 5000) -> np.ndarray:
    """60 % of the surface (a half-space cut), 0.02 mm noise, 5 % outliers, moved by pose."""
    rng = np.random.default_rng(seed)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    d = rng.standard_normal(3)
    along = (pts - pts.mean(axis=0)) @ (d / np.linalg.norm(d))
    pts = pts[along <= np.quantile(along, 0.6)]
    pts = pts + rng.normal(0, NOISE_MM, pts.shape)
    lo, hi = mesh.bounds
    out = rng.uniform(lo - 10, hi + 10, (len(pts) // 19, 3))  # 5 % of the scan
    pts = np.vstack([pts, out])
    return pts @ pose[:3, :3].T + pose[:3, 3]


def _errors(mesh: trimesh.Trimesh, truth: np.ndarray, found: np.ndarray) -> tuple[float, float]:
    """Largest displacement of a mesh vertex (mm) and rotation angle (deg) between poses."""
    a = mesh.vertices @ truth[:3, :3].T + truth[:3, 3]
    b = mesh.vertices @ found[:3, :3].T + found[:3, 3]
    angle = Rotation.from_matrix(truth[:3, :3].T @ found[:3, :3]).magnitude()
    return float(np.linalg.norm(a - b, axis=1).max()), float(np.degrees(angle))


SHARED = [("plate_holes.STL", 1.0), ("featuretype.STL", 25.4), ("idler_riser.STL", 25.4)]


@pytest.mark.parametrize(("name", "scale"), SHARED)
def test_partial_noisy_scan_far_off_is_registered(name: str, scale: float):
    if not (MESHES / name).is_file():
        pytest.skip("shared meshes absent")
    mesh = load_mesh(MESHES / name, scale=scale)
    rng = np.random.default_rng([n for n, _ in SHARED].index(name))
    truth = _random_pose(rng, 15.0, 20.0)
    scan = _scan(mesh, truth, seed=3)
    res = reg.register(mesh, scan, np.eye(4), global_search=True)
    pos, ang = _errors(mesh, truth, res.pose)
    assert pos < 0.05 and ang < 0.05, (pos, ang)
    assert res.degenerate == ()
    assert 0.9 < res.inlier_fraction <= 1.0
    assert res.rms_mm < 2 * NOISE_MM


@pytest.mark.parametrize(("name", "scale"), SHARED[1:])
def test_local_fit_from_the_nominal_pose(name: str, scale: float):
    if not (MESHES / name).is_file():
        pytest.skip("shared meshes absent")
    mesh = load_mesh(MESHES / name, scale=scale)
    truth = _random_pose(np.random.default_rng(7), 5.0, 5.0)
    res = reg.register(mesh, _scan(mesh, truth, seed=4), np.eye(4))
    pos, ang = _errors(mesh, truth, res.pose)
    assert pos < 0.05 and ang < 0.05, (pos, ang)


def _cylinder() -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=20.0, height=100.0, sections=128)
    return trimesh.Trimesh(m.vertices, m.faces)


def test_cylinder_reports_its_roll_and_a_tube_its_axis_too():
    mesh = _cylinder()
    pose = _random_pose(np.random.default_rng(5), 10.0, 10.0)
    axis = pose[:3, 2]
    rng = np.random.default_rng(6)
    pts, _ = trimesh.sample.sample_surface(mesh, 4000, seed=6)
    pts = pts + rng.normal(0, NOISE_MM, pts.shape)
    scan = pts @ pose[:3, :3].T + pose[:3, 3]
    res = reg.register(mesh, scan, pose)
    assert [d.kind for d in res.degenerate] == ["rotation"]
    d = res.degenerate[0]
    assert abs(abs(np.dot(d.direction, axis)) - 1) < 1e-3
    # the axis passes through the cylinder's centre line
    off = np.asarray(d.point_mm) - pose[:3, 3]
    assert np.linalg.norm(off - (off @ axis) * axis) < 0.1
    # an open tube (side only) slides along its axis as well
    side = np.abs(pts[:, 2]) < 49.0
    res = reg.register(mesh, scan[side], pose)
    kinds = sorted(d.kind for d in res.degenerate)
    assert kinds == ["rotation", "translation"]
    t = next(d for d in res.degenerate if d.kind == "translation")
    assert abs(abs(np.dot(t.direction, axis)) - 1) < 1e-3


def test_voxel_downsample_keeps_one_measured_point_per_voxel():
    rng = np.random.default_rng(8)
    pts = rng.uniform(0, 10, (5000, 3))
    out = reg.voxel_downsample(pts, 2.0)
    cells = np.floor((out - pts.min(axis=0)) / 2.0).astype(int)
    assert len(np.unique(cells, axis=0)) == len(out) == 125
    # every kept point is one of the input points
    assert np.all(np.isin(out.view([("", float)] * 3), pts.view([("", float)] * 3)))
    np.testing.assert_array_equal(out, reg.voxel_downsample(pts, 2.0))


def test_load_scan_text_and_ply(tmp_path: Path):
    pts = np.random.default_rng(9).uniform(-5, 5, (20, 3))
    body = "\n".join(" ".join(f"{x:.6f}" for x in p) for p in pts)
    (tmp_path / "a.xyz").write_text(f"# scanner export\nx y z\n{body}\n")
    np.testing.assert_allclose(reg.load_scan(tmp_path / "a.xyz"), pts, atol=1e-6)
    (tmp_path / "a.csv").write_text(body.replace(" ", ",") + "\n")
    np.testing.assert_allclose(reg.load_scan(tmp_path / "a.csv"), pts, atol=1e-6)
    trimesh.PointCloud(pts).export(tmp_path / "a.ply")
    np.testing.assert_allclose(reg.load_scan(tmp_path / "a.ply"), pts, atol=1e-6)
    lines = body.splitlines()
    lines[4] = "1.0 two 3.0"
    (tmp_path / "b.xyz").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"b.xyz:5: expected 'x y z'"):
        reg.load_scan(tmp_path / "b.xyz")
    with pytest.raises(InputError, match="no such scan"):
        reg.load_scan(tmp_path / "missing.xyz")
    (tmp_path / "c.obj").write_text("v 0 0 0\n")
    with pytest.raises(InputError, match="expected one of"):
        reg.load_scan(tmp_path / "c.obj")


def test_moved_keep_outs_follow_the_part_exactly():
    delta = _random_pose(np.random.default_rng(10), 12.0, 8.0)
    kos = [
        {"type": "box", "center_mm": [1, 2, 3], "size_mm": [4, 5, 6], "with_part": True},
        {
            "type": "cylinder",
            "p0_mm": [0, 0, 0],
            "p1_mm": [0, 0, 10],
            "radius_mm": 2,
            "with_part": True,
        },
        {"type": "bore", "p0_mm": [5, 0, 0], "p1_mm": [5, 0, 10], "radius_mm": 2},
    ]
    box, cyl, bore = reg.moved_keep_outs(kos, delta)
    np.testing.assert_allclose(box["center_mm"], delta[:3, :3] @ [1, 2, 3] + delta[:3, 3])
    R = Rotation.from_euler("xyz", box["rpy_deg"], degrees=True).as_matrix()
    np.testing.assert_allclose(R, delta[:3, :3], atol=1e-12)
    np.testing.assert_allclose(cyl["p1_mm"], delta[:3, :3] @ [0, 0, 10] + delta[:3, 3])
    assert bore == kos[2]  # not marked: stays


_JOB = """version: 1
name: reg
part:
  mesh: part.stl
  units: mm
  pose: {{position_mm: [0, 0, 0], rpy_deg: [0, 0, 0]}}
confinement:
  keep_out:
    - {{type: box, center_mm: [0, 0, 40], size_mm: [10, 10, 10], with_part: true}}
    - {{type: box, center_mm: [0, 0, 90], size_mm: [10, 10, 10]}}
operations:
  - name: spot
    type: points
    spots_mm: [[0, 0, {top}]]
"""


def _cli_job(tmp_path: Path, mesh: trimesh.Trimesh, top: float) -> Path:
    mesh.export(tmp_path / "part.stl")
    (tmp_path / "job.yaml").write_text(_JOB.format(top=top))
    return tmp_path / "job.yaml"


def test_cli_register_writes_a_job_on_the_real_part(tmp_path: Path):
    load_commands()
    mesh = trimesh.creation.box(extents=[60, 40, 20])
    job = _cli_job(tmp_path, mesh, 10)
    truth = _random_pose(np.random.default_rng(11), 4.0, 3.0)
    scan = _scan(mesh, truth, seed=12, n=4000)
    np.savetxt(tmp_path / "scan.xyz", scan, fmt="%.6f")
    out = tmp_path / "out" / "registered.yaml"
    args = ["register", str(tmp_path / "scan.xyz"), "--job", str(job), "--json"]
    r = CliRunner().invoke(
        app,
        [
            *args,
            "-o",
            str(out),
            "--residuals",
            str(tmp_path / "r.csv"),
            "--plot",
            str(tmp_path / "s.png"),
        ],
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert set(doc) == {"pose", "rms_mm", "inlier_fraction", "iterations", "degenerate"}
    pos, ang = _errors(mesh, truth, np.array(doc["pose"]))
    assert pos < 0.05 and ang < 0.05
    first = out.read_bytes()
    assert CliRunner().invoke(app, [*args, "-o", str(out)]).exit_code == 0
    assert out.read_bytes() == first  # same input, same bytes
    loaded = load_job(out)  # a valid job, its mesh path made relative to out/
    moved = mesh.vertices @ truth[:3, :3].T + truth[:3, 3]
    gap = np.linalg.norm(moved[:, None] - loaded.part.vertices[None], axis=2).min(axis=1)
    assert gap.max() < 0.05
    boxes = yaml.safe_load(out.read_text())["confinement"]["keep_out"]
    np.testing.assert_allclose(
        boxes[0]["center_mm"], truth[:3, :3] @ [0, 0, 40] + truth[:3, 3], atol=0.05
    )
    assert boxes[1]["center_mm"] == [0, 0, 90]
    rows = (tmp_path / "r.csv").read_text().splitlines()
    assert rows[0] == "x_mm,y_mm,z_mm,distance_mm" and len(rows) == len(scan) + 1
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_register_refuses_a_degenerate_fit(tmp_path: Path):
    load_commands()
    mesh = _cylinder()
    job = _cli_job(tmp_path, mesh, 50)
    pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=13)
    np.savetxt(tmp_path / "scan.xyz", pts, fmt="%.6f")
    out = tmp_path / "registered.yaml"
    args = ["register", str(tmp_path / "scan.xyz"), "--job", str(job), "-o", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1 and "degenerate: rotation about" in r.stderr
    assert not out.exists()
    r = CliRunner().invoke(app, [*args, "--allow-degenerate"])
    assert r.exit_code == 0 and out.exists()
    r = CliRunner().invoke(app, ["register", str(tmp_path / "nope.xyz"), "--job", str(job)])
    assert r.exit_code == 2 and "no such scan file" in r.stderr


def test_dense_scan_downsampling_drops_stray_points_in_the_volume():
    # 200,000 points on a plane and 10,000 strays in a box around it: a plain voxel filter
    # keeps one stray per voxel (most voxels), the sparse-voxel rule keeps the plane only.
    rng = np.random.default_rng(14)
    plane = np.column_stack([rng.uniform(0, 100, (200_000, 2)), np.zeros(200_000)])
    stray = rng.uniform([0, 0, -50], [100, 100, 50], (10_000, 3))
    pts = np.vstack([plane, stray])
    plain = reg.voxel_downsample(pts, 5.0)
    kept = reg.voxel_downsample(pts, 5.0, min_share=reg.SPARSE_SHARE)
    assert np.mean(plain[:, 2] != 0) > 0.5
    assert np.all(kept[:, 2] == 0) and len(kept) == 400
