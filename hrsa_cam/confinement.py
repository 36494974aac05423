"""Keep-out geometry around the part, and the clearance of the arm's body from it.

Every primitive is a solid (or, for :class:`Bore`, the solid around a free tube) in part
coordinates, mm, with an exact ``signed_distance(points (..., 3)) -> (...)``: positive in free
space, negative inside the keep-out, zero on its surface. Signed distances are 1-Lipschitz in
space, and the backbone is parametrised by arc length, so along any section the clearance is a
1-Lipschitz function of arc length. :meth:`Confinement.body_clearance` uses that to bound the
true minimum between samples (branch and bound, see there) instead of trusting a fixed grid.

Meshes: exact distances come from libigl's AABB tree (built once per mesh and kept), the side
of a watertight mesh from its generalised winding number. A mesh that is not watertight gives
unsigned distances.

Flat profiles (a straight arm down a bore or along a wall) would need fine Lipschitz steps
everywhere; closed forms bound a whole stretch instead. Every arc point is within the arc's
sagitta of its chord, and on the chord: for a :class:`Bore`, ``R - rho`` (radius minus distance
from the axis), a concave function below the signed distance everywhere, is at least its smaller
end value; for a :class:`Box` or :class:`Cylinder`, convex solids with convex signed distances,
the tangent planes at the ends are below it; for a mesh, the exact distance from the chord
segment to the triangles (where a long stretch looks flat and few triangles are near).

Conventions (docs/design.md): the body of section ``k`` is its backbone swept with
``robot.body_radius[k]``; clearance = distance from the backbone to the keep-out minus that radius
minus ``clearance_mm``, so ``>= 0`` means clear.

Where the tool is meant to touch (the contact model, ``contact_reach_mm`` set; jobs set it to the
tool radius plus :data:`EXEMPT_MARGIN_MM`): only the body at the contact may touch the part. A
backbone point is exempt from a touched keep-out (the part) only if it lies on the last
``min(tip_exempt_mm, contact_reach_mm + body radius)`` mm of arc (so within that distance of the
tip) and its closest point on the part lies within ``contact_reach_mm`` of the contact point (the
part point closest to the arm's end); material behind the contact, and every other keep-out, is
checked. Without the contact model (``contact_reach_mm`` None, direct callers only) the whole last
``tip_exempt_mm`` is exempt from every keep-out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Union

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
    "EXEMPT_MARGIN_MM",
    "TAIL_COARSE_MM",
    "TAIL_SPACING_MM",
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
#: branch and bound refines only where its bounds say the minimum may hide, and most of the arm
#: is far from the part, where one exact query per 34 mm proves a whole stretch clear.
COARSE_SPACING_MM: float = 34.0

#: The contact model's margin beyond the tool radius, mm: the body within the tool radius plus
#: this of the contact point may touch the part there.
EXEMPT_MARGIN_MM: float = 1.0

#: Finest spacing of the samples along the exempt tail of a touching configuration, mm of arc.
#: There the exemption is decided per sample (by its closest part point): between two samples
#: the clearance is at most half of this below the samples' (1-Lipschitz), which is
#: :data:`CLEARANCE_TOL_MM`.
TAIL_SPACING_MM: float = 2 * CLEARANCE_TOL_MM

#: First spacing of the samples along the exempt tail, mm of arc (halved where needed, down
#: to :data:`TAIL_SPACING_MM`). Between two exempt samples the exemption is taken to hold: the
#: one sampled assumption. Measured on tests/scenes.py's roof (a 30 deg crease, body radius 4):
#: at 0.1 mm the body comes 0.024 mm inside its 0.5 mm clearance margin beyond the crease, at
#: 0.5 mm that is missed (+0.005); on the 10k-point blade bench 0.1 mm costs 4.6 M more exact
#: distance queries than 0.5 mm (+1.0 M).
TAIL_COARSE_MM: float = 0.5

# Each surviving interval is split into this many.
_SPLIT = 3
# Mesh chord bounds (see ``MeshKeepOut._segment_distance``): only for intervals at least this
# long, mm (shorter ones are cheaper to split), and with at most this many candidate triangles.
_CHORD_MIN_MM = 3.0
_CHORD_MAX_CANDIDATES = 512
_MAX_ROUNDS = 60
# Margin of the refinement's Lipschitz skip (``_ClearanceSearch.refine``), mm: far above the
# rounding of the values it compares (~1e-13 mm), far below any figure reported.
_SKIP_MARGIN_MM = 1e-9
#: Configurations per search of :meth:`Confinement.body_clearance`: bounds its memory (about
#: 5 KB a configuration, 170 MB a piece) whatever the number of configurations.
CLEARANCE_CHUNK = 32_768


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
    """Interval ends ``a, b`` ``(m, ...)`` with their ``j`` interior values ``inner``
    ``(m * j, ...)`` -> ``(m, j + 2, ...)``."""
    mid = inner.reshape(len(a), -1, *a.shape[1:])
    return np.concatenate([a[:, None], mid, b[:, None]], axis=1)


def _sagitta(kappa: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Farthest distance of a circle arc of curvature ``kappa`` (1/mm) and length ``h`` (mm)
    from its chord, mm: ``(1 - cos(kappa h / 2)) / kappa``, stable as ``kappa -> 0``.

    Past a half turn the chord argument fails; every arc point is still within ``h / 2`` of an
    end, so ``h / 2`` is returned there."""
    x = kappa * h / 4.0
    return np.where(x <= np.pi / 4, 0.5 * h * np.sin(x) * np.sinc(x / np.pi), 0.5 * h)


