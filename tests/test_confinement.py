"""Keep-out distances and body clearance against closed forms and independent meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from hrsa_cam import kinematics as kin
from hrsa_cam.confinement import (
    CLEARANCE_REL_TOL,
    CLEARANCE_TOL_MM,
    TAIL_SPACING_MM,
    Bore,
    Box,
    Confinement,
    Cylinder,
    MeshKeepOut,
)
from hrsa_cam.exceptions import InputError, MeshError, ShapeError
from hrsa_cam.robot import Robot

MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"
TOL = 0.05  # mm: the promised bound on (reported - true) body clearance near zero
REL = 0.002  # and relative to |clearance| far from the keep-outs


def tol(c):
    return np.maximum(TOL, REL * np.abs(c))


def test_promised_tolerance():
    assert CLEARANCE_TOL_MM <= TOL and CLEARANCE_REL_TOL <= REL


def rotation(seed: int) -> np.ndarray:
    """A fixed, generic proper rotation."""
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def pose(seed: int, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation(seed)
    T[:3, 3] = shift
    return T


def apply(T: np.ndarray, p) -> np.ndarray:
    return np.asarray(p, float) @ T[:3, :3].T + T[:3, 3]


# --------------------------------------------------------------------------- primitives


def test_box_closed_form_values():
    T = pose(1, (5.0, -7.0, 11.0))
    box = Box(center=T[:3, 3], size=(2.0, 4.0, 6.0), rotation=T[:3, :3])
    local = [(10, 0, 0), (2, 3, 4), (0, 0, 0), (0.5, 0, 0), (0, -1.5, 2.9), (0, 0, -3)]
    expected = [9.0, np.sqrt(3.0), -1.0, -0.5, -0.1, 0.0]
    np.testing.assert_allclose(box.signed_distance(apply(T, local)), expected, atol=1e-12)


def test_box_from_bounds_and_batch_shape():
    box = Box.from_bounds((0, 0, 0), (2, 4, 6))
    d = box.signed_distance(np.zeros((2, 5, 3)))
    assert d.shape == (2, 5)
    np.testing.assert_allclose(d, 0.0)
    assert box.signed_distance([1, 2, 10]) == pytest.approx(4.0)


def test_cylinder_closed_form_values():
    T = pose(2, (1.0, 2.0, 3.0))
    cyl = Cylinder(apply(T, (0, 0, 0)), apply(T, (0, 0, 10)), 2.0)
    local = [(0, 0, 15), (5, 0, 5), (0, 0, 5), (0, 0.3, 9.5), (4, 0, 14), (0, 3, -1)]
    expected = [5.0, 3.0, -2.0, -0.5, np.hypot(2, 4), np.hypot(1, 1)]
    np.testing.assert_allclose(cyl.signed_distance(apply(T, local)), expected, atol=1e-12)


def test_bore_closed_form_values():
    T = pose(3, (-4.0, 0.0, 9.0))
    bore = Bore(apply(T, (0, 0, 0)), apply(T, (0, 0, 100)), 10.0)
    local = [(3, 0, 50), (0, 12, 50), (12, 0, 0.5), (5, 0, -3), (20, 0, -3), (0, 0, -50)]
    local += [(0, 0, 130), (30, 0, 60)]
    expected = [7.0, -2.0, -0.5, np.hypot(5, 3), 3.0, np.hypot(10, 50), np.hypot(10, 30), -20.0]
    np.testing.assert_allclose(bore.signed_distance(apply(T, local)), expected, atol=1e-12)


def test_from_axis_constructors():
    c = Cylinder.from_axis((0, 0, 0), (0, 0, 5), 10.0, 1.0)
    np.testing.assert_allclose(c.p1, (0, 0, 10))
    b = Bore.from_axis((1, 0, 0), (2, 0, 0), 3.0, 1.0)
    np.testing.assert_allclose(b.p1, (4, 0, 0))


def test_mesh_box_agrees_with_box_primitive():
    T = pose(4, (10.0, 20.0, -5.0))
    size = np.array([30.0, 12.0, 8.0])
    box = Box.from_pose(T, size)
    mesh = MeshKeepOut(trimesh.creation.box(extents=size, transform=T))
    assert mesh.signed
    rng = np.random.default_rng(0)
    p = apply(T, rng.uniform(-1, 1, (400, 3)) * (size / 2 + 10))
    exact = box.signed_distance(p)
    assert (exact < 0).sum() > 20  # some points inside
    np.testing.assert_allclose(mesh.signed_distance(p), exact, atol=1e-9)
    lo, hi = mesh.distance_bounds(p)
    assert np.all(lo <= exact + 1e-9) and np.all(exact <= hi + 1e-9)


def test_cylinder_and_bore_agree_with_polygonal_meshes():
    n = 128
    R = 10.0
    sag = R * (1 - np.cos(np.pi / n)) + 1e-9  # Hausdorff distance of the inscribed polygon
    T = pose(5, (3.0, -2.0, 40.0))
    p0, p1 = apply(T, (0, 0, 0)), apply(T, (0, 0, 100))
    rng = np.random.default_rng(1)
    local = np.column_stack([rng.uniform(-2 * R, 2 * R, (500, 2)), rng.uniform(-30, 130, 500)])
    p = apply(T, local)
    cyl = trimesh.creation.cylinder(radius=R, segment=[p0, p1], sections=n)
    np.testing.assert_allclose(
        MeshKeepOut(cyl).signed_distance(p), Cylinder(p0, p1, R).signed_distance(p), atol=sag
    )
    # A bore is an annulus whose outer wall is far away (it reaches to infinity).
    ann = trimesh.creation.annulus(r_min=R, r_max=20 * R, segment=[p0, p1], sections=n)
    np.testing.assert_allclose(
        MeshKeepOut(ann).signed_distance(p), Bore(p0, p1, R).signed_distance(p), atol=sag
    )


def test_open_mesh_is_unsigned():
    box = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    open_box = trimesh.Trimesh(box.vertices, box.faces[2:], process=False)
    ko = MeshKeepOut(open_box)
    assert not ko.signed
    d = ko.signed_distance([[0, 0, 0], [0, 0, 20]])
    assert np.all(d > 0)
    assert d[0] == pytest.approx(5.0)


@pytest.mark.skipif(not MESHES.is_dir(), reason="shared meshes absent")
def test_real_mesh_matches_trimesh_signed_distance():
    mesh = trimesh.load(MESHES / "idler_riser.STL")
    mesh.apply_scale(25.4)
    ko = MeshKeepOut(mesh)
    assert ko.signed
    rng = np.random.default_rng(2)
    lo, hi = mesh.bounds
    p = rng.uniform(lo - 15, hi + 15, (1500, 3))
    ref = -trimesh.proximity.signed_distance(mesh, p)  # trimesh: positive inside
    d = ko.signed_distance(p)
    np.testing.assert_allclose(d, ref, atol=1e-9)
    blo, bhi = ko.distance_bounds(p)
    assert np.all(blo <= d + 1e-9) and np.all(d <= bhi + 1e-9)


def test_confinement_is_min_and_inf_when_empty():
    a, b = Box.from_bounds((0, 0, 0), (1, 1, 1)), Box.from_bounds((5, 0, 0), (6, 1, 1))
    conf = Confinement((a, b))
    p = np.array([[3.0, 0.5, 0.5], [-1.0, 0.5, 0.5]])
    np.testing.assert_allclose(conf.signed_distance(p), [2.0, 1.0])
    assert np.all(np.isinf(Confinement().signed_distance(p)))
    res = Confinement().body_clearance(Robot(), np.zeros((2, 6)))
    assert np.all(np.isinf(res.clearance)) and np.all(res.section == -1)


# --------------------------------------------------------------------------- body clearance


@pytest.mark.parametrize("seed", [0, 7])
def test_straight_arm_along_bore_axis_is_exact(seed):
    base = pose(seed, (10.0, -20.0, 30.0)) if seed else np.eye(4)
    robot = Robot(base=base)
    R, c = 20.0, 0.5
    bore = Bore(apply(base, (0, 0, -10)), apply(base, (0, 0, 400)), R)
    res = Confinement((bore,), clearance_mm=c).body_clearance(robot, np.zeros((3, 6)))
    np.testing.assert_allclose(res.clearance, R - 6.0 - c, atol=1e-12)
    assert res.clear.all()


def _pole_case(theta, phi_frac, d0, outside, base):
    """A circle arc of three equal bends and a pole perpendicular to its plane.

    With qd = 0 and qb = theta in every section the backbone is one arc of radius r = S/theta
    about C = (r, 0, 0), from angle 0 to 3 theta; its points are C + r (-cos a, 0, sin a). A pole
    along y through P = C + (r +- d0)(-cos phi, 0, sin phi), phi inside the arc, is exactly d0
    from the arc (nearest at angle phi).
    """
    S = 100.0
    r = S / theta
    phi = phi_frac * 3 * theta
    rp = r + d0 if outside else r - d0
    P = np.array([r - rp * np.cos(phi), 0.0, rp * np.sin(phi)])
    pole = Cylinder(apply(base, P - [0, 150, 0]), apply(base, P + np.array([0, 150, 0])), 2.0)
    q = np.array([0.0, theta] * 3)
    return pole, q


@settings(max_examples=25, deadline=None)
@given(
    theta=st.floats(0.15, 0.9),
    phi_frac=st.floats(0.03, 0.97),
    d0=st.floats(9.0, 30.0),
    outside=st.booleans(),
    c=st.floats(0.0, 2.0),
    seed=st.integers(0, 50),
)
def test_arc_near_pole_within_tolerance_of_closed_form(theta, phi_frac, d0, outside, c, seed):
    base = pose(seed, (seed * 3.0, -seed, 2.0 * seed))
    pole, q = _pole_case(theta, phi_frac, d0, outside, base)
    res = Confinement((pole,), clearance_mm=c).body_clearance(Robot(base=base), q[None])
    true = d0 - 2.0 - 6.0 - c
    assert true - 1e-9 <= res.clearance[0] <= true + TOL
    # The worst point is where the pole is nearest: at the pole's angle on the arc.
    assert pole.signed_distance(res.point[0]) - 6.0 - c == pytest.approx(res.clearance[0])


def _dense_truth(conf: Confinement, robot: Robot, q: np.ndarray, n: int = 2001) -> np.ndarray:
    """Min over a dense sampling; within half the spacing (Lipschitz) above the true min."""
    bb = kin.backbone(q, robot.lengths, n)
    pts = bb.points @ robot.base[:3, :3].T + robot.base[:3, 3]
    f = conf.signed_distance(pts) - robot.body_radius[:, None] - conf.clearance_mm
    return f.reshape(len(q), -1).min(axis=1)


def _scene(shift=(0.0, 0.0, 0.0)):
    shift = np.asarray(shift, float)
    return (
        Box(center=np.array([40.0, 10.0, 150.0]) + shift, size=(30, 200, 20), rotation=rotation(8)),
        Cylinder(np.array([-60.0, -100, 120]) + shift, np.array([-60.0, 100, 220]) + shift, 8.0),
        Bore(np.array([0.0, 0, -20]) + shift, np.array([0.0, 0, 60]) + shift, 45.0),
    )


def test_random_configurations_match_dense_sampling():
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (40, 6)) * np.tile([1, 0.6], 3)
    robot = Robot()
    conf = Confinement(_scene(), clearance_mm=0.3)
    res = conf.body_clearance(robot, q)
    dense = _dense_truth(conf, robot, q)
    spacing = 100.0 / 2000
    assert np.all(res.clearance >= dense - spacing / 2 - 1e-9)
    assert np.all(res.clearance <= dense + tol(res.clearance))
    assert res.tolerance_mm == pytest.approx(float(tol(res.clearance).max()))


@pytest.mark.skipif(not MESHES.is_dir(), reason="shared meshes absent")
def test_real_mesh_clearance_matches_dense_sampling():
    plate = trimesh.load(MESHES / "plate_holes.STL")
    # Arm base under the plate's middle, reaching up towards it.
    base = np.eye(4)
    base[:3, 3] = (100.0, 150.0, -290.0)
    robot = Robot(base=base)
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (4, 6)) * np.tile([1, 0.3], 3)
    conf = Confinement((MeshKeepOut(plate),), clearance_mm=0.5)
    res = conf.body_clearance(robot, q)
    dense = _dense_truth(conf, robot, q, n=801)
    spacing = 100.0 / 800
    assert np.all(res.clearance >= dense - spacing / 2 - 1e-9)
    assert np.all(res.clearance <= dense + tol(res.clearance))


@settings(max_examples=15, deadline=None)
@given(
    q=st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
    shift=st.lists(st.floats(-500, 500), min_size=3, max_size=3),
)
def test_translation_invariance(q, shift):
    q = np.array(q)[None]
    a = Confinement(_scene()).body_clearance(Robot(), q)
    T = np.eye(4)
    T[:3, 3] = shift
    b = Confinement(_scene(shift)).body_clearance(Robot(base=T), q)
    assert abs(a.clearance[0] - b.clearance[0]) <= tol(a.clearance[0]) + 1e-9


@settings(max_examples=15, deadline=None)
@given(
    q=st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
    c1=st.floats(0.0, 5.0),
    dc=st.floats(0.0, 5.0),
)
def test_monotonic_in_clearance_margin(q, c1, dc):
    q = np.array(q)[None]
    a = Confinement(_scene(), clearance_mm=c1).body_clearance(Robot(), q).clearance[0]
    b = Confinement(_scene(), clearance_mm=c1 + dc).body_clearance(Robot(), q).clearance[0]
    assert b <= a + 1e-9
    assert abs((a - b) - dc) <= max(tol(a), tol(b)) + 1e-9


def test_mesh_box_and_box_primitive_give_same_body_clearance():
    T = pose(9, (30.0, 0.0, 200.0))
    size = np.array([40.0, 60.0, 25.0])
    rng = np.random.default_rng(5)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (30, 6)) * np.tile([1, 0.5], 3)
    a = Confinement((Box.from_pose(T, size),)).body_clearance(Robot(), q)
    mesh = trimesh.creation.box(extents=size, transform=T)
    b = Confinement((MeshKeepOut(mesh),)).body_clearance(Robot(), q)
    assert np.all(np.abs(a.clearance - b.clearance) <= tol(a.clearance) + 1e-9)


def test_straight_arm_through_mesh_box_and_mesh_ring():
    # Through a watertight box z in [100, 200], |x|, |y| <= 50: deepest at z = 150, 50 mm in.
    box = trimesh.creation.box(extents=(100.0, 100.0, 100.0))
    box.apply_translation((0.0, 0.0, 150.0))
    res = Confinement((MeshKeepOut(box),)).body_clearance(Robot(), np.zeros((2, 6)))
    np.testing.assert_allclose(res.clearance, -50.0 - 6.0, atol=tol(56.0))
    assert np.all(res.clearance >= -56.0 - 1e-9)
    # Down the hole of a ring: outside the solid although surrounded by it; the polygon's
    # inner wall is at the apothem R cos(pi / n) from the axis.
    n, R = 64, 20.0
    ring = trimesh.creation.annulus(r_min=R, r_max=60.0, segment=[(0, 0, 100.0), (0, 0, 200.0)],
                                    sections=n)  # fmt: skip
    ko = MeshKeepOut(ring)
    assert ko.signed
    res = Confinement((ko,), clearance_mm=1.0).body_clearance(Robot(), np.zeros((2, 6)))
    true = R * np.cos(np.pi / n) - 6.0 - 1.0
    assert np.all((res.clearance >= true - 1e-9) & (res.clearance <= true + TOL))


# --------------------------------------------------------------------------- tip exemption


def test_tip_exemption_closed_form():
    # Straight arm along z to z = 300; a wide box from z = 295 up holds the last 5 mm.
    box = Box(center=(0.0, 0.0, 345.0), size=(200.0, 200.0, 100.0))
    conf = Confinement((box,), tip_exempt_mm=20.0)
    res = conf.body_clearance(Robot(), np.zeros((2, 6)), touching=[True, False])
    # Exempt: the nearest permitted point is 20 mm back, at z = 280: 15 mm below the box.
    np.testing.assert_allclose(res.clearance, [15.0 - 6.0, -5.0 - 6.0], atol=1e-12)
    np.testing.assert_allclose(res.point[0], [0, 0, 280.0], atol=1e-12)
    assert list(res.section) == [2, 2]


def test_tip_exemption_boundary_in_middle_section_and_whole_arm():
    box = Box(center=(0.0, 0.0, 200.0), size=(200.0, 200.0, 100.0))  # z in [150, 250]
    q = np.zeros((2, 6))
    res = Confinement((box,), tip_exempt_mm=180.0).body_clearance(Robot(), q, [True, False])
    # Boundary at z = 120, in the middle of section 2 (index 1).
    np.testing.assert_allclose(res.clearance, [30.0 - 6.0, -50.0 - 6.0], atol=1e-12)
    assert res.section[0] == 1
    res = Confinement((box,), tip_exempt_mm=300.0).body_clearance(Robot(), q, [True, False])
    assert np.isinf(res.clearance[0]) and res.section[0] == -1
    assert res.clearance[1] == pytest.approx(-56.0)


def test_bent_tip_exemption_against_dense_sampling():
    # A bent arm whose tip dips into a box; exempt the last 37 mm (boundary between samples).
    rng = np.random.default_rng(6)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (10, 6)) * np.tile([1, 0.5], 3)
    robot = Robot()
    tips = robot.end_effector(q)[:, :3, 3]
    boxes = tuple(Box(center=t + np.array([0, 0, 8.0]), size=(60.0, 60.0, 30.0)) for t in tips[:1])
    conf = Confinement(boxes, tip_exempt_mm=37.0)
    res = conf.body_clearance(robot, q[:1], touching=[True])
    n = 3001  # dense samples; keep those at least 37 mm from the tip
    bb = kin.backbone(q[:1], robot.lengths, n)
    from_tip = (np.array([200.0, 100.0, 0.0])[:, None] + 100.0 - bb.s)[None]
    f = conf.signed_distance(bb.points) - 6.0
    dense = np.where(from_tip >= 37.0, f, np.inf).min()
    assert dense - 100.0 / (n - 1) / 2 - 1e-9 <= res.clearance[0] <= dense + tol(dense)


# --------------------------------------------------------------------------- bad input


def test_bad_input_raises_input_errors():
    with pytest.raises(InputError, match=r"box\.size"):
        Box(center=(0, 0, 0), size=(1, -1, 1))
    with pytest.raises(InputError, match="rotation"):
        Box(center=(0, 0, 0), size=(1, 1, 1), rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="coincide"):
        Cylinder((0, 0, 0), (0, 0, 0), 1.0)
    with pytest.raises(InputError, match=r"bore\.radius"):
        Bore((0, 0, 0), (0, 0, 1), 0.0)
    with pytest.raises(InputError, match=r"keep_outs\[0\]"):
        Confinement(("box",))
    with pytest.raises(InputError, match="clearance_mm"):
        Confinement((), clearance_mm=-1.0)
    with pytest.raises(MeshError):
        MeshKeepOut(trimesh.Trimesh())
    conf = Confinement((Box.from_bounds((0, 0, 0), (1, 1, 1)),))
    with pytest.raises(ShapeError):
        conf.body_clearance(Robot(), np.zeros(6))
    with pytest.raises(ShapeError, match="touching"):
        conf.body_clearance(Robot(), np.zeros((2, 6)), touching=[True])
    with pytest.raises(InputError, match="points"):
        conf.signed_distance([[np.nan, 0, 0]])
    assert issubclass(InputError, ValueError)


# --------------------------------------------------------------------------- fast paths


REAL_MESHES = [("plate_holes.STL", 1.0), ("featuretype.STL", 25.4), ("idler_riser.STL", 25.4)]


def _parity_inside(mesh: trimesh.Trimesh, p: np.ndarray, rays: int = 5) -> np.ndarray:
    """Inside by the majority of ray-parity counts along ``rays`` fixed generic directions.

    trimesh's own ``contains`` picks its rays at random and, on featuretype.STL, a few points
    change side from one call to the next; a majority of fixed directions does not.
    """
    votes = np.zeros(len(p), int)
    for d in np.random.default_rng(14).normal(size=(rays, 3)):
        d = np.broadcast_to(d / np.linalg.norm(d), p.shape)
        _, ray, _ = mesh.ray.intersects_location(p, d, multiple_hits=True)
        votes += np.bincount(ray, minlength=len(p)) % 2
    return votes > rays // 2


@pytest.mark.skipif(not MESHES.is_dir(), reason="shared meshes absent")
@pytest.mark.parametrize(("name", "scale"), REAL_MESHES)
def test_every_real_mesh_matches_trimesh_distances_and_sides(name, scale):
    # libigl's tree against trimesh's closest points, its winding number against ray parity
    # (around the part) and against the side of a surface point's own face (near the surface).
    mesh = trimesh.load(MESHES / name)
    mesh.apply_scale(scale)
    ko = MeshKeepOut(mesh)
    assert ko.signed
    rng = np.random.default_rng(11)
    lo, hi = mesh.bounds
    far = rng.uniform(lo - 20, hi + 20, (500, 3))
    surf, face = trimesh.sample.sample_surface(mesh, 300, seed=12)
    step = rng.choice([-1.0, 1.0], 300) * rng.uniform(0.01, 0.5, 300)
    near = surf + mesh.face_normals[face] * step[:, None]
    p = np.vstack([far, near])
    d = ko.signed_distance(p)
    unsigned = trimesh.proximity.closest_point(mesh, p)[1]
    np.testing.assert_allclose(np.abs(d), unsigned, atol=1e-9)
    inside = _parity_inside(mesh, far)
    assert np.array_equal(d[:500] < 0, inside)
    assert 5 < inside.sum() < 495
    # Where the sampled point is the closest, the side is that of its face's normal.
    own = np.abs(unsigned[500:] - np.abs(step)) < 1e-9
    assert own.sum() > 200
    assert np.array_equal(np.sign(d[500:][own]), np.sign(step[own]))


def test_inverted_and_inconsistently_wound_meshes_keep_their_sides():
    box = Box.from_bounds((-5.0, -10.0, -15.0), (5.0, 10.0, 15.0))
    mesh = trimesh.creation.box(extents=(10.0, 20.0, 30.0))
    inverted = mesh.copy()
    inverted.invert()  # every face turned: negative volume, winding number -1 inside
    flipped = np.vstack([mesh.faces[:1, ::-1], mesh.faces[1:]])  # one face turned
    mixed = trimesh.Trimesh(mesh.vertices, flipped, process=False)
    assert mixed.is_watertight and not mixed.is_winding_consistent
    p = np.random.default_rng(13).uniform(-20.0, 20.0, (600, 3))
    exact = box.signed_distance(p)
    for m in (mesh, inverted, mixed):
        np.testing.assert_allclose(MeshKeepOut(m).signed_distance(p), exact, atol=1e-9)


def _bore_along(p0: np.ndarray, p1: np.ndarray, radius: float) -> Bore:
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    return Bore(p0 - 10.0 * axis, p1 + 10.0 * axis, radius)


@settings(max_examples=25, deadline=None)
@given(
    theta=st.floats(0.05, 0.5),
    qd=st.floats(-np.pi, np.pi),
    c=st.floats(0.0, 2.0),
    seed=st.integers(0, 50),
)
def test_bent_arc_down_bore_along_its_chord_closed_form(theta, qd, c, seed):
    # Three equal bends in one plane make one circle arc of radius r = 100 / theta through the
    # bore's axis at both ends; farthest from the axis, by the arc's sagitta, at its middle.
    # Equal distances at the ends of an interval hide that bulge: only the sagitta term of the
    # bore bound (or fine splitting) finds it.
    base = pose(seed, (seed * 2.0, -seed, 3.0 * seed))
    robot = Robot(base=base)
    q = np.array([qd, theta] * 3)[None]
    tip = robot.end_effector(q)[0, :3, 3]
    r = 100.0 / theta
    sag = r * (1 - np.cos(1.5 * theta))
    R = 6.0 + c + sag + 5.0
    res = Confinement((_bore_along(base[:3, 3], tip, R),), clearance_mm=c).body_clearance(robot, q)
    true = R - sag - 6.0 - c
    assert true - 1e-9 <= res.clearance[0] <= true + TOL
    assert res.section[0] == 1  # the middle of the arc is in the middle section


@pytest.mark.parametrize("offset", [0.0, 3.0, 11.5])
def test_straight_arm_parallel_to_bore_axis_off_centre(offset):
    base = pose(21, (5.0, 6.0, 7.0))
    robot = Robot(base=base)
    R, c = 20.0, 0.5
    start = apply(base, (offset, 0.0, -30.0))
    bore = Bore(start, apply(base, (offset, 0.0, 250.0)), R)
    q = np.zeros((4, 6))
    q[:, 0::2] = np.random.default_rng(22).uniform(-1.5, 1.5, (4, 3))  # any direction, no bend
    res = Confinement((bore,), clearance_mm=c).body_clearance(robot, q)
    # The bore ends at 250 mm: the last 50 mm of arm are beyond it and unconstrained.
    np.testing.assert_allclose(res.clearance, R - offset - 6.0 - c, atol=1e-9)


def test_bore_with_obstacles_matches_dense_sampling():
    # Nearly straight arms down a bore that a box and a mesh reach into: the bore's arc bound
    # and the other keep-outs' Lipschitz bounds are combined per keep-out.
    bore = Bore((0.0, 0.0, -20.0), (0.0, 0.0, 400.0), 40.0)
    box = Box(center=(30.0, 0.0, 150.0), size=(20.0, 20.0, 40.0), rotation=rotation(23))
    ring = trimesh.creation.box(extents=(15.0, 15.0, 15.0))
    ring.apply_translation((-28.0, 10.0, 240.0))
    conf = Confinement((bore, box, MeshKeepOut(ring)), clearance_mm=0.4)
    rng = np.random.default_rng(24)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (30, 6)) * np.tile([1.0, 0.15], 3)
    q[:10, 1::2] = 0.0
    res = conf.body_clearance(Robot(), q)
    dense = _dense_truth(conf, Robot(), q)
    spacing = 100.0 / 2000
    assert np.all(res.clearance >= dense - spacing / 2 - 1e-9)
    assert np.all(res.clearance <= dense + tol(res.clearance))
    assert res.clearance.min() < 0 < res.clearance.max()


def planar_arc(theta: float, qd: float, seed: int):
    """A one-plane arm (every section bent ``theta`` in direction ``qd``) on a random base.

    Returns the robot, ``q (1, 6)``, the middle of the arm's chord, the unit chord direction
    ``along``, the unit direction ``side`` the arc bulges to (any perpendicular when
    straight), and the sagitta of the whole arc over its chord, mm.
    """
    base = pose(seed, (seed * 1.0, 2.0 * seed, -seed))
    robot = Robot(base=base)
    q = np.array([qd, theta] * 3)[None]
    bb = kin.backbone(q, robot.lengths, 3)
    start, mid = apply(base, bb.points[0, 0, 0]), apply(base, bb.points[0, 1, 1])
    end = apply(base, bb.points[0, 2, 2])
    along = (end - start) / np.linalg.norm(end - start)
    sag = 100.0 / theta * (1 - np.cos(1.5 * theta)) if theta > 0 else 0.0
    side = rotation(seed)[:, 0] if theta == 0 else mid - (start + end) / 2
    side = side - (side @ along) * along
    return robot, q, (start + end) / 2, along, side / np.linalg.norm(side), sag


@settings(max_examples=25, deadline=None)
@given(
    theta=st.one_of(st.just(0.0), st.floats(0.01, 0.5)),
    qd=st.floats(-np.pi, np.pi),
    gap=st.floats(0.5, 30.0),
    seed=st.integers(0, 50),
)
def test_bent_arc_beside_box_face_parallel_to_its_chord_closed_form(theta, qd, gap, seed):
    # A box face parallel to the chord of a one-plane arc, on the side it bulges to: nearest
    # at the arc's middle, by gap - sagitta. Straight (theta = 0): a flat profile all along.
    robot, q, chord_mid, along, side, sag = planar_arc(theta, qd, seed)
    third = np.cross(side, along)
    R = np.column_stack([side, along, third])
    centre = chord_mid + (gap + sag + 500.0) * side
    box = Box(center=centre, size=(1000.0, 1000.0, 1000.0), rotation=R)
    res = Confinement((box,), clearance_mm=0.5).body_clearance(robot, q)
    true = gap - 6.0 - 0.5
    assert true - 1e-9 <= res.clearance[0] <= true + TOL


def _dense_segment_distance(p1, q1, p2, q2, n=301):
    s = np.linspace(0.0, 1.0, n)
    a = p1 + s[:, None] * (q1 - p1)
    b = p2 + s[:, None] * (q2 - p2)
    return np.linalg.norm(a[:, None] - b[None], axis=-1).min()


@settings(max_examples=30, deadline=None)
@given(
    pts=st.lists(st.floats(-10, 10), min_size=12, max_size=12),
    kind=st.sampled_from(["generic", "parallel", "point"]),
)
def test_segment_segment_distance_against_dense_sampling(pts, kind):
    from hrsa_cam.confinement import _segment_segment_distance

    p1, q1, p2, q2 = np.array(pts).reshape(4, 3)
    if kind == "parallel":
        q2 = p2 + 0.7 * (q1 - p1)
    elif kind == "point":
        q2 = p2.copy()
    d = _segment_segment_distance(p1[None], q1[None], p2[None], q2[None])[0]
    dense = _dense_segment_distance(p1, q1, p2, q2)
    step = (np.linalg.norm(q1 - p1) + np.linalg.norm(q2 - p2)) / 300
    assert dense - step - 1e-9 <= d <= dense + 1e-9


def test_mesh_segment_distance_is_a_tight_lower_bound():
    # Segments around, into and through a sphere mesh: the bound never exceeds the distance of
    # densely sampled segment points (trimesh's closest points) and is within the spacing of it.
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    ko = MeshKeepOut(sphere)
    rng = np.random.default_rng(31)
    a = rng.uniform(-25.0, 25.0, (120, 3))
    b = a + rng.normal(size=(120, 3)) * 12.0
    a[:20] *= (12.0 / np.linalg.norm(a[:20], axis=1) + 1.0)[:, None]  # outside the sphere
    b[:20] = -a[:20]  # through the middle: crossing the surface twice
    reach = np.full(120, 30.0)
    reach[-40:] = 2.0  # only whether they come within 2 mm
    lb = ko._segment_distance(a, b, reach)
    assert not np.isnan(lb).any()
    n = 401
    s = np.linspace(0.0, 1.0, n)
    pts = (a[:, None] + s[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    dense = trimesh.proximity.closest_point(sphere, pts)[1].reshape(120, n).min(axis=1)
    spacing = np.linalg.norm(b - a, axis=1) / (n - 1)
    assert np.all(lb <= dense + 1e-9)
    assert np.all(lb >= np.minimum(dense - spacing / 2, reach) - 1e-9)
    assert np.all(lb[:20] == 0.0)
    capped = dense > reach + spacing
    assert capped[-40:].sum() > 10 and np.all(lb[capped] == reach[capped])


@settings(max_examples=20, deadline=None)
@given(
    theta=st.one_of(st.just(0.0), st.floats(0.01, 0.5)),
    qd=st.floats(-np.pi, np.pi),
    gap=st.floats(0.5, 30.0),
    seed=st.integers(0, 50),
)
def test_arc_beside_mesh_wall_parallel_to_its_chord_closed_form(theta, qd, gap, seed):
    # The box-face case with the wall as a mesh: straight arms are the flat profile that the
    # chord distance (minus the sagitta) settles; bent ones bulge towards the wall.
    robot, q, chord_mid, along, side, sag = planar_arc(theta, qd, seed)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([side, along, np.cross(side, along)])
    T[:3, 3] = chord_mid + (gap + sag + 30.0) * side
    wall = trimesh.creation.box(extents=(60.0, 1000.0, 1000.0), transform=T)
    res = Confinement((MeshKeepOut(wall),), clearance_mm=0.5).body_clearance(robot, q)
    true = gap - 6.0 - 0.5
    assert true - 1e-9 <= res.clearance[0] <= true + TOL


# --------------------------------------------------------------------------- contact model


def _slab(z0: float, z1: float, half: float = 50.0) -> trimesh.Trimesh:
    T = np.eye(4)
    T[2, 3] = (z0 + z1) / 2
    return trimesh.creation.box(extents=(2 * half, 2 * half, z1 - z0), transform=T)


def _contact(part: trimesh.Trimesh, *extra, tip_exempt: float = 15.0) -> Confinement:
    # A job's confinement for a 3 mm ball: the part is the touched keep-out.
    kos = (MeshKeepOut(part), *extra)
    return Confinement(kos, tip_exempt_mm=tip_exempt, contact_reach_mm=3.0 + 1.0, touched=(0,))


def test_contact_exempts_only_the_body_at_the_contact():
    # Straight arm up to the ball centre at z = 300; the ball (r = 3) touches the part's face
    # z = 303 at C = (0, 0, 303). Every backbone point's closest part point is C, so the last
    # min(15, reach 4 + body 6) = 10 mm are exempt; 10 mm back the body clears by 3 + 10 - 6.
    conf = _contact(_slab(303.0, 320.0))
    res = conf.body_clearance(Robot(), np.zeros((2, 6)), touching=[True, False])
    assert conf.exempt_arc_mm(Robot()) == 10.0
    assert 7.0 <= res.clearance[0] <= 7.0 + TOL
    np.testing.assert_allclose(res.clearance[1], 3.0 - 6.0, atol=1e-9)  # not touching


def test_backbone_through_a_plate_behind_the_contact_is_a_collision():
    # The same contact, and a 1 mm plate (z in [296, 297], part of the same part mesh) that
    # the backbone crosses 3.5 mm behind the ball centre. The legacy exemption (the last 15 mm
    # of arc, from everything) called this clear; the plate's closest points are 6 mm and more
    # from the contact, beyond its reach (4 mm): the body is 0.5 mm + 6 mm inside the plate.
    part = trimesh.util.concatenate([_slab(303.0, 320.0), _slab(296.0, 297.0)])
    q = np.zeros((1, 6))
    legacy = Confinement((MeshKeepOut(part),), tip_exempt_mm=15.0)
    assert legacy.body_clearance(Robot(), q, touching=[True]).clearance[0] > 0  # the old bug
    res = _contact(part).body_clearance(Robot(), q, touching=[True])
    assert -6.5 <= res.clearance[0] <= -6.5 + TAIL_SPACING_MM / 2 + 1e-9
    assert 296.0 <= res.point[0, 2] <= 297.0


def test_other_keep_outs_are_never_exempt_at_the_contact():
    # A fixture box 2 mm beside the body's end (x from 8): the body (radius 6) clears it by 2
    # even where the part is exempt; 1 mm nearer, by 1.
    for gap in (2.0, 1.0):
        fixture = Box.from_bounds((6.0 + gap, -10.0, 295.0), (20.0, 10.0, 302.0))
        res = _contact(_slab(303.0, 320.0), fixture).body_clearance(
            Robot(), np.zeros((1, 6)), touching=[True]
        )
        assert gap <= res.clearance[0] <= gap + TOL


# --------------------------------------------------------------------------- lazy queries


def _bumpy_part() -> trimesh.Trimesh:
    """A closed, curved part below the arm's reach: an icosphere squashed into a dome."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    m.apply_scale((1.0, 0.7, 0.3))
    m.apply_translation((10.0, -5.0, 290.0))
    return m


