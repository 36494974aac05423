"""Speed and success of the exact IK against a scipy baseline, in one process.

Run: ``/tmp/venv/bin/python bench/ik.py`` (``--n 10000 --baseline 200`` are the defaults).

Targets are forward kinematics of uniform random joints within the limits (fixed seed), so
every one is reachable. Success and errors come from an independent ``kinematics.forward`` of
the returned joints. Times are wall-clock, best of ``--repeat`` runs (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from hrsa_cam import ik
from hrsa_cam import kinematics as kin

HALF = np.pi / 2


def targets(n: int, seed: int, dof: int = 6, hold: np.ndarray | None = None) -> np.ndarray:
    q = np.random.default_rng(seed).uniform(-HALF, HALF, size=(n, 6))
    if hold is not None:
        q[:, : 6 - dof] = hold[: 6 - dof]
    return kin.forward(q)


def timed(fn, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def pct(a: np.ndarray) -> str:
    p = np.percentile(a, [50, 99, 99.99, 100])
    return " ".join(f"{x:9.2e}" for x in p)


def false_claims(res: ik.IKResult, T: np.ndarray, task: str, tool=None) -> int:
    """Successes that this script's own FK check rejects (pose/axis tasks)."""
    F = kin.forward(res.q) @ (np.eye(4) if tool is None else tool)
    pos = np.linalg.norm(F[:, :3, 3] - T[:, :3, 3], axis=1)
    if task == "pose":
        ang = Rotation.from_matrix(np.swapaxes(T[:, :3, :3], 1, 2) @ F[:, :3, :3]).magnitude()
    else:
        c = np.clip(np.sum(F[:, :3, 2] * T[:, :3, 2], axis=1), -1, 1)
        ang = np.arccos(c)  # coarse near 0 (1e-8 rad), so judged against 1e-9 + 1e-7
        return int(np.sum(res.success & ((pos > 1e-6) | (ang > 1e-9 + 1e-7))))
    return int(np.sum(res.success & ((pos > 1e-6) | (ang > 1e-9))))


def row(label: str, n: int, seconds: float, res: ik.IKResult, claims: int | None = None) -> None:
    fc = "-" if claims is None else str(claims)
    print(
        f"{label:40s} {n:6d} {n / seconds:10.0f} {100 * res.success.mean():9.3f}%  "
        f"{pct(res.position_error)}  {pct(res.angle_error)} {fc:>6s}"
    )


def header() -> None:
    print(
        f"{'case':40s} {'poses':>6s} {'poses/s':>10s} {'solved':>10s}  "
        f"{'pos_err_mm p50/p99/p99.99/max':>39s}  {'angle_err_rad p50/p99/p99.99/max':>39s} "
        f"{'false':>6s}"
    )


# --------------------------------------------------------------------------- baseline


def _residual(q: np.ndarray, T: np.ndarray) -> np.ndarray:
    F = kin.forward(q)
    rv = Rotation.from_matrix(T[:3, :3] @ F[:3, :3].T).as_rotvec()
    return np.concatenate([T[:3, 3] - F[:3, 3], 100.0 * rv])


