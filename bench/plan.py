"""Benchmark: plan a raster of about 10,000 points on the blade example, stage by stage.

Prints the time of each stage (job load, tool path, IK, clearance, whole plan) and the point
count, then, end to end, the time law, the program export (block placement, formatting and an
atomic write), and ``hrsa verify`` of the written program (without and with the job's
clearance check), with the feed-limited / cycle time ratio. The job is jobs/blade_raster.yaml
with the raster made finer to reach ``--points``.

    python bench/plan.py                 # ~10,000 points, 6 DoF forced
    python bench/plan.py --points 2000 --strategy auto
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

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
    op["stepover_mm"] = width / (n_lines - 1)
    op["sample_interval_mm"] = length / (n_along - 1)
    op["strategy"] = strategy if strategy == "auto" else int(strategy)
    spec["part"]["mesh"] = str(ROOT / "jobs" / spec["part"]["mesh"])
    return yaml.safe_dump(spec, sort_keys=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--strategy", default="6", choices=["auto", "2", "4", "6"])
    args = ap.parse_args()

    from hrsa_cam import planner, toolpath
    from hrsa_cam.job import load_job

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(job_text(args.points, args.strategy))
        t0 = time.perf_counter()
        job = load_job(path)
        t1 = time.perf_counter()
        op = job.operations[0]
        tp = toolpath.build(op, job)
        t2 = time.perf_counter()
        stages: dict[str, float] = {}
        real_clearance = job.confinement.body_clearance.__func__
        conf_cls = type(job.confinement)

        def timed_clearance(self, *a, **k):
            s = time.perf_counter()
            try:
                return real_clearance(self, *a, **k)
            finally:
                stages["clearance"] = stages.get("clearance", 0.0) + time.perf_counter() - s

        real_moves = planner._move_clearance

        def timed_moves(*a, **k):
            s = time.perf_counter()
            try:
                return real_moves(*a, **k)
            finally:
                stages["moves"] = stages.get("moves", 0.0) + time.perf_counter() - s

        conf_cls.body_clearance = timed_clearance
        planner._move_clearance = timed_moves
        try:
            t3 = time.perf_counter()
            plan = planner.plan_operation(job, op, toolpath=tp)
            t4 = time.perf_counter()
        finally:
            conf_cls.body_clearance = real_clearance
            planner._move_clearance = real_moves

    clearance = stages.get("clearance", 0.0)
    print(f"points            {len(tp)} ({int((tp.kinds == 0).sum())} cut)")
    print(f"strategy          {args.strategy} -> {plan.strategy_dof}, tried {plan.dof_tried}")
    print(f"served            {int(plan.ok.sum())} / {len(tp)}")
    print(f"load job + mesh   {t1 - t0:8.3f} s")
    print(f"tool path         {t2 - t1:8.3f} s")
    print(f"IK + FK judging   {t4 - t3 - clearance:8.3f} s")
    moves = stages.get("moves", 0.0)
    print(f"clearance         {clearance:8.3f} s (of which along moves {moves:.3f} s)")
    print(f"total             {t4 - t0:8.3f} s")
    from hrsa_cam.report import clearance_gain, min_clearance

    gain = clearance_gain(plan)
    if gain is not None:
        print(
            f"clearance gained  least at the points {gain['min_pose_clearance_before_mm']:.3f}"
            f" -> {gain['min_pose_clearance_after_mm']:.3f} mm ({gain['points']} points moved,"
            f" most {gain['max_gained_mm']:+.3f}); least with the moves {min_clearance(plan)} mm"
        )
    if not plan.ok.all():
        print("not every point served: no program, no end-to-end figures")
        return

    from hrsa_cam.pipeline import trajectory_from_plan
    from hrsa_cam.planner import Plan
    from hrsa_cam.program import export_trajectory, read_program
    from hrsa_cam.verify import verify_program

    with tempfile.TemporaryDirectory() as tmp:
        t5 = time.perf_counter()
        traj = trajectory_from_plan(Plan(job, [plan], True))
        t6 = time.perf_counter()
        result = export_trajectory(traj)
        out = Path(tmp) / "bench.ngc"
        from hrsa_cam.io import atomic_write_text

        atomic_write_text(out, result.text)
        t7 = time.perf_counter()
        report = verify_program(read_program(out))
        t8 = time.perf_counter()
        report_job = verify_program(read_program(out), job)
        t9 = time.perf_counter()
    summ = result.summary
    print(f"time law          {t6 - t5:8.3f} s")
    print(f"export + write    {t7 - t6:8.3f} s ({summ['blocks']} blocks)")
    print(f"end to end        {t7 - t0:8.3f} s (job file to program on disk)")
    print(f"verify            {t8 - t7:8.3f} s ({'clean' if report.ok else 'VIOLATIONS'})")
    print(f"verify --job      {t9 - t8:8.3f} s ({'clean' if report_job.ok else 'VIOLATIONS'})")
    print(
        f"cycle {summ['cycle_time_s']:.3f} s, feed-limited {summ['feed_limited_time_s']:.3f} s,"
        f" ratio {summ['feed_ratio']:.4f}"
    )


if __name__ == "__main__":
    main()
