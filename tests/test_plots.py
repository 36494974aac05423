"""Pictures: written, the requested size, not blank; HTML self-contained; the CLI around them."""

from __future__ import annotations

import json
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import trimesh
from matplotlib.colors import to_rgb
from matplotlib.image import imread

from hrsa_cam import plots, preview
from hrsa_cam import workspace as ws
from hrsa_cam.confinement import Bore, Box, MeshKeepOut
from hrsa_cam.exceptions import InputError, ShapeError
from hrsa_cam.robot import Robot

ROOT = Path(__file__).resolve().parents[1]
JOBS = ROOT / "jobs"


def rgb(path: Path) -> np.ndarray:
    img = imread(path)
    return img[..., :3]


def count_colour(img: np.ndarray, colour: str, tol: float = 0.04) -> int:
    """Pixels within ``tol`` (per channel) of a colour."""
    return int(np.count_nonzero(np.all(np.abs(img - np.array(to_rgb(colour))) < tol, axis=-1)))


def count_shades(img: np.ndarray, colour: str, tol: float = 0.02) -> int:
    """Pixels that are a darker or lighter shade of a colour (same chromaticity), not grey."""
    c = np.array(to_rgb(colour))
    s = img.sum(axis=-1, keepdims=True)
    chroma = np.divide(img, s, out=np.zeros_like(img), where=s > 0.3)
    grey = np.ptp(img, axis=-1) < 0.05
    return int(np.count_nonzero(np.all(np.abs(chroma - c / c.sum()) < tol, axis=-1) & ~grey))


