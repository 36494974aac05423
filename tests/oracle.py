"""An independent dense checker of hrsa programs (issues 9 and 10).

It reads a written program with its own RS274 reader, evaluates its own forward kinematics
(written from the paper's Eqs. 3-17, not ``hrsa_cam.kinematics``) along the interpolation
between blocks, many samples per block, and judges the motion against the tool path and the
part mesh:

1. ``chord``: between consecutive cut points of a pass, the tip within ``tolerance.path_mm`` of
   the straight segment between their targets, and the tool axis within the points' ``ta`` of the
   axis slerped between the two planned axes (at the parameter of the tip's projection onto the
   segment).
2. ``gouge``: the tool's own solid against the part (exact signed point-to-mesh distance, sign
   by winding number): ball, probe and camera: the tip sphere's centre at least
   ``radius - gouge_mm`` from the surface; flat end: the end disk (rings of points) not deeper
   than ``gouge_mm`` in the part; every tool: the shank (the segment from the tip to the
   end-effector origin, radius ``radius``) at least ``radius - gouge_mm`` from the surface.
3. ``clearance``: the backbone (``backbone_points`` per section) against the part and the
   keep-outs, minus the body radius; on blocks of a touching pass only the backbone points whose
   closest part point lies within ``tool radius + exempt_margin_mm`` of the contact point (the
   part point closest to the tip) are exempt.
4. ``limits``: every sample's bending vector representable by joints within the recorded limits
   (``|qb| <= limit`` is the disc in the bending vector).

What the sampling bounds: the signed distance is 1-Lipschitz, so between two samples of a point
that moved ``d`` mm along a (locally straight) curve, the true minimum is at least the sampled
minimum minus ``d / 2``. Every result reports ``spacing_mm``, the largest such ``d`` of the
points it judged; the disk of a flat end is sampled on rings whose points are at most
``disk_spacing_mm`` apart (default ``gouge_mm / 2``), the shank every ``gouge_mm / 2`` mm.

It imports nothing of the planner, ik, timing, program or verify modules. From ``hrsa_cam`` it
uses only the job loader, the mesh loader and the tool-path builder (the inputs of a plan).

Axis spaces (header ``axes``): ``X..C = qd1..qb3`` (joints, deg), ``X..C = u1..v3`` (bending
vector, deg) and nine tendon words ``s<k>_t<i>`` (mm, with ``tendon.radius_mm`` and
``tendon.angles_deg`` in the header). Interpolations (header ``interpolation``):
``linear-in-bending-vector`` and ``linear-in-axis-words``. Anything else raises OracleError.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import igl
import numpy as np
import trimesh

__all__ = [
    "AxisSpace",
    "Check",
    "OracleError",
    "Program",
    "Samples",
    "Scene",
    "body_clearance",
    "check_program",
    "chord_deviation",
    "forward",
    "gouge",
    "joint_limits",
    "read_program",
    "sample",
    "section_transform",
]

Mode = Literal["declared", "word-linear"]


class OracleError(ValueError):
    """A program or declaration the oracle cannot judge (named by file and line)."""


# =========================================================================== kinematics


def _g(x: np.ndarray) -> np.ndarray:
    """sin(x)/x, stable at 0."""
    return np.sinc(x / np.pi)


def _h(x: np.ndarray) -> np.ndarray:
    """(1 - cos x)/x^2 = sinc(x/2)^2 / 2, stable at 0."""
    return 0.5 * np.sinc(x / (2 * np.pi)) ** 2


def section_transform(u: np.ndarray, v: np.ndarray, length: Any) -> np.ndarray:
    """One constant-curvature section from its bending vector: ``(...), (...) -> (..., 4, 4)``.

    Eqs. 3-6 are ``Rz(qd) [Ry(qb), (r, 0, 0) + Rz ... ] Rz(-qd)``: the product
    ``T1 T2 T3`` has rotation ``Rz(qd) Ry(qb) Rz(-qd)``, a rotation by ``qb`` about
    ``(-sin qd, cos qd, 0)``, i.e. rotation vector ``(-v, u, 0)`` with ``(u, v) = qb (cos qd,
    sin qd)``, and translation ``r (1 - cos qb) (cos qd, sin qd)`` in x, y and ``r sin qb`` in z
    (Eq. 4 with Eq. 7, ``r = S / qb``). With ``r (1 - cos qb) = S qb h(qb)`` and
    ``r sin qb = S g(qb)`` (NOTES.md) the translation is ``S (h u, h v, g)``: no branch at 0.
    Rotation (Rodrigues): ``I + g K + h K^2``, ``K = [(-v, u, 0)]x``. ``u, v`` rad, length mm.
    """
    u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
    length = np.broadcast_to(np.asarray(length, float), u.shape)
    theta = np.hypot(u, v)
    g, h = _g(theta), _h(theta)
    T = np.zeros((*u.shape, 4, 4))
    # K = [[0, 0, u], [0, 0, v], [-u, -v, 0]]; K^2 = [[-u2, -uv, 0], [-uv, -v2, 0], [0, 0, -t2]]
    T[..., 0, 0] = 1 - h * u * u
    T[..., 0, 1] = -h * u * v
    T[..., 0, 2] = g * u
    T[..., 1, 0] = -h * u * v
    T[..., 1, 1] = 1 - h * v * v
    T[..., 1, 2] = g * v
    T[..., 2, 0] = -g * u
    T[..., 2, 1] = -g * v
    T[..., 2, 2] = 1 - h * theta * theta
    T[..., 0, 3] = length * h * u
    T[..., 1, 3] = length * h * v
    T[..., 2, 3] = length * g
    T[..., 3, 3] = 1.0
    return T


def joints_to_bending(q: np.ndarray) -> np.ndarray:
    """``(..., 6)`` joints ``(qd1, qb1, ...)`` rad -> bending vector ``(u1, v1, ...)`` rad."""
    q = np.asarray(q, float)
    w = np.empty_like(q)
    w[..., 0::2] = q[..., 1::2] * np.cos(q[..., 0::2])
    w[..., 1::2] = q[..., 1::2] * np.sin(q[..., 0::2])
    return w


def forward(w: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Eq. 17: the end-effector frame in the stage-4 base frame, ``(..., 6) -> (..., 4, 4)``.

    ``w`` bending vectors, rad; ``lengths`` ``(3,)`` mm.
    """
    w = np.asarray(w, float)
    T = section_transform(w[..., 0], w[..., 1], lengths[0])
    for k in (1, 2):
        T = T @ section_transform(w[..., 2 * k], w[..., 2 * k + 1], lengths[k])
    return T


