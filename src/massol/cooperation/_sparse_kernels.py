"""Compiled kernels of the ring at a sparse belief's kept tiles (eq. 3.13); numpy and numba only.

:func:`ring_sums_at` is the loop form of the gather that
:func:`massol.cooperation.rings.ring_weights_at` did with numpy (kept tiles x
ring offsets); the numpy gather and the kernel before this one (one slice
add per run of tiles and ring offset) live on in ``tests/test_sparse.py`` as
the references.  Only the sparse step (one process, the big-map bench) calls
it, never a sweep, so it runs a ``prange`` over bands of rows: each band
writes only its own output slots, in a fixed order, so the result is the
same bits whatever the number of threads.
"""

from __future__ import annotations

import numba
import numpy as np

# Listener tiles are summed in chunks of LANES consecutive columns of one row, whose ring sums stay in
# registers while the ring offsets are added one after another (the few columns of a chunk that are not
# listener tiles are summed and thrown away).
LANES = 8
# Chunks whose rows fall in one band of ROW_BLOCK rows form a block, one prange item; a block adds the ring
# offsets OFFSET_GROUP at a time, sorted by row offset, so the band of q rows they read stays in cache.
ROW_BLOCK = 16
OFFSET_GROUP = 64


@numba.njit(cache=True, nogil=True)
def _chunks(rows: np.ndarray, cols: np.ndarray, cols_map: int):
    """``(starts, first_col)``: the listener tiles ``k, k + 1, ...`` (in the
    given order) on one row within ``LANES`` columns of the first form a
    chunk; ``starts`` ``(chunks + 1,)`` where each starts (then ``n``),
    ``first_col`` ``(chunks,)`` its first column, moved left to
    ``cols_map - LANES`` near the right edge so the chunk stays on the map
    (0 on maps narrower than ``LANES``)."""
    n = rows.shape[0]
    starts = np.empty(n + 1, dtype=np.int64)
    first_col = np.empty(n, dtype=np.int64)
    k = 0
    row = -1
    c0 = 0
    for i in range(n):
        if k == 0 or rows[i] != row or cols[i] < c0 or cols[i] >= c0 + LANES:
            row = rows[i]
            c0 = max(0, min(cols[i], cols_map - LANES))
            starts[k] = i
            first_col[k] = c0
            k += 1
    starts[k] = n
    return starts[:k + 1], first_col[:k]


