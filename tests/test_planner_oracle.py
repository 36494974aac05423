"""Issue 11 item 5: the planner against a brute-force search on random poses near keep-outs.

Wherever brute force (64 local solves per pose, the same checks: independent FK within the
tolerances, joint limits, certified body clearance) finds a clear solution, the planner must
serve the pose too, for at least 99.9 % of such poses. The machinery is bench/planner_oracle.py
(which runs the same comparison on more poses and prints both rates).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "planner_oracle", ROOT / "bench" / "planner_oracle.py"
)
assert _spec is not None and _spec.loader is not None
oracle = importlib.util.module_from_spec(_spec)
sys.modules["planner_oracle"] = oracle
_spec.loader.exec_module(oracle)

#: Poses per scene: three scenes, 300 poses in all (about 15 s of CPU).
POSES = 100
REQUIRED = 0.999


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("oracle")
    out = {}
    for name in oracle.SCENES:
        scene = oracle.load_scene(name, tmp)
        poses = oracle.draw_poses(scene, POSES, seed=11)
        out[name] = (scene, poses, oracle.brute_force(scene, poses))
    return out


def test_poses_are_near_the_keep_outs_and_brute_force_finds_most(scenes) -> None:
    for scene, poses, brute in scenes.values():
        d = scene.job.confinement.signed_distance(poses[:, :3, 3]) - 3.0
        assert np.all((d >= oracle.NEAR_MM[0]) & (d <= oracle.NEAR_MM[1]))
        # Every pose came from clear joints; 64 starts find a clear solution for nearly all.
        assert brute.mean() >= 0.9


def _rate(served: np.ndarray, brute: np.ndarray) -> float:
    return float((served & brute).sum() / max(int(brute.sum()), 1))


def test_planner_serves_what_brute_force_finds(scenes) -> None:
    served, feasible = 0, 0
    for scene, poses, brute in scenes.values():
        plan = oracle.planner_served(scene, poses)
        served += int((plan & brute).sum())
        feasible += int(brute.sum())
    print(f"planner served {served} of {feasible} brute-force-feasible poses")
    assert served / feasible >= REQUIRED


def test_redundancy_serves_what_brute_force_finds(scenes) -> None:
    # What hrsa_cam.redundancy.serve_path would give the planner, judged by the same
    # independent checks (oracle.redundancy_served re-checks FK, limits and clearance).
    served, feasible = 0, 0
    for scene, poses, brute in scenes.values():
        red = oracle.redundancy_served(scene, poses)
        served += int((red & brute).sum())
        feasible += int(brute.sum())
    print(f"redundancy.serve_path served {served} of {feasible} brute-force-feasible poses")
    assert served / feasible >= REQUIRED