def backbone_points(w: np.ndarray, lengths: np.ndarray, n: int = 32) -> np.ndarray:
    """Backbone points, stage-4 base frame: ``(..., 6) -> (..., 3, n, 3)`` mm.

    A fraction ``t`` of section ``k`` is the section with bending vector ``t (u, v)`` and length
    ``t S`` (constant curvature); ``t`` runs over ``linspace(0, 1, n)``.
    """
    w = np.asarray(w, float)
    t = np.linspace(0.0, 1.0, n)
    out = np.empty((*w.shape[:-1], 3, n, 3))
    base = np.broadcast_to(np.eye(4), (*w.shape[:-1], 4, 4))
    for k in range(3):
        u, v = w[..., 2 * k, None] * t, w[..., 2 * k + 1, None] * t
        part = section_transform(u, v, lengths[k] * t)
        out[..., k, :, :] = (base[..., None, :, :] @ part)[..., :3, 3]
        base = base @ section_transform(w[..., 2 * k], w[..., 2 * k + 1], lengths[k])
    return out


# =========================================================================== axis space


_JOINT_NAMES = ("qd1", "qb1", "qd2", "qb2", "qd3", "qb3")
_BEND_NAMES = ("u1", "v1", "u2", "v2", "u3", "v3")
_TENDON_RE = re.compile(r"^s([123])_?t(\d+)$")
_LETTERS = frozenset("XYZABCUVW")


@dataclass(frozen=True)
class AxisSpace:
    """What the axis words of a program are.

    Attributes:
        kind: ``joints`` (qd/qb, deg), ``bending`` (u/v, deg) or ``tendons`` (mm).
        letters: the axis letters, in the order of ``names``.
        names: the quantity each letter carries.
        tendon_matrix: ``(m, 6)`` map from the bending vector (rad) to the tendon words (mm),
            for ``tendons`` only.
    """

    kind: Literal["joints", "bending", "tendons"]
    letters: tuple[str, ...]
    names: tuple[str, ...]
    tendon_matrix: np.ndarray | None = None

    @classmethod
    def from_header(cls, header: dict[str, str], where: str) -> AxisSpace:
        """Parse the ``axes`` declaration (and the tendon layout if the words are tendons)."""
        decl = header.get("axes")
        if decl is None:
            raise OracleError(f"{where}: the header declares no axes")
        pairs = [p.split("=", 1) for p in decl.split()]
        if any(len(p) != 2 or p[0] not in _LETTERS for p in pairs):
            raise OracleError(f"{where}: axes = {decl}: expected LETTER=name pairs")
        letters = tuple(p[0] for p in pairs)
        names = tuple(p[1] for p in pairs)
        if len(set(letters)) != len(letters):
            raise OracleError(f"{where}: axes = {decl}: a letter is declared twice")
        if sorted(names) == sorted(_JOINT_NAMES):
            return cls._ordered("joints", letters, names, _JOINT_NAMES)
        if sorted(names) == sorted(_BEND_NAMES):
            return cls._ordered("bending", letters, names, _BEND_NAMES)
        if len(names) == 9 and all(_TENDON_RE.match(n) for n in names):
            return cls("tendons", letters, names, _tendon_matrix(header, names, f"{where}: axes"))
        raise OracleError(
            f"{where}: axes = {decl}: unknown declaration (expected qd1..qb3, u1..v3 or 9 "
            "tendon words s<k>_t<i>)"
        )

    @classmethod
    def _ordered(cls, kind: Any, letters: tuple, names: tuple, order: tuple) -> AxisSpace:
        idx = [names.index(n) for n in order]
        return cls(kind, tuple(letters[i] for i in idx), order)

    @property
    def unit(self) -> str:
        """``deg`` or ``mm``."""
        return "mm" if self.kind == "tendons" else "deg"

    def to_bending(self, words: np.ndarray) -> np.ndarray:
        """``(..., len(names))`` word values (file units) -> ``(..., 6)`` bending vector, rad."""
        words = np.asarray(words, float)
        if self.kind == "joints":
            return joints_to_bending(np.deg2rad(words))
        if self.kind == "bending":
            return np.deg2rad(words)
        assert self.tendon_matrix is not None
        M = self.tendon_matrix
        w = np.linalg.lstsq(M, words.reshape(-1, M.shape[0]).T, rcond=None)[0].T
        resid = np.abs(w @ M.T - words.reshape(-1, M.shape[0])).max(initial=0.0)
        if resid > 1e-5:
            raise OracleError(
                f"tendon words inconsistent with the declared layout ({resid:.3g} mm)"
            )
        return w.reshape(*words.shape[:-1], 6)


def _tendon_matrix(header: dict[str, str], names: tuple, where: str) -> np.ndarray:
    """``(9, 6)``: tendon ``s<k>_t<i>`` shortens by ``r (u_j cos b + v_j sin b)`` in every
    section ``j <= k`` it runs through; the words are the length changes (negative when short).
    """
    try:
        radius = float(header["tendon.radius_mm"])
        angles = np.deg2rad([float(x) for x in header["tendon.angles_deg"].split()])
    except (KeyError, ValueError) as exc:
        raise OracleError(
            f"{where}: tendon words need tendon.radius_mm and tendon.angles_deg in the header"
        ) from exc
    if angles.shape != (9,):
        raise OracleError(f"{where}: tendon.angles_deg: expected 9 angles")
    M = np.zeros((9, 6))
    for row, name in enumerate(names):
        m = _TENDON_RE.match(name)
        assert m is not None
        k, i = int(m.group(1)), int(m.group(2))
        if not 1 <= i <= 3:
            raise OracleError(f"{where}: {name}: tendon index must be 1..3")
        b = angles[3 * (k - 1) + i - 1]
        for j in range(k):
            M[row, 2 * j] = -radius * math.cos(b)
            M[row, 2 * j + 1] = -radius * math.sin(b)
    return M


_INTERPOLATIONS = {
    "linear-in-bending-vector": "bending",
    "linear-in-axis-words": "words",
}


# =========================================================================== reader


