"""Exact IK (hrsa_cam.ik): every claim is checked by an independent forward kinematics."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from hrsa_cam import ik
from hrsa_cam import kinematics as kin
from hrsa_cam.exceptions import InputError, NonFiniteError, NotRigidError, ShapeError
from hrsa_cam.robot import tool_frame

HALF = np.pi / 2
LIM = np.array([[-HALF, HALF]] * 6)


def random_q(n: int, seed: int, limits: np.ndarray = LIM) -> np.ndarray:
    return np.random.default_rng(seed).uniform(limits[:, 0], limits[:, 1], size=(n, 6))


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle of Ra^T Rb through the quaternion (scipy), independent of ik.py."""
    from scipy.spatial.transform import Rotation

    D = np.swapaxes(Ra, -1, -2) @ Rb
    return Rotation.from_matrix(D.reshape(-1, 3, 3)).magnitude().reshape(D.shape[:-2])


def check_honest(res: ik.IKResult, targets: np.ndarray, task: str, tool=None, lengths=None):
    """Recompute every reported error from forward(q) and compare."""
    lengths = (100.0, 100.0, 100.0) if lengths is None else lengths
    F = kin.forward(res.q, lengths) @ (np.eye(4) if tool is None else tool)
    d = targets[..., :3, 3] - F[..., :3, 3]
    z = F[..., :3, 2]
    if task == "pose":
        pos, ang = np.linalg.norm(d, axis=-1), rot_angle(targets[..., :3, :3], F[..., :3, :3])
    elif task in ("axis", "position"):
        pos, ang = np.linalg.norm(d, axis=-1), angle(z, targets[..., :3, 2])
    else:
        s = np.sum(d * z, axis=-1)
        pos = np.linalg.norm(d - s[..., None] * z, axis=-1)
        ang = angle(z, d)
        np.testing.assert_allclose(res.standoff, s, atol=1e-9)
    np.testing.assert_allclose(res.position_error, pos, rtol=1e-6, atol=1e-11)
    np.testing.assert_allclose(res.angle_error, ang, rtol=1e-6, atol=1e-11)
    np.testing.assert_array_equal(res.w, kin.to_bending_vector(res.q))
    ok = pos <= 1e-6 if task == "position" else (pos <= 1e-6) & (ang <= 1e-9)
    np.testing.assert_array_equal(res.success, ok)
    np.testing.assert_array_equal(res.success, res.status == ik.IKStatus.OK)
    assert np.all((res.q >= LIM[:, 0]) & (res.q <= LIM[:, 1]))
    return pos, ang


# --------------------------------------------------------------------------- 6 DoF, cold start


def test_cold_start_6dof_pose_solves_every_reachable_target():
    q = random_q(1500, seed=11)
    T = kin.forward(q)
    res = ik.solve(T)
    pos, ang = check_honest(res, T, "pose")
    assert res.success.all(), f"{(~res.success).sum()} failures"
    assert pos.max() < 1e-8 and ang.max() < 1e-11


@pytest.mark.parametrize("task", ["axis", "position", "aim"])
def test_cold_start_6dof_other_tasks(task):
    q = random_q(400, seed=12)
    T = kin.forward(q)
    if task == "aim":
        T = T.copy()
        T[:, :3, 3] += np.linspace(5, 80, len(T))[:, None] * T[:, :3, 2]
    res = ik.solve(T, task=task)
    check_honest(res, T, task)
    assert res.success.all()
    if task == "aim":
        assert np.all(res.standoff > 0)
        assert np.all(np.isnan(ik.solve(T[:3], task="axis").standoff))


def test_position_task_reports_axis_angle_for_information():
    q = random_q(50, seed=13)
    T = kin.forward(q)
    T[:, :3, :3] = np.eye(3)  # an orientation no configuration here has
    res = ik.solve(T, task="position")
    assert res.success.all()
    F = kin.forward(res.q)
    np.testing.assert_allclose(res.angle_error, angle(F[:, :3, 2], T[:, :3, 2]), atol=1e-12)
    assert np.all(res.angle_error > 0)


@pytest.mark.parametrize("task", ["pose", "axis", "position"])
def test_singular_and_edge_configurations(task):
    q = np.zeros((7, 6))
    q[1, 1] = 1e-9
    q[2, 1::2] = 1e-5
    q[3, 1::2] = [1e-3, -2e-3, 1e-3]
    q[4, 1::2] = HALF
    q[5] = [HALF, HALF, -HALF, HALF, HALF, -HALF]
    q[6] = [0.3, 0.0, -1.0, 0.0, 1.2, 1e-7]
    T = kin.forward(q)
    res = ik.solve(T, task=task)
    check_honest(res, T, task)
    assert res.success.all()


