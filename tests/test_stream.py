"""Streamed outputs (issue 11 item 4): the program, the report and the tendon file written in
pieces are the in-memory texts byte for byte; a write interrupted in the middle of a piece
leaves no partial file; a program parsed, and a program verified, in pieces is the one parsed
or verified whole; the body clearance of many configurations, searched in pieces, is the one
searched at once. Each piece size is made tiny here so that the real programs cross many
piece boundaries."""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import signal
from pathlib import Path

import numpy as np
import pytest

from hrsa_cam import confinement, program, report, verify
from hrsa_cam.exceptions import InputError
from hrsa_cam.io import manifest_problems, recover_file_set
from hrsa_cam.job import load_job
from hrsa_cam.pipeline import JobResult, run_job, write_outputs
from hrsa_cam.program import (
    parse_chunks,
    parse_program,
    read_program,
    tendon_chunks,
    write_tendons,
)
from hrsa_cam.verify import verify_program

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def blade() -> JobResult:
    """The blade example planned, timed, exported and verified (every point served)."""
    result = run_job(load_job(ROOT / "jobs" / "blade_raster.yaml"))
    assert result.accepted
    return result


def _blocks_equal(a: program.Blocks, b: program.Blocks) -> None:
    for name in program.Blocks.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name


def _programs_equal(a: program.Program, b: program.Program) -> None:
    _blocks_equal(a.blocks, b.blocks)
    for name in ("n_lines", "header", "header_lines", "issues", "blend_tolerance"):
        assert getattr(a, name) == getattr(b, name), name
    assert (a.checksum_recorded, a.checksum_computed) == (b.checksum_recorded, b.checksum_computed)


# --------------------------------------------------------------------------- the same bytes


def test_streamed_program_is_the_whole_text(blade, tmp_path, monkeypatch):
    """Pieces of 7 blocks joined, and the file written from them, are the text formatted in
    one piece; the SHA-256 the writer returns is the file's, and the footer's checksum is that
    of the body as written."""
    export = blade.export
    assert export is not None
    whole = export.text
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 7)
    pieces = list(export.chunks())
    assert len(pieces) > len(export.blocks) // 7
    assert "".join(pieces) == whole
    sha = export.write(tmp_path / "p.ngc")
    data = (tmp_path / "p.ngc").read_bytes()
    assert data == whole.encode() and sha == hashlib.sha256(data).hexdigest()
    body, footer = whole.rsplit("(hrsa body.sha256 = ", 1)
    assert footer.split(")")[0] == hashlib.sha256(body.encode()).hexdigest()
    assert list(tmp_path.iterdir()) == [tmp_path / "p.ngc"]  # no temporary left


def test_streamed_report_and_tendons_are_the_whole_texts(blade, tmp_path, monkeypatch):
    whole_csv = report.csv_text(blade.plan, blade.export)
    assert blade.export is not None
    write_tendons(tmp_path / "whole.csv", blade.export.program)
    monkeypatch.setattr(report, "CHUNK_ROWS", 5)
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 3)
    pieces = list(report.csv_chunks(blade.plan, blade.export))
    assert len(pieces) > len(blade.plan.operations[0].toolpath) // 5
    assert "".join(pieces) == whole_csv
    write_tendons(tmp_path / "pieces.csv", blade.export.program)
    whole = (tmp_path / "whole.csv").read_bytes()
    assert (tmp_path / "pieces.csv").read_bytes() == whole
    assert "".join(tendon_chunks(blade.export.program)).encode() == whole
    rows = whole.decode().splitlines()
    assert len(rows) == len(blade.export.program.blocks) + 1 and rows[0].startswith("t_s,")


def test_written_set_is_the_in_memory_texts_and_its_manifest(blade, tmp_path, monkeypatch):
    """write_outputs streams the program and the report: the files are the texts, and the
    summary's manifest (SHA-256 taken while streaming) matches them."""
    assert blade.export is not None
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 11)
    monkeypatch.setattr(report, "CHUNK_ROWS", 13)
    write_outputs(blade, tmp_path, tendons=True)
    name = blade.plan.job.name
    assert (tmp_path / f"{name}.ngc").read_text() == blade.export.text
    assert (tmp_path / f"{name}.report.csv").read_text() == blade.report_csv()
    summary = json.loads((tmp_path / f"{name}.summary.json").read_text())
    manifest = summary.pop("outputs")
    assert set(manifest) == {f"{name}.ngc", f"{name}.tendons.csv", f"{name}.report.csv"}
    assert all(manifest.values()) and manifest_problems(tmp_path, manifest) == []
    assert summary == json.loads(blade.summary_json())


# --------------------------------------------------------------------------- interrupted


class _Boom(Exception):
    pass


