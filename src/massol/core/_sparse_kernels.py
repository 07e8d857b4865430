"""Compiled kernels of the sparse belief (:mod:`massol.core.sparse`); numpy and numba only.

Each kernel is the loop form of a numpy computation it replaced; the old
numpy code lives on in ``tests/test_sparse.py`` as the reference.
"""

from __future__ import annotations

import numba
import numpy as np


# The prediction's workspace marks which blocks of TOUCHED_BLOCK consecutive states it reached, so that
# reached_states reads only those blocks of the map-sized arrays.
TOUCHED_SHIFT = 6
TOUCHED_BLOCK = 1 << TOUCHED_SHIFT


@numba.njit(cache=True, nogil=True)
def scatter_predict(index: np.ndarray, mass: np.ndarray, rows: int, cols: int, headings: int,
                    offsets: np.ndarray, new_heading: np.ndarray, odometry: np.ndarray, use_odometry: bool,
                    total: np.ndarray, reached: np.ndarray, touched: np.ndarray) -> None:
    """Eq. 3.7 (with odometry, section 5.6) as a scatter of each kept state's mass along its legal moves.

    ``index`` ``(n,)`` int64 flat states ``(row * W + col) * D + heading``
    (sorted: the states of a tile are consecutive; any order is correct),
    ``mass`` ``(n,)``; ``offsets`` ``(M, D, 2)`` int64 tile offset and
    ``new_heading`` ``(M, D)`` int64 of move ``m`` from heading ``h``;
    ``odometry`` ``(M,)`` ``P(m_obs | m)`` (read only with ``use_odometry``).
    Adds ``mass(x) T(x + m | x)`` into ``total`` ``(H W D,)`` (zeros on entry)
    in the order states then moves, sets ``reached`` ``(H W D,)`` uint8 at
    every legal destination and ``touched`` ``(ceil(H W D / TOUCHED_BLOCK),)``
    uint8 at its block.  ``T(x + m | x) = P(m_obs | m) / s(x)`` over the
    legal moves, ``s(x) = sum_m P(m_obs | m) [m legal at x]``, and ``1 /
    (legal moves)`` without odometry or where ``s(x) = 0``.
    """
    M = offsets.shape[0]
    dest = np.empty(M, dtype=np.int64)
    legal = np.empty(M, dtype=np.bool_)
    # Away from the map's edge every move is legal: one flat step per (heading, move) and one weight per move.
    reach = 0
    for m in range(M):
        for h in range(headings):
            reach = max(reach, abs(offsets[m, h, 0]), abs(offsets[m, h, 1]))
    step = np.empty((headings, M), dtype=np.int64)
    for m in range(M):
        for h in range(headings):
            step[h, m] = (offsets[m, h, 0] * cols + offsets[m, h, 1]) * headings + new_heading[m, h] - h
    s_all = 0.0
    for m in range(M):
        s_all += odometry[m] if use_odometry else 0.0
    inner = np.empty(M)
    for m in range(M):
        inner[m] = 1.0 / M if ((not use_odometry) or s_all <= 0.0) else odometry[m] / s_all
    tile_start = 0
    tile_end = 0  # the states tile_start .. tile_end - 1 are the current tile's (none yet)
    r = c = 0
    interior = False
    for i in range(index.shape[0]):
        x = index[i]
        if x < tile_start or x >= tile_end:  # a new tile: one division per tile, not per state
            tile = x // headings
            tile_start = tile * headings
            tile_end = tile_start + headings
            r = tile // cols
            c = tile - r * cols
            interior = reach <= r < rows - reach and reach <= c < cols - reach
        h = np.uint64(x - tile_start)
        if interior:
            for m in range(M):
                y = np.uint64(x + step[h, m])  # unsigned: no negative-index wraparound tests
                total[y] += mass[i] * inner[m]
                reached[y] = 1
                touched[y >> np.uint64(TOUCHED_SHIFT)] = 1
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
                touched[dest[m] >> TOUCHED_SHIFT] = 1


@numba.njit(cache=True, nogil=True)
def reached_states(total: np.ndarray, reached: np.ndarray, touched: np.ndarray):
    """``(index, mass)`` of the states marked in ``reached`` (ascending), their
    ``total``, and the sum of those masses: the prediction's sparse result.
    Only the blocks marked in ``touched`` are read (the others hold no
    reached state).  Each entry read is set back to zero in all three arrays,
    so that they are all zeros again for the next :func:`scatter_predict` (a
    reused workspace)."""
    size = reached.shape[0]
    n = 0
    for blk in range(touched.shape[0]):
        if touched[blk]:
            for y in range(blk * TOUCHED_BLOCK, min(size, (blk + 1) * TOUCHED_BLOCK)):
                n += reached[y]
    index = np.empty(n, dtype=np.int64)
    mass = np.empty(n)
    j = 0
    s = 0.0
    for blk in range(touched.shape[0]):
        if not touched[blk]:
            continue
        touched[blk] = 0
        for y in range(blk * TOUCHED_BLOCK, min(size, (blk + 1) * TOUCHED_BLOCK)):
            if reached[y]:
                index[j] = y
                mass[j] = total[y]
                s += total[y]
                total[y] = 0.0
                reached[y] = 0
                j += 1
    return index, mass, s