def baseline(T: np.ndarray, starts: int, seed: int = 0) -> tuple[float, np.ndarray]:
    """scipy least_squares per pose in joint space, bounded, from fixed then random starts."""
    rng = np.random.default_rng(seed)
    lo, hi = -HALF * np.ones(6), HALF * np.ones(6)
    ok = np.zeros(len(T), bool)
    t = time.perf_counter()
    for i, Ti in enumerate(T):
        x0 = np.array([0.0, 0.3, 0.0, 0.3, 0.0, 0.3])
        for _ in range(starts):
            sol = least_squares(_residual, x0, args=(Ti,), bounds=(lo, hi), xtol=1e-15)
            F = kin.forward(sol.x)
            pos = np.linalg.norm(F[:3, 3] - Ti[:3, 3])
            ang = Rotation.from_matrix(Ti[:3, :3].T @ F[:3, :3]).magnitude()
            if pos <= 1e-6 and ang <= 1e-9:
                ok[i] = True
                break
            x0 = rng.uniform(lo, hi)
    return time.perf_counter() - t, ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--baseline", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--sweep",
        type=int,
        default=0,
        help="also solve this many further batches of 100,000 (6 DoF pose, cold) and count misses",
    )
    a = ap.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# bench/ik.py  numpy {np.__version__}  python {platform.python_version()}  "
        f"cpus {os.cpu_count()}  load average {load:.2f} (the machine is shared)"
    )
    print("# false = successes that an FK check in this script rejects")
    T = targets(a.n, seed=0)
    t0 = time.perf_counter()
    ik.solve(T[:1])  # builds and caches the KD-tree of sampled configurations
    print(
        f"seed table build (once per process and robot): {1e3 * (time.perf_counter() - t0):.0f} ms"
    )
    print()
    header()
    sec, res = timed(lambda: ik.solve(T), a.repeat)
    row("6 DoF pose, cold start, batched", a.n, sec, res, false_claims(res, T, "pose"))
    rate = a.n / sec
    sec_axis, res_axis = timed(lambda: ik.solve(T, task="axis"), a.repeat)
    row(
        "6 DoF axis, cold start, batched",
        a.n,
        sec_axis,
        res_axis,
        false_claims(res_axis, T, "axis"),
    )
    sec_pos, res_pos = timed(lambda: ik.solve(T, task="position"), a.repeat)
    row("6 DoF position, cold start", a.n, sec_pos, res_pos)
    Ta = T.copy()
    Ta[:, :3, 3] += 40.0 * T[:, :3, 2]
    sec_aim, res_aim = timed(lambda: ik.solve(Ta, task="aim"), a.repeat)
    row("6 DoF aim (40 mm ahead), cold", a.n, sec_aim, res_aim)
    hold = np.array([0.4, -0.9, 1.1, 0.6, 0.0, 0.0])
    for dof in (4, 2):
        Td = targets(a.n, seed=dof, dof=dof, hold=hold)
        for task in ("pose", "axis"):
            s, r = timed(
                lambda Td=Td, dof=dof, task=task: ik.solve(Td, dof, hold=hold, task=task), a.repeat
            )
            row(f"{dof} DoF {task}, on its reachable set", a.n, s, r, false_claims(r, Td, task))
        # The 6-DoF targets are off the lower-DoF reachable sets: best fits, never a success.
        s, r = timed(lambda dof=dof: ik.solve(T[:2000], dof, hold=hold), 1)
        row(
            f"{dof} DoF pose, off its set (6-DoF targets)",
            2000,
            s,
            r,
            false_claims(r, T[:2000], "pose"),
        )
    # A path: the batched cold solve above against warm starts along an ordered path.
    t = np.linspace(0, 1, a.n)
    w = np.stack(
        [
            0.8 * np.sin(6 * t),
            0.6 * np.cos(3 * t),
            0.5 - 1.2 * t,
            0.9 * np.sin(5 * t) + 0.1,
            1.2 * np.cos(2 * t),
            0.3 * t - 0.2,
        ],
        axis=1,
    )
    Tp = kin.forward_bending(w)
    s, r = timed(lambda: ik.solve_path(Tp, q_start=kin.from_bending_vector(w[0])), a.repeat)
    row("6 DoF pose, solve_path (warm)", a.n, s, r)
    if a.sweep:
        miss, total, t0 = 0, 0, time.perf_counter()
        for b in range(a.sweep):
            Tb = targets(100_000, seed=1000 + b)
            rb = ik.solve(Tb)
            miss += false_claims(rb, Tb, "pose") + int(np.sum(~rb.success))
            total += len(Tb)
        rate = total / (time.perf_counter() - t0)
        print(f"sweep: {total} cold 6-DoF pose targets, {miss} not solved, {rate:.0f} poses/s")
        rate = a.n / sec
    print()
    nb = min(a.baseline, a.n)
    print(
        f"baseline: scipy.optimize.least_squares per pose on the first {nb} targets, "
        "joint space, bounded; rates extrapolated from that subset"
    )
    print(f"{'case':40s} {'poses':>6s} {'poses/s':>10s} {'solved':>10s} {'ours / baseline':>16s}")
    for starts, label in ((1, "single start"), (10, "multi-start (up to 10)")):
        sb, okb = baseline(T[:nb], starts)
        rb = nb / sb
        name = "least_squares " + label
        print(f"{name:40s} {nb:6d} {rb:10.1f} {100 * okb.mean():9.2f}% {rate / rb:15.0f}x")


if __name__ == "__main__":
    main()
