"""Table II of the paper, reproduced: the paper's Jacobian (Eqs. 40-51) against

1. the derivative of the literal model with each radius r held constant (what Table II compared
   against; complex-step, exact to rounding), and
2. the exact derivative of the inextensible model (arc length S fixed, r = S/qb).

Run: python bench/table2.py [--n 10000]
Prints, per joint column, the mean, median (of the per-configuration max) and max absolute
difference of the linear rows (mm/rad)
over random configurations in the limits, and the max over the angular rows.
"""

from __future__ import annotations

import argparse

import numpy as np

from hrsa_cam import kinematics as kin
from hrsa_cam.constants import JOINT_NAMES


def main() -> None:
    ap = argparse.ArgumentParser(description="Table II reproduced")
    ap.add_argument("--n", type=int, default=10_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (args.n, 6))
    Jp = kin.jacobian(q, method="paper")
    Jr = kin.jacobian(q, method="fixed_radius")
    Je = kin.jacobian(q, method="exact")
    print(f"{args.n} random configurations in [-pi/2, pi/2]^6, S = 100 mm")
    head = ("column", "vs fixed-r mean", "max", "vs exact median", "mean", "max")
    print("{:8s} {:>16s} {:>10s} {:>16s} {:>10s} {:>10s}".format(*head))
    for j, name in enumerate(JOINT_NAMES):
        d_r = np.abs(Jp[:, :3, j] - Jr[:, :3, j])
        d_e = np.abs(Jp[:, :3, j] - Je[:, :3, j])
        med = np.median(d_e.max(axis=1))
        print(
            f"{name:8s} {d_r.mean():16.3e} {d_r.max():10.3e} {med:16.3e} {d_e.mean():10.3e}"
            f" {d_e.max():10.3e}"
        )
    print(f"angular rows, max |paper - exact|: {np.abs(Jp[:, 3:] - Je[:, 3:]).max():.3e} rad/rad")
    print("Near a straight section (middle section bend qb2), |J_v| of the qb2 column, mm/rad:")
    base = np.array([0.2, 0.4, 0.1, 0.0, -0.5, 0.6])
    for qb in (1e-1, 1e-3, 1e-6, 0.0):
        x = base.copy()
        x[3] = qb
        p = np.linalg.norm(kin.jacobian(x, method="paper")[:3, 3])
        e = np.linalg.norm(kin.jacobian(x)[:3, 3])
        print(f"  qb2 = {qb:7.0e}: paper {p:12.4e}   exact {e:10.4f}")


if __name__ == "__main__":
    main()
