"""Calibration of the arm's model from measured tool poses (``hrsa calibrate``).

The model (18 parameters, in this order, see :data:`PARAM_NAMES`):

- ``length1..3``: section arc lengths, mm;
- ``base.x, base.y, base.z``: stage-4 base position in the job frame, mm;
- ``base.rx, base.ry, base.rz``: a rotation vector ``phi`` *in the base frame* with
  ``R_base = R_nominal Exp(phi)``, rad;
- ``tool.x, tool.y, tool.z``: the tool tip in the end-effector frame, mm (the tool axis is
  taken from the job);
- ``bend_gain1..3`` and ``direction_offset1..3`` (rad): actual ``qb = gain * qb_cmd``, actual
  ``qd = qd_cmd + offset``, i.e. ``w_actual = gain R(offset) w_cmd`` per section.

Gauge: sections have no twist, so ``Rz(a) T(w) = T(R(a) w) Rz(a)``. Turning the base about its
own z axis by ``a``, every direction offset by ``-a`` and the tool offset by ``-a`` about the
end-effector z leaves every tool tip where it was, and the tool axis too when it is the
end-effector z. Tip measurements cannot tell these apart, so ``base.rz`` is held at the job's
value then (:func:`gauge_fixed`); the direction offsets absorb it. That is a convention, not a
loss: the calibrated model predicts the same poses.

Method: :func:`scipy.optimize.least_squares` in scaled parameters (:data:`PARAM_SCALES`) with
the exact Jacobian (:func:`jacobians`, the chain rule through
:func:`hrsa_cam.kinematics.bending_jacobian`), a robust ``soft_l1`` loss to find the outliers,
then a plain fit on the inliers for the covariance ``s^2 (J^T J)^-1``. Parameters the
measurements cannot separate (rank and conditioning of the column-normalised Jacobian, or a
standard deviation larger than the parameter's scale) are named and held at the job's values
instead of being fitted to noise. A deterministic hold-out (every
5th row) is predicted by a fit to the rest: an honest prediction error.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from . import kinematics as kin
from .exceptions import InputError
from .robot import Robot

__all__ = [
    "JOINT_COLUMNS",
    "PARAM_NAMES",
    "CalibrationResult",
    "Measurements",
    "calibrate",
    "gauge_fixed",
    "jacobians",
    "plan_poses",
    "predict",
    "robot_from_params",
    "robot_params",
]

#: The measurement CSV's columns: commanded joints (deg), measured tip (mm), optional axis.
JOINT_COLUMNS = ("qd1_deg", "qb1_deg", "qd2_deg", "qb2_deg", "qd3_deg", "qb3_deg")
TIP_COLUMNS = ("x_mm", "y_mm", "z_mm")
AXIS_COLUMNS = ("ax", "ay", "az")

PARAM_NAMES: tuple[str, ...] = (
    *(f"length{k}" for k in (1, 2, 3)),
    "base.x",
    "base.y",
    "base.z",
    "base.rx",
    "base.ry",
    "base.rz",
    "tool.x",
    "tool.y",
    "tool.z",
    *(f"bend_gain{k}" for k in (1, 2, 3)),
    *(f"direction_offset{k}" for k in (1, 2, 3)),
)
N_PARAMS = len(PARAM_NAMES)
#: Typical size of each parameter's error (mm, rad, or 1 for gains): the optimiser's scaling.
PARAM_SCALES = np.array([1.0] * 6 + [0.01] * 3 + [1.0] * 3 + [0.01] * 6)
#: Weight of a measured tool-axis residual (rad) against a tip residual (mm): 0.1 mrad of axis
#: counts like 0.01 mm of tip.
AXIS_WEIGHT_MM = 100.0
#: A direction of the column-normalised Jacobian whose singular value is below this fraction of
#: the largest is not determined by the measurements.
RCOND = 1e-6
#: A parameter whose standard deviation exceeds this many of its :data:`PARAM_SCALES` is no
#: better known after the fit than before (1 mm, 0.6 deg, 1 % of gain): held, and named.
POORLY_DETERMINED = 1.0
#: A row whose residual exceeds this many robust standard deviations is an outlier.
OUTLIER_SIGMAS = 5.5
#: Every ``HOLDOUT_EVERY``-th row is held out (when there are at least ``HOLDOUT_MIN_ROWS``).
HOLDOUT_EVERY = 5
HOLDOUT_MIN_ROWS = 30
_AXIS_UNIT_TOL = 0.02


# --------------------------------------------------------------------------- measurements


@dataclass(frozen=True, eq=False)
class Measurements:
    """Measured tool poses.

    Attributes:
        q_cmd: ``(N, 6)`` commanded joints, rad.
        tip: ``(N, 3)`` measured tool tip in the job frame, mm.
        axis: ``(N, 3)`` measured unit tool axis, or None (not measured).
        lines: ``(N,)`` 1-based line of each row in its file (row number if made in memory).
    """

    q_cmd: np.ndarray
    tip: np.ndarray
    axis: np.ndarray | None
    lines: np.ndarray

    def __len__(self) -> int:
        return len(self.q_cmd)

    def subset(self, rows: np.ndarray) -> Measurements:
        """The measurements of ``rows`` (a bool mask or indices)."""
        axis = None if self.axis is None else self.axis[rows]
        return Measurements(self.q_cmd[rows], self.tip[rows], axis, self.lines[rows])

    @classmethod
    def from_arrays(
        cls, q_cmd: np.ndarray, tip: np.ndarray, axis: np.ndarray | None = None
    ) -> Measurements:
        """From arrays (rad, mm); rows are numbered 1..N."""
        q = kin.check_joints(q_cmd, "q_cmd").reshape(-1, 6)
        p = np.asarray(tip, dtype=float).reshape(len(q), 3)
        a = None if axis is None else np.asarray(axis, dtype=float).reshape(len(q), 3)
        return cls(q, p, a, np.arange(1, len(q) + 1))

    @classmethod
    def from_csv(cls, path: str | os.PathLike) -> Measurements:
        """Read the measurement CSV (see :data:`JOINT_COLUMNS`). Lines starting with ``#`` and
        blank lines are skipped.

        Raises:
            InputError: ``FILE:LINE: column: what`` for a missing column, a bad number, an axis
                that is not a unit vector, or no rows.
        """
        file = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8-sig")  # a spreadsheet's BOM
        except FileNotFoundError:
            raise InputError("no such measurement file", where=file) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read the measurement file ({exc})", where=file) from None
        rows = [
            (n, line)
            for n, line in enumerate(text.splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")
        ]
        if not rows:
            raise InputError("the measurement file is empty", where=file)
        header_line, header = rows[0]
        cols = [c.strip() for c in next(csv.reader([header]))]
        has_axis = _check_header(cols, f"{file}:{header_line}")
        wanted = JOINT_COLUMNS + TIP_COLUMNS + (AXIS_COLUMNS if has_axis else ())
        index = [cols.index(c) for c in wanted]
        values = np.empty((len(rows) - 1, len(wanted)))
        lines = np.array([n for n, _ in rows[1:]], dtype=int)
        for r, (n, line) in enumerate(rows[1:]):
            values[r] = _parse_row(line, cols, index, wanted, f"{file}:{n}")
        if len(values) == 0:
            raise InputError("no measurement rows after the header", where=file)
        axis = None
        if has_axis:
            axis = values[:, 9:12]
            norm = np.linalg.norm(axis, axis=1)
            bad = np.flatnonzero(np.abs(norm - 1.0) > _AXIS_UNIT_TOL)
            if len(bad):
                i = int(bad[0])
                raise InputError(
                    f"ax,ay,az: expected a unit vector, got length {norm[i]:.4g}",
                    where=f"{file}:{lines[i]}",
                )
            axis = axis / norm[:, None]
        return cls(np.deg2rad(values[:, :6]), values[:, 6:9], axis, lines)


def _check_header(cols: list[str], where: str) -> bool:
    missing = [c for c in JOINT_COLUMNS + TIP_COLUMNS if c not in cols]
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(missing)}; expected "
            f"{','.join(JOINT_COLUMNS + TIP_COLUMNS)}[,ax,ay,az]",
            where=where,
        )
    known = set(JOINT_COLUMNS + TIP_COLUMNS + AXIS_COLUMNS)
    unknown = [c for c in cols if c not in known]
    if unknown:
        raise InputError(f"unknown column {unknown[0]!r}", where=where)
    if len(set(cols)) != len(cols):
        raise InputError("a column repeats", where=where)
    axis = [c in cols for c in AXIS_COLUMNS]
    if any(axis) and not all(axis):
        raise InputError("give all of ax,ay,az or none", where=where)
    return all(axis)


def _parse_row(
    line: str, cols: list[str], index: list[int], wanted: Sequence[str], where: str
) -> np.ndarray:
    cells = [c.strip() for c in next(csv.reader([line]))]
    if len(cells) != len(cols):
        raise InputError(f"expected {len(cols)} values, got {len(cells)}", where=where)
    out = np.empty(len(wanted))
    for j, (i, name) in enumerate(zip(index, wanted, strict=True)):
        try:
            out[j] = float(cells[i])
        except ValueError:
            raise InputError(f"{name}: expected a number, got {cells[i]!r}", where=where) from None
        if not math.isfinite(out[j]):
            raise InputError(f"{name}: must be finite, got {cells[i]!r}", where=where)
    if np.any(np.abs(out[:6]) > 90.0 + 1e-9):
        k = int(np.flatnonzero(np.abs(out[:6]) > 90.0 + 1e-9)[0])
        raise InputError(f"{wanted[k]}: outside [-90, 90] deg, got {out[k]:g}", where=where)
    return out


# --------------------------------------------------------------------------- the model


def _skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3) -> (..., 3, 3)`` cross-product matrices."""
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """``(3,) -> (3, 3)``: ``d Exp(phi) y / d phi = -[Exp(phi) y]_x J_l(phi)``."""
    t = float(np.linalg.norm(phi))
    K = _skew(phi)
    a = 0.5 * np.sinc(t / (2 * np.pi)) ** 2  # (1 - cos t) / t^2
    b = (t - math.sin(t)) / t**3 if t > 1e-3 else 1 / 6 - t * t / 120
    return np.eye(3) + a * K + b * (K @ K)


