"""The planner's clearance gain (issue 11, point 2): the arm's free motion, the roll about the
tool axis at 6 DoF, raises the body clearance of the points below
``confinement.clearance_goal_mm``.

Judged against truths of our own making: the same job planned with the gain off
(``clearance_goal_mm: 0``) is the "before"; the tolerances by the independent forward
kinematics of ``tests/oracle.py``; the written program by ``oracle.check_program`` (chord, axis,
limits, body clearance along the interpolated motion). The scene where the roll matters: the
paper's Fig. 8 line at 6 DoF with a wall of a box beside section 2, placed ``gap`` mm beyond
the required clearance of the default solution (rolling the arm about the fixed tool axis
swings section 2 away from it).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import oracle
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from hrsa_cam import kinematics as kin
from hrsa_cam import planner, redundancy
from hrsa_cam.cli import app, load_commands
from hrsa_cam.job import load_job

ROOT = Path(__file__).resolve().parents[1]
load_commands()

#: The Fig. 8 line of jobs/fig8_line.yaml, forced to 6 DoF, with keep-outs and a goal.
WALL_JOB = """version: 1
name: wall
robot:
  lengths_mm: [100, 100, 100]
  base: {{position_mm: [0, 0, 0], rpy_deg: [0, 0, 0]}}
  tool: {{type: flat}}
  body_radius_mm: 6
confinement:
  clearance_mm: 0.5
  clearance_goal_mm: {goal}
  keep_out: {keep}
tolerances: {{position_mm: 0.001, axis_deg: 0.001}}
operations:
  - name: line
    type: path
    strategy: 6
    hold_deg: [20, 30, -40, 25, 60, 35]
    points_mm: [[165.8399, 23.8075, 228.2040], [135.8399, 23.8075, 228.2040]]
    sample_interval_mm: 1
    project: false
    approach: false
    axis: {{mode: fixed, direction: [0.8500, 0.3741, 0.3708]}}
"""

#: Section 2 of the default solution reaches y = 19.0 mm between z = 95 and 182 mm; the tip
#: (y = 23.8) is above the wall.
SECTION2_Y_MM = 19.0


def _wall(gap_mm: float, z_lo: float = 100.0, z_hi: float = 170.0) -> str:
    y0 = SECTION2_Y_MM + 6.0 + 0.5 + gap_mm
    return (
        f"[{{type: box, center_mm: [50, {y0 + 50:.6f}, {(z_lo + z_hi) / 2:.6f}], "
        f"size_mm: [300, 100, {z_hi - z_lo:.6f}]}}]"
    )


def _plan(tmp: Path, goal: float, keep: str) -> tuple[object, planner.OperationPlan]:
    path = tmp / f"wall_{goal:g}.yaml"
    path.write_text(WALL_JOB.format(goal=goal, keep=keep))
    job = load_job(path)
    return job, planner.plan_operation(job, job.operations[0])


def _least(op: planner.OperationPlan) -> tuple[float, float]:
    """The least clearance (with the moves) and the least at the points' own joints."""
    assert op.pose_clearance is not None
    return float(np.min(op.clearance)), float(np.min(op.pose_clearance))


def _fk_errors(job, op: planner.OperationPlan) -> tuple[np.ndarray, np.ndarray]:
    """Tip position (mm) and tool-axis (rad) errors from the oracle's own FK (the wall job's
    base and tool are the identity)."""
    F = oracle.forward(oracle.joints_to_bending(op.q), job.robot.lengths)
    tp = op.toolpath
    pos = np.linalg.norm(F[:, :3, 3] - tp.positions, axis=1)
    cos = np.clip(np.einsum("ni,ni->n", F[:, :3, 2], tp.axes), -1.0, 1.0)
    return pos, np.arccos(cos)


def test_the_roll_moves_section_2_away_from_a_wall(tmp_path: Path) -> None:
    # Fails on main: there is no clearance_goal_mm (an unknown key) and no gain.
    keep = _wall(0.5)
    _, off = _plan(tmp_path, 0.0, keep)
    job, on = _plan(tmp_path, 5.0, keep)
    assert off.strategy_dof == on.strategy_dof == 6 and off.ok.all() and on.ok.all()
    before, after = _least(off), _least(on)
    assert before[1] == pytest.approx(0.5, abs=0.1)  # the wall was placed so
    # Strictly more, by a margin: the roll gains several mm here (4.7 when written).
    assert after[0] > before[0] + 2.0 and after[1] > before[1] + 2.0
    # The per-point gains say what happened: before = after - gained, where it moved.
    # The blade's least clear body point (section 3, where the contact exemption ends) hardly
    # moves with the roll: the gain may find nothing there, and must lose none (above).
    g = on.clearance_gained
    assert g is not None
    assert np.min(on.pose_clearance - g) == pytest.approx(before[1], abs=1e-9)
    # The task still holds (independent FK), within the joint limits; no motion mended
    # or left failing.
    pos, ax = _fk_errors(job, on)
    assert pos.max() <= 0.001 and ax.max() <= np.deg2rad(0.001)
    assert np.all(job.robot.within_limits(on.q))
    assert not on.violations and not on.inserted.any()
    # Smooth along the pass: the change in the bending vector grows by at most the ramp's
    # rate per point (up to the projection back onto the task), not in a step.
    dw = kin.to_bending_vector(on.q) - kin.to_bending_vector(off.q)
    assert np.abs(dw).max() > 0.05
    assert np.abs(np.diff(dw, axis=0)).max() <= 1.5 * redundancy.GAIN_RAMP_RAD


