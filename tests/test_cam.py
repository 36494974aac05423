"""Issue 12: tool paths and messages that do what a CAM user expects.

Each test is one surprise a new user met, checked against closed forms (radii of a tube's
loops, a grid's points over a hole counted by hand, the straight arm's reach) or an
independent recomputation (FK of the report's joints, the body clearance recomputed).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import trimesh

from hrsa_cam import planner, preview, reach, toolpath
from hrsa_cam.exceptions import InputError, JobError
from hrsa_cam.job import Job, load_job
from hrsa_cam.kinds import PointKind
from hrsa_cam.pipeline import run_job
from hrsa_cam.report import summary

if TYPE_CHECKING:
    from conftest import CliFn, JobFolder

ROOT = Path(__file__).resolve().parents[1]
FIG8 = ROOT / "jobs" / "fig8_line.yaml"
BORE = ROOT / "jobs" / "bore_inspect.yaml"
DOME = ROOT / "jobs" / "dome_contour.yaml"
BOX = trimesh.creation.box(extents=(60, 40, 10))  # bottom face at z = -5, normal -z
BELOW = {"base": {"position_mm": [0, 0, -200]}}  # an arm base under the parts


def make_job(folder: JobFolder, mesh: trimesh.Trimesh | None, op: dict, **top) -> Job:
    spec = {"version": 1, "name": "t", "operations": [op], **top}
    if mesh is not None:
        folder.mesh(mesh, "part.stl")
        spec.setdefault("part", {"mesh": "part.stl"})
    return load_job(folder.job(spec))


def build(folder: JobFolder, mesh, op: dict, **top) -> tuple[toolpath.ToolPath, Job]:
    job = make_job(folder, mesh, op, **top)
    return toolpath.build(job.operations[0], job), job


def cut_of(tp: toolpath.ToolPath) -> np.ndarray:
    return tp.kinds == PointKind.CUT


def rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


# --------------------------------------------------------------------------- 1. contour loops

TUBE = trimesh.creation.annulus(r_min=4.5, r_max=15.0, height=40.0)  # z in [-20, 20]


def contour_op(**kw) -> dict:
    op = {"name": "c", "type": "contour", "heights_mm": [-5, 5], "sample_interval_mm": 1.0}
    op.update(kw)
    return op


@pytest.mark.parametrize(
    ("loops", "radius"),
    [
        ("outer", 15.0),
        ("inner", 4.5),
        ({"contains_mm": [0, 0, 0]}, 4.5),
        ({"contains_mm": [9, 0, 0]}, 15.0),
    ],
)
def test_contour_loop_selection_keeps_the_wall_asked_for(job_folder, loops, radius):
    tp, _ = build(job_folder, TUBE, contour_op(loops=loops), robot=BELOW)
    r = np.hypot(*tp.positions[cut_of(tp), :2].T)
    # The faceted circle lies between its inscribed and circumscribed radius (>= 32 sides).
    assert np.all(r <= radius + 1e-6) and np.all(r >= radius * math.cos(math.pi / 32) - 1e-6)
    assert tp.passes.max() == 1  # one loop at each of the two levels
    assert tp.notes["levels"] == [
        {"height_mm": h, "loops": 2, "inner": 1, "kept": 1} for h in (-5.0, 5.0)
    ]


def test_contour_all_loops_says_how_many_and_warns_of_inner_walls(job_folder):
    tp, _ = build(job_folder, TUBE, contour_op(), robot=BELOW)
    assert tp.passes.max() == 3  # two loops at each level
    assert [lv["loops"] for lv in tp.notes["levels"]] == [2, 2]
    (w,) = tp.warnings
    assert "loops inside other loops" in w and "loops: outer" in w
    # On the bore's wall the tool axis points away from the axis: into the wall.
    cut = cut_of(tp)
    inner = cut & (np.hypot(*tp.positions[:, :2].T) < 10)
    radial = tp.positions[inner, :2] / np.linalg.norm(tp.positions[inner, :2], axis=1)[:, None]
    assert np.all(np.einsum("ni,ni->n", tp.axes[inner, :2], radial) > 0.99)


def test_contour_point_outside_every_loop_is_an_error(job_folder):
    with pytest.raises(JobError, match="contains_mm"):
        build(job_folder, TUBE, contour_op(loops={"contains_mm": [100, 0, 0]}), robot=BELOW)


# --------------------------------------------------------------------------- 2. raster holes

RING = trimesh.creation.annulus(r_min=5.5, r_max=19.5, height=10.0)  # z in [-5, 5]


def ring_raster(**kw) -> dict:
    op = {
        "name": "r",
        "type": "raster",
        "region": {"center_mm": [0, 0, -50], "size_mm": [32, 30]},
        "stepover_mm": 3,
        "sample_interval_mm": 2,
    }
    op.update(kw)
    return op


def _ring_grid() -> tuple[np.ndarray, np.ndarray]:
    """The raster's grid by hand: x = -16..16 step 2 along the passes, y = -15..15 step 3."""
    x, y = np.meshgrid(np.arange(-16, 17, 2.0), np.arange(-15, 16, 3.0))
    r = np.hypot(x, y)
    # No grid point near either wall (the facets lie within 0.1 mm of the circles).
    assert np.all(np.abs(r - 5.5) > 0.4) and np.all(np.abs(r - 19.5) > 0.25)
    return r, y


