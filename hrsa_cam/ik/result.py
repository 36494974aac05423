"""What an IK solve returns: the per-target status codes and the result value type."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

__all__ = ["IKResult", "IKStatus"]


class IKStatus(IntEnum):
    """Outcome per target.

    - ``OK``: the independent FK check is within both tolerances (for ``"position"``: position).
    - ``NOT_CONVERGED``: the iteration budget ran out with the error still decreasing.
    - ``OFF_REACHABLE_SET``: every start ended at a stationary best fit (or a joint limit) with
      an error above tolerance: the target is, as far as the search can tell, not reachable.
    - ``APPROXIMATE``: a paper method that only approximates ran; its error is above tolerance.
    """

    OK = 0
    NOT_CONVERGED = 1
    OFF_REACHABLE_SET = 2
    APPROXIMATE = 3


@dataclass(frozen=True)
class IKResult:
    """Result of :func:`solve` or :func:`solve_path`; arrays have the targets' batch shape.

    Attributes:
        q: ``(..., 6)`` joints, rad, within the joint limits; held joints as given.
        w: ``(..., 6)`` the same configuration as bending vectors, rad (what the time law uses).
        position_error: ``(...)`` mm, from an independent FK of ``q`` (see the module doc).
        angle_error: ``(...)`` rad, likewise.
        success: ``(...)`` bool, the errors within tolerance.
        status: ``(...)`` int8 :class:`IKStatus` codes.
        iterations: ``(...)`` int32, solver iterations spent, over all starts.
        standoff: ``(...)`` mm for ``task="aim"``, NaN otherwise.
        task, dof, method: what was solved.
    """

    q: np.ndarray
    w: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    success: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    standoff: np.ndarray
    task: str
    dof: int
    method: str
