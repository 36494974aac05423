"""Time the time law, program export and verify on a synthetic ~10,000-point job.

The job: ``--passes`` raster-like passes of ``--points`` cutting points each (targets are FK of
smooth joint paths, so no planner is needed), each with an approach and a retract point.

Run: ``/tmp/venv/bin/python bench/verify.py`` (``--passes 20 --points 500`` by default);
``--wiggle 1`` for passes where the limits bind; ``--blade 10000`` to time the same stages on
the planned 10,000-point blade raster of ``bench/plan.py`` instead (planning is slow).
Goals (issue 5): export well inside the 10 s end-to-end budget, verify under 2 s.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hrsa_cam.kinds import PointKind
from hrsa_cam.program import export_trajectory, read_program, write_program
from hrsa_cam.robot import Robot, tool_frame
from hrsa_cam.timing import OperationPath, time_operations
from hrsa_cam.verify import verify_program


def synthetic_job(
    robot: Robot, passes: int, points: int, wiggle: float = 0.0
) -> list[OperationPath]:
    """One operation of back-and-forth passes. ``wiggle = 0``: gentle arcs where the joint
    limits do not bind; ``wiggle = 1``: passes where the tip nearly stops while the joints
    move, so the acceleration and jerk limits bind."""
    q_rows, kinds, pass_ids = [], [], []
    u = np.linspace(0.0, 1.0, points)[:, None]
    for p in range(passes):
        along = u if p % 2 == 0 else u[::-1]
        q = np.array([0.1, 0.5, -0.3, 0.4, 0.2, 0.3]) + along * wiggle * [0, 0, 0, 0, 0.6, 0]
        q = q + (1 - wiggle) * along * np.array([0.0, 0.0, 0.0, 0.3, 0.0, -0.2])
        q = q + p * np.array([0.0, 0.0, 0.004, 0.0, 0.0, 0.004])
        q = q + wiggle * 0.05 * np.sin(3 * along) * np.array([0, 1, 0, 1, 0, 0])
        lift = q[[0]] + [0.0, -0.05, 0.0, 0.0, 0.0, 0.0]
        end = q[[-1]] + [0.0, -0.05, 0.0, 0.0, 0.0, 0.0]
        q_rows += [lift, q, end]
        kinds += [[PointKind.APPROACH], [PointKind.CUT] * points, [PointKind.RETRACT]]
        pass_ids += [[p] * (points + 2)]
    q = np.concatenate(q_rows)
    return [
        OperationPath.from_joint_path(
            robot,
            q,
            name="raster",
            type="raster",
            kinds=np.concatenate(kinds).astype(np.int8),
            passes=np.concatenate(pass_ids),
            feed_mm_s=20.0,
        )
    ]


def planned_blade(points: int):
    """The ~``points``-point blade raster of ``bench/plan.py``, planned (6 DoF)."""
    import importlib.util

    from hrsa_cam.job import load_job
    from hrsa_cam.planner import plan_job

    spec = importlib.util.spec_from_file_location("bench_plan", Path(__file__).with_name("plan.py"))
    bench_plan = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_plan)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(bench_plan.job_text(points, "6"))
        job = load_job(path)
        t0 = time.perf_counter()
        plan = plan_job(job)
        return job, plan, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=20)
    ap.add_argument("--points", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=3, help="best of N")
    ap.add_argument("--wiggle", type=float, default=0.0, help="0: limits free; 1: they bind")
    ap.add_argument(
        "--blade",
        type=int,
        default=0,
        metavar="POINTS",
        help="instead, plan bench/plan.py's blade raster with this many points (slow: planning)",
    )
    args = ap.parse_args()
    best: dict[str, float] = {}
    job = None
    if args.blade:
        from hrsa_cam.pipeline import trajectory_from_plan

        job, plan, best["plan_job (not timed here: bench/plan.py)"] = planned_blade(args.blade)
        n_points = sum(len(o.q) for o in plan.operations)

        def law():
            return trajectory_from_plan(plan)

    else:
        robot = Robot(tool=tool_frame((0.0, 0.0, 10.0)))
        ops = synthetic_job(robot, args.passes, args.points, args.wiggle)
        meta = {"job_name": "bench", "job_sha256": "0" * 64, "path_mm": 0.05, "axis_rad": 0.0087}
        n_points = sum(len(o.q) for o in ops)

        def law():
            return time_operations(robot, ops, meta=meta)

    def clock(name: str, fn):
        out = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            out = fn()
            best[name] = min(best.get(name, np.inf), time.perf_counter() - t0)
        return out

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.ngc"
        traj = clock("time law", law)
        result = clock("blocks + format + parse", lambda: export_trajectory(traj))
        clock("write_program (all of the above + atomic write)", lambda: write_program(path, traj))
        prog = clock("read_program", lambda: read_program(path))
        report = clock("verify_program", lambda: verify_program(prog))
        if job is not None:
            t0 = time.perf_counter()
            with_job = verify_program(prog, job)
            best["verify_program with --job (clearance)"] = time.perf_counter() - t0
            if not with_job.ok:
                print(f"verify --job: {len(with_job.violations)} violations")
        size = path.stat().st_size
    print(f"points {n_points}, blocks {len(prog.blocks)}, program {size / 1e6:.2f} MB")
    print(
        f"cycle {result.summary['cycle_time_s']:.3f} s, feed-limited "
        f"{result.summary['feed_limited_time_s']:.3f} s, ratio {result.summary['feed_ratio']:.4f}"
    )
    print(f"verify: {'clean' if report.ok else f'{len(report.violations)} violations'}")
    for name, t in best.items():
        print(f"{name:48s} {t:8.3f} s")
    print(
        f"{'read + verify (the `hrsa verify` budget: < 2 s)':48s} "
        f"{best['read_program'] + best['verify_program']:8.3f} s"
    )


if __name__ == "__main__":
    main()
