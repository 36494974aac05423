"""The whole job: plan, time, export, in one call that a notebook or the CLI can use.

``run_job(job)`` plans every operation (:mod:`planner`), and if every point is served, times the
motion (:mod:`timing`), formats the RS274 program (:mod:`program`) and runs the independent
check on it (:mod:`verify`, with the job), all in memory. ``write_outputs`` then writes the
report, the summary, the program and, if asked, the tendon trajectory, as one set that is old or
new as a whole. A plan with unserved points, or a program that verify rejects, gets its report
and summary but no program: a program that skips points or that verify rejects is not one a
controller should run (and an earlier program beside them becomes ``<job>.ngc.stale``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import parallel
from .blocks import place_blocks
from .confinement import portable
from .io import MANIFEST_KEY, FileData, write_file_set
from .job import Job
from .planner import Plan, plan_job
from .program import ExportResult, export_trajectory, job_meta, tendon_chunks
from .progress import ProgressFn
from .report import csv_chunks, csv_text, summary
from .timing import OperationPath, Trajectory, time_operations
from .verify import VerifyReport, verify_program

__all__ = ["JobResult", "run_job", "trajectory_from_plan", "write_outputs"]

#: The modules of the pieces that :func:`run_job`'s pool runs (imported once by the fork
#: server, not by every worker).
PIECE_MODULES: tuple[str, ...] = tuple(
    f.__module__ for f in (plan_job, time_operations, place_blocks, verify_program)
)


@dataclass(frozen=True, eq=False)
class JobResult:
    """A planned and (if every point was served) timed, exported and verified job.

    Attributes:
        plan: the plan. export: the program made from it (None if a point is unserved).
        verification: verify's report on ``export`` (None without one).
    """

    plan: Plan
    export: ExportResult | None
    verification: VerifyReport | None = None

    @property
    def accepted(self) -> bool:
        """There is a program and verify accepts it: the only program that is written."""
        return self.export is not None and self.verification is not None and self.verification.ok

    @property
    def within_tolerance(self) -> bool:
        return bool(self.plan.within_tolerance) and self.accepted

    def summary_json(self) -> str:
        """The summary JSON text (see :mod:`report`), with the program's timing figures and
        verify's verdict (``verify``: ``ok``, ``violations``, the first few)."""
        data = summary(self.plan, self.export)
        if self.verification is not None:
            v = self.verification
            data["verify"] = {
                "ok": v.ok,
                "violations": len(v.violations),
                "first": v.first(5),
            }
            data["within_tolerance"] = bool(data["within_tolerance"]) and v.ok
        return json.dumps(data, sort_keys=True, indent=2, allow_nan=False) + "\n"

    def report_csv(self) -> str:
        """The per-point CSV text, with time, deviation and velocity use per point."""
        return csv_text(self.plan, self.export)

    def report_chunks(self) -> Iterator[str]:
        """:meth:`report_csv` in pieces (:func:`hrsa_cam.report.csv_chunks`), for streaming."""
        return csv_chunks(self.plan, self.export)


def trajectory_from_plan(
    plan: Plan, *, progress: ProgressFn | None = None, jobs: int = 1
) -> Trajectory:
    """Time a plan: the one place that knows both the planner's and the time law's types.

    Uses ``plan.job`` (robot, name, sha256, tolerances, feed) and, per operation, its tool path
    (positions, axes, kinds, passes, axis_tol, standoff range), ``q`` and ``strategy_dof``.
    The planner's ``q`` are the arm's actual joints; the time law gets the commanded ones.
    ``jobs``: processes for the passes (:func:`~hrsa_cam.timing.time_operations`); where a
    pool is open for ``plan.job`` (:func:`run_job`'s), the passes run in it instead.
    """
    job = plan.job
    ops = []
    for spec, op in zip(job.operations, plan.operations, strict=True):
        tol = op.tolerances or job.tolerances_for(spec)
        tp = op.toolpath
        ops.append(
            OperationPath(
                name=op.name,
                type=op.type,
                positions=tp.positions,
                axes=tp.axes,
                kinds=tp.kinds,
                passes=tp.passes,
                q=job.robot.commanded_joints(op.q),
                axis_tol=tp.axis_tol,
                position_tol_mm=tol.position_mm,
                feed_mm_s=float(spec.feed_mm_s or job.feed_mm_s),
                strategy=f"{op.strategy_dof}dof" if op.strategy_dof else "none",
                dwell_s=float(getattr(spec, "dwell_s", 0.0) or 0.0),
                standoff_range=tp.standoff_range,
                touching=bool(np.any(tp.touching)),
            )
        )
    meta = job_meta(job)
    pool = parallel.active(job)
    return time_operations(job.robot, ops, meta=meta, progress=progress, jobs=jobs, pool=pool)


