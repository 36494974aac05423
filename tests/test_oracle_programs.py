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

# Measured on the programs of today's main (python bench/dense_check.py). Issue 9's planner
# (the motion judged and mended, or reported) made the dome's chord and gouge pass; format 2's
# words (issue 10) made every word-linear case pass.
KNOWN = {
    # issue 9's scenes (the ones plan refuses are in SCENES_REFUSED)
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


#: Examples that plan refuses (exit 1, no program: its own verify rejects the motion), with the
#: oracle's figures of the refused program. None since issue 9's planner (dome_contour was).
REFUSED: dict[str, str] = {}


@pytest.fixture(scope="module")
def reports(tmp_path_factory) -> dict[str, oracle.Report | None]:
    """Each example planned; its oracle report, or None when plan exited 1 honestly."""
    out: dict[str, oracle.Report | None] = {}
    for job in JOBS:
        d = tmp_path_factory.mktemp(job.stem)
        res = plan(job, d)
        assert res.returncode in (0, 1), f"{job.name}: plan exited {res.returncode}: {res.stderr}"
        if res.returncode == 1:
            assert not (d / f"{job.stem}.ngc").exists(), f"{job.name}: exit 1 with a program"
            assert "no program written" in res.stderr
            out[job.stem] = None
        else:
            out[job.stem] = oracle.check_program(d / f"{job.stem}.ngc", job, n=16)
    return out


@pytest.mark.parametrize(
    "job",
    [
        pytest.param(j.stem, marks=pytest.mark.xfail(strict=True, reason=REFUSED[j.stem]))
        if j.stem in REFUSED
        else j.stem
        for j in JOBS
    ],
)
def test_example_plan_writes_a_program(reports, job):
    assert reports[job] is not None, f"{job}: plan refused to write its program"


def _cases():
    for job in JOBS:
        for check in CHECKS:
            reason = KNOWN.get((job.stem, check))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            yield pytest.param(job.stem, check, marks=marks, id=f"{job.stem}-{check}")


@pytest.mark.parametrize(("job", "check"), list(_cases()))
def test_example_program_passes_the_dense_check(reports, job, check):
    if reports[job] is None:
        return  # plan exited 1 and said so (see test_example_plan_writes_a_program)
    c = reports[job].checks[check]
    assert c.ok, f"{job}: {check}: {c.where} (limit {c.limit:g})"


@pytest.mark.parametrize("job", [j.stem for j in JOBS])
def test_point_targets_are_the_jobs_tool_path(reports, job):
    # the blocks' point targets are written to 6 decimals
    if reports[job] is None:
        pytest.skip("plan refused to write the program")
    prog = reports[job].program
    scene = oracle.Scene.from_job(ROOT / "jobs" / f"{job}.yaml", prog)
    assert scene.toolpath_error_mm <= 1e-6


def test_every_example_job_is_judged_on_its_cut_points(reports):
    # the jobs with passes have chords to judge; the inspection job has none
    judged = {
        k: not _nan(r.checks["chord.declared"].worst) for k, r in reports.items() if r is not None
    }
    want = {j.stem: j.stem != "bore_inspect" for j in JOBS if reports[j.stem] is not None}
    assert judged == want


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


#: Scenes that plan refuses (exit 1, no program: its own verify rejects the motion) until
#: issue 9's planner fixes land; the oracle's figures of the refused programs.
SCENES_REFUSED = {
    "groove": "issue 9: refused: the axis 0.53-0.81 deg from the interpolated axis on 15 intervals",
    "roof": "issue 9: refused by the gate: blocks are placed by the tip only, the axis drifts",
    "sphere_cap": "issue 9: refused: the tool path's own chords gouge, 2 branch changes",
    "wall_behind": "issue 9: the backbone 1.49 mm into a rib behind the contact (refused)",
}


@pytest.mark.parametrize(
    "scene",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=SCENES_REFUSED[n]))
        if n in SCENES_REFUSED
        else n
        for n in scenes.ALL
    ],
)
def test_scene_plan_writes_a_program(scene_reports, scene):
    assert scene_reports[scene] is not None, f"{scene}: plan refused to write its program"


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
