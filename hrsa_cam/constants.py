"""Physical and numerical constants, in one place, with their units.

Units inside the package are millimetres and radians. Degrees appear only at the edges
(YAML fields, CLI flags, program axis words) and are always named ``..._deg``.
"""

from __future__ import annotations

import math

#: Arc length of each stage-4 section in the paper's simulations, mm.
DEFAULT_LENGTHS_MM: tuple[float, float, float] = (100.0, 100.0, 100.0)

#: The paper's range for every direction and bend angle, rad (Sec. 1 and 3.4).
JOINT_LIMIT_RAD: float = math.pi / 2

#: Default joint limits, (6, 2) as ((lo, hi), ...) in the paper's joint order, rad.
DEFAULT_JOINT_LIMITS_RAD: tuple[tuple[float, float], ...] = (
    (-JOINT_LIMIT_RAD, JOINT_LIMIT_RAD),
) * 6

#: IK success tolerances (the job tolerances are the JOB_* below): tip position in mm,
#: orientation (or tool-axis angle) in rad.
IK_POSITION_TOL_MM: float = 1e-6
IK_ANGLE_TOL_RAD: float = 1e-9

#: Default body radius of each section, mm (a 12 mm diameter last stage).
DEFAULT_BODY_RADIUS_MM: tuple[float, float, float] = (6.0, 6.0, 6.0)

#: Default limits on the bending-vector rates of each section, per component:
#: rad/s, rad/s^2, rad/s^3. Tendon speeds are linear in these
#: (docs/model-notes.md#bending-vector).
DEFAULT_VEL_LIMIT: float = 1.0
DEFAULT_ACC_LIMIT: float = 5.0
DEFAULT_JERK_LIMIT: float = 50.0

#: Joint names in the paper's order, and the RS274 axis letters that carry them.
JOINT_NAMES: tuple[str, ...] = ("qd1", "qb1", "qd2", "qb2", "qd3", "qb3")
AXIS_LETTERS: tuple[str, ...] = ("X", "Y", "Z", "A", "B", "C")

# --------------------------------------------------------------------------- job-file defaults
# What a job file gets for a key it leaves out (hrsa_cam.job). Named JOB_* so that they are not
# taken for the library's own defaults above (the IK tolerance, for one, is 1e-6 mm).

#: Clearance kept between the arm's body and any keep-out, mm.
JOB_CLEARANCE_MM: float = 2.0
#: Body clearance (beyond ``clearance_mm``) below which the planner uses the arm's free motion
#: (the roll about the tool axis at 6 DoF) to raise it, mm: about the tip error of an
#: uncalibrated arm (4-6 mm, README "In situ"), the margin that an arm off its model needs.
JOB_CLEARANCE_GOAL_MM: float = 5.0
#: Length of arm at the tool, measured back along the backbone, exempt from clearance where
#: the tool is meant to touch the part, mm.
JOB_TIP_EXEMPT_MM: float = 15.0
#: Distance of approach, retract and link points from the surface, mm.
JOB_SAFE_STANDOFF_MM: float = 20.0
#: Tolerance on every planned tip position, mm.
JOB_POSITION_TOL_MM: float = 0.01
#: Tolerance on every planned tool-axis angle (the aim angle for inspection), deg (a YAML field).
JOB_AXIS_TOL_DEG: float = 0.5
#: Deviation allowed between the timed path and the planned one, mm.
JOB_PATH_TOL_MM: float = 0.05
#: Feed along cutting passes, mm/s.
JOB_FEED_MM_S: float = 5.0
#: Body radius of every section, mm (the robot's own default, one value).
JOB_BODY_RADIUS_MM: float = DEFAULT_BODY_RADIUS_MM[0]

#: One inch, mm (a part mesh with ``units: inch``).
INCH_MM: float = 25.4

#: Share of the path tolerance that the program's block placement may use (the chord between
#: blocks against the planned curve); the planner gives the curve the rest.
CHORD_SAFETY: float = 0.5
