"""`verify` catches what the issue lists, each at the right line, and passes clean programs.

Every edit here is made on the text, as a person with an editor would, and the checksum is
recomputed (with hashlib, not with the writer) where the issue asks for it, so that only the
physical checks can catch it.
"""

from __future__ import annotations

import hashlib
import itertools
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
from hrsa_cam.verify import cut_chords, verify_program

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
def bore_result():
    """The bore inspection example, planned, exported and verified in memory."""
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import run_job

    job = load_job(ROOT / "jobs" / "bore_inspect.yaml")
    result = run_job(job)
    assert result.accepted, result.verification.violations[:3]
    return job, result


@pytest.fixture(scope="module")
def bore(bore_result):
    """``(job, program)`` of the bore inspection example."""
    job, result = bore_result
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


# --------------------------------------------------------------------------- forgeries (issue 10)


def edit_header(lines, key, value):
    """Replace header ``key``'s value (the line must exist)."""
    i = next(j for j, ln in enumerate(lines) if ln.startswith(f"(hrsa {key} = "))
    return [*lines[:i], f"(hrsa {key} = {value})", *lines[i + 1 :]], i


def header_value(lines, key):
    return next(ln for ln in lines if ln.startswith(f"(hrsa {key} = "))[len(key) + 9 : -1]


def test_a_repeated_header_key_is_an_error(program):
    lines = lines_of(program)
    i = next(j for j, ln in enumerate(lines) if ln.startswith("(hrsa tolerance.path_mm"))
    forged = [*lines[: i + 1], "(hrsa tolerance.path_mm = 5.0)", *lines[i + 1 :]]
    prog = parse_program(reseal(forged))
    assert prog.tolerances["path_mm"] == 0.05  # the first value; the repeat is not taken
    report = verify_program(prog)
    assert "header" in checks_at(report, i + 2)


def test_crlf_file_with_the_checksum_of_its_lf_text_fails(program, tmp_path):
    text = program.read_text()
    crlf = tmp_path / "crlf.ngc"
    crlf.write_bytes(text.replace("\n", "\r\n").encode())
    from hrsa_cam.program import read_program

    report = verify_program(read_program(crlf))
    found = {v.check for v in report.violations}
    assert {"checksum", "structure"} <= found


def _blocks_with_times(lines):
    return [k for k, ln in enumerate(lines) if re.match(r"N\d+ G[014] ", ln)]


def _renumber(lines):
    out, n = [], 0
    for ln in lines:
        if re.match(r"N\d+ G[014] ", ln):
            n += 1
            ln = re.sub(r"^N\d+", f"N{n}", ln)
        out.append(ln)
    return edit_header(out, "blocks", str(n))[0]


def test_deleted_cut_block_with_its_duration_merged_is_caught(program):
    """A careful forger deletes a cut block, gives its duration to the next one (so every t=
    still adds up), renumbers and fixes the block count: the point count catches it."""
    lines = lines_of(program)
    k = cut_block_index(lines)
    point = int(re.search(r" i=(\d+) ", lines[k]).group(1))
    d_k = 60.0 / float(re.search(r" F(\d+\.\d{6})", lines[k]).group(1))
    nxt = lines[k + 1]
    f_next = re.search(r" F(\d+\.\d{6})", nxt)
    merged = 60.0 / (d_k + 60.0 / float(f_next.group(1)))
    nxt = nxt.replace(f_next.group(0), f" F{merged:.6f}")
    forged = _renumber([*lines[:k], nxt, *lines[k + 2 :]])
    report = verify_program(parse_program(reseal(forged)))
    assert not {v.check for v in report.violations} & {"checksum", "syntax"}
    missing = [v for v in report.violations if "have no block" in v.message]
    assert missing and f"point {point}" in missing[0].message


