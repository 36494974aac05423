"""Pieces of work in a process pool: results in order, the same bytes for any number of processes.

The caller cuts the work into pieces at boundaries that do not depend on the number of
processes (fixed-size runs of configurations, whole passes grouped up to a fixed point count),
and each piece is computed by a pure function ``fn(context, piece)``. :meth:`Pool.map` returns
the results in the order of the pieces. ``jobs`` only chooses where the pieces run: here, one
after the other (``jobs == 1``, or fewer than two pieces: no process is started), or in a
``concurrent.futures.ProcessPoolExecutor`` of ``jobs`` processes. The output is the same for
any ``jobs`` by construction, not by luck.

Processes start from the ``forkserver`` (``spawn`` where there is none): forking this process
would copy the locks of OpenBLAS's and libigl's threads in whatever state they are (a worker
that deadlocks now and then), and ``spawn`` re-imports everything in every worker. The fork
server is a fresh single-threaded interpreter, started once with ``OPENBLAS_NUM_THREADS=1``
(and the OpenMP and MKL equivalents), so that its forks inherit no running threads and start
no BLAS pools that fight the other workers for the cores; the modules named in ``preload`` are
imported there once, not in every worker. As with any ``multiprocessing`` start method but
``fork``, a script that asks for ``jobs > 1`` needs the ``if __name__ == "__main__":`` guard
(a worker imports the main module; the ``hrsa`` command has it).

The ``context`` (what every piece needs and is too big to send with each: the robot, the
keep-out meshes) goes to each worker once, at its start; pieces should be arrays. A pool opened
for an ``owner`` (a job) is found by the stages that work for it (:func:`active`,
:func:`pool_for`): :func:`hrsa_cam.pipeline.run_job` opens one with the job as context, and
the plan, the time law and verify run their pieces in it, so the workers start once.

Errors: the first failing piece, in piece order, raises the worker's exception itself in the
caller (an :class:`~hrsa_cam.exceptions.InputError` keeps its class and message, so the CLI
reports it as one line and exit 2); the pieces not yet started are cancelled. Workers ignore
SIGINT; a ``KeyboardInterrupt`` in the caller terminates them.
"""

from __future__ import annotations

import contextlib
import contextvars
import multiprocessing
import os
import signal
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from types import TracebackType
from typing import Any, cast

from .exceptions import InputError

__all__ = ["JOBS_MAX", "Pool", "active", "map_pieces", "pool_for", "resolve_jobs", "slices"]

#: More processes than this is a typo, not a machine.
JOBS_MAX: int = 256

#: Thread counts of the numerical libraries in the workers (the pool supplies the parallelism).
THREAD_ENV: dict[str, str] = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

#: In a worker: the pool's context (set once by the initializer).
_WORKER_CONTEXT: list[Any] = []

#: The pools open in this context, innermost last (see :func:`active`).
_ACTIVE: contextvars.ContextVar[tuple[Pool, ...]] = contextvars.ContextVar(
    "hrsa_cam_pools", default=()
)


def resolve_jobs(jobs: int, where: str = "--jobs") -> int:
    """The number of processes ``jobs`` asks for: ``0`` is every core this process may use.

    Raises:
        InputError: not an integer, negative, or above :data:`JOBS_MAX`.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int):
        raise InputError(f"expected a whole number of processes, got {jobs!r}", where=where)
    if jobs < 0 or jobs > JOBS_MAX:
        raise InputError(
            f"expected 0 (every core) or 1 to {JOBS_MAX} processes, got {jobs}", where=where
        )
    if jobs == 0:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # pragma: no cover - not on Linux
            return max(1, os.cpu_count() or 1)
    return jobs


def slices(n: int, size: int) -> list[slice]:
    """``range(n)`` cut into runs of ``size`` (the last one shorter): piece boundaries that
    depend on the work only."""
    if size < 1:
        raise ValueError(f"piece size must be >= 1, got {size}")
    return [slice(a, min(a + size, n)) for a in range(0, n, size)]


def _init_worker(context: Any, filters: list[Any]) -> None:
    """A worker's start: ignore SIGINT (the caller stops the pool), keep the context, and
    take the starting process's warning filters (the CLI silences numpy's RuntimeWarnings
    unless ``--debug``: a worker must print no more than the process would)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cast(list[Any], warnings.filters)[:] = filters  # typeshed: a Sequence; it is a list
    _WORKER_CONTEXT[:] = [context]


def _run_piece(fn: Callable[[Any, Any], Any], piece: Any) -> Any:
    """In a worker: one piece with the pool's context."""
    return fn(_WORKER_CONTEXT[0], piece)