@pytest.mark.parametrize(("holes", "extra_passes"), [("lift", 3), ("skip", 0)])
def test_raster_over_a_hole_counts_what_it_drops(job_folder, holes, extra_passes):
    r, _ = _ring_grid()
    in_hole, off_edge = r < 5.5, r > 19.5
    tp, _ = build(job_folder, RING, ring_raster(holes=holes), robot=BELOW)
    notes = tp.notes
    assert notes["grid_points"] == r.size
    assert notes["cut_points"] == int((~in_hole & ~off_edge).sum()) == cut_of(tp).sum()
    assert notes["dropped_over_holes"] == int(in_hole.sum())
    assert notes["dropped_off_edges"] == int(off_edge.sum())
    # Three grid lines (y = -3, 0, 3) cross the hole: lift splits each in two, skip runs on.
    assert notes["holes_crossed"] == 3
    assert tp.passes.max() + 1 == r.shape[0] + extra_passes == notes["passes"]
    (w,) = tp.warnings
    assert f"{int(in_hole.sum())} of {r.size} grid points" in w and f"holes: {holes}" in w


def test_raster_without_holes_has_no_warning(job_folder):
    tp, _ = build(
        job_folder, BOX, ring_raster(region={"center_mm": [0, 0, -50], "size_mm": [20, 20]})
    )
    assert tp.warnings == () and tp.notes["dropped_over_holes"] == 0


# --------------------------------------------------------------------------- 3. region centre

TWO_SLABS = trimesh.util.concatenate(
    [
        trimesh.creation.box(
            extents=(40, 40, 10), transform=trimesh.transformations.translation_matrix([0, 0, 5])
        ),
        trimesh.creation.box(
            extents=(40, 40, 10), transform=trimesh.transformations.translation_matrix([0, 0, 35])
        ),
    ]
)  # slabs z in [0, 10] and [30, 40]


def slab_raster(center, ray) -> dict:
    return ring_raster(region={"center_mm": center, "size_mm": [10, 10], "ray_direction": ray})


def test_raster_casts_from_the_region_centre(job_folder):
    # Between the slabs, casting up: the upper slab's underside, not the lower slab's.
    tp, _ = build(job_folder, TWO_SLABS, slab_raster([0, 0, 20], [0, 0, 1]), robot=BELOW)
    np.testing.assert_allclose(tp.positions[cut_of(tp), 2], 30.0, atol=1e-9)
    assert tp.warnings == ()


