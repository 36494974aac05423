"""`hrsa plan` and `hrsa schema`: exit codes, one-line errors, fixed outputs, byte-identical."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from hrsa_cam.cli import app, load_commands
from hrsa_cam.report import CSV_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
FIG8 = ROOT / "jobs" / "fig8_line.yaml"

load_commands()
runner = CliRunner()

JOB = """\
version: 1
name: cli
part:
  mesh: box.stl
operations:
  - name: a
    type: raster
    region:
      center_mm: [0, 0, -50]
      size_mm: [10, 10]
    stepover_mm: 2
    sample_interval_mm: 1
"""


def run(*args: str):
    return runner.invoke(app, list(args))


@pytest.fixture
def box_dir(tmp_path: Path) -> Path:
    (tmp_path / "box.stl").write_bytes(
        trimesh.creation.box(extents=(40, 40, 10)).export(file_type="stl")
    )
    return tmp_path


def one_line_error(result, *needles: str) -> str:
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("version: 1\nname: x\noperations: [\n", ("job.yaml:", "malformed YAML")),
        ("", ("job.yaml", "empty")),
        (JOB.replace("part:\n  mesh: box.stl", "part:\n  - box.stl"), ("job.yaml:4", "part")),
        (JOB.replace("stepover_mm: 2", "stepovr_mm: 2"), ("job.yaml:11", "stepovr_mm", "unknown")),
        (
            JOB.replace("stepover_mm: 2", "stepover_mm: -1"),
            ("job.yaml:11", "stepover_mm", "between 0.01 and 1000 mm"),
        ),
        (JOB.replace("box.stl", "absent.stl"), ("job.yaml:4", "part.mesh", "absent.stl")),
    ],
    ids=["malformed", "empty", "list-for-mapping", "unknown-key", "negative-stepover", "no-mesh"],
)
def test_bad_input_exits_2_with_one_line(box_dir: Path, text: str, needles):
    p = box_dir / "job.yaml"
    p.write_text(text)
    one_line_error(run("plan", str(p)), *needles)


def test_file_that_is_no_mesh(tmp_path: Path):
    (tmp_path / "box.stl").write_text("solid nothing\nendsolid nothing\n")
    p = tmp_path / "job.yaml"
    p.write_text(JOB)
    one_line_error(run("plan", str(p)), "box.stl", "not a mesh")


def test_missing_job_file(tmp_path: Path):
    one_line_error(run("plan", str(tmp_path / "none.yaml")), "none.yaml", "no such job file")


SPOT = """\
version: 1
name: cli
part:
  mesh: box.stl
  pose: {position_mm: [0, 0, 900]}
operations:
  - name: a
    type: points
    spots_mm: [[0, 0, 890]]
"""

LINE = """\
version: 1
name: line
operations:
  - name: l
    type: path
    strategy: 6
    points_mm: [[150, 20, 220], [146, 20, 220]]
    sample_interval_mm: 1
    project: false
    approach: false
    axis: {mode: fixed, direction: [0.85, 0.3741, 0.3708]}
