"""Compiled kernels of the sparse belief (:mod:`massol.core.sparse`); numpy and numba only.

Each kernel is the loop form of a numpy computation it replaced; the old
numpy code lives on in ``tests/test_sparse.py`` as the reference.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def scatter_predict(index: np.ndarray, mass: np.ndarray, rows: int, cols: int, headings: int,
                    offsets: np.ndarray, new_heading: np.ndarray, odometry: np.ndarray, use_odometry: bool,
                    total: np.ndarray, reached: np.ndarray) -> None:
    """Eq. 3.7 (with odometry, section 5.6) as a scatter of each kept state's mass along its legal moves.

    ``index`` ``(n,)`` int64 flat states ``(row * W + col) * D + heading``,
    ``mass`` ``(n,)``; ``offsets`` ``(M, D, 2)`` int64 tile offset and
    ``new_heading`` ``(M, D)`` int64 of move ``m`` from heading ``h``;
    ``odometry`` ``(M,)`` ``P(m_obs | m)`` (read only with ``use_odometry``).
    Adds ``mass(x) T(x + m | x)`` into ``total`` ``(H W D,)`` (zeros on entry)
    in the order states then moves, and sets ``reached`` ``(H W D,)`` uint8 at
    every legal destination.  ``T(x + m | x) = P(m_obs | m) / s(x)`` over the
    legal moves, ``s(x) = sum_m P(m_obs | m) [m legal at x]``, and ``1 /
    (legal moves)`` without odometry or where ``s(x) = 0``.
    """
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


@numba.njit(cache=True, nogil=True)
def reached_states(total: np.ndarray, reached: np.ndarray):
    """``(index, mass)`` of the states marked in ``reached`` (ascending), their
    ``total``, and the sum of those masses: the prediction's sparse result.
    Each entry read is set back to zero in both arrays, so that they are all
    zeros again for the next :func:`scatter_predict` (a reused workspace)."""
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

# Bits of a positive float64 kept as its bin key in smallest_within: the exponent and the top 4 mantissa bits,
# 16 bins per octave.  The key is monotone in the value, so a lighter bin holds only lighter states.
_KEY_SHIFT = 48


@numba.njit(cache=True, nogil=True)
def smallest_within(mass: np.ndarray, delta: float) -> np.ndarray:
    """``(n,)`` bool: the smallest states whose total mass is at most ``delta``
    (the states a stable sort by mass would drop while the running total stays
    within ``delta``), in O(n) but for one bin's sort.

    ``mass`` ``(n,)`` float64 >= 0 (zeros are never marked).  Only states of
    mass in ``(0, delta]`` can go: they are binned by the top bits of their
    float64 pattern (16 bins per octave, monotone in the mass); the bins
    whose cumulative mass fits go whole, and only the bin where the budget
    runs out is sorted (stably) and cut along its running total.  Equal to
    the global stable sort's decision up to round-off in the running totals.
    """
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
            k = bits[i] >> _KEY_SHIFT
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
            per_bin[(bits[i] >> _KEY_SHIFT) - k_min] += m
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
            b = (bits[i] >> _KEY_SHIFT) - k_min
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
        if m > 0.0 and m <= delta and (bits[i] >> _KEY_SHIFT) - k_min == edge:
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


@numba.njit(cache=True, nogil=True)
def compact(index: np.ndarray, mass: np.ndarray, drop: np.ndarray):
    """The states with ``mass > 0`` and not ``drop``: ``(index, mass)`` of them
    (mass not renormalised) and the total mass of the others."""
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


@numba.njit(cache=True, nogil=True)
def sorted_groups(values: np.ndarray, weights: np.ndarray, divisor: int):
    """Groups of a sorted ``(n,)`` int64 ``values // divisor``: ``(keys, inverse,
    sums)``, the distinct keys ascending ``(g,)``, each value's group
    ``(n,)`` and the sum of ``weights`` ``(n,)`` per group ``(g,)`` (in order),
    in one pass (``np.unique(values // divisor, return_inverse=True)`` and a
    ``bincount``)."""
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
