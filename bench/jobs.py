"""Benchmark: `--jobs N` on the blade raster made finer (bench/plan.py's job), N alternated.

For each N in ``--jobs`` (in turn, ``--repeat`` rounds, so that a change of the machine's load
hits every N alike) it plans the job (``plan_job(job, jobs=N)``), times it
(``trajectory_from_plan(plan, jobs=N)``) and exports the program, in one pool of N processes
as ``run_job`` opens, and prints the seconds of each stage with the load average before the
run. At the end: the median per N and whether the program, report and summary are
byte-identical across every run (they must be).

    python bench/jobs.py --points 100000 --jobs 1 2 --repeat 2
    python bench/jobs.py --points 30000 --time-law-only --repeat 3   # plan once, time N ways
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from plan import job_text


def one_run(path: Path, jobs: int) -> tuple[dict[str, float], str]:
    """Seconds per stage and a digest of the program, report and summary."""
    from hrsa_cam import parallel
    from hrsa_cam.confinement import portable
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import PIECE_MODULES, JobResult, trajectory_from_plan
    from hrsa_cam.planner import plan_job
    from hrsa_cam.program import export_trajectory

    t0 = time.perf_counter()
    job = load_job(path)
    out: dict[str, float] = {}
    export = None
    # One pool for the plan, the time law and the export, as run_job (hrsa plan --jobs) opens.
    with parallel.pool_for(job, jobs, job, portable=portable, preload=PIECE_MODULES) as pool:
        plan = plan_job(job, jobs=jobs)
        t1 = time.perf_counter()
        out["plan"] = t1 - t0
        if plan.within_tolerance:
            traj = trajectory_from_plan(plan, jobs=jobs)
            t2 = time.perf_counter()
            export = export_trajectory(traj, pool=pool)
            t3 = time.perf_counter()
            out.update({"time law": t2 - t1, "export": t3 - t2})
    result = JobResult(plan, export)
    digest = hashlib.sha256()
    for text in (export.text if export else "", result.report_csv(), result.summary_json()):
        digest.update(hashlib.sha256(text.encode()).digest())
    out["total"] = time.perf_counter() - t0
    served = sum(int(op.ok.sum()) for op in plan.operations)
    points = sum(len(op.ok) for op in plan.operations)
    out["served"], out["points"] = served, points
    return out, digest.hexdigest()


def time_law_only(path: Path, jobs: list[int], repeat: int) -> None:
    """Plan once (here), then the time law alone for each N in turn: the stage whose pieces
    (whole passes) are independent, without the planner's sequential parts around it."""
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import trajectory_from_plan
    from hrsa_cam.planner import plan_job

    plan = plan_job(load_job(path))
    if not plan.within_tolerance:
        print("not every point served: no time law")
        return
    runs: dict[int, list[float]] = {n: [] for n in jobs}
    durations = set()
    for r in range(repeat):
        for n in jobs:
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            traj = trajectory_from_plan(plan, jobs=n)
            runs[n].append(time.perf_counter() - t0)
            durations.add(traj.duration)
            print(
                f"round {r} --jobs {n}: load {load:4.1f}  time law {runs[n][-1]:7.2f} s", flush=True
            )
    for n, ts in runs.items():
        print(f"  --jobs {n}: median {statistics.median(ts):7.2f} s")
    print(f"the same cycle time in every run: {len(durations) == 1}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--strategy", default="6", choices=["auto", "2", "4", "6"])
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--time-law-only", action="store_true")
    args = ap.parse_args()
    if args.time_law_only:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "bench.yaml"
            path.write_text(job_text(args.points, args.strategy))
            time_law_only(path, args.jobs, args.repeat)
        return
    runs: dict[int, list[dict[str, float]]] = {n: [] for n in args.jobs}
    digests = set()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(job_text(args.points, args.strategy))
        for r in range(args.repeat):
            for n in args.jobs:
                load = os.getloadavg()[0]
                times, digest = one_run(path, n)
                digests.add(digest)
                runs[n].append(times)
                stages = "  ".join(
                    f"{k} {v:7.2f} s" for k, v in times.items() if k not in ("served", "points")
                )
                print(
                    f"round {r} --jobs {n}: load {load:4.1f}  {stages}  "
                    f"served {int(times['served'])}/{int(times['points'])}",
                    flush=True,
                )
    print("median per --jobs:")
    for n, rs in runs.items():
        keys = [k for k in rs[0] if k not in ("served", "points")]
        med = "  ".join(f"{k} {statistics.median(x[k] for x in rs):7.2f} s" for k in keys)
        print(f"  --jobs {n}: {med}")
    print(f"program, report and summary identical across every run: {len(digests) == 1}")


if __name__ == "__main__":
    main()
