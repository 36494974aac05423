"""A LinuxCNC machine configuration from a job: INI and HAL for a trivkins machine.

The machine has one joint per axis word, joint ``i`` = axis ``i`` (trivkins), and the HAL loops
every joint's position command back as its feedback (no drives: a simulator, or the place to
connect real tendon drives). What the axis words carry is the *axis space*:

- ``"bending"``: ``X Y Z A B C = u1 v1 u2 v2 u3 v3`` in degrees. The robot's rate limits are on
  these components, so the axis limits are the robot's, converted to degrees. The joint limits
  are a disc per section, ``|(u, v)| <= qb_max`` (cut to a sector if ``qd`` is limited); a
  controller's soft limits are a box, so the box around that set is written and the disc stays
  the planner's and ``hrsa verify``'s to keep.
- ``"tendons"``: ``X Y Z A B C U V W`` = the nine tendon displacements
  (:func:`hrsa_cam.kinematics.tendon_displacements`, section 1's three tendons first), mm.
  Tendon travel is linear in the bending vector, ``d = M w``, so a tendon's speed is at most
  ``sum_j |M_ij| vel_j`` (and the same for acceleration), and its travel is the support
  function of the joint-limit set in the direction of row ``i``.
- ``"joints"``: ``X Y Z A B C = qd1 qb1 qd2 qb2 qd3 qb3`` in degrees (the program format 1
  words). Soft limits are the joint limits. The robot's rate limits bound no ``qd`` rate
  (``qd_dot = |w_dot x w| / |w|^2`` grows without bound as a section straightens) and a
  section that crosses ``qd = +-90 deg`` flips ``qb``'s sign within one block, so no honest
  joint-space rate limit lets such a program run as timed: the axes get
  :data:`JOINT_WORD_VEL_DEG_S` and :data:`JOINT_WORD_ACC_DEG_S2`, limits that do not bind,
  and the program's own time law is the only rate limit. Kept to run format-1 programs.

Path control: the start-up code is ``G21 G90 G61`` (exact path); a format-2 program then sets
its own blending, ``G64 P<p>`` with ``p`` a quarter of its tightest tolerance in word units
(``hrsa_cam.program.blend_tolerance``): in exact-path mode LinuxCNC stops at every block end
that is not collinear with the next (+11 % on fig8_line). LinuxCNC 2.9 applies ``P`` to the
X Y Z part of a parabolic blend only (``tp.c``: the blend velocity comes from the angle
between the X Y Z unit vectors; tangency checks and arc blends are off when A B C U V W
move), so with six or nine words ``P`` bounds little: the block placement bounds the blends
instead (``hrsa_cam.blocks``: short blocks at rest points, split corners).

LinuxCNC ramps between blocks with the axis acceleration (trapezoids, not jerk-limited, half
the acceleration inside a parabolic blend): where a program's blocks change velocity by close
to ``acceleration x block duration`` (the first and last blocks of a rest-to-rest move), the
controller with the robot's own limits takes longer than the block durations say (bore_inspect:
+17 % at ``acc_factor`` 1, +1.2 % at 4, +0.67 % at 8). ``acc_factor`` raises the controller's
limits (:data:`DEFAULT_ACC_FACTOR` for ``hrsa linuxcnc``); the program's time law, which keeps
the robot's limits and which ``hrsa verify`` checks, then stays the only bound on the real
rates.

Units: the INI declares ``LINEAR_UNITS = mm`` and ``ANGULAR_UNITS = degree`` so that a word's
number reaches the joint unchanged, whatever the letter (``X`` may carry degrees, ``A`` mm).
"""

from __future__ import annotations

import configparser
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from . import kinematics as kin
from .blocks import CONTROLLER_ACC_FACTOR
from .exceptions import InputError
from .io import atomic_write_text
from .robot import Robot

AxisSpaceName = Literal["bending", "tendons", "joints"]

#: The axis spaces, the default first.
SPACES: tuple[str, ...] = ("bending", "tendons", "joints")

