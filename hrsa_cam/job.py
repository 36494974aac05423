"""The YAML job: its schema (pydantic), validation with file/line/key messages, and :class:`Job`.

A job file describes one repair or inspection: the robot (stage 4, its base pose in part
coordinates, the tool), the part mesh, the confinement around it, tolerances, and an ordered list
of named operations. Lengths are mm, angles are in fields named ``*_deg``. Every mapping rejects
unknown keys, so a typo is an error and never silently ignored.

Validation errors become one :class:`~hrsa_cam.exceptions.JobError` line such as
``job.yaml:12: operations.0.stepover_mm: must be > 0, got -1``: the line comes from the YAML node
tree (:func:`~hrsa_cam.job_errors.load_yaml`: no aliases, no duplicate keys, bounded nesting),
the key path from pydantic's error location. Every number has a range (:class:`Between`), stated
in the message and in the JSON schema.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
import trimesh
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetCoreSchemaHandler,
    GetJsonSchemaHandler,
    model_validator,
)
from pydantic_core import core_schema
from scipy.spatial.transform import Rotation

from . import confinement as conf
from .constants import (
    DEFAULT_ACC_LIMIT,
    DEFAULT_JERK_LIMIT,
    DEFAULT_LENGTHS_MM,
    DEFAULT_VEL_LIMIT,
    INCH_MM,
    JOB_AXIS_TOL_DEG,
    JOB_BODY_RADIUS_MM,
    JOB_CLEARANCE_GOAL_MM,
    JOB_CLEARANCE_MM,
    JOB_FEED_MM_S,
    JOB_PATH_TOL_MM,
    JOB_POSITION_TOL_MM,
    JOB_SAFE_STANDOFF_MM,
    JOB_TIP_EXEMPT_MM,
    JOINT_LIMIT_RAD,
    JOINT_NAMES,
)
from .exceptions import InputError, JobError, MeshError
from .geometry import frame_from_axis
from .io import MAX_JOB_BYTES, read_limited, short_path
from .job_errors import (
    MAX_YAML_DEPTH,
    job_error_from_validation,
    line_at,
    load_yaml,
    node_at,
    short_value,
    yaml_kind,
)
from .mesh import CREASE_ANGLE_DEG, load_mesh, watertight_warning
from .robot import Robot, tool_frame

__all__ = [
    "DEFAULT_MAX_POINTS",
    "JOB_VERSION",
    "Job",
    "JobSpec",
    "OperationSpec",
    "Tolerances",
    "check_budget",
    "estimate_points",
    "job_json_schema",
    "load_job",
    "parse_job",
]

#: The job-file format version this module reads.
JOB_VERSION = 1

# --------------------------------------------------------------------------- schema


def _num(x: float) -> str:
    """A number as briefly as it can be written exactly: ``-1``, ``0.01``, ``5e-324``."""
    text, exact = f"{x:g}", repr(x)
    return text if float(text) == x and len(text) <= len(exact) else exact


@dataclass(frozen=True)
class Between:
    """Schema metadata: a number must lie in ``[lo, hi]`` (or be 0 with ``or_zero``), in
    ``unit``. Checked after pydantic's own type check; the range appears in the error message
    (``must be between 0.01 and 1000 mm, got 5e-324``) and in the JSON schema
    (``minimum``/``maximum``)."""

    lo: float
    hi: float
    unit: str = ""
    or_zero: bool = False

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        return core_schema.no_info_after_validator_function(self.check, handler(source))

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> dict[str, Any]:
        out = dict(handler(schema))
        out.update(minimum=self.lo, maximum=self.hi)
        return {"anyOf": [{"const": 0}, out]} if self.or_zero else out

    def check(self, x: float) -> float:
        """``x`` if it is in range, else a ValueError that states the range."""
        if self.lo <= x <= self.hi or (self.or_zero and x == 0):
            return x
        zero = "0 or " if self.or_zero else ""
        unit = f" {self.unit}" if self.unit else ""
        raise ValueError(f"must be {zero}between {self.lo:g} and {self.hi:g}{unit}, got {_num(x)}")


# Every number in a job is a real number (a YAML boolean or a quoted string is not one), finite,
# and in a range that makes sense for an arm of about 300 mm working in a machine a few metres
# across: nothing needs 1e308 or 5e-324, and such values overflow the geometry downstream. The
# ranges are documented in jobs/README.md.
Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
#: A position in part or base coordinates (anything within 10 m), mm.
Coord = Annotated[Number, Between(-10_000.0, 10_000.0, "mm")]
#: An offset on the tool, in the end-effector frame, mm.
ToolOffset = Annotated[Number, Between(-1_000.0, 1_000.0, "mm")]
#: A component of a direction (normalised where used; only the ratio matters).
Component = Annotated[Number, Between(-1_000.0, 1_000.0)]
#: An orientation angle (roll, pitch, yaw, pattern angle), deg.
Angle = Annotated[Number, Between(-360.0, 360.0, "deg")]
#: A joint angle (the model's range is +-90 deg), deg.
JointDeg = Annotated[Number, Between(-90.0, 90.0, "deg")]
#: Lead and tilt of the tool axis away from the normal, deg.
LeanDeg = Annotated[Number, Between(-89.0, 89.0, "deg")]
#: A section's arc length, mm.
SectionLength = Annotated[Number, Between(1.0, 2_000.0, "mm")]
#: A radius of the arm's body or of the tool, mm (0: a line, a point tool).
BodyRadius = Annotated[Number, Between(0.0, 100.0, "mm")]
#: A mesh's scale factor (1e-3 for micrometres, 1000 for metres).
Scale = Annotated[Number, Between(1e-6, 1e6)]
#: The size of a keep-out solid (box edge, cylinder or bore radius), mm.
Size = Annotated[Number, Between(1e-3, 20_000.0, "mm")]
#: A margin beyond the body (clearance), mm.
Margin = Annotated[Number, Between(0.0, 100.0, "mm")]
#: A length of arm (the exempt tip), mm.
ArmLength = Annotated[Number, Between(0.0, 6_000.0, "mm")]
#: A tolerance on a position or a path, mm.
TolMM = Annotated[Number, Between(1e-6, 10.0, "mm")]
#: A tolerance on an angle, deg.
TolDeg = Annotated[Number, Between(1e-6, 90.0, "deg")]
#: A spacing of tool-path points or passes (stepover, sample interval, stepdown), mm.
Spacing = Annotated[Number, Between(0.01, 1_000.0, "mm")]
#: The size of a raster region, mm.
Extent = Annotated[Number, Between(0.01, 20_000.0, "mm")]
#: A standoff from the surface, mm.
Standoff = Annotated[Number, Between(0.01, 1_000.0, "mm")]
#: A feed along a pass, mm/s. (The time law samples every few ms of motion: a slower feed or
#: softer limits than these make hours of motion and gigabytes of samples.)
Feed = Annotated[Number, Between(0.1, 1_000.0, "mm/s")]
#: A dwell (0: none; the program states it to the microsecond, so 1 ms is the least), s.
Dwell = Annotated[Number, Between(1e-3, 3_600.0, "s", or_zero=True)]
#: Limits on the bending-vector rates, deg/s, deg/s^2, deg/s^3.
VelDeg = Annotated[Number, Between(0.1, 1e4, "deg/s")]
AccDeg = Annotated[Number, Between(1.0, 1e5, "deg/s^2")]
JerkDeg = Annotated[Number, Between(1.0, 1e6, "deg/s^3")]

#: A yes/no key: a YAML boolean only (1 or "yes" in quotes is no boolean).
Flag = Annotated[bool, Field(strict=True)]

Vec3 = tuple[Coord, Coord, Coord]
Dir3 = tuple[Component, Component, Component]
Rpy = tuple[Angle, Angle, Angle]
Range = tuple[JointDeg, JointDeg]

#: Longest job and operation name: they go into file names and program lines (255 at most).
MAX_NAME_CHARS = 64
#: Longest list of explicit points (spots, targets, polyline vertices) and of heights.
MAX_LIST_ITEMS = 100_000


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _unit(v: Sequence[float], what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(a))
    if n < 1e-9:
        raise ValueError(f"{what} must be a non-zero vector, got {list(v)}")
    return a / n


class PoseSpec(_Model):
    """A rigid pose: a position and either roll-pitch-yaw or two axes."""

    position_mm: Vec3 = (0.0, 0.0, 0.0)
    rpy_deg: Rpy | None = Field(
        None, description="extrinsic rotations about x, then y, then z, deg"
    )
    z_axis: Dir3 | None = Field(None, description="the frame's z axis in the parent frame")
    x_axis: Dir3 | None = Field(
        None, description="a direction the frame's x axis leans toward (made orthogonal to z)"
    )

    @model_validator(mode="after")
    def _one_rotation(self) -> PoseSpec:
        if self.rpy_deg is not None and (self.z_axis is not None or self.x_axis is not None):
            raise ValueError("give either rpy_deg or z_axis/x_axis, not both")
        if self.x_axis is not None and self.z_axis is None:
            raise ValueError("x_axis needs z_axis")
        if self.z_axis is not None:
            z = _unit(self.z_axis, "z_axis")
            if self.x_axis is not None:
                x = _unit(self.x_axis, "x_axis")
                if abs(float(x @ z)) > 1 - 1e-9:
                    raise ValueError("x_axis must not be parallel to z_axis")
        return self

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` rigid transform, mm.

        With ``z_axis``, the x axis is ``x_axis`` (or the :func:`~hrsa_cam.geometry.reference_x`
        rule) made orthogonal to z, as :func:`~hrsa_cam.geometry.frame_from_axis` does.
        """
        if self.z_axis is not None:
            ref = None if self.x_axis is None else _unit(self.x_axis, "x_axis")
            z = np.asarray(self.z_axis, dtype=float)
            return frame_from_axis(z, np.asarray(self.position_mm, dtype=float), ref)
        T = np.eye(4)
        T[:3, 3] = self.position_mm
        if self.rpy_deg is not None:
            T[:3, :3] = Rotation.from_euler("xyz", self.rpy_deg, degrees=True).as_matrix()
        return T


