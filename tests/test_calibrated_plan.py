"""The calibrated arm through the whole pipeline (issue 14): the Robot's commanded-motion model
against independent truths, plans checked on the "true" arm by the independent oracle
(tests/oracle.py, its own reader and kinematics), verify and the header's calibration.

The true arm's actual bending vector is computed here from the commanded one by hand, per
section ``u + i v -> gain e^{i offset} (u + i v)`` (actual ``qb = gain qb_cmd``, actual
``qd = qd_cmd + offset``), never through ``Robot``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import shutil
from pathlib import Path

import numpy as np
import oracle
import pytest
import yaml
from scipy.spatial.transform import Rotation

from hrsa_cam import kinematics as kin
from hrsa_cam import motion
from hrsa_cam.geometry import unit_rows
from hrsa_cam.job import load_job
from hrsa_cam.pipeline import JobResult, run_job
from hrsa_cam.preview import PreviewData, arm_backbones
from hrsa_cam.program import CALIBRATION_KEYS, parse_program
from hrsa_cam.robot import Robot, tool_frame
from hrsa_cam.verify import limit_excess, verify_program

JOBS = Path(__file__).resolve().parents[1] / "jobs"
#: The true arm: bend gains and direction offsets (deg) of a few per cent and degrees.
GAIN = (1.02, 0.98, 1.015)
OFFSET_DEG = (1.5, -1.0, 1.0)


def true_bending(w_cmd: np.ndarray, gain=GAIN, offset_deg=OFFSET_DEG) -> np.ndarray:
    """The true arm's bending vectors ``(..., 6)`` of commanded ones, by complex numbers."""
    z = (w_cmd[..., 0::2] + 1j * w_cmd[..., 1::2]) * np.asarray(gain)
    z = z * np.exp(1j * np.radians(offset_deg))
    out = np.empty_like(w_cmd)
    out[..., 0::2], out[..., 1::2] = z.real, z.imag
    return out


def calibrated_robot() -> Robot:
    base = np.eye(4)
    base[:3, 3] = [5.0, -3.0, 2.0]
    return Robot(
        base=base,
        tool=tool_frame([0, 0, 12], [0, 0, 1]),
        bend_gain=np.array(GAIN),
        direction_offset=np.radians(OFFSET_DEG),
    )


# --------------------------------------------------------------------------- the seam


def test_commanded_forward_is_the_true_arms_forward():
    robot = calibrated_robot()
    rng = np.random.default_rng(1)
    w = rng.uniform(-1.2, 1.2, (50, 6))
    want = kin.forward_bending(true_bending(w), robot.lengths)
    np.testing.assert_allclose(robot.commanded_forward_bending(w), want, atol=1e-12)
    q = kin.from_bending_vector(w)
    T = robot.commanded_tool_pose(q)
    np.testing.assert_allclose(T, robot.base @ want @ robot.tool, atol=1e-10)


def test_commanded_jacobian_against_finite_differences():
    robot = calibrated_robot()
    w = np.random.default_rng(2).uniform(-1.0, 1.0, (5, 6))
    J = robot.commanded_bending_jacobian(w)
    h = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        Tp, Tm = robot.commanded_forward_bending(w + d), robot.commanded_forward_bending(w - d)
        np.testing.assert_allclose(J[:, :3, j], (Tp - Tm)[:, :3, 3] / (2 * h), atol=1e-5)
        # Angular velocity: the skew part of dR R^T.
        dR = (Tp - Tm)[:, :3, :3] / (2 * h) @ np.swapaxes(Tp[:, :3, :3], 1, 2)
        om = np.stack([dR[:, 2, 1], dR[:, 0, 2], dR[:, 1, 0]], axis=1)
        np.testing.assert_allclose(J[:, 3:, j], om, atol=1e-6)


