"""Benchmark (issue 11 item 4, measure only): where the plan time goes as the raster grows.

Builds jobs/blade_raster.yaml with the raster made finer to about ``--points`` points, plans it
(6 DoF forced by default, as bench/plan.py), and prints the time of each stage: job load, tool
path, plan (split into IK solves, body clearance, and the rest), and, with ``--end-to-end``, the
time law, the export and ``verify``. The peak memory is the process's ``ru_maxrss`` (always) and,
with ``--tracemalloc``, the Python heap peak (slower). ``--profile FILE`` runs the plan under
cProfile, writes the stats to FILE and prints the top functions by cumulative and own time.

    python bench/scale.py --points 10000
    python bench/scale.py --points 100000 --profile /tmp/plan100k.prof
    python bench/scale.py --points 10000 --end-to-end --json
    python bench/scale.py --points 100000 --compare 10000
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from plan import job_text  # the same finer blade raster as bench/plan.py (bench/ is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
JOB = ROOT / "jobs" / "blade_raster.yaml"


class _Timers:
    """Wall time spent inside wrapped functions (outermost call only, so no double count)."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.depth = 0

    def wrap(self, name: str, fn: Any) -> Any:
        def timed(*a: Any, **k: Any) -> Any:
            self.depth += 1
            s = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.depth -= 1
                self.total[name] = self.total.get(name, 0.0) + time.perf_counter() - s
                self.calls[name] = self.calls.get(name, 0) + 1

        return timed


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _plan(job: Any, op: Any, tp: Any, profile: str | None) -> tuple[Any, dict, dict]:
    """Plan ``op`` with the IK and clearance calls timed (and profiled if asked)."""
    from hrsa_cam import ik, planner

    timers = _Timers()
    conf_cls = type(job.confinement)
    saved = (ik.solve, ik.solve_path, conf_cls.body_clearance)
    ik.solve = timers.wrap("ik.solve", ik.solve)
    ik.solve_path = timers.wrap("ik.solve_path", ik.solve_path)
    conf_cls.body_clearance = timers.wrap("body_clearance", conf_cls.body_clearance)
    prof = cProfile.Profile() if profile else None
    try:
        if prof is not None:
            prof.enable()
        plan = planner.plan_operation(job, op, toolpath=tp)
        if prof is not None:
            prof.disable()
    finally:
        ik.solve, ik.solve_path, conf_cls.body_clearance = saved
    if prof is not None and profile:
        prof.dump_stats(profile)
    return plan, timers.total, timers.calls


def _print_profile(path: str, top: int) -> None:
    for key in ("cumulative", "tottime"):
        buf = io.StringIO()
        pstats.Stats(path, stream=buf).sort_stats(key).print_stats(top)
        text = buf.getvalue()
        start = text.find("   ncalls")
        print(f"--- profile by {key} (top {top})")
        print(text[start:].rstrip())