# Bits of a positive float64 kept as its bin key in truncation: the exponent and the top 4 mantissa bits,
# 16 bins per octave.  The key is monotone in the value, so a lighter bin holds only lighter states; every
# mass in (0, 1) has a key below _N_KEYS (the key of 1.0), so one fixed table of bins serves every call.
_KEY_SHIFT = 48
_N_KEYS = 0x3FF0 + 1


@numba.njit(cache=True, nogil=True)
def truncation(index: np.ndarray, mass: np.ndarray, delta: float):
    """Drop the smallest states whose total mass is at most ``delta`` and the states of mass zero:
    ``(index, mass)`` of the others (mass not renormalised) and the total mass of the dropped ones,
    summed in index order.

    ``index`` ``(n,)`` int64, ``mass`` ``(n,)`` float64 >= 0, ``delta`` in
    ``[0, 1)``.  The states dropped for ``delta`` are those a stable sort by
    mass would drop while the running total stays within ``delta``, found
    in O(n) but for one bin's sort: only states of mass in ``(0, delta]``
    can go; they are binned by the top bits of their float64 pattern (16
    bins per octave, monotone in the mass); the bins whose cumulative mass
    fits go whole, and only the bin where the budget runs out is sorted
    (stably) and cut along its running total.  Equal to the global stable
    sort's decision up to round-off in the running totals.  Three passes:
    the bins' masses and sizes (and how many masses are positive), the
    whole bins' total and the edge bin's states, then the kept states
    written once.
    """
    n = mass.shape[0]
    if not 0.0 <= delta < 1.0:
        raise ValueError("truncation needs 0 <= delta < 1")
    bits = mass.view(np.int64)
    per_bin = np.zeros(_N_KEYS)
    size = np.zeros(_N_KEYS, dtype=np.int64)
    total = 0.0
    n_pos = 0
    n_cand = 0
    for i in range(n):
        m = mass[i]
        n_pos += m > 0.0
        if m > 0.0 and m <= delta:
            total += m
            k = bits[i] >> _KEY_SHIFT
            per_bin[k] += m
            size[k] += 1
            n_cand += 1
    # the candidates (0 < m <= delta) of key below `edge` go, and those of the edge bin's states `inside`
    # (in index order) marked in `cut_off`
    edge = 0
    inside = np.empty(0, dtype=np.int64)
    cut_off = np.zeros(0, dtype=np.bool_)
    n_drop = 0
    if n_cand > 0 and total <= delta:
        edge = _N_KEYS
        n_drop = n_cand
    elif n_cand > 0:
        below = 0.0
        while edge < _N_KEYS and below + per_bin[edge] <= delta:
            below += per_bin[edge]
            edge += 1
        whole = 0.0
        inside = np.empty(size[edge] if edge < _N_KEYS else 0, dtype=np.int64)
        j = 0
        for i in range(n):
            m = mass[i]
            if m > 0.0 and m <= delta:
                b = bits[i] >> _KEY_SHIFT
                if b < edge:
                    whole += m
                    n_drop += 1
                elif b == edge:
                    inside[j] = i
                    j += 1
        budget = delta - whole
        cut_off = np.zeros(j, dtype=np.bool_)
        if budget > 0.0 and j > 0:
            order = np.argsort(mass[inside], kind="mergesort")  # stable: ties in index order
            running = 0.0
            for t in order:
                running += mass[inside[t]]
                if running > budget:
                    break
                cut_off[t] = True
                n_drop += 1
    kept = n_pos - n_drop
    out_index = np.empty(kept, dtype=np.int64)
    out_mass = np.empty(kept)
    dropped = 0.0
    j = 0
    p = 0
    for i in range(n):
        m = mass[i]
        go = False
        if m > 0.0 and m <= delta:
            b = bits[i] >> _KEY_SHIFT
            if b < edge:
                go = True
            elif b == edge:  # the edge bin's states come in index order, as in `inside`
                go = cut_off[p]
                p += 1
        if m > 0.0 and not go:
            out_index[j] = index[i]
            out_mass[j] = m
            j += 1
        else:
            dropped += m
    return out_index, out_mass, dropped


@numba.njit(cache=True, nogil=True)
def sorted_groups(values: np.ndarray, weights: np.ndarray, divisor: int):
    """Groups of a sorted ``(n,)`` int64 ``values // divisor``: ``(keys, inverse,
    sums)``, the distinct keys ascending ``(g,)``, each value's group
    ``(n,)`` and the sum of ``weights`` ``(n,)`` per group ``(g,)`` (in order),
    in one pass (``np.unique(values // divisor, return_inverse=True)`` and a
    ``bincount``; on unsorted input, the runs of equal keys).  ``divisor`` > 0;
    one division per group, not per value."""
    n = values.shape[0]
    keys = np.empty(n, dtype=np.int64)
    inverse = np.empty(n, dtype=np.int64)
    sums = np.empty(n)
    g = -1
    last = 0
    lo = 0
    hi = 0  # the values lo .. hi - 1 have the key `last` (none yet)
    for i in range(n):
        v = values[i]
        if v < lo or v >= hi:
            k = v // divisor
            lo = k * divisor
            hi = lo + divisor
            if g < 0 or k != last:
                g += 1
                keys[g] = k
                sums[g] = 0.0
                last = k
        inverse[i] = g
        sums[g] += weights[i]
    return keys[:g + 1].copy(), inverse, sums[:g + 1].copy()
