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

from hypothesis import given, settings
from hypothesis import strategies as st

from massol.agent import sparse as sparse_step
from massol.cooperation import _sparse_kernels as ring_kernels
from massol.cooperation.rings import ring_offsets, ring_sums_at
from massol.core import _sparse_kernels as core_kernels
from massol.core import motion, sparse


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


# ---- frozen reference: core/_sparse_kernels.py at 9e6b1f8 (a division per state, the whole map read back,
# four passes of truncation over bins spanning the masses present) ----

_OLD_KEY_SHIFT = 48


@numba.njit(nogil=True)
def old_scatter_predict(index, mass, rows, cols, headings,
                    offsets, new_heading, odometry, use_odometry,
                    total, reached):
    M = offsets.shape[0]
    dest = np.empty(M, dtype=np.int64)
    legal = np.empty(M, dtype=np.bool_)
    # Away from the map's edge every move is legal: one flat step per (move, heading) and one weight per move.
    reach = 0
    for m in range(M):
        for h in range(headings):
            reach = max(reach, abs(offsets[m, h, 0]), abs(offsets[m, h, 1]))
    step = np.empty((M, headings), dtype=np.int64)
    for m in range(M):
        for h in range(headings):
            step[m, h] = (offsets[m, h, 0] * cols + offsets[m, h, 1]) * headings + new_heading[m, h] - h
    s_all = 0.0
    for m in range(M):
        s_all += odometry[m] if use_odometry else 0.0
    inner = np.empty(M)
    for m in range(M):
        inner[m] = 1.0 / M if ((not use_odometry) or s_all <= 0.0) else odometry[m] / s_all
    last_tile = -1
    r = c = 0
    interior = False
    for i in range(index.shape[0]):
        x = index[i]
        tile = x // headings
        h = x - tile * headings
        if tile != last_tile:  # a tile's states are consecutive in a sorted index: divide once per tile
            r = tile // cols
            c = tile - r * cols
            last_tile = tile
            interior = reach <= r < rows - reach and reach <= c < cols - reach
        if interior:
            for m in range(M):
                y = x + step[m, h]
                total[y] += mass[i] * inner[m]
                reached[y] = 1
            continue
        count = 0
        s = 0.0
        for m in range(M):
            r2 = r + offsets[m, h, 0]
            c2 = c + offsets[m, h, 1]
            ok = (r2 >= 0) and (r2 < rows) and (c2 >= 0) and (c2 < cols)
            legal[m] = ok
            if ok:
                count += 1
                dest[m] = (r2 * cols + c2) * headings + new_heading[m, h]
                if use_odometry:
                    s += odometry[m]
        if count == 0:
            continue
        uniform = (not use_odometry) or s <= 0.0
        for m in range(M):
            if legal[m]:
                weight = 1.0 / count if uniform else odometry[m] / s
                total[dest[m]] += mass[i] * weight
                reached[dest[m]] = 1


@numba.njit(nogil=True)
def old_reached_states(total, reached):
    n = 0
    for y in range(reached.shape[0]):
        if reached[y]:
            n += 1
    index = np.empty(n, dtype=np.int64)
    mass = np.empty(n)
    j = 0
    s = 0.0
    for y in range(reached.shape[0]):
        if reached[y]:
            index[j] = y
            mass[j] = total[y]
            s += total[y]
            total[y] = 0.0
            reached[y] = 0
            j += 1
    return index, mass, s


@numba.njit(nogil=True)
def old_smallest_within(mass, delta):
    n = mass.shape[0]
    drop = np.zeros(n, dtype=np.bool_)
    bits = mass.view(np.int64)
    total = 0.0
    k_min = np.int64(1) << 62
    k_max = np.int64(-1)
    for i in range(n):
        m = mass[i]
        if m > 0.0 and m <= delta:
            total += m
            k = bits[i] >> _OLD_KEY_SHIFT
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    if k_max < 0:
        return drop
    if total <= delta:
        for i in range(n):
            drop[i] = mass[i] > 0.0 and mass[i] <= delta
        return drop
    per_bin = np.zeros(k_max - k_min + 1)
    for i in range(n):
        m = mass[i]
        if m > 0.0 and m <= delta:
            per_bin[(bits[i] >> _OLD_KEY_SHIFT) - k_min] += m
    below = 0.0  # mass of the bins lighter than bin `edge`
    edge = 0
    while edge < per_bin.shape[0] and below + per_bin[edge] <= delta:
        below += per_bin[edge]
        edge += 1
    whole = 0.0
    n_edge = 0
    for i in range(n):
        m = mass[i]
        if m > 0.0 and m <= delta:
            b = (bits[i] >> _OLD_KEY_SHIFT) - k_min
            if b < edge:
                drop[i] = True
                whole += m
            elif b == edge:
                n_edge += 1
    budget = delta - whole
    if budget <= 0.0 or n_edge == 0:
        return drop
    inside = np.empty(n_edge, dtype=np.int64)
    j = 0
    for i in range(n):
        m = mass[i]
        if m > 0.0 and m <= delta and (bits[i] >> _OLD_KEY_SHIFT) - k_min == edge:
            inside[j] = i
            j += 1
    order = inside[np.argsort(mass[inside], kind="mergesort")]
    running = 0.0
    for i in order:
        running += mass[i]
        if running > budget:
            break
        drop[i] = True
    return drop