def test_a_centre_on_the_surface_sees_it(job_folder):
    tp, _ = build(job_folder, TWO_SLABS, slab_raster([0, 0, 30], [0, 0, 1]), robot=BELOW)
    np.testing.assert_allclose(tp.positions[cut_of(tp), 2], 30.0, atol=1e-9)


def test_a_reversed_ray_is_refused_naming_the_centre(job_folder):
    # Centre below the part, ray pointing away from it: nothing there (main rastered the top).
    with pytest.raises(JobError, match="center_mm"):
        build(job_folder, TWO_SLABS, slab_raster([0, 0, -50], [0, 0, -1]), robot=BELOW)


def test_a_surface_facing_away_from_the_base_is_warned(job_folder):
    # Base below, raster cast down onto the top face: it faces away from the arm.
    tp, _ = build(job_folder, TWO_SLABS, slab_raster([0, 0, 60], [0, 0, -1]), robot=BELOW)
    np.testing.assert_allclose(tp.positions[cut_of(tp), 2], 40.0, atol=1e-9)
    (w,) = tp.warnings
    assert "facing away from the arm's base" in w and f"{cut_of(tp).sum()} of" in w


def test_facing_away_is_the_sign_of_n_dot_to_base():
    base = np.array([0.0, 0.0, -100.0])
    pts = np.array([[0, 0, 0], [0, 0, 0], [50, 0, -100]], dtype=float)
    n = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0]], dtype=float)
    assert toolpath.facing_away(base, pts, n).tolist() == [False, True, True]


# --------------------------------------------------------------------------- 4. probe radius


@pytest.mark.parametrize("tool", ["ball", "probe"])
def test_probe_tip_sphere_is_offset_like_a_ball(job_folder, tool):
    op = {"name": "p", "type": "points", "spots_mm": [[5, 3, -5]]}
    tp, _ = build(job_folder, BOX, op, robot={"tool": {"type": tool, "radius_mm": 2}})
    # The sphere's centre 2 mm off the bottom face along its normal -z: touching it at the spot.
    np.testing.assert_allclose(tp.positions[cut_of(tp)], [[5, 3, -7]], atol=1e-9)


# --------------------------------------------------------------------------- 5. inspection error


@pytest.fixture(scope="module")
def bore_plan():
    job = load_job(BORE)
    return job, run_job(job)


def test_inspect_position_error_is_the_aim_miss_and_position_mm_does_not_apply(bore_plan):
    _, result = bore_plan
    (op,) = summary(result.plan, result.export)["operations"]
    assert op["type"] == "inspect" and op["tolerances"]["position_mm"] is None
    # The report's figure is the target's distance from the achieved line of sight.
    for row in rows(result.report_csv()):
        if row["kind"] != "inspect":
            continue
        t = np.array([float(row[f"target_{c}_mm"]) for c in "xyz"])
        p = np.array([float(row[f"achieved_{c}_mm"]) for c in "xyz"])
        a = np.array([float(row[f"achieved_axis_{c}"]) for c in "xyz"])
        miss = np.linalg.norm(np.cross(t - p, a / np.linalg.norm(a)))
        assert float(row["position_error_mm"]) == pytest.approx(miss, abs=2e-6)
    assert max(float(r["position_error_mm"]) for r in rows(result.report_csv())) == pytest.approx(
        op["max_position_error_mm"], abs=1e-6
    )


# --------------------------------------------------------------------------- 6. approach rows


@pytest.fixture(scope="module")
def dome_plan():
    job = load_job(DOME)
    return job, run_job(job)


