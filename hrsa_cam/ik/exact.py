"""The exact solver: deterministic seeds, batched Levenberg-Marquardt, multistart, rescue.

The numerical core is a batched Levenberg-Marquardt iteration with per-target damping (which
carries it through the rank-4 all-straight pose), steps projected back into the joint limits
(sliding along a limit circle rather than stopping at it), and iteration only on the
not-yet-converged targets. Narrower joint limits make the feasible set of a section two
sectors; the misses there are tried again in joint coordinates (:func:`narrow_retry`).

Starts, deterministic and in this order, each only for the targets the earlier ones missed:
the user's ``seed``; the nearest of a fixed table of sampled configurations (a KD-tree on
the tool frame; for one free section, the exact closed form of docs/model-notes.md, the arc
through the position, goes first); the sections bent equally in the plane of the target's
axis or of its position; further table neighbours; then pseudo-random restarts from
``np.random.default_rng(RESTART_RNG_SEED)``. A target takes the first start that converged,
so its answer does not depend on the batch. Redundant tasks end with null-space steps toward
``seed`` (:func:`_settle`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from .. import kinematics as kin
from .problem import Problem, disc_radius, finish, native_to_w
from .result import IKResult
from .tasks import TASKS

__all__ = [
    "FIRST_ITER",
    "RESTART_RNG_SEED",
    "Start",
    "cold_starts",
    "default_restarts",
    "lm",
    "multistart",
    "narrow_retry",
    "solve",
]

#: Fixed seed of the deterministic restart table.
RESTART_RNG_SEED: int = 20240603
#: Levenberg-Marquardt damping: initial value (relative to the mean diagonal of the normal
#: matrix), the factor it falls by after an accepted step, and the value that declares a
#: target stationary (no step of any length lowers its error).
_LAMBDA0 = 1e-3
_LAMBDA_DOWN = 10.0
_LAMBDA_MAX = 1e7
#: Undamped Newton steps tried from a near miss (see :func:`_newton_rescue`).
_RESCUE_STEPS = 8
#: Null-space steps toward the seed for redundant tasks (see :func:`_settle`).
_SETTLE_STEPS = 4
#: Largest replicated batch (targets x starts) run at once by :func:`multistart`.
_GROUP_ROWS = 60000
#: Iterations given to each deterministic start before moving on to the next.
FIRST_ITER = 16
# --------------------------------------------------------------------------- seeds

#: A start: given target indices ``(k,)``, bending vectors of the free sections ``(k, n)``.
Start = Callable[[np.ndarray], np.ndarray]

#: Size of the table of sampled configurations whose nearest neighbours seed a target, per
#: number of free sections. Bigger tables seed closer (fewer iterations) but cost a query.
_TABLE_SIZE = {1: 1024, 2: 4096, 3: 16384}
#: How many nearest table neighbours are tried as starts before pseudo-random restarts.
_TABLE_NEIGHBOURS = 4
#: KD-tree query options: an approximate neighbour (within 2x the nearest distance) seeds as
#: well and is several times faster to find. One thread: on this 2-core machine, shared,
#: more were slower.
_QUERY = {"eps": 1.0, "workers": 1}


def _bend_equal(axis: np.ndarray, nsec: int) -> np.ndarray:
    """Bending vectors ``(k, 2 nsec)``: ``nsec`` sections bent equally in one plane so that the
    chain's tip axis is ``axis (k, 3)`` (coplanar bends add their angles)."""
    phi = np.arctan2(np.hypot(axis[:, 0], axis[:, 1]), axis[:, 2]) / nsec
    delta = np.arctan2(axis[:, 1], axis[:, 0])
    one = np.stack([phi * np.cos(delta), phi * np.sin(delta)], axis=-1)
    return np.tile(one, (1, nsec))


@functools.lru_cache(maxsize=16)
def _table(key: tuple) -> tuple[np.ndarray, cKDTree]:
    """Sampled free-chain configurations and a KD-tree of their tool-frame features."""
    lengths, tool_b, limits_b, nsec, task = key
    L = np.array(lengths)
    tool = np.frombuffer(tool_b).reshape(4, 4)
    limits = np.frombuffer(limits_b).reshape(6, 2)
    free = np.arange(6 - 2 * nsec, 6)
    rng = np.random.default_rng(RESTART_RNG_SEED + nsec)
    q = rng.uniform(limits[free, 0], limits[free, 1], size=(_TABLE_SIZE[nsec], 2 * nsec))
    qf = np.zeros((len(q), 6))
    qf[:, free] = q
    wf = kin.to_bending_vector(qf)[:, free]
    T = _chain(wf, L[3 - nsec :]) @ tool
    return wf, cKDTree(TASKS[task].features(T, float(np.mean(L))))