@dataclass(frozen=True, eq=False)
class Program:
    """A parsed program. Arrays are per block ``(M, ...)``, in file order.

    Attributes:
        path: the file. header: every header key (each exactly once).
        space: the axis words. interpolation: ``bending`` or ``words`` (declared).
        words: ``(M, n)`` axis words in file units (a dwell repeats the previous block's).
        code: ``(M,)`` ``G0``/``G1``/``G4``. line: ``(M,)`` 1-based line numbers.
        t: ``(M,)`` s. op, point: ``(M,)`` int. kind: ``(M,)`` letters.
        p: ``(M, 3)`` target tip, mm. a: ``(M, 3)`` target axis. ta: ``(M,)`` rad.
        lengths (3,) mm, base (4, 4), tool (4, 4), joint_lo/hi (6,) rad, body_radius (3,) mm,
        path_mm, touching: ``(ops,)`` bool per operation.
    """

    path: Path
    header: dict[str, str]
    space: AxisSpace
    interpolation: str
    words: np.ndarray
    code: np.ndarray
    line: np.ndarray
    t: np.ndarray
    op: np.ndarray
    point: np.ndarray
    kind: np.ndarray
    p: np.ndarray
    a: np.ndarray
    ta: np.ndarray
    lengths: np.ndarray
    base: np.ndarray
    tool: np.ndarray
    joint_lo: np.ndarray
    joint_hi: np.ndarray
    body_radius: np.ndarray
    path_mm: float
    touching: np.ndarray

    def where(self, block: int) -> str:
        """``file:line N<k>`` of a block index."""
        return f"{self.path.name}:{self.line[block]} N{block + 1}"


_HEADER_RE = re.compile(r"^\(hrsa ([a-z0-9_.]+) = ([^()]*)\)$")
_WORD_RE = re.compile(r"^([A-Z])(-?\d+(?:\.\d+)?)$")


def _floats(header: dict[str, str], key: str, n: int, where: str) -> np.ndarray:
    try:
        vals = np.array([float(x) for x in header[key].split()])
    except KeyError as exc:
        raise OracleError(f"{where}: header key {key} is missing") from exc
    except ValueError as exc:
        raise OracleError(f"{where}: {key} = {header[key]}: expected numbers") from exc
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise OracleError(f"{where}: {key} = {header[key]}: expected {n} finite numbers")
    return vals


def _comment(text: str, where: str) -> dict[str, str]:
    out = {}
    for item in text.split():
        key, sep, val = item.partition("=")
        if not sep or key in out:
            raise OracleError(f"{where}: bad target comment item {item!r}")
        out[key] = val
    for key in ("t", "o", "i", "k", "p", "a", "ta"):
        if key not in out:
            raise OracleError(f"{where}: target comment lacks {key}=")
    return out


def _split_body(raw: bytes, path: Path) -> list[str]:
    if b"\r" in raw:
        raise OracleError(f"{path.name}: carriage return in the file (line ends must be LF)")
    text = raw.decode("utf-8")
    lines = text.split("\n")
    if len(lines) < 4 or lines[-1] != "" or lines[0] != "%" or lines[-2] != "%":
        raise OracleError(f"{path.name}: the program must open and close with % lines")
    foot = re.match(r"^\(hrsa body\.sha256 = ([0-9a-f]{64})\)$", lines[-3])
    if not foot:
        raise OracleError(f"{path.name}:{len(lines) - 2}: missing checksum footer")
    body = ("\n".join(lines[:-3]) + "\n").encode()
    if hashlib.sha256(body).hexdigest() != foot.group(1):
        raise OracleError(f"{path.name}: checksum does not match the body")
    return lines[:-3]


def _parse_header(lines: list[str], path: Path) -> tuple[dict[str, str], int]:
    header: dict[str, str] = {}
    k = 1
    while k < len(lines) and lines[k].startswith("(hrsa "):
        m = _HEADER_RE.match(lines[k])
        if not m:
            raise OracleError(f"{path.name}:{k + 1}: malformed header line")
        if m.group(1) in header:
            raise OracleError(f"{path.name}:{k + 1}: header key {m.group(1)} given twice")
        header[m.group(1)] = m.group(2).strip()
        k += 1
    if k >= len(lines) or lines[k] != "G21 G90 G93":
        raise OracleError(f"{path.name}:{k + 1}: expected G21 G90 G93 after the header")
    # format 2 states the controller's blending tolerance next (the motion it allows is not the
    # oracle's to judge: it samples the words' own interpolation)
    if k + 1 < len(lines) and re.fullmatch(r"G64 P\d+\.\d+", lines[k + 1]):
        k += 1
    return header, k + 1


def _parse_block(
    line: str, where: str, space: AxisSpace, prev: np.ndarray | None
) -> tuple[str, np.ndarray, dict[str, str]]:
    code_part, sep, rest = line.partition(" (")
    if not sep or not rest.endswith(")"):
        raise OracleError(f"{where}: block without a target comment")
    tokens = code_part.split()
    if len(tokens) < 2 or tokens[1] not in ("G0", "G1", "G4"):
        raise OracleError(f"{where}: expected N<k> G0|G1|G4, got {code_part!r}")
    words: dict[str, float] = {}
    for tok in tokens[2:]:
        m = _WORD_RE.match(tok)
        if not m or m.group(1) in words:
            raise OracleError(f"{where}: bad word {tok!r}")
        words[m.group(1)] = float(m.group(2))
    if tokens[1] == "G4":
        if prev is None:
            raise OracleError(f"{where}: a dwell before the start pose")
        vals = prev
    else:
        missing = [c for c in space.letters if c not in words]
        if missing:
            raise OracleError(f"{where}: axis words {missing} missing")
        vals = np.array([words[c] for c in space.letters])
    return tokens[1], vals, _comment(rest[:-1], where)


