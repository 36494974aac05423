"""`hrsa plan --jobs N`, `hrsa verify --jobs N` and hrsa_cam.parallel: the same bytes for any N,
errors as without a pool.

The outputs of every example job planned in this process (``--jobs 1``, the default piece
sizes) and with two worker processes and pieces made small (so that the pool starts and the
piece boundaries fall inside passes) are compared byte for byte: program, report and summary.
Verify's report is compared the same way on the blade's program, made to violate the gouge and
clearance margins.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from typer.testing import CliRunner

from hrsa_cam import blocks, motion, parallel, planner, timing, verify
from hrsa_cam.cli import EXIT_INPUT, EXIT_INTERNAL, app, guarded, load_commands
from hrsa_cam.confinement import portable
from hrsa_cam.exceptions import InputError, NonFiniteError
from hrsa_cam.job import load_job
from hrsa_cam.kinds import PointKind
from hrsa_cam.toolpath import build

ROOT = Path(__file__).resolve().parents[1]
JOBS = sorted((ROOT / "jobs").glob("*.yaml"))
BLADE = ROOT / "jobs" / "blade_raster.yaml"

load_commands()
runner = CliRunner()

#: Small pieces: many of them on every example, boundaries inside passes.
SMALL_CLEARANCE_PIECE = 12
SMALL_TIMING_PIECE_POINTS = 40
SMALL_VERIFY_CHUNK = 50
SMALL_JUDGE_PIECE_POINTS = 40
SMALL_PLACE_PIECE_POINTS = 40


#: What the workers get of a job (the context of a job's pool).
PORTABLE = portable


class CountingExecutor(parallel.ProcessPoolExecutor):
    """The pool's executor, counting the pieces sent to worker processes."""

    submitted = 0
    started = 0
    functions: ClassVar[set[str]] = set()

    def __init__(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        CountingExecutor.started += 1
        super().__init__(*args, **kwargs)

    def submit(self, *args, **kwargs):  # type: ignore[override]
        CountingExecutor.submitted += 1
        CountingExecutor.functions.add(args[1].__name__)  # submit(_run_piece, fn, piece)
        return super().submit(*args, **kwargs)


def plan_files(job: Path, out: Path, *extra: str) -> dict[str, bytes]:
    result = runner.invoke(app, ["plan", str(job), "-o", str(out), "--quiet", *extra])
    assert result.exit_code == 0, (result.exit_code, result.stderr)
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


@pytest.mark.parametrize("job", JOBS, ids=[p.stem for p in JOBS])
def test_two_processes_write_the_same_bytes(job: Path, tmp_path: Path, monkeypatch):
    one = plan_files(job, tmp_path / "one")
    monkeypatch.setattr(planner, "CLEARANCE_PIECE", SMALL_CLEARANCE_PIECE)
    monkeypatch.setattr(timing, "TIMING_PIECE_POINTS", SMALL_TIMING_PIECE_POINTS)
    monkeypatch.setattr(verify, "CHUNK_INTERVALS", SMALL_VERIFY_CHUNK)
    monkeypatch.setattr(motion, "JUDGE_PIECE_POINTS", SMALL_JUDGE_PIECE_POINTS)
    monkeypatch.setattr(blocks, "PLACE_PIECE_POINTS", SMALL_PLACE_PIECE_POINTS)
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", CountingExecutor)
    CountingExecutor.submitted = CountingExecutor.started = 0
    CountingExecutor.functions = set()
    two = plan_files(job, tmp_path / "two", "--jobs", "2")
    assert CountingExecutor.submitted >= 2  # the pool ran (else the comparison is vacuous)
    assert CountingExecutor.started == 1  # one pool for plan, time law and verify
    # ... and verify's gouge and clearance pieces too, where there is a part (the line in
    # free space has 41 blocks: one piece).
    if job.stem != "fig8_line":
        for fn in ("_gouge_piece", "_block_clearance_piece"):
            assert fn in CountingExecutor.functions, CountingExecutor.functions
    # ... and, where the passes make several time-law pieces (the rasters of many passes; the
    # line and the inspection are one piece each), ran those there too, not only the
    # planner's clearance pieces.
    if job.stem in ("blade_raster", "dome_contour"):
        assert "_pass_shapes_piece" in CountingExecutor.functions, CountingExecutor.functions
        # ... and the motion judge's pieces (the planner's judgement of the pass curves).
        assert "_motion_piece" in CountingExecutor.functions, CountingExecutor.functions
        # ... and the block placement's pieces (runs of passes between link moves).
        assert "_place_run" in CountingExecutor.functions, CountingExecutor.functions
        # ... and verify's chord pieces (cut passes: the inspection has no chords).
        assert "_chord_piece" in CountingExecutor.functions, CountingExecutor.functions
    assert sorted(one) == sorted(two)
    assert {n.rsplit(".", 2)[-2] for n in one} >= {"report", "summary"}
    for name in one:
        assert one[name] == two[name], name


@pytest.fixture(scope="module")
def blade_program(tmp_path_factory):
    """The blade job, its program (planned here) and the program's file."""
    from hrsa_cam.pipeline import run_job

    job = load_job(BLADE)
    result = run_job(job)
    assert result.export is not None and result.accepted
    path = tmp_path_factory.mktemp("blade") / "blade_raster.ngc"
    result.export.write(path)
    return job, result, path


def test_placement_pieces_give_the_whole(blade_program, monkeypatch):
    # The segments placed in runs of a pass or so (each run from the end of the move before
    # it, not from the blocks placed before it) in two processes (the moves pickled and timed
    # again there) against all in one run here: the same blocks, bit for bit.
    _job, result, _path = blade_program
    traj, meta = result.export.trajectory, result.export.meta
    path_mm, axis_rad = float(meta["path_mm"]), float(meta["axis_rad"])
    whole = blocks.place_blocks(traj, path_mm, axis_rad)
    monkeypatch.setattr(blocks, "PLACE_PIECE_POINTS", 1)
    assert len(blocks._segment_runs(traj.segments, 1)) > 5  # many pieces: not a vacuous check
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", CountingExecutor)
    CountingExecutor.functions = set()
    with parallel.Pool(2) as pool:
        cut = blocks.place_blocks(traj, path_mm, axis_rad, pool)
    assert "_place_run" in CountingExecutor.functions
    for name in blocks._ROW_FIELDS:
        a, b = whole.cat(name), cut.cat(name)
        assert a.shape == b.shape, name
        same = np.array_equal(a, b, equal_nan=True) if a.dtype.kind == "f" else (a == b).all()
        assert same, name


def strict(job):
    """The job with a wider clearance margin and no gouge allowance (less than none: the
    tool must stay 0.2 mm off the part), so that the program has clearance and gouge
    violations for verify to find."""
    confinement = dataclasses.replace(
        job.confinement, clearance_mm=job.confinement.clearance_mm + 5.5
    )
    tolerances = dataclasses.replace(job.tolerances, gouge_mm=-0.2)
    return dataclasses.replace(job, confinement=confinement, tolerances=tolerances)


def test_verify_is_the_same_in_two_processes(blade_program, monkeypatch):
    # The same report, violations and summary whether verify's gouge and clearance pieces run
    # here or in two workers, on a multi-block program with a part and violations of both.
    job, result, _path = blade_program
    job = strict(job)
    program = result.export.program
    toolpaths = [op.toolpath for op in result.plan.operations]
    monkeypatch.setattr(verify, "CHUNK_INTERVALS", SMALL_VERIFY_CHUNK)
    here = verify.verify_program(program, job, toolpaths=toolpaths)
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", CountingExecutor)
    CountingExecutor.submitted = CountingExecutor.started = 0
    CountingExecutor.functions = set()
    there = verify.verify_program(program, job, toolpaths=toolpaths, jobs=2)
    pieces = {"_gouge_piece", "_block_clearance_piece", "_interval_clearance_piece", "_chord_piece"}
    assert pieces <= CountingExecutor.functions, CountingExecutor.functions
    assert CountingExecutor.started == 1
    checks = {v.check for v in here.violations}
    assert {"gouge", "clearance"} <= checks, checks  # not a vacuous comparison of clean runs
    assert here.to_dict() == there.to_dict()
    assert here.violations == there.violations and here.checks == there.checks
    for name in ("position_error", "axis_error", "deviation", "velocity_use"):
        assert np.array_equal(getattr(here, name), getattr(there, name)), name


def test_verify_pieces_give_the_whole(blade_program, monkeypatch):
    # Small pieces (many boundaries) against one piece for the whole program: the clearance
    # at the blocks and between them, and the gouge, do not depend on where the cuts fall.
    job, result, _path = blade_program
    job = strict(job)
    program = result.export.program
    toolpaths = [op.toolpath for op in result.plan.operations]
    monkeypatch.setattr(verify, "CHUNK_INTERVALS", 10**9)
    whole = verify.verify_program(program, job, toolpaths=toolpaths)
    monkeypatch.setattr(verify, "CHUNK_INTERVALS", 7)
    cut = verify.verify_program(program, job, toolpaths=toolpaths)
    assert whole.blocks > 7 * 20
    assert whole.to_dict() == cut.to_dict()


@pytest.mark.parametrize("jobs", ["0", "2"])
def test_verify_cli_jobs_report_the_same(blade_program, jobs: str, monkeypatch):
    _job, _result, path = blade_program
    monkeypatch.setattr(verify, "CHUNK_INTERVALS", SMALL_VERIFY_CHUNK)
    args = ["verify", str(path), "--job", str(BLADE), "--json"]
    one = runner.invoke(app, args)
    many = runner.invoke(app, [*args, "--jobs", jobs])
    assert one.exit_code == many.exit_code == 0, (one.stderr, many.stderr)
    assert one.stdout == many.stdout
    assert '"ok": true' in one.stdout


@pytest.mark.parametrize("value", ["-1", "257", "two"])
def test_verify_bad_jobs_value_exits_2(blade_program, value: str):
    _job, _result, path = blade_program
    result = runner.invoke(app, ["verify", str(path), "--job", str(BLADE), "--jobs", value])
    assert result.exit_code == 2, (result.exit_code, result.stderr)
    assert "jobs" in result.stderr


def test_plan_jobs_0_writes_the_same_bytes(tmp_path: Path):
    job = ROOT / "jobs" / "fig8_line.yaml"
    one = plan_files(job, tmp_path / "one")
    every = plan_files(job, tmp_path / "every", "--jobs", "0")
    assert one == every


def crash(context: object, piece: int) -> int:
    """A piece whose worker dies (a segfault in a native library, the OOM killer)."""
    if piece == 3:
        os._exit(70)
    return piece


def test_a_worker_crash_is_an_internal_error(capsys):
    # A dead worker is no fault of the input: one "internal error" line, exit 3, as for any
    # bug, and the pool is not left hanging.
    def work() -> None:
        parallel.map_pieces(crash, list(range(6)), 2)

    with pytest.raises(Exception) as exc:
        guarded(work)()
    assert getattr(exc.value, "exit_code", None) == EXIT_INTERNAL
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("internal error: BrokenProcessPool: "), lines


def test_portable_job_rebuilds_the_meshes_and_keeps_them_shared():
    job = load_job(BLADE)
    assert job.part.face_normals.shape[1] == 3  # a cache filled, as planning fills it
    moved = portable(job)
    assert moved is not job and moved.robot is job.robot and moved.spec is job.spec
    meshes = [k for k in moved.confinement.keep_outs if hasattr(k, "mesh")]
    assert len(meshes) == 1 and meshes[0].mesh is moved.part  # the part keep-out is the part
    assert moved.part is not job.part  # a fresh mesh, built from the arrays alone
    assert np.array_equal(moved.part.vertices, job.part.vertices)
    assert np.array_equal(moved.part.faces, job.part.faces)
    q = np.random.default_rng(1).uniform(-1.0, 1.0, (40, 6))
    here = job.confinement.body_clearance(job.robot, q).clearance
    there = moved.confinement.body_clearance(moved.robot, q).clearance
    assert np.array_equal(here, there)
    free = load_job(ROOT / "jobs" / "fig8_line.yaml")
    assert portable(free) is free  # nothing to rebuild: the same object


def test_blade_pieces_cross_pass_boundaries():
    # What the comparison above exercises on the multi-pass blade raster: clearance pieces and
    # time-law pieces whose boundaries fall inside passes and between them.
    job = load_job(BLADE)
    tp = build(job.operations[0], job)
    cut = tp.kinds == PointKind.CUT
    same = np.r_[False, cut[1:] & cut[:-1] & (tp.passes[1:] == tp.passes[:-1])]
    starts = np.flatnonzero(cut & ~same)
    stops = np.flatnonzero(cut & ~np.r_[same[1:], False]) + 1
    assert len(starts) >= 5
    cuts = parallel.slices(len(tp), SMALL_CLEARANCE_PIECE)
    bounds = np.array([c.start for c in cuts[1:]])
    assert len(cuts) >= 4 and np.any(same[bounds])  # a piece boundary inside a pass
    runs = stops - starts
    assert 2 * runs.max() <= SMALL_TIMING_PIECE_POINTS < runs.sum()  # passes grouped in pieces


def test_pieces_come_back_in_order_and_the_pool_stops():
    job = load_job(BLADE)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.0, 1.0, (90, 6))
    touching = rng.random(90) < 0.5
    pieces = [(q[c], touching[c]) for c in parallel.slices(90, 7)]
    here = parallel.map_pieces(planner._clearance_piece, pieces, 1, job)
    with parallel.Pool(2, job, portable=PORTABLE) as pool:
        there = pool.map(planner._clearance_piece, pieces)
        assert pool.started
    assert not pool.started
    whole = job.confinement.body_clearance(job.robot, q, touching).clearance
    assert np.array_equal(np.concatenate(here), whole)
    assert np.array_equal(np.concatenate(there), whole)