def test_distance_floor_is_a_lower_bound_and_unbounded_in_the_box():
    mesh = MeshKeepOut(_bumpy_part())
    rng = np.random.default_rng(11)
    p = rng.uniform(-120.0, 120.0, (4000, 3)) + np.array([10.0, -5.0, 290.0])
    floor = mesh.distance_floor(p)
    exact = np.abs(mesh.signed_distance(p))
    lo, hi = mesh.mesh.bounds
    in_box = np.all((p >= lo) & (p <= hi), axis=1)
    assert np.all(np.isneginf(floor[in_box]))
    assert np.all(floor[~in_box] >= 0.0)
    assert np.all(floor[~in_box] < exact[~in_box])  # strictly: the box is grown


def test_sides_outside_the_box_need_no_winding_number(monkeypatch):
    mesh = MeshKeepOut(_bumpy_part())
    rng = np.random.default_rng(12)
    lo, hi = mesh.mesh.bounds
    p = rng.uniform(lo - 30.0, hi + 30.0, (3000, 3))
    sides = mesh.sides(p)
    in_box = np.all((p >= lo) & (p <= hi), axis=1)
    # The side of every point agrees with trimesh's own containment test (ray parity) ...
    np.testing.assert_array_equal(sides < 0, mesh.mesh.contains(p))
    # ... and points beyond the box never reach the winding number.
    import igl

    def refuse(*_a, **_k):
        raise AssertionError("winding number called for points outside the box")

    monkeypatch.setattr(igl, "winding_number", refuse)
    assert np.all(mesh.sides(p[~in_box]) == 1.0)


