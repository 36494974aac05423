"""Atomic output: whole or not at all."""

from __future__ import annotations

import os
import stat

import pytest

from hrsa_cam.io import atomic_open, atomic_write_text


def test_atomic_write_replaces_whole_and_uses_umask(tmp_path):
    p = tmp_path / "out" / "a.txt"
    atomic_write_text(p, "one\n")
    atomic_write_text(p, "two\n")
    assert p.read_bytes() == b"two\n"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
    assert [x.name for x in p.parent.iterdir()] == ["a.txt"]


def test_failure_inside_block_leaves_old_file_and_no_temp(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(p) as fh:
        fh.write("partial")
        raise RuntimeError("boom")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["a.txt"]