def test_pose_and_move_clearance_are_separate_columns(dome_plan):
    job, result = dome_plan
    (op,) = result.plan.operations
    table = rows(result.report_csv())
    pose = np.array([float(r["pose_clearance_mm"]) for r in table])
    both = np.array([float(r["clearance_mm"]) for r in table])
    move = np.array([float(r["move_clearance_mm"] or "inf") for r in table])
    np.testing.assert_allclose(both, np.minimum(pose, move), atol=1e-3)
    # The pose column is the body clearance at the row's own joints, recomputed.
    q = np.radians(
        [[float(r[f"{n}_deg"]) for n in ("qd1", "qb1", "qd2", "qb2", "qd3", "qb3")] for r in table]
    )
    direct = job.confinement.body_clearance(job.robot, q, op.toolpath.touching).clearance
    np.testing.assert_allclose(pose, direct, atol=0.06)
    kinds = [r["kind"] for r in table]
    moves = [r["arriving_move"] for r in table]
    for i, (k, m) in enumerate(zip(kinds, moves, strict=True)):
        if k == "approach" and i > 0:
            assert m == "link"
        elif k == "retract":
            assert m == "retract"
        elif k == "cut" and kinds[i - 1] == "approach":
            assert m == "approach"


def test_a_collision_caused_by_the_move_is_named(dome_plan, tmp_path):
    from hrsa_cam.cli.plan import _unserved_lines

    _, result = dome_plan
    op = result.plan.operations[0]
    k = int(np.flatnonzero(op.toolpath.kinds == PointKind.APPROACH)[1])
    ok = op.ok.copy()
    ok[k] = False
    reason = op.reason.copy()
    reason[k] = planner.REASONS.index("collision")
    move = np.full(len(ok), np.inf)
    move[k] = -1.47
    bad = replace(
        op, ok=ok, reason=reason, move_clearance=move, pose_clearance=np.full(len(ok), 1.5)
    )
    lines = _unserved_lines(bad, tmp_path / "job.yaml")
    assert any(
        f"link move into point {k}, -1.47 mm" in ln and "clears by 1.50 mm" in ln for ln in lines
    )


# --------------------------------------------------------------------------- 7. standoff


PLATE = trimesh.creation.box(
    extents=(60, 60, 10), transform=trimesh.transformations.translation_matrix([0, 0, 300])
)  # underside at z = 295, straight above the base


def plate_job(folder: JobFolder, standoff: float, spot=(0.0, 0.0, 295.0), **robot) -> Job:
    op = {"name": "s", "type": "points", "spots_mm": [list(spot)], "strategy": 6}
    spec = {"body_radius_mm": 10, **robot}
    return make_job(
        folder,
        PLATE,
        op,
        robot=spec,
        confinement={"clearance_mm": 5},
        safe_standoff_mm=standoff,
    )


def test_a_standoff_that_can_never_clear_is_warned_with_the_least(job_folder):
    (w,) = plate_job(job_folder, 14.0).warnings
    assert "safe_standoff_mm: 14 mm can never clear" in w and "at least 15 mm" in w
    assert plate_job(job_folder, 15.0).warnings == ()
    # A ball's centre stands its radius off the surface: 3 mm less is needed.
    ball = {"tool": {"type": "ball", "radius_mm": 3}}
    assert plate_job(job_folder, 12.0, **ball).warnings == ()
    assert "at least 12 mm" in plate_job(job_folder, 11.0, **ball).warnings[0]


def test_below_the_least_standoff_the_approach_pose_collides(job_folder):
    job = plate_job(job_folder, 14.0)
    op = planner.plan_job(job).operations[0]
    app = op.toolpath.kinds == PointKind.APPROACH
    # The straight arm's end is 14 mm under the plate: 14 - (10 + 5) = -1 mm of clearance.
    assert op.pose_clearance[app][0] == pytest.approx(-1.0, abs=0.1)


# --------------------------------------------------------------------------- 8. plan's outputs


def test_plan_without_o_writes_to_out_and_says_so(cli: CliFn, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = cli("plan", str(FIG8))
    assert r.exit_code == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "fig8_line.ngc",
        "fig8_line.report.csv",
        "fig8_line.summary.json",
    ]
    assert "wrote 3 files to out/" in r.stderr


