"""`verify` catches what the issue lists, each at the right line, and passes clean programs.

Every edit here is made on the text, as a person with an editor would, and the checksum is
recomputed (with hashlib, not with the writer) where the issue asks for it, so that only the
physical checks can catch it.
"""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam.exceptions import ProgramError
from hrsa_cam.kinds import PointKind
from hrsa_cam.program import parse_program, write_program
from hrsa_cam.robot import Robot
from hrsa_cam.timing import OperationPath, time_operations
from hrsa_cam.verify import verify_program

ROOT = Path(__file__).resolve().parents[1]
META = {"job_name": "synthetic", "job_sha256": "cd" * 32, "path_mm": 0.05, "axis_rad": 0.01}
RATES = {"velocity", "acceleration", "jerk"}


def synthetic_op(robot, n, q0, name):
    u = np.linspace(0.0, 1.0, n)[:, None]
    q = np.asarray(q0) + np.array([0.3, 0.2, 0.4, 0.1, 0.1, 0.05]) * u
    kinds = np.full(n, PointKind.CUT, np.int8)
    kinds[0], kinds[-1] = PointKind.APPROACH, PointKind.RETRACT
    return OperationPath.from_joint_path(robot, q, name=name, kinds=kinds, feed_mm_s=10.0)


@pytest.fixture(scope="module")
def bore():
    """The bore inspection example, planned and exported in memory: ``(job, program)``."""
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import run_job

    job = load_job(ROOT / "jobs" / "bore_inspect.yaml")
    result = run_job(job)
    assert result.accepted, result.verification.violations[:3]
    return job, result.export.program


@pytest.fixture(scope="module")
def program(tmp_path_factory):
    robot = Robot()
    ops = [
        synthetic_op(robot, 200, [0.2, 0.4, -0.5, 0.3, 0.1, 0.2], "a"),
        synthetic_op(robot, 150, [0.4] * 6, "b"),
    ]
    path = tmp_path_factory.mktemp("v") / "p.ngc"
    write_program(path, time_operations(robot, ops, meta=META))
    return path


def lines_of(path):
    return path.read_text().split("\n")[:-1]


def reseal(lines):
    """Recompute the footer over the edited body (what a careful forger would do)."""
    i = next(k for k, ln in enumerate(lines) if ln.startswith("(hrsa body.sha256"))
    body = "\n".join(lines[:i]) + "\n"
    lines = [*lines[:i], f"(hrsa body.sha256 = {hashlib.sha256(body.encode()).hexdigest()})"]
    return "\n".join([*lines, "%"]) + "\n"


def cut_block_index(lines, which=0.5):
    """Index of a CUT block line about ``which`` of the way through the first operation."""
    idx = [k for k, ln in enumerate(lines) if " k=C " in ln and " o=0 " in ln]
    return idx[int(len(idx) * which)]


def checks_at(report, line):
    return {v.check for v in report.violations if v.line == line}


def test_clean_program_passes(program):
    report = verify_program(parse_program(program.read_text()))
    assert report.ok, report.violations[:5]
    assert report.blocks > 300
    assert report.deviation.max() <= META["path_mm"]


def test_hand_edited_joint_with_resealed_checksum(program):
    lines = lines_of(program)
    k = cut_block_index(lines)
    m = re.search(r" Y(-?\d+\.\d{6})", lines[k])
    edited = lines[k].replace(m.group(0), f" Y{float(m.group(1)) + 0.05:.6f}")
    report = verify_program(parse_program(reseal([*lines[:k], edited, *lines[k + 1 :]])))
    assert "checksum" not in {v.check for v in report.violations}
    assert "position" in checks_at(report, k + 1)


def test_edit_without_reseal_breaks_the_checksum(program):
    lines = lines_of(program)
    k = cut_block_index(lines, 0.3)
    text = "\n".join([*lines[:k], lines[k].replace(" o=0 ", " o=0  "), *lines[k + 1 :]]) + "\n"
    report = verify_program(parse_program(text))
    assert "checksum" in {v.check for v in report.violations}


