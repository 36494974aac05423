"""`hrsa fk` and `hrsa workspace`: in-process through the ``cli`` fixture, and once through the
real entry point (negative numbers on a real command line)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hrsa_cam import kinematics as kin


def hrsa(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", "from hrsa_cam.cli import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_fk_accepts_negative_values_and_prints_json():
    q = [0.1, -0.5, -1.2, 0.3, 0.0, -0.7]
    r = hrsa("fk", *map(str, q), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    np.testing.assert_allclose(out["pose"], kin.forward(np.array(q)), atol=1e-12)
    np.testing.assert_allclose(out["section_tips_mm"][2], kin.forward(np.array(q))[:3, 3])


def test_fk_degrees_and_lengths(cli):
    r = cli("fk", "--degrees", "0", "90", "0", "0", "0", "0", "--lengths", "50,100,100", "--json")
    assert r.exit_code == 0, r.stderr
    tip1 = json.loads(r.stdout)["section_tips_mm"][0]
    np.testing.assert_allclose(tip1, [100 / np.pi, 0, 100 / np.pi], atol=1e-12)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("fk", "1", "2", "3"), "6 joint values"),
        (("fk", "0", "0", "0", "0", "0", "nan"), "finite"),
        (("fk", "0", "0", "0", "0", "0", "x"), "numbers"),
        (("fk", "0", "0", "0", "0", "0", "0", "--lengths", "1,0,1"), "lengths"),
        (("fk", "0", "0", "0", "0", "0", "0", "--lengths", "1,2"), "--lengths"),
        (("workspace", "--lengths", "100,-1,100"), "lengths"),
    ],
)
def test_bad_input_one_line_exit_2(cli, args, needle):
    r = cli(*args)
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_debug_shows_traceback(cli):
    r = cli("--debug", "fk", "0", "0", "0", "0", "0", "nan")
    assert r.exit_code == 2 and "Traceback" in r.stderr


def test_workspace_extents_closed_form(cli):
    r = cli("workspace", "--json", "--samples", "3000")
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["max_height_mm"] == pytest.approx(300.0, abs=1e-9)  # all straight
    # Sections 1-2 bent 90 deg the same way, section 3 straight down.
    assert out["min_height_mm"] == pytest.approx(-100.0, abs=1e-6)
    # Section 1 bent 90 deg (reach 2S/pi), then 200 mm straight and horizontal.
    assert out["max_radius_mm"] == pytest.approx(200 + 200 / np.pi, abs=1e-6)
    # The paper's Fig. 5c height (363.66 mm) exceeds the 300 mm backbone: it cannot hold.
    assert out["max_height_mm"] < 363.66


def test_workspace_plot_is_written(cli, tmp_path):
    import matplotlib.image as mpimg

    out = tmp_path / "ws.png"
    r = cli("workspace", "--samples", "2000", "--plot", str(out))
    assert r.exit_code == 0, r.stderr
    img = mpimg.imread(out)
    assert img.shape[0] > 100 and img.shape[1] > 100
    # The section-1 end points are drawn in red: some strongly red pixels exist.
    red = (img[..., 0] > 0.7) & (img[..., 1] < 0.35) & (img[..., 2] < 0.35)
    assert red.sum() > 50
