"""hrsa_cam.redundancy against independent truths: FK of the returned joints, brute-force
enumeration of the pass choice, the closed-form optimum of a straight channel, and counts of
the IK work a local repair does."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hrsa_cam import ik
from hrsa_cam import kinematics as kin
from hrsa_cam import redundancy as rd
from hrsa_cam.confinement import Box, Confinement
from hrsa_cam.geometry import angle_between
from hrsa_cam.robot import Robot

ROBOT = Robot(body_radius=np.full(3, 6.0))


def _targets(n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Reachable axis targets (stage frame): FK of random joints inside the limits."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.2, 1.2, size=(n, 6))
    return kin.forward(q, ROBOT.lengths) @ ROBOT.tool, q


def _fk_errors(q: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = ROBOT.tool_pose(q)
    Tp = ROBOT.base @ T
    return (
        np.linalg.norm(F[..., :3, 3] - Tp[..., :3, 3], axis=-1),
        angle_between(F[..., :3, 2], Tp[..., :3, 2]),
    )


# --------------------------------------------------------------------------- candidates


def test_candidates_are_distinct_solutions_by_independent_fk() -> None:
    T, _ = _targets(40)
    c = rd.candidates(T, 6, ROBOT, task="axis", k=6)
    assert c.q.shape == (40, 6, 6) and c.valid.shape == (40, 6)
    pos, ang = _fk_errors(c.q, T[:, None])
    assert np.all(pos[c.valid] <= 0.01) and np.all(ang[c.valid] <= np.deg2rad(0.5) + 1e-12)
    assert np.all(ROBOT.within_limits(c.q[c.valid]))
    for i in range(40):
        w = c.w[i][c.valid[i]]
        d = np.max(np.abs(w[:, None] - w[None]), axis=-1) + np.eye(len(w)) * 1e9
        assert np.all(d > rd.DISTINCT_RAD)
    # A redundant arm has a family of solutions: the starts find several.
    assert np.mean(c.valid.sum(axis=1)) >= 3


def test_candidates_keep_a_given_solution_as_seed() -> None:
    T, q = _targets(20, seed=5)
    c = rd.candidates(T, 6, ROBOT, extra_seeds=q[:, None], k=4, cold=False, lower=False)
    w_true = kin.to_bending_vector(q)
    d = np.max(np.abs(c.w - w_true[:, None]), axis=-1)
    assert np.all(np.min(np.where(c.valid, d, np.inf), axis=1) < 1e-6)


def test_candidates_judge_clearance() -> None:
    T, _ = _targets(10, seed=8)
    wall = Box.from_bounds([-500, -500, 0], [500, 500, 1])  # the base sits on it
    conf = Confinement((wall,))
    c = rd.candidates(T, 6, ROBOT, confinement=conf)
    assert not np.any(c.valid)
    assert np.all(np.nan_to_num(c.clearance, nan=-1.0) < 0)


@pytest.mark.parametrize("seed", [8, 9])
def test_candidates_compute_only_the_clearances_that_change_the_pick(monkeypatch, seed) -> None:
    # Starts that land on one branch need one clearance: the others, within DISTINCT_RAD of a
    # valid picked one, are never picked. The pick, and every clearance it reports, equal those
    # of computing the clearance of every FK-valid solution (the shadow test disabled).
    T, q = _targets(60, seed=seed)
    rng = np.random.default_rng(seed)
    near = q[:, None] + rng.normal(scale=0.003, size=(60, 3, 6))  # one branch, three starts
    wall = Box.from_bounds([-500, -500, 150], [500, 500, 151])  # some bends cross z = 150
    conf = Confinement((wall,), clearance_mm=0.5)
    counted = []
    real = Confinement.body_clearance

    def counting(self, robot, qq, *a, **k):
        counted.append(len(qq))
        return real(self, robot, qq, *a, **k)

    monkeypatch.setattr(Confinement, "body_clearance", counting)
    how = dict(extra_seeds=near, k=4, confinement=conf)
    lazy = rd.candidates(T, 6, ROBOT, **how)
    n_lazy, counted[:] = sum(counted), []
    monkeypatch.setattr(rd, "_shadowed", lambda w, by: np.zeros(by.shape, dtype=bool))
    full = rd.candidates(T, 6, ROBOT, **how)
    assert sum(counted) > n_lazy  # the lazy pick skipped some
    assert lazy.valid.any() and not lazy.valid.all()
    for name in ("q", "w", "valid", "position_error", "angle_error", "clearance", "limit_margin"):
        np.testing.assert_array_equal(getattr(lazy, name), getattr(full, name), err_msg=name)


# --------------------------------------------------------------------------- the pass DP


def _path_cost(w, unary, path, allow, cost: rd.PassCost) -> float:
    total = unary[0, path[0]]
    for t in range(1, len(path)):
        d = w[t, path[t]] - w[t - 1, path[t - 1]]
        total += cost.motion * float(d @ d) + unary[t, path[t]]
        if np.linalg.norm(d) > cost.switch_rad:
            total += cost.switch if allow[t] else np.inf
    return total


@pytest.mark.parametrize("seed", range(6))
def test_choose_along_pass_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    N, K = 6, 3
    w = rng.normal(scale=0.15, size=(N, K, 6))
    valid = rng.random((N, K)) > 0.2
    valid[:, 0] |= ~valid.any(axis=1)
    clearance = rng.uniform(-1, 6, size=(N, K))
    valid &= clearance >= 0
    valid[np.arange(N), np.argmax(clearance, axis=1)] = True
    margin = rng.uniform(0, 0.5, size=(N, K))
    allow = rng.random(N) > 0.5
    cost = rd.PassCost(switch_rad=0.3, switch=2.0)
    got = rd.choose_along_pass(
        w, valid, clearance=clearance, limit_margin=margin, link_allowed=allow, cost=cost
    )
    unary = np.where(
        valid,
        cost.clearance * np.maximum(0, cost.clear_soft_mm - clearance) ** 2
        + cost.limit * np.maximum(0, cost.limit_soft_rad - margin) ** 2,
        np.inf,
    )
    best = min(_path_cost(w, unary, p, allow, cost) for p in itertools.product(range(K), repeat=N))
    if np.isfinite(best):
        assert not got.broken.any()
        assert _path_cost(w, unary, got.index, allow, cost) == pytest.approx(best, rel=1e-12)
        assert got.cost[-1] == pytest.approx(best, rel=1e-12)


def test_choose_along_pass_switches_only_where_allowed() -> None:
    # Two branches 1 rad apart; branch 1 is invalid up to point 2, branch 0 from point 5.
    N = 10
    w = np.zeros((N, 2, 6))
    w[:, 1, 0] = 1.0
    valid = np.ones((N, 2), bool)
    valid[:3, 1] = False
    valid[5:, 0] = False
    allow = np.zeros(N, bool)
    allow[3] = True
    got = rd.choose_along_pass(w, valid, link_allowed=allow)
    assert got.index.tolist() == [0, 0, 0, 1, 1, 1, 1, 1, 1, 1]
    assert np.flatnonzero(got.switch).tolist() == [3]
    none = rd.choose_along_pass(w, valid)
    assert np.flatnonzero(none.broken).tolist() == [5]
    assert none.index.tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]
    assert not none.switch.any()


def test_choose_along_pass_passes_are_independent() -> None:
    rng = np.random.default_rng(1)
    w = rng.normal(scale=0.1, size=(30, 4, 6))
    valid = rng.random((30, 4)) > 0.3
    valid[:, 0] = True
    passes = np.repeat([0, 1, 2], [7, 15, 8])
    together = rd.choose_along_pass(w, valid, passes=passes)
    for p in range(3):
        m = passes == p
        alone = rd.choose_along_pass(w[m], valid[m])
        assert together.index[m].tolist() == alone.index.tolist()


# --------------------------------------------------------------------------- clearance


def _channel(phi0: float, gap_mm: float = 1.0):
    """A 6-DoF axis target on the base axis, solved as an S in the plane at azimuth
    ``phi0``, between walls x = +-a that leave ``gap_mm`` of the required clearance."""
    w_seed = np.array([0.4, 0.0, -0.8, 0.0, 0.4, 0.0])
    c, s = np.cos(phi0), np.sin(phi0)
    rot = np.kron(np.eye(3), np.array([[c, -s], [s, c]]))
    T = np.eye(4)
    T[2, 3] = 280.0
    res = ik.solve(T, 6, seed=kin.from_bending_vector(rot @ w_seed), restarts=0, task="axis")
    assert res.success
    q = res.q[None]
    x = kin.backbone(q, ROBOT.lengths, 201).points[..., 0]
    margin = 0.5
    a = float(np.abs(x).max()) + 6.0 + margin + gap_mm
    walls = (
        Box.from_bounds([a, -400, -50], [a + 100, 400, 400]),
        Box.from_bounds([-a - 100, -400, -50], [-a, 400, 400]),
    )
    return q, T[None], Confinement(walls, clearance_mm=margin), a - 6.0 - margin


@pytest.mark.parametrize("phi0", [0.0, 0.3, -2.5])
def test_improve_clearance_centres_the_arm_in_a_channel(phi0: float) -> None:
    # Rolling the S about the base axis keeps the task; the clearance to walls x = +-a is
    # a - |x| - r - margin, largest (a - r - margin: closed form) with the S in the y-z
    # plane. phi0 = 0 is a stationary point of the clearance (the S faces the walls).
    q, T, conf, optimum = _channel(phi0)
    got = rd.improve_clearance(q, T, ROBOT, conf, task="axis", dof=6)
    # The walls were placed 1 mm beyond the default solution's required clearance.
    assert got.before[0] == pytest.approx(1.0, abs=0.06)
    assert got.after[0] == pytest.approx(optimum, abs=0.05)
    assert got.gained[0] == pytest.approx(got.after[0] - got.before[0])
    assert got.moved[0]
    pos, ang = _fk_errors(got.q, T)
    assert pos[0] <= 0.01 and ang[0] <= np.deg2rad(0.5)
    # The S now lies in the y-z plane: no backbone point off x = 0 by more than a hair.
    x = kin.backbone(got.q, ROBOT.lengths, 101).points[..., 0]
    assert np.abs(x).max() < 1.0


def test_improve_clearance_leaves_pose_tasks_alone() -> None:
    q, T, conf, _ = _channel(0.3)
    got = rd.improve_clearance(q, T, ROBOT, conf, task="pose", dof=6)
    assert not got.moved[0] and np.array_equal(got.q, q)


# --------------------------------------------------------------------------- repair


def _line_path(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Axis targets along the FK of a smooth joint curve (reachable), solved along the path."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    w = np.array([0.3, 0.1, -0.5, 0.2, 0.4, -0.1]) + t * np.array([-0.2, 0.3, 0.4, 0.1, -0.3, 0.2])
    T = kin.forward_bending(w, ROBOT.lengths) @ ROBOT.tool
    res = ik.solve_path(T, 6, task="axis")
    assert res.success.all()
    return T, res.q


@pytest.mark.parametrize("n", [60, 600])
def test_repair_window_cost_does_not_grow_with_the_path(n: int, monkeypatch) -> None:
    T, q = _line_path(n)
    bad = n // 2
    q = q.copy()
    q[bad] = q[bad] + 0.3  # a planted failure: far off the target
    ok = np.ones(n, bool)
    ok[bad] = False
    solved = []
    real = ik.solve

    def counting(targets, *a, **k):
        solved.append(len(np.asarray(targets)))
        return real(targets, *a, **k)

    monkeypatch.setattr(ik, "solve", counting)
    got = rd.repair_window(T, q, ok, 6, ROBOT, window=3)
    assert got.windows.tolist() == [[bad - 3, bad + 4]]
    assert sum(solved) == got.solved
    # 7 points x (1 cold + the lower solve + 3 seeds + the lower's result + 9 family)
    # starts: not a function of n.
    assert got.solved == 7 * 15
    assert got.ok.all()
    pos, ang = _fk_errors(got.q, T)
    assert pos.max() <= 0.01 and ang.max() <= np.deg2rad(0.5)
    assert np.array_equal(got.q[: bad - 3], q[: bad - 3])
    # The repaired stretch joins its neighbours on their branch: small steps in w.
    w = kin.to_bending_vector(got.q)
    assert np.max(np.abs(np.diff(w[bad - 4 : bad + 5], axis=0))) < 0.05


# --------------------------------------------------------------------------- the channel


def test_serve_path_threads_a_channel_at_6_dof() -> None:
    # Issue 11's case, rebuilt on boxes: walls at x = +-10 mm around section 1 (z < 95 mm).
    # The 4-DoF path (section 1 held straight) is clear by 10 - 6 - 0.5 = 3.5 mm, the most any
    # configuration can have (the base sits centred); the default 6-DoF path solve bends
    # section 1 into the walls. serve_path at 6 DoF must find the clear branch.
    conf = Confinement(
        (
            Box.from_bounds([10, -200, -10], [100, 200, 95]),
            Box.from_bounds([-100, -200, -10], [-10, 200, 95]),
        ),
        clearance_mm=0.5,
    )
    t = np.linspace(0, 1, 39)[:, None]
    w = np.array([0, 0, 0.5, 0.3, -0.2, 0.4]) + t * np.array([0, 0, -0.9, 0.1, 0.5, -0.6])
    T = kin.forward_bending(w, ROBOT.lengths) @ ROBOT.tool
    default = ik.solve_path(T, 6, task="axis")
    assert np.count_nonzero(conf.body_clearance(ROBOT, default.q).clearance < 0) > 10
    got = rd.serve_path(T, 6, ROBOT, conf)
    assert got.ok.all() and not got.switch.any()
    pos, ang = _fk_errors(got.q, T)
    assert pos.max() <= 0.01 and ang.max() <= np.deg2rad(0.5)
    c = conf.body_clearance(ROBOT, got.q).clearance
    assert c.min() >= 3.5 - 0.1 and c.max() <= 3.5 + 0.05
    assert np.max(np.abs(np.diff(kin.to_bending_vector(got.q), axis=0))) < 0.1


def test_candidates_at_4_dof_hold_section_1_bit_for_bit() -> None:
    hold = np.array([0.3, 0.2, 0.0, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(4)
    q = np.column_stack([np.tile(hold[:2], (15, 1)), rng.uniform(-1, 1, size=(15, 4))])
    T = kin.forward(q, ROBOT.lengths) @ ROBOT.tool
    c = rd.candidates(T, 4, ROBOT, hold=hold, k=4)
    assert c.any_valid.all()
    assert np.array_equal(c.q[..., :2], np.broadcast_to(hold[:2], c.q[..., :2].shape))


def test_improve_clearance_never_loses_clearance_or_the_task() -> None:
    # Random reachable axis targets beside a box: whatever moves, the certified clearance is
    # not lower and the independent FK still meets the tolerances.
    T, q = _targets(30, seed=12)
    tips = (ROBOT.base @ T)[:, :3, 3]
    mid = tips.mean(axis=0)
    box = Box.from_bounds(mid + np.array([20, -60, -200]), mid + np.array([80, 60, 0]))
    conf = Confinement((box,), clearance_mm=0.5)
    got = rd.improve_clearance(q, T, ROBOT, conf, steps=10)
    again = conf.body_clearance(ROBOT, got.q).clearance
    assert np.all(again >= got.before - 1e-9)
    assert np.allclose(again, got.after)
    pos, ang = _fk_errors(got.q, T)
    assert pos.max() <= 0.01 and ang.max() <= np.deg2rad(0.5)
    assert np.all(ROBOT.within_limits(got.q))
    assert np.all(got.gained[got.moved] > 0) and np.all(got.gained[~got.moved] == 0)
    assert got.moved.sum() >= 10  # (21 of 30 when written, up to 25 mm gained)


def test_the_gain_objective_keeps_the_body_clear_at_a_touching_point():
    """At a point where the tool touches the part, only the exempt tip samples may touch: the
    smooth objective's clearance part is the soft minimum of the other samples' terms (signed
    distance from the part less body radius and margin), within tau log J below their true
    minimum, not an empty row (it read every touching row as nothing to keep clear of)."""
    from pathlib import Path

    import trimesh

    from hrsa_cam import planner
    from hrsa_cam.job import load_job

    job = load_job(Path(__file__).parents[1] / "jobs" / "blade_raster.yaml")
    assert len(job.spec.confinement.keep_out) == 0  # the part is the only keep-out
    plan = planner.plan_operation(job, job.operations[0])
    i = int(np.flatnonzero(plan.toolpath.touching)[0])
    robot, tau = job.robot, 0.5
    w = kin.to_bending_vector(robot.actual_joints(plan.q[i : i + 1]))
    rows = np.array([0])
    soft = rd._Soft(robot, job.confinement, np.arange(6), np.array([True]), 16, tau, 10.0)
    c, _ = soft.terms(w, rows)
    off = soft.offsets(rows)[0]
    exempt = ~np.isfinite(off)
    assert exempt.any() and (~exempt).any()
    assert np.all(c[0, exempt] == np.inf)
    # Independent: the part's signed distance at the other backbone samples, from trimesh
    # (positive inside there).
    pts = soft.body(w)[0][~exempt]
    true = float(np.min(-trimesh.proximity.signed_distance(job.part, pts) - off[~exempt]))
    got = float(rd._softmin(c, tau)[0][0])
    assert true - tau * np.log(len(pts)) - 1e-6 <= got <= true + 1e-6
