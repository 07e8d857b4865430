"""Compiled kernels of the ring at a sparse belief's kept tiles (eq. 3.13); numpy and numba only.

:func:`ring_sums_at` is the loop form of the gather that
:func:`massol.cooperation.rings.ring_weights_at` did with numpy (kept tiles x
ring offsets); the old numpy gather lives on in ``tests/test_sparse.py`` as
the reference.  Only the sparse step (one process, the big-map bench) calls
it, never a sweep, so it runs a ``prange`` over runs of kept tiles: each run
writes only its own output slots, in a fixed order, so the result is the
same bits whatever the number of threads.
"""

from __future__ import annotations

import numba
import numpy as np


# Tiles on one row at most this many columns apart share a segment: the ring is summed over the segment's
# every column (the few gap columns are wasted work) so each ring offset adds one longer contiguous slice.
MAX_GAP = 32
# Listener rows per block: while a block's rows add the ring offsets of one row offset after another, the
# band of q rows they read slides by one row, so q is read from cache about ROW_BLOCK times per load.
ROW_BLOCK = 8


@numba.njit(cache=True, nogil=True)
def _segments(rows: np.ndarray, cols: np.ndarray, max_gap: int) -> np.ndarray:
    """``(segments + 1,)`` int64: where each segment of tiles starts (then ``n``):
    tiles ``k, k + 1, ...`` on one row with increasing columns at most
    ``max_gap + 1`` apart."""
    n = rows.shape[0]
    starts = np.empty(n + 1, dtype=np.int64)
    k = 0
    for i in range(n):
        if i == 0 or rows[i] != rows[i - 1] or cols[i] <= cols[i - 1] or cols[i] - cols[i - 1] > max_gap + 1:
            starts[k] = i
            k += 1
    starts[k] = n
    return starts[:k + 1]


@numba.njit(cache=True, nogil=True)
def _blocks(starts: np.ndarray, rows: np.ndarray, row_block: int) -> np.ndarray:
    """``(blocks + 1,)`` int64 indices into ``starts``: consecutive segments
    whose rows fall in the same band of ``row_block`` rows form a block."""
    n_seg = starts.shape[0] - 1
    out = np.empty(n_seg + 1, dtype=np.int64)
    out[0] = 0
    k = 0
    for s in range(1, n_seg + 1):
        if s == n_seg or rows[starts[s]] // row_block != rows[starts[s - 1]] // row_block:
            k += 1
            out[k] = s
    return out[:k + 1]


@numba.njit(cache=True, nogil=True, parallel=True)
def ring_sums_at(q: np.ndarray, rows: np.ndarray, cols: np.ndarray, offsets: np.ndarray,
                 weights: np.ndarray, counts: np.ndarray) -> None:
    """Eq. 3.13 with bounded noise at some tiles: ``w(i) = sum_{o on the ring} q(i + o)``
    and ``n(i)``, how many of the ring's tiles ``i + o`` lie on the map.

    ``q`` ``(H, W)`` float64 C-contiguous, the broadcaster's tile distribution;
    ``rows``, ``cols`` ``(n,)`` int64 the listener tiles (any order; sorted
    flat tiles make long segments); ``offsets`` ``(K, 2)`` int64 the ring's
    offsets (:func:`massol.cooperation.rings.ring_offsets`).  Writes
    ``weights`` and ``counts`` ``(n,)`` (overwritten).

    The tiles are cut into segments (one row, columns at most ``MAX_GAP + 1``
    apart), the segments into blocks of ``ROW_BLOCK`` rows.  Per block and
    offset (offsets in the given order, best sorted by row offset; every tile
    sums its ring in that order), each segment adds one contiguous slice of ``q`` over its columns,
    and the count as a difference of two positions, then a prefix sum: about
    O(tiles x offsets) adds.  The ``prange`` is over blocks, which write
    disjoint slots, so the result does not depend on the thread count.
    """
    H, W = q.shape
    starts = _segments(rows, cols, MAX_GAP)
    blocks = _blocks(starts, rows, ROW_BLOCK)
    for k in numba.prange(blocks.shape[0] - 1):
        s0, s1 = blocks[k], blocks[k + 1]
        n_seg = s1 - s0
        base = np.empty(n_seg + 1, dtype=np.int64)  # each segment's first column in the block's scratch
        base[0] = 0
        for s in range(n_seg):
            a, b = starts[s0 + s], starts[s0 + s + 1]
            base[s + 1] = base[s] + cols[b - 1] - cols[a] + 1
        w = np.zeros(base[n_seg])
        cnt = np.zeros(base[n_seg] + 1)
        for o in range(offsets.shape[0]):
            dr = offsets[o, 0]
            dc = offsets[o, 1]
            for s in range(n_seg):
                a = starts[s0 + s]
                rr = rows[a] + dr
                if rr < 0 or rr >= H:
                    continue
                c0 = cols[a]
                length = base[s + 1] - base[s]
                lo = max(c0, -dc)  # first column of the segment whose ring tile is on the map
                hi = min(c0 + length, W - dc)
                if hi <= lo:
                    continue
                at = base[s] - c0
                dst = w[at + lo:at + hi]  # views indexed from 0 by range: no wraparound checks, so the add vectorizes
                src = q[rr, lo + dc:hi + dc]
                for c in range(hi - lo):
                    dst[c] += src[c]
                cnt[at + lo] += 1.0
                if hi - c0 < length:
                    cnt[at + hi] -= 1.0
        for s in range(n_seg):
            for i in range(base[s] + 1, base[s + 1]):
                cnt[i] += cnt[i - 1]
            a, b = starts[s0 + s], starts[s0 + s + 1]
            at = base[s] - cols[a]
            for i in range(a, b):
                weights[i] = w[at + cols[i]]
                counts[i] = cnt[at + cols[i]]
