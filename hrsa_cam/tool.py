"""The tool's own solid, and its gouge margin against the part.

Tool frame (docs/design.md): origin at the tool-tip target, z along the tool axis, pointing
from the arm INTO the part. In that frame:

- **ball**: a sphere of ``radius_mm`` centred at the origin (for a ball the tip target is the
  ball centre, ``surface + radius * n``).
- **probe**, **camera**: their tip sphere, ``radius_mm`` (0: a point) centred at the origin.
- **flat**: the end disk of ``radius_mm`` in the plane ``z = 0`` (the tip target is the disk
  centre), normal = the tool axis.
- **bull**: the end disk of radius ``radius_mm - corner_radius_mm`` in the plane
  ``z = 0`` and the torus of tube radius ``corner_radius_mm`` around it (its centre circle at
  ``z = -corner_radius_mm``, radius ``radius_mm - corner_radius_mm``); the tip target is the
  disk centre, the lowest point of the tool.
- **shank**: a cylinder of ``shank_radius_mm`` along ``-z`` from the tip back to the end
  effector (``length_mm``; none if 0).

The gouge margin of one frame is ``min`` over the solid of the part's signed distance (negative
inside the part), in the skeleton form of swept spheres: a ball of radius ``r`` around a
skeleton point ``p`` contributes ``sdf(p) - r``. That is the distance of the ball from the part
where it is clear, and minus its overlap depth (how far the ball reaches past the surface along
the surface normal) where it gouges. A gouge is ``margin < -tolerances.gouge_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from .exceptions import InputError, ShapeError

if TYPE_CHECKING:
    from .confinement import MeshKeepOut
    from .job import Job, ToolSpec

__all__ = ["FAR_MM", "GOUGE_TOL_MM", "RING_SPACING_MM", "ToolKind", "ToolSolid"]

ToolKind = Literal["ball", "flat", "bull", "probe", "camera"]
_KINDS: tuple[str, ...] = ("ball", "flat", "bull", "probe", "camera")

#: The branch and bound of the curve terms stops when every interval is proved within this of
#: the best (attained) value, mm: a reported margin ``m`` has the true one in ``[m - tol, m]``.
GOUGE_TOL_MM: float = 0.005

#: Beyond this clearance of the end (the tip's distance minus the end's reach), mm, a flat or
#: bull end reports that certified lower bound instead of refining its exact term.
FAR_MM: float = 2.0

#: Spacing of the rings that sample the shank's front band, mm.
RING_SPACING_MM: float = 0.5

_MAX_ROUNDS = 60


def _sdf(part: MeshKeepOut, pts: np.ndarray) -> np.ndarray:
    """Exact signed distance of ``(K, 3)`` points to the part, mm ``(K,)`` (libigl AABB)."""
    return np.asarray(part.signed_distance(pts), dtype=float).reshape(-1)


def _curve_min(
    part: MeshKeepOut,
    locate: _Locate,
    n_frames: int,
    n0: int,
    lip: np.ndarray,
    tol: float,
) -> np.ndarray:
    """Min over ``t in [0, 1]`` of ``sdf(locate(frame, t))`` per frame, mm ``(M,)``.

    ``locate(frame (K,), t (K,)) -> (K, 3)`` part-coordinate points of a curve whose speed is at
    most ``lip[frame]`` mm per unit ``t``; ``sdf`` is 1-Lipschitz, so on an interval of length
    ``h`` with end values ``fa, fb`` the minimum is at least ``(fa + fb - lip h) / 2``. Intervals
    are halved until every one is proved within ``tol`` of the best attained value, which is
    returned: the true minimum lies in ``[value - tol, value]``.
    """
    frame = np.repeat(np.arange(n_frames), n0 + 1)
    t = np.tile(np.linspace(0.0, 1.0, n0 + 1), n_frames)
    f = _sdf(part, locate(frame, t)).reshape(n_frames, n0 + 1)
    best = f.min(axis=1)
    cfg = np.repeat(np.arange(n_frames), n0)
    ta = np.tile(np.linspace(0.0, 1.0, n0 + 1)[:-1], n_frames)
    tb = ta + 1.0 / n0
    fa, fb = f[:, :-1].ravel(), f[:, 1:].ravel()
    for _ in range(_MAX_ROUNDS):
        lower = (fa + fb - lip[cfg] * (tb - ta)) / 2
        alive = lower < best[cfg] - tol
        if not alive.any():
            return best
        cfg, ta, tb, fa, fb = cfg[alive], ta[alive], tb[alive], fa[alive], fb[alive]
        tm = (ta + tb) / 2
        fm = _sdf(part, locate(cfg, tm))
        np.minimum.at(best, cfg, fm)
        cfg = np.concatenate([cfg, cfg])
        ta, tb = np.concatenate([ta, tm]), np.concatenate([tm, tb])
        fa, fb = np.concatenate([fa, fm]), np.concatenate([fm, fb])
    raise RuntimeError("internal error: gouge refinement did not converge")  # pragma: no cover


class _Locate:
    """Points of a curve fixed in the tool frame, ``c(t)`` local ``(K, 3)``, mapped by frames."""

    def __init__(self, frames: np.ndarray, local: _LocalCurve) -> None:
        self.R = frames[:, :3, :3]
        self.o = frames[:, :3, 3]
        self.local = local

    def __call__(self, frame: np.ndarray, t: np.ndarray) -> np.ndarray:
        loc = self.local(t)
        return np.einsum("kij,kj->ki", self.R[frame], loc) + self.o[frame]


class _LocalCurve:
    """A segment ``z0 -> z1`` on the tool axis, or a circle of ``radius`` at height ``z0``."""

    def __init__(self, z0: float, z1: float = 0.0, radius: float = 0.0) -> None:
        self.z0, self.z1, self.radius = z0, z1, radius

    def __call__(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros((len(t), 3))
        if self.radius > 0:
            a = 2 * np.pi * t
            out[:, 0], out[:, 1] = self.radius * np.cos(a), self.radius * np.sin(a)
            out[:, 2] = self.z0
        else:
            out[:, 2] = self.z0 + (self.z1 - self.z0) * t
        return out

    @property
    def speed(self) -> float:
        """mm per unit parameter."""
        return 2 * np.pi * self.radius if self.radius > 0 else abs(self.z1 - self.z0)


def _check_frames(frames: np.ndarray) -> np.ndarray:
    f = np.asarray(frames, dtype=float)
    if f.ndim != 3 or f.shape[1:] != (4, 4):
        raise ShapeError(f"expected shape (M, 4, 4), got {f.shape}", where="frames")
    if not np.all(np.isfinite(f)):
        raise InputError("must be finite, found NaN or inf", where="frames")
    return f


@dataclass(frozen=True)
class ToolSolid:
    """The solid of the tool on the end effector, in the tool frame (see the module text).

    Attributes:
        kind: "ball", "flat", "bull", "probe" or "camera".
        radius_mm: the tool radius, mm (ball, probe and camera: the tip sphere; flat and bull:
            the end's outer radius).
        corner_radius_mm: bull end's corner radius, mm (0 for the others).
        shank_radius_mm: radius of the shank cylinder, mm (0: no shank).
        length_mm: from the tip back along the axis to the end effector, mm (the shank's length).
    """

    kind: ToolKind = "ball"
    radius_mm: float = 0.0
    corner_radius_mm: float = 0.0
    shank_radius_mm: float = 0.0
    length_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise InputError(
                f"expected one of {', '.join(_KINDS)}, got {self.kind!r}", where="kind"
            )
        for name in ("radius_mm", "corner_radius_mm", "shank_radius_mm", "length_mm"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise InputError(f"expected a finite value >= 0 mm, got {v!r}", where=name)
            object.__setattr__(self, name, v)
        if self.kind == "bull" and self.corner_radius_mm > self.radius_mm:
            raise InputError(
                f"corner radius {self.corner_radius_mm} mm exceeds the tool radius "
                f"{self.radius_mm} mm",
                where="corner_radius_mm",
            )

    @classmethod
    def from_spec(
        cls,
        spec: ToolSpec,
        tool_frame: np.ndarray | None = None,
        shank_radius_mm: float | None = None,
    ) -> ToolSolid:
        """From a job's ``robot.tool`` spec and its ``(4, 4)`` tool frame in the end-effector
        frame (``Robot.tool``): the shank length is the end effector's distance behind the tip
        along the axis, ``max(0, axis . offset)``. Shank radius: the spec's
        ``shank_radius_mm`` if it has one, else the tool radius."""
        length = 0.0
        if tool_frame is not None:
            T = np.asarray(tool_frame, dtype=float)
            length = max(0.0, float(T[:3, 2] @ T[:3, 3]))
        r = float(spec.radius_mm)
        rs = getattr(spec, "shank_radius_mm", None) if shank_radius_mm is None else shank_radius_mm
        return cls(
            kind=spec.type,
            radius_mm=r,
            corner_radius_mm=float(getattr(spec, "corner_radius_mm", 0.0) or 0.0),
            shank_radius_mm=r if rs is None else float(rs),
            length_mm=length,
        )

    @classmethod
    def from_job(cls, job: Job) -> ToolSolid:
        """The tool of a loaded :class:`hrsa_cam.job.Job`."""
        return cls.from_spec(job.spec.robot.tool, job.robot.tool)

    @property
    def sphere_tip(self) -> bool:
        """True for the tools whose tip is a sphere about the tip target (ball, probe, camera)."""
        return self.kind in ("ball", "probe", "camera")

    @property
    def end_reach_mm(self) -> float:
        """Farthest point of the tool's end (its sphere, disk or torus) from the tip target, mm."""
        return self.radius_mm + (self.corner_radius_mm if self.kind == "bull" else 0.0)

    @property
    def bound_mm(self) -> float:
        """How far below a reported margin the true one may be, mm, with the default tolerance:
        the branch and bound's :data:`GOUGE_TOL_MM`, plus half the ring spacing where the
        shank's front band is sampled by rings (see :meth:`gouge_margin`)."""
        rings = self._rings()
        return GOUGE_TOL_MM + (0.5 * float(np.diff(rings).max()) if len(rings) > 1 else 0.0)

    def tip_offset(self, normals: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """How far along the outward normal the tip target lies above the surface point, mm
        ``(N,)``, so that the solid touches the surface's tangent plane there.

        ``normals, axes``: ``(N, 3)`` unit outward normals and tool axes (into the part). Ball,
        probe, camera: the radius (the target is the sphere's centre). Flat: the lowest rim
        point, ``r sin(theta)`` with ``theta`` the angle of the axis from ``-n``. Bull: the
        lowest torus point, ``rc + (r - rc) sin(theta) - rc cos(theta)``.
        """
        n = np.asarray(normals, dtype=float)
        a = np.asarray(axes, dtype=float)
        if self.sphere_tip:
            return np.full(len(n), self.radius_mm)
        cos_t = np.clip(-np.einsum("ij,ij->i", n, a), -1.0, 1.0)
        sin_t = np.sqrt(1.0 - cos_t**2)
        rc = self.corner_radius_mm if self.kind == "bull" else 0.0
        return rc + (self.radius_mm - rc) * sin_t - rc * cos_t

    def gouge_margin(
        self, frames: np.ndarray, part: MeshKeepOut, tol_mm: float = GOUGE_TOL_MM
    ) -> np.ndarray:
        """Signed distance of the tool's solid from the part per frame, mm.

        Args:
            frames: ``(M, 4, 4)`` tool frames in part coordinates (origin = tip target, z = tool
                axis into the part). part: the part keep-out (``confinement.MeshKeepOut``).
            tol_mm: the branch and bound's tolerance (below).

        Returns:
            ``(M,)`` mm: 0 touching, negative = inside the part by that much (see the module).

        Bounds (``m`` reported, ``t`` true, ``tol = tol_mm``):

        - ball, probe, camera: ``sdf(centre) - r``, exact (libigl's closest points).
        - flat rim, bull torus (its centre circle, minus the corner radius), shank (a capsule
          on the axis from one shank radius behind the end to the end effector): certified by a
          Lipschitz branch and bound over the curve, ``t in [m - tol, m]``.
        - the end face (flat: the disk; bull: the disk inside the torus): where it is clear, its
          distance from the part is the rim's or the height of a part vertex above the face
          (exact: a closest pair with the face's interior ends at a vertex); a part vertex
          behind the face within the face's radius and ``max(length, 2 r)`` of it is a gouge
          as deep as the vertex lies behind the face (how far the tool must back off).
        - the shank's front band (between the end and the capsule): rings every <= 0.5 mm,
          each certified; between them ``t >= m - tol - spacing / 2`` (:attr:`bound_mm`).
        - where the end is clear by more than ``FAR_MM`` (the tip's distance minus the end's
          reach), that lower bound is reported instead of the exact end term.

        A part feature wholly inside the tool (touching neither its surface nor a ring) is not
        seen; a part wholly swallowed is below the tool's resolution of interest.
        """
        f = _check_frames(frames)
        if len(f) == 0:
            return np.zeros(0)
        tip = _sdf(part, f[:, :3, 3])
        out = tip - self.radius_mm if self.sphere_tip else self._end(f, part, tip, tol_mm)
        out = np.minimum(out, self._band(f, part, tol_mm))
        return np.minimum(out, self._shank(f, part, tol_mm))

    def _end(self, f: np.ndarray, part: MeshKeepOut, tip: np.ndarray, tol: float) -> np.ndarray:
        """The flat or bull end's term per frame, mm (see :meth:`gouge_margin`)."""
        out = tip - self.end_reach_mm  # every end point is within its reach of the tip
        near = np.flatnonzero(out < FAR_MM)
        if len(near) == 0:
            return out
        fn = f[near]
        rc = self.corner_radius_mm if self.kind == "bull" else 0.0
        a = self.radius_mm - rc
        circle = _LocalCurve(-rc, -rc, a)
        n0 = max(4, math.ceil(circle.speed / 1.0))
        lip = np.full(len(fn), circle.speed)
        edge = _curve_min(part, _Locate(fn, circle), len(fn), n0, lip, tol) - rc
        face = self._face(fn, part, a, np.maximum(edge, 0.0))
        out[near] = np.minimum(edge, face)
        return out

    def _face(self, f: np.ndarray, part: MeshKeepOut, a: float, cap: np.ndarray) -> np.ndarray:
        """Signed height of the part vertices over the end disk of radius ``a`` (plane
        ``z = 0``), per frame: the least ``z`` of a vertex with ``rho <= a`` and ``-depth <= z
        <= cap`` (``+inf`` if none), mm."""
        depth = max(self.length_mm, 2.0 * self.radius_mm)
        z_mid = (cap - depth) / 2
        half = (cap + depth) / 2
        centre = f[:, :3, 3] + z_mid[:, None] * f[:, :3, 2]
        owner, v = part.vertices_near(centre, np.hypot(a, half) + 1e-9)
        out = np.full(len(f), np.inf)
        if len(owner) == 0:
            return out
        local = np.einsum("pji,pj->pi", f[owner, :3, :3], v - f[owner, :3, 3])
        rho = np.hypot(local[:, 0], local[:, 1])
        z = local[:, 2]
        ok = (rho <= a) & (z >= -depth) & (z <= cap[owner])
        np.minimum.at(out, owner[ok], z[ok])
        return out

    def _shank_start(self) -> float:
        """Where the shank cylinder begins behind the tip, mm: behind a bull's torus, at the
        tip plane of a flat end and of a sphere."""
        return self.corner_radius_mm if self.kind == "bull" else 0.0

    def _rings(self) -> np.ndarray:
        """Heights ``-z`` (mm behind the tip) of the rings sampling the shank's front band,
        from its start to where the capsule covers it (none behind a sphere no narrower)."""
        rs, L = self.shank_radius_mm, self.length_mm
        if rs <= 0 or L <= 0 or (self.sphere_tip and rs <= self.radius_mm):
            return np.zeros(0)
        z0 = self._shank_start()
        z1 = min(z0 + rs, L)
        if z1 <= z0:
            return np.zeros(0)
        k = max(1, math.ceil((z1 - z0) / RING_SPACING_MM))
        rings = np.linspace(z0, z1, k + 1)
        if self.kind == "flat" and rs == self.radius_mm:
            rings = rings[1:]  # the first ring is the rim, already in the end term
        return rings

    def _band(self, f: np.ndarray, part: MeshKeepOut, tol: float) -> np.ndarray:
        """The rings of the shank's front band, each certified, mm per frame (+inf: none)."""
        out = np.full(len(f), np.inf)
        for zb in self._rings():
            ring = _LocalCurve(-float(zb), -float(zb), self.shank_radius_mm)
            n0 = max(4, math.ceil(ring.speed / 1.0))
            lip = np.full(len(f), ring.speed)
            out = np.minimum(out, _curve_min(part, _Locate(f, ring), len(f), n0, lip, tol))
        return out

    def _shank(self, f: np.ndarray, part: MeshKeepOut, tol: float) -> np.ndarray:
        """The shank's capsule term per frame, mm (``+inf`` without a shank).

        Its axis runs from ``z = -z0`` back to ``z = -length``; ``z0`` is 0 behind a sphere (the
        shank's front half-ball lies inside the tool's sphere when the shank is no wider), else
        one shank radius behind the shank's start, so the capsule's front stays inside the
        cylinder (the band in front of it is sampled by rings).
        """
        rs, L = self.shank_radius_mm, self.length_mm
        z0 = 0.0 if (self.sphere_tip and rs <= self.radius_mm) else self._shank_start() + rs
        if rs <= 0 or z0 >= L:
            return np.full(len(f), np.inf)
        curve = _LocalCurve(-z0, -L)
        n0 = max(1, math.ceil(curve.speed / 5.0))
        lip = np.full(len(f), curve.speed)
        return _curve_min(part, _Locate(f, curve), len(f), n0, lip, tol) - rs