def _segment_segment_distance(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
) -> np.ndarray:
    """Distance between segments ``[p1, q1]`` and ``[p2, q2]``, each ``(M, 3)``, mm ``(M,)``.

    The closest parameters of the two lines, clamped to the segments in the order of Ericson,
    *Real-Time Collision Detection* 5.1.9 (exact for parallel and degenerate segments too).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    a_ = np.where(a > 0, a, 1.0)
    e_ = np.where(e > 0, e, 1.0)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
    t = (b * s + f) / e_
    s = np.where(t < 0, np.clip(-c / a_, 0, 1), np.where(t > 1, np.clip((b - c) / a_, 0, 1), s))
    t = np.clip(t, 0.0, 1.0)
    # A segment that is a point: the other's closest parameter to it.
    s = np.where(a > 0, np.where(e > 0, s, np.clip(-c / a_, 0.0, 1.0)), 0.0)
    t = np.where(e > 0, np.where(a > 0, t, np.clip(f / e_, 0.0, 1.0)), 0.0)
    return np.linalg.norm(p1 + d1 * s[:, None] - p2 - d2 * t[:, None], axis=-1)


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
    """Keep-outs with exact distances everywhere: their bounds are the exact value."""

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Exact signed distance, mm: ``(..., 3) -> (...)`` (each keep-out defines it)."""
        raise NotImplementedError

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
        return cls(center=T[:3, 3], size=_vec3(size, "box.size"), rotation=T[:3, :3])

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Exact signed distance, mm: ``(..., 3) -> (...)``, positive outside the box."""
        p = _points(points)
        local = (p - self.center) @ self.rotation  # rotation^T (p - c), batched
        q = np.abs(local) - self.size / 2
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)

    def _with_gradient(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(M,)`` of ``(M, 3)`` points, mm, and a unit (sub)gradient ``(M, 3)``.

        The signed distance of a convex solid is convex, so ``d(x) >= d(a) + n_a . (x - a)``
        for all ``x``. Outside, ``n`` points from the closest point; inside, it is the normal of
        the nearest face (0 on a deepest point, which is a minimum).
        """
        local = (flat - self.center) @ self.rotation
        q = np.abs(local) - self.size / 2
        out = np.maximum(q, 0.0)
        norm_out = np.linalg.norm(out, axis=-1)
        inside = norm_out == 0.0
        n_local = np.sign(local) * out / np.where(inside, 1.0, norm_out)[:, None]
        face = np.argmax(q, axis=-1)
        rows = np.flatnonzero(inside)
        n_local[rows, face[rows]] = np.sign(local[rows, face[rows]])
        d = norm_out + np.minimum(q.max(axis=-1), 0.0)
        return d, n_local @ self.rotation.T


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

    def _with_gradient(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(M,)`` of ``(M, 3)`` points, mm, and a unit (sub)gradient ``(M, 3)``
        (see :meth:`Box._with_gradient`: the capped cylinder is convex too)."""
        axis = self.p1 - self.p0
        length = float(np.linalg.norm(axis))
        a = axis / length
        rel = flat - self.p0
        t = rel @ a
        radial = rel - t[:, None] * a
        rho = np.linalg.norm(radial, axis=-1)
        e_r = radial / np.where(rho > 0, rho, 1.0)[:, None]  # 0 on the axis
        e_t = np.sign(t - length / 2)[:, None] * a
        qx, qy = rho - self.radius, np.abs(t - length / 2) - length / 2
        gx, gy = np.maximum(qx, 0.0), np.maximum(qy, 0.0)
        out = np.hypot(gx, gy)
        inside = out == 0.0
        wx = np.where(inside, qx >= qy, gx / np.where(inside, 1.0, out))
        wy = np.where(inside, qx < qy, gy / np.where(inside, 1.0, out))
        return _box2d(qx, qy), wx[:, None] * e_r + wy[:, None] * e_t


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

    def _with_minorant(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance and ``R - rho`` of ``(M, 3)`` points, mm, each ``(M,)``.

        ``R - rho <= signed distance`` everywhere: where ``rho < R`` the keep-out (inside
        ``rho >= R``) is at least ``R - rho`` away; in the wall the free tube is at most
        ``rho - R`` away; beyond the end planes the distance is ``>= 0``. It is concave (``rho``
        is the norm of a linear map) and 1-Lipschitz.
        """
        t, rho, length = _axis_coords(flat, self.p0, self.p1)
        g = self.radius - rho
        return _box2d(g, np.abs(t - length / 2) - length / 2), g


class _Tree(NamedTuple):
    """libigl AABB tree of a mesh keep-out with the arrays it was built on."""

    tree: igl.AABB
    V: np.ndarray  # (V, 3) float64 vertices, mm
    F: np.ndarray  # (F, 3) int64 faces
    by_winding: bool  # faces consistently wound: sign by winding number
    box: tuple[np.ndarray, np.ndarray]  # (3,) corners of the vertices' box, grown, mm
    normals: np.ndarray | None  # (F, 3) unit outward face normals (NaN if degenerate), or None


@dataclass(frozen=True, eq=False)
class MeshKeepOut(_Exact):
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
    _aabb: list[_Tree] = field(init=False, repr=False, default_factory=list)
    _kd: list[cKDTree] = field(init=False, repr=False, default_factory=list)
    _boxes: list[Any] = field(init=False, repr=False, default_factory=list)
    _parity: list[trimesh.Trimesh] = field(init=False, repr=False, default_factory=list)

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, trimesh.Trimesh):
            raise MeshError(f"expected a trimesh.Trimesh, got {type(self.mesh).__name__}")
        if len(self.mesh.faces) == 0:
            raise MeshError("keep-out mesh has no faces")
        object.__setattr__(self, "signed", bool(self.mesh.is_watertight))

    def __getstate__(self) -> dict[str, object]:
        """Pickled (for a worker process) without its search trees, rebuilt from the mesh on
        first use (the same trees: the same values). libigl's AABB tree does not pickle, and
        an R-tree pickles empty: trimesh's cached one of the triangles comes back finding
        nothing, which is why the keep-out keeps its own (:meth:`_triangle_boxes`) and never
        queries trimesh's. The mesh itself pickles as it is (one mesh shared by a job's part
        and its keep-out stays one)."""
        state = dict(self.__dict__)
        for name in ("_aabb", "_kd", "_boxes", "_parity"):
            state[name] = []
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)

    @classmethod
    def from_file(cls, path: str, *, scale: float = 1.0) -> MeshKeepOut:
        """A keep-out from a mesh file (STL/OBJ/PLY), scaled to mm (see ``mesh.load_mesh``)."""
        from .mesh import load_mesh

        return cls(load_mesh(path, scale=scale))

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Distance to the mesh, mm: ``(..., 3) -> (...)``; negative inside if watertight.

        Exact closest-point distance over the triangles (libigl's AABB tree, built on the first
        query and kept); the side from the closest triangle or the winding number (see
        :meth:`_inside_near`).
        """
        p = _points(points)
        return self._signed(p.reshape(-1, 3)).reshape(p.shape[:-1])

    def chain_signed_distance(self, points: ArrayLike) -> np.ndarray:
        """:meth:`signed_distance` ``(..., n)`` of chains of points ``(..., n, 3)`` (paths:
        consecutive along the last but one axis), the same values with fewer side tests.

        A point's side is known outside the mesh's box (outside), else taken from its
        predecessor in the chain where the straight segment between them cannot meet the
        surface: the distance is 1-Lipschitz, so it stays positive along a segment whose two
        ends' distances add up to more than its length (less 1e-9 mm, both ends above 1e-6
        mm: far from the surface, where the winding number's side is the topological one).
        The rest are tested in one batch (as :meth:`_inside_near`).
        """
        p = _points(points)
        if p.ndim < 3:
            return self.signed_distance(p)
        shape = p.shape[:-1]
        chains = p.reshape(-1, shape[-1], 3)
        flat = chains.reshape(-1, 3)
        d_flat, face, near = self._closest(flat)
        d = d_flat.reshape(chains.shape[:2])
        if not self.signed or d.size == 0:
            return d.reshape(shape)
        lo, hi = self._tree().box
        side = np.where(np.all((chains >= lo) & (chains <= hi), axis=-1), np.nan, 1.0)
        step = np.linalg.norm(np.diff(chains, axis=1), axis=-1)
        clear = (d[:, :-1] > 1e-6) & (d[:, 1:] > 1e-6)
        link = clear & (d[:, :-1] + d[:, 1:] - 1e-9 > step)
        for i in range(1, chains.shape[1]):
            take = np.isnan(side[:, i]) & link[:, i - 1]
            side[take, i] = side[take, i - 1]  # NaN stays NaN
        test = np.isnan(side) & (d > 0)
        side[np.isnan(side)] = 1.0
        if test.any():
            k = np.flatnonzero(test.ravel())
            inside = self._inside_near(flat[k], d_flat[k], face[k], near[k])
            side[test] = np.where(inside, -1.0, 1.0)
        return np.where(side < 0, -d, d).reshape(shape)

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
            wound = bool(self.mesh.is_winding_consistent)
            normals = _outward_normals(V, F) if wound and self.signed else None
            self._aabb.append(_Tree(tree, V, F, wound, _grown_box(V), normals))
        return self._aabb[0]

    def closest_points(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(M,)`` of ``(M, 3)`` points, mm, and their closest points on the
        triangles ``(M, 3)`` (libigl's AABB tree; the sign as :meth:`signed_distance`)."""
        flat = _points(points).reshape(-1, 3)
        d, face, near = self._closest(flat)
        if self.signed and len(flat):
            d = np.where(self._inside_near(flat, d, face, near), -d, d)
        return d, near

    def unsigned_closest(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Unsigned distance ``(M,)`` of ``(M, 3)`` points to the triangles, mm, and their
        closest points ``(M, 3)`` (no side: cheaper than :meth:`closest_points`)."""
        d, _, near = self._closest(_points(points).reshape(-1, 3))
        return d, near

    def sides(self, points: ArrayLike) -> np.ndarray:
        """``(M,)``: -1 inside the (watertight) mesh, +1 outside (+1 for an open mesh)."""
        p = _points(points).reshape(-1, 3)
        if not self.signed:
            return np.ones(len(p))
        return np.where(self._inside(p), -1.0, 1.0)

    def vertices_near(
        self, centres: np.ndarray, radii: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The mesh vertices within ``radii (M,)`` mm of ``centres (M, 3)``: ``(owner (P,) int,
        vertex (P, 3))``, owner = the index of the centre (a KD-tree, built once and kept)."""
        if not self._kd:
            self._kd.append(cKDTree(np.asarray(self.mesh.vertices, dtype=float)))
        c = np.asarray(centres, dtype=float).reshape(-1, 3)
        if len(c) == 0:
            return np.zeros(0, np.intp), np.zeros((0, 3))
        hits = self._kd[0].query_ball_point(c, np.asarray(radii, dtype=float), return_sorted=True)
        counts = np.array([len(h) for h in hits], dtype=np.intp)
        ids = np.concatenate([np.asarray(h, dtype=np.intp) for h in hits])
        return np.repeat(np.arange(len(c)), counts), self._tree().V[ids]

    def _closest(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact closest points of ``(M, 3)`` points on the triangles: distance ``(M,)`` mm,
        triangle ``(M,)`` and point ``(M, 3)`` (libigl's AABB tree, exact point-triangle
        distances in double precision)."""
        if len(flat) == 0:
            return np.zeros(0), np.zeros(0, np.intp), np.zeros((0, 3))
        t = self._tree()
        d2, face, near = t.tree.squared_distance(t.V, t.F, np.ascontiguousarray(flat, float))
        return np.sqrt(d2), face, near

    def distance_floor(self, points: np.ndarray) -> np.ndarray:
        """A lower bound ``(M,)`` of the distance of points ``(M, 3)`` from the mesh, mm: their
        distance from its box (grown by a rounding margin, so below the exact distance by
        more than rounding); ``-inf`` inside the box, where a point may be inside the mesh."""
        lo, hi = self._tree().box
        gap = np.maximum(np.maximum(lo - points, points - hi), 0.0)
        d = np.sqrt(np.einsum("ij,ij->i", gap, gap))
        return np.where(np.all(gap == 0.0, axis=1), -np.inf, d)

    def _unsigned(self, flat: np.ndarray) -> np.ndarray:
        """Exact unsigned distance of ``(M, 3)`` points to the triangles, mm."""
        return self._closest(flat)[0]

    def _signed(self, flat: np.ndarray) -> np.ndarray:
        """Exact signed distance of ``(M, 3)`` points (negative inside), mm.

        The side comes from the generalised winding number (see :meth:`_inside`), which is an
        integer up to rounding off the surface; on the surface (distance 0) no side is needed.
        """
        return self._signed_and_direction(flat)[0]

    def _signed_and_direction(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(M,)`` of ``(M, 3)`` points, mm, and the unit direction from the
        closest surface point to each point ``(M, 3)`` (the gradient of the unsigned
        distance; 0 on the surface)."""
        return self._signed_near(flat)[:2]

    def _signed_near(
        self, flat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_signed_and_direction` ``(M,), (M, 3)`` with what it is made of: the
        unsigned distance ``(M,)`` and closest points ``(M, 3)`` of :meth:`unsigned_closest`
        and the sides ``(M,)`` (+-1, as :meth:`sides`; +1 on the surface)."""
        d, face, near = self._closest(flat)
        with np.errstate(divide="ignore", invalid="ignore"):
            direction = np.where((d > 0)[:, None], (flat - near) / d[:, None], 0.0)
        side = np.ones(len(flat))
        if not self.signed or len(flat) == 0:
            return d, direction, d, near, side
        inside = self._inside_near(flat, d, face, near)
        side[inside] = -1.0
        return np.where(inside, -d, d), direction, d, near, side

    def _triangle_boxes(self) -> Any:
        """An R-tree of the triangles' boxes (``rtree.index.Index``), built on first use and
        kept (not trimesh's cached one: see :meth:`__getstate__`)."""
        if not self._boxes:
            self._boxes.append(trimesh.triangles.bounds_tree(self.mesh.triangles))
        return self._boxes[0]

    def _parity_mesh(self) -> trimesh.Trimesh:
        """A copy of the mesh for trimesh's ray-parity containment (its ray test queries
        trimesh's R-tree), made on first use and kept, so its tree is never an unpickled one."""
        if not self._parity:
            m = self.mesh
            self._parity.append(trimesh.Trimesh(vertices=m.vertices, faces=m.faces, process=False))
        return self._parity[0]

    def _inside_near(
        self, flat: np.ndarray, d: np.ndarray, face: np.ndarray, near: np.ndarray
    ) -> np.ndarray:
        """``(M,)`` bool: points ``flat (M, 3)`` inside the (watertight) mesh, given their
        exact distances ``d (M,)``, closest triangles ``face (M,)`` and points ``near (M, 3)``
        (:meth:`_closest`); a point on the surface (``d == 0``) is outside.

        Where the closest point lies inside its triangle (every barycentric coordinate above
        :data:`_INTERIOR_BARY`) the side is that of the triangle's outward normal: the open
        segment from the point to its closest surface point meets no surface (a surface point
        on it would be closer), and near an interior point the surface is that triangle alone.
        There ``flat - near`` is along the normal; where rounding leaves it less aligned than
        :data:`_INTERIOR_COS` (or the triangle is degenerate), and where the closest point is on
        an edge or a vertex, the winding number decides (:meth:`_inside`, the same answer at
        several times the cost).
        """
        inside = np.zeros(len(flat), dtype=bool)
        off = d > 0
        normals = self._tree().normals
        if normals is not None and off.any():
            t = self._tree()
            j = np.flatnonzero(off)
            cos = _interior_side(t.V[t.F[face[j]]], normals[face[j]], flat[j], near[j], d[j])
            sure = np.abs(cos) >= _INTERIOR_COS  # NaN (edge, vertex, degenerate): not sure
            inside[j[sure]] = cos[sure] < 0
            off[j[sure]] = False
        if off.any():
            inside[off] = self._inside(flat[off])
        return inside

    def _inside(self, points: np.ndarray) -> np.ndarray:
        """``(M, 3) -> (M,)`` bool: inside the (watertight) mesh.

        By the winding number (libigl, exact) where the faces are consistently wound: ``|w|``
        is 1 inside and 0 outside a closed mesh, for either orientation; else trimesh's ray
        parity.
        """
        out = np.zeros(len(points), dtype=bool)
        # Outside the bounding box (grown by a rounding margin) a closed mesh has no inside:
        # those points need no query. It matters: each winding-number call first builds a
        # hierarchy over the whole mesh (8 ms for 3,280 faces, 0.5 s for 20,000), and most
        # backbone samples lie beyond the part's box.
        t = self._tree()
        lo, hi = t.box
        maybe = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
        if len(maybe) == 0:
            return out
        if t.by_winding:
            w = igl.winding_number(t.V, t.F, np.ascontiguousarray(points[maybe], float))
            out[maybe] = np.abs(w) > 0.5
        else:
            out[maybe] = np.asarray(self._parity_mesh().contains(points[maybe]), dtype=bool)
        return out

    def _segment_distance(self, a: np.ndarray, b: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Lower bound ``(M,)`` of the distance from segments ``[a, b]`` ``(M, 3)`` to the
        triangles, mm: ``min(exact distance, reach)``; ``nan`` where more than
        :data:`_CHORD_MAX_CANDIDATES` triangles come within ``reach`` of a segment's box.

        Candidates: triangles whose boxes meet the segment's box grown by ``reach`` (a triangle
        nearer than ``reach`` must). A segment and a triangle are nearest at an end of the
        segment (point-triangle) or along an edge of the triangle (segment-segment), unless
        the segment crosses the triangle (distance 0): the crossing test is only needed where
        the ends lie on opposite sides of the plane, and where rounding misplaces it the
        crossing is at an edge, which the edge distances catch.
        """
        out = np.full(len(a), np.nan)
        if len(a) == 0:
            return out
        pad = (reach + 1e-6)[:, None]
        ids, counts = self._triangle_boxes().intersection_v(
            np.minimum(a, b) - pad, np.maximum(a, b) + pad
        )
        counts = counts.astype(np.intp)
        small = counts <= _CHORD_MAX_CANDIDATES
        out[small] = reach[small]
        owner = np.repeat(np.arange(len(a)), counts)
        use = small[owner]
        ids, owner = ids.astype(np.intp)[use], owner[use]
        if len(ids) == 0:
            return out
        tri = self.mesh.triangles.view(np.ndarray)[ids]  # (P, 3, 3)
        pa, pb = a[owner], b[owner]
        d = np.minimum(
            np.linalg.norm(trimesh.triangles.closest_point(tri, pa) - pa, axis=-1),
            np.linalg.norm(trimesh.triangles.closest_point(tri, pb) - pb, axis=-1),
        )
        for i in range(3):
            d = np.minimum(d, _segment_segment_distance(pa, pb, tri[:, i], tri[:, (i + 1) % 3]))
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        sa = np.einsum("ij,ij->i", n, pa - tri[:, 0])
        sb = np.einsum("ij,ij->i", n, pb - tri[:, 0])
        cross = ((sa > 0) & (sb < 0)) | ((sa < 0) & (sb > 0))
        if cross.any():
            k = np.flatnonzero(cross)
            x = pa[k] + (sa[k] / (sa[k] - sb[k]))[:, None] * (pb[k] - pa[k])
            bary = trimesh.triangles.points_to_barycentric(tri[k], x)
            d[k[np.all(bary >= -1e-9, axis=1)]] = 0.0
        best = np.full(len(a), np.inf)
        np.minimum.at(best, owner, d)
        out[small] = np.minimum(reach[small], best[small])
        return out


#: A closest point is taken as inside its triangle when every barycentric coordinate exceeds
#: this (rounding moves them by ~1e-12 on part-sized meshes).
_INTERIOR_BARY: float = 1e-6

#: ... and when ``flat - near`` is within ~0.08 deg of the triangle's normal (it is parallel
#: in exact arithmetic): anything less aligned goes to the winding number.
_INTERIOR_COS: float = 1.0 - 1e-6


def _outward_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray | None:
    """Unit outward normals ``(F, 3)`` of a closed, consistently wound mesh (NaN rows for
    degenerate triangles), or None if its signed volume is too small to tell outward."""
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    volume = float(np.einsum("ij,ij->", tri[:, 0], n)) / 6.0
    size = float(np.max(V.max(axis=0) - V.min(axis=0)))
    if not abs(volume) > 1e-9 * size**3:
        return None
    norm = np.linalg.norm(n, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where((norm > 1e-12 * size**2)[:, None], n / norm[:, None], np.nan)
    return unit if volume > 0 else -unit


def _interior_side(
    tri: np.ndarray, normal: np.ndarray, p: np.ndarray, near: np.ndarray, d: np.ndarray
) -> np.ndarray:
    """``(M,)`` the cosine between ``p - near`` and the triangle's outward ``normal`` where
    ``near (M, 3)`` is inside triangle ``tri (M, 3, 3)`` by :data:`_INTERIOR_BARY`, else NaN.
    ``p (M, 3)`` points, ``d (M,)`` their distance from ``near`` (> 0)."""
    e0, e1, w = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], near - tri[:, 0]
    d00 = np.einsum("ij,ij->i", e0, e0)
    d01 = np.einsum("ij,ij->i", e0, e1)
    d11 = np.einsum("ij,ij->i", e1, e1)
    d20 = np.einsum("ij,ij->i", w, e0)
    d21 = np.einsum("ij,ij->i", w, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = d00 * d11 - d01 * d01
        b1 = (d11 * d20 - d01 * d21) / den
        b2 = (d00 * d21 - d01 * d20) / den
        cos = np.einsum("ij,ij->i", p - near, normal) / d
    interior = (b1 > _INTERIOR_BARY) & (b2 > _INTERIOR_BARY) & (1.0 - b1 - b2 > _INTERIOR_BARY)
    return np.where(interior, cos, np.nan)


def _grown_box(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners ``(3,)`` of the box of vertices ``V (n, 3)``, grown by ``1e-9`` of its size
    (and 1e-9 mm): a point outside it is farther than rounding from every triangle."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    pad = 1e-9 * (float(np.max(hi - lo)) + 1.0)
    return lo - pad, hi + pad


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
        tip_exempt_mm: the longest arc length from the tip back that may touch where the tool
            touches, mm.
        contact_reach_mm: the contact model (see the module text): the body may touch a
            touched keep-out only where its closest point there is within this of the contact
            point, mm. None: the legacy exemption of the whole tail from every keep-out.
        touched: indices of the keep-outs the tool touches (the part) under the contact
            model; None: every mesh keep-out.
    """

    keep_outs: tuple[KeepOut, ...] = ()
    clearance_mm: float = 0.0
    tip_exempt_mm: float = 0.0
    contact_reach_mm: float | None = None
    touched: tuple[int, ...] | None = None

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
        if self.contact_reach_mm is not None:
            reach = _positive(self.contact_reach_mm, "contact_reach_mm", allow_zero=True)
            object.__setattr__(self, "contact_reach_mm", reach)
        if self.touched is None:
            touched = tuple(i for i, k in enumerate(kos) if isinstance(k, MeshKeepOut))
        else:
            touched = tuple(int(i) for i in self.touched)
            if any(not 0 <= i < len(kos) for i in touched):
                raise InputError(f"expected keep-out indices, got {touched}", where="touched")
        object.__setattr__(self, "touched", touched)

    def exempt_arc_mm(self, robot: Robot) -> float:
        """Arc length from the tip back that may be exempt where the tool touches, mm: under
        the contact model ``min(tip_exempt_mm, contact_reach_mm + last body radius, last
        section length)``, else ``tip_exempt_mm``."""
        if self.contact_reach_mm is None:
            return self.tip_exempt_mm
        reach = self.contact_reach_mm + float(robot.body_radius[2])
        return min(self.tip_exempt_mm, reach, float(robot.lengths[2]))

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Min over the keep-outs of their signed distances, mm: ``(..., 3) -> (...)``.

        ``+inf`` everywhere if there are no keep-outs.
        """
        p = _points(points)
        out = np.full(p.shape[:-1], np.inf)
        for k in self.keep_outs:
            out = np.minimum(out, k.signed_distance(p))
        return out

    def chain_signed_distance(self, points: ArrayLike) -> np.ndarray:
        """:meth:`signed_distance` ``(..., n)`` of chains of points ``(..., n, 3)`` (paths along
        the last but one axis, a backbone's samples): the same values, the meshes' sides
        tested only where a chain may cross their surface
        (:meth:`MeshKeepOut.chain_signed_distance`)."""
        p = _points(points)
        out = np.full(p.shape[:-1], np.inf)
        for k in self.keep_outs:
            d = k.chain_signed_distance(p) if isinstance(k, MeshKeepOut) else k.signed_distance(p)
            out = np.minimum(out, d)
        return out

    def distance_bounds(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Cheap ``(lo, hi)`` with ``lo <= signed_distance(points) <= hi``, mm, each ``(...)``.

        Exact (``lo == hi``): every keep-out has exact distances (meshes by libigl's AABB tree).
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
            touching: ``(N,)`` bool, where the tool is meant to touch the part: there the body at
                the contact is exempt (see the module text). None: nowhere.
            samples_per_section: points of the first, uniform grid per section, ends included.
                None: enough for a spacing of at most :data:`COARSE_SPACING_MM` in the longest
                section. The result does not depend on it beyond the tolerance.

        Returns:
            A :class:`ClearanceResult`; its clearance lies in ``[true, true + tol]`` where
            ``true`` is the minimum over the continuous, non-exempt backbone and ``tol`` is
            ``max(CLEARANCE_TOL_MM, CLEARANCE_REL_TOL * |clearance|)``; the contact model's
            exempt tail (at most ``contact_reach_mm`` + body radius of arc) is sampled every
            :data:`TAIL_SPACING_MM` instead, so there ``true`` may be up to half that lower
            (more only where the exemption changes between two samples).

        Method: signed distance is 1-Lipschitz and the backbone has unit speed in arc length, so
        on an interval of length ``h`` whose end values per keep-out are ``fa, fb`` that
        keep-out's clearance is at least ``(fa + fb - h) / 2``. Every arc point is within the
        arc's sagitta of its chord, so a bound on the chord minus the sagitta holds too: for a
        :class:`Bore`, ``min(ga, gb)`` with ``g = R - rho`` its concave minorant; for a
        :class:`Box` or :class:`Cylinder` (convex, so their signed distance is convex) the
        larger of the two end points' tangent planes; for a mesh, outside it, the chord's exact
        distance to the triangles (tried on long intervals that look flat, see ``live``).
        Every sample is evaluated exactly (closed forms; for meshes libigl's AABB tree), so the
        best value is attained, an upper bound of the minimum. An interval whose bound is below
        the best value minus ``tol`` is split in :data:`_SPLIT`, all configurations' intervals in
        one call per keep-out per round; when nothing is left to split, the minimum is at most
        ``tol`` below the best value.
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
        if not self.keep_outs or n_cfg == 0:
            return ClearanceResult(best, np.full(n_cfg, -1), np.full((n_cfg, 3), np.nan))
        # In pieces: the search holds about 5 KB per configuration while it runs (a million
        # at once would be 5 GB); each configuration's search is its own, so the pieces give
        # the same numbers as one call.
        parts = [
            _ClearanceSearch(
                self, robot, q[i : i + CLEARANCE_CHUNK], touch[i : i + CLEARANCE_CHUNK]
            ).run(n)
            for i in range(0, n_cfg, CLEARANCE_CHUNK)
        ]
        if len(parts) == 1:
            return parts[0]
        return ClearanceResult(
            np.concatenate([r.clearance for r in parts]),
            np.concatenate([r.section for r in parts]),
            np.concatenate([r.point for r in parts]),
            max(r.tolerance_mm for r in parts),
        )


# --------------------------------------------------------------------------- clearance search


def _chain_sides(
    mesh: MeshKeepOut,
    pts: np.ndarray,
    d: np.ndarray,
    spacing: float | np.ndarray,
    first: np.ndarray | None,
    side_left: np.ndarray | None,
    known: np.ndarray | None = None,
) -> np.ndarray:
    """Sides (+-1) of samples along curves whose unsigned distances ``d`` are known (see
    ``_ClearanceSearch._tail_values``): tested only within ``spacing`` of the surface and at
    the starts of chains; the others inherit. ``known (M,)``: sides already tested (NaN
    where not), taken instead of testing again."""
    test = d <= np.asarray(spacing) * (1 + 1e-9)
    if first is not None:
        test |= first
    side = np.ones(len(d))
    idx = np.flatnonzero(test & (d > 0))
    if known is not None:
        side[idx] = known[idx]
        idx = idx[np.isnan(known[idx])]
    if len(idx):
        side[idx] = mesh.sides(pts[idx])
    if side_left is not None:
        return np.where(test, side, side_left)
    last = np.maximum.accumulate(np.where(test, np.arange(len(d)), 0))
    return side[last]


@dataclass(frozen=True, eq=False)
class _Samples:
    """Exact values at ``M`` backbone points (or ``(..., M)`` before flattening).

    Attributes:
        f: ``(M, K)`` clearance per keep-out (signed distance minus the section's offset), mm.
        g: ``(M, K)`` the bores' concave minorants minus the offset, mm (``-inf`` elsewhere).
        n: ``(M, K, 3)`` the convex keep-outs' unit gradients and the meshes' directions from
            their closest points (0 for the others).
        p: ``(M, 3)`` the points, part coordinates, mm.
    """

    f: np.ndarray
    g: np.ndarray
    n: np.ndarray
    p: np.ndarray

    def map(self, fn: Callable[[np.ndarray], np.ndarray]) -> _Samples:
        """The same function applied to every field."""
        return _Samples(fn(self.f), fn(self.g), fn(self.n), fn(self.p))


@dataclass(frozen=True, eq=False)
class _Intervals:
    """``m`` arc intervals ``[sa, sb]`` of one section of one configuration, with the exact
    values at both ends.

    Attributes:
        cfg: ``(m,)`` configuration index. sec: ``(m,)`` section index (0..2).
        sa, sb: ``(m,)`` arc lengths of the ends within the section, mm.
        a, b: the :class:`_Samples` at ``sa`` and at ``sb``.
    """

    cfg: np.ndarray
    sec: np.ndarray
    sa: np.ndarray
    sb: np.ndarray
    a: _Samples
    b: _Samples

    def __getitem__(self, sel: np.ndarray) -> _Intervals:
        """The intervals picked by a mask or index array ``sel``."""
        return _Intervals(
            self.cfg[sel],
            self.sec[sel],
            self.sa[sel],
            self.sb[sel],
            self.a.map(lambda v: v[sel]),
            self.b.map(lambda v: v[sel]),
        )

    @property
    def h(self) -> np.ndarray:
        """``(m,)`` interval lengths, mm."""
        return self.sb - self.sa

    def split(self, new_s: np.ndarray, new: _Samples) -> _Intervals:
        """Each interval cut at its ``(m, j)`` interior arc lengths ``new_s`` with values ``new``
        (``m * j`` points, interval-major) -> ``m * (j + 1)`` intervals, in order."""
        parts = new_s.shape[1] + 1
        s_n = _nodes(self.sa, new_s, self.sb)

        def ends(a: np.ndarray, mid: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            both = _nodes(a, mid, b)
            return both[:, :-1].reshape(-1, *a.shape[1:]), both[:, 1:].reshape(-1, *a.shape[1:])

        pairs = [
            ends(a, m, b)
            for a, m, b in zip(
                (self.a.f, self.a.g, self.a.n, self.a.p),
                (new.f, new.g, new.n, new.p),
                (self.b.f, self.b.g, self.b.n, self.b.p),
                strict=True,
            )
        ]
        return _Intervals(
            np.repeat(self.cfg, parts),
            np.repeat(self.sec, parts),
            s_n[:, :-1].ravel(),
            s_n[:, 1:].ravel(),
            _Samples(*(lo for lo, _ in pairs)),
            _Samples(*(hi for _, hi in pairs)),
        )


def _tangent_bound(iv: _Intervals, convex: np.ndarray) -> np.ndarray:
    """Lower bound ``(m, K)`` of convex keep-outs' clearance on the chords of intervals, mm
    (``-inf`` for the other keep-outs).

    On the chord ``c(t) = a + t (b - a)`` the clearance is at least the larger of the two
    tangent planes ``A(t) = fa + t na.(b - a)`` and ``B(t) = fb + (1 - t) nb.(a - b)``; the
    minimum over ``[0, 1]`` of that convex, piecewise-linear function is at an end or where
    they cross.
    """
    d = iv.b.p - iv.a.p
    alpha = np.einsum("mkj,mj->mk", iv.a.n, d)
    beta = -np.einsum("mkj,mj->mk", iv.b.n, d)
    fa, fb = iv.a.f, iv.b.f
    low = np.minimum(np.maximum(fa, fb + beta), np.maximum(fa + alpha, fb))
    den = alpha + beta
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (fb + beta - fa) / den
    mid = (den != 0) & (t > 0) & (t < 1)
    low = np.where(mid, np.minimum(low, fa + alpha * np.where(mid, t, 0.0)), low)
    return np.where(convex, low, -np.inf)


def _tol_of(c: np.ndarray) -> np.ndarray:
    """The clearance tolerance at reported clearances ``c``, mm (see :data:`CLEARANCE_TOL_MM`).

    ``c - tol(c)`` grows with ``c``, so a prune stays valid as the best value falls."""
    return np.maximum(CLEARANCE_TOL_MM, CLEARANCE_REL_TOL * np.abs(c))


class _ClearanceSearch:
    """The branch and bound of :meth:`Confinement.body_clearance` for ``N`` configurations.

    Holds the per-section frames and curvatures, and the best (attained) clearance so far per
    configuration with its section and point; :meth:`run` refines intervals until every one is
    proved within tolerance of the best.
    """

    def __init__(self, conf: Confinement, robot: Robot, q: np.ndarray, touch: np.ndarray) -> None:
        self.conf, self.robot, self.q, self.touch = conf, robot, q, touch
        self.kos = conf.keep_outs
        n_cfg = q.shape[0]
        self.n_cfg = n_cfg
        self.best = np.full(n_cfg, np.inf)
        self.best_sec = np.full(n_cfg, -1)
        self.best_pt = np.full((n_cfg, 3), np.nan)
        self.offset = robot.body_radius + conf.clearance_mm  # (3,) subtracted per section
        lengths = self.lengths = robot.lengths
        w = kin.to_bending_vector(q)
        sec_T = kin.section_bending_transform(w[:, 0::2], w[:, 1::2], lengths)  # (N, 3, 4, 4)
        prefix = np.empty_like(sec_T)
        prefix[:, 0] = np.eye(4)
        prefix[:, 1] = sec_T[:, 0]
        prefix[:, 2] = sec_T[:, 0] @ sec_T[:, 1]
        # Stage-4 base -> part coordinates folded into each section's base frame; rows
        # 3 * configuration + section.
        self.frames34 = np.ascontiguousarray((robot.base @ prefix)[:, :, :3, :].reshape(-1, 3, 4))
        self.w_sec = np.ascontiguousarray(w.reshape(-1, 2))  # (u, v) of each section, same rows
        # Constant curvature per section: its bend angle over its length, 1/mm, same rows.
        self.kappa = np.hypot(self.w_sec[:, 0], self.w_sec[:, 1]) / np.tile(lengths, n_cfg)
        self.convex = np.array([isinstance(k, (Box, Cylinder)) for k in self.kos])
        self.exempt = conf.exempt_arc_mm(robot)
        self.meshes = [(j, k) for j, k in enumerate(self.kos) if isinstance(k, MeshKeepOut)]
        # The meshes' raw queries at the exemption boundary (see ``tail``), by keep-out.
        self.boundary_raw: dict[int, tuple[np.ndarray, ...]] = {}

    def locate(self, cfg: np.ndarray, sec: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Part-coordinate backbone points at arc length ``s`` of section ``sec``, (M, 3)."""
        # The partial arc of length s has bending vector (s/S)(u, v); its tip in the
        # section's base frame is s (h u', h v', g) in the stable forms of ``kinematics``
        # (g = sin x / x, h = (1 - cos x) / x^2), without building the 4x4 transforms.
        row = cfg * 3 + sec
        frac = s / self.lengths[sec]
        uv = self.w_sec[row] * frac[:, None]  # (M, 2) bending vector of the partial arc
        theta = np.hypot(uv[:, 0], uv[:, 1])
        local = np.empty((len(s), 4))
        local[:, :2] = uv * (s * 0.5 * np.sinc(theta / (2 * np.pi)) ** 2)[:, None]
        local[:, 2] = s * np.sinc(theta / np.pi)
        local[:, 3] = 1.0
        return np.einsum("mij,mj->mi", self.frames34[row], local)

    def values(
        self,
        pts: np.ndarray,
        sec: np.ndarray,
        only: int | None = None,
        raw: dict[int, tuple[np.ndarray, ...]] | None = None,
    ) -> _Samples:
        """The exact :class:`_Samples` at points ``(M, 3)`` of sections ``sec`` ``(M,)`` (of
        the keep-out ``only`` alone: one column). ``raw``: filled with each mesh keep-out's
        points, unsigned distances, closest points and sides (``MeshKeepOut._signed_near``)."""
        kos = self.kos if only is None else (self.kos[only],)
        f = np.empty((len(pts), len(kos)))
        g = np.full((len(pts), len(kos)), -np.inf)
        nrm = np.zeros((len(pts), len(kos), 3))
        for j, k in enumerate(kos):
            if isinstance(k, Bore):
                f[:, j], g[:, j] = k._with_minorant(pts)
            elif isinstance(k, (Box, Cylinder)):
                f[:, j], nrm[:, j] = k._with_gradient(pts)
            elif isinstance(k, MeshKeepOut) and raw is not None and only is None:
                f[:, j], nrm[:, j], d, near, side = k._signed_near(pts)
                raw[j] = (pts, d, near, side)
            elif isinstance(k, MeshKeepOut):
                f[:, j], nrm[:, j] = k._signed_and_direction(pts)
            else:
                f[:, j] = k.signed_distance(pts)
        off = self.offset[sec][:, None]
        return _Samples(f - off, g - off, nrm, pts)

    def absorb(
        self, c_cfg: np.ndarray, c_sec: np.ndarray, c_f: np.ndarray, c_pt: np.ndarray
    ) -> None:
        """Lower ``best`` (with its section and point) per configuration to ``c_f`` ``(M,)``."""
        if len(c_cfg) == 0:
            return
        if np.any(c_cfg[1:] < c_cfg[:-1]):
            order = np.argsort(c_cfg, kind="stable")
            c_cfg, c_sec, c_f, c_pt = c_cfg[order], c_sec[order], c_f[order], c_pt[order]
        starts = np.flatnonzero(np.concatenate([[True], c_cfg[1:] != c_cfg[:-1]]))
        gmin = np.minimum.reduceat(c_f, starts)
        gid = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(c_cfg))))
        at = np.flatnonzero(c_f == gmin[gid])
        at = at[np.concatenate([[True], gid[at[1:]] != gid[at[:-1]]])]  # first per group
        c = c_cfg[at]
        better = c_f[at] < self.best[c]
        c, at = c[better], at[better]
        self.best[c], self.best_sec[c], self.best_pt[c] = c_f[at], c_sec[at], c_pt[at]

    def _boundary(self) -> tuple[int, float]:
        """Exemption boundary: arc length ``s_b`` in section ``k_b``, the same for every
        configuration (``k_b = 3`` when nothing is exempt; the boundary lies past the tip)."""
        lengths, E = self.lengths, self.exempt
        tails = np.concatenate([np.cumsum(lengths[::-1])[::-1][1:], [0.0]])  # after section k
        if E > 0 and float(lengths.sum()) > E:
            k_b = int(np.nonzero(tails <= E)[0][0])
            return k_b, float(lengths[k_b] - (E - tails[k_b]))
        return 3, 0.0

    def grid(self, n: int) -> _Intervals:
        """Absorb the coarse grid of ``n`` samples per section (its non-exempt samples) and
        return the intervals between consecutive non-exempt samples, clipped at the exemption
        boundary, that a Lipschitz bound does not already prove within tolerance of the best,
        with exact values at both ends.

        Exact values are taken only where they can matter (:meth:`_grid_values`): a sample
        outside every mesh's box has its box distance as a cheap lower bound, and is queried
        only if that bound does not exceed the best value so far, or if an interval at it is
        not proved by the Lipschitz bound of its ends' bounds. Both drop only what the
        exhaustive grid drops anyway (a sample above the best is not the minimum; an interval
        proved by its Lipschitz bound is not refined: :meth:`live` only adds bounds to it), so
        the search is the same, value for value; the stretch of an arm held away from the part
        is never queried.
        """
        n_cfg, touch = self.n_cfg, self.touch
        bb = kin.backbone(self.q, self.lengths, n)  # the kinematics module's own sampler
        pts = (bb.points @ self.robot.base[:3, :3].T + self.robot.base[:3, 3]).reshape(-1, 3)
        shape = (n_cfg, 3, n)
        sec_g = np.broadcast_to(np.arange(3)[None, :, None], shape)
        s_g = np.broadcast_to(bb.s[None], shape)
        k_b, s_b = self._boundary()
        t_row = touch[:, None, None]
        if float(self.lengths.sum()) <= self.exempt:  # the whole arm is exempt
            ok = ~np.broadcast_to(t_row, shape)
        else:
            ok = ~(t_row & ((sec_g > k_b) | ((sec_g == k_b) & (s_g > s_b))))
        cfg = np.repeat(np.arange(n_cfg), 3 * n)
        sec, s, ok = sec_g.ravel(), s_g.ravel(), ok.ravel()
        bnd = self._boundary_samples(k_b, s_b) if k_b < 3 and touch.any() else None
        vals, known = self._grid_values(pts, sec, cfg, ok, bnd)
        use = ok & known  # the others are exempt, or above the best: absorbing them is a no-op
        self.absorb(cfg[use], sec[use], vals.f[use].min(axis=-1), pts[use])
        idx = np.arange(len(pts)).reshape(shape)
        keep = ok.reshape(shape)[..., :-1]
        ia, ib = idx[..., :-1][keep], idx[..., 1:][keep]
        sb = s[ib]
        b_f = vals.f[ib]
        cross = np.zeros(len(ia), dtype=bool)
        jb = np.zeros(0, dtype=np.intp)
        if bnd is not None:
            tc, sec_b, v_b = bnd
            self.absorb(tc, sec_b, v_b.f.min(axis=-1), v_b.p)
            # Intervals of touching configurations that straddle the boundary end at it.
            cross = (sec[ia] == k_b) & (sb > s_b) & touch[cfg[ia]]
            row = np.full(n_cfg, -1)
            row[tc] = np.arange(len(tc))
            jb = row[cfg[ia][cross]]
            sb[cross] = s_b
            b_f[cross] = v_b.f[jb]
        sa = s[ia]
        u = self.best[cfg[ia]]
        proved = ((vals.f[ia] + b_f - (sb - sa)[:, None]) / 2).min(axis=1) >= u - _tol_of(u)
        live = (sb > sa) & ~proved
        ends = np.concatenate([ia[live], ib[live & ~cross]])
        self._fill(vals, known, sec, ends[~known[ends]])
        a = vals.map(lambda v: v[ia])
        b = vals.map(lambda v: v[ib])
        if bnd is not None:
            v_b = bnd[2]
            for name in ("f", "g", "n", "p"):
                getattr(b, name)[cross] = getattr(v_b, name)[jb]
        return _Intervals(cfg[ia], sec[ia], sa, sb, a, b)[live]

    def _boundary_samples(self, k_b: int, s_b: float) -> tuple[np.ndarray, np.ndarray, _Samples]:
        """The exemption boundary's sample of every touching configuration: configuration
        ``(T,)``, section ``(T,)`` and its exact :class:`_Samples`."""
        tc = np.nonzero(self.touch)[0]
        sec_b = np.full(len(tc), k_b)
        p_b = self.locate(tc, sec_b, np.full(len(tc), s_b))
        return tc, sec_b, self.values(p_b, sec_b, raw=self.boundary_raw)

    def _grid_values(
        self,
        pts: np.ndarray,
        sec: np.ndarray,
        cfg: np.ndarray,
        ok: np.ndarray,
        bnd: tuple[np.ndarray, np.ndarray, _Samples] | None,
    ) -> tuple[_Samples, np.ndarray]:
        """The grid's :class:`_Samples` ``(M, ...)``, exact where ``known (M,)``, else a lower
        bound in ``f`` (see :meth:`grid`): exact at the non-exempt (``ok``) samples inside a
        mesh's box and at those whose bound is not above their configuration's best value so
        far (of the exact grid samples and the boundary samples ``bnd``)."""
        K = len(self.kos)
        lb = np.empty((len(pts), K))
        for j, k in enumerate(self.kos):
            if isinstance(k, MeshKeepOut):
                lb[:, j] = k.distance_floor(pts)
            else:  # the primitives' exact values are cheap
                lb[:, j] = self.values(pts, sec, only=j).f[:, 0]
                continue
            lb[:, j] -= self.offset[sec]
        vals = _Samples(lb, np.full((len(pts), K), -np.inf), np.zeros((len(pts), K, 3)), pts)
        known = np.zeros(len(pts), dtype=bool)
        self._fill(vals, known, sec, np.flatnonzero(ok & np.any(np.isneginf(lb), axis=1)))
        best = np.full(self.n_cfg, np.inf)
        np.minimum.at(best, cfg[ok & known], vals.f[ok & known].min(axis=-1))
        if bnd is not None:
            np.minimum.at(best, bnd[0], bnd[2].f.min(axis=-1))
        self._fill(vals, known, sec, np.flatnonzero(ok & ~known & (lb.min(axis=-1) <= best[cfg])))
        return vals, known

    def _fill(self, vals: _Samples, known: np.ndarray, sec: np.ndarray, idx: np.ndarray) -> None:
        """Exact values at the samples ``idx`` of ``vals`` (in place), marked ``known``."""
        if len(idx) == 0:
            return
        v = self.values(vals.p[idx], sec[idx])
        vals.f[idx], vals.g[idx], vals.n[idx] = v.f, v.g, v.n
        known[idx] = True

    def live(self, iv: _Intervals) -> np.ndarray:
        """``(m,)`` bool: intervals whose lower bound does not yet prove them within tol of the
        best."""
        h = iv.h
        lip = (iv.a.f + iv.b.f - h[:, None]) / 2
        sag = _sagitta(self.kappa[iv.cfg * 3 + iv.sec], h)
        arc = np.maximum(np.minimum(iv.a.g, iv.b.g), _tangent_bound(iv, self.convex))
        lower = np.maximum(lip, arc - sag[:, None])
        u = self.best[iv.cfg]
        need = u - _tol_of(u)
        alive = lower.min(axis=1) < need
        for j, mesh in self.meshes:
            alive = self._mesh_chords(iv, j, mesh, lower, need, sag, -_tol_of(u), alive)
        return alive

    def _mesh_chords(
        self,
        iv: _Intervals,
        j: int,
        mesh: MeshKeepOut,
        lower: np.ndarray,
        need: np.ndarray,
        sag: np.ndarray,
        slack: np.ndarray,
        alive: np.ndarray,
    ) -> np.ndarray:
        """Raise ``lower[:, j]`` (in place) where the chord's distance to ``mesh`` (keep-out ``j``)
        proves an interval, and return the new ``alive``.

        Long intervals that only a mesh keeps alive: the distance from their chord to the mesh,
        minus the sagitta, bounds the arc (the flat profile of an arm along a wall). It keeps
        the side of the interval's start as long as it stays positive.
        """
        chord = iv.b.p - iv.a.p
        off = self.offset[iv.sec]
        want = need + off + sag  # chord distance that would prove the interval
        # Worth a try where the distance does not fall into the interval from either end (to
        # first order): flat, not a dip that splitting will find anyway.
        flat = (np.einsum("mj,mj->m", iv.a.n[:, j], chord) >= slack) & (
            np.einsum("mj,mj->m", iv.b.n[:, j], -chord) >= slack
        )
        try_ = alive & flat & (lower[:, j] < need) & (iv.h >= _CHORD_MIN_MM) & (need + off > 0)
        if mesh.signed:
            try_ &= iv.a.f[:, j] + off > 0  # outside at the start
        if not try_.any():
            return alive
        k = np.flatnonzero(try_)
        dist = mesh._segment_distance(iv.a.p[k], iv.b.p[k], want[k])
        ok_ = dist >= want[k]  # nan (too many candidates) is False
        lower[k[ok_], j] = np.maximum(lower[k[ok_], j], need[k[ok_]])
        return lower.min(axis=1) < need

    def refine(self, iv: _Intervals) -> _Intervals:
        """Split every interval in :data:`_SPLIT`, evaluating (and absorbing) the new points
        whose exact values can matter.

        A bound proves where they cannot: every keep-out's signed distance is 1-Lipschitz and
        the backbone has unit speed in arc length, so at arc length ``s`` of an interval
        ``[sa, sb]`` each keep-out's clearance is at least ``max(fa - (s - sa), fb - (sb -
        s))`` (:meth:`_needless`). A new point whose bound (less :data:`_SKIP_MARGIN_MM`) is
        above its configuration's best value (absorbing it would change nothing) and proves
        both sub-intervals at it by their Lipschitz bounds (:meth:`live` drops them, as it only
        adds bounds to that) is never read: it keeps the bound in ``f`` (``g = -inf``,
        ``n = 0``), the interval ends next to it are dropped, and the search is the same,
        value for value (tests/test_confinement.py compares it with every point evaluated).
        """
        frac = np.arange(1, _SPLIT) / _SPLIT
        new_s = iv.sa[:, None] + iv.h[:, None] * frac  # (m, SPLIT - 1)
        new_cfg = np.repeat(iv.cfg, _SPLIT - 1)
        new_sec = np.repeat(iv.sec, _SPLIT - 1)
        new_p = self.locate(new_cfg, new_sec, new_s.ravel())
        lb = np.maximum(
            iv.a.f[:, None, :] - (new_s - iv.sa[:, None])[..., None],
            iv.b.f[:, None, :] - (iv.sb[:, None] - new_s)[..., None],
        )  # (m, SPLIT - 1, K)
        K = lb.shape[-1]
        v_n = _Samples(
            lb.reshape(-1, K),
            np.full((len(new_p), K), -np.inf),
            np.zeros((len(new_p), K, 3)),
            new_p,
        )
        ev = np.flatnonzero(~self._needless(iv, new_s, lb).ravel())
        if len(ev):
            v = self.values(new_p[ev], new_sec[ev])
            v_n.f[ev], v_n.g[ev], v_n.n[ev] = v.f, v.g, v.n
            self.absorb(new_cfg[ev], new_sec[ev], v.f.min(axis=-1), new_p[ev])
        return iv.split(new_s, v_n)

    def _needless(self, iv: _Intervals, new_s: np.ndarray, lb: np.ndarray) -> np.ndarray:
        """``(m, SPLIT - 1)`` bool: the new points at arc lengths ``new_s (m, SPLIT - 1)`` of
        the intervals ``iv`` whose exact values cannot matter, judged by their Lipschitz lower
        bounds ``lb (m, SPLIT - 1, K)`` (see :meth:`refine`): each bound less the margin is
        above the best value, and proves both sub-intervals at the point with the bounds (not
        yet the exact values) at every new point, against the best value before the new
        points are absorbed (which can only fall, so the proof holds after)."""
        low = lb - _SKIP_MARGIN_MM
        u = self.best[iv.cfg]
        need = (u - _tol_of(u))[:, None]
        nodes = np.concatenate([iv.a.f[:, None], low, iv.b.f[:, None]], axis=1)  # (m, J + 2, K)
        h = np.diff(_nodes(iv.sa, new_s, iv.sb), axis=1)  # (m, J + 1), as the split's
        proved = ((nodes[:, :-1] + nodes[:, 1:] - h[..., None]) / 2).min(axis=-1) >= need
        return (low.min(axis=-1) > u[:, None]) & proved[:, :-1] & proved[:, 1:]

    def tail(self) -> None:
        """The contact model's exempt tail of each touching configuration (absorbed): every
        keep-out counts, but a touched one not at points whose closest point on it lies within
        ``contact_reach_mm`` of the contact point (its closest point to the arm's end).

        Samples every :data:`TAIL_COARSE_MM` at most first; an interval is halved (down to
        :data:`TAIL_SPACING_MM`) while its Lipschitz bound is below the best value minus the
        tolerance, except against a touched keep-out between two samples that are both
        exempt: there the exemption is taken to hold throughout (the one sampled assumption).
        The side of a sample is tested (winding number) only within a spacing of the surface;
        farther, it is its neighbour's (a chain crosses the surface only between two samples of
        which one lies within their spacing of it).
        """
        tc = np.flatnonzero(self.touch)
        L3 = float(self.lengths[2])
        k = max(1, math.ceil(self.exempt / TAIL_COARSE_MM - 1e-9))
        h0 = self.exempt / k
        s = np.tile(np.linspace(L3 - self.exempt, L3, k + 1), len(tc))
        cfg = np.repeat(tc, k + 1)
        end = self.locate(tc, np.full(len(tc), 2), np.full(len(tc), L3))
        touched = [j for j in self.conf.touched or () if isinstance(self.kos[j], MeshKeepOut)]
        # The contact point only: no side needed.
        at_end = {j: self.kos[j].unsigned_closest(end) for j in touched}  # type: ignore[union-attr]
        contact = {j: near for j, (_, near) in at_end.items()}
        row = np.full(self.n_cfg, -1)
        row[tc] = np.arange(len(tc))
        first = np.zeros(len(s), dtype=bool)
        first[:: k + 1] = True
        pts = self.locate(cfg, np.full(len(cfg), 2), s)
        known = self._tail_known(pts, k, at_end, end)
        grid = self._tail_values(cfg, s, contact, row, h0, first, None, (pts, known))
        per = [x.reshape(len(tc), k + 1) for x in (cfg, s, *grid)]
        ia = [x[:, :-1].ravel() for x in per]
        ib = [x[:, 1:].ravel() for x in per]
        for _ in range(_MAX_ROUNDS):
            c, sa, oa, ta, ea, side_a = ia
            sb, ob, tb, eb = ib[1], ib[2], ib[3], ib[4]
            h = sb - sa
            u = self.best[c.astype(np.intp)]
            need = u - _tol_of(u)
            both = ea.astype(bool) & eb.astype(bool)
            lower_t = np.where(both, np.inf, (ta + tb - h) / 2)
            alive = (np.minimum((oa + ob - h) / 2, lower_t) < need) & (h > TAIL_SPACING_MM)
            if not alive.any():
                return
            c, sa, sb = c[alive].astype(np.intp), sa[alive], sb[alive]
            sm = (sa + sb) / 2
            vm = self._tail_values(c, sm, contact, row, (sb - sa) / 2, None, side_a[alive])
            a_ = [x[alive] for x in ia[2:]]
            b_ = [x[alive] for x in ib[2:]]
            ia = [np.concatenate([c, c]), np.concatenate([sa, sm])] + [
                np.concatenate([x, m]) for x, m in zip(a_, vm, strict=True)
            ]
            ib = [np.concatenate([c, c]), np.concatenate([sm, sb])] + [
                np.concatenate([m, y]) for m, y in zip(vm, b_, strict=True)
            ]

    def _tail_known(
        self,
        pts: np.ndarray,
        k: int,
        at_end: dict[int, tuple[np.ndarray, np.ndarray]],
        end: np.ndarray,
    ) -> dict[int, tuple[np.ndarray, ...]]:
        """What the tail's grid (points ``(M, 3)``, ``k + 1`` per touching configuration, the
        exemption boundary to the arm's end) already has, per touched mesh: unsigned
        distances ``(M,)``, closest points ``(M, 3)`` and sides ``(M,)``, NaN where not known.
        Its first samples are the grid's boundary samples (queried, sides tested, in
        :meth:`_boundary_samples`), its last ones the arm's ends ``end (T, 3)`` (queried for
        the contact points ``at_end``): taken where the points are the same, bit for bit."""
        out: dict[int, tuple[np.ndarray, ...]] = {}
        n = len(pts)
        for j, (d_end, near_end) in at_end.items():
            d, near, side = np.full(n, np.nan), np.full((n, 3), np.nan), np.full(n, np.nan)
            last = np.flatnonzero(np.all(pts[k :: k + 1] == end, axis=1))
            d[last * (k + 1) + k], near[last * (k + 1) + k] = d_end[last], near_end[last]
            raw = self.boundary_raw.get(j)
            if raw is not None and len(raw[0]) == n // (k + 1):
                p_b, d_b, near_b, side_b = raw
                same = np.flatnonzero(np.all(pts[:: k + 1] == p_b, axis=1))
                at = same * (k + 1)
                d[at], near[at], side[at] = d_b[same], near_b[same], side_b[same]
            out[j] = (d, near, side)
        return out

    def _tail_values(
        self,
        cfg: np.ndarray,
        s: np.ndarray,
        contact: dict[int, np.ndarray],
        row: np.ndarray,
        spacing: float | np.ndarray,
        first: np.ndarray | None,
        side_left: np.ndarray | None,
        grid: tuple[np.ndarray, dict[int, tuple[np.ndarray, ...]]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At arc lengths ``s`` of section 3 of configurations ``cfg`` (absorbing the values
        the contact model counts): the clearance to the other keep-outs ``(M,)``, to the
        touched ones ``(M,)`` (exact, mm), whether every touched one is exempt there ``(M,)``
        bool, and the side of the first touched one (+-1).

        Sides: tested where the unsigned distance is within ``spacing`` (to the left
        neighbour), else inherited: ``side_left`` (the left neighbours' sides), or with
        ``first`` (the grid: chains of equal length, ``first`` marks their starts) along the
        chain from its last tested sample. ``grid``: the points ``locate`` gives (computed
        already) and the queries made already at them (:meth:`_tail_known`).
        """
        sec = np.full(len(cfg), 2)
        pts, known = (self.locate(cfg, sec, s), None) if grid is None else grid
        off = float(self.offset[2])
        other = np.full(len(pts), np.inf)
        touched = np.full(len(pts), np.inf)
        counted = np.full(len(pts), np.inf)
        exempt = np.ones(len(pts), dtype=bool)
        side0 = np.ones(len(pts))
        for j, ko in enumerate(self.kos):
            if j not in contact:
                other = np.minimum(other, ko.signed_distance(pts) - off)
                continue
            assert isinstance(ko, MeshKeepOut)
            if known is not None and j in known:  # the queries made already (_tail_known)
                d, near, known_side = (x.copy() for x in known[j])
                todo = np.isnan(d)
                d[todo], near[todo] = ko.unsigned_closest(pts[todo])
            else:
                (d, near), known_side = ko.unsigned_closest(pts), None
            side = _chain_sides(ko, pts, d, spacing, first, side_left, known_side)
            if j == next(iter(contact)):
                side0 = side
            d = d * side
            at = np.linalg.norm(near - contact[j][row[cfg]], axis=1) <= self.conf.contact_reach_mm
            touched = np.minimum(touched, d - off)
            counted = np.minimum(counted, np.where(at, np.inf, d - off))
            exempt &= at
        self.absorb(cfg, sec, np.minimum(other, counted), pts)
        return other, touched, exempt, side0

    def run(self, n: int) -> ClearanceResult:
        """The search from a coarse grid of ``n`` samples per section."""
        iv = self.grid(n)
        for _ in range(_MAX_ROUNDS):
            alive = self.live(iv)
            if not alive.any():
                break
            iv = self.refine(iv[alive])
        else:  # pragma: no cover - the spacing shrinks geometrically; this cannot run out
            raise RuntimeError("clearance refinement did not converge")
        if self.conf.contact_reach_mm is not None and self.exempt > 0 and self.touch.any():
            self.tail()
        # Every interval is now bounded below by best - tol(best), so the true minimum is too.
        best = self.best
        finite = np.isfinite(best)
        tol_max = float(_tol_of(best[finite]).max()) if finite.any() else CLEARANCE_TOL_MM
        return ClearanceResult(best, self.best_sec, self.best_pt, tol_max)


def portable(obj: object) -> object:
    """``obj`` as a worker process should get it (:mod:`hrsa_cam.parallel`): every
    ``trimesh.Trimesh`` in it rebuilt from its vertices and faces alone, and every
    :class:`MeshKeepOut` rebuilt on its rebuilt mesh (empty caches), found in tuples and in the
    fields of frozen dataclasses (a :class:`Confinement`, a ``Job``: its part and keep-outs).
    One rebuilt object per original, so a mesh that the part and a keep-out share stays
    shared (``ko.mesh is job.part`` still holds). What holds no mesh is returned as it is.

    Why: a mesh pickled with the caches trimesh filled while planning comes back with its
    cached R-tree empty (every box query finds nothing), so any trimesh query a worker made on
    it would be wrong. :class:`MeshKeepOut` no longer reads trimesh's tree (it keeps its own,
    rebuilt after pickling), so its values are the parent's either way; this keeps every other
    mesh a worker gets (the job's part) fresh too.
    """
    import dataclasses

    done: dict[int, object] = {}

    def rebuilt(x: object) -> object:
        if id(x) in done:
            return done[id(x)]
        new = x
        if isinstance(x, trimesh.Trimesh):
            new = trimesh.Trimesh(vertices=x.vertices, faces=x.faces, process=False)
        elif type(x) is tuple:
            items = tuple(rebuilt(v) for v in x)
            new = items if any(a is not b for a, b in zip(items, x, strict=True)) else x
        elif dataclasses.is_dataclass(x) and not isinstance(x, type):
            changed = {}
            for f in dataclasses.fields(x):
                v = getattr(x, f.name)
                if f.init and (r := rebuilt(v)) is not v:
                    changed[f.name] = r
            new = dataclasses.replace(x, **changed) if changed else x
        done[id(x)] = new
        return new

    return rebuilt(obj)