@pytest.mark.parametrize("touching", [False, True])
def test_lazy_grid_equals_the_exhaustive_search(monkeypatch, touching):
    # body_clearance skips the exact queries a bound proves useless (MeshKeepOut.distance_floor);
    # with the bound disabled every grid sample is queried. The two searches agree bit for bit:
    # same clearance, section and worst point.
    part = _bumpy_part()
    fixture = Box(center=(-70.0, 40.0, 240.0), size=(20.0, 20.0, 80.0))
    # A mesh block beside the straight arm's middle, between two grid samples (33 mm apart):
    # the minimum lies between them, where only refinement finds it.
    block = trimesh.creation.box(extents=(22.5, 20.0, 10.0))
    block.apply_translation((18.75, 0.0, 150.0))
    conf = Confinement(
        (
            MeshKeepOut(part),
            fixture,
            MeshKeepOut(_slab(330.0, 340.0, half=200.0)),
            MeshKeepOut(block),
        ),
        clearance_mm=0.5,
        tip_exempt_mm=15.0,
        contact_reach_mm=4.0,
        touched=(0,),
    )
    rng = np.random.default_rng(13)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (300, 6)) * np.tile([1, 0.5], 3)
    q[:3] = 0.0
    touch = np.full(len(q), touching) & (rng.random(len(q)) < 0.7)
    robot = Robot()
    lazy = conf.body_clearance(robot, q, touch)
    monkeypatch.setattr(MeshKeepOut, "distance_floor", lambda self, p: np.full(len(p), -np.inf))
    full = conf.body_clearance(robot, q, touch)
    np.testing.assert_array_equal(lazy.clearance, full.clearance)
    np.testing.assert_array_equal(lazy.section, full.section)
    np.testing.assert_array_equal(lazy.point, full.point)
    assert lazy.tolerance_mm == full.tolerance_mm
    assert np.isfinite(lazy.clearance).all() and (lazy.clearance < 50).any()


