"""Issue 11 point 3: local repair. A pass that still collides after the repair windows is
served on a stretch around its colliding points (``planner._serve_passes``), not whole: the
work of ``redundancy.serve_path`` (candidates from every start, their certified clearance,
the choice along the pass) follows the failures, not the length of the pass. Checked by
counting the targets ``serve_path`` is handed (not by timing), and the result by the oracle's
own forward kinematics (``tests/oracle.py``) and the certified body clearance."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import oracle
import pytest

from hrsa_cam import ik, planner, redundancy
from hrsa_cam import kinematics as kin
from hrsa_cam.job import Job, load_job
from hrsa_cam.kinds import PointKind
from hrsa_cam.toolpath import ToolPath, build

if TYPE_CHECKING:
    from conftest import JobFolder

BLADE = Path(__file__).resolve().parents[1] / "jobs" / "blade_raster.yaml"

# The channel of issue 11 on boxes (as tests/test_planner.py): walls at x = +-10 mm around
# section 1 (z < 95 mm); the body 6 mm in radius.
WALLS = [
    {"type": "box", "center_mm": [55, 0, 42.5], "size_mm": [90, 400, 105]},
    {"type": "box", "center_mm": [-55, 0, 42.5], "size_mm": [90, 400, 105]},
]


def _channel_job(folder: JobFolder) -> Job:
    spec = {
        "version": 1,
        "name": "channel",
        "robot": {"tool": {"type": "ball", "radius_mm": 3}, "body_radius_mm": 6},
        "confinement": {
            "clearance_mm": 0.5,
            "tip_exempt_mm": 0,
            "include_part": False,
            "max_dof": 6,
            "keep_out": WALLS,
        },
        "tolerances": {"position_mm": 0.01, "axis_deg": 0.5, "path_mm": 0.05},
        "operations": [
            {
                "name": "channel",
                "type": "path",
                "strategy": 6,
                "points_mm": [[0, 0, 250], [1, 0, 250]],
                "sample_interval_mm": 1,
                "project": False,
                "approach": False,
                "axis": {"mode": "fixed", "direction": [0, 0, 1]},
            }
        ],
    }
    return load_job(folder.job(spec))


def _long_pass(job: Job, n: int) -> tuple[ToolPath, np.ndarray]:
    """One cutting pass of ``n`` points along the FK of a line in the bending vector with
    section 1 straight (clear of the walls by 3.5 mm), and its clear joints (a 4-DoF path
    solve, which a 6-DoF plan may use)."""
    t = np.linspace(0, 1, n)[:, None]
    w = np.array([0, 0, 0.5, 0.3, -0.2, 0.4]) + t * np.array([0, 0, -0.9, 0.1, 0.5, -0.6])
    F = job.robot.tool_pose(kin.from_bending_vector(w))
    tp = ToolPath(
        positions=F[:, :3, 3].copy(),
        axes=F[:, :3, 2].copy(),
        kinds=np.full(n, PointKind.CUT, np.int8),
        passes=np.zeros(n, np.int32),
        normals=np.zeros((n, 3)),
        touching=np.zeros(n, bool),
        axis_tol=np.full(n, np.radians(0.5)),
    )
    T = job.robot.to_stage_frame(tp.poses())
    q = ik.solve_path(T, 4, task="axis", q_start=np.zeros(6)).q
    return tp, q


@pytest.mark.parametrize("n", [300, 1200])
def test_a_colliding_cluster_is_served_at_the_cost_of_its_window(
    job_folder: JobFolder, n: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Fails on the code before: the pass was served whole (n targets to serve_path).
    job = _channel_job(job_folder)
    op = job.operations[0]
    tol = job.tolerances_for(op)
    tp, q = _long_pass(job, n)
    T = job.robot.to_stage_frame(tp.poses())
    conf = job.confinement
    assert conf.body_clearance(job.robot, q).clearance.min() > 3.0
    # A cluster of 5 points two thirds along the pass planted on the default 6-DoF branch,
    # which reaches the targets but bends section 1 into a wall.
    cluster = np.arange(2 * n // 3, 2 * n // 3 + 5)
    bent = ik.solve(T[cluster], 6, task="axis", seed=np.tile([0.3, 0.3, 0, 0, 0, 0], (5, 1))).q
    assert np.all(conf.body_clearance(job.robot, bent).clearance < 0)
    q[cluster] = bent
    att = planner._judge_cut(tp, q, job, tol, 6)
    collision = planner.REASONS.index("collision")
    assert set(np.flatnonzero(att.reason == collision)) >= set(cluster)
    assert np.all(att.ok[: cluster[0] - 1])
    handed: list[int] = []
    configurations: list[int] = []
    real, real_clearance = redundancy.serve_path, type(conf).body_clearance

    def counting(targets: np.ndarray, *a: object, **k: object) -> redundancy.ServedPath:
        handed.append(len(targets))
        return real(targets, *a, **k)  # type: ignore[arg-type]

    def clearance(self: object, robot: object, q: np.ndarray, *a: object, **k: object) -> object:
        configurations.append(len(q))
        return real_clearance(self, robot, q, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(redundancy, "serve_path", counting)
    monkeypatch.setattr(type(conf), "body_clearance", clearance)
    how = planner._repair_how(tp, op, job, tol)  # its confinement is conf, counted
    got = planner._serve_passes(att, tp, T, planner._within_pass(tp), job, tol, how)
    monkeypatch.undo()
    # The stretch of +-points // 2 around the cluster (planner.SERVE_STAGES[0]), whatever the
    # pass's length; the body clearance of its candidates and of the stretch's judgement.
    stretch = 5 + planner.SERVE_STAGES[0][0]
    assert handed == [stretch]
    print(f"n = {n}: serve_path handed {handed}, body clearance of {sum(configurations)}")
    assert sum(configurations) < 12 * (stretch + 2)
    assert got.ok.all()
    # The oracle's own FK: tip and axis within tolerance; the joints in their limits; the
    # certified body clearance at every point; no branch change along the pass.
    F = job.robot.base @ oracle.forward(oracle.joints_to_bending(got.q), job.robot.lengths)
    F = F @ job.robot.tool
    assert np.linalg.norm(F[:, :3, 3] - tp.positions, axis=1).max() <= tol.position_mm
    cos = np.clip(np.einsum("ni,ni->n", F[:, :3, 2], tp.axes), -1.0, 1.0)
    assert np.arccos(cos).max() <= np.radians(0.5)
    lim = job.robot.joint_limits
    assert np.all((got.q >= lim[:, 0] - 1e-12) & (got.q <= lim[:, 1] + 1e-12))
    assert conf.body_clearance(job.robot, got.q).clearance.min() >= 0.0
    steps = np.linalg.norm(np.diff(kin.to_bending_vector(got.q), axis=0), axis=1)
    assert steps.max() < 0.2


def test_carried_stretches_served_together_are_each_served_as_alone(monkeypatch):
    # planner._served_stretches serves the carried stretches of several passes as the passes of
    # one serve_path call (planner.SERVE_PIECE_POINTS): the IK per target and the choice per
    # pass must not couple them. Each stretch is compared with its own call (a piece size of 1
    # point makes one call per stretch), and every chosen point is checked by the oracle's FK.
    job = load_job(BLADE)
    op = job.operations[0]
    tp = build(op, job)
    tol = job.tolerances_for(op)
    att = planner._attempt(tp, op, job, tol, 6)
    starts = np.flatnonzero(np.r_[True, tp.passes[1:] != tp.passes[:-1]])
    assert len(starts) >= 6
    win = np.array([[starts[i] + 2, starts[i] + 12] for i in (1, 3, 5)])
    how = planner._repair_how(tp, op, job, tol)
    T = job.robot.to_stage_frame(tp.poses())
    args = (att, tp, T, planner._within_pass(tp), job, how, win, True)
    handed: list[int] = []
    real = redundancy.serve_path

    def counting(targets: np.ndarray, *a: object, **k: object) -> redundancy.ServedPath:
        handed.append(len(targets))
        return real(targets, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(redundancy, "serve_path", counting)
    together = planner._served_stretches(*args)
    assert handed == [30]  # one call for the three stretches
    monkeypatch.setattr(planner, "SERVE_PIECE_POINTS", 1)
    alone = planner._served_stretches(*args)
    assert handed == [30, 10, 10, 10]
    for (a, b), t, s in zip(win.tolist(), together, alone, strict=True):
        assert np.array_equal(t.q, s.q) and np.array_equal(t.switch, s.switch)
        assert t.ok.all()
        F = job.robot.base @ oracle.forward(oracle.joints_to_bending(t.q), job.robot.lengths)
        F = F @ job.robot.tool
        assert np.linalg.norm(F[:, :3, 3] - tp.positions[a:b], axis=1).max() <= tol.position_mm