def _redundant(job: Any, op: Any, tp: Any, window: int, plant: int) -> dict[str, Any]:
    """What a planner using hrsa_cam.redundancy would do at 6 DoF: one path solve, one
    judgement (FK, limits, certified clearance at the points), then :func:`repair_window`
    on the failures only, then :func:`improve_clearance` where the clearance is below 1 mm.
    ``plant`` evenly spread points get their joints spoiled (+0.3 rad) after the solve, as
    planted failures for the repair to mend (the moves are not judged here)."""
    from hrsa_cam import ik, redundancy
    from hrsa_cam.geometry import angle_between
    from hrsa_cam.kinds import PointKind

    robot, conf = job.robot, job.confinement
    tol = job.tolerances_for(op)
    atol = float(tp.axis_tol.min())
    targets = robot.to_stage_frame(tp.poses())
    kw = dict(
        lengths=robot.lengths,
        tool=robot.tool,
        joint_limits=robot.joint_limits,
        position_tol=tol.position_mm,
        angle_tol=atol,
        task="axis",
    )
    t0 = time.perf_counter()
    q = ik.solve_path(targets, 6, q_start=job.hold(op), **kw).q
    t1 = time.perf_counter()
    spoiled = np.linspace(0, len(q) - 1, plant + 2).astype(int)[1:-1] if plant else []
    q[spoiled] += 0.3

    def judge(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        F = robot.tool_pose(q)
        ok = np.linalg.norm(F[:, :3, 3] - tp.positions, axis=1) <= tol.position_mm
        ok &= angle_between(F[:, :3, 2], tp.axes) <= tp.axis_tol
        ok &= robot.within_limits(q)
        c = conf.body_clearance(robot, q, tp.touching).clearance
        return ok & (c >= 0), c

    ok, c = judge(q)
    t2 = time.perf_counter()
    cut = tp.kinds == PointKind.CUT
    # A jump in w is allowed where the planner checks a move anyway (not within a cut pass).
    within = np.r_[False, cut[1:] & cut[:-1] & (tp.passes[1:] == tp.passes[:-1])]
    rep = redundancy.repair_window(
        targets,
        q,
        ok,
        6,
        robot,
        passes=tp.passes,
        link_allowed=~within,
        window=window,
        position_tol=tol.position_mm,
        angle_tol=atol,
        confinement=conf,
        touching=tp.touching,
    )
    t3 = time.perf_counter()
    ok2, c2 = judge(rep.q)
    t4 = time.perf_counter()
    low = np.flatnonzero(ok2 & (c2 < 1.0))
    gain = redundancy.improve_clearance(
        rep.q[low],
        targets[low],
        robot,
        conf,
        position_tol=tol.position_mm,
        angle_tol=atol,
        touching=tp.touching[low],
    )
    t5 = time.perf_counter()
    c3 = c2.copy()
    c3[low] = gain.after
    return {
        "red_solve_path_s": t1 - t0,
        "red_judge_s": t2 - t1,
        "red_failed_first": int((~ok).sum()),
        "red_min_clearance_first_mm": float(c.min()),
        "red_repair_s": t3 - t2,
        "red_repair_windows": len(rep.windows),
        "red_repair_ik_targets": rep.solved,
        "red_rejudge_s": t4 - t3,
        "red_served": int(ok2.sum()),
        "red_min_clearance_mm": float(c2[ok2].min()) if ok2.any() else float("nan"),
        "red_improve_points": len(low),
        "red_improve_s": t5 - t4,
        "red_min_clearance_improved_mm": float(c3[ok2].min()) if ok2.any() else float("nan"),
        "red_total_s": t5 - t0,
    }


def _serve(job: Any, op: Any, tp: Any) -> dict[str, Any]:
    """:func:`hrsa_cam.redundancy.serve_path` over the whole raster at 6 DoF (branches per
    point, the pass choice, the clearance ascent), timed."""
    from hrsa_cam import redundancy
    from hrsa_cam.kinds import PointKind

    robot = job.robot
    tol = job.tolerances_for(op)
    cut = tp.kinds == PointKind.CUT
    within = np.r_[False, cut[1:] & cut[:-1] & (tp.passes[1:] == tp.passes[:-1])]
    t0 = time.perf_counter()
    got = redundancy.serve_path(
        robot.to_stage_frame(tp.poses()),
        6,
        robot,
        job.confinement,
        passes=tp.passes,
        link_allowed=~within,
        hold=job.hold(op),
        position_tol=tol.position_mm,
        angle_tol=float(tp.axis_tol.min()),
        touching=tp.touching,
    )
    return {
        "serve_s": time.perf_counter() - t0,
        "serve_ok": int(got.ok.sum()),
        "serve_switches": int(got.switch.sum()),
        "serve_ik_targets": got.solved,
        "serve_min_clearance_mm": float(got.clearance.min()),
    }


def _baseline(points: int, strategy: str) -> dict[str, Any]:
    """Plan the raster at ``points`` (load, tool path, plan as below), for the time ratio."""
    from hrsa_cam import toolpath
    from hrsa_cam.job import load_job
    from hrsa_cam.planner import plan_operation

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "base.yaml"
        path.write_text(job_text(points, strategy))
        job = load_job(path)
    op = job.operations[0]
    tp = toolpath.build(op, job)
    t0 = time.perf_counter()
    plan = plan_operation(job, op, toolpath=tp)
    return {
        "base_points": len(tp),
        "base_plan_s": time.perf_counter() - t0,
        "base_served": int(plan.ok.sum()),
        "base_unserved": int((~plan.ok).sum()),
    }


def _improve(job: Any, plan: Any, below_mm: float) -> dict[str, Any]:
    """:func:`hrsa_cam.redundancy.improve_clearance` on the planned points whose clearance is
    within ``below_mm`` of the plan's minimum (cut points: axis task at 6 DoF)."""
    from hrsa_cam import redundancy

    tp, robot = plan.toolpath, job.robot
    c = plan.clearance
    low = np.flatnonzero(c <= c.min() + below_mm)
    tol = plan.tolerances
    t0 = time.perf_counter()
    g = redundancy.improve_clearance(
        plan.q[low],
        robot.to_stage_frame(tp.poses()[low]),
        robot,
        job.confinement,
        dof=plan.strategy_dof or 6,
        position_tol=tol.position_mm,
        angle_tol=float(tp.axis_tol.min()),
        touching=tp.touching[low],
    )
    after = c.copy()
    after[low] = g.after
    return {
        "improve_points": len(low),
        "improve_s": time.perf_counter() - t0,
        "min_clearance_before_mm": float(c.min()),
        "min_clearance_after_mm": float(after.min()),
        "improve_moved": int(g.moved.sum()),
        "improve_max_gain_mm": float(g.gained.max()) if len(low) else 0.0,
        "improve_max_task_error_mm": float(g.task_error[:, 0].max()) if len(low) else 0.0,
    }


def _end_to_end(job: Any, plan: Any, fig: dict) -> None:
    from hrsa_cam.pipeline import trajectory_from_plan
    from hrsa_cam.planner import Plan
    from hrsa_cam.program import export_trajectory, read_program
    from hrsa_cam.verify import verify_program

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        traj = trajectory_from_plan(Plan(job, [plan], True))
        t1 = time.perf_counter()
        result = export_trajectory(traj)
        out = Path(tmp) / "bench.ngc"
        result.write(out)  # streamed
        t2 = time.perf_counter()
        report = verify_program(read_program(out), job)
        t3 = time.perf_counter()
    fig.update(time_law_s=t1 - t0, export_s=t2 - t1, verify_job_s=t3 - t2, verify_ok=report.ok)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--strategy", default="6", choices=["auto", "2", "4", "6"])
    ap.add_argument("--profile", default=None, help="write cProfile stats of the plan here")
    ap.add_argument("--top", type=int, default=25, help="profile lines to print")
    ap.add_argument("--end-to-end", action="store_true", help="also time law, export, verify")
    ap.add_argument("--tracemalloc", action="store_true", help="Python heap peak (slower)")
    ap.add_argument("--json", action="store_true", help="figures as JSON on stdout")
    ap.add_argument("--no-plan", action="store_true", help="skip the current planner")
    ap.add_argument(
        "--redundant",
        action="store_true",
        help="also one path solve + redundancy.repair_window + improve_clearance (6 DoF)",
    )
    ap.add_argument("--window", type=int, default=4, help="repair window, points each side")
    ap.add_argument("--plant", type=int, default=0, help="planted failures for the repair")
    ap.add_argument("--example", action="store_true", help="jobs/blade_raster.yaml unchanged")
    ap.add_argument("--serve", action="store_true", help="redundancy.serve_path on the raster")
    ap.add_argument(
        "--compare",
        type=int,
        default=0,
        metavar="N",
        help="first plan the raster at N points in the same run; print the time ratio",
    )
    ap.add_argument(
        "--improve",
        type=float,
        default=None,
        metavar="MM",
        help="improve_clearance on the planned points within MM of the minimum clearance",
    )
    args = ap.parse_args()

    from hrsa_cam import toolpath
    from hrsa_cam.job import load_job

    if args.tracemalloc:
        tracemalloc.start()
    fig: dict[str, Any] = {"points_asked": args.points, "strategy": args.strategy}
    if args.compare:
        fig.update(_baseline(args.compare, args.strategy))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scale.yaml"
        if args.example:
            spec = yaml.safe_load(JOB.read_text())
            spec["part"]["mesh"] = str(ROOT / "jobs" / spec["part"]["mesh"])
            path.write_text(yaml.safe_dump(spec, sort_keys=False))
        else:
            path.write_text(job_text(args.points, args.strategy))
        t0 = time.perf_counter()
        job = load_job(path)
        t1 = time.perf_counter()
        op = job.operations[0]
        tp = toolpath.build(op, job)
        t2 = time.perf_counter()
        if args.redundant:
            fig.update(_redundant(job, op, tp, args.window, args.plant))
        if args.serve:
            fig.update(_serve(job, op, tp))
        if args.no_plan:
            fig.update(points=len(tp), peak_rss_mb=_peak_rss_mb())
            print(json.dumps(fig, indent=1, sort_keys=True) if args.json else fig)
            return 0
        t2 = time.perf_counter()
        plan, stages, calls = _plan(job, op, tp, args.profile)
        t3 = time.perf_counter()
    fig.update(
        points=len(tp),
        passes=len(set(tp.passes.tolist())),
        load_s=t1 - t0,
        toolpath_s=t2 - t1,
        plan_s=t3 - t2,
        ik_s=stages.get("ik.solve", 0.0) + stages.get("ik.solve_path", 0.0),
        ik_calls=calls.get("ik.solve", 0) + calls.get("ik.solve_path", 0),
        clearance_s=stages.get("body_clearance", 0.0),
        clearance_calls=calls.get("body_clearance", 0),
        served=int(plan.ok.sum()),
        unserved=int((~plan.ok).sum()),
        strategy_dof=plan.strategy_dof,
        min_clearance_mm=float(plan.clearance.min()) if len(tp) else float("nan"),
    )
    fig["other_s"] = fig["plan_s"] - fig["ik_s"] - fig["clearance_s"]
    if args.compare:
        fig["plan_ratio"] = fig["plan_s"] / fig["base_plan_s"]
    if args.improve is not None and len(tp):
        fig.update(_improve(job, plan, args.improve))
    if args.end_to_end and plan.ok.all():
        _end_to_end(job, plan, fig)
    fig["peak_rss_mb"] = _peak_rss_mb()
    if args.tracemalloc:
        fig["py_heap_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
    if args.json:
        print(json.dumps(fig, indent=1, sort_keys=True))
    else:
        for k, v in fig.items():
            print(f"{k:18s} {v:.3f}" if isinstance(v, float) else f"{k:18s} {v}")
    if args.profile and not args.json:
        _print_profile(args.profile, args.top)
    return 0 if plan.ok.all() else 1


if __name__ == "__main__":
    sys.exit(main())