#: ``hrsa linuxcnc``'s controller acceleration limits, x the robot's: enough headroom for
#: LinuxCNC's planner to execute the blocks in their durations (see the module notes); the
#: block placement assumes this machine when it bounds the controller's blends.
DEFAULT_ACC_FACTOR = CONTROLLER_ACC_FACTOR

#: Servo period of the written machine, ns (the program's rounding of times is 1 us).
SERVO_PERIOD_NS = 1_000_000

#: Task cycle, s: how often the task polls (dwell resolution).
TASK_CYCLE_S = 0.001

#: Rate limits for ``qd/qb`` words, deg/s and deg/s^2: high enough never to bind (the example
#: programs reach 2600 deg/s where a section crosses ``qd = +-90``).
JOINT_WORD_VEL_DEG_S = 1.0e5
JOINT_WORD_ACC_DEG_S2 = 1.0e8

#: Axis letters in trivkins order, for 6 and 9 axes.
LETTERS_6: tuple[str, ...] = ("X", "Y", "Z", "A", "B", "C")
LETTERS_9: tuple[str, ...] = ("X", "Y", "Z", "A", "B", "C", "U", "V", "W")

#: The interpreter's start-up code: mm, absolute, and exact path (see the module notes).
DEFAULT_STARTUP_CODE = "G21 G90 G61"

#: File names inside a configuration directory.
INI_NAME = "hrsa.ini"
HAL_NAME = "hrsa.hal"
TOOL_TABLE_NAME = "hrsa.tbl"
VAR_NAME = "hrsa.var"


# --------------------------------------------------------------------------- limits


def _sector_support(direction: np.ndarray, qd_range: np.ndarray, qb_range: np.ndarray) -> float:
    """Largest ``direction . (u, v)`` over one section's joint-limit set, exactly.

    The set is ``{qb (cos qd, sin qd)}`` for ``qd`` and ``qb`` in their ranges (rad). For a
    fixed ``qd`` the function is linear in ``qb`` (extremes at the range ends); for a fixed
    ``qb`` it is ``qb |d| cos(qd - phi)`` (extremes at the ends or where ``qd = phi + k pi``).

    Args:
        direction: ``(2,)``. qd_range, qb_range: ``(lo, hi)`` rad.
    """
    phi = math.atan2(float(direction[1]), float(direction[0]))
    lo, hi = float(qd_range[0]), float(qd_range[1])
    cands = [lo, hi]
    for k in range(-3, 4):
        a = phi + k * math.pi
        if lo <= a <= hi:
            cands.append(a)
    qd = np.array(cands)[:, None]
    qb = np.array([float(qb_range[0]), float(qb_range[1])])[None, :]
    vals = qb * (direction[0] * np.cos(qd) + direction[1] * np.sin(qd))
    return float(vals.max())


def tendon_matrix(layout: kin.TendonLayout | None = None) -> np.ndarray:
    """``(n_tendons, 6)`` matrix ``M`` with ``tendon_displacements(w).reshape(-1) = M w`` (mm/rad),
    tendons in the order section 1's, section 2's, section 3's."""
    eye = np.eye(6)
    return kin.tendon_displacements(eye, layout).reshape(6, -1).T.copy()