def test_a_block_longer_than_the_formats_longest_is_caught(small_text):
    """Blocks merged until one lasts over MAX_BLOCK_S (every t= still consistent)."""
    from hrsa_cam.blocks import MAX_BLOCK_S

    lines = small_text.split("\n")[:-1]
    idx = [k for k in _blocks_with_times(lines) if " k=I " in lines[k]]
    k = idx[len(idx) // 2]
    total, j = 0.0, k
    while total <= MAX_BLOCK_S:
        total += 60.0 / float(re.search(r" F(\d+\.\d{6})", lines[j]).group(1))
        j += 1
    last = lines[j - 1]
    f = re.search(r" F(\d+\.\d{6})", last)
    last = last.replace(f.group(0), f" F{60.0 / total:.6f}")
    forged = _renumber([*lines[:k], last, *lines[j:]])
    report = verify_program(parse_program(reseal(forged)))
    assert any("format's longest" in v.message for v in report.violations)


def _shift_times(lines, start, dt):
    """Subtract ``dt`` from every ``t=`` from line index ``start`` on."""
    out = list(lines)
    for j in range(start, len(out)):
        m = re.search(r"\(t=(\d+\.\d{6}) ", out[j])
        if m:
            out[j] = out[j].replace(m.group(0), f"(t={float(m.group(1)) - dt:.6f} ")
    return out


@pytest.mark.parametrize("forgery", ["acc_limit", "feed", "dwell", "standoff", "tolerance"])
def test_job_determined_header_values_are_compared_with_the_job(bore_result, forgery):
    """Each forgery is consistent in itself (verify without the job passes it) and is named
    with the job in hand."""
    job, result = bore_result
    lines = result.export.text.split("\n")[:-1]
    if forgery == "acc_limit":
        acc = " ".join(
            repr(2 * float(x)) for x in header_value(lines, "robot.acc_limit_rad_s2").split()
        )
        lines, _ = edit_header(lines, "robot.acc_limit_rad_s2", acc)
        word = " ".join(repr(2 * float(x)) for x in header_value(lines, "axis.acc_limit").split())
        lines, _ = edit_header(lines, "axis.acc_limit", word)
        needle = "robot.acc_limit_rad_s2"
    elif forgery == "feed":
        op = header_value(lines, "operation.0").replace("feed_mm_s=5.0", "feed_mm_s=50.0")
        lines, _ = edit_header(lines, "operation.0", op)
        needle = "feed_mm_s"
    elif forgery == "tolerance":
        lines, _ = edit_header(lines, "tolerance.position_mm", "0.1")
        needle = "tolerance.position_mm"
    elif forgery == "dwell":
        op = header_value(lines, "operation.0").replace("dwell_s=0.5", "dwell_s=0.1")
        lines, _ = edit_header(lines, "operation.0", op)
        for k in [k for k in _blocks_with_times(lines) if " G4 P0.500000 " in lines[k]]:
            lines[k] = lines[k].replace(" G4 P0.500000 ", " G4 P0.100000 ")
            lines = _shift_times(lines, k, 0.4)
        cycle = float(header_value(lines, "cycle_time_s")) - 0.4 * 8
        lines, _ = edit_header(lines, "cycle_time_s", f"{cycle:.6f}")
        feed_lim = float(header_value(lines, "feed_limited_time_s")) - 0.4 * 8
        lines, _ = edit_header(lines, "feed_limited_time_s", f"{feed_lim:.6f}")
        needle = "dwell_s"
    else:
        lines = [ln.replace("sr=20.000000,60.000000", "sr=10.000000,60.000000") for ln in lines]
        needle = "is not the job's"
    prog = parse_program(reseal(lines))
    alone = verify_program(prog)
    assert alone.ok, alone.violations[:3]
    with_job = verify_program(prog, job)
    assert not with_job.ok
    first = with_job.violations[0]
    assert first.check == "job" and needle in first.message, with_job.violations[:3]


# --------------------------------------------------------------------------- header sanity (15.7)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("tolerance.position_mm", "0.0"),
        ("tolerance.path_mm", "-0.05"),
        ("tolerance.axis_rad", "0.0"),
        ("robot.acc_limit_rad_s2", " ".join(["1e17"] * 6)),
        ("robot.vel_limit_rad_s", " ".join(["-1.0"] * 6)),
        ("feed_limited_time_s", "-5.0"),
        ("robot.lengths_mm", "100.0 0.0 100.0"),
    ],
)
def test_header_values_that_cannot_be_right_are_rejected(program, key, value):
    lines, i = edit_header(lines_of(program), key, value)
    try:
        prog = parse_program(reseal(lines))
    except ProgramError as exc:  # the robot itself cannot be built: unusable, exit 2
        assert key in str(exc) or "header" in str(exc)
        return
    report = verify_program(prog)
    assert "header" in checks_at(report, i + 1), report.violations[:3]


