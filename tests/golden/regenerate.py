"""Regenerate the golden programs and summaries of every job in jobs/.

Run from the repository root:  python tests/golden/regenerate.py

For each jobs/<name>.yaml this plans, times and exports the job exactly as `hrsa plan` does, and
writes tests/golden/<name>.ngc and tests/golden/<name>.summary.json. Review the diff by eye
(`git diff --stat tests/golden` and a look at the summaries) before committing: these files are
what the tests hold the planner to, and each must pass `hrsa verify` (a program that verify
rejects, which `hrsa plan` would not write, is still written here so that its diff can be
reviewed, and named on stderr; tests/test_golden.py lists it as a known failure).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).resolve().parent


def main() -> int:
    from hrsa_cam.io import atomic_write_text
    from hrsa_cam.job import load_job
    from hrsa_cam.pipeline import run_job

    status = 0
    for path in sorted((ROOT / "jobs").glob("*.yaml")):
        result = run_job(load_job(path))
        if result.export is None:
            sys.stderr.write(f"{path.name}: not within tolerance, no program\n")
            status = 1
            continue
        atomic_write_text(GOLDEN / f"{path.stem}.ngc", result.export.text)
        atomic_write_text(GOLDEN / f"{path.stem}.summary.json", result.summary_json())
        verdict = "verified" if result.accepted else "REJECTED by verify"
        if result.verification is not None and not result.accepted:
            verdict += f" ({result.verification.first(1)[0]})"
        sys.stderr.write(f"{path.name}: {result.export.summary['blocks']} blocks, {verdict}\n")
    return status


if __name__ == "__main__":
    sys.exit(main())