def test_tool_frame_applies_to_forward_times_tool():
    tool = tool_frame((4.0, -2.0, 35.0), (0.2, -0.1, 1.0))
    q = random_q(200, seed=14)
    T = kin.forward(q) @ tool
    for task in ("pose", "axis", "position"):
        res = ik.solve(T, task=task, tool=tool)
        check_honest(res, T, task, tool=tool)
        assert res.success.all()


def test_unreachable_targets_fail_honestly():
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, 2, 3] = np.linspace(301.0, 500.0, 20)  # beyond the 300 mm backbone
    res = ik.solve(T)
    check_honest(res, T, "pose")
    assert not res.success.any()
    # The tip cannot leave the ball of radius 300 mm: a lower bound on the true error.
    assert np.all(res.position_error >= T[:, 2, 3] - 300.0 - 1e-9)
    assert np.all(res.status == ik.IKStatus.OFF_REACHABLE_SET)


# --------------------------------------------------------------------------- 4 and 2 DoF


@pytest.mark.parametrize("dof", [2, 4])
@pytest.mark.parametrize("task", ["pose", "axis", "position", "aim"])
def test_lower_dof_on_their_reachable_sets(dof, task):
    hold = np.array([0.4, -0.9, 1.1, 0.6, 0.0, 0.0])
    q = random_q(300, seed=20 + dof)
    q[:, : 6 - dof] = hold[: 6 - dof]
    T = kin.forward(q)
    if task == "aim":
        T = T.copy()
        T[:, :3, 3] += 30.0 * T[:, :3, 2]
    res = ik.solve(T, dof, hold=hold, task=task)
    check_honest(res, T, task)
    assert res.success.all()
    # Held joints come back bit for bit.
    assert np.array_equal(res.q[:, : 6 - dof], np.broadcast_to(hold[: 6 - dof], (300, 6 - dof)))


def test_two_dof_closed_form_is_exact_and_unique():
    hold = np.array([1.5707963267948966, 0.0, -0.3, 0.0, 0.0, 0.0])  # straight, odd qd
    q = random_q(500, seed=30)
    q[:, :4] = hold[:4]
    T = kin.forward(q)
    res = ik.solve(T, 2, hold=hold)
    assert res.success.all()
    # One arc's pose fixes its bending vector: the answer must be the generating one.
    np.testing.assert_allclose(res.w[:, 4:], kin.to_bending_vector(q)[:, 4:], atol=1e-9)
    assert np.array_equal(res.q[:, :4], np.broadcast_to(hold[:4], (500, 4)))


def test_off_set_targets_get_a_best_fit_no_worse_than_scipy():
    from scipy.optimize import least_squares

    q = random_q(12, seed=31)
    T = kin.forward(q)
    res = ik.solve(T, 4)
    check_honest(res, T, "pose")
    assert not res.success.any()
    assert np.all(res.status != ik.IKStatus.OK)
    wa = 100.0  # the default angle weight, mm per rad

    def cost_of(w4, Ti):
        F = kin.forward_bending(np.concatenate([[0.0, 0.0], w4]))
        from scipy.spatial.transform import Rotation

        rv = Rotation.from_matrix(Ti[:3, :3] @ F[:3, :3].T).as_rotvec()
        return np.concatenate([Ti[:3, 3] - F[:3, 3], wa * rv])

    rng = np.random.default_rng(0)
    for i in range(len(T)):
        best = np.inf
        for _ in range(4):
            x0 = rng.uniform(-0.9, 0.9, 4)
            sol = least_squares(cost_of, x0, args=(T[i],), bounds=(-1.1, 1.1))
            best = min(best, 2 * sol.cost)
        ours = np.sum(cost_of(res.w[i, 2:], T[i]) ** 2)
        assert ours <= best * (1 + 1e-6) + 1e-9


def test_weights_trade_position_against_angle():
    q = random_q(20, seed=32)
    T = kin.forward(q)
    pos_first = ik.solve(T, 4, task="axis", weights=(1e3, 1.0))
    ang_first = ik.solve(T, 4, task="axis", weights=(1.0, 1e5))
    assert np.median(pos_first.position_error) < np.median(ang_first.position_error)
    assert np.median(pos_first.angle_error) > np.median(ang_first.angle_error)


