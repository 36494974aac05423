"""Benchmark: plans with the calibrated arm model, checked on the "true" arm (issue 14).

The true arm has the jobs' geometry and per-section bend gains and direction offsets (actual
``qb = gain qb_cmd``, actual ``qd = qd_cmd + offset``). Each job is planned twice: with the
calibration in ``robot.calibration`` and with the ideal model (none). Each program's words are
then mapped to the true arm's actual bending vectors here, by complex numbers per section, and
judged by the independent oracle (tests/oracle.py: its own reader and kinematics): the tip
against each cutting block's target, and its chord and axis checks along the word-linear
motion. Prints one row per job and model; ``--plot FILE.png`` draws the true arm's tip error at
the cutting blocks of each.

    python bench/calibrated_plan.py
    python bench/calibrated_plan.py fig8_line --plot calibrated.png
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import oracle  # noqa: E402

from hrsa_cam.job import load_job  # noqa: E402
from hrsa_cam.pipeline import run_job  # noqa: E402

GAIN = (1.02, 0.98, 1.015)
OFFSET_DEG = (1.5, -1.0, 1.0)


def true_words(prog: oracle.Program) -> oracle.Program:
    """The program with its words replaced by the true arm's actual bending vectors (deg)."""
    w = prog.space.to_bending(prog.words)
    z = (w[:, 0::2] + 1j * w[:, 1::2]) * np.asarray(GAIN) * np.exp(1j * np.radians(OFFSET_DEG))
    out = np.empty_like(w)
    out[:, 0::2], out[:, 1::2] = z.real, z.imag
    return dataclasses.replace(prog, words=np.degrees(out))


def job_file(tmp: Path, name: str, calibrated: bool) -> Path:
    for mesh in (ROOT / "jobs").glob("*.stl"):
        shutil.copy(mesh, tmp)
    spec = yaml.safe_load((ROOT / "jobs" / f"{name}.yaml").read_text())
    if calibrated:
        spec["robot"]["calibration"] = {
            "bend_gain": list(GAIN),
            "direction_offset_deg": list(OFFSET_DEG),
        }
    path = tmp / f"{name}_{'calibrated' if calibrated else 'ideal'}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def run(tmp: Path, name: str, calibrated: bool) -> dict:
    job = job_file(tmp, name, calibrated)
    t0 = time.perf_counter()
    result = run_job(load_job(job))
    row = {"job": name, "model": "calibrated" if calibrated else "ideal"}
    row["s"] = time.perf_counter() - t0
    row["verify"] = bool(result.verification is not None and result.verification.ok)
    if result.export is None:
        return row
    ngc = tmp / f"{job.stem}.ngc"
    ngc.write_text(result.export.text)
    prog = true_words(oracle.read_program(ngc))
    T = prog.base @ oracle.forward(prog.space.to_bending(prog.words), prog.lengths) @ prog.tool
    err = np.linalg.norm(T[:, :3, 3] - prog.p, axis=1)[prog.kind == "C"]
    report = oracle.check_program(prog, job, modes=("word-linear",))
    row.update(
        tip_max=float(err.max()),
        tip_mean=float(err.mean()),
        chord=report.checks["chord.word-linear"].worst,
        oracle=report.ok,
        tol=float(load_job(job).tolerances.position_mm),
        err=err,
    )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("jobs", nargs="*", default=["fig8_line", "blade_raster", "dome_contour"])
    ap.add_argument("--plot", type=Path, help="PNG of the true arm's tip error per cut block")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for name in args.jobs:
            for calibrated in (True, False):
                rows.append(run(Path(d), name, calibrated))
    print(f"true arm: bend gains {GAIN}, direction offsets {OFFSET_DEG} deg")
    print(
        f"{'job':14} {'model':10} {'verify':6} {'tip max mm':>11} {'tip mean mm':>11} "
        f"{'chord mm':>9} {'oracle':6} {'time s':>6}"
    )
    for r in rows:
        if "err" not in r:
            print(f"{r['job']:14} {r['model']:10} {'-':6} (no program)")
            continue
        print(
            f"{r['job']:14} {r['model']:10} {r['verify']!s:6} {r['tip_max']:11.3g} "
            f"{r['tip_mean']:11.3g} {r['chord']:9.3g} {r['oracle']!s:6} {r['s']:6.1f}"
        )
    if args.plot:
        plot(rows, args.plot)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    jobs = sorted({r["job"] for r in rows}, key=[r["job"] for r in rows].index)
    fig, axes = plt.subplots(1, len(jobs), figsize=(5.5 * len(jobs), 3.6), squeeze=False)
    for ax, name in zip(axes[0], jobs, strict=True):
        for r in (r for r in rows if r["job"] == name and "err" in r):
            ax.semilogy(np.maximum(r["err"], 1e-7), ".", ms=3, label=f"{r['model']} model")
            tol = r["tol"]
        ax.axhline(tol, color="k", lw=0.8, ls="--", label=f"tolerance {tol:g} mm")
        ax.set_title(f"{name}: tip on the true arm")
        ax.set_xlabel("cutting block")
        ax.set_ylabel("tip to target, mm")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
