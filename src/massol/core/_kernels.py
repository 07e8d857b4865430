"""Compiled kernels of the filter's own per-step work (eqs. 3.6, 3.7; section 5.6).

Private to :mod:`massol.core`: :mod:`massol.core.motion` and
:mod:`massol.core.filter` call them with contiguous float64 arrays whose
leading axes are flattened to one batch axis ``B``.  Each kernel is one pass
per batch element over its states (a few hundred to a few thousand values,
held in the first-level cache), where the numpy code it replaces made several
full passes over the whole batch.  Sums run in state order (numpy's sums are
pairwise), so results equal the numpy formulas to round-off, not bitwise.
Imports only numpy and numba; no ``parallel`` (a sweep already runs one
worker per core).

Every kernel is declared with its signature (C-contiguous arrays), so it is
compiled, or loaded from numba's cache, once when this module is imported,
never in the middle of a step; callers pass contiguous float64 arrays.
"""

from __future__ import annotations

import numba
import numpy as np

_f8, _i8 = numba.float64, numba.int64


def _in(dtype, ndim):
    """A C-contiguous input array type (read-only views, e.g. from ``np.broadcast_to``, accepted)."""
    return numba.types.Array(dtype, ndim, "C", readonly=True)


def _out(dtype, ndim):
    return numba.types.Array(dtype, ndim, "C")


# The modes of :func:`predict_moves`: how a state's mass is split over its moves.
REWEIGHT, EXACT, UNIFORM = 0, 1, 2


