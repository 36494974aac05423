"""Benchmark: plan a raster of about 10,000 (up to 1,000,000) points on the blade, end to end.

Stage by stage, the time and the memory: job load, tool path, the plan (split into IK + FK
judging and body clearance), then the time law, the export (block placement, formatting and
the strict parse, streamed into each other), ``verify`` with the job (in memory, as ``hrsa
plan`` does), and the write of the output set (program, report CSV, summary JSON: streamed,
staged, renamed as one), and with ``--verify-file`` ``hrsa verify --job`` of the written
program (read back streamed). The job is jobs/blade_raster.yaml with the raster made finer to
reach ``--points`` (bench/scale.py uses the same job).

``--jobs N`` runs the plan's body clearance and motion judgement, the time law's passes, the
block placement and verify's chord, gouge and clearance checks in one pool of ``N`` processes
(``0``: every core; default 1, in this process), as ``hrsa plan --jobs N`` does; the workers
start in the plan stage. The plan's ``clearance`` figure is then the time spent in this
process only (the pieces in the workers are not in it).

Memory per stage: ``peak RSS`` is the process's resident-set high-water mark so far
(``getrusage(RUSAGE_SELF).ru_maxrss``, what the 4 GB bound is on), ``RSS`` the resident set at
the stage's end (``/proc/self/statm``); with ``--tracemalloc`` also the Python heap's peak within
the stage (numpy arrays included; it slows the run about 2x, so times are then not figures).

    python bench/plan.py                              # ~10,000 points, 6 DoF forced
    python bench/plan.py --points 100000 --verify-file
    python bench/plan.py --points 1000000 --anyway    # even if some points stay unserved
    python bench/plan.py --points 2000 --strategy auto --out /tmp/blade --tracemalloc
    python bench/plan.py --points 100000 --jobs 2
"""

from __future__ import annotations

import argparse
import math
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
JOB = ROOT / "jobs" / "blade_raster.yaml"


def job_text(points: int, strategy: str) -> str:
    """The blade raster job with a grid of about ``points`` points (the example's aspect)."""
    spec = yaml.safe_load(JOB.read_text())
    op = spec["operations"][0]
    length, width = op["region"]["size_mm"]
    # Grid of n_along x n_lines ~ points, with the same spacing ratio as the example.
    ratio = op["stepover_mm"] / op["sample_interval_mm"]
    n_lines = max(2, round(math.sqrt(points * width / (length * ratio))))
    n_along = max(2, round(points / n_lines))
    if n_lines * n_along > 1_000_000:  # the tool path's cap (toolpath.MAX_POINTS)
        n_along = 1_000_000 // n_lines
    op["stepover_mm"] = width / (n_lines - 1)
    op["sample_interval_mm"] = length / (n_along - 1)
    op["strategy"] = strategy if strategy == "auto" else int(strategy)
    spec["part"]["mesh"] = str(ROOT / "jobs" / spec["part"]["mesh"])
    return yaml.safe_dump(spec, sort_keys=False)


class Stages:
    """Prints one line per stage: its time, the peak and current resident set, and (traced)
    the Python heap's peak within it."""

    def __init__(self, traced: bool) -> None:
        self.traced = traced
        self.times: dict[str, float] = {}
        self.last = time.perf_counter()
        if traced:
            tracemalloc.start()

    @staticmethod
    def peak_rss_mb() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB

    @staticmethod
    def rss_mb() -> float:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * resource.getpagesize() / 2**20

    def done(self, name: str, note: str = "") -> None:
        now = time.perf_counter()
        self.times[name] = now - self.last
        line = (
            f"{name:18s} {now - self.last:9.2f} s   peak RSS {self.peak_rss_mb():7.0f} MB"
            f"   RSS {self.rss_mb():7.0f} MB"
        )
        if self.traced:
            _, peak = tracemalloc.get_traced_memory()
            line += f"   heap peak {peak / 2**20:7.0f} MB"
            tracemalloc.reset_peak()
        print(line + (f"   {note}" if note else ""), flush=True)
        self.last = time.perf_counter()


