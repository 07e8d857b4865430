"""Chunks of runs as Dask tasks: a LocalCluster on this machine, or an existing scheduler.

The calls of a sweep (one per chunk of runs, see :mod:`massol.sim.harness`)
are grouped, in order, into tasks big enough to be worth a trip to a worker
(about 100 ms or more each: at least :data:`MIN_TASK_COST` units of
estimated work, and at most a few tasks per worker), the arguments that many
calls share (a scenario point's world) are scattered to the workers once,
and the outputs come back in call order as the tasks finish.  Seeding is per
run, so the results are those of every other executor, to the bit.

``distributed`` is imported here only, lazily: it is the optional extra
``massol[dask]``.
"""

from __future__ import annotations

from typing import Any, Callable, Iterator, Sequence

from massol.sim.memory import keep_freed_pages
from massol.sim.scenario import ConfigError

# A call's estimated work is massol.sim.harness.chunk_cost's (state-updates, about 11.5 ns each on one core
# of this machine): 1e7 units are about 115 ms.
MIN_TASK_COST = 1e7
TASKS_PER_WORKER = 4
CONNECT_TIMEOUT_S = 10
LOCAL_WORKERS = 2

INSTALL_HINT = "install the dask extra: pip install 'massol[dask]'"


def _run_group(group: Sequence[tuple[Callable, tuple]]) -> list[Any]:
    """Run a task's calls one after the other (on a worker)."""
    keep_freed_pages()  # a Dask worker computes chunks too
    return [f(*args) for f, args in group]


def group_calls(costs: Sequence[float], workers: int, min_cost: float | None = None,
                per_worker: int = TASKS_PER_WORKER) -> list[range]:
    """Cut ``len(costs)`` calls, in order, into contiguous groups.

    A group closes once it holds at least ``max(min_cost, total / (workers *
    per_worker))`` of estimated work, so there are at most ``workers *
    per_worker`` groups (plus one) and none below ``min_cost`` except
    possibly the last (``min_cost`` None: :data:`MIN_TASK_COST`).  Returns
    the groups as ranges of call indices.
    """
    min_cost = MIN_TASK_COST if min_cost is None else min_cost
    total = float(sum(costs))
    target = max(min_cost, total / max(1, workers * per_worker))
    groups, start, acc = [], 0, 0.0
    for i, c in enumerate(costs):
        acc += float(c)
        if acc >= target:
            groups.append(range(start, i + 1))
            start, acc = i + 1, 0.0
    if start < len(costs):
        groups.append(range(start, len(costs)))
    return groups


def connect(address: str, workers: int | None = None):
    """A ``distributed.Client``: ``"local"`` starts a LocalCluster of ``workers``
    processes (default 2, one thread each, every port on 127.0.0.1, chosen free);
    ``tcp://HOST:PORT`` connects to a running scheduler."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise ConfigError(f"--dask needs the 'distributed' package ({e}); {INSTALL_HINT}") from None
    if address == "local":
        n = LOCAL_WORKERS if workers is None else max(1, int(workers))
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", silence_logs=40)
        return Client(cluster)
    if not address.startswith(("tcp://", "tls://")) or ":" not in address.split("://", 1)[1]:
        raise ConfigError(f"--dask must be 'local' or a scheduler address tcp://HOST:PORT, got {address!r}")
    try:
        return Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as e:
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {CONNECT_TIMEOUT_S} s ({e})") from None


def execute_dask(calls: list[tuple[Callable, tuple]], address: str, workers: int | None = None,
                 costs: Sequence[float] | None = None) -> Iterator[Any]:
    """Run ``calls`` as Dask tasks on ``address`` (``"local"`` or
    ``tcp://HOST:PORT``); yields the outputs in call order, each group's as
    soon as it and every group before it are done.  ``costs`` (one per call,
    any unit proportional to time; default all equal to ``MIN_TASK_COST``)
    decides the grouping (:func:`group_calls`)."""
    if not calls:
        return
    client = connect(address, workers)
    cluster = client.cluster if address == "local" else None
    try:
        from distributed import as_completed

        n_workers = max(1, len(client.scheduler_info().get("workers", {})) or (workers or 1))
        groups = group_calls(costs if costs is not None else [MIN_TASK_COST] * len(calls), n_workers)
        calls = _scatter_shared(client, calls)
        futures = [client.submit(_run_group, [calls[i] for i in g], pure=False) for g in groups]
        index = {f.key: k for k, f in enumerate(futures)}
        done: dict[int, list] = {}
        nxt = 0
        for fut in as_completed(futures):
            done[index[fut.key]] = fut.result()
            while nxt in done:
                yield from done.pop(nxt)
                nxt += 1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _scatter_shared(client, calls: list[tuple[Callable, tuple]]) -> list[tuple[Callable, tuple]]:
    """Send every argument object that several calls share (a scenario point's
    world, its scenario) to the workers once; the calls then hold futures."""
    seen: dict[int, int] = {}
    objs: dict[int, Any] = {}
    for _, args in calls:
        for a in args:
            if a is None or isinstance(a, (str, int, float, bool)):
                continue
            seen[id(a)] = seen.get(id(a), 0) + 1
            objs[id(a)] = a
    shared = [k for k, n in seen.items() if n > 1]
    if not shared:
        return calls
    futs = dict(zip(shared, client.scatter([objs[k] for k in shared], broadcast=False, hash=False)))
    return [(f, tuple(futs.get(id(a), a) for a in args)) for f, args in calls]

