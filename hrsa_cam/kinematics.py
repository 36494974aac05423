"""Forward kinematics of stage 4: three constant-curvature sections, six joints.

Conventions (the paper's, Secs. 2-3):

- ``q``: ``(..., 6)`` joint vectors ``(qd1, qb1, qd2, qb2, qd3, qb3)`` in rad. ``qd`` is the
  direction of the bend, ``qb`` the bend angle of a section.
- Section ``k`` is an arc of fixed length ``S_k`` (mm) and radius ``r = S / qb`` (Eq. 7).
  Its transform is ``Rz(qd) . bend about y by qb . Rz(-qd)`` (Eq. 6): no twist.
- ``forward`` is Eq. 17: the tip of section 3 (the end-effector frame) in the stage-4 base
  frame (frame 18 of the paper).
- The bending vector of a section is ``(u, v) = qb (cos qd, sin qd)``. The section transform is
  an analytic function of ``(u, v)`` everywhere, the straight section included, and the
  ``|qb| <= pi/2`` limit is the disc ``u^2 + v^2 <= (pi/2)^2``. A bending-vector array ``w`` is
  ``(..., 6)`` ordered ``(u1, v1, u2, v2, u3, v3)``.

Numerics: the literal Eqs. 3-5 translate by ``r`` and then by ``-r cos qb``, which cancel
catastrophically for tiny bends (docs/model-notes.md#stable-forward). Everything here is
evaluated in the stable forms ``r (1 - cos qb) = S qb h(qb)`` and ``r sin qb = S g(qb)`` with
``g(x) = sin(x)/x`` and ``h(x) = (1 - cos x)/x^2``, both even and analytic, so there is no
``qb == 0`` branch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from .constants import DEFAULT_LENGTHS_MM
from .exceptions import InputError, NonFiniteError, ShapeError

ArrayLike = np.typing.ArrayLike

__all__ = [
    "Backbone",
    "TendonLayout",
    "backbone",
    "bending_jacobian",
    "check_joints",
    "check_lengths",
    "cross3",
    "forward",
    "forward_bending",
    "frames",
    "from_bending_vector",
    "jacobian",
    "section_bending_transform",
    "section_transform",
    "section_transforms",
    "tendon_displacements",
    "to_bending_vector",
]


# --------------------------------------------------------------------------- validation


def _finite(a: np.ndarray, name: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise NonFiniteError(f"must be finite, found NaN or inf in {a.size} values", where=name)
    return a


def check_lengths(lengths: ArrayLike) -> np.ndarray:
    """Validate section lengths: 3 finite values > 0, mm. Returns a ``(3,)`` float array."""
    try:
        arr = np.asarray(lengths, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected 3 numbers in mm, got {lengths!r}", where="lengths") from exc
    if arr.shape != (3,):
        raise ShapeError(f"expected 3 section lengths, got shape {arr.shape}", where="lengths")
    _finite(arr, "lengths")
    if np.any(arr <= 0):
        raise InputError(
            f"every section length must be > 0 mm, got {arr.tolist()}", where="lengths"
        )
    return arr


def check_joints(q: ArrayLike, name: str = "q") -> np.ndarray:
    """Validate a ``(..., 6)`` joint (or bending-vector) array: float, finite, last axis 6."""
    try:
        arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected numbers, got {type(q).__name__}", where=name) from exc
    if arr.ndim == 0 or arr.shape[-1] != 6:
        raise ShapeError(f"expected shape (..., 6), got {arr.shape}", where=name)
    return _finite(arr, name)


# --------------------------------------------------------------------------- stable scalars

# Taylor coefficients in x^2 of the even analytic functions used below, for |x| < 1, where the
# closed forms lose digits to cancellation. Twelve terms reach below 1e-17 relative at |x| = 1.
_N_TERMS = 12
_fact = np.array([float(np.prod(np.arange(1, n + 1))) for n in range(2 * _N_TERMS + 6)])
_sgn = (-1.0) ** np.arange(_N_TERMS)
# h(x) = (1 - cos x)/x^2 = sum (-1)^n x^2n / (2n+2)!
# m(x) = (x - sin x)/x^3 = sum (-1)^n x^2n / (2n+3)!
# hp(x) = h'(x)/x = sum_{n>=1} (-1)^n 2n x^(2n-2) / (2n+2)!
# gp(x) = g'(x)/x = sum_{n>=1} (-1)^n 2n x^(2n-2) / (2n+1)!
_C_M = _sgn / _fact[2 * np.arange(_N_TERMS) + 3]
_n1 = np.arange(1, _N_TERMS + 1)
_C_HP = -_sgn * 2 * _n1 / _fact[2 * _n1 + 2]
_C_GP = -_sgn * 2 * _n1 / _fact[2 * _n1 + 1]
_SERIES_BELOW = 1.0


def _g(x: np.ndarray) -> np.ndarray:
    """sin(x)/x, accurate to rounding everywhere (numpy's sinc is stable at 0)."""
    return np.sinc(x / np.pi)


def _h(x: np.ndarray) -> np.ndarray:
    """(1 - cos x)/x^2 = sinc(x/2)^2 / 2, accurate to rounding everywhere."""
    return 0.5 * np.sinc(x / (2 * np.pi)) ** 2


_C_M_HP_GP = np.stack([_C_M, _C_HP, _C_GP])[:, ::-1]  # (3, terms), highest power first


def _m_hp_gp(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``m(x) = (x - sin x)/x^3``, ``hp(x) = h'(x)/x = (x sin x - 2 (1 - cos x))/x^4`` and
    ``gp(x) = g'(x)/x = (x cos x - sin x)/x^3``: the closed forms, or the even series in
    ``x^2`` where ``|x| < 1`` (where they lose digits to cancellation). Together, with the
    shared sine and the three series in one Horner pass: the Jacobian needs all three at every
    iteration of the IK."""
    x = np.abs(x)
    small = x < _SERIES_BELOW
    t = np.where(small, 1.0, x)
    with np.errstate(all="ignore"):
        sin = np.sin(t)
        big = (
            (t - sin) / t**3,
            (t * sin - 4 * np.sin(t / 2) ** 2) / t**4,
            (t * np.cos(t) - sin) / t**3,
        )
    x2 = x * x
    series = np.zeros((3, *x2.shape))
    for c in _C_M_HP_GP.T:
        series = series * x2 + c.reshape(3, *([1] * x2.ndim))
    m, hp, gp = (np.where(small, series[i], big[i]) for i in range(3))
    return m, hp, gp


# --------------------------------------------------------------------------- bending vector


def to_bending_vector(q: ArrayLike) -> np.ndarray:
    """Joint angles to bending vectors: ``(..., 6)`` -> ``(..., 6)`` as ``(u1, v1, ...)``, rad.

    ``(u, v) = qb (cos qd, sin qd)`` per section. ``(qd, qb)`` and ``(qd + pi, -qb)`` map to the
    same vector, as they are the same arc.
    """
    q = check_joints(q)
    qd, qb = q[..., 0::2], q[..., 1::2]
    w = np.empty_like(q)
    w[..., 0::2] = qb * np.cos(qd)
    w[..., 1::2] = qb * np.sin(qd)
    return w


def from_bending_vector(w: ArrayLike, reference: ArrayLike | None = None) -> np.ndarray:
    """Bending vectors to joint angles folded into ``qd, qb`` in ``[-pi/2, pi/2]``.

    Args:
        w: ``(..., 6)`` bending vectors ``(u1, v1, u2, v2, u3, v3)``, rad.
        reference: optional ``(..., 6)`` joints. Where the answer is ambiguous (a straight
            section, any ``qd``; or ``qd`` on the ``+-pi/2`` edge, either sign) the choice nearest
            the reference is taken, so that a path through those points shows no jump of ``qd``.

    Returns:
        ``(..., 6)`` joints ``(qd1, qb1, ...)``, rad. ``|qb|`` equals the vector's norm.
    """
    w = check_joints(w, "w")
    u, v = w[..., 0::2], w[..., 1::2]
    theta = np.hypot(u, v)
    qd = np.arctan2(v, u)
    # Fold (qd, qb) with qd outside [-pi/2, pi/2] to (qd -+ pi, -qb): the same arc.
    flip = np.abs(qd) > np.pi / 2
    qd = np.where(flip, qd - np.copysign(np.pi, qd), qd)
    qb = np.where(flip, -theta, theta)
    if reference is not None:
        ref = check_joints(reference, "reference")
        ref_qd, ref_qb = (
            np.broadcast_to(ref[..., 0::2], qd.shape),
            np.broadcast_to(ref[..., 1::2], qd.shape),
        )
        straight = theta == 0.0
        qd = np.where(straight, ref_qd, qd)
        # On the edge, (pi/2, b) and (-pi/2, -b) are the same arc: keep the reference's side.
        edge = np.isclose(np.abs(qd), np.pi / 2, rtol=0.0, atol=1e-12) & ~straight
        other = (np.abs(ref_qd + qd) < np.abs(ref_qd - qd)) & edge
        qd = np.where(other, -qd, qd)
        qb = np.where(other, -qb, qb)
        qb = np.where(straight, 0.0 * ref_qb, qb)
    out = np.empty_like(w)
    out[..., 0::2] = qd
    out[..., 1::2] = qb
    return out


# --------------------------------------------------------------------------- section transforms


def section_bending_transform(u: ArrayLike, v: ArrayLike, length: ArrayLike) -> np.ndarray:
    """Transform of one section from its bending vector: ``(...) -> (..., 4, 4)``.

    ``u, v`` in rad, ``length`` in mm, broadcast together. Rotation: Rodrigues about the axis
    ``(-v, u, 0)`` by ``theta = |(u, v)|``. Tip: ``S (h u, h v, g)``.
    """
    u, v, length = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (u, v, length)))
    theta = np.hypot(u, v)
    g, h = _g(theta), _h(theta)
    T = np.zeros((*u.shape, 4, 4))
    T[..., 0, 0] = 1.0 - h * u * u
    T[..., 0, 1] = T[..., 1, 0] = -h * u * v
    T[..., 1, 1] = 1.0 - h * v * v
    T[..., 0, 2] = g * u
    T[..., 1, 2] = g * v
    T[..., 2, 0] = -g * u
    T[..., 2, 1] = -g * v
    T[..., 2, 2] = np.cos(theta)
    T[..., 0, 3] = length * h * u
    T[..., 1, 3] = length * h * v
    T[..., 2, 3] = length * g
    T[..., 3, 3] = 1.0
    return T


def section_transform(qd: ArrayLike, qb: ArrayLike, length: ArrayLike) -> np.ndarray:
    """Eq. 6, ``T1 T2 T3`` of one section, in stable form: ``(...) -> (..., 4, 4)``.

    Args:
        qd: direction angle, rad. qb: bend angle, rad. length: arc length ``S``, mm.
    """
    qd, qb = np.asarray(qd, dtype=float), np.asarray(qb, dtype=float)
    return section_bending_transform(qb * np.cos(qd), qb * np.sin(qd), length)


def _sections(w: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(..., 6) bending vectors -> (..., 3, 4, 4) section transforms."""
    return section_bending_transform(w[..., 0::2], w[..., 1::2], lengths)


def forward_bending(w: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM) -> np.ndarray:
    """Eq. 17 in bending-vector coordinates: ``(..., 6) -> (..., 4, 4)``, mm."""
    w = check_joints(w, "w")
    T = _sections(w, check_lengths(lengths))
    return T[..., 0, :, :] @ T[..., 1, :, :] @ T[..., 2, :, :]


def forward(q: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM) -> np.ndarray:
    """Eq. 17: the section-3 tip relative to the stage-4 base.

    Args:
        q: ``(..., 6)`` joints ``(qd1, qb1, qd2, qb2, qd3, qb3)``, rad. A ``(6,)`` gives ``(4, 4)``.
        lengths: three arc lengths, mm.

    Returns:
        ``(..., 4, 4)`` homogeneous poses, translation in mm.
    """
    return forward_bending(to_bending_vector(q), lengths)


def frames(q: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM) -> np.ndarray:
    """The nine frames ``T_1^0 ... T_9^0`` of Eqs. 8-16: ``(..., 6) -> (..., 9, 4, 4)``.

    For section ``k`` (frames ``3k-2, 3k-1, 3k``):

    - ``T_{3k-2}``: after ``T1`` (Eq. 3), at the centre of curvature ``r (cos qd, sin qd, 0)`` of
      the section's base, as the paper defines it (``r = S/qb``; the paper's ``r = 0`` at
      ``qb = 0``). It runs off to infinity as ``qb -> 0`` (inf or NaN once ``S/qb`` overflows,
      below about 1e-306 rad): that is the model's, used only by the paper's Jacobian.
    - ``T_{3k-1}``: after ``T1 T2``, at the section tip, rotated by ``Rz(qd) Ry(qb)``.
    - ``T_{3k}``: the section tip frame. ``T_9`` equals :func:`forward`.

    Tips are computed in the stable form, so frames ``3k-1, 3k`` are exact for every bend.
    """
    q = check_joints(q)
    lengths = check_lengths(lengths)
    qd, qb = q[..., 0::2], q[..., 1::2]
    sections = section_transform(qd, qb, lengths)  # (..., 3, 4, 4)
    c, s = np.cos(qd), np.sin(qd)
    with np.errstate(divide="ignore", over="ignore"):
        r = np.where(qb == 0.0, 0.0, lengths / np.where(qb == 0.0, 1.0, qb))
    t1 = np.zeros(sections.shape)
    t1[..., 0, 0] = t1[..., 1, 1] = c
    t1[..., 0, 1], t1[..., 1, 0] = -s, s
    t1[..., 2, 2] = t1[..., 3, 3] = 1.0
    t1[..., 0, 3], t1[..., 1, 3] = r * c, r * s
    t12 = sections.copy()
    # Rz(qd) Ry(qb) = (Rz(qd) Ry(qb) Rz(-qd)) Rz(qd)
    rz = np.zeros((*sections.shape[:-2], 3, 3))
    rz[..., 0, 0] = rz[..., 1, 1] = c
    rz[..., 0, 1], rz[..., 1, 0] = -s, s
    rz[..., 2, 2] = 1.0
    t12[..., :3, :3] = sections[..., :3, :3] @ rz
    out = np.empty((*q.shape[:-1], 9, 4, 4))
    base = np.broadcast_to(np.eye(4), (*q.shape[:-1], 4, 4))
    for k in range(3):
        with np.errstate(invalid="ignore", over="ignore"):  # centre at infinity: r overflowed
            out[..., 3 * k, :, :] = base @ t1[..., k, :, :]
        out[..., 3 * k + 1, :, :] = base @ t12[..., k, :, :]
        base = base @ sections[..., k, :, :]
        out[..., 3 * k + 2, :, :] = base
    return out


# --------------------------------------------------------------------------- Jacobians


def _section_derivatives(w: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local derivatives of each section w.r.t. its (u, v).

    Returns ``(omega, dp)``: ``(..., 3, 2, 3)`` each; ``omega[..., k, j]`` is the angular
    velocity (in the section's base frame) per unit of coordinate ``j`` (u or v), ``dp`` the
    velocity of the section tip.
    """
    u, v = w[..., 0::2], w[..., 1::2]
    theta = np.hypot(u, v)
    h = _h(theta)
    m, hp, gp = _m_hp_gp(theta)
    omega = np.empty((*u.shape, 2, 3))
    omega[..., 0, 0] = -m * u * v
    omega[..., 0, 1] = 1.0 - m * v * v
    omega[..., 0, 2] = -h * v
    omega[..., 1, 0] = -1.0 + m * u * u
    omega[..., 1, 1] = m * u * v
    omega[..., 1, 2] = h * u
    dp = np.empty_like(omega)
    dp[..., 0, 0] = h + hp * u * u
    dp[..., 0, 1] = hp * u * v
    dp[..., 0, 2] = gp * u
    dp[..., 1, 0] = hp * u * v
    dp[..., 1, 1] = h + hp * v * v
    dp[..., 1, 2] = gp * v
    dp *= lengths[:, None, None]
    return omega, dp


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of 3-vectors along the last axis, broadcast: ``(..., 3)``. numpy's own formula
    (each component a difference of two rounded products, so the same bits as ``np.cross``)
    without its axis handling, which costs more than the products on the small batches of
    the IK's iterations."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def section_transforms(w: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM) -> np.ndarray:
    """The three section transforms of bending vectors: ``(..., 6) -> (..., 3, 4, 4)``; their
    product is :func:`forward_bending`, and :func:`bending_jacobian` takes them to skip
    computing them again."""
    return _sections(check_joints(w, "w"), check_lengths(lengths))


def bending_jacobian(
    w: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM, sections: np.ndarray | None = None
) -> np.ndarray:
    """Exact Jacobian w.r.t. the bending vector: ``(..., 6) -> (..., 6, 6)``.

    Rows ``(vx, vy, vz, wx, wy, wz)`` in the base frame: the velocity of the tip point (mm per
    rad) and the angular velocity. Columns ``(u1, v1, u2, v2, u3, v3)``. Smooth everywhere,
    including straight sections. ``sections``: :func:`section_transforms` of ``w``, if known.
    """
    w = check_joints(w, "w")
    lengths = check_lengths(lengths)
    T = _sections(w, lengths) if sections is None else sections
    omega, dp = _section_derivatives(w, lengths)
    batch = w.shape[:-1]
    eye = np.broadcast_to(np.eye(4), (*batch, 4, 4))
    prefix = [eye, T[..., 0, :, :], T[..., 0, :, :] @ T[..., 1, :, :]]
    t23 = T[..., 1, :, :] @ T[..., 2, :, :]
    # Tip position relative to each section's tip, in that tip's frame.
    tail = [t23[..., :3, 3], T[..., 2, :3, 3], np.zeros((*batch, 3))]
    J = np.empty((*batch, 6, 6))
    for k in range(3):
        Rk = T[..., k, :3, :3]
        lever = np.einsum("...ij,...j->...i", Rk, tail[k])[..., None, :]  # (..., 1, 3)
        v_loc = cross3(omega[..., k, :, :], lever) + dp[..., k, :, :]  # (..., 2, 3)
        AR = prefix[k][..., :3, :3]
        J[..., :3, 2 * k : 2 * k + 2] = AR @ np.swapaxes(v_loc, -1, -2)
        J[..., 3:, 2 * k : 2 * k + 2] = AR @ np.swapaxes(omega[..., k, :, :], -1, -2)
    return J


def _bending_chain(q: np.ndarray) -> np.ndarray:
    """d(u, v)/d(qd, qb) per section, ``(..., 6, 6)`` block-diagonal."""
    qd, qb = q[..., 0::2], q[..., 1::2]
    c, s = np.cos(qd), np.sin(qd)
    D = np.zeros((*q.shape[:-1], 6, 6))
    for k in range(3):
        i = 2 * k
        D[..., i, i] = -qb[..., k] * s[..., k]
        D[..., i, i + 1] = c[..., k]
        D[..., i + 1, i] = qb[..., k] * c[..., k]
        D[..., i + 1, i + 1] = s[..., k]
    return D


def _paper_jacobian(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Eqs. 40-51 taken literally, with ``a_k`` the z axis of ``T_k^0``
    (docs/model-notes.md#equation-errata and #paper-jacobian)."""
    F = frames(q, lengths)
    P = F[..., 8, :3, 3]
    J = np.empty((*q.shape[:-1], 6, 6))
    for k in range(3):
        c1, c2 = F[..., 3 * k, :, :], F[..., 3 * k + 1, :, :]
        lever = P - c1[..., :3, 3]
        a = c1[..., :3, 2] - c2[..., :3, 2]
        o = c2[..., :3, 1]
        J[..., :3, 2 * k] = np.cross(a, lever)
        J[..., 3:, 2 * k] = a
        J[..., :3, 2 * k + 1] = np.cross(o, lever)
        J[..., 3:, 2 * k + 1] = o
    return J


def _literal_forward(q: np.ndarray, lengths: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Eq. 17 with Eqs. 3-5 literally, for given radii (held constant). Complex-safe."""
    sections = []
    for k in range(3):
        qd, qb, r = q[..., 2 * k], q[..., 2 * k + 1], radii[..., k]
        b = np.where(r == 0, lengths[k], 0.0)
        c, s, C, S = np.cos(qd), np.sin(qd), np.cos(qb), np.sin(qb)
        z, o = np.zeros_like(c), np.ones_like(c)
        t1 = np.stack([c, -s, z, r * c, s, c, z, r * s, z, z, o, z, z, z, z, o], -1)
        t2 = np.stack([C, z, S, -r * C, z, o, z, z, -S, z, C, r * S + b, z, z, z, o], -1)
        t3 = np.stack([c, s, z, z, -s, c, z, z, z, z, o, z, z, z, z, o], -1)
        sections.append(
            t1.reshape(*c.shape, 4, 4) @ t2.reshape(*c.shape, 4, 4) @ t3.reshape(*c.shape, 4, 4)
        )
    return sections[0] @ sections[1] @ sections[2]


def _fixed_radius_jacobian(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Derivative of the literal model with each radius held at its current value.

    This is the "analytical" model of Table II. Taken by complex step (exact to rounding).
    """
    qb = q[..., 1::2]
    with np.errstate(divide="ignore"):
        radii = np.where(qb == 0.0, 0.0, lengths / np.where(qb == 0.0, 1.0, qb))
    T0 = _literal_forward(q, lengths, radii)
    R0 = T0[..., :3, :3]
    step = 1e-30
    J = np.empty((*q.shape[:-1], 6, 6))
    for j in range(6):
        qc = q.astype(complex)
        qc[..., j] += 1j * step
        dT = _literal_forward(qc, lengths, radii).imag / step
        J[..., :3, j] = dT[..., :3, 3]
        W = dT[..., :3, :3] @ np.swapaxes(R0, -1, -2)
        J[..., 3:, j] = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
    return J


JacobianMethod = Literal["exact", "paper", "fixed_radius"]


def jacobian(
    q: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM, method: JacobianMethod = "exact"
) -> np.ndarray:
    """Jacobian of the tip w.r.t. the joints: ``(..., 6) -> (..., 6, 6)``.

    Rows ``(vx, vy, vz, wx, wy, wz)`` in the base frame (tip-point velocity in mm/rad, angular
    velocity), columns in joint order.

    Args:
        method: ``"exact"``: the true derivative of the inextensible model (arc length fixed).
            ``"paper"``: Eqs. 40-51 literally; its bend columns hold ``r`` constant and grow like
            ``1/qb`` near straight sections. ``"fixed_radius"``: the derivative of the literal
            model with ``r`` held constant, which is what Table II compares the paper against.
    """
    q = check_joints(q)
    lengths = check_lengths(lengths)
    if method == "exact":
        return bending_jacobian(to_bending_vector(q), lengths) @ _bending_chain(q)
    if method == "paper":
        return _paper_jacobian(q, lengths)
    if method == "fixed_radius":
        return _fixed_radius_jacobian(q, lengths)
    raise InputError(f"expected 'exact', 'paper' or 'fixed_radius', got {method!r}", where="method")


# --------------------------------------------------------------------------- backbone


class Backbone(NamedTuple):
    """Points along the three arcs. ``points``, ``tangents``: ``(..., 3, n, 3)``; ``s``: ``(3, n)``
    arc length from each section's base, mm."""

    points: np.ndarray
    tangents: np.ndarray
    s: np.ndarray


def backbone(q: ArrayLike, lengths: ArrayLike = DEFAULT_LENGTHS_MM, n: int = 21) -> Backbone:
    """Sample ``n`` points (ends included) along each section's arc, in the stage-4 base frame.

    Args:
        q: ``(..., 6)`` joints, rad. lengths: mm. n: points per section, >= 2.
    """
    q = check_joints(q)
    lengths = check_lengths(lengths)
    if int(n) < 2:
        raise InputError(f"expected at least 2 points per section, got {n}", where="n")
    t = np.linspace(0.0, 1.0, int(n))
    w = to_bending_vector(q)
    T = _sections(w, lengths)
    pts = np.empty((*q.shape[:-1], 3, len(t), 3))
    tan = np.empty_like(pts)
    base = np.broadcast_to(np.eye(4), (*q.shape[:-1], 4, 4))
    for k in range(3):
        # A partial arc of fraction t has bending vector t (u, v) and length t S.
        part = section_bending_transform(
            w[..., 2 * k, None] * t, w[..., 2 * k + 1, None] * t, lengths[k] * t
        )
        full = base[..., None, :, :] @ part
        pts[..., k, :, :] = full[..., :3, 3]
        tan[..., k, :, :] = full[..., :3, 2]
        base = base @ T[..., k, :, :]
    return Backbone(pts, tan, lengths[:, None] * t)


# --------------------------------------------------------------------------- tendons


@dataclass(frozen=True)
class TendonLayout:
    """Tendons that end at each section and run through the proximal ones.

    Attributes:
        radius: distance of the tendons from the backbone, mm (one value for all sections).
        angles: ``(3, m)`` angular position of section ``k``'s ``m`` tendons about the backbone,
            rad, measured from the section frame's x axis. The section frames have no twist, so
            a tendon keeps its angle through the proximal sections.
    """

    radius: float = 5.0
    angles: tuple[tuple[float, ...], ...] = tuple(
        tuple(np.deg2rad([a + 40.0 * k for a in (0.0, 120.0, 240.0)]).tolist()) for k in range(3)
    )


def tendon_displacements(w: ArrayLike, layout: TendonLayout | None = None) -> np.ndarray:
    """Tendon length changes from the straight pose, mm: ``(..., 6)`` bending vectors ->
    ``(..., 3, m)``; entry ``[k, i]`` is tendon ``i`` of section ``k``.

    A tendon at angle ``b`` and radius ``r_t`` shortens by ``r_t (u_j cos b + v_j sin b)`` in
    each section ``j`` it runs through (sections ``1..k``), so the map is linear in ``w``.
    """
    layout = layout or TendonLayout()
    w = check_joints(w, "w")
    b = np.asarray(layout.angles, dtype=float)  # (3, m)
    u, v = w[..., 0::2], w[..., 1::2]  # (..., 3)
    # per[..., j, k, i]: change in section j of tendon i that ends at section k
    per = -layout.radius * (u[..., :, None, None] * np.cos(b) + v[..., :, None, None] * np.sin(b))
    routed = np.tril(np.ones((3, 3)))  # routed[k, j]: tendon of section k passes section j
    return np.einsum("kj,...jki->...ki", routed, per)