@numba.njit(cache=True, nogil=True)
def _blocks(starts: np.ndarray, rows: np.ndarray, row_block: int) -> np.ndarray:
    """``(blocks + 1,)`` int64 indices into ``starts``: consecutive chunks
    whose rows fall in the same band of ``row_block`` rows form a block."""
    n = starts.shape[0] - 1
    out = np.empty(n + 1, dtype=np.int64)
    out[0] = 0
    k = 0
    for s in range(1, n + 1):
        if s == n or rows[starts[s]] // row_block != rows[starts[s - 1]] // row_block:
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
    flat tiles make full chunks); ``offsets`` ``(K, 2)`` int64 the ring's
    offsets (:func:`massol.cooperation.rings.ring_offsets`) sorted by row
    offset (ValueError otherwise).  Writes ``weights`` and ``counts``
    ``(n,)`` (overwritten).

    Every tile sums its ring in the order of ``offsets``, skipping the
    offsets that leave the map (so the additions are those of the numpy
    gather, in its order).  The tiles are cut into chunks of ``LANES``
    columns of one row, the chunks into blocks of ``ROW_BLOCK`` rows; per
    block, ``OFFSET_GROUP`` offsets at a time, each chunk keeps its
    ``LANES`` sums in registers while it adds ``q`` at each offset whose
    ring tiles are all on the map (one load per column), the offsets on
    other rows than the map's being cut off by a per-row range, and the few
    that cross the map's left or right edge column by column.  About
    O(tiles x offsets) adds.  The ``prange`` is over blocks, which write
    disjoint slots, so the result does not depend on the thread count.
    """
    H, W = q.shape
    K = offsets.shape[0]
    for o in range(1, K):
        if offsets[o, 0] < offsets[o - 1, 0]:
            raise ValueError("ring offsets must be sorted by row offset")
    flat_q = q.ravel()
    col_off = offsets[:, 1].copy()
    flat_off = offsets[:, 0] * W + offsets[:, 1]
    # from tile row r, the offsets whose ring row r + dr is on the map are first[r] .. last[r] - 1
    first = np.empty(H, dtype=np.int64)
    last = np.empty(H, dtype=np.int64)
    a = 0
    b = 0
    for r in range(H - 1, -1, -1):
        while a < K and offsets[a, 0] < -r:
            a += 1
        while b < K and offsets[b, 0] <= H - 1 - r:
            b += 1
        first[r] = a
        last[r] = b
    starts, first_col = _chunks(rows, cols, W)
    blocks = _blocks(starts, rows, ROW_BLOCK)
    for blk in numba.prange(blocks.shape[0] - 1):
        k0 = blocks[blk]
        nk = blocks[blk + 1] - k0
        sums = np.zeros((nk, LANES))
        partial = np.zeros((nk, LANES), dtype=np.int64)  # per column: offsets across the map's edge, on it
        whole = np.zeros(nk, dtype=np.int64)  # per chunk: offsets with every column's ring tile on the map
        for g0 in range(0, K, OFFSET_GROUP):
            for k in range(nk):
                r = rows[starts[k0 + k]]
                c = first_col[k0 + k]
                oa = max(g0, first[r])
                ob = min(g0 + OFFSET_GROUP, last[r])
                if ob <= oa:
                    continue
                at = r * W + c
                s0 = sums[k, 0]
                s1 = sums[k, 1]
                s2 = sums[k, 2]
                s3 = sums[k, 3]
                s4 = sums[k, 4]
                s5 = sums[k, 5]
                s6 = sums[k, 6]
                s7 = sums[k, 7]
                n_whole = 0
                for o in range(np.uint64(oa), np.uint64(ob)):  # unsigned: no negative-index wraparound tests
                    dc = col_off[o]
                    if -c <= dc <= W - LANES - c:  # the chunk's ring tiles at this offset are all on the map
                        x = np.uint64(at + flat_off[o])
                        s0 += flat_q[x]
                        s1 += flat_q[x + np.uint64(1)]
                        s2 += flat_q[x + np.uint64(2)]
                        s3 += flat_q[x + np.uint64(3)]
                        s4 += flat_q[x + np.uint64(4)]
                        s5 += flat_q[x + np.uint64(5)]
                        s6 += flat_q[x + np.uint64(6)]
                        s7 += flat_q[x + np.uint64(7)]
                        n_whole += 1
                    elif -c - LANES < dc < W - c:  # some of them: column by column, in the same order
                        sums[k, 0] = s0
                        sums[k, 1] = s1
                        sums[k, 2] = s2
                        sums[k, 3] = s3
                        sums[k, 4] = s4
                        sums[k, 5] = s5
                        sums[k, 6] = s6
                        sums[k, 7] = s7
                        x0 = at + flat_off[o]
                        for j in range(LANES):
                            if 0 <= c + j + dc < W:
                                sums[k, j] += flat_q[x0 + j]
                                partial[k, j] += 1
                        s0 = sums[k, 0]
                        s1 = sums[k, 1]
                        s2 = sums[k, 2]
                        s3 = sums[k, 3]
                        s4 = sums[k, 4]
                        s5 = sums[k, 5]
                        s6 = sums[k, 6]
                        s7 = sums[k, 7]
                sums[k, 0] = s0
                sums[k, 1] = s1
                sums[k, 2] = s2
                sums[k, 3] = s3
                sums[k, 4] = s4
                sums[k, 5] = s5
                sums[k, 6] = s6
                sums[k, 7] = s7
                whole[k] += n_whole
        for k in range(nk):
            c = first_col[k0 + k]
            for i in range(starts[k0 + k], starts[k0 + k + 1]):
                j = cols[i] - c
                weights[i] = sums[k, j]
                counts[i] = whole[k] + partial[k, j]
