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


def test_file_set_streams_pieces_and_hands_the_digests_on(tmp_path):
    """write_file_set writes bytes and pieces alike, and a callable gets the SHA-256 of the
    files staged before it (the summary's manifest), not of what is on disk."""
    import hashlib

    from hrsa_cam.io import write_file_set

    (tmp_path / "a.txt").write_text("old a\n")
    seen: list[dict[str, str]] = []

    def summary(digests: dict[str, str]) -> bytes:
        seen.append(digests)
        return repr(sorted(digests.items())).encode()

    pieces = (f"line {i}\n".encode() for i in range(1000))
    write_file_set(tmp_path, {"a.txt": b"new a\n", "b.txt": pieces, "s.txt": summary}, tag="t")
    b = "".join(f"line {i}\n" for i in range(1000)).encode()
    assert (tmp_path / "a.txt").read_bytes() == b"new a\n"
    assert (tmp_path / "b.txt").read_bytes() == b
    sha = {n: hashlib.sha256(d).hexdigest() for n, d in (("a.txt", b"new a\n"), ("b.txt", b))}
    assert seen == [sha]
    assert (tmp_path / "s.txt").read_bytes() == repr(sorted(sha.items())).encode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt", "s.txt"]


def test_file_set_failing_piece_keeps_the_old_set_and_no_staging(tmp_path):
    from hrsa_cam.io import write_file_set

    write_file_set(tmp_path, {"a.txt": b"1\n", "b.txt": b"1\n"}, tag="t")

    def broken():
        yield b"half"
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        write_file_set(tmp_path, {"a.txt": b"2\n", "b.txt": broken()}, tag="t")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == {
        "a.txt": b"1\n",
        "b.txt": b"1\n",
    }
