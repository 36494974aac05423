"""The motion the program commands between tool-path points, in bending-vector coordinates.

Two kinds of motion exist (see :mod:`hrsa_cam.timing`):

- a cutting pass is a C2 cubic spline ``w(s)`` through the IK solutions of its points,
  parameterised by the arc length ``s`` (mm) of the curve the tool tip follows
  (:func:`pass_curve`);
- approach, retract, link and inspection moves are straight lines in ``w``
  (:func:`move_line`).

The time law and the planner both build the curves here, so that the planner judges exactly
the curve the program will command. Units: mm and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from . import kinematics as kin
from .exceptions import ShapeError
from .robot import Robot

__all__ = [
    "DUPLICATE_MM",
    "PassCurve",
    "curve_length",
    "move_line",
    "pass_curve",
    "tip_rate",
]

#: Consecutive targets closer than this are one point of the pass (mm).
DUPLICATE_MM = 1e-9


def tip_rate(robot: Robot, spline: CubicSpline, s: np.ndarray) -> np.ndarray:
    """``|d tip / ds|`` of the tool tip along ``w(s)``, ``(M,)`` (1 for unit-speed curves)."""
    w, dw = spline(s), spline(s, 1)
    J = robot.commanded_bending_jacobian(w)
    T = robot.commanded_forward_bending(w)
    lever = T[:, :3, :3] @ robot.tool[:3, 3]
    v = np.einsum("mij,mj->mi", J[:, :3], dw)
    om = np.einsum("mij,mj->mi", J[:, 3:], dw)
    return np.linalg.norm(v + np.cross(om, lever), axis=1)


def curve_length(robot: Robot, spline: CubicSpline, s: np.ndarray) -> np.ndarray:
    """Arc length of the tip's curve at the knots ``s``, mm (3-point Gauss-Legendre per
    interval)."""
    h = np.diff(s)
    nodes = np.array([0.5 - math.sqrt(0.15), 0.5, 0.5 + math.sqrt(0.15)])
    weights = np.array([5.0, 8.0, 5.0]) / 18.0
    at = (s[:-1, None] + h[:, None] * nodes).ravel()
    rate = tip_rate(robot, spline, at).reshape(-1, 3)
    # Strictly increasing even where the tip all but stops (the spline needs it).
    return np.concatenate([[0.0], np.cumsum(np.maximum(h * (rate @ weights), 1e-6 * h))])


@dataclass(frozen=True, eq=False)
class PassCurve:
    """The commanded curve of one cutting pass: ``w(s)``.

    Attributes:
        points: ``(K,)`` indices (into the positions given to :func:`pass_curve`) of the knots,
            consecutive duplicates (closer than :data:`DUPLICATE_MM`) dropped.
        s: ``(K,)`` arc length of the knots along the tip's curve, mm (strictly increasing).
        spline: ``w(s)``, a C2 cubic spline (not-a-knot ends), rad per mm^k.
    """

    points: np.ndarray
    s: np.ndarray
    spline: CubicSpline

    def sample(self, per_interval: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``per_interval`` samples in every knot interval, the interval's start included, and
        the last knot.

        Returns:
            ``w (M, 6)`` rad, ``interval (M,)`` int (knot interval ``i`` runs from knot ``i``
            to ``i + 1``; the last knot has interval ``K - 2``) and ``frac (M,)`` in
            ``[0, 1]``, the fraction of the interval's arc length, with
            ``M = (K - 1) * per_interval + 1``.
        """
        if per_interval < 1:
            raise ShapeError(f"per_interval must be >= 1, got {per_interval}")
        n = len(self.s) - 1
        frac = np.tile(np.arange(per_interval) / per_interval, n)
        interval = np.repeat(np.arange(n), per_interval)
        frac = np.append(frac, 1.0)
        interval = np.append(interval, n - 1)
        at = self.s[interval] + frac * (self.s[interval + 1] - self.s[interval])
        return self.spline(at), interval, frac


def pass_curve(robot: Robot, positions: np.ndarray, q: np.ndarray) -> PassCurve:
    """The curve the time law commands through the points of one pass.

    Args:
        robot: the robot (lengths and tool, for the tip's arc length).
        positions: ``(K, 3)`` tool-tip targets of the pass, mm (at least two distinct).
        q: ``(K, 6)`` their commanded joints, rad (``Robot.commanded_joints``; the tip's
            geometry is the calibrated model's).

    Returns:
        The :class:`PassCurve`: ``w(s)`` through ``to_bending_vector(q)``, with ``s`` the arc
        length of the tip's curve at the knots (the polyline's length, then one fixed-point
        step onto the length of the curve the tip follows; that leaves ``|d tip / ds|``
        within ~1e-4 of 1).
    """
    positions = np.asarray(positions, dtype=float)
    q = np.asarray(q, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or q.shape != (len(positions), 6):
        raise ShapeError(
            f"expected (K, 3) positions and (K, 6) q, got {positions.shape}, {q.shape}"
        )
    step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    keep = np.concatenate([[True], step > DUPLICATE_MM])
    idx = np.flatnonzero(keep)
    pos = positions[idx]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    w = kin.to_bending_vector(q[idx])
    s = curve_length(robot, CubicSpline(s, w, axis=0), s)
    return PassCurve(points=idx, s=s, spline=CubicSpline(s, w, axis=0))


def move_line(w0: np.ndarray, w1: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spread on the straight line in ``w`` from ``w0 (6,)`` to
    ``w1 (6,)``, both ends included (``n >= 2``): ``(n, 6)`` rad. The time law's
    rest-to-rest moves follow this line (phase-synchronised ruckig moves)."""
    if n < 2:
        raise ShapeError(f"a move line needs n >= 2 samples, got {n}")
    t = np.linspace(0.0, 1.0, n)[:, None]
    w0, w1 = np.asarray(w0, dtype=float), np.asarray(w1, dtype=float)
    return w0 + t * (w1 - w0)