"""


def test_unreachable_target_exits_1_and_names_it(box_dir: Path):
    text = SPOT
    p = box_dir / "job.yaml"
    p.write_text(text)
    r = run("plan", str(p), "--quiet", "-o", str(box_dir / "out"))
    assert r.exit_code == 1, r.stderr
    assert "unserved: a:" in r.stderr and "Traceback" not in r.stderr
    # A program that skips points is not one a controller should run: report, no program.
    assert "no program written" in r.stderr
    assert sorted(x.name for x in (box_dir / "out").iterdir()) == [
        "cli.report.csv",
        "cli.summary.json",
    ]
    summary = json.loads((box_dir / "out" / "cli.summary.json").read_text())
    assert summary["within_tolerance"] is False
    assert summary["operations"][0]["strategy_dof"] is None
    assert summary["unserved"] and summary["unserved"][0]["operation"] == "a"
    assert summary["cycle_time_s"] is None and summary["program"] is None


def test_plan_writes_fixed_outputs_byte_identically(tmp_path: Path):
    a, b = tmp_path / "a", tmp_path / "b"
    r1 = run("plan", str(FIG8), "-o", str(a), "--quiet")
    r2 = run("plan", str(FIG8), "-o", str(b), "--quiet")
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.stderr
    assert r1.stdout == "" and r1.stderr == ""  # --quiet
    for name in ("fig8_line.report.csv", "fig8_line.summary.json", "fig8_line.ngc"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    rows = list(csv.DictReader((a / "fig8_line.report.csv").open()))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 31
    assert all(r["ok"] == "1" and r["strategy_dof"] == "6" for r in rows)
    assert max(float(r["position_error_mm"]) for r in rows) <= 0.001
    summary = json.loads((a / "fig8_line.summary.json").read_text())
    assert {"job", "within_tolerance", "operations", "cycle_time_s", "feed_limited_time_s"} <= set(
        summary
    )
    # The path is 30 mm at the job's feed: the feed-limited time is length / feed, and the cycle
    # (which starts and ends at rest) cannot be shorter.
    assert summary["feed_limited_time_s"] == pytest.approx(30.0 / 5.0, rel=1e-6)
    assert summary["cycle_time_s"] >= summary["feed_limited_time_s"]
    assert rows[-1]["time_s"] and float(rows[-1]["time_s"]) <= summary["cycle_time_s"]
    op = summary["operations"][0]
    assert {
        "name",
        "type",
        "strategy_dof",
        "points",
        "max_position_error_mm",
        "max_axis_error_deg",
        "min_clearance_mm",
        "rejected",
    } <= set(op)
    assert op["strategy_dof"] == 6 and op["points"] == 31 and set(op["rejected"]) == {"2", "4"}


def test_json_goes_to_stdout_and_the_table_to_stderr(tmp_path: Path):
    p = tmp_path / "line.yaml"
    p.write_text(LINE)
    r = run("plan", str(p), "--json")
    assert r.exit_code == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["job"] == "line" and summary["operations"][0]["strategy_dof"] == 6
    r = run("plan", str(p))
    assert r.exit_code == 0 and r.stdout == ""
    assert "6" in r.stderr and " l " in r.stderr


def test_schema_is_json_schema():
    r = run("schema")
    assert r.exit_code == 0
    schema = json.loads(r.stdout)
    assert schema["additionalProperties"] is False
    assert {"version", "name", "operations"} <= set(schema["properties"])


def test_help_has_an_example():
    r = run("plan", "--help")
    assert r.exit_code == 0 and "hrsa plan jobs/" in r.stdout


def test_real_entry_point_no_traceback(tmp_path: Path):
    p = tmp_path / "job.yaml"
    p.write_text("version: 1\nname: x\noperations: {a: 1}\n")
    r = subprocess.run(
        [sys.executable, "-c", "from hrsa_cam.cli import main; main()", "plan", str(p)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1 and "operations" in r.stderr


def test_a_region_off_the_part_names_the_operation_line(box_dir: Path):
    p = box_dir / "job.yaml"
    p.write_text(JOB.replace("center_mm: [0, 0, -50]", "center_mm: [500, 0, -50]"))
    one_line_error(run("plan", str(p)), "job.yaml:6", "operations.0", "does not meet the part")


def test_plan_tendons_csv_matches_the_program(tmp_path: Path):
    from hrsa_cam import kinematics as kin
    from hrsa_cam.program import read_program

    r = run("plan", str(FIG8), "-o", str(tmp_path), "--quiet", "--tendons")
    assert r.exit_code == 0, r.stderr
    prog = read_program(tmp_path / "fig8_line.ngc")
    rows = list(csv.reader((tmp_path / "fig8_line.tendons.csv").open()))
    assert rows[0][0] == "t_s" and len(rows) - 1 == len(prog.blocks)
    # Each row is the tendon map of that block's joints (linear in the bending vector).
    want = kin.tendon_displacements(kin.to_bending_vector(prog.blocks.q)).reshape(
        len(prog.blocks), -1
    )
    got = np.array([[float(x) for x in row[1:]] for row in rows[1:]])
    np.testing.assert_allclose(got, want, atol=2e-6)


# --------------------------------------------------------------------------- the gate (15.4)


def _bore_variant(tmp_path: Path, old: str, new: str) -> Path:
    import shutil

    text = (ROOT / "jobs" / "bore_inspect.yaml").read_text()
    assert old in text
    shutil.copy(ROOT / "jobs" / "bore.stl", tmp_path / "bore.stl")
    p = tmp_path / "bore_inspect.yaml"
    p.write_text(text.replace(old, new))
    return p


def _fig8_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = FIG8.read_text()
    assert old in text
    p = tmp_path / "fig8_line.yaml"
    p.write_text(text.replace(old, new))
    return p


@pytest.mark.parametrize(
    "variant",
    [
        ("fig8", "position_mm: 0.001 ", "position_mm: 1e298 "),
        ("fig8", "position_mm: 0.001 ", "position_mm: 5.0 "),
        ("fig8", "rpy_deg: [0, 0, 0]", "rpy_deg: [1000000, 0, 0]"),
        ("bore", "dwell_s: 0.5 ", "dwell_s: 5e-324 "),
    ],
    ids=["position-1e298", "position-5mm", "rpy-1e6", "dwell-5e-324"],
)
def test_plan_never_writes_a_program_that_verify_rejects(tmp_path: Path, variant):
    """Issue 15's reproducers: exit 1 or 2 with one line (and no program), or a program that
    verify, run afresh on the written file with the job, accepts."""
    from hrsa_cam.job import load_job
    from hrsa_cam.program import read_program
    from hrsa_cam.verify import verify_program

    which, old, new = variant
    job = (_fig8_variant if which == "fig8" else _bore_variant)(tmp_path, old, new)
    out = tmp_path / "out"
    r = run("plan", str(job), "-o", str(out), "--quiet")
    assert "Traceback" not in r.stderr
    program = out / f"{job.stem}.ngc"
    if r.exit_code == 0:
        report = verify_program(read_program(program), load_job(job))
        assert report.ok, report.violations[:3]
    else:
        assert r.exit_code in (1, 2), (r.exit_code, r.stderr)
        lines = r.stderr.strip().splitlines()
        if r.exit_code == 2:
            assert len(lines) == 1, r.stderr
        else:  # what the plan found (capped), then one line saying why there is no program
            assert lines[-1].startswith("no program written: "), r.stderr
        assert not program.exists()


def test_plan_writes_tendon_words_with_axes_tendons(tmp_path: Path):
    from hrsa_cam.program import read_program
    from hrsa_cam.verify import verify_program

    r = run("plan", str(FIG8), "-o", str(tmp_path), "--quiet", "--axes", "tendons")
    assert r.exit_code == 0, r.stderr
    prog = read_program(tmp_path / "fig8_line.ngc")
    assert prog.space.kind == "tendons" and len(prog.header["axes"].split()) == 9
    assert verify_program(prog).ok
    bad = run("plan", str(FIG8), "--quiet", "--axes", "joints")
    one_line_error(bad, "--axes", "bending")
