"""Issue 9's meshes of our own: deterministic parts and jobs that each build one mechanism by
which the motion between tool-path points goes wrong.

Every builder returns a :class:`SceneJob` (a name, a part mesh or None, the job's YAML text);
``SceneJob.write(dir)`` writes ``<name>.stl`` and ``<name>.yaml`` there and returns the job's
path. The arm stands at the part origin pointing up (+z, base ``rpy 0``); its straight tip is
at z = 300 mm, so the parts hang overhead between z = 270 and 305 and are worked from below
(``ray_direction: [0, 0, 1]``).

- :func:`groove`: a concave channel of radius 2 mm in an underside, cut with a 3 mm ball: the
  normal offset ``surface + r n`` of a surface curved tighter than the ball puts the ball
  centre 1 mm from the channel (at its bottom: 2 mm closer than the radius).
- :func:`roof`: an underside creased by 30 deg (two planes 15 deg from horizontal), raster
  across the crease with lead and tilt: the axis jumps at the crease.
- :func:`qb_limit`: a tube wall where section 3 alone, at ``qb3 = 90`` deg (its limit),
  reaches: a pass whose IK points all sit on the limit.
- :func:`sphere_cap`: a 3 mm sphere worked with a 0.5 mm ball on a 0.44 mm raster: the axis
  turns up to 70 deg across 3 mm, and neighbouring points are solved on different branches.
- :func:`wall_behind`: a ceiling worked with a tilted axis, and a thin rib that the
  backbone crosses 7 mm behind the ball centre, inside the legacy 15 mm tip exemption.
- :func:`branch_limit`: a straight line in free space (the paper's Fig. 8 line, longer) with
  joint limits that cut the solutions into branches: the one the pass starts on ends
  (``qb2`` reaches its -88 deg limit) before the line does, and the one that goes on to the end
  does not reach back to the start (``qd2 <= 45``, ``qd3 <= 36`` deg): two neighbouring points
  have solutions only on different branches, and the pass must be split.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

__all__ = [
    "ALL",
    "SceneJob",
    "branch_limit",
    "groove",
    "heightfield_slab",
    "qb_limit",
    "roof",
    "sphere_cap",
    "wall_behind",
]

L = np.array([100.0, 100.0, 100.0])


@dataclass(frozen=True)
class SceneJob:
    """A test part and its job. ``mesh`` is None for a free-space job."""

    name: str
    mesh: trimesh.Trimesh | None
    yaml: str

    def write(self, directory: str | Path) -> Path:
        """Write ``<name>.stl`` (if any) and ``<name>.yaml`` into ``directory``; the job path."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        if self.mesh is not None:
            data = self.mesh.export(file_type="stl")
            assert isinstance(data, bytes)
            (d / f"{self.name}.stl").write_bytes(data)
        job = d / f"{self.name}.yaml"
        job.write_text(self.yaml)
        return job


def heightfield_slab(
    xs: np.ndarray, ys: np.ndarray, underside: np.ndarray, top: float
) -> trimesh.Trimesh:
    """A watertight slab over the grid ``xs x ys`` (mm): flat top at ``top``, underside
    ``underside[i, j]`` at ``(xs[i], ys[j])`` (below ``top``), vertical side walls; faces
    outward."""
    nx, ny = len(xs), len(ys)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    bottom = np.stack([X, Y, underside], axis=-1).reshape(-1, 3)
    upper = np.stack([X, Y, np.full_like(X, top)], axis=-1).reshape(-1, 3)
    V = np.concatenate([bottom, upper])
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
    F = [quads[:, [0, 2, 1]], quads[:, [0, 3, 2]]]  # underside faces down
    off = nx * ny
    F += [quads[:, [0, 1, 2]] + off, quads[:, [0, 2, 3]] + off]  # top faces up
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    r0, r1 = ring, np.roll(ring, -1)
    F += [np.stack([r0, r1, r1 + off], 1), np.stack([r0, r1 + off, r0 + off], 1)]
    mesh = trimesh.Trimesh(V, np.concatenate(F), process=True)
    trimesh.repair.fix_normals(mesh)
    assert mesh.is_watertight and mesh.volume > 0
    return mesh


def _job(name: str, body: str, part: bool = True) -> str:
    head = f"version: 1\nname: {name}\n"
    if part:
        head += f"part:\n  mesh: {name}.stl\n  units: mm\n"
    return head + body