class JointRangeSpec(_Model):
    """The same range for every direction angle and every bend angle."""

    qd: Range = (-90.0, 90.0)
    qb: Range = (-90.0, 90.0)


class ToolSpec(_Model):
    """The tool on the end effector. Its z axis points from the arm into the part."""

    type: Literal["ball", "flat", "bull", "probe", "camera"] = "flat"
    radius_mm: BodyRadius = Field(
        0.0,
        description="tool radius: a ball end's or a probe's tip sphere (the tip target is the "
        "sphere's centre, surface + radius * n, the sphere touching the surface); flat and bull: "
        "the end's outer radius, the tip target the centre of the end face",
    )
    corner_radius_mm: BodyRadius = Field(0.0, description="bull end's corner radius")
    shank_radius_mm: BodyRadius | None = Field(
        None, description="shank cylinder from the tip to the end effector; default radius_mm"
    )
    offset_mm: tuple[ToolOffset, ToolOffset, ToolOffset] = Field(
        (0.0, 0.0, 0.0), description="tool tip in the end-effector frame"
    )
    axis: Dir3 = Field((0.0, 0.0, 1.0), description="tool axis in the end-effector frame")

    @model_validator(mode="after")
    def _axis(self) -> ToolSpec:
        _unit(self.axis, "axis")
        if self.corner_radius_mm > 0 and self.type != "bull":
            raise ValueError("corner_radius_mm is only for type bull")
        if self.corner_radius_mm > self.radius_mm:
            raise ValueError(
                f"corner_radius_mm {self.corner_radius_mm} exceeds radius_mm {self.radius_mm}"
            )
        return self