# How many distinct odometry rows one call keeps the normaliser of (a report names one of the
# ``n_moves`` moves, so a batch holds at most that many distinct rows).
_NORMALISERS = 16


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _predict_work(H, W, D, M, dr, dc, source_heading, legal_count):
    """The scratch arrays of :func:`_predict_one`, where each move's run starts
    (``start`` ``(M, D)``: move ``m``'s run for arriving heading ``h'`` in the
    padded grids) and ``1 / n(x)`` ``(S,)``, the reciprocal legal-move count."""
    Wp = W + 2
    P = (H + 2) * Wp  # one heading's padded grid
    lo, hi = Wp + 1, (H + 1) * Wp - 1  # the padded grid from the first tile of the map to the last
    start = np.empty((M, D), np.int64)
    for m in range(M):
        for h2 in range(D):
            start[m, h2] = source_heading[m, h2] * P + lo - (dr[m, h2] * Wp + dc[m, h2])
    inv_count = np.empty(H * W * D)
    for i in range(H * W * D):
        inv_count[i] = 1.0 / legal_count[i]
    # sources times their reciprocal normaliser, heading-major with a zero border; the stuck
    # sources (s(x) = 0) spread uniformly over their legal moves; the sums; the move weights;
    # the scaled sources in state order
    return (start, inv_count, np.zeros(D * P), np.zeros(D * P), np.empty(D * (hi - lo)), np.empty(M),
            np.empty(H * W * D))


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _normaliser_cache(M, S):
    """Room for the reciprocal normalisers ``1 / s(x)`` of up to ``_NORMALISERS`` distinct
    odometry rows: ``(rows (_NORMALISERS, M), inv_s (_NORMALISERS, S), stuck, used)``."""
    return (np.empty((_NORMALISERS, M)), np.empty((_NORMALISERS, S)), np.zeros(_NORMALISERS, np.bool_),
            np.zeros(1, np.int64))


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _normaliser(odometry, legal, rows, inv_s, stuck, used):
    """The slot of ``rows`` holding ``1 / s(x)``, ``s(x) = sum_m P(m_obs | m) [m legal at x]``
    (section 5.6; 0 where ``s(x)`` is not positive, ``stuck`` then True) of ``odometry``
    ``(M,)``: computed (moves in order) the first time the row is seen in this call, the
    oldest slot reused when all are taken."""
    M, S = legal.shape
    for k in range(min(used[0], _NORMALISERS)):
        same = True
        for m in range(M):
            same &= rows[k, m] == odometry[m]
        if same:
            return k
    k = used[0] % _NORMALISERS
    used[0] += 1
    v = inv_s[k]
    v[:] = 0.0
    for m in range(M):
        wm = odometry[m]
        rows[k, m] = wm
        for i in range(S):
            v[i] += wm * legal[m, i]
    any_stuck = False
    for i in range(S):
        any_stuck |= not v[i] > 0.0
        v[i] = 1.0 / v[i] if v[i] > 0.0 else 0.0
    stuck[k] = any_stuck
    return k


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _predict_one(x, odometry, inv_s, any_stuck, inv_count, mode, H, W, D, start, scaled, uniform, acc, w, v, out):
    """One batch element of :func:`predict_moves`: ``x`` ``(S,)`` to ``out`` ``(S,)``,
    ``odometry`` ``(M,)``; with REWEIGHT ``inv_s`` ``(S,)`` its reciprocal normaliser (0 where
    ``s(x) = 0``) and ``any_stuck`` whether ``s(x)`` is zero somewhere; ``v`` ``(S,)`` scratch."""
    M = start.shape[0]
    S = H * W * D
    Wp = W + 2
    P = (H + 2) * Wp
    n = (H + 1) * Wp - 1 - (Wp + 1)
    for m in range(M):
        w[m] = 1.0 if mode == UNIFORM else odometry[m]
    any_stuck = any_stuck and mode == REWEIGHT
    scale = inv_s if mode == REWEIGHT else inv_count
    if D == 8:  # each source's mass times its reciprocal normaliser, written heading-major, a tile at a time
        for r in range(H):
            for c in range(W):
                q = (r + 1) * Wp + c + 1
                i = (r * W + c) * 8
                scaled[q], scaled[P + q] = x[i] * scale[i], x[i + 1] * scale[i + 1]
                scaled[2 * P + q], scaled[3 * P + q] = x[i + 2] * scale[i + 2], x[i + 3] * scale[i + 3]
                scaled[4 * P + q], scaled[5 * P + q] = x[i + 4] * scale[i + 4], x[i + 5] * scale[i + 5]
                scaled[6 * P + q], scaled[7 * P + q] = x[i + 6] * scale[i + 6], x[i + 7] * scale[i + 7]
    else:
        for i in range(S):  # in state order, then spread heading-major
            v[i] = x[i] * scale[i]
        _to_heading_major(v, H, W, D, scaled)
    if any_stuck:
        for i in range(S):
            v[i] = x[i] * inv_count[i] if not inv_s[i] > 0.0 else 0.0
        _to_heading_major(v, H, W, D, uniform)
    for h2 in range(D):
        d0 = h2 * n
        if any_stuck:  # each move's share, then the stuck sources' uniform share, move by move
            for m in range(M):
                src = start[m, h2]
                wm = w[m]
                if m == 0:
                    for k in range(n):
                        acc[np.uint64(d0 + k)] = 0.0 + scaled[np.uint64(src + k)] * wm
                else:
                    for k in range(n):
                        acc[np.uint64(d0 + k)] += scaled[np.uint64(src + k)] * wm
                for k in range(n):
                    acc[np.uint64(d0 + k)] += uniform[np.uint64(src + k)]
            continue
        # two moves a pass (the same additions in move order, half the passes over the sums)
        s0, w0 = start[0, h2], w[0]
        if M == 1:
            for k in range(n):
                acc[np.uint64(d0 + k)] = 0.0 + scaled[np.uint64(s0 + k)] * w0
        else:
            s1, w1 = start[1, h2], w[1]
            for k in range(n):
                acc[np.uint64(d0 + k)] = (0.0 + scaled[np.uint64(s0 + k)] * w0) + scaled[np.uint64(s1 + k)] * w1
        m = 2
        while m + 2 <= M:
            s0, w0, s1, w1 = start[m, h2], w[m], start[m + 1, h2], w[m + 1]
            for k in range(n):
                acc[np.uint64(d0 + k)] = ((acc[np.uint64(d0 + k)] + scaled[np.uint64(s0 + k)] * w0)
                                          + scaled[np.uint64(s1 + k)] * w1)
            m += 2
        if m < M:
            s0, w0 = start[m, h2], w[m]
            for k in range(n):
                acc[np.uint64(d0 + k)] += scaled[np.uint64(s0 + k)] * w0
    if out.shape[0] == 0:  # the caller reads the sums where they lie (predict_bayes)
        return
    if D == 8:  # a tile's eight headings at once (the general loop does not unroll)
        for r in range(H):
            for c in range(W):
                i = (r * W + c) * 8
                a = r * Wp + c
                out[i], out[i + 1], out[i + 2], out[i + 3] = acc[a], acc[n + a], acc[2 * n + a], acc[3 * n + a]
                out[i + 4], out[i + 5] = acc[4 * n + a], acc[5 * n + a]
                out[i + 6], out[i + 7] = acc[6 * n + a], acc[7 * n + a]
    else:
        for r in range(H):
            for c in range(W):
                for h in range(D):
                    out[np.uint64((r * W + c) * D + h)] = acc[np.uint64(h * n + r * Wp + c)]


