"""Compiled kernel of the set sensor's likelihood map (eqs. 3.3, 4.2, section 5.8); numpy and numba only.

:func:`set_log_likelihood` is the loop form of what
:meth:`massol.sensors.sets.SetSensor.log_likelihood` did with numpy (gather
each observation's ``log P(z_j | tile)`` map from the sensor's table, then
:func:`massol.sensors.adjacent.combine_log_observations`): the same
additions in the same order, so the same numbers, in one pass over the
states and without the ``(n, H, W)`` gathered and padded maps.  The numpy
route is the reference in ``tests/test_sets_kernel.py``.  Serial (sweeps call it).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def set_log_likelihood(table: np.ndarray, table_of: np.ndarray, labels: np.ndarray, seen: np.ndarray,
                       log_neutral: np.ndarray, offsets: np.ndarray, out: np.ndarray) -> None:
    """``log P(z | x)`` of an own-tile plus adjacent-tile set observation at every state.

    ``table`` ``(T, M, H, W)`` float64, ``log P(z = s | tile)`` of each
    distinct world (:func:`massol.sensors.sets.set_loglik_table`);
    ``table_of`` ``(B,)`` int64, the world of each batch entry; ``labels``
    ``(B, n)`` int64 the observed sets (own tile first, then the ``n - 1 = 3
    depth`` adjacent tiles; negative where unseen); ``seen`` ``(B, n)`` bool;
    ``log_neutral`` ``(B, n)`` the factor of a hypothesis whose predicted tile
    is off the map; ``offsets`` ``(D, n - 1, 2)`` int64 the adjacent tiles'
    offsets per heading (:func:`massol.sensors.adjacent.adjacent_offsets`).
    Writes ``out`` ``(B, H, W, D)``: the own tile's term (label clipped at 0,
    as the numpy route gathers it), plus, in order ``j = 1 .. n - 1``, each
    seen adjacent tile's term at ``(r, c) + offsets[h, j - 1]`` or its neutral
    factor off the map.
    """
    B, n = labels.shape
    H, W = table.shape[2], table.shape[3]
    D = out.shape[3]
    M = table.shape[1]
    # Flat arrays indexed by unsigned integers (no negative-index checks, so the row loops vectorize).
    flat = table.ravel()
    res = out.ravel()
    acc = np.empty(D * W)  # one map row of every heading, heading-major, so each term is a contiguous add
    for b in range(B):
        t = table_of[b]
        own_base = ((t * M + max(labels[b, 0], 0)) * H) * W
        for r in range(H):
            row = own_base + r * W
            for h in range(D):
                for c in range(W):
                    acc[np.uint64(h * W + c)] = flat[np.uint64(row + c)]
            for j in range(1, n):
                if not seen[b, j]:
                    continue
                lab_base = ((t * M + labels[b, j]) * H) * W
                neutral = log_neutral[b, j]
                for h in range(D):
                    a0 = h * W
                    rr = r + offsets[h, j - 1, 0]
                    dc = offsets[h, j - 1, 1]
                    if rr < 0 or rr >= H:
                        for c in range(W):
                            acc[np.uint64(a0 + c)] += neutral
                        continue
                    lo = min(max(-dc, 0), W)  # columns whose tile c + dc is on the map: [lo, hi)
                    hi = max(min(W - dc, W), lo)
                    for c in range(lo):
                        acc[np.uint64(a0 + c)] += neutral
                    src = lab_base + rr * W + dc
                    for c in range(lo, hi):
                        acc[np.uint64(a0 + c)] += flat[np.uint64(src + c)]
                    for c in range(hi, W):
                        acc[np.uint64(a0 + c)] += neutral
            o = ((b * H + r) * W) * D
            for c in range(W):
                for h in range(D):
                    res[np.uint64(o + c * D + h)] = acc[np.uint64(h * W + c)]