def _deg(x: float) -> float:
    return math.degrees(x)


class MotionLimitsSpec(_Model):
    """Limits on each bending-vector component's rate (one value, or six)."""

    vel_deg_s: VelDeg | tuple[VelDeg, ...] = _deg(DEFAULT_VEL_LIMIT)
    acc_deg_s2: AccDeg | tuple[AccDeg, ...] = _deg(DEFAULT_ACC_LIMIT)
    jerk_deg_s3: JerkDeg | tuple[JerkDeg, ...] = _deg(DEFAULT_JERK_LIMIT)

    @model_validator(mode="after")
    def _six(self) -> MotionLimitsSpec:
        for name in ("vel_deg_s", "acc_deg_s2", "jerk_deg_s3"):
            v = getattr(self, name)
            if isinstance(v, tuple) and len(v) != 6:
                raise ValueError(f"{name}: expected one value or 6, got {len(v)}")
        return self


#: Bounds of a calibration: a bend gain off by more, or a direction offset larger, is no
#: calibration of a working arm but a wiring or a units mistake.
CALIBRATION_GAIN_RANGE = (0.5, 2.0)
CALIBRATION_OFFSET_MAX_DEG = 45.0
Gain = Annotated[Number, Between(*CALIBRATION_GAIN_RANGE)]
Offset = Annotated[Number, Between(-CALIBRATION_OFFSET_MAX_DEG, CALIBRATION_OFFSET_MAX_DEG, "deg")]


class CalibrationSpec(_Model):
    """Per section: actual ``qb = bend_gain * qb_cmd``, actual ``qd = qd_cmd + offset``."""

    bend_gain: tuple[Gain, Gain, Gain] = (1.0, 1.0, 1.0)
    direction_offset_deg: tuple[Offset, Offset, Offset] = (0.0, 0.0, 0.0)


class RobotSpec(_Model):
    """Stage 4 of the arm, where its base sits in part coordinates, and the tool."""

    lengths_mm: tuple[SectionLength, SectionLength, SectionLength] = DEFAULT_LENGTHS_MM
    joint_limits_deg: JointRangeSpec | tuple[Range, Range, Range, Range, Range, Range] = Field(
        default_factory=JointRangeSpec,
        description="{qd: [lo, hi], qb: [lo, hi]} or six [lo, hi] in joint order",
    )
    base: PoseSpec = Field(default_factory=PoseSpec, description="stage-4 base in part coords")
    tool: ToolSpec = Field(default_factory=ToolSpec)
    body_radius_mm: BodyRadius | tuple[BodyRadius, BodyRadius, BodyRadius] = JOB_BODY_RADIUS_MM
    limits: MotionLimitsSpec = Field(default_factory=MotionLimitsSpec)
    calibration: CalibrationSpec = Field(
        default_factory=CalibrationSpec, description="from `hrsa calibrate` (default: ideal)"
    )


class PartSpec(_Model):
    """The part: a mesh file (relative to the job file), its units and its pose."""

    mesh: str = Field(min_length=1, max_length=4096)
    units: Literal["mm", "inch"] | None = None
    scale: Scale | None = Field(None, description="factor instead of units")
    pose: PoseSpec = Field(default_factory=PoseSpec)

    @model_validator(mode="after")
    def _scale(self) -> PartSpec:
        if self.units is not None and self.scale is not None:
            raise ValueError("give either units or scale, not both")
        return self

    def factor(self) -> float:
        if self.scale is not None:
            return float(self.scale)
        return INCH_MM if self.units == "inch" else 1.0


class BoxSpec(_Model):
    """A solid box to keep out of."""

    type: Literal["box"]
    center_mm: Vec3
    size_mm: tuple[Size, Size, Size]
    rpy_deg: Rpy = (0.0, 0.0, 0.0)
    with_part: bool = Field(False, description="moves with the part when `hrsa register` moves it")


class CylinderSpec(_Model):
    """A solid cylinder to keep out of, between two end points."""

    type: Literal["cylinder"]
    p0_mm: Vec3
    p1_mm: Vec3
    radius_mm: Size
    with_part: bool = Field(False, description="moves with the part when `hrsa register` moves it")


class BoreSpec(_Model):
    """Free space inside a tube between p0 and p1 (open ends); outside the wall is keep-out."""

    type: Literal["bore"]
    p0_mm: Vec3
    p1_mm: Vec3
    radius_mm: Size
    with_part: bool = Field(False, description="moves with the part when `hrsa register` moves it")


class MeshKeepOutSpec(PartSpec):
    """A keep-out mesh (a fixture, a neighbouring part)."""

    type: Literal["mesh"]
    with_part: bool = Field(False, description="moves with the part when `hrsa register` moves it")


KeepOutSpec = Annotated[
    BoxSpec | CylinderSpec | BoreSpec | MeshKeepOutSpec, Field(discriminator="type")
]


