"""How much memory a simulation point needs, estimated before it starts.

The estimate counts the arrays that grow with the scenario (float64):

* the belief batch and its working copies, ``chunk x K x N x D`` (``N = rows x cols``
  tiles, ``D`` headings, ``K`` agents, ``chunk`` runs batched at once), times
  :data:`BELIEF_COPIES`, plus one ring likelihood row per received message,
  ``chunk x K x K x N x D``; each worker process holds its own;
* a semantic world's descriptor table, ``N x V x 8 x N x Dm`` (``V`` query maps,
  ``Dm`` = 8 heading-aware, else 1), and the per-query maps built on the way
  (``N x 8 x N x Dm``); copied once more when workers share it.

It is an estimate (within a small factor), made to refuse runs that cannot fit,
not to budget the last megabyte.

:func:`keep_freed_pages` tunes a chunk process's allocator so that the
memory a step frees is reused rather than faulted in afresh.
"""

from __future__ import annotations

import os

from massol.checks import check_memory
from massol.sim.scenario import Scenario

BELIEF_COPIES = 8
FLOAT = 8  # bytes


def estimate_bytes(sc: Scenario, workers: int | None, chunk: int) -> int:
    """Estimated peak bytes of running the scenario point ``sc`` on ``workers``
    processes (None = every core), ``chunk`` runs batched at once."""
    n_workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    N, D, K = sc.rows * sc.cols, sc.headings, sc.agents
    chunk = max(1, min(int(chunk), sc.runs))
    n_workers = max(1, min(n_workers, -(-sc.runs // chunk)))
    per_chunk = chunk * K * N * D * FLOAT * (BELIEF_COPIES + max(K - 1, 0)) + chunk * N * FLOAT
    table = 0
    if sc.world_kind == "semantic":
        V = len(sc.semantic_queries or ()) or 1
        Dm = 8 if sc.heading_aware else 1
        table = N * V * 8 * N * Dm * FLOAT + N * 8 * N * Dm * FLOAT
        if n_workers > 1:
            table *= 2
    return int(per_chunk * n_workers + table)


def check_scenario_memory(sc: Scenario, workers: int | None, chunk: int) -> None:
    """Refuse (:class:`massol.checks.InputError`) a point whose estimate does not fit this machine."""
    check_memory(estimate_bytes(sc, workers, chunk),
                 f"scenario {sc.name!r} ({sc.rows}x{sc.cols} tiles, {sc.agents} agents, {sc.runs} runs"
                 + (", semantic descriptor table" if sc.world_kind == "semantic" else "") + ")")


# glibc's malloc tuning for a process that computes chunks (keep_freed_pages)
HEAP_MMAP_BYTES = 32 << 20  # blocks below this come from the heap (glibc's largest threshold on 64-bit)
HEAP_TRIM_BYTES = 64 << 20  # freed memory kept at the heap's top before any is given back (the extra resident memory)
HEAP_TOP_PAD_BYTES = 16 << 20  # the heap grows by this much more than asked
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3  # mallopt's parameter numbers (malloc.h)
KEEP_FREED_ENV = "MASSOL_KEEP_FREED_MEMORY"  # "0": leave the allocator as it is
_kept: list[bool] = []  # whether this process has been tuned (once per process)


def keep_freed_pages() -> bool:
    """Tune glibc's malloc so that this process reuses the memory it frees
    instead of giving it back to the kernel and faulting it in again.

    A chunk's step allocates and frees arrays of about a megabyte to tens of
    megabytes (beliefs, likelihoods, messages).  glibc serves blocks over its
    mmap threshold with fresh mappings and gives the heap's free top back
    once it exceeds its trim threshold, so each step's arrays came back as
    new zeroed pages: 180,000 page faults in one 78-run chunk of the
    chapter-5 sweep, each 3-4 us on this virtual machine (a quarter of the
    chunk's CPU).  Here blocks up to :data:`HEAP_MMAP_BYTES` come from the
    heap, and up to :data:`HEAP_TRIM_BYTES` of freed memory stays with the
    process, so the same chunk faults 4,400 times.  The price: up to that
    much freed memory stays resident in each process (the heap is trimmed
    beyond it), and the thresholds stay set for whatever the process does
    next.  Nothing changes numerically.

    Done once per process; a no-op (False) where the C library is not glibc
    or ``MASSOL_KEEP_FREED_MEMORY=0``.  Returns whether the tuning is in place.
    """
    if _kept:
        return _kept[0]
    ok = False
    if os.environ.get(KEEP_FREED_ENV, "1") != "0":
        import ctypes
        import platform

        if platform.libc_ver()[0] == "glibc":
            mallopt = ctypes.CDLL(None).mallopt
            ok = all(mallopt(param, value) == 1 for param, value in (
                (_M_MMAP_THRESHOLD, HEAP_MMAP_BYTES), (_M_TRIM_THRESHOLD, HEAP_TRIM_BYTES),
                (_M_TOP_PAD, HEAP_TOP_PAD_BYTES)))
    _kept.append(ok)
    return ok
