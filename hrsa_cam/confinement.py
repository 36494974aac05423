"""Keep-out geometry around the part, and the clearance of the arm's body from it.

Every primitive is a solid (or, for :class:`Bore`, the solid around a free tube) in part
coordinates, mm, with an exact ``signed_distance(points (..., 3)) -> (...)``: positive in free
space, negative inside the keep-out, zero on its surface. Signed distances are 1-Lipschitz in
space, and the backbone is parametrised by arc length, so along any section the clearance is a
1-Lipschitz function of arc length. :meth:`Confinement.body_clearance` uses that to bound the
true minimum between samples (branch and bound, see there) instead of trusting a fixed grid.

Meshes: exact distances come from trimesh's triangle closest points, with candidates pruned by
an r-tree and bounding spheres; cheap bounds come from a k-d tree of points that cover the
surface within a known radius; the side of a watertight mesh comes from the closest triangle
or a ray-parity test, and along the backbone from one such test per stretch that provably does
not reach the surface. A mesh that is not watertight gives unsigned distances.

Conventions (docs/design.md): the body of section ``k`` is its backbone swept with
``robot.body_radius[k]``; clearance = distance from the backbone to the keep-out minus that radius
minus ``clearance_mm``, so ``>= 0`` means clear. The last ``tip_exempt_mm`` of arc length, measured
back from the tip, is exempt where the tool is meant to touch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Union

import igl
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from . import kinematics as kin
from .exceptions import InputError, MeshError, ShapeError
from .robot import Robot

ArrayLike = np.typing.ArrayLike

__all__ = [
    "CLEARANCE_REL_TOL",
    "CLEARANCE_TOL_MM",
    "COARSE_SPACING_MM",
    "Bore",
    "Box",
    "ClearanceResult",
    "Confinement",
    "Cylinder",
    "KeepOut",
    "MeshKeepOut",
]

#: The reported body clearance ``c`` is never below the true minimum over the continuous backbone
#: and never more than ``max(CLEARANCE_TOL_MM, CLEARANCE_REL_TOL * |c|)`` above it, mm: a tenth of
#: a typical 0.5 mm margin where it matters, near zero, and 0.2 % far from the keep-outs, where
#: a flat distance profile would otherwise cost hundreds of exact mesh queries per configuration.
CLEARANCE_TOL_MM: float = 0.05
CLEARANCE_REL_TOL: float = 0.002

#: Spacing of the first, uniform samples along each section, mm of arc. Coarse on purpose: the
#: branch and bound refines only where the Lipschitz bound says the minimum may hide, so a coarse
#: grid costs few distance queries (which are expensive for meshes), while a finer grid only helps
#: when the clearance is nearly constant along the arm (a straight arm down a bore).
COARSE_SPACING_MM: float = 5.0

#: Mesh distances are bounded cheaply by the nearest of a set of surface points that cover the
#: surface within this radius, mm (raised for large meshes to keep under ``_COVER_MAX_POINTS``).
COVER_RADIUS_MM: float = 2.0
_COVER_MAX_POINTS = 3e5
# Edges longer than this are bisected before the covering grids are laid, mm.
_SPLIT_EDGE_MM = 16.0
# Point-triangle candidate pairs per r-tree query in exact mesh distances (memory bound).
_PAIR_BUDGET = 1e7

# Each surviving interval is split into this many; three rounds take 5 mm to 0.04 mm <= tol.
_SPLIT = 5
_MAX_ROUNDS = 40


# --------------------------------------------------------------------------- validation helpers


def _vec3(a: ArrayLike, name: str) -> np.ndarray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected 3 numbers in mm, got {a!r}", where=name) from exc
    if arr.shape != (3,):
        raise ShapeError(f"expected shape (3,), got {arr.shape}", where=name)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"must be finite, got {arr.tolist()}", where=name)
    arr.setflags(write=False)
    return arr


def _positive(x: float, name: str, allow_zero: bool = False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected a number in mm, got {x!r}", where=name) from exc
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        need = ">= 0" if allow_zero else "> 0"
        raise InputError(f"expected a finite value {need} mm, got {x!r}", where=name)
    return v


def _points(points: ArrayLike) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected numbers, got {type(points).__name__}", where="points") from exc
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ShapeError(f"expected shape (..., 3), got {p.shape}", where="points")
    if not np.all(np.isfinite(p)):
        raise InputError("must be finite, found NaN or inf", where="points")
    return p


def _nodes(a: np.ndarray, inner: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Interval ends ``a, b`` ``(m,)`` with their interior points ``inner`` -> ``(m, j + 2)``."""
    return np.concatenate([a[:, None], inner.reshape(len(a), -1), b[:, None]], axis=1)


def _box2d(qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """Signed distance to the 2-D region ``qx <= 0 and qy <= 0`` (exact, both signs)."""
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0)