def _plan(job: Any, op: Any, tp: Any) -> tuple[Any, dict[str, float]]:
    """Plan ``op`` with the body-clearance calls timed."""
    from hrsa_cam import planner

    stages: dict[str, float] = {}
    conf_cls = type(job.confinement)
    real_clearance = conf_cls.body_clearance

    def timed_clearance(self: Any, *a: Any, **k: Any) -> Any:
        s = time.perf_counter()
        try:
            return real_clearance(self, *a, **k)
        finally:
            stages["clearance"] = stages.get("clearance", 0.0) + time.perf_counter() - s

    conf_cls.body_clearance = timed_clearance  # type: ignore[method-assign]
    try:
        plan = planner.plan_operation(job, op, toolpath=tp)
    finally:
        conf_cls.body_clearance = real_clearance  # type: ignore[method-assign]
    return plan, stages


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000, help="about this many (<= 1e6)")
    ap.add_argument("--strategy", default="6", choices=["auto", "2", "4", "6"])
    ap.add_argument("--tracemalloc", action="store_true", help="Python heap peak per stage")
    ap.add_argument("--verify-file", action="store_true", help="also verify the written file")
    ap.add_argument(
        "--anyway",
        action="store_true",
        help="go on end to end even if points stay unserved (figures only: hrsa plan would "
        "write no program)",
    )
    ap.add_argument("--out", type=Path, default=None, help="keep the output set here")
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="processes for the plan, the time law, the placement and verify (0: every core)",
    )
    args = ap.parse_args()
    if not 1 <= args.points <= 1_000_000:
        ap.error("--points: 1 .. 1,000,000")

    from hrsa_cam import parallel
    from hrsa_cam.confinement import portable
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import PIECE_MODULES

    jobs = args.jobs = parallel.resolve_jobs(args.jobs)
    print(f"jobs               {jobs} process{'es' if jobs > 1 else ''}", flush=True)

    st = Stages(args.tracemalloc)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "blade_raster.yaml"
        path.write_text(job_text(args.points, args.strategy))
        job = load_job(path)
        st.done("load job + mesh")
        # One pool for the plan, the time law and verify, as run_job opens (hrsa plan --jobs).
        with parallel.Pool(jobs, job, portable=portable, owner=job, preload=PIECE_MODULES):
            _stages(job, st, args, Path(tmp))
    total = sum(st.times.values())
    print(f"{'total':18s} {total:9.2f} s   peak RSS {st.peak_rss_mb():7.0f} MB (ru_maxrss)")


def _stages(job: Any, st: Stages, args: Any, tmp: Path) -> None:
    """Tool path, plan, and (if every point is served, or ``--anyway``) the rest."""
    from hrsa_cam import toolpath

    op = job.operations[0]
    tp = toolpath.build(op, job)
    st.done("tool path", f"{len(tp)} points ({int((tp.kinds == 0).sum())} cut)")
    t0 = time.perf_counter()
    plan, parts = _plan(job, op, tp)
    clearance = parts.get("clearance", 0.0)
    ik = time.perf_counter() - t0 - clearance
    where = " in this process" if args.jobs > 1 else ""  # the workers' pieces are not timed
    # The plan's tool path has the planner's inserted points too.
    served, n_plan = int(plan.ok.sum()), len(plan.toolpath)
    st.done(
        "plan",
        f"IK + FK judging {ik:.2f} s, clearance{where} {clearance:.2f} s; "
        f"{args.strategy} -> {plan.strategy_dof}, served {served} / {n_plan}",
    )
    from hrsa_cam.report import clearance_gain, min_clearance

    gain = clearance_gain(plan)
    if gain is not None:
        before, after = (
            gain["min_pose_clearance_before_mm"],
            gain["min_pose_clearance_after_mm"],
        )
        print(
            f"clearance gained   least at the points {before:.3f} -> {after:.3f} mm"
            f" ({gain['points']} points moved, most {gain['max_gained_mm']:+.3f});"
            f" least with the moves {min_clearance(plan)} mm"
        )
    if served < n_plan and not args.anyway:
        print("not every point served: no program, no end-to-end figures (see --anyway)")
        return
    _end_to_end(job, plan, st, args, tmp)


def _end_to_end(job: Any, plan: Any, st: Stages, args: Any, tmp: Path) -> None:
    """Time law, export, verify, write (and verify of the file) of an operation's plan."""
    from hrsa_cam import parallel
    from hrsa_cam.pipeline import JobResult, trajectory_from_plan, write_outputs
    from hrsa_cam.planner import Plan
    from hrsa_cam.program import export_trajectory, read_program
    from hrsa_cam.verify import verify_program

    whole = Plan(job, [plan], bool(plan.ok.all()))
    traj = trajectory_from_plan(whole, jobs=args.jobs)
    st.done("time law")
    export = export_trajectory(traj, pool=parallel.active(job))
    summ = export.summary
    st.done("export", f"{summ['blocks']} blocks, placed, formatted and parsed")
    report = verify_program(export.program, job, toolpaths=[plan.toolpath], jobs=args.jobs)
    st.done("verify --job", "clean" if report.ok else f"{len(report.violations)} VIOLATIONS")
    result = JobResult(whole, export, report)
    out = args.out or tmp / "out"
    written = write_outputs(result, out)
    ngc = out / f"{job.name}.ngc"
    if not result.accepted:  # figures only: hrsa plan would write no program
        export.write(ngc)
        written.append(ngc)
    sizes = ", ".join(f"{p.name} {p.stat().st_size / 2**20:.1f} MB" for p in written)
    st.done("write (streamed)", sizes)
    if args.verify_file:
        again = verify_program(read_program(ngc), job, toolpaths=[plan.toolpath], jobs=args.jobs)
        st.done("read + verify file", "clean" if again.ok else "VIOLATIONS")
    print(
        f"cycle {summ['cycle_time_s']:.3f} s, feed-limited {summ['feed_limited_time_s']:.3f} s,"
        f" ratio {summ['feed_ratio']:.4f}"
    )


if __name__ == "__main__":
    main()
