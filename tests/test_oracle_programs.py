"""Every program `hrsa plan` writes, judged by the independent oracle (tests/oracle.py).

Each example job in jobs/ is planned with the CLI, and the written program is checked densely
(16 samples per block) against the job's tool path and meshes: the chord and axis deviation
between cut points under the declared interpolation and under word-linear interpolation (what
a G-code controller does), the gouge of the tool's solid, the body clearance and the joint
limits. The same for issue 9's scenes (tests/scenes.py): a plan that exits 1 with an honest
report passes; one that exits 0 must pass the oracle. The cases that fail today are strict
xfails with the figure measured, so they flip when issues 9 and 10 are fixed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import oracle
import pytest
import scenes

ROOT = Path(__file__).resolve().parents[1]
JOBS = sorted((ROOT / "jobs").glob("*.yaml"))
CHECKS = [
    "chord.declared",
    "axis.declared",
    "limits.declared",
    "gouge",
    "clearance",
    "chord.word-linear",
    "axis.word-linear",
    "limits.word-linear",
]

# Measured on the programs of today's main (python bench/dense_check.py).
KNOWN = {
    ("dome_contour", "chord.declared"): "issue 9: tip 0.144 mm from the chord (path_mm 0.05)",
    ("dome_contour", "gouge"): "issue 9: ball centre 0.138 mm closer than its radius",
    ("dome_contour", "chord.word-linear"): "issue 10: word-linear tip 50.6 mm off the chord",
    ("dome_contour", "axis.word-linear"): "issue 10: word-linear axis 21.0 deg beyond ta",
    ("blade_raster", "chord.word-linear"): "issue 10: word-linear tip 114.1 mm off the chord",
    ("blade_raster", "axis.word-linear"): "issue 10: word-linear axis 77.8 deg beyond ta",
    ("fig8_line", "axis.word-linear"): "issue 10: word-linear axis 0.0064 deg beyond 0.001",
    # issue 9's scenes
    ("groove", "axis.declared"): "issue 9: axis 0.26 deg beyond ta between cut points",
    ("groove", "gouge"): "issue 9: normal offset in a 2 mm channel: ball 1.27 mm too close",
    ("groove", "chord.word-linear"): "issue 10: word-linear tip 0.516 mm off the chord",
    ("groove", "axis.word-linear"): "issue 10: word-linear axis 1.92 deg beyond ta",
    ("roof", "chord.declared"): "issue 9: across the crease the tip leaves the chord by 3.27 mm",
    ("roof", "axis.declared"): "issue 9: across the crease the axis is 18.0 deg beyond ta",
    ("roof", "gouge"): "issue 9: across the crease the ball is 1.08 mm too close",
    ("roof", "chord.word-linear"): "issue 10: word-linear tip 6.17 mm off the chord",
    ("roof", "axis.word-linear"): "issue 10: word-linear axis 24.9 deg beyond ta",
    ("sphere_cap", "chord.declared"): "issue 9: a branch change: tip 13.9 mm off the chord",
    ("sphere_cap", "axis.declared"): "issue 9: a branch change: axis 9.19 deg beyond ta",
    ("sphere_cap", "limits.declared"): "issue 9: a branch change: joints 8.51 deg beyond limits",
    ("sphere_cap", "gouge"): "issue 9: a branch change: ball 3.14 mm too close",
    ("sphere_cap", "clearance"): "issue 9: a branch change: body 3.21 mm into the part",
    ("sphere_cap", "chord.word-linear"): "issue 10: word-linear tip 199 mm off the chord",
    ("sphere_cap", "axis.word-linear"): "issue 10: word-linear axis 79.6 deg beyond ta",
    ("sphere_cap", "limits.word-linear"): "issue 9: the blocks' joints 8.51 deg beyond limits",
    ("wall_behind", "clearance"): "issue 9: backbone 1.04 mm into a rib 7 mm behind the ball",
}


def plan(job: Path, out: Path) -> subprocess.CompletedProcess:
    """``hrsa plan JOB -o OUT`` in a fresh interpreter."""
    code = "import sys; from hrsa_cam.cli import main; sys.argv[0] = 'hrsa'; main()"
    return subprocess.run(
        [sys.executable, "-c", code, "plan", str(job), "-o", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )


@pytest.fixture(scope="module")
def reports(tmp_path_factory) -> dict[str, oracle.Report]:
    out: dict[str, oracle.Report] = {}
    for job in JOBS:
        d = tmp_path_factory.mktemp(job.stem)
        res = plan(job, d)
        assert res.returncode == 0, f"{job.name}: plan exited {res.returncode}: {res.stderr}"
        out[job.stem] = oracle.check_program(d / f"{job.stem}.ngc", job, n=16)
    return out


def _cases():
    for job in JOBS:
        for check in CHECKS:
            reason = KNOWN.get((job.stem, check))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            yield pytest.param(job.stem, check, marks=marks, id=f"{job.stem}-{check}")


@pytest.mark.parametrize(("job", "check"), list(_cases()))
def test_example_program_passes_the_dense_check(reports, job, check):
    c = reports[job].checks[check]
    assert c.ok, f"{job}: {check}: {c.where} (limit {c.limit:g})"


@pytest.mark.parametrize("job", [j.stem for j in JOBS])
def test_point_targets_are_the_jobs_tool_path(reports, job):
    # the blocks' point targets are written to 6 decimals
    prog = reports[job].program
    scene = oracle.Scene.from_job(ROOT / "jobs" / f"{job}.yaml", prog)
    assert scene.toolpath_error_mm <= 1e-6


def test_every_example_job_is_judged_on_its_cut_points(reports):
    # the jobs with passes have chords to judge; the inspection job has none
    judged = {k: not _nan(r.checks["chord.declared"].worst) for k, r in reports.items()}
    assert judged == {j.stem: j.stem != "bore_inspect" for j in JOBS}


def _nan(x: float) -> bool:
    return x != x


# ----------------------------------------------------------------------------- scenes


@pytest.fixture(scope="module")
def scene_reports(tmp_path_factory) -> dict[str, oracle.Report | None]:
    """Each scene planned; its oracle report, or None when plan exited 1 honestly."""
    out: dict[str, oracle.Report | None] = {}
    for name, build in scenes.ALL.items():
        d = tmp_path_factory.mktemp(name)
        job = build().write(d)
        res = plan(job, d / "out")
        assert res.returncode in (0, 1), f"{name}: plan exited {res.returncode}: {res.stderr}"
        if res.returncode == 1:
            summary = json.loads((d / "out" / f"{name}.summary.json").read_text())
            written = (d / "out" / f"{name}.ngc").exists()
            assert not summary["within_tolerance"] or not written, f"{name}: exit 1, all fine?"
            out[name] = None
        else:
            out[name] = oracle.check_program(d / "out" / f"{name}.ngc", job, n=16)
    return out


def _scene_cases():
    for name in scenes.ALL:
        for check in CHECKS:
            reason = KNOWN.get((name, check))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            yield pytest.param(name, check, marks=marks, id=f"{name}-{check}")


@pytest.mark.parametrize(("scene", "check"), list(_scene_cases()))
def test_scene_plan_is_honest_or_passes_the_dense_check(scene_reports, scene, check):
    rep = scene_reports[scene]
    if rep is None:
        return  # plan exited 1 and said so
    c = rep.checks[check]
    assert c.ok, f"{scene}: {check}: {c.where} (limit {c.limit:g})"


def test_scene_meshes_are_deterministic_and_watertight():
    for name, build in scenes.ALL.items():
        a, b = build(), build()
        assert a.yaml == b.yaml
        if a.mesh is not None:
            assert a.mesh.is_watertight, name
            assert a.mesh.export(file_type="stl") == b.mesh.export(file_type="stl")