@numba.njit(nogil=True)
def old_sorted_groups(values, weights, divisor):
    n = values.shape[0]
    keys = np.empty(n, dtype=np.int64)
    inverse = np.empty(n, dtype=np.int64)
    sums = np.empty(n)
    g = -1
    last = 0
    for i in range(n):
        k = values[i] // divisor
        if g < 0 or k != last:
            g += 1
            keys[g] = k
            sums[g] = 0.0
            last = k
        inverse[i] = g
        sums[g] += weights[i]
    return keys[:g + 1].copy(), inverse, sums[:g + 1].copy()


@numba.njit(nogil=True)
def old_compact(index, mass, drop):
    n = index.shape[0]
    kept = 0
    for i in range(n):
        if mass[i] > 0.0 and not drop[i]:
            kept += 1
    out_index = np.empty(kept, dtype=np.int64)
    out_mass = np.empty(kept)
    dropped = 0.0
    j = 0
    for i in range(n):
        if mass[i] > 0.0 and not drop[i]:
            out_index[j] = index[i]
            out_mass[j] = mass[i]
            j += 1
        else:
            dropped += mass[i]
    return out_index, out_mass, dropped


def old_truncation(index, mass, delta):
    """truncate's kernels at 9e6b1f8: the marks of smallest_within (none for delta 0), then compact."""
    drop = old_smallest_within(mass, delta) if delta > 0 else np.zeros(len(mass), dtype=bool)
    return old_compact(index, mass, drop)


def _assert_same_truncation(index, mass, delta):
    got, want = core_kernels.truncation(index, mass, delta), old_truncation(index, mass, delta)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[2], want[2])  # the same float (NaN where a NaN mass is dropped)