@numba.njit(cache=True, nogil=True)  # typed by its caller
def _bayes_heading_major(acc, H, W, y, tiles, floor, p):
    """:func:`_bayes_one` of the eight-heading prediction held heading-major in ``acc`` (the
    sums of :func:`_predict_one`), read where it lies: the same products, the same eight
    chains (a state's chain is its heading), the same total; returns it."""
    Wp = W + 2
    n = (H + 1) * Wp - 1 - (Wp + 1)
    t0 = t1 = t2 = t3 = t4 = t5 = t6 = t7 = 0.0
    for r in range(H):
        for c in range(W):
            i = (r * W + c) * 8
            a = r * Wp + c
            if tiles:
                w0 = w1 = w2 = w3 = w4 = w5 = w6 = w7 = y[r * W + c]
            else:
                w0, w1, w2, w3 = y[i], y[i + 1], y[i + 2], y[i + 3]
                w4, w5, w6, w7 = y[i + 4], y[i + 5], y[i + 6], y[i + 7]
            v0 = acc[a] * w0
            v1 = acc[n + a] * w1
            v2 = acc[2 * n + a] * w2
            v3 = acc[3 * n + a] * w3
            v4 = acc[4 * n + a] * w4
            v5 = acc[5 * n + a] * w5
            v6 = acc[6 * n + a] * w6
            v7 = acc[7 * n + a] * w7
            p[i], p[i + 1], p[i + 2], p[i + 3] = v0, v1, v2, v3
            p[i + 4], p[i + 5], p[i + 6], p[i + 7] = v4, v5, v6, v7
            t0 += v0
            t1 += v1
            t2 += v2
            t3 += v3
            t4 += v4
            t5 += v5
            t6 += v6
            t7 += v7
    t = ((t0 + t1) + (t2 + t3)) + ((t4 + t5) + (t6 + t7))
    if t >= floor and t < np.inf:  # divided, as _bayes_one
        for k in range(H * W * 8):
            p[k] /= t
    return t


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _to_heading_major(v, H, W, D, grid):
    """``v`` ``(S,)`` in state order into the interior of the heading-major padded ``grid`` ``(D * P,)``."""
    Wp = W + 2
    P = (H + 2) * Wp
    if D == 8:
        for r in range(H):
            for c in range(W):
                q = (r + 1) * Wp + c + 1
                i = (r * W + c) * 8
                grid[q], grid[P + q], grid[2 * P + q], grid[3 * P + q] = v[i], v[i + 1], v[i + 2], v[i + 3]
                grid[4 * P + q], grid[5 * P + q] = v[i + 4], v[i + 5]
                grid[6 * P + q], grid[7 * P + q] = v[i + 6], v[i + 7]
    else:
        for r in range(H):
            for c in range(W):
                q = (r + 1) * Wp + c + 1
                for h in range(D):
                    grid[np.uint64(h * P + q)] = v[np.uint64((r * W + c) * D + h)]


