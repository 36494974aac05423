"""Speed of the forward model and the Jacobian.

Run: python bench/kinematics.py [--fk 1000000] [--jac 100000]
Prints the best of 3 wall-clock runs and the time per configuration.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from hrsa_cam import kinematics as kin


def best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fk", type=int, default=1_000_000)
    ap.add_argument("--jac", type=int, default=100_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (args.fk, 6))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, numpy {np.__version__}")
    print(f"{'what':34s} {'n':>9s} {'total s':>9s} {'us each':>9s}")
    rows = [
        ("forward", args.fk, lambda: kin.forward(q)),
        ("forward_bending", args.fk, lambda: kin.forward_bending(q)),
        ("jacobian exact", args.jac, lambda: kin.jacobian(q[: args.jac])),
        (
            "jacobian paper (Eqs. 40-51)",
            args.jac,
            lambda: kin.jacobian(q[: args.jac], method="paper"),
        ),
        ("bending_jacobian", args.jac, lambda: kin.bending_jacobian(q[: args.jac])),
    ]
    for name, n, fn in rows:
        t = best_of(fn)
        print(f"{name:34s} {n:9d} {t:9.3f} {1e6 * t / n:9.3f}")


if __name__ == "__main__":
    main()
