"""The sparse step's kernels of session 7 (issue 14) against the code they replaced.

The replaced kernels live on here, frozen (compiled without a cache), as the
references: the new ones must give the same bits (the same additions in the
same order), also on the edge cases: maps narrower than a chunk, one-row and
one-column maps, rings larger than the map, tiles on every edge, tiles in
any order, no tiles, no offsets.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest

from massol.cooperation import _sparse_kernels as ring_kernels
from massol.cooperation.rings import ring_offsets, ring_sums_at


# ---- frozen reference: cooperation/_sparse_kernels.py at 9e6b1f8 (one slice add per run of tiles and offset) ----

_OLD_MAX_GAP = 32
_OLD_ROW_BLOCK = 8


@numba.njit(nogil=True)
def _old_segments(rows, cols, max_gap):
    n = rows.shape[0]
    starts = np.empty(n + 1, dtype=np.int64)
    k = 0
    for i in range(n):
        if i == 0 or rows[i] != rows[i - 1] or cols[i] <= cols[i - 1] or cols[i] - cols[i - 1] > max_gap + 1:
            starts[k] = i
            k += 1
    starts[k] = n
    return starts[:k + 1]


@numba.njit(nogil=True)
def _old_blocks(starts, rows, row_block):
    n_seg = starts.shape[0] - 1
    out = np.empty(n_seg + 1, dtype=np.int64)
    out[0] = 0
    k = 0
    for s in range(1, n_seg + 1):
        if s == n_seg or rows[starts[s]] // row_block != rows[starts[s - 1]] // row_block:
            k += 1
            out[k] = s
    return out[:k + 1]


@numba.njit(nogil=True)
def old_ring_sums_at(q, rows, cols, offsets, weights, counts):
    H, W = q.shape
    starts = _old_segments(rows, cols, _OLD_MAX_GAP)
    blocks = _old_blocks(starts, rows, _OLD_ROW_BLOCK)
    for k in range(blocks.shape[0] - 1):
        s0, s1 = blocks[k], blocks[k + 1]
        n_seg = s1 - s0
        base = np.empty(n_seg + 1, dtype=np.int64)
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
                lo = max(c0, -dc)
                hi = min(c0 + length, W - dc)
                if hi <= lo:
                    continue
                at = base[s] - c0
                dst = w[at + lo:at + hi]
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


def _sorted_offsets(d, eps, H, W):
    off = ring_offsets(d, eps, H, W)
    return np.ascontiguousarray(off[np.lexsort((off[:, 1], off[:, 0]))], dtype=np.int64)


def _old_and_new(q, rr, cc, off):
    rr = np.ascontiguousarray(rr, dtype=np.int64)
    cc = np.ascontiguousarray(cc, dtype=np.int64)
    old = np.zeros(len(rr)), np.zeros(len(rr))
    new = np.full(len(rr), np.nan), np.full(len(rr), np.nan)  # every slot must be written
    old_ring_sums_at(q, rr, cc, off, *old)
    ring_kernels.ring_sums_at(q, rr, cc, off, *new)
    return old, new


@pytest.mark.parametrize("H,W,d,eps,share,order", [
    (40, 50, 7.3, 0.1, 0.3, "sorted"), (40, 50, 7.3, 0.1, 1.0, "sorted"), (60, 45, 20.0, 0.6, 0.15, "sorted"),
    (30, 30, 5.0, 0.3, 0.4, "shuffled"), (25, 31, 0.0, 0.0, 0.5, "sorted"), (25, 31, 60.0, 0.1, 0.5, "sorted"),
    (25, 31, 35.0, 0.2, 0.7, "sorted"),  # a ring larger than the map: most offsets leave it
    (1, 50, 3.0, 0.2, 0.6, "sorted"), (50, 1, 3.0, 0.2, 0.6, "sorted"), (7, 5, 2.0, 0.5, 1.0, "sorted"),
    (9, 8, 3.0, 0.5, 1.0, "sorted"), (33, 9, 4.1, 0.3, 0.5, "sorted"),  # narrower than / as wide as a chunk
    (12, 12, 3.0, 0.5, 0.0, "sorted"), (200, 170, 61.7, 0.1, 0.2, "sorted")])
def test_chunked_ring_sums_are_bitwise_the_run_kernel(H, W, d, eps, share, order):
    rng = np.random.default_rng(int(H * W + 10 * d))
    q = rng.random((H, W)) ** 3
    q /= q.sum()
    flat = np.flatnonzero(rng.random(H * W) < share)  # runs, gaps and every edge of the map
    if order == "shuffled":
        rng.shuffle(flat)
    rr, cc = np.divmod(flat, W)
    off = _sorted_offsets(d, eps, H, W)
    (w_old, n_old), (w_new, n_new) = _old_and_new(q, rr, cc, off)
    np.testing.assert_array_equal(w_new, w_old)
    np.testing.assert_array_equal(n_new, n_old)
    w_api, n_api = ring_sums_at(q, rr, cc, d, eps)
    np.testing.assert_array_equal(w_api, w_old)
    np.testing.assert_array_equal(n_api, n_old)


def test_chunked_ring_sums_on_the_edge_columns_and_repeated_tiles():
    """Tiles in the last columns (the chunk moved left), the same tile twice, one tile per row."""
    rng = np.random.default_rng(3)
    H, W = 30, 40
    q = rng.random((H, W))
    q /= q.sum()
    rr = np.array([0, 0, 0, 5, 5, 5, 5, 29, 29, 17, 17, 3], dtype=np.int64)
    cc = np.array([39, 38, 0, 33, 34, 39, 39, 39, 0, 20, 20, 7], dtype=np.int64)
    for d, eps in ((3.0, 0.5), (12.2, 0.4), (38.0, 1.0)):
        off = _sorted_offsets(d, eps, H, W)
        (w_old, n_old), (w_new, n_new) = _old_and_new(q, rr, cc, off)
        np.testing.assert_array_equal(w_new, w_old)
        np.testing.assert_array_equal(n_new, n_old)


def test_chunked_ring_sums_keep_nan_and_need_offsets_by_row():
    rng = np.random.default_rng(4)
    q = rng.random((20, 20))
    q[10, 10] = np.nan
    rr, cc = np.divmod(np.arange(400, dtype=np.int64), 20)
    off = _sorted_offsets(4.0, 0.3, 20, 20)
    (w_old, n_old), (w_new, n_new) = _old_and_new(q, rr, cc, off)
    np.testing.assert_array_equal(w_new, w_old)  # NaN where the ring reaches (10, 10), and there only
    assert np.isnan(w_new).sum() == np.isnan(w_old).sum() > 0
    empty = np.zeros((0, 2), dtype=np.int64)
    (w_old, n_old), (w_new, n_new) = _old_and_new(q, rr, cc, empty)
    assert not w_new.any() and not n_new.any()
    with pytest.raises(ValueError, match="sorted by row offset"):
        ring_kernels.ring_sums_at(q, rr, cc, off[::-1].copy(), np.zeros(400), np.zeros(400))


def test_chunked_ring_sums_do_not_depend_on_the_thread_count():
    rng = np.random.default_rng(9)
    H, W = 300, 260
    q = rng.random((H, W))
    q /= q.sum()
    flat = np.flatnonzero(rng.random(H * W) < 0.3)
    rr, cc = np.divmod(flat, W)
    off = _sorted_offsets(40.3, 0.5, H, W)
    threads = numba.get_num_threads()
    one = np.zeros(len(flat)), np.zeros(len(flat))
    try:
        numba.set_num_threads(1)
        ring_kernels.ring_sums_at(q, rr, cc, off, *one)
    finally:
        numba.set_num_threads(threads)
    (w_old, n_old), (w_new, n_new) = _old_and_new(q, rr, cc, off)
    np.testing.assert_array_equal(one[0], w_new)
    np.testing.assert_array_equal(one[1], n_new)
    np.testing.assert_array_equal(w_new, w_old)
