"""Oracle (issue 11 item 5): does the planner serve every pose a brute-force search can?

Draws random tool poses near keep-outs (a channel between two boxes, a bore the arm leaves
through, a mesh wall beside it), each reachable by construction (the forward kinematics of
random joints inside the limits) with the tip clear of the keep-outs. For each pose:

- the **planner**: ``hrsa_cam.planner.plan_operation`` on a one-point operation (a cut point,
  its own tool path, 6 DoF, the job's tolerances and confinement), point served or not;
- **brute force**: ``STARTS`` (64) local solves from deterministic random joints, each checked
  the same way (independent FK within the tolerances, joint limits, certified body clearance
  ``Confinement.body_clearance``): feasible if any passes;
- **redundancy**: ``hrsa_cam.redundancy.serve_path`` (candidates, pass choice, clearance from
  the null space), as the planner could call it.

Prints, per scene and in all, the brute-force-feasible count and the rate at which the planner
and ``serve_path`` served those poses (issue 11 asks >= 99.9 %).

    python bench/planner_oracle.py --poses 300
    python bench/planner_oracle.py --poses 2000 --scene boxes --json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

#: Local solves per pose in the brute force, and their seed.
STARTS = 64
RNG_SEED = 1109
#: Tip distance band from the keep-outs the poses are drawn in, mm (beyond the tool ball).
NEAR_MM = (1.0, 25.0)
SCENES = ("boxes", "bore", "mesh")

ROBOT_YAML = """robot:
  tool: {type: ball, radius_mm: 3}
  body_radius_mm: 6
confinement:
  clearance_mm: 1
  tip_exempt_mm: 0
  include_part: false
  max_dof: 6
  keep_out:
KEEP
tolerances: {position_mm: 0.01, axis_deg: 0.5, path_mm: 0.05}
feed_mm_s: 5
safe_standoff_mm: 10
operations:
  - name: pose
    type: path
    strategy: 6
    points_mm: [[0, 0, 250], [1, 0, 250]]
    sample_interval_mm: 1
    project: false
    approach: false
    axis: {mode: fixed, direction: [0, 0, 1]}
"""

KEEP_OUTS = {
    # A channel 56 mm wide across x, from z = 60 to 200: the arm threads it or bends above.
    "boxes": """    - {type: box, center_mm: [58, 0, 130], size_mm: [60, 300, 140]}
    - {type: box, center_mm: [-58, 0, 130], size_mm: [60, 300, 140]}""",
    # The arm leaves through a bore of radius 40 mm around its base axis, 0 to 110 mm.
    "bore": """    - {type: bore, p0_mm: [0, 0, -10], p1_mm: [0, 0, 110], radius_mm: 40}""",
    # A mesh slab beside the arm, 30 mm off its base axis.
    "mesh": """    - {type: mesh, mesh: wall.stl, units: mm}""",
}


@dataclass(frozen=True)
class Scene:
    name: str
    job: Any  # hrsa_cam.job.Job


def load_scene(name: str, tmp: Path) -> Scene:
    """The scene's job, written under ``tmp`` (with the wall mesh for ``"mesh"``)."""
    from hrsa_cam.job import load_job

    if name == "mesh":
        wall = trimesh.creation.box(extents=(10.0, 240.0, 220.0))
        wall.apply_translation((35.0, 0.0, 170.0))
        wall.export(tmp / "wall.stl")
    path = tmp / f"{name}.yaml"
    path.write_text(f"version: 1\nname: {name}\n" + ROBOT_YAML.replace("KEEP", KEEP_OUTS[name]))
    return Scene(name, load_job(path))


def draw_poses(scene: Scene, n: int, seed: int) -> np.ndarray:
    """``(n, 4, 4)`` part-coordinate tool poses: FK of random joints whose body is clear,
    tip within :data:`NEAR_MM` of the keep-outs (beyond the tool ball). Each pose is thus
    feasible (the joints it came from are a certificate the searches are not told)."""
    robot, conf = scene.job.robot, scene.job.confinement
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while sum(len(o) for o in out) < n:
        q = rng.uniform(robot.joint_limits[:, 0], robot.joint_limits[:, 1], size=(4096, 6))
        F = robot.tool_pose(q)
        d = conf.signed_distance(F[:, :3, 3]) - 3.0
        near = (d >= NEAR_MM[0]) & (d <= NEAR_MM[1])
        clear = conf.body_clearance(robot, q[near]).clearance >= 0.0
        out.append(F[near][clear])
    return np.concatenate(out)[:n]


def _one_point_toolpath(pose: np.ndarray, axis_tol: float) -> Any:
    from hrsa_cam.kinds import PointKind
    from hrsa_cam.toolpath import ToolPath

    return ToolPath(
        positions=pose[None, :3, 3].copy(),
        axes=pose[None, :3, 2].copy(),
        kinds=np.array([PointKind.CUT], dtype=np.int8),
        passes=np.zeros(1, dtype=np.int32),
        normals=np.zeros((1, 3)),
        touching=np.zeros(1, bool),
        axis_tol=np.array([axis_tol]),
    )