def test_actual_joint_limits_keep_the_commands_within_the_drives_limits():
    lim = np.radians(np.array([[-80, 85], [-70, 60]] * 3, float))
    robot = dataclasses.replace(calibrated_robot(), joint_limits=lim)
    box = robot.actual_joint_limits
    rng = np.random.default_rng(3)
    q = rng.uniform(box[:, 0], box[:, 1], (20000, 6))
    assert robot.within_limits(robot.commanded_joints(q), tol=1e-12).all()
    # The box is the whole image where it lies inside the model's range (no slack lost).
    np.testing.assert_allclose(box[1::2], lim[1::2] * np.array(GAIN)[:, None])
    np.testing.assert_allclose(box[0::2], lim[0::2] + np.radians(OFFSET_DEG)[:, None])


def test_a_whole_direction_range_stays_whole():
    # qd in [-90, 90] with signed qb is every direction: turning it by an offset changes
    # nothing, and cutting the box by the offset would leave a sliver of directions no joints
    # could reach (the IK would have to jump across it).
    robot = calibrated_robot()
    np.testing.assert_array_equal(robot.actual_joint_limits[0::2], robot.joint_limits[0::2])


def test_commanded_within_limits_is_verifys_test_of_the_commanded_arc():
    lim = np.radians(np.array([[-90, 90], [-70, 60], [-90, 90], [-50, 80], [-60, 85], [-90, 90]]))
    robot = dataclasses.replace(calibrated_robot(), joint_limits=lim)
    q = np.random.default_rng(6).uniform(-np.pi / 2, np.pi / 2, (20000, 6))
    w_cmd = true_bending(
        kin.to_bending_vector(q), 1 / np.array(GAIN), -np.array(OFFSET_DEG)
    )  # inverse map, by hand
    excess = limit_excess(w_cmd, lim).max(axis=-1)
    clear = np.abs(excess) > 1e-9
    got = robot.commanded_within_limits(q)
    np.testing.assert_array_equal(got[clear], excess[clear] <= 0)
    assert 0.2 < got.mean() < 0.8


