"""``hrsa show --color gouge``: the tool path coloured by the tool's gouge margin from the part.

The part is a slab of our own whose underside is the plane z = 285 mm, worked from below by a
2 mm ball along a free-space line (``project: false``: the targets are taken as given) at
z = 282 mm, 1 mm clear of the surface, except for one vertex planted 1.5 mm higher: the ball
there is 0.5 mm into the part, and the points on the ramps to it less. The margins are checked
against trimesh's exact closest-point distances, signed by its ``contains`` (not our code),
for the planner's figures (a job) and for the independent ones (a program with its job).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scenes
import trimesh
from matplotlib.colors import to_rgba
from matplotlib.image import imread

from hrsa_cam import plots, preview
from hrsa_cam.exceptions import InputError
from hrsa_cam.job import load_job
from hrsa_cam.kinds import KIND_LETTER, PointKind
from hrsa_cam.pipeline import trajectory_from_plan
from hrsa_cam.planner import plan_job
from hrsa_cam.program import read_program, write_program

ROOT = Path(__file__).resolve().parents[1]
JOBS = ROOT / "jobs"

BALL_MM = 2.0
#: The line's height and the planted vertex's: margins 1 mm and -0.5 mm.
LINE_Z, PEAK_Z = 282.0, 283.5


def _job_yaml(name: str, peak_z: float) -> str:
    return f"""version: 1
name: {name}
part: {{mesh: slab.stl, units: mm}}
robot:
  tool: {{type: ball, radius_mm: {BALL_MM}}}
  body_radius_mm: 2
confinement: {{include_part: false}}
tolerances: {{position_mm: 0.01, axis_deg: 0.5, path_mm: 0.05}}
feed_mm_s: 5
safe_standoff_mm: 5
operations:
  - name: line
    type: path
    points_mm: [[-6, 0, {LINE_Z}], [-1, 0, {LINE_Z}], [0, 0, {peak_z}], [1, 0, {LINE_Z}],
                [6, 0, {LINE_Z}]]
    sample_interval_mm: 1
    project: false
    axis: {{mode: fixed, direction: [0, 0, 1]}}