def read_program(path: str | Path) -> Program:
    """Parse a program (``docs/program-format.md``), checking its checksum and header.

    Raises:
        OracleError: unreadable structure, a duplicate header key, an unknown ``axes`` or
            ``interpolation`` declaration, or a block that cannot be parsed.
    """
    path = Path(path)
    lines = _split_body(path.read_bytes(), path)
    header, first = _parse_header(lines, path)
    space = AxisSpace.from_header(header, path.name)
    units = header.get("units", "")
    if f"axis words {space.unit}" not in units:
        raise OracleError(
            f"{path.name}: units = {units}: expected 'axis words {space.unit}' for axes "
            f"{header['axes']}"
        )
    interp = _INTERPOLATIONS.get(header.get("interpolation", ""))
    if interp is None:
        raise OracleError(
            f"{path.name}: interpolation = {header.get('interpolation')}: unknown (expected one "
            f"of {sorted(_INTERPOLATIONS)})"
        )
    rows: list[tuple[int, str, np.ndarray, dict[str, str]]] = []
    prev = None
    for k in range(first, len(lines)):
        if lines[k] == "M2":
            break
        where = f"{path.name}:{k + 1}"
        if not lines[k].startswith(f"N{len(rows) + 1} "):
            raise OracleError(f"{where}: expected block N{len(rows) + 1}")
        code, prev, c = _parse_block(lines[k], where, space, prev)
        rows.append((k + 1, code, prev, c))
    else:
        raise OracleError(f"{path.name}: no M2")
    return _program(path, header, space, interp, rows)


def _vec(text: str, where: str) -> list[float]:
    vals = [float(x) for x in text.split(",")]
    if len(vals) != 3:
        raise OracleError(f"{where}: expected 3 comma-separated numbers, got {text!r}")
    return vals


def _program(path: Path, header: dict, space: AxisSpace, interp: str, rows: list) -> Program:
    if not rows:
        raise OracleError(f"{path.name}: no blocks")
    name = path.name
    ops = sorted(k for k in header if re.fullmatch(r"operation\.\d+", k))
    touching = np.array(
        [
            re.search(r"\btouching=1\b", header[f"operation.{i}"]) is not None
            for i in range(len(ops))
        ]
    )

    def mat(key: str) -> np.ndarray:
        return np.stack([_floats(header, f"{key}.row{r}", 4, name) for r in range(4)])

    def comment_vec(key: str) -> np.ndarray:
        return np.array([_vec(r[3][key], f"{name}:{r[0]}") for r in rows])

    return Program(
        path=path,
        header=header,
        space=space,
        interpolation=interp,
        words=np.array([r[2] for r in rows]),
        code=np.array([r[1] for r in rows]),
        line=np.array([r[0] for r in rows]),
        t=np.array([float(r[3]["t"]) for r in rows]),
        op=np.array([int(r[3]["o"]) for r in rows]),
        point=np.array([int(r[3]["i"]) for r in rows]),
        kind=np.array([r[3]["k"] for r in rows]),
        p=comment_vec("p"),
        a=comment_vec("a"),
        ta=np.deg2rad([float(r[3]["ta"]) for r in rows]),
        lengths=_floats(header, "robot.lengths_mm", 3, name),
        base=mat("robot.base"),
        tool=mat("robot.tool"),
        joint_lo=_floats(header, "robot.joint_lo_rad", 6, name),
        joint_hi=_floats(header, "robot.joint_hi_rad", 6, name),
        body_radius=_floats(header, "robot.body_radius_mm", 3, name),
        path_mm=float(_floats(header, "tolerance.path_mm", 1, name)[0]),
        touching=touching,
    )


# =========================================================================== sampling


@dataclass(frozen=True, eq=False)
class Samples:
    """The motion of every block, sampled: block ``j`` (``j >= 1``) moves from block ``j - 1``'s
    words to its own, at ``s = 0, 1/n, ..., 1``. Row ``j - 1`` of every array is block ``j``.

    Attributes:
        mode: ``declared`` or ``word-linear``. s: ``(n + 1,)``.
        w: ``(M - 1, n + 1, 6)`` bending vectors, rad.
        tip, axis, ee: ``(M - 1, n + 1, 3)`` tool tip (mm), tool axis (unit) and end-effector
            origin (mm), part coordinates.
    """

    mode: str
    s: np.ndarray
    w: np.ndarray
    tip: np.ndarray
    axis: np.ndarray
    ee: np.ndarray


def sample(prog: Program, n: int = 16, mode: Mode = "declared") -> Samples:
    """Sample every block's motion at ``n + 1`` points (``n >= 16``).

    ``declared``: as the header's ``interpolation`` says; ``word-linear``: each axis word linear
    over the block (what a G-code controller does).
    """
    if n < 16:
        raise ValueError(f"n must be >= 16 samples per block, got {n}")
    if mode not in ("declared", "word-linear"):
        raise ValueError(f"unknown mode {mode!r}")
    s = np.linspace(0.0, 1.0, n + 1)
    a, b = prog.words[:-1, None, :], prog.words[1:, None, :]
    if mode == "declared" and prog.interpolation == "bending":
        wa, wb = prog.space.to_bending(a), prog.space.to_bending(b)
        w = wa + s[:, None] * (wb - wa)
    else:
        w = prog.space.to_bending(a + s[:, None] * (b - a))
    ee_frame = prog.base @ forward(w, prog.lengths)
    pose = ee_frame @ prog.tool
    return Samples(mode, s, w, pose[..., :3, 3], pose[..., :3, 2], ee_frame[..., :3, 3])


def _chunks(n: int, size: int) -> Iterator[slice]:
    for k in range(0, n, size):
        yield slice(k, min(n, k + size))


# =========================================================================== results


@dataclass(frozen=True, eq=False)
class Check:
    """One check's figures.

    Attributes:
        name: the check. figure: what ``worst`` measures (with unit).
        per_block: ``(M,)`` the block's worst figure (NaN where not judged).
        worst: the worst figure over the program (NaN if nothing was judged).
        limit: the bound ``worst`` is held to; ``ok``: it holds (``worst <= limit`` for
            ``sense = "max"``, ``>=`` for ``"min"``).
        block, s: where the worst figure is (block index, parameter), ``-1`` if none.
        where: one readable line. spacing_mm: the largest sample spacing of the judged points.
        extra: further figures by name.
    """

    name: str
    figure: str
    sense: Literal["max", "min"]
    per_block: np.ndarray
    worst: float
    limit: float
    block: int
    s: float
    where: str
    spacing_mm: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        if math.isnan(self.worst):
            return True
        return self.worst <= self.limit if self.sense == "max" else self.worst >= self.limit

    @property
    def violations(self) -> int:
        """Blocks whose figure breaks the limit."""
        pb = self.per_block[~np.isnan(self.per_block)]
        return int(np.sum(pb > self.limit) if self.sense == "max" else np.sum(pb < self.limit))


