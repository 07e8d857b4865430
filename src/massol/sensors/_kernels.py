"""Compiled kernel of adjacent-tile sensing (section 5.8, figure 5-6).

Private to :mod:`massol.sensors`; :func:`massol.sensors.adjacent.combine_log_observations`
calls it with contiguous arrays whose leading axes are flattened to one batch
axis ``B``.  Imports only numpy and numba; no ``parallel``.  Declared with its
signature, so it is compiled (or loaded from numba's cache) once, when this
module is imported.
"""

from __future__ import annotations

import numba
import numpy as np


def _in(dtype, ndim):
    """A C-contiguous input array type (read-only views accepted)."""
    return numba.types.Array(dtype, ndim, "C", readonly=True)


@numba.njit(numba.void(_in(numba.float64, 5), _in(numba.boolean, 2), _in(numba.float64, 2), _in(numba.int64, 3),
                       numba.types.Array(numba.float64, 4, "C")), cache=True, nogil=True)
def combine_adjacent(log_maps, seen, log_neutral, offsets, out):
    """Sum the own tile's and the adjacent tiles' log-likelihoods per state (figure 5-6).

    Parameters
    ----------
    log_maps : (B, n, H, W, Dm) float64, ``log P(z_j | tile[, heading])`` of
        observation ``j`` (``j = 0`` the own tile); ``Dm`` is 1 or ``D``.
    seen : (B, n) bool, False where observation ``j``'s tile was off the map
        (it adds nothing).
    log_neutral : (B, n) float64, the factor of a hypothesis whose predicted
        tile lies off the map.
    offsets : (D, 3 * depth, 2) int64, the tile offset (rows, columns) of
        adjacent observation ``j`` seen from heading ``h``, at most ``depth``
        tiles each way; ``n <= 1 + 3 * depth``.
    out : (B, H, W, D) float64, written: ``out[b, r, c, h] = log_maps[b, 0, r, c, h]
        + sum_{j seen} log_maps[b, j, (r, c) + offsets[h, j - 1], h]``, the
        neutral factor where that tile is off the map; the additions in
        ``j`` order.

    Work is heading-major on the maps padded with their neutral value, one
    contiguous run of the padded grid per observation and heading.
    """
    B, n, H, W, Dm = log_maps.shape
    D = out.shape[3]
    pad = offsets.shape[1] // 3
    Wp = W + 2 * pad
    lo = pad * Wp + pad  # the padded grid from the first tile of the map to the last
    hi = (pad + H - 1) * Wp + pad + W
    m = hi - lo
    padded = np.empty((max(n - 1, 1), Dm, (H + 2 * pad) * Wp))
    acc = np.empty((D, m))
    for b in range(B):
        for h in range(D):
            k = h if Dm > 1 else 0
            for r in range(H):
                for c in range(W):
                    acc[h, r * Wp + c] = log_maps[b, 0, r, c, k]
        for j in range(1, n):
            if not seen[b, j]:
                continue
            pj = padded[j - 1]
            pj[:, :] = log_neutral[b, j]
            for r in range(H):
                for c in range(W):
                    for k in range(Dm):
                        pj[k, (r + pad) * Wp + c + pad] = log_maps[b, j, r, c, k]
            for h in range(D):
                # value at the tile (r + dr, c + dc) predicted by hypothesis (r, c, h)
                shift = offsets[h, j - 1, 0] * Wp + offsets[h, j - 1, 1]
                src = pj[h if Dm > 1 else 0, lo + shift:hi + shift]
                dst = acc[h]
                for q in range(m):
                    dst[q] += src[q]
        for r in range(H):
            for c in range(W):
                for h in range(D):
                    out[b, r, c, h] = acc[h, r * Wp + c]
