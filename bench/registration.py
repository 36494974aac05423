"""Benchmark: scan-to-part registration (``hrsa_cam.registration.register``).

A scan of each shared mesh (../shared/meshes; skipped if absent): points sampled on 60 % of the
surface (a half-space cut along a random direction), 0.02 mm noise, 5 % outliers in the
bounding box grown by 10 mm, moved by a random pose of 15 deg and 20 mm. Prints the time of a
100,000-point scan (downsampled to at most 20,000 points) with and without ``--global``, then
over ``--trials`` random poses the share recovered within 0.05 mm (largest vertex
displacement) and 0.05 deg, from the nominal pose (local) and with the global search.

    python bench/registration.py                 # 100,000 points, 10 trials per mesh
    python bench/registration.py --points 1000000 --trials 0
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from hrsa_cam.mesh import load_mesh
from hrsa_cam.registration import register

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"
SHARED = [("plate_holes.STL", 1.0), ("featuretype.STL", 25.4), ("idler_riser.STL", 25.4)]


def random_pose(rng: np.random.Generator, deg: float, mm: float) -> np.ndarray:
    axis, shift = rng.standard_normal(3), rng.standard_normal(3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = mm * shift / np.linalg.norm(shift)
    return T


def scan(mesh: trimesh.Trimesh, pose: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts, _ = trimesh.sample.sample_surface(mesh, int(n / 0.6 / 1.05), seed=seed)
    d = rng.standard_normal(3)
    along = (pts - pts.mean(axis=0)) @ (d / np.linalg.norm(d))
    pts = pts[along <= np.quantile(along, 0.6)]
    pts = pts + rng.normal(0, 0.02, pts.shape)
    lo, hi = mesh.bounds
    pts = np.vstack([pts, rng.uniform(lo - 10, hi + 10, (len(pts) // 19, 3))])
    return pts @ pose[:3, :3].T + pose[:3, 3]


def errors(mesh: trimesh.Trimesh, truth: np.ndarray, found: np.ndarray) -> tuple[float, float]:
    a = mesh.vertices @ truth[:3, :3].T + truth[:3, 3]
    b = mesh.vertices @ found[:3, :3].T + found[:3, 3]
    ang = Rotation.from_matrix(truth[:3, :3].T @ found[:3, :3]).magnitude()
    return float(np.linalg.norm(a - b, axis=1).max()), float(np.degrees(ang))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args()
    for name, scale in SHARED:
        if not (MESHES / name).is_file():
            print(f"{name}: absent, skipped")
            continue
        mesh = load_mesh(MESHES / name, scale=scale)
        rng = np.random.default_rng(0)
        truth = random_pose(rng, 15.0, 20.0)
        pts = scan(mesh, truth, args.points, 1)
        for glob in (False, True):
            t0 = time.perf_counter()
            res = register(mesh, pts, np.eye(4), global_search=glob)
            dt = time.perf_counter() - t0
            pos, ang = errors(mesh, truth, res.pose)
            print(
                f"{name:16s} {len(pts):8d} pts  global={glob!s:5s} {dt:6.2f} s  "
                f"fitted {res.fitted_points} (voxel {res.voxel_mm:.2f} mm)  "
                f"error {pos:.4f} mm {ang:.4f} deg  rms {res.rms_mm:.4f} mm  "
                f"inliers {res.inlier_fraction:.3f}  iterations {res.iterations}"
            )
        for glob in (False, True):
            ok, worst = 0, []
            t0 = time.perf_counter()
            for k in range(args.trials):
                rng = np.random.default_rng(100 + k)
                truth = random_pose(rng, 15.0, 20.0)
                res = register(
                    mesh, scan(mesh, truth, 5000, 200 + k), np.eye(4), global_search=glob
                )
                pos, ang = errors(mesh, truth, res.pose)
                ok += pos < 0.05 and ang < 0.05
                worst.append(pos)
            if args.trials:
                dt = (time.perf_counter() - t0) / args.trials
                print(
                    f"{name:16s} 15 deg / 20 mm, 5000 pts: global={glob!s:5s} "
                    f"recovered {ok}/{args.trials}  ({dt:.2f} s each; median error "
                    f"{np.median(worst):.4f} mm)"
                )


if __name__ == "__main__":
    main()