def _refine_scene() -> Confinement:
    """Meshes (the dome, a block beside the arm's middle) and primitives (a box, a bore around
    the base, a cylinder) for the refinement tests."""
    block = trimesh.creation.box(extents=(22.5, 20.0, 10.0))
    block.apply_translation((18.75, 0.0, 150.0))
    return Confinement(
        (
            MeshKeepOut(_bumpy_part()),
            Box(center=(-70.0, 40.0, 240.0), size=(20.0, 20.0, 80.0)),
            MeshKeepOut(block),
            Bore(np.array([0.0, 0, -20]), np.array([0.0, 0, 60]), 45.0),
            Cylinder(np.array([-60.0, -100, 120]), np.array([-60.0, 100, 220]), 8.0),
        ),
        clearance_mm=0.5,
        tip_exempt_mm=15.0,
        contact_reach_mm=4.0,
        touched=(0,),
    )


def test_refinement_lipschitz_floor_is_below_the_exact_values():
    # The bound the refinement skips points by (confinement._ClearanceSearch.refine): at arc
    # length s of an interval [sa, sb] of a section every keep-out's clearance is at least
    # max(fa - (s - sa), fb - (sb - s)). Checked against the exact values at random points of
    # random intervals, keep-out by keep-out; it is tight (equal) somewhere only by chance.
    from hrsa_cam.confinement import _ClearanceSearch

    conf, robot = _refine_scene(), Robot()
    rng = np.random.default_rng(21)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (400, 6)) * np.tile([1, 0.5], 3)
    search = _ClearanceSearch(conf, robot, q, np.zeros(len(q), bool))
    m = 4000
    cfg, sec = rng.integers(0, len(q), m), rng.integers(0, 3, m)
    sa = rng.uniform(0.0, 100.0, m)
    sb = np.minimum(sa + rng.uniform(0.0, 40.0, m), 100.0)
    s = sa + rng.uniform(0.0, 1.0, m) * (sb - sa)
    fa, fb, fs = (search.values(search.locate(cfg, sec, x), sec).f for x in (sa, sb, s))
    lb = np.maximum(fa - (s - sa)[:, None], fb - (sb - s)[:, None])
    assert np.all(lb <= fs + 1e-12)
    assert np.min(fs - lb) < 1e-3  # the test sees where the bound is close


