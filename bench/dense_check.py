"""Judge programs with the independent dense oracle (tests/oracle.py) and print the figures.

Without arguments, every job in jobs/ is planned (``hrsa plan JOB -o TMP``) and its program
checked; or give ``PROGRAM.ngc JOB.yaml`` pairs. Per program: blocks, samples, the worst chord
deviation between cut points (declared interpolation and word-linear), the worst axis
deviation, the worst gouge (how much closer than its radius the tool's solid comes to the
part), the minimum body clearance, blocks with limit breaches, and the largest and median step
of the bending vector per mm of tip between neighbouring cut points (a branch change shows as
a largest step far above the median).

Run: ``python bench/dense_check.py [--samples 16] [--json] [PROGRAM JOB ...]``.
Exit 0 when every check holds, 1 when one fails, 2 on unusable input.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import oracle  # noqa: E402  (mypy: MYPYPATH=tests)


def plan(job: Path, out: Path) -> Path | None:
    """Plan one job with the CLI; the written program's path (None if plan refused to write
    one and exited 1, saying why on stderr: printed)."""
    code = "import sys; from hrsa_cam.cli import main; sys.argv[0] = 'hrsa'; main()"
    res = subprocess.run(
        [sys.executable, "-c", code, "plan", str(job), "-o", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    prog = out / f"{job.stem}.ngc"
    if res.returncode == 1 and not prog.exists():
        print(f"{job.stem}: refused by plan: {res.stderr.strip().splitlines()[-1]}")
        return None
    if not prog.exists():
        raise oracle.OracleError(f"{job.name}: plan exited {res.returncode}, no program")
    return prog


def figures(report: oracle.Report) -> dict[str, object]:
    """The figures of one report, JSON-ready (NaN: nothing judged)."""
    c = report.checks
    prog = report.program
    out: dict[str, object] = {
        "blocks": len(prog.code),
        "samples": (len(prog.code) - 1) * (report.samples_per_block + 1),
    }
    for mode in ("declared", "word-linear"):
        out[f"chord_mm.{mode}"] = c[f"chord.{mode}"].worst
        out[f"axis_deg.{mode}"] = c[f"axis.{mode}"].extra["worst_angle_deg"]
        out[f"axis_over_ta_deg.{mode}"] = c[f"axis.{mode}"].worst
        out[f"limit_breach_blocks.{mode}"] = c[f"limits.{mode}"].violations
    out["path_mm"] = prog.path_mm
    out["w_step_deg_per_mm_max"] = c["chord.declared"].extra.get("w_step_deg_per_mm_max")
    out["w_step_deg_per_mm_median"] = c["chord.declared"].extra.get("w_step_deg_per_mm_median")
    if "gouge" in c:
        out["gouge_too_close_mm"] = c["gouge"].worst
        out["gouge_mm"] = c["gouge"].limit
        out["gouge_blocks"] = c["gouge"].violations
        out["clearance_min_mm"] = c["clearance"].worst
        out["clearance_below_margin_samples"] = c["clearance"].extra.get("below_margin_samples")
    out["failing"] = report.failing()
    return out


def _line(name: str, f: dict[str, object]) -> str:
    def g(key: str) -> str:
        v = f.get(key)
        return "-" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)

    return (
        f"{name:14s} blocks {g('blocks'):>5s} samples {g('samples'):>6s} | chord mm "
        f"decl {g('chord_mm.declared'):>8s} word {g('chord_mm.word-linear'):>8s} "
        f"(path {g('path_mm')}) | axis deg decl {g('axis_deg.declared'):>7s} word "
        f"{g('axis_deg.word-linear'):>7s} | gouge mm {g('gouge_too_close_mm'):>8s} "
        f"(tol {g('gouge_mm')}) | clearance mm {g('clearance_min_mm'):>7s} | limit blocks "
        f"decl {g('limit_breach_blocks.declared')} word {g('limit_breach_blocks.word-linear')}"
        f" | w step deg/mm max {g('w_step_deg_per_mm_max')} median "
        f"{g('w_step_deg_per_mm_median')}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="*", help="PROGRAM.ngc JOB.yaml pairs (default: plan jobs/)")
    ap.add_argument("--samples", type=int, default=16, help="samples per block (>= 16)")
    ap.add_argument("--json", action="store_true", help="machine output")
    args = ap.parse_args(argv)
    if len(args.pairs) % 2:
        print("expected PROGRAM JOB pairs", file=sys.stderr)
        return 2
    results: dict[str, dict[str, object]] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            pairs: list[tuple[Path | None, Path]] = [
                (Path(p), Path(j)) for p, j in zip(*[iter(args.pairs)] * 2, strict=True)
            ]
            if not pairs:
                pairs = [
                    (plan(j, Path(tmp) / j.stem), j) for j in sorted((ROOT / "jobs").glob("*.yaml"))
                ]
            for prog, job in pairs:
                if prog is None:
                    continue
                rep = oracle.check_program(prog, job, n=args.samples)
                results[prog.stem] = figures(rep)
    except (oracle.OracleError, OSError) as exc:
        print(f"dense_check: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(results, indent=1, sort_keys=True, default=str))
    else:
        for name, f in results.items():
            print(_line(name, f))
            for line in f["failing"]:  # type: ignore[attr-defined]
                print(f"    FAIL {line}")
    return 1 if any(f["failing"] for f in results.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