def planner_served(scene: Scene, poses: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: ``plan_operation`` served the pose as a one-point operation."""
    from hrsa_cam.planner import plan_operation

    job = scene.job
    op = job.operations[0]
    tol = job.tolerances_for(op)
    out = np.zeros(len(poses), bool)
    for i, pose in enumerate(poses):
        plan = plan_operation(job, op, toolpath=_one_point_toolpath(pose, tol.axis_rad))
        out[i] = bool(plan.ok[0])
    return out


def _checks(scene: Scene, q: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """The planner's checks, independently: FK tolerances, limits, body clearance."""
    from hrsa_cam.geometry import angle_between

    job = scene.job
    tol = job.tolerances_for(job.operations[0])
    F = job.robot.tool_pose(q)
    pos = np.linalg.norm(F[:, :3, 3] - poses[:, :3, 3], axis=1)
    ang = angle_between(F[:, :3, 2], poses[:, :3, 2])
    ok = (pos <= tol.position_mm) & (ang <= tol.axis_rad) & job.robot.within_limits(q)
    clear = np.full(len(q), -np.inf)
    if np.any(ok):
        clear[ok] = job.confinement.body_clearance(job.robot, q[ok]).clearance
    return ok & (clear >= 0.0)


def brute_force(scene: Scene, poses: np.ndarray, starts: int = STARTS) -> np.ndarray:
    """``(n,)`` bool: one of ``starts`` local solves per pose passes every check."""
    from hrsa_cam import ik

    job = scene.job
    robot = job.robot
    tol = job.tolerances_for(job.operations[0])
    rng = np.random.default_rng(RNG_SEED)
    seeds = rng.uniform(robot.joint_limits[:, 0], robot.joint_limits[:, 1], size=(starts, 6))
    n = len(poses)
    T = np.repeat(robot.to_stage_frame(poses), starts, axis=0)
    res = ik.solve(
        T,
        6,
        lengths=robot.lengths,
        seed=np.tile(seeds, (n, 1)),
        restarts=0,
        task="axis",
        tool=robot.tool,
        joint_limits=robot.joint_limits,
        position_tol=tol.position_mm,
        angle_tol=tol.axis_rad,
    )
    ok = _checks(scene, res.q, np.repeat(poses, starts, axis=0))
    return ok.reshape(n, starts).any(axis=1)


def redundancy_served(scene: Scene, poses: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: :func:`hrsa_cam.redundancy.serve_path` (each pose its own pass) found
    joints that pass the same independent checks."""
    from hrsa_cam.redundancy import serve_path

    job = scene.job
    robot = job.robot
    tol = job.tolerances_for(job.operations[0])
    got = serve_path(
        robot.to_stage_frame(poses),
        6,
        robot,
        job.confinement,
        passes=np.arange(len(poses)),
        position_tol=tol.position_mm,
        angle_tol=tol.axis_rad,
    )
    return got.ok & _checks(scene, got.q, poses)


def run(scene_names: tuple[str, ...], n: int, seed: int) -> dict[str, Any]:
    """Figures per scene and in all (see the module docstring)."""
    out: dict[str, Any] = {}
    tot = np.zeros(4, int)
    with tempfile.TemporaryDirectory() as tmp:
        for name in scene_names:
            scene = load_scene(name, Path(tmp))
            poses = draw_poses(scene, n, seed)
            t0 = time.perf_counter()
            brute = brute_force(scene, poses)
            t1 = time.perf_counter()
            plan = planner_served(scene, poses)
            t2 = time.perf_counter()
            red = redundancy_served(scene, poses)
            t3 = time.perf_counter()
            feas = int(brute.sum())
            row = {
                "poses": len(poses),
                "brute_feasible": feas,
                "planner_served_of_feasible": int((plan & brute).sum()),
                "redundancy_served_of_feasible": int((red & brute).sum()),
                "planner_beyond_brute": int((plan & ~brute).sum()),
                "redundancy_beyond_brute": int((red & ~brute).sum()),
                "brute_s": t1 - t0,
                "planner_s": t2 - t1,
                "redundancy_s": t3 - t2,
            }
            row["planner_rate"] = row["planner_served_of_feasible"] / max(feas, 1)
            row["redundancy_rate"] = row["redundancy_served_of_feasible"] / max(feas, 1)
            out[name] = row
            tot += [
                feas,
                row["planner_served_of_feasible"],
                row["redundancy_served_of_feasible"],
                len(poses),
            ]
    out["all"] = {
        "poses": int(tot[3]),
        "brute_feasible": int(tot[0]),
        "planner_rate": tot[1] / max(tot[0], 1),
        "redundancy_rate": tot[2] / max(tot[0], 1),
    }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=300, help="poses per scene")
    ap.add_argument("--scene", choices=[*SCENES, "all"], default="all")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    names = SCENES if args.scene == "all" else (args.scene,)
    fig = run(names, args.poses, args.seed)
    if args.json:
        print(json.dumps(fig, indent=1))
        return 0
    for name, row in fig.items():
        print(
            f"{name:6s} poses {row['poses']:5d}  brute-force feasible {row['brute_feasible']:5d}"
            f"  planner {100 * row['planner_rate']:6.2f} %"
            f"  redundancy {100 * row['redundancy_rate']:6.2f} %"
        )
        if name != "all":
            print(
                f"       beyond brute force: planner {row['planner_beyond_brute']},"
                f" redundancy {row['redundancy_beyond_brute']};"
                f" time brute {row['brute_s']:.1f} s, planner {row['planner_s']:.1f} s,"
                f" redundancy {row['redundancy_s']:.1f} s"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