def scene(n: int = 40) -> preview.PreviewData:
    """An arm reaching a slab from below, with a box and a bore keep-out: no planner needed."""
    rng = np.random.default_rng(0)
    base = np.eye(4)
    base[:3, 3] = (0.0, 0.0, -280.0)
    robot = Robot(base=base)
    q = np.column_stack([rng.uniform(-0.3, 0.3, (n, 6))])
    q[:, 1::2] = np.linspace(0.05, 0.25, n)[:, None]
    tips = robot.tool_pose(q)[:, :3, 3]
    top = float(tips[:, 2].max())
    part = trimesh.creation.box(extents=(160.0, 160.0, 10.0))
    part.apply_translation((0.0, 0.0, top + 5.0))
    err = np.abs(rng.normal(0, 0.004, n))
    return preview.PreviewData(
        title="test scene",
        robot=robot,
        part=part,
        keep_outs=(
            Box(center=(60.0, 0.0, -100.0), size=(20.0, 20.0, 60.0)),
            Bore((0.0, 0.0, -300.0), (0.0, 0.0, -200.0), 40.0),
            MeshKeepOut(part),
        ),
        positions=tips,
        axes=np.tile([0.0, 0.0, 1.0], (n, 1)),
        position_error=err,
        axis_error=err * 1e-3,
        clearance=np.linspace(5.0, 1.0, n),
        strategy=np.where(np.arange(n) < n // 2, 2, 6),
        operation=np.zeros(n, dtype=int),
        operation_names=("op",),
        point=np.arange(n),
        q=q,
        marked=np.ones(n, dtype=bool),
        position_tol_mm=0.01,
    )


# --------------------------------------------------------------------------- draw steps


def test_tube_rings_are_round_normal_and_untwisted():
    """Every ring vertex is one radius from its backbone point, in the plane normal to the
    tangent (closed form of a helix), and rings do not twist: a vertex moves less than the
    backbone step plus a small turn between consecutive rings."""
    s = np.linspace(0.0, 4.0, 81)
    pts = np.stack([60 * np.cos(s), 60 * np.sin(s), 25 * s], axis=-1)  # a helix, mm
    tangent = np.stack([-60 * np.sin(s), 60 * np.cos(s), np.full_like(s, 25.0)], axis=-1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    m, r = 16, 4.0
    verts, faces = preview.tube(pts, r, m=m)
    rings = verts.reshape(len(pts), m, 3) - pts[:, None]
    np.testing.assert_allclose(np.linalg.norm(rings, axis=-1), r, rtol=1e-12)
    inner = np.abs(np.einsum("nmj,nj->nm", rings, tangent))[1:-1]  # central differences inside
    assert inner.max() < 0.02 * r
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    moved = np.linalg.norm(np.diff(rings, axis=0), axis=-1).max(axis=1)
    assert np.all(moved < 0.5 * r + step)
    assert faces.shape == (2 * (len(pts) - 1) * m, 3) and faces.max() == len(verts) - 1


def test_draw_steps_cover_the_scene_once():
    data = scene(12)
    steps = preview.draw_steps(data, "strategy", at=[0, 5])
    surfaces = [st for st in steps if isinstance(st, preview.Surface)]
    # The part once (shaded), the box and the bore as keep-outs; the part's own keep-out mesh
    # is not drawn a second time.
    assert [st.role for st in surfaces] == ["part", "keep_out", "keep_out"]
    markers = [st for st in steps if isinstance(st, preview.StrategyMarkers)]
    assert sorted(st.dof for st in markers) == [2, 6]
    got = np.sort(np.concatenate([st.index for st in markers]))
    np.testing.assert_array_equal(got, np.arange(12))  # every marked point exactly once
    arms = [st for st in steps if isinstance(st, preview.ArmPose)]
    assert [a.index for a in arms] == [0, 5] and arms[0].label == "first"
    assert arms[0].backbone.shape == (3, 41, 3)
    # The backbone ends at the end effector (forward kinematics through the base pose).
    end = data.robot.end_effector(data.q[[0, 5]])[:, :3, 3]
    np.testing.assert_allclose([a.backbone[2, -1] for a in arms], end, atol=1e-9)
    (err_,) = [st for st in preview.draw_steps(data) if isinstance(st, preview.ErrorMarkers)]
    assert err_.vmax == max(float(data.position_error.max()), 0.01)
    with pytest.raises(InputError, match="at"):
        preview.draw_steps(data, at=[12])


# --------------------------------------------------------------------------- PNGs


def test_workspace_plot_size_and_section_colours(tmp_path):
    cloud = ws.sample(600, seed=1)
    out = tmp_path / "ws.png"
    ext = {"max_height_mm": 300.0, "min_height_mm": -100.0, "max_radius_mm": 263.66, "q": [0]}
    assert plots.plot_workspace(cloud.tips, cloud.section_ends, ext, out, (900, 700)) == (900, 700)
    img = rgb(out)
    assert img.shape[:2] == (700, 900)
    for colour in plots.STYLE["sections"]:
        assert count_colour(img, colour) > 50, colour


def test_workspace_plot_rejects_bad_shapes(tmp_path):
    with pytest.raises(ShapeError):
        plots.plot_workspace(np.zeros((5, 2)), np.zeros((5, 3, 3)), {}, tmp_path / "x.png")
    with pytest.raises(ShapeError):
        plots.plot_workspace(np.zeros((5, 3)), np.zeros((5, 3)), {}, tmp_path / "x.png")


@pytest.mark.parametrize("size", [(1001, 777), (640, 480)])
def test_preview_png_by_strategy_has_part_and_path_colours(tmp_path, size):
    data = scene()
    out = tmp_path / "p.png"
    assert plots.render_preview(data, out, size_px=size, color="strategy") == size
    img = rgb(out)
    assert img.shape[:2] == (size[1], size[0])
    assert count_shades(img, plots.STYLE["part"]) > 500  # the shaded part
    for dof in (2, 6):
        assert count_colour(img, plots.STYLE["strategy"][dof]) > 20, dof
    assert count_colour(img, plots.STYLE["strategy"][4]) == 0  # no 4-DoF point exists


def test_preview_png_by_error_is_deterministic_and_not_blank(tmp_path):
    data = scene()
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    plots.render_preview(data, a, size_px=(800, 600), at=[0, 5])
    plots.render_preview(data, b, size_px=(800, 600), at=[0, 5])
    assert a.read_bytes() == b.read_bytes()
    img = rgb(a)
    assert count_shades(img, plots.STYLE["part"]) > 300
    for colour in plots.STYLE["sections"]:  # the arm's three section bodies
        assert count_shades(img, colour, tol=0.05) > 30, colour
    assert np.ptp(img) > 0.5


def test_preview_rejects_bad_requests(tmp_path):
    data = scene(5)
    with pytest.raises(InputError, match="color"):
        plots.render_preview(data, tmp_path / "x.png", color="rainbow")
    with pytest.raises(InputError, match="at"):
        plots.render_preview(data, tmp_path / "x.png", at=[99])
    with pytest.raises(InputError, match="size"):
        plots.render_preview(data, tmp_path / "x.png", size_px=(10, 10))
    assert not (tmp_path / "x.png").exists()


def test_parse_at_and_size():
    data = scene(10)
    worst = int(np.argmax(data.position_error))
    assert preview.parse_at("first,worst,last", data) == list(dict.fromkeys([0, worst, 9]))
    assert preview.parse_at("3, 3,first", data) == [3, 0]
    with pytest.raises(InputError, match="--at"):
        preview.parse_at("middle", data)
    with pytest.raises(InputError, match="--at"):
        preview.parse_at("10", data)
    assert plots.parse_size("1600x1200") == (1600, 1200)
    with pytest.raises(InputError, match="size"):
        plots.parse_size("big")


def test_program_error_plot(tmp_path):
    m = 200
    t = np.linspace(0.0, 20.0, m)
    use = np.abs(np.sin(t[:, None] + np.arange(6))) * 0.8
    out = tmp_path / "e.png"
    size = plots.plot_program_errors(
        t,
        np.full(m, 0.002),
        np.full(m, 1e-3),
        np.linspace(3.0, -1.0, m),
        np.full(m, 5.0),
        np.where(t > 5, 5.0, np.nan),
        use,
        out,
        size_px=(1000, 900),
        tolerances={"position_mm": 0.01, "axis_rad": 0.0087},
    )
    assert size == (1000, 900)
    img = rgb(out)
    assert img.shape[:2] == (900, 1000)
    assert count_colour(img, "#1f77b4") > 200  # the series
    assert count_colour(img, plots.STYLE["tolerance"]) > 200  # tolerance and limit lines
    with pytest.raises(ShapeError):
        plots.plot_program_errors(t, t[:-1], t, None, t, t, use, out)


# --------------------------------------------------------------------------- HTML


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.scripts = 0

    def handle_starttag(self, tag, attrs):
        self.scripts += tag == "script"
        self.links += [v or "" for k, v in attrs if k in ("src", "href")]


def test_html_is_self_contained_and_deterministic(tmp_path):
    pytest.importorskip("plotly")
    data = scene(12)
    a, b = tmp_path / "a.html", tmp_path / "b.html"
    plots.render_preview_html(data, a)
    plots.render_preview_html(data, b, color="error")
    text = a.read_text(encoding="utf-8")
    assert text == b.read_text(encoding="utf-8")
    parser = _Links()
    parser.feed(text)
    external = [u for u in parser.links if u.startswith(("http:", "https:", "//"))]
    assert external == []
    assert parser.scripts >= 2  # the embedded library and the figure
    assert len(text) > 1_000_000  # plotly.js itself is in the file
    assert "position error 0.0" in text  # hover text carries the point's errors
    plots.render_preview_html(data, b, color="strategy")
    assert "2 DoF" in b.read_text(encoding="utf-8")


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_html_loads_in_headless_chromium_without_console_errors(tmp_path):
    pytest.importorskip("plotly")
    page = tmp_path / "p.html"
    plots.render_preview_html(scene(12), page)
    r = subprocess.run(
        [
            "chromium", "--headless", "--no-sandbox", "--disable-gpu",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr",
            "--v=0", "--dump-dom", page.as_uri(),
        ],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    console = [ln for ln in r.stderr.splitlines() if "CONSOLE" in ln and "ERROR" in ln.upper()]
    assert console == []
    assert "hrsa-preview" in r.stdout


# --------------------------------------------------------------------------- CLI and real data


def hrsa(*args: str):
    """Run a command in-process (the entry point's own typer app); ``returncode``, out, err."""
    from types import SimpleNamespace

    from typer.testing import CliRunner

    from hrsa_cam.cli import app, load_commands

    load_commands()
    r = CliRunner().invoke(app, list(args))
    return SimpleNamespace(returncode=r.exit_code, stdout=r.stdout, stderr=r.stderr)


@pytest.fixture(scope="module")
def bore_program(tmp_path_factory):
    """The bore inspection example planned and exported once."""
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import trajectory_from_plan
    from hrsa_cam.planner import plan_job
    from hrsa_cam.program import write_program

    if not (JOBS / "bore_inspect.yaml").exists():
        pytest.skip("example job absent")
    job = load_job(JOBS / "bore_inspect.yaml")
    plan = plan_job(job)
    path = tmp_path_factory.mktemp("prog") / "bore.ngc"
    write_program(path, trajectory_from_plan(plan))
    return plan, path


def test_preview_of_a_real_plan(tmp_path, bore_program):
    plan, _ = bore_program
    data = preview.PreviewData.from_plan(plan)
    assert len(data) == sum(len(op.q) for op in plan.operations)
    np.testing.assert_allclose(data.position_error, plan.operations[0].position_error)
    out = tmp_path / "bore.png"
    plots.render_preview(data, out, size_px=(900, 700))
    img = rgb(out)
    assert img.shape[:2] == (700, 900)
    assert count_shades(img, plots.STYLE["part"]) > 300


def test_show_and_report_cli_on_a_program(tmp_path, bore_program):
    _, prog = bore_program
    job = str(JOBS / "bore_inspect.yaml")
    png, html = tmp_path / "s.png", tmp_path / "s.html"
    r = hrsa("show", str(prog), "--job", job, "-o", str(png), "--size", "700x500", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["png"]["size_px"] == [700, 500]
    assert rgb(png).shape[:2] == (500, 700)
    r = hrsa("report", str(prog), "--job", job, "--plot", str(tmp_path / "e.png"), "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["blocks"] > 0 and rep["violations"] == 0
    assert rep["min_clearance_mm"] is not None and rep["min_clearance_mm"] >= 0
    assert rgb(tmp_path / "e.png").shape[:2] == (1100, 1400)
    r = hrsa("show", str(prog), "--html", str(html), "--color", "strategy", "--at", "0,last")
    assert r.returncode == 0, r.stderr
    assert html.exists()


def test_show_exit_1_when_the_independent_check_fails(tmp_path, bore_program):
    _, prog = bore_program
    lines = prog.read_text().splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if " G1 " in ln)
    words = lines[k].split(" ")
    j = next(i for i, w in enumerate(words) if w.startswith("Y"))
    words[j] = f"Y{float(words[j][1:]) + 3.0:.6f}"  # bend section 1 by 3 more degrees
    lines[k] = " ".join(words)
    bad = tmp_path / "bad.ngc"
    bad.write_text("".join(lines))
    r = hrsa("show", str(bad), "-o", str(tmp_path / "bad.png"), "--json", "-q")
    assert r.returncode == 1, r.stderr
    assert json.loads(r.stdout)["failing"] >= 1
    assert (tmp_path / "bad.png").exists()


def test_show_cli_errors_are_one_line_exit_2(tmp_path):
    for args in (
        ["show", str(tmp_path / "missing.ngc"), "-o", str(tmp_path / "x.png")],
        ["show", str(JOBS / "bore_inspect.yaml")],  # nothing to write
        ["show", str(JOBS / "bore_inspect.yaml"), "-o", "x.png", "--color", "rainbow"],
        ["show", str(JOBS / "bore_inspect.yaml"), "-o", "x.png", "--size", "huge"],
    ):
        r = hrsa(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "x.png").exists()


def test_reach_plot_size_deterministic_and_coloured(tmp_path):
    rng = np.random.default_rng(0)
    band = rng.uniform(0, 100, (2, 500))
    panel = plots.ReachPanel(
        "axis",
        band[0],
        band[1],
        np.array([10.0, 80.0]),
        np.array([20.0, 90.0]),
        np.array([True, False]),
    )
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert plots.plot_reach([panel, panel], a, size_px=(900, 500)) == (900, 500)
    plots.plot_reach([panel, panel], b, size_px=(900, 500))
    assert a.read_bytes() == b.read_bytes()
    img = rgb(a)
    assert count_shades(img, "#2ca02c") > 20 and count_shades(img, "#d62728") > 20
    with pytest.raises(InputError):
        plots.plot_reach([], a)


def test_preview_view_moves_the_camera(tmp_path):
    data = scene()
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    plots.render_preview(data, a, size_px=(400, 300), view=(90.0, -90.0))
    plots.render_preview(data, b, size_px=(400, 300), view=(0.0, 0.0))
    assert a.read_bytes() != b.read_bytes()
    assert plots._eye((90.0, 0.0)) == {"x": 0.0, "y": 0.0, "z": 2.0}
