"""Benchmark: body clearance (``Confinement.body_clearance``) per configuration, and its error.

Scenes: closed-form primitives (box, cylinder, bore); flat profiles: straight or nearly straight
arms down a primitive bore, beside a mesh wall, and down the mesh tube of jobs/bore_inspect.yaml
(with its primitive bore); plate_holes.STL from ../shared/meshes (if present); the
blade job (jobs/blade_raster.yaml: its robot, margin, tip exemption and mesh). Configurations
are random within the joint limits, kept where the tip is within 40 mm of the keep-outs.
For each N it prints ms per configuration; on a subset it prints the error of the reported
clearance ``c`` against a dense sampling of the backbone (``n`` points per section, spacing
``h``): the true minimum lies in ``[dense - h/2, dense]``, so ``c - dense`` must lie in
``[-h/2, tol(c)]``, with ``tol = max(0.05 mm, 0.2 % |c|)``.

    python bench/clearance.py                       # N = 1000 and 10000, every scene
    python bench/clearance.py --n 1000 --scene blade
    python bench/clearance.py --impl /path/to/confinement.py   # time another version of the module
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"


def _module(impl: str | None):
    if impl is None:
        from hrsa_cam import confinement

        return confinement
    # Loaded as a sibling of hrsa_cam.confinement so that its relative imports resolve.
    spec = importlib.util.spec_from_file_location("hrsa_cam._bench_confinement", impl)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _dense(conf, robot, q, touching, n: int, reference) -> np.ndarray:
    """Min over ``n`` samples per section of the clearance, by the ``reference`` distance."""
    from hrsa_cam import kinematics as kin

    bb = kin.backbone(q, robot.lengths, n)
    pts = bb.points @ robot.base[:3, :3].T + robot.base[:3, 3]  # (M, 3, n, 3)
    f = reference(pts.reshape(-1, 3)).reshape(pts.shape[:-1])
    f = f - robot.body_radius[:, None] - conf.clearance_mm
    from_tip = np.cumsum(robot.lengths[::-1])[::-1][:, None] - bb.s  # (3, n) arc to the tip
    exempt = touching[:, None, None] & (from_tip[None] < conf.tip_exempt_mm)
    return np.where(exempt, np.inf, f).reshape(len(q), -1).min(axis=1)


def _reference(cm, keep_outs):
    """Signed distance to the keep-outs by an independent route (libigl winding numbers)."""
    import igl

    def ref(p: np.ndarray) -> np.ndarray:
        out = np.full(len(p), np.inf)
        for k in keep_outs:
            if isinstance(k, cm.MeshKeepOut):
                V = np.asarray(k.mesh.vertices, float)
                F = np.asarray(k.mesh.faces, np.int64)
                kind = (
                    igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER
                    if k.signed
                    else igl.SIGNED_DISTANCE_TYPE_UNSIGNED
                )
                d = igl.signed_distance(p, V, F, sign_type=kind)[0]
                out = np.minimum(out, d if k.signed else np.abs(d))
            else:
                out = np.minimum(out, k.signed_distance(p))
        return out

    return ref


def _scenes(cm, which: list[str]):
    from hrsa_cam.robot import Robot

    out = {}
    if "primitives" in which:
        R = np.linalg.qr(np.random.default_rng(8).normal(size=(3, 3)))[0]
        R = R if np.linalg.det(R) > 0 else -R
        keep = (
            cm.Box(center=(40.0, 10.0, 150.0), size=(30, 200, 20), rotation=R),
            cm.Cylinder((-60.0, -100, 120), (-60.0, 100, 220), 8.0),
            cm.Bore((0.0, 0, -20), (0.0, 0, 60), 45.0),
        )
        out["primitives"] = (Robot(), cm.Confinement(keep, clearance_mm=0.3), "any")
    if "bore" in which:
        keep = (cm.Bore((0.0, 0, -10), (0.0, 0, 400), 20.0),)
        out["bore"] = (Robot(), cm.Confinement(keep, clearance_mm=0.5), "straight")
    if "wall" in which:
        import trimesh

        wall = trimesh.creation.box(extents=(40.0, 200.0, 450.0))
        wall.apply_translation((40.0, 0.0, 175.0))  # a face 20 mm beside the straight arm
        out["mesh_wall"] = (Robot(), cm.Confinement((cm.MeshKeepOut(wall),), 0.5), "straight")
    if "bore_mesh" in which:
        from hrsa_cam.job import load_job

        job = load_job(ROOT / "jobs" / "bore_inspect.yaml")  # a mesh tube and a primitive bore
        keep = tuple(
            cm.MeshKeepOut(k.mesh)
            if type(k).__name__ == "MeshKeepOut"
            else cm.Bore(k.p0, k.p1, k.radius)
            for k in job.confinement.keep_outs
        )
        conf = cm.Confinement(keep, clearance_mm=job.confinement.clearance_mm)
        out["bore_mesh"] = (job.robot, conf, "straight")
    if "plate" in which and (MESHES / "plate_holes.STL").is_file():
        import trimesh

        base = np.eye(4)
        base[:3, 3] = (100.0, 150.0, -290.0)
        plate = cm.MeshKeepOut(trimesh.load(MESHES / "plate_holes.STL"))
        out["plate_holes"] = (Robot(base=base), cm.Confinement((plate,), clearance_mm=0.5), "near")
    if "blade" in which:
        from hrsa_cam.job import load_job

        job = load_job(ROOT / "jobs" / "blade_raster.yaml")
        c = job.confinement
        keep = tuple(
            cm.MeshKeepOut(k.mesh) if type(k).__name__ == "MeshKeepOut" else k for k in c.keep_outs
        )
        conf = cm.Confinement(keep, clearance_mm=c.clearance_mm, tip_exempt_mm=c.tip_exempt_mm)
        out["blade"] = (job.robot, conf, "near")
    return out


def _configurations(robot, conf, mode: str, n: int, reference, rng) -> tuple:
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    if mode == "straight":
        q = rng.uniform(lo, hi, (n, 6))
        # Straight (even rows) and nearly straight (odd rows): the clearance profile is flat
        # along the bore.
        q[:, 1::2] *= np.where(np.arange(n) % 2 == 0, 0.0, 0.01)[:, None]
        return q, np.zeros(n, bool)
    if mode == "any":
        return rng.uniform(lo, hi, (n, 6)), np.zeros(n, bool)
    chosen, touch = [], []
    while sum(len(c) for c in chosen) < n:
        q = rng.uniform(lo, hi, (4 * n, 6))
        d = reference(robot.end_effector(q)[:, :3, 3])
        near = np.abs(d) < 40.0
        chosen.append(q[near])
        touch.append(np.abs(d[near]) < 3.0)  # the tool would touch the part here
    return np.concatenate(chosen)[:n], np.concatenate(touch)[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 10_000])
    ap.add_argument(
        "--scene",
        nargs="+",
        default=["primitives", "bore", "wall", "bore_mesh", "plate", "blade"],
    )
    ap.add_argument("--check", type=int, default=40, help="configurations checked densely")
    ap.add_argument("--dense", type=int, default=1001, help="dense samples per section")
    ap.add_argument("--impl", default=None, help="a confinement.py to time instead")
    args = ap.parse_args()

    cm = _module(args.impl)
    print(f"module {cm.__file__}")
    print(f"{'scene':<12} {'N':>6} {'ms/cfg':>8} {'total s':>8} {'min c':>9} "
          f"{'err lo':>9} {'err hi':>9} {'tol':>6} {'bad':>4}")  # fmt: skip
    for name, (robot, conf, mode) in _scenes(cm, args.scene).items():
        reference = _reference(cm, conf.keep_outs)
        conf.body_clearance(robot, np.zeros((2, 6)))  # build any per-mesh acceleration data
        for n in args.n:
            rng = np.random.default_rng(0)
            q, touch = _configurations(robot, conf, mode, n, reference, rng)
            t0 = time.perf_counter()
            res = conf.body_clearance(robot, q, touch)
            dt = time.perf_counter() - t0
            k = min(args.check, n)
            timing = (
                f"{name:<12} {n:>6} {1e3 * dt / n:>8.3f} {dt:>8.2f} {res.clearance.min():>9.3f}"
            )
            if k == 0:  # --check 0: timing only
                print(timing)
                continue
            dense = _dense(conf, robot, q[:k], touch[:k], args.dense, reference)
            h = float(robot.lengths.max()) / (args.dense - 1)
            c = res.clearance[:k]
            err = c - dense
            tol = np.maximum(0.05, 0.002 * np.abs(c))
            bad = int(np.sum((err < -h / 2 - 1e-9) | (err > tol + 1e-9)))
            print(f"{timing} {err.min():>9.4f} {err.max():>9.4f} {tol.max():>6.3f} {bad:>4}")
    print("err = reported - dense minimum on the first --check configurations (mm); it must lie")
    print("in [-h/2, tol] with h the dense spacing; bad counts those outside.")


if __name__ == "__main__":
    main()