def robot_params(robot: Robot) -> np.ndarray:
    """The ``(18,)`` parameters of a robot, relative to its own base rotation (``phi = 0``)."""
    return np.concatenate(
        [
            robot.lengths,
            robot.base[:3, 3],
            np.zeros(3),
            robot.tool[:3, 3],
            robot.bend_gain,
            robot.direction_offset,
        ]
    )


def robot_from_params(p: np.ndarray, nominal: Robot) -> Robot:
    """The robot of parameters ``p (18,)``; ``phi`` turns ``nominal``'s base rotation, the tool
    axis, limits and radii are ``nominal``'s."""
    base = np.eye(4)
    base[:3, :3] = nominal.base[:3, :3] @ Rotation.from_rotvec(p[6:9]).as_matrix()
    base[:3, 3] = p[3:6]
    tool = np.array(nominal.tool)
    tool[:3, 3] = p[9:12]
    return replace(
        nominal, lengths=p[0:3], base=base, tool=tool, bend_gain=p[12:15], direction_offset=p[15:18]
    )


def predict(p: np.ndarray, nominal: Robot, q_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool tips ``(N, 3)`` mm and unit axes ``(N, 3)`` of commanded joints ``(N, 6)`` rad."""
    T = robot_from_params(p, nominal).commanded_tool_pose(q_cmd)
    return T[..., :3, 3], T[..., :3, 2]


def jacobians(p: np.ndarray, nominal: Robot, q_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact derivatives of :func:`predict` w.r.t. ``p``: tip ``(N, 3, 18)`` and axis
    ``(N, 3, 18)`` (mm or 1 per unit of each parameter)."""
    rb = robot_from_params(p, nominal)
    w_cmd = kin.to_bending_vector(q_cmd)
    w = rb.actual_bending(w_cmd)
    L = rb.lengths
    sec = kin.section_bending_transform(w[..., 0::2], w[..., 1::2], L)  # (N, 3, 4, 4)
    E = sec[:, 0] @ sec[:, 1] @ sec[:, 2]
    Re = E[:, :3, :3]
    rt, ra = Re @ rb.tool[:3, 3], Re @ rb.tool[:3, 2]
    x_b = E[:, :3, 3] + rt
    Jw = kin.bending_jacobian(w, L)
    Jv, Jo = Jw[:, :3], Jw[:, 3:]
    RB, R0 = rb.base[:3, :3], nominal.base[:3, :3]
    Ephi, Jl = R0.T @ RB, _left_jacobian(p[6:9])
    Jp, Ja = np.zeros((len(w), 3, N_PARAMS)), np.zeros((len(w), 3, N_PARAMS))
    prefix = [np.eye(3), sec[:, 0, :3, :3], sec[:, 0, :3, :3] @ sec[:, 1, :3, :3]]
    for k in range(3):
        Jp[:, :, k] = (RB @ prefix[k] @ (sec[:, k, :3, 3] / L[k])[..., None])[..., 0]
    Jp[:, :, 3:6] = np.eye(3)
    Jp[:, :, 6:9] = -R0 @ _skew(x_b @ Ephi.T) @ Jl
    Ja[:, :, 6:9] = -R0 @ _skew(ra @ Ephi.T) @ Jl
    Jp[:, :, 9:12] = RB @ Re
    dP_dw = RB @ (Jv - _skew(rt) @ Jo)
    dA_dw = RB @ (-_skew(ra) @ Jo)
    dw = np.zeros((len(w), 6, 6))  # d w_actual / d (gains, offsets)
    for k in range(3):
        wk = w[:, 2 * k : 2 * k + 2]
        dw[:, 2 * k : 2 * k + 2, k] = wk / rb.bend_gain[k]
        dw[:, 2 * k, 3 + k], dw[:, 2 * k + 1, 3 + k] = -wk[:, 1], wk[:, 0]
    Jp[:, :, 12:18] = dP_dw @ dw
    Ja[:, :, 12:18] = dA_dw @ dw
    return Jp, Ja


def gauge_fixed(nominal: Robot, measured_axis: bool) -> bool:
    """True when ``base.rz`` is a gauge (see the module docstring) and so is held: no axis is
    measured, or the tool axis is the end-effector z."""
    return (not measured_axis) or bool(np.allclose(nominal.tool[:3, 2], [0, 0, 1], atol=1e-12))


def _residuals(p: np.ndarray, nominal: Robot, m: Measurements) -> np.ndarray:
    """``(N, 3)`` or ``(N, 6)`` per-row residuals: tip mm, then weighted axis."""
    tip, axis = predict(p, nominal, m.q_cmd)
    r = tip - m.tip
    if m.axis is not None:
        r = np.concatenate([r, AXIS_WEIGHT_MM * (axis - m.axis)], axis=1)
    return r


def _stacked_jacobian(p: np.ndarray, nominal: Robot, m: Measurements) -> np.ndarray:
    """``(N, 3 or 6, 18)`` matching :func:`_residuals`."""
    Jp, Ja = jacobians(p, nominal, m.q_cmd)
    if m.axis is not None:
        return np.concatenate([Jp, AXIS_WEIGHT_MM * Ja], axis=1)
    return Jp


# --------------------------------------------------------------------------- identifiability


def unidentifiable(J: np.ndarray, free_params: Sequence[int]) -> list[int]:
    """Parameters that the stacked Jacobian ``J (m, 18)`` cannot separate, among ``free``.

    The columns of ``free`` are normalised to unit length (so units and scales do not matter)
    and the weakest direction of their SVD is inspected while its singular value is below
    :data:`RCOND` of the largest (or the rows are too few): the free parameter with the
    largest share in it is named and dropped, and the rest are checked again. A column that is
    zero (a parameter that moves nothing) is named at once.
    """
    free = [int(i) for i in free_params]
    out: list[int] = []
    norms = np.linalg.norm(J, axis=0)
    for i in list(free):
        if norms[i] <= 1e-12 * max(float(norms.max()), 1e-300):
            out.append(i)
            free.remove(i)
    while free:
        A = J[:, free] / norms[free]
        # full V only when the rows are too few (then U is small): the null space is needed
        _, s, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])
        weak = len(free) > len(s) or s[-1] < RCOND * s[0]
        if not weak:
            break
        v = Vt[-1]
        worst = free[int(np.argmax(np.abs(v)))]
        out.append(worst)
        free.remove(worst)
    return sorted(out)