def test_passes_served_whole_are_the_same_in_the_pool(monkeypatch):
    # The repair's whole-pass serving (redundancy.serve_path per pass, in the pool, then taken
    # in order): two passes of the blade marked colliding, served here and in two workers
    # (the carried stretches one piece each: together they would be one piece, served here).
    monkeypatch.setattr(planner, "SERVE_PIECE_POINTS", 1)
    job = load_job(BLADE)
    op = job.operations[0]
    tp = build(op, job)
    tol = job.tolerances_for(op)
    att = planner._attempt(tp, op, job, tol, 6)
    reason = att.reason.copy()
    reason[[25, 80]] = planner.REASONS.index("collision")
    assert len(np.unique(tp.passes[[25, 80]])) == 2
    att = dataclasses.replace(att, reason=reason)
    how = planner._repair_how(tp, op, job, tol)
    args = (tp, job.robot.to_stage_frame(tp.poses()), planner._within_pass(tp), job, tol, how)
    here = planner._serve_passes(att, *args)
    with parallel.Pool(2, job, portable=PORTABLE, owner=job) as pool:
        there = planner._serve_passes(att, *args)
        assert pool.started
    assert np.any(here.q != att.q)  # something was served (else the comparison is vacuous)
    for name in ("q", "reason", "clearance", "position_error", "axis_error", "move_clearance"):
        assert np.array_equal(getattr(here, name), getattr(there, name)), name


