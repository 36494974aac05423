"""IK along an ordered tool path, continuous from point to point (:func:`solve_path`).

Each point starts from its predecessor's solution (extrapolated along the path), so the
solutions follow one branch; chunks of points are solved batched and accepted up to the first
point that failed or jumped, which is then solved alone from its predecessor (and cold, if that
fails). A last pass (:func:`_smooth`) repairs isolated glitches near folds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .. import kinematics as kin
from ..exceptions import ShapeError
from .exact import FIRST_ITER, cold_starts, default_restarts, lm, multistart, narrow_retry
from .problem import Problem, finish
from .result import IKResult

__all__ = ["solve_path"]

#: Deviation from the neighbours' midpoint below which a path point is never re-solved, rad.
_GLITCH_RAD = 1e-5
#: First and largest number of points solved together in one chunk.
_CHUNK_FIRST = 8
_CHUNK_MAX = 256
_CHUNK_MIN = 4

Solved = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def solve_path(
    prob: Problem,
    batch: tuple[int, ...],
    h: np.ndarray,
    dof: int,
    q_start: np.typing.ArrayLike | None,
    restarts: int | None,
    max_iter: int,
    jump_tol: float,
) -> IKResult:
    """The exact path solve of a validated ``(N,)`` problem (:func:`hrsa_cam.ik.solve_path`
    has the arguments); joints are folded with the predecessor as reference."""
    walk = _Walk(prob, restarts, max_iter, jump_tol)
    if len(prob.targets) == 0:
        return finish(prob, walk.x, walk.stat, walk.iters, batch, h, dof, reference=None)
    ref_q, x_prev = walk.begin(q_start)
    walk.march(x_prev, 0 if ref_q is not None else 1)
    x, extra = _smooth(prob, walk.x, walk.stat, walk.max_iter)
    walk.iters += extra
    return finish(prob, x, walk.stat, walk.iters, batch, h, dof, reference=ref_q, path=True)


@dataclass
class _Chunk:
    """One chunk's warm solve, with the cold solutions of the points the warm start missed.

    ``xs, cv, st, it``: coordinates ``(k, n)``, converged, stationary, iterations ``(k,)``;
    ``cold_ok (k,)``: only a cold start solved the point; ``miss``: chunk indices the warm
    start missed; ``xc``: their cold solutions (None if none missed)."""

    xs: np.ndarray
    cv: np.ndarray
    st: np.ndarray
    it: np.ndarray
    cold_ok: np.ndarray
    miss: np.ndarray
    xc: np.ndarray | None


class _Walk:
    """The march along the path: the per-point answers ``x (N, n)``, ``stat``, ``iters``."""

    def __init__(self, prob: Problem, restarts: int | None, max_iter: int, jump_tol: float) -> None:
        N = len(prob.targets)
        self.prob = prob
        self.max_iter = int(max_iter)
        self.first = min(int(max_iter), FIRST_ITER)
        self.jump_tol = jump_tol
        # Along a path an over-determined miss is mostly a stretch off the reachable set: the
        # deterministic starts suffice to find a way back onto it (and a best fit meanwhile).
        self.n_rand = 0 if prob.m > prob.n else default_restarts(prob, restarts)
        self.x = np.zeros((N, prob.n))
        self.stat = np.zeros(N, bool)
        self.iters = np.zeros(N, np.int32)

    def cold(self, idx: np.ndarray) -> Solved:
        """Cold multistart of the points ``idx``, batched: ``(x, converged, stationary, it)``."""
        sub = dataclasses.replace(self.prob, targets=self.prob.targets[idx])
        xs, cv, st, it = multistart(sub, cold_starts(sub), self.n_rand, self.max_iter, self.first)
        narrow_retry(sub, xs, cv, st, it, self.n_rand, self.max_iter)
        return xs, cv, st, it

    def cost(self, xs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        r = self.prob.residual(self.prob.frame(xs), idx)[0]
        return np.sum(r * r, axis=-1)

    def begin(self, q_start: np.typing.ArrayLike | None) -> tuple[np.ndarray | None, np.ndarray]:
        """``(reference joints or None, coordinates before the first unsolved point)``: from
        ``q_start``, else point 0 is solved cold."""
        if q_start is not None:
            sq = kin.check_joints(q_start, "q_start")
            if sq.shape != (6,):
                raise ShapeError(f"expected shape (6,), got {sq.shape}", where="q_start")
            return sq, self.prob.from_w(kin.to_bending_vector(sq)[None, self.prob.free])[0]
        xc, _cv, stc, itc = self.cold(np.array([0]))
        self.x[0], self.stat[0], self.iters[0] = xc[0], stc[0], itc[0]
        return None, self.x[0]

    def march(self, x_prev: np.ndarray, i: int) -> None:
        """Solve points ``i..N-1`` in chunks that grow while they pass and shrink at a break."""
        N = len(self.x)
        vel = np.zeros(self.prob.n)
        B = _CHUNK_FIRST
        while i < N:
            idx = np.arange(i, min(i + B, N))
            c = self.chunk(idx, x_prev, vel)
            nok = self.accepted(c, x_prev, vel)
            if nok:
                sel = idx[:nok]
                self.x[sel], self.stat[sel], self.iters[sel] = c.xs[:nok], c.st[:nok], c.it[:nok]
                last = x_prev if nok < 2 else c.xs[nok - 2]
                x_prev = c.xs[nok - 1]
                vel = x_prev - last
                i += nok
            if nok == len(idx):
                B = min(2 * B, _CHUNK_MAX)
                continue
            B = max(B // 2, _CHUNK_MIN)
            x_prev, vel = self.alone(i, x_prev, c, nok), np.zeros(self.prob.n)
            i += 1

    def chunk(self, idx: np.ndarray, x_prev: np.ndarray, vel: np.ndarray) -> _Chunk:
        """Warm-start the points ``idx`` along ``vel`` from ``x_prev``; cold-solve the misses."""
        prob = self.prob
        k = np.arange(1, len(idx) + 1)[:, None]
        guess = prob.project(x_prev + k * vel)
        xs, _c, cv, st, it = lm(prob, guess, idx, self.first, native=True)
        # Points the warm start missed: is a cold start any better there? (batched)
        cold_ok = np.zeros(len(idx), bool)
        miss = np.flatnonzero(~cv)
        xc = None
        if miss.size:
            xc, cvc, stc, itc = self.cold(idx[miss])
            it[miss] += itc
            cold_ok[miss] = cvc
            # Where both fail, keep the better fit (its true error is reported).
            both = miss[~cvc]
            better = self.cost(xc[~cvc], idx[both]) < self.cost(xs[both], idx[both])
            xs[both[better]], st[both[better]] = xc[~cvc][better], stc[~cvc][better]
        return _Chunk(xs, cv, st, it, cold_ok, miss, xc)

    def accepted(self, c: _Chunk, x_prev: np.ndarray, vel: np.ndarray) -> int:
        """How many leading points of the chunk are accepted: up to the first that jumped
        (a step above ``jump_tol`` and four times the previous) or that only a cold start
        solved."""
        steps = np.diff(np.vstack([x_prev[None], c.xs]), axis=0)
        size = np.max(np.abs(steps), axis=1)
        prev_size = np.concatenate([[np.max(np.abs(vel))], size[:-1]])
        jump = c.cv & (size > self.jump_tol) & (size > 4.0 * prev_size)
        brk = jump | c.cold_ok
        return int(np.argmax(brk)) if np.any(brk) else len(c.xs)

    def alone(self, j: int, x_prev: np.ndarray, c: _Chunk, nok: int) -> np.ndarray:
        """Point ``j`` (chunk index ``nok``) jumped or needs another branch: solve it from its
        predecessor alone; if that fails too, take the cold solution (the branch change is
        real), else the chunk's. Returns its coordinates."""
        xw, _cw, cvw, stw, itw = lm(
            self.prob, x_prev[None], np.array([j]), self.max_iter, native=True
        )
        if cvw[0]:
            self.x[j], self.stat[j] = xw[0], stw[0]
        elif c.cold_ok[nok] and c.xc is not None:
            self.x[j], self.stat[j] = c.xc[np.searchsorted(c.miss, nok)], False
        else:
            self.x[j], self.stat[j] = c.xs[nok], c.st[nok]
        self.iters[j] = c.it[nok] + itw[0]
        return self.x[j]