@pytest.mark.parametrize("where", ["/proc/nope", "FILE"])
def test_an_unusable_output_folder_is_named(cli: CliFn, tmp_path, where):
    if where == "FILE":
        where = str(tmp_path / "a_file")
        Path(where).write_text("x")
    r = cli("plan", str(FIG8), "-o", where)
    assert r.exit_code == 2
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(f"error: -o {where}: ") and "output folder" in line
    assert "Errno" not in line


# --------------------------------------------------------------------------- 9. one vocabulary


def test_nothing_kept_out_reads_not_checked_everywhere(cli: CliFn, tmp_path):
    r = cli("plan", str(FIG8), "-o", str(tmp_path))
    assert r.exit_code == 0, r.stderr
    summ = json.loads((tmp_path / "fig8_line.summary.json").read_text())
    assert summ["operations"][0]["min_clearance_mm"] is None
    table = rows((tmp_path / "fig8_line.report.csv").read_text())
    assert {row["clearance_mm"] for row in table} == {""}
    assert "not checked" in r.stderr
    r = cli("report", str(tmp_path / "fig8_line.ngc"))
    assert r.exit_code == 0 and "min clearance       not checked\n" in r.stdout


def test_unserved_points_are_counted_alike_by_plan_and_show(cli: CliFn, job_folder):
    high = trimesh.creation.box(
        extents=(60, 60, 10), transform=trimesh.transformations.translation_matrix([0, 0, 700])
    )
    op = {"name": "s", "type": "points", "spots_mm": [[0, 0, 695]], "strategy": 6}
    path = make_job(job_folder, high, op, robot={"body_radius_mm": 10}).path
    r = cli("plan", str(path), "-o", str(job_folder.root / "out"))
    assert r.exit_code == 1
    assert "unserved: s: 1 of 3 points" in r.stderr or "unserved: s: 3 of 3 points" in r.stderr
    n = int(r.stderr.split("unserved: s: ")[1].split(" of ")[0])
    assert f"hrsa reach {path}" in r.stderr
    summ = json.loads((job_folder.root / "out" / "t.summary.json").read_text())
    op = summ["operations"][0]
    assert op["strategy_dof"] is None and op["points"] - op["served"] == n == len(summ["unserved"])
    # The unserved points' clearance is measured (at the best effort's joints), never inf.
    assert op["min_clearance_mm"] is not None
    cells = [
        row["clearance_mm"] for row in rows((job_folder.root / "out" / "t.report.csv").read_text())
    ]
    assert all(c not in ("", "inf") for c in cells)
    assert " none " in r.stderr  # the table's word for no strategy
    s = cli("show", str(path), "-o", str(job_folder.root / "p.png"), "--size", "320x240", "--json")
    assert s.exit_code == 1
    shown = json.loads(s.stdout)
    assert shown["unserved"] == n and shown["failing"] == 0
    s = cli("show", str(path), "-o", str(job_folder.root / "p.png"), "--size", "320x240")
    assert f"unserved: {n} of 3 points" in s.stderr


# --------------------------------------------------------------------------- 10. views


