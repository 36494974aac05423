"""Generate the example jobs' meshes, deterministically (same bytes on every run).

Run from anywhere: ``python jobs/make_meshes.py``. Writes binary STL files next to this script:

- ``blade.stl``: a twisted, cambered plate (80 mm span, 50 mm chord, 3 mm thick), watertight.
  Camber 6 mm over the chord, twist +-12 deg over the span: a surface on which the tool axis
  keeps turning, so only 6 DoF can follow it.
- ``bore.stl``: a straight tube, 20 mm bore radius, 30 mm outer radius, 400 mm long, from z = 0.
- ``dome.stl``: a sphere of 80 mm radius (an icosphere) centred at z = 350 mm: the underside
  of a dome overhead, contoured at waterlines.

All in mm, in part coordinates as the jobs use them (each job's ``part.pose`` is identity).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent


def blade() -> trimesh.Trimesh:
    """Twisted cambered plate: a subdivided box, bent and twisted vertex by vertex."""
    span, chord, thick = 80.0, 50.0, 3.0
    m = trimesh.creation.box(extents=(span, chord, thick))
    m = m.subdivide_to_size(max_edge=5.0, max_iter=20)
    v = m.vertices.copy()
    x, y = v[:, 0], v[:, 1]
    # Camber: a parabola over the chord, highest at mid-chord (the blade's underside is concave
    # seen from below, where the arm works).
    v[:, 2] += 6.0 * (1.0 - (2.0 * y / chord) ** 2)
    # Twist about the span axis (x), proportional to span position.
    twist = np.deg2rad(12.0) * (2.0 * x / span)
    c, s = np.cos(twist), np.sin(twist)
    y2 = c * v[:, 1] - s * v[:, 2]
    z2 = s * v[:, 1] + c * v[:, 2]
    v[:, 1], v[:, 2] = y2, z2
    v[:, 2] += 200.0  # the blade hangs 200 mm above the part origin
    out = trimesh.Trimesh(v, m.faces, process=True)
    out.fix_normals()
    return out


def bore() -> trimesh.Trimesh:
    m = trimesh.creation.annulus(r_min=20.0, r_max=30.0, height=400.0, sections=64)
    m.apply_translation([0.0, 0.0, 200.0])
    return m


def dome() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=3, radius=80.0)
    m.apply_translation([0.0, 0.0, 350.0])
    return m


def main() -> None:
    for name, mesh in (("blade", blade()), ("bore", bore()), ("dome", dome())):
        assert mesh.is_watertight, name
        (HERE / f"{name}.stl").write_bytes(mesh.export(file_type="stl"))


if __name__ == "__main__":
    main()