def test_narrow_joint_limits_are_kept():
    lim = np.array([[-0.5, 1.0], [-1.0, 0.3], [-1.2, 0.2], [-0.4, 1.3], [-HALF, HALF], [0, 1.0]])
    q = random_q(300, seed=33, limits=lim)
    T = kin.forward(q)
    for task in ("pose", "axis", "position"):
        res = ik.solve(T, task=task, joint_limits=lim)
        assert np.all((res.q >= lim[:, 0]) & (res.q <= lim[:, 1]))
        F = kin.forward(res.q)
        np.testing.assert_allclose(
            res.position_error, np.linalg.norm(F[:, :3, 3] - T[:, :3, 3], axis=1), atol=1e-11
        )
        assert res.success.mean() >= 0.99, (task, res.success.mean())


def test_redundant_axis_task_stays_near_the_seed():
    q = random_q(100, seed=34)
    T = kin.forward(q)
    w_true = kin.to_bending_vector(q)
    seed = kin.from_bending_vector(np.clip(w_true + 0.05, -1.5, 1.5))
    res = ik.solve(T, task="axis", seed=seed)
    assert res.success.all()
    d_sol = np.linalg.norm(res.w - kin.to_bending_vector(seed), axis=1)
    d_true = np.linalg.norm(w_true - kin.to_bending_vector(seed), axis=1)
    # The generating configuration is one solution; the answer is at least about as near.
    assert np.all(d_sol <= 1.05 * d_true + 1e-9)


@settings(max_examples=25, deadline=None)
@given(
    q=st.lists(st.floats(-HALF, HALF), min_size=6, max_size=6),
    dof=st.sampled_from([2, 4, 6]),
    task=st.sampled_from(["pose", "axis", "position"]),
)
def test_property_reachable_targets_are_solved(q, dof, task):
    q = np.array(q)
    hold = q.copy()
    hold[6 - dof :] = 0.0
    T = kin.forward(q)
    res = ik.solve(T, dof, hold=hold, task=task)
    check_honest(res, T, task)
    assert bool(res.success), (res.position_error, res.angle_error)


