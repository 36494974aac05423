"""`hrsa plan --jobs N` and hrsa_cam.parallel: the same bytes for any N, errors as without a pool.

The outputs of every example job planned in this process (``--jobs 1``, the default piece
sizes) and with two worker processes and pieces made small (so that the pool starts and the
piece boundaries fall inside passes) are compared byte for byte: program, report and summary.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from typer.testing import CliRunner

from hrsa_cam import parallel, planner, timing
from hrsa_cam.cli import EXIT_INPUT, app, guarded, load_commands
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


#: What the workers get of a clearance context (the planner's own).
PORTABLE = planner._portable


class CountingExecutor(parallel.ProcessPoolExecutor):
    """The pool's executor, counting the pieces sent to worker processes."""

    submitted = 0
    functions: ClassVar[set[str]] = set()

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
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", CountingExecutor)
    CountingExecutor.submitted = 0
    CountingExecutor.functions = set()
    two = plan_files(job, tmp_path / "two", "--jobs", "2")
    assert CountingExecutor.submitted >= 2  # the pool ran (else the comparison is vacuous)
    # ... and, where the passes make several time-law pieces (the rasters of many passes; the
    # line and the inspection are one piece each), ran those there too, not only the
    # planner's clearance pieces.
    if job.stem in ("blade_raster", "dome_contour"):
        assert "_pass_shapes_piece" in CountingExecutor.functions, CountingExecutor.functions
    assert sorted(one) == sorted(two)
    assert {n.rsplit(".", 2)[-2] for n in one} >= {"report", "summary"}
    for name in one:
        assert one[name] == two[name], name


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
    context = (job.robot, job.confinement)
    pieces = [(q[c], touching[c]) for c in parallel.slices(90, 7)]
    here = parallel.map_pieces(planner._clearance_piece, pieces, 1, context)
    with parallel.Pool(2, context, portable=PORTABLE) as pool:
        there = pool.map(planner._clearance_piece, pieces)
        assert pool.started
    assert not pool.started
    whole = job.confinement.body_clearance(job.robot, q, touching).clearance
    assert np.array_equal(np.concatenate(here), whole)
    assert np.array_equal(np.concatenate(there), whole)


def test_passes_served_whole_are_the_same_in_the_pool():
    # The repair's whole-pass serving (redundancy.serve_path per pass, in the pool, then taken
    # in order): two passes of the blade marked colliding, served here and in two workers.
    job = load_job(BLADE)
    op = job.operations[0]
    tp = build(op, job)
    tol = job.tolerances_for(op)
    att = planner._attempt(tp, op, job, tol, 6)
    reason = att.reason.copy()
    reason[[25, 80]] = planner.REASONS.index("collision")
    assert len(np.unique(tp.passes[[25, 80]])) == 2
    att = dataclasses.replace(att, reason=reason)
    how = dict(
        hold=job.hold(op),
        position_tol=tol.position_mm,
        angle_tol=float(tp.axis_tol.min()),
        confinement=job.confinement,
        touching=tp.touching,
    )
    args = (tp, job.robot.to_stage_frame(tp.poses()), planner._within_pass(tp), job, tol, how)
    here = planner._serve_passes(att, *args)
    context = (job.robot, job.confinement)
    with parallel.Pool(2, context, portable=PORTABLE, owner=job) as pool:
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
    return (job.robot, job.confinement), pieces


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


def test_keyboard_interrupt_stops_the_workers(tmp_path: Path):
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