def groove(channel_radius: float = 2.0, ball_radius: float = 3.0) -> SceneJob:
    """A channel of ``channel_radius`` along y in an underside at z = 285, raster across it."""
    z0 = 285.0
    xs = np.unique(np.concatenate([np.linspace(-20, 20, 41), np.linspace(-2, 2, 81)]))
    ys = np.linspace(-20, 20, 21)
    rise = np.sqrt(np.maximum(channel_radius**2 - xs**2, 0.0))
    under = np.broadcast_to((z0 + rise)[:, None], (len(xs), len(ys)))
    mesh = heightfield_slab(xs, ys, under, z0 + 15)
    body = f"""robot:
  tool: {{type: ball, radius_mm: {ball_radius}}}
  body_radius_mm: 2
confinement: {{clearance_mm: 0.5, tip_exempt_mm: 15}}
tolerances: {{position_mm: 0.01, axis_deg: 0.5, path_mm: 0.05}}
feed_mm_s: 5
safe_standoff_mm: 5
operations:
  - name: across_channel
    type: raster
    region: {{center_mm: [0, 0, 250], size_mm: [2, 4], ray_direction: [0, 0, 1]}}
    stepover_mm: 2
    sample_interval_mm: 0.5
    axis: {{mode: normal}}
"""
    return SceneJob("groove", mesh, _job("groove", body))


def roof(crease_deg: float = 30.0) -> SceneJob:
    """An underside ``z = 285 - |x| tan(crease / 2)``: two planes meeting in a ridge along y,
    concave from below, their normals ``crease_deg`` apart; raster across the ridge with 10 deg
    lead and 5 deg tilt."""
    xs = np.linspace(-20, 20, 41)  # includes x = 0, the crease
    ys = np.linspace(-20, 20, 21)
    under = 285.0 - np.abs(xs)[:, None] * math.tan(math.radians(crease_deg / 2)) + 0 * ys
    mesh = heightfield_slab(xs, ys, under, 300.0)
    body = """robot:
  tool: {type: ball, radius_mm: 2}
  body_radius_mm: 4
confinement: {clearance_mm: 0.5, tip_exempt_mm: 15}
tolerances: {position_mm: 0.01, axis_deg: 0.5, path_mm: 0.05}
feed_mm_s: 5
safe_standoff_mm: 10
operations:
  - name: across_crease
    type: raster
    region: {center_mm: [0, 0, 250], size_mm: [16, 4], ray_direction: [0, 0, 1]}
    stepover_mm: 2
    sample_interval_mm: 1.5
    axis: {mode: normal, lead_deg: 10, tilt_deg: 5}
"""
    return SceneJob("roof", mesh, _job("roof", body))


def qb_limit(ball_radius: float = 2.0) -> SceneJob:
    """A sector of a tube wall around the arm, placed where section 3 alone, bent to its limit
    ``qb3 = 90`` deg, reaches it (the workspace in closed form): with sections 1-2 straight the
    tip of a quarter-turned 100 mm section lies on the circle of radius ``200 / pi`` at height
    ``200 + 200 / pi``, its axis horizontal and radial. The wall's inner face is ``ball_radius``
    beyond that circle; one raster pass along it: every IK point sits at ``qb3 = +-90`` deg.
    """
    rho = 200.0 / math.pi
    h = 200.0 + rho
    phi = np.radians(np.linspace(-40, 40, 33))
    zs = np.linspace(h - 40, h + 40, 17)
    slab = heightfield_slab(phi, zs, np.full((33, 17), rho + ball_radius), rho + ball_radius + 5)
    f, z, r = slab.vertices.T
    mesh = trimesh.Trimesh(np.stack([r * np.cos(f), r * np.sin(f), z], 1), slab.faces)
    trimesh.repair.fix_normals(mesh)
    assert mesh.is_watertight and mesh.volume > 0
    body = f"""robot:
  tool: {{type: ball, radius_mm: {ball_radius}}}
  body_radius_mm: 1.5
confinement: {{clearance_mm: 0.2, tip_exempt_mm: 15}}
tolerances: {{position_mm: 0.01, axis_deg: 0.5, path_mm: 0.05}}
feed_mm_s: 5
safe_standoff_mm: 2
operations:
  - name: at_the_limit
    type: raster
    region: {{center_mm: [0, 0, {h:.6f}], size_mm: [40, 1], ray_direction: [1, 0, 0]}}
    stepover_mm: 2
    sample_interval_mm: 2
    axis: {{mode: normal}}
"""
    return SceneJob("qb_limit", mesh, _job("qb_limit", body))