@numba.njit(numba.void(_in(_f8, 4), _in(_f8, 2), _in(_f8, 2), _in(_f8, 1), _in(_i8, 2), _in(_i8, 2), _in(_i8, 2), _i8,
                      _out(_f8, 4)), cache=True, nogil=True)
def predict_moves(belief, odometry, legal, legal_count, dr, dc, source_heading, mode, out):
    """Prediction (eq. 3.7) through the move set, as a gather per destination state.

    Parameters
    ----------
    belief : (B, H, W, D) float64, contiguous.
    odometry : (Bo, M) float64, ``P(m_obs | m)`` per batch element (``Bo`` is
        ``B``, or 1 for one row shared by the batch; ignored with ``UNIFORM``).
    legal : (M, H * W * D) float64, 1 where move ``m`` stays on the map.
    legal_count : (H * W * D,) float64, the number of legal moves.
    dr, dc : (M, D) int64, tile offset of move ``m`` arriving at heading ``h'``
        (at most one tile each way).
    source_heading : (M, D) int64, the heading move ``m`` leaves from to arrive at ``h'``.
    mode : REWEIGHT (section 5.6: ``T(x + m | x) = P(m_obs | m) [m legal at x]
        / s(x)``, a state whose ``s(x)`` is zero falls back to the uniform legal
        moves), EXACT (the odometry as evidence: weights ``P(m_obs | m) / n(x)``,
        not normalised) or UNIFORM (weights ``1 / n(x)``).
    out : (B, H, W, D) float64, written.

    The work is heading-major on grids padded by a zero border one tile
    wide: a move leaving the map reads the border, so the legal table is
    needed only for the normaliser, and each move adds one contiguous run
    of the padded grid per arriving heading.  Each arriving heading's run is
    summed over the moves in move order while it is in the first-level cache
    (two moves a pass; the stuck states' uniform share after each move), and
    the flat unsigned indices let the runs vectorize.  Each source is
    multiplied by its reciprocal normaliser ``1 / s(x)`` (``1 / n(x)``
    without odometry), not divided (a division costs about ten products):
    equal to the division to round-off.  ``1 / s(x)`` is computed once per
    distinct odometry row of the call (a report names one of the moves, so a
    batch holds few distinct rows; :func:`_normaliser`).
    """
    B, H, W, D = belief.shape
    M = dr.shape[0]
    S = H * W * D
    start, inv_count, scaled, uniform, acc, w, v = _predict_work(H, W, D, M, dr, dc, source_heading, legal_count)
    rows, inv_s, stuck, used = _normaliser_cache(M, S)
    flat = belief.reshape(B, S)
    flat_out = out.reshape(B, S)
    k = 0
    for b in range(B):
        o = odometry[b if odometry.shape[0] > 1 else 0]
        if mode == REWEIGHT:
            k = _normaliser(o, legal, rows, inv_s, stuck, used)
        _predict_one(flat[b], o, inv_s[k], stuck[k], inv_count, mode, H, W, D, start, scaled, uniform, acc, w, v,
                     flat_out[b])


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _box_one(x, legal_count, a, rows, out):
    """One batch element of :func:`predict_box`: ``x``, ``out`` ``(H, W)``; ``a`` ``(H + 2, W)``
    and ``rows`` ``(H, W + 2)`` work arrays whose border rows and columns are zero."""
    H, W = x.shape
    for r in range(H):
        for c in range(W):
            a[r + 1, c] = x[r, c] / legal_count[r, c]
    for r in range(H):
        for c in range(W):
            rows[r, c + 1] = (a[r + 1, c] + a[r, c]) + a[r + 2, c]
    for r in range(H):
        for c in range(W):
            out[r, c] = (rows[r, c + 1] + rows[r, c]) + rows[r, c + 2]