class ConfinementSpec(_Model):
    """What the arm's body must stay out of, and the cap it puts on the strategy."""

    clearance_mm: Margin = JOB_CLEARANCE_MM
    clearance_goal_mm: Margin = Field(
        JOB_CLEARANCE_GOAL_MM,
        description="raise the body clearance (beyond clearance_mm) of points below this "
        "with the arm's free motion (the roll about the tool axis at 6 DoF); 0: off",
    )
    tip_exempt_mm: ArmLength = JOB_TIP_EXEMPT_MM
    include_part: Flag = Field(True, description="the part mesh is keep-out too")
    max_dof: Literal[2, 4, 6] = 6
    keep_out: tuple[KeepOutSpec, ...] = Field((), max_length=1000)


class TolerancesSpec(_Model):
    """Tolerances every planned point must meet."""

    position_mm: TolMM = JOB_POSITION_TOL_MM
    axis_deg: TolDeg = Field(
        JOB_AXIS_TOL_DEG, description="tool-axis angle; the aim angle for inspect"
    )
    path_mm: TolMM = JOB_PATH_TOL_MM
    gouge_mm: TolMM | None = Field(
        None,
        description="how far the tool's solid (tip and shank) may enter the part; default: path_mm",
    )


class ToleranceOverride(_Model):
    """Per-operation tolerance overrides."""

    position_mm: TolMM | None = None
    axis_deg: TolDeg | None = None


class AxisSpec(_Model):
    """How the tool axis is set: from the surface normal with lead and tilt, or fixed."""

    mode: Literal["normal", "fixed"] = "normal"
    lead_deg: LeanDeg = Field(0.0, description="toward the feed direction, first")
    tilt_deg: LeanDeg = Field(0.0, description="sideways, about the feed direction, second")
    direction: Dir3 | None = Field(None, description="fixed axis, part coords (mode: fixed)")
    smooth_normals: Flag = Field(
        True,
        description="interpolate vertex normals across facets (false: the facet's own normal)",
    )
    crease_angle_deg: Annotated[Number, Between(0.0, 180.0, "deg")] = Field(
        CREASE_ANGLE_DEG,
        description="smooth_normals averages only faces within this angle of each other; "
        "an edge between faces farther apart is a crease, where the tool axis is blended "
        "across it (transition points) within axis_deg",
    )

    @model_validator(mode="after")
    def _fixed(self) -> AxisSpec:
        if self.mode == "fixed":
            if self.direction is None:
                raise ValueError("mode fixed needs a direction")
            _unit(self.direction, "direction")
        elif self.direction is not None:
            raise ValueError("direction is only for mode fixed")
        return self


Strategy = Literal["auto", 2, 4, 6]
Hold = tuple[JointDeg, JointDeg, JointDeg, JointDeg, JointDeg, JointDeg]


class _Operation(_Model):
    name: str = Field(min_length=1, max_length=MAX_NAME_CHARS)
    strategy: Strategy = "auto"
    hold_deg: Hold = Field(
        (0.0,) * 6, description="joints of the held sections (and the 6-DoF start), deg"
    )
    tolerances: ToleranceOverride = Field(default_factory=ToleranceOverride)
    axis: AxisSpec = Field(default_factory=AxisSpec)
    standoff_mm: Standoff | None = Field(
        None, description="approach/retract standoff; the job's safe_standoff_mm if absent"
    )
    feed_mm_s: Feed | None = Field(None, description="feed of this operation's passes")


class RegionSpec(_Model):
    """A rectangle in a plane: grid points are projected along ray_direction onto the part."""

    center_mm: Vec3
    size_mm: tuple[Extent, Extent] = Field(description="along the pattern direction, across it")
    ray_direction: Dir3 = Field(
        (0.0, 0.0, 1.0), description="from the arm into the part, part coords"
    )

    @model_validator(mode="after")
    def _dir(self) -> RegionSpec:
        _unit(self.ray_direction, "ray_direction")
        return self


class RasterSpec(_Operation):
    """Zig-zag passes over a region of the surface."""

    type: Literal["raster"]
    region: RegionSpec
    stepover_mm: Spacing
    sample_interval_mm: Spacing
    pattern_angle_deg: Angle = 0.0
    zigzag: Flag = True
    holes: Literal["lift", "skip"] = Field(
        "lift",
        description="grid points over a hole are dropped (and counted in a warning); lift: "
        "the pass retracts before the hole and re-approaches after it; skip: it runs on across",
    )


class LoopPointSpec(_Model):
    """Choose, at each contour level, the innermost closed loop around a point."""

    contains_mm: Vec3 = Field(description="projected onto each level's plane")


LoopSelection = Literal["all", "outer", "inner"] | LoopPointSpec


