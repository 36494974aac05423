"""The oracle (tests/oracle.py) against independent truths, and the defects it must find.

Truths: ``hrsa_cam.kinematics`` (a second implementation of the forward model), the paper's
literal Eqs. 3-5, closed-form arcs, and hand-built programs whose motion between two blocks
has a closed form (an arc that rises into a ceiling, a section that swings straight through
``qd = 0``, a bending-vector chord that leaves a narrow ``qd`` range, a plate across the
backbone behind the contact).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import oracle
import pytest
import trimesh

from hrsa_cam import kinematics as kin

L = np.array([100.0, 100.0, 100.0])
HALF_PI = math.pi / 2
JOINT_AXES = "X=qd1 Y=qb1 Z=qd2 A=qb2 B=qd3 C=qb3"
BEND_AXES = "X=u1 Y=v1 Z=u2 A=v2 B=u3 C=v3"

# ----------------------------------------------------------------------------- kinematics


def test_forward_agrees_with_hrsa_kinematics_at_random_joints():
    rng = np.random.default_rng(7)
    q = rng.uniform(-HALF_PI, HALF_PI, (500, 6))
    q[::5, 1::2] *= 1e-9  # near-straight sections, where the literal equations cancel
    q[1::7, 3] = 0.0
    ours = oracle.forward(oracle.joints_to_bending(q), L)
    theirs = kin.forward(q, L)
    assert np.abs(ours[..., :3, 3] - theirs[..., :3, 3]).max() < 1e-10
    assert np.abs(ours[..., :3, :3] - theirs[..., :3, :3]).max() < 1e-13


def test_section_transform_is_the_papers_literal_product():
    # Eqs. 3-5 with r = S / qb (Eq. 7), evaluated as written where they do not cancel.
    rng = np.random.default_rng(3)
    for qd, qb in rng.uniform([-HALF_PI, 0.2], [HALF_PI, HALF_PI], (20, 2)):
        S = 80.0
        r, c, s, C, Sb = S / qb, math.cos(qd), math.sin(qd), math.cos(qb), math.sin(qb)
        T1 = np.array([[c, -s, 0, r * c], [s, c, 0, r * s], [0, 0, 1, 0], [0, 0, 0, 1]])
        T2 = np.array([[C, 0, Sb, -r * C], [0, 1, 0, 0], [-Sb, 0, C, r * Sb], [0, 0, 0, 1]])
        T3 = np.array([[c, s, 0, 0], [-s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        ours = oracle.section_transform(qb * c, qb * s, S)
        np.testing.assert_allclose(ours, T1 @ T2 @ T3, atol=1e-11)


def test_straight_arm_tip_at_300():
    T = oracle.forward(np.zeros(6), L)
    np.testing.assert_allclose(T, np.eye(4) + np.diag([0, 0, 0, 0]) * 0 + _tz(300.0), atol=0)


def _tz(z: float) -> np.ndarray:
    out = np.zeros((4, 4))
    out[2, 3] = z
    return out


@pytest.mark.parametrize("qd", [0.0, HALF_PI, -0.7])
def test_one_section_bent_a_quarter_turn_is_the_closed_form_arc(qd):
    # Section 1 bent pi/2 toward (cos qd, sin qd): an arc of radius 200/pi ends at
    # r (cos qd, sin qd) horizontally and r up, pointing horizontally; 200 mm straight follow.
    r = 100.0 / HALF_PI
    w = np.array([HALF_PI * math.cos(qd), HALF_PI * math.sin(qd), 0, 0, 0, 0])
    T = oracle.forward(w, L)
    d = np.array([math.cos(qd), math.sin(qd), 0.0])
    np.testing.assert_allclose(T[:3, 3], (r + 200.0) * d + [0, 0, r], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], d, atol=1e-15)


def test_backbone_ends_at_the_tip_with_even_arc_spacing():
    rng = np.random.default_rng(1)
    w = oracle.joints_to_bending(rng.uniform(-HALF_PI, HALF_PI, (30, 6)))
    bb = oracle.backbone_points(w, L, 64)
    np.testing.assert_allclose(bb[:, 2, -1], oracle.forward(w, L)[:, :3, 3], atol=1e-10)
    chords = np.linalg.norm(np.diff(bb, axis=2), axis=-1)
    step = 100.0 / 63
    # a chord of a circular arc of length step is shorter, never longer, and here by < 0.1 %
    assert np.all(chords <= step + 1e-9) and np.all(chords > step * 0.999)


def test_tendon_words_recover_the_bending_vector_of_hrsa_kinematics():
    layout = kin.TendonLayout()
    rng = np.random.default_rng(5)
    w = oracle.joints_to_bending(rng.uniform(-HALF_PI, HALF_PI, (40, 6)))
    dl = kin.tendon_displacements(w, layout).reshape(40, 9)
    names = [f"s{k}_t{i}" for k in (1, 2, 3) for i in (1, 2, 3)]
    header = {
        "axes": " ".join(f"{c}={n}" for c, n in zip("XYZABCUVW", names, strict=True)),
        "tendon.radius_mm": str(layout.radius),
        "tendon.angles_deg": " ".join(str(math.degrees(a)) for row in layout.angles for a in row),
    }
    space = oracle.AxisSpace.from_header(header, "t")
    assert space.kind == "tendons" and space.unit == "mm"
    np.testing.assert_allclose(space.to_bending(dl), w, atol=1e-12)


# ----------------------------------------------------------------------------- programs


def write_program(
    path: Path,
    words: np.ndarray,
    kinds: str,
    points: list[int],
    *,
    axes: str = JOINT_AXES,
    interpolation: str = "linear-in-bending-vector",
    touching: int = 1,
    joint_lo_deg: float | list[float] = -90.0,
    joint_hi_deg: float | list[float] = 90.0,
    path_mm: float = 0.05,
    extra_header: str = "",
    ta_deg: float = 0.5,
    tool_offset_z: float = 0.0,
) -> Path:
    """A program in the documented format; each block's target is the FK of its words (the
    words are joints or bending vectors in degrees, by ``axes``)."""
    words = np.asarray(words, float)
    space = oracle.AxisSpace.from_header({"axes": axes}, "t")
    tool = np.eye(4)
    tool[2, 3] = tool_offset_z
    T = oracle.forward(space.to_bending(words), L) @ tool
    lo = np.deg2rad(np.broadcast_to(joint_lo_deg, (6,)))
    hi = np.deg2rad(np.broadcast_to(joint_hi_deg, (6,)))
    eye = np.eye(4)
    head = [
        "%",
        "(hrsa format = hrsa-program 1)",
        "(hrsa job.name = synthetic)",
        "(hrsa job.sha256 = none)",
        f"(hrsa units = mm rad s; axis words {space.unit}; F inverse time 1/min)",
        f"(hrsa axes = {axes})",
        f"(hrsa interpolation = {interpolation})",
        "(hrsa robot.lengths_mm = 100.0 100.0 100.0)",
        *[f"(hrsa robot.base.row{r} = {' '.join(map(repr, eye[r].tolist()))})" for r in range(4)],
        *[f"(hrsa robot.tool.row{r} = {' '.join(map(repr, tool[r].tolist()))})" for r in range(4)],
        f"(hrsa robot.joint_lo_rad = {' '.join(map(repr, lo.tolist()))})",
        f"(hrsa robot.joint_hi_rad = {' '.join(map(repr, hi.tolist()))})",
        "(hrsa robot.body_radius_mm = 6.0 6.0 6.0)",
        f"(hrsa tolerance.path_mm = {path_mm})",
        f"(hrsa operation.0 = name=op type=raster strategy=6dof touching={touching})",
        *([extra_header] if extra_header else []),
        "G21 G90 G93",
    ]
    letters = [p.split("=")[0] for p in axes.split()]
    for j, (row, k) in enumerate(zip(words, kinds, strict=True)):
        code = "G0" if j == 0 else "G1"
        ws = " ".join(f"{c}{x:.6f}" for c, x in zip(letters, row, strict=True))
        f = "" if j == 0 else " F600.000000"
        p, a = T[j, :3, 3], T[j, :3, 2]
        head.append(
            f"N{j + 1} {code} {ws}{f} (t={0.1 * j:.6f} o=0 i={points[j]} k={k} "
            f"p={p[0]:.6f},{p[1]:.6f},{p[2]:.6f} a={a[0]:.9f},{a[1]:.9f},{a[2]:.9f} "
            f"ta={ta_deg:.6f})"
        )
    head.append("M2")
    body = "\n".join(head) + "\n"
    digest = hashlib.sha256(body.encode()).hexdigest()
    path.write_text(body + f"(hrsa body.sha256 = {digest})\n%\n")
    return path


def rehash(text: str) -> str:
    """The program text with its footer recomputed over the (edited) body."""
    nl = "\r\n" if "\r\n" in text else "\n"
    body = text[: text.index("(hrsa body.sha256")]
    return body + f"(hrsa body.sha256 = {hashlib.sha256(body.encode()).hexdigest()}){nl}%{nl}"


def _joints_deg(section1: tuple[float, float] = (0, 0), section3: tuple[float, float] = (0, 0)):
    return [section1[0], section1[1], 0.0, 0.0, section3[0], section3[1]]


def test_reader_round_trip(tmp_path):
    words = np.array([_joints_deg((10, 20)), _joints_deg((10, 25))])
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", words, "CC", [0, 1]))
    np.testing.assert_allclose(prog.words, words)
    assert list(prog.kind) == ["C", "C"] and list(prog.point) == [0, 1]
    assert prog.space.kind == "joints" and prog.interpolation == "bending"
    assert prog.touching.tolist() == [True] and prog.path_mm == 0.05


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda t: t.replace("(hrsa job.name", "(hrsa tolerance.path_mm = 5.0)\n(hrsa job.name"),
            "given twice",
        ),
        (lambda t: t.replace("X=qd1", "X=qq1"), "unknown declaration"),
        (lambda t: t.replace("linear-in-bending-vector", "spline"), "interpolation"),
        (lambda t: t.replace("\n", "\r\n"), "carriage return"),
        (lambda t: t.replace("axis words deg", "axis words rad"), "units"),
        (lambda t: t.replace("Y20.000000", "Y20.000001"), "checksum"),
    ],
)
def test_reader_refuses_what_it_cannot_judge(tmp_path, edit, message):
    words = np.array([_joints_deg((10, 20)), _joints_deg((10, 25))])
    path = write_program(tmp_path / "p.ngc", words, "CC", [0, 1])
    text = edit(path.read_text())
    if message != "checksum":  # a forger recomputes the checksum
        text = rehash(text)
    path.write_bytes(text.encode())
    with pytest.raises(oracle.OracleError, match=message):
        oracle.read_program(path)


def test_bending_words_interpolate_the_same_in_both_modes(tmp_path):
    q = np.deg2rad([[20, 30, -40, 25, 60, 35], [-50, 60, 10, -30, 80, -20]])
    w = np.degrees(oracle.joints_to_bending(q))
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", w, "CC", [0, 1], axes=BEND_AXES))
    a, b = oracle.sample(prog, 16, "declared"), oracle.sample(prog, 16, "word-linear")
    np.testing.assert_allclose(a.tip, b.tip, atol=1e-12)


# ----------------------------------------------------------------------------- defects


def _ceiling(z: float) -> trimesh.Trimesh:
    """A 400 x 400 x 20 mm slab whose underside is the plane at height ``z``."""
    return trimesh.creation.box(extents=(400, 400, 20), transform=_at(0, 0, z + 10))


def _at(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _scene(part, radius=3.0, tool="ball") -> oracle.Scene:
    return oracle.Scene(part, True, (), tool, radius, gouge_mm=0.05)


def test_arc_between_two_cut_points_rises_into_the_ceiling_by_the_closed_form(tmp_path):
    # Section 1 bends from -a to +a in one plane (linear in w), sections 2-3 straight. At the
    # ends the tip is at height Z(a) = S sin(a)/a + 2 S cos(a); halfway the arm is straight and
    # the tip is at 300: it rises 300 - Z(a) above the chord, into a ceiling the ball touched.
    a_deg, r = 11.0, 3.0
    a = math.radians(a_deg)
    Z = 100 * math.sin(a) / a + 200 * math.cos(a)
    rise = 300.0 - Z
    words = np.array([_joints_deg((0, -a_deg)), _joints_deg((0, a_deg))])
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", words, "CC", [0, 1]))
    smp = oracle.sample(prog, 16)
    g = oracle.gouge(prog, smp, _scene(_ceiling(Z + r), r))
    pos, _ = oracle.chord_deviation(prog, smp)
    assert rise > 4.0  # a large, plain defect: 4.29 mm
    assert g.worst == pytest.approx(rise, abs=1e-9) and g.s == 0.5 and not g.ok
    # (the chord's ends are the targets, written to 1e-6 mm)
    assert pos.worst == pytest.approx(rise, abs=1e-6) and not pos.ok
    # at the cut points themselves the ball just touches: the defect is between them
    assert abs(g.per_block[1] - rise) < 1e-9
    d_end = r - oracle.mesh_distance(_ceiling(Z + r), smp.tip[0, [0, -1]])[0]
    np.testing.assert_allclose(d_end, 0.0, atol=1e-9)


def test_word_linear_swing_through_qd_zero_leaves_the_chord_by_the_computed_amount(tmp_path):
    # qd3 89 -> -89 deg with qb3 b -> -b: almost the same arc (the bending vector moves by
    # 2 b cos 89), but word by word the section straightens halfway (qd3 = qb3 = 0).
    b_deg = 60.0
    b = math.radians(b_deg)
    words = np.array([_joints_deg(section3=(89, b_deg)), _joints_deg(section3=(-89, -b_deg))])
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", words, "CC", [0, 1]))
    h, g = (1 - math.cos(b)) / b**2, math.sin(b) / b
    # chord: from (S h u, S h v, 200 + S g) to (-S h u, S h v, 200 + S g), along x
    expected = math.hypot(100 * h * b * math.sin(math.radians(89)), 100 - 100 * g)
    wl = oracle.sample(prog, 16, "word-linear")
    np.testing.assert_allclose(wl.tip[0, 8], [0, 0, 300], atol=1e-9)
    pos_wl, _ = oracle.chord_deviation(prog, wl)
    pos_decl, _ = oracle.chord_deviation(prog, oracle.sample(prog, 16, "declared"))
    assert expected > 50.0
    assert pos_wl.worst >= expected - 1e-9 and not pos_wl.ok
    assert pos_decl.worst < 0.05 and pos_decl.ok


def test_bending_vector_chord_leaves_a_narrow_qd_range_between_points(tmp_path):
    # qd1 in [-30, 30] deg: (30, 60) and (-30, -60) are in range, but the chord in w passes
    # w = (0, 30 deg), whose joints are (qd, qb) = (+-90, +-30): 60 deg beyond the qd range.
    lo = [-30, -90, -90, -90, -90, -90]
    hi = [30, 90, 90, 90, 90, 90]
    words = np.array([_joints_deg((30, 60)), _joints_deg((-30, -60))])
    prog = oracle.read_program(
        write_program(tmp_path / "p.ngc", words, "CC", [0, 1], joint_lo_deg=lo, joint_hi_deg=hi)
    )
    lim = oracle.joint_limits(prog, oracle.sample(prog, 16, "declared"))
    assert lim.worst == pytest.approx(60.0, abs=1e-6) and lim.s == 0.5 and not lim.ok
    assert oracle.joint_limits(prog, oracle.sample(prog, 16, "word-linear")).ok


def _plate(z: float, thickness: float = 2.0) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(100, 100, thickness), transform=_at(0, 0, z))


def test_backbone_through_a_wall_behind_the_contact_is_reported(tmp_path):
    # A straight arm touches a ceiling with its ball (tip at 300, ceiling at 303). The body at
    # the tip (radius 6) overlaps the ceiling beside the contact: exempt. A 2 mm plate at
    # z = 250 crosses the backbone 50 mm behind the contact: never exempt.
    words = np.array([_joints_deg(), _joints_deg()])
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", words, "CC", [0, 1]))
    smp = oracle.sample(prog, 16)
    ceiling = _ceiling(303.0)
    clear = oracle.body_clearance(prog, smp, _scene(ceiling))
    # exempt: backbone points within 3 + 1 + 6 mm of the tip; the first that counts is 4
    # spacings back: 303 - (300 - 400 / 31) - 6
    assert clear.ok and clear.worst == pytest.approx(303.0 - 300.0 + 400 / 31 - 6, abs=1e-9)
    walled = trimesh.util.concatenate([ceiling, _plate(250.0)])
    clear = oracle.body_clearance(prog, smp, _scene(walled))
    z = np.concatenate([np.linspace(0, 100, 32) + 100 * k for k in range(3)])
    expected = float(np.min(np.abs(z - 250.0) - 1.0)) - 6.0
    assert clear.worst == pytest.approx(expected, abs=1e-9) and not clear.ok
    # the same with the tool not touching (a camera): nothing is exempt, the ceiling counts
    prog_free = oracle.read_program(
        write_program(tmp_path / "q.ngc", words, "CC", [0, 1], touching=0)
    )
    clear = oracle.body_clearance(prog_free, smp, _scene(ceiling))
    assert clear.worst == pytest.approx(3.0 - 6.0, abs=1e-9)


def test_flat_end_rim_under_lead_enters_the_ceiling_by_r_sin_lead(tmp_path):
    # A flat end of radius 4 with its tip on a ceiling, the axis tilted by the lead: the rim
    # rises r sin(lead) into the ceiling.
    lead_deg, r = 5.0, 4.0
    lead = math.radians(lead_deg)
    # section 3 bent by `lead` toward x: the axis leans by lead; the ceiling is at the tip
    words = np.array([_joints_deg(section3=(0, lead_deg))] * 2)
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", words, "CC", [0, 1]))
    smp = oracle.sample(prog, 16)
    tip_z = float(smp.tip[0, 0, 2])
    g = oracle.gouge(prog, smp, _scene(_ceiling(tip_z), r, "flat"))
    # the rim is sampled: its deepest sample is within r (1 - cos(pi / m)) of r sin(lead)
    assert g.worst == pytest.approx(r * math.sin(lead), abs=1e-3) and not g.ok


def test_shank_beside_a_wall_is_a_gouge_of_radius_minus_distance(tmp_path):
    # A ball of radius 2 on a 20 mm shank (tool offset 20 along z): a straight arm puts the
    # shank on x = 0 from z = 300 to 320. A box with its face at x = 1 for z in [305, 315]
    # is 1 mm from the shank axis (2 - 1 = 1 mm too close) and 5.1 mm from the ball centre.
    words = np.array([_joints_deg(), _joints_deg()])
    prog = oracle.read_program(
        write_program(tmp_path / "p.ngc", words, "CC", [0, 1], tool_offset_z=20.0)
    )
    smp = oracle.sample(prog, 16)
    np.testing.assert_allclose(smp.tip[0, 0], [0, 0, 320], atol=1e-12)
    wall = trimesh.creation.box(extents=(10, 10, 10), transform=_at(6.0, 0, 310.0))
    g = oracle.gouge(prog, smp, _scene(wall, 2.0))
    assert g.worst == pytest.approx(1.0, abs=1e-9) and not g.ok


def test_declared_word_linear_interpolation_is_sampled_word_by_word(tmp_path):
    words = np.array([_joints_deg(section3=(89, 60)), _joints_deg(section3=(-89, -60))])
    path = write_program(
        tmp_path / "p.ngc", words, "CC", [0, 1], interpolation="linear-in-axis-words"
    )
    prog = oracle.read_program(path)
    a, b = oracle.sample(prog, 16, "declared"), oracle.sample(prog, 16, "word-linear")
    np.testing.assert_allclose(a.tip, b.tip, atol=0)
    np.testing.assert_allclose(a.tip[0, 8], [0, 0, 300], atol=1e-9)


def test_bending_vector_step_per_tip_mm_shows_a_branch_change(tmp_path):
    # Cut points where section 1 bends 0, 0.2, 0.4 deg, then the 4th is reached by bending
    # section 3 instead (a jump of the solution): the steps are 0.2 deg of w per ~0.35 mm of
    # tip, then 0.4 + 1 deg over a short tip step; the largest stands far above the median.
    q = [
        _joints_deg((0, 0)),
        _joints_deg((0, 0.2)),
        _joints_deg((0, 0.4)),
        _joints_deg((0, 0), (0, 1.0)),
    ]
    prog = oracle.read_program(write_program(tmp_path / "p.ngc", np.array(q), "CCCC", [0, 1, 2, 3]))
    pos, _ = oracle.chord_deviation(prog, oracle.sample(prog, 16))
    w = np.degrees(oracle.joints_to_bending(np.deg2rad(q)))
    tip = oracle.forward(oracle.joints_to_bending(np.deg2rad(q)), L)[:, :3, 3]
    steps = np.linalg.norm(np.diff(w, axis=0), axis=1) / np.linalg.norm(
        np.diff(tip, axis=0), axis=1
    )
    assert pos.extra["w_step_deg_per_mm_max"] == pytest.approx(steps.max(), rel=1e-4)
    assert pos.extra["w_step_deg_per_mm_median"] == pytest.approx(np.median(steps), rel=1e-4)
    assert steps.max() > 2 * np.median(steps)


def test_keep_out_primitives_agree_with_hrsa_confinement():
    from hrsa_cam import confinement as conf
    from hrsa_cam.job import BoreSpec, BoxSpec, CylinderSpec

    rng = np.random.default_rng(11)
    pts = rng.uniform(-60, 60, (4000, 3))
    box = BoxSpec(type="box", center_mm=(5, -3, 2), size_mm=(30, 20, 10), rpy_deg=(10, 20, 30))
    cyl = CylinderSpec(type="cylinder", p0_mm=(0, 0, -20), p1_mm=(10, 5, 30), radius_mm=12)
    bore = BoreSpec(type="bore", p0_mm=(0, 0, -30), p1_mm=(0, 5, 40), radius_mm=20)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", box.rpy_deg, degrees=True).as_matrix()
    theirs = [
        conf.Box(np.array(box.center_mm), np.array(box.size_mm), R),
        conf.Cylinder(np.array(cyl.p0_mm), np.array(cyl.p1_mm), cyl.radius_mm),
        conf.Bore(np.array(bore.p0_mm), np.array(bore.p1_mm), bore.radius_mm),
    ]
    for spec, ref in zip((box, cyl, bore), theirs, strict=True):
        ours = oracle.keep_out_distance(spec, Path("."))
        np.testing.assert_allclose(ours(pts), ref.signed_distance(pts), atol=1e-9)
