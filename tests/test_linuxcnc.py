"""The LinuxCNC machine configuration (``hrsa_cam.linuxcnc``, ``hrsa linuxcnc``) and the
execution of programs on the real controller (``tests/linuxcnc_run.py``).

Execution: a short example program (its golden file) runs headless in LinuxCNC on the machine
the config writer makes for the program's robot, in the axis space the program's header
declares (``axes``); every servo period's commanded axis positions go through our FK.

Blending mode: ``G64 P<p>``, set by the program itself after ``G21 G90 G93``, with ``p`` a
quarter of the tightest tolerance (path, or any operation's position tolerance) in word units
(0.000011 deg for fig8_line, 0.000112 deg for bore_inspect). Exact path (``G61``, the
machine's start-up code) makes LinuxCNC stop at every block end that is not collinear with the
next (measured +11 % on fig8_line, +13 % on bore_inspect); LinuxCNC's default ``G64`` without
``P`` would blend by 0.0254 word units (~0.56 mm at the tip). The machine runs with 8 x the
robot's acceleration (``acc_factor``, the ``hrsa linuxcnc`` default): LinuxCNC's planner is not
jerk-limited and uses half the acceleration inside a blend; with the robot's own limits
bore_inspect took +17 %, at 8 x +0.67 %. The program's time law keeps the robot's limits
(``hrsa verify`` checks them). ``P`` bounds only the X Y Z part of LinuxCNC's blends; the
block placement bounds the rest (short blocks at rest points, split corners: see
``docs/program-format.md``, *Blending*). Before it, dome_contour missed its link -> approach
corner by 0.020 mm; the short dome here (26 s, in CI) missed a target by 0.013 mm.

The programs' words are the bending vector (format 2), so the controller's word-linear motion
is the planned one: the executed tip stays within ``path_mm`` of the chords between cut
points (issue 10 item 1; with format 1's qd/qb words the bore left them by 10.5 mm).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hrsa_cam import kinematics as kin
from hrsa_cam.cli import app, load_commands
from hrsa_cam.linuxcnc import (
    JOINT_WORD_VEL_DEG_S,
    AxisSpace,
    MachineConfig,
    ini_values,
    parse_ini,
    tendon_matrix,
)
from hrsa_cam.robot import Robot

sys.path.insert(0, str(Path(__file__).parent))
import linuxcnc_run as lr

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"

load_commands()


def _robot() -> Robot:
    """A robot with unequal limits everywhere, so that a swapped index shows."""
    lim = np.radians(
        [[-60.0, 80.0], [-85.0, 70.0], [-90.0, 90.0], [-90.0, 90.0], [-30.0, 45.0], [10.0, 75.0]]
    )
    return Robot(
        joint_limits=lim,
        vel_limit=[0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
        acc_limit=[2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
    )


def _limit_set_samples(robot: Robot, k: int, n: int = 401) -> np.ndarray:
    """``(n*n, 2)`` points ``qb (cos qd, sin qd)`` on a grid over section ``k``'s limits."""
    qd = np.linspace(*robot.joint_limits[2 * k], n)
    qb = np.linspace(*robot.joint_limits[2 * k + 1], n)
    D, B = np.meshgrid(qd, qb)
    return np.stack([B * np.cos(D), B * np.sin(D)], axis=-1).reshape(-1, 2)


# --------------------------------------------------------------------------- the config files


@pytest.mark.parametrize("space,n", [("bending", 6), ("joints", 6), ("tendons", 9)])
def test_ini_and_hal_parse_with_one_joint_per_axis(space, n):
    cfg = MachineConfig.from_robot(_robot(), "t", space)
    ini = parse_ini(cfg.ini)
    letters = "XYZABCUVW"[:n]
    assert ini["KINS"]["JOINTS"] == str(n)
    assert ini["KINS"]["KINEMATICS"] == f"trivkins coordinates={letters}"
    assert ini["TRAJ"]["COORDINATES"].split() == list(letters)
    assert ini["TRAJ"]["LINEAR_UNITS"] == "mm" and ini["TRAJ"]["ANGULAR_UNITS"] == "degree"
    assert [s for s in ini.sections() if s.startswith("JOINT_")] == [f"JOINT_{i}" for i in range(n)]
    assert [s for s in ini.sections() if s.startswith("AXIS_")] == [f"AXIS_{a}" for a in letters]
    assert ini_values(cfg.ini, "HAL", "HALFILE") == ["hrsa.hal"]
    loops = [ln.split() for ln in cfg.hal.splitlines() if "motor-pos-cmd" in ln]
    assert [(w[2], w[4]) for w in loops] == [
        (f"joint.{i}.motor-pos-cmd", f"joint.{i}.motor-pos-fb") for i in range(n)
    ]
    assert "loadrt [KINS]KINEMATICS" in cfg.hal