# --------------------------------------------------------------------------- the motion (issue 9.7)


def test_an_interpolated_block_moved_off_the_chord_is_caught(small_text):
    """An I block's words moved so that the tip leaves the chord between its cut points by
    several path tolerances (and the checksum resealed): the chord check, not a
    comparison with the block's own target, finds it."""
    lines = small_text.split("\n")[:-1]
    prog = parse_program("\n".join(lines) + "\n")
    b = prog.blocks
    k = int(np.flatnonzero(b.kind == "I")[len(np.flatnonzero(b.kind == "I")) // 2])
    line = int(b.line[k]) - 1
    m = re.search(r" Y(-?\d+\.\d{6})", lines[line])
    edited = lines[line].replace(m.group(0), f" Y{float(m.group(1)) + 0.1:.6f}")
    report = verify_program(parse_program(reseal([*lines[:line], edited, *lines[line + 1 :]])))
    found = checks_at(report, line + 1) | checks_at(report, line + 2)
    assert "chord" in found, report.violations[:3]


def test_limit_excess_closed_forms():
    from hrsa_cam.verify import limit_excess

    lim = np.tile([-np.pi / 2, np.pi / 2], (6, 1))
    w = np.zeros(6)
    w[0], w[1] = 1.6 * np.cos(0.3), 1.6 * np.sin(0.3)  # |w1| = 1.6 rad > 90 deg
    assert limit_excess(w, lim)[0] == pytest.approx(1.6 - np.pi / 2)
    w2 = np.zeros(6)
    w2[0], w2[1] = 0.5 * np.cos(np.radians(100)), 0.5 * np.sin(np.radians(100))
    # folded to qd = -80 deg: 10 deg from the qd limit at a radius of 0.5 rad
    assert limit_excess(w2, lim)[0] == pytest.approx(-0.5 * np.radians(10))
    # qd limited to +-30 deg: (1, 0.5) and (-1, 0.5) are in the bow tie, their midpoint
    # (0, 0.5) at qd = 90 deg is 60 deg outside at a radius of 0.5 rad
    bow = lim.copy()
    bow[0] = np.radians([-30, 30])
    a, c = np.zeros(6), np.zeros(6)
    a[:2], c[:2] = (0.4, 0.2), (-0.4, 0.2)
    assert limit_excess(a, bow)[0] <= 0 and limit_excess(c, bow)[0] <= 0
    assert limit_excess(0.5 * (a + c), bow)[0] == pytest.approx(0.2 * np.radians(60))


# --------------------------------------------------------------------------- tendon words


def test_tendon_program_verifies_and_its_words_are_the_tendons(tmp_path):
    from hrsa_cam import kinematics as kin
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import run_job

    job = load_job(ROOT / "jobs" / "fig8_line.yaml")
    result = run_job(job, axes="tendons")
    assert result.accepted, result.verification.violations[:3]
    text = result.export.text
    assert all(len(ln) < 256 for ln in text.split("\n"))
    prog = parse_program(text)
    assert prog.header["axes"].split()[-1] == "W=s3_t3" and prog.header["axis.unit"] == "mm"
    # the words are tendon_displacements of the bending vector, to their 6 decimals
    bending = run_job(job).export.program.blocks.w
    want = kin.tendon_displacements(bending).reshape(len(bending), 9)
    assert np.abs(prog.blocks.words - want).max() < 2e-6
    # a word no bending vector has: the tendons disagree
    lines = text.split("\n")[:-1]
    k = next(j for j, ln in enumerate(lines) if ln.startswith("N5 "))
    m = re.search(r" W(-?\d+\.\d{6})", lines[k])
    edited = lines[k].replace(m.group(0), f" W{float(m.group(1)) + 0.01:.6f}")
    report = verify_program(parse_program(reseal([*lines[:k], edited, *lines[k + 1 :]])))
    assert "words" in checks_at(report, k + 1)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    step=st.floats(1e-4, 0.6),
    calibrated=st.booleans(),
)
def test_interval_body_travel_bounds_the_backbone_along_the_block(seed, step, calibrated):
    # verify skips an interval whose ends clear the margin by more than this bound: every
    # backbone point, sampled densely along the word-linear motion, must stay within it of its
    # place at either end (no slack: the bound is exact, not first order).
    from hrsa_cam import kinematics as kin
    from hrsa_cam.robot import Robot
    from hrsa_cam.verify import interval_body_travel

    rng = np.random.default_rng(seed)
    robot = Robot()
    if calibrated:
        robot = Robot(  # a gain and an offset per section
            bend_gain=rng.uniform(0.9, 1.1, 3), direction_offset=rng.uniform(-0.05, 0.05, 3)
        )
    w0 = rng.uniform(-0.9, 0.9, 6)
    w1 = w0 + step * rng.normal(size=6) / np.sqrt(6)
    bound = interval_body_travel(robot, np.stack([w0, w1]))[0]
    f = np.linspace(0.0, 1.0, 257)[:, None]
    wa = robot.actual_bending((1 - f) * w0 + f * w1)
    pts = kin.backbone(kin.from_bending_vector(wa), robot.lengths, 41).points  # (257, 3, 41, 3)
    moved = np.linalg.norm(pts - pts[:1], axis=-1).max()
    moved_back = np.linalg.norm(pts - pts[-1:], axis=-1).max()
    assert max(moved, moved_back) <= bound


def test_interval_body_travel_is_nearly_reached_bending_a_straight_arm():
    # Bending section 1 of a straight arm a little swings the arm's end by about
    # |dw| (L1 / 2 + L2 + L3): the bound (|dw| times the whole length) is not loose there.
    from hrsa_cam import kinematics as kin
    from hrsa_cam.robot import Robot
    from hrsa_cam.verify import interval_body_travel

    robot = Robot()
    w1 = np.array([1e-3, 0, 0, 0, 0, 0])
    bound = interval_body_travel(robot, np.stack([np.zeros(6), w1]))[0]
    end = kin.backbone(kin.from_bending_vector(np.stack([np.zeros(6), w1])), robot.lengths, 2)
    moved = np.linalg.norm(end.points[1] - end.points[0], axis=-1).max()
    L = robot.lengths
    np.testing.assert_allclose(moved, 1e-3 * (L[0] / 2 + L[1] + L[2]), rtol=1e-3)
    assert moved <= bound <= 1.25 * moved


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from("CIAMRDS"), st.integers(0, 2)),
        min_size=0,
        max_size=40,
    )
)
def test_cut_chords_are_the_cut_pairs_with_only_interpolated_blocks_between(rows):
    # The definition, block by block: consecutive C blocks of one operation with only I
    # blocks between them.
    kind = np.array([k for k, _ in rows], dtype="<U1")
    op = np.array([o for _, o in rows], dtype=int)
    cuts = [i for i, k in enumerate(kind) if k == "C"]
    expected = [
        (a, b)
        for a, b in itertools.pairwise(cuts)
        if op[a] == op[b] and all(k == "I" for k in kind[a + 1 : b])
    ]
    got = cut_chords(kind, op)
    assert got.shape == (len(expected), 2)
    assert [tuple(map(int, r)) for r in got] == expected
