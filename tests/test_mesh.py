"""Mesh loading errors, scale and pose, and surface normals against closed forms."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam.exceptions import InputError, MeshError
from hrsa_cam.mesh import load_mesh, surface_normals, watertight_warning


def test_missing_file(tmp_path: Path):
    with pytest.raises(MeshError, match="no such mesh file") as e:
        load_mesh(tmp_path / "nope.stl")
    assert "nope.stl" in str(e.value)


def test_empty_file(tmp_path: Path):
    p = tmp_path / "empty.stl"
    p.write_bytes(b"")
    with pytest.raises(MeshError, match="empty"):
        load_mesh(p)


@pytest.mark.parametrize("content", [b"hello, I am not a mesh\n", b"solid x\nendsolid x\n"])
def test_not_a_mesh(tmp_path: Path, content: bytes):
    p = tmp_path / "junk.stl"
    p.write_bytes(content)
    with pytest.raises(MeshError, match="not a mesh") as e:
        load_mesh(p)
    assert "junk.stl" in str(e.value)


def test_unknown_suffix(tmp_path: Path):
    p = tmp_path / "part.step"
    p.write_text("ISO-10303-21;")
    with pytest.raises(MeshError, match=r"\.step"):
        load_mesh(p)


def test_degenerate_mesh(tmp_path: Path):
    # Every triangle has its three vertices on one line: no area.
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float)
    m = trimesh.Trimesh(v, [[0, 1, 2], [1, 2, 3]], process=False)
    p = tmp_path / "flat.ply"
    p.write_bytes(m.export(file_type="ply"))
    with pytest.raises(MeshError, match=r"degenerate|no triangles"):
        load_mesh(p)


def test_mesh_errors_are_input_errors(tmp_path: Path):
    with pytest.raises(InputError):
        load_mesh(tmp_path / "x.obj")


def test_scale_then_pose(tmp_path: Path):
    p = tmp_path / "box.obj"
    p.write_text(trimesh.creation.box(extents=(1, 2, 3)).export(file_type="obj"))
    pose = np.eye(4)
    pose[:3, 3] = [10, 0, 0]
    m = load_mesh(p, scale=10.0, pose=pose)
    np.testing.assert_allclose(m.bounds, [[5, -10, -15], [15, 10, 15]], atol=1e-9)


@pytest.mark.parametrize("name", ["plate_holes.STL", "featuretype.STL", "idler_riser.STL"])
def test_real_meshes_load_watertight(meshes: Path, name: str):
    m = load_mesh(meshes / name)
    assert len(m.faces) > 1000 and m.is_watertight
    assert watertight_warning(m, name) is None


def test_watertight_warning_for_an_open_mesh():
    m = trimesh.creation.box()
    m.update_faces(np.arange(len(m.faces)) != 0)
    w = watertight_warning(m, "fixture.stl")
    assert w is not None and "fixture.stl" in w and "\n" not in w


_SPHERE = trimesh.creation.icosphere(subdivisions=3, radius=50.0)


@settings(max_examples=20, deadline=None)
@given(st.integers(min_value=0, max_value=10_000))
def test_smoothed_normals_follow_a_sphere(seed: int):
    pts, faces = trimesh.sample.sample_surface(_SPHERE, 200, seed=seed)
    smooth = surface_normals(_SPHERE, pts, faces)
    flat = surface_normals(_SPHERE, pts, faces, smooth=False)
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    err_smooth = np.degrees(np.arccos(np.clip(np.sum(smooth * radial, axis=1), -1, 1)))
    err_flat = np.degrees(np.arccos(np.clip(np.sum(flat * radial, axis=1), -1, 1)))
    np.testing.assert_allclose(np.linalg.norm(smooth, axis=1), 1.0, atol=1e-12)
    # Interpolated vertex normals are much closer to the true normal than the facets.
    assert err_smooth.max() < 1.0
    assert err_smooth.mean() < 0.5 * err_flat.mean()


def test_normals_keep_a_box_crease():
    box = trimesh.creation.box(extents=(10, 10, 10))
    pts, faces = trimesh.sample.sample_surface(box, 300, seed=1)
    n = surface_normals(box, pts, faces)
    # On a box every normal is a face normal: an axis, exactly.
    np.testing.assert_allclose(np.abs(n).max(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(n, box.face_normals[faces], atol=1e-12)
