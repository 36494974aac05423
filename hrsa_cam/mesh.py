"""Part meshes: loading with clear errors, and surface normals at points on the surface.

Meshes come in through trimesh (STL, OBJ, PLY). trimesh returns an empty mesh, without a word,
for an empty file or a file that holds no triangles; :func:`load_mesh` turns those, and meshes
with no area or no extent, into a :class:`~hrsa_cam.exceptions.MeshError` naming the file.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import trimesh

from .exceptions import InputError, MeshError
from .io import MAX_MESH_BYTES, read_limited, short_path

__all__ = [
    "MESH_SUFFIXES",
    "bounding_ball",
    "load_mesh",
    "surface_normals",
    "transform_mesh",
    "watertight_warning",
]

#: File types accepted for part and keep-out meshes.
MESH_SUFFIXES: tuple[str, ...] = (".stl", ".obj", ".ply")

#: Faces more than this angle apart meet at a crease (a machined edge) and are not smoothed
#: together: smoothing across a 45 deg chamfer would tilt the tool on the flat face beside it.
#: Adjacent facets of a smooth surface tessellated for machining differ by a few degrees. rad.
CREASE_ANGLE_DEG: float = 15.0
CREASE_ANGLE_RAD: float = np.deg2rad(CREASE_ANGLE_DEG)

#: Faces with less area than this fraction of the mean face area count as slivers, mm^2 / mm^2.
_SLIVER_FRACTION = 1e-12


def load_mesh(
    path: str | os.PathLike, *, scale: float = 1.0, pose: np.ndarray | None = None
) -> trimesh.Trimesh:
    """Load a triangle mesh, scale it, then move it by ``pose``.

    Args:
        path: an STL, OBJ or PLY file.
        scale: factor applied to the stored coordinates (25.4 for a mesh in inches), > 0.
        pose: optional ``(4, 4)`` rigid transform applied after scaling, mm.

    Returns:
        A ``trimesh.Trimesh`` in mm, with merged vertices and without degenerate faces.

    Raises:
        MeshError: the file is missing, empty, of an unknown type, holds no triangles, or the
            triangles have no area or no extent.
    """
    path = Path(path)
    where = short_path(str(path))
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(
            f"expected a mesh file ({', '.join(MESH_SUFFIXES)}), "
            f"got {short_path(suffix) or 'no suffix'}",
            where=where,
        )
    if not np.isfinite(scale) or scale <= 0:
        raise MeshError(f"scale must be > 0, got {scale}", where=where)
    try:
        data = read_limited(path, MAX_MESH_BYTES, "mesh file")
    except InputError as exc:
        raise MeshError(str(exc).split(": ", 1)[-1], where=where) from None
    if not data:
        raise MeshError("the file is empty", where=where)
    raw = _read(data, suffix[1:], where)
    # Check the stored vertices before trimesh's processing, which drops faces with NaN or
    # infinite corners without a word.
    if not np.all(np.isfinite(raw.vertices)):
        n = int(np.count_nonzero(~np.all(np.isfinite(raw.vertices), axis=1)))
        raise MeshError(f"{n} of {len(raw.vertices)} vertices hold NaN or infinity", where=where)
    mesh = trimesh.Trimesh(vertices=raw.vertices, faces=raw.faces, process=True)
    if len(mesh.faces) == 0:
        raise MeshError("holds no triangles: not a mesh file?", where=where)
    return _checked(transform_mesh(mesh, scale=scale, pose=pose), where)


def _read(data: bytes, file_type: str, where: str) -> trimesh.Trimesh:
    """The triangles of a mesh file's bytes, unprocessed (every stored vertex and face)."""
    try:
        with np.errstate(all="ignore"):
            mesh = trimesh.load_mesh(io.BytesIO(data), file_type=file_type, process=False)
    except Exception as exc:  # trimesh raises many kinds on garbage; all mean "not a mesh"
        reason = f"cannot be read as a mesh ({type(exc).__name__})"
        raise MeshError(reason, where=where) from exc
    if isinstance(mesh, trimesh.Scene):
        geoms = [g for g in mesh.geometry.values() if isinstance(g, trimesh.Trimesh)]
        mesh = trimesh.util.concatenate(geoms) if geoms else trimesh.Trimesh()
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshError("holds no triangles: not a mesh file?", where=where)
    return mesh


