"""Shared vector and rigid-transform math: the one home of these helpers.

Everything here is batched over leading axes and free of the rest of the package, so every
module may import it (it imports nothing of ours). Units are whatever the caller's are; angles
are radians.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "angle_between",
    "frame_from_axis",
    "invert_pose",
    "perp_basis",
    "reference_x",
    "rotation_angle",
    "rotvec",
    "unit_rows",
    "vee",
]

_X = np.array([1.0, 0.0, 0.0])
_Y = np.array([0.0, 1.0, 0.0])


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Unit vectors of ``v (..., 3)`` along its last axis; zero rows stay zero."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def reference_x(z: np.ndarray) -> np.ndarray:
    """The deterministic roll reference for unit axes ``z (..., 3)``: x, or y where ``z`` is
    within about 25 deg of x (``|z_x| >= 0.9``), so that the projection below stays well
    conditioned. Returns ``(..., 3)``."""
    z = np.asarray(z, dtype=float)
    return np.where(np.abs(z[..., :1]) < 0.9, _X, _Y)


def frame_from_axis(
    z: np.ndarray, origin: np.ndarray | None = None, ref: np.ndarray | None = None
) -> np.ndarray:
    """Right-handed frames whose z axis is ``z``: ``(..., 4, 4)``.

    Args:
        z: ``(..., 3)`` axes (normalised here; must be non-zero).
        origin: ``(..., 3)`` origins, or None for zero.
        ref: ``(..., 3)`` x reference, projected off ``z``; default :func:`reference_x`.

    The x axis is ``ref`` made orthogonal to ``z`` and y is ``z x x``, so the roll about ``z``
    is fixed by the rule, never by chance.
    """
    z = unit_rows(np.asarray(z, dtype=float))
    r = reference_x(z) if ref is None else np.asarray(ref, dtype=float)
    x = unit_rows(r - z * np.sum(r * z, axis=-1, keepdims=True))
    T = np.zeros((*z.shape[:-1], 4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = x, np.cross(z, x), z
    if origin is not None:
        T[..., :3, 3] = origin
    T[..., 3, 3] = 1.0
    return T


def perp_basis(d: np.ndarray, angle: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Unit ``u, v (..., 3)`` spanning the plane normal to unit ``d (..., 3)``: ``u`` is the
    :func:`reference_x` projected off ``d`` and turned by ``angle`` (rad) about ``d``;
    ``v = d x u``."""
    F = frame_from_axis(d)
    u = np.cos(angle) * F[..., :3, 0] + np.sin(angle) * F[..., :3, 1]
    return u, np.cross(F[..., :3, 2], u)


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)``."""
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """``(..., 3, 3) -> (..., 3)``: the axial vector of ``S - S^T``, halved."""
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of rotations ``(..., 3, 3)``, robust up to and at pi."""
    s_vec = vee(R)
    s = np.linalg.norm(s_vec, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(s, c)
    out = s_vec / np.sinc(theta / np.pi)[..., None]
    near_pi = c < -0.9
    if np.any(near_pi):
        # sin(theta) is small and loses the axis: take it from the symmetric part instead.
        from scipy.spatial.transform import Rotation

        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors ``(..., 3)``, rad; scale-free and accurate near 0 and pi."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle of ``Ra^T Rb`` for rotations ``(..., 3, 3)``, rad, accurate near 0."""
    D = np.swapaxes(Ra, -1, -2) @ Rb
    s = np.linalg.norm(vee(D), axis=-1)
    c = 0.5 * (np.trace(D, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)
