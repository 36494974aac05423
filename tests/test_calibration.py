"""Calibration: the Robot's commanded/actual mapping, the exact Jacobian against finite
differences, recovery of a perturbed model from noisy measurements with outliers, honest
reports of what a set of measurements cannot determine, the CSV reader and the CLI."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from hrsa_cam import calibration as cal
from hrsa_cam import ik
from hrsa_cam import kinematics as kin
from hrsa_cam.cli import app, load_commands
from hrsa_cam.confinement import Box, Confinement
from hrsa_cam.exceptions import InputError
from hrsa_cam.job import load_job
from hrsa_cam.robot import Robot, tool_frame

NOISE_MM = 0.02
#: Size of the perturbation of each parameter (mm, rad, 1) in the synthetic truths.
PERTURB = np.array([0.5] * 3 + [1.0] * 3 + [0.01] * 3 + [0.5] * 3 + [0.03] * 3 + [0.02] * 3)


def _nominal() -> Robot:
    base = np.eye(4)
    base[:3, :3] = Rotation.from_euler("xyz", [5, -10, 20], degrees=True).as_matrix()
    base[:3, 3] = [10, -20, -250]
    return Robot(base=base, tool=tool_frame([0, 0, 15], [0, 0, 1]))


def _truth(nominal: Robot, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cal.robot_params(nominal) + rng.standard_normal(18) * PERTURB


def _canonical(p: np.ndarray) -> np.ndarray:
    """The same arm in the calibration's gauge (base roll about its own z held): take the
    twist about z out of the base rotation, add it to every direction offset and turn the tool
    offset by it (module docstring of hrsa_cam.calibration)."""
    R = Rotation.from_rotvec(p[6:9])
    _, _, z, w = R.as_quat()
    twist = 2 * math.atan2(z, w)
    Rz = Rotation.from_rotvec([0, 0, twist])
    out = p.copy()
    out[6:9] = (R * Rz.inv()).as_rotvec()
    out[9:12] = Rz.as_matrix() @ p[9:12]
    out[15:18] += twist
    return out


def _measure(p: np.ndarray, nominal: Robot, q: np.ndarray, seed: int, axis: bool = False):
    rng = np.random.default_rng(seed)
    tip, ax = cal.predict(p, nominal, q)
    tip = tip + rng.normal(0, NOISE_MM, tip.shape)
    return cal.Measurements.from_arrays(q, tip, ax if axis else None)


# --------------------------------------------------------------------------- the Robot


def test_robot_mapping_matches_the_joint_definition_and_inverts():
    rng = np.random.default_rng(0)
    robot = Robot(bend_gain=[1.05, 0.9, 1.2], direction_offset=[0.1, -0.2, 0.3])
    q = rng.uniform(-1.4, 1.4, (50, 6))
    qa = robot.actual_joints(q)
    # actual qb = gain qb_cmd, actual qd = qd_cmd + offset, by definition
    np.testing.assert_allclose(qa[:, 1::2], q[:, 1::2] * [1.05, 0.9, 1.2], rtol=1e-15)
    np.testing.assert_allclose(qa[:, 0::2], q[:, 0::2] + [0.1, -0.2, 0.3], atol=1e-15)
    np.testing.assert_allclose(robot.commanded_joints(qa), q, atol=1e-14)
    # the linear map in bending vectors is the same thing
    w = kin.to_bending_vector(q)
    np.testing.assert_allclose(robot.actual_bending(w), kin.to_bending_vector(qa), atol=1e-14)
    np.testing.assert_allclose(robot.commanded_bending(robot.actual_bending(w)), w, atol=1e-14)
    np.testing.assert_allclose(robot.commanded_tool_pose(q), robot.tool_pose(qa), atol=1e-12)
    assert robot.is_calibrated and not Robot().is_calibrated
    np.testing.assert_array_equal(Robot().commanded_tool_pose(q), Robot().tool_pose(q))


def test_robot_rejects_bad_gains():
    with pytest.raises(InputError, match="bend_gain"):
        Robot(bend_gain=[1.0, 0.0, 1.0])
    with pytest.raises(InputError, match="direction_offset"):
        Robot(direction_offset=[0.0, np.nan, 0.0])


def test_job_calibration_block_reaches_the_robot_and_is_bounded(tmp_path: Path):
    text = (
        "version: 1\nname: c\nrobot:\n  calibration:\n    bend_gain: [1.1, 0.95, 1.0]\n"
        "    direction_offset_deg: [2, -3, 0]\noperations:\n  - name: p\n    type: path\n"
        "    points_mm: [[0, 0, 300], [0, 1, 300]]\n    sample_interval_mm: 1\n"
        "    axis: {mode: fixed, direction: [0, 0, 1]}\n"
    )
    (tmp_path / "j.yaml").write_text(text)
    robot = load_job(tmp_path / "j.yaml").robot
    np.testing.assert_allclose(robot.bend_gain, [1.1, 0.95, 1.0])
    np.testing.assert_allclose(np.degrees(robot.direction_offset), [2, -3, 0])
    (tmp_path / "bad.yaml").write_text(text.replace("1.1, 0.95", "3.0, 0.95"))
    with pytest.raises(InputError, match=r"bad.yaml:5: robot.calibration.bend_gain.0"):
        load_job(tmp_path / "bad.yaml")


# --------------------------------------------------------------------------- the model


def test_jacobian_matches_central_differences():
    nominal = _nominal()
    nominal = dataclasses.replace(nominal, tool=tool_frame([1, 2, 15], [0.2, 0.1, 1.0]))
    p = _truth(nominal, 1) + np.r_[np.zeros(6), 0.05, -0.03, 0.04, np.zeros(9)]
    rng = np.random.default_rng(2)
    q = rng.uniform(-1.5, 1.5, (8, 6))
    q[0, 1::2] = 0.0  # all straight
    q[1, 1] = 0.0
    Jp, Ja = cal.jacobians(p, nominal, q)
    h = 1e-6
    for i in range(18):
        dp = np.zeros(18)
        dp[i] = h
        tp, ap = cal.predict(p + dp, nominal, q)
        tm, am = cal.predict(p - dp, nominal, q)
        np.testing.assert_allclose(Jp[:, :, i], (tp - tm) / (2 * h), atol=2e-7, err_msg=str(i))
        np.testing.assert_allclose(Ja[:, :, i], (ap - am) / (2 * h), atol=2e-9, err_msg=str(i))


def test_gauge_equivalent_models_predict_the_same_tips():
    nominal = _nominal()
    p = _truth(nominal, 3)
    p[8] = 0.04  # a real twist about the base z
    q = np.random.default_rng(4).uniform(-1.5, 1.5, (20, 6))
    c = _canonical(p)
    assert abs(c[8]) < 1e-12
    np.testing.assert_allclose(
        cal.predict(c, nominal, q)[0], cal.predict(p, nominal, q)[0], atol=1e-9
    )


# --------------------------------------------------------------------------- the fit


def test_recovers_every_parameter_within_three_std_and_flags_the_outliers():
    nominal = _nominal()
    truth = _truth(nominal, 5)
    q = np.random.default_rng(6).uniform(-1.35, 1.35, (150, 6))
    m = _measure(truth, nominal, q, 7)
    planted = [10, 60, 111]
    m.tip[planted] += [[2.0, 0, 0], [0, -1.5, 0.5], [0, 0, 3.0]]
    res = cal.calibrate(nominal, m)
    assert res.unidentifiable == ()
    assert res.outliers == tuple(m.lines[planted])
    want = _canonical(truth)
    fitted = [i for i in range(18) if i != 8]  # base.rz: the gauge, held
    z = (res.params[fitted] - want[fitted]) / res.std[fitted]
    assert np.all(np.abs(z) < 3), dict(
        zip(np.array(cal.PARAM_NAMES)[fitted], z.round(2), strict=True)
    )
    assert res.rms_before_mm > 1.0
    noise = NOISE_MM * math.sqrt(3)  # rms of a 3-D tip error
    assert res.rms_after_mm < 1.2 * noise
    assert res.holdout_rms_mm is not None and res.holdout_rms_mm < 1.3 * noise
    doc = res.as_dict()
    assert set(doc) == {
        "parameters",
        "std",
        "rms_before_mm",
        "rms_after_mm",
        "max_after_mm",
        "holdout_rms_mm",
        "outliers",
        "unidentifiable",
    }
    assert (
        set(doc["parameters"])
        == set(doc["std"])
        == {
            "lengths_mm",
            "base",
            "tool_offset_mm",
            "bend_gain",
            "direction_offset_deg",
        }
    )
    json.dumps(doc)


def test_a_measured_axis_off_the_ee_z_fixes_the_base_roll_too():
    nominal = dataclasses.replace(_nominal(), tool=tool_frame([0, 0, 15], [0.3, 0.0, 1.0]))
    truth = _truth(nominal, 8)
    q = np.random.default_rng(9).uniform(-1.35, 1.35, (80, 6))
    res = cal.calibrate(nominal, _measure(truth, nominal, q, 10, axis=True))
    assert res.unidentifiable == ()
    assert np.isfinite(res.std[8])
    assert np.all(np.abs(res.params - truth) < 3 * res.std + 1e-12)


def test_planar_poses_report_unidentifiable():
    nominal = _nominal()
    truth = _truth(nominal, 11)
    q = np.random.default_rng(12).uniform(-1.35, 1.35, (60, 6))
    q[:, 0::2] = 0.0  # every section bends in the base's xz plane
    res = cal.calibrate(nominal, _measure(truth, nominal, q, 13))
    assert "tool.y" in res.unidentifiable  # out of the plane: the same as base.y
    assert np.isnan(res.std[cal.PARAM_NAMES.index("tool.y")])


def test_zero_tool_offset_cannot_tell_tool_z_from_length3_and_gain3():
    # Closed form: for a section of bend t, the tip is S f(t) with f = ((1 - cos t)/t, sin t/t)
    # in its bending plane, and the tool axis there is (sin t, cos t) = f + t f'(t). So a tool
    # offset along z at zero offset moves the tip exactly as dS3 = 1 with dgain3 = gain3 / S3.
    nominal = dataclasses.replace(_nominal(), tool=tool_frame([0, 0, 0], [0, 0, 1]))
    truth = _truth(nominal, 28)
    truth[9:12] = 0.0
    q = np.random.default_rng(29).uniform(-1.35, 1.35, (60, 6))
    res = cal.calibrate(nominal, _measure(truth, nominal, q, 30))
    assert len(res.unidentifiable) == 1
    assert res.unidentifiable[0] in ("tool.z", "length3", "bend_gain3")
    _, _, never = cal.plan_poses(nominal, 30)
    assert len(never) == 1 and never[0] in ("tool.z", "length3", "bend_gain3")


def test_too_few_poses_report_unidentifiable():
    nominal = _nominal()
    q = np.random.default_rng(14).uniform(-1.35, 1.35, (4, 6))
    res = cal.calibrate(nominal, _measure(_truth(nominal, 15), nominal, q, 16))
    # 12 equations for 17 parameters: at least 5 cannot be determined
    assert len(res.unidentifiable) >= 5
    assert res.holdout_rms_mm is None


def test_planned_poses_are_clear_within_limits_and_determine_every_parameter():
    robot = _nominal()
    q, cond, never = cal.plan_poses(robot, 30, None)
    assert q.shape == (30, 6) and np.all(robot.within_limits(q))
    assert cond < 1e4 and never == ()
    truth = _truth(robot, 17)
    res = cal.calibrate(robot, _measure(truth, robot, q, 18))
    assert res.unidentifiable == ()
    with pytest.raises(InputError, match="at least"):
        cal.plan_poses(robot, 3)


def test_planned_poses_respect_the_confinement():
    robot = Robot()
    # a wall: everything beyond x = 120 mm of the base is keep-out
    wall = Confinement(
        keep_outs=(Box.from_bounds([120, -500, -500], [500, 500, 500]),), clearance_mm=2
    )
    q, _, _ = cal.plan_poses(robot, 20, wall, candidates=512)
    assert np.all(wall.body_clearance(robot, q).clear)
    unconfined, _, _ = cal.plan_poses(robot, 20, None, candidates=512)
    assert not np.all(wall.body_clearance(robot, unconfined).clear)  # the wall mattered


def test_calibrated_ik_meets_the_tolerance_on_the_true_arm_where_the_nominal_misses():
    nominal = _nominal()
    truth = _truth(nominal, 19)
    true_robot = cal.robot_from_params(truth, nominal)
    q_meas, _, _ = cal.plan_poses(nominal, 120)
    res = cal.calibrate(nominal, _measure(truth, nominal, q_meas, 20))
    # targets: tool poses the true arm can reach
    q_goal = np.random.default_rng(21).uniform(-1.0, 1.0, (10, 6))
    q_goal[:, 1::2] += 0.2 * np.sign(q_goal[:, 1::2])  # bent sections: a well-posed 6-DoF IK
    targets = true_robot.commanded_tool_pose(q_goal)

    def plan(robot: Robot, check: bool) -> np.ndarray:
        sol = ik.solve(
            robot.ee_targets(targets) @ robot.tool,
            6,
            task="axis",  # the tool's roll is free, as the planner has it
            lengths=robot.lengths,
            tool=robot.tool,
            joint_limits=robot.joint_limits,
        )
        assert np.all(sol.success) or not check
        return robot.commanded_joints(sol.q)  # what the program would carry

    def miss(q_cmd: np.ndarray) -> np.ndarray:
        return np.linalg.norm(
            true_robot.commanded_tool_pose(q_cmd)[:, :3, 3] - targets[:, :3, 3], axis=1
        )

    assert miss(plan(res.robot, True)).max() < 0.02
    assert miss(plan(nominal, False)).max() > 1.0


# --------------------------------------------------------------------------- CSV and CLI


def _write_csv(path: Path, q: np.ndarray, tip: np.ndarray) -> None:
    rows = [",".join(cal.JOINT_COLUMNS + cal.TIP_COLUMNS)]
    rows += [
        ",".join(f"{x:.9f}" for x in [*a, *b]) for a, b in zip(np.degrees(q), tip, strict=True)
    ]
    path.write_text("\n".join(rows) + "\n")


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("x_mm", "xx_mm", 1), r"m.csv:1: missing column\(s\) x_mm"),
        (lambda t: t.replace("\n", "\nnope,", 2).replace("nope,", "", 1), r"m.csv:3: expected 9"),
        (lambda t: "\n".join([*t.splitlines()[:2], "1,2,3,4,5,6,7,8,zz"]), r"m.csv:3: z_mm"),
        (lambda t: "\n".join([*t.splitlines()[:2], "1,95,3,4,5,6,7,8,9"]), r"m.csv:3: qb1_deg"),
        (lambda t: t.splitlines()[0], r"no measurement rows"),
        (lambda t: "", r"empty"),
    ],
)
def test_csv_errors_name_file_and_line(tmp_path: Path, edit, match):
    q = np.zeros((3, 6))
    _write_csv(tmp_path / "m.csv", q, np.zeros((3, 3)))
    (tmp_path / "m.csv").write_text(edit((tmp_path / "m.csv").read_text()))
    with pytest.raises(InputError, match=match):
        cal.Measurements.from_csv(tmp_path / "m.csv")


def test_csv_axis_must_be_unit(tmp_path: Path):
    head = ",".join(cal.JOINT_COLUMNS + cal.TIP_COLUMNS + cal.AXIS_COLUMNS)
    (tmp_path / "a.csv").write_text(
        f"{head}\n# a comment\n0,0,0,0,0,0,0,0,300,0,0,1\n0,0,0,0,0,0,0,0,300,0,0,2\n"
    )
    with pytest.raises(InputError, match=r"a.csv:4: ax,ay,az: expected a unit vector"):
        cal.Measurements.from_csv(tmp_path / "a.csv")


_JOB = """version: 1
name: cal
robot:
  lengths_mm: [100, 100, 100]
  base: {position_mm: [10, -20, -250], rpy_deg: [5, -10, 20]}
  tool: {type: ball, radius_mm: 1, offset_mm: [0, 0, 15]}