@dataclass(frozen=True, eq=False)
class AxisSpace:
    """What the axis words carry, with the limits a controller applies to them.

    Attributes:
        name: ``"bending"``, ``"tendons"`` or ``"joints"``.
        letters: axis letters, ``(n,)`` (6 or 9). quantities: what each carries (``u1``...,
            ``qd1``..., ``s1_t1``...). unit: ``"deg"`` or ``"mm"``.
        lo, hi: ``(n,)`` soft limits, in the unit. vel, acc: ``(n,)`` limits, unit/s, unit/s^2.
        matrix: ``(n, 6)`` for linear spaces: axis values = ``matrix @ w`` (w in rad); None for
            ``"joints"``.
    """

    name: str
    letters: tuple[str, ...]
    quantities: tuple[str, ...]
    unit: str
    lo: np.ndarray
    hi: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    matrix: np.ndarray | None = field(default=None)

    @classmethod
    def from_robot(
        cls,
        robot: Robot,
        space: str = "bending",
        layout: kin.TendonLayout | None = None,
    ) -> AxisSpace:
        """The axis space ``space`` of ``robot`` (``layout``: tendons, default layout if None)."""
        if space == "bending":
            return _bending_space(robot)
        if space == "tendons":
            return _tendon_space(robot, layout or kin.TendonLayout())
        if space == "joints":
            return _joint_space(robot)
        raise InputError(f"expected one of {', '.join(SPACES)}, got {space!r}", where="axes")

    def to_bending(self, values: np.ndarray) -> np.ndarray:
        """Axis values ``(..., n)`` in the space's unit -> bending vectors ``(..., 6)``, rad.

        Tendons: the least-squares inverse of ``matrix`` (exact for values that came from a
        bending vector: the map has rank 6).
        """
        values = np.asarray(values, dtype=float)
        if self.name == "joints":
            return kin.to_bending_vector(np.radians(values))
        if self.name == "bending":
            return np.radians(values)
        assert self.matrix is not None
        pinv = np.linalg.pinv(self.matrix)
        return values @ pinv.T

    def from_bending(self, w: np.ndarray) -> np.ndarray:
        """Bending vectors ``(..., 6)``, rad -> axis values ``(..., n)`` (joints: folded)."""
        w = np.asarray(w, dtype=float)
        if self.name == "joints":
            return np.degrees(kin.from_bending_vector(w))
        assert self.matrix is not None
        return w @ self.matrix.T


def _qranges(robot: Robot, k: int) -> tuple[np.ndarray, np.ndarray]:
    return robot.joint_limits[2 * k], robot.joint_limits[2 * k + 1]


def _bending_space(robot: Robot) -> AxisSpace:
    lo, hi = np.empty(6), np.empty(6)
    for k in range(3):
        qd_r, qb_r = _qranges(robot, k)
        for j, e in enumerate(np.eye(2)):
            hi[2 * k + j] = _sector_support(e, qd_r, qb_r)
            lo[2 * k + j] = -_sector_support(-e, qd_r, qb_r)
    return AxisSpace(
        "bending",
        LETTERS_6,
        ("u1", "v1", "u2", "v2", "u3", "v3"),
        "deg",
        np.degrees(lo),
        np.degrees(hi),
        np.degrees(robot.vel_limit),
        np.degrees(robot.acc_limit),
        np.degrees(np.eye(6)),
    )


def _tendon_space(robot: Robot, layout: kin.TendonLayout) -> AxisSpace:
    M = tendon_matrix(layout)
    n = M.shape[0]
    if n != 9:
        raise InputError(f"expected 3 tendons per section (9 axes), got {n}", where="layout")
    lo, hi = np.zeros(n), np.zeros(n)
    for k in range(3):
        qd_r, qb_r = _qranges(robot, k)
        for i in range(n):
            a = M[i, 2 * k : 2 * k + 2]
            if np.any(a != 0.0):
                hi[i] += _sector_support(a, qd_r, qb_r)
                lo[i] -= _sector_support(-a, qd_r, qb_r)
    absM = np.abs(M)
    m = len(layout.angles[0])
    names = tuple(f"s{k + 1}_t{i + 1}" for k in range(3) for i in range(m))
    return AxisSpace(
        "tendons", LETTERS_9, names, "mm", lo, hi, absM @ robot.vel_limit, absM @ robot.acc_limit, M
    )


def _joint_space(robot: Robot) -> AxisSpace:
    return AxisSpace(
        "joints",
        LETTERS_6,
        ("qd1", "qb1", "qd2", "qb2", "qd3", "qb3"),
        "deg",
        np.degrees(robot.joint_limits[:, 0]),
        np.degrees(robot.joint_limits[:, 1]),
        np.full(6, JOINT_WORD_VEL_DEG_S),
        np.full(6, JOINT_WORD_ACC_DEG_S2),
    )


# --------------------------------------------------------------------------- files


def _g(x: float) -> str:
    """A number for the INI: shortest round trip, no exponent surprises for LinuxCNC."""
    return f"{x:.10g}" if abs(x) >= 1e-4 or x == 0.0 else f"{x:.6e}"