@pytest.mark.parametrize("touching", [False, True])
def test_refinement_skip_equals_evaluating_every_point(monkeypatch, touching):
    # The refinement leaves out the exact values that its Lipschitz bound proves useless; with
    # nothing left out the search is the same, bit for bit: clearance, section and point.
    from hrsa_cam import confinement

    conf, robot = _refine_scene(), Robot()
    rng = np.random.default_rng(22)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (300, 6)) * np.tile([1, 0.5], 3)
    q[:3] = 0.0
    touch = np.full(len(q), touching) & (rng.random(len(q)) < 0.7)
    real = confinement._ClearanceSearch._needless
    skipped = []

    def counted(self, iv, new_s, lb):
        out = real(self, iv, new_s, lb)
        skipped.append(int(out.sum()))
        return out

    monkeypatch.setattr(confinement._ClearanceSearch, "_needless", counted)
    lazy = conf.body_clearance(robot, q, touch)
    assert sum(skipped) > 100  # the skip is exercised
    monkeypatch.setattr(
        confinement._ClearanceSearch,
        "_needless",
        lambda self, iv, new_s, lb: np.zeros(new_s.shape, bool),
    )
    full = conf.body_clearance(robot, q, touch)
    np.testing.assert_array_equal(lazy.clearance, full.clearance)
    np.testing.assert_array_equal(lazy.section, full.section)
    np.testing.assert_array_equal(lazy.point, full.point)
    assert lazy.tolerance_mm == full.tolerance_mm


