"""Forward model, Jacobians, bending vector, backbone and tendons against independent truths.

Truths used: an arbitrary-precision evaluation of the paper's literal Eqs. 3-17 (mpmath),
central differences of ``forward``, closed-form special cases, and invariants (hypothesis).
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hrsa_cam import kinematics as kin
from hrsa_cam.exceptions import InputError, NonFiniteError, ShapeError

HALF_PI = np.pi / 2
L = np.array([100.0, 100.0, 100.0])

# ----------------------------------------------------------------------------- reference


def mp_forward(q, lengths=(100, 100, 100)):
    """Eq. 17 with the literal Eqs. 3-5 in arbitrary precision (b = S at qb = 0, Eq. 7 rule).

    ``r`` and ``-r cos qb`` cancel to ``log10(1/qb)`` digits, so the precision grows with that.
    """
    bends = np.abs(np.asarray(q, float)[1::2])
    tiny = bends[bends > 0].min() if np.any(bends > 0) else 1.0
    dps = 40 + int(max(0.0, -np.log10(tiny)))
    with mp.workdps(dps):
        T = mp.eye(4)
        for k in range(3):
            qd, qb, S = mp.mpf(float(q[2 * k])), mp.mpf(float(q[2 * k + 1])), mp.mpf(lengths[k])
            r, b = (mp.mpf(0), S) if qb == 0 else (S / qb, mp.mpf(0))
            c, s, C, Sb = mp.cos(qd), mp.sin(qd), mp.cos(qb), mp.sin(qb)
            t1 = mp.matrix([[c, -s, 0, r * c], [s, c, 0, r * s], [0, 0, 1, 0], [0, 0, 0, 1]])
            t2 = mp.matrix(
                [[C, 0, Sb, -r * C], [0, 1, 0, 0], [-Sb, 0, C, r * Sb + b], [0, 0, 0, 1]]
            )
            t3 = mp.matrix([[c, s, 0, 0], [-s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
            T = T * t1 * t2 * t3
        return np.array([[float(T[i, j]) for j in range(4)] for i in range(4)])


def fd_jacobian(q, lengths=L, h=1e-6):
    """Central differences of forward: tip velocity and angular velocity (from dR R^T)."""
    T0 = kin.forward(q, lengths)
    J = np.zeros((*q.shape[:-1], 6, 6))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        Tp, Tm = kin.forward(q + dq, lengths), kin.forward(q - dq, lengths)
        J[..., :3, j] = (Tp[..., :3, 3] - Tm[..., :3, 3]) / (2 * h)
        W = (Tp[..., :3, :3] - Tm[..., :3, :3]) / (2 * h) @ np.swapaxes(T0[..., :3, :3], -1, -2)
        J[..., 3:, j] = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
    return J


SPECIAL_BENDS = [
    0.0,
    1e-300,
    -1e-300,
    1e-200,
    1e-16,
    -1e-14,
    1e-12,
    1e-9,
    1e-6,
    1e-3,
    HALF_PI,
    -HALF_PI,
]

joints = arrays(float, 6, elements=st.floats(-HALF_PI, HALF_PI, allow_subnormal=False))


def random_q(n, seed=0):
    return np.random.default_rng(seed).uniform(-HALF_PI, HALF_PI, (n, 6))


# ----------------------------------------------------------------------------- forward accuracy


def test_forward_matches_arbitrary_precision_for_random_and_special_bends():
    rng = np.random.default_rng(1)
    qs = list(random_q(40, 2))
    for bend in SPECIAL_BENDS:
        for k in range(3):
            q = rng.uniform(-HALF_PI, HALF_PI, 6)
            q[2 * k + 1] = bend
            qs.append(q)
        q = rng.uniform(-HALF_PI, HALF_PI, 6)
        q[1::2] = bend  # every section at this bend
        qs.append(q)
    qs.append(np.array([HALF_PI, 0.3, -HALF_PI, -0.4, HALF_PI, HALF_PI]))  # qd on the edges
    qs = np.array(qs)
    got = kin.forward(qs)
    for q, T in zip(qs, got, strict=True):
        ref = mp_forward(q)
        assert np.max(np.abs(T[:3, 3] - ref[:3, 3])) < 1e-9, q
        assert np.max(np.abs(T[:3, :3] - ref[:3, :3])) < 1e-12, q
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def literal_left_to_right(q, lengths=L):
    """Eqs. 8-17 in float64 exactly as printed (with the Eq. 12/15 typo fixed), multiplied
    left to right."""
    T = np.eye(4)
    for k in range(3):
        qd, qb, S = q[2 * k], q[2 * k + 1], lengths[k]
        r, b = (0.0, S) if qb == 0 else (S / qb, 0.0)
        c, s, C, Sb = np.cos(qd), np.sin(qd), np.cos(qb), np.sin(qb)
        T = T @ np.array([[c, -s, 0, r * c], [s, c, 0, r * s], [0, 0, 1, 0], [0, 0, 0, 1]])
        T = T @ np.array([[C, 0, Sb, -r * C], [0, 1, 0, 0], [-Sb, 0, C, r * Sb + b], [0, 0, 0, 1]])
        T = T @ np.array([[c, s, 0, 0], [-s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return T


@pytest.mark.parametrize(("bend", "at_least_mm"), [(1e-12, 1e-3), (1e-14, 0.1), (1e-16, 10.0)])
def test_literal_equations_fail_for_tiny_bends(bend, at_least_mm):
    # docs/model-notes.md#stable-forward: here 0.020 mm off at 1e-12, 0.57 mm at 1e-14, 84 mm
    # at 1e-16, against an mpmath reference.
    q = np.array([0.3, 0.5, -0.2, bend, 0.4, 0.6])
    exact = mp_forward(q)
    assert np.linalg.norm(literal_left_to_right(q)[:3, 3] - exact[:3, 3]) > at_least_mm
    assert np.linalg.norm(kin.forward(q)[:3, 3] - exact[:3, 3]) < 1e-9


def test_single_section_closed_form():
    # A planar arc of length S and bend b: tip at (S(1-cos b)/b, 0, S sin b/b), rotated by qd.
    for qd, qb in [(0.0, 0.7), (0.4, -1.2), (-HALF_PI, HALF_PI), (1.0, 0.0)]:
        T = kin.section_transform(qd, qb, 80.0)
        x = 80 * (1 - np.cos(qb)) / qb if qb else 0.0
        z = 80 * np.sin(qb) / qb if qb else 80.0
        np.testing.assert_allclose(T[:3, 3], [x * np.cos(qd), x * np.sin(qd), z], atol=1e-12)
        # The tip tangent is the z axis of the frame, at angle qb from the base z axis.
        assert np.isclose(T[2, 2], np.cos(qb), atol=1e-15)


def test_shapes_and_batching():
    assert kin.forward(np.zeros(6)).shape == (4, 4)
    q = random_q(24).reshape(2, 3, 4, 6)
    T = kin.forward(q)
    assert T.shape == (2, 3, 4, 4, 4)
    np.testing.assert_allclose(T[1, 2, 3], kin.forward(q[1, 2, 3]), atol=0)
    assert kin.frames(q).shape == (2, 3, 4, 9, 4, 4)
    assert kin.jacobian(q).shape == (2, 3, 4, 6, 6)
    np.testing.assert_allclose(kin.forward(np.zeros(6))[:3, 3], [0, 0, 300], atol=0)


@settings(max_examples=60, deadline=None)
@given(q=joints, eps=st.floats(1e-300, 1e-4), k=st.integers(0, 2))
def test_continuity_across_straight(q, eps, k):
    q0, qp, qm = q.copy(), q.copy(), q.copy()
    q0[2 * k + 1], qp[2 * k + 1], qm[2 * k + 1] = 0.0, eps, -eps
    T0, Tp, Tm = kin.forward(np.stack([q0, qp, qm]))
    # Bending one section by eps moves the tip by at most (300 mm of lever) x eps.
    bound = 300.0 * eps + 1e-12
    assert np.max(np.abs(Tp[:3, 3] - T0[:3, 3])) <= bound
    assert np.max(np.abs(Tm[:3, 3] - T0[:3, 3])) <= bound
    assert np.max(np.abs(Tp[:3, :3] - T0[:3, :3])) <= eps + 1e-15


@settings(max_examples=80, deadline=None)
@given(q=joints)
def test_opposite_representation_is_the_same_arc(q):
    # (qd, qb) and (qd + pi, -qb) describe the same arc, section by section.
    q2 = q.copy()
    q2[0::2] += np.pi
    q2[1::2] *= -1
    np.testing.assert_allclose(kin.forward(q2), kin.forward(q), atol=1e-11)


@settings(max_examples=50, deadline=None)
@given(q=joints)
def test_frames_agree_with_forward_and_sections(q):
    F = kin.frames(q)
    np.testing.assert_allclose(F[8], kin.forward(q), atol=1e-12)
    S = [kin.section_transform(q[2 * k], q[2 * k + 1], 100.0) for k in range(3)]
    np.testing.assert_allclose(F[2], S[0], atol=1e-12)
    np.testing.assert_allclose(F[5], S[0] @ S[1], atol=1e-12)
    # Frame 3k-1 sits at the section tip, rotated by Rz(qd) Ry(qb).
    np.testing.assert_allclose(F[1][:3, 3], F[2][:3, 3], atol=1e-12)
    np.testing.assert_allclose(F[1][:3, 2], F[2][:3, 2], atol=1e-12)


def test_frames_centre_of_curvature_frames_follow_the_paper():
    q = np.array([0.3, 0.5, 0.0, 0.0, -0.4, 1.0])
    F = kin.frames(q)
    r = 100 / 0.5
    np.testing.assert_allclose(F[0][:3, 3], [r * np.cos(0.3), r * np.sin(0.3), 0], atol=1e-12)
    # Straight second section: the paper's r = 0 puts frame 4 on the section base.
    np.testing.assert_allclose(F[3][:3, 3], F[2][:3, 3], atol=1e-12)


# ----------------------------------------------------------------------------- Jacobians


@settings(max_examples=60, deadline=None)
@given(q=joints, straight=st.lists(st.booleans(), min_size=3, max_size=3))
def test_exact_jacobian_matches_central_differences(q, straight):
    q = q.copy()
    for k, s in enumerate(straight):
        if s:
            q[2 * k + 1] = 0.0
    J = kin.jacobian(q)
    Jfd = fd_jacobian(q)
    np.testing.assert_allclose(J[:3], Jfd[:3], atol=2e-6 * 300)
    np.testing.assert_allclose(J[3:], Jfd[3:], atol=2e-6)


def test_bending_jacobian_matches_central_differences_near_zero_and_large():
    rng = np.random.default_rng(5)
    w = rng.normal(size=(30, 6))
    w[:10] *= 1e-9
    w[10:20] *= 0.5
    h = 1e-6
    Jb = kin.bending_jacobian(w)
    T0 = kin.forward_bending(w)
    for j in range(6):
        dw = np.zeros(6)
        dw[j] = h
        Tp, Tm = kin.forward_bending(w + dw), kin.forward_bending(w - dw)
        np.testing.assert_allclose(Jb[:, :3, j], (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h), atol=1e-5)
        W = (Tp[:, :3, :3] - Tm[:, :3, :3]) / (2 * h) @ np.swapaxes(T0[:, :3, :3], -1, -2)
        np.testing.assert_allclose(Jb[:, 3, j], W[:, 2, 1], atol=1e-7)


def test_direction_columns_vanish_at_straight_sections():
    q = np.array([0.4, 0.0, -0.3, 0.0, 1.0, 0.0])
    J = kin.jacobian(q)
    np.testing.assert_allclose(J[:, 0::2], 0.0, atol=1e-15)
    # All straight: the pose Jacobian has rank 4 (the tip cannot move along its axis).
    assert np.linalg.matrix_rank(kin.bending_jacobian(np.zeros(6)), tol=1e-9) == 4


def test_table_ii_paper_equals_fixed_radius_derivative_not_the_exact_one():
    q = random_q(500, 7)
    Jp = kin.jacobian(q, method="paper")
    Jr = kin.jacobian(q, method="fixed_radius")
    Je = kin.jacobian(q, method="exact")
    scale = np.max(np.abs(Jr))
    assert np.max(np.abs(Jp - Jr)) < 1e-11 * scale  # Table II: agreement to rounding
    # The paper's bend columns are not the derivative of the inextensible model.
    assert np.max(np.abs(Jp[:, :3, 1::2] - Je[:, :3, 1::2])) > 100.0
    # docs/model-notes.md#paper-jacobian: direction-angle columns and angular rows are exact.
    np.testing.assert_allclose(Jp[:, :, 0::2], Je[:, :, 0::2], atol=1e-7)
    np.testing.assert_allclose(Jp[:, 3:], Je[:, 3:], atol=1e-12)


def test_paper_bend_columns_blow_up_like_one_over_qb():
    base = np.array([0.2, 0.4, 0.1, 0.0, -0.5, 0.6])
    norms = []
    for qb in (1e-3, 1e-6):
        q = base.copy()
        q[3] = qb
        norms.append(np.linalg.norm(kin.jacobian(q, method="paper")[:3, 3]))
        assert np.linalg.norm(kin.jacobian(q)[:3, 3]) < 400
    assert norms[0] > 1e4 and norms[1] > 1e7


# ----------------------------------------------------------------------------- bending vector


@settings(max_examples=80, deadline=None)
@given(q=joints)
def test_bending_vector_round_trip(q):
    w = kin.to_bending_vector(q)
    back = kin.from_bending_vector(w)
    np.testing.assert_allclose(kin.forward(back), kin.forward(q), atol=1e-10)
    assert np.all(np.abs(back) <= HALF_PI + 1e-15)
    np.testing.assert_allclose(kin.forward_bending(w), kin.forward(q), atol=1e-11)
    np.testing.assert_allclose(np.linalg.norm(w.reshape(3, 2), axis=1), np.abs(q[1::2]), atol=1e-15)


def test_from_bending_vector_keeps_reference_on_ambiguous_points():
    ref = np.array([0.7, 0.1, HALF_PI, 0.3, -0.2, 0.5])
    w = np.array([0.0, 0.0, 0.0, -0.25, 0.0, 0.0])  # straight, edge (qd = -pi/2), straight
    q = kin.from_bending_vector(w, reference=ref)
    np.testing.assert_allclose(q, [0.7, 0.0, HALF_PI, -0.25, -0.2, 0.0], atol=1e-15)
    np.testing.assert_allclose(kin.to_bending_vector(q), w, atol=1e-15)


# ----------------------------------------------------------------------------- backbone


def test_backbone_ends_and_arc_length():
    q = random_q(5, 11)
    bb = kin.backbone(q, L, n=401)
    F = kin.frames(q)
    for k in range(3):
        np.testing.assert_allclose(bb.points[:, k, -1], F[:, 3 * k + 2, :3, 3], atol=1e-10)
    np.testing.assert_allclose(bb.points[:, 0, 0], 0.0, atol=0)
    seg = np.linalg.norm(np.diff(bb.points, axis=2), axis=-1).sum(axis=2)
    np.testing.assert_allclose(seg, 100.0, rtol=1e-5)  # chords of a fine polyline
    # Tangent = direction of travel.
    d = np.diff(bb.points, axis=2)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    mid = 0.5 * (bb.tangents[..., 1:, :] + bb.tangents[..., :-1, :])
    mid /= np.linalg.norm(mid, axis=-1, keepdims=True)
    assert np.max(np.abs(d - mid)) < 1e-5


# ----------------------------------------------------------------------------- tendons


@settings(max_examples=50, deadline=None)
@given(
    w1=arrays(float, 6, elements=st.floats(-1, 1)),
    w2=arrays(float, 6, elements=st.floats(-1, 1)),
    a=st.floats(-2, 2),
    b=st.floats(-2, 2),
)
def test_tendons_linear_in_bending_vector(w1, w2, a, b):
    f = kin.tendon_displacements
    np.testing.assert_allclose(f(a * w1 + b * w2), a * f(w1) + b * f(w2), atol=1e-12)


def test_tendon_length_matches_geometry():
    # A tendon at radius r_t and angle b about the backbone, through the untwisted section frames:
    # integrate its length along a fine polyline and compare with the linear formula.
    layout = kin.TendonLayout(radius=4.0)
    q = np.array([0.3, 0.9, -1.0, -0.6, 0.5, 1.2])
    w = kin.to_bending_vector(q)
    t = np.linspace(0, 1, 4001)
    angles = np.asarray(layout.angles)
    measured = np.zeros_like(angles)
    for j in range(3):
        part = kin.section_bending_transform(w[2 * j] * t, w[2 * j + 1] * t, 100.0 * t)
        for k in range(j, 3):  # tendons ending at section k run through section j <= k
            for i, b in enumerate(angles[k]):
                off = np.array([layout.radius * np.cos(b), layout.radius * np.sin(b), 0.0, 1.0])
                pts = (part @ off)[:, :3]
                measured[k, i] += np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() - 100.0
    np.testing.assert_allclose(kin.tendon_displacements(w, layout), measured, atol=1e-5)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("q", "err"),
    [
        (np.zeros(5), ShapeError),
        (np.zeros((3, 7)), ShapeError),
        ([0, 0, np.nan, 0, 0, 0], NonFiniteError),
        ([0, 0, 0, np.inf, 0, 0], NonFiniteError),
        ("abc", InputError),
        (3.0, ShapeError),
    ],
)
def test_bad_joints(q, err):
    with pytest.raises(err) as info:
        kin.forward(q)
    assert isinstance(info.value, ValueError)
    assert "q" in str(info.value)


@pytest.mark.parametrize("lengths", [(100, 0, 100), (100, -1, 100), (1, 2), (1, np.nan, 1)])
def test_bad_lengths(lengths):
    with pytest.raises(ValueError, match="lengths"):
        kin.forward(np.zeros(6), lengths)


def test_bad_jacobian_method():
    with pytest.raises(ValueError, match="method"):
        kin.jacobian(np.zeros(6), method="numeric")
