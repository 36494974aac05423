"""Using the arm's redundancy (issue 11): branches per point, chosen along whole passes;
clearance gained from the free motion; repair of a failing point within a window of its pass.

Building blocks the planner calls (it owns the order of strategies and the judging):

- :func:`candidates`: ``K`` distinct IK solutions per target, ``(N, K, 6)``, with a validity
  mask from an independent FK check, the joint limits and (given a confinement) the certified
  body clearance. One batched :func:`hrsa_cam.ik.solve` over all starts; the starts are a
  deterministic family in the bending vector, the default (cold) solve, the lower strategy's
  solutions and any extra seeds (the neighbours' joints).
- :func:`choose_along_pass`: one candidate per point by dynamic programming (Viterbi) over a
  cost of motion in the bending vector between neighbours, a clearance barrier, the distance
  from the bend limits, and a penalty for a branch switch (a step over ``switch_rad``, allowed
  only where the caller will insert a checked link move). Vectorised over passes and over the
  ``K x K`` transitions: the Python loop runs over the steps of the longest pass, each step
  ``O(P K^2)`` numpy work for ``P`` passes, so the whole is linear in the points.
- :func:`improve_clearance`: gradient steps along the task's null space (for ``"axis"`` at 6 DoF
  the roll about the tool axis, 1-D; ``"position"`` 3-D) that raise a smooth minimum of the body
  clearance and of the distance from the bend limits, each step re-projected onto the task by
  Newton steps; kept only where the certified clearance rose and the FK check still passes.
- :func:`repair_window`: a failing point re-solves only its window of ``+-window`` points in its
  pass (candidates there, seeded from the window's ends, chosen by :func:`choose_along_pass`
  with the ends fixed), so the repair's cost grows with the failures, not with the path.

- :func:`serve_path`: the three above together (plus a rescue from pseudo-random starts for
  the points nothing else served), as a planner would call them on a pass, or on a stretch of
  a pass joined to the fixed joints at its ends (:class:`PathEnds`).

Frames: targets ``(N, 4, 4)`` are tool frames in the stage-4 base frame (what :mod:`hrsa_cam.ik`
takes; ``Robot.to_stage_frame`` converts part coordinates); joints ``(..., 6)`` rad; mm. Tasks:
``"axis"``, ``"position"``, ``"pose"`` (not ``"aim"``).

How the planner uses them (linear in the points): one path solve and one judgement per
strategy as now; then, instead of re-solving the whole operation from other starts,
:func:`repair_window` on the points that failed (``link_allowed`` where a checked move arrives
anyway: not between two cut points of one pass), re-judging only the windows (and the moves
at their ends), widening a window that did not mend a bounded number of times; a pass whose
repair fails goes to :func:`serve_path` on stretches around its failures
(:func:`failure_windows`), then whole, whose ``switch`` marks where the pass must be split
by a checked link move.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from . import ik
from . import kinematics as kin
from .confinement import Confinement
from .constants import IK_ANGLE_TOL_RAD, IK_POSITION_TOL_MM
from .exceptions import InputError, ShapeError
from .geometry import angle_between, rotation_angle
from .robot import Robot

__all__ = [
    "DISTINCT_RAD",
    "FD_STEP_RAD",
    "GAIN_RAMP_MAX",
    "GAIN_RAMP_RAD",
    "RESCUE_SEED",
    "RESCUE_STARTS",
    "RESCUE_TRIES",
    "Candidates",
    "ClearanceGain",
    "PassChoice",
    "PassCost",
    "PassGain",
    "PathEnds",
    "RepairResult",
    "ServedPath",
    "candidates",
    "choose_along_pass",
    "failure_windows",
    "improve_along_passes",
    "improve_clearance",
    "repair_window",
    "serve_path",
    "start_family",
]

RedundantTask = Literal["axis", "position", "pose"]

#: Two solutions of one target are distinct when their bending vectors differ by more than
#: this (max norm), rad. Smaller than any branch gap worth a choice, larger than the solver's
#: settle noise (1e-6).
DISTINCT_RAD: float = 0.05
#: Bend of the family of starts, rad (as the planner's ALT_START_BEND_RAD).
FAMILY_BEND_RAD: float = 0.35
#: Softmin weights below this are left out of the gradient (they change it by less).
_WEIGHT_FLOOR = 1e-4
#: The ascent stops for a configuration whose accepted step raised the objective by less, mm.
_ASCENT_FLAT_MM = 1e-3
#: Pseudo-random starts of :func:`serve_path`'s rescue of the points nothing else served, and
#: their fixed seed.
RESCUE_STARTS: int = 64
RESCUE_SEED: int = 20261215
#: Solutions per rescued point the clearance ascent starts from (the clearest ones).
RESCUE_TRIES: int = 3
#: Central finite-difference step in the bending vector, rad. The tool frame and backbone are
#: analytic in ``w`` (the stable sinc forms of :mod:`hrsa_cam.kinematics`): the truncation
#: error is ``O(h^2 |d3p|) ~ 1e-12 * 300 mm`` and the rounding error ``eps * 300 mm / h ~ 6e-8``
#: mm/rad, both far below anything the steps need.
FD_STEP_RAD: float = 1e-6


# --------------------------------------------------------------------------- task geometry


def _free_cols(dof: int) -> np.ndarray:
    if isinstance(dof, bool) or dof not in (2, 4, 6):
        raise InputError(f"expected 2, 4 or 6, got {dof!r}", where="dof")
    return np.arange(6 - dof, 6)


def _tool_frames(robot: Robot, w: np.ndarray) -> np.ndarray:
    """Tool frames ``(..., 4, 4)`` in the stage-4 base frame of bending vectors ``w``."""
    return kin.forward_bending(w, robot.lengths) @ robot.tool


def _task_errors(task: str, F: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (mm) and angle (rad) errors of achieved frames ``F`` against targets ``T``."""
    pos = np.linalg.norm(F[..., :3, 3] - T[..., :3, 3], axis=-1)
    if task == "pose":
        return pos, rotation_angle(T[..., :3, :3], F[..., :3, :3])
    ang = angle_between(F[..., :3, 2], T[..., :3, 2])
    return pos, np.zeros_like(pos) if task == "position" else ang


def _within(task: str, pos: np.ndarray, ang: np.ndarray, ptol: float, atol: float) -> np.ndarray:
    ok = pos <= ptol
    return ok if task == "position" else ok & (ang <= atol)