@numba.njit(numba.void(_in(_f8, 3), _in(_f8, 2), _out(_f8, 3)), cache=True, nogil=True)
def predict_box(belief, legal_count, out):
    """The free model's uniform prediction (eq. 3.7, section 3.6.1): each tile's
    mass divided by its number of legal moves, summed over the 3 x 3 box.

    ``belief`` ``(B, H, W)`` float64, ``legal_count`` ``(H, W)``, ``out``
    ``(B, H, W)`` written.  Rows first (a tile plus the one above plus the one
    below), then columns, the additions in the order of the separable
    slice-adds this replaces.
    """
    B, H, W = belief.shape
    a = np.zeros((H + 2, W))
    rows = np.zeros((H, W + 2))
    for b in range(B):
        _box_one(belief[b], legal_count, a, rows, out[b])


@numba.njit(cache=True, nogil=True)  # typed by its caller
def _flat_max(x):
    """The maximum of ``x`` ``(n,)`` over its values other than NaN (``-inf`` if none): eight
    running maxima, independent chains (a NaN never wins a comparison)."""
    n = x.shape[0]
    m0 = m1 = m2 = m3 = m4 = m5 = m6 = m7 = -np.inf
    k = 0
    while k + 8 <= n:
        v0, v1, v2, v3 = x[k], x[k + 1], x[k + 2], x[k + 3]
        v4, v5, v6, v7 = x[k + 4], x[k + 5], x[k + 6], x[k + 7]
        m0 = v0 if v0 > m0 else m0
        m1 = v1 if v1 > m1 else m1
        m2 = v2 if v2 > m2 else m2
        m3 = v3 if v3 > m3 else m3
        m4 = v4 if v4 > m4 else m4
        m5 = v5 if v5 > m5 else m5
        m6 = v6 if v6 > m6 else m6
        m7 = v7 if v7 > m7 else m7
        k += 8
    while k < n:
        v = x[k]
        m0 = v if v > m0 else m0
        k += 1
    m0 = m0 if m0 > m1 else m1
    m2 = m2 if m2 > m3 else m3
    m4 = m4 if m4 > m5 else m5
    m6 = m6 if m6 > m7 else m7
    m0 = m0 if m0 > m2 else m2
    m4 = m4 if m4 > m6 else m6
    m = m0 if m0 > m4 else m4
    return m


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _log_shift_rows(log_likelihood, shifted, shift):
    """:func:`log_shift_flat`'s work on rows ``(B, n)`` of any row stride."""
    B, n = log_likelihood.shape
    for b in range(B):
        x, y = log_likelihood[b], shifted[b]
        m = _flat_max(x)
        if m == np.inf:
            return 1
        if m == -np.inf:
            m = 0.0
        shift[b] = m
        nan = 0
        for k in range(n):
            y[k] = x[k] - m
            nan += x[k] != x[k]
        if nan:
            return 1
    return 0


@numba.njit(_i8(_in(_f8, 2), _out(_f8, 2), _out(_f8, 1)), cache=True, nogil=True)
def log_shift_flat(log_likelihood, shifted, shift):
    """:func:`log_shift` of contiguous batch elements, each one flat run ``(B, n)``: the same
    maximum (it is exact in any order), found by eight independent chains, and the same
    ``shifted`` (``log L - shift``) and ``shift`` ``(B,)``; returns 1 on NaN or ``+inf``, else 0."""
    return _log_shift_rows(log_likelihood, shifted, shift)


@numba.njit(_i8(numba.types.Array(_f8, 2, "A", readonly=True), _out(_f8, 2), _out(_f8, 1)), cache=True, nogil=True)
def log_shift_strided(log_likelihood, shifted, shift):
    """:func:`log_shift_flat` of batch elements that are each one contiguous run but lie apart
    (``(B, n)`` rows of any stride, values contiguous within a row): one step ``t`` of a ``(runs,
    steps, H, W)`` table, read where it lies."""
    return _log_shift_rows(log_likelihood, shifted, shift)