def _result(
    prog: Program,
    samples: Samples,
    name: str,
    figure: str,
    sense: Literal["max", "min"],
    fig: np.ndarray,
    limit: float,
    **kw: Any,
) -> Check:
    """Reduce ``(M - 1, n + 1)`` sample figures (NaN: not judged) to a :class:`Check`."""
    M = len(prog.code)
    per_block = np.full(M, np.nan)
    valid = ~np.all(np.isnan(fig), axis=1)
    if not valid.any():
        return Check(name, figure, sense, per_block, math.nan, limit, -1, math.nan, "", **kw)
    red = np.nanmax if sense == "max" else np.nanmin
    per_block[1:][valid] = red(fig[valid], axis=1)
    filled = np.where(np.isnan(fig), -np.inf if sense == "max" else np.inf, fig)
    flat = int(np.argmax(filled) if sense == "max" else np.argmin(filled))
    row, col = divmod(flat, fig.shape[1])
    block, s = row + 1, float(samples.s[col])
    worst = float(fig[row, col])
    text = (
        f"{prog.where(block)} s={s:.3f} (o={prog.op[block]} i={prog.point[block - 1]}->"
        f"{prog.point[block]} k={prog.kind[block - 1]}{prog.kind[block]}): {figure} {worst:.6g}"
    )
    return Check(name, figure, sense, per_block, worst, limit, block, s, text, **kw)