def _ini_limits(cfg: MachineConfig, what: str) -> np.ndarray:
    ini = parse_ini(cfg.ini)
    axes = [float(ini[f"AXIS_{a}"][what]) for a in cfg.space.letters]
    joints = [float(ini[f"JOINT_{i}"][what]) for i in range(len(cfg.space.letters))]
    assert axes == joints
    return np.array(axes)


def test_bending_limits_are_the_robots_in_degrees_and_the_box_around_the_limit_set():
    robot = _robot()
    cfg = MachineConfig.from_robot(robot, "t", "bending")
    assert np.allclose(_ini_limits(cfg, "MAX_VELOCITY"), np.degrees(robot.vel_limit), rtol=1e-9)
    assert np.allclose(_ini_limits(cfg, "MAX_ACCELERATION"), np.degrees(robot.acc_limit), 1e-9)
    lo, hi = _ini_limits(cfg, "MIN_LIMIT"), _ini_limits(cfg, "MAX_LIMIT")
    for k in range(3):
        pts = np.degrees(_limit_set_samples(robot, k))
        box_lo, box_hi = lo[2 * k : 2 * k + 2], hi[2 * k : 2 * k + 2]
        assert np.all(pts >= box_lo - 1e-6) and np.all(pts <= box_hi + 1e-6)  # contains the set
        assert np.allclose(pts.min(0), box_lo, atol=0.02)  # and is the smallest box
        assert np.allclose(pts.max(0), box_hi, atol=0.02)
    # default limits: the disc |(u, v)| <= 90 deg and its box
    default = AxisSpace.from_robot(Robot(), "bending")
    assert np.allclose(default.lo, -90.0) and np.allclose(default.hi, 90.0)


def test_tendon_limits_bound_every_tendon_rate_and_travel_and_are_reached():
    robot = _robot()
    cfg = MachineConfig.from_robot(robot, "tendons", "tendons")
    vel, acc = _ini_limits(cfg, "MAX_VELOCITY"), _ini_limits(cfg, "MAX_ACCELERATION")
    M = tendon_matrix()
    # the bending-vector rate that each tendon's limit claims as its worst case, and random ones
    for lim, comp in ((vel, robot.vel_limit), (acc, robot.acc_limit)):
        worst = np.sign(M) * comp  # (9, 6): row i drives tendon i hardest
        rates = np.einsum("ij,ij->i", M, worst)
        assert np.allclose(rates, lim, rtol=1e-9)
        rng = np.random.default_rng(0)
        w_dot = rng.uniform(-1, 1, (2000, 6)) * comp
        assert np.all(np.abs(kin.tendon_displacements(w_dot).reshape(2000, 9)) <= lim + 1e-9)
    lo, hi = _ini_limits(cfg, "MIN_LIMIT"), _ini_limits(cfg, "MAX_LIMIT")
    per = [_limit_set_samples(robot, k, 121) for k in range(3)]
    rng = np.random.default_rng(1)
    w = np.concatenate([p[rng.integers(0, len(p), 20000)] for p in per], axis=1)
    d = kin.tendon_displacements(w).reshape(-1, 9)
    assert np.all(d <= hi + 1e-9) and np.all(d >= lo - 1e-9)
    # the extremes, section by section, are in the sampled sets (up to the grid)
    best = np.zeros(9)
    for k in range(3):
        best += (per[k] @ M[:, 2 * k : 2 * k + 2].T).max(0)
    assert np.allclose(best, hi, atol=0.01)


def test_joint_space_soft_limits_are_the_joint_limits_and_rates_do_not_bind():
    robot = _robot()
    cfg = MachineConfig.from_robot(robot, "t", "joints")
    assert np.allclose(_ini_limits(cfg, "MIN_LIMIT"), np.degrees(robot.joint_limits[:, 0]))
    assert np.allclose(_ini_limits(cfg, "MAX_LIMIT"), np.degrees(robot.joint_limits[:, 1]))
    # the golden programs' fastest word (a qd flip at the +-90 deg edge) is far below
    for path in sorted(GOLDEN.glob("*.ngc")):
        prog = lr.read_blocks(path.read_text())
        moving = prog.duration[1:] > 0
        rate = np.abs(np.diff(prog.words, axis=0))[moving] / prog.duration[1:][moving, None]
        assert rate.max() < 0.1 * JOINT_WORD_VEL_DEG_S