@numba.njit(_i8(numba.types.Array(_f8, 4, "A", readonly=True), _out(_f8, 4), _out(_f8, 1)), cache=True, nogil=True)
def log_shift(log_likelihood, shifted, shift):
    """The shift of eq. 3.6's linear-scale product, in one pass per batch element.

    ``log_likelihood`` ``(B, H, W, Dl)`` float64 of any layout (a view of a
    larger array is read where it lies); writes ``shift`` ``(B,)``, the
    maximum of each element (0 where every value is ``-inf``), and
    ``shifted`` ``(B, H, W, Dl)`` contiguous, ``log L - shift``.  Returns 1
    when a value is NaN or ``+inf`` (the outputs are then incomplete), else 0.
    """
    B, H, W, Dl = log_likelihood.shape
    lanes = np.full(Dl, -np.inf)
    for b in range(B):
        m0 = m1 = -np.inf  # two running maxima (two chains of comparisons)
        bad = False
        for r in range(H):
            for c in range(W):
                if Dl == 1:
                    v = log_likelihood[b, r, c, 0]
                    bad |= v != v
                    if c % 2 == 0:
                        m0 = v if v > m0 else m0
                    else:
                        m1 = v if v > m1 else m1
                else:
                    for k in range(Dl):  # a running maximum per heading (independent chains)
                        v = log_likelihood[b, r, c, k]
                        bad |= v != v
                        lanes[k] = v if v > lanes[k] else lanes[k]
        m = m0 if m0 > m1 else m1
        for k in range(Dl):
            m = lanes[k] if lanes[k] > m else m
            lanes[k] = -np.inf
        if bad or m == np.inf:
            return 1
        if m == -np.inf:
            m = 0.0
        shift[b] = m
        for r in range(H):
            for c in range(W):
                if Dl == 1:
                    shifted[b, r, c, 0] = log_likelihood[b, r, c, 0] - m
                else:
                    for k in range(Dl):
                        shifted[b, r, c, k] = log_likelihood[b, r, c, k] - m
    return 0


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _bayes_one(x, y, tiles, floor, p):
    """One batch element of :func:`bayes_linear`: ``p = x * y / total``
    (undivided where ``total < floor`` or not finite); returns ``total``.
    ``x``, ``p`` ``(n,)``; ``y`` ``(n,)``, or ``(n / 8,)`` with ``tiles`` (8 headings a tile)."""
    n = x.shape[0]
    # eight running sums (eight independent chains of additions, as numpy's
    # pairwise sum keeps), added pairwise at the end, then the remainder
    t0 = t1 = t2 = t3 = t4 = t5 = t6 = t7 = 0.0
    k = 0
    while k + 8 <= n:
        if tiles:  # D = 8 here: one tile's headings
            w0 = w1 = w2 = w3 = w4 = w5 = w6 = w7 = y[k // 8]
        else:
            w0, w1, w2, w3 = y[k], y[k + 1], y[k + 2], y[k + 3]
            w4, w5, w6, w7 = y[k + 4], y[k + 5], y[k + 6], y[k + 7]
        v0 = x[k] * w0
        v1 = x[k + 1] * w1
        v2 = x[k + 2] * w2
        v3 = x[k + 3] * w3
        v4 = x[k + 4] * w4
        v5 = x[k + 5] * w5
        v6 = x[k + 6] * w6
        v7 = x[k + 7] * w7
        p[k], p[k + 1], p[k + 2], p[k + 3] = v0, v1, v2, v3
        p[k + 4], p[k + 5], p[k + 6], p[k + 7] = v4, v5, v6, v7
        t0 += v0
        t1 += v1
        t2 += v2
        t3 += v3
        t4 += v4
        t5 += v5
        t6 += v6
        t7 += v7
        k += 8
    t = ((t0 + t1) + (t2 + t3)) + ((t4 + t5) + (t6 + t7))
    while k < n:
        v = x[k] * y[k // 8 if tiles else k]
        p[k] = v
        t += v
        k += 1
    if t >= floor and t < np.inf:  # divided, not times 1 / t: a posterior 1/2 or 1 stays exact (bin edges)
        for k in range(n):
            p[k] /= t
    return t


@numba.njit(numba.void(_in(_f8, 3), _in(_f8, 3), _f8, _out(_f8, 3), _out(_f8, 1)), cache=True, nogil=True)
def bayes_linear(belief, likelihood, floor, posterior, total):
    """The linear-scale Bayes product of eq. 3.6, in one pass per batch element.

    Parameters
    ----------
    belief : (B, S, D) float64.
    likelihood : (B, S, Dl) float64, ``Dl`` is ``D`` or 1 (a likelihood over
        tiles, the same for every heading); on a scale with maximum one
        (``exp(log L - shift)``, or ring weights divided by their peak).
    floor : float, below this total the product is left undivided (the
        caller redoes that element in the log domain).
    posterior : (B, S, D) written: ``b * L / total`` (undivided where
        ``total < floor`` or not finite).
    total : (B,) written: ``sum_x b(x) L(x)``.
    """
    B, S, D = belief.shape
    n = S * D
    x = belief.reshape(B, n)
    p = posterior.reshape(B, n)
    tiles = likelihood.shape[2] == 1 and D > 1
    y = likelihood.reshape(B, S * likelihood.shape[2])
    if tiles and D != 8:  # a tile likelihood over another number of headings: repeated first
        y = np.repeat(y, D).reshape(B, n)
        tiles = False
    for b in range(B):
        total[b] = _bayes_one(x[b], y[b], tiles, floor, p[b])


@numba.njit(numba.void(_in(_f8, 3), _in(_f8, 2), _in(_f8, 2), _f8, _out(_f8, 2), _out(_f8, 1)), cache=True, nogil=True)
def predict_box_bayes(belief, legal_count, likelihood, floor, posterior, total):
    """:func:`predict_box` and then :func:`bayes_linear` of the predicted belief,
    per batch element while it is in cache (bitwise the two calls; the
    prediction itself is not kept).

    ``belief`` ``(B, H, W)``, ``legal_count`` ``(H, W)``; ``likelihood``
    ``(B, H * W)`` (one heading), ``floor``, ``posterior`` ``(B, H * W)`` and
    ``total`` ``(B,)`` as in :func:`bayes_linear`.
    """
    B, H, W = belief.shape
    a = np.zeros((H + 2, W))
    rows = np.zeros((H, W + 2))
    prior = np.empty((H, W))
    flat = prior.reshape(H * W)
    for b in range(B):
        _box_one(belief[b], legal_count, a, rows, prior)
        total[b] = _bayes_one(flat, likelihood[b], False, floor, posterior[b])


@numba.njit(numba.void(_in(_f8, 4), _in(_f8, 2), _in(_f8, 2), _in(_f8, 1), _in(_i8, 2), _in(_i8, 2), _in(_i8, 2), _i8,
                       _in(_f8, 3), _f8, _out(_f8, 3), _out(_f8, 1)), cache=True, nogil=True)
def predict_bayes(belief, odometry, legal, legal_count, dr, dc, source_heading, mode, likelihood, floor, posterior,
                  total):
    """:func:`predict_moves` and then :func:`bayes_linear` of the predicted
    belief, per batch element while it is in cache (bitwise the two calls;
    the predicted belief itself is not kept).

    ``belief`` ``(B, H, W, D)``, the prediction's arguments as there (``mode``
    REWEIGHT or UNIFORM or EXACT); ``likelihood`` ``(B, H * W, Dl)`` and
    ``floor``, ``posterior`` ``(B, H * W, D)``, ``total`` ``(B,)`` as in
    :func:`bayes_linear`.
    """
    B, H, W, D = belief.shape
    M = dr.shape[0]
    S = H * W * D
    start, inv_count, scaled, uniform, acc, w, v = _predict_work(H, W, D, M, dr, dc, source_heading, legal_count)
    rows, inv_s, stuck, used = _normaliser_cache(M, S)
    flat = belief.reshape(B, S)
    p = posterior.reshape(B, S)
    tiles = likelihood.shape[2] == 1 and D > 1
    y = likelihood.reshape(B, likelihood.shape[1] * likelihood.shape[2])
    if tiles and D != 8:  # a tile likelihood over another number of headings: repeated first
        y = np.repeat(y, D).reshape(B, S)
        tiles = False
    prior = np.empty(S)
    k = 0
    for b in range(B):
        o = odometry[b if odometry.shape[0] > 1 else 0]
        if mode == REWEIGHT:
            k = _normaliser(o, legal, rows, inv_s, stuck, used)
        if D == 8:  # the product read from the prediction's sums where they lie
            _predict_one(flat[b], o, inv_s[k], stuck[k], inv_count, mode, H, W, D, start, scaled, uniform, acc, w, v,
                         prior[:0])
            total[b] = _bayes_heading_major(acc, H, W, y[b], tiles, floor, p[b])
        else:
            _predict_one(flat[b], o, inv_s[k], stuck[k], inv_count, mode, H, W, D, start, scaled, uniform, acc, w, v,
                         prior)
            total[b] = _bayes_one(prior, y[b], tiles, floor, p[b])


@numba.njit(numba.void(_in(_f8, 2), _f8, _out(_i8, 1), _out(_i8, 1), _out(_f8, 1)), cache=True, nogil=True)
def top_two(flat, rtol, top, first_near, second):
    """The MAP state and the runner-up of each belief ``flat`` ``(B, S)``, S >= 2.

    Writes ``top`` (B,) int64, the first index of the maximum (``np.argmax``;
    a NaN counts as the maximum, as there); ``first_near`` (B,) int64, the
    first index whose value is at least ``max * (1 - rtol)`` (the lowest of
    the MAP ties); ``second`` (B,) float64, the largest value at any index
    other than ``top`` (equal to the maximum when it is tied).
    """
    B, S = flat.shape
    for b in range(B):
        # one pass: the best and the runner-up (a value equal to the best is the runner-up: a tie)
        best = flat[b, 0]
        run = -np.inf
        k = 0
        nan = best != best
        for i in range(1, S):
            v = flat[b, i]
            if v > best:
                run = best
                best = v
                k = i
            elif v > run:
                run = v
            nan |= v != v
        if nan:  # NaN is the maximum for np.argmax (its first occurrence) and propagates through max
            k = 0
            while flat[b, k] == flat[b, k]:
                k += 1
            best = flat[b, k]
            run = np.nan
            j = 0
        else:
            j = k
            near = best * (1.0 - rtol)
            if run >= near:  # a tie: the lowest index within rtol of the best
                for i in range(k):
                    if flat[b, i] >= near:
                        j = i
                        break
        top[b] = k
        second[b] = run
        first_near[b] = j


@numba.njit(numba.void(_in(_f8, 2), _out(_f8, 1)), cache=True, nogil=True)
def heading_sum(states, out):
    """Sum over the headings of each tile: ``states`` ``(T, D)`` float64, ``out`` ``(T,)`` written.

    The additions of numpy's ``sum(axis=-1)`` in its order (bitwise equal):
    for ``D = 8`` its pairwise tree ``((x0 + x1) + (x2 + x3)) + ((x4 + x5) +
    (x6 + x7))``, for ``D < 8`` left to right.  ``D > 8`` is the caller's to
    refuse (numpy's blocked order is not spelled out here).
    """
    T, D = states.shape
    for i in range(T):
        if D == 8:
            out[i] = (((states[i, 0] + states[i, 1]) + (states[i, 2] + states[i, 3]))
                      + ((states[i, 4] + states[i, 5]) + (states[i, 6] + states[i, 7])))
        else:
            t = states[i, 0]
            for k in range(1, D):
                t += states[i, k]
            out[i] = t