def test_tail_reuses_the_boundary_and_end_queries_bit_for_bit(monkeypatch):
    # The contact tail's grid starts at the exemption boundary (queried, its side tested, by
    # the grid) and ends at the arm's end (queried for the contact point): those queries are
    # taken, not made again. The same search, bit for bit, as querying every tail sample;
    # straight arms end inside the dome, so the reused sides include insides.
    from hrsa_cam import confinement

    conf, robot = _refine_scene(), Robot()
    rng = np.random.default_rng(23)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (200, 6)) * np.tile([1, 0.3], 3)
    q[:20] = 0.0
    q[20:40] = rng.normal(0.0, 0.02, (20, 6))
    touch = rng.random(len(q)) < 0.8
    real = confinement._ClearanceSearch._tail_known
    reused = []

    def counted(self, pts, k, at_end, end):
        out = real(self, pts, k, at_end, end)
        reused.append(
            {j: (int(np.isfinite(d).sum()), int((v == -1).sum())) for j, (d, _, v) in out.items()}
        )
        return out

    real_values = confinement._ClearanceSearch._tail_values
    grids: list[tuple[np.ndarray, ...]] = []

    def spied(self, *a):
        out = real_values(self, *a)
        grids.append(out)
        return out

    monkeypatch.setattr(confinement._ClearanceSearch, "_tail_known", counted)
    monkeypatch.setattr(confinement._ClearanceSearch, "_tail_values", spied)
    taken = conf.body_clearance(robot, q, touch)
    n_touch = int(touch.sum())
    assert reused[0][0][0] == 2 * n_touch  # every boundary and end sample of the part
    assert reused[0][0][1] > 0  # some boundary samples inside the part
    monkeypatch.setattr(confinement._ClearanceSearch, "_tail_known", lambda self, *a: {})
    n_calls = len(grids)
    queried = conf.body_clearance(robot, q, touch)
    assert len(grids) == 2 * n_calls
    for mine, theirs in zip(grids[:n_calls], grids[n_calls:], strict=True):  # every sample's
        for a, b in zip(mine, theirs, strict=True):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(taken.clearance, queried.clearance)
    np.testing.assert_array_equal(taken.section, queried.section)
    np.testing.assert_array_equal(taken.point, queried.point)