class ContourSpec(_Operation):
    """Waterline loops: plane sections of the part at heights or by stepdown."""

    type: Literal["contour"]
    plane_normal: Dir3 = (0.0, 0.0, 1.0)
    heights_mm: tuple[Coord, ...] | None = Field(
        None,
        description="plane offsets along plane_normal from the part origin",
        max_length=MAX_LIST_ITEMS,
    )
    stepdown_mm: Spacing | None = None
    from_mm: Coord | None = None
    to_mm: Coord | None = None
    sample_interval_mm: Spacing
    direction: Literal["ccw", "cw"] = Field("ccw", description="about plane_normal")
    loops: LoopSelection = Field(
        "all",
        description="which section loops to machine: all, outer (walls seen from outside), "
        "inner (holes' walls, enclosed by an odd number of loops), or {contains_mm: [x, y, z]}",
    )

    @model_validator(mode="after")
    def _levels(self) -> ContourSpec:
        _unit(self.plane_normal, "plane_normal")
        by_step = self.stepdown_mm is not None
        if (self.heights_mm is not None) == by_step:
            raise ValueError("give either heights_mm or stepdown_mm (with from_mm and to_mm)")
        if by_step and (self.from_mm is None or self.to_mm is None):
            raise ValueError("stepdown_mm needs from_mm and to_mm")
        if self.heights_mm is not None and len(self.heights_mm) == 0:
            raise ValueError("heights_mm is empty")
        return self

    def levels(self) -> np.ndarray:
        """``(K,)`` plane offsets along ``plane_normal``, mm: the heights, or the stepdown
        levels from ``from_mm`` toward ``to_mm`` (both ends included where they fall)."""
        if self.heights_mm is not None:
            return np.asarray(self.heights_mm, dtype=float)
        # _levels guarantees all three with stepdown_mm.
        assert self.from_mm is not None and self.to_mm is not None and self.stepdown_mm is not None
        lo, hi, step = float(self.from_mm), float(self.to_mm), float(self.stepdown_mm)
        n = math.floor(abs(hi - lo) / step + 1e-9) + 1
        return lo + np.sign(hi - lo) * step * np.arange(n)


class PointsSpec(_Operation):
    """Explicit spots (a blend, a drilled hole), each with an approach and a retract."""

    type: Literal["points"]
    spots_mm: tuple[Vec3, ...] = Field(min_length=1, max_length=MAX_LIST_ITEMS)
    project: Flag = Field(True, description="snap each spot to the closest surface point")
    dwell_s: Dwell = Field(0.0, description="time at each spot, s")


class PathSpec(_Operation):
    """An explicit polyline, resampled (the paper's Fig. 8 straight line)."""

    type: Literal["path"]
    points_mm: tuple[Vec3, ...] = Field(min_length=2, max_length=MAX_LIST_ITEMS)
    sample_interval_mm: Spacing
    project: Flag = Field(False, description="snap the resampled points onto the surface")
    approach: Flag = Field(True, description="add approach and retract points")

    @model_validator(mode="after")
    def _axis_source(self) -> PathSpec:
        if self.axis.mode == "normal" and not self.project:
            raise ValueError("axis mode normal needs project: true (or use mode: fixed)")
        return self


class InspectSpec(_Operation):
    """Aim the tool axis (camera, probe) at target points from a standoff range."""

    type: Literal["inspect"]
    targets_mm: tuple[Vec3, ...] = Field(min_length=1, max_length=MAX_LIST_ITEMS)
    project: Flag = Field(True, description="snap each target to the closest surface point")
    standoff_range_mm: tuple[Standoff, Standoff]
    dwell_s: Dwell = Field(0.0, description="time at each station (exposure), s")

    @model_validator(mode="after")
    def _range(self) -> InspectSpec:
        if self.axis.lead_deg or self.axis.tilt_deg:
            raise ValueError(
                "lead_deg and tilt_deg do not apply to inspect (the aim sets the axis)"
            )
        lo, hi = self.standoff_range_mm
        if lo >= hi:
            raise ValueError(f"standoff_range_mm must be [lo, hi] with lo < hi, got [{lo}, {hi}]")
        return self


OperationSpec = Annotated[
    RasterSpec | ContourSpec | PointsSpec | PathSpec | InspectSpec,
    Field(discriminator="type"),
]


