"""Point-to-point moves (retract, approach, link) judged by one rule in the planner and verify.

The rule: the tool's solid may enter the part by at most ``gouge_mm`` anywhere; the body's
contact exemption (the contact model: only the body at the contact, see hrsa_cam.confinement)
holds at a touching cut point and on the moves that leave or reach one, including the
waypoints the planner puts into a retract or approach to keep it off the part; the retract's
last and the approach's first point (at standoff) and the links between passes have none.

Before this rule the planner exempted its retract waypoints (touching, as the cut point they
leave) while verify did not: ``hrsa plan`` of a blade raster refused its own program (the body
0.32 mm inside the margin at a retract waypoint 5 mm off the surface, on move blocks ``M``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import oracle
import pytest
import yaml

from hrsa_cam.kinds import PointKind
from hrsa_cam.program import read_program
from hrsa_cam.verify import verify_program

ROOT = Path(__file__).resolve().parents[1]


def _blade_band(folder: Path) -> Path:
    """21 passes 0.6 mm apart, 0.39 mm samples, on the blade example (3,519 points): the pass
    ending at x = +32 mm, y = 13.8 mm retracts through the planner's waypoints (measured)."""
    spec = yaml.safe_load((ROOT / "jobs" / "blade_raster.yaml").read_text())
    op = spec["operations"][0]
    op["region"]["center_mm"] = [0, 12.0, 150]
    op["region"]["size_mm"] = [64, 12.0]
    op["stepover_mm"] = 0.6
    op["sample_interval_mm"] = 0.3926
    op["strategy"] = 6
    spec["name"] = "band"
    spec["part"]["mesh"] = str(ROOT / "jobs" / "blade.stl")
    path = folder / "band.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def band(tmp_path_factory, cli_module):
    d = tmp_path_factory.mktemp("band")
    job = _blade_band(d)
    res = cli_module("plan", str(job), "-o", str(d / "out"))
    return job, d / "out" / "band.ngc", res


@pytest.fixture(scope="module")
def cli_module():
    from typer.testing import CliRunner

    from hrsa_cam.cli import app, load_commands

    load_commands()
    runner = CliRunner()
    return lambda *a: runner.invoke(app, list(a), prog_name="hrsa")


def test_retract_waypoints_plan_and_verify(band, cli_module):
    job, ngc, res = band
    assert res.exit_code == 0, res.output
    program = read_program(ngc)
    letters = program.blocks.kind
    # the case this test is about: a retract through waypoints (R points in a row)
    assert np.any((letters[:-1] == "R") & (letters[1:] == "M")), "no retract move"
    points = letters[np.isin(letters, list("CARL"))]
    assert np.any((points[:-1] == "R") & (points[1:] == "R")), "no retract waypoint planned"
    out = cli_module("verify", str(ngc), "--job", str(job))
    assert out.exit_code == 0, out.output


def test_retract_waypoints_pass_the_oracle(band):
    job, ngc, res = band
    assert res.exit_code == 0, res.output
    report = oracle.check_program(ngc, job, n=16)
    bad = {k: c.worst for k, c in report.checks.items() if not c.ok}
    assert not bad, bad


def test_link_waypoints_are_link_points():
    """A waypoint inserted into a link (retract to approach) is a LINK point, not an approach:
    verify reads the exemption from the kinds, and an approach waypoint is exempt."""
    from hrsa_cam.toolpath import ToolPath

    tp = ToolPath(
        positions=np.zeros((4, 3)),
        axes=np.tile([0.0, 0.0, 1.0], (4, 1)),
        kinds=np.array(
            [PointKind.CUT, PointKind.RETRACT, PointKind.APPROACH, PointKind.CUT], np.int8
        ),
        passes=np.array([0, 0, 1, 1], np.int32),
        normals=np.zeros((4, 3)),
        touching=np.array([True, False, False, True]),
        axis_tol=np.full(4, 0.01),
    )
    from hrsa_cam import planner

    kinds = planner._waypoint_kinds(tp, np.array([0, 1, 2]), np.array([1, 2, 3]))
    assert list(kinds) == [PointKind.RETRACT, PointKind.LINK, PointKind.APPROACH]


def test_verify_exempts_retract_and_approach_not_links(tmp_path):
    """verify's exemption by block: C (touching), R waypoint, R at standoff, link M, A at
    standoff, A waypoint, C; the moves between them take the exemption of a touching end."""
    from types import SimpleNamespace

    from hrsa_cam.verify import _touching

    kind = np.array(list("CMRMRMMAMAMC"))
    program = SimpleNamespace(
        blocks=SimpleNamespace(kind=kind, op=np.zeros(len(kind), int)),
        operations=[{"touching": True}],
    )
    blocks, across = _touching(program)  # type: ignore[arg-type]
    want_blocks = [1, 1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1]
    assert blocks.astype(int).tolist() == want_blocks
    # intervals: C-M, M-R(w), R(w)-M, M-R, R-M(link), M-M, M-A, A-M, M-A(w), A(w)-M, M-C
    assert across.astype(int).tolist() == [1, 1, 1, 1, 0, 0, 0, 1, 1, 1, 1]


def test_verify_and_program_agree(band):
    """The program plan wrote is what verify, called directly, passes."""
    job, ngc, res = band
    assert res.exit_code == 0, res.output
    from hrsa_cam.job import load_job

    report = verify_program(read_program(ngc), load_job(job))
    assert report.ok, report.violations[:3]


def test_a_waypoint_off_the_chord_is_not_the_jobs(band):
    """verify --job takes a point the job lacks for a waypoint only on the chord between two
    of the job's points: moved 0.1 mm off it, the block is flagged."""
    job, ngc, res = band
    assert res.exit_code == 0, res.output
    from hrsa_cam.job import load_job

    program = read_program(ngc)
    b = program.blocks
    pts = np.flatnonzero(b.point >= 0)
    rr = pts[:-1][(b.kind[pts[:-1]] == "R") & (b.kind[pts[1:]] == "R")]
    row = int(rr[0])
    b.target_pos[row] += np.array([0.1, 0.0, 0.0])
    report = verify_program(program, load_job(job))
    lines = {v.line for v in report.violations if v.check == "job"}
    assert int(b.line[row]) in lines