@pytest.mark.parametrize("closed", [True, False])
def test_chain_signed_distance_is_signed_distance_bit_for_bit(monkeypatch, closed):
    # Confinement.chain_signed_distance takes a point's side from its predecessor in the
    # chain where the Lipschitz bound proves the segment between them misses the surface,
    # and tests the rest: the same values as signed_distance, bit for bit, on backbones that
    # pass beside, into and through the dome (insides included), with fewer tested points.
    part = _bumpy_part()
    if not closed:
        part = trimesh.Trimesh(part.vertices, part.faces[:-40], process=False)  # open: unsigned
    conf = Confinement((MeshKeepOut(part), Box(center=(-70.0, 40.0, 240.0), size=(20, 20, 80))))
    rng = np.random.default_rng(24)
    q = rng.uniform(-np.pi / 2, np.pi / 2, (300, 6)) * np.tile([1, 0.4], 3)
    q[:30] = rng.normal(0.0, 0.05, (30, 6))  # straight up into the dome
    pts = kin.backbone(q, Robot().lengths, 11).points.reshape(len(q), -1, 3)
    expect = conf.signed_distance(pts)
    tested = []
    real = MeshKeepOut._inside
    monkeypatch.setattr(
        MeshKeepOut, "_inside", lambda self, p: (tested.append(len(p)), real(self, p))[1]
    )
    got = conf.chain_signed_distance(pts)
    np.testing.assert_array_equal(got, expect)
    if closed:
        assert np.any(expect < 0) and np.any(expect > 0)
        in_box = np.all((pts >= part.bounds[0]) & (pts <= part.bounds[1]), axis=-1)
        assert 0 < sum(tested) < int(in_box.sum()) - 10  # the inheritance is exercised