def test_acc_factor_scales_only_acceleration():
    robot = _robot()
    one = MachineConfig.from_robot(robot, "t", "bending")
    four = MachineConfig.from_robot(robot, "t", "bending", acc_factor=4.0)
    assert np.allclose(
        _ini_limits(four, "MAX_ACCELERATION"), 4 * _ini_limits(one, "MAX_ACCELERATION")
    )
    assert np.array_equal(_ini_limits(four, "MAX_VELOCITY"), _ini_limits(one, "MAX_VELOCITY"))
    with pytest.raises(ValueError, match="acc_factor"):
        MachineConfig.from_robot(robot, "t", "bending", acc_factor=0.5)


@pytest.mark.parametrize("space", ["bending", "tendons", "joints"])
def test_axis_values_map_back_to_the_bending_vector(space):
    ax = AxisSpace.from_robot(_robot(), space)
    rng = np.random.default_rng(2)
    q = rng.uniform(-1.5, 1.5, (50, 6))
    w = kin.to_bending_vector(q)
    values = ax.from_bending(w)
    assert values.shape == (50, len(ax.letters))
    assert np.allclose(ax.to_bending(values), w, atol=1e-12)
    if space == "tendons":  # the words are the tendon displacements themselves
        assert np.allclose(values, kin.tendon_displacements(w).reshape(50, 9), atol=1e-12)
    if space == "bending":
        assert np.allclose(values, np.degrees(w))


# --------------------------------------------------------------------------- the command


