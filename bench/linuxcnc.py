"""Run every example program on LinuxCNC and print how the controller executed it.

For each golden program (``tests/golden/*.ngc``, the example jobs' programs) on the machine
``hrsa_cam.linuxcnc`` writes for its robot: blocks (and how many motion blocks the controller
reached), the executed time against the header's ``cycle_time_s``, the largest distance of the
executed tip (every 1 ms servo period, through our FK) from the chords between consecutive
block targets, the largest miss of a tool-path point's target (and of the station aim and
standoff), and any controller error. See ``tests/linuxcnc_run.py`` for how.

Run: ``python bench/linuxcnc.py`` (needs LinuxCNC: ``apt-get install linuxcnc-uspace``; about
9 s per program more than its own time, ~5 min for all four). ``--words tendons`` re-plans the
example job with ``--axes tendons`` and runs that program instead of the golden (bending)
one; ``--acc-factor F`` sets the controller's acceleration limits to F x the robot's (default
``hrsa_cam.linuxcnc.DEFAULT_ACC_FACTOR``); ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import linuxcnc_run as lr  # noqa: E402

from hrsa_cam.linuxcnc import DEFAULT_ACC_FACTOR  # noqa: E402


def run_one(path: Path, words: str, acc_factor: float, startup: str | None) -> dict:
    """Run one golden program (its words rewritten into ``words`` unless ``"header"``)."""
    text = path.read_text()
    if words == "tendons":
        from hrsa_cam.job import load_job
        from hrsa_cam.pipeline import run_job

        result = run_job(load_job(ROOT / "jobs" / f"{path.stem}.yaml"), axes="tendons")
        assert result.export is not None, f"{path.stem}: no program"
        text = result.export.text
    with tempfile.TemporaryDirectory() as tmp:
        prog_path = Path(tmp) / path.name
        prog_path.write_text(text)
        prog = lr.read_blocks(text)
        run = lr.run_program(
            prog_path,
            prog.robot(),
            space=prog.space,
            program_time_s=prog.cycle_time_s,
            startup_code=startup,
            acc_factor=acc_factor,
        )
    ex = lr.analyse(run, prog)
    motion = int((prog.code != 4).sum())
    return {
        "program": path.stem,
        "words": prog.space,
        "blocks": ex.blocks,
        "motion_blocks": motion,
        "reached": motion - len(ex.missing),
        "cycle_time_s": ex.cycle_time_s,
        "executed_s": ex.duration_s,
        "time_error": ex.time_error,
        "chord_dev_mm": ex.chord_dev_mm,
        "path_mm": ex.path_mm,
        "target_miss_mm": ex.target_miss_mm if ex.cut_targets else None,
        "target_excess_mm": ex.target_excess_mm if ex.cut_targets else None,
        "station_excess_deg": None
        if ex.station_excess_rad != ex.station_excess_rad
        else float(ex.station_excess_rad) * 180 / 3.141592653589793,
        "errors": list(ex.errors),
        "stalls": list(run.stalls),
        "blend": run.report.get("gcodes", []),
    }


def _row(r: dict) -> str:
    miss = "-" if r["target_miss_mm"] is None else f"{r['target_miss_mm']:.5f}"
    ok = "ok" if not r["errors"] else "; ".join(r["errors"])[:60]
    reached = f"{r['reached']}/{r['motion_blocks']}"
    return (
        f"{r['program']:<13} {r['words']:<8} {r['blocks']:>6} {reached:>9}"
        f" {r['cycle_time_s']:>9.3f} {r['executed_s']:>9.3f} {100 * r['time_error']:>+7.2f}%"
        f" {r['chord_dev_mm']:>10.4f} {r['path_mm']:>6.3f} {miss:>9} {len(r['stalls']):>3}  {ok}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--programs", nargs="*", default=None, help="golden program names")
    ap.add_argument("--words", choices=["header", "tendons"], default="header")
    ap.add_argument("--acc-factor", type=float, default=DEFAULT_ACC_FACTOR)
    ap.add_argument("--startup", default=None, help="RS274NGC_STARTUP_CODE (default G21 G90 G61)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    reason = lr.unavailable()
    if reason:
        sys.exit(f"LinuxCNC unavailable: {reason}")
    names = args.programs or sorted(p.stem for p in (ROOT / "tests" / "golden").glob("*.ngc"))
    rows = []
    if not args.json:
        print(
            f"{'program':<13} {'words':<8} {'blocks':>6} {'reached':>9} {'cycle s':>9}"
            f" {'exec s':>9} {'time':>8} {'chord mm':>10} {'path':>6} {'miss mm':>9} {'stl':>3}"
        )
    for name in names:
        r = run_one(
            ROOT / "tests" / "golden" / f"{name}.ngc", args.words, args.acc_factor, args.startup
        )
        rows.append(r)
        if not args.json:
            print(_row(r), flush=True)
    if args.json:
        print(json.dumps(rows, indent=2, sort_keys=True))


if __name__ == "__main__":
    main()
