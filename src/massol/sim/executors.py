"""Where chunks of runs are computed: in this process, spread over worker processes, or on Dask.

An executor maps ``(function, args)`` calls to their outputs, in order, as a
generator.  Per-run seeding makes the results independent of the executor
and of the worker count.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Iterable, Iterator

from massol.sim.memory import keep_freed_pages


def serial(calls: Iterable[tuple[Callable, tuple]]) -> Iterator[Any]:
    """Run every call here, one after the other."""
    keep_freed_pages()
    for f, args in calls:
        yield f(*args)


PARENT_POLL_S = 0.5


def _die_with_parent(parent: int) -> None:
    """Worker initializer: exit as soon as the parent process is gone (SIGKILL
    of the parent leaves no orphan computing for minutes).  A daemon thread
    polls the parent id every :data:`PARENT_POLL_S` s; Ctrl-C is left to the
    parent (the workers ignore SIGINT and are shut down by it)."""
    import signal
    import threading
    import time

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep_freed_pages()

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(PARENT_POLL_S)

    threading.Thread(target=watch, name="massol-parent-watch", daemon=True).start()


WORKER_IDLE_S = 300  # a worker process lives on this long without work (the next sweep reuses it)


def processes(calls: list[tuple[Callable, tuple]], workers: int, order: list[int] | None = None) -> Iterator[Any]:
    """Spread the calls over ``workers`` processes, outputs in the order of ``calls``: this
    process and ``workers - 1`` worker processes (loky) all take the next call from one queue
    (in ``order``, default the calls' own), so this process computes instead of waiting, and
    one process start (imports, about a second) is saved.  A feeder thread per worker hands it
    one call at a time.  After a call fails no new call starts; the calls under way finish,
    the outputs before the failed one (in call order) are yielded, then its error is raised.
    The workers die with this process (:func:`_die_with_parent`); every process runs one
    BLAS thread."""
    import threading
    from collections import deque

    from joblib.externals.loky import get_reusable_executor
    from threadpoolctl import threadpool_limits

    one_thread = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    executor = get_reusable_executor(max_workers=max(1, workers - 1), timeout=WORKER_IDLE_S,
                                     initializer=_die_with_parent, initargs=(os.getpid(),), env=one_thread)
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
