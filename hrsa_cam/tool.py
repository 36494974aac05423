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

__all__ = ["GOUGE_TOL_MM", "ToolKind", "ToolSolid"]

ToolKind = Literal["ball", "flat", "bull", "probe", "camera"]
_KINDS: tuple[str, ...] = ("ball", "flat", "bull", "probe", "camera")

#: The branch and bound of the curve terms stops when every interval is proved within this of
#: the best (attained) value, mm: a reported margin ``m`` has the true one in ``[m - tol, m]``.
GOUGE_TOL_MM: float = 0.005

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

    def gouge_margin(
        self, frames: np.ndarray, part: MeshKeepOut, tol_mm: float = GOUGE_TOL_MM
    ) -> np.ndarray:
        """Signed distance of the tool's solid from the part per frame, mm.

        Args:
            frames: ``(M, 4, 4)`` tool frames in part coordinates (origin = tip target, z = tool
                axis into the part). part: the part keep-out (``confinement.MeshKeepOut``; any
                object with an exact ``signed_distance`` will do).
            tol_mm: refinement tolerance of the curve terms (see below).

        Returns:
            ``(M,)`` mm: 0 touching, negative = inside the part by that much.

        Bounds: the ball (probe, camera) term ``sdf(centre) - r`` is exact (libigl's exact
        closest-point distance). The shank term is ``min over its axis of sdf - shank radius``
        over the axis from the tip to the end effector, found by a Lipschitz branch and bound
        that certifies the true minimum in ``[value - tol_mm, value]``.
        """
        f = _check_frames(frames)
        m = len(f)
        if m == 0:
            return np.zeros(0)
        out = _sdf(part, f[:, :3, 3]) - self.radius_mm
        return np.minimum(out, self._shank(f, part, tol_mm))

    def _shank(self, f: np.ndarray, part: MeshKeepOut, tol: float) -> np.ndarray:
        """The shank's capsule term per frame, mm (``+inf`` without a shank).

        Its axis runs from ``z = -z0`` back to ``z = -length``; ``z0`` is 0 behind a ball (the
        shank's front half-ball lies inside the tool ball when the shank is no wider), else the
        shank radius, so the capsule's front stays behind the tool's end face.
        """
        rs, L = self.shank_radius_mm, self.length_mm
        z0 = 0.0 if (self.sphere_tip and rs <= self.radius_mm) else rs
        if rs <= 0 or z0 >= L:
            return np.full(len(f), np.inf)
        curve = _LocalCurve(-z0, -L)
        n0 = max(1, math.ceil(curve.speed / 5.0))
        lip = np.full(len(f), curve.speed)
        return _curve_min(part, _Locate(f, curve), len(f), n0, lip, tol) - rs
