"""Scan-to-part registration (``hrsa register``): where the part really sits in the job frame.

A scan of the part (a point cloud in the job frame) is fitted to the part mesh by trimmed
point-to-plane ICP, started at the job's ``part.pose`` or, with ``global_search``, at the best
of the principal-axis alignments. The pose ``P`` maps part coordinates (the mesh as stored,
scaled to mm) into the job frame: a scan point ``s`` lies on the surface at ``P^-1 s``.

Why not a library ICP: trimesh's ``registration.icp`` is point-to-point and untrimmed (it
drifts on partial scans with outliers), and Open3D's 105 MB wheel (plus its web-viewer
dependencies) for one solver step is out of proportion. The step here is a few vectorised lines
on libigl's exact closest points (an AABB tree over the triangles, as the clearance uses).

Each iteration: scan points into part coordinates, closest points and face normals on the
mesh, keep the ``trim`` fraction with the smallest distances, weight them by a Cauchy loss
whose scale anneals from the spread of the distances down to three times the noise (a hard
gate while far off would keep only the points that already fit, and lose the features that
pull the part into place), solve the weighted, linearised point-to-plane problem for a small
twist about the weighted centroid, compose. Degeneracy: the 6 x 6 normal matrix of the
solution (rotations scaled by the points' radius of gyration) has an eigenvalue below
:data:`DEGENERATE_RATIO` of the largest in every direction the surface does not fix (a
cylinder's axis and the roll about it, a plane's in-plane motion).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import igl
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from .exceptions import InputError
from .geometry import invert_pose

__all__ = [
    "Degeneracy",
    "RegistrationResult",
    "Surface",
    "load_scan",
    "register",
    "voxel_downsample",
]

#: Scans with more points than this are voxel-downsampled before the fit.
MAX_FIT_POINTS = 20000
#: When downsampling, voxels with fewer points than this share of the typical voxel are stray
#: points in the volume, not surface (see :func:`voxel_downsample`).
SPARSE_SHARE = 0.25
#: Points further than this many robust standard deviations from the mesh are not inliers.
REJECT_SIGMAS = 3.0
#: An eigenvalue of the scaled normal matrix below this fraction of the largest: degenerate.
DEGENERATE_RATIO = 1e-3
#: Convergence: the last update turned less than this (rad) and moved less than this (mm).
CONVERGED_RAD = 1e-6
CONVERGED_MM = 1e-5
#: Per iteration, the robust scale shrinks at least by this factor.
SCALE_DECAY = 0.8
SCAN_SUFFIXES = (".ply", ".xyz", ".txt", ".csv", ".pts")


# --------------------------------------------------------------------------- input


def load_scan(path: str | os.PathLike) -> np.ndarray:
    """Read a point cloud: PLY (trimesh: a cloud or a mesh's vertices) or text with ``x y z``
    (spaces or commas) per line; ``#`` comments, blank lines and one header line are skipped,
    extra columns ignored.

    Returns:
        ``(N, 3)`` points, mm, in the job frame.

    Raises:
        InputError: ``FILE:LINE: what`` for a bad line; missing, empty or unknown files.
    """
    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise InputError("no such scan file", where=where)
    suffix = p.suffix.lower()
    if suffix not in SCAN_SUFFIXES:
        raise InputError(f"expected one of {', '.join(SCAN_SUFFIXES)}, got {suffix!r}", where=where)
    if suffix == ".ply":
        try:
            geom = trimesh.load(str(p), process=False)
        except Exception as exc:  # trimesh raises many kinds on garbage
            raise InputError(f"cannot be read as PLY ({type(exc).__name__})", where=where) from exc
        pts = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))), dtype=float)
    else:
        pts = _read_text_points(p)
    if len(pts) < 6:
        raise InputError(f"expected at least 6 points, got {len(pts)}", where=where)
    if not np.all(np.isfinite(pts)):
        raise InputError("points must be finite", where=where)
    return pts


def _read_text_points(p: Path) -> np.ndarray:
    where = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the scan ({exc})", where=where) from None
    lines = text.splitlines()
    body = [(n, ln) for n, ln in enumerate(lines, 1) if ln.strip() and ln.lstrip()[0] != "#"]
    if body and not _numeric(body[0][1].replace(",", " ").split()[:1]):
        body = body[1:]  # a header line
    rows = [ln.replace(",", " ").split() for _, ln in body]
    try:
        # the fast path: every line has the same numeric columns
        arr = np.array([r[:3] for r in rows], dtype=float)
        if arr.ndim == 2 and arr.shape[1] == 3:
            return arr
    except ValueError:
        pass
    for (n, _), r in zip(body, rows, strict=True):
        if len(r) < 3 or not _numeric(r[:3]):
            raise InputError(
                f"expected 'x y z' numbers, got {' '.join(r)[:40]!r}", where=f"{where}:{n}"
            )
    raise InputError("unreadable point list", where=where)  # pragma: no cover


def _numeric(cells: list[str]) -> bool:
    try:
        [float(c) for c in cells]
    except ValueError:
        return False
    return bool(cells)


def voxel_downsample(points: np.ndarray, voxel_mm: float, min_share: float = 0.0) -> np.ndarray:
    """One point per occupied cube of side ``voxel_mm``: the one nearest the cube's mean, so
    that it stays on the measured surface (a mean cuts corners). ``(N, 3) -> (M, 3)``, in the
    order of the cells' keys (deterministic).

    ``min_share``: drop cubes holding fewer points than this share of the typical cube (the
    cube of the median point). Stray points scattered through the volume survive a plain
    voxel filter one per cube while the surface is thinned, so their share grows with the
    scan's density; a sparse cube is one of them."""
    if voxel_mm <= 0:
        return points
    idx = np.floor((points - points.min(axis=0)) / voxel_mm).astype(np.int64)
    dims = idx.max(axis=0) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    mean = np.empty((len(counts), 3))
    for j in range(3):
        mean[:, j] = np.bincount(inv, weights=points[:, j]) / counts
    d2 = np.sum((points - mean[inv]) ** 2, axis=1)
    order = np.lexsort((d2, inv))  # by cell, nearest first
    first = np.ones(len(order), dtype=bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    rep = order[first]  # one per cell, cells in key order
    if min_share > 0:
        typical = float(np.median(counts[inv]))
        rep = rep[counts >= min_share * typical]
    return points[rep]


# --------------------------------------------------------------------------- the surface


@dataclass(frozen=True, eq=False)
class Surface:
    """The part mesh in part coordinates with its libigl AABB tree and face normals."""

    V: np.ndarray
    F: np.ndarray
    normals: np.ndarray
    area: float
    _tree: Any = field(repr=False)

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh) -> Surface:
        V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        tree = igl.AABB()
        tree.init(V, F)
        return cls(V, F, np.asarray(mesh.face_normals, float), float(mesh.area), tree)

    def closest(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points ``(M, 3)`` -> distance ``(M,)``, closest point ``(M, 3)``, normal ``(M, 3)``."""
        d2, face, near = self._tree.squared_distance(self.V, self.F, np.ascontiguousarray(x))
        return np.sqrt(d2), near, self.normals[face]


# --------------------------------------------------------------------------- ICP


def _apply(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    return x @ T[:3, :3].T + T[:3, 3]


def _trimmed(d: np.ndarray, trim: float) -> np.ndarray:
    """Bool mask: the ``trim`` fraction of the points closest to the surface."""
    k = max(math.ceil(trim * len(d)), 6)
    return d <= np.partition(d, k - 1)[k - 1]


def _inliers(d: np.ndarray, trim: float) -> np.ndarray:
    """Bool mask: trimmed, and none beyond REJECT_SIGMAS robust deviations (for the result,
    not the iterations: a tight gate while far off keeps only the points that already fit)."""
    keep = _trimmed(d, trim)
    sigma = 1.4826 * float(np.median(d[keep]))
    return d <= max(REJECT_SIGMAS * sigma, 1e-9)


def _rows(x: np.ndarray, n: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Point-to-plane rows ``(M, 6)``: ``[(x - c0) x n, n]``."""
    return np.concatenate([np.cross(x - c0, n), n], axis=1)


def _step(x: np.ndarray, near: np.ndarray, n: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The rigid update ``(4, 4)`` in part coordinates that the weighted, linearised
    point-to-plane problem asks for: ``x -> c0 + Exp(omega) (x - c0) + t``.

    Rotations are scaled by the points' radius of gyration, and directions that
    :func:`degeneracies` would call degenerate are left out of the update (a truncated
    least-squares solve): the pose stays where it started along them instead of drifting."""
    c0 = (w @ x) / w.sum()
    rho = max(float(np.sqrt(w @ np.sum((x - c0) ** 2, axis=1) / w.sum())), 1e-9)
    sw = np.sqrt(w)[:, None]
    A = _rows(x, n, c0) * sw
    A[:, :3] /= rho
    b = -np.sum((x - near) * n, axis=1) * sw[:, 0]
    sol, *_ = np.linalg.lstsq(A, b, rcond=math.sqrt(DEGENERATE_RATIO))
    U = np.eye(4)
    U[:3, :3] = Rotation.from_rotvec(sol[:3] / rho).as_matrix()
    U[:3, 3] = c0 + sol[3:] - U[:3, :3] @ c0
    return U


def _weights(d: np.ndarray, keep: np.ndarray, scale: float) -> np.ndarray:
    """Cauchy weights ``1 / (1 + (d / scale)^2)`` of the trimmed points, 0 elsewhere."""
    return np.where(keep, 1.0 / (1.0 + (d / scale) ** 2), 0.0)


@dataclass(frozen=True)
class _Icp:
    pose: np.ndarray
    iterations: int
    rms_mm: float
    inliers: np.ndarray
    distance: np.ndarray


def _icp(
    surface: Surface,
    scan: np.ndarray,
    pose: np.ndarray,
    trim: float,
    max_iterations: int,
    loose: float = 1.0,
) -> _Icp:
    """Trimmed, robust point-to-plane ICP from ``pose`` (part -> job). ``loose`` multiplies
    the convergence thresholds."""
    inv = invert_pose(pose)
    it, scale = 0, math.inf
    while it < max_iterations:
        it += 1
        x = _apply(inv, scan)
        d, near, n = surface.closest(x)
        keep = _trimmed(d, trim)
        # The robust scale anneals from the spread of the trimmed distances down to the noise:
        # features that are still far keep pulling until the bulk fits.
        noise = 1.4826 * float(np.median(d[keep]))
        scale = max(
            min(scale * SCALE_DECAY, 2.0 * float(np.quantile(d[keep], 0.9))), 3 * noise, 1e-9
        )
        U = _step(x, near, n, _weights(d, keep, scale))
        inv = U @ inv
        turn = np.linalg.norm(Rotation.from_matrix(U[:3, :3]).as_rotvec())
        shift = np.linalg.norm(U[:3, 3] + U[:3, :3] @ x[keep].mean(0) - x[keep].mean(0))
        if turn < loose * CONVERGED_RAD and shift < loose * CONVERGED_MM:
            break
    x = _apply(inv, scan)
    d, _, _ = surface.closest(x)
    keep = _inliers(d, trim)
    rms = float(np.sqrt(np.mean(d[keep] ** 2)))
    return _Icp(invert_pose(inv), it, rms, keep, d)


# --------------------------------------------------------------------------- degeneracy


@dataclass(frozen=True)
class Degeneracy:
    """A direction in which the fit is not determined, in the job frame.

    Attributes:
        kind: ``"translation"`` (along ``direction``) or ``"rotation"`` (about ``direction``
            through ``point_mm``).
        direction: ``(3,)`` unit vector. point_mm: ``(3,)`` a point on the axis (rotation), or
            None. ratio: its eigenvalue over the largest of the scaled normal matrix.
    """

    kind: str
    direction: tuple[float, float, float]
    point_mm: tuple[float, float, float] | None
    ratio: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "direction": list(self.direction),
            "point_mm": None if self.point_mm is None else list(self.point_mm),
            "ratio": self.ratio,
        }


def degeneracies(
    surface: Surface, scan: np.ndarray, pose: np.ndarray, inliers: np.ndarray
) -> tuple[Degeneracy, ...]:
    """The undetermined directions of the fit at ``pose``, from the eigen-analysis of the
    point-to-plane normal matrix (rotations scaled by the inliers' radius of gyration)."""
    x = _apply(invert_pose(pose), scan[inliers])
    _, _, n = surface.closest(x)
    c0 = x.mean(axis=0)
    rho = max(float(np.sqrt(np.mean(np.sum((x - c0) ** 2, axis=1)))), 1e-9)
    A = _rows(x, n, c0)
    A[:, :3] /= rho
    lam, V = np.linalg.eigh(A.T @ A)
    weak = lam < DEGENERATE_RATIO * lam[-1]
    if not np.any(weak):
        return ()
    B = V[:, weak]  # (6, k), columns: (rotation / rho ..., translation ...)
    ratios = lam[weak] / lam[-1]
    # Rotate the basis so that its columns are rotation-like first, translation-like last.
    Wt = np.linalg.svd(B[:3], full_matrices=True)[2]
    B = B @ Wt.T
    rot_content = np.linalg.norm(B[:3], axis=0)
    R, t = pose[:3, :3], pose[:3, 3]
    out = []
    for j in range(B.shape[1]):
        w, v = B[:3, j] / rho, B[3:, j]  # twist about c0 in part coordinates
        ratio = float(np.max(ratios))
        if rot_content[j] > 0.5:
            axis = w / np.linalg.norm(w)
            point = c0 + np.cross(w, v) / float(w @ w)
            d = R @ axis
            out.append(Degeneracy("rotation", _t3(d), _t3(R @ point + t), ratio))
        else:
            d = R @ (v / np.linalg.norm(v))
            out.append(Degeneracy("translation", _t3(d), None, ratio))
    return tuple(out)


def _t3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


# --------------------------------------------------------------------------- global search


def _principal(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted centroid ``(3,)`` and principal axes (columns, largest variance first)."""
    w = weights / weights.sum()
    c = w @ points
    C = (points - c).T @ ((points - c) * w[:, None])
    _, vec = np.linalg.eigh(C)
    return c, vec[:, ::-1]


def _coarse_candidates(surface: Surface, scan: np.ndarray, nominal: np.ndarray) -> list[np.ndarray]:
    """Deterministic starts (part -> job): the nominal pose turned by 0 and +-20 deg about each
    of its axes, and the alignments of the scan's principal axes with the mesh's in the four
    proper sign flips."""
    out = [nominal]
    for axis in np.eye(3):
        for sign in (-1.0, 1.0):
            T = np.array(nominal)
            c = _apply(nominal, surface.V.mean(axis=0))
            R = Rotation.from_rotvec(sign * math.radians(20.0) * axis).as_matrix()
            T[:3, :3] = R @ nominal[:3, :3]
            T[:3, 3] = c + R @ (nominal[:3, 3] - c)
            out.append(T)
    tri = surface.V[surface.F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    cm, Am = _principal(tri.mean(axis=1), area)
    cs, As = _principal(scan, np.ones(len(scan)))
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        S = np.diag([sx, sy, sx * sy * np.linalg.det(As) * np.linalg.det(Am)])
        T = np.eye(4)
        T[:3, :3] = As @ S @ Am.T
        T[:3, 3] = cs - T[:3, :3] @ cm
        out.append(T)
    return out


def _score(fit: _Icp, gate: float) -> tuple[float, float]:
    """Ranking of a coarse fit: more points within ``gate`` mm first, then lower RMS."""
    return (-float(np.mean(fit.distance <= gate)), fit.rms_mm)


def _global_start(
    surface: Surface, pts: np.ndarray, nominal: np.ndarray, trim: float
) -> np.ndarray:
    coarse = pts[:: max(1, len(pts) // 1000)]
    diag = float(np.linalg.norm(np.ptp(surface.V, axis=0)))
    starts = _coarse_candidates(surface, pts, nominal)
    fits = [_icp(surface, coarse, T, trim, 25, loose=100.0) for T in starts]
    return min(fits, key=lambda f: _score(f, 0.003 * diag)).pose


# --------------------------------------------------------------------------- the result


@dataclass(frozen=True, eq=False)
class RegistrationResult:
    """A registration.

    Attributes:
        pose: ``(4, 4)`` the part in the job frame (part coords -> job frame), mm.
        rms_mm: RMS distance of the inliers to the surface, mm.
        inlier_fraction: share of the scan's points within :data:`REJECT_SIGMAS` robust
            deviations of the registered surface (of every k-th point, at most ``max_points``).
        iterations: ICP iterations of the final fit.
        degenerate: the undetermined directions (empty when the fit is determined).
        fitted_points: how many points were fitted (after downsampling).
        voxel_mm: the downsampling voxel (0: none).
    """

    pose: np.ndarray
    rms_mm: float
    inlier_fraction: float
    iterations: int
    degenerate: tuple[Degeneracy, ...]
    fitted_points: int
    voxel_mm: float

    def as_dict(self) -> dict[str, Any]:
        """The ``--json`` document: the keys the issue fixes."""
        return {
            "pose": self.pose.tolist(),
            "rms_mm": self.rms_mm,
            "inlier_fraction": self.inlier_fraction,
            "iterations": self.iterations,
            "degenerate": [d.as_dict() for d in self.degenerate],
        }


def _fit_points(surface: Surface, scan: np.ndarray, max_points: int) -> tuple[np.ndarray, float]:
    if len(scan) <= max_points:
        return scan, 0.0
    voxel = math.sqrt(surface.area / max_points)
    pts = voxel_downsample(scan, voxel, SPARSE_SHARE)
    while len(pts) > max_points:
        voxel *= 1.25
        pts = voxel_downsample(scan, voxel, SPARSE_SHARE)
    return pts, voxel


def register(
    mesh: trimesh.Trimesh,
    scan: np.ndarray,
    initial_pose: np.ndarray,
    *,
    global_search: bool = False,
    trim: float = 0.98,
    max_iterations: int = 100,
    max_points: int = MAX_FIT_POINTS,
) -> RegistrationResult:
    """Fit the scan ``(N, 3)`` (job frame, mm) to ``mesh`` (part coordinates, mm).

    Args:
        initial_pose: ``(4, 4)`` start (the job's ``part.pose``).
        global_search: also start from the principal-axis alignments and keep the best.
        trim: fraction of the points kept per iteration, (0.2, 1]: below the share of the scan
            that lies on the part.
        max_iterations: of the final ICP.
        max_points: scans with more points are voxel-downsampled to at most this many.
    """
    if not 0.2 <= trim <= 1.0:
        raise InputError(f"expected a fraction in [0.2, 1], got {trim}", where="trim")
    surface = Surface.from_mesh(mesh)
    scan = np.asarray(scan, dtype=float)
    pts, voxel = _fit_points(surface, scan, max_points)
    start = np.asarray(initial_pose, dtype=float)
    if global_search:
        start = _global_start(surface, pts, start, trim)
    fit = _icp(surface, pts, start, trim, max_iterations)
    # Inliers over the scan (downsampling thins the surface, not the scattered outliers), on
    # an even subsample of its points: far points are the slowest closest-point queries.
    sigma = 1.4826 * float(np.median(fit.distance[_trimmed(fit.distance, trim)]))
    sample = scan[:: max(1, len(scan) // max_points)]
    d_all = surface.closest(_apply(invert_pose(fit.pose), sample))[0]
    return RegistrationResult(
        pose=fit.pose,
        rms_mm=fit.rms_mm,
        inlier_fraction=float(np.mean(d_all <= max(REJECT_SIGMAS * sigma, 1e-9))),
        iterations=fit.iterations,
        degenerate=degeneracies(surface, pts, fit.pose, fit.inliers),
        fitted_points=len(pts),
        voxel_mm=voxel,
    )


def point_distances(mesh: trimesh.Trimesh, scan: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``(N,)`` distance of each scan point (job frame) to the mesh placed at ``pose``, mm."""
    d, _, _ = Surface.from_mesh(mesh).closest(_apply(invert_pose(pose), np.asarray(scan, float)))
    return d


def moved_keep_outs(keep_outs: list[dict[str, Any]], delta: np.ndarray) -> list[dict[str, Any]]:
    """Job-file keep-out mappings with ``with_part: true`` moved by ``delta (4, 4)`` (the
    part's new pose times its old one's inverse); the others unchanged."""
    out = []
    R, t = delta[:3, :3], delta[:3, 3]
    for ko in keep_outs:
        ko = dict(ko)
        if ko.get("with_part"):
            kind = ko.get("type")
            if kind == "box":
                ko["center_mm"] = _list(R @ np.asarray(ko["center_mm"], float) + t)
                rot = (
                    R
                    @ Rotation.from_euler(
                        "xyz", ko.get("rpy_deg", [0, 0, 0]), degrees=True
                    ).as_matrix()
                )
                ko["rpy_deg"] = _list(Rotation.from_matrix(rot).as_euler("xyz", degrees=True))
            elif kind in ("cylinder", "bore"):
                for key in ("p0_mm", "p1_mm"):
                    ko[key] = _list(R @ np.asarray(ko[key], float) + t)
            elif kind == "mesh":
                ko["pose"] = pose_mapping(delta @ _pose_matrix(ko.get("pose") or {}))
        out.append(ko)
    return out


def _list(v: np.ndarray) -> list[float]:
    return [float(x) for x in v]


def _pose_matrix(spec: dict[str, Any]) -> np.ndarray:
    from .job import PoseSpec

    return PoseSpec.model_validate(spec).matrix()


def pose_mapping(T: np.ndarray) -> dict[str, list[float]]:
    """A job-file pose mapping (``position_mm``, ``rpy_deg``) of a rigid ``T (4, 4)``."""
    rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    return {"position_mm": _list(T[:3, 3]), "rpy_deg": _list(rpy)}
