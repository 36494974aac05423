"""Benchmark (measure only): why the feed ratio falls as the blade raster gets finer.

For each ``--points`` (the blade raster made finer, as bench/plan.py), plans the job, times it,
and prints: the feed ratio of the cutting passes (their length over the feed, against their
duration), the slowest pass against its feed-limited time, the peak of the joint spline's third
derivative ``|w'''(s)|`` on that pass (the time law holds ``|w''' s'^3 + ...|`` under the jerk
limit, so the peak bounds the speed there), and where the largest peaks sit: how many of the
pass's top knots by ``|w'''|`` lie within two knots of a change of the mesh facet the tool-path
point lies on (libigl's closest triangle) or within one of a kink of the tool-path polyline,
each beside the share of all the pass's knots that do (what chance would give).

    python bench/feed.py --points 10000 100000
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import igl
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plan import job_text

TOP = 20
#: A knot where the polyline's second difference exceeds this many times its median.
KINK = 10


def one(points: int) -> None:
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import trajectory_from_plan
    from hrsa_cam.planner import plan_job
    from hrsa_cam.timing import PassSegment

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "job.yaml"
        path.write_text(job_text(points, "6"))
        job = load_job(path)
    plan = plan_job(job)
    if not plan.within_tolerance:
        print(f"{points}: not every point served; nothing timed")
        return
    traj = trajectory_from_plan(plan)
    feed = float(job.operations[0].feed_mm_s or job.feed_mm_s)
    passes = [s for s in traj.segments if isinstance(s, PassSegment)]
    length = np.array([s.length_mm for s in passes])
    duration = np.array([s.duration for s in passes])
    slow = passes[int(np.argmax(duration - length / feed))]
    w3 = np.abs(slow.spline(slow.s, 3)).max(axis=1)  # (K,) at the knots (right side)
    op = plan.operations[0]
    pos = op.toolpath.positions[slow.points]
    assert job.part is not None
    _, face, _ = igl.point_mesh_squared_distance(
        pos, np.asarray(job.part.vertices, float), np.asarray(job.part.faces, np.int64)
    )
    k = np.arange(len(pos))
    change = np.flatnonzero(face[1:] != face[:-1])  # knot c -> c + 1 crosses a facet edge
    at_edge = _within(k, change, 2)
    d2 = np.r_[0.0, np.linalg.norm(np.diff(pos, 2, axis=0), axis=1), 0.0]
    at_kink = _within(k, np.flatnonzero(d2 > KINK * np.median(d2)), 1)
    top = np.argsort(w3)[::-1][:TOP]
    print(
        f"{len(op.toolpath)} points: passes' feed ratio {length.sum() / feed / duration.sum():.3f}"
        f" (cycle {traj.duration:.1f} s); slowest pass {slow.length_mm:.1f} mm in"
        f" {slow.duration:.2f} s against {slow.length_mm / feed:.2f} s at the feed;"
        f" spacing {np.median(np.diff(slow.s)):.4f} mm"
    )
    print(
        f"    |w'''| on it: peak {w3.max():.3f} rad/mm^3, median {np.median(w3):.5f}; of its"
        f" top {TOP} knots, {int(at_edge[top].sum())} within 2 knots of a facet change (of all"
        f" {len(pos)} knots {at_edge.mean():.0%}), {int(at_kink[top].sum())} within 1 knot of a"
        f" kink of the polyline (second difference over {KINK} x its median"
        f" {np.median(d2):.1e} mm; of all knots {at_kink.mean():.0%})"
    )


def _within(k: np.ndarray, marks: np.ndarray, span: int) -> np.ndarray:
    """``(K,)`` bool: knot ``k`` lies within ``span`` knots of one of ``marks``."""
    hit = np.zeros(len(k) + 2 * span, bool)
    for d in range(-span, span + 1):
        hit[marks + d + span] = True
    return hit[span : span + len(k)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, nargs="+", default=[10_000, 100_000])
    for points in ap.parse_args().points:
        one(points)


if __name__ == "__main__":
    main()