operations:
  - name: p
    type: path
    points_mm: [[0, 0, 50], [0, 1, 50]]
    sample_interval_mm: 1
    axis: {mode: fixed, direction: [0, 0, 1]}
"""


def test_cli_calibrate_writes_a_robot_block_that_a_job_loads(tmp_path: Path):
    load_commands()
    (tmp_path / "job.yaml").write_text(_JOB)
    nominal = load_job(tmp_path / "job.yaml").robot
    truth = _truth(nominal, 22)
    q = np.random.default_rng(23).uniform(-1.35, 1.35, (60, 6))
    m = _measure(truth, nominal, q, 24)
    _write_csv(tmp_path / "m.csv", q, m.tip)
    runner = CliRunner()
    out = tmp_path / "robot.yaml"
    r = runner.invoke(
        app,
        [
            "calibrate",
            str(tmp_path / "m.csv"),
            "--job",
            str(tmp_path / "job.yaml"),
            "--json",
            "-o",
            str(out),
            "--plot",
            str(tmp_path / "r.png"),
        ],
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["unidentifiable"] == [] and doc["rms_after_mm"] < 0.05
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"
    first = out.read_bytes()
    r = runner.invoke(
        app,
        ["calibrate", str(tmp_path / "m.csv"), "--job", str(tmp_path / "job.yaml"), "-o", str(out)],
    )
    assert r.exit_code == 0 and out.read_bytes() == first  # same input, same bytes
    job = yaml.safe_load(_JOB)
    job["robot"] = yaml.safe_load(out.read_text())["robot"]
    (tmp_path / "cal.yaml").write_text(yaml.safe_dump(job))
    robot = load_job(tmp_path / "cal.yaml").robot
    # the loaded, calibrated job predicts the measurements to the noise
    tips = robot.commanded_tool_pose(q)[:, :3, 3]
    assert np.sqrt(np.mean(np.sum((tips - m.tip) ** 2, axis=1))) < 0.05


def test_cli_calibrate_exit_codes(tmp_path: Path):
    load_commands()
    (tmp_path / "job.yaml").write_text(_JOB)
    nominal = load_job(tmp_path / "job.yaml").robot
    q = np.random.default_rng(25).uniform(-1.35, 1.35, (4, 6))
    _write_csv(tmp_path / "few.csv", q, _measure(_truth(nominal, 26), nominal, q, 27).tip)
    runner = CliRunner()
    job = ["--job", str(tmp_path / "job.yaml")]
    r = runner.invoke(
        app, ["calibrate", str(tmp_path / "few.csv"), *job, "-o", str(tmp_path / "r.yaml")]
    )
    assert r.exit_code == 1 and "unidentifiable" in r.stderr
    assert not (tmp_path / "r.yaml").exists()
    (tmp_path / "bad.csv").write_text("qd1_deg\n1\n")
    r = runner.invoke(app, ["calibrate", str(tmp_path / "bad.csv"), *job])
    assert r.exit_code == 2 and "bad.csv:1: missing column" in r.stderr
    r = runner.invoke(app, ["calibrate", "--plan-poses", "20", *job, "-o", str(tmp_path / "p.csv")])
    assert r.exit_code == 0, r.output
    lines = (tmp_path / "p.csv").read_text().splitlines()
    assert lines[0] == ",".join(cal.JOINT_COLUMNS) and len(lines) == 21


def test_barely_bent_poses_name_what_they_leave_to_noise_and_hold_it():
    # With bends of at most 0.6 deg the arm is nearly straight: section lengths, the base's z
    # and the tool's z offset all move the tip along the same axis, and only the small bends
    # tell them apart, too weakly for some: those would come out as noise; they are named and
    # held at the job's values instead.
    nominal = _nominal()
    truth = _truth(nominal, 31)
    q = np.random.default_rng(32).uniform(-0.01, 0.01, (80, 6))
    q[:, 0::2] = np.random.default_rng(33).uniform(-1.5, 1.5, (80, 3))
    res = cal.calibrate(nominal, _measure(truth, nominal, q, 34))
    assert set(res.unidentifiable) & {"length3", "tool.z"}
    held = [cal.PARAM_NAMES.index(n) for n in res.unidentifiable]
    np.testing.assert_array_equal(res.params[held], cal.robot_params(nominal)[held])
    assert np.all(np.isnan(res.std[held]))
    fitted = np.isfinite(res.std)
    assert np.all(res.std[fitted] <= cal.PARAM_SCALES[fitted])
