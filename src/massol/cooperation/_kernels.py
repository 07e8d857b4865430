"""Compiled kernels of the message pipeline (eqs. 3.13, 3.14), one pass per message.

:func:`message_rings` takes every message of a step from the broadcaster's
tile distribution to the listener's fused factors in one go: the bounded
ring as shifted sums over the ring's tile offsets (eq. 3.13), the ratio to
the empty message's ring with the outlier floor, the range-alone factor,
the sender-trust mixture scaled by its peak and the product over the
senders of each listener (eq. 3.14's product).  The numpy path it replaces
made some ten passes over every message's map; here each message's map is
read once into a scratch row of ``N`` values and finished there.  The
agreements of up to :data:`LANES` consecutive messages of one listener are
summed in one loop, side by side (each a running sum in index order, so
bitwise one message at a time): a dense belief's agreement is a chain of
``N`` dependent additions, which set the pace of the kernel at p < 1.

:func:`set_probabilities` and :func:`spread_sets` build and read set
messages (eqs. 3.12, 3.13) in one pass per message each, in place of
products with a one-hot ``(N, M)`` matrix of the map's sets.

:func:`class_ranks` gives the distance class of every measured range (the
ring's class interval) from a table over integer squared distances, the
numpy steps of ``RingGeometry.class_rank`` one value at a time.

Imports only numpy and numba (the cooperation layer wraps it:
:func:`massol.agent.steps.received_rings`).  float64, no fastmath: every
value is the same sequence of IEEE operations as the numpy code it
replaces, except the trust agreement's sum (a plain running sum instead of
numpy's blocked one: round-off, about 1e-16 relative) and the set
probabilities (a running sum per set where BLAS blocked the product).  ``error_model="numpy"``:
a division by zero gives inf or NaN, as numpy, instead of raising.
"""

from __future__ import annotations

import numba
import numpy as np