def _feature_probes(mesh: trimesh.Trimesh, rng: np.random.Generator) -> np.ndarray:
    """Points around a mesh's face interiors, edge midpoints and vertices, at 1e-4 to 5 mm
    in random directions (either side), and scattered through its box."""
    tri = mesh.triangles
    at = [
        tri.mean(axis=1),  # face interiors
        (tri[:, 0] + tri[:, 1]) / 2,  # edges
        mesh.vertices,
    ]
    out = []
    for base in at:
        k = min(len(base), 400)
        b = base[rng.choice(len(base), k, replace=False)]
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        out.append(b + u * 10.0 ** rng.uniform(-4, np.log10(5.0), (k, 1)))
    lo, hi = mesh.bounds
    out.append(rng.uniform(lo, hi, (1000, 3)))
    return np.vstack(out)


@pytest.mark.parametrize(
    ("name", "scale"),
    [*REAL_MESHES, ("jobs:blade.stl", 1.0), ("jobs:dome.stl", 1.0), ("jobs:bore.stl", 1.0)],
)
def test_sides_from_the_closest_triangle_agree_with_the_winding_number(monkeypatch, name, scale):
    # The side comes from the closest triangle's normal where the closest point is inside it,
    # else from the winding number: both ways must give libigl's winding number's side at
    # every point off the surface, around interiors, edges and vertices, on meshes nobody here
    # made and our own.
    import igl

    if name.startswith("jobs:"):
        path = Path(__file__).resolve().parents[1] / "jobs" / name[5:]
    else:
        if not MESHES.is_dir():
            pytest.skip("shared meshes absent")
        path = MESHES / name
    mesh = trimesh.load(path)
    mesh.apply_scale(scale)
    ko = MeshKeepOut(mesh)
    assert ko.signed
    p = _feature_probes(mesh, np.random.default_rng(21))
    winding = igl.winding_number(
        np.ascontiguousarray(mesh.vertices, float), np.ascontiguousarray(mesh.faces), p
    )
    truth = np.abs(winding) > 0.5
    asked: list[int] = []
    real = igl.winding_number

    def counting(V, F, q):
        asked.append(len(q))
        return real(V, F, q)

    monkeypatch.setattr(igl, "winding_number", counting)
    d = ko.signed_distance(p)
    off = np.abs(d) > 1e-6  # on the surface the side is immaterial (and reads outside)
    assert np.array_equal((d < 0)[off], truth[off])
    # Both ways were taken: most points by their triangle, some by the winding number.
    assert 0 < sum(asked) < 0.5 * len(p)
    # Inverted, the same mesh has the same sides (its normals point in, its volume < 0).
    flipped = mesh.copy()
    flipped.invert()
    assert np.array_equal(MeshKeepOut(flipped).signed_distance(p) < 0, d < 0)


def test_a_used_mesh_keep_out_pickles_and_answers_the_same():
    # A worker process gets the keep-outs pickled after the parent has queried them (its trees
    # built, trimesh's caches filled): libigl's tree does not pickle, so it is left out and
    # rebuilt, giving the parent's values bit for bit.
    import pickle

    mesh = MeshKeepOut(_bumpy_part())
    robot = Robot()
    rng = np.random.default_rng(5)
    lo, hi = mesh.mesh.bounds
    p = rng.uniform(lo - 5.0, hi + 5.0, (2000, 3))
    conf = Confinement(keep_outs=(mesh,), clearance_mm=1.0)
    q = rng.uniform(-0.6, 0.6, (300, 6))
    before = (mesh.signed_distance(p), conf.body_clearance(robot, q).clearance)
    mesh.vertices_near(p[:10], np.ones(10))  # the KD-tree too
    again, part = pickle.loads(pickle.dumps((conf, mesh.mesh)))
    assert again.keep_outs[0].mesh is part  # a mesh shared before is shared after
    after = (again.keep_outs[0].signed_distance(p), again.body_clearance(robot, q).clearance)
    for a, b in zip(before, after, strict=True):
        assert np.array_equal(a, b)
    # The same for a mesh whose faces disagree (its side by trimesh's ray parity).
    flipped = np.vstack([mesh.mesh.faces[:1, ::-1], mesh.mesh.faces[1:]])
    mixed = MeshKeepOut(trimesh.Trimesh(mesh.mesh.vertices, flipped, process=False))
    sides = mixed.sides(p)
    assert np.array_equal(pickle.loads(pickle.dumps(mixed)).sides(p), sides)