def _axis_coords(
    p: np.ndarray, p0: np.ndarray, p1: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Axial coordinate ``t`` from ``p0`` and radial distance ``rho`` of points; axis length."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    a = axis / length
    d = p - p0
    t = d @ a
    radial = d - t[..., None] * a
    return t, np.linalg.norm(radial, axis=-1), length


def _segment(p0: ArrayLike, p1: ArrayLike, where: str) -> tuple[np.ndarray, np.ndarray]:
    a, b = _vec3(p0, f"{where}.p0"), _vec3(p1, f"{where}.p1")
    if np.linalg.norm(b - a) < 1e-9:
        raise InputError(f"p0 and p1 coincide at {a.tolist()}: no axis", where=where)
    return a, b


# --------------------------------------------------------------------------- primitives


class _Exact:
    """Closed-form keep-outs: their bounds are the exact value."""

    def distance_bounds(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``, both the exact signed distance, mm, ``(...)``."""
        d = self.signed_distance(points)
        return d, d


@dataclass(frozen=True, eq=False)
class Box(_Exact):
    """A solid box keep-out.

    Attributes:
        center: ``(3,)`` centre in part coordinates, mm.
        size: ``(3,)`` full edge lengths along the box's own x, y, z, mm (> 0).
        rotation: ``(3, 3)`` columns are the box axes in part coordinates.
    """

    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "center", _vec3(self.center, "box.center"))
        size = _vec3(self.size, "box.size")
        if np.any(size <= 0):
            raise InputError(f"every edge must be > 0 mm, got {size.tolist()}", where="box.size")
        set_(self, "size", size)
        R = np.array(self.rotation, dtype=float)
        if R.shape != (3, 3):
            raise ShapeError(f"expected shape (3, 3), got {R.shape}", where="box.rotation")
        if not (np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0):
            raise InputError("not a proper rotation matrix", where="box.rotation")
        R.setflags(write=False)
        set_(self, "rotation", R)

    @classmethod
    def from_bounds(cls, lo: ArrayLike, hi: ArrayLike) -> Box:
        """An axis-aligned box from its corners ``lo``, ``hi`` ``(3,)``, mm."""
        lo, hi = _vec3(lo, "box.lo"), _vec3(hi, "box.hi")
        return cls(center=(lo + hi) / 2, size=hi - lo)

    @classmethod
    def from_pose(cls, pose: ArrayLike, size: ArrayLike) -> Box:
        """A box centred at a ``(4, 4)`` pose (part coordinates), edges ``size`` ``(3,)`` mm."""
        T = np.asarray(pose, dtype=float)
        if T.shape != (4, 4):
            raise ShapeError(f"expected shape (4, 4), got {T.shape}", where="box.pose")
        return cls(center=T[:3, 3], size=size, rotation=T[:3, :3])

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Exact signed distance, mm: ``(..., 3) -> (...)``, positive outside the box."""
        p = _points(points)
        local = (p - self.center) @ self.rotation  # rotation^T (p - c), batched
        q = np.abs(local) - self.size / 2
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)


@dataclass(frozen=True, eq=False)
class Cylinder(_Exact):
    """A solid, capped cylinder keep-out between the centres ``p0`` and ``p1`` of its end discs.

    Attributes:
        p0, p1: ``(3,)`` end centres, part coordinates, mm. radius: mm (> 0).
    """

    p0: np.ndarray
    p1: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        a, b = _segment(self.p0, self.p1, "cylinder")
        object.__setattr__(self, "p0", a)
        object.__setattr__(self, "p1", b)
        object.__setattr__(self, "radius", _positive(self.radius, "cylinder.radius"))

    @classmethod
    def from_axis(
        cls, start: ArrayLike, direction: ArrayLike, length: float, radius: float
    ) -> Cylinder:
        """A cylinder from ``start`` ``(3,)`` along ``direction`` (normalised) for ``length`` mm."""
        p0, d = _vec3(start, "cylinder.start"), _vec3(direction, "cylinder.direction")
        n = np.linalg.norm(d)
        if n < 1e-12:
            raise InputError("must be a non-zero vector", where="cylinder.direction")
        length = _positive(length, "cylinder.length")
        return cls(p0=p0, p1=p0 + d / n * length, radius=radius)

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Exact signed distance, mm: ``(..., 3) -> (...)``, positive outside the cylinder."""
        t, rho, length = _axis_coords(_points(points), self.p0, self.p1)
        return _box2d(rho - self.radius, np.abs(t - length / 2) - length / 2)


@dataclass(frozen=True, eq=False)
class Bore(_Exact):
    """Free space inside a tube of ``radius`` between the planes through ``p0`` and ``p1``.

    The tube wall and everything radially outside it, between the two end planes, is keep-out.
    The bore is open at both ends: beyond the end planes it imposes nothing (an arm entering the
    bore from outside the part is constrained only by the part's other keep-outs).

    Attributes:
        p0, p1: ``(3,)`` centres of the two end planes, part coordinates, mm. radius: mm (> 0).
    """

    p0: np.ndarray
    p1: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        a, b = _segment(self.p0, self.p1, "bore")
        object.__setattr__(self, "p0", a)
        object.__setattr__(self, "p1", b)
        object.__setattr__(self, "radius", _positive(self.radius, "bore.radius"))

    @classmethod
    def from_axis(
        cls, start: ArrayLike, direction: ArrayLike, length: float, radius: float
    ) -> Bore:
        """A bore from ``start`` ``(3,)`` along ``direction`` (normalised) for ``length`` mm."""
        c = Cylinder.from_axis(start, direction, length, radius)
        return cls(p0=c.p0, p1=c.p1, radius=radius)

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Exact signed distance, mm: ``(..., 3) -> (...)``, positive in the free tube and beyond
        the end planes, negative in the wall region ``rho >= radius`` between them.

        In the meridian half-plane ``(rho, t)`` the keep-out is the half-strip ``rho >= R,
        0 <= t <= L``, and the 3-D distance equals the 2-D one there (the region is rotationally
        symmetric), so this is a 2-D box distance.
        """
        t, rho, length = _axis_coords(_points(points), self.p0, self.p1)
        return _box2d(self.radius - rho, np.abs(t - length / 2) - length / 2)


class _Cover(NamedTuple):
    """Acceleration data of a mesh keep-out (see :meth:`MeshKeepOut._covering`)."""

    tree: cKDTree  # vertices of the covering set
    eps: float  # every surface point is within eps of one of them, mm
    vface: np.ndarray  # (V,) an original triangle that holds each of them
    centre: np.ndarray  # (F, 3) bounding-sphere centre of each original triangle
    size: np.ndarray  # (F,) its radius, mm


class _Tree(NamedTuple):
    """libigl AABB tree of a mesh keep-out with the arrays it was built on."""

    tree: igl.AABB
    V: np.ndarray  # (V, 3) float64 vertices, mm
    F: np.ndarray  # (F, 3) int64 faces
    by_winding: bool  # faces consistently wound: sign by winding number


@dataclass(frozen=True, eq=False)
class MeshKeepOut:
    """A keep-out given as a triangle mesh, part coordinates, mm.

    A watertight mesh is a solid: the signed distance is negative inside (trimesh's own sign,
    which is positive inside, is flipped). A mesh that is not watertight has no inside, so the
    distance is **unsigned** there: a point that has passed through an open surface still reads
    positive. The job loader warns about such meshes; close them if the arm could get behind them.

    Attributes:
        mesh: the mesh. signed: True if the mesh is watertight (set from the mesh).
    """

    mesh: trimesh.Trimesh
    signed: bool = field(init=False)
    _cover: list = field(init=False, repr=False, default_factory=list)
    _aabb: list = field(init=False, repr=False, default_factory=list)

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, trimesh.Trimesh):
            raise MeshError(f"expected a trimesh.Trimesh, got {type(self.mesh).__name__}")
        if len(self.mesh.faces) == 0:
            raise MeshError("keep-out mesh has no faces")
        object.__setattr__(self, "signed", bool(self.mesh.is_watertight))

    @classmethod
    def from_file(cls, path: str, *, scale: float = 1.0) -> MeshKeepOut:
        """A keep-out from a mesh file (STL/OBJ/PLY), scaled to mm (see ``mesh.load_mesh``)."""
        from .mesh import load_mesh

        return cls(load_mesh(path, scale=scale))

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Distance to the mesh, mm: ``(..., 3) -> (...)``; negative inside if watertight.

        Exact closest-point distance over the triangles (``trimesh.triangles.closest_point``).
        Candidates: the triangle under the nearest vertex of a covering set gives an upper
        bound ``u``; the r-tree gives the triangles whose boxes reach within ``u``, and those
        whose bounding spheres stay farther than ``u`` are dropped before the exact test. The
        sign comes from the closest triangle's side, or trimesh's ray-parity ``contains`` where
        the closest point is on an edge or a vertex.
        """
        p = _points(points)
        return self._signed(p.reshape(-1, 3)).reshape(p.shape[:-1])

    def _tree(self) -> _Tree:
        """The mesh's libigl AABB tree and arrays, built on first use and kept."""
        if not self._aabb:
            V = np.ascontiguousarray(self.mesh.vertices, dtype=np.float64)
            F = np.ascontiguousarray(self.mesh.faces, dtype=np.int64)
            V.setflags(write=False)
            F.setflags(write=False)
            tree = igl.AABB()
            tree.init(V, F)
            # The winding number signs a closed mesh whatever the orientation of its faces, as
            # long as they agree; a mesh whose faces disagree is signed by ray parity instead.
            self._aabb.append(_Tree(tree, V, F, bool(self.mesh.is_winding_consistent)))
        return self._aabb[0]

    def _closest(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact closest points of ``(M, 3)`` points on the triangles: distance ``(M,)`` mm,
        triangle ``(M,)`` and point ``(M, 3)`` (libigl's AABB tree, exact point-triangle
        distances in double precision)."""
        if len(flat) == 0:
            return np.zeros(0), np.zeros(0, np.intp), np.zeros((0, 3))
        t = self._tree()
        d2, face, near = t.tree.squared_distance(t.V, t.F, np.ascontiguousarray(flat, float))
        return np.sqrt(d2), face, near

    def _unsigned(self, flat: np.ndarray) -> np.ndarray:
        """Exact unsigned distance of ``(M, 3)`` points to the triangles, mm."""
        return self._closest(flat)[0]

    def _signed(self, flat: np.ndarray) -> np.ndarray:
        """Exact signed distance of ``(M, 3)`` points (negative inside), mm.

        The side comes from the generalised winding number (see :meth:`_inside`), which is an
        integer up to rounding off the surface; on the surface (distance 0) no side is needed.
        """
        d = self._unsigned(flat)
        if not self.signed or len(flat) == 0:
            return d
        inside = np.zeros(len(flat), dtype=bool)
        off = d > 0
        if off.any():
            inside[off] = self._inside(flat[off])
        return np.where(inside, -d, d)

    def _inside(self, points: np.ndarray) -> np.ndarray:
        """``(M, 3) -> (M,)`` bool: inside the (watertight) mesh.

        By the winding number (libigl, exact) where the faces are consistently wound: ``|w|``
        is 1 inside and 0 outside a closed mesh, for either orientation; else trimesh's ray
        parity.
        """
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        t = self._tree()
        if t.by_winding:
            w = igl.winding_number(t.V, t.F, np.ascontiguousarray(points, float))
            return np.abs(w) > 0.5
        return np.asarray(self.mesh.contains(points), dtype=bool)

    def _covering(self) -> _Cover:
        """Surface points that cover the surface within ``eps``, and per-triangle spheres.

        Long edges are bisected first (``trimesh.remesh.subdivide_to_size``), so that slivers
        turn into small, better shaped pieces; each piece gets a barycentric grid of ``n``
        divisions; its ``n^2`` sub-triangles are
        copies of it scaled by ``1/n``. Every point of a triangle lies within its circumradius of
        a vertex (the farthest point of a vertex's Voronoi cell is on a bisector, short of the
        circumcentre) and within its longest side of every vertex (slivers need this one), so
        the grid covers the triangle within ``min(longest side, circumradius) / n``.
        """
        if not self._cover:
            m = self.mesh
            v, f, index = trimesh.remesh.subdivide_to_size(
                m.vertices, m.faces, _SPLIT_EDGE_MM, max_iter=40, return_index=True
            )
            pieces = v[f]  # (P, 3, 3), each inside original triangle index[p]
            sides = np.linalg.norm(pieces - np.roll(pieces, 1, axis=1), axis=-1)
            area2 = np.linalg.norm(
                np.cross(pieces[:, 1] - pieces[:, 0], pieces[:, 2] - pieces[:, 0]), axis=-1
            )
            with np.errstate(divide="ignore", invalid="ignore"):
                circum = np.prod(sides, axis=-1) / (2.0 * area2)
            reach = np.fmin(sides.max(axis=-1), circum)  # covering radius of each triangle
            target = COVER_RADIUS_MM
            while True:
                n = np.maximum(1, np.ceil(reach / target)).astype(np.intp)
                total = float(np.sum((n + 1) * (n + 2) / 2))
                if total <= _COVER_MAX_POINTS or n.max() == 1:
                    break
                target *= 1.05 * math.sqrt(total / _COVER_MAX_POINTS)
            pts, owner = [], []
            for level in np.unique(n):
                faces = np.flatnonzero(n == level)
                i, j = np.nonzero(np.add.outer(np.arange(level + 1), np.arange(level + 1)) <= level)
                tri = pieces[faces]
                grid = (
                    tri[:, None, 0]
                    + (i / level)[None, :, None] * (tri[:, None, 1] - tri[:, None, 0])
                    + (j / level)[None, :, None] * (tri[:, None, 2] - tri[:, None, 0])
                )
                pts.append(grid.reshape(-1, 3))
                owner.append(np.repeat(index[faces], len(i)))
            eps = float(np.max(reach / n))
            orig = m.triangles.view(np.ndarray)
            centre = orig.mean(axis=1)
            size = np.linalg.norm(orig - centre[:, None], axis=-1).max(axis=1)
            # Grids share their edges and vertices: duplicates would slow the k-d tree tenfold.
            pts_u, first = np.unique(np.concatenate(pts), axis=0, return_index=True)
            tree = cKDTree(pts_u)
            self._cover.append(_Cover(tree, eps, np.concatenate(owner)[first], centre, size))
        return self._cover[0]

    def distance_bounds(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Cheap bounds ``lo <= signed_distance <= hi``, mm, each ``(...)``.

        The nearest vertex of a finely covering set of the surface is at a distance ``k``
        with ``|d| in [k - eps, k]``; a ray-parity inside test gives the sign, trusted only at
        least ``k - eps > 0`` away from the surface.
        """
        p = _points(points)
        flat = p.reshape(-1, 3)
        cover = self._covering()
        eps = cover.eps
        k = cover.tree.query(flat)[0] if len(flat) else np.zeros(0)
        near = np.maximum(k - eps, 0.0)
        if self.signed:
            lo, hi = -k, k.copy()
            far = near > 0
            if far.any():
                inside = self._inside(flat[far])
                lo[far] = np.where(inside, -k[far], near[far])
                hi[far] = np.where(inside, -near[far], k[far])
        else:
            lo, hi = near, k
        return lo.reshape(p.shape[:-1]), hi.reshape(p.shape[:-1])


KeepOut = Union[Box, Cylinder, Bore, MeshKeepOut]  # noqa: UP007 (runtime isinstance on 3.10)
_KEEP_OUT_TYPES = (Box, Cylinder, Bore, MeshKeepOut)


# --------------------------------------------------------------------------- clearance


@dataclass(frozen=True, eq=False)
class ClearanceResult:
    """Body clearance of ``N`` configurations.

    Attributes:
        clearance: ``(N,)`` mm: min over the (non-exempt) body of distance to the keep-outs minus
            the section's body radius minus ``clearance_mm``. ``>= 0`` is clear. ``+inf`` if there
            are no keep-outs or the whole arm is exempt. Within ``[true, true + tol]`` with
            ``tol = max(CLEARANCE_TOL_MM, CLEARANCE_REL_TOL * |clearance|)``.
        section: ``(N,)`` int, 0-based section of the worst spot (-1 where clearance is inf).
        point: ``(N, 3)`` the worst backbone point, part coordinates, mm (NaN where inf).
        tolerance_mm: the largest ``tol`` over the configurations, mm.
    """

    clearance: np.ndarray
    section: np.ndarray
    point: np.ndarray
    tolerance_mm: float = CLEARANCE_TOL_MM

    @property
    def clear(self) -> np.ndarray:
        """``(N,)`` bool: clearance >= 0."""
        return self.clearance >= 0.0


@dataclass(frozen=True, eq=False)
class Confinement:
    """The keep-outs of a job with the required margin and the tip exemption.

    Attributes:
        keep_outs: tuple of :class:`Box`, :class:`Cylinder`, :class:`Bore`, :class:`MeshKeepOut`.
        clearance_mm: extra margin required beyond the body radius, mm (>= 0).
        tip_exempt_mm: arc length from the tip back that may touch where the tool touches, mm.
    """

    keep_outs: tuple = ()
    clearance_mm: float = 0.0
    tip_exempt_mm: float = 0.0

    def __post_init__(self) -> None:
        kos = tuple(self.keep_outs)
        for i, k in enumerate(kos):
            if not isinstance(k, _KEEP_OUT_TYPES):
                raise InputError(
                    f"expected Box, Cylinder, Bore or MeshKeepOut, got {type(k).__name__}",
                    where=f"keep_outs[{i}]",
                )
        object.__setattr__(self, "keep_outs", kos)
        object.__setattr__(
            self, "clearance_mm", _positive(self.clearance_mm, "clearance_mm", allow_zero=True)
        )
        object.__setattr__(
            self, "tip_exempt_mm", _positive(self.tip_exempt_mm, "tip_exempt_mm", allow_zero=True)
        )

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Min over the keep-outs of their signed distances, mm: ``(..., 3) -> (...)``.

        ``+inf`` everywhere if there are no keep-outs.
        """
        p = _points(points)
        out = np.full(p.shape[:-1], np.inf)
        for k in self.keep_outs:
            out = np.minimum(out, k.signed_distance(p))
        return out

    def distance_bounds(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Cheap ``(lo, hi)`` with ``lo <= signed_distance(points) <= hi``, mm, each ``(...)``.

        Exact (``lo == hi``) for the closed-form keep-outs; see :meth:`MeshKeepOut.distance_bounds`.
        """
        p = _points(points)
        lo, hi = np.full(p.shape[:-1], np.inf), np.full(p.shape[:-1], np.inf)
        for k in self.keep_outs:
            klo, khi = k.distance_bounds(p)
            lo, hi = np.minimum(lo, klo), np.minimum(hi, khi)
        return lo, hi

    def body_clearance(
        self,
        robot: Robot,
        q: ArrayLike,
        touching: ArrayLike | None = None,
        samples_per_section: int | None = None,
    ) -> ClearanceResult:
        """Clearance of the arm's body in ``N`` configurations.

        Args:
            robot: lengths, base pose (stage-4 base in part coordinates) and body radii.
            q: ``(N, 6)`` joints, rad.
            touching: ``(N,)`` bool, where the tool is meant to touch the part: there the last
                ``tip_exempt_mm`` of arc length is left out. None: nowhere.
            samples_per_section: points of the first, uniform grid per section, ends included.
                None: enough for a spacing of at most :data:`COARSE_SPACING_MM` in the longest
                section. The result does not depend on it beyond the tolerance.

        Returns:
            A :class:`ClearanceResult`; its clearance lies in ``[true, true + tol]`` where
            ``true`` is the minimum over the continuous, non-exempt backbone and ``tol`` is
            ``max(CLEARANCE_TOL_MM, CLEARANCE_REL_TOL * |clearance|)``.

        Method: signed distance is 1-Lipschitz and the backbone has unit speed in arc length, so
        on an interval of length ``h`` whose end values are at least ``la, lb`` the clearance is
        at least ``(la + lb - h) / 2``. Samples carry cheap bounds (exact for primitives; for
        meshes the distance to the nearest covering point, see :meth:`MeshKeepOut.distance_bounds`).
        A sample whose lower bound could be the minimum is evaluated exactly, and an interval
        whose bound is not within ``tol`` of the best value is split in
        :data:`_SPLIT`, all in one call per keep-out per round. The best value is attained (an
        upper bound of the minimum) and, when nothing is left to split, at most the tolerance
        above it.

        Inside or outside a watertight mesh: the same Lipschitz bound on the unsigned distance
        proves that a stretch of backbone does not reach the surface, so it cannot change side;
        one ray-parity test per such stretch (at its point farthest from the surface) signs
        all of its samples, and the samples split from it later.
        """
        if not isinstance(robot, Robot):
            raise InputError(f"expected a Robot, got {type(robot).__name__}", where="robot")
        q = kin.check_joints(q)
        if q.ndim != 2:
            raise ShapeError(f"expected shape (N, 6), got {q.shape}", where="q")
        n_cfg = q.shape[0]
        if touching is None:
            touch = np.zeros(n_cfg, dtype=bool)
        else:
            touch = np.asarray(touching, dtype=bool)
            if touch.shape != (n_cfg,):
                raise ShapeError(f"expected shape ({n_cfg},), got {touch.shape}", where="touching")
        lengths = robot.lengths
        if samples_per_section is None:
            n = math.ceil(float(lengths.max()) / COARSE_SPACING_MM) + 1
        else:
            n = int(samples_per_section)
            if n < 2:
                raise InputError(
                    f"expected >= 2, got {samples_per_section}", where="samples_per_section"
                )

        best = np.full(n_cfg, np.inf)
        best_sec = np.full(n_cfg, -1)
        best_pt = np.full((n_cfg, 3), np.nan)
        if not self.keep_outs or n_cfg == 0:
            return ClearanceResult(best, best_sec, best_pt)

        offset = robot.body_radius + self.clearance_mm  # (3,) subtracted per section
        prims = [k for k in self.keep_outs if not isinstance(k, MeshKeepOut)]
        meshes = [k for k in self.keep_outs if isinstance(k, MeshKeepOut)]
        covers = [m._covering() for m in meshes]
        w = kin.to_bending_vector(q)
        sec_T = kin.section_bending_transform(w[:, 0::2], w[:, 1::2], lengths)  # (N, 3, 4, 4)
        prefix = np.empty_like(sec_T)
        prefix[:, 0] = np.eye(4)
        prefix[:, 1] = sec_T[:, 0]
        prefix[:, 2] = sec_T[:, 0] @ sec_T[:, 1]
        # Stage-4 base -> part coordinates folded into each section's base frame; rows
        # 3 * configuration + section.
        frames34 = np.ascontiguousarray((robot.base @ prefix)[:, :, :3, :].reshape(-1, 3, 4))
        w_sec = np.ascontiguousarray(w.reshape(-1, 2))  # (u, v) of each section, same rows

        def locate(cfg: np.ndarray, sec: np.ndarray, s: np.ndarray) -> np.ndarray:
            """Part-coordinate backbone points at arc length ``s`` of section ``sec``, (M, 3)."""
            # The partial arc of length s has bending vector (s/S)(u, v); its tip in the
            # section's base frame is s (h u', h v', g) in the stable forms of ``kinematics``
            # (g = sin x / x, h = (1 - cos x) / x^2), without building the 4x4 transforms.
            row = cfg * 3 + sec
            frac = s / lengths[sec]
            uv = w_sec[row] * frac[:, None]  # (M, 2) bending vector of the partial arc
            theta = np.hypot(uv[:, 0], uv[:, 1])
            local = np.empty((len(s), 4))
            local[:, :2] = uv * (s * 0.5 * np.sinc(theta / (2 * np.pi)) ** 2)[:, None]
            local[:, 2] = s * np.sinc(theta / np.pi)
            local[:, 3] = 1.0
            return np.einsum("mij,mj->mi", frames34[row], local)

        def bounds(pts: np.ndarray, sec: np.ndarray, signs: list[np.ndarray] | None) -> dict:
            """Bounds of the clearance at points, and per mesh its unsigned lower bound ``u``
            and side ``g`` (+1 outside, -1 inside, 0 unknown). ``signs``: sides known already."""
            lo = np.full(len(pts), np.inf)
            for k in prims:
                lo = np.minimum(lo, k.signed_distance(pts))
            hi = lo.copy()
            out: dict[str, np.ndarray] = {}
            for j, (m, cov) in enumerate(zip(meshes, covers, strict=True)):
                kd = cov.tree.query(pts)[0]
                u = kd - cov.eps
                if m.signed:
                    g = np.zeros(len(pts), np.int8) if signs is None else signs[j].copy()
                    ask = (g == 0) & (u > 0)
                    if ask.any():
                        g[ask] = np.where(m._inside(pts[ask]), -1, 1)
                    mlo = np.where(g > 0, np.maximum(u, 0.0), -kd)
                    mhi = np.where(g < 0, -np.maximum(u, 0.0), kd)
                else:
                    g = np.ones(len(pts), np.int8)
                    mlo, mhi = np.maximum(u, 0.0), kd
                lo, hi = np.minimum(lo, mlo), np.minimum(hi, mhi)
                out[f"u{j}"], out[f"g{j}"] = u, g
            out["lo"], out["hi"] = lo - offset[sec], hi - offset[sec]
            return out

        def exact(pts: np.ndarray, sec: np.ndarray, signs: list[np.ndarray]) -> np.ndarray:
            """Exact clearance at points; a mesh's known side saves its ray test."""
            f = np.full(len(pts), np.inf)
            for k in prims:
                f = np.minimum(f, k.signed_distance(pts))
            for j, m in enumerate(meshes):
                g = signs[j]
                if not m.signed or np.all(g != 0):
                    d = m._unsigned(pts)
                    d = np.where(g < 0, -d, d) if m.signed else d
                else:
                    d = m._signed(pts)
                    d = np.where(g != 0, np.copysign(d, g), d)
                f = np.minimum(f, d)
            return f - offset[sec]

        # ``best``: lowest exact value (attained, the answer); ``ub``: lowest upper bound, exact
        # or not, which is all that pruning needs. Each with the section and point it came from.
        ub, ub_sec, ub_pt = best.copy(), best_sec.copy(), best_pt.copy()

        def absorb(target, c_cfg, c_sec, c_f, c_pt) -> None:
            """Lower ``target`` (value, section, point arrays) per configuration to ``c_f``."""
            if len(c_cfg) == 0:
                return
            if np.any(c_cfg[1:] < c_cfg[:-1]):
                order = np.argsort(c_cfg, kind="stable")
                c_cfg, c_sec, c_f, c_pt = c_cfg[order], c_sec[order], c_f[order], c_pt[order]
            val, sec_, pt = target
            starts = np.flatnonzero(np.concatenate([[True], c_cfg[1:] != c_cfg[:-1]]))
            gmin = np.minimum.reduceat(c_f, starts)
            gid = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(c_cfg))))
            at = np.flatnonzero(c_f == gmin[gid])
            at = at[np.concatenate([[True], gid[at[1:]] != gid[at[:-1]]])]  # first per group
            c = c_cfg[at]
            better = c_f[at] < val[c]
            c, at = c[better], at[better]
            val[c], sec_[c], pt[c] = c_f[at], c_sec[at], c_pt[at]

        exact_t, upper_t = (best, best_sec, best_pt), (ub, ub_sec, ub_pt)
        mesh_keys = [f"{x}{j}" for j in range(len(meshes)) for x in ("u", "g")]

        # Coarse grid from the kinematics module's own backbone sampler.
        bb = kin.backbone(q, lengths, n)
        grid_pts = (bb.points @ robot.base[:3, :3].T + robot.base[:3, 3]).reshape(-1, 3)
        shape = (n_cfg, 3, n)
        sec_g = np.broadcast_to(np.arange(3)[None, :, None], shape)
        # Side of every grid sample from one ray test per stretch of backbone that provably
        # stays off a mesh's surface (consecutive samples, including across the junctions).
        s_chain = bb.s.ravel()  # (3n,) arc length within the section, in chain order
        gap = np.diff(s_chain)
        gap[n - 1 :: n] = 0.0  # junctions: the end of one section is the start of the next
        sides = []
        for m, cov in zip(meshes, covers, strict=True):
            if not m.signed:
                sides.append(np.ones(len(grid_pts), np.int8))
                continue
            u = (cov.tree.query(grid_pts)[0] - cov.eps).reshape(n_cfg, 3 * n)
            safe = u[:, :-1] + u[:, 1:] > gap
            start = np.ones(u.shape, dtype=bool)
            start[:, 1:] = ~safe
            run = np.cumsum(start.ravel()) - 1  # stretch id of each sample
            flat_u = u.ravel()
            order = np.lexsort((-flat_u, run))  # per stretch, the farthest sample first
            first = order[np.concatenate([[True], run[order][1:] != run[order][:-1]])]
            rep_ok = flat_u[first] > 0
            side = np.zeros(len(first), np.int8)
            if rep_ok.any():
                side[rep_ok] = np.where(m._inside(grid_pts[first[rep_ok]]), -1, 1)
            sides.append(side[run])
        g_nodes = bounds(grid_pts, sec_g.ravel(), sides)

        def grid(key: str) -> np.ndarray:
            return g_nodes[key].reshape(shape)

        cfg_g = np.broadcast_to(np.arange(n_cfg)[:, None, None], shape)
        s_g = np.broadcast_to(bb.s[None], shape)
        pts_g = grid_pts.reshape(*shape, 3)

        # Exemption boundary: arc length s_b in section k_b, the same for every configuration.
        tails = np.concatenate([np.cumsum(lengths[::-1])[::-1][1:], [0.0]])  # after section k
        E = self.tip_exempt_mm
        exempt_all = float(lengths.sum()) <= E
        if E > 0 and not exempt_all:
            k_b = int(np.nonzero(tails <= E)[0][0])
            s_b = float(lengths[k_b] - (E - tails[k_b]))
        else:
            k_b, s_b = 3, 0.0  # nothing exempt: the boundary lies past the tip
        t_row = touch[:, None, None]
        if exempt_all:
            ok = ~np.broadcast_to(t_row, shape)
        else:
            ok = ~(t_row & ((sec_g > k_b) | ((sec_g == k_b) & (s_g > s_b))))

        lo_g, hi_g = grid("lo"), grid("hi")
        ex = ok & (lo_g == hi_g)
        absorb(exact_t, cfg_g[ex], sec_g[ex], lo_g[ex], pts_g[ex])
        absorb(upper_t, cfg_g[ok], sec_g[ok], hi_g[ok], pts_g[ok])
        # Intervals between consecutive grid samples of a section, as a dict of flat arrays.
        keep = ok[..., :-1]
        iv = {"cfg": cfg_g[..., :-1][keep], "sec": sec_g[..., :-1][keep]}
        iv["sa"], iv["sb"] = s_g[..., :-1][keep], s_g[..., 1:][keep]
        for key in ("lo", "hi", *mesh_keys):
            arr = grid(key)
            iv[key + "a"], iv[key + "b"] = arr[..., :-1][keep], arr[..., 1:][keep]
        if k_b < 3 and touch.any():
            tc = np.nonzero(touch)[0]
            sec_b = np.full(len(tc), k_b)
            p_b = locate(tc, sec_b, np.full(len(tc), s_b))
            b_nodes = bounds(p_b, sec_b, None)
            f_b = exact(p_b, sec_b, [b_nodes[f"g{j}"] for j in range(len(meshes))])
            b_nodes["lo"], b_nodes["hi"] = f_b, f_b.copy()
            for target in (exact_t, upper_t):
                absorb(target, tc, sec_b, f_b, p_b)
            # Intervals of touching configurations that straddle the boundary end at it.
            cross = (iv["sec"] == k_b) & (iv["sb"] > s_b) & touch[iv["cfg"]]
            row = np.full(n_cfg, -1)
            row[tc] = np.arange(len(tc))
            jb = row[iv["cfg"][cross]]
            iv["sb"][cross] = s_b
            for key in ("lo", "hi", *mesh_keys):
                iv[key + "b"][cross] = b_nodes[key][jb]
            iv = {k: v[iv["sb"] > iv["sa"]] for k, v in iv.items()}

        frac = np.arange(1, _SPLIT) / _SPLIT

        def tol_of(c: np.ndarray) -> np.ndarray:
            # ub - tol(ub) grows with ub, so a prune stays valid as ub falls.
            return np.maximum(CLEARANCE_TOL_MM, CLEARANCE_REL_TOL * np.abs(c))

        def live(iv: dict) -> np.ndarray:
            u = ub[iv["cfg"]]
            return (iv["loa"] + iv["lob"] - (iv["sb"] - iv["sa"])) / 2 < u - tol_of(u)

        for _ in range(_MAX_ROUNDS):
            alive = live(iv)
            if not alive.any():
                break
            iv = {k: v[alive] for k, v in iv.items()}
            # Ends whose lower bound could be (nearly) the minimum: evaluate exactly.
            for end in ("a", "b"):
                lo_, hi_ = iv["lo" + end], iv["hi" + end]
                u = ub[iv["cfg"]]
                vague = (lo_ < hi_) & (lo_ < u - tol_of(u) / 2)
                if vague.any():
                    c_, k_ = iv["cfg"][vague], iv["sec"][vague]
                    p_ = locate(c_, k_, iv["s" + end][vague])
                    f = exact(p_, k_, [iv[f"g{j}{end}"][vague] for j in range(len(meshes))])
                    lo_[vague], hi_[vague] = f, f
                    for target in (exact_t, upper_t):
                        absorb(target, c_, k_, f, p_)
            alive = live(iv)
            iv = {k: v[alive] for k, v in iv.items()}
            m = len(iv["cfg"])
            if m == 0:
                break
            h = iv["sb"] - iv["sa"]
            new_s = iv["sa"][:, None] + h[:, None] * frac  # (m, SPLIT - 1)
            new_cfg = np.repeat(iv["cfg"], _SPLIT - 1)
            new_sec = np.repeat(iv["sec"], _SPLIT - 1)
            # A split point inherits a mesh side from an interval that stays off its surface.
            hints = []
            for j in range(len(meshes)):
                ga, gb = iv[f"g{j}a"], iv[f"g{j}b"]
                safe = iv[f"u{j}a"] + iv[f"u{j}b"] > h
                hints.append(np.repeat(np.where(safe, np.where(ga != 0, ga, gb), 0), _SPLIT - 1))
            new_p = locate(new_cfg, new_sec, new_s.ravel())
            nodes = bounds(new_p, new_sec, hints)
            exact_new = nodes["lo"] == nodes["hi"]
            absorb(exact_t, new_cfg[exact_new], new_sec[exact_new], nodes["lo"][exact_new],
                   new_p[exact_new])  # fmt: skip
            absorb(upper_t, new_cfg, new_sec, nodes["hi"], new_p)
            nxt = {"cfg": np.repeat(iv["cfg"], _SPLIT), "sec": np.repeat(iv["sec"], _SPLIT)}
            s_n = _nodes(iv["sa"], new_s, iv["sb"])
            nxt["sa"], nxt["sb"] = s_n[:, :-1].ravel(), s_n[:, 1:].ravel()
            for key in ("lo", "hi", *mesh_keys):
                v_n = _nodes(iv[key + "a"], nodes[key], iv[key + "b"])
                nxt[key + "a"], nxt[key + "b"] = v_n[:, :-1].ravel(), v_n[:, 1:].ravel()
            iv = nxt
        else:  # pragma: no cover - the spacing shrinks geometrically; this cannot run out
            raise RuntimeError("clearance refinement did not converge")
        # Every interval is now bounded below by ub - tol(ub), so the true minimum is too. Where the
        # lowest upper bound came from an inexact sample, its exact value (<= ub) finishes it.
        owed = np.nonzero(ub < best)[0]
        if len(owed):
            f = exact(ub_pt[owed], ub_sec[owed], [np.zeros(len(owed), np.int8)] * len(meshes))
            absorb(exact_t, owed, ub_sec[owed], f, ub_pt[owed])

        finite = np.isfinite(best)
        tol_max = float(tol_of(best[finite]).max()) if finite.any() else CLEARANCE_TOL_MM
        return ClearanceResult(best, best_sec, best_pt, tol_max)