# --------------------------------------------------------------------------- the fit


@dataclass(frozen=True, eq=False)
class _Fit:
    p: np.ndarray  # (18,)
    cov: np.ndarray  # (18, 18); NaN rows/columns for held parameters
    inliers: np.ndarray  # (N,) bool
    sigma: float  # residual standard deviation per component, mm
    unidentifiable: tuple[int, ...]


def _solve(
    nominal: Robot,
    m: Measurements,
    p_start: np.ndarray,
    free: list[int],
    loss: str,
    f_scale: float,
) -> np.ndarray:
    D = PARAM_SCALES[free]

    def unpack(z: np.ndarray) -> np.ndarray:
        p = p_start.copy()
        p[free] += D * z
        return p

    def fun(z: np.ndarray) -> np.ndarray:
        return _residuals(unpack(z), nominal, m).ravel()

    def jac(z: np.ndarray) -> np.ndarray:
        J = _stacked_jacobian(unpack(z), nominal, m)
        return J.reshape(-1, N_PARAMS)[:, free] * D

    sol = least_squares(
        fun,
        np.zeros(len(free)),
        jac=jac,
        loss=loss,
        f_scale=f_scale,
        method="trf",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=200,
    )
    return unpack(sol.x)


def _row_norms(r: np.ndarray) -> np.ndarray:
    return np.linalg.norm(r, axis=1)


