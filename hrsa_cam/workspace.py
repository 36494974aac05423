"""Workspace of the stage-4 tip (Sec. 3.3, Fig. 5): sampled cloud and true extents.

The extents are found by bounded optimisation from the best samples, not read off a sample,
so they are the model's own maxima to the optimiser's tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from . import kinematics as kin
from .constants import DEFAULT_JOINT_LIMITS_RAD, DEFAULT_LENGTHS_MM

ArrayLike = np.typing.ArrayLike


@dataclass(frozen=True)
class WorkspaceSample:
    """A sampled cloud. ``q``: ``(N, 6)`` rad; ``tips``: ``(N, 3)`` mm; ``section_ends``:
    ``(N, 3, 3)`` mm, the tip of sections 1, 2 and 3."""

    q: np.ndarray
    tips: np.ndarray
    section_ends: np.ndarray


@dataclass(frozen=True)
class Extents:
    """True extents of the tip over the joint limits, mm, and the joints that reach them (rad)."""

    max_height_mm: float
    min_height_mm: float
    max_radius_mm: float
    q_max_height: np.ndarray
    q_min_height: np.ndarray
    q_max_radius: np.ndarray

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: the three figures, and the joints in degrees."""
        return {
            "max_height_mm": self.max_height_mm,
            "min_height_mm": self.min_height_mm,
            "max_radius_mm": self.max_radius_mm,
            "max_diameter_mm": 2 * self.max_radius_mm,
            "q_max_height_deg": (np.rad2deg(self.q_max_height).round(6) + 0.0).tolist(),
            "q_min_height_deg": (np.rad2deg(self.q_min_height).round(6) + 0.0).tolist(),
            "q_max_radius_deg": (np.rad2deg(self.q_max_radius).round(6) + 0.0).tolist(),
        }


def _limits(joint_limits: ArrayLike | None) -> np.ndarray:
    lim = np.asarray(DEFAULT_JOINT_LIMITS_RAD if joint_limits is None else joint_limits, float)
    if lim.shape != (6, 2):
        raise kin.ShapeError(f"expected (6, 2), got {lim.shape}", where="joint_limits")
    return lim


def sample(
    n: int,
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    joint_limits: ArrayLike | None = None,
    seed: int = 0,
) -> WorkspaceSample:
    """``n`` configurations drawn uniformly in the joint limits, with tips and section ends."""
    if int(n) < 1:
        raise kin.InputError(f"expected at least 1 sample, got {n}", where="samples")
    lim = _limits(joint_limits)
    rng = np.random.default_rng(seed)
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(int(n), 6))
    F = kin.frames(q, lengths)
    ends = F[:, [2, 5, 8]][..., :3, 3]
    return WorkspaceSample(q, ends[:, 2], ends)


def extents(
    lengths: ArrayLike = DEFAULT_LENGTHS_MM,
    joint_limits: ArrayLike | None = None,
    samples: int = 20000,
    starts: int = 8,
    seed: int = 0,
) -> Extents:
    """Maximum and minimum tip height (z) and maximum radius (distance from the base z axis).

    Each objective is maximised with L-BFGS-B inside the joint limits from the ``starts`` best
    of ``samples`` random configurations, with its exact gradient from :func:`kinematics.jacobian`.
    """
    lengths = kin.check_lengths(lengths)
    lim = _limits(joint_limits)
    cloud = sample(samples, lengths, lim, seed)
    bounds = list(map(tuple, lim))

    def best(score, grad, seeds_q):
        top = np.argsort(-score(cloud.q))[:starts]
        starts_q = np.vstack([cloud.q[top], seeds_q])
        results = []
        for x0 in starts_q:
            res = minimize(
                lambda x: (-score(x[None])[0], -grad(x)),
                np.clip(x0, lim[:, 0], lim[:, 1]),
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 500},
            )
            results.append((float(-res.fun), res.x))
        return max(results, key=lambda r: r[0])

    def z(q):
        return kin.forward(q, lengths)[..., 2, 3]

    def dz(x):
        return kin.jacobian(x, lengths)[2, :]

    def rho2(q):
        p = kin.forward(q, lengths)[..., :2, 3]
        return np.sum(p * p, axis=-1)

    def drho2(x):
        p = kin.forward(x, lengths)[:2, 3]
        return 2 * p @ kin.jacobian(x, lengths)[:2, :]

    straight = np.zeros((1, 6))
    hi, q_hi = best(z, dz, straight)
    lo, q_lo = best(lambda q: -z(q), lambda x: -dz(x), np.zeros((0, 6)))
    r2, q_r = best(rho2, drho2, np.zeros((0, 6)))
    return Extents(hi, -lo, float(np.sqrt(r2)), q_hi, q_lo, q_r)