def kernel_array(a, dtype=np.float64) -> np.ndarray:
    """``a`` as a C-contiguous, writeable array of ``dtype``: the one array type the kernels are
    compiled for (a read-only or strided array would make numba compile another specialisation,
    seconds at run time)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


LANES = 4  # the messages of one listener whose agreements message_rings sums side by side

# how the kernel finishes each message
FACTORS = 0  # write the message and range factors per message (ring_factors)
TRUSTED = 1  # the trust mixtures, their products per listener and the posterior trust (received_rings)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def message_rings(q, source, ring, rows, cols, off_start, off_dr, off_dc, w_given, given_row,
                  scale, outlier, range_factor, range_peak, tile_belief, listener, trust, mode,
                  ring_product, range_product, message_out, range_out, posterior):
    """Eq. 3.13's ring, its evidence and (``mode == TRUSTED``) eq. 3.14's product, per message.

    Shapes (``B`` messages, ``U`` distinct rings, ``N = rows * cols`` tiles,
    ``L`` listeners; all float64 or int64, C-contiguous):

    * ``q`` ``(Bq, N)`` broadcaster tile distributions; ``source`` ``(B,)``
      the row of ``q`` each message reads.
    * ``ring`` ``(B,)`` the distinct ring (0..U-1) of each message's range.
    * ``off_start`` ``(U + 1,)``, ``off_dr``, ``off_dc`` ``(n,)``: ring
      ``u``'s tile offsets are ``off_*[off_start[u]:off_start[u + 1]]``, in
      ``(d_row, d_col)`` order (the order a CSR ring matrix sums a tile's
      partners in, so the sums are the same bitwise).
    * ``given_row`` ``(B,)``: where not negative, the message's ring
      weights are ``w_given[given_row]`` ``(G, N)`` (computed elsewhere:
      Gaussian kernels, FFT) and the offsets are not used.
    * per distinct ring, from the empty message's ring ``w_u`` and the
      outlier floor ``o`` (``outlier``), as :func:`ring_tables` writes them:
      ``scale`` ``(U, N)`` = ``(1 - o) / w_u`` (zero off the ring),
      ``range_factor`` ``(U, N)`` the range-alone factor ``g`` and
      ``range_peak`` ``(U,)`` its maximum.
    * ``tile_belief`` ``(L, N)`` each listener's tile belief, ``listener``
      ``(B,)`` whose message it is, ``trust`` ``(B,)`` the listener's trust
      in its sender.

    Per message ``b`` (ring ``u``), with ``w`` the ring weights, the message
    factor is ``l = w * scale[u] + floor`` with ``floor = o`` on the ring
    (``scale > 0``) and one off it (there ``l = 1``: the message adds nothing
    to what the range says).

    ``mode == FACTORS``: ``message_out[b] = l``, ``range_out[b] = g``.
    ``mode == TRUSTED``: the agreement ``e = sum_i b(i) l(i) g(i)``, the
    posterior trust ``t e / (t e + 1 - t)`` into ``posterior[b]``; the mixtures divided by their peaks,
    ``(t x + 1 - t) / (t max(x) + 1 - t)`` (as ``x * (t / peak) + (1 - t) /
    peak``; peak one where it is not positive), multiplied into
    ``ring_product[listener[b]]`` and ``range_product[listener[b]]``
    (``(L, N)``, written: a listener's first message writes its factors, as
    ``1 * x`` is ``x`` bitwise, and a listener that heard nothing gets ones), in message order; the
    range mixture also into ``range_out[b]`` when ``range_out`` has ``B``
    rows.  A NaN anywhere in ``l`` makes its peak NaN (as numpy's max).
    Nothing is returned.
    """
    B = source.shape[0]
    N = rows * cols
    acc_rows = np.empty((LANES, N))  # the factors of a block's messages
    held = np.empty(N, dtype=np.int64)  # the tiles where the current listener's belief is not zero
    n_held = 0
    held_by = -1  # whose they are
    keep_range = range_out.shape[0] == B
    L = ring_product.shape[0] if mode == TRUSTED else 0
    started = np.zeros(L, dtype=np.bool_)  # listeners whose products hold a factor already
    peaks = np.empty(LANES)
    agreements = np.empty(LANES)
    dense = np.empty(LANES, dtype=np.bool_)
    b0 = 0
    while b0 < B:
        # a block: one message (FACTORS), or up to LANES consecutive messages of one listener (TRUSTED),
        # whose agreements are summed side by side (each still a running sum in index order)
        b1 = b0 + 1
        if mode == TRUSTED:
            while b1 < B and b1 - b0 < LANES and listener[b1] == listener[b0]:
                b1 += 1
        G = b1 - b0
        for g in range(G):
            b = b0 + g
            u = ring[b]
            acc = acc_rows[g]
            g_row = given_row[b]
            if g_row >= 0:
                acc[:] = w_given[g_row]
            else:
                # eq. 3.13: w(i) = sum_j [j on the ring around i] q(j), as q shifted by each ring offset
                _ring_sum(q[source[b]], rows, cols, off_dr[off_start[u]:off_start[u + 1]],
                          off_dc[off_start[u]:off_start[u + 1]], acc)
            scale_u = scale[u]
            # l = (1 - o) w / w_u + o, one off the ring (steps.ring_evidence), in a loop that carries
            # nothing (vectorised)
            for i in range(N):
                s_i = scale_u[i]
                acc[i] = acc[i] * s_i + (outlier if s_i > 0.0 else 1.0)
            if mode == FACTORS:
                message_out[b] = acc
                range_out[b] = range_factor[u]
            else:
                peaks[g] = _peak4(acc)
        if mode == FACTORS:
            b0 = b1
            continue
        k = listener[b0]
        belief_k = tile_belief[k]
        # the agreement e = sum_i b(i) l(i) g(i): a running sum in index order (four interleaved partial
        # sums were faster, but their round-off, carried through the trust posterior, moved a
        # Gaussian-ranging sweep's JSON by 1.1e-9, past the engines' 1e-9), over the tiles the
        # listener's belief holds where the factors are finite (a tile of zero belief adds +-0.0,
        # which changes no sum; a sharp sensor leaves most tiles at zero), else over every tile
        all_dense = True
        for g in range(G):
            finite = np.isfinite(peaks[g]) and np.isfinite(range_peak[ring[b0 + g]])
            if finite and held_by != k:  # once per listener (its messages come together), branch-free
                n_held = 0
                for i in range(N):
                    held[n_held] = i
                    n_held += belief_k[i] != 0.0
                held_by = k
            dense[g] = not finite or n_held == N
            all_dense &= dense[g]
        if all_dense and G > 1:  # the chains side by side: the add latency of one, not of G
            _agreements(belief_k, acc_rows, range_factor, ring[b0:b1], agreements)
        else:
            for g in range(G):
                acc, range_u = acc_rows[g], range_factor[ring[b0 + g]]
                agreement = 0.0
                if dense[g]:
                    for i in range(N):
                        agreement += belief_k[i] * acc[i] * range_u[i]
                else:
                    for j in range(n_held):
                        i = held[j]
                        agreement += belief_k[i] * acc[i] * range_u[i]
                agreements[g] = agreement
        for g in range(G):
            b = b0 + g
            u = ring[b]
            acc, range_u = acc_rows[g], range_factor[u]
            agreement = agreements[g]
            peak_l = peaks[g]
            t = trust[b]
            rest = 1.0 - t
            posterior[b] = t * agreement / (t * agreement + rest)
            p_l = t * peak_l + rest
            if not p_l > 0:
                p_l = 1.0
            p_g = t * range_peak[u] + rest
            if not p_g > 0:
                p_g = 1.0
            w_l, r_l = t / p_l, rest / p_l
            w_g, r_g = t / p_g, rest / p_g
            ring_k, range_k = ring_product[k], range_product[k]
            # eq. 3.14: each listener's product of its scaled mixtures, in message order
            if started[k]:
                for i in range(N):
                    ring_k[i] *= acc[i] * w_l + r_l
                for i in range(N):
                    range_k[i] *= range_u[i] * w_g + r_g
            else:
                started[k] = True
                for i in range(N):
                    ring_k[i] = acc[i] * w_l + r_l
                for i in range(N):
                    range_k[i] = range_u[i] * w_g + r_g
            if keep_range:
                out_b = range_out[b]
                for i in range(N):
                    out_b[i] = range_u[i] * w_g + r_g
        b0 = b1
    for k in range(L):  # a listener that heard nothing: the product of no factor
        if not started[k]:
            ring_product[k] = 1.0
            range_product[k] = 1.0


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _agreements(belief, factors, range_factor, rings, out):
    """``out[g] = sum_i belief[i] * factors[g, i] * range_factor[rings[g], i]`` for the ``G =
    len(rings)`` (2 to :data:`LANES`) messages of one listener, each a running sum in index order
    (bitwise one message at a time), their chains side by side in one loop: an addition waits
    for the one before it in its own sum only.  A lane past ``G`` repeats the last message."""
    G = rings.shape[0]
    N = belief.shape[0]
    x0, x1 = factors[0], factors[1]
    y0, y1 = range_factor[rings[0]], range_factor[rings[1]]
    e0 = e1 = 0.0
    if G == 2:
        for i in range(N):
            bi = belief[i]
            e0 += bi * x0[i] * y0[i]
            e1 += bi * x1[i] * y1[i]
    else:
        x2, x3 = factors[2], factors[min(3, G - 1)]
        y2, y3 = range_factor[rings[2]], range_factor[rings[min(3, G - 1)]]
        e2 = e3 = 0.0
        for i in range(N):
            bi = belief[i]
            e0 += bi * x0[i] * y0[i]
            e1 += bi * x1[i] * y1[i]
            e2 += bi * x2[i] * y2[i]
            e3 += bi * x3[i] * y3[i]
        out[2] = e2
        if G > 3:
            out[3] = e3
    out[0] = e0
    out[1] = e1


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _ring_sum(q, rows, cols, off_dr, off_dc, acc):
    """``acc[i] = sum over the offsets (in order) of q[i + offset]`` on the map, eq. 3.13's bounded ring.

    ``q``, ``acc`` ``(rows * cols,)``; ``off_dr``, ``off_dc`` ``(n,)`` tile offsets."""
    acc[:] = 0.0
    for o in range(off_dr.shape[0]):
        dr = off_dr[o]
        dc = off_dc[o]
        r_a = max(0, -dr)
        r_b = min(rows, rows - dr)
        c_a = max(0, -dc)
        c_b = min(cols, cols - dc)
        if r_b <= r_a or c_b <= c_a:
            continue
        n = c_b - c_a
        shift = dr * cols + dc
        for r in range(r_a, r_b):
            d0 = r * cols + c_a  # flat unsigned indices: no slice views, no negative-index checks
            for c in range(n):
                acc[np.uint64(d0 + c)] += q[np.uint64(d0 + c + shift)]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _peak4(x):
    """``max(x)`` of a non-empty row, NaN if any value is NaN (as ``np.max``): four running maxima
    (a maximum rounds nothing, so any order gives the same value) and a NaN flag, branch-free."""
    n = x.shape[0]
    m0 = m1 = m2 = m3 = -np.inf
    nan = False
    k = 0
    while k + 4 <= n:
        v0, v1, v2, v3 = x[k], x[k + 1], x[k + 2], x[k + 3]
        m0 = v0 if v0 > m0 else m0
        m1 = v1 if v1 > m1 else m1
        m2 = v2 if v2 > m2 else m2
        m3 = v3 if v3 > m3 else m3
        nan |= (v0 != v0) | (v1 != v1) | (v2 != v2) | (v3 != v3)
        k += 4
    while k < n:
        v0 = x[k]
        m0 = v0 if v0 > m0 else m0
        nan |= v0 != v0
        k += 1
    m0 = m1 if m1 > m0 else m0
    m2 = m3 if m3 > m2 else m2
    m0 = m2 if m2 > m0 else m0
    return np.nan if nan else m0


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _peak(x):
    """``max(x)`` of a non-empty row; NaN if any value is NaN (as ``np.max``)."""
    peak = x[0]
    nan = peak != peak
    for i in range(1, x.shape[0]):
        v = x[i]
        if v > peak:
            peak = v
        elif v != v:
            nan = True
    return np.nan if nan else peak


@numba.njit(cache=True, nogil=True, error_model="numpy")
def class_ranks(x, left, class_distance, table, out):
    """``np.searchsorted(class_distance, x, "left" if left else "right")`` of finite ``x`` ``(B,)``,
    exactly, in O(1) each: ``out`` ``(B,)`` int64 written.

    ``class_distance`` ``(n,)`` the map's sorted distances (square roots of integers), ``table``
    ``(s_max + 1,)`` int64 how many classes have a squared distance at most ``s``.  The table's rank
    of ``x**2`` is off by at most one class where ``x**2`` rounds across an integer; one comparison
    each way against ``class_distance`` makes it exact (the numpy steps of
    :meth:`massol.cooperation.rings.RingGeometry.class_rank`, one value at a time)."""
    n = class_distance.shape[0]
    top = table.shape[0] - 1
    for i in range(x.shape[0]):
        xi = x[i]
        pos = xi if xi > 0.0 else 0.0
        sq = pos * pos
        if left:  # #{class_distance < x} ~ #{class square <= ceil(x^2) - 1}
            c = np.ceil(sq)
            if c > top + 1:
                c = top + 1
            s = np.int64(c) - 1
            rank = table[s] if s >= 0 and xi > 0 else 0
            if rank < n and class_distance[min(rank, n - 1)] < xi:
                rank += 1
            if rank > 0 and class_distance[max(rank - 1, 0)] >= xi:
                rank -= 1
        else:  # #{class_distance <= x} ~ #{class square <= floor(x^2)}
            f = np.floor(sq)
            if f > top:
                f = top
            s = np.int64(f)
            rank = table[s] if xi >= 0 else 0
            if rank < n and class_distance[min(rank, n - 1)] <= xi:
                rank += 1
            if rank > 0 and class_distance[max(rank - 1, 0)] > xi:
                rank -= 1
        out[i] = rank


@numba.njit(cache=True, nogil=True, error_model="numpy")
def interval_ring_counts(rows, cols, sq_lo, sq_hi, out):
    """How many tiles ``j`` of a ``rows x cols`` map satisfy ``sq_lo[u] <= |i - j|^2 <= sq_hi[u]``, per tile ``i``.

    ``sq_lo``, ``sq_hi`` ``(U,)`` int64 squared distances; ``out`` ``(U, rows
    * cols)`` float64, written (exact integers; zero where ``sq_hi[u] <
    sq_lo[u]``).  The empty message's ring of eq. 3.13 in counts.  Row offset
    ``dr`` admits the column offsets ``a <= |dc| <= b`` (integer square
    roots), so the admitted offsets that keep column ``c`` on the map are an
    interval overlap ``g[dr, c]``, and tile ``(r, c)`` sums ``g`` over the row
    offsets that keep row ``r`` on the map, a difference of prefix sums:
    O((2 rows - 1) x cols) per ring, no ``N``-sized kernel.
    """
    H, W = rows, cols
    prefix = np.zeros((2 * H, W), dtype=np.int64)
    for u in range(sq_lo.shape[0]):
        lo2, hi2 = sq_lo[u], sq_hi[u]
        for x in range(2 * H - 1):
            dr = x - (H - 1)
            rest_hi = hi2 - dr * dr
            rest_lo = lo2 - dr * dr
            for c in range(W):
                prefix[x + 1, c] = prefix[x, c]
            if rest_hi < 0:
                continue
            b = min(_isqrt(rest_hi), W - 1)  # |dc| <= b
            a = _isqrt(rest_lo - 1) + 1 if rest_lo > 0 else 0  # |dc| >= a: a^2 >= rest_lo
            if b < a:
                continue
            a1 = max(a, 1)
            for c in range(W):
                # dc in [a, b] and in [-b, -max(a, 1)], with 0 <= c + dc < W
                g = max(0, min(b, W - 1 - c) - max(a, -c) + 1)
                if b >= a1:
                    g += max(0, min(-a1, W - 1 - c) - max(-b, -c) + 1)
                prefix[x + 1, c] += g
        row = out[u]
        for r in range(H):
            for c in range(W):
                # tile row r: row offsets -r .. H-1-r, i.e. rows H-1-r .. 2H-2-r of g
                row[r * W + c] = prefix[2 * H - 1 - r, c] - prefix[H - 1 - r, c]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _isqrt(x):
    """Integer square root (floor) of a non-negative int64, exact."""
    s = np.int64(np.sqrt(np.float64(x)))
    if s * s > x:
        s -= 1
    if (s + 1) * (s + 1) <= x:
        s += 1
    return s


@numba.njit(cache=True, nogil=True, error_model="numpy")
def ring_sums(q, source, ring, rows, cols, off_start, off_dr, off_dc, out):
    """Eq. 3.13's bounded ring alone: ``out[b] = sum over ring ring[b]'s offsets of q[source[b]]`` shifted.

    ``q`` ``(Bq, N)``, ``source``, ``ring`` ``(B,)``, the offset table as in
    :func:`message_rings`; ``out`` ``(B, N)`` float64, written."""
    for b in range(source.shape[0]):
        u = ring[b]
        _ring_sum(q[source[b]], rows, cols, off_dr[off_start[u]:off_start[u + 1]],
                  off_dc[off_start[u]:off_start[u + 1]], out[b])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def ring_tables(w_empty, empty_mean, outlier, scale, range_factor, range_peak):
    """What the empty message's rings ``w_empty`` ``(U, N)`` give every message on them, one pass per ring.

    With ``o = outlier`` and ``m = empty_mean[u]`` (one where it is not
    above 1e-300): ``scale[u] = (1 - o) / w_u`` (zero where ``w_u <= 1e-300``,
    off the ring), ``range_factor[u] = (1 - o) * w_u / m + o`` (the
    range-alone factor) and ``range_peak[u]`` its maximum (NaN if any value
    is NaN).  The message factor is then ``l = w * scale + floor`` with
    ``floor = o`` where ``scale > 0`` (on the ring) and one elsewhere; the
    same IEEE operations as the numpy expressions of
    :func:`massol.agent.steps.range_evidence`."""
    for u in range(w_empty.shape[0]):
        mean = empty_mean[u]
        if not mean > 1e-300:
            mean = 1.0
        wu_row, scale_row, g_row = w_empty[u], scale[u], range_factor[u]
        for i in range(wu_row.shape[0]):
            wu = wu_row[i]
            scale_row[i] = (1.0 - outlier) / wu if wu > 1e-300 else 0.0
            g_row[i] = (1.0 - outlier) * wu / mean + outlier
        range_peak[u] = _peak(g_row)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def set_probabilities(belief, world, labels, out):
    """Eq. 3.12's set probabilities ``P_m = sum_{j in S_m} b(j)`` of each belief, one pass.

    ``belief`` ``(B, N, D)`` over tiles and headings (summed over headings
    first, in order), ``world`` ``(B,)`` which row of ``labels`` ``(Wn, N)``
    (int64 set labels) each belief's map is, ``out`` ``(B, M)`` written; a
    label outside ``0..M-1`` belongs to no set.  Each set's mass is a running
    sum over its tiles in index order."""
    B, N, D = belief.shape
    M = out.shape[1]
    for b in range(B):
        label = labels[world[b]]
        probs = out[b]
        probs[:] = 0.0
        for j in range(N):
            m = label[j]
            if 0 <= m < M:
                tile = belief[b, j, 0]
                for d in range(1, D):
                    tile += belief[b, j, d]
                probs[m] += tile


@numba.njit(cache=True, nogil=True, error_model="numpy")
def spread_sets(set_probs, world, labels, sizes, out):
    """Eq. 3.13's tile distribution of set messages, ``q(j) = P_m / |S_m|`` normalised, one pass.

    ``set_probs`` ``(B, M)``, ``world`` ``(B,)`` which row of ``labels``
    ``(Wn, N)`` (int64) and ``sizes`` ``(Wn, M)`` (the set sizes ``|S_m|``,
    float) each message's map is; ``out`` ``(B, N)`` written.  An empty set's
    probability is dropped (its tiles: none), a tile outside every set gets
    zero; the row is divided by its total (numpy's pairwise sum, so the same
    bits as ``q.sum(axis=-1)``) where that is positive: each set's value is
    divided once and written again, the same quotients as dividing every tile."""
    B, M = set_probs.shape
    per_tile = np.empty(M)
    for b in range(B):
        w = world[b]
        for m in range(M):
            size = sizes[w, m]
            per_tile[m] = set_probs[b, m] / size if size > 0 else 0.0
        label = labels[w]
        q = out[b]
        for j in range(q.shape[0]):
            m = label[j]
            q[j] = per_tile[m] if 0 <= m < M else 0.0
        total = _pairwise_sum(q, 0, q.shape[0])
        if total > 0:  # a tile's value is its set's, so divide the M values, not the N tiles (same bits)
            for m in range(M):
                per_tile[m] /= total
            for j in range(q.shape[0]):
                m = label[j]
                q[j] = per_tile[m] if 0 <= m < M else 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pairwise_sum(x, start, n):
    """``x[start:start + n].sum()`` as numpy sums a contiguous row, so the same bits: blocks of at
    most 128 summed by :func:`_block_sum`, a longer row split in two halves (the first a multiple
    of 8) and their sums added, left + right.  The recursion runs on an explicit stack (a
    recursive kernel does not survive numba's on-disk cache)."""
    if n <= 128:
        return _block_sum(x, start, n)
    # tasks: kind 0 sums x[s:s + m] (splitting it), kind 1 adds the two sums on top of the value stack
    task_s = np.empty(256, dtype=np.int64)
    task_n = np.empty(256, dtype=np.int64)
    task_k = np.empty(256, dtype=np.int64)
    values = np.empty(128)
    nt, nv = 1, 0
    task_s[0], task_n[0], task_k[0] = start, n, 0
    while nt > 0:
        nt -= 1
        s, m, k = task_s[nt], task_n[nt], task_k[nt]
        if k == 1:
            values[nv - 2] = values[nv - 2] + values[nv - 1]
            nv -= 1
        elif m <= 128:
            values[nv] = _block_sum(x, s, m)
            nv += 1
        else:
            m2 = m // 2
            m2 -= m2 % 8
            task_s[nt], task_n[nt], task_k[nt] = 0, 0, 1  # then add them
            task_s[nt + 1], task_n[nt + 1], task_k[nt + 1] = s + m2, m - m2, 0  # the right half second
            task_s[nt + 2], task_n[nt + 2], task_k[nt + 2] = s, m2, 0  # the left half first
            nt += 3
    return values[0]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _block_sum(x, start, n):
    """numpy's sum of at most 128 contiguous values: a plain loop under 8, else eight accumulators
    combined pairwise, then the remainder."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res += x[i]
        return res
    r0, r1, r2, r3 = x[start], x[start + 1], x[start + 2], x[start + 3]
    r4, r5, r6, r7 = x[start + 4], x[start + 5], x[start + 6], x[start + 7]
    i = 8
    while i < n - n % 8:
        k = start + i
        r0 += x[k]
        r1 += x[k + 1]
        r2 += x[k + 2]
        r3 += x[k + 3]
        r4 += x[k + 4]
        r5 += x[k + 5]
        r6 += x[k + 6]
        r7 += x[k + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += x[start + i]
        i += 1
    return res