def bad_piece_context():
    job = load_job(BLADE)
    q = np.zeros((12, 6))
    q[5, 1] = np.nan
    q[9, 3] = np.inf
    pieces = [(q[c], np.zeros(4, bool)) for c in parallel.slices(12, 4)]
    return job, pieces


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_worker_input_error_is_the_same_error(jobs: int):
    context, pieces = bad_piece_context()
    with pytest.raises(NonFiniteError) as here:
        planner._clearance_piece(context, pieces[1])
    with pytest.raises(NonFiniteError) as got:  # the first failing piece in order
        parallel.map_pieces(planner._clearance_piece, pieces, jobs, context, portable=PORTABLE)
    assert str(got.value) == str(here.value) and got.value.where == here.value.where


def test_a_worker_input_error_reaches_the_cli_as_one_line_and_exit_2(capsys):
    context, pieces = bad_piece_context()
    messages = []
    for jobs in (1, 2):

        def work(jobs: int = jobs) -> None:
            parallel.map_pieces(planner._clearance_piece, pieces, jobs, context, portable=PORTABLE)

        with pytest.raises(Exception) as exc:
            guarded(work)()
        assert getattr(exc.value, "exit_code", None) == EXIT_INPUT
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), lines
        messages.append(lines[0])
    assert messages[0] == messages[1]