class Pool:
    """Where pieces run: here (``jobs == 1``) or in ``jobs`` worker processes, started on the
    first :meth:`map` that has two pieces or more and kept until :meth:`close`.

    Args:
        jobs: processes (``0``: every core; see :func:`resolve_jobs`).
        context: the first argument of every piece function, here.
        portable: makes the context the workers get (pickled once per worker) from
            ``context``; it must compute the same results (default: ``context`` itself).
        owner: what the pool was opened for; :func:`active` finds it by identity.
        preload: modules the fork server imports once (the piece functions' modules).

    As a context manager the pool is also the one :func:`active` returns for ``owner``; the
    processes end with the block.
    """

    def __init__(
        self,
        jobs: int = 1,
        context: Any = None,
        *,
        portable: Callable[[Any], Any] | None = None,
        owner: Any = None,
        preload: Sequence[str] = (),
    ) -> None:
        self.jobs = resolve_jobs(jobs)
        self.context = context
        self.owner = owner
        self._portable = portable
        self._preload = tuple(preload)
        self._executor: ProcessPoolExecutor | None = None
        self._tokens: list[contextvars.Token[tuple[Pool, ...]]] = []

    def __enter__(self) -> Pool:
        self._tokens.append(_ACTIVE.set((*_ACTIVE.get(), self)))
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        _ACTIVE.reset(self._tokens.pop())
        self.close(terminate=exc is not None and not isinstance(exc, Exception))

    @property
    def started(self) -> bool:
        """Worker processes are running."""
        return self._executor is not None

    def map(self, fn: Callable[[Any, Any], Any], pieces: Iterable[Any]) -> list[Any]:
        """``[fn(context, piece) for piece in pieces]``, the pieces spread over the workers.

        ``fn`` must be a module-level function (the workers import it by name) and pure: its
        result a function of the context and the piece alone.
        """
        todo = list(pieces)
        if self.jobs == 1 or len(todo) < 2:
            return [fn(self.context, p) for p in todo]
        executor = self._start()
        futures: list[Future[Any]] = [executor.submit(_run_piece, fn, p) for p in todo]
        try:
            return [f.result() for f in futures]
        except Exception:
            for f in futures:
                f.cancel()
            raise
        except BaseException:  # KeyboardInterrupt, SystemExit: stop everything now
            self.close(terminate=True)
            raise

    def close(self, terminate: bool = False) -> None:
        """End the worker processes (at once with ``terminate``, else after their piece)."""
        executor, self._executor = self._executor, None
        if executor is None:
            return
        if terminate:
            _terminate(executor)
        executor.shutdown(wait=not terminate, cancel_futures=True)

    def _start(self) -> ProcessPoolExecutor:
        if self._executor is None:
            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
            context = self.context if self._portable is None else self._portable(self.context)
            saved = {k: os.environ.get(k) for k in THREAD_ENV}
            os.environ.update(THREAD_ENV)  # inherited by the fork server (or spawned workers)
            try:
                if ctx.get_start_method() == "forkserver":
                    ctx.set_forkserver_preload(["numpy", *self._preload])
                    _ensure_forkserver()
                self._executor = ProcessPoolExecutor(
                    self.jobs,
                    mp_context=ctx,
                    initializer=_init_worker,
                    initargs=(context, list(warnings.filters)),
                )
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        return self._executor


def _ensure_forkserver() -> None:
    """Start the fork server now (with the environment set by the caller), not at the first
    submit."""
    from multiprocessing import forkserver

    forkserver.ensure_running()


def _terminate(executor: ProcessPoolExecutor) -> None:
    """Kill the executor's worker processes (``terminate_workers`` from Python 3.14 on; the
    executor's own table of processes before)."""
    stop = getattr(executor, "terminate_workers", None)
    if callable(stop):  # pragma: no cover - Python >= 3.14
        stop()
        return
    for proc in list((getattr(executor, "_processes", None) or {}).values()):
        proc.terminate()


def active(owner: Any) -> Pool | None:
    """The innermost open :class:`Pool` made for ``owner`` (by identity), or None."""
    for pool in reversed(_ACTIVE.get()):
        if pool.owner is owner:
            return pool
    return None


@contextlib.contextmanager
def pool_for(
    owner: Any,
    jobs: int = 1,
    context: Any = None,
    *,
    portable: Callable[[Any], Any] | None = None,
    preload: Sequence[str] = (),
) -> Iterator[Pool]:
    """The pool open for ``owner`` (:func:`active`) if there is one, else a :class:`Pool` of
    ``jobs`` with ``context`` opened for ``owner`` for the block.

    A stage that may run alone or inside a larger one (the plan and verify inside
    :func:`hrsa_cam.pipeline.run_job`) takes the pool the larger one opened, and with it its
    processes and its context: one start of the workers for the whole job. The caller's
    ``jobs`` and ``context`` are then not used, so an owner's pool must be opened with the
    context every stage of that owner expects (for a job: the job itself).
    """
    pool = active(owner)
    if pool is not None:
        yield pool
        return
    with Pool(jobs, context, portable=portable, owner=owner, preload=preload) as pool:
        yield pool


def map_pieces(
    fn: Callable[[Any, Any], Any],
    pieces: Iterable[Any],
    jobs: int = 1,
    context: Any = None,
    *,
    portable: Callable[[Any], Any] | None = None,
    preload: Sequence[str] = (),
) -> list[Any]:
    """``fn(context, piece)`` for every piece, in order, in a pool of ``jobs`` opened for this
    call (see :class:`Pool`)."""
    with Pool(jobs, context, portable=portable, preload=preload) as pool:
        return pool.map(fn, pieces)
