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


BAND_VALUES = 32768  # a band's sums, all headings: 256 KB, in cache


@numba.njit(numba.void(_in(numba.float64, 4), _in(numba.int64, 2), _in(numba.boolean, 2), _in(numba.float64, 2),
                       _in(numba.int64, 3), numba.types.Array(numba.float64, 4, "C"), numba.boolean),
            cache=True, nogil=True)
def combine_adjacent(maps, index, seen, log_neutral, offsets, out, product=False):
    """Sum the own tile's and the adjacent tiles' log-likelihoods per state (figure 5-6),
    or (``product``) multiply their likelihoods.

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
    product : bool, the maps and the neutral factors are likelihoods on the
        linear scale: the terms are multiplied instead (in ``j`` order), and
        each batch element is then divided by its maximum (left as it is
        where that is zero), so ``out`` is the likelihood with maximum one
        that :func:`massol.core.filter.update` would form from the sum of
        the logarithms (``exp(sum - max sum)``), to round-off, without a
        logarithm and an exponential per state.

    Heading-major on grids padded by ``pad`` tiles (the largest offset) that
    hold the neutral factor, a band of rows at a time (the band's sums stay in
    cache: a 1000-column map is four rows a band): each slot's rows of the band
    (and ``pad`` more each side) are copied once into a padded grid, and each
    (slot, heading) term is then one contiguous run over the band's padded rows
    (the padding columns of the sum are computed and dropped), which
    vectorizes; flat unsigned indices (no negative-index checks).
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
    band = max(1, min(H, BAND_VALUES // (D * Wq)))  # rows a band
    Q = (band + 2 * pad) * Wq  # one padded grid of a band
    band_run = (band - 1) * Wq + W  # from a band's first tile to its last, in padded rows
    flat = maps.ravel()
    res = out.ravel()
    grid = np.zeros(Dm * Q)  # one slot's band per heading channel, padded
    acc = np.empty(D * band_run)  # the band's sum per heading, in padded rows
    shift = np.empty((D, J), np.int64)  # where slot j's run starts for heading h, from the grid's first band tile
    for h in range(D):
        for j in range(J):
            shift[h, j] = offsets[h, j, 0] * Wq + offsets[h, j, 1]
    first = pad * Wq + pad
    for b in range(B):
        o = b * H * W * D
        for r0 in range(0, H, band):
            rows = min(band, H - r0)
            run = (rows - 1) * Wq + W
            for j in range(n):
                if j > 0 and not seen[b, j]:
                    continue
                sj = index[b, j]
                lo, hi = r0, r0 + rows  # the own tile reads the band's rows only
                if j > 0:
                    grid[:] = log_neutral[b, j]  # off the map: the neutral factor
                    lo, hi = max(0, r0 - pad), min(H, r0 + rows + pad)
                for k in range(Dm):
                    for r in range(lo, hi):
                        src = ((sj * H + r) * W) * Dm + k
                        g = k * Q + (r - r0 + pad) * Wq + pad
                        for c in range(W):
                            grid[np.uint64(g + c)] = flat[np.uint64(src + c * Dm)]
                for h in range(D):
                    k = h if Dm > 1 else 0
                    a0 = h * band_run
                    if j == 0:
                        g0 = k * Q + first
                        for t in range(run):
                            acc[np.uint64(a0 + t)] = grid[np.uint64(g0 + t)]
                    elif product:
                        g0 = k * Q + first + shift[h, j - 1]
                        for t in range(run):
                            acc[np.uint64(a0 + t)] *= grid[np.uint64(g0 + t)]
                    else:
                        g0 = k * Q + first + shift[h, j - 1]
                        for t in range(run):
                            acc[np.uint64(a0 + t)] += grid[np.uint64(g0 + t)]
            if D == 8:  # a tile's eight headings at once (the general loop does not unroll)
                for r in range(rows):
                    for c in range(W):
                        i = o + ((r0 + r) * W + c) * 8
                        t = r * Wq + c
                        res[i], res[i + 1] = acc[t], acc[band_run + t]
                        res[i + 2], res[i + 3] = acc[2 * band_run + t], acc[3 * band_run + t]
                        res[i + 4], res[i + 5] = acc[4 * band_run + t], acc[5 * band_run + t]
                        res[i + 6], res[i + 7] = acc[6 * band_run + t], acc[7 * band_run + t]
            else:
                for r in range(rows):
                    for c in range(W):
                        for h in range(D):
                            res[np.uint64(o + ((r0 + r) * W + c) * D + h)] = acc[np.uint64(h * band_run + r * Wq + c)]
        if product:  # over the element's maximum, the scale the log domain's shift gives it
            peak = 0.0
            for i in range(H * W * D):
                v = res[np.uint64(o + i)]
                peak = v if v > peak else peak
            if peak > 0.0:
                for i in range(H * W * D):
                    res[np.uint64(o + i)] /= peak
