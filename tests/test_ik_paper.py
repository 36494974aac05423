"""The paper's IK (hrsa_cam.ik.paper): reproduces the paper where it holds, honest where not."""

from __future__ import annotations

import numpy as np
import pytest

from hrsa_cam import ik
from hrsa_cam import kinematics as kin
from hrsa_cam.exceptions import InputError
from hrsa_cam.ik import paper as ik_paper

HALF = np.pi / 2
S = 100.0


def honest(res: ik.IKResult, T: np.ndarray) -> None:
    F = kin.forward(res.q)
    np.testing.assert_allclose(
        res.position_error, np.linalg.norm(F[..., :3, 3] - T[..., :3, 3], axis=-1), atol=1e-10
    )
    assert np.all(np.abs(res.q) <= HALF)
    np.testing.assert_array_equal(
        res.success, (res.position_error <= 1e-6) & (res.angle_error <= 1e-9)
    )


def test_taylor_quartic_root_matches_an_independent_polynomial_root():
    for qb in (0.2, 0.9, 1.4):
        ratio = np.sin(qb) / qb
        # sin(x)/x ~ 1 - x^2/6 + x^4/120 = ratio, solved by numpy.roots in x.
        roots = np.roots([1 / 120, 0, -1 / 6, 0, 1 - ratio])
        real = roots[np.abs(roots.imag) < 1e-9].real
        expected = real[np.argmin(np.abs(real - qb))]
        _, got = ik_paper.two_dof(np.array([S * (1 - np.cos(qb)) / qb, 0.0, S * ratio]), S)
        assert got == pytest.approx(expected, abs=1e-9)


def test_two_dof_taylor_error_grows_with_bend_to_about_7_mrad():
    bends = np.array([0.05, 0.5, 1.0, 1.5, HALF])
    errs = []
    for qb in bends:
        P = kin.section_transform(0.4, qb, S)[:3, 3]
        qd, got = ik_paper.two_dof(P, S)
        assert float(qd) == pytest.approx(0.4, abs=1e-12)
        errs.append(abs(float(got) - qb))
    errs = np.array(errs)
    assert np.all(np.diff(errs) > 0)
    assert errs[0] < 1e-7
    # docs/model-notes.md, Eq. 24's Taylor quartic: about 7 mrad at pi/2
    assert 6e-3 < errs[-1] < 8e-3


def test_px_zero_rule_is_taken_literally():
    # A bend toward +y has Px = 0; Eq. 25 sets qd = 0, so the paper answer bends in x-z.
    P = kin.section_transform(HALF, 0.6, S)[:3, 3]
    P[0] = 0.0
    qd, _ = ik_paper.two_dof(P, S)
    assert float(qd) == 0.0
    T = kin.forward(np.array([0, 0, 0, 0, HALF, 0.6]))
    T[0, 3] = 0.0  # FK leaves ~1e-15; the rule fires only on an exact zero
    res = ik.solve(T, 2, method="paper")
    honest(res, T)
    assert not res.success and res.position_error > 1.0
    assert res.status == ik.IKStatus.APPROXIMATE


def test_kappa_polynomial_follows_table_one_and_the_small_bend_limit():
    for c, k in ik_paper.TABLE_I:
        assert float(ik_paper.kappa_eq36(c)) == pytest.approx(k, abs=6e-4)
    # Small in-plane bends: alpha -> qb2 (3 + c) / 4, so kappa -> 4 / (3 + c)
    # (docs/model-notes.md, Table I's kappa).
    for c in (1.0, 0.5, -0.5):
        qb2 = 1e-3
        P = (kin.section_transform(0, qb2, S) @ kin.section_transform(0, c * qb2, S))[:3, 3]
        v2, v3 = np.linalg.norm(P), np.linalg.norm(P - [0, 0, S])
        alpha = np.arccos((v2**2 + S**2 - v3**2) / (2 * S * v2))
        assert qb2 / alpha == pytest.approx(4 / (3 + c), rel=1e-5)


def test_four_dof_is_close_in_plane_within_table_range_and_honest():
    rng = np.random.default_rng(0)
    n = 200
    q = np.zeros((n, 6))
    q[:, 2] = q[:, 4] = rng.uniform(-1.2, 1.2, n)
    q[:, 3] = rng.uniform(0.05, 0.6, n) * rng.choice([-1, 1], n)
    q[:, 5] = q[:, 3] * rng.choice([c for c, _ in ik_paper.TABLE_I], n)
    T = kin.forward(q)
    res = ik.solve(T, 4, method="paper")
    honest(res, T)
    # The method is an approximation: close for moderate in-plane bends, not exact.
    assert np.median(res.position_error) < 1.0
    assert not res.success.any()
    assert np.all(res.status == ik.IKStatus.APPROXIMATE)
    exact = ik.solve(T, 4)
    assert exact.success.all()


def test_eq38_converges_with_the_exact_jacobian_and_is_honest_with_the_papers():
    rng = np.random.default_rng(1)
    start = np.array(ik_paper.PAPER_START)
    q = start + rng.normal(0, 0.1, (40, 6))
    T = kin.forward(q)
    qe, _ = ik_paper.resolved_rate(T, start, jacobian="exact", max_iter=50)
    F = kin.forward(qe)
    assert np.mean(np.linalg.norm(F[:, :3, 3] - T[:, :3, 3], axis=1) < 1e-6) > 0.9
    res = ik.solve(T, 6, method="paper", max_iter=20)
    honest(res, T)
    assert np.all(res.status[~res.success] == ik.IKStatus.NOT_CONVERGED)


def test_paper_api_keeps_holds_and_rejects_aim():
    hold = np.array([0.3, 0.2, -0.4, 0.5, 0.0, 0.0])
    q = hold.copy()
    q[4:] = [0.2, 0.7]
    T = kin.forward(q)
    res = ik.solve(T, 2, hold=hold, method="paper")
    assert np.array_equal(res.q[:4], hold[:4])
    assert res.position_error < 0.1  # Taylor error only, at a 0.7 rad bend
    path = ik.solve_path(np.stack([T, T]), 2, hold=hold, method="paper")
    assert path.q.shape == (2, 6)
    with pytest.raises(InputError, match="aim"):
        ik.solve(T, method="paper", task="aim")