def _limit_margin(robot: Robot, q: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Smallest distance of the free joints from their limits, rad, ``(...)``."""
    lo, hi = robot.actual_joint_limits[free, 0], robot.actual_joint_limits[free, 1]
    qf = q[..., free]
    return np.min(np.minimum(qf - lo, hi - qf), axis=-1)


# --------------------------------------------------------------------------- candidates


@dataclass(frozen=True, eq=False)
class Candidates:
    """Distinct IK solutions per target.

    Attributes:
        q: ``(N, K, 6)`` joints, rad (unfilled slots repeat the slot 0 joints, invalid).
        w: ``(N, K, 6)`` the same as bending vectors, rad.
        valid: ``(N, K)`` bool: FK within tolerance, within the limits, and clear (``>= 0``)
            when a confinement was given.
        position_error: ``(N, K)`` mm, from an independent FK. angle_error: ``(N, K)`` rad.
        clearance: ``(N, K)`` mm, certified body clearance (``inf`` without a confinement;
            NaN where not computed: slots that failed the FK or limit check).
        limit_margin: ``(N, K)`` rad, the free joints' smallest distance from their limits.
        solved: targets handed to the IK (over all starts), for cost accounting.
    """

    q: np.ndarray
    w: np.ndarray
    valid: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    clearance: np.ndarray
    limit_margin: np.ndarray
    solved: int

    @property
    def any_valid(self) -> np.ndarray:
        """``(N,)`` bool: some candidate of the target is valid."""
        return np.any(self.valid, axis=1)


def start_family(hold: np.ndarray, dof: int, bend: float = FAMILY_BEND_RAD) -> np.ndarray:
    """Deterministic starts ``(S, 6)`` (joints) that bend the free sections but the last.

    6 DoF: sections 1 and 2 bent by ``bend`` at azimuths 0, 90, 180, 270 deg, as a C (same
    azimuth) and as an S (opposite), and all straight: 9. 4 DoF: section 2 at the four
    azimuths, and straight: 5. 2 DoF: the hold pose alone. Held joints are ``hold``'s.
    """
    free = _free_cols(dof)
    base_w = kin.to_bending_vector(np.asarray(hold, dtype=float))
    rows = [base_w.copy()]
    rows[0][free] = 0.0
    if dof >= 4:
        for az in np.deg2rad([0.0, 90.0, 180.0, 270.0]):
            d = bend * np.array([np.cos(az), np.sin(az)])
            shapes = [(d, -d), (d, d)] if dof == 6 else [(d, None)]
            for s1, s2 in shapes:
                w = base_w.copy()
                w[free] = 0.0
                w[6 - dof : 8 - dof] = s1
                if s2 is not None:
                    w[8 - dof : 10 - dof] = s2
                rows.append(w)
    return kin.from_bending_vector(np.array(rows))


def candidates(
    targets: np.ndarray,
    dof: int,
    robot: Robot,
    *,
    task: RedundantTask = "axis",
    hold: np.ndarray | None = None,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
    k: int = 6,
    extra_seeds: np.ndarray | None = None,
    lower: bool = True,
    cold: bool = True,
    confinement: Confinement | None = None,
    touching: np.ndarray | None = None,
) -> Candidates:
    """Up to ``k`` distinct solutions per target (see the module docstring).

    Args:
        targets: ``(N, 4, 4)`` tool frames, stage-4 base frame, mm.
        dof: 2, 4 or 6 moving joints; ``hold (6,)`` gives the held ones (zeros by default).
        task: ``"axis"`` (tip and tool axis), ``"position"`` or ``"pose"``.
        position_tol, angle_tol: the FK check's tolerances, mm and rad.
        k: slots per target.
        extra_seeds: ``(N, S, 6)`` joints to start from too (neighbours' solutions, the
            current plan's), tried first, in order.
        lower: also start from the solutions of the next lower strategy (6 -> 4: section 1
            held straight), which are themselves solutions where they meet the task.
        cold: also the default solve (no seed, the solver's own starts and restarts).
        confinement: judge the body clearance (``touching (N,)``: tip exemption) too.

    Returns:
        :class:`Candidates`; valid slots come first, in start order, each distinct from the
        earlier ones by more than :data:`DISTINCT_RAD`.
    """
    T = np.asarray(targets, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ShapeError(f"expected (N, 4, 4), got {T.shape}", where="targets")
    free = _free_cols(dof)
    h = np.zeros(6) if hold is None else np.asarray(hold, dtype=float)
    N = len(T)
    seeds, solved = _seed_block(T, dof, robot, task, h, position_tol, angle_tol, extra_seeds, lower)
    S = seeds.shape[1]
    common = dict(
        lengths=robot.lengths,
        hold=h,
        task=task,
        tool=robot.tool,
        joint_limits=robot.actual_joint_limits,
        position_tol=position_tol,
        angle_tol=angle_tol,
    )
    q_all = np.empty((N, S + int(cold), 6))
    if cold and N:
        q_all[:, 0] = ik.solve(T, dof, restarts=2, **common).q  # type: ignore[arg-type]
        solved += N
    if N and S:
        rep = np.repeat(T[:, None], S, axis=1).reshape(-1, 4, 4)
        res = ik.solve(rep, dof, seed=seeds.reshape(-1, 6), restarts=0, **common)  # type: ignore[arg-type]
        q_all[:, int(cold) :] = res.q.reshape(N, S, 6)
        solved += N * S
    return _judge_and_pick(
        q_all, T, robot, task, free, position_tol, angle_tol, k, confinement, touching, solved
    )


def _seed_block(
    T: np.ndarray,
    dof: int,
    robot: Robot,
    task: str,
    h: np.ndarray,
    ptol: float,
    atol: float,
    extra: np.ndarray | None,
    lower: bool,
) -> tuple[np.ndarray, int]:
    """Starts ``(N, S, 6)``: the extra seeds, the lower strategy's solutions, the family;
    and the targets the lower strategy's solve took."""
    N = len(T)
    parts = []
    solved = 0
    if extra is not None:
        e = np.asarray(extra, dtype=float)
        if e.ndim != 3 or e.shape[0] != N or e.shape[2] != 6:
            raise ShapeError(f"expected ({N}, S, 6), got {e.shape}", where="extra_seeds")
        e = e.copy()
        e[..., : 6 - dof] = h[: 6 - dof]
        parts.append(e)
    if lower and dof > 2 and N:
        low = ik.solve(
            T,
            dof - 2,
            lengths=robot.lengths,
            hold=h,
            task=task,  # type: ignore[arg-type]
            tool=robot.tool,
            joint_limits=robot.actual_joint_limits,
            position_tol=ptol,
            angle_tol=atol,
            restarts=0,
        ).q
        parts.append(low[:, None])
        solved = N
    fam = start_family(h, dof)
    parts.append(np.broadcast_to(fam, (N, *fam.shape)))
    return np.concatenate(parts, axis=1), solved


def _judge_and_pick(
    q_all: np.ndarray,
    T: np.ndarray,
    robot: Robot,
    task: str,
    free: np.ndarray,
    ptol: float,
    atol: float,
    k: int,
    confinement: Confinement | None,
    touching: np.ndarray | None,
    solved: int,
) -> Candidates:
    """Check every solution (independent FK, limits, clearance), then keep up to ``k``
    distinct ones per target, valid first (start order within)."""
    N, S = q_all.shape[:2]
    w_all = kin.to_bending_vector(q_all)
    F = kin.forward(q_all, robot.lengths) @ robot.tool
    pos, ang = _task_errors(task, F, T[:, None])
    ok = _within(task, pos, ang, ptol, atol) & robot.commanded_within_limits(q_all, tol=1e-12)
    clear = np.full((N, S), np.inf if confinement is None else np.nan)
    if confinement is not None and np.any(ok):
        touch = np.zeros(N, bool) if touching is None else np.asarray(touching, bool)
        ok = _clear_where_it_counts(q_all, w_all, ok, clear, k, confinement, robot, touch)
    take, count = _pick(w_all, ok, k)
    filled = np.arange(k)[None, :] < count[:, None]
    take = np.where(filled, take, take[:, :1])
    r = np.arange(N)[:, None]
    q = q_all[r, take]
    return Candidates(
        q=q,
        w=w_all[r, take],
        valid=ok[r, take] & filled,
        position_error=pos[r, take],
        angle_error=ang[r, take],
        clearance=clear[r, take],
        limit_margin=_limit_margin(robot, q, free),
        solved=solved,
    )


def _pick(w_all: np.ndarray, ok: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``k`` distinct slots per target of ``(N, S)`` candidates, valid (``ok``) first,
    start order within: the picked columns ``(N, k)`` and their count ``(N,)``."""
    N, S = ok.shape
    # Valid first, then start order: a stable sort on "not valid".
    order = np.argsort(~ok, axis=1, kind="stable")
    take = np.zeros((N, k), dtype=int)
    count = np.zeros(N, dtype=int)
    kept_w = np.full((N, k, 6), np.inf)
    for j in range(S):
        col = order[:, j]
        wj = w_all[np.arange(N), col]
        d = np.max(np.abs(kept_w - wj[:, None]), axis=2)  # (N, k), inf where empty
        new = (count < k) & np.all(d > DISTINCT_RAD, axis=1)
        rows = np.flatnonzero(new)
        take[rows, count[rows]] = col[rows]
        kept_w[rows, count[rows]] = wj[rows]
        count[rows] += 1
    return take, count


def _shadowed(w_all: np.ndarray, by: np.ndarray) -> np.ndarray:
    """``(N, S)`` bool: the candidate lies within :data:`DISTINCT_RAD` of an earlier one
    (lower start index) of its target marked ``by (N, S)``."""
    N, S = by.shape
    out = np.zeros((N, S), dtype=bool)
    for j in range(1, S):
        d = np.max(np.abs(w_all[:, :j] - w_all[:, j : j + 1]), axis=2)  # (N, j)
        out[:, j] = np.any(by[:, :j] & (d <= DISTINCT_RAD), axis=1)
    return out


def _clear_where_it_counts(
    q_all: np.ndarray,
    w_all: np.ndarray,
    fk_ok: np.ndarray,
    clear: np.ndarray,
    k: int,
    conf: Confinement,
    robot: Robot,
    touch: np.ndarray,
) -> np.ndarray:
    """The body clearance of the FK-valid candidates ``fk_ok (N, S)`` that can change the
    pick (written into ``clear``), and the validity ``(N, S)`` with it.

    A candidate within :data:`DISTINCT_RAD` of an earlier one that is valid and picked is
    never picked, valid or not (as valid it comes after that one, as invalid after every
    valid one; either way it is not distinct), and does not change what is picked before
    it: its clearance is not needed. So the first round computes the candidates that lie
    near no earlier FK-valid one, and each further round those that no earlier picked valid
    candidate covers, until every uncomputed one is covered: the pick (and every clearance
    it reports) is that of computing them all, at a fraction of the cost where many starts
    land on one branch. The uncomputed ones count as invalid (never picked either way)."""
    known = np.zeros_like(fk_ok)
    todo = fk_ok & ~_shadowed(w_all, fk_ok)
    while np.any(todo):
        rows, cols = np.nonzero(todo)
        clear[rows, cols] = conf.body_clearance(robot, q_all[rows, cols], touch[rows]).clearance
        known |= todo
        ok = fk_ok & known & (np.nan_to_num(clear, nan=-1.0) >= 0.0)
        take, count = _pick(w_all, ok, k)
        picked = np.zeros_like(ok)
        for j in range(k):
            rows = np.flatnonzero(count > j)
            picked[rows, take[rows, j]] = True
        todo = fk_ok & ~known & ~_shadowed(w_all, picked & ok)
    return fk_ok & known & (np.nan_to_num(clear, nan=-1.0) >= 0.0)


# --------------------------------------------------------------------------- the pass DP


@dataclass(frozen=True)
class PassCost:
    """Weights of :func:`choose_along_pass`'s cost (all terms dimensionless after weighting).

    Attributes:
        motion: per rad^2 of the bending-vector step between neighbours (squared norm).
        clear_soft_mm: clearance below which the barrier charges; ``clearance`` per mm^2
            below it: ``clearance * max(0, clear_soft_mm - c)^2``.
        limit_soft_rad: limit margin below which ``limit`` per rad^2 is charged.
        switch_rad: a step whose (2-)norm is above this is a branch switch, rad.
        switch: the penalty of one switch (where allowed).
    """

    motion: float = 1.0
    clear_soft_mm: float = 3.0
    clearance: float = 0.01
    limit_soft_rad: float = 0.2
    limit: float = 10.0
    switch_rad: float = 0.2
    switch: float = 100.0


@dataclass(frozen=True, eq=False)
class PassChoice:
    """What :func:`choose_along_pass` chose.

    Attributes:
        index: ``(N,)`` chosen candidate per point, -1 where none is valid.
        switch: ``(N,)`` bool, the step arriving at the point is a branch switch: the caller
            must insert (and check) a link move there.
        broken: ``(N,)`` bool, no allowed transition arrived: the chain restarts here (also a
            place for a link, or a failure to report).
        cost: ``(N,)`` the accumulated cost at each point along its pass.
    """

    index: np.ndarray
    switch: np.ndarray
    broken: np.ndarray
    cost: np.ndarray


def _runs(passes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start indices and lengths of the runs of equal consecutive ``passes`` values."""
    n = len(passes)
    starts = np.flatnonzero(np.r_[True, passes[1:] != passes[:-1]]) if n else np.zeros(0, int)
    return starts, np.diff(np.r_[starts, n])


def _unary(
    valid: np.ndarray, clearance: np.ndarray | None, margin: np.ndarray | None, c: PassCost
) -> np.ndarray:
    u = np.where(valid, 0.0, np.inf)
    if clearance is not None:
        cl = np.nan_to_num(np.asarray(clearance, float), nan=-np.inf, posinf=1e9)
        u = u + c.clearance * np.maximum(0.0, c.clear_soft_mm - cl) ** 2
    if margin is not None:
        u = u + c.limit * np.maximum(0.0, c.limit_soft_rad - np.asarray(margin, float)) ** 2
    return np.where(valid, u, np.inf)


def choose_along_pass(
    w: np.ndarray,
    valid: np.ndarray,
    *,
    clearance: np.ndarray | None = None,
    limit_margin: np.ndarray | None = None,
    passes: np.ndarray | None = None,
    link_allowed: np.ndarray | None = None,
    cost: PassCost | None = None,
) -> PassChoice:
    """One candidate per point, minimising the pass's total cost (Viterbi).

    Args:
        w: ``(N, K, 6)`` candidates' bending vectors, rad. valid: ``(N, K)``.
        clearance: ``(N, K)`` mm (barrier), limit_margin: ``(N, K)`` rad; optional.
        passes: ``(N,)`` pass index; runs of equal values are chained, runs are independent.
            None: one pass.
        link_allowed: ``(N,)`` bool, a branch switch may arrive at this point (the caller can
            insert a checked link move before it). None: nowhere.
        cost: the weights (:class:`PassCost`).

    Returns:
        :class:`PassChoice`.
    """
    c = cost or PassCost()
    w = np.asarray(w, dtype=float)
    N, K = w.shape[:2]
    valid = np.asarray(valid, bool)
    if valid.shape != (N, K):
        raise ShapeError(f"expected ({N}, {K}), got {valid.shape}", where="valid")
    p = np.zeros(N, int) if passes is None else np.asarray(passes)
    allow = np.zeros(N, bool) if link_allowed is None else np.asarray(link_allowed, bool)
    unary = _unary(valid, clearance, limit_margin, c)
    starts, lens = _runs(p)
    L = int(lens.max()) if N else 0
    # Grid (P, L): pass r's t-th point is starts[r] + t; padding repeats the last point with
    # zero cost and free transitions, which leaves the real optimum unchanged.
    t = np.arange(L)
    idx = starts[:, None] + np.minimum(t[None, :], lens[:, None] - 1)
    pad = t[None, :] >= lens[:, None]
    acc, back, sw, br = _viterbi(w[idx], unary[idx], allow[idx], pad, c)
    return _backtrack(acc, back, sw, br, idx, pad, unary[idx], N)


def _viterbi(
    wg: np.ndarray, ug: np.ndarray, ag: np.ndarray, pad: np.ndarray, c: PassCost
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Forward pass on the ``(P, L, ...)`` grid: accumulated costs ``(P, L, K)``, back
    pointers, whether the best arrival is a switch, and chain restarts ``(P, L)``."""
    P, L, K = ug.shape
    acc = np.empty((P, L, K))
    back = np.zeros((P, L, K), dtype=np.int32)
    sw = np.zeros((P, L, K), bool)
    br = np.zeros((P, L), bool)
    if L == 0:
        return acc, back, sw, br
    acc[:, 0] = ug[:, 0]
    br[:, 0] = True
    eye = np.eye(K, dtype=bool)
    sq = np.einsum("plkc,plkc->plk", wg, wg)
    for s in range(1, L):
        # Squared steps (P, Kprev, K) from the Gram matrix, without the (P, K, K, 6) differences.
        a, b = wg[:, s - 1], wg[:, s]
        step2 = np.maximum(
            sq[:, s - 1, :, None] + sq[:, s, None, :] - 2.0 * (a @ np.swapaxes(b, -1, -2)), 0.0
        )
        jump = step2 > c.switch_rad**2
        trans = c.motion * step2 + np.where(
            jump, np.where(ag[:, s, None, None], c.switch, np.inf), 0.0
        )
        trans = np.where(pad[:, s, None, None], np.where(eye, 0.0, np.inf), trans)
        tot = acc[:, s - 1, :, None] + trans  # (P, Kprev, K)
        b = np.argmin(tot, axis=1)
        best = np.take_along_axis(tot, b[:, None, :], axis=1)[:, 0]
        u = np.where(pad[:, s, None], 0.0, ug[:, s])
        dead = ~np.any(np.isfinite(best + u), axis=1) & ~pad[:, s]
        # No allowed arrival: the chain restarts from this point's own costs.
        best[dead] = 0.0
        acc[:, s] = best + u
        back[:, s] = b
        sw[:, s] = np.take_along_axis(jump, b[:, None, :], axis=1)[:, 0]
        br[:, s] = dead
    return acc, back, sw, br


def _backtrack(
    acc: np.ndarray,
    back: np.ndarray,
    sw: np.ndarray,
    br: np.ndarray,
    idx: np.ndarray,
    pad: np.ndarray,
    ug: np.ndarray,
    N: int,
) -> PassChoice:
    P, L = acc.shape[:2]
    index = np.full(N, -1)
    switch = np.zeros(N, bool)
    broken = np.zeros(N, bool)
    total = np.full(N, np.inf)
    if L == 0:
        return PassChoice(index, switch, broken, total)
    rows = np.arange(P)
    cur = np.argmin(acc[:, L - 1], axis=1)
    choice = np.empty((P, L), dtype=int)
    for s in range(L - 1, -1, -1):
        if s < L - 1:
            nxt = back[rows, s + 1, choice[:, s + 1]]
            # Where the next point restarted the chain, this one ends its own sub-chain.
            cur = np.where(br[:, s + 1], np.argmin(acc[:, s], axis=1), nxt)
        choice[:, s] = cur
    real = ~pad
    pts = idx[real]
    ch = choice[real]
    ok = np.isfinite(ug[real][np.arange(len(ch)), ch])
    index[pts] = np.where(ok, ch, -1)
    swg = sw[rows[:, None], np.arange(L)[None, :], choice] & ~br
    switch[pts] = swg[real]
    broken[pts] = (br & (np.arange(L)[None, :] > 0))[real]
    total[pts] = acc[rows[:, None], np.arange(L)[None, :], choice][real]
    return PassChoice(index, switch, broken, total)


# --------------------------------------------------------------------------- clearance


@dataclass(frozen=True, eq=False)
class ClearanceGain:
    """What :func:`improve_clearance` did.

    Attributes:
        q: ``(N, 6)`` joints, rad: moved where it helped, else as given.
        before, after: ``(N,)`` certified body clearance, mm (``Confinement.body_clearance``).
        gained: ``(N,)`` ``after - before``, mm (0 where not moved).
        limit_before, limit_after: ``(N,)`` rad, the free joints' distance from their limits.
        moved: ``(N,)`` bool.
        task_error: ``(N, 2)`` position (mm) and angle (rad) errors of ``q``, independent FK.
    """

    q: np.ndarray
    before: np.ndarray
    after: np.ndarray
    gained: np.ndarray
    limit_before: np.ndarray
    limit_after: np.ndarray
    moved: np.ndarray
    task_error: np.ndarray


@dataclass(frozen=True, eq=False)
class _Soft:
    """The smooth objective's set-up (see :func:`improve_clearance`)."""

    robot: Robot
    conf: Confinement
    free: np.ndarray
    touching: np.ndarray
    samples: int
    tau_mm: float
    limit_mm_per_rad: float
    limit_soft_rad: float | None = None

    def body(self, w: np.ndarray) -> np.ndarray:
        """Backbone samples ``(M, 3 n, 3)`` in part coordinates of ``w (M, 6)``."""
        q = kin.from_bending_vector(w)
        pts = kin.backbone(q, self.robot.lengths, self.samples).points.reshape(len(w), -1, 3)
        R, t = self.robot.base[:3, :3], self.robot.base[:3, 3]
        return pts @ R.T + t

    def offsets(self, rows: np.ndarray) -> np.ndarray:
        """``(M, 3 n)`` body radius + margin, ``inf`` on the exempt tip samples."""
        n = self.samples
        off = np.repeat(self.robot.body_radius + self.conf.clearance_mm, n)
        s = np.linspace(0.0, 1.0, n) * self.robot.lengths[2]
        exempt = np.zeros(3 * n, bool)
        exempt[2 * n :] = self.robot.lengths[2] - s < self.conf.tip_exempt_mm
        out = np.broadcast_to(off, (len(rows), 3 * n)).copy()
        out[self.touching[rows][:, None] & exempt[None, :]] = np.inf
        return out

    def terms(self, w: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clearance terms ``(M, 3 n)`` mm and limit terms ``(M, nsec)`` mm."""
        pts = self.body(w)  # (M, 3 n, 3): chains along the arm
        off = self.offsets(rows)
        # An exempt sample has nothing to keep clear of: +inf, left out of the soft minimum
        # (distance - inf would be -inf, which the soft minimum reads as an empty row).
        c = np.where(np.isfinite(off), self.conf.chain_signed_distance(pts) - off, np.inf)
        lim = self.robot.actual_joint_limits[1::2]
        bend = np.minimum(-lim[:, 0], lim[:, 1])[self.free[1::2] // 2]
        theta = np.hypot(w[:, self.free[0::2]], w[:, self.free[1::2]])
        margin = bend - theta
        if self.limit_soft_rad is not None:
            # A barrier only within limit_soft_rad of the limit: elsewhere flat, so the
            # ascent moves the arm for clearance alone.
            margin = np.minimum(margin - self.limit_soft_rad, 0.0)
        return c, self.limit_mm_per_rad * margin

    def value(self, w: np.ndarray, rows: np.ndarray) -> np.ndarray:
        c, lim = self.terms(w, rows)
        return _softmin(c, self.tau_mm)[0] + _softmin(lim, self.tau_mm)[0]

    def null_gradient(
        self,
        w: np.ndarray,
        rows: np.ndarray,
        V: np.ndarray,
        terms: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``(M, n)`` the gradient of :meth:`value` projected onto the null vectors
        ``V (M, k, n)`` (orthonormal rows, in the free columns).

        Per null vector ``v`` the clearance part is the softmin weights times the central
        differences ``(c_i(w + h v) - c_i(w - h v)) / 2h`` (``h =`` :data:`FD_STEP_RAD`) of the
        samples whose weight counts (``> _WEIGHT_FLOOR``): the body's Jacobian and the signed
        distance's gradient in one, at two distance queries of those samples per vector. The
        bend-limit part is analytic: ``-L (u, v) / |(u, v)|`` per free section. ``terms``:
        :meth:`terms` at ``w`` if known.
        """
        c, lim = self.terms(w, rows) if terms is None else terms
        pc, pl = _softmin(c, self.tau_mm)[1], _softmin(lim, self.tau_mm)[1]
        hot = pc > _WEIGHT_FLOOR
        off = self.offsets(rows)
        g_lim = np.zeros((len(w), len(self.free)))
        u, v = w[:, self.free[0::2]], w[:, self.free[1::2]]
        th = np.hypot(u, v)
        safe = np.where(th > 0, th, 1.0)
        if self.limit_soft_rad is not None:
            pl = np.where(lim < 0.0, pl, 0.0)  # the barrier's flat part has no gradient
        g_lim[:, 0::2] = -self.limit_mm_per_rad * pl * np.where(th > 0, u / safe, 0.0)
        g_lim[:, 1::2] = -self.limit_mm_per_rad * pl * np.where(th > 0, v / safe, 0.0)
        out = np.zeros((len(w), len(self.free)))
        for k in range(V.shape[1]):
            step = np.zeros_like(w)
            step[:, self.free] = FD_STEP_RAD * V[:, k]
            sd = [self.conf.signed_distance(self.body(w + sgn * step)[hot]) for sgn in (1, -1)]
            dc = np.zeros_like(c)
            dc[hot] = (sd[0] - sd[1]) / (2 * FD_STEP_RAD)
            dc[~np.isfinite(off)] = 0.0
            d_phi = np.sum(pc * dc, axis=1) + np.einsum("mn,mn->m", g_lim, V[:, k])
            out += d_phi[:, None] * V[:, k]
        return out


def _softmin(v: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Smooth minimum ``(M,)`` of rows ``v (M, J)`` (``-tau log sum exp(-v/tau)``, within
    ``tau log J`` below the true minimum) and its weights ``(M, J)`` (summing to 1)."""
    m = np.min(v, axis=1, keepdims=True)
    empty = ~np.isfinite(m[:, 0])  # nothing to keep clear of: the term is 0, flat
    m[empty] = 0.0
    e = np.exp(-(v - m) / tau)
    e[~np.isfinite(v)] = 0.0
    s = e.sum(axis=1, keepdims=True)
    s[empty] = 1.0
    return np.where(empty, 0.0, m[:, 0] - tau * np.log(s[:, 0])), e / s


def _task_jacobian(robot: Robot, w: np.ndarray, free: np.ndarray, task: str) -> np.ndarray:
    """``(M, rows, n)`` Jacobian of the task's features (tip position; tool axis z, scaled by
    the mean section length; for pose also x) in the free columns, central differences."""
    scale = float(np.mean(robot.lengths))
    cols = []
    for j in free:
        e = np.zeros(6)
        e[j] = FD_STEP_RAD
        cols.append(
            (_features(robot, w + e, task, scale) - _features(robot, w - e, task, scale))
            / (2 * FD_STEP_RAD)
        )
    return np.stack(cols, axis=-1)


def _features(robot: Robot, w: np.ndarray, task: str, scale: float) -> np.ndarray:
    F = _tool_frames(robot, w)
    parts = [F[:, :3, 3]]
    if task in ("axis", "pose"):
        parts.append(scale * F[:, :3, 2])
    if task == "pose":
        parts.append(scale * F[:, :3, 0])
    return np.concatenate(parts, axis=1)


_TASK_RANK = {"position": 3, "axis": 5, "pose": 6}


def _reproject(
    robot: Robot, w: np.ndarray, T: np.ndarray, free: np.ndarray, task: str, steps: int = 3
) -> np.ndarray:
    """Newton (minimum-norm, Gauss-Newton on the features) steps back onto the task."""
    scale = float(np.mean(robot.lengths))
    tf = _target_features(T, task, scale)
    y = w.copy()
    for _ in range(steps):
        r = tf - _features(robot, y, task, scale)
        J = _task_jacobian(robot, y, free, task)
        dy = np.einsum("mnr,mr->mn", np.linalg.pinv(J, rcond=1e-8), r)
        y[:, free] += dy
    return y


def _target_features(T: np.ndarray, task: str, scale: float) -> np.ndarray:
    parts = [T[:, :3, 3]]
    if task in ("axis", "pose"):
        parts.append(scale * T[:, :3, 2])
    if task == "pose":
        parts.append(scale * T[:, :3, 0])
    return np.concatenate(parts, axis=1)


def improve_clearance(
    q: np.ndarray,
    targets: np.ndarray,
    robot: Robot,
    confinement: Confinement,
    *,
    task: RedundantTask = "axis",
    dof: int = 6,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
    touching: np.ndarray | None = None,
    steps: int = 40,
    step_rad: float = 0.1,
    tau_mm: float = 0.25,
    limit_mm_per_rad: float = 20.0,
    samples: int = 11,
    limit_soft_rad: float | None = None,
    goal_mm: float = np.inf,
) -> ClearanceGain:
    """Move each configuration along the task's null space to raise its clearance.

    The objective is the sum of two smooth minima (:func:`_softmin`, ``tau_mm``): over the
    body samples' clearances (``samples`` per section: signed distance minus body radius minus
    the margin, tip samples exempt where ``touching``), and over the free sections' bend
    margins times ``limit_mm_per_rad`` (20: 0.1 rad from the bend limit weighs like 2 mm of
    clearance). A sum, not one minimum of both: a bend margin that the null space cannot
    change (a roll leaves every section's bend angle as it is) must not stall the clearance. Its
    gradient along each null vector is the softmin weights times the central differences of
    the samples' clearances along it (:meth:`_Soft.null_gradient`: the body Jacobian and the
    signed distance's gradient in one, :data:`FD_STEP_RAD`) plus the limit terms'. Each step
    moves by up to ``step_rad`` along the gradient's projection onto the null space of the
    task Jacobian (rank 5 for ``"axis"``, 3 for ``"position"``, 6 for ``"pose"``: no freedom
    at 6 DoF), then three Newton steps re-project onto the task; a step is kept if the
    objective rose, the FK check passes and the joints stay within their limits (else the
    step is halved). Finally a configuration keeps its moved joints only where the certified
    clearance (:meth:`Confinement.body_clearance`) is higher than before.

    Args:
        q: ``(N, 6)`` solutions of ``targets (N, 4, 4)`` (stage-4 base frame), rad.
        task, dof: the task solved and the moving joints (held ones never move).
        position_tol, angle_tol: the task tolerances every kept configuration meets (FK).
        limit_soft_rad: None: the bend-margin term always pulls away from the limits (as
            above); a value: it is a barrier only within this of a limit (flat beyond), so
            the arm moves for clearance alone where the limits are far (the planner's use:
            less motion, smoother passes).
        goal_mm: a configuration stops ascending once its smooth clearance reaches this, mm
            (enough is enough: no motion for clearance nobody asked for).

    Returns:
        :class:`ClearanceGain`.
    """
    q0 = kin.check_joints(q)
    T = np.asarray(targets, dtype=float)
    if q0.ndim != 2 or T.shape != (len(q0), 4, 4):
        raise ShapeError(f"expected q (N, 6) and targets (N, 4, 4), got {q0.shape}, {T.shape}")
    free = _free_cols(dof)
    N = len(q0)
    touch = np.zeros(N, bool) if touching is None else np.asarray(touching, bool)
    soft = _Soft(robot, confinement, free, touch, int(samples), float(tau_mm), limit_mm_per_rad)
    soft = replace(soft, limit_soft_rad=limit_soft_rad)
    w = kin.to_bending_vector(q0)
    if N and len(free) > _TASK_RANK[task]:
        tols = (position_tol, angle_tol, float(goal_mm))
        w = _ascend(soft, w, T, free, task, tols, steps, step_rad)
    return _keep_better(q0, w, T, robot, confinement, touch, free, task, position_tol, angle_tol)


def _ascend(
    soft: _Soft,
    w: np.ndarray,
    T: np.ndarray,
    free: np.ndarray,
    task: str,
    tols: tuple[float, float, float],
    steps: int,
    step_rad: float,
) -> np.ndarray:
    """Projected gradient ascent of ``soft.value`` on the task's solution set (per row);
    ``tols``: position (mm) and angle (rad) tolerances, and the clearance goal (mm)."""
    ptol, atol, goal = tols
    rows = np.arange(len(w))
    w = w.copy()
    c0, l0 = soft.terms(w, rows)
    soft_c = _softmin(c0, soft.tau_mm)[0]
    val = soft_c + _softmin(l0, soft.tau_mm)[0]
    alpha = np.full(len(w), step_rad)
    act = rows[soft_c < goal]
    direction = np.zeros((len(w), len(free)))
    probe = np.zeros(len(w), bool)
    if act.size:
        direction[act], probe[act] = _null_direction(soft, w[act], act, free, task)
    act = act[np.linalg.norm(direction[act], axis=1) > 0]
    for _ in range(steps):
        if act.size == 0:
            break
        trial, vt, (tc, tl) = _trial(
            soft, w[act], act, T[act], alpha[act, None] * direction[act], free, task, ptol, atol
        )
        # Where the gradient vanished (a body symmetric about a wall's normal: a stationary
        # point) the direction is a null vector of unknown sign: probe the other way too.
        pr = np.flatnonzero(probe[act])
        if pr.size:
            a = act[pr]
            t2, v2, (c2, l2) = _trial(
                soft, w[a], a, T[a], -alpha[a, None] * direction[a], free, task, ptol, atol
            )
            second = v2 > vt[pr]
            trial[pr[second]], vt[pr[second]] = t2[second], v2[second]
            tc[pr[second]], tl[pr[second]] = c2[second], l2[second]
        better = vt > val[act]
        acc, rej = act[better], act[~better]
        old = val[act]
        w[acc], val[acc] = trial[better], vt[better]
        alpha[acc] = np.minimum(alpha[acc] * 1.5, step_rad)
        alpha[rej] *= 0.5
        if acc.size:
            direction[acc], probe[acc] = _null_direction(
                soft, w[acc], acc, free, task, (tc[better], tl[better])
            )
        flat = np.zeros(len(w), bool)
        flat[acc] = ((vt[better] - old[better]) < _ASCENT_FLAT_MM) | (
            _softmin(tc[better], soft.tau_mm)[0] >= goal
        )
        act = act[(alpha[act] > 1e-3) & ~flat[act] & (np.linalg.norm(direction[act], axis=1) > 0)]
    return w


def _trial(
    soft: _Soft,
    w: np.ndarray,
    rows: np.ndarray,
    T: np.ndarray,
    step: np.ndarray,
    free: np.ndarray,
    task: str,
    ptol: float,
    atol: float,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """``w + step`` re-projected onto the task, its objective (``-inf`` where the FK check
    or the joint limits fail) and its :meth:`_Soft.terms`."""
    robot = soft.robot
    trial = w.copy()
    trial[:, free] += step
    trial = _reproject(robot, trial, T, free, task)
    pos, ang = _task_errors(task, _tool_frames(robot, trial), T)
    ok = _within(task, pos, ang, ptol, atol)
    ok &= robot.commanded_within_limits(kin.from_bending_vector(trial), tol=1e-12)
    c, lim = soft.terms(trial, rows)
    value = _softmin(c, soft.tau_mm)[0] + _softmin(lim, soft.tau_mm)[0]
    return trial, np.where(ok, value, -np.inf), (c, lim)


def _null_direction(
    soft: _Soft,
    w: np.ndarray,
    rows: np.ndarray,
    free: np.ndarray,
    task: str,
    terms: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Unit ascent directions ``(M, n)`` in the free columns: the objective's gradient
    projected onto the null space of the task Jacobian; where that vanishes, the first null
    vector, flagged ``(M,)`` as a probe (to be tried both ways)."""
    J = _task_jacobian(soft.robot, w, free, task)
    _, _, Vt = np.linalg.svd(J)
    V = Vt[:, _TASK_RANK[task] :, :]  # (M, n - rank, n): the null space
    gn = soft.null_gradient(w, rows, V, terms)
    norm = np.linalg.norm(gn, axis=1, keepdims=True)
    probe = norm[:, 0] <= 1e-9
    return np.where(
        probe[:, None], V[:, 0, :], gn / np.where(probe, 1.0, norm[:, 0])[:, None]
    ), probe


def _keep_better(
    q0: np.ndarray,
    w: np.ndarray,
    T: np.ndarray,
    robot: Robot,
    conf: Confinement,
    touch: np.ndarray,
    free: np.ndarray,
    task: str,
    ptol: float,
    atol: float,
) -> ClearanceGain:
    """Certified clearance before and after; keep the moved joints where it rose."""
    q1 = kin.from_bending_vector(w, reference=q0)
    q1[:, : 6 - len(free)] = q0[:, : 6 - len(free)]
    both = np.concatenate([q0, q1])
    c = conf.body_clearance(robot, both, np.r_[touch, touch]).clearance
    before, after = c[: len(q0)], c[len(q0) :]
    pos, ang = _task_errors(task, robot.tool_pose(q1), robot.base @ T)
    ok = _within(task, pos, ang, ptol, atol) & robot.commanded_within_limits(q1, tol=1e-12)
    moved = ok & (after > before)
    q = np.where(moved[:, None], q1, q0)
    p_f, a_f = _task_errors(task, robot.tool_pose(q), robot.base @ T)
    return ClearanceGain(
        q=q,
        before=before,
        after=np.where(moved, after, before),
        gained=np.where(moved, after - before, 0.0),
        limit_before=_limit_margin(robot, q0, free),
        limit_after=_limit_margin(robot, q, free),
        moved=moved,
        task_error=np.stack([p_f, a_f], axis=1),
    )


# --------------------------------------------------------------------------- along passes

#: Most change that the clearance gain adds to the bending vector between neighbouring points
#: of a pass, rad (max norm): a seed's gain is spread over its neighbours as a ramp at most
#: this steep, so the pass's curve stays about as smooth as the solve left it (measured: the
#: blade example's largest chord deviation 0.0035 mm with the gain, 0.0031 mm without, of the
#: 0.025 mm the motion judge allows; the planner's motion judge has the last word).
GAIN_RAMP_RAD: float = 0.015
#: Longest ramp each side of a seed, points; a gain that would need a longer one is scaled
#: down to fit (less gain, the same smoothness).
GAIN_RAMP_MAX: int = 8


@dataclass(frozen=True, eq=False)
class PassGain:
    """What :func:`improve_along_passes` proposes (the caller judges and takes or leaves it).

    Attributes:
        q: ``(N, 6)`` joints, rad: moved inside ``windows``, as given elsewhere.
        windows: ``(W, 2)`` ``[start, stop)`` ranges of moved points, each within one pass
            (or one point off the passes); every moved point meets the task tolerances by an
            independent FK and is within the joint limits.
        seeds: :class:`ClearanceGain` of the seeds' own ascent (certified before and after).
    """

    q: np.ndarray
    windows: np.ndarray
    seeds: ClearanceGain


def improve_along_passes(
    q: np.ndarray,
    targets: np.ndarray,
    robot: Robot,
    confinement: Confinement,
    *,
    seeds: np.ndarray,
    runs: list[np.ndarray],
    task: RedundantTask = "axis",
    dof: int = 6,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
    touching: np.ndarray | None = None,
    goal_mm: float = np.inf,
    steps: int = 4,
    samples: int = 7,
    ramp_rad: float = GAIN_RAMP_RAD,
    ramp_max: int = GAIN_RAMP_MAX,
) -> PassGain:
    """:func:`improve_clearance` at the ``seeds`` (point indices), its change in the bending
    vector spread along each seed's pass as a ramp, the whole re-projected onto the task.

    A seed's change ``dw`` goes to its pass neighbours ``j`` with the tent weight
    ``1 - |j - s| / (R + 1)``, ``R = ceil(max|dw| / ramp_rad)`` over the pass's seeds (at most
    ``ramp_max``, the changes scaled down to fit), overlapping tents averaged under their
    envelope (:func:`_ramp_field`: the change grows by at most ``ramp_rad`` per point); each
    moved point then takes three Newton steps back onto its target. The
    limit term is a barrier within :attr:`PassCost.limit_soft_rad` of a bend limit only, and a
    seed stops ascending at ``goal_mm``. A window (a run of moved points) is proposed only if
    all its points meet the task tolerances and the limits; it is not judged for clearance or
    motion here: the planner judges it as it judges any joints. Work: ``steps`` ascent steps
    per seed and one projection per ramp point, independent of the path's length.

    Args:
        q: ``(N, 6)`` joints of ``targets (N, 4, 4)`` (stage-4 base frame). seeds: ``(S,)``.
        runs: index runs ``(K,)`` of consecutive points on one pass (a seed outside them moves
            alone). Other arguments as :func:`improve_clearance`.
    """
    q0 = kin.check_joints(q)
    T = np.asarray(targets, dtype=float)
    N = len(q0)
    touch = np.zeros(N, bool) if touching is None else np.asarray(touching, bool)
    at = np.unique(np.asarray(seeds, dtype=int))
    free = _free_cols(dof)
    g = improve_clearance(
        q0[at],
        T[at],
        robot,
        confinement,
        task=task,
        dof=dof,
        position_tol=position_tol,
        angle_tol=angle_tol,
        touching=touch[at],
        steps=steps,
        samples=samples,
        goal_mm=goal_mm,
        limit_soft_rad=PassCost().limit_soft_rad,
    )
    w0 = kin.to_bending_vector(q0)
    moved = at[g.moved]
    dw = kin.to_bending_vector(g.q[g.moved]) - w0[moved]
    lo = np.arange(N)
    hi = lo + 1
    for r in runs:
        lo[r], hi[r] = r[0], r[-1] + 1
    D, reach = _ramp_field(dw, moved, lo, hi, ramp_rad, ramp_max)
    aff = np.flatnonzero(reach)
    q_out = q0.copy()
    if aff.size == 0:
        return PassGain(q_out, np.zeros((0, 2), int), g)
    w1 = _reproject(robot, w0[aff] + D[aff], T[aff], free, task)
    q1 = kin.from_bending_vector(w1, reference=q0[aff])
    q1[:, : 6 - dof] = q0[aff, : 6 - dof]
    pos, ang = _task_errors(task, robot.tool_pose(q1), robot.base @ T[aff])
    ok = _within(task, pos, ang, position_tol, angle_tol)
    ok &= robot.commanded_within_limits(q1, tol=1e-12)
    # Windows: runs of consecutive moved points of one pass (lo names the pass).
    brk = np.r_[True, (np.diff(aff) != 1) | (lo[aff][1:] != lo[aff][:-1])]
    comp = np.cumsum(brk) - 1
    good = np.bincount(comp, weights=~ok, minlength=int(comp[-1]) + 1) == 0
    take = good[comp]
    q_out[aff[take]] = q1[take]
    ends = np.r_[aff[np.flatnonzero(brk)[1:] - 1], aff[-1]] + 1
    windows = np.stack([aff[brk], ends], axis=1)[good]
    return PassGain(q_out, windows, g)


def _ramp_field(
    dw: np.ndarray, at: np.ndarray, lo: np.ndarray, hi: np.ndarray, rate: float, most: int
) -> tuple[np.ndarray, np.ndarray]:
    """The seeds' changes ``dw (S, 6)`` at points ``at (S,)`` spread within each point's pass
    ``[lo, hi)`` (see :func:`improve_along_passes`): ``(N, 6)`` change per point and ``(N,)``
    bool, the point is reached.

    The seeds of one pass get the same tent of half-width ``R = ceil(max |dw| / rate)`` (the
    largest change in the pass; at most ``most``, the pass's changes scaled down to fit); a
    point takes the tents' weighted average of the changes times the largest tent over it.
    That envelope rises at most ``1 / (R + 1)`` per point, so the change grows by at most
    ``rate`` per point at the edge of a cluster of seeds (a sum of tents would grow by
    ``rate`` per overlapping seed), and it is ``dw`` at an isolated seed.
    """
    N = len(lo)
    size = np.max(np.abs(dw), axis=1) if len(dw) else np.zeros(0)
    top = np.zeros(N)
    np.maximum.at(top, lo[at], size)  # the largest change in each seed's pass
    top = top[lo[at]]
    R = np.minimum(np.ceil(top / rate), most).astype(int)
    dw = dw * np.minimum(1.0, most * rate / np.maximum(top, 1e-300))[:, None]
    a = np.maximum(at - R, lo[at])
    b = np.minimum(at + R + 1, hi[at])
    cnt = b - a
    owner = np.repeat(np.arange(len(at)), cnt)
    j = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt) + a[owner]
    phi = 1.0 - np.abs(j - at[owner]) / (R[owner] + 1.0)
    num = np.zeros((N, 6))
    den = np.zeros(N)
    env = np.zeros(N)
    np.add.at(num, j, phi[:, None] * dw[owner])
    np.add.at(den, j, phi)
    np.maximum.at(env, j, phi)
    reach = den > 0
    out = np.zeros((N, 6))
    out[reach] = num[reach] / den[reach, None] * env[reach, None]
    return out, reach


# --------------------------------------------------------------------------- local repair


@dataclass(frozen=True, eq=False)
class RepairResult:
    """What :func:`repair_window` did.

    Attributes:
        q: ``(N, 6)`` joints, rad: re-chosen inside the windows, untouched elsewhere.
        ok: ``(N,)`` bool: ``ok`` as given outside the windows; inside, the chosen candidate
            is valid and the window's chain joins its fixed ends without a branch switch.
        windows: ``(W, 2)`` ``[start, stop)`` point ranges re-solved.
        solved: targets handed to the IK (all starts), for cost accounting.
    """

    q: np.ndarray
    ok: np.ndarray
    windows: np.ndarray
    solved: int


def failure_windows(bad: np.ndarray, passes: np.ndarray, window: int) -> np.ndarray:
    """``(W, 2)`` merged ``[start, stop)`` ranges of ``+-window`` points around each bad
    point ``bad (B,)`` (sorted indices), clipped to its pass (a run of equal ``passes``
    ``(N,)``); ranges of one pass that overlap or touch are merged, so two windows of a pass
    have a point between them."""
    starts, lens = _runs(passes)
    run = np.searchsorted(starts, bad, side="right") - 1
    lo = np.maximum(bad - window, starts[run])
    hi = np.minimum(bad + window + 1, starts[run] + lens[run])
    out: list[list[int]] = []
    for a, b, r in zip(lo.tolist(), hi.tolist(), run.tolist(), strict=True):
        if out and a <= out[-1][1] and r == out[-1][2]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b, r])
    return np.array([[a, b] for a, b, _ in out], dtype=int).reshape(-1, 2)


def repair_window(
    targets: np.ndarray,
    q: np.ndarray,
    ok: np.ndarray,
    dof: int,
    robot: Robot,
    *,
    passes: np.ndarray | None = None,
    link_allowed: np.ndarray | None = None,
    window: int = 4,
    task: RedundantTask = "axis",
    hold: np.ndarray | None = None,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
    confinement: Confinement | None = None,
    touching: np.ndarray | None = None,
    k: int = 6,
    cost: PassCost | None = None,
) -> RepairResult:
    """Re-solve only the windows of the pass around the points that are not ``ok``.

    Each window (``+-window`` points around a failure, merged, clipped to the pass) gets
    :func:`candidates` seeded with the joints just outside its ends and its own current
    joints; :func:`choose_along_pass` then picks one per point with the points just outside
    the window fixed at their joints, so the repaired stretch joins the rest of the pass. The
    IK work is ``O(failures * window * starts)``, independent of the path's length.

    Args:
        targets: ``(N, 4, 4)`` stage-frame tool frames. q: ``(N, 6)`` current joints.
        ok: ``(N,)`` bool, the caller's verdict (it may include checks this module does not
            make, e.g. moves); only the not-ok points open windows.
        passes: ``(N,)`` pass per point (None: one pass).
        link_allowed: ``(N,)`` bool, a move that is checked anyway arrives at the point
            (approach to cut, cut to retract, links): a jump in ``w`` is allowed there. None:
            nowhere. Other arguments as :func:`candidates`, ``cost`` as
            :func:`choose_along_pass`.

    Returns:
        :class:`RepairResult`; the caller re-judges the windows with its own checks.
    """
    T = np.asarray(targets, dtype=float)
    q = kin.check_joints(q).copy()
    ok = np.asarray(ok, bool).copy()
    N = len(q)
    p = np.zeros(N, int) if passes is None else np.asarray(passes)
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return RepairResult(q, ok, np.zeros((0, 2), int), 0)
    win = failure_windows(bad, p, int(window))
    pts = np.concatenate([np.arange(a, b) for a, b in win])
    wid = np.repeat(np.arange(len(win)), win[:, 1] - win[:, 0])
    left = np.maximum(win[:, 0] - 1, 0)[wid]
    right = np.minimum(win[:, 1], N - 1)[wid]
    seeds = np.stack([q[left], q[right], q[pts]], axis=1)
    touch = None if touching is None else np.asarray(touching, bool)[pts]
    cand = candidates(
        T[pts],
        dof,
        robot,
        task=task,
        hold=hold,
        position_tol=position_tol,
        angle_tol=angle_tol,
        k=k,
        extra_seeds=seeds,
        confinement=confinement,
        touching=touch,
    )
    allow = np.zeros(N, bool) if link_allowed is None else np.asarray(link_allowed, bool)
    chosen, good = _choose_in_windows(cand, q, win, wid, p, allow, cost)
    q[pts[good]] = cand.q[good, chosen[good]]
    ok[pts] = good
    return RepairResult(q, ok, win, cand.solved)


def _choose_in_windows(
    cand: Candidates,
    q: np.ndarray,
    win: np.ndarray,
    wid: np.ndarray,
    passes: np.ndarray,
    allow: np.ndarray,
    cost: PassCost | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The Viterbi choice within each window, chained to the fixed joints just outside it
    (where those are in the same pass). Returns the chosen slot and its verdict per point."""
    K = cand.w.shape[1]
    N = len(q)
    w_fixed = kin.to_bending_vector(q)
    chains_w, chains_v, chains_c, chains_m, chains_id, inner, links = [], [], [], [], [], [], []
    offset = 0
    for j, (a, b) in enumerate(win.tolist()):
        sel = slice(offset, offset + (b - a))
        offset += b - a
        ends = [e for e in (a - 1, b) if 0 <= e < N and passes[e] == passes[a]]
        fixed_w = np.repeat(w_fixed[ends][:, None], K, axis=1)
        fixed_v = np.zeros((len(ends), K), bool)
        fixed_v[:, 0] = True
        lead = [e for e in ends if e < a]
        n_lead = len(lead)
        body = (cand.w[sel], cand.valid[sel], cand.clearance[sel], cand.limit_margin[sel])
        parts = [
            (fixed_w[:n_lead], fixed_v[:n_lead]),
            (body[0], body[1]),
            (fixed_w[n_lead:], fixed_v[n_lead:]),
        ]
        chains_w.append(np.concatenate([x for x, _ in parts]))
        chains_v.append(np.concatenate([v for _, v in parts]))
        nf = len(ends)
        chains_c.append(
            np.concatenate(
                [np.full((n_lead, K), np.inf), body[2], np.full((nf - n_lead, K), np.inf)]
            )
        )
        chains_m.append(
            np.concatenate(
                [np.full((n_lead, K), np.inf), body[3], np.full((nf - n_lead, K), np.inf)]
            )
        )
        chains_id.append(np.full(b - a + nf, j))
        links.append(allow[np.r_[lead, np.arange(a, b), ends[n_lead:]].astype(int)])
        inner.append(
            np.r_[np.zeros(n_lead, bool), np.ones(b - a, bool), np.zeros(nf - n_lead, bool)]
        )
    choice = choose_along_pass(
        np.concatenate(chains_w),
        np.concatenate(chains_v),
        clearance=np.concatenate(chains_c),
        limit_margin=np.concatenate(chains_m),
        passes=np.concatenate(chains_id),
        link_allowed=np.concatenate(links),
        cost=cost,
    )
    inside = np.concatenate(inner)
    idx = choice.index[inside]
    # A chain that restarted inside a window did not join its ends: those points fail.
    broken_win = np.zeros(len(win), bool)
    np.logical_or.at(broken_win, np.concatenate(chains_id), choice.broken)
    good = (idx >= 0) & ~broken_win[wid]
    return np.maximum(idx, 0), good


# --------------------------------------------------------------------------- together


@dataclass(frozen=True, eq=False)
class ServedPath:
    """What :func:`serve_path` chose.

    Attributes:
        q: ``(N, 6)`` joints, rad. ok: ``(N,)`` FK within tolerance, in limits, clear.
        clearance: ``(N,)`` certified body clearance of ``q``, mm.
        switch: ``(N,)`` a branch switch arrives here (insert a checked link).
        gained: ``(N,)`` clearance gained by :func:`improve_clearance`, mm.
        solved: targets handed to the IK.
    """

    q: np.ndarray
    ok: np.ndarray
    clearance: np.ndarray
    switch: np.ndarray
    gained: np.ndarray
    solved: int


@dataclass(frozen=True, eq=False)
class PathEnds:
    """The fixed joints a stretch of a pass served by :func:`serve_path` must join.

    Attributes:
        before: ``(6,)`` joints of the point just before the stretch, rad (None: the stretch
            starts its pass). A branch switch may arrive at the stretch's first point only
            where its ``link_allowed`` says so.
        after: ``(6,)`` joints of the point just after the stretch, rad (None: the stretch
            ends its pass).
        after_link: a branch switch may arrive at that point after (a checked move does).
    """

    before: np.ndarray | None = None
    after: np.ndarray | None = None
    after_link: bool = False


def _choose_joined(
    cand: Candidates,
    passes: np.ndarray | None,
    link_allowed: np.ndarray | None,
    cost: PassCost,
    ends: PathEnds | None,
) -> PassChoice:
    """:func:`choose_along_pass` over ``cand``; with ``ends``, chained to their fixed joints
    (rows with one valid slot, no clearance or limit cost), and cut back to the targets."""
    if ends is None:
        return choose_along_pass(
            cand.w,
            cand.valid,
            clearance=cand.clearance,
            limit_margin=cand.limit_margin,
            passes=passes,
            link_allowed=link_allowed,
            cost=cost,
        )
    if passes is not None:
        # A caller's bug, not the user's input: the CLI reports it as an internal error.
        raise ValueError("serve_path: ends join a stretch of one pass; give no passes")
    N, K = cand.valid.shape
    allow = np.zeros(N, bool) if link_allowed is None else np.asarray(link_allowed, bool)
    fixed = [q for q in (ends.before, ends.after) if q is not None]
    n_lead = int(ends.before is not None)
    fw = np.repeat(kin.to_bending_vector(np.array(fixed).reshape(-1, 6))[:, None], K, axis=1)
    fv = np.zeros((len(fixed), K), bool)
    fv[:, 0] = True
    inf = np.full((len(fixed), K), np.inf)

    def chained(f: np.ndarray, body: np.ndarray) -> np.ndarray:
        return np.concatenate([f[:n_lead], body, f[n_lead:]])

    choice = choose_along_pass(
        chained(fw, cand.w),
        chained(fv, cand.valid),
        clearance=chained(inf, cand.clearance),
        limit_margin=chained(inf, cand.limit_margin),
        link_allowed=np.r_[
            np.zeros(n_lead, bool), allow, np.full(len(fixed) - n_lead, ends.after_link)
        ],
        cost=cost,
    )
    # The rows of the stretch itself. A chain that restarted at the fixed point after (no
    # allowed step) did not join it: the caller's judge sees the jump there.
    inner = slice(n_lead, n_lead + N)
    return PassChoice(
        choice.index[inner], choice.switch[inner], choice.broken[inner], choice.cost[inner]
    )


def serve_path(
    targets: np.ndarray,
    dof: int,
    robot: Robot,
    confinement: Confinement,
    *,
    passes: np.ndarray | None = None,
    link_allowed: np.ndarray | None = None,
    task: RedundantTask = "axis",
    hold: np.ndarray | None = None,
    position_tol: float = IK_POSITION_TOL_MM,
    angle_tol: float = IK_ANGLE_TOL_RAD,
    touching: np.ndarray | None = None,
    k: int = 8,
    extra_seeds: np.ndarray | None = None,
    cost: PassCost | None = None,
    rescue_starts: int = RESCUE_STARTS,
    ends: PathEnds | None = None,
) -> ServedPath:
    """:func:`candidates`, then :func:`choose_along_pass`, then :func:`improve_clearance` on
    the points whose chosen clearance is below ``cost.clear_soft_mm`` or that have no clear
    candidate (from their FK-valid candidate with the best clearance, even if colliding).

    Points still not served get a rescue: :func:`candidates` again from ``rescue_starts``
    deterministic pseudo-random joints (:data:`RESCUE_SEED`), best clearance taken, then the
    ascent; its cost is proportional to those points only.

    With ``ends``, the targets are a stretch of one pass (``passes`` must be None) and the
    choice is chained to the fixed joints just outside it (:class:`PathEnds`), so the served
    stretch joins the rest of its pass: a stretch of a pass is served at the cost of its own
    points, not the pass's.

    Arguments as in those functions. The verdict ``ok`` is this module's own (FK, limits,
    certified clearance at the point); the planner still judges the moves.
    """
    c = cost or PassCost()
    T = np.asarray(targets, dtype=float)
    N = len(T)
    cand = candidates(
        T,
        dof,
        robot,
        task=task,
        hold=hold,
        position_tol=position_tol,
        angle_tol=angle_tol,
        k=k,
        extra_seeds=extra_seeds,
        confinement=confinement,
        touching=touching,
    )
    choice = _choose_joined(cand, passes, link_allowed, c, ends)
    # Where nothing is clear: the FK-valid candidate (clearance computed) with the most.
    fallback = np.argmax(np.nan_to_num(cand.clearance, nan=-np.inf), axis=1)
    idx = np.where(choice.index >= 0, choice.index, fallback)
    r = np.arange(N)
    q = cand.q[r, idx]
    clear = np.nan_to_num(cand.clearance[r, idx], nan=-np.inf)
    fk_ok = np.isfinite(cand.clearance[r, idx])
    low = np.flatnonzero(fk_ok & (clear < c.clear_soft_mm))
    gained = np.zeros(N)
    if low.size:
        touch = None if touching is None else np.asarray(touching, bool)[low]
        g = improve_clearance(
            q[low],
            T[low],
            robot,
            confinement,
            task=task,
            dof=dof,
            position_tol=position_tol,
            angle_tol=angle_tol,
            touching=touch,
        )
        q[low], clear[low], gained[low] = g.q, g.after, g.gained
    ok = fk_ok & (clear >= 0.0)
    solved = cand.solved
    bad = np.flatnonzero(~ok)
    if bad.size and rescue_starts > 0:
        touch = None if touching is None else np.asarray(touching, bool)[bad]
        how = dict(task=task, dof=dof, position_tol=position_tol, angle_tol=angle_tol)
        qr, cr, gr, n = _rescue(T[bad], robot, confinement, hold, touch, k, rescue_starts, how)
        solved += n
        better = np.nan_to_num(cr, nan=-np.inf) > np.where(fk_ok[bad], clear[bad], -np.inf)
        sel = bad[better]
        q[sel], clear[sel], gained[sel], fk_ok[sel] = qr[better], cr[better], gr[better], True
        ok = fk_ok & (clear >= 0.0)
        switch = _rescued_switches(q, sel, passes, choice.switch, c.switch_rad)
    else:
        switch = choice.switch
    return ServedPath(q, ok, clear, switch, gained, solved)


def _rescued_switches(
    q: np.ndarray,
    rescued: np.ndarray,
    passes: np.ndarray | None,
    switch: np.ndarray,
    switch_rad: float,
) -> np.ndarray:
    """``switch (N,)`` with the steps to and from the ``rescued`` points (taken from
    pseudo-random starts, after the choice along the pass) that are branch switches (a step in
    the bending vector over ``switch_rad``, within a pass) marked too."""
    out = switch.copy()
    if len(q) < 2 or not len(rescued):
        return out
    w = kin.to_bending_vector(q)
    jump = np.linalg.norm(np.diff(w, axis=0), axis=1) > switch_rad
    if passes is not None:
        jump &= np.asarray(passes)[1:] == np.asarray(passes)[:-1]
    near = np.zeros(len(q), dtype=bool)
    near[rescued] = True
    out[1:] |= jump & (near[1:] | near[:-1])
    return out


def _rescue(
    T: np.ndarray,
    robot: Robot,
    conf: Confinement,
    hold: np.ndarray | None,
    touch: np.ndarray | None,
    k: int,
    starts: int,
    how: dict,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Pseudo-random multistart for the points ``T (M, 4, 4)`` nothing else served: joints,
    certified clearance (NaN where no FK-valid solution), clearance gained, IK targets."""
    rng = np.random.default_rng(RESCUE_SEED)
    lim = robot.actual_joint_limits
    seeds = rng.uniform(lim[:, 0], lim[:, 1], size=(starts, 6))
    M = len(T)
    cand = candidates(
        T,
        how["dof"],
        robot,
        task=how["task"],
        hold=hold,
        position_tol=how["position_tol"],
        angle_tol=how["angle_tol"],
        k=k,
        extra_seeds=np.broadcast_to(seeds, (M, starts, 6)),
        lower=False,
        cold=False,
        confinement=conf,
        touching=touch,
    )
    # The ascent from the RESCUE_TRIES clearest FK-valid solutions of each point.
    tries = min(RESCUE_TRIES, cand.q.shape[1])
    order = np.argsort(-np.nan_to_num(cand.clearance, nan=-np.inf), axis=1)[:, :tries]
    r = np.repeat(np.arange(M), tries)
    q, clear = cand.q[r, order.ravel()], cand.clearance[r, order.ravel()]
    gained = np.zeros(len(q))
    fk = np.isfinite(clear)
    low = np.flatnonzero(fk & (clear < 0.0))
    if low.size:
        g = improve_clearance(
            q[low],
            T[r[low]],
            robot,
            conf,
            touching=None if touch is None else touch[r[low]],
            **how,
        )
        q[low], clear[low], gained[low] = g.q, g.after, g.gained
    best = np.argmax(np.nan_to_num(clear, nan=-np.inf).reshape(M, tries), axis=1)
    at = np.arange(M) * tries + best
    q, clear, gained = q[at], clear[at], gained[at]
    return q, clear, gained, cand.solved