def sphere_cap(radius: float = 3.0) -> SceneJob:
    """A sphere of ``radius`` with its lowest point at z = 270, a 0.5 mm ball on a 0.44 mm
    raster over its lower cap. (Measured with today's planner: the bending vector steps by up
    to 238 deg per mm of tip between neighbouring cut points, against a median of 24: a
    branch change.)"""
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    mesh.apply_translation([0.0, 0.0, 270.0 + radius])
    body = """robot:
  tool: {type: ball, radius_mm: 0.5}
  body_radius_mm: 1
confinement: {clearance_mm: 0.2, tip_exempt_mm: 5}
tolerances: {position_mm: 0.01, axis_deg: 0.5, path_mm: 0.02}
feed_mm_s: 2
safe_standoff_mm: 5
operations:
  - name: cap
    type: raster
    region: {center_mm: [0, 0, 250], size_mm: [3.5, 3.5], ray_direction: [0, 0, 1]}
    stepover_mm: 0.44
    sample_interval_mm: 0.44
    axis: {mode: normal}
"""
    return SceneJob("sphere_cap", mesh, _job("sphere_cap", body))


def wall_behind(behind_mm: float = 7.0, tilt_deg: float = 30.0) -> SceneJob:
    """A ceiling (underside z = 280) worked with a 3 mm ball whose axis is held ``tilt_deg``
    from the vertical toward +x, and a 0.6 x 1 mm rib along y that the backbone crosses
    ``behind_mm`` behind the ball centre at the middle point of each pass (x = 3.5): inside
    the legacy 15 mm tip exemption, yet far from any contact point. The rays (x = 0.5, 3.5,
    6.5) pass beside the rib, and at the passes' ends (approach, retract) the backbone passes
    2.7 mm from it (body radius 1, clearance 0.2)."""
    xs, ys = np.linspace(-30, 30, 13), np.linspace(-30, 30, 13)
    ceiling = heightfield_slab(xs, ys, np.full((13, 13), 280.0), 290.0)
    tilt = math.radians(tilt_deg)
    z = 277.0 - behind_mm * math.cos(tilt)
    T = np.eye(4)
    T[:3, 3] = (3.5 - behind_mm * math.sin(tilt), 0.0, z)
    plate = trimesh.creation.box(extents=(0.6, 60.0, 1.0), transform=T)
    mesh = trimesh.util.concatenate([ceiling, plate])
    assert isinstance(mesh, trimesh.Trimesh)
    body = f"""robot:
  tool: {{type: ball, radius_mm: 3}}
  body_radius_mm: 1
confinement: {{clearance_mm: 0.2, tip_exempt_mm: 15}}
tolerances: {{position_mm: 0.01, axis_deg: 0.5, path_mm: 0.05}}
feed_mm_s: 5
safe_standoff_mm: 2
operations:
  - name: ceiling
    type: raster
    region: {{center_mm: [3.5, 0, 250], size_mm: [6, 4], ray_direction: [0, 0, 1]}}
    stepover_mm: 2
    sample_interval_mm: 3
    axis: {{mode: fixed, direction: [{math.sin(tilt):.9f}, 0, {math.cos(tilt):.9f}]}}
"""
    return SceneJob("wall_behind", mesh, _job("wall_behind", body))


def branch_limit(end_x_mm: float = 140.8399) -> SceneJob:
    """A 25 mm line along -x from the tip of ``q = (0.3, 68.6, -1.2, -61.3, 23.8, 61.0)`` deg
    (a point of the Fig. 8 line, its tool axis fixed), started on that branch (``hold_deg``),
    1 mm apart, no approach (the line is the motion), in joint limits ``qd2 <= 45``,
    ``qb2 >= -88``, ``qd3 <= 36`` deg. Measured: the starting branch (``qb2`` from -61 deg
    down) reaches ``x ~ 148.4`` mm; the branch that reaches the end (``qd2 ~ -32``) does not
    reach back past it; the path solve jumps between them there."""
    body = f"""robot:
  lengths_mm: [100, 100, 100]
  tool: {{type: flat}}
  body_radius_mm: 6
  joint_limits_deg: [[-90, 90], [-90, 90], [-90, 45], [-88, 90], [-90, 36], [-90, 90]]
tolerances: {{position_mm: 0.01, axis_deg: 0.05, path_mm: 0.05}}
operations:
  - name: line
    type: path
    strategy: 6
    hold_deg: [0.3, 68.6, -1.2, -61.3, 23.8, 61.0]
    points_mm:
      - [165.8399, 23.8075, 228.2040]
      - [{end_x_mm}, 23.8075, 228.2040]
    sample_interval_mm: 1
    project: false
    approach: false
    axis: {{mode: fixed, direction: [0.8500, 0.3741, 0.3708]}}
"""
    return SceneJob("branch_limit", None, _job("branch_limit", body, part=False))


ALL = {f.__name__: f for f in (groove, roof, qb_limit, sphere_cap, wall_behind, branch_limit)}