"""


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    """The slab, a gouging job and a clear one, each planned once and its program written."""
    d = tmp_path_factory.mktemp("slab")
    xs = ys = np.linspace(-20.0, 20.0, 21)
    mesh = scenes.heightfield_slab(xs, ys, np.full((21, 21), 285.0), 300.0)
    data = mesh.export(file_type="stl")
    assert isinstance(data, bytes)
    (d / "slab.stl").write_bytes(data)
    out = {"dir": d, "mesh": mesh}
    for name, peak in (("gouge", PEAK_Z), ("clear", LINE_Z)):
        path = d / f"{name}.yaml"
        path.write_text(_job_yaml(name, peak))
        job = load_job(path)
        plan = plan_job(job)
        ngc = d / f"{name}.ngc"
        write_program(ngc, trajectory_from_plan(plan))  # written even where points fail
        out[name] = {"path": path, "job": job, "plan": plan, "ngc": ngc}
    return out


def exact_margin(mesh: trimesh.Trimesh, centres: np.ndarray) -> np.ndarray:
    """A ball's margin, mm ``(K,)``: its centre's exact distance from the mesh (trimesh's
    closest point), negative inside (trimesh's ``contains``), minus the radius."""
    _, dist, _ = trimesh.proximity.closest_point(mesh, centres)
    return np.where(mesh.contains(centres), -dist, dist) - BALL_MM


def gouge_step(data: preview.PreviewData) -> preview.GougeMarkers:
    (step,) = [s for s in preview.draw_steps(data, "gouge") if isinstance(s, preview.GougeMarkers)]
    return step


def test_a_job_shows_the_planners_margins_negative_where_the_ball_is_in_the_part(slab):
    g = slab["gouge"]
    data = preview.PreviewData.from_plan(g["plan"])
    job = g["job"]
    kinds = np.concatenate([op.toolpath.kinds for op in g["plan"].operations])
    cut = kinds == PointKind.CUT
    # every cut point has a margin: the pass's last one too (the planner charges it to the
    # interval before it; preview.plan_gouge gives it that interval's margin)
    truth = exact_margin(slab["mesh"], job.robot.tool_pose(data.q)[:, :3, 3])
    assert data.gouge is not None and np.isfinite(data.gouge[cut]).all()
    peak = int(np.argmin(np.linalg.norm(data.positions - [0.0, 0.0, PEAK_Z], axis=1)))
    assert truth[peak] == pytest.approx(-0.5, abs=1e-3)
    # The planner's margin is the tool at the point and along the motion to the next point:
    # never above the point's own, and where the motion climbs out (the peak and after it)
    # the point's own, within the curve's share of the path tolerance.
    assert np.all(data.gouge[cut] <= truth[cut] + 1e-6)
    climbing = cut & (data.positions[:, 0] >= 0.0) & (truth < 0.0)
    assert climbing[peak] and climbing.sum() >= 2
    np.testing.assert_allclose(data.gouge[climbing], truth[climbing], atol=0.05)
    assert np.all(data.gouge[cut & (truth < -0.05)] < 0.0)
    # the flat ends are 1 mm clear
    flat = cut & (np.abs(data.positions[:, 0]) >= 3.0)
    np.testing.assert_allclose(data.gouge[flat], 1.0, atol=0.01)
    assert data.gouge_tol_mm == pytest.approx(0.05)


def test_gouge_colours_diverge_about_zero_and_grey_where_not_judged(slab):
    data = preview.PreviewData.from_plan(slab["gouge"]["plan"])
    step = gouge_step(data)
    assert step.vlim == pytest.approx(np.nanmax(np.abs(step.margin)))  # symmetric limits
    colours = plots.gouge_colours(step)
    assert colours.shape == (len(step.index), 4)
    neg, pos = int(np.nanargmin(step.margin)), int(np.nanargmax(step.margin))
    assert step.margin[neg] < -0.4 and step.margin[pos] > 0.9
    r, _, b, _ = colours[neg]
    assert r > b + 0.3  # into the part: the red end
    r, _, b, _ = colours[pos]
    assert b > r + 0.3  # clear: the blue end
    # a margin of 0 sits in the middle of the scale: neither end
    zero = dataclasses.replace(step, margin=np.zeros_like(step.margin))
    mid = plots.gouge_colours(zero)[0]
    assert np.linalg.norm(mid - colours[neg]) > 0.3 and np.linalg.norm(mid - colours[pos]) > 0.3
    # points not judged: grey, and said why
    g = data.gouge.copy()
    g[step.index[:3]] = np.nan
    unjudged = gouge_step(dataclasses.replace(data, gouge=g, gouge_unjudged="inspection"))
    grey = plots.gouge_colours(unjudged)
    assert not unjudged.judged[:3].any() and unjudged.judged[3:].all()
    np.testing.assert_allclose(grey[:3], np.tile(to_rgba(plots.STYLE["gouge_unjudged"]), (3, 1)))
    assert unjudged.unjudged == "inspection"


def test_a_program_with_its_job_gets_independent_margins_at_its_blocks(slab):
    g = slab["gouge"]
    program = read_program(g["ngc"])
    data = preview.PreviewData.from_program(program, None, g["job"])
    robot = program.robot
    # FK of the program's joints (the real arm's, mapped from the words), then trimesh
    truth = exact_margin(
        slab["mesh"], robot.tool_pose(robot.actual_joints(program.blocks.q))[:, :3, 3]
    )
    assert data.gouge is not None
    np.testing.assert_allclose(data.gouge, truth, atol=1e-6)
    cut = np.asarray(program.blocks.kind) == KIND_LETTER[PointKind.CUT]
    assert data.gouge[cut].min() == pytest.approx(-0.5, abs=1e-3)
    step = gouge_step(data)
    assert step.margin.min() == pytest.approx(-0.5, abs=1e-3) and step.judged.all()
    # Without its job a program has no part: no margins, and no gouge colouring.
    bare = preview.PreviewData.from_program(program)
    assert bare.gouge is None
    with pytest.raises(InputError, match="job"):
        preview.draw_steps(bare, "gouge")


def test_an_inspection_job_shows_grey_and_says_why():
    job = load_job(JOBS / "bore_inspect.yaml")
    data = preview.PreviewData.from_plan(plan_job(job))
    step = gouge_step(data)
    assert len(step.index) > 0 and not step.judged.any()
    assert step.unjudged == "inspection"


def test_show_cli_colours_by_gouge(slab, cli, tmp_path):
    c = slab["clear"]
    png = tmp_path / "job.png"
    r = cli("show", str(c["path"]), "-o", str(png), "--color", "gouge", "--size", "400x300",
            "--json", "-q")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["png"]["size_px"] == [400, 300] and imread(png).shape[:2] == (300, 400)
    assert out["min_gouge_margin_mm"] == pytest.approx(1.0, abs=0.01)
    png = tmp_path / "prog.png"
    r = cli("show", str(c["ngc"]), "--job", str(c["path"]), "-o", str(png), "--color", "gouge",
            "--size", "400x300", "--json", "-q")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["min_gouge_margin_mm"] == pytest.approx(1.0, abs=0.01)
    assert imread(png).shape[:2] == (300, 400)
    # A gouging program: written, the margin in the figures, exit 1 (verify rejects it).
    g = slab["gouge"]
    r = cli("show", str(g["ngc"]), "--job", str(g["path"]), "-o", str(tmp_path / "g.png"),
            "--color", "gouge", "--size", "400x300", "--json", "-q")  # fmt: skip
    assert r.exit_code == 1, r.stderr
    assert json.loads(r.stdout)["min_gouge_margin_mm"] == pytest.approx(-0.5, abs=1e-3)
    assert (tmp_path / "g.png").exists()


def test_show_cli_gouge_of_a_program_needs_its_job(slab, cli, tmp_path):
    png = tmp_path / "x.png"
    r = cli("show", str(slab["clear"]["ngc"]), "-o", str(png), "--color", "gouge")
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--color gouge" in lines[0] and "--job" in lines[0]
    assert "Traceback" not in r.stderr and not png.exists()


def test_html_gouge_view_labels_its_scale(slab, tmp_path):
    pytest.importorskip("plotly")
    data = preview.PreviewData.from_plan(slab["gouge"]["plan"])
    g = data.gouge.copy()
    g[np.flatnonzero(data.marked)[:2]] = np.nan
    out = tmp_path / "g.html"
    plots.render_preview_html(dataclasses.replace(data, gouge=g), out, color="gouge")
    html = out.read_text()
    assert plots.GOUGE_LABEL.replace("<", "\\u003c") in html  # plotly escapes "<" in JSON
    assert "gouge not judged (not judged by the planner)" in html
    assert "gouge margin -0.5000 mm" in html  # the hover text of the peak
