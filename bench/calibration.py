"""Benchmark: model calibration (``hrsa_cam.calibration.calibrate``) on synthetic measurements.

The nominal arm: 3 x 100 mm, base turned (5, -10, 20) deg and at (10, -20, -250) mm, a 15 mm tool.
The "true" arm: every parameter perturbed (lengths 0.5 mm, base 1 mm and 0.6 deg, tool 0.5 mm,
bend gains 3 %, direction offsets 1.1 deg, one standard deviation each). Measured tips carry
0.02 mm noise and 3 % of the rows an outlier of 2-4 mm. For each set of poses (random, or
planned by ``plan_poses``) it prints the tip rms before and after, the hold-out rms, the largest
|error / std| over the parameters (in the calibration's gauge), whether the outliers were all
found, the time, and the worst miss of IK on the calibrated (and on the nominal) model checked
by the true model's FK on 20 reachable tool poses.

    python bench/calibration.py
    python bench/calibration.py --trials 5
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from hrsa_cam import calibration as cal
from hrsa_cam import ik
from hrsa_cam.robot import Robot, tool_frame

PERTURB = np.array([0.5] * 3 + [1.0] * 3 + [0.01] * 3 + [0.5] * 3 + [0.03] * 3 + [0.02] * 3)


def nominal() -> Robot:
    base = np.eye(4)
    base[:3, :3] = Rotation.from_euler("xyz", [5, -10, 20], degrees=True).as_matrix()
    base[:3, 3] = [10, -20, -250]
    return Robot(base=base, tool=tool_frame([0, 0, 15], [0, 0, 1]))


def canonical(p: np.ndarray) -> np.ndarray:
    """The same arm with the base roll about its own z moved into the offsets (the gauge)."""
    R = Rotation.from_rotvec(p[6:9])
    _, _, z, w = R.as_quat()
    twist = 2 * math.atan2(z, w)
    Rz = Rotation.from_rotvec([0, 0, twist])
    out = p.copy()
    out[6:9] = (R * Rz.inv()).as_rotvec()
    out[9:12] = Rz.as_matrix() @ p[9:12]
    out[15:18] += twist
    return out


def ik_miss(robot: Robot, true_robot: Robot, targets: np.ndarray) -> float:
    sol = ik.solve(
        robot.ee_targets(targets) @ robot.tool,
        6,
        task="axis",
        lengths=robot.lengths,
        tool=robot.tool,
        joint_limits=robot.joint_limits,
    )
    tips = true_robot.commanded_tool_pose(robot.commanded_joints(sol.q))[:, :3, 3]
    return float(np.linalg.norm(tips - targets[:, :3, 3], axis=1).max())


def trial(n: int, planned: bool, seed: int) -> str:
    nom = nominal()
    rng = np.random.default_rng(seed)
    truth = cal.robot_params(nom) + rng.standard_normal(18) * PERTURB
    true_robot = cal.robot_from_params(truth, nom)
    q = cal.plan_poses(nom, n, seed=seed)[0] if planned else rng.uniform(-1.35, 1.35, (n, 6))
    tip, _ = cal.predict(truth, nom, q)
    tip = tip + rng.normal(0, 0.02, tip.shape)
    bad = rng.choice(n, max(1, round(0.03 * n)), replace=False)
    kick = rng.standard_normal((len(bad), 3))
    tip[bad] += kick / np.linalg.norm(kick, axis=1)[:, None] * rng.uniform(2, 4, (len(bad), 1))
    t0 = time.perf_counter()
    res = cal.calibrate(nom, cal.Measurements.from_arrays(q, tip))
    dt = time.perf_counter() - t0
    fitted = np.isfinite(res.std)
    z = np.abs(res.params - canonical(truth))[fitted] / res.std[fitted]
    found = set(res.outliers) == set((bad + 1).tolist())
    q_goal = rng.uniform(-1.0, 1.0, (20, 6))
    q_goal[:, 1::2] += 0.2 * np.sign(q_goal[:, 1::2])
    targets = true_robot.commanded_tool_pose(q_goal)
    hold = "   n/a" if res.holdout_rms_mm is None else f"{res.holdout_rms_mm:.4f}"
    return (
        f"{n:4d} {'planned' if planned else 'random ':7s} rms {res.rms_before_mm:7.3f} -> "
        f"{res.rms_after_mm:.4f} mm  hold-out {hold} mm  max|z| {z.max():4.2f}  "
        f"outliers {'all found' if found else 'MISSED'}  unidentifiable {len(res.unidentifiable)}"
        f"  {dt:5.2f} s  IK miss calibrated {ik_miss(res.robot, true_robot, targets):.4f} mm, "
        f"nominal {ik_miss(nom, true_robot, targets):.3f} mm"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2)
    args = ap.parse_args()
    print("noise rms of a 3-D tip error: 0.0346 mm")
    for n in (30, 60, 150):
        for planned in (False, True):
            for k in range(args.trials):
                print(trial(n, planned, 10 * n + k))


if __name__ == "__main__":
    main()