def test_batch_shape_and_determinism():
    T = kin.forward(random_q(24, seed=35)).reshape(2, 3, 4, 4, 4)
    a, b = ik.solve(T), ik.solve(T)
    assert a.q.shape == (2, 3, 4, 6) and a.success.shape == (2, 3, 4)
    for f in ("q", "position_error", "angle_error", "status", "iterations"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    # A target's answer does not depend on the rest of the batch.
    c = ik.solve(T[1, 2])
    np.testing.assert_array_equal(c.q, a.q[1, 2])


# --------------------------------------------------------------------------- paths


def test_path_is_continuous_through_straight_section_and_edge():
    t = np.linspace(0.0, 1.0, 600)
    # Section 2 crosses straight along a fixed direction; section 3 crosses the qd = pi/2 edge.
    w = np.stack(
        [
            0.6 * np.cos(t),
            0.3 + 0.2 * t,
            0.5 - t,  # u2 through 0 ...
            0.5 - t,  # ... with v2: straight at t = 0.5, qd2 fixed at pi/4
            0.4 - 0.8 * t,  # u3 through 0 with v3 > 0: qd3 crosses pi/2
            0.7 + 0.0 * t,
        ],
        axis=1,
    )
    T = kin.forward_bending(w)
    q0 = kin.from_bending_vector(w[0])
    res = ik.solve_path(T, q_start=q0)
    check_honest(res, T, "pose")
    assert res.success.all()
    step = np.abs(np.diff(res.w, axis=0)).max()
    assert step < 5 * np.abs(np.diff(w, axis=0)).max()
    # Following the generating branch from q_start, the answer is that branch.
    np.testing.assert_allclose(res.w, w, atol=1e-6)
    # qd2 never jumps through the straight section.
    assert np.abs(np.diff(res.q[:, 2])).max() < 1e-6


def test_path_axis_task_follows_q_start_and_reports_failures():
    t = np.linspace(0.0, 1.0, 200)
    q = np.stack([0.2 + 0 * t, 0.5 * t, -0.4 + 0 * t, 0.8 - t, 1.0 * t, 0.3 + 0 * t], axis=1)
    T = kin.forward(q)
    T[120:130, 2, 3] += 500.0  # unreachable stretch
    res = ik.solve_path(T, task="axis", q_start=q[0])
    check_honest(res, T, "axis")
    assert res.success[:120].all() and res.success[130:].all()
    assert not res.success[120:130].any()
    assert np.linalg.norm(res.w[0] - kin.to_bending_vector(q[0])) < 1e-3


def test_path_with_held_sections():
    hold = np.array([0.7, 0.5, -0.2, 0.0, 0.0, 0.0])
    t = np.linspace(0, 1, 100)
    q = np.tile(hold, (100, 1))
    q[:, 2:] = np.stack([-0.2 + 0 * t, 0.9 * t - 0.3, 0.5 * t, 1.0 - t], axis=1)
    T = kin.forward(q)
    res = ik.solve_path(T, 4, hold=hold, q_start=q[0])
    assert res.success.all()
    assert np.array_equal(res.q[:, :2], np.broadcast_to(hold[:2], (100, 2)))


# --------------------------------------------------------------------------- bad input


def test_bad_inputs_raise_clear_input_errors():
    T = kin.forward(random_q(3, seed=40))
    sheared = T.copy()
    sheared[1, 0, 1] += 0.01
    with pytest.raises(NotRigidError, match=r"\(1,\)"):
        ik.solve(sheared)
    nan = T.copy()
    nan[2, 1, 3] = np.nan
    with pytest.raises(NonFiniteError):
        ik.solve(nan)
    mirrored = T.copy()
    mirrored[0, :3, 0] *= -1
    with pytest.raises(NotRigidError):
        ik.solve(mirrored)
    with pytest.raises(ShapeError):
        ik.solve(T[:, :3])
    with pytest.raises(ShapeError, match="hold"):
        ik.solve(T, 4, hold=np.zeros(5))
    with pytest.raises(InputError, match="dof"):
        ik.solve(T, 3)
    with pytest.raises(InputError, match="task"):
        ik.solve(T, task="roll")
    with pytest.raises(InputError, match="hold"):
        ik.solve(T, 2, hold=[0, 2.0, 0, 0, 0, 0])  # outside the limits
    assert issubclass(NotRigidError, ValueError)


@pytest.fixture(scope="module")
def cli():
    import hrsa_cam.cli.ik  # noqa: F401  (importing a command module registers its commands)
    from hrsa_cam.cli import app

    return app


def test_cli_one_pose_json_roundtrip(cli):
    q = np.array([0.2, 0.5, -0.7, 0.3, 1.0, -0.4])
    T = kin.forward(q)
    r = CliRunner().invoke(
        cli, ["ik", "--pose", " ".join(f"{x:.17g}" for x in T.ravel()), "--json"]
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    got = np.array(out["results"][0]["q_rad"])
    assert np.abs(kin.forward(got) - T).max() < 1e-8
    assert out["results"][0]["success"] is True


def test_cli_file_axis_task_and_exit_codes(cli, tmp_path):
    q = random_q(4, seed=41)
    F = kin.forward(q)
    rows = np.concatenate([F[:, :3, 3], F[:, :3, 2]], axis=1)
    p = tmp_path / "poses.csv"
    p.write_text(
        "x,y,z,ax,ay,az\n" + "\n".join(",".join(f"{x:.17g}" for x in r) for r in rows) + "\n"
    )
    r = CliRunner().invoke(cli, ["ik", "--file", str(p), "--task", "axis", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["solved"] == 4
    far = "1 0 0 0 0 1 0 0 0 0 1 400 0 0 0 1"
    assert CliRunner().invoke(cli, ["ik", "--pose", far]).exit_code == 1
    for bad in (
        ["ik", "--pose", "1 0 0 0 0 1 0 0 0 0 2 300 0 0 0 1"],
        ["ik", "--pose", "nan 0 0 0 0 1 0 0 0 0 1 300 0 0 0 1"],
        ["ik", "--pose", far, "--dof", "3"],
        ["ik", "--pose", far, "--hold-deg", "1,2"],
        ["ik", "--file", str(tmp_path / "missing.csv")],
    ):
        res = CliRunner().invoke(cli, bad)
        assert res.exit_code == 2, (bad, res.output)
        assert "Traceback" not in res.output


def test_zero_restarts_with_a_seed_is_a_local_solve():
    q = random_q(30, seed=42)
    T = kin.forward(q)
    far = np.zeros((30, 6))  # the all-straight pose: a poor start for most targets
    local = ik.solve(T, seed=far, restarts=0, max_iter=3)
    full = ik.solve(T, seed=far, max_iter=3)
    # Three iterations from straight rarely reach a target; the other starts often do.
    assert local.success.sum() < full.success.sum()
    check_honest(local, T, "pose")


def test_path_with_narrow_limits_through_straight_sections():
    lim = np.array([[-0.5, 1.0], [-1.0, 0.3]] * 3)
    t = np.linspace(0, 1, 200)
    # Every bend crosses zero (qb changes sign) inside the narrow box.
    q = np.stack(
        [
            0.2 + 0.5 * t,
            0.25 - 1.1 * t,
            -0.4 + 1.2 * t,
            -0.8 + 1.0 * t,
            0.9 - 1.3 * t,
            0.2 - 0.9 * t,
        ],
        axis=1,
    )
    T = kin.forward(q)
    res = ik.solve_path(T, joint_limits=lim, q_start=q[0])
    assert res.success.all()
    assert np.all((res.q >= lim[:, 0]) & (res.q <= lim[:, 1]))
    np.testing.assert_allclose(res.w, kin.to_bending_vector(q), atol=1e-6)


# --------------------------------------------------------------------------- task objects


@pytest.mark.parametrize("name", ["pose", "axis", "position", "aim"])
def test_task_jacobian_matches_finite_differences_of_its_residual(name):
    """Each task's Jacobian is the negated derivative of its residual (model ``r - J dq``),
    checked by central differences in joints: at a solution for pose, axis and position
    (their rotation rows are the derivative there), anywhere in front of the tip for aim."""
    from hrsa_cam.ik.tasks import TASKS

    task = TASKS[name]
    q = random_q(5, 21, LIM * 0.8)
    F = kin.forward(q)
    T = F.copy()
    if name == "aim":
        rng = np.random.default_rng(3)
        T[:, :3, 3] = F[:, :3, 3] + 40.0 * F[:, :3, 2] + rng.normal(0.0, 8.0, (5, 3))
    weights = (1.0, 100.0)
    J = kin.jacobian(q)
    got = task.jacobian(J[:, :3], J[:, 3:], F, T, weights)
    assert got.shape == (5, task.rows, 6)
    eps = 1e-6
    fd = np.empty_like(got)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        rp = task.residual(kin.forward(q + dq), T, weights)[0]
        rm = task.residual(kin.forward(q - dq), T, weights)[0]
        fd[:, :, i] = -(rp - rm) / (2 * eps)
    np.testing.assert_allclose(got, fd, atol=1e-5 * np.max(np.abs(fd)))


def test_task_objects_report_their_rows_and_judge_position_alone():
    """Rows are the equations each task imposes; position ignores the angle in success."""
    from hrsa_cam.ik.tasks import TASKS

    assert {n: t.rows for n, t in TASKS.items()} == {"pose": 6, "axis": 5, "position": 3, "aim": 2}
    pos, ang = np.array([0.5, 0.5, 2.0]), np.array([0.0, 9.0, 0.0])
    np.testing.assert_array_equal(TASKS["position"].within(pos, ang, 1.0, 1.0), [1, 1, 0])
    np.testing.assert_array_equal(TASKS["pose"].within(pos, ang, 1.0, 1.0), [1, 0, 0])


def test_asymmetric_narrow_limits_never_leave_a_nan_iterate():
    # Found in the architecture step: a singular step in joint coordinates (the narrow-limit
    # retry) made a NaN iterate, which surfaced as NonFiniteError, an *input* error.
    lim = np.array([[-1.2, 1.4], [-0.3, 1.1]] * 3)
    T = kin.forward(np.random.default_rng(7).uniform(-np.pi / 2, np.pi / 2, (300, 6)))[176:177]
    for task, dof in (("axis", 6), ("position", 4), ("position", 6), ("aim", 4)):
        res = ik.solve(T, dof, task=task, joint_limits=lim)
        assert np.all(np.isfinite(res.q))
        assert np.all((res.q >= lim[:, 0] - 1e-12) & (res.q <= lim[:, 1] + 1e-12))
        # whatever it claims is true by an independent FK
        err = np.linalg.norm(kin.forward(res.q)[..., :3, 3] - T[..., :3, 3], axis=-1)
        ok = res.status == ik.IKStatus.OK
        assert np.all(err[ok] <= 1e-6)
