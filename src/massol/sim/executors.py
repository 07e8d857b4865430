"""Where chunks of runs are computed: in this process, spread over worker processes, or on Dask.

An executor maps ``(function, args)`` calls to their outputs, in order, as a
generator.  Per-run seeding makes the results independent of the executor
and of the worker count.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterable, Iterator

from massol.sim.memory import keep_freed_pages


def serial(calls: Iterable[tuple[Callable, tuple]]) -> Iterator[Any]:
    """Run every call here, one after the other."""
    keep_freed_pages()
    for f, args in calls:
        yield f(*args)


PARENT_POLL_S = 0.5


def _die_with_parent(parent: int, forked: bool = False) -> None:
    """Worker initializer: exit as soon as the parent process is gone (SIGKILL
    of the parent leaves no orphan computing for minutes).  A daemon thread
    polls the parent id every :data:`PARENT_POLL_S` s; Ctrl-C is left to the
    parent (the workers ignore SIGINT and are shut down by it).  A ``forked``
    worker also sets its BLAS to one thread (a spawned one reads it from its
    environment)."""
    import signal
    import threading
    import time

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep_freed_pages()
    if forked:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(PARENT_POLL_S)

    threading.Thread(target=watch, name="massol-parent-watch", daemon=True).start()


WORKER_IDLE_S = 300  # a worker process lives on this long without work (the next sweep reuses it)

_forked: dict = {}  # "pool": this process's forked workers, "size": how many
_forked_lock = threading.Lock()


def _fork_is_safe() -> bool:
    """Whether worker processes may be forked from here: Linux, the main thread, no other Python
    thread (a lock another thread holds at the fork would stay locked in the child), and not
    turned off (``MASSOL_FORK_WORKERS=0``: loky spawns them)."""
    return (os.environ.get("MASSOL_FORK_WORKERS", "1") != "0"
            and sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
            and threading.current_thread() is threading.main_thread() and threading.active_count() == 1)


def _workers(n: int):
    """An executor of ``n`` worker processes, kept for the next sweep.

    Forked from this process where :func:`_fork_is_safe`: a forked worker has
    this process's imports and compiled kernels, where a spawned one spends
    about 1.4 s importing and loading them (this machine), which a sweep's
    wall time pays in full at its start.  The workers are forked at once,
    from this thread, before the feeder threads exist.  Elsewhere, and when
    a forked pool of another size is running, loky's reusable executor
    (spawned workers, which exit after :data:`WORKER_IDLE_S` s idle)."""
    from concurrent.futures import ProcessPoolExecutor

    with _forked_lock:
        pool = _forked.get("pool")
        if pool is not None and _forked["size"] == n:
            return pool
        if _fork_is_safe():
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
            pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork"),
                                       initializer=_die_with_parent, initargs=(os.getpid(), True))
            pool.submit(int).result()  # forks all n workers now, in this thread
            _forked.update(pool=pool, size=n)
            return pool
    from joblib.externals.loky import get_reusable_executor

    one_thread = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    return get_reusable_executor(max_workers=n, timeout=WORKER_IDLE_S, initializer=_die_with_parent,
                                 initargs=(os.getpid(),), env=one_thread)


def _forget(executor, stop: bool = False) -> bool:
    """Drop a forked pool (a worker died; or, with ``stop``, its calls are no longer wanted: its
    workers are terminated and its manager thread joined), so that the next call forks new
    workers.  False (nothing done) for loky's executor, which replaces its own workers."""
    with _forked_lock:
        if _forked.get("pool") is not executor:
            return False
        _forked.clear()
    if stop:
        for worker in list((getattr(executor, "_processes", None) or {}).values()):
            worker.terminate()
        executor.shutdown(wait=True, cancel_futures=True)
    return True