def test_motion_judges_commanded_curves_on_the_true_arm():
    # motion.py works in commanded bending vectors: its elementwise FK and its travel bound
    # are the true arm's (hand-mapped words through the ideal model).
    robot = calibrated_robot()
    rng = np.random.default_rng(7)
    w = rng.uniform(-1.0, 1.0, (40, 6))
    T = robot.base @ kin.forward_bending(true_bending(w), robot.lengths) @ robot.tool
    tip, axis = motion.tip_and_axis(robot, w)
    np.testing.assert_allclose(tip, T[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(axis, T[:, :3, 2], atol=1e-12)
    w2 = w + rng.normal(0.0, 1e-3, w.shape)
    bound = motion.body_travel_bound(robot, w2, w)
    pts = [
        kin.backbone(kin.from_bending_vector(true_bending(x)), robot.lengths, 9).points
        for x in (w, w2)
    ]
    moved = np.linalg.norm(pts[1] - pts[0], axis=-1).reshape(len(w), -1).max(axis=1)
    tips = np.linalg.norm(motion.tip_and_axis(robot, w2)[0] - tip, axis=1)
    assert np.all(np.maximum(moved, tips) <= bound * (1 + 1e-3))


def test_a_held_pose_near_the_direction_edge_is_folded_into_the_ik_box():
    robot = calibrated_robot()
    q_cmd = np.radians([89.5, 30.0, -89.5, 20.0, 10.0, -40.0])  # offsets 1.5, -1, 1 deg
    q = robot.actual_joints_in_range(q_cmd)
    box = robot.actual_joint_limits
    assert np.all((q >= box[:, 0]) & (q <= box[:, 1]))
    np.testing.assert_allclose(
        kin.to_bending_vector(q), true_bending(kin.to_bending_vector(q_cmd)), atol=1e-15
    )
    np.testing.assert_allclose(np.degrees(q[:2]), [89.5 + 1.5 - 180.0, -30.0 * GAIN[0]])


def test_identity_calibration_is_the_ideal_model_bit_for_bit():
    robot = Robot(tool=tool_frame([0, 0, 12], [0, 0, 1]))
    w = np.random.default_rng(4).uniform(-1.0, 1.0, (30, 6))
    assert np.array_equal(robot.commanded_forward_bending(w), kin.forward_bending(w))
    assert np.array_equal(robot.commanded_bending_jacobian(w), kin.bending_jacobian(w))
    q = kin.from_bending_vector(w)
    assert np.array_equal(robot.commanded_joints(q), q)
    assert np.array_equal(robot.actual_joints_in_range(q), q)
    assert robot.actual_joint_limits is robot.joint_limits


# --------------------------------------------------------------------------- plans


def _job_copy(tmp: Path, name: str, calibrated: bool) -> Path:
    """``jobs/<name>.yaml`` beside its meshes in ``tmp``, with the true arm's calibration or
    none (the ideal model)."""
    for mesh in JOBS.glob("*.stl"):
        shutil.copy(mesh, tmp)
    spec = yaml.safe_load((JOBS / f"{name}.yaml").read_text())
    if calibrated:
        spec["robot"]["calibration"] = {
            "bend_gain": list(GAIN),
            "direction_offset_deg": list(OFFSET_DEG),
        }
    path = tmp / f"{name}_{'cal' if calibrated else 'ideal'}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def fig8(tmp_path_factory) -> dict[str, tuple[Path, JobResult, Path]]:
    """fig8_line planned with the calibrated model and with the ideal one."""
    tmp = tmp_path_factory.mktemp("fig8")
    out = {}
    for label, calibrated in (("cal", True), ("ideal", False)):
        job = _job_copy(tmp, "fig8_line", calibrated)
        result = run_job(load_job(job))
        assert result.export is not None, label
        ngc = tmp / f"{label}.ngc"
        ngc.write_text(result.export.text)
        out[label] = (job, result, ngc)
    return out


def on_true_arm(ngc: Path) -> oracle.Program:
    """The oracle's reading of a program, its words replaced by the true arm's actual bending
    vectors (the map is linear, so word-linear motion maps to word-linear motion)."""
    prog = oracle.read_program(ngc)
    assert prog.space.kind == "bending"
    w = true_bending(prog.space.to_bending(prog.words))
    return dataclasses.replace(prog, words=np.degrees(w))


def true_tip_error(prog: oracle.Program) -> np.ndarray:
    """``(M,)`` mm: the true arm's tip (oracle FK) against each block's target."""
    T = prog.base @ oracle.forward(prog.space.to_bending(prog.words), prog.lengths) @ prog.tool
    return np.linalg.norm(T[:, :3, 3] - prog.p, axis=1)


def test_calibrated_plan_meets_the_tolerances_on_the_true_arm(fig8):
    job, result, ngc = fig8["cal"]
    tol = load_job(job).tolerances
    assert result.within_tolerance and result.verification is not None
    assert result.verification.ok
    prog = on_true_arm(ngc)
    cut = prog.kind == "C"
    assert true_tip_error(prog)[cut].max() <= tol.position_mm
    report = oracle.check_program(prog, job)
    assert report.ok, report.failing()
    assert report.checks["chord.word-linear"].worst <= tol.path_mm


def test_uncalibrated_plan_misses_the_true_arm_by_millimetres(fig8):
    job, result, ngc = fig8["ideal"]
    assert result.within_tolerance  # right for the ideal arm ...
    prog = on_true_arm(ngc)
    err = true_tip_error(prog)[prog.kind == "C"]
    assert err.min() > 1.0  # ... and millimetres off on the real one
    assert not oracle.check_program(prog, job).checks["chord.word-linear"].ok


def test_programs_carry_commanded_joints_and_the_header_the_calibration(fig8):
    _, cal, _ = fig8["cal"]
    _, ideal, _ = fig8["ideal"]
    assert cal.export is not None and ideal.export is not None
    header = cal.export.program.header
    assert header[CALIBRATION_KEYS[0]].split() == [repr(g) for g in GAIN]
    offsets = [float(v) for v in header[CALIBRATION_KEYS[1]].split()]
    np.testing.assert_allclose(offsets, np.radians(OFFSET_DEG), rtol=0, atol=1e-15)
    assert not set(CALIBRATION_KEYS) & set(ideal.export.program.header)
    parsed = parse_program(cal.export.text).robot
    np.testing.assert_array_equal(parsed.bend_gain, GAIN)
    np.testing.assert_array_equal(parsed.direction_offset, np.radians(OFFSET_DEG))
    # Same targets, different commands: the calibrated words are the ideal ones mapped back
    # through the inverse calibration (to the plans' IK accuracy).
    w_cal = cal.export.program.blocks.w
    w_ideal = ideal.export.program.blocks.w
    assert np.abs(w_cal - w_ideal).max() > math.radians(0.5)


def _reseal(text: str) -> str:
    lines = text.split("\n")[:-1]
    i = next(k for k, ln in enumerate(lines) if ln.startswith("(hrsa body.sha256"))
    body = "\n".join(lines[:i]) + "\n"
    digest = hashlib.sha256(body.encode()).hexdigest()
    return "\n".join([*lines[:i], f"(hrsa body.sha256 = {digest})", "%"]) + "\n"


def _edit_header(text: str, key: str, value: str | None) -> str:
    """Set (or, with None, drop) a header key and reseal the checksum."""
    out = []
    for line in text.split("\n"):
        if line.startswith(f"(hrsa {key} = "):
            if value is None:
                continue
            line = f"(hrsa {key} = {value})"
        out.append(line)
    return _reseal("\n".join(out))


def test_verify_rejects_an_edited_calibration(fig8):
    job, result, _ = fig8["cal"]
    assert result.export is not None
    text = result.export.text
    assert verify_program(parse_program(text), load_job(job)).ok
    edited = _edit_header(text, CALIBRATION_KEYS[0], "1.02 0.98 1.03")
    report = verify_program(parse_program(edited))
    assert "checksum" not in {v.check for v in report.violations}
    assert not report.ok and "position" in {v.check for v in report.violations}
    dropped = _edit_header(text, CALIBRATION_KEYS[1], None)
    assert not verify_program(parse_program(dropped)).ok


def test_verify_with_job_compares_the_calibration(fig8):
    cal_job, cal, _ = fig8["cal"]
    ideal_job, ideal, _ = fig8["ideal"]
    assert cal.export is not None and ideal.export is not None
    # A calibrated program against the ideal job and the reverse: each is flagged on the
    # calibration's header line (the sha256 differs too: both job files are given here).
    for program, job in ((cal.export.program, ideal_job), (ideal.export.program, cal_job)):
        report = verify_program(program, load_job(job))
        msgs = [v.message for v in report.violations if v.check == "job"]
        assert any(CALIBRATION_KEYS[0] in m for m in msgs), msgs
        assert any(CALIBRATION_KEYS[1] in m for m in msgs), msgs


def _with_box(job: Path, normal: np.ndarray, c: float, name: str) -> Path:
    """The job with a keep-out box filling ``normal . x >= c`` around the arm (no margin)."""
    spec = yaml.safe_load(job.read_text())
    R = Rotation.align_vectors([normal], [[1.0, 0.0, 0.0]])[0]  # the box's x along the normal
    spec["confinement"] = {
        "clearance_mm": 0.0,
        "keep_out": [
            {
                "type": "box",
                "center_mm": [float(v) for v in (c + 1000.0) * normal],
                "size_mm": [2000.0, 2000.0, 2000.0],
                "rpy_deg": [float(a) for a in R.as_euler("xyz", degrees=True)],
            }
        ],
    }
    path = job.with_name(name)
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def test_verify_clears_the_true_arms_body_not_the_ideal_one(fig8):
    # The true arm's body (oracle backbone of the hand-mapped words, every block and 16
    # samples between) against the ideal model's reading of the same words: in the directions
    # where their reach differs most, a box face between them collides with one body only.
    job, result, ngc = fig8["cal"]
    assert result.export is not None
    true, ideal = on_true_arm(ngc), oracle.read_program(ngc)
    radius = float(load_job(job).robot.body_radius.max())

    def extent(prog: oracle.Program) -> np.ndarray:
        w = oracle.sample(prog, 16, "word-linear").w
        pts = oracle.backbone_points(w, prog.lengths) @ prog.base[:3, :3].T + prog.base[:3, 3]
        return pts.reshape(-1, 3)

    normals = unit_rows(np.random.default_rng(5).standard_normal((400, 3)))
    e_true = (extent(true) @ normals.T).max(axis=0)
    e_ideal = (extent(ideal) @ normals.T).max(axis=0)
    gap = e_true - e_ideal
    assert gap.max() > 1.0 and gap.min() < -1.0  # the bodies part by a millimetre or more
    for k, collides in ((int(np.argmax(gap)), True), (int(np.argmin(gap)), False)):
        # The face 0.25 mm inside (or outside) the true body's reach, beyond the ideal one's.
        c = e_true[k] + radius + (-0.25 if collides else 0.25)
        boxed = _with_box(job, normals[k], float(c), f"box{k}.yaml")
        report = verify_program(result.export.program, load_job(boxed))
        assert ("clearance" in {v.check for v in report.violations}) == collides, (k, gap[k])


def test_joint_limits_bind_the_commanded_joints(fig8, tmp_path):
    # The drives limit the commanded joints. Section 2's gain is 0.98, so a qb2 limit between
    # the unlimited plan's actual and commanded peaks binds only if the commands are limited.
    _, free, _ = fig8["cal"]
    assert free.export is not None
    w = free.export.program.blocks.w
    peak_cmd = math.degrees(float(np.hypot(w[:, 2], w[:, 3]).max()))
    limit = peak_cmd - 0.5
    assert GAIN[1] * peak_cmd < limit  # the actual peak is within it
    job = _job_copy(tmp_path, "fig8_line", True)
    spec = yaml.safe_load(job.read_text())
    spec["robot"]["joint_limits_deg"] = [[-90, 90] for _ in range(6)]  # no YAML aliases
    spec["robot"]["joint_limits_deg"][3] = [-90, limit]
    job.write_text(yaml.safe_dump(spec, sort_keys=False))
    result = run_job(load_job(job))
    assert result.plan.within_tolerance and result.export is not None
    q = np.concatenate([op.q for op in result.plan.operations])
    assert math.degrees(float(np.abs(q[:, 3]).max())) / GAIN[1] <= limit + 1e-6  # by hand
    ngc = tmp_path / "limited.ngc"
    ngc.write_text(result.export.text)
    report = oracle.check_program(ngc, modes=("word-linear",))
    assert report.checks["limits.word-linear"].ok, report.checks["limits.word-linear"].where


def test_verify_cli_with_the_job_the_program_was_made_for(fig8, cli):
    cal_job, _, cal_ngc = fig8["cal"]
    ideal_job, _, _ = fig8["ideal"]
    assert cli("verify", str(cal_ngc), "--job", str(cal_job)).exit_code == 0
    r = cli("verify", str(cal_ngc), "--job", str(ideal_job))
    assert r.exit_code == 1 and CALIBRATION_KEYS[0] in r.stdout + r.stderr


def test_preview_draws_the_true_arm(fig8):
    _, result, ngc = fig8["cal"]
    assert result.export is not None
    data = PreviewData.from_program(result.export.program)
    idx = [0, len(data) // 2, len(data) - 1]
    drawn = arm_backbones(data, idx, n=32)
    true = on_true_arm(ngc)
    w = true.space.to_bending(true.words[idx])
    want = oracle.backbone_points(w, true.lengths) @ true.base[:3, :3].T + true.base[:3, 3]
    np.testing.assert_allclose(drawn, want, atol=1e-9)