def _smooth(
    prob: Problem, x: np.ndarray, stat: np.ndarray, max_iter: int, passes: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Repair isolated glitches of a solved path (near a fold two solutions lie close together
    and a warm start can land on the other for one point): a point whose second difference
    stands out is solved again from the midpoint of its neighbours and takes that solution if
    it converged and lies nearer the midpoint. Vectorised over the flagged points."""
    extra = np.zeros(len(x), np.int32)
    if len(x) < 3:
        return x, extra
    for _ in range(passes):
        _, pos, ang = prob.residual(prob.frame(x), np.arange(len(x)))
        ok = prob.converged(pos, ang)
        mid = 0.5 * (x[:-2] + x[2:])
        dev = np.max(np.abs(x[1:-1] - mid), axis=1)
        typical = np.median(dev) if dev.size else 0.0
        flag = np.flatnonzero(
            (dev > max(10.0 * typical, _GLITCH_RAD)) & ok[1:-1] & ok[:-2] & ok[2:]
        )
        if flag.size == 0:
            break
        idx = flag + 1
        xs, _c, cv, _st, it = lm(prob, mid[flag], idx, max_iter, native=True)
        extra[idx] += it
        nearer = cv & (
            np.max(np.abs(xs - mid[flag]), axis=1) < np.max(np.abs(x[idx] - mid[flag]), axis=1)
        )
        x = x.copy()
        x[idx[nearer]] = xs[nearer]
    return x, extra