@pytest.mark.parametrize("value", ["-1", "257", "100000", "two"])
def test_bad_jobs_value_exits_2(value: str, tmp_path: Path):
    result = runner.invoke(app, ["plan", str(JOBS[0]), "-o", str(tmp_path), "--jobs", value])
    assert result.exit_code == 2, (result.exit_code, result.stderr)
    assert len(result.stderr.strip().splitlines()) <= 8  # typer's usage box for "two"
    assert "jobs" in result.stderr
    assert not any(tmp_path.iterdir())  # refused before any work


def test_resolve_jobs():
    assert parallel.resolve_jobs(1) == 1
    assert parallel.resolve_jobs(0) == len(os.sched_getaffinity(0))
    for bad in (-1, parallel.JOBS_MAX + 1, True, 1.5):
        with pytest.raises(InputError, match="--jobs"):
            parallel.resolve_jobs(bad)  # type: ignore[arg-type]


def sleepy(context: object, piece: tuple[str, float]) -> int:
    """A piece that records its process and sleeps (for the interrupt test)."""
    folder, seconds = piece
    Path(folder, str(os.getpid())).touch()
    time.sleep(seconds)
    return os.getpid()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _interrupt_when_started(folder: Path, stop: threading.Event) -> None:
    """Ctrl-C (SIGINT to this process) once a piece has started in a worker."""
    while not stop.is_set():
        if any(folder.iterdir()):
            os.kill(os.getpid(), signal.SIGINT)
            return
        time.sleep(0.05)