def test_the_written_program_passes_the_oracle(tmp_path: Path) -> None:
    # `hrsa plan` as a user runs it: the program it writes passes the independent oracle
    # (chord, axis, limits, the body's clearance along the interpolated motion), and the
    # report, the summary and the printed line agree on what was gained.
    path = tmp_path / "wall.yaml"
    path.write_text(WALL_JOB.format(goal=5.0, keep=_wall(0.5)))
    res = CliRunner().invoke(app, ["plan", str(path), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.stderr
    report = oracle.check_program(tmp_path / "out" / "wall.ngc", path, n=16)
    assert report.ok, report.failing()
    summary = json.loads((tmp_path / "out" / "wall.summary.json").read_text())
    gain = summary["operations"][0]["clearance_gain"]
    before, after = gain["min_pose_clearance_before_mm"], gain["min_pose_clearance_after_mm"]
    assert after > before + 2.0 and gain["points"] > 0 and gain["max_gained_mm"] > 2.0
    line = f"clearance gained: line: least at the points {before:.3f} -> {after:.3f} mm"
    assert line in res.stderr
    with (tmp_path / "out" / "wall.report.csv").open() as f:
        rows = list(csv.DictReader(f))
    pose = np.array([float(r["pose_clearance_mm"]) for r in rows])
    gained = np.array([float(r["clearance_gained_mm"]) for r in rows])
    assert np.count_nonzero(gained) == gain["points"]
    assert np.min(pose - gained) == pytest.approx(before, abs=2e-3)  # 3-decimal cells


@settings(max_examples=6, deadline=None, derandomize=True)
@given(
    gap=st.floats(0.2, 6.0),
    z_lo=st.floats(95.0, 140.0),
    height=st.floats(20.0, 80.0),
)
def test_the_gain_never_lowers_the_least_clearance(gap: float, z_lo: float, height: float) -> None:
    # An invariant over walls beside section 2 of any gap and height: with the gain, the
    # least clearance (with the moves, and at the points) is no lower than without it, and
    # every point still serves.
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        keep = _wall(gap, z_lo, z_lo + height)
        _, off = _plan(Path(d), 0.0, keep)
        job, on = _plan(Path(d), 5.0, keep)
    assert np.count_nonzero(on.ok) >= np.count_nonzero(off.ok)
    b, a = _least(off), _least(on)
    assert a[0] >= b[0] - 1e-9 and a[1] >= b[1] - 1e-9
    pos, ax = _fk_errors(job, on)
    assert pos.max() <= 0.001 and ax.max() <= np.deg2rad(0.001)


def test_the_blade_example_loses_no_clearance_and_keeps_its_tolerances(tmp_path: Path) -> None:
    spec = (ROOT / "jobs" / "blade_raster.yaml").read_text()
    off_path = tmp_path / "blade_off.yaml"
    off_path.write_text(
        spec.replace("mesh: blade.stl", f"mesh: {ROOT / 'jobs' / 'blade.stl'}").replace(
            "  clearance_mm: 2 ", "  clearance_goal_mm: 0\n  clearance_mm: 2 "
        )
    )
    job_off = load_job(off_path)
    assert float(job_off.spec.confinement.clearance_goal_mm) == 0.0
    job = load_job(ROOT / "jobs" / "blade_raster.yaml")
    off = planner.plan_operation(job_off, job_off.operations[0])
    on = planner.plan_operation(job, job.operations[0])
    assert on.ok.all() and off.ok.all()
    b, a = _least(off), _least(on)
    assert a[0] >= b[0] - 1e-9 and a[1] >= b[1] - 1e-9
    # The blade's least clear body point (section 3, where the contact exemption ends) hardly
    # moves with the roll: the gain may find nothing there, and must lose none (above).
    g = on.clearance_gained
    assert g is not None
    assert np.min(on.pose_clearance - g) == pytest.approx(b[1], abs=1e-9)
    # The tolerances by the oracle's FK (the blade's base and tool are not the identity).
    F = job.robot.base @ oracle.forward(oracle.joints_to_bending(on.q), job.robot.lengths)
    F = F @ job.robot.tool
    tp = on.toolpath
    pos = np.linalg.norm(F[:, :3, 3] - tp.positions, axis=1)
    ax = np.arccos(np.clip(np.einsum("ni,ni->n", F[:, :3, 2], tp.axes), -1.0, 1.0))
    assert pos.max() <= 0.01 and np.all(ax <= tp.axis_tol + 1e-12)


def test_a_gain_that_serves_fewer_points_is_dropped(tmp_path: Path, monkeypatch) -> None:
    # A planted fault: the gained joints of one point pushed off its target. The plan must
    # fall back to the joints before the gain (all served), and report no gain.
    keep = _wall(0.5)
    _, off = _plan(tmp_path, 0.0, keep)
    real = planner._gain_clearance

    def spoiled(att, tp, op, job, tol):
        new, gained = real(att, tp, op, job, tol)
        q = new.q.copy()
        q[len(q) // 2] += 0.05
        return planner._judge_cut(tp, q, job, tol, new.dof), gained

    monkeypatch.setattr(planner, "_gain_clearance", spoiled)
    _, on = _plan(tmp_path, 5.0, keep)
    assert on.ok.all() and np.array_equal(on.q, off.q)
    assert on.clearance_gained is not None and not np.any(on.clearance_gained)