def processes(calls: list[tuple[Callable, tuple]], workers: int, order: list[int] | None = None) -> Iterator[Any]:
    """Spread the calls over ``workers`` processes, outputs in the order of ``calls``: this
    process and ``workers - 1`` worker processes (forked, else loky's: :func:`_workers`) all
    take the next call from one queue (in ``order``, default the calls' own), so this process
    computes instead of waiting.  A feeder thread per worker hands it one call at a time.
    After a call fails no new call starts and the outputs before the failed one (in call
    order) are yielded, then its error is raised; the calls under way finish in loky's
    workers, while forked workers are stopped at once (as on Ctrl-C) and forked afresh by the
    next sweep.  The workers die with this process (:func:`_die_with_parent`); every process
    runs one BLAS thread."""
    from collections import deque

    from threadpoolctl import threadpool_limits

    executor = _workers(workers - 1)
    queue = deque(range(len(calls)) if order is None else order)
    lock = threading.Condition()
    done: dict[int, tuple[bool, Any]] = {}  # call index -> (ok, output or exception)
    state = {"running": 0, "failure": None}  # calls taken and not finished; the first error

    def take() -> int | None:
        with lock:
            if not queue:
                return None
            state["running"] += 1
            return queue.popleft()

    def put(i: int, ok: bool, value: Any) -> None:
        with lock:
            done[i] = (ok, value)
            state["running"] -= 1
            if not ok:
                queue.clear()  # no new call after a failure
                state["failure"] = state["failure"] or value
            lock.notify_all()

    def feed() -> None:
        while (i := take()) is not None:
            f, args = calls[i]
            try:
                put(i, True, executor.submit(f, *args).result())
            except BaseException as exc:  # handed to the caller with the call's output
                if isinstance(exc, BrokenProcessPool):
                    _forget(executor)  # a worker died: the next sweep starts fresh ones
                put(i, False, exc)

    feeders = [threading.Thread(target=feed, name=f"massol-feed-{w}", daemon=True) for w in range(workers - 1)]
    for thread in feeders:
        thread.start()
    limits = threadpool_limits(1)  # one BLAS thread here too: every core already runs a call
    keep_freed_pages()
    nxt = 0
    try:
        while nxt < len(calls):
            i = take()
            if i is not None:
                f, args = calls[i]
                try:
                    put(i, True, f(*args))
                except Exception as exc:  # raised in call order, after the outputs before it
                    put(i, False, exc)
            with lock:
                if i is None:
                    lock.wait_for(lambda: nxt in done or (not queue and state["running"] == 0))
                ready = []
                while nxt in done:
                    ready.append(done.pop(nxt))
                    nxt += 1
                stuck = nxt < len(calls) and not queue and state["running"] == 0 and nxt not in done
            for ok, value in ready:
                if not ok:
                    raise value
                yield value
            if stuck:  # a failure stopped the queue before call nxt was taken
                raise state["failure"]
    finally:
        limits.restore_original_limits()
        with lock:
            queue.clear()  # the feeders stop after their current call
        if nxt < len(calls) and _forget(executor, stop=True):
            # interrupted, or a call failed: the forked workers were stopped, not left to finish their
            # calls; the feeders (their calls failed with the workers) end, so the next sweep may fork
            for thread in feeders:
                thread.join(timeout=5)


def execute(calls: list[tuple[Callable, tuple]], workers: int | None = 1, dask: str | None = None,
            costs: list[float] | None = None) -> Iterator[Any]:
    """Run ``calls`` on ``workers`` processes (None = every core; 1 = this process),
    or, with ``dask`` (``"local"``: a LocalCluster of ``workers`` processes, default 2;
    ``tcp://HOST:PORT``: a running scheduler), as Dask tasks grouped by ``costs``
    (see :mod:`massol.sim.dask_executor`)."""
    if dask is not None:
        from massol.sim.dask_executor import execute_dask

        return execute_dask(calls, dask, workers=workers, costs=costs)
    n = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    n = min(n, len(calls))
    if n <= 1:
        return serial(calls)
    if costs is not None and len(costs) != len(calls):
        raise ValueError(f"{len(costs)} costs for {len(calls)} calls")
    # the costliest first (longest processing time first: the last call to finish is a small one,
    # so no process idles long at the end); stable, so equal costs keep their order
    return processes(calls, n, None if costs is None else sorted(range(len(calls)), key=lambda i: -costs[i]))
