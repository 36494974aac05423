"""hrsa-cam: CAM for in-situ repair and inspection with a hyper-redundant snake arm.

Units are mm and radians. Poses are ``(..., 4, 4)`` numpy arrays; joints ``(..., 6)`` in the
paper's order ``(qd1, qb1, qd2, qb2, qd3, qb3)``.
"""

from __future__ import annotations

from .exceptions import HrsaError, InputError
from .kinematics import backbone, forward, frames, jacobian, section_transform
from .robot import Robot

__version__ = "0.1.0"

__all__ = [
    "HrsaError",
    "InputError",
    "Robot",
    "__version__",
    "backbone",
    "forward",
    "frames",
    "jacobian",
    "section_transform",
]