@dataclass(frozen=True)
class MachineConfig:
    """The files of a LinuxCNC configuration directory, as text.

    Attributes:
        name: machine name (the job's). space: the :class:`AxisSpace`.
        ini, hal: the INI and HAL texts. tool_table: a one-tool table (LinuxCNC wants one).
    """

    name: str
    space: AxisSpace
    ini: str
    hal: str
    tool_table: str

    @classmethod
    def from_robot(
        cls,
        robot: Robot,
        name: str,
        space: str = "bending",
        *,
        display: str = "axis",
        extra_halfiles: Sequence[str] = (),
        startup_code: str = DEFAULT_STARTUP_CODE,
        layout: kin.TendonLayout | None = None,
        acc_factor: float = 1.0,
    ) -> MachineConfig:
        """The configuration for ``robot`` with axis space ``space``.

        Args:
            display: the user interface LinuxCNC starts (``axis``; a test passes a script).
            extra_halfiles: HAL files loaded after ``hrsa.hal`` (a sampler, real drives).
            startup_code: the interpreter's ``RS274NGC_STARTUP_CODE``.
            acc_factor: the controller's acceleration limits are this times the robot's
                (1: the robot's own; see the module notes on blending).
        """
        if not acc_factor >= 1.0:
            raise InputError(f"must be >= 1, got {acc_factor}", where="acc_factor")
        ax = AxisSpace.from_robot(robot, space, layout)
        ini = _ini_text(ax, name, display, extra_halfiles, startup_code, acc_factor)
        return cls(name, ax, ini, _hal_text(ax), "T1 P1 D0 Z0 ;no tool\n")

    def write(self, outdir: str | os.PathLike) -> list[Path]:
        """Write ``hrsa.ini``, ``hrsa.hal`` and ``hrsa.tbl`` into ``outdir`` (each whole or not
        at all). Returns the paths."""
        out = Path(outdir)
        paths = [out / INI_NAME, out / HAL_NAME, out / TOOL_TABLE_NAME]
        for path, text in zip(paths, (self.ini, self.hal, self.tool_table), strict=True):
            atomic_write_text(path, text)
        return paths


def _ini_text(
    ax: AxisSpace,
    name: str,
    display: str,
    extra_halfiles: Sequence[str],
    startup_code: str,
    acc_factor: float,
) -> str:
    n = len(ax.letters)
    acc = ax.acc * acc_factor
    words = " ".join(f"{a}={q}" for a, q in zip(ax.letters, ax.quantities, strict=True))
    lines = [
        f"# LinuxCNC configuration written by hrsa-cam for job {name}.",
        f"# Axis words: {words} ({ax.unit}); joint i = axis i (trivkins).",
        f"# Limits from the robot's limits in the {ax.name} space (see hrsa_cam/linuxcnc.py).",
        "",
        "[EMC]",
        "VERSION = 1.1",
        f"MACHINE = hrsa-{name}",
        "DEBUG = 0",
        "",
        "[DISPLAY]",
        f"DISPLAY = {display}",
        "CYCLE_TIME = 0.100",
        f"GEOMETRY = {''.join(ax.letters)}",
        "POSITION_OFFSET = RELATIVE",
        "POSITION_FEEDBACK = COMMANDED",
        "MAX_FEED_OVERRIDE = 1.0",
        "",
        "[RS274NGC]",
        f"PARAMETER_FILE = {VAR_NAME}",
        f"RS274NGC_STARTUP_CODE = {startup_code}",
        "",
        "[EMCMOT]",
        "EMCMOT = motmod",
        "COMM_TIMEOUT = 1.0",
        f"SERVO_PERIOD = {SERVO_PERIOD_NS}",
        "",
        "[TASK]",
        "TASK = milltask",
        f"CYCLE_TIME = {TASK_CYCLE_S}",
        "",
        "[EMCIO]",
        "EMCIO = io",
        "CYCLE_TIME = 0.100",
        f"TOOL_TABLE = {TOOL_TABLE_NAME}",
        "",
        "[HAL]",
        f"HALFILE = {HAL_NAME}",
        *(f"HALFILE = {h}" for h in extra_halfiles),
        "",
        "[TRAJ]",
        f"COORDINATES = {' '.join(ax.letters)}",
        "LINEAR_UNITS = mm",
        "ANGULAR_UNITS = degree",
        f"MAX_LINEAR_VELOCITY = {_g(float(ax.vel.max()))}",
        f"MAX_LINEAR_ACCELERATION = {_g(float(acc.max()))}",
        f"MAX_ANGULAR_VELOCITY = {_g(float(ax.vel.max()))}",
        f"MAX_ANGULAR_ACCELERATION = {_g(float(acc.max()))}",
        f"DEFAULT_LINEAR_VELOCITY = {_g(float(ax.vel.min()))}",
        f"DEFAULT_ANGULAR_VELOCITY = {_g(float(ax.vel.min()))}",
        "NO_FORCE_HOMING = 1",
        "",
        "[KINS]",
        f"KINEMATICS = trivkins coordinates={''.join(ax.letters)}",
        f"JOINTS = {n}",
    ]
    return "\n".join(lines + _axis_sections(ax, acc)) + "\n"