@pytest.fixture
def ctrl_c_raises() -> Iterator[None]:
    """Python's own Ctrl-C handler, as in a terminal: a shell starts a background job
    (``cmd &``, nohup) with SIGINT ignored, and Python then leaves it ignored, so the test's
    SIGINT would do nothing and the pieces would sleep their 120 s."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_keyboard_interrupt_stops_the_workers(tmp_path: Path, ctrl_c_raises: None):
    pool = parallel.Pool(2)
    stop = threading.Event()
    watcher = threading.Thread(target=_interrupt_when_started, args=(tmp_path, stop))
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt), pool:
        watcher.start()
        pool.map(sleepy, [(str(tmp_path), 60.0)] * 4)
    stop.set()
    watcher.join()
    assert time.monotonic() - t0 < 50.0  # not the 120 s the pieces would take
    pids = [int(p.name) for p in tmp_path.iterdir()]
    assert pids  # the pieces had started
    deadline = time.monotonic() + 10.0
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids)
    assert not pool.started


_WARN_SCRIPT = """
import sys, warnings
import numpy as np
from hrsa_cam import parallel
if __name__ == "__main__":
    if sys.argv[1] == "quiet":
        warnings.simplefilter("ignore", RuntimeWarning)
    with parallel.Pool(2, np.float64(0.0)) as pool:
        print(len(pool.map(np.divide, [np.float64(0.0)] * 4)))
"""


@pytest.mark.parametrize("mode", ["quiet", "loud"])
def test_workers_take_the_callers_warning_filters(tmp_path, mode):
    """The CLI silences numpy's RuntimeWarnings unless --debug; a worker (0 / 0 in numpy) must
    print no more than the calling process would, and does print where the caller would."""
    script = tmp_path / "warn.py"
    script.write_text(_WARN_SCRIPT)
    res = subprocess.run(
        [sys.executable, str(script), mode], capture_output=True, text=True, check=False
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "4"
    assert ("RuntimeWarning" in res.stderr) == (mode == "loud"), res.stderr