def _robust_sigma(r: np.ndarray) -> float:
    """Robust per-component standard deviation of residual rows ``(N, k)``."""
    return max(1.4826 * float(np.median(np.abs(r))), 1e-9)


def _fit(nominal: Robot, m: Measurements, p0: np.ndarray, held: Sequence[int]) -> _Fit:
    """Fit with ``held`` (the gauge) and whatever the measurements cannot determine held at
    ``p0``: a parameter found undetermined at the solution, or whose standard deviation
    exceeds :data:`POORLY_DETERMINED` times its scale (the fit would return noise), is held
    and the fit repeated."""
    bad: list[int] = []
    while True:
        fit, more = _fit_once(nominal, m, p0, [*held, *bad])
        if not more:
            return _Fit(
                fit.p, fit.cov, fit.inliers, fit.sigma, tuple(sorted({*bad, *fit.unidentifiable}))
            )
        bad += more


def _fit_once(
    nominal: Robot, m: Measurements, p0: np.ndarray, held: Sequence[int]
) -> tuple[_Fit, list[int]]:
    """Robust fit (outliers), then a plain fit on the inliers, then the covariance. Also
    returns the parameters to hold and fit again without (empty when the fit stands)."""
    free = [i for i in range(N_PARAMS) if i not in held]
    J0 = _stacked_jacobian(p0, nominal, m).reshape(-1, N_PARAMS)
    bad = unidentifiable(J0, free)
    free = [i for i in free if i not in bad]
    p = _solve(nominal, m, p0, free, "soft_l1", 0.05)
    inl = np.ones(len(m), dtype=bool)
    for k in range(4):
        r = _residuals(p, nominal, m)
        sigma = _robust_sigma(r[inl])
        new = _row_norms(r) <= OUTLIER_SIGMAS * sigma * math.sqrt(r.shape[1])
        if np.array_equal(new, inl) and k > 0:
            break
        inl = new
        p = _solve(nominal, m.subset(inl), p, free, "linear", 1.0)
    sub = m.subset(inl)
    J = _stacked_jacobian(p, nominal, sub).reshape(-1, N_PARAMS)
    late = unidentifiable(J, free)
    r = _residuals(p, nominal, sub).ravel()
    dof = len(r) - len(free)
    # No redundancy: the fit interpolates, and its spread is unknown (not zero).
    s2 = float(r @ r) / dof if dof > 0 else math.nan
    cov = np.full((N_PARAMS, N_PARAMS), np.nan)
    Jf = J[:, free]
    cov[np.ix_(free, free)] = s2 * np.linalg.pinv(Jf.T @ Jf)
    fit = _Fit(p, cov, inl, math.sqrt(s2), tuple(bad))
    if late:
        return fit, late
    rel = np.sqrt(np.diag(cov))[free] / PARAM_SCALES[free]
    if np.any(rel > POORLY_DETERMINED):
        return fit, [free[int(np.nanargmax(rel))]]
    return fit, []


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A calibration.

    Attributes:
        robot: the calibrated robot (the nominal one with the fitted parameters).
        params: ``(18,)`` fitted parameters (:data:`PARAM_NAMES`); ``cov`` their ``(18, 18)``
            covariance (NaN for held parameters: the gauge and the unidentifiable ones).
        rms_before_mm, rms_after_mm, max_after_mm: tip error of the nominal and the calibrated
            model over the inlier rows, mm.
        holdout_rms_mm: tip error on the held-out rows of a fit to the others, or None when
            there are fewer than :data:`HOLDOUT_MIN_ROWS` rows.
        outliers: file lines of the rows flagged as outliers.
        unidentifiable: names of the parameters these measurements cannot separate (held at the
            job's values).
        residual_before, residual_after: ``(N,)`` tip error per row, mm.
        lines: ``(N,)`` the rows' file lines.
    """

    robot: Robot
    nominal: Robot
    params: np.ndarray
    cov: np.ndarray
    rms_before_mm: float
    rms_after_mm: float
    max_after_mm: float
    holdout_rms_mm: float | None
    outliers: tuple[int, ...]
    unidentifiable: tuple[str, ...]
    residual_before: np.ndarray
    residual_after: np.ndarray
    lines: np.ndarray

    @property
    def std(self) -> np.ndarray:
        """``(18,)`` one standard deviation per parameter (NaN where held)."""
        return np.sqrt(np.diag(self.cov))

    def as_dict(self) -> dict[str, Any]:
        """The ``--json`` document: the keys the issue fixes."""
        return {
            "parameters": _shaped(self.params, self.nominal, self.cov, std=False),
            "std": _shaped(self.params, self.nominal, self.cov, std=True),
            "rms_before_mm": self.rms_before_mm,
            "rms_after_mm": self.rms_after_mm,
            "max_after_mm": self.max_after_mm,
            "holdout_rms_mm": self.holdout_rms_mm,
            "outliers": list(self.outliers),
            "unidentifiable": list(self.unidentifiable),
        }


def _rpy_deg(p: np.ndarray, nominal: Robot) -> np.ndarray:
    R = nominal.base[:3, :3] @ Rotation.from_rotvec(p[6:9]).as_matrix()
    return Rotation.from_matrix(R).as_euler("xyz", degrees=True)


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _shaped(p: np.ndarray, nominal: Robot, cov: np.ndarray, std: bool) -> dict[str, Any]:
    """Parameters (or their standard deviations) in the issue's shape, mm and deg."""
    if std:
        v = np.sqrt(np.diag(cov))
        # rpy from phi: a numerical derivative of a smooth map, 3 x 3.
        h, G = 1e-7, np.zeros((3, 3))
        for j in range(3):
            d = np.zeros(N_PARAMS)
            d[6 + j] = h
            G[:, j] = (_rpy_deg(p + d, nominal) - _rpy_deg(p - d, nominal)) / (2 * h)
        C = np.nan_to_num(cov[6:9, 6:9], nan=0.0)
        rpy = np.sqrt(np.diag(G @ C @ G.T))
        if np.all(np.isnan(np.diag(cov)[6:9])):
            rpy = np.full(3, np.nan)
        offsets = np.degrees(v[15:18])
    else:
        v, rpy, offsets = p, _rpy_deg(p, nominal), np.degrees(p[15:18])

    def lst(a: np.ndarray) -> list[float | None]:
        return [_num(float(x)) for x in a]

    return {
        "lengths_mm": lst(v[0:3]),
        "base": {"position_mm": lst(v[3:6]), "rpy_deg": lst(rpy)},
        "tool_offset_mm": lst(v[9:12]),
        "bend_gain": lst(v[12:15]),
        "direction_offset_deg": lst(offsets),
    }


def _holdout(nominal: Robot, m: Measurements, p0: np.ndarray, held: list[int]) -> float | None:
    if len(m) < HOLDOUT_MIN_ROWS:
        return None
    out = np.arange(len(m)) % HOLDOUT_EVERY == HOLDOUT_EVERY - 1
    fit = _fit(nominal, m.subset(~out), p0, held)
    test = m.subset(out)
    r = _row_norms(_residuals(fit.p, nominal, test)[:, :3])
    sigma = fit.sigma
    keep = r <= OUTLIER_SIGMAS * sigma * math.sqrt(3)
    return float(np.sqrt(np.mean(r[keep] ** 2))) if np.any(keep) else None


def calibrate(nominal: Robot, m: Measurements) -> CalibrationResult:
    """Fit the model to measurements, starting from (and holding what cannot be fitted at) the
    nominal robot. See the module docstring for the method."""
    if len(m) == 0:
        raise InputError("no measurements", where="measurements")
    p0 = robot_params(nominal)
    held = [8] if gauge_fixed(nominal, m.axis is not None) else []
    fit = _fit(nominal, m, p0, held)
    before = _row_norms(_residuals(p0, nominal, m)[:, :3])
    after = _row_norms(_residuals(fit.p, nominal, m)[:, :3])
    inl = fit.inliers
    return CalibrationResult(
        robot=robot_from_params(fit.p, nominal),
        nominal=nominal,
        params=fit.p,
        cov=fit.cov,
        rms_before_mm=float(np.sqrt(np.mean(before[inl] ** 2))),
        rms_after_mm=float(np.sqrt(np.mean(after[inl] ** 2))),
        max_after_mm=float(after[inl].max()),
        holdout_rms_mm=_holdout(nominal, m, p0, held),
        outliers=tuple(int(x) for x in m.lines[~inl]),
        unidentifiable=tuple(PARAM_NAMES[i] for i in fit.unidentifiable),
        residual_before=before,
        residual_after=after,
        lines=m.lines,
    )


# --------------------------------------------------------------------------- outputs


def robot_block(spec_robot: Any, result: CalibrationResult) -> dict[str, Any]:
    """The job's ``robot:`` mapping (a :class:`hrsa_cam.job.RobotSpec`) with the calibrated
    lengths, base, tool offset and calibration, as plain data for YAML (mm, deg)."""
    d = spec_robot.model_dump(mode="json", exclude_none=True)
    p = result.params
    d["lengths_mm"] = [float(x) for x in p[0:3]]
    d["base"] = {
        "position_mm": [float(x) for x in p[3:6]],
        "rpy_deg": [float(x) for x in _rpy_deg(p, result.nominal)],
    }
    d.setdefault("tool", {})["offset_mm"] = [float(x) for x in p[9:12]]
    d["calibration"] = {
        "bend_gain": [float(x) for x in p[12:15]],
        "direction_offset_deg": [float(x) for x in np.degrees(p[15:18])],
    }
    return d


# --------------------------------------------------------------------------- pose planning


def _candidates(robot: Robot, n: int, seed: int) -> np.ndarray:
    """``(n, 6)`` deterministic commanded joints within the limits (scrambled Sobol)."""
    from scipy.stats import qmc

    u = qmc.Sobol(6, scramble=True, seed=seed).random(n)
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    # stay off the limits by 5 % so that the arm can reach every pose with margin
    return lo + (hi - lo) * (0.05 + 0.9 * u)


def plan_poses(
    robot: Robot,
    n: int,
    confinement: Any = None,
    *,
    candidates: int = 2048,
    seed: int = 0,
) -> tuple[np.ndarray, float, tuple[str, ...]]:
    """Propose ``n`` measurement poses: greedy D-optimal selection from deterministic
    candidates that are within the joint limits and whose body is clear of ``confinement``
    (a :class:`hrsa_cam.confinement.Confinement`, or None).

    Returns:
        ``(n, 6)`` commanded joints, rad; the condition number of the column-normalised
        Jacobian of the chosen set over the parameters that can be fitted; and the names of
        those that no pose can determine (held then: the gauge aside, e.g. ``tool.z`` with a
        zero tool offset, which equals a change of ``length3`` and ``bend_gain3``).

    Raises:
        InputError: ``n`` is too small to determine the parameters, or too few candidates are
            clear of the confinement.
    """
    held = [8] if gauge_fixed(robot, False) else []
    free = [i for i in range(N_PARAMS) if i not in held]
    need = math.ceil(len(free) / 3)
    if n < need:
        raise InputError(
            f"need at least {need} poses for {len(free)} parameters, got {n}", where="N"
        )
    q = _candidates(robot, max(candidates, 4 * n), seed)
    actual = robot.actual_joints(q)
    ok = robot.within_limits(actual)
    if confinement is not None and len(getattr(confinement, "keep_outs", ())) > 0:
        ok &= confinement.body_clearance(robot, actual).clear
    q = q[ok]
    if len(q) < n:
        raise InputError(
            f"only {len(q)} candidate poses are clear of the confinement, {n} wanted", where="N"
        )
    Jp, _ = jacobians(robot_params(robot), robot, q)
    never = unidentifiable(Jp.reshape(-1, N_PARAMS), free)
    free = [i for i in free if i not in never]
    J = Jp[:, :, free]
    scale = np.linalg.norm(J.reshape(-1, len(free)), axis=0) / math.sqrt(len(q))
    J = J / scale
    chosen = _greedy_d_optimal(J, n)
    A = J[chosen].reshape(-1, len(free))
    A = A / np.linalg.norm(A, axis=0)
    s = np.linalg.svd(A, compute_uv=False)
    return q[chosen], float(s[0] / s[-1]), tuple(PARAM_NAMES[i] for i in never)


def _greedy_d_optimal(J: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` rows-blocks of ``J (M, 3, P)`` chosen one at a time to maximise
    ``log det(sum J_i^T J_i + eps I)``, vectorised over the candidates."""
    P = J.shape[2]
    A_inv = np.eye(P) / 1e-6
    chosen: list[int] = []
    taken = np.zeros(len(J), dtype=bool)
    for _ in range(n):
        # det(A + Ji^T Ji) / det(A) = det(I3 + Ji A^-1 Ji^T)
        S = np.eye(3) + J @ A_inv @ np.swapaxes(J, 1, 2)
        gain = np.linalg.slogdet(S)[1]
        gain[taken] = -np.inf
        i = int(np.argmax(gain))
        chosen.append(i)
        taken[i] = True
        Ji = J[i]
        K = A_inv @ Ji.T @ np.linalg.inv(np.eye(3) + Ji @ A_inv @ Ji.T)
        A_inv = A_inv - K @ Ji @ A_inv
    return np.array(chosen)


def write_poses_csv(path: str | os.PathLike, q: np.ndarray) -> None:
    """Write commanded joints ``(N, 6)`` rad as a measurement-plan CSV (deg), atomically."""
    from .io import atomic_write_text

    lines = [",".join(JOINT_COLUMNS)]
    lines += [",".join(f"{x:.6f}" for x in row) for row in np.degrees(q)]
    atomic_write_text(path, "\n".join(lines) + "\n")