def test_shortened_duration_breaks_a_limit(program):
    lines = lines_of(program)
    k = cut_block_index(lines)
    m = re.search(r" F(\d+\.\d{6})", lines[k])
    edited = lines[k].replace(m.group(0), f" F{float(m.group(1)) * 4:.6f}")
    report = verify_program(parse_program(reseal([*lines[:k], edited, *lines[k + 1 :]])))
    # A rate stencil that holds the edited block ends at it or up to three blocks after it.
    near = set().union(*(checks_at(report, k + 1 + d) for d in range(4)))
    assert near & RATES, report.violations[:5]
    assert "order" in checks_at(report, k + 1)  # its t= no longer follows from the durations


def test_reordered_blocks(program):
    lines = lines_of(program)
    k = cut_block_index(lines)
    swapped = [*lines[:k], lines[k + 1], lines[k], *lines[k + 2 :]]
    report = verify_program(parse_program(reseal(swapped)))
    assert "order" in checks_at(report, k + 1)
    assert "order" in checks_at(report, k + 2)


def test_deleted_block(program):
    lines = lines_of(program)
    k = cut_block_index(lines)
    report = verify_program(parse_program(reseal([*lines[:k], *lines[k + 1 :]])))
    assert "order" in checks_at(report, k + 1)  # the block now on that line has the wrong N
    assert any("header declares" in v.message for v in report.violations)


def test_truncated_file(program):
    text = program.read_text()
    report = verify_program(parse_program(text[: int(len(text) * 0.6)]))
    assert not report.ok
    assert "truncated" in {v.check for v in report.violations}


def test_not_a_program():
    with pytest.raises(ProgramError):
        parse_program("G1 X1 Y2\nM2\n")
    with pytest.raises(ProgramError):
        parse_program("%\n(hrsa format = something else)\n%\n")