def _workspace(size):
    return (np.zeros(size), np.zeros(size, dtype=np.uint8),
            np.zeros(-(-size // core_kernels.TOUCHED_BLOCK), dtype=np.uint8))


def _random_states(rng, size, n, order="sorted"):
    index = rng.choice(size, size=min(n, size), replace=False)
    index = np.sort(index) if order == "sorted" else index
    mass = rng.random(len(index)) ** 3
    mass[rng.random(len(index)) < 0.05] = 0.0  # states of mass zero still reach their moves
    return index.astype(np.int64), mass / max(mass.sum(), 1e-300)


@pytest.mark.parametrize("H,W,kind,odometry,n,order", [
    (30, 40, "nonholonomic", 0.8, 2000, "sorted"), (30, 40, "nonholonomic", None, 9600, "sorted"),
    (30, 40, "nonholonomic", 0.0, 500, "sorted"),  # odometry all zero: uniform over the legal moves
    (17, 9, "free", None, 100, "sorted"), (17, 9, "free", 0.9, 153, "sorted"),
    (1, 12, "nonholonomic", 0.9, 60, "sorted"), (12, 1, "nonholonomic", 0.9, 60, "sorted"),
    (3, 3, "nonholonomic", 0.7, 72, "sorted"), (25, 26, "nonholonomic", 0.9, 800, "shuffled"),
    (25, 26, "nonholonomic", 0.9, 0, "sorted")])
def test_prediction_scatter_and_read_back_are_bitwise_the_old_kernels(H, W, kind, odometry, n, order):
    rng = np.random.default_rng(H * W + n)
    model = motion.MotionModel(H, W, kind)
    D = model.headings
    off, new_h = sparse._move_tables(model)
    index, mass = _random_states(rng, H * W * D, n, order)
    for reported in range(model.n_moves):
        odo = np.ones(model.n_moves) if odometry is None else (
            np.zeros(model.n_moves) if odometry == 0.0 else motion.odometry_likelihood(reported, model.n_moves, odometry))
        total, reached = np.zeros(H * W * D), np.zeros(H * W * D, dtype=np.uint8)
        old_scatter_predict(index, mass, H, W, D, off, new_h, odo, odometry is not None, total, reached)
        want = old_reached_states(total, reached)
        total, reached, touched = _workspace(H * W * D)
        core_kernels.scatter_predict(index, mass, H, W, D, off, new_h, odo, odometry is not None, total, reached,
                                     touched)
        assert touched.sum() == len(np.unique(np.flatnonzero(reached) // core_kernels.TOUCHED_BLOCK))
        got = core_kernels.reached_states(total, reached, touched)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        assert got[2] == want[2]
        assert not total.any() and not reached.any() and not touched.any()  # the workspace is clean again


def test_read_back_of_the_last_partial_block_and_an_empty_workspace():
    size = 3 * core_kernels.TOUCHED_BLOCK + 5  # the last block is short
    total, reached, touched = _workspace(size)
    got = core_kernels.reached_states(total, reached, touched)
    assert len(got[0]) == len(got[1]) == 0 and got[2] == 0.0
    for y, m in ((0, 0.25), (size - 1, 0.5), (size - 3, 0.0), (core_kernels.TOUCHED_BLOCK, 0.25)):
        total[y], reached[y] = m, 1
        touched[y // core_kernels.TOUCHED_BLOCK] = 1
    want = old_reached_states(total.copy(), reached.copy())
    got = core_kernels.reached_states(total, reached, touched)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[0], [0, core_kernels.TOUCHED_BLOCK, size - 3, size - 1])
    assert got[2] == want[2] == 1.0 and not total.any() and not reached.any() and not touched.any()


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 3000), spread=st.floats(0.5, 60.0),
       ties=st.booleans(), delta=st.sampled_from([0.0, 1e-300, 1e-12, 1e-9, 1e-6, 1e-3, 0.05, 0.5, 0.999]))
def test_three_pass_truncation_is_bitwise_the_marks_then_compaction(seed, n, spread, ties, delta):
    rng = np.random.default_rng(seed)
    mass = 2.0 ** (-spread * rng.random(n))
    if ties:
        mass = np.round(mass * 64) / 64 + (mass < 1 / 128) / 128.0
    mass[rng.random(n) < 0.05] = 0.0
    if n and mass.sum() > 0:
        mass /= mass.sum()
    index = np.sort(rng.choice(10 * n + 1, n, replace=False)).astype(np.int64)
    _assert_same_truncation(index, mass, delta)


def test_three_pass_truncation_edge_cases():
    for mass, delta in ((np.array([1.0]), 0.5), (np.array([0.0, 0.0]), 0.1), (np.array([5e-324, 1.0]), 1e-300),
                        (np.array([0.3, 0.3, 0.4]), 0.3), (np.array([0.3, 0.3, 0.4]), 0.6), (np.array([]), 0.1),
                        (np.array([0.3, 0.3, 0.4]), 0.0), (np.array([np.nan, 0.2, 0.8]), 0.3),
                        (np.array([-0.1, 0.2, 0.9]), 0.3), (np.full(7, 1 / 7), 0.3), (np.full(7, 1 / 7), 0.999)):
        _assert_same_truncation(np.arange(len(mass), dtype=np.int64) * 3, mass, delta)
    for delta in (1.0, -1e-9):
        with pytest.raises(ValueError, match="delta < 1"):
            core_kernels.truncation(np.arange(2, dtype=np.int64), np.array([0.5, 0.5]), delta)


@given(values=st.lists(st.integers(-50, 400), max_size=300), divisor=st.sampled_from([1, 3, 8]),
       ordered=st.booleans())
def test_tile_groups_with_one_division_per_group_are_the_old_groups(values, divisor, ordered):
    v = np.array(values, dtype=np.int64)
    v = np.sort(v) if ordered else v  # unsorted: the runs of equal keys, as before
    weights = np.linspace(0.1, 1.0, len(v))
    for got, want in zip(core_kernels.sorted_groups(v, weights, divisor), old_sorted_groups(v, weights, divisor)):
        np.testing.assert_array_equal(got, want)


def test_update_with_delta_is_the_update_then_truncation():
    rng = np.random.default_rng(12)
    n = 4000
    index = np.sort(rng.choice(40 * 50 * 8, n, replace=False)).astype(np.int64)
    mass = rng.random(n) ** 6
    mass /= mass.sum()
    sb = sparse.SparseBelief(index, mass, (40, 50, 8), 1e-7)
    log_lik = np.log(rng.random(n)) * 8
    log_lik[rng.random(n) < 0.1] = -np.inf  # states the update zeroes
    weights = rng.random(n) ** 4
    weights[rng.random(n) < 0.1] = 0.0
    for delta in (0.0, 1e-9, 1e-4, 0.2):
        for fused, plain in ((sparse.update_log(sb, log_lik, 0.5, delta=delta), sparse.update_log(sb, log_lik, 0.5)),
                             (sparse.update_weights(sb, weights, delta=delta), sparse.update_weights(sb, weights))):
            want = sparse.truncate(plain.belief, delta)
            np.testing.assert_array_equal(fused.belief.index, want.index)
            np.testing.assert_array_equal(fused.belief.mass, want.mass)
            assert fused.belief.bound == want.bound and fused.log_evidence == plain.log_evidence
            assert fused.conflict == plain.conflict
    # a conflict: every kept state impossible, reset on the kept states, bound infinite, as before
    fused = sparse.update_log(sb, np.full(n, -np.inf), delta=1e-9)
    plain = sparse.update_log(sb, np.full(n, -np.inf))
    want = sparse.truncate(plain.belief, 1e-9)
    assert fused.conflict and plain.conflict and np.isinf(fused.belief.bound) and np.isinf(want.bound)
    np.testing.assert_array_equal(fused.belief.index, want.index)
    np.testing.assert_array_equal(fused.belief.mass, want.mass)


class _LogLikelihoodMap:
    """A sensor whose log-likelihood is a given (H, W, D) or (H, W, 1) map."""

    def __init__(self, log_lik):
        self.log_lik = log_lik

    def log_likelihood(self, observation, headings):
        return self.log_lik


@pytest.mark.parametrize("shape", [(40, 50, 8), (3, 5, 8), (1, 1, 8), (300, 300, 8), (37, 41, 1)])
def test_sense_likelihood_map_in_slices_is_bitwise_the_whole_map_exp(shape):
    """The likelihood map's exp(log L - top) in cached slices against the one subtraction and exp over the map
    (slices of any length, the last one short), and the update then truncation against the two calls."""
    rng = np.random.default_rng(int(np.prod(shape)))
    H, W, Dl = shape
    log_lik = np.log(rng.random(shape)) * 30 + 700.0  # far from zero: the shift matters
    log_lik.reshape(-1)[rng.random(log_lik.size) < 0.01] = -np.inf
    D = 8
    n = max(1, H * W * D // 3)
    index = np.sort(rng.choice(H * W * D, n, replace=False)).astype(np.int64)
    mass = rng.random(n) ** 4
    sb = sparse.SparseBelief(index, mass / mass.sum(), (H, W, D))
    got = sparse_step.sense(sb, _LogLikelihoodMap(log_lik), None, delta=1e-6)
    full = np.broadcast_to(log_lik, (H, W, D))
    top = float(full.max())
    want_lik = full - top
    np.exp(want_lik, out=want_lik)
    np.testing.assert_array_equal(got.likelihood, want_lik)
    want = sparse.truncate(sparse.update_log(sb, full.reshape(-1)[index], log_scale=top).belief, 1e-6)
    np.testing.assert_array_equal(got.belief.index, want.index)
    np.testing.assert_array_equal(got.belief.mass, want.mass)
    assert got.belief.bound == want.bound


def test_evidence_at_states_divides_per_tile_as_per_state():
    rng = np.random.default_rng(13)
    evidence = rng.random(500) * 7.3 + 0.1
    inverse = np.sort(rng.integers(0, 500, 4000))
    ev = sparse_step.TileEvidence(evidence, 7.41, inverse, np.ones(500) / 500)
    np.testing.assert_array_equal(ev.at_states(), evidence[inverse] / 7.41)


def test_tile_marginal_of_the_same_belief_is_computed_once_and_read_only():
    rng = np.random.default_rng(14)
    index = np.sort(rng.choice(9 * 11 * 8, 300, replace=False)).astype(np.int64)
    mass = rng.random(300)
    mass /= mass.sum()
    sb = sparse.SparseBelief(index, mass, (9, 11, 8))
    first = sparse.tile_marginal(sb)
    again = sparse.tile_marginal(sparse.SparseBelief(sb.index, sb.mass, sb.shape, 0.5))  # the same arrays
    assert all(a is b for a, b in zip(first, again))
    assert not any(a.flags.writeable for a in first)
    with pytest.raises(ValueError):
        first[2][0] = 1.0
    other = sparse.tile_marginal(sparse.SparseBelief(index.copy(), mass.copy(), sb.shape))  # equal, not the same
    assert not any(a is b for a, b in zip(first, other))
    want = old_sorted_groups(index, mass, 8)
    for got_first, got_other, w in zip(first, other, want):
        np.testing.assert_array_equal(got_first, w)
        np.testing.assert_array_equal(got_other, w)
    # another map shape over the same arrays is not the cached one
    wide = sparse.tile_marginal(sparse.SparseBelief(index, mass, (9, 11 * 2, 4)))
    np.testing.assert_array_equal(wide[0], np.unique(index // 4))