def _failing(pieces, after: int):
    """The pieces, raising after the first ``after`` of them."""
    for k, piece in enumerate(pieces):
        if k == after:
            raise _Boom
        yield piece


def test_an_interrupted_program_write_leaves_no_file(blade, tmp_path, monkeypatch):
    export = blade.export
    assert export is not None
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 5)
    real = program.program_chunks
    monkeypatch.setattr(program, "program_chunks", lambda *a: _failing(real(*a), 3))
    with pytest.raises(_Boom):
        export.write(tmp_path / "p.ngc")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "p.ngc").write_text("old\n")
    with pytest.raises(_Boom):
        export.write(tmp_path / "p.ngc")
    assert list(tmp_path.iterdir()) == [tmp_path / "p.ngc"]
    assert (tmp_path / "p.ngc").read_text() == "old\n"


def test_a_line_too_long_in_a_late_piece_leaves_no_file(blade, tmp_path, monkeypatch):
    """The check of every line is made piece by piece, before the piece is written."""
    export = blade.export
    assert export is not None
    lines = export.text.splitlines()
    limit = max(len(x) for x in lines if x.startswith("N")) - 1
    assert limit >= max(len(x) for x in lines[:50] if not x.startswith("N"))  # not the header
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 5)
    monkeypatch.setattr(program, "MAX_LINE", limit)
    with pytest.raises(InputError, match="would be longer than"):
        export.write(tmp_path / "p.ngc")
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_set_write_keeps_the_old_set(blade, tmp_path, monkeypatch):
    """The report's pieces fail half way: the folder keeps the earlier set, whole, with no
    staging folder or temporary left (the next run would find nothing to recover)."""
    write_outputs(blade, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    monkeypatch.setattr(report, "CHUNK_ROWS", 4)
    real = report.csv_chunks
    monkeypatch.setattr(
        "hrsa_cam.pipeline.csv_chunks", lambda *a: _failing(real(*a), 5), raising=True
    )
    with pytest.raises(_Boom):
        write_outputs(blade, tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert recover_file_set(tmp_path, blade.plan.job.name) is None


def test_a_kill_in_the_middle_of_a_streamed_file_keeps_the_old_set(blade, tmp_path, monkeypatch):
    """SIGKILL while the program's pieces are being written into the staging folder: the old
    set stays as it was, and the next run removes the half-written staging folder."""
    write_outputs(blade, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 5)
    pid = os.fork()
    if pid == 0:  # the child dies after writing a few pieces of the program
        try:
            real = program.program_chunks

            def dying(*a):
                for k, piece in enumerate(real(*a)):
                    if k == 4:
                        os.kill(os.getpid(), signal.SIGKILL)
                    yield piece

            program.program_chunks = dying  # type: ignore[assignment]
            write_outputs(blade, tmp_path)
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status)
    stage = tmp_path / f".{blade.plan.job.name}.staging"
    assert stage.is_dir() and any(stage.iterdir())  # killed half way through a file
    visible = {p.name: p.read_bytes() for p in tmp_path.iterdir() if not p.name.startswith(".")}
    assert visible == before
    assert recover_file_set(tmp_path, blade.plan.job.name) == "undone"
    assert not stage.exists()


# --------------------------------------------------------------------------- parse, verify


def _variants(text: str) -> dict[str, str]:
    """The program, and programs a parser must treat alike however they are cut: CR LF
    line ends, a tampered block, a file cut short, text after the end, no final LF."""
    lines = text.split("\n")
    k = len(lines) // 2
    tampered = lines.copy()
    tampered[k] = tampered[k].replace(" X", " X1", 1)
    return {
        "program": text,
        "crlf": "\r\n".join(lines[:40]) + "\n" + "\n".join(lines[40:]),
        "tampered": "\n".join(tampered),
        "cut": "\n".join(lines[:k]) + "\nN9 G1 X",
        "after the end": text + "more\n\nand more",
        "no final LF": text.rstrip("\n"),
    }


def test_parsing_in_pieces_is_parsing_whole(blade, tmp_path, monkeypatch):
    """Cut at random places (down to single characters), and read back from a file, every
    variant parses as the whole text does."""
    assert blade.export is not None
    rng = random.Random(0)
    for label, text in _variants(blade.export.text).items():
        whole = parse_program(text)
        cuts = [*sorted(rng.sample(range(1, len(text)), 300)), len(text)]
        pieces = [text[a:b] for a, b in zip([0, *cuts[:-1]], cuts, strict=True)]
        _programs_equal(parse_chunks(pieces), whole)
        _programs_equal(parse_chunks(iter(text)), whole)  # one character at a time
        path = tmp_path / f"{label}.ngc"
        path.write_bytes(text.encode())
        read = read_program(path)
        assert read.file == str(path)
        _programs_equal(read, whole)
    whole = parse_program(blade.export.text)
    monkeypatch.setattr(program, "CHUNK_BLOCKS", 3)  # the arrays gathered every 3 blocks
    _programs_equal(parse_program(blade.export.text), whole)
    assert len(whole.blocks) == len(blade.export.blocks)


def test_reading_refuses_bytes_that_are_no_utf8_wherever_they_are(blade, tmp_path):
    assert blade.export is not None
    data = blade.export.text.encode()
    for at in (5, len(data) // 2, len(data) - 3):
        path = tmp_path / "bad.ngc"
        path.write_bytes(data[:at] + b"\xff\xfe" + data[at:])
        with pytest.raises(program.ProgramError, match="not UTF-8"):
            read_program(path)


def _report_equal(a: verify.VerifyReport, b: verify.VerifyReport) -> None:
    assert a.to_dict() == b.to_dict()
    for name in ("position_error", "axis_error", "deviation", "velocity_use"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def test_verify_in_pieces_is_verify_whole(blade, monkeypatch):
    """Intervals judged 3 at a time (limits, chords, gouge, clearance) give the report of all
    at once, for the clean program and for tampered ones (their violations included)."""
    assert blade.export is not None
    job = blade.plan.job
    text = blade.export.text
    lines = text.split("\n")
    tampered = {}
    for k in (len(lines) // 3, len(lines) // 2):  # a block moved: chord, rates, clearance
        bad = lines.copy()
        bad[k] = re.sub(r" X(-?\d+\.\d+)", lambda m: f" X{float(m[1]) + 4.0:.6f}", bad[k])
        assert bad[k] != lines[k]
        tampered[k] = "\n".join(bad)
    programs = [blade.export.program, *(parse_program(t) for t in tampered.values())]
    whole = [verify_program(p, job) for p in programs]
    assert whole[0].ok and not any(r.ok for r in whole[1:])
    monkeypatch.setattr(verify, "CHUNK_INTERVALS", 3)
    monkeypatch.setattr(confinement, "CLEARANCE_CHUNK", 50)
    for p, w in zip(programs, whole, strict=True):
        _report_equal(verify_program(p, job), w)


def test_body_clearance_in_pieces_is_the_clearance_at_once(blade, monkeypatch):
    """The clearance search of many configurations, run on pieces of 37, gives the same
    numbers (each configuration's search is its own)."""
    job = blade.plan.job
    assert blade.export is not None
    q = job.robot.actual_joints(blade.export.program.blocks.q)
    touch = np.arange(len(q)) % 3 == 0
    once = job.confinement.body_clearance(job.robot, q, touching=touch)
    monkeypatch.setattr(confinement, "CLEARANCE_CHUNK", 37)
    pieces = job.confinement.body_clearance(job.robot, q, touching=touch)
    assert len(q) > 3 * 37
    for name in ("clearance", "section", "point"):
        assert getattr(once, name).tobytes() == getattr(pieces, name).tobytes(), name
    assert once.tolerance_mm == pieces.tolerance_mm


# --------------------------------------------------------------------------- the bound


def _peak(fn) -> int:
    """Bytes of Python heap (numpy included) ``fn()`` allocates at its peak (tracemalloc
    counts allocations, so this is deterministic, not a timing)."""
    import tracemalloc

    tracemalloc.start()
    try:
        fn()  # once untraced-cold: caches (compiled regexes) are not the figure
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        fn()
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


def test_streaming_holds_a_piece_not_the_file(blade, tmp_path, monkeypatch):
    """With pieces of 20 blocks (rows), writing the program holds well under its text, and
    writing it, the report, or parsing it takes a fraction of what one piece for all does:
    the memory follows the piece, not the length (the 1e6-point bound of issue 11)."""
    export = blade.export
    assert export is not None
    text_len = len(export.text)

    def figures(piece: int) -> tuple[int, int, int]:
        monkeypatch.setattr(program, "CHUNK_BLOCKS", piece)
        monkeypatch.setattr(report, "CHUNK_ROWS", piece)
        write = _peak(lambda: export.write(tmp_path / "p.ngc"))
        rows = _peak(lambda: list(map(len, report.csv_chunks(blade.plan, export))))
        parse = _peak(lambda: parse_chunks(export.chunks()))
        return write, rows, parse

    whole, small = figures(10**9), figures(20)
    assert len(export.blocks) > 20 * 20
    assert small[0] < 0.75 * text_len and small[0] < 0.3 * whole[0], (small, whole, text_len)
    assert small[1] < 0.5 * whole[1], (small, whole)
    assert small[2] < 0.75 * whole[2], (small, whole)