def run_job(
    job: Job, *, axes: str = "bending", progress: ProgressFn | None = None, jobs: int = 1
) -> JobResult:
    """Plan ``job``; if every point is served, time it, format its program with axis words
    ``axes`` (``bending`` or ``tendons``) and verify it with the job (nothing written).

    ``progress(done, total, label)`` is called as the stages advance. ``jobs`` processes
    (``0``: every core) share the planner's clearance, the time law's passes and verify's
    gouge and clearance checks, in one pool opened for the job (the workers start once, with
    the job as :func:`hrsa_cam.confinement.portable` makes it); the result is the same for any
    ``jobs`` (:mod:`hrsa_cam.parallel`). A calibrated robot (``robot.calibration``) is
    planned in its actual joints and the program carries the commanded ones (see
    :class:`~hrsa_cam.robot.Robot`).
    """
    with parallel.pool_for(job, jobs, job, portable=portable, preload=PIECE_MODULES):
        plan = plan_job(job, progress=progress, jobs=jobs)
        if not plan.within_tolerance:
            return JobResult(plan, None)
        traj = trajectory_from_plan(plan, progress=progress, jobs=jobs)
        export = export_trajectory(traj, axes=axes, progress=progress, pool=parallel.active(job))
        toolpaths = [op.toolpath for op in plan.operations]
        report = verify_program(
            export.program, job, toolpaths=toolpaths, progress=progress, jobs=jobs
        )
    return JobResult(plan, export, report)


def write_outputs(
    result: JobResult,
    outdir: str | os.PathLike,
    *,
    tendons: bool = False,
    label: str | None = None,
) -> list[Path]:
    """Write ``<job>.report.csv``, ``<job>.summary.json`` and, when there is a program,
    ``<job>.ngc`` (and ``<job>.tendons.csv`` with ``tendons``) into ``outdir``, as one set.

    The set is old or new as a whole (:func:`hrsa_cam.io.write_file_set`: staged, journaled,
    renamed with the summary last). The program, tendon and report files are streamed, formatted
    piece by piece as they are written (never held whole), their SHA-256 taken as they go. The
    written summary carries ``outputs``, the manifest: every file's name with its SHA-256, and
    null for a file this plan stands behind none of (:func:`hrsa_cam.io.manifest_problems`
    checks a folder against it). A program or tendon file of an earlier plan that this one does
    not replace (an unserved re-plan) is renamed to ``<name>.stale``. ``label`` names the folder
    in errors (the CLI passes ``-o <dir>``). Returns the paths written.
    """
    name = result.plan.job.name
    names = {k: f"{name}.{k}" for k in ("ngc", "tendons.csv", "report.csv", "summary.json")}
    files: dict[str, FileData] = {}
    if result.export is not None and result.accepted:
        files[names["ngc"]] = _encoded(result.export.chunks())
        if tendons:
            files[names["tendons.csv"]] = _encoded(tendon_chunks(result.export.program))
    files[names["report.csv"]] = _encoded(result.report_chunks())

    def summary_bytes(digests: dict[str, str]) -> bytes:
        manifest = {n: digests.get(n) for n in (names[k] for k in ("ngc", "tendons.csv"))}
        manifest[names["report.csv"]] = digests[names["report.csv"]]
        summary = json.loads(result.summary_json())
        summary[MANIFEST_KEY] = manifest
        return (json.dumps(summary, sort_keys=True, indent=2, allow_nan=False) + "\n").encode()

    files[names["summary.json"]] = summary_bytes
    retire = tuple(n for n in (names["ngc"], names["tendons.csv"]) if n not in files)
    return write_file_set(outdir, files, tag=name, retire=retire, label=label)


def _encoded(chunks: Iterable[str]) -> Iterator[bytes]:
    """UTF-8 pieces of text pieces (a streamed file)."""
    return (c.encode() for c in chunks)
