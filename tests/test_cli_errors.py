"""The CLI's error contract: unusable input is exit 2 and one line, a bug is exit 3 and says
"internal error", and --debug shows the traceback of either."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hrsa_cam import kinematics
from hrsa_cam.cli import EXIT_INPUT, EXIT_INTERNAL
from hrsa_cam.timing import TimingError

STRAIGHT = ("fk", "0", "0", "0", "0", "0", "0")


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def test_input_error_is_one_line_and_exit_2(cli):
    r = cli("fk", "1", "2", "3")
    assert r.exit_code == EXIT_INPUT == 2
    assert one_line(r.stderr) == "error: joints: expected 6 joint values, got 3"
    assert r.stdout == ""


def test_os_error_is_input_exit_2(cli, tmp_path):
    # A plot path inside a regular file: the file system refuses, nothing of ours is wrong.
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    r = cli("workspace", "--samples", "50", "--plot", str(blocker / "ws.png"))
    assert r.exit_code == 2
    line = one_line(r.stderr)
    assert line.startswith("error: ") and "internal" not in line and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "exc",
    [
        ZeroDivisionError("float division by zero"),
        # numpy's own ValueError is a bug of ours, not the user's input.
        ValueError("operands could not be broadcast together with shapes (3,) (4,)"),
        IndexError("index 6 is out of bounds for axis 0 with size 6"),
        # An HrsaError that is not an InputError: ruckig failing on valid limits.
        TimingError("ruckig could not time a move"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_anything_else_is_an_internal_error_exit_3(cli, monkeypatch, exc):
    def broken(*args, **kwargs):
        raise exc

    monkeypatch.setattr(kinematics, "frames", broken)
    r = cli(*STRAIGHT)
    assert r.exit_code == EXIT_INTERNAL == 3
    line = one_line(r.stderr)
    assert line.startswith(f"internal error: {type(exc).__name__}: {exc}")
    assert "--debug" in line and "Traceback" not in r.stderr


def test_debug_shows_the_traceback_of_an_internal_error(cli, monkeypatch):
    def broken(*args, **kwargs):
        return 1 / 0

    monkeypatch.setattr(kinematics, "frames", broken)
    r = cli("--debug", *STRAIGHT)
    assert r.exit_code == 3
    assert "Traceback (most recent call last)" in r.stderr
    assert "in broken" in r.stderr  # the frame that raised
    assert (
        r.stderr.strip().splitlines()[-1] == "internal error: ZeroDivisionError: division by zero"
    )


def test_debug_shows_the_traceback_of_an_input_error(cli):
    r = cli("--debug", "fk", "0", "0", "0", "0", "0", "nan")
    assert r.exit_code == 2
    assert "Traceback (most recent call last)" in r.stderr and "NonFiniteError" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: q: must be finite")


def test_usage_errors_stay_typers(cli):
    r = cli("fk", "--no-such-option")
    assert r.exit_code == 2 and "internal error" not in r.stderr


def test_internal_error_through_the_real_entry_point():
    # A fresh interpreter with a broken callee, run the way the console script runs.
    code = (
        "import hrsa_cam.kinematics as k\n"
        "def broken(*a, **kw): raise IndexError('boom')\n"
        "k.frames = broken\n"
        "from hrsa_cam.cli import main\n"
        "main()\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, *STRAIGHT], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 3
    assert one_line(r.stderr).startswith("internal error: IndexError: boom")
