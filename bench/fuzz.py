"""Fuzz `hrsa plan` with mutated jobs (tests/fuzzing.py) and print the counts.

Each case runs the CLI's entry point in a child forked from this process (hrsa-cam imported
once), with a per-case timeout (a hang) and an address-space cap (a blow-up shows as an
internal error). A plan that exits 0 with a program is then checked with `hrsa verify --job`
(a program verify rejects is counted apart: issue 15 item 4).

    python bench/fuzz.py                 # 2000 cases, seed 0
    python bench/fuzz.py -n 200 --seed 3 --timeout 60 --show 20
    python bench/fuzz.py --edges         # every number at both ends of its range

Prints: cases, clean errors, ok (exit 0/1), crashes, hangs, wrongly accepted, programs verify
rejected, per family; and the first few failing cases with their label and stderr.
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import resource
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import fuzzing  # noqa: E402  (tests/fuzzing.py)

from hrsa_cam.cli import load_commands, main  # noqa: E402

#: Address-space cap of a case, bytes: a case that needs more is a blow-up.
MEMORY_CAP = 6 * 2**30


def run_case(argv: list[str], folder: Path, timeout_s: float) -> tuple[int | None, str, float]:
    """``hrsa <argv>`` in a forked child: (exit code or None on timeout, stderr, seconds)."""
    err_path = folder / "stderr.txt"
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        code = 3
        try:
            resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))
            fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd, 2)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            sys.argv = ["hrsa", *argv]
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 3
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 3
        finally:
            sys.stderr.flush()
            os._exit(code)
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() - t0 > timeout_s:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return None, err_path.read_text(errors="replace"), time.monotonic() - t0
        time.sleep(0.01)
    code = os.waitstatus_to_exitcode(status)
    return code, err_path.read_text(errors="replace"), time.monotonic() - t0


def main_fuzz() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", "--cases", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=90.0, help="seconds per case")
    ap.add_argument("--show", type=int, default=10, help="failing cases to print")
    ap.add_argument("--no-verify", action="store_true", help="skip verify of programs")
    ap.add_argument(
        "--edges",
        action="store_true",
        help="instead of random cases: every number of every base job at both ends of its range",
    )
    args = ap.parse_args()
    load_commands()
    # Import what the commands import lazily, once, here: each forked case then starts at once
    # (and runs the code as it was when the run began).
    import hrsa_cam.job
    import hrsa_cam.pipeline
    import hrsa_cam.report
    import hrsa_cam.verify  # noqa: F401

    rng = random.Random(args.seed)
    counts: collections.Counter[str] = collections.Counter()
    by_family: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    bad: list[str] = []
    slowest = (0.0, "")
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="hrsa-fuzz-") as tmp:
        folder = Path(tmp)
        fuzzing.write_meshes(folder)
        cases = (
            list(fuzzing.edge_cases())
            if args.edges
            else [fuzzing.mutate(rng) for _ in range(args.cases)]
        )
        for n, case in enumerate(cases):
            (folder / "job.yaml").write_text(case.text)
            out = folder / "out"
            # A fresh folder: a program left by an earlier case (another job name) is not this
            # case's to verify.
            shutil.rmtree(out, ignore_errors=True)
            code, stderr, secs = run_case(
                ["plan", str(folder / "job.yaml"), "-q", "-o", str(out)], folder, args.timeout
            )
            verdict = fuzzing.judge(case, code, stderr)
            if secs > slowest[0]:
                slowest = (secs, f"{case.family}: {case.label}")
            if verdict == "ok" and code == 0 and not args.no_verify:
                programs = sorted(out.glob("*.ngc"))
                vcode, vstderr = 9, "exit 0 without a program"
                if programs:
                    vcode, vstderr, _ = run_case(
                        ["verify", str(programs[0]), "--job", str(folder / "job.yaml")],
                        folder,
                        args.timeout,
                    )
                if vcode != 0:
                    counts["program rejected by verify"] += 1
                    by_family[case.family]["verify-rejected"] += 1
                    bad.append(f"[verify {vcode}] {case.family}: {case.label}: {vstderr[-300:]}")
            counts[verdict] += 1
            by_family[case.family][verdict] += 1
            if verdict in ("crash", "hang", "wrongly accepted"):
                bad.append(f"[{verdict}] {case.family}: {case.label}: {stderr.strip()[-400:]}")
            if (n + 1) % 100 == 0:
                print(f"  {n + 1} cases, {time.monotonic() - t_start:.0f} s", file=sys.stderr)
    total = time.monotonic() - t_start
    what = "range ends" if args.edges else f"seed {args.seed}"
    n_cases = sum(v for k, v in counts.items() if k != "program rejected by verify")
    print(f"cases {n_cases} ({what}), {total:.0f} s")
    for key in ("clean", "ok", "crash", "hang", "wrongly accepted", "program rejected by verify"):
        print(f"  {key:28s} {counts[key]}")
    print(f"  slowest case {slowest[0]:.1f} s ({slowest[1]})")
    print("per family:")
    for fam in sorted(by_family):
        print(f"  {fam:16s} " + ", ".join(f"{k} {v}" for k, v in sorted(by_family[fam].items())))
    for line in bad[: args.show]:
        print(line.replace("\n", " | "))
    return 1 if counts["crash"] or counts["hang"] or counts["wrongly accepted"] else 0


if __name__ == "__main__":
    sys.exit(main_fuzz())