_TABLE_JACOBIANS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _table_jacobians(prob: Problem, key: tuple, table_w: np.ndarray):
    """Frames and weighted task Jacobians of the (6-DoF) table, cached per robot and task."""
    full = (*key, prob.weights)
    if full not in _TABLE_JACOBIANS:
        if len(_TABLE_JACOBIANS) > 16:
            _TABLE_JACOBIANS.clear()
        F = prob.frame(table_w)
        _TABLE_JACOBIANS[full] = (F, prob.jacobian(table_w, F, np.zeros(len(table_w), int)))
    return _TABLE_JACOBIANS[full]


def _chain(wf: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Product of the section transforms of bending vectors ``(k, 2 j)`` with ``j`` lengths."""
    T = np.broadcast_to(np.eye(4), (len(wf), 4, 4))
    for j, L in enumerate(lengths):
        T = T @ kin.section_bending_transform(wf[:, 2 * j], wf[:, 2 * j + 1], L)
    return T


def cold_starts(prob: Problem) -> list[Start]:
    """Deterministic starts, best first; each evaluated only for the targets still unsolved."""
    task = prob.task
    nsec = prob.n // 2
    # Targets relative to the held part's tip (docs/model-notes.md, the held sections:
    # inverse(T_held) @ target); the free chain's map from there does not depend on the
    # held joints.
    Th = _chain(prob.w_held[None, : 6 - prob.n], prob.lengths[: 3 - nsec])[0]
    rel = np.linalg.inv(Th) @ prob.targets
    rel_len = prob.lengths[3 - nsec :]
    neighbours = _table_starts(prob, rel, nsec) if task.table_seeded else []
    starts = neighbours[:1]
    Tee = rel @ np.linalg.inv(prob.tool)
    axis = task.bend_axis(rel, Tee)
    if axis is not None:
        starts.append(lambda idx: _bend_equal(axis[idx], nsec))
    axis2 = task.arc_axis(rel, Tee, float(rel_len.sum()))

    def arc(idx: np.ndarray) -> np.ndarray:
        return _bend_equal(axis2[idx], nsec)

    if nsec == 1 and task.reaches_point:
        # One free section: the arc through the position is the exact closed form on the
        # section's reachable set, so it goes first.
        starts.insert(0, arc)
    else:
        starts.append(arc)
    starts.extend(neighbours[1:])
    return starts


def _table_starts(prob: Problem, rel: np.ndarray, nsec: int) -> list[Start]:
    """The nearest table configurations to the targets ``rel (N, 4, 4)`` (relative to the
    held part's tip), nearest first: the first neighbour for all, the further ones queried
    once, together, when first wanted."""
    scale = float(np.mean(prob.lengths))
    features = prob.task.features
    key = (
        tuple(prob.lengths.tolist()),
        prob.tool.tobytes(),
        prob.limits.tobytes(),
        nsec,
        prob.task.name,
    )
    table_w, tree = _table(key)
    cache: dict[str, np.ndarray] = {}

    def neighbour(j: int) -> Start:
        def start(idx: np.ndarray) -> np.ndarray:
            if j == 0:
                _, nn = tree.query(features(rel[idx], scale), k=1, **_QUERY)
                cache["first"] = nn
                return table_w[nn]
            if "nn" not in cache:
                # The further neighbours are only wanted for the few the first missed.
                _, nn = tree.query(features(rel, scale), k=_TABLE_NEIGHBOURS, **_QUERY)
                cache["nn"] = nn
            return table_w[cache["nn"][idx, j]]

        return start

    first = neighbour(0)
    if prob.n == 6:
        # With no held section the table's configurations are in the base frame: their
        # frames and task Jacobians, computed once, spare the first evaluation of both.
        def pre(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            F_tab, J_tab = _table_jacobians(prob, key, table_w)
            nn = cache["first"]
            return F_tab[nn], J_tab[nn]

        first.pre = pre  # type: ignore[attr-defined]
    return [first, *(neighbour(j) for j in range(1, _TABLE_NEIGHBOURS))]


def _constant_start(x: np.ndarray) -> Start:
    """The start ``x (n,)`` for every target."""
    return lambda idx: np.broadcast_to(x, (len(idx), len(x)))


def _restart_table(count: int, limits: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``(count, n)`` deterministic pseudo-random starts, uniform in the joint box."""
    rng = np.random.default_rng(RESTART_RNG_SEED)
    q = rng.uniform(limits[:, 0], limits[:, 1], size=(count, 6))
    return kin.to_bending_vector(q)[:, free]


# --------------------------------------------------------------------------- the iteration


def _step(J: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Damped Gauss-Newton steps ``(k, n)`` for ``J (k, m, n)``, ``r (k, m)``, ``lam (k,)``.

    Square or tall: ``(J^T J + lam s I) dw = J^T r``. Wide (redundant): the minimum-norm step
    ``J^T (J J^T + lam s I)^-1 r``, which stays near the start. ``s`` is the mean diagonal, so
    ``lam`` is relative.
    """
    m, n = J.shape[-2:]
    JT = np.swapaxes(J, -1, -2)
    # A singular system gives a non-finite step, which lm rejects: no warning for it.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return _damped_solve(J, JT, r, lam, m, n)


def _damped_solve(
    J: np.ndarray, JT: np.ndarray, r: np.ndarray, lam: np.ndarray, m: int, n: int
) -> np.ndarray:
    if m >= n:
        H = JT @ J
        scale = np.trace(H, axis1=-2, axis2=-1) / n + 1e-300
        H = H + (lam * scale)[:, None, None] * np.eye(n)
        return np.linalg.solve(H, JT @ r[..., None])[..., 0]
    K = J @ JT
    scale = np.trace(K, axis1=-2, axis2=-1) / m + 1e-300
    K = K + (lam * scale)[:, None, None] * np.eye(m)
    return (JT @ np.linalg.solve(K, r[..., None]))[..., 0]


def lm(
    prob: Problem,
    w0: np.ndarray,
    idx: np.ndarray,
    max_iter: int,
    native: bool = False,
    F0: np.ndarray | None = None,
    J0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Batched Levenberg-Marquardt from starts ``w0 (k, n)`` for targets ``idx (k,)``.

    ``w0`` are free bending vectors, or with ``native`` already the iteration's coordinates.

    Returns ``(w, cost, converged, stationary, iterations)``, all ``(k, ...)``.
    """
    k, n = w0.shape
    m = prob.m
    w = prob.project(np.array(w0, dtype=float)) if native else prob.from_w(w0)
    F, T = prob.frame_sections(w) if F0 is None else (np.array(F0), None)
    r, pos, ang = prob.residual(F, idx)
    cost = np.sum(r * r, axis=-1)
    conv = prob.converged(pos, ang)
    stat = np.zeros(k, bool)
    iters = np.zeros(k, np.int32)
    lam = np.full(k, _LAMBDA0)
    act = np.flatnonzero(~conv)
    if J0 is not None:
        J = np.array(J0)
    else:
        J = np.empty((k, m, n))
        if act.size:
            J[act] = prob.jacobian(w[act], F[act], idx[act], None if T is None else T[act])
    radius = disc_radius(prob.limits, prob.free) if prob.coords == "w" else None
    # Relative cost decrease of an accepted step below which the fit counts as stationary. A
    # best fit with a residual converges only linearly, so an over-determined task stops
    # earlier (the fit's cost is then within about that fraction of its minimum).
    flat = 1e-6 if prob.m > prob.n else 1e-10
    for _ in range(max_iter):
        if act.size == 0:
            break
        Ja, ra, la = J[act], r[act], lam[act]
        dw = _step(Ja, ra, la)
        dw = _limited_step(prob, w[act], dw, Ja, ra, la, radius)
        # A singular system (in joint coordinates, a straight section's qd columns are zero)
        # gives no step: a rejected one, so the damping rises, never a NaN iterate.
        dw[~np.all(np.isfinite(dw), axis=-1)] = 0.0
        wa_before = w[act]
        wt = prob.project(wa_before + dw)
        Ft, Tt = prob.frame_sections(wt)
        rt, post, angt = prob.residual(Ft, idx[act])
        ct = np.sum(rt * rt, axis=-1)
        iters[act] += 1
        cost_before = cost[act]
        better = ct < cost_before
        acc = act[better]
        w[acc], F[acc], r[acc], cost[acc] = wt[better], Ft[better], rt[better], ct[better]
        lam[acc] = np.maximum(lam[acc] / _LAMBDA_DOWN, 1e-15)
        rej = act[~better]
        lam[rej] *= 6.0
        conv[acc] = prob.converged(post[better], angt[better])
        # A rejected step with high damping, or a step that no longer moves: a stationary point.
        stat[rej] = lam[rej] > _LAMBDA_MAX
        # ... or an accepted step that no longer lowers the cost: a best fit (or a limit).
        tiny = (np.max(np.abs(dw[better]), axis=-1) < 1e-15) | (
            cost_before[better] - ct[better] <= flat * cost_before[better]
        )
        stat[acc[tiny & ~conv[acc]]] = True
        more = ~conv[acc]
        need_j = acc[more]
        if need_j.size:
            # The accepted points' section transforms, as their frames were built from.
            Tj = None if Tt is None else Tt[better][more]
            J[need_j] = prob.jacobian(w[need_j], F[need_j], idx[need_j], Tj)
        act = act[~(conv[act] | stat[act])]
    return w, cost, conv, stat, iters


def _limited_step(
    prob: Problem,
    wa: np.ndarray,
    dw: np.ndarray,
    Ja: np.ndarray,
    ra: np.ndarray,
    la: np.ndarray,
    radius: np.ndarray | None,
) -> np.ndarray:
    """The steps ``dw (k, n)`` from ``wa (k, n)``, solved again where they push against a
    joint limit (``Ja, ra, la``: the Jacobians, residuals and damping they came from)."""
    n = dw.shape[1]
    if radius is not None:
        # Sections on the limit circle whose step points outward: take the outward
        # component out of their columns and solve again, so that the step slides along
        # the limit instead of being projected back to where it started.
        u, v = wa[:, 0::2], wa[:, 1::2]
        th = np.hypot(u, v)
        on = th >= radius * (1.0 - 1e-9)
        nu, nv = u / np.where(on, th, 1.0), v / np.where(on, th, 1.0)
        outward = on & (nu * dw[:, 0::2] + nv * dw[:, 1::2] > 0)
        rows = np.flatnonzero(np.any(outward, axis=1))
        if rows.size:
            P = np.broadcast_to(np.eye(n), (rows.size, n, n)).copy()
            for j in range(n // 2):
                o = outward[rows, j]
                a, b = nu[rows, j] * o, nv[rows, j] * o
                P[:, 2 * j, 2 * j] -= a * a
                P[:, 2 * j, 2 * j + 1] -= a * b
                P[:, 2 * j + 1, 2 * j] -= a * b
                P[:, 2 * j + 1, 2 * j + 1] -= b * b
            dw[rows] = (P @ _step(Ja[rows] @ P, ra[rows], la[rows])[..., None])[..., 0]
    elif prob.coords == "q":
        # Joints on a bound whose step points outward: drop those columns and solve again.
        lo, hi = prob.limits[prob.free, 0], prob.limits[prob.free, 1]
        blocked = ((wa <= lo) & (dw < 0)) | ((wa >= hi) & (dw > 0))
        rows = np.flatnonzero(np.any(blocked, axis=1))
        if rows.size:
            keep = (~blocked[rows]).astype(float)
            dw[rows] = keep * _step(Ja[rows] * keep[:, None, :], ra[rows], la[rows])
    return dw


def _settle(
    prob: Problem, x: np.ndarray, idx: np.ndarray, x_ref: np.ndarray, steps: int = _SETTLE_STEPS
) -> np.ndarray:
    """Redundant tasks: slide converged solutions ``x (k, n)`` along the solution set toward
    ``x_ref`` (native coordinates), by steps ``J^+ r + (I - J^+ J)(x_ref - x)``, finishing with
    Newton steps. A target keeps the moved solution only if it is still converged and nearer.
    """
    if prob.m >= prob.n or len(x) == 0:
        return x
    eye = np.eye(prob.n)
    y = x.copy()
    for it in range(steps + 2):
        F = prob.frame(y)
        r = prob.residual(F, idx)[0]
        J = prob.jacobian(y, F, idx)
        JT = np.swapaxes(J, -1, -2)
        K = J @ JT
        K = K + (1e-12 * np.trace(K, axis1=-2, axis2=-1) + 1e-300)[:, None, None] * np.eye(prob.m)
        Jp = JT @ np.linalg.inv(K)
        dy = (Jp @ r[..., None])[..., 0]
        if it < steps:
            dy = dy + ((eye - Jp @ J) @ (x_ref - y)[..., None])[..., 0]
        y = prob.project(y + dy)
    _, pos, ang = prob.residual(prob.frame(y), idx)
    keep = prob.converged(pos, ang) & (
        np.linalg.norm(y - x_ref, axis=1) < np.linalg.norm(x - x_ref, axis=1)
    )
    return np.where(keep[:, None], y, x)


def multistart(
    prob: Problem,
    starts: list[Start],
    restarts: int,
    max_iter: int,
    first_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first start for every target; for the targets it missed, the other deterministic
    starts together; for those still missed, the pseudo-random restarts together.

    Running a group of starts as one batch (targets replicated) avoids long tails of
    iterations on a handful of targets. Each target takes the first start, in order, that
    converged, so its answer does not depend on the rest of the batch; where none did, the
    lowest weighted cost (the best fit). Deterministic starts get ``first_iter`` iterations,
    restarts ``max_iter``.

    Returns ``(x (N, n), converged (N,), stationary (N,), iterations (N,))`` with ``x`` in the
    iteration's coordinates.
    """
    N = len(prob.targets)
    table = _restart_table(restarts, prob.limits, prob.free)
    rand = [_constant_start(t) for t in table]
    groups: list[tuple[list[Start], int]] = [
        (starts[:1], first_iter),
        (starts[1:], first_iter),
        (rand, max_iter),
    ]
    best = _Best(
        w=np.zeros((N, prob.n)),
        cost=np.full(N, np.inf),
        conv=np.zeros(N, bool),
        stat=np.zeros(N, bool),
        iters=np.zeros(N, np.int32),
    )
    todo = np.arange(N)
    for g, (group, n_it) in enumerate(groups):
        if g == 2:
            # No restarts for a target out of reach: every start ends at a best fit, and the
            # deterministic ones have found one.
            todo = todo[~prob.beyond_reach[todo]]
        if todo.size == 0 or not group:
            continue
        # Bound the replicated batch; the blocks are independent.
        per = max(1, _GROUP_ROWS // len(group))
        for b0 in range(0, todo.size, per):
            _run_group(prob, group, n_it, todo[b0 : b0 + per], best)
        todo = todo[~best.conv[todo]]
        if todo.size and prob.m <= prob.n:
            # Near a singular solution the Newton step can raise the error once before it
            # falls quadratically, and the damping then stalls a start just short of it: from
            # the best fits so far, a few undamped steps accepted unconditionally.
            x, cv, it = _newton_rescue(prob, best.w[todo], todo)
            best.iters[todo] += it
            got = todo[cv]
            best.w[got], best.conv[got], best.stat[got] = x[cv], True, False
            todo = todo[~cv]
    best.stat[prob.beyond_reach & ~best.conv] = True  # provably off the reachable set
    return best.w, best.conv, best.stat, best.iters


@dataclasses.dataclass
class _Best:
    """Per target ``(N, ...)``: the best coordinates so far, their weighted cost, converged,
    stationary, and the iterations spent over all starts (updated in place)."""

    w: np.ndarray
    cost: np.ndarray
    conv: np.ndarray
    stat: np.ndarray
    iters: np.ndarray


def _run_group(prob: Problem, group: list[Start], n_it: int, blk: np.ndarray, best: _Best) -> None:
    """All starts of ``group`` for the targets ``blk``, as one replicated batch; a target
    takes the first start that converged, else the lowest cost if lower than its best."""
    x0 = np.concatenate([np.array(st(blk), dtype=float) for st in group])
    pre = getattr(group[0], "pre", None) if len(group) == 1 else None
    F0, J0 = pre(blk) if pre is not None else (None, None)
    w, c, cv, sta, it = lm(prob, x0, np.tile(blk, len(group)), n_it, F0=F0, J0=J0)
    S = len(group)
    w, c = w.reshape(S, len(blk), -1), c.reshape(S, len(blk))
    cv, sta, it = cv.reshape(S, -1), sta.reshape(S, -1), it.reshape(S, -1)
    best.iters[blk] += it.sum(axis=0)
    first = np.argmax(cv, axis=0)
    anyc = cv[first, np.arange(len(blk))]
    pick = np.where(anyc, first, np.argmin(c, axis=0))
    col = np.arange(len(blk))
    pc = c[pick, col]
    take = anyc | (pc < best.cost[blk])
    tb = blk[take]
    best.w[tb] = w[pick, col][take]
    best.cost[tb] = pc[take]
    best.conv[tb] = anyc[take]
    best.stat[tb] = sta[pick, col][take]


def _newton_rescue(
    prob: Problem, x: np.ndarray, idx: np.ndarray, steps: int = _RESCUE_STEPS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undamped (minimum-norm) Newton steps from ``x (k, n)``; returns the converged ones'
    coordinates, a converged flag and the steps taken. Only for square or wide tasks."""
    y = x.copy()
    conv = np.zeros(len(x), bool)
    it = np.zeros(len(x), np.int32)
    act = np.arange(len(x))
    for _ in range(steps):
        F = prob.frame(y[act])
        r, pos, ang = prob.residual(F, idx[act])
        done = prob.converged(pos, ang)
        conv[act[done]] = True
        act, F, r = act[~done], F[~done], r[~done]
        if act.size == 0:
            break
        J = prob.jacobian(y[act], F, idx[act])
        dy = _step(J, r, np.full(act.size, 1e-14))
        ok = np.all(np.isfinite(dy), axis=1)
        y[act[ok]] = prob.project(y[act[ok]] + dy[ok])
        it[act] += 1
    return np.where(conv[:, None], y, x), conv, it


def default_restarts(prob: Problem, restarts: int | None) -> int:
    """The number of pseudo-random restarts: as given, else 24, or 2 where the task has more
    equations than free joints (most misses are then off the reachable set, where every start
    ends at a best fit: a few are enough to pick the best of them)."""
    if restarts is None:
        return 2 if prob.m > prob.n else 24
    return int(restarts)


def solve(
    prob: Problem,
    batch: tuple[int, ...],
    h: np.ndarray,
    dof: int,
    seed: np.typing.ArrayLike | None,
    restarts: int | None,
    max_iter: int,
) -> IKResult:
    """The exact solve of a validated problem (:func:`hrsa_cam.ik.solve` has the arguments)."""
    N = len(prob.targets)
    starts: list[Start] = []
    if seed is not None:
        sq = kin.check_joints(seed, "seed")
        sw = kin.to_bending_vector(np.broadcast_to(sq, (*batch, 6)).reshape(N, 6))[:, prob.free]
        starts.append(lambda idx: sw[idx])
    if seed is None or restarts != 0:
        starts.extend(cold_starts(prob))
    n_rand = default_restarts(prob, restarts)
    wf, _conv, stat, iters = multistart(
        prob, starts, n_rand, int(max_iter), min(int(max_iter), FIRST_ITER)
    )
    narrow_retry(prob, wf, _conv, stat, iters, n_rand, int(max_iter))
    if seed is not None and prob.m < prob.n:
        # One start was the seed: of the solutions, prefer the one nearest it.
        near = np.flatnonzero(_conv)
        wf[near] = _settle(prob, wf[near], near, prob.from_w(sw[near]))
    return finish(prob, wf, stat, iters, batch, h, dof, reference=None)


def narrow_retry(
    prob: Problem,
    wf: np.ndarray,
    conv: np.ndarray,
    stat: np.ndarray,
    iters: np.ndarray,
    restarts: int,
    max_iter: int,
) -> None:
    """Narrow limits: the feasible set in bending vectors is not convex (two sectors per
    section), and the projection can trap an iterate. Joint coordinates have a box instead
    (but the straight-section singularity): the misses are tried there too, from their best
    fit and the cold starts. Updates the arrays in place."""
    if disc_radius(prob.limits, prob.free) is not None or np.all(conv):
        return
    miss = np.flatnonzero(~conv)
    sub = dataclasses.replace(prob, targets=prob.targets[miss], coords="q")
    best = wf[miss].copy()
    starts = [lambda idx: best[idx], *cold_starts(sub)]
    xq, cq, sq, iq = multistart(sub, starts, restarts, max_iter, min(max_iter, FIRST_ITER))
    got = miss[cq]
    wf[got], conv[got], stat[got] = native_to_w(sub, xq[cq]), True, sq[cq]
    iters[miss] += iq