def _camera(elev_azim: tuple[float, float]) -> np.ndarray:
    e, a = np.radians(elev_azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


@pytest.fixture(scope="module")
def blade_data():
    from hrsa_cam.program import read_program

    job = load_job(ROOT / "jobs" / "blade_raster.yaml")
    prog = read_program(ROOT / "tests" / "golden" / "blade_raster.ngc")
    return job, preview.PreviewData.from_program(prog, None, job)


def test_default_view_looks_across_the_arm(blade_data):
    job, data = blade_data
    d = np.asarray(job.part.bounds).mean(axis=0) - job.robot.base[:3, 3]
    d /= np.linalg.norm(d)
    across = _camera(preview.parse_view("across-arm", data))
    assert abs(across @ d) < 1e-6  # at right angles to the arm's line
    assert _camera(preview.parse_view("along-arm", data)) @ d == pytest.approx(-1.0)
    assert preview.parse_view("top", data) == (90.0, -90.0)
    assert preview.parse_view("30,45", data) == (45.0, 30.0)
    with pytest.raises(InputError, match="--view"):
        preview.parse_view("sideways", data)


def test_show_a_program_with_its_job_does_not_plan(cli: CliFn, tmp_path, monkeypatch):
    def no_plan(*a, **k):
        raise AssertionError("planned again")

    monkeypatch.setattr(planner, "plan_job", no_plan)
    out = tmp_path / "v.png"
    r = cli(
        "show",
        str(ROOT / "tests" / "golden" / "fig8_line.ngc"),
        "--job",
        str(FIG8),
        "-o",
        str(out),
        "--view",
        "top",
        "--size",
        "320x240",
        "--json",
    )
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["view"] == {"elev_deg": 90.0, "azim_deg": -90.0}
    assert out.read_bytes()[:4] == b"\x89PNG"


# --------------------------------------------------------------------------- 11. reach


def test_reach_band_holds_the_axis_and_is_thin_along_the_base_axis(job_folder):
    job = plate_job(job_folder, 20.0)
    band = reach.axis_band(job, np.array([0.0, 0.0, 1.0]), samples=20000)
    F = job.robot.tool_pose(band.q)
    np.testing.assert_allclose(F[:, :3, 2] @ [0, 0, 1.0], 1.0, atol=1e-9)  # independent FK
    np.testing.assert_allclose(F[:, :3, 3], band.tips, atol=1e-9)
    assert band.along.max() <= 300.0 + 1e-9 and band.along.max() > 299.0  # the straight arm
    # On the base's own line, only the outer ~30 mm of the 300 mm arm is reachable.
    near_line = band.lateral < 2.0
    assert near_line.any() and band.along[near_line].min() > 265.0


def test_reach_of_a_reachable_point_is_zero(job_folder):
    job = plate_job(job_folder, 20.0)
    bands, (op,) = reach.job_reach(job, samples=5000)
    assert len(bands) == 1 and op.reachable.all() and op.distance.max() < 1e-6
    assert np.all(op.shift() == 0)


def test_reach_cli_prints_the_band_and_exits_1_when_a_point_is_out(cli: CliFn, job_folder):
    mesh = trimesh.creation.box(
        extents=(60, 60, 10), transform=trimesh.transformations.translation_matrix([0, 0, 405])
    )  # underside at z = 400: 100 mm beyond the straight arm
    op = {"name": "s", "type": "points", "spots_mm": [[0, 0, 400]]}
    job = make_job(job_folder, mesh, op)
    png = job_folder.root / "reach.png"
    r = cli("reach", str(job.path), "--plot", str(png), "--json", "-q")
    assert r.exit_code == 1, r.stderr
    out = json.loads(r.stdout)
    (o,) = out["operations"]
    # The straight arm's tip (300 mm up) is the nearest with the axis along +z: the spot is
    # 100 mm beyond it, its approach and retract (20 mm below) 80 mm.
    assert o["reachable"] == 0 and o["points"] == 3
    assert o["max_distance_mm"] == pytest.approx(100.0, abs=0.01)
    np.testing.assert_allclose(o["shift_mm"], [0, 0, -(100 + 80 + 80) / 3], atol=0.01)
    assert out["axes"][0]["rows"] and png.read_bytes()[:4] == b"\x89PNG"
    r = cli("reach", str(job.path), "--axis", "0,0,1", "--json", "-q")
    assert json.loads(r.stdout)["axes"][0]["axis"] == [0.0, 0.0, 1.0]
    r = cli("reach", str(job.path), "--axis", "0,0", "-q")
    assert r.exit_code == 2 and "--axis" in r.stderr


# --------------------------------------------------------------------------- 12. open meshes


def test_projection_onto_an_open_mesh_and_a_far_face_is_warned(job_folder):
    open_box = BOX.copy()
    open_box.update_faces(open_box.face_normals[:, 2] < 0.5)  # the top removed
    assert not open_box.is_watertight
    op = {"name": "p", "type": "points", "spots_mm": [[0, 0, -6], [0, 0, 6]]}
    tp, _ = build(job_folder, open_box, op, robot=BELOW)
    assert any("not watertight" in w for w in tp.warnings)
    # The second spot snaps onto the bottom face from inside... or a side: either way not
    # the missing top; a closed box with the base below warns of a top-face spot.
    tp, _ = build(job_folder, BOX, op, robot=BELOW)
    (w,) = tp.warnings
    assert "1 of 2 spots" in w and "facing away" in w


def test_raster_over_a_real_plate_with_holes(job_folder, meshes):
    """A plate nobody here made: the points dropped over its holes are the grid points with no
    material 0.1 mm above the underside (``contains``, no ray casting of ours; at mid-thickness
    three more points are outside: blind holes from the top, which the underside covers)."""
    import shutil

    shutil.copy(meshes / "plate_holes.STL", job_folder.root / "plate.stl")
    op = ring_raster(
        region={"center_mm": [101.6, 152.4, -50], "size_mm": [180, 280]},
        stepover_mm=7,
        sample_interval_mm=3,
    )
    job = make_job(job_folder, None, op, part={"mesh": "plate.stl"}, robot=BELOW)
    tp = toolpath.build(job.operations[0], job)
    n_along = math.ceil(180 / 3) + 1
    n_lines = math.floor(280 / 7) + 1
    x, y = np.meshgrid(np.linspace(-90, 90, n_along), (np.arange(n_lines) - (n_lines - 1) / 2) * 7)
    mid = np.column_stack([x.ravel() + 101.6, y.ravel() + 152.4, np.full(x.size, 0.1)])
    solid = job.part.contains(mid)
    assert tp.notes["grid_points"] == x.size
    assert tp.notes["dropped_over_holes"] == int((~solid).sum()) > 0
    assert tp.notes["cut_points"] == int(solid.sum())
    np.testing.assert_allclose(tp.positions[cut_of(tp), 2], 0.0, atol=1e-6)  # the underside
    assert "hole(s)" in tp.warnings[0]


def test_tool_path_warnings_and_notes_reach_the_summary(dome_plan):
    from hrsa_cam.planner import Plan

    job, result = dome_plan
    op = result.plan.operations[0]
    tp = replace(op.toolpath, warnings=("warning: a hole",), notes={"holes": "lift"})
    plan = Plan(job, [replace(op, toolpath=tp)], result.plan.within_tolerance)
    summ = summary(plan)
    assert summ["warnings"] == [*job.warnings, "warning: a hole"]
    assert summ["operations"][0]["toolpath"] == {"holes": "lift"}


def test_plan_reports_the_holes_on_stderr_and_in_the_summary(cli: CliFn, job_folder):
    ring = RING.copy()
    ring.apply_translation([0, 0, 280])
    op = ring_raster(region={"center_mm": [0, 0, 250], "size_mm": [32, 30]}, strategy=6)
    path = make_job(job_folder, ring, op, robot={"tool": {"type": "ball", "radius_mm": 2}}).path
    out = job_folder.root / "out"
    r = cli("plan", str(path), "-o", str(out))
    line = next(ln for ln in r.stderr.splitlines() if "hole(s)" in ln)
    assert "operations.r" in line and "holes: lift" in line
    summ = json.loads((out / "t.summary.json").read_text())
    assert line in summ["warnings"]
    r_grid, _ = _ring_grid()
    assert summ["operations"][0]["toolpath"]["dropped_over_holes"] == int((r_grid < 5.5).sum())


def test_show_job_points_to_the_program_plan_wrote(cli: CliFn, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli("plan", str(FIG8), "-q").exit_code == 0
    r = cli("show", str(FIG8), "-o", "p.png", "--size", "320x240")
    assert r.exit_code == 0, r.stderr
    assert f"`hrsa show out/fig8_line.ngc --job {FIG8}` shows it without planning again" in r.stderr