def bounding_ball(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """A ball that holds every vertex: the centre of the bounding box ``(3,)`` mm and the
    largest vertex distance from it, mm. Not the smallest ball (trimesh's ``bounding_sphere``,
    whose convex hull fails on a flat part), but never smaller than the part."""
    lo, hi = mesh.bounds
    center = 0.5 * (lo + hi)
    return center, float(np.linalg.norm(mesh.vertices - center, axis=1).max())


def transform_mesh(
    mesh: trimesh.Trimesh, *, scale: float = 1.0, pose: np.ndarray | None = None
) -> trimesh.Trimesh:
    """A scaled (about the origin), then posed copy of ``mesh``."""
    out = mesh.copy()
    if scale != 1.0:
        out.apply_scale(float(scale))
    if pose is not None:
        out.apply_transform(np.asarray(pose, dtype=float))
    return out


def _checked(mesh: trimesh.Trimesh, where: str) -> trimesh.Trimesh:
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError("vertices hold NaN or infinity", where=where)
    areas = mesh.area_faces
    keep = areas > _SLIVER_FRACTION * max(float(areas.mean()), np.finfo(float).tiny)
    if not np.any(keep) or mesh.area <= 0:
        raise MeshError("degenerate mesh: the triangles have no area", where=where)
    if not np.all(keep):
        mesh.update_faces(keep)
        mesh.remove_unreferenced_vertices()
    extents = mesh.extents
    if np.count_nonzero(extents > 1e-9 * max(float(extents.max()), 1e-300)) < 2:
        raise MeshError(f"degenerate mesh: extents {extents.tolist()} mm", where=where)
    return mesh


def watertight_warning(mesh: trimesh.Trimesh, where: str) -> str | None:
    """A one-line warning if ``mesh`` is not watertight (its inside is then ill-defined), else
    None. It matters where the mesh is used as keep-out geometry."""
    if mesh.is_watertight:
        return None
    return (
        f"warning: {where}: mesh is not watertight; its inside is ill-defined, so clearance "
        "to it is only as good as its surface"
    )


def surface_normals(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    faces: np.ndarray,
    *,
    smooth: bool = True,
    crease_angle_rad: float = CREASE_ANGLE_RAD,
) -> np.ndarray:
    """Outward unit normals at points on given faces: ``(N, 3), (N,) -> (N, 3)``.

    With ``smooth``, each corner of the face gets a normal averaged (area-weighted) over the
    faces around that vertex that lie within ``crease_angle_rad`` (default
    ``CREASE_ANGLE_RAD``, 15 deg; the job's ``axis.crease_angle_deg``) of this face, and the three
    are interpolated with the point's barycentric coordinates. So the tool axis on a faceted
    curved surface turns gradually instead of jumping at every edge, while a flat face beside
    a machined edge (a chamfer, a hole) keeps its exact normal: the faces across the edge are
    not averaged in.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1)
    face_n = mesh.face_normals[faces]
    if not smooth or len(faces) == 0:
        return face_n.copy()
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[faces], points)
    # The corner normals depend on the face alone: computed once per face met (a raster of
    # 10^6 points meets a few thousand faces; per point the (N, 3, D, 3) arrays took GBs).
    uniq, of = np.unique(faces, return_inverse=True)
    uface_n = mesh.face_normals[uniq]
    around = mesh.vertex_faces[mesh.faces[uniq]]  # (U, 3, D) faces at each corner, -1 pad
    valid = around >= 0
    safe = np.where(valid, around, 0)
    nbr_n = mesh.face_normals[safe]  # (U, 3, D, 3)
    same_side = np.einsum("nvdi,ni->nvd", nbr_n, uface_n) >= np.cos(crease_angle_rad)
    w = np.where(valid & same_side, mesh.area_faces[safe], 0.0)
    corner = np.einsum("nvd,nvdi->nvi", w, nbr_n)[of.reshape(-1)]
    n = np.einsum("nv,nvi->ni", bary, corner)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=face_n.copy(), where=norm > 1e-12)
