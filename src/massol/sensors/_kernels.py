"""Compiled kernel of adjacent-tile sensing (section 5.8, figure 5-6).

Private to :mod:`massol.sensors`: :func:`massol.sensors.adjacent.combine_indexed`
calls it with contiguous arrays whose leading axes are flattened to one batch
axis ``B``; every sensor's adjacent-tile combination (the set sensor's, the
descriptor sensors', the flight's) is this one kernel.  Imports only numpy and numba; no ``parallel``.  Declared with its
signature, so it is compiled (or loaded from numba's cache) once, when this
module is imported.
"""

from __future__ import annotations

import numba
import numpy as np


def _in(dtype, ndim):
    """A C-contiguous input array type (read-only views accepted)."""
    return numba.types.Array(dtype, ndim, "C", readonly=True)


@numba.njit(numba.void(_in(numba.float64, 4), _in(numba.int64, 2), _in(numba.boolean, 2), _in(numba.float64, 2),
                       _in(numba.int64, 3), numba.types.Array(numba.float64, 4, "C")), cache=True, nogil=True)
def combine_adjacent(maps, index, seen, log_neutral, offsets, out):
    """Sum the own tile's and the adjacent tiles' log-likelihoods per state (figure 5-6).

    Parameters
    ----------
    maps : (S, H, W, Dm) float64, distinct ``log P(z | tile[, heading])``
        maps; ``Dm`` is 1 or ``D``.
    index : (B, n) int64, ``maps[index[b, j]]`` is observation ``j``'s map in
        batch entry ``b`` (``j = 0`` the own tile).  A sensor with a table of
        maps per symbol (the set sensor) passes its table and the observed
        symbols, so no ``(B, n, H, W)`` gathered copy is made; any other
        caller passes its maps flattened and ``index = arange(B * n)``.
    seen : (B, n) bool, False where observation ``j``'s tile was off the map
        (it adds nothing; the own tile's term is always added).
    log_neutral : (B, n) float64, the factor of a hypothesis whose predicted
        tile lies off the map.
    offsets : (D, 3 * depth, 2) int64, the tile offset (rows, columns) of
        adjacent observation ``j`` seen from heading ``h``; ``n <= 1 + 3 * depth``.
    out : (B, H, W, D) float64, written: ``out[b, r, c, h] = maps[index[b, 0], r, c, h]
        + sum_{j seen} maps[index[b, j], (r, c) + offsets[h, j - 1], h]``, the
        neutral factor where that tile is off the map; the additions in
        ``j`` order (so the same bits whichever way the maps are handed in).

    One map row of every heading at a time (heading-major), so each term is a
    contiguous add; flat unsigned indices (no negative-index checks), so the
    row loops vectorize.
    """
    S, H, W, Dm = maps.shape
    B, n = index.shape
    D = out.shape[3]
    flat = maps.ravel()
    res = out.ravel()
    acc = np.empty(D * W)
    for b in range(B):
        s0 = index[b, 0]
        for r in range(H):
            for h in range(D):
                k = h if Dm > 1 else 0
                base = ((s0 * H + r) * W) * Dm + k
                a0 = h * W
                for c in range(W):
                    acc[np.uint64(a0 + c)] = flat[np.uint64(base + c * Dm)]
            for j in range(1, n):
                if not seen[b, j]:
                    continue
                sj = index[b, j]
                neutral = log_neutral[b, j]
                for h in range(D):
                    k = h if Dm > 1 else 0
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
                    src = ((sj * H + rr) * W + dc) * Dm + k  # + c * Dm >= 0 for c >= lo
                    for c in range(lo, hi):
                        acc[np.uint64(a0 + c)] += flat[np.uint64(src + c * Dm)]
                    for c in range(hi, W):
                        acc[np.uint64(a0 + c)] += neutral
            o = ((b * H + r) * W) * D
            for c in range(W):
                for h in range(D):
                    res[np.uint64(o + c * D + h)] = acc[np.uint64(h * W + c)]