def _axis_sections(ax: AxisSpace, acc: np.ndarray) -> list[str]:
    """``[AXIS_L]`` and ``[JOINT_i]`` for every axis: the same limits, homing in place."""
    lines: list[str] = []
    for i, letter in enumerate(ax.letters):
        lim = [
            f"MIN_LIMIT = {_g(float(ax.lo[i]))}",
            f"MAX_LIMIT = {_g(float(ax.hi[i]))}",
            f"MAX_VELOCITY = {_g(float(ax.vel[i]))}",
            f"MAX_ACCELERATION = {_g(float(acc[i]))}",
        ]
        joint_type = "ANGULAR" if letter in "ABC" else "LINEAR"
        lines += ["", f"[AXIS_{letter}]", *lim, "", f"[JOINT_{i}]", f"TYPE = {joint_type}", *lim]
        lines += [
            "HOME = 0.0",
            "HOME_OFFSET = 0.0",
            "HOME_SEARCH_VEL = 0.0",
            "HOME_LATCH_VEL = 0.0",
            "HOME_SEQUENCE = 0",
            "FERROR = 1.0",
            "MIN_FERROR = 1.0",
        ]
    return lines


def _hal_text(ax: AxisSpace) -> str:
    n = len(ax.letters)
    lines = [
        "# HAL for the hrsa-cam machine: trivkins, motion, and each joint's command looped back",
        "# as its feedback (connect real drives here instead).",
        "loadrt [KINS]KINEMATICS",
        "loadrt [EMCMOT]EMCMOT servo_period_nsec=[EMCMOT]SERVO_PERIOD num_joints=[KINS]JOINTS",
        "addf motion-command-handler servo-thread",
        "addf motion-controller servo-thread",
    ]
    for i, letter in enumerate(ax.letters[:n]):
        lines.append(f"net {letter.lower()}-pos joint.{i}.motor-pos-cmd => joint.{i}.motor-pos-fb")
    lines += [
        "net estop-loop iocontrol.0.user-enable-out => iocontrol.0.emc-enable-in",
        "net tool-prep-loop iocontrol.0.tool-prepare => iocontrol.0.tool-prepared",
        "net tool-change-loop iocontrol.0.tool-change => iocontrol.0.tool-changed",
    ]
    return "\n".join(lines) + "\n"


def parse_ini(text: str) -> configparser.ConfigParser:
    """Read an INI text as LinuxCNC does for single keys (repeated keys such as ``HALFILE``
    keep the last value here; use :func:`ini_values` for all of them)."""
    cp = configparser.ConfigParser(strict=False, interpolation=None, inline_comment_prefixes=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_file(io.StringIO(text))
    return cp


def ini_values(text: str, section: str, key: str) -> list[str]:
    """Every value of ``key`` in ``[section]``, in order (LinuxCNC allows repeats)."""
    out, current = [], None
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
        elif current == section and "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            if k.strip() == key:
                out.append(v.strip())
    return out
