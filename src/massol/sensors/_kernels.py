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

    Heading-major on grids padded by ``pad`` tiles (the largest offset) that
    hold the neutral factor: each slot's map is copied once into its padded
    grid, and each (slot, heading) term is then one contiguous run over the
    padded rows (the padding columns of the sum are computed and dropped),
    which vectorizes; flat unsigned indices (no negative-index checks).
    """
    S, H, W, Dm = maps.shape
    B, n = index.shape
    D = out.shape[3]
    J = offsets.shape[1]
    pad = 0
    for h in range(D):
        for j in range(J):
            pad = max(pad, abs(offsets[h, j, 0]), abs(offsets[h, j, 1]))
    Wq = W + 2 * pad
    Q = (H + 2 * pad) * Wq  # one padded grid
    run = (H - 1) * Wq + W  # from the first tile of the map to the last, in padded rows
    flat = maps.ravel()
    res = out.ravel()
    grid = np.zeros(Dm * Q)  # one slot's map per heading channel, padded
    acc = np.empty(D * run)  # the sum per heading, in padded rows
    shift = np.empty((D, J), np.int64)  # where slot j's run starts for heading h, from the grid's first map tile
    for h in range(D):
        for j in range(J):
            shift[h, j] = offsets[h, j, 0] * Wq + offsets[h, j, 1]
    first = pad * Wq + pad
    for b in range(B):
        for j in range(n):
            if j > 0 and not seen[b, j]:
                continue
            sj = index[b, j]
            if j > 0:
                grid[:] = log_neutral[b, j]  # off the map: the neutral factor
            for k in range(Dm):
                g0 = k * Q + first
                for r in range(H):
                    src = ((sj * H + r) * W) * Dm + k
                    g = g0 + r * Wq
                    for c in range(W):
                        grid[np.uint64(g + c)] = flat[np.uint64(src + c * Dm)]
            for h in range(D):
                k = h if Dm > 1 else 0
                a0 = h * run
                if j == 0:
                    g0 = k * Q + first
                    for t in range(run):
                        acc[np.uint64(a0 + t)] = grid[np.uint64(g0 + t)]
                else:
                    g0 = k * Q + first + shift[h, j - 1]
                    for t in range(run):
                        acc[np.uint64(a0 + t)] += grid[np.uint64(g0 + t)]
        o = b * H * W * D
        if D == 8:  # a tile's eight headings at once (the general loop does not unroll)
            for r in range(H):
                for c in range(W):
                    i = o + (r * W + c) * 8
                    t = r * Wq + c
                    res[i], res[i + 1], res[i + 2], res[i + 3] = acc[t], acc[run + t], acc[2 * run + t], acc[3 * run + t]
                    res[i + 4], res[i + 5] = acc[4 * run + t], acc[5 * run + t]
                    res[i + 6], res[i + 7] = acc[6 * run + t], acc[7 * run + t]
        else:
            for r in range(H):
                for c in range(W):
                    for h in range(D):
                        res[np.uint64(o + (r * W + c) * D + h)] = acc[np.uint64(h * run + r * Wq + c)]