def _spacing(points: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Largest distance between consecutive samples ``(B, n + 1, ..., 3)`` of a block."""
    d = np.linalg.norm(np.diff(points, axis=1), axis=-1)
    if mask is not None:
        d = d[mask[:, 1:] & mask[:, :-1]]
    return float(d.max(initial=0.0))


# =========================================================================== 1. chord


def chords(prog: Program, pass_of: np.ndarray | None = None) -> list[tuple[int, int]]:
    """``(a, b)`` block indices of consecutive cut points of a pass: ``C`` blocks of one
    operation with only ``I`` blocks between them (and, if ``pass_of`` ``(M,)`` is given, the
    same tool-path pass).
    """
    cuts = np.flatnonzero(prog.kind == "C")
    out = []
    for a, b in itertools.pairwise(cuts):
        if prog.op[a] != prog.op[b] or not np.all(prog.kind[a + 1 : b] == "I"):
            continue
        if pass_of is not None and pass_of[a] != pass_of[b]:
            continue
        out.append((int(a), int(b)))
    return out


def _slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors ``(3,), (3,), (...) -> (..., 3)`` on the great circle from a to b."""
    om = math.acos(float(np.clip(a @ b, -1.0, 1.0)))
    if om < 1e-12:
        return np.broadcast_to(a, (*t.shape, 3)).copy()
    return (np.sin((1 - t) * om)[..., None] * a + np.sin(t * om)[..., None] * b) / math.sin(om)


def chord_deviation(
    prog: Program, samples: Samples, pass_of: np.ndarray | None = None
) -> tuple[Check, Check]:
    """Tip distance from the chord and axis angle from the slerped axis, between consecutive
    cut points (see :func:`chords`). Returns ``(position mm, axis deg)`` checks; the axis
    check's figure is ``angle - ta`` (deg), held to ``<= 0``. The position check's ``extra``
    holds the step of the bending vector per mm of tip between the two cut points (deg/mm),
    its largest value and its median: a branch change shows as a largest step far above the
    median.
    """
    n1 = len(samples.s)
    dev = np.full((len(prog.code) - 1, n1), np.nan)
    ang = np.full_like(dev, np.nan)
    over = np.full_like(dev, np.nan)
    pairs = chords(prog, pass_of)
    w_end = prog.space.to_bending(prog.words)
    steps = [
        math.degrees(float(np.linalg.norm(w_end[b] - w_end[a])))
        / max(float(np.linalg.norm(prog.p[b] - prog.p[a])), 1e-9)
        for a, b in pairs
    ]
    for a, b in pairs:
        pa, pb = prog.p[a], prog.p[b]
        tips = samples.tip[a:b]  # rows a..b-1 are blocks a+1..b
        d = pb - pa
        tau = np.clip(((tips - pa) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
        dev[a:b] = np.linalg.norm(tips - (pa + tau[..., None] * d), axis=-1)
        ua, ub = prog.a[a] / np.linalg.norm(prog.a[a]), prog.a[b] / np.linalg.norm(prog.a[b])
        ref = _slerp(ua, ub, tau)
        cos = np.clip(np.sum(ref * samples.axis[a:b], axis=-1), -1.0, 1.0)
        ang[a:b] = np.degrees(np.arccos(cos))
        over[a:b] = ang[a:b] - math.degrees(min(prog.ta[a], prog.ta[b]))
    mask = ~np.isnan(dev)
    pos = _result(
        prog,
        samples,
        "chord",
        "tip from chord mm",
        "max",
        dev,
        prog.path_mm,
        spacing_mm=_spacing(samples.tip, mask),
        extra={
            "w_step_deg_per_mm_max": max(steps, default=math.nan),
            "w_step_deg_per_mm_median": float(np.median(steps)) if steps else math.nan,
        },
    )
    worst_over = float(np.nanmax(over)) if mask.any() else math.nan
    axis = _result(
        prog,
        samples,
        "chord_axis",
        "axis from slerp deg",
        "max",
        over,
        0.0,
        extra={
            "worst_angle_deg": float(np.nanmax(ang)) if mask.any() else math.nan,
            "worst_over_ta_deg": worst_over,
        },
    )
    return pos, axis


# =========================================================================== meshes


@dataclass(frozen=True, eq=False)
class Scene:
    """What the motion is judged against, in part coordinates.

    Attributes:
        part: the part mesh or None. include_part: the part is keep-out for the body.
        keep_outs: signed-distance functions ``(K, 3) -> (K,)`` mm (positive in free space).
        tool_type, tool_radius: the tool (mm). gouge_mm: allowed tool penetration.
        clearance_mm: the job's body margin (reported, the check holds ``>= 0``).
        pass_of: ``(M,)`` tool-path pass of each block (from the job's tool path), or None.
        toolpath_error_mm: largest distance of a point target from the job's tool path.
    """

    part: trimesh.Trimesh | None
    include_part: bool
    keep_outs: tuple[Any, ...]
    tool_type: str
    tool_radius: float
    gouge_mm: float
    clearance_mm: float = 0.0
    pass_of: np.ndarray | None = None
    toolpath_error_mm: float = math.nan

    @classmethod
    def from_job(cls, job_path: str | Path, prog: Program | None = None) -> Scene:
        """Build from a job file; with ``prog``, cross-check its point targets against the
        job's tool path (``hrsa_cam.toolpath.build``) and take the passes from it."""
        from hrsa_cam.job import load_job

        job = load_job(job_path)
        if prog is not None and prog.header.get("job.sha256") not in (job.sha256, "none"):
            raise OracleError(f"{prog.path.name}: made from another job file than {job_path}")
        spec = job.spec
        tol = spec.tolerances
        gouge_mm = getattr(tol, "gouge_mm", None) or tol.path_mm
        keep = tuple(
            keep_out_distance(ko, Path(job_path).parent) for ko in spec.confinement.keep_out
        )
        pass_of, err = (None, math.nan) if prog is None else _toolpath_passes(prog, job)
        return cls(
            part=job.part,
            include_part=spec.confinement.include_part,
            keep_outs=keep,
            tool_type=spec.robot.tool.type,
            tool_radius=float(spec.robot.tool.radius_mm),
            gouge_mm=float(gouge_mm),
            clearance_mm=float(spec.confinement.clearance_mm),
            pass_of=pass_of,
            toolpath_error_mm=err,
        )


def _toolpath_passes(prog: Program, job: Any) -> tuple[np.ndarray, float]:
    """Per block the job's tool-path pass (``-1`` off the path), and the largest distance of a
    point target from the job's tool path.

    The program's point targets, in order, are matched to the job's tool-path points in order
    (a target within 1e-6 mm of the next point is that point; repeated points may be skipped);
    a target that is not is a point the planner inserted, and must lie on the chord between
    the last matched point and the next one (its distance from that segment counts). A pass
    split (retract, link and approach targets, then the last cut point again) is no chord
    point: its retract and approach must lie on the tool axis through that cut point (their
    distance from that line counts), the link may lie anywhere (the body checks judge it).
    """
    from hrsa_cam import toolpath

    pass_of = np.full(len(prog.code), -1)
    err = 0.0
    for o, op in enumerate(job.operations):
        tp = toolpath.build(op, job)
        sel = np.flatnonzero((prog.op == o) & (prog.point >= 0) & np.isin(prog.kind, list("CARL")))
        pos, n, j = tp.positions, len(tp.positions), 0
        split = _split_moves(prog, sel)
        for b in sel:
            p = prog.p[b]
            if b in split and 0 < j < n:
                # The tool axis at the split's cut point from the job's own axes (slerped along
                # the chord the point was checked to lie on), not the program's written axis.
                c, a0, a1 = prog.p[split[b]], pos[j - 1], pos[j]
                d = a1 - a0
                t = float(np.clip((c - a0) @ d / max(float(d @ d), 1e-300), 0.0, 1.0))
                ax = _slerp(tp.axes[j - 1], tp.axes[j], np.array(t))
                off = p - c
                along = off - (off @ ax) * ax
                err = max(err, 0.0 if prog.kind[b] == "L" else float(np.linalg.norm(along)))
                continue
            while (
                0 < j < n - 1
                and np.linalg.norm(pos[j] - pos[j - 1]) < 1e-9
                and (np.linalg.norm(p - pos[j]) > 1e-6)
            ):
                j += 1  # a repeated point the program did not write
            if j < n and np.linalg.norm(p - pos[j]) <= 1e-6:
                err = max(err, float(np.linalg.norm(p - pos[j])))
                pass_of[b] = tp.passes[j] + 1_000_000 * o
                j += 1
                continue
            if j == 0 or j >= n:
                raise OracleError(f"{prog.path.name}: operation {o}: a target off its tool path")
            a, c = pos[j - 1], pos[j]
            d = c - a
            t = float(np.clip((p - a) @ d / max(float(d @ d), 1e-300), 0.0, 1.0))
            err = max(err, float(np.linalg.norm(p - (a + t * d))))
            pass_of[b] = tp.passes[j if prog.kind[b] != "C" else j - 1] + 1_000_000 * o
    return pass_of, err


def _split_moves(prog: Program, sel: np.ndarray) -> dict[int, int]:
    """The blocks of ``sel`` (point targets in program order) that belong to a pass split:
    a run of retract, link and approach targets (``R``, ``L``, ``A``) between a cut target and
    a cut target at the same position (within 1e-6 mm). Maps each to that cut block."""
    out: dict[int, int] = {}
    kinds = prog.kind[sel]
    for k in np.flatnonzero((kinds[:-1] == "C") & (kinds[1:] == "R")).tolist():
        m = k + 1
        while m < len(sel) and kinds[m] in ("R", "L", "A"):
            m += 1
        if m >= len(sel) or kinds[m] != "C":
            continue
        if np.linalg.norm(prog.p[sel[m]] - prog.p[sel[k]]) <= 1e-6:
            out.update({int(b): int(sel[k]) for b in sel[k + 1 : m]})
    return out


def keep_out_distance(ko: Any, base_dir: Path) -> Any:
    """A signed-distance function of a keep-out spec (positive in free space), mm."""
    if ko.type == "box":
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("xyz", ko.rpy_deg, degrees=True).as_matrix()
        c, half = np.array(ko.center_mm), np.array(ko.size_mm) / 2

        def box(p: np.ndarray) -> np.ndarray:
            q = np.abs((p - c) @ R) - half
            return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)

        return box
    if ko.type in ("cylinder", "bore"):
        p0, p1, r = np.array(ko.p0_mm), np.array(ko.p1_mm), float(ko.radius_mm)
        axis = (p1 - p0) / np.linalg.norm(p1 - p0)
        length = float(np.linalg.norm(p1 - p0))
        inside_free = ko.type == "bore"

        def cyl(p: np.ndarray) -> np.ndarray:
            t = (p - p0) @ axis
            rho = np.linalg.norm(p - p0 - t[:, None] * axis, axis=-1)
            # the keep-out in the meridian half-plane is {qa <= 0, qb <= 0}: a 2-D box distance
            qa = r - rho if inside_free else rho - r
            qb = np.abs(t - length / 2) - length / 2
            out = np.hypot(np.maximum(qa, 0), np.maximum(qb, 0))
            return out + np.minimum(np.maximum(qa, qb), 0)

        return cyl
    from hrsa_cam.mesh import load_mesh

    mesh = load_mesh(base_dir / ko.mesh, scale=ko.factor(), pose=ko.pose.matrix())
    return lambda p: mesh_distance(mesh, p)[0]


def mesh_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance (negative inside, sign by winding number) and closest points:
    ``(K, 3) -> (K,), (K, 3)`` mm (libigl; chunks of 200k points)."""
    V = np.ascontiguousarray(mesh.vertices, dtype=float)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
    d = np.empty(len(points))
    c = np.empty((len(points), 3))
    for sl in _chunks(len(points), 200_000):
        s, _, cp, _ = igl.signed_distance(
            points[sl], V, F, sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER
        )
        d[sl], c[sl] = s, cp
    return d, c


def _aabb_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Distance of ``(K, 3)`` points from the mesh's bounding box, mm (0 inside): a lower bound
    of the distance from the mesh."""
    lo, hi = mesh.bounds
    return np.linalg.norm(np.maximum(np.maximum(lo - points, points - hi), 0.0), axis=-1)


def _near_distance(
    mesh: trimesh.Trimesh, points: np.ndarray, cap: float
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance and closest points of ``(K, 3)`` points; points farther than ``cap``
    from the mesh's box get the box distance (a lower bound, ``> cap``) and NaN closest points.
    """
    d = _aabb_distance(mesh, points)
    c = np.full(points.shape, np.nan)
    near = d <= cap
    if near.any():
        d[near], c[near] = mesh_distance(mesh, points[near])
    return d, c


# =========================================================================== 2. gouge


def _disk(radius: float, rim_mm: float, rings: int = 8) -> np.ndarray:
    """``(K, 2)`` points of a disk of ``radius``: the centre, ``rings - 1`` inner rings (radial
    and tangential spacing at most ``radius / rings``) and the rim (spacing at most ``rim_mm``).
    """
    pts = [np.zeros((1, 2))]
    for j in range(1, rings + 1):
        rho = radius * j / rings
        step = rim_mm if j == rings else radius / rings
        m = max(8, math.ceil(2 * math.pi * rho / step))
        phi = 2 * math.pi * np.arange(m) / m
        pts.append(rho * np.stack([np.cos(phi), np.sin(phi)], axis=1))
    return np.concatenate(pts)


def _perp(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(..., 3)`` completing ``axis`` to an orthonormal frame."""
    ref = np.where(np.abs(axis[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = ref - np.sum(ref * axis, axis=-1, keepdims=True) * axis
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, np.cross(axis, e1)


def _tool_points(scene: Scene, tip: np.ndarray, axis: np.ndarray, ee: np.ndarray, step: float):
    """Points of the tool solid at ``(K, 3)`` samples and the clearance each needs:
    ``(K, P, 3)`` points, ``(P,)`` or ``(K, P)`` required signed distance (mm)."""
    r = scene.tool_radius
    if scene.tool_type == "flat" and r > 0:
        d2 = _disk(r, step)
        e1, e2 = _perp(axis)
        pts = tip[:, None] + d2[:, 0, None] * e1[:, None] + d2[:, 1, None] * e2[:, None]
        need = np.zeros(len(d2))
    else:
        pts, need = tip[:, None], np.full(1, r)
    shank = np.linalg.norm(ee - tip, axis=-1).max(initial=0.0)
    if shank > 1e-9:
        m = max(2, math.ceil(shank / step) + 1)
        f = np.linspace(0.0, 1.0, m)[1:]
        sp = tip[:, None] + f[:, None] * (ee - tip)[:, None]
        pts = np.concatenate([pts, sp], axis=1)
        need = np.concatenate([need, np.full(len(f), r)])
    return pts, need


def gouge(prog: Program, samples: Samples, scene: Scene, chunk: int = 4000) -> Check:
    """How much closer than allowed the tool solid comes to the part, at every sample of every
    block (passes and moves): ``need - signed distance`` (mm), held to ``scene.gouge_mm``.

    ``need`` is the tool radius for the tip sphere (ball, probe, camera) and the shank, 0 for
    the points of a flat end's disk. The disk's rim is sampled every ``gouge_mm`` mm and its
    inside on 7 rings ``radius / 8`` apart; the shank every ``gouge_mm`` mm: between samples
    the figure can exceed the sampled one by at most half the spacing (``extra``).
    """
    B, n1 = samples.tip.shape[:2]
    fig = np.full((B, n1), np.nan)
    if scene.part is None:
        return _result(prog, samples, "gouge", "too close mm", "max", fig, scene.gouge_mm)
    step = scene.gouge_mm
    tip, axis, ee = (x.reshape(-1, 3) for x in (samples.tip, samples.axis, samples.ee))
    flat = np.empty(len(tip))
    cap = scene.tool_radius + 1.0
    for sl in _chunks(len(tip), chunk):
        pts, need = _tool_points(scene, tip[sl], axis[sl], ee[sl], step)
        d, _ = _near_distance(scene.part, pts.reshape(-1, 3), cap)
        flat[sl] = np.max(need - d.reshape(pts.shape[:2]), axis=1)
    fig[:] = flat.reshape(B, n1)
    return _result(
        prog,
        samples,
        "gouge",
        "too close mm",
        "max",
        fig,
        scene.gouge_mm,
        spacing_mm=_spacing(samples.tip),
        extra={"tool_sample_mm": step, "disk_ring_mm": scene.tool_radius / 8},
    )


# =========================================================================== 3. clearance


def _touching_blocks(prog: Program) -> np.ndarray:
    """``(M - 1,)``: block ``j`` belongs to an operation whose cutting points touch the part."""
    return prog.touching[prog.op[1:]] | prog.touching[prog.op[:-1]]


def body_clearance(
    prog: Program,
    samples: Samples,
    scene: Scene,
    per_section: int = 32,
    exempt_margin_mm: float = 1.0,
    chunk: int = 1500,
) -> Check:
    """Minimum over the backbone of (distance to the part and the keep-outs) minus the body
    radius, mm, at every sample; held to ``>= 0`` (``extra["margin_mm"]``: the job's
    ``clearance_mm``, reported).

    Where the body's end can touch (a block of a touching operation, the tip within ``body
    radius + exempt_margin_mm`` of the part), a backbone point is exempt from the part (never
    from the keep-outs) only if it lies within ``reach + body radius`` of the tip and its
    closest part point within ``reach`` of the contact point (the part point closest to the
    tip), ``reach = tool radius + exempt_margin_mm``: the body at the tool may touch the part
    beside the contact, never through material elsewhere. Backbone points
    are ``per_section`` per section; between them (spacing ``extra["backbone_mm"]``) and
    between samples the figure can be lower by at most half the spacing.
    """
    B, n1 = samples.tip.shape[:2]
    if not scene.keep_outs and (scene.part is None or not scene.include_part):
        fig = np.full((B, n1), np.nan)
        return _result(prog, samples, "clearance", "body clearance mm", "min", fig, 0.0)
    w = samples.w.reshape(-1, 6)
    tip = samples.tip.reshape(-1, 3)
    exempt_sample = np.repeat(_touching_blocks(prog), n1)
    radius = np.repeat(prog.body_radius, per_section)
    # exact distances (and closest points) wherever a point can be exempt or near the margin
    rb = float(prog.body_radius.max())
    cap = 2 * rb + scene.tool_radius + 2 * exempt_margin_mm + scene.clearance_mm + 5.0
    out = np.empty(len(w))
    for sl in _chunks(len(w), chunk):
        bb = backbone_points(w[sl], prog.lengths, per_section).reshape(-1, 3 * per_section, 3)
        bb = bb @ prog.base[:3, :3].T + prog.base[:3, 3]
        out[sl] = _clearance_chunk(
            scene, bb, tip[sl], exempt_sample[sl], radius, cap, exempt_margin_mm
        )
    fig = out.reshape(B, n1)
    L = float(prog.lengths.max()) / (per_section - 1)
    return _result(
        prog,
        samples,
        "clearance",
        "body clearance mm",
        "min",
        fig,
        0.0,
        spacing_mm=_spacing(backbone_points(samples.w, prog.lengths, 2)[..., 1, :]),
        extra={
            "margin_mm": scene.clearance_mm,
            "backbone_mm": L,
            "below_margin_samples": float(np.sum(out < scene.clearance_mm)),
        },
    )


def _clearance_chunk(
    scene: Scene,
    bb: np.ndarray,
    tip: np.ndarray,
    exempt: np.ndarray,
    radius: np.ndarray,
    cap: float,
    margin: float,
) -> np.ndarray:
    """``(K, P, 3)`` backbone points of ``K`` samples -> ``(K,)`` minimum clearance, mm."""
    K, P = bb.shape[:2]
    flat = bb.reshape(-1, 3)
    d = np.full(len(flat), np.inf)
    for f in scene.keep_outs:
        d = np.minimum(d, f(flat))
    if scene.part is not None and scene.include_part:
        dp, cp = _near_distance(scene.part, flat, cap)
        dp, cp = dp.reshape(K, P), cp.reshape(K, P, 3)
        if exempt.any():
            reach = scene.tool_radius + margin
            dt, contact = mesh_distance(scene.part, tip[exempt])
            near = np.linalg.norm(cp[exempt] - contact[:, None], axis=-1)
            # NaN closest points (far from the part) compare False: never exempt
            free = (near <= reach) & (dt[:, None] <= float(radius.max()) + margin)
            # ... and only the body at the tool: backbone within reach + body radius of the tip
            free &= np.linalg.norm(bb[exempt] - tip[exempt][:, None], axis=-1) <= reach + radius
            sub = dp[exempt]
            sub[free] = np.inf
            dp[exempt] = sub
        d = np.minimum(d, dp.reshape(-1))
    return np.min(d.reshape(K, P) - radius, axis=1)


# =========================================================================== 4. limits


def joint_limits(prog: Program, samples: Samples, slack_deg: float = 1e-5) -> Check:
    """How far (deg) each sample's joints are beyond the recorded limits, for the best of the
    joint representations of its bending vector (``(qd, qb)``, ``(qd +- pi, -qb)``, ``qd +-
    2 pi``; any ``qd`` on a straight section); held to ``slack_deg`` (the words' rounding)."""
    w = samples.w
    u, v = w[..., 0::2], w[..., 1::2]
    theta, phi = np.hypot(u, v), np.arctan2(v, u)
    lo_d, lo_b = prog.joint_lo[0::2], prog.joint_lo[1::2]
    hi_d, hi_b = prog.joint_hi[0::2], prog.joint_hi[1::2]
    best = np.full(theta.shape, np.inf)
    for shift, sign in ((0, 1), (2 * math.pi, 1), (-2 * math.pi, 1), (math.pi, -1), (-math.pi, -1)):
        qd, qb = phi + shift, sign * theta
        over = np.maximum.reduce([lo_d - qd, qd - hi_d, lo_b - qb, qb - hi_b, np.zeros_like(qd)])
        best = np.minimum(best, over)
    straight = theta < 1e-12
    best = np.where(straight, np.maximum.reduce([lo_b, -hi_b, 0 * lo_b]) + 0 * theta, best)
    fig = np.degrees(best.max(axis=-1))
    return _result(
        prog,
        samples,
        "limits",
        "beyond limits deg",
        "max",
        fig,
        slack_deg,
        extra={"max_qb_deg": float(np.degrees(theta.max(initial=0.0)))},
    )


# =========================================================================== everything


@dataclass(frozen=True, eq=False)
class Report:
    """All checks of one program. ``checks`` by name; ``ok`` when every check holds."""

    program: Program
    samples_per_block: int
    checks: dict[str, Check]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks.values())

    def failing(self) -> list[str]:
        """One line per failing check."""
        return [f"{k}: {c.where} (limit {c.limit:g})" for k, c in self.checks.items() if not c.ok]


def check_program(
    program: str | Path | Program,
    job: str | Path | None = None,
    n: int = 16,
    modes: tuple[Mode, ...] = ("declared", "word-linear"),
    exempt_margin_mm: float = 1.0,
) -> Report:
    """Run every check: chord and axis in each mode (``chord.declared``, ...); with the job,
    gouge and body clearance along the declared interpolation; limits in each mode."""
    prog = program if isinstance(program, Program) else read_program(program)
    scene = Scene.from_job(job, prog) if job is not None else None
    checks: dict[str, Check] = {}
    for mode in modes:
        smp = sample(prog, n, mode)
        pos, ax = chord_deviation(prog, smp, None if scene is None else scene.pass_of)
        checks[f"chord.{mode}"], checks[f"axis.{mode}"] = pos, ax
        checks[f"limits.{mode}"] = joint_limits(prog, smp)
        if scene is not None and mode == "declared":
            checks["gouge"] = gouge(prog, smp, scene)
            checks["clearance"] = body_clearance(
                prog, smp, scene, exempt_margin_mm=exempt_margin_mm
            )
    return Report(prog, n, checks)