def hrsa(*args):
    return subprocess.run(
        [sys.executable, "-c", "from hrsa_cam.cli import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_exit_codes_and_json(program, tmp_path):
    ok = hrsa("verify", str(program), "--json")
    assert ok.returncode == 0, ok.stderr
    out = json.loads(ok.stdout)
    assert out["ok"] and out["violations"] == []
    assert {c["name"] for c in out["checks"]} >= {"jerk", "position", "chord", "order", "header"}

    lines = lines_of(program)
    k = cut_block_index(lines)
    m = re.search(r" Y(-?\d+\.\d{6})", lines[k])
    bad = tmp_path / "bad.ngc"
    bad.write_text(
        reseal([*lines[:k], lines[k].replace(m.group(0), " Y45.000000"), *lines[k + 1 :]])
    )
    r = hrsa("verify", str(bad))
    assert r.returncode == 1
    assert f"{bad}:{k + 1}: position:" in r.stdout

    junk = tmp_path / "junk.ngc"
    junk.write_text("this is not a program\n")
    r = hrsa("verify", str(junk))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr


def test_standoff_outside_the_range_is_caught(tmp_path):
    robot = Robot()
    q = np.array([[0.1, 0.3, 0.2, 0.2, 0.0, 0.3], [0.4, 0.2, -0.2, 0.3, 0.5, 0.2]])
    T = robot.tool_pose(q)
    op = OperationPath(
        name="look",
        type="inspect",
        positions=T[:, :3, 3] + 30.0 * T[:, :3, 2],
        axes=T[:, :3, 2],
        kinds=np.full(2, 4, np.int8),
        passes=np.arange(2),
        q=q,
        axis_tol=np.full(2, np.deg2rad(0.2)),
        position_tol_mm=0.01,
        feed_mm_s=5.0,
        standoff_range=np.tile([20.0, 60.0], (2, 1)),
    )
    path = tmp_path / "look.ngc"
    write_program(path, time_operations(robot, [op], meta=META))
    lines = lines_of(path)
    assert verify_program(parse_program("\n".join(lines) + "\n")).ok
    k = max(i for i, ln in enumerate(lines) if " k=S " in ln)
    edited = lines[k].replace("sr=20.000000,60.000000", "sr=40.000000,60.000000")
    report = verify_program(parse_program(reseal([*lines[:k], edited, *lines[k + 1 :]])))
    assert any("standoff" in v.message for v in report.violations if v.line == k + 1)


def test_clearance_with_a_job(bore):
    """A keep-out box put where a move passes is found at that move's block; one far away is not;
    a job with another SHA-256 is named."""
    import dataclasses

    from hrsa_cam.confinement import Box, Confinement

    job, prog = bore
    b = prog.blocks
    moves = np.flatnonzero(b.kind == "M")
    k = int(moves[len(moves) // 2])
    tip = prog.robot.tool_pose(b.q[k])[:3, 3]

    def with_box(center, **kw):
        conf = Confinement(keep_outs=(Box.from_bounds(center - 1.0, center + 1.0),))
        return dataclasses.replace(job, confinement=conf, **kw)

    report = verify_program(prog, with_box(tip))
    assert "clearance" in checks_at(report, int(b.line[k]))
    far = verify_program(prog, with_box(tip + 5000.0))
    assert far.ok, far.violations[:3]
    other = verify_program(prog, with_box(tip + 5000.0, sha256="00" * 32))
    assert any("not the one" in v.message for v in other.violations)


@pytest.fixture(scope="module")
def small_text(tmp_path_factory):
    robot = Robot()
    path = tmp_path_factory.mktemp("s") / "s.ngc"
    op = synthetic_op(robot, 30, [0.2, 0.4, -0.5, 0.3, 0.1, 0.2], "a")
    write_program(path, time_operations(robot, [op], meta=META))
    return path.read_text()


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_mangled_files_never_crash_and_block_edits_are_caught(small_text, data):
    """Cut the file anywhere (never clean); delete, duplicate or swap block lines and reseal
    (never clean); garble any character and reseal (a ProgramError or a report, never another
    exception: a small edit of a tolerance can be legitimately clean)."""
    lines = small_text.split("\n")[:-1]
    blocks = [k for k, ln in enumerate(lines) if ln.startswith("N")]
    how = data.draw(st.sampled_from(["cut", "delete", "duplicate", "swap", "garble"]))
    i = data.draw(st.sampled_from(blocks))
    if how == "cut":
        # Anywhere before the closing "%" (dropping only the final newline changes nothing).
        text = small_text[: data.draw(st.integers(0, len(small_text) - 2))]
    elif how == "delete":
        text = reseal(lines[:i] + lines[i + 1 :])
    elif how == "duplicate":
        text = reseal([*lines[: i + 1], lines[i], *lines[i + 1 :]])
    elif how == "swap":
        j = data.draw(st.sampled_from([k for k in blocks if k != i]))
        lines[i], lines[j] = lines[j], lines[i]
        text = reseal(lines)
    else:
        r = data.draw(st.integers(1, len(lines) - 3))
        k = data.draw(st.integers(0, max(0, len(lines[r]) - 1)))
        ch = data.draw(st.sampled_from("0123456789-.( )XNF="))
        lines[r] = lines[r][:k] + ch + lines[r][k + 1 :]
        text = reseal(lines)
    try:
        program = parse_program(text)
    except ProgramError:
        return
    report = verify_program(program)
    if how != "garble":
        assert not report.ok


def test_joint_beyond_limits_and_foreign_interpolation(program):
    lines = lines_of(program)
    k = cut_block_index(lines)
    # A = v2 in degrees: |w2| = hypot(u2, v2) > 90 deg is beyond qb2's limit.
    m = re.search(r" A(-?\d+\.\d{6})", lines[k])
    edited = lines[k].replace(m.group(0), " A90.500000")
    report = verify_program(parse_program(reseal([*lines[:k], edited, *lines[k + 1 :]])))
    assert "limits" in checks_at(report, k + 1)
    i = next(j for j, ln in enumerate(lines) if ln.startswith("(hrsa interpolation"))
    other = [*lines[:i], "(hrsa interpolation = linear-in-bending-vector)", *lines[i + 1 :]]
    with pytest.raises(ProgramError, match="only 'linear-in-axis-words'"):
        parse_program(reseal(other))
    i = next(j for j, ln in enumerate(lines) if ln.startswith("(hrsa axes"))
    joints = [*lines[:i], "(hrsa axes = X=qd1 Y=qb1 Z=qd2 A=qb2 B=qd3 C=qb3)", *lines[i + 1 :]]
    with pytest.raises(ProgramError, match="axes"):
        parse_program(reseal(joints))


def test_faster_than_the_feed_is_caught(program):
    """A cut block sped up by a fifth breaks no joint limit here, but runs over the feed."""
    lines = lines_of(program)
    k = cut_block_index(lines)
    m = re.search(r" F(\d+\.\d{6})", lines[k])
    edited = lines[k].replace(m.group(0), f" F{float(m.group(1)) * 1.2:.6f}")
    report = verify_program(parse_program(reseal([*lines[:k], edited, *lines[k + 1 :]])))
    assert "feed" in checks_at(report, k + 1)