class JobSpec(_Model):
    """An hrsa-cam job (version 1)."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, title="hrsa-cam job", json_schema_extra={"$id": "hrsa-job-1"}
    )

    version: Literal[1]
    name: str = Field(
        pattern=r"^[A-Za-z0-9_.-]+$",
        max_length=MAX_NAME_CHARS,
        description="used in output file names",
    )
    robot: RobotSpec = Field(default_factory=RobotSpec)
    part: PartSpec | None = None
    confinement: ConfinementSpec = Field(default_factory=ConfinementSpec)
    tolerances: TolerancesSpec = Field(default_factory=TolerancesSpec)
    feed_mm_s: Feed = JOB_FEED_MM_S
    safe_standoff_mm: Standoff = JOB_SAFE_STANDOFF_MM
    operations: tuple[OperationSpec, ...] = Field(min_length=1, max_length=1000)


def job_json_schema() -> dict[str, Any]:
    """The JSON Schema of a job file, for editors."""
    schema = JobSpec.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


# --------------------------------------------------------------------------- the loaded job


@dataclass(frozen=True)
class Tolerances:
    """Tolerances in internal units: ``position_mm`` mm, ``axis_rad`` rad, ``path_mm`` mm,
    ``gouge_mm`` mm (how far the tool's solid may enter the part: a gouge is a
    ``tool.ToolSolid.gouge_margin`` below ``-gouge_mm``; the job's ``path_mm`` if not given)."""

    position_mm: float
    axis_rad: float
    path_mm: float
    gouge_mm: float = JOB_PATH_TOL_MM

    @classmethod
    def from_spec(
        cls, spec: TolerancesSpec, override: ToleranceOverride | None = None
    ) -> Tolerances:
        """Job-wide tolerances (degrees as written) with an operation's overrides, in mm and rad."""
        pos, ax = spec.position_mm, spec.axis_deg
        if override is not None:
            pos = override.position_mm if override.position_mm is not None else pos
            ax = override.axis_deg if override.axis_deg is not None else ax
        gouge = spec.path_mm if spec.gouge_mm is None else spec.gouge_mm
        return cls(float(pos), math.radians(ax), float(spec.path_mm), float(gouge))


@dataclass(frozen=True, eq=False)
class Job:
    """A validated job, in internal units and part coordinates.

    Attributes:
        name: the job's name (used in output file names).
        path: the job file. sha256: hex digest of its bytes.
        spec: the validated schema object (degrees, as written).
        robot: stage 4 with base pose (part coords) and tool frame.
        part: the part mesh in part coordinates, mm (after scale and pose), or None.
        confinement: the ``hrsa_cam.confinement.Confinement`` built from the spec (the part
            included if ``include_part``).
        max_dof: the confinement's cap on the strategy (2, 4 or 6).
        tolerances: job-wide tolerances; :meth:`tolerances_for` applies an operation's overrides.
        operations: the operation specs, in order.
        feed_mm_s: feed along cutting passes. safe_standoff_mm: approach/retract standoff.
        warnings: one-line warnings found while loading (non-watertight meshes).
    """

    name: str
    path: Path
    sha256: str
    spec: JobSpec
    robot: Robot
    part: trimesh.Trimesh | None
    confinement: conf.Confinement
    max_dof: int
    tolerances: Tolerances
    operations: tuple[OperationSpec, ...]
    feed_mm_s: float
    safe_standoff_mm: float
    warnings: tuple[str, ...] = ()
    op_lines: tuple[int | None, ...] = ()

    def error(self, op: OperationSpec, message: str) -> JobError:
        """A one-line :class:`JobError` about an operation, at its line in the job file."""
        i = next((k for k, o in enumerate(self.operations) if o.name == op.name), None)
        if i is None:
            return JobError(message, file=str(self.path), key=f"operations.{op.name}")
        line = self.op_lines[i] if i < len(self.op_lines) else None
        return JobError(message, file=str(self.path), key=f"operations.{i}", line=line)

    def tolerances_for(self, op: OperationSpec) -> Tolerances:
        """The tolerances of one operation (job-wide values with its overrides)."""
        return Tolerances.from_spec(self.spec.tolerances, op.tolerances)

    def hold(self, op: OperationSpec) -> np.ndarray:
        """``(6,)`` held joints of an operation, rad: the arm's actual joints for the commanded
        ``hold_deg`` (commanded, like the limits it is checked against)."""
        return self.robot.actual_joints_in_range(np.deg2rad(np.asarray(op.hold_deg, dtype=float)))


# --------------------------------------------------------------------------- parsing


def parse_job(text: str, file: str = "<job>") -> tuple[JobSpec, yaml.Node]:
    """Validate job YAML text. Returns the schema object and the YAML node tree.

    Raises:
        JobError: empty, malformed YAML, not a mapping, or a schema violation.
    """
    try:
        data, root = load_yaml(text)
    except RecursionError:  # a guard in load_yaml should make this unreachable
        raise JobError(
            f"malformed YAML: nested deeper than {MAX_YAML_DEPTH} levels", file=file
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise JobError(
            f"malformed YAML: {problem if len(problem) <= 200 else problem[:197] + '...'}",
            file=file,
            line=mark.line + 1 if mark is not None else None,
        ) from None
    if root is None or data is None:
        raise JobError("the job file is empty", file=file)
    if not isinstance(data, dict):
        raise JobError(
            f"expected a mapping of job keys at the top level, got {yaml_kind(data)}",
            file=file,
            line=root.start_mark.line + 1,
        )
    version = data.get("version")
    if "version" in data and (type(version) is not int or version != JOB_VERSION):
        node, _ = node_at(root, ["version"])
        raise JobError(
            f"this hrsa-cam reads job version {JOB_VERSION}, got {short_value(data['version'])}",
            file=file,
            key="version",
            line=node.start_mark.line + 1 if node is not None else None,
        )
    try:
        spec = JobSpec.model_validate(data)
    except pydantic.ValidationError as exc:
        raise job_error_from_validation(exc, root, file, JobSpec) from None
    _cross_check(spec, root, file)
    return spec, root


def _cross_check(spec: JobSpec, root: yaml.Node, file: str) -> None:
    """Rules that span sections, reported at the operation they concern."""
    seen: set[str] = set()
    for i, op in enumerate(spec.operations):
        loc = ["operations", i, "name"]
        if op.name in seen:
            raise JobError(
                f"operation names must be unique, {op.name!r} repeats",
                file=file,
                key=".".join(map(str, loc)),
                line=line_at(root, loc),
            )
        seen.add(op.name)
        cap = spec.confinement.max_dof
        if op.strategy != "auto" and int(op.strategy) > cap:
            loc = ["operations", i, "strategy"]
            raise JobError(
                f"strategy {op.strategy} exceeds confinement.max_dof {cap}",
                file=file,
                key=".".join(map(str, loc)),
                line=line_at(root, loc),
            )
        needs_part = op.type != "path" or op.project
        if spec.part is None and needs_part:
            raise JobError(
                f"a {op.type} operation needs the part mesh, and the job has no part section",
                file=file,
                key=f"operations.{i}",
                line=line_at(root, ["operations", i]),
            )


def _robot(spec: RobotSpec) -> Robot:
    lim = spec.joint_limits_deg
    if isinstance(lim, JointRangeSpec):
        limits = np.array([lim.qd, lim.qb] * 3, dtype=float)
    else:
        limits = np.asarray(lim, dtype=float)
    limits = np.deg2rad(limits)
    # Degrees written as 90 round-trip to pi/2 plus an ulp; the model's range is closed.
    limits = np.clip(limits, -JOINT_LIMIT_RAD, JOINT_LIMIT_RAD)
    motion = spec.limits
    return Robot(
        lengths=np.asarray(spec.lengths_mm, dtype=float),
        joint_limits=limits,
        base=spec.base.matrix(),
        tool=tool_frame(spec.tool.offset_mm, spec.tool.axis),
        body_radius=np.broadcast_to(np.asarray(spec.body_radius_mm, dtype=float), (3,)),
        vel_limit=np.deg2rad(np.broadcast_to(np.asarray(motion.vel_deg_s, float), (6,))),
        acc_limit=np.deg2rad(np.broadcast_to(np.asarray(motion.acc_deg_s2, float), (6,))),
        jerk_limit=np.deg2rad(np.broadcast_to(np.asarray(motion.jerk_deg_s3, float), (6,))),
        bend_gain=np.asarray(spec.calibration.bend_gain, dtype=float),
        direction_offset=np.deg2rad(np.asarray(spec.calibration.direction_offset_deg, float)),
    )


def _mesh(
    spec: PartSpec, base_dir: Path, file: str, root: yaml.Node, loc: list[str | int]
) -> trimesh.Trimesh:
    try:
        return load_mesh(base_dir / spec.mesh, scale=spec.factor(), pose=spec.pose.matrix())
    except MeshError as exc:
        reason = str(exc).split(": ", 1)[-1]
        raise JobError(
            f"{spec.mesh}: {reason}",
            file=file,
            key=".".join(map(str, loc)),
            line=line_at(root, loc),
        ) from None


def _confinement(
    spec: JobSpec,
    part: trimesh.Trimesh | None,
    base_dir: Path,
    file: str,
    root: yaml.Node,
    warn: list[str],
) -> conf.Confinement:
    keep: list[conf.KeepOut] = []
    cs = spec.confinement
    for i, ko in enumerate(cs.keep_out):
        if isinstance(ko, BoxSpec):
            R = Rotation.from_euler("xyz", ko.rpy_deg, degrees=True).as_matrix()
            keep.append(conf.Box(np.array(ko.center_mm), np.array(ko.size_mm), R))
        elif isinstance(ko, CylinderSpec):
            keep.append(conf.Cylinder(np.array(ko.p0_mm), np.array(ko.p1_mm), ko.radius_mm))
        elif isinstance(ko, BoreSpec):
            keep.append(conf.Bore(np.array(ko.p0_mm), np.array(ko.p1_mm), ko.radius_mm))
        else:
            loc: list[str | int] = ["confinement", "keep_out", i, "mesh"]
            mesh = _mesh(ko, base_dir, file, root, loc)
            w = watertight_warning(mesh, f"{file}: confinement.keep_out.{i}.mesh")
            if w:
                warn.append(w)
            keep.append(conf.MeshKeepOut(mesh))
    touched: tuple[int, ...] = ()
    if part is not None and cs.include_part:
        w = watertight_warning(part, f"{file}: part.mesh")
        if w:
            warn.append(w)
        touched = (len(keep),)
        keep.append(conf.MeshKeepOut(part))
    tool = spec.robot.tool
    return conf.Confinement(
        keep_outs=tuple(keep),
        clearance_mm=cs.clearance_mm,
        tip_exempt_mm=cs.tip_exempt_mm,
        contact_reach_mm=float(tool.radius_mm) + conf.EXEMPT_MARGIN_MM,
        touched=touched,
    )


def _sphere_and_offset(spec: JobSpec, robot: Robot) -> tuple[float, float]:
    """The tip sphere's radius (ball, probe; else 0) and the tool offset's length, mm."""
    tool = spec.robot.tool
    sphere = float(tool.radius_mm) if tool.type in ("ball", "probe") else 0.0
    return sphere, float(np.linalg.norm(robot.tool[:3, 3]))


def min_clearing_standoff(spec: JobSpec, robot: Robot) -> float:
    """The least approach/retract standoff that could clear the part, mm.

    At an approach point the tip target is ``p + r n`` (``r``: the tip sphere's radius for a
    ball or a probe, else 0) and the arm's end is ``standoff + |tool offset|`` behind it along
    the axis, so it is at most ``standoff + r + |offset|`` from the surface point ``p``. It must
    be ``body radius of section 3 + clearance_mm`` from every kept-out surface: below
    ``r3 + clearance_mm - r - |offset|`` every approach and retract collides, whatever the part.
    """
    sphere, offset = _sphere_and_offset(spec, robot)
    return float(robot.body_radius[2]) + float(spec.confinement.clearance_mm) - sphere - offset


def _standoff_warnings(spec: JobSpec, robot: Robot, file: str, root: yaml.Node) -> list[str]:
    """One warning per standoff key (the job's, or an operation's own) that can never clear
    the part (see :func:`min_clearing_standoff`), naming the operations it fails; only where
    the part is kept out and the operations have approaches."""
    if spec.part is None or not spec.confinement.include_part:
        return []
    least = min_clearing_standoff(spec, robot)
    sphere, offset = _sphere_and_offset(spec, robot)
    failing: dict[tuple[str | int, ...], tuple[float, list[str]]] = {}
    for i, op in enumerate(spec.operations):
        if op.type == "inspect" or (isinstance(op, PathSpec) and not op.approach):
            continue
        own = op.standoff_mm is not None
        standoff = float(op.standoff_mm) if op.standoff_mm is not None else spec.safe_standoff_mm
        if standoff < least:
            loc: tuple[str | int, ...] = (
                ("operations", i, "standoff_mm") if own else ("safe_standoff_mm",)
            )
            failing.setdefault(loc, (standoff, []))[1].append(repr(op.name))
    out = []
    for loc, (standoff, names) in failing.items():
        node, found = node_at(root, list(loc))
        line = node.start_mark.line + 1 if found and node is not None else None
        at = f"{file}:{line}" if line else file
        out.append(
            f"warning: {at}: {'.'.join(map(str, loc))}: {standoff:g} mm can never clear: every "
            f"approach and retract of {', '.join(names)} collides; at least {least:g} mm could "
            f"work (body radius {float(robot.body_radius[2]):g} + clearance_mm "
            f"{float(spec.confinement.clearance_mm):g} - tip sphere radius {sphere:g} - tool "
            f"offset {offset:g})"
        )
    return out


def load_job(path: str | os.PathLike) -> Job:
    """Read, validate and build a job: robot, part mesh (mm, part coords), confinement.

    Raises:
        JobError: the file is missing, empty, malformed, violates the schema, or names a mesh
            that cannot be loaded. The message is one line: ``file:line: key: what``.
    """
    path = Path(path)
    file = short_path(path)
    try:
        raw = read_limited(path, MAX_JOB_BYTES, "job file")
    except InputError as exc:
        raise JobError(str(exc).split(": ", 1)[-1], file=file) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise JobError("the job file is not UTF-8 text", file=file) from None
    spec, root = parse_job(text, file)
    base_dir = path.parent
    warn: list[str] = []
    part = None
    if spec.part is not None:
        part = _mesh(spec.part, base_dir, file, root, ["part", "mesh"])
    try:
        robot = _robot(spec.robot)
    except InputError as exc:
        raise JobError(str(exc), file=file, key="robot", line=line_at(root, ["robot"])) from None
    lo, hi = np.degrees(robot.joint_limits[:, 0]), np.degrees(robot.joint_limits[:, 1])
    for i, op in enumerate(spec.operations):
        hold = np.asarray(op.hold_deg, dtype=float)
        bad = np.flatnonzero((hold < lo - 1e-9) | (hold > hi + 1e-9))
        if len(bad):
            k = int(bad[0])
            loc = ["operations", i, "hold_deg"]
            raise JobError(
                f"{JOINT_NAMES[k]} = {hold[k]:g} deg is outside its limits "
                f"[{lo[k]:g}, {hi[k]:g}] deg",
                file=file,
                key=".".join(map(str, loc)),
                line=line_at(root, loc),
            )
    confinement = _confinement(spec, part, base_dir, file, root, warn)
    warn += _standoff_warnings(spec, robot, file, root)
    return Job(
        name=spec.name,
        path=path,
        sha256=hashlib.sha256(raw).hexdigest(),
        spec=spec,
        robot=robot,
        part=part,
        confinement=confinement,
        max_dof=int(spec.confinement.max_dof),
        tolerances=Tolerances.from_spec(spec.tolerances),
        operations=tuple(spec.operations),
        feed_mm_s=float(spec.feed_mm_s),
        safe_standoff_mm=float(spec.safe_standoff_mm),
        warnings=tuple(warn),
        op_lines=tuple(line_at(root, ["operations", i]) for i in range(len(spec.operations))),
    )


# --------------------------------------------------------------------------- the work ahead

#: Tool-path points a plan may have without ``--max-points``: at a few hundred points a second
#: (IK at up to 6 DoF, clearance, the time law), about five minutes of planning.
DEFAULT_MAX_POINTS = 50_000


def estimate_points(job: Job) -> tuple[int, ...]:
    """The tool-path points each operation will have, estimated from its spacings and extent
    before any is made (approach and retract points included), ``(len(operations),)``.

    Exact for ``raster`` (before the misses are dropped), ``points`` and ``inspect``, and for
    ``path`` up to its resampling; for ``contour`` each level is taken as a loop of pi times the
    part's bounding-box diagonal (the dome example: 356 estimated, 123 made).
    """
    diag = 0.0 if job.part is None else float(np.linalg.norm(job.part.extents))
    return tuple(_estimate(op, diag) for op in job.operations)


def _estimate(op: OperationSpec, diag_mm: float) -> int:
    if isinstance(op, RasterSpec):
        length, width = op.region.size_mm
        n_along = max(1, math.ceil(length / op.sample_interval_mm - 1e-9)) + 1
        n_lines = math.floor(width / op.stepover_mm + 1e-9) + 1
        return (n_along + 2) * n_lines
    if isinstance(op, ContourSpec):
        if op.heights_mm is not None:
            levels = len(op.heights_mm)
        else:
            assert op.from_mm is not None and op.to_mm is not None and op.stepdown_mm is not None
            levels = math.floor(abs(op.to_mm - op.from_mm) / op.stepdown_mm) + 1
        return levels * (math.ceil(math.pi * diag_mm / op.sample_interval_mm) + 3)
    if isinstance(op, PathSpec):
        pts = np.asarray(op.points_mm, dtype=float)
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        return math.ceil(length / op.sample_interval_mm) + len(pts) + 2
    if isinstance(op, PointsSpec):
        return 3 * len(op.spots_mm)
    return len(op.targets_mm)


def check_budget(job: Job, max_points: int = DEFAULT_MAX_POINTS) -> tuple[int, ...]:
    """:func:`estimate_points`, or a :class:`JobError` at the first operation over the budget.

    Raises:
        JobError: the job as a whole would have more than ``max_points`` points; the message
            names the largest operation, the estimate and the option that raises the budget.
    """
    est = estimate_points(job)
    total = sum(est)
    if total > max_points:
        i = int(np.argmax(est))
        raise job.error(
            job.operations[i],
            f"about {total:,} tool-path points in the job ({est[i]:,} in {job.operations[i].name}"
            f"), more than the budget of {max_points:,} (about 5 minutes of planning); coarser "
            f"spacings, or --max-points {total} to plan it anyway",
        )
    return est