def test_cli_writes_the_config_and_reports_it(tmp_path):
    runner = CliRunner()
    job = ROOT / "jobs" / "fig8_line.yaml"
    res = runner.invoke(app, ["linuxcnc", str(job), "-o", str(tmp_path / "a"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["axes"] == "bending" and len(doc["letters"]) == 6
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "hrsa.hal",
        "hrsa.ini",
        "hrsa.tbl",
    ]
    again = runner.invoke(app, ["linuxcnc", str(job), "-o", str(tmp_path / "b")])
    assert again.exit_code == 0
    for name in ("hrsa.ini", "hrsa.hal", "hrsa.tbl"):  # same input, same bytes
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    nine = runner.invoke(
        app, ["linuxcnc", str(job), "-o", str(tmp_path / "c"), "--axes", "tendons"]
    )
    assert nine.exit_code == 0
    assert parse_ini((tmp_path / "c" / "hrsa.ini").read_text())["KINS"]["JOINTS"] == "9"


def test_cli_refuses_an_unknown_axis_space_in_one_line(tmp_path):
    res = CliRunner().invoke(
        app, ["linuxcnc", str(ROOT / "jobs" / "fig8_line.yaml"), "-o", str(tmp_path), "--axes", "x"]
    )
    assert res.exit_code == 2
    assert res.stderr.strip().count("\n") == 0 and "--axes" in res.stderr
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- the controller

#: Short examples for CI (6 s and 7 s of motion; ~10 s more each for LinuxCNC to start and stop),
#: and a short dome contour (see :func:`_dome_short_program`).
CI_PROGRAMS = ("fig8_line", "bore_inspect", "dome_short")
#: Executed time against the header's cycle time.
TIME_TOL = 0.01
#: The short dome job: the example's two waterlines at 5 x its feed on a robot with 4 x its
#: rate limits (26 s of motion instead of 121 s). Like the example, section 1 stays straight,
#: so the X and Y words never move and LinuxCNC, whose G64 P bounds only the X Y Z part of a
#: blend, sees a straight line in X Y Z through every junction: the link -> approach corner
#: where the example missed its target by 0.020 mm is blended unbounded, at higher speed.
DOME_SHORT_FEED_MM_S = 25.0
DOME_SHORT_LIMIT_SCALE = 4.0


def _dome_short_program(folder: Path) -> Path:
    """Plan the short dome job (``jobs/dome_contour.yaml`` at :data:`DOME_SHORT_FEED_MM_S`
    and :data:`DOME_SHORT_LIMIT_SCALE` x the default limits) and write its program."""
    import yaml

    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import run_job

    doc = yaml.safe_load((ROOT / "jobs" / "dome_contour.yaml").read_text())
    doc["part"]["mesh"] = str(ROOT / "jobs" / "dome.stl")
    doc["operations"][0]["feed_mm_s"] = DOME_SHORT_FEED_MM_S
    default = Robot()
    doc["robot"]["limits"] = {
        f"{k}_deg{u}": float(np.degrees(getattr(default, f"{k}_limit")[0])) * DOME_SHORT_LIMIT_SCALE
        for k, u in (("vel", "_s"), ("acc", "_s2"), ("jerk", "_s3"))
    }
    job = folder / "dome_short.yaml"
    job.write_text(yaml.safe_dump(doc))
    result = run_job(load_job(job))
    assert result.accepted and result.export is not None
    out = folder / "dome_short.ngc"
    out.write_text(result.export.text)
    return out


_REASON = lr.unavailable()
needs_linuxcnc = pytest.mark.skipif(_REASON is not None, reason=f"LinuxCNC: {_REASON}")


@pytest.fixture(scope="module", params=CI_PROGRAMS)
def executed(request, tmp_path_factory):
    """(name, program, run, figures) of one golden program (or the short dome) run in
    LinuxCNC."""
    if _REASON is not None:
        pytest.skip(f"LinuxCNC: {_REASON}")
    if request.param == "dome_short":
        path = _dome_short_program(tmp_path_factory.mktemp("dome_short"))
    else:
        path = GOLDEN / f"{request.param}.ngc"
    prog = lr.read_blocks(path.read_text())
    try:
        run = lr.run_program(path, prog.robot(), space=prog.space, program_time_s=prog.cycle_time_s)
    except lr.Busy as exc:
        pytest.skip(f"LinuxCNC busy: {exc}")
    return request.param, prog, run, lr.analyse(run, prog)


@needs_linuxcnc
def test_header_declares_what_the_words_carry_and_how_they_interpolate(executed):
    name, prog, run, ex = executed  # noqa: RUF059
    assert prog.header["interpolation"] == "linear-in-axis-words"
    assert prog.space in ("bending", "tendons")
    assert run.positions.shape[1] == len(prog.letters)


@needs_linuxcnc
def test_no_controller_error_and_no_lost_sample(executed):
    name, prog, run, ex = executed  # noqa: RUF059
    assert ex.errors == (), "\n".join(ex.errors) + "\n" + run.log[-2000:]
    assert run.lost == 0
    assert np.all(np.diff(run.sample_numbers) == 1)
    assert 640 in run.report["gcodes"]  # G64 blending, set by the program


@needs_linuxcnc
def test_every_block_executed(executed):
    name, prog, run, ex = executed  # noqa: RUF059
    assert ex.missing == (), f"blocks never reached: N{ex.missing}"
    last_motion = int(prog.line[np.flatnonzero(prog.code != 4)[-1]])
    assert run.report["current_line"] >= last_motion  # the interpreter got to the end
    # and the arm ends where the last block puts it
    assert np.abs(run.positions[-1] - prog.words[-1]).max() < 1e-5


@needs_linuxcnc
def test_every_target_is_passed_within_its_tolerance(executed):
    name, prog, run, ex = executed  # noqa: RUF059
    if ex.cut_targets:
        assert ex.target_excess_mm <= 0.0, f"{name}: a target missed by {ex.target_miss_mm} mm"
    stations = np.isin(prog.kind, list(lr.STATION_KINDS))
    assert ex.cut_targets + stations.sum() > 0
    if stations.any():
        assert ex.station_excess_rad <= 0.0 and ex.station_excess_mm <= 0.0


@needs_linuxcnc
def test_executed_time_is_the_cycle_time(executed):
    name, prog, run, ex = executed  # noqa: RUF059
    assert abs(ex.time_error) <= TIME_TOL, f"{ex.duration_s} s against {ex.cycle_time_s} s"


@needs_linuxcnc
def test_the_block_placements_blend_model_bounds_the_cuts_measured(executed):
    """On the short dome, where X Y Z run straight through the junctions and LinuxCNC's blends
    are uncapped, every cut target's measured miss is within 1.5 x the corner cut that
    :func:`hrsa_cam.blocks.blend_cut` estimates, plus 1 um (measured: up to 1.26 x, and 0.6
    um where the estimate is ~0): the model the block placement splits corners by holds."""
    from hrsa_cam.blocks import blend_cut

    name, prog, run, ex = executed  # noqa: RUF059
    if name != "dome_short":
        pytest.skip("checked where the blends are uncapped (dome_short)")
    m = len(prog.line)
    est = np.zeros(m)
    t, w = np.cumsum(prog.duration), np.radians(prog.words)
    est[2 : m - 1] = blend_cut(prog.robot(), t[1:], w[1:])  # junctions after the G0's
    measured = lr.target_distances(run, prog)
    inner = np.flatnonzero(~np.isnan(measured))
    inner = inner[(inner >= 2) & (inner < m - 1)]
    assert len(inner) > 200
    worst = measured[inner] - (1.5 * est[inner] + 1e-3)
    assert worst.max() <= 0.0, f"N{inner[np.argmax(worst)] + 1}: {worst.max():.5f} mm beyond"


@needs_linuxcnc
def test_executed_tip_stays_near_the_chords(executed):
    name, prog, run, ex = executed  # noqa: RUF059
    assert ex.chord_dev_mm <= ex.path_mm, f"{name}: {ex.chord_dev_mm:.4f} mm off the chords"


def _exact_samples(prog: lr.ProgramBlocks) -> tuple[np.ndarray, np.ndarray]:
    """Samples every 1 ms of the program's own model (linear in the bending vector, each
    block's end reached), with the line of the block being run: ``(S, n)``, ``(S,)``."""
    space = AxisSpace.from_robot(Robot(), prog.space)
    w = space.to_bending(prog.words)
    n = np.maximum(np.round(prog.duration / 1e-3).astype(int), 1)
    pos, line = [np.repeat(prog.words[:1], 20, axis=0)], [np.full(20, prog.line[0])]
    for j in range(1, len(w)):
        f = (np.arange(1, n[j] + 1) / n[j])[:, None]
        pos.append(space.from_bending(w[j - 1] + f * (w[j] - w[j - 1])))
        line.append(np.full(n[j], prog.line[j]))
    return np.concatenate(pos), np.concatenate(line)


def test_a_target_passed_after_the_line_has_turned_is_passed():
    """``motion.program-line`` leads the samples (2 servo periods, more inside a blend, where
    it names the faster block): a target reached 8 samples after the line turned is still
    found on the executed path (before, the search stopped 5 samples after the turn and
    reported the last sample's distance: on a dome contour at 50 mm/s, 0.026 mm where the
    controller passed within 0.004 mm)."""
    prog = lr.read_blocks((GOLDEN / "dome_contour.ngc").read_text())
    positions, lines = _exact_samples(prog)
    lead = 8
    led = np.concatenate([lines[lead:], np.full(lead, lines[-1])])
    run = lr.Run(1e-3, positions, led, np.arange(len(led)), 0, {}, [], "")
    ex = lr.analyse(run, prog)
    assert ex.cut_targets > 200
    assert ex.target_miss_mm < 1e-4, ex.target_miss_mm


def test_chord_reference_is_met_by_an_exact_execution():
    """The chord and target checks pass for samples that follow the program's own model
    (linear in the bending vector, every block's end reached), and catch a tip that is
    moved off the path: the checks themselves can fail."""
    path = GOLDEN / "fig8_line.ngc"
    prog = lr.read_blocks(path.read_text())
    positions, lines = _exact_samples(prog)
    n = np.maximum(np.round(prog.duration / 1e-3).astype(int), 1)
    run = lr.Run(1e-3, positions, lines, np.arange(len(lines)), 0, {}, [], "")
    ex = lr.analyse(run, prog)
    assert ex.missing == () and ex.errors == ()
    assert ex.chord_dev_mm < 0.5 * ex.path_mm and ex.target_excess_mm <= 0
    assert math.isclose(ex.duration_s, n[1:].sum() * 1e-3)
    # move the samples of block 10 sideways by 2 path tolerances (tool space: via the words)
    bad = positions.copy()
    k = np.flatnonzero(lines == prog.line[10])
    bad[k, 1] += 0.05  # v1 + 0.05 deg: ~0.26 mm at the tip of a 300 mm arm
    ex_bad = lr.analyse(lr.Run(1e-3, bad, lines, np.arange(len(lines)), 0, {}, [], ""), prog)
    assert ex_bad.chord_dev_mm > ex.path_mm and ex_bad.target_excess_mm > 0
