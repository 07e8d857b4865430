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
    for i in range(index.shape[0]):
        x = index[i]
        h = x % headings
        tile = x // headings
        r = tile // cols
        c = tile % cols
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
